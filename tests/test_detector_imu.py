"""ObjectDetector (FOV, range, occlusion, glare, robot frame, seeded noise) and Imu (drift,
noise, determinism)."""

from __future__ import annotations

import numpy as np
import pytest

from orr_drake.config import DetectorConfig, ImuConfig
from orr_drake.objects import BOX, CIRCLE, DYNAMIC, STATIC, TARGET, Detections, ObjectSet, kind_code
from orr_drake.seeding import STREAM_DETECTOR, episode_rng
from orr_drake.systems.detector import ObjectDetector, detect, miss_probability
from orr_drake.systems.imu import Imu

EXACT = DetectorConfig(fov_deg=87.0, range_max=8.0, position_sigma=0.0, velocity_sigma=0.0, miss_rate=0.0)
NO_MAP = (np.zeros((0, 4)), np.zeros((0, 3)))


def objects(positions, types=None, radii=0.3, velocities=None, kinds=None, shapes=None, half=None):
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(positions)
    radii = np.broadcast_to(np.asarray(radii, dtype=float), (n,))
    return ObjectSet(
        ids=np.arange(100, 100 + n),
        types=np.full(n, DYNAMIC) if types is None else np.asarray(types, dtype=int),
        kinds=np.full(n, kind_code("pedestrian")) if kinds is None else np.asarray(kinds, dtype=int),
        shapes=np.full(n, CIRCLE) if shapes is None else np.asarray(shapes, dtype=int),
        positions=positions,
        velocities=np.zeros((n, 2)) if velocities is None else np.asarray(velocities, dtype=float),
        accelerations=np.zeros((n, 2)),
        half_extents=np.column_stack([radii, radii]) if half is None else np.asarray(half, dtype=float),
    )


def run_detector(det, pose, objs, t=0.0):
    ctx = det.CreateDefaultContext()
    ctx.SetTime(t)
    det.GetInputPort("pose").FixValue(ctx, np.asarray(pose, dtype=float))
    det.GetInputPort("objects").FixValue(ctx, objs)
    return det.GetOutputPort("detections").Eval(ctx)


def detector(cfg=EXACT, room=None, boxes=NO_MAP[0], circles=NO_MAP[1], lux=800.0, seed=0):
    illum = lux if callable(lux) else (lambda t: lux)
    return ObjectDetector(cfg, room, boxes, circles, illum, 0.05, seed)


def seen_ids(d: Detections) -> set[int]:
    return {int(i) for i in d.truth_ids}


# ---------------------------------------------------------------- detector geometry


def test_robot_frame_conversion_is_exact_without_noise():
    objs = objects([[2.0, 6.0], [1.0, 5.0]], velocities=[[1.0, 0.0], [0.0, 2.0]], radii=[0.3, 0.25])
    d = run_detector(detector(room=(10.0, 10.0)), [2.0, 3.0, np.pi / 2], objs)
    assert isinstance(d, Detections) and len(d) == 2
    order = np.argsort(d.truth_ids)
    np.testing.assert_array_equal(d.truth_ids[order], [100, 101])
    # Robot frame: x forward (world +y here), y left (world -x).
    np.testing.assert_allclose(d.positions[order], [[3.0, 0.0], [2.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(d.velocities[order], [[0.0, -1.0], [2.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(d.sizes[order], [[0.3, 0.3], [0.25, 0.25]])
    np.testing.assert_array_equal(d.types, [DYNAMIC, DYNAMIC])
    np.testing.assert_array_equal(d.kinds, [kind_code("pedestrian")] * 2)
    assert np.all((d.confidences > 0) & (d.confidences <= 1))


def test_field_of_view_edges():
    # 87 deg FOV: bearings within +-43.5 deg are candidates.
    bearings = np.deg2rad([0.0, 40.0, -40.0, 46.0, -46.0, 180.0, 90.0])
    pos = 3.0 * np.column_stack([np.cos(bearings), np.sin(bearings)])
    d = run_detector(detector(), [0.0, 0.0, 0.0], objects(pos, radii=0.05))
    assert seen_ids(d) == {100, 101, 102}


def test_range_limit_counts_the_object_extent():
    # Seen while dist - |half extents| < range_max = 8.
    r = 0.3
    ext = r * np.sqrt(2.0)
    objs = objects([[8.0 + ext - 0.01, 0.0], [0.0, 8.0 + ext + 0.01]], radii=r)
    d = run_detector(detector(), [0.0, 0.0, 0.0], objs)
    assert seen_ids(d) == {100}
    d = run_detector(detector(), [0.0, 0.0, np.pi / 2], objs)
    assert seen_ids(d) == set()


def test_occlusion_by_a_static_box():
    box = np.array([[2.0, -0.5, 2.5, 0.5]])
    objs = objects([[5.0, 0.0], [5.0, 2.5], [1.5, -1.0]], radii=0.25)
    d = run_detector(detector(boxes=box), [0.0, 0.0, 0.0], objs)
    # Behind the box: hidden; off to either side of it: seen.
    assert seen_ids(d) == {101, 102}
    # Without the box all three are seen.
    assert seen_ids(run_detector(detector(), [0.0, 0.0, 0.0], objs)) == {100, 101, 102}


def test_occlusion_by_a_static_circle_and_by_another_pedestrian():
    objs = objects([[6.0, 0.0], [3.0, 0.0]], radii=0.3)
    d = run_detector(detector(), [0.0, 0.0, 0.0], objs)
    assert seen_ids(d) == {101}  # the nearer pedestrian hides the farther one
    d = run_detector(detector(circles=np.array([[3.0, 2.0, 0.4]])), [0.0, 0.0, 0.0],
                     objects([[6.0, 4.0]], radii=0.3))
    assert seen_ids(d) == set()


def test_static_box_objects_are_detected_despite_being_their_own_occluder():
    box = np.array([[3.0, -0.5, 4.0, 0.5]])
    objs = objects([[3.5, 0.0]], types=[STATIC], kinds=[kind_code("table")], shapes=[BOX],
                   half=[[0.5, 0.5]])
    d = run_detector(detector(boxes=box), [0.0, 0.0, 0.0], objs)
    assert seen_ids(d) == {100}
    assert d.types[0] == STATIC and d.kinds[0] == kind_code("table")


def test_target_is_never_detected_and_nothing_visible_gives_empty_output():
    objs = objects([[3.0, 0.0], [-3.0, 0.0]], types=[TARGET, DYNAMIC])
    d = run_detector(detector(), [0.0, 0.0, 0.0], objs)
    assert len(d) == 0
    assert d.positions.shape == (0, 2) and d.velocities.shape == (0, 2) and d.sizes.shape == (0, 2)
    assert len(run_detector(detector(), [0.0, 0.0, 0.0], ObjectSet.empty())) == 0


# ---------------------------------------------------------------- glare and noise


def test_miss_probability_grows_with_glare():
    cfg = DetectorConfig(miss_rate=0.05, glare_lux=2000.0, glare_miss_per_klux=0.3)
    assert miss_probability(cfg, 800.0) == pytest.approx(0.05)
    assert miss_probability(cfg, 2000.0) == pytest.approx(0.05)
    assert miss_probability(cfg, 3000.0) == pytest.approx(0.35)
    assert miss_probability(cfg, 4500.0) == pytest.approx(0.80)
    assert miss_probability(cfg, 1e5) == 1.0
    lux = np.linspace(0, 6000, 61)
    p = [miss_probability(cfg, x) for x in lux]
    assert np.all(np.diff(p) >= 0)


def _fan(n=100, radius=0.05):
    """``n`` small static objects spread over the FOV at 2-6 m, none hiding another."""
    rng = np.random.default_rng(0)
    b = np.deg2rad(rng.uniform(-40, 40, n))
    d = rng.uniform(2.0, 6.0, n)
    return objects(np.column_stack([d * np.cos(b), d * np.sin(b)]), types=np.full(n, STATIC), radii=radius)


@pytest.mark.parametrize("lux", [800.0, 3000.0, 4000.0])
def test_detection_rate_matches_miss_probability(lux):
    cfg = DetectorConfig(fov_deg=87.0, range_max=8.0, miss_rate=0.05)
    objs = _fan()
    n_seen = 0
    trials = 20
    for tick in range(trials):
        rng = episode_rng(1, STREAM_DETECTOR, tick)
        n_seen += len(detect(np.zeros(3), objs, cfg, lux, None, NO_MAP, rng))
    rate = n_seen / (trials * len(objs))
    assert rate == pytest.approx(1.0 - miss_probability(cfg, lux), abs=0.04)


def test_glare_lowers_confidence_and_total_glare_blinds():
    objs = _fan(40)
    cfg = DetectorConfig(miss_rate=0.0, glare_miss_per_klux=0.0)
    rng_a, rng_b = episode_rng(0, STREAM_DETECTOR, 0), episode_rng(0, STREAM_DETECTOR, 0)
    dim = detect(np.zeros(3), objs, cfg, 1000.0, None, NO_MAP, rng_a)
    bright = detect(np.zeros(3), objs, cfg, 3000.0, None, NO_MAP, rng_b)
    assert len(dim) == len(bright) == 40
    # Same draws, 1 klux of glare: confidence drops by 0.2 times the U(0.85, 1) factor.
    drop = dim.confidences - bright.confidences
    assert np.all((drop >= 0.2 * 0.85 - 1e-12) & (drop <= 0.2 + 1e-12))
    # The illumination is read at the context's time: blinding light after t = 1 s.
    det = detector(cfg=DetectorConfig(), lux=lambda t: 800.0 if t < 1.0 else 1e5)
    assert len(run_detector(det, [0.0, 0.0, 0.0], objs, t=0.5)) > 30
    assert len(run_detector(det, [0.0, 0.0, 0.0], objs, t=2.0)) == 0


def test_confidence_falls_with_range():
    cfg = DetectorConfig(miss_rate=0.0, position_sigma=0.0)
    objs = objects([[1.0, 0.0], [7.0, 0.5]], types=[STATIC, STATIC], radii=0.1)
    near, far = [], []
    for tick in range(30):
        d = detect(np.zeros(3), objs, cfg, 800.0, None, NO_MAP, episode_rng(0, STREAM_DETECTOR, tick))
        near.append(d.confidences[d.truth_ids == 100][0])
        far.append(d.confidences[d.truth_ids == 101][0])
    assert np.mean(near) > np.mean(far) + 0.25


def test_detector_noise_is_deterministic_per_seed_and_tick_and_grows_with_range():
    cfg = DetectorConfig(miss_rate=0.0, position_sigma=0.05)
    objs = objects([[1.0, 0.0], [7.0, 0.0]], types=[STATIC, STATIC], radii=0.1)
    a = run_detector(detector(cfg, seed=5), [0.0, 0.0, 0.0], objs, t=0.5)
    b = run_detector(detector(cfg, seed=5), [0.0, 0.0, 0.0], objs, t=0.5)
    c = run_detector(detector(cfg, seed=6), [0.0, 0.0, 0.0], objs, t=0.5)
    e = run_detector(detector(cfg, seed=5), [0.0, 0.0, 0.0], objs, t=0.55)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.confidences, b.confidences)
    assert not np.allclose(a.positions, c.positions)
    assert not np.allclose(a.positions, e.positions)
    err_near, err_far = [], []
    for tick in range(200):
        d = detect(np.zeros(3), objs, cfg, 800.0, None, NO_MAP, episode_rng(2, STREAM_DETECTOR, tick))
        err_near.append(d.positions[d.truth_ids == 100][0] - [1.0, 0.0])
        err_far.append(d.positions[d.truth_ids == 101][0] - [7.0, 0.0])
    # sigma = 0.05 (1 + d / 8): 0.056 at 1 m, 0.094 at 7 m.
    assert np.std(err_near) == pytest.approx(0.05 * (1 + 1 / 8), rel=0.2)
    assert np.std(err_far) == pytest.approx(0.05 * (1 + 7 / 8), rel=0.2)


def test_detections_are_not_views_of_the_input():
    objs = objects([[3.0, 0.0]])
    d = run_detector(detector(), [0.0, 0.0, 0.0], objs)
    assert not np.shares_memory(d.sizes, objs.half_extents)
    assert not np.shares_memory(d.truth_ids, objs.ids)


# ---------------------------------------------------------------- IMU


def imu_reading(imu, w, t):
    ctx = imu.CreateDefaultContext()
    ctx.SetTime(t)
    imu.GetInputPort("velocity").FixValue(ctx, np.array([0.7, w]))
    return float(imu.GetOutputPort("yaw_rate").Eval(ctx)[0])


@pytest.mark.parametrize("drift", [0.0, 0.5, 2.0])
def test_imu_bias_magnitude_is_the_drift_in_rad_per_s(drift):
    signs = set()
    for seed in range(16):
        imu = Imu(ImuConfig(drift_deg_s=drift, noise_deg_s=0.0), seed=seed)
        assert abs(imu.bias) == pytest.approx(np.deg2rad(drift), abs=1e-15)
        assert imu_reading(imu, 0.3, 1.0) == pytest.approx(0.3 + imu.bias, abs=1e-15)
        signs.add(np.sign(imu.bias))
    if drift > 0:
        assert signs == {-1.0, 1.0}  # the sign is drawn per seed


def test_imu_is_deterministic_per_seed():
    cfg = ImuConfig(drift_deg_s=1.0, noise_deg_s=0.1)
    a, b = Imu(cfg, seed=11), Imu(cfg, seed=11)
    assert a.bias == b.bias
    assert imu_reading(a, 0.2, 0.35) == imu_reading(b, 0.2, 0.35)
    assert imu_reading(a, 0.2, 0.35) != imu_reading(a, 0.2, 0.40)
    others = {imu_reading(Imu(cfg, seed=s), 0.2, 0.35) for s in range(12, 16)}
    assert imu_reading(a, 0.2, 0.35) not in others


def test_imu_noise_is_uncorrelated_across_ticks():
    imu = Imu(ImuConfig(drift_deg_s=0.0, noise_deg_s=1.0), seed=9)
    vals = np.array([imu_reading(imu, 0.0, k * 0.05) for k in range(300)])
    assert abs(np.corrcoef(vals[:-1], vals[1:])[0, 1]) < 0.2
    assert len(np.unique(vals)) == len(vals)


def test_imu_noise_level():
    cfg = ImuConfig(drift_deg_s=0.0, noise_deg_s=0.5)
    imu = Imu(cfg, seed=3)
    ctx = imu.CreateDefaultContext()
    imu.GetInputPort("velocity").FixValue(ctx, np.array([0.0, -0.4]))
    vals = []
    for k in range(400):
        ctx.SetTime(k * 0.05)
        vals.append(imu.GetOutputPort("yaw_rate").Eval(ctx)[0])
    err = np.array(vals) + 0.4
    assert np.std(err) == pytest.approx(np.deg2rad(0.5), rel=0.15)
    assert abs(np.mean(err)) < 4 * np.deg2rad(0.5) / np.sqrt(400)
