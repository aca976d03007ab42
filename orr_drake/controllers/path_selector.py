"""Which path to follow: the global path while it is clear, else D* Lite's local path.

``path_ahead_blocked`` is the plain test (a tracked object near the next metres of the
path, now or one horizon ahead); ``PathSelector`` is the block that applies it each tick.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, ValueProducer

from orr_drake.geometry import (
    points_at_nb,
    points_at_reference,
    project_on_path,
    project_on_path_nb,
    project_on_path_reference,
)
from orr_drake.objects import Tracks

#: Seconds the speed governor must hold the robot before it counts as stuck (the path
#: selector then detours on D* Lite's path; ``DStarLitePlanner`` refuses the spot ahead).
STUCK_AFTER_S = 1.0

_F64 = np.dtype(np.float64)
_REAL = (float, int)


def path_ahead_blocked(
    pose: np.ndarray, path: np.ndarray, tracks: Tracks, clearance: float,
    distance: float = 3.0, horizon_s: float = 1.0, step: float = 0.2,
) -> bool:
    """True when a tracked object (now, or ``horizon_s`` ahead at constant velocity) comes
    within its size + ``clearance`` of the next ``distance`` metres of ``path``.

    Runs compiled (``_path_ahead_blocked_nb``); inputs outside the kernel's domain (other
    dtypes or shapes, a non-finite projection) go to ``path_ahead_blocked_reference``.
    """
    if len(tracks) == 0 or len(path) < 2:
        return False
    pos, vel, sizes = tracks.positions, tracks.velocities, tracks.sizes
    if (_is_rows(path, 2) and _is_rows(pos, 2) and _is_rows(vel, 2) and _is_rows(sizes, -1)
            and len(pos) == len(vel) == len(sizes) and sizes.shape[1] > 0 and len(pose) >= 2
            and isinstance(clearance, _REAL) and isinstance(distance, _REAL)
            and isinstance(horizon_s, _REAL) and isinstance(step, _REAL)):
        found = _path_ahead_blocked_nb(float(pose[0]), float(pose[1]), path, pos, vel, sizes,
                                       float(clearance), float(distance), float(horizon_s), float(step))
        if found >= 0:
            return bool(found)
    return path_ahead_blocked_reference(pose, path, tracks, clearance, distance, horizon_s, step)


def _is_rows(a, width: int) -> bool:
    """A float64 ``(N, width)`` array (any width for ``width < 0``)."""
    return type(a) is np.ndarray and a.dtype == _F64 and a.ndim == 2 and (width < 0 or a.shape[1] == width)


def path_ahead_blocked_reference(
    pose: np.ndarray, path: np.ndarray, tracks: Tracks, clearance: float,
    distance: float = 3.0, horizon_s: float = 1.0, step: float = 0.2,
) -> bool:
    """The numpy ``path_ahead_blocked`` (its plain reference)."""
    if len(tracks) == 0 or len(path) < 2:
        return False
    ok = np.all(np.isfinite(tracks.positions), axis=1) & np.all(np.isfinite(tracks.velocities), axis=1)
    if not np.any(ok):
        return False
    s, cum = project_on_path_reference(np.asarray(pose[:2], dtype=float), path)
    ss = np.arange(s, min(s + distance, cum[-1]) + step, step)
    pts = points_at_reference(path, cum, ss)
    radii = np.max(tracks.sizes[ok], axis=1) + clearance
    for pos in (tracks.positions[ok], tracks.positions[ok] + horizon_s * tracks.velocities[ok]):
        if np.any(_polyline_distance_reference(pos, pts) < radii):
            return True
    return False


@njit(cache=True, error_model="numpy")
def _path_ahead_blocked_nb(px, py, path, pos, vel, sizes, clearance, distance, horizon,
                           step):  # pragma: no cover - compiled
    """``path_ahead_blocked_reference`` compiled: 1 or 0, or -1 where ``np.arange`` would
    not give a finite, non-empty, modest sample of the path (the reference decides then)."""
    n = pos.shape[0]
    ok = np.empty(n, dtype=np.bool_)
    any_ok = False
    for i in range(n):
        ok[i] = (math.isfinite(pos[i, 0]) and math.isfinite(pos[i, 1])
                 and math.isfinite(vel[i, 0]) and math.isfinite(vel[i, 1]))
        any_ok = any_ok or ok[i]
    if not any_ok:
        return 0
    cum = np.empty(path.shape[0])
    s = project_on_path_nb(px, py, path, cum)
    # np.arange(s, min(s + distance, cum[-1]) + step, step): its length, then its values
    # start, start + step, and start + i * delta beyond (delta = (start + step) - start).
    a = s + distance
    stop = (cum[-1] if cum[-1] < a else a) + step
    if not (math.isfinite(s) and math.isfinite(stop) and math.isfinite(step) and step > 0.0):
        return -1
    q = (stop - s) / step
    if not (q > 0.0 and q < 1e6):
        return -1
    count = int(math.ceil(q))
    ss = np.empty(count)
    ss[0] = s
    if count > 1:
        ss[1] = s + step
        delta = ss[1] - s
        for i in range(2, count):
            ss[i] = s + i * delta
    pts = points_at_nb(path, cum, ss)
    for i in range(n):
        if not ok[i]:
            continue
        r = sizes[i, 0]
        for j in range(1, sizes.shape[1]):  # np.max: a NaN wins
            if r == r and (sizes[i, j] != sizes[i, j] or sizes[i, j] > r):
                r = sizes[i, j]
        r = r + clearance
        if _point_polyline_nb(pos[i, 0], pos[i, 1], pts) < r:
            return 1
        if _point_polyline_nb(pos[i, 0] + horizon * vel[i, 0], pos[i, 1] + horizon * vel[i, 1], pts) < r:
            return 1
    return 0


@njit(cache=True, error_model="numpy")
def _point_polyline_nb(qx, qy, poly):  # pragma: no cover - compiled
    """``_polyline_distance`` of one point: the smallest segment distance, NaN if any is."""
    if poly.shape[0] == 1:
        dx = qx - poly[0, 0]
        dy = qy - poly[0, 1]
        return math.sqrt(dx * dx + dy * dy)
    best = 0.0
    for j in range(poly.shape[0] - 1):
        ax, ay = poly[j, 0], poly[j, 1]
        abx = poly[j + 1, 0] - ax
        aby = poly[j + 1, 1] - ay
        den = abx * abx + aby * aby
        rx = qx - ax
        ry = qy - ay
        t = (rx * abx + ry * aby) / (den if den > 0 else 1.0)
        # np.clip(t, 0.0, 1.0) (see geometry._clip_nb)
        if t == t:
            t = 0.0 if t < 0.0 else t
            t = 1.0 if 1.0 < t else t
        gx = rx - t * abx
        gy = ry - t * aby
        d = math.sqrt(gx * gx + gy * gy)
        if j == 0 or (best == best and (d != d or d < best)):
            best = d
    return best


@njit(cache=True, error_model="numpy")
def _polyline_distance_nb(points, poly):  # pragma: no cover - compiled
    out = np.empty(points.shape[0])
    for i in range(points.shape[0]):
        out[i] = _point_polyline_nb(points[i, 0], points[i, 1], poly)
    return out


def _polyline_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance from each of ``points (P, 2)`` to the polyline ``poly (K, 2)``, all segments
    at once (compiled; ``_polyline_distance_reference`` is the numpy original)."""
    if _is_rows(points, 2) and _is_rows(poly, 2) and len(poly) >= 1:
        return _polyline_distance_nb(points, poly)
    return _polyline_distance_reference(points, poly)


def _polyline_distance_reference(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """The numpy ``_polyline_distance`` (its plain reference)."""
    if len(poly) == 1:
        return np.linalg.norm(points - poly[0], axis=1)
    a, ab = poly[:-1], np.diff(poly, axis=0)  # (S, 2)
    den = np.einsum("ij,ij->i", ab, ab)
    rel = points[:, None, :] - a[None, :, :]  # (P, S, 2)
    t = np.clip(np.einsum("psk,sk->ps", rel, ab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    gap = rel - t[:, :, None] * ab[None, :, :]
    return np.sqrt(np.einsum("psk,psk->ps", gap, gap)).min(axis=1)


def path_length_from(point: np.ndarray, path: np.ndarray) -> float:
    """Length of ``path`` from the projection of ``point`` on it to its end (inf for a
    path of fewer than two points)."""
    if len(path) < 2:
        return math.inf
    s, cum = project_on_path(np.asarray(point[:2], dtype=float), np.asarray(path, dtype=float))
    return float(cum[-1] - s)


class PathSelector(LeafSystem):
    """Follow the global path while its next metres are clear of tracked objects, else
    D* Lite's local path (when it has one). Also detour on D* Lite's path for
    ``detour_s`` once the speed governor has held the robot for ``stuck_after_s``.

    With ``commitment_s`` > 0 (``navigation.route_commitment_s``) the selector keeps the
    route it follows until the rule above has preferred the other for ``commitment_s``, and
    switches at once only to a detour shorter than the rest of the global path by
    ``switch_margin`` m or when the governor holds the robot: a person crossing one route
    no longer flips the robot between two doors. Direct feedthrough (its state: the end of
    the current detour, the route followed at the last tick, since when the other one has
    been preferred, and the number of route switches).

    ``local_demand`` says whether this tick's decision reads ``local_path`` at all: while
    the global path is clear, the robot is not held and no detour or committed local route
    is running, it does not, and ``DStarLitePlanner(on_demand=True)`` need not plan. It
    depends on every input but ``local_path``, so it can feed the planner without a loop.

    Input ports:
        pose_estimate: ``[x, y, theta]``.
        tracks: abstract Tracks.
        global_path: abstract ``(K, 2)``.
        local_path: abstract ``(K, 2)`` (empty: none found).
        blocked_time: (optional) seconds the speed governor has been holding the robot.
    Output ports:
        path: abstract ``(K, 2)``.
        selection: ``[1]`` while the local path is followed, else ``[0]``.
        route_switches: ``[n]`` times the followed route changed, as of the last tick.
        local_demand: ``[1]`` when this tick's decision reads ``local_path``, else ``[0]``.
    """

    def __init__(self, clearance: float, distance: float = 3.0, horizon_s: float = 1.0,
                 dt: float = 0.05, stuck_after_s: float = STUCK_AFTER_S, detour_s: float = 4.0,
                 commitment_s: float = 0.0, switch_margin: float = 1.0) -> None:
        super().__init__()
        self._dt, self._stuck_after, self._detour = float(dt), float(stuck_after_s), float(detour_s)
        self._commit, self._margin = float(commitment_s), float(switch_margin)
        self._blocked = self.DeclareVectorInputPort("blocked_time", 1)
        self._detour_until = self.DeclareDiscreteState([-1.0])
        # [route followed last tick (1 local), time the other route began to be preferred
        # (-1: it is not), route switches]
        self._route = self.DeclareDiscreteState([0.0, -1.0, 0.0])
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
        self.DeclareVectorOutputPort(
            "route_switches", 1,
            lambda c, o: o.SetFromVector([c.get_discrete_state(self._route).get_value()[2]]),
            {self.xd_ticket()})
        # Everything the decision reads but the local path (the demand must not depend on it).
        without_local = {self.input_port_ticket(port.get_index())
                         for port in (self._pose, self._tracks, self._global, self._blocked)}
        without_local |= {self.xd_ticket(), self.time_ticket()}
        self._wish = self.DeclareCacheEntry(
            "the local path preferred, were there one",
            ValueProducer(allocate=lambda: AbstractValue.Make(False),
                          calc=lambda c, v: v.set_value(self._wants_local(c))),
            without_local)
        self.DeclareVectorOutputPort("local_demand", 1,
                                     lambda c, o: o.SetFromVector([float(self._local_demand(c))]),
                                     {self._wish.ticket(), self.xd_ticket()})

    def _stuck(self, context: Context) -> bool:
        return self._blocked.HasValue(context) and float(self._blocked.Eval(context)[0]) >= self._stuck_after

    def _update(self, context: Context, state) -> None:
        if self._stuck(context):
            state.set_value(self._detour_until, [context.get_time() + self._detour])
        use, pending = self._decide(context)
        last, _, switches = context.get_discrete_state(self._route).get_value()
        state.set_value(self._route, [float(use), pending, switches + float(use != bool(last))])

    def _wants_local(self, context: Context) -> bool:
        """The selection rule without commitment, were there a local path."""
        # Held back by the speed governor for a while: detour on D* Lite's path, which is
        # planned from where the robot is and keeps to the middle of gaps.
        if self._stuck(context) or context.get_time() < context.get_discrete_state(
                self._detour_until).get_value()[0]:
            return True
        return path_ahead_blocked(self._pose.Eval(context), self._global.Eval(context),
                                  self._tracks.Eval(context), self._clearance, self._distance, self._horizon)

    def _local_demand(self, context: Context) -> bool:
        """Whether ``_decide`` reads the local path this tick: when the rule wants it, or
        when commitment keeps the local route followed at the last tick."""
        if self._wish.Eval(context):
            return True
        return self._commit > 0.0 and bool(context.get_discrete_state(self._route).get_value()[0])

    def _prefers_local(self, context: Context) -> bool:
        """The selection rule without commitment."""
        return self._wish.Eval(context) and len(self._local.Eval(context)) > 0

    def _decide(self, context: Context) -> tuple[bool, float]:
        """``(follow the local path, since when the other route has been preferred)``."""
        wish = self._prefers_local(context)
        if self._commit <= 0.0:
            return wish, -1.0
        last, since, _ = context.get_discrete_state(self._route).get_value()
        on_local = bool(last) and len(self._local.Eval(context)) > 0
        if wish == on_local:
            return on_local, -1.0
        t = context.get_time()
        if wish and (self._stuck(context) or self._shorter_detour(context)):
            return True, -1.0
        if since >= 0.0 and t - since >= self._commit - 1e-9:
            return wish, -1.0
        return on_local, since if since >= 0.0 else t

    def _shorter_detour(self, context: Context) -> bool:
        pose = self._pose.Eval(context)
        local = path_length_from(pose, self._local.Eval(context))
        return local + self._margin < path_length_from(pose, self._global.Eval(context))

    def _use_local(self, context: Context) -> bool:
        return self._decide(context)[0]

    def _calc(self, context: Context, output: AbstractValue) -> None:
        chosen = self._local if self._use_local(context) else self._global
        output.set_value(chosen.Eval(context))
