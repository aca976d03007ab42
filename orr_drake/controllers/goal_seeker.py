"""The simplest method: turn toward the goal with a heading PID and drive."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.plants.robot import wrap_angle
from orr_drake.timing import timed


@dataclass
class HeadingPid:
    """Gains of the heading PID and the speed schedule of the goal seeker."""

    kp: float = 2.0
    ki: float = 0.1
    kd: float = 0.1
    integral_limit: float = 1.0
    v_max: float = 0.8
    w_max: float = 1.5
    slow_radius: float = 1.0


def goal_seeker_command(
    pose: np.ndarray, goal: np.ndarray, integral: float, prev_error: float, gains: HeadingPid,
    dt: float, first: bool,
) -> tuple[np.ndarray, float, float]:
    """Command ``[v, w]`` toward ``goal``, and the PID's new integral and error.

    Speed falls with the heading error (``cos``, none when facing away) and within
    ``slow_radius`` of the goal. The integral is clamped (anti-windup).
    """
    to_goal = goal - pose[:2]
    dist = float(np.hypot(*to_goal))
    err = float(wrap_angle(np.arctan2(to_goal[1], to_goal[0]) - pose[2]))
    integral = float(np.clip(integral + err * dt, -gains.integral_limit, gains.integral_limit))
    deriv = 0.0 if first else float(wrap_angle(err - prev_error)) / dt
    w = float(np.clip(gains.kp * err + gains.ki * integral + gains.kd * deriv, -gains.w_max, gains.w_max))
    v = gains.v_max * max(np.cos(err), 0.0) * min(1.0, dist / gains.slow_radius)
    return np.array([v, w]), integral, err


class GoalSeeker(LeafSystem):
    """Drive straight at the goal, steering with a heading PID. Ignores obstacles.

    The command is computed from the current pose and the PID's stored state (direct
    feedthrough, so it adds no tick of delay); the update stores the new PID state.

    Input ports:
        pose_estimate: ``[x, y, theta]``.
    Output ports:
        command: ``[v, w]``.
    """

    def __init__(self, goal: np.ndarray, gains: HeadingPid | None = None, dt: float = 0.05) -> None:
        super().__init__()
        self._goal = np.asarray(goal, dtype=float)
        self._gains = gains or HeadingPid()
        self._dt = float(dt)
        self._state_index = self.DeclareDiscreteState(3)  # integral, previous error, started
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort("command", 2, self._calc)

    def _step(self, context: Context) -> tuple[np.ndarray, float, float]:
        integral, prev, started = context.get_discrete_state(self._state_index).get_value()
        return goal_seeker_command(
            self._pose.Eval(context), self._goal, integral, prev, self._gains, self._dt, started < 0.5
        )

    @timed("goal_seeker")
    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._step(context)[0])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        _, integral, err = self._step(context)
        discrete_state.set_value(self._state_index, [integral, err, 1.0])
