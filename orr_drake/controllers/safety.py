"""A LiDAR speed governor: never drive into what the scan shows ahead.

Classical navigation stacks check the commanded arc against the latest scan before it
reaches the wheels (the "dynamic window" idea). Here the reference (v, w) is rolled out
along its arc for ``horizon`` seconds; the free distance before the footprint (radius +
``margin``) would touch a LiDAR return bounds v so that the robot can still stop with
deceleration ``a_brake``. Rotation in place is always allowed.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from numba import njit
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake._kernels import clip_scalar_bounds
from orr_drake.config import LidarConfig
from orr_drake.systems.lidar import beam_angles, fill_invalid_beams
from orr_drake.timing import timed


def _arc_samples(v: float, w: float, horizon: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` arc lengths ``s`` from 0 to ``v · horizon`` and the robot-frame points of the
    arc of ``(v, w)`` at them: the samples every arc check of the governor uses."""
    s = np.linspace(0.0, v * horizon, steps)
    if abs(w) > 1e-6:
        r = v / w
        th = s / r
        arc = np.column_stack([r * np.sin(th), r * (1.0 - np.cos(th))])
    else:
        arc = np.column_stack([s, np.zeros_like(s)])
    return s, arc


def _length_before(s: np.ndarray, hit: np.ndarray) -> float:
    """The free arc length of samples ``s`` whose indices ``hit`` touch: the last sample
    before the first one that does (0 when the first sample does), all of it when none."""
    if len(hit) == 0:
        return float(s[-1])
    return float(s[hit[0]] - (s[1] - s[0] if hit[0] > 0 else 0.0))


def _arc_free_length_reference(v: float, w: float, pts: np.ndarray, radius: float, horizon: float,
                               steps: int) -> float:
    """Arc length the footprint can travel along ``(v, w)`` before touching ``pts``: the
    numpy reference of ``_arc_free_length_nb`` (and the path for inputs it does not take)."""
    s, arc = _arc_samples(v, w, horizon, steps)
    d2 = ((arc[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    return _length_before(s, np.flatnonzero(d2 < radius * radius))


@njit(cache=True, error_model="numpy")
def _arc_free_length_nb(v, w, pts, radius, horizon, steps):  # pragma: no cover
    """``_arc_free_length_reference`` as one loop (``steps`` >= 2, ``pts`` (n >= 1, 2)): the
    same samples as ``np.linspace``, the same arc and squared distances, stopping at the
    first sample whose nearest point is inside ``radius`` (a NaN distance makes a sample's
    minimum NaN, as numpy's ``min`` does: no hit)."""
    stop = v * horizon
    delta = stop - 0.0
    div = steps - 1
    step = delta / div
    s = np.empty(steps)
    for i in range(steps):  # np.linspace(0.0, stop, steps)
        s[i] = (i / div) * delta + 0.0 if step == 0.0 else i * step + 0.0
    s[steps - 1] = stop
    curved = abs(w) > 1e-6
    r = v / w if curved else 0.0
    rr = radius * radius
    n = pts.shape[0]
    finite = True  # all points finite: no distance can be NaN, the first one inside decides
    for j in range(n):
        if not (np.isfinite(pts[j, 0]) and np.isfinite(pts[j, 1])):
            finite = False
    for i in range(steps):
        if curved:
            th = s[i] / r
            ax = r * math.sin(th)
            ay = r * (1.0 - math.cos(th))
        else:
            ax = s[i]
            ay = 0.0
        safe = finite and np.isfinite(ax) and np.isfinite(ay)
        inside = False
        for j in range(n):
            dx = ax - pts[j, 0]
            dy = ay - pts[j, 1]
            d = dx * dx + dy * dy
            if d != d:
                inside = False
                break
            if d < rr:
                inside = True
                if safe:
                    break
        if inside:
            return s[i] - (s[1] - s[0] if i > 0 else 0.0)
    return s[steps - 1]


def _arc_free_length(v: float, w: float, pts: np.ndarray, radius: float, horizon: float,
                     steps: int) -> float:
    """Arc length the footprint can travel along ``(v, w)`` before touching ``pts``."""
    if (type(v) is float and type(w) is float and type(radius) is float and type(horizon) is float
            and type(steps) is int and steps >= 2 and type(pts) is np.ndarray
            and pts.dtype == np.float64 and pts.ndim == 2 and pts.shape[1] == 2 and len(pts) > 0):
        return _arc_free_length_nb(v, w, pts, radius, horizon, steps)
    return _arc_free_length_reference(v, w, pts, radius, horizon, steps)


def _arc_receding_length(v: float, w: float, pts: np.ndarray, limits: np.ndarray, horizon: float,
                         steps: int) -> float:
    """Arc length along ``(v, w)`` (the samples of ``_arc_free_length``) before the robot's
    centre comes closer to any point of ``pts`` than that point's ``limits``: the governor's
    check for returns already inside the footprint, which the robot may only move away
    from. ``pts`` (n >= 1, 2) finite, as the scan's returns are."""
    s, arc = _arc_samples(v, w, horizon, steps)
    d2 = ((arc[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2)
    return _length_before(s, np.flatnonzero((d2 < limits[None, :] ** 2).any(axis=1)))


def _returns_within_reference(scan: np.ndarray, angles: np.ndarray, range_max: float,
                              reach: float) -> np.ndarray:
    """The scan's valid returns (finite, short of ``range_max``) as robot-frame points, those
    closer than ``reach``: the numpy reference of ``_returns_within_nb``."""
    ok = np.isfinite(scan) & (scan < range_max - 1e-6)
    if not np.any(ok):
        return np.zeros((0, 2))
    pts = np.column_stack([scan[ok] * np.cos(angles[ok]), scan[ok] * np.sin(angles[ok])])
    return pts[np.einsum("ij,ij->i", pts, pts) < reach * reach]


@njit(cache=True)
def _returns_within_nb(scan, angles, limit, reach2):  # pragma: no cover
    """``_returns_within_reference`` as one loop (``limit = range_max - 1e-6``,
    ``reach2 = reach²``). A return whose range is clearly beyond ``reach`` is skipped before
    its point is computed: ``x² + y²`` is ``r²`` to a few ulps, far inside the 1e-9 margin
    (ranges whose square is not a normal number are always computed)."""
    n = scan.shape[0]
    out = np.empty((n, 2))
    k = 0
    for i in range(n):
        r = scan[i]
        if np.isfinite(r) and r < limit:
            r2 = r * r
            if r2 > 1e-300 and r2 * (1.0 - 1e-9) >= reach2:
                continue
            x = r * math.cos(angles[i])
            y = r * math.sin(angles[i])
            if x * x + y * y < reach2:
                out[k, 0] = x
                out[k, 1] = y
                k += 1
    return out[:k]


@njit(cache=True)
def _any_nan_nb(scan):  # pragma: no cover
    """``np.isnan(scan).any()``."""
    for i in range(scan.shape[0]):
        if scan[i] != scan[i]:
            return True
    return False


def _is_vector(x) -> bool:
    """A 1-D float64 array: what the kernels take (anything else keeps the numpy path)."""
    return type(x) is np.ndarray and x.dtype == np.float64 and x.ndim == 1


def _returns_within(scan: np.ndarray, angles: np.ndarray, range_max: float, reach: float) -> np.ndarray:
    """The returns closer than ``reach`` as ``(n, 2)`` points (``_returns_within_reference``)."""
    if (_is_vector(scan) and _is_vector(angles) and len(scan) == len(angles)
            and type(range_max) is float and type(reach) is float):
        return _returns_within_nb(scan, angles, range_max - 1e-6, reach * reach)
    return _returns_within_reference(scan, angles, range_max, reach)



#: Clearance (m) beyond the footprint that the speed governor keeps from every return.
GOVERNOR_MARGIN = 0.03


def median_scan_reference(scan: np.ndarray, k: int, wrap: bool) -> np.ndarray:
    """Each beam's range as the median of the ``k`` beams centred on it (odd ``k``; invalid
    NaN beams left out of each window, NaN where a window holds none; +inf, nothing within
    range, is a reading like any other). ``wrap``: the scan is a full circle (a 360° LiDAR),
    else a window stops at the scan's ends. The plain-numpy reference of ``median_scan``.

    Why: with range noise σ the nearest of the returns off a surface lies about 2–3σ short of
    it; the median of neighbours, which at the governor's reach (≤ 1.5 m, beams ~2.6 cm apart
    at 1°) see the same surface, cuts that bias, while anything the robot could hit (≥ 0.2 m
    across) spans many beams and stays.
    """
    scan = np.asarray(scan, dtype=float)
    n, h = len(scan), k // 2
    idx = np.arange(n)[:, None] + np.arange(-h, h + 1)[None, :]
    if wrap:
        windows = scan[idx % n]
    else:
        windows = np.where((idx >= 0) & (idx < n), scan[np.clip(idx, 0, n - 1)], np.nan)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # an all-NaN window: NaN, on purpose
        return np.nanmedian(windows, axis=1)


@njit(cache=True)
def _median_scan_nb(scan, k, wrap):  # pragma: no cover - compiled; tested against the reference
    n = scan.shape[0]
    h = k // 2
    out = np.empty(n)
    buf = np.empty(k)
    for i in range(n):
        m = 0
        for j in range(i - h, i + h + 1):
            if wrap:
                jj = j % n
            elif j < 0 or j >= n:
                continue
            else:
                jj = j
            x = scan[jj]
            if x == x:  # not NaN
                # insertion into the sorted prefix
                p = m
                while p > 0 and buf[p - 1] > x:
                    buf[p] = buf[p - 1]
                    p -= 1
                buf[p] = x
                m += 1
        if m == 0:
            out[i] = np.nan
        elif m % 2 == 1:
            out[i] = buf[m // 2]
        else:
            out[i] = (buf[m // 2 - 1] + buf[m // 2]) / 2.0
    return out


def median_scan(scan: np.ndarray, k: int, wrap: bool) -> np.ndarray:
    """``median_scan_reference`` compiled (the same values; ``k`` 1 returns ``scan``)."""
    if k <= 1:
        return scan
    return _median_scan_nb(np.ascontiguousarray(scan, dtype=np.float64), int(k), bool(wrap))


def safe_velocity(
    v: float, w: float, scan: np.ndarray, angles: np.ndarray, radius: float, range_max: float,
    margin: float = GOVERNOR_MARGIN, horizon: float = 1.5, a_brake: float = 1.0, steps: int = 16,
    w_max: float = 1.5, turn_offsets: tuple[float, ...] = (0.3, 0.6, 1.0), guard_reverse: bool = False,
    keep_footprint: bool = False,
) -> tuple[float, float]:
    """Limit ``v`` so that the arc of ``(v, w)`` stays clear of the scan's returns.

    When the reference arc is blocked, nearby arcs (``w`` ± ``turn_offsets``) are tried
    and the one allowing the highest speed, less a penalty for turning away from the
    reference, is taken: a small dynamic window, which lets the robot slip through a gap
    its path follower aims slightly off instead of stopping in front of it for good.

    Args:
        v, w: reference linear (m/s) and angular (rad/s) velocity.
        scan: LiDAR ranges; ``angles`` their beam angles in the robot frame.
        radius: the robot's footprint radius; ``margin`` extra clearance kept.
    Returns:
        ``(v_safe, w_safe)``; ``(nan, nan)`` for a non-finite reference. Invalid beams go
        through ``fill_invalid_beams``: stray ones take a neighbour's range, a sector of them
        blocks the arcs that head into it (a LiDAR blackout stops all forward motion).
        Reversing is checked the same way, mirrored, when part of the scan is blind or
        ``guard_reverse`` is set (``navigation.reverse_guard``). With ``guard_reverse`` a
        robot already closer to a return than its footprint + margin (parked against an
        obstacle) may move as long as it gets no closer to any return than it is now,
        instead of being held on every arc: the governor checks every direction and lets
        the robot move along or away. ``keep_footprint`` bounds that allowance below by the
        footprint itself: an arc may eat into the margin, never bring a return inside
        ``radius`` (with range noise the nearest return reads short, and "no closer than
        the nearest" then shrinks the footprint by the noise: ``navigation.keep_footprint``).
    """
    if type(v) is float and type(w) is float:
        finite = math.isfinite(v) and math.isfinite(w)
    else:
        finite = np.isfinite(v) and np.isfinite(w)
    if not finite:
        # Stays invalid, so an arbiter downstream hands over instead of taking "stop".
        return float("nan"), float("nan")
    blind = bool(_any_nan_nb(scan)) if _is_vector(scan) else bool(np.isnan(scan).any())
    if blind:
        # Invalid sectors become returns just outside the footprint, at their own bearings:
        # arcs into them are cut, arcs away from them are not (the 1 µm keeps a return exactly
        # at the footprint's edge from counting as already touched, by rounding).
        scan = fill_invalid_beams(scan, angles, blocked_range=radius + margin + 1e-6)
    if v < 0.0 and (blind or guard_reverse):
        # Backwards along (v, w) is forwards along (-v, -w) in the frame mirrored front to
        # back. (With a clean scan and no ``guard_reverse``, reversing stays unguarded, as
        # the built-in scenes' results were measured.)
        back, w_back = safe_velocity(-v, -w, scan, np.pi - angles, radius, range_max, margin, horizon,
                                     a_brake, steps, w_max, (), guard_reverse=guard_reverse,
                                     keep_footprint=keep_footprint)
        return -back, -w_back
    if v <= 0.0:
        return float(v), float(w)
    foot = radius + margin
    pts = _returns_within(scan, angles, range_max, v * horizon + foot)
    if len(pts) == 0:
        return float(v), float(w)

    touch = foot
    inside = None  # returns already inside the footprint (keep_footprint): may get no closer
    if guard_reverse:
        dist = np.sqrt(np.einsum("ij,ij->i", pts, pts))
        nearest = float(dist.min())
        if nearest < foot:
            # Already inside the margin: what counts as touching is coming any closer.
            touch = max(nearest - 1e-6, 0.0)
            if keep_footprint and touch < radius:
                # ... but not closer than the footprint to any return that is outside it now;
                # those inside it (by range noise, or a real touch) may only be moved away from.
                touch = float(radius)
                close = dist < touch
                inside, pts = (pts[close], dist[close] - 1e-6), pts[~close]

    def speed_on(wc: float) -> float:
        free = _arc_free_length(v, wc, pts, touch, horizon, steps) if len(pts) else v * horizon
        if inside is not None:
            free = min(free, _arc_receding_length(v, wc, *inside, horizon, steps))
        x = 2.0 * a_brake * max(free, 0.0)
        return min(v, math.sqrt(x) if type(x) is float and x >= 0.0 else float(np.sqrt(x)))

    best_v, best_w = speed_on(w), float(w)
    if best_v >= 0.9 * v:
        return best_v, best_w
    best_score = best_v
    for off in turn_offsets:
        for wc in (w + off, w - off):
            if type(wc) is float and type(w_max) is float:
                wc = clip_scalar_bounds(wc, -w_max, w_max)
            else:
                wc = float(np.clip(wc, -w_max, w_max))
            vc = speed_on(wc)
            score = vc - 0.3 * v * off
            if score > best_score + 1e-9:
                best_score, best_v, best_w = score, vc, wc
    return best_v, best_w


class SpeedGovernor(LeafSystem):
    """``safe_velocity`` as a direct-feedthrough system, which also times how long it has
    been holding the robot back (so a planner can try another route).

    Input ports:
        velocity_reference: ``[v, w]``.
        scan: LiDAR ranges.
    Output ports:
        velocity_reference: ``[v_safe, w_safe]``.
        blocked_time: ``[s]`` seconds the reference has been cut to a near stop, as of the
            last tick (state only, so it can feed back to path selection without a loop).
    """

    def __init__(self, lidar: LidarConfig, radius: float, margin: float = GOVERNOR_MARGIN,
                 horizon: float = 1.5, a_brake: float = 1.0, dt: float = 0.05,
                 guard_reverse: bool = False, scan_median: int = 1, keep_footprint: bool = False) -> None:
        """``guard_reverse``: check reversing arcs too (``safe_velocity``); ``scan_median``:
        check them against the scan median-filtered over that many beams (``median_scan``);
        ``keep_footprint``: never let an arc bring a return inside the footprint, even when
        the robot is already inside the margin (``safe_velocity``)."""
        super().__init__()
        self._guard_reverse = bool(guard_reverse)
        self._keep_footprint = bool(keep_footprint)
        self._median = int(scan_median)
        self._wrap = float(lidar.fov_deg) >= 360.0
        self._dt = float(dt)
        self._blocked = self.DeclareDiscreteState(1)
        self._holds = self.DeclareDiscreteState(1)  # times it brought the robot to a hold
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "blocked_time", 1,
            lambda c, o: o.SetFromVector(c.get_discrete_state(self._blocked).get_value()),
            {self.xd_ticket()},
        )
        self._angles = beam_angles(lidar)
        self._range_max = float(lidar.range_max)
        self._radius, self._margin = float(radius), float(margin)
        self._horizon, self._a_brake = float(horizon), float(a_brake)
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self._scan = self.DeclareVectorInputPort("scan", lidar.beams)
        self._out = self.DeclareVectorOutputPort("velocity_reference", 2, self._calc)

    def _safe(self, context: Context) -> tuple[float, float]:
        v, w = np.asarray(self._ref.Eval(context), dtype=float).tolist()
        scan = np.asarray(self._scan.Eval(context))
        if self._median > 1:
            scan = median_scan(scan, self._median, self._wrap)
        return safe_velocity(
            v, w, scan, self._angles, self._radius,
            self._range_max, self._margin, self._horizon, self._a_brake, guard_reverse=self._guard_reverse,
            keep_footprint=self._keep_footprint)

    @timed("speed_governor")
    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._safe(context))

    def _update(self, context: Context, state) -> None:
        v_ref = float(self._ref.Eval(context)[0])
        # The output is cached for this context: reading it does not roll out the arcs again.
        held = v_ref > 0.1 and self._out.Eval(context)[0] < 0.05
        previous = float(context.get_discrete_state(self._blocked).get_value()[0])
        state.set_value(self._blocked, [previous + self._dt if held else 0.0])
        if held and previous == 0.0:
            holds = float(context.get_discrete_state(self._holds).get_value()[0])
            state.set_value(self._holds, [holds + 1.0])

    def holds(self, context: Context) -> int:
        """How many times this governor has cut a moving reference to a hold (a safety stop)."""
        return int(context.get_discrete_state(self._holds).get_value()[0])
