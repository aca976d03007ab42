"""generate_layout: determinism per seed, clearances of start, goal, furniture and agents, an
independently checked start-to-goal route, and one-line LayoutErrors for infeasible scenarios."""

from __future__ import annotations

from collections import deque
from dataclasses import fields

import numpy as np
import pytest

from orr_drake.config import builtin_scenario_names, load_scenario, scenario_from_dict
from orr_drake.errors import LayoutError
from orr_drake.geometry import point_box_distance
from orr_drake.plants import layout as layout_module
from orr_drake.plants.layout import (
    GRID_RESOLUTION,
    Layout,
    generate_layout,
    route_length,
    route_point,
    sample_free_point,
)

SCENARIOS = builtin_scenario_names()


def _layout_arrays(lay: Layout) -> dict:
    out = {}
    for f in fields(Layout):
        v = getattr(lay, f.name)
        if f.name != "scenario":
            out[f.name] = v
    return out


def assert_same_layout(a: Layout, b: Layout) -> None:
    da, db = _layout_arrays(a), _layout_arrays(b)
    assert da.keys() == db.keys()
    for k in da:
        if isinstance(da[k], tuple) and da[k] and isinstance(da[k][0], np.ndarray):
            assert len(da[k]) == len(db[k])
            for x, y in zip(da[k], db[k], strict=True):
                np.testing.assert_array_equal(x, y)
        else:
            np.testing.assert_array_equal(da[k], db[k], err_msg=k)


def _in_regions(p, regions, size):
    if not regions:
        return 0 <= p[0] <= size[0] and 0 <= p[1] <= size[1]
    return any(abs(p[0] - r.center[0]) <= r.size[0] / 2 + 1e-9 and abs(p[1] - r.center[1]) <= r.size[1] / 2
               + 1e-9 for r in regions)


def find_route(lay: Layout, radius: float, res: float = GRID_RESOLUTION) -> list[np.ndarray] | None:
    """Breadth-first search over cell centres whose clearance (``Layout.static_clearance``,
    independent of the generator's occupancy grid) exceeds ``radius`` plus half a cell
    diagonal; returns the path from start to goal as points, or None."""
    w, h = lay.size
    nx, ny = int(np.ceil(w / res)), int(np.ceil(h / res))
    xs, ys = (np.arange(nx) + 0.5) * res, (np.arange(ny) + 0.5) * res
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    clear = lay.static_clearance(np.column_stack([gx.ravel(), gy.ravel()])).reshape(nx, ny)
    free = clear >= radius + res * np.sqrt(0.5)

    def cell(p):
        return min(int(p[0] / res), nx - 1), min(int(p[1] / res), ny - 1)

    s, g = cell(lay.start), cell(lay.goal)
    if not (free[s] and free[g]):
        return None
    prev = {s: None}
    queue = deque([s])
    while queue:
        c = queue.popleft()
        if c == g:
            break
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                n = (c[0] + di, c[1] + dj)
                if 0 <= n[0] < nx and 0 <= n[1] < ny and free[n] and n not in prev:
                    prev[n] = c
                    queue.append(n)
    if g not in prev:
        return None
    path, c = [], g
    while c is not None:
        path.append(np.array([xs[c[0]], ys[c[1]]]))
        c = prev[c]
    return [lay.goal, *path, lay.start[:2]][::-1]


# ---------------------------------------------------------------- determinism


@pytest.mark.parametrize("name", SCENARIOS)
def test_same_seed_gives_identical_layout(name):
    cfg = load_scenario(name)
    a = generate_layout(cfg, 7)
    np.random.seed(123)  # global numpy state must not matter
    _ = generate_layout(cfg, 8)  # nor what ran before
    b = generate_layout(load_scenario(name), 7)
    assert_same_layout(a, b)


@pytest.mark.parametrize("name", SCENARIOS)
def test_different_seeds_give_different_layouts(name):
    cfg = load_scenario(name)
    a, b = generate_layout(cfg, 0), generate_layout(cfg, 1)
    if cfg.task.start and cfg.task.goal:  # a fixed task (crowdnav_circle): the agents differ
        assert np.array_equal(a.start, b.start) and np.array_equal(a.goal, b.goal)
        assert not np.array_equal(a.agent_positions, b.agent_positions)
        return
    assert not np.array_equal(a.start, b.start)
    assert not np.array_equal(a.goal, b.goal)
    if cfg.static.density[1] == 0:  # a fixed static map (e.g. cooperative): the agents differ
        assert not np.array_equal(a.agent_positions, b.agent_positions)
        return
    assert len(a.boxes) != len(b.boxes) or len(a.circles) != len(b.circles) or not (
        np.array_equal(a.boxes, b.boxes) and np.array_equal(a.circles, b.circles))


def test_negative_seed_is_a_layout_error():
    with pytest.raises(LayoutError, match=r"seed: expected an integer in \[0, 2\^63\)"):
        generate_layout(load_scenario("office"), -1)


@pytest.mark.parametrize("seed", [2**63, 2**64, 2**70, 1.5, True, "3", None])
def test_seeds_that_would_alias_or_truncate_are_layout_errors(seed):
    # 2**64 used to wrap around to seed 0's trajectory; 1.5 used to be truncated to 1.
    with pytest.raises(LayoutError, match="seed: expected an integer"):
        generate_layout(load_scenario("office"), seed)


def test_largest_seed_is_accepted():
    assert generate_layout(load_scenario("office"), 2**63 - 1).seed == 2**63 - 1


# ---------------------------------------------------------------- validity


@pytest.mark.parametrize("name", SCENARIOS)
@pytest.mark.parametrize("seed", [0, 5])
def test_start_goal_and_route(name, seed):
    cfg = load_scenario(name)
    lay = generate_layout(cfg, seed)
    radius = cfg.robot.radius
    pts = np.stack([lay.start[:2], lay.goal])
    # Start and goal are clear of every obstacle and wall by the radius plus the task clearance.
    assert np.all(lay.static_clearance(pts) >= radius + cfg.task.clearance - 1e-9)
    assert np.linalg.norm(lay.goal - lay.start[:2]) >= cfg.task.min_distance
    assert _in_regions(lay.start, cfg.task.start_regions, lay.size)
    assert _in_regions(lay.goal, cfg.task.goal_regions, lay.size)
    assert -np.pi <= lay.start[2] <= np.pi
    # An independent search finds a route, and every piece of it is clear for the robot's disc.
    route = find_route(lay, radius)
    assert route is not None
    for a, b in zip(route, route[1:], strict=False):
        assert lay.line_clear(a, b, radius)


@pytest.mark.parametrize("name", SCENARIOS)
def test_furniture_inside_the_room_and_apart(name):
    cfg = load_scenario(name)
    lay = generate_layout(cfg, 3)
    w, h = lay.size
    nfb, nfc = len(cfg.static.fixed_boxes), len(cfg.static.fixed_circles)
    assert lay.box_kinds[:nfb] == ("fixed",) * nfb and lay.circle_kinds[:nfc] == ("fixed",) * nfc
    assert len(lay.box_kinds) == len(lay.boxes) and len(lay.circle_kinds) == len(lay.circles)
    names = {k.name for k in cfg.static.kinds}
    assert set(lay.box_kinds[nfb:]) | set(lay.circle_kinds[nfc:]) <= names
    bx, cs = lay.boxes, lay.circles
    assert np.all(bx[:, 0] >= -1e-9) and np.all(bx[:, 2] <= w + 1e-9)
    assert np.all(bx[:, 1] >= -1e-9) and np.all(bx[:, 3] <= h + 1e-9)
    assert np.all(cs[:, 0] - cs[:, 2] >= -1e-9) and np.all(cs[:, 0] + cs[:, 2] <= w + 1e-9)
    gap = cfg.static.min_gap
    # Random circles keep min_gap from every other shape.
    for k in range(nfc, len(cs)):
        others = np.delete(cs, k, axis=0)
        if len(others):
            d = np.linalg.norm(others[:, :2] - cs[k, :2], axis=1) - others[:, 2] - cs[k, 2]
            assert d.min() >= gap - 1e-9
        if len(bx):
            assert point_box_distance(cs[k:k + 1, :2], bx).min() - cs[k, 2] >= gap - 1e-9
    # Random boxes do not overlap other boxes grown by min_gap.
    for k in range(nfb, len(bx)):
        o = np.delete(bx, k, axis=0)
        b = bx[k] + np.array([-gap, -gap, gap, gap])
        overlap = (b[0] < o[:, 2]) & (b[2] > o[:, 0]) & (b[1] < o[:, 3]) & (b[3] > o[:, 1])
        assert not overlap.any()


@pytest.mark.parametrize("name", SCENARIOS)
def test_agents_and_vehicles(name):
    cfg = load_scenario(name)
    lay = generate_layout(cfg, 4)
    na = len(lay.agent_positions)
    assert lay.agent_goals.shape == (na, 2) and len(lay.agent_radii) == na == len(lay.agent_kinds)
    max_agents = cfg.pedestrians.count[1] + cfg.robots.count[1]
    assert na <= max_agents
    if na:
        r = lay.agent_radii
        assert np.all(lay.static_clearance(lay.agent_positions) >= r + 0.05 - 1e-9)
        assert np.all(lay.static_clearance(lay.agent_goals) >= r + 0.05 - 1e-9)
        # Random agents keep 1 m from the robot's start and goal; crossing patterns keep
        # CrowdNav's 0.2 m gap (tests/test_scripted_agents.py checks those rules).
        margin = 1.0 if cfg.pedestrians.pattern == "random" else 0.2
        for p, rr in zip(lay.agent_positions, r, strict=True):
            for q in (lay.start[:2], lay.goal):
                assert np.linalg.norm(p - q) >= margin + cfg.robot.radius + rr - 1e-9
        d = np.linalg.norm(lay.agent_positions[:, None] - lay.agent_positions[None], axis=2)
        need = r[:, None] + r[None] + 0.2
        assert np.all((d >= need - 1e-9) | np.eye(na, dtype=bool))
        for p, g, rr in zip(lay.agent_positions, lay.agent_goals, r, strict=True):
            assert np.array_equal(p, g) or lay.line_clear(p, g, rr + 0.05)
        for kind, sp in zip(lay.agent_kinds, lay.agent_speeds, strict=True):
            group = cfg.pedestrians if kind == "pedestrian" else cfg.robots
            assert group.speed[0] <= sp <= group.speed[1]
    nv = len(lay.vehicle_s0)
    assert cfg.vehicles.count[0] <= nv <= cfg.vehicles.count[1]
    if nv:
        lo, hi = cfg.vehicles.speed
        assert np.all((lo <= lay.vehicle_speeds) & (lay.vehicle_speeds <= hi))
        for k in range(nv):
            assert 0 <= lay.vehicle_s0[k] < route_length(lay.routes[lay.vehicle_routes[k]])
    lo, hi = cfg.world.friction
    assert lo <= lay.friction <= hi


def test_illumination_is_constant_or_sinusoidal():
    lay = generate_layout(load_scenario("outdoor_semistructured"), 0)
    assert lay.illumination_mean == pytest.approx(1000.0)
    assert lay.illumination_amplitude == pytest.approx(500.0)
    assert lay.illumination(30.0) == pytest.approx(1500.0)  # a quarter of the 120 s period
    assert lay.illumination(90.0) == pytest.approx(500.0)
    lay = generate_layout(load_scenario("campus"), 0)
    assert 700.0 <= lay.illumination(0.0) == lay.illumination(33.0) <= 1200.0


def test_route_point_and_length():
    route = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0]])
    assert route_length(route) == pytest.approx(12.0)
    p, u = route_point(route, 5.0)
    np.testing.assert_allclose(p, [4.0, 1.0])
    np.testing.assert_allclose(u, [0.0, 1.0])
    p, u = route_point(route, 12.0 + 2.0)  # wraps around
    np.testing.assert_allclose(p, [2.0, 0.0])
    p, u = route_point(route, 9.5)  # on the closing edge back to the start
    np.testing.assert_allclose(p, [4.0 - 0.8 * 2.5, 3.0 - 0.6 * 2.5])
    np.testing.assert_allclose(u, [-0.8, -0.6])


def test_sample_free_point_respects_its_constraints():
    lay = generate_layout(load_scenario("office"), 0)
    rng = np.random.default_rng(0)
    regions = np.array([[1.0, 1.0, 4.0, 11.0]])
    for _ in range(20):
        p = sample_free_point(rng, lay, 0.4, regions, avoid=lay.start[None, :2], avoid_dist=1.5,
                              visible_from=lay.start[:2])
        if p is None:
            continue
        assert lay.static_clearance(p[None])[0] >= 0.4
        assert 1.4 <= p[0] <= 3.6 and 1.4 <= p[1] <= 10.6
        assert np.linalg.norm(p - lay.start[:2]) >= 1.5
        assert lay.line_clear(lay.start[:2], p, 0.4)
    # A radius larger than the room has no free point.
    assert sample_free_point(rng, lay, 20.0, tries=5) is None


# ---------------------------------------------------------------- infeasible scenarios


def _walled(extra=None):
    data = {
        "name": "walled",
        "world": {"size": [6.0, 6.0]},
        "static": {"fixed_boxes": [{"center": [3.0, 3.0], "size": [6.0, 0.2]}]},
        "task": {"start_regions": [{"center": [3.0, 1.0], "size": [4.0, 1.0]}],
                 "goal_regions": [{"center": [3.0, 5.0], "size": [4.0, 1.0]}],
                 "min_distance": 2.0, "clearance": 0.2},
    }
    data.update(extra or {})
    return scenario_from_dict(data, "walled.yaml")


def test_a_wall_splitting_the_room_is_a_one_line_layout_error():
    with pytest.raises(LayoutError) as info:
        generate_layout(_walled(), 0)
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("walled.yaml")
    assert "start-to-goal" in msg and "40 attempts" in msg


def test_a_door_narrower_than_the_robot_is_infeasible_and_a_wide_one_is_not():
    # The wall with a door: 0.4 m is narrower than the 0.5 m robot; 0.9 m lets it through.
    def door(width):
        left = (6.0 - width) / 2
        return {"static": {"fixed_boxes": [
            {"center": [left / 2, 3.0], "size": [left, 0.2]},
            {"center": [6.0 - left / 2, 3.0], "size": [left, 0.2]},
        ]}}

    with pytest.raises(LayoutError):
        generate_layout(_walled(door(0.4)), 0)
    lay = generate_layout(_walled(door(0.9)), 0)
    assert find_route(lay, lay.scenario.robot.radius) is not None


def test_too_dense_furniture_is_a_one_line_layout_error():
    # A 1.2 m wide corridor: any chair (r >= 0.3, centred at least r from the walls) leaves at
    # most 0.6 m beside it, less than the 0.64 m the robot's inflated disc needs. Every attempt fails.
    data = {
        "name": "packed",
        "world": {"size": [1.2, 8.0]},
        "static": {"density": [2.0, 2.0],
                   "regions": [{"center": [0.6, 4.0], "size": [1.2, 2.0]}],
                   "kinds": [{"name": "chair", "shape": "circle", "size": [0.3, 0.35]}]},
        "task": {"start_regions": [{"center": [0.6, 0.8], "size": [1.2, 1.0]}],
                 "goal_regions": [{"center": [0.6, 7.2], "size": [1.2, 1.0]}],
                 "min_distance": 5.0, "clearance": 0.2},
    }
    with pytest.raises(LayoutError) as info:
        generate_layout(scenario_from_dict(data, "packed.yaml"), 0)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith("packed.yaml") and "static.density" in msg
    assert "furniture blocks every route" in msg
    # Without furniture the same corridor is feasible.
    data["static"]["density"] = [0.0, 0.0]
    lay = generate_layout(scenario_from_dict(data, "packed.yaml"), 0)
    assert find_route(lay, lay.scenario.robot.radius) is not None


def test_saturated_furniture_is_a_one_line_layout_error(monkeypatch):
    # Far more furniture than fits: placement stops once the room is full instead of burning
    # 25 tries on each remaining obstacle. (Speed is measured in benchmarks, never asserted
    # on the wall clock in a test.)
    monkeypatch.setattr(layout_module, "MAX_ATTEMPTS", 2)
    cfg = load_scenario("indoor_dynamic", {
        "world.size": [6.0, 4.0], "static.density": 40.0, "task.min_distance": 3.5,
        "task.start_regions": [{"center": [1.0, 2.0], "size": [2.0, 4.0]}],
        "task.goal_regions": [{"center": [5.0, 2.0], "size": [2.0, 4.0]}]})
    with pytest.raises(LayoutError, match="furniture blocks every route"):
        generate_layout(cfg, 0)


def test_unreachable_goal_distance_is_a_one_line_layout_error():
    cfg = load_scenario("office", {"task.min_distance": 100.0})
    with pytest.raises(LayoutError) as info:
        generate_layout(cfg, 0)
    msg = str(info.value)
    assert "\n" not in msg and "min_distance" in msg


@pytest.mark.parametrize("name", ["indoor_dynamic", "outdoor_semistructured", "campus"])
def test_one_point_clearance_is_the_vector_formula_bit_for_bit(name):
    lay = generate_layout(load_scenario(name), 3)
    rng = np.random.default_rng(0)
    w, h = lay.size
    pts = np.vstack([rng.uniform([-1, -1], [w + 1, h + 1], (400, 2)),
                     lay.boxes[:, :2], lay.circles[:, :2], [[0.0, 0.0], [w, h]]])
    many = lay.static_clearance(pts)  # the vectorised reference
    one = np.array([lay.static_clearance(p[None])[0] for p in pts])
    assert one.tobytes() == many.tobytes()


def test_region_sample_draws_what_choice_and_uniform_draw():
    # _sample_in replaces rng.choice(R, p=...) and rng.uniform(lo, hi) by their arithmetic;
    # the points and the generator's stream must stay bit for bit (layouts, recorded runs).
    meta = np.random.default_rng(3)
    for seed in range(300):
        n = int(meta.integers(2, 7))
        lo = meta.uniform(-5.0, 5.0, (n, 2))
        regions = np.hstack([lo, lo + meta.uniform(0.0, 4.0, (n, 2))])
        margin = float(meta.choice([0.0, 0.1, 0.3]))
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(20):
            p = layout_module._sample_in(a, regions, margin=margin)
            areas = np.prod(np.maximum(regions[:, 2:] - regions[:, :2] - 2 * margin, 1e-9), axis=1)
            k = b.choice(n, p=areas / areas.sum())
            lo_k = regions[k, :2] + margin
            q = b.uniform(lo_k, np.maximum(regions[k, 2:] - margin, lo_k))
            assert p.tobytes() == q.tobytes()
        assert a.random() == b.random()


def test_choice_index_draws_what_rng_choice_draws():
    # The furniture kind and region draws: rng.choice(n, p=p) replaced, zero weights included.
    meta = np.random.default_rng(5)
    for seed in range(400):
        n = int(meta.integers(1, 8))
        w = meta.uniform(0.0, 3.0, n) * (meta.random(n) < 0.8)
        if w.sum() == 0:
            w[0] = 1.0
        p = w / w.sum()
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(10):
            assert layout_module._choice_index(a, p.tolist()) == b.choice(n, p=p)
        assert a.random() == b.random()


def test_one_region_sample_keeps_the_generator_stream():
    # _sample_in skips rng.choice for a single region but must draw what it draws.
    regions = np.array([[0.0, 0.0, 4.0, 3.0]])
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    for _ in range(50):
        p = layout_module._sample_in(a, regions, margin=0.2)
        k = b.choice(1, p=np.array([1.0]))
        q = b.uniform(regions[k, :2] + 0.2, np.maximum(regions[k, 2:] - 0.2, regions[k, :2] + 0.2))
        assert p.tobytes() == q.tobytes()
    assert a.random() == b.random()


@pytest.mark.parametrize("scenario", ["indoor_dynamic", "outdoor_semistructured", "campus"])
def test_compiled_free_points_are_the_python_loops_points(scenario):
    # The world's candidate goals: one compiled call for n sample_free_point calls. The same
    # points and the same generator stream (numba's Generator draws numpy's doubles), with
    # one region and several, found and not found (a radius too wide for some tries).
    from orr_drake.seeding import episode_rng

    cfg = load_scenario(scenario)
    misses = 0
    for seed in range(4):
        lay = generate_layout(cfg, seed)
        room = layout_module.regions_or_room([], lay.size)
        walkways = layout_module.regions_or_room(cfg.pedestrians.regions, lay.size)
        two = np.array([[0.0, 0.0, 3.0, 3.0], [4.0, 4.0, 9.0, 6.0]])
        for regions, radius, tries in [(room, 0.3, 10), (walkways, 0.3, 10), (two, 1.2, 2)]:
            a, b = episode_rng(seed, 9, 1), episode_rng(seed, 9, 1)
            fast = layout_module.sample_free_points(a, lay, radius, regions, 64, tries)
            slow = [layout_module.sample_free_point(b, lay, radius, regions, tries=tries) for _ in range(64)]
            slow = np.array([p for p in slow if p is not None]).reshape(-1, 2)
            assert fast.tobytes() == slow.tobytes(), (scenario, seed, radius)
            assert a.random() == b.random()
            misses += 64 - len(slow)
    assert misses > 0  # the not-found branch ran too


def test_compiled_furniture_is_the_reference_placement(monkeypatch):
    # Every placement generate_layout asks for, compiled and in Python from copies of the
    # same generator: the same boxes, circles and kinds bit for bit, and the same stream
    # after (every built-in scene and the examples, boxes and circles, full regions too).
    import copy
    from pathlib import Path

    calls = {"n": 0, "pieces": 0}
    compiled = layout_module._place_furniture

    def both(rng, cfg, *args):
        twin = copy.deepcopy(rng)
        got = compiled(rng, cfg, *args)
        want = layout_module._place_furniture_reference(twin, cfg, *args)
        assert [len(x) for x in got] == [len(x) for x in want]
        for g, w in zip(got, want, strict=True):
            assert all((a == b) if isinstance(a, str) else a.tobytes() == b.tobytes()
                       for a, b in zip(g, w, strict=True))
        assert rng.random() == twin.random()
        calls["n"] += 1
        calls["pieces"] += len(got[0]) + len(got[2])
        return compiled(copy.deepcopy(twin), cfg, *args)  # any result: the stream was checked

    monkeypatch.setattr(layout_module, "_place_furniture", both)
    examples = sorted(Path(__file__).resolve().parents[1].glob("examples/scenarios/*.yaml"))
    for name in [*builtin_scenario_names(), *map(str, examples)]:
        cfg = load_scenario(name)
        for seed in range(3):
            try:
                generate_layout(cfg, seed)
            except LayoutError:
                pass  # a layout that failed its route check still placed furniture first
    dense = load_scenario("indoor_dynamic", {"static.density": [3.0, 3.0]})  # the regions fill up
    for seed in range(3):
        both(np.random.default_rng(seed), dense, np.zeros((0, 4)), np.zeros((0, 3)),
             np.array([[2.0, 2.0], [8.0, 13.0]]), 0.55)
    assert calls["n"] > 30 and calls["pieces"] > 500


def test_compiled_region_sample_is_the_python_sample_up_to_seven_regions():
    # _sample_in_nb recomputes the region shares (numpy's in-order sum holds below 8 numbers).
    meta = np.random.default_rng(11)
    for seed in range(200):
        n = int(meta.integers(1, layout_module.MAX_COMPILED_REGIONS + 1))
        lo = meta.uniform(-5.0, 5.0, (n, 2))
        regions = np.hstack([lo, lo + meta.uniform(0.0, 4.0, (n, 2)) * meta.choice([1e-3, 1.0, 30.0])])
        margin = float(meta.choice([0.0, 0.1, 0.3, meta.uniform(0.0, 1.0)]))
        a, b = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(10):
            x, y = layout_module._sample_in_nb(a, regions, margin)
            assert np.array([x, y]).tobytes() == layout_module._sample_in(b, regions, margin=margin).tobytes()
        assert a.random() == b.random()
