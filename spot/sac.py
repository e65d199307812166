"""Soft Actor-Critic (Haarnoja et al. 2018, "SAC: Algorithms and Applications"), member axis.

The zoo's behaviour policies are trained with it (D4RL used rlkit SAC), and the stochastic SPOT
variants and online fine-tuning reuse its tanh-Gaussian actor. Per step, on one minibatch:

    critic:  y = r + gamma * (1 - d) * [min_i Q'_i(s', a') - alpha * log pi(a'|s')],  a' ~ pi(s')
    actor:   E_s [ alpha * log pi(a|s) - min_i Q_i(s, a) ],  a ~ pi(s) reparameterised
    alpha:   E_s [ -log alpha * (log pi(a|s) + target_entropy) ],  target_entropy = -dim(A)

and a Polyak update of the critics' targets. rlkit's defaults: 256-256, lr 3e-4, batch 256,
tau 0.005, log-std clamped to [-20, 2], alpha starting at 1.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from spot.agents import Batch, CheckpointedAgent, register
from spot.config import check_at_least, check_positive, check_unit
from spot.nets import Critics, MemberMLP, soft_update
from spot.td3 import critic_update

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class TanhGaussianActor(nn.Module):
    """a = max_action * tanh(u), u ~ N(mean(s), std(s)); one MLP with mean and log-std heads,
    the log-std clamped to ``log_std_bounds`` (rlkit's SAC: [-20, 2]; the rlkit of CQL's and
    BEAR's code: [-5, 2])."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, max_action: float,
                 hidden=(256, 256), dropout: float = 0.0,
                 log_std_bounds: tuple[float, float] = (LOG_STD_MIN, LOG_STD_MAX)):
        super().__init__()
        self.net = MemberMLP(members, obs_dim, hidden, 2 * act_dim, dropout)
        self.max_action = max_action
        self.log_std_bounds = log_std_bounds

    def forward(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(*self.log_std_bounds)

    def squashed_log_prob(self, u: Tensor, mean: Tensor, log_std: Tensor) -> Tensor:
        """log-density of a = max_action tanh(u) under the squashed Gaussian, summed over the
        action's dimensions."""
        gaussian = (-0.5 * ((u - mean) / log_std.exp()).pow(2) - log_std
                    - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log |d tanh(u) / du| = 2 (log 2 - u - softplus(-2u)), stable for large |u|.
        squash = (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        return gaussian - squash - u.shape[-1] * math.log(self.max_action)

    def draw(self, mean: Tensor, log_std: Tensor, n: int | None = None,
             generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """Reparameterised draws from the Gaussian (mean, log-std) of `forward`: the actions
        max_action tanh(u) and u itself, the sample before the squashing (BEAR's MMD); one per
        state, or with ``n`` n per state, (K, B, n, d). The noise comes from ``generator``
        (None: torch's global one)."""
        if n is not None:
            mean, log_std = mean.unsqueeze(2), log_std.unsqueeze(2)
        shape = (*mean.shape[:2], n, mean.shape[-1]) if n is not None else mean.shape
        noise = torch.randn(shape, dtype=mean.dtype, device=mean.device, generator=generator)
        u = mean + log_std.exp() * noise
        return self.max_action * torch.tanh(u), u

    def sample(self, obs: Tensor) -> tuple[Tensor, Tensor]:
        """A reparameterised action and its log-density under the squashed Gaussian."""
        mean, log_std = self(obs)
        action, u = self.draw(mean, log_std)
        return action, self.squashed_log_prob(u, mean, log_std)

    def log_prob(self, obs: Tensor, actions: Tensor, mean_bound: float | None = None,
                 clip: float = 1e-6) -> Tensor:
        """log pi(a|s) of given actions (CQL's behaviour-cloning warm-up): u = atanh(a /
        max_action) with 1 + x and 1 - x floored at ``clip``, as rlkit's ``atanh``, so actions
        on the bounds get a finite density; the mean clamped to +-``mean_bound`` if given
        (rlkit's ``log_prob``: 9)."""
        x = actions / self.max_action
        u = 0.5 * torch.log((1 + x).clamp(min=clip) / (1 - x).clamp(min=clip))
        mean, log_std = self(obs)
        if mean_bound is not None:
            mean = mean.clamp(-mean_bound, mean_bound)
        return self.squashed_log_prob(u, mean, log_std)

    def mode(self, obs: Tensor) -> Tensor:
        return self.max_action * torch.tanh(self(obs)[0])


@dataclass
class SACConfig:
    discount: float = 0.99
    tau: float = 0.005
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    initial_alpha: float = 1.0
    target_entropy: float | None = None  # None: -dim(A)
    hidden: tuple[int, ...] = (256, 256)
    batch_size: int = 256
    normalize_states: bool = False

    def __post_init__(self):
        check_positive(actor_lr=self.actor_lr, critic_lr=self.critic_lr, alpha_lr=self.alpha_lr,
                       initial_alpha=self.initial_alpha, tau=self.tau)
        check_unit(discount=self.discount, tau=self.tau)
        check_at_least(1, batch_size=self.batch_size)


@register("sac")
class SAC(CheckpointedAgent):
    Config = SACConfig
    LOG_STD_BOUNDS = (LOG_STD_MIN, LOG_STD_MAX)  # the actor's clamp, rlkit's SAC
    STATE = ("actor", "critic", "critic_target", "actor_optimizer", "critic_optimizer",
             "alpha_optimizer")
    TENSORS = ("log_alpha",)

    def __init__(self, config: SACConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        self.config = config
        self.actor = TanhGaussianActor(members, obs_dim, act_dim, max_action, config.hidden,
                                       log_std_bounds=self.LOG_STD_BOUNDS).to(device)
        self.critic = Critics(members, obs_dim, act_dim, 2, config.hidden).to(device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.log_alpha = torch.full((members,), math.log(config.initial_alpha), device=device,
                                    requires_grad=True)
        self.target_entropy = (-float(act_dim) if config.target_entropy is None
                               else config.target_entropy)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.actor_lr)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=config.critic_lr)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=config.alpha_lr)

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        c = self.config
        alpha = self.log_alpha.detach().exp().unsqueeze(1)  # (members, 1)
        with torch.no_grad():
            next_actions, next_log_prob = self.actor.sample(batch.next_observations)
        metrics = critic_update(self.critic, self.critic_target, self.critic_optimizer, batch,
                                next_actions, c.discount, -alpha * next_log_prob)

        actions, log_prob = self.actor.sample(batch.observations)
        q_pi = self.critic(batch.observations, actions).min(dim=1).values
        actor_loss = (alpha * log_prob - q_pi).mean(dim=1)
        self.actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.sum().backward(inputs=list(self.actor.parameters()))
        self.actor_optimizer.step()

        alpha_loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy).mean(dim=1))
        self.alpha_optimizer.zero_grad(set_to_none=True)
        alpha_loss.sum().backward()
        self.alpha_optimizer.step()
        soft_update(self.critic_target, self.critic, c.tau)
        return metrics | {"actor_loss": actor_loss.detach(), "alpha": alpha[:, 0],
                          "entropy": -log_prob.detach().mean(dim=1)}

    @torch.no_grad()
    def act(self, observations: Tensor) -> Tensor:
        return self.actor.mode(observations)

    @torch.no_grad()
    def explore(self, observations: Tensor) -> Tensor:
        return self.actor.sample(observations)[0]
