"""A LiDAR speed governor: never drive into what the scan shows ahead.

Classical navigation stacks check the commanded arc against the latest scan before it
reaches the wheels (the "dynamic window" idea). Here the reference (v, w) is rolled out
along its arc for ``horizon`` seconds; the free distance before the footprint (radius +
``margin``) would touch a LiDAR return bounds v so that the robot can still stop with
deceleration ``a_brake``. Rotation in place is always allowed.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake.config import LidarConfig
from orr_drake.systems.lidar import beam_angles, fill_invalid_beams
from orr_drake.timing import timed


def _arc_free_length(v: float, w: float, pts: np.ndarray, radius: float, horizon: float,
                     steps: int) -> float:
    """Arc length the footprint can travel along ``(v, w)`` before touching ``pts``."""
    s = np.linspace(0.0, v * horizon, steps)
    if abs(w) > 1e-6:
        r = v / w
        th = s / r
        arc = np.column_stack([r * np.sin(th), r * (1.0 - np.cos(th))])
    else:
        arc = np.column_stack([s, np.zeros_like(s)])
    d2 = ((arc[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2).min(axis=1)
    hit = np.flatnonzero(d2 < radius * radius)
    if len(hit) == 0:
        return float(s[-1])
    return float(s[hit[0]] - (s[1] - s[0] if hit[0] > 0 else 0.0))


def safe_velocity(
    v: float, w: float, scan: np.ndarray, angles: np.ndarray, radius: float, range_max: float,
    margin: float = 0.03, horizon: float = 1.5, a_brake: float = 1.0, steps: int = 16,
    w_max: float = 1.5, turn_offsets: tuple[float, ...] = (0.3, 0.6, 1.0),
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
    """
    if not (np.isfinite(v) and np.isfinite(w)):
        # Stays invalid, so an arbiter downstream hands over instead of taking "stop".
        return float("nan"), float("nan")
    blind = bool(np.isnan(scan).any())
    if blind:
        # Invalid sectors become returns just outside the footprint, at their own bearings:
        # arcs into them are cut, arcs away from them are not (the 1 µm keeps a return exactly
        # at the footprint's edge from counting as already touched, by rounding).
        scan = fill_invalid_beams(scan, angles, blocked_range=radius + margin + 1e-6)
    if v < 0.0 and blind:
        # With part of the scan blind, reversing is guarded too: backwards along (v, w) is
        # forwards along (-v, -w) in the frame mirrored front to back. (With a clean scan,
        # reversing stays unguarded, as the shipped results were measured; see issue 19.)
        back, w_back = safe_velocity(-v, -w, scan, np.pi - angles, radius, range_max, margin, horizon,
                                     a_brake, steps, w_max, ())
        return -back, -w_back
    if v <= 0.0:
        return float(v), float(w)
    ok = np.isfinite(scan) & (scan < range_max - 1e-6)
    if not np.any(ok):
        return float(v), float(w)
    pts = np.column_stack([scan[ok] * np.cos(angles[ok]), scan[ok] * np.sin(angles[ok])])
    foot = radius + margin
    reach = v * horizon + foot
    pts = pts[np.einsum("ij,ij->i", pts, pts) < reach * reach]
    if len(pts) == 0:
        return float(v), float(w)

    def speed_on(wc: float) -> float:
        free = _arc_free_length(v, wc, pts, foot, horizon, steps)
        return min(v, float(np.sqrt(2.0 * a_brake * max(free, 0.0))))

    best_v, best_w = speed_on(w), float(w)
    if best_v >= 0.9 * v:
        return best_v, best_w
    best_score = best_v
    for off in turn_offsets:
        for wc in (w + off, w - off):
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

    def __init__(self, lidar: LidarConfig, radius: float, margin: float = 0.03,
                 horizon: float = 1.5, a_brake: float = 1.0, dt: float = 0.05) -> None:
        super().__init__()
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
        v, w = self._ref.Eval(context)
        return safe_velocity(
            float(v), float(w), np.asarray(self._scan.Eval(context)), self._angles, self._radius,
            self._range_max, self._margin, self._horizon, self._a_brake)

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
