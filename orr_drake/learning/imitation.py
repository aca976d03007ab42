"""Imitation warm start of the navigation policy: DAgger from the ``classical`` planner.

Why this exists. PPO from random weights, as the paper trains, learned nothing in our
budget: at ~35 env steps/s on two CPU cores, 22k steps gave 0% success, and eq 8's static
term as written (Σ_i R_ri / Σ_j R_rj over the robot's own edges) is identically 1, so the
per-step reward is a flat -λ_r·0.4·… that makes crashing early the best return. So the
policy starts from the planner instead (DAgger, Ross et al. 2011): roll out a mixture of
expert and learner, label every visited observation with what the expert (the
``classical`` method, run on the same estimates inside the env, ``OrrNavEnv(expert=True)``)
would command, aggregate, refit. PPO with the paper's reward and eq 10 may then fine-tune
from those weights (``train(..., init_policy=...)``).

The network is the same as PPO's (``OrrActorCriticPolicy``): the actor mean μ_a is fitted
to the expert's normalised action (MSE), σ_a by the Gaussian likelihood of that action
(with the mean detached, so σ only says how well the mean fits), and the critic V(S) to
the discounted return of the env's reward along the collected episodes (eq 7 + λ_r eq 8
for ``orr``), on detached features, so that a PPO fine-tune starts with a critic that is
not random without the critic's large targets steering the shared encoder.

Episode seeds (``imitation_seeds``): ``seed + 1000·j + 500``, disjoint from PPO's env
sequences (``seed + i + 1000·j``, i < 500) and, for ``seed ≥ 100000``, from every evaluation
seed below 100000.
"""

from __future__ import annotations

import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from orr_drake.errors import OrrError
from orr_drake.fileio import atomic_torch_save
from orr_drake.learning.env import SEED_STRIDE, OrrNavEnv
from orr_drake.policy.checkpoint import POLICY_FORMAT, load_policy
from orr_drake.policy.networks import build_policy
from orr_drake.policy.observation import OBS_KEYS
from orr_drake.seeding import STREAM_DAGGER, episode_rng

#: Offset of imitation episode seeds inside each block of SEED_STRIDE (see the module docstring).
SEED_OFFSET = 500


@dataclass(frozen=True)
class DaggerConfig:
    """DAgger's schedule and the supervised fit.

    Attributes:
        iterations: rounds of collect-then-fit.
        episodes: episodes collected per round.
        beta0, beta_decay: round k executes the expert's action with probability
            ``beta0 · beta_decay**k`` per step (round 0 with beta0 = 1: pure demonstrations).
        grad_steps: Adam steps per round over the aggregated data (batches drawn with
            replacement, so a round's cost does not grow with the data).
        batch_size, lr: the fit's minibatch and Adam's learning rate.
        value_weight, std_weight: weights of the critic and σ terms of the loss.
        gamma: discount of the critic's return targets.
        max_episode_steps: cap per collected episode (None: the scenario's time limit).
    """

    iterations: int = 5
    episodes: int = 16
    beta0: float = 1.0
    beta_decay: float = 0.5
    grad_steps: int = 300
    batch_size: int = 256
    lr: float = 1e-3
    value_weight: float = 0.5
    std_weight: float = 0.05
    gamma: float = 0.99
    max_episode_steps: int | None = None


def imitation_seeds(seed: int, start: int, count: int) -> list[int]:
    """Episode seeds ``start .. start + count - 1`` of the imitation sequence of ``seed``."""
    return [int(seed) + SEED_STRIDE * j + SEED_OFFSET for j in range(start, start + count)]


def _policy_from(config: dict[str, Any], state: dict[str, Any] | None):
    policy = build_policy(config)
    if state is not None:
        policy.load_state_dict(state, strict=True)
    policy.set_training_mode(False)
    return policy


def collect_episodes(env_kwargs: dict[str, Any], seeds: list[int], beta: float,
                     policy_file: str | None, rng_seed: int,
                     max_episode_steps: int | None = None) -> dict[str, Any]:
    """Roll out ``seeds`` in ``OrrNavEnv(expert=True, **env_kwargs)``; return the visited
    observations with the expert's labels.

    Each step executes the expert's action with probability ``beta`` (drawn from
    ``episode_rng(rng_seed, STREAM_DAGGER, episode_seed)``), else the learner's deterministic
    action from ``policy_file`` (a ``policy.pt``; None: always the expert).

    Returns a dict of stacked arrays: the observation keys, ``expert_action (T, 2)``,
    ``reward (T,)``, ``episode (T,)`` (index into ``seeds``), ``done (T,)`` (last step of its
    episode), plus per-episode ``outcomes`` and ``lengths`` lists.
    """
    torch.set_num_threads(1)
    env = OrrNavEnv(expert=True, **env_kwargs)
    policy = load_policy(policy_file)[0] if policy_file and beta < 1.0 else None
    rows: dict[str, list] = {k: [] for k in (*OBS_KEYS, "expert_action", "reward", "episode", "done")}
    outcomes, lengths = [], []
    for e, s in enumerate(seeds):
        rng = episode_rng(rng_seed, STREAM_DAGGER, s)
        obs, info = env.reset(options={"episode_seed": s})
        steps = 0
        while True:
            label = info["expert_action"]
            for k in OBS_KEYS:
                rows[k].append(obs[k])
            rows["expert_action"].append(label)
            rows["episode"].append(e)
            if policy is None or rng.random() < beta:
                action = label
            else:
                with torch.no_grad():
                    t = {k: torch.as_tensor(v).unsqueeze(0) for k, v in obs.items()}
                    action = np.clip(policy.get_distribution(t).mode().squeeze(0).numpy(), -1.0, 1.0)
            obs, reward, term, trunc, info = env.step(action)
            steps += 1
            rows["reward"].append(float(reward))
            done = term or trunc or (max_episode_steps is not None and steps >= max_episode_steps)
            rows["done"].append(bool(done))
            if done:
                outcomes.append(info["outcome"])
                lengths.append(steps)
                break
    env.close()
    out: dict[str, Any] = {k: np.asarray(v, dtype=np.float32) for k, v in rows.items()
                           if k not in ("episode", "done")}
    out["episode"] = np.asarray(rows["episode"], dtype=np.int64)
    out["done"] = np.asarray(rows["done"], dtype=bool)
    out["outcomes"], out["lengths"] = outcomes, lengths
    return out


def discounted_returns(reward: np.ndarray, done: np.ndarray, gamma: float) -> np.ndarray:
    """Σ_k γ^k r_{t+k} up to the end of each episode (``done`` marks episode ends)."""
    ret = np.zeros(len(reward), dtype=np.float64)
    acc = 0.0
    for t in range(len(reward) - 1, -1, -1):
        if done[t]:
            acc = 0.0
        acc = float(reward[t]) + gamma * acc
        ret[t] = acc
    return ret.astype(np.float32)


def fit_policy(policy, data: dict[str, np.ndarray], returns: np.ndarray, cfg: DaggerConfig,
               optimizer: torch.optim.Optimizer, generator: torch.Generator) -> dict[str, float]:
    """``cfg.grad_steps`` Adam steps of the imitation loss on ``data``; mean losses back."""
    policy.set_training_mode(True)
    n = len(data["expert_action"])
    tensors = {k: torch.as_tensor(data[k]) for k in OBS_KEYS}
    target = torch.as_tensor(data["expert_action"])
    ret = torch.as_tensor(returns)
    sums = {"action_mse": 0.0, "value_mse": 0.0, "std_nll": 0.0}
    for _ in range(cfg.grad_steps):
        idx = torch.randint(0, n, (min(cfg.batch_size, n),), generator=generator)
        obs = {k: v[idx] for k, v in tensors.items()}
        features = policy.extract_features(obs, policy.pi_features_extractor)
        latent_pi = policy.mlp_extractor.forward_actor(features)
        # The critic learns on detached features: returns are O(10-100) and their gradient
        # would otherwise swamp the action loss in the shared encoder.
        latent_vf = policy.mlp_extractor.forward_critic(features.detach())
        mean = policy.action_net(latent_pi)
        # SB3's stock MLP policy (the "ppo" baseline) has a state-independent log σ.
        log_std = (policy.action_log_std(latent_pi) if hasattr(policy, "action_log_std")
                   else policy.log_std.expand_as(mean))
        value = policy.value_net(latent_vf).squeeze(-1)
        a = target[idx]
        action_mse = F.mse_loss(mean, a)
        z = (a - mean.detach()) / log_std.exp()
        std_nll = (0.5 * z.pow(2) + log_std).sum(-1).mean()
        value_mse = F.mse_loss(value, ret[idx])
        loss = action_mse + cfg.std_weight * std_nll + cfg.value_weight * value_mse
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        optimizer.step()
        sums["action_mse"] += float(action_mse.detach())
        sums["value_mse"] += float(value_mse.detach())
        sums["std_nll"] += float(std_nll.detach())
    policy.set_training_mode(False)
    return {k: v / max(cfg.grad_steps, 1) for k, v in sums.items()}


def save_policy_state(path: str | Path, config: dict[str, Any], policy) -> None:
    """Write a ``policy.pt`` (``policy.checkpoint.load_policy``'s format) atomically."""

    path = Path(path)
    payload = {"format": POLICY_FORMAT, "config": config,
               "state_dict": {k: v.detach().cpu().clone() for k, v in policy.state_dict().items()}}
    atomic_torch_save(payload, path)


def _concat(chunks: list[dict[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    offset = 0
    for c in chunks:
        c = dict(c)
        c["episode"] = c["episode"] + offset
        offset += len(c["lengths"])
        for k, v in c.items():
            out.setdefault(k, []).append(v)
    return {k: (sum(v, []) if k in ("outcomes", "lengths") else np.concatenate(v)) for k, v in out.items()}


def run_dagger(config: dict[str, Any], env_kwargs: dict[str, Any], out_dir: str | Path, seed: int,
               cfg: DaggerConfig = DaggerConfig(), workers: int = 2, torch_threads: int = 2,
               log: Any = print, init_policy: str | Path | None = None,
               keep_rounds: bool = False) -> dict[str, Any]:
    """DAgger rounds writing ``out_dir/policy.pt`` after each (so a stopped run keeps its
    last round). ``config`` is the policy config (``learning.train.policy_config_for``).

    ``init_policy``: a ``policy.pt`` of the same network to start from (fine-tuning, e.g.
    a policy trained on another scene); its own actions then drive round 0 too, mixed with
    the expert's with probability ``beta0`` (without it round 0 has no learner and is pure
    demonstration). ``keep_rounds``: also keep each round's policy as
    ``out_dir/rounds/round_<k>.pt``.

    Returns the per-round history (data size, success rate of the round's rollouts, losses,
    wall times; ``samples``, the env steps, and ``wall_s`` summed up to the round's end) and
    the totals.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    policy_path = out / "policy.pt"
    torch.manual_seed(seed)
    torch.set_num_threads(torch_threads)
    policy = _policy_from(config, None)
    if init_policy is not None:
        source, source_config = load_policy(init_policy)
        if source_config != config:
            raise OrrError(f"{init_policy}: field 'config': a network of another shape or method "
                           f"({source_config.get('method')!r}, sizes {source_config.get('sizes')}) than this "
                           f"DAgger run trains ({config.get('method')!r}, sizes {config.get('sizes')})")
        policy.load_state_dict(source.state_dict(), strict=True)
        save_policy_state(policy_path, config, policy)  # round 0's learner
    optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    generator = torch.Generator().manual_seed(seed)
    data: dict[str, Any] | None = None
    history = []
    t_start = time.perf_counter()
    ctx = get_context("forkserver")
    for k in range(cfg.iterations):
        beta = cfg.beta0 * cfg.beta_decay**k
        seeds = imitation_seeds(seed, k * cfg.episodes, cfg.episodes)
        chunks = [seeds[i::workers] for i in range(workers) if seeds[i::workers]]
        learner = str(policy_path) if k > 0 or init_policy is not None else None
        t0 = time.perf_counter()
        with ProcessPoolExecutor(len(chunks), mp_context=ctx) as pool:
            parts = list(pool.map(collect_episodes, [env_kwargs] * len(chunks), chunks,
                                  [beta] * len(chunks), [learner] * len(chunks), [seed] * len(chunks),
                                  [cfg.max_episode_steps] * len(chunks)))
        new = _concat(parts)
        t_collect = time.perf_counter() - t0
        data = new if data is None else _concat([data, new])
        returns = discounted_returns(data["reward"], data["done"], cfg.gamma)
        t0 = time.perf_counter()
        losses = fit_policy(policy, data, returns, cfg, optimizer, generator)
        t_fit = time.perf_counter() - t0
        save_policy_state(policy_path, config, policy)
        if keep_rounds:
            (out / "rounds").mkdir(exist_ok=True)
            save_policy_state(out / "rounds" / f"round_{k}.pt", config, policy)
        success = float(np.mean([o == "success" for o in new["outcomes"]]))
        row = {"round": k, "beta": beta, "episodes": len(new["outcomes"]),
               "samples": int(len(data["reward"])), "wall_s": round(time.perf_counter() - t_start, 1),
               "rollout_success": success,
               "rollout_collision": float(np.mean([o == "collision" for o in new["outcomes"]])),
               "collect_s": round(t_collect, 1), "fit_s": round(t_fit, 1),
               **{k2: round(v, 5) for k2, v in losses.items()}}
        history.append(row)
        log("dagger " + ", ".join(f"{a}={b}" for a, b in row.items()))
    total = time.perf_counter() - t_start
    samples = int(len(data["reward"])) if data else 0
    return {"history": history, "wall_time_s": round(total, 1), "samples": samples, "env_steps": samples,
            "config": asdict(cfg)}


__all__ = ["DaggerConfig", "collect_episodes", "discounted_returns", "fit_policy", "imitation_seeds",
           "run_dagger", "save_policy_state"]
