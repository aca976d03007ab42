"""What the collisions of one method in an ``episodes.csv`` hit (wall, static or dynamic),
by replaying those episodes: for files written before the ``collided_with`` column.

    python benchmarks/collision_kinds.py docs/results/table1_orr_floor/episodes.csv orr_floor_raw \
        --as orr_raw --policy models/runs/orr_indoor_dynamic_kick_floor/policy.pt

Each collision episode of LABEL is rerun as METHOD (``--as``, default LABEL) with ``--policy``
on its scenario and seed; the replay counts only if its trajectory hash equals the recorded
one (same code and machine numerics), and the script says how many did. Prints one line per
scenario. Exit status 2 with one line when the file, the method or the policy is not there.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

from orr_drake.config import load_scenario
from orr_drake.diagram import build_navigation_diagram, release_diagram
from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import read_episodes
from orr_drake.runner import simulate


def collision_kinds(rows: list[dict], label: str, method: str, policy: str | None,
                    scenario: str | None = None) -> dict[str, dict]:
    """Per scenario: ``{"episodes": n, "kinds": Counter, "replayed_exactly": k}`` over the
    collision episodes of ``label``; ``scenario`` names the scenario to load (a YAML path)
    where the rows hold only its name."""
    mine = [r for r in rows if r["method"] == label and r["collision"]]
    if not any(r["method"] == label for r in rows):
        raise OrrError(f"no episodes of method '{label}'")
    out: dict[str, dict] = {}
    kwargs = {"policy": policy} if policy else None
    for r in mine:
        entry = out.setdefault(r["scenario"], {"episodes": 0, "kinds": collections.Counter(),
                                               "replayed_exactly": 0})
        nav = build_navigation_diagram(load_scenario(scenario or r["scenario"]), method, seed=int(r["seed"]),
                                       method_kwargs=kwargs)
        res = simulate(nav)
        release_diagram(nav.diagram)
        entry["episodes"] += 1
        entry["kinds"][res.collided_with or "none"] += 1
        entry["replayed_exactly"] += res.trajectory_hash == r["trajectory_hash"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", help="an episodes.csv")
    ap.add_argument("label", help="the method label whose collisions to replay")
    ap.add_argument("--as", dest="method", help="the registered method to run (default: the label)")
    ap.add_argument("--policy", help="the policy checkpoint the label ran")
    ap.add_argument("--scenario", help="the scenario to load, where the file names a YAML scene")
    args = ap.parse_args(argv)
    try:
        if not Path(args.file).is_file():
            raise OrrError(f"{args.file}: no such episodes file")
        if args.policy and not Path(args.policy).is_file():
            raise OrrError(f"--policy: no such file '{args.policy}'")
        rows = read_episodes(args.file)
        result = collision_kinds(rows, args.label, args.method or args.label, args.policy, args.scenario)
    except OrrError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not result:
        print(f"{args.label}: no collision episodes")
    for scene, e in result.items():
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(e["kinds"].items()))
        print(f"{scene} {args.label}: {e['episodes']} collisions: {kinds} "
              f"({e['replayed_exactly']} of {e['episodes']} replayed bit for bit)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
