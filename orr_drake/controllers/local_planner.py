"""D* Lite local planner (the paper's backup strategy, sections 2.3 / 3.4) as a Drake system.

Plain functions build the cost grid (``static_cost_grid``, ``dynamic_cost_update``) and
run one planning tick (``planner_step``); ``DStarLitePlanner`` only reads its ports, calls
them and stores the search state. ``orr_drake.bench.planning.bench_dstar``
times the incremental update per tick.

Cost model (multipliers of the distance travelled, see ``dstar_lite``):
    * static shapes and walls inflated by the robot radius + the speed governor's margin
      (``safety.GOVERNOR_MARGIN``): blocked (inf); inflated by robot radius + margin:
      ``TIGHT_COST`` (a gap narrower than that is taken only where no wider way exists, as
      the global planner's fallback does);
    * a dynamic track's current footprint, inflated by its radius + the robot radius:
      blocked (inf);
    * the same disc swept along the track's constant-velocity prediction over
      ``horizon_s``: ``sweep_cost`` (default 5, i.e. crossing there counts five times its
      length). The sweep is a penalty, not a wall, because a pedestrian walking down the
      only corridor would otherwise leave no path at all, while the planner re-plans every
      tick anyway. Pass ``sweep_cost=inf`` to block it.
"""

from __future__ import annotations

import math
import sys

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State, ValueProducer
from scipy import ndimage

from orr_drake.controllers.dstar_lite import DStarLite
from orr_drake.controllers.path_selector import STUCK_AFTER_S
from orr_drake.controllers.safety import GOVERNOR_MARGIN
from orr_drake.geometry import grid_cell, occupancy_grid
from orr_drake.objects import DYNAMIC, SharedOnCopy, Tracks
from orr_drake.plants.layout import Layout
from orr_drake.seeding import tick_of
from orr_drake.timing import timed

#: Extra static inflation beyond the robot radius: half a cell diagonal, so that the straight
#: segment between two free 8-neighbour cell centres keeps the robot radius of clearance.
DEFAULT_MARGIN_CELLS = float(np.sqrt(0.5))


# ----------------------------------------------------------------------------- cost grid


#: Width (m) beyond the blocked cells where the static cost rises, and the extra cost at
#: the blocked edge (a cell there costs 1 + CLEARANCE_COST times a free one).
CLEARANCE_BAND = 0.3
CLEARANCE_COST = 1.0
#: Cost (times a free cell's) of a cell within robot radius + margin of a shape but not
#: within radius + ``GOVERNOR_MARGIN`` (closer, the speed governor would not let it pass):
#: blocking it left D* Lite without any path in 6 of Table 1's 100 indoor layouts whose
#: global path goes through a gap that narrow (the global planner lowers its margin down
#: to the radius, ``plan_global_path``), so a robot pushed off that path had no detour and
#: stood against the furniture.
TIGHT_COST = 10.0


def static_cost_grid(
    layout: Layout, resolution: float = 0.1, margin: float | None = None,
    clearance_band: float = CLEARANCE_BAND, clearance_cost: float = CLEARANCE_COST,
    tight_cost: float = TIGHT_COST,
) -> np.ndarray:
    """Cost grid ``(nx, ny)`` of the static map: inf within the robot radius +
    ``GOVERNOR_MARGIN`` of a shape or wall (or + ``margin`` if smaller); ``tight_cost``
    within robot radius + ``margin`` (inf for ``tight_cost=inf``: the
    margin blocks); within a further ``clearance_band`` the cost rises linearly from 1 to
    ``1 + clearance_cost`` at the margin's edge, so paths keep to the middle of gaps
    instead of grazing furniture; 1 elsewhere. ``margin`` defaults to half a cell diagonal
    (the straight segment between two 8-neighbour cells outside it keeps the radius)."""
    if not tight_cost >= 1:
        raise ValueError(f"static_cost_grid: tight_cost must be >= 1, got {tight_cost!r}")
    margin = resolution * DEFAULT_MARGIN_CELLS if margin is None else float(margin)
    radius = layout.scenario.robot.radius
    occ = occupancy_grid(layout.size, layout.boxes, layout.circles, radius + margin, resolution)
    hard = occupancy_grid(layout.size, layout.boxes, layout.circles, radius + min(margin, GOVERNOR_MARGIN),
                          resolution)
    if clearance_band <= 0 or clearance_cost <= 0 or not occ.any():
        cost = np.ones(occ.shape)
    else:
        dist = ndimage.distance_transform_edt(~occ) * resolution  # free cell -> nearest tight cell
        cost = 1.0 + clearance_cost * np.clip(1.0 - (dist - resolution) / clearance_band, 0.0, 1.0)
    return np.where(hard, np.inf, np.where(occ, float(tight_cost), cost))


@njit(cache=True)
def _stamp_tracks(cost, positions, velocities, radii, horizon, res, sweep_cost):  # pragma: no cover
    nx, ny = cost.shape
    for k in range(positions.shape[0]):
        px, py = positions[k, 0], positions[k, 1]
        qx, qy = px + velocities[k, 0] * horizon, py + velocities[k, 1] * horizon
        r = radii[k]
        r2 = r * r
        i0 = max(int(np.floor((min(px, qx) - r) / res)), 0)
        i1 = min(int(np.floor((max(px, qx) + r) / res)) + 1, nx)
        j0 = max(int(np.floor((min(py, qy) - r) / res)), 0)
        j1 = min(int(np.floor((max(py, qy) + r) / res)) + 1, ny)
        dx, dy = qx - px, qy - py
        dd = dx * dx + dy * dy
        for i in range(i0, i1):
            cx = (i + 0.5) * res
            for j in range(j0, j1):
                cy = (j + 0.5) * res
                ex, ey = cx - px, cy - py
                if ex * ex + ey * ey < r2:
                    cost[i, j] = np.inf
                    continue
                if dd > 0.0 and sweep_cost > cost[i, j]:
                    s = min(max((ex * dx + ey * dy) / dd, 0.0), 1.0)
                    fx, fy = ex - s * dx, ey - s * dy
                    if fx * fx + fy * fy < r2:
                        cost[i, j] = sweep_cost


def _valid_dynamic(tracks: Tracks) -> np.ndarray:
    if len(tracks) == 0:
        return np.zeros(0, dtype=bool)
    ok = tracks.types == DYNAMIC
    ok &= np.isfinite(tracks.positions).all(axis=1) & np.isfinite(tracks.velocities).all(axis=1)
    ok &= np.isfinite(tracks.sizes).all(axis=1)
    return ok


def dynamic_cost_update(
    static_cost: np.ndarray,
    tracks: Tracks,
    resolution: float,
    robot_radius: float,
    horizon_s: float = 1.0,
    current_cost: np.ndarray | None = None,
    sweep_cost: float = 5.0,
    out: np.ndarray | None = None,
    discs: np.ndarray | None = None,
    window: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The static grid with the dynamic tracks stamped on, and the cells that changed.

    Each DYNAMIC track with finite values is a disc of radius ``max(sizes) + robot_radius``
    (the larger half extent: exact for the circles pedestrians and robots are); its
    current footprint is blocked and its sweep over ``horizon_s`` at constant velocity
    costs ``sweep_cost`` (never lowering a higher cost). Other track types are the static
    map's furniture, which ``static_cost`` already holds.

    Args:
        static_cost: ``(nx, ny)`` grid from ``static_cost_grid``.
        tracks: world-frame tracks.
        resolution: cell size (m).
        robot_radius: the robot's radius (m).
        horizon_s: prediction horizon (s).
        current_cost: the grid the planner holds now (default ``static_cost``).
        sweep_cost: cost multiplier of the predicted sweep (>= 1, inf blocks).
        out: a C-contiguous float64 array of the grid's shape to write the new grid into
            (returned as ``new_cost``) instead of allocating one.
        discs: ``(M, 3)`` extra standing discs ``[x, y, r]`` blocked like a track of size
            ``r`` (the spots the speed governor refused, ``DStarLitePlanner``).
        window: ``[x, y, r]``: only the tracks within ``r`` of ``(x, y)`` (the robot) are
            stamped, a rolling window (``navigation.track_window_m``); None: every track.

    Returns:
        ``(new_cost, changed)``: the new grid and the flat indices (``i * ny + j``) where it
        differs from ``current_cost``.
    """
    if out is not None and out.shape == static_cost.shape and out.dtype == np.float64 \
            and out.flags.c_contiguous and out.flags.writeable:
        new = out
        np.copyto(new, static_cost)
    else:
        new = np.array(static_cost, dtype=np.float64, copy=True, order="C")
    ok = _valid_dynamic(tracks)
    if window is not None and ok.any():
        cx, cy, reach = (float(v) for v in window)
        ok &= np.hypot(tracks.positions[:, 0] - cx, tracks.positions[:, 1] - cy) <= reach
    if ok.any():
        radii = np.ascontiguousarray(tracks.sizes[ok].max(axis=1) + robot_radius, dtype=np.float64)
        _stamp_tracks(new, np.ascontiguousarray(tracks.positions[ok], dtype=np.float64),
                      np.ascontiguousarray(tracks.velocities[ok], dtype=np.float64), radii,
                      float(horizon_s), float(resolution), float(sweep_cost))
    if discs is not None and len(discs):
        d = np.ascontiguousarray(discs, dtype=np.float64).reshape(-1, 3)
        _stamp_tracks(new, np.ascontiguousarray(d[:, :2]), np.zeros((len(d), 2)),
                      np.ascontiguousarray(d[:, 2] + robot_radius), 0.0, float(resolution), float(sweep_cost))
    ref = static_cost if current_cost is None else current_cost
    changed = np.flatnonzero(new.ravel() != np.asarray(ref).ravel())
    return new, changed


def nearest_free_cell(cost: np.ndarray, point: np.ndarray, resolution: float) -> tuple[int, int] | None:
    """The finite-cost cell whose centre is nearest ``point`` (ties: lowest flat index);
    None when every cell is blocked."""
    c = grid_cell(point, resolution, cost.shape)
    if np.isfinite(cost[c]):
        return c
    nx, ny = cost.shape
    for r in (4, 16, max(nx, ny)):  # grow the window: the free cell is usually near
        i0, i1 = max(c[0] - r, 0), min(c[0] + r + 1, nx)
        j0, j1 = max(c[1] - r, 0), min(c[1] + r + 1, ny)
        win = cost[i0:i1, j0:j1]
        free = np.isfinite(win)
        if not free.any():
            continue
        xs = (np.arange(i0, i1) + 0.5) * resolution - point[0]
        ys = (np.arange(j0, j1) + 0.5) * resolution - point[1]
        d2 = np.where(free, xs[:, None] ** 2 + ys[None, :] ** 2, np.inf)
        k = int(np.argmin(d2))
        best = (i0 + k // win.shape[1], j0 + k % win.shape[1])
        # A window edge closer than the best candidate could hide a nearer cell outside it.
        edge = min(point[0] - i0 * resolution, i1 * resolution - point[0],
                   point[1] - j0 * resolution, j1 * resolution - point[1])
        if d2.flat[k] <= edge * edge or r >= max(nx, ny):
            return best
    return None


def simplify_cells(cells: np.ndarray) -> np.ndarray:
    """Keep the first and last cell and each cell where the step direction changes."""
    if len(cells) <= 2:
        return cells
    d = np.diff(cells, axis=0)
    turn = np.any(d[1:] != d[:-1], axis=1)
    keep = np.concatenate([[True], turn, [True]])
    return cells[keep]


# ----------------------------------------------------------------------------- one tick


def planner_step(
    planner: DStarLite | None,
    static_cost: np.ndarray,
    goal: np.ndarray,
    pose: np.ndarray,
    tracks: Tracks,
    resolution: float,
    robot_radius: float,
    horizon_s: float = 1.0,
    sweep_cost: float = 5.0,
    scratch: np.ndarray | None = None,
    discs: np.ndarray | None = None,
    track_window_m: float = 0.0,
) -> tuple[DStarLite | None, np.ndarray, np.ndarray]:
    """One planning tick; mutates and returns ``planner`` (a new one when None).
    ``scratch``: a grid-sized float64 buffer for this tick's cost grid (see
    ``dynamic_cost_update``'s ``out``); nothing returned refers to it. ``discs``: extra
    standing discs blocked this tick (``dynamic_cost_update``). ``track_window_m`` > 0: only
    the tracks that near the robot are stamped (``dynamic_cost_update``'s ``window``).

    Returns ``(planner, waypoints (K, 2), stats [path_cost, expansions, found])``. The
    waypoints run from the robot's position to ``goal`` through the simplified cell
    centres; ``(0, 2)`` when no path exists. When the robot's cell is blocked (an obstacle
    inflated onto it, or the robot hugging a wall), the search starts from the nearest
    free cell, which then is the first waypoint after the robot.
    """
    empty = np.zeros((0, 2))
    pose = np.asarray(pose, dtype=float)
    if pose.shape[0] < 2 or not np.all(np.isfinite(pose[:2])):
        return planner, empty, np.array([np.inf, 0.0, 0.0])
    current = None if planner is None else planner.cost_grid
    window = np.array([pose[0], pose[1], track_window_m]) if track_window_m > 0 else None
    new_cost, changed = dynamic_cost_update(static_cost, tracks, resolution, robot_radius, horizon_s,
                                            current, sweep_cost, scratch, discs, window)
    start = nearest_free_cell(new_cost, pose[:2], resolution)
    if planner is None:
        goal_cell = nearest_free_cell(static_cost, goal, resolution)
        if goal_cell is None or start is None:
            return planner, empty, np.array([np.inf, 0.0, 0.0])
        planner = DStarLite(new_cost, goal_cell, start, resolution)
    else:
        planner.reset_expansions()
        if start is not None:
            planner.move_start(start)
        if len(changed):
            planner.update_cells(changed, new_cost.ravel()[changed])
    if start is None:
        return planner, empty, np.array([np.inf, 0.0, 0.0])
    planner.compute_shortest_path()
    stats = np.array([planner.cost_to_goal(), float(planner.expansions), 0.0])
    cells = planner.path_array()
    if len(cells) == 0:
        return planner, empty, stats
    stats[2] = 1.0
    cells = simplify_cells(cells)
    pts = (cells + 0.5) * resolution
    own = grid_cell(pose[:2], resolution, static_cost.shape)
    # The robot stands in its own start cell: its centre adds nothing but a detour.
    if tuple(cells[0]) == own:
        pts = pts[1:]
    pts = np.vstack([pose[None, :2], pts[:-1] if len(pts) else pts, np.asarray(goal, float)[None, :2]])
    return planner, pts, stats


#: A moving track slower than this (m/s) when last seen is remembered where it was
#: (``DStarLitePlanner``'s ``track_memory_s``): people, who walk at 0.8-1.2 m/s and whose
#: tracked velocity, standing, reads up to ~0.6 m/s; not vehicles, which are gone.
REMEMBER_SPEED = 1.5


def remember_tracks(remembered: np.ndarray, tracks: Tracks, t: float, memory_s: float) -> np.ndarray:
    """The remembered tracks after this tick, ``(K, 5)`` rows ``[id, x, y, size, last seen]``:
    every valid moving track now slower than ``REMEMBER_SPEED`` at its place now; a listed
    one that is now faster forgotten; one not among ``tracks`` kept until ``memory_s``
    after it was last seen. Rows sorted by id."""
    ok = _valid_dynamic(tracks)
    ids = tracks.ids[ok].astype(float)
    speed = np.hypot(tracks.velocities[ok, 0], tracks.velocities[ok, 1])
    slow = speed < REMEMBER_SPEED
    now = np.column_stack([ids[slow], tracks.positions[ok][slow], tracks.sizes[ok][slow].max(axis=1),
                           np.full(int(slow.sum()), float(t))]) if slow.any() else np.zeros((0, 5))
    gone = ~np.isin(remembered[:, 0], ids) & (t - remembered[:, 4] <= memory_s + 1e-9)
    rows = np.vstack([remembered[gone], now])
    return rows[np.argsort(rows[:, 0], kind="stable")]


def remembered_discs(remembered: np.ndarray, tracks: Tracks) -> np.ndarray:
    """``(M, 3)`` standing discs ``[x, y, size]`` of the remembered tracks that are not
    among ``tracks`` now (those are in the grid already)."""
    ok = _valid_dynamic(tracks)
    away = ~np.isin(remembered[:, 0], tracks.ids[ok].astype(float))
    return remembered[away][:, 1:4]


# ----------------------------------------------------------------------------- system

#: A refused spot (``DStarLitePlanner``'s ``blocked_memory_s``): a disc of this radius (m)
#: centred this far (m) beyond the robot's front, at most this many at a time.
REFUSED_RADIUS, REFUSED_AHEAD, MAX_REFUSED = 0.15, 0.15, 8


def refused_discs(refused: np.ndarray) -> np.ndarray | None:
    """``(M, 3)`` discs ``[x, y, REFUSED_RADIUS]`` of the refused spots ``[x, y, until]``
    (None without any)."""
    if len(refused) == 0:
        return None
    return np.column_stack([refused[:, :2], np.full(len(refused), REFUSED_RADIUS)])



#: The outputs of a tick on which D* Lite was not asked to plan (read-only, shared).
_NO_PATH = np.zeros((0, 2))
_NO_PATH.flags.writeable = False
_SKIPPED = np.array([np.nan, 0.0, 0.0])
_SKIPPED.flags.writeable = False


class HeldPlanner(SharedOnCopy):
    """The search state in the Context's abstract state.

    pydrake deep-copies abstract state values on every update; the D* Lite arrays are
    ~1 MB. A held planner is never mutated (each tick plans on a copy), so copies of the
    holder may share it.
    """

    __slots__ = ("planner", "tick", "path", "stats", "refused", "remembered")

    def __init__(self, planner: DStarLite | None, tick: int = -1, path: np.ndarray | None = None,
                 stats: np.ndarray | None = None, refused: np.ndarray | None = None,
                 remembered: np.ndarray | None = None) -> None:
        self.planner = planner
        self.tick = tick  # the tick this planner state has consumed (-1: none yet)
        self.path = np.zeros((0, 2)) if path is None else path
        self.stats = np.array([np.inf, 0.0, 0.0]) if stats is None else stats
        # Spots the speed governor refused, [x, y, blocked until (s)] (never mutated).
        self.refused = np.zeros((0, 3)) if refused is None else refused
        # Slow moving tracks last seen, [id, x, y, size, last seen (s)] (never mutated).
        self.remembered = np.zeros((0, 5)) if remembered is None else remembered


class _TickResult(SharedOnCopy):
    __slots__ = ("held", "path", "stats")

    def __init__(self, held: HeldPlanner, path: np.ndarray, stats: np.ndarray) -> None:
        self.held = held
        self.path = path
        self.stats = stats


class DStarLitePlanner(LeafSystem):
    """D* Lite replanning to the layout's goal on the static map plus the tracked dynamic
    obstacles (the classical fallback of sections 2.3 / 3.4).

    Determinism: the search state is in the Context (abstract state). The output at a tick
    is computed on a copy of the state stored at the previous tick, with this tick's
    inputs; the periodic update stores that copy. Nothing is kept on ``self``, so the
    result is a function of the Context alone (the pose and tracks over the ticks so far),
    whatever else ran in the process; evaluating the output twice in a tick gives the same
    result. The first tick runs the full search.

    Latency: none added (the output at tick k uses the tick-k inputs).

    Refused spots (``blocked_memory_s`` > 0, ``navigation.blocked_memory_s``): once the
    speed governor has held the robot for ``blocked_after_s``, a disc of ``REFUSED_RADIUS``
    ``REFUSED_AHEAD`` m beyond the robot's front along its heading is blocked in the grid
    for ``blocked_memory_s`` (at most ``MAX_REFUSED`` at a time, the oldest dropped), so
    the detour the path selector then takes does not lead back into the gap the governor
    will not pass. The spots are part of the held search state.

    Track memory (``track_memory_s`` > 0, ``navigation.track_memory_s``): a moving track
    slower than ``REMEMBER_SPEED`` (a person, standing, yielding or walking) that leaves the
    tracks (the detector sees 87° ahead, and a moving track unseen for 1 s is deleted)
    stays blocked as a standing disc where it was last seen for ``track_memory_s`` more,
    so that turning away from a person does not open the way through them and turn the
    robot back (``remember_tracks``). Part of the held search state, kept every tick.

    Track window (``track_window_m`` > 0, ``navigation.track_window_m``): only the moving
    tracks within that distance of the robot are stamped into the grid this tick.

    On demand (``on_demand=True``, ``navigation.dstar_on_demand``): a ``demand`` input
    (``PathSelector``'s ``local_demand``) says whether anything will read this tick's path.
    On a tick without demand the search state is kept as it is (no copy, no search) and the
    outputs are an empty path and ``[nan, 0, 0]``; the next tick with demand hands D* Lite
    every cost change since the last search at once (its incremental update is exact for
    any number of changed cells and any start move, so the path cost equals a full search's;
    among paths of equal cost the choice may differ from planning every tick). The refused
    spots are kept up to date every tick either way. Unconnected ``demand`` plans every tick.

    Input ports:
        pose_estimate: ``[x, y, theta]`` of the robot (world frame).
        tracks: ``Tracks`` (world frame); unconnected means none.
        blocked_time: (only with ``blocked_memory_s`` > 0) the governor's ``blocked_time``.
        demand: (only with ``on_demand``) ``[1]`` to plan this tick, ``[0]`` to skip.
    Output ports:
        local_path: ``(K, 2)`` world waypoints from the robot to the goal; ``(0, 2)`` when
            no path exists, the pose is not finite or the tick was skipped.
        planner_stats: ``[path_cost, expansions_this_tick, path_found]`` (path_cost inf
            when no path, nan on a skipped tick).
    """

    def __init__(self, layout: Layout, dt: float = 0.05, resolution: float = 0.1, horizon_s: float = 1.0,
                 sweep_cost: float = 5.0, margin: float | None = None, blocked_memory_s: float = 0.0,
                 blocked_after_s: float = STUCK_AFTER_S, on_demand: bool = False,
                 track_memory_s: float = 0.0, track_window_m: float = 0.0) -> None:
        super().__init__()
        if not track_memory_s >= 0:
            raise ValueError(f"DStarLitePlanner: expected track_memory_s >= 0; got {track_memory_s!r}")
        self._track_memory = float(track_memory_s)
        if not track_window_m >= 0:
            raise ValueError(f"DStarLitePlanner: expected track_window_m >= 0; got {track_window_m!r}")
        self._track_window = float(track_window_m)
        if not (blocked_memory_s >= 0 and blocked_after_s > 0):
            raise ValueError(f"DStarLitePlanner: expected blocked_memory_s >= 0 and blocked_after_s > 0; "
                             f"got {blocked_memory_s!r}, {blocked_after_s!r}")
        self._memory, self._after = float(blocked_memory_s), float(blocked_after_s)
        if not dt > 0 or not resolution > 0 or not horizon_s >= 0:
            raise ValueError(f"DStarLitePlanner: expected dt > 0, resolution > 0, horizon_s >= 0; got "
                             f"{dt!r}, {resolution!r}, {horizon_s!r}")
        if not sweep_cost >= 1:
            raise ValueError(f"DStarLitePlanner: sweep_cost must be >= 1, got {sweep_cost!r}")
        self._dt = float(dt)
        self._res = float(resolution)
        self._horizon = float(horizon_s)
        self._sweep = float(sweep_cost)
        self._radius = float(layout.scenario.robot.radius)
        self._goal = np.asarray(layout.goal, dtype=float)[:2].copy()
        self._static = static_cost_grid(layout, self._res, margin)
        self._static.flags.writeable = False
        # Memory reused across ticks, not state: planners no Context holds any more (see
        # _spare_planner) and the scratch cost grid. Results never depend on them.
        self._pool: list[DStarLite] = []
        self._scratch = np.empty_like(self._static)
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._blocked = self.DeclareVectorInputPort("blocked_time", 1) if self._memory > 0 else None
        self._demand = self.DeclareVectorInputPort("demand", 1) if on_demand else None
        self._state = self.DeclareAbstractState(AbstractValue.Make(HeldPlanner(None)))
        empty = _TickResult(HeldPlanner(None), np.zeros((0, 2)), np.array([np.inf, 0.0, 0.0]))
        self._step = self.DeclareCacheEntry(
            "D* Lite tick (search state after this tick's inputs)",
            ValueProducer(allocate=lambda: AbstractValue.Make(empty), calc=self._calc_step),
            {self.all_sources_ticket()},
        )
        self.DeclareAbstractOutputPort(
            "local_path", lambda: AbstractValue.Make(np.zeros((0, 2))), self._calc_path,
            prerequisites_of_calc={self._step.ticket()},
        )
        self.DeclareVectorOutputPort("planner_stats", 3, self._calc_stats,
                                     prerequisites_of_calc={self._step.ticket()})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    @property
    def static_cost(self) -> np.ndarray:
        """The static cost grid (read-only)."""
        return self._static

    def planner(self, context: Context) -> DStarLite | None:
        """The D* Lite state stored in ``context`` (do not mutate it)."""
        return context.get_abstract_state(self._state).get_value().planner

    @timed("local_planner")
    def _calc_step(self, context: Context, value: AbstractValue) -> None:
        held: HeldPlanner = context.get_abstract_state(self._state).get_value()
        tick = tick_of(context.get_time(), self._dt)
        if held.tick >= 0 and tick <= held.tick:
            # Drake applies this update before the discrete updates of the same tick read
            # the path: the tick is already planned, so return it instead of planning again.
            if held.stats is _SKIPPED and self._demanded(context):
                # Skipped at the update, asked for since (a state the demand reads changed
                # in this tick's discrete updates): plan for this reader from the stored
                # state, which stays as stored, so the next tick plans as it would have.
                work, path, stats = self._plan(context, held.planner, self._pose_of(context), held.refused,
                                               held.remembered)
                value.set_value(_TickResult(held, path, stats))
                return
            value.set_value(_TickResult(held, held.path, held.stats))
            return
        prev = held.planner
        pose = self._pose_of(context)
        refused = self._refused(context, held.refused, pose)
        remembered = held.remembered
        if self._track_memory > 0:
            remembered = remember_tracks(remembered, self._tracks_of(context), context.get_time(),
                                         self._track_memory)
        if not self._demanded(context):
            # Nobody reads this tick's path: keep the search state (shared, never mutated).
            value.set_value(_TickResult(HeldPlanner(prev, tick, _NO_PATH, _SKIPPED, refused, remembered),
                                        _NO_PATH, _SKIPPED))
            return
        work, path, stats = self._plan(context, prev, pose, refused, remembered)
        value.set_value(_TickResult(HeldPlanner(work, tick, path, stats, refused, remembered), path, stats))

    def _pose_of(self, context: Context) -> np.ndarray:
        return self._pose.Eval(context) if self._pose.HasValue(context) else np.full(3, np.nan)

    def _demanded(self, context: Context) -> bool:
        """Whether this tick's path is asked for (always, without a ``demand`` input)."""
        if self._demand is None or not self._demand.HasValue(context):
            return True
        return float(self._demand.Eval(context)[0]) > 0.5

    def _plan(self, context: Context, prev: DStarLite | None, pose: np.ndarray,
              refused: np.ndarray, remembered: np.ndarray) -> tuple[DStarLite | None, np.ndarray, np.ndarray]:
        """One search on a copy of ``prev`` with this tick's tracks (``planner_step``)."""
        work = None if prev is None else self._copy_planner(prev)
        tracks = self._tracks_of(context)
        discs = refused_discs(refused)
        if len(remembered):
            away = remembered_discs(remembered, tracks)
            if len(away):
                discs = away if discs is None else np.vstack([discs, away])
        work, path, stats = planner_step(work, self._static, self._goal, pose, tracks, self._res,
                                         self._radius, self._horizon, self._sweep, self._scratch, discs,
                                         self._track_window)
        path.flags.writeable = False
        return work, path, stats

    def _tracks_of(self, context: Context) -> Tracks:
        return self._tracks.Eval(context) if self._tracks.HasValue(context) else Tracks.empty()

    def _refused(self, context: Context, refused: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """The refused spots in force after this tick: the held ones not yet expired, plus
        the one ahead of the robot when the governor has held it ``blocked_after_s``."""
        if self._blocked is None:
            return refused  # off: always empty
        t = context.get_time()
        keep = refused[refused[:, 2] > t]
        if not self._blocked.HasValue(context):
            return keep
        held_for = float(self._blocked.Eval(context)[0])
        if not (held_for >= self._after - 1e-9 and np.all(np.isfinite(pose[:3]))):
            return keep
        reach = self._radius + REFUSED_AHEAD
        spot = np.array([pose[0] + reach * math.cos(pose[2]), pose[1] + reach * math.sin(pose[2]),
                         t + self._memory])
        if len(keep) and np.hypot(keep[:, 0] - spot[0], keep[:, 1] - spot[1]).min() < REFUSED_RADIUS:
            return keep  # already refused: its time is not extended, the robot must try elsewhere
        return np.vstack([keep, spot[None]])[-MAX_REFUSED:]

    def _copy_planner(self, prev: DStarLite) -> DStarLite:
        """``prev.copy()``, written into a pooled planner that nothing else references
        (its only references are the pool's and this loop's: a planner a Context, a cache
        entry or a caller still holds is never reused), else into a new one."""
        free = -1
        for k, spare in enumerate(self._pool):
            # References: the pool's list slot, the loop variable, getrefcount's argument.
            if spare is not prev and sys.getrefcount(spare) <= 3:
                if prev.derives_from(spare):
                    # The state prev was copied from takes only prev's changed cells.
                    return prev.copy(into=spare)
                free = k if free < 0 else free
        if free >= 0:
            return prev.copy(into=self._pool[free])
        work = prev.copy()
        if len(self._pool) < 3:
            self._pool.append(work)
        return work

    def _calc_path(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self._step.Eval(context).path)

    def _calc_stats(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(self._step.Eval(context).stats)

    def _update(self, context: Context, state: State) -> None:
        state.get_mutable_abstract_state(self._state).set_value(self._step.Eval(context).held)
