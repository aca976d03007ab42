"""The dqn_slam baseline: discrete actions, the map observation, training and the policy system."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from orr_drake.errors import OrrError
from orr_drake.learning.dqn import DqnSlamEnv, train_dqn
from orr_drake.policy.dqn import ACTIONS, load_dqn_policy, nearest_action

SHORT = {"task.time_limit_s": 1.0}


def test_nearest_action():
    assert ACTIONS.shape == (15, 2)
    assert tuple(ACTIONS[nearest_action([1.0, 0.0])]) == (1.0, 0.0)
    assert tuple(ACTIONS[nearest_action([0.1, -0.9])]) == (0.0, -1.0)
    assert tuple(ACTIONS[nearest_action([0.6, 0.3])]) == (0.5, 0.5)


def test_env_passes_the_checkers_and_builds_a_map():
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = DqnSlamEnv(scenario="indoor_dynamic", scenario_overrides=SHORT)
    check_env(env, skip_render_check=True)
    sb3_check(DqnSlamEnv(scenario="indoor_dynamic", scenario_overrides=SHORT))
    obs, _ = env.reset(seed=4)
    assert obs["map"].shape == (1, 32, 32)
    # Unknown cells read 0.5; after a scan some are known free (< 0.5) and some occupied.
    m = obs["map"][0]
    assert (m < 0.5).any() and (m > 0.5).any()


def test_tiny_training_writes_a_loadable_policy(tmp_path):
    from orr_drake.policy.dqn import DqnPolicySystem

    meta = train_dqn("indoor_dynamic", 64, 100_000, tmp_path, demo_episodes=0, progress=False)
    assert meta["steps"] == 64 and meta["demo_transitions"] == 0
    q, config = load_dqn_policy(tmp_path / "policy.pt")
    assert config["n_actions"] == 15
    system = DqnPolicySystem(tmp_path / "policy.pt", -0.3, 1.0, 1.5)
    ctx = system.CreateDefaultContext()
    system.GetInputPort("robot").FixValue(ctx, np.zeros(8))
    system.GetInputPort("local_map").FixValue(ctx, np.full(32 * 32, 0.5))
    v, w = system.GetOutputPort("policy_command").Eval(ctx)
    k = system.action_index(np.zeros(8), np.full(32 * 32, 0.5))
    assert (v, w) == (ACTIONS[k][0] * 1.0, ACTIONS[k][1] * 1.5)
    bad = tmp_path / "bad.pt"
    payload = torch.load(tmp_path / "policy.pt", weights_only=True)
    payload["config"]["n_actions"] = 7
    torch.save(payload, bad)
    with pytest.raises(OrrError, match="does not fit"):
        load_dqn_policy(bad)
