"""The fast-loop figures: a whole episode's wall per simulated tick, and the gym env's
reset and step times (the targets of the fast-loop issue: ≤ 4 ms a tick for a whole
``orr`` episode, ≥ 800 env steps/s of stepping, a reset ≤ 100 ms)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from orr_drake.config import load_scenario
from orr_drake.controllers.global_planner import plan_global_path
from orr_drake.diagram import build_navigation_diagram
from orr_drake.learning.env import OrrNavEnv
from orr_drake.plants.layout import generate_layout
from orr_drake.systems.monitor import RUNNING


def bench_episode(method: str, scenario: str = "indoor_dynamic", seed: int = 92,
                  policy: str | Path | None = None) -> dict[str, Any]:
    """One whole episode of ``method``: build time, the first tick (which traces a policy
    network), and the mean wall per simulated tick over the rest (world, sensors,
    perception, method, monitor: everything ``simulate`` steps).

    ``policy``: a learned method's checkpoint (default: its shipped one).

    ``indoor_dynamic`` seed 92 is the shortest ``orr`` success of the published Table 1
    (343 ticks), so every method drives a real route there.
    """
    cfg = load_scenario(scenario)
    t0 = time.perf_counter()
    nav = build_navigation_diagram(cfg, method=method, seed=seed,
                                   method_kwargs={"policy": str(policy)} if policy else None)
    sim = Simulator(nav.diagram)
    status = nav.diagram.GetOutputPort("status")

    def monitor(ctx):
        if status.Eval(ctx)[0] != RUNNING:
            return EventStatus.ReachedTermination(nav.diagram, "episode over")
        return EventStatus.DidNothing()

    sim.set_monitor(monitor)
    sim.Initialize()
    build_s = time.perf_counter() - t0
    dt = cfg.control_period_s
    t1 = time.perf_counter()
    sim.AdvanceTo(dt)
    first_ms = (time.perf_counter() - t1) * 1e3
    t2 = time.perf_counter()
    sim.AdvanceTo(cfg.task.time_limit_s + 2 * dt)
    rest_s = time.perf_counter() - t2
    ctx = sim.get_context()
    steps = int(status.Eval(ctx)[1])
    rest_ticks = max(round(ctx.get_time() / dt) - 1, 1)
    return {"method": method, "scenario": scenario, "seed": seed, "steps": steps, "build_s": build_s,
            "first_tick_ms": first_ms, "tick_ms": rest_s * 1e3 / rest_ticks,
            "episode_tick_ms": (first_ms + rest_s * 1e3) / (rest_ticks + 1)}


def bench_env(steps: int = 300, resets: int = 5, scenario: str = "indoor_dynamic",
              relation_features: bool = True) -> dict[str, Any]:
    """``OrrNavEnv``: the median reset (diagram build, global plan, first observation) over
    ``resets`` episode seeds, and env steps per second over ``steps`` steps of a fixed
    action (forward at half speed, a gentle left turn), resets on termination excluded. The
    reset's split: the medians of its layout and of its global plan, each timed on its own
    (the rest is the diagram build and the first observation)."""
    env = OrrNavEnv(scenario, relation_features=relation_features)
    reset_s, layout_s, plan_s = [], [], []
    for k in range(resets):
        seed = 92 + 1000 * k
        # The reset's first two stages on their own (the reset then repeats them): its split.
        t0 = time.perf_counter()
        layout = generate_layout(env.cfg, seed)
        t1 = time.perf_counter()
        plan_global_path(layout, seed)
        t2 = time.perf_counter()
        env.reset(options={"episode_seed": seed})
        reset_s.append(time.perf_counter() - t2)
        layout_s.append(t1 - t0)
        plan_s.append(t2 - t1)
    env.reset(options={"episode_seed": 92})
    action = np.array([0.5, 0.1], dtype=np.float32)
    env.step(action)  # the first step evaluates every port once
    stepping, done_steps = 0.0, 0
    while done_steps < steps:
        t0 = time.perf_counter()
        _, _, term, trunc, _ = env.step(action)
        stepping += time.perf_counter() - t0
        done_steps += 1
        if term or trunc:
            env.reset(options={"episode_seed": 92 + 1000 * done_steps})
    return {"scenario": scenario, "resets": resets, "reset_median_ms": float(np.median(reset_s)) * 1e3,
            "reset_layout_median_ms": float(np.median(layout_s)) * 1e3,
            "reset_plan_median_ms": float(np.median(plan_s)) * 1e3,
            "steps": done_steps, "step_ms": stepping * 1e3 / done_steps,
            "steps_per_s": done_steps / stepping}


__all__ = ["bench_env", "bench_episode"]
