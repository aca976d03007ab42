"""Online occupancy-grid mapping from LiDAR (the "SLAM" of the DQN+SLAM baseline, §4.1).

The map is a log-odds grid (Thrun, Burgard & Fox, *Probabilistic Robotics*, §9.2): each
scan, with the robot's pose as the EKF estimates it from odometry, IMU and LiDAR, lowers
the log-odds of the cells a beam passes through (``l_free``) and raises those of the cell
it ends in (``l_occ``), clamped to ``±l_clamp``. A beam at the sensor's maximum range
clears its cells but marks nothing. The map knows nothing of the layout: it starts
unknown (log-odds 0, p = 0.5) and is built from the scans alone.

The policy sees a robot-centred, heading-aligned crop (``local_crop``) of occupancy
probabilities.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem, State, ValueProducer

from orr_drake.objects import SharedOnCopy
from orr_drake.seeding import tick_of
from orr_drake.timing import timed


@dataclass(frozen=True)
class MapParams:
    """Log-odds increments (the inverse sensor model) and the grid.

    Attributes:
        resolution: cell size (m).
        l_occ, l_free: log-odds added at a beam's end / subtracted along it
            (p = 0.7 and 0.4: ln(0.7/0.3) = 0.85, ln(0.4/0.6) = -0.41).
        l_clamp: bound on |log-odds|, so a cell can change its mind.
        max_beams: beams used per scan (evenly subsampled), bounding the cost.
    """

    resolution: float = 0.1
    l_occ: float = 0.85
    l_free: float = -0.41
    l_clamp: float = 4.0
    max_beams: int = 90


def update_log_odds(grid: np.ndarray, pose: np.ndarray, ranges: np.ndarray, angles: np.ndarray,
                    range_max: float, params: MapParams) -> np.ndarray:
    """One scan's log-odds update of ``grid (H, W)`` (row = y, col = x; cell (0, 0) at the
    world origin); returns a new grid.

    Each beam is sampled at half-cell steps up to its range; the samples before the end
    are free, the end cell (beams shorter than ``range_max``) occupied. A cell counts once
    per scan whatever the number of samples in it; a cell both crossed and hit counts as hit.
    """
    out = np.array(grid, dtype=np.float32, copy=True)
    ranges = np.asarray(ranges, dtype=float)
    ok = np.isfinite(ranges) & np.all(np.isfinite(pose))
    if not np.any(ok):
        return out
    h, w = out.shape
    res = params.resolution
    r = np.clip(ranges[ok], 0.0, range_max)
    ang = pose[2] + np.asarray(angles, dtype=float)[ok]
    step = res / 2
    n = int(math.ceil(range_max / step)) + 1
    s = np.arange(n) * step  # (n,)
    c, si = np.cos(ang), np.sin(ang)
    px = pose[0] + c[:, None] * s[None, :]
    py = pose[1] + si[:, None] * s[None, :]
    inside_ray = s[None, :] < (r[:, None] - step)  # strictly before the hit
    ix, iy = np.floor(px / res).astype(np.int64), np.floor(py / res).astype(np.int64)
    on_grid = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    # The free set as a mask over the grid: sorted and unique like np.unique, without
    # sorting the ~10^4 samples of a scan.
    crossed = np.zeros(h * w, dtype=bool)
    crossed[(iy * w + ix)[inside_ray & on_grid]] = True
    hit_beams = r < range_max - 1e-9
    hx = np.floor((pose[0] + c * r) / res).astype(np.int64)[hit_beams]
    hy = np.floor((pose[1] + si * r) / res).astype(np.int64)[hit_beams]
    keep = (hx >= 0) & (hx < w) & (hy >= 0) & (hy < h)
    occ = np.unique((hy * w + hx)[keep])
    crossed[occ] = False  # a cell both crossed and hit counts as hit
    free = np.flatnonzero(crossed)
    flat = out.reshape(-1)
    flat[free] += params.l_free
    flat[occ] += params.l_occ
    np.clip(out, -params.l_clamp, params.l_clamp, out=out)
    return out


def occupancy_probability(log_odds: np.ndarray) -> np.ndarray:
    """p = 1 − 1 / (1 + exp(l))."""
    return 1.0 - 1.0 / (1.0 + np.exp(log_odds))


def local_crop(log_odds: np.ndarray, pose: np.ndarray, resolution: float, size: int = 32,
               cell: float = 0.2) -> np.ndarray:
    """A ``size × size`` crop of occupancy probabilities around the robot, rotated into
    its frame (row 0 behind-right … forward is +row), ``cell`` metres per pixel, sampled
    at the nearest map cell; outside the map counts as occupied (walls)."""
    h, w = log_odds.shape
    half = (size - 1) / 2
    u = (np.arange(size) - half) * cell
    fx, ly = np.meshgrid(u, u, indexing="ij")  # forward, left in the robot frame
    cth, sth = math.cos(pose[2]), math.sin(pose[2])
    wx = pose[0] + cth * fx - sth * ly
    wy = pose[1] + sth * fx + cth * ly
    ix, iy = np.floor(wx / resolution).astype(np.int64), np.floor(wy / resolution).astype(np.int64)
    inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)
    p = np.ones((size, size), dtype=np.float32)
    p[inside] = occupancy_probability(log_odds[iy[inside], ix[inside]])
    return p


class _HeldGrid(SharedOnCopy):
    """The map in abstract state; not deep-copied by pydrake (each update stores a new grid)."""

    __slots__ = ("grid", "tick")

    def __init__(self, grid: np.ndarray, tick: int = -1) -> None:
        self.grid = grid
        self.tick = tick


class OccupancyMapper(LeafSystem):
    """Log-odds occupancy grid from LiDAR and the pose estimate; direct feedthrough (the
    output includes the current scan).

    Input ports:
        pose_estimate: ``[x, y, theta]``; scan: ``(beams,)`` ranges at ``angles``.
    Output ports:
        local_map: ``size * size`` occupancy probabilities (``local_crop``, flattened).
    """

    def __init__(self, room: tuple[float, float], angles: np.ndarray, range_max: float,
                 params: MapParams | None = None, dt: float = 0.05, crop_size: int = 32,
                 crop_cell: float = 0.2) -> None:
        super().__init__()
        self._params = params or MapParams()
        self._dt = float(dt)
        res = self._params.resolution
        self._shape = (int(math.ceil(room[1] / res)), int(math.ceil(room[0] / res)))
        angles = np.asarray(angles, dtype=float)
        picks = np.linspace(0, len(angles) - 1, min(self._params.max_beams, len(angles)))
        self._beam_index = np.unique(picks.round().astype(int))
        self._angles = angles[self._beam_index]
        self._range_max = float(range_max)
        self._crop = (int(crop_size), float(crop_cell))
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._scan = self.DeclareVectorInputPort("scan", len(angles))
        empty = _HeldGrid(np.zeros(self._shape, np.float32))
        self._state = self.DeclareAbstractState(AbstractValue.Make(empty))
        self._grid_cache = self.DeclareCacheEntry(
            "map after this tick's scan",
            ValueProducer(allocate=lambda: AbstractValue.Make(empty), calc=self._calc_grid),
            {self.all_sources_ticket()})
        self.DeclareVectorOutputPort("local_map", crop_size * crop_size, self._calc_crop,
                                     {self._grid_cache.ticket()})
        self.DeclarePeriodicUnrestrictedUpdateEvent(float(dt), 0.0, self._update)

    def grid(self, context: Context) -> np.ndarray:
        """The log-odds map including the current scan."""
        return self._grid_cache.Eval(context).grid

    @timed("dqn_map")
    def _calc_grid(self, context: Context, value: AbstractValue) -> None:
        held = context.get_abstract_state(0).get_value()
        tick = tick_of(context.get_time(), self._dt)
        if held.tick >= 0 and tick <= held.tick:
            value.set_value(held)  # this tick's scan is already in the map: do not add it twice
            return
        scan = np.asarray(self._scan.Eval(context))[self._beam_index]
        pose = np.asarray(self._pose.Eval(context), dtype=float)
        grid = update_log_odds(held.grid, pose, scan, self._angles, self._range_max, self._params)
        value.set_value(_HeldGrid(grid, tick))

    def _calc_crop(self, context: Context, output: BasicVector) -> None:
        pose = np.asarray(self._pose.Eval(context), dtype=float)
        if not np.all(np.isfinite(pose)):
            output.SetFromVector(np.ones(self._crop[0] ** 2))
            return
        crop = local_crop(self.grid(context), pose, self._params.resolution, *self._crop)
        output.SetFromVector(crop.reshape(-1).astype(float))

    def _update(self, context: Context, state: State) -> None:
        state.get_mutable_abstract_state(0).set_value(self._grid_cache.Eval(context))


__all__ = ["MapParams", "OccupancyMapper", "local_crop", "occupancy_probability", "update_log_odds"]
