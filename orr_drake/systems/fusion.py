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

import math

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from orr_drake._kernels import (
    np_maximum_nb,
    np_minimum_nb,
    searchsorted_left_nb,
    searchsorted_right_nb,
)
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
    n = len(detections)
    pos, vel, sizes, conf = (detections.positions, detections.velocities, detections.sizes,
                             detections.confidences)
    if not (_is_f64(pos, vel, sizes, conf) and pos.shape == vel.shape == sizes.shape == (n, 2)
            and conf.shape == (n,)):
        return fuse_reference(detections, scan, angles, lidar_cfg, det_cfg, gate_sigmas)
    keep = _valid_rows_nb(pos, vel, sizes, conf)
    if not keep.any():
        return Observations.empty()
    pos, sizes, conf = pos[keep], sizes[keep], conf[keep]
    rng, inner, ratio = _ranges_nb(pos, sizes)
    # numpy's arctan2 / arcsin / cos / sin on the reference's arrays (not libm's: their
    # kernels differ on AVX-512 machines).
    bearing = np.arctan2(pos[:, 1], pos[:, 0])
    half = np.arcsin(ratio)
    cos_b, sin_b = np.cos(bearing), np.sin(bearing)
    fused_pos = np.empty_like(pos)
    sigmas = np.empty(len(pos))
    refined = np.empty(len(pos), dtype=bool)
    if not _fuse_nb(pos, sizes, conf, rng, inner, bearing, half, cos_b, sin_b, scan, angles,
                    float(det_cfg.position_sigma), float(det_cfg.range_max), float(gate_sigmas),
                    *_lidar_args(lidar_cfg), fused_pos, sigmas, refined):
        return fuse_reference(detections, scan, angles, lidar_cfg, det_cfg, gate_sigmas)
    return Observations(
        types=detections.types[keep],
        kinds=detections.kinds[keep],
        positions=fused_pos,
        velocities=detections.velocities[keep],
        sizes=sizes,
        confidences=conf,
        position_sigmas=sigmas,
        lidar_refined=refined,
        truth_ids=detections.truth_ids[keep],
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
    its window returned (compiled: ``_closest_surface_nb``; ``_closest_surface_reference``
    is the plain numpy version, one padded ``(N, W)`` gather of each window's beams)."""
    n = len(bearing)
    surface = np.zeros(n)
    has = np.zeros(n, dtype=bool)
    fast = (_is_f64(bearing, rng, inner_size, scan, angles)
            and bearing.shape == rng.shape == inner_size.shape == (n,)
            and scan.ndim == 1 and scan.shape == angles.shape and scan.size > 0)
    if not fast:
        return _closest_surface_reference(bearing, rng, inner_size, scan, angles, lidar_cfg)
    half = np.arcsin(np.clip(inner_size / np.maximum(rng, _EPS), 0.0, 1.0))  # numpy's arcsin
    if not _closest_surface_nb(bearing, half, scan, angles, *_lidar_args(lidar_cfg), surface, has):
        return _closest_surface_reference(bearing, rng, inner_size, scan, angles, lidar_cfg)
    return surface, has


def _is_f64(*arrays: object) -> bool:
    return all(isinstance(a, np.ndarray) and a.dtype == np.float64 for a in arrays)


def _lidar_args(cfg: LidarConfig) -> tuple[float, bool, float, float, float, float]:
    """What the compiled loops read of the LiDAR settings, computed as the references do."""
    return (float(np.deg2rad(cfg.fov_deg)), cfg.fov_deg >= 360.0, cfg.range_max * (1.0 - 1e-9),
            cfg.range_min * (1.0 + 1e-9), 2.0 * cfg.sigma, float(cfg.sigma))


def fuse_reference(
    detections: Detections,
    scan: np.ndarray,
    angles: np.ndarray,
    lidar_cfg: LidarConfig,
    det_cfg: DetectorConfig,
    gate_sigmas: float = GATE_SIGMAS,
) -> Observations:
    """Plain numpy reference of ``fuse`` (which runs it for inputs off its fast path)."""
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
        r_lidar, has = _closest_surface_reference(bearing, rng, sizes.min(axis=1), scan, angles, lidar_cfg)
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


def _closest_surface_reference(
    bearing: np.ndarray,
    rng: np.ndarray,
    inner_size: np.ndarray,
    scan: np.ndarray,
    angles: np.ndarray,
    lidar_cfg: LidarConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Plain numpy reference of ``_closest_surface``: one padded ``(N, W)`` gather of
    each window's beams."""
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


# Compiled loops of ``fuse`` and ``_closest_surface``: the references' numpy operations element
# by element, in their order (no fastmath), with numpy's rules for NaN and ties and its
# pairwise summation of each window's row (up to 128 beams). Only hypot and sqrt run here (numpy's are libm's
# and IEEE's on every CPU); arctan2, arcsin, cos and sin stay numpy calls on the
# references' arrays, as numpy's kernels for them differ from libm's on AVX-512 machines.


@njit(cache=True, error_model="numpy")
def _valid_rows_nb(pos, vel, sizes, conf):  # pragma: no cover
    """``valid_detection_rows``."""
    n = conf.shape[0]
    ok = np.empty(n, dtype=np.bool_)
    for i in range(n):
        ok[i] = (np.isfinite(pos[i, 0]) and np.isfinite(pos[i, 1]) and np.isfinite(vel[i, 0])
                 and np.isfinite(vel[i, 1]) and np.isfinite(sizes[i, 0]) and np.isfinite(sizes[i, 1])
                 and sizes[i, 0] >= 0 and sizes[i, 1] >= 0 and np.isfinite(conf[i]) and conf[i] > 0
                 and conf[i] <= 1.0)
    return ok


@njit(cache=True, error_model="numpy")
def _block_sum(a, lo, n):  # pragma: no cover
    """numpy's pairwise summation of ``a[lo:lo + n]``, ``n <= 128``: from 0 below 8 values,
    else 8 accumulators and the rest."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, error_model="numpy")
def _closest_surface_nb(bearing, half_angle, scan, angles, fov_rad, full_circle, r_hi, r_lo, band_width,
                        sigma, surface, has):  # pragma: no cover
    """``_closest_surface_reference`` into ``surface`` / ``has``, given its arcsin (the
    window's half angle before the one-beam floor). False (nothing written) when the beam
    angles are not finite and strictly increasing (the reference's searches then depend on
    numpy's probing order) or a window spans more than 128 beams (numpy's pairwise sum
    splits such rows; the reference sums them)."""
    nb = scan.shape[0]
    for k in range(nb):
        if not np.isfinite(angles[k]) or (k > 0 and not angles[k] > angles[k - 1]):
            return False
    if full_circle:
        # Unroll the circle once on each side so windows across ±π stay contiguous.
        ext = np.empty(3 * nb)
        for k in range(nb):
            ext[k] = angles[k] - 2.0 * np.pi
            ext[nb + k] = angles[k]
            ext[2 * nb + k] = angles[k] + 2.0 * np.pi
        for k in range(1, 3 * nb):
            if not ext[k] >= ext[k - 1]:
                return False
    else:
        ext = angles
    spacing = (angles[nb - 1] - angles[0]) / (nb - 1) if nb > 1 else fov_rad
    floor = 0.5 * spacing * (1.0 + 1e-6)
    n = bearing.shape[0]
    lo = np.empty(n, dtype=np.int64)
    count = np.empty(n, dtype=np.int64)
    width = 0
    for i in range(n):
        half = np_maximum_nb(half_angle[i], floor)
        lo[i] = searchsorted_left_nb(ext, bearing[i] - half, 0, ext.shape[0])
        count[i] = min(searchsorted_right_nb(ext, bearing[i] + half, 0, ext.shape[0]) - lo[i], nb)
        width = max(width, count[i])
    if width <= 0:
        for i in range(n):
            surface[i] = 0.0
            has[i] = False
        return True
    if width > 128:  # numpy's pairwise sum halves such rows: left to the reference
        return False
    last = ext.shape[0] - 1
    rr = np.empty(width)
    row = np.empty(width)
    for i in range(n):
        rmin = np.inf
        for c in range(width):
            r = np.inf
            if c < count[i]:
                v = scan[min(lo[i] + c, last) % nb]
                if np.isfinite(v) and v < r_hi and v > r_lo:
                    r = v
            rr[c] = r
            rmin = min(rmin, r)
        has[i] = np.isfinite(rmin)
        # The minimum of several noisy beams is biased short; averaging the beams within
        # 2σ of it (the near face) halves that bias and the noise.
        cut = rmin + band_width + 1e-9
        nband = 0
        for c in range(width):
            if rr[c] < np.inf and rr[c] <= cut:
                row[c] = rr[c]
                nband += 1
            else:
                row[c] = 0.0
        total = _block_sum(row, 0, width)
        surface[i] = total / max(nband, 1) if has[i] else 0.0
    return True


@njit(cache=True, error_model="numpy")
def _ranges_nb(pos, sizes):  # pragma: no cover
    """Per detection: its range, smaller half extent, and ``clip(inner / max(range, ε), 0, 1)``
    (the sine of its window's half angle)."""
    n = pos.shape[0]
    rng = np.empty(n)
    inner = np.empty(n)
    ratio = np.empty(n)
    for i in range(n):
        r = math.hypot(pos[i, 0], pos[i, 1])
        s_in = np_minimum_nb(sizes[i, 0], sizes[i, 1])
        q = s_in / np_maximum_nb(r, 1e-9)
        if q == q:  # np.clip(q, 0, 1): NaN stays NaN
            q = 0.0 if q < 0.0 else (1.0 if q > 1.0 else q)
        rng[i] = r
        inner[i] = s_in
        ratio[i] = q
    return rng, inner, ratio


@njit(cache=True, error_model="numpy")
def _fuse_nb(pos, sizes, conf, rng, inner, bearing, half_angle, cos_b, sin_b, scan, angles, position_sigma,
             det_range, gate_sigmas, fov_rad, full_circle, r_hi, r_lo, band_width, sigma, fused_pos, sigmas,
             refined):  # pragma: no cover
    """``fuse_reference`` after its row filter, into ``fused_pos`` / ``sigmas`` /
    ``refined``, given ``_ranges_nb`` and numpy's bearings, window arcsines and the
    bearings' cos / sin; False as ``_closest_surface_nb``."""
    n = pos.shape[0]
    r_lidar = np.zeros(n)
    has = np.zeros(n, dtype=np.bool_)
    nb = scan.shape[0]
    if nb > 0 and not _closest_surface_nb(bearing, half_angle, scan, angles, fov_rad, full_circle, r_hi,
                                          r_lo, band_width, sigma, r_lidar, has):
        return False
    sqrt12 = math.sqrt(12.0)
    for i in range(n):
        r = rng[i]
        sig_cam = position_sigma * (1.0 + r / det_range) / conf[i]
        s_in = inner[i]
        s_out = math.hypot(sizes[i, 0], sizes[i, 1])
        round_ = abs(sizes[i, 0] - sizes[i, 1]) <= 1e-9 * s_out + 1e-12
        offset = s_in if round_ else 0.5 * (s_in + s_out)
        sig_shape = 0.0 if round_ else (s_out - s_in) / sqrt12
        ok = False
        sig_r = sig_cam
        fused_r = r
        if nb > 0:
            rl = r_lidar[i] + offset
            sig_lid = np_maximum_nb(math.hypot(sigma, sig_shape), 1e-6)
            gate = gate_sigmas * math.hypot(sig_cam, sig_lid)
            ok = has[i] and r > 1e-9 and abs((rl if has[i] else 0.0) - r) <= gate
            if ok:
                w_cam = 1.0 / (sig_cam * sig_cam)
                w_lid = 1.0 / (sig_lid * sig_lid)
                fused_r = (w_cam * r + w_lid * rl) / (w_cam + w_lid)
                sig_r = 1.0 / math.sqrt(w_cam + w_lid)
        refined[i] = ok
        if ok:
            fused_pos[i, 0] = fused_r * cos_b[i]
            fused_pos[i, 1] = fused_r * sin_b[i]
        else:
            fused_pos[i, 0] = pos[i, 0]
            fused_pos[i, 1] = pos[i, 1]
        # Across the line of sight only the camera knows; along it, the fused σ.
        sigmas[i] = math.sqrt(0.5 * (sig_r * sig_r + sig_cam * sig_cam))
    return True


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
