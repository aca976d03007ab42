"""Objects from the LiDAR alone: the returns the robot's static map does not explain, cut
into segments, each taken as a round object (robust-navigation issue: people who come from
the side or from behind, where the 87° detector never looks).

``scan_segments`` is the plain function; ``ScanSegmenter`` the thin system that outputs its
result as ``Observations`` (robot frame), for a ``KalmanTracker`` of its own
(``scan_tracker_params``: position measured, velocity estimated from the positions alone), so
that every LiDAR-only object gets a tracked velocity and covariance like a detected one.

A segment: consecutive beams (wrapping past beam 0 on a full-circle scan) whose returns lie
within ``reach``, farther than ``static_tol`` from every wall and static shape of the map,
and whose neighbouring ranges differ by at most ``jump``. Its object has the radius of half
the segment's chord (clipped to ``[min_radius, max_radius]``; a LiDAR sees half a disc at
most) and its centre lies that radius behind the mean return, along the mean return's
bearing.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from orr_drake.config import LidarConfig
from orr_drake.objects import DYNAMIC, Observations, kind_code
from orr_drake.plants.layout import Layout
from orr_drake.systems.lidar import beam_angles
from orr_drake.systems.tracker import TrackerParams
from orr_drake.timing import timed

#: Metres from the static map within which a LiDAR return counts as the map itself.
STATIC_TOL = 0.1
#: And per metre of range (rad): a 1° heading error moves a return at 5 m by 9 cm.
ANGULAR_TOL = 0.02
_OTHER = kind_code("other")


def unexplained_returns(scan: np.ndarray, angles: np.ndarray, pose: np.ndarray, layout: Layout,
                        reach: float, static_tol: float = STATIC_TOL,
                        angular_tol: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """``(beams, hits)``: indices of the beams whose return lies within ``reach`` and farther
    than ``static_tol + angular_tol · range`` from the static map of ``layout``, and those
    returns' world points ``(K, 2)`` seen from ``pose`` ``[x, y, theta]`` (``angular_tol``,
    rad, absorbs a heading error of the pose, which moves a return sideways in proportion to
    its range). Invalid (non-finite) beams never count."""
    r = np.asarray(scan, dtype=float)
    near = np.flatnonzero(np.isfinite(r) & (r < reach))
    if len(near) == 0:
        return near, np.zeros((0, 2))
    a = float(pose[2]) + angles[near]
    d = r[near]
    hits = np.column_stack([pose[0] + d * np.cos(a), pose[1] + d * np.sin(a)])
    tol = static_tol + angular_tol * d if angular_tol else static_tol
    keep = layout.static_clearance(hits) > tol
    return near[keep], hits[keep]


def segment_bounds(beams: np.ndarray, ranges: np.ndarray, n_beams: int, jump: float,
                   circular: bool) -> list[tuple[int, int]]:
    """Runs of ``beams`` (sorted indices into a scan of ``n_beams``) that are consecutive
    and whose neighbouring ``ranges`` differ by at most ``jump``: ``[(start, stop)]`` as
    positions into ``beams`` (``stop`` exclusive). On a ``circular`` scan a run through the
    last beam that continues at beam 0 is one run; its ``stop`` then exceeds ``len(beams)``
    (positions wrap modulo ``len(beams)``)."""
    n = len(beams)
    if n == 0:
        return []
    cut = np.flatnonzero((np.diff(beams) != 1) | (np.abs(np.diff(ranges)) > jump)) + 1
    starts = np.concatenate([[0], cut])
    stops = np.concatenate([cut, [n]])
    runs = [(int(s), int(e)) for s, e in zip(starts, stops, strict=True)]
    wraps = (circular and len(runs) > 1 and beams[0] == 0 and beams[-1] == n_beams - 1
             and abs(ranges[0] - ranges[-1]) <= jump)
    if wraps:
        first_stop = runs[0][1]
        last_start = runs[-1][0]
        runs = [(last_start, n + first_stop)] + runs[1:-1]
    return runs


def scan_segments(scan: np.ndarray, angles: np.ndarray, pose: np.ndarray, layout: Layout, reach: float,
                  circular: bool, static_tol: float = STATIC_TOL, angular_tol: float = ANGULAR_TOL,
                  jump: float = 0.3, min_beams: int = 2, min_radius: float = 0.1, max_radius: float = 0.5,
                  position_sigma: float = 0.05) -> Observations:
    """The LiDAR-only objects of one scan as ``Observations`` in the robot frame (type
    dynamic, kind ``other``, velocity 0 — unmeasured —, confidence 1, ``position_sigma``,
    truth id -1); see the module docstring. ``pose`` is the robot's estimate (it places the
    returns against the map, within ``static_tol + angular_tol · range``); a non-finite pose
    gives no objects. A segment whose chord exceeds ``2 · max_radius`` or that spans more
    than half the circle is not an object of this kind (a wall the map lacks, a vehicle):
    it is left out, and the speed governor still sees its returns."""
    if not np.all(np.isfinite(pose[:3])):
        return Observations.empty()
    beams, _ = unexplained_returns(scan, angles, pose, layout, reach, static_tol, angular_tol)
    r = np.asarray(scan, dtype=float)[beams]
    runs = [(s, e) for s, e in segment_bounds(beams, r, len(angles), jump, circular) if e - s >= min_beams]
    if not runs:
        return Observations.empty()
    n = len(beams)
    step = 2.0 * math.pi / len(angles) if circular else 0.0
    centres, radii = [], []
    for s, e in runs:
        idx = np.arange(s, e) % n
        if circular and (e - s) * step > math.pi:
            continue
        a, d = angles[beams[idx]], r[idx]
        pts = np.column_stack([d * np.cos(a), d * np.sin(a)])
        half_chord = 0.5 * math.hypot(*(pts[-1] - pts[0]))
        if half_chord > max_radius:
            continue
        radius = max(half_chord, min_radius)
        mean = pts.mean(axis=0)
        norm = math.hypot(mean[0], mean[1])
        centres.append(mean * ((norm + radius) / norm) if norm > 0 else mean)
        radii.append(radius)
    m = len(centres)
    if m == 0:
        return Observations.empty()
    centres, radii = np.array(centres), np.array(radii)
    return Observations(
        types=np.full(m, DYNAMIC, dtype=int), kinds=np.full(m, _OTHER, dtype=int), positions=centres,
        velocities=np.zeros((m, 2)), sizes=np.column_stack([radii, radii]), confidences=np.ones(m),
        position_sigmas=np.full(m, float(position_sigma)), lidar_refined=np.ones(m, dtype=bool),
        truth_ids=np.full(m, -1, dtype=int),
    )


def scan_tracker_params() -> TrackerParams:
    """``TrackerParams`` for tracking ``scan_segments``: their velocity is not measured (its
    σ is so large that the filter takes velocity from the positions alone; a new track
    starts with a velocity σ of 2 m/s, a walker's speed, so that its gate stays a walker's
    reach), a track is confirmed after 3 hits in 4 ticks (a segment may be a passing
    artefact of the map) and dropped after 0.5 s unseen (the LiDAR sees all round: unseen
    means gone or hidden)."""
    return TrackerParams(velocity_sigma=1e3, birth_velocity_sigma=2.0, confirm_hits=3, confirm_window=4,
                         max_unseen_dynamic_s=0.5)


class ScanSegmenter(LeafSystem):
    """``scan_segments`` of each scan. Direct feedthrough, no state.

    Input ports:
        scan: LiDAR ranges.
        pose_estimate: ``[x, y, theta]`` (world frame).
    Output ports:
        observations: ``Observations`` in the robot frame (abstract), for a ``KalmanTracker``.
    """

    def __init__(self, layout: Layout, lidar: LidarConfig, reach: float = 5.0) -> None:
        super().__init__()
        if not reach > 0:
            raise ValueError(f"ScanSegmenter: reach must be > 0 m, got {reach}")
        self._layout = layout
        self._angles = beam_angles(lidar)
        self._circular = lidar.fov_deg >= 360.0
        self._reach = float(min(reach, lidar.range_max))
        self._scan = self.DeclareVectorInputPort("scan", lidar.beams)
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self.DeclareAbstractOutputPort("observations", lambda: AbstractValue.Make(Observations.empty()),
                                       self._calc)

    @timed("scan_segments")
    def _calc(self, context: Context, output: AbstractValue) -> None:
        output.set_value(scan_segments(np.asarray(self._scan.Eval(context)), self._angles,
                                       np.asarray(self._pose.Eval(context), dtype=float), self._layout,
                                       self._reach, self._circular))


__all__ = ["ANGULAR_TOL", "STATIC_TOL", "ScanSegmenter", "scan_segments", "scan_tracker_params",
           "segment_bounds", "unexplained_returns"]
