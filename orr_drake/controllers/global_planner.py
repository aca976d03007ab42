"""Global path planning on the static map: OMPL RRT* (sampling) + path simplification
(optimisation), with a grid A* fallback (paper §2.3).

Determinism: OMPL's ``RNG.setSeed`` complains once random numbers have been drawn, but it
still resets the global seed generator from which every *new* RNG (planner, samplers,
simplifier) takes its seed. Re-seeding right before building a fresh planner therefore
gives the same path for the same seed whatever ran before in the process (tested). OMPL
ignores seed 0, so episode seeds are mapped to a non-zero 32-bit value. The planner stops
on a cost threshold or an iteration budget, never on wall time, so results do not depend
on machine speed.
"""

from __future__ import annotations

import functools
import heapq

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from orr_drake._kernels import grid_astar_nb, grid_motion_free_nb, grid_reachable_nb
from orr_drake.geometry import grid_cell, occupancy_grid
from orr_drake.plants.layout import Layout

#: Extra clearance (m) beyond the robot radius demanded of planned states.
DEFAULT_MARGIN = 0.3
#: ``grid_astar_nb``'s "no clearance penalty".
_NO_PENALTY = np.zeros((0, 0))


def _ompl_seed(seed: int) -> int:
    # OMPL ignores seed 0; a large odd multiplier spreads nearby episode seeds apart.
    return (int(seed) * 2654435761 + 12345) % (2**31 - 1) + 1


def shortcut_path(layout: Layout, path: np.ndarray, radius: float) -> np.ndarray:
    """Greedy deterministic shortcutting: from each kept vertex jump to the farthest later
    vertex reachable in a straight line clear by ``radius``."""
    if len(path) <= 2:
        return path
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not layout.line_clear(path[i], path[j], radius):
            j -= 1
        out.append(path[j])
        i = j
    return np.array(out)


def path_is_clear(layout: Layout, path: np.ndarray, radius: float) -> bool:
    """True when every segment of ``path`` is clear of static shapes by ``radius``."""
    if len(path) == 0:
        return False
    if len(path) == 1:
        return bool(layout.static_clearance(path[:1])[0] >= radius)
    return all(layout.line_clear(path[k], path[k + 1], radius) for k in range(len(path) - 1))


def _astar_grids(
    layout: Layout, start: np.ndarray, goal: np.ndarray, radius: float, resolution: float,
    clearance_band: float, clearance_cost: float,
) -> tuple[np.ndarray, np.ndarray | None, tuple[int, int], tuple[int, int]]:
    """``grid_astar_path``'s search input: the inflated occupancy grid (start and goal cells
    cleared), the per-cell move-cost factor (None: none) and the start and goal cells."""
    inflate = radius + resolution * np.sqrt(0.5)
    occ = occupancy_grid(layout.size, layout.boxes, layout.circles, inflate, resolution)
    if clearance_cost > 0 and clearance_band > 0 and occ.any():
        from scipy import ndimage

        dist_to_occ = ndimage.distance_transform_edt(~occ) * resolution
        penalty = 1.0 + clearance_cost * np.clip(1.0 - (dist_to_occ - resolution) / clearance_band,
                                                 0.0, 1.0)
    else:
        penalty = None
    s = grid_cell(start, resolution, occ.shape)
    g = grid_cell(goal, resolution, occ.shape)
    occ[s] = occ[g] = False  # start and goal are known clear in continuous space
    return occ, penalty, s, g


def _grid_astar_cells_py(
    occ: np.ndarray, penalty: np.ndarray | None, s: tuple[int, int], g: tuple[int, int],
) -> np.ndarray | None:
    """The pure-Python A* that ``_kernels.grid_astar_nb`` compiles (its reference, tested
    bit for bit): cells ``(K, 2)`` from ``s`` to ``g``, or None when ``g`` is unreachable."""
    penalty = None if penalty is None else penalty.tolist()
    nx, ny = occ.shape
    moves = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
             (1, 1, 2**0.5), (1, -1, 2**0.5), (-1, 1, 2**0.5), (-1, -1, 2**0.5)]
    gi, gj = g
    dist = {s: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    heap = [(0.0, 0.0, s)]
    closed = set()
    while heap:
        _, d, c = heapq.heappop(heap)
        if c in closed:
            continue
        closed.add(c)
        if c == g:
            break
        ci, cj = c
        for di, dj, w in moves:
            ni, nj = ci + di, cj + dj
            if not (0 <= ni < nx and 0 <= nj < ny) or occ[ni, nj]:
                continue
            nd = d + (w if penalty is None else w * penalty[ni][nj])
            n = (ni, nj)
            if nd < dist.get(n, np.inf):
                dist[n] = nd
                parent[n] = c
                h = np.hypot(ni - gi, nj - gj)
                heapq.heappush(heap, (nd + h, nd, n))
    if g not in closed:
        return None
    cells = [g]
    while cells[-1] != s:
        cells.append(parent[cells[-1]])
    return np.array(cells[::-1], dtype=np.int64)


def _grid_astar_cells(
    occ: np.ndarray, penalty: np.ndarray | None, s: tuple[int, int], g: tuple[int, int],
) -> np.ndarray | None:
    """``_grid_astar_cells_py`` compiled: the same cells, or None."""
    cells = grid_astar_nb(occ, _NO_PENALTY if penalty is None else penalty, s[0], s[1], g[0], g[1])
    return None if len(cells) == 0 else cells


def _cells_to_path(
    layout: Layout, cells: np.ndarray, start: np.ndarray, goal: np.ndarray, resolution: float,
    shortcut_radius: float,
) -> np.ndarray:
    """Cell centres, with the exact start and goal at the ends, then shortcut."""
    pts = (np.asarray(cells, dtype=float) + 0.5) * resolution
    pts[0], pts[-1] = start, goal
    return shortcut_path(layout, pts, shortcut_radius)


def grid_astar_path(
    layout: Layout, start: np.ndarray, goal: np.ndarray, radius: float, resolution: float = 0.1,
    clearance_band: float = 0.0, clearance_cost: float = 0.0, shortcut_radius: float | None = None,
) -> np.ndarray | None:
    """8-connected A* on the occupancy grid inflated by ``radius`` (+ half a cell diagonal,
    so that every move between free neighbouring cell centres, diagonals included, stays
    clear: each point of it lies within half a diagonal of one of its ends), then shortcut.

    With ``clearance_cost > 0`` a move into a cell within ``clearance_band`` of the blocked
    cells costs up to ``1 + clearance_cost`` times more, so the route keeps to the middle of
    narrow gaps; shortcuts then must clear ``shortcut_radius`` (default ``radius``).

    The search runs compiled (``_kernels.grid_astar_nb``, bit for bit the Python
    ``_grid_astar_cells_py``).

    Returns ``(K, 2)`` world points from ``start`` to ``goal``, or None when no route exists.
    """
    occ, penalty, s, g = _astar_grids(layout, start, goal, radius, resolution, clearance_band,
                                      clearance_cost)
    cells = _grid_astar_cells(occ, penalty, s, g)
    if cells is None:
        return None
    return _cells_to_path(layout, cells, start, goal, resolution,
                          radius if shortcut_radius is None else shortcut_radius)


def _may_connect(free: np.ndarray, inv: float, start: np.ndarray, goal: np.ndarray,
                 longest: float) -> bool:
    """False only when no OMPL path over the free cells ``free`` can join start and goal.

    Every path OMPL accepts is a chain of checked states, each in a free cell and each at
    most ``longest`` from the next (a motion of length d is checked every d / ceil(d /
    longest)). Two points at most ``longest`` apart lie in cells at most
    ``floor(longest / res) + 1`` apart in each axis, so when the fill with steps of that many
    cells never meets the goal's cell, neither can RRT*: it would spend its whole iteration
    budget and return nothing (most indoor layouts at the full margin, which the grid
    fallback then plans with smaller margins). True otherwise, when OMPL decides."""
    reach = int(longest * inv + 1e-9) + 1
    si_, sj_ = int(start[0] * inv), int(start[1] * inv)
    gi_, gj_ = int(goal[0] * inv), int(goal[1] * inv)
    nx, ny = free.shape
    if not (0 <= si_ < nx and 0 <= sj_ < ny and 0 <= gi_ < nx and 0 <= gj_ < ny):
        return True  # outside the grid: leave it to OMPL
    return bool(grid_reachable_nb(free, si_, sj_, gi_, gj_, reach))


@functools.cache
def _grid_motion_validator_class(ob) -> type:
    """An OMPL ``MotionValidator`` whose ``checkMotion(s1, s2)`` is one compiled call
    (``_kernels.grid_motion_free_nb``) instead of one Python validity callback per
    interpolated state: the same states checked as OMPL's ``DiscreteMotionValidator``, so
    the same answers and the same plans (tests compare both). Built once, as OMPL is
    imported only when a plan needs it."""

    class GridMotionValidator(ob.MotionValidator):
        def __init__(self, si, free: np.ndarray, inv: float) -> None:
            super().__init__(si)
            self.free, self.inv, self.longest = free, inv, 0.0

        def checkMotion(self, s1, s2, *last_valid) -> bool:  # noqa: N802 (OMPL's name)
            if last_valid:  # the overload reporting the last valid state: not used here
                raise NotImplementedError("checkMotion with lastValid")
            return grid_motion_free_nb(self.free, self.inv, s1[0], s1[1], s2[0], s2[1], self.longest)

    return GridMotionValidator


def _ompl_path(
    layout: Layout, start: np.ndarray, goal: np.ndarray, radius: float, seed: int,
    cost_factor: float, max_iterations: int, extra_iterations: int, check_resolution: float,
    planner_name: str, fast: bool = True,
) -> np.ndarray | None:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    previous = ou.getLogLevel()
    ou.setLogLevel(ou.LogLevel.LOG_NONE)  # silences the reseed complaint and planner chatter
    try:
        ou.RNG.setSeed(_ompl_seed(seed))
        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0, radius)
        bounds.setHigh(0, layout.size[0] - radius)
        bounds.setLow(1, radius)
        bounds.setHigh(1, layout.size[1] - radius)
        space.setBounds(bounds)
        si = ob.SpaceInformation(space)

        # Conservative lookup instead of an exact distance per state (which made planning
        # take seconds): a cell is free when its centre clears radius + half a diagonal,
        # so every point inside it clears ``radius``.
        res = check_resolution
        free = ~occupancy_grid(layout.size, layout.boxes, layout.circles, radius + res * np.sqrt(0.5), res)
        free_rows = free.tolist()  # list indexing is cheaper than numpy scalar indexing
        inv = 1.0 / res
        nx, ny = free.shape

        def valid(state) -> bool:
            i, j = int(state[0] * inv), int(state[1] * inv)
            return 0 <= i < nx and 0 <= j < ny and free_rows[i][j]

        si.setStateValidityChecker(valid)
        extent = max(layout.size)
        si.setStateValidityCheckingResolution(check_resolution / extent)
        # ``fast=False``: OMPL's own motion checks and no fill, the reference tests compare with.
        motions = _grid_motion_validator_class(ob)(si, free, inv) if fast else None
        if motions is not None:
            si.setMotionValidator(motions)
        si.setup()
        longest = space.getLongestValidSegmentLength()  # known after setup
        if motions is not None:
            motions.longest = longest
        if fast and not _may_connect(free, inv, start, goal, longest):
            return None  # what RRT* would return after its whole iteration budget
        s = space.allocState()
        s[0], s[1] = float(start[0]), float(start[1])
        g = space.allocState()
        g[0], g[1] = float(goal[0]), float(goal[1])
        pdef = ob.ProblemDefinition(si)
        pdef.setStartAndGoalStates(s, g)
        objective = ob.PathLengthOptimizationObjective(si)
        straight = float(np.linalg.norm(goal - start))
        objective.setCostThreshold(ob.Cost(cost_factor * straight))
        pdef.setOptimizationObjective(objective)
        planner = og.BITstar(si) if planner_name == "bitstar" else og.RRTstar(si)
        if planner_name != "bitstar":
            planner.setRange(min(2.0, 0.25 * extent))
        planner.setProblemDefinition(pdef)
        planner.setup()
        calls = {"n": 0, "solved_at": None}

        def stop() -> bool:
            # Iteration budget instead of wall time: the planner polls this once per iteration.
            calls["n"] += 1
            if calls["solved_at"] is None and pdef.hasExactSolution():
                calls["solved_at"] = calls["n"]
            if calls["solved_at"] is not None and calls["n"] - calls["solved_at"] >= extra_iterations:
                return True
            return calls["n"] >= max_iterations

        planner.solve(ob.PlannerTerminationCondition(stop))
        if not pdef.hasExactSolution():
            return None
        path = pdef.getSolutionPath()
        simplifier = og.PathSimplifier(si)
        simplifier.simplifyMax(path)
        pts = np.array([[path.getState(i)[0], path.getState(i)[1]] for i in range(path.getStateCount())])
        return pts
    finally:
        ou.setLogLevel(previous)


def plan_global_path(
    layout: Layout,
    seed: int = 0,
    margin: float = DEFAULT_MARGIN,
    planner: str = "rrtstar",
    cost_factor: float = 1.2,
    max_iterations: int = 4000,
    extra_iterations: int = 300,
    check_resolution: float = 0.05,
    start: np.ndarray | None = None,
    goal: np.ndarray | None = None,
) -> np.ndarray:
    """A collision-free path ``(K, 2)`` from the layout's start to its goal on the static map.

    OMPL RRT* (or ``planner="bitstar"``) in R² with states valid when their static
    clearance is at least robot radius + ``margin`` and motions checked every
    ``check_resolution`` metres. It stops once the path is shorter than ``cost_factor`` ×
    the straight-line distance, ``extra_iterations`` after the first solution, or after
    ``max_iterations``; the path is then simplified and shortcut. When OMPL finds nothing,
    or its path fails the exact segment check, an 8-connected grid A* is used instead.

    Deterministic for a given ``(layout, seed)``, whatever was planned before.

    Raises:
        RuntimeError: neither OMPL nor A* found a route (generate_layout guarantees one).
    """
    radius = layout.scenario.robot.radius
    start = np.asarray(layout.start[:2] if start is None else start, dtype=float)[:2]
    goal = np.asarray(layout.goal if goal is None else goal, dtype=float)
    clear = radius + margin
    # A straight shot needs no sampling at all.
    if layout.line_clear(start, goal, clear):
        return np.stack([start, goal])
    path = None
    try:
        path = _ompl_path(layout, start, goal, clear, seed, cost_factor, max_iterations,
                          extra_iterations, check_resolution, planner)
    except ImportError:  # OMPL is optional at run time; the grid planner is always there
        path = None
    if path is not None:
        path = shortcut_path(layout, path, clear)
        if not path_is_clear(layout, path, radius):
            path = None
    if path is None:
        for m in (margin, 0.5 * margin, 0.1 * margin, 0.0):
            # A route through a gap narrower than the margin keeps to the gap's middle.
            path = grid_astar_path(layout, start, goal, radius + m, clearance_band=0.4,
                                   clearance_cost=3.0, shortcut_radius=radius + max(m, 0.12))
            if path is not None and path_is_clear(layout, path, radius):
                break
            path = None
    if path is None:
        raise RuntimeError(
            f"{layout.scenario.name} seed {layout.seed}: no collision-free global path for "
            f"robot radius {radius} m"
        )
    return path


class GlobalPlanner(LeafSystem):
    """The global path on the static map, planned once at construction.

    Output ports:
        waypoints: abstract ``np.ndarray (K, 2)`` world points, start to goal.
    """

    def __init__(self, layout: Layout, seed: int | None = None, path: np.ndarray | None = None,
                 **plan_kwargs) -> None:
        """Plan for ``layout`` (with ``seed``, default the layout's), or take ``path``: the
        one ``plan_global_path(layout, seed)`` already returned (the gym env plans it at
        reset and would otherwise plan it twice)."""
        super().__init__()
        if path is not None and plan_kwargs:
            raise ValueError("GlobalPlanner: pass a planned path or planning options, not both")
        if path is None:
            path = plan_global_path(layout, layout.seed if seed is None else seed, **plan_kwargs)
        self._path = np.array(path, dtype=float).reshape(-1, 2)
        self._path.setflags(write=False)
        self.DeclareAbstractOutputPort(
            "waypoints", lambda: AbstractValue.Make(np.zeros((0, 2))), self._calc,
            {self.nothing_ticket()},
        )

    @property
    def path(self) -> np.ndarray:
        """The planned path (read-only)."""
        return self._path

    def _calc(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._path)
