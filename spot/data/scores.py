"""D4RL reference returns and the normalised score (100 = expert, 0 = random)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from spot.errors import SpotError

if TYPE_CHECKING:
    from spot.data.dataset import Dataset

# (REF_MIN_SCORE, REF_MAX_SCORE) of d4rl/infos.py; v0, v1 and v2 share them.
D4RL_REF_SCORES = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
    "ant": (-325.6, 3879.7),
    "antmaze": (0.0, 1.0),
}


def normalize(returns, ref_min: float, ref_max: float) -> np.ndarray:
    return 100.0 * (np.asarray(returns, dtype=np.float64) - ref_min) / (ref_max - ref_min)


def normalized_score(dataset: Dataset, returns) -> np.ndarray:
    """D4RL-normalised score of undiscounted episode returns on ``dataset``'s task."""
    if dataset.ref_min_score is None or dataset.ref_max_score is None:
        raise SpotError(f"dataset {dataset.name} has no reference scores to normalise against")
    return normalize(returns, dataset.ref_min_score, dataset.ref_max_score)
