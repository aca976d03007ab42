"""Detector + LiDAR fusion (paper section 2.3): the camera says *what* and roughly where,
the LiDAR says precisely *how far*.

For each detection the LiDAR beams inside the object's angular extent around its bearing
are gathered (beams are sorted by angle, so each detection's beams are one contiguous
window found with ``searchsorted``). When their closest return (the mean of the beams within
2σ of the minimum: the near face), plus the object's centre-to-surface offset, is
consistent with the detected range (within 3 combined σ of the two sensors), the two
ranges are fused by inverse-variance weighting, the camera's variance being inflated
by ``1 / confidence``: the "fusion weight dynamically adjusted according to the sensor
confidence level" of section 2.3. The bearing, type, size and velocity come from the
detector unchanged.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from orr_drake.config import DetectorConfig, LidarConfig
from orr_drake.objects import Detections, Observations
from orr_drake.systems.lidar import beam_angles
from orr_drake.timing import timed

#: Default consistency gate: LiDAR and camera ranges may differ by this many combined σ.
GATE_SIGMAS = 3.0

_TWO_PI = 2.0 * np.pi
_EPS = 1e-9


def valid_detection_rows(d: Detections) -> np.ndarray:
    """Boolean mask of the detections whose numbers are all finite and meaningful
    (confidence in (0, 1], sizes >= 0); the others are sensor faults and are dropped."""
    n = len(d)
    if n == 0:
        return np.zeros(0, dtype=bool)
    ok = np.isfinite(d.positions).all(axis=1) & np.isfinite(d.velocities).all(axis=1)
    ok &= np.isfinite(d.sizes).all(axis=1) & (d.sizes >= 0).all(axis=1)
    ok &= np.isfinite(d.confidences) & (d.confidences > 0) & (d.confidences <= 1.0)
    return ok


def camera_sigma(ranges: np.ndarray, confidences: np.ndarray, det_cfg: DetectorConfig) -> np.ndarray:
    """1-σ per-axis position error of the detector: the detector's own noise model
    ``position_sigma · (1 + d / range_max)`` inflated by ``1 / confidence`` (section 2.3:
    weights follow the sensor's confidence)."""
    return det_cfg.position_sigma * (1.0 + ranges / det_cfg.range_max) / confidences


def surface_offset(sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from an object's centre to the surface point a LiDAR sees first, and its σ.

    Detections carry half extents, not shapes: equal half extents are taken as a circle
    (offset = radius, exact); otherwise a box seen from an unknown side, whose offset lies
    between its smaller half extent (face on) and its half diagonal (corner on), modelled
    as uniform on that interval.
    """
    s_in = sizes.min(axis=1)
    s_out = np.hypot(sizes[:, 0], sizes[:, 1])
    round_ = np.abs(sizes[:, 0] - sizes[:, 1]) <= 1e-9 * s_out + 1e-12
    offset = np.where(round_, s_in, 0.5 * (s_in + s_out))
    sigma = np.where(round_, 0.0, (s_out - s_in) / np.sqrt(12.0))
    return offset, sigma


def fuse(
    detections: Detections,
    scan: np.ndarray,
    angles: np.ndarray,
    lidar_cfg: LidarConfig,
    det_cfg: DetectorConfig,
    gate_sigmas: float = GATE_SIGMAS,
) -> Observations:
    """Fuse typed detections with a LiDAR scan (paper section 2.3), all in the robot frame.

    Args:
        detections: the detector's output; rows with NaN/inf or a confidence outside
            (0, 1] are dropped (sensor faults never crash the chain, docs/design.md).
        scan: ``(B,)`` ranges; NaN beams and beams at ``range_max`` (no return) or
            ``range_min`` (clipped) are ignored.
        angles: ``(B,)`` beam angles relative to the heading, sorted increasing
            (``beam_angles(lidar_cfg)``).
        lidar_cfg, det_cfg: the sensors' settings (σ, ranges, field of view).
        gate_sigmas: the LiDAR range refines a detection only if it lies within this many
            combined σ of the detected range; otherwise (an occluder in front, a miss
            behind, a wrong bearing) the detection is kept as it is.

    Returns:
        Observations with the fused positions (range refined along the detected bearing),
        ``position_sigmas`` (RMS of the per-axis σ along and across the line of sight, so
        that ``σ² I`` has the fused covariance's trace) and ``lidar_refined``.
    """
    scan = np.asarray(scan, dtype=float).reshape(-1)
    angles = np.asarray(angles, dtype=float).reshape(-1)
    if scan.shape != angles.shape:
        raise ValueError(f"fuse: scan has {scan.size} beams but angles has {angles.size}")
    keep = valid_detection_rows(detections)
    if not keep.any():
        return Observations.empty()
    pos = detections.positions[keep]
    sizes = detections.sizes[keep]
    conf = detections.confidences[keep]
    n = len(pos)

    rng = np.hypot(pos[:, 0], pos[:, 1])
    bearing = np.arctan2(pos[:, 1], pos[:, 0])
    sig_cam = camera_sigma(rng, conf, det_cfg)
    offset, sig_shape = surface_offset(sizes)

    refined = np.zeros(n, dtype=bool)
    fused_r = rng.copy()
    sig_r = sig_cam.copy()
    nb = scan.size
    if nb > 0:
        r_lidar, has = _closest_surface(bearing, rng, sizes.min(axis=1), scan, angles, lidar_cfg)
        r_lidar = r_lidar + offset
        sig_lid = np.maximum(np.hypot(lidar_cfg.sigma, sig_shape), 1e-6)
        gate = gate_sigmas * np.hypot(sig_cam, sig_lid)
        refined = has & (rng > _EPS) & (np.abs(np.where(has, r_lidar, 0.0) - rng) <= gate)
        w_cam = 1.0 / sig_cam**2
        w_lid = 1.0 / sig_lid**2
        fr = (w_cam * rng + w_lid * np.where(refined, r_lidar, 0.0)) / (w_cam + w_lid)
        fused_r = np.where(refined, fr, rng)
        sig_r = np.where(refined, 1.0 / np.sqrt(w_cam + w_lid), sig_cam)

    unit = np.column_stack([np.cos(bearing), np.sin(bearing)])
    fused_pos = np.where(refined[:, None], fused_r[:, None] * unit, pos)
    # Across the line of sight only the camera knows; along it, the fused σ.
    sigmas = np.sqrt(0.5 * (sig_r**2 + sig_cam**2))
    return Observations(
        types=detections.types[keep].copy(),
        kinds=detections.kinds[keep].copy(),
        positions=fused_pos,
        velocities=detections.velocities[keep].copy(),
        sizes=sizes.copy(),
        confidences=conf.copy(),
        position_sigmas=sigmas,
        lidar_refined=refined,
        truth_ids=detections.truth_ids[keep].copy(),
    )


def _closest_surface(
    bearing: np.ndarray,
    rng: np.ndarray,
    inner_size: np.ndarray,
    scan: np.ndarray,
    angles: np.ndarray,
    lidar_cfg: LidarConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Per detection, the LiDAR range to the object's near surface and whether any beam of
    its window returned. Vectorised: one padded ``(N, W)`` gather of each window's beams."""
    nb = scan.size
    spacing = (angles[-1] - angles[0]) / (nb - 1) if nb > 1 else np.deg2rad(lidar_cfg.fov_deg)
    # The window is the disc inscribed in the object, so every beam in it should hit the
    # object itself (not a neighbour) when the bearing is right; at least the nearest beam.
    half = np.arcsin(np.clip(inner_size / np.maximum(rng, _EPS), 0.0, 1.0))
    half = np.maximum(half, 0.5 * spacing * (1.0 + 1e-6))
    full_circle = lidar_cfg.fov_deg >= 360.0
    if full_circle:
        # Unroll the circle once on each side so windows across ±π stay contiguous.
        ext = np.concatenate([angles - _TWO_PI, angles, angles + _TWO_PI])
    else:
        ext = angles
    lo = np.searchsorted(ext, bearing - half, side="left")
    hi = np.searchsorted(ext, bearing + half, side="right")
    count = np.minimum(hi - lo, nb)
    width = int(count.max()) if len(count) else 0
    n = len(bearing)
    if width <= 0:
        return np.zeros(n), np.zeros(n, dtype=bool)
    cols = np.arange(width)
    in_win = cols[None, :] < count[:, None]
    idx = np.minimum(lo[:, None] + cols[None, :], ext.size - 1) % nb
    ranges = scan[idx]
    ok = in_win & np.isfinite(ranges)
    ok &= (ranges < lidar_cfg.range_max * (1.0 - 1e-9)) & (ranges > lidar_cfg.range_min * (1.0 + 1e-9))
    rr = np.where(ok, ranges, np.inf)
    rmin = rr.min(axis=1)
    has = np.isfinite(rmin)
    # The minimum of several noisy beams is biased short; averaging the beams within
    # 2σ of it (the near face) halves that bias and the noise.
    band = ok & (rr <= rmin[:, None] + 2.0 * lidar_cfg.sigma + 1e-9)
    nband = np.maximum(band.sum(axis=1), 1)
    surface = np.where(band, rr, 0.0).sum(axis=1) / nband
    return np.where(has, surface, 0.0), has


class SensorFusion(LeafSystem):
    """Confidence-weighted camera + LiDAR fusion (paper section 2.3); stateless, direct
    feedthrough (adds no tick of latency).

    Input ports:
        detections: ``Detections`` in the robot frame (abstract).
        scan: ``(lidar_cfg.beams,)`` LiDAR ranges, beam k at ``beam_angles(lidar_cfg)[k]``.
    Output ports:
        observations: ``Observations`` in the robot frame (abstract).
    """

    def __init__(
        self, lidar_cfg: LidarConfig, det_cfg: DetectorConfig, gate_sigmas: float = GATE_SIGMAS
    ) -> None:
        super().__init__()
        self._lidar_cfg = lidar_cfg
        self._det_cfg = det_cfg
        self._gate = float(gate_sigmas)
        self._angles = beam_angles(lidar_cfg)
        if np.any(np.diff(self._angles) <= 0):
            raise ValueError("SensorFusion: beam angles must be strictly increasing")
        self._detections = self.DeclareAbstractInputPort(
            "detections", AbstractValue.Make(Detections.empty())
        )
        self._scan = self.DeclareVectorInputPort("scan", lidar_cfg.beams)
        self.DeclareAbstractOutputPort(
            "observations",
            lambda: AbstractValue.Make(Observations.empty()),
            self._calc,
            prerequisites_of_calc={
                self._detections.ticket(), self._scan.ticket(),
            },
        )

    @timed("fusion")
    def _calc(self, context: Context, output: AbstractValue) -> None:
        output.set_value(
            fuse(self._detections.Eval(context), self._scan.Eval(context), self._angles,
                 self._lidar_cfg, self._det_cfg, self._gate)
        )
