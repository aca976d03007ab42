"""SensorFusion / fuse: range refinement by LiDAR (paper section 2.3), gating, confidence
weighting, bad input, and the LeafSystem's ports."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orr_drake.config import DetectorConfig, LidarConfig
from orr_drake.objects import CIRCLE, DYNAMIC, STATIC, Detections, ObjectSet, Observations, kind_code
from orr_drake.seeding import episode_rng
from orr_drake.systems.detector import detect
from orr_drake.systems.fusion import SensorFusion, camera_sigma, fuse, surface_offset
from orr_drake.systems.lidar import beam_angles, simulate_scan

LIDAR = LidarConfig()  # 360 beams over 360°, σ 0.02 m, 10 m
DET = DetectorConfig()  # σ_p 0.05 m growing with range, 87° field of view
ANGLES = beam_angles(LIDAR)


def dets(positions, sizes=0.3, conf=0.9, types=DYNAMIC, truth=None) -> Detections:
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(positions)
    sizes = np.asarray(sizes, dtype=float)
    sizes = np.broadcast_to(sizes if sizes.ndim == 2 else sizes[..., None], (n, 2)).copy()
    return Detections(
        types=np.broadcast_to(np.asarray(types), (n,)).astype(int).copy(),
        kinds=np.full(n, kind_code("pedestrian")),
        positions=positions,
        velocities=np.zeros((n, 2)),
        sizes=sizes,
        confidences=np.broadcast_to(np.asarray(conf, dtype=float), (n,)).copy(),
        truth_ids=np.arange(n) if truth is None else np.asarray(truth),
    )


def scan_of(circles, cfg: LidarConfig = LIDAR, rng=None) -> np.ndarray:
    """Scan from the origin, heading 0, of circles ``[x, y, r]`` (no walls)."""
    circles = np.asarray(circles, float).reshape(-1, 3)
    return simulate_scan(np.zeros(3), cfg, None, np.zeros((0, 4)), circles, rng)


# ------------------------------------------------------------------ hand-computed cases


def test_exact_lidar_fixes_the_range_and_keeps_the_bearing():
    # Pedestrian (r 0.3) straight ahead at 3 m; the camera says 3.2 m at bearing 0.
    lidar = LidarConfig(sigma=0.0)
    obs = fuse(dets([[3.2, 0.0]]), scan_of([[3.0, 0.0, 0.3]], lidar), ANGLES, lidar, DET)
    assert obs.lidar_refined.tolist() == [True]
    # σ_lidar is floored at 1e-6 m, so the camera's weight is negligible: range 2.7 + 0.3.
    np.testing.assert_allclose(obs.positions, [[3.0, 0.0]], atol=1e-6)
    sig_cam = DET.position_sigma * (1 + 3.2 / DET.range_max) / 0.9
    # Along the line of sight ~0, across it the camera's σ: RMS of the two.
    np.testing.assert_allclose(obs.position_sigmas, [sig_cam / np.sqrt(2)], rtol=1e-6)


def test_inverse_variance_weights_follow_confidence():
    # Every beam reads 2.7 m (a wall-like ring): the window's surface is exactly 2.7 m.
    scan = np.full(LIDAR.beams, 2.7)
    for conf in (1.0, 0.5):
        obs = fuse(dets([[0.0, 3.1]], conf=conf), scan, ANGLES, LIDAR, DET)
        r_cam, r_lid = 3.1, 3.0
        s_cam = camera_sigma(np.array([r_cam]), np.array([conf]), DET)[0]
        w_c, w_l = 1 / s_cam**2, 1 / LIDAR.sigma**2
        expected = (w_c * r_cam + w_l * r_lid) / (w_c + w_l)
        assert obs.lidar_refined[0]
        np.testing.assert_allclose(obs.positions[0], [0.0, expected], atol=1e-12)
        s_r = 1 / np.sqrt(w_c + w_l)
        np.testing.assert_allclose(obs.position_sigmas[0], np.sqrt((s_r**2 + s_cam**2) / 2))
    # Lower confidence -> the LiDAR dominates more (its weight share grows).
    hi = fuse(dets([[0.0, 3.1]], conf=1.0), scan, ANGLES, LIDAR, DET).positions[0, 1]
    lo = fuse(dets([[0.0, 3.1]], conf=0.5), scan, ANGLES, LIDAR, DET).positions[0, 1]
    assert abs(lo - 3.0) < abs(hi - 3.0)


def test_surface_offset_circle_exact_box_interval():
    off, sig = surface_offset(np.array([[0.3, 0.3], [0.3, 0.4]]))
    assert off[0] == 0.3 and sig[0] == 0.0
    assert 0.3 < off[1] < 0.5 and sig[1] == pytest.approx((0.5 - 0.3) / np.sqrt(12))


def test_gate_rejects_an_occluder_in_front():
    # The camera sees a pedestrian at 4 m; something unseen stands at 1.5 m in the line of
    # sight, so the closest return (1.2 m) is inconsistent: keep the camera's range.
    scan = scan_of([[4.0, 0.0, 0.3], [1.5, 0.0, 0.3]])
    d = dets([[4.05, 0.0]])
    obs = fuse(d, scan, ANGLES, LIDAR, DET)
    assert not obs.lidar_refined[0]
    np.testing.assert_array_equal(obs.positions, d.positions)
    assert obs.position_sigmas[0] == pytest.approx(camera_sigma(np.array([4.05]), np.array([0.9]), DET)[0])


def test_no_return_no_refinement():
    # Beyond the LiDAR's range every beam reads range_max: nothing to fuse.
    obs = fuse(dets([[12.0, 0.0]]), np.full(LIDAR.beams, LIDAR.range_max), ANGLES, LIDAR, DET)
    assert not obs.lidar_refined[0]
    np.testing.assert_array_equal(obs.positions, [[12.0, 0.0]])


def test_window_wraps_across_minus_pi():
    # Object behind the robot at bearing ~ +/-pi: its window spans both ends of the scan.
    lidar = LidarConfig(sigma=0.0)
    for y in (0.02, -0.02):
        obs = fuse(dets([[-3.2, y]]), scan_of([[-3.0, 0.0, 0.3]], lidar), ANGLES, lidar, DET)
        assert obs.lidar_refined[0]
        assert np.hypot(*obs.positions[0]) == pytest.approx(3.0, abs=2e-3)


def test_partial_field_of_view_lidar():
    lidar = LidarConfig(fov_deg=180.0, beams=181, sigma=0.0)
    angles = beam_angles(lidar)
    circles = [[3.0, 0.0, 0.3], [-3.0, 0.0, 0.3]]
    obs = fuse(dets([[3.2, 0.0], [-3.2, 0.0]]), scan_of(circles, lidar), angles, lidar, DET)
    assert obs.lidar_refined.tolist() == [True, False]  # the one behind has no beam


# ------------------------------------------------------------------ bad input


def test_empty_and_nan_inputs():
    assert len(fuse(Detections.empty(), scan_of([]), ANGLES, LIDAR, DET)) == 0
    d = dets([[3.2, 0.0], [np.nan, 1.0], [2.0, 2.0], [4.0, 0.5]], conf=[0.9, 0.9, 0.0, np.inf],
             truth=[5, 6, 7, 8])
    obs = fuse(d, scan_of([[3.0, 0.0, 0.3]]), ANGLES, LIDAR, DET)
    assert obs.truth_ids.tolist() == [5]  # NaN position, zero and infinite confidence dropped
    # NaN beams are ignored: all-NaN -> unrefined, some NaN -> refined from the rest.
    scan = scan_of([[3.0, 0.0, 0.3]])
    assert not fuse(dets([[3.2, 0.0]]), np.full(LIDAR.beams, np.nan), ANGLES, LIDAR, DET).lidar_refined[0]
    scan[0] = np.nan
    assert fuse(dets([[3.2, 0.0]]), scan, ANGLES, LIDAR, DET).lidar_refined[0]
    with pytest.raises(ValueError, match="beams"):
        fuse(dets([[3.2, 0.0]]), scan[:-1], ANGLES, LIDAR, DET)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n=st.integers(0, 12),
    seed=st.integers(0, 2**31 - 1),
    nan_rows=st.integers(0, 3),
    nan_beams=st.integers(0, 40),
)
def test_fuse_never_crashes_and_stays_consistent(n, seed, nan_rows, nan_beams):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-9, 9, (n, 2))
    sizes = rng.uniform(0.0, 1.0, (n, 2))
    conf = rng.uniform(0.01, 1.0, n)
    if n:
        bad = rng.integers(0, n, nan_rows)
        pos[bad, rng.integers(0, 2, nan_rows)] = np.nan
    scan = rng.uniform(LIDAR.range_min, LIDAR.range_max, LIDAR.beams)
    scan[rng.integers(0, LIDAR.beams, nan_beams)] = np.nan
    d = Detections(np.full(n, DYNAMIC), np.zeros(n, dtype=int), pos, np.zeros((n, 2)), sizes, conf,
                   np.arange(n))
    obs = fuse(d, scan, ANGLES, LIDAR, DET)
    valid = np.isfinite(pos).all(axis=1)
    assert isinstance(obs, Observations)
    assert obs.truth_ids.tolist() == np.flatnonzero(valid).tolist()
    assert np.isfinite(obs.positions).all() and np.all(obs.position_sigmas > 0)
    # Bearing is never changed; refined ranges stay within the gate of the camera's.
    raw = pos[valid]
    np.testing.assert_allclose(np.arctan2(obs.positions[:, 1], obs.positions[:, 0]),
                               np.arctan2(raw[:, 1], raw[:, 0]), atol=1e-9)
    sig = camera_sigma(np.hypot(raw[:, 0], raw[:, 1]), conf[valid], DET)
    shift = np.abs(np.hypot(obs.positions[:, 0], obs.positions[:, 1]) - np.hypot(raw[:, 0], raw[:, 1]))
    assert np.all(shift <= 3.0 * sig + 1e-9)
    np.testing.assert_array_equal(obs.positions[~obs.lidar_refined], raw[~obs.lidar_refined])


# ------------------------------------------------------------------ statistics


def _scene(rng, n):
    """``n`` pedestrians in front of the robot, at least 1.2 m apart and in range."""
    pts = []
    while len(pts) < n:
        d, a = rng.uniform(1.0, 7.5), rng.uniform(-0.7, 0.7)
        p = np.array([d * np.cos(a), d * np.sin(a)])
        if all(np.linalg.norm(p - q) > 1.2 for q in pts):
            pts.append(p)
    pos = np.array(pts)
    r = rng.uniform(0.2, 0.35, n)
    objs = ObjectSet(np.arange(n), np.full(n, DYNAMIC), np.full(n, kind_code("pedestrian")),
                     np.full(n, CIRCLE), pos, np.zeros((n, 2)), np.zeros((n, 2)), np.column_stack([r, r]))
    return objs, np.column_stack([pos, r])


def test_fusion_reduces_range_error_against_the_real_sensors():
    det_cfg = DetectorConfig(miss_rate=0.0)
    raw_err, fused_err, refined = [], [], []
    for k in range(150):
        rng = episode_rng(11, 0, k)
        objs, circles = _scene(rng, 4)
        pose = np.zeros(3)
        d = detect(pose, objs, det_cfg, 800.0, None, (np.zeros((0, 4)), np.zeros((0, 3))), rng)
        scan = simulate_scan(pose, LIDAR, None, np.zeros((0, 4)), circles, rng)
        obs = fuse(d, scan, ANGLES, LIDAR, det_cfg)
        true_r = np.hypot(*objs.positions[d.truth_ids].T)
        raw_err.append(np.hypot(*d.positions.T) - true_r)
        fused_err.append(np.hypot(*obs.positions.T) - true_r)
        refined.append(obs.lidar_refined)
    raw = np.sqrt(np.mean(np.concatenate(raw_err) ** 2))
    fused = np.sqrt(np.mean(np.concatenate(fused_err) ** 2))
    assert np.mean(np.concatenate(refined)) > 0.8
    # LiDAR σ 0.02 m vs camera 0.05-0.1 m: range error more than halves.
    print(f"range RMSE: raw detections {raw:.4f} m, fused {fused:.4f} m")
    assert fused < 0.5 * raw, (fused, raw)


# ------------------------------------------------------------------ the system


def test_system_ports_and_feedthrough_with_many_objects():
    sys = SensorFusion(LIDAR, DET)
    ctx = sys.CreateDefaultContext()
    assert sys.GetInputPort("scan").size() == LIDAR.beams
    assert sys.HasDirectFeedthrough(sys.GetInputPort("scan").get_index(), 0)
    rng = np.random.default_rng(3)
    n = 300
    ang = rng.uniform(-np.pi, np.pi, n)
    d = rng.uniform(0.5, 9.5, n)
    det = dets(np.column_stack([d * np.cos(ang), d * np.sin(ang)]), sizes=rng.uniform(0.1, 0.5, (n, 2)),
               conf=rng.uniform(0.3, 1.0, n), types=rng.integers(0, 2, n))
    sys.GetInputPort("detections").FixValue(ctx, det)
    sys.GetInputPort("scan").FixValue(ctx, rng.uniform(0.1, 10.0, LIDAR.beams))
    obs = sys.GetOutputPort("observations").Eval(ctx)
    assert isinstance(obs, Observations) and len(obs) == n
    np.testing.assert_array_equal(obs.types, det.types)
    expected = fuse(det, sys.GetInputPort("scan").Eval(ctx), ANGLES, LIDAR, DET)
    np.testing.assert_array_equal(obs.positions, expected.positions)
    # Stateless: a default context has nothing to carry between ticks.
    assert ctx.num_abstract_states() == 0 and ctx.num_discrete_state_groups() == 0


def test_static_detections_are_fused_too():
    lidar = LidarConfig(sigma=0.0)
    scan = scan_of([[0.0, -2.5, 0.4]], lidar)
    obs = fuse(dets([[0.0, -2.6]], sizes=0.4, types=STATIC), scan, ANGLES, lidar, DET)
    assert obs.lidar_refined[0] and obs.types[0] == STATIC
    np.testing.assert_allclose(obs.positions[0], [0.0, -2.5], atol=1e-3)
