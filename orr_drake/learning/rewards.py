"""Rewards of the paper: eq 7 (base), eq 8 (relation-aware), the two-layer sum (§3.3.2)
and the fusion reward of eq 3 (§2.2), as plain vectorised numpy functions, plus the
``Reward`` LeafSystem that evaluates one of them in a diagram.

Every function broadcasts over leading batch dimensions (one value per scene) and is
vectorised over the objects of a scene (last axis); nothing loops per object.

Interpretation choices (the paper leaves them open or is self-contradictory):

- **L_max (eq 7)** is the scenario's time limit × v_max: the longest path the robot can
  drive within the episode, i.e. the maximum allowed path length (60 m for
  ``indoor_dynamic``). It is a per-scenario constant, so the per-step path penalty
  ``μ d / L_max`` weighs the same in every episode of a scenario. ``Reward`` / the env
  accept another value.
- **Sign of eq 8's dynamic term.** As printed, ``Σ_{O_d} exp(-d/d_s)`` is *added*, which
  rewards closeness to moving obstacles, contradicting the text ("maintenance of safe
  relationships and avoiding high-risk objects"). We follow the intent: the term is a
  *penalty* (``dynamic_sign = -1``), so ``r_rel ≤ 0`` and it falls towards ``-|O_d|`` as
  the robot closes in on dynamic obstacles. ``dynamic_sign = +1`` gives the literal formula.
- **Static term of eq 8.** ``Σ_{i∈O_s} R_ri / Σ_{j∈O_s} R_rj`` is a sum of normalised
  shares, so literally it is 1 whenever the robot has any static relation (R > 0) and 0
  otherwise: a constant -1 while static objects are related. Implemented literally.
- **r_path (eq 3)**, "inversely proportional to the straight-line distance to the target",
  is ``k_path / (1 + d)``: inverse in the distance but bounded (``k_path`` at the goal)
  instead of the singular ``k_path / d``. ``k_path = 1``.
- **Eq 3's relation term** keeps the printed sign (+η, rewards strong relations nearby),
  N counts every non-robot node of the relation graph (the goal node included), and
  ``d_ij`` is measured between the graph's (estimated) node positions, consistent with the
  R_ij it multiplies.
- **Dense progress term** (``progress_reward``) is *not* in the paper: an optional,
  separately weighted learnability aid ``k · (d_{t-1} - d_t)``, off by default (k = 0).
- **Clearance term** (``clearance_penalty``) is *not* in the paper either: a per-step cost
  ``w · max(0, 1 − c / m)`` for a robot disc within ``m`` of a wall or furniture (ground
  truth), for the static obstacles eq 8's static term, a constant as printed, does not
  weigh; zero in free space, so it adds no constant cost per step. Off by default (w = 0).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.objects import DYNAMIC, STATIC, ObjectSet, RelationGraphState
from orr_drake.reasoning.pipeline import empty_graph
from orr_drake.systems.monitor import COLLISION, SUCCESS

#: Reward kinds the ``Reward`` system (and the gym env) can compute.
REWARD_KINDS = ("two_layer", "fusion", "base")
#: How eq 8 enters the two-layer reward (``RewardParams.relation_shaping``).
RELATION_SHAPINGS = ("additive", "potential")


def _f(x) -> np.ndarray:
    return np.asarray(x, dtype=float)


def default_l_max(time_limit_s: float, v_max: float) -> float:
    """Our L_max of eq 7: the longest path drivable in the time limit (``time_limit · v_max``)."""
    return float(time_limit_s) * float(v_max)


def base_reward(
    goal_reached,
    collided,
    robot_pos,
    goal_pos,
    l_max: float,
    r_g: float = 10.0,
    r_c: float = 5.0,
    mu: float = 0.1,
) -> np.ndarray:
    """Eq 7: ``r_base = r_g I(g) - r_c I(c) - μ ||p_r - p_g|| / L_max``.

    Args:
        goal_reached, collided: indicators ``(...)`` (bool or 0/1).
        robot_pos, goal_pos: ``(..., 2)`` positions (m).
        l_max: L_max (m), see ``default_l_max``.
        r_g, r_c, mu: the paper's 10, 5 and 0.1.
    Returns:
        ``(...)`` rewards.
    """
    d = np.linalg.norm(_f(robot_pos) - _f(goal_pos), axis=-1)
    return r_g * _f(goal_reached) - r_c * _f(collided) - mu * d / float(l_max)


def relation_reward(
    robot_pos,
    dynamic_pos,
    static_strength,
    d_s: float = 0.8,
    dynamic_sign: float = -1.0,
    dynamic_mask=None,
) -> np.ndarray:
    """Eq 8: ``r_rel = s · Σ_{i∈O_d} exp(-||p_r - p_i|| / d_s) - Σ_{i∈O_s} R_ri / Σ_{j∈O_s} R_rj``.

    ``s = dynamic_sign``: -1 (default) makes closeness to dynamic obstacles a penalty, the
    paper's stated intent; +1 is eq 8 as printed (see the module docstring). The static
    share sum is 1 when any ``R_ri > 0`` and 0 when there is none.

    Args:
        robot_pos: ``(..., 2)`` robot position.
        dynamic_pos: ``(..., K, 2)`` dynamic obstacle positions (K may be 0).
        static_strength: ``(..., M)`` relation strengths R_ri between the robot and each
            static object (M may be 0; negative values count as 0).
        d_s: safe distance (paper: 0.8 m).
        dynamic_mask: optional ``(..., K)`` 1 for real rows (padding excluded).
    Returns:
        ``(...)`` rewards.
    """
    rp = _f(robot_pos)
    dp = _f(dynamic_pos)
    d = np.linalg.norm(dp - rp[..., None, :], axis=-1)
    closeness = np.exp(-d / d_s)
    if dynamic_mask is not None:
        closeness = closeness * _f(dynamic_mask)
    dyn = closeness.sum(axis=-1)
    r = np.maximum(_f(static_strength), 0.0)
    total = r.sum(axis=-1, keepdims=True)
    shares = np.divide(r, total, out=np.zeros_like(r), where=total > 0)
    return dynamic_sign * dyn - shares.sum(axis=-1)


def two_layer_reward(r_base, r_rel, lambda_r: float = 0.4) -> np.ndarray:
    """§3.3.2 two-layer reward: ``r = r_base + λ_r r_rel`` (paper: λ_r = 0.4)."""
    return _f(r_base) + lambda_r * _f(r_rel)


def fusion_reward(
    goal_reached,
    collided,
    goal_dist,
    strength,
    distances,
    r_goal: float = 10.0,
    r_coll: float = 5.0,
    lam: float = 3.0,
    eta: float = 2.0,
    d_s: float = 0.5,
    k_path: float = 1.0,
    mask=None,
) -> np.ndarray:
    """Eq 3: ``r = r_goal + r_path - λ r_coll + η (1/N) Σ_j R_ij exp(-d_ij / d_s)``.

    ``r_goal = 10 I(g)``, ``r_coll = 5 I(c)``, ``r_path = k_path / (1 + d_goal)`` (inverse in
    the straight-line distance to the goal, bounded at the goal), λ = 3, η = 2, d_s = 0.5 m.

    Args:
        goal_reached, collided: indicators ``(...)``.
        goal_dist: ``(...)`` straight-line distance to the goal (m).
        strength: ``(..., N)`` R_ij between the robot i and each object j.
        distances: ``(..., N)`` d_ij (m).
        mask: optional ``(..., N)`` 1 for real objects; N is the number of real ones.
            With N = 0 the relation term is 0.
    Returns:
        ``(...)`` rewards.
    """
    w = np.exp(-_f(distances) / d_s) * _f(strength)
    m = np.ones_like(w) if mask is None else _f(mask) * np.ones_like(w)
    n = m.sum(axis=-1)
    rel = np.divide((w * m).sum(axis=-1), n, out=np.zeros_like(n), where=n > 0)
    r_path = k_path / (1.0 + _f(goal_dist))
    return r_goal * _f(goal_reached) + r_path - lam * r_coll * _f(collided) + eta * rel


def potential_shaping(phi_prev, phi, gamma: float = 0.99, terminal=False) -> np.ndarray:
    """Potential-based shaping (Ng, Harada & Russell 1999): ``γ Φ(s') - Φ(s)``, with
    ``Φ(s') = 0`` on a terminal step.

    Used with eq 8's ``r_rel`` as the potential Φ (``RewardParams.relation_shaping =
    "potential"``, **not in the paper**): the relation term still rewards moving into safer
    relations, but the policies optimal under eq 7 stay optimal, and the term no longer
    charges a constant cost per step. Added as ``λ_r r_rel`` (eq 8's static share is 1
    whenever a static relation exists, so ``λ_r r_rel ≈ -0.4`` per step indoors), that cost
    makes ending an episode early pay: a PPO run from the imitation warm start went from 25%
    to 100% collisions of the raw policy within 30k steps (docs/results/ppo_probe/).
    """
    nxt = np.where(_f(terminal) > 0, 0.0, _f(phi))
    return gamma * nxt - _f(phi_prev)


def progress_reward(prev_goal_dist, goal_dist, weight: float = 0.0) -> np.ndarray:
    """Optional dense shaping, **not in the paper**: ``weight · (d_{t-1} - d_t)``.

    Off by default (``weight = 0``); when used, report its weight with the results.
    """
    return weight * (_f(prev_goal_dist) - _f(goal_dist))


def clearance_penalty(clearance, margin: float = 0.1, weight: float = 0.0) -> np.ndarray:
    """Optional dense cost, **not in the paper**: ``weight · max(0, 1 − clearance / margin)``
    for the robot disc's ``clearance`` (m) to the nearest wall or static obstacle: ``weight``
    per step in contact, falling linearly to 0 at ``margin`` and beyond (a robot in free
    space pays nothing). Off by default (``weight = 0``); subtracted from the reward."""
    return weight * np.maximum(0.0, 1.0 - _f(clearance) / float(margin))


@dataclass
class RewardParams:
    """Coefficients of eqs 7, 8 and 3 (defaults: the paper's values)."""

    r_g: float = 10.0
    r_c: float = 5.0
    mu: float = 0.1
    d_s_rel: float = 0.8
    dynamic_sign: float = -1.0
    lambda_r: float = 0.4
    lam: float = 3.0
    eta: float = 2.0
    d_s_fusion: float = 0.5
    k_path: float = 1.0
    progress_weight: float = 0.0
    #: ``clearance_penalty``'s weight (0: off) and margin (m); not in the paper.
    clearance_weight: float = 0.0
    clearance_margin: float = 0.1
    #: How it enters: "additive" (``r - penalty``) or "potential" (``r + γ Φ' - Φ`` with
    #: ``Φ = -penalty``, ``potential_shaping``: the policies optimal without it stay optimal).
    clearance_shaping: str = "additive"
    #: How eq 8 enters the two-layer reward: "additive" (``r_base + λ_r r_rel``, the paper)
    #: or "potential" (``r_base + λ_r (γ r_rel' - r_rel)``, ``potential_shaping``; not in the paper).
    relation_shaping: str = "additive"
    #: γ of the potential shaping (the PPO discount).
    gamma: float = 0.99

    def __post_init__(self) -> None:
        if self.relation_shaping not in RELATION_SHAPINGS:
            raise ValueError(f"RewardParams: relation_shaping must be one of {', '.join(RELATION_SHAPINGS)}, "
                             f"got {self.relation_shaping!r}")
        if self.clearance_shaping not in RELATION_SHAPINGS:
            raise ValueError(f"RewardParams: clearance_shaping must be one of "
                             f"{', '.join(RELATION_SHAPINGS)}, got {self.clearance_shaping!r}")
        if not (np.isfinite(self.clearance_weight) and self.clearance_weight >= 0
                and np.isfinite(self.clearance_margin) and self.clearance_margin > 0):
            raise ValueError(f"RewardParams: clearance_weight must be >= 0 and clearance_margin > 0, got "
                             f"{self.clearance_weight!r} and {self.clearance_margin!r}")


def graph_relation_inputs(graph: RelationGraphState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From a relation graph: the robot's R_ri to each static node (eq 8), and R_0j and d_0j
    to every non-robot node (eq 3). Node 0 is the robot; the goal node (type TARGET) is not
    static."""
    if len(graph) == 0:
        z = np.zeros(0)
        return z, z, z
    types = np.asarray(graph.node_types)
    row = np.asarray(graph.strength, dtype=float)[0]
    static = row[types == STATIC]
    pos = np.asarray(graph.positions, dtype=float)
    dist = np.linalg.norm(pos[1:] - pos[0], axis=1)
    return static, row[1:], dist


class Reward(LeafSystem):
    """The navigation reward as a diagram system: eq 7 (``base``), eq 7 + λ_r eq 8
    (``two_layer``, default) or eq 3 (``fusion``), plus the optional progress term.

    Ground truth: the robot pose and the dynamic obstacles come from the plants (a reward
    may read ground truth, docs/design.md); R_ri and eq 3's node distances come from the graph.
    With ``params.clearance_weight`` > 0, ``static_clearance`` (points ``(N, 2)`` to their
    distance from the walls and furniture, ``Layout.static_clearance``) and ``robot_radius``
    give the robot disc's clearance for ``clearance_penalty``.

    Indicators: I(g) / I(c) are 1 while ``status[0]`` is SUCCESS / COLLISION. The monitor's
    outcome is final, so a consumer that keeps stepping after the end keeps receiving it;
    the gym env ends the episode there. Note the monitor's ``status`` output lags the robot
    by one tick (its update checks the pose of the previous tick), which is why
    ``OrrNavEnv`` feeds this input with the monitor's pending update instead.

    State: the goal distance at the last update (for the progress term), and eq 8's r_rel
    at the last update with a flag that it was computed (for the potential shaping).

    Input ports:
        pose: ``[x, y, theta]`` of the robot (ground truth).
        objects: ``ObjectSet`` (ground truth).
        graph: ``RelationGraphState``.
        status: the monitor's 6-vector ``[status, steps, path_length, ...]``.
    Output ports:
        reward: ``[r]``.
    """

    def __init__(
        self,
        goal: np.ndarray,
        l_max: float,
        kind: str = "two_layer",
        params: RewardParams | None = None,
        initial_position: np.ndarray | None = None,
        dt: float = 0.05,
        static_clearance: Callable[[np.ndarray], np.ndarray] | None = None,
        robot_radius: float = 0.0,
    ) -> None:
        super().__init__()
        if kind not in REWARD_KINDS:
            raise ValueError(f"Reward: unknown kind '{kind}'; expected one of: {', '.join(REWARD_KINDS)}")
        if not l_max > 0:
            raise ValueError(f"Reward: l_max must be > 0, got {l_max!r}")
        self._goal = np.asarray(goal, dtype=float).reshape(2)
        self._l_max = float(l_max)
        self._kind = kind
        self._p = params or RewardParams()
        if self._p.clearance_weight and static_clearance is None:
            raise ValueError("Reward: clearance_weight > 0 needs static_clearance")
        self._static_clearance, self._radius = static_clearance, float(robot_radius)
        p0 = self._goal if initial_position is None else np.asarray(initial_position, dtype=float)[:2]
        self._state = self.DeclareDiscreteState(
            # goal dist, r_rel, have r_rel, clearance potential, have it
            BasicVector([float(np.linalg.norm(p0 - self._goal)), 0.0, 0.0, 0.0, 0.0]))
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._objects = self.DeclareAbstractInputPort("objects", AbstractValue.Make(ObjectSet.empty()))
        self._graph = self.DeclareAbstractInputPort("graph", AbstractValue.Make(empty_graph()))
        self._status = self.DeclareVectorInputPort("status", 6)
        self.DeclarePeriodicDiscreteUpdateEvent(dt, 0.0, self._update)
        self.DeclareVectorOutputPort("reward", 1, self._calc)

    @property
    def kind(self) -> str:
        """The reward kind in use."""
        return self._kind

    @property
    def l_max(self) -> float:
        """L_max of eq 7 (m)."""
        return self._l_max

    def _goal_dist(self, context: Context) -> float:
        return float(np.linalg.norm(np.asarray(self._pose.Eval(context))[:2] - self._goal))

    def _calc(self, context: Context, output: BasicVector) -> None:
        p = self._p
        pose = np.asarray(self._pose.Eval(context), dtype=float)
        code = int(self._status.Eval(context)[0])
        g, c = float(code == SUCCESS), float(code == COLLISION)
        dist = float(np.linalg.norm(pose[:2] - self._goal))
        if self._kind == "fusion":
            _, strength, dists = graph_relation_inputs(self._graph.Eval(context))
            r = fusion_reward(g, c, dist, strength, dists, p.r_g, p.r_c, p.lam, p.eta, p.d_s_fusion, p.k_path)
        else:
            r = base_reward(g, c, pose[:2], self._goal, self._l_max, p.r_g, p.r_c, p.mu)
            if self._kind == "two_layer":
                rel = self._relation(context, pose)
                if p.relation_shaping == "potential":
                    _, phi_prev, have, _, _ = context.get_discrete_state(self._state).get_value()
                    if have:  # the first tick has no previous potential: no shaping yet
                        r = r + p.lambda_r * potential_shaping(phi_prev, rel, p.gamma, g + c)
                else:
                    r = two_layer_reward(r, rel, p.lambda_r)
        if p.progress_weight:
            prev = context.get_discrete_state(self._state).get_value()[0]
            r = r + progress_reward(prev, dist, p.progress_weight)
        if p.clearance_weight:
            phi = self._clearance_potential(pose)
            if p.clearance_shaping == "potential":
                _, _, _, phi_prev, have = context.get_discrete_state(self._state).get_value()
                if have:
                    r = r + potential_shaping(phi_prev, phi, p.gamma, g + c)
            else:
                r = r + phi
        output.SetFromVector([float(r)])

    def _clearance_potential(self, pose: np.ndarray) -> float:
        """``-clearance_penalty`` of the robot disc at ``pose`` (0 in free space)."""
        p = self._p
        point = np.asarray(pose[:2], dtype=float).reshape(1, 2)
        clear = float(self._static_clearance(point)[0]) - self._radius
        return -float(clearance_penalty(clear, p.clearance_margin, p.clearance_weight))

    def _relation(self, context: Context, pose: np.ndarray) -> float:
        """Eq 8's r_rel at this tick."""
        p = self._p
        objects: ObjectSet = self._objects.Eval(context)
        static, _, _ = graph_relation_inputs(self._graph.Eval(context))
        dyn = objects.positions[objects.types == DYNAMIC]
        return float(relation_reward(pose[:2], dyn, static, p.d_s_rel, p.dynamic_sign))

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        phi, have = 0.0, 0.0
        if self._kind == "two_layer" and self._p.relation_shaping == "potential":
            phi, have = self._relation(context, np.asarray(self._pose.Eval(context), dtype=float)), 1.0
        phi_c, have_c = 0.0, 0.0
        if self._p.clearance_weight and self._p.clearance_shaping == "potential":
            phi_c, have_c = self._clearance_potential(np.asarray(self._pose.Eval(context), dtype=float)), 1.0
        discrete_state.set_value(self._state, [self._goal_dist(context), phi, have, phi_c, have_c])

