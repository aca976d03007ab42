"""Evaluate a method over many seeds of a scenario: outcomes, path length ratio, time.

    python benchmarks/classical_eval.py indoor_dynamic --episodes 50 [--method classical]

The path length ratio divides the driven path by the shortest collision-free static path
(8-connected grid A* at 0.1 m on the map inflated by the robot's radius, then shortcut),
for successful episodes. The full evaluation harness (issue 6) supersedes this script.
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

import numpy as np

from orr_drake.config import load_scenario
from orr_drake.controllers.global_planner import grid_astar_path
from orr_drake.plants.layout import generate_layout
from orr_drake.runner import run_episode


def shortest_static_path(layout) -> float:
    """Length of the shortest collision-free static path (grid A* + shortcut)."""
    path = grid_astar_path(layout, layout.start[:2], layout.goal, layout.scenario.robot.radius)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if path is not None else float("nan")


def main() -> None:
    """Run the evaluation and print one line per episode and a summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--method", default="classical")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0, help="first episode seed")
    args = ap.parse_args()
    cfg = load_scenario(args.scenario)
    counts: Counter = Counter()
    ratios, times, lengths = [], [], []
    t0 = time.perf_counter()
    for seed in range(args.seed, args.seed + args.episodes):
        r = run_episode(cfg, method=args.method, seed=seed)
        counts[r.outcome] += 1
        line = (f"seed {seed:3d} {r.outcome:9s} {r.collided_with:8s} path {r.path_length:6.2f} m "
                f"time {r.nav_time:6.2f} s")
        if r.success:
            best = shortest_static_path(generate_layout(cfg, seed))
            ratios.append(r.path_length / best)
            times.append(r.nav_time)
            lengths.append(r.path_length)
            line += f" ratio {ratios[-1]:.3f}"
        print(line, flush=True)
    n = args.episodes
    print(f"{cfg.name} {args.method} seeds {args.seed}-{args.seed + n - 1}: "
          f"success {counts['success']}/{n} ({100 * counts['success'] / n:.0f}%), "
          f"collision {counts['collision']}/{n} ({100 * counts['collision'] / n:.0f}%), "
          f"timeout {counts['timeout']}/{n}; successful episodes: path {np.mean(lengths):.2f} m, "
          f"ratio to shortest static path {np.mean(ratios):.3f}, time {np.mean(times):.2f} s; "
          f"wall {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
