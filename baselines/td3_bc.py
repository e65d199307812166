"""TD3+BC (Fujimoto & Gu, "A Minimalist Approach to Offline Reinforcement Learning", 2021).

TD3 with a behaviour-cloning term in the actor loss (paper Eq. 3):

    pi = argmax_pi E_(s,a)~D [ lambda * Q(s, pi(s)) - (pi(s) - a)^2 ],
    lambda = alpha / mean_(s,a) |Q(s, a)|     (detached, per minibatch)

The critic is TD3's: clipped double Q with target policy smoothing; the actor and both targets
update every ``policy_freq`` critic steps. States are normalised by the dataset's mean and std.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor

from spot.agents import Batch, CheckpointedAgent, register
from spot.config import check_at_least, check_positive, check_unit
from spot.nets import (
    Critics,
    DeterministicActor,
    adam,
    check_compile_mode,
    compile_calls,
    soft_update,
)
from spot.td3 import critic_update, smoothed_target_actions


@dataclass
class TD3BCConfig:
    alpha: float = 2.5
    discount: float = 0.99
    tau: float = 0.005
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_freq: int = 2
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    hidden: tuple[int, ...] = (256, 256)
    batch_size: int = 256
    normalize_states: bool = True
    exploration_noise: float = 0.1  # online fine-tuning: N(0, (0.1 max_action)^2)
    compile: bool = False  # torch.compile the networks (opt-in; docs/performance.md)
    compile_mode: str = "default"  # torch.compile's mode; "reduce-overhead": CUDA graphs

    def __post_init__(self):
        check_compile_mode(self.compile_mode)
        check_positive(alpha=self.alpha, actor_lr=self.actor_lr, critic_lr=self.critic_lr,
                       tau=self.tau)
        check_unit(discount=self.discount, tau=self.tau)
        check_at_least(0, policy_noise=self.policy_noise, noise_clip=self.noise_clip,
                       exploration_noise=self.exploration_noise)
        check_at_least(1, policy_freq=self.policy_freq, batch_size=self.batch_size)


@register("td3_bc")
class TD3BC(CheckpointedAgent):
    Config = TD3BCConfig
    STATE = ("actor", "critic", "actor_target", "critic_target", "actor_optimizer",
             "critic_optimizer")

    def __init__(self, config: TD3BCConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        self.config = config
        self.max_action = max_action
        self.actor = DeterministicActor(members, obs_dim, act_dim, max_action,
                                        config.hidden).to(device)
        self.critic = Critics(members, obs_dim, act_dim, 2, config.hidden).to(device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor_optimizer = adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_optimizer = adam(self.critic.parameters(), lr=config.critic_lr)
        if config.compile:
            mode = config.compile_mode
            compile_calls(self, "actor", "actor_target", "critic", "critic_target", mode=mode)
            compile_calls(self.critic, "q1", mode=mode)

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        c = self.config
        next_actions = smoothed_target_actions(self.actor_target, batch.next_observations,
                                               batch.actions, c.policy_noise, c.noise_clip,
                                               self.max_action)
        metrics = critic_update(self.critic, self.critic_target, self.critic_optimizer, batch,
                                next_actions, c.discount)

        if (step + 1) % c.policy_freq == 0:
            pi = self.actor(batch.observations)
            q_pi = self.critic.q1(batch.observations, pi)  # Q1, (members, B)
            lam = c.alpha / q_pi.abs().mean(dim=1).detach()
            bc = (pi - batch.actions).pow(2).mean(dim=(1, 2))
            actor_loss = -lam * q_pi.mean(dim=1) + bc
            self.actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.sum().backward(inputs=list(self.actor.parameters()))
            self.actor_optimizer.step()
            soft_update(self.critic_target, self.critic, c.tau)
            soft_update(self.actor_target, self.actor, c.tau)
            metrics |= {"actor_loss": actor_loss.detach(), "bc_loss": bc.detach()}
        return metrics

    @torch.no_grad()
    def act(self, observations: Tensor) -> Tensor:
        return self.actor(observations)

    @torch.no_grad()
    def explore(self, observations: Tensor) -> Tensor:
        action = self.actor(observations)
        noise = torch.randn_like(action) * self.config.exploration_noise * self.max_action
        return (action + noise).clamp(-self.max_action, self.max_action)
