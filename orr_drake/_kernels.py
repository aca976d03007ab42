"""Compiled (numba) loops for the per-tick geometry on the hot path.

The numpy versions in ``geometry`` are the reference; tests check these against them
(``grid_astar_nb``'s reference is the Python search in ``controllers.global_planner``).
Loops beat numpy here because the arrays are small (hundreds of rays, tens of shapes)
and numpy's per-call overhead dominates (docs/design.md: 0.7 ms numpy vs 0.08 ms numba).
"""

from __future__ import annotations

import heapq
import math

import numpy as np
from numba import njit


@njit(cache=True, fastmath=False)
def ray_cast_nb(ox, oy, angles, range_max, room_w, room_h, boxes, circles):  # pragma: no cover
    """Compiled ``geometry.ray_cast``; ``room_w < 0`` means no room."""
    nb = angles.shape[0]
    out = np.empty(nb)
    # Cull shapes out of range once for all rays.
    keep_c = np.empty(circles.shape[0], dtype=np.int64)
    nc = 0
    for k in range(circles.shape[0]):
        dx = circles[k, 0] - ox
        dy = circles[k, 1] - oy
        if math.sqrt(dx * dx + dy * dy) - circles[k, 2] < range_max:
            keep_c[nc] = k
            nc += 1
    keep_b = np.empty(boxes.shape[0], dtype=np.int64)
    nbx = 0
    for k in range(boxes.shape[0]):
        nx = min(max(ox, boxes[k, 0]), boxes[k, 2]) - ox
        ny = min(max(oy, boxes[k, 1]), boxes[k, 3]) - oy
        if nx * nx + ny * ny < range_max * range_max:
            keep_b[nbx] = k
            nbx += 1
    for i in range(nb):
        dx = math.cos(angles[i])
        dy = math.sin(angles[i])
        best = range_max
        if room_w >= 0.0:
            tx = math.inf
            if dx > 0.0:
                tx = (room_w - ox) / dx
            elif dx < 0.0:
                tx = -ox / dx
            ty = math.inf
            if dy > 0.0:
                ty = (room_h - oy) / dy
            elif dy < 0.0:
                ty = -oy / dy
            t = max(min(tx, ty), 0.0)
            if t < best:
                best = t
        for j in range(nc):
            k = keep_c[j]
            rx = circles[k, 0] - ox
            ry = circles[k, 1] - oy
            cc = rx * rx + ry * ry - circles[k, 2] * circles[k, 2]
            if cc <= 0.0:
                best = 0.0
                break
            b = dx * rx + dy * ry
            disc = b * b - cc
            if disc >= 0.0:
                t = b - math.sqrt(disc)
                if t >= 0.0 and t < best:
                    best = t
        if best == 0.0:
            out[i] = 0.0
            continue
        for j in range(nbx):
            k = keep_b[j]
            lo = -math.inf
            hi = math.inf
            if dx == 0.0:
                if ox < boxes[k, 0] or ox > boxes[k, 2]:
                    continue
            else:
                t1 = (boxes[k, 0] - ox) / dx
                t2 = (boxes[k, 2] - ox) / dx
                lo = max(lo, min(t1, t2))
                hi = min(hi, max(t1, t2))
            if dy == 0.0:
                if oy < boxes[k, 1] or oy > boxes[k, 3]:
                    continue
            else:
                t1 = (boxes[k, 1] - oy) / dy
                t2 = (boxes[k, 3] - oy) / dy
                lo = max(lo, min(t1, t2))
                hi = min(hi, max(t1, t2))
            if lo <= hi and hi >= 0.0:
                t = max(lo, 0.0)
                if t < best:
                    best = t
        out[i] = best
    return out


@njit(cache=True)
def pt_seg_nb(px, py, ax, ay, bx, by):  # pragma: no cover
    abx = bx - ax
    aby = by - ay
    den = abx * abx + aby * aby
    s = 0.0
    if den > 0.0:
        s = ((px - ax) * abx + (py - ay) * aby) / den
        s = min(max(s, 0.0), 1.0)
    qx = ax + s * abx - px
    qy = ay + s * aby - py
    return math.sqrt(qx * qx + qy * qy)


@njit(cache=True)
def _pt_box(px, py, x0, y0, x1, y1):  # pragma: no cover
    dx = max(max(x0 - px, px - x1), 0.0)
    dy = max(max(y0 - py, py - y1), 0.0)
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def seg_box_min_nb(ax, ay, bx, by, boxes):  # pragma: no cover
    """Smallest distance from segment a-b to any box; 0 when it touches one."""
    best = math.inf
    ddx = bx - ax
    ddy = by - ay
    for k in range(boxes.shape[0]):
        x0, y0, x1, y1 = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3]
        lo = 0.0
        hi = 1.0
        crosses = True
        if ddx == 0.0:
            if ax < x0 or ax > x1:
                crosses = False
        else:
            t1 = (x0 - ax) / ddx
            t2 = (x1 - ax) / ddx
            lo = max(lo, min(t1, t2))
            hi = min(hi, max(t1, t2))
        if ddy == 0.0:
            if ay < y0 or ay > y1:
                crosses = False
        else:
            t1 = (y0 - ay) / ddy
            t2 = (y1 - ay) / ddy
            lo = max(lo, min(t1, t2))
            hi = min(hi, max(t1, t2))
        if crosses and lo <= hi:
            return 0.0
        d = min(_pt_box(ax, ay, x0, y0, x1, y1), _pt_box(bx, by, x0, y0, x1, y1))
        d = min(d, pt_seg_nb(x0, y0, ax, ay, bx, by))
        d = min(d, pt_seg_nb(x1, y0, ax, ay, bx, by))
        d = min(d, pt_seg_nb(x1, y1, ax, ay, bx, by))
        d = min(d, pt_seg_nb(x0, y1, ax, ay, bx, by))
        if d < best:
            best = d
    return best


@njit(cache=True)
def seg_circle_min_nb(ax, ay, bx, by, circles):  # pragma: no cover
    """Smallest surface distance from segment a-b to any circle (negative inside)."""
    best = math.inf
    for k in range(circles.shape[0]):
        d = pt_seg_nb(circles[k, 0], circles[k, 1], ax, ay, bx, by) - circles[k, 2]
        if d < best:
            best = d
    return best


@njit(cache=True)
def moving_min_nb(a0x, a0y, a1x, a1y, b0, b1, radii):  # pragma: no cover
    """Smallest surface distance between a point moving a0→a1 and discs moving b0→b1
    (rows of ``b0``, ``b1``; radii ``radii``) over the same interval."""
    best = math.inf
    for k in range(b0.shape[0]):
        px = b0[k, 0] - a0x
        py = b0[k, 1] - a0y
        qx = (b1[k, 0] - b0[k, 0]) - (a1x - a0x)
        qy = (b1[k, 1] - b0[k, 1]) - (a1y - a0y)
        qq = qx * qx + qy * qy
        s = 0.0
        if qq > 0.0:
            s = min(max(-(px * qx + py * qy) / qq, 0.0), 1.0)
        dx = px + s * qx
        dy = py + s * qy
        d = math.sqrt(dx * dx + dy * dy) - radii[k]
        if d < best:
            best = d
    return best


@njit(cache=True, fastmath=True)
def relation_core_nb(pos, vel, cls, table, alpha, beta, d_max, v_max, d_th, v_still, omega,
                     prev_r, src, attn, weights, raw):  # pragma: no cover
    """Eqs 1, 4 and 5 of the relation graph for all pairs, row by row.

    ``table`` is γF by node class; ``src[i]`` the row of node i in ``prev_r`` (-1: new
    node, its pairs start from eq 1); ``attn`` an (n, n) external attention or (0, 0) for
    Attn = eq 1's strength. Writes eq 4's W into ``weights`` and eq 5's R into ``raw``.
    Mirrors ``reasoning.pipeline.reference_relation_graph`` (tested against it). Rows are
    computed whole (both triangles) because contiguous writes beat halving the work.
    """
    n = pos.shape[0]
    external = attn.shape[0] == n and n > 0
    ux = np.empty(n)
    uy = np.empty(n)
    for i in range(n):
        s = math.sqrt(2.0) * max(math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2), v_still)
        ux[i] = vel[i, 0] / s
        uy[i] = vel[i, 1] / s
    r0 = np.empty(n)
    inv_dmax = 1.0 / d_max
    inv_vmax = 1.0 / v_max
    inv_dth = 1.0 / d_th
    for i in range(n):
        px, py, vx, vy, ci = pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1], cls[i]
        rowmax = 0.0
        for j in range(n):
            dx = px - pos[j, 0]
            dy = py - pos[j, 1]
            d = math.sqrt(dx * dx + dy * dy)
            closing = -(dx * (vx - vel[j, 0]) + dy * (vy - vel[j, 1])) / max(d, 1e-12)
            spatial = min(max(1.0 - d * inv_dmax, 0.0), 1.0) * alpha
            motion = min(max(closing * inv_vmax, -1.0), 1.0) * beta
            r = min(max(spatial + motion + table[ci, cls[j]], 0.0), 1.0)
            r0[j] = r
            a = attn[i, j] if external else r
            w = a * math.exp(-d * inv_dth)
            if j == i:
                w = 0.0
            weights[i, j] = w
            rowmax = max(rowmax, w)
        si = src[i]
        for j in range(n):
            corr = min(max(0.5 + ux[i] * ux[j] + uy[i] * uy[j], 0.0), 1.0)
            hist = r0[j]
            if si >= 0 and src[j] >= 0:
                hist = prev_r[si, src[j]]
            # W / max W first: stays in [0, 1] even for a row of subnormal weights.
            norm = weights[i, j] / rowmax if rowmax > 0.0 else 0.0
            value = min(max(norm * corr * (1.0 - omega) + omega * hist, 0.0), 1.0)
            raw[i, j] = 0.0 if j == i else value


@njit(cache=True, fastmath=False)
def grid_astar_nb(occ, penalty, si, sj, gi, gj):  # pragma: no cover
    """8-connected A* from cell ``(si, sj)`` to ``(gi, gj)`` on the boolean grid ``occ``
    (True: blocked; the start cell itself is never checked).

    A move into cell n costs ``w`` (1 or √2), or ``w * penalty[n]`` when ``penalty`` is a
    grid of ``occ``'s shape; a ``(0, 0)`` ``penalty`` means none. Returns the cells
    ``(K, 2)`` from start to goal, or ``(0, 2)`` when the goal cannot be reached.

    Mirrors ``controllers.global_planner._grid_astar_cells_py`` bit for bit (tested): the
    same move order and weights, heuristic ``hypot`` (numba's ``math.hypot`` calls the C
    ``hypot`` that ``np.hypot`` calls; CPython's own ``math.hypot`` rounds differently),
    heap entries ``(f, d, i, j)`` ordered as Python orders ``(f, d, (i, j))``, skipping
    closed cells on pop, the strict ``nd < dist`` test, and stopping when the goal pops.
    Every entry is distinct (a cell is pushed again only with a strictly smaller ``d``),
    so the pop order is fixed by the ordering alone.
    """
    nx, ny = occ.shape
    use_penalty = penalty.size > 0
    diag = 2.0 ** 0.5
    mi = (1, -1, 0, 0, 1, 1, -1, -1)
    mj = (0, 0, 1, -1, 1, -1, 1, -1)
    mw = (1.0, 1.0, 1.0, 1.0, diag, diag, diag, diag)
    dist = np.full((nx, ny), np.inf)
    parent = np.full((nx, ny), -1, dtype=np.int64)
    closed = np.zeros((nx, ny), dtype=np.bool_)
    dist[si, sj] = 0.0
    heap = [(0.0, 0.0, si, sj)]
    found = False
    while len(heap) > 0:
        _, d, ci, cj = heapq.heappop(heap)
        if closed[ci, cj]:
            continue
        closed[ci, cj] = True
        if ci == gi and cj == gj:
            found = True
            break
        for k in range(8):
            ni = ci + mi[k]
            nj = cj + mj[k]
            if ni < 0 or ni >= nx or nj < 0 or nj >= ny or occ[ni, nj]:
                continue
            if use_penalty:
                nd = d + mw[k] * penalty[ni, nj]
            else:
                nd = d + mw[k]
            if nd < dist[ni, nj]:
                dist[ni, nj] = nd
                parent[ni, nj] = ci * ny + cj
                h = math.hypot(ni - gi, nj - gj)
                heapq.heappush(heap, (nd + h, nd, ni, nj))
    if not found:
        return np.empty((0, 2), dtype=np.int64)
    count = 1
    ci, cj = gi, gj
    while ci != si or cj != sj:
        p = parent[ci, cj]
        ci = p // ny
        cj = p % ny
        count += 1
    cells = np.empty((count, 2), dtype=np.int64)
    ci, cj = gi, gj
    for k in range(count - 1, -1, -1):
        cells[k, 0] = ci
        cells[k, 1] = cj
        if k > 0:
            p = parent[ci, cj]
            ci = p // ny
            cj = p % ny
    return cells


# ----------------------------------------------------------------------------- numpy's rules
# numpy's element rules for NaN, ties and signed zeros, for kernels that must give the bits
# of a numpy reference (docs/design.md, determinism): one home for every module's kernels.


@njit(cache=True, inline="always")
def _cell_window_nb(xs, ys, x_lo, x_hi, y_lo, y_hi):  # pragma: no cover
    """``np.searchsorted`` (left) of the window's bounds in the sorted cell centres."""
    nx, ny = xs.shape[0], ys.shape[0]
    return (searchsorted_left_nb(xs, x_lo, 0, nx), searchsorted_left_nb(xs, x_hi, 0, nx),
            searchsorted_left_nb(ys, y_lo, 0, ny), searchsorted_left_nb(ys, y_hi, 0, ny))


@njit(cache=True, fastmath=False)
def occupancy_grid_nb(xs, ys, w, h, boxes, circles, inflate, inflate2, rr, rr2):  # pragma: no cover
    """``geometry.occupancy_grid_reference``'s loops: the wall bands, then each box's and
    each circle's window of cells (``np.searchsorted`` bounds) marked where the squared
    distance is below the squared radius (``inflate2``, ``rr2`` computed by the caller)."""
    nx, ny = xs.shape[0], ys.shape[0]
    occ = np.zeros((nx, ny), np.bool_)
    x_hi, y_hi = w - inflate, h - inflate
    for i in range(nx):
        band = xs[i] < inflate or xs[i] > x_hi
        for j in range(ny):
            occ[i, j] = band or ys[j] < inflate or ys[j] > y_hi
    for b in range(boxes.shape[0]):
        x0, y0, x1, y1 = boxes[b, 0], boxes[b, 1], boxes[b, 2], boxes[b, 3]
        i0, i1, j0, j1 = _cell_window_nb(xs, ys, x0 - inflate, x1 + inflate, y0 - inflate, y1 + inflate)
        if i0 >= i1 or j0 >= j1:
            continue
        for i in range(i0, i1):
            cx = max(max(x0 - xs[i], xs[i] - x1), 0.0)
            for j in range(j0, j1):
                cy = max(max(y0 - ys[j], ys[j] - y1), 0.0)
                if cx * cx + cy * cy < inflate2:
                    occ[i, j] = True
    for c in range(circles.shape[0]):
        px, py, r = circles[c, 0], circles[c, 1], rr[c]
        i0, i1, j0, j1 = _cell_window_nb(xs, ys, px - r, px + r, py - r, py + r)
        if i0 >= i1 or j0 >= j1:
            continue
        for i in range(i0, i1):
            dx = xs[i] - px
            for j in range(j0, j1):
                dy = ys[j] - py
                if dx * dx + dy * dy < rr2[c]:
                    occ[i, j] = True
    return occ


@njit(cache=True, inline="always")
def _grid_free_nb(free, inv, x, y):  # pragma: no cover
    """The planner's state check: the cell under ``(x, y)`` (truncated, as ``int()``) is free."""
    i, j = int(x * inv), int(y * inv)
    return 0 <= i < free.shape[0] and 0 <= j < free.shape[1] and free[i, j]


@njit(cache=True, fastmath=False)
def grid_motion_free_nb(free, inv, x1, y1, x2, y2, longest):  # pragma: no cover
    """OMPL's ``DiscreteMotionValidator::checkMotion(s1, s2)`` in R² over a free-cell grid:
    ``s2`` and the interpolated states ``s1 + (s2 - s1)·k/n``, ``k = 1 … n − 1``, with
    ``n = ceil(|s2 − s1| / longest)`` (``validSegmentCount``), all free. ``s1`` is assumed
    valid, as OMPL does. The same states and the same floating-point steps as OMPL's, so the
    same answer; one call per motion instead of one Python callback per state."""
    if not _grid_free_nb(free, inv, x2, y2):
        return False
    dx, dy = x2 - x1, y2 - y1
    n = int(math.ceil(math.sqrt(dx * dx + dy * dy) / longest))
    for k in range(1, n):
        t = k / n
        if not _grid_free_nb(free, inv, x1 + dx * t, y1 + dy * t):
            return False
    return True


@njit(cache=True)
def grid_reachable_nb(free, si, sj, gi, gj, reach):  # pragma: no cover
    """Whether free cell ``(gi, gj)`` is reachable from free cell ``(si, sj)`` by steps of at
    most ``reach`` cells in each axis, every cell on the way free.

    A greedy best-first search (nearest to the goal first): exact, as any complete search of
    the component is, and quick both ways here: in open scenes it runs nearly straight to
    the goal, and where the goal is cut off the start's component is small."""
    nx, ny = free.shape
    if not (free[si, sj] and free[gi, gj]):
        return False
    seen = np.zeros((nx, ny), np.bool_)
    seen[si, sj] = True
    heap = [(float((si - gi) ** 2 + (sj - gj) ** 2), si, sj)]
    while len(heap) > 0:
        _, ci, cj = heapq.heappop(heap)
        if ci == gi and cj == gj:
            return True
        for ni in range(max(ci - reach, 0), min(ci + reach + 1, nx)):
            for nj in range(max(cj - reach, 0), min(cj + reach + 1, ny)):
                if free[ni, nj] and not seen[ni, nj]:
                    seen[ni, nj] = True
                    heapq.heappush(heap, (float((ni - gi) ** 2 + (nj - gj) ** 2), ni, nj))
    return False


@njit(cache=True, error_model="numpy")
def np_minimum_nb(a, b):  # pragma: no cover
    """``np.minimum(a, b)``: NaN propagates; ``b`` on ties (signed zeros)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a < b else b


@njit(cache=True, error_model="numpy")
def np_maximum_nb(a, b):  # pragma: no cover
    """``np.maximum(a, b)``: NaN propagates; ``b`` on ties (signed zeros)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a > b else b


@njit(cache=True, error_model="numpy")
def np_clip_nb(x, lo, hi):  # pragma: no cover
    """``np.clip(x, lo, hi)`` for floats with scalar bounds, NaN and signed zeros included."""
    if x != x:
        return x
    if lo != lo:
        return lo
    t = lo if x < lo else x
    if hi != hi:
        return hi
    return hi if t > hi else t


@njit(cache=True, error_model="numpy")
def nan_last_less_nb(a, b):  # pragma: no cover
    """numpy's sort order: NaN after everything."""
    return a < b or (b != b and a == a)


@njit(cache=True, error_model="numpy", inline="always")
def searchsorted_left_nb(arr, key, lo, hi):  # pragma: no cover
    """``np.searchsorted(arr, key, side="left")``'s bisection of sorted ``arr[lo:hi]``, NaN last."""
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        if nan_last_less_nb(arr[mid], key):
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(cache=True, error_model="numpy", inline="always")
def searchsorted_right_nb(arr, key, lo, hi):  # pragma: no cover
    """``np.searchsorted(arr, key, side="right")``'s bisection of sorted ``arr[lo:hi]``, NaN last."""
    while lo < hi:
        mid = lo + ((hi - lo) >> 1)
        if nan_last_less_nb(key, arr[mid]):
            hi = mid
        else:
            lo = mid + 1
    return lo


def clip_scalar_bounds(x: float, lo: float, hi: float) -> float:
    """``np.clip(x, lo, hi)`` of Python floats with scalar bounds, bit for bit, in plain Python
    (no numba dispatch on a scalar): a NaN bound wins, then a NaN ``x``; ties keep ``x``."""
    if lo != lo:
        return lo
    if hi != hi:
        return hi
    if x != x:
        return x
    m = x if x >= lo else lo
    return m if m <= hi else hi
