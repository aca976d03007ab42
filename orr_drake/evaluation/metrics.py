"""Episode metrics of §4.1: path length, ratio to the optimum, collisions, success."""

from __future__ import annotations

import math

import numpy as np

from orr_drake.plants.layout import Layout


def path_length(trajectory: np.ndarray) -> float:
    """Length of the driven polyline through the ``(T, ≥2)`` poses' positions (m)."""
    t = np.asarray(trajectory, dtype=float)
    if len(t) < 2:
        return 0.0
    xy = t.reshape(len(t), -1)[:, :2]
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def shortest_static_path(layout: Layout) -> float:
    """Length of the shortest collision-free path from start to goal through the static
    map (8-connected grid A* at 0.1 m on the map inflated by the robot's radius, then
    shortcut); NaN when there is none."""
    from orr_drake.controllers.global_planner import grid_astar_path

    path = grid_astar_path(layout, layout.start[:2], layout.goal, layout.scenario.robot.radius)
    if path is None or len(path) < 2:
        return float("nan")
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def longest_stop(trajectory: np.ndarray, dt: float, radius: float = 0.1) -> float:
    """Longest time (s) the robot stayed within ``radius`` of where it was at the start of
    that time: how long it stood (turning in place counts as standing), from poses
    ``(T, ≥2)`` one tick of ``dt`` apart."""
    p = np.asarray(trajectory, dtype=float)[:, :2]
    best, n = 0, len(p)
    for i in range(n):
        if n - 1 - i <= best:
            break  # no later start can stay longer
        d = np.hypot(p[i:, 0] - p[i, 0], p[i:, 1] - p[i, 1])
        away = np.flatnonzero(d > radius)
        best = max(best, (int(away[0]) if len(away) else n - i) - 1)
    return best * dt


def path_ratio(driven: float, optimal: float, success: bool) -> float:
    """Driven length over the optimum for a successful episode; NaN otherwise (a robot
    that stopped halfway would otherwise score a ratio below 1)."""
    if not success or not (optimal > 0) or not math.isfinite(optimal):
        return float("nan")
    return float(driven / optimal)


def count_collisions(trajectory: np.ndarray, radius: float, room: tuple[float, float] | None,
                     boxes: np.ndarray, circles: np.ndarray, dynamic: np.ndarray | None = None) -> int:
    """Number of collision *onsets* along a trajectory: steps whose swept disc touches an
    obstacle while the previous step's did not.

    Args:
        trajectory: ``(T, ≥2)`` robot positions, one per tick.
        radius: the robot's radius.
        room: ``(width, height)`` walls, or None.
        boxes: ``(M, 4)`` static boxes ``[xmin, ymin, xmax, ymax]``; circles ``(K, 3)`` ``[x, y, r]``.
        dynamic: optional ``(T, N, 3)`` moving discs ``[x, y, r]`` per tick.
    """
    from orr_drake.systems.monitor import check_step

    xy = np.asarray(trajectory, dtype=float).reshape(len(trajectory), -1)[:, :2]
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 4)
    circles = np.asarray(circles, dtype=float).reshape(-1, 3)
    count, touching = 0, False
    for k in range(len(xy) - 1):
        if dynamic is not None and len(dynamic[k]):
            d0, d1 = np.asarray(dynamic[k])[:, :2], np.asarray(dynamic[k + 1])[:, :2]
            dr = np.asarray(dynamic[k])[:, 2]
        else:
            d0 = d1 = np.zeros((0, 2))
            dr = np.zeros(0)
        hit = check_step(xy[k], xy[k + 1], radius, room, boxes, circles, d0, d1, dr).clearance <= 0.0
        if hit and not touching:
            count += 1
        touching = hit
    return count


def is_success(reached_goal: bool, nav_time: float, time_limit: float, collisions: int) -> bool:
    """§4.1's success: the goal reached within the time limit, without any collision."""
    return bool(reached_goal) and nav_time <= time_limit and collisions == 0


__all__ = ["count_collisions", "is_success", "path_length", "path_ratio", "shortest_static_path"]
