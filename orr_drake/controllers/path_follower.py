"""Pure-pursuit path following: a velocity reference ``[v, w]`` along a waypoint path."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake.geometry import point_at, project_on_path
from orr_drake.plants.layout import Layout
from orr_drake.plants.robot import wrap_angle
from orr_drake.timing import timed


@dataclass
class PursuitParams:
    """Tuning of ``pure_pursuit``.

    ``a_lat`` caps the lateral acceleration ``v² κ`` (slows for sharp turns);
    ``slow_radius`` is where the approach to the end of the path starts slowing down;
    beyond ``turn_in_place`` (rad) of heading error the robot turns on the spot.
    """

    lookahead: float = 0.6
    v_max: float = 0.8
    w_max: float = 1.5
    a_lat: float = 0.8
    slow_radius: float = 1.0
    stop_radius: float = 0.1
    turn_in_place: float = 1.0
    v_min_approach: float = 0.15


def pure_pursuit(
    pose: np.ndarray,
    path: np.ndarray,
    lookahead: float = 0.8,
    v_max: float = 0.8,
    params: PursuitParams | None = None,
) -> tuple[float, float]:
    """Velocity reference ``(v, w)`` that steers ``pose = [x, y, theta]`` along ``path (K, 2)``.

    The target is the point ``lookahead`` metres along the path beyond the robot's
    projection on it; the arc through it has curvature ``κ = 2 sin α / L``. Speed falls with
    the heading error, with ``sqrt(a_lat / κ)`` and within ``slow_radius`` of the path's
    end; beyond ``turn_in_place`` the robot rotates on the spot. An empty path, or being at
    its end, gives ``(0, 0)``.
    """
    p = params or PursuitParams()
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(path) == 0 or not np.all(np.isfinite(pose)):
        return 0.0, 0.0
    xy = np.asarray(pose[:2], dtype=float)
    if len(path) == 1:
        path = np.stack([xy, path[0]])
    s, cum = project_on_path(xy, path)
    remaining = float(np.linalg.norm(path[-1] - xy)) if cum[-1] - s < lookahead else cum[-1] - s
    if remaining < p.stop_radius:
        return 0.0, 0.0
    target = point_at(path, cum, s + lookahead)
    d = target - xy
    ld = max(float(np.hypot(*d)), 1e-6)
    alpha = float(wrap_angle(np.arctan2(d[1], d[0]) - pose[2]))
    if abs(alpha) > p.turn_in_place:
        # Facing away from the path: pure pursuit's arc would swing wide, so turn on the spot.
        return 0.0, float(np.sign(alpha) * min(p.w_max, 2.0 * abs(alpha)))
    kappa = 2.0 * np.sin(alpha) / ld
    v = v_max * np.cos(alpha)
    v = min(v, np.sqrt(p.a_lat / max(abs(kappa), 1e-6)))
    v = min(v, max(v_max * remaining / p.slow_radius, p.v_min_approach))
    w = float(np.clip(v * kappa, -p.w_max, p.w_max))
    # Keep the arc when the turn rate saturates, so the robot does not cut the corner.
    if abs(v * kappa) > p.w_max:
        v = p.w_max / abs(kappa)
    return float(v), w


class PathFollower(LeafSystem):
    """Pure-pursuit follower (stateless, direct feedthrough: no added tick).

    Input ports:
        pose_estimate: ``[x, y, theta]``.
        path: abstract ``np.ndarray (K, 2)`` world waypoints (empty: stop).
    Output ports:
        velocity_reference: ``[v, w]``.
    """

    def __init__(self, layout: Layout, params: PursuitParams | None = None) -> None:
        super().__init__()
        robot = layout.scenario.robot
        self._params = params or PursuitParams(v_max=min(0.8, robot.v_max), w_max=robot.w_max)
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._path = self.DeclareAbstractInputPort("path", AbstractValue.Make(np.zeros((0, 2))))
        self.DeclareVectorOutputPort("velocity_reference", 2, self._calc)

    @timed("path_follower")
    def _calc(self, context: Context, output: BasicVector) -> None:
        p = self._params
        v, w = pure_pursuit(self._pose.Eval(context), self._path.Eval(context), p.lookahead, p.v_max, p)
        output.SetFromVector([v, w])

