"""Planning benchmarks: the OMPL global plan per scenario and D* Lite per tick."""

from __future__ import annotations

import statistics
import time

import numpy as np

from orr_drake.config import builtin_scenario_names, load_scenario
from orr_drake.controllers.dstar_lite import DStarLite
from orr_drake.controllers.global_planner import plan_global_path
from orr_drake.controllers.local_planner import (
    dynamic_cost_update,
    nearest_free_cell,
    planner_step,
    static_cost_grid,
)
from orr_drake.objects import DYNAMIC, Tracks
from orr_drake.plants.layout import Layout, generate_layout


def bench_global_planner(seeds: range = range(5), **plan_kwargs) -> dict:
    """Median planning time (s) and path length (m) per built-in scenario over ``seeds``."""
    out = {}
    for name in builtin_scenario_names():
        cfg = load_scenario(name)
        times, lengths = [], []
        for seed in seeds:
            layout = generate_layout(cfg, seed)
            t0 = time.perf_counter()
            path = plan_global_path(layout, seed, **plan_kwargs)
            times.append(time.perf_counter() - t0)
            lengths.append(float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()))
        out[name] = {"median_s": statistics.median(times), "max_s": max(times),
                     "median_length_m": statistics.median(lengths)}
    return out


def scripted_pedestrians(layout: Layout, count: int = 6, speed: float = 1.0, seed: int = 0):
    """A function ``tick -> Tracks`` of ``count`` pedestrians (radius 0.25 m) walking back
    and forth across the room at ``speed`` m/s between the robot's start and goal rows."""
    rng = np.random.default_rng(seed)
    w, h = layout.size
    y = np.linspace(0.3, 0.7, count) * h + rng.uniform(-0.3, 0.3, count)
    x0 = rng.uniform(0.5, w - 0.5, count)
    sign = rng.choice([-1.0, 1.0], count)
    span = w - 1.0

    def at(tick: int, dt: float = 0.05) -> Tracks:
        s = (x0 - 0.5 + sign * speed * tick * dt) % (2 * span)  # reflect at the walls
        fwd = s < span
        x = np.where(fwd, 0.5 + s, 0.5 + 2 * span - s)
        vx = np.where(fwd, speed, -speed) * sign
        n = count
        z2 = np.zeros((n, 2))
        return Tracks(ids=np.arange(n), types=np.full(n, DYNAMIC), kinds=np.full(n, 11),
                      positions=np.column_stack([x, y]), velocities=np.column_stack([vx, np.zeros(n)]),
                      accelerations=z2, sizes=np.full((n, 2), 0.25), covariances=np.zeros((n, 6, 6)),
                      confidences=np.ones(n), truth_ids=np.arange(n))

    return at


def bench_dstar(ticks: int = 200, seed: int = 0, pedestrians: int = 6, resolution: float = 0.1,
                dt: float = 0.05, scenario: str = "indoor_dynamic") -> dict:
    """Time the D* Lite planner per tick on a layout of ``scenario`` (indoor_dynamic:
    100 x 150 cells; outdoor_semistructured: 300 x 400).

    ``pedestrians`` scripted tracks walk across the scene at 1 m/s; the robot advances
    0.5 m/s along its planned path. Timed per tick: the incremental update (move_start +
    update_cells + compute_shortest_path) alone, the whole ``planner_step`` (cost grid,
    update, path extraction), and the copy of the search state into a spare planner that
    ``DStarLitePlanner`` pays each tick to keep every Context's planner intact. The first
    tick's full search is reported apart.
    """
    layout = generate_layout(load_scenario(scenario), seed)
    static = static_cost_grid(layout, resolution)
    radius = layout.scenario.robot.radius
    peds = scripted_pedestrians(layout, pedestrians, 1.0, seed)
    # Warm the numba caches outside the timing.
    planner_step(None, static, layout.goal, layout.start, peds(0), resolution, radius)
    pose = layout.start[:2].copy()
    t0 = time.perf_counter()
    new_cost, _ = dynamic_cost_update(static, peds(0), resolution, radius)
    goal_cell = nearest_free_cell(static, layout.goal, resolution)
    planner = DStarLite(new_cost, goal_cell, nearest_free_cell(new_cost, pose, resolution), resolution)
    planner.compute_shortest_path()
    full_ms = (time.perf_counter() - t0) * 1e3
    full_exp = planner.expansions
    spare = planner.copy()
    update_ms, step_ms, copy_ms, changed_n, exps = [], [], [], [], []
    for k in range(1, ticks + 1):
        tracks = peds(k, dt)
        t0 = time.perf_counter()
        new_cost, changed = dynamic_cost_update(static, tracks, resolution, radius, 1.0, planner.cost_grid)
        start = nearest_free_cell(new_cost, pose, resolution)
        t1 = time.perf_counter()
        planner.reset_expansions()
        planner.move_start(start)
        planner.update_cells(changed, new_cost.ravel()[changed])
        planner.compute_shortest_path()
        t2 = time.perf_counter()
        cells = planner.path_array()
        t3 = time.perf_counter()
        planner.copy(into=spare)
        copy_ms.append((time.perf_counter() - t3) * 1e3)
        update_ms.append((t2 - t1) * 1e3)
        step_ms.append((t3 - t0) * 1e3)
        changed_n.append(len(changed))
        exps.append(planner.expansions)
        if len(cells) > 1:  # advance the robot 0.5 m/s towards the next cells
            target = (cells[min(3, len(cells) - 1)] + 0.5) * resolution
            d = target - pose
            n = np.linalg.norm(d)
            if n > 1e-9:
                pose = pose + d / n * min(n, 0.5 * dt)
    u, s = np.asarray(update_ms), np.asarray(step_ms)
    return {
        "scenario": scenario,
        "grid": list(static.shape),
        "ticks": ticks,
        "pedestrians": pedestrians,
        "full_search_ms": full_ms,
        "full_search_expansions": int(full_exp),
        "update_median_ms": float(np.median(u)),
        "update_p90_ms": float(np.percentile(u, 90)),
        "tick_median_ms": float(np.median(s)),
        "tick_p90_ms": float(np.percentile(s, 90)),
        "copy_median_ms": float(np.median(copy_ms)),
        "changed_cells_median": float(np.median(changed_n)),
        "changed_cells_max": int(np.max(changed_n)),
        "expansions_median": float(np.median(exps)),
        "expansions_p90": float(np.percentile(exps, 90)),
    }
