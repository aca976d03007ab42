"""The compiled / scalar path helpers against their numpy originals, bit for bit.

``geometry`` (``project_on_path``, ``point_at``, ``points_at``, ``lookahead_point``) and
``controllers.path_selector`` (``path_ahead_blocked``, ``_polyline_distance``) keep their numpy
originals as ``*_reference``. ``to_robot_frame``, ``rotate_to_robot``, the ``ray_cast`` wrapper
and ``pure_pursuit`` were rewritten in place; their originals are copied below. "The same"
means the same type, shape and dtype, NaN where NaN, and the same float64 bits everywhere
else (signed zeros included). Only NaN payloads (the sign of a NaN) may differ: numpy's
loops and numba's code may pick either operand's NaN.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from orr_drake import geometry as geo
from orr_drake._kernels import ray_cast_nb
from orr_drake.controllers import path_follower, path_selector
from orr_drake.controllers.path_follower import PursuitParams, pure_pursuit
from orr_drake.objects import Tracks
from orr_drake.plants.robot import wrap_angle

# NaN and inf inputs are the point here: the numpy originals warn about them.
pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

SPECIALS = np.array([0.0, -0.0, np.nan, np.inf, -np.inf, 1e-300, 5e-324, 1e300, 1.0, -1.0])


# ----------------------------------------------------------------------------- the originals


def old_to_robot_frame(points, pose):
    c, s = math.cos(pose[2]), math.sin(pose[2])
    d = np.asarray(points, dtype=float) - pose[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def old_rotate_to_robot(vectors, theta):
    c, s = math.cos(theta), math.sin(theta)
    v = np.asarray(vectors, dtype=float)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def old_ray_cast(origin, angles, range_max, room, boxes=geo._EMPTY4, circles=geo._EMPTY3):
    w, h = room if room is not None else (-1.0, -1.0)
    return ray_cast_nb(
        float(origin[0]), float(origin[1]), np.ascontiguousarray(angles, dtype=np.float64),
        float(range_max), float(w), float(h),
        np.ascontiguousarray(boxes, dtype=np.float64).reshape(-1, 4),
        np.ascontiguousarray(circles, dtype=np.float64).reshape(-1, 3),
    )


def old_pure_pursuit(pose, path, lookahead=0.8, v_max=0.8, params=None):
    p = params or PursuitParams()
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(path) == 0 or not np.all(np.isfinite(pose)):
        return 0.0, 0.0
    xy = np.asarray(pose[:2], dtype=float)
    if len(path) == 1:
        path = np.stack([xy, path[0]])
    s, cum = geo.project_on_path_reference(xy, path)
    remaining = float(np.linalg.norm(path[-1] - xy)) if cum[-1] - s < lookahead else cum[-1] - s
    if remaining < p.stop_radius:
        return 0.0, 0.0
    target = geo.point_at_reference(path, cum, s + lookahead)
    d = target - xy
    ld = max(float(np.hypot(*d)), 1e-6)
    alpha = float(wrap_angle(np.arctan2(d[1], d[0]) - pose[2]))
    if abs(alpha) > p.turn_in_place:
        return 0.0, float(np.sign(alpha) * min(p.w_max, 2.0 * abs(alpha)))
    kappa = 2.0 * np.sin(alpha) / ld
    v = v_max * np.cos(alpha)
    v = min(v, np.sqrt(p.a_lat / max(abs(kappa), 1e-6)))
    v = min(v, max(v_max * remaining / p.slow_radius, p.v_min_approach))
    w = float(np.clip(v * kappa, -p.w_max, p.w_max))
    if abs(v * kappa) > p.w_max:
        v = p.w_max / abs(kappa)
    return float(v), w


# ----------------------------------------------------------------------------- comparison


def same(a, b, tol: float = 0.0) -> bool:
    """Same type, shape, dtype; NaN where NaN; the same bits elsewhere (with ``tol`` > 0,
    floats within ``tol · max(1, |a|, |b|)`` of each other instead)."""
    if isinstance(a, tuple):
        return (isinstance(b, tuple) and len(a) == len(b)
                and all(same(x, y, tol) for x, y in zip(a, b, strict=True)))
    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        if a.shape != b.shape or a.dtype != b.dtype:
            return False
        if a.dtype != np.float64:
            return bool(np.array_equal(a, b))
        na, nb = np.isnan(a), np.isnan(b)
        bits_a, bits_b = a[~na].view(np.int64), b[~nb].view(np.int64)
        if tol:
            return bool(np.array_equal(na, nb)) and bool(np.allclose(a[~na], b[~nb], rtol=tol, atol=tol))
        return bool(np.array_equal(na, nb)) and bool(np.array_equal(bits_a, bits_b))
    if isinstance(a, float):
        if a != a or b != b:
            return a != a and b != b
        if tol == 0.0 or math.isinf(a) or math.isinf(b):
            return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
        return abs(a - b) <= tol * max(1.0, abs(a), abs(b))
    return a == b


def _numpy_trig_is_libm() -> bool:
    """Whether numpy's float64 sin / cos / arctan2 give the C library's bits here, as the
    scalar ``math`` functions of the fast paths do. On CPUs where numpy runs its own SIMD
    kernels (AVX-512) they differ in the last bit for some inputs
    (``provenance.numerics_fingerprint``), so a fast path in ``math`` arithmetic matches the
    numpy original to the last bit only where this holds."""
    xs = np.linspace(-10.0, 10.0, 4001).tolist()
    return all(float(np.sin(x)) == math.sin(x) and float(np.cos(x)) == math.cos(x)
               and float(np.arctan2(x, 0.7)) == math.atan2(x, 0.7) for x in xs)


#: How far (relative) a ``math``-arithmetic fast path may be from its numpy original: 0 (the
#: same bits) where numpy's trigonometric kernels are the C library's; elsewhere their
#: last-bit differences, grown through the heading error's cancellation, stay below 1e-12.
TRIG_TOL = 0.0 if _numpy_trig_is_libm() else 1e-12


def outcome(f, *args):
    """``("ok", result)`` or ``("raises", exception type)``."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return "ok", f(*args)
        except Exception as e:  # noqa: BLE001 - the exception type is what is compared
            return "raises", type(e)


def assert_same(new, old, *args, tol: float = 0.0):
    r_new, r_old = outcome(new, *args), outcome(old, *args)
    assert r_new[0] == r_old[0], (args, r_new, r_old)
    if r_new[0] == "raises":
        assert r_new[1] is r_old[1], (args, r_new, r_old)
    else:
        assert same(r_new[1], r_old[1], tol), (args, r_new[1], r_old[1])


# ----------------------------------------------------------------------------- inputs


def random_path(rng, n: int) -> np.ndarray:
    kind = rng.integers(0, 6)
    p = rng.uniform(-10, 10, (n, 2))
    if kind == 1:
        p = np.round(p, 1)  # ties between segments
    elif kind == 2 and n > 1:
        p[rng.integers(0, n)] = p[rng.integers(0, n)]  # zero-length segments
    elif kind == 3:
        p = np.cumsum(rng.uniform(-1, 1, (n, 2)) * 10.0 ** rng.integers(-8, 3), axis=0)
    elif kind == 4 and n:
        p[rng.integers(0, n, size=rng.integers(1, 3)), rng.integers(0, 2)] = rng.choice(SPECIALS)
    elif kind == 5 and n:
        p = np.repeat(p[:1], n, axis=0)
    return p


def random_point(rng) -> np.ndarray:
    k = rng.integers(0, 8)
    if k == 0:
        return np.array([rng.choice(SPECIALS), rng.uniform(-10, 10)])
    if k == 1:
        return np.round(rng.uniform(-10, 10, 2), 1)
    return rng.uniform(-12, 12, 2)


def random_tracks(rng, n: int) -> Tracks:
    pos, vel, sizes = rng.uniform(-6, 6, (n, 2)), rng.normal(size=(n, 2)), rng.uniform(0, 0.8, (n, 2))
    for arr, prob in ((pos, 0.3), (vel, 0.3), (sizes, 0.2)):
        if n and rng.random() < prob:
            arr[rng.integers(0, n), rng.integers(0, 2)] = rng.choice(SPECIALS)
    if rng.random() < 0.5:  # the tracker's arrays are read-only (another numba signature)
        for arr in (pos, vel, sizes):
            arr.flags.writeable = False
    zi = np.zeros(n, dtype=int)
    return Tracks(zi, zi, zi, pos, vel, np.zeros((n, 2)), sizes, np.zeros((n, 6, 6)), np.zeros(n), zi)


# ----------------------------------------------------------------------------- geometry


def test_path_queries_match_their_references():
    rng = np.random.default_rng(0)
    for it in range(1500):
        n = int(rng.integers(0, 25)) if it % 10 == 0 else int(rng.integers(2, 25))
        path, pt = random_path(rng, n), random_point(rng)
        assert_same(geo.project_on_path, geo.project_on_path_reference, pt, path)
        ahead = float(rng.choice([0.0, 0.6, 1.5, -1.0, 100.0, rng.uniform(0, 5)]))
        assert_same(geo.lookahead_point, geo.lookahead_point_reference, path, pt, ahead)
        if n < 2:
            continue
        _, cum = geo.project_on_path_reference(np.zeros(2), path)
        if it % 7 == 0:
            cum = cum.copy()
            cum[rng.integers(0, n)] = rng.choice(SPECIALS)  # unsorted or NaN lengths
        top = min(max(float(np.nan_to_num(cum[-1])), 0.0), 1e6)
        ss = np.concatenate([rng.uniform(-1, top + 1, int(rng.integers(0, 20))), rng.choice(SPECIALS, 3)])
        if it % 3 == 0:
            ss = np.sort(ss)
        assert_same(geo.points_at, geo.points_at_reference, path, cum, ss)
        for s in ss[:4]:
            assert_same(geo.point_at, geo.point_at_reference, path, cum, float(s))


@pytest.mark.parametrize("args", [
    ("project_on_path", np.zeros(2), np.zeros((1, 2))),
    ("project_on_path", np.zeros(2), np.zeros((0, 2))),
    ("project_on_path", [0.5, 0.5], [[0, 0], [1, 1]]),
    ("project_on_path", np.array([0.5, 0.5]), np.array([[0, 0], [1, 1], [3, 0]])),
    ("project_on_path", np.float64(0.3), np.array([[0.0, 0.0], [1.0, 1.0]])),
    ("project_on_path", np.array([0.5, -0.5]), np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])),
    ("lookahead_point", [[0, 0], [1, 1]], np.array([0.2, 0.0]), 1),
    ("lookahead_point", np.zeros((1, 2)), np.zeros(2), 1.0),
    ("lookahead_point", np.zeros((0, 2)), np.zeros(2), 1.0),
    ("lookahead_point", np.arange(6.0), np.zeros(2), 1.0),
    ("lookahead_point", np.array([[0.0, 0.0], [1.0, 1.0]]), np.zeros(2), np.float32(0.7)),
    ("point_at", np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([0.0, 1.4]), 7),
    ("point_at", np.array([[-0.0, 0.0], [-1.0, 1.0]]), np.array([0.0, 1.4]), -0.0),
    ("point_at", np.zeros((1, 2)), np.zeros(1), 0.3),
    ("points_at", np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([0.0, 1.4]), [0.1, 0.2]),
    ("points_at", np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([0.0, 1.4]), 0.3),
    ("points_at", np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([0.0, 1.4]), np.zeros(0)),
    ("points_at", np.array([[-0.0, 0.0], [-1.0, 1.0]]), np.array([0.0, 1.4]), np.array([-0.0, 0.0, 5e-324])),
    ("points_at", np.zeros((1, 2)), np.zeros(1), np.array([0.2])),
    ("points_at", np.zeros((2, 2)), np.zeros(3), np.array([0.2])),
])
def test_path_queries_match_their_references_on_odd_inputs(args):
    name, *rest = args
    assert_same(getattr(geo, name), getattr(geo, name + "_reference"), *rest)


def test_frame_changes_match_the_numpy_originals():
    rng = np.random.default_rng(1)
    for it in range(1500):
        pts = rng.uniform(-10, 10, (int(rng.integers(0, 30)), 2))
        if it % 5 == 0 and len(pts):
            pts[rng.integers(0, len(pts))] = rng.choice(SPECIALS, 2)
        pose = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10), rng.uniform(-7, 7)])
        if it % 11 == 0:
            pose[rng.integers(0, 3)] = rng.choice(SPECIALS)
        pt = random_point(rng)
        assert_same(geo.to_robot_frame, old_to_robot_frame, pts, pose)
        assert_same(geo.to_robot_frame, old_to_robot_frame, pt, pose)
        assert_same(geo.rotate_to_robot, old_rotate_to_robot, pts, pose[2])
        assert_same(geo.rotate_to_robot, old_rotate_to_robot, pt, float(pose[2]))
    pose = np.array([1.0, 2.0, 0.3])
    for pts in ([1.0, 1.0], np.zeros((3, 4, 2)), np.zeros((0, 2)), np.ones((5, 2), dtype=np.float32),
                np.asfortranarray(rng.uniform(-1, 1, (4, 2)))):
        assert_same(geo.to_robot_frame, old_to_robot_frame, pts, pose)
        assert_same(geo.rotate_to_robot, old_rotate_to_robot, pts, pose[2])
    assert_same(geo.to_robot_frame, old_to_robot_frame, np.ones(2), [1.0, 2.0, 0.3])


def test_ray_cast_wrapper_matches_the_original_wrapper():
    rng = np.random.default_rng(2)
    for it in range(200):
        origin = rng.uniform(0, 10, 2)
        angles = rng.uniform(-np.pi, np.pi, int(rng.integers(0, 40)))
        corners = np.sort(rng.uniform(0, 10, (int(rng.integers(0, 6)), 2, 2)), axis=1)  # (M, lo/hi, x/y)
        boxes = corners.reshape(-1, 4)
        circles = np.column_stack([rng.uniform(0, 10, (len(boxes), 2)), rng.uniform(0.1, 1, len(boxes))])
        room = (10.0, 10.0) if it % 2 else None
        if it % 3 == 0:  # lists, views, another dtype: the copies the wrapper makes
            args = (list(origin), list(angles), 8.0, room, boxes.T.copy().T, circles.astype(np.float32))
        else:
            args = (origin, angles, 8.0, room, boxes, circles)
        assert_same(geo.ray_cast, old_ray_cast, *args)
    one_box = np.array([1.0, -1, 2, 1])
    assert_same(geo.ray_cast, old_ray_cast, np.zeros(2), np.float64(0.3), 5.0, None, one_box)


def test_fast_paths_do_not_fall_back_on_ordinary_inputs(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("fell back to the numpy reference")

    for name in ("project_on_path_reference", "point_at_reference", "points_at_reference",
                 "lookahead_point_reference"):
        monkeypatch.setattr(geo, name, refuse)
    monkeypatch.setattr(path_selector, "path_ahead_blocked_reference", refuse)
    monkeypatch.setattr(path_selector, "_polyline_distance_reference", refuse)
    path = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 3.0]])
    s, cum = geo.project_on_path(np.array([1.0, 0.5]), path)
    geo.point_at(path, cum, s + 0.6)
    geo.points_at(path, cum, np.arange(s, 3.0, 0.2))
    geo.lookahead_point(path, np.array([1.0, 0.5]), 1.5)
    tracks = random_tracks(np.random.default_rng(3), 4)
    path_selector.path_ahead_blocked(np.array([1.0, 0.5, 0.0]), path, tracks, 0.3)
    path_selector._polyline_distance(tracks.positions, path)


# ----------------------------------------------------------------------------- path selector


def test_path_ahead_blocked_and_polyline_distance_match_their_references():
    rng = np.random.default_rng(4)
    blocked = 0
    for _ in range(1500):
        k = int(rng.integers(1, 12))
        path = np.cumsum(rng.uniform(-1.5, 1.5, (k, 2)), axis=0)
        if rng.random() < 0.1:
            path[rng.integers(0, k)] = path[0]
        if rng.random() < 0.05:
            path[rng.integers(0, k), rng.integers(0, 2)] = rng.choice(SPECIALS)
        if rng.random() < 0.05:
            path = np.round(path, 0)
        pose = np.array([rng.uniform(-6, 6), rng.uniform(-6, 6), 0.3])
        if rng.random() < 0.03:
            pose[rng.integers(0, 2)] = rng.choice(SPECIALS)
        tracks = random_tracks(rng, int(rng.integers(0, 12)))
        args = [float(rng.uniform(0, 0.8))]
        if rng.random() < 0.3:
            args += [float(rng.choice([3.0, 0.0, -0.3, -5.0, 1.0, rng.uniform(0, 10), np.inf])),
                     float(rng.choice([1.0, 0.0, 2.5])), float(rng.choice([0.2, 0.05, 0.7, 0.013]))]
        assert_same(path_selector.path_ahead_blocked, path_selector.path_ahead_blocked_reference,
                    pose, path, tracks, *args)
        blocked += outcome(path_selector.path_ahead_blocked_reference, pose, path, tracks, *args)[1] is True
        pts = rng.uniform(-6, 6, (int(rng.integers(0, 30)), 2))
        if len(pts) and rng.random() < 0.2:
            pts[rng.integers(0, len(pts))] = rng.choice(SPECIALS, 2)
        assert_same(path_selector._polyline_distance, path_selector._polyline_distance_reference, pts, path)
    assert 200 < blocked < 1300  # both answers are exercised
    poly = np.array([[0.0, 0.0], [1.0, 0.0]])
    tracks = random_tracks(rng, 3)
    for args in ((np.zeros((3, 2)), np.zeros((0, 2))), (np.zeros((0, 2)), poly),
                 (np.zeros((3, 2)), np.ones((1, 2)))):
        assert_same(path_selector._polyline_distance, path_selector._polyline_distance_reference, *args)
    for args in (([0.0, 0.0, 0.0], [[0, 0], [1, 0], [2, 0]], tracks, 0.3),
                 (np.zeros(3), poly, tracks, 0.3, 3, 1, 1),
                 (np.zeros(3), poly, tracks, np.float32(0.3)),
                 (np.zeros(3), poly, random_tracks(rng, 0), 0.3),
                 (np.zeros(3), poly[:1], tracks, 0.3)):
        assert_same(path_selector.path_ahead_blocked, path_selector.path_ahead_blocked_reference, *args)


# ----------------------------------------------------------------------------- path follower


def test_pure_pursuit_matches_the_numpy_original():
    rng = np.random.default_rng(5)
    fields = ["lookahead", "v_max", "w_max", "a_lat", "slow_radius", "stop_radius", "turn_in_place",
              "v_min_approach"]
    for _ in range(3000):
        k = int(rng.integers(0, 8))
        path = np.cumsum(rng.uniform(-2, 2, (k, 2)), axis=0)
        if k and rng.random() < 0.1:
            path[rng.integers(0, k)] = path[0]
        if k and rng.random() < 0.04:
            path[rng.integers(0, k), rng.integers(0, 2)] = rng.choice(SPECIALS)
        pose = np.array([rng.uniform(-4, 4), rng.uniform(-4, 4), rng.uniform(-8, 8)])
        if k and rng.random() < 0.1:
            pose[:2] = path[-1] + rng.normal(size=2) * 0.05  # at the end of the path
        if rng.random() < 0.03:
            pose[rng.integers(0, 3)] = rng.choice(SPECIALS)
        params = PursuitParams()
        if rng.random() < 0.5:  # odd tunings too: zero radii, negative limits
            params = PursuitParams(**{f: float(rng.choice([getattr(params, f), rng.uniform(-1, 3), 0.0]))
                                      for f in fields})
        lookahead = float(rng.choice([0.6, 0.8, 0.0, rng.uniform(0, 3)]))
        v_max = float(rng.choice([0.8, 0.3, rng.uniform(0, 2)]))
        # math.sin / cos / atan2 against numpy's: the same bits where numpy's kernels are libm's.
        assert_same(pure_pursuit, old_pure_pursuit, pose, path, lookahead, v_max,
                    params if rng.random() < 0.9 else None, tol=TRIG_TOL)
    for pose, path in (([0.0, 0.0, 0.0], [[1, 1], [2, 2]]), (np.zeros(3), np.array([1.0, 2.0])),
                       (np.zeros(3), []), (np.zeros(3), np.zeros((0, 2)))):
        assert_same(pure_pursuit, old_pure_pursuit, pose, path, 0.8, 0.8, tol=TRIG_TOL)


def test_scalar_wrap_is_wrap_angle():
    rng = np.random.default_rng(6)
    k = np.arange(-20, 21) * np.pi
    xs = np.concatenate([rng.uniform(-50, 50, 20000), k, np.nextafter(k, np.inf), np.nextafter(k, -np.inf),
                         [np.inf, -np.inf, np.nan, 0.0, -0.0, 1e300, -1e300, 5e-324]])
    for x in xs.tolist():
        assert same(path_follower._wrap(x), float(wrap_angle(np.float64(x))))
