"""D* Lite against a reference Dijkstra, its incremental repairs against fresh searches, and
the DStarLitePlanner system on an indoor_dynamic layout."""

from __future__ import annotations

import heapq
import math

import numpy as np
import pytest

from orr_drake.bench.planning import bench_dstar
from orr_drake.config import load_scenario
from orr_drake.controllers.dstar_lite import DStarLite
from orr_drake.controllers.local_planner import (
    DStarLitePlanner,
    dynamic_cost_update,
    nearest_free_cell,
    planner_step,
    simplify_cells,
    static_cost_grid,
)
from orr_drake.objects import DYNAMIC, STATIC, Tracks
from orr_drake.plants.layout import generate_layout

RES = 0.1


def reference_cost(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int],
                   res: float = RES) -> float:
    """Plain Dijkstra on the same graph model (exact sqrt(2) diagonals, no corner cutting)."""
    nx, ny = cost.shape
    if not (np.isfinite(cost[start]) and np.isfinite(cost[goal])):
        return math.inf
    dist = np.full(cost.shape, math.inf)
    dist[start] = 0.0
    heap = [(0.0, start)]
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        if (i, j) == goal:
            return d
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if (di == dj == 0) or not (0 <= a < nx and 0 <= b < ny) or not np.isfinite(cost[a, b]):
                    continue
                if di and dj and not (np.isfinite(cost[a, j]) and np.isfinite(cost[i, b])):
                    continue
                step = res * (math.sqrt(2.0) if di and dj else 1.0) * 0.5 * (cost[i, j] + cost[a, b])
                if d + step < dist[a, b]:
                    dist[a, b] = d + step
                    heapq.heappush(heap, (d + step, (a, b)))
    return math.inf


def path_cost(cost: np.ndarray, cells: list[tuple[int, int]], res: float = RES) -> float:
    total = 0.0
    for (i, j), (a, b) in zip(cells[:-1], cells[1:], strict=True):
        assert max(abs(a - i), abs(b - j)) == 1, "path steps must be 8-neighbour moves"
        diag = a != i and b != j
        if diag:
            assert np.isfinite(cost[a, j]) and np.isfinite(cost[i, b]), "corner cut"
        total += res * (math.sqrt(2.0) if diag else 1.0) * 0.5 * (cost[i, j] + cost[a, b])
    return total


def random_grid(rng: np.random.Generator, shape=(20, 30), p_block=0.25) -> np.ndarray:
    cost = rng.choice([1.0, 1.0, 3.0], size=shape)
    cost[rng.random(shape) < p_block] = np.inf
    return cost


def fresh(cost, goal, start) -> DStarLite:
    d = DStarLite(cost, goal, start, RES)
    d.compute_shortest_path()
    return d


def same_cost(a: float, b: float) -> bool:
    # Diagonals are sqrt(2) to 1.5e-5 relative inside D* Lite (integer units).
    return (math.isinf(a) and math.isinf(b)) or math.isclose(a, b, rel_tol=1e-4)


# ----------------------------------------------------------------------------- core


@pytest.mark.parametrize("seed", range(8))
def test_matches_dijkstra_on_random_grids(seed):
    rng = np.random.default_rng(seed)
    cost = random_grid(rng)
    start, goal = (0, 0), (19, 29)
    cost[start] = cost[goal] = 1.0
    d = fresh(cost, goal, start)
    ref = reference_cost(cost, start, goal)
    assert same_cost(d.cost_to_goal(), ref)
    cells = d.path()
    if math.isinf(ref):
        assert cells == []
    else:
        assert cells[0] == start and cells[-1] == goal
        assert all(np.isfinite(cost[c]) for c in cells)
        assert math.isclose(path_cost(cost, cells), ref, rel_tol=1e-4)


def test_no_corner_cutting_and_diagonal_cost():
    cost = np.ones((3, 3))
    assert math.isclose(fresh(cost, (2, 2), (0, 0)).cost_to_goal(), 2 * math.sqrt(2) * RES, rel_tol=1e-4)
    cost[1, 0] = np.inf
    cost[0, 1] = np.inf
    # (0, 0) can only leave diagonally past two blocked cells: no path.
    d = fresh(cost, (2, 2), (0, 0))
    assert d.cost_to_goal() == math.inf and d.path() == []


def test_no_path_start_equals_goal_and_blocked_start():
    cost = np.ones((10, 10))
    cost[5, :] = np.inf
    d = fresh(cost, (9, 9), (0, 0))
    assert d.cost_to_goal() == math.inf and d.path() == []
    d = fresh(np.ones((5, 5)), (2, 3), (2, 3))
    assert d.cost_to_goal() == 0.0 and d.path() == [(2, 3)]
    cost = np.ones((5, 5))
    cost[0, 0] = np.inf
    assert fresh(cost, (4, 4), (0, 0)).path() == []


def test_rejects_bad_input():
    with pytest.raises(ValueError):
        DStarLite(np.full((3, 3), 0.5), (0, 0), (2, 2))
    with pytest.raises(ValueError):
        DStarLite(np.ones((3, 3)), (0, 0), (3, 0))
    d = DStarLite(np.ones((3, 3)), (0, 0), (2, 2))
    with pytest.raises(ValueError):
        d.update_cells(np.array([[1, 1]]), np.nan)


def test_incremental_equals_fresh_on_random_changes():
    rng = np.random.default_rng(7)
    for _trial in range(40):
        cost = random_grid(rng, (12, 12), 0.2)
        goal = (11, 11)
        cost[goal] = 1.0
        d = fresh(cost, goal, (0, 0))
        for _step in range(6):
            start = (int(rng.integers(12)), int(rng.integers(12)))
            d.move_start(start)
            cells = rng.integers(0, 144, 4)
            cells = np.unique(cells[cells != 143])
            vals = np.where(rng.random(len(cells)) < 0.5, np.inf, rng.choice([1.0, 3.0], len(cells)))
            d.update_cells(cells, vals)
            d.compute_shortest_path()
            grid = np.array(d.cost_grid)
            assert same_cost(d.cost_to_goal(), reference_cost(grid, start, goal))
            assert same_cost(d.cost_to_goal(), fresh(grid, goal, start).cost_to_goal())


def corridor_world() -> np.ndarray:
    """100 x 150 room split by a wall at j = 75 with a door (i 10..14) and a second, closed
    door (i 80..84)."""
    cost = np.ones((100, 150))
    cost[:, 75] = np.inf
    cost[10:15, 75] = 1.0
    return cost


def test_incremental_block_open_move_expands_far_fewer_nodes():
    cost = corridor_world()
    goal, start = (50, 145), (50, 5)
    d = fresh(cost, goal, start)
    counts = {}

    def step(name, fn):
        d.reset_expansions()
        fn()
        d.compute_shortest_path()
        grid = np.array(d.cost_grid)
        f = fresh(grid, goal, d.start)
        assert same_cost(d.cost_to_goal(), f.cost_to_goal()), name
        assert same_cost(d.cost_to_goal(), reference_cost(grid, d.start, goal)), name
        counts[name] = (d.expansions, f.expansions)
        print(f"{name:24s} incremental {d.expansions:6d}  fresh {f.expansions:6d}  "
              f"cost {d.cost_to_goal():.3f}")

    # Open the second door: the new route is shorter; only the region near it is repaired.
    step("open door", lambda: d.update_cells(np.array([[i, 75] for i in range(80, 85)]), 1.0))
    # Robot walks 3 cells along its path.
    step("move start", lambda: d.move_start(d.path()[3]))
    # A small obstacle in the open room, off the path.
    step("block off path", lambda: d.update_cells(np.array([[90, 20], [90, 21], [91, 20]]), np.inf))
    # Block the door the robot is heading for: it must take the other one.
    step("block corridor (door)", lambda: d.update_cells(np.array([[i, 75] for i in range(80, 85)]), np.inf))
    inc, fr = counts["move start"]
    assert inc < fr / 3
    inc, fr = counts["block off path"]
    assert inc < fr / 3


def test_deterministic():
    def run():
        rng = np.random.default_rng(3)
        cost = random_grid(rng, (30, 30), 0.15)
        cost[0, 0] = cost[29, 29] = 1.0
        d = fresh(cost, (29, 29), (0, 0))
        out = [d.path()]
        for _ in range(5):
            cells = rng.integers(1, 899, 10)
            d.update_cells(cells, np.where(rng.random(10) < 0.5, np.inf, 1.0))
            d.compute_shortest_path()
            out.append((d.path(), d.cost_to_goal(), d.expansions))
        return out

    assert run() == run()


def test_copy_is_independent():
    d = fresh(np.ones((20, 20)), (19, 19), (0, 0))
    c = d.copy()
    d.update_cells(np.array([[10, k] for k in range(19)]), np.inf)
    d.compute_shortest_path()
    c.compute_shortest_path()
    assert c.cost_to_goal() < d.cost_to_goal()
    assert same_cost(c.cost_to_goal(), fresh(np.ones((20, 20)), (19, 19), (0, 0)).cost_to_goal())


def test_copy_into_overwrites_a_spare_and_equals_a_fresh_copy():
    rng = np.random.default_rng(3)
    cost = np.where(rng.random((30, 40)) < 0.2, np.inf, 1.0 + rng.random((30, 40)))
    cost[0, 0] = cost[29, 39] = 1.0
    d = fresh(cost, (29, 39), (0, 0))
    d.move_start((2, 3))
    spare = fresh(np.ones((30, 40)), (5, 5), (7, 7))  # unrelated state, same grid
    a, b = d.copy(), d.copy(into=spare)
    assert b is spare
    for name in ("_cost", "_g", "_rhs", "_kk1", "_kk2", "_inopen", "_meta"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a._km, a._last) == (b._km, b._last)
    for x in (a, b):
        x.update_cells(np.array([[10, k] for k in range(20)]), np.inf)
        x.compute_shortest_path()
    assert a.cost_to_goal() == b.cost_to_goal() and a.path() == b.path()
    np.testing.assert_array_equal(a.g_grid(), b.g_grid())
    other = fresh(np.ones((10, 10)), (9, 9), (0, 0))
    assert d.copy(into=other) is not other  # another grid: a new planner


# ----------------------------------------------------------------------------- cost grid


def make_tracks(positions, velocities=None, radius=0.25, types=None) -> Tracks:
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(p)
    v = np.zeros((n, 2)) if velocities is None else np.asarray(velocities, dtype=float).reshape(-1, 2)
    t = np.full(n, DYNAMIC) if types is None else np.asarray(types)
    return Tracks(ids=np.arange(n), types=t, kinds=np.full(n, 11), positions=p, velocities=v,
                  accelerations=np.zeros((n, 2)), sizes=np.full((n, 2), radius),
                  covariances=np.zeros((n, 6, 6)), confidences=np.ones(n), truth_ids=np.arange(n))


def test_dynamic_cost_update_footprint_sweep_and_changes():
    static = np.ones((50, 50))
    tracks = make_tracks([[2.0, 2.0], [4.0, 4.0]], [[1.0, 0.0], [0.0, 0.0]], radius=0.2)
    new, changed = dynamic_cost_update(static, tracks, RES, 0.3, horizon_s=1.0)
    assert new[20, 20] == np.inf and new[40, 40] == np.inf  # footprints
    assert new[28, 20] == 5.0  # swept 0.8 m ahead at 1 m/s
    assert new[20, 28] == 1.0  # nothing sideways beyond 0.5 m
    assert new[40, 47] == 1.0
    assert set(changed) == set(np.flatnonzero(new.ravel() != 1.0))
    # Static tracks and non-finite rows are ignored; no change means no changed cells.
    bad = make_tracks([[1.0, 1.0], [np.nan, 1.0]], types=[STATIC, DYNAMIC])
    new2, changed2 = dynamic_cost_update(static, bad, RES, 0.3)
    assert np.array_equal(new2, static) and len(changed2) == 0
    _, again = dynamic_cost_update(static, tracks, RES, 0.3, current_cost=new)
    assert len(again) == 0


def test_helpers():
    cells = np.array([[0, 0], [1, 1], [2, 2], [3, 2], [4, 2]])
    assert simplify_cells(cells).tolist() == [[0, 0], [2, 2], [4, 2]]
    cost = np.ones((10, 10))
    cost[:5, :5] = np.inf
    assert nearest_free_cell(cost, np.array([0.25, 0.15]), RES) == (5, 1)
    assert nearest_free_cell(np.full((4, 4), np.inf), np.array([0.1, 0.1]), RES) is None


# ----------------------------------------------------------------------------- system


@pytest.fixture(scope="module")
def layout():
    return generate_layout(load_scenario("indoor_dynamic"), 0)


def sampled(path: np.ndarray, step: float = 0.02) -> np.ndarray:
    pts = [path[:1]]
    for a, b in zip(path[:-1], path[1:], strict=True):
        n = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        pts.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.vstack(pts)


class Harness:
    """Drives one DStarLitePlanner context tick by tick (output Eval + stored update)."""

    def __init__(self, system: DStarLitePlanner) -> None:
        self.sys = system
        self.ctx = system.CreateDefaultContext()
        self.scratch_ctx = system.CreateDefaultContext()
        self.tick = 0

    def step(self, pose, tracks: Tracks) -> tuple[np.ndarray, np.ndarray]:
        self.ctx.SetTime(self.tick * 0.05)
        self.sys.GetInputPort("pose_estimate").FixValue(self.ctx, np.asarray(pose, dtype=float))
        self.sys.GetInputPort("tracks").FixValue(self.ctx, tracks)
        path = np.array(self.sys.GetOutputPort("local_path").Eval(self.ctx))
        stats = np.array(self.sys.GetOutputPort("planner_stats").Eval(self.ctx))
        scratch = self.scratch_ctx.get_mutable_state()
        self.sys.CalcForcedUnrestrictedUpdate(self.ctx, scratch)
        self.ctx.SetAbstractState(0, scratch.get_abstract_state(0).get_value())
        self.tick += 1
        return path, stats


def test_planner_system_collision_free_and_reacts(layout):
    system = DStarLitePlanner(layout)
    radius = layout.scenario.robot.radius
    h = Harness(system)
    far = make_tracks([[0.8, 7.5], [9.2, 7.5]], [[0.0, 1.0], [0.0, -1.0]])
    path, stats = h.step(layout.start, far)
    assert stats[2] == 1.0 and np.isfinite(stats[0]) and stats[1] > 0
    assert path.shape[1] == 2 and len(path) >= 2
    np.testing.assert_allclose(path[0], layout.start[:2])
    np.testing.assert_allclose(path[-1], layout.goal)
    assert np.all(layout.static_clearance(path) >= radius)
    assert np.all(layout.static_clearance(sampled(path)) >= radius)
    print(f"\ninitial: {len(path)} waypoints, cost {stats[0]:.2f}, expansions {stats[1]:.0f}")

    # The same inputs again: a cheap incremental tick, same path.
    path2, stats2 = h.step(layout.start, far)
    np.testing.assert_array_equal(path2, path)
    assert stats2[1] < stats[1] / 3

    # A pedestrian standing on the path where it crosses open floor (a pedestrian in a
    # gap may close the only way through): the new path goes around it.
    s = sampled(path, 0.1)
    inner = s[len(s) // 4: 3 * len(s) // 4]
    blocker = inner[np.argmax(layout.static_clearance(inner))]
    ped = make_tracks(np.vstack([far.positions, blocker]), np.vstack([far.velocities, [0.0, 0.0]]))
    path3, stats3 = h.step(layout.start, ped)
    assert stats3[2] == 1.0 and not np.array_equal(path3, path)
    d = np.linalg.norm(sampled(path3) - blocker, axis=1)
    assert d.min() >= 0.25 + radius - RES * 0.75
    assert np.all(layout.static_clearance(path3) >= radius)
    print(f"blocked: cost {stats[0]:.2f} -> {stats3[0]:.2f}, expansions {stats3[1]:.0f}")

    # An obstacle on top of the robot: search from the nearest free cell.
    on_robot = make_tracks(layout.start[None, :2])
    path4, stats4 = h.step(layout.start, on_robot)
    assert stats4[2] == 1.0 and len(path4) >= 3
    # Non-finite pose: no path, no crash.
    path5, stats5 = h.step([np.nan, 0.0, 0.0], far)
    assert path5.shape == (0, 2) and stats5[2] == 0.0


def test_planner_system_deterministic_and_pure(layout):
    def run(extra_eval: bool):
        h = Harness(DStarLitePlanner(layout))
        out = []
        for k in range(15):
            tracks = make_tracks([[1.0 + 0.05 * k, 7.0], [8.0 - 0.05 * k, 9.0]], [[1.0, 0.0], [-1.0, 0.0]])
            if extra_eval:  # evaluating the outputs more often must not change anything
                h.sys.GetOutputPort("local_path").Eval(h.ctx)
            out.append(h.step(layout.start, tracks))
        return out

    a, b = run(False), run(True)
    for (pa, sa), (pb, sb) in zip(a, b, strict=True):
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(sa, sb)
    # The result equals a plain planner_step run on the same input sequence.
    static = static_cost_grid(layout)
    planner = None
    for k in range(15):
        tracks = make_tracks([[1.0 + 0.05 * k, 7.0], [8.0 - 0.05 * k, 9.0]], [[1.0, 0.0], [-1.0, 0.0]])
        planner, path, stats = planner_step(planner, static, layout.goal, layout.start, tracks, RES,
                                            layout.scenario.robot.radius)
        np.testing.assert_array_equal(path, a[k][0])


def test_planner_system_never_reuses_a_planner_someone_holds(layout):
    h = Harness(DStarLitePlanner(layout))
    held, snapshots = [], []
    for k in range(12):
        tracks = make_tracks([[1.0 + 0.1 * k, 7.0]], [[1.0, 0.0]])
        h.step(layout.start, tracks)
        if k % 4 == 0:  # a caller keeps this tick's planner
            held.append(h.sys.planner(h.ctx))
            snapshots.append(held[-1].g_grid().copy())
    assert len({id(p) for p in held}) == len(held)
    for planner, g in zip(held, snapshots, strict=True):
        np.testing.assert_array_equal(planner.g_grid(), g)


def test_bench_runs():
    r = bench_dstar(20)
    print(r)
    assert r["grid"] == [100, 150] and r["update_median_ms"] > 0


def test_bench_outdoor_grid_and_copy_figure():
    r = bench_dstar(3, scenario="outdoor_semistructured")
    assert r["scenario"] == "outdoor_semistructured"
    assert r["grid"] == [300, 400]
    assert r["copy_median_ms"] > 0 and r["tick_median_ms"] > 0


def _search_state(d: DStarLite) -> list[bytes]:
    size = int(d._meta[0])
    return [getattr(d, n).tobytes() for n in ("_cost", "_g", "_rhs", "_kk1", "_kk2", "_inopen", "_meta")] + [
        getattr(d, n)[:size].tobytes() for n in ("_hk1", "_hk2", "_hn")] + [repr((d._km, d._last))]


@pytest.mark.parametrize("seed", range(3))
def test_double_buffered_copy_equals_a_full_copy(seed):
    # DStarLitePlanner's pattern: each tick copies the stored state into the planner two
    # ticks old, which then takes only the changed cells; a full copy must agree bit for bit.
    rng = np.random.default_rng(seed)
    cost = random_grid(rng, (30, 40), p_block=0.1)
    cost[0, 0] = cost[29, 39] = 1.0
    prev = fresh(cost, (29, 39), (0, 0))
    spare = prev.copy()
    ref = prev.copy()
    partial_syncs = 0
    for tick in range(40):
        partial_syncs += prev.derives_from(spare)
        work = prev.copy(into=spare)
        ref = ref.copy()
        assert _search_state(work) == _search_state(ref)
        cells = rng.integers(0, 30 * 40, size=rng.integers(1, 25))
        cells = cells[(cells != 29 * 40 + 39)]
        new_costs = rng.choice([1.0, 2.0, np.inf], size=len(cells))
        start = (min(tick // 2, 29), min(tick, 39))
        for d in (work, ref):
            d.move_start(start)
            d.update_cells(cells, new_costs)
            d.compute_shortest_path()
        assert _search_state(work) == _search_state(ref)
        spare, prev = prev, work
    assert partial_syncs >= 39  # every copy after the first took the partial path
    stale = prev.copy()
    prev.update_cells(np.array([5]), np.array([np.inf]))  # the base changed: no partial copy
    assert not stale.derives_from(prev) and not prev.derives_from(stale)


def test_a_gap_narrower_than_the_margin_is_passable_at_a_price():
    # indoor_dynamic seed 21: the only way to the goal passes a gap wider than the robot
    # but narrower than robot + margin; blocking the margin left D* Lite without any path
    # (the global planner takes that gap), and a robot pushed off its path stood still.
    layout = generate_layout(load_scenario("indoor_dynamic"), 21)
    blocked = static_cost_grid(layout, tight_cost=math.inf)
    grid = static_cost_grid(layout)
    _, none, stats = planner_step(None, blocked, layout.goal, layout.start, Tracks.empty(), RES,
                                  layout.scenario.robot.radius)
    assert len(none) == 0 and stats[2] == 0.0
    _, path, stats = planner_step(None, grid, layout.goal, layout.start, Tracks.empty(), RES,
                                  layout.scenario.robot.radius)
    assert stats[2] == 1.0 and np.allclose(path[-1], layout.goal)
    # The tight ring costs TIGHT_COST; nearer stays blocked; free space is unchanged.
    from orr_drake.controllers.local_planner import TIGHT_COST
    tight = np.isinf(blocked) & np.isfinite(grid)
    assert tight.any() and np.all(grid[tight] == TIGHT_COST)
    np.testing.assert_array_equal(grid[np.isfinite(blocked)], blocked[np.isfinite(blocked)])
    # Every cell of the path keeps the radius and the speed governor's margin from the map.
    from orr_drake.controllers.safety import GOVERNOR_MARGIN
    keep = layout.scenario.robot.radius + GOVERNOR_MARGIN
    assert np.all(layout.static_clearance(path[1:-1]) >= keep - 1e-9)
    with pytest.raises(ValueError, match="tight_cost"):
        static_cost_grid(layout, tight_cost=0.5)


def test_a_wider_way_is_taken_over_a_tight_gap_when_it_is_not_much_longer():
    # Tight cells on the straight line, free cells one step to the side: the detour wins.
    from orr_drake.controllers.local_planner import TIGHT_COST
    cost = np.ones((30, 9))
    cost[10:20, 4] = TIGHT_COST
    planner = DStarLite(cost, (25, 4), (5, 4), RES)
    planner.compute_shortest_path()
    cells = planner.path_array()
    assert not any(cost[tuple(c)] > 1.0 for c in cells)


def test_a_spot_the_governor_refused_stays_blocked_for_a_while(layout):
    from orr_drake.controllers.local_planner import REFUSED_AHEAD

    assert not DStarLitePlanner(layout).HasInputPort("blocked_time")  # off by default
    h = Harness(DStarLitePlanner(layout, blocked_memory_s=1.0, blocked_after_s=0.5))
    pose = np.array([*layout.start[:2], 0.3])
    held = lambda: h.sys.planner(h.ctx)  # noqa: E731
    h.sys.GetInputPort("blocked_time").FixValue(h.ctx, [0.0])
    free, _ = h.step(pose, Tracks.empty())
    assert len(h.ctx.get_abstract_state(0).get_value().refused) == 0
    h.sys.GetInputPort("blocked_time").FixValue(h.ctx, [0.5])  # held long enough: refused
    h.step(pose, Tracks.empty())
    refused = h.ctx.get_abstract_state(0).get_value().refused
    reach = layout.scenario.robot.radius + REFUSED_AHEAD
    np.testing.assert_allclose(refused[0, :2], pose[:2] + reach * np.array([np.cos(0.3), np.sin(0.3)]))
    assert refused[0, 2] == pytest.approx(0.05 + 1.0)
    i, j = (refused[0, :2] / RES).astype(int)
    assert np.isfinite(static_cost_grid(layout)[i, j])  # free on the map: blocked by the refusal
    assert np.isinf(held().cost_grid[i, j])
    # Still held on the next ticks: the same spot is not refused twice, nor its time extended.
    for _ in range(3):
        h.step(pose, Tracks.empty())
    assert len(h.ctx.get_abstract_state(0).get_value().refused) == 1
    # After blocked_memory_s the spot is free again.
    h.sys.GetInputPort("blocked_time").FixValue(h.ctx, [0.0])
    while h.tick * 0.05 <= 1.2:
        h.step(pose, Tracks.empty())
    assert np.isfinite(held().cost_grid[i, j])
    assert len(h.ctx.get_abstract_state(0).get_value().refused) == 0
    with pytest.raises(ValueError, match="blocked_memory_s"):
        DStarLitePlanner(layout, blocked_memory_s=-1.0)


def test_navigation_blocked_memory_wires_the_governor_into_d_star_lite():
    from orr_drake.diagram import build_navigation_diagram

    cfg = load_scenario("indoor_dynamic", {"navigation.blocked_memory_s": 4.0})
    method = build_navigation_diagram(cfg, "classical", seed=0).system("method")
    local = method.GetSubsystemByName("local_planner")
    assert local.HasInputPort("blocked_time")
    default = build_navigation_diagram("indoor_dynamic", "classical", seed=0).system("method")
    assert not default.GetSubsystemByName("local_planner").HasInputPort("blocked_time")


# ----------------------------------------------------------------------------- on demand


def _moving(k: int) -> Tracks:
    return make_tracks([[1.0 + 0.1 * k, 7.0], [8.0 - 0.1 * k, 9.0], [5.0, 2.0 + 0.05 * k]],
                       [[1.0, 0.0], [-1.0, 0.0], [0.0, 0.5]])


def test_on_demand_skips_ticks_without_demand_and_catches_up_exactly(layout):
    assert not DStarLitePlanner(layout).HasInputPort("demand")  # off by default
    h = Harness(DStarLitePlanner(layout, on_demand=True))
    demand = h.sys.GetInputPort("demand")
    static = static_cost_grid(layout)
    radius = layout.scenario.robot.radius
    start = np.asarray(layout.start, dtype=float)
    full_costs = []
    for k in range(40):
        want = k in (7, 8) or k >= 30
        demand.FixValue(h.ctx, [1.0 if want else 0.0])
        # The robot moves along the way, so the search also has its start moved.
        pose = start + np.array([0.02 * k, 0.01 * k, 0.0])
        path, stats = h.step(pose, _moving(k))
        if not want:
            assert path.shape == (0, 2) and np.isnan(stats[0]) and stats[1] == 0 and stats[2] == 0
            if k < 7:
                assert h.sys.planner(h.ctx) is None  # never searched yet: nothing built
            continue
        # After any run of skipped ticks the path costs what a full search on this tick's
        # inputs gives (D* Lite's incremental update is exact).
        _, fresh_path, fresh_stats = planner_step(None, static, layout.goal, pose, _moving(k), RES, radius)
        assert stats[2] == 1.0 and same_cost(stats[0], fresh_stats[0])
        full_costs.append(fresh_stats[0])
        np.testing.assert_allclose(path[0], pose[:2])
        np.testing.assert_allclose(path[-1], layout.goal)
        assert np.all(layout.static_clearance(sampled(path)) >= radius)
        if k == 31:  # consecutive ticks with demand are cheap incremental ticks again
            assert stats[1] < 400
    assert len(full_costs) == 12


def test_on_demand_unconnected_plans_every_tick_as_before(layout):
    a, b = Harness(DStarLitePlanner(layout)), Harness(DStarLitePlanner(layout, on_demand=True))
    for k in range(6):
        pa, sa = a.step(layout.start, _moving(k))
        pb, sb = b.step(layout.start, _moving(k))
        np.testing.assert_array_equal(pa, pb)
        np.testing.assert_array_equal(sa, sb)


def test_on_demand_keeps_the_refused_spots_up_to_date_on_skipped_ticks(layout):
    h = Harness(DStarLitePlanner(layout, blocked_memory_s=1.0, blocked_after_s=0.5, on_demand=True))
    h.sys.GetInputPort("demand").FixValue(h.ctx, [0.0])
    h.sys.GetInputPort("blocked_time").FixValue(h.ctx, [0.5])
    h.step(np.array([*layout.start[:2], 0.3]), Tracks.empty())
    assert len(h.ctx.get_abstract_state(0).get_value().refused) == 1
    assert h.sys.planner(h.ctx) is None


class _Recording(DStarLitePlanner):
    """D* Lite that records the demand at each evaluation of its path."""

    def __init__(self, layout, **kw) -> None:
        super().__init__(layout, **kw)
        self.reads: list[float] = []

    def _calc_path(self, context, output) -> None:
        self.reads.append(float(self.GetInputPort("demand").Eval(context)[0]))
        super()._calc_path(context, output)


@pytest.mark.parametrize("commitment", [0.0, 2.0])
def test_classical_reads_d_star_lite_only_on_demand(commitment):
    from orr_drake.diagram import build_navigation_diagram
    from orr_drake.methods.classical import make_classical
    from orr_drake.methods.registry import register_method
    from orr_drake.runner import simulate

    cfg = load_scenario("indoor_dynamic", {"navigation.route_commitment_s": commitment,
                                           "task.time_limit_s": 12.0})
    every_tick = load_scenario("indoor_dynamic", {"navigation.dstar_on_demand": False})
    off = build_navigation_diagram(every_tick, "classical", seed=0).system("method")
    assert not off.GetSubsystemByName("local_planner").HasInputPort("demand")
    recorder = {}

    def method(layout):
        recorder["local"] = local = _Recording(layout, on_demand=True)
        return make_classical(layout, local_planner=local)

    register_method("test_recording_classical", method, "test only")
    simulate(build_navigation_diagram(cfg, "test_recording_classical", seed=4))
    reads = np.array(recorder["local"].reads)
    assert len(reads) > 0 and np.all(reads == 1.0)  # never read on a tick without demand
    # The stack's own wiring (the default): the selector's demand feeds the planner.
    ondemand = build_navigation_diagram("indoor_dynamic", "classical", seed=0).system("method")
    assert ondemand.GetSubsystemByName("local_planner").HasInputPort("demand")


def test_on_demand_plans_for_a_reader_whose_demand_rose_after_the_update(layout):
    """Skipped at the tick's update, asked for later in the same tick (the governor's hold
    crossing the threshold in the discrete updates): the reader gets a real path, and the
    stored state stays the skipped one."""
    h = Harness(DStarLitePlanner(layout, on_demand=True))
    demand = h.sys.GetInputPort("demand")
    demand.FixValue(h.ctx, [0.0])
    path, stats = h.step(layout.start, _moving(0))  # stores the skip of tick 0
    assert path.shape == (0, 2) and h.sys.planner(h.ctx) is None
    h.ctx.SetTime(0.0)  # the same tick, after its update
    demand.FixValue(h.ctx, [1.0])
    late = np.array(h.sys.GetOutputPort("local_path").Eval(h.ctx))
    late_stats = np.array(h.sys.GetOutputPort("planner_stats").Eval(h.ctx))
    _, _, fresh = planner_step(None, static_cost_grid(layout), layout.goal, layout.start, _moving(0), RES,
                               layout.scenario.robot.radius)
    assert late_stats[2] == 1.0 and same_cost(late_stats[0], fresh[0]) and len(late) >= 2
    assert h.sys.planner(h.ctx) is None  # nothing stored by the reader


# ----------------------------------------------------------------------------- track memory


def test_remember_tracks_keeps_slow_tracks_that_left_for_a_while():
    from orr_drake.controllers.local_planner import REMEMBER_SPEED, remember_tracks, remembered_discs

    both = make_tracks([[1.0, 1.0], [3.0, 3.0]], [[0.1, 0.0], [REMEMBER_SPEED + 0.1, 0.0]], radius=0.3)
    mem = remember_tracks(np.zeros((0, 5)), both, 1.0, 2.0)
    np.testing.assert_array_equal(mem, [[0.0, 1.0, 1.0, 0.3, 1.0]])  # the fast one is not kept
    assert remembered_discs(mem, both).shape == (0, 3)  # still tracked: in the grid already
    # Gone from the tracks: a standing disc where it was, until 2 s after it was last seen.
    mem = remember_tracks(mem, Tracks.empty(), 2.5, 2.0)
    np.testing.assert_array_equal(remembered_discs(mem, Tracks.empty()), [[1.0, 1.0, 0.3]])
    assert len(remember_tracks(mem, Tracks.empty(), 3.0, 2.0)) == 1
    assert len(remember_tracks(mem, Tracks.empty(), 3.1, 2.0)) == 0
    # Tracked again and fast now: forgotten.
    walking = make_tracks([[1.2, 1.0]], [[REMEMBER_SPEED + 0.5, 0.0]])
    assert len(remember_tracks(mem, walking, 2.6, 2.0)) == 0


def test_d_star_lite_plans_around_a_standing_person_it_no_longer_sees(layout):
    start = np.asarray(layout.start, dtype=float)
    person = make_tracks([start[:2] + [0.8, 0.0]], [[0.05, 0.0]])
    i, j = ((start[:2] + [0.8, 0.0]) / RES).astype(int)
    assert np.isfinite(static_cost_grid(layout)[i, j])  # free on the map: blocked by the person
    for memory, blocked in ((0.0, False), (1.0, True)):
        h = Harness(DStarLitePlanner(layout, track_memory_s=memory))
        h.step(start, person)
        assert np.isinf(h.sys.planner(h.ctx).cost_grid[i, j])
        h.step(start, Tracks.empty())  # the track is gone (out of the detector's view)
        assert np.isinf(h.sys.planner(h.ctx).cost_grid[i, j]) == blocked
    while h.tick * 0.05 <= 1.2:  # memory_s after it was last seen it is free again
        h.step(start, Tracks.empty())
    assert np.isfinite(h.sys.planner(h.ctx).cost_grid[i, j])
    with pytest.raises(ValueError, match="track_memory_s"):
        DStarLitePlanner(layout, track_memory_s=-1.0)


# ----------------------------------------------------------------------------- track window


def test_track_window_stamps_only_the_tracks_near_the_robot(layout):
    static = static_cost_grid(layout)
    near, far = np.array([2.0, 2.0]), np.array([7.0, 2.0])
    tracks = make_tracks([near, far], [[0.0, 0.0], [0.0, 0.0]])
    cell = lambda p: tuple((p / RES).astype(int))  # noqa: E731
    every, _ = dynamic_cost_update(static, tracks, RES, 0.25)
    windowed, changed = dynamic_cost_update(static, tracks, RES, 0.25, window=np.array([1.0, 2.0, 3.0]))
    assert np.isinf(every[cell(near)]) and np.isinf(every[cell(far)])
    assert np.isinf(windowed[cell(near)]) and windowed[cell(far)] == static[cell(far)]
    np.testing.assert_array_equal(changed, np.flatnonzero(windowed.ravel() != static.ravel()))
    # A window holding every track is the grid without one, bit for bit.
    wide, _ = dynamic_cost_update(static, tracks, RES, 0.25, window=np.array([1.0, 2.0, 100.0]))
    np.testing.assert_array_equal(wide, every)


def test_d_star_lite_with_a_track_window_plans_through_people_far_off(layout):
    start = np.asarray(layout.start, dtype=float)
    toward = (layout.goal[:2] - start[:2]) / np.linalg.norm(layout.goal[:2] - start[:2])
    static = static_cost_grid(layout)
    ahead = next(p for p in (start[:2] + d * toward for d in np.arange(3.0, 4.0, 0.1))
                 if np.isfinite(static[tuple((p / RES).astype(int))]))  # free on the map, 3-4 m off
    i, j = (ahead / RES).astype(int)
    person = make_tracks([ahead], [[0.0, 0.0]])
    for window, blocked in ((0.0, True), (5.0, True), (2.0, False)):
        h = Harness(DStarLitePlanner(layout, track_window_m=window))
        h.step(start, person)
        assert np.isinf(h.sys.planner(h.ctx).cost_grid[i, j]) == blocked
    with pytest.raises(ValueError, match="track_window_m"):
        DStarLitePlanner(layout, track_window_m=-1.0)
    cfg = load_scenario("indoor_dynamic", {"navigation.track_window_m": 4.0})
    assert cfg.navigation.track_window_m == 4.0
