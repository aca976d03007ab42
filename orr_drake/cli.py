"""The ``orr-nav`` command line.

Errors in user input (scenario names, files, fields, options) print one line
``orr-nav: error: ...`` and exit with status 2; nothing is written in that case.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from orr_drake.errors import OrrError, Stopped
from orr_drake.fileio import write_json_atomic


def _parse_overrides(items: list[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise OrrError(f"--set: expected KEY=VALUE (e.g. sensors.lidar.sigma=0.1), got '{item}'")
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise OrrError(f"--set {key}: value '{value}' is not valid YAML") from None
    return out


def _check_writable(option: str, path: str | None, directory: bool = False) -> None:
    """Refuse, before any work, an output path the run could not write at its end: empty,
    a directory where a file is meant (or a file where a directory is), a missing parent
    directory, or one where no file can be created (tried, not guessed from permission
    bits: root passes those everywhere). Results are written by temp file and rename, so
    a writable directory is what a file needs."""
    if path is None:
        return
    if not str(path).strip():
        raise OrrError(f"{option}: expected a file path, got an empty string")
    target = Path(path)
    if not directory and target.is_dir():
        raise OrrError(f"{option}: '{target}' is a directory; expected a file path")
    if directory and target.exists() and not target.is_dir():
        raise OrrError(f"{option}: '{target}' exists and is not a directory")
    where = target if directory and target.is_dir() else target.parent
    if not where.is_dir():
        raise OrrError(f"{option}: directory '{where}' does not exist")
    try:
        fd, probe = tempfile.mkstemp(prefix=".orr-nav-write-check.", dir=where)
    except OSError as exc:
        raise OrrError(f"{option}: cannot write in directory '{where}' ({exc.strerror})") from None
    os.close(fd)
    os.unlink(probe)


def default_method(scenario: str) -> str:
    """``orr`` where a trained policy ships for ``scenario`` (``paths.shipped_policy``), else
    ``classical``."""
    from orr_drake.paths import shipped_policy

    return "orr" if shipped_policy("orr", scenario).is_file() else "classical"


def _with_robots(overrides: dict, robots: int | None) -> dict:
    """``overrides`` plus ``fleet.size`` from ``--robots`` (checked here, before any work)."""
    if robots is None:
        return overrides
    from orr_drake.config import MAX_FLEET

    if not 1 <= robots <= MAX_FLEET:
        raise OrrError(f"--robots: expected a whole number of robots in [1, {MAX_FLEET}], got {robots}")
    return {**overrides, "fleet.size": robots}


def cmd_run(args: argparse.Namespace) -> int:
    """``orr-nav run``: one episode, optional replay, metrics as JSON."""
    from orr_drake.config import load_scenario
    from orr_drake.diagram import build_navigation_diagram
    from orr_drake.methods.registry import learned_method_names, method_names
    from orr_drake.runner import simulate
    from orr_drake.seeding import seed_problem

    if seed_problem(args.seed):
        raise OrrError(f"--seed: {seed_problem(args.seed)}")
    if args.realtime_rate is not None and not (math.isfinite(args.realtime_rate) and args.realtime_rate >= 0):
        raise OrrError(f"--realtime-rate: expected a finite number >= 0 (1 = real time, 0 = as fast as "
                       f"possible), got {args.realtime_rate}")
    _check_writable("--json", args.json)
    _check_writable("--html", args.html)
    overrides = _with_robots(_parse_overrides(args.set), args.robots)
    cfg = load_scenario(args.scenario, overrides)
    if args.method is None:
        args.method = default_method(cfg.name)
    names = [m.strip() for m in args.method.split(",")]
    if len(names) > 1 and len(names) != cfg.fleet.size:
        raise OrrError(f"--method: a list of methods needs one per robot; the fleet has {cfg.fleet.size} "
                       f"(--robots), got {len(names)}")
    for name in names:
        if name not in method_names():
            known = ", ".join(method_names())
            raise OrrError(f"--method: unknown method '{name}'; expected one of: {known}")
    kwargs = {"policy": args.policy} if args.policy else {}
    if kwargs and not any(n in learned_method_names() for n in names):
        learned = ", ".join(learned_method_names())
        raise OrrError(f"--policy: only the learned methods ({learned}) take a policy, not '{args.method}'")
    if cfg.fleet.size > 1:
        return _run_fleet(args, cfg, names, kwargs)
    if len(names) > 1:
        raise OrrError(f"--method: a list of methods is for a fleet (--robots N); got {args.method!r}")
    args.method = names[0]
    if args.html:
        from orr_drake.runner import write_html_replay

        result = write_html_replay(cfg, args.method, args.seed, args.html, method_kwargs=kwargs)
    elif args.meshcat:
        from pydrake.geometry import Meshcat, MeshcatParams

        meshcat = Meshcat(MeshcatParams(host="localhost"))
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
        nav = build_navigation_diagram(cfg, method=args.method, seed=args.seed, meshcat=meshcat,
                                       method_kwargs=kwargs)
        vis = nav.system("visualizer")
        # Live updates and a recording: afterwards Meshcat's animation controls replay it.
        meshcat.StartRecording(frames_per_second=1.0 / vis.publish_period,
                               set_visualizations_while_recording=True)
        result = simulate(nav, realtime_rate=1.0 if args.realtime_rate is None else args.realtime_rate)
        meshcat.StopRecording()
        meshcat.PublishRecording()
        vis.finish(result.trajectory)
    else:
        nav = build_navigation_diagram(cfg, method=args.method, seed=args.seed, method_kwargs=kwargs)
        result = simulate(nav, realtime_rate=args.realtime_rate or 0.0)
    summary = result.to_json_dict()
    print(
        f"{cfg.name} seed {args.seed} method {args.method}: {result.outcome}"
        f" | path {result.path_length:.2f} m | time {result.nav_time:.2f} s"
        f" | steps {result.steps} | wall {result.wall_s:.2f} s"
    )
    if args.json:
        write_json_atomic(args.json, summary)
    if args.html:
        print(f"replay written to {args.html}")
    if args.meshcat:
        _serve_until_interrupted(f"Episode over; replay it with Meshcat's animation controls at "
                                 f"{meshcat.web_url()}. Ctrl-C to quit.")
    return 0


def _run_fleet(args: argparse.Namespace, cfg, names: list[str], kwargs: dict) -> int:
    """``orr-nav run`` of a fleet (``fleet.size`` > 1, e.g. ``--robots 4``)."""
    from orr_drake.methods.registry import learned_method_names
    from orr_drake.runner import simulate_fleet, write_fleet_html_replay

    methods = names * cfg.fleet.size if len(names) == 1 else names
    per_robot = [kwargs if m in learned_method_names() else None for m in methods]
    meshcat = None
    if args.html:
        result = write_fleet_html_replay(cfg, methods, args.seed, args.html, method_kwargs=per_robot)
    else:
        from orr_drake.diagram import build_fleet_diagram

        if args.meshcat:
            from pydrake.geometry import Meshcat, MeshcatParams

            meshcat = Meshcat(MeshcatParams(host="localhost"))
            print(f"Meshcat: {meshcat.web_url()}", flush=True)
        fleet = build_fleet_diagram(cfg, methods, seed=args.seed, meshcat=meshcat, method_kwargs=per_robot)
        rate = args.realtime_rate if args.realtime_rate is not None else (1.0 if meshcat else 0.0)
        if meshcat is not None:
            vis = [fleet.diagram.GetSubsystemByName(f"visualizer_{i}") for i in range(len(fleet))]
            meshcat.StartRecording(frames_per_second=1.0 / vis[0].publish_period,
                                   set_visualizations_while_recording=True)
        result = simulate_fleet(fleet, realtime_rate=rate)
        if meshcat is not None:
            meshcat.StopRecording()
            meshcat.PublishRecording()
            for v, robot in zip(vis, result.robots, strict=True):
                v.finish(robot.trajectory)
    for i, r in enumerate(result.robots):
        print(f"  robot {i} ({r.method}): {r.outcome} | path {r.path_length:.2f} m | time {r.nav_time:.2f} s")
    makespan = "-" if result.makespan is None else f"{result.makespan:.2f} s"
    print(f"{cfg.name} seed {args.seed}, {len(result.robots)} robots: "
          f"{sum(r.success for r in result.robots)}/{len(result.robots)} reached their goals"
          f" | makespan {makespan}"
          f" | min distance {result.min_robot_distance:.2f} m | below {cfg.fleet.min_separation:g} m for "
          f"{result.time_below_separation:.2f} s | robot contacts {result.robot_collisions} | deadlocks "
          f"{result.deadlocks} | wall {result.wall_s:.2f} s")
    if args.json:
        write_json_atomic(args.json, result.to_json_dict())
    if args.html:
        print(f"replay written to {args.html}")
    if meshcat is not None:
        _serve_until_interrupted(f"Episode over; replay it with Meshcat's animation controls at "
                                 f"{meshcat.web_url()}. Ctrl-C to quit.")
    return 0


def _serve_until_interrupted(message: str) -> None:
    """Keep the process (and so the Meshcat server) alive until SIGINT or SIGTERM."""
    import signal
    import threading

    done = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: done.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(message, flush=True)  # after the handlers: a Ctrl-C as soon as it shows ends cleanly
    try:
        while not done.wait(0.5):
            pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def cmd_scenarios(args: argparse.Namespace) -> int:
    """``orr-nav scenarios``: one line per built-in scenario."""
    from orr_drake.config import builtin_scenario_names, load_scenario

    for name in builtin_scenario_names():
        print(f"{name:24s} {load_scenario(name).description}")
    return 0


def cmd_methods(args: argparse.Namespace) -> int:
    """``orr-nav methods``: one line per registered method."""
    from orr_drake.methods.registry import method_description, method_names

    for name in method_names():
        print(f"{name:16s} {method_description(name)}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    """``orr-nav bench``: the performance figures of the issues."""
    from orr_drake.bench import SECTIONS, run_benchmarks

    if args.ticks < 10:
        raise OrrError(f"--ticks: expected an integer >= 10, got {args.ticks}")
    sections = tuple(x.strip() for x in args.sections.split(",") if x.strip())
    bad = [x for x in sections if x not in SECTIONS]
    if bad or not sections:
        raise OrrError(f"--sections: unknown section(s) {', '.join(bad) or '(none)'}; "
                       f"expected a comma-separated subset of {','.join(SECTIONS)}")
    if args.policy:
        if not {"decision", "loop"} & set(sections):
            raise OrrError("--policy: only the decision and loop sections load a policy; "
                           f"got --sections {','.join(sections)}")
        from orr_drake.policy.checkpoint import load_policy

        if not Path(args.policy).is_file():
            raise OrrError(f"--policy: no policy checkpoint at '{args.policy}'")
        _, meta = load_policy(args.policy, init_weights=False)  # one line for a bad file, before any work
        if meta.get("method", "orr") != "orr":
            raise OrrError(f"--policy: {args.policy} is a '{meta.get('method')}' policy; "
                           "expected one of the orr network")
    _check_writable("--json", args.json)
    results = run_benchmarks(ticks=args.ticks, sections=sections, training_steps=args.training_steps,
                             policy=args.policy)
    if args.json:
        write_json_atomic(args.json, results)
    return 0


def quiet_openmp() -> bool:
    """Let torch's OpenMP threads sleep while they wait instead of spinning, unless the
    caller chose (``OMP_WAIT_POLICY`` unset). With two update threads on two cores and any
    other process running (an evaluation, a learning curve, a second run), a spinning thread
    keeps a core from the one it waits for: PPO updates of the ``orr`` network outdoors took
    40-60 s per rollout instead of ~2 s (perf: 88% of the learner in libgomp). libgomp reads
    the variable when torch loads it, so this must run before the first torch import;
    returns whether it set it."""
    if "torch" in sys.modules or "OMP_WAIT_POLICY" in os.environ:
        return False
    os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
    return True


def cmd_train(args: argparse.Namespace, rest: list[str]) -> int:
    """``orr-nav train``: PPO training (see ``python -m orr_drake.learning.train --help``)."""
    quiet_openmp()
    from orr_drake.learning.train import main as train_main

    return train_main(rest)


def _run_options(args: argparse.Namespace) -> list:
    """The method specs of ``--methods``, with ``--workers``, ``--episodes`` and ``--seed``
    checked: what ``evaluate`` and ``sweep`` share, refused before anything is written."""
    from orr_drake.evaluation.harness import MethodSpec, check_episodes_and_seed

    specs = [MethodSpec.parse(m) for m in args.methods.split(",") if m.strip()]
    if not specs:
        raise OrrError("--methods: expected a comma-separated list, e.g. orr,classical")
    if args.workers is not None and args.workers < 1:
        raise OrrError(f"--workers: expected an integer >= 1, got {args.workers}")
    check_episodes_and_seed(args.episodes, args.seed)
    return specs


def cmd_evaluate(args: argparse.Namespace) -> int:
    """``orr-nav evaluate``: methods × scenarios × seeded episodes → tables and plots."""
    from orr_drake.evaluation.harness import evaluate

    specs = _run_options(args)
    out = Path(args.out)
    _check_writable("--out", str(out), directory=True)
    overrides = _with_robots(_parse_overrides(args.set), args.robots)
    if args.address is not None and args.backend != "ray":
        raise OrrError("--address: names a Ray cluster; it needs --backend ray")
    if args.backend == "ray":
        import importlib.util

        if importlib.util.find_spec("ray") is None:
            raise OrrError("--backend ray: Ray is not installed; install the extra with "
                           "pip install -e \".[ray]\" (or pip install ray)")
    evaluate(args.scenarios, specs, args.episodes, args.seed, out, args.workers,
             progress=not args.no_progress, resume=args.resume, overrides=overrides,
             backend=args.backend, address=args.address)
    print((out / "summary.md").read_text())
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    """``orr-nav sweep``: one scenario field over several values, every method on the same seeds."""
    from orr_drake.evaluation.sweep import sweep

    specs = _run_options(args)
    values = []
    for text in (v for v in args.values.split(",") if v.strip()):
        try:
            values.append(yaml.safe_load(text))
        except yaml.YAMLError:
            raise OrrError(f"--values: '{text[:40]}' is not valid YAML") from None
    if not values:
        raise OrrError("--values: expected a comma-separated list, e.g. 0.3,0.4,0.5")
    out = Path(args.out)
    _check_writable("--out", str(out), directory=True)
    sweep(args.scenario, args.param, values, specs, args.episodes, args.seed, out, args.workers,
          progress=not args.no_progress, resume=args.resume, overrides=_parse_overrides(args.set))
    print((out / "summary.md").read_text())
    return 0


def cmd_curve(args: argparse.Namespace) -> int:
    """``orr-nav curve RUN``: a training run's checkpoints evaluated on validation seeds."""
    from orr_drake.evaluation.curve import learning_curve
    from orr_drake.methods.registry import learned_method_names

    if args.method not in learned_method_names():
        raise OrrError(f"--method: expected a learned method ({', '.join(learned_method_names())}), "
                       f"got '{args.method}'")
    if args.workers is not None and args.workers < 1:
        raise OrrError(f"--workers: expected an integer >= 1, got {args.workers}")
    if not Path(args.run).is_dir():
        raise OrrError(f"RUN: '{args.run}' is not a training run directory")
    out = Path(args.out or Path(args.run) / "curve")
    _check_writable("--out", str(out), directory=True)
    learning_curve(args.run, args.scenario, args.method, out, args.every, args.episodes, args.seed,
                   args.init, args.workers, progress=not args.no_progress)
    print((out / "summary.md").read_text())
    return 0


def cmd_transfer(args: argparse.Namespace) -> int:
    """``orr-nav transfer``: DAgger on a scene from scratch against fine-tuning a policy of another."""
    from orr_drake.config import load_scenario
    from orr_drake.evaluation.transfer import file_tag, transfer_experiment

    if not Path(args.source).is_file():
        raise OrrError(f"--source: no policy checkpoint at '{args.source}'")
    load_scenario(args.scenario)  # one line for an unknown scenario, before any work
    out = Path(args.out)
    _check_writable("--out", str(out), directory=True)
    transfer_experiment(args.source, args.scenario, args.method, out, args.rounds, args.episodes_per_round,
                        args.episodes, args.seed, args.validation_seed, args.target_success, args.workers,
                        progress=not args.no_progress, evaluate_as=args.evaluate_as)
    print((out / f"summary{file_tag(args.method, args.evaluate_as)}.md").read_text())
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """``orr-nav report DIR``: rebuild summary.json / summary.md / plots from DIR/episodes.csv
    (or, with ``--partial``, from the episodes.partial.csv of a run still going or stopped)."""
    from orr_drake.evaluation.harness import read_episodes
    from orr_drake.evaluation.report import write_report

    if (Path(args.dir) / "sweep.json").is_file() and not args.partial and not args.lines:
        from orr_drake.evaluation.sweep import write_sweep_report

        write_sweep_report(args.dir)
        print((Path(args.dir) / "summary.md").read_text())
        return 0
    name = "episodes.partial.csv" if args.partial else "episodes.csv"
    path = Path(args.dir) / name
    if not path.is_file():
        raise OrrError(f"{path}: no such file" + ("" if args.partial else
                                                  " (a run still going or stopped: --partial)"))
    rows = read_episodes(path)
    if args.lines:
        from orr_drake.evaluation.sweep import write_variant_report

        write_variant_report(args.dir, rows, args.lines, args.param)
        print((Path(args.dir) / "lines" / "summary.md").read_text())
        return 0
    write_report(args.dir, rows, partial=args.partial)
    print((Path(args.dir) / "summary.md").read_text())
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    """``orr-nav compare A B``: do two evaluations agree on the episodes both ran?"""
    from orr_drake.evaluation.harness import compare_episode_files

    common, diffs = compare_episode_files(args.a, args.b)
    if common == 0:
        raise OrrError(f"{args.a} and {args.b} share no (scenario, method, episode, seed) row")
    for line in diffs[:50]:
        print(line)
    print(f"{common} rows in both; {len(diffs)} differing cells (wall_* columns aside)")
    return 1 if diffs else 0


def cmd_conditions(args: argparse.Namespace) -> int:
    """``orr-nav conditions INPUT...``: evaluated conditions side by side against a baseline."""
    from orr_drake.evaluation.conditions import load_conditions, parse_input, write_conditions_report

    inputs = [parse_input(text) for text in args.inputs]
    load_conditions(inputs)  # every input readable before anything is written
    out = Path(args.out)
    _check_writable("--out", str(out), directory=True)
    write_conditions_report(inputs, out, match_values=args.match_values)
    print((out / "summary.md").read_text())
    return 0


class _OneLineParser(argparse.ArgumentParser):
    """argparse whose usage errors are one line (``orr-nav: error: ...``), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        print(f"{self.prog}: error: {message.splitlines()[0]} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``orr-nav``."""
    parser = _OneLineParser(prog="orr-nav", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run one episode")
    run.add_argument("scenario", help="built-in scenario name or path to a scenario YAML file")
    run.add_argument("--method", default=None,
                     help="navigation method (see `orr-nav methods`); default: orr where a trained policy "
                          "ships for the scenario, else classical")
    run.add_argument("--seed", type=int, default=0, help="episode seed (layout and all noise)")
    run.add_argument("--html", metavar="FILE", help="write a self-contained Meshcat replay")
    run.add_argument("--meshcat", action="store_true",
                     help="watch live in Meshcat (localhost); afterwards the recording stays playable "
                          "in Meshcat's animation controls until Ctrl-C")
    run.add_argument("--realtime-rate", type=float, default=None, metavar="R",
                     help="pace the simulation at R x real time (default 1 with --meshcat, else 0: "
                          "as fast as possible)")
    run.add_argument("--json", metavar="FILE", help="write outcome and metrics as JSON")
    run.add_argument("--policy", metavar="FILE",
                     help="policy checkpoint (policy.pt) for a learned method (orr, no_orr, ppo, dqn_slam)")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a scenario field, e.g. --set pedestrians.count=8")
    run.add_argument("--robots", type=int, default=None, metavar="N",
                     help="run N robots of ours, each with its whole stack (sets fleet.size; e.g. "
                          "`orr-nav run cooperative --robots 4`); --method may then list one per robot")
    run.set_defaults(func=cmd_run)
    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=cmd_scenarios)
    me = sub.add_parser("methods", help="list the navigation methods")
    me.set_defaults(func=cmd_methods)
    tr = sub.add_parser("train", help="train a policy with PPO (options: orr-nav train --help)",
                        add_help=False)
    tr.set_defaults(func=cmd_train)
    ev = sub.add_parser("evaluate", help="evaluate methods over seeded episodes (Tables 1 and 2)")
    ev.add_argument("scenarios", nargs="+", help="scenario names or YAML paths")
    ev.add_argument("--methods", default="classical",
                    help="comma-separated methods, each METHOD, METHOD:POLICY or LABEL=METHOD[:POLICY]")
    ev.add_argument("--episodes", type=int, default=100, help="episodes per scenario and method")
    ev.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i for every method")
    ev.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario field in every scenario, e.g. faults.lidar_dropout=0.05 "
                         "(repeatable; give the same ones again with --resume)")
    ev.add_argument("--robots", type=int, default=None, metavar="N",
                    help="evaluate fleets of N robots of ours (sets fleet.size; one row per episode for "
                         "the whole fleet, see `orr-nav evaluate` in the README)")
    ev.add_argument("--out", default="results", help="output directory")
    ev.add_argument("--workers", type=int, default=None,
                    help="worker processes, or the CPUs of a local Ray (default: all cores)")
    ev.add_argument("--backend", choices=("process", "ray"), default="process",
                    help="where episodes run: local worker processes, or Ray tasks "
                         "(pip install -e \".[ray]\")")
    ev.add_argument("--address", default=None, metavar="ADDR",
                    help="with --backend ray: the cluster to join (e.g. HEAD:6379 or auto); "
                         "default: a local Ray")
    ev.add_argument("--no-progress", action="store_true", help="no progress bar")
    ev.add_argument("--resume", action="store_true",
                    help="reuse the episodes of a stopped run in OUT/episodes.partial.csv")
    ev.set_defaults(func=cmd_evaluate)
    sw = sub.add_parser("sweep", help="sweep one scenario field over values (the paper's figures)")
    sw.add_argument("scenario", help="scenario name or YAML path")
    sw.add_argument("--param", required=True, help="dotted scenario field, e.g. static.density")
    sw.add_argument("--values", required=True, help="comma-separated values (each read as YAML)")
    sw.add_argument("--methods", default="classical", help="comma-separated METHOD[:POLICY] or LABEL=...")
    sw.add_argument("--episodes", type=int, default=20, help="episodes per value and method")
    sw.add_argument("--seed", type=int, default=0, help="episode i uses seed SEED + i at every value")
    sw.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a further scenario override at every value (repeatable)")
    sw.add_argument("--out", default="sweep", help="output directory")
    sw.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--resume", action="store_true", help="reuse the finished episodes of a stopped sweep")
    sw.set_defaults(func=cmd_sweep)
    cu = sub.add_parser("curve", help="learning curve: a training run's checkpoints on validation seeds")
    cu.add_argument("run", help="training run directory (holding checkpoints/ppo_<steps>_steps.pt, "
                                   "or dqn_<steps>_steps.pt for --method dqn_slam)")
    cu.add_argument("--scenario", default="indoor_dynamic", help="scenario the run trained on")
    cu.add_argument("--method", default="orr",
                    help="learned method the run trained (orr, orr_raw, no_orr, ppo, dqn_slam)")
    cu.add_argument("--every", type=int, default=100_000, help="env steps between curve points")
    cu.add_argument("--episodes", type=int, default=50, help="validation episodes per point")
    cu.add_argument("--seed", type=int, default=1_000_000_000,
                    help="first validation seed (10^9: beyond Table 1's 0-99 and every training seed)")
    cu.add_argument("--init", default=None, help="the warm-start policy.pt the run began from (point 0)")
    cu.add_argument("--out", default=None, help="output directory (default RUN/curve)")
    cu.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    cu.add_argument("--no-progress", action="store_true", help="no progress bar")
    cu.set_defaults(func=cmd_curve)
    tr = sub.add_parser("transfer", help="DAgger on a scene from scratch against fine-tuning a policy "
                                         "trained on another (the paper's transfer experiment)")
    tr.add_argument("--source", required=True, help="policy.pt trained on the source scene, e.g. "
                                                    "models/orr_indoor_dynamic/policy.pt")
    tr.add_argument("--scenario", required=True, help="target scenario name or YAML path (office, corridor)")
    tr.add_argument("--method", default="orr", help="orr or no_orr (the source's network)")
    tr.add_argument("--rounds", type=int, default=5, help="DAgger rounds per arm")
    tr.add_argument("--episodes-per-round", type=int, default=16, help="episodes collected per round")
    tr.add_argument("--episodes", type=int, default=50, help="validation episodes per point")
    tr.add_argument("--seed", type=int, default=100_000, help="DAgger seed (its episodes' seeds follow)")
    tr.add_argument("--validation-seed", type=int, default=1_000_000_000,
                    help="first validation seed (10^9: beyond Table 1's 0-99 and every training seed)")
    tr.add_argument("--evaluate-as", default=None,
                    help="method the round policies are evaluated as (default --method; e.g. orr_raw, the "
                         "policy alone, without orr's governor and planner fallback)")
    tr.add_argument("--target-success", type=float, default=None,
                    help="success %% both arms are timed to (default: the scratch arm's best)")
    tr.add_argument("--out", default="transfer", help="output directory")
    tr.add_argument("--workers", type=int, default=2, help="worker processes")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar")
    tr.set_defaults(func=cmd_transfer)
    rp = sub.add_parser("report", help="rebuild the tables and plots of an evaluation directory")
    rp.add_argument("dir", help="directory holding episodes.csv")
    rp.add_argument("--partial", action="store_true",
                    help="report the episodes.partial.csv of a run still going or stopped")
    rp.add_argument("--lines", action="append", default=[], metavar="LINE=LABEL:X,...",
                    help="plot methods of the evaluation as a line against the value each stands for "
                         "(repeatable, the same x values on every line), e.g. "
                         "orr=l0.1:0.1,l0.4:0.4,l0.7:0.7 for λ_r variants; writes DIR/lines/")
    rp.add_argument("--param", default="variant", help="the x axis's name with --lines (e.g. lambda_r)")
    rp.set_defaults(func=cmd_report)
    cp = sub.add_parser("compare", help="compare two episodes.csv files on the episodes both ran")
    cp.add_argument("a", help="an episodes.csv (or episodes.partial.csv)")
    cp.add_argument("b", help="another one")
    cp.set_defaults(func=cmd_compare)
    co = sub.add_parser("conditions", help="evaluations or sweep values side by side, each against a "
                                           "baseline (the paper's noise and sim-to-real figures)")
    co.add_argument("inputs", nargs="+", metavar="[LABEL=]DIR",
                    help="evaluation directories (episodes.csv) or sweep directories (a condition per value)")
    co.add_argument("--out", required=True, help="output directory")
    co.add_argument("--match-values", action="store_true",
                    help="compare each sweep value with the first input's same value (default: every "
                         "condition with the first)")
    co.set_defaults(func=cmd_conditions)
    be = sub.add_parser("bench", help="run the benchmarks and print their figures")
    be.add_argument("--ticks", type=int, default=400, help="ticks per timing")
    be.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    be.add_argument("--sections", default="world,perception,planning,decision,training,loop",
                    help="comma-separated subset of world,perception,planning,decision,loop,startup,training")
    be.add_argument("--training-steps", type=int, default=1024,
                    help="PPO steps of the training-throughput figure (uses 2 processes)")
    be.add_argument("--policy", metavar="FILE",
                    help="the orr policy.pt that the decision and loop figures load "
                         "(default: the shipped indoor_dynamic one)")
    be.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``orr-nav`` console script."""
    parser = build_parser()
    args, rest = parser.parse_known_args(argv)
    if args.func is not cmd_train and rest:
        parser.error(f"unrecognized arguments: {' '.join(rest)}")
    try:
        return args.func(args, rest) if args.func is cmd_train else args.func(args)
    except Stopped as exc:  # a long run stopped by a signal, its finished work saved
        print(f"orr-nav: {exc}", file=sys.stderr)
        return exc.exit_status
    except OrrError as exc:
        print(f"orr-nav: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
