"""How well the robot's body follows the method's velocity reference, and how much its
wheels slip: the per-episode figures of the sim-to-real proxy (Fig 6, §4.3).

The friction-adaptive PID (``controllers.pid.friction_adapted_kp``) trades tracking for
slip: a stronger gain makes the body follow the reference sooner on grippy ground, and on
slippery ground only drives the wheels further ahead of the body. Success rates cannot
show that trade at 30 episodes (every scene's robot reaches its goal either way), so the
meter measures both sides from the plant's ground truth, every control tick:

- **tracking error**: the reference the method issued at the tick before against the
  body's velocity now (one tick is the soonest the plant can answer), per channel;
- **slip**: the driven wheels' velocity against the body's (``plants.robot.step_robot``:
  the wheels spin ahead of the body when traction binds).

Both as root-mean-square over the episode's ticks (``motion_rms``).
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.plants.robot import V_WHEEL, W_WHEEL, V, W

#: ``motion_stats`` entries after the tick count, in order.
MOTION_FIELDS = ("tracking_v_rms", "tracking_w_rms", "slip_v_rms", "slip_w_rms")


def motion_sq_errors(previous_reference: np.ndarray, state: np.ndarray) -> np.ndarray:
    """Squared errors of one tick: ``[(v_ref − v)², (w_ref − w)², (v_wheel − v)², (w_wheel − w)²]``
    from the reference of the tick before (``[v, w]``) and the robot's state
    (``plants.robot``'s ``[x, y, θ, v, w, v_wheel, w_wheel]``). A non-finite reference (a
    broken command, which the plant treats as a stop) counts as ``[0, 0]``."""
    ref = np.where(np.isfinite(previous_reference), previous_reference, 0.0)
    v, w = float(state[V]), float(state[W])
    return np.array([(ref[0] - v) ** 2, (ref[1] - w) ** 2,
                     (float(state[V_WHEEL]) - v) ** 2, (float(state[W_WHEEL]) - w) ** 2])


def motion_rms(ticks: float, sums: np.ndarray) -> list[float]:
    """Root mean squares from the sums of ``ticks`` ticks (NaN before the first)."""
    if ticks < 1:
        return [math.nan] * len(sums)
    return [math.sqrt(float(s) / ticks) for s in sums]


class MotionMeter(LeafSystem):
    """Accumulates ``motion_sq_errors`` every control period (module docstring).

    Input ports:
        velocity_reference: ``[v, w]`` the method asks the PID to reach.
        robot_state: the robot's ``state`` output (ground truth).
    Output ports:
        motion_stats: ``[ticks, tracking_v_rms, tracking_w_rms, slip_v_rms, slip_w_rms]``
            (m/s and rad/s; NaN before the first measured tick).
    """

    def __init__(self, dt: float) -> None:
        super().__init__()
        # ticks; four sums; the last reference (v, w); whether one was stored yet.
        self._state = self.DeclareDiscreteState(8)
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self._robot = self.DeclareVectorInputPort("robot_state", 7)
        self.DeclarePeriodicDiscreteUpdateEvent(float(dt), 0.0, self._update)
        self.DeclareVectorOutputPort("motion_stats", 1 + len(MOTION_FIELDS), self._calc,
                                     {self.xd_ticket()})

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = context.get_discrete_state(self._state).get_value().copy()
        if x[7] > 0.5:  # the first tick has no earlier reference to compare with
            x[0] += 1.0
            x[1:5] += motion_sq_errors(x[5:7], np.asarray(self._robot.Eval(context), dtype=float))
        x[5:7] = np.asarray(self._ref.Eval(context), dtype=float)
        x[7] = 1.0
        discrete_state.set_value(self._state, x)

    def _calc(self, context: Context, output: BasicVector) -> None:
        x = context.get_discrete_state(self._state).get_value()
        output.SetFromVector([x[0], *motion_rms(x[0], x[1:5])])


__all__ = ["MOTION_FIELDS", "MotionMeter", "motion_rms", "motion_sq_errors"]
