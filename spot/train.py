"""One trainer for every algorithm: gradient steps, evaluation, metrics, checkpoints, resume.

A run is a directory (see `spot.runs`). Training state is checkpointed every ``checkpoint_every``
steps (default: every evaluation) together with the metric rows so far and every RNG state, so a
run killed at any point and restarted with the same config continues from its last checkpoint
and ends with the same metrics, bit for bit, as a run that was never interrupted; ``metrics.csv``
is rewritten at every evaluation and, on resume, from the checkpoint's rows. SIGINT and SIGTERM
(Ctrl-C, `kill`, a scheduler's time limit) are held during the training loop until the step in
progress ends: the run checkpoints there, with its half-logged window, and the signal then does
what it would have done, so such a stop loses nothing; only a kill -9 loses the steps since the
last checkpoint.
Metrics are averaged on the device over ``log_every`` steps; nothing synchronises with the host
in between.
"""
from __future__ import annotations

import contextlib
import csv
import datetime
import hashlib
import io
import random
import signal
import sys
import threading
import time
import zipfile
from functools import partial
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from spot import data
from spot.agents import Batch, algorithm
from spot.config import TrainConfig, config_from_dict, resolve_config  # noqa: F401 - re-exported
from spot.data.scores import D4RL_REF_SCORES, normalize
from spot.envs import ENVS, env_info
from spot.errors import SpotError, python_handles
from spot.evaluate import Evaluator
from spot.machine import LOADED_COMMIT, machine
from spot.normalization import StateNormalizer
from spot.online import BUFFER_FIELDS, EnvironmentFeed, ReplayBuffer
from spot.runs import RunDir, atomic_torch_save, atomic_write_text, warn_damaged


def _rng_state() -> dict:
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(),
             "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: dict) -> None:
    # Generator states are CPU tensors, also when the checkpoint was loaded onto a GPU.
    torch.set_rng_state(state["torch"].cpu())
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.device_count() == len(state["cuda"]):
        # not when the run moved to a machine with other GPUs (or none)
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


AUTOCAST_DTYPES = {"bf16": torch.bfloat16}  # the reduced PRECISIONS; fp32 runs no autocast


def autocast(device: torch.device, precision: str):
    """bfloat16 autocast for "bf16", nothing for "fp32". No weight cache: an update that steps
    an optimiser and then runs the same network again (SAC's actor loss after the critic's
    step) must see the new weights."""
    dtype = AUTOCAST_DTYPES.get(precision)
    return (torch.autocast(device.type, dtype=dtype, cache_enabled=False) if dtype
            else contextlib.nullcontext())


def update_context(device: torch.device, precision: str, agent_config):
    """What each update runs in: `autocast`, and the start of a new CUDA graph step when the
    agent's networks are compiled with mode "reduce-overhead"."""
    if (device.type == "cuda" and getattr(agent_config, "compile", False)
            and getattr(agent_config, "compile_mode", "default") == "reduce-overhead"):
        torch.compiler.cudagraph_mark_step_begin()
    return autocast(device, precision)


def check_device(name: str) -> torch.device:
    """The torch device ``name``, or one line saying why this machine cannot train on it."""
    try:
        device = torch.device(name)
    except RuntimeError:
        raise SpotError(f"unknown device {name!r}; use cpu, cuda or cuda:N") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SpotError(f"device {name!r}: no CUDA GPU is available here (torch "
                        f"{torch.__version__})")
    if device.type == "cuda" and (device.index or 0) >= torch.cuda.device_count():
        raise SpotError(f"device {name!r}: this machine has {torch.cuda.device_count()} GPU(s)")
    return device


PROBE_SEED = 20_221_012


def probe_indices(rows: int, size: int) -> np.ndarray:
    """The rows of a dataset's view every run is probed on: the same for every run, seed and
    implementation (`spot.conventional` probes the same pairs)."""
    return np.sort(np.random.default_rng(PROBE_SEED).choice(rows, min(size, rows),
                                                            replace=False))


@torch.no_grad()
def probe(agent, observations: torch.Tensor, actions: torch.Tensor) -> dict[str, np.ndarray]:
    """Per member: the mean of Q1 on the probe pairs, and the mean squared distance of the
    policy's deterministic action to the pairs' actions (observations normalised, (P, dim))."""
    members = agent.critic.members
    obs = observations.expand(members, *observations.shape)
    acts = actions.expand(members, *actions.shape)
    return {"probe_q": agent.critic.q1(obs, acts).mean(dim=1).cpu().numpy(),
            "probe_action_mse": (agent.act(obs) - acts).pow(2).mean(dim=(1, 2)).cpu().numpy()}


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def _check_env_version(path: Path, env: str, recorded: int | None) -> None:
    """An online run's checkpoint must come from the env's present version (`EnvInfo.version`;
    None: a checkpoint older than the record, taken as it is)."""
    version = env_info(env).version
    if recorded is not None and recorded != version:
        raise SpotError(f"{path}: a run on version {recorded} of env {env}, which is now "
                        f"version {version} (its dynamics, reward or observation changed); move "
                        "the run directory away to start over")


@contextlib.contextmanager
def held_stop_signals():
    """Hold SIGINT and SIGTERM: a signal that arrives inside the block is noted in the list
    it yields, not acted on, and said so on standard error; when the block ends, the first
    one noted is raised again under the handler that was in place before (a
    KeyboardInterrupt, the CLI's stop, a host's own handler, or the end of the process, as
    that signal would have done). A second signal is not held: it puts the handlers back and
    acts at once (a step stuck in a simulator or on a device need not wait for kill -9). A
    block that ends by an exception ends by that exception, a signal noted or not. Signals
    ignored here (a job started in the background ignores SIGINT) stay ignored; outside the
    main thread, where Python cannot handle signals, the block holds nothing."""
    received: list[int] = []
    previous = {}

    def restore():
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        previous.clear()

    def hold(signum: int, frame) -> None:
        if received:
            restore()
            signal.raise_signal(signum)
            return
        received.append(signum)
        print(f"spot: {signal.Signals(signum).name}: stopping once the step in progress ends "
              "(send it again to stop at once, without a checkpoint of the steps since the "
              "last one)", file=sys.stderr, flush=True)

    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            handler = signal.getsignal(signum)
            if python_handles(handler):
                previous[signum] = handler
                signal.signal(signum, hold)
    try:
        yield received
    finally:
        restore()
    if received:
        signal.raise_signal(received[0])


# What every resume checkpoint holds (a checkpoint is a zip file of torch records).
CHECKPOINT_KEYS = {"hash", "step", "agent", "rows", "normalizer", "diverged_at", "rng",
                   "elapsed_s"}


def read_checkpoint(path: Path, device: torch.device | str, then: str) -> dict | None:
    """A run's resume checkpoint; None if there is none, or, with a warning that names it and
    says what happens ``then``, if it is cut short or damaged. torch.load checks no record's
    CRC (a changed byte in a tensor loads as another number): zipfile checks them all first."""
    if not path.is_file():
        return None
    try:
        with zipfile.ZipFile(path) as archive:
            if (bad := archive.testzip()) is not None:
                raise ValueError(f"its record {bad} fails its CRC check")
        state = torch.load(path, map_location=device, weights_only=False)
        if not isinstance(state, dict) or not CHECKPOINT_KEYS <= state.keys():
            raise ValueError("not a resume checkpoint")
    except OSError:  # unreadable (permissions): not a damaged file
        raise
    except Exception as error:  # noqa: BLE001 - whatever a damaged file makes the readers raise
        warn_damaged(path, f"damaged ({type(error).__name__}: "
                           f"{str(error).splitlines()[0] if str(error) else 'cut short'})", then)
        return None
    return state


def restore_metrics(run: RunDir, result: dict) -> None:
    """A finished run's ``metrics.csv`` as the run wrote it: if it is missing, or not the file
    whose checksum ``result.json`` records, it is named in a warning and rebuilt from the
    run's last checkpoint (which holds the rows); without a sound one, moved aside to
    ``metrics.csv.damaged``, never read as the run's metrics. Runs recorded before results
    kept the checksum are left as they are."""
    expected = result.get("metrics_sha256")
    if expected is None:
        return
    try:
        if hashlib.sha256(run.metrics_path.read_bytes()).hexdigest() == expected:
            return
        why = "damaged, not the file the run finished with (its checksum in result.json)"
    except FileNotFoundError:
        why = "missing from a finished run"
    state = read_checkpoint(run.checkpoint_path, "cpu", "not trusted to rebuild metrics.csv")
    text = metrics_csv(state["rows"]) if state is not None else None
    if text is not None and hashlib.sha256(text.encode()).hexdigest() == expected:
        warn_damaged(run.metrics_path, why, f"rebuilt from {run.checkpoint_path.name}")
        atomic_write_text(run.metrics_path, text)
    else:
        aside = run.metrics_path.with_name(run.metrics_path.name + ".damaged")
        warn_damaged(run.metrics_path, why, "no sound checkpoint to rebuild it from: "
                     + (f"moved to {aside.name}, " if run.metrics_path.is_file() else "")
                     + "the run's curve is left out of reports")
        with contextlib.suppress(FileNotFoundError):
            run.metrics_path.replace(aside)


def metrics_csv(rows: list[dict]) -> str:
    columns = ["step", "member"]
    for row in rows:
        columns += [key for key in row if key not in columns]
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, restval="", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buffer.getvalue()


class Trainer:
    """Trains one run (K members) into a run directory."""

    def __init__(self, config: dict, run_dir: str | Path, progress: bool = True,
                 pretrain_only: bool = False, checkpoint_every: int | None = None,
                 stop_at: int | None = None):
        """``checkpoint_every`` overrides the config's cadence of resume checkpoints: it says
        how much a kill can lose, not what the run computes (a resume is bit for bit), so it
        is no part of the run's identity. A multiple of ``log_every``, so that the metrics
        rows are the same whatever it is. ``stop_at``: pause the run at that step (also a
        multiple of ``log_every``), checkpointed, to resume later; like a kill there, it
        does not change what the finished run computes."""
        self.config = config
        self.train = config_from_dict(TrainConfig, config["train"], "train config")
        if checkpoint_every is not None and (
                checkpoint_every < 1 or checkpoint_every % self.train.log_every):
            raise SpotError(f"checkpoint_every must be a positive multiple of log_every "
                            f"({self.train.log_every}), got {checkpoint_every}")
        if stop_at is not None and (stop_at < 1 or stop_at % self.train.log_every):
            raise SpotError(f"stop_at must be a positive multiple of log_every "
                            f"({self.train.log_every}), got {stop_at}")
        self.run = RunDir(run_dir)
        self.progress = progress
        self.pretrain_only = pretrain_only
        self.checkpoint_every = checkpoint_every
        self.stop_at = stop_at

    def fit(self) -> dict:
        """Train to the end (or resume and finish); returns the contents of ``result.json``
        ({"status": "paused", "steps": N} when it stopped at ``stop_at``). One process at a
        time trains a run directory: in another, `RunBusy`."""
        created = not self.run.config_path.is_file()
        digest = self.run.claim(self.config)
        # Asked before the guard too: a finished run is read, also where it cannot be written
        # (a read-only checkout), and asked again under it, in case another process just
        # finished it.
        if (finished := self.run.result()) is not None:
            return finished
        try:
            with self.run.training():
                if (finished := self.run.result()) is not None:
                    return finished
                return self._train(digest)
        except BaseException:
            # Failed before its first step (an unknown dataset, an unreadable file, a bad
            # setting): no directory is left behind for a run that never started.
            if created and not self.run.segments_path.is_file():
                self.run.remove_unstarted()
            raise

    def _train(self, digest: str) -> dict:
        t = self.train
        device = check_device(t.device)
        # A zoo dataset is made before the trainer starts (spot.zoo.ensure: the generation
        # package sits above the trainer)
        dataset = data.load(t.dataset, view=t.view, size=t.dataset_size) if t.dataset else None
        family = dataset.family if dataset else t.env
        if dataset is not None and family is None:
            known = ", ".join(ENVS)
            if dataset.env_name:  # its metadata names an env this suite cannot evaluate on
                raise SpotError(f"{dataset.path}: no evaluation environment for "
                                f"{dataset.env_name}; known: {known}")
            raise SpotError(f"{dataset.path}: neither its name nor its metadata names the "
                            "environment it was recorded in; name the file after its D4RL id "
                            f"(hopper-medium-v2.hdf5) or with one of: {known}")
        unflagged = dataset.metadata["unflagged_ends"] if dataset is not None else 0
        if unflagged and t.view == "qlearning":
            rows = "1 row ends" if unflagged == 1 else f"{unflagged} rows end"
            print(f"spot: note: {dataset.path}: {rows} an episode without a terminal or timeout "
                  "(next_observations is not the following row's observation); the qlearning "
                  "view, as D4RL's qlearning_dataset, joins each to the next episode; the "
                  "transitions view (spot train --view transitions) keeps episodes apart",
                  file=sys.stderr)
        env = dataset.env if dataset else t.env  # AntMaze: the dataset's maze's env
        info = env_info(env)
        # Before training: it reads every array of the file, so a damaged one that no view
        # uses stops the run here, not after its last step.
        checksum = data.data_checksum(dataset) if dataset else None
        state = self._checkpoint(digest, dataset, checksum, device)  # None: a fresh start
        if state is not None and dataset is None:
            _check_env_version(self.run.checkpoint_path, t.env, state.get("env_version"))
        # Seeded after loading: generating a zoo dataset on first use draws from the global
        # generators (the snapshot policy's construction), and a cached load does not.
        _seed_everything(t.seed)
        obs_dim, act_dim = info.obs_dim, info.act_dim
        if dataset is not None:
            obs_dim, act_dim = dataset.obs_dim, dataset.act_dim
            ref_scores = (dataset.ref_min_score, dataset.ref_max_score)
        else:
            # an env without D4RL's references (the AntMaze controller's goal-reaching ant): its
            # scores are NaN, its returns what they are
            ref_scores = D4RL_REF_SCORES.get(family, (None, None))
        agent_cls = algorithm(t.algo)
        agent_config = config_from_dict(agent_cls.Config, self.config["agent"])
        agent = agent_cls(agent_config, obs_dim, act_dim, info.max_action, t.members, device)
        normalizer = StateNormalizer.from_observations(
            dataset.observations if dataset else np.zeros((1, obs_dim), np.float32),
            enabled=agent_config.normalize_states and dataset is not None)
        if t.init_from is not None:
            source = torch.load(RunDir(t.init_from).checkpoint_path, map_location=device,
                                weights_only=False)
            agent.load_state_dict(source["agent"])
            normalizer = StateNormalizer.from_state_dict(source["normalizer"])
        elif hasattr(agent, "pretrain") and (self.pretrain_only or state is None):
            # A resumed run's checkpoint holds its behaviour model: no refit, cache or not.
            agent.pretrain(dataset, normalizer, t.member_seeds, self.progress)
        if self.pretrain_only:
            return {"status": "pretrained"}

        feed = None
        if t.online:
            preload = len(dataset) if dataset is not None else 0
            buffer = ReplayBuffer(t.members, t.buffer_capacity or preload + t.steps, obs_dim,
                                  act_dim, device)
            if dataset is not None:  # fine-tuning starts from the whole dataset
                fields = zip(BUFFER_FIELDS, self._to_device(dataset, normalizer, device),
                             strict=True)
                buffer.extend(**{key: value for key, value in fields})
            feed = EnvironmentFeed(env, t.member_seeds, buffer, normalizer,
                                   dataset.env_model if dataset else None)
            sample = partial(buffer.sample, agent_config.batch_size)
        else:
            tensors = self._to_device(dataset, normalizer, device)
            sample = partial(self._sample, tensors, t.members, agent_config.batch_size)
        if t.probe_size:
            rows_probed = torch.as_tensor(probe_indices(len(dataset), t.probe_size),
                                          device=device)
            probe_pairs = (tensors[0][rows_probed], tensors[1][rows_probed])
        evaluator = Evaluator(env, t.eval_episodes, t.member_seeds,
                              dataset.env_model if dataset else None)

        def deterministic(observations: np.ndarray) -> np.ndarray:
            obs = torch.as_tensor(normalizer(observations), device=device)
            return agent.act(obs).cpu().numpy()

        def stochastic(observations: np.ndarray) -> np.ndarray:
            obs = torch.as_tensor(normalizer(observations), device=device)
            return agent.explore(obs).cpu().numpy()

        step, rows, elapsed = 0, [], 0.0
        diverged_at = [None] * t.members
        if state is not None:
            agent.load_state_dict(state["agent"])
            if feed is not None:
                feed.buffer.load_state_dict(state["buffer"])
                feed.load_state_dict(state["feed"])
            step, rows, elapsed = state["step"], state["rows"], state["elapsed_s"]
            diverged_at = state["diverged_at"]
            _set_rng_state(state["rng"])
            # metrics.csv may be ahead of the checkpoint if the run died between the two writes.
            atomic_write_text(self.run.metrics_path, metrics_csv(rows))
        # A run trained over several sittings records each one's code and machine: a resumed
        # run is reproducible only segment by segment.
        self.run.record_segment(step, LOADED_COMMIT, machine())

        # The log window in progress: empty at every checkpoint but one made on a signal
        window = state.get("window", {}) if state is not None else {}
        sums: dict[str, torch.Tensor] = window.get("sums", {})
        counts: dict[str, int] = window.get("counts", {})
        episode_returns: list[float] = window.get("episode_returns", [])
        checkpoint_every = self.checkpoint_every or t.checkpoint_every or t.eval_every
        divergence_q = getattr(agent_config, "divergence_q", t.divergence_threshold)
        name = dataset.name if dataset else f"{t.env} (online)"
        bar = tqdm(total=t.steps, initial=step, disable=not self.progress, unit="step",
                   desc=f"{t.algo} {name}", mininterval=1.0, dynamic_ncols=True)
        started = time.perf_counter() - elapsed
        stop = min(t.steps, self.stop_at or t.steps)

        def save_checkpoint():
            state = {"hash": digest, "step": step, "agent": agent.state_dict(),
                     "rows": rows, "normalizer": normalizer.state_dict(),
                     "diverged_at": diverged_at, "rng": _rng_state(),
                     "elapsed_s": time.perf_counter() - started, "data_checksum": checksum,
                     "env_version": info.version,
                     "window": {"sums": sums, "counts": counts,
                                "episode_returns": episode_returns}}
            if feed is not None:
                state |= {"buffer": feed.buffer.state_dict(), "feed": feed.state_dict()}
            atomic_torch_save(self.run.checkpoint_path, state)

        def stopped_by(signum: int):
            bar.close()
            print(f"spot: {self.run.path}: {signal.Signals(signum).name} at step {step:,}: "
                  "checkpointed there; the same command resumes the run", file=sys.stderr)

        def all_diverged() -> bool:
            return all(d is not None for d in diverged_at)

        with held_stop_signals() as stop_signals:
            while step < stop and not all_diverged():
                learn = True
                if feed is not None:
                    if step < t.random_steps:
                        actions = (torch.rand(t.members, act_dim) * 2 - 1) * info.max_action
                        actions = actions.numpy()
                    else:
                        actions = stochastic(feed.observations[:, None])[:, 0]
                    episode_returns += feed.step(actions)
                    learn = step >= t.random_steps
                if learn:
                    with update_context(device, t.precision, agent_config):
                        metrics = agent.update(sample(), step)
                    for key, value in metrics.items():
                        value = value.float()  # bf16 metrics would lose the sum over a window
                        sums[key] = sums[key] + value if key in sums else value.clone()
                        counts[key] = counts.get(key, 0) + 1
                step += 1
                bar.update(1)
                evaluate = step % t.eval_every == 0 or step == t.steps
                checkpoint = step % checkpoint_every == 0 or step == stop
                if not (evaluate or checkpoint or step % t.log_every == 0):
                    if stop_signals:  # between two log rows: the window goes in the checkpoint
                        save_checkpoint()
                        stopped_by(stop_signals[0])
                        break
                    continue
                means = {key: (sums[key] / counts[key]).cpu().numpy() for key in sums}
                sums.clear()
                counts.clear()
                new_rows = [{"step": step, "member": k}
                            | {key: float(v[k]) for key, v in means.items()}
                            for k in range(t.members)]
                for k in range(t.members):
                    values = np.array([v[k] for v in means.values()])
                    if diverged_at[k] is None and (not np.isfinite(values).all() or abs(
                            means.get("q_mean", np.zeros(t.members))[k]) > divergence_q):
                        diverged_at[k] = step
                newly_diverged = step in diverged_at
                if episode_returns:
                    for row in new_rows:
                        row["train_return"] = float(np.mean(episode_returns))
                    episode_returns.clear()
                if evaluate:
                    self._evaluate(evaluator, deterministic, ref_scores, new_rows, "eval")
                    if t.eval_stochastic:
                        self._evaluate(evaluator, stochastic, ref_scores, new_rows,
                                       "eval_stochastic")
                    if t.probe_size:
                        for key, values in probe(agent, *probe_pairs).items():
                            for row, value in zip(new_rows, values, strict=True):
                                row[key] = float(value)
                    for row, at in zip(new_rows, diverged_at, strict=True):
                        if at is not None and at < step:  # the other members train on (K > 1)
                            for key in [key for key in row if key.startswith("eval")]:
                                del row[key]
                    scores = [r["eval_score"] for r in new_rows if "eval_score" in r]
                    bar.set_postfix(score=f"{np.mean(scores):.1f}" if scores else "diverged")
                if t.snapshot_every and step % t.snapshot_every == 0:
                    snapshots = self.run.path / "snapshots"
                    snapshots.mkdir(exist_ok=True)
                    atomic_torch_save(snapshots / f"step_{step:08d}.pt", agent.policy_state_dict())
                rows += new_rows
                if checkpoint or newly_diverged or stop_signals:
                    save_checkpoint()
                if checkpoint or evaluate or stop_signals:
                    atomic_write_text(self.run.metrics_path, metrics_csv(rows))
                ended = step >= stop or all_diverged()
                if stop_signals and not ended:  # a run that ended writes its result first
                    stopped_by(stop_signals[0])
                    break
            bar.close()
            evaluator.close()
            if step < t.steps and not all_diverged():
                return {"status": "paused", "steps": step}
            # Also when the last rows were logged past the last evaluation (every member
            # diverged): the finished run's metrics are its checkpoint's rows, to the byte.
            metrics = metrics_csv(rows)
            atomic_write_text(self.run.metrics_path, metrics)
            result = self._result(dataset, checksum, rows, step, diverged_at,
                                  time.perf_counter() - started)
            result["metrics_sha256"] = hashlib.sha256(metrics.encode()).hexdigest()
            self.run.write_result(result)
            return result

    def _checkpoint(self, digest: str, dataset: data.Dataset | None, checksum: str | None,
                    device: torch.device) -> dict | None:
        """The run's resume checkpoint, checked against its config and its data before
        anything is built from it; None when the run starts afresh."""
        state = read_checkpoint(self.run.checkpoint_path, device,
                                "not trusted: the run starts over from step 0")
        if state is None:
            return None
        if state["hash"] != digest:
            raise SpotError(f"{self.run.checkpoint_path}: checkpoint of another config")
        # The config names a file, not its content: one regenerated or replaced between two
        # sittings would silently train the rest of the run on other data.
        started_on = state.get("data_checksum")  # absent from older checkpoints
        if started_on is not None and started_on != checksum:
            raise SpotError(f"{dataset.path}: not the file {self.run.path} started on "
                            f"(checksum {started_on[:12]}, now {str(checksum)[:12]}); restore "
                            "that file, or delete the run directory to start over")
        return state

    @staticmethod
    def _evaluate(evaluator: Evaluator, policy, ref_scores, rows: list[dict], prefix: str):
        returns = evaluator(policy)
        scores = (np.full_like(returns, np.nan) if None in ref_scores
                  else normalize(returns, *ref_scores))
        for k, row in enumerate(rows):
            row |= {f"{prefix}_return": returns[k].mean(), f"{prefix}_return_std": returns[k].std(),
                    f"{prefix}_score": scores[k].mean(), f"{prefix}_score_std": scores[k].std()}

    @staticmethod
    def _to_device(dataset: data.Dataset, normalizer: StateNormalizer, device: torch.device):
        """The dataset as float32 tensors on the device, states normalised once (the order of
        ``BUFFER_FIELDS``)."""
        fields = (normalizer(dataset.observations), dataset.actions, dataset.rewards,
                  normalizer(dataset.next_observations), dataset.terminals, dataset.timeouts)
        return tuple(torch.as_tensor(np.ascontiguousarray(f), device=device) for f in fields)

    @staticmethod
    def _sample(tensors, members: int, batch_size: int) -> Batch:
        """Independent minibatch indices per member, drawn on the device."""
        observations, actions, rewards, next_observations, terminals, _ = tensors
        indices = torch.randint(len(observations), (members, batch_size),
                                device=observations.device)
        return Batch(observations[indices], actions[indices], rewards[indices],
                     next_observations[indices], 1.0 - terminals[indices])

    def _result(self, dataset: data.Dataset | None, checksum: str | None, rows: list[dict],
                step: int, diverged_at: list, wall_time: float) -> dict:
        t = self.train
        members = []
        for k, seed in enumerate(t.member_seeds):
            evals = [row for row in rows if row["member"] == k and "eval_score" in row]
            last = evals[-1] if evals else {}
            members.append({
                "member": k, "seed": seed,
                "diverged": diverged_at[k] is not None, "diverged_at": diverged_at[k],
                "final_return": last.get("eval_return"), "final_score": last.get("eval_score"),
                "final_score_std": last.get("eval_score_std"),
                "last10_score": float(np.mean([r["eval_score"] for r in evals[-10:]]))
                if evals else None,
            })
        healthy = [m["final_score"] for m in members if not m["diverged"]]
        behavior = dataset.behavior_scores() if dataset is not None else np.zeros(0)
        return {
            "status": "diverged" if any(m["diverged"] for m in members) else "finished",
            "algo": t.algo, "dataset": dataset.name if dataset else None,
            "env": env_info(dataset.env if dataset else t.env).gym_id,
            "env_model": dataset.env_model if dataset else None,
            "data_source": dataset.describe_source() if dataset else "online",
            "data_checksum": checksum,
            "env_version": None if dataset else env_info(t.env).version,
            "steps": step, "seed": t.seed, "members": members,
            "normalized_score": float(np.mean(healthy)) if healthy else None,
            "behavior_score": float(behavior.mean()) if behavior.size else None,
            "wall_time_s": round(wall_time, 1), "steps_per_s": round(step / wall_time, 1),
            "machine": machine(), "commit": LOADED_COMMIT, "segments": self.run.segments(),
            "finished_at": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        }
