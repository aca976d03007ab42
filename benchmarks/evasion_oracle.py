"""Diagnostic: how much of the evasion's failures is perception, how much its decision?

Runs whole episodes with the evasion (``controllers.evasion.EvasionGuard``) fed either the
robot's own tracks, as always (``--source tracks``), or the world's ground truth
(``--source truth``: every person's true position, velocity and radius, no velocity σ; the
LiDAR-only movers left out since the truth has them all). Everything else, the planner,
the governor and the people, runs as in an evaluation. With ``--source tracks`` the
outcomes are those of ``orr-nav evaluate`` (the same episodes); the difference between the
two is what perfect knowledge of where people are and how they move *now* would buy the
evasion's constant-velocity prediction.

This is a measurement, not a method: the truth reaches the evasion by replacing the
module's ``moving_tracks`` and ``scan_movers`` in this process only, and it is one tick
old (read before each step), so no controller in the library ever sees ground truth.

    python benchmarks/evasion_oracle.py examples/scenarios/blind_crowd.yaml --method classical \
        --episodes 50 --seed 0 --source truth [--set FIELD=VALUE ...] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

import orr_drake.controllers.evasion as evasion
from orr_drake.cli import _parse_overrides
from orr_drake.config import load_scenario
from orr_drake.diagram import build_navigation_diagram
from orr_drake.errors import OrrError
from orr_drake.fileio import write_json_atomic
from orr_drake.objects import DYNAMIC

OUTCOMES = {1: "success", 2: "collision", 3: "timeout"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--method", default="classical")
    ap.add_argument("--policy", default=None, help="policy file for the learned methods")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--source", choices=("tracks", "truth"), default="truth")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        print("--episodes: expected a positive integer", file=sys.stderr)
        return 2
    try:
        cfg = load_scenario(args.scenario, _parse_overrides(args.set))
    except OrrError as err:
        print(err, file=sys.stderr)
        return 2
    if not cfg.navigation.evasion:
        print(f"{args.scenario}: navigation.evasion is off; expected a scene with the evasion on "
              f"(or --set navigation.evasion=true)", file=sys.stderr)
        return 2
    truth: dict[str, tuple] = {}
    if args.source == "truth":
        evasion.moving_tracks = lambda tracks: truth["now"]
        evasion.scan_movers = lambda scan_tracks, tracks: (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0),
                                                           np.zeros(0))
    kwargs = {"policy": args.policy} if args.policy else None
    rows = []
    for seed in range(args.seed, args.seed + args.episodes):
        nav = build_navigation_diagram(cfg, args.method, seed, method_kwargs=kwargs)
        sim = Simulator(nav.diagram)
        sim.Initialize()
        ctx = sim.get_mutable_context()
        world = nav.system("world")
        world_ctx = world.GetMyContextFromRoot(ctx)
        k = 0
        while True:
            objects = world.GetOutputPort("objects").Eval(world_ctx)
            m = objects.types == DYNAMIC
            truth["now"] = (objects.positions[m].copy(), objects.velocities[m].copy(),
                            objects.half_extents[m].max(axis=1) if m.any() else np.zeros(0),
                            np.zeros(int(m.sum())))
            k += 1
            sim.AdvanceTo(k * cfg.control_period_s)
            status = np.asarray(nav.diagram.GetOutputPort("status").Eval(ctx))
            if status[0] != 0:
                break
        rows.append({"seed": seed, "outcome": OUTCOMES[int(status[0])],
                     "time_s": round(k * cfg.control_period_s, 2)})
    counts = {name: sum(r["outcome"] == name for r in rows) for name in OUTCOMES.values()}
    failed = [(r["seed"], r["outcome"]) for r in rows if r["outcome"] != "success"]
    print(f"{args.method}, evasion fed {args.source}: {counts} over {len(rows)} episodes from seed "
          f"{args.seed}; not successful: {failed}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(args.out, {"args": {k: str(v) for k, v in vars(args).items()}, "counts": counts,
                                     "episodes": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
