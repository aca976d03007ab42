"""Same scenario and seed give bit-identical episodes, in any order, in one process."""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator

from orr_drake.config import load_scenario
from orr_drake.diagram import build_navigation_diagram
from orr_drake.runner import run_episode


def _short(name: str):
    return load_scenario(name, {"task.time_limit_s": 6.0})


def test_same_seed_identical_trajectory_exactly():
    cfg = _short("indoor_dynamic")
    a = run_episode(cfg, seed=3)
    b = run_episode(cfg, seed=3)
    assert a.steps == b.steps
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.trajectory_hash == b.trajectory_hash


def test_other_seed_other_trajectory():
    cfg = _short("indoor_dynamic")
    assert run_episode(cfg, seed=0).trajectory_hash != run_episode(cfg, seed=1).trajectory_hash


def test_order_of_episodes_does_not_matter():
    cfgs = [_short("indoor_dynamic"), _short("outdoor_semistructured")]
    forward = [run_episode(c, seed=s).trajectory_hash for c in cfgs for s in (0, 1)]
    backward = [run_episode(c, seed=s).trajectory_hash for c in reversed(cfgs) for s in (1, 0)]
    assert forward == list(reversed(backward))


def test_world_state_identical_for_same_seed():
    cfg = _short("indoor_dynamic")
    states = []
    for _ in range(2):
        nav = build_navigation_diagram(cfg, seed=5)
        sim = Simulator(nav.diagram)
        sim.AdvanceTo(2.0)
        ctx = nav.system("world").GetMyContextFromRoot(sim.get_context())
        states.append(ctx.get_discrete_state_vector().CopyToVector())
    np.testing.assert_array_equal(states[0], states[1])
