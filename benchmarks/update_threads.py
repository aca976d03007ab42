"""PPO training throughput with 1 and 2 torch threads for the updates, paired (README,
*Long runs*: ``--update-threads``). Each run is a fresh 2,048-step ``train`` on 2 env
processes with the long runs' PPO settings; prints one JSON line per run.

    python benchmarks/update_threads.py [--pairs 2]
"""

from __future__ import annotations

import argparse
import json

from orr_drake.bench.training import LONG_RUN_PPO, bench_training_throughput


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=2)
    args = ap.parse_args()
    for _ in range(args.pairs):
        for threads in (1, 2):
            r = bench_training_throughput(steps=2048, n_envs=2, update_threads=threads, **LONG_RUN_PPO)
            print(json.dumps(r), flush=True)


if __name__ == "__main__":
    main()
