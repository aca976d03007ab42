"""DifferentialDriveRobot: exact arcs, friction- and motor-limited acceleration, wheel slip,
saturation, broken commands and odometry noise."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orr_drake.config import RobotConfig
from orr_drake.plants.robot import (
    DRIVE_LOAD_FRACTION,
    GRAVITY,
    THETA,
    V_WHEEL,
    W_WHEEL,
    DifferentialDriveRobot,
    V,
    W,
    integrate_arc,
    step_robot,
    traction_limit,
    wrap_angle,
)

DT = 0.05
CFG = RobotConfig(odometry_sigma=0.0)
FAST = settings(max_examples=80, deadline=None)


def make_robot(friction=0.6, pose=(1.0, 2.0, 0.3), state=None, cfg=CFG, seed=0):
    """A robot and its context, optionally with the full 7-state set."""
    robot = DifferentialDriveRobot(cfg, friction, np.array(pose, dtype=float), DT, seed)
    ctx = robot.CreateDefaultContext()
    if state is not None:
        ctx.SetDiscreteState(np.asarray(state, dtype=float))
    return robot, ctx


def run(robot, ctx, command, steps):
    """Step the plant ``steps`` times under a fixed command; returns the states after each."""
    robot.GetInputPort("command").FixValue(ctx, np.asarray(command, dtype=float))
    out = []
    for _ in range(steps):
        ds = robot.EvalUniquePeriodicDiscreteUpdate(ctx)
        ctx.SetDiscreteState(ds)
        ctx.SetTime(ctx.get_time() + DT)
        out.append(ctx.get_discrete_state_vector().CopyToVector())
    return np.array(out)


def circle_pose(x0, y0, th0, v, w, t):
    if w == 0.0:
        return np.array([x0 + v * t * np.cos(th0), y0 + v * t * np.sin(th0), float(wrap_angle(th0))])
    return np.array([
        x0 + v / w * (np.sin(th0 + w * t) - np.sin(th0)),
        y0 - v / w * (np.cos(th0 + w * t) - np.cos(th0)),
        float(wrap_angle(th0 + w * t)),
    ])


def angle_diff(a, b):
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b)))


# ---------------------------------------------------------------- kinematics


@pytest.mark.parametrize("v, w", [(0.8, 0.5), (1.0, -1.5), (-0.3, 1.0), (0.5, 0.0), (0.0, 1.2)])
def test_steady_state_pose_follows_the_exact_circle(v, w):
    x0, y0, th0 = 1.0, 2.0, 0.3
    robot, ctx = make_robot(state=[x0, y0, th0, v, w, v, w])
    n = 60
    states = run(robot, ctx, [v, w], n)
    for k in (0, 9, n - 1):
        expect = circle_pose(x0, y0, th0, v, w, (k + 1) * DT)
        np.testing.assert_allclose(states[k, :2], expect[:2], atol=1e-9)
        assert angle_diff(states[k, THETA], expect[2]) < 1e-9
    # Velocities stay exactly at the command: nothing accelerates.
    np.testing.assert_allclose(states[:, [V, W, V_WHEEL, W_WHEEL]], np.tile([v, w, v, w], (n, 1)))
    np.testing.assert_allclose(robot.GetOutputPort("pose").Eval(ctx), states[-1, :3])
    np.testing.assert_allclose(robot.GetOutputPort("velocity").Eval(ctx), [v, w])
    np.testing.assert_allclose(robot.GetOutputPort("state").Eval(ctx), states[-1])


def test_straight_line_when_w_is_zero():
    robot, ctx = make_robot(state=[0.0, 0.0, np.pi / 6, 1.0, 0.0, 1.0, 0.0])
    states = run(robot, ctx, [1.0, 0.0], 20)
    t = 20 * DT
    np.testing.assert_allclose(states[-1, :3], [t * np.cos(np.pi / 6), t * np.sin(np.pi / 6), np.pi / 6],
                               atol=1e-12)


@FAST
@given(
    v=st.floats(-2.0, 2.0),
    # Yaw rates near 0 lose digits in (v / w)(sin - sin); see the tiny-rate test below.
    w=st.one_of(st.just(0.0), st.floats(0.01, 3.0), st.floats(-3.0, -0.01)),
    th0=st.floats(-10.0, 10.0),
    n=st.integers(1, 40),
)
def test_composed_arcs_equal_one_arc(v, w, th0, n):
    pose = np.array([0.5, -0.5, th0])
    for _ in range(n):
        pose = integrate_arc(pose, v, w, DT)
        assert -np.pi <= pose[2] < np.pi
    expect = circle_pose(0.5, -0.5, th0, v, w, n * DT)
    np.testing.assert_allclose(pose[:2], expect[:2], atol=1e-9)
    assert angle_diff(pose[2], expect[2]) < 1e-8


def test_tiny_yaw_rate_is_continuous_with_the_arc():
    pose = np.array([0.0, 0.0, 0.2])
    for w in (1e-12, 1e-9 / DT * 0.999, 1e-9 / DT * 1.001, 1e-6):
        p = integrate_arc(pose, 1.0, w, DT)
        # The circle written as a chord, 2 v/w sin(w t / 2), is well conditioned for tiny w.
        chord = 1.0 * DT * np.sinc(w * DT / (2 * np.pi))
        mid = 0.2 + w * DT / 2
        # (v / w)(sin - sin) loses digits as w -> 0: a few nm per step just above the switch.
        np.testing.assert_allclose(p, [chord * np.cos(mid), chord * np.sin(mid), 0.2 + w * DT], atol=2e-8)


def test_heading_wraps_into_minus_pi_to_pi():
    robot, ctx = make_robot(pose=(5.0, 5.0, 3.0), state=[5.0, 5.0, 3.0, 0.2, 1.5, 0.2, 1.5])
    states = run(robot, ctx, [0.2, 1.5], 200)  # 15 rad of turning
    assert np.all(states[:, THETA] >= -np.pi) and np.all(states[:, THETA] < np.pi)
    assert np.any(np.diff(states[:, THETA]) < -np.pi)  # it did wrap


@given(a=st.floats(-1e4, 1e4))
@settings(max_examples=200, deadline=None)
def test_wrap_angle_range_and_equivalence(a):
    w = float(wrap_angle(a))
    assert -np.pi <= w < np.pi
    assert np.isclose(np.cos(w), np.cos(a), atol=1e-9) and np.isclose(np.sin(w), np.sin(a), atol=1e-9)


def test_wrap_angle_edges():
    assert float(wrap_angle(np.pi)) == -np.pi
    assert float(wrap_angle(-np.pi)) == -np.pi
    # Just below -pi the float modulo rounds up to 2 pi; the result must still be < pi.
    assert float(wrap_angle(np.nextafter(-np.pi, -np.inf))) < np.pi
    np.testing.assert_allclose(wrap_angle(np.array([0.0, 2 * np.pi + 0.5, -0.5])), [0.0, 0.5, -0.5])


# ---------------------------------------------------------------- friction and motors


def test_traction_limit():
    a, alpha = traction_limit(0.5, 0.4)
    assert a == pytest.approx(0.5 * DRIVE_LOAD_FRACTION * GRAVITY)
    assert alpha == pytest.approx(2 * a / 0.4)


def test_low_friction_limits_acceleration_and_wheels_slip():
    mu = 0.3
    cap = mu * DRIVE_LOAD_FRACTION * GRAVITY
    assert cap < CFG.a_motor
    robot, ctx = make_robot(friction=mu)
    states = run(robot, ctx, [1.0, 0.0], 10)
    v = np.concatenate([[0.0], states[:, V]])
    np.testing.assert_allclose(np.diff(v), cap * DT, rtol=1e-12)
    # The wheels follow the motor limit and run ahead of the body: slip.
    np.testing.assert_allclose(states[:, V_WHEEL], CFG.a_motor * DT * np.arange(1, 11), rtol=1e-12)
    assert np.all(states[:, V_WHEEL] > states[:, V])
    odo = robot.GetOutputPort("odometry").Eval(ctx)
    assert odo[0] == pytest.approx(states[-1, V_WHEEL])
    assert odo[0] > robot.GetOutputPort("velocity").Eval(ctx)[0]
    # Once the wheels stop accelerating the body catches up with them.
    later = run(robot, ctx, [1.0, 0.0], 20)
    assert later[-1, V] == pytest.approx(1.0)
    assert later[-1, V_WHEEL] == pytest.approx(1.0)


def test_high_friction_motor_limit_binds_and_no_slip():
    mu = 1.0
    assert mu * DRIVE_LOAD_FRACTION * GRAVITY > CFG.a_motor
    robot, ctx = make_robot(friction=mu)
    states = run(robot, ctx, [1.0, 0.0], 8)
    np.testing.assert_allclose(states[:, V], CFG.a_motor * DT * np.arange(1, 9), rtol=1e-12)
    np.testing.assert_allclose(states[:, V_WHEEL], states[:, V])


def test_angular_acceleration_limits():
    # High friction: the motor's alpha limit binds.
    robot, ctx = make_robot(friction=2.0)
    states = run(robot, ctx, [0.0, 1.5], 3)
    np.testing.assert_allclose(states[:, W], CFG.alpha_motor * DT * np.arange(1, 4), rtol=1e-12)
    # Low friction: traction binds at 2 cap / b.
    mu = 0.1
    _, alpha_cap = traction_limit(mu, CFG.track_width)
    assert alpha_cap < CFG.alpha_motor
    robot, ctx = make_robot(friction=mu)
    states = run(robot, ctx, [0.0, 1.5], 3)
    np.testing.assert_allclose(states[:, W], alpha_cap * DT * np.arange(1, 4), rtol=1e-12)
    assert np.all(states[:, W_WHEEL] > states[:, W])


def test_combined_demand_is_capped():
    mu = 0.3
    cap = mu * DRIVE_LOAD_FRACTION * GRAVITY
    robot, ctx = make_robot(friction=mu)
    states = run(robot, ctx, [1.0, 1.5], 6)
    prev = np.zeros(7)
    for s in states:
        a = (s[V] - prev[V]) / DT
        alpha = (s[W] - prev[W]) / DT
        assert abs(a) + abs(alpha) * CFG.track_width / 2 == pytest.approx(cap, rel=1e-9)
        prev = s
    # The first step scales the wheel demand (a = 2, alpha = 4) uniformly.
    assert states[0, V] / states[0, W] == pytest.approx(0.5)


@FAST
@given(
    v=st.floats(-0.3, 1.0), w=st.floats(-1.5, 1.5), dv=st.floats(-0.5, 0.5), dw=st.floats(-1.0, 1.0),
    cmd_v=st.floats(-3.0, 3.0), cmd_w=st.floats(-5.0, 5.0), mu=st.floats(0.05, 1.5),
)
def test_step_respects_every_limit(v, w, dv, dw, cmd_v, cmd_w, mu):
    vw = float(np.clip(v + dv, CFG.v_min, CFG.v_max))
    ww = float(np.clip(w + dw, -CFG.w_max, CFG.w_max))
    x = np.array([0.0, 0.0, 0.0, v, w, vw, ww])
    y = step_robot(x, np.array([cmd_v, cmd_w]), CFG, mu, DT)
    cap = mu * DRIVE_LOAD_FRACTION * GRAVITY
    a, alpha = (y[V] - v) / DT, (y[W] - w) / DT
    assert abs(a) + abs(alpha) * CFG.track_width / 2 <= cap * (1 + 1e-9) + 1e-9
    assert abs(y[V_WHEEL] - vw) <= CFG.a_motor * DT + 1e-12
    assert abs(y[W_WHEEL] - ww) <= CFG.alpha_motor * DT + 1e-12
    assert CFG.v_min - 1e-12 <= y[V] <= CFG.v_max + 1e-12
    assert abs(y[W]) <= CFG.w_max + 1e-12
    assert CFG.v_min - 1e-12 <= y[V_WHEEL] <= CFG.v_max + 1e-12
    assert abs(y[W_WHEEL]) <= CFG.w_max + 1e-12


@pytest.mark.parametrize("cmd, expect", [([5.0, 10.0], [1.0, 1.5]), ([-5.0, -10.0], [-0.3, -1.5])])
def test_speed_and_yaw_rate_saturate(cmd, expect):
    robot, ctx = make_robot(friction=1.0)
    states = run(robot, ctx, cmd, 60)
    np.testing.assert_allclose(states[-1, [V, W, V_WHEEL, W_WHEEL]], expect * 2, atol=1e-12)
    assert np.all(states[:, V] <= CFG.v_max + 1e-12) and np.all(states[:, V] >= CFG.v_min - 1e-12)
    assert np.all(np.abs(states[:, W]) <= CFG.w_max + 1e-12)


@pytest.mark.parametrize("cmd", [[np.nan, 0.5], [0.5, np.nan], [np.inf, -np.inf]])
def test_broken_command_stops_the_robot(cmd):
    robot, ctx = make_robot(friction=0.8, state=[1.0, 2.0, 0.3, 1.0, 1.0, 1.0, 1.0])
    states = run(robot, ctx, cmd, 30)
    assert np.all(np.isfinite(states))
    np.testing.assert_allclose(states[-1, 3:], 0.0, atol=1e-12)
    # It slowed down monotonically rather than jumping.
    assert np.all(np.diff(states[:, V]) <= 1e-12)


# ---------------------------------------------------------------- odometry noise


def test_odometry_noise_is_deterministic_per_seed_and_tick():
    cfg = RobotConfig(odometry_sigma=0.05)
    state = [0.0, 0.0, 0.0, 0.8, 0.5, 0.8, 0.5]

    def odometry(seed, t):
        robot, ctx = make_robot(cfg=cfg, state=state, seed=seed)
        ctx.SetTime(t)
        return robot.GetOutputPort("odometry").Eval(ctx).copy()

    a = odometry(3, 1.0)
    np.testing.assert_array_equal(a, odometry(3, 1.0))
    assert not np.array_equal(a, odometry(4, 1.0))
    assert not np.array_equal(a, odometry(3, 1.05))
    assert np.all(np.abs(a / [0.8, 0.5] - 1.0) < 5 * 0.05)


def test_odometry_noise_is_uncorrelated_across_ticks():
    cfg = RobotConfig(odometry_sigma=0.05)
    robot, ctx = make_robot(cfg=cfg, state=[0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0], seed=2)
    vals = []
    for k in range(300):
        ctx.SetTime(k * DT)
        vals.append(robot.GetOutputPort("odometry").Eval(ctx).copy())
    vals = np.array(vals).ravel()  # v, w, v, w, ...
    for lag in range(1, 9):
        assert abs(np.corrcoef(vals[:-lag], vals[lag:])[0, 1]) < 0.2


def test_friction_property():
    robot, _ = make_robot(friction=0.42)
    assert robot.friction == 0.42
