"""The ``dqn_slam`` baseline's deployed policy: its actions, its Q-network, its checkpoint.

The agent sees a ``MAP_SIZE`` × ``MAP_SIZE`` crop (``MAP_CELL`` m a cell) of the online
occupancy map around itself and the robot vector of the other methods, and picks one of
``ACTIONS`` (3 speeds × 5 turn rates, in the normalised units of the action map).
``DqnPolicySystem`` runs the greedy action in a diagram; training lives in
``orr_drake.learning.dqn``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from pydrake.systems.framework import BasicVector, Context, LeafSystem
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from orr_drake.errors import OrrError
from orr_drake.policy.observation import action_to_velocity
from orr_drake.timing import timed

DQN_FORMAT = "orr_drake.dqn/1"
MAP_SIZE = 32
MAP_CELL = 0.2
#: (v / v_max, ω / ω_max) of each discrete action.
ACTIONS = np.array([(v, w) for v in (0.0, 0.5, 1.0) for w in (-1.0, -0.5, 0.0, 0.5, 1.0)], dtype=np.float32)


def nearest_action(a: np.ndarray) -> int:
    """Index of the discrete action closest to the normalised command ``a``."""
    return int(np.argmin(np.sum((ACTIONS - np.asarray(a, dtype=np.float32)) ** 2, axis=1)))


class MapFeatures(BaseFeaturesExtractor):
    """A small CNN over the map crop, concatenated with the robot vector."""

    def __init__(self, observation_space: spaces.Dict, features_dim: int = 128) -> None:
        robot_dim = int(np.prod(observation_space["robot"].shape))
        super().__init__(observation_space, features_dim=features_dim + robot_dim)
        self.cnn = nn.Sequential(
            nn.Conv2d(1, 16, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(16, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 32, 3, stride=2, padding=1), nn.ReLU(), nn.Flatten())
        with torch.no_grad():
            n = self.cnn(torch.zeros(1, *observation_space["map"].shape)).shape[1]
        self.head = nn.Sequential(nn.Linear(n, features_dim), nn.ReLU())

    def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        return torch.cat([self.head(self.cnn(obs["map"])), obs["robot"].flatten(1)], dim=1)


def build_q_net(config: dict[str, Any]) -> nn.Module:
    from stable_baselines3.dqn.policies import QNetwork

    obs_space = spaces.Dict({
        "map": spaces.Box(0.0, 1.0, (1, MAP_SIZE, MAP_SIZE), dtype=np.float32),
        "robot": spaces.Box(-np.inf, np.inf, (int(config["robot_dim"]),), dtype=np.float32),
    })
    feats = MapFeatures(obs_space)
    return QNetwork(obs_space, spaces.Discrete(int(config["n_actions"])), feats, feats.features_dim,
                    net_arch=list(config.get("net_arch", [128, 128])))


def load_dqn_policy(path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    """Load a DQN ``policy.pt`` (``weights_only=True``); one-line OrrError on any mismatch."""
    path = Path(path)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # any unreadable file is the same user error
        raise OrrError(f"{path}: cannot read DQN policy checkpoint ({type(e).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != DQN_FORMAT:
        raise OrrError(f"{path}: not a dqn_slam policy checkpoint (expected format {DQN_FORMAT!r})")
    config = payload["config"]
    q = build_q_net(config)
    try:
        q.load_state_dict(payload["state_dict"], strict=True)
    except RuntimeError as e:
        raise OrrError(f"{path}: field 'state_dict' does not fit the Q-network "
                       f"({str(e).splitlines()[0]})") from None
    q.eval()
    return q, config


class DqnPolicySystem(LeafSystem):
    """Greedy action of a dqn_slam Q-network, as ``[v, w]`` (the env's action scaling).

    Input ports: ``robot`` (8), ``local_map`` (32·32). Output: ``policy_command`` (2).
    """

    def __init__(self, checkpoint_path: str | Path, v_min: float, v_max: float, w_max: float) -> None:
        super().__init__()
        self._q, self.config = load_dqn_policy(checkpoint_path)
        self._actions = np.asarray(self.config.get("actions", ACTIONS.tolist()), dtype=float)
        self._map = MAP_SIZE
        self._limits = (float(v_min), float(v_max), float(w_max))
        self._scale = action_to_velocity
        self._robot = self.DeclareVectorInputPort("robot", int(self.config["robot_dim"]))
        self._local = self.DeclareVectorInputPort("local_map", MAP_SIZE * MAP_SIZE)
        self.DeclareVectorOutputPort("policy_command", 2, self._calc)

    def action_index(self, robot: np.ndarray, local_map: np.ndarray) -> int:
        """argmax_a Q(s, a) (ties: the lowest index)."""
        with torch.inference_mode():
            obs = {"robot": torch.as_tensor(np.nan_to_num(robot), dtype=torch.float32)[None],
                   "map": torch.as_tensor(np.nan_to_num(local_map, nan=1.0), dtype=torch.float32)
                   .reshape(1, 1, self._map, self._map)}
            return int(torch.argmax(self._q(obs), dim=1)[0])

    @timed("policy")
    def _calc(self, context: Context, output: BasicVector) -> None:
        k = self.action_index(np.asarray(self._robot.Eval(context)), np.asarray(self._local.Eval(context)))
        output.SetFromVector(self._scale(self._actions[k], *self._limits))


__all__ = ["ACTIONS", "DQN_FORMAT", "MAP_CELL", "MAP_SIZE", "DqnPolicySystem", "MapFeatures", "build_q_net",
           "load_dqn_policy", "nearest_action"]
