"""Benchmarks behind ``orr-nav bench``: the speed targets of the issues.

Each figure is printed with its ratio to a reference measured in the same process
(a minimal one-system Drake diagram stepped the same way), so figures from different
machines can be compared. The process is pinned to one core.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from orr_drake.config import load_scenario
from orr_drake.diagram import add_world_and_sensors
from orr_drake.geometry import ray_cast
from orr_drake.plants.layout import Layout, generate_layout
from orr_drake.seeding import episode_rng
from orr_drake.systems.detector import detect
from orr_drake.systems.lidar import beam_angles
from orr_drake.systems.monitor import check_step


class _Ticker(LeafSystem):
    """Reference system: one discrete state incremented each period."""

    def __init__(self, dt: float) -> None:
        super().__init__()
        self._x = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._update)
        self.DeclareVectorOutputPort("x", 1, self._out)

    def _update(self, context, state) -> None:
        state.set_value(self._x, context.get_discrete_state(self._x).get_value() + 1.0)

    def _out(self, context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._x).get_value())


def _pin_one_core() -> str:
    try:
        cpu = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
        return f"pinned to cpu {cpu}"
    except (AttributeError, OSError):
        return "not pinned"


def _stats(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e3
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99))}


def _time_calls(fn: Callable[[], object], n: int) -> dict[str, float]:
    fn()
    samples = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return _stats(samples)


def bench_layout(num_static: int = 60, pedestrians: int = 8) -> Layout:
    """An ``indoor_dynamic`` layout with about ``num_static`` obstacles and the given
    number of pedestrians (the first seed whose draw lands within ±2 obstacles)."""
    cfg = load_scenario("indoor_dynamic", {"pedestrians.count": pedestrians})
    for seed in range(200):
        layout = generate_layout(cfg, seed)
        peds = layout.agent_kinds.count("pedestrian")
        if abs(layout.num_static - num_static) <= 2 and peds == pedestrians:
            return layout
    raise RuntimeError("no benchmark layout found")


def bench_reference_tick(ticks: int) -> dict[str, float]:
    """Per-tick time of a one-system Drake diagram: the machine's reference."""
    builder = DiagramBuilder()
    builder.AddSystem(_Ticker(0.05))
    sim = Simulator(builder.Build())
    sim.Initialize()
    samples = []
    for k in range(ticks):
        t0 = time.perf_counter()
        sim.AdvanceTo((k + 1) * 0.05)
        samples.append(time.perf_counter() - t0)
    return _stats(samples)


def bench_world_tick(layout: Layout, ticks: int) -> dict[str, float]:
    """Per-tick time of world + robot + LiDAR + detector + IMU + monitor.

    The robot holds still (zero command); every sensor output is evaluated each tick,
    as a controller reading them would, and the monitor is re-armed if a pedestrian
    walks into the robot, so that every tick pays for the full collision check.
    """
    builder = DiagramBuilder()
    systems = add_world_and_sensors(builder, layout)
    zero = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(zero.get_output_port(), systems["robot"].GetInputPort("command"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    ctx = sim.get_context()
    ports = [
        (systems[name], systems[name].GetOutputPort(port))
        for name, port in (("lidar", "scan"), ("detector", "detections"), ("imu", "yaw_rate"))
    ]
    dt = layout.scenario.control_period_s
    monitor = systems["monitor"]
    samples = []
    for k in range(ticks + 20):
        mctx = monitor.GetMyMutableContextFromRoot(sim.get_mutable_context())
        xm = mctx.get_discrete_state_vector().get_value()
        if xm[0] != 0:  # re-arm a finished monitor so every tick pays its full cost
            xm = xm.copy()
            xm[0] = 0
            mctx.SetDiscreteState(xm)
        t0 = time.perf_counter()
        sim.AdvanceTo((k + 1) * dt)
        for system, port in ports:
            port.Eval(system.GetMyContextFromRoot(ctx))
        if k >= 20:
            samples.append(time.perf_counter() - t0)
    out = _stats(samples)
    out["realtime_factor"] = dt * 1e3 / out["median_ms"]
    return out


def bench_stages(layout: Layout, n: int) -> dict[str, dict[str, float]]:
    """Time of the plain functions behind each sensor and the monitor, alone."""
    cfg = layout.scenario
    from orr_drake.plants.world import ObstacleWorld

    world = ObstacleWorld(layout, cfg.control_period_s)
    wctx = world.CreateDefaultContext()
    world.GetInputPort("robot_pose").FixValue(wctx, layout.start)
    world.GetInputPort("robot_velocity").FixValue(wctx, np.zeros(2))
    objects = world.GetOutputPort("objects").Eval(wctx)
    circles = np.vstack([layout.circles, objects.dynamic_circles()])
    angles = layout.start[2] + beam_angles(cfg.sensors.lidar)
    rng = episode_rng(0, 0)
    dyn = objects.dynamic_circles()
    tick = [0]

    def world_update() -> None:
        # The update result is cached in the Context: store it back so each call recomputes.
        tick[0] += 1
        wctx.SetTime(tick[0] * cfg.control_period_s)
        wctx.SetDiscreteState(world.EvalUniquePeriodicDiscreteUpdate(wctx))

    return {
        "world_update": _time_calls(world_update, n),
        "lidar_ray_cast": _time_calls(
            lambda: ray_cast(layout.start[:2], angles, cfg.sensors.lidar.range_max, layout.size,
                             layout.boxes, circles), n),
        "detector": _time_calls(
            lambda: detect(layout.start, objects, cfg.sensors.detector, 800.0, layout.size,
                           (layout.boxes, layout.circles), rng), n),
        "monitor_check": _time_calls(
            lambda: check_step(layout.start[:2], layout.start[:2] + 0.05, cfg.robot.radius, layout.size,
                               layout.boxes, layout.circles, dyn[:, :2], dyn[:, :2] + 0.05, dyn[:, 2]), n),
    }


def bench_perception(ticks: int, sizes: tuple[int, ...] = (10, 60, 500)) -> dict:
    """Tracker and relation-graph update times at several object counts, and the EKF."""
    from orr_drake.reasoning import bench_relation_graph
    from orr_drake.systems.estimator import bench_estimator
    from orr_drake.systems.tracker import bench_tracker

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


SECTIONS = ("world", "perception", "planning", "decision", "training")


def run_benchmarks(ticks: int = 400, printer: Callable[[str], None] = print,
                   sections: tuple[str, ...] = SECTIONS, training_steps: int = 1024) -> dict:
    """Run the benchmarks of ``sections``, print a report and return the figures."""
    unknown = [s for s in sections if s not in SECTIONS]
    if unknown:
        raise ValueError(f"unknown benchmark sections {unknown}; expected some of {', '.join(SECTIONS)}")
    all_cpus = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    pin = _pin_one_core()
    out: dict = {"pin": pin}
    if any(s in sections for s in ("world", "perception", "planning")):
        out.update(_run_core_benchmarks(ticks, printer, pin, sections))
    if "decision" in sections:
        out["decision"] = _run_decision_benchmark(max(ticks // 2, 50), printer)
    if "training" in sections and training_steps > 0:
        if all_cpus is not None:
            os.sched_setaffinity(0, all_cpus)  # PPO's env workers need every core
        out["training"] = _run_training_benchmark(training_steps, printer)
    return out


def _run_decision_benchmark(ticks: int, printer: Callable[[str], None]) -> dict:
    from orr_drake.controllers.orr_method import MODELS_DIR
    from orr_drake.learning.bench import STAGES, bench_decision

    shipped = MODELS_DIR / "orr_indoor_dynamic" / "policy.pt"
    policy = shipped if shipped.is_file() else None
    printer(f"decision response (issue 5): sensors' outputs -> wheel command, one tick, "
            f"{'shipped orr policy' if policy else 'orr network with random weights'}")
    figures = {}
    for n in (10, 60, 200):
        f = bench_decision(n, ticks, policy)
        figures[str(n)] = f
        tot = f["total"]
        goal = "" if n != 60 else (" | target <= 2 ms: " + ("met" if tot["median_ms"] <= 2.0 else "NOT met"))
        printer(f"  {n:3d} objects ({f['tracks']} tracks): median {tot['median_ms']:.3f} ms, "
                f"p99 {tot['p99_ms']:.3f} ms{goal}")
        printer("      " + ", ".join(f"{s} {f[s]['median_ms']:.3f}" for s in STAGES) + " (stage medians, ms)")
    return figures


def _run_training_benchmark(steps: int, printer: Callable[[str], None]) -> dict:
    import json

    from orr_drake.controllers.orr_method import MODELS_DIR
    from orr_drake.learning.bench import bench_training_throughput

    f = bench_training_throughput(steps, n_envs=2)
    printer(f"training throughput (issue 5): PPO on indoor_dynamic, 2 env processes: "
            f"{f['steps_per_s']:.1f} env steps/s including updates "
            f"({f['steps']} steps in {f['wall_s']:.1f} s)")
    shipped = {}
    for meta_path in sorted(MODELS_DIR.glob("*/metadata.json")):
        meta = json.loads(meta_path.read_text())
        imitation = meta.get("imitation") or {}
        total = float(meta.get("wall_time_s") or 0.0) + float(imitation.get("wall_time_s") or 0.0)
        shipped[meta_path.parent.name] = {"wall_time_s": total, "ppo_steps": meta.get("steps"),
                                          "imitation_steps": imitation.get("env_steps")}
        printer(f"  shipped {meta_path.parent.name}: trained in {total / 60:.1f} min "
                f"({imitation.get('env_steps', 0)} DAgger env steps + {meta.get('steps')} PPO steps)")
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
        from orr_drake.controllers.global_planner import bench_global_planner
        from orr_drake.controllers.local_planner import bench_dstar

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


def cfg_beams(layout: Layout) -> int:
    """Number of LiDAR beams of the layout's scenario."""
    return layout.scenario.sensors.lidar.beams
