"""Memory of one gym env process over many episodes: the resident set size every
``--every`` steps, with the previous episode's diagram released at each reset (as
``OrrNavEnv`` does) or, with ``--no-release``, kept as pydrake would keep it
(``diagram.release_diagram``, drake#22515).

    python benchmarks/episode_memory.py outdoor_semistructured --steps 3000
    python benchmarks/episode_memory.py outdoor_semistructured --steps 3000 --no-release

The robot follows the classical expert's command plus Gaussian noise (σ 0.2, seed 0), so
episodes end now and then, as in training. Linux only (reads /proc/self/statm).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

import orr_drake.learning.env as env_module
from orr_drake.learning.env import OrrNavEnv


def rss_mb() -> float:
    """This process's resident set size (MB)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--no-release", action="store_true", help="keep each finished episode's diagram")
    args = ap.parse_args(argv)
    if args.steps < 1 or args.every < 1:
        print("--steps and --every: expected positive integers", file=sys.stderr)
        return 2
    if args.no_release:
        env_module.release_diagram = lambda diagram: None  # this process only
    env = OrrNavEnv(args.scenario, reward="base", relation_features=False, expert=True)
    _, info = env.reset(seed=args.seed)
    rng = np.random.default_rng(0)
    start, episodes = rss_mb(), 0
    mode = "off" if args.no_release else "on"
    print(f"{args.scenario}, release {mode}: after the first reset {start:.0f} MB")
    for k in range(1, args.steps + 1):
        _, _, terminated, truncated, info = env.step(info["expert_action"] + rng.normal(0.0, 0.2, 2))
        if terminated or truncated:
            episodes += 1
            _, info = env.reset()
        if k % args.every == 0:
            print(f"  {k} steps, {episodes} episodes ended: {rss_mb():.0f} MB", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
