"""Velocity tracking PID with a friction-adapted proportional gain (paper §4.3)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake._kernels import clip_scalar_bounds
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
    #: A channel whose reference is exactly 0 (a stop: the speed governor's hold, a turn in
    #: place) drops its integral, so the wheels settle to the stop instead of creeping on
    #: it: with the integral kept, the steady state ``y = ki ∫e / kp`` left a held robot
    #: driving ~1 cm/s for seconds (traced into a table; ``robot.pid_stop``).
    stop_at_zero: bool = False



def _clip_array_bounds(x: float, lo: float, hi: float) -> float:
    """One element of ``np.clip(x, lo, hi)`` with array bounds, bit for bit (numpy's
    element loop: a NaN ``x`` wins, then a NaN bound; ties take the bound)."""
    m = x if (x != x or x > lo) else lo
    return m if (m != m or m < hi) else hi


def _pid_channel(r: float, m: float, integral: float, prev: float, kp: float, gain: float,
                 ki: float, kd: float, band: float, i_lo: float, i_hi: float, lo: float, hi: float,
                 dt: float, first: bool, stop: bool = False) -> tuple[float, float]:
    """``pid_command`` for one channel on Python floats: the same operations in the same
    order as the array formula, so the same bits (no numpy call overhead on 2 elements).
    ``stop``: ``PidGains.stop_at_zero``."""
    ref = _clip_array_bounds(r if math.isfinite(r) else 0.0, lo, hi)
    y = m if math.isfinite(m) else ref
    e = ref - y
    if stop and ref == 0.0:
        integral = 0.0
        band = 0.0  # no integration either: the integral stays 0 while the stop lasts
    if first:
        dy = 0.0
    elif dt != 0.0:
        dy = (y - prev) / dt
    else:
        dy = float(np.float64(y - prev) / dt)  # numpy's inf / nan (and warning), not an exception
    near = 1.0 if abs(e) < band else 0.0
    new_integral = clip_scalar_bounds(integral + near * e * dt, i_lo, i_hi)
    raw = y + gain * (kp * e + ki * new_integral) - kd * dy
    if (raw > hi and e > 0) or (raw < lo and e < 0):
        new_integral = integral
    u = _clip_array_bounds(y + gain * (kp * e + ki * new_integral) - kd * dy, lo, hi)
    return u, new_integral


def _float_scalars(kp: float, gains: PidGains, dt: float) -> tuple[float, ...]:
    """``kp``, ``gain = dt·bandwidth``, ``ki``, ``kd``, ``integral_band``, and the integral's
    bounds ``-integral_limit``, ``integral_limit`` as float64, as numpy promotes them against
    the float64 arrays (an integer limit 0 gives bounds +0.0, +0.0)."""
    return (float(kp), float(dt * gains.bandwidth), float(gains.ki), float(gains.kd),
            float(gains.integral_band), float(-gains.integral_limit), float(gains.integral_limit))


def _is_pair(x) -> bool:
    """A float64 array of shape (2,): what the float path takes."""
    return type(x) is np.ndarray and x.shape == (2,) and x.dtype == np.float64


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
    if not (_is_pair(reference) and _is_pair(measured) and _is_pair(integral)
            and _is_pair(prev_measured) and _is_pair(lo) and _is_pair(hi)):
        return _pid_command_arrays(reference, measured, integral, prev_measured, kp, gains, lo, hi,
                                   dt, first)
    (r0, r1), (m0, m1) = reference.tolist(), measured.tolist()
    (i0, i1), (p0, p1) = integral.tolist(), prev_measured.tolist()
    (lo0, lo1), (hi0, hi1) = lo.tolist(), hi.tolist()
    scalars = _float_scalars(kp, gains, dt)
    dt, first = float(dt), bool(first)
    stop = bool(gains.stop_at_zero)
    u0, n0 = _pid_channel(r0, m0, i0, p0, *scalars, lo0, hi0, dt, first, stop)
    u1, n1 = _pid_channel(r1, m1, i1, p1, *scalars, lo1, hi1, dt, first, stop)
    return np.array([u0, u1], dtype=np.float64), np.array([n0, n1], dtype=np.float64)


def _pid_command_arrays(
    reference: np.ndarray, measured: np.ndarray, integral: np.ndarray, prev_measured: np.ndarray,
    kp: float, gains: PidGains, lo: np.ndarray, hi: np.ndarray, dt: float, first: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """``pid_command`` on numpy arrays: the inputs that are not float64 ``[v, w]`` arrays
    (other dtypes, lists, other shapes keep numpy's casting and broadcasting)."""
    ref = np.clip(np.where(np.isfinite(reference), reference, 0.0), lo, hi)
    y = np.where(np.isfinite(measured), measured, ref)
    e = ref - y
    dy = np.zeros(2) if first else (y - prev_measured) / dt
    gain = dt * gains.bandwidth
    if gains.stop_at_zero:  # a stop drops the channel's integral (PidGains.stop_at_zero)
        integral = np.where(ref == 0.0, 0.0, integral)
    # Integral separation: the large errors of a traction-limited ramp are not bias, and
    # integrating them would overshoot once the body catches up.
    near = np.abs(e) < gains.integral_band
    if gains.stop_at_zero:
        near = near & (ref != 0.0)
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
        self._gains = gains or PidGains(stop_at_zero=bool(robot_cfg.pid_stop))
        self._stop = bool(self._gains.stop_at_zero)
        if self._gains.kp is not None:
            self._kp = float(self._gains.kp)
        elif robot_cfg.pid_kp > 0:  # the scenario fixes the gain (robot.pid_kp)
            self._kp = float(robot_cfg.pid_kp)
        else:
            self._kp = friction_adapted_kp(friction)
        self._dt = float(dt)
        self._lo = np.array([robot_cfg.v_min, -robot_cfg.w_max])
        self._hi = np.array([robot_cfg.v_max, robot_cfg.w_max])
        (self._lo0, self._lo1), (self._hi0, self._hi1) = self._lo.tolist(), self._hi.tolist()
        self._state = self.DeclareDiscreteState(5)  # integral v, w; previous v, w; started
        self._ref = self.DeclareVectorInputPort("velocity_reference", 2)
        self._meas = self.DeclareVectorInputPort("velocity_estimate", 2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort("command", 2, self._calc)

    @property
    def kp(self) -> float:
        """The proportional gain in use."""
        return self._kp

    def _step(self, context: Context) -> tuple[list[float], list[float]]:
        """The command ``[v, w]`` and the next state (``pid_command`` on this tick's inputs)."""
        i0, i1, p0, p1, started = context.get_discrete_state(self._state).get_value().tolist()
        m0, m1 = np.asarray(self._meas.Eval(context), dtype=float).tolist()
        r0, r1 = np.asarray(self._ref.Eval(context), dtype=float).tolist()
        scalars = _float_scalars(self._kp, self._gains, self._dt)
        dt, first = self._dt, started < 0.5
        u0, n0 = _pid_channel(r0, m0, i0, p0, *scalars, self._lo0, self._hi0, dt, first, self._stop)
        u1, n1 = _pid_channel(r1, m1, i1, p1, *scalars, self._lo1, self._hi1, dt, first, self._stop)
        y0 = m0 if math.isfinite(m0) else 0.0
        y1 = m1 if math.isfinite(m1) else 0.0
        return [u0, u1], [n0, n1, y0, y1, 1.0]

    @timed("pid")
    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._step(context)[0])

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._state, self._step(context)[1])
