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


def _short_indoor(tmp_path):
    from importlib import resources

    text = resources.files("orr_drake").joinpath("scenarios/indoor_dynamic.yaml").read_text()
    path = tmp_path / "short_indoor.yaml"
    path.write_text(text.replace("time_limit_s: 60.0", "time_limit_s: 1.0"))
    assert path.read_text() != text
    return str(path)


def test_dqn_checkpoints_resume_and_stop_cleanly(tmp_path):
    import os
    import signal

    from stable_baselines3.common.monitor import Monitor

    from orr_drake.errors import Stopped
    from orr_drake.learning.checkpoints import latest_checkpoint

    scen, out = _short_indoor(tmp_path), tmp_path / "run"
    meta = train_dqn(scen, 128, 7, out, demo_episodes=1, progress=False, checkpoint_every=64)
    names = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert names == ["dqn_128_steps.pt", "dqn_64_steps.pt"] and meta["resumed_from"] is None
    first = torch.load(out / "checkpoints" / "dqn_128_steps.pt", weights_only=True)
    half = torch.load(out / "checkpoints" / "dqn_64_steps.pt", weights_only=True)
    # At rollout boundaries: every stored step counted, its gradient step taken (one per 4).
    assert first["num_timesteps"] == first["n_calls"] == 128 and half["n_calls"] == 64
    assert first["n_updates"] - half["n_updates"] == 64 // 4
    # The final checkpoint is the policy written at the end.
    policy = torch.load(out / "policy.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(policy[k], v) for k, v in first["q_net"].items())
    before = (out / "checkpoints" / "dqn_128_steps.pt").read_bytes()
    # Rerun with the same settings and nothing left to do: the networks come back as saved.
    meta = train_dqn(scen, 128, 7, out, demo_episodes=1, progress=False, checkpoint_every=64)
    assert meta["resumed_from"].endswith("dqn_128_steps.pt") and meta["env_seed"] == 7 + 10**8 + 128
    policy = torch.load(out / "policy.pt", weights_only=True)["state_dict"]
    assert all(torch.equal(policy[k], v) for k, v in first["q_net"].items())
    assert (out / "checkpoints" / "dqn_128_steps.pt").read_bytes() == before
    # Other settings (the demonstrations, the total that ε's schedule spans) refuse to
    # resume, in one line naming them, before any demonstration is collected.
    with pytest.raises(OrrError, match="field 'settings'.*demo_episodes"):
        train_dqn(scen, 128, 7, out, demo_episodes=0, progress=False, checkpoint_every=64)
    with pytest.raises(OrrError, match="field 'settings'.*steps"):
        train_dqn(scen, 256, 7, out, demo_episodes=1, progress=False, checkpoint_every=64)
    # A signal stops it at the next rollout boundary (train_freq 4: the signal during step
    # 10, the stop at 12), with a checkpoint there, and says how to resume.
    original, calls = Monitor.step, []

    def step(self, action):
        calls.append(1)
        if len(calls) == 10:
            os.kill(os.getpid(), signal.SIGTERM)
        return original(self, action)

    Monitor.step = step
    try:
        with pytest.raises(Stopped, match="stopped by SIGTERM at 12 steps"):
            train_dqn(scen, 1000, 7, tmp_path / "stopped", demo_episodes=1, progress=False)
    finally:
        Monitor.step = original
    last = torch.load(latest_checkpoint(tmp_path / "stopped" / "checkpoints", "dqn"), weights_only=True)
    assert last["num_timesteps"] == last["n_calls"] == 12
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_a_dqn_runs_checkpoints_make_a_learning_curve(tmp_path):
    from orr_drake.evaluation.curve import learning_curve
    from orr_drake.learning.dqn import export_dqn_checkpoint_policy
    from orr_drake.policy.dqn import load_dqn_policy

    scen, out = _short_indoor(tmp_path), tmp_path / "run"
    train_dqn(scen, 128, 7, out, demo_episodes=1, progress=False, checkpoint_every=64)
    # A checkpoint's Q-network as a policy.pt, with the run's network config.
    info = export_dqn_checkpoint_policy(out / "checkpoints" / "dqn_64_steps.pt", tmp_path / "p64.pt",
                                        out / "policy.pt")
    assert info["steps"] == 64
    q64, config = load_dqn_policy(tmp_path / "p64.pt")
    assert config == load_dqn_policy(out / "policy.pt")[1]
    half = torch.load(out / "checkpoints" / "dqn_64_steps.pt", weights_only=True)["q_net"]
    assert all(torch.equal(q64.state_dict()[k], v) for k, v in half.items())
    with pytest.raises(OrrError, match="not an orr_drake DQN checkpoint"):
        export_dqn_checkpoint_policy(out / "policy.pt", tmp_path / "x.pt", out / "policy.pt")
    curve = learning_curve(out, scen, "dqn_slam", tmp_path / "curve", every=64, episodes=1, workers=1,
                           progress=False, log=lambda *_: None)
    assert curve["values"] == [64, 128] and curve["meta"]["param"] == "DQN steps"
    assert "| DQN steps |" in (tmp_path / "curve" / "summary.md").read_text()
