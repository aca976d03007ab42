"""Lidar: beam layout, ranges against hand-placed circles, boxes and walls, clipping,
seeded noise and dynamic obstacles read from the ``objects`` port."""

from __future__ import annotations

import numpy as np
import pytest

from orr_drake.config import LidarConfig
from orr_drake.objects import BOX, CIRCLE, DYNAMIC, STATIC, TARGET, ObjectSet
from orr_drake.systems.lidar import Lidar, beam_angles, simulate_scan

ROOM = (10.0, 10.0)
EXACT = LidarConfig(beams=360, fov_deg=360.0, range_max=10.0, range_min=0.05, sigma=0.0)
# With 360 beams over 360 deg, beam k points at -pi + k deg relative to the heading.
BACK, RIGHT, FRONT, LEFT = 0, 90, 180, 270


def objects(positions, types, radii, shapes=None):
    """An ObjectSet of circles (or given shapes) at ``positions``."""
    positions = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(positions)
    radii = np.asarray(radii, dtype=float)
    return ObjectSet(
        ids=np.arange(n), types=np.asarray(types, dtype=int), kinds=np.zeros(n, dtype=int),
        shapes=np.full(n, CIRCLE) if shapes is None else np.asarray(shapes, dtype=int),
        positions=positions, velocities=np.zeros((n, 2)), accelerations=np.zeros((n, 2)),
        half_extents=np.column_stack([radii, radii]),
    )


def scan(lidar, pose, objs=None, t=0.0):
    ctx = lidar.CreateDefaultContext()
    ctx.SetTime(t)
    lidar.GetInputPort("pose").FixValue(ctx, np.asarray(pose, dtype=float))
    lidar.GetInputPort("objects").FixValue(ctx, ObjectSet.empty() if objs is None else objs)
    return lidar.GetOutputPort("scan").Eval(ctx).copy()


def test_beam_angles_full_circle_has_no_duplicate_beam():
    a = beam_angles(EXACT)
    assert a.shape == (360,)
    assert a[0] == pytest.approx(-np.pi)
    np.testing.assert_allclose(np.diff(a), np.deg2rad(1.0))
    assert a[-1] < np.pi - 1e-6
    assert a[FRONT] == pytest.approx(0.0, abs=1e-15)


def test_beam_angles_partial_fov_spans_both_edges():
    a = beam_angles(LidarConfig(beams=5, fov_deg=90.0))
    np.testing.assert_allclose(a, np.deg2rad([-45.0, -22.5, 0.0, 22.5, 45.0]))
    assert beam_angles(LidarConfig(beams=1, fov_deg=90.0))[0] == pytest.approx(-np.pi / 4)


def test_circle_in_front_and_wall_behind():
    lidar = Lidar(EXACT, ROOM, np.zeros((0, 4)), np.array([[8.0, 5.0, 0.5]]))
    r = scan(lidar, [5.0, 5.0, 0.0])
    assert r.shape == (360,)
    assert r[FRONT] == pytest.approx(2.5, abs=1e-12)
    assert r[BACK] == pytest.approx(5.0, abs=1e-12)
    assert r[LEFT] == pytest.approx(5.0, abs=1e-12)
    assert r[RIGHT] == pytest.approx(5.0, abs=1e-12)
    # Beams a few degrees off still hit the circle, farther than 2.5.
    assert 2.5 < r[FRONT + 5] < 3.0 and 2.5 < r[FRONT - 5] < 3.0
    # 15 deg off the axis the beam misses the circle and reads the wall at 5 / cos 15 deg.
    assert r[FRONT + 15] == pytest.approx(5.0 / np.cos(np.deg2rad(15.0)), abs=1e-9)


def test_beams_rotate_with_the_heading():
    lidar = Lidar(EXACT, ROOM, np.zeros((0, 4)), np.array([[8.0, 5.0, 0.5]]))
    r = scan(lidar, [5.0, 5.0, np.pi / 2])
    assert r[RIGHT] == pytest.approx(2.5, abs=1e-12)  # the circle is now on the robot's right
    assert r[FRONT] == pytest.approx(5.0, abs=1e-12)


def test_box_faces():
    boxes = np.array([[4.0, 7.0, 6.0, 8.0], [1.0, 4.0, 2.0, 6.0]])
    lidar = Lidar(EXACT, ROOM, boxes, np.zeros((0, 3)))
    r = scan(lidar, [5.0, 5.0, 0.0])
    assert r[LEFT] == pytest.approx(2.0, abs=1e-12)  # bottom face of the first box
    assert r[BACK] == pytest.approx(3.0, abs=1e-12)  # right face of the second box
    assert r[FRONT] == pytest.approx(5.0, abs=1e-12)  # the wall
    # The corner (6, 7) lies at 63.43 deg: the 64 deg beam just hits the bottom face, the
    # 63 deg beam just passes it and reads the top wall.
    assert r[FRONT + 64] == pytest.approx(2.0 / np.sin(np.deg2rad(64.0)), abs=1e-9)
    assert r[FRONT + 63] == pytest.approx(5.0 / np.sin(np.deg2rad(63.0)), abs=1e-9)


def test_open_space_beams_that_hit_nothing_read_range_max():
    lidar = Lidar(EXACT, None, np.zeros((0, 4)), np.zeros((0, 3)))
    assert np.all(scan(lidar, [5.0, 5.0, 0.3]) == EXACT.range_max)
    lidar = Lidar(EXACT, None, np.zeros((0, 4)), np.array([[8.0, 5.0, 0.5]]))
    r = scan(lidar, [5.0, 5.0, 0.0])
    assert r[FRONT] == pytest.approx(2.5, abs=1e-12)
    hit = r < EXACT.range_max
    assert 10 < hit.sum() < 30  # only the beams toward the circle (about 2 asin(0.5 / 3) = 19 deg)
    assert np.all(r[~hit] == EXACT.range_max)


def test_shapes_beyond_range_read_range_max():
    cfg = LidarConfig(beams=360, range_max=3.0, range_min=0.05, sigma=0.0)
    lidar = Lidar(cfg, ROOM, np.zeros((0, 4)), np.array([[8.5, 5.0, 0.5]]))
    r = scan(lidar, [5.0, 5.0, 0.0])
    assert np.all(r == 3.0)


def test_starting_inside_a_shape_reads_range_min():
    lidar = Lidar(EXACT, ROOM, np.array([[4.0, 4.0, 6.0, 6.0]]), np.zeros((0, 3)))
    assert np.all(scan(lidar, [5.0, 5.0, 0.0]) == EXACT.range_min)
    lidar = Lidar(EXACT, ROOM, np.zeros((0, 4)), np.array([[5.2, 5.0, 0.5]]))
    assert np.all(scan(lidar, [5.0, 5.0, 1.0]) == EXACT.range_min)


def test_readings_closer_than_range_min_are_clipped():
    cfg = LidarConfig(beams=360, range_max=10.0, range_min=0.5, sigma=0.0)
    lidar = Lidar(cfg, ROOM, np.zeros((0, 4)), np.array([[5.5, 5.0, 0.2]]))
    r = scan(lidar, [5.0, 5.0, 0.0])
    assert r[FRONT] == 0.5
    assert r.min() == 0.5


def test_dynamic_obstacles_from_the_objects_port_are_seen():
    lidar = Lidar(EXACT, ROOM, np.zeros((0, 4)), np.zeros((0, 3)))
    objs = objects([[5.0, 8.0], [2.0, 5.0], [8.0, 5.0]], [DYNAMIC, DYNAMIC, TARGET], [0.3, 0.25, 0.3])
    r = scan(lidar, [5.0, 5.0, 0.0], objs)
    assert r[LEFT] == pytest.approx(2.7, abs=1e-12)
    assert r[BACK] == pytest.approx(2.75, abs=1e-12)
    # The goal marker (TARGET) is not a physical obstacle.
    assert r[FRONT] == pytest.approx(5.0, abs=1e-12)


def test_static_objects_on_the_port_are_not_scanned_twice():
    # The static map comes from the constructor; static rows of the ObjectSet are ignored.
    lidar = Lidar(EXACT, ROOM, np.zeros((0, 4)), np.zeros((0, 3)))
    objs = objects([[8.0, 5.0]], [STATIC], [0.5], shapes=[BOX])
    assert scan(lidar, [5.0, 5.0, 0.0], objs)[FRONT] == pytest.approx(5.0)


def test_simulate_scan_without_rng_is_noise_free():
    cfg = LidarConfig(sigma=0.5)
    r = simulate_scan(np.array([5.0, 5.0, 0.0]), cfg, ROOM, np.zeros((0, 4)), np.zeros((0, 3)))
    assert r[FRONT] == pytest.approx(5.0)


def test_noise_is_reproducible_per_seed_and_tick():
    cfg = LidarConfig(beams=360, range_max=10.0, range_min=0.05, sigma=0.02)
    circles = np.array([[8.0, 5.0, 0.5]])
    pose = [5.0, 5.0, 0.0]
    truth = scan(Lidar(EXACT, ROOM, np.zeros((0, 4)), circles), pose)
    a = scan(Lidar(cfg, ROOM, np.zeros((0, 4)), circles, seed=7), pose, t=1.0)
    b = scan(Lidar(cfg, ROOM, np.zeros((0, 4)), circles, seed=7), pose, t=1.0)
    c = scan(Lidar(cfg, ROOM, np.zeros((0, 4)), circles, seed=8), pose, t=1.0)
    d = scan(Lidar(cfg, ROOM, np.zeros((0, 4)), circles, seed=7), pose, t=1.05)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert not np.allclose(a, d)
    err = a - truth
    assert np.all(np.abs(err) < 6 * cfg.sigma)
    assert 0.5 * cfg.sigma < err.std() < 1.5 * cfg.sigma
    assert abs(err.mean()) < 4 * cfg.sigma / np.sqrt(len(err))


def test_noise_at_consecutive_ticks_is_independent():
    # Regression: counter-based streams once made tick k + 1's noise a shifted copy of tick k's.
    cfg = LidarConfig(beams=360, range_max=10.0, range_min=0.05, sigma=0.02)
    lidar = Lidar(cfg, ROOM, np.zeros((0, 4)), np.zeros((0, 3)), seed=3)
    truth = scan(Lidar(EXACT, ROOM, np.zeros((0, 4)), np.zeros((0, 3))), [5.0, 5.0, 0.0])
    errs = [scan(lidar, [5.0, 5.0, 0.0], t=k * 0.05) - truth for k in range(4)]
    for e0, e1 in zip(errs, errs[1:], strict=False):
        assert not np.any(np.isin(np.round(e1, 12), np.round(e0, 12)))
        for shift in range(1, 40):
            assert abs(np.corrcoef(e0[shift:], e1[:-shift])[0, 1]) < 0.3


def test_noise_leaves_no_return_beams_at_range_max():
    cfg = LidarConfig(beams=360, range_max=10.0, range_min=0.05, sigma=0.05)
    lidar = Lidar(cfg, None, np.zeros((0, 4)), np.array([[8.0, 5.0, 0.5]]), seed=1)
    r = scan(lidar, [5.0, 5.0, 0.0], t=0.5)
    hit = np.abs(r - 2.5) < 1.0
    assert hit.sum() > 10
    assert np.all(r[~hit] == cfg.range_max)
    assert np.all((r >= cfg.range_min) & (r <= cfg.range_max))


def test_config_property():
    lidar = Lidar(EXACT, ROOM, np.zeros((0, 4)), np.zeros((0, 3)))
    assert lidar.config is EXACT
