"""``orr-nav bench``: run the benchmark sections and print each figure with its ratio to
the reference tick (a one-system Drake diagram stepped in the same process), so figures
from different machines compare. The process is pinned to one core (training excepted).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from orr_drake.bench.core import (
    bench_layout,
    bench_reference_tick,
    bench_stages,
    bench_world_tick,
    cfg_beams,
    pin_one_core,
)
from orr_drake.bench.perception import bench_estimator, bench_tracker
from orr_drake.bench.planning import bench_dstar, bench_global_planner
from orr_drake.bench.relation_graph import bench_relation_graph
from orr_drake.paths import MODELS_DIR, shipped_entries, shipped_policy


def bench_perception(ticks: int, sizes: tuple[int, ...] = (10, 60, 500)) -> dict:
    """Tracker and relation-graph update times at several object counts, and the EKF."""
    return {
        "tracker": {n: bench_tracker(n, ticks) for n in sizes},
        "relation_graph": {n: bench_relation_graph(n, ticks) for n in sizes},
        "estimator": bench_estimator(ticks),
    }


def _growth(figures: dict, key: str = "median_ms") -> str:
    sizes = sorted(figures)
    lo, hi = sizes[0], sizes[-1]
    ratio = figures[hi][key] / figures[lo][key]
    exponent = np.log(ratio) / np.log(hi / lo)
    return f"x{ratio:.1f} from {lo} to {hi} objects (~N^{exponent:.2f})"


SECTIONS = ("world", "perception", "planning", "decision", "loop", "startup", "training")


def run_benchmarks(ticks: int = 400, printer: Callable[[str], None] = print,
                   sections: tuple[str, ...] = SECTIONS, training_steps: int = 1024,
                   policy: str | Path | None = None) -> dict:
    """Run the benchmarks of ``sections``, print a report and return the figures.

    ``policy``: the ``orr`` checkpoint that the decision figures and the loop's ``orr``
    episode load (default: the shipped ``indoor_dynamic`` one), to time a policy before it
    ships; the figures name its file.
    """
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown benchmark sections {unknown}; expected some of {', '.join(SECTIONS)}")
    all_cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    pin = pin_one_core()
    out: dict = {"pin": pin}
    if any(s in sections for s in ("world", "perception", "planning")):
        out.update(_run_core_benchmarks(ticks, printer, pin, sections))
    if "reference_tick" not in out and ("decision" in sections or "loop" in sections):
        # Without the core sections, the decision and loop figures still get a reference tick.
        out["reference_tick"] = bench_reference_tick(200)
    if "decision" in sections:
        out["decision"] = _run_decision_benchmark(max(ticks // 2, 50), printer, policy, out["reference_tick"])
    if "loop" in sections:
        out["loop"] = _run_loop_benchmark(printer, out["reference_tick"], policy)
    if "startup" in sections:
        out["startup"] = _run_startup_benchmark(printer)
    if "training" in sections and training_steps > 0:
        if all_cpus is not None:
            os.sched_setaffinity(0, all_cpus)  # PPO's env workers need every core
        out["training"] = _run_training_benchmark(training_steps, printer)
    return out


def _run_decision_benchmark(ticks: int, printer: Callable[[str], None],
                            chosen: str | Path | None = None, ref: dict | None = None) -> dict:
    from orr_drake.bench.decision import STAGES, bench_decision  # torch: only for this section

    ref = ref or bench_reference_tick(200)
    r = ref["median_ms"]
    shipped = shipped_policy("orr", "indoor_dynamic")
    policy = Path(chosen) if chosen else (shipped if shipped.is_file() else None)
    which = (f"orr policy {policy}" if chosen else "shipped orr policy" if policy
             else "orr network with random weights")
    printer(f"decision response (issue 5): sensors' outputs -> wheel command, one tick, {which} "
            f"(reference tick {r:.4f} ms)")
    figures: dict = {"policy": str(policy) if policy else None, "reference_tick": ref}
    for n in (10, 60, 200):
        f = bench_decision(n, ticks, policy)
        figures[str(n)] = f
        tot = f["total"]
        goal = "" if n != 60 else (" | target <= 2 ms: " + ("met" if tot["median_ms"] <= 2.0 else "NOT met"))
        printer(f"  {n:3d} objects ({f['tracks']} tracks): median {tot['median_ms']:.3f} ms "
                f"({tot['median_ms'] / r:.0f}x reference), p99 {tot['p99_ms']:.3f} ms{goal}")
        printer("      " + ", ".join(f"{s} {f[s]['median_ms']:.3f}" for s in STAGES) + " (stage medians, ms)")
    # The option that bounds the planner's work among many people (off by default).
    window = {"navigation.track_window_m": TRACK_WINDOW_M}
    printer(f"  with navigation.track_window_m={TRACK_WINDOW_M:g} (D* Lite stamps the tracks within "
            f"{TRACK_WINDOW_M:g} m only; off by default):")
    for n in (60, 200):
        f = bench_decision(n, ticks, policy, overrides=window)
        figures[f"{n}_window"] = f
        tot = f["total"]
        printer(f"  {n:3d} objects ({f['tracks']} tracks): median {tot['median_ms']:.3f} ms "
                f"({tot['median_ms'] / r:.0f}x reference), p99 {tot['p99_ms']:.3f} ms; planner "
                f"{f['planner']['median_ms']:.3f} ms")
    return figures


#: The decision figure's window for ``navigation.track_window_m``.
TRACK_WINDOW_M = 3.0


def _run_loop_benchmark(printer: Callable[[str], None], ref: dict | None,
                        policy: str | Path | None = None) -> dict:
    from orr_drake.bench.loop import bench_env, bench_episode  # torch: only for this section

    ref = ref or bench_reference_tick(200)
    r = ref["median_ms"]
    printer(f"fast loop: whole episodes on indoor_dynamic seed 92 (reference tick {r:.4f} ms)")
    figures: dict = {"reference_tick": ref, "episodes": {}, "policy": str(policy) if policy else None}
    for method in ("classical", "orr"):
        f = bench_episode(method, policy=policy if method == "orr" else None)
        figures["episodes"][method] = f
        met = "met" if f["tick_ms"] <= 4.0 else "NOT met"
        goal = "" if method != "orr" else f" | target <= 4 ms: {met}"
        printer(f"  {method:9s} {f['steps']} ticks: {f['tick_ms']:.2f} ms a tick ({f['tick_ms'] / r:.0f}x "
                f"reference), first tick {f['first_tick_ms']:.0f} ms, build {f['build_s']:.2f} s{goal}")
    env = bench_env()
    figures["env"] = env
    rest = env["reset_median_ms"] - env["reset_layout_median_ms"] - env["reset_plan_median_ms"]
    printer(f"  gym env: reset median {env['reset_median_ms']:.0f} ms (target <= 100 ms: "
            f"{'met' if env['reset_median_ms'] <= 100 else 'NOT met'}; layout "
            f"{env['reset_layout_median_ms']:.0f} ms, global plan {env['reset_plan_median_ms']:.0f} ms, "
            f"diagram and first observation ~{rest:.0f} ms); step {env['step_ms']:.2f} ms = "
            f"{env['steps_per_s']:.0f} env steps/s (target >= 800: "
            f"{'met' if env['steps_per_s'] >= 800 else 'NOT met'})")
    return figures


def _run_startup_benchmark(printer: Callable[[str], None]) -> dict:
    from orr_drake.bench.startup import bench_startup

    printer("start-up: orr-nav run indoor_dynamic up to and through the first tick, 3 fresh processes")
    figures = {}
    for method in ("classical", "orr"):
        f = bench_startup(method)
        figures[method] = f
        printer(f"  {method:9s} min {f['min_s']:.2f} s, median {f['median_s']:.2f} s, max {f['max_s']:.2f} s"
                f" | target <= 4 s: {'met' if f['median_s'] <= 4.0 else 'NOT met'}")
    return figures


def _training_steps(meta: dict, dagger_steps: int | None) -> str:
    """What a run's steps were: demonstrations + DQN steps for ``dqn_slam``, else DAgger env
    steps (its own or its warm start's) + PPO steps."""
    if meta.get("method") == "dqn_slam":  # demonstrations, then DQN (no DAgger, no PPO)
        return f"{meta.get('demo_transitions', 0)} demonstration steps + {meta.get('steps')} DQN steps"
    return f"{dagger_steps or 0} DAgger env steps + {meta.get('steps')} PPO steps"


def checkpoint_training(path: Path) -> dict:
    """How the checkpoint at ``path`` was trained: its run's ``metadata.json`` with ``steps``
    and ``wall_time_s`` taken at that checkpoint. A run's endpoint (``metadata.json`` beside
    it) counts the run's whole training wall over its restarts; a curve's selected point
    (``selected.json`` beside it, naming it: ``evaluation.curve``) its steps and the training
    wall its checkpoint stored, on top of the run's ``metadata.json`` one folder up."""
    selected = path.parent / "selected.json"
    if selected.is_file():
        pick = json.loads(selected.read_text())
        if pick.get("policy") == path.name:
            run_meta = path.parent.parent / "metadata.json"
            meta = (json.loads(run_meta.read_text()) if run_meta.is_file()
                    else dict(pick.get("training") or {}))
            return {**meta, "steps": pick.get("steps"), "selected_from": str(selected),
                    "wall_time_s": float(pick.get("training_wall_time_s") or 0.0)}
    meta = json.loads((path.parent / "metadata.json").read_text())
    return {**meta, "wall_time_s": float(meta.get("wall_time_total_s") or meta.get("wall_time_s") or 0.0)}


def _warm_start(meta: dict, models_dir: Path) -> dict:
    """The DAgger steps and whole wall time (s, its own steps' included) of the warm start
    ``meta["init_policy"]`` names (a path relative to the repository root, as the train
    command took it), from its folder's ``metadata.json``; empty where there is none."""
    init = meta.get("init_policy")
    if not init:
        return {}
    rel = Path(init)
    # A path under models/ is read under ``models_dir``, so that a copy of models/ elsewhere works.
    found = (Path(models_dir) / rel.relative_to("models") if rel.parts[:1] == ("models",)
             else Path(models_dir).parent / rel).parent / "metadata.json"
    return _own_training(json.loads(found.read_text())) if found.is_file() else {}


def _own_training(meta: dict) -> dict:
    """A run's DAgger env steps and its whole wall (s): its own steps' wall plus its DAgger's."""
    imitation = meta.get("imitation") or {}
    return {"imitation_steps": imitation.get("env_steps"),
            "wall_time_s": float(meta.get("wall_time_s") or 0.0) + float(imitation.get("wall_time_s") or 0.0)}


def shipped_training(models_dir: Path) -> tuple[dict, list[str]]:
    """What each policy under ``models_dir`` cost to train, from its ``metadata.json``:
    figures and the report's lines. The folders ``<method>_<scenario>/`` (DAgger + PPO
    steps, or demonstrations + DQN steps for ``dqn_slam``), then the default checkpoints of
    ``shipped.yaml`` (keyed ``method/scenario``: their PPO or DQN steps at that checkpoint
    (``checkpoint_training``) on top of the warm start their run began from, the warm
    start's DAgger steps and wall time included)."""
    shipped, lines = {}, []
    for meta_path in sorted(Path(models_dir).glob("*/metadata.json")):
        meta = json.loads(meta_path.read_text())
        own = _own_training(meta)
        total = own["wall_time_s"]
        shipped[meta_path.parent.name] = {"wall_time_s": total, "ppo_steps": meta.get("steps"),
                                          "imitation_steps": own["imitation_steps"]}
        how = _training_steps(meta, own["imitation_steps"])
        lines.append(f"  folder {meta_path.parent.name}: trained in {total / 60:.1f} min ({how})")
    for (method, scenario), path in sorted(shipped_entries(Path(models_dir)).items()):
        meta = checkpoint_training(path)
        warm = _warm_start(meta, Path(models_dir))
        total = meta["wall_time_s"] + float(warm.get("wall_time_s") or 0.0)
        rel = path.relative_to(Path(models_dir))
        how = _training_steps(meta, warm.get("imitation_steps"))
        shipped[f"{method}/{scenario}"] = {"wall_time_s": total, "steps": meta.get("steps"),
                                           "imitation_steps": warm.get("imitation_steps"), "path": str(rel)}
        lines.append(f"  shipped {method} on {scenario} ({rel}): trained in {total / 60:.1f} min ({how})")
    return shipped, lines


def _run_training_benchmark(steps: int, printer: Callable[[str], None]) -> dict:
    from orr_drake.bench.training import LONG_RUN_PPO, bench_training_throughput  # torch: here only

    f = bench_training_throughput(steps, n_envs=2)
    printer(f"training throughput (issue 5): PPO on indoor_dynamic, 2 env processes: "
            f"{f['steps_per_s']:.1f} env steps/s including updates "
            f"({f['steps']} steps in {f['wall_s']:.1f} s; SB3's 10 epochs x minibatch 64)")
    long_run = bench_training_throughput(steps, n_envs=2, **LONG_RUN_PPO)
    epochs, batch = LONG_RUN_PPO["n_epochs"], LONG_RUN_PPO["batch_size"]
    printer(f"  with the long runs' {epochs} epochs x minibatch {batch}: "
            f"{long_run['steps_per_s']:.1f} env steps/s (target >= 250: "
            f"{'met' if long_run['steps_per_s'] >= 250 else 'NOT met'})")
    f["long_run"] = long_run
    shipped, lines = shipped_training(MODELS_DIR)
    for line in lines:
        printer(line)
    f["shipped"] = shipped
    return f


def _run_core_benchmarks(ticks: int, printer: Callable[[str], None], pin: str,
                         sections: tuple[str, ...]) -> dict:
    layout = bench_layout()
    ref = bench_reference_tick(ticks)
    world = bench_world_tick(layout, ticks)
    stages = bench_stages(layout, ticks)
    printer(f"orr-nav bench ({pin}; {ticks} ticks per figure)")
    printer(
        f"scene: indoor_dynamic seed {layout.seed}: {layout.num_static} static obstacles, "
        f"{layout.agent_kinds.count('pedestrian')} pedestrians, "
        f"{layout.agent_kinds.count('robot')} robots, {cfg_beams(layout)} LiDAR beams"
    )
    printer(f"reference (1-system Drake diagram) tick: median {ref['median_ms']:.4f} ms")
    printer(
        f"world+sensors+monitor tick: median {world['median_ms']:.3f} ms, p90 {world['p90_ms']:.3f} ms, "
        f"p99 {world['p99_ms']:.3f} ms | {world['median_ms'] / ref['median_ms']:.1f}x reference | "
        f"{world['realtime_factor']:.0f}x faster than real time | target <= 1 ms: "
        f"{'met' if world['median_ms'] <= 1.0 else 'NOT met'}"
    )
    for name, s in stages.items():
        ratio = s["median_ms"] / ref["median_ms"]
        printer(f"  stage {name:16s} median {s['median_ms']:.3f} ms ({ratio:.1f}x reference)")
    result = {"pin": pin, "layout_seed": layout.seed, "num_static": layout.num_static,
              "reference_tick": ref, "world_tick": world, "stages": stages}
    if "perception" in sections:
        perception = bench_perception(max(ticks // 2, 50))
        printer("perception (issue 3):")
        for name, target in (("tracker", {}), ("relation_graph", {60: 0.3, 500: 5.0})):
            figs = perception[name]
            for n, f in figs.items():
                goal = target.get(n)
                met = goal is not None and f["median_ms"] <= goal
                verdict = "" if goal is None else f" | target <= {goal} ms: {'met' if met else 'NOT met'}"
                printer(f"  {name:15s} {n:4d} objects: median {f['median_ms']:.3f} ms, "
                        f"p90 {f['p90_ms']:.3f} ms "
                        f"({f['median_ms'] / ref['median_ms']:.0f}x reference){verdict}")
            printer(f"  {name:15s} growth: {_growth(figs)}")
        est = perception["estimator"]
        printer(f"  estimator (EKF)      update: median {est['median_ms']:.3f} ms, "
                f"p90 {est['p90_ms']:.3f} ms")
        result["perception"] = {k: ({str(n): f for n, f in v.items()} if k != "estimator" else v)
                                for k, v in perception.items()}
    if "planning" in sections:
        planning = {"global_planner": bench_global_planner(range(3)),
                    "dstar": bench_dstar(max(ticks // 2, 50)),
                    "dstar_outdoor": bench_dstar(max(ticks // 4, 25), scenario="outdoor_semistructured")}
        printer("planning (issue 4):")
        for name, f in planning["global_planner"].items():
            printer(f"  global plan {name:24s} median {1e3 * f['median_s']:7.1f} ms "
                    f"(max {1e3 * f['max_s']:.0f} ms), path {f['median_length_m']:.1f} m")
        for key in ("dstar", "dstar_outdoor"):
            d = planning[key]
            # The 2 ms target (issue 4) is the indoor incremental update's.
            goal = "" if key != "dstar" else (
                " | target <= 2 ms: " + ("met" if d["update_median_ms"] <= 2.0 else "NOT met"))
            printer(f"  D* Lite {d['scenario']} {d['grid'][0]}x{d['grid'][1]}: full search "
                    f"{d['full_search_ms']:.1f} ms; incremental update median "
                    f"{d['update_median_ms']:.2f} ms, "
                    f"p90 {d['update_p90_ms']:.2f} ms; whole step {d['tick_median_ms']:.2f} ms "
                    f"({d['tick_median_ms'] / ref['median_ms']:.0f}x reference tick) "
                    f"+ state copy {d['copy_median_ms']:.2f} ms{goal}")
        result["planning"] = planning
    return result
