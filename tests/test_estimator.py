"""Tests of the robot state estimator (EKF: odometry + IMU, LiDAR against the map)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, Context, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from orr_drake.bench.perception import bench_estimator
from orr_drake.config import LidarConfig, RobotConfig, load_scenario
from orr_drake.diagram import add_world_and_sensors
from orr_drake.plants.layout import Layout, generate_layout
from orr_drake.plants.robot import integrate_arc, step_robot, wrap_angle
from orr_drake.systems.estimator import (
    EstimatorNoise,
    RobotStateEstimator,
    StaticMap,
    beam_subset,
    ekf_predict,
    ekf_step,
    initial_posterior,
    lidar_correct,
    range_jacobian,
)
from orr_drake.systems.lidar import beam_angles, simulate_scan

DT = 0.05
NOISE_FREE = {"sensors.lidar.sigma": 0.0, "sensors.imu.drift_deg_s": 0.0,
              "sensors.imu.noise_deg_s": 0.0, "robot.odometry_sigma": 0.0}
MIXED_NOISE = {"sensors.imu.drift_deg_s": 0.05, "sensors.lidar.sigma": 0.1}


# ---------------------------------------------------------------- prediction

def _drive(command: np.ndarray, ticks: int, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ground truth of the robot plant: poses (ticks+1, 3) and wheel speeds (ticks+1, 2)."""
    cfg = RobotConfig()
    x = np.zeros(7)
    x[:3] = start
    poses, wheels = [x[:3].copy()], [x[5:7].copy()]
    for _ in range(ticks):
        x = step_robot(x, command, cfg, 0.6, DT)
        poses.append(x[:3].copy())
        wheels.append(x[5:7].copy())
    return np.array(poses), np.array(wheels)


def _dead_reckon(start: np.ndarray, wheels: np.ndarray, gyro: np.ndarray, noise: EstimatorNoise):
    mean, cov = initial_posterior(start, noise)
    out = [mean]
    for k in range(1, len(wheels)):
        mean, cov = ekf_predict(mean, cov, wheels[k], gyro[k], noise, DT)
        out.append(mean)
    return np.array(out), cov


@pytest.mark.parametrize("command", [(0.8, 0.0), (0.6, 0.8)], ids=["line", "arc"])
def test_prediction_follows_the_plant(command: tuple[float, float]) -> None:
    # Accelerating from rest: the pose integrates the mean of the old and new velocity;
    # a filter using only the new one would be ~1 cm off after the ramp.
    start = np.array([1.0, 2.0, 0.3])
    poses, wheels = _drive(np.array(command), 60, start)
    noise = EstimatorNoise(odometry_rel=0.0, bias_prior=1e-6, gyro_sigma=1e-4)
    est, cov = _dead_reckon(start, wheels, wheels[:, 1], noise)
    err = np.hypot(*(est[:, :2] - poses[:, :2]).T)
    assert err.max() < 1e-3
    assert np.abs(wrap_angle(est[:, 2] - poses[:, 2])).max() < 1e-3
    assert np.allclose(est[-1, 3:5], command, atol=1e-3)
    # Hand check of the geometry: straight line along theta, or a circle of radius v / w.
    v, w = command
    if w == 0.0:
        lateral = -(poses[-1, 0] - start[0]) * np.sin(start[2]) + (poses[-1, 1] - start[1]) * np.cos(start[2])
        assert abs(lateral) < 1e-9
    else:
        # Once at speed the path is a circle of radius v / w (circumradius of 3 points).
        a, b, c = est[-30, :2], est[-15, :2], est[-1, :2]
        ab, bc, ca = np.hypot(*(b - a)), np.hypot(*(c - b)), np.hypot(*(a - c))
        area = 0.5 * abs((b - a)[0] * (c - a)[1] - (b - a)[1] * (c - a)[0])
        assert np.isclose(ab * bc * ca / (4 * area), v / w, rtol=1e-3)
    # Dead reckoning only grows the uncertainty.
    assert cov[0, 0] > initial_posterior(start, noise)[1][0, 0]


def test_gyro_bias_is_estimated() -> None:
    bias = np.deg2rad(0.05)
    start = np.array([0.0, 0.0, 0.0])
    poses, wheels = _drive(np.array([0.5, 0.4]), 600, start)
    noise = EstimatorNoise(odometry_rel=0.01, gyro_sigma=np.deg2rad(0.05), bias_prior=np.deg2rad(0.1))
    est, _ = _dead_reckon(start, wheels, wheels[:, 1] + bias, noise)
    assert abs(est[-1, 5] - bias) < 0.2 * bias
    # 30 s of uncorrected drift would be 1.5 deg; the bias state keeps it far below.
    assert abs(wrap_angle(est[-1, 2] - poses[-1, 2])) < np.deg2rad(0.2)


def test_prediction_skips_faulty_inputs_and_inflates() -> None:
    noise = EstimatorNoise()
    mean, cov = initial_posterior(np.array([1.0, 1.0, 0.0]), noise)
    mean[3] = 0.5
    good_m, good_c = ekf_predict(mean, cov, np.array([0.5, 0.0]), 0.0, noise, DT)
    for odo, yaw in (([np.nan, 0.0], 0.0), ([0.5, 0.0], np.nan), ([np.inf, 1e300], np.nan)):
        m, c = ekf_predict(mean, cov, np.array(odo), yaw, noise, DT)
        assert np.all(np.isfinite(m)) and np.all(np.isfinite(c))
        assert np.trace(c[:3, :3]) > np.trace(good_c[:3, :3])
        assert np.hypot(*(m[:2] - good_m[:2])) < 0.01  # keeps driving at the old velocity


# ---------------------------------------------------------------- map correction

ROOM = (6.0, 5.0)
BOXES = np.array([[1.0, 3.5, 2.0, 4.2], [4.2, 0.6, 5.0, 1.6]])
CIRCLES = np.array([[4.5, 3.8, 0.3], [1.2, 1.0, 0.25]])
LIDAR = LidarConfig(beams=360, range_max=10.0, sigma=0.02)
MAP = StaticMap(ROOM, BOXES, CIRCLES, LIDAR.range_min, LIDAR.range_max)


def _subset(n: int = 36) -> tuple[np.ndarray, np.ndarray]:
    idx = beam_subset(LIDAR, n)
    return idx, beam_angles(LIDAR)[idx]


def test_range_jacobian_matches_hand_computation() -> None:
    pose = np.array([2.0, 2.5, 0.2])
    angles = np.array([-0.2, np.pi / 2 - 0.2, -0.2 + 0.3])  # +x wall head-on, +y wall, tilted
    h, jac, ok = range_jacobian(pose, angles, MAP)
    assert np.allclose(h[:2], [4.0, 2.5])
    assert np.allclose(jac[0], [-1.0, 0.0, 0.0], atol=1e-6)
    assert np.allclose(jac[1], [0.0, -1.0, 0.0], atol=1e-6)
    # Wall x = 6 at 0.3 rad off its normal: r = 4 / cos(a), dr/dtheta = r tan(a).
    a = 0.3
    assert np.isclose(h[2], 4.0 / np.cos(a))
    assert np.allclose(jac[2], [-1.0 / np.cos(a), 0.0, h[2] * np.tan(a)], rtol=1e-3)
    assert ok.all()


def test_range_jacobian_flags_edges_and_grazing() -> None:
    # Beams passing 0.5 mm beside a box edge: a nudged cast lands on the box.
    pose = np.array([0.5, 3.5 - 0.0005, 0.0])
    h, _, ok = range_jacobian(pose, np.array([0.0]), MAP)
    assert h[0] == pytest.approx(5.5) and not ok[0]
    pose = np.array([1.0 - 0.0005, 2.0, np.pi / 2])
    h, _, ok = range_jacobian(pose, np.array([0.0]), MAP)
    assert h[0] == pytest.approx(3.0) and not ok[0]
    # Grazing the wall y = 0 at 80 degrees from its normal.
    h, _, ok = range_jacobian(np.array([1.0, 0.3, 0.0]), np.array([-np.deg2rad(10.0)]), MAP)
    assert h[0] == pytest.approx(0.3 / np.sin(np.deg2rad(10.0))) and not ok[0]


def test_map_correction_pulls_offset_pose_to_truth() -> None:
    truth = np.array([3.0, 2.4, 0.4])
    idx, angles = _subset()
    noise = EstimatorNoise(lidar_sigma=0.02)
    rng = np.random.default_rng(3)
    scan = simulate_scan(truth, LIDAR, ROOM, BOXES, CIRCLES, rng)
    mean, cov = initial_posterior(truth, noise)
    offset = np.array([0.25, -0.2, np.deg2rad(4.0)])
    mean[:3] += offset
    cov[:3, :3] = np.diag(offset**2)
    new_mean, new_cov, info = lidar_correct(mean, cov, scan[idx], angles, MAP, noise)
    assert info.applied and info.accepted >= 10
    assert np.hypot(*(new_mean[:2] - truth[:2])) < 0.03
    assert abs(wrap_angle(new_mean[2] - truth[2])) < np.deg2rad(0.5)
    assert np.trace(new_cov[:3, :3]) < 0.1 * np.trace(cov[:3, :3])


def test_overconfident_filter_recovers() -> None:
    # Offset far outside its covariance: the gates reject most beams, the covariance is
    # inflated until they open, then the pose converges.
    truth = np.array([3.0, 2.4, -2.0])
    idx, angles = _subset()
    noise = EstimatorNoise(lidar_sigma=0.02)
    mean, cov = initial_posterior(truth, noise)
    mean[:3] += [0.3, 0.25, np.deg2rad(5.0)]
    inflated = False
    for k in range(15):
        scan = simulate_scan(truth, LIDAR, ROOM, BOXES, CIRCLES, np.random.default_rng(k))
        mean, cov, info = ekf_step(mean, cov, np.zeros(2), 0.0, scan, idx, angles, MAP, noise, DT)
        inflated |= info.inflated
    assert inflated
    assert np.hypot(*(mean[:2] - truth[:2])) < 0.02
    assert abs(wrap_angle(mean[2] - truth[2])) < np.deg2rad(0.5)


def test_unmapped_obstacles_are_gated_out() -> None:
    truth = np.array([3.0, 2.4, 0.0])
    idx, angles = _subset(45)
    noise = EstimatorNoise(lidar_sigma=0.02)
    # Three pedestrians close around the robot, not in the map.
    people = np.array([[3.8, 2.4, 0.25], [3.0, 3.3, 0.25], [2.2, 1.8, 0.25]])
    scan = simulate_scan(truth, LIDAR, ROOM, BOXES, np.vstack([CIRCLES, people]), np.random.default_rng(1))
    mean, cov = initial_posterior(truth, noise)
    cov[:3, :3] = np.diag([0.05, 0.05, 0.02]) ** 2
    new_mean, _, info = lidar_correct(mean, cov, scan[idx], angles, MAP, noise)
    assert info.accepted < info.usable - 3  # the beams on the people were rejected
    assert np.hypot(*(new_mean[:2] - truth[:2])) < 0.01
    assert abs(new_mean[2] - truth[2]) < np.deg2rad(0.3)


def test_correction_ignores_nan_beams_and_empty_scans() -> None:
    truth = np.array([3.0, 2.4, 0.4])
    idx, angles = _subset()
    noise = EstimatorNoise()
    scan = simulate_scan(truth, LIDAR, ROOM, BOXES, CIRCLES)
    mean, cov = initial_posterior(truth, noise)
    bad = scan.copy()
    bad[idx[::2]] = np.nan
    m, _, info = lidar_correct(mean, cov, bad[idx], angles, MAP, noise)
    assert info.applied and info.usable <= len(idx) // 2 + 1
    assert np.hypot(*(m[:2] - truth[:2])) < 0.01
    for scan_in in (np.full(360, np.nan), None, np.zeros(3)):
        m, c, info = ekf_step(mean, cov, np.zeros(2), 0.0, scan_in, idx, angles, MAP, noise, DT)
        assert not info.applied and np.all(np.isfinite(m)) and np.all(np.isfinite(c))
        assert np.trace(c[:3, :3]) > np.trace(cov[:3, :3])


# ---------------------------------------------------------------- the LeafSystem

@pytest.fixture(scope="module")
def layout() -> Layout:
    return generate_layout(load_scenario("indoor_dynamic"), 0)


def _fixed(est: RobotStateEstimator, odo, yaw, scan) -> Context:
    ctx = est.CreateDefaultContext()
    est.GetInputPort("odometry").FixValue(ctx, np.asarray(odo, dtype=float))
    est.GetInputPort("yaw_rate").FixValue(ctx, np.asarray([yaw], dtype=float))
    est.GetInputPort("scan").FixValue(ctx, np.asarray(scan, dtype=float))
    return ctx


def test_system_ports_and_zero_latency(layout: Layout) -> None:
    est = RobotStateEstimator(layout, DT)
    names_in = [est.get_input_port(i).get_name() for i in range(est.num_input_ports())]
    names_out = [est.get_output_port(i).get_name() for i in range(est.num_output_ports())]
    assert names_in == ["odometry", "yaw_rate", "scan"]
    assert names_out == ["pose_estimate", "velocity_estimate", "pose_covariance"]
    lidar = layout.scenario.sensors.lidar
    # First tick of a start from rest at the motors' acceleration: v, w go 0 -> 0.1 and
    # the pose moves along the mean of old and new velocity.
    truth = integrate_arc(layout.start, 0.05, 0.05, DT)
    scan = simulate_scan(truth, lidar, layout.size, layout.boxes, layout.circles)
    ctx = _fixed(est, [0.1, 0.1], 0.1, scan)
    pose = est.GetOutputPort("pose_estimate").Eval(ctx).copy()
    vel = est.GetOutputPort("velocity_estimate").Eval(ctx)
    cov = est.GetOutputPort("pose_covariance").Eval(ctx).reshape(3, 3)
    # The output already reflects this tick's inputs, ...
    assert np.allclose(vel, [0.1, 0.1], atol=0.005)
    assert np.hypot(*(pose[:2] - truth[:2])) < 1e-3
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
    # ... and the update stores exactly that posterior.
    xd = est.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector().get_value()
    assert np.array_equal(xd[:3], pose)


def test_system_survives_bad_inputs(layout: Layout) -> None:
    est = RobotStateEstimator(layout, DT)
    beams = layout.scenario.sensors.lidar.beams
    lidar = layout.scenario.sensors.lidar
    scan = simulate_scan(layout.start, lidar, layout.size, layout.boxes, layout.circles)

    def run(odo, yaw, sc) -> tuple[np.ndarray, np.ndarray]:
        ctx = _fixed(est, odo, yaw, sc)
        for _ in range(3):
            ctx.SetDiscreteState(est.EvalUniquePeriodicDiscreteUpdate(ctx))
        return est.GetOutputPort("pose_estimate").Eval(ctx), est.GetOutputPort("pose_covariance").Eval(ctx)

    _, good = run([0.0, 0.0], 0.0, scan)
    for odo, yaw, sc in (
        ([np.nan, np.nan], np.nan, np.full(beams, np.nan)),
        ([np.nan, 0.0], 0.0, scan),
        ([0.0, 0.0], np.inf, np.where(np.arange(beams) % 3 == 0, np.nan, scan)),
        ([0.0, 0.0], 0.0, np.full(beams, np.inf)),
    ):
        pose, cov = run(odo, yaw, sc)
        assert np.all(np.isfinite(pose)) and np.all(np.isfinite(cov))
        assert np.hypot(*(pose[:2] - layout.start[:2])) < 0.05
        assert cov[0] > good[0] and cov[8] > good[8]  # every fault widens the covariance
    # Unconnected inputs read as missing measurements.
    ctx = est.CreateDefaultContext()
    assert np.all(np.isfinite(est.GetOutputPort("pose_estimate").Eval(ctx)))


def test_system_is_deterministic(layout: Layout) -> None:
    lidar = layout.scenario.sensors.lidar
    scan = simulate_scan(layout.start + [0.01, 0.0, 0.0], lidar, layout.size, layout.boxes, layout.circles,
                         np.random.default_rng(0))
    outs = []
    for _ in range(2):
        est = RobotStateEstimator(layout, DT)
        ctx = _fixed(est, [0.3, -0.2], -0.19, scan)
        for _ in range(5):
            ctx.SetDiscreteState(est.EvalUniquePeriodicDiscreteUpdate(ctx))
        outs.append(np.concatenate([est.get_output_port(i).Eval(ctx) for i in range(3)]))
    assert np.array_equal(outs[0], outs[1])


# ---------------------------------------------------------------- closed loop accuracy

def wander_command(scan: np.ndarray, angles: np.ndarray, radius: float = 0.25,
                   v_max: float = 0.7, w_max: float = 1.2) -> np.ndarray:
    """Reactive wanderer: head for the most open direction (a corridor of the robot's
    width), preferring small turns, slowing down as the corridor ahead shortens."""
    px, py = scan * np.cos(angles), scan * np.sin(angles)
    cand = np.deg2rad(np.arange(-180, 180, 5))
    c, s = np.cos(cand)[:, None], np.sin(cand)[:, None]
    lon = c * px + s * py
    lat = -s * px + c * py
    free = np.where((lon > 0) & (np.abs(lat) < radius + 0.15), lon, 10.0).min(axis=1)
    best = cand[np.argmax(np.minimum(free, 3.0) - 0.4 * np.abs(cand))]
    front = free[len(cand) // 2]
    v = v_max * np.clip((front - 0.5) / 1.5, 0.0, 1.0) * max(np.cos(best), 0.0)
    return np.array([v, float(np.clip(2.0 * best, -w_max, w_max))])


class Wanderer(LeafSystem):
    """Drives around on the LiDAR scan alone (test controller: keeps moving for a long
    time in a furnished room without colliding)."""

    def __init__(self, lidar: LidarConfig) -> None:
        super().__init__()
        self._angles = beam_angles(lidar)
        self._scan = self.DeclareVectorInputPort("scan", lidar.beams)
        self.DeclareVectorOutputPort("command", 2, self._calc)

    def _calc(self, context: Context, output: BasicVector) -> None:
        output.SetFromVector(wander_command(np.asarray(self._scan.Eval(context)), self._angles))


def pose_errors(overrides: dict, seed: int, duration: float, use_scan: bool = True) -> dict[str, float]:
    """Drive the wanderer on ``indoor_dynamic`` and compare the estimate with the truth.

    Returns position (m) and heading (deg) errors: median, max and at the end, plus the
    path length (m) and the monitor status (0 running: no collision, goal or timeout).
    """
    cfg = load_scenario("indoor_dynamic", overrides)
    layout = generate_layout(cfg, seed)
    dt = cfg.control_period_s
    builder = DiagramBuilder()
    sys = add_world_and_sensors(builder, layout)
    est = builder.AddNamedSystem("estimator", RobotStateEstimator(layout, dt))
    wanderer = builder.AddNamedSystem("wanderer", Wanderer(cfg.sensors.lidar))
    builder.Connect(sys["lidar"].GetOutputPort("scan"), wanderer.get_input_port())
    builder.Connect(wanderer.GetOutputPort("command"), sys["robot"].GetInputPort("command"))
    builder.Connect(sys["robot"].GetOutputPort("odometry"), est.GetInputPort("odometry"))
    builder.Connect(sys["imu"].GetOutputPort("yaw_rate"), est.GetInputPort("yaw_rate"))
    if use_scan:
        builder.Connect(sys["lidar"].GetOutputPort("scan"), est.GetInputPort("scan"))
    truth_log = LogVectorOutput(sys["robot"].GetOutputPort("pose"), builder, dt)
    est_log = LogVectorOutput(est.GetOutputPort("pose_estimate"), builder, dt)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(duration)
    ctx = sim.get_context()
    truth, guess = truth_log.FindLog(ctx).data(), est_log.FindLog(ctx).data()
    pos = np.hypot(*(truth[:2] - guess[:2]))
    head = np.rad2deg(np.abs(wrap_angle(truth[2] - guess[2])))
    status = sys["monitor"].GetOutputPort("status").Eval(sys["monitor"].GetMyContextFromRoot(ctx))
    return {"pos_median": float(np.median(pos)), "pos_max": float(pos.max()), "pos_end": float(pos[-1]),
            "head_median": float(np.median(head)), "head_max": float(head.max()),
            "head_end": float(head[-1]), "path": float(np.sum(np.hypot(*np.diff(truth[:2], axis=1)))),
            "status": float(status[0]), "trajectory": np.vstack([truth, guess])}


@pytest.mark.parametrize("name, overrides", [("noise_free", NOISE_FREE), ("mixed_noise", MIXED_NOISE)])
def test_pose_accuracy_on_indoor_dynamic(name: str, overrides: dict) -> None:
    # The target: <= 0.10 m and <= 2 deg at the end of a long episode.
    for seed in (0, 1, 2):
        e = pose_errors(overrides, seed, 40.0)
        assert e["path"] > 10.0, "the test drive must cover ground"
        assert e["pos_end"] <= 0.10 and e["head_end"] <= 2.0, (name, seed, e)
        assert e["pos_max"] <= 0.10 and e["head_max"] <= 2.0, (name, seed, e)
        assert e["pos_median"] <= 0.03, (name, seed, e)


def test_closed_loop_is_deterministic() -> None:
    a = pose_errors(MIXED_NOISE, 4, 5.0)["trajectory"]
    b = pose_errors(MIXED_NOISE, 4, 5.0)["trajectory"]
    assert np.array_equal(a, b)


def test_bench_estimator_runs() -> None:
    out = bench_estimator(20)
    assert out["ticks"] == 20 and 0 < out["median_ms"] <= out["p90_ms"]
