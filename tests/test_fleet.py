"""The multi-robot fleet: starts and goals, the fleet view, the separation guard, the fleet
monitor, the whole 4-robot diagram (determinism, metrics) and its command line."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from orr_drake.cli import main
from orr_drake.config import load_scenario
from orr_drake.controllers.separation import (
    SeparationGuard,
    approach_distances,
    keep_right,
    scan_proxies,
    separation_speed,
)
from orr_drake.diagram import build_fleet_diagram, robot_seed
from orr_drake.errors import LayoutError
from orr_drake.objects import DYNAMIC, STATIC, TARGET, ObjectSet, Tracks, kind_code
from orr_drake.plants.fleet import antipodal_points, fleet_scenario, fleet_tasks
from orr_drake.plants.layout import generate_layout
from orr_drake.plants.world import ObstacleWorld
from orr_drake.runner import simulate_fleet
from orr_drake.systems.fleet import FleetMonitor, HaltWhenDone, fleet_objects, fleet_step, pair_distances

ROBOT = kind_code("robot")
FLEET4 = {"fleet.size": 4}


def _cfg(**extra):
    return load_scenario("cooperative", {**FLEET4, **extra})


def _segments_cross(a, b, c, d) -> bool:
    def orient(p, q, r):
        return np.sign((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))
    return orient(a, b, c) != orient(a, b, d) and orient(c, d, a) != orient(c, d, b)


# ----------------------------------------------------------------- starts and goals


def test_antipodal_points_are_opposite_on_the_circle():
    starts, goals = antipodal_points(4, np.array([5.0, 5.0]), 2.0, 0.0, np.zeros((4, 2, 2)))
    np.testing.assert_allclose(starts, [[7, 5], [5, 7], [3, 5], [5, 3]], atol=1e-12)
    np.testing.assert_allclose(goals, [[3, 5], [5, 3], [7, 5], [5, 7]], atol=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_fleet_tasks_conflict_and_are_clear(seed):
    cfg = fleet_scenario(_cfg())
    layout = generate_layout(cfg, seed)
    t = fleet_tasks(layout)
    assert t.starts.shape == (4, 3) and t.goals.shape == (4, 2)
    center = np.array([7.5, 10.0])
    for i in range(4):  # every straight route runs through the centre (within the jitter) ...
        a, b = t.starts[i, :2], t.goals[i]
        s_ = np.clip(np.dot(center - a, b - a) / np.dot(b - a, b - a), 0, 1)
        assert np.linalg.norm(a + s_ * (b - a) - center) <= 2 * cfg.fleet.jitter
        for j in range(i + 1, 4):  # ... so neighbours' routes cross and opposite ones overlap
            if j != i + 2:
                assert _segments_cross(a, b, t.starts[j, :2], t.goals[j])
    for pts in (t.starts[:, :2], t.goals):
        assert np.all(layout.static_clearance(pts) >= cfg.robot.radius + cfg.task.clearance)
        assert pair_distances(pts).min() >= cfg.fleet.min_separation
    heading = np.arctan2(t.goals[:, 1] - t.starts[:, 1], t.goals[:, 0] - t.starts[:, 0])
    np.testing.assert_allclose(t.starts[:, 2], heading)
    again = fleet_tasks(generate_layout(cfg, seed))
    assert np.array_equal(again.starts, t.starts) and np.array_equal(again.goals, t.goals)


def test_fleet_tasks_differ_between_seeds():
    cfg = fleet_scenario(_cfg())
    a, b = (fleet_tasks(generate_layout(cfg, s)) for s in (0, 1))
    assert not np.array_equal(a.starts, b.starts)


def test_fleet_scenario_makes_room_for_our_robots():
    cfg = load_scenario("cooperative")
    assert fleet_scenario(cfg) is cfg  # one robot: as it is
    four = fleet_scenario(_cfg())
    assert cfg.robots.count == (3, 3) and four.robots.count == (0, 0)
    assert fleet_scenario(_cfg(**{"fleet.replace_orca_robots": False})).robots.count == (3, 3)


def test_a_circle_that_does_not_fit_names_the_field():
    cfg = fleet_scenario(_cfg(**{"fleet.circle_radius": 30.0}))
    with pytest.raises(LayoutError, match="fleet.circle_radius"):
        fleet_tasks(generate_layout(cfg, 0))


def test_robot_seeds_are_distinct_and_robot_zero_keeps_the_episode_seed():
    seeds = [robot_seed(7, i) for i in range(8)]
    assert seeds[0] == 7 and len(set(seeds)) == 8 and all(0 <= s < 2**63 for s in seeds)


# ----------------------------------------------------------------- the world and the view


def test_world_takes_every_robot_and_refuses_vehicles():
    cfg = fleet_scenario(_cfg())
    layout = generate_layout(cfg, 0)
    t = fleet_tasks(layout)
    world = ObstacleWorld(layout, 0.05, robot_starts=t.starts)
    assert world.num_robots == 4
    assert world.GetInputPort("robot_pose").size() == 12 and world.GetInputPort("robot_velocity").size() == 8
    out = load_scenario("outdoor_semistructured")
    with pytest.raises(ValueError, match="vehicles"):
        ObstacleWorld(generate_layout(out, 0), 0.05, robot_starts=np.zeros((2, 3)))


def _objects() -> ObjectSet:
    return ObjectSet(ids=np.array([0, 1, 2]), types=np.array([STATIC, DYNAMIC, TARGET]),
                     kinds=np.array([1, kind_code("pedestrian"), kind_code("goal")]),
                     shapes=np.zeros(3, dtype=int),
                     positions=np.array([[1.0, 1.0], [2.0, 2.0], [9.0, 9.0]]), velocities=np.zeros((3, 2)),
                     accelerations=np.zeros((3, 2)), half_extents=np.full((3, 2), 0.3))


def test_fleet_objects_add_the_other_robots_and_the_own_goal():
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, np.pi / 2], [5.0, 5.0, np.pi]])
    vel = np.array([[1.0, 0.0], [0.5, 0.1], [0.2, 0.0]])
    view = fleet_objects(_objects(), 0, poses, vel, 0.25, np.array([4.0, 4.0]), id_base=3)
    assert view.ids.tolist() == [0, 1, 4, 5, 2]
    assert view.types.tolist() == [STATIC, DYNAMIC, DYNAMIC, DYNAMIC, TARGET]
    assert view.kinds[2:4].tolist() == [ROBOT, ROBOT]
    np.testing.assert_allclose(view.positions[2:4], [[3, 0], [5, 5]])
    np.testing.assert_allclose(view.velocities[2:4], [[0, 0.5], [-0.2, 0]], atol=1e-12)
    np.testing.assert_allclose(view.half_extents[2:4], 0.25)
    np.testing.assert_allclose(view.positions[4], [4, 4])  # robot 0's goal, not the world's
    alone = fleet_objects(_objects(), 0, poses[:1], vel[:1], 0.25, np.array([1.0, 2.0]), id_base=3)
    assert len(alone) == 3  # a fleet of one sees no other robot


def test_a_built_fleet_gives_every_object_its_own_id():
    fleet = build_fleet_diagram(_cfg(), "goal_seeker", seed=0)
    ctx = fleet.diagram.CreateDefaultContext()
    for i in range(4):
        view = fleet.diagram.GetSubsystemByName(f"view_{i}")
        objects = view.GetOutputPort("objects").Eval(view.GetMyContextFromRoot(ctx))
        assert len(set(objects.ids.tolist())) == len(objects)
        assert np.count_nonzero(objects.kinds == ROBOT) == 3
        np.testing.assert_array_equal(objects.positions[objects.types == TARGET][0], fleet.tasks.goals[i])


def test_halt_when_done_passes_then_holds():
    halt = HaltWhenDone()
    ctx = halt.CreateDefaultContext()
    halt.GetInputPort("command").FixValue(ctx, [0.4, -0.2])
    halt.GetInputPort("status").FixValue(ctx, [0, 10, 1, 1, 0, 0])
    assert halt.GetOutputPort("command").Eval(ctx).tolist() == [0.4, -0.2]
    halt.GetInputPort("status").FixValue(ctx, [1, 10, 1, 1, 0, 5])
    assert halt.GetOutputPort("command").Eval(ctx).tolist() == [0.0, 0.0]


# ----------------------------------------------------------------- the fleet monitor


def test_fleet_step_counts_distance_contacts_and_deadlocks():
    goals = np.array([[10.0, 0.0], [-10.0, 0.0]])
    mon = FleetMonitor(goals, 0.25, 0.8, deadlock_window_s=0.15, dt=0.05)
    x = mon.CreateDefaultContext().get_discrete_state_vector().get_value().copy()
    run = np.array([True, True])
    x = fleet_step(x, np.array([[0.0, 0.0], [0.6, 0.0]]), run, goals, np.array([0.5]), 0.8, 3)
    assert x[0] == pytest.approx(0.6) and x[1] == 1 and x[2] == 0  # below 0.8, not in contact
    x = fleet_step(x, np.array([[0.0, 0.0], [0.4, 0.0]]), run, goals, np.array([0.5]), 0.8, 3)  # progress
    assert x[2] == 1  # a contact (0.4 <= 0.5), counted at its first tick
    still = np.array([[0.0, 0.0], [0.45, 0.0]])
    x = fleet_step(x, still, run, goals, np.array([0.5]), 0.8, 3)  # tick 2
    x = fleet_step(x, still, run, goals, np.array([0.5]), 0.8, 3)  # tick 3
    assert x[2] == 1 and x[3] == 0  # the same contact; two ticks without progress
    x = fleet_step(x, still, run, goals, np.array([0.5]), 0.8, 3)  # tick 4: three
    assert x[3] == 1
    x = fleet_step(x, still, run, goals, np.array([0.5]), 0.8, 3)
    assert x[3] == 1  # the same deadlock
    x = fleet_step(x, np.array([[1.0, 0.0], [0.45, 0.0]]), run, goals, np.array([0.5]), 0.8, 3)
    assert x[4] == x[6] - 1 and x[5] == 0  # progress ends it
    assert x[1] == 7  # every tick had a pair below 0.8 m


def test_fleet_step_leaves_out_pairs_whose_episodes_are_over():
    goals = np.array([[10.0, 0.0], [-10.0, 0.0], [0.0, 10.0]])
    mon = FleetMonitor(goals, 0.25, 0.8, 5.0)
    x = mon.CreateDefaultContext().get_discrete_state_vector().get_value().copy()
    pos = np.array([[0.0, 0.0], [0.3, 0.0], [5.0, 5.0]])  # robots 0 and 1 touch, both over
    radii = np.full(3, 0.5)
    x = fleet_step(x, pos, np.array([False, False, True]), goals, radii, 0.8, 100)
    assert x[2] == 0 and x[1] == 0  # no contact, no time below: only robot 2 runs, far from both
    assert x[0] == pytest.approx(np.hypot(4.7, 5.0))
    x = fleet_step(x, pos, np.array([True, False, True]), goals, radii, 0.8, 100)
    assert x[2] == 1 and x[1] == 1 and x[0] == pytest.approx(0.3)


def test_fleet_monitor_reports_makespan_once_all_are_over():
    mon = FleetMonitor(np.zeros((2, 2)), 0.25, 0.8, 5.0)
    ctx = mon.CreateDefaultContext()
    mon.GetInputPort("poses").FixValue(ctx, np.zeros(6))
    mon.GetInputPort("statuses").FixValue(ctx, [1, 5, 0, 0, 0, 3.0, 0, 5, 0, 0, 0, 0])
    assert mon.GetOutputPort("fleet_status").Eval(ctx)[0] == 1
    assert np.isnan(mon.GetOutputPort("fleet_status").Eval(ctx)[5])
    mon.GetInputPort("statuses").FixValue(ctx, [1, 5, 0, 0, 0, 3.0, 2, 9, 0, 0, 3, 4.5])
    st = mon.GetOutputPort("fleet_status").Eval(ctx)
    assert st[0] == 0 and st[5] == 4.5


# ----------------------------------------------------------------- the separation guard


POSE = np.array([0.0, 0.0, 0.0])


def test_guard_lets_a_clear_command_through():
    far = np.array([[5.0, 3.0]])
    assert separation_speed(0.8, 0.1, POSE, far, np.zeros((1, 2)), 0.9) == 0.8
    assert separation_speed(0.8, 0.1, POSE, np.zeros((0, 2)), np.zeros((0, 2)), 0.9) == 0.8


def test_guard_stops_a_head_on_approach_and_allows_backing_away():
    other, vel = np.array([[1.2, 0.0]]), np.array([[-0.5, 0.0]])
    u = separation_speed(0.8, 0.0, POSE, other, vel, 0.9)
    assert u < 0.8
    d = approach_distances(POSE, u, 0.0, other, vel, np.arange(0, 1.01, 0.1))
    still = approach_distances(POSE, 0.0, 0.0, other, vel, np.arange(0, 1.01, 0.1))
    assert d[0] >= 0.9 or d[0] >= still[0] - 1e-6
    assert separation_speed(-0.2, 0.0, POSE, other, vel, 0.9) == -0.2  # reversing away


def test_guard_never_creeps_closer_to_a_near_robot():
    # The other robot is inside the band and its (noisy) track says it drives away: still,
    # moving toward where it is now is refused.
    other, vel = np.array([[0.85, 0.0]]), np.array([[0.6, 0.0]])
    assert separation_speed(0.5, 0.0, POSE, other, vel, 0.9) == 0.0
    # Driving past it sideways (away) is allowed.
    assert separation_speed(0.5, 0.0, np.array([0.0, 0.0, np.pi / 2]), other, np.zeros((1, 2)), 0.9) == 0.5


def test_guard_stops_on_nonfinite_input():
    assert separation_speed(float("nan"), 0.0, POSE, np.zeros((0, 2)), np.zeros((0, 2)), 0.9) == 0.0
    nan_pose = np.array([np.nan, 0, 0])
    assert separation_speed(0.5, 0.0, nan_pose, np.zeros((0, 2)), np.zeros((0, 2)), 0.9) == 0.0


def test_keep_right_turns_right_before_a_head_on_meeting():
    other, vel = np.array([[2.5, 0.0]]), np.array([[-0.6, 0.0]])
    u, w = keep_right(0.6, 0.0, POSE, other, vel, 0.9)
    assert w < 0.0 and u > 0.0
    u2, w2 = keep_right(0.6, 0.0, POSE, np.array([[2.5, 5.0]]), vel, 0.9)
    assert (u2, w2) == (0.6, 0.0)  # nobody in the way: unchanged


def test_scan_proxies_skip_the_map_and_pedestrians():
    cfg = load_scenario("cooperative")
    layout = generate_layout(cfg, 0)
    angles = np.array([0.0, np.pi / 2, np.pi])
    pose = np.array([7.5, 10.0, 0.0])  # the lab's free centre
    scan = np.array([1.0, 1.0, 7.5])  # a return ahead, one to the left, the west wall behind
    no_tracks = Tracks.empty()
    p = scan_proxies(scan, angles, pose, layout, 3.0, 0.25, no_tracks)
    np.testing.assert_allclose(p, [[8.75, 10.0], [7.5, 11.25]], atol=1e-12)  # centres 0.25 beyond
    ped = Tracks(np.array([1]), np.array([DYNAMIC]), np.array([kind_code("pedestrian")]),
                 np.array([[7.5, 11.1]]), np.zeros((1, 2)), np.zeros((1, 2)), np.full((1, 2), 0.25),
                 np.zeros((1, 6, 6)), np.ones(1), np.array([1]))
    np.testing.assert_allclose(scan_proxies(scan, angles, pose, layout, 3.0, 0.25, ped), [[8.75, 10.0]])


def _guard_ctx(pose=(7.5, 10.0, 0.0), status: float = 0.0):
    """A guard at ``pose`` in the cooperative lab (seed 0) with a noise-free scan of its
    static map, commanded 0.6 m/s straight at a tracked robot 2.5 m ahead driving at it."""
    from orr_drake.systems.lidar import Lidar

    cfg = load_scenario("cooperative", {"sensors.lidar.sigma": 0.0})
    layout = generate_layout(cfg, 0)
    guard = SeparationGuard(layout, 0.8, 0.1, 1.0)
    ctx = guard.CreateDefaultContext()
    guard.GetInputPort("command").FixValue(ctx, [0.6, 0.0])
    guard.GetInputPort("pose_estimate").FixValue(ctx, list(pose))
    ahead = np.array(pose[:2]) + 2.5 * np.array([np.cos(pose[2]), np.sin(pose[2])])
    tracks = Tracks(np.array([3]), np.array([DYNAMIC]), np.array([ROBOT]), ahead[None, :],
                    -0.6 * np.array([[np.cos(pose[2]), np.sin(pose[2])]]), np.zeros((1, 2)),
                    np.full((1, 2), 0.25), np.zeros((1, 6, 6)), np.ones(1), np.array([9]))
    guard.GetInputPort("tracks").FixValue(ctx, AbstractValue.Make(tracks))
    lidar = Lidar(cfg.sensors.lidar, layout.size, layout.boxes, layout.circles, 0.05, 0)
    lctx = lidar.CreateDefaultContext()
    lidar.GetInputPort("pose").FixValue(lctx, list(pose))
    lidar.GetInputPort("objects").FixValue(lctx, AbstractValue.Make(ObjectSet.empty()))
    guard.GetInputPort("scan").FixValue(ctx, lidar.GetOutputPort("scan").Eval(lctx))
    guard.GetInputPort("status").FixValue(ctx, [status, 0, 0, 0, 0, 0])
    return guard, ctx


def test_guard_turns_right_for_an_oncoming_robot_unless_the_scan_forbids_it():
    guard, ctx = _guard_ctx()
    v, w = guard.GetOutputPort("command").Eval(ctx)
    assert w < 0.0 and v > 0.0  # keep right, in the open middle of the lab
    # Along the south-west table's north edge, 5 cm from it:
    # turning right would drive into the table, which the scan shows; straight on is clear.
    guard, ctx = _guard_ctx(pose=(3.4, 7.70, 0.0))
    v, w = guard.GetOutputPort("command").Eval(ctx)
    assert w == 0.0 and v == pytest.approx(0.6)


def test_guard_stops_counting_once_the_episode_is_over():
    guard, ctx = _guard_ctx()
    assert guard.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value()[0] == 1.0
    guard, ctx = _guard_ctx(status=1.0)
    assert guard.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value()[0] == 0.0


def test_guard_refuses_a_horizon_below_its_step():
    with pytest.raises(ValueError, match="horizon"):
        SeparationGuard(generate_layout(load_scenario("cooperative"), 0), horizon=0.05)
    with pytest.raises(Exception, match="fleet.guard_horizon_s"):
        load_scenario("cooperative", {"fleet.guard_horizon_s": 0.05})


def test_separation_guard_system_cuts_and_counts():
    cfg = load_scenario("cooperative")
    layout = generate_layout(cfg, 0)
    guard = SeparationGuard(layout, 0.8, 0.1, 1.0)
    ctx = guard.CreateDefaultContext()
    guard.GetInputPort("command").FixValue(ctx, [0.8, 0.0])
    guard.GetInputPort("pose_estimate").FixValue(ctx, [7.5, 10.0, 0.0])
    tracks = Tracks(np.array([3]), np.array([DYNAMIC]), np.array([ROBOT]), np.array([[8.4, 10.0]]),
                    np.array([[-0.5, 0.0]]), np.zeros((1, 2)), np.full((1, 2), 0.25), np.zeros((1, 6, 6)),
                    np.ones(1), np.array([9]))
    guard.GetInputPort("tracks").FixValue(ctx, AbstractValue.Make(tracks))
    guard.GetInputPort("scan").FixValue(ctx, np.full(cfg.sensors.lidar.beams, np.inf))
    guard.GetInputPort("status").FixValue(ctx, np.zeros(6))
    out = guard.GetOutputPort("command").Eval(ctx)
    assert out[0] == 0.0
    state = guard.EvalUniquePeriodicDiscreteUpdate(ctx)
    assert state.get_vector(0).get_value()[0] == 1.0


# ----------------------------------------------------------------- the whole fleet


def _short(seed: int, methods="classical", limit: float = 6.0):
    cfg = _cfg(**{"task.time_limit_s": limit})
    return simulate_fleet(build_fleet_diagram(cfg, methods, seed=seed))


def test_four_robot_episode_is_bit_identical_between_runs():
    a, b = _short(5), _short(5)
    assert len(a.robots) == 4
    for ra, rb in zip(a.robots, b.robots, strict=True):
        assert np.array_equal(ra.trajectory, rb.trajectory)
        assert ra.trajectory_hash == rb.trajectory_hash
    def same(d):
        return {k: v for k, v in d.items() if k not in ("wall_s", "robots")}
    assert same(a.to_json_dict()) == same(b.to_json_dict())
    for ra, rb in zip(a.robots, b.robots, strict=True):
        assert same(ra.to_json_dict()) == same(rb.to_json_dict())
    other = _short(6)
    assert other.robots[0].trajectory_hash != a.robots[0].trajectory_hash


def test_fleet_metrics_agree_with_the_trajectories():
    r = _short(3, limit=40.0)
    trajs = [robot.trajectory for robot in r.robots]
    n = min(len(t) for t in trajs)
    d = min(pair_distances(np.array([t[k, :2] for t in trajs])).min() for k in range(n))
    assert r.min_robot_distance <= d + 1e-12
    assert r.total_path_length == pytest.approx(sum(robot.path_length for robot in r.robots))
    assert r.all_success == all(robot.success for robot in r.robots)
    if r.all_success:
        assert r.makespan == max(robot.nav_time for robot in r.robots)
    # Every robot starts facing its goal from its own start.
    starts = build_fleet_diagram(_cfg(), "classical", seed=3).tasks.starts
    for robot, start in zip(r.robots, starts, strict=True):
        np.testing.assert_allclose(robot.trajectory[0, :2], start[:2], atol=0.1)


def test_mixed_methods_and_wrong_lengths():
    r = _short(2, ["classical", "orca", "goal_seeker", "classical"], limit=1.0)
    assert [x.method for x in r.robots] == ["classical", "orca", "goal_seeker", "classical"]
    with pytest.raises(Exception, match="fleet.size is 4"):
        build_fleet_diagram(_cfg(), ["classical", "orca"], seed=0)


def test_cli_runs_a_fleet_and_writes_its_json(tmp_path, capsys):
    out = tmp_path / "fleet.json"
    code = main(["run", "cooperative", "--robots", "4", "--seed", "1", "--set", "task.time_limit_s=2",
                 "--json", str(out)])
    assert code == 0
    d = json.loads(out.read_text())
    assert len(d["robots"]) == 4 and d["methods"] == ["classical"] * 4
    assert {"all_success", "makespan", "min_robot_distance", "time_below_separation", "robot_collisions",
            "deadlocks", "total_path_length", "separation_cuts"} <= set(d)
    printed = capsys.readouterr().out
    assert printed.count("robot ") >= 4 and "4 robots" in printed


def test_meshcat_draws_every_robot_in_its_own_place(tmp_path):
    from pydrake.geometry import Meshcat, MeshcatParams

    from orr_drake.runner import write_fleet_html_replay
    from orr_drake.systems.visualizer import FLEET_ROOT, ROOT

    meshcat = Meshcat(MeshcatParams(host="localhost"))
    fleet = build_fleet_diagram(_cfg(**{"task.time_limit_s": 1.0}), "classical", seed=0, meshcat=meshcat)
    result = simulate_fleet(fleet)
    for i, robot in enumerate(result.robots):
        root = ROOT if i == 0 else f"{FLEET_ROOT}/robot_{i}"
        assert meshcat.HasPath(f"{root}/robot/body") and meshcat.HasPath(f"{root}/goal")
        assert meshcat.HasPath(f"{root}/trail/crumb_0")
        fleet.diagram.GetSubsystemByName(f"visualizer_{i}").finish(robot.trajectory)
        assert meshcat.HasPath(f"{root}/path")
    assert meshcat.HasPath(f"{ROOT}/floor") and not meshcat.HasPath(f"{FLEET_ROOT}/robot_1/floor")
    html = tmp_path / "fleet.html"
    r = write_fleet_html_replay(_cfg(**{"task.time_limit_s": 1.0}), "classical", 0, html)
    assert html.stat().st_size > 100_000 and len(r.robots) == 4


def test_evaluation_rows_and_report_of_a_fleet(tmp_path):
    from orr_drake.evaluation.harness import COLUMNS, MethodSpec, read_episodes, rows_to_csv, run_one
    from orr_drake.evaluation.report import render_markdown, summarize

    over = {"fleet.size": 2, "task.time_limit_s": 3.0}
    rows = [run_one("cooperative", MethodSpec(m, m), 0, 4, over) for m in ("classical", "goal_seeker")]
    for row in rows:
        assert set(COLUMNS) <= set(row) and row["robots"] == 2
        assert len(row["robot_outcomes"].split("|")) == 2
        assert row["robots_success"] <= 2 and row["success"] == int(row["robots_success"] == 2)
    (tmp_path / "episodes.csv").write_text(rows_to_csv(rows))
    back = read_episodes(tmp_path / "episodes.csv")
    assert back[0]["robot_outcomes"] == rows[0]["robot_outcomes"]
    text = render_markdown(summarize(back), {})
    assert "## Fleets" in text and "| cooperative | classical |" in text
    single = run_one("office", MethodSpec("goal_seeker", "goal_seeker"), 0, 0, {"task.time_limit_s": 1.0})
    assert single["robots"] == 1 and single["min_robot_distance"] == "" and single["robot_outcomes"] == ""
