"""Fault injection (``faults:`` in a scenario): deterministic from the seed, invalid
readings marked invalid, and every consumer degrading safely instead of reading them as
free space or standing still."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from orr_drake.config import DetectorConfig, FaultConfig, ImuConfig, LidarConfig, RobotConfig, load_scenario
from orr_drake.controllers.safety import safe_velocity
from orr_drake.errors import ScenarioError
from orr_drake.objects import ObjectSet
from orr_drake.plants.robot import DifferentialDriveRobot
from orr_drake.runner import run_episode
from orr_drake.seeding import STREAM_LIDAR_FAULT, CounterRng
from orr_drake.systems.detector import ObjectDetector
from orr_drake.systems.faults import PHANTOM_KIND, apply_lidar_faults, fault_counts
from orr_drake.systems.imu import Imu
from orr_drake.systems.lidar import Lidar, beam_angles, fill_invalid_beams

ROOM = (10.0, 10.0)
BOX = np.array([[6.0, 4.0, 7.0, 6.0]])


def _scan(lidar: Lidar, t: float) -> np.ndarray:
    ctx = lidar.CreateDefaultContext()
    ctx.SetTime(t)
    lidar.GetInputPort("pose").FixValue(ctx, np.array([5.0, 5.0, 0.0]))
    lidar.GetInputPort("objects").FixValue(ctx, ObjectSet.empty())
    return np.array(lidar.GetOutputPort("scan").Eval(ctx))


def test_no_fault_leaves_the_scan_bit_for_bit():
    # The system's scan equals the plain function's with the LiDAR's own noise draw, whatever
    # the (empty) fault settings: no fault draw is made and nothing is changed.
    from orr_drake.seeding import STREAM_LIDAR
    from orr_drake.systems.lidar import simulate_scan

    cfg = LidarConfig()
    none = Lidar(cfg, ROOM, BOX, np.zeros((0, 3)), seed=3, faults=FaultConfig(lidar_blackout=[(5.0, 5.0)]))
    for k in (0, 1, 20):
        expected = simulate_scan(np.array([5.0, 5.0, 0.0]), cfg, ROOM, BOX, np.zeros((0, 3)),
                                 CounterRng(3, STREAM_LIDAR).at(k))
        assert np.array_equal(_scan(none, k * 0.05), expected)


def test_lidar_blackout_and_dropout_are_nan_and_deterministic():
    cfg = LidarConfig()
    f = FaultConfig(lidar_dropout=0.2, lidar_blackout=[(1.0, 2.0)])
    lidar = Lidar(cfg, ROOM, BOX, np.zeros((0, 3)), seed=3, faults=f)
    clean = _scan(Lidar(cfg, ROOM, BOX, np.zeros((0, 3)), seed=3), 0.5)
    s = _scan(lidar, 0.5)
    dropped = ~np.isfinite(s)
    assert 0.1 < dropped.mean() < 0.3  # about lidar_dropout of the beams
    assert np.array_equal(s[~dropped], clean[~dropped])  # the other beams keep their noise draws
    assert np.array_equal(np.isfinite(_scan(lidar, 0.5)), ~dropped)  # same seed and tick, same beams
    assert not np.array_equal(np.isfinite(_scan(lidar, 0.55)), ~dropped)  # another tick, other beams
    assert np.isnan(_scan(lidar, 1.0)).all() and np.isnan(_scan(lidar, 1.95)).all()
    assert not np.isnan(_scan(lidar, 2.0)).all()  # the window is [t0, t1)


def test_fault_counts_replay_the_sensors_draws():
    f = FaultConfig(lidar_dropout=0.1, lidar_blackout=[(0.5, 1.0)], imu_blackout=[(0.0, 0.2)],
                    detector_false_positive_rate=1.5)
    counts = fault_counts(f, 7, 40, 0.05, 360)
    rng = CounterRng(7, STREAM_LIDAR_FAULT)
    nan = sum(int(np.isnan(apply_lidar_faults(np.ones(360), f, k * 0.05, rng.at(k))).sum())
              for k in range(40))
    assert counts["lidar_dropped_beams"] + 360 * counts["lidar_blackout"] == nan
    assert counts["lidar_blackout"] == 10 and counts["imu_blackout"] == 4
    assert counts["detector_false_positives"] > 0


def test_detector_blackout_and_phantoms():
    f = FaultConfig(detector_false_positive_rate=3.0, detector_blackout=[(1.0, 2.0)])
    det = ObjectDetector(DetectorConfig(), ROOM, BOX, np.zeros((0, 3)), seed=2, faults=f)
    ctx = det.CreateDefaultContext()
    det.GetInputPort("pose").FixValue(ctx, np.array([5.0, 5.0, 0.0]))
    det.GetInputPort("objects").FixValue(ctx, ObjectSet.empty())
    seen = []
    for k in range(20):
        ctx.SetTime(k * 0.05)
        seen.append(det.GetOutputPort("detections").Eval(ctx))
    phantoms = sum(len(d) for d in seen)
    assert phantoms > 20 and all((d.kinds == PHANTOM_KIND).all() and (d.truth_ids == -1).all() for d in seen)
    assert all(np.all(d.confidences <= 0.6) for d in seen)
    ctx.SetTime(1.5)
    assert len(det.GetOutputPort("detections").Eval(ctx)) == 0


def test_imu_and_odometry_blackouts_read_nan_not_zero():
    imu = Imu(ImuConfig(), seed=1, faults=FaultConfig(imu_blackout=[(0.0, 1.0)]))
    ctx = imu.CreateDefaultContext()
    imu.GetInputPort("velocity").FixValue(ctx, np.array([0.5, 0.2]))
    assert np.isnan(imu.GetOutputPort("yaw_rate").Eval(ctx)).all()
    ctx.SetTime(1.0)
    assert np.isfinite(imu.GetOutputPort("yaw_rate").Eval(ctx)).all()
    robot = DifferentialDriveRobot(RobotConfig(), 0.6, np.zeros(3), seed=1,
                                   faults=FaultConfig(odometry_blackout=[(0.0, 0.5)]))
    rctx = robot.CreateDefaultContext()
    assert np.isnan(robot.GetOutputPort("odometry").Eval(rctx)).all()


def test_fill_invalid_beams():
    deg = np.deg2rad(np.arange(8.0))  # 1° apart, not a full circle
    scan = np.array([3.0, np.nan, 2.0, 5.0, 5.0, 5.0, 5.0, 5.0])
    np.testing.assert_array_equal(fill_invalid_beams(scan, deg), [3.0, 2.0, 2.0, 5, 5, 5, 5, 5])
    wide = np.array([3.0] + [np.nan] * 6 + [4.0])
    assert np.array_equal(fill_invalid_beams(wide, deg, blocked_range=0.3)[1:7], np.full(6, 0.3))
    clean = np.array([1.0, 2.0])
    assert fill_invalid_beams(clean, deg[:2]) is clean
    assert fill_invalid_beams(np.zeros(0), np.zeros(0)).size == 0
    np.testing.assert_array_equal(fill_invalid_beams(np.array([np.nan]), np.zeros(1), 0.4), [0.4])
    # A full circle is circular: a 6-beam run across beam 0 is one sector, not two strays.
    circle = np.deg2rad(np.arange(360.0))
    ring = np.full(360, 5.0)
    ring[[357, 358, 359, 0, 1, 2]] = np.nan
    filled = fill_invalid_beams(ring, circle, blocked_range=0.3)
    assert np.array_equal(filled[[357, 358, 359, 0, 1, 2]], np.full(6, 0.3))
    ring[[357, 358, 359, 0, 1, 2]] = 5.0
    ring[[359, 0]] = np.nan  # a 2° stray across beam 0 takes its neighbours' range
    assert np.array_equal(fill_invalid_beams(ring, circle)[[359, 0]], [5.0, 5.0])


def test_governor_stops_forward_motion_in_a_blackout_but_not_for_a_stray_dropout():
    cfg = LidarConfig()
    angles = beam_angles(cfg)
    blind = np.full(cfg.beams, np.nan)
    assert safe_velocity(0.8, 0.0, blind, angles, 0.25, cfg.range_max)[0] == 0.0
    open_scan = np.full(cfg.beams, cfg.range_max)
    open_scan[[10, 200]] = np.nan
    assert safe_velocity(0.8, 0.0, open_scan, angles, 0.25, cfg.range_max) == (0.8, 0.0)
    # An invalid sector behind the robot (beams at ±180°) does not stop it driving forward...
    behind = np.full(cfg.beams, cfg.range_max)
    behind[:20] = np.nan
    assert safe_velocity(0.8, 0.0, behind, angles, 0.25, cfg.range_max) == (0.8, 0.0)
    # ...one straight ahead does.
    ahead = np.full(cfg.beams, cfg.range_max)
    ahead[170:190] = np.nan
    assert safe_velocity(0.8, 0.0, ahead, angles, 0.25, cfg.range_max)[0] < 0.05


def test_a_nan_policy_command_passes_the_shield_as_invalid_and_the_arbiter_hands_over():
    from pydrake.common.value import AbstractValue

    from orr_drake.controllers.arbiter import Arbiter
    from orr_drake.controllers.safety import SpeedGovernor
    from orr_drake.reasoning.pipeline import empty_graph

    cfg = LidarConfig()
    shield = SpeedGovernor(cfg, 0.25)
    sctx = shield.CreateDefaultContext()
    shield.GetInputPort("velocity_reference").FixValue(sctx, [np.nan, np.nan])
    shield.GetInputPort("scan").FixValue(sctx, np.full(cfg.beams, cfg.range_max))
    out = np.array(shield.GetOutputPort("velocity_reference").Eval(sctx))
    assert np.isnan(out).all()
    arbiter = Arbiter()
    actx = arbiter.CreateDefaultContext()
    arbiter.GetInputPort("policy_command").FixValue(actx, out)
    arbiter.GetInputPort("fallback_command").FixValue(actx, [0.4, 0.1])
    graph = empty_graph()
    arbiter.GetInputPort("graph").FixValue(actx, AbstractValue.Make(graph))
    arbiter.GetInputPort("policy_available").FixValue(actx, [1.0])
    np.testing.assert_allclose(arbiter.GetOutputPort("command").Eval(actx), [0.4, 0.1])


def test_policy_sees_invalid_beams_as_blocked():
    from orr_drake.objects import Tracks
    from orr_drake.policy.observation import ObservationParams, build_observation
    from orr_drake.reasoning.pipeline import empty_graph

    params = ObservationParams(goal=np.array([5.0, 0.0]), time_limit=60.0, beam_index=np.arange(4),
                               range_max=10.0, max_nodes=4, robot_radius=0.25, goal_tolerance=0.3)
    path = np.array([[0.0, 0.0], [5.0, 0.0]])
    # Four beams 90° apart: one invalid beam is a 90° sector, read as an obstacle at the robot.
    obs = build_observation(params, np.zeros(3), np.zeros(2), np.array([5.0, np.nan, np.inf, 10.0]),
                            empty_graph(), Tracks.empty(), path, 0.0)
    np.testing.assert_array_equal(obs["scan"], np.array([0.5, 0.0, 1.0, 1.0], dtype=np.float32))
    # 360 beams 1° apart: a stray invalid beam takes its nearer neighbour's range.
    fine = ObservationParams(goal=np.array([5.0, 0.0]), time_limit=60.0, beam_index=np.arange(360),
                             range_max=10.0, max_nodes=4, robot_radius=0.25, goal_tolerance=0.3)
    scan = np.full(360, 8.0)
    scan[10], scan[9], scan[11] = np.nan, 4.0, 6.0
    obs = build_observation(fine, np.zeros(3), np.zeros(2), scan, empty_graph(), Tracks.empty(), path, 0.0)
    assert obs["scan"][10] == np.float32(0.4)


def test_a_policy_that_outputs_nan_is_invalid_for_the_arbiter(tmp_path):
    from orr_drake.learning.imitation import save_policy_state
    from orr_drake.learning.train import policy_config_for
    from orr_drake.policy.networks import build_policy
    from orr_drake.policy.system import PolicySystem

    config = policy_config_for("orr", {"robot_dim": 8, "scan_beams": 90, "max_nodes": 32, "node_dim": 9})
    policy = build_policy(config)
    with torch.no_grad():
        policy.action_net.bias.fill_(float("nan"))
    save_policy_state(tmp_path / "nan.pt", config, policy)
    system = PolicySystem(tmp_path / "nan.pt", trace=False)
    ctx = system.CreateDefaultContext()
    system.GetInputPort("robot").FixValue(ctx, np.zeros(8))
    system.GetInputPort("scan").FixValue(ctx, np.ones(90))
    from pydrake.common.value import AbstractValue

    system.GetInputPort("graph_obs").FixValue(ctx, AbstractValue.Make(system.empty_graph_obs()))
    assert np.isnan(system.GetOutputPort("policy_command").Eval(ctx)).all()


@pytest.mark.parametrize("bad", [
    {"faults.lidar_dropout": 1.5}, {"faults.lidar_dropout": -0.1}, {"faults.lidar_blackout": [[5, 2]]},
    {"faults.imu_blackout": [[-1, 2]]}, {"faults.detector_false_positive_rate": 1e6},
    {"faults.odometry_blackout": [[0, float("nan")]]}, {"faults.colour": 1},
])
def test_bad_fault_settings_are_one_line_errors(bad):
    with pytest.raises(ScenarioError) as err:
        load_scenario("corridor", bad)
    assert "\n" not in str(err.value) and "faults" in str(err.value)


def test_classical_survives_a_lidar_blackout_deterministically():
    # A 10 s LiDAR blackout: the governor holds the robot instead of reading free space.
    cfg = load_scenario("indoor_dynamic", {"faults.lidar_blackout": [[3.0, 13.0]], "task.time_limit_s": 20.0})
    a = run_episode(cfg, "classical", seed=1)
    b = run_episode(cfg, "classical", seed=1)
    assert not a.collision and a.safety_stops > 0
    assert a.faults["lidar_blackout"] == 200
    assert a.trajectory_hash == b.trajectory_hash and a.faults == b.faults
    assert "faults" in a.to_json_dict() and "safety_stops" in a.to_json_dict()


def test_reversing_is_guarded_while_the_scan_is_blind():
    # In a blackout the robot must not back blindly into what it cannot see (it did: an
    # `orr` policy reversed into furniture 1.75 s into a LiDAR blackout).
    cfg = LidarConfig()
    angles = beam_angles(cfg)
    assert safe_velocity(-0.2, 0.1, np.full(cfg.beams, np.nan), angles, 0.25, cfg.range_max) == (0.0, 0.1)
    # A blind sector ahead, an obstacle 0.33 m straight behind: reversing slows to what can stop.
    scan = np.full(cfg.beams, cfg.range_max)
    scan[175:185] = np.nan
    scan[[0, 1, 2, 357, 358, 359]] = 0.33
    v, w = safe_velocity(-0.3, 0.0, scan, angles, 0.25, cfg.range_max)
    assert -0.3 < v < 0.0 and w == 0.0
    # With a clean scan reversing is left as it was (as the published results were measured).
    clean = np.full(cfg.beams, cfg.range_max)
    clean[[0, 1, 2, 357, 358, 359]] = 0.3
    assert safe_velocity(-0.3, 0.0, clean, angles, 0.25, cfg.range_max) == (-0.3, 0.0)
