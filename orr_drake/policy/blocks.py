"""Torch-free blocks of the policy's contract: the observation builder and the action map.

``ObservationBuilder`` turns the tick's estimates into the observation a policy reads
(``build_observation``); ``ActionToVelocity`` maps a normalised action to the velocity
reference (``action_to_velocity``). Both are direct feedthrough (no added tick).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, ValueProducer

from orr_drake.config import RobotConfig
from orr_drake.objects import Tracks
from orr_drake.plants.layout import Layout
from orr_drake.policy.observation import ObservationParams, action_to_velocity, build_observation
from orr_drake.reasoning.pipeline import empty_graph
from orr_drake.systems.lidar import beam_angles
from orr_drake.timing import timed


class ObservationBuilder(LeafSystem):
    """The policy's observation from the estimates, as the env builds it (``build_observation``).

    Input ports: ``pose_estimate`` (3), ``velocity_estimate`` (2), ``scan`` (beams),
    ``graph`` (RelationGraphState), ``tracks`` (Tracks), ``global_path`` ((K, 2) array).
    Output ports: ``robot`` (8), ``scan_obs`` (scan_beams), ``graph_obs`` (dict of nodes,
    adjacency, mask). ``scan_near_scale``: the scan's encoding the policy trained with
    (``policy.observation.scan_encoding``; ``PolicySystem.scan_near_scale``).
    """

    def __init__(self, layout: Layout, scan_beams: int, max_nodes: int,
                 relation_features: bool = True, scan_near_scale: float = 0.0) -> None:
        super().__init__()
        cfg = layout.scenario
        beams = cfg.sensors.lidar.beams
        self._params = ObservationParams(
            goal=np.asarray(layout.goal, dtype=float), time_limit=cfg.task.time_limit_s,
            beam_index=(np.arange(scan_beams) * beams) // scan_beams, range_max=cfg.sensors.lidar.range_max,
            max_nodes=max_nodes, robot_radius=cfg.robot.radius, goal_tolerance=cfg.task.goal_tolerance,
            relation_features=relation_features, beam_angles=beam_angles(cfg.sensors.lidar),
            scan_near_scale=float(scan_near_scale),
        )
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._vel = self.DeclareVectorInputPort("velocity_estimate", 2)
        self._scan = self.DeclareVectorInputPort("scan", beams)
        self._graph = self.DeclareAbstractInputPort("graph", AbstractValue.Make(empty_graph()))
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._path = self.DeclareAbstractInputPort("global_path", AbstractValue.Make(np.zeros((0, 2))))
        self._obs = self.DeclareCacheEntry(
            "observation",
            ValueProducer(allocate=lambda: AbstractValue.Make({}), calc=self._calc_obs),
            {self.all_input_ports_ticket(), self.time_ticket()},
        )
        self.DeclareVectorOutputPort("robot", 8, lambda c, o: o.SetFromVector(self._get(c)["robot"]),
                                     {self._obs.ticket()})
        self.DeclareVectorOutputPort("scan_obs", scan_beams,
                                     lambda c, o: o.SetFromVector(self._get(c)["scan"]), {self._obs.ticket()})
        self.DeclareAbstractOutputPort(
            "graph_obs", lambda: AbstractValue.Make({}),
            lambda c, o: o.set_value({k: self._get(c)[k] for k in ("nodes", "adjacency", "mask")}),
            {self._obs.ticket()})

    def _get(self, context: Context) -> dict:
        return self._obs.Eval(context)

    @timed("observation")
    def _calc_obs(self, context: Context, value: AbstractValue) -> None:
        value.set_value(build_observation(
            self._params, np.asarray(self._pose.Eval(context)), np.asarray(self._vel.Eval(context)),
            np.asarray(self._scan.Eval(context)), self._graph.Eval(context), self._tracks.Eval(context),
            self._path.Eval(context), context.get_time()))


class ActionToVelocity(LeafSystem):
    """Maps a normalised action ``a ∈ [-1, 1]²`` to a velocity reference
    ``[clip(a0 v_max, v_min, v_max), a1 w_max]``. Non-finite entries count as 0.

    Input ports:
        actions: ``[a0, a1]``.
    Output ports:
        velocity_reference: ``[v, w]``.
    """

    def __init__(self, robot: RobotConfig) -> None:
        super().__init__()
        self._v = (float(robot.v_min), float(robot.v_max))
        self._w = float(robot.w_max)
        self._in = self.DeclareVectorInputPort("actions", 2)
        self.DeclareVectorOutputPort("velocity_reference", 2, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(action_to_velocity(self._in.Eval(context), self._v[0], self._v[1], self._w))


__all__ = ["ActionToVelocity", "ObservationBuilder"]
