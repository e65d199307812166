"""The measured constraint strength: how close a learned policy's actions stay to the data.

Every method constrains its policy with its own knob (BCQ's Phi, BEAR's eps, PLAS's latent
bound, TD3+BC's alpha, SPOT's lambda), so their knobs cannot be put on one axis. This module
puts them on one: the mean log-density of a policy's actions on the dataset's states,

    support(pi) = mean over states s of  log pi_hat_beta(pi(s) | s),

under one **evaluation density model** per dataset: the suite's VAE (`spot.behavior`) fitted
on the dataset's raw (s, a) with its own seed, the same model for every method and run, and
none of the models any method trains with. The log-density is the importance-weighted
estimate in nats (decoder std sqrt(beta / 4), ``samples`` importance samples). The dataset's
own actions on the same states give the data's level: a policy near it acts like the data, one
far below it acts where the data has little mass.

`measure_runs` writes ``support.json`` into each finished run's directory from its last
checkpoint (the trained networks and state normaliser); reports read those files only. A run
whose checkpoint is gone (a fresh clone) keeps the file it was measured with, if it was.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from spot.behavior import BehaviorConfig
from spot.errors import SpotError

SUPPORT_FILE = "support.json"
EVALUATION_SEED = 20_221_130  # the evaluation model's own seed, apart from every run's
STATE_SEED = 7  # which dataset states are scored
CHUNK = 256  # states per batch: samples x hidden activations stay small


@dataclasses.dataclass(frozen=True)
class SupportSettings:
    states: int = 10_000
    samples: int = 100
    behavior: BehaviorConfig = dataclasses.field(default_factory=BehaviorConfig)

    def identity(self) -> dict:
        return json.loads(json.dumps({  # as support.json holds it (tuples as lists)
            "states": self.states, "samples": self.samples, "seed": EVALUATION_SEED,
            "state_seed": STATE_SEED, "behavior": dataclasses.asdict(self.behavior)}))


def settings_for(support: dict, profile) -> SupportSettings:
    """A spec's ``support`` settings under a profile: the evaluation model is fitted with the
    profile's behaviour-model steps and widths (SPOT's VAE settings otherwise)."""
    agent = profile.agent
    behavior = dataclasses.replace(
        BehaviorConfig(), **{key: (tuple(agent[f"behavior_{key}"]) if key == "hidden"
                                   else agent[f"behavior_{key}"])
                             for key in ("steps", "hidden") if f"behavior_{key}" in agent})
    return SupportSettings(**support, behavior=behavior)


def _evaluation_model(dataset, settings: SupportSettings, device: torch.device):
    from spot.behavior import fit_on_dataset, make_behavior_model
    from spot.envs import env_info
    from spot.normalization import StateNormalizer

    info = env_info(dataset.env)
    model = make_behavior_model(1, info.obs_dim, info.act_dim, info.max_action,
                                settings.behavior).to(device)
    identity = StateNormalizer.from_observations(dataset.observations, enabled=False)
    return fit_on_dataset(model, dataset, identity, settings.behavior, False,
                          [EVALUATION_SEED], progress=False)


@torch.no_grad()
def _mean_log_density(model, observations: torch.Tensor, actions: torch.Tensor,
                      samples: int) -> np.ndarray:
    """Mean over states of log pi_hat_beta(a | s), one per member: actions (K, B, act). Every
    member's actions, and the data's, are scored with the same importance samples (common
    random numbers): a policy that acts as the data does gets exactly the data's level."""
    means = []
    for member_actions in actions:
        torch.manual_seed(EVALUATION_SEED)
        total = 0.0
        for start in range(0, len(observations), CHUNK):
            neg = model.iwae_neg_log_density(observations[None, start:start + CHUNK],
                                             member_actions[None, start:start + CHUNK], samples)
            total -= neg.double().sum().item()
        means.append(total / len(observations))
    return np.array(means)


def measure_run(run_dir: Path, settings: SupportSettings, device: str = "cpu") -> dict | None:
    """``support.json`` of one finished run, measured now from its checkpoint; None when the
    run has no checkpoint to measure (its file, if any, is kept)."""
    from spot import data, zoo
    from spot.agents import algorithm
    from spot.config import TrainConfig, config_from_dict
    from spot.envs import env_info
    from spot.normalization import StateNormalizer
    from spot.runs import RunDir, atomic_write_text
    from spot.train import read_checkpoint

    run = RunDir(run_dir)
    config = json.loads(run.config_path.read_text())
    state = read_checkpoint(run.checkpoint_path, device, "its support is not measured")
    if state is None:
        return None
    train = config_from_dict(TrainConfig, config["train"], "train config")
    zoo.ensure(train.dataset, train.dataset_size, progress=False)
    dataset = data.load(train.dataset, view=train.view, size=train.dataset_size)
    info = env_info(dataset.env)
    agent_cls = algorithm(train.algo)
    agent = agent_cls(config_from_dict(agent_cls.Config, config["agent"], "agent config"),
                      info.obs_dim, info.act_dim, info.max_action, train.members, device)
    agent.load_state_dict(state["agent"])
    normalizer = StateNormalizer.from_state_dict(state["normalizer"])
    rows = np.random.default_rng(STATE_SEED).choice(
        len(dataset), size=min(settings.states, len(dataset)), replace=False)
    rows.sort()
    observations = torch.as_tensor(dataset.observations[rows], device=device)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(EVALUATION_SEED)
        model = _evaluation_model(dataset, settings, torch.device(device))
        with torch.no_grad():
            normalized = torch.as_tensor(normalizer(dataset.observations[rows]), device=device)
            actions = torch.cat([agent.act(normalized[i:i + CHUNK].expand(
                train.members, *normalized[i:i + CHUNK].shape))
                for i in range(0, len(rows), CHUNK)], dim=1).float()
        policy = _mean_log_density(model, observations, actions, settings.samples)
        data_actions = torch.as_tensor(dataset.actions[rows], device=device).unsqueeze(0)
        data_level = _mean_log_density(model, observations, data_actions, settings.samples)
    record = {"identity": settings.identity(), "step": state["step"],
              "data_log_density": float(data_level[0]),
              "members": [{"log_density": float(value)} for value in policy]}
    atomic_write_text(run.path / SUPPORT_FILE, json.dumps(record, indent=1) + "\n")
    return record


def read_support(run_dir: Path, settings: SupportSettings | None = None) -> dict | None:
    """A run's ``support.json`` (None if absent, or measured with other settings)."""
    path = Path(run_dir) / SUPPORT_FILE
    try:
        record = json.loads(path.read_text())
    except FileNotFoundError:
        return None
    except (OSError, ValueError) as error:
        raise SpotError(f"{path}: not a readable support file ({error}); delete it and rerun "
                        "`spot reproduce` to measure it again") from None
    if settings is not None and record.get("identity") != settings.identity():
        return None
    return record


def measure_runs(cells, settings: SupportSettings, device: str = "cpu", show=print) -> int:
    """``support.json`` for each finished run of ``cells`` that lacks one with these settings
    (a run one of whose members diverged is measured for the others); returns how many were
    measured. A run that cannot be measured (its data gone) is named and the rest go on."""
    measured = 0
    for run_dir in dict.fromkeys(c.run_dir for c in cells if c.run_dir is not None
                                 and not c.skipped and c.status == "finished"):
        if read_support(run_dir, settings) is not None:
            continue
        show(f"support: measuring {run_dir.name} ...")
        try:
            if measure_run(run_dir, settings, device) is not None:
                measured += 1
            else:
                show(f"support: {run_dir.name}: not measured (no checkpoint here)")
        except SpotError as error:
            show(f"support: {run_dir.name}: not measured ({error})")
    return measured
