"""Training throughput: environment steps per second of PPO, rollouts and updates."""

from __future__ import annotations

import tempfile
from typing import Any

from orr_drake.learning.train import train

#: PPO settings of the long runs (the reinforcement-learning issue's 1M-step schedule):
#: 4 epochs over each rollout in minibatches of 128, where SB3's defaults are 10 and 64.
LONG_RUN_PPO = {"n_epochs": 4, "batch_size": 128}


def bench_training_throughput(steps: int = 1024, n_envs: int = 2, scenario: str = "indoor_dynamic",
                              method: str = "orr", n_epochs: int = 10, batch_size: int = 64,
                              update_threads: int | None = None) -> dict[str, Any]:
    """Environment steps per second of PPO training (rollouts and updates) on ``n_envs``
    processes: a fresh ``train`` run of ``steps`` steps (two rollouts), timed end to end (env
    start-up excluded, as ``train`` reports ``wall_time_s`` around ``learn`` only)."""
    with tempfile.TemporaryDirectory() as tmp:
        res = train("OrrNav-v0", method, steps=steps, seed=123, out_dir=tmp, n_envs=n_envs,
                    env_kwargs={"scenario": scenario}, n_steps=max(steps // n_envs // 2, 64),
                    n_epochs=n_epochs, batch_size=batch_size, progress=False, resume=False,
                    update_threads=update_threads)
    wall = float(res.summary["wall_time_s"])
    return {"steps": int(res.summary["steps_this_run"]), "wall_s": wall, "n_epochs": n_epochs,
            "batch_size": batch_size, "update_threads": update_threads or 1,
            "steps_per_s": res.summary["steps_this_run"] / wall if wall > 0 else float("nan")}


__all__ = ["LONG_RUN_PPO", "bench_training_throughput"]
