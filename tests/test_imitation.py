"""DAgger warm start (learning.imitation): the expert inside the env, labels, returns, the fit."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from orr_drake.learning.env import SEED_STRIDE, OrrNavEnv
from orr_drake.learning.imitation import (
    DaggerConfig,
    collect_episodes,
    discounted_returns,
    fit_policy,
    imitation_seeds,
    run_dagger,
)
from orr_drake.learning.train import policy_config_for
from orr_drake.policy.checkpoint import load_policy
from orr_drake.policy.networks import build_policy
from orr_drake.policy.observation import space_sizes

SHORT = {"task.time_limit_s": 1.5}


def test_discounted_returns_restart_at_episode_ends():
    r = np.array([1.0, 1.0, 1.0, 2.0, 2.0])
    done = np.array([False, False, True, False, True])
    ret = discounted_returns(r, done, 0.5)
    np.testing.assert_allclose(ret, [1 + 0.5 + 0.25, 1 + 0.5, 1, 2 + 1, 2])


def test_imitation_seeds_avoid_ppo_sequences_and_evaluation_seeds():
    seeds = imitation_seeds(100_000, 0, 50)
    assert len(set(seeds)) == 50
    ppo = {100_000 + i + SEED_STRIDE * j for i in range(8) for j in range(100)}
    assert not set(seeds) & ppo
    assert min(seeds) >= 100_000  # evaluation uses seeds below 100000
    assert imitation_seeds(100_000, 10, 2) == seeds[10:12]


def test_expert_action_follows_the_classical_command():
    env = OrrNavEnv("indoor_dynamic", expert=True, scenario_overrides=SHORT)
    obs, info = env.reset(options={"episode_seed": 3})
    a = info["expert_action"]
    assert a.shape == (2,) and np.all(np.abs(a) <= 1.0)
    moved = False
    for _ in range(10):
        obs, _, term, trunc, info = env.step(info["expert_action"])
        moved |= float(np.abs(info["expert_action"]).max()) > 0.05
        if term or trunc:
            break
    assert moved  # the planner turns or drives towards its path: not a zero command
    with pytest.raises(RuntimeError, match="expert=True"):
        OrrNavEnv("indoor_dynamic", scenario_overrides=SHORT).expert_action()


def test_collect_episodes_labels_every_visited_observation():
    kwargs = {"scenario": "indoor_dynamic", "scenario_overrides": SHORT}
    a = collect_episodes(kwargs, [11, 12], beta=1.0, policy_file=None, rng_seed=0)
    b = collect_episodes(kwargs, [11, 12], beta=1.0, policy_file=None, rng_seed=0)
    n = len(a["reward"])
    assert n == sum(a["lengths"]) == 2 * 30  # 1.5 s at 20 Hz, both time out
    assert a["outcomes"] == ["timeout", "timeout"]
    assert a["expert_action"].shape == (n, 2) and a["nodes"].shape == (n, 32, 9)
    assert a["done"].sum() == 2 and a["done"][-1]
    np.testing.assert_array_equal(a["episode"], np.repeat([0, 1], 30))
    for k in ("robot", "scan", "expert_action", "reward"):
        np.testing.assert_array_equal(a[k], b[k])  # deterministic per seed


def _sizes() -> dict[str, int]:
    return space_sizes(OrrNavEnv("indoor_dynamic").observation_space)


@pytest.mark.parametrize("method", ["orr", "ppo"])
def test_fit_policy_moves_the_actor_towards_the_labels(method):
    torch.manual_seed(0)
    config = policy_config_for(method, _sizes())
    policy = build_policy(config)
    rng = np.random.default_rng(0)
    n = 64
    data = {"robot": rng.normal(size=(n, 8)).astype(np.float32),
            "scan": rng.uniform(size=(n, 90)).astype(np.float32),
            "nodes": np.zeros((n, 32, 9), np.float32), "adjacency": np.zeros((n, 32, 32), np.float32),
            "mask": np.zeros((n, 32), np.float32)}
    data["mask"][:, :2] = 1
    # A learnable label: turn towards the goal's lateral offset.
    data["expert_action"] = np.stack([np.full(n, 0.8), np.tanh(data["robot"][:, 1])], 1).astype(np.float32)
    returns = np.linspace(-1, 1, n).astype(np.float32)
    cfg = DaggerConfig(grad_steps=60, batch_size=32, lr=3e-3)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(0)
    first = fit_policy(policy, data, returns, DaggerConfig(grad_steps=1, batch_size=64), opt, gen)
    fit_policy(policy, data, returns, cfg, opt, gen)
    last = fit_policy(policy, data, returns, DaggerConfig(grad_steps=1, batch_size=64), opt, gen)
    assert last["action_mse"] < 0.5 * first["action_mse"]


def test_run_dagger_writes_a_loadable_policy(tmp_path):
    config = policy_config_for("orr", _sizes())
    kwargs = {"scenario": "indoor_dynamic", "scenario_overrides": {"task.time_limit_s": 0.5},
              "relation_features": True, "reward": "two_layer"}
    cfg = DaggerConfig(iterations=2, episodes=2, grad_steps=3, batch_size=16)
    record = run_dagger(config, kwargs, tmp_path, seed=100_000, cfg=cfg, workers=1, torch_threads=1,
                        log=lambda _: None)
    assert [r["round"] for r in record["history"]] == [0, 1]
    assert record["history"][0]["beta"] == 1.0 and record["history"][1]["beta"] == 0.5
    assert record["samples"] == 4 * 10
    policy, loaded = load_policy(tmp_path / "policy.pt")
    assert loaded == config


def test_guide_waypoint_follows_the_planner_path():
    env = OrrNavEnv("indoor_dynamic", scenario_overrides=SHORT)
    env.reset(options={"episode_seed": 3})
    planner_path = env.guide_path()
    assert planner_path.shape[1] == 2 and len(planner_path) >= 2
    plain = OrrNavEnv("indoor_dynamic", scenario_overrides=SHORT, guide="global")
    plain.reset(options={"episode_seed": 3})
    np.testing.assert_array_equal(plain.guide_path(), plain.global_path)
    with pytest.raises(ValueError, match="guide"):
        OrrNavEnv("indoor_dynamic", guide="nope")
