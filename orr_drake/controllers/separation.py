"""The inter-robot distance constraint as a safety layer (the paper's ≥ 0.8 m, section 4.1.2).

Each robot of a fleet applies it from its own sensing: the other robots are the tracks of
kind ``robot`` (positions and velocities from its Kalman tracker, world frame) and its own
pose is its EKF estimate. The commanded ``(v, w)`` is rolled out along its arc for
``horizon`` seconds, the tracked robots along their velocities; the forward speed is cut
to the largest fraction of the command whose closest approach to every tracked robot stays
at least ``min_separation + margin`` — or, where that cannot be had, that neither comes
closer than standing still nor, with the other robot held in place, closer than it is now
(``separation_speed``). Turning is never limited (a disc turning in place approaches
nobody). Where the command would come within ``keep + band`` of another robot over the next
seconds, the robot first turns right (``keep_right``); a turned command goes through the
method's own LiDAR check again (``safety.safe_velocity``), so the turn never steers it into
what its scan shows; where the scan cuts the turn, the unturned command is kept if it is
no slower.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.controllers.safety import safe_velocity
from orr_drake.objects import DYNAMIC, Tracks, kind_code
from orr_drake.plants.layout import Layout
from orr_drake.systems.lidar import beam_angles
from orr_drake.systems.scan_segments import STATIC_TOL, unexplained_returns

_ROBOT = kind_code("robot")
#: Fractions of the commanded speed tried, largest first (the last, 0, is always allowed).
SPEED_FRACTIONS = (1.0, 0.75, 0.5, 0.25, 0.0)
#: Seconds between the rollout's samples.
CHECK_DT = 0.1
#: Metres by which a cut speed's approach must beat standing still to be allowed when
#: neither keeps the separation.
_EPS = 1e-6
#: Right turns (rad/s) the keep-right rule tries, smallest first.
KEEP_RIGHT_TURNS = (0.25, 0.5, 0.75, 1.0)
#: Seconds ahead the keep-right rule looks, and the band (m) beyond the separation it keeps.
KEEP_RIGHT_LOOKAHEAD = 3.0
KEEP_RIGHT_BAND = 0.4


def arc_positions(pose: np.ndarray, v: float, w: float, times: np.ndarray) -> np.ndarray:
    """Positions ``(T, 2)`` of a unicycle at ``pose`` driving ``(v, w)`` at ``times``."""
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    if abs(w) < 1e-9:
        return np.column_stack([x + v * times * np.cos(th), y + v * times * np.sin(th)])
    r = v / w
    return np.column_stack([x + r * (np.sin(th + w * times) - np.sin(th)),
                            y - r * (np.cos(th + w * times) - np.cos(th))])


def approach_distances(pose: np.ndarray, v: float, w: float, others: np.ndarray, others_vel: np.ndarray,
                       times: np.ndarray) -> np.ndarray:
    """Per other robot, the smallest centre distance ``(K,)`` over ``times`` while this one
    drives ``(v, w)`` from ``pose`` and ``others (K, 2)`` move at ``others_vel (K, 2)``."""
    p = arc_positions(pose, v, w, times)  # (T, 2)
    q = others[None, :, :] + times[:, None, None] * others_vel[None, :, :]  # (T, K, 2)
    return np.hypot(p[:, None, 0] - q[:, :, 0], p[:, None, 1] - q[:, :, 1]).min(axis=0)


def separation_speed(v: float, w: float, pose: np.ndarray, others: np.ndarray, others_vel: np.ndarray,
                     keep: float, horizon: float = 1.0) -> float:
    """The forward speed the separation guard lets through for a command ``(v, w)``.

    The largest ``f · v`` over ``SPEED_FRACTIONS`` that, for every tracked robot j, either
    keeps the closest approach over ``horizon`` at least ``keep``, or — where that cannot
    be had — (a) comes no closer to j than standing still would, and (b) with j held where
    it is now, brings this robot no closer than ``min(now, keep)``: near another robot
    only moving away, or past it, is allowed; noisy velocity estimates cannot walk two
    robots into each other. ``v`` itself when nothing is tracked; non-finite inputs give 0
    (stop: the robot cannot tell).
    """
    if not (np.isfinite(v) and np.isfinite(w) and np.all(np.isfinite(pose[:3]))):
        return 0.0
    ok = np.isfinite(others).all(axis=1) & np.isfinite(others_vel).all(axis=1)
    others, others_vel = others[ok], others_vel[ok]
    if len(others) == 0 or v == 0.0:
        return float(v)
    times = np.arange(0.0, horizon + 1e-9, CHECK_DT)
    still = np.zeros_like(others_vel)
    now = np.hypot(others[:, 0] - pose[0], others[:, 1] - pose[1])
    standing = approach_distances(pose, 0.0, w, others, others_vel, times)
    floor = np.minimum(now, keep) - _EPS
    for f in SPEED_FRACTIONS:
        u = f * v
        if u == 0.0:
            return 0.0
        moving = approach_distances(pose, u, w, others, others_vel, times)
        fixed = approach_distances(pose, u, w, others, still, times)
        if np.all((moving >= keep) | ((moving >= standing - _EPS) & (fixed >= floor))):
            return float(u)
    return 0.0


def keep_right(v: float, w: float, pose: np.ndarray, others: np.ndarray, others_vel: np.ndarray,
               keep: float, horizon: float = 1.0, w_max: float = 1.5,
               turns: tuple[float, ...] = KEEP_RIGHT_TURNS, lookahead: float = KEEP_RIGHT_LOOKAHEAD,
               band: float = KEEP_RIGHT_BAND) -> tuple[float, float]:
    """``(v', w')``: the command after the keep-right rule and the separation guard.

    Where driving ``(v, w)`` (v > 0) would bring another robot within ``keep + band`` over
    ``lookahead`` seconds, the robot turns right by the smallest of ``turns`` (rad/s, added
    to ``w``, clipped to ``w_max``) that clears the band, or the largest if none does; then
    ``separation_speed`` bounds the forward speed. Every robot applying the same rule turns
    a head-on or four-way meeting into a roundabout instead of a standstill (a convention
    like driving on the right: no robot talks to another).
    """
    if v > 0.0 and len(others):
        ok = np.isfinite(others).all(axis=1) & np.isfinite(others_vel).all(axis=1)
        o, ov = others[ok], others_vel[ok]
        times = np.arange(0.0, lookahead + 1e-9, CHECK_DT)
        if len(o) and np.all(np.isfinite(pose[:3])) and \
                approach_distances(pose, v, w, o, ov, times).min() < keep + band:
            best = w
            for turn in turns:
                best = float(np.clip(w - turn, -w_max, w_max))
                if approach_distances(pose, v, best, o, ov, times).min() >= keep + band:
                    break
            w = best
    return separation_speed(v, w, pose, others, others_vel, keep, horizon), w


def tracked_robots(tracks: Tracks) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities ``(K, 2)`` of the tracks of kind ``robot``."""
    m = tracks.kinds == _ROBOT if len(tracks) else np.zeros(0, dtype=bool)
    return tracks.positions[m].reshape(-1, 2), tracks.velocities[m].reshape(-1, 2)


def scan_proxies(scan: np.ndarray, angles: np.ndarray, pose: np.ndarray, layout: Layout, reach: float,
                 other_radius: float, tracks: Tracks, static_tol: float = STATIC_TOL) -> np.ndarray:
    """Where another robot's centre may be, from the LiDAR returns the static map does not
    explain: ``(K, 2)`` world points.

    The detector sees ~90° ahead and its tracks lapse when the robot turns; the LiDAR sees
    all round. A return within ``reach`` that is farther than ``static_tol`` from every wall
    and static shape of the robot's map, and not on a tracked moving obstacle of another kind
    (a pedestrian: within its size + ``static_tol``), is taken as the surface of a robot of
    ``other_radius`` whose centre lies that much farther along the beam.
    """
    beams, hits = unexplained_returns(scan, angles, pose, layout, reach, static_tol)
    if len(beams) == 0:
        return np.zeros((0, 2))
    keep = np.ones(len(beams), dtype=bool)
    if len(tracks):
        other = (tracks.kinds != _ROBOT) & (tracks.types == DYNAMIC)
        if other.any():
            gap = np.hypot(hits[:, None, 0] - tracks.positions[None, other, 0],
                           hits[:, None, 1] - tracks.positions[None, other, 1])
            keep &= ~(gap < tracks.sizes[other, 0][None, :] + static_tol).any(axis=1)
    d = np.asarray(scan, dtype=float)[beams[keep]] + other_radius
    a = float(pose[2]) + angles[beams[keep]]
    return np.column_stack([pose[0] + d * np.cos(a), pose[1] + d * np.sin(a)])


class SeparationGuard(LeafSystem):
    """Keeps other robots at least ``min_separation + margin`` away: the keep-right rule
    and the speed bound of ``separation_speed``, the turned command re-checked against the
    scan (``safe_velocity``, as the method's own governor checks it). Direct feedthrough.

    The other robots are the robot's tracks of kind ``robot`` (with their velocities) and,
    held where they are, the LiDAR returns its map does not explain (``scan_proxies``).

    Input ports:
        command: ``[v, w]`` from the robot's method.
        pose_estimate: the robot's EKF pose ``[x, y, theta]``.
        tracks: the robot's ``Tracks`` (world frame).
        scan: the robot's LiDAR ranges.
        status: (optional) the robot's monitor status; once it is not RUNNING (0) the guard
            stops counting (and so stops evaluating the method for it).
    Output ports:
        command: ``[v', w']``.
        cuts: ``[ticks]`` of the running episode at which the guard changed the command
            (cut the speed or turned right).
    """

    def __init__(self, layout: Layout, min_separation: float = 0.8, margin: float = 0.1,
                 horizon: float = 1.0, dt: float = 0.05) -> None:
        super().__init__()
        if not (min_separation > 0 and margin >= 0 and horizon >= CHECK_DT):
            raise ValueError(f"SeparationGuard: min_separation must be > 0, margin >= 0 and horizon >= "
                             f"{CHECK_DT} s (the rollout's step)")
        cfg = layout.scenario
        self._layout = layout
        self._keep = float(min_separation + margin)
        self._horizon = float(horizon)
        self._radius = float(cfg.robot.radius)
        self._w_max = float(cfg.robot.w_max)
        self._angles = beam_angles(cfg.sensors.lidar)
        self._range_max = float(cfg.sensors.lidar.range_max)
        # Farther than this no return can matter within the horizon at full speed.
        self._reach = self._keep + cfg.robot.v_max * self._horizon
        self._command = self.DeclareVectorInputPort("command", 2)
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._scan = self.DeclareVectorInputPort("scan", cfg.sensors.lidar.beams)
        self._status = self.DeclareVectorInputPort("status", 6)
        self._out = self.DeclareVectorOutputPort("command", 2, self._calc)
        self._cuts = self.DeclareDiscreteState(1)
        self.DeclareVectorOutputPort("cuts", 1, self._calc_cuts, {self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(float(dt), 0.0, self._count)

    def _calc(self, context: Context, output: BasicVector) -> None:
        v, w = (float(x) for x in self._command.Eval(context))
        pose = self._pose.Eval(context)
        tracks = self._tracks.Eval(context)
        scan = np.asarray(self._scan.Eval(context))
        others, vel = tracked_robots(tracks)
        if np.all(np.isfinite(pose)):
            proxies = scan_proxies(scan, self._angles, pose, self._layout, self._reach, self._radius, tracks)
            others = np.vstack([others, proxies])
            vel = np.vstack([vel, np.zeros_like(proxies)])
        u, w2 = keep_right(v, w, pose, others, vel, self._keep, self._horizon, self._w_max)
        if w2 != w:
            # The method checked its own arc against the scan, not this one: check it. Where
            # the scan cuts the turn, keep the unturned command if that one goes as fast.
            u_scan, _ = safe_velocity(u, w2, scan, self._angles, self._radius, self._range_max,
                                      turn_offsets=())
            if u_scan < u:
                straight = separation_speed(v, w, pose, others, vel, self._keep, self._horizon)
                u, w2 = (straight, w) if straight >= u_scan else (u_scan, w2)
        output.SetFromVector([u, w2])

    def _count(self, context: Context, discrete_state: DiscreteValues) -> None:
        if self._status.HasValue(context) and self._status.Eval(context)[0] != 0:
            return  # the robot's episode is over (HaltWhenDone holds it): nothing to count
        # The output of this tick is cached from the robot's own update: no second rollout.
        if bool(np.any(self._out.Eval(context) != self._command.Eval(context))):
            n = context.get_discrete_state(self._cuts).get_value()[0]
            discrete_state.set_value(self._cuts, [n + 1.0])

    def _calc_cuts(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._cuts).get_value())


__all__ = ["SPEED_FRACTIONS", "SeparationGuard", "approach_distances", "arc_positions", "scan_proxies",
           "separation_speed", "tracked_robots"]
