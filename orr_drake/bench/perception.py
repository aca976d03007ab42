"""Perception benchmarks: the Kalman tracker and the EKF, per update."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from orr_drake.bench.core import bench_layout
from orr_drake.diagram import add_world_and_sensors
from orr_drake.objects import DYNAMIC, Observations
from orr_drake.systems.estimator import RobotStateEstimator
from orr_drake.systems.tracker import KalmanTracker, TrackerParams, TrackState, tracker_step


def bench_tracker(num_objects: int, ticks: int = 200, dt: float = 0.05, seed: int = 0) -> dict:
    """Time one full ``tracker_step`` (predict + associate + update + birth/deletion) at
    steady state with ``num_objects`` moving objects (section 3.2.2; the target is
    60 objects well under 1 ms).

    Objects circle (radius 0.5–0.9 m, 0.8–1.4 rad/s: up to 1.3 m/s and 1.8 m/s²) around the
    nodes of a 2.5 m grid, so they never overlap, and are seen each tick with the
    detector's default noise (σ_p 0.05–0.1 m, σ_v 0.1 m/s) and 5 % misses. The first 40
    ticks (track confirmation) are not timed. Returns the median / p90 ms of the plain
    step and of the same update through the ``KalmanTracker`` system (output ``Eval`` plus
    ``CalcUnrestrictedUpdate``), the confirmed track count at the end and the fraction of
    timed ticks in which every object is held by exactly one confirmed track.
    """
    rng = np.random.default_rng(seed)
    cols = int(np.ceil(np.sqrt(num_objects)))
    grid = np.column_stack([np.arange(num_objects) % cols, np.arange(num_objects) // cols]) * 2.5
    radius = rng.uniform(0.5, 0.9, num_objects)
    omega = rng.uniform(0.8, 1.4, num_objects) * rng.choice([-1.0, 1.0], num_objects)
    phase = rng.uniform(0.0, 2 * np.pi, num_objects)
    warm = 40
    params = TrackerParams()
    frames = []
    for k in range(warm + ticks):
        ang = phase + omega * k * dt
        pos = grid + radius[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        vel = (omega * radius)[:, None] * np.column_stack([-np.sin(ang), np.cos(ang)])
        seen = rng.random(num_objects) >= 0.05
        n = int(seen.sum())
        sig = 0.05 * (1.0 + rng.uniform(1.0, 8.0, n) / 8.0)
        frames.append(Observations(
            types=np.full(n, DYNAMIC), kinds=np.zeros(n, dtype=np.int64),
            positions=pos[seen] + sig[:, None] * rng.standard_normal((n, 2)),
            velocities=vel[seen] + 0.1 * rng.standard_normal((n, 2)),
            sizes=np.full((n, 2), 0.3), confidences=np.full(n, 0.9), position_sigmas=sig,
            lidar_refined=np.zeros(n, dtype=bool), truth_ids=np.flatnonzero(seen),
        ))

    state = TrackState.empty()
    samples, held = [], 0
    for k, obs in enumerate(frames):
        t0 = time.perf_counter()
        state = tracker_step(state, obs, k, dt, params)
        elapsed = time.perf_counter() - t0
        if k >= warm:
            samples.append(elapsed)
            c = state.confirmed
            held += int(c.sum() == num_objects and len(np.unique(state.truth_ids[c])) == num_objects)

    tracker = KalmanTracker(dt, params)
    ctx = tracker.CreateDefaultContext()
    tracker.GetInputPort("pose_estimate").FixValue(ctx, np.zeros(3))
    obs_port = tracker.GetInputPort("observations")
    out_port = tracker.GetOutputPort("tracks")
    scratch_ctx = tracker.CreateDefaultContext()  # owns the State the update writes into
    scratch = scratch_ctx.get_mutable_state()
    sys_samples = []
    for k, obs in enumerate(frames):
        ctx.SetTime(k * dt)
        obs_port.FixValue(ctx, obs)
        t0 = time.perf_counter()
        out_port.Eval(ctx)
        tracker.CalcForcedUnrestrictedUpdate(ctx, scratch)
        ctx.SetAbstractState(0, scratch.get_abstract_state(0).get_value())
        elapsed = time.perf_counter() - t0
        if k >= warm:
            sys_samples.append(elapsed)
    a = np.asarray(samples) * 1e3
    b = np.asarray(sys_samples) * 1e3
    return {
        "num_objects": num_objects,
        "median_ms": float(np.median(a)),
        "p90_ms": float(np.percentile(a, 90)),
        "system_median_ms": float(np.median(b)),
        "system_p90_ms": float(np.percentile(b, 90)),
        "confirmed_tracks": int(state.confirmed.sum()),
        "fraction_ticks_all_held": held / max(ticks, 1),
    }


def bench_estimator(ticks: int = 400) -> dict[str, float]:
    """Time per ``RobotStateEstimator`` update (predict + map correction) on
    ``indoor_dynamic`` (``bench_layout``).

    The robot turns on the spot among walking pedestrians (no collisions, realistic
    scans); the inputs and priors of each tick are recorded, then each update is timed
    on a standalone context (fresh cache every time). Returns median / p90 / p99 ms.
    """
    layout = bench_layout()
    dt = layout.scenario.control_period_s
    builder = DiagramBuilder()
    systems = add_world_and_sensors(builder, layout)
    est = builder.AddNamedSystem("estimator", RobotStateEstimator(layout, dt))
    cmd = builder.AddSystem(ConstantVectorSource(np.array([0.0, 0.6])))
    builder.Connect(cmd.get_output_port(), systems["robot"].GetInputPort("command"))
    builder.Connect(systems["robot"].GetOutputPort("odometry"), est.GetInputPort("odometry"))
    builder.Connect(systems["imu"].GetOutputPort("yaw_rate"), est.GetInputPort("yaw_rate"))
    builder.Connect(systems["lidar"].GetOutputPort("scan"), est.GetInputPort("scan"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.Initialize()
    root = sim.get_context()
    records = []
    for k in range(ticks):
        ectx = est.GetMyContextFromRoot(root)
        records.append((
            ectx.get_discrete_state_vector().get_value().copy(),
            est.GetInputPort("odometry").Eval(ectx).copy(),
            est.GetInputPort("yaw_rate").Eval(ectx).copy(),
            est.GetInputPort("scan").Eval(ectx).copy(),
        ))
        sim.AdvanceTo((k + 1) * dt)
    alone = RobotStateEstimator(layout, dt)
    ctx = alone.CreateDefaultContext()
    ports = [alone.GetInputPort(n) for n in ("odometry", "yaw_rate", "scan")]
    alone.EvalUniquePeriodicDiscreteUpdate(ctx)  # warm the ray caster's compilation
    samples = []
    for prior, *inputs in records:
        ctx.SetDiscreteState(prior)
        for port, value in zip(ports, inputs, strict=True):
            port.FixValue(ctx, value)
        t0 = time.perf_counter()
        alone.EvalUniquePeriodicDiscreteUpdate(ctx)
        samples.append(time.perf_counter() - t0)
    ms = np.asarray(samples) * 1e3
    return {"median_ms": float(np.median(ms)), "p90_ms": float(np.percentile(ms, 90)),
            "p99_ms": float(np.percentile(ms, 99)), "ticks": len(samples)}
