"""What BCQ, EMaQ and PLAS share (specs/baselines.md sections 1 and 8).

- BCQ's soft clipped double Q over a twin critic, lambda min + (1 - lambda) max, on the targets;
- the backup's max over actions sampled per next state, the soft clip taken per sample first;
- the argmax of Q1 over candidate actions, the action BCQ and EMaQ take;
- BCQ's perturbation xi(s, a) (PLAS-P reuses it, unscaled by max_action);
- a generator of their own for the actions they sample when acting, so that an evaluation (or a
  probe) draws nothing from the training's random stream, checkpointed with the agent;
- the checks of the settings they all have.
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from spot.agents import CheckpointedAgent
from spot.behavior import BehaviorConfig
from spot.config import check_at_least, check_positive, check_unit
from spot.nets import MemberMLP


def soft_clipped(q: Tensor, lmbda: float) -> Tensor:
    """lambda * min_i Q_i + (1 - lambda) * max_i Q_i over the critics' axis: (K, n, ...) ->
    (K, ...)."""
    return lmbda * q.min(dim=1).values + (1.0 - lmbda) * q.max(dim=1).values


def repeat_states(observations: Tensor, n: int) -> Tensor:
    """(K, B, d) -> (K, B n, d), each state n times in a row (BCQ's repeat_interleave), the
    order in which `VAE.sample(...).flatten(1, 2)` lays out its n samples per state."""
    return observations.repeat_interleave(n, dim=1)


def max_over_samples(critic_target: nn.Module, states: Tensor, actions: Tensor,
                     lmbda: float, n: int) -> Tensor:
    """max_j [soft clipped Q'(s', a'_j)] per state: ``states`` and ``actions`` (K, B n, .) as
    `repeat_states` lays them out; returns (K, B)."""
    q = soft_clipped(critic_target(states, actions), lmbda)  # (K, B n)
    return q.view(q.shape[0], -1, n).max(dim=2).values


def argmax_q1(critic: nn.Module, states: Tensor, actions: Tensor, n: int) -> Tensor:
    """The candidate with the largest Q1 per state: (K, B n, .) -> (K, B, act_dim)."""
    members = states.shape[0]
    q1 = critic.q1(states, actions).view(members, -1, n)
    best = q1.argmax(dim=2)  # (K, B)
    candidates = actions.view(members, -1, n, actions.shape[-1])
    index = best[:, :, None, None].expand(-1, -1, 1, actions.shape[-1])
    return candidates.gather(2, index).squeeze(2)


def actor_step(actor: nn.Module, critic: nn.Module, optimizer: torch.optim.Optimizer,
               observations: Tensor, actions: Tensor) -> Tensor:
    """One DPG step of ``actor`` on -mean Q1(s, a), ``actions`` its differentiable output
    (BCQ's perturbed samples, PLAS's decoded latents); the loss per member (K,)."""
    loss = -critic.q1(observations, actions).mean(dim=1)
    optimizer.zero_grad(set_to_none=True)
    loss.sum().backward(inputs=list(actor.parameters()))
    optimizer.step()
    return loss.detach()


class VAESettings:
    """The ``behavior`` of a config with BCQ's VAE settings (``behavior_hidden``, ``_lr``,
    ``_steps``, ``_batch_size``, ``beta``), as `spot.behavior` takes them."""

    @property
    def behavior(self) -> BehaviorConfig:
        return BehaviorConfig("vae", self.behavior_hidden, self.behavior_steps,
                              self.behavior_lr, self.behavior_batch_size, self.beta)


class Perturbation(nn.Module):
    """xi(s, a) = clip(a + scale * tanh(MLP([s, a])), -max_action, max_action), per member:
    BCQ's perturbation model (scale = Phi x max_action) and PLAS-P's layer (scale = phi)."""

    def __init__(self, members: int, obs_dim: int, act_dim: int, max_action: float,
                 scale: float, hidden: Sequence[int] = (400, 300)):
        super().__init__()
        self.net = MemberMLP(members, obs_dim + act_dim, hidden, act_dim,
                             output_activation=nn.Tanh())
        self.scale, self.max_action = scale, max_action

    def forward(self, observations: Tensor, actions: Tensor) -> Tensor:
        delta = self.scale * self.net(torch.cat([observations, actions], -1))
        return (delta + actions).clamp(-self.max_action, self.max_action)


class SamplingAgent(CheckpointedAgent):
    """An agent whose action is drawn (candidates from its VAE): ``act_generator`` feeds those
    draws. Seeded from the global generator when the agent is built (after the trainer seeds
    it), so a run's actions are a function of its seed, and saved in the agent's state."""

    def _make_act_generator(self, device: torch.device) -> None:
        self.act_generator = torch.Generator(device=device)
        self.act_generator.manual_seed(int(torch.randint(2**62, ()).item()))

    def state_dict(self) -> dict:
        return super().state_dict() | {"act_generator": self.act_generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        self.act_generator.set_state(state["act_generator"].cpu())


def check_common(config) -> None:
    """The settings every one of these methods has."""
    check_positive(tau=config.tau, critic_lr=config.critic_lr, behavior_lr=config.behavior_lr)
    check_unit(discount=config.discount, tau=config.tau, lmbda=config.lmbda)
    check_at_least(0, beta=config.beta)
    check_at_least(1, batch_size=config.batch_size, behavior_steps=config.behavior_steps,
                   behavior_batch_size=config.behavior_batch_size)
    check_widths(config)


def check_widths(config) -> None:
    """The networks' (``hidden``) and the VAE's (``behavior_hidden``) widths: each positive."""
    if not config.hidden or not config.behavior_hidden or min(
            (*config.hidden, *config.behavior_hidden)) < 1:
        raise ValueError(f"hidden widths must be positive, got {config.hidden!r} and "
                         f"{config.behavior_hidden!r}")
