"""The ``spot`` command."""
from __future__ import annotations

import argparse
import errno
import json
import re
import signal
import sys
import threading

from spot.config import COMPILE_MODES, PRECISIONS
from spot.errors import SpotError, Stopped, python_handles
from spot.executors import EXECUTORS


def _default_out(args: argparse.Namespace, digest: str) -> str:
    dataset = re.sub(r"[^A-Za-z0-9.-]+", "_", args.dataset.split("/")[-1]).strip("_")
    return f"runs/{args.algo}-{dataset}-s{args.seed}-{digest[:8]}"


def cmd_train(args: argparse.Namespace) -> int:
    from spot import zoo
    from spot.config import parse_override
    from spot.runs import run_hash
    from spot.train import TrainConfig, Trainer, resolve_config

    train = TrainConfig(algo=args.algo, dataset=args.dataset, dataset_size=args.size,
                        view=args.view, steps=args.steps, seed=args.seed, members=args.members,
                        eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                        log_every=min(args.log_every, args.eval_every), device=args.device,
                        precision=args.precision)
    overrides = dict(parse_override(text) for text in args.set)
    for key in ("variant", "lam"):
        if getattr(args, key) is not None:
            overrides[key] = getattr(args, key)
    config = resolve_config(train, overrides)
    out = args.out or _default_out(args, run_hash(config))
    print(f"run directory: {out}", file=sys.stderr)
    zoo.ensure(args.dataset, args.size, progress=not args.quiet)
    result = Trainer(config, out, progress=not args.quiet,
                     pretrain_only=args.pretrain_only).fit()
    if args.pretrain_only:
        print("behaviour model trained and cached", file=sys.stderr)
        return 0
    print(json.dumps({key: result[key] for key in (
        "status", "algo", "dataset", "data_source", "steps", "normalized_score",
        "behavior_score")} | {"run_dir": out}, indent=2))
    return 0


def cmd_finetune(args: argparse.Namespace) -> int:
    from pathlib import Path

    from spot import zoo
    from spot.agent import SPOTConfig
    from spot.config import parse_override
    from spot.runs import RunDir, run_hash
    from spot.train import TrainConfig, Trainer, resolve_config

    source = RunDir(args.source)
    if source.result() is None or not source.checkpoint_path.is_file():
        raise SpotError(f"{source.path}: not a finished run with a checkpoint to fine-tune from")
    offline = json.loads(source.config_path.read_text())
    train = TrainConfig(**offline["train"] | {
        "online": True, "steps": args.steps, "random_steps": 0,
        "init_from": str(source.path.resolve()), "eval_every": args.eval_every,
        "eval_episodes": args.eval_episodes, "log_every": min(args.log_every, args.eval_every),
        "buffer_capacity": min(2_000_000, source_rows(offline) + args.steps)})
    overrides = offline["agent"] | {"lam_decay_steps": args.lam_decay_steps or args.steps,
                                    "lam_end": args.lam_end}
    if train.algo == "spot":
        overrides |= SPOTConfig.finetune_defaults_for(train.dataset)
    if args.discount is not None:
        overrides["discount"] = args.discount
    if train.algo != "spot":
        overrides = {k: v for k, v in overrides.items() if k not in ("lam_decay_steps",
                                                                      "lam_end")}
    overrides |= dict(parse_override(text) for text in args.set)
    config = resolve_config(train, overrides)
    out = args.out or str(Path(args.source) / f"finetune-{run_hash(config)[:8]}")
    print(f"run directory: {out}", file=sys.stderr)
    zoo.ensure(train.dataset, train.dataset_size, progress=not args.quiet)
    result = Trainer(config, out, progress=not args.quiet).fit()
    print(json.dumps({key: result[key] for key in ("status", "algo", "dataset", "steps",
                                                   "normalized_score")} | {"run_dir": out},
                     indent=2))
    return 0


def source_rows(offline_config: dict) -> int:
    """Transitions of the offline run's dataset (the fine-tuning buffer starts with them)."""
    from spot import data, zoo

    train = offline_config["train"]
    zoo.ensure(train["dataset"], train["dataset_size"], progress=False)
    return len(data.load(train["dataset"], view=train["view"], size=train["dataset_size"]))


def _names(text: str) -> list[str]:
    return [name.strip() for name in text.split(",") if name.strip()]


def _seeds(text: str) -> list[int]:
    try:
        return [int(seed) for seed in _names(text)]
    except ValueError:
        raise argparse.ArgumentTypeError(f"seeds are integers, got {text!r}") from None


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"a positive integer, got {text!r}")
    return value


# What only a grid of training runs has; a measurement spec refuses these options.
GRID_OPTIONS = {"plan": False, "members": None, "datasets": None, "seeds": None, "jobs": 1,
                "executor": "local", "address": None, "cpus_per_run": None,
                "gpus_per_run": None, "retries": None}


def _reproduce_measurement(spec, args: argparse.Namespace) -> int:
    """`spot reproduce` of a measurement spec (Figure 3, Table 9): measure what this machine
    has not measured yet, then the report (of every method)."""
    import dataclasses

    from spot.measure import measure
    from spot.report.measurements import build_measurement_report
    from spot.train import check_device

    given = next((name for name, default in GRID_OPTIONS.items()
                  if getattr(args, name, default) != default), None)
    if given:
        raise SpotError(f"--{given.replace('_', '-')} is for grids of training runs; "
                        f"{spec.name} is a measurement ({spec.kind}; it takes --profile, "
                        "--device and --methods)")
    check_device(args.device)
    unknown = [k for k in args.methods or [] if k not in {m.key for m in spec.methods}]
    if unknown:
        raise SpotError(f"--methods: {unknown[0]!r} is not a method of {spec.name}; it has: "
                        f"{', '.join(m.key for m in spec.methods)}")
    chosen = dataclasses.replace(spec, methods=[m for m in spec.methods
                                                if not args.methods or m.key in args.methods])
    measure(chosen, args.profile, args.device, show=lambda line: print(line, file=sys.stderr))
    print(f"report: {build_measurement_report(spec, args.profile, args.device) / 'report.md'}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from spot.report import build_report
    from spot.spec import Spec, load_spec
    from spot.sweep import expand, run_grid, select
    from spot.train import check_device

    spec = load_spec(args.name)
    if not isinstance(spec, Spec):
        return _reproduce_measurement(spec, args)
    cells = select(expand(spec, spec.profile(args.profile), args.members, args.device),
                   args.datasets, args.methods, args.seeds)
    check_device(args.device)  # also --plan's: it measures the rates there
    if args.plan:
        from spot.plan import plan

        print(plan(cells, spec.name, args.profile, args.device))
        return 0
    options = {"address": args.address, "cpus_per_run": args.cpus_per_run,
               "gpus_per_run": args.gpus_per_run, "retries": args.retries}
    measure = None
    if spec.support:  # the measured constraint strength, from each finished run's checkpoint
        from spot.support import measure_runs, settings_for

        settings = settings_for(spec.support, spec.profile(args.profile))

        def measure(*some):  # as each run ends here, and at the end those finished elsewhere
            measure_runs(some or cells, settings, args.device,
                         show=lambda line: print(line, file=sys.stderr))

    counts = run_grid(cells, executor=args.executor, jobs=args.jobs, options=options,
                      on_trained=measure)
    if measure is not None:
        measure()
    out = build_report(spec, args.profile, members=args.members)
    print(f"report: {out / 'report.md'}")
    if away := counts["elsewhere"]:
        runs, them, they = ("1 run was", "it", "it finishes") if away == 1 else (
            f"{away} runs were", "them", "they finish")
        print(f"{runs} being trained by another process: the report shows {them} pending; "
              f"`spot report` rebuilds it once {they}", file=sys.stderr)
    return 1 if counts["failed"] else 0


def cmd_report(args: argparse.Namespace) -> int:
    import contextlib

    from spot.report import build_report
    from spot.spec import Spec, load_spec
    from spot.sweep import expand, restore_metrics, runs_root

    spec = load_spec(args.name)
    if not isinstance(spec, Spec):
        from spot.report.measurements import build_measurement_report

        if args.members is not None:
            raise SpotError(f"--members is for grids of training runs; {spec.name} is a "
                            f"measurement ({spec.kind})")
        print(build_measurement_report(spec, args.profile, args.device) / "report.md")
        return 0
    if args.device != "cpu":
        raise SpotError("--device is for measurement specs (figure3, table9): a grid's report "
                        "is the same whichever device trained its runs")
    cells = expand(spec, spec.profile(args.profile), args.members)
    if not any(cell.run_dir is not None and cell.run_dir.is_dir() for cell in cells):
        # Rather than overwrite a report with an empty one (run from another directory, or
        # with another --members than the grid trained with).
        root = runs_root().resolve()
        others = sum(1 for p in root.iterdir() if p.is_dir()) if root.is_dir() else 0
        if not others:
            why = "no run directories"
        else:
            why = (f"its {others} run directories are other configs'" if others > 1
                   else "its one run directory is another config's")
            why += ": seeds packed with another --members than this one, or older code"
        raise SpotError(f"no runs of {spec.name}'s {args.profile} profile in {root} ({why}); "
                        f"`spot reproduce {args.name} --profile {args.profile}` trains them, "
                        "and SPOT_RUNS_DIR names another runs directory")
    with contextlib.suppress(OSError):  # a read-only runs directory is reported as it is
        restore_metrics(cell for cell in cells if cell.run_dir is not None and not cell.skipped)
    print(build_report(spec, args.profile, members=args.members) / "report.md")
    return 0


def cmd_check_regression(args: argparse.Namespace) -> int:
    from spot.regression import check_regression

    return check_regression(args.name, args.profile, executor=args.executor, jobs=args.jobs,
                            update=args.update)


def cmd_datasets_info(args: argparse.Namespace) -> int:
    import numpy as np

    from spot import data, zoo

    zoo.ensure(args.source, args.size)
    views = data.load_views(args.source, ("transitions", "qlearning"), size=args.size)
    dataset, qlearning = views["transitions"], views["qlearning"]
    returns = dataset.episode_returns
    terminals = int(dataset.terminals.sum())
    info = {
        "name": dataset.name, "source": dataset.describe_source(), "path": dataset.path,
        "env": dataset.env_name, "rows": dataset.rows, "qlearning_transitions": len(qlearning),
        "obs_dim": dataset.obs_dim, "act_dim": dataset.act_dim,
        "episodes": int(returns.size), "terminals": terminals,
        "timeouts": int(dataset.timeouts.sum()),
    }
    # where the episode ends came from, if not all from the file's flags
    if dataset.metadata["timeouts_inferred"]:
        info["timeouts_inferred"] = ("from the time limit and the unflagged ends (the file "
                                     "has no timeouts)")
    if dataset.metadata["unflagged_ends"]:
        info["unflagged_ends"] = dataset.metadata["unflagged_ends"]
    if returns.size:
        info |= {"return_mean": float(returns.mean()), "return_std": float(returns.std()),
                 "return_min": float(returns.min()), "return_max": float(returns.max())}
        if dataset.ref_min_score is not None:
            info["normalized_score"] = float(np.mean(dataset.behavior_scores()))
            info["reference_scores"] = [dataset.ref_min_score, dataset.ref_max_score]
    if args.json:
        print(json.dumps(info, indent=2))
    else:
        width = max(map(len, info))
        for key, value in info.items():
            text = f"{value:.2f}" if isinstance(value, float) else value
            print(f"{key:<{width}}  {text}")
    return 0


def cmd_datasets_generate(args: argparse.Namespace) -> int:
    from spot import zoo
    from spot.data.zoo import is_variant

    if args.record and args.size is not None:
        raise SpotError("--record applies to full-size datasets only (no --size)")
    for name in args.names:
        if args.record and is_variant(name):
            raise SpotError(f"{name}: a variant is not the zoo's recipe; --record takes "
                            "the recipe's datasets only")
        path = zoo.generate(name, args.size, progress=not args.quiet)
        print(path)
        if args.record:
            print(json.dumps(zoo.record(name, progress=not args.quiet)))
    return 0


def cmd_datasets_list(args: argparse.Namespace) -> int:
    from spot import zoo
    from spot.data.zoo import read_manifest, zoo_ids, zoo_path

    manifest = read_manifest()
    width = max(map(len, zoo_ids()))
    for name in zoo_ids():
        state = "cached" if zoo_path(name).is_file() else (
            "generatable" if zoo.unavailable(name) is None else
            "needs the AntMaze controller" if name.startswith("zoo/antmaze-") else
            "needs the SAC behaviour run")
        stats = manifest["datasets"].get(name, {})
        score = (f"  score {stats['normalized_score']:.1f}" if "normalized_score" in stats
                 else "")
        print(f"{name:<{width}}  {state}{score}")
    return 0


def cmd_datasets_select_controller(args: argparse.Namespace) -> int:
    from spot.zoo.antmaze import select_controller

    entry = select_controller(episodes=args.episodes, jobs=args.jobs)
    # this run's selection, shipped or not
    selection = entry["not_shipped"] if "not_shipped" in entry else entry["gate"]
    print(json.dumps(selection, indent=2))
    if "why" in selection:
        print(f"spot: not shipped: it {selection['why']}", file=sys.stderr)
    return 0 if selection["mazes_passed"] else 1


def cmd_datasets_select(args: argparse.Namespace) -> int:
    from spot.zoo.locomotion import record_references, select_policies

    for family in args.envs:
        entry = select_policies(family, expert_now=args.expert_now)
        entry["references"] = record_references(family)
        print(json.dumps({family: entry.get("policies", {}), "references": entry["references"]},
                         indent=2))
    return 0


def cmd_datasets_verify(args: argparse.Namespace) -> int:
    from spot.data.zoo import read_manifest, zoo_path
    from spot.zoo.manifest import verify

    manifest = read_manifest()
    listed = manifest["datasets"]
    present = [name for name in listed if zoo_path(name).is_file()]
    policies = sum(len(e.get("policies", {})) for e in manifest["envs"].values())
    problems = verify()
    for problem in problems:
        print(problem, file=sys.stderr)
    if not present:
        print(f"nothing to verify: no manifest dataset is in the cache "
              f"({zoo_path('zoo/hopper-medium').parent}); generate some first, e.g. spot "
              f"datasets generate zoo/hopper-medium", file=sys.stderr)
        return 1
    verdict = ("all match" if not problems else
               f"{len(problems)} problem{'s' if len(problems) > 1 else ''}")
    print(f"checked {policies} shipped policies and {len(present)} of {len(listed)} manifest "
          f"datasets in the cache: {verdict}")
    return 1 if problems else 0


def cmd_datasets_card(args: argparse.Namespace) -> int:
    from spot.zoo.card import write_card

    print(write_card(args.out))
    return 0


def cmd_datasets_train_behavior(args: argparse.Namespace) -> int:
    import torch

    from spot.zoo.locomotion import behavior_run_dir, train_behavior

    if args.threads:
        torch.set_num_threads(args.threads)
    for family in args.envs:
        print(f"SAC behaviour run: {behavior_run_dir(family, args.seed)}", file=sys.stderr)
        result = train_behavior(family, args.steps, progress=not args.quiet, seed=args.seed)
        print(json.dumps({"env": result["env"], "steps": result["steps"],
                          "final_return": result["members"][0]["final_return"]}))
    return 0


def cmd_bench_train_step(args: argparse.Namespace) -> int:
    from spot import bench
    from spot.config import parse_override

    _set_threads(args.threads)
    result = bench.train_step(args.algo, args.env, args.members, args.steps, args.warmup,
                              args.device, args.precision, args.compile, args.compile_mode,
                              dict(parse_override(text) for text in args.set))
    print(json.dumps(result) if args.json else _bench_line(result, "it_per_s", "steps/s"))
    return 0


def cmd_bench_inference(args: argparse.Namespace) -> int:
    from spot import bench

    _set_threads(args.threads)
    result = bench.inference(args.algo, args.env, args.calls, device=args.device)
    print(json.dumps(result) if args.json else _bench_line(result, "us_per_action", "us/action")
          + f", one {result['trajectory_steps']}-step trajectory {result['trajectory_s']:.3f} s")
    return 0


def cmd_bench_compare(args: argparse.Namespace) -> int:
    from spot import bench

    _set_threads(args.threads)
    rows = bench.compare_with_reference(args.reference, args.algos, args.env, args.steps,
                                        args.rounds, args.threads, args.precision, args.compile)
    print(json.dumps(rows, indent=2) if args.json else "\n".join(
        f"{row['algo']:>7} ({row['precision']}): suite {row['suite_it_per_s']:.1f} steps/s, "
        f"reference {row['reference_it_per_s']:.1f}, ratio {row['ratio']:.2f}x" for row in rows))
    return 0


def cmd_check_fidelity(args: argparse.Namespace) -> int:
    from concurrent.futures import ProcessPoolExecutor
    from pathlib import Path

    from spot.fidelity import SIDES, FidelityCheck, build_report, train_side

    check = FidelityCheck(dataset=args.dataset, seeds=tuple(args.seeds), steps=args.steps,
                          eval_every=args.eval_every, eval_episodes=args.eval_episodes,
                          probe_size=args.probe_size, dataset_size=args.size)
    if args.horizon is not None and not 0 < args.horizon <= check.steps:
        raise SpotError(f"--horizon must be in 1..--steps ({check.steps:,}), got "
                        f"{args.horizon:,}")
    sides = SIDES if args.side == "both" else (args.side,)
    if not args.report_only:
        _set_threads(1)
        if args.jobs > 1 and len(sides) > 1:
            with ProcessPoolExecutor(min(args.jobs, len(sides))) as pool:
                futures = [pool.submit(train_side, check, side, not args.quiet, args.stop_at)
                           for side in sides]
                for future in futures:
                    future.result()
        else:
            for side in sides:
                train_side(check, side, not args.quiet, args.stop_at)
    slug = check.dataset.removeprefix("zoo/").replace("/", "_")
    out = Path(args.out) if args.out else Path("reports") / "fidelity" / slug
    print(build_report(check, out, args.horizon or args.stop_at))
    return 0


def _set_threads(threads: int | None) -> None:
    if threads:
        import torch

        torch.set_num_threads(threads)


def _bench_line(result: dict, key: str, unit: str) -> str:
    return f"{result['algo']} on {result['env']} ({result['device']}): {result[key]} {unit}"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="spot", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)

    train = commands.add_parser("train", help="train and evaluate an algorithm on a dataset")
    train.add_argument("--algo", required=True, help="algorithm name, e.g. td3_bc")
    train.add_argument("--dataset", required=True,
                       help="D4RL file or name, Minari directory or minari: id, or zoo/ id")
    train.add_argument("--size", type=int, help="rows of a zoo dataset (a smaller variant)")
    train.add_argument("--view", default="qlearning", choices=("qlearning", "transitions"))
    train.add_argument("--steps", type=int, default=1_000_000)
    train.add_argument("--seed", type=int, default=0)
    train.add_argument("--members", type=int, default=1,
                       help="independent learners trained together (seeds seed..seed+K-1)")
    train.add_argument("--eval-every", type=int, default=5000)
    train.add_argument("--eval-episodes", type=int, default=10)
    train.add_argument("--log-every", type=int, default=1000)
    train.add_argument("--device", default="cpu")
    train.add_argument("--precision", default="fp32", choices=PRECISIONS,
                       help="bf16: updates under bfloat16 autocast (opt-in; fast only with AMX, "
                            "AVX512-BF16 or a GPU)")
    train.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                       help="override an algorithm hyperparameter, e.g. --set alpha=5")
    train.add_argument("--variant", help="an algorithm variant, e.g. SPOT's no_qnorm")
    train.add_argument("--lam", type=float, help="SPOT's lambda (default: the dataset's)")
    train.add_argument("--pretrain-only", action="store_true",
                       help="only fit and cache the behaviour model")
    train.add_argument("--out",
                       help="run directory (default: runs/<algo>-<dataset>-s<seed>-<hash>)")
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    train.set_defaults(func=cmd_train)

    finetune = commands.add_parser("finetune", help="fine-tune a finished offline run online")
    finetune.add_argument("--from", dest="source", required=True, metavar="RUN_DIR")
    finetune.add_argument("--steps", type=int, required=True, help="online environment steps")
    finetune.add_argument("--lam-end", type=float, default=0.2,
                          help="lambda floor, as a fraction of its start (SPOT)")
    finetune.add_argument("--lam-decay-steps", type=int, metavar="T",
                          help="SPOT: lambda_t = lambda max(lam_end, 1 - t/T), so it reaches its "
                               "floor at (1 - lam_end) T (default T: --steps)")
    finetune.add_argument("--discount", type=float,
                          help="discount online (default: the offline run's; SPOT on the large "
                               "AntMazes 0.995, as its authors)")
    finetune.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                          help="override an agent setting online, e.g. --set exploration_noise=0.2")
    finetune.add_argument("--eval-every", type=int, default=5000)
    finetune.add_argument("--eval-episodes", type=int, default=10)
    finetune.add_argument("--log-every", type=int, default=1000)
    finetune.add_argument("--out", help="run directory (default: RUN_DIR/finetune-<hash>)")
    finetune.add_argument("--quiet", action="store_true")
    finetune.set_defaults(func=cmd_finetune)

    reproduce = commands.add_parser("reproduce", help="run a paper table's grid and report it")
    reproduce.add_argument("name", help="a spec in reproductions/, e.g. table7")
    reproduce.add_argument("--profile", default="quick", choices=("smoke", "quick", "paper"))
    reproduce.add_argument("--executor", default="local", choices=EXECUTORS,
                           help="local: one run at a time here; process: --jobs runs at once "
                                "here; ray: on a Ray cluster (pip install -e '.[ray]')")
    reproduce.add_argument("--jobs", type=_positive_int, default=1, help="runs at once (process)")
    reproduce.add_argument("--address", help="ray: the cluster's head (host:port, or auto); "
                                             "default: a local Ray instance on this machine")
    reproduce.add_argument("--cpus-per-run", type=float, metavar="C",
                           help="ray: CPUs each run asks for (default 1; also its threads)")
    reproduce.add_argument("--gpus-per-run", type=float, metavar="G",
                           help="ray: GPUs each run asks for (default 0; 0.25 lets 4 runs "
                                "share one)")
    reproduce.add_argument("--retries", type=int,
                           help="ray: times a run whose worker died is retried from its "
                                "checkpoint before it is recorded as failed (default 2)")
    reproduce.add_argument("--plan", action="store_true",
                           help="print the grid's runs and their estimated cost; train nothing")
    reproduce.add_argument("--device", default="cpu",
                           help="where the runs train (cpu, cuda); not part of a run's identity")
    reproduce.add_argument("--members", type=int, metavar="K",
                           help="train the seeds K to a run on the member axis (default: the "
                                "profile's, usually 1); K = all seeds suits a GPU")
    reproduce.add_argument("--datasets", type=_names, metavar="A,B",
                           help="train only these dataset rows (the report covers the grid)")
    reproduce.add_argument("--methods", type=_names, metavar="A,B",
                           help="train only these method keys")
    reproduce.add_argument("--seeds", type=_seeds, metavar="0,1",
                           help="train only these seeds (with --members, the runs that hold "
                                "them)")
    reproduce.set_defaults(func=cmd_reproduce)
    report = commands.add_parser("report", help="rebuild a report from its run directories")
    report.add_argument("name")
    report.add_argument("--profile", default="quick", choices=("smoke", "quick", "paper"))
    report.add_argument("--members", type=int, metavar="K",
                        help="the seeds-per-run the grid was trained with, if not the profile's")
    report.add_argument("--device", default="cpu",
                        help="a measurement spec's device (its measurements are per device)")
    report.set_defaults(func=cmd_report)
    fidelity = commands.add_parser(
        "check-fidelity", help="the suite's TD3+BC against a conventional implementation")
    fidelity.add_argument("--dataset", default="zoo/walker2d-medium")
    fidelity.add_argument("--size", type=int, help="rows of a zoo dataset (a smaller variant)")
    fidelity.add_argument("--seeds", type=_seeds, default=[0, 1, 2, 3, 4], metavar="0,1")
    fidelity.add_argument("--steps", type=int, default=200_000)
    fidelity.add_argument("--eval-every", type=int, default=5000)
    fidelity.add_argument("--eval-episodes", type=int, default=10)
    fidelity.add_argument("--probe-size", type=int, default=10_000)
    fidelity.add_argument("--side", default="both", choices=("both", "suite", "conventional"),
                          help="train one side only (two processes, one per core)")
    fidelity.add_argument("--jobs", type=_positive_int, default=1,
                          help="2: both sides side by side")
    fidelity.add_argument("--stop-at", type=int, metavar="STEP",
                          help="pause every run at STEP (a rerun goes on) and report there")
    fidelity.add_argument("--horizon", type=int, metavar="STEP",
                          help="compare the runs at STEP (default: --stop-at or --steps)")
    fidelity.add_argument("--report-only", action="store_true",
                          help="build the report from the runs there are, train nothing")
    fidelity.add_argument("--out", help="report folder (default: reports/fidelity/<dataset>)")
    fidelity.add_argument("--quiet", action="store_true")
    fidelity.set_defaults(func=cmd_check_fidelity)
    regression = commands.add_parser(
        "check-regression", help="rerun the regression spec and compare with committed scores")
    regression.add_argument("name", nargs="?", default="regression")
    regression.add_argument("--profile", default="smoke")
    regression.add_argument("--executor", default="local", choices=("local", "process"))
    regression.add_argument("--jobs", type=_positive_int, default=1)
    regression.add_argument("--update", action="store_true",
                            help="write the scores as the new expected ones")
    regression.set_defaults(func=cmd_check_regression)

    bench = commands.add_parser("bench", help="benchmarks of training and inference speed")
    bench_commands = bench.add_subparsers(dest="bench_command", required=True)
    step = bench_commands.add_parser("train-step", help="gradient steps per second")
    step.add_argument("--algo", required=True, help="an algorithm, or vae (behaviour model)")
    step.add_argument("--env", default="halfcheetah",
                      help="shapes of this environment (hopper, antmaze-umaze, ...)")
    step.add_argument("--members", type=int, default=1)
    step.add_argument("--steps", type=int, default=1000)
    step.add_argument("--warmup", type=int, default=50)
    step.add_argument("--device", default="cpu")
    step.add_argument("--precision", default="fp32", choices=PRECISIONS)
    step.add_argument("--compile", action="store_true", help="torch.compile the networks")
    step.add_argument("--compile-mode", default="default",
                      choices=COMPILE_MODES,
                      help="torch.compile's mode; reduce-overhead replays CUDA graphs on a GPU")
    step.add_argument("--threads", type=int, help="torch threads (default: torch's)")
    step.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                      help="an algorithm (or, with --algo vae, behaviour model) setting, e.g. "
                           "--set behavior_hidden=[256,256]")
    step.add_argument("--json", action="store_true", help="print one JSON object")
    step.set_defaults(func=cmd_bench_train_step)
    infer = bench_commands.add_parser("inference", help="action latency and one trajectory")
    infer.add_argument("--algo", required=True)
    infer.add_argument("--env", default="halfcheetah")
    infer.add_argument("--calls", type=int, default=2000)
    infer.add_argument("--device", default="cpu")
    infer.add_argument("--threads", type=int)
    infer.add_argument("--json", action="store_true")
    infer.set_defaults(func=cmd_bench_inference)
    compare = bench_commands.add_parser(
        "compare", help="train-step rates as ratios against a reference_step.py, alternating")
    compare.add_argument("--reference", required=True, help="path to reference_step.py")
    compare.add_argument("--algos", nargs="+", default=["spot", "td3_bc", "vae"])
    compare.add_argument("--env", default="halfcheetah")
    compare.add_argument("--steps", type=int, default=500)
    compare.add_argument("--rounds", type=int, default=3)
    compare.add_argument("--precision", default="fp32", choices=PRECISIONS)
    compare.add_argument("--compile", action="store_true")
    compare.add_argument("--threads", type=int)
    compare.add_argument("--json", action="store_true")
    compare.set_defaults(func=cmd_bench_compare)

    datasets = commands.add_parser("datasets", help="inspect and generate datasets")
    datasets_commands = datasets.add_subparsers(dest="datasets_command", required=True)
    info = datasets_commands.add_parser("info", help="size, episodes and returns of a dataset")
    info.add_argument("source")
    info.add_argument("--size", type=int)
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=cmd_datasets_info)
    generate = datasets_commands.add_parser("generate", help="generate zoo datasets")
    generate.add_argument("names", nargs="+", metavar="NAME",
                          help="zoo id, e.g. zoo/hopper-random; zoo/walker2d-medium-std1.5: "
                               "medium collected with the policy's std times 1.5 (a variant)")
    generate.add_argument("--size", type=int)
    generate.add_argument("--record", action="store_true",
                          help="write the file's statistics and checksum into the manifest")
    generate.add_argument("--quiet", action="store_true")
    generate.set_defaults(func=cmd_datasets_generate)
    listing = datasets_commands.add_parser("list", help="zoo datasets and their state")
    listing.set_defaults(func=cmd_datasets_list)
    select = datasets_commands.add_parser(
        "select", help="ship the medium and expert snapshots of SAC runs (expert: finished "
                       "runs, at D4RL's expert level)")
    select.add_argument("envs", nargs="+", metavar="ENV")
    select.add_argument("--expert-now", action="store_true",
                        help="choose the expert among the snapshots so far, before the run ends")
    select.set_defaults(func=cmd_datasets_select)
    controller = datasets_commands.add_parser(
        "select-controller", help="gate the AntMaze controller's best snapshots on every maze "
                                  "and ship the best; it makes the datasets of each maze where "
                                  "it reaches the goal in 80%% of episodes. A shipped controller "
                                  "is replaced only by one passing on a superset of its mazes. "
                                  "Exit 1 when the selection passes on no maze")
    controller.add_argument("--episodes", type=int, default=50, help="episodes a maze")
    controller.add_argument("--jobs", type=_positive_int, default=1,
                            help="mazes gated at a time, one process and one thread each "
                                 "(the rates do not depend on it)")
    controller.set_defaults(func=cmd_datasets_select_controller)
    verify = datasets_commands.add_parser(
        "verify", help="recompute checksums and statistics of cached zoo files")
    verify.set_defaults(func=cmd_datasets_verify)
    card = datasets_commands.add_parser("card", help="write the dataset card")
    card.add_argument("--out", default="reports/datasets.md")
    card.set_defaults(func=cmd_datasets_card)
    behavior = datasets_commands.add_parser(
        "train-behavior", help="run (or resume) the SAC runs behind the zoo's datasets")
    behavior.add_argument("envs", nargs="+", metavar="ENV",
                          help="hopper, walker2d, halfcheetah; ant-goal: the AntMaze datasets' "
                               "goal-reaching ant")
    behavior.add_argument("--steps", type=int,
                          help="SAC steps (default: the run's recorded budget; more extends a "
                               "run, also a finished one, from its last checkpoint)")
    behavior.add_argument("--threads", type=int, help="torch threads (1 to run envs side by side)")
    behavior.add_argument("--seed", type=int, default=0,
                          help="0: the recipe's run; another seed trains another run of the "
                               "recipe (its medium snapshot makes zoo/<env>-medium-sac<seed>)")
    behavior.add_argument("--quiet", action="store_true")
    behavior.set_defaults(func=cmd_datasets_train_behavior)
    return parser


# a full, read-only or over-quota disk (Windows has no EDQUOT)
REFUSALS = {errno.ENOSPC, errno.EROFS, getattr(errno, "EDQUOT", errno.ENOSPC)}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    # SIGTERM (`kill`, a scheduler's time limit) stops a command as Ctrl-C does: the runs in
    # training checkpoint where they are (spot.train), an engine stops its workers, files
    # being written are finished or left as they were.
    # A SIGTERM ignored by whoever started the command stays ignored, and one handled outside
    # Python (getsignal gives None) is left alone.
    previous = (signal.getsignal(signal.SIGTERM)
                if threading.current_thread() is threading.main_thread() else None)
    handled = python_handles(previous)
    if handled:
        signal.signal(signal.SIGTERM, Stopped.handler)
    try:
        return args.func(args)
    except Stopped as stopped:
        name = signal.Signals(stopped.signum).name
        print(f"spot: stopped by {name}; rerun the same command to resume", file=sys.stderr)
        return 128 + stopped.signum
    except SpotError as error:
        print(f"spot: error: {error}", file=sys.stderr)
        return 2
    except OSError as error:
        # The machine refused a file (permissions, a full or read-only disk): one line, what
        # and why. Any other OSError may be a defect, and keeps its traceback.
        if error.filename is None or not (isinstance(error, PermissionError)
                                          or error.errno in REFUSALS):
            raise
        print(f"spot: error: {error.filename}: {error.strerror}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("spot: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    finally:
        if handled:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
