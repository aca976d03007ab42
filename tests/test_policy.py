"""Policy network (eq 6, eq 9), PPO training with eq 10, checkpoints and PolicySystem."""

from __future__ import annotations

import json
import math
import pathlib

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from orr_drake.errors import OrrError
from orr_drake.learning.train import EPS0, ETA0, K_EPS, K_ETA, latest_checkpoint, train
from orr_drake.policy.checkpoint import load_policy
from orr_drake.policy.networks import (
    GRAPH_KINDS,
    GraphEncoder,
    OrrActorCriticPolicy,
    OrrFeaturesExtractor,
    eq6_readout,
    gat_attention,
    trim_padding,
)
from orr_drake.policy.observation import observation_space

N, F, BEAMS = 32, 9, 90
COMPLEXITY = 0.3


class StubNavEnv(gym.Env):
    """Tiny env with OrrNav-v0's spaces: a point robot steering to a goal in 20 steps."""

    def __init__(self, **_: object) -> None:
        super().__init__()
        self.observation_space = observation_space(8, BEAMS, N, F)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        g = self.goal - self.pos
        robot = np.array([g[0], g[1], np.linalg.norm(g), g[0], g[1], 0.0, 0.0, self.t / 20], np.float32)
        nodes = np.zeros((N, F), np.float32)
        nodes[:4, :2] = self.others
        nodes[0, 5] = nodes[1, 6] = nodes[2, 7] = nodes[3, 8] = 1.0
        adj = np.zeros((N, N), np.float32)
        adj[:4, :4] = 0.5
        np.fill_diagonal(adj, 0.0)
        mask = np.zeros(N, np.float32)
        mask[:4] = 1.0
        scan = self.np_random.uniform(0.2, 1.0, BEAMS).astype(np.float32)
        return {"robot": robot, "scan": scan, "nodes": nodes, "adjacency": adj, "mask": mask}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = np.zeros(2)
        self.goal = self.np_random.uniform(-1, 1, 2)
        self.others = self.np_random.uniform(-1, 1, (4, 2)).astype(np.float32)
        self.t = 0
        return self._obs(), {"complexity": COMPLEXITY}

    def step(self, action):
        self.pos = self.pos + 0.1 * np.clip(action, -1, 1)
        self.t += 1
        d = float(np.linalg.norm(self.goal - self.pos))
        ok = d < 0.1
        info = {"complexity": COMPLEXITY, "is_success": ok}
        return self._obs(), -d, ok, self.t >= 20, info


def _batch(b: int = 3) -> dict[str, torch.Tensor]:
    env = StubNavEnv()
    obs = [env.reset(seed=i)[0] for i in range(b)]
    return {k: torch.as_tensor(np.stack([o[k] for o in obs])) for k in obs[0]}


@pytest.mark.parametrize("graph,relation", [(g, True) for g in GRAPH_KINDS] + [("gat", False)])
def test_extractor_shapes(graph, relation):
    ex = OrrFeaturesExtractor(observation_space(), graph=graph, relation=relation)
    s = ex(_batch(3))
    assert s.shape == (3, ex.features_dim)
    assert ex.features_dim == 8 + 64 + 64 + (64 if relation else 0)
    assert (ex.graph is None) == (not relation)  # no-ORR: the branch is gone, not zeroed
    assert torch.isfinite(s).all()


def test_eq6_readout_hand_computed():
    # 3 real nodes and 1 padding node whose junk features and edges must not count.
    h = torch.tensor([[[1.0, 2.0], [-1.0, 0.5], [3.0, -2.0], [9.0, 9.0]]])
    a = torch.tensor([[[0.0, 0.5, 0.0, 1.0], [1.0, 0.0, 0.5, 1.0],
                       [0.0, 0.0, 0.0, 1.0], [1.0, 1.0, 1.0, 1.0]]])
    mask = torch.tensor([[1.0, 1.0, 1.0, 0.0]])
    w = torch.eye(2)
    b = torch.tensor([0.0, -1.0])
    # ReLU(W h_i + b): [1, 1], [0, 0], [3, 0]; row sums Σ_j A_ij over real j: 0.5, 1.5, 0.
    expected = (0.5 * torch.tensor([1.0, 1.0]) + 1.5 * torch.tensor([0.0, 0.0]) + 0.0) / 3
    out = eq6_readout(h, a, mask, w, b)
    torch.testing.assert_close(out, expected.unsqueeze(0))


def test_gat_attention_reproduces_layer():
    enc = GraphEncoder(F, "gat")
    obs = _batch(2)
    att = enc.attention(obs["nodes"], obs["adjacency"], obs["mask"])
    assert att[0].shape == (2, N, N, 4)
    torch.testing.assert_close(att[0].sum(dim=2), torch.ones(2, N, 4))
    conv = enc.convs[0]
    xh = conv.lin(obs["nodes"]).view(2, N, 4, -1)
    manual = torch.einsum("bijh,bjhc->bihc", att[0], xh).reshape(2, N, -1) + conv.bias
    manual = manual * obs["mask"].unsqueeze(-1)
    a = obs["adjacency"] * obs["mask"].unsqueeze(-1) * obs["mask"].unsqueeze(-2)
    torch.testing.assert_close(manual, conv(obs["nodes"], a, obs["mask"]), atol=1e-5, rtol=1e-5)
    with pytest.raises(ValueError, match="no attention"):
        GraphEncoder(F, "gcn").attention(obs["nodes"], obs["adjacency"], obs["mask"])
    assert gat_attention(conv, obs["nodes"][0], a[0]).shape == (1, N, N, 4)


@pytest.mark.parametrize("kind", GRAPH_KINDS)
def test_trimmed_padding_gives_the_padded_output(kind):
    torch.manual_seed(0)
    enc = GraphEncoder(F, kind)
    obs = _batch(3)  # 4 real nodes of 32
    nodes, adj, mask = obs["nodes"].clone(), obs["adjacency"].clone(), obs["mask"].clone()
    mask[1, 6] = 1.0  # one graph with a real node at slot 6 keeps slots 0..6 for all
    nodes[1, 6] = 0.3
    n, a, m = trim_padding(nodes, adj, mask)
    assert n.shape == (3, 7, F) and a.shape == (3, 7, 7) and m.shape == (3, 7)
    with torch.no_grad():
        trimmed = enc(nodes, adj, mask)
        h = enc.node_embeddings(nodes, adj, mask)  # every slot: node_embeddings does not trim
        padded_out = eq6_readout(h, adj, mask, enc.readout.weight, enc.readout.bias)
    torch.testing.assert_close(trimmed, padded_out, atol=1e-6, rtol=1e-6)
    empty = torch.zeros(2, N)
    assert trim_padding(nodes[:2], adj[:2], empty)[2].shape == (2, 1)
    assert trim_padding(nodes, adj, torch.ones(3, N))[0] is nodes  # nothing to trim: no copy


def test_extractor_in_sb3_ppo_state_dependent_std():
    env = StubNavEnv()
    model = PPO(OrrActorCriticPolicy, env, n_steps=32, batch_size=16, n_epochs=1, seed=0, device="cpu",
                policy_kwargs=dict(features_extractor_class=OrrFeaturesExtractor,
                                   features_extractor_kwargs=dict(graph="gcn"),
                                   net_arch=dict(pi=[], vf=[32])))
    model.learn(64)
    obs = _batch(2)
    dist = model.policy.get_distribution(obs)
    std = dist.distribution.stddev
    assert std.shape == (2, 2)
    assert not torch.allclose(std[0], std[1])  # σ_a(S) depends on the state (eq 9)
    model.policy.set_std_floor(0.5)
    assert (model.policy.get_distribution(obs).distribution.stddev >= 0.5).all()
    action, _ = model.predict(env.reset(seed=3)[0], deterministic=True)
    assert action.shape == (2,)


class _Snapshot(BaseCallback):
    def _on_training_start(self) -> None:
        self.initial = {k: v.clone() for k, v in self.model.policy.state_dict().items()}

    def _on_step(self) -> bool:
        return True


class _FloorAtStart(BaseCallback):
    """The policy's σ floor when the first rollout of a (resumed) run starts."""

    def __init__(self) -> None:
        super().__init__()
        self.at_start = None

    def _on_rollout_start(self) -> None:
        if self.at_start is None:
            self.at_start = float(self.model.policy.std_floor)

    def _on_step(self) -> bool:
        return True


def test_tiny_training_changes_weights_and_round_trips(tmp_path):
    snap = _Snapshot()
    res = train(StubNavEnv, "orr", steps=256, seed=0, out_dir=tmp_path, n_envs=1, n_steps=128, batch_size=64,
                n_epochs=2, checkpoint_every=128, progress=False, callbacks=[snap])
    payload = torch.load(res.policy_path, map_location="cpu", weights_only=True)
    trained = payload["state_dict"]
    changed = [k for k, v in snap.initial.items() if not torch.equal(v, trained[k])]
    assert any(k.startswith("features_extractor.graph") for k in changed)
    assert any(k.startswith("log_std_net") for k in changed)
    zip_sd = PPO.load(res.model_path, device="cpu").policy.state_dict()
    policy, config = load_policy(res.policy_path)
    for k, v in trained.items():
        assert torch.equal(v, zip_sd[k]) and torch.equal(v, policy.state_dict()[k]), k
    assert config["features_kwargs"] == {"graph": "gat", "relation": True}

    meta = json.loads(res.metadata_path.read_text())
    for key in ("scenario", "steps", "seed", "wall_time_s", "git_commit", "command"):
        assert key in meta
    assert meta["steps"] == 256
    # Eq 10 with C = 0.3 on every step.
    _, c, eta, eps = meta["adaptive_history"][-1]
    assert c == pytest.approx(COMPLEXITY)
    assert eta == pytest.approx(ETA0 * math.exp(-K_ETA * COMPLEXITY))
    assert eps == pytest.approx(EPS0 * math.exp(K_EPS * COMPLEXITY))
    ckpt = latest_checkpoint(tmp_path / "checkpoints")
    assert ckpt.name == "ppo_256_steps.pt"
    saved = torch.load(ckpt, map_location="cpu", weights_only=True)  # tensors and plain values only
    assert saved["num_timesteps"] == 256 and saved["config"]["features_kwargs"]["graph"] == "gat"
    # Eq 10's state goes with it: the resumed run starts from this (η, ε), not from (η0, ε0).
    lr_saved, eps_saved = saved["adaptive"]
    assert eps_saved == pytest.approx(EPS0 * math.exp(K_EPS * COMPLEXITY))
    assert lr_saved == pytest.approx(ETA0 * math.exp(-K_ETA * COMPLEXITY))
    floor = _FloorAtStart()
    for k, v in trained.items():
        assert torch.equal(v, saved["policy"][k]), k

    # Resume from the latest checkpoint and continue to 384 steps, never through a loader
    # that unpickles.
    import stable_baselines3

    def refuse(*a, **k):
        raise AssertionError("resume must not call an unpickling loader")

    loads = []
    real_load = torch.load

    def watched(*a, **k):
        loads.append(k.get("weights_only"))
        return real_load(*a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(stable_baselines3.PPO, "load", refuse)
        mp.setattr(torch, "load", watched)
        res2 = train(StubNavEnv, "orr", steps=384, seed=0, out_dir=tmp_path, n_envs=1, n_steps=128,
                     batch_size=64, n_epochs=2, checkpoint_every=128, progress=False, callbacks=[floor])
    assert loads and all(w is True for w in loads)
    assert floor.at_start == pytest.approx(eps_saved)
    with pytest.raises(OrrError, match="other n_epochs") as err:  # a resume continues the same run
        train(StubNavEnv, "orr", steps=512, seed=0, out_dir=tmp_path, n_envs=1, n_steps=128, batch_size=64,
              n_epochs=1, checkpoint_every=128, progress=False)
    assert "\n" not in str(err.value)
    assert res2.summary["resumed_from"].endswith("ppo_256_steps.pt")
    assert res2.summary["steps"] == 384
    # Training wall time adds up over the resumed runs (what a shipped policy's metadata reports).
    first = torch.load(tmp_path / "checkpoints" / "ppo_256_steps.pt", weights_only=True)["wall_time_s"]
    assert first > 0
    assert res2.summary["wall_time_total_s"] == pytest.approx(first + res2.summary["wall_time_s"], abs=0.02)


class SeedRecordingEnv(StubNavEnv):
    """StubNavEnv noting every seed its resets are given."""

    seeds: list = []

    def reset(self, *, seed=None, options=None):
        SeedRecordingEnv.seeds.append(seed)
        return super().reset(seed=seed, options=options)


def test_a_resumed_run_meets_new_episodes(tmp_path):
    from orr_drake.learning.checkpoints import RESUME_SEED_OFFSET

    kw = dict(seed=5, out_dir=tmp_path, n_envs=1, n_steps=64, batch_size=32, n_epochs=1, checkpoint_every=64,
              progress=False)
    SeedRecordingEnv.seeds = []
    train(SeedRecordingEnv, "orr", steps=64, **kw)
    assert [s for s in SeedRecordingEnv.seeds if s is not None] == [5]
    SeedRecordingEnv.seeds = []
    train(SeedRecordingEnv, "orr", steps=128, **kw)
    # Not the first part's seed again (SB3 reseeds the envs with the run's seed when it
    # builds the model): the resume seed.
    assert [s for s in SeedRecordingEnv.seeds if s is not None] == [5 + RESUME_SEED_OFFSET + 64]


def test_same_seed_trains_bit_identical_weights(tmp_path):
    # On one machine a run is reproducible to the bit (rollouts, minibatch order, Adam);
    # across CPUs the float kernels may differ (docs/results/long_runs/README.md).
    kw = dict(seed=7, n_envs=1, n_steps=64, batch_size=32, n_epochs=2, checkpoint_every=64, progress=False)
    runs = [train(StubNavEnv, "orr", steps=128, out_dir=tmp_path / name, **kw) for name in ("a", "b")]
    a, b = (torch.load(r.policy_path, weights_only=True)["state_dict"] for r in runs)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    other = train(StubNavEnv, "orr", steps=128, out_dir=tmp_path / "c", **{**kw, "seed": 8})
    c = torch.load(other.policy_path, weights_only=True)["state_dict"]
    assert not all(torch.equal(a[k], c[k]) for k in a)


def test_resume_refuses_a_checkpoint_of_another_network(tmp_path):
    train(StubNavEnv, "orr", steps=128, seed=0, out_dir=tmp_path, n_envs=1, n_steps=64, batch_size=32,
          n_epochs=1, checkpoint_every=64, progress=False)
    with pytest.raises(OrrError, match="field 'config'") as err:
        train(StubNavEnv, "orr", steps=256, seed=0, out_dir=tmp_path, n_envs=1, n_steps=64, batch_size=32,
              n_epochs=1, checkpoint_every=64, progress=False, graph="gcn")
    assert "\n" not in str(err.value) and "ppo_128_steps.pt" in str(err.value)


def test_pickled_sb3_checkpoints_are_never_resumed(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "ppo_999_steps.zip").write_bytes(b"PK not ours")
    with pytest.warns(UserWarning, match="never loaded"):
        assert latest_checkpoint(tmp_path / "checkpoints") is None


@pytest.mark.parametrize("method", ["no_orr", "ppo"])
def test_baselines_train(tmp_path, method):
    res = train(StubNavEnv, method, steps=64, seed=1, out_dir=tmp_path, n_envs=1, n_steps=64, batch_size=32,
                n_epochs=1, progress=False)
    policy, config = load_policy(res.policy_path)
    assert config["policy"] == ("mlp" if method == "ppo" else "orr")
    if method == "no_orr":
        assert policy.features_extractor.graph is None


def test_mismatched_checkpoint_one_line_error(tmp_path):
    res = train(StubNavEnv, "orr", steps=64, seed=0, out_dir=tmp_path, n_envs=1, n_steps=64, batch_size=32,
                n_epochs=1, progress=False)
    payload = torch.load(res.policy_path, map_location="cpu", weights_only=True)
    payload["config"]["features_kwargs"]["graph"] = "gcn"  # the weights are GAT's
    bad = tmp_path / "bad.pt"
    torch.save(payload, bad)
    with pytest.raises(OrrError) as err:
        load_policy(bad)
    msg = str(err.value)
    assert "\n" not in msg and str(bad) in msg and "does not fit" in msg
    (tmp_path / "junk.pt").write_text("not a checkpoint")
    with pytest.raises(OrrError, match="cannot read"):
        load_policy(tmp_path / "junk.pt")

    from orr_drake.policy.system import PolicySystem

    with pytest.raises(OrrError, match="bad.pt"):
        PolicySystem(bad)


def test_policy_system_outputs_scaled_mean(tmp_path):
    from pydrake.common.value import AbstractValue

    from orr_drake.policy.system import PolicySystem

    res = train(StubNavEnv, "orr", steps=64, seed=0, out_dir=tmp_path, n_envs=1, n_steps=64, batch_size=32,
                n_epochs=1, progress=False)
    sys_ = PolicySystem(res.policy_path, v_min=-0.3, v_max=1.0, w_max=1.5)
    ctx = sys_.CreateDefaultContext()
    obs = StubNavEnv().reset(seed=5)[0]
    sys_.GetInputPort("robot").FixValue(ctx, obs["robot"].astype(float))
    sys_.GetInputPort("scan").FixValue(ctx, obs["scan"].astype(float))
    g = {k: obs[k] for k in ("nodes", "adjacency", "mask")}
    sys_.GetInputPort("graph_obs").FixValue(ctx, AbstractValue.Make(g))
    cmd = sys_.GetOutputPort("policy_command").Eval(ctx)
    model = PPO.load(res.model_path, device="cpu")
    a, _ = model.predict(obs, deterministic=True)
    a = np.clip(a, -1, 1)
    np.testing.assert_allclose(cmd, [np.clip(a[0] * 1.0, -0.3, 1.0), a[1] * 1.5], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("method", ["orr", "ppo"])
def test_policy_system_trace_matches_eager_network(tmp_path, method):
    from orr_drake.policy.system import PolicySystem

    res = train(StubNavEnv, method, steps=64, seed=0, out_dir=tmp_path, n_envs=1, n_steps=64, batch_size=32,
                n_epochs=1, progress=False)
    traced = PolicySystem(res.policy_path, trace=True)
    eager = PolicySystem(res.policy_path, trace=False)
    env = StubNavEnv()
    for s in range(5):
        obs = env.reset(seed=s)[0]
        a, b = traced.action(obs), eager.action(obs)
        np.testing.assert_allclose(a, b, atol=1e-6)
        np.testing.assert_array_equal(a, traced.action(obs))  # the same input, the same action
    assert isinstance(traced._network[2], torch.jit.ScriptModule)


def test_policy_systems_of_one_file_share_its_traced_network(tmp_path):
    # One load and one trace per checkpoint and process (an evaluation builds a diagram per
    # episode): a reused network gives a freshly traced one's bits, and other bytes are
    # another network, even at the same path.
    import shutil

    from orr_drake.policy import system as policy_system

    res = train(StubNavEnv, "orr", steps=64, seed=0, out_dir=tmp_path / "a", n_envs=1, n_steps=64,
                batch_size=32, n_epochs=1, progress=False)
    env = StubNavEnv()
    seq = [env.reset(seed=s)[0] for s in range(6)]
    policy_system._NETWORKS.clear()
    fresh = [a.tobytes() for a in map(policy_system.PolicySystem(res.policy_path).action, seq)]
    policy_system._NETWORKS.clear()
    first = policy_system.PolicySystem(res.policy_path)
    for o in reversed(seq):  # traced on another input, and used a while
        first.action(o)
    again = policy_system.PolicySystem(res.policy_path)
    assert again._network is first._network and again._network[2] is not None
    assert [a.tobytes() for a in map(again.action, seq)] == fresh
    other = train(StubNavEnv, "orr", steps=64, seed=1, out_dir=tmp_path / "b", n_envs=1, n_steps=64,
                  batch_size=32, n_epochs=1, progress=False)
    copied = tmp_path / "copy.pt"
    shutil.copyfile(other.policy_path, copied)
    b = policy_system.PolicySystem(copied)
    shutil.copyfile(res.policy_path, copied)  # new bytes at the same path
    c = policy_system.PolicySystem(copied)
    assert b._network is not first._network and c._network is first._network
    assert len(policy_system._NETWORKS) <= policy_system._NETWORKS_MAX


def test_train_cli_rejects_bad_lambda_r_and_init_policy(tmp_path, capsys):
    from orr_drake.learning.train import main

    bad = [
        (["--method", "no_orr", "--lambda-r", "0.1"], "only 'orr' has"),
        (["--method", "orr", "--lambda-r", "-0.1"], "--lambda-r must be"),
        (["--method", "orr", "--lambda-r", "nan"], "--lambda-r must be"),
        (["--init-policy", str(tmp_path / "missing.pt")], "no policy checkpoint"),
        (["--init-policy", str(tmp_path / "missing.pt"), "--dagger-rounds", "2"], "pass one"),
        (["--lr0", "0"], "--lr0 must be a finite number > 0"),
        (["--eps0", "-0.1"], "--eps0 must be a finite number >= 0"),
        (["--target-kl", "inf"], "--target-kl must be"),
        (["--imitation-floor", "0.1"], "--imitation-floor needs --imitation-coef"),
        (["--imitation-coef", "1", "--imitation-floor", "2"], "--imitation-floor must be"),
        (["--imitation-coef", "1", "--imitation-floor", "nan"], "--imitation-floor must be"),
        (["--n-epochs", "0"], "--n-epochs must be >= 1"),
        (["--clearance-weight", "-1"], "--clearance-weight must be"),
        (["--clearance-weight", "0.1", "--clearance-margin", "0"], "--clearance-margin must be"),
        (["--clearance-margin", "0.2"], "--clearance-margin needs --clearance-weight"),
        (["--clearance-shaping", "potential"], "--clearance-shaping needs --clearance-weight"),
        (["--batch-size", "100"], "must divide --n-steps x --n-envs"),
        (["--scan-near-scale", "-1"], "--scan-near-scale must be"),
    ]
    for argv, message in bad:
        with pytest.raises(SystemExit) as exc:
            main([*argv, "--out", str(tmp_path / "out"), "--steps", "0"])
        assert exc.value.code == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def _value_and_actor_grads(critic: str) -> tuple[float, float, list[str]]:
    """Encoder gradient norms of the value and of the actor's mean, from the same weights."""
    env = StubNavEnv()
    torch.manual_seed(0)
    policy = OrrActorCriticPolicy(env.observation_space, env.action_space, lambda _: 1e-3,
                                  features_extractor_class=OrrFeaturesExtractor,
                                  net_arch=dict(pi=[], vf=[16]), critic=critic)
    obs = _batch(4)
    norms = []
    for which in ("value", "actor"):
        policy.zero_grad()
        _, values, _ = policy(obs)
        mean = policy.get_distribution(obs).distribution.mean
        (values.sum() if which == "value" else mean.sum()).backward()
        norms.append(sum(float((p.grad ** 2).sum()) for p in policy.features_extractor.parameters()
                         if p.grad is not None))
    return norms[0], norms[1], sorted(policy.state_dict())


def test_detached_critic_keeps_the_value_loss_off_the_encoder():
    shared_v, shared_a, shared_keys = _value_and_actor_grads("shared")
    det_v, det_a, det_keys = _value_and_actor_grads("detached")
    assert shared_v > 0 and det_v == 0.0
    assert det_a == pytest.approx(shared_a) and det_a > 0  # the actor's path is unchanged
    assert det_keys == shared_keys  # same parameters, so any policy.pt loads into either
    with pytest.raises(ValueError, match="critic must be one of"):
        _value_and_actor_grads("frozen")


@pytest.mark.parametrize("warmup,actor_moves", [(256, False), (128, True)])
def test_critic_warmup_trains_only_the_critic(tmp_path, warmup, actor_moves):
    snap = _Snapshot()
    res = train(StubNavEnv, "orr", steps=256, seed=0, out_dir=tmp_path, n_envs=1, n_steps=128, batch_size=64,
                n_epochs=2, checkpoint_every=128, progress=False, callbacks=[snap], critic="detached",
                critic_warmup=warmup)
    trained = torch.load(res.policy_path, map_location="cpu", weights_only=True)["state_dict"]
    changed = {k for k, v in snap.initial.items() if not torch.equal(v, trained[k])}
    critic = {k for k in trained if k.startswith(("value_net", "mlp_extractor.value_net"))}
    assert critic and critic <= changed
    assert bool(changed - critic - {"std_floor"}) is actor_moves  # the floor is eq 10's, a buffer
    meta = json.loads(res.metadata_path.read_text())
    assert meta["critic"] == "detached" and meta["critic_warmup"] == warmup


def test_critic_learning_rate_scale_follows_eq10(tmp_path):
    """The critic's group learns at critic_lr_scale × η(t); the rest at η(t) (eq 10)."""
    seen = []

    class _Rates(BaseCallback):
        def _on_rollout_start(self) -> None:
            seen.append([g["lr"] for g in self.model.policy.optimizer.param_groups])

        def _on_step(self) -> bool:
            return True

    train(StubNavEnv, "orr", steps=256, seed=0, out_dir=tmp_path, n_envs=1, n_steps=128, batch_size=64,
          n_epochs=1, checkpoint_every=128, progress=False, callbacks=[_Rates()], critic_lr_scale=10.0)
    eta = ETA0 * math.exp(-K_ETA * COMPLEXITY)
    assert seen[-1] == [pytest.approx(eta), pytest.approx(10 * eta)]


def test_update_threads_switch_between_rollout_and_update():
    from orr_drake.learning.train import UpdateThreads

    before = torch.get_num_threads()
    cb = UpdateThreads(update=2, rollout=1)
    try:
        cb._on_rollout_end()
        assert torch.get_num_threads() == 2
        cb._on_rollout_start()
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)


class ExpertStubEnv(StubNavEnv):
    """StubNavEnv whose info carries an "expert action" for the observation it returns: the
    observation's own clock (robot[7] = t / 20), so labels can be checked against rows."""

    def reset(self, *, seed=None, options=None):
        obs, info = super().reset(seed=seed, options=options)
        return obs, {**info, "expert_action": np.array([obs["robot"][7], 0.5], np.float32)}

    def step(self, action):
        obs, r, term, trunc, info = super().step(action)
        return obs, r, term, trunc, {**info, "expert_action": np.array([obs["robot"][7], 0.5], np.float32)}


class _BufferCopy(BaseCallback):
    """A copy of the rollout buffer's clock column and of the labels at each rollout end."""

    def __init__(self, labels_of) -> None:
        super().__init__()
        self.labels_of = labels_of
        self.copies = []

    def _on_rollout_end(self) -> None:
        lab = self.labels_of(self.model)
        self.copies.append((self.model.rollout_buffer.observations["robot"][:, :, 7].copy(),
                            lab.labels[:, :, 0].copy(), lab.valid.copy()))

    def _on_step(self) -> bool:
        return True


def test_phase_timer_logs_each_rollout_and_the_update_after_it():
    from orr_drake.learning.train import PhaseTimer

    records: list[tuple[str, float]] = []

    class Recorder(PhaseTimer):
        logger = type("L", (), {"record": staticmethod(lambda k, v: records.append((k, v)))})()

    timer = Recorder()
    for _ in range(3):
        timer.on_rollout_start()
        timer.on_rollout_end()
    keys = [k for k, _ in records]
    assert keys.count("time/rollout_s") == 3 and keys.count("time/update_s") == 2  # none before the first
    assert all(v >= 0 for _, v in records)
    assert all(0 <= v <= 1 for k, v in records if k == "time/update_share")


def test_imitation_weight_decays_to_its_floor():
    from orr_drake.learning.train import ImitationRegularizer

    plain = ImitationRegularizer(1.0, 1000)
    assert [plain.coef(t) for t in (0, 500, 1000, 5000)] == [1.0, 0.5, 0.0, 0.0]
    assert "floor" not in plain.settings()  # the runs from before the floor resume unchanged
    held = ImitationRegularizer(1.0, 1000, floor=0.1)
    assert [held.coef(t) for t in (0, 500, 950, 5000)] == [1.0, 0.5, 0.1, 0.1]
    assert held.settings()["floor"] == 0.1


def test_expert_labels_line_up_with_the_rollout_rows_across_episode_ends(tmp_path):
    from orr_drake.learning.train import ImitationRegularizer

    copy = _BufferCopy(lambda m: m.expert_labels)
    train(ExpertStubEnv, "orr", steps=256, seed=0, out_dir=tmp_path, n_envs=2, n_steps=64, batch_size=64,
          n_epochs=1, checkpoint_every=128, progress=False, callbacks=[copy],
          imitation=ImitationRegularizer(1.0, 10_000))
    for clock, labels, valid in copy.copies:
        assert valid.all()
        np.testing.assert_array_equal(labels, clock)  # episodes of 20 steps: several boundaries


def test_imitation_phase_pulls_the_mean_to_the_expert(tmp_path):
    from orr_drake.learning.train import ImitationRegularizer

    def mse(policy_path):
        policy, _ = load_policy(policy_path)
        env = ExpertStubEnv()
        obs, info = env.reset(seed=11)
        batch = {k: torch.as_tensor(v[None]) for k, v in obs.items()}
        with torch.no_grad():
            mean = policy.get_distribution(batch).distribution.mean[0].numpy()
        return float(((mean - info["expert_action"]) ** 2).sum())

    kw = dict(steps=512, seed=0, n_envs=1, n_steps=128, batch_size=64, n_epochs=1, checkpoint_every=512,
              progress=False)
    plain = train(ExpertStubEnv, "orr", out_dir=tmp_path / "plain", **kw)
    reg = train(ExpertStubEnv, "orr", out_dir=tmp_path / "reg",
                imitation=ImitationRegularizer(5.0, 10_000, epochs=5),
                **kw)
    assert mse(reg.policy_path) < 0.5 * mse(plain.policy_path)
    # With a critic warm-up the imitation phase waits for the actor to be trainable (it
    # crashed on the frozen actor before) and then pulls it all the same.
    warm = train(ExpertStubEnv, "orr", out_dir=tmp_path / "warm", critic_warmup=128,
                 imitation=ImitationRegularizer(5.0, 10_000, epochs=5), **kw)
    assert mse(warm.policy_path) < 0.5 * mse(plain.policy_path)
    meta = json.loads(reg.metadata_path.read_text())
    assert "imitation" not in json.loads(plain.metadata_path.read_text()).get("settings", {})
    assert meta["steps"] == 512


def test_sigterm_stops_training_at_a_rollout_boundary_and_resumes(tmp_path):
    import os
    import signal

    from orr_drake.errors import Stopped

    class _Kill(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 150:  # inside the second rollout of 128 steps
                os.kill(os.getpid(), signal.SIGTERM)
            return True

    kw = dict(steps=512, seed=0, out_dir=tmp_path, n_envs=1, n_steps=128, batch_size=64, n_epochs=1,
              checkpoint_every=1000, progress=False)
    with pytest.raises(Stopped, match="stopped by SIGTERM at 256 steps") as err:
        train(StubNavEnv, "orr", callbacks=[_Kill()], **kw)
    assert err.value.exit_status == 143
    assert latest_checkpoint(tmp_path / "checkpoints").name == "ppo_256_steps.pt"  # the boundary
    meta = json.loads((tmp_path / "metadata.json").read_text())
    assert meta["stopped_by"] == "SIGTERM" and meta["steps"] == 256
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL
    monitor = tmp_path / "monitor" / "0.monitor.csv"
    first_part = monitor.read_text().splitlines()
    res = train(StubNavEnv, "orr", **kw)
    assert res.summary["resumed_from"].endswith("ppo_256_steps.pt") and res.summary["steps"] == 512
    # The resumed part appends its episodes to the monitor log instead of replacing it.
    both = monitor.read_text().splitlines()
    assert both[:len(first_part)] == first_part and len(both) > len(first_part)


REPO = pathlib.Path(__file__).resolve().parents[1]
SHIPPED = sorted(str(p.relative_to(REPO)) for p in (REPO / "models").rglob("policy.pt"))


@pytest.mark.parametrize("path", SHIPPED)
def test_every_shipped_policy_loads_weights_only_and_acts(path):
    """Every policy under models/ (the shipped ones and the long runs' finals) loads through
    the weights-only loaders and gives a finite action."""
    from orr_drake.policy.checkpoint import load_policy
    from orr_drake.policy.dqn import load_dqn_policy

    full = REPO / path
    if "dqn_slam" in path:
        net, config = load_dqn_policy(full)
        assert isinstance(config, dict) and sum(p.numel() for p in net.parameters()) > 0
        return
    policy, config = load_policy(full)
    obs = {k: torch.zeros((1, *space.shape)) for k, space in policy.observation_space.spaces.items()}
    with torch.no_grad():
        action = policy._predict(obs, deterministic=True)
    assert torch.isfinite(action).all() and action.shape[-1] == 2


@pytest.mark.parametrize("kind", ["gat", "gat_mean", "gcn", "sage"])
def test_dense_layers_are_torch_geometrics_bit_for_bit(kind):
    """``policy.dense_layers`` repeats torch-geometric 2.8.1's dense layers (which the
    shipped checkpoints were trained with): the same parameter names, the same draws from
    the same seed, the same outputs and gradients, bit for bit."""
    import torch_geometric.nn as pyg

    from orr_drake.policy import dense_layers as ours

    theirs_cls, ours_cls, kw = {
        "gat": (pyg.DenseGATConv, ours.DenseGATConv, dict(heads=4, concat=True)),
        "gat_mean": (pyg.DenseGATConv, ours.DenseGATConv, dict(heads=4, concat=False)),
        "gcn": (pyg.DenseGCNConv, ours.DenseGCNConv, {}),
        "sage": (pyg.DenseSAGEConv, ours.DenseSAGEConv, {}),
    }[kind]
    torch.manual_seed(3)
    theirs = theirs_cls(F, 16, **kw)
    torch.manual_seed(3)
    mine = ours_cls(F, 16, **kw)
    a, b = theirs.state_dict(), mine.state_dict()
    assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(5, 7, F, generator=gen, requires_grad=True)
    adj = (torch.rand(5, 7, 7, generator=gen) > 0.5).float()
    mask = (torch.rand(5, 7, generator=gen) > 0.2).float()
    ya, yb = theirs(x, adj, mask), mine(x, adj, mask)
    assert torch.equal(ya, yb)
    ga = torch.autograd.grad(ya.square().sum(), [*theirs.parameters(), x])
    gb = torch.autograd.grad(yb.square().sum(), [*mine.parameters(), x])
    assert all(torch.equal(p, q) for p, q in zip(ga, gb, strict=True))


def test_loading_and_running_a_policy_never_imports_torch_geometric():
    # torch-geometric's package import pulls in torch._dynamo (~1.2 s of start-up).
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from orr_drake.policy.checkpoint import load_policy\n"
        "import torch\n"
        f"policy, _ = load_policy({str(REPO / 'models' / 'orr_indoor_dynamic' / 'policy.pt')!r})\n"
        "print(','.join(m for m in ('torch_geometric', 'torch._dynamo') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"loading a policy imported {out.stdout.strip()}"


@pytest.mark.parametrize("path", [p for p in SHIPPED if "dqn_slam" not in p][:3])
def test_loading_without_initialisation_is_the_same_network(path):
    # PolicySystem skips SB3's orthogonal initialisation (every weight is loaded after it):
    # the same parameters and buffers, bit for bit, and the same actions.
    from orr_drake.policy.checkpoint import load_policy

    full = REPO / path
    reference, fast = load_policy(full)[0], load_policy(full, init_weights=False)[0]
    a, b = reference.state_dict(), fast.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    obs = {k: torch.rand((4, *space.shape), generator=torch.Generator().manual_seed(3))
           for k, space in reference.observation_space.spaces.items()}
    with torch.no_grad():
        want, got = reference._predict(obs, deterministic=True), fast._predict(obs, deterministic=True)
    assert torch.equal(want, got)


def test_ppo_critic_learning_rate_scale_applies_to_the_stock_network(tmp_path):
    """"ppo" (SB3's stock MLP) honours critic_lr_scale as "orr" does, and its policy.pt still
    loads as the stock network; with scale 1 it is SB3's MultiInputPolicy unchanged."""
    from stable_baselines3.common.policies import MultiInputActorCriticPolicy

    from orr_drake.policy.networks import StockActorCriticPolicy

    seen = []

    class _Rates(BaseCallback):
        def _on_rollout_start(self) -> None:
            policy = self.model.policy
            seen.append((type(policy), [g["lr"] for g in policy.optimizer.param_groups]))

        def _on_step(self) -> bool:
            return True

    res = train(StubNavEnv, "ppo", steps=256, seed=0, out_dir=tmp_path / "scaled", n_envs=1, n_steps=128,
                batch_size=64, n_epochs=1, checkpoint_every=128, progress=False, callbacks=[_Rates()],
                critic_lr_scale=10.0)
    cls, rates = seen[-1]
    assert cls is StockActorCriticPolicy and len(rates) == 2 and rates[1] == pytest.approx(10 * rates[0])
    payload = torch.load(res.policy_path, map_location="cpu", weights_only=True)
    assert payload["config"]["policy"] == "mlp"
    loaded, _ = load_policy(res.policy_path)  # the stock network, weights_only=True
    assert type(loaded) is MultiInputActorCriticPolicy
    seen.clear()
    train(StubNavEnv, "ppo", steps=128, seed=0, out_dir=tmp_path / "plain", n_envs=1, n_steps=128,
          batch_size=64, n_epochs=1, checkpoint_every=128, progress=False, callbacks=[_Rates()])
    cls, rates = seen[-1]
    assert cls is MultiInputActorCriticPolicy and len(rates) == 1
    with pytest.raises(ValueError, match="critic_lr_scale must be a finite number > 0"):
        StockActorCriticPolicy(StubNavEnv().observation_space, StubNavEnv().action_space,
                               lambda _: 1e-3, critic_lr_scale=0.0)


def test_lr_anneal_factor_falls_linearly_to_zero():
    from orr_drake.learning.train import lr_anneal_factor

    assert lr_anneal_factor(0, 1000) == 1.0
    assert lr_anneal_factor(250, 1000) == pytest.approx(0.75)
    assert lr_anneal_factor(1000, 1000) == 0.0
    assert lr_anneal_factor(1024, 1000) == 0.0  # a last rollout past --steps: never negative


def test_lr_anneal_scales_eq10_eta_and_is_part_of_the_run(tmp_path):
    from orr_drake.learning.train import lr_anneal_factor

    res = train(StubNavEnv, "orr", steps=256, seed=0, out_dir=tmp_path, n_envs=1, n_steps=128, batch_size=64,
                n_epochs=1, checkpoint_every=128, progress=False, lr_anneal_steps=512)
    meta = json.loads(res.metadata_path.read_text())
    assert meta["lr_anneal_steps"] == 512
    eq10 = ETA0 * math.exp(-K_ETA * COMPLEXITY)
    assert [h[0] for h in meta["adaptive_history"]] == [128, 256]
    for steps, _, eta, _ in meta["adaptive_history"]:
        assert eta == pytest.approx(eq10 * lr_anneal_factor(steps, 512))  # 0.75, then 0.5 of eq 10's
    saved = torch.load(latest_checkpoint(tmp_path / "checkpoints"), map_location="cpu", weights_only=True)
    assert saved["settings"]["lr_anneal_steps"] == 512
    with pytest.raises(OrrError, match="lr_anneal_steps"):  # a resume continues the same schedule
        train(StubNavEnv, "orr", steps=384, seed=0, out_dir=tmp_path, n_envs=1, n_steps=128, batch_size=64,
              n_epochs=1, checkpoint_every=128, progress=False)
    with pytest.raises(ValueError, match="lr_anneal_steps"):
        train(StubNavEnv, "orr", steps=256, seed=0, out_dir=tmp_path / "neg", n_envs=1, n_steps=128,
              batch_size=64, n_epochs=1, progress=False, lr_anneal_steps=-1)
    assert not (tmp_path / "neg").exists()  # refused before any work
