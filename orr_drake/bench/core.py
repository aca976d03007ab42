"""The reference tick, the benchmark scene, and the world + sensors figures of ``orr-nav bench``
(printed, with their ratio to the reference tick, by ``bench.report``).

The reference is a minimal one-system Drake diagram stepped the same way in the same
process, so figures from different machines can be compared.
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
from orr_drake.plants.world import ObstacleWorld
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


def pin_one_core() -> str:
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


def bench_layout(num_static: int = 60, pedestrians: int = 8, overrides: dict | None = None) -> Layout:
    """An ``indoor_dynamic`` layout with about ``num_static`` obstacles and the given
    number of pedestrians (the first seed whose draw lands within ±2 obstacles);
    ``overrides``: further dotted scenario fields (the methods' ``navigation.*`` leave the
    layout as it is)."""
    cfg = load_scenario("indoor_dynamic", {"pedestrians.count": pedestrians, **(overrides or {})})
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


def cfg_beams(layout: Layout) -> int:
    """Number of LiDAR beams of the layout's scenario."""
    return layout.scenario.sensors.lidar.beams
