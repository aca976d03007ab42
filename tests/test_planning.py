"""Global planner, pure pursuit, PID tracker, arbiter and the classical method."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from orr_drake.config import RobotConfig, builtin_scenario_names, load_scenario
from orr_drake.controllers.arbiter import Arbiter
from orr_drake.controllers.global_planner import GlobalPlanner, plan_global_path
from orr_drake.controllers.path_follower import pure_pursuit
from orr_drake.controllers.pid import PidTracker, friction_adapted_kp
from orr_drake.objects import RelationGraphState
from orr_drake.plants.layout import generate_layout
from orr_drake.plants.robot import DifferentialDriveRobot


@pytest.fixture(scope="module")
def layouts():
    return {(n, s): generate_layout(load_scenario(n), s) for n in builtin_scenario_names() for s in range(10)}


def test_global_path_collision_free_everywhere(layouts):
    for (name, seed), layout in layouts.items():
        path = plan_global_path(layout, seed)
        r = layout.scenario.robot.radius
        assert np.allclose(path[0], layout.start[:2]) and np.allclose(path[-1], layout.goal), (name, seed)
        for a, b in zip(path[:-1], path[1:], strict=True):
            assert layout.line_clear(a, b, r), (name, seed)


def test_global_path_deterministic_per_seed(layouts):
    layout = layouts[("outdoor_semistructured", 1)]
    first = plan_global_path(layout, 3)
    plan_global_path(layouts[("campus", 2)], 7)  # whatever ran in between
    plan_global_path(layout, 4)
    again = plan_global_path(layout, 3)
    assert np.array_equal(first, again)


def test_global_planner_system(layouts):
    layout = layouts[("office", 0)]
    sys = GlobalPlanner(layout)
    path = sys.GetOutputPort("waypoints").Eval(sys.CreateDefaultContext())
    assert path.shape[1] == 2 and np.array_equal(path, plan_global_path(layout, layout.seed))


def test_pure_pursuit_straight_turn_and_stop():
    path = np.array([[0.0, 0.0], [10.0, 0.0]])
    v, w = pure_pursuit(np.array([0.0, 0.0, 0.0]), path, 0.8, 0.8)
    assert v == pytest.approx(0.8) and w == pytest.approx(0.0)
    v, w = pure_pursuit(np.array([5.0, 0.5, 0.0]), path, 0.8, 0.8)  # left of the path: turn right
    assert 0 < v < 0.8 and w < 0
    v, w = pure_pursuit(np.array([5.0, 0.0, np.pi]), path, 0.8, 0.8)  # facing away: turn on the spot
    assert v == 0.0 and abs(w) > 0
    v_near, _ = pure_pursuit(np.array([9.5, 0.0, 0.0]), path, 0.8, 0.8)
    assert 0 < v_near < 0.8  # slows near the end
    assert pure_pursuit(np.array([10.0, 0.0, 0.0]), path, 0.8, 0.8) == (0.0, 0.0)
    assert pure_pursuit(np.array([1.0, 1.0, 0.0]), np.zeros((0, 2)), 0.8, 0.8) == (0.0, 0.0)


def test_kp_friction_mapping():
    assert friction_adapted_kp(0.28) == pytest.approx(1.2)
    assert friction_adapted_kp(0.45) == pytest.approx(1.8)
    assert friction_adapted_kp(0.1) == pytest.approx(1.2) and friction_adapted_kp(0.9) == pytest.approx(1.8)
    assert 1.2 < friction_adapted_kp(0.36) < 1.8


def _step_response(mu: float, ref: list[float]) -> tuple[np.ndarray, np.ndarray]:
    cfg = RobotConfig()
    b = DiagramBuilder()
    src = b.AddSystem(ConstantVectorSource(np.array(ref)))
    pid = b.AddSystem(PidTracker(cfg, mu, 0.05))
    robot = b.AddSystem(DifferentialDriveRobot(cfg, mu, np.zeros(3), 0.05, 0))
    b.Connect(src.get_output_port(), pid.GetInputPort("velocity_reference"))
    b.Connect(robot.GetOutputPort("velocity"), pid.GetInputPort("velocity_estimate"))
    b.Connect(pid.GetOutputPort("command"), robot.GetInputPort("command"))
    log = LogVectorOutput(robot.GetOutputPort("velocity"), b, 0.05)
    sim = Simulator(b.Build())
    sim.AdvanceTo(4.0)
    data = log.FindLog(sim.get_context())
    return data.sample_times(), data.data()


@pytest.mark.parametrize("mu", [0.3, 0.45])
@pytest.mark.parametrize("channel,ref", [(0, [0.8, 0.0]), (1, [0.0, 1.0])])
def test_pid_step_response(mu, channel, ref):
    t, y = _step_response(mu, ref)
    r, yy = ref[channel], y[channel]
    assert (yy.max() - r) / r <= 0.10  # overshoot
    outside = np.flatnonzero(np.abs(yy - r) > 0.02 * r)
    settle = t[outside[-1] + 1]
    assert settle <= 1.5
    assert abs(yy[-1] - r) < 0.02 * r


def _graph(conf: float) -> RelationGraphState:
    z = np.zeros(0)
    return RelationGraphState(z, z, z, z, z, z, z, z, conf, 0.0, 0.0, 0.0)


def test_arbiter_switching_and_counting():
    arb = Arbiter(tau_c=0.2, v_limits=(-0.3, 1.0), w_limits=(-1.5, 1.5))
    ctx = arb.CreateDefaultContext()
    arb.GetInputPort("fallback_command").FixValue(ctx, [0.1, 0.0])
    cmd, stats = arb.GetOutputPort("command"), arb.GetOutputPort("arbiter_stats")
    # No policy connected: fallback; the first tick sets the mode without counting.
    assert np.allclose(cmd.Eval(ctx), [0.1, 0.0]) and np.allclose(stats.Eval(ctx), [1, 0])
    arb.GetInputPort("policy_command").FixValue(ctx, [0.5, 0.2])
    graph = arb.GetInputPort("graph")
    step = [(0.5, [0.5, 0.2], 0), (0.1, [0.1, 0.0], 1), (0.1, [0.1, 0.0], 1), (0.9, [0.5, 0.2], 1),
            (0.15, [0.1, 0.0], 2)]
    for k, (conf, expected, switches) in enumerate([(0.9, [0.1, 0.0], 0)] + step):
        graph.FixValue(ctx, _graph(conf))
        if k == 0:
            arb.GetInputPort("policy_command").FixValue(ctx, [np.nan, 0.0])  # NaN: fallback
        else:
            arb.GetInputPort("policy_command").FixValue(ctx, [0.5, 0.2])
        assert np.allclose(cmd.Eval(ctx), expected), k
        assert stats.Eval(ctx)[1] == switches, k
        ctx.SetDiscreteState(arb.EvalUniquePeriodicDiscreteUpdate(ctx))
    graph.FixValue(ctx, _graph(0.9))
    arb.GetInputPort("policy_command").FixValue(ctx, [3.0, 0.0])  # out of range
    assert np.allclose(cmd.Eval(ctx), [0.1, 0.0])
    arb.GetInputPort("policy_command").FixValue(ctx, [0.5, 0.2])
    arb.GetInputPort("policy_available").FixValue(ctx, [0.0])
    assert np.allclose(cmd.Eval(ctx), [0.1, 0.0])


def test_classical_episode_runs():
    from orr_drake.runner import run_episode

    r = run_episode(load_scenario("corridor", {"task.time_limit_s": 20}), method="classical", seed=0)
    assert r.steps > 0 and r.path_length > 1.0


def test_episode_json_reports_arbiter_switches():
    """A method with an Arbiter reports its switch count; others report None."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from orr_drake.controllers.arbiter import Arbiter
    from orr_drake.controllers.goal_seeker import GoalSeeker
    from orr_drake.methods.registry import register_method
    from orr_drake.runner import run_episode

    def make(layout):
        b = DiagramBuilder()
        policy = b.AddSystem(ConstantVectorSource([0.3, 0.0]))  # a valid "policy" command
        seeker = b.AddSystem(GoalSeeker(layout.goal))
        arbiter = b.AddNamedSystem("arbiter", Arbiter())
        b.Connect(policy.get_output_port(), arbiter.GetInputPort("policy_command"))
        b.Connect(seeker.GetOutputPort("command"), arbiter.GetInputPort("fallback_command"))
        b.ExportInput(seeker.GetInputPort("pose_estimate"), "pose_estimate")
        b.ExportInput(arbiter.GetInputPort("graph"), "graph")
        b.ExportOutput(arbiter.GetOutputPort("command"), "command")
        return b.Build()

    register_method("test_arbitrated", make, "test only")
    cfg = load_scenario("corridor", {"task.time_limit_s": 4.0})
    with_arbiter = run_episode(cfg, method="test_arbitrated", seed=0)
    assert isinstance(with_arbiter.fallback_switches, int) and with_arbiter.fallback_switches >= 0
    assert "fallback_switches" in with_arbiter.to_json_dict()
    assert run_episode(cfg, method="goal_seeker", seed=0).fallback_switches is None


def test_points_at_is_point_at_bit_for_bit():
    from orr_drake.geometry import point_at, points_at, project_on_path

    rng = np.random.default_rng(0)
    for t in range(300):
        n = int(rng.integers(2, 12))
        path = rng.uniform(-5, 5, (n, 2))
        if t % 3 == 0:
            path[rng.integers(0, n)] = path[0]  # zero-length segments
        _, cum = project_on_path(np.zeros(2), path)
        ss = np.concatenate([[0.0, cum[-1], cum[1], -0.5, cum[-1] + 0.5], rng.uniform(0, cum[-1], 20)])
        expected = np.array([point_at(path, cum, x) for x in ss])
        np.testing.assert_array_equal(points_at(path, cum, ss), expected)


def test_grid_motion_kernel_is_ompls_discrete_motion_validator(layouts):
    """``grid_motion_free_nb`` gives the answer of OMPL's own ``DiscreteMotionValidator`` over
    the same grid check, motion for motion, including motions that graze a blocked cell."""
    ob = pytest.importorskip("ompl.base")
    from orr_drake._kernels import grid_motion_free_nb
    from orr_drake.geometry import occupancy_grid

    layout = layouts[("indoor_dynamic", 3)]
    res, lo = 0.05, 0.3
    free = ~occupancy_grid(layout.size, layout.boxes, layout.circles, 0.3 + res * np.sqrt(0.5), res)
    rows, inv, (nx, ny) = free.tolist(), 1.0 / res, free.shape
    space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    for k in range(2):
        bounds.setLow(k, lo)
        bounds.setHigh(k, layout.size[k] - lo)
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)

    def valid(s) -> bool:  # the planner's own check
        i, j = int(s[0] * inv), int(s[1] * inv)
        return 0 <= i < nx and 0 <= j < ny and rows[i][j]

    si.setStateValidityChecker(valid)
    si.setStateValidityCheckingResolution(res / max(layout.size))
    si.setup()
    longest = space.getLongestValidSegmentLength()
    rng = np.random.default_rng(0)
    s1, s2 = space.allocState(), space.allocState()
    answers = {True: 0, False: 0}
    for _ in range(3000):
        a = rng.uniform(lo, np.asarray(layout.size) - lo)
        while not free[int(a[0] * inv), int(a[1] * inv)]:
            a = rng.uniform(lo, np.asarray(layout.size) - lo)
        b = np.clip(a + rng.normal(0.0, 1.0, 2), lo, np.asarray(layout.size) - lo)
        s1[0], s1[1], s2[0], s2[1] = float(a[0]), float(a[1]), float(b[0]), float(b[1])
        expected = si.checkMotion(s1, s2)
        assert grid_motion_free_nb(free, inv, a[0], a[1], b[0], b[1], longest) == expected, (a, b)
        answers[expected] += 1
    assert min(answers.values()) > 300  # both answers well exercised


@pytest.mark.parametrize("name,seeds", [("indoor_dynamic", (0, 1, 2, 9)), ("office", (0, 1, 2)),
                                        ("outdoor_semistructured", (0, 4))])
def test_fast_ompl_plans_the_same_paths(layouts, name, seeds):
    """RRT* and the simplifier with the compiled motion validator return OMPL's default
    validator's paths exactly (every answer is the same, so every random draw is too), and
    the reachability fill skips only searches that find nothing (most indoor layouts)."""
    pytest.importorskip("ompl")
    from orr_drake.controllers.global_planner import DEFAULT_MARGIN, _ompl_path

    planned = 0
    for seed in seeds:
        layout = layouts[(name, seed)]
        clear = layout.scenario.robot.radius + DEFAULT_MARGIN
        start, goal = np.asarray(layout.start[:2], float), np.asarray(layout.goal, float)
        paths = [_ompl_path(layout, start, goal, clear, seed, 1.2, 4000, 300, 0.05, "rrtstar",
                            fast=f) for f in (False, True)]
        if paths[0] is None:
            assert paths[1] is None, (name, seed)
            continue
        planned += 1
        assert np.array_equal(paths[0], paths[1]), (name, seed)
    assert planned >= (1 if name == "indoor_dynamic" else 2)


@pytest.mark.parametrize("thickness,reach,expected", [(1, 1, False), (1, 2, True), (2, 2, False),
                                                      (2, 3, True), (0, 1, True)])
def test_grid_reachable_steps_over_walls_thinner_than_its_reach(thickness, reach, expected):
    from orr_drake._kernels import grid_reachable_nb

    free = np.ones((12, 9), dtype=bool)
    free[5:5 + thickness, :] = False  # a wall across the grid, ``thickness`` cells thick
    assert grid_reachable_nb(free, 1, 4, 10, 4, reach) == expected
    assert grid_reachable_nb(free, 1, 4, 1, 8, 1)  # same side: always
    free[10, 4] = False
    assert not grid_reachable_nb(free, 1, 4, 10, 4, 5)  # a blocked goal cell: never


def test_fast_ompl_plans_the_same_bitstar_paths(layouts):
    pytest.importorskip("ompl")
    from orr_drake.controllers.global_planner import DEFAULT_MARGIN, _ompl_path

    for name, seed in [("office", 0), ("outdoor_semistructured", 1)]:
        layout = layouts[(name, seed)]
        clear = layout.scenario.robot.radius + DEFAULT_MARGIN
        start, goal = np.asarray(layout.start[:2], float), np.asarray(layout.goal, float)
        paths = [_ompl_path(layout, start, goal, clear, seed, 1.2, 1500, 100, 0.05, "bitstar", fast=f)
                 for f in (False, True)]
        assert paths[0] is not None and np.array_equal(paths[0], paths[1]), (name, seed)
