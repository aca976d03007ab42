"""Recovery behaviours (navigation.recovery): the stall detector, backing up along a free
arc, rotating toward open space, and the system's sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from orr_drake.config import LidarConfig
from orr_drake.controllers.recovery import (
    BACKUP,
    NORMAL,
    ROTATE,
    RecoveryBehavior,
    backup_command,
    open_bearing,
    stalled,
)
from orr_drake.systems.lidar import beam_angles, simulate_scan

CFG = LidarConfig(beams=360, range_max=10.0, sigma=0.0)
ANGLES = beam_angles(CFG)
GOAL = np.array([10.0, 0.0])


def _scan(boxes=()):
    return simulate_scan(np.array([0.0, 0.0, 0.0]), CFG, None, np.array(boxes, dtype=float).reshape(-1, 4),
                         np.zeros((0, 3)))


def test_stall_detector():
    anchor = np.array([0.0, 0.0])
    assert stalled(np.array([0.05, 0.0, 0.0]), anchor, 0.0, 4.0, GOAL, 0.15, 4.0, 0.3)
    assert not stalled(np.array([0.05, 0.0, 0.0]), anchor, 0.0, 3.9, GOAL, 0.15, 4.0, 0.3)  # not long enough
    assert not stalled(np.array([0.2, 0.0, 0.0]), anchor, 0.0, 4.0, GOAL, 0.15, 4.0, 0.3)  # moved
    at_goal = np.array([9.9, 0.0, 0.0])
    assert not stalled(at_goal, at_goal[:2], 0.0, 9.0, GOAL, 0.15, 4.0, 0.3)


def test_backup_takes_a_free_arc_and_never_a_blocked_one():
    v, w = backup_command(_scan(), ANGLES, 0.25, 10.0, 0.15)
    assert v == -0.15 and w == 0.0  # nothing behind: straight back
    wall_behind = _scan(boxes=[[-0.35, -5.0, -0.28, 5.0]])
    assert backup_command(wall_behind, ANGLES, 0.25, 10.0, 0.15) == (0.0, 0.0)


def test_open_bearing_prefers_open_space_toward_the_goal():
    wall_ahead = _scan(boxes=[[0.6, -0.5, 0.8, 5.0]])  # blocks ahead and to the left
    b = open_bearing(wall_ahead, ANGLES, 0.0, 10.0)
    assert -np.pi / 2 <= b < -0.3  # the open side, the right, within 90° of the goal
    assert abs(open_bearing(_scan(), ANGLES, 0.4, 10.0) - 0.4) < np.deg2rad(1.5)  # all open: the goal's


def _system_ticks(scan, ticks, ref=(0.5, 0.0)):
    rec = RecoveryBehavior(CFG, 0.25, GOAL, 0.3, dt=0.05, stall_window_s=1.0, backup_s=0.5, rotate_s=0.5)
    ctx = rec.CreateDefaultContext()
    rec.GetInputPort("velocity_reference").FixValue(ctx, list(ref))
    rec.GetInputPort("pose_estimate").FixValue(ctx, [0.0, 0.0, 0.0])  # it never moves: stalled
    rec.GetInputPort("scan").FixValue(ctx, scan)
    phases, commands = [], []
    for k in range(ticks):
        ctx.SetTime(0.05 * k)
        commands.append(tuple(rec.GetOutputPort("velocity_reference").Eval(ctx)))
        ctx.SetDiscreteState(rec.EvalUniquePeriodicDiscreteUpdate(ctx))
        phases.append(int(rec.GetOutputPort("recovery").Eval(ctx)[0]))
    return rec, ctx, phases, commands


def test_the_system_backs_up_rotates_and_hands_back():
    wall_ahead = _scan(boxes=[[0.3, -0.2, 0.5, 5.0]])
    rec, ctx, phases, commands = _system_ticks(wall_ahead, 60)
    assert phases[:20] == [NORMAL] * 20 and commands[0] == (0.5, 0.0)  # 1 s window: pass through
    assert BACKUP in phases and ROTATE in phases and phases[-1] == NORMAL
    first = phases.index(BACKUP)
    assert commands[first][0] < 0.0  # backing up
    rot = phases.index(ROTATE)
    assert commands[rot + 1][0] == 0.0 and commands[rot + 1][1] < 0.0  # turning right, in place
    assert rec.recoveries(ctx) >= 1


def test_nonfinite_pose_leaves_the_method_in_charge():
    rec = RecoveryBehavior(CFG, 0.25, GOAL, 0.3)
    ctx = rec.CreateDefaultContext()
    rec.GetInputPort("velocity_reference").FixValue(ctx, [0.3, 0.1])
    rec.GetInputPort("pose_estimate").FixValue(ctx, [np.nan, 0.0, 0.0])
    rec.GetInputPort("scan").FixValue(ctx, _scan())
    assert tuple(rec.GetOutputPort("velocity_reference").Eval(ctx)) == (0.3, 0.1)


def test_the_built_in_scenes_run_recovery_reverse_guard_and_commitment_but_no_evasion_by_default():
    # Measured on Table 1's seeds: these three help both methods and cost nothing
    # (docs/results/robust_navigation/); the evasion costs time where people yield, so
    # it stays opt-in (navigation.evasion, on in examples/scenarios/blind_crowd.yaml).
    from orr_drake.config import load_scenario
    from orr_drake.diagram import build_navigation_diagram

    for name in ("indoor_dynamic", "outdoor_semistructured"):
        nav = load_scenario(name).navigation
        assert (nav.recovery, nav.reverse_guard, nav.route_commitment_s) == (True, True, 2.0)
        assert not nav.evasion
    method = build_navigation_diagram("indoor_dynamic", "classical", seed=0).system("method")
    names = {s.get_name() for s in method.GetSystems()}
    assert "recovery" in names and "evasion" not in names
    off = load_scenario("indoor_dynamic", {"navigation.recovery": False})
    method = build_navigation_diagram(off, "classical", seed=0).system("method")
    assert "recovery" not in {s.get_name() for s in method.GetSystems()}
    # The blind crowd switches it on in its file.
    crowd = Path(__file__).resolve().parents[1] / "examples" / "scenarios" / "blind_crowd.yaml"
    assert load_scenario(str(crowd)).navigation.evasion
