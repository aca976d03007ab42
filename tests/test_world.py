"""ObstacleWorld: ObjectSet layout, ORCA agents walking to goals without entering obstacles,
vehicles on routes (headway, yielding) and determinism of the state trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from orr_drake.config import load_scenario
from orr_drake.objects import BOX, CIRCLE, DYNAMIC, STATIC, TARGET, kind_code
from orr_drake.plants.layout import generate_layout, route_length, route_point
from orr_drake.plants.world import AGENT_FIELDS, GOAL_REACHED, VEHICLE_FIELDS, ObstacleWorld

DT = 0.05


def make_world(scenario, seed, overrides=None):
    lay = generate_layout(load_scenario(scenario, overrides), seed)
    return lay, ObstacleWorld(lay, DT)


def run(world, robot_pose, steps, robot_velocity=(0.0, 0.0)):
    """States after 0..steps updates (the robot held still at ``robot_pose``)."""
    ctx = world.CreateDefaultContext()
    world.GetInputPort("robot_pose").FixValue(ctx, np.asarray(robot_pose, dtype=float))
    world.GetInputPort("robot_velocity").FixValue(ctx, np.asarray(robot_velocity, dtype=float))
    xs = [ctx.get_discrete_state_vector().CopyToVector()]
    for k in range(steps):
        ctx.SetTime(k * DT)
        ctx.SetDiscreteState(world.EvalUniquePeriodicDiscreteUpdate(ctx))
        xs.append(ctx.get_discrete_state_vector().CopyToVector())
    return np.array(xs), ctx


def agents_of(world, xs):
    na = world.num_agents
    return xs[:, : na * AGENT_FIELDS].reshape(len(xs), na, AGENT_FIELDS)


def vehicles_of(world, xs):
    na, nv = world.num_agents, world.num_vehicles
    return xs[:, na * AGENT_FIELDS :].reshape(len(xs), nv, VEHICLE_FIELDS)


@pytest.fixture(scope="module")
def indoor():
    """indoor_dynamic seed 1, run 300 ticks with the robot parked at its start."""
    lay, world = make_world("indoor_dynamic", 1)
    xs, ctx = run(world, lay.start, 300)
    return lay, world, xs, ctx


# ---------------------------------------------------------------- ObjectSet


def test_objects_are_ordered_static_dynamic_target(indoor):
    lay, world, xs, ctx = indoor
    objs = world.GetOutputPort("objects").Eval(ctx)
    ns, nd = lay.num_static, world.num_agents + world.num_vehicles
    assert len(objs) == ns + nd + 1
    np.testing.assert_array_equal(objs.types, [STATIC] * ns + [DYNAMIC] * nd + [TARGET])
    np.testing.assert_array_equal(objs.ids, np.arange(len(objs)))
    nb = len(lay.boxes)
    np.testing.assert_array_equal(objs.shapes[:ns], [BOX] * nb + [CIRCLE] * (ns - nb))
    # Static rows: box centres and half sizes, then circles.
    np.testing.assert_allclose(objs.positions[:nb], (lay.boxes[:, :2] + lay.boxes[:, 2:]) / 2)
    np.testing.assert_allclose(objs.half_extents[:nb], (lay.boxes[:, 2:] - lay.boxes[:, :2]) / 2)
    np.testing.assert_allclose(objs.positions[nb:ns], lay.circles[:, :2])
    np.testing.assert_allclose(objs.half_extents[nb:ns, 0], lay.circles[:, 2])
    assert np.all(objs.velocities[:ns] == 0)
    # Dynamic rows follow the state; the target is the goal with the goal tolerance.
    ag = agents_of(world, xs[-1:])[0]
    np.testing.assert_array_equal(objs.positions[ns:ns + world.num_agents], ag[:, 0:2])
    np.testing.assert_array_equal(objs.velocities[ns:ns + world.num_agents], ag[:, 2:4])
    np.testing.assert_array_equal(objs.accelerations[ns:ns + world.num_agents], ag[:, 4:6])
    np.testing.assert_allclose(objs.half_extents[ns:ns + nd, 0], lay.agent_radii)
    np.testing.assert_array_equal(objs.kinds[ns:ns + nd], [kind_code(k) for k in lay.agent_kinds])
    np.testing.assert_array_equal(objs.positions[-1], lay.goal)
    assert objs.half_extents[-1, 0] == lay.scenario.task.goal_tolerance
    assert objs.kinds[-1] == kind_code("goal")
    np.testing.assert_array_equal(objs.dynamic_circles()[:, :2], ag[:, 0:2])


def test_objects_from_state_matches_the_output_port(indoor):
    lay, world, xs, ctx = indoor
    a = world.GetOutputPort("objects").Eval(ctx)
    b = world.objects_from_state(xs[-1])
    for f in ("ids", "types", "kinds", "shapes", "positions", "velocities", "accelerations", "half_extents"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_initial_objects_are_the_layout(indoor):
    lay, world, _, _ = indoor
    objs = world.GetOutputPort("objects").Eval(world.CreateDefaultContext())
    ns = lay.num_static
    np.testing.assert_array_equal(objs.positions[ns:ns + world.num_agents], lay.agent_positions)


# ---------------------------------------------------------------- agents


def test_agents_walk_toward_their_goals(indoor):
    lay, world, xs, _ = indoor
    ag = agents_of(world, xs)
    goal0 = ag[0, :, 6:8]
    d0 = np.linalg.norm(goal0 - ag[0, :, 0:2], axis=1)
    d20 = np.linalg.norm(goal0 - ag[20, :, 0:2], axis=1)
    same_goal = np.all(ag[20, :, 6:8] == goal0, axis=1)
    movers = same_goal & (d0 > 1.0)
    assert movers.sum() >= 3
    assert np.all(d20[movers] < d0[movers] - 0.2)
    # Speeds stay within ORCA's limit (1.2 x the drawn preferred speed).
    speed = np.linalg.norm(ag[:, :, 2:4], axis=2)
    assert np.all(speed <= 1.2 * lay.agent_speeds[None] + 1e-6)


def test_agents_pick_a_new_goal_when_they_reach_one(indoor):
    lay, world, xs, _ = indoor
    ag = agents_of(world, xs)
    changed = np.any(ag[1:, :, 6:8] != ag[:-1, :, 6:8], axis=2)  # (T, Na)
    assert changed.sum() >= 2
    t, i = np.argwhere(changed)[0]
    # The agent was within GOAL_REACHED of its old goal when it switched, and the timer reset.
    assert np.linalg.norm(ag[t + 1, i, 0:2] - ag[t, i, 6:8]) < GOAL_REACHED + 0.1
    assert ag[t + 1, i, 8] == 0.0
    # New goals are free points.
    new_goals = ag[1:, :, 6:8][changed]
    assert np.all(lay.static_clearance(new_goals) >= lay.agent_radii.min())


@pytest.mark.parametrize("scenario, seed", [("indoor_dynamic", 1), ("indoor_dynamic", 4), ("office", 0),
                                            ("corridor", 2)])
def test_agents_never_enter_static_obstacles_or_each_other(scenario, seed, indoor):
    if (scenario, seed) == ("indoor_dynamic", 1):
        lay, world, xs, _ = indoor
    else:
        lay, world = make_world(scenario, seed)
        xs, _ = run(world, lay.start, 300)
    ag = agents_of(world, xs)
    na = world.num_agents
    assert na > 0
    tol = 0.02
    r = lay.agent_radii
    for k in range(0, len(xs), 5):
        pos = ag[k, :, 0:2]
        assert np.all(lay.static_clearance(pos) - r >= -tol), f"tick {k}"
        gap = np.linalg.norm(pos[:, None] - pos[None], axis=2) - (r[:, None] + r[None]) + 3 * np.eye(na)
        assert gap.min() >= -tol, f"tick {k}"


def test_agents_avoid_the_parked_robot(indoor):
    lay, world, xs, _ = indoor
    assert lay.scenario.pedestrians.see_robot
    ag = agents_of(world, xs)
    d = np.linalg.norm(ag[:, :, 0:2] - lay.start[:2], axis=2) - lay.agent_radii - lay.scenario.robot.radius
    assert d.min() >= -0.02


def test_accelerations_are_velocity_differences(indoor):
    _, world, xs, _ = indoor
    ag = agents_of(world, xs)
    np.testing.assert_allclose(ag[1:, :, 4:6], (ag[1:, :, 2:4] - ag[:-1, :, 2:4]) / DT, atol=1e-9)


# ---------------------------------------------------------------- vehicles


def _distance_to_route(p, route):
    a = route
    b = np.roll(route, -1, axis=0)
    ab = b - a
    s = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    return np.min(np.linalg.norm(p - (a + s[:, None] * ab), axis=1))


def test_vehicles_advance_along_their_route():
    lay, world = make_world("campus", 0)
    assert world.num_vehicles == 2 and world.num_agents == 0
    xs, ctx = run(world, lay.start, 200)
    veh = vehicles_of(world, xs)
    ds = np.diff(veh[:, :, 0], axis=0)
    assert np.all(ds > 0)
    # Arc length integrates the mean speed of each tick; speeds stay at their drawn values here.
    np.testing.assert_allclose(ds, 0.5 * (veh[1:, :, 1] + veh[:-1, :, 1]) * DT, atol=1e-12)
    np.testing.assert_allclose(veh[-1, :, 1], lay.vehicle_speeds)
    route = lay.routes[0]
    objs = world.GetOutputPort("objects").Eval(ctx)
    vrows = slice(lay.num_static, lay.num_static + 2)
    for j in range(2):
        p = objs.positions[vrows][j]
        assert _distance_to_route(p, route) < 1e-9
        pos, u = route_point(route, veh[-1, j, 0])
        np.testing.assert_allclose(p, pos)
        np.testing.assert_allclose(objs.velocities[vrows][j], u * veh[-1, j, 1])
        assert objs.kinds[vrows][j] == kind_code("vehicle")
        assert objs.half_extents[vrows][j, 0] == lay.vehicle_radius
    # They went more than once around a whole side of the route.
    assert np.all(veh[-1, :, 0] - veh[0, :, 0] > 0.8 * 200 * DT * lay.vehicle_speeds.min())
    assert route_length(route) == pytest.approx(2 * (37.0 + 3.0))


def test_vehicles_yield_to_a_robot_in_their_lane():
    lay, world = make_world("campus", 0)
    veh0 = world.layout.vehicle_s0
    pos, u = route_point(lay.routes[0], veh0[0])
    robot = np.array([*(pos + 3.0 * u), 0.0])
    xs, ctx = run(world, robot, 160)
    veh = vehicles_of(world, xs)
    gaps = np.array([np.linalg.norm(route_point(lay.routes[0], s)[0] - robot[:2]) for s in veh[:, 0, 0]])
    gaps -= lay.vehicle_radius + lay.scenario.robot.radius
    assert gaps[0] > 1.5
    assert veh[-1, 0, 1] < 0.01  # it (nearly) stopped...
    assert np.all(gaps > 0.5 - 1e-6)  # ...short of the robot, keeping a 0.5 m standoff
    assert np.all(veh[1:, :, 2] >= -6.0 - 1e-9)  # within the braking limit
    # The other vehicle, far away on the route, kept going.
    assert veh[-1, 1, 1] == pytest.approx(lay.vehicle_speeds[1])
    # Once the robot leaves the lane the vehicle drives on.
    world.GetInputPort("robot_pose").FixValue(ctx, lay.start)
    for k in range(160, 200):
        ctx.SetTime(k * DT)
        ctx.SetDiscreteState(world.EvalUniquePeriodicDiscreteUpdate(ctx))
    speed = vehicles_of(world, ctx.get_discrete_state_vector().CopyToVector()[None])[0, 0, 1]
    assert speed == pytest.approx(lay.vehicle_speeds[0])


def test_vehicles_keep_headway_on_a_shared_route():
    lay, world = make_world("outdoor_semistructured", 3, {"vehicles.count": [6, 6]})
    assert world.num_vehicles == 6
    xs, _ = run(world, lay.start, 200)
    veh = vehicles_of(world, xs)
    r = lay.vehicle_radius
    for k in range(0, len(xs), 10):
        p = np.array([route_point(lay.routes[0], s)[0] for s in veh[k, :, 0]])
        gap = np.linalg.norm(p[:, None] - p[None], axis=2) + 10 * np.eye(6)
        assert gap.min() > 2 * r, f"tick {k}"


# ---------------------------------------------------------------- determinism


def test_same_seed_gives_identical_state_trajectories():
    lay_a, world_a = make_world("indoor_dynamic", 2)
    lay_b, world_b = make_world("indoor_dynamic", 2)
    xa, _ = run(world_a, lay_a.start, 120)
    xb, _ = run(world_b, lay_b.start, 120)
    np.testing.assert_array_equal(xa, xb)
    lay_c, world_c = make_world("indoor_dynamic", 3)
    xc, _ = run(world_c, lay_c.start, 5)
    assert xc.shape != xa[:6].shape or not np.array_equal(xc, xa[:6])


def test_results_depend_on_the_context_alone():
    # Two contexts stepped alternately on one world instance match a clean single run.
    lay, world = make_world("indoor_dynamic", 2)
    clean, _ = run(ObstacleWorld(lay, DT), lay.start, 60)
    ctxs = []
    for pose in (lay.start, lay.start + np.array([1.0, 1.0, 0.0])):
        ctx = world.CreateDefaultContext()
        world.GetInputPort("robot_pose").FixValue(ctx, pose)
        world.GetInputPort("robot_velocity").FixValue(ctx, np.zeros(2))
        ctxs.append(ctx)
    for k in range(60):
        for ctx in ctxs:
            ctx.SetTime(k * DT)
            ctx.SetDiscreteState(world.EvalUniquePeriodicDiscreteUpdate(ctx))
    np.testing.assert_array_equal(ctxs[0].get_discrete_state_vector().CopyToVector(), clean[-1])
