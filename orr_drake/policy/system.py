"""The trained navigation policy (§3.3, eq 9) as a Drake LeafSystem.

Ports (observation entries as ``build_observation`` makes them, see ``orr_drake.policy.observation``):

* ``robot`` (8): ``[goal_x, goal_y, goal_dist, wp_x, wp_y, v, w, time_fraction]``.
* ``scan`` (scan_beams): normalised LiDAR ranges.
* ``graph_obs`` (abstract): a dict with ``nodes (max_nodes, 9)``, ``adjacency
  (max_nodes, max_nodes)`` and ``mask (max_nodes,)`` — what
  ``orr_drake.policy.observation.graph_observation`` returns, as a dict. It may stay unconnected
  for a policy without a graph branch (no-ORR), which then never reads it.
* output ``policy_command`` (2): ``[v, w]``, the actor's deterministic mean μ_a(S)
  clipped to [-1, 1] and scaled exactly as the env scales actions
  (``v = clip(a0 v_max, v_min, v_max)``, ``w = a1 w_max``).

The output is computed from the current inputs (direct feedthrough, no state), so the
policy adds no tick of delay to the sensor → wheel chain (docs/design.md, timing).
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, LeafSystem

from orr_drake.errors import OrrError
from orr_drake.objects import finite
from orr_drake.policy.checkpoint import load_policy
from orr_drake.policy.observation import OBS_KEYS, action_to_velocity
from orr_drake.timing import timed


def trained_relation_features(config: dict[str, Any]) -> bool:
    """Whether a policy trained on graph observations with the relation features on (every
    tracked object a node) or off (only the robot and goal rows, adjacency 0), from its
    ``policy.pt`` config: ``config["relation_features"]`` where the file says, else what
    ``orr-nav train`` gives its method's environment (``learning.train.METHOD_ENV_KWARGS``):
    off for the stock MLP of ``ppo`` (which still reads those entries, flattened), the
    network's own ``features_kwargs.relation`` for the ``orr`` network (on for ``orr``, off
    for ``no_orr``)."""
    if "relation_features" in config:
        return bool(config["relation_features"])
    if config.get("policy") == "mlp":
        return False
    return bool(config.get("features_kwargs", {}).get("relation", True))


def trained_scan_near_scale(config: dict[str, Any]) -> float:
    """The scan encoding a policy trained with (``policy.observation.scan_encoding``), from
    its ``policy.pt`` config: ``config["observation"]["scan_near_scale"]`` where the file
    says, else 0 (ranges / the LiDAR's range, every policy written before the option)."""
    return float(config.get("observation", {}).get("scan_near_scale", 0.0))


class _ActorMean(torch.nn.Module):
    """μ_a(S) of an SB3 actor-critic policy from the observation tensors in ``OBS_KEYS``
    order (what ``policy.get_distribution(obs).mode()`` gives, without SB3's dispatch)."""

    def __init__(self, policy: torch.nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, robot: torch.Tensor, scan: torch.Tensor, nodes: torch.Tensor,
                adjacency: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        obs = {"robot": robot, "scan": scan, "nodes": nodes, "adjacency": adjacency, "mask": mask}
        p = self.policy
        features = p.extract_features(obs, p.pi_features_extractor)
        return p.action_net(p.mlp_extractor.forward_actor(features))


def _compile_actor(policy: torch.nn.Module, example: list[torch.Tensor]) -> torch.nn.Module:
    """``_ActorMean`` traced and frozen for inference; the eager module if tracing fails."""
    import warnings

    eager = _ActorMean(policy).eval()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # TorchScript's deprecation and tracer notices
            traced = torch.jit.trace(eager, tuple(example), check_trace=False)
            return torch.jit.optimize_for_inference(torch.jit.freeze(traced.eval()))
    except Exception:  # an exotic network that does not trace still runs, only slower
        return eager


#: Networks by (the checkpoint's SHA-256, trace): ``[policy, config, traced or None]``.
#: An evaluation builds a diagram per episode, and loading plus tracing cost ~0.47 s of each
#: (``benchmarks/policy_load.py``, this project's 2-core VM); a traced actor is a pure
#: function of its inputs, so a reused one gives a fresh one's bits (tests/test_policy.py).
#: The oldest goes past ``_NETWORKS_MAX``.
_NETWORKS: OrderedDict[tuple[str, bool], list[Any]] = OrderedDict()
_NETWORKS_MAX = 4


def _network_entry(path: Path, trace: bool) -> list[Any]:
    """The cached ``[policy, config, traced]`` of the checkpoint at ``path``."""
    try:
        key = (hashlib.sha256(path.read_bytes()).hexdigest(), trace)
    except OSError:
        key = None  # unreadable: load_policy raises the one-line error
    if key is not None and key in _NETWORKS:
        _NETWORKS.move_to_end(key)
        return _NETWORKS[key]
    policy, config = load_policy(path, init_weights=False)  # every weight is loaded
    entry = [policy, config, None]
    if key is not None:
        _NETWORKS[key] = entry
        while len(_NETWORKS) > _NETWORKS_MAX:
            _NETWORKS.popitem(last=False)
    return entry


class PolicySystem(LeafSystem):
    """Deterministic action of a ``policy.pt`` checkpoint written by ``learning.train``.

    Args:
        checkpoint_path: the ``policy.pt`` file. A file that does not fit the network it
            describes raises ``OrrError`` with one line naming the file and the mismatch.
        v_min, v_max, w_max: the robot's limits (``RobotConfig``), as the env uses them.
        threads: torch intra-op threads for the forward pass (1: deterministic and fast
            for a single sample).
        trace: run the actor mean as a frozen TorchScript trace (built at the first tick of
            the first system of this file in the process, then shared):
            about 2x faster for one sample than eager PyTorch, which spends most of a
            forward pass of this small network in Python dispatch. It agrees with the eager
            network to ~1e-8, not bit for bit; either is deterministic run to run.
    """

    def __init__(self, checkpoint_path: str | Path, v_min: float = -0.3, v_max: float = 1.0,
                 w_max: float = 1.5, threads: int | None = 1, trace: bool = True) -> None:
        super().__init__()
        self._trace = bool(trace)
        self._path = Path(checkpoint_path)
        # Shared with every PolicySystem of the same file in this process (never mutated).
        self._network = _network_entry(self._path, self._trace)
        self._policy, self.config = self._network[0], self._network[1]
        if threads:
            torch.set_num_threads(threads)
        sizes = self.config["sizes"]
        self._n, self._f = int(sizes["max_nodes"]), int(sizes["node_dim"])
        fkw = self.config.get("features_kwargs", {})
        # The stock MLP policy (method "ppo") flattens every entry, so it needs the graph too.
        self.needs_graph = self.config["policy"] == "mlp" or bool(fkw.get("relation", True))
        #: What the graph entries held when the policy trained (``trained_relation_features``):
        #: the observation builder in front of this system must make the same.
        self.relation_features = trained_relation_features(self.config)
        #: The scan encoding it trained with (``trained_scan_near_scale``), likewise.
        self.scan_near_scale = trained_scan_near_scale(self.config)
        # The shared action map (policy.observation), so the diagram and training scale actions alike.
        self._scale = action_to_velocity
        self._limits = (float(v_min), float(v_max), float(w_max))
        self._robot = self.DeclareVectorInputPort("robot", int(sizes["robot_dim"]))
        self._scan = self.DeclareVectorInputPort("scan", int(sizes["scan_beams"]))
        self._graph = self.DeclareAbstractInputPort("graph_obs", AbstractValue.Make(self.empty_graph_obs()))
        self.DeclareVectorOutputPort("policy_command", 2, self._calc)

    @property
    def path(self) -> Path:
        """The checkpoint file this system runs."""
        return self._path

    def empty_graph_obs(self) -> dict[str, np.ndarray]:
        """An all-padding graph observation (the model value of ``graph_obs``)."""
        n, f = self._n, self._f
        return {"nodes": np.zeros((n, f), np.float32), "adjacency": np.zeros((n, n), np.float32),
                "mask": np.zeros(n, np.float32)}

    def observation(self, context: Context) -> dict[str, np.ndarray]:
        """The observation dict the policy sees (non-finite entries → 0, as the env does)."""
        obs: dict[str, Any] = {"robot": self._robot.Eval(context), "scan": self._scan.Eval(context)}
        if self.needs_graph:
            if not self._graph.HasValue(context):
                raise OrrError(f"{self._path}: policy needs the 'graph_obs' input, which is not connected")
            g = self._graph.Eval(context)
            obs.update(nodes=g["nodes"], adjacency=g["adjacency"], mask=g["mask"])
        else:
            obs.update(self.empty_graph_obs())
        return {k: finite(np.asarray(v, dtype=np.float32)) for k, v in obs.items()}

    def action(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """μ_a(S) of eq 9 for one observation, clipped to the action box [-1, 1]²."""
        with torch.inference_mode():
            t = [torch.as_tensor(obs[k]).unsqueeze(0) for k in OBS_KEYS]
            fast = self._network[2]
            if fast is None:  # the first action of this network in the process
                fast = _compile_actor(self._policy, t) if self._trace else _ActorMean(self._policy)
                self._network[2] = fast
            mean = fast(*t)
        return np.clip(mean.squeeze(0).numpy().astype(float), -1.0, 1.0)

    @timed("policy")
    def _calc(self, context: Context, output: BasicVector) -> None:
        action = self.action(self.observation(context))
        if not np.all(np.isfinite(action)):
            # A broken network output stays invalid, so the arbiter hands over (the action
            # map alone would turn NaN into a plausible "stand still").
            output.SetFromVector([np.nan, np.nan])
            return
        output.SetFromVector(self._scale(action, *self._limits))
