"""PLAS (Zhou, Bajracharya and Held, "PLAS: Latent Action Space for Offline Reinforcement
Learning", CoRL 2020), as the authors' code (Wenxuan-Zhou/PLAS, algos.py) runs it.

A conditional VAE is fitted to the data first and frozen. The policy acts in its latent space:
z = pi(s) = max_latent_action tanh(MLP(s)), bounded by the knob ``max_latent_action`` (2), and the
action is the decoder's, a = decode(s, z), z not clipped; the actor's gradient passes through
the frozen decoder into the latent policy alone. The critic backs up one deterministic action:

    y = r + gamma (1 - d) [0.75 min_i + 0.25 max_i] Q'_i(s', decode(s', pi'(s'))),

and the actor minimises -Q1(s, decode(s, pi(s))); both targets follow by Polyak every step.

PLAS-P (``phi`` > 0): a perturbation layer on the decoded action, a = clip(a_mid + phi
tanh(MLP([s, a_mid]))), phi *not* scaled by max_action, trained with the latent policy as one
actor (one optimiser, one target).

Settings are the authors' (main.py): widths 400-300, actor Adam 1e-4, critic 1e-3, batch 100,
raw states; the VAE 750-750, fitted 500k steps at Adam 1e-4, batch 100. A shorter profile's
``behavior_steps`` is recorded in its runs' configs, and reports name it.
"""
from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from baselines.common import (
    Perturbation,
    VAESettings,
    actor_step,
    check_common,
    soft_clipped,
)
from spot.agents import Batch, CheckpointedAgent, register
from spot.behavior import VAE, fit_on_dataset
from spot.config import check_at_least, check_positive
from spot.nets import Critics, DeterministicActor, adam, soft_update
from spot.td3 import regress_critics


@dataclass
class PLASConfig(VAESettings):
    prefits_behavior = True  # its frozen VAE is fitted before the gradient steps
    max_latent_action: float = 2.0  # the latent policy's bound, the constraint knob
    phi: float = 0.0  # PLAS-P's perturbation bound (not times max_action); 0: PLAS
    lmbda: float = 0.75  # soft clipped double Q
    discount: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    hidden: tuple[int, ...] = (400, 300)
    batch_size: int = 100
    normalize_states: bool = False
    behavior_hidden: tuple[int, ...] = (750, 750)
    behavior_lr: float = 1e-4
    behavior_steps: int = 500_000
    behavior_batch_size: int = 100
    beta: float = 0.5  # KL weight

    def __post_init__(self):
        check_common(self)
        check_positive(max_latent_action=self.max_latent_action, actor_lr=self.actor_lr)
        check_at_least(0, phi=self.phi)


class LatentPolicy(nn.Module):
    """s -> z = max_latent_action tanh(MLP(s)) -> a = decode(s, z) [-> PLAS-P's perturbation]."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, latent_dim: int,
                 max_latent_action: float, max_action: float, phi: float,
                 hidden: Sequence[int]):
        super().__init__()
        self.latent = DeterministicActor(members, obs_dim, latent_dim, max_latent_action, hidden)
        self.perturbation = (Perturbation(members, obs_dim, act_dim, max_action, phi, hidden)
                             if phi > 0 else None)

    def forward(self, observations: Tensor, vae: VAE) -> Tensor:
        action = vae.decode(observations, self.latent(observations))
        if self.perturbation is not None:
            action = self.perturbation(observations, action)
        return action


@register("plas")
class PLAS(CheckpointedAgent):
    Config = PLASConfig
    STATE = ("actor", "critic", "actor_target", "critic_target", "actor_optimizer",
             "critic_optimizer", "vae")

    def __init__(self, config: PLASConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        c = self.config = config
        self.vae = VAE(members, obs_dim, act_dim, max_action, c.behavior).to(device)
        self.vae.requires_grad_(False)
        self.actor = LatentPolicy(members, obs_dim, act_dim, self.vae.latent_dim,
                                  c.max_latent_action, max_action, c.phi, c.hidden).to(device)
        self.critic = Critics(members, obs_dim, act_dim, 2, c.hidden).to(device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = adam(self.actor.parameters(), lr=c.actor_lr)
        self.critic_optimizer = adam(self.critic.parameters(), lr=c.critic_lr)

    def pretrain(self, dataset, normalizer, seeds: list[int], progress: bool = True) -> None:
        """Fit (or load from the cache) the VAE with PLAS's settings, and freeze it."""
        c = self.config
        fit_on_dataset(self.vae, dataset, normalizer, c.behavior, c.normalize_states, seeds,
                       progress)

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        c = self.config
        with torch.no_grad():
            next_actions = self.actor_target(batch.next_observations, self.vae)
            next_q = soft_clipped(self.critic_target(batch.next_observations, next_actions),
                                  c.lmbda)
            target = batch.rewards + c.discount * batch.not_dones * next_q
        metrics = regress_critics(self.critic, self.critic_optimizer, batch, target)

        actor_loss = actor_step(self.actor, self.critic, self.actor_optimizer,
                                batch.observations, self.actor(batch.observations, self.vae))
        soft_update(self.critic_target, self.critic, c.tau)
        soft_update(self.actor_target, self.actor, c.tau)
        return metrics | {"actor_loss": actor_loss}

    @torch.no_grad()
    def act(self, observations: Tensor) -> Tensor:
        return self.actor(observations, self.vae)

    def policy_state_dict(self) -> dict:
        """What acting needs: the latent policy (and perturbation) and the decoder's VAE."""
        return {"actor": self.actor.state_dict(), "vae": self.vae.state_dict()}
