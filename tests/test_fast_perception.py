"""The fast loop of the estimator and the tracker: the compiled paths (numba) and the
rewritten plain code give the same float64 bits, shapes and dtypes as the numpy
references, NaN / inf / empty inputs included.

References: ``range_jacobian_reference``, ``_gate_reference``, ``_unit_update_reference``,
``_arc_step_reference``, ``tracker_step_reference``, ``confirmed_tracks_reference`` and
``_finite_rows_reference`` live next to their kernels; ``ekf_predict``, ``lidar_correct``,
``ekf_step`` and ``observations_to_world`` are compared with copies of the code they
replaced, kept below.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from orr_drake.config import load_scenario
from orr_drake.geometry import frame_rotation
from orr_drake.objects import DYNAMIC, STATIC, Observations
from orr_drake.plants.layout import generate_layout
from orr_drake.plants.robot import integrate_arc, wrap_angle
from orr_drake.systems import estimator as est
from orr_drake.systems import tracker as trk
from orr_drake.systems.lidar import beam_angles

DT = 0.05
# The references warn on the faulty inputs fed to them here; the warnings are not compared.
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


# ----------------------------------------------------------------------------- bits


def assert_same(a: object, b: object, path: str = "result") -> None:
    """Equal bits (NaN payloads aside), shapes and dtypes, through tuples and dataclasses."""
    if isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif dataclasses.is_dataclass(a) and not isinstance(a, type):
        assert type(a) is type(b), path
        for f in dataclasses.fields(a):
            assert_same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), path
        assert a.dtype == b.dtype and a.shape == b.shape, (path, a.dtype, b.dtype, a.shape, b.shape)
        if a.dtype.kind == "f":
            nan = np.isnan(a)
            assert np.array_equal(nan, np.isnan(b)), path
            assert np.array_equal(a[~nan].view(np.uint64), b[~nan].view(np.uint64)), path
        else:
            assert np.array_equal(a, b), path
    elif isinstance(a, float):
        assert type(b) is float, path
        assert (math.isnan(a) and math.isnan(b)) or np.float64(a).tobytes() == np.float64(b).tobytes(), \
            (path, a, b)
    else:
        assert type(a) is type(b) and a == b, (path, a, b)


def outcome(fn, *args):
    """``fn(*args)`` on copies of the arrays, or the type of the exception it raised."""
    args = [a.copy() if isinstance(a, np.ndarray) else a for a in args]
    try:
        return fn(*args)
    except Exception as e:  # noqa: BLE001 - the type is the outcome compared
        return type(e)


# ----------------------------------------------------------------------------- old code
# Copies of the code the fast versions replaced (plain rewrites keep no reference).


def old_ekf_predict(mean, cov, odometry, yaw_rate, noise, dt):
    odometry = np.asarray(odometry, dtype=float).reshape(-1)
    odo_ok = odometry.shape == (2,) and bool(np.all(np.abs(odometry) < est.MAX_PLAUSIBLE_RATE))
    gyro_ok = bool(abs(yaw_rate) < est.MAX_PLAUSIBLE_RATE)
    m = est._AUG @ mean
    p = est._AUG @ cov @ est._AUG.T
    p[6, 6] += (noise.accel_max * dt) ** 2
    p[7, 7] += (noise.alpha_max * dt) ** 2
    p[est.B, est.B] += noise.bias_walk**2 * dt
    if odo_ok:
        ov, ow = float(odometry[0]), float(odometry[1])
        demand = abs(ov - mean[est.V]) / dt + abs(ow - mean[est.W]) / dt * noise.track_width / 2
        slip = max(0.0, demand - noise.traction) * dt * 2.0
        est._unit_update_reference(m, p, 6, None, ov, (noise.odometry_rel * ov) ** 2
                                   + noise.odometry_v_floor**2 + slip**2)
        est._unit_update_reference(m, p, 7, None, ow, (noise.odometry_rel * ow) ** 2
                                   + noise.odometry_w_floor**2 + (slip * 2.0 / noise.track_width) ** 2)
    if gyro_ok:
        est._unit_update_reference(m, p, 7, est.B, float(yaw_rate), noise.gyro_sigma**2)
    vm = 0.5 * (m[est.V] + m[6])
    wm = 0.5 * (m[est.W] + m[7])
    ja = est.arc_jacobian(m[est.THETA], vm, wm, dt)
    jac = np.zeros((est.STATE_DIM, 8))
    jac[:3, :3] = ja[:, :3]
    jac[:3, est.V] = jac[:3, 6] = 0.5 * ja[:, 3]
    jac[:3, est.W] = jac[:3, 7] = 0.5 * ja[:, 4]
    jac[est.V, 6] = jac[est.W, 7] = jac[est.B, est.B] = 1.0
    new = np.empty(est.STATE_DIM)
    new[:3] = integrate_arc(m[:3], vm, wm, dt)
    new[est.V], new[est.W], new[est.B] = m[6], m[7], m[est.B]
    p_new = jac @ p @ jac.T
    q = np.square(noise.pose_sigma)
    if not (odo_ok and gyro_ok):
        q = q * noise.fault_inflation
    p_new[0, 0] += q[0]
    p_new[1, 1] += q[1]
    p_new[2, 2] += q[2]
    return new, 0.5 * (p_new + p_new.T)


def old_lidar_correct(mean, cov, ranges, angles, static_map, noise):
    z = np.asarray(ranges, dtype=float)
    margin = 3.0 * max(noise.lidar_sigma, noise.lidar_floor)
    lo, hi = static_map.range_min + margin, static_map.range_max - margin
    r = noise.lidar_sigma**2 + noise.lidar_floor**2
    h, jac, ok = est.range_jacobian_reference(mean[:3], angles, static_map, noise.max_range_gradient)
    with np.errstate(invalid="ignore"):
        usable = (z > lo) & (z < hi) & (h > lo) & (h < hi) & ok
        n_usable = int(np.count_nonzero(usable))
        nis = np.abs(z - h) / np.sqrt(((jac @ cov[:3, :3]) * jac).sum(axis=1) + r)
        gated = usable & (nis <= noise.gate)
    n_acc = int(np.count_nonzero(gated))
    applied = n_acc >= noise.min_beams
    if applied:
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
            h, jac, ok = est.range_jacobian_reference(x[:3], angles, static_map, noise.max_range_gradient)
            with np.errstate(invalid="ignore"):
                fit = np.abs(z - h) / np.sqrt(((jac @ post_pp) * jac).sum(axis=1) + r)
                keep = usable & ok & (h > lo) & (h < hi) & (fit <= noise.gate)
            if np.count_nonzero(keep) < noise.min_beams:
                break
            gated = keep
        new_cov = cov - regress @ (p_pp - post_pp) @ regress.T
        if np.all(np.isfinite(x)) and np.all(np.isfinite(new_cov)):
            mean, cov = x.copy(), 0.5 * (new_cov + new_cov.T)
            mean[est.THETA] = float(wrap_angle(mean[est.THETA]))
        else:
            applied = False
    inflated = False
    if n_usable >= noise.min_beams:
        median_nis = float(np.partition(nis[usable], n_usable // 2)[n_usable // 2])
        lost = n_acc < noise.lost_fraction * n_usable or median_nis > noise.lost_median
        if lost and max(cov[0, 0], cov[1, 1]) < noise.lost_max_sigma**2:
            cov = cov.copy()
            cov[:3, :3] += np.diag(np.square(noise.lost_inflation))
            inflated = True
    return mean, cov, est.CorrectionInfo(n_usable, int(np.count_nonzero(gated)) if applied else n_acc,
                                         applied, inflated)


def old_ekf_step(mean, cov, odometry, yaw_rate, scan, beam_idx, angles, static_map, noise, dt):
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(cov))):
        raise ValueError("ekf_step: the prior state is not finite")
    mean, cov = old_ekf_predict(mean, cov, odometry, yaw_rate, noise, dt)
    scan_arr = None if scan is None else np.asarray(scan, dtype=float).reshape(-1)
    if scan_arr is None or scan_arr.size <= int(np.max(beam_idx)) or not np.any(np.isfinite(scan_arr)):
        cov = cov.copy()
        cov[:3, :3] += np.diag(np.asarray(noise.pose_sigma) ** 2 * noise.fault_inflation)
        return mean, cov, est.CorrectionInfo(0, 0, False, False)
    return old_lidar_correct(mean, cov, scan_arr[beam_idx], angles, static_map, noise)


def old_observations_to_world(obs, pose):
    pose = np.asarray(pose, dtype=float).reshape(-1)
    if len(obs) == 0 or pose.size != 3 or not np.isfinite(pose).all():
        return Observations.empty()
    ok = trk._finite_rows_reference(obs)
    if not ok.all():
        obs = trk._rows(obs, ok)
    rot_t = frame_rotation(pose[2])
    return dataclasses.replace(obs, positions=pose[:2] + obs.positions @ rot_t,
                               velocities=obs.velocities @ rot_t)


# ----------------------------------------------------------------------------- estimator inputs


@pytest.fixture(scope="module")
def world():
    cfg = load_scenario("indoor_dynamic")
    layout = generate_layout(cfg, 3)
    lidar = cfg.sensors.lidar
    idx = est.beam_subset(lidar, 36)
    return (est.StaticMap.from_layout(layout), est.EstimatorNoise.from_scenario(cfg), idx,
            beam_angles(lidar)[idx], beam_angles(lidar), np.asarray(layout.start, dtype=float))


def random_cov(rng: np.random.Generator, pose_sigma: float) -> np.ndarray:
    a = rng.normal(size=(6, 6)) * np.array([pose_sigma, pose_sigma, pose_sigma, 0.05, 0.05, 1e-3])
    return a @ a.T + np.diag([pose_sigma**2, pose_sigma**2, pose_sigma**2, 1e-4, 1e-4, 1e-6])


def random_pose(rng: np.random.Generator, smap: est.StaticMap) -> np.ndarray:
    w, h = smap.room
    return np.array([rng.uniform(0.3, w - 0.3), rng.uniform(0.3, h - 0.3), rng.uniform(-np.pi, np.pi)])


def measured(rng: np.random.Generator, smap: est.StaticMap, truth: np.ndarray,
             angles: np.ndarray) -> np.ndarray:
    z = smap.ranges(truth, angles) + rng.normal(0.0, 0.02, len(angles))
    short = rng.random(len(angles)) < 0.15  # moving obstacles in front of the map
    z[short] *= rng.uniform(0.2, 0.9, short.sum())
    z[rng.random(len(angles)) < 0.05] = np.nan
    z[rng.random(len(angles)) < 0.02] = np.inf
    return np.clip(z, smap.range_min, smap.range_max)


# ----------------------------------------------------------------------------- estimator


def test_wrap_matches_wrap_angle() -> None:
    rng = np.random.default_rng(0)
    below = np.nextafter(-np.pi, -np.inf)
    values = [0.0, -0.0, np.pi, -np.pi, below, np.nextafter(np.pi, 0.0), 3 * np.pi, -3 * np.pi, 1e300, -1e300,
              np.nan, np.inf, -np.inf, *rng.uniform(-20.0, 20.0, 2000)]
    for v in values:
        assert_same(est._wrap(float(v)), float(wrap_angle(np.float64(v))))


def test_range_jacobian_matches_reference(world) -> None:
    smap, _, _, angles, all_angles, _ = world
    rng = np.random.default_rng(1)
    poses = [random_pose(rng, smap) for _ in range(200)]
    poses += [np.array([1.0, 1.0, -0.0]), np.array([1.0, -0.0, 0.0]), np.array([-1.0, 2.0, 0.5]),
              np.array([np.nan, 1.0, 0.0]), np.array([1.0, 1.0, np.inf])]
    for k, pose in enumerate(poses):
        a = all_angles if k % 10 == 0 else angles
        a = np.where(a == 0.0, -0.0, a) if k % 3 == 0 else a  # signed zeros in the beam angles
        assert_same(est.range_jacobian(pose, a, smap), est.range_jacobian_reference(pose, a, smap))
    open_map = est.StaticMap(None, smap.boxes, smap.circles, smap.range_min, smap.range_max)
    empty_map = est.StaticMap((4.0, 3.0), np.zeros((0, 4)), np.zeros((0, 3)), 0.1, 8.0)
    for m in (open_map, empty_map):
        for pose in poses[:20]:
            assert_same(est.range_jacobian(pose, angles, m, 2.0, 1e-2),
                        est.range_jacobian_reference(pose, angles, m, 2.0, 1e-2))
    # Other dtypes take the reference.
    assert_same(est.range_jacobian(poses[0].astype(np.float32), angles, smap),
                est.range_jacobian_reference(poses[0].astype(np.float32), angles, smap))
    assert_same(est.range_jacobian(poses[0], list(angles), smap),
                est.range_jacobian_reference(poses[0], np.asarray(angles), smap))


def test_gate_kernel_matches_reference() -> None:
    rng = np.random.default_rng(2)
    for n in (0, 1, 5, 36, 360):
        for _ in range(40):
            z = rng.uniform(0.0, 10.0, n)
            h = z + rng.normal(0.0, 0.05, n) * rng.choice([1.0, 10.0], n)
            z[rng.random(n) < 0.1] = np.nan
            z[rng.random(n) < 0.05] = np.inf
            h[rng.random(n) < 0.05] = 10.0
            jac = rng.normal(size=(n, 3))
            c = random_cov(rng, 0.05)[:3, :3]
            if rng.random() < 0.1:
                c[rng.integers(3), rng.integers(3)] = np.nan
            if rng.random() < 0.1:
                c = -c  # negative variances: NaN innovations
            ok = rng.random(n) < 0.9
            args = (z, h, jac, jac @ c, ok, 0.2, 9.8, 5e-4, 3.0)
            assert_same(est._gate_nb(*args), est._gate_reference(*args))
            gated = args[4] & (rng.random(n) < 0.7)
            assert_same(est._gather_nb(jac, z, h, gated), (jac[gated], z[gated] - h[gated]))
    for _ in range(2000):  # the stopping test of the iterations, NaN included
        x, x_new = rng.normal(size=6) * 0.01, rng.normal(size=6) * 0.01
        x_new[rng.random(6) < 0.05] = np.nan
        moved = np.abs(x_new[:3] - x[:3])
        assert est._settled_nb(x_new, x, 0.005) == (max(moved[0] + moved[1], moved[2]) < 0.005)


def test_unit_update_and_arc_step_match_references() -> None:
    rng = np.random.default_rng(3)
    for _ in range(500):
        m = rng.normal(size=8)
        a = rng.normal(size=(8, 8))
        p = a @ a.T
        i, j = int(rng.integers(8)), [None, int(rng.integers(8))][int(rng.integers(2))]
        z, r = float(rng.normal()), float(rng.choice([0.0, 1e-6, 0.1]))
        m1, p1, m2, p2 = m.copy(), p.copy(), m.copy(), p.copy()
        est._unit_update_reference(m1, p1, i, j, z, r)
        est._unit_update_nb(m2, p2, i, -1 if j is None else j, z, r)
        assert_same((m1, p1), (m2, p2))
        m = rng.normal(size=8) * np.array([5, 5, 4, 1, 2, 0.01, 1, 2])
        if rng.random() < 0.1:
            m[est.W] = -m[7]  # a zero mean turn rate: the straight-line branch
        dt = float(rng.choice([DT, 0.1, 1e-3]))
        jac, new = np.zeros((6, 8)), np.empty(6)
        mid = m[est.THETA] + 0.5 * (0.5 * (m[est.W] + m[7])) * dt
        assert est._arc_step_nb(m, dt, float(np.cos(mid)), float(np.sin(mid)), jac, new)
        new[est.THETA] = est._wrap(float(new[est.THETA]))
        assert_same((jac, new), est._arc_step_reference(m, dt))
    for bad in (np.inf, np.nan):  # non-finite: the kernel declines, the caller runs the reference
        m = np.zeros(8)
        m[est.THETA] = bad
        assert not est._arc_step_nb(m, DT, np.nan, np.nan, np.zeros((6, 8)), np.empty(6))


def test_ekf_predict_matches_old_code(world) -> None:
    _, noise, _, _, _, start = world
    rng = np.random.default_rng(4)
    noises = [noise, dataclasses.replace(noise, pose_sigma=(1e-3, 2e-3, 0.0)), est.EstimatorNoise()]
    for k in range(600):
        mean = np.concatenate([start, rng.normal(size=3) * [0.8, 1.0, 0.01]])
        cov = random_cov(rng, float(rng.choice([1e-3, 0.05])))
        odo = mean[3:5] + rng.normal(0.0, 0.3, 2)
        yaw = float(mean[4] + rng.normal(0.0, 0.01))
        if k % 7 == 0:
            odo = np.array([np.nan, odo[1]])
        if k % 11 == 0:
            yaw = float("nan")
        if k % 13 == 0:
            odo = np.array([150.0, 0.0])
        if k % 17 == 0:
            odo = np.zeros(3)
        args = (mean, cov, odo, yaw, noises[k % 3], DT)
        assert_same(outcome(est.ekf_predict, *args), outcome(old_ekf_predict, *args))
    for theta in (np.inf, np.nan):  # a non-finite prior: the same result or the same exception
        mean = np.array([1.0, 1.0, theta, 0.1, 0.1, 0.0])
        args = (mean, np.eye(6) * 1e-3, np.array([0.1, 0.1]), 0.1, noise, DT)
        assert_same(outcome(est.ekf_predict, *args), outcome(old_ekf_predict, *args))


def test_lidar_correct_and_ekf_step_match_old_code(world, monkeypatch) -> None:
    smap, noise, idx, angles, all_angles, _ = world
    casts, seen_calls, jac_fast, correct = [], [], est._range_jacobian_fast, est.lidar_correct
    monkeypatch.setattr(est, "_range_jacobian_fast", lambda *a: casts.append(1) or jac_fast(*a))
    monkeypatch.setattr(est, "lidar_correct", lambda *a: seen_calls.append(1) or correct(*a))
    rng = np.random.default_rng(5)
    seen = set()
    for k in range(300):
        truth = random_pose(rng, smap)
        offset = rng.normal(size=3) * float(rng.choice([0.005, 0.05, 0.3]))
        mean = np.concatenate([truth + offset, rng.normal(size=3) * [0.5, 0.5, 0.01]])
        mean[2] = float(wrap_angle(mean[2]))
        cov = random_cov(rng, float(rng.choice([0.01, 0.05, 0.3])))
        z = measured(rng, smap, truth, angles)
        if k % 19 == 0:
            z[:] = np.nan
        args = (mean, cov, z, angles, smap, noise)
        got = outcome(est.lidar_correct, *args)
        assert_same(got, outcome(old_lidar_correct, *args))
        if not isinstance(got, type):
            seen.add((got[2].applied, got[2].inflated))
        scan = measured(rng, smap, truth, all_angles)
        if k % 23 == 0:
            scan[:] = np.nan
        odo = mean[3:5] + rng.normal(0, 0.1, 2)
        step = (mean, cov, odo, float(mean[4]), scan, idx, angles, smap, noise, DT)
        assert_same(outcome(est.ekf_step, *step), outcome(old_ekf_step, *step))
    # Corrected, corrected and inflated, and skipped ticks; relinearised iterations.
    assert {(True, False), (True, True), (False, False)} <= seen
    assert len(casts) > 1.2 * len(seen_calls)
    # No scan, a short scan, a non-finite prior, a non-float prior.
    mean = np.concatenate([random_pose(rng, smap), np.zeros(3)])
    cov = random_cov(rng, 0.05)
    for scan, m in ((None, mean), (np.ones(10), mean), (np.ones(360), np.full(6, np.nan)),
                    (np.ones(360), mean.astype(np.float32))):
        step = (m, cov, np.zeros(2), 0.0, scan, idx, angles, smap, noise, DT)
        assert_same(outcome(est.ekf_step, *step), outcome(old_ekf_step, *step))
    # Other dtypes and shapes of the ranges take the plain path.
    z = measured(rng, smap, random_pose(rng, smap), angles)
    for ranges in (list(z), z.astype(np.float32), z[:1]):
        args = (mean, cov, ranges, angles, smap, noise)
        assert_same(outcome(est.lidar_correct, *args), outcome(old_lidar_correct, *args))


# ----------------------------------------------------------------------------- tracker inputs


def make_obs(rng: np.random.Generator, positions: np.ndarray, velocities: np.ndarray,
             types: np.ndarray, truth: np.ndarray) -> Observations:
    n = len(positions)
    return Observations(
        types=types.astype(np.int64), kinds=rng.integers(0, 4, n).astype(np.int64),
        positions=positions + rng.normal(0.0, 0.03, (n, 2)),
        velocities=velocities + rng.normal(0.0, 0.1, (n, 2)),
        sizes=rng.uniform(0.2, 0.6, (n, 2)), confidences=rng.uniform(0.3, 1.0, n),
        position_sigmas=rng.uniform(0.0, 0.1, n), lidar_refined=rng.random(n) < 0.5,
        truth_ids=truth.astype(np.int64),
    )


def scene(seed: int, ticks: int = 120):
    """World-frame observations of a crowd crossing among furniture, with misses, clutter,
    near-duplicates (Hungarian conflicts) and faulty rows."""
    rng = np.random.default_rng(seed)
    n_dyn, n_sta = 8, 5
    pos = np.concatenate([rng.uniform(0, 6, (n_dyn, 2)), rng.uniform(0, 6, (n_sta, 2))])
    vel = np.concatenate([rng.normal(0, 0.8, (n_dyn, 2)), np.zeros((n_sta, 2))])
    types = np.array([DYNAMIC] * n_dyn + [STATIC] * n_sta)
    frames = []
    for _ in range(ticks):
        pos = pos + vel * DT
        turn = rng.random(n_dyn) < 0.05
        vel[:n_dyn][turn] = rng.normal(0, 1.0, (turn.sum(), 2))
        seen = rng.random(len(pos)) < 0.8
        p, v, ty, tr = pos[seen], vel[seen], types[seen], np.flatnonzero(seen)
        if rng.random() < 0.3:  # clutter, and a near-duplicate of a real object
            extra = rng.uniform(0, 6, (2, 2))
            if len(p):
                extra[1] = p[0] + 0.05
            p, v = np.concatenate([p, extra]), np.concatenate([v, np.zeros((2, 2))])
            ty, tr = np.concatenate([ty, [DYNAMIC, DYNAMIC]]), np.concatenate([tr, [-1, -1]])
        obs = make_obs(rng, p, v, ty, tr)
        if len(obs) and rng.random() < 0.1:
            bad = dataclasses.replace(obs, positions=obs.positions.copy(),
                                      position_sigmas=obs.position_sigmas.copy())
            bad.positions[0, 0] = rng.choice([np.nan, np.inf, 1e308])
            bad.position_sigmas[-1] = rng.choice([-0.1, -0.0, 0.0])
            obs = bad
        frames.append(obs)
    return frames


PARAMS = [
    trk.TrackerParams(),
    trk.TrackerParams(coast_accel_decay_s=0.0, confirm_hits=1, min_position_sigma=0.0),
    trk.TrackerParams(confirm_hits=3, confirm_window=5, max_unseen_dynamic_s=0.2, max_position_sigma=0.3),
]


# ----------------------------------------------------------------------------- tracker


@pytest.mark.parametrize(("params", "seed"), list(zip(PARAMS, (10, 11, 12), strict=True)),
                         ids=["default", "no_decay", "strict"])
def test_tracker_step_matches_reference(params: trk.TrackerParams, seed: int, monkeypatch) -> None:
    hungarian = []
    lsa = trk.linear_sum_assignment
    monkeypatch.setattr(trk, "linear_sum_assignment", lambda cost: hungarian.append(1) or lsa(cost))
    state, ref_state = trk.TrackState.empty(), trk.TrackState.empty()
    tick = 0
    for k, obs in enumerate(scene(seed)):
        tick += 2 if k % 9 == 8 else 1  # a skipped tick now and then
        stats, ref_stats = trk.StepStats(), trk.StepStats()
        state = trk.tracker_step(state, obs, tick, DT, params, stats)
        ref_state = trk.tracker_step_reference(ref_state, obs, tick, DT, params, ref_stats)
        assert_same(state, ref_state)
        assert stats == ref_stats
        assert trk.tracker_step(state, obs, tick, DT, params) is state  # the same tick twice
        assert_same(trk.confirmed_tracks(state, DT, params),
                    trk.confirmed_tracks_reference(state, DT, params))
    assert len(state) > 5 and hungarian  # conflicts went through the assignment too


def test_tracker_step_other_dtypes_take_the_reference() -> None:
    frames = scene(3, ticks=20)
    state = trk.TrackState.empty()
    for k, obs in enumerate(frames[:10]):
        state = trk.tracker_step(state, obs, k, DT)
    odd = dataclasses.replace(frames[10], types=frames[10].types.astype(np.int32))
    assert_same(trk.tracker_step(state, odd, 10, DT), trk.tracker_step_reference(state, odd, 10, DT))
    odd_state = dataclasses.replace(state, x=state.x.astype(np.float32))
    assert_same(trk.tracker_step(odd_state, frames[10], 10, DT),
                trk.tracker_step_reference(odd_state, frames[10], 10, DT))


def test_dense_pairs_kernel_matches_numpy() -> None:
    rng = np.random.default_rng(6)
    for _ in range(300):
        T, M = int(rng.integers(1, 12)), int(rng.integers(1, 8))
        x = rng.uniform(0, 3, (T, 6))
        P = np.abs(rng.normal(0, 0.05, (T, 3, 3)))
        z = rng.uniform(0, 3, (M, 4))
        r = np.abs(rng.normal(0, 0.01, (M, 2)))
        if rng.random() < 0.1:
            x[0, 0] = np.nan
        tt, ot = rng.integers(0, 2, T), rng.integers(0, 2, M)
        cand = (tt[:, None] == ot[None, :]) & trk.position_gate(x, P, z[:, :2], r[:, 0], trk.GATE_CHI2_2DOF)
        ti, oj = np.nonzero(cand)
        lone = (np.bincount(ti, minlength=T)[ti] == 1) & (np.bincount(oj, minlength=M)[oj] == 1)
        assert_same(trk._dense_pairs_nb(x, P, tt, z, r, ot, trk.GATE_CHI2_2DOF), (ti, oj, lone))


def test_finite_rows_and_observations_to_world_match_old_code() -> None:
    rng = np.random.default_rng(7)
    for k in range(300):
        n = int(rng.integers(0, 8))
        obs = make_obs(rng, rng.uniform(-5, 5, (n, 2)), rng.normal(0, 1, (n, 2)),
                       rng.choice([DYNAMIC, STATIC], n), np.arange(n))
        for name in ("positions", "velocities", "sizes", "position_sigmas", "confidences"):
            a = getattr(obs, name)
            hit = rng.random(a.shape) < 0.05
            a[hit] = rng.choice([np.nan, np.inf, -np.inf, 1e308, -1e308, -0.0, -1.0], hit.sum())
        assert_same(trk._finite_rows(obs), trk._finite_rows_reference(obs))
        pose = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-4, 4)])
        if k % 17 == 0:
            pose[k % 3] = np.nan
        for p in (pose, list(pose), pose[:2]):
            assert_same(trk.observations_to_world(obs, p), old_observations_to_world(obs, p))


def test_confirmed_tracks_edge_values() -> None:
    state = trk.TrackState.empty()
    for k, obs in enumerate(scene(8, ticks=30)):
        state = trk.tracker_step(state, obs, k, DT)
    n = len(state)
    conf = np.linspace(-0.5, 1.5, n)
    conf[:4] = [np.nan, -0.0, 0.0, -np.nan]
    confirmed = np.arange(n) % 3 != 0
    tick_state = dataclasses.replace(state, confidences=conf, confirmed=confirmed, tick=state.tick + 30)
    params = trk.TrackerParams(max_unseen_static_s=0.0, max_unseen_dynamic_s=1.0)
    for s in (state, tick_state, trk.TrackState.empty()):
        for p in (trk.TrackerParams(), params):
            assert_same(trk.confirmed_tracks(s, DT, p), trk.confirmed_tracks_reference(s, DT, p))


def test_tracker_system_reuses_the_tracks_of_a_stored_state() -> None:
    frames = scene(9, ticks=6)
    tracker = trk.KalmanTracker(DT)
    ctx = tracker.CreateDefaultContext()
    scratch = ctx.Clone()
    tracker.GetInputPort("pose_estimate").FixValue(ctx, np.array([0.5, -0.2, 0.3]))
    tracks_port = tracker.GetOutputPort("tracks")
    for k, obs in enumerate(frames):
        tracker.GetInputPort("observations").FixValue(ctx, AbstractValue.Make(obs))
        ctx.SetTime(k * DT)
        before = tracks_port.Eval(ctx)
        tracker.CalcForcedUnrestrictedUpdate(ctx, scratch.get_mutable_state())
        ctx.SetAbstractState(0, scratch.get_abstract_state(0).get_value())
        after = tracks_port.Eval(ctx)
        stored = tracker.track_state(ctx)
        assert after is before  # the stored state is the one the output came from
        assert_same(after, trk.confirmed_tracks_reference(stored, DT, tracker.params))
    assert len(after) > 0
