"""Evasive action (navigation.evasion): predicted gaps from tracked velocities, and the
evasive command against an object that does not yield."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from orr_drake.config import LidarConfig, load_scenario
from orr_drake.controllers.evasion import (
    WALK_SPEED,
    EvasionGuard,
    evasive_command,
    near_objects,
    predicted_gap,
    restart_growth,
    turned_predictions,
)
from orr_drake.objects import DYNAMIC, STATIC, Tracks, kind_code
from orr_drake.systems.lidar import beam_angles, simulate_scan

CFG = LidarConfig(beams=360, range_max=10.0, sigma=0.0)
ANGLES = beam_angles(CFG)
POSE = np.array([0.0, 0.0, 0.0])
TIMES = np.arange(0.0, 2.01, 0.1)


def _scan(boxes=()):
    return simulate_scan(POSE, CFG, None, np.array(boxes, dtype=float).reshape(-1, 4), np.zeros((0, 3)))


def test_predicted_gap_follows_the_tracked_velocity():
    # A person 2 m to the left walking at 1 m/s toward the robot's path, robot standing.
    person, vel, r = np.array([[0.0, 2.0]]), np.array([[0.0, -1.0]]), np.array([0.25])
    gap = predicted_gap(POSE, 0.0, 0.0, person, vel, r, 0.25, TIMES)
    assert gap < 0.0  # it walks right into the robot
    none = np.zeros((0, 2))
    assert predicted_gap(POSE, 0.0, 0.0, none, none, np.zeros(0), 0.25, TIMES) == np.inf


def test_a_clear_command_passes_unchanged():
    v, w, threat = evasive_command(0.6, 0.1, POSE, np.array([[5.0, 5.0]]), np.zeros((1, 2)), np.array([0.25]),
                                   0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0), 1.5)
    assert (v, w, threat) == (0.6, 0.1, False)


def test_a_standing_robot_gets_out_of_the_way_of_a_person_who_does_not_yield():
    person, vel = np.array([[0.0, 2.0]]), np.array([[0.0, -1.0]])
    v, w, threat = evasive_command(0.0, 0.0, POSE, person, vel, np.array([0.25]), 0.25, _scan(), ANGLES, 10.0,
                                   (-0.3, 1.0), 1.5)
    assert threat and (v != 0.0 or w != 0.0)
    before = predicted_gap(POSE, 0.0, 0.0, person, vel, np.array([0.25]), 0.25, TIMES)
    after = predicted_gap(POSE, v, w, person, vel, np.array([0.25]), 0.25, TIMES)
    assert after > before


def test_evasion_never_drives_into_the_scan():
    # The person comes from the left, a wall right behind and to the right: evading is only
    # allowed where the scan is free (ahead).
    person, vel = np.array([[0.0, 2.0]]), np.array([[0.0, -1.0]])
    scan = _scan(boxes=[[-0.4, -5.0, -0.3, 5.0], [-5.0, -0.4, 5.0, -0.3]])
    v, w, _ = evasive_command(0.0, 0.0, POSE, person, vel, np.array([0.25]), 0.25, scan, ANGLES, 10.0,
                              (-0.3, 1.0), 1.5)
    assert v >= 0.0


def test_system_counts_threat_ticks_and_ignores_static_tracks():
    cfg = load_scenario("office")
    guard = EvasionGuard(cfg)
    ctx = guard.CreateDefaultContext()
    guard.GetInputPort("velocity_reference").FixValue(ctx, [0.0, 0.0])
    guard.GetInputPort("pose_estimate").FixValue(ctx, [0.0, 0.0, 0.0])
    guard.GetInputPort("scan").FixValue(ctx, np.full(cfg.sensors.lidar.beams, np.inf))
    tracks = Tracks(np.array([1, 2]), np.array([DYNAMIC, STATIC]), np.array([kind_code("pedestrian"), 1]),
                    np.array([[0.0, 2.0], [0.5, 0.0]]), np.array([[0.0, -1.0], [0.0, 0.0]]), np.zeros((2, 2)),
                    np.full((2, 2), 0.25), np.zeros((2, 6, 6)), np.ones(2), np.array([1, 2]))
    guard.GetInputPort("tracks").FixValue(ctx, AbstractValue.Make(tracks))
    assert np.any(guard.GetOutputPort("velocity_reference").Eval(ctx) != 0.0)
    before = np.array(guard.GetOutputPort("velocity_reference").Eval(ctx))
    state = np.array(guard.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value())
    assert list(state[:3]) == [0.0, 1.0, 1.0]  # tick 0, a threat, one threat tick
    assert state[3] == before[1]  # its turn, remembered for the next tick
    # Evaluated after the update at the same tick: what the update decided, not a second
    # decision that would take this tick's own turn for the tick before's.
    ctx.SetDiscreteState(state)
    np.testing.assert_array_equal(guard.GetOutputPort("velocity_reference").Eval(ctx), before)
    assert list(guard.GetOutputPort("threat").Eval(ctx)) == [1.0, 1.0]
    # The next tick decides afresh.
    ctx.SetTime(0.05)
    state2 = guard.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value()
    assert state2[0] == 1.0 and state2[2] == 2.0


def test_an_uncertain_velocity_widens_the_prediction_into_a_threat():
    # A person walking past 0.4 m beside the standing robot's disc: clear when its velocity
    # is certain, a threat when the velocity σ is 0.3 m/s (its disc grows 0.3 m per second).
    person, vel, r = np.array([[-2.0, 0.9]]), np.array([[1.0, 0.0]]), np.array([0.25])
    certain = evasive_command(0.0, 0.0, POSE, person, vel, r, 0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0), 1.5)
    assert certain == (0.0, 0.0, False)
    vague = evasive_command(0.0, 0.0, POSE, person, vel, r, 0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0), 1.5,
                            growth=np.array([0.3]))
    assert vague[2]
    assert predicted_gap(POSE, 0.0, 0.0, person, vel, r, 0.25, TIMES, np.array([0.3])) < predicted_gap(
        POSE, 0.0, 0.0, person, vel, r, 0.25, TIMES)


def test_restart_growth_widens_slow_objects_only():
    vel = np.array([[0.0, 0.0], [0.3, 0.0], [0.0, WALK_SPEED], [1.2, 0.0]])
    expect = [0.5 * WALK_SPEED, 0.5 * (WALK_SPEED - 0.3), 0.0, 0.0]
    np.testing.assert_allclose(restart_growth(vel, 0.5), expect)
    assert restart_growth(np.zeros((0, 2)), 0.5).shape == (0,)
    assert not restart_growth(vel, 0.0).any()


def _guard_threat(position=(0.0, 1.0), velocity=(0.05, 0.0), **kwargs) -> float:
    """The guard's threat flag for one tracked person at ``position`` moving at ``velocity``
    beside a standing robot (default: 1 m to its left and barely moving), the guard built
    with ``kwargs``."""
    cfg = load_scenario("office")
    guard = EvasionGuard(cfg, **kwargs)
    ctx = guard.CreateDefaultContext()
    guard.GetInputPort("velocity_reference").FixValue(ctx, [0.0, 0.0])
    guard.GetInputPort("pose_estimate").FixValue(ctx, [0.0, 0.0, 0.0])
    guard.GetInputPort("scan").FixValue(ctx, np.full(cfg.sensors.lidar.beams, np.inf))
    tracks = Tracks(np.array([1]), np.array([DYNAMIC]), np.array([kind_code("pedestrian")]),
                    np.array([position], dtype=float), np.array([velocity], dtype=float), np.zeros((1, 2)),
                    np.full((1, 2), 0.25), np.zeros((1, 6, 6)), np.ones(1), np.array([1]))
    guard.GetInputPort("tracks").FixValue(ctx, AbstractValue.Make(tracks))
    return float(guard.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value()[1])


def test_a_standing_person_is_a_threat_only_with_restart():
    # 1 m to the left and barely moving: no threat on a constant-velocity prediction; with
    # restart, the disc of someone who may set off anywhere reaches the robot in the horizon.
    assert _guard_threat(restart=0.0) == 0.0
    assert _guard_threat(restart=0.5) == 1.0
    with pytest.raises(ValueError, match="restart"):
        EvasionGuard(load_scenario("office"), restart=-0.1)


def test_turned_predictions_add_both_courses_at_the_same_speed():
    pos, vel = np.array([[1.0, 2.0], [3.0, 4.0]]), np.array([[1.0, 0.0], [0.0, -0.5]])
    radii, growth = np.array([0.25, 0.3]), np.array([0.1, 0.2])
    p3, v3, r3, g3 = turned_predictions(pos, vel, radii, growth, 90.0)
    np.testing.assert_array_equal(p3, np.vstack([pos] * 3))
    np.testing.assert_array_equal(r3, np.concatenate([radii] * 3))
    np.testing.assert_array_equal(g3, np.concatenate([growth] * 3))
    np.testing.assert_array_equal(v3[:2], vel)  # the constant-velocity prediction first
    np.testing.assert_allclose(v3[2:], [[0.0, 1.0], [0.5, 0.0], [0.0, -1.0], [-0.5, 0.0]], atol=1e-12)
    same = turned_predictions(pos, vel, radii, growth, 0.0)
    assert all(a is b for a, b in zip(same, (pos, vel, radii, growth), strict=True))


def test_a_passing_person_is_a_threat_only_if_it_may_turn():
    # 0.9 m to the left walking past at 1 m/s: its line clears the robot's disc by 0.4 m.
    def passing(turn_deg: float) -> float:
        return _guard_threat((0.0, 0.9), (1.0, 0.0), turn_deg=turn_deg)

    assert passing(0.0) == 0.0
    assert passing(30.0) == 0.0  # turned 30° right it still passes 0.28 m off
    assert passing(60.0) == 1.0  # turned 60° right it walks into the robot
    with pytest.raises(ValueError, match="turn_deg"):
        EvasionGuard(load_scenario("office"), turn_deg=200.0)


def test_turned_predictions_only_for_the_near_objects():
    pos, vel = np.array([[1.0, 0.0], [4.0, 0.0]]), np.array([[0.0, 1.0], [0.0, -1.0]])
    radii, growth = np.array([0.25, 0.25]), np.array([0.0, 0.1])
    near = near_objects(POSE, pos, radii, 0.25, 1.0)
    np.testing.assert_array_equal(near, [True, False])  # gaps 0.5 m and 3.5 m
    np.testing.assert_array_equal(near_objects(POSE, pos, radii, 0.25, 0.0), [True, True])
    p, v, r, g = turned_predictions(pos, vel, radii, growth, 90.0, near)
    np.testing.assert_array_equal(p, [[1.0, 0.0], [4.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    np.testing.assert_array_equal(r, [0.25] * 4)
    np.testing.assert_array_equal(g, [0.0, 0.1, 0.0, 0.0])
    np.testing.assert_allclose(v, [[0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]], atol=1e-12)


def test_a_far_passing_person_is_not_turned_with_turn_within():
    # 0.9 m to the left walking past: turned 60° it walks into the robot (the test above),
    # but only if it is near enough to be turned at all (its disc 0.4 m from the robot's).
    assert _guard_threat((0.0, 0.9), (1.0, 0.0), turn_deg=60.0, turn_within=0.5) == 1.0
    assert _guard_threat((0.0, 0.9), (1.0, 0.0), turn_deg=60.0, turn_within=0.3) == 0.0
    with pytest.raises(ValueError, match="turn_within"):
        EvasionGuard(load_scenario("office"), turn_within=-1.0)


def test_the_evasion_keeps_to_the_side_it_chose_the_tick_before():
    # Head-on, dead centre: either side is as good, and the last tick's turn decides.
    person, vel, r = np.array([[1.6, 0.0]]), np.array([[-1.0, 0.0]]), np.array([0.25])
    left = evasive_command(0.5, 0.0, POSE, person, vel, r, 0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0), 1.5,
                           previous_turn=1.0)
    right = evasive_command(0.5, 0.0, POSE, person, vel, r, 0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0), 1.5,
                            previous_turn=-1.0)
    assert left[2] and right[2]
    assert left[1] > 0.0 > right[1]


def test_the_evasion_keeps_the_drive_direction_it_chose_the_tick_before():
    # A person 1.6 m ahead-left walking across at 1 m/s: driving off ahead and backing away
    # both delay the contact about as long, and the last tick's evasive speed decides (an
    # evasion that alternates between them every tick goes neither way).
    person, vel, r = np.array([[0.4, 1.6]]), np.array([[0.0, -1.0]]), np.array([0.25])
    ahead = evasive_command(0.0, 0.0, POSE, person, vel, r, 0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0), 1.5,
                            previous_v=0.5)
    back = evasive_command(0.0, 0.0, POSE, person, vel, r, 0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0), 1.5,
                           previous_v=-0.3)
    assert ahead[2] and back[2]
    assert ahead[0] > 0.0 > back[0]


def test_escapes_turn_first_then_drive():
    from orr_drake.controllers.evasion import driven_paths

    times = np.arange(0.0, 2.01, 0.1)
    inf = (np.inf, np.inf)  # the ideal response: no motor limits
    paths, first = driven_paths(POSE, None, times, inf, 1.5, np.array([1.0, -0.3]),
                                headings=np.array([np.pi / 2, 0.0]))
    # North from facing east: the first command turns left at full rate without driving off.
    assert first[0, 1] == 1.5 and abs(first[0, 0]) < 1e-12
    assert paths[0, -1, 1] > 0.8 and abs(paths[0, -1, 0]) < 0.5
    # Straight back: 0.3 m/s for 2 s.
    np.testing.assert_allclose(paths[1, -1], [-0.6, 0.0], atol=1e-9)


def test_a_standing_robot_steps_aside_from_a_head_on_walker():
    # 1.2 m/s straight at the robot from 1.8 m: backing at 0.3 m/s only delays the contact,
    # and no single arc gets clear in time (a circle curls back into its path); turning
    # away first, then driving off, does.
    person, vel, r = np.array([[1.8, 0.0]]), np.array([[-1.2, 0.0]]), np.array([0.25])
    v, w, threat = evasive_command(0.0, 0.0, POSE, person, vel, r, 0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0),
                                   1.5)
    assert threat and w != 0.0
    # Followed through (re-planned each tick, predictions exact), no contact happens.
    pose, p = POSE.copy(), person.copy()
    for _ in range(40):
        v, w, _ = evasive_command(v, w, pose, p, vel, r, 0.25, _scan(), ANGLES, 10.0, (-0.3, 1.0), 1.5)
        pose = pose + 0.05 * np.array([v * np.cos(pose[2]), v * np.sin(pose[2]), w])
        p = p + 0.05 * vel
        assert np.hypot(*(pose[:2] - p[0])) > 0.5


def test_driven_paths_follow_the_motor_limits_not_the_ideal_arc():
    from orr_drake.controllers.evasion import driven_paths
    from orr_drake.controllers.separation import arc_positions

    times = np.arange(0.0, 2.01, 0.1)
    # Already driving the command: the ideal arc, to the integration's accuracy.
    paths, first = driven_paths(POSE, (0.8, 0.5), times, (2.0, 4.0), 1.5, np.array([0.8]), np.array([0.5]))
    np.testing.assert_allclose(paths[0], arc_positions(POSE, 0.8, 0.5, times), atol=1e-3)
    assert list(first[0]) == [0.8, 0.5]
    # Turning right at 1.5 rad/s, told to turn left: it keeps turning right for a while
    # (4 rad/s² takes 0.375 s to stop the turn), so it first drifts right of its heading.
    paths, _ = driven_paths(POSE, (0.8, -1.5), times, (2.0, 4.0), 1.5, np.array([0.8]), np.array([1.5]))
    assert paths[0, 4, 1] < 0.0 < arc_positions(POSE, 0.8, 1.5, times)[4, 1]


def test_with_its_velocity_the_evasion_never_picks_a_path_into_the_scan():
    # A person closing from the left; a wall 0.35 m to the right of the robot's disc, which is
    # turning right fast. Whatever it picks, the path it will drive keeps off the wall.
    from orr_drake.controllers.evasion import driven_paths

    wall = [[-5.0, -0.65, 5.0, -0.6]]
    scan = _scan(boxes=wall)

    def map_clearance(points):  # the map: that wall's face at y = -0.6 (the robot is above it)
        return points[:, 1] + 0.6

    person, vel, r = np.array([[0.3, 1.6]]), np.array([[0.0, -1.2]]), np.array([0.25])
    times = np.arange(0.0, 1.01, 0.1)
    picks = {}
    for name, velocity, clearance in (("arcs", None, None), ("driven", (0.8, -1.5), map_clearance)):
        v, w, threat = evasive_command(0.8, -1.2, POSE, person, vel, r, 0.25, scan, ANGLES, 10.0, (-0.3, 1.0),
                                       1.5, velocity=velocity, map_clearance=clearance)
        assert threat
        path, _ = driven_paths(POSE, (0.8, -1.5), times, (2.0, 4.0), 1.5, np.array([v]), np.array([w]))
        picks[name] = map_clearance(path[0]).min() - 0.25
    # Checked only as ideal arcs against the scan, it drives into the wall.
    assert picks["arcs"] < 0.0 <= picks["driven"]


def _hall():
    from orr_drake.plants.layout import generate_layout

    return generate_layout(load_scenario("examples/scenarios/blind_crowd.yaml"), 0)


def test_crowd_predictor_steps_two_walkers_round_each_other():
    from orr_drake.controllers.evasion import CrowdPredictor

    predict = CrowdPredictor(_hall())
    # Two people walking head on along y = 5; a third standing 3 m off their line.
    pos = np.array([[3.0, 5.0], [7.0, 5.0], [5.0, 2.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]])
    r = np.full(3, 0.25)
    q = predict(pos, vel, r, TIMES)
    assert q.shape == (len(TIMES), 3, 2)
    np.testing.assert_array_equal(q[0], pos)
    # The constant-velocity prediction has them pass through each other at t = 2 s; ORCA's
    # keeps their discs apart and sends each to its own side of the line.
    gaps = np.hypot(*(q[:, 0] - q[:, 1]).T) - 0.5
    assert gaps.min() >= -0.02
    side = np.sign(q[-1, :2, 1] - 5.0)
    assert side[0] != 0 and side[1] == -side[0]
    np.testing.assert_allclose(q[:, 2], np.broadcast_to(pos[2], (len(TIMES), 2)), atol=1e-9)
    # A prediction depends on its arguments alone (the simulator is a scratch pad).
    predict(pos[:1], vel[:1], r[:1], TIMES)
    np.testing.assert_array_equal(predict(pos, vel, r, TIMES), q)
    with pytest.raises(ValueError, match="spaced"):
        predict(pos, vel, r, np.array([0.0, 0.05]))


def test_interaction_prediction_changes_the_threat_and_needs_no_turns():
    from orr_drake.config import ScenarioError
    from orr_drake.controllers.evasion import CrowdPredictor

    lay = _hall()
    predict = CrowdPredictor(lay)
    # The robot stands at (5, 4.25), below the line two head-on walkers meet on: straight
    # through each other they pass it at 0.25 m (no threat at margin 0.1); stepping round each
    # other, the one going below brushes it.
    pose = np.array([5.0, 4.25, 0.0])
    pos = np.array([[3.0, 5.0], [7.0, 5.0]])
    vel = np.array([[1.0, 0.0], [-1.0, 0.0]])
    r = np.full(2, 0.25)
    scan = simulate_scan(pose, CFG, None, np.zeros((0, 4)), np.zeros((0, 3)))
    args = (0.0, 0.0, pose, pos, vel, r, 0.25, scan, ANGLES, 10.0, (-0.3, 1.0), 1.5)
    straight = evasive_command(*args, margin=0.1)
    interacting = evasive_command(*args, margin=0.1, predict=predict)
    assert straight == (0.0, 0.0, False)
    assert interacting[2]
    cfg = load_scenario("examples/scenarios/blind_crowd.yaml")
    with pytest.raises(ValueError, match="interaction"):
        EvasionGuard(cfg, layout=lay, turn_deg=20.0, interaction=True)
    with pytest.raises(ScenarioError, match="evasion_interaction"):
        load_scenario("examples/scenarios/blind_crowd.yaml",
                      overrides={"navigation.evasion_interaction": True, "navigation.evasion_turn_deg": 20.0})
