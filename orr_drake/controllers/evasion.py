"""Evasive action against moving obstacles that do not yield (``navigation.evasion``).

The speed governor stops the robot short of what the scan shows, but a person who does
not see the robot walks into it anyway, standing or not. Here every tracked moving object
is predicted along its tracked velocity (constant velocity, the tracker's estimate, never
ground truth) for ``horizon`` seconds; where the command would let one come within
``margin`` of the robot's disc (a *threat*), a small set of alternative commands — slower,
stopped, backing off, turning either way — is rolled out against the same predictions,
each first passed through the LiDAR check (``safety.safe_velocity``, reversing included),
and the one that keeps the largest predicted gap (ties to the command's own) is taken.
That includes getting out of the way while standing.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.config import ScenarioConfig
from orr_drake.controllers.safety import safe_velocity
from orr_drake.controllers.separation import arc_positions
from orr_drake.objects import DYNAMIC, Tracks
from orr_drake.systems.lidar import beam_angles

#: Seconds between the rollout's samples.
CHECK_DT = 0.1
#: How much a gap beyond the margin is still worth (m): past this, closeness to the command
#: decides among candidates.
GAP_CAP = 0.5
#: Score per rad/s of turning and per m/s of speed away from the command.
TURN_COST, SPEED_COST = 0.05, 0.1


def predicted_gap(pose: np.ndarray, v: float, w: float, positions: np.ndarray, velocities: np.ndarray,
                  radii: np.ndarray, radius: float, times: np.ndarray) -> float:
    """Smallest disc-to-disc gap over ``times`` between the robot driving ``(v, w)`` from
    ``pose`` and objects at ``positions`` moving at ``velocities`` (inf without any)."""
    if len(positions) == 0:
        return math.inf
    p = arc_positions(pose, v, w, times)
    q = positions[None, :, :] + times[:, None, None] * velocities[None, :, :]
    d = np.hypot(p[:, None, 0] - q[:, :, 0], p[:, None, 1] - q[:, :, 1]) - radii[None, :] - radius
    return float(d.min())


def evasive_command(v: float, w: float, pose: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                    radii: np.ndarray, radius: float, scan: np.ndarray, angles: np.ndarray, range_max: float,
                    v_limits: tuple[float, float], w_max: float, horizon: float = 2.0,
                    margin: float = 0.15) -> tuple[float, float, bool]:
    """``(v', w', threat)``: the command, or the evasive one where the command is a threat.

    Candidates: the command, half its speed, stopped, backing at ``v_limits[0]``, each with
    the command's turn, ±0.8 rad/s from it and ±``w_max``; each is governed by the scan
    (``safe_velocity``, reversing checked) and scored by its predicted gap, capped at
    ``margin + GAP_CAP``, less ``TURN_COST`` · |Δw| and ``SPEED_COST`` · |Δv|.
    Non-finite inputs pass the command through (the arbiter and the governor handle them).
    """
    if not (math.isfinite(v) and math.isfinite(w) and np.all(np.isfinite(pose[:3]))):
        return v, w, False
    ok = np.isfinite(positions).all(axis=1) & np.isfinite(velocities).all(axis=1) & np.isfinite(radii)
    positions, velocities, radii = positions[ok], velocities[ok], radii[ok]
    times = np.arange(0.0, horizon + 1e-9, CHECK_DT)
    if predicted_gap(pose, v, w, positions, velocities, radii, radius, times) >= margin:
        return v, w, False
    best, best_score = (v, w), -math.inf
    speeds = (v, 0.5 * v, 0.0, float(v_limits[0]))
    turns = (w, w + 0.8, w - 0.8, w_max, -w_max)
    for vc in speeds:
        for wc in turns:
            wc = float(np.clip(wc, -w_max, w_max))
            vs, ws = safe_velocity(float(vc), wc, scan, angles, radius, range_max, turn_offsets=(),
                                   guard_reverse=True)
            if not (math.isfinite(vs) and math.isfinite(ws)):
                continue
            gap = predicted_gap(pose, vs, ws, positions, velocities, radii, radius, times)
            score = min(gap, margin + GAP_CAP) - TURN_COST * abs(ws - w) - SPEED_COST * abs(vs - v)
            if score > best_score + 1e-12:
                best, best_score = (float(vs), float(ws)), score
    return best[0], best[1], True


def moving_tracks(tracks: Tracks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Positions, velocities ``(K, 2)`` and radii ``(K,)`` of the dynamic tracks."""
    if len(tracks) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)
    m = tracks.types == DYNAMIC
    return tracks.positions[m].reshape(-1, 2), tracks.velocities[m].reshape(-1, 2), \
        tracks.sizes[m].reshape(-1, tracks.sizes.shape[-1]).max(axis=1)


class EvasionGuard(LeafSystem):
    """``evasive_command`` on the method's command each tick. Direct feedthrough.

    Input ports:
        velocity_reference: ``[v, w]``.
        pose_estimate: ``[x, y, theta]``.
        tracks: the robot's ``Tracks``.
        scan: LiDAR ranges.
    Output ports:
        velocity_reference: ``[v, w]``.
        threat: ``[1 while a threat was evaded at the last tick, else 0, threat ticks]``
            (state: it can hold a policy off the wheels without a loop, ``StallGate``).
    """

    def __init__(self, cfg: ScenarioConfig, horizon: float = 2.0, margin: float = 0.15) -> None:
        super().__init__()
        if not (horizon >= CHECK_DT and margin >= 0):
            raise ValueError(f"EvasionGuard: horizon must be >= {CHECK_DT} s and margin >= 0")
        robot = cfg.robot
        self._radius, self._w_max = float(robot.radius), float(robot.w_max)
        self._v_limits = (float(robot.v_min), float(robot.v_max))
        self._angles = beam_angles(cfg.sensors.lidar)
        self._range_max = float(cfg.sensors.lidar.range_max)
        self._horizon, self._margin = float(horizon), float(margin)
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._scan = self.DeclareVectorInputPort("scan", cfg.sensors.lidar.beams)
        self._state = self.DeclareDiscreteState(2)
        self._out = self.DeclareVectorOutputPort("velocity_reference", 2, self._calc)
        self.DeclareVectorOutputPort("threat", 2, self._calc_threat, {self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(cfg.control_period_s, 0.0, self._update)

    def _evade(self, context: Context) -> tuple[float, float, bool]:
        v, w = (float(x) for x in self._ref.Eval(context))
        pos, vel, radii = moving_tracks(self._tracks.Eval(context))
        return evasive_command(v, w, np.asarray(self._pose.Eval(context), dtype=float), pos, vel, radii,
                               self._radius, np.asarray(self._scan.Eval(context), dtype=float), self._angles,
                               self._range_max, self._v_limits, self._w_max, self._horizon, self._margin)

    def _calc(self, context: Context, output: BasicVector) -> None:
        v, w, _ = self._evade(context)
        output.SetFromVector([v, w])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        threat = self._evade(context)[2]
        count = context.get_discrete_state(self._state).get_value()[1]
        discrete_state.set_value(self._state, [float(threat), count + float(threat)])

    def _calc_threat(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state).get_value())

    def threat_ticks(self, context: Context) -> int:
        """Ticks at which a threat was evaded so far."""
        return int(context.get_discrete_state(self._state).get_value()[1])


__all__ = ["EvasionGuard", "evasive_command", "moving_tracks", "predicted_gap"]
