"""The wheeled robot: unicycle kinematics with motor and friction limits, and wheel slip."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.config import FaultConfig, RobotConfig
from orr_drake.seeding import STREAM_ODOMETRY, CounterRng, tick_of

GRAVITY = 9.81

#: Fraction of the robot's weight on its driven wheels (the rest rests on casters);
#: traction per wheel is bounded by friction × this share of the weight.
DRIVE_LOAD_FRACTION = 0.5

# State layout of DifferentialDriveRobot.
X, Y, THETA, V, W, V_WHEEL, W_WHEEL = range(7)


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to [-pi, pi)."""
    w = (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi
    # Just below -pi the modulo rounds up to 2 pi, which would give +pi.
    return w - 2 * np.pi * (w >= np.pi)


def integrate_arc(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    """Exact unicycle motion over ``dt`` at constant ``(v, w)`` (a circular arc).

    Args:
        pose: ``[x, y, theta]``.
    Returns:
        The new ``[x, y, theta]`` with theta wrapped to [-pi, pi).
    """
    x, y, th = (float(c) for c in pose[:3])
    dth = w * dt
    mid = th + 0.5 * dth
    # Chord 2 r sin(dth/2) along the mean heading: exact for an arc, free of the
    # cancellation in sin(th + dth) - sin(th), and v dt in the limit w -> 0.
    chord = v * dt if abs(dth) < 1e-9 else 2.0 * (v / w) * math.sin(0.5 * dth)
    return np.array([x + chord * math.cos(mid), y + chord * math.sin(mid), _wrap(th + dth)])


def _wrap(a: float) -> float:
    """Scalar ``wrap_angle`` (Python's float % floors like numpy's, so results agree)."""
    w = (a + math.pi) % (2 * math.pi) - math.pi
    return w - 2 * math.pi if w >= math.pi else w


def traction_limit(friction: float, track_width: float) -> tuple[float, float]:
    """Largest linear (m/s²) and angular (rad/s²) accelerations the ground can carry."""
    a = friction * DRIVE_LOAD_FRACTION * GRAVITY
    return a, 2.0 * a / track_width


def step_robot(
    state: np.ndarray, command: np.ndarray, cfg: RobotConfig, friction: float, dt: float
) -> np.ndarray:
    """One control period of the robot.

    The wheels follow the command within the motor limits; the body follows the wheels
    within the traction limit ``|a| + |alpha| b / 2 <= friction · f · g`` (b the track
    width, f the share of weight on the drive wheels). When traction binds, the wheels
    spin ahead of the body: that is the slip the odometry sees. The pose advances along
    the exact arc of the mean body velocity over the period.
    """
    v_cmd, w_cmd = float(command[0]), float(command[1])
    if not (np.isfinite(v_cmd) and np.isfinite(w_cmd)):
        v_cmd, w_cmd = 0.0, 0.0  # a broken command stops the robot instead of crashing
    _, _, _, v0, w0, vw0, ww0 = state.tolist()
    v_cmd = min(max(v_cmd, cfg.v_min), cfg.v_max)
    w_cmd = min(max(w_cmd, -cfg.w_max), cfg.w_max)
    da, dal = cfg.a_motor * dt, cfg.alpha_motor * dt
    vw = vw0 + min(max(v_cmd - vw0, -da), da)
    ww = ww0 + min(max(w_cmd - ww0, -dal), dal)
    a = (vw - v0) / dt
    alpha = (ww - w0) / dt
    cap = friction * DRIVE_LOAD_FRACTION * GRAVITY
    demand = abs(a) + abs(alpha) * cfg.track_width / 2
    if demand > cap:
        scale = cap / demand
        a *= scale
        alpha *= scale
    v = v0 + a * dt
    w = w0 + alpha * dt
    pose = integrate_arc(state[:3], 0.5 * (v0 + v), 0.5 * (w0 + w), dt)
    return np.array([pose[0], pose[1], pose[2], v, w, vw, ww])


class DifferentialDriveRobot(LeafSystem):
    """Differential-drive robot plant on a fixed periodic update.

    Input ports:
        command: ``[v, w]`` commanded linear (m/s) and angular (rad/s) velocity.
    Output ports:
        pose: ``[x, y, theta]`` (ground truth).
        velocity: ``[v, w]`` of the body (ground truth).
        odometry: ``[v, w]`` from the wheel encoders (slip included, plus Gaussian noise
            of relative size ``odometry_sigma``, drawn from the episode seed); NaN during an
            ``odometry_blackout`` window of ``faults``.
        state: the full state ``[x, y, theta, v, w, v_wheel, w_wheel]``.
    """

    def __init__(
        self,
        cfg: RobotConfig,
        friction: float,
        initial_pose: np.ndarray,
        dt: float = 0.05,
        seed: int = 0,
        faults: FaultConfig | None = None,
    ) -> None:
        super().__init__()
        self._cfg = cfg
        self._faults = faults or FaultConfig()
        self._friction = float(friction)
        self._dt = float(dt)
        self._rng = CounterRng(seed, STREAM_ODOMETRY)
        x0 = np.zeros(7)
        x0[:3] = initial_pose
        self._state_index = self.DeclareDiscreteState(BasicVector(x0))
        self._command = self.DeclareVectorInputPort("command", 2)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareVectorOutputPort("pose", 3, self._calc_pose, {self.xd_ticket()})
        self.DeclareVectorOutputPort("velocity", 2, self._calc_velocity, {self.xd_ticket()})
        self.DeclareVectorOutputPort(
            "odometry", 2, self._calc_odometry, {self.xd_ticket(), self.time_ticket()}
        )
        self.DeclareStateOutputPort("state", self._state_index)

    @property
    def friction(self) -> float:
        """Ground friction coefficient of this episode."""
        return self._friction

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = context.get_discrete_state(self._state_index).get_value()
        u = self._command.Eval(context)
        discrete_state.set_value(
            self._state_index, step_robot(x, u, self._cfg, self._friction, self._dt)
        )

    def _calc_pose(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[:3])

    def _calc_velocity(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(context.get_discrete_state(self._state_index).get_value()[3:5])

    def _calc_odometry(self, context: Context, output: BasicVector) -> None:
        if self._faults.active("odometry_blackout", context.get_time()):
            output.SetFromVector([np.nan, np.nan])  # no reading, not "standing still"
            return
        x = context.get_discrete_state(self._state_index).get_value()
        rng = self._rng.at(tick_of(context.get_time(), self._dt))
        noise = 1.0 + self._cfg.odometry_sigma * rng.standard_normal(2)
        output.SetFromVector(x[5:7] * noise)
