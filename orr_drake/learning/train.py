"""PPO training of the navigation policy (§3.3) with the adaptive mechanism of §3.4 (eq 10).

Methods (§4.1's comparison):

* ``"orr"`` — the full method: CNN + Transformer + GAT encoder with eq 6's S_rel, eq 9's
  state-dependent σ_a, reward r_base + λ_r r_rel, and eq 10 adapting η and ε to C(t).
* ``"no_orr"`` — "RL navigation without ORR": the same network with ``relation=False``,
  the env without relation features, reward r_base only. Fixed η0, ε0 (no C(t) without
  the relation module).
* ``"ppo"`` — "traditional PPO": SB3's stock MultiInputPolicy (MLP over the flattened
  observation, state-independent log std), env without relation features, reward r_base.

Eq 10, as implemented by ``AdaptiveCallback`` (for ``"orr"``):

* C(t) is the mean of the envs' ``info["complexity"]`` over the rollout just collected
  (0 if the env does not report it, with a warning).
* η(t) = η0 · exp(-k_η C), k_η = 0.8, η0 = 1e-3 (the paper's values), set on the Adam
  optimizer for the update that follows that rollout. SB3 re-sets the learning rate from
  ``model.lr_schedule`` at every update, so the callback replaces that schedule as well.
* ε(t) = ε0 · exp(k_ε C), k_ε = 1.2, ε0 = 0.1, mapped (default ``exploration="std_floor"``)
  onto a floor on the actor's standard deviation, σ_a ≥ ε, in the normalised action units
  of Box(-1, 1): PPO's continuous actor has no ε-greedy rate, and a std floor is the direct
  analogue (ε0 = 0.1 → σ ≥ 0.1; at C = 1, σ ≥ 0.33). The floor is applied at the *start*
  of the next rollout, so the rollout's stored log-probs and the PPO update that uses them
  see the same distribution. ``exploration="ent_coef"`` maps instead to the entropy bonus,
  ``ent_coef = ent_k · ε(t)`` (ent_k = 0.1 → 0.01 at C = 0, SB3's common value).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
import tempfile
import time
import warnings
from collections import deque
from collections.abc import Callable
from dataclasses import asdict as dataclasses_asdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from orr_drake.config import brief
from orr_drake.errors import OrrError, Stopped
from orr_drake.fileio import atomic_torch_save, write_json_atomic
from orr_drake.learning.checkpoints import (
    RESUME_SEED_OFFSET,
    StopSignals,
    check_resume_settings,
    checkpoint_steps,
    latest_checkpoint,
    read_checkpoint,
)
from orr_drake.policy.checkpoint import POLICY_FORMAT, check_state_dict, load_policy
from orr_drake.policy.networks import (
    OrrActorCriticPolicy,
    OrrFeaturesExtractor,
    StockActorCriticPolicy,
    critic_parameters,
)
from orr_drake.policy.observation import space_sizes
from orr_drake.provenance import git_commit

METHODS = ("orr", "no_orr", "ppo")

# Env keyword arguments per method (the env owns their meaning; see OrrNavEnv).
METHOD_ENV_KWARGS: dict[str, dict[str, Any]] = {
    "orr": {"relation_features": True, "reward": "two_layer"},
    "no_orr": {"relation_features": False, "reward": "base"},
    "ppo": {"relation_features": False, "reward": "base"},
}

# Eq 10's constants (§3.4).
ETA0, EPS0, K_ETA, K_EPS = 1e-3, 0.1, 0.8, 1.2


def set_learning_rate(optimizer: torch.optim.Optimizer, lr: float) -> None:
    """Set ``lr`` on every parameter group, times the group's ``lr_scale`` (default 1)."""
    for group in optimizer.param_groups:
        group["lr"] = lr * group.get("lr_scale", 1.0)


class ExpertLabels(BaseCallback):
    """The expert's action for every observation a rollout stores (``OrrNavEnv(expert=True)``
    reports it in ``info["expert_action"]`` for the observation it returns; after an
    episode ends, the vec env's ``reset_infos`` hold it for the new episode's first one).

    ``labels (n_steps, n_envs, 2)`` and ``valid (n_steps, n_envs)`` line up with SB3's
    rollout buffer: row ``pos`` is filled when the buffer is about to store that row.
    """

    def __init__(self) -> None:
        super().__init__()
        self.labels = np.zeros((0, 0, 2), np.float32)
        self.valid = np.zeros((0, 0), bool)
        self._current: list[Any] = []

    def _on_training_start(self) -> None:
        self.labels = np.zeros((self.model.n_steps, self.model.n_envs, 2), np.float32)
        self.valid = np.zeros((self.model.n_steps, self.model.n_envs), bool)
        self._current = [info.get("expert_action") for info in self.model.env.reset_infos]

    def _on_step(self) -> bool:
        pos = self.model.rollout_buffer.pos
        for i, label in enumerate(self._current):
            self.valid[pos, i] = label is not None
            if label is not None:
                self.labels[pos, i] = label
        infos, dones = self.locals["infos"], self.locals["dones"]
        reset_infos = self.model.env.reset_infos
        self._current = [(reset_infos[i] if dones[i] else infos[i]).get("expert_action")
                         for i in range(len(infos))]
        return True


@dataclass(frozen=True)
class ImitationRegularizer:
    """An imitation phase after each PPO update (not in the paper; kickstarting, Schmitt et
    al. 2018, with the ``classical`` planner as the teacher): ``epochs`` passes over the
    rollout in minibatches of ``batch_size``, minimising ``coef(t) · ||μ_a(S) - a_expert||²``
    with ``coef(t) = max(floor, coef0 · max(0, 1 - t / decay_steps))`` at env step t, so the
    policy is held near the planner it was imitated from at first and left to PPO later
    (``floor`` > 0: never wholly; a behaviour-regularised policy gradient)."""

    coef0: float
    decay_steps: int
    epochs: int = 1
    batch_size: int = 128
    floor: float = 0.0

    def coef(self, steps: int) -> float:
        decayed = self.coef0 * max(0.0, 1.0 - steps / self.decay_steps) if self.decay_steps > 0 else 0.0
        return max(self.floor, decayed)

    def settings(self) -> dict[str, Any]:
        """The fields a resumed run must match (``floor`` only where set, so the runs made
        before it existed resume as they were)."""
        out = dataclasses_asdict(self)
        if not self.floor:
            out.pop("floor")
        return out


class OrrPPO(PPO):
    """SB3's PPO whose learning-rate updates respect each parameter group's ``lr_scale``
    (``OrrActorCriticPolicy``'s critic group), plus the optional ``ImitationRegularizer``
    phase after each update (``imitation`` and ``expert_labels`` set by ``train``)."""

    imitation: ImitationRegularizer | None = None
    expert_labels: ExpertLabels | None = None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "expert_labels"]  # a callback (it holds the envs)

    def train(self) -> None:
        super().train()
        reg, labels = self.imitation, self.expert_labels
        if reg is None or labels is None or reg.coef(self.num_timesteps) <= 0 or not labels.valid.any():
            return
        if not any(p.requires_grad for p in self.policy.action_net.parameters()):
            return  # the critic warm-up holds the actor: nothing for the imitation phase to move
        self.policy.set_training_mode(True)
        buf = self.rollout_buffer

        def flat(a: np.ndarray) -> np.ndarray:  # SB3's own (env-major) flattening of the buffer
            return a.swapaxes(0, 1).reshape(-1, *a.shape[2:])

        # PPO's update has already flattened the buffer's observations in place.
        observations = (buf.observations if buf.generator_ready
                        else {k: flat(v) for k, v in buf.observations.items()})
        keep = flat(labels.valid)
        obs = {k: torch.as_tensor(v[keep]) for k, v in observations.items()}
        target = torch.as_tensor(flat(labels.labels)[keep])
        coef = reg.coef(self.num_timesteps)
        generator = torch.Generator().manual_seed(int(self.num_timesteps))
        losses = []
        for _ in range(reg.epochs):
            order = torch.randperm(len(target), generator=generator)
            for start in range(0, len(order), reg.batch_size):
                idx = order[start:start + reg.batch_size]
                features = self.policy.extract_features({k: v[idx] for k, v in obs.items()},
                                                        self.policy.pi_features_extractor)
                mean = self.policy.action_net(self.policy.mlp_extractor.forward_actor(features))
                loss = coef * torch.nn.functional.mse_loss(mean, target[idx])
                self.policy.optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
                self.policy.optimizer.step()
                losses.append(float(loss.detach()))
        self.logger.record("train/imitation_coef", coef)
        self.logger.record("train/imitation_loss", float(np.mean(losses)))

    def _update_learning_rate(self, optimizers: list[torch.optim.Optimizer] | torch.optim.Optimizer) -> None:
        super()._update_learning_rate(optimizers)
        lr = self.lr_schedule(self._current_progress_remaining)
        for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
            set_learning_rate(optimizer, lr)


class ConstantSchedule:
    """A picklable constant learning-rate schedule (SB3 saves ``lr_schedule`` with the model)."""

    def __init__(self, value: float) -> None:
        self.value = float(value)

    def __call__(self, _progress_remaining: float) -> float:
        return self.value


class MakeRegisteredEnv:
    """Picklable ``gym.make(env_id, **kwargs)`` that registers OrrNav-v0 first.

    SubprocVecEnv workers start from a fresh forkserver interpreter that has not imported
    ``orr_drake.learning``, so a bare env id string would be unknown there.
    """

    def __init__(self, env_id: str) -> None:
        self.env_id = env_id

    def __call__(self, **kwargs: Any) -> gym.Env:
        import orr_drake.learning  # noqa: F401  (registers OrrNav-v0)

        return gym.make(self.env_id, **kwargs)


def lr_anneal_factor(steps: int, anneal_steps: int) -> float:
    """The learning-rate annealing of ``--lr-anneal`` (not in the paper): ``max(0, 1 − t / T)``
    at ``t`` env steps of ``T``, the linear schedule of PPO's original Atari and MuJoCo
    settings, multiplied onto eq 10's η(t) so that the last updates of a run move the policy
    less and less (a run that keeps eq 10's constant step drifts: docs/results/scan_encoding/)."""
    return max(0.0, 1.0 - float(steps) / float(anneal_steps))


class AdaptiveCallback(BaseCallback):
    """Eq 10: η(t) = η0 exp(-k_η C), ε(t) = ε0 exp(k_ε C) from the rollout's mean C(t).

    Args:
        lr0, eps0, k_eta, k_eps: eq 10's η0, ε0, k_η, k_ε.
        exploration: "std_floor" (σ_a ≥ ε; needs ``OrrActorCriticPolicy``) or "ent_coef"
            (ent_coef = ent_k · ε).
        adaptive: False keeps η0 and ε0 fixed (the baselines) while still logging C.
        anneal_steps: > 0 scales η by ``lr_anneal_factor(t, anneal_steps)``, falling linearly
            to 0 at that many env steps (not in the paper; 0: off, η as eq 10 gives it).
    """

    def __init__(self, lr0: float = ETA0, eps0: float = EPS0, k_eta: float = K_ETA, k_eps: float = K_EPS,
                 exploration: str = "std_floor", ent_k: float = 0.1, adaptive: bool = True,
                 start: tuple[float, float] | None = None, anneal_steps: int = 0) -> None:
        super().__init__()
        if exploration not in ("std_floor", "ent_coef"):
            raise ValueError(f"exploration must be 'std_floor' or 'ent_coef', got {exploration!r}")
        self.anneal_steps = int(anneal_steps)
        self.lr0, self.eps0, self.k_eta, self.k_eps = lr0, eps0, k_eta, k_eps
        self.exploration, self.ent_k, self.adaptive = exploration, ent_k, adaptive
        self._sum = 0.0
        self._n = 0
        self._warned = False
        # ``start``: the (η, ε) a resumed run had reached (its checkpoint's), else (η0, ε0).
        self.start = (lr0, eps0) if start is None else (float(start[0]), float(start[1]))
        self.pending_eps = self.start[1]
        self.history: list[tuple[int, float, float, float]] = []  # (steps, C, η, ε)

    def _init_callback(self) -> None:
        self._apply_lr(self.start[0])
        self._apply_eps(self.start[1])

    def _apply_lr(self, lr: float) -> None:
        self.model.lr_schedule = ConstantSchedule(lr)
        set_learning_rate(self.model.policy.optimizer, lr)

    def _apply_eps(self, eps: float) -> None:
        if self.exploration == "ent_coef":
            self.model.ent_coef = self.ent_k * eps
        elif isinstance(self.model.policy, OrrActorCriticPolicy):
            self.model.policy.set_std_floor(eps)

    def _on_rollout_start(self) -> None:
        if self.exploration == "std_floor":
            self._apply_eps(self.pending_eps)
        self._sum, self._n = 0.0, 0

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", ()):
            c = info.get("complexity")
            if c is not None and math.isfinite(float(c)):
                self._sum += float(c)
                self._n += 1
        return True

    def _on_rollout_end(self) -> None:
        if self._n == 0 and not self._warned:
            warnings.warn("env reports no info['complexity']; eq 10 uses C = 0", stacklevel=1)
            self._warned = True
        c = self._sum / self._n if self._n else 0.0
        if self.adaptive:
            eta = self.lr0 * math.exp(-self.k_eta * c)
            eps = self.eps0 * math.exp(self.k_eps * c)
        else:
            eta, eps = self.lr0, self.eps0
        if self.anneal_steps > 0:
            eta *= lr_anneal_factor(self.num_timesteps, self.anneal_steps)
        self._apply_lr(eta)
        self.pending_eps = eps
        if self.exploration == "ent_coef":
            self._apply_eps(eps)  # read by the update that follows; no consistency issue
        self.history.append((self.num_timesteps, c, eta, eps))
        self.logger.record("adaptive/complexity", c)
        self.logger.record("adaptive/eta", eta)
        self.logger.record("adaptive/epsilon", eps)


class PhaseTimer(BaseCallback):
    """Logs the wall time of each rollout (env stepping and the policy's forward passes) and
    of the update that follows it (``time/rollout_s``, ``time/update_s`` per iteration,
    ``time/update_share``), so a run's TensorBoard says where its throughput goes. Wall
    clock only: nothing the training computes depends on it."""

    def __init__(self) -> None:
        super().__init__()
        self._rollout_start = self._rollout_end = None
        self._last_rollout = 0.0

    def _on_rollout_start(self) -> None:
        now = time.perf_counter()
        if self._rollout_end is not None:  # the update between the last rollout and this one
            update = now - self._rollout_end
            self.logger.record("time/update_s", update)
            if self._last_rollout > 0:
                self.logger.record("time/update_share", update / (update + self._last_rollout))
        self._rollout_start = now

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self._rollout_end = time.perf_counter()
        self._last_rollout = self._rollout_end - self._rollout_start
        self.logger.record("time/rollout_s", self._last_rollout)


class CriticWarmup(BaseCallback):
    """Train only the critic for the first ``steps`` environment steps (not in the paper).

    During the warm-up the PPO updates leave the actor and the encoder as they are (their
    parameters get no gradient), so the value function first fits the returns of the reward
    being trained, with the policy that collects them fixed. Why: the imitation warm start's
    critic was fitted to another reward or to other episodes, and PPO's advantages are only
    as good as the critic (docs/results/ppo_probe/). Decided before each update from the
    step count, so a resumed run continues it exactly.
    """

    def __init__(self, steps: int) -> None:
        super().__init__()
        self.steps = int(steps)

    def _frozen_params(self) -> list[torch.nn.Parameter]:
        policy = self.model.policy
        critic = {id(p) for p in critic_parameters(policy)}
        return [p for p in policy.parameters() if id(p) not in critic]

    def _set(self) -> None:
        frozen = self.num_timesteps <= self.steps
        for p in self._frozen_params():
            p.requires_grad_(not frozen)
        self.logger.record("train/critic_warmup", float(frozen))

    def _on_training_start(self) -> None:
        self._set()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:  # the update that follows uses this setting
        self._set()

    def _on_training_end(self) -> None:
        for p in self._frozen_params():
            p.requires_grad_(True)


class UpdateThreads(BaseCallback):
    """Torch threads during PPO's updates (``update``) and during rollouts (``rollout``).

    With SubprocVecEnv the env processes wait while the learner updates, so the update may
    use every core, and the rollout (the learner only picks actions) one thread, leaving the
    other cores to the envs. A performance setting, not a training one: the numbers a run
    computes differ in the last bits with the thread count, its course does not."""

    def __init__(self, update: int, rollout: int = 1) -> None:
        super().__init__()
        self.update, self.rollout = int(update), int(rollout)

    def _on_rollout_start(self) -> None:
        torch.set_num_threads(self.rollout)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        torch.set_num_threads(self.update)


class StopOnSignal(BaseCallback):
    """Ends training cleanly on SIGINT or SIGTERM: the rollout being collected is finished
    and its PPO update run, then the training checkpoint is written at that rollout boundary
    and learning stops before the next rollout (its first env step is discarded, not
    counted), so ``train`` still writes ``policy.pt`` and ``metadata.json``, and a resume
    continues exactly from the checkpoint. Only on the main thread (where signals arrive)."""

    def __init__(self, checkpoint: WeightsCheckpoint) -> None:
        super().__init__()
        self.checkpoint = checkpoint
        self.signals = StopSignals()

    @property
    def signum(self) -> int | None:
        return self.signals.signum

    def _on_training_start(self) -> None:
        self.signals.install()

    def _on_step(self) -> bool:
        if self.signum is None or self.model.rollout_buffer.pos != 0:
            return True
        # The first step of a new rollout: the previous one is learnt from; stop here.
        self.model.num_timesteps -= self.model.n_envs
        self.checkpoint.num_timesteps = self.model.num_timesteps  # callbacks cache the count
        self.checkpoint._save()
        self.checkpoint.saved_at_stop = True
        return False

    def _on_training_end(self) -> None:
        self.signals.restore()


class EpisodeStatsCallback(BaseCallback):
    """Episode returns (from the Monitor's ``info["episode"]``) and success flags.

    Success is ``info["is_success"]`` (SB3's convention) or ``info["status"] == "success"``.
    """

    def __init__(self, window: int = 100) -> None:
        super().__init__()
        self.returns: deque[float] = deque(maxlen=window)
        self.successes: deque[float] = deque(maxlen=window)
        self.episodes = 0

    def _on_step(self) -> bool:
        for done, info in zip(self.locals["dones"], self.locals["infos"], strict=False):
            if not done:
                continue
            self.episodes += 1
            if "episode" in info:
                self.returns.append(float(info["episode"]["r"]))
            ok = info.get("is_success", info.get("status") == "success")
            self.successes.append(float(bool(ok)))
        if self.successes:
            self.logger.record("rollout/success_rate", float(np.mean(self.successes)))
        return True


class TqdmCallback(BaseCallback):
    """A tqdm progress bar (SB3's own ``progress_bar=True`` needs ``rich``, not installed)."""

    def __init__(self, total: int, initial: int = 0) -> None:
        super().__init__()
        self.total, self.initial = total, initial
        self.bar: Any = None

    def _on_training_start(self) -> None:
        from tqdm.auto import tqdm

        self.bar = tqdm(total=self.total, initial=self.initial, unit="step", dynamic_ncols=True)

    def _on_step(self) -> bool:
        # update() respects tqdm's mininterval; forcing a refresh every step floods logs.
        self.bar.update(min(self.num_timesteps, self.total) - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


@dataclass
class TrainResult:
    """What ``train`` produced."""

    out_dir: Path
    model_path: Path
    policy_path: Path
    metadata_path: Path
    summary: dict[str, Any] = field(default_factory=dict)


#: Training checkpoints: tensors and plain values only, read with ``weights_only=True``.
CHECKPOINT_FORMAT = "orr_drake.ppo_checkpoint/1"
class WeightsCheckpoint(BaseCallback):
    """Write ``DIR/PREFIX_<steps>_steps.pt`` atomically once at least ``every`` env steps
    have passed since the last one, and at the end of training: the policy's and the
    optimizer's state, the step and update counters and the network's description, no
    pickled objects.

    A checkpoint is written between rollouts, after the PPO update of the rollout just
    collected, so resuming from ``<steps>`` continues exactly where that update left the
    network (a checkpoint taken mid-rollout would hold the weights from before it).
    """

    def __init__(self, every: int, directory: str | Path, config: dict[str, Any],
                 prefix: str = "ppo", settings: dict[str, Any] | None = None,
                 adaptive: AdaptiveCallback | None = None, snapshot_every: int = 0,
                 snapshot_dir: str | Path | None = None) -> None:
        super().__init__()
        self.every = max(int(every), 1)
        self.directory = Path(directory)
        #: Learning-curve snapshots: the first checkpoint at or after each multiple of
        #: ``snapshot_every`` is also kept as ``snapshot_dir/PREFIX_<steps>_steps.pt`` without
        #: the optimizer (``snapshot_checkpoint``): small enough to commit, so a curve can be
        #: drawn after the machine that trained is gone. 0: none.
        self.snapshot_dir = Path(snapshot_dir) if snapshot_dir is not None else None
        self.snapshot_every = max(int(snapshot_every), 0) if snapshot_dir is not None else 0
        self._next_snapshot = self.snapshot_every
        self.config = config
        self.settings = settings or {}
        self.adaptive = adaptive
        self.prefix = prefix
        self._last = -1
        #: Training wall seconds before this run (a resumed run's checkpoint carries them).
        self.wall_prior = 0.0
        self._t0 = time.perf_counter()

    def _save(self) -> None:
        if self.num_timesteps != self._last:
            state = None
            if self.adaptive is not None:
                lr = float(self.model.policy.optimizer.param_groups[0]["lr"])
                state = [lr, float(self.adaptive.pending_eps)]
            path = self.directory / f"{self.prefix}_{self.num_timesteps}_steps.pt"
            save_training_checkpoint(path, self.model, self.config, self.settings, state,
                                     wall_time_s=self.wall_prior + time.perf_counter() - self._t0)
            self._last = self.num_timesteps
            if self.snapshot_every and self.num_timesteps >= self._next_snapshot:
                snapshot_checkpoint(path, self.snapshot_dir / path.name)
                self._next_snapshot = self._multiple_after(self.num_timesteps)

    def _multiple_after(self, steps: int) -> int:
        """The first multiple of ``snapshot_every`` beyond ``steps``."""
        return (steps // self.snapshot_every + 1) * self.snapshot_every

    def _on_training_start(self) -> None:
        self._last = self.num_timesteps  # a resumed run already has this one
        self._t0 = time.perf_counter()
        if self.snapshot_every:  # a resumed run's multiples up to here are behind it
            n = self.num_timesteps
            behind = self._multiple_after(n) - self.snapshot_every
            resumed_from = self.directory / f"{self.prefix}_{n}_steps.pt"
            kept = [checkpoint_steps(p) for p in self.snapshot_dir.glob(f"{self.prefix}_*_steps.pt")]
            if behind > 0 and resumed_from.is_file() and not any(behind <= k <= n for k in kept):
                # The multiple just behind has no point (a run killed between its checkpoint
                # and the snapshot, or started before snapshots): the resumed one stands in.
                snapshot_checkpoint(resumed_from, self.snapshot_dir / resumed_from.name)
            self._next_snapshot = self._multiple_after(n)

    def _on_rollout_start(self) -> None:
        if self.num_timesteps - self._last >= self.every:
            self._save()

    def _on_step(self) -> bool:
        return True

    saved_at_stop = False

    def _on_training_end(self) -> None:
        if not self.saved_at_stop:  # a signal stop has written the checkpoint at its boundary
            self._save()


def save_training_checkpoint(path: Path, model: PPO, config: dict[str, Any],
                             settings: dict[str, Any] | None = None,
                             adaptive: list[float] | None = None, wall_time_s: float = 0.0) -> None:
    """``model``'s resumable state as tensors and plain values (see ``WeightsCheckpoint``):
    the network's description, the run's PPO and eq 10 settings, eq 10's current (η, ε),
    and the training wall time so far (summed over resumed runs)."""
    payload = {"format": CHECKPOINT_FORMAT, "config": config, "settings": settings or {},
               "wall_time_s": float(wall_time_s),
               "adaptive": adaptive, "num_timesteps": int(model.num_timesteps),
               "n_updates": int(model._n_updates),  # SB3 keeps the update count under this name
               "policy": {k: v.detach().cpu().clone() for k, v in model.policy.state_dict().items()},
               "optimizer": model.policy.optimizer.state_dict()}
    atomic_torch_save(payload, path)


def snapshot_checkpoint(checkpoint: str | Path, out: str | Path) -> None:
    """Write a training checkpoint without its optimizer state (a third of its size for
    Adam): what ``export_checkpoint_policy`` and the learning curve read (policy, steps,
    wall time, network), not enough to resume from, which is why it lives apart from
    ``checkpoints/`` (``latest_checkpoint`` never sees it)."""
    payload = read_checkpoint(checkpoint, CHECKPOINT_FORMAT, "training checkpoint", required=("policy",))
    payload.pop("optimizer", None)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save(payload, Path(out))


def load_training_checkpoint(path: Path, model: PPO, config: dict[str, Any],
                             settings: dict[str, Any] | None = None) -> list[float] | None:
    """Restore a ``save_training_checkpoint`` file into a freshly built ``model``; return
    eq 10's (η, ε) at that point (None if the file has none).

    Reads with ``weights_only=True``; one-line ``OrrError`` when the file is unreadable or
    malformed, of another format, written for another network than ``config`` describes,
    or by a run with other PPO / eq 10 ``settings`` (a resume must continue the same run)."""
    payload = read_checkpoint(path, CHECKPOINT_FORMAT, "training checkpoint")
    if payload.get("config") != config:
        raise OrrError(f"{path}: field 'config': written for network {brief(payload.get('config'))}, "
                       f"this run builds {brief(config)}")
    if settings is not None:
        check_resume_settings(path, payload.get("settings", {}), settings)
    try:
        check_state_dict(path, model.policy, payload["policy"], config)
        model.policy.load_state_dict(payload["policy"], strict=True)
        model.policy.optimizer.load_state_dict(payload["optimizer"])
        model.num_timesteps = int(payload["num_timesteps"])
        model._n_updates = int(payload["n_updates"])
        model.orr_wall_prior_s = float(payload.get("wall_time_s", 0.0))
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise OrrError(f"{path}: malformed training checkpoint ({type(e).__name__}: "
                       f"{brief(str(e).splitlines()[0] if str(e) else '')})") from None
    adaptive = payload.get("adaptive")
    return [float(x) for x in adaptive] if isinstance(adaptive, list) and len(adaptive) == 2 else None


def observation_contract(env_kwargs: dict[str, Any]) -> dict[str, Any]:
    """What of the env's options changes the numbers a policy observes beyond its sizes, for
    its ``policy.pt`` config (``"observation"``; the diagram's ``ObservationBuilder`` builds
    the same from it): the scan encoding when it is not the default linear one. Empty for
    every run without such an option, so their configs (and resumes) stay as they were."""
    scale = float(env_kwargs.get("scan_near_scale", 0.0))
    return {"scan_near_scale": scale} if scale > 0.0 else {}


def _config(method: str, sizes: dict[str, int], net_arch: Any, features_kwargs: dict[str, Any],
            observation: dict[str, Any] | None) -> dict[str, Any]:
    """The ``policy.pt`` config's plain-typed dict (``observation`` stored where not empty)."""
    config = {"policy": "mlp" if method == "ppo" else "orr", "method": method, "sizes": dict(sizes),
              "net_arch": dict(net_arch) if isinstance(net_arch, dict) else list(net_arch),
              "features_kwargs": dict(features_kwargs)}
    if observation:
        config["observation"] = dict(observation)
    return config


def policy_config(model: PPO, method: str, features_kwargs: dict[str, Any],
                  observation: dict[str, Any] | None = None) -> dict[str, Any]:
    """Plain-typed description of the policy network, stored in ``policy.pt``
    (``observation``: ``observation_contract``)."""
    return _config(method, space_sizes(model.observation_space), model.policy.net_arch, features_kwargs,
                   observation)


def method_policy_kwargs(method: str, graph: str = "gat", net_arch: Any = None,
                         features_kwargs: dict[str, Any] | None = None) -> tuple[dict[str, Any], Any]:
    """``(features_kwargs, net_arch)`` of ``method``'s network, as ``train`` builds it."""
    if method == "ppo":
        return {}, net_arch if net_arch is not None else dict(pi=[64, 64], vf=[64, 64])
    fkw = {"graph": graph, "relation": method == "orr", **(features_kwargs or {})}
    return fkw, net_arch if net_arch is not None else dict(pi=[], vf=[64, 64])


def policy_config_for(method: str, sizes: dict[str, int], graph: str = "gat", net_arch: Any = None,
                      features_kwargs: dict[str, Any] | None = None,
                      observation: dict[str, Any] | None = None) -> dict[str, Any]:
    """The ``policy.pt`` config of ``method``'s network without building a PPO model."""
    fkw, arch = method_policy_kwargs(method, graph, net_arch, features_kwargs)
    return _config(method, sizes, arch, fkw, observation)


def save_policy(path: str | Path, model: PPO, method: str, features_kwargs: dict[str, Any],
                observation: dict[str, Any] | None = None) -> None:
    """Write ``{"format", "config", "state_dict"}`` atomically; readable with ``weights_only=True``."""
    path = Path(path)
    payload = {"format": POLICY_FORMAT, "config": policy_config(model, method, features_kwargs, observation),
               "state_dict": {k: v.detach().cpu().clone() for k, v in model.policy.state_dict().items()}}
    atomic_torch_save(payload, path)


def export_checkpoint_policy(checkpoint: str | Path, out: str | Path) -> dict[str, Any]:
    """Write the policy of a training checkpoint (``ppo_<steps>_steps.pt``) as a ``policy.pt``
    that ``orr-nav run --policy`` and the evaluation load (weights only, checked against the
    network it describes). Returns ``{"steps", "wall_time_s"}`` of the checkpoint."""
    payload = read_checkpoint(checkpoint, CHECKPOINT_FORMAT, "training checkpoint", required=("policy",))
    atomic_torch_save({"format": POLICY_FORMAT, "config": payload["config"], "state_dict": payload["policy"]},
                      Path(out))
    load_policy(out)  # the network it describes must accept the weights
    return {"steps": int(payload.get("num_timesteps", 0)),
            "wall_time_s": float(payload.get("wall_time_s", 0.0))}


def _load_init_policy(model: PPO, path: str | Path, observation: dict[str, Any] | None = None) -> None:
    """Copy a ``policy.pt``'s weights into ``model.policy`` (one-line OrrError on a mismatch,
    of the weights or of what the policy observed: ``observation_contract``)."""
    policy, config = load_policy(path)
    if config.get("observation", {}) != (observation or {}):
        raise OrrError(f"{path}: field 'config.observation': the policy observed "
                       f"{config.get('observation', {}) or 'the default scan encoding'}, this run "
                       f"{observation or 'the default scan encoding'} (--scan-near-scale)")
    state = policy.state_dict()
    check_state_dict(path, model.policy, state, {"policy": type(model.policy).__name__})
    model.policy.load_state_dict(state, strict=True)


def _save_model_atomic(model: PPO, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp.zip", dir=path.parent)
    os.close(fd)
    try:
        model.save(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _env_name(env: str | Callable[..., gym.Env]) -> str:
    if isinstance(env, str):
        return env
    return f"{getattr(env, '__module__', '?')}.{getattr(env, '__qualname__', env)}"


def train(env_id_or_factory: str | Callable[..., gym.Env], method: str = "orr", steps: int = 100_000,
          seed: int = 0, out_dir: str | Path = "runs/orr", n_envs: int = 2, *, graph: str = "gat",
          env_kwargs: dict[str, Any] | None = None, lr0: float = ETA0, eps0: float = EPS0,
          adaptive: bool | None = None, exploration: str = "std_floor", ent_k: float = 0.1,
          n_steps: int = 512, batch_size: int = 64, n_epochs: int = 10, gamma: float = 0.99,
          net_arch: Any = None, features_kwargs: dict[str, Any] | None = None,
          ppo_kwargs: dict[str, Any] | None = None, checkpoint_every: int = 10_000,
          snapshot_every: int = 100_000, resume: bool = True,
          progress: bool = True, torch_threads: int | None = 1, verbose: int = 0,
          command: str | None = None, callbacks: list[BaseCallback] | None = None,
          init_policy: str | Path | None = None, extra_metadata: dict[str, Any] | None = None,
          critic: str = "shared", critic_warmup: int = 0, critic_lr_scale: float = 1.0,
          update_threads: int | None = None, imitation: ImitationRegularizer | None = None,
          lr_anneal_steps: int = 0) -> TrainResult:
    """Train one method with SB3 PPO; resumable, with TensorBoard logs and checkpoints.

    Args:
        env_id_or_factory: a registered env id (``"OrrNav-v0"``) or a callable
            ``factory(**env_kwargs) -> gym.Env``.
        method: "orr", "no_orr" or "ppo" (see the module docstring).
        steps: total environment steps (summed over the vectorised envs).
        seed: env i is seeded ``seed + i`` on its first reset; PPO/torch are seeded ``seed``.
        out_dir: receives ``tb/`` (TensorBoard), ``monitor/``, ``checkpoints/``,
            ``model.zip`` (SB3's own format, for SB3 users; never loaded here), ``policy.pt``
            and ``metadata.json``. Checkpoints are weights-only ``ppo_<steps>_steps.pt``.
        n_envs: parallel envs; > 1 uses SubprocVecEnv (one process per env/core).
        graph: "gat", "gcn" or "sage" for the "orr" graph encoder.
        env_kwargs: overrides of ``METHOD_ENV_KWARGS[method]``; pass ``{}``-compatible ones
            for envs that take none (a factory receives them as keywords).
        lr0, eps0: eq 10's η0 and ε0. adaptive: apply eq 10 (default: only for "orr").
        exploration, ent_k: how ε maps onto PPO (module docstring).
        net_arch: SB3 net_arch; default ``dict(pi=[], vf=[64, 64])`` for orr/no_orr (linear
            μ_a, σ_a on S: eq 9) and SB3's default for ppo.
        checkpoint_every: steps between checkpoints. resume: continue from the latest one.
        snapshot_every: the first checkpoint at or after each multiple is also kept, without
            its optimizer, as ``OUT/snapshots/ppo_<steps>_steps.pt`` (the learning curve's
            points, small enough to commit); 0: none.
        torch_threads: torch threads in the learner (1 leaves the other core to the envs).
        update_threads: torch threads during the PPO updates, when the envs wait (default
            ``torch_threads``; ``UpdateThreads``).
        imitation: an ``ImitationRegularizer`` phase after each update (the env must report
            ``info["expert_action"]``: ``OrrNavEnv(expert=True)``, which ``main`` sets).
        command: the command line recorded in metadata.json (default: rebuilt).
        callbacks: extra SB3 callbacks (run after the built-in ones).
        init_policy: a ``policy.pt`` of the same network to start from (e.g. the DAgger warm
            start of ``learning.imitation``); ignored when resuming from a checkpoint.
        extra_metadata: merged into ``metadata.json`` (e.g. the imitation stage's record).
        critic: "shared" (SB3's usual: the value loss trains the shared encoder too) or
            "detached" (the critic reads the encoder's features through a stop-gradient;
            ``OrrActorCriticPolicy``). Not in the paper. For "ppo", whose stock policy has
            no trainable shared layers, both are the same.
        critic_warmup: env steps during which only the critic is trained (``CriticWarmup``).
        critic_lr_scale: the critic's learning rate as a multiple of η(t) (not in the paper;
            for "ppo" through ``StockActorCriticPolicy``, SB3's stock network).
        lr_anneal_steps: > 0 anneals η linearly to 0 at that many env steps
            (``lr_anneal_factor``; the critic's and the imitation phase's rates with it).

    Returns:
        A ``TrainResult`` with the output paths and the printed summary.
    """
    commit = git_commit()  # the code the run starts from (the tree may move on while it runs)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if lr_anneal_steps < 0:
        raise ValueError(f"lr_anneal_steps must be >= 0, got {lr_anneal_steps}")
    out = Path(out_dir)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    (out / "monitor").mkdir(exist_ok=True)
    if torch_threads:
        torch.set_num_threads(torch_threads)
    adaptive = (method == "orr") if adaptive is None else adaptive
    kwargs = {**METHOD_ENV_KWARGS[method], **(env_kwargs or {})}
    vec_cls = SubprocVecEnv if n_envs > 1 else DummyVecEnv
    factory = env_id_or_factory
    if isinstance(factory, str):
        factory = MakeRegisteredEnv(factory)
    ckpt = latest_checkpoint(out / "checkpoints") if resume else None
    # A resumed run draws new episodes: its envs start from another base seed than the first
    # run's (which were seed, seed + 1000, ...), far beyond what that run could have reached.
    env_seed = seed if ckpt is None else seed + RESUME_SEED_OFFSET + checkpoint_steps(ckpt)
    # A resumed run appends to the monitor logs: they hold every part's episodes.
    venv = make_vec_env(factory, n_envs=n_envs, seed=env_seed, env_kwargs=kwargs,
                        monitor_dir=str(out / "monitor"), vec_env_cls=vec_cls,
                        monitor_kwargs={"override_existing": ckpt is None})

    fkw, arch = method_policy_kwargs(method, graph, net_arch, features_kwargs)
    if method == "ppo":
        # SB3's stock policy; with a faster critic, the same network with two optimizer groups
        # (runs with critic_lr_scale 1 build exactly what they always did).
        policy: Any = "MultiInputPolicy" if critic_lr_scale == 1.0 else StockActorCriticPolicy
        policy_kwargs: dict[str, Any] = {"net_arch": arch}
        if critic_lr_scale != 1.0:
            policy_kwargs["critic_lr_scale"] = critic_lr_scale
    else:
        policy = OrrActorCriticPolicy
        policy_kwargs = {"features_extractor_class": OrrFeaturesExtractor, "features_extractor_kwargs": fkw,
                         "net_arch": arch, "critic": critic, "critic_lr_scale": critic_lr_scale}

    settings = {"n_steps": n_steps, "batch_size": batch_size, "n_epochs": n_epochs, "gamma": gamma,
                "lr0": lr0, "eps0": eps0, "adaptive": adaptive, "exploration": exploration, "ent_k": ent_k,
                "n_envs": n_envs, "seed": seed, "ppo_kwargs": repr(sorted((ppo_kwargs or {}).items())),
                "critic": critic, "critic_warmup": int(critic_warmup), "critic_lr_scale": critic_lr_scale}
    if imitation is not None:  # only then: runs without it resume from their checkpoints as before
        settings["imitation"] = imitation.settings()
    if lr_anneal_steps > 0:  # likewise
        settings["lr_anneal_steps"] = int(lr_anneal_steps)
    model = OrrPPO(policy, venv, learning_rate=lr0, n_steps=n_steps, batch_size=batch_size,
                n_epochs=n_epochs, gamma=gamma, seed=seed, device="cpu", verbose=verbose,
                tensorboard_log=str(out / "tb"), policy_kwargs=policy_kwargs, **(ppo_kwargs or {}))
    observation = observation_contract(kwargs)
    net_config = policy_config(model, method, fkw, observation)
    adaptive_start = None
    if ckpt is not None:
        adaptive_start = load_training_checkpoint(ckpt, model, net_config, settings)
        # SB3 seeded the envs with the run's seed when it built the model (``set_random_seed``),
        # which would start a resumed part on the first part's episodes again; the resume
        # seed takes over (envs, action space and the global RNGs).
        model.set_random_seed(env_seed)
        print(f"resuming from {ckpt} at {model.num_timesteps} steps")
    elif init_policy is not None:
        _load_init_policy(model, init_policy, observation)
        print(f"starting from the weights of {init_policy}")
    start_steps = model.num_timesteps

    adaptive_cb = AdaptiveCallback(lr0, eps0, exploration=exploration, ent_k=ent_k, adaptive=adaptive,
                                   start=adaptive_start, anneal_steps=lr_anneal_steps)
    stats_cb = EpisodeStatsCallback()
    ckpt_cb = WeightsCheckpoint(checkpoint_every, out / "checkpoints", net_config, settings=settings,
                                adaptive=adaptive_cb, snapshot_every=snapshot_every,
                                snapshot_dir=out / "snapshots")
    ckpt_cb.wall_prior = float(getattr(model, "orr_wall_prior_s", 0.0))
    cbs: list[BaseCallback] = [adaptive_cb, stats_cb, ckpt_cb, PhaseTimer(), *(callbacks or [])]
    if critic_warmup > 0:
        cbs.insert(0, CriticWarmup(critic_warmup))
    if imitation is not None:
        model.imitation = imitation
        model.expert_labels = ExpertLabels()
        cbs.append(model.expert_labels)
    if update_threads and torch_threads and update_threads != torch_threads:
        cbs.append(UpdateThreads(update_threads, torch_threads))
    if progress:
        cbs.append(TqdmCallback(steps, start_steps))
    stopper = StopOnSignal(ckpt_cb)
    cbs.append(stopper)

    t0 = time.perf_counter()
    remaining = steps - start_steps
    if remaining > 0:
        try:
            model.learn(remaining, callback=CallbackList(cbs), tb_log_name=method,
                        reset_num_timesteps=False)
        finally:
            stopper.signals.restore()  # also when learn raises (SB3 then skips on_training_end)
    wall = time.perf_counter() - t0
    venv.close()

    model_path, policy_path, meta_path = out / "model.zip", out / "policy.pt", out / "metadata.json"
    _save_model_atomic(model, model_path)
    save_policy(policy_path, model, method, fkw, observation)
    if command is None:
        env_arg = env_id_or_factory if isinstance(env_id_or_factory, str) else "<factory>"
        argv = [sys.executable, "-m", "orr_drake.learning.train", "--env", env_arg, "--method", method,
                "--steps", str(steps), "--seed", str(seed), "--out", str(out), "--n-envs", str(n_envs),
                "--graph", graph]
        if isinstance(kwargs.get("scenario"), str):
            argv += ["--scenario", kwargs["scenario"]]
        command = shlex.join(argv)
    summary = {
        "method": method, "steps": int(model.num_timesteps),
        "steps_this_run": int(model.num_timesteps - start_steps),
        "wall_time_s": round(wall, 2), "wall_time_total_s": round(ckpt_cb.wall_prior + wall, 2),
        "episodes": stats_cb.episodes,
        "mean_episode_reward": float(np.mean(stats_cb.returns)) if stats_cb.returns else None,
        "success_rate": float(np.mean(stats_cb.successes)) if stats_cb.successes else None,
        "resumed_from": str(ckpt) if ckpt else None,
        "env_seed": env_seed,
    }
    meta = {**summary, "scenario": str(kwargs.get("scenario", "indoor_dynamic")),
            "env": _env_name(env_id_or_factory), "env_kwargs": kwargs, "seed": seed,
            "n_envs": n_envs, "graph": graph if method != "ppo" else None, "adaptive": adaptive,
            "exploration": exploration, "lr0": lr0, "eps0": eps0, "gamma": gamma, "critic": critic,
            "critic_warmup": int(critic_warmup), "critic_lr_scale": critic_lr_scale,
            "lr_anneal_steps": int(lr_anneal_steps), "git_commit": commit,
            "command": command, "torch": torch.__version__,
            "adaptive_history": [list(h) for h in adaptive_cb.history[-50:]], **(extra_metadata or {})}
    if stopper.signum is not None:
        meta["stopped_by"] = signal_name(stopper.signum)
    write_json_atomic(meta_path, meta)
    print("training summary: " + ", ".join(f"{k}={v}" for k, v in summary.items()))
    if stopper.signum is not None:
        raise Stopped(f"stopped by {signal_name(stopper.signum)} at {model.num_timesteps} steps: the "
                      f"checkpoint, policy.pt and metadata.json are in {out}; rerun the same command "
                      f"to resume",
                      stopper.signum)
    return TrainResult(out, model_path, policy_path, meta_path, summary)


def signal_name(signum: int) -> str:
    import signal

    return signal.Signals(signum).name


def rounding_note(steps: int, n_steps: int, n_envs: int) -> str | None:
    """Why PPO will train more than ``steps`` (None when it trains exactly that many)."""
    rollout = n_steps * n_envs
    if steps % rollout == 0:
        return None
    rounded = -(-steps // rollout) * rollout
    return (f"note: --steps {steps}: PPO collects whole rollouts of --n-steps x --n-envs = "
            f"{n_steps} x {n_envs} = {rollout} env steps, so it trains to {rounded} steps")


def main(argv: list[str] | None = None) -> int:
    """Command line: ``python -m orr_drake.learning.train --env OrrNav-v0 --method orr ...``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="OrrNav-v0")
    ap.add_argument("--method", choices=(*METHODS, "dqn_slam"), default="orr")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/orr")
    ap.add_argument("--n-envs", type=int, default=2)
    ap.add_argument("--graph", choices=("gat", "gcn", "sage"), default="gat")
    ap.add_argument("--scenario", default=None, help="OrrNavEnv scenario (built-in name or YAML path)")
    ap.add_argument("--no-resume", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--progress-weight", type=float, default=None,
                    help="weight of the dense goal-progress reward term (not in the paper; default off)")
    ap.add_argument("--clearance-weight", type=float, default=None,
                    help="cost per step of a robot touching a wall or furniture, falling to 0 at "
                         "--clearance-margin (learning.rewards.clearance_penalty; not in the paper; "
                         "default off)")
    ap.add_argument("--clearance-margin", type=float, default=None,
                    help="clearance (m) beyond which --clearance-weight costs nothing (default 0.1)")
    ap.add_argument("--clearance-shaping", choices=("additive", "potential"), default=None,
                    help="how --clearance-weight enters the reward: added (default) or as a potential "
                         "(learning.rewards.potential_shaping)")
    ap.add_argument("--dagger-rounds", type=int, default=0,
                    help="DAgger rounds from the classical planner before PPO (learning.imitation; 0: none)")
    ap.add_argument("--dagger-episodes", type=int, default=16, help="episodes collected per DAgger round")
    ap.add_argument("--dagger-grad-steps", type=int, default=300, help="Adam steps per DAgger round")
    ap.add_argument("--relation-shaping", choices=("additive", "potential"), default=None,
                    help="how eq 8 enters the reward: additive (the paper, default) or potential "
                         "(potential-based shaping, not in the paper; see learning.rewards)")
    ap.add_argument("--lambda-r", type=float, default=None,
                    help="λ_r of eq 8's two-layer reward (default: the env's, 0.4; Table 2 ablation)")
    ap.add_argument("--init-policy", default=None,
                    help="policy.pt of the same network to start PPO from (e.g. a shipped DAgger policy)")
    ap.add_argument("--n-steps", type=int, default=512, help="PPO rollout steps per env between updates")
    ap.add_argument("--batch-size", type=int, default=64, help="PPO minibatch size")
    ap.add_argument("--n-epochs", type=int, default=10, help="PPO epochs over each rollout")
    ap.add_argument("--lr0", type=float, default=ETA0,
                    help=f"eq 10's base learning rate η0 (default {ETA0:g})")
    ap.add_argument("--eps0", type=float, default=EPS0,
                    help=f"eq 10's base exploration floor ε0 on the policy's σ (default {EPS0:g})")
    ap.add_argument("--target-kl", type=float, default=None,
                    help="stop a PPO update's epochs once the approximate KL exceeds this (SB3's target_kl)")
    ap.add_argument("--lr-anneal", action="store_true",
                    help="scale eq 10's η by 1 - t / --steps, to 0 at the end of the run (PPO's usual "
                         "linear schedule; not in the paper)")
    ap.add_argument("--checkpoint-every", type=int, default=10_000,
                    help="env steps between training checkpoints (OUT/checkpoints/ppo_<steps>_steps.pt)")
    ap.add_argument("--snapshot-every", type=int, default=100_000,
                    help="keep the first checkpoint at or after each multiple of this many env steps, "
                         "without its optimizer, as OUT/snapshots/ppo_<steps>_steps.pt (the learning "
                         "curve's points; 0: none)")
    ap.add_argument("--gamma", type=float, default=0.99,
                    help="PPO's discount γ (default 0.99: a 5 s horizon at 20 Hz); also the shaping's")
    ap.add_argument("--critic", choices=("shared", "detached"), default="shared",
                    help="shared: the value loss trains the encoder too (SB3's usual); detached: the "
                         "critic reads it through a stop-gradient (not in the paper; docs/results/ppo_probe)")
    ap.add_argument("--critic-warmup", type=int, default=0,
                    help="env steps at the start during which PPO trains only the critic (not in the paper)")
    ap.add_argument("--critic-lr-scale", type=float, default=1.0,
                    help="the critic's learning rate as a multiple of eq 10's η(t) (not in the paper)")
    ap.add_argument("--update-threads", type=int, default=None,
                    help="torch threads for PPO's updates, while the env processes wait (default 1; "
                         "the CPU count is the fastest on a machine doing nothing else)")
    ap.add_argument("--imitation-coef", type=float, default=0.0,
                    help="weight of an imitation phase after each PPO update, pulling the policy's mean "
                         "toward the classical planner's command (kickstarting; not in the paper; 0: off)")
    ap.add_argument("--imitation-decay-steps", type=int, default=200_000,
                    help="env steps over which --imitation-coef falls linearly to 0")
    ap.add_argument("--imitation-floor", type=float, default=0.0,
                    help="the imitation weight never falls below this (0: it falls to 0)")
    ap.add_argument("--scan-near-scale", type=float, default=None,
                    help="encode the scan as 1 - exp(-d / S) (S in m) instead of d / the LiDAR's range: "
                         "finer near the robot (not in the paper; default linear)")
    ap.add_argument("--demo-episodes", type=int, default=40,
                    help="dqn_slam: classical demonstrations put in the replay buffer first")
    args = ap.parse_args(argv)
    for name in ("steps", "n_envs", "dagger_rounds", "dagger_episodes", "dagger_grad_steps", "n_steps",
                 "batch_size", "n_epochs", "checkpoint_every", "snapshot_every", "critic_warmup",
                 "update_threads"):
        if getattr(args, name) is None:
            continue
        low = 0 if name in ("steps", "dagger_rounds", "dagger_episodes", "dagger_grad_steps",
                            "critic_warmup", "snapshot_every") else 1
        if getattr(args, name) < low:
            ap.error(f"--{name.replace('_', '-')} must be >= {low}, got {getattr(args, name)}")
    import orr_drake.learning  # noqa: F401  (registers OrrNav-v0)

    given = sys.argv[1:] if argv is None else argv
    command = shlex.join([sys.executable, "-m", "orr_drake.learning.train", *given])
    commit = git_commit()  # the code the run starts from (the tree may move on while it runs)
    if args.method == "dqn_slam":
        from orr_drake.learning.dqn import train_dqn

        if args.demo_episodes < 0:
            ap.error(f"--demo-episodes must be >= 0, got {args.demo_episodes}")
        train_dqn(args.scenario or "indoor_dynamic", args.steps, args.seed, args.out, args.demo_episodes,
                  command=command, checkpoint_every=args.checkpoint_every, resume=not args.no_resume)
        return 0
    env_kwargs = {"scenario": args.scenario} if args.scenario else {}
    if args.progress_weight is not None:
        env_kwargs["progress_weight"] = args.progress_weight
    if args.relation_shaping is not None:
        env_kwargs["relation_shaping"] = args.relation_shaping
    if args.clearance_weight is not None:
        if not (np.isfinite(args.clearance_weight) and args.clearance_weight >= 0):
            ap.error(f"--clearance-weight must be a finite number >= 0, got {args.clearance_weight}")
        env_kwargs["clearance_weight"] = args.clearance_weight
    if args.clearance_margin is not None:
        if not (np.isfinite(args.clearance_margin) and args.clearance_margin > 0):
            ap.error(f"--clearance-margin must be a finite number > 0, got {args.clearance_margin}")
        if args.clearance_weight is None:
            ap.error("--clearance-margin needs --clearance-weight")
        env_kwargs["clearance_margin"] = args.clearance_margin
    if args.clearance_shaping is not None:
        if args.clearance_weight is None:
            ap.error("--clearance-shaping needs --clearance-weight")
        env_kwargs["clearance_shaping"] = args.clearance_shaping
    if args.scan_near_scale is not None:
        if not (np.isfinite(args.scan_near_scale) and args.scan_near_scale >= 0):
            ap.error(f"--scan-near-scale must be a finite number >= 0 (m), got {args.scan_near_scale}")
        env_kwargs["scan_near_scale"] = args.scan_near_scale
    if args.lambda_r is not None:
        if args.method != "orr":
            ap.error(f"--lambda-r weighs eq 8's relation reward, which only 'orr' has "
                     f"(got --method {args.method})")
        if not (np.isfinite(args.lambda_r) and args.lambda_r >= 0):
            ap.error(f"--lambda-r must be a finite number >= 0, got {args.lambda_r}")
        env_kwargs["lambda_r"] = args.lambda_r
    init_policy, extra = None, None
    if args.init_policy is not None:
        if args.dagger_rounds > 0:
            ap.error("--init-policy and --dagger-rounds both give the starting weights; pass one")
        if not Path(args.init_policy).is_file():
            ap.error(f"--init-policy: no policy checkpoint at '{args.init_policy}'")
        init_policy, extra = Path(args.init_policy), {"init_policy": str(args.init_policy)}
    if args.dagger_rounds > 0:
        init_policy, extra = _dagger_stage(args, env_kwargs)
    imitation = None
    if args.imitation_floor != 0.0 and args.imitation_coef == 0.0:
        ap.error("--imitation-floor needs --imitation-coef (the imitation phase is off without it)")
    if args.imitation_coef != 0.0:
        if not (math.isfinite(args.imitation_coef) and args.imitation_coef > 0):
            ap.error(f"--imitation-coef must be a finite number >= 0, got {args.imitation_coef}")
        if args.imitation_decay_steps < 1:
            ap.error(f"--imitation-decay-steps must be >= 1, got {args.imitation_decay_steps}")
        if not (math.isfinite(args.imitation_floor) and 0.0 <= args.imitation_floor <= args.imitation_coef):
            ap.error(f"--imitation-floor must be a finite number in [0, --imitation-coef], "
                     f"got {args.imitation_floor}")
        imitation = ImitationRegularizer(args.imitation_coef, args.imitation_decay_steps,
                                         batch_size=args.batch_size, floor=args.imitation_floor)
        env_kwargs["expert"] = True
    if not (math.isfinite(args.critic_lr_scale) and args.critic_lr_scale > 0):
        ap.error(f"--critic-lr-scale must be a finite number > 0, got {args.critic_lr_scale}")
    if not (math.isfinite(args.gamma) and 0.0 < args.gamma <= 1.0):
        ap.error(f"--gamma must be in (0, 1], got {args.gamma}")
    if args.gamma != 0.99 and args.method == "orr":
        env_kwargs["shaping_gamma"] = args.gamma
    for name in ("lr0", "eps0", "target_kl"):
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and value >= (1e-12 if name != "eps0" else 0.0)):
            ap.error(f"--{name.replace('_', '-')} must be a finite number "
                     f"{'>= 0' if name == 'eps0' else '> 0'}, got {value}")
    note = rounding_note(args.steps, args.n_steps, args.n_envs)
    if note:
        print(note)
    if (args.n_steps * args.n_envs) % args.batch_size:
        ap.error(f"--batch-size {args.batch_size} must divide --n-steps x --n-envs "
                 f"({args.n_steps} x {args.n_envs} = {args.n_steps * args.n_envs}), or PPO drops samples")
    train(args.env, args.method, args.steps, args.seed, args.out, args.n_envs, graph=args.graph,
          n_steps=args.n_steps, batch_size=args.batch_size, n_epochs=args.n_epochs,
          checkpoint_every=args.checkpoint_every, snapshot_every=args.snapshot_every, lr0=args.lr0,
          eps0=args.eps0, gamma=args.gamma,
          critic=args.critic, critic_warmup=args.critic_warmup, critic_lr_scale=args.critic_lr_scale,
          update_threads=args.update_threads, imitation=imitation,
          lr_anneal_steps=args.steps if args.lr_anneal else 0,
          ppo_kwargs={"target_kl": args.target_kl} if args.target_kl is not None else None,
          env_kwargs=env_kwargs, resume=not args.no_resume, progress=not args.no_progress,
          command=command, init_policy=init_policy, extra_metadata={**(extra or {}), "git_commit": commit})
    return 0


def _dagger_stage(args: argparse.Namespace, env_kwargs: dict[str, Any]) -> tuple[Path, dict[str, Any]]:
    """Run (or reuse, when already complete) the DAgger warm start into ``OUT/imitation``."""

    from orr_drake.learning.env import OrrNavEnv
    from orr_drake.learning.imitation import DaggerConfig, run_dagger

    out = Path(args.out) / "imitation"
    record_path = out / "imitation.json"
    cfg = DaggerConfig(iterations=args.dagger_rounds, episodes=args.dagger_episodes,
                       grad_steps=args.dagger_grad_steps)
    kwargs = {**METHOD_ENV_KWARGS[args.method], **env_kwargs}
    if not args.no_resume and record_path.is_file():
        record = json.loads(record_path.read_text())
        if record.get("config") == dataclasses_asdict(cfg) and (out / "policy.pt").is_file():
            print(f"reusing the DAgger warm start in {out}")
            return out / "policy.pt", {"imitation": record}
    sizes = space_sizes(OrrNavEnv(**kwargs).observation_space)
    config = policy_config_for(args.method, sizes, args.graph, observation=observation_contract(kwargs))
    record = run_dagger(config, kwargs, out, args.seed, cfg, workers=args.n_envs)
    write_json_atomic(record_path, record)
    return out / "policy.pt", {"imitation": record}


if __name__ == "__main__":
    raise SystemExit(main())
