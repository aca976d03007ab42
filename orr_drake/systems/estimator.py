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

All of that is plain numpy in ``ekf_predict`` / ``lidar_correct`` / ``ekf_step``;
``RobotStateEstimator`` is the thin Drake wrapper.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import (
    BasicVector,
    Context,
    DiscreteValues,
    InputPort,
    LeafSystem,
    ValueProducer,
)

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


def _unit_update(mean: np.ndarray, cov: np.ndarray, i: int, j: int | None, z: float, r: float) -> None:
    """In-place Kalman update with a scalar measurement ``z = x[i] (+ x[j]) + N(0, r)``.

    Sequential scalar updates are exact for independent measurements and avoid the
    matrix inverse (these are the velocity measurements of the prediction).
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
    odo_ok = odometry.shape == (2,) and bool(np.all(np.abs(odometry) < MAX_PLAUSIBLE_RATE))
    gyro_ok = bool(abs(yaw_rate) < MAX_PLAUSIBLE_RATE)
    # Augmented state [x, y, theta, v_prev, w_prev, b, v_new, w_new].
    m = _AUG @ mean
    p = _AUG @ cov @ _AUG.T
    # The new velocity is the old one plus an acceleration the ground can carry.
    p[6, 6] += (noise.accel_max * dt) ** 2
    p[7, 7] += (noise.alpha_max * dt) ** 2
    p[B, B] += noise.bias_walk**2 * dt
    if odo_ok:
        ov, ow = float(odometry[0]), float(odometry[1])
        # Wheels spin ahead of the body when the demanded acceleration exceeds traction;
        # the excess over a tick bounds the slip the encoders see (doubled: the gap
        # takes a tick or two to close).
        demand = abs(ov - mean[V]) / dt + abs(ow - mean[W]) / dt * noise.track_width / 2
        slip = max(0.0, demand - noise.traction) * dt * 2.0
        _unit_update(m, p, 6, None, ov, (noise.odometry_rel * ov) ** 2 + noise.odometry_v_floor**2 + slip**2)
        _unit_update(m, p, 7, None, ow, (noise.odometry_rel * ow) ** 2 + noise.odometry_w_floor**2
                     + (slip * 2.0 / noise.track_width) ** 2)
    if gyro_ok:
        # The gyro reads w + b: against the odometry this is what makes b observable.
        _unit_update(m, p, 7, B, float(yaw_rate), noise.gyro_sigma**2)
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
    p_new = jac @ p @ jac.T
    q = np.square(noise.pose_sigma)
    if not (odo_ok and gyro_ok):
        q = q * noise.fault_inflation
    p_new[X, X] += q[0]
    p_new[Y, Y] += q[1]
    p_new[THETA, THETA] += q[2]
    return new, 0.5 * (p_new + p_new.T)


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
    h, jac, ok = range_jacobian(mean[:3], angles, static_map, noise.max_range_gradient)
    with np.errstate(invalid="ignore"):
        usable = (z > lo) & (z < hi) & (h > lo) & (h < hi) & ok
        n_usable = int(np.count_nonzero(usable))
        # Innovation gate: beams much shorter than the map predicts hit something unmapped
        # (a pedestrian, a robot); much longer ones see through a gap the pose cannot explain.
        nis = np.abs(z - h) / np.sqrt(((jac @ cov[:3, :3]) * jac).sum(axis=1) + r)
        gated = usable & (nis <= noise.gate)
    n_acc = int(np.count_nonzero(gated))
    applied = n_acc >= noise.min_beams
    if applied:
        # Information form on the pose block: 3x3 inverses instead of an n x n one. The
        # rest of the state follows the pose through its regression ``L = C Ppp^-1``.
        p_pp = cov[:3, :3]
        info_prior = np.linalg.inv(p_pp)
        regress = cov[:, :3] @ info_prior
        x = mean
        for it in range(noise.max_iterations):
            hj = jac[gated]
            post_pp = np.linalg.inv(info_prior + hj.T @ hj / r)
            resid = z[gated] - h[gated] - hj @ (mean[:3] - x[:3])
            x_new = mean + regress @ (post_pp @ (hj.T @ resid) / r)
            moved = np.abs(x_new[:3] - x[:3])
            x = x_new
            if it + 1 == noise.max_iterations or max(moved[0] + moved[1], moved[2]) < noise.iterate_step:
                break
            # Relinearise at the new iterate and gate again against it: from an offset pose
            # some beams were matched to the wrong surface, and only the iterate shows it.
            h, jac, ok = range_jacobian(x[:3], angles, static_map, noise.max_range_gradient)
            with np.errstate(invalid="ignore"):
                fit = np.abs(z - h) / np.sqrt(((jac @ post_pp) * jac).sum(axis=1) + r)
                keep = usable & ok & (h > lo) & (h < hi) & (fit <= noise.gate)
            if np.count_nonzero(keep) < noise.min_beams:
                break
            gated = keep
        new_cov = cov - regress @ (p_pp - post_pp) @ regress.T
        if np.all(np.isfinite(x)) and np.all(np.isfinite(new_cov)):
            mean, cov = x.copy(), 0.5 * (new_cov + new_cov.T)
            mean[THETA] = float(wrap_angle(mean[THETA]))
        else:  # pragma: no cover - a singular update: keep the prediction
            applied = False
    inflated = False
    if n_usable >= noise.min_beams:
        # Too few beams agree with the map, or those that do disagree more than the
        # covariance allows (the median ignores the minority that hit moving obstacles):
        # the filter is overconfident, so widen the pose covariance until the gates open.
        median_nis = float(np.partition(nis[usable], n_usable // 2)[n_usable // 2])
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
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise ValueError("ekf_step: the prior state is not finite")
    mean, cov = ekf_predict(mean, cov, odometry, yaw_rate, noise, dt)
    scan_arr = None if scan is None else np.asarray(scan, dtype=float).reshape(-1)
    if scan_arr is None or scan_arr.size <= int(np.max(beam_idx)) or not np.any(np.isfinite(scan_arr)):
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
