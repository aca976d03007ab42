"""check_step and EpisodeMonitor: grazing contact, tunnelling, walls, moving obstacles,
goal reached along a step, timeout, priorities and final status."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from orr_drake.objects import CIRCLE, DYNAMIC, STATIC, TARGET, ObjectSet
from orr_drake.systems.monitor import (
    COLLISION,
    RUNNING,
    STATUS_NAMES,
    SUCCESS,
    TIMEOUT,
    EpisodeMonitor,
    check_step,
)

R = 0.25
ROOM = (10.0, 10.0)
NO_BOX = np.zeros((0, 4))
NO_CIRCLE = np.zeros((0, 3))
NO_DYN = np.zeros((0, 2))
DT = 0.05


def step(p0, p1, room=ROOM, boxes=NO_BOX, circles=NO_CIRCLE, dyn0=NO_DYN, dyn1=NO_DYN, dyn_r=()):
    return check_step(np.asarray(p0, float), np.asarray(p1, float), R, room,
                      np.asarray(boxes, float).reshape(-1, 4), np.asarray(circles, float).reshape(-1, 3),
                      np.asarray(dyn0, float).reshape(-1, 2), np.asarray(dyn1, float).reshape(-1, 2),
                      np.asarray(dyn_r, float))


# ---------------------------------------------------------------- check_step


@pytest.mark.parametrize("offset, hit", [(0.0, True), (1e-6, False), (-1e-6, True)])
def test_grazing_contact_with_a_static_circle(offset, hit):
    # Robot at (1.5, 5), circle of radius 0.25 at distance 0.5 + offset: clearance = offset.
    c = step([1.5, 5.0], [1.5, 5.0], circles=[[2.0 + offset, 5.0, 0.25]])
    assert c.clearance == pytest.approx(offset, abs=1e-12)
    assert (c.hit == "static") is hit
    if not hit:
        assert c.hit == ""


@pytest.mark.parametrize("offset, hit", [(0.0, True), (1e-6, False), (-1e-6, True)])
def test_grazing_contact_with_a_box(offset, hit):
    c = step([1.0, 5.0], [1.0, 5.0], boxes=[[1.25 + offset, 4.0, 2.0, 6.0]])
    assert c.clearance == pytest.approx(offset, abs=1e-12)
    assert (c.hit == "static") is hit


@pytest.mark.parametrize("offset, hit", [(0.0, True), (1e-6, False), (-1e-6, True)])
def test_grazing_contact_with_a_wall(offset, hit):
    c = step([5.0, 5.0], [R + offset, 5.0])
    assert c.clearance == pytest.approx(offset, abs=1e-12)
    assert (c.hit == "wall") is hit
    c = step([5.0, 5.0], [5.0, 10.0 - R - offset])
    assert (c.hit == "wall") is hit


@pytest.mark.parametrize("offset, hit", [(0.0, True), (1e-6, False), (-1e-6, True)])
def test_grazing_contact_with_a_pedestrian(offset, hit):
    c = step([3.0, 3.0], [3.0, 3.0], dyn0=[[3.5 + offset, 3.0]], dyn1=[[3.5 + offset, 3.0]], dyn_r=[0.25])
    assert c.clearance == pytest.approx(offset, abs=1e-12)
    assert (c.hit == "dynamic") is hit


def test_tunnelling_through_a_thin_box_is_caught():
    box = [[5.0, 4.0, 5.05, 6.0]]
    p0, p1 = [4.5, 5.0], [5.6, 5.0]
    assert step(p0, p0, boxes=box).hit == "" and step(p1, p1, boxes=box).hit == ""
    c = step(p0, p1, boxes=box)
    assert c.hit == "static"
    assert c.clearance == pytest.approx(-R)


def test_tunnelling_through_a_small_circle_is_caught():
    circle = [[5.0, 5.0, 0.05]]
    p0, p1 = [4.6, 5.0], [5.4, 5.0]
    assert step(p0, p0, circles=circle).hit == "" and step(p1, p1, circles=circle).hit == ""
    assert step(p0, p1, circles=circle).hit == "static"
    # Passing beside it, 0.31 m from its centre, is clear.
    assert step([4.6, 5.31], [5.4, 5.31], circles=circle).hit == ""


def test_diagonal_step_past_a_box_corner():
    box = [[5.0, 5.0, 6.0, 6.0]]
    # A chord along x + y = 10 - e sqrt(2) passes the corner (5, 5) at distance e; both of its
    # endpoints are more than 1 m from the box.
    for e, clearance in ((0.3, 0.05), (0.2, -0.05)):
        off = e * np.sqrt(2.0)
        c = step([4.0, 6.0 - off], [6.0, 4.0 - off], boxes=box)
        assert c.clearance == pytest.approx(clearance)
        assert (c.hit == "static") is (clearance <= 0)


def test_wall_hit_when_the_step_leaves_the_room():
    c = step([9.6, 5.0], [10.4, 5.0])
    assert c.hit == "wall" and c.clearance == pytest.approx(-0.65)
    assert step([5.0, 5.0], [5.0, 5.0], room=None).hit == ""


def test_moving_obstacle_crossing_mid_step():
    # Both endpoints clear (1.12 m apart), but the paths meet at s = 1/2.
    p0, p1 = [1.0, 5.0], [2.0, 5.0]
    d0, d1 = [[1.5, 6.0]], [[1.5, 4.0]]
    assert step(p0, p0, dyn0=d0, dyn1=d0, dyn_r=[0.25]).hit == ""
    assert step(p1, p1, dyn0=d1, dyn1=d1, dyn_r=[0.25]).hit == ""
    c = step(p0, p1, dyn0=d0, dyn1=d1, dyn_r=[0.25])
    assert c.hit == "dynamic"
    assert c.clearance == pytest.approx(-0.5, abs=1e-12)


def test_moving_obstacle_crossing_the_path_at_another_time_is_clear():
    # The pedestrian leaves (3, 5) as the robot starts toward it: swept areas overlap, no contact.
    c = step([1.0, 5.0], [3.0, 5.0], room=None, dyn0=[[3.0, 5.0]], dyn1=[[3.0, 7.0]], dyn_r=[0.25])
    assert c.hit == ""
    assert c.clearance == pytest.approx(np.sqrt(2.0) - 0.5)


def test_nearest_contact_is_reported():
    c = step([0.15, 5.0], [0.15, 5.0], circles=[[0.65, 5.0, 0.3]])
    assert c.hit == "wall"  # the wall (-0.1) is deeper than the chair (-0.05)
    assert c.clearance == pytest.approx(-0.1)
    c = step([5.0, 5.0], [5.0, 5.0], circles=[[5.4, 5.0, 0.2]], dyn0=[[4.6, 5.0]], dyn1=[[4.6, 5.0]],
             dyn_r=[0.3])
    assert c.hit == "dynamic" and c.clearance == pytest.approx(-0.15)


@settings(max_examples=80, deadline=None)
@given(
    x0=st.floats(1.0, 9.0), y0=st.floats(1.0, 9.0), x1=st.floats(1.0, 9.0), y1=st.floats(1.0, 9.0),
    cx=st.floats(1.0, 9.0), cy=st.floats(1.0, 9.0), r=st.floats(0.02, 1.0),
)
def test_static_clearance_is_the_minimum_over_the_chord(x0, y0, x1, y1, cx, cy, r):
    p0, p1 = np.array([x0, y0]), np.array([x1, y1])
    c = step(p0, p1, room=None, circles=[[cx, cy, r]], boxes=[[cx - r, cy + 2, cx + r, cy + 2.5]])
    s = np.linspace(0, 1, 1001)[:, None]
    pts = p0 + s * (p1 - p0)
    d_circle = np.linalg.norm(pts - [cx, cy], axis=1) - r
    dx = np.maximum(np.maximum(cx - r - pts[:, 0], pts[:, 0] - cx - r), 0)
    dy = np.maximum(np.maximum(cy + 2 - pts[:, 1], pts[:, 1] - cy - 2.5), 0)
    d_box = np.hypot(dx, dy)
    # Boxes have no penetration depth: any point inside reads 0.
    sampled = min(d_circle.min(), d_box.min()) - R
    tol = np.linalg.norm(p1 - p0) / 1000 + 1e-9
    assert sampled - tol <= c.clearance <= sampled + 1e-9
    assert (c.hit != "") == (c.clearance <= 0)


# ---------------------------------------------------------------- EpisodeMonitor


def objects(dyn_positions=(), dyn_radii=(), n_static=1):
    """Ground truth with ``n_static`` dummy static rows, dynamic discs and a target row."""
    dp = np.asarray(dyn_positions, dtype=float).reshape(-1, 2)
    nd = len(dp)
    n = n_static + nd + 1
    pos = np.vstack([np.full((n_static, 2), 50.0), dp, [[50.0, 50.0]]])
    half = np.vstack([np.full((n_static, 2), 0.1), np.repeat(np.asarray(dyn_radii, float)[:, None], 2, 1)
                      if nd else np.zeros((0, 2)), [[0.3, 0.3]]])
    return ObjectSet(
        ids=np.arange(n), types=np.array([STATIC] * n_static + [DYNAMIC] * nd + [TARGET]),
        kinds=np.zeros(n, dtype=int), shapes=np.full(n, CIRCLE), positions=pos,
        velocities=np.zeros((n, 2)), accelerations=np.zeros((n, 2)), half_extents=half,
    )


class Episode:
    """Drives an EpisodeMonitor one tick at a time with fixed pose and objects."""

    def __init__(self, start, goal=(8.0, 8.0), boxes=NO_BOX, circles=NO_CIRCLE, num_dynamic=0,
                 time_limit=10.0, tol=0.3, room=ROOM):
        self.mon = EpisodeMonitor(room, boxes, circles, np.array(goal, float), R, tol, time_limit,
                                  num_dynamic, np.array([*start, 0.0]), DT)
        self.ctx = self.mon.CreateDefaultContext()
        self.tick = 0

    def step(self, xy, objs=None):
        """Update at the current tick with the robot at ``xy``; returns the status output."""
        self.ctx.SetTime(self.tick * DT)
        self.mon.GetInputPort("pose").FixValue(self.ctx, np.array([*xy, 0.0]))
        self.mon.GetInputPort("objects").FixValue(self.ctx, objects() if objs is None else objs)
        self.ctx.SetDiscreteState(self.mon.EvalUniquePeriodicDiscreteUpdate(self.ctx))
        self.tick += 1
        return self.status()

    def status(self):
        return self.mon.GetOutputPort("status").Eval(self.ctx).copy()


def test_initial_status_is_running():
    ep = Episode([1.0, 1.0])
    s = ep.status()
    assert s[0] == RUNNING and s[1] == 0 and s[2] == 0.0 and s[3] == np.inf
    assert STATUS_NAMES[RUNNING] == "running"


def test_running_steps_accumulate_path_and_min_clearance():
    ep = Episode([1.0, 1.0])
    ep.step([1.0, 1.0])
    ep.step([1.3, 1.4])
    s = ep.step([1.3, 2.4])
    assert s[0] == RUNNING
    assert s[1] == 3
    assert s[2] == pytest.approx(1.5)
    assert s[3] == pytest.approx(1.0 - R)  # the start, 1 m from two walls


def test_start_in_contact_is_a_collision_at_the_first_tick():
    ep = Episode([0.2, 5.0])
    s = ep.step([0.2, 5.0])
    assert s[0] == COLLISION and s[4] == 1 and s[5] == 0.0


def test_tunnelling_through_a_thin_wall_in_one_tick():
    ep = Episode([4.5, 5.0], boxes=np.array([[5.0, 3.0, 5.05, 7.0]]))
    assert ep.step([4.5, 5.0])[0] == RUNNING
    s = ep.step([5.6, 5.0])
    assert s[0] == COLLISION and s[4] == 2 and s[5] == pytest.approx(DT)


def test_wall_contact():
    ep = Episode([1.0, 5.0])
    ep.step([1.0, 5.0])
    s = ep.step([R, 5.0])  # clearance exactly 0
    assert s[0] == COLLISION and s[4] == 1


def test_moving_obstacle_crossing_mid_step_collides():
    ep = Episode([1.0, 5.0], num_dynamic=1)
    assert ep.step([1.0, 5.0], objects([[1.5, 6.0]], [0.25]))[0] == RUNNING
    s = ep.step([2.0, 5.0], objects([[1.5, 4.0]], [0.25]))
    assert s[0] == COLLISION and s[4] == 3
    assert s[3] == pytest.approx(-0.5)


def test_moving_obstacle_passing_behind_is_clear():
    ep = Episode([1.0, 5.0], num_dynamic=1)
    ep.step([1.0, 5.0], objects([[3.0, 5.0]], [0.25]))
    s = ep.step([3.0, 5.0], objects([[3.0, 7.0]], [0.25]))
    assert s[0] == RUNNING


def test_changing_number_of_dynamic_obstacles_is_an_error():
    ep = Episode([1.0, 5.0], num_dynamic=1)
    ep.step([1.0, 5.0], objects([[3.0, 3.0]], [0.25]))
    with pytest.raises(RuntimeError, match="number of dynamic obstacles"):
        ep.step([1.1, 5.0], objects([[3.0, 3.0], [4.0, 4.0]], [0.25, 0.25]))


def test_success_when_the_step_passes_through_the_goal_tolerance():
    ep = Episode([4.0, 5.0], goal=(5.0, 5.2), tol=0.3)
    ep.step([4.0, 5.0])
    s = ep.step([6.0, 5.0])  # both endpoints > 1 m from the goal; the chord passes 0.2 m from it
    assert s[0] == SUCCESS and s[4] == 0 and s[5] == pytest.approx(DT)


def test_near_miss_of_the_goal_is_not_success():
    ep = Episode([4.0, 5.0], goal=(5.0, 5.31), tol=0.3)
    ep.step([4.0, 5.0])
    assert ep.step([6.0, 5.0])[0] == RUNNING


def test_timeout_at_the_time_limit():
    ep = Episode([2.0, 2.0], time_limit=1.0)
    for _ in range(20):  # t = 0 .. 0.95
        assert ep.step([2.0, 2.0])[0] == RUNNING
    s = ep.step([2.0, 2.0])  # t = 1.0
    assert s[0] == TIMEOUT and s[5] == pytest.approx(1.0) and s[1] == 21


def test_collision_takes_priority_over_success():
    ep = Episode([4.0, 5.0], goal=(5.0, 5.0), circles=np.array([[5.6, 5.0, 0.2]]))
    ep.step([4.0, 5.0])
    s = ep.step([5.2, 5.0])  # through the goal and into the chair
    assert s[0] == COLLISION and s[4] == 2


def test_collision_takes_priority_over_timeout_and_success_over_timeout():
    ep = Episode([5.0, 5.0], time_limit=DT)
    ep.step([5.0, 5.0])
    assert ep.step([9.9, 5.0])[0] == COLLISION
    ep = Episode([4.0, 8.0], time_limit=DT)
    ep.step([4.0, 8.0])
    assert ep.step([8.0, 8.0])[0] == SUCCESS


@pytest.mark.parametrize("outcome", ["collision", "success", "timeout"])
def test_status_is_final_once_set(outcome):
    if outcome == "collision":
        ep = Episode([1.0, 5.0])
        ep.step([1.0, 5.0])
        first = ep.step([0.1, 5.0])
    elif outcome == "success":
        ep = Episode([7.0, 8.0])
        ep.step([7.0, 8.0])
        first = ep.step([8.0, 8.0])
    else:
        ep = Episode([2.0, 2.0], time_limit=DT)
        ep.step([2.0, 2.0])
        first = ep.step([2.0, 2.0])
    assert first[0] != RUNNING
    # Later ticks neither change the outcome nor count steps, path or time.
    for xy in ([5.0, 5.0], [0.0, 0.0], [8.0, 8.0]):
        np.testing.assert_array_equal(ep.step(xy), first)


def test_discomfort_ticks_count_pedestrians_within_02m_of_the_robot_disc():
    from orr_drake.objects import kind_code
    from orr_drake.systems.monitor import DISCOMFORT_DIST

    ep = Episode([1.0, 1.0], num_dynamic=2)

    def objs(ped_x: float, robot_x: float = 9.0):
        o = objects([[ped_x, 1.0], [robot_x, 1.0]], [0.3, 0.3])
        o.kinds[1] = kind_code("pedestrian")
        o.kinds[2] = kind_code("robot")  # another robot close by is not a pedestrian
        return o

    gap_in = 1.0 + R + 0.3 + DISCOMFORT_DIST - 0.01  # pedestrian centre giving a 0.19 m gap
    ep.step([1.0, 1.0], objs(3.0, robot_x=1.7))      # 1.15 m from the pedestrian: no discomfort
    ep.step([1.0, 1.0], objs(gap_in, robot_x=1.7))
    ep.step([1.0, 1.0], objs(gap_in, robot_x=1.7))
    ticks, gap = ep.mon.GetOutputPort("comfort").Eval(ep.ctx)
    assert ticks == 2
    assert gap == pytest.approx(DISCOMFORT_DIST - 0.01)


def test_no_pedestrians_no_discomfort():
    ep = Episode([1.0, 1.0], num_dynamic=1)
    ep.step([1.0, 1.0], objects([[1.5, 1.0]], [0.3]))  # kind 0: not a pedestrian
    ticks, gap = ep.mon.GetOutputPort("comfort").Eval(ep.ctx)
    assert ticks == 0 and gap == np.inf
