"""Systems that join several robot stacks into one fleet diagram.

* ``FleetView`` — what robot i's sensors and monitor see: the world's objects plus every
  other robot of ours (class ``robot``, dynamic), with its own goal as the target.
* ``HaltWhenDone`` — commands a robot to stop once its monitor has ended its episode (at
  the goal or after a contact; it brakes at its motor's limit), so it stays in the scene as
  an obstacle for the others.
* ``FleetMonitor`` — ground-truth fleet metrics over the pairs with at least one robot still
  running: the smallest inter-robot distance (centre to centre), the time spent below the
  separation constraint, robot–robot contacts; and deadlocks (no unfinished robot getting
  closer to its goal for ``deadlock_window_s``).

The arithmetic lives in plain functions (``fleet_objects``, ``pair_distances``,
``fleet_step``), tested on their own.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.objects import CIRCLE, DYNAMIC, TARGET, ObjectSet, kind_code

_ROBOT = kind_code("robot")
#: Metres an unfinished robot must get closer to its goal (than ever before) to count as
#: progressing (below it, shuffling in place is not progress).
PROGRESS_STEP = 0.1
#: Per-robot monitor status layout (``EpisodeMonitor``): 6 values, status first.
STATUS_SIZE = 6


def fleet_objects(objects: ObjectSet, index: int, poses: np.ndarray, velocities: np.ndarray,
                  radius: float, goal: np.ndarray, id_base: int) -> ObjectSet:
    """The world's ``objects`` as robot ``index`` of a fleet sees them.

    The other robots (``poses (N, 3)``, ``velocities (N, 2)`` as ``[v, w]``) are inserted as
    dynamic circles of ``radius`` and kind ``robot`` before the target rows, with ids
    ``id_base + j`` (stable over the episode); the target rows are moved to ``goal``.
    Robot ``index`` itself is left out.
    """
    others = [j for j in range(len(poses)) if j != index]
    k = len(others)
    p = poses[others]
    speed = velocities[others, 0]
    vel = np.column_stack([speed * np.cos(p[:, 2]), speed * np.sin(p[:, 2])]) if k else np.zeros((0, 2))
    target = objects.types == TARGET
    cut = int(np.flatnonzero(target)[0]) if target.any() else len(objects)
    positions = objects.positions.copy()
    positions[target] = goal

    def ins(a: np.ndarray, rows: np.ndarray) -> np.ndarray:
        return np.concatenate([a[:cut], rows, a[cut:]])

    return ObjectSet(
        ids=ins(objects.ids, id_base + np.array(others, dtype=int)),
        types=ins(objects.types, np.full(k, DYNAMIC, dtype=int)),
        kinds=ins(objects.kinds, np.full(k, _ROBOT, dtype=int)),
        shapes=ins(objects.shapes, np.full(k, CIRCLE, dtype=int)),
        positions=ins(positions, p[:, :2].reshape(k, 2)),
        velocities=ins(objects.velocities, vel.reshape(k, 2)),
        accelerations=ins(objects.accelerations, np.zeros((k, 2))),
        half_extents=ins(objects.half_extents, np.full((k, 2), float(radius))),
    )


class FleetView(LeafSystem):
    """Robot ``index``'s view of the world (``fleet_objects``). Direct feedthrough.

    Input ports:
        objects: the world's ``ObjectSet``.
        poses: the fleet's ground-truth poses, ``[x, y, theta]`` per robot (3N).
        velocities: the fleet's ``[v, w]`` per robot (2N).
    Output ports:
        objects: the ``ObjectSet`` robot ``index``'s sensors and monitor read.
    """

    def __init__(self, index: int, n_robots: int, radius: float, goal: np.ndarray, id_base: int) -> None:
        super().__init__()
        if not 0 <= index < n_robots:
            raise ValueError(f"FleetView: index {index} outside a fleet of {n_robots}")
        self._index, self._n = int(index), int(n_robots)
        self._radius = float(radius)
        self._goal = np.asarray(goal, dtype=float).reshape(2)
        self._id_base = int(id_base)
        self._objects = self.DeclareAbstractInputPort("objects", AbstractValue.Make(ObjectSet.empty()))
        self._poses = self.DeclareVectorInputPort("poses", 3 * self._n)
        self._velocities = self.DeclareVectorInputPort("velocities", 2 * self._n)
        self.DeclareAbstractOutputPort("objects", lambda: AbstractValue.Make(ObjectSet.empty()), self._calc)

    def _calc(self, context: Context, output: AbstractValue) -> None:
        poses = self._poses.Eval(context).reshape(self._n, 3)
        vel = self._velocities.Eval(context).reshape(self._n, 2)
        output.set_value(fleet_objects(self._objects.Eval(context), self._index, poses, vel,
                                       self._radius, self._goal, self._id_base))


class HaltWhenDone(LeafSystem):
    """Passes ``command`` through while the robot's episode runs; ``[0, 0]`` once its
    monitor's ``status[0]`` is no longer RUNNING (0). Direct feedthrough.

    Input ports:
        command: ``[v, w]`` from the robot's method.
        status: the robot's ``EpisodeMonitor`` status.
    Output ports:
        command: ``[v, w]`` for the robot.
    """

    def __init__(self) -> None:
        super().__init__()
        self._command = self.DeclareVectorInputPort("command", 2)
        self._status = self.DeclareVectorInputPort("status", STATUS_SIZE)
        self.DeclareVectorOutputPort("command", 2, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        if self._status.Eval(context)[0] != 0:
            output.SetFromVector([0.0, 0.0])
        else:
            output.SetFromVector(self._command.Eval(context))


def pair_distances(positions: np.ndarray) -> np.ndarray:
    """Centre-to-centre distances of every pair ``i < j`` of ``positions (N, 2)``, in the
    order of ``np.triu_indices(N, 1)``."""
    i, j = np.triu_indices(len(positions), 1)
    return np.hypot(positions[i, 0] - positions[j, 0], positions[i, 1] - positions[j, 1])


# FleetMonitor state: header, then per robot the best distance to its goal, then per pair
# whether it was in contact at the previous tick.
_MIN_DIST, _BELOW_TICKS, _CONTACTS, _DEADLOCKS, _LAST_PROGRESS, _IN_DEADLOCK, _TICKS = range(7)
_FLEET_HEADER = 7


def fleet_step(x: np.ndarray, positions: np.ndarray, running: np.ndarray, goals: np.ndarray,
               radii_sum: np.ndarray, min_separation: float, window_ticks: int) -> np.ndarray:
    """One tick of ``FleetMonitor``'s state ``x`` (returned as a new array).

    ``positions (N, 2)``: ground truth; ``running (N,)``: the robots whose episodes still
    run; ``radii_sum`` per pair: contact distance. Only pairs with at least one running robot
    count (two robots whose episodes are over, e.g. parked after touching, add nothing more).
    Counts a contact at its first tick, and a deadlock when ``window_ticks`` pass without any
    running robot getting ``PROGRESS_STEP`` closer to its goal than its closest approach
    counted so far (the reference moves only by such steps, so creeping forward by less
    does not count as progress); another deadlock only after progress.
    """
    n = len(positions)
    new = x.copy()
    tick = int(x[_TICKS])
    d = pair_distances(positions)
    iu, ju = np.triu_indices(n, 1)
    live = running[iu] | running[ju]
    if live.any():
        near = float(d[live].min())
        new[_MIN_DIST] = min(x[_MIN_DIST], near)
        new[_BELOW_TICKS] = x[_BELOW_TICKS] + float(near < min_separation)
        touching = d <= radii_sum
        before = x[_FLEET_HEADER + n:] > 0
        new[_CONTACTS] = x[_CONTACTS] + float(np.count_nonzero(touching & live & ~before))
        new[_FLEET_HEADER + n:] = np.where(live, touching, before)  # pairs both over: as they were
    best = x[_FLEET_HEADER:_FLEET_HEADER + n]
    to_goal = np.hypot(goals[:, 0] - positions[:, 0], goals[:, 1] - positions[:, 1])
    better = running & (to_goal < best - PROGRESS_STEP)
    new[_FLEET_HEADER:_FLEET_HEADER + n] = np.where(better, to_goal, best)
    if better.any() or not running.any():
        new[_LAST_PROGRESS] = tick
        new[_IN_DEADLOCK] = 0.0
    elif tick - x[_LAST_PROGRESS] >= window_ticks and not x[_IN_DEADLOCK]:
        new[_DEADLOCKS] = x[_DEADLOCKS] + 1
        new[_IN_DEADLOCK] = 1.0
    new[_TICKS] = tick + 1
    return new


class FleetMonitor(LeafSystem):
    """Ground-truth metrics of a fleet episode (``fleet_step``); it ends nothing itself
    (each robot's ``EpisodeMonitor`` decides its own outcome).

    Input ports:
        poses: ``[x, y, theta]`` per robot (3N).
        statuses: the robots' ``EpisodeMonitor`` statuses, one after the other (6N).
    Output ports:
        fleet_status: ``[running robots, min inter-robot distance, time below
            min_separation (s), robot–robot contacts, deadlocks, the time the last robot's
            episode ended (s; NaN until all have ended, whatever their outcomes)]``.
    """

    def __init__(self, goals: np.ndarray, radius: float, min_separation: float, deadlock_window_s: float,
                 dt: float = 0.05) -> None:
        super().__init__()
        self._goals = np.asarray(goals, dtype=float).reshape(-1, 2)
        self._n = n = len(self._goals)
        self._dt = float(dt)
        self._sep = float(min_separation)
        self._window = max(1, int(math.ceil(deadlock_window_s / dt - 1e-9)))
        self._radii_sum = np.full(n * (n - 1) // 2, 2.0 * float(radius))
        x0 = np.zeros(_FLEET_HEADER + n + n * (n - 1) // 2)
        x0[_MIN_DIST] = np.inf
        x0[_FLEET_HEADER:_FLEET_HEADER + n] = np.inf
        self._state_index = self.DeclareDiscreteState(BasicVector(x0))
        self._poses = self.DeclareVectorInputPort("poses", 3 * n)
        self._statuses = self.DeclareVectorInputPort("statuses", STATUS_SIZE * n)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort("fleet_status", 6, self._calc,
                                     {self.xd_ticket(), self.all_input_ports_ticket()})

    def _statuses_now(self, context: Context) -> np.ndarray:
        return self._statuses.Eval(context).reshape(self._n, STATUS_SIZE)

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = context.get_discrete_state(self._state_index).get_value()
        running = self._statuses_now(context)[:, 0] == 0
        positions = self._poses.Eval(context).reshape(self._n, 3)[:, :2]
        if not running.any():
            return  # every robot's episode is over: the figures are final
        new = fleet_step(x, positions, running, self._goals, self._radii_sum, self._sep, self._window)
        discrete_state.set_value(self._state_index, new)

    def _calc(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state_index).get_value()
        st = self._statuses_now(context)
        running = int(np.count_nonzero(st[:, 0] == 0))
        makespan = float(st[:, 5].max()) if running == 0 else math.nan
        output.SetFromVector([running, x[_MIN_DIST], x[_BELOW_TICKS] * self._dt, x[_CONTACTS],
                              x[_DEADLOCKS], makespan])


__all__ = ["PROGRESS_STEP", "FleetMonitor", "FleetView", "HaltWhenDone", "fleet_objects", "fleet_step",
           "pair_distances"]
