"""Start-up: the wall time of a whole ``orr-nav run`` process up to and through its first
tick (the fast-loop issue's target: ≤ 4 s), timed from outside in fresh processes."""

from __future__ import annotations

import subprocess
import sys
import time
from typing import Any

import numpy as np


def bench_startup(method: str, runs: int = 3, scenario: str = "indoor_dynamic", seed: int = 0,
                  timeout_s: float = 300.0) -> dict[str, Any]:
    """Min / median / max wall (s) of ``python -m orr_drake run SCENARIO --method METHOD``
    with a one-tick time limit, over ``runs`` fresh processes: imports, the layout and
    global plan, the diagram build, loading and tracing a policy, the first tick. The first
    run is not discarded (numba's and Python's caches on disk are warm from any earlier run
    on the machine)."""
    if runs < 1:
        raise ValueError(f"bench_startup: runs must be >= 1, got {runs}")
    cmd = [sys.executable, "-m", "orr_drake", "run", scenario, "--method", method, "--seed", str(seed),
           "--set", "task.time_limit_s=0.05"]
    walls = []
    for _ in range(runs):
        t0 = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        walls.append(time.perf_counter() - t0)
        if done.returncode != 0:
            raise RuntimeError(f"bench_startup: {' '.join(cmd[1:])} failed: {done.stderr.strip()[-500:]}")
    a = np.asarray(walls)
    return {"method": method, "scenario": scenario, "runs": runs, "min_s": float(a.min()),
            "median_s": float(np.median(a)), "max_s": float(a.max())}


__all__ = ["bench_startup"]
