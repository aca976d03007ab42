"""Policy network of the paper's §3.3 (state S = [S_rob, S_env, S_rel], eq 6, eq 9).

Structure (§3.3.3, "Encoder-Decoder Structure"):

* ``ScanCNN`` — a 1D CNN over the normalised LiDAR scan extracts the spatial features
  of S_env as a short sequence of tokens.
* ``TokenTransformer`` — a small Transformer encoder over ``[robot token, scan tokens]``
  "captures global dependencies"; its robot-token output is part of S_rob and the mean of
  its scan-token outputs is S_env.
* ``GraphEncoder`` — a dense GNN over the padded relation graph (nodes, eq 2's A_ij,
  mask) followed by eq 6's readout
  ``S_rel = 1/|V| Σ_i Σ_j A_ij ReLU(W_h h_i + b_h)``. GAT (4 heads, 64 hidden, §4.2.2) is
  the paper's choice; GCN and GraphSAGE are the ablation's alternatives.
* ``OrrFeaturesExtractor`` — the SB3 features extractor producing S.
* ``OrrActorCriticPolicy`` — the decoder: an SB3 actor-critic whose Gaussian actor has
  eq 9's *state-dependent* standard deviation ``σ_a(S) = exp(W_σ S + b_σ)`` (SB3's stock
  policy has a state-independent log std), plus a floor ``σ_min`` that the adaptive
  mechanism of §3.4 (eq 10) sets as its exploration rate ε(t).

``relation=False`` removes the graph branch entirely (no S_rel): the "RL navigation without
ORR" baseline of §4.1 with otherwise the same network.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy, MultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, MlpExtractor
from torch import Tensor, nn

from orr_drake.policy.dense_layers import DenseGATConv, DenseGCNConv, DenseSAGEConv
from orr_drake.policy.observation import OBS_KEYS, observation_space

GRAPH_KINDS = ("gat", "gcn", "sage")

# Bounds on the raw log-std head: keeps exp() finite early in training when the head's
# outputs can be large, and keeps PPO's log-prob ratios well conditioned.
LOG_STD_MIN, LOG_STD_MAX = -5.0, 1.0


# --------------------------------------------------------------------------------------
# Plain functions (tested on hand-computed cases)
# --------------------------------------------------------------------------------------


def masked_adjacency(adj: Tensor, mask: Tensor) -> Tensor:
    """``A_ij · m_i · m_j``: padded nodes neither send nor receive relations, whatever the
    padding rows of the observation hold."""
    m = mask.to(adj.dtype)
    return adj * m.unsqueeze(-1) * m.unsqueeze(-2)


def eq6_readout(h: Tensor, adj: Tensor, mask: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """Eq 6 exactly: ``S_rel = 1/|V| Σ_i Σ_j A_ij · ReLU(W_h h_i + b_h)``, batched.

    Args:
        h: node embeddings ``(B, N, F)`` (the GNN's output h_i).
        adj: eq 2's relation weights ``(B, N, N)``; entries of padded nodes are ignored.
        mask: ``(B, N)``, 1 for real nodes.
        weight, bias: W_h ``(D, F)`` and b_h ``(D,)``.

    Returns:
        ``(B, D)``. Σ_j A_ij is node i's row sum, so node i's hidden vector is weighted
        by its total outgoing relation strength; |V| counts the real nodes (at least 1,
        so an empty graph gives zeros rather than NaN).
    """
    a = masked_adjacency(adj, mask)
    m = mask.to(h.dtype)
    z = F.relu(F.linear(h, weight, bias))  # (B, N, D)
    row = a.sum(dim=-1) * m  # Σ_j A_ij, (B, N)
    n_v = m.sum(dim=-1, keepdim=True).clamp(min=1.0)  # |V|
    return torch.einsum("bn,bnd->bd", row, z) / n_v


def trim_padding(nodes: Tensor, adj: Tensor, mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Drop the trailing node slots that are padding in every graph of the batch.

    Padded nodes neither send nor receive (``masked_adjacency``) and eq 6 ignores them, so
    the GNN's output is the same up to float rounding (~1e-8: the sums run over fewer
    zeros) while its cost follows the real node count: a PPO minibatch of 64 graphs with
    3–5 real nodes of 32 slots costs a third of the padded one (docs/design.md, measured
    facts). Keeps at least one slot, so an all-padding batch still has a shape.
    """
    used = torch.nonzero(mask.reshape(-1, mask.shape[-1]).ne(0).any(dim=0))
    n = int(used[-1]) + 1 if len(used) else 1
    if n == mask.shape[-1]:
        return nodes, adj, mask
    return nodes[..., :n, :], adj[..., :n, :n], mask[..., :n]


def gat_attention(conv: DenseGATConv, x: Tensor, adj: Tensor, add_loop: bool = True) -> Tensor:
    """The attention coefficients α_ij of a ``DenseGATConv`` layer, ``(B, N, N, H)``.

    ``DenseGATConv.forward`` (ours, as torch-geometric 2.8.1 defines it) has no
    ``return_attention_weights`` (torch-geometric's sparse ``GATConv`` has), so this repeats
    its computation from the layer's own parameters (``lin``, ``att_src``, ``att_dst``) in
    eval semantics (no dropout):
    ``α[b, i, j, h]`` is how much node i attends to node j in head h; rows sum to 1
    over the neighbours (self-loop included when ``add_loop``).
    """
    x = x.unsqueeze(0) if x.dim() == 2 else x
    adj = adj.unsqueeze(0) if adj.dim() == 2 else adj
    b, n, _ = x.shape
    if add_loop:
        adj = adj.clone()
        idx = torch.arange(n, device=adj.device)
        adj[:, idx, idx] = 1.0
    xh = conv.lin(x).view(b, n, conv.heads, conv.out_channels)
    a_src = (xh * conv.att_src).sum(dim=-1)  # (B, N, H)
    a_dst = (xh * conv.att_dst).sum(dim=-1)
    alpha = F.leaky_relu(a_src.unsqueeze(1) + a_dst.unsqueeze(2), conv.negative_slope)
    alpha = alpha.masked_fill(adj.unsqueeze(-1) == 0, float("-inf"))
    return alpha.softmax(dim=2)


# --------------------------------------------------------------------------------------
# Modules
# --------------------------------------------------------------------------------------


class ScanCNN(nn.Module):
    """1D CNN over the LiDAR scan (§3.3.3: "the encoder extracts the spatial features of
    S_env through a CNN"). Three stride-2 convolutions turn ``(B, beams)`` into
    ``(B, L, d_model)`` tokens (90 beams → 12 tokens), each seeing ~30° of the scan."""

    def __init__(self, beams: int, d_model: int = 64, channels: int = 32) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv1d(1, channels, kernel_size=5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv1d(channels, d_model, kernel_size=5, stride=2, padding=2),
            nn.ReLU(),
            nn.Conv1d(d_model, d_model, kernel_size=3, stride=2, padding=1),
            nn.ReLU(),
        )
        with torch.no_grad():
            self.n_tokens = int(self.net(torch.zeros(1, 1, beams)).shape[-1])

    def forward(self, scan: Tensor) -> Tensor:
        return self.net(scan.unsqueeze(1)).transpose(1, 2)  # (B, L, d_model)


class TokenTransformer(nn.Module):
    """Transformer encoder over ``[robot token, scan tokens]`` (§3.3.3: "the Transformer
    captures global dependencies"). Returns the robot token's output and the mean of the
    scan tokens' outputs (S_env). Pre-norm and no dropout: PPO's ratio needs the same
    network at rollout and update time, and pre-norm trains stably without warm-up."""

    def __init__(self, robot_dim: int, n_scan_tokens: int, d_model: int = 64, n_heads: int = 4,
                 n_layers: int = 1, ff_dim: int = 128) -> None:
        super().__init__()
        self.robot_embed = nn.Linear(robot_dim, d_model)
        self.pos = nn.Parameter(torch.zeros(1, n_scan_tokens + 1, d_model))
        nn.init.normal_(self.pos, std=0.02)
        layer = nn.TransformerEncoderLayer(d_model, n_heads, dim_feedforward=ff_dim, dropout=0.0,
                                           batch_first=True, norm_first=True)
        # Nested tensors only help with padding masks, which we do not use.
        self.encoder = nn.TransformerEncoder(layer, n_layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, robot: Tensor, scan_tokens: Tensor) -> tuple[Tensor, Tensor]:
        tokens = torch.cat([self.robot_embed(robot).unsqueeze(1), scan_tokens], dim=1) + self.pos
        out = self.norm(self.encoder(tokens))
        return out[:, 0], out[:, 1:].mean(dim=1)


class GraphEncoder(nn.Module):
    """Dense GNN over the padded relation graph, then eq 6's readout → S_rel ``(B, out_dim)``.

    ``kind="gat"``: ``n_layers`` DenseGATConv layers with ``heads`` heads of ``hidden``
    channels; hidden layers concatenate the heads (heads × hidden), the last averages them
    (hidden), as in the GAT paper. ``"gcn"`` / ``"sage"``: DenseGCNConv / DenseSAGEConv
    layers of ``hidden`` channels (§4.2.2's ablation; ``policy.dense_layers``, torch-geometric's
    definitions without its import). The dense layers are 5–50× faster than the sparse
    ones on padded batches (docs/design.md, measured facts). GCN uses A_ij's values as edge
    weights; GAT uses A_ij only as the neighbourhood (attention supplies the weights);
    eq 6's readout uses the values in every case.
    """

    def __init__(self, node_dim: int, kind: str = "gat", hidden: int = 64, heads: int = 4,
                 n_layers: int = 2, out_dim: int = 64) -> None:
        super().__init__()
        if kind not in GRAPH_KINDS:
            raise ValueError(f"graph must be one of {GRAPH_KINDS}, got {kind!r}")
        self.kind = kind
        self.convs = nn.ModuleList()
        d_in = node_dim
        for layer in range(n_layers):
            last = layer == n_layers - 1
            if kind == "gat":
                self.convs.append(DenseGATConv(d_in, hidden, heads=heads, concat=not last))
                d_in = hidden if last else hidden * heads
            elif kind == "gcn":
                self.convs.append(DenseGCNConv(d_in, hidden))
                d_in = hidden
            else:
                self.convs.append(DenseSAGEConv(d_in, hidden))
                d_in = hidden
        self.readout = nn.Linear(d_in, out_dim)  # W_h, b_h of eq 6
        self.out_dim = out_dim

    def node_embeddings(self, nodes: Tensor, adj: Tensor, mask: Tensor) -> Tensor:
        """h_i of eq 6: the GNN's node embeddings ``(B, N, F)`` (zero on padded nodes)."""
        a = masked_adjacency(adj, mask)
        h = nodes
        for k, conv in enumerate(self.convs):
            h = conv(h, a, mask)
            if k < len(self.convs) - 1:
                h = F.elu(h) if self.kind == "gat" else F.relu(h)
        return h

    def forward(self, nodes: Tensor, adj: Tensor, mask: Tensor) -> Tensor:
        if not torch.jit.is_tracing():
            # A trace would freeze the trimmed size into the graph: the deployed trace
            # (PolicySystem) keeps every slot, and so its bits.
            nodes, adj, mask = trim_padding(nodes, adj, mask)
        h = self.node_embeddings(nodes, adj, mask)
        return eq6_readout(h, adj, mask, self.readout.weight, self.readout.bias)

    @torch.no_grad()
    def attention(self, nodes: Tensor, adj: Tensor, mask: Tensor) -> list[Tensor]:
        """Per-layer GAT attention α ``(B, N, N, H)`` (for drawing or re-weighting the
        relation graph). Raises ``ValueError`` for GCN/SAGE, which have no attention."""
        if self.kind != "gat":
            raise ValueError(f"graph '{self.kind}' has no attention coefficients")
        a = masked_adjacency(adj, mask)
        h, out = nodes, []
        for k, conv in enumerate(self.convs):
            out.append(gat_attention(conv, h, a))
            h = conv(h, a, mask)
            if k < len(self.convs) - 1:
                h = F.elu(h)
        return out


class OrrFeaturesExtractor(BaseFeaturesExtractor):
    """SB3 features extractor producing the paper's state S = [S_rob, S_env, S_rel] (§3.3.1).

    * S_rob = [raw robot vector (8), Transformer robot-token output (d_model)] — the raw
      vector is kept so the goal/waypoint geometry reaches the actor undistorted.
    * S_env = mean of the Transformer's scan-token outputs (d_model).
    * S_rel = eq 6 over the GNN embeddings (``rel_dim``); absent when ``relation=False``.

    Args:
        observation_space: the env's Dict space with keys robot, scan, nodes, adjacency, mask.
        graph: "gat" (paper), "gcn" or "sage".
        relation: False drops the graph branch (the no-ORR baseline).
        d_model, n_heads, n_layers: Transformer size; gnn_hidden, gnn_heads, gnn_layers,
            rel_dim: graph encoder size.
    """

    def __init__(self, observation_space: gym.spaces.Dict, graph: str = "gat", relation: bool = True,
                 d_model: int = 64, n_heads: int = 4, n_layers: int = 1, gnn_hidden: int = 64,
                 gnn_heads: int = 4, gnn_layers: int = 2, rel_dim: int = 64) -> None:
        needed = OBS_KEYS if relation else OBS_KEYS[:2]
        missing = [k for k in needed if k not in observation_space.spaces]
        if missing:
            raise ValueError(f"observation space lacks {missing}; has {list(observation_space.spaces)}")
        robot_dim = int(np.prod(observation_space["robot"].shape))
        beams = int(np.prod(observation_space["scan"].shape))
        features = robot_dim + 2 * d_model + (rel_dim if relation else 0)
        super().__init__(observation_space, features_dim=features)
        self.relation = relation
        self.graph_kind = graph
        self.cnn = ScanCNN(beams, d_model)
        self.transformer = TokenTransformer(robot_dim, self.cnn.n_tokens, d_model, n_heads, n_layers)
        self.graph: GraphEncoder | None = None
        if relation:
            node_dim = int(observation_space["nodes"].shape[-1])
            self.graph = GraphEncoder(node_dim, graph, gnn_hidden, gnn_heads, gnn_layers, rel_dim)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        robot = obs["robot"].flatten(1)
        s_rob, s_env = self.transformer(robot, self.cnn(obs["scan"].flatten(1)))
        parts = [robot, s_rob, s_env]
        if self.graph is not None:
            parts.append(self.graph(obs["nodes"], obs["adjacency"], obs["mask"]))
        return torch.cat(parts, dim=1)


#: How the critic sees the shared encoder's features (``OrrActorCriticPolicy(critic=...)``).
CRITIC_MODES = ("shared", "detached")


class DetachedCriticMlpExtractor(MlpExtractor):
    """SB3's ``MlpExtractor`` whose critic branch reads the features through a stop-gradient.

    The value loss then trains the critic's own layers only; the encoder S is shaped by the
    actor's loss alone. Why: on the warm start's first PPO rollout the value loss's gradient
    on the shared encoder is 200-900× the policy loss's (``benchmarks/ppo_diagnostics.py``,
    docs/results/ppo_probe/), so with a shared encoder the critic, not the policy gradient,
    decides how S moves. The parameters (and so ``policy.pt``) are the same as SB3's.
    """

    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_critic(self, features: Tensor) -> Tensor:
        return self.value_net(features.detach())


def critic_parameters(policy: ActorCriticPolicy) -> list[nn.Parameter]:
    """The value function's own layers of an SB3 actor-critic (not a shared encoder)."""
    return [*policy.mlp_extractor.value_net.parameters(), *policy.value_net.parameters()]


def critic_scaled_optimizer(policy: ActorCriticPolicy, lr_schedule: Any,
                            scale: float) -> torch.optim.Optimizer:
    """The policy's optimizer in two parameter groups: the critic's own layers learn at
    ``scale`` × the rate of the rest (each group's ``"lr_scale"``, which the trainer applies
    whenever it sets the rate). Not in the paper (docs/results/ppo_probe/)."""
    critic = critic_parameters(policy)
    ids = {id(p) for p in critic}
    rest = [p for p in policy.parameters() if id(p) not in ids]
    lr = lr_schedule(1)
    return policy.optimizer_class(
        [{"params": rest, "lr_scale": 1.0, "lr": lr},
         {"params": critic, "lr_scale": scale, "lr": lr * scale}],
        lr=lr, **policy.optimizer_kwargs)


def check_critic_lr_scale(owner: str, scale: float) -> float:
    """``scale`` as a float, or a ValueError naming ``owner`` unless finite and > 0."""
    if not (math.isfinite(scale) and scale > 0):
        raise ValueError(f"{owner}: critic_lr_scale must be a finite number > 0, got {scale!r}")
    return float(scale)


class StockActorCriticPolicy(MultiInputActorCriticPolicy):
    """SB3's stock ``MultiInputPolicy`` (the "traditional PPO" baseline: an MLP over the
    flattened observation, a state-independent log σ) whose value layers learn at
    ``critic_lr_scale`` × the rate of the rest, as ``OrrActorCriticPolicy``'s do, so a
    training recipe with a faster critic means the same for all three methods. The
    parameters are SB3's, under SB3's names: its ``policy.pt`` loads as ``"mlp"``."""

    def __init__(self, *args: Any, critic_lr_scale: float = 1.0, **kwargs: Any) -> None:
        self.critic_lr_scale = check_critic_lr_scale("StockActorCriticPolicy", critic_lr_scale)
        super().__init__(*args, **kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "critic_lr_scale": self.critic_lr_scale}

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.optimizer = critic_scaled_optimizer(self, lr_schedule, self.critic_lr_scale)


class OrrActorCriticPolicy(MultiInputActorCriticPolicy):
    """SB3 actor-critic with eq 9's state-dependent Gaussian actor.

    ``π(a|S) = N(μ_a(S), σ_a(S))`` with ``μ_a = W_a z + b_a`` and
    ``σ_a = σ_min + exp(clamp(W_σ z + b_σ))``, where z is the actor latent. With
    ``net_arch=dict(pi=[], vf=[...])`` (the default of ``train``) z = S, which is eq 9
    exactly, plus the floor σ_min: it is the exploration rate ε(t) of eq 10 that the
    training callback sets (``set_std_floor``); σ_min = 0 gives eq 9 unchanged. The floor
    is added rather than max()-ed so the head keeps a gradient below it.

    ``critic="detached"`` (not in the paper) stops the value loss's gradient at S (see
    ``DetachedCriticMlpExtractor``); ``"shared"`` is SB3's usual shared encoder. Either way
    the weights are the same tensors under the same names, so any ``policy.pt`` loads into
    either, and inference does not depend on the choice.
    """

    def __init__(self, *args: Any, critic: str = "shared", critic_lr_scale: float = 1.0,
                 **kwargs: Any) -> None:
        if critic not in CRITIC_MODES:
            raise ValueError(f"OrrActorCriticPolicy: critic must be one of {', '.join(CRITIC_MODES)}, "
                             f"got {critic!r}")
        self.critic_mode = critic
        self.critic_lr_scale = check_critic_lr_scale("OrrActorCriticPolicy", critic_lr_scale)
        super().__init__(*args, **kwargs)
        if not isinstance(self.action_dist, DiagGaussianDistribution):
            raise ValueError("OrrActorCriticPolicy needs a Box action space (Gaussian actor)")

    def _build_mlp_extractor(self) -> None:
        cls = DetachedCriticMlpExtractor if self.critic_mode == "detached" else MlpExtractor
        self.mlp_extractor = cls(self.features_dim, net_arch=self.net_arch, activation_fn=self.activation_fn,
                                 device=self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "critic": self.critic_mode,
                "critic_lr_scale": self.critic_lr_scale}

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        # Replace SB3's state-independent log std parameter with eq 9's head W_σ, b_σ.
        del self.log_std
        action_dim = self.action_net.out_features
        self.log_std_net = nn.Linear(self.mlp_extractor.latent_dim_pi, action_dim)
        nn.init.orthogonal_(self.log_std_net.weight, gain=0.01)
        nn.init.constant_(self.log_std_net.bias, math.log(0.5))
        self.register_buffer("std_floor", torch.zeros(()))
        # super()._build made the optimizer before the head existed.
        self.optimizer = critic_scaled_optimizer(self, lr_schedule, self.critic_lr_scale)

    def critic_parameters(self) -> list[nn.Parameter]:
        """The value function's own layers (not the shared encoder)."""
        return critic_parameters(self)

    def set_std_floor(self, value: float) -> None:
        """Set σ_min (the exploration rate ε of eq 10, in action units of [-1, 1])."""
        self.std_floor.fill_(float(value))

    def action_log_std(self, latent_pi: Tensor) -> Tensor:
        """log σ_a(S) of eq 9 (with the floor), ``(B, action_dim)``."""
        raw = self.log_std_net(latent_pi).clamp(LOG_STD_MIN, LOG_STD_MAX)
        floor = self.std_floor.clamp(min=1e-8).log().expand_as(raw)
        return torch.logaddexp(raw, floor)  # log(exp(raw) + σ_min)

    def _get_action_dist_from_latent(self, latent_pi: Tensor) -> DiagGaussianDistribution:
        mean_actions = self.action_net(latent_pi)
        return self.action_dist.proba_distribution(mean_actions, self.action_log_std(latent_pi))


# --------------------------------------------------------------------------------------
# Building a policy from a plain config (checkpoints, PolicySystem)
# --------------------------------------------------------------------------------------


class InferenceOnlyOptimizer:
    """Stands in for the optimizer SB3 builds with every policy, where the policy only acts
    (``build_policy``): it holds the parameter groups and never steps. Why: constructing a
    ``torch.optim.Optimizer`` imports ``torch._dynamo`` (torch 2.13 wraps the constructor in
    ``torch._disable_dynamo``), about 1.2 s of every ``orr-nav run --method orr`` start-up
    (the fast-loop issue). Training builds its own optimizers (SB3's PPO, the DAgger fit)."""

    def __init__(self, params: Any, lr: float = 0.0, **_: Any) -> None:
        params = list(params)
        groups = params if params and isinstance(params[0], dict) else [{"params": params}]
        self.param_groups = [{"lr": lr, **g, "params": list(g["params"])} for g in groups]

    def step(self, closure: Any = None) -> None:
        raise RuntimeError("a policy from build_policy only acts: train it with its own optimizer")


def build_policy(config: dict[str, Any], init_weights: bool = True) -> ActorCriticPolicy:
    """Rebuild the (untrained) policy described by a checkpoint's ``config``, with an
    ``InferenceOnlyOptimizer`` (a caller that trains it brings its own optimizer).

    ``init_weights=False`` skips SB3's orthogonal initialisation, for a network whose every
    weight is loaded next: its QR decompositions are about half of a load
    (``benchmarks/policy_load.py``), and they draw from torch's generator, which loading for
    inference then leaves alone (training keeps the default, so its random stream is what it
    was).

    ``config`` holds plain types only (so ``torch.load(weights_only=True)`` reads it):
    ``policy`` ("orr" or "mlp" for SB3's stock MultiInputPolicy), ``sizes``
    (``space_sizes``), ``net_arch`` and, for "orr", ``features_kwargs``.
    """
    obs_space = observation_space(**config["sizes"])
    act_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    net_arch = config.get("net_arch")

    def lr(_: float) -> float:
        return 0.0

    if config["policy"] == "orr":
        return OrrActorCriticPolicy(obs_space, act_space, lr, net_arch=net_arch,
                                    features_extractor_class=OrrFeaturesExtractor,
                                    features_extractor_kwargs=dict(config.get("features_kwargs", {})),
                                    optimizer_class=InferenceOnlyOptimizer, ortho_init=init_weights)
    if config["policy"] == "mlp":
        return MultiInputActorCriticPolicy(obs_space, act_space, lr, net_arch=net_arch,
                                           optimizer_class=InferenceOnlyOptimizer, ortho_init=init_weights)
    raise ValueError(f"unknown policy kind {config['policy']!r} (expected 'orr' or 'mlp')")


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
