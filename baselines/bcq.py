"""BCQ, continuous (Fujimoto, Meger and Precup, "Off-Policy Deep Reinforcement Learning without
Exploration", ICML 2019), as the authors' code (sfujim/BCQ, continuous_BCQ) runs it.

Three networks on one minibatch per iteration, in this order:

1. the VAE behaviour model G(a|s): one step of MSE(decode(s, z), a) + 0.5 KL, its own Adam;
2. the twin critic: y = r + gamma (1 - d) max_{j <= 10} [0.75 min_i + 0.25 max_i] Q'_i(s',
   xi'(s', a'_j)), a'_j decoded from the prior N(0, I) clipped to [-0.5, 0.5];
3. the perturbation xi(s, a) = clip(a + Phi max_action tanh(MLP([s, a]))): DPG on
   -Q1(s, xi(s, a~)), a~ one decoded prior sample (gradient into xi only);

then a Polyak update of both targets. The action is the argmax of Q1 over ``eval_samples``
(100) perturbed candidates; Phi is the constraint knob (0: the VAE's samples as they are).

Settings are the authors': widths 750-750 (VAE), 400-300 (xi, critics), Adam at 1e-3 for all
three, batch 100, raw states. ``joint_vae = False`` fits the VAE first (cached, its own
batch and steps) and freezes it: the RL losses never reach it, so this only starts the RL on a
converged behaviour model (specs/baselines.md section 8.3), and lets BCQ share one fitted VAE
with EMaQ; with Phi = 0 it is then EMaQ with N = ``target_samples``.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor

from baselines.common import (
    Perturbation,
    SamplingAgent,
    VAESettings,
    actor_step,
    argmax_q1,
    check_common,
    max_over_samples,
    repeat_states,
)
from spot.agents import Batch, register
from spot.behavior import VAE, fit_on_dataset
from spot.config import check_at_least, check_positive
from spot.nets import Critics, adam, soft_update
from spot.td3 import regress_critics


@dataclass
class BCQConfig(VAESettings):
    phi: float = 0.05  # the perturbation's bound, times max_action
    lmbda: float = 0.75  # soft clipped double Q
    target_samples: int = 10  # decoded actions per next state in the backup
    eval_samples: int = 100  # candidates per state when acting
    latent_clip: float = 0.5  # prior samples clipped to [-latent_clip, latent_clip]
    discount: float = 0.99
    tau: float = 0.005
    actor_lr: float = 1e-3
    critic_lr: float = 1e-3
    hidden: tuple[int, ...] = (400, 300)
    batch_size: int = 100
    normalize_states: bool = False
    joint_vae: bool = True  # False: fit the VAE first (behavior_steps), then freeze it
    behavior_hidden: tuple[int, ...] = (750, 750)
    behavior_lr: float = 1e-3  # the VAE's Adam, joint or not
    behavior_steps: int = 100_000  # joint_vae = False only
    behavior_batch_size: int = 100  # joint_vae = False only (joint: the RL minibatch)
    beta: float = 0.5  # KL weight

    def __post_init__(self):
        check_common(self)
        check_at_least(0, phi=self.phi)
        check_at_least(1, target_samples=self.target_samples, eval_samples=self.eval_samples)
        check_positive(actor_lr=self.actor_lr, latent_clip=self.latent_clip)

    @property
    def prefits_behavior(self) -> bool:
        """Whether the VAE is fitted before the gradient steps (not trained jointly)."""
        return not self.joint_vae


@register("bcq")
class BCQ(SamplingAgent):
    Config = BCQConfig
    STATE = ("actor", "critic", "actor_target", "critic_target", "actor_optimizer",
             "critic_optimizer", "vae", "vae_optimizer")

    def __init__(self, config: BCQConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        c = self.config = config
        self.max_action = max_action
        self.actor = Perturbation(members, obs_dim, act_dim, max_action, c.phi * max_action,
                                  c.hidden).to(device)
        self.critic = Critics(members, obs_dim, act_dim, 2, c.hidden).to(device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.vae = VAE(members, obs_dim, act_dim, max_action, c.behavior).to(device)
        self.actor_optimizer = adam(self.actor.parameters(), lr=c.actor_lr)
        self.critic_optimizer = adam(self.critic.parameters(), lr=c.critic_lr)
        self.vae_optimizer = adam(self.vae.parameters(), lr=c.behavior_lr)
        self.vae.requires_grad_(c.joint_vae)
        self._make_act_generator(torch.device(device))

    def pretrain(self, dataset, normalizer, seeds: list[int], progress: bool = True) -> None:
        """``joint_vae = False``: fit (or load from the cache) the VAE and freeze it."""
        c = self.config
        if not c.joint_vae:
            fit_on_dataset(self.vae, dataset, normalizer, c.behavior, c.normalize_states,
                           seeds, progress)

    def perturbed_samples(self, actor, observations: Tensor, n: int,
                          generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """n perturbed decoded prior samples per state, laid out as `repeat_states`:
        (states, actions), each (K, B n, .)."""
        states = repeat_states(observations, n)
        samples = self.vae.sample(observations, n, self.config.latent_clip, generator)
        return states, actor(states, samples.flatten(1, 2))

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        c = self.config
        metrics = {}
        if c.joint_vae:
            vae_loss = self.vae.loss(batch.observations, batch.actions)
            self.vae_optimizer.zero_grad(set_to_none=True)
            vae_loss.sum().backward()
            self.vae_optimizer.step()
            metrics["vae_loss"] = vae_loss.detach()
        with torch.no_grad():
            states, actions = self.perturbed_samples(self.actor_target, batch.next_observations,
                                                     c.target_samples)
            next_q = max_over_samples(self.critic_target, states, actions, c.lmbda,
                                      c.target_samples)
            target = batch.rewards + c.discount * batch.not_dones * next_q
        metrics |= regress_critics(self.critic, self.critic_optimizer, batch, target)

        with torch.no_grad():
            sampled = self.vae.sample(batch.observations, 1, c.latent_clip)[:, :, 0]
        actor_loss = actor_step(self.actor, self.critic, self.actor_optimizer,
                                batch.observations, self.actor(batch.observations, sampled))
        soft_update(self.critic_target, self.critic, c.tau)
        soft_update(self.actor_target, self.actor, c.tau)
        return metrics | {"actor_loss": actor_loss}

    @torch.no_grad()
    def act(self, observations: Tensor) -> Tensor:
        """The argmax of Q1 over ``eval_samples`` perturbed VAE samples per state."""
        n = self.config.eval_samples
        states, actions = self.perturbed_samples(self.actor, observations, n,
                                                 self.act_generator)
        return argmax_q1(self.critic, states, actions, n)

    def policy_state_dict(self) -> dict:
        """What acting needs: the perturbation, the critic (Q1 ranks the candidates), the VAE."""
        return {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                "vae": self.vae.state_dict()}
