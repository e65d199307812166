"""Checks every algorithm's tests make the same way: a run paused and resumed through the one
trainer ends as one trained straight through, and a bad knob is refused in one line, by the
config and by ``spot train``, before any work."""
from __future__ import annotations

from pathlib import Path

import pytest

from spot import zoo
from spot.config import config_from_dict
from spot.errors import SpotError
from spot.train import TrainConfig, Trainer, resolve_config


def resumed_metrics_header(tmp_path: Path, algo: str, agent: dict, steps: int,
                           stop_at: int) -> str:
    """Train ``algo`` on small random Hopper data straight through, and again paused at
    ``stop_at`` and resumed by a new trainer; assert both logged the same metrics and return
    the header of the metrics."""
    config = resolve_config(TrainConfig(algo=algo, dataset="zoo/hopper-random",
                                        dataset_size=3000, steps=steps, eval_every=100,
                                        eval_episodes=2, log_every=100), agent)
    zoo.ensure("zoo/hopper-random", 3000, progress=False)
    Trainer(config, tmp_path / "whole", progress=False).fit()
    assert Trainer(config, tmp_path / "paused", progress=False, stop_at=stop_at).fit()[
        "status"] == "paused"
    Trainer(config, tmp_path / "paused", progress=False).fit()
    whole = (tmp_path / "whole" / "metrics.csv").read_text()
    assert (tmp_path / "paused" / "metrics.csv").read_text() == whole
    return whole.splitlines()[0]


def assert_refused_in_one_line(config_cls: type, key: str, value, message: str) -> None:
    with pytest.raises(SpotError, match=message) as error:
        config_from_dict(config_cls, {key: value}, "config")
    assert "\n" not in str(error.value)


def assert_cli_refuses(tmp_path: Path, capsys, algo: str, setting: str, message: str) -> None:
    """``spot train --algo algo --set setting`` exits with 2 and one line naming ``message``,
    and leaves no run directory."""
    from spot.cli import main

    out = tmp_path / "run"
    assert main(["train", "--algo", algo, "--dataset", "zoo/hopper-random", "--size", "3000",
                 "--steps", "10", "--set", setting, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1
    assert not out.exists()
