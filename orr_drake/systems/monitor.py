"""Episode outcome: goal reached, collision (swept along each step) or timeout."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake._kernels import moving_min_nb, pt_seg_nb, seg_box_min_nb, seg_circle_min_nb
from orr_drake.objects import DYNAMIC, ObjectSet, kind_code

RUNNING, SUCCESS, COLLISION, TIMEOUT = 0, 1, 2, 3
STATUS_NAMES = ("running", "success", "collision", "timeout")

# Monitor state layout (the previous dynamic positions follow).
_STATUS, _STEPS, _PATH, _MIN_CLEAR, _PX, _PY, _HIT_KIND, _END_TIME, _DISC_TICKS, _MIN_PED_GAP = range(10)
_HEADER = 10
#: A pedestrian whose disc is closer than this to the robot's disc makes the tick a
#: "discomfort" tick (CrowdNav's ``discomfort_dist``, m).
DISCOMFORT_DIST = 0.2
_PEDESTRIAN = kind_code("pedestrian")


@dataclass(frozen=True)
class StepCheck:
    """Result of checking one step's motion: clearance and what was touched."""

    clearance: float  # smallest footprint clearance over the step (<= 0: contact)
    hit: str  # "", "wall", "static" or "dynamic"


def check_step(
    p0: np.ndarray,
    p1: np.ndarray,
    radius: float,
    room: tuple[float, float] | None,
    boxes: np.ndarray,
    circles: np.ndarray,
    dyn0: np.ndarray,
    dyn1: np.ndarray,
    dyn_radii: np.ndarray,
) -> StepCheck:
    """Smallest clearance of a disc of ``radius`` moving straight ``p0``→``p1`` against
    the walls, static boxes ``(M, 4)`` and circles ``(K, 3)``, and dynamic discs moving
    straight ``dyn0``→``dyn1`` over the same interval.

    The robot's arc over one period is replaced by its chord; the two differ by at most
    ``v·w·dt²/8`` (0.6 mm at 1 m/s, 2 rad/s, 0.05 s). Contact (clearance <= 0) counts.
    """
    p0 = np.asarray(p0, dtype=float)
    p1 = np.asarray(p1, dtype=float)
    boxes = np.ascontiguousarray(boxes, dtype=float).reshape(-1, 4)
    circles = np.ascontiguousarray(circles, dtype=float).reshape(-1, 3)
    best, hit = np.inf, ""
    if room is not None:
        w, h = room
        # The room is convex: the segment's endpoints bound its clearance.
        d = min(p0[0], p1[0], p0[1], p1[1], w - max(p0[0], p1[0]), h - max(p0[1], p1[1]))
        best, hit = d - radius, "wall"
    if len(boxes):
        d = seg_box_min_nb(p0[0], p0[1], p1[0], p1[1], boxes) - radius
        if d < best:
            best, hit = d, "static"
    if len(circles):
        d = seg_circle_min_nb(p0[0], p0[1], p1[0], p1[1], circles) - radius
        if d < best:
            best, hit = d, "static"
    if len(dyn0):
        d = moving_min_nb(p0[0], p0[1], p1[0], p1[1], np.ascontiguousarray(dyn0, dtype=float),
                          np.ascontiguousarray(dyn1, dtype=float),
                          np.ascontiguousarray(dyn_radii, dtype=float)) - radius
        if d < best:
            best, hit = d, "dynamic"
    return StepCheck(best, hit if best <= 0.0 else "")


class EpisodeMonitor(LeafSystem):
    """Watches the robot's ground truth and decides when the episode ends.

    At each tick it checks the motion since the previous tick: collision (footprint
    clearance <= 0 anywhere along the step, against walls, static and moving obstacles),
    goal reached (the step passes within ``goal_tolerance`` of the goal) or timeout
    (``time_limit_s`` elapsed). Collision wins over success when both happen in a step.

    Input ports:
        pose: ``[x, y, theta]`` of the robot (ground truth).
        objects: ``ObjectSet`` of the world (ground truth).
    Output ports:
        status: ``[status, steps, path_length, min_clearance, hit_kind, end_time]`` with
            status in RUNNING / SUCCESS / COLLISION / TIMEOUT and hit_kind 0 none,
            1 wall, 2 static, 3 dynamic.
        comfort: ``[discomfort_ticks, min_pedestrian_gap]``: the ticks at whose end a
            pedestrian's disc was closer than ``DISCOMFORT_DIST`` to the robot's (CrowdNav's
            "danger" steps, measured at the tick instead of swept over CrowdNav's 0.25 s
            step), and the smallest disc-to-disc gap to a pedestrian (inf without any).
    """

    HIT_KINDS = ("", "wall", "static", "dynamic")

    def __init__(
        self,
        room: tuple[float, float] | None,
        boxes: np.ndarray,
        circles: np.ndarray,
        goal: np.ndarray,
        robot_radius: float,
        goal_tolerance: float,
        time_limit_s: float,
        num_dynamic: int,
        initial_pose: np.ndarray,
        dt: float = 0.05,
    ) -> None:
        super().__init__()
        self._room = room
        self._boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        self._circles = np.asarray(circles, dtype=float).reshape(-1, 3)
        self._goal = np.asarray(goal, dtype=float)
        self._radius = float(robot_radius)
        self._tol = float(goal_tolerance)
        self._time_limit = float(time_limit_s)
        self._nd = int(num_dynamic)
        self._dt = float(dt)
        x0 = np.zeros(_HEADER + 2 * self._nd)
        x0[_MIN_CLEAR] = np.inf
        x0[_MIN_PED_GAP] = np.inf
        x0[_PX:_PY + 1] = np.asarray(initial_pose, dtype=float)[:2]
        self._state_index = self.DeclareDiscreteState(BasicVector(x0))
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._objects = self.DeclareAbstractInputPort("objects", AbstractValue.Make(ObjectSet.empty()))
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort("status", 6, self._calc_status, {self.xd_ticket()})
        self.DeclareVectorOutputPort("comfort", 2, self._calc_comfort, {self.xd_ticket()})

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = context.get_discrete_state(self._state_index).get_value()
        if x[_STATUS] != RUNNING:
            return  # the outcome is final
        new = x.copy()
        pose = self._pose.Eval(context)
        objects: ObjectSet = self._objects.Eval(context)
        dyn = objects.types == DYNAMIC
        dyn_pos = objects.positions[dyn]
        dyn_r = objects.half_extents[dyn, 0]
        p1 = np.asarray(pose[:2], dtype=float)
        steps = int(x[_STEPS])
        if steps == 0:
            p0, dyn0 = p1, dyn_pos  # first tick: check the start pose itself
        else:
            p0 = x[_PX:_PY + 1]
            dyn0 = x[_HEADER:].reshape(-1, 2)
            if len(dyn0) != len(dyn_pos):
                raise RuntimeError("EpisodeMonitor: the number of dynamic obstacles changed")
        check = check_step(p0, p1, self._radius, self._room, self._boxes, self._circles,
                           dyn0, dyn_pos, dyn_r)
        new[_MIN_CLEAR] = min(x[_MIN_CLEAR], check.clearance)
        new[_PATH] = x[_PATH] + math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        new[_PX:_PY + 1] = p1
        new[_HEADER:] = dyn_pos.ravel()
        new[_STEPS] = steps + 1
        ped = objects.kinds[dyn] == _PEDESTRIAN
        if np.any(ped):
            d = np.hypot(dyn_pos[ped, 0] - p1[0], dyn_pos[ped, 1] - p1[1]) - dyn_r[ped] - self._radius
            gap = float(d.min())
            new[_MIN_PED_GAP] = min(x[_MIN_PED_GAP], gap)
            new[_DISC_TICKS] = x[_DISC_TICKS] + (gap < DISCOMFORT_DIST)
        t = context.get_time()
        if check.hit:
            new[_STATUS] = COLLISION
            new[_HIT_KIND] = self.HIT_KINDS.index(check.hit)
        elif pt_seg_nb(self._goal[0], self._goal[1], p0[0], p0[1], p1[0], p1[1]) <= self._tol:
            new[_STATUS] = SUCCESS
        elif t >= self._time_limit - 1e-9:
            new[_STATUS] = TIMEOUT
        if new[_STATUS] != RUNNING:
            new[_END_TIME] = t
        discrete_state.set_value(self._state_index, new)

    def _calc_comfort(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state_index).get_value()
        output.SetFromVector([x[_DISC_TICKS], x[_MIN_PED_GAP]])

    def _calc_status(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state_index).get_value()
        output.SetFromVector(
            [x[_STATUS], x[_STEPS], x[_PATH], x[_MIN_CLEAR], x[_HIT_KIND], x[_END_TIME]]
        )
