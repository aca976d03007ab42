"""What building a `PolicySystem` costs: each figure in a fresh process (torch's first QR
decomposition and first trace are one-time costs of a process), median over ``--runs``.

- ``load``: `load_policy` with SB3's orthogonal initialisation (as training builds networks)
  and without it (as `PolicySystem` loads, every weight then overwritten by the file's);
- ``system``: a first `PolicySystem` of the file up to its first action (load and trace),
  then a second one of the same file in the same process (the network shared, as every
  episode after the first of an evaluation worker gets it).

    python benchmarks/policy_load.py [--policy models/orr_indoor_dynamic/policy.pt] [--runs 3]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

_CHILD = r"""
import json, sys, time
import numpy as np
mode, path = sys.argv[1], sys.argv[2]
if mode.startswith("load"):
    from orr_drake.policy.checkpoint import load_policy
    t = time.perf_counter()
    load_policy(path, init_weights=(mode == "load_init"))
    print(json.dumps({mode: time.perf_counter() - t}))
else:
    from orr_drake.policy.system import PolicySystem
    def first_action():
        t = time.perf_counter()
        ps = PolicySystem(path)
        obs = {"robot": np.zeros(ps.get_input_port(0).size(), np.float32),
               "scan": np.ones(ps.get_input_port(1).size(), np.float32), **ps.empty_graph_obs()}
        ps.action(obs)
        return time.perf_counter() - t
    print(json.dumps({"system_first": first_action(), "system_second": first_action()}))
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", default="models/orr_indoor_dynamic/policy.pt")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args(argv)
    if args.runs < 1:
        print(f"policy_load: --runs: expected an integer >= 1, got {args.runs}", file=sys.stderr)
        return 2
    if not Path(args.policy).is_file():
        print(f"policy_load: --policy: no policy checkpoint at '{args.policy}'", file=sys.stderr)
        return 2
    samples: dict[str, list[float]] = {}
    for _ in range(args.runs):
        for mode in ("load_init", "load_no_init", "system"):
            out = subprocess.run([sys.executable, "-c", _CHILD, mode, args.policy], check=True,
                                 capture_output=True, text=True).stdout.strip().splitlines()[-1]
            for key, value in json.loads(out).items():
                samples.setdefault(key, []).append(value)
    print(json.dumps({"policy": args.policy, "runs": args.runs,
                      **{f"{k}_s_median": round(statistics.median(v), 3) for k, v in samples.items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
