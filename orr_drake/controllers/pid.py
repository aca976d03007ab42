"""Velocity tracking PID with a friction-adapted proportional gain (paper §4.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.config import RobotConfig
from orr_drake.timing import timed

#: The paper's k_p range and the friction range it spans (§4.3).
KP_RANGE = (1.2, 1.8)
FRICTION_RANGE = (0.28, 0.45)


def friction_adapted_kp(friction: float) -> float:
    """k_p from ground friction: 1.2 at μ = 0.28 rising linearly to 1.8 at μ = 0.45, clipped.

    Lower friction → gentler gain. The ground caps the body's acceleration at μ·0.5·g; a
    stronger correction cannot accelerate the body faster, it only drives the wheels further
    ahead of it (slip), which then overshoots when traction catches up. On grippy ground
    the stronger gain rejects disturbances faster without that penalty.
    """
    (k0, k1), (m0, m1) = KP_RANGE, FRICTION_RANGE
    u = float(np.clip((friction - m0) / (m1 - m0), 0.0, 1.0))
    return k0 + u * (k1 - k0)


@dataclass
class PidGains:
    """PID gains on the velocity error (``kp`` None: friction-adapted).

    ``bandwidth`` (rad/s) turns the paper's dimensionless k_p into a per-tick correction
    ``kp · bandwidth · dt``; ``ki`` (1/s) and ``kd`` (s) act on the error's integral and the
    measurement's rate.
    """

    kp: float | None = None
    bandwidth: float = 4.0
    ki: float = 0.5
    kd: float = 0.0
    integral_limit: float = 0.3
    integral_band: float = 0.05


def pid_command(
    reference: np.ndarray, measured: np.ndarray, integral: np.ndarray, prev_measured: np.ndarray,
    kp: float, gains: PidGains, lo: np.ndarray, hi: np.ndarray, dt: float, first: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """Saturated command ``[v, w]`` and the new integral of the velocity errors.

    ``u = y + dt·bandwidth·(kp e + ki ∫e) − kd dy/dt`` per channel, ``e = r − y``: the
    wheels are commanded the measured velocity plus a correction. The plant's wheels
    reach a command within one tick (motor and traction limits aside), so the classical
    ``u = kp e`` (or ``r + kp e``) with kp > 1 would make ``e_{k+1} = −kp e_k`` and ring;
    here ``e_{k+1} = (1 − kp·bandwidth·dt) e_k``, which settles without overshoot. The
    correction is also how far the wheels are asked to run ahead of the body, i.e. the
    slip it provokes on slippery ground. The derivative acts on the measurement (no kick
    on reference steps). Anti-windup: integration only within ``integral_band`` of the
    reference, frozen while the output saturates in the error's direction, and clamped at
    ``integral_limit``.
    """
    ref = np.clip(np.where(np.isfinite(reference), reference, 0.0), lo, hi)
    y = np.where(np.isfinite(measured), measured, ref)
    e = ref - y
    dy = np.zeros(2) if first else (y - prev_measured) / dt
    gain = dt * gains.bandwidth
    # Integral separation: the large errors of a traction-limited ramp are not bias, and
    # integrating them would overshoot once the body catches up.
    near = np.abs(e) < gains.integral_band
    new_integral = np.clip(integral + near * e * dt, -gains.integral_limit, gains.integral_limit)
    raw = y + gain * (kp * e + gains.ki * new_integral) - gains.kd * dy
    winding = ((raw > hi) & (e > 0)) | ((raw < lo) & (e < 0))
    new_integral = np.where(winding, integral, new_integral)
    u = np.clip(y + gain * (kp * e + gains.ki * new_integral) - gains.kd * dy, lo, hi)
    return u, new_integral


class PidTracker(LeafSystem):
    """PID tracking of a ``[v, w]`` reference, saturated at the robot's limits.

    Direct feedthrough: the command uses this tick's estimate and the stored integral, so
    the tracker adds no tick of delay; the periodic update stores the integral and the
    measurement.

    Input ports:
        velocity_reference: ``[v, w]`` desired.
        velocity_estimate: ``[v, w]`` measured.
    Output ports:
        command: ``[v, w]`` to the wheels.
    """

    def __init__(self, robot_cfg: RobotConfig, friction: float, dt: float = 0.05,
                 gains: PidGains | None = None) -> None:
        super().__init__()
        self._gains = gains or PidGains()
        self._kp = friction_adapted_kp(friction) if self._gains.kp is None else float(self._gains.kp)
        self._dt = float(dt)
        self._lo = np.array([robot_cfg.v_min, -robot_cfg.w_max])
        self._hi = np.array([robot_cfg.v_max, robot_cfg.w_max])
        self._state = self.DeclareDiscreteState(5)  # integral v, w; previous v, w; started
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self._meas = self.DeclareVectorInputPort("velocity_estimate", 2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort("command", 2, self._calc)

    @property
    def kp(self) -> float:
        """The proportional gain in use."""
        return self._kp

    def _step(self, context: Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = context.get_discrete_state(self._state).get_value()
        y = np.asarray(self._meas.Eval(context), dtype=float)
        u, integral = pid_command(np.asarray(self._ref.Eval(context), dtype=float), y, x[:2], x[2:4],
                                  self._kp, self._gains, self._lo, self._hi, self._dt, x[4] < 0.5)
        return u, integral, np.where(np.isfinite(y), y, 0.0)

    @timed("pid")
    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._step(context)[0])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        _, integral, y = self._step(context)
        discrete_state.set_value(self._state, np.concatenate([integral, y, [1.0]]))
