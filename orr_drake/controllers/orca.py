"""The ORCA controller block: the robot driven as an ORCA agent (pyrvo) along the global path.

Each tick, an RVO2 simulator (a scratch pad like the world's, loaded afresh from the
inputs, so the command is a function of the tick's estimates alone) holds the static map
as polygons, the robot at its estimated pose and every tracked object as an agent at its
tracked position and velocity. The robot's preferred velocity points at the global path
``lookahead`` metres ahead at full speed (slowing within 1 m of the goal); ORCA's
collision-free velocity is turned into a differential-drive reference (speed along the
heading, a proportional turn towards the velocity's direction) and tracked by the PID.
ORCA is local, so the OMPL global path is what brings it around furniture.
"""

from __future__ import annotations

import math

import numpy as np
import pyrvo
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake.geometry import lookahead_point
from orr_drake.objects import Tracks
from orr_drake.plants.layout import Layout
from orr_drake.plants.robot import wrap_angle
from orr_drake.plants.world import add_static_obstacles
from orr_drake.timing import timed

#: Agent slots for tracked objects; the nearest this many tracks take part.
MAX_NEIGHBOURS = 24
_PARKED = (-1.0e4, -1.0e4)


def orca_to_unicycle(velocity: np.ndarray, heading: float, v_max: float, w_max: float,
                     k_turn: float = 2.5) -> np.ndarray:
    """``[v, w]`` that tracks the planar ``velocity`` with a robot facing ``heading``:
    the speed projected on the heading (none backwards), a proportional turn."""
    speed = float(np.hypot(velocity[0], velocity[1]))
    if speed < 1e-6:
        return np.zeros(2)
    err = float(wrap_angle(math.atan2(velocity[1], velocity[0]) - heading))
    v = float(np.clip(speed * math.cos(err), 0.0, v_max))
    w = float(np.clip(k_turn * err, -w_max, w_max))
    return np.array([v, w])


class OrcaController(LeafSystem):
    """ORCA velocity for the robot towards the global path (module docstring).

    Input ports:
        pose_estimate: ``[x, y, theta]``; velocity_estimate: ``[v, w]``;
        tracks: abstract Tracks (world frame); global_path: abstract ``(K, 2)``.
    Output ports:
        velocity_reference: ``[v, w]``.
    """

    def __init__(self, layout: Layout, lookahead: float = 1.0, time_horizon: float = 2.0) -> None:
        super().__init__()
        cfg = layout.scenario
        self._goal = np.asarray(layout.goal, dtype=float)
        self._v_max, self._w_max = float(cfg.robot.v_max), float(cfg.robot.w_max)
        self._radius = float(cfg.robot.radius)
        self._lookahead = float(lookahead)
        self._tol = float(cfg.task.goal_tolerance)
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(cfg.control_period_s)
        # neighborDist, maxNeighbors, timeHorizon, timeHorizonObst, radius, maxSpeed
        sim.set_agent_defaults(5.0, MAX_NEIGHBOURS, float(time_horizon), 0.5, self._radius, self._v_max)
        add_static_obstacles(sim, layout)
        self._robot = sim.add_agent((float(layout.start[0]), float(layout.start[1])))
        # A small safety margin: ORCA otherwise plans exact contact.
        sim.set_agent_radius(self._robot, self._radius + 0.05)
        self._slots = [sim.add_agent(_PARKED) for _ in range(MAX_NEIGHBOURS)]
        self._sim = sim
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._vel = self.DeclareVectorInputPort("velocity_estimate", 2)
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._path = self.DeclareAbstractInputPort("global_path", AbstractValue.Make(np.zeros((0, 2))))
        self.DeclareVectorOutputPort("velocity_reference", 2, self._calc)

    def preferred_velocity(self, pose: np.ndarray, path: np.ndarray) -> np.ndarray:
        """Full speed towards the path point ``lookahead`` ahead (the goal without a path)."""
        target = lookahead_point(path, pose[:2], self._lookahead) if len(path) else self._goal
        d = target - pose[:2]
        dist = float(np.hypot(*d))
        to_goal = float(np.hypot(*(self._goal - pose[:2])))
        speed = self._v_max * min(1.0, max(to_goal - 0.5 * self._tol, 0.0) / 1.0)
        return np.zeros(2) if dist < 1e-9 else d / dist * speed

    @timed("orca")
    def _calc(self, context: Context, output: BasicVector) -> None:
        pose = np.asarray(self._pose.Eval(context), dtype=float)
        if not np.all(np.isfinite(pose)):
            output.SetFromVector(np.zeros(2))
            return
        v = float(self._vel.Eval(context)[0])
        tracks: Tracks = self._tracks.Eval(context)
        sim = self._sim
        sim.set_agent_position(self._robot, (pose[0], pose[1]))
        sim.set_agent_velocity(self._robot, (v * math.cos(pose[2]), v * math.sin(pose[2])))
        pref = self.preferred_velocity(pose, self._path.Eval(context))
        sim.set_agent_pref_velocity(self._robot, tuple(pref))
        order = np.zeros(0, dtype=int)
        if len(tracks):
            finite = np.isfinite(tracks.positions) & np.isfinite(tracks.velocities)
            ok = np.all(finite, axis=1)
            idx = np.flatnonzero(ok)
            d = np.linalg.norm(tracks.positions[idx] - pose[:2], axis=1)
            order = idx[np.argsort(d, kind="stable")][:MAX_NEIGHBOURS]
        chosen = [*order.tolist(), *[-1] * (MAX_NEIGHBOURS - len(order))]
        for slot, k in zip(self._slots, chosen, strict=True):
            if k < 0:
                sim.set_agent_position(slot, _PARKED)
                sim.set_agent_velocity(slot, (0.0, 0.0))
                sim.set_agent_pref_velocity(slot, (0.0, 0.0))
                continue
            p, vel = tracks.positions[k].tolist(), tracks.velocities[k].tolist()
            sim.set_agent_position(slot, tuple(p))
            sim.set_agent_velocity(slot, tuple(vel))
            # Others are assumed to keep their velocity; ORCA's reciprocity splits the
            # avoidance, so the robot sees them as cooperative agents, as ORCA assumes.
            sim.set_agent_pref_velocity(slot, tuple(vel))
            sim.set_agent_radius(slot, float(np.max(tracks.sizes[k])))
        sim.do_step()
        new = sim.get_agent_velocity(self._robot)
        output.SetFromVector(orca_to_unicycle(np.array([new.x, new.y]), pose[2], self._v_max, self._w_max))


__all__ = ["MAX_NEIGHBOURS", "OrcaController", "orca_to_unicycle"]
