"""KalmanTracker: constant-acceleration model (paper section 3.2.2), batched update,
association, track life, frames, zero-tick latency in a Simulator, bad input, a scripted
crossing of two pedestrians through the real detector, LiDAR and fusion, determinism."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from orr_drake.bench.perception import bench_tracker
from orr_drake.config import DetectorConfig, LidarConfig
from orr_drake.objects import CIRCLE, DYNAMIC, STATIC, ObjectSet, Observations, Tracks, kind_code
from orr_drake.seeding import episode_rng, tick_of
from orr_drake.systems.detector import detect
from orr_drake.systems.fusion import fuse
from orr_drake.systems.lidar import beam_angles, simulate_scan
from orr_drake.systems.tracker import (
    KalmanTracker,
    StepStats,
    TrackerParams,
    TrackState,
    associate,
    ca_process_noise,
    ca_transition,
    confirmed_tracks,
    full_covariance,
    kalman_update,
    mahalanobis2,
    observations_to_world,
    predict,
    tracker_step,
)

DT = 0.05
PARAMS = TrackerParams()


def obs(positions, velocities=None, types=DYNAMIC, sigma=0.05, conf=0.9, truth=None) -> Observations:
    p = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(p)
    return Observations(
        types=np.broadcast_to(np.asarray(types), (n,)).astype(np.int64).copy(),
        kinds=np.full(n, kind_code("pedestrian")),
        positions=p,
        velocities=np.zeros((n, 2)) if velocities is None else np.asarray(velocities, float).reshape(-1, 2),
        sizes=np.full((n, 2), 0.3),
        confidences=np.full(n, conf),
        position_sigmas=np.broadcast_to(np.asarray(sigma, float), (n,)).copy(),
        lidar_refined=np.ones(n, dtype=bool),
        truth_ids=np.arange(n) if truth is None else np.asarray(truth),
    )


def run(frames, params=PARAMS, state=None, start=0):
    """Plain-function pipeline over world-frame frames; returns the states after each tick."""
    state = TrackState.empty() if state is None else state
    out = []
    for k, f in enumerate(frames, start=start):
        state = tracker_step(state, f, k, DT, params)
        out.append(state)
    return out


# ------------------------------------------------------------------ model (section 3.2.2)


def test_prediction_is_the_papers_constant_acceleration_model():
    x = np.array([[1.0, 2.0, 0.5, -1.0, 0.2, 0.4]])
    P = np.eye(3)[None] * 0.1
    x1, _ = predict(x, P, np.zeros(1), 0.1)
    p, v, a = x[0, :2], x[0, 2:4], x[0, 4:6]
    np.testing.assert_allclose(x1[0, :2], p + v * 0.1 + 0.5 * a * 0.01)
    np.testing.assert_allclose(x1[0, 2:4], v + a * 0.1)
    np.testing.assert_allclose(x1[0, 4:6], a)


def _kron6(m3: np.ndarray) -> np.ndarray:
    return np.kron(m3, np.eye(2))


def test_per_axis_covariance_equals_the_full_6x6_filter():
    # The batched filter carries P1 with P6 = P1 (x) I2; check against the textbook 6x6 one.
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 3, 3))
    P = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(3)
    x = rng.normal(size=(5, 6))
    q = rng.uniform(0.1, 5.0, 5)
    xp, Pp = predict(x, P, q, DT)
    F6, Q6 = _kron6(ca_transition(DT)), _kron6(ca_process_noise(DT))
    for i in range(5):
        P6 = full_covariance(P[i : i + 1])[0]
        np.testing.assert_allclose(full_covariance(Pp[i : i + 1])[0], F6 @ P6 @ F6.T + q[i] * Q6, atol=1e-12)
        np.testing.assert_allclose(xp[i], F6 @ x[i], atol=1e-12)
    z = rng.normal(size=(5, 4))
    r = rng.uniform(0.001, 0.1, (5, 2))
    xu, Pu = kalman_update(xp, Pp, z, r)
    d2 = mahalanobis2(xp, Pp, z, r)
    H = np.eye(6)[:4]
    for i in range(5):
        P6 = full_covariance(Pp[i : i + 1])[0]
        R = np.diag([r[i, 0], r[i, 0], r[i, 1], r[i, 1]])
        S = H @ P6 @ H.T + R
        K = P6 @ H.T @ np.linalg.inv(S)
        y = z[i] - H @ xp[i]
        np.testing.assert_allclose(xu[i], xp[i] + K @ y, atol=1e-10)
        np.testing.assert_allclose(full_covariance(Pu[i : i + 1])[0], (np.eye(6) - K @ H) @ P6, atol=1e-10)
        assert d2[i] == pytest.approx(y @ np.linalg.solve(S, y), rel=1e-10)


def test_observations_to_world_rotates_positions_and_velocities():
    o = obs([[2.0, 0.0], [0.0, 1.0]], velocities=[[1.0, 0.0], [0.0, 0.5]])
    w = observations_to_world(o, np.array([1.0, -1.0, np.pi / 2]))
    np.testing.assert_allclose(w.positions, [[1.0, 1.0], [0.0, -1.0]], atol=1e-12)
    np.testing.assert_allclose(w.velocities, [[0.0, 1.0], [-0.5, 0.0]], atol=1e-12)
    np.testing.assert_array_equal(w.position_sigmas, o.position_sigmas)
    assert len(observations_to_world(o, np.array([0.0, np.nan, 0.0]))) == 0


# ------------------------------------------------------------------ association


def test_hungarian_beats_greedy_and_types_must_match():
    # Tracks at x=0 and x=1 (σ 1 m); observations at 0.6 and 1.8. Greedy nearest takes
    # (B, 0.6) first and leaves A with 1.8; the optimal assignment is, B-1.8.
    x = np.zeros((2, 6))
    x[1, 0] = 1.0
    P = np.broadcast_to(np.diag([1.0, 1.0, 1.0]), (2, 3, 3)).copy()
    z = np.array([[0.6, 0, 0, 0], [1.8, 0, 0, 0]], dtype=float)
    r = np.full((2, 2), 0.01)
    types = np.array([DYNAMIC, DYNAMIC])
    rows, cols = associate(x, P, types, z, r, types, PARAMS)
    assert list(zip(rows.tolist(), cols.tolist(), strict=True)) == [(0, 0), (1, 1)]
    # A static observation sitting on a dynamic track never updates it.
    rows, cols = associate(x, P, types, z, r, np.array([STATIC, DYNAMIC]), PARAMS)
    assert list(zip(rows.tolist(), cols.tolist(), strict=True)) == [(1, 1)]
    # Far outside the gate: nothing.
    tight = np.broadcast_to(np.eye(3) * 1e-3, (2, 3, 3)).copy()
    rows, _ = associate(x, tight, types, z + 5.0, r, types, PARAMS)
    assert len(rows) == 0


def test_static_detection_spawns_its_own_track_next_to_a_pedestrian():
    frames = [obs([[3.0, 0.0]], velocities=[[1.0, 0.0]]) for _ in range(3)]
    s = run(frames)[-1]
    s = tracker_step(s, obs([[3.15, 0.0]], types=STATIC, truth=[9]), 3, DT)
    assert sorted(s.types.tolist()) == [STATIC, DYNAMIC]


def test_a_step_in_velocity_keeps_the_track():
    # Simulated agents switch goals with a velocity step (0.3 -> 1.1 m/s within a tick):
    # the position gate holds the track and the velocity measurement pulls it over.
    frames, p, v = [], np.array([0.0, 0.0]), np.array([0.3, 0.0])
    for k in range(40):
        if k == 20:
            v = np.array([0.0, 1.1])
        p = p + v * DT
        frames.append(obs([p], velocities=[v]))
    states = run(frames)
    assert states[-1].ids.tolist() == [0]
    np.testing.assert_allclose(states[-1].x[0, 2:4], [0.0, 1.1], atol=0.1)


# ------------------------------------------------------------------ track life


def test_birth_confirmation_and_ids():
    o = obs([[1.0, 1.0]])
    s0 = tracker_step(TrackState.empty(), o, 0, DT)
    assert len(s0) == 1 and not s0.confirmed[0] and len(confirmed_tracks(s0, DT)) == 0
    # 2 hits in 3 ticks: a miss in between still confirms.
    s1 = tracker_step(s0, Observations.empty(), 1, DT)
    s2 = tracker_step(s1, o, 2, DT)
    t = confirmed_tracks(s2, DT)
    assert t.ids.tolist() == [0] and t.truth_ids.tolist() == [0]
    # One hit then two misses: the tentative track is dropped.
    s = tracker_step(TrackState.empty(), o, 0, DT)
    s = tracker_step(s, Observations.empty(), 1, DT)
    s = tracker_step(s, Observations.empty(), 2, DT)
    assert len(s) == 0 and s.next_id == 1
    # New objects get increasing ids; survivors keep theirs.
    states = run([obs([[0.0, 0.0]])] * 3 + [obs([[0.0, 0.0], [5.0, 5.0]], truth=[0, 1])] * 3)
    assert states[-1].ids.tolist() == [0, 1]
    assert confirmed_tracks(states[-1], DT).ids.tolist() == [0, 1]


def test_dynamic_tracks_expire_after_a_second_static_ones_are_remembered():
    seen = [obs([[2.0, 0.0], [4.0, 1.0]], types=[DYNAMIC, STATIC], truth=[1, 2])] * 5
    states = run(seen)
    s = states[-1]
    assert confirmed_tracks(s, DT).truth_ids.tolist() == [1, 2]
    lost = run([Observations.empty()] * 600, state=s, start=5)  # 30 s unseen
    by_time = {round((k + 1) * DT, 2): confirmed_tracks(st, DT) for k, st in enumerate(lost)}
    assert 1 in by_time[0.95].truth_ids.tolist()  # still coasting under 1 s
    assert by_time[1.1].truth_ids.tolist() == [2]  # the pedestrian is gone after ~1 s
    furniture = by_time[30.0]
    assert furniture.truth_ids.tolist() == [2]
    np.testing.assert_allclose(furniture.positions[0], [4.0, 1.0], atol=1e-6)
    assert 0.0 < furniture.confidences[0] < by_time[1.1].confidences[0]  # memory fades
    np.testing.assert_array_equal(furniture.velocities, [[0.0, 0.0]])  # furniture does not move


def test_coasting_acceleration_fades():
    # A track accelerating at 1 m/s² goes unseen: its acceleration decays by exp(-dt/τ)
    # per tick, so the coast tends to constant velocity instead of a quadratic runaway.
    frames = [obs([[0.5 * 1.0 * (k * DT) ** 2, 0.0]], velocities=[[k * DT, 0.0]]) for k in range(30)]
    s = run(frames)[-1]
    a0 = s.x[0, 4]
    assert a0 > 0.5
    s1 = tracker_step(s, Observations.empty(), 30, DT)
    assert s1.x[0, 4] == pytest.approx(a0 * np.exp(-DT / PARAMS.coast_accel_decay_s))


# ------------------------------------------------------------------ bad input and scale


def test_zero_observations_nan_and_bad_pose():
    s = run([Observations.empty()] * 3)[-1]
    t = confirmed_tracks(s, DT)
    assert isinstance(t, Tracks) and len(t) == 0 and t.covariances.shape == (0, 6, 6)
    good = run([obs([[1.0, 2.0]])] * 3)[-1]
    bad = obs([[1.02, 2.0], [np.nan, 0.0]], truth=[0, 5])
    w = observations_to_world(bad, np.zeros(3))
    assert w.truth_ids.tolist() == [0]
    s = tracker_step(good, w, 3, DT)
    assert np.isfinite(s.x).all() and s.ids.tolist() == [0]
    # Straight into the step, a NaN row is dropped too rather than poisoning the filter.
    s = tracker_step(good, bad, 3, DT)
    assert np.isfinite(s.x).all() and np.isfinite(s.P).all() and s.ids.tolist() == [0]
    # A NaN pose estimate: nothing can be placed in the world; tracks only predict.
    s = tracker_step(good, observations_to_world(bad, np.array([np.nan, 0, 0])), 3, DT)
    assert s.ids.tolist() == [0] and s.last_seen[0] == 2


def test_three_hundred_objects():
    rng = np.random.default_rng(5)
    grid = np.stack(np.meshgrid(np.arange(20), np.arange(15)), -1).reshape(-1, 2) * 1.5
    vel = rng.uniform(-1, 1, (300, 2))
    frames = []
    for k in range(6):
        p = grid + vel * k * DT + 0.05 * rng.standard_normal((300, 2))
        frames.append(obs(p, velocities=vel + 0.1 * rng.standard_normal((300, 2)), truth=np.arange(300)))
    s = run(frames)[-1]
    t = confirmed_tracks(s, DT)
    assert len(t) == 300 and sorted(t.truth_ids.tolist()) == list(range(300))
    assert len(np.unique(t.ids)) == 300 and np.isfinite(t.covariances).all()


# ------------------------------------------------------------------ scripted crossing


def crossing(seed: int = 0, ticks: int = 100):
    """Two pedestrians walking straight at 1 m/s on lines 90° apart, crossing at the same
    point at the same time 5 m in front of a robot at (1, -2) facing 0.5 rad; typed
    detections by the real detector (default noise and 5 % misses, occlusion included),
    a real LiDAR scan, fusion; everything the tracker sees comes through those."""
    pose = np.array([1.0, -2.0, 0.5])
    heading = np.array([np.cos(pose[2]), np.sin(pose[2])])
    c = pose[:2] + 5.0 * heading
    dirs = np.array([[np.cos(pose[2] + a), np.sin(pose[2] + a)] for a in (np.pi / 4, -np.pi / 4)])
    det_cfg, lidar_cfg = DetectorConfig(), LidarConfig()
    angles = beam_angles(lidar_cfg)
    truth, raw, fused = [], [], []
    for k in range(ticks):
        t = k * DT
        pos = c + (t - 2.5) * dirs
        objs = ObjectSet(np.array([101, 102]), np.full(2, DYNAMIC), np.full(2, kind_code("pedestrian")),
                         np.full(2, CIRCLE), pos, dirs.copy(), np.zeros((2, 2)), np.full((2, 2), 0.3))
        rng = episode_rng(seed, 99, k)
        d = detect(pose, objs, det_cfg, 800.0, None, (np.zeros((0, 4)), np.zeros((0, 3))), rng)
        scan = simulate_scan(pose, lidar_cfg, None, np.zeros((0, 4)), objs.dynamic_circles(), rng)
        truth.append(dict(zip([101, 102], pos, strict=True)))
        raw.append(d)
        fused.append(fuse(d, scan, angles, lidar_cfg, det_cfg))
    return pose, truth, raw, fused


def _world(p_robot: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return pose[:2] + p_robot @ np.array([[c, s], [-s, c]])


def test_crossing_pedestrians_keep_identities_and_beat_raw_detections():
    pose, truth, raw, fused = crossing()
    states = run([observations_to_world(f, pose) for f in fused])
    pairs = set()
    track_err, raw_err = [], []
    for k, s in enumerate(states):
        t = confirmed_tracks(s, DT)
        for tid, truth_id, p in zip(t.ids, t.truth_ids, t.positions, strict=True):
            pairs.add((int(truth_id), int(tid)))
            track_err.append(np.linalg.norm(p - truth[k][int(truth_id)]))
        for truth_id, p in zip(raw[k].truth_ids, _world(raw[k].positions, pose), strict=True):
            raw_err.append(np.linalg.norm(p - truth[k][int(truth_id)]))
        if k >= 5:
            assert sorted(t.truth_ids.tolist()) == [101, 102], k  # both held, crossing included
    # One track per pedestrian and one pedestrian per track, from start to end.
    truths = [a for a, _ in pairs]
    tracks = [b for _, b in pairs]
    assert len(pairs) == 2 and len(set(truths)) == 2 and len(set(tracks)) == 2, pairs
    track_rmse = np.sqrt(np.mean(np.square(track_err)))
    raw_rmse = np.sqrt(np.mean(np.square(raw_err)))
    print(f"crossing: track RMSE {track_rmse:.4f} m vs raw detections {raw_rmse:.4f} m")
    assert track_rmse < 0.7 * raw_rmse


def test_crossing_is_deterministic():
    # The whole chain (detector, LiDAR, fusion, tracker) twice from the same seed.
    runs = []
    for _ in range(2):
        pose, _, _, fused = crossing(seed=7)
        runs.append(run([observations_to_world(f, pose) for f in fused]))
    for sa, sb in zip(*runs, strict=True):
        for f in dataclasses.fields(TrackState):
            assert np.array_equal(getattr(sa, f.name), getattr(sb, f.name)), f.name


# ------------------------------------------------------------------ the LeafSystem


class _Script(LeafSystem):
    """Plays back one Observations value per tick."""

    def __init__(self, frames: list[Observations]) -> None:
        super().__init__()
        self._frames = frames
        self.DeclareAbstractOutputPort("observations", lambda: AbstractValue.Make(Observations.empty()),
                                       self._calc)

    def _calc(self, context: Context, out: AbstractValue) -> None:
        out.set_value(self._frames[min(tick_of(context.get_time(), DT), len(self._frames) - 1)])


def test_system_in_a_simulator_has_zero_tick_latency():
    pose, _, _, fused = crossing(seed=3, ticks=40)
    builder = DiagramBuilder()
    src = builder.AddSystem(_Script(fused))
    tracker = builder.AddNamedSystem("tracker", KalmanTracker(DT))
    pose_src = builder.AddSystem(ConstantVectorSource(pose))
    builder.Connect(src.get_output_port(0), tracker.GetInputPort("observations"))
    builder.Connect(pose_src.get_output_port(), tracker.GetInputPort("pose_estimate"))
    sim = Simulator(builder.Build())
    sim.Initialize()
    tctx = tracker.GetMyContextFromRoot(sim.get_context())
    expected = run([observations_to_world(f, pose) for f in fused])
    out = tracker.GetOutputPort("tracks")
    for k in range(40):
        sim.AdvanceTo(k * DT)
        t = out.Eval(tctx)
        want = confirmed_tracks(expected[k], DT)
        # Tracks at tick k already contain the observations of tick k.
        np.testing.assert_array_equal(t.ids, want.ids)
        np.testing.assert_array_equal(t.positions, want.positions)
        np.testing.assert_array_equal(t.covariances, want.covariances)
    # The update stores exactly what the output showed; evaluating again after it does
    # not apply the same observations twice.
    before = out.Eval(tctx)
    scratch = tracker.CreateDefaultContext()
    tracker.CalcForcedUnrestrictedUpdate(tctx, scratch.get_mutable_state())
    stored = scratch.get_abstract_state(0).get_value()
    np.testing.assert_array_equal(confirmed_tracks(stored, DT).positions, before.positions)
    tctx.SetAbstractState(0, stored)
    np.testing.assert_array_equal(out.Eval(tctx).positions, before.positions)


def test_system_ports_and_fixed_inputs():
    tracker = KalmanTracker(DT)
    ctx = tracker.CreateDefaultContext()
    assert tracker.GetInputPort("pose_estimate").size() == 3
    tracker.GetInputPort("pose_estimate").FixValue(ctx, np.array([0.0, 0.0, np.pi]))
    tracker.GetInputPort("observations").FixValue(ctx, obs([[2.0, 0.0]], velocities=[[1.0, 0.0]]))
    scratch = tracker.CreateDefaultContext()
    for k in range(3):
        ctx.SetTime(k * DT)
        tracker.CalcForcedUnrestrictedUpdate(ctx, scratch.get_mutable_state())
        ctx.SetAbstractState(0, scratch.get_abstract_state(0).get_value())
    t = tracker.GetOutputPort("tracks").Eval(ctx)
    assert isinstance(t, Tracks) and t.ids.tolist() == [0]
    np.testing.assert_allclose(t.positions[0], [-2.0, 0.0], atol=0.1)  # robot faces -x
    assert t.velocities[0, 0] < -0.5
    assert len(tracker.track_state(ctx)) == 1


def test_step_stats_and_bench_helper():
    st = StepStats()
    s = run([obs([[0.0, 0.0]])] * 2)[-1]
    tracker_step(s, obs([[0.01, 0.0], [3.0, 3.0]]), 2, DT, PARAMS, st)
    assert st.matched == 1 and st.born == 1 and st.pairs == [(0, 0)]
    b = bench_tracker(10, ticks=20)
    assert b["confirmed_tracks"] == 10 and b["median_ms"] > 0 and b["p90_ms"] >= b["median_ms"]


def test_detector_fusion_tracker_in_the_navigation_world():
    # The real world + sensors (indoor_dynamic, seed 3) with SensorFusion and KalmanTracker
    # wired as the lead's diagram will; the robot turns on the spot so objects enter and
    # leave the 87° field of view.
    from orr_drake.config import load_scenario
    from orr_drake.diagram import add_world_and_sensors
    from orr_drake.plants.layout import generate_layout
    from orr_drake.systems.fusion import SensorFusion

    cfg = load_scenario("indoor_dynamic")
    layout = generate_layout(cfg, 3)
    builder = DiagramBuilder()
    sy = add_world_and_sensors(builder, layout)
    fusion = builder.AddNamedSystem("fusion", SensorFusion(cfg.sensors.lidar, cfg.sensors.detector))
    tracker = builder.AddNamedSystem("tracker", KalmanTracker(cfg.control_period_s))
    cmd = builder.AddSystem(ConstantVectorSource(np.array([0.0, 0.6])))
    c = builder.Connect
    c(cmd.get_output_port(), sy["robot"].GetInputPort("command"))
    c(sy["detector"].GetOutputPort("detections"), fusion.GetInputPort("detections"))
    c(sy["lidar"].GetOutputPort("scan"), fusion.GetInputPort("scan"))
    c(fusion.GetOutputPort("observations"), tracker.GetInputPort("observations"))
    c(sy["robot"].GetOutputPort("pose"), tracker.GetInputPort("pose_estimate"))
    sim = Simulator(builder.Build())
    sim.Initialize()
    ctx = sim.get_context()
    world, robot, det = sy["world"], sy["robot"], sy["detector"]
    err = {STATIC: [], DYNAMIC: []}
    raw = []
    for k in range(1, 121):
        sim.AdvanceTo(k * cfg.control_period_s)
        objs = world.GetOutputPort("objects").Eval(world.GetMyContextFromRoot(ctx))
        row = {int(i): j for j, i in enumerate(objs.ids)}
        tracks = tracker.GetOutputPort("tracks").Eval(tracker.GetMyContextFromRoot(ctx))
        for ty, tid, p in zip(tracks.types, tracks.truth_ids, tracks.positions, strict=True):
            err[int(ty)].append(np.linalg.norm(p - objs.positions[row[int(tid)]]))
        d = det.GetOutputPort("detections").Eval(det.GetMyContextFromRoot(ctx))
        pose = robot.GetOutputPort("pose").Eval(robot.GetMyContextFromRoot(ctx))
        for tid, p in zip(d.truth_ids, _world(d.positions, pose), strict=True):
            raw.append(np.linalg.norm(p - objs.positions[row[int(tid)]]))
    rmse = {ty: np.sqrt(np.mean(np.square(e))) for ty, e in err.items()}
    raw_rmse = np.sqrt(np.mean(np.square(raw)))
    print(f"navigation world: track RMSE static {rmse[STATIC]:.3f} m, dynamic {rmse[DYNAMIC]:.3f} m; "
          f"raw detections {raw_rmse:.3f} m")
    assert len(err[STATIC]) > 500 and len(err[DYNAMIC]) > 20
    assert rmse[STATIC] < 0.5 * raw_rmse, (rmse, raw_rmse)  # furniture: remembered and precise
    assert rmse[DYNAMIC] < raw_rmse, (rmse, raw_rmse)  # coasting tracks of pedestrians included
