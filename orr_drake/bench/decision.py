"""Decision response time: the sensors' outputs to the wheel command, one tick.

Decision response: wall time from the sensors' outputs to the wheel command for one tick,
through the systems of the ``orr`` diagram that lie on that path: SensorFusion →
KalmanTracker → RelationGraph → the classical planner (the policy's guide path and the
fallback command: path selection, D* Lite, pure pursuit, speed governor) →
ObservationBuilder → PolicySystem → its speed governor (shield) → Arbiter → PidTracker.
The chain is a Drake diagram (the ``orr`` method diagram itself behind fusion, tracker and
graph) whose inputs (detections, scan, pose and velocity estimates) are fixed each tick;
each stage is timed by evaluating its output ports in chain order, so each ``Eval``
computes exactly that stage from cached upstream values (the sum is what evaluating the
wheel command alone costs, plus a few µs of port calls).

Objects: ``num_objects`` pedestrians circling around the robot (the tracker benchmark's
motion), detected each tick in the robot frame with the detector's noise.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from orr_drake.bench.core import bench_layout
from orr_drake.geometry import ray_cast
from orr_drake.learning.imitation import save_policy_state
from orr_drake.learning.train import policy_config_for
from orr_drake.methods.orr import make_orr
from orr_drake.objects import DYNAMIC, Detections
from orr_drake.policy.networks import build_policy
from orr_drake.reasoning import params_for_scenario
from orr_drake.systems.fusion import SensorFusion
from orr_drake.systems.lidar import beam_angles
from orr_drake.systems.relation_graph import RelationGraph
from orr_drake.systems.tracker import KalmanTracker

STAGES = ("fusion", "tracking", "relation_graph", "planner", "observation", "policy", "shield", "arbiter",
          "pid")


def _random_policy_file(directory: Path, sizes: dict[str, int]) -> Path:
    """A ``policy.pt`` of the ``orr`` network with random weights (timing does not depend on them)."""
    torch.manual_seed(0)
    config = policy_config_for("orr", sizes)
    path = directory / "policy.pt"
    save_policy_state(path, config, build_policy(config))
    return path


def bench_decision(num_objects: int, ticks: int = 200, policy: str | Path | None = None,
                   warmup: int = 40, seed: int = 0,
                   overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Per-tick decision response time at ``num_objects`` objects.

    ``overrides``: dotted scenario fields for the method (e.g.
    ``{"navigation.track_window_m": 3.0}``), the scene's layout unchanged.

    Returns ``total`` and one entry per stage in ``STAGES``, each ``median_ms``/``p99_ms``,
    and ``tracks`` / ``graph_nodes`` at the end (what the chain carried).
    """
    layout = bench_layout(overrides=overrides)
    cfg = layout.scenario
    dt = cfg.control_period_s
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(policy) if policy else _random_policy_file(
            Path(tmp), {"robot_dim": 8, "scan_beams": 90, "max_nodes": 32, "node_dim": 9})
        method = make_orr(layout, path)
    b = DiagramBuilder()
    fusion = b.AddNamedSystem("fusion", SensorFusion(cfg.sensors.lidar, cfg.sensors.detector))
    tracker = b.AddNamedSystem("tracker", KalmanTracker(dt))
    graph = b.AddNamedSystem("relation_graph", RelationGraph(layout.goal, dt, params_for_scenario(cfg)))
    orr = b.AddNamedSystem("method", method)
    c = b.Connect
    c(fusion.GetOutputPort("observations"), tracker.GetInputPort("observations"))
    c(tracker.GetOutputPort("tracks"), graph.GetInputPort("tracks"))
    c(tracker.GetOutputPort("tracks"), orr.GetInputPort("tracks"))
    c(graph.GetOutputPort("graph"), orr.GetInputPort("graph"))
    b.ExportInput(fusion.GetInputPort("detections"), "detections")
    b.ExportInput(fusion.GetInputPort("scan"), "scan")
    b.ConnectInput("scan", orr.GetInputPort("scan"))
    b.ExportInput(tracker.GetInputPort("pose_estimate"), "pose_estimate")
    b.ConnectInput("pose_estimate", graph.GetInputPort("pose_estimate"))
    b.ConnectInput("pose_estimate", orr.GetInputPort("pose_estimate"))
    b.ExportInput(graph.GetInputPort("velocity_estimate"), "velocity_estimate")
    b.ConnectInput("velocity_estimate", orr.GetInputPort("velocity_estimate"))
    diagram = b.Build()
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    pose = np.asarray(layout.start, dtype=float)
    diagram.GetInputPort("pose_estimate").FixValue(root, pose)
    diagram.GetInputPort("velocity_estimate").FixValue(root, np.array([0.5, 0.0]))
    scan = ray_cast(pose[:2], pose[2] + beam_angles(cfg.sensors.lidar), cfg.sensors.lidar.range_max,
                    layout.size, layout.boxes, layout.circles)
    diagram.GetInputPort("scan").FixValue(root, scan)
    det_port = diagram.GetInputPort("detections")
    det_port.FixValue(root, AbstractValue.Make(Detections.empty()))
    sim.Initialize()
    planner = method.GetSubsystemByName("planner")
    sub = {name: method.GetSubsystemByName(name) for name in ("observation", "policy", "policy_shield",
                                                              "arbiter", "pid")}
    ports = [(fusion, [fusion.GetOutputPort("observations")]), (tracker, [tracker.GetOutputPort("tracks")]),
             (graph, [graph.GetOutputPort("graph")]),
             (planner, [planner.GetOutputPort("path"), planner.GetOutputPort("velocity_reference")]),
             (sub["observation"], [sub["observation"].GetOutputPort("graph_obs")]),
             (sub["policy"], [sub["policy"].GetOutputPort("policy_command")]),
             (sub["policy_shield"], [sub["policy_shield"].GetOutputPort("velocity_reference")]),
             (sub["arbiter"], [sub["arbiter"].GetOutputPort("command")]),
             (sub["pid"], [sub["pid"].GetOutputPort("command")])]
    rng = np.random.default_rng(seed)
    n = int(num_objects)
    cols = int(np.ceil(np.sqrt(n)))
    grid = (np.column_stack([np.arange(n) % cols, np.arange(n) // cols]) - (cols - 1) / 2) * 2.5
    grid[:, 0] += 1.5  # keep the robot itself clear of the nearest circles
    radius = rng.uniform(0.5, 0.9, n)
    omega = rng.uniform(0.8, 1.4, n) * rng.choice([-1.0, 1.0], n)
    phase = rng.uniform(0.0, 2 * np.pi, n)
    samples = np.zeros((ticks, len(STAGES)))
    for k in range(warmup + ticks):
        ang = phase + omega * k * dt
        pos = grid + radius[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        vel = (omega * radius)[:, None] * np.column_stack([-np.sin(ang), np.cos(ang)])
        det = Detections(types=np.full(n, DYNAMIC), kinds=np.zeros(n, dtype=np.int64),
                         positions=pos + 0.05 * rng.standard_normal((n, 2)),
                         velocities=vel + 0.1 * rng.standard_normal((n, 2)),
                         sizes=np.full((n, 2), 0.3), confidences=np.full(n, 0.9), truth_ids=np.arange(n))
        sim.AdvanceTo(k * dt)
        det_port.FixValue(root, AbstractValue.Make(det))
        times = []
        for system, system_ports in ports:
            ctx = system.GetMyContextFromRoot(root)
            t0 = time.perf_counter()
            for port in system_ports:
                port.Eval(ctx)
            times.append(time.perf_counter() - t0)
        if k >= warmup:
            samples[k - warmup] = times
    ms = samples * 1e3
    total = ms.sum(axis=1)

    def stats(a: np.ndarray) -> dict[str, float]:
        return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99))}

    out: dict[str, Any] = {"total": stats(total), **{name: stats(ms[:, i]) for i, name in enumerate(STAGES)}}
    g = graph.GetOutputPort("graph").Eval(graph.GetMyContextFromRoot(root))
    out["tracks"] = len(tracker.GetOutputPort("tracks").Eval(tracker.GetMyContextFromRoot(root)))
    out["graph_nodes"] = len(g)
    return out


__all__ = ["STAGES", "bench_decision"]
