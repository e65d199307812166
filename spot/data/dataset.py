"""One data model for every source: flat rows -> validated -> a transition view -> `Dataset`.

Every reader (D4RL HDF5, Minari, the local zoo) produces *rows*: a dict of length-N arrays in
D4RL's flat layout (`observations`, `actions`, `rewards`, `terminals`, optionally `timeouts` and
`next_observations`), episodes laid end to end. `validate_rows` checks them, and one of two views
turns them into transitions:

- ``qlearning``: exactly D4RL's ``qlearning_dataset(env)`` with its defaults: next observation
  from the following row, rows flagged ``timeouts`` skipped, the last row dropped,
  done = ``terminals``. Files without ``timeouts`` fall back to D4RL's step counter.
- ``transitions``: every row kept, next observation from ``next_observations``, timeouts kept
  as truncations (bootstrapped through, since ``terminals`` is 0 there). Files without
  ``timeouts`` get them inferred from the time limit (`with_timeouts`), as do the episode
  returns, so episodes are never joined across a time-limit end; a row whose
  ``next_observations`` is not the following row's observation ends its episode too.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spot.data.scores import normalized_score
from spot.errors import DatasetError

REQUIRED_KEYS = ("observations", "actions", "rewards", "terminals")
FLAG_KEYS = ("terminals", "timeouts")
VIEWS = ("qlearning", "transitions")

Rows = dict[str, np.ndarray]


@dataclass
class Dataset:
    """Transitions of one dataset as float32 numpy arrays, plus what is needed to score them.

    ``terminals`` and ``timeouts`` are float32 0/1. ``episode_returns`` holds the undiscounted
    return of every complete episode in the file, whatever the view (on AntMaze an episode runs
    to its time limit: the file's terminals mark the rows near the goal); `behavior_scores` is
    the behaviour level.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_observations: np.ndarray
    terminals: np.ndarray
    timeouts: np.ndarray
    name: str
    env_name: str | None
    family: str | None
    source: str
    path: str
    view: str
    ref_min_score: float | None
    ref_max_score: float | None
    episode_returns: np.ndarray
    rows: int
    metadata: dict = field(default_factory=dict)
    env_model: str | None = None  # the MuJoCo model it was recorded on, if not the env's own
    # the evaluation env (`spot.envs.env_info`): the family on locomotion, antmaze-<maze>
    env: str | None = None

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def obs_dim(self) -> int:
        return self.observations.shape[1]

    @property
    def act_dim(self) -> int:
        return self.actions.shape[1]

    def behavior_scores(self) -> np.ndarray:
        """The normalised score of every complete episode: its return on locomotion; on AntMaze
        100 if it reached the goal, as D4RL's AntMaze evaluation scores an episode (it ends at
        the goal with return 1), whatever the number of goal rows the file's episode logged."""
        if self.family == "antmaze":
            return 100.0 * (self.episode_returns > 0)
        return normalized_score(self, self.episode_returns)

    def describe_source(self) -> str:
        """How a report names where the data came from; local data is never called D4RL."""
        name = {
            "d4rl": "D4RL file",
            "minari": "Minari dataset",
            "zoo": "zoo (gymnasium v5, D4RL recipe)",
        }.get(self.source, self.source)
        if self.source == "minari" and self.metadata.get("ref_source") == "d4rl":
            name += " (scored with D4RL's reference returns: its metadata has none)"
        return name


def _fail(path: str, message: str) -> DatasetError:
    return DatasetError(f"{path}: {message}")


def validate_rows(rows: Rows, path: str, obs_dim: int | None = None, act_dim: int | None = None,
                  action_bound: float | None = None) -> Rows:
    """Check a reader's rows and return them with canonical shapes and dtypes.

    Raises `DatasetError` naming the file and the key at fault: a missing key, a non-numeric
    dtype, unequal lengths, a non-finite value, a flag that is not 0/1, a shape that does not fit
    the environment, or an action outside the action space.
    """
    for key in REQUIRED_KEYS:
        if key not in rows:
            raise _fail(path, f"missing required key '{key}'")
    out: Rows = {}
    for key, value in rows.items():
        value = np.asarray(value)
        if value.dtype.kind not in "biuf":
            raise _fail(path, f"key '{key}' has dtype {value.dtype}, expected a numeric array")
        if key in ("rewards", *FLAG_KEYS) and value.ndim == 2 and value.shape[1] == 1:
            value = value[:, 0]
        expected_ndim = 1 if key in ("rewards", *FLAG_KEYS) else 2
        if value.ndim != expected_ndim:
            raise _fail(path, f"key '{key}' has shape {value.shape}, expected {expected_ndim} dims")
        out[key] = value
    n = len(out["observations"])
    if n < 2:
        raise _fail(path, f"key 'observations' has {n} rows, need at least 2")
    for key, value in out.items():
        if len(value) != n:
            raise _fail(path, f"key '{key}' has {len(value)} rows, 'observations' has {n}")
    for key in FLAG_KEYS:
        if key in out:
            flags = out[key]
            bad = np.flatnonzero((flags != 0) & (flags != 1))
            if bad.size:
                raise _fail(path, f"key '{key}' has value {flags[bad[0]]} at row {bad[0]}, "
                                  "expected 0/1")
            out[key] = flags.astype(bool)
    for key in ("observations", "next_observations", "actions", "rewards"):
        if key not in out:
            continue
        with np.errstate(over="ignore"):  # a value past float32's range: inf, refused below
            value = out[key].astype(np.float32)
        finite = np.isfinite(value)
        if not finite.all():
            row = int(np.argwhere(~finite)[0][0])
            raise _fail(path, f"key '{key}' has a non-finite value at row {row}")
        out[key] = value
    if "next_observations" in out and out["next_observations"].shape != out["observations"].shape:
        raise _fail(path, f"key 'next_observations' has shape {out['next_observations'].shape}, "
                          f"'observations' has {out['observations'].shape}")
    for key, dim in (("observations", obs_dim), ("actions", act_dim)):
        if dim is not None and out[key].shape[1] != dim:
            raise _fail(path, f"key '{key}' has {out[key].shape[1]} columns, the environment "
                              f"expects {dim}")
    if action_bound is not None:
        # Stored float32 actions may sit a rounding error past the bound.
        outside = np.abs(out["actions"]) > action_bound * (1 + 1e-5)
        if outside.any():
            row, col = np.argwhere(outside)[0]
            raise _fail(path, f"key 'actions' has value {out['actions'][row, col]:.6g} at row "
                              f"{row}, outside the action space [-{action_bound:g}, "
                              f"{action_bound:g}]")
    return out


def _final_timesteps(rows: Rows, max_episode_steps: int) -> np.ndarray:
    """D4RL's ``final_timestep`` for rows 0..N-2: ``timeouts``, or its step-counter fallback."""
    n = len(rows["observations"])
    if "timeouts" in rows:
        return rows["timeouts"][: n - 1].copy()
    terminals = rows["terminals"]
    final = np.zeros(n - 1, dtype=bool)
    episode_step = 0
    for i in range(n - 1):
        final[i] = episode_step == max_episode_steps - 1
        if final[i]:
            episode_step = 0
            continue
        if terminals[i]:
            episode_step = 0
        episode_step += 1  # D4RL counts a terminal row as step 0 and then increments.
    return final


def qlearning_view(rows: Rows, max_episode_steps: int = 1000) -> Rows:
    """D4RL ``qlearning_dataset(env, terminate_on_end=False)``, vectorised."""
    keep = ~_final_timesteps(rows, max_episode_steps)
    observations = rows["observations"]
    n_kept = int(keep.sum())
    return {
        "observations": observations[:-1][keep],
        "actions": rows["actions"][:-1][keep],
        "rewards": rows["rewards"][:-1][keep],
        "next_observations": observations[1:][keep],
        "terminals": rows["terminals"][:-1][keep].astype(np.float32),
        "timeouts": np.zeros(n_kept, dtype=np.float32),
    }


def transitions_view(rows: Rows) -> Rows:
    """Every row as a transition, timeouts kept as truncations.

    Files without ``next_observations`` (D4RL AntMaze) take the next observation from the
    following row; there the rows flagged ``timeouts`` and the last row have no known successor
    and are dropped.
    """
    timeouts = rows.get("timeouts", np.zeros(len(rows["observations"]), dtype=bool))
    if "next_observations" in rows:
        keep = slice(None)
        next_observations = rows["next_observations"]
    else:
        keep = np.append(~timeouts[:-1], False)
        next_observations = np.append(rows["observations"][1:], rows["observations"][-1:], axis=0)
    return {
        "observations": rows["observations"][keep],
        "actions": rows["actions"][keep],
        "rewards": rows["rewards"][keep],
        "next_observations": next_observations[keep],
        "terminals": rows["terminals"][keep].astype(np.float32),
        "timeouts": timeouts[keep].astype(np.float32),
    }


def infer_timeouts(terminals: np.ndarray, max_episode_steps: int,
                   ends_at_terminals: bool = True, cuts: np.ndarray | None = None) -> np.ndarray:
    """Time-limit ends for a file without ``timeouts`` (old D4RL v0 files).

    A row is a timeout when it is the ``max_episode_steps``-th row since the previous episode
    end and not a terminal; with ``ends_at_terminals=False`` (AntMaze, whose terminals mark the
    goal inside episodes) every ``max_episode_steps``-th row since the previous end. ``cuts``
    are rows known to end an episode without a flag (`unflagged_ends`): they are timeouts, and
    the count restarts after them. Only the ``transitions`` view and the episode returns use
    this; the ``qlearning`` view keeps D4RL's own step counter, quirks included.
    """
    terminals = np.asarray(terminals, dtype=bool)
    cuts = np.zeros_like(terminals) if cuts is None else np.asarray(cuts, dtype=bool)
    index = np.arange(len(terminals))
    ends = (terminals | cuts) if ends_at_terminals else cuts
    last_end = np.maximum.accumulate(np.where(ends, index, -1))
    start = np.concatenate([[0], last_end[:-1] + 1])
    at_limit = (index - start + 1) % max_episode_steps == 0
    return (at_limit & ~terminals if ends_at_terminals else at_limit) | cuts


def with_timeouts(rows: Rows, max_episode_steps: int = 1000, ends_at_terminals: bool = True,
                  cuts: np.ndarray | None = None) -> Rows:
    """``rows`` with ``timeouts``, inferred by `infer_timeouts` when the file has none (the
    count restarting at ``cuts``, the episode ends its next observations show)."""
    if "timeouts" in rows:
        return rows
    return {**rows, "timeouts": infer_timeouts(rows["terminals"], max_episode_steps,
                                               ends_at_terminals, cuts)}


def unflagged_ends(rows: Rows) -> np.ndarray:
    """Rows that end an episode without a flag: neither terminal nor timeout (if the file has
    them), but their ``next_observations`` is not the following row's observation (D4RL's
    replay files leave some time-limit ends unmarked, its wiki says). Bool (N,), all False for
    a file without ``next_observations``; the last row is never one."""
    if "next_observations" not in rows:
        return np.zeros(len(rows["observations"]), dtype=bool)
    observations, next_observations = rows["observations"], rows["next_observations"]
    flagged = rows["terminals"] | rows.get("timeouts", False)
    jumps = ~np.isclose(next_observations[:-1], observations[1:], rtol=1e-5, atol=1e-6).all(1)
    return np.append(jumps & ~flagged[:-1], False)


def episode_returns(rows: Rows, ends_at_terminals: bool = True) -> np.ndarray:
    """Undiscounted returns of the complete episodes (ended by a terminal or a timeout; by a
    timeout alone with ``ends_at_terminals=False``, for AntMaze, whose files flag every row near
    the goal terminal inside episodes that go on to their time limit)."""
    ends = rows["terminals"].astype(bool) if ends_at_terminals else np.zeros(
        len(rows["terminals"]), dtype=bool)
    if "timeouts" in rows:
        ends = ends | rows["timeouts"].astype(bool)
    end_rows = np.flatnonzero(ends)
    if end_rows.size == 0:
        return np.zeros(0, dtype=np.float64)
    cumulative = np.cumsum(rows["rewards"].astype(np.float64))[end_rows]
    return np.diff(cumulative, prepend=0.0)


def make_view(rows: Rows, view: str, max_episode_steps: int = 1000) -> Rows:
    if view == "qlearning":
        return qlearning_view(rows, max_episode_steps)
    if view == "transitions":
        return transitions_view(rows)
    raise DatasetError(f"unknown dataset view {view!r}; choose one of: {', '.join(VIEWS)}")
