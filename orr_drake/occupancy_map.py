"""ROS ``map_server`` occupancy-grid maps as the static world (``static.map`` of a scenario).

A map is a YAML file in the ``map_server`` format (``image``, ``resolution``, ``origin``,
``occupied_thresh``, ``free_thresh``, ``negate``, optional ``mode: trinary``) next to its
PGM or PNG image. A pixel of value p (0-255, or the mean of the colour channels) has
occupancy ``(255 - p) / 255`` (``p / 255`` with ``negate: 1``); above ``occupied_thresh`` it
is occupied, below ``free_thresh`` free, between the two unknown. Unknown cells are treated
as occupied: the robot is never planned, placed or driven through space the map does not
know to be free.

The occupied cells become axis-aligned boxes (runs of cells along each row, merged with the
identical runs of the rows below), which the rest of the package already handles: LiDAR
rays, collisions, planning, placement and the Meshcat view all see the map as fixed
structure. The room is the map's extent, with the map's lower-left corner at (0, 0): a point
``(x, y)`` of the map frame is ``(x - origin_x, y - origin_y)`` in the scenario. A map with
a rotated origin (yaw ≠ 0) is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from orr_drake.errors import ScenarioError

#: Largest map image (pixels per side) and most boxes the occupied cells may merge into:
#: beyond them every LiDAR ray would test too many boxes for a 0.05 s tick.
MAX_PIXELS = 4000
MAX_BOXES = 5000


@dataclass(frozen=True)
class OccupancyMap:
    """A loaded map: ``occupied (rows, cols)`` with row 0 at the *bottom* (y = 0), cell size
    ``resolution`` (m), the map frame's ``origin`` (x, y) of the lower-left corner, and the
    merged ``boxes (M, 4)`` as ``[xmin, ymin, xmax, ymax]`` in scenario coordinates."""

    path: str
    resolution: float
    origin: tuple[float, float]
    occupied: np.ndarray
    boxes: np.ndarray

    @property
    def size(self) -> tuple[float, float]:
        """The room (m): the image's width and height times the resolution."""
        rows, cols = self.occupied.shape
        return (cols * self.resolution, rows * self.resolution)


def _number(meta: dict[str, Any], key: str, source: str, default: float | None = None) -> float:
    value = meta.get(key, default)
    if value is None:
        raise ScenarioError(source, key, "missing; expected a number")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ScenarioError(source, key, f"expected a finite number, got {value!r:.40}")
    return float(value)


def _read_image(path: Path, source: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError

    if not path.is_file():
        raise ScenarioError(source, "image", f"no image file at '{path}'")
    try:
        with Image.open(path) as im:
            if max(im.size) > MAX_PIXELS:
                raise ScenarioError(source, "image", f"{im.size[0]} x {im.size[1]} pixels; expected at most "
                                    f"{MAX_PIXELS} per side")
            im.load()
            if im.mode in ("L", "P", "1", "I", "I;16", "F"):
                pixels = np.asarray(im.convert("L"), dtype=float)
            else:  # colour: map_server averages the channels (alpha ignored)
                pixels = np.asarray(im.convert("RGB"), dtype=float).mean(axis=2)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as exc:
        raise ScenarioError(source, "image", f"cannot read '{path.name}' as a PGM/PNG image "
                            f"({type(exc).__name__})") from None
    return pixels


def cells_to_boxes(occupied: np.ndarray, resolution: float) -> np.ndarray:
    """Occupied cells (row 0 at the bottom) as few axis-aligned boxes ``(M, 4)``.

    Runs of occupied cells along each row, each merged with the same run (same columns) of
    the rows above it; the boxes cover exactly the occupied cells and do not overlap.
    """
    rows, _ = occupied.shape
    open_runs: dict[tuple[int, int], int] = {}  # (c0, c1) -> first row of the growing box
    out: list[tuple[float, float, float, float]] = []

    def close(run: tuple[int, int], r0: int, r1: int) -> None:
        out.append((run[0] * resolution, r0 * resolution, run[1] * resolution, r1 * resolution))

    for r in range(rows + 1):
        runs: set[tuple[int, int]] = set()
        if r < rows:
            row = np.concatenate([[False], occupied[r], [False]])
            edges = np.flatnonzero(row[1:] != row[:-1])
            runs = {(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)}
        for run in sorted(set(open_runs) - runs):
            close(run, open_runs.pop(run), r)
        for run in runs - set(open_runs):
            open_runs[run] = r
    return np.array(sorted(out), dtype=float).reshape(-1, 4)


def load_occupancy_map(path: str | Path) -> OccupancyMap:
    """Read a ``map_server`` YAML and its image; one-line ``ScenarioError`` naming the map
    file and the field when anything is missing or out of range."""
    path = Path(path)
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ScenarioError(source, "", "no such map file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(source, "", f"cannot read the map file ({type(exc).__name__})") from None
    try:
        meta = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ScenarioError(source, "", f"not valid YAML{where}") from None
    if not isinstance(meta, dict):
        raise ScenarioError(source, "", "expected a mapping with image, resolution, origin, occupied_thresh, "
                            "free_thresh")
    image = meta.get("image")
    if not isinstance(image, str) or not image:
        raise ScenarioError(source, "image", "missing; expected the image file name")
    resolution = _number(meta, "resolution", source)
    if not 1e-3 <= resolution <= 10.0:
        raise ScenarioError(source, "resolution", f"expected a cell size in [0.001, 10] m, "
                            f"got {resolution:g}")
    origin = meta.get("origin", [0.0, 0.0, 0.0])
    if (not isinstance(origin, list) or len(origin) not in (2, 3)
            or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                       for v in origin)):
        raise ScenarioError(source, "origin", f"expected [x, y, yaw], got {origin!r:.60}")
    if len(origin) == 3 and origin[2] != 0:
        raise ScenarioError(source, "origin", f"a rotated map (yaw {origin[2]:g}) is not supported; "
                            "expected yaw 0")
    occ_t = _number(meta, "occupied_thresh", source, 0.65)
    free_t = _number(meta, "free_thresh", source, 0.196)
    if not 0.0 <= free_t < occ_t <= 1.0:
        raise ScenarioError(source, "free_thresh", f"expected 0 <= free_thresh < occupied_thresh <= 1, got "
                            f"free_thresh {free_t:g} and occupied_thresh {occ_t:g}")
    negate = meta.get("negate", 0)
    if negate not in (0, 1, False, True):
        raise ScenarioError(source, "negate", f"expected 0 or 1, got {negate!r:.40}")
    mode = meta.get("mode", "trinary")
    if mode not in ("trinary", "scale", "raw"):
        raise ScenarioError(source, "mode", f"expected trinary, scale or raw, got {mode!r:.40}")
    pixels = _read_image(path.parent / image, source)
    if mode == "raw":  # values are occupancy percentages (0-100), anything else unknown
        occupancy = np.where(pixels <= 100, pixels / 100.0, np.nan)
    else:
        occupancy = pixels / 255.0 if negate else (255.0 - pixels) / 255.0
    free = occupancy < free_t  # NaN (unknown) is not free
    occupied = np.flipud(~free)  # image row 0 is the top of the map; ours is y = 0
    boxes = cells_to_boxes(occupied, resolution)
    if len(boxes) > MAX_BOXES:
        raise ScenarioError(source, "resolution", f"the occupied cells merge into {len(boxes)} boxes; "
                            f"expected at most {MAX_BOXES} (use a coarser map)")
    if not free.any():
        raise ScenarioError(source, "image", "no free cell (every pixel is occupied or unknown)")
    return OccupancyMap(source, resolution, (float(origin[0]), float(origin[1])), occupied, boxes)
