"""The ``dqn_slam`` baseline as a diagram: online occupancy map → DQN (greedy) → PID.

    scan, pose_estimate ─► OccupancyMapper ─ local_map ─┐
    planner path ─► ObservationBuilder ─ robot ─────────┴► DqnPolicySystem ─► PidTracker ─► command
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from pydrake.systems.framework import BasicVector, Context, Diagram, DiagramBuilder, LeafSystem

from orr_drake.plants.layout import Layout
from orr_drake.timing import timed


class DqnPolicySystem(LeafSystem):
    """Greedy action of a dqn_slam Q-network, as ``[v, w]`` (the env's action scaling).

    Input ports: ``robot`` (8), ``local_map`` (32·32). Output: ``policy_command`` (2).
    """

    def __init__(self, checkpoint_path: str | Path, v_min: float, v_max: float, w_max: float) -> None:
        super().__init__()
        from orr_drake.learning.dqn import ACTIONS, MAP_SIZE, load_dqn_policy
        from orr_drake.learning.env import action_to_velocity

        self._q, self.config = load_dqn_policy(checkpoint_path)
        self._actions = np.asarray(self.config.get("actions", ACTIONS.tolist()), dtype=float)
        self._map = MAP_SIZE
        self._limits = (float(v_min), float(v_max), float(w_max))
        self._scale = action_to_velocity
        self._robot = self.DeclareVectorInputPort("robot", int(self.config["robot_dim"]))
        self._local = self.DeclareVectorInputPort("local_map", MAP_SIZE * MAP_SIZE)
        self.DeclareVectorOutputPort("policy_command", 2, self._calc)

    def action_index(self, robot: np.ndarray, local_map: np.ndarray) -> int:
        """argmax_a Q(s, a) (ties: the lowest index)."""
        with torch.inference_mode():
            obs = {"robot": torch.as_tensor(np.nan_to_num(robot), dtype=torch.float32)[None],
                   "map": torch.as_tensor(np.nan_to_num(local_map, nan=1.0), dtype=torch.float32)
                   .reshape(1, 1, self._map, self._map)}
            return int(torch.argmax(self._q(obs), dim=1)[0])

    @timed("policy")
    def _calc(self, context: Context, output: BasicVector) -> None:
        k = self.action_index(np.asarray(self._robot.Eval(context)), np.asarray(self._local.Eval(context)))
        output.SetFromVector(self._scale(self._actions[k], *self._limits))


def make_dqn_slam(layout: Layout, policy: str | Path | None = None) -> Diagram:
    """The ``dqn_slam`` method (policy: ``models/dqn_slam_<scenario>/policy.pt`` by default).

    Exported inputs: ``pose_estimate``, ``velocity_estimate``, ``scan``, ``graph``, ``tracks``;
    output ``command``.
    """
    from orr_drake.controllers.classical import make_classical
    from orr_drake.controllers.orr_method import ObservationBuilder, resolve_policy
    from orr_drake.controllers.pid import PidTracker
    from orr_drake.learning.dqn import MAP_CELL, MAP_SIZE
    from orr_drake.systems.lidar import beam_angles
    from orr_drake.systems.mapping import OccupancyMapper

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
    planner = b.AddNamedSystem("planner", make_classical(layout))  # the guide path, as in training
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
    b.ConnectInput("velocity_estimate", planner.GetInputPort("velocity_estimate"))
    b.ConnectInput("velocity_estimate", pid.GetInputPort("velocity_estimate"))
    b.ExportOutput(pid.GetOutputPort("command"), "command")
    diagram = b.Build()
    diagram.set_name("dqn_slam")
    return diagram


__all__ = ["DqnPolicySystem", "make_dqn_slam"]
