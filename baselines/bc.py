"""Behaviour cloning: TD3+BC's actor trained on the data's actions alone.

    pi = argmin_pi E_(s,a)~D [ (pi(s) - a)^2 ]

The floor every report can show: what imitating the whole dataset scores. The actor is TD3+BC's
(256-256 ReLU, tanh scaled by max_action) on states normalised by the dataset's mean and std,
Adam at 3e-4, batch 256, as in the TD3+BC paper's BC baseline and CORL's ``any_percent_bc``
with all of the data. No critic: the trainer's divergence check has no Q to watch.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from baselines.td3_bc import TD3BC
from spot.agents import Batch, CheckpointedAgent, register
from spot.config import check_at_least, check_positive
from spot.nets import DeterministicActor, adam, check_compile_mode, compile_calls


@dataclass
class BCConfig:
    actor_lr: float = 3e-4
    hidden: tuple[int, ...] = (256, 256)
    batch_size: int = 256
    normalize_states: bool = True
    exploration_noise: float = 0.1  # online: N(0, (0.1 max_action)^2), as TD3+BC's
    compile: bool = False
    compile_mode: str = "default"

    def __post_init__(self):
        check_compile_mode(self.compile_mode)
        check_positive(actor_lr=self.actor_lr)
        check_at_least(0, exploration_noise=self.exploration_noise)
        check_at_least(1, batch_size=self.batch_size)


@register("bc")
class BC(CheckpointedAgent):
    Config = BCConfig
    STATE = ("actor", "actor_optimizer")

    def __init__(self, config: BCConfig, obs_dim: int, act_dim: int, max_action: float,
                 members: int = 1, device: str | torch.device = "cpu"):
        self.config = config
        self.max_action = max_action
        self.actor = DeterministicActor(members, obs_dim, act_dim, max_action,
                                        config.hidden).to(device)
        self.actor_optimizer = adam(self.actor.parameters(), lr=config.actor_lr)
        if config.compile:
            compile_calls(self, "actor", mode=config.compile_mode)

    def update(self, batch: Batch, step: int) -> dict[str, Tensor]:
        bc = (self.actor(batch.observations) - batch.actions).pow(2).mean(dim=(1, 2))
        self.actor_optimizer.zero_grad(set_to_none=True)
        bc.sum().backward()
        self.actor_optimizer.step()
        return {"bc_loss": bc.detach()}

    # Acting and exploring are TD3+BC's: the same actor, the same Gaussian exploration noise.
    act = TD3BC.act
    explore = TD3BC.explore
