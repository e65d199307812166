"""The agent contract and the registry of algorithms.

An algorithm is a config dataclass (defaults = the paper's hyperparameters) and a class with

- ``__init__(config, obs_dim, act_dim, max_action, members, device)``
- ``update(batch, step) -> dict[str, Tensor]``: one gradient step on a `Batch`; each metric a
  tensor of shape (members,), left on the device (the trainer reduces them every N steps);
- ``act(obs) -> Tensor``: deterministic actions, (members, B, obs_dim) -> (members, B, act_dim);
- ``explore(obs) -> Tensor``: actions for collecting data online (optional);
- ``policy_state_dict()``: the acting network alone, for small policy snapshots (optional);
- ``state_dict()`` / ``load_state_dict()``: networks *and* optimiser states;
- optionally ``pretrain(dataset, normalizer, seeds, progress)`` for behaviour models;
- optionally ``Config.defaults_for(dataset_name)``: per-dataset defaults (SPOT's lambda).

Algorithms register under a name with ``@register("td3_bc")``; a variant is a config value.
"""
from __future__ import annotations

import importlib
from typing import NamedTuple

import torch
from torch import Tensor

from spot.errors import SpotError

ALGORITHMS: dict[str, type] = {}

# Modules whose import registers algorithms.
_ALGORITHM_MODULES = ("baselines.td3_bc", "baselines.bc", "baselines.bcq", "baselines.emaq",
                      "baselines.plas",
                      "baselines.bear", "baselines.cql", "spot.sac", "spot.agent")


class Batch(NamedTuple):
    """A minibatch per member: every field (members, B, ...); ``not_dones`` = 1 - terminals."""

    observations: Tensor
    actions: Tensor
    rewards: Tensor
    next_observations: Tensor
    not_dones: Tensor


class CheckpointedAgent:
    """``state_dict``/``load_state_dict`` over the modules and optimisers named in ``STATE``
    and the plain tensors named in ``TENSORS``; ``policy_state_dict`` is the actor's."""

    STATE: tuple[str, ...] = ()
    TENSORS: tuple[str, ...] = ()

    def state_dict(self) -> dict:
        return ({name: getattr(self, name).state_dict() for name in self.STATE}
                | {name: getattr(self, name).detach().clone() for name in self.TENSORS})

    def load_state_dict(self, state: dict) -> None:
        for name in self.STATE:
            getattr(self, name).load_state_dict(state[name])
        with torch.no_grad():
            for name in self.TENSORS:
                getattr(self, name).copy_(state[name])

    def policy_state_dict(self) -> dict:
        return self.actor.state_dict()


def register(name: str):
    def decorate(cls):
        ALGORITHMS[name] = cls
        return cls

    return decorate


def algorithm(name: str) -> type:
    for module in _ALGORITHM_MODULES:
        importlib.import_module(module)
    if name not in ALGORITHMS:
        raise SpotError(f"unknown algorithm {name!r}; known: {', '.join(sorted(ALGORITHMS))}")
    return ALGORITHMS[name]
