"""The pieces of TD3 (Fujimoto et al. 2018) that TD3+BC, SPOT and SAC share."""
from __future__ import annotations

import torch
from torch import Tensor, nn

from spot.agents import Batch


@torch.no_grad()
def smoothed_target_actions(actor_target: nn.Module, next_observations: Tensor,
                            like: Tensor, policy_noise: float, noise_clip: float,
                            max_action: float) -> Tensor:
    """Target policy smoothing: pi'(s') + clip(N(0, noise^2), +-clip), clipped to the bounds
    (noise scales multiplied by max_action)."""
    noise = (torch.randn_like(like) * policy_noise * max_action).clamp(
        -noise_clip * max_action, noise_clip * max_action)
    return (actor_target(next_observations) + noise).clamp(-max_action, max_action)


def critic_update(critic: nn.Module, critic_target: nn.Module, optimizer: torch.optim.Optimizer,
                  batch: Batch, next_actions: Tensor, discount: float,
                  next_entropy_bonus: Tensor | float = 0.0) -> dict[str, Tensor]:
    """One clipped double-Q step: y = r + gamma (1 - d) [min_i Q'_i(s', a') + bonus];
    loss = sum_i MSE(Q_i(s, a), y) per member."""
    with torch.no_grad():
        next_q = critic_target(batch.next_observations, next_actions).min(dim=1).values
        target = batch.rewards + discount * batch.not_dones * (next_q + next_entropy_bonus)
    return regress_critics(critic, optimizer, batch, target)


def regress_critics(critic: nn.Module, optimizer: torch.optim.Optimizer, batch: Batch,
                    target: Tensor) -> dict[str, Tensor]:
    """One step of every critic towards the target y (members, B): loss = sum_i MSE(Q_i(s, a),
    y) per member."""
    q = critic(batch.observations, batch.actions)  # (members, n, B)
    loss = (q - target.unsqueeze(1)).pow(2).mean(dim=2).sum(dim=1)  # (members,)
    optimizer.zero_grad(set_to_none=True)
    loss.sum().backward()
    optimizer.step()
    return {"critic_loss": loss.detach(), "q_mean": q[:, 0].detach().mean(dim=1)}
