"""Route commitment (navigation.route_commitment_s): the path selector keeps its route
until the other one has been preferred for a while; route switches are counted."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.common.value import AbstractValue

from orr_drake.controllers.path_selector import PathSelector, path_length_from
from orr_drake.objects import DYNAMIC, Tracks, kind_code

GLOBAL = np.array([[0.0, 0.0], [10.0, 0.0]])
DETOUR = np.array([[0.0, 0.0], [2.0, 2.0], [8.0, 2.0], [10.0, 0.0]])  # longer than the rest of GLOBAL


def _tracks(blocking: bool) -> Tracks:
    pos = np.array([[2.0, 0.0]]) if blocking else np.array([[2.0, 5.0]])
    return Tracks(np.array([1]), np.array([DYNAMIC]), np.array([kind_code("pedestrian")]), pos,
                  np.zeros((1, 2)), np.zeros((1, 2)), np.full((1, 2), 0.25), np.zeros((1, 6, 6)), np.ones(1),
                  np.array([1]))


def _run(selector: PathSelector, blocked: list[bool], local: np.ndarray = DETOUR) -> tuple[list[bool], int]:
    """Step ``selector`` one tick per entry of ``blocked``: whether it followed the local path
    at each tick, and its route switches at the end."""
    ctx = selector.CreateDefaultContext()
    selector.GetInputPort("pose_estimate").FixValue(ctx, [0.0, 0.0, 0.0])
    selector.GetInputPort("global_path").FixValue(ctx, AbstractValue.Make(GLOBAL))
    selector.GetInputPort("local_path").FixValue(ctx, AbstractValue.Make(local))
    selector.GetInputPort("blocked_time").FixValue(ctx, [0.0])
    out = []
    for k, b in enumerate(blocked):
        ctx.SetTime(0.05 * k)
        selector.GetInputPort("tracks").FixValue(ctx, AbstractValue.Make(_tracks(b)))
        out.append(bool(selector.GetOutputPort("selection").Eval(ctx)[0]))
        ctx.SetDiscreteState(selector.EvalUniquePeriodicDiscreteUpdate(ctx))
    switches = int(selector.GetOutputPort("route_switches").Eval(ctx)[0])
    return out, switches


def test_path_length_from_the_projection():
    assert path_length_from(np.array([3.0, 1.0]), GLOBAL) == pytest.approx(7.0)
    assert path_length_from(np.array([0.0, 0.0]), GLOBAL[:1]) == np.inf


def test_without_commitment_the_route_follows_every_block():
    blink = [True, False] * 5
    used, switches = _run(PathSelector(0.55, dt=0.05), blink)
    assert used == blink and switches == 10


def test_commitment_ignores_a_blink_and_switches_after_a_lasting_block():
    sel = PathSelector(0.55, dt=0.05, commitment_s=0.5, switch_margin=1.0)
    used, switches = _run(sel, [True, False] * 5)
    assert not any(used) and switches == 0  # a person stepping in and out: stay
    used, switches = _run(sel, [True] * 15 + [False] * 15)
    assert used[:10] == [False] * 10 and all(used[10:20]) and not any(used[25:])  # 0.5 s each way
    assert switches == 2


def test_a_shorter_detour_is_taken_at_once():
    shortcut = np.array([[0.0, 0.0], [5.0, 0.5], [10.0, 0.0]])  # no longer than GLOBAL: 10.05 m
    sel = PathSelector(0.55, dt=0.05, commitment_s=2.0, switch_margin=-0.1)
    used, _ = _run(sel, [True] * 3, local=shortcut)
    assert used == [True] * 3


def test_navigation_switches_build_into_classical_and_orr_and_are_counted():
    from orr_drake.config import load_scenario
    from orr_drake.runner import run_episode

    on = {"navigation.reverse_guard": True, "navigation.recovery": True, "navigation.evasion": True,
          "navigation.route_commitment_s": 2.0, "task.time_limit_s": 2.0}
    off = run_episode(load_scenario("office", {"task.time_limit_s": 2.0, "navigation.recovery": False}),
                      "classical", 0)
    assert off.recoveries is None and off.evasion_ticks is None and off.route_switches is not None
    default = run_episode(load_scenario("office", {"task.time_limit_s": 2.0}), "classical", 0)
    assert default.recoveries == 0 and default.evasion_ticks is None  # recovery on, evasion off
    r = run_episode(load_scenario("office", on), "classical", 0)
    assert r.recoveries == 0 and r.evasion_ticks is not None and r.route_switches is not None
    o = run_episode(load_scenario("office", on), "orr", 0,
                    method_kwargs={"policy": "models/orr_indoor_dynamic/policy.pt"})
    assert o.recoveries is not None and o.evasion_ticks is not None
    assert {"recoveries", "evasion_ticks", "route_switches"} <= set(r.to_json_dict())
