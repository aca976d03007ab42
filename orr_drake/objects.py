"""Values passed on abstract ports: the world's objects and the detector's detections.

Both are frozen dataclasses of numpy arrays, one row per object. Systems read them from
``port.Eval(context)`` and must not mutate them (Drake hands out the cached object).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Self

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


class SharedOnCopy:
    """Values that copies may share: pydrake clones a port's or an abstract state's Python
    value with ``copy.deepcopy`` whenever it allocates or updates one (every diagram build
    and, for abstract state, every update), which for arrays of tracks, graphs or planner
    state costs more than the work itself. A value of such a class is never mutated once
    built (this module's contract: build a new one instead), so its copy is the value."""

    __slots__ = ()

    def __copy__(self) -> Self:
        return self

    def __deepcopy__(self, memo: dict) -> Self:
        return self


def kind_code(name: str) -> int:
    """Integer code of an object kind name (``other`` for unknown names)."""
    try:
        return KIND_NAMES.index(name)
    except ValueError:
        return KIND_NAMES.index("other")


@dataclass(frozen=True, eq=False)
class ObjectSet(SharedOnCopy):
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
class Detections(SharedOnCopy):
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


@dataclass(frozen=True, eq=False)
class Observations(SharedOnCopy):
    """Fused observations (detector + LiDAR) at one tick, in the robot frame.

    ``position_sigmas`` is the 1-σ position uncertainty (m) after fusion, per row;
    ``lidar_refined`` tells whether a LiDAR return refined the row's range.
    """

    types: np.ndarray  # (N,) int
    kinds: np.ndarray  # (N,) int
    positions: np.ndarray  # (N, 2) robot frame
    velocities: np.ndarray  # (N, 2) robot frame, ground-relative
    sizes: np.ndarray  # (N, 2) half extents
    confidences: np.ndarray  # (N,) in (0, 1]
    position_sigmas: np.ndarray  # (N,)
    lidar_refined: np.ndarray  # (N,) bool
    truth_ids: np.ndarray  # (N,) int, evaluation only

    def __len__(self) -> int:
        return len(self.types)

    @staticmethod
    def empty() -> Observations:
        """No observations."""
        z = np.zeros(0)
        zi = np.zeros(0, dtype=int)
        z2 = np.zeros((0, 2))
        return Observations(zi, zi, z2, z2, z2, z, z, np.zeros(0, dtype=bool), zi)


@dataclass(frozen=True, eq=False)
class Tracks(SharedOnCopy):
    """Confirmed object tracks at one tick, in the world frame.

    ``covariances`` are the 6×6 covariances of ``[px, py, vx, vy, ax, ay]``.
    """

    ids: np.ndarray  # (N,) int, stable track ids
    types: np.ndarray  # (N,) int
    kinds: np.ndarray  # (N,) int
    positions: np.ndarray  # (N, 2)
    velocities: np.ndarray  # (N, 2)
    accelerations: np.ndarray  # (N, 2)
    sizes: np.ndarray  # (N, 2) half extents
    covariances: np.ndarray  # (N, 6, 6)
    confidences: np.ndarray  # (N,) in [0, 1]
    truth_ids: np.ndarray  # (N,) int: truth id of the last associated detection (evaluation only)

    def __len__(self) -> int:
        return len(self.ids)

    @staticmethod
    def empty() -> Tracks:
        """No tracks."""
        z = np.zeros(0)
        zi = np.zeros(0, dtype=int)
        z2 = np.zeros((0, 2))
        return Tracks(zi, zi, zi, z2, z2, z2, z2, np.zeros((0, 6, 6)), z, zi)


@dataclass(frozen=True, eq=False)
class RelationGraphState(SharedOnCopy):
    """The dynamic relation graph at one tick (paper section 3.2).

    Node 0 is the robot, node 1 the goal, nodes 2.. the tracked objects (``node_ids``
    holds -1 for the robot, -2 for the goal, else the track id). Matrices are (N, N).
    """

    node_ids: np.ndarray  # (N,) int
    node_types: np.ndarray  # (N,) int: robot nodes carry type -1
    positions: np.ndarray  # (N, 2)
    velocities: np.ndarray  # (N, 2)
    strength: np.ndarray  # R_ij (eq 1 / eq 5), after pruning: 0 where pruned
    adjacency: np.ndarray  # A_ij (eq 2)
    weights: np.ndarray  # W_ij (eq 4)
    edges: np.ndarray  # bool: R_ij >= tau_r (kept after pruning)
    confidence: float  # Conf(t): mean R over edges
    complexity: float  # C(t) = alpha_d D(t) + alpha_v V(t)
    learning_rate: float  # eta(t), eq 10
    exploration: float  # epsilon(t), eq 10
    # Added by the relation-graph stage; defaulted so that older constructors still work.
    raw_strength: np.ndarray | None = None  # R_ij before pruning: the eq 5 history carried to the next tick
    external_attention: bool = False  # eq 4's Attn came from an external (learned) matrix this tick
    degraded: bool = False  # the robot's pose / velocity estimate was not finite: confidence forced to 0
    num_dropped: int = 0  # track rows dropped this tick (non-finite values, negative or repeated ids)

    def __len__(self) -> int:
        return len(self.node_ids)


def finite(a: np.ndarray, nan: float = 0.0, posinf: float = 0.0, neginf: float = 0.0) -> np.ndarray:
    """``np.nan_to_num`` with the given replacements, skipped (``a`` itself returned) when
    every entry is already finite: nan_to_num costs ~10 µs even on a clean small array,
    and the observation path calls it on every tick."""
    a = np.asarray(a)
    if np.isfinite(a).all():
        return a
    return np.nan_to_num(a, nan=nan, posinf=posinf, neginf=neginf)
