"""Values passed on abstract ports: the world's objects and the detector's detections.

Both are frozen dataclasses of numpy arrays, one row per object. Systems read them from
``port.Eval(context)`` and must not mutate them (Drake hands out the cached object).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Object types of the paper's relation graph (section 3.2.1).
STATIC, DYNAMIC, TARGET = 0, 1, 2
TYPE_NAMES = ("static", "dynamic", "target")

#: Shapes: a circle of radius ``half_extents[:, 0]`` or an axis-aligned box.
CIRCLE, BOX = 0, 1

#: Kinds of objects, as small integer codes (index into this tuple).
KIND_NAMES = (
    "wall", "fixed", "chair", "table", "cabinet", "tree", "bench", "lamp_post", "plant",
    "desk", "bollard", "pedestrian", "robot", "vehicle", "goal", "other",
)


def kind_code(name: str) -> int:
    """Integer code of an object kind name (``other`` for unknown names)."""
    try:
        return KIND_NAMES.index(name)
    except ValueError:
        return KIND_NAMES.index("other")


@dataclass(frozen=True, eq=False)
class ObjectSet:
    """Ground-truth objects of the world at one tick (world frame, SI units).

    Rows are ordered static obstacles, then dynamic obstacles, then the target.
    """

    ids: np.ndarray  # (N,) int, stable over the episode
    types: np.ndarray  # (N,) int: STATIC / DYNAMIC / TARGET
    kinds: np.ndarray  # (N,) int: index into KIND_NAMES
    shapes: np.ndarray  # (N,) int: CIRCLE / BOX
    positions: np.ndarray  # (N, 2)
    velocities: np.ndarray  # (N, 2)
    accelerations: np.ndarray  # (N, 2)
    half_extents: np.ndarray  # (N, 2): (r, r) for circles

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def empty() -> ObjectSet:
        """No objects."""
        z2 = np.zeros((0, 2))
        zi = np.zeros(0, dtype=int)
        return ObjectSet(zi, zi, zi, zi, z2, z2, z2, z2)

    def dynamic_circles(self) -> np.ndarray:
        """Dynamic obstacles as ``(K, 3)`` circles ``[x, y, r]``."""
        m = self.types == DYNAMIC
        return np.column_stack([self.positions[m], self.half_extents[m, 0]])


@dataclass(frozen=True, eq=False)
class Detections:
    """Output of the object detector at one tick.

    Positions and velocities are expressed in the robot frame (x forward, y left);
    velocities are relative to the ground. ``truth_ids`` is for evaluation only: no
    navigation component may read it.
    """

    types: np.ndarray  # (N,) int
    kinds: np.ndarray  # (N,) int
    positions: np.ndarray  # (N, 2) robot frame
    velocities: np.ndarray  # (N, 2) robot frame, ground-relative
    sizes: np.ndarray  # (N, 2) half extents
    confidences: np.ndarray  # (N,) in (0, 1]
    truth_ids: np.ndarray  # (N,) int, evaluation only

    def __len__(self) -> int:
        return len(self.types)

    @staticmethod
    def empty() -> Detections:
        """No detections."""
        z = np.zeros(0)
        zi = np.zeros(0, dtype=int)
        z2 = np.zeros((0, 2))
        return Detections(zi, zi, z2, z2, z2, z, zi)
