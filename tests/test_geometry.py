"""Plain 2D geometry: ray casting, swept distances and occupancy grids, against hand-computed
cases and brute-force sampling."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from orr_drake._kernels import moving_min_nb, seg_box_min_nb, seg_circle_min_nb
from orr_drake.geometry import (
    connected,
    grid_cell,
    moving_circle_clearance,
    occupancy_grid,
    occupancy_grid_reference,
    point_box_distance,
    point_segment_distance,
    ray_cast,
    ray_cast_reference,
    segment_box_distance,
)

FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
# Rounded so that coordinate differences are 0 or >= 1e-9 (1 / subnormal overflows, with a warning).
coord = st.floats(0.0, 10.0, allow_nan=False, allow_infinity=False).map(lambda v: round(v, 9))
point = st.tuples(coord, coord).map(np.array)
# Angles whose sine is so tiny that 1/sin overflows are not worth a warning.
angle = st.floats(-np.pi, np.pi).filter(lambda a: a == 0.0 or abs(a) > 1e-100)


@st.composite
def boxes(draw, n_min=1, n_max=4):
    n = draw(st.integers(n_min, n_max))
    out = []
    for _ in range(n):
        x, y = draw(coord), draw(coord)
        w = draw(st.floats(0.01, 3.0))
        h = draw(st.floats(0.01, 3.0))
        out.append([x, y, x + w, y + h])
    return np.array(out)


@st.composite
def circles(draw, n_min=1, n_max=4):
    n = draw(st.integers(n_min, n_max))
    return np.array([[draw(coord), draw(coord), draw(st.floats(0.01, 2.0))] for _ in range(n)])


def _shape_distance(p: np.ndarray, bx: np.ndarray, cs: np.ndarray) -> np.ndarray:
    """Distance from points ``(P, 2)`` to the nearest box or circle (0 inside)."""
    d = np.full(len(p), np.inf)
    if len(bx):
        d = np.minimum(d, point_box_distance(p, bx).min(axis=1))
    if len(cs):
        dc = np.linalg.norm(p[:, None, :] - cs[None, :, :2], axis=2) - cs[None, :, 2]
        d = np.minimum(d, np.maximum(dc, 0.0).min(axis=1))
    return d


def _depth(p: np.ndarray, bx: np.ndarray, cs: np.ndarray) -> np.ndarray:
    """How far points ``(P, 2)`` lie inside the deepest shape (<= 0 outside or on a surface)."""
    d = np.full(len(p), -np.inf)
    if len(bx):
        inner = np.minimum.reduce([p[:, None, 0] - bx[None, :, 0], bx[None, :, 2] - p[:, None, 0],
                                   p[:, None, 1] - bx[None, :, 1], bx[None, :, 3] - p[:, None, 1]])
        d = np.maximum(d, inner.max(axis=1))
    if len(cs):
        dc = cs[None, :, 2] - np.linalg.norm(p[:, None, :] - cs[None, :, :2], axis=2)
        d = np.maximum(d, dc.max(axis=1))
    return d


# ---------------------------------------------------------------- ray_cast, hand-computed


def test_ray_cast_room_walls_from_the_centre():
    ang = np.array([0.0, np.pi / 2, np.pi, -np.pi / 2])
    r = ray_cast(np.array([3.0, 4.0]), ang, 20.0, (10.0, 10.0))
    np.testing.assert_allclose(r, [7.0, 6.0, 3.0, 4.0], atol=1e-12)


def test_ray_cast_room_diagonal_hits_the_nearer_wall():
    r = ray_cast(np.array([5.0, 5.0]), np.array([np.pi / 4]), 20.0, (10.0, 20.0))
    assert r[0] == pytest.approx(5.0 * np.sqrt(2.0))


def test_ray_cast_open_space_reads_range_max():
    r = ray_cast(np.array([0.0, 0.0]), np.linspace(-np.pi, np.pi, 17), 7.5, None)
    assert np.all(r == 7.5)


def test_ray_cast_circle_head_on_and_offset():
    c = np.array([[4.0, 0.0, 1.0]])
    r = ray_cast(np.zeros(2), np.array([0.0, np.pi]), 10.0, None, circles=c)
    assert r[0] == pytest.approx(3.0, abs=1e-12)
    assert r[1] == 10.0
    # A ray passing 0.6 m from the centre of a unit circle enters at d - sqrt(1 - 0.36).
    c2 = np.array([[4.0, 0.6, 1.0]])
    r2 = ray_cast(np.zeros(2), np.array([0.0]), 10.0, None, circles=c2)
    assert r2[0] == pytest.approx(4.0 - 0.8, abs=1e-12)
    # A ray missing the circle by 1 mm.
    c3 = np.array([[4.0, 1.001, 1.0]])
    assert ray_cast(np.zeros(2), np.array([0.0]), 10.0, None, circles=c3)[0] == 10.0


def test_ray_cast_box_faces():
    bx = np.array([[2.0, -1.0, 3.0, 1.0]])
    ang = np.array([0.0, np.pi, np.pi / 2, np.arctan2(1.0, 2.0)])
    r = ray_cast(np.zeros(2), ang, 10.0, None, boxes=bx)
    assert r[0] == pytest.approx(2.0)
    assert r[1] == 10.0
    assert r[2] == 10.0
    assert r[3] == pytest.approx(np.hypot(2.0, 1.0))  # exactly at the corner (2, 1)
    # From above, looking down onto the top face.
    r_top = ray_cast(np.array([2.5, 4.0]), np.array([-np.pi / 2]), 10.0, None, boxes=bx)
    assert r_top[0] == pytest.approx(3.0)


def test_ray_cast_axis_parallel_ray_outside_slab_misses():
    # The ray runs along y = 2, above the box [0, 3] x [0, 1]: exactly parallel to the x slab.
    bx = np.array([[3.0, 0.0, 4.0, 1.0]])
    r = ray_cast(np.array([0.0, 2.0]), np.array([0.0]), 10.0, None, boxes=bx)
    assert r[0] == 10.0


def test_ray_cast_nearest_of_several_shapes_wins():
    bx = np.array([[6.0, -1.0, 7.0, 1.0], [3.0, -1.0, 3.5, 1.0]])
    cs = np.array([[5.0, 0.0, 0.5], [2.0, 3.0, 0.5]])
    r = ray_cast(np.zeros(2), np.array([0.0]), 10.0, (10.0, 10.0), bx, cs)
    assert r[0] == pytest.approx(3.0)


def test_ray_cast_starting_inside_a_shape_reads_zero():
    bx = np.array([[-1.0, -1.0, 1.0, 1.0]])
    cs = np.array([[10.0, 10.0, 2.0]])
    ang = np.linspace(-np.pi, np.pi, 9)
    assert np.all(ray_cast(np.zeros(2), ang, 5.0, None, boxes=bx) == 0.0)
    assert np.all(ray_cast(np.array([10.5, 10.0]), ang, 5.0, None, circles=cs) == 0.0)


def test_ray_cast_shapes_beyond_range_are_culled():
    bx = np.array([[20.0, -1.0, 21.0, 1.0]])
    cs = np.array([[0.0, 30.0, 1.0]])
    r = ray_cast(np.zeros(2), np.array([0.0, np.pi / 2]), 10.0, None, bx, cs)
    assert np.all(r == 10.0)


# ---------------------------------------------------------------- ray_cast, properties


@FAST
@given(
    origin=point,
    bx=boxes(0, 3),
    cs=circles(0, 3),
    angles=st.lists(angle, min_size=1, max_size=8).map(np.array),
)
def test_ray_cast_hit_lies_on_a_surface_and_nothing_is_nearer(origin, bx, cs, angles):
    if _shape_distance(origin[None], bx, cs)[0] < 1e-3:
        return  # start inside or touching a shape: covered elsewhere
    room = (10.0, 10.0)
    rmax = 30.0
    t = ray_cast(origin, angles, rmax, room, bx, cs)
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    hit = origin + t[:, None] * dirs
    # Inside the 10 x 10 room every ray ends on a wall or a shape.
    wall = np.minimum.reduce([hit[:, 0], 10 - hit[:, 0], hit[:, 1], 10 - hit[:, 1]])
    surf = _shape_distance(hit, bx, cs)
    assert np.all(np.minimum(np.abs(wall), surf) < 1e-7)
    # No point before the hit is inside a shape (a ray may graze a face) or outside the room.
    for k in range(len(angles)):
        s = np.linspace(0.0, t[k], 400)[:-1]
        s = s[s < t[k] - 1e-6]
        pts = origin + s[:, None] * dirs[k]
        assert np.all(_depth(pts, bx, cs) < 1e-9)
        assert np.all((pts >= -1e-9) & (pts <= 10 + 1e-9))


@FAST
@given(d=st.floats(0.5, 8.0), r=st.floats(0.05, 0.45), h_frac=st.floats(-0.99, 0.99), th=st.floats(-3, 3))
def test_ray_cast_circle_matches_closed_form(d, r, h_frac, th):
    # A circle at distance d along the ray, offset h sideways: first hit at d - sqrt(r^2 - h^2).
    h = h_frac * r
    u = np.array([np.cos(th), np.sin(th)])
    n = np.array([-u[1], u[0]])
    c = np.array([[*(d * u + h * n), r]])
    t = ray_cast(np.zeros(2), np.array([th]), 20.0, None, circles=c)[0]
    assert t == pytest.approx(d - np.sqrt(r * r - h * h), abs=1e-9)


@FAST
@given(
    origin=point,
    bx=boxes(0, 4),
    cs=circles(0, 4),
    angles=st.lists(angle, min_size=1, max_size=16).map(np.array),
    room=st.sampled_from([None, (10.0, 10.0), (12.0, 7.0)]),
    rmax=st.floats(0.5, 20.0),
)
def test_compiled_ray_cast_matches_the_numpy_reference(origin, bx, cs, angles, room, rmax):
    a = ray_cast(origin, angles, rmax, room, bx, cs)
    b = ray_cast_reference(origin, angles, rmax, room, bx, cs)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)


def test_compiled_ray_cast_axis_aligned_rays_match_the_reference():
    # Exactly axis-parallel rays (cos or sin exactly 0) take the special slab branch.
    bx = np.array([[2.0, -1.0, 3.0, 1.0], [-3.0, 2.0, -2.0, 4.0]])
    ang = np.array([0.0, np.pi, -np.pi])
    for origin in (np.zeros(2), np.array([-2.5, 0.0]), np.array([2.5, 0.0]), np.array([0.0, 1.0])):
        np.testing.assert_allclose(ray_cast(origin, ang, 10.0, None, bx),
                                   ray_cast_reference(origin, ang, 10.0, None, bx))


@FAST
@given(a=point, b=point, bx=boxes(1, 4), cs=circles(1, 4), b0=point, b1=point)
def test_compiled_distance_kernels_match_the_numpy_reference(a, b, bx, cs, b0, b1):
    assert seg_box_min_nb(a[0], a[1], b[0], b[1], bx) == pytest.approx(
        segment_box_distance(a, b, bx).min(), abs=1e-12)
    assert seg_circle_min_nb(a[0], a[1], b[0], b[1], cs) == pytest.approx(
        (point_segment_distance(cs[:, :2], a, b) - cs[:, 2]).min(), abs=1e-12)
    dyn0 = np.vstack([b0, cs[:, :2]])
    dyn1 = np.vstack([b1, cs[:, :2] + 0.5])
    radii = np.concatenate([[0.3], cs[:, 2]])
    assert moving_min_nb(a[0], a[1], b[0], b[1], dyn0, dyn1, radii) == pytest.approx(
        (moving_circle_clearance(a, b, dyn0, dyn1) - radii).min(), abs=1e-12)


# ---------------------------------------------------------------- distances


def test_point_segment_distance_hand_cases():
    a, b = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    p = np.array([[1.0, 1.0], [-1.0, 0.0], [3.0, 4.0], [0.5, 0.0]])
    np.testing.assert_allclose(point_segment_distance(p, a, b), [1.0, 1.0, np.hypot(1, 4), 0.0])
    # A degenerate segment is a point.
    np.testing.assert_allclose(point_segment_distance(p, a, a), np.linalg.norm(p, axis=1))


def test_point_box_distance_inside_edges_and_corners():
    bx = np.array([[0.0, 0.0, 2.0, 1.0], [5.0, 5.0, 6.0, 6.0]])
    p = np.array([[1.0, 0.5], [3.0, 0.5], [3.0, 2.0], [1.0, -0.25]])
    d = point_box_distance(p, bx)
    assert d.shape == (4, 2)
    np.testing.assert_allclose(d[:, 0], [0.0, 1.0, np.sqrt(2.0), 0.25])
    assert d[0, 1] == pytest.approx(np.hypot(4.0, 4.5))


def test_segment_box_distance_crossing_corner_and_parallel():
    bx = np.array([[1.0, -0.5, 1.05, 0.5]])  # 5 cm thick
    # Crossing the box with both endpoints outside.
    assert segment_box_distance(np.array([0.0, 0.0]), np.array([2.0, 0.0]), bx)[0] == 0.0
    # Passing diagonally just outside the corner (1.05, 0.5): the corner is the closest point.
    a, b = np.array([0.0, 1.6]), np.array([2.1, -0.5])
    d = segment_box_distance(a, b, bx)[0]
    assert d == pytest.approx(0.05 / np.sqrt(2.0))
    # Parallel to a face, above it.
    d2 = segment_box_distance(np.array([0.0, 1.0]), np.array([3.0, 1.0]), bx)[0]
    assert d2 == pytest.approx(0.5)
    # Empty box list.
    assert segment_box_distance(np.zeros(2), np.ones(2), np.zeros((0, 4))).shape == (0,)


@FAST
@given(a=point, b=point, bx=boxes(1, 3))
def test_segment_box_distance_matches_sampling(a, b, bx):
    d = segment_box_distance(a, b, bx)
    s = np.linspace(0.0, 1.0, 2001)
    pts = a + s[:, None] * (b - a)
    sampled = point_box_distance(pts, bx).min(axis=0)
    step = np.linalg.norm(b - a) / 2000
    assert np.all(d <= sampled + 1e-9)
    assert np.all(d >= sampled - step - 1e-9)


@FAST
@given(a0=point, a1=point, b0=point, b1=point)
def test_moving_circle_clearance_matches_sampling(a0, a1, b0, b1):
    d = moving_circle_clearance(a0, a1, b0[None], b1[None])[0]
    s = np.linspace(0.0, 1.0, 2001)[:, None]
    gap = np.linalg.norm((b0 + s * (b1 - b0)) - (a0 + s * (a1 - a0)), axis=1)
    step = np.linalg.norm((b1 - b0) - (a1 - a0)) / 2000
    assert d <= gap.min() + 1e-9
    assert d >= gap.min() - step - 1e-9


def test_moving_circle_clearance_hand_cases():
    a0, a1 = np.array([0.0, 0.0]), np.array([2.0, 0.0])
    b0 = np.array([[1.0, 1.0], [0.0, 3.0], [2.0, 0.0]])
    b1 = np.array([[1.0, -1.0], [2.0, 3.0], [2.0, 2.0]])
    d = moving_circle_clearance(a0, a1, b0, b1)
    # Crossing at the same instant; moving in parallel; crossing the robot's path too early.
    np.testing.assert_allclose(d, [0.0, 3.0, np.sqrt(2.0)], atol=1e-12)


# ---------------------------------------------------------------- grids


@FAST
@given(bx=boxes(0, 3), cs=circles(0, 3), inflate=st.floats(0.0, 0.6))
def test_occupancy_grid_matches_clearance_at_cell_centres(bx, cs, inflate):
    res = 0.25
    occ = occupancy_grid((10.0, 8.0), bx, cs, inflate, res)
    assert occ.shape == (40, 32)
    xs = (np.arange(40) + 0.5) * res
    ys = (np.arange(32) + 0.5) * res
    cx, cy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.column_stack([cx.ravel(), cy.ravel()])
    wall = np.minimum.reduce([pts[:, 0], 10 - pts[:, 0], pts[:, 1], 8 - pts[:, 1]])
    clear = np.minimum(wall, _shape_distance(pts, bx, cs))
    expect = (clear < inflate).reshape(occ.shape)
    # Cells within rounding of the inflation boundary may go either way.
    near = (np.abs(clear - inflate) < 1e-9).reshape(occ.shape)
    assert np.array_equal(occ[~near], expect[~near])


@FAST
@given(bx=boxes(0, 6), cs=circles(0, 6), inflate=st.floats(0.0, 0.8),
       res=st.sampled_from([0.05, 0.1, 0.25]), size=st.sampled_from([(10.0, 8.0), (7.3, 12.0), (3, 2)]))
def test_compiled_occupancy_grid_is_the_reference_cell_for_cell(bx, cs, inflate, res, size):
    fast = occupancy_grid(size, bx, cs, inflate, res)
    ref = occupancy_grid_reference(size, bx, cs, inflate, res)
    assert fast.dtype == ref.dtype and fast.shape == ref.shape
    assert np.array_equal(fast, ref)


def test_compiled_occupancy_grid_matches_on_generated_layouts():
    # The grids the planners build at a reset, on real layouts: every cell the same.
    from orr_drake.config import load_scenario
    from orr_drake.plants.layout import generate_layout

    for name in ("indoor_dynamic", "outdoor_semistructured", "office"):
        cfg = load_scenario(name)
        for seed in range(3):
            lay = generate_layout(cfg, seed)
            for inflate in (0.0, cfg.robot.radius, cfg.robot.radius + 0.05, np.float64(0.37)):
                for res in (0.1, 0.2):
                    fast = occupancy_grid(lay.size, lay.boxes, lay.circles, inflate, res)
                    assert np.array_equal(fast, occupancy_grid_reference(lay.size, lay.boxes, lay.circles,
                                                                         inflate, res))


def test_occupancy_grid_marks_walls_and_a_box():
    occ = occupancy_grid((2.0, 1.0), np.array([[0.9, 0.4, 1.1, 0.6]]), np.zeros((0, 3)), 0.15, 0.1)
    assert occ.shape == (20, 10)
    assert occ[0, 5] and occ[19, 5] and occ[10, 0] and occ[10, 9]  # wall bands
    assert occ[10, 5]  # the box itself
    assert not occ[5, 5]


def test_grid_cell_and_clipping():
    assert grid_cell(np.array([0.05, 0.15]), 0.1, (10, 10)) == (0, 1)
    assert grid_cell(np.array([-3.0, 99.0]), 0.1, (10, 10)) == (0, 9)


def test_connected_through_a_door_but_not_across_a_wall():
    occ = np.zeros((20, 20), dtype=bool)
    occ[10, :] = True  # a wall across the grid
    assert not connected(occ, (2, 2), (18, 18))
    occ[10, 15] = False  # a one-cell door
    assert connected(occ, (2, 2), (18, 18))
    # Occupied endpoints are never connected.
    assert not connected(occ, (10, 0), (18, 18))
    # 8-connectivity: a diagonal gap between two occupied cells is passable.
    occ2 = np.zeros((3, 3), dtype=bool)
    occ2[0, 1] = occ2[1, 0] = True
    occ2[1, 2] = occ2[2, 1] = True
    occ2[0, 2] = occ2[2, 0] = True
    assert connected(occ2, (0, 0), (2, 2))
