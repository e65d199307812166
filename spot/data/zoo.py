"""The local dataset zoo: D4RL-style datasets generated on gymnasium MuJoCo v5.

Ids are ``zoo/<env>-<level>`` (``zoo/hopper-random``). A dataset is generated on first use and
cached as a D4RL-layout HDF5 file under ``$SPOT_DATA_DIR`` (default ``~/.cache/spot/datasets``).
Collection follows D4RL's ``collect_data.py``: complete episodes only, then truncated to the
requested size; a step that hits the 1000-step limit is a timeout, never a terminal; ``infos/*``
hold the MuJoCo state before the step and the behaviour policy's log-probability.

The recipe (specs/data.md section 8): one SAC run per environment (`train_behavior`), a policy
snapshot and a stochastic evaluation every 10k steps; ``medium`` is 1M stochastic steps of the
first snapshot whose stochastic return is in D4RL's medium band, ``medium-replay`` the run's
replay buffer up to that snapshot (shipped as its actions, which replay into the buffer on
any machine), ``expert`` 1M stochastic steps of the best snapshot
(re-evaluated over 50 episodes, and only at D4RL's expert level: normalised 90 or more; a run
short of it is extended with more steps), ``medium-expert`` medium cut at its last episode end
followed by expert, and ``random`` 1M uniform-random steps. The chosen snapshots are shipped
in ``reproductions/zoo/policies`` with a manifest, so medium, expert, medium-expert and random
regenerate anywhere in minutes.
"""
from __future__ import annotations

import csv
import difflib
import gzip
import hashlib
import io
import json
import math
import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import h5py
import mujoco
import numpy as np
import torch
from tqdm import tqdm

from spot.data.d4rl import HDF5_ERRORS, ROW_KEYS, one_line, write_d4rl_hdf5
from spot.data.dataset import episode_returns
from spot.data.scores import D4RL_REF_SCORES, normalize
from spot.envs import ENVS, env_info
from spot.errors import DatasetError
from spot.paths import REPRODUCTIONS
from spot.runs import atomic_write_bytes, atomic_write_text, make_once

LEVELS = ("random", "medium", "medium-replay", "expert", "medium-expert")
FULL_SIZE = 1_000_000
INFO_KEYS = ("infos/qpos", "infos/qvel", "infos/action_log_probs")
RECIPE_VERSION = 1
LEVEL_SEEDS = {"random": 0, "medium": 1, "expert": 2}
# D4RL's medium datasets average about these stochastic returns (specs/data.md, +-15%).
MEDIUM_BAND = {"halfcheetah": (4000.0, 5000.0), "hopper": (1200.0, 1800.0),
               "walker2d": (2500.0, 3300.0)}
# Shipped behaviour policies and the manifest, in the repository beside the paper specs.
ASSETS = Path(os.environ.get("SPOT_ZOO_ASSETS", REPRODUCTIONS / "zoo"))
MANIFEST = ASSETS / "manifest.json"
_ZOO_ID = re.compile(r"^zoo/([a-z0-9]+)-([a-z-]+)$")

# policy(observation, rng) -> (action, log_probability)
Policy = Callable[[np.ndarray, np.random.Generator], tuple[np.ndarray, float]]


def zoo_dir() -> Path:
    if os.environ.get("SPOT_DATA_DIR"):
        return Path(os.environ["SPOT_DATA_DIR"])
    return Path.home() / ".cache" / "spot" / "datasets"


def zoo_ids() -> list[str]:
    return [f"zoo/{env}-{level}" for env in ENVS for level in LEVELS]


def parse_zoo_id(dataset_id: str) -> tuple[str, str]:
    match = _ZOO_ID.match(dataset_id)
    if not match or match.group(1) not in ENVS or match.group(2) not in LEVELS:
        close = difflib.get_close_matches(dataset_id, zoo_ids(), n=1)
        hint = f"did you mean {close[0]}? " if close else ""
        raise DatasetError(f"unknown zoo dataset {dataset_id!r}; {hint}zoo ids are: "
                           f"{', '.join(zoo_ids())}")
    return match.group(1), match.group(2)


# A variant of the recipe's medium or expert file, never recorded in the manifest and made on
# first use like the recipe's files: the fidelity issue's tests of what in a file makes it
# what it is. ``-std<K>``: collected with the policy's std scaled by K
# (zoo/walker2d-medium-std1.5), the behaviour's spread. ``-sac<S>`` (medium only): collected
# from the first in-band snapshot of another SAC run of the recipe, seeded S
# (zoo/walker2d-medium-sac1, trained by `spot datasets train-behavior walker2d --seed 1`): the
# snapshot the file comes from.
_VARIANT_ID = re.compile(r"^(zoo/[a-z0-9]+-(?:medium|expert))(?:-sac(\d+))?"
                         r"(?:-std(\d+(?:\.\d+)?))?$")


def _variant(dataset_id: str) -> tuple[str, float, int | None]:
    match = _VARIANT_ID.match(dataset_id)
    if match is None or match.group(2) is None and match.group(3) is None:
        return dataset_id, 1.0, None
    scale = 1.0 if match.group(3) is None else float(match.group(3))
    if scale <= 0:
        raise DatasetError(f"{dataset_id}: a std scale must be positive")
    seed = None if match.group(2) is None else int(match.group(2))
    if seed is not None and not match.group(1).endswith("-medium"):
        raise DatasetError(f"{dataset_id}: another SAC run's snapshot (-sac<seed>) is a medium "
                           "variant only")
    if seed == BEHAVIOR_SEED:
        raise DatasetError(f"{dataset_id}: seed {BEHAVIOR_SEED} is the recipe's own SAC run; "
                           f"that file is {match.group(1)}")
    return match.group(1), scale, seed


def split_variant(dataset_id: str) -> tuple[str, float]:
    """(the recipe's id, the std scale): ('zoo/walker2d-medium', 1.5) for
    'zoo/walker2d-medium-std1.5', (dataset_id, 1.0) for a recipe id."""
    recipe_id, scale, _ = _variant(dataset_id)
    return recipe_id, scale


def variant_sac_seed(dataset_id: str) -> int | None:
    """The seed of the SAC run whose snapshot a ``-sac<seed>`` variant comes from."""
    return _variant(dataset_id)[2]


def is_variant(dataset_id: str) -> bool:
    return _variant(dataset_id)[0] != dataset_id


def zoo_path(dataset_id: str, size: int | None = None) -> Path:
    recipe_id, std_scale, sac_seed = _variant(dataset_id)
    family, level = parse_zoo_id(recipe_id)
    suffix = ("" if sac_seed is None else f"-sac{sac_seed}") + (
        "" if std_scale == 1.0 else f"-std{std_scale:g}") + (
        "" if size in (None, FULL_SIZE) else f"-{size}")
    return zoo_dir() / "zoo" / f"{family}-{level}{suffix}.hdf5"


def ensure_zoo(dataset_id: str, size: int | None = None, progress: bool = True) -> Path:
    """The cached file of a zoo dataset, generated first if it is not there yet."""
    return make_once(zoo_path(dataset_id, size),
                     lambda: generate(dataset_id, size, progress=progress))


def zoo_unavailable(dataset_id: str, size: int | None = None) -> str | None:
    """Why zoo dataset ``dataset_id`` cannot be made here, or None when it is cached or can be
    generated: random always; medium and expert from shipped policies; medium-expert from
    those or the cached halves; medium-replay from its shipped actions, or from the SAC run's
    buffer once it holds the medium snapshot's step."""
    family, level = parse_zoo_id(split_variant(dataset_id)[0])
    if zoo_path(dataset_id, size).is_file() or level == "random":
        return None
    if (seed := variant_sac_seed(dataset_id)) is not None:
        try:
            other_run_medium_snapshot(family, seed)
        except DatasetError as error:
            return str(error)
        return None
    train = (f"spot datasets train-behavior {family}, then spot datasets select {family}")
    if level == "medium-replay":
        stop = _medium_replay_rows(family)
        if stop is None:
            return f"no medium snapshot for {family} in the zoo yet ({train})"
        if _action_log(family) is None and _behavior_steps_done(family) < stop:
            return (f"{dataset_id} is not cached and needs the SAC run's buffer up to step "
                    f"{stop:,} (spot datasets train-behavior {family})")
        return None
    halves = ["medium", "expert"] if level == "medium-expert" else [level]
    missing = [half for half in halves if not policy_path(family, half).is_file()
               and not zoo_path(f"zoo/{family}-{half}", size).is_file()]
    if missing:
        return f"no {' and '.join(missing)} policy for {family} in the zoo yet ({train})"
    return None


def _behavior_steps_done(family: str) -> int:
    """How far the SAC behaviour run's saved checkpoint got (0 without one)."""
    run = behavior_run_dir(family)
    if not (run / "checkpoint.pt").is_file():
        return 0
    if (run / "result.json").is_file():
        return _recorded_steps(family)
    # mmap: the step without reading the replay buffer
    return int(torch.load(run / "checkpoint.pt", map_location="cpu", weights_only=False,
                          mmap=True)["step"])


# The SAC run behind each environment's medium, medium-replay and expert datasets: checkpoint,
# deterministic and stochastic evaluation (5 episodes) and a policy snapshot every 10k steps.
BEHAVIOR_STEPS = {"hopper": 1_000_000, "walker2d": 1_000_000, "halfcheetah": 3_000_000}
BEHAVIOR_SEED = 0
SNAPSHOT_EVERY = 10_000


def behavior_run_config(family: str, steps: int | None = None,
                        seed: int = BEHAVIOR_SEED) -> dict:
    """The SAC run's config: ``steps`` (default: the recorded run's, else BEHAVIOR_STEPS) is a
    budget, the buffer holds all of it, so a run extended to more steps is the same run.
    ``seed``: the recipe's run is BEHAVIOR_SEED's; another seed's is another run of it."""
    from spot.train import TrainConfig, resolve_config

    steps = steps or _recorded_steps(family, seed) or BEHAVIOR_STEPS[family]
    return resolve_config(TrainConfig(
        algo="sac", env=family, online=True, steps=steps, random_steps=10_000,
        buffer_capacity=steps, seed=seed, eval_every=SNAPSHOT_EVERY, eval_episodes=5,
        eval_stochastic=True, snapshot_every=SNAPSHOT_EVERY, checkpoint_every=50_000,
        log_every=SNAPSHOT_EVERY))


def behavior_run_dir(family: str, seed: int = BEHAVIOR_SEED) -> Path:
    return zoo_dir() / "behavior" / (family if seed == BEHAVIOR_SEED else f"{family}-s{seed}")


def _recorded_steps(family: str, seed: int = BEHAVIOR_SEED) -> int | None:
    path = behavior_run_dir(family, seed) / "config.json"
    return json.loads(path.read_text())["train"]["steps"] if path.is_file() else None


def train_behavior(family: str, steps: int | None = None, progress: bool = True,
                   seed: int = BEHAVIOR_SEED) -> dict:
    """Run (or resume) the SAC run of ``family``; its snapshots feed the zoo's datasets.

    ``steps`` more than the run was started with extends it (a finished run goes on from its
    last checkpoint): SAC has no schedule tied to the total, and the buffer never wraps, so
    the extended run is the run that would have been trained to ``steps`` at once. One
    process at a time trains a run; a second is refused.
    """
    from spot.runs import RunDir
    from spot.train import Trainer

    env_info(family)
    run = RunDir(behavior_run_dir(family, seed))
    with run.training():  # around the extension too: it rewrites the run's config
        recorded = _recorded_steps(family, seed)
        config = behavior_run_config(family, steps or recorded, seed)
        if recorded is not None and config["train"]["steps"] != recorded:
            _extend(run, family, config, recorded)
        # A resume checkpoint at every snapshot (the config's 50k names the runs made before):
        # a kill loses at most 10k steps.
        return Trainer(config, run.path, progress, checkpoint_every=SNAPSHOT_EVERY).fit()


def _extend(run, family: str, config: dict, recorded: int) -> None:
    """Re-point run ``run`` (trained for ``recorded`` steps) at the budget of ``config``:
    config.json and the checkpoint take the new config's hash, result.json goes."""
    from spot.runs import atomic_torch_save, run_hash

    steps = config["train"]["steps"]
    old = {k: v for k, v in json.loads(run.config_path.read_text()).items() if k != "hash"}
    extended = old | {"train": old["train"] | {"steps": steps, "buffer_capacity": steps}}
    digest = run_hash(config)
    if run_hash(extended) != digest:  # by hash: settings added later keep old runs' names
        raise DatasetError(f"{run.path} holds a SAC run of another config; move it away first")
    if steps < recorded:
        raise DatasetError(f"{run.path}: the run's budget is {recorded:,} steps; it can be "
                           f"extended, not shortened (asked for {steps:,})")
    # result.json first: a run killed in between must not look finished at the new budget
    # (rerunning the same command completes the extension).
    run.result_path.unlink(missing_ok=True)
    if run.checkpoint_path.is_file():
        state = torch.load(run.checkpoint_path, map_location="cpu", weights_only=False)
        state["hash"] = digest
        atomic_torch_save(run.checkpoint_path, state)
    atomic_write_text(run.config_path,
                      json.dumps({"hash": digest, **config}, indent=2, sort_keys=True) + "\n")
    print(f"{family}: SAC run extended from {recorded:,} to {steps:,} steps")


def uniform_random_policy(act_dim: int, max_action: float) -> Policy:
    log_prob = -act_dim * float(np.log(2 * max_action))

    def act(observation: np.ndarray, rng: np.random.Generator):
        return rng.uniform(-max_action, max_action, act_dim).astype(np.float32), log_prob

    return act


def rollout(env: gym.Env, policy: Policy, size: int, seed: int,
            progress: bool = True, description: str = "") -> dict[str, np.ndarray]:
    """``size`` rows of complete episodes in D4RL's layout (the last episode cut at ``size``).

    Episode i is reset with seed ``seed + i`` (Minari's convention); actions draw from
    ``numpy.random.default_rng(seed)``.
    """
    rng = np.random.default_rng(seed)
    data = env.unwrapped.data
    columns: dict[str, list] = {key: [] for key in (
        "observations", "next_observations", "actions", "rewards", "terminals", "timeouts",
        *INFO_KEYS)}
    rows = 0
    episode = 0
    with tqdm(total=size, desc=description, unit="step", disable=not progress,
              mininterval=1.0) as bar:
        while rows < size:
            observation, _ = env.reset(seed=seed + episode)
            episode_rows: dict[str, list] = {key: [] for key in columns}
            done = False
            while not done:
                action, log_prob = policy(observation, rng)
                qpos, qvel = data.qpos.copy(), data.qvel.copy()
                next_observation, reward, terminated, truncated, _ = env.step(action)
                # D4RL's collect_data: hitting the time limit is a timeout, not a terminal.
                values = (observation, next_observation, action, reward,
                          terminated and not truncated, truncated, qpos, qvel, log_prob)
                for key, value in zip(columns, values, strict=True):
                    episode_rows[key].append(value)
                observation = next_observation
                done = terminated or truncated
            for key in columns:
                columns[key].extend(episode_rows[key])
            added = len(episode_rows["rewards"])
            bar.update(min(added, size - rows))
            rows += added
            episode += 1
    dtypes = {"terminals": bool, "timeouts": bool}
    return {key: np.asarray(values[:size], dtype=dtypes.get(key, np.float32))
            for key, values in columns.items()}


class FixedOrderMLP:
    """A ReLU MLP's forward pass for one input, in float64, from elementwise IEEE operations
    in one fixed order: each product rounded once, each output's products summed as a binary
    tree over the inputs (padded with zeros to a power of two), then the bias.

    A BLAS library picks its kernels, and with them the order of its sums, by CPU (MKL has
    branches for AVX-512, AVX2 and other vendors' CPUs; OpenBLAS one per core type), so its
    float64 results differ in the last bits between machines, and a rollout's float32 action
    then rounds the other way every few million steps (measured: MKL's compatible branch moves
    these policies' outputs by up to 8e-12, about 0.1 to 2 changed actions per 1M-row file).
    Elementwise additions and multiplications round the same on every IEEE machine.
    """

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray]]):
        self.layers = []
        for weight, bias in layers:  # weight (in, out)
            padded = np.zeros((1 << (len(weight) - 1).bit_length(), weight.shape[1]))
            padded[:len(weight)] = weight
            self.layers.append((padded, np.asarray(bias, dtype=np.float64)))

    def __call__(self, x: np.ndarray) -> np.ndarray:
        for i, (weight, bias) in enumerate(self.layers):
            inputs = np.zeros(len(weight))
            inputs[:len(x)] = x
            terms = weight * inputs[:, None]
            while len(terms) > 1:
                half = len(terms) // 2
                terms = terms[:half] + terms[half:]
            x = terms[0] + bias
            if i < len(self.layers) - 1:
                x = np.maximum(x, 0.0)
        return x


def _softplus(x: float) -> float:
    return max(x, 0.0) + math.log1p(math.exp(-abs(x)))


class SnapshotPolicy:
    """A SAC policy snapshot acting stochastically, its noise drawn from numpy's generator so a
    collection is a pure function of (snapshot, seed).

    Collection runs the network through `FixedOrderMLP` and the squashing through Python's
    math (the C library's exp, tanh and log, not numpy's vectorised ones, which differ by CPU
    in the last bit), and rounds only the action to float32: in a chaotic simulator one
    different bit changes every later step, so this is what lets any x86-64 machine with the
    same library versions regenerate a file bit for bit. ``batch_mode`` and ``batch_sample``
    (evaluations, not collection) use the torch network.
    """

    def __init__(self, path: Path, family: str, std_scale: float = 1.0):
        """``std_scale``: the policy's Gaussian std (before the tanh) multiplied by it, for
        a variant file (`split_variant`); 1 is the recipe's."""
        from spot.nets import MemberLinear
        from spot.sac import LOG_STD_MAX, LOG_STD_MIN, SACConfig, TanhGaussianActor

        self.info = env_info(family)
        with torch.random.fork_rng(devices=[]):  # initialisation must not move the caller's RNG
            self.actor = TanhGaussianActor(1, self.info.obs_dim, self.info.act_dim,
                                           self.info.max_action, SACConfig().hidden)
        self.actor.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
        self.actor.double().eval()
        self.network = FixedOrderMLP([
            (layer.weight[0].detach().numpy(), layer.bias[0, 0].detach().numpy())
            for layer in self.actor.net.net if isinstance(layer, MemberLinear)])
        self.log_std_bounds = LOG_STD_MIN, LOG_STD_MAX
        if std_scale <= 0:
            raise DatasetError(f"std_scale must be positive, got {std_scale}")
        self.log_std_shift = math.log(std_scale)

    def __call__(self, observation: np.ndarray, rng: np.random.Generator):
        output = self.network(np.asarray(observation, dtype=np.float64)).tolist()
        act_dim, max_action = self.info.act_dim, self.info.max_action
        noise = rng.standard_normal(act_dim).tolist()
        action = np.empty(act_dim, dtype=np.float32)
        log_prob = -act_dim * math.log(max_action)
        for i, (mean, log_std, z) in enumerate(zip(output[:act_dim], output[act_dim:], noise,
                                                   strict=True)):
            log_std = min(max(log_std, self.log_std_bounds[0]), self.log_std_bounds[1])
            log_std += self.log_std_shift
            u = mean + math.exp(log_std) * z
            action[i] = max_action * math.tanh(u)
            # log N(u; mean, std) - log |d tanh(u) / du|, as TanhGaussianActor.sample
            log_prob += (-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi)
                         - 2 * (math.log(2) - u - _softplus(-2 * u)))
        return action, log_prob

    def batch_mode(self, observations: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            obs = torch.as_tensor(observations, dtype=torch.float64)
            return self.actor.mode(obs).float().numpy()

    def batch_sample(self, observations: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            obs = torch.as_tensor(observations, dtype=torch.float64)
            return self.actor.sample(obs)[0].float().numpy()


def content_checksum(path: Path) -> str:
    """SHA-256 over every array of an HDF5 file (names, dtypes, shapes, bytes), sorted by
    name: equal for equal data, whatever HDF5's own bookkeeping writes. A damaged array, also
    one no view reads (``infos/qpos``), is a `DatasetError` naming it."""
    digest = hashlib.sha256()
    name = None
    try:
        with h5py.File(path, "r") as handle:
            names = []
            handle.visititems(lambda key, node: names.append(key)
                              if isinstance(node, h5py.Dataset) else None)
            for name in sorted(names):
                value = np.asarray(handle[name][()])
                digest.update(f"{name}:{value.dtype.str}:{value.shape}".encode())
                digest.update(value.tobytes() if value.dtype.kind != "O"
                              else repr(value).encode())
    except HDF5_ERRORS as error:
        where = f"key '{name}' cannot be read" if name else "damaged HDF5 file"
        raise DatasetError(f"{path}: {where} ({one_line(error)})") from None
    return digest.hexdigest()


def dataset_stats(arrays: dict[str, np.ndarray], family: str) -> dict:
    returns = episode_returns(arrays)
    ref_min, ref_max = D4RL_REF_SCORES[family]
    stats = {"rows": int(len(arrays["rewards"])), "episodes": int(returns.size),
             "terminals": int(np.sum(arrays["terminals"])),
             "timeouts": int(np.sum(arrays["timeouts"]))}
    if returns.size:
        stats |= {"return_mean": float(returns.mean()), "return_std": float(returns.std()),
                  "return_min": float(returns.min()), "return_max": float(returns.max()),
                  "normalized_score": float(normalize(returns.mean(), ref_min, ref_max))}
    return stats


def read_manifest() -> dict:
    if MANIFEST.is_file():
        return json.loads(MANIFEST.read_text())
    return {"recipe_version": RECIPE_VERSION, "envs": {}, "datasets": {}}


def write_manifest(manifest: dict) -> None:
    MANIFEST.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(MANIFEST, json.dumps(manifest, indent=2, sort_keys=True) + "\n")


def policy_path(family: str, level: str) -> Path:
    return ASSETS / "policies" / f"{family}-{level}.pt"


def _behavior_metrics(family: str, seed: int = BEHAVIOR_SEED) -> list[dict]:
    path = behavior_run_dir(family, seed) / "metrics.csv"
    if not path.is_file():
        option = "" if seed == BEHAVIOR_SEED else f" --seed {seed}"
        raise DatasetError(f"{family}: no SAC behaviour run at {path.parent} "
                           f"(run: spot datasets train-behavior {family}{option})")
    with open(path) as handle:
        return [row for row in csv.DictReader(handle) if row.get("eval_stochastic_return")]


def other_run_medium_snapshot(family: str, seed: int) -> tuple[int, Path]:
    """(step, path) of the first snapshot of SAC run ``seed`` whose 5-episode stochastic return
    lies in the medium band: the recipe's medium selection, on another run."""
    low, high = MEDIUM_BAND[family]
    rows = _behavior_metrics(family, seed)
    in_band = next((r for r in rows if low <= float(r["eval_stochastic_return"]) <= high), None)
    if in_band is None:
        done = int(rows[-1]["step"]) if rows else 0
        raise DatasetError(f"zoo/{family}-medium-sac{seed}: SAC run {seed} has no snapshot in "
                           f"the medium band {low:g}-{high:g} in its {done:,} steps yet (train "
                           f"on: spot datasets train-behavior {family} --seed {seed} --steps N)")
    step = int(in_band["step"])
    return step, behavior_run_dir(family, seed) / "snapshots" / f"step_{step:08d}.pt"


# The expert snapshot: the best few by their 5-episode training evaluation, evaluated again
# over more episodes (the maximum of hundreds of noisy 5-episode scores flatters its winner),
# and shipped only at D4RL's expert level.
EXPERT_CANDIDATES = 10
EXPERT_EPISODES = 50
EXPERT_MIN_SCORE = 90.0


def _file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def snapshot_return(family: str, path: Path, episodes: int) -> float:
    """Mean stochastic return of a snapshot over ``episodes`` seeded episodes (other seeds
    than the training run's evaluations)."""
    from spot.evaluate import Evaluator

    policy = SnapshotPolicy(path, family)
    evaluator = Evaluator(family, episodes, seeds=[1])
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(1)
            return float(evaluator(policy.batch_sample).mean())
    finally:
        evaluator.close()


# How a manifest's medium policy says the run in the cache is not the run that made it.
OTHER_RUN = "differs from the run that made it"


def medium_from_other_run(entry: dict) -> bool:
    """Whether an env's shipped medium policy came from another SAC run than the cached one."""
    return entry.get("policies", {}).get("medium", {}).get("this_run", "").startswith(OTHER_RUN)


def select_policies(family: str, expert_now: bool = False) -> dict:
    """Pick the medium and expert snapshots of ``family``'s SAC run and ship them.

    medium: the first snapshot whose stochastic return (5 episodes) lies in the D4RL medium
    band. A medium policy shipped already (from an earlier run whose snapshot differs from
    this one's) is kept, as are the datasets made from it; this run's own first in-band
    snapshot then marks where its buffer becomes medium-replay. expert, once the run has
    finished: of the EXPERT_CANDIDATES snapshots with the best 5-episode return, the best over
    EXPERT_EPISODES episodes, shipped only if its D4RL-normalised score reaches
    EXPERT_MIN_SCORE (otherwise the entry says so, and how to train on). ``expert_now``
    chooses the expert among the snapshots so far, before the run has finished (a run that
    reached the expert level early need not train to its budget).
    """
    rows = _behavior_metrics(family)
    low, high = MEDIUM_BAND[family]
    snapshots = behavior_run_dir(family) / "snapshots"
    manifest = read_manifest()
    entry = manifest["envs"].setdefault(family, {})
    shipped = entry.get("policies", {})
    chosen = {}
    # whether the medium-replay on record came from the run that made the shipped medium policy
    # (entries written before they named their run's snapshot)
    made_it_before = shipped.get("medium", {}).get("this_run") == "made it"
    in_band = next((r for r in rows if low <= float(r["eval_stochastic_return"]) <= high), None)
    medium_step = int(in_band["step"]) if in_band else None
    if "medium" in shipped and policy_path(family, "medium").is_file():
        own = snapshots / f"step_{shipped['medium']['step']:08d}.pt"
        if not own.is_file():  # cannot tell yet whether this run is the one that made it
            medium_step = None
            shipped["medium"]["this_run"] = (f"has not reached step "
                                             f"{shipped['medium']['step']:,} yet")
        elif _file_sha(own) == shipped["medium"]["sha256"]:
            medium_step = shipped["medium"]["step"]
            shipped["medium"]["this_run"] = "made it"
        else:
            shipped["medium"]["this_run"] = (
                f"{OTHER_RUN} (its snapshot at step "
                f"{shipped['medium']['step']:,} has another checksum); the shipped policy and "
                f"its datasets are kept, and medium-replay ends at this run's own first "
                f"in-band snapshot")
            if medium_step is None:  # this run is not at the medium level yet
                entry.pop("medium_replay", None)
                _forget_dataset(manifest, f"zoo/{family}-medium-replay")
    elif in_band is not None:
        chosen["medium"] = in_band
    finished = (behavior_run_dir(family) / "result.json").is_file()
    if "expert" in shipped and policy_path(family, "expert").is_file():
        shipped["expert"]["kept"] = (f"a shipped expert is kept; delete "
                                     f"{policy_path(family, 'expert')} to choose again")
    elif rows and (finished or expert_now):
        expert = _choose_expert(family, rows, snapshots)
        entry["expert_selection"] = expert
        if (expert["normalized_score"] or -np.inf) >= EXPERT_MIN_SCORE:
            chosen["expert"] = next(r for r in rows if int(r["step"]) == expert["step"])
            chosen["expert"]["reevaluated"] = expert
    from spot.runs import RunDir

    segments = RunDir(behavior_run_dir(family)).segments()
    previous = entry.get("behavior_run", {}).get("segments")
    if previous and previous[:1] != segments[:1]:  # another run (known by its first sitting)
        entry.setdefault("earlier_runs", []).append(entry["behavior_run"])
    entry["behavior_run"] = {
        "config": behavior_run_config(family), "steps_trained": int(rows[-1]["step"]) if rows
        else 0, "medium_band": [low, high],
        # The code and machine of each sitting: a rerun repeats the run bit for bit only with
        # the same code, library versions and thread count, segment by segment.
        "segments": segments,
        "selection": f"medium: first snapshot whose 5-episode stochastic return is in the "
                     f"band; expert: of the {EXPERT_CANDIDATES} snapshots with the best "
                     f"5-episode stochastic return, the best over {EXPERT_EPISODES} episodes, "
                     f"if its D4RL-normalised score is at least {EXPERT_MIN_SCORE:g}"}
    checkpoint = behavior_run_dir(family) / "checkpoint.pt"
    if medium_step is not None and checkpoint.is_file():
        # The medium-replay on record is this run's buffer only if it ends at this run's
        # medium step and the run's snapshot there is the one it was recorded with.
        own = snapshots / f"step_{medium_step:08d}.pt"
        own_sha = _file_sha(own) if own.is_file() else None
        recorded = entry.get("medium_replay", {})
        recorded_sha = recorded.get("snapshot_sha256") or (
            shipped["medium"]["sha256"] if made_it_before
            and recorded.get("rows") == shipped["medium"]["step"] else None)
        if recorded and (recorded.get("rows") != medium_step
                         or None not in (recorded_sha, own_sha) and recorded_sha != own_sha):
            _forget_dataset(manifest, f"zoo/{family}-medium-replay")  # another run's buffer
        shipped_actions = entry.get("medium_replay", {}).get("actions")
        state = torch.load(checkpoint, map_location="cpu", weights_only=False)
        rate = state["step"] / max(state["elapsed_s"], 1e-9)
        entry["medium_replay"] = {
            "rows": medium_step, "snapshot_sha256": own_sha,
            "behavior_steps_per_s": round(rate, 1),
            "how": f"the buffer's first {medium_step} rows are the dataset; once recorded "
                   f"(spot datasets generate zoo/{family}-medium-replay --record), its actions "
                   f"are shipped and replay into those rows anywhere. A SAC rerun repeats the "
                   f"buffer bit for bit only with the same code (behavior_run.segments), "
                   f"library versions, thread count and CPU kind (torch picks kernels by the "
                   f"CPU's vector instructions): otherwise it is another run of the recipe, "
                   f"whose own file replaces the recorded one",
            "estimated_hours": round(medium_step / rate / 3600, 2)}
        if shipped_actions is not None:
            entry["medium_replay"]["actions"] = shipped_actions
    for level, row in chosen.items():
        step = int(row["step"])
        target = policy_path(family, level)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(snapshots / f"step_{step:08d}.pt", target)
        entry.setdefault("policies", {})[level] = {
            "file": str(target.relative_to(ASSETS)), "step": step, "sha256": _file_sha(target),
            "stochastic_return_5ep": float(row["eval_stochastic_return"]),
            "deterministic_return_5ep": float(row["eval_return"]),
            "stochastic_score_5ep": float(row["eval_stochastic_score"])} | (
            {"stochastic_return_reevaluated": row["reevaluated"]["return"],
             "episodes_reevaluated": EXPERT_EPISODES} if "reevaluated" in row else {})
    write_manifest(manifest)
    return entry


def _forget_dataset(manifest: dict, dataset_id: str) -> None:
    """Drop a dataset whose recipe input changed: its manifest entry, its cached file and
    (medium-replay) its shipped actions."""
    family, level = parse_zoo_id(dataset_id)
    actions = None
    if level == "medium-replay":
        actions = manifest["envs"].get(family, {}).get("medium_replay", {}).pop("actions", None)
        action_log_path(family).unlink(missing_ok=True)
    if (manifest["datasets"].pop(dataset_id, None) is not None or actions is not None
            or zoo_path(dataset_id).is_file()):
        print(f"{dataset_id}: its source changed; the cached file, shipped actions and "
              f"manifest entry are dropped (regenerate it)")
    zoo_path(dataset_id).unlink(missing_ok=True)


def _choose_expert(family: str, rows: list[dict], snapshots: Path) -> dict:
    ranked = sorted(rows, key=lambda r: float(r["eval_stochastic_return"]), reverse=True)
    candidates = [int(r["step"]) for r in ranked
                  if (snapshots / f"step_{int(r['step']):08d}.pt").is_file()][:EXPERT_CANDIDATES]
    if not candidates:
        return {"step": None, "normalized_score": None,
                "verdict": f"not shipped: no snapshots in {snapshots}"}
    returns = {step: snapshot_return(family, snapshots / f"step_{step:08d}.pt",
                                     EXPERT_EPISODES) for step in candidates}
    best = max(returns, key=returns.get)
    ref_min, ref_max = D4RL_REF_SCORES[family]
    score = float(normalize(returns[best], ref_min, ref_max))
    verdict = ("shipped" if score >= EXPERT_MIN_SCORE else
               f"not shipped: below {EXPERT_MIN_SCORE:g}; train on with spot datasets "
               f"train-behavior {family} --steps N (N above {int(rows[-1]['step']):,})")
    return {"step": best, "return": returns[best], "normalized_score": score,
            "candidates": {str(k): v for k, v in returns.items()}, "verdict": verdict}


def _require_policy(dataset_id: str, family: str, level: str) -> Path:
    path = policy_path(family, level)
    if not path.is_file():
        raise DatasetError(f"{dataset_id}: no shipped {level} policy for {family} at {path} "
                           f"(train it: spot datasets train-behavior {family}, then "
                           f"spot datasets select {family})")
    return path


def _collect(family: str, policy: Policy, size: int, seed: int, progress: bool,
             description: str) -> dict[str, np.ndarray]:
    env = gym.make(env_info(family).gym_id)
    try:
        return rollout(env, policy, size, seed, progress, description)
    finally:
        env.close()


def _medium_replay(dataset_id: str, family: str, size: int | None,
                   progress: bool) -> tuple[dict, dict]:
    """The SAC run's replay buffer up to the medium snapshot (the last ``size`` rows of it):
    replayed from the shipped actions, or, before they are shipped, read from the run."""
    stop = _medium_replay_rows(family)
    start = 0 if size is None or stop is None else max(0, stop - size)
    extra = {"behavior_step": stop, "buffer_rows": [start, stop]}
    if _action_log(family) is not None:
        actions = read_action_log(family)
        if len(actions) != stop:
            raise DatasetError(f"{dataset_id}: the shipped actions hold {len(actions):,} rows, "
                               f"the manifest's medium-replay {stop:,}")
        rows = replay_actions(family, actions, progress, dataset_id)
        return {key: value[start:] for key, value in rows.items()}, extra
    checkpoint = behavior_run_dir(family) / "checkpoint.pt"
    if stop is None or not checkpoint.is_file():
        raise DatasetError(f"{dataset_id}: needs the SAC behaviour run's replay buffer "
                           f"({checkpoint}); regenerate it with: spot datasets train-behavior "
                           f"{family} (it resumes; medium-replay ends at step "
                           f"{stop if stop else '?'})")
    buffer = torch.load(checkpoint, map_location="cpu", weights_only=False)["buffer"]
    if buffer["size"] < stop:
        raise DatasetError(f"{dataset_id}: the behaviour run holds {buffer['size']} steps, "
                           f"the medium snapshot is at step {stop}")
    arrays = {key: value[0, start:stop].numpy() for key, value in buffer["data"].items()}
    return _as_dataset_rows(arrays), extra


def _as_dataset_rows(buffer_rows: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """A replay buffer's float columns with D4RL's boolean terminals and timeouts."""
    return buffer_rows | {key: buffer_rows[key] > 0.5 for key in ("terminals", "timeouts")}


# medium-replay ships as the SAC run's actions: replayed through the run's own environment
# feed, they rebuild its buffer on any machine, while the run itself repeats only where
# torch's kernels sum its gradient steps in the same order (AVX2 CPUs agreed, AVX-512 not).
def action_log_path(family: str) -> Path:
    return ASSETS / "replays" / f"{family}-medium-replay-actions.npy.gz"


def _action_log(family: str) -> dict | None:
    """The manifest's entry for ``family``'s shipped medium-replay actions, if any."""
    return read_manifest()["envs"].get(family, {}).get("medium_replay", {}).get("actions")


def read_action_log(family: str) -> np.ndarray:
    entry, path = _action_log(family), action_log_path(family)
    if not path.is_file():
        raise DatasetError(f"zoo/{family}-medium-replay: its shipped actions {path} are missing")
    if _file_sha(path) != entry["sha256"]:
        raise DatasetError(f"zoo/{family}-medium-replay: {path} has another sha256 than the "
                           f"manifest's")
    with gzip.open(path, "rb") as handle:
        return np.load(io.BytesIO(handle.read()), allow_pickle=False)


def write_action_log(family: str, actions: np.ndarray) -> dict:
    """Ship ``actions`` as ``family``'s medium-replay: the same bytes for the same actions."""
    raw = io.BytesIO()
    np.save(raw, np.ascontiguousarray(actions, dtype=np.float32), allow_pickle=False)
    packed = io.BytesIO()
    with gzip.GzipFile(fileobj=packed, mode="wb", compresslevel=9, mtime=0) as handle:
        handle.write(raw.getvalue())
    path = action_log_path(family)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, packed.getvalue())
    return {"file": str(path.relative_to(ASSETS)), "sha256": _file_sha(path),
            "rows": int(len(actions))}


def replay_actions(family: str, actions: np.ndarray, progress: bool = True,
                   description: str = "") -> dict[str, np.ndarray]:
    """The rows the SAC behaviour run's environment gave for its ``actions``: the trainer's
    `EnvironmentFeed` (the same reset seeds, time limit and float32 casts) stepped with them,
    into a buffer like the run's."""
    from spot.normalization import StateNormalizer
    from spot.online import EnvironmentFeed, ReplayBuffer

    info = env_info(family)
    buffer = ReplayBuffer(1, len(actions), info.obs_dim, info.act_dim, torch.device("cpu"))
    identity = StateNormalizer.from_observations(np.zeros((1, info.obs_dim), np.float32),
                                                 enabled=False)  # as the SAC run's
    feed = EnvironmentFeed(family, [BEHAVIOR_SEED], buffer, identity)
    try:
        for action in tqdm(actions, desc=description, unit="step", disable=not progress,
                           mininterval=1.0):
            feed.step(action[None])
    finally:
        feed.close()
    return _as_dataset_rows(buffer.rows(0, len(actions)))


def _medium_replay_rows(family: str) -> int | None:
    """Where the behaviour run's buffer ends as medium-replay: its first in-band snapshot
    (the shipped medium policy's step when this run made it)."""
    entry = read_manifest()["envs"].get(family, {})
    if "medium_replay" in entry:
        return entry["medium_replay"]["rows"]
    medium = entry.get("policies", {}).get("medium")
    return medium["step"] if medium else None


def _medium_expert(family: str, size: int | None, progress: bool) -> tuple[dict, dict]:
    """D4RL's stitch_dataset: medium cut after its last episode end, then expert, <= 2x size."""
    parts = []
    for level in ("medium", "expert"):
        path = ensure_zoo(f"zoo/{family}-{level}", size, progress)
        with h5py.File(path, "r") as handle:  # rows and D4RL's infos/*, as stitch_dataset
            parts.append({key: handle[key][()] for key in (*ROW_KEYS, *INFO_KEYS)
                          if key in handle})
    medium, expert = parts
    ends = np.flatnonzero(medium["terminals"] | medium["timeouts"])
    cut = int(ends[-1]) + 1 if ends.size else 0
    cap = 2 * (size or FULL_SIZE)
    arrays = {key: np.concatenate([medium[key][:cut], expert[key]])[:cap] for key in medium}
    policies = read_manifest()["envs"].get(family, {}).get("policies", {})
    steps = {f"{level}_behavior_step": policies[level]["step"] for level in ("medium", "expert")
             if level in policies}
    return arrays, {"medium_rows": cut, **steps}


def generate(dataset_id: str, size: int | None = None, progress: bool = True) -> Path:
    """Generate zoo dataset ``dataset_id`` (``size`` rows; 1M by default) into the cache;
    a variant id (`split_variant`) collects with the policy's std scaled."""
    recipe_id, std_scale, sac_seed = _variant(dataset_id)
    family, level = parse_zoo_id(recipe_id)
    if size is not None and size < 2:
        raise DatasetError(f"{dataset_id}: size must be at least 2, got {size}")
    rows = FULL_SIZE if size is None else size
    info = env_info(family)
    extra: dict = {}
    if level == "random":
        arrays = _collect(family, uniform_random_policy(info.act_dim, info.max_action), rows,
                          LEVEL_SEEDS[level], progress, dataset_id)
        recipe = "uniform random policy"
    elif level in ("medium", "expert"):
        if sac_seed is None:
            path = _require_policy(dataset_id, family, level)
            step = read_manifest()["envs"][family]["policies"][level]["step"]
        else:
            step, path = other_run_medium_snapshot(family, sac_seed)
        arrays = _collect(family, SnapshotPolicy(path, family, std_scale), rows,
                          LEVEL_SEEDS[level], progress, dataset_id)
        recipe = f"stochastic rollouts of the SAC {level} snapshot"
        if sac_seed is not None:
            recipe += f" of SAC run {sac_seed} (another run of the recipe), at step {step:,}"
            extra = {"sac_seed": sac_seed}
        if std_scale != 1.0:
            recipe += f", its std multiplied by {std_scale:g}"
            extra |= {"std_scale": std_scale}
        extra |= {"behavior_step": step, "policy_sha256": _file_sha(path)}
    elif level == "medium-replay":
        arrays, extra = _medium_replay(dataset_id, family, size, progress)
        recipe = "replay buffer of the SAC run up to the medium snapshot"
    else:
        arrays, extra = _medium_expert(family, size, progress)
        recipe = "medium cut at its last episode end, then expert, capped at 2x size"
    stats = dataset_stats(arrays, family)
    metadata = {
        "source": "zoo", "dataset_id": dataset_id, "env_id": info.gym_id, "level": level,
        "recipe": f"D4RL recipe v{RECIPE_VERSION}: {recipe}", "recipe_version": RECIPE_VERSION,
        "size": stats["rows"], **_seeds(level),
        "gymnasium_version": gym.__version__, "mujoco_version": mujoco.__version__,
        "numpy_version": np.__version__, "torch_version": torch.__version__,
        "behavior_return_mean": stats.get("return_mean", float("nan")),
        "behavior_episodes": stats["episodes"], **extra}
    path = zoo_path(dataset_id, size)
    write_d4rl_hdf5(path, arrays, metadata)
    return path


def _seeds(level: str) -> dict:
    """The seeds a level's file comes from: its rollouts' (random, medium, expert), the SAC
    run's (medium-replay, the run's own buffer), or both halves' (medium-expert)."""
    if level in LEVEL_SEEDS:
        return {"seed": LEVEL_SEEDS[level]}
    if level == "medium-replay":
        return {"seed": BEHAVIOR_SEED, "seed_of": "the SAC behaviour run"}
    return {"medium_seed": LEVEL_SEEDS["medium"], "expert_seed": LEVEL_SEEDS["expert"]}


def _file_stats(dataset_id: str) -> dict:
    """A cached zoo file's manifest statistics and checksum, read from the file (what
    `record` writes and `verify` checks)."""
    family, _ = parse_zoo_id(dataset_id)
    path = zoo_path(dataset_id)
    with h5py.File(path, "r") as handle:
        arrays = {key: handle[key][()] for key in ROW_KEYS if key in handle}
    return dataset_stats(arrays, family) | {"checksum": content_checksum(path)}


def record(dataset_id: str, progress: bool = False) -> dict:
    """Add a generated full-size dataset's statistics and checksum to the manifest; a
    medium-replay file's actions are shipped too, once replaying them gives the file."""
    entry = _file_stats(dataset_id) | {"made_on": _made_on()}
    family, level = parse_zoo_id(dataset_id)
    actions = _ship_actions(dataset_id, family, progress) if level == "medium-replay" else None
    manifest = read_manifest()
    if actions is not None:
        manifest["envs"][family]["medium_replay"]["actions"] = actions
    previous = manifest["datasets"].get(dataset_id, {})
    if previous.get("checksum") not in (None, entry["checksum"]):
        entry["replaces"] = {key: previous[key] for key in ("checksum", "made_on")
                             if key in previous}
    manifest["datasets"][dataset_id] = entry
    manifest["versions"] = {"gymnasium": gym.__version__, "mujoco": mujoco.__version__,
                            "numpy": np.__version__, "torch": torch.__version__}
    write_manifest(manifest)
    return entry


def _ship_actions(dataset_id: str, family: str, progress: bool) -> dict:
    """Write the actions of cached ``dataset_id`` (a medium-replay file) as its shipped
    actions, after checking that replaying them gives every array of the file."""
    with h5py.File(zoo_path(dataset_id), "r") as handle:
        arrays = {key: handle[key][()] for key in ROW_KEYS}
    stop = _medium_replay_rows(family)
    if len(arrays["actions"]) != stop:
        raise DatasetError(f"{dataset_id}: the cached file holds {len(arrays['actions']):,} "
                           f"rows, the manifest's medium-replay {stop:,}")
    replayed = replay_actions(family, arrays["actions"], progress, f"{dataset_id} (replay)")
    differ = [key for key in ROW_KEYS if not np.array_equal(replayed[key], arrays[key])]
    if differ:
        raise DatasetError(f"{dataset_id}: replaying the file's actions does not give its "
                           f"{', '.join(differ)}; its actions are not shipped")
    return write_action_log(family, arrays["actions"])


def _made_on() -> dict:
    """Where a file was made: the code and the CPU (a rollout's floats round by the CPU's
    vector instructions, so another CPU kind can make another file of the same recipe)."""
    from spot.machine import LOADED_COMMIT, machine

    here = machine()
    return {"commit": LOADED_COMMIT} | {key: here[key] for key in ("processor", "cpu_capability")}


def verify(progress: bool = True) -> list[str]:
    """Check the shipped behaviour policies' and medium-replay actions' checksums, and
    recompute checksum and statistics of every cached full-size file in the manifest;
    returns one line per problem (empty when all agree)."""
    problems = []
    manifest = read_manifest()
    for family, entry in sorted(manifest["envs"].items()):
        shipped = {f"{level} policy": policy
                   for level, policy in sorted(entry.get("policies", {}).items())}
        if "actions" in entry.get("medium_replay", {}):
            shipped["medium-replay actions"] = entry["medium_replay"]["actions"]
        for what, asset in shipped.items():
            path = ASSETS / asset["file"]
            sha = _file_sha(path) if path.is_file() else None
            if sha is None:
                problems.append(f"{family} {what}: {path} is missing")
            elif sha != asset["sha256"]:
                problems.append(f"{family} {what}: {path} has sha256 {sha[:12]}…, "
                                f"manifest says {asset['sha256'][:12]}…")
    for dataset_id, expected in sorted(manifest["datasets"].items()):
        path = zoo_path(dataset_id)
        if not path.is_file():
            continue
        actual = _file_stats(dataset_id)
        _, level = parse_zoo_id(dataset_id)
        differ = [key for key, value in expected.items() if key in actual and not (
            actual[key] == value or isinstance(value, float) and np.isclose(value, actual[key]))]
        if differ == ["checksum"]:
            from spot.machine import cpu_label

            made_on, here = expected.get("made_on", {}), _made_on()
            recorded_on = cpu_label(made_on) or "a machine the manifest does not name"
            where = f"recorded on {recorded_on}, checked on {cpu_label(here)}"
            if made_on.get("commit") not in (None, here["commit"]):
                where += f" at {here['commit']} (recorded at {made_on['commit']})"
            problems.append(
                f"{dataset_id}: checksum is {actual['checksum'][:12]}…, manifest says "
                f"{expected['checksum'][:12]}…, while its statistics agree to 1e-5: the same "
                f"recipe, its floats rounded differently ({where})" + (
                    "" if level == "medium-replay" else
                    f"; a file collected before 2026-12-16, when the policy's sums took one "
                    f"fixed order, can differ so: spot datasets generate {dataset_id} "
                    f"remakes it"))
            continue
        problems += [f"{dataset_id}: {key} is {actual[key]}, manifest says {expected[key]}"
                     for key in differ]
    return problems


REFERENCE_EPISODES = 100


def reference_returns(family: str, episodes: int = REFERENCE_EPISODES) -> dict:
    """The zoo's own v5 reference returns: a uniform random policy and the expert snapshot
    (deterministic and stochastic), ``episodes`` seeded episodes each."""
    from spot.evaluate import Evaluator

    info = env_info(family)
    evaluator = Evaluator(family, episodes, seeds=[0])
    rng = np.random.default_rng(0)
    references = {"episodes": episodes, "random": float(evaluator(
        lambda obs: rng.uniform(-info.max_action, info.max_action,
                                (*obs.shape[:-1], info.act_dim))).mean())}
    expert_path = policy_path(family, "expert")
    if expert_path.is_file():
        expert = SnapshotPolicy(expert_path, family)
        torch.manual_seed(0)
        references["expert_deterministic"] = float(evaluator(expert.batch_mode).mean())
        references["expert_stochastic"] = float(evaluator(expert.batch_sample).mean())
    evaluator.close()
    return references


def record_references(family: str) -> dict:
    manifest = read_manifest()
    references = reference_returns(family)
    manifest["envs"].setdefault(family, {})["references"] = references
    write_manifest(manifest)
    return references
