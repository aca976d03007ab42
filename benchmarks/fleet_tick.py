"""Wall time per simulated tick of the fleet diagram against the single-robot diagram.

Whole ``cooperative`` episodes, method ``classical`` on every robot, the same seeds for
each configuration, interleaved (seed by seed) so that a drifting machine affects them
alike; one process, one torch thread. Prints a Markdown table (median over the seeds of
wall per tick, and per robot and tick) and writes it as JSON.

    python benchmarks/fleet_tick.py --seeds 0-4 --json docs/results/fleet_cooperative/tick_cost.json
"""

from __future__ import annotations

import argparse
import statistics
import time

from orr_drake.config import load_scenario
from orr_drake.diagram import build_fleet_diagram, build_navigation_diagram
from orr_drake.fileio import write_json_atomic
from orr_drake.provenance import git_commit, numerics_fingerprint
from orr_drake.runner import simulate, simulate_fleet


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def one_robot(seed: int, method: str) -> tuple[float, int]:
    nav = build_navigation_diagram(load_scenario("cooperative"), method=method, seed=seed)
    t0 = time.perf_counter()
    r = simulate(nav)
    return time.perf_counter() - t0, r.steps


def fleet(seed: int, method: str, n: int) -> tuple[float, int]:
    f = build_fleet_diagram(load_scenario("cooperative", {"fleet.size": n}), method, seed=seed)
    t0 = time.perf_counter()
    r = simulate_fleet(f)
    # The diagram ticks until the last robot is done: its tick count is the longest robot's.
    return time.perf_counter() - t0, r.steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0-4", help="first-last seed")
    parser.add_argument("--method", default="classical")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    configs = {"single-robot diagram (3 ORCA robots)": (1, lambda s: one_robot(s, args.method)),
               "fleet of 2": (2, lambda s: fleet(s, args.method, 2)),
               "fleet of 4": (4, lambda s: fleet(s, args.method, 4))}
    per_tick: dict[str, list[float]] = {k: [] for k in configs}
    for seed in _seeds(args.seeds):
        for name, (_, run) in configs.items():
            wall, steps = run(seed)
            per_tick[name].append(1e3 * wall / max(steps, 1))
    rows = []
    base = statistics.median(per_tick["single-robot diagram (3 ORCA robots)"])
    print("| diagram | robots | wall per tick, median (min-max) | per robot and tick | vs one robot |")
    print("|---|---|---|---|---|")
    for name, (n, _) in configs.items():
        v = per_tick[name]
        med = statistics.median(v)
        rows.append({"diagram": name, "robots": n, "ms_per_tick": v, "median_ms": med})
        print(f"| {name} | {n} | {med:.2f} ms ({min(v):.2f}-{max(v):.2f}) | {med / n:.2f} ms | "
              f"{med / base:.2f}x |")
    if args.json:
        write_json_atomic(args.json, {"method": args.method, "seeds": _seeds(args.seeds), "rows": rows,
                                      "commit": git_commit(), "numerics": numerics_fingerprint()})


if __name__ == "__main__":
    main()
