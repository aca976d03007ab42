"""The paper's relation-graph formulas as plain vectorised functions (sections 2.1, 3.2-3.4).

Every function works on all pairs at once: ``N`` nodes give ``(N, N)`` arrays, one numpy
operation per formula step, no Python loop over objects. Self pairs (the diagonal) are
not relations: functions returning pair matrices set it to 0, and reductions skip it.

Node types are ``orr_drake.objects`` codes: ``STATIC`` (0), ``DYNAMIC`` (1), ``TARGET``
(2), and ``ROBOT`` (-1) for the robot itself. Any other code is treated as ``STATIC``.

Defaults are the paper's values. The few values the paper leaves open are defaults of
``RelationParams`` with the reason next to each.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from orr_drake.config import OMEGA_RULES
from orr_drake.objects import DYNAMIC, STATIC, TARGET

#: Node type of the robot in the relation graph (``RelationGraphState.node_types``).
ROBOT = -1

# Row / column of each node type in the functional table: robot, static, dynamic, target.
_CLASS_ROBOT, _CLASS_STATIC, _CLASS_DYNAMIC, _CLASS_TARGET = range(4)

#: Frequency (Hz) and historical weight ω of eq 5 given by the paper (section 4.3).
PAPER_OMEGA = {8.0: 0.35, 10.0: 0.3, 12.0: 0.25}

_OMEGA_RULES = OMEGA_RULES


def _floats(a: object) -> np.ndarray:
    """``a`` as a float array, keeping float32 / float64 as given (no copy then)."""
    arr = np.asarray(a)
    if arr.dtype == np.float32 or arr.dtype == np.float64:
        return arr
    return arr.astype(np.float64)


@dataclass(frozen=True)
class RelationParams:
    """Every parameter of the relation graph, with the paper's values as defaults.

    Values the paper does not give:

    - ``d_max`` = 10 m: the sensor range (LiDAR) of the indoor scenarios, the farthest
      anything is perceived; a pair farther apart gets no spatial term (clipped, not
      negative). The outdoor scenarios see 20 m: ``params_for_scenario`` takes it.
    - ``v_max`` = 4 m/s: the largest closing speed in the shipped scenarios (robot
      1 m/s + vehicle 3 m/s); ``params_for_scenario`` derives it per scenario.
    - ``f_other`` = 0: the functional coefficient of pairs outside the paper's three
      classes (robot-robot, target-target); see ``functional_table``.
    - ``v_still`` = 0.1 m/s: below this speed a motion direction is not trusted and
      ``motion_correlation`` fades to the neutral 0.5.
    - ``omega`` = None: eq 5's ω is derived from the update period by
      ``omega_for_period(dt, omega_rule)``; a number overrides it.
    - ``eps_max`` = 1: eq 10's exploration rate is a probability, so it is capped.
    """

    # eq 1
    alpha: float = 0.4
    beta: float = 0.3
    gamma: float = 0.3
    d_max: float = 10.0
    v_max: float = 4.0
    f_obstacle: float = 0.2
    f_dynamic: float = 0.5
    f_target: float = 0.8
    f_other: float = 0.0
    # eq 2
    tau: float = 0.3
    # eq 4
    d_th: float = 1.5
    # eq 5
    omega: float | None = None
    omega_rule: str = "time_constant"
    v_still: float = 0.1
    # pruning and the fallback switch (section 3.4)
    tau_r: float = 0.1
    tau_c: float = 0.2
    # C(t) and eq 10
    alpha_d: float = 0.6
    alpha_v: float = 0.4
    eta0: float = 0.001
    eps0: float = 0.1
    k_eta: float = 0.8
    k_eps: float = 1.2
    eps_max: float = 1.0

    def __post_init__(self) -> None:
        for name in ("alpha", "beta", "gamma"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"RelationParams.{name}: expected a value >= 0, got {getattr(self, name)!r}")
        for name in ("d_max", "v_max", "d_th", "v_still"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RelationParams.{name}: expected a value > 0, got {getattr(self, name)!r}")
        if self.omega is not None and not 0.0 <= self.omega <= 1.0:
            raise ValueError(f"RelationParams.omega: expected a value in [0, 1] or None, got {self.omega!r}")
        if self.omega_rule not in _OMEGA_RULES:
            rules = ", ".join(_OMEGA_RULES)
            raise ValueError(f"RelationParams.omega_rule: expected one of {rules}, got {self.omega_rule!r}")

    def omega_at(self, dt: float) -> float:
        """Eq 5's ω for an update period ``dt``: ``omega`` if set, else ``omega_for_period``."""
        return float(self.omega) if self.omega is not None else omega_for_period(dt, self.omega_rule)

    def table(self) -> np.ndarray:
        """The (4, 4) functional table of these parameters (see ``functional_table``);
        read-only, computed once per parameter set."""
        return _cached_table(self.f_obstacle, self.f_dynamic, self.f_target, self.f_other)


@functools.lru_cache(maxsize=64)
def _cached_table(f_obstacle: float, f_dynamic: float, f_target: float, f_other: float) -> np.ndarray:
    t = functional_table(f_obstacle, f_dynamic, f_target, f_other)
    t.flags.writeable = False
    return t


def params_for_scenario(cfg: object, **overrides: float) -> RelationParams:
    """RelationParams whose ``d_max`` and ``v_max`` fit a ``ScenarioConfig``.

    ``d_max`` is the farther of the LiDAR and detector ranges; ``v_max`` the robot's top
    speed plus the fastest agent or vehicle the scenario can contain (at least 1 m/s).
    """
    sensors = cfg.sensors  # type: ignore[attr-defined]
    d_max = max(sensors.lidar.range_max, sensors.detector.range_max)
    speeds = [1.0]
    for group in (cfg.pedestrians, cfg.robots, cfg.vehicles):  # type: ignore[attr-defined]
        if group.count[1] > 0:
            speeds.append(group.speed[1])
    v_max = cfg.robot.v_max + max(speeds)  # type: ignore[attr-defined]
    kwargs: dict[str, object] = {"d_max": float(d_max), "v_max": float(v_max),
                                 "omega_rule": cfg.relation.omega_rule}  # type: ignore[attr-defined]
    kwargs.update(overrides)
    return RelationParams(**kwargs)


# ---------------------------------------------------------------- eq 1


def node_classes(types: np.ndarray) -> np.ndarray:
    """Row of each node type in the functional table (robot 0, static 1, dynamic 2,
    target 3); unknown codes count as static."""
    # _CLASS_LUT[t + 2] for t in -2..3, with anything outside clamped to a "static" end.
    return _CLASS_LUT.take(np.asarray(types, dtype=np.intp) + 2, mode="clip")


_CLASS_LUT = np.array(
    [_CLASS_STATIC, _CLASS_ROBOT, _CLASS_STATIC, _CLASS_DYNAMIC, _CLASS_TARGET, _CLASS_STATIC], dtype=np.intp
)
assert ROBOT == -1 and STATIC == 0 and DYNAMIC == 1 and TARGET == 2


def functional_table(
    f_obstacle: float = 0.2, f_dynamic: float = 0.5, f_target: float = 0.8, f_other: float = 0.0
) -> np.ndarray:
    """Eq 1's functional coefficients F_ij by node class (robot, static, dynamic, target).

    The paper rates three relation kinds (section 2.1): robot-target 0.8, dynamic
    interaction 0.5, obstacle 0.2. We read them as:

    - robot-target: ``f_target`` (0.8);
    - dynamic interaction, a pair of two movers that react to each other: robot-dynamic
      and dynamic-dynamic get ``f_dynamic`` (0.5);
    - obstacle, every other pair with an obstacle in it: robot-static, static-static,
      static-dynamic, static-target and dynamic-target get ``f_obstacle`` (0.2);
    - robot-robot and target-target (no such pairs unless a track is typed TARGET):
      ``f_other`` (0).

    Returns:
        (4, 4) symmetric table.
    """
    t = np.full((4, 4), f_obstacle, dtype=float)
    t[_CLASS_ROBOT, _CLASS_ROBOT] = t[_CLASS_TARGET, _CLASS_TARGET] = f_other
    t[_CLASS_ROBOT, _CLASS_TARGET] = t[_CLASS_TARGET, _CLASS_ROBOT] = f_target
    t[_CLASS_ROBOT, _CLASS_DYNAMIC] = t[_CLASS_DYNAMIC, _CLASS_ROBOT] = f_dynamic
    t[_CLASS_DYNAMIC, _CLASS_DYNAMIC] = f_dynamic
    return t


def functional_coefficients(
    types_i: np.ndarray, types_j: np.ndarray, table: np.ndarray | None = None
) -> np.ndarray:
    """Eq 1's F_ij for every pair of ``types_i`` (Ni,) and ``types_j`` (Nj,).

    ``table`` is a (4, 4) table by class (default ``functional_table()``: obstacle 0.2,
    dynamic interaction 0.5, robot-target 0.8, robot-robot and target-target 0).

    Returns:
        (Ni, Nj) array. Self pairs are not special-cased here (``relation_strength``
        zeroes the diagonal).
    """
    tab = functional_table() if table is None else np.asarray(table, dtype=float)
    rows = tab[node_classes(types_i)]  # (Ni, 4): small gather
    # One gather per pair from a 4-wide row that stays in cache.
    return np.take(rows, node_classes(types_j), axis=1)


def pair_geometry(positions: np.ndarray, velocities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq 1's spatial and motion features for all pairs.

    Args:
        positions: (N, 2) world positions p_i.
        velocities: (N, 2) world velocities v_i.

    Returns:
        ``(d, closing)``, both (N, N) and symmetric: d_ij = ||p_i - p_j|| and the closing
        speed v_ij cos θ_ij = -(p_j - p_i)·(v_j - v_i) / d_ij, i.e. the rate at which the
        pair's distance shrinks (positive approaching, negative receding, 0 for d = 0).
    """
    p = _floats(positions).reshape(-1, 2)
    v = _floats(velocities).reshape(-1, 2)
    dx = np.subtract.outer(p[:, 0], p[:, 0])
    dy = np.subtract.outer(p[:, 1], p[:, 1])
    dot = np.subtract.outer(v[:, 0], v[:, 0])
    np.multiply(dot, dx, out=dot)
    tmp = np.subtract.outer(v[:, 1], v[:, 1])
    np.multiply(tmp, dy, out=tmp)
    np.add(dot, tmp, out=dot)  # (p_i - p_j)·(v_i - v_j) = d'(d²)/2: negative when approaching
    np.multiply(dx, dx, out=dx)
    np.multiply(dy, dy, out=dy)
    np.add(dx, dy, out=dx)
    d = np.sqrt(dx, out=dx)
    # Coincident points have no line of sight: their closing speed is 0, not NaN.
    np.maximum(d, 1e-12, out=dy)
    np.divide(dot, dy, out=dot)
    np.negative(dot, out=dot)
    dot[d <= 0.0] = 0.0
    return d, dot


def relation_strength(
    distances: np.ndarray,
    closing: np.ndarray,
    functional: np.ndarray,
    alpha: float = 0.4,
    beta: float = 0.3,
    gamma: float = 0.3,
    d_max: float = 10.0,
    v_max: float = 4.0,
) -> np.ndarray:
    """Eq 1: R_ij = α (d_max - d_ij)/d_max + β v_ij cos θ_ij / v_max + γ F_ij, in [0, 1].

    Each feature is kept in its own range before weighting, so that one feature cannot
    cancel another beyond its weight: the spatial term (d_max - d)/d_max is clipped to
    [0, 1] (0 beyond ``d_max``), the motion term closing/v_max to [-1, 1]; the sum is
    then clipped to [0, 1] as the paper states R's range.

    Args:
        distances: (N, N) d_ij (m), e.g. from ``pair_geometry``.
        closing: (N, N) closing speed v_ij cos θ_ij (m/s), positive when approaching.
        functional: (N, N) F_ij from ``functional_coefficients``.
        alpha, beta, gamma: the paper's weights 0.4, 0.3, 0.3.
        d_max: distance normaliser (m); default the sensor range.
        v_max: speed normaliser (m/s); default the largest relative speed.

    Returns:
        (N, N) R_ij with a zero diagonal; symmetric when its inputs are.
    """
    d = _floats(distances)
    r = np.multiply(d, -1.0 / d_max)
    r += 1.0
    np.clip(r, 0.0, 1.0, out=r)
    r *= alpha
    tmp = np.multiply(closing, 1.0 / v_max)
    np.clip(tmp, -1.0, 1.0, out=tmp)
    tmp *= beta
    r += tmp
    np.multiply(functional, gamma, out=tmp)
    r += tmp
    np.clip(r, 0.0, 1.0, out=r)
    np.fill_diagonal(r, 0.0)
    return r


# ---------------------------------------------------------------- eq 2


def adjacency(strength: np.ndarray, tau: float = 0.3) -> np.ndarray:
    """Eq 2: A_ij = sigmoid((R_ij - mean R) / std R) · I(R_ij >= τ).

    The mean and standard deviation are over all pairs i ≠ j. When every pair has the
    same strength (std 0) the normalised value is 0, so kept pairs get sigmoid(0) = 0.5.
    Fewer than two nodes give an all-zero matrix.

    Returns:
        (N, N) A with a zero diagonal, 0 wherever R < τ.
    """
    r = _floats(strength)
    n = len(r)
    if r.ndim != 2 or r.shape != (n, n):
        return adjacency_reference(strength, tau)
    if n < 2:
        return np.zeros_like(r)
    diag = r.diagonal()
    pairs = n * (n - 1)
    flat = r.reshape(-1)
    # einsum: 3x faster than .sum() here, and unlike np.dot it never starts BLAS threads.
    total, sumsq = float(np.einsum("i->", flat)), float(np.einsum("i,i->", flat, flat))
    if _zero_diagonal_nb(r):  # numpy's sums of (signed) zeros are +0.0
        diag_total = diag_sumsq = 0.0
    else:
        diag_total, diag_sumsq = float(diag.sum()), float(np.einsum("i,i->", diag, diag))
    mean = (total - diag_total) / pairs
    sumsq = sumsq - diag_sumsq
    std = math.sqrt(max(sumsq / pairs - mean * mean, 0.0))
    a = np.zeros(r.shape, dtype=r.dtype)
    kind = r.dtype.type  # numpy rounds the Python scalars to the matrix's dtype
    if std <= 1e-12:
        _adjacency_flat_nb(r, kind(tau), a)
        return a
    # Only kept pairs need the sigmoid: z = (R - mean) · (-1/std) there, numpy's exp over the
    # matrix (elementwise: the same values as over the kept pairs alone), then 1 / (1 + e^z).
    _adjacency_exponent_nb(r, kind(tau), kind(mean), kind(-1.0 / std), a)
    np.exp(a, out=a)  # numpy's own exp (its float32 one is not libm's)
    _adjacency_sigmoid_nb(r, kind(tau), kind(1.0), a)
    return a


def adjacency_reference(strength: np.ndarray, tau: float = 0.3) -> np.ndarray:
    """Plain numpy reference of ``adjacency``."""
    r = _floats(strength)
    n = len(r)
    if n < 2:
        return np.zeros_like(r)
    diag = r.diagonal()
    pairs = n * (n - 1)
    flat = r.reshape(-1)
    # einsum: 3x faster than .sum() here, and unlike np.dot it never starts BLAS threads.
    mean = (float(np.einsum("i->", flat)) - float(diag.sum())) / pairs
    sumsq = float(np.einsum("i,i->", flat, flat)) - float(np.einsum("i,i->", diag, diag))
    std = math.sqrt(max(sumsq / pairs - mean * mean, 0.0))
    keep = r >= tau
    keep.reshape(-1)[:: n + 1] = False
    a = np.zeros(r.shape, dtype=r.dtype)
    if std <= 1e-12:
        a[keep] = 0.5
        return a
    # Only kept pairs need the sigmoid; they are a small share of a large scene.
    z = r[keep]
    z -= mean
    z *= -1.0 / std
    np.exp(z, out=z)
    z += 1.0
    np.reciprocal(z, out=z)
    a[keep] = z
    return a


@njit(cache=True, error_model="numpy")
def _adjacency_flat_nb(r, tau, a):  # pragma: no cover
    """``a[keep] = 0.5`` of ``adjacency`` (keep: R >= τ off the diagonal)."""
    n = r.shape[0]
    for i in range(n):
        for j in range(n):
            if i != j and r[i, j] >= tau:
                a[i, j] = 0.5


@njit(cache=True, error_model="numpy")
def _zero_diagonal_nb(r):  # pragma: no cover
    """Whether every diagonal entry is 0 (either sign)."""
    for i in range(r.shape[0]):
        if r[i, i] != 0.0:
            return False
    return True


@njit(cache=True, error_model="numpy")
def _adjacency_exponent_nb(r, tau, mean, scale, a):  # pragma: no cover
    """``(R - mean) · scale`` in R's dtype into ``a`` where R >= τ off the diagonal."""
    n = r.shape[0]
    for i in range(n):
        for j in range(n):
            if i != j and r[i, j] >= tau:
                a[i, j] = (r[i, j] - mean) * scale


@njit(cache=True, error_model="numpy")
def _adjacency_sigmoid_nb(r, tau, one, ez):  # pragma: no cover
    """``1 / (1 + exp(z))`` where R >= τ off the diagonal, 0 elsewhere, in place on ``ez``."""
    n = r.shape[0]
    for i in range(n):
        for j in range(n):
            if i != j and r[i, j] >= tau:
                ez[i, j] = one / (ez[i, j] + one)
            else:
                ez[i, j] = 0.0


# ---------------------------------------------------------------- eq 4


def pairwise_distances(positions: np.ndarray) -> np.ndarray:
    """(N, N) Euclidean distances ||p_i - p_j|| of (N, 2) positions."""
    p = _floats(positions).reshape(-1, 2)
    dx = np.subtract.outer(p[:, 0], p[:, 0])
    dy = np.subtract.outer(p[:, 1], p[:, 1])
    # sqrt(dx² + dy²) rather than np.hypot, which is about 10x slower here.
    np.multiply(dx, dx, out=dx)
    np.multiply(dy, dy, out=dy)
    np.add(dx, dy, out=dx)
    return np.sqrt(dx, out=dx)


def relation_weights(
    attn: np.ndarray,
    positions: np.ndarray | None = None,
    d_th: float = 1.5,
    *,
    distances: np.ndarray | None = None,
) -> np.ndarray:
    """Eq 4: W_ij = Attn(h_i, h_j) · exp(-||p_i - p_j|| / d_th).

    Where Attn comes from is the caller's choice (see ``update_relation_graph``): by
    default eq 1's instantaneous strength, a hand-designed attention over spatial,
    motion and functional features; or a learned attention matrix fed back from the
    policy. Eq 5 divides each row by its maximum, so any per-row scale of Attn (such
    as a softmax over neighbours) cancels.

    Args:
        attn: (N, N) non-negative attention.
        positions: (N, 2) positions; not needed when ``distances`` is given.
        d_th: the paper's decay distance, 1.5 m.
        distances: (N, N) precomputed distances (saves recomputing them).

    Returns:
        (N, N) W with a zero diagonal.
    """
    d = pairwise_distances(positions) if distances is None else _floats(distances)
    w = np.multiply(d, -1.0 / d_th)
    np.exp(w, out=w)
    w *= attn
    np.fill_diagonal(w, 0.0)
    return w


# ---------------------------------------------------------------- eq 5


def motion_correlation(velocities: np.ndarray, v_still: float = 0.1) -> np.ndarray:
    """Eq 5's corr(v_i, v_j): motion-direction correlation mapped to [0, 1].

    corr = (1 + c)/2 with c = v_i·v_j / (max(|v_i|, v_still) · max(|v_j|, v_still)):
    the cosine of the angle between the two motion directions (1 same direction, 0.5
    perpendicular, 0 opposite) once both move faster than ``v_still``. Below that speed
    a direction is mostly tracking noise, so c fades linearly with the speed to 0 and
    corr to the neutral 0.5; a standing object (or the goal) is neutral to everything.

    Note the paper's reading: a pedestrian walking straight at the moving robot is
    anti-correlated (corr 0), so eq 5 drives that pair's R toward ω R(t) whatever its
    eq 1 strength; eq 1's closing-speed term only enters eq 5 through Attn.

    Returns:
        (N, N) symmetric corr in [0, 1] (the diagonal is not used by eq 5).
    """
    v = _floats(velocities).reshape(-1, 2)
    speed = np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])
    # Folding the 1/2 of (1 + c)/2 into u = v / (sqrt 2 · max(|v|, v_still)).
    u = v / (math.sqrt(2.0) * np.maximum(speed, v_still))[:, None]
    c = np.multiply.outer(u[:, 0], u[:, 0])
    tmp = np.multiply.outer(u[:, 1], u[:, 1])
    c += tmp
    c += 0.5
    # Rounding can leave 1 + 1e-16 for parallel motion.
    np.clip(c, 0.0, 1.0, out=c)
    return c


def temporal_update(
    strength_prev: np.ndarray, weights: np.ndarray, corr: np.ndarray, omega: float = 0.3
) -> np.ndarray:
    """Eq 5: R_ij(t+1) = ω R_ij(t) + (1 - ω) W_ij corr_ij / max_{k≠i} W_ik.

    A row whose weights are all 0 (a node related to nothing) has no normalised term:
    its pairs decay as ω R(t). With R(t) and corr in [0, 1] and W >= 0 the result is a
    convex blend of R(t) and a value in [0, 1], so it stays in [0, 1].

    Args:
        strength_prev: (N, N) R(t), aligned to the current nodes.
        weights: (N, N) W(t+1) from eq 4, >= 0 (the diagonal is ignored).
        corr: (N, N) corr(v_i, v_j) from ``motion_correlation``.
        omega: historical weight ω (0.3 at 10 Hz in the paper; see ``omega_for_period``).

    Returns:
        (N, N) R(t+1), not symmetric in general (the normaliser is per row), zero diagonal.
    """
    w = _floats(weights)
    n = len(w)
    if n and np.any(np.diagonal(w) != 0.0):
        w = w.copy()
        np.fill_diagonal(w, 0.0)
    rowmax = w.max(axis=1) if n else np.zeros(0)
    # Normalise first: W / max W stays in [0, 1] even for subnormal rows, where
    # (1 - ω) / max W would overflow to inf.
    r = np.zeros_like(w)
    np.divide(w, rowmax[:, None], out=r, where=rowmax[:, None] > 0.0)
    r *= corr
    r *= 1.0 - omega
    tmp = np.multiply(strength_prev, omega)
    r += tmp
    # A convex blend of values in [0, 1]; rounding may step a hair outside.
    np.clip(r, 0.0, 1.0, out=r)
    np.fill_diagonal(r, 0.0)
    return r


def omega_for_period(dt: float, rule: str = "time_constant", lo: float = 0.05, hi: float = 0.95) -> float:
    """Eq 5's historical weight ω for an update period ``dt`` (s), clipped to [lo, hi].

    The paper (section 4.3) gives ω = 0.35 at 8 Hz, 0.3 at 10 Hz (its balanced default)
    and 0.25 at 12 Hz, exactly ω = 0.3 - 0.025 (f - 10). Two rules:

    - ``"linear"``: that line, extrapolated. It reproduces the paper's three values but
      gives 0.05 at our 20 Hz, i.e. almost no history: a strength from 0.1 s ago would
      keep 0.25 % of its weight where the paper's 10 Hz default keeps 30 %.
    - ``"time_constant"`` (default): keep the paper's 10 Hz memory in seconds,
      ω = 0.3^(dt / 0.1 s). It equals 0.3 at 10 Hz and gives 0.548 at 20 Hz (0.222 at
      8 Hz, 0.366 at 12 Hz). The paper's 8/12 Hz values pair each rate with a scene
      (indoor, slow; outdoor, fast) and so mix two effects; this rule keeps only the
      balanced default's decay per second, which is what a faster update should keep.
    """
    if not dt > 0:
        raise ValueError(f"omega_for_period: expected dt > 0, got {dt!r}")
    if rule == "linear":
        omega = 0.3 - 0.025 * (1.0 / dt - 10.0)
    elif rule == "time_constant":
        omega = 0.3 ** (dt / 0.1)
    else:
        rules = ", ".join(_OMEGA_RULES)
        raise ValueError(f"omega_for_period: unknown rule {rule!r}; expected one of {rules}")
    return float(min(max(omega, lo), hi))


def prune(strength: np.ndarray, tau_r: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Redundant-relation pruning (section 3.2.2): remove edge e_ij where R_ij < τr.

    Returns:
        ``(pruned, edges)``: R with pruned pairs set to 0, and the (N, N) bool edge set
        R_ij >= τr (never a self pair).
    """
    r = _floats(strength)
    edges = r >= tau_r
    edges.reshape(-1)[:: len(r) + 1] = False
    return np.multiply(r, edges), edges


# ---------------------------------------------------------------- section 3.4


def confidence(strength: np.ndarray, edges: np.ndarray) -> float:
    """Conf(t) = (1/|E|) Σ_(i,j)∈E R_ij, the mean strength over the kept (directed) edges.

    With no edge at all there is nothing to trust: Conf = 0, below any τc, so the
    fallback planner engages.
    """
    e = np.asarray(edges, dtype=bool)
    count = int(np.count_nonzero(e))
    if count == 0:
        return 0.0
    return float(np.sum(strength, where=e)) / count


def graph_density(edges: np.ndarray) -> float:
    """D(t) = |E| / (|V| (|V| - 1) / 2), with |E| the unordered pairs having an edge.

    Our edges are directed (eq 5's normaliser is per row), so each unordered pair counts
    the share of its two directions kept: D = (directed edges) / (|V| (|V| - 1)), which
    is the paper's value for a symmetric edge set. 0 for fewer than two nodes.
    """
    e = np.asarray(edges, dtype=bool)
    n = len(e)
    if n < 2:
        return 0.0
    count = np.count_nonzero(e) - np.count_nonzero(e.diagonal())
    return int(count) / (n * (n - 1))


def mean_dynamic_speed(velocities: np.ndarray, dynamic_mask: np.ndarray) -> float:
    """V(t) = (1/|O_d|) Σ_(i∈O_d) ||v_i||, the mean speed (m/s) of the dynamic objects;
    0 when there is none."""
    v = np.asarray(velocities, dtype=float).reshape(-1, 2)[np.asarray(dynamic_mask, dtype=bool)]
    if len(v) == 0:
        return 0.0
    return float(np.sqrt(np.einsum("ij,ij->i", v, v)).sum()) / len(v)


def complexity(
    edges: np.ndarray,
    velocities: np.ndarray,
    dynamic_mask: np.ndarray,
    alpha_d: float = 0.6,
    alpha_v: float = 0.4,
) -> float:
    """Environmental complexity C(t) = α_d D(t) + α_v V(t) (section 3.4).

    D from ``graph_density(edges)``, V from ``mean_dynamic_speed`` in m/s as the paper
    writes it (unnormalised), so C can exceed 1 among fast vehicles.
    """
    return alpha_d * graph_density(edges) + alpha_v * mean_dynamic_speed(velocities, dynamic_mask)


def adaptive_rates(
    c: float,
    eta0: float = 0.001,
    eps0: float = 0.1,
    k_eta: float = 0.8,
    k_eps: float = 1.2,
    eps_max: float = 1.0,
) -> tuple[float, float]:
    """Eq 10: η(t) = η0 exp(-k_η C(t)), ε(t) = ε0 exp(k_ε C(t)).

    ε is a probability, so it is capped at ``eps_max`` (1); the paper's values reach it
    at C = ln(10)/1.2 ≈ 1.92.

    Returns:
        ``(eta, eps)``.
    """
    return float(eta0 * math.exp(-k_eta * c)), float(min(eps0 * math.exp(k_eps * c), eps_max))


# ---------------------------------------------------------------- eq 6


def relation_embedding(
    adjacency: np.ndarray, h: np.ndarray, w_h: np.ndarray, b_h: np.ndarray
) -> np.ndarray:
    """Eq 6: S_rel = (1/|V|) Σ_i Σ_j A_ij ReLU(W_h h_i + b_h), a plain numpy reference.

    The paper's A here is binary (A_ij = 1 where R_ij >= τr); any weighting works.

    Args:
        adjacency: (N, N) A.
        h: (N, F) node features.
        w_h: (H, F) hidden weights.
        b_h: (H,) hidden bias.

    Returns:
        (H,) relation embedding; zeros for an empty graph.
    """
    a = np.asarray(adjacency, dtype=float)
    w = np.asarray(w_h, dtype=float)
    n = len(a)
    if n == 0:
        return np.zeros(w.shape[0])
    hidden = np.asarray(h, dtype=float) @ w.T + np.asarray(b_h, dtype=float)
    np.maximum(hidden, 0.0, out=hidden)
    # Σ_j A_ij only scales node i's term: one row sum instead of an (N, N, H) product.
    return a.sum(axis=1) @ hidden / n
