"""State normalisation, one object for training and evaluation: (s - mean) / (std + eps)."""
from __future__ import annotations

import numpy as np
import torch


class StateNormalizer:
    """Per-dimension mean and std of the dataset's observations, std + 1e-3 as in TD3+BC.

    The identity when built with ``enabled=False`` (BCQ, BEAR, PLAS, SPOT on AntMaze).
    """

    def __init__(self, mean: np.ndarray, std: np.ndarray):
        self.mean = np.asarray(mean, dtype=np.float32)
        self.std = np.asarray(std, dtype=np.float32)

    @classmethod
    def from_observations(cls, observations: np.ndarray, eps: float = 1e-3,
                          enabled: bool = True) -> StateNormalizer:
        dim = observations.shape[1]
        if not enabled:
            return cls(np.zeros(dim), np.ones(dim))
        return cls(observations.mean(0), observations.std(0) + eps)

    def __call__(self, observations):
        if isinstance(observations, torch.Tensor):
            mean = torch.as_tensor(self.mean, device=observations.device)
            std = torch.as_tensor(self.std, device=observations.device)
            return (observations - mean) / std
        return ((observations - self.mean) / self.std).astype(np.float32)

    def state_dict(self) -> dict:
        return {"mean": torch.from_numpy(self.mean), "std": torch.from_numpy(self.std)}

    @classmethod
    def from_state_dict(cls, state: dict) -> StateNormalizer:
        return cls(state["mean"].numpy(), state["std"].numpy())
