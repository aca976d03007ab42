"""The LiDAR speed governor: stop short of what the scan shows, slip through gaps."""

from __future__ import annotations

import numpy as np

from orr_drake.config import LidarConfig
from orr_drake.controllers.safety import SpeedGovernor, safe_velocity
from orr_drake.systems.lidar import beam_angles, simulate_scan

CFG = LidarConfig(beams=360, range_max=10.0, sigma=0.0)
ANGLES = beam_angles(CFG)
R = 0.25


def _scan(boxes=(), circles=()):
    return simulate_scan(np.array([0.0, 0.0, 0.0]), CFG, None, np.array(boxes, dtype=float).reshape(-1, 4),
                         np.array(circles, dtype=float).reshape(-1, 3))


def test_free_space_passes_the_reference_through():
    v, w = safe_velocity(0.8, 0.2, _scan(), ANGLES, R, CFG.range_max)
    assert (v, w) == (0.8, 0.2)


def test_wall_ahead_limits_speed_to_a_stop_before_it():
    scan = _scan(boxes=[[1.0, -5.0, 1.2, 5.0]])  # a wall 1 m ahead, across the way
    v, _ = safe_velocity(0.8, 0.0, scan, ANGLES, R, CFG.range_max, margin=0.03, a_brake=1.0)
    free = 1.0 - (R + 0.03)
    assert 0.0 < v <= np.sqrt(2 * 1.0 * free) + 1e-9
    v_close, _ = safe_velocity(0.8, 0.0, _scan(boxes=[[0.3, -5, 0.4, 5]]), ANGLES, R, CFG.range_max)
    assert v_close == 0.0


def test_blocked_arc_turns_away_from_the_obstacle():
    # A post ahead and to the right: the straight arc must brake, a left turn need not.
    scan = _scan(circles=[[0.7, -0.3, 0.15]])
    v_straight, _ = safe_velocity(0.8, 0.0, scan, ANGLES, R, CFG.range_max, a_brake=0.3, turn_offsets=())
    v, w = safe_velocity(0.8, 0.0, scan, ANGLES, R, CFG.range_max, a_brake=0.3)
    assert v_straight < 0.5 and v == 0.8 and w > 0.0


def test_rotation_in_place_and_bad_values():
    scan = _scan(boxes=[[0.3, -5, 0.4, 5]])
    assert safe_velocity(0.0, 1.0, scan, ANGLES, R, CFG.range_max) == (0.0, 1.0)
    # A non-finite reference stays invalid (an arbiter downstream then hands over).
    assert np.isnan(safe_velocity(float("nan"), 1.0, scan, ANGLES, R, CFG.range_max)).all()
    # A scan with no valid beam is a blackout: what the robot cannot see it does not drive
    # into (it used to read as free space).
    nan_scan = np.full(360, np.nan)
    assert safe_velocity(0.5, 0.0, nan_scan, ANGLES, R, CFG.range_max) == (0.0, 0.0)


def test_system_times_how_long_it_holds_the_robot():
    gov = SpeedGovernor(CFG, R, dt=0.05)
    ctx = gov.CreateDefaultContext()
    gov.GetInputPort("velocity_reference").FixValue(ctx, [0.8, 0.0])
    gov.GetInputPort("scan").FixValue(ctx, _scan(boxes=[[0.3, -5, 0.4, 5]]))
    assert gov.GetOutputPort("velocity_reference").Eval(ctx)[0] == 0.0
    for k in range(3):
        ctx.SetDiscreteState(gov.EvalUniquePeriodicDiscreteUpdate(ctx))
        ctx.SetTime((k + 1) * 0.05)
    assert np.isclose(gov.GetOutputPort("blocked_time").Eval(ctx)[0], 0.15)
    assert gov.holds(ctx) == 1  # one hold, three ticks long
    gov.GetInputPort("scan").FixValue(ctx, _scan())  # the way clears: the timer resets
    ctx.SetDiscreteState(gov.EvalUniquePeriodicDiscreteUpdate(ctx))
    assert gov.GetOutputPort("blocked_time").Eval(ctx)[0] == 0.0
    assert gov.holds(ctx) == 1


def test_reverse_guard_checks_backing_up_against_the_scan():
    # A wall 0.3 m behind: reversing into it is cut with navigation.reverse_guard, and left
    # as it was without (the built-in scenes' recorded behaviour).
    scan = _scan(boxes=[[-0.4, -5.0, -0.3, 5.0]])
    assert safe_velocity(-0.3, 0.5, scan, ANGLES, R, CFG.range_max) == (-0.3, 0.5)
    v, _ = safe_velocity(-0.3, 0.5, scan, ANGLES, R, CFG.range_max, guard_reverse=True)
    assert -0.3 < v <= 0.0
    # With the wall ahead instead, backing away is free either way.
    ahead = _scan(boxes=[[0.35, -5.0, 0.45, 5.0]])
    assert safe_velocity(-0.3, 0.0, ahead, ANGLES, R, CFG.range_max, guard_reverse=True) == (-0.3, 0.0)
    gov = SpeedGovernor(CFG, R, dt=0.05, guard_reverse=True)
    ctx = gov.CreateDefaultContext()
    gov.GetInputPort("velocity_reference").FixValue(ctx, [-0.3, 0.0])
    gov.GetInputPort("scan").FixValue(ctx, scan)
    assert gov.GetOutputPort("velocity_reference").Eval(ctx)[0] > -0.3


def test_with_the_reverse_guard_a_robot_touching_an_obstacle_may_move_away():
    # A wall 0.26 m to the right (inside the footprint + margin): without the guard every
    # arc counts as touching it; with it, driving along or away from it is free, into it not.
    scan = _scan(boxes=[[-5.0, -0.36, 5.0, -0.26]])
    assert safe_velocity(0.5, 0.0, scan, ANGLES, R, CFG.range_max, turn_offsets=())[0] == 0.0
    guarded = {"turn_offsets": (), "guard_reverse": True}
    assert safe_velocity(0.5, 0.0, scan, ANGLES, R, CFG.range_max, **guarded)[0] == 0.5
    assert safe_velocity(0.5, 0.8, scan, ANGLES, R, CFG.range_max, **guarded)[0] == 0.5
    v_in, _ = safe_velocity(0.5, -1.5, scan, ANGLES, R, CFG.range_max, **guarded)
    assert v_in < 0.2
    post = _scan(circles=[[0.0, -0.28, 0.05]])  # a post 0.23 m to the right, touching
    assert safe_velocity(0.5, 0.0, post, ANGLES, R, CFG.range_max, **guarded)[0] > 0.3  # past it
    assert safe_velocity(-0.3, 0.0, post, ANGLES, R, CFG.range_max, **guarded)[0] < -0.2  # back past it
    assert safe_velocity(0.3, -1.5, post, ANGLES, R, CFG.range_max, **guarded)[0] < 0.1  # curling into it


def test_median_scan_is_its_numpy_reference():
    from orr_drake.controllers.safety import median_scan, median_scan_reference

    rng = np.random.default_rng(3)
    for n, k in ((360, 5), (360, 3), (87, 7), (10, 9), (5, 31)):
        scan = rng.uniform(0.1, 10.0, n)
        scan[rng.random(n) < 0.1] = np.inf  # nothing within range is a reading
        scan[rng.random(n) < 0.15] = np.nan  # stray invalid beams are left out of a window
        scan[: min(12, n)] = np.nan  # a blind sector wider than the window stays NaN
        for wrap in (True, False):
            got, ref = median_scan(scan, k, wrap), median_scan_reference(scan, k, wrap)
            assert np.array_equal(got, ref, equal_nan=True), (n, k, wrap)
    assert median_scan(scan, 1, True) is scan


def test_a_median_filtered_scan_keeps_obstacles_and_lets_the_robot_pass_a_noisy_wall():
    from orr_drake.controllers.safety import median_scan

    # A wall 0.12 m beside the footprint's edge, parallel to the heading: driving along it is
    # free, but with 0.1 m range noise the raw scan's nearest returns touch the footprint.
    noisy = LidarConfig(beams=360, range_max=10.0, sigma=0.1)
    rng = np.random.default_rng(0)
    wall = [[-5.0, R + 0.03 + 0.12, 5.0, 3.0]]
    held = filtered = 0
    for _ in range(50):
        scan = simulate_scan(np.array([0.0, 0.0, 0.0]), noisy, None, np.array(wall), np.zeros((0, 3)), rng)
        held += safe_velocity(0.6, 0.0, scan, ANGLES, R, CFG.range_max, turn_offsets=())[0] < 0.3
        filtered += safe_velocity(0.6, 0.0, median_scan(scan, 5, True), ANGLES, R, CFG.range_max,
                                  turn_offsets=())[0] < 0.3
    assert held > 25 and filtered < held / 2
    # A post ahead brakes the robot as much on the filtered scan as on the raw one (within
    # the governor's reach it spans many beams), down to a stop when it is at the footprint.
    for x in (0.4, 0.45, 0.5, 0.55):
        post = _scan(circles=[[x, 0.05, 0.1]])
        raw = safe_velocity(0.6, 0.0, post, ANGLES, R, CFG.range_max, turn_offsets=())[0]
        med = safe_velocity(0.6, 0.0, median_scan(post, 5, True), ANGLES, R, CFG.range_max,
                            turn_offsets=())[0]
        assert raw < 0.6 and abs(med - raw) < 0.02, (x, raw, med)
    touching = _scan(circles=[[0.36, 0.0, 0.1]])
    assert safe_velocity(0.6, 0.0, median_scan(touching, 5, True), ANGLES, R, CFG.range_max)[0] == 0.0


def test_the_governor_filters_its_scan_when_asked():
    from orr_drake.controllers.safety import median_scan

    noisy = LidarConfig(beams=360, range_max=10.0, sigma=0.1)
    rng = np.random.default_rng(1)
    wall = np.array([[-5.0, R + 0.03 + 0.12, 5.0, 3.0]])
    seen = set()
    for _ in range(10):
        scan = simulate_scan(np.array([0.0, 0.0, 0.0]), noisy, None, wall, np.zeros((0, 3)), rng)
        for k in (1, 5):
            gov = SpeedGovernor(CFG, R, dt=0.05, scan_median=k)
            ctx = gov.CreateDefaultContext()
            gov.GetInputPort("velocity_reference").FixValue(ctx, [0.6, 0.0])
            gov.GetInputPort("scan").FixValue(ctx, scan)
            got = tuple(gov.GetOutputPort("velocity_reference").Eval(ctx))
            assert got == safe_velocity(0.6, 0.0, median_scan(scan, k, True), ANGLES, R, CFG.range_max)
            seen.add((k, got))
    assert len({g for k, g in seen if k == 1} ^ {g for k, g in seen if k == 5}) > 0  # it changed something


def test_keep_footprint_never_lets_a_short_return_shrink_the_footprint():
    # A wall 0.27 m to the right (inside footprint + margin, outside the footprint) and one
    # stray return 0.15 m behind, as range noise makes them. "No closer than the nearest
    # return" then lets the robot curl into the wall until it is 0.15 m from it, inside its
    # own radius; keep_footprint stops it while the wall is still outside the footprint.
    from orr_drake.controllers.safety import _arc_free_length_reference, _returns_within_reference

    scan = _scan(boxes=[[-5.0, -0.37, 5.0, -0.27]])
    wall = _returns_within_reference(scan, ANGLES, CFG.range_max, 2.0)
    scan[0] = 0.15  # the beam straight behind (angles start at -180°)
    guarded = {"turn_offsets": (), "guard_reverse": True}
    v_loose, _ = safe_velocity(0.5, -1.5, scan, ANGLES, R, CFG.range_max, **guarded)
    v_kept, _ = safe_velocity(0.5, -1.5, scan, ANGLES, R, CFG.range_max, keep_footprint=True, **guarded)
    free_at_radius = _arc_free_length_reference(0.5, -1.5, wall, R, 1.5, 16)
    assert v_kept < v_loose
    assert v_kept <= np.sqrt(2.0 * 1.0 * free_at_radius) + 1e-9 < v_loose
    # Along the wall, or away from it, the robot still moves (the margin may be eaten into).
    assert safe_velocity(0.5, 0.0, scan, ANGLES, R, CFG.range_max, keep_footprint=True, **guarded)[0] == 0.5
    assert safe_velocity(0.5, 0.8, scan, ANGLES, R, CFG.range_max, keep_footprint=True, **guarded)[0] == 0.5
    # Nothing inside the margin: the option changes nothing.
    clear = _scan(boxes=[[-5.0, -0.6, 5.0, -0.5]])
    for w in (-1.5, 0.0, 1.5):
        assert (safe_velocity(0.5, w, clear, ANGLES, R, CFG.range_max, keep_footprint=True, **guarded)
                == safe_velocity(0.5, w, clear, ANGLES, R, CFG.range_max, **guarded))
    # The system takes it from the scenario (navigation.keep_footprint) through its argument.
    for keep, expected in ((False, v_loose), (True, v_kept)):
        gov = SpeedGovernor(CFG, R, dt=0.05, guard_reverse=True, keep_footprint=keep)
        ctx = gov.CreateDefaultContext()
        gov.GetInputPort("velocity_reference").FixValue(ctx, [0.5, -1.5])
        gov.GetInputPort("scan").FixValue(ctx, scan)
        assert gov.GetOutputPort("velocity_reference").Eval(ctx)[0] == expected
