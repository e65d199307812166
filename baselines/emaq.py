"""EMaQ (Ghasemipour, Schuurmans and Gu, "EMaQ: Expected-Max Q-Learning Operator for Simple Yet
Effective Offline and Online RL", ICML 2021), with the VAE behaviour model.

No policy network. A behaviour model mu(a|s) is fitted first and frozen; the backup and the
action are both a max over N actions sampled from it:

    y = r + gamma (1 - d) max_{j <= N} Q'(s', a'_j),   a'_j ~ mu(.|s'),
    pi(s) = argmax_{j <= N} Q(s, a_j),                  a_j ~ mu(.|s).

N is the constraint knob: N = 1 evaluates mu, a large N approaches Q-learning restricted to the
support of mu.

The operator is the paper's; its appendix (ensemble, widths, rates, behaviour model) could not be
read (specs/baselines.md section 3), so these are choices, each a config value:

- mu is the suite's conditional VAE (`spot.behavior`, BCQ's), not the paper's autoregressive
  model: this is "EMaQ (VAE behaviour model)". It is fitted once and cached like SPOT's, with
  BCQ's VAE settings (Adam 1e-3, batch 100) for SPOT's 100k steps; prior samples are clipped to
  [-0.5, 0.5] as BCQ clips them.
- Q is a twin critic combined as BCQ combines it (0.75 min + 0.25 max, per sample, then the max
  over samples), and the action is the argmax of Q1 as BCQ's is.
- BCQ's widths (400-300), critic rate (1e-3), batch (100) and raw states; N = 10 for training and
  acting alike (``eval_samples`` None).

With these, EMaQ with N = 10 is BCQ with Phi = 0 on a frozen VAE (``joint_vae = False``) and
``eval_samples`` = 10: tests/test_vae_baselines.py checks that they train alike.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from torch import Tensor

from baselines.common import (
    SamplingAgent,
    VAESettings,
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
class EMaQConfig(VAESettings):
    prefits_behavior = True  # its frozen VAE is fitted before the gradient steps
    samples: int = 10  # N, the constraint knob
    eval_samples: int | None = None  # candidates when acting; None: N
    lmbda: float = 0.75  # soft clipped double Q
    latent_clip: float = 0.5  # prior samples clipped to [-latent_clip, latent_clip]
    discount: float = 0.99
    tau: float = 0.005
    critic_lr: float = 1e-3
    hidden: tuple[int, ...] = (400, 300)
    batch_size: int = 100
    normalize_states: bool = False
    behavior_hidden: tuple[int, ...] = (750, 750)
    behavior_lr: float = 1e-3
    behavior_steps: int = 100_000
    behavior_batch_size: int = 100
    beta: float = 0.5  # KL weight

    def __post_init__(self):
        check_common(self)
        check_at_least(1, samples=self.samples)
        if self.eval_samples is not None:
            check_at_least(1, eval_samples=self.eval_samples)
        check_positive(latent_clip=self.latent_clip)


@register("emaq")
class EMaQ(SamplingAgent):
    Config = EMaQConfig
    STATE = ("critic", "critic_target", "critic_optimizer", "vae")

    def __init__(self, config: EMaQConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        c = self.config = config
        self.critic = Critics(members, obs_dim, act_dim, 2, c.hidden).to(device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.critic_optimizer = adam(self.critic.parameters(), lr=c.critic_lr)
        self.vae = VAE(members, obs_dim, act_dim, max_action, c.behavior).to(device)
        self.vae.requires_grad_(False)
        self._make_act_generator(torch.device(device))

    def pretrain(self, dataset, normalizer, seeds: list[int], progress: bool = True) -> None:
        """Fit (or load from the cache) mu, the frozen VAE."""
        c = self.config
        fit_on_dataset(self.vae, dataset, normalizer, c.behavior, c.normalize_states, seeds,
                       progress)

    def samples_of(self, observations: Tensor, n: int,
                   generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """n actions from mu per state, laid out as `repeat_states`: (states, actions)."""
        actions = self.vae.sample(observations, n, self.config.latent_clip, generator)
        return repeat_states(observations, n), actions.flatten(1, 2)

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        c = self.config
        with torch.no_grad():
            states, actions = self.samples_of(batch.next_observations, c.samples)
            next_q = max_over_samples(self.critic_target, states, actions, c.lmbda, c.samples)
            target = batch.rewards + c.discount * batch.not_dones * next_q
        metrics = regress_critics(self.critic, self.critic_optimizer, batch, target)
        soft_update(self.critic_target, self.critic, c.tau)
        return metrics

    @torch.no_grad()
    def act(self, observations: Tensor) -> Tensor:
        """The argmax of Q1 over N actions from mu per state."""
        n = self.config.eval_samples or self.config.samples
        states, actions = self.samples_of(observations, n, self.act_generator)
        return argmax_q1(self.critic, states, actions, n)

    def policy_state_dict(self) -> dict:
        """What acting needs: the critic and mu."""
        return {"critic": self.critic.state_dict(), "vae": self.vae.state_dict()}
