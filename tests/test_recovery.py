"""Recovery behaviours (navigation.recovery): the stall detector, backing up along a free
arc, rotating toward open space, and the system's sequence."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from orr_drake.config import LidarConfig
from orr_drake.controllers.recovery import (
    BACKUP,
    DRIVE,
    ESCAPE_SECTOR,
    NORMAL,
    ROTATE,
    SECTOR,
    RecoveryBehavior,
    backup_command,
    drive_command,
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


def _system_ticks(scan, ticks, ref=(0.5, 0.0), escalate=True):
    rec = RecoveryBehavior(CFG, 0.25, GOAL, 0.3, dt=0.05, stall_window_s=1.0, backup_s=0.5, rotate_s=0.5,
                           escalate=escalate)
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


def test_open_bearing_all_round_may_point_away_from_the_goal():
    wall_ahead = _scan(boxes=[[0.4, -5.0, 0.6, 5.0]])  # a wall across the way to the goal
    assert abs(open_bearing(wall_ahead, ANGLES, 0.0, 10.0)) <= np.pi / 2 + 1e-9
    assert abs(open_bearing(wall_ahead, ANGLES, 0.0, 10.0, within=np.pi)) > np.pi / 2  # behind: open


def test_a_repeat_rates_openings_over_a_sector_wide_enough_to_drive_into():
    deg = np.rad2deg(np.angle(np.exp(1j * ANGLES)))
    scan = np.full(len(ANGLES), 0.6)
    scan[(deg >= 80) & (deg <= 110)] = 10.0  # a 30° slot, deep: narrower than the footprint near by
    scan[(deg >= -160) & (deg <= -80)] = 3.0  # an 80° opening, 3 m deep
    slot = open_bearing(scan, ANGLES, 0.0, 10.0, sector=SECTOR, within=np.pi)
    wide = open_bearing(scan, ANGLES, 0.0, 10.0, sector=ESCAPE_SECTOR, within=np.pi)
    assert 80 <= np.rad2deg(slot) <= 110  # ±10°: the slot looks the most open
    assert -160 <= np.rad2deg(wide) <= -80  # ±30°: the slot is blocked within it


def test_drive_command_follows_the_heading_and_stops_where_blocked():
    v, w = drive_command(_scan(), ANGLES, 0.25, 10.0, 0.3, heading_error=0.2)
    assert v == 0.3 and w > 0.0  # turning toward the heading while it drives
    wall_ahead = _scan(boxes=[[0.28, -5.0, 0.4, 5.0]])
    assert drive_command(wall_ahead, ANGLES, 0.25, 10.0, 0.3, heading_error=0.0) == (0.0, 0.0)


def test_recovery_commands_keep_the_footprint_when_asked():
    # A wall 0.27 m to the right and a stray return 0.15 m behind (range noise): curling
    # toward the wall is allowed down to 0.15 m of it without keep_footprint, and cut short
    # of the footprint with it; driving straight on, away from the stray return, is free.
    scan = _scan(boxes=[[-5.0, -0.37, 5.0, -0.27]])
    scan[0] = 0.15  # the beam straight behind
    loose = drive_command(scan, ANGLES, 0.25, 10.0, 1.0, heading_error=-1.0)
    kept = drive_command(scan, ANGLES, 0.25, 10.0, 1.0, heading_error=-1.0, keep_footprint=True)
    assert loose[0] > kept[0]
    assert drive_command(scan, ANGLES, 0.25, 10.0, 0.3, heading_error=0.0, keep_footprint=True)[0] == 0.3
    # Backing away from a return inside the footprint (here straight ahead) stays allowed.
    ahead = _scan(boxes=[[-5.0, -0.37, 5.0, -0.27]])
    ahead[180] = 0.15
    assert backup_command(ahead, ANGLES, 0.25, 10.0, 0.15, keep_footprint=True)[0] < 0.0


def test_a_recovery_repeated_at_the_same_spot_escalates():
    """The robot never moves (the pose is fixed): the second recovery starts where the
    first did, so it backs up twice as long and then drives on; without escalation every
    recovery is the same and none drives."""
    free = _scan()  # stalled all the same: the pose never changes
    _, _, phases, commands = _system_ticks(free, 200)
    starts = [k for k in range(1, len(phases)) if phases[k] == BACKUP and phases[k - 1] != BACKUP]
    assert len(starts) >= 2
    backups = [next(k for k in range(s, len(phases)) if phases[k] != BACKUP) - s for s in starts[:2]]
    assert backups[1] == 2 * backups[0]  # 0.5 s, then 1.0 s
    assert DRIVE in phases[starts[1]:] and DRIVE not in phases[:starts[1]]
    drive = phases.index(DRIVE)
    assert commands[drive + 1][0] > 0.0  # driving on, forward
    _, _, flat, _ = _system_ticks(free, 200, escalate=False)
    assert DRIVE not in flat and BACKUP in flat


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
