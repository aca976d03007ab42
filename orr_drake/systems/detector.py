"""RGB-D-like object detector: typed detections with noise, confidence, FOV and glare."""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from orr_drake.config import DetectorConfig, FaultConfig
from orr_drake.geometry import frame_rotation, ray_cast
from orr_drake.objects import DYNAMIC, TARGET, Detections, ObjectSet
from orr_drake.seeding import STREAM_DETECTOR, STREAM_DETECTOR_FAULT, CounterRng, tick_of
from orr_drake.systems.faults import merge_detections, phantom_detections


def miss_probability(cfg: DetectorConfig, lux: float) -> float:
    """Probability of missing a visible object: the base rate, growing linearly by
    ``glare_miss_per_klux`` per 1000 lx of illumination above ``glare_lux``."""
    glare = max(lux - cfg.glare_lux, 0.0) / 1000.0
    p = float(cfg.miss_rate + cfg.glare_miss_per_klux * glare)
    # np.clip(p, 0, 1) on plain floats (NaN stays NaN).
    return p if p != p else (0.0 if p < 0.0 else (1.0 if p > 1.0 else p))


def detect(
    pose: np.ndarray,
    objects: ObjectSet,
    cfg: DetectorConfig,
    lux: float,
    room: tuple[float, float] | None,
    occluders: tuple[np.ndarray, np.ndarray],
    rng: np.random.Generator,
) -> Detections:
    """Detections of the objects in range, inside the field of view and not hidden.

    An object is hidden when the ray to its centre meets something (``occluders`` =
    boxes, circles, plus the dynamic obstacles) well before the object's own extent.
    Position noise grows with range; confidence falls with range and glare.

    Compiled version of ``detect_reference`` (same arguments, draws and results).
    """
    boxes, circles = occluders
    if not (isinstance(pose, np.ndarray) and pose.dtype == np.float64 and pose.shape == (3,)
            and _is_f64(objects.positions, objects.half_extents, objects.velocities, circles)
            and circles.ndim == 2 and circles.shape[1] == 3):
        return detect_reference(pose, objects, cfg, lux, room, occluders, rng)
    range_max = cfg.range_max
    m = objects.types != TARGET
    rel_w = objects.positions[m] - pose[:2]
    # numpy's arctan2 on the reference's arrays (not libm's: they differ on AVX-512 machines).
    heading = np.arctan2(rel_w[:, 1], rel_w[:, 0])
    idx, dist, extent, angles, circles = _candidates_nb(
        m, rel_w, heading, objects.types, objects.positions, objects.half_extents, float(pose[2]),
        float(range_max), float(np.deg2rad(cfg.fov_deg) / 2), circles, DYNAMIC,
    )
    k = len(idx)
    if k == 0:
        return Detections.empty()
    free = ray_cast(pose[:2], angles, range_max + 5.0, room, boxes, circles)
    seen = _seen_nb(free, dist, extent, rng.random(k), miss_probability(cfg, lux))
    idx = idx[seen]
    n = len(idx)
    if n == 0:
        return Detections.empty()
    rot = frame_rotation(pose[2])  # world -> robot frame
    pos = (objects.positions[idx] - pose[:2]) @ rot.T
    pos_noise = rng.standard_normal((n, 2))
    vel = objects.velocities[idx] @ rot.T
    vel_noise = rng.standard_normal((n, 2))
    glare = max(lux - cfg.glare_lux, 0.0) / 1000.0
    conf = _noisy_nb(pos, pos_noise, vel, vel_noise, dist[seen], rng.uniform(0.85, 1.0, n),
                     float(cfg.position_sigma), float(cfg.velocity_sigma), float(range_max), float(glare))
    return Detections(
        types=objects.types[idx],
        kinds=objects.kinds[idx],
        positions=pos,
        velocities=vel,
        sizes=objects.half_extents[idx],
        confidences=conf,
        truth_ids=objects.ids[idx],
    )


def _is_f64(*arrays: object) -> bool:
    return all(isinstance(a, np.ndarray) and a.dtype == np.float64 for a in arrays)


def detect_reference(
    pose: np.ndarray,
    objects: ObjectSet,
    cfg: DetectorConfig,
    lux: float,
    room: tuple[float, float] | None,
    occluders: tuple[np.ndarray, np.ndarray],
    rng: np.random.Generator,
) -> Detections:
    """Plain numpy reference of ``detect`` (which runs it for inputs off its fast path)."""
    m = objects.types != TARGET
    rel_w = objects.positions[m] - pose[:2]
    dist = np.hypot(rel_w[:, 0], rel_w[:, 1])
    bearing = (np.arctan2(rel_w[:, 1], rel_w[:, 0]) - pose[2] + np.pi) % (2 * np.pi) - np.pi
    extent = np.hypot(objects.half_extents[m, 0], objects.half_extents[m, 1])
    cand = (dist - extent < cfg.range_max) & (np.abs(bearing) <= np.deg2rad(cfg.fov_deg) / 2)
    idx = np.flatnonzero(m)[cand]
    if len(idx) == 0:
        return Detections.empty()
    boxes, circles = occluders
    circles = np.vstack([circles, objects.dynamic_circles()])
    angles = pose[2] + bearing[cand]
    free = ray_cast(pose[:2], angles, cfg.range_max + 5.0, room, boxes, circles)
    visible = free >= dist[cand] - extent[cand] - 0.05
    p_miss = miss_probability(cfg, lux)
    seen = visible & (rng.random(len(idx)) >= p_miss)
    idx = idx[seen]
    n = len(idx)
    if n == 0:
        return Detections.empty()
    d = dist[cand][seen]
    rot = frame_rotation(pose[2])  # world -> robot frame
    sigma_p = cfg.position_sigma * (1.0 + d / cfg.range_max)
    pos = (objects.positions[idx] - pose[:2]) @ rot.T + sigma_p[:, None] * rng.standard_normal((n, 2))
    vel = objects.velocities[idx] @ rot.T + cfg.velocity_sigma * rng.standard_normal((n, 2))
    glare = max(lux - cfg.glare_lux, 0.0) / 1000.0
    conf = (1.0 - 0.4 * d / cfg.range_max - 0.2 * glare) * rng.uniform(0.85, 1.0, n)
    return Detections(
        types=objects.types[idx].copy(),
        kinds=objects.kinds[idx].copy(),
        positions=pos,
        velocities=vel,
        sizes=objects.half_extents[idx].copy(),
        confidences=np.clip(conf, 0.05, 1.0),
        truth_ids=objects.ids[idx].copy(),
    )


# Compiled loops of ``detect``: ``detect_reference``'s numpy operations element by element,
# in its order (no fastmath). Only hypot runs here (numpy's hypot is libm's on every CPU);
# arctan2, cos and sin stay numpy calls, whose kernels differ from libm's on AVX-512.


@njit(cache=True, error_model="numpy")
def _candidates_nb(mask, rel, heading, types, positions, half_extents, th, range_max, half_fov, circles,
                   dynamic):  # pragma: no cover
    """Non-target objects (``mask``; ``rel``, ``heading``: their offsets from the robot and
    the offsets' arctan2) in range and inside the field of view: their rows, ranges,
    extents and world bearings; and the occluding circles with the dynamic objects added."""
    n = types.shape[0]
    idx = np.empty(n, dtype=np.int64)
    dist = np.empty(n)
    extent = np.empty(n)
    angles = np.empty(n)
    k = 0
    nd = 0
    j = 0
    for i in range(n):
        if types[i] == dynamic:
            nd += 1
        if not mask[i]:
            continue
        d = math.hypot(rel[j, 0], rel[j, 1])
        bearing = (heading[j] - th + np.pi) % (2 * np.pi) - np.pi
        j += 1
        e = math.hypot(half_extents[i, 0], half_extents[i, 1])
        if d - e < range_max and abs(bearing) <= half_fov:
            idx[k] = i
            dist[k] = d
            extent[k] = e
            angles[k] = th + bearing
            k += 1
    nc = circles.shape[0]
    occ = np.empty((nc + nd, 3))
    for i in range(nc):
        occ[i, 0] = circles[i, 0]
        occ[i, 1] = circles[i, 1]
        occ[i, 2] = circles[i, 2]
    j = nc
    for i in range(n):
        if types[i] == dynamic:
            occ[j, 0] = positions[i, 0]
            occ[j, 1] = positions[i, 1]
            occ[j, 2] = half_extents[i, 0]
            j += 1
    return idx[:k], dist[:k], extent[:k], angles[:k], occ


@njit(cache=True, error_model="numpy")
def _seen_nb(free, dist, extent, draws, p_miss):  # pragma: no cover
    """Candidates visible (no occluder well in front) and not missed."""
    seen = np.empty(free.shape[0], dtype=np.bool_)
    for i in range(free.shape[0]):
        seen[i] = (free[i] >= dist[i] - extent[i] - 0.05) and (draws[i] >= p_miss)
    return seen


@njit(cache=True, error_model="numpy")
def _noisy_nb(pos, pos_noise, vel, vel_noise, d, u, position_sigma, velocity_sigma, range_max,
              glare):  # pragma: no cover
    """Adds the range-scaled position noise and the velocity noise in place; returns the
    confidences, clipped to [0.05, 1]."""
    n = d.shape[0]
    conf = np.empty(n)
    for i in range(n):
        sigma = position_sigma * (1.0 + d[i] / range_max)
        pos[i, 0] = pos[i, 0] + sigma * pos_noise[i, 0]
        pos[i, 1] = pos[i, 1] + sigma * pos_noise[i, 1]
        vel[i, 0] = vel[i, 0] + velocity_sigma * vel_noise[i, 0]
        vel[i, 1] = vel[i, 1] + velocity_sigma * vel_noise[i, 1]
        c = (1.0 - 0.4 * d[i] / range_max - 0.2 * glare) * u[i]
        if c == c:  # np.clip: NaN stays NaN
            c = 0.05 if c < 0.05 else (1.0 if c > 1.0 else c)
        conf[i] = c
    return conf


class ObjectDetector(LeafSystem):
    """Stand-in for the paper's YOLO + PointPillars detector; direct feedthrough.

    Input ports:
        pose: ``[x, y, theta]`` of the robot (ground truth: this is a sensor).
        objects: ``ObjectSet`` from the world.
    Output ports:
        detections: ``Detections`` in the robot frame (none during a ``detector_blackout``
            window of ``faults``; phantoms added at ``detector_false_positive_rate``).
    """

    def __init__(
        self,
        cfg: DetectorConfig,
        room: tuple[float, float] | None,
        boxes: np.ndarray,
        circles: np.ndarray,
        illumination=lambda t: 800.0,
        dt: float = 0.05,
        seed: int = 0,
        faults: FaultConfig | None = None,
    ) -> None:
        super().__init__()
        self._cfg = cfg
        self._faults = faults or FaultConfig()
        self._fault_rng = CounterRng(seed, STREAM_DETECTOR_FAULT)
        self._room = room
        self._occluders = (
            np.asarray(boxes, dtype=float).reshape(-1, 4),
            np.asarray(circles, dtype=float).reshape(-1, 3),
        )
        self._illumination = illumination
        self._dt = float(dt)
        self._rng = CounterRng(seed, STREAM_DETECTOR)
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._objects = self.DeclareAbstractInputPort("objects", AbstractValue.Make(ObjectSet.empty()))
        self.DeclareAbstractOutputPort(
            "detections", lambda: AbstractValue.Make(Detections.empty()), self._calc
        )

    def _calc(self, context: Context, output: AbstractValue) -> None:
        t = context.get_time()
        if self._faults.active("detector_blackout", t):
            output.set_value(Detections.empty())
            return
        tick = tick_of(t, self._dt)
        found = detect(self._pose.Eval(context), self._objects.Eval(context), self._cfg,
                       float(self._illumination(t)), self._room, self._occluders, self._rng.at(tick))
        if self._faults.detector_false_positive_rate > 0:
            phantoms = phantom_detections(self._faults, self._cfg, self._fault_rng.at(tick))
            found = merge_detections(found, phantoms)
        output.set_value(found)
