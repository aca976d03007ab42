"""Plain vectorised 2D geometry: ray casting, swept collision tests, occupancy grids,
frame changes between the world and the robot, and arc-length queries on paths.

Shapes are numpy arrays: boxes ``(M, 4)`` as ``[xmin, ymin, xmax, ymax]``, circles
``(K, 3)`` as ``[x, y, r]``. The room is the box ``[0, W] x [0, H]`` seen from inside.
Everything is float64 and loop-free over shapes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy import ndimage

from orr_drake._kernels import occupancy_grid_nb, ray_cast_nb, searchsorted_right_nb

_EMPTY4 = np.zeros((0, 4))
_EMPTY3 = np.zeros((0, 3))
_F64 = np.dtype(np.float64)


def _rows_f64(a: np.ndarray, width: int) -> np.ndarray:
    """``np.ascontiguousarray(a, dtype=np.float64).reshape(-1, width)``, without the copies
    and views when ``a`` already is such an array (the same array, so the same results)."""
    if type(a) is np.ndarray and a.dtype == _F64 and a.ndim == 2 and a.shape[1] == width \
            and a.flags.c_contiguous:
        return a
    return np.ascontiguousarray(a, dtype=np.float64).reshape(-1, width)


def ray_cast(
    origin: np.ndarray,
    angles: np.ndarray,
    range_max: float,
    room: tuple[float, float] | None,
    boxes: np.ndarray = _EMPTY4,
    circles: np.ndarray = _EMPTY3,
) -> np.ndarray:
    """Distance along each ray from ``origin`` to the first surface, capped at ``range_max``.

    Compiled version of ``ray_cast_reference`` (same arguments and results).
    """
    w, h = room if room is not None else (-1.0, -1.0)
    if not (type(angles) is np.ndarray and angles.dtype == _F64 and angles.ndim == 1
            and angles.flags.c_contiguous):
        angles = np.ascontiguousarray(angles, dtype=np.float64)
    return ray_cast_nb(float(origin[0]), float(origin[1]), angles, float(range_max), float(w), float(h),
                       _rows_f64(boxes, 4), _rows_f64(circles, 3))


def ray_cast_reference(
    origin: np.ndarray,
    angles: np.ndarray,
    range_max: float,
    room: tuple[float, float] | None,
    boxes: np.ndarray = _EMPTY4,
    circles: np.ndarray = _EMPTY3,
) -> np.ndarray:
    """Distance along each ray from ``origin`` to the first surface, capped at ``range_max``.

    Args:
        origin: ``(2,)`` ray origin.
        angles: ``(B,)`` world-frame ray angles (rad).
        range_max: returned where nothing is hit within range.
        room: ``(W, H)`` of the enclosing walls, or None for open space.
        boxes: ``(M, 4)`` axis-aligned boxes.
        circles: ``(K, 3)`` circles.

    Returns:
        ``(B,)`` ranges. A ray starting inside a shape returns 0.
    """
    ox, oy = float(origin[0]), float(origin[1])
    dx = np.cos(angles)
    dy = np.sin(angles)
    best = np.full(angles.shape, float(range_max))
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_dx = 1.0 / dx
        inv_dy = 1.0 / dy
        if room is not None:
            w, h = room
            tx = np.where(dx > 0, (w - ox) * inv_dx, np.where(dx < 0, -ox * inv_dx, np.inf))
            ty = np.where(dy > 0, (h - oy) * inv_dy, np.where(dy < 0, -oy * inv_dy, np.inf))
            np.minimum(best, np.maximum(np.minimum(tx, ty), 0.0), out=best)
        if len(circles):
            rel = circles[:, :2] - (ox, oy)
            cc = np.einsum("ij,ij->i", rel, rel) - circles[:, 2] ** 2
            # Cull circles whose nearest point is beyond range.
            reach = np.sqrt(np.maximum(cc + circles[:, 2] ** 2, 0.0)) - circles[:, 2]
            keep = reach < range_max
            if np.any(keep):
                rel, cc = rel[keep], cc[keep]
                b = np.outer(dx, rel[:, 0]) + np.outer(dy, rel[:, 1])  # (B, K)
                disc = b * b - cc
                t = b - np.sqrt(np.maximum(disc, 0.0))
                inside = cc <= 0.0
                t = np.where(inside, 0.0, t)
                valid = inside | ((disc >= 0.0) & (t >= 0.0))
                t = np.where(valid, t, np.inf)
                np.minimum(best, t.min(axis=1), out=best)
        if len(boxes):
            near_x = np.clip(ox, boxes[:, 0], boxes[:, 2]) - ox
            near_y = np.clip(oy, boxes[:, 1], boxes[:, 3]) - oy
            keep = near_x * near_x + near_y * near_y < range_max * range_max
            if np.any(keep):
                bx = boxes[keep]
                t1 = np.outer(inv_dx, bx[:, 0] - ox)
                t2 = np.outer(inv_dx, bx[:, 2] - ox)
                t3 = np.outer(inv_dy, bx[:, 1] - oy)
                t4 = np.outer(inv_dy, bx[:, 3] - oy)
                # Rays parallel to a slab: inside the slab spans all t, outside none.
                par_x = (dx == 0.0)[:, None]
                in_x = (bx[:, 0] <= ox) & (ox <= bx[:, 2])
                par_y = (dy == 0.0)[:, None]
                in_y = (bx[:, 1] <= oy) & (oy <= bx[:, 3])
                lo_x = np.where(par_x, np.where(in_x, -np.inf, np.inf), np.minimum(t1, t2))
                hi_x = np.where(par_x, np.where(in_x, np.inf, -np.inf), np.maximum(t1, t2))
                lo_y = np.where(par_y, np.where(in_y, -np.inf, np.inf), np.minimum(t3, t4))
                hi_y = np.where(par_y, np.where(in_y, np.inf, -np.inf), np.maximum(t3, t4))
                t_near = np.maximum(lo_x, lo_y)
                t_far = np.minimum(hi_x, hi_y)
                hit = (t_near <= t_far) & (t_far >= 0.0)
                t = np.where(hit, np.maximum(t_near, 0.0), np.inf)
                np.minimum(best, t.min(axis=1), out=best)
    return best


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from points ``p`` ``(N, 2)`` to the segment ``a``–``b`` (each ``(2,)``)."""
    ab = b - a
    denom = float(ab @ ab)
    if denom == 0.0:
        return np.linalg.norm(p - a, axis=-1)
    s = np.clip(((p - a) @ ab) / denom, 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=-1)


def point_box_distance(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance from points ``(P, 2)`` to boxes ``(M, 4)``: ``(P, M)``, 0 inside."""
    dx = np.maximum(np.maximum(boxes[None, :, 0] - p[:, None, 0], p[:, None, 0] - boxes[None, :, 2]), 0.0)
    dy = np.maximum(np.maximum(boxes[None, :, 1] - p[:, None, 1], p[:, None, 1] - boxes[None, :, 3]), 0.0)
    return np.hypot(dx, dy)


def segment_box_distance(a: np.ndarray, b: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Distance from the segment ``a``–``b`` to each box ``(M, 4)``; 0 where they touch.

    For disjoint convex shapes the minimum is attained at a vertex of one of them, so it
    is the smaller of the endpoint-to-box and corner-to-segment distances; a segment that
    crosses a box (slab test) is at distance 0.
    """
    if len(boxes) == 0:
        return np.zeros(0)
    ends = np.stack([a, b])
    d_ends = point_box_distance(ends, boxes).min(axis=0)
    corners = np.stack(
        [boxes[:, [0, 1]], boxes[:, [2, 1]], boxes[:, [2, 3]], boxes[:, [0, 3]]], axis=1
    ).reshape(-1, 2)
    d_corners = point_segment_distance(corners, a, b).reshape(-1, 4).min(axis=1)
    d = np.minimum(d_ends, d_corners)
    # Slab test of the segment against each box.
    delta = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        lo = np.zeros(len(boxes))
        hi = np.ones(len(boxes))
        for axis in (0, 1):
            if delta[axis] == 0.0:
                outside = (a[axis] < boxes[:, axis]) | (a[axis] > boxes[:, axis + 2])
                hi = np.where(outside, -1.0, hi)
            else:
                t1 = (boxes[:, axis] - a[axis]) / delta[axis]
                t2 = (boxes[:, axis + 2] - a[axis]) / delta[axis]
                lo = np.maximum(lo, np.minimum(t1, t2))
                hi = np.minimum(hi, np.maximum(t1, t2))
    return np.where(lo <= hi, 0.0, d)


def moving_circle_clearance(
    a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray
) -> np.ndarray:
    """Closest approach of a point moving ``a0``→``a1`` to points moving ``b0``→``b1``.

    Both move linearly over the same interval. ``a0, a1``: ``(2,)``; ``b0, b1``: ``(N, 2)``.
    Returns ``(N,)`` minimum centre distances over the interval.
    """
    p = b0 - a0  # relative position at s = 0
    q = (b1 - b0) - (a1 - a0)  # relative displacement over the interval
    qq = np.einsum("ij,ij->i", q, q)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(qq > 0, -np.einsum("ij,ij->i", p, q) / qq, 0.0)
    s = np.clip(s, 0.0, 1.0)
    return np.linalg.norm(p + s[:, None] * q, axis=1)


def grid_centres(size: tuple[float, float], resolution: float) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre coordinates ``xs (nx,)``, ``ys (ny,)`` of the grid over ``size`` at
    ``resolution`` (at least one cell a side): ``(i + 0.5) · resolution``."""
    nx, ny = max(int(np.ceil(size[0] / resolution)), 1), max(int(np.ceil(size[1] / resolution)), 1)
    return (np.arange(nx) + 0.5) * resolution, (np.arange(ny) + 0.5) * resolution


def occupancy_grid(
    size: tuple[float, float],
    boxes: np.ndarray,
    circles: np.ndarray,
    inflate: float,
    resolution: float = 0.1,
) -> np.ndarray:
    """Boolean grid ``(nx, ny)``: True where a cell centre lies within ``inflate`` of a
    shape or of the walls. Cell ``(i, j)`` has centre ``((i + .5) res, (j + .5) res)``.

    Compiled version of ``occupancy_grid_reference`` (the same grid, cell for cell; a reset
    builds several of them, 3.4 ms each in numpy at ~50 shapes). The squared radii are
    taken here with the reference's own expressions, so every comparison sees its bits.
    """
    w, h = size
    xs, ys = grid_centres(size, resolution)
    boxes = np.ascontiguousarray(boxes, dtype=float).reshape(-1, 4)
    circles = np.ascontiguousarray(circles, dtype=float).reshape(-1, 3)
    rr = np.array([c[2] + inflate for c in circles], dtype=float)
    rr2 = np.array([r**2 for r in rr], dtype=float)
    return occupancy_grid_nb(xs, ys, float(w), float(h), boxes, circles, float(inflate),
                             float(inflate**2), rr, rr2)


def occupancy_grid_reference(
    size: tuple[float, float],
    boxes: np.ndarray,
    circles: np.ndarray,
    inflate: float,
    resolution: float = 0.1,
) -> np.ndarray:
    """``occupancy_grid`` in plain numpy: the reference the compiled one is tested against."""
    w, h = size
    xs, ys = grid_centres(size, resolution)
    occ = (xs[:, None] < inflate) | (xs[:, None] > w - inflate)
    occ = occ | (ys[None, :] < inflate) | (ys[None, :] > h - inflate)
    for bx in boxes:
        i0, i1 = np.searchsorted(xs, [bx[0] - inflate, bx[2] + inflate])
        j0, j1 = np.searchsorted(ys, [bx[1] - inflate, bx[3] + inflate])
        if i0 >= i1 or j0 >= j1:
            continue
        cx = np.maximum(np.maximum(bx[0] - xs[i0:i1], xs[i0:i1] - bx[2]), 0.0)
        cy = np.maximum(np.maximum(bx[1] - ys[j0:j1], ys[j0:j1] - bx[3]), 0.0)
        occ[i0:i1, j0:j1] |= cx[:, None] ** 2 + cy[None, :] ** 2 < inflate**2
    for c in circles:
        rr = c[2] + inflate
        i0, i1 = np.searchsorted(xs, [c[0] - rr, c[0] + rr])
        j0, j1 = np.searchsorted(ys, [c[1] - rr, c[1] + rr])
        if i0 >= i1 or j0 >= j1:
            continue
        d2 = (xs[i0:i1, None] - c[0]) ** 2 + (ys[None, j0:j1] - c[1]) ** 2
        occ[i0:i1, j0:j1] |= d2 < rr**2
    return occ


def grid_cell(point: np.ndarray, resolution: float, shape: tuple[int, int]) -> tuple[int, int]:
    """Index of the grid cell holding ``point`` (clipped to the grid)."""
    i = int(np.clip(np.floor(point[0] / resolution), 0, shape[0] - 1))
    j = int(np.clip(np.floor(point[1] / resolution), 0, shape[1] - 1))
    return i, j


def connected(occ: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """True when free cells ``a`` and ``b`` are joined by 8-connected free cells."""
    if occ[a] or occ[b]:
        return False
    labels, _ = ndimage.label(~occ, structure=np.ones((3, 3), dtype=bool))
    return bool(labels[a] == labels[b])


# ----------------------------------------------------------------------------- frames
# The home of the world <-> robot frame change for points and vectors (the occupancy
# mapper's crop, ``systems.mapping.local_crop``, samples a grid instead).
# ``to_robot_frame`` / ``rotate_to_robot`` are the policy observation's form (element by
# element); ``frame_rotation`` is the matrix form the detector and tracker multiply with.
# Both are kept because the shipped policies and trajectories are reproducible bit for
# bit, and the two forms round differently.


def frame_rotation(theta: float) -> np.ndarray:
    """``[[cos θ, sin θ], [-sin θ, cos θ]]``: row vectors ``v @ R.T`` are world vectors in
    the frame rotated by ``θ``; ``v @ R`` turns robot-frame row vectors back into the world."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, s], [-s, c]])


@njit(cache=True, error_model="numpy")
def _rotate_rows_nb(points, px, py, c, s):  # pragma: no cover - compiled
    """``to_robot_frame``'s arithmetic row by row for float64 ``(N, 2)`` points."""
    out = np.empty((points.shape[0], 2))
    for i in range(points.shape[0]):
        dx = points[i, 0] - px
        dy = points[i, 1] - py
        out[i, 0] = c * dx + s * dy
        out[i, 1] = -s * dx + c * dy
    return out


def to_robot_frame(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points ``(..., 2)`` in the frame of ``pose = [x, y, θ]`` (x forward, y left)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    if type(points) is np.ndarray and points.dtype == _F64:
        # The same element-wise arithmetic as below, minus numpy's per-call overhead.
        if points.shape == (2,):
            dx = float(points[0]) - float(pose[0])
            dy = float(points[1]) - float(pose[1])
            return np.array([c * dx + s * dy, -s * dx + c * dy])
        if points.ndim == 2 and points.shape[1] == 2:
            return _rotate_rows_nb(points, float(pose[0]), float(pose[1]), c, s)
    d = np.asarray(points, dtype=float) - pose[:2]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def rotate_to_robot(vectors: np.ndarray, theta: float) -> np.ndarray:
    """Free vectors ``(..., 2)`` (velocities) expressed in a frame rotated by ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    if type(vectors) is np.ndarray and vectors.dtype == _F64 and vectors.ndim == 2 and vectors.shape[1] == 2:
        return _rotate_rows_nb(vectors, 0.0, 0.0, c, s)  # v - 0.0 is v, bit for bit
    v = np.asarray(vectors, dtype=float)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


# ----------------------------------------------------------------------------- paths
# ``project_on_path``, ``point_at``, ``points_at`` and ``lookahead_point`` run compiled. Each
# ``*_reference`` is the numpy original they reproduce bit for bit (NaN payloads aside; see
# tests/test_fast_paths.py), and it runs wherever an input is outside the kernels' domain
# (fewer than two points, other dtypes or shapes). The kernels repeat numpy's float semantics
# step by step: ``np.clip`` (see ``_clip_nb``), ``np.maximum`` (NaN wins), ``np.argmin`` (the
# first NaN, else the first minimum) and ``np.searchsorted``'s bisection with NaN last.
# ``project_on_path_nb``, ``point_at_nb`` and ``points_at_nb`` are also the building blocks
# of the controllers' kernels (``path_selector``, ``path_follower``).


@njit(cache=True, error_model="numpy", inline="always")
def _clip_nb(x, lo, hi):  # pragma: no cover - compiled
    """``np.clip`` of one float between scalar bounds, as numpy 2 computes it: a NaN ``x``
    passes, then a NaN bound wins, and a tie (``-0.0`` against ``0.0``) keeps ``x``."""
    if x != x:
        return x
    t = lo if (lo != lo or x < lo) else x
    if t != t:
        return t
    return hi if (hi != hi or hi < t) else t



@njit(cache=True, error_model="numpy")
def project_on_path_nb(px, py, path, cum):  # pragma: no cover - compiled
    """Compiled ``project_on_path`` for a float64 ``path (K >= 2, 2)``: writes the cumulative
    lengths into ``cum (K,)`` and returns the arc length of the projection of ``(px, py)``."""
    cum[0] = 0.0
    k, best, best_t, best_len, nan = 0, 0.0, 0.0, 0.0, False
    for i in range(path.shape[0] - 1):
        x0, y0 = path[i, 0], path[i, 1]
        sx = path[i + 1, 0] - x0
        sy = path[i + 1, 1] - y0
        length = math.sqrt(sx * sx + sy * sy)
        cum[i + 1] = length if i == 0 else cum[i] + length
        rx = px - x0
        ry = py - y0
        l2 = length * length
        den = l2 if (l2 >= 1e-12 or l2 != l2) else 1e-12
        t = _clip_nb((rx * sx + ry * sy) / den, 0.0, 1.0)
        gx = rx - t * sx
        gy = ry - t * sy
        d = math.sqrt(gx * gx + gy * gy)
        if i == 0 or (not nan and (d != d or d < best)):
            k, best, best_t, best_len, nan = i, d, t, length, d != d
    return cum[k] + best_t * best_len


@njit(cache=True, error_model="numpy")
def _project_nb(px, py, path):  # pragma: no cover - compiled
    cum = np.empty(path.shape[0])
    s = project_on_path_nb(px, py, path, cum)
    return s, cum


@njit(cache=True, error_model="numpy")
def point_at_nb(path, cum, s):  # pragma: no cover - compiled
    """Compiled ``point_at`` (``len(cum) == len(path) >= 2``): the point as ``(x, y)``."""
    m = cum.shape[0]
    s = _clip_nb(s, 0.0, cum[m - 1])
    k = min(max(searchsorted_right_nb(cum, s, 0, m) - 1, 0), path.shape[0] - 2)
    seg_len = cum[k + 1] - cum[k]
    u = 0.0 if seg_len <= 0 else (s - cum[k]) / seg_len
    return (path[k, 0] + u * (path[k + 1, 0] - path[k, 0]),
            path[k, 1] + u * (path[k + 1, 1] - path[k, 1]))


@njit(cache=True, error_model="numpy")
def _point_at_arr_nb(path, cum, s):  # pragma: no cover - compiled
    out = np.empty(2)
    out[0], out[1] = point_at_nb(path, cum, s)
    return out


@njit(cache=True, error_model="numpy")
def points_at_nb(path, cum, s):  # pragma: no cover - compiled
    """Compiled ``points_at`` (``len(cum) == len(path) >= 2``, float64 ``s (N,)``), with
    ``np.searchsorted``'s bounds carried from one key to the next as numpy does."""
    n, m = s.shape[0], cum.shape[0]
    out = np.empty((n, 2))
    hi_s = cum[m - 1]
    lo, hi = 0, m
    last = 0.0
    for i in range(n):
        x = _clip_nb(s[i], 0.0, hi_s)
        if i == 0 or not (x < last or (last != last and x == x)):  # last <= x, NaN last
            hi = m
        else:
            lo = 0
            hi = hi + 1 if hi < m else m
        last = x
        lo = searchsorted_right_nb(cum, x, lo, hi)
        hi = lo
        k = min(max(lo - 1, 0), path.shape[0] - 2)
        seg_len = cum[k + 1] - cum[k]
        u = (x - cum[k]) / seg_len if seg_len > 0 else 0.0
        out[i, 0] = path[k, 0] + u * (path[k + 1, 0] - path[k, 0])
        out[i, 1] = path[k, 1] + u * (path[k + 1, 1] - path[k, 1])
    return out


@njit(cache=True, error_model="numpy")
def _lookahead_nb(px, py, path, ahead):  # pragma: no cover - compiled
    m = path.shape[0]
    cum = np.empty(m)
    a = project_on_path_nb(px, py, path, cum) + ahead
    s = cum[m - 1] if cum[m - 1] < a else a  # Python's min(a, cum[-1])
    j = min(max(searchsorted_right_nb(cum, s, 0, m) - 1, 0), m - 2)
    sx = path[j + 1, 0] - path[j, 0]
    sy = path[j + 1, 1] - path[j, 1]
    length = math.sqrt(sx * sx + sy * sy)
    u = 0.0 if length <= 0 else (s - cum[j]) / length
    out = np.empty(2)
    out[0] = path[j, 0] + u * sx
    out[1] = path[j, 1] + u * sy
    return out


def _is_path(path) -> bool:
    """A float64 ``(K >= 2, 2)`` array: the compiled kernels' domain."""
    return type(path) is np.ndarray and path.dtype == _F64 and path.ndim == 2 and path.shape[1] == 2 \
        and path.shape[0] >= 2


def _is_xy(point) -> bool:
    """A float64 ``(2,)`` array."""
    return type(point) is np.ndarray and point.dtype == _F64 and point.shape == (2,)


def project_on_path(point: np.ndarray, path: np.ndarray) -> tuple[float, np.ndarray]:
    """Arc length of the point of ``path`` closest to ``point``, and the cumulative lengths."""
    if _is_path(path) and _is_xy(point):
        return _project_nb(float(point[0]), float(point[1]), path)
    return project_on_path_reference(point, path)


def project_on_path_reference(point: np.ndarray, path: np.ndarray) -> tuple[float, np.ndarray]:
    """The numpy ``project_on_path`` (its plain reference)."""
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    rel = point - path[:-1]
    t = np.clip(np.einsum("ij,ij->i", rel, seg) / np.maximum(lengths**2, 1e-12), 0.0, 1.0)
    d = np.linalg.norm(rel - t[:, None] * seg, axis=1)
    k = int(np.argmin(d))
    return float(cum[k] + t[k] * lengths[k]), cum


def _is_cum(path, cum) -> bool:
    return _is_path(path) and type(cum) is np.ndarray and cum.dtype == _F64 and cum.shape == (len(path),)


def point_at(path: np.ndarray, cum: np.ndarray, s: float) -> np.ndarray:
    """The point at arc length ``s`` along ``path`` (clamped to its ends)."""
    if _is_cum(path, cum):
        return _point_at_arr_nb(path, cum, float(s))
    return point_at_reference(path, cum, s)


def point_at_reference(path: np.ndarray, cum: np.ndarray, s: float) -> np.ndarray:
    """The numpy ``point_at`` (its plain reference)."""
    s = float(np.clip(s, 0.0, cum[-1]))
    k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(path) - 2))
    seg_len = cum[k + 1] - cum[k]
    u = 0.0 if seg_len <= 0 else (s - cum[k]) / seg_len
    return path[k] + u * (path[k + 1] - path[k])


def points_at(path: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``point_at`` for every arc length in ``s`` at once, ``(len(s), 2)``; the same
    arithmetic element by element, so the points are bit for bit ``point_at``'s."""
    if _is_cum(path, cum):
        s_arr = np.asarray(s, dtype=float)
        if s_arr.ndim == 1:
            return points_at_nb(path, cum, s_arr)
    return points_at_reference(path, cum, s)


def points_at_reference(path: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The numpy ``points_at`` (its plain reference)."""
    s = np.clip(np.asarray(s, dtype=float), 0.0, cum[-1])
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(path) - 2)
    seg_len = cum[k + 1] - cum[k]
    pos = seg_len > 0
    u = np.where(pos, (s - cum[k]) / np.where(pos, seg_len, 1.0), 0.0)
    return path[k] + u[:, None] * (path[k + 1] - path[k])


def lookahead_point(path: np.ndarray, point: np.ndarray, ahead: float) -> np.ndarray:
    """The point ``ahead`` metres along ``path (K, 2)`` beyond the projection of ``point``
    (clamped to the path's end)."""
    if not _is_path(path):
        path = np.asarray(path, dtype=float).reshape(-1, 2)
        if len(path) == 1:
            return path[0].copy()
    if _is_path(path) and _is_xy(point) and isinstance(ahead, (float, int)):
        return _lookahead_nb(float(point[0]), float(point[1]), path, float(ahead))
    return lookahead_point_reference(path, point, ahead)


def lookahead_point_reference(path: np.ndarray, point: np.ndarray, ahead: float) -> np.ndarray:
    """The numpy ``lookahead_point`` (its plain reference)."""
    path = np.asarray(path, dtype=float).reshape(-1, 2)
    if len(path) == 1:
        return path[0].copy()
    s0, cum = project_on_path_reference(point, path)
    s = min(s0 + ahead, cum[-1])
    seg = np.diff(path, axis=0)
    lengths = np.linalg.norm(seg, axis=1)  # recomputed, not cum's differences: same bits as before
    j = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    u = 0.0 if lengths[j] <= 0 else (s - cum[j]) / lengths[j]
    return path[j] + u * seg[j]
