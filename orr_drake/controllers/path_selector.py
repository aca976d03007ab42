"""Which path to follow: the global path while it is clear, else D* Lite's local path.

``path_ahead_blocked`` is the plain test (a tracked object near the next metres of the
path, now or one horizon ahead); ``PathSelector`` is the block that applies it each tick.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from orr_drake.geometry import points_at, project_on_path
from orr_drake.objects import Tracks


def path_ahead_blocked(
    pose: np.ndarray, path: np.ndarray, tracks: Tracks, clearance: float,
    distance: float = 3.0, horizon_s: float = 1.0, step: float = 0.2,
) -> bool:
    """True when a tracked object (now, or ``horizon_s`` ahead at constant velocity) comes
    within its size + ``clearance`` of the next ``distance`` metres of ``path``."""
    if len(tracks) == 0 or len(path) < 2:
        return False
    ok = np.all(np.isfinite(tracks.positions), axis=1) & np.all(np.isfinite(tracks.velocities), axis=1)
    if not np.any(ok):
        return False
    s, cum = project_on_path(np.asarray(pose[:2], dtype=float), path)
    ss = np.arange(s, min(s + distance, cum[-1]) + step, step)
    pts = points_at(path, cum, ss)
    radii = np.max(tracks.sizes[ok], axis=1) + clearance
    for pos in (tracks.positions[ok], tracks.positions[ok] + horizon_s * tracks.velocities[ok]):
        if np.any(_polyline_distance(pos, pts) < radii):
            return True
    return False


def _polyline_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance from each of ``points (P, 2)`` to the polyline ``poly (K, 2)``, all segments
    at once."""
    if len(poly) == 1:
        return np.linalg.norm(points - poly[0], axis=1)
    a, ab = poly[:-1], np.diff(poly, axis=0)  # (S, 2)
    den = np.einsum("ij,ij->i", ab, ab)
    rel = points[:, None, :] - a[None, :, :]  # (P, S, 2)
    t = np.clip(np.einsum("psk,sk->ps", rel, ab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    gap = rel - t[:, :, None] * ab[None, :, :]
    return np.sqrt(np.einsum("psk,psk->ps", gap, gap)).min(axis=1)


class PathSelector(LeafSystem):
    """Follow the global path while its next metres are clear of tracked objects, else
    D* Lite's local path (when it has one). Also detour on D* Lite's path for
    ``detour_s`` once the speed governor has held the robot for ``stuck_after_s``.
    Direct feedthrough (its only state is the end time of the current detour).

    Input ports:
        pose_estimate: ``[x, y, theta]``.
        tracks: abstract Tracks.
        global_path: abstract ``(K, 2)``.
        local_path: abstract ``(K, 2)`` (empty: none found).
        blocked_time: (optional) seconds the speed governor has been holding the robot.
    Output ports:
        path: abstract ``(K, 2)``.
        selection: ``[1]`` while the local path is followed, else ``[0]``.
    """

    def __init__(self, clearance: float, distance: float = 3.0, horizon_s: float = 1.0,
                 dt: float = 0.05, stuck_after_s: float = 1.0, detour_s: float = 4.0) -> None:
        super().__init__()
        self._dt, self._stuck_after, self._detour = float(dt), float(stuck_after_s), float(detour_s)
        self._blocked = self.DeclareVectorInputPort("blocked_time", 1)
        self._detour_until = self.DeclareDiscreteState([-1.0])
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self._clearance = float(clearance)
        self._distance = float(distance)
        self._horizon = float(horizon_s)
        empty = AbstractValue.Make(np.zeros((0, 2)))
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._global = self.DeclareAbstractInputPort("global_path", empty)
        self._local = self.DeclareAbstractInputPort("local_path", empty)
        self.DeclareAbstractOutputPort("path", lambda: AbstractValue.Make(np.zeros((0, 2))),
                                       self._calc)
        self.DeclareVectorOutputPort("selection", 1,
                                     lambda c, o: o.SetFromVector([float(self._use_local(c))]))

    def _stuck(self, context: Context) -> bool:
        return self._blocked.HasValue(context) and float(self._blocked.Eval(context)[0]) >= self._stuck_after

    def _update(self, context: Context, state) -> None:
        if self._stuck(context):
            state.set_value(self._detour_until, [context.get_time() + self._detour])

    def _use_local(self, context: Context) -> bool:
        local = self._local.Eval(context)
        if len(local) == 0:
            return False
        # Held back by the speed governor for a while: detour on D* Lite's path, which is
        # planned from where the robot is and keeps to the middle of gaps.
        if self._stuck(context) or context.get_time() < context.get_discrete_state(
                self._detour_until).get_value()[0]:
            return True
        return path_ahead_blocked(self._pose.Eval(context), self._global.Eval(context),
                                  self._tracks.Eval(context), self._clearance, self._distance, self._horizon)

    def _calc(self, context: Context, output: AbstractValue) -> None:
        chosen = self._local if self._use_local(context) else self._global
        output.set_value(chosen.Eval(context))
