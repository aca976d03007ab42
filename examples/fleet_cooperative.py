"""Four robots of ours in one Drake diagram: the paper's cooperative scene.

Runs one fleet episode of ``cooperative`` (four robots on crossing routes, each with its
own sensors, estimator, tracker, relation graph and method), prints each robot's outcome
and the fleet's figures, and draws the four paths into a PNG.

    python examples/fleet_cooperative.py [--seed 3] [--methods classical,orca,classical,classical]
        [--png fleet.png]
"""

from __future__ import annotations

import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, Rectangle  # noqa: E402

from orr_drake import build_fleet_diagram, load_scenario, simulate_fleet  # noqa: E402

COLORS = ("#1a59e6", "#0d9973", "#d97308", "#bf1a8c")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--methods", default="classical",
                        help="one method, or one per robot, comma-separated")
    parser.add_argument("--png", default="fleet.png")
    args = parser.parse_args()
    cfg = load_scenario("cooperative", {"fleet.size": 4})
    methods = args.methods.split(",")
    fleet = build_fleet_diagram(cfg, methods if len(methods) > 1 else methods[0], seed=args.seed)
    result = simulate_fleet(fleet)
    for i, r in enumerate(result.robots):
        print(f"robot {i} ({r.method}): {r.outcome}, {r.path_length:.1f} m in {r.nav_time:.1f} s")
    makespan = "-" if result.makespan is None else f"{result.makespan:.2f} s"
    print(f"all at their goals: {result.all_success}; makespan {makespan}; closest two robots came "
          f"{result.min_robot_distance:.2f} m (centre to centre; constraint {cfg.fleet.min_separation} m); "
          f"deadlocks {result.deadlocks}")

    lay = fleet.layout
    fig, ax = plt.subplots(figsize=(5.2, 6.6))
    ax.add_patch(Rectangle((0, 0), *lay.size, fill=False, lw=2, color="#444"))
    for b in lay.boxes:
        ax.add_patch(Rectangle(b[:2], b[2] - b[0], b[3] - b[1], color="#8c8073"))
    for i, r in enumerate(result.robots):
        c = COLORS[i % len(COLORS)]
        ax.plot(r.trajectory[:, 0], r.trajectory[:, 1], color=c, lw=1.8, label=f"robot {i} ({r.method})")
        ax.add_patch(Circle(fleet.tasks.starts[i, :2], cfg.robot.radius, color=c, alpha=0.35))
        ax.plot(*fleet.tasks.goals[i], marker="*", ms=13, color=c)
    ax.set_xlim(-0.5, lay.size[0] + 0.5)
    ax.set_ylim(-0.5, lay.size[1] + 0.5)
    ax.set_aspect("equal")
    ax.set_title(f"cooperative, 4 robots, seed {args.seed}: discs start, stars goals", fontsize=9)
    ax.legend(loc="upper center", fontsize=7, ncol=2, bbox_to_anchor=(0.5, -0.04))
    fig.tight_layout()
    fig.savefig(args.png, dpi=110)
    print(f"paths drawn to {args.png}")


if __name__ == "__main__":
    main()
