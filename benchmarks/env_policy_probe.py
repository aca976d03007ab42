"""A policy driven in its training environment (``OrrNavEnv`` with the settings ``orr-nav
train`` gave its method), on the validation episodes the learning curves use, with its
deterministic mean action or sampled actions: what the trainer's own success rate saw,
to hold against the Drake diagram's evaluation of the same file on the same seeds.

    python benchmarks/env_policy_probe.py models/runs/ppo_outdoor_semistructured_kick_floor/policy.pt \
        --scenario outdoor_semistructured --episodes 50 [--sampled] [--seed 1000000000]

Prints one line: success / collision / timeout counts. Deterministic for a given file,
scenario and seed on one machine (sampled actions draw from ``torch.manual_seed(0)``).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import torch

from orr_drake.errors import OrrError
from orr_drake.learning.env import OrrNavEnv
from orr_drake.learning.train import METHOD_ENV_KWARGS
from orr_drake.policy.checkpoint import load_policy

VALIDATION_SEED = 1_000_000_000  # orr-nav curve's validation episodes


def probe(policy_path: str, scenario: str, episodes: int, seed: int, sampled: bool) -> dict[str, int]:
    """Outcome counts of ``episodes`` episodes from episode seed ``seed`` on."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    policy, config = load_policy(policy_path)
    method = config.get("method")
    if method not in METHOD_ENV_KWARGS:
        raise OrrError(f"{policy_path}: field 'config.method': expected one of "
                       f"{', '.join(METHOD_ENV_KWARGS)}, got {method!r}")
    # The observation the policy trained on (its scan encoding, where it records one).
    env = OrrNavEnv(scenario, **METHOD_ENV_KWARGS[method], **config.get("observation", {}))
    counts = {"success": 0, "collision": 0, "timeout": 0, "other": 0}
    for i in range(episodes):
        obs, info = env.reset(seed=0, options={"episode_seed": seed + i})
        done = False
        while not done:
            batch = {k: torch.as_tensor(v[None]) for k, v in obs.items()}
            with torch.no_grad():
                action, _, _ = policy(batch, deterministic=not sampled)
            action = np.clip(action.numpy()[0], env.action_space.low, env.action_space.high)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        outcome = info["outcome"]
        key = outcome if outcome in counts else ("success" if info["is_success"] else "other")
        counts[key] += 1
    return counts


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--seed", type=int, default=VALIDATION_SEED)
    ap.add_argument("--sampled", action="store_true", help="sample actions instead of the mean")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        print(f"env_policy_probe: --episodes: expected an integer >= 1, got {args.episodes}", file=sys.stderr)
        return 2
    try:
        counts = probe(args.policy, args.scenario, args.episodes, args.seed, args.sampled)
    except OrrError as e:
        print(f"env_policy_probe: {e}", file=sys.stderr)
        return 2
    mode = "sampled" if args.sampled else "deterministic"
    print(f"{args.policy} on {args.scenario}, {args.episodes} episodes from seed {args.seed}, {mode}: "
          + json.dumps(counts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
