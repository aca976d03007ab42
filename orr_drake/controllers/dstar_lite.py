"""D* Lite (Koenig & Likhachev 2002, the optimized version with the key modifier k_m) on an
8-connected 2D grid with per-cell traversal costs.

Graph model:
    * cell ``(i, j)`` has a cost multiplier ``cost[i, j]`` >= 1 (1 = free floor, larger =
      discouraged, ``inf`` = blocked);
    * moving between neighbours ``u`` and ``v`` costs ``step * (cost[u] + cost[v]) / 2`` with
      ``step = resolution`` for a side move and ``sqrt(2) * resolution`` for a diagonal one,
      so the graph is undirected (``Pred = Succ``), which D* Lite's backward search needs
      (internally rounded to whole units of 1e-4 cells, so that sums are exact; multipliers
      up to ~1e8 stay exact);
    * a diagonal move is blocked when either cell it cuts past is blocked (no corner
      cutting through walls).

The heuristic is the octile distance times ``resolution``; it is consistent because every
cost multiplier is at least 1 (checked on input).

The search state lives in flat numpy arrays (``g``, ``rhs``, the open list's keys) and a
binary heap of ``(k1, k2, cell)`` entries with lazy deletion: a heap entry is live only
while its cell is open with exactly that key. The loops are compiled with numba, all in one
kernel (``_kernel``) whose helpers are closures over its arrays: the pure-Python version
costs ~10x more per expansion, helpers that take the arrays as arguments cost ~6x more
(reference counting, see ``_kernel``), and the planner runs every 0.05 s tick. Ties are
broken by cell index, so results are deterministic.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from numba import njit

# Edge costs are whole numbers of units (a side step between free cells = _SIDE, a diagonal
# = _DIAG ~ sqrt(2) * _SIDE, 0.0015 % short), so g, rhs and the keys are sums of integers,
# exact in float64. With float costs the start's key and the key of a node on the straight
# line to it differ by an ulp (g + h vs. the path summed edge by edge), which makes the
# search stop early with stale g-values (seen in tests): exact arithmetic removes that.
_SIDE = 10000.0
_DIAG = 14142.0
# Neighbour offsets: side moves first, then diagonals; the order fixes tie-breaking.
_DI = np.array([1, -1, 0, 0, 1, 1, -1, -1], dtype=np.int64)
_DJ = np.array([0, 0, 1, -1, 1, -1, 1, -1], dtype=np.int64)
# meta slots: heap size, expansions, start, goal
_HSIZE, _EXP, _START, _GOAL = 0, 1, 2, 3
# The per-cell search arrays; what DStarLite.copy syncs.
_CELL_ARRAYS = ("_cost", "_g", "_rhs", "_kk1", "_kk2", "_inopen")
# Placeholders for _kernel's array arguments an operation does not read.
_NO_CELLS = np.zeros(1, dtype=np.int64)
_NO_COSTS = np.zeros(1)
# Versions of planner states, for DStarLite.copy's lineage check (they only choose between
# a full and a partial copy of the same state, never change a result).
_VERSIONS = itertools.count(1)


# ----------------------------------------------------------------------------- kernels


@njit(cache=True, inline="always")
def _less(a1, a2, an, b1, b2, bn):  # pragma: no cover - compiled
    if a1 != b1:
        return a1 < b1
    if a2 != b2:
        return a2 < b2
    return an < bn


@njit(cache=True, inline="always")
def _h(ai, aj, bi, bj):  # pragma: no cover - compiled
    # Octile distance in integer units between cells (ai, aj) and (bi, bj).
    dx = abs(ai - bi)
    dy = abs(aj - bj)
    if dx > dy:
        return _SIDE * dx + (_DIAG - _SIDE) * dy
    return _SIDE * dy + (_DIAG - _SIDE) * dx


# _kernel's operations.
_OP_UPDATE_VERTEX, _OP_UPDATE_CELLS, _OP_COMPUTE, _OP_PATH = 0, 1, 2, 3


@njit(cache=True)
def _kernel(op, cells, new_costs, out, cost, g, rhs, kk1, kk2, inopen, hk1, hk2, hn, meta, km, nx, ny,
            mark, dirty, dl):  # pragma: no cover - compiled
    """All of D* Lite's loops, one operation per call (``op``):

    * ``_OP_UPDATE_VERTEX``: UpdateVertex(``cells[0]``); returns 0;
    * ``_OP_UPDATE_CELLS``: set ``cost[cells] = new_costs`` and repair the rhs of every
      vertex with a changed incident edge; returns the number of vertices re-queued;
    * ``_OP_COMPUTE``: ComputeShortestPath; returns 0;
    * ``_OP_PATH``: the start-to-goal cells by greedy descent on ``edge cost + g`` into
      ``out``; returns their number (0: no usable path).

    The helpers are closures over the kernel's arrays rather than functions taking them:
    numba increments and decrements an atomic reference count for every array passed to a
    call, even an inlined one, and with ~20 such calls per expansion that was ~80% of the
    search time (measured with ``perf``: 5.8x faster in this form, the same expansions).
    Cells travel through the loops as ``(i, j)`` pairs besides their flat index.
    """
    goal = meta[_GOAL]
    start = meta[_START]
    si = start // ny
    sj = start - si * ny

    def touch(u):
        # Note cell u as changed since this planner was last synced (see DStarLite.copy).
        if not dirty[u]:
            dirty[u] = True
            dl[0] += 1
            dl[dl[0]] = u

    def push(k1, k2, n):
        i = meta[_HSIZE]
        meta[_HSIZE] = i + 1
        while i > 0:
            p = (i - 1) >> 1
            if _less(k1, k2, n, hk1[p], hk2[p], hn[p]):
                hk1[i] = hk1[p]
                hk2[i] = hk2[p]
                hn[i] = hn[p]
                i = p
            else:
                break
        hk1[i] = k1
        hk2[i] = k2
        hn[i] = n

    def pop():
        size = meta[_HSIZE] - 1
        meta[_HSIZE] = size
        if size > 0:
            k1 = hk1[size]
            k2 = hk2[size]
            n = hn[size]
            i = 0
            while True:
                c = 2 * i + 1
                if c >= size:
                    break
                if c + 1 < size and _less(hk1[c + 1], hk2[c + 1], hn[c + 1], hk1[c], hk2[c], hn[c]):
                    c += 1
                if _less(hk1[c], hk2[c], hn[c], k1, k2, n):
                    hk1[i] = hk1[c]
                    hk2[i] = hk2[c]
                    hn[i] = hn[c]
                    i = c
                else:
                    break
            hk1[i] = k1
            hk2[i] = k2
            hn[i] = n

    def compact():
        # Rebuild the heap from the open set alone: drops every stale entry (when it is full).
        meta[_HSIZE] = 0
        for n in range(inopen.shape[0]):
            if inopen[n]:
                push(kk1[n], kk2[n], n)

    def edge(ui, uj, k):
        # Neighbour k of (ui, uj): (v, vi, vj, cost of the move); v = -1 off the grid.
        di = _DI[k]
        dj = _DJ[k]
        vi = ui + di
        vj = uj + dj
        if vi < 0 or vi >= nx or vj < 0 or vj >= ny:
            return -1, vi, vj, np.inf
        v = vi * ny + vj
        cu = cost[ui * ny + uj]
        cv = cost[v]
        if cu == np.inf or cv == np.inf:
            return v, vi, vj, np.inf
        if di != 0 and dj != 0:
            if cost[vi * ny + uj] == np.inf or cost[ui * ny + vj] == np.inf:
                return v, vi, vj, np.inf
            return v, vi, vj, math.floor(_DIAG * 0.5 * (cu + cv) + 0.5)
        return v, vi, vj, math.floor(_SIDE * 0.5 * (cu + cv) + 0.5)

    def best_rhs(ui, uj):
        best = np.inf
        for k in range(8):
            v, _, _, c = edge(ui, uj, k)
            if v >= 0 and c + g[v] < best:
                best = c + g[v]
        return best

    def update_vertex(u, ui, uj):
        touch(u)
        if g[u] != rhs[u]:
            m = min(g[u], rhs[u])
            k1 = m + _h(si, sj, ui, uj) + km
            if not inopen[u] or kk1[u] != k1 or kk2[u] != m:
                if meta[_HSIZE] >= hn.shape[0]:
                    compact()
                kk1[u] = k1
                kk2[u] = m
                inopen[u] = True
                push(k1, m, u)
        else:
            inopen[u] = False

    if op == _OP_UPDATE_VERTEX:
        u = cells[0]
        update_vertex(u, u // ny, u % ny)
        return 0

    if op == _OP_UPDATE_CELLS:
        # A cell's cost enters the edges to its 8 neighbours and, as a corner, the
        # diagonals between two of its neighbours: so the affected vertices are the cell and
        # its 8 neighbours. Recomputing their rhs from scratch is equivalent to the paper's
        # per-edge rule and simpler with cell (rather than edge) costs.
        touched = np.empty(9 * cells.shape[0], dtype=np.int64)
        nt = 0
        for idx in range(cells.shape[0]):
            u = cells[idx]
            if cost[u] == new_costs[idx]:
                continue
            cost[u] = new_costs[idx]
            touch(u)
            ui = u // ny
            uj = u - ui * ny
            for di in range(-1, 2):
                for dj in range(-1, 2):
                    vi = ui + di
                    vj = uj + dj
                    if vi < 0 or vi >= nx or vj < 0 or vj >= ny:
                        continue
                    v = vi * ny + vj
                    if not mark[v]:
                        mark[v] = True
                        touched[nt] = v
                        nt += 1
        for t in range(nt):
            v = touched[t]
            mark[v] = False
            vi = v // ny
            vj = v - vi * ny
            if v != goal:
                rhs[v] = best_rhs(vi, vj)
            update_vertex(v, vi, vj)
        return nt

    if op == _OP_PATH:
        if g[start] == np.inf:
            return 0
        out[0] = start
        n = 1
        u = start
        ui = si
        uj = sj
        while u != goal:
            best = np.inf
            nxt = -1
            ni = 0
            nj = 0
            for k in range(8):
                v, vi, vj, c = edge(ui, uj, k)
                if v >= 0 and c + g[v] < best:
                    best = c + g[v]
                    nxt = v
                    ni = vi
                    nj = vj
            if nxt < 0 or best == np.inf or n >= out.shape[0]:
                return 0  # inconsistent descent: no usable path
            out[n] = nxt
            n += 1
            u = nxt
            ui = ni
            uj = nj
        return n

    # _OP_COMPUTE
    while True:
        while meta[_HSIZE] > 0:  # drop stale heap entries
            top = hn[0]
            if inopen[top] and hk1[0] == kk1[top] and hk2[0] == kk2[top]:
                break
            pop()
        if meta[_HSIZE] == 0:
            break
        ms = min(g[start], rhs[start])
        s1 = ms + km  # h(start, start) = 0
        t1 = hk1[0]
        t2 = hk2[0]
        top_lower = t1 < s1 or (t1 == s1 and t2 < ms)
        if not (top_lower or rhs[start] != g[start]):
            break
        u = hn[0]
        ui = u // ny
        uj = u - ui * ny
        pop()
        touch(u)
        inopen[u] = False
        mu = min(g[u], rhs[u])
        n1 = mu + _h(si, sj, ui, uj) + km
        if t1 < n1 or (t1 == n1 and t2 < mu):
            # The key was a lower bound from before the start moved: re-queue with the true key.
            kk1[u] = n1
            kk2[u] = mu
            inopen[u] = True
            push(n1, mu, u)
            continue
        meta[_EXP] += 1
        if g[u] > rhs[u]:
            g[u] = rhs[u]
            for k in range(8):
                s, vi, vj, c = edge(ui, uj, k)
                if s < 0 or s == goal:
                    continue
                if c + g[u] < rhs[s]:
                    rhs[s] = c + g[u]
                    update_vertex(s, vi, vj)
        else:
            g_old = g[u]
            g[u] = np.inf
            for k in range(8):
                s, vi, vj, c = edge(ui, uj, k)
                if s < 0 or s == goal:
                    continue
                if rhs[s] == c + g_old:
                    rhs[s] = best_rhs(vi, vj)
                update_vertex(s, vi, vj)
            if u != goal:
                rhs[u] = best_rhs(ui, uj)
            update_vertex(u, ui, uj)
    return 0


# ----------------------------------------------------------------------------- class


def _check_costs(costs: np.ndarray, what: str) -> None:
    if np.any(np.isnan(costs)) or np.any(costs < 1.0):
        bad = costs[np.isnan(costs) | (costs < 1.0)].flat[0]
        raise ValueError(f"DStarLite: {what} must be >= 1 (1 = free) or inf (blocked), got {bad}")


class DStarLite:
    """Incremental shortest paths to a fixed goal from a moving start (D* Lite, optimized).

    Args:
        cost_grid: ``(nx, ny)`` per-cell cost multipliers, >= 1, ``inf`` = blocked.
        goal_cell: ``(i, j)`` of the goal.
        start_cell: ``(i, j)`` of the start.
        resolution: cell size (m); a side move between two free cells costs this much.

    Typical use per tick: ``move_start``, ``update_cells``, ``compute_shortest_path``,
    ``path``. ``expansions`` counts vertex expansions since the last ``reset_expansions``.
    """

    def __init__(self, cost_grid: np.ndarray, goal_cell: tuple[int, int], start_cell: tuple[int, int],
                 resolution: float = 0.1) -> None:
        cost_grid = np.asarray(cost_grid, dtype=np.float64)
        if cost_grid.ndim != 2 or min(cost_grid.shape) < 1:
            raise ValueError(f"DStarLite: cost_grid must be a non-empty 2D array, got {cost_grid.shape}")
        _check_costs(cost_grid, "cost_grid")
        if not resolution > 0:
            raise ValueError(f"DStarLite: resolution must be > 0, got {resolution!r}")
        self.shape: tuple[int, int] = (int(cost_grid.shape[0]), int(cost_grid.shape[1]))
        self.resolution = float(resolution)
        n = self.shape[0] * self.shape[1]
        self._cost = cost_grid.ravel().copy()
        self._g = np.full(n, np.inf)
        self._rhs = np.full(n, np.inf)
        self._kk1 = np.zeros(n)
        self._kk2 = np.zeros(n)
        self._inopen = np.zeros(n, dtype=np.bool_)
        self._mark = np.zeros(n, dtype=np.bool_)
        self._dirty = np.zeros(n, dtype=np.bool_)  # cells changed since the last sync (copy)
        self._dl = np.zeros(n + 1, dtype=np.int64)  # [count, cells...] of the same
        self._version = next(_VERSIONS)
        self._base_version = 0  # a new planner derives from no other state
        cap = 2 * n + 16  # compaction keeps at most n live entries, so this never overflows
        self._hk1 = np.zeros(cap)
        self._hk2 = np.zeros(cap)
        self._hn = np.zeros(cap, dtype=np.int64)
        self._meta = np.zeros(4, dtype=np.int64)
        self._km = 0.0
        goal = self._flat(goal_cell)
        start = self._flat(start_cell)
        self._meta[_GOAL] = goal
        self._meta[_START] = start
        self._last = start
        self._rhs[goal] = 0.0
        self._update_vertex(goal)

    # -- helpers
    def _flat(self, cell: tuple[int, int]) -> int:
        i, j = int(cell[0]), int(cell[1])
        if not (0 <= i < self.shape[0] and 0 <= j < self.shape[1]):
            raise ValueError(f"DStarLite: cell {cell!r} outside the grid {self.shape}")
        return i * self.shape[1] + j

    def _cell(self, n: int) -> tuple[int, int]:
        return int(n // self.shape[1]), int(n % self.shape[1])

    def _run(self, op: int, cells: np.ndarray | None = None, new_costs: np.ndarray | None = None,
             out: np.ndarray | None = None) -> int:
        """One ``_kernel`` operation on this planner's arrays."""
        cells = _NO_CELLS if cells is None else cells
        new_costs = _NO_COSTS if new_costs is None else new_costs
        out = _NO_CELLS if out is None else out
        return int(_kernel(op, cells, new_costs, out, self._cost, self._g, self._rhs, self._kk1, self._kk2,
                           self._inopen, self._hk1, self._hk2, self._hn, self._meta, self._km, self.shape[0],
                           self.shape[1], self._mark, self._dirty, self._dl))

    def _update_vertex(self, u: int) -> None:
        self._version = next(_VERSIONS)
        self._run(_OP_UPDATE_VERTEX, np.array([u], dtype=np.int64))

    # -- API
    @property
    def expansions(self) -> int:
        """Vertices expanded since construction or the last ``reset_expansions``."""
        return int(self._meta[_EXP])

    def reset_expansions(self) -> None:
        """Set the expansion counter to 0."""
        self._version = next(_VERSIONS)
        self._meta[_EXP] = 0

    @property
    def start(self) -> tuple[int, int]:
        """Current start cell."""
        return self._cell(int(self._meta[_START]))

    @property
    def goal(self) -> tuple[int, int]:
        """Goal cell."""
        return self._cell(int(self._meta[_GOAL]))

    @property
    def cost_grid(self) -> np.ndarray:
        """Current cost grid ``(nx, ny)`` (a read-only view: change it with ``update_cells``)."""
        view = self._cost.reshape(self.shape).view()
        view.flags.writeable = False
        return view

    def compute_shortest_path(self) -> None:
        """Expand vertices until the start is consistent and no open key is below its key."""
        self._version = next(_VERSIONS)
        self._run(_OP_COMPUTE)

    def update_cells(self, cells: np.ndarray, new_costs: np.ndarray | float) -> int:
        """Change the cost of ``cells`` (``(K, 2)`` cell indices, or ``(K,)`` flat indices)
        to ``new_costs`` (``(K,)`` or a scalar). Returns the number of vertices re-queued.
        Call ``compute_shortest_path`` afterwards.
        """
        cells = np.asarray(cells, dtype=np.int64)
        if cells.ndim == 2:
            if cells.shape[1] != 2:
                raise ValueError(f"DStarLite.update_cells: cells must be (K, 2) or (K,), got {cells.shape}")
            if len(cells) and (np.any(cells < 0) or np.any(cells >= np.array(self.shape))):
                raise ValueError("DStarLite.update_cells: a cell is outside the grid")
            flat = cells[:, 0] * self.shape[1] + cells[:, 1]
        else:
            flat = cells.reshape(-1)
            if len(flat) and (flat.min() < 0 or flat.max() >= self._cost.size):
                raise ValueError("DStarLite.update_cells: a cell is outside the grid")
        costs = np.broadcast_to(np.asarray(new_costs, dtype=np.float64), flat.shape).copy()
        _check_costs(costs, "new_costs")
        if len(flat) == 0:
            return 0
        self._version = next(_VERSIONS)
        return self._run(_OP_UPDATE_CELLS, flat, costs)

    def move_start(self, new_start_cell: tuple[int, int]) -> None:
        """Move the start (the robot) to ``new_start_cell``; raises k_m by the heuristic
        distance moved so that queued keys stay lower bounds (no re-keying of the queue)."""
        s = self._flat(new_start_cell)
        if s == self._meta[_START]:
            return
        self._version = next(_VERSIONS)
        ny = self.shape[1]
        self._km += _h(self._last // ny, self._last % ny, s // ny, s % ny)
        self._last = s
        self._meta[_START] = s

    def _path_flat(self) -> np.ndarray:
        out = np.empty(self._cost.size, dtype=np.int64)
        return out[:self._run(_OP_PATH, out=out)]

    def path(self) -> list[tuple[int, int]]:
        """Cells from the start to the goal by greedy descent on ``edge cost + g``;
        empty when the goal is unreachable. Call after ``compute_shortest_path``."""
        ny = self.shape[1]
        return [(int(n // ny), int(n % ny)) for n in self._path_flat()]

    def path_array(self) -> np.ndarray:
        """``path()`` as an ``(L, 2)`` int array (faster for long paths)."""
        flat = self._path_flat()
        return np.column_stack([flat // self.shape[1], flat % self.shape[1]])

    def cost_to_goal(self) -> float:
        """Cost (m x cost multiplier) of the shortest path from the start; ``inf`` when
        unreachable."""
        return float(self._g[self._meta[_START]]) * self.resolution / _SIDE

    def g_grid(self) -> np.ndarray:
        """Copy of the g-values ``(nx, ny)`` in metres (cost to goal where computed)."""
        return self._g.reshape(self.shape) * (self.resolution / _SIDE)

    def derives_from(self, other: DStarLite) -> bool:
        """True when this planner was copied from ``other`` and ``other`` has not changed
        since: ``self.copy(into=other)`` then only writes the cells this one changed."""
        return other._version == self._base_version and other.shape == self.shape

    def copy(self, into: DStarLite | None = None) -> DStarLite:
        """Independent copy of the search state.

        ``into``: a planner of the same grid whose arrays are overwritten instead of
        allocating new ones (the caller guarantees nothing else reads it): writing into
        memory already in use avoids the page faults of a fresh multi-MB array. When this
        planner ``derives_from(into)`` (the double buffering of ``DStarLitePlanner``: the
        previous tick's state is the spare), only the cells changed since are written, a
        few hundred instead of the whole grid (a 300 x 400 grid is ~5 MB of arrays);
        otherwise every array is copied (only the live part of the heap, always).
        """
        if into is None or into.shape != self.shape or into is self:
            new = object.__new__(DStarLite)
            new.shape = self.shape
            new.resolution = self.resolution
            for name in (*_CELL_ARRAYS, "_meta"):
                setattr(new, name, getattr(self, name).copy())
            new._mark = np.zeros_like(self._mark)
            new._dirty = np.zeros_like(self._dirty)
            new._dl = np.zeros_like(self._dl)
            for name in ("_hk1", "_hk2", "_hn"):
                setattr(new, name, np.empty_like(getattr(self, name)))
        else:
            new = into
            new.resolution = self.resolution
            if self.derives_from(into):
                cells = self._dl[1:self._dl[0] + 1]
                for name in _CELL_ARRAYS:
                    getattr(new, name)[cells] = getattr(self, name)[cells]
            else:
                for name in _CELL_ARRAYS:
                    np.copyto(getattr(new, name), getattr(self, name))
            np.copyto(new._meta, self._meta)
            # _mark is all False between calls (_update_cells clears what it sets).
            new._dirty[new._dl[1:new._dl[0] + 1]] = False
            new._dl[0] = 0
        size = int(self._meta[_HSIZE])
        for name in ("_hk1", "_hk2", "_hn"):
            getattr(new, name)[:size] = getattr(self, name)[:size]
        new._km = self._km
        new._last = self._last
        new._base_version = self._version
        new._version = next(_VERSIONS)
        return new
