"""The learning layer: rewards (eqs 3, 7, 8) on hand-computed cases, and the OrrNav gym env."""

from __future__ import annotations

import math
import warnings

import gymnasium
import numpy as np
import pytest

from orr_drake.geometry import lookahead_point, to_robot_frame
from orr_drake.learning import ENV_ID
from orr_drake.learning.env import OrrNavEnv
from orr_drake.learning.rewards import (
    Reward,
    RewardParams,
    base_reward,
    clearance_penalty,
    default_l_max,
    fusion_reward,
    progress_reward,
    relation_reward,
    two_layer_reward,
)
from orr_drake.objects import BOX, CIRCLE, DYNAMIC, STATIC, TARGET, ObjectSet, RelationGraphState
from orr_drake.policy.observation import action_to_velocity
from orr_drake.systems.monitor import COLLISION, RUNNING, SUCCESS

SHORT = {"task.time_limit_s": 5}
#: An empty room with start and goal 2.5 m apart: success within a few seconds.
EMPTY = {
    "task.time_limit_s": 20, "static.density": [0.0, 0.0], "pedestrians.count": [0, 0],
    "robots.count": [0, 0], "task.min_distance": 2.0,
    "task.start_regions": [{"center": [5.0, 5.0], "size": [0.2, 0.2]}],
    "task.goal_regions": [{"center": [5.0, 7.5], "size": [0.2, 0.2]}],
}


# ---------------------------------------------------------------------------- rewards
def test_base_reward_eq7():
    # d = 5 m, L_max = 50 m: path penalty 0.1 * 5 / 50 = 0.01.
    assert base_reward(False, False, [0, 0], [3, 4], 50.0) == pytest.approx(-0.01)
    assert base_reward(True, False, [0, 0], [3, 4], 50.0) == pytest.approx(10 - 0.01)
    assert base_reward(False, True, [0, 0], [3, 4], 50.0) == pytest.approx(-5 - 0.01)
    batch = base_reward([1, 0], [0, 1], [[0, 0], [0, 0]], [[3, 4], [0, 10]], 50.0)
    np.testing.assert_allclose(batch, [9.99, -5.02])
    assert default_l_max(60.0, 1.0) == 60.0


def test_relation_reward_eq8():
    robot = [0.0, 0.0]
    dyn = [[0.8, 0.0], [0.0, 1.6]]  # d / d_s = 1 and 2
    closeness = math.exp(-1) + math.exp(-2)
    # Static shares 0.2/0.8 + 0.6/0.8 = 1: the literal static term is -1 whenever related.
    assert relation_reward(robot, dyn, [0.2, 0.6]) == pytest.approx(-closeness - 1.0)
    assert relation_reward(robot, dyn, [0.2, 0.6], dynamic_sign=1.0) == pytest.approx(closeness - 1.0)
    assert relation_reward(robot, dyn, np.zeros(0)) == pytest.approx(-closeness)
    assert relation_reward(robot, np.zeros((0, 2)), [0.0, 0.0]) == 0.0
    # Masked padding rows do not count.
    padded = [*dyn, [0.1, 0.0]]
    assert relation_reward(robot, padded, [0.3], dynamic_mask=[1, 1, 0]) == pytest.approx(-closeness - 1)
    r = two_layer_reward(-0.01, relation_reward(robot, dyn, [0.2, 0.6]), 0.4)
    assert r == pytest.approx(-0.01 + 0.4 * (-closeness - 1.0))


def test_fusion_reward_eq3():
    strength = [0.5, 0.8, 0.3]
    dist = [0.5, 1.0, 0.0]  # d / d_s = 1, 2, 0
    rel = (0.5 * math.exp(-1) + 0.8 * math.exp(-2) + 0.3) / 3
    r_path = 1.0 / (1.0 + 1.0)
    assert fusion_reward(False, False, 1.0, strength, dist) == pytest.approx(r_path + 2 * rel)
    assert fusion_reward(True, False, 1.0, strength, dist) == pytest.approx(10 + r_path + 2 * rel)
    assert fusion_reward(False, True, 1.0, strength, dist) == pytest.approx(-15 + r_path + 2 * rel)
    # No objects: the relation term vanishes (N = 0).
    assert fusion_reward(False, False, 3.0, np.zeros(0), np.zeros(0)) == pytest.approx(0.25)
    assert progress_reward(2.0, 1.5) == 0.0
    assert progress_reward(2.0, 1.5, weight=2.0) == pytest.approx(1.0)


def _scene():
    """Robot at the origin, goal at (3, 4), one static box node and one dynamic node."""
    objects = ObjectSet(
        ids=np.array([0, 1, 2]), types=np.array([STATIC, DYNAMIC, TARGET]), kinds=np.zeros(3, int),
        shapes=np.array([BOX, CIRCLE, CIRCLE]),
        positions=np.array([[2.0, 0.0], [0.8, 0.0], [3.0, 4.0]]), velocities=np.zeros((3, 2)),
        accelerations=np.zeros((3, 2)), half_extents=np.full((3, 2), 0.25),
    )
    strength = np.zeros((4, 4))
    strength[0, 1:] = [0.9, 0.4, 0.6]  # robot -> goal, static, dynamic
    graph = RelationGraphState(
        node_ids=np.array([-1, -2, 10, 11]), node_types=np.array([-1, TARGET, STATIC, DYNAMIC]),
        positions=np.array([[0.0, 0.0], [3.0, 4.0], [2.0, 0.0], [0.8, 0.0]]),
        velocities=np.zeros((4, 2)), strength=strength, adjacency=(strength > 0).astype(float),
        weights=strength, edges=strength > 0, confidence=0.6, complexity=0.3, learning_rate=0.0,
        exploration=0.0,
    )
    return objects, graph


@pytest.mark.parametrize("kind", ["two_layer", "fusion", "base"])
@pytest.mark.parametrize("code", [RUNNING, SUCCESS, COLLISION])
def test_reward_system_matches_functions(kind, code):
    objects, graph = _scene()
    system = Reward(goal=[3.0, 4.0], l_max=50.0, kind=kind)
    ctx = system.CreateDefaultContext()
    system.GetInputPort("pose").FixValue(ctx, [0.0, 0.0, 0.3])
    system.GetInputPort("objects").FixValue(ctx, objects)
    system.GetInputPort("graph").FixValue(ctx, graph)
    system.GetInputPort("status").FixValue(ctx, [code, 0, 0, 1, 0, 0])
    g, c = code == SUCCESS, code == COLLISION
    base = base_reward(g, c, [0, 0], [3, 4], 50.0)
    expected = {
        "base": base,
        # One dynamic obstacle at 0.8 m, one static relation (share 1).
        "two_layer": base + 0.4 * (-math.exp(-1) - 1.0),
        # N = 3 non-robot nodes at 5, 2 and 0.8 m with R = 0.9, 0.4, 0.6; d_goal = 5.
        "fusion": 10 * g - 15 * c + 1 / 6
        + 2 * (0.9 * math.exp(-10) + 0.4 * math.exp(-4) + 0.6 * math.exp(-1.6)) / 3,
    }[kind]
    assert system.GetOutputPort("reward").Eval(ctx)[0] == pytest.approx(expected)


def test_reward_system_progress_term_is_opt_in():
    objects, graph = _scene()
    system = Reward([3.0, 4.0], 50.0, "base", RewardParams(progress_weight=1.0), initial_position=[0.0, 10.0])
    ctx = system.CreateDefaultContext()
    for name, value in (("pose", [0.0, 0.0, 0.0]), ("objects", objects), ("graph", graph),
                        ("status", np.zeros(6))):
        system.GetInputPort(name).FixValue(ctx, value)
    # Previous distance |(0,10)-(3,4)| = sqrt(45), now 5.
    expected = base_reward(0, 0, [0, 0], [3, 4], 50.0) + math.sqrt(45) - 5
    assert system.GetOutputPort("reward").Eval(ctx)[0] == pytest.approx(expected)
    with pytest.raises(ValueError, match="unknown kind"):
        Reward([0, 0], 1.0, "nosuch")


def test_reward_system_potential_shaping_of_eq8():
    # relation_shaping="potential": r_base + λ_r (γ Φ' - Φ) with Φ = eq 8's r_rel; nothing on
    # the first tick (no previous potential), Φ' = 0 on a terminal step.
    from orr_drake.learning.rewards import potential_shaping

    objects, graph = _scene()
    params = RewardParams(relation_shaping="potential")
    system = Reward([3.0, 4.0], 50.0, "two_layer", params)
    ctx = system.CreateDefaultContext()
    for name, value in (("pose", [0.0, 0.0, 0.3]), ("objects", objects), ("graph", graph),
                        ("status", np.zeros(6))):
        system.GetInputPort(name).FixValue(ctx, value)
    base = base_reward(0, 0, [0, 0], [3, 4], 50.0)
    rel = -math.exp(-1) - 1.0  # the scene of test_reward_system_matches_functions
    assert system.GetOutputPort("reward").Eval(ctx)[0] == pytest.approx(base)
    ctx.SetDiscreteState(system.EvalUniquePeriodicDiscreteUpdate(ctx))
    shaped = system.GetOutputPort("reward").Eval(ctx)[0]
    assert shaped == pytest.approx(base + 0.4 * (0.99 * rel - rel))
    system.GetInputPort("status").FixValue(ctx, [COLLISION, 0, 0, 1, 0, 0])
    crash = system.GetOutputPort("reward").Eval(ctx)[0]
    assert crash == pytest.approx(base_reward(0, 1, [0, 0], [3, 4], 50.0) + 0.4 * (0.0 - rel))
    assert potential_shaping(-1.0, -0.5, 0.9, False) == pytest.approx(0.55)
    with pytest.raises(ValueError, match="relation_shaping"):
        RewardParams(relation_shaping="nope")


def test_clearance_penalty_is_zero_in_free_space_and_opt_in():
    np.testing.assert_allclose(clearance_penalty([0.0, 0.05, 0.1, 0.5, -0.01], 0.1, 0.2),
                               [0.2, 0.1, 0.0, 0.0, 0.22])  # inside the footprint: more
    assert clearance_penalty(0.0) == 0.0  # weight 0: off
    objects, graph = _scene()

    def reward(params, clearance):
        system = Reward([3.0, 4.0], 50.0, "base", params, static_clearance=clearance, robot_radius=0.25)
        ctx = system.CreateDefaultContext()
        for name, value in (("pose", [1.0, 0.0, 0.0]), ("objects", objects), ("graph", graph),
                            ("status", np.zeros(6))):
            system.GetInputPort(name).FixValue(ctx, value)
        return system.GetOutputPort("reward").Eval(ctx)[0]

    base = base_reward(0, 0, [1, 0], [3, 4], 50.0)
    def wall(points):  # the robot's centre 0.28 m from a wall: its disc 0.03 m off
        return np.full(len(points), 0.28)

    params = RewardParams(clearance_weight=0.5, clearance_margin=0.1)
    assert reward(params, wall) == pytest.approx(base - 0.5 * (1 - 0.03 / 0.1))
    assert reward(RewardParams(), wall) == pytest.approx(base)
    with pytest.raises(ValueError, match="static_clearance"):
        Reward([3.0, 4.0], 50.0, "base", params)
    # As a potential: nothing on the first tick, then γ Φ' - Φ (here Φ' = Φ: (γ - 1) Φ).
    potential = RewardParams(clearance_weight=0.5, clearance_shaping="potential")
    shaped = Reward([3.0, 4.0], 50.0, "base", potential, static_clearance=wall, robot_radius=0.25)
    ctx = shaped.CreateDefaultContext()
    for name, value in (("pose", [1.0, 0.0, 0.0]), ("objects", objects), ("graph", graph),
                        ("status", np.zeros(6))):
        shaped.GetInputPort(name).FixValue(ctx, value)
    assert shaped.GetOutputPort("reward").Eval(ctx)[0] == pytest.approx(base)
    ctx.SetDiscreteState(shaped.EvalUniquePeriodicDiscreteUpdate(ctx))
    phi = -0.5 * (1 - 0.03 / 0.1)
    assert shaped.GetOutputPort("reward").Eval(ctx)[0] == pytest.approx(base + (0.99 - 1.0) * phi)
    with pytest.raises(ValueError, match="clearance_shaping"):
        RewardParams(clearance_shaping="nope")
    with pytest.raises(ValueError, match="clearance_margin"):
        RewardParams(clearance_weight=0.1, clearance_margin=0.0)


def test_env_clearance_weight_reaches_the_reward():
    # The same straight drive into a wall or an obstacle with and without the cost: the
    # rewards agree in free space and the costed one falls below the other only near the end.
    kwargs = {"scenario_overrides": {"task.time_limit_s": 30}, "reward": "base"}
    plain, costed = OrrNavEnv(**kwargs), OrrNavEnv(**kwargs, clearance_weight=0.3, clearance_margin=0.2)
    assert (costed.reward_params.clearance_weight, costed.reward_params.clearance_margin) == (0.3, 0.2)
    plain.reset(seed=0)
    costed.reset(seed=0)
    diffs = []
    for _ in range(600):
        _, r0, term, trunc, _ = plain.step(np.array([1.0, 0.0]))
        _, r1, *_ = costed.step(np.array([1.0, 0.0]))
        diffs.append(r1 - r0)
        if term or trunc:
            break
    assert term and diffs[0] == 0.0
    assert all(d <= 0.0 for d in diffs) and min(diffs) < -0.1  # 0.3 at contact, linear to 0 at 0.2 m
    plain.close()
    costed.close()


# ---------------------------------------------------------------------------- helpers
def test_action_mapping_and_frames():
    np.testing.assert_allclose(action_to_velocity([1.0, -1.0], -0.3, 1.0, 1.5), [1.0, -1.5])
    np.testing.assert_allclose(action_to_velocity([-1.0, 0.5], -0.3, 1.0, 1.5), [-0.3, 0.75])
    np.testing.assert_allclose(action_to_velocity([np.nan, 3.0], -0.3, 1.0, 1.5), [0.0, 1.5])
    np.testing.assert_allclose(to_robot_frame([1.0, 1.0], np.array([1.0, 0.0, math.pi / 2])), [1.0, 0.0],
                               atol=1e-12)
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 5.0]])
    np.testing.assert_allclose(lookahead_point(path, np.array([0.5, 0.2]), 1.5), [1.0, 1.0])
    np.testing.assert_allclose(lookahead_point(path, np.array([1.0, 4.9]), 1.5), [1.0, 5.0])


# ---------------------------------------------------------------------------- env
def test_registered_and_spaces():
    env = gymnasium.make(ENV_ID, scenario_overrides=SHORT, max_nodes=16, scan_beams=45)
    obs, info = env.reset(seed=1)
    shapes = {k: v.shape for k, v in obs.items()}
    assert shapes == {"robot": (8,), "scan": (45,), "nodes": (16, 9), "adjacency": (16, 16), "mask": (16,)}
    assert all(v.dtype == np.float32 for v in obs.values())
    assert info["episode_seed"] == 1 and info["outcome"] == "running"
    assert {"complexity", "confidence", "path_length"} <= set(info)
    nodes, mask = obs["nodes"], obs["mask"]
    assert nodes[0, 5] == 1 and nodes[1, 6] == 1 and mask[:2].sum() == 2
    assert np.all(nodes[mask == 0] == 0)
    assert np.all(obs["adjacency"][mask == 0] == 0) and np.all(obs["adjacency"][:, mask == 0] == 0)
    env.close()


def test_gymnasium_and_sb3_check_env():
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = OrrNavEnv(scenario_overrides=SHORT, max_nodes=12, scan_beams=30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded Box bounds and similar advice
        gym_check(env, skip_render_check=True)
        sb3_check(env, warn=False)


def test_same_seed_same_observations_and_seed_sequence():
    actions = np.random.default_rng(7).uniform(-1, 1, (25, 2))

    def rollout():
        env = OrrNavEnv(scenario_overrides=SHORT, seed=None)
        obs, info = env.reset(seed=3)
        out = [obs]
        rewards = []
        for a in actions:
            obs, r, term, trunc, _ = env.step(a)
            out.append(obs)
            rewards.append(r)
            if term or trunc:
                break
        _, info2 = env.reset()  # SB3 passes seed=None after the first reset
        return out, rewards, info["episode_seed"], info2["episode_seed"]

    a, b = rollout(), rollout()
    assert len(a[0]) == len(b[0]) > 1
    for oa, ob in zip(a[0], b[0], strict=True):
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key])
    assert a[1] == b[1]
    assert (a[2], a[3]) == (3, 1003)


def test_collision_terminates():
    env = OrrNavEnv(scenario_overrides={"task.time_limit_s": 30})
    env.reset(seed=0)
    for _ in range(600):  # driving straight in a closed room ends in a wall or an obstacle
        _, r, term, trunc, info = env.step(np.array([1.0, 0.0]))
        if term or trunc:
            break
    assert term and not trunc and info["outcome"] == "collision"
    assert r < -4.0  # r_c = 5 dominates the step's reward


def test_success_terminates():
    env = OrrNavEnv(scenario_overrides=EMPTY, reward="base")
    obs, _ = env.reset(seed=0)
    for _ in range(400):
        gx, gy = obs["robot"][:2]
        bearing = math.atan2(gy, gx)
        a = np.array([0.6 if abs(bearing) < 0.5 else 0.0, np.clip(2 * bearing, -1, 1)])
        obs, r, term, trunc, info = env.step(a)
        if term or trunc:
            break
    assert term and not trunc and info["outcome"] == "success" and info["is_success"]
    assert r > 9.0
    assert info["path_length"] > 2.0


def test_timeout_truncates():
    env = OrrNavEnv(scenario_overrides={**EMPTY, "task.time_limit_s": 1.0})
    env.reset(seed=0)
    steps = 0
    while True:
        _, _, term, trunc, info = env.step(np.zeros(2))
        steps += 1
        if term or trunc:
            break
    assert trunc and not term and info["outcome"] == "timeout" and steps == 20


def test_relation_features_off_zeroes_graph_part():
    on = OrrNavEnv(scenario_overrides=SHORT)
    off = OrrNavEnv(scenario_overrides=SHORT, relation_features=False)
    # Seed 0 starts facing furniture (some seeds start facing a wall and track nothing yet).
    obs_on, _ = on.reset(seed=0)
    obs_off, _ = off.reset(seed=0)
    for _ in range(10):
        obs_on, *_ = on.step(np.array([0.3, 0.0]))
        obs_off, *_ = off.step(np.array([0.3, 0.0]))
    assert obs_on["mask"].sum() > 2, "the scene should have tracked objects"
    assert obs_off["mask"].sum() == 2
    assert np.all(obs_off["nodes"][2:] == 0) and np.all(obs_off["adjacency"] == 0)
    np.testing.assert_array_equal(obs_off["nodes"][:2], obs_on["nodes"][:2])
    np.testing.assert_array_equal(obs_off["robot"], obs_on["robot"])
    np.testing.assert_array_equal(obs_off["scan"], obs_on["scan"])


def test_reset_releases_the_previous_episodes_systems():
    """pydrake keeps Python systems alive after their diagram is dropped (drake#22515); a
    reset empties the previous episode's, so a training process does not grow by an episode's
    grids and planners at every reset, and the new episode runs as before."""
    import gc
    import weakref

    env = OrrNavEnv(scenario_overrides=SHORT, expert=True)
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.zeros(2))
    old = env.diagram
    local = old.GetSubsystemByName("planner").GetSubsystemByName("local_planner")
    pool = weakref.ref(local._pool[0]) if local._pool else None
    first = [env.step(np.zeros(2))[0]["robot"] for _ in range(3)]
    env.reset(seed=3)
    gc.collect()
    assert env.diagram is not old
    assert not local.__dict__ and not old.GetSubsystemByName("world").__dict__  # released
    assert pool is None or pool() is None  # D* Lite's pooled planners are freed
    for _ in range(5):
        env.step(np.zeros(2))
    again = [env.step(np.zeros(2))[0]["robot"] for _ in range(3)]
    np.testing.assert_array_equal(np.array(first), np.array(again))  # the same episode, bit for bit


def test_release_diagram_empties_every_python_system_of_nested_diagrams():
    from orr_drake.diagram import build_navigation_diagram, release_diagram

    nav = build_navigation_diagram("corridor", "classical", seed=0)
    systems, stack = [], [nav.diagram]
    while stack:
        s = stack.pop()
        systems.append(s)
        if hasattr(s, "GetSystems"):
            stack.extend(s.GetSystems())
    python_systems = [s for s in systems if getattr(s, "__dict__", None)]
    assert len(python_systems) > 10
    release_diagram(nav.diagram)
    assert all(not s.__dict__ for s in python_systems)


@pytest.mark.parametrize("method", ["orr", "no_orr", "ppo"])
def test_the_method_diagram_observes_the_graph_as_its_method_trained(tmp_path, method):
    """The graph entries a learned method's policy reads in the Drake diagram are built with
    the relation features of the environment ``orr-nav train`` gave that method: the stock
    MLP of ``ppo`` flattens them, and trained with only the robot and goal rows (it once
    saw every tracked object at evaluation, a different input from the one it learned on)."""
    import torch
    from pydrake.systems.analysis import Simulator

    from orr_drake.diagram import build_navigation_diagram
    from orr_drake.learning.imitation import save_policy_state
    from orr_drake.learning.train import METHOD_ENV_KWARGS, policy_config_for
    from orr_drake.policy.networks import build_policy
    from orr_drake.policy.system import PolicySystem, trained_relation_features

    torch.manual_seed(0)
    config = policy_config_for(method, {"robot_dim": 8, "scan_beams": 90, "max_nodes": 32, "node_dim": 9})
    path = tmp_path / "policy.pt"
    save_policy_state(path, config, build_policy(config))
    wanted = METHOD_ENV_KWARGS[method]["relation_features"]
    assert trained_relation_features(config) == wanted
    # Seed 0 starts facing furniture: objects are tracked within ten ticks (see above).
    nav = build_navigation_diagram("indoor_dynamic", method, seed=0, method_kwargs={"policy": str(path)})
    sim = Simulator(nav.diagram)
    sim.AdvanceTo(1.0)
    controller = nav.diagram.GetSubsystemByName("method")
    policy = next(s for s in controller.GetSystems() if isinstance(s, PolicySystem))
    seen = policy.observation(policy.GetMyContextFromRoot(sim.get_context()))
    if policy.needs_graph:
        assert (seen["mask"].sum() > 2) == wanted  # every tracked object a node, or robot and goal only
    else:  # no_orr's network has no graph branch: it is handed padding
        assert seen["mask"].sum() == 0
