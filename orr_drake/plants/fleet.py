"""Starts and goals of a fleet of our robots (``fleet:``), and each robot's view of the layout.

The multi-robot diagram (``diagram.build_fleet_diagram``) gives every robot its own copy of
the episode layout with its own start and goal (``robot_layout``): the methods, the relation
graph and the monitor all read ``layout.start`` / ``layout.goal``, so nothing else changes.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from orr_drake.config import ScenarioConfig
from orr_drake.errors import LayoutError
from orr_drake.geometry import connected, grid_cell, occupancy_grid
from orr_drake.plants.layout import GRID_RESOLUTION, Layout
from orr_drake.seeding import STREAM_FLEET, episode_rng

#: Tries of the pattern's rotation before the layout is refused.
FLEET_TRIES = 200
#: Extra distance (m) between a fleet start and an ORCA agent's first position, beyond
#: both radii, and between two fleet points beyond the separation constraint.
START_GAP = 0.3


@dataclass(frozen=True)
class FleetTasks:
    """Start poses ``(N, 3)`` ``[x, y, heading]`` and goals ``(N, 2)`` of N robots."""

    starts: np.ndarray
    goals: np.ndarray

    def __len__(self) -> int:
        return len(self.starts)


def fleet_scenario(cfg: ScenarioConfig) -> ScenarioConfig:
    """``cfg`` as the fleet diagram runs it: with ``fleet.replace_orca_robots`` and a fleet
    of N > 1, N − 1 fewer ORCA robots (never below 0). Other scenarios are returned as is."""
    n = cfg.fleet.size
    if n <= 1 or not cfg.fleet.replace_orca_robots:
        return cfg
    lo, hi = cfg.robots.count
    count = (max(0, lo - (n - 1)), max(0, hi - (n - 1)))
    return dataclasses.replace(cfg, robots=dataclasses.replace(cfg.robots, count=count))


def antipodal_points(n: int, center: np.ndarray, radius: float, phase: float,
                     jitter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Starts and goals of the antipodal pattern: robot i at angle ``phase + 2π i / n`` on
    the circle, its goal at the opposite point (CrowdNav's circle crossing, for robots).

    ``jitter (n, 2, 2)`` is added to each start (``[:, 0]``) and goal (``[:, 1]``).
    Returns ``(starts (n, 2), goals (n, 2))``.
    """
    ang = phase + 2.0 * np.pi * np.arange(n) / n
    unit = np.column_stack([np.cos(ang), np.sin(ang)])
    starts = center + radius * unit + jitter[:, 0]
    goals = center - radius * unit + jitter[:, 1]
    return starts, goals


def fleet_tasks(layout: Layout) -> FleetTasks:
    """Draw the fleet's starts and goals for ``layout`` (its seed and scenario's ``fleet``).

    Every point is clear of the static shapes and walls by the robot's radius +
    ``task.clearance`` (as ``generate_layout`` keeps a single robot's start and goal), at
    least ``min_separation`` + ``START_GAP`` from the other robots' points of the same kind,
    every start clear of the ORCA agents' first positions, and every goal reachable from its
    start on the static map. Each robot starts facing its goal.

    Raises:
        LayoutError: no rotation of the pattern satisfied this (names ``fleet.circle_radius``).
    """
    cfg = layout.scenario
    f = cfg.fleet
    n = f.size
    w, h = layout.size
    center = np.array(f.center if f.center else [w / 2, h / 2], dtype=float)
    clear = cfg.robot.radius + cfg.task.clearance  # as generate_layout keeps start and goal clear
    rng = episode_rng(layout.seed, STREAM_FLEET)
    inflate = cfg.robot.radius + GRID_RESOLUTION * np.sqrt(0.5)
    occ = occupancy_grid(layout.size, layout.boxes, layout.circles, inflate, GRID_RESOLUTION)
    agent_gap = (layout.agent_radii + cfg.robot.radius + START_GAP if len(layout.agent_radii)
                 else np.zeros(0))
    for _ in range(FLEET_TRIES):
        phase = rng.uniform(-np.pi, np.pi)
        jitter = rng.uniform(-f.jitter, f.jitter, (n, 2, 2))
        starts, goals = antipodal_points(n, center, f.circle_radius, phase, jitter)
        if not _points_ok(layout, starts, clear, f.min_separation) or not _points_ok(
                layout, goals, clear, f.min_separation):
            continue
        if len(agent_gap):
            d = np.linalg.norm(starts[:, None, :] - layout.agent_positions[None, :, :], axis=2)
            if np.any(d < agent_gap[None, :]):
                continue
        cells = [(grid_cell(s, GRID_RESOLUTION, occ.shape), grid_cell(g, GRID_RESOLUTION, occ.shape))
                 for s, g in zip(starts, goals, strict=True)]
        if not all(connected(occ, a, b) for a, b in cells):
            continue
        heading = np.arctan2(goals[:, 1] - starts[:, 1], goals[:, 0] - starts[:, 0])
        return FleetTasks(np.column_stack([starts, heading]), goals)
    raise LayoutError(f"{cfg.source or cfg.name}: field 'fleet.circle_radius': no rotation of the "
                      f"{f.pattern} pattern (radius {f.circle_radius:g} m around "
                      f"[{center[0]:g}, {center[1]:g}]) "
                      f"puts all {n} starts and goals clear of the obstacles and of each other in "
                      f"{FLEET_TRIES} tries; expected a circle inside the free part of the room")


def _points_ok(layout: Layout, points: np.ndarray, clear: float, separation: float) -> bool:
    w, h = layout.size
    if np.any(points[:, 0] < clear) or np.any(points[:, 0] > w - clear) or np.any(points[:, 1] < clear) \
            or np.any(points[:, 1] > h - clear):
        return False
    if np.any(layout.static_clearance(points) < clear):
        return False
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    np.fill_diagonal(d, np.inf)
    return bool(d.min() >= separation + START_GAP) if len(points) > 1 else True


def robot_layout(layout: Layout, tasks: FleetTasks, index: int) -> Layout:
    """Robot ``index``'s copy of ``layout``: the same scene with its own start and goal."""
    return dataclasses.replace(layout, start=tasks.starts[index].copy(), goal=tasks.goals[index].copy())


__all__ = ["FLEET_TRIES", "FleetTasks", "antipodal_points", "fleet_scenario", "fleet_tasks", "robot_layout"]
