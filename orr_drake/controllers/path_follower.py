"""Pure-pursuit path following: a velocity reference ``[v, w]`` along a waypoint path."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake._kernels import clip_scalar_bounds
from orr_drake.geometry import point_at_nb, project_on_path_nb
from orr_drake.plants.layout import Layout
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


@njit(cache=True, error_model="numpy")
def _pursuit_target_nb(x, y, path, lookahead):  # pragma: no cover - compiled
    """For ``pure_pursuit``: the distance left (the straight line to the end within
    ``lookahead`` of it, as ``np.linalg.norm`` gives it, else along the path; and whether
    numpy had it as ``np.float64``), and the offset ``(dx, dy)`` from ``(x, y)`` to the
    target ``point_at(s + lookahead)``, with its ``np.hypot``."""
    m = path.shape[0]
    cum = np.empty(m)
    s = project_on_path_nb(x, y, path, cum)
    if cum[m - 1] - s < lookahead:
        ex = path[m - 1, 0] - x
        ey = path[m - 1, 1] - y
        remaining, is_np = math.sqrt(ex * ex + ey * ey), False
    else:
        remaining, is_np = cum[m - 1] - s, True
    tx, ty = point_at_nb(path, cum, s + lookahead)
    dx = tx - x
    dy = ty - y
    return remaining, is_np, dx, dy, math.hypot(dx, dy)


def _wrap(a: float) -> float:
    """``plants.robot.wrap_angle`` of one float, in Python float arithmetic (the same bits)."""
    w = (a + math.pi) % (2 * math.pi) - math.pi
    return w - 2 * math.pi if w >= math.pi else w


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
    # Scalar math on Python floats and one compiled call (``_pursuit_target_nb``); the
    # numbers are bit for bit those of the numpy formulation (tests/test_fast_paths.py).
    p = params or PursuitParams()
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(path) == 0:
        return 0.0, 0.0
    pose_l = pose.tolist() if isinstance(pose, np.ndarray) else list(pose)
    if not all(math.isfinite(c) for c in pose_l):
        return 0.0, 0.0
    x, y, theta = float(pose_l[0]), float(pose_l[1]), pose_l[2]
    if len(path) == 1:
        path = np.array([[x, y], path[0]])
    remaining, rem_is_np, dx, dy, ld = _pursuit_target_nb(x, y, path, float(lookahead))
    if remaining < p.stop_radius:
        return 0.0, 0.0
    ld = max(ld, 1e-6)
    # math.atan2 is np.arctan2 except for a NaN argument, whose NaN it does not pass on.
    heading = math.atan2(dy, dx) if dx == dx and dy == dy else float(np.arctan2(dy, dx))
    alpha = _wrap(heading - theta)
    if abs(alpha) > p.turn_in_place:
        # Facing away from the path: pure pursuit's arc would swing wide, so turn on the spot.
        sign = 1.0 if alpha > 0 else (-1.0 if alpha < 0 else 0.0)  # np.sign
        return 0.0, float(sign * min(p.w_max, 2.0 * abs(alpha)))
    kappa = 2.0 * math.sin(alpha) / ld
    v = v_max * math.cos(alpha)
    q = p.a_lat / max(abs(kappa), 1e-6)
    v = min(v, math.sqrt(q) if q >= 0.0 else math.nan)  # np.sqrt: NaN below 0 (never the min)
    try:
        slow = v_max * remaining / p.slow_radius
    except ZeroDivisionError:
        if not rem_is_np:
            raise
        slow = float(np.float64(v_max * remaining) / np.float64(p.slow_radius))
    v = min(v, max(slow, p.v_min_approach))
    w = clip_scalar_bounds(v * kappa, -p.w_max, p.w_max)
    # Keep the arc when the turn rate saturates, so the robot does not cut the corner.
    if abs(v * kappa) > p.w_max:
        v = p.w_max / abs(kappa) if kappa != 0.0 else float(np.float64(p.w_max) / np.float64(0.0))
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

