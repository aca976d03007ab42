"""RGB-D-like object detector: typed detections with noise, confidence, FOV and glare."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem

from orr_drake.config import DetectorConfig, FaultConfig
from orr_drake.geometry import frame_rotation, ray_cast
from orr_drake.objects import TARGET, Detections, ObjectSet
from orr_drake.seeding import STREAM_DETECTOR, STREAM_DETECTOR_FAULT, CounterRng, tick_of
from orr_drake.systems.faults import merge_detections, phantom_detections


def miss_probability(cfg: DetectorConfig, lux: float) -> float:
    """Probability of missing a visible object: the base rate, growing linearly by
    ``glare_miss_per_klux`` per 1000 lx of illumination above ``glare_lux``."""
    glare = max(lux - cfg.glare_lux, 0.0) / 1000.0
    return float(np.clip(cfg.miss_rate + cfg.glare_miss_per_klux * glare, 0.0, 1.0))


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
    """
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
