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

import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from orr_drake.fileio import atomic_torch_save, write_json_atomic
from orr_drake.learning.env import OrrNavEnv
from orr_drake.policy.dqn import ACTIONS, DQN_FORMAT, MAP_CELL, MAP_SIZE, MapFeatures, nearest_action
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


def train_dqn(scenario: str, steps: int, seed: int, out_dir: str | Path, demo_episodes: int = 40,
              command: str | None = None, progress: bool = True) -> dict[str, Any]:
    """Demonstrations into the replay buffer, then SB3 DQN for ``steps`` env steps; writes
    ``policy.pt`` and ``metadata.json`` into ``out_dir`` and returns the metadata."""
    from stable_baselines3 import DQN

    from orr_drake.learning.imitation import imitation_seeds

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    commit = git_commit()  # at the start: the tree may move on while it trains
    t0 = time.perf_counter()
    demo_env = DqnSlamEnv(scenario=scenario, expert=True)
    demos = collect_demonstrations(demo_env, imitation_seeds(seed, 0, demo_episodes)) if demo_episodes else []
    t_demo = time.perf_counter() - t0
    env = DqnSlamEnv(scenario=scenario, seed=seed)
    model = DQN("MultiInputPolicy", env, learning_rate=5e-4, buffer_size=max(200_000, len(demos) + steps),
                learning_starts=0 if demos else 1000, batch_size=64, gamma=0.99, train_freq=4,
                target_update_interval=2000, exploration_fraction=0.2, exploration_initial_eps=0.3,
                exploration_final_eps=0.02, seed=seed, device="cpu",
                policy_kwargs={"features_extractor_class": MapFeatures, "net_arch": [128, 128]})
    for obs, a, r, nxt, term, info in demos:
        model.replay_buffer.add({k: v[None] for k, v in obs.items()}, {k: v[None] for k, v in nxt.items()},
                                np.array([a]), np.array([r], dtype=np.float32), np.array([term]), [info])
    if demos:
        # Fit the demonstrations first (as many gradient steps as there are demo transitions / 4).
        model._setup_learn(0)
        model.train(gradient_steps=max(len(demos) // 4, 1), batch_size=64)
    if steps > 0:
        model.learn(steps, progress_bar=False)
    wall = time.perf_counter() - t0
    config = {"robot_dim": int(env.observation_space["robot"].shape[0]), "n_actions": len(ACTIONS),
              "net_arch": [128, 128], "actions": ACTIONS.tolist()}
    save_dqn_policy(out / "policy.pt", model.q_net, config)
    meta = {"method": "dqn_slam", "scenario": scenario, "steps": int(steps), "seed": seed,
            "demo_episodes": demo_episodes, "demo_transitions": len(demos), "demo_time_s": round(t_demo, 1),
            "dqn_time_s": round(wall - t_demo, 1), "wall_time_s": round(wall, 1),
            "git_commit": commit, "command": command, "torch": torch.__version__}
    write_json_atomic(out / "metadata.json", meta)
    print("dqn_slam training summary: " + ", ".join(f"{k}={v}" for k, v in meta.items()), flush=True)
    return meta


__all__ = ["DqnSlamEnv", "collect_demonstrations", "save_dqn_policy", "train_dqn"]
