"""Fixed tasks, scripted agents and CrowdNav's crossing patterns (config → layout → world)."""

from __future__ import annotations

import re

import numpy as np
import pytest

from orr_drake.config import AT_GOAL, load_scenario
from orr_drake.errors import LayoutError, ScenarioError
from orr_drake.plants.layout import PATTERN_GAP, generate_layout
from orr_drake.plants.world import AGENT_FIELDS, GOAL_REACHED, ObstacleWorld

DT = 0.05
OPEN = {"static.density": 0.0, "robots.count": 0, "world.size": [14.0, 14.0], "vehicles.count": 0,
        "task.min_distance": 2.0, "task.start_regions": [], "task.goal_regions": []}


def layout(**overrides):
    return generate_layout(load_scenario("indoor_dynamic", {**OPEN, **overrides}), 7)


def run(lay, steps, robot=(0.5, 0.5, 0.0)):
    world = ObstacleWorld(lay, DT)
    ctx = world.CreateDefaultContext()
    world.GetInputPort("robot_pose").FixValue(ctx, np.array(robot, float))
    world.GetInputPort("robot_velocity").FixValue(ctx, np.zeros(2))
    xs = [ctx.get_discrete_state_vector().CopyToVector()]
    for k in range(steps):
        ctx.SetTime(k * DT)
        ctx.SetDiscreteState(world.EvalUniquePeriodicDiscreteUpdate(ctx))
        xs.append(ctx.get_discrete_state_vector().CopyToVector())
    na = world.num_agents
    return np.array(xs)[:, : na * AGENT_FIELDS].reshape(-1, na, AGENT_FIELDS)


def test_fixed_start_and_goal_are_used_as_written():
    lay = layout(**{"task.start": [2.0, 3.0, 1.25], "task.goal": [11.0, 12.0], "pedestrians.count": 0})
    assert lay.start.tolist() == [2.0, 3.0, 1.25] and lay.goal.tolist() == [11.0, 12.0]
    drawn = layout(**{"task.start": [2.0, 3.0], "pedestrians.count": 0})
    assert drawn.start[:2].tolist() == [2.0, 3.0] and -np.pi <= drawn.start[2] <= np.pi


A = {"start": [1, 1], "goal": [2, 1]}


@pytest.mark.parametrize("overrides, field", [
    ({"task.start": [1.0]}, "task.start"),
    ({"task.goal": [1.0, 2.0, 3.0]}, "task.goal"),
    ({"task.goal": [30.0, 2.0]}, "task.goal"),
    ({"pedestrians.pattern": "zigzag"}, "pedestrians.pattern"),
    ({"pedestrians.at_goal": "dance"}, "pedestrians.at_goal"),
    ({"pedestrians.pattern_center": [1.0]}, "pedestrians.pattern_center"),
    ({"pedestrians.circle_radius": 0.0}, "pedestrians.circle_radius"),
    ({"pedestrians.agents": [{"start": [1, 1], "goal": [99, 1]}]}, "pedestrians.agents[0].goal"),
    ({"pedestrians.agents": [{**A, "at_goal": "x"}]}, "pedestrians.agents[0].at_goal"),
    ({"pedestrians.agents": [{**A, "speed": 0}]}, "pedestrians.agents[0].speed"),
    ({"pedestrians.agents": [{**A, "colour": 1}]}, "pedestrians.agents[0].colour"),
])
def test_bad_fields_name_themselves(overrides, field):
    with pytest.raises(ScenarioError, match=re.escape(f"field '{field}'")) as e:
        load_scenario("indoor_dynamic", {**OPEN, **overrides})
    assert "\n" not in str(e.value)


def test_a_fixed_start_inside_an_obstacle_is_a_one_line_error():
    with pytest.raises(LayoutError, match="field 'task.start'") as e:
        generate_layout(load_scenario("indoor_dynamic", {
            **OPEN, "task.start": [5.0, 5.0],
            "static.fixed_boxes": [{"center": [5.0, 5.0], "size": [1, 1]}]}), 0)
    assert "\n" not in str(e.value)


def test_circle_crossing_walks_to_the_antipode():
    lay = layout(**{"pedestrians.pattern": "circle_crossing", "pedestrians.count": 5,
                    "pedestrians.speed": 1.0, "pedestrians.radius": 0.3})
    c = np.array([7.0, 7.0])  # the room's centre
    p, g = lay.agent_positions, lay.agent_goals
    assert len(p) == 5
    np.testing.assert_allclose(p + g, np.broadcast_to(2 * c, p.shape), atol=1e-12)
    r = np.linalg.norm(p - c, axis=1)
    assert np.all(np.abs(r - 4.0) <= 0.5 * np.sqrt(2) + 1e-12)
    ends = np.vstack([lay.start[None, :2], lay.goal[None]])
    for i in range(5):  # each start clear of every earlier agent's start and goal (the robot's too)
        earlier = np.vstack([ends, p[:i], g[:i]])
        radii = np.r_[[0.25, 0.25], np.full(2 * i, 0.3)]
        assert np.all(np.linalg.norm(earlier - p[i], axis=1) >= radii + 0.3 + PATTERN_GAP - 1e-12)
    again = layout(**{"pedestrians.pattern": "circle_crossing", "pedestrians.count": 5,
                      "pedestrians.speed": 1.0, "pedestrians.radius": 0.3})
    assert np.array_equal(again.agent_positions, p)  # from the seed


def test_square_crossing_starts_and_goals_on_opposite_halves():
    lay = layout(**{"pedestrians.pattern": "square_crossing", "pedestrians.count": 6,
                    "pedestrians.square_width": 10.0})
    dx_start = lay.agent_positions[:, 0] - 7.0
    dx_goal = lay.agent_goals[:, 0] - 7.0
    assert len(dx_start) == 6
    assert np.all(dx_start * dx_goal <= 0)
    assert np.all(np.abs(lay.agent_positions - 7.0) <= 5.0) and np.all(np.abs(lay.agent_goals - 7.0) <= 5.0)


def test_scripted_agents_stop_or_return_at_their_goals():
    lay = layout(**{"pedestrians.count": 0, "task.start": [1.0, 1.0], "task.goal": [1.0, 13.0],
                    "pedestrians.agents": [
                        {"start": [4.0, 7.0], "goal": [10.0, 7.0], "speed": 1.0, "at_goal": "stop"},
                        {"start": [4.0, 3.0], "goal": [10.0, 3.0], "speed": 1.0, "at_goal": "return"},
                        {"start": [4.0, 11.0], "goal": [10.0, 11.0], "speed": 1.0, "at_goal": "next"}]})
    assert lay.agent_modes.tolist() == [AT_GOAL.index("stop"), AT_GOAL.index("return"), AT_GOAL.index("next")]
    ag = run(lay, 400, robot=(1.0, 1.0, 0.0))  # 20 s
    stop, ret, nxt = ag[:, 0], ag[:, 1], ag[:, 2]
    # stop: reaches its goal, keeps it and stands still there.
    assert np.all(stop[:, 6:8] == [10.0, 7.0])
    assert np.linalg.norm(stop[-1, 0:2] - [10.0, 7.0]) < GOAL_REACHED
    assert np.all(np.linalg.norm(stop[-40:, 2:4], axis=1) < 1e-3)
    # return: reaches the goal, then heads back to its start.
    assert np.any(np.all(ret[:, 6:8] == [4.0, 3.0], axis=1))
    t_back = int(np.argmax(np.all(ret[:, 6:8] == [4.0, 3.0], axis=1)))
    assert np.linalg.norm(ret[t_back, 0:2] - [10.0, 3.0]) < GOAL_REACHED + 0.1
    assert np.linalg.norm(ret[min(t_back + 100, 400), 0:2] - [4.0, 3.0]) < np.linalg.norm(
        ret[t_back, 0:2] - [4.0, 3.0]) - 3.0
    # next: picks another (random) goal once there.
    assert len({tuple(g) for g in nxt[:, 6:8]}) > 1


def test_existing_scenarios_draw_the_same_layouts():
    """The new fields leave random-pattern scenarios' draws untouched (golden replays hold)."""
    lay = generate_layout(load_scenario("indoor_dynamic"), 3)
    assert np.all(lay.agent_modes == AT_GOAL.index("next"))
    np.testing.assert_array_equal(lay.agent_starts, lay.agent_positions)
