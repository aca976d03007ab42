"""What one rollout step of PPO costs the learner: the policy's forward pass as SB3's
``collect_rollouts`` calls it (actions, values and log-probabilities, no gradient) for a
batch of 1, 2 and 4 observations, one torch thread, median over repeats. A rollout on N env
processes pays it once per N env steps, so it says how much more processes would amortise.

    python benchmarks/rollout_forward.py [--policy models/orr_indoor_dynamic/policy.pt] [--repeats 200]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from orr_drake.errors import OrrError
from orr_drake.policy.checkpoint import load_policy


def _bad_input(message: str) -> int:
    """One line on stderr, exit status 2, before any timing is done."""
    print(f"rollout_forward: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="models/orr_indoor_dynamic/policy.pt")
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args(argv)
    if args.repeats < 1:
        return _bad_input(f"--repeats: expected an integer >= 1, got {args.repeats}")
    if not Path(args.policy).is_file():
        return _bad_input(f"--policy: no policy checkpoint at '{args.policy}'")
    try:
        policy, _ = load_policy(args.policy)
    except OrrError as e:
        return _bad_input(str(e))
    torch.set_num_threads(1)
    for batch in (1, 2, 4):
        obs = {k: torch.zeros((batch, *s.shape)) for k, s in policy.observation_space.spaces.items()}
        times = []
        with torch.no_grad():
            for _ in range(20):  # warm-up
                policy(obs)
            for _ in range(args.repeats):
                t = time.perf_counter()
                policy(obs)
                times.append(time.perf_counter() - t)
        ms = statistics.median(times) * 1e3
        print(json.dumps({"policy": args.policy, "batch": batch, "forward_ms_median": round(ms, 3),
                          "per_env_step_ms": round(ms / batch, 3)}), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
