"""Robot state estimation: an EKF fusing wheel odometry, the IMU yaw rate and LiDAR ranges
against the known static map (paper 4.1.2: "data fusion ... based on the Kalman filter").

State ``[x, y, theta, v, w, b]``: pose, body velocity and the gyro's yaw-rate bias ``b``.

Timing (see ``step_robot``): the pose at tick k is the arc driven at the *mean* of the body
velocities of ticks k-1 and k, and odometry / IMU at tick k report the velocities of tick k.
So one tick of the filter is

1. velocity step: the posterior velocity of tick k-1 is carried to tick k as a random walk
   bounded by the traction limit, then corrected by odometry ``[v, w]`` and the gyro
   ``w + b`` (a linear Kalman update; odometry against the gyro makes ``b`` observable,
   each yaw-rate source weighted by its variance);
2. pose step: ``integrate_arc`` at the mean of the old and new velocity (the old velocity
   is marginalised out afterwards);
3. map correction: ranges of a subset of LiDAR beams (36 of 360 by default) against
   ``ray_cast`` on the static map at the predicted pose, Jacobian by finite differences
   (``range_jacobian``), iterated and re-gated (``lidar_correct``). Beams are rejected
   when faulty (NaN, inf), near the range limits, grazing, across an edge, or outside
   an innovation gate: beams that hit moving obstacles read much shorter than the map.
   When most beams disagree, the filter was overconfident: its covariance is inflated
   until the gates open again.

All of that is plain functions, ``ekf_predict`` / ``lidar_correct`` / ``ekf_step``;
``RobotStateEstimator`` is the thin Drake wrapper. Their element-wise loops are compiled
(numba) and held bit for bit to the numpy references kept here (``range_jacobian_reference``,
``_gate_reference``, ...); the matrix products and inverses stay numpy (BLAS / LAPACK), whose
rounding the recorded trajectories carry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    InputPort,
    LeafSystem,
    ValueProducer,
)

from orr_drake._kernels import ray_cast_nb
from orr_drake.config import LidarConfig, ScenarioConfig
from orr_drake.geometry import ray_cast
from orr_drake.plants.layout import Layout
from orr_drake.plants.robot import DRIVE_LOAD_FRACTION, GRAVITY, integrate_arc, wrap_angle
from orr_drake.systems.lidar import beam_angles

#: State layout.
X, Y, THETA, V, W, B = range(6)
STATE_DIM = 6
#: Odometry or gyro readings at or beyond this (m/s, rad/s), and NaN, count as faults.
MAX_PLAUSIBLE_RATE = 100.0
#: Discrete-state layout of RobotStateEstimator: mean, then the covariance row-major.
POSTERIOR_SIZE = STATE_DIM + STATE_DIM * STATE_DIM

# Augmented prediction state [x, y, theta, v_prev, w_prev, b, v_new, w_new].
_AUG = np.zeros((8, STATE_DIM))
_AUG[:6, :6] = np.eye(6)
_AUG[6, V] = 1.0
_AUG[7, W] = 1.0


@dataclass(frozen=True)
class EstimatorNoise:
    """Noise model and gating settings of the EKF (SI units, rad).

    Build it from a scenario with ``from_scenario``; every field can be overridden.
    """

    #: Relative odometry noise (the robot's ``odometry_sigma``).
    odometry_rel: float = 0.01
    #: Absolute floors on the odometry noise: the relative model alone would claim an
    #: exact zero at standstill, and encoders quantise.
    odometry_v_floor: float = 0.003
    odometry_w_floor: float = 0.003
    #: Gyro white noise (rad/s).
    gyro_sigma: float = np.deg2rad(0.05)
    #: Gyro bias random walk (rad/s per sqrt(s)); the drift is constant, but a little
    #: walk keeps the filter from locking onto a wrong value.
    bias_walk: float = np.deg2rad(0.002)
    #: Prior standard deviation of the gyro bias (rad/s).
    bias_prior: float = np.deg2rad(0.1)
    #: Bounds on body acceleration (m/s², rad/s²): the velocity random walk per tick.
    accel_max: float = 2.0
    alpha_max: float = 4.0
    #: Traction limit (m/s²) and track width (m), for the slip term of the odometry noise.
    traction: float = 2.7
    track_width: float = 0.4
    #: Unmodelled pose noise per tick (m, m, rad): keeps the map correction alive.
    pose_sigma: tuple[float, float, float] = (5e-4, 5e-4, 2e-4)
    #: LiDAR range noise (m) and a floor for map / linearisation error.
    lidar_sigma: float = 0.02
    lidar_floor: float = 0.01
    #: Innovation gate in standard deviations of the predicted range.
    gate: float = 3.0
    #: Beams are rejected when the range changes faster than this with position
    #: (``1 / cos(incidence)``; 3.9 is 75 degrees off the surface normal).
    max_range_gradient: float = 3.9
    #: Iterated-EKF settings: at most this many linearisations, stopping once a step
    #: moves the pose less than ``iterate_step`` (m, and rad).
    max_iterations: int = 4
    iterate_step: float = 0.005
    #: At least this many beams must pass the gates for a correction.
    min_beams: int = 4
    #: When fewer than this share of usable beams pass the gates, the pose covariance is
    #: inflated by ``lost_inflation`` per tick (m, m, rad), up to ``lost_max_sigma``, so
    #: that the gates open again after a disturbance the filter did not expect.
    lost_fraction: float = 0.2
    #: ... or when the median normalised innovation of the usable beams exceeds this
    #: (about 0.67 for a consistent filter).
    lost_median: float = 1.5
    lost_inflation: tuple[float, float, float] = (0.03, 0.03, np.deg2rad(1.0))
    lost_max_sigma: float = 1.0
    #: Multiplier of the pose process noise on ticks with a faulty input.
    fault_inflation: float = 10.0
    #: Initial pose standard deviation (m, m, rad) and velocity (m/s, rad/s).
    initial_pose_sigma: tuple[float, float, float] = (0.01, 0.01, np.deg2rad(0.5))
    initial_velocity_sigma: float = 0.01

    @classmethod
    def from_scenario(cls, cfg: ScenarioConfig, **overrides: object) -> EstimatorNoise:
        """Noise model matching a scenario's robot and sensor settings (``overrides``
        replace fields by name).

        The traction limit uses the low end of the scenario's friction range: the
        episode's friction is ground truth the estimator does not get.
        """
        traction = cfg.world.friction[0] * DRIVE_LOAD_FRACTION * GRAVITY
        r = cfg.robot
        noise = cls(
            odometry_rel=r.odometry_sigma,
            gyro_sigma=max(np.deg2rad(cfg.sensors.imu.noise_deg_s), np.deg2rad(0.01)),
            bias_prior=np.deg2rad(max(cfg.sensors.imu.drift_deg_s, 0.1)),
            accel_max=min(r.a_motor, traction),
            alpha_max=min(r.alpha_motor, 2.0 * traction / r.track_width),
            traction=traction,
            track_width=r.track_width,
            lidar_sigma=cfg.sensors.lidar.sigma,
        )
        return replace(noise, **overrides)


@dataclass(frozen=True)
class StaticMap:
    """The known static map the LiDAR is matched against, and the LiDAR's range limits."""

    room: tuple[float, float] | None
    boxes: np.ndarray
    circles: np.ndarray
    range_min: float
    range_max: float

    @classmethod
    def from_layout(cls, layout: Layout) -> StaticMap:
        """Walls, boxes and circles of an episode layout (moving obstacles are not mapped)."""
        lidar = layout.scenario.sensors.lidar
        return cls(
            tuple(layout.size),
            np.ascontiguousarray(layout.boxes, dtype=float).reshape(-1, 4),
            np.ascontiguousarray(layout.circles, dtype=float).reshape(-1, 3),
            float(lidar.range_min),
            float(lidar.range_max),
        )

    def ranges(self, pose: np.ndarray, angles: np.ndarray) -> np.ndarray:
        """Expected ranges of beams at ``angles`` (relative to the heading) from ``pose``."""
        return ray_cast(pose[:2], pose[2] + angles, self.range_max, self.room, self.boxes, self.circles)


@dataclass(frozen=True)
class CorrectionInfo:
    """What the map correction did on one tick."""

    usable: int  # beams with a finite in-range measurement and a usable prediction
    accepted: int  # beams that passed the innovation gate and were fused
    applied: bool  # whether a correction was made
    inflated: bool  # whether the pose covariance was inflated (too few beams agreed)


def beam_subset(cfg: LidarConfig, beams_used: int) -> np.ndarray:
    """Indices of ``beams_used`` evenly spaced beams of a scan (all of them if fewer)."""
    n = int(cfg.beams)
    k = int(min(max(beams_used, 1), n))
    if cfg.fov_deg >= 360.0:
        return np.floor(np.arange(k) * (n / k)).astype(int)
    return np.round(np.linspace(0, n - 1, k)).astype(int)


def initial_posterior(start: np.ndarray, noise: EstimatorNoise) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance at the known start pose, at rest, with the bias unknown."""
    mean = np.zeros(STATE_DIM)
    mean[:3] = np.asarray(start, dtype=float)[:3]
    mean[THETA] = float(wrap_angle(mean[THETA]))
    sv = noise.initial_velocity_sigma
    sig = np.array([*noise.initial_pose_sigma, sv, sv, noise.bias_prior])
    return mean, np.diag(sig**2)


def arc_jacobian(theta: float, v: float, w: float, dt: float) -> np.ndarray:
    """Jacobian ``(3, 5)`` of ``integrate_arc`` w.r.t. ``[x, y, theta, v, w]``.

    From the midpoint form of the arc, which differs from the exact arc by O(w² dt²):
    well below what matters for a covariance, and free of the ``1 / w`` of the exact form.
    """
    mid = theta + 0.5 * w * dt
    c, s = np.cos(mid), np.sin(mid)
    return np.array([
        [1.0, 0.0, -v * dt * s, dt * c, -0.5 * v * dt * dt * s],
        [0.0, 1.0, v * dt * c, dt * s, 0.5 * v * dt * dt * c],
        [0.0, 0.0, 1.0, 0.0, dt],
    ])


def _unit_update_reference(mean: np.ndarray, cov: np.ndarray, i: int, j: int | None, z: float,
                           r: float) -> None:
    """In-place Kalman update with a scalar measurement ``z = x[i] (+ x[j]) + N(0, r)``.

    Sequential scalar updates are exact for independent measurements and avoid the
    matrix inverse (these are the velocity measurements of the prediction). The plain
    reference of ``_unit_update_nb`` (tests hold them equal bit for bit).
    """
    if j is None:
        ph = cov[:, i].copy()
        pred = mean[i]
    else:
        ph = cov[:, i] + cov[:, j]
        pred = mean[i] + mean[j]
    gain = ph / (ph[i] + (0.0 if j is None else ph[j]) + r)
    mean += gain * (z - pred)
    cov -= np.outer(gain, ph)


@njit(cache=True, error_model="numpy")
def _unit_update_nb(mean, cov, i, j, z, r):  # pragma: no cover - compiled
    """``_unit_update_reference`` as a loop (``j < 0``: no second index), same operations
    in the same order."""
    n = mean.size
    ph = np.empty(n)
    if j < 0:
        for k in range(n):
            ph[k] = cov[k, i]
        pred = mean[i]
        den = ph[i] + 0.0 + r
    else:
        for k in range(n):
            ph[k] = cov[k, i] + cov[k, j]
        pred = mean[i] + mean[j]
        den = ph[i] + ph[j] + r
    innov = z - pred
    for k in range(n):
        g = ph[k] / den
        mean[k] += g * innov
        for c in range(n):
            cov[k, c] -= g * ph[c]


@njit(cache=True, error_model="numpy")
def _velocity_step_nb(m, p, q_v, q_w, q_b, odo_ok, ov, r_v, ow, r_w, gyro_ok, gyro, r_g):  # pragma: no cover
    """The velocity part of ``ekf_predict`` on the augmented ``m (8,)`` / ``p (8, 8)``, in
    place: the random walk, then the odometry and gyro updates (``_unit_update_nb``)."""
    p[6, 6] += q_v
    p[7, 7] += q_w
    p[B, B] += q_b
    if odo_ok:
        _unit_update_nb(m, p, 6, -1, ov, r_v)
        _unit_update_nb(m, p, 7, -1, ow, r_w)
    if gyro_ok:
        _unit_update_nb(m, p, 7, B, gyro, r_g)


@njit(cache=True, error_model="numpy")
def _arc_step_nb(m, dt, c, s, jac, new):  # pragma: no cover - compiled
    """The pose part of ``ekf_predict`` (``_arc_step_reference``) into ``jac (6, 8)`` (zeros
    on entry) and ``new (6,)``, except the wrap of ``new[THETA]`` (left to the caller).
    ``c, s`` are ``arc_jacobian``'s numpy ``cos`` / ``sin`` of ``theta + 0.5 w dt`` (numba's
    ``math`` functions are the libm ones ``integrate_arc`` calls, but numpy's may differ).

    Returns False, with ``jac`` / ``new`` unusable, where ``integrate_arc`` would meet a
    non-finite number (its ``math`` calls raise on inf): the caller then runs the reference.
    """
    th = m[THETA]
    vm = 0.5 * (m[V] + m[6])
    wm = 0.5 * (m[W] + m[7])
    dth = wm * dt
    mid_arc = th + 0.5 * dth
    if not (math.isfinite(th) and math.isfinite(vm) and math.isfinite(wm) and math.isfinite(dt)
            and math.isfinite(dth) and math.isfinite(mid_arc) and math.isfinite(th + dth)):
        return False
    # arc_jacobian(th, vm, wm, dt)
    jac[0, 0] = 1.0
    jac[1, 1] = 1.0
    jac[2, 2] = 1.0
    jac[0, 2] = -vm * dt * s
    jac[1, 2] = vm * dt * c
    jac[0, V] = jac[0, 6] = 0.5 * (dt * c)
    jac[1, V] = jac[1, 6] = 0.5 * (dt * s)
    jac[2, V] = jac[2, 6] = 0.5 * 0.0
    jac[0, W] = jac[0, 7] = 0.5 * (-0.5 * vm * dt * dt * s)
    jac[1, W] = jac[1, 7] = 0.5 * (0.5 * vm * dt * dt * c)
    jac[2, W] = jac[2, 7] = 0.5 * dt
    jac[V, 6] = 1.0
    jac[W, 7] = 1.0
    jac[B, B] = 1.0
    # integrate_arc(m[:3], vm, wm, dt), theta unwrapped
    chord = vm * dt if abs(dth) < 1e-9 else 2.0 * (vm / wm) * math.sin(0.5 * dth)
    new[X] = m[X] + chord * math.cos(mid_arc)
    new[Y] = m[Y] + chord * math.sin(mid_arc)
    new[THETA] = th + dth
    new[V] = m[6]
    new[W] = m[7]
    new[B] = m[B]
    return True


def _arc_step_reference(m: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose part of ``ekf_predict``: the Jacobian ``(6, 8)`` of the new state w.r.t. the
    augmented one and the new mean (the plain reference of ``_arc_step_nb``)."""
    vm = 0.5 * (m[V] + m[6])
    wm = 0.5 * (m[W] + m[7])
    ja = arc_jacobian(m[THETA], vm, wm, dt)
    jac = np.zeros((STATE_DIM, 8))
    jac[:3, :3] = ja[:, :3]
    jac[:3, V] = jac[:3, 6] = 0.5 * ja[:, 3]
    jac[:3, W] = jac[:3, 7] = 0.5 * ja[:, 4]
    jac[V, 6] = jac[W, 7] = jac[B, B] = 1.0
    new = np.empty(STATE_DIM)
    new[:3] = integrate_arc(m[:3], vm, wm, dt)
    new[V], new[W], new[B] = m[6], m[7], m[B]
    return jac, new


@njit(cache=True, error_model="numpy")
def _add_pose_noise_nb(p, q0, q1, q2):  # pragma: no cover - compiled
    """``p[X, X] += q0`` (and Y, THETA), then ``0.5 * (p + p.T)`` as a new array."""
    p[X, X] += q0
    p[Y, Y] += q1
    p[THETA, THETA] += q2
    n = p.shape[0]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (p[i, j] + p[j, i])
    return out


def _wrap(a: float) -> float:
    """Scalar ``wrap_angle`` (Python's float % floors like numpy's, so results agree)."""
    w = (a + math.pi) % (2 * math.pi) - math.pi
    return w - 2 * math.pi if w >= math.pi else w


def ekf_predict(
    mean: np.ndarray,
    cov: np.ndarray,
    odometry: np.ndarray,
    yaw_rate: float,
    noise: EstimatorNoise,
    dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Carry the posterior of tick k-1 to tick k with the odometry and gyro of tick k.

    Args:
        mean, cov: posterior ``(6,)`` / ``(6, 6)`` of tick k-1.
        odometry: ``[v, w]`` from the wheels at tick k (NaN: skipped).
        yaw_rate: gyro reading at tick k (NaN: skipped).
    Returns:
        The predicted mean (theta wrapped) and covariance at tick k. A skipped input
        inflates the pose process noise by ``noise.fault_inflation``.
    """
    odometry = np.asarray(odometry, dtype=float).reshape(-1)
    # Beyond any physical speed a reading is a fault, not a measurement (and would
    # overflow the covariance).
    odo_ok = (odometry.shape == (2,) and abs(float(odometry[0])) < MAX_PLAUSIBLE_RATE
              and abs(float(odometry[1])) < MAX_PLAUSIBLE_RATE)
    gyro_ok = bool(abs(yaw_rate) < MAX_PLAUSIBLE_RATE)
    # Augmented state [x, y, theta, v_prev, w_prev, b, v_new, w_new]. (BLAS products are
    # kept wherever the reference multiplies matrices: its rounding is theirs.)
    m = _AUG @ mean
    p = _AUG @ cov @ _AUG.T
    # The new velocity is the old one plus an acceleration the ground can carry.
    q_v = (noise.accel_max * dt) ** 2
    q_w = (noise.alpha_max * dt) ** 2
    q_b = noise.bias_walk**2 * dt
    ov = ow = r_v = r_w = 0.0
    if odo_ok:
        ov, ow = float(odometry[0]), float(odometry[1])
        # Wheels spin ahead of the body when the demanded acceleration exceeds traction;
        # the excess over a tick bounds the slip the encoders see (doubled: the gap
        # takes a tick or two to close).
        demand = abs(ov - mean[V]) / dt + abs(ow - mean[W]) / dt * noise.track_width / 2
        slip = max(0.0, demand - noise.traction) * dt * 2.0
        r_v = (noise.odometry_rel * ov) ** 2 + noise.odometry_v_floor**2 + slip**2
        r_w = ((noise.odometry_rel * ow) ** 2 + noise.odometry_w_floor**2
               + (slip * 2.0 / noise.track_width) ** 2)
    # The gyro reads w + b: against the odometry this is what makes b observable.
    gyro = float(yaw_rate) if gyro_ok else 0.0
    _velocity_step_nb(m, p, float(q_v), float(q_w), float(q_b), odo_ok, ov, float(r_v), ow, float(r_w),
                      gyro_ok, gyro, float(noise.gyro_sigma**2))
    jac = np.zeros((STATE_DIM, 8))
    new = np.empty(STATE_DIM)
    mid = m[THETA] + 0.5 * (0.5 * (m[W] + m[7])) * dt  # arc_jacobian's theta + 0.5 w dt
    cos_mid = sin_mid = math.nan  # not finite: the kernel declines and the reference runs
    if math.isfinite(mid):
        cos_mid, sin_mid = float(np.cos(mid)), float(np.sin(mid))
    if _arc_step_nb(m, float(dt), cos_mid, sin_mid, jac, new):
        new[THETA] = _wrap(float(new[THETA]))
    else:
        jac, new = _arc_step_reference(m, dt)
    p_new = jac @ p @ jac.T
    s0, s1, s2 = (float(v) for v in noise.pose_sigma)
    if odo_ok and gyro_ok:
        return new, _add_pose_noise_nb(p_new, s0 * s0, s1 * s1, s2 * s2)
    f = float(noise.fault_inflation)
    return new, _add_pose_noise_nb(p_new, s0 * s0 * f, s1 * s1 * f, s2 * s2 * f)


def range_jacobian(
    pose: np.ndarray, angles: np.ndarray, static_map: StaticMap, max_gradient: float = 3.9,
    eps: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Expected ranges, their Jacobian w.r.t. the pose, and the beams where it holds.

    Two extra casts give the range gradient ``g`` w.r.t. the origin by forward
    differences. For any smooth surface hit at incidence ``a`` to its normal ``n``,
    ``g = -n / (n . d)`` (``d`` the beam direction), so ``|g| = 1 / cos(a)``, ``g . d = -1``
    exactly, and turning the beam gives ``dr/dtheta = r g . d_perp``. A beam is not
    ``ok`` when it grazes its surface (``|g| >= max_gradient``; 3.9 is 75 degrees off
    the normal) or when a nudged cast lands on another surface (an edge or a
    silhouette): then either ``g . d != -1`` or ``|g|`` is huge.

    Returns:
        ``h (B,)``, ``H (B, 3)`` and ``ok (B,)``.
    """
    if _fast_pose(pose) and _fast_vector(angles):
        return _range_jacobian_fast(pose, angles, _cast_args(static_map), max_gradient, eps)
    return range_jacobian_reference(pose, angles, static_map, max_gradient, eps)


def range_jacobian_reference(
    pose: np.ndarray, angles: np.ndarray, static_map: StaticMap, max_gradient: float = 3.9,
    eps: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plain numpy reference of ``range_jacobian`` (same arguments and results; it also
    serves inputs other than float64 arrays)."""
    h0 = static_map.ranges(pose, angles)
    hx = static_map.ranges(pose + (eps, 0.0, 0.0), angles)
    hy = static_map.ranges(pose + (0.0, eps, 0.0), angles)
    a = pose[2] + angles
    c, s = np.cos(a), np.sin(a)
    gx, gy = (hx - h0) / eps, (hy - h0) / eps
    jac = np.empty((len(angles), 3))
    jac[:, 0], jac[:, 1] = gx, gy
    jac[:, 2] = h0 * (gy * c - gx * s)
    ok = (np.abs(gx * c + gy * s + 1.0) < 0.05) & (gx * gx + gy * gy < max_gradient * max_gradient)
    return h0, jac, ok


def _fast_pose(pose: object) -> bool:
    return type(pose) is np.ndarray and pose.dtype == np.float64 and pose.shape == (3,)


def _fast_vector(v: object) -> bool:
    return type(v) is np.ndarray and v.dtype == np.float64 and v.ndim == 1


def _cast_args(static_map: StaticMap) -> tuple:
    """``ray_cast_nb``'s map arguments, converted as ``ray_cast`` converts them."""
    w, h = static_map.room if static_map.room is not None else (-1.0, -1.0)
    return (float(static_map.range_max), float(w), float(h),
            np.ascontiguousarray(static_map.boxes, dtype=np.float64).reshape(-1, 4),
            np.ascontiguousarray(static_map.circles, dtype=np.float64).reshape(-1, 3))


def _range_jacobian_fast(
    pose: np.ndarray, angles: np.ndarray, cast: tuple, max_gradient: float, eps: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``range_jacobian_reference`` for a float64 ``pose (3,)`` and ``angles (B,)``: the same
    three ``ray_cast_nb`` calls (what ``StaticMap.ranges`` runs), then ``_range_jacobian_nb``."""
    px, py, pth = float(pose[0]), float(pose[1]), float(pose[2])
    range_max, w, h, boxes, circles = cast
    a = pth + angles
    # The nudged poses are ``pose + (eps, 0, 0)`` / ``pose + (0, eps, 0)``: ``+ 0.0`` turns a
    # -0.0 into 0.0, which changes a ray angle only where pth and the angle are both -0.0.
    a_n = a if pth != 0.0 else (pth + 0.0) + angles
    h0 = ray_cast_nb(px, py, a, range_max, w, h, boxes, circles)
    hx = ray_cast_nb(px + eps, py + 0.0, a_n, range_max, w, h, boxes, circles)
    hy = ray_cast_nb(px + 0.0, py + eps, a_n, range_max, w, h, boxes, circles)
    # numpy's cos / sin, not numba's: on AVX-512 numpy's vector kernels round differently.
    jac, ok = _range_jacobian_nb(h0, hx, hy, np.cos(a), np.sin(a), float(eps),
                                 float(max_gradient * max_gradient))
    return h0, jac, ok


@njit(cache=True, error_model="numpy")
def _range_jacobian_nb(h0, hx, hy, cos_a, sin_a, eps, max_gradient2):  # pragma: no cover - compiled
    """The finite differences of ``range_jacobian_reference`` as one loop (same operations
    in the same order), given the cosines and sines of the beams' world angles."""
    n = h0.size
    jac = np.empty((n, 3))
    ok = np.empty(n, dtype=np.bool_)
    for i in range(n):
        c = cos_a[i]
        s = sin_a[i]
        gx = (hx[i] - h0[i]) / eps
        gy = (hy[i] - h0[i]) / eps
        jac[i, 0] = gx
        jac[i, 1] = gy
        jac[i, 2] = h0[i] * (gy * c - gx * s)
        ok[i] = (abs(gx * c + gy * s + 1.0) < 0.05) & (gx * gx + gy * gy < max_gradient2)
    return jac, ok


def _gate_reference(
    z: np.ndarray, h: np.ndarray, jac: np.ndarray, jc: np.ndarray, ok: np.ndarray, lo: float, hi: float,
    r: float, gate: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int, float]:
    """Beams with a usable measurement and prediction, their normalised innovations
    ``|z - h| / sqrt(diag(H C H^T) + r)`` (``jc = H C``), those within ``gate``, the counts
    of both and the median innovation of the usable beams (NaN if none): the plain
    reference of ``_gate_nb``."""
    with np.errstate(invalid="ignore"):
        usable = (z > lo) & (z < hi) & (h > lo) & (h < hi) & ok
        nis = np.abs(z - h) / np.sqrt((jc * jac).sum(axis=1) + r)
        gated = usable & (nis <= gate)
    n_usable = int(np.count_nonzero(usable))
    median = float(np.partition(nis[usable], n_usable // 2)[n_usable // 2]) if n_usable else float("nan")
    return usable, nis, gated, n_usable, int(np.count_nonzero(gated)), median


@njit(cache=True, error_model="numpy")
def _gate_nb(z, h, jac, jc, ok, lo, hi, r, gate):  # pragma: no cover - compiled
    """``_gate_reference`` as one loop (numpy sums the 3 products left to right; the
    median is the same order statistic, NaN last, as ``np.partition`` picks)."""
    n = z.size
    usable = np.empty(n, dtype=np.bool_)
    nis = np.empty(n)
    gated = np.empty(n, dtype=np.bool_)
    n_usable = 0
    n_gated = 0
    for i in range(n):
        u = (z[i] > lo) & (z[i] < hi) & (h[i] > lo) & (h[i] < hi) & ok[i]
        d = abs(z[i] - h[i]) / np.sqrt(jc[i, 0] * jac[i, 0] + jc[i, 1] * jac[i, 1] + jc[i, 2] * jac[i, 2] + r)
        g = u & (d <= gate)
        usable[i] = u
        nis[i] = d
        gated[i] = g
        n_usable += u
        n_gated += g
    median = np.nan
    if n_usable > 0:
        median = np.sort(nis[usable])[n_usable // 2]
    return usable, nis, gated, n_usable, n_gated, median


@njit(cache=True, error_model="numpy")
def _gather_nb(jac, z, h, gated):  # pragma: no cover - compiled
    """``jac[gated]`` and ``z[gated] - h[gated]``."""
    k = 0
    for g in gated:
        k += g
    hj = np.empty((k, 3))
    innov = np.empty(k)
    j = 0
    for i in range(gated.size):
        if gated[i]:
            hj[j, 0] = jac[i, 0]
            hj[j, 1] = jac[i, 1]
            hj[j, 2] = jac[i, 2]
            innov[j] = z[i] - h[i]
            j += 1
    return hj, innov


@njit(cache=True, error_model="numpy")
def _settled_nb(x_new, x, step):  # pragma: no cover - compiled
    """``max(|dx| + |dy|, |dtheta|) < step`` between two iterates, with Python's ``max``
    (the first argument unless the second is larger: NaN as numpy / Python give it)."""
    a = abs(x_new[0] - x[0]) + abs(x_new[1] - x[1])
    b = abs(x_new[2] - x[2])
    return (b if b > a else a) < step


@njit(cache=True, error_model="numpy")
def _finish_nb(x, cov, shrink):  # pragma: no cover - compiled
    """``new_cov = cov - shrink``; if ``x`` and ``new_cov`` are finite, ``(True, x.copy(),
    0.5 * (new_cov + new_cov.T))``, else ``(False, x, cov)``."""
    n = cov.shape[0]
    new_cov = np.empty((n, n))
    finite = True
    for i in range(n):
        for j in range(n):
            new_cov[i, j] = cov[i, j] - shrink[i, j]
            finite &= np.isfinite(new_cov[i, j])
    for v in x:
        finite &= np.isfinite(v)
    if not finite:
        return False, x, cov
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (new_cov[i, j] + new_cov[j, i])
    return True, x.copy(), out


@njit(cache=True)
def _all_finite_nb(a):  # pragma: no cover - compiled
    for v in a.flat:
        if not np.isfinite(v):
            return False
    return True


def _all_finite(a: np.ndarray) -> bool:
    """``np.all(np.isfinite(a))``."""
    if type(a) is np.ndarray and a.dtype == np.float64:
        return bool(_all_finite_nb(a))
    return bool(np.all(np.isfinite(a)))


@njit(cache=True)
def _any_finite_nb(a):  # pragma: no cover - compiled
    for v in a.flat:
        if np.isfinite(v):
            return True
    return False


def _max_index(idx: np.ndarray) -> int:
    """``int(np.max(idx))``."""
    if type(idx) is np.ndarray and idx.size:
        return int(idx.max())
    return int(np.max(idx))


def lidar_correct(
    mean: np.ndarray,
    cov: np.ndarray,
    ranges: np.ndarray,
    angles: np.ndarray,
    static_map: StaticMap,
    noise: EstimatorNoise,
) -> tuple[np.ndarray, np.ndarray, CorrectionInfo]:
    """Correct the predicted state with measured ranges of beams at ``angles``.

    An iterated EKF (Gauss-Newton on the prior plus the gated beams, relinearised and
    re-gated while a step moves the pose more than ``noise.iterate_step``): ranges are
    far from linear in the heading, so a single step from an offset pose stops short.

    Args:
        mean, cov: predicted state ``(6,)`` / ``(6, 6)``.
        ranges: ``(B,)`` measured ranges of the chosen beams (NaN / inf allowed: skipped).
        angles: ``(B,)`` beam angles relative to the heading.
    Returns:
        The corrected mean and covariance and a ``CorrectionInfo``.
    """
    z = np.asarray(ranges, dtype=float)
    # A return at range_max means "nothing hit", and noise was clipped near the limits:
    # keep a margin of 3 sigma from both ends so clipping cannot bias the fit. NaN fails
    # every comparison below, so faulty beams drop out on their own.
    margin = 3.0 * max(noise.lidar_sigma, noise.lidar_floor)
    lo, hi = static_map.range_min + margin, static_map.range_max - margin
    r = noise.lidar_sigma**2 + noise.lidar_floor**2
    pose = mean[:3]
    # The compiled path takes float64 arrays of matching shapes; anything else (which
    # numpy would broadcast or convert) takes the plain path.
    fast = _fast_pose(pose) and _fast_vector(angles) and z.shape == angles.shape
    if fast:
        cast = _cast_args(static_map)
        gate_args = (float(lo), float(hi), float(r), float(noise.gate))
        h, jac, ok = _range_jacobian_fast(pose, angles, cast, noise.max_range_gradient, 1e-3)
        usable, nis, gated, n_usable, n_acc, median_nis = _gate_nb(z, h, jac, jac @ cov[:3, :3], ok,
                                                                   *gate_args)
    else:
        h, jac, ok = range_jacobian_reference(pose, angles, static_map, noise.max_range_gradient)
        usable, nis, gated, n_usable, n_acc, median_nis = _gate_reference(
            z, h, jac, jac @ cov[:3, :3], ok, lo, hi, r, noise.gate)
    # Innovation gate (``nis``): beams much shorter than the map predicts hit something
    # unmapped (a pedestrian, a robot); much longer ones see through a gap the pose cannot
    # explain.
    n_usable, n_acc = int(n_usable), int(n_acc)
    applied = n_acc >= noise.min_beams
    if applied:
        # Information form on the pose block: 3x3 inverses instead of an n x n one. The
        # rest of the state follows the pose through its regression ``L = C Ppp^-1``.
        p_pp = cov[:3, :3]
        info_prior = np.linalg.inv(p_pp)
        regress = cov[:, :3] @ info_prior
        x = mean
        for it in range(noise.max_iterations):
            if fast:
                hj, innov = _gather_nb(jac, z, h, gated)  # jac[gated], z[gated] - h[gated]
            else:
                hj, innov = jac[gated], z[gated] - h[gated]
            post_pp = np.linalg.inv(info_prior + hj.T @ hj / r)
            resid = innov - hj @ (mean[:3] - x[:3])
            x_new = mean + regress @ (post_pp @ (hj.T @ resid) / r)
            if fast:
                settled = _settled_nb(x_new, x, float(noise.iterate_step))
            else:
                moved = np.abs(x_new[:3] - x[:3])
                settled = max(moved[0] + moved[1], moved[2]) < noise.iterate_step
            x = x_new
            if it + 1 == noise.max_iterations or settled:
                break
            # Relinearise at the new iterate and gate again against it: from an offset pose
            # some beams were matched to the wrong surface, and only the iterate shows it.
            if fast:
                h, jac, ok = _range_jacobian_fast(x[:3], angles, cast, noise.max_range_gradient, 1e-3)
                keep = usable & _gate_nb(z, h, jac, jac @ post_pp, ok, *gate_args)[2]
            else:
                h, jac, ok = range_jacobian_reference(x[:3], angles, static_map, noise.max_range_gradient)
                keep = usable & _gate_reference(z, h, jac, jac @ post_pp, ok, lo, hi, r, noise.gate)[2]
            if np.count_nonzero(keep) < noise.min_beams:
                break
            gated = keep
        # ``new_cov = cov - regress (p_pp - post_pp) regress^T``, kept only if finite.
        shrink = regress @ (p_pp - post_pp) @ regress.T
        if fast and type(x) is np.ndarray and x.dtype == np.float64 and type(cov) is np.ndarray \
                and cov.dtype == np.float64 and cov.shape == shrink.shape:
            finite, x_fin, cov_fin = _finish_nb(x, cov, shrink)
        else:
            new_cov = cov - shrink
            finite = np.all(np.isfinite(x)) and np.all(np.isfinite(new_cov))
            x_fin, cov_fin = (x.copy(), 0.5 * (new_cov + new_cov.T)) if finite else (x, cov)
        if finite:
            mean, cov = x_fin, cov_fin
            mean[THETA] = _wrap(float(mean[THETA]))
        else:  # pragma: no cover - a singular update: keep the prediction
            applied = False
    inflated = False
    if n_usable >= noise.min_beams:
        # Too few beams agree with the map, or those that do disagree more than the
        # covariance allows (the median ignores the minority that hit moving obstacles):
        # the filter is overconfident, so widen the pose covariance until the gates open.
        if n_usable == 0:  # only with min_beams <= 0: the median of nothing raises, as it did
            median_nis = float(np.partition(nis[usable], 0)[0])
        lost = n_acc < noise.lost_fraction * n_usable or median_nis > noise.lost_median
        if lost and max(cov[X, X], cov[Y, Y]) < noise.lost_max_sigma**2:
            cov = cov.copy()
            cov[:3, :3] += np.diag(np.square(noise.lost_inflation))
            inflated = True
    return mean, cov, CorrectionInfo(n_usable, int(np.count_nonzero(gated)) if applied else n_acc,
                                     applied, inflated)


def ekf_step(
    mean: np.ndarray,
    cov: np.ndarray,
    odometry: np.ndarray,
    yaw_rate: float,
    scan: np.ndarray | None,
    beam_idx: np.ndarray,
    angles: np.ndarray,
    static_map: StaticMap,
    noise: EstimatorNoise,
    dt: float,
) -> tuple[np.ndarray, np.ndarray, CorrectionInfo]:
    """One full tick: ``ekf_predict`` then ``lidar_correct`` with ``scan[beam_idx]``.

    ``scan`` may be None (no LiDAR). A non-finite prior (which no input can produce)
    would poison every later tick, so it is rejected loudly.
    """
    if not (_all_finite(mean) and _all_finite(cov)):
        raise ValueError("ekf_step: the prior state is not finite")
    mean, cov = ekf_predict(mean, cov, odometry, yaw_rate, noise, dt)
    scan_arr = None if scan is None else np.asarray(scan, dtype=float).reshape(-1)
    if scan_arr is None or scan_arr.size <= _max_index(beam_idx) or not _any_finite_nb(scan_arr):
        # No scan at all: skip the correction; the faulty tick widens the pose noise.
        cov = cov.copy()
        cov[:3, :3] += np.diag(np.asarray(noise.pose_sigma) ** 2 * noise.fault_inflation)
        return mean, cov, CorrectionInfo(0, 0, False, False)
    return lidar_correct(mean, cov, scan_arr[beam_idx], angles, static_map, noise)


def _read(port: InputPort, context: Context, size: int) -> np.ndarray:
    # An unconnected port reads as a missing (NaN) measurement, so the estimator also
    # runs on a subset of the sensors.
    if not port.HasValue(context):
        return np.full(size, np.nan)
    return np.asarray(port.Eval(context), dtype=float)


class RobotStateEstimator(LeafSystem):
    """EKF over ``[x, y, theta, v, w, gyro bias]`` from odometry, IMU and LiDAR + map.

    Direct feedthrough, no added latency: the outputs at tick k are the posterior of
    tick k, computed from the stored posterior of tick k-1 and the inputs of tick k
    (once, in a cache entry); the periodic update stores that posterior.

    Faulty inputs never raise: NaN odometry or yaw rate skips that part of the
    prediction, a NaN beam is dropped, an all-NaN scan skips the correction, and each
    inflates the covariance. An unconnected input reads as missing.

    Input ports:
        odometry: ``[v, w]`` wheel odometry.
        yaw_rate: ``[w]`` gyro.
        scan: ``(beams,)`` LiDAR ranges of the scenario's LiDAR.
    Output ports:
        pose_estimate: ``[x, y, theta]`` (theta wrapped to [-pi, pi)).
        velocity_estimate: ``[v, w]``.
        pose_covariance: the 3×3 pose covariance, row-major (9).
    """

    def __init__(
        self,
        layout: Layout,
        dt: float = 0.05,
        beams_used: int = 36,
        noise: EstimatorNoise | None = None,
    ) -> None:
        super().__init__()
        cfg = layout.scenario
        lidar = cfg.sensors.lidar
        self._dt = float(dt)
        self._noise = noise if noise is not None else EstimatorNoise.from_scenario(cfg)
        self._map = StaticMap.from_layout(layout)
        self._beams = int(lidar.beams)
        self._idx = beam_subset(lidar, beams_used)
        self._angles = beam_angles(lidar)[self._idx]
        mean0, cov0 = initial_posterior(layout.start, self._noise)
        self._xd = self.DeclareDiscreteState(BasicVector(np.concatenate([mean0, cov0.ravel()])))
        self._odometry = self.DeclareVectorInputPort("odometry", 2)
        self._yaw_rate = self.DeclareVectorInputPort("yaw_rate", 1)
        self._scan = self.DeclareVectorInputPort("scan", self._beams)
        self._posterior = self.DeclareCacheEntry(
            "posterior",
            ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(POSTERIOR_SIZE)),
                          calc=self._calc_posterior),
            {self.xd_ticket(), self.all_input_ports_ticket()},
        )
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        deps = {self._posterior.ticket()}
        self.DeclareVectorOutputPort("pose_estimate", 3, self._calc_pose, deps)
        self.DeclareVectorOutputPort("velocity_estimate", 2, self._calc_velocity, deps)
        self.DeclareVectorOutputPort("pose_covariance", 9, self._calc_covariance, deps)

    @property
    def beam_indices(self) -> np.ndarray:
        """Indices of the scan beams the map correction uses."""
        return self._idx.copy()

    @property
    def noise(self) -> EstimatorNoise:
        """The filter's noise model."""
        return self._noise

    def _calc_posterior(self, context: Context, value: AbstractValue) -> None:
        x = context.get_discrete_state(self._xd).get_value()
        mean, cov = x[:STATE_DIM], x[STATE_DIM:].reshape(STATE_DIM, STATE_DIM)
        mean, cov, _ = ekf_step(
            mean, cov, _read(self._odometry, context, 2), float(_read(self._yaw_rate, context, 1)[0]),
            _read(self._scan, context, self._beams), self._idx, self._angles, self._map,
            self._noise, self._dt,
        )
        value.set_value(np.concatenate([mean, cov.ravel()]))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        discrete_state.set_value(self._xd, self._posterior.Eval(context))

    def _calc_pose(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._posterior.Eval(context)[:3])

    def _calc_velocity(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._posterior.Eval(context)[V:W + 1])

    def _calc_covariance(self, context: Context, output: BasicVector) -> None:
        cov = self._posterior.Eval(context)[STATE_DIM:].reshape(STATE_DIM, STATE_DIM)
        output.SetFromVector(cov[:3, :3].ravel())
