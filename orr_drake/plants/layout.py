"""Episode layouts: everything random about an episode, drawn from its seed.

``generate_layout(scenario, seed)`` places furniture, the robot's start and goal, the
pedestrians, other robots and vehicles, and guarantees that the start and goal are joined
by a route wide enough for the robot (checked on an inflated occupancy grid). The same
scenario and seed always give the same layout, whatever ran before in the process.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from orr_drake._kernels import seg_box_min_nb, seg_circle_min_nb
from orr_drake.config import AT_GOAL, AgentGroup, Box, ScenarioConfig
from orr_drake.errors import LayoutError
from orr_drake.geometry import (
    connected,
    grid_cell,
    occupancy_grid,
    point_box_distance,
)
from orr_drake.seeding import STREAM_LAYOUT, episode_rng, seed_problem

#: Occupancy-grid resolution for the route check (m). The grid is inflated by an extra
#: half cell diagonal so that a chain of free cell centres is free in continuous space.
GRID_RESOLUTION = 0.1
MAX_ATTEMPTS = 40
#: Furniture placement stops after this many obstacles in a row found no free spot.
SATURATED = 20
#: Draws per agent of a crossing pattern before it is left out (counts are reported).
PATTERN_TRIES = 200
#: Extra gap between agents' discs at their starts and goals in a crossing pattern
#: (CrowdNav's discomfort distance, which its generator uses the same way).
PATTERN_GAP = 0.2

@njit(cache=True)
def point_clearance_nb(x: float, y: float, w: float, h: float, boxes: np.ndarray, circles: np.ndarray
                       ) -> float:
    """``Layout.static_clearance`` of one point, in the reference's arithmetic: the walls,
    ``point_box_distance`` (hypot of the gaps outside each box) and the circles' centre
    distance sqrt(dx² + dy²) less the radius."""
    d = min(min(min(x, w - x), y), h - y)
    for k in range(boxes.shape[0]):
        dx = max(max(boxes[k, 0] - x, x - boxes[k, 2]), 0.0)
        dy = max(max(boxes[k, 1] - y, y - boxes[k, 3]), 0.0)
        d = min(d, math.hypot(dx, dy))
    for k in range(circles.shape[0]):
        dx = x - circles[k, 0]
        dy = y - circles[k, 1]
        d = min(d, math.sqrt(dx * dx + dy * dy) - circles[k, 2])
    return d


@dataclass(eq=False)
class Layout:
    """The random draw of one episode (static map, start, goal, agents, vehicles).

    Arrays: ``boxes (M, 4)`` as [xmin, ymin, xmax, ymax]; ``circles (K, 3)`` as [x, y, r];
    ``start (3,)`` as [x, y, heading]; ``goal (2,)``.
    """

    scenario: ScenarioConfig
    seed: int
    size: tuple[float, float]
    boxes: np.ndarray
    box_kinds: tuple[str, ...]
    circles: np.ndarray
    circle_kinds: tuple[str, ...]
    start: np.ndarray
    goal: np.ndarray
    friction: float
    illumination_mean: float
    illumination_amplitude: float
    agent_positions: np.ndarray
    agent_goals: np.ndarray
    agent_radii: np.ndarray
    agent_speeds: np.ndarray
    agent_kinds: tuple[str, ...]
    routes: tuple[np.ndarray, ...] = ()
    vehicle_routes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    vehicle_s0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vehicle_speeds: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vehicle_radius: float = 0.9
    attempts: int = 1
    #: Per agent, what it does at its goal: an index into ``config.AT_GOAL``.
    agent_modes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    #: Per agent, where it started (the other end for ``at_goal: return``).
    agent_starts: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    @property
    def num_static(self) -> int:
        """Number of static obstacles (boxes plus circles)."""
        return len(self.boxes) + len(self.circles)

    def illumination(self, t: float) -> float:
        """Scene illumination (lux) at time ``t``."""
        period = self.scenario.world.illumination_period_s
        if period <= 0 or self.illumination_amplitude == 0:
            return self.illumination_mean
        return self.illumination_mean + self.illumination_amplitude * np.sin(2 * np.pi * t / period)

    def static_clearance(self, points: np.ndarray) -> np.ndarray:
        """Distance from points ``(P, 2)`` to the nearest static obstacle or wall."""
        w, h = self.size
        if len(points) == 1:
            # One point (sampling at reset, thousands of calls): the same arithmetic in scalars.
            x, y = float(points[0, 0]), float(points[0, 1])
            return np.array([point_clearance_nb(x, y, w, h, self.boxes, self.circles)])
        d = np.minimum.reduce(
            [points[:, 0], w - points[:, 0], points[:, 1], h - points[:, 1]]
        )
        if len(self.boxes):
            d = np.minimum(d, point_box_distance(points, self.boxes).min(axis=1))
        if len(self.circles):
            dc = np.linalg.norm(points[:, None, :] - self.circles[None, :, :2], axis=2)
            d = np.minimum(d, (dc - self.circles[None, :, 2]).min(axis=1))
        return d

    def line_clear(self, a: np.ndarray, b: np.ndarray, radius: float) -> bool:
        """True when a disc of ``radius`` can slide from ``a`` to ``b`` past static shapes."""
        if len(self.boxes) and seg_box_min_nb(a[0], a[1], b[0], b[1], self.boxes) < radius:
            return False
        if len(self.circles) and seg_circle_min_nb(a[0], a[1], b[0], b[1], self.circles) < radius:
            return False
        w, h = self.size
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        return bool(lo[0] >= radius and lo[1] >= radius and hi[0] <= w - radius and hi[1] <= h - radius)


def regions_or_room(regions: list[Box], size: tuple[float, float]) -> np.ndarray:
    """``regions`` as ``(M, 4)`` boxes ``[xmin, ymin, xmax, ymax]``; the whole room when empty."""
    if not regions:
        return np.array([[0.0, 0.0, size[0], size[1]]])
    return np.array(
        [
            [r.center[0] - r.size[0] / 2, r.center[1] - r.size[1] / 2,
             r.center[0] + r.size[0] / 2, r.center[1] + r.size[1] / 2]
            for r in regions
        ]
    )


def _sample_in(rng: np.random.Generator, regions: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """A uniform point in one of ``regions`` (``(R, 4)`` boxes), the region drawn in
    proportion to its area after ``margin``: the draws of ``rng.choice(R, p=areas / sum)``
    then ``rng.uniform(lo, hi)``, bit for bit, without their per-call checks (they were
    ~85 us of a sample's ~95 at every reset; tests/test_layout.py compares the streams)."""
    if len(regions) == 1:
        # rng.choice(1, p=[1.0]) draws one uniform double and returns 0.
        rng.random()
        k = 0
    else:
        k = _choice_index(rng, _region_shares(regions, margin))
    # In Python floats: the same IEEE operations as the arrays' (np.maximum is ``max`` here,
    # no NaN), at a fraction of the per-call cost (a reset samples ~700 points).
    x0, y0, x1, y1 = regions[k].tolist()
    lx, ly = x0 + margin, y0 + margin
    hx, hy = max(x1 - margin, lx), max(y1 - margin, ly)
    # rng.uniform(lo, hi) is lo + (hi - lo) * one double per element, in order.
    u, v = rng.random(2).tolist()
    return np.array([lx + (hx - lx) * u, ly + (hy - ly) * v])


#: ``_region_shares`` by (regions' bytes, margin): a reset samples the same few region sets
#: hundreds of times. Bounded: cleared when it grows past ``_SHARES_MAX`` entries.
_SHARES: dict[tuple[bytes, str, tuple[int, ...], float], list[float]] = {}
_SHARES_MAX = 256


def _region_shares(regions: np.ndarray, margin: float) -> list[float]:
    """Each region's share of the total area after ``margin`` (``p`` of the region draw)."""
    key = (regions.tobytes(), regions.dtype.str, regions.shape, float(margin))
    shares = _SHARES.get(key)
    if shares is None:
        areas = np.prod(np.maximum(regions[:, 2:] - regions[:, :2] - 2 * margin, 1e-9), axis=1)
        shares = (areas / areas.sum()).tolist()
        if len(_SHARES) >= _SHARES_MAX:
            _SHARES.clear()
        _SHARES[key] = shares
    return shares


def _choice_index(rng: np.random.Generator, p: list[float]) -> int:
    """``rng.choice(len(p), p=p)`` for a valid ``p``: the first index whose normalised
    cumulative sum exceeds one uniform double (numpy's own cumsum, normalisation and
    right-sided search, in Python floats: the same IEEE operations in the same order)."""
    cdf, acc = [], 0.0
    for x in p:
        acc += x
        cdf.append(acc)
    total = cdf[-1]
    return bisect.bisect_right([c / total for c in cdf], rng.random())


#: Regions the compiled samplers handle: numpy sums fewer than 8 numbers in order (its
#: pairwise sum unrolls 8 accumulators beyond), so their region shares are numpy's bits.
MAX_COMPILED_REGIONS = 7


@njit(cache=True)
def _choice_nb(rng, p):  # pragma: no cover - compiled
    """``_choice_index`` compiled: the first index whose normalised cumulative sum exceeds
    one uniform double (the same adds and divisions in the same order)."""
    total = 0.0
    for x in p:
        total += x
    u = rng.random()
    acc = 0.0
    for i in range(p.shape[0]):
        acc += p[i]
        if acc / total > u:
            return i
    return p.shape[0] - 1  # not reached: the last share divides to 1.0


@njit(cache=True)
def _sample_in_nb(rng, regions, margin):  # pragma: no cover - compiled
    """``_sample_in`` compiled: numba's ``Generator.random`` draws numpy's own doubles from
    the same bit generator, so the stream and every operation are the reference's
    (``_region_shares``' areas and their in-order sum for up to ``MAX_COMPILED_REGIONS``)."""
    if regions.shape[0] == 1:
        rng.random()
        k = 0
    else:
        areas = np.empty(regions.shape[0])
        total = 0.0
        for i in range(regions.shape[0]):
            areas[i] = (max(regions[i, 2] - regions[i, 0] - 2 * margin, 1e-9)
                        * max(regions[i, 3] - regions[i, 1] - 2 * margin, 1e-9))
            total += areas[i]
        k = _choice_nb(rng, areas / total)
    lx, ly = regions[k, 0] + margin, regions[k, 1] + margin
    hx, hy = max(regions[k, 2] - margin, lx), max(regions[k, 3] - margin, ly)
    u = rng.random()
    v = rng.random()
    return lx + (hx - lx) * u, ly + (hy - ly) * v


@njit(cache=True)
def sample_free_points_nb(rng, n, regions, radius, tries, w, h, boxes, circles):  # pragma: no cover
    """``n`` calls of ``sample_free_point(rng, layout, radius, regions, tries=tries)`` in one:
    the points ``(n, 2)`` and which of them were found (the rest are None there)."""
    out = np.zeros((n, 2))
    found = np.zeros(n, np.bool_)
    for i in range(n):
        for _ in range(tries):
            x, y = _sample_in_nb(rng, regions, radius)
            if point_clearance_nb(x, y, w, h, boxes, circles) < radius:
                continue
            out[i, 0], out[i, 1] = x, y
            found[i] = True
            break
    return out, found


def sample_free_points(rng: np.random.Generator, layout: Layout, radius: float, regions: np.ndarray,
                       n: int, tries: int) -> np.ndarray:
    """The points ``(K, 2)`` of ``n`` calls of ``sample_free_point(rng, layout, radius,
    regions, tries=tries)`` that found one, in order, drawn from ``rng`` as those calls draw
    (compiled: one call instead of ``n`` × ``tries`` samples in Python)."""
    if len(regions) > MAX_COMPILED_REGIONS:
        pts = [sample_free_point(rng, layout, radius, regions, tries=tries) for _ in range(n)]
        return np.array([p for p in pts if p is not None]).reshape(-1, 2)
    w, h = layout.size
    pts, found = sample_free_points_nb(rng, int(n), np.ascontiguousarray(regions, dtype=float),
                                       float(radius), int(tries), float(w), float(h),
                                       layout.boxes, layout.circles)
    return pts[found]


def _box_array(boxes: list[Box]) -> np.ndarray:
    return regions_or_room(boxes, (0, 0)) if boxes else np.zeros((0, 4))


def sample_free_point(
    rng: np.random.Generator,
    layout: Layout,
    radius: float,
    regions: np.ndarray | None = None,
    avoid: np.ndarray | None = None,
    avoid_dist: float = 0.0,
    visible_from: np.ndarray | None = None,
    tries: int = 60,
) -> np.ndarray | None:
    """A random point clear of static shapes by ``radius`` (None when none was found).

    Optionally inside ``regions``, at least ``avoid_dist`` from each of ``avoid (N, 2)``,
    and reachable in a straight line from ``visible_from``.
    """
    if regions is None:
        regions = regions_or_room([], layout.size)
    for _ in range(tries):
        p = _sample_in(rng, regions, margin=radius)
        if layout.static_clearance(p[None])[0] < radius:
            continue
        if avoid is not None and len(avoid) and np.min(np.linalg.norm(avoid - p, axis=1)) < avoid_dist:
            continue
        if visible_from is not None and not layout.line_clear(visible_from, p, radius):
            continue
        return p
    return None


def _furniture_draw(rng: np.random.Generator, cfg: ScenarioConfig) -> tuple[np.ndarray, int, np.ndarray]:
    """The placement's regions, its count (density drawn from ``rng`` × the regions' area)
    and the kinds' normalised weights (count 0 when there is nothing to place)."""
    st = cfg.static
    regions = regions_or_room(st.regions, cfg.world.size)
    area = float(np.prod(regions[:, 2:] - regions[:, :2], axis=1).sum())
    density = rng.uniform(*st.density)
    n = int(round(density * area))
    weights = np.array([k.weight for k in st.kinds], dtype=float)
    if n == 0 or weights.sum() <= 0:
        return regions, 0, weights
    return regions, n, weights / weights.sum()


def _place_furniture_reference(
    rng: np.random.Generator,
    cfg: ScenarioConfig,
    fixed_boxes: np.ndarray,
    fixed_circles: np.ndarray,
    keep_out: np.ndarray,
    keep_out_radius: float,
) -> tuple[list[np.ndarray], list[str], list[np.ndarray], list[str]]:
    """``_place_furniture`` in Python and numpy: the reference the compiled one is tested
    against, and the path for more than ``MAX_COMPILED_REGIONS`` regions."""
    st = cfg.static
    regions, n, weights = _furniture_draw(rng, cfg)
    boxes: list[np.ndarray] = []
    bkinds: list[str] = []
    circles: list[np.ndarray] = []
    ckinds: list[str] = []
    if n == 0:
        return boxes, bkinds, circles, ckinds
    gap = st.min_gap
    misses = 0  # consecutive obstacles that found no free spot
    for _ in range(n):
        if misses >= SATURATED:
            break  # the regions are full: the rest would only burn tries (minutes at high density)
        misses += 1
        kind = st.kinds[_choice_index(rng, weights.tolist())]  # rng.choice(len(kinds), p=weights)
        # Overlap tests use bounding circles for circles and exact boxes for boxes.
        all_boxes = np.vstack([fixed_boxes, *boxes]) if boxes else fixed_boxes
        all_circles = np.vstack([fixed_circles, *circles]) if circles else fixed_circles
        for _try in range(25):
            if kind.shape == "circle":
                r = rng.uniform(*kind.size)
                c = _sample_in(rng, regions, margin=r)
                half = np.array([r, r])
            else:
                half = rng.uniform(*kind.size, size=2) / 2
                c = _sample_in(rng, regions, margin=0.0)
                c = np.clip(c, half, np.array(cfg.world.size) - half)
                r = float(np.hypot(*half))
            if np.min(np.linalg.norm(keep_out - c, axis=1)) < keep_out_radius + r:
                continue
            if kind.shape == "circle":
                if len(all_boxes) and point_box_distance(c[None], all_boxes).min() < r + gap:
                    continue
                if len(all_circles) and np.min(
                    np.linalg.norm(all_circles[:, :2] - c, axis=1) - all_circles[:, 2]
                ) < r + gap:
                    continue
                circles.append(np.array([c[0], c[1], r]))
                ckinds.append(kind.name)
            else:
                box = np.array([c[0] - half[0], c[1] - half[1], c[0] + half[0], c[1] + half[1]])
                grown = box + np.array([-gap, -gap, gap, gap])
                if len(all_boxes) and np.any(
                    (grown[0] < all_boxes[:, 2]) & (grown[2] > all_boxes[:, 0])
                    & (grown[1] < all_boxes[:, 3]) & (grown[3] > all_boxes[:, 1])
                ):
                    continue
                if len(all_circles) and np.min(
                    point_box_distance(all_circles[:, :2], box[None]).ravel() - all_circles[:, 2]
                ) < gap:
                    continue
                boxes.append(box)
                bkinds.append(kind.name)
            misses = 0
            break
    return boxes, bkinds, circles, ckinds


@njit(cache=True)
def _place_furniture_nb(rng, n, weights, is_circle, size_lo, size_hi, regions, w, h, fixed_boxes,
                        fixed_circles, keep_out, keep_out_radius, gap, saturated
                        ):  # pragma: no cover - compiled
    """``_place_furniture_reference``'s loops: rows ``(P, 4)`` of what was placed, in order
    (a box ``[x0, y0, x1, y1]`` or a circle ``[x, y, r, 0]``), each one's kind index and
    whether it is a circle. The same draws, tests and arithmetic (``rng.uniform(lo, hi)`` is
    ``lo + (hi − lo)·u``; ``np.clip`` is max then min; ``np.hypot`` is C's ``hypot``)."""
    placed = np.zeros((n, 4))
    kinds = np.zeros(n, np.int64)
    circle_of = np.zeros(n, np.bool_)
    count = 0
    # The fixed shapes, then the placed ones of each shape (the reference's vstacks).
    nb, nc = fixed_boxes.shape[0], fixed_circles.shape[0]
    boxes = np.zeros((nb + n, 4))
    boxes[:nb] = fixed_boxes
    circles = np.zeros((nc + n, 3))
    circles[:nc] = fixed_circles
    misses = 0
    for _ in range(n):
        if misses >= saturated:
            break
        misses += 1
        kind = _choice_nb(rng, weights)
        for _try in range(25):
            if is_circle[kind]:
                r = size_lo[kind] + (size_hi[kind] - size_lo[kind]) * rng.random()
                cx, cy = _sample_in_nb(rng, regions, r)
                hx, hy = r, r
            else:
                span = size_hi[kind] - size_lo[kind]
                hx = (size_lo[kind] + span * rng.random()) / 2
                hy = (size_lo[kind] + span * rng.random()) / 2
                cx, cy = _sample_in_nb(rng, regions, 0.0)
                cx, cy = min(max(cx, hx), w - hx), min(max(cy, hy), h - hy)
                r = math.hypot(hx, hy)
            near = math.inf
            for k in range(keep_out.shape[0]):
                dx, dy = keep_out[k, 0] - cx, keep_out[k, 1] - cy
                near = min(near, math.sqrt(dx * dx + dy * dy))
            if near < keep_out_radius + r:
                continue
            blocked = False
            if is_circle[kind]:
                for k in range(nb):
                    dx = max(max(boxes[k, 0] - cx, cx - boxes[k, 2]), 0.0)
                    dy = max(max(boxes[k, 1] - cy, cy - boxes[k, 3]), 0.0)
                    if math.hypot(dx, dy) < r + gap:
                        blocked = True
                        break
                for k in range(0 if blocked else nc):
                    dx, dy = circles[k, 0] - cx, circles[k, 1] - cy
                    if math.sqrt(dx * dx + dy * dy) - circles[k, 2] < r + gap:
                        blocked = True
                        break
                if blocked:
                    continue
                circles[nc, 0], circles[nc, 1], circles[nc, 2] = cx, cy, r
                nc += 1
                placed[count, 0], placed[count, 1], placed[count, 2] = cx, cy, r
            else:
                x0, y0, x1, y1 = cx - hx, cy - hy, cx + hx, cy + hy
                g0, g1, g2, g3 = x0 + (-gap), y0 + (-gap), x1 + gap, y1 + gap
                for k in range(nb):
                    if g0 < boxes[k, 2] and g2 > boxes[k, 0] and g1 < boxes[k, 3] and g3 > boxes[k, 1]:
                        blocked = True
                        break
                for k in range(0 if blocked else nc):
                    dx = max(max(x0 - circles[k, 0], circles[k, 0] - x1), 0.0)
                    dy = max(max(y0 - circles[k, 1], circles[k, 1] - y1), 0.0)
                    if math.hypot(dx, dy) - circles[k, 2] < gap:
                        blocked = True
                        break
                if blocked:
                    continue
                boxes[nb, 0], boxes[nb, 1], boxes[nb, 2], boxes[nb, 3] = x0, y0, x1, y1
                nb += 1
                placed[count, 0], placed[count, 1], placed[count, 2], placed[count, 3] = x0, y0, x1, y1
            kinds[count] = kind
            circle_of[count] = is_circle[kind]
            count += 1
            misses = 0
            break
    return placed[:count], kinds[:count], circle_of[:count]


def _place_furniture(
    rng: np.random.Generator,
    cfg: ScenarioConfig,
    fixed_boxes: np.ndarray,
    fixed_circles: np.ndarray,
    keep_out: np.ndarray,
    keep_out_radius: float,
) -> tuple[list[np.ndarray], list[str], list[np.ndarray], list[str]]:
    """The scenario's furniture around the fixed shapes, clear of ``keep_out`` by
    ``keep_out_radius``: boxes, their kinds, circles, their kinds. Compiled
    (``_place_furniture_nb``), bit for bit ``_place_furniture_reference`` (tested)."""
    st = cfg.static
    if len(st.regions) > MAX_COMPILED_REGIONS or not st.kinds:
        return _place_furniture_reference(rng, cfg, fixed_boxes, fixed_circles, keep_out, keep_out_radius)
    regions, n, weights = _furniture_draw(rng, cfg)
    if n == 0:
        return [], [], [], []
    placed, kinds, circle_of = _place_furniture_nb(
        rng, n, weights, np.array([k.shape == "circle" for k in st.kinds]),
        np.array([float(k.size[0]) for k in st.kinds]), np.array([float(k.size[1]) for k in st.kinds]),
        np.ascontiguousarray(regions, dtype=float), float(cfg.world.size[0]), float(cfg.world.size[1]),
        np.asarray(fixed_boxes, dtype=float).reshape(-1, 4),
        np.asarray(fixed_circles, dtype=float).reshape(-1, 3),
        np.asarray(keep_out, dtype=float), float(keep_out_radius), float(st.min_gap), SATURATED)
    names = [k.name for k in st.kinds]
    boxes = [row.copy() for row, c in zip(placed, circle_of, strict=True) if not c]
    circles = [row[:3].copy() for row, c in zip(placed, circle_of, strict=True) if c]
    bkinds = [names[k] for k, c in zip(kinds, circle_of, strict=True) if not c]
    ckinds = [names[k] for k, c in zip(kinds, circle_of, strict=True) if c]
    return boxes, bkinds, circles, ckinds


def generate_layout(cfg: ScenarioConfig, seed: int) -> Layout:
    """Draw the episode layout of ``cfg`` for ``seed``.

    Raises:
        LayoutError: no layout with a collision-free start→goal route for the robot's
            radius was found in ``MAX_ATTEMPTS`` draws.
    """
    problem = seed_problem(seed)
    if problem:
        raise LayoutError(f"{cfg.source or cfg.name}: seed: {problem}")
    seed = int(seed)
    size = (float(cfg.world.size[0]), float(cfg.world.size[1]))
    radius = cfg.robot.radius
    fixed_boxes = _box_array(cfg.static.fixed_boxes)
    fixed_circles = (
        np.array([[c.center[0], c.center[1], c.radius] for c in cfg.static.fixed_circles])
        if cfg.static.fixed_circles
        else np.zeros((0, 3))
    )
    start_regions = regions_or_room(cfg.task.start_regions, size)
    goal_regions = regions_or_room(cfg.task.goal_regions, size)
    fixed_start = _fixed_point(cfg, "start", fixed_boxes, fixed_circles)
    fixed_goal = _fixed_point(cfg, "goal", fixed_boxes, fixed_circles)
    # (field to blame, what went wrong, what would fix it) of the last failed attempt.
    failure = ("task.start_regions", "no start clear of the fixed structure was found",
               "start regions with free space")
    for attempt in range(MAX_ATTEMPTS):
        rng = episode_rng(seed, STREAM_LAYOUT, attempt)
        base = Layout(
            scenario=cfg, seed=seed, size=size, boxes=fixed_boxes, box_kinds=(),
            circles=fixed_circles, circle_kinds=(), start=np.zeros(3), goal=np.zeros(2),
            friction=0.0, illumination_mean=0.0, illumination_amplitude=0.0,
            agent_positions=np.zeros((0, 2)), agent_goals=np.zeros((0, 2)),
            agent_radii=np.zeros(0), agent_speeds=np.zeros(0), agent_kinds=(),
        )
        clear = radius + cfg.task.clearance
        if fixed_start is not None:
            start = fixed_start
        else:
            start = sample_free_point(rng, base, clear, start_regions)
            if start is None:
                continue
        goal = fixed_goal
        for _ in range(60 if goal is None else 0):
            g = sample_free_point(rng, base, clear, goal_regions, tries=5)
            if g is not None and np.linalg.norm(g - start) >= cfg.task.min_distance:
                goal = g
                break
        if goal is None:
            failure = ("task.min_distance",
                       f"no free goal at least {cfg.task.min_distance} m from the start",
                       "a smaller task.min_distance or larger goal regions")
            continue
        boxes, bkinds, circles, ckinds = _place_furniture(
            rng, cfg, fixed_boxes, fixed_circles, np.stack([start, goal]), clear
        )
        all_boxes = np.vstack([fixed_boxes, *boxes]) if boxes else fixed_boxes
        all_circles = np.vstack([fixed_circles, *circles]) if circles else fixed_circles
        inflate = radius + GRID_RESOLUTION * np.sqrt(0.5)
        occ = occupancy_grid(size, all_boxes, all_circles, inflate, GRID_RESOLUTION)
        if not connected(occ, grid_cell(start, GRID_RESOLUTION, occ.shape),
                         grid_cell(goal, GRID_RESOLUTION, occ.shape)):
            occ_fixed = occupancy_grid(size, fixed_boxes, fixed_circles, inflate, GRID_RESOLUTION)
            if connected(occ_fixed, grid_cell(start, GRID_RESOLUTION, occ.shape),
                         grid_cell(goal, GRID_RESOLUTION, occ.shape)):
                failure = ("static.density", "the furniture blocks every route from start to goal",
                           "a lower density")
            else:
                failure = ("static.map" if cfg.static.map else "static.fixed_boxes",
                           "the fixed structure blocks every route from start to goal",
                           f"a gap wider than {2 * inflate:.2f} m")
            continue
        heading = cfg.task.start[2] if len(cfg.task.start) == 3 else rng.uniform(-np.pi, np.pi)
        layout = Layout(
            scenario=cfg, seed=seed, size=size,
            boxes=all_boxes,
            box_kinds=tuple(["fixed"] * len(fixed_boxes) + bkinds),
            circles=all_circles,
            circle_kinds=tuple(["fixed"] * len(fixed_circles) + ckinds),
            start=np.array([start[0], start[1], heading]),
            goal=goal,
            friction=float(rng.uniform(*cfg.world.friction)),
            illumination_mean=float(rng.uniform(*cfg.world.illumination_lux)),
            illumination_amplitude=0.0,
            agent_positions=np.zeros((0, 2)), agent_goals=np.zeros((0, 2)),
            agent_radii=np.zeros(0), agent_speeds=np.zeros(0), agent_kinds=(),
            attempts=attempt + 1,
        )
        lo, hi = cfg.world.illumination_lux
        if cfg.world.illumination_period_s > 0:
            layout.illumination_mean = (lo + hi) / 2
            layout.illumination_amplitude = (hi - lo) / 2
        _place_agents(rng, layout)
        _place_vehicles(rng, layout)
        return layout
    field_name, what, expected = failure
    raise LayoutError(
        f"{cfg.source or cfg.name}: field '{field_name}': cannot make a layout with a "
        f"collision-free start-to-goal route for robot radius {radius} m in "
        f"{MAX_ATTEMPTS} attempts ({what}); expected {expected}"
    )


def _fixed_point(cfg: ScenarioConfig, name: str, boxes: np.ndarray, circles: np.ndarray) -> np.ndarray | None:
    """``task.start`` / ``task.goal`` as a point checked clear of the walls and the fixed
    structure by the robot's radius (None when not given)."""
    value = getattr(cfg.task, name)
    if not value:
        return None
    x, y = float(value[0]), float(value[1])
    w, h = float(cfg.world.size[0]), float(cfg.world.size[1])
    if point_clearance_nb(x, y, w, h, boxes, circles) < cfg.robot.radius:
        raise LayoutError(f"{cfg.source or cfg.name}: field 'task.{name}': [{x:g}, {y:g}] is within "
                          f"the robot radius {cfg.robot.radius} m of a wall or fixed obstacle; "
                          f"expected a free point")
    return np.array([x, y])


def _clear_of(q: np.ndarray, ends: list[np.ndarray], radii: list[float], r: float) -> bool:
    return all(np.linalg.norm(q - e) >= r + ra + PATTERN_GAP for e, ra in zip(ends, radii, strict=True))


def _place_crossing(rng: np.random.Generator, layout: Layout, group: AgentGroup, n: int,
                    others: list[tuple[np.ndarray, np.ndarray, float]],
                    ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Starts and goals of ``n`` agents of a crossing pattern around ``pattern_center``, as
    CrowdNav's generators draw them (``crowd_sim.py``), plus our static checks (each end
    inside the room and clear of static shapes):

    - ``circle_crossing``: the start at a uniform angle on the circle, jittered by
      ``U(-j, j)`` per axis; the goal its antipode; redrawn while the start is within the two
      radii plus ``PATTERN_GAP`` of any earlier agent's start or goal (``others``: the robot
      first).
    - ``square_crossing``: a side at random; the start uniform on that half of the square,
      redrawn while near an earlier start; the goal uniform on the other half, redrawn while
      near an earlier goal.

    An agent that found no place in ``PATTERN_TRIES`` draws is left out (counts are reported).
    """
    center = (np.array(group.pattern_center, dtype=float) if group.pattern_center
              else np.array(layout.size, dtype=float) / 2)
    r, half, width, jit = group.radius, group.square_width / 2, group.square_width, group.pattern_jitter
    out = []

    def free(q: np.ndarray) -> bool:
        return bool(layout.static_clearance(q[None])[0] >= r + 0.05)

    for _ in range(n):
        starts = [o[0] for o in others]
        goals = [o[1] for o in others]
        radii = [o[2] for o in others]
        placed = None
        if group.pattern == "circle_crossing":
            for _try in range(PATTERN_TRIES):
                angle = rng.random() * 2 * np.pi
                jitter = (rng.random(2) - 0.5) * 2 * jit
                p = center + group.circle_radius * np.array([np.cos(angle), np.sin(angle)]) + jitter
                g = 2 * center - p
                if free(p) and free(g) and _clear_of(p, starts + goals, radii + radii, r):
                    placed = (p, g)
                    break
        else:
            sign = -1.0 if rng.random() > 0.5 else 1.0
            p = g = None
            for _try in range(PATTERN_TRIES):
                q = center + np.array([rng.random() * half * sign, (rng.random() - 0.5) * width])
                if free(q) and _clear_of(q, starts, radii, r):
                    p = q
                    break
            for _try in range(PATTERN_TRIES if p is not None else 0):
                q = center + np.array([rng.random() * half * -sign, (rng.random() - 0.5) * width])
                if free(q) and _clear_of(q, goals, radii, r):
                    g = q
                    break
            if p is not None and g is not None:
                placed = (p, g)
        if placed is not None:
            others.append((placed[0], placed[1], r))
            out.append(placed)
    return out


def _place_agents(rng: np.random.Generator, layout: Layout) -> None:
    cfg = layout.scenario
    positions: list[np.ndarray] = []
    goals, radii, speeds, kinds, modes = [], [], [], [], []
    keep_away = np.stack([layout.start[:2], layout.goal])
    others = [(layout.start[:2], layout.goal, cfg.robot.radius)]  # for the crossing patterns
    for kind, group in (("pedestrian", cfg.pedestrians), ("robot", cfg.robots)):
        n = int(rng.integers(group.count[0], group.count[1] + 1))
        regions = regions_or_room(group.regions, layout.size)
        if group.pattern != "random":
            for p, g in _place_crossing(rng, layout, group, n, others):
                positions.append(p)
                goals.append(g)
                radii.append(group.radius)
                speeds.append(rng.uniform(*group.speed))
                kinds.append(kind)
                modes.append(AT_GOAL.index(group.at_goal))
            n = 0
        for _ in range(n):
            avoid = np.vstack([keep_away, *positions]) if positions else keep_away
            # Keep 1 m of free space around the robot's start and goal, and no overlaps.
            need = np.full(len(avoid), 2 * group.radius + 0.2)
            need[:2] = 1.0 + cfg.robot.radius + group.radius
            p = None
            for _try in range(60):
                q = sample_free_point(rng, layout, group.radius + 0.05, regions, tries=1)
                if q is not None and np.all(np.linalg.norm(avoid - q, axis=1) >= need):
                    p = q
                    break
            if p is None:
                continue  # a crowded layout holds fewer agents; counts are reported
            g = sample_free_point(rng, layout, group.radius + 0.05, regions, visible_from=p)
            positions.append(p)
            goals.append(p if g is None else g)
            radii.append(group.radius)
            speeds.append(rng.uniform(*group.speed))
            kinds.append(kind)
            modes.append(AT_GOAL.index(group.at_goal))
        for a in group.agents:  # scripted: no draws, placed as written
            positions.append(np.array(a.start, dtype=float))
            goals.append(np.array(a.goal, dtype=float))
            radii.append(group.radius)
            speeds.append(float(a.speed))
            kinds.append(kind)
            modes.append(AT_GOAL.index(a.at_goal))
            others.append((positions[-1], goals[-1], group.radius))
    layout.agent_modes = np.array(modes, dtype=int)
    layout.agent_starts = np.array(positions).reshape(-1, 2).copy()
    layout.agent_positions = np.array(positions).reshape(-1, 2)
    layout.agent_goals = np.array(goals).reshape(-1, 2)
    layout.agent_radii = np.array(radii, dtype=float)
    layout.agent_speeds = np.array(speeds, dtype=float)
    layout.agent_kinds = tuple(kinds)


def route_length(route: np.ndarray) -> float:
    """Length of a closed polyline route ``(P, 2)``."""
    return float(np.linalg.norm(np.roll(route, -1, axis=0) - route, axis=1).sum())


def route_point(route: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and unit direction at arc length ``s`` along a closed route."""
    seg = np.roll(route, -1, axis=0) - route
    lengths = np.linalg.norm(seg, axis=1)
    total = lengths.sum()
    s = s % total
    cum = np.concatenate([[0.0], np.cumsum(lengths)])
    k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(route) - 1))
    u = seg[k] / lengths[k]
    return route[k] + (s - cum[k]) * u, u


class RouteTable:
    """One closed route's segments, precomputed so that many arc lengths are located at
    once (``route_point`` does the same for one point, from scratch)."""

    def __init__(self, route: np.ndarray) -> None:
        self.starts = np.asarray(route, dtype=float)
        seg = np.roll(self.starts, -1, axis=0) - self.starts
        lengths = np.linalg.norm(seg, axis=1)
        self.units = seg / lengths[:, None]
        self.cum = np.concatenate([[0.0], np.cumsum(lengths)])
        self.total = float(self.cum[-1])

    def locate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions and unit directions ``(n, 2)`` at arc lengths ``s`` ``(n,)``."""
        s = np.asarray(s, dtype=float) % self.total
        k = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.starts) - 1)
        return self.starts[k] + (s - self.cum[k])[:, None] * self.units[k], self.units[k]


def _place_vehicles(rng: np.random.Generator, layout: Layout) -> None:
    cfg = layout.scenario.vehicles
    routes = tuple(np.array(r, dtype=float) for r in cfg.routes)
    n = int(rng.integers(cfg.count[0], cfg.count[1] + 1)) if routes else 0
    idx = np.arange(n) % max(len(routes), 1)
    s0 = np.zeros(n)
    for r in range(len(routes)):
        on_route = np.flatnonzero(idx == r)
        if len(on_route) == 0:
            continue
        total = route_length(routes[r])
        # Evenly spaced with a random offset and jitter, so vehicles never start overlapped.
        spacing = total / len(on_route)
        offset = rng.uniform(0, total)
        jitter = rng.uniform(-0.25, 0.25, size=len(on_route)) * spacing
        s0[on_route] = (offset + spacing * np.arange(len(on_route)) + jitter) % total
    layout.routes = routes
    layout.vehicle_routes = idx.astype(int)
    layout.vehicle_s0 = s0
    layout.vehicle_speeds = rng.uniform(*cfg.speed, size=n) if n else np.zeros(0)
    layout.vehicle_radius = cfg.radius
