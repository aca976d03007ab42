"""Log-odds occupancy mapping of the DQN+SLAM baseline, on hand-made scans."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from orr_drake.systems.mapping import (
    MapParams,
    OccupancyMapper,
    local_crop,
    occupancy_probability,
    update_log_odds,
)

P = MapParams(resolution=0.1)


def test_a_beam_clears_its_cells_and_marks_its_end():
    grid = np.zeros((50, 50), np.float32)
    pose = np.array([1.05, 2.05, 0.0])  # centre of cell (x 10, y 20)
    out = update_log_odds(grid, pose, np.array([2.0]), np.array([0.0]), 4.0, P)
    assert out[20, 30] == np.float32(P.l_occ)  # the end cell, 2 m ahead
    np.testing.assert_allclose(out[20, 10:30], P.l_free)  # every crossed cell once
    assert np.count_nonzero(out) == 21
    # A max-range beam clears and marks nothing.
    out = update_log_odds(grid, pose, np.array([4.0]), np.array([np.pi / 2]), 4.0, P)
    assert out.max() == 0.0 and np.all(out[20:50, 10] == np.float32(P.l_free))
    # Repeated hits saturate at the clamp.
    g = grid
    for _ in range(10):
        g = update_log_odds(g, pose, np.array([2.0]), np.array([0.0]), 4.0, P)
    assert g[20, 30] == np.float32(P.l_clamp)


def test_bad_scans_leave_the_map_unchanged():
    grid = np.zeros((20, 20), np.float32)
    pose = np.array([1.0, 1.0, 0.0])
    nan_scan = update_log_odds(grid, pose, np.array([np.nan]), np.array([0.0]), 4.0, P)
    np.testing.assert_array_equal(nan_scan, grid)
    np.testing.assert_array_equal(
        update_log_odds(grid, np.array([np.nan, 1.0, 0.0]), np.array([1.0]), np.array([0.0]), 4.0, P), grid)


def test_local_crop_is_in_the_robot_frame():
    lo = np.full((40, 40), -4.0, np.float32)
    lo[20, 30] = 4.0  # an occupied cell at world (3.05, 2.05)
    facing_x = local_crop(lo, np.array([2.05, 2.05, 0.0]), 0.1, size=11, cell=0.1)
    facing_y = local_crop(lo, np.array([2.05, 2.05, np.pi / 2]), 0.1, size=11, cell=0.1)
    # 1 m ahead of the robot is beyond this 1 m crop; 0.5 m crops see 5 cells each way.
    assert facing_x.max() < 0.5 and facing_y.max() < 0.5
    near = local_crop(lo, np.array([2.65, 2.05, 0.0]), 0.1, size=11, cell=0.1)
    assert near[9, 5] > 0.9  # 0.4 m ahead (row 5 + 4), on the centre line
    left = local_crop(lo, np.array([3.05, 1.65, np.pi / 2]), 0.1, size=11, cell=0.1)
    assert left[9, 5] > 0.9  # turned left, the same cell is ahead again
    assert local_crop(lo, np.array([0.0, 0.0, 0.0]), 0.1, size=11, cell=0.1)[0, 0] == 1.0  # off-map: occupied
    assert occupancy_probability(np.zeros(1))[0] == 0.5


def test_mapper_system_adds_each_tick_once():
    angles = np.array([0.0])
    mapper = OccupancyMapper((5.0, 5.0), angles, 4.0, P, dt=0.05, crop_size=8, crop_cell=0.2)
    sim = Simulator(mapper)
    ctx = sim.get_mutable_context()
    mapper.GetInputPort("pose_estimate").FixValue(ctx, np.array([1.05, 2.05, 0.0]))
    mapper.GetInputPort("scan").FixValue(ctx, np.array([2.0]))
    sim.Initialize()
    for k in range(1, 4):
        sim.AdvanceTo(k * 0.05)
        g = mapper.grid(ctx)
        assert g[20, 30] == pytest.approx(min((k + 1) * P.l_occ, P.l_clamp), rel=1e-6)  # ticks 0..k once
        mapper.GetOutputPort("local_map").Eval(ctx)
        assert mapper.grid(ctx)[20, 30] == g[20, 30]
