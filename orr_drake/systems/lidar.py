"""2D LiDAR against the static map and the moving obstacles."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake.config import FaultConfig, LidarConfig
from orr_drake.geometry import ray_cast
from orr_drake.objects import ObjectSet
from orr_drake.seeding import STREAM_LIDAR, STREAM_LIDAR_FAULT, CounterRng, tick_of
from orr_drake.systems.faults import apply_lidar_faults


def beam_angles(cfg: LidarConfig) -> np.ndarray:
    """Beam angles relative to the heading (rad), counter-clockwise from ``-fov/2``."""
    fov = np.deg2rad(cfg.fov_deg)
    full = cfg.fov_deg >= 360.0
    return -fov / 2 + np.arange(cfg.beams) * (fov / cfg.beams if full else fov / max(cfg.beams - 1, 1))


def fill_invalid_beams(scan: np.ndarray, angles: np.ndarray, blocked_range: float = 0.0,
                       min_sector_deg: float = 5.0) -> np.ndarray:
    """``scan`` with its invalid (NaN) beams made safe to plan on (+inf, "nothing within
    range", is a valid reading and stays).

    A run of invalid beams narrower than ``min_sector_deg`` (a stray dropout) takes the
    nearer of its two neighbouring valid ranges; a wider run is an invalid *sector*, which
    reads ``blocked_range`` (what the robot cannot see, it does not drive into). A scan that
    spans the full circle is treated as circular (a sector may wrap past beam 0). A scan
    with no invalid beam is returned as it is.
    """
    scan = np.asarray(scan, dtype=float)
    bad = np.isnan(scan)
    if not bad.any():
        return scan
    n = len(scan)
    out = np.where(bad, blocked_range, scan)
    if bad.all() or n < 2:
        return out
    angles = np.asarray(angles, dtype=float)
    step_deg = float(np.rad2deg(abs(angles[1] - angles[0])))
    circular = step_deg * n >= 360.0 - 1e-6
    # Start the walk at a valid beam, so that a run wrapping past beam 0 stays one run.
    first = int(np.flatnonzero(~bad)[0]) if circular else 0
    order = np.roll(np.arange(n), -first)
    b = bad[order]
    edges = np.flatnonzero(np.diff(np.concatenate([[0], b.astype(np.int8), [0]])))
    for start, stop in zip(edges[::2], edges[1::2], strict=True):
        if (stop - start) * step_deg >= min_sector_deg:
            continue  # a sector: stays blocked
        ends = [start - 1, stop]
        if circular:
            ends = [k % n for k in ends]
        neighbours = [scan[order[k]] for k in ends if 0 <= k < n and not b[k]]
        if neighbours:
            out[order[start:stop]] = min(neighbours)
    return out


def simulate_scan(
    pose: np.ndarray,
    cfg: LidarConfig,
    room: tuple[float, float] | None,
    boxes: np.ndarray,
    circles: np.ndarray,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Ranges seen from ``pose`` with Gaussian noise ``cfg.sigma`` (when ``rng`` is given),
    clipped to ``[range_min, range_max]``; a beam that hits nothing reads ``range_max``."""
    ranges = ray_cast(pose[:2], pose[2] + beam_angles(cfg), cfg.range_max, room, boxes, circles)
    if rng is not None and cfg.sigma > 0:
        hit = ranges < cfg.range_max
        ranges = np.where(hit, ranges + cfg.sigma * rng.standard_normal(len(ranges)), ranges)
    return np.clip(ranges, cfg.range_min, cfg.range_max)


class Lidar(LeafSystem):
    """Planar LiDAR at the robot's centre; direct feedthrough (no added latency).

    Input ports:
        pose: ``[x, y, theta]`` of the robot (ground truth: this is a sensor).
        objects: ``ObjectSet`` from the world (its dynamic obstacles are scanned).
    Output ports:
        scan: ``(beams,)`` ranges in metres, beam k at angle ``beam_angles(cfg)[k]``; NaN for
            a beam that returned nothing (``faults``: dropout, blackout windows).
    """

    def __init__(
        self,
        cfg: LidarConfig,
        room: tuple[float, float] | None,
        boxes: np.ndarray,
        circles: np.ndarray,
        dt: float = 0.05,
        seed: int = 0,
        faults: FaultConfig | None = None,
    ) -> None:
        super().__init__()
        self._cfg = cfg
        self._faults = faults or FaultConfig()
        self._fault_rng = CounterRng(seed, STREAM_LIDAR_FAULT)
        self._room = room
        self._boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
        self._circles = np.asarray(circles, dtype=float).reshape(-1, 3)
        self._dt = float(dt)
        self._rng = CounterRng(seed, STREAM_LIDAR)
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._objects = self.DeclareAbstractInputPort("objects", AbstractValue.Make(ObjectSet.empty()))
        self.DeclareVectorOutputPort("scan", cfg.beams, self._calc_scan)

    @property
    def config(self) -> LidarConfig:
        """The LiDAR's settings."""
        return self._cfg

    def _calc_scan(self, context: Context, output: BasicVector) -> None:
        pose = self._pose.Eval(context)
        objects: ObjectSet = self._objects.Eval(context)
        circles = np.vstack([self._circles, objects.dynamic_circles()])
        tick = tick_of(context.get_time(), self._dt)
        scan = simulate_scan(pose, self._cfg, self._room, self._boxes, circles, self._rng.at(tick))
        if self._faults.lidar_dropout > 0 or self._faults.lidar_blackout:
            scan = apply_lidar_faults(scan, self._faults, context.get_time(), self._fault_rng.at(tick))
        output.SetFromVector(scan)
