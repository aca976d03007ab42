"""Sensor faults as plain functions of the fault settings, the tick and the episode seed.

The sensors call these on their clean readings (``FaultConfig`` in ``config.py``): a
blackout window makes a whole reading invalid, LiDAR dropout invalidates single beams,
false positives add phantom detections. Invalid means NaN (LiDAR, IMU, odometry) or
absent (detections), never a plausible value such as free space or zero motion. Draws come
from their own streams (``STREAM_LIDAR_FAULT``, ``STREAM_DETECTOR_FAULT``) keyed by the
tick, so turning a fault on changes no other noise draw, and with no fault configured the
readings are untouched (no draw is made at all).
"""

from __future__ import annotations

import math

import numpy as np

from orr_drake.config import DetectorConfig, FaultConfig
from orr_drake.objects import STATIC, Detections
from orr_drake.seeding import STREAM_DETECTOR_FAULT, STREAM_LIDAR_FAULT, episode_rng

#: ``Detections.kinds`` code of a phantom (no real object class).
PHANTOM_KIND = -1


def dropped_beams(faults: FaultConfig, beams: int, rng: np.random.Generator) -> np.ndarray:
    """Mask of the beams that return nothing this tick (``lidar_dropout`` each)."""
    return rng.random(beams) < faults.lidar_dropout


def apply_lidar_faults(scan: np.ndarray, faults: FaultConfig, time_s: float, rng: np.random.Generator | None
                       ) -> np.ndarray:
    """``scan`` with invalid beams set to NaN: all of them in a blackout window, else each
    with probability ``lidar_dropout`` (``rng`` positioned at the tick)."""
    if faults.active("lidar_blackout", time_s):
        return np.full_like(scan, np.nan)
    if faults.lidar_dropout > 0 and rng is not None:
        out = np.array(scan, dtype=float)
        out[dropped_beams(faults, len(out), rng)] = np.nan
        return out
    return scan


def phantom_detections(faults: FaultConfig, cfg: DetectorConfig, rng: np.random.Generator) -> Detections:
    """This tick's false positives: a Poisson number (mean ``detector_false_positive_rate``)
    of static phantoms uniform over the detector's field of view and range, in the robot
    frame, with low confidence and ``truth_ids`` of -1."""
    n = int(rng.poisson(faults.detector_false_positive_rate))
    if n == 0:
        return Detections.empty()
    half = math.radians(cfg.fov_deg) / 2
    bearing = rng.uniform(-half, half, n)
    dist = rng.uniform(min(0.5, cfg.range_max / 2), cfg.range_max, n)
    pos = np.column_stack([dist * np.cos(bearing), dist * np.sin(bearing)])
    return Detections(types=np.full(n, STATIC), kinds=np.full(n, PHANTOM_KIND), positions=pos,
                      velocities=np.zeros((n, 2)), sizes=np.full((n, 2), 0.2),
                      confidences=rng.uniform(0.2, 0.6, n), truth_ids=np.full(n, -1))


def merge_detections(a: Detections, b: Detections) -> Detections:
    """``a`` followed by ``b``."""
    if len(b) == 0:
        return a
    if len(a) == 0:
        return b
    return Detections(*(np.concatenate([getattr(a, f), getattr(b, f)]) for f in
                        ("types", "kinds", "positions", "velocities", "sizes", "confidences", "truth_ids")))


def fault_counts(faults: FaultConfig, seed: int, ticks: int, dt: float, beams: int) -> dict[str, int]:
    """How many faults an episode of ``ticks`` ticks met, per kind, replaying the same draws
    the sensors made: ticks in each blackout, dropped beams, phantom detections."""
    times = [k * dt for k in range(ticks)]
    out = {name: sum(faults.active(name, t) for t in times)
           for name in ("lidar_blackout", "detector_blackout", "imu_blackout", "odometry_blackout")}
    out["lidar_dropped_beams"] = 0
    out["detector_false_positives"] = 0
    for k, t in enumerate(times):
        if faults.lidar_dropout > 0 and not faults.active("lidar_blackout", t):
            out["lidar_dropped_beams"] += int(dropped_beams(faults, beams, episode_rng(
                seed, STREAM_LIDAR_FAULT, k)).sum())
        if faults.detector_false_positive_rate > 0 and not faults.active("detector_blackout", t):
            # The count is the first draw ``phantom_detections`` makes.
            rng = episode_rng(seed, STREAM_DETECTOR_FAULT, k)
            out["detector_false_positives"] += int(rng.poisson(faults.detector_false_positive_rate))
    return out


__all__ = ["PHANTOM_KIND", "apply_lidar_faults", "dropped_beams", "fault_counts", "merge_detections",
           "phantom_detections"]
