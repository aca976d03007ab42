"""The motion meter: velocity tracking and wheel slip per episode (Fig 6's proxy)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from orr_drake.config import load_scenario
from orr_drake.runner import run_episode
from orr_drake.systems.motion_meter import MOTION_FIELDS, MotionMeter, motion_rms, motion_sq_errors


def _state(v: float, w: float, v_wheel: float, w_wheel: float) -> np.ndarray:
    return np.array([1.0, 2.0, 0.3, v, w, v_wheel, w_wheel])


def test_squared_errors_are_reference_and_wheels_against_the_body() -> None:
    e = motion_sq_errors(np.array([0.5, 0.2]), _state(0.3, -0.1, 0.4, 0.0))
    assert e == pytest.approx([0.2**2, 0.3**2, 0.1**2, 0.1**2])
    # A broken (non-finite) reference is a stop to the plant, and counts as one.
    e = motion_sq_errors(np.array([np.nan, np.inf]), _state(0.3, -0.1, 0.3, -0.1))
    assert e == pytest.approx([0.3**2, 0.1**2, 0.0, 0.0])


def test_rms_is_nan_before_the_first_tick() -> None:
    assert all(math.isnan(x) for x in motion_rms(0, np.zeros(4)))
    assert motion_rms(4, np.array([4.0, 1.0, 0.0, 16.0])) == pytest.approx([1.0, 0.5, 0.0, 2.0])


def test_the_meter_compares_the_last_ticks_reference_with_the_body_now() -> None:
    meter = MotionMeter(dt=0.05)
    ctx = meter.CreateDefaultContext()
    ref = meter.GetInputPort("velocity_reference")
    robot = meter.GetInputPort("robot_state")
    stats = meter.GetOutputPort("motion_stats")

    def tick(reference, state) -> None:
        ref.FixValue(ctx, reference)
        robot.FixValue(ctx, state)
        ctx.SetDiscreteState(meter.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector().get_value())

    out = stats.Eval(ctx)
    assert out[0] == 0 and all(math.isnan(x) for x in out[1:])
    # The first tick only stores its reference: there is nothing yet it could be compared with.
    tick([0.5, 0.1], _state(0.0, 0.0, 0.0, 0.0))
    assert stats.Eval(ctx)[0] == 0
    tick([0.0, 0.0], _state(0.3, 0.0, 0.4, 0.1))  # answering [0.5, 0.1]
    assert stats.Eval(ctx) == pytest.approx([1, 0.2, 0.1, 0.1, 0.1])
    tick([0.0, 0.0], _state(0.0, 0.0, 0.0, 0.1))  # answering [0, 0]
    assert stats.Eval(ctx) == pytest.approx(
        [2, math.sqrt(0.04 / 2), math.sqrt(0.01 / 2), math.sqrt(0.01 / 2), math.sqrt(0.02 / 2)])


def test_episodes_report_tracking_and_slip_where_the_method_has_a_reference() -> None:
    cfg = load_scenario("campus")
    r = run_episode(cfg, "classical", seed=0)
    values = [getattr(r, k) for k in MOTION_FIELDS]
    assert all(v is not None and math.isfinite(v) and v >= 0.0 for v in values)
    assert r.tracking_v_rms > 0.0 and r.slip_v_rms > 0.0  # campus (μ ≈ 0.3) slips
    assert {k: r.to_json_dict()[k] for k in MOTION_FIELDS} == dict(zip(MOTION_FIELDS, values, strict=True))
    seeker = run_episode(cfg, "goal_seeker", seed=0)  # no PID, no reference: nothing to measure
    assert all(getattr(seeker, k) is None for k in MOTION_FIELDS)


def test_the_friction_adapted_gain_slips_less_on_slippery_ground_than_a_stiffer_fixed_one() -> None:
    # campus: μ 0.28-0.32, so the adapted k_p is 1.2-1.34 (controllers.pid.friction_adapted_kp);
    # the fixed 1.5 drives the wheels further ahead of the body. The same seed, so the same
    # layout and noise: only the gain differs.
    adapted = run_episode(load_scenario("campus"), "classical", seed=0)
    fixed = run_episode(load_scenario("campus", {"robot.pid_kp": 1.5}), "classical", seed=0)
    assert adapted.trajectory_hash != fixed.trajectory_hash
    assert adapted.slip_v_rms < fixed.slip_v_rms
