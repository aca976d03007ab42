"""The ``dqn_slam`` baseline as a diagram: online occupancy map → DQN (greedy) → PID.

    scan, pose_estimate ─► OccupancyMapper ─ local_map ─┐
    planner path ─► ObservationBuilder ─ robot ─────────┴► DqnPolicySystem ─► PidTracker ─► command
"""

from __future__ import annotations

from pathlib import Path

from pydrake.systems.framework import Diagram, DiagramBuilder

from orr_drake.controllers.pid import PidTracker
from orr_drake.methods.classical import make_classical
from orr_drake.plants.layout import Layout
from orr_drake.policy.blocks import ObservationBuilder
from orr_drake.policy.checkpoint import resolve_policy
from orr_drake.policy.dqn import MAP_CELL, MAP_SIZE, DqnPolicySystem
from orr_drake.systems.lidar import beam_angles
from orr_drake.systems.mapping import OccupancyMapper


def make_dqn_slam(layout: Layout, policy: str | Path | None = None) -> Diagram:
    """The ``dqn_slam`` method (policy: ``models/dqn_slam_<scenario>/policy.pt`` by default).

    Exported inputs: ``pose_estimate``, ``velocity_estimate``, ``scan``, ``graph``, ``tracks``;
    outputs ``command`` and ``velocity_reference`` (the policy's command, the PID's reference).
    """
    cfg = layout.scenario
    robot = cfg.robot
    dt = cfg.control_period_s
    lidar = cfg.sensors.lidar
    b = DiagramBuilder()
    pol = b.AddNamedSystem("policy", DqnPolicySystem(resolve_policy(layout, policy, "dqn_slam"), robot.v_min,
                                                     robot.v_max, robot.w_max))
    mapper = b.AddNamedSystem("mapper", OccupancyMapper(
        layout.size, beam_angles(lidar), lidar.range_max, dt=dt, crop_size=MAP_SIZE, crop_cell=MAP_CELL))
    obs = b.AddNamedSystem("observation", ObservationBuilder(layout, 1, 2, relation_features=False))
    # The guide path, as in training (its PID is not needed: only the path is read).
    planner = b.AddNamedSystem("planner", make_classical(layout, with_pid=False))
    pid = b.AddNamedSystem("pid", PidTracker(robot, layout.friction, dt))
    b.Connect(planner.GetOutputPort("path"), obs.GetInputPort("global_path"))
    b.Connect(obs.GetOutputPort("robot"), pol.GetInputPort("robot"))
    b.Connect(mapper.GetOutputPort("local_map"), pol.GetInputPort("local_map"))
    b.Connect(pol.GetOutputPort("policy_command"), pid.GetInputPort("velocity_reference"))
    b.ExportInput(obs.GetInputPort("pose_estimate"), "pose_estimate")
    b.ConnectInput("pose_estimate", mapper.GetInputPort("pose_estimate"))
    b.ExportInput(obs.GetInputPort("scan"), "scan")
    b.ConnectInput("scan", mapper.GetInputPort("scan"))
    for name in ("graph", "tracks"):
        b.ExportInput(obs.GetInputPort(name), name)
    b.ConnectInput("tracks", planner.GetInputPort("tracks"))
    b.ConnectInput("pose_estimate", planner.GetInputPort("pose_estimate"))
    b.ConnectInput("scan", planner.GetInputPort("scan"))
    b.ExportInput(obs.GetInputPort("velocity_estimate"), "velocity_estimate")
    b.ConnectInput("velocity_estimate", pid.GetInputPort("velocity_estimate"))
    b.ExportOutput(pid.GetOutputPort("command"), "command")
    b.ExportOutput(pol.GetOutputPort("policy_command"), "velocity_reference")
    diagram = b.Build()
    diagram.set_name("dqn_slam")
    return diagram


__all__ = ["make_dqn_slam"]
