"""The ``classical`` reference method: OMPL global path + D* Lite avoidance + pure pursuit + PID.

Wiring (every stage direct feedthrough except D* Lite's own state, so a pose estimate
reaches the command in the same tick)::

    GlobalPlanner ─ waypoints ─┐
    DStarLitePlanner ─ local_path ─► PathSelector ─ path ─► PathFollower ─► SpeedGovernor ─► PidTracker
                                                                                               └► command
    pose_estimate, tracks ─────┘                                     scan ─┘      velocity_estimate ─┘
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

from orr_drake.controllers.evasion import EvasionGuard
from orr_drake.controllers.global_planner import GlobalPlanner
from orr_drake.controllers.local_planner import DStarLitePlanner
from orr_drake.controllers.path_follower import PathFollower
from orr_drake.controllers.path_selector import PathSelector
from orr_drake.controllers.pid import PidTracker
from orr_drake.controllers.recovery import RecoveryBehavior
from orr_drake.controllers.safety import SpeedGovernor
from orr_drake.plants.layout import Layout
from orr_drake.systems.scan_segments import ScanSegmenter, scan_tracker_params
from orr_drake.systems.tracker import KalmanTracker


def add_dstar_chain(
    b: DiagramBuilder, layout: Layout, local_planner: LeafSystem | None = None,
    follower_name: str = "path_follower",
) -> tuple[LeafSystem, LeafSystem, LeafSystem]:
    """Add D* Lite's planner, a pure-pursuit follower and the speed governor to ``b``,
    governor fed by the follower. The follower's ``path`` input is left to the caller.

    Returns ``(local_planner, follower, governor)``.
    """
    cfg = layout.scenario
    dt = cfg.control_period_s
    memory = cfg.navigation.blocked_memory_s
    local = b.AddNamedSystem("local_planner", local_planner or DStarLitePlanner(
        layout, dt=dt, blocked_memory_s=memory, on_demand=cfg.navigation.dstar_on_demand,
        track_memory_s=cfg.navigation.track_memory_s, track_window_m=cfg.navigation.track_window_m))
    follow = b.AddNamedSystem(follower_name, PathFollower(layout))
    governor = b.AddNamedSystem("speed_governor", SpeedGovernor(
        cfg.sensors.lidar, cfg.robot.radius, dt=dt, guard_reverse=cfg.navigation.reverse_guard,
        scan_median=cfg.navigation.scan_median,
        keep_footprint=cfg.navigation.keep_footprint))
    b.Connect(follow.GetOutputPort("velocity_reference"), governor.GetInputPort("velocity_reference"))
    if memory > 0 and local.HasInputPort("blocked_time"):
        # The spots where the governor holds the robot stay blocked for D* Lite a while.
        b.Connect(governor.GetOutputPort("blocked_time"), local.GetInputPort("blocked_time"))
    return local, follow, governor


def make_recovery(layout: Layout) -> RecoveryBehavior:
    """The ``RecoveryBehavior`` for ``layout``'s robot, goal and LiDAR."""
    cfg = layout.scenario
    return RecoveryBehavior(cfg.sensors.lidar, cfg.robot.radius, layout.goal, cfg.task.goal_tolerance,
                            dt=cfg.control_period_s, escalate=cfg.navigation.recovery_escalation,
                            keep_footprint=cfg.navigation.keep_footprint)


def add_local_behaviours(b: DiagramBuilder, layout: Layout, reference,
                         velocity_estimate: bool = False) -> tuple:
    """Put the scenario's evasion and recovery (``navigation.evasion``, ``navigation.recovery``)
    after the command port ``reference``, reading the diagram's exported ``pose_estimate``,
    ``tracks`` and ``scan`` inputs, and ``velocity_estimate`` where the diagram exports one
    already (``velocity_estimate=True``). Returns ``(the last command port, {name: system})``."""
    cfg = layout.scenario
    added = {}
    if cfg.navigation.evasion:
        added["evasion"] = evasion = b.AddNamedSystem("evasion", EvasionGuard(
            cfg, cfg.navigation.evasion_horizon_s, cfg.navigation.evasion_margin,
            cfg.navigation.evasion_uncertainty, layout, cfg.navigation.evasion_restart,
            cfg.navigation.evasion_turn_deg, cfg.navigation.evasion_turn_within,
            cfg.navigation.evasion_interaction))
        if cfg.navigation.evasion_scan:
            # LiDAR-only objects, tracked all round, for what the detector does not see.
            segmenter = b.AddNamedSystem("scan_segmenter", ScanSegmenter(layout, cfg.sensors.lidar))
            scan_tracker = b.AddNamedSystem("scan_tracker", KalmanTracker(cfg.control_period_s,
                                                                          scan_tracker_params()))
            for port in ("scan", "pose_estimate"):
                b.ConnectInput(port, segmenter.GetInputPort(port))
            b.Connect(segmenter.GetOutputPort("observations"), scan_tracker.GetInputPort("observations"))
            b.ConnectInput("pose_estimate", scan_tracker.GetInputPort("pose_estimate"))
            b.Connect(scan_tracker.GetOutputPort("tracks"), evasion.GetInputPort("scan_tracks"))
    if cfg.navigation.recovery:
        added["recovery"] = b.AddNamedSystem("recovery", make_recovery(layout))
    for system in added.values():
        b.Connect(reference, system.GetInputPort("velocity_reference"))
        ports = ("pose_estimate", "tracks", "scan", *(("velocity_estimate",) if velocity_estimate else ()))
        for port in ports:
            if system.HasInputPort(port):
                b.ConnectInput(port, system.GetInputPort(port))
        reference = system.GetOutputPort("velocity_reference")
    return reference, added


def make_classical(layout: Layout, local_planner: LeafSystem | None = None,
                   with_pid: bool = True, global_path: np.ndarray | None = None,
                   local_behaviours: bool = True) -> Diagram:
    """The classical method for ``layout`` as a Diagram.

    Exported inputs: ``pose_estimate``, ``velocity_estimate``, ``tracks``, ``scan``; outputs
    ``command`` (the PID's), ``velocity_reference`` (the governed ``[v, w]`` before the PID,
    what a learned policy's action maps to: the imitation label), ``path`` (the path it
    follows: the global path, or D* Lite's where that is blocked; the learned methods'
    guide) and ``selection``.
    ``local_planner`` replaces the D* Lite planner (any system with ``pose_estimate`` and
    ``tracks`` inputs and a ``local_path`` output). ``with_pid=False`` leaves the PID out
    (no ``velocity_estimate`` input, no ``command`` output): what the learned methods and
    the gym env use, which only read its ``path`` and ``velocity_reference``.
    ``global_path`` is the layout's global path when the caller has already planned it
    (``plan_global_path(layout, layout.seed)``, as the gym env does at reset).
    ``local_behaviours`` puts the scenario's ``EvasionGuard`` and ``RecoveryBehavior`` (where
    ``navigation.evasion`` / ``navigation.recovery`` switch them on; ``add_local_behaviours``)
    after the speed governor, so ``velocity_reference`` is the last one's output; False
    leaves both out (``orr`` adds its own after its arbiter).
    """
    cfg = layout.scenario
    dt = cfg.control_period_s
    b = DiagramBuilder()
    glob = b.AddNamedSystem("global_planner", GlobalPlanner(layout, layout.seed, path=global_path))
    local, follow, governor = add_dstar_chain(b, layout, local_planner)
    nav = cfg.navigation
    select = b.AddNamedSystem("path_selector", PathSelector(
        cfg.robot.radius + 0.3, dt=dt, commitment_s=nav.route_commitment_s,
        switch_margin=nav.route_switch_margin))
    b.Connect(glob.GetOutputPort("waypoints"), select.GetInputPort("global_path"))
    b.Connect(local.GetOutputPort("local_path"), select.GetInputPort("local_path"))
    if local.HasInputPort("demand"):
        b.Connect(select.GetOutputPort("local_demand"), local.GetInputPort("demand"))
    b.Connect(select.GetOutputPort("path"), follow.GetInputPort("path"))
    b.ExportInput(governor.GetInputPort("scan"), "scan")
    b.Connect(governor.GetOutputPort("blocked_time"), select.GetInputPort("blocked_time"))
    b.ExportInput(follow.GetInputPort("pose_estimate"), "pose_estimate")
    b.ConnectInput("pose_estimate", local.GetInputPort("pose_estimate"))
    b.ConnectInput("pose_estimate", select.GetInputPort("pose_estimate"))
    b.ExportInput(local.GetInputPort("tracks"), "tracks")
    b.ConnectInput("tracks", select.GetInputPort("tracks"))
    reference = governor.GetOutputPort("velocity_reference")
    if with_pid:
        pid = b.AddNamedSystem("pid", PidTracker(cfg.robot, layout.friction, dt))
        b.ExportInput(pid.GetInputPort("velocity_estimate"), "velocity_estimate")
    if local_behaviours:
        reference, _ = add_local_behaviours(b, layout, reference, velocity_estimate=with_pid)
    if with_pid:
        b.Connect(reference, pid.GetInputPort("velocity_reference"))
        b.ExportOutput(pid.GetOutputPort("command"), "command")
    b.ExportOutput(reference, "velocity_reference")
    b.ExportOutput(select.GetOutputPort("path"), "path")
    b.ExportOutput(select.GetOutputPort("selection"), "selection")
    diagram = b.Build()
    diagram.set_name("classical")
    return diagram
