"""LiDAR-only objects (systems.scan_segments): segments of the returns the map does not
explain, their tracking, and their use by the evasion (controllers.evasion.scan_movers)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from orr_drake.config import load_scenario
from orr_drake.controllers.evasion import EvasionGuard, evasive_command, predicted_gap, scan_movers
from orr_drake.controllers.separation import scan_proxies
from orr_drake.objects import DYNAMIC, Observations, Tracks, kind_code
from orr_drake.plants.layout import generate_layout
from orr_drake.systems.lidar import beam_angles, simulate_scan
from orr_drake.systems.scan_segments import (
    ScanSegmenter,
    scan_segments,
    scan_tracker_params,
    segment_bounds,
    unexplained_returns,
)
from orr_drake.systems.tracker import KalmanTracker

SCENE = "examples/scenarios/blind_crowd.yaml"


@pytest.fixture(scope="module")
def hall():
    cfg = load_scenario(SCENE, {"sensors.lidar.sigma": 0.0})
    return cfg, generate_layout(cfg, 0)


def _free_pose(layout) -> np.ndarray:
    """The point of the hall farthest from walls and chairs, heading 0.3 rad."""
    xs, ys = np.meshgrid(np.linspace(1, 9, 33), np.linspace(1, 9, 33))
    grid = np.column_stack([xs.ravel(), ys.ravel()])
    best = grid[int(np.argmax(layout.static_clearance(grid)))]
    assert layout.static_clearance(best[None, :])[0] > 2.3  # room for a person 2 m away anywhere
    return np.array([best[0], best[1], 0.3])


def _scan(cfg, layout, pose, people=()):
    circles = np.vstack([layout.circles.reshape(-1, 3), np.array(people, dtype=float).reshape(-1, 3)])
    return simulate_scan(pose, cfg.sensors.lidar, layout.size, layout.boxes.reshape(-1, 4), circles)


def test_segment_bounds_split_on_gaps_and_jumps_and_wrap_round():
    beams = np.array([0, 1, 2, 5, 6, 7, 8, 358, 359])
    ranges = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0, 1.0, 1.0])
    assert segment_bounds(beams, ranges, 360, 0.3, circular=False) == [(0, 3), (3, 5), (5, 7), (7, 9)]
    # Full circle: 358, 359, 0, 1, 2 are one object.
    assert segment_bounds(beams, ranges, 360, 0.3, circular=True) == [(7, 12), (3, 5), (5, 7)]
    assert segment_bounds(np.zeros(0, dtype=int), np.zeros(0), 360, 0.3, True) == []


def test_the_map_explains_walls_and_chairs_so_an_empty_hall_has_no_segments(hall):
    cfg, layout = hall
    pose = _free_pose(layout)
    scan = _scan(cfg, layout, pose)
    angles = beam_angles(cfg.sensors.lidar)
    beams, _ = unexplained_returns(scan, angles, pose, layout, 10.0)
    assert len(beams) == 0
    assert len(scan_segments(scan, angles, pose, layout, 10.0, circular=True)) == 0


@pytest.mark.parametrize("bearing", [0.0, 2.0, np.pi, -2.5])  # ahead, behind-left, behind, behind-right
def test_a_person_anywhere_round_the_robot_is_one_segment_at_its_centre(hall, bearing):
    cfg, layout = hall
    pose = _free_pose(layout)
    centre = pose[:2] + 2.0 * np.array([np.cos(pose[2] + bearing), np.sin(pose[2] + bearing)])
    scan = _scan(cfg, layout, pose, [[*centre, 0.25]])
    obs = scan_segments(scan, beam_angles(cfg.sensors.lidar), pose, layout, 5.0, circular=True)
    assert len(obs) == 1 and obs.types[0] == DYNAMIC and obs.kinds[0] == kind_code("other")
    # Robot frame -> world.
    c, s = np.cos(pose[2]), np.sin(pose[2])
    world = pose[:2] + np.array([[c, -s], [s, c]]) @ obs.positions[0]
    assert np.hypot(*(world - centre)) < 0.06
    assert 0.15 <= obs.sizes[0, 0] <= 0.3
    np.testing.assert_array_equal(obs.velocities, 0.0)


def test_beyond_reach_invalid_beams_and_a_non_finite_pose_give_nothing(hall):
    cfg, layout = hall
    pose = _free_pose(layout)
    centre = pose[:2] + np.array([3.0, 0.0])
    scan = _scan(cfg, layout, pose, [[*centre, 0.25]])
    angles = beam_angles(cfg.sensors.lidar)
    assert len(scan_segments(scan, angles, pose, layout, 2.0, circular=True)) == 0
    assert len(scan_segments(np.full_like(scan, np.nan), angles, pose, layout, 5.0, circular=True)) == 0
    assert len(scan_segments(scan, angles, np.array([np.nan, 0.0, 0.0]), layout, 5.0, circular=True)) == 0


def test_scan_proxies_keep_their_points_through_the_shared_helper(hall):
    cfg, layout = hall
    pose = _free_pose(layout)
    person = pose[:2] + np.array([0.0, 1.5])
    scan = _scan(cfg, layout, pose, [[*person, 0.25]])
    proxies = scan_proxies(scan, beam_angles(cfg.sensors.lidar), pose, layout, 3.0, 0.25, Tracks.empty())
    assert len(proxies) >= 3
    assert np.all(np.hypot(proxies[:, 0] - person[0], proxies[:, 1] - person[1]) < 0.3)


def _track_walker(cfg, layout, velocity, ticks=20):
    """A person walking past the standing robot at ``velocity``; the scan tracker's tracks."""
    pose = _free_pose(layout)
    seg = ScanSegmenter(layout, cfg.sensors.lidar)
    tracker = KalmanTracker(cfg.control_period_s, scan_tracker_params())
    seg_ctx, trk_ctx = seg.CreateDefaultContext(), tracker.CreateDefaultContext()
    seg.GetInputPort("pose_estimate").FixValue(seg_ctx, pose)
    tracker.GetInputPort("pose_estimate").FixValue(trk_ctx, pose)
    start = pose[:2] + np.array([-1.0, 1.5])
    tracks = Tracks.empty()
    scratch = tracker.CreateDefaultContext()
    for k in range(ticks):
        trk_ctx.SetTime(k * cfg.control_period_s)
        person = start + k * cfg.control_period_s * np.asarray(velocity)
        seg.GetInputPort("scan").FixValue(seg_ctx, _scan(cfg, layout, pose, [[*person, 0.25]]))
        obs = seg.GetOutputPort("observations").Eval(seg_ctx)
        tracker.GetInputPort("observations").FixValue(trk_ctx, AbstractValue.Make(obs))
        tracks = tracker.GetOutputPort("tracks").Eval(trk_ctx)
        tracker.CalcForcedUnrestrictedUpdate(trk_ctx, scratch.get_mutable_state())
        trk_ctx.SetAbstractState(0, scratch.get_abstract_state(0).get_value())
    return tracks, person


def test_the_scan_tracker_estimates_a_walker_velocity_from_positions_alone(hall):
    cfg, layout = hall
    tracks, person = _track_walker(cfg, layout, [1.0, 0.0])
    assert len(tracks) == 1
    assert np.hypot(*(tracks.positions[0] - person)) < 0.1
    np.testing.assert_allclose(tracks.velocities[0], [1.0, 0.0], atol=0.15)
    movers = scan_movers(tracks, Tracks.empty())
    assert len(movers[0]) == 1


def test_scan_movers_drop_standing_vague_and_already_detected_objects():
    def tracks(pos, vel, var):
        n = len(pos)
        cov = np.zeros((n, 6, 6))
        cov[:, 2, 2] = cov[:, 3, 3] = var
        return Tracks(np.arange(n), np.full(n, DYNAMIC), np.full(n, kind_code("other")), np.array(pos, float),
                      np.array(vel, float), np.zeros((n, 2)), np.full((n, 2), 0.25), cov, np.ones(n),
                      np.arange(n))

    scan = tracks([[0, 2], [3, 3], [5, 5], [8, 8]], [[0, -1], [0.05, 0], [1, 0], [0, 1]],
                  np.array([0.01, 0.01, 0.5**2, 0.01]))
    detected = tracks([[8.1, 8.0]], [[0, 1]], np.array([0.01]))
    pos, vel, radii, sigma = scan_movers(scan, detected)
    # Kept: the walker at (0, 2). Dropped: standing (3, 3), vague σ 0.5 at 1 m/s (5, 5), the
    # one the detector tracks (8, 8).
    np.testing.assert_array_equal(pos, [[0.0, 2.0]])
    np.testing.assert_array_equal(radii, [0.25])
    np.testing.assert_allclose(sigma, [0.1])


def test_a_standing_robot_escapes_ahead_of_someone_coming_from_behind(hall):
    cfg, _ = hall
    angles = beam_angles(cfg.sensors.lidar)
    pose = np.zeros(3)
    person, vel, r = np.array([[-2.0, 0.0]]), np.array([[1.0, 0.0]]), np.array([0.25])
    scan = np.full(cfg.sensors.lidar.beams, np.inf)
    v, w, threat = evasive_command(0.0, 0.0, pose, person, vel, r, 0.25, scan, angles, 10.0, (-0.3, 1.0), 1.5)
    times = np.arange(0.0, 2.01, 0.1)
    assert threat and v > 0.0
    stand = predicted_gap(pose, 0.0, 0.0, person, vel, r, 0.25, times)
    assert predicted_gap(pose, v, w, person, vel, r, 0.25, times) > stand


def test_the_guard_predicts_scan_tracks_the_detector_never_saw():
    cfg = load_scenario(SCENE)
    guard = EvasionGuard(cfg)
    ctx = guard.CreateDefaultContext()
    guard.GetInputPort("velocity_reference").FixValue(ctx, [0.0, 0.0])
    guard.GetInputPort("pose_estimate").FixValue(ctx, [5.0, 5.0, 0.0])
    guard.GetInputPort("scan").FixValue(ctx, np.full(cfg.sensors.lidar.beams, np.inf))
    guard.GetInputPort("tracks").FixValue(ctx, AbstractValue.Make(Tracks.empty()))
    assert list(guard.GetOutputPort("velocity_reference").Eval(ctx)) == [0.0, 0.0]  # nobody known
    behind = Tracks(np.array([1]), np.array([DYNAMIC]), np.array([kind_code("other")]),
                    np.array([[3.0, 5.0]]), np.array([[1.0, 0.0]]), np.zeros((1, 2)), np.full((1, 2), 0.25),
                    np.zeros((1, 6, 6)), np.ones(1), np.array([-1]))
    guard.GetInputPort("scan_tracks").FixValue(ctx, AbstractValue.Make(behind))
    assert guard.GetOutputPort("velocity_reference").Eval(ctx)[0] > 0.0  # away, ahead of it


def test_evasion_builds_its_scan_tracker_only_when_asked():
    from orr_drake.diagram import build_navigation_diagram

    on = {"navigation.evasion": True}
    nav = build_navigation_diagram(load_scenario(SCENE, on), "classical", 0)
    method = nav.system("method")
    assert method.HasSubsystemNamed("scan_tracker") and method.HasSubsystemNamed("scan_segmenter")
    off_cfg = load_scenario(SCENE, {**on, "navigation.evasion_scan": False})
    off = build_navigation_diagram(off_cfg, "classical", 0)
    assert not off.system("method").HasSubsystemNamed("scan_tracker")



def test_segment_bounds_edge_cases():
    every = np.arange(360)
    flat = np.ones(360)
    assert segment_bounds(every, flat, 360, 0.3, circular=True) == [(0, 360)]  # one run, no wrap to merge
    jumpy = flat.copy()
    jumpy[100:] = 3.0
    # One jump inside, and beam 359 continues at beam 0 only if their ranges agree (3 vs 1: no).
    assert segment_bounds(every, jumpy, 360, 0.3, circular=True) == [(0, 100), (100, 360)]
    jumpy[:50] = 3.0  # now 359 -> 0 agree: the run through beam 0 is one
    assert segment_bounds(every, jumpy, 360, 0.3, circular=True) == [(100, 410), (50, 100)]
    assert segment_bounds(np.array([7]), np.array([2.0]), 360, 0.3, circular=True) == [(0, 1)]
    # A scan narrower than the circle never wraps.
    ends = np.array([0, 1, 88, 89])
    assert segment_bounds(ends, np.ones(4), 90, 0.3, circular=False) == [(0, 2), (2, 4)]


def test_long_or_all_round_segments_are_not_objects(hall):
    cfg, layout = hall
    pose = _free_pose(layout)
    angles = beam_angles(cfg.sensors.lidar)
    # An unmapped wall 1.5 m ahead, 3 m long: no object (the governor still sees it).
    wall = np.array([[pose[0] + 1.5, pose[1] - 1.5, pose[0] + 1.6, pose[1] + 1.5]])
    scan = simulate_scan(pose, cfg.sensors.lidar, layout.size, np.vstack([layout.boxes.reshape(-1, 4), wall]),
                         layout.circles.reshape(-1, 3))
    assert len(scan_segments(scan, angles, pose, layout, 5.0, circular=True)) == 0
    # Ringed in by something the map lacks, every beam at 0.8 m: nothing at the robot's centre.
    assert len(scan_segments(np.full(len(angles), 0.8), angles, pose, layout, 5.0, circular=True)) == 0


def test_scan_proxies_are_the_returns_of_before(hall):
    """``scan_proxies`` through ``unexplained_returns`` gives what its own arithmetic gave."""
    cfg, layout = hall
    pose = _free_pose(layout)
    angles = beam_angles(cfg.sensors.lidar)
    scan = _scan(cfg, layout, pose, [[pose[0], pose[1] + 1.5, 0.25], [pose[0] - 2.0, pose[1], 0.3]])
    scan[::17] = np.nan
    r = np.asarray(scan, dtype=float)
    near = np.isfinite(r) & (r < 3.0)
    a, d = float(pose[2]) + angles[near], r[near]
    hits = np.column_stack([pose[0] + d * np.cos(a), pose[1] + d * np.sin(a)])
    keep = layout.static_clearance(hits) > 0.1
    d, a = d[keep] + 0.25, a[keep]
    before = np.column_stack([pose[0] + d * np.cos(a), pose[1] + d * np.sin(a)])
    np.testing.assert_array_equal(scan_proxies(scan, angles, pose, layout, 3.0, 0.25, Tracks.empty()), before)


def test_a_flickering_segment_does_not_steal_a_walkers_track():
    """A new scan track starts with a walker's velocity σ, not the unmeasured velocity's 1e3:
    one tick after birth its gate is a walker's reach, not the room."""
    from orr_drake.systems.tracker import TrackState, tracker_step

    params = scan_tracker_params()
    dt = 0.05

    def obs(points):
        m = len(points)
        return Observations(np.full(m, DYNAMIC), np.full(m, kind_code("other")),
                            np.array(points, float).reshape(-1, 2), np.zeros((m, 2)), np.full((m, 2), 0.25),
                            np.ones(m), np.full(m, 0.05), np.ones(m, dtype=bool), np.full(m, -1))

    state = TrackState.empty()
    for k in range(10):  # a walker at 1 m/s along x
        state = tracker_step(state, obs([[k * dt, 0.0]]), k, dt, params)
    walker = int(state.ids[0])
    state = tracker_step(state, obs([[10 * dt, 0.0], [10 * dt + 3.6, 0.0]]), 10, dt, params)  # a flicker
    state = tracker_step(state, obs([[11 * dt + 0.1, 0.0]]), 11, dt, params)  # walker 0.1 m off
    row = int(np.flatnonzero(state.ids == walker)[0])
    assert state.last_seen[row] == 11  # the walker's track took its observation
    assert np.all(np.abs(state.x[:, 2:4]) < 5.0)  # nobody got a velocity of tens of m/s
