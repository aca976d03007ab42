"""Recovery behaviours (``navigation.recovery``): what a robot does when it has stopped
getting anywhere, as Nav2's recovery server does it.

Stall detector (``stalled``): the pose estimate has stayed within ``stall_distance`` of
where it was ``stall_window_s`` ago (an anchor that moves with the robot whenever it gets
that far from it), while the goal is farther than ``goal_tolerance`` — the speed governor
holding the robot in front of an obstacle, a planner without a path, an arbiter
alternating between two commands that both stop.

Then, in order (each phase's command passes through the plain functions below):

1. **back up** along the free backward arc (``w`` in ``BACKUP_TURNS``) that the scan lets
   go farthest, checked like a forward arc (``safety.safe_velocity`` with
   ``guard_reverse``), for ``backup_s`` or until the arc is blocked;
2. **rotate in place** toward the most open direction of the scan that lies within 90° of
   the goal (``open_bearing``: the largest smallest range over ±10°; for a repeat, see 3,
   all round and over ±30°, an opening wide enough to drive into), until facing it or
   ``rotate_s`` has passed;
3. only when this recovery repeats one that started within ``REPEAT_RADIUS`` of here
   (the last one did not get the robot anywhere): **drive on** toward that open bearing,
   checked like any forward arc (``safety.safe_velocity``), for ``drive_s`` × the number of
   repeats (at most ``MAX_ESCALATION``), and the backup before it lasts that many times
   ``backup_s`` too: each repeat takes the robot farther from the spot where the method
   keeps stopping (a gap the governor will not pass, a person who waits for the robot), as
   Nav2's behaviour tree escalates its recoveries;
4. hand back to the method: its planner replans from the new pose (D* Lite plans from
   where the robot is every tick); the anchor is reset, so another recovery needs another
   full stall window.

A recovery that cannot move at all (blocked behind and nothing open) ends after its
phases' times: the robot never drives into what its scan shows.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.config import LidarConfig
from orr_drake.controllers.safety import safe_velocity
from orr_drake.systems.lidar import beam_angles

#: Phases of a recovery (state ``_PHASE``).
NORMAL, BACKUP, ROTATE, DRIVE = 0, 1, 2, 3
PHASE_NAMES = ("normal", "backup", "rotate", "drive")
#: A recovery starting within this distance (m) of where the last one started repeats it.
REPEAT_RADIUS = 0.5
#: Repeats beyond this many escalate no further.
MAX_ESCALATION = 3
#: Backward arcs tried (rad/s; the robot backs along ``(-backup_speed, w)``).
BACKUP_TURNS = (0.0, 0.6, -0.6)
#: Facing the open bearing within this (rad) ends the rotation.
FACING = math.radians(15.0)
#: Width (rad) of the sector whose smallest range rates a direction as open (``open_bearing``):
#: a first recovery only turns toward it; a repeat drives into it, and ±10° is narrower than
#: the footprint 0.5–1 m ahead (a drive into such a slot ended in a pocket that blocked
#: backing, driving and the governor), so a repeat asks for ±30°.
SECTOR, ESCAPE_SECTOR = math.radians(20.0), math.radians(60.0)

_PHASE, _SINCE, _AX, _AY, _AT, _W, _COUNT, _HEADING, _LX, _LY, _REPEAT = range(11)


def _heading_error(target: float, heading: float) -> float:
    """``target - heading`` wrapped to (-pi, pi] (the rotation and the drive steer by it)."""
    return math.atan2(math.sin(target - heading), math.cos(target - heading))


def stalled(pose: np.ndarray, anchor: np.ndarray, anchor_time: float, t: float, goal: np.ndarray,
            stall_distance: float, stall_window: float, goal_tolerance: float) -> bool:
    """Whether the robot at ``pose`` has stalled: within ``stall_distance`` of ``anchor``
    for ``stall_window`` s (since ``anchor_time``) and not at ``goal``."""
    if math.hypot(pose[0] - anchor[0], pose[1] - anchor[1]) > stall_distance:
        return False
    if math.hypot(goal[0] - pose[0], goal[1] - pose[1]) <= goal_tolerance:
        return False
    return t - anchor_time >= stall_window - 1e-9


def backup_command(scan: np.ndarray, angles: np.ndarray, radius: float, range_max: float,
                   speed: float, keep_footprint: bool = False) -> tuple[float, float]:
    """The backward ``(v, w)`` (v <= 0) along the arc of ``BACKUP_TURNS`` that the scan lets
    back fastest (``safe_velocity`` with ``guard_reverse`` and ``keep_footprint``); ``(0, 0)``
    if all are blocked."""
    best = (0.0, 0.0)
    for w in BACKUP_TURNS:
        v, _ = safe_velocity(-speed, w, scan, angles, radius, range_max, turn_offsets=(), guard_reverse=True,
                             keep_footprint=keep_footprint)
        if np.isfinite(v) and v < best[0] - 1e-9:
            best = (float(v), float(w))
    return best


def drive_command(scan: np.ndarray, angles: np.ndarray, radius: float, range_max: float, speed: float,
                  heading_error: float, w_max: float = 1.5,
                  keep_footprint: bool = False) -> tuple[float, float]:
    """Forward ``(v, w)`` toward a heading ``heading_error`` rad off the robot's, limited by
    the scan like any forward arc (``safe_velocity`` without its turn alternatives, so it
    never swerves off the heading it was given); ``(0, 0)`` when blocked."""
    w = float(np.clip(2.0 * heading_error, -w_max, w_max))
    v, w_safe = safe_velocity(speed, w, scan, angles, radius, range_max, turn_offsets=(), guard_reverse=True,
                              keep_footprint=keep_footprint)
    if not (np.isfinite(v) and v > 1e-9):
        return 0.0, 0.0
    return float(v), float(w_safe)


def open_bearing(scan: np.ndarray, angles: np.ndarray, goal_bearing: float, range_max: float,
                 sector: float = SECTOR, within: float = math.pi / 2) -> float:
    """The robot-frame bearing of the most open direction within ``within`` (default 90°) of
    ``goal_bearing``: the beam whose smallest range over ±``sector`` / 2 around it is largest
    (invalid beams count as blocked), ties to the one nearest the goal bearing."""
    r = np.where(np.isfinite(scan), np.minimum(scan, range_max), 0.0)
    n = len(r)
    half = max(1, int(round(sector / 2 / (2 * math.pi / n))))
    padded = np.concatenate([r[-half:], r, r[:half]])
    window = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1).min(axis=1)
    off = np.abs(np.angle(np.exp(1j * (angles - goal_bearing))))
    ok = off <= within + 1e-9
    if not ok.any():
        return float(goal_bearing)
    score = np.where(ok, window, -1.0)
    best = score.max()
    cand = np.flatnonzero(score >= best - 1e-9)
    return float(angles[cand[np.argmin(off[cand])]])


class RecoveryBehavior(LeafSystem):
    """Passes ``velocity_reference`` through until the robot stalls, then backs up and
    rotates (the module docstring). Direct feedthrough of the reference; its phase, timers
    and stall anchor are discrete state updated each tick.

    Input ports:
        velocity_reference: ``[v, w]`` from the method (after its speed governor).
        pose_estimate: ``[x, y, theta]``.
        scan: LiDAR ranges.
    Output ports:
        velocity_reference: ``[v, w]``.
        recovery: ``[phase, recoveries started]`` as of the last tick.
    """

    def __init__(self, lidar: LidarConfig, radius: float, goal: np.ndarray, goal_tolerance: float,
                 dt: float = 0.05, stall_distance: float = 0.15, stall_window_s: float = 4.0,
                 backup_speed: float = 0.15, backup_s: float = 1.5, rotate_s: float = 2.5,
                 rotate_rate: float = 0.8, drive_speed: float = 0.3, drive_s: float = 1.5,
                 escalate: bool = True, keep_footprint: bool = False) -> None:
        super().__init__()
        self._keep_footprint = bool(keep_footprint)  # the governor's rule (safe_velocity)
        if not (stall_distance > 0 and stall_window_s > 0 and backup_speed > 0 and rotate_rate > 0
                and drive_speed > 0 and drive_s >= 0):
            raise ValueError("RecoveryBehavior: stall_distance, stall_window_s, backup_speed, "
                             "rotate_rate and drive_speed must be > 0 and drive_s >= 0")
        self._drive_v, self._drive_t = float(drive_speed), float(drive_s)
        self._escalate = bool(escalate)
        self._dt = float(dt)
        self._angles = beam_angles(lidar)
        self._range_max = float(lidar.range_max)
        self._radius = float(radius)
        self._goal = np.asarray(goal, dtype=float).reshape(2)
        self._tol = float(goal_tolerance)
        self._stall_d, self._stall_t = float(stall_distance), float(stall_window_s)
        self._backup_v, self._backup_t = float(backup_speed), float(backup_s)
        self._rotate_t, self._rotate_w = float(rotate_s), float(rotate_rate)
        # [phase, phase start, anchor x, anchor y, anchor time, backup w, recoveries, target
        #  heading, last recovery's start x, y, repeats there]
        x0 = np.zeros(11)
        x0[_AX:_AY + 1] = np.nan  # no anchor before the first tick
        x0[_LX:_LY + 1] = np.nan  # no recovery yet
        self._state = self.DeclareDiscreteState(BasicVector(x0))
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._scan = self.DeclareVectorInputPort("scan", lidar.beams)
        self.DeclareVectorOutputPort("velocity_reference", 2, self._calc)
        self.DeclareVectorOutputPort("recovery", 2, self._calc_recovery, {self.xd_ticket()})
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

    def _step(self, context: Context) -> tuple[np.ndarray, tuple[float, float]]:
        """``(new state, command)`` for this tick, from the state as of the last one."""
        x = context.get_discrete_state(self._state).get_value().copy()
        t = context.get_time()
        pose = np.asarray(self._pose.Eval(context), dtype=float)
        ref = tuple(float(v) for v in self._ref.Eval(context))
        if not np.all(np.isfinite(pose)):
            return x, ref  # cannot tell where it is: leave the method (and its arbiter) in charge
        if not (np.isfinite(x[_AX]) and math.hypot(pose[0] - x[_AX], pose[1] - x[_AY]) <= self._stall_d):
            x[_AX], x[_AY], x[_AT] = pose[0], pose[1], t  # moved on: a new anchor
        scan = np.asarray(self._scan.Eval(context), dtype=float)
        phase = int(x[_PHASE])
        if phase == NORMAL and stalled(pose, x[_AX:_AY + 1], x[_AT], t, self._goal, self._stall_d,
                                       self._stall_t, self._tol):
            phase, x[_SINCE], x[_COUNT] = BACKUP, t, x[_COUNT] + 1
            again = np.isfinite(x[_LX]) and math.hypot(pose[0] - x[_LX], pose[1] - x[_LY]) <= REPEAT_RADIUS
            x[_REPEAT] = min(x[_REPEAT] + 1, MAX_ESCALATION) if again and self._escalate else 0
            x[_LX], x[_LY] = pose[0], pose[1]
        escalation = 1.0 + x[_REPEAT]
        if phase == BACKUP:
            v, w = backup_command(scan, self._angles, self._radius, self._range_max, self._backup_v,
                                  self._keep_footprint)
            if v == 0.0 or t - x[_SINCE] >= escalation * self._backup_t - 1e-9:
                goal_bearing = math.atan2(self._goal[1] - pose[1], self._goal[0] - pose[0]) - pose[2]
                # A repeat looks all round (toward the goal is where the robot keeps stopping)
                # for an opening wide enough to drive into.
                repeat = x[_REPEAT] > 0
                bearing = open_bearing(scan, self._angles, goal_bearing, self._range_max,
                                       sector=ESCAPE_SECTOR if repeat else SECTOR,
                                       within=math.pi if repeat else math.pi / 2)
                phase, x[_SINCE], x[_HEADING] = ROTATE, t, pose[2] + bearing
            else:
                x[_PHASE], x[_W] = BACKUP, w
                return x, (v, w)
        if phase == ROTATE:
            err = _heading_error(x[_HEADING], pose[2])
            if abs(err) <= FACING or t - x[_SINCE] >= self._rotate_t - 1e-9:
                if x[_REPEAT] > 0 and self._drive_t > 0:
                    phase, x[_SINCE] = DRIVE, t
                else:
                    return self._hand_back(x, pose, t), ref
            else:
                x[_PHASE] = ROTATE
                return x, (0.0, math.copysign(self._rotate_w, err))
        if phase == DRIVE:
            err = _heading_error(x[_HEADING], pose[2])
            v, w = drive_command(scan, self._angles, self._radius, self._range_max, self._drive_v, err,
                                 keep_footprint=self._keep_footprint)
            if v == 0.0 or t - x[_SINCE] >= x[_REPEAT] * self._drive_t - 1e-9:
                return self._hand_back(x, pose, t), ref
            x[_PHASE] = DRIVE
            return x, (v, w)
        x[_PHASE] = NORMAL
        return x, ref

    @staticmethod
    def _hand_back(x: np.ndarray, pose: np.ndarray, t: float) -> np.ndarray:
        """Back to the method, which replans from here; a new stall window starts."""
        x[_PHASE], x[_AX], x[_AY], x[_AT] = NORMAL, pose[0], pose[1], t
        return x

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._step(context)[1])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._state, self._step(context)[0])

    def _calc_recovery(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state).get_value()
        output.SetFromVector([x[_PHASE], x[_COUNT]])

    def recoveries(self, context: Context) -> int:
        """Recoveries started so far in this episode."""
        return int(context.get_discrete_state(self._state).get_value()[_COUNT])


__all__ = ["BACKUP", "DRIVE", "ESCAPE_SECTOR", "MAX_ESCALATION", "NORMAL", "PHASE_NAMES", "REPEAT_RADIUS",
           "ROTATE", "SECTOR", "RecoveryBehavior", "backup_command", "drive_command", "open_bearing",
           "stalled"]
