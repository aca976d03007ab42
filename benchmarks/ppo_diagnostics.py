"""Why PPO from the imitation warm start collapses: one rollout, then the gradients.

Collects one PPO rollout with the warm-start policy (as ``orr-nav train`` would: same
network, eq 10's σ floor), then, on that rollout:

1. the gradient norms of PPO's policy loss and of its value loss (× vf_coef) on the shared
   encoder, the actor head and the critic head, with the critic as shipped (its targets
   come from the rollout's returns under the chosen reward);
2. one PPO update (n_epochs over the rollout, Adam at the given lr) from the same start in
   each of several variants, and how far each moves the deterministic action on the
   rollout's own observations (mean |Δμ| in action units) and the approximate KL.

Usage::

    python benchmarks/ppo_diagnostics.py --init models/orr_indoor_dynamic/policy.pt \
        --scenario indoor_dynamic --relation-shaping potential --lr 1e-3

Deterministic for a given seed on one machine (the rollout's episodes come from ``--seed``).
"""

from __future__ import annotations

import argparse
import copy
import json

import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

from orr_drake.learning.env import OrrNavEnv
from orr_drake.learning.train import (
    METHOD_ENV_KWARGS,
    _load_init_policy,
    method_policy_kwargs,
)
from orr_drake.policy.networks import OrrActorCriticPolicy, OrrFeaturesExtractor


def _groups(policy) -> dict[str, list[torch.nn.Parameter]]:
    enc = list(policy.features_extractor.parameters())
    actor = [*policy.action_net.parameters(), *policy.log_std_net.parameters(),
             *policy.mlp_extractor.policy_net.parameters()]
    critic = [*policy.value_net.parameters(), *policy.mlp_extractor.value_net.parameters()]
    return {"encoder": enc, "actor_head": actor, "critic_head": critic}


def _norm(params) -> float:
    sq = [float((p.grad ** 2).sum()) for p in params if p.grad is not None]
    return float(np.sqrt(sum(sq)))


def _losses(policy, batch, clip: float, detach_critic: bool):
    obs = batch.observations
    features = policy.extract_features(obs, policy.pi_features_extractor)
    latent_pi = policy.mlp_extractor.forward_actor(features)
    vf_in = features.detach() if detach_critic else features
    values = policy.value_net(policy.mlp_extractor.forward_critic(vf_in)).flatten()
    dist = policy._get_action_dist_from_latent(latent_pi)
    log_prob = dist.log_prob(batch.actions)
    adv = batch.advantages
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    ratio = torch.exp(log_prob - batch.old_log_prob)
    pg = -torch.min(adv * ratio, adv * torch.clamp(ratio, 1 - clip, 1 + clip)).mean()
    vf = F.mse_loss(batch.returns, values)
    kl = float(((ratio - 1) - (log_prob - batch.old_log_prob)).mean().detach())
    return pg, vf, kl


def _mean_actions(policy, obs) -> torch.Tensor:
    with torch.no_grad():
        features = policy.extract_features(obs, policy.pi_features_extractor)
        return policy.action_net(policy.mlp_extractor.forward_actor(features))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--init", required=True)
    ap.add_argument("--scenario", default="indoor_dynamic")
    ap.add_argument("--method", default="orr", choices=("orr", "no_orr"))
    ap.add_argument("--relation-shaping", default="additive", choices=("additive", "potential"))
    ap.add_argument("--seed", type=int, default=200000)
    ap.add_argument("--n-steps", type=int, default=1024)
    ap.add_argument("--batch-size", type=int, default=128)
    ap.add_argument("--n-epochs", type=int, default=4)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--std-floor", type=float, default=0.1)
    ap.add_argument("--gamma", type=float, default=0.99)
    ap.add_argument("--out", default=None, help="write the figures as JSON here")
    args = ap.parse_args(argv)

    torch.set_num_threads(1)
    kwargs = {**METHOD_ENV_KWARGS[args.method], "scenario": args.scenario}
    if args.method == "orr":
        kwargs["relation_shaping"] = args.relation_shaping
    venv = make_vec_env(OrrNavEnv, n_envs=1, seed=args.seed, env_kwargs=kwargs, vec_env_cls=DummyVecEnv)
    fkw, arch = method_policy_kwargs(args.method)
    model = PPO(OrrActorCriticPolicy, venv, learning_rate=args.lr, n_steps=args.n_steps,
                batch_size=args.batch_size, n_epochs=args.n_epochs, gamma=args.gamma, seed=args.seed,
                device="cpu", policy_kwargs={"features_extractor_class": OrrFeaturesExtractor,
                                             "features_extractor_kwargs": fkw, "net_arch": arch})
    _load_init_policy(model, args.init)
    model.policy.set_std_floor(args.std_floor)
    model._setup_learn(args.n_steps, CallbackList([]), reset_num_timesteps=True)
    cb = CallbackList([])
    cb.init_callback(model)
    model.collect_rollouts(model.env, cb, model.rollout_buffer, n_rollout_steps=args.n_steps)
    buf = model.rollout_buffer
    start = copy.deepcopy(model.policy.state_dict())
    full = next(buf.get(batch_size=None))
    rewards = buf.rewards.ravel()
    starts = buf.episode_starts.ravel()
    report: dict = {"args": vars(args), "rollout": {
        "steps": int(len(rewards)), "episodes_started": int(starts.sum()),
        "reward_mean": float(rewards.mean()), "reward_min": float(rewards.min()),
        "reward_max": float(rewards.max()),
        "return_mean": float(buf.returns.mean()), "return_std": float(buf.returns.std()),
        "value_mean": float(buf.values.mean()),
        "explained_variance": float(1 - np.var(buf.returns - buf.values) / np.var(buf.returns)),
    }}

    # 1. gradient norms on the whole rollout, from the start weights.
    policy = model.policy
    policy.set_training_mode(True)
    grads = {}
    for name in ("policy_loss", "value_loss"):
        policy.zero_grad()
        pg, vf, _ = _losses(policy, full, 0.2, detach_critic=False)
        (pg if name == "policy_loss" else model.vf_coef * vf).backward()
        grads[name] = {g: _norm(ps) for g, ps in _groups(policy).items()}
    report["grad_norms"] = grads

    # 2. one update per variant from the same start.
    mu0 = _mean_actions(policy, full.observations)
    variants = {
        "ppo_as_trained": dict(vf_coef=model.vf_coef, detach=False, lr=args.lr),
        "no_value_loss": dict(vf_coef=0.0, detach=False, lr=args.lr),
        "critic_detached": dict(vf_coef=model.vf_coef, detach=True, lr=args.lr),
        "critic_detached_lr/10": dict(vf_coef=model.vf_coef, detach=True, lr=args.lr / 10),
    }
    report["updates"] = {}
    for name, v in variants.items():
        policy.load_state_dict(start)
        opt = torch.optim.Adam(policy.parameters(), lr=v["lr"], eps=1e-5)
        gen = torch.Generator().manual_seed(args.seed)
        kls = []
        for _ in range(args.n_epochs):
            perm = torch.randperm(len(rewards), generator=gen)
            for i in range(0, len(perm), args.batch_size):
                idx = perm[i:i + args.batch_size]
                mb = type(full)(*(x[idx] if not isinstance(x, dict) else {k: t[idx] for k, t in x.items()}
                                  for x in full))
                pg, vf, kl = _losses(policy, mb, 0.2, detach_critic=v["detach"])
                loss = pg + v["vf_coef"] * vf
                opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), model.max_grad_norm)
                opt.step()
                kls.append(kl)
        mu1 = _mean_actions(policy, full.observations)
        per_epoch = max(1, len(kls) // args.n_epochs)
        report["updates"][name] = {"mean_abs_dmu": float((mu1 - mu0).abs().mean()),
                                   "max_abs_dmu": float((mu1 - mu0).abs().max()),
                                   "approx_kl_last_epoch": float(np.mean(kls[-per_epoch:]))}
    venv.close()
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
