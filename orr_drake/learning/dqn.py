"""The DQN+SLAM baseline of §4.1: DQN over discrete (v, ω) on an online occupancy map.

* Map: ``systems.mapping.OccupancyMapper`` builds a log-odds grid online from LiDAR and
  the EKF pose (odometry + IMU + LiDAR); the agent sees a 32 × 32 crop at 0.2 m around
  itself (6.4 m square, heading-aligned) and the robot vector of the other methods
  (goal and next global waypoint in its frame, its velocity, elapsed time).
* Actions: ``orr_drake.policy.dqn.ACTIONS``, 3 speeds × 5 turn rates in the normalised units of OrrNav.
* Reward: eq 7 only (no relation term: the baseline has no relation module).
* Training: stable-baselines3 DQN. Like ``orr``'s DAgger warm start, the replay buffer is
  first filled with demonstrations of the ``classical`` planner (its command snapped to
  the nearest action), the DQfD recipe without its margin loss; then plain DQN.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import nn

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
from orr_drake.learning.env import OrrNavEnv
from orr_drake.policy.dqn import (
    ACTIONS,
    DQN_FORMAT,
    MAP_CELL,
    MAP_SIZE,
    MapFeatures,
    load_dqn_policy,
    nearest_action,
)
from orr_drake.provenance import git_commit
from orr_drake.systems.lidar import beam_angles
from orr_drake.systems.mapping import OccupancyMapper


class DqnSlamEnv(gym.Env):
    """OrrNav with the occupancy map in the observation and discrete actions.

    Observation ``Dict(map=(1, 32, 32) in [0, 1], robot=(8,))``; action ``Discrete(15)``.
    Other arguments go to ``OrrNavEnv`` (reward defaults to ``"base"``, eq 7).
    """

    metadata = {"render_modes": []}

    def __init__(self, **kwargs: Any) -> None:
        super().__init__()
        kwargs.setdefault("reward", "base")
        kwargs.setdefault("relation_features", False)
        self.inner = _MappingEnv(**kwargs)
        self.observation_space = spaces.Dict({
            "map": spaces.Box(0.0, 1.0, (1, MAP_SIZE, MAP_SIZE), dtype=np.float32),
            "robot": self.inner.observation_space["robot"],
        })
        self.action_space = spaces.Discrete(len(ACTIONS))

    def _obs(self, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        crop = np.asarray(self.inner.local_map(), dtype=np.float32).reshape(1, MAP_SIZE, MAP_SIZE)
        return {"map": np.clip(np.nan_to_num(crop, nan=1.0), 0.0, 1.0), "robot": obs["robot"]}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """As ``OrrNavEnv.reset``."""
        super().reset(seed=seed)
        obs, info = self.inner.reset(seed=seed, options=options)
        return self._obs(obs), info

    def step(self, action: int):
        """Apply discrete action ``action`` for one control period."""
        a = ACTIONS[int(action)]
        obs, reward, term, trunc, info = self.inner.step(a)
        return self._obs(obs), reward, term, trunc, info


class _MappingEnv(OrrNavEnv):
    """OrrNavEnv whose diagram also runs the occupancy mapper."""

    def _add_systems(self, builder, layout, systems, perception) -> list[str]:
        lidar = self.cfg.sensors.lidar
        mapper = builder.AddNamedSystem("mapper", OccupancyMapper(
            layout.size, beam_angles(lidar), lidar.range_max, dt=self.dt, crop_size=MAP_SIZE,
            crop_cell=MAP_CELL))
        builder.Connect(perception["estimator"].GetOutputPort("pose_estimate"),
                        mapper.GetInputPort("pose_estimate"))
        builder.Connect(systems["lidar"].GetOutputPort("scan"), mapper.GetInputPort("scan"))
        builder.ExportOutput(mapper.GetOutputPort("local_map"), "local_map")
        return ["local_map"]

    def local_map(self) -> np.ndarray:
        """The mapper's current crop (flattened)."""
        return np.asarray(self._ports["local_map"].Eval(self._ctx))


def save_dqn_policy(path: str | Path, q_net: nn.Module, config: dict[str, Any]) -> None:
    """Write the Q-network (``{"format", "config", "state_dict"}``) atomically."""
    path = Path(path)
    payload = {"format": DQN_FORMAT, "config": config,
               "state_dict": {k: v.detach().cpu().clone() for k, v in q_net.state_dict().items()}}
    atomic_torch_save(payload, path)


def export_dqn_checkpoint_policy(checkpoint: str | Path, out: str | Path, like: str | Path) -> dict[str, Any]:
    """Write the Q-network of a DQN training checkpoint (``dqn_<steps>_steps.pt``) as a
    ``policy.pt`` with the network config of ``like`` (a ``policy.pt`` of the same run: the
    checkpoint holds the weights, not the config), checked by loading it back. Returns
    ``{"steps", "wall_time_s"}`` of the checkpoint (DQN's wall so far)."""
    payload = read_checkpoint(checkpoint, DQN_CHECKPOINT_FORMAT, "DQN checkpoint", required=("q_net",))
    _, config = load_dqn_policy(like)
    atomic_torch_save({"format": DQN_FORMAT, "config": config, "state_dict": payload["q_net"]}, Path(out))
    load_dqn_policy(out)  # the network ``like`` describes must accept the weights
    return {"steps": int(payload.get("num_timesteps", 0)),
            "wall_time_s": float(payload.get("wall_time_s", 0.0))}


def collect_demonstrations(env: DqnSlamEnv, episode_seeds: list[int]) -> list[tuple]:
    """``(obs, action, reward, next_obs, terminated, info)`` of the classical expert driving,
    its commands snapped to ``ACTIONS``; the expert sees what happens after its snapped actions."""
    out = []
    for s in episode_seeds:
        obs, info = env.reset(options={"episode_seed": s})
        while True:
            a = nearest_action(info["expert_action"])
            nxt, r, term, trunc, info = env.step(a)
            out.append((obs, a, r, nxt, term, info))
            obs = nxt
            if term or trunc:
                break
    return out


#: DQN training checkpoints: tensors and plain values only, read with ``weights_only=True``.
DQN_CHECKPOINT_FORMAT = "orr_drake.dqn_checkpoint/1"
#: SB3 DQN's settings of this baseline (a resumed run must use the same).
DQN_SETTINGS = {"learning_rate": 5e-4, "batch_size": 64, "gamma": 0.99, "train_freq": 4,
                "target_update_interval": 2000, "exploration_fraction": 0.2,
                "exploration_initial_eps": 0.3, "exploration_final_eps": 0.02}
#: Replay transitions kept beyond the demonstrations (about 1.6 GB of map crops).
REPLAY_CAP = 200_000


def _dqn_model(env: gym.Env, steps: int, n_demos: int, seed: int):
    from stable_baselines3 import DQN

    # Room for every transition up to REPLAY_CAP beyond the demonstrations (a map crop is 4 kB,
    # twice per transition): a longer run's oldest transitions, demonstrations first, age out.
    buffer_size = min(max(REPLAY_CAP, n_demos + steps), n_demos + REPLAY_CAP)
    return DQN("MultiInputPolicy", env, buffer_size=buffer_size, learning_starts=0 if n_demos else 1000,
               seed=seed, device="cpu", **DQN_SETTINGS,
               policy_kwargs={"features_extractor_class": MapFeatures, "net_arch": [128, 128]})


def save_dqn_checkpoint(path: Path, model: Any, settings: dict[str, Any], wall_time_s: float) -> None:
    """The run's resumable state: both Q-networks, the optimizer, SB3's step, call and
    update counters (the exploration schedule and the target-network period follow from
    them), the run's settings and its training wall so far. Not the replay buffer (200k
    map crops, hundreds of MB): a resumed run refills it with the same demonstrations."""
    payload = {"format": DQN_CHECKPOINT_FORMAT, "settings": settings, "wall_time_s": float(wall_time_s),
               "num_timesteps": int(model.num_timesteps), "n_calls": int(model._n_calls),
               "n_updates": int(model._n_updates),
               "q_net": {k: v.detach().cpu().clone() for k, v in model.q_net.state_dict().items()},
               "q_net_target": {k: v.detach().cpu().clone()
                                for k, v in model.q_net_target.state_dict().items()},
               "optimizer": model.policy.optimizer.state_dict()}
    atomic_torch_save(payload, path)


def read_dqn_checkpoint(path: Path, settings: dict[str, Any]) -> dict[str, Any]:
    """``save_dqn_checkpoint``'s payload, checked before any work is done: one-line
    ``OrrError`` for an unreadable or foreign file, or one written with other settings."""
    payload = read_checkpoint(path, DQN_CHECKPOINT_FORMAT, "DQN checkpoint")
    check_resume_settings(path, payload.get("settings", {}), settings)
    return payload


def restore_dqn_checkpoint(path: Path, payload: dict[str, Any], model: Any, steps: int) -> float:
    """Load ``read_dqn_checkpoint``'s payload into a fresh ``model`` (the networks, the
    optimizer, the step, call and update counters, and ε where the schedule has it after
    that many of ``steps``); return the training wall so far."""
    try:
        model.q_net.load_state_dict(payload["q_net"], strict=True)
        model.q_net_target.load_state_dict(payload["q_net_target"], strict=True)
        model.policy.optimizer.load_state_dict(payload["optimizer"])
        model.num_timesteps = int(payload["num_timesteps"])
        model._n_calls = int(payload["n_calls"])
        model._n_updates = int(payload["n_updates"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        raise OrrError(f"{path}: malformed DQN checkpoint ({type(e).__name__})") from None
    # SB3 sets ε after each step from the progress; the first resumed step needs it already.
    model.exploration_rate = model.exploration_schedule(1.0 - model.num_timesteps / max(steps, 1))
    return float(payload.get("wall_time_s", 0.0))


class _DqnCheckpoints:
    """An SB3 callback (built lazily: SB3 is imported inside ``train_dqn``) writing
    ``DIR/dqn_<steps>_steps.pt`` once ``every`` env steps have passed, at the start of a
    rollout (``train_freq`` steps): the last rollout's transitions are stored and its
    gradient step taken, so SB3's call counter equals the step count and a resume continues
    at that boundary. After a SIGINT / SIGTERM it stops at the first step of the next
    rollout, which is discarded and not counted, with a checkpoint at the boundary (as
    ``learning.train.StopOnSignal`` does for PPO); and at the end of training."""

    @staticmethod
    def make(every: int, directory: Path, settings: dict[str, Any], wall_prior: float):
        from stable_baselines3.common.callbacks import BaseCallback

        class Callback(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.signals = StopSignals()
                self.last = -1
                self.t0 = time.perf_counter()

            def wall(self) -> float:
                return wall_prior + time.perf_counter() - self.t0

            def save(self) -> None:
                if self.model.num_timesteps != self.last:
                    save_dqn_checkpoint(directory / f"dqn_{self.model.num_timesteps}_steps.pt", self.model,
                                        settings, self.wall())
                    self.last = self.model.num_timesteps

            def _on_training_start(self) -> None:
                self.last = self.model.num_timesteps
                self.t0 = time.perf_counter()
                self.signals.install()

            def _on_rollout_start(self) -> None:
                if self.model.num_timesteps - self.last >= every:
                    self.save()

            def _on_step(self) -> bool:
                if self.signals.signum is None or self.locals.get("num_collected_steps") != 1:
                    return True
                self.model.num_timesteps -= self.model.n_envs  # this step is not stored: not counted
                self.save()
                return False

            def _on_training_end(self) -> None:
                self.save()
                self.signals.restore()

        return Callback()


def train_dqn(scenario: str, steps: int, seed: int, out_dir: str | Path, demo_episodes: int = 40,
              command: str | None = None, progress: bool = True, checkpoint_every: int = 10_000,
              resume: bool = True) -> dict[str, Any]:
    """Demonstrations into the replay buffer, then SB3 DQN up to ``steps`` env steps in all;
    writes ``policy.pt`` and ``metadata.json`` into ``out_dir`` and returns the metadata.

    Every ``checkpoint_every`` steps, ``OUT/checkpoints/dqn_<steps>_steps.pt``
    (``save_dqn_checkpoint``, at a rollout boundary); with ``resume`` a rerun with the same
    settings (``steps`` among them: ε's schedule spans them) continues from the latest one:
    the same networks, optimizer, counters and ε, the replay buffer refilled with the same
    demonstrations (the agent's own earlier transitions are not kept), its env on new
    episode seeds. SIGINT / SIGTERM stop it with a checkpoint (``Stopped``)."""
    from orr_drake.learning.imitation import imitation_seeds

    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every < 1:
        raise OrrError(f"--checkpoint-every: expected an integer >= 1, got {checkpoint_every!r}")
    out = Path(out_dir)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    commit = git_commit()  # at the start: the tree may move on while it trains
    settings = {**DQN_SETTINGS, "scenario": scenario, "seed": int(seed), "demo_episodes": int(demo_episodes),
                "steps": int(steps)}
    ckpt = latest_checkpoint(out / "checkpoints", prefix="dqn") if resume else None
    payload = read_dqn_checkpoint(ckpt, settings) if ckpt is not None else None  # before any work
    t0 = time.perf_counter()
    demo_env = DqnSlamEnv(scenario=scenario, expert=True)
    demos = collect_demonstrations(demo_env, imitation_seeds(seed, 0, demo_episodes)) if demo_episodes else []
    t_demo = time.perf_counter() - t0
    env_seed = seed if ckpt is None else seed + RESUME_SEED_OFFSET + checkpoint_steps(ckpt)
    env = DqnSlamEnv(scenario=scenario, seed=env_seed)
    model = _dqn_model(env, steps, len(demos), seed)
    for obs, a, r, nxt, term, info in demos:
        model.replay_buffer.add({k: v[None] for k, v in obs.items()}, {k: v[None] for k, v in nxt.items()},
                                np.array([a]), np.array([r], dtype=np.float32), np.array([term]), [info])
    wall_prior = 0.0
    if ckpt is not None:
        wall_prior = restore_dqn_checkpoint(ckpt, payload, model, steps)
        # SB3 seeded the env with the run's seed when it built the model: a resumed part
        # would meet the first part's episodes again.
        model.set_random_seed(env_seed)
        print(f"resuming from {ckpt} at {model.num_timesteps} steps")
    elif demos:
        # Fit the demonstrations first (as many gradient steps as there are demo transitions / 4).
        model._setup_learn(0)
        model.train(gradient_steps=max(len(demos) // 4, 1), batch_size=64)
    start = model.num_timesteps
    callback = _DqnCheckpoints.make(checkpoint_every, out / "checkpoints", settings, wall_prior)
    if steps > start:
        try:
            # A fresh run resets its counters and env as before checkpoints existed.
            model.learn(steps - start, progress_bar=False, reset_num_timesteps=ckpt is None,
                        callback=callback)
        finally:
            callback.signals.restore()  # also when learn raises (SB3 then skips on_training_end)
    wall = time.perf_counter() - t0
    config = {"robot_dim": int(env.observation_space["robot"].shape[0]), "n_actions": len(ACTIONS),
              "net_arch": [128, 128], "actions": ACTIONS.tolist()}
    save_dqn_policy(out / "policy.pt", model.q_net, config)
    meta = {"method": "dqn_slam", "scenario": scenario, "steps": int(model.num_timesteps), "seed": seed,
            "demo_episodes": demo_episodes, "demo_transitions": len(demos), "demo_time_s": round(t_demo, 1),
            "dqn_time_s": round(wall - t_demo, 1), "wall_time_s": round(wall, 1),
            # DQN's learning summed over every part (demonstrations and their fit excluded).
            "dqn_wall_total_s": round(callback.wall() if steps > start else wall_prior, 1),
            "resumed_from": None if ckpt is None else str(ckpt), "env_seed": int(env_seed),
            "git_commit": commit, "command": command, "torch": torch.__version__}
    signum = callback.signals.signum
    if signum is not None:
        meta["stopped_by"] = signal.Signals(signum).name
    write_json_atomic(out / "metadata.json", meta)
    print("dqn_slam training summary: " + ", ".join(f"{k}={v}" for k, v in meta.items()), flush=True)
    if signum is not None:
        raise Stopped(f"stopped by {meta['stopped_by']} at {model.num_timesteps} steps: the checkpoint, "
                      f"policy.pt and metadata.json are in {out}; rerun the same command to resume", signum)
    return meta


__all__ = ["DQN_CHECKPOINT_FORMAT", "DqnSlamEnv", "collect_demonstrations", "export_dqn_checkpoint_policy",
           "read_dqn_checkpoint",
           "restore_dqn_checkpoint", "save_dqn_checkpoint", "save_dqn_policy", "train_dqn"]
