"""``pid_command`` on hand-computed cases: the integral term's sign, integral separation,
anti-windup (frozen while saturating in the error's direction) and the integral clamp.

The closed-loop step responses in test_planning.py would not notice a sign flip of the
integral term or a missing anti-windup; these cases do.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from orr_drake.controllers.pid import PidGains, pid_command

DT = 0.05
LO, HI = np.array([-0.3, -1.5]), np.array([1.0, 1.5])
G = PidGains(kp=1.5, bandwidth=4.0, ki=0.5, kd=0.0, integral_limit=0.3, integral_band=0.05)


def step(ref, meas, integral, gains=G, prev=None):
    ref, meas, integral = (np.asarray(x, dtype=float) for x in (ref, meas, integral))
    prev = meas if prev is None else np.asarray(prev, dtype=float)
    return pid_command(ref, meas, integral, prev, gains.kp, gains, LO, HI, DT, first=False)


def test_small_error_integrates_and_pushes_towards_the_reference() -> None:
    u, i = step([0.52, 0.0], [0.5, 0.0], [0.0, 0.0])
    assert i == pytest.approx([0.02 * DT, 0.0])  # ∫e += e·dt inside the band
    gain = DT * G.bandwidth
    assert u[0] == pytest.approx(0.5 + gain * (G.kp * 0.02 + G.ki * 0.02 * DT))
    # The integral adds to the command in the error's direction, on both signs.
    u_pos, _ = step([0.5, 0.0], [0.5, 0.0], [0.2, -0.2])
    assert u_pos[0] > 0.5 and u_pos[1] < 0.0
    assert u_pos[0] == pytest.approx(0.5 + gain * G.ki * 0.2)
    assert u_pos[1] == pytest.approx(-gain * G.ki * 0.2)


def test_large_error_is_not_integrated() -> None:
    # |e| = 0.3 >= integral_band: a traction-limited ramp, not a bias.
    _, i = step([0.8, 0.0], [0.5, 0.0], [0.1, 0.0])
    assert i[0] == pytest.approx(0.1)


def test_integral_is_frozen_while_saturating_in_the_errors_direction() -> None:
    # Measured just under v_max, reference at v_max, integral large: the raw command exceeds
    # hi with e > 0, so the integral keeps its old value instead of growing.
    _, i = step([1.0, 0.0], [0.98, 0.0], [0.29, 0.0])
    assert i[0] == pytest.approx(0.29)
    # Saturating against the error (raw above hi but e < 0) still integrates.
    _, i = step([0.99, 0.0], [1.0, 0.0], [0.29, 0.0], gains=PidGains(kp=1.5, ki=50.0, integral_band=0.05))
    assert i[0] == pytest.approx(0.29 - 0.01 * DT)


def test_integral_is_clamped() -> None:
    _, i = step([0.54, -0.04], [0.5, 0.0], [0.299, -0.299])
    assert i == pytest.approx([0.3, -0.3])


def test_non_finite_inputs_give_a_finite_command() -> None:
    u, i = step([np.nan, np.inf], [np.nan, 0.0], [0.0, 0.0], prev=[0.0, 0.0])
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(i))


def test_scenario_fixes_or_adapts_the_gain() -> None:
    # robot.pid_kp 0 (default) adapts k_p to the friction; a positive value fixes it; an
    # explicit PidGains.kp wins over both. Bad values are one-line scenario errors.
    from orr_drake.config import load_scenario
    from orr_drake.controllers.pid import PidTracker, friction_adapted_kp
    from orr_drake.errors import ScenarioError

    cfg = load_scenario("campus")
    assert cfg.robot.pid_kp == 0.0
    assert PidTracker(cfg.robot, 0.30).kp == friction_adapted_kp(0.30)
    fixed = load_scenario("campus", {"robot.pid_kp": 1.5}).robot
    assert PidTracker(fixed, 0.30).kp == 1.5 == PidTracker(fixed, 0.45).kp
    assert PidTracker(fixed, 0.30, gains=PidGains(kp=1.2)).kp == 1.2
    for bad in (-1.0, float("nan"), 50.0):
        with pytest.raises(ScenarioError, match="robot.pid_kp"):
            load_scenario("campus", {"robot.pid_kp": bad})


def _creep(stop: bool, ticks: int = 40) -> tuple[list[float], np.ndarray]:
    """A robot held (reference [0, 0]) with an integral left from tracking: the commands
    over ``ticks``, the body following each command at once (the plant's wheels do)."""
    gains = replace(G, stop_at_zero=stop)
    meas, integral, out = np.array([0.02, 0.0]), np.array([0.04, 0.0]), []
    for _ in range(ticks):
        u, integral = step([0.0, 0.0], meas, integral, gains)
        out.append(float(u[0]))
        meas = u
    return out, integral


def test_a_stop_does_not_creep_on_the_integral_with_stop_at_zero() -> None:
    # Without it the integral holds the wheels near y = ki ∫e / kp, decaying over ~kp / ki = 3 s:
    # still ~0.7 cm/s after 2 s, 2 cm crept in all.
    kept, _ = _creep(False)
    assert kept[-1] > 0.006 and sum(kept) * DT > 0.019
    stopped, integral = _creep(True)
    assert integral.tolist() == [0.0, 0.0]
    assert stopped[0] == pytest.approx(0.02 * (1 - DT * G.bandwidth * G.kp))  # no integral term
    assert all(b <= a for a, b in zip(stopped, stopped[1:], strict=False)) and stopped[-1] < 1e-5
    assert sum(stopped) * DT < 0.004  # under 4 mm in all
    # Any reference but exactly 0 keeps the integral (tracking is unchanged).
    u_on, i_on = step([0.3, 0.1], [0.29, 0.1], [0.04, 0.01], replace(G, stop_at_zero=True))
    u_off, i_off = step([0.3, 0.1], [0.29, 0.1], [0.04, 0.01])
    assert u_on.tolist() == u_off.tolist() and i_on.tolist() == i_off.tolist()


def test_stop_at_zero_is_the_same_on_the_array_path_and_in_the_system() -> None:
    from orr_drake.config import RobotConfig
    from orr_drake.controllers.pid import PidTracker, _pid_command_arrays

    gains = replace(G, stop_at_zero=True)
    rng = np.random.default_rng(4)
    for _ in range(200):
        ref = rng.choice([0.0, 0.3, -0.1], 2)
        meas, integral, prev = rng.uniform(-0.2, 0.5, 2), rng.uniform(-0.3, 0.3, 2), rng.uniform(-0.2, 0.5, 2)
        fast = pid_command(ref, meas, integral, prev, gains.kp, gains, LO, HI, DT, first=False)
        slow = _pid_command_arrays(ref, meas, integral, prev, gains.kp, gains, LO, HI, DT, first=False)
        assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])
    robot = RobotConfig(pid_stop=True, pid_kp=1.5)
    for stop in (False, True):
        tracker = PidTracker(replace(robot, pid_stop=stop), friction=0.4, dt=DT)
        ctx = tracker.CreateDefaultContext()
        ctx.SetDiscreteState(np.array([0.04, 0.0, 0.02, 0.0, 1.0]))
        tracker.GetInputPort("velocity_reference").FixValue(ctx, [0.0, 0.0])
        tracker.GetInputPort("velocity_estimate").FixValue(ctx, [0.02, 0.0])
        u = tracker.GetOutputPort("command").Eval(ctx)[0]
        integral = tracker.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value()[0]
        assert (integral == 0.0) == stop and (u < 0.02 * (1 - DT * 4.0 * 1.5) + 1e-12) == stop
