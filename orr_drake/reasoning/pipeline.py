"""One tick of the dynamic relation graph: nodes from the estimates, then eqs 1, 4, 5,
pruning, eq 2, Conf(t), C(t) and eq 10.

Two implementations of the same tick, both pure functions of (previous graph, nodes):

- ``reference_relation_graph`` composes the public formulas of ``relations`` in float64,
  one whole-matrix call per formula: the specification, easy to read against the paper;
- ``update_relation_graph`` is what the ``RelationGraph`` LeafSystem calls and
  ``bench_relation_graph`` times. Small graphs go through one compiled loop
  (``_kernels.relation_core_nb``); large ones run the same formulas in float32 over blocks of
  rows (all of eqs 1, 4, 5 and pruning are row-local once a row is whole), with the
  constant factors folded into per-node vectors, so that the working set stays in the
  L2 cache; tests hold it to the reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from orr_drake._kernels import relation_core_nb
from orr_drake.objects import DYNAMIC, TARGET, RelationGraphState, SharedOnCopy, Tracks
from orr_drake.reasoning.relations import (
    ROBOT,
    RelationParams,
    adaptive_rates,
    adjacency,
    complexity,
    confidence,
    functional_coefficients,
    motion_correlation,
    node_classes,
    pair_geometry,
    prune,
    relation_strength,
    relation_weights,
    temporal_update,
)

#: Node ids of the robot and the goal; track nodes carry their (non-negative) track id.
ROBOT_ID, GOAL_ID = -1, -2

_ZERO2 = np.zeros((1, 2))


@dataclass(frozen=True, eq=False)
class NodeAttention(SharedOnCopy):
    """An attention matrix over graph nodes supplied from outside, e.g. the policy's GAT
    attention of the previous tick, for eq 4's Attn.

    ``values[a, b]`` is the attention of node ``node_ids[a]`` to ``node_ids[b]`` (ids as in
    ``RelationGraphState.node_ids``). Any per-row scale is fine (eq 5 normalises rows).
    """

    node_ids: np.ndarray  # (M,) int
    values: np.ndarray  # (M, M), finite, >= 0

    def __len__(self) -> int:
        return len(self.node_ids)

    @staticmethod
    def empty() -> NodeAttention:
        """No attention: eq 1's strength is used."""
        return NodeAttention(np.zeros(0, dtype=np.int64), np.zeros((0, 0)))


@dataclass(frozen=True, eq=False)
class GraphNodes:
    """The nodes of one tick: robot (0), goal (1), then the valid tracks grouped by type."""

    ids: np.ndarray  # (N,) int
    types: np.ndarray  # (N,) int: ROBOT, TARGET, then the track types
    positions: np.ndarray  # (N, 2) world frame
    velocities: np.ndarray  # (N, 2) world frame
    num_dropped: int  # track rows left out
    degraded: bool  # the robot's estimate was not finite


def empty_graph() -> RelationGraphState:
    """A graph without nodes: the state before the first tick."""
    z = np.zeros((0, 0))
    return RelationGraphState(
        node_ids=np.zeros(0, dtype=np.int64), node_types=np.zeros(0, dtype=np.int64),
        positions=np.zeros((0, 2)), velocities=np.zeros((0, 2)), strength=z, adjacency=z,
        weights=z, edges=np.zeros((0, 0), dtype=bool), confidence=0.0, complexity=0.0,
        learning_rate=0.0, exploration=0.0, raw_strength=z,
    )


def graph_nodes(
    goal: np.ndarray,
    pose: np.ndarray,
    velocity_estimate: np.ndarray,
    tracks: Tracks,
    previous: RelationGraphState | None = None,
) -> GraphNodes:
    """Nodes of the relation graph from the robot's estimates and the tracks.

    Nodes are the robot, the goal, then the tracks ordered by type (static, dynamic,
    target; input order within a type). The robot's velocity is ``v`` along its heading
    (``velocity_estimate = [v, w]``). Track rows with a non-finite position or velocity,
    a negative id or an id already seen are dropped. A non-finite pose or velocity
    estimate marks the tick ``degraded``: the robot keeps its previous position (the
    origin before any) and gets zero velocity.
    """
    goal = np.asarray(goal, dtype=float).reshape(2)
    pose = np.asarray(pose, dtype=float).reshape(-1)
    vel_est = np.asarray(velocity_estimate, dtype=float).reshape(-1)
    degraded = True
    if pose.shape == (3,) and vel_est.shape == (2,):
        px, py, th = pose.tolist()
        v, w = vel_est.tolist()
        # A sum is finite only if every term is (and no term is absurdly large); numpy's
        # order of ``pose.sum() + vel_est.sum()``.
        degraded = not math.isfinite((((0.0 + px) + py) + th) + ((0.0 + v) + w))
    if degraded:
        if previous is not None and len(previous):
            px, py = np.asarray(previous.positions[0], dtype=float).reshape(2).tolist()
        else:
            px = py = 0.0
        vx = vy = 0.0
    else:
        # numpy's cos / sin (not libm's: they differ on AVX-512 machines).
        vx, vy = v * float(np.cos(pose[2])), v * float(np.sin(pose[2]))

    ids = np.asarray(tracks.ids).reshape(-1)
    types = np.asarray(tracks.types).reshape(-1)
    pos = np.asarray(tracks.positions, dtype=float).reshape(-1, 2)
    vel = np.asarray(tracks.velocities, dtype=float).reshape(-1, 2)
    # A malformed Tracks (columns of different lengths) keeps only its complete rows.
    m = min(len(ids), len(types), len(pos), len(vel))
    total = max(len(ids), len(types), len(pos), len(vel))
    gx, gy = goal.tolist()
    node_ids, node_types, positions, velocities = _graph_nodes_nb(
        ids[:m].astype(np.int64, copy=False), types[:m].astype(np.int64, copy=False), pos[:m], vel[:m],
        px, py, vx, vy, gx, gy, ROBOT_ID, GOAL_ID, ROBOT, TARGET)
    return GraphNodes(node_ids, node_types, positions, velocities, total - (len(node_ids) - 2), degraded)


def graph_nodes_reference(
    goal: np.ndarray,
    pose: np.ndarray,
    velocity_estimate: np.ndarray,
    tracks: Tracks,
    previous: RelationGraphState | None = None,
) -> GraphNodes:
    """Plain numpy reference of ``graph_nodes`` (``_graph_nodes_nb``)."""
    goal = np.asarray(goal, dtype=float).reshape(2)
    pose = np.asarray(pose, dtype=float).reshape(-1)
    vel_est = np.asarray(velocity_estimate, dtype=float).reshape(-1)
    # A sum is finite only if every term is (and no term is absurdly large).
    degraded = not (pose.shape == (3,) and vel_est.shape == (2,)
                    and math.isfinite(float(pose.sum()) + float(vel_est.sum())))
    if degraded:
        robot_p = previous.positions[0] if previous is not None and len(previous) else np.zeros(2)
        robot_v = np.zeros(2)
    else:
        robot_p = pose[:2]
        robot_v = vel_est[0] * np.array([np.cos(pose[2]), np.sin(pose[2])])

    ids = np.asarray(tracks.ids).reshape(-1)
    types = np.asarray(tracks.types).reshape(-1)
    pos = np.asarray(tracks.positions, dtype=float).reshape(-1, 2)
    vel = np.asarray(tracks.velocities, dtype=float).reshape(-1, 2)
    # A malformed Tracks (columns of different lengths) keeps only its complete rows.
    m = min(len(ids), len(types), len(pos), len(vel))
    total = max(len(ids), len(types), len(pos), len(vel))
    ids = ids[:m].astype(np.int64, copy=False)
    types = types[:m].astype(np.int64, copy=False)
    pos, vel = pos[:m], vel[:m]
    ok = np.isfinite(pos.sum(axis=1) + vel.sum(axis=1)) & (ids >= 0)
    keep = np.flatnonzero(ok)
    kept_ids = ids[keep]
    # Trackers emit increasing ids; only otherwise is a repeated id possible.
    if len(kept_ids) > 1 and not bool((kept_ids[1:] > kept_ids[:-1]).all()):
        _, first = np.unique(kept_ids, return_index=True)
        keep = keep[np.sort(first)]
    # Tracks ordered static, dynamic, target (input order within a type): eq 1's
    # functional coefficients are then constant on a few rectangles of the pair matrix.
    keep = keep[np.argsort(node_classes(types[keep]), kind="stable")]

    node_ids = np.concatenate(((ROBOT_ID, GOAL_ID), ids[keep]))
    node_types = np.concatenate(((ROBOT, TARGET), types[keep]))
    positions = np.concatenate((robot_p[None, :], goal[None, :], pos[keep]))
    velocities = np.concatenate((robot_v[None, :], _ZERO2, vel[keep]))
    return GraphNodes(node_ids, node_types, positions, velocities, total - len(keep), degraded)


def _lookup(known: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index in ``known`` of each of ``ids`` and whether it was found."""
    known = np.asarray(known).astype(np.int64, copy=False)
    if len(known) == 0:
        return np.zeros(len(ids), dtype=np.intp), np.zeros(len(ids), dtype=bool)
    order = np.argsort(known, kind="stable")
    sorted_ids = known[order]
    pos = np.minimum(np.searchsorted(sorted_ids, ids), len(known) - 1)
    return order[pos], sorted_ids[pos] == ids


def align_strength(
    prev_ids: np.ndarray, prev_strength: np.ndarray | None, ids: np.ndarray, fallback: np.ndarray
) -> np.ndarray:
    """R(t) of the previous tick re-indexed to the current nodes by node id.

    Pairs whose two nodes both existed keep their previous strength; a pair with a new
    node takes ``fallback`` (eq 1's instantaneous strength), as if it had always had it.
    """
    if prev_strength is None or len(prev_strength) != len(prev_ids):
        return fallback
    if len(prev_ids) == len(ids) and np.array_equal(prev_ids, ids):
        return prev_strength
    src, found = _lookup(prev_ids, ids)
    dst = np.flatnonzero(found)
    out = fallback.copy()
    out[np.ix_(dst, dst)] = prev_strength[np.ix_(src[dst], src[dst])]
    return out


def external_attention(attention: NodeAttention | None, ids: np.ndarray) -> np.ndarray | None:
    """The external attention re-indexed to the current nodes, or None when it is absent,
    malformed (not square, not finite, negative) or misses any current node.

    A node the attention has not seen yet (a track born this tick) sends the whole tick
    back to eq 1's strength rather than mixing two attention scales in one row.
    """
    if attention is None or len(attention.node_ids) == 0:
        return None
    values = np.asarray(attention.values, dtype=float)
    m = len(attention.node_ids)
    if values.shape != (m, m):
        return None
    idx, found = _lookup(attention.node_ids, ids)
    if not found.all():
        return None
    attn = values[np.ix_(idx, idx)]
    if not np.all(np.isfinite(attn)) or np.any(attn < 0.0):
        return None
    return attn


def reference_relation_graph(
    previous: RelationGraphState | None,
    nodes: GraphNodes,
    params: RelationParams,
    omega: float,
    attention: NodeAttention | None = None,
) -> RelationGraphState:
    """One tick of the relation graph from the public formulas, in float64.

    1. eq 1: instantaneous strength R⁰ of every pair from distance, closing speed and
       the functional coefficients;
    2. eq 4: W = Attn ⊙ exp(-d/d_th), with Attn = R⁰ (hand-designed attention over the
       spatial, motion and functional features) unless ``attention`` covers every node;
    3. eq 5: R = ω R(t) + (1 - ω) W corr / max_k W_ik, with R(t) the previous raw strength
       aligned by node id (new pairs start from R⁰);
    4. pruning at τr, eq 2's adjacency of the pruned strength, Conf(t), C(t), eq 10.

    Conf(t) is forced to 0 when ``nodes.degraded`` so that the fallback engages.
    """
    p = params
    ids, types, pos, vel = nodes.ids, nodes.types, nodes.positions, nodes.velocities
    d, closing = pair_geometry(pos, vel)
    functional = functional_coefficients(types, types, p.table())
    r0 = relation_strength(d, closing, functional, p.alpha, p.beta, p.gamma, p.d_max, p.v_max)
    attn = external_attention(attention, ids)
    weights = relation_weights(r0 if attn is None else attn, d_th=p.d_th, distances=d)
    corr = motion_correlation(vel, p.v_still)
    prev_ids = previous.node_ids if previous is not None else np.zeros(0, dtype=np.int64)
    prev_r = previous.raw_strength if previous is not None else None
    r = temporal_update(align_strength(prev_ids, prev_r, ids, r0), weights, corr, omega)
    pruned, edges = prune(r, p.tau_r)
    conf = 0.0 if nodes.degraded else confidence(pruned, edges)
    return _finish(nodes, p, r, pruned, edges, weights, conf, attn is not None)


def _finish(
    nodes: GraphNodes,
    p: RelationParams,
    raw: np.ndarray,
    pruned: np.ndarray,
    edges: np.ndarray,
    weights: np.ndarray,
    conf: float,
    external: bool,
) -> RelationGraphState:
    """Eq 2, C(t), eq 10 and the graph value."""
    c = complexity(edges, nodes.velocities, nodes.types == DYNAMIC, p.alpha_d, p.alpha_v)
    eta, eps = adaptive_rates(c, p.eta0, p.eps0, p.k_eta, p.k_eps, p.eps_max)
    return RelationGraphState(
        node_ids=nodes.ids, node_types=nodes.types, positions=nodes.positions,
        velocities=nodes.velocities, strength=pruned, adjacency=adjacency(pruned, p.tau),
        weights=weights, edges=edges, confidence=conf, complexity=c, learning_rate=eta,
        exploration=eps, raw_strength=raw, external_attention=external, degraded=nodes.degraded,
        num_dropped=nodes.num_dropped,
    )


#: Up to this many nodes ``update_relation_graph`` runs eqs 1, 4 and 5 in one compiled
#: loop (numpy's per-call overhead dominates small graphs); above it, the blocked float32
#: numpy path below wins because numpy's vectorised exp beats the scalar loop.
KERNEL_MAX_NODES = 160


def _update_small(
    previous: RelationGraphState | None,
    nodes: GraphNodes,
    p: RelationParams,
    omega: float,
    attn: np.ndarray | None,
    f: np.dtype,
) -> RelationGraphState:
    """``update_relation_graph`` for small graphs, via ``_kernels.relation_core_nb``."""
    ids, n = nodes.ids, len(nodes.ids)
    prev_r = previous.raw_strength if previous is not None else None
    prev_ids = previous.node_ids if previous is not None else ids[:0]
    if prev_r is not None and len(prev_r) == len(prev_ids) and len(prev_r):
        src = _source_rows_nb(np.asarray(prev_ids).astype(np.int64, copy=False), ids)
    else:
        src = np.full(n, -1, dtype=np.int64)
        prev_r = np.zeros((0, 0))
    weights = np.empty((n, n))
    raw = np.empty((n, n))
    types = nodes.types
    relation_core_nb(
        np.ascontiguousarray(nodes.positions, dtype=np.float64),
        np.ascontiguousarray(nodes.velocities, dtype=np.float64),
        _classes_nb(types) if types.dtype.kind == "i" else node_classes(types).astype(np.int64),
        _scaled_table(p),
        float(p.alpha), float(p.beta), float(p.d_max), float(p.v_max), float(p.d_th), float(p.v_still),
        float(omega), np.ascontiguousarray(prev_r, dtype=np.float64), src,
        np.zeros((0, 0)) if attn is None else np.ascontiguousarray(attn, dtype=np.float64),
        weights, raw,
    )
    weights, raw = weights.astype(f, copy=False), raw.astype(f, copy=False)
    edges = np.empty((n, n), dtype=bool)
    pruned = np.empty_like(raw)
    # τr as numpy compares it with the matrix: rounded to the matrix's dtype.
    count, diagonal, speeds = _prune_nb(raw, raw.dtype.type(p.tau_r), p.tau_r <= 0.0, types,
                                        nodes.velocities, DYNAMIC, edges, pruned)
    conf = 0.0 if nodes.degraded or count == 0 else float(pruned.sum(dtype=np.float64)) / count
    # C(t) = α_d D(t) + α_v V(t) as ``complexity`` computes it, from the counts above.
    density = (count - diagonal) / (n * (n - 1)) if n >= 2 else 0.0
    speed = float(speeds.sum()) / len(speeds) if len(speeds) else 0.0
    c = p.alpha_d * density + p.alpha_v * speed
    eta, eps = adaptive_rates(c, p.eta0, p.eps0, p.k_eta, p.k_eps, p.eps_max)
    return RelationGraphState(
        node_ids=nodes.ids, node_types=nodes.types, positions=nodes.positions,
        velocities=nodes.velocities, strength=pruned, adjacency=adjacency(pruned, p.tau),
        weights=weights, edges=edges, confidence=conf, complexity=c, learning_rate=eta,
        exploration=eps, raw_strength=raw, external_attention=attn is not None, degraded=nodes.degraded,
        num_dropped=nodes.num_dropped,
    )


_SCALED_TABLES: dict[tuple[float, ...], np.ndarray] = {}


def _scaled_table(p: RelationParams) -> np.ndarray:
    """``γ · p.table()`` as a contiguous float64 array, computed once per parameter set (left
    writeable, so that ``relation_core_nb`` keeps its one compiled signature; never written)."""
    key = (p.gamma, p.f_obstacle, p.f_dynamic, p.f_target, p.f_other)
    t = _SCALED_TABLES.get(key)
    if t is None:
        t = _SCALED_TABLES[key] = np.ascontiguousarray(p.gamma * p.table(), dtype=np.float64)
    return t


# Compiled loops of ``graph_nodes`` and ``_update_small``: the plain versions' numpy
# operations element by element, in their order (no fastmath), with numpy's rules for
# ties (stable sorts) and NaN.


@njit(cache=True, error_model="numpy")
def _classes_nb(types):  # pragma: no cover
    """``relations.node_classes(types)`` as int64 (the table's lookup with clipped index)."""
    lut = (1, 0, 1, 2, 3, 1)
    out = np.empty(types.shape[0], dtype=np.int64)
    for i in range(types.shape[0]):
        out[i] = lut[min(max(types[i] + 2, 0), 5)]
    return out


@njit(cache=True, error_model="numpy")
def _graph_nodes_nb(ids, types, pos, vel, rpx, rpy, rvx, rvy, gx, gy, robot_id, goal_id, robot_type,
                    target_type):  # pragma: no cover
    """``graph_nodes_reference``'s rows: the robot, the goal, then the valid tracks (finite,
    id >= 0, first of a repeated id) ordered by class, input order within a class."""
    m = ids.shape[0]
    keep = np.empty(m, dtype=np.int64)
    k = 0
    for i in range(m):
        if ids[i] >= 0 and np.isfinite(((0.0 + pos[i, 0]) + pos[i, 1]) + ((0.0 + vel[i, 0]) + vel[i, 1])):
            keep[k] = i
            k += 1
    increasing = True
    for q in range(1, k):
        if not ids[keep[q]] > ids[keep[q - 1]]:
            increasing = False
            break
    if not increasing:  # np.unique's first occurrences, in input order
        kk = 0
        for q in range(k):
            i = keep[q]
            seen = False
            for r in range(kk):
                if ids[keep[r]] == ids[i]:
                    seen = True
                    break
            if not seen:
                keep[kk] = i
                kk += 1
        k = kk
    cls = _classes_nb(types)
    node_ids = np.empty(k + 2, dtype=np.int64)
    node_types = np.empty(k + 2, dtype=np.int64)
    positions = np.empty((k + 2, 2))
    velocities = np.empty((k + 2, 2))
    node_ids[0], node_ids[1] = robot_id, goal_id
    node_types[0], node_types[1] = robot_type, target_type
    positions[0, 0], positions[0, 1], positions[1, 0], positions[1, 1] = rpx, rpy, gx, gy
    velocities[0, 0], velocities[0, 1], velocities[1, 0], velocities[1, 1] = rvx, rvy, 0.0, 0.0
    j = 2
    for c in range(4):  # a stable sort by class
        for q in range(k):
            i = keep[q]
            if cls[i] == c:
                node_ids[j] = ids[i]
                node_types[j] = types[i]
                positions[j, 0], positions[j, 1] = pos[i, 0], pos[i, 1]
                velocities[j, 0], velocities[j, 1] = vel[i, 0], vel[i, 1]
                j += 1
    return node_ids, node_types, positions, velocities


@njit(cache=True, error_model="numpy")
def _stable_order(keys):  # pragma: no cover
    """``np.argsort(keys, kind="stable")`` of integers: an insertion sort (node ids come in a
    few sorted runs, so it stays near linear)."""
    n = keys.shape[0]
    idx = np.arange(n)
    for a in range(1, n):
        i = idx[a]
        b = a - 1
        while b >= 0 and keys[idx[b]] > keys[i]:
            idx[b + 1] = idx[b]
            b -= 1
        idx[b + 1] = i
    return idx


@njit(cache=True, error_model="numpy")
def _source_rows_nb(known, ids):  # pragma: no cover
    """``_lookup(known, ids)``'s rows where found, -1 elsewhere: the first row of
    ``known`` holding each id."""
    m = known.shape[0]
    order = _stable_order(known)
    src = np.full(ids.shape[0], -1, dtype=np.int64)
    for i in range(ids.shape[0]):
        v = ids[i]
        lo, hi = 0, m
        while lo < hi:
            mid = lo + ((hi - lo) >> 1)
            if known[order[mid]] < v:
                lo = mid + 1
            else:
                hi = mid
        if lo < m and known[order[lo]] == v:
            src[i] = order[lo]
    return src


@njit(cache=True, error_model="numpy")
def _prune_nb(raw, tau_r, no_self, types, velocities, dynamic, edges, pruned):  # pragma: no cover
    """Pruning at τr into ``edges`` / ``pruned`` (``raw * edges``); returns the edge count,
    the self edges among them and the dynamic nodes' speeds (``complexity``'s D and V)."""
    n = raw.shape[0]
    count = 0
    diagonal = 0
    for i in range(n):
        for j in range(n):
            e = raw[i, j] >= tau_r and not (no_self and i == j)
            edges[i, j] = e
            pruned[i, j] = raw[i, j] if e else raw[i, j] * 0.0
            if e:
                count += 1
                if i == j:
                    diagonal += 1
    speeds = np.empty(n)
    nd = 0
    for i in range(n):
        if types[i] == dynamic:
            vx = velocities[i, 0]
            vy = velocities[i, 1]
            speeds[nd] = math.sqrt(vx * vx + vy * vy)
            nd += 1
    return count, diagonal, speeds[:nd]


#: Pairs per row block of ``update_relation_graph``: its float32 scratch (five blocks of
#: this size, 1.25 MiB) stays in a core's L2 cache, where an elementwise pass runs about
#: 2-3x faster than over a whole 500 x 500 matrix (measured best of 16k-300k pairs).
BLOCK_PAIRS = 65536

# eq 1's F is added as constants on rectangles of equal node class when the nodes form
# at most this many runs of one class and the matrix is large enough for the rectangles'
# fixed cost (a few µs each) to beat a gather over every pair (a few ns each).
_MAX_RUNS = 8
_MIN_NODES_FOR_RECTS = 128


def _class_runs(cls: np.ndarray) -> list[tuple[int, int, int]]:
    """Maximal runs ``(start, stop, class)`` of equal node class, in node order."""
    if len(cls) == 0:
        return []
    cuts = (np.flatnonzero(cls[1:] != cls[:-1]) + 1).tolist()
    starts, stops = [0, *cuts], [*cuts, len(cls)]
    return [(a, b, int(cls[a])) for a, b in zip(starts, stops, strict=True)]


def _functional_rects(
    cls: np.ndarray, table: np.ndarray
) -> tuple[float, list[tuple[int, int, int, int, float]]] | None:
    """γF as a base value plus ``(row0, row1, col0, col1, value)`` rectangles to add, or
    None when the node classes are too fragmented for that to pay."""
    runs = _class_runs(cls)
    if len(runs) > _MAX_RUNS or len(cls) < _MIN_NODES_FOR_RECTS:
        return None
    sizes = np.bincount(cls, minlength=4)
    big = int(np.argmax(sizes))
    base = float(table[big, big])
    rects = [(ra, rb, ca, cb, float(table[kr, kc]) - base)
             for ra, rb, kr in runs for ca, cb, kc in runs if table[kr, kc] != base]
    return base, rects


def _clip(a: np.ndarray, lo: float, hi: float, out: np.ndarray) -> None:
    """np.clip into ``out``; two plain ufunc calls on small arrays, where np.clip's
    Python wrapper costs more than the arithmetic."""
    if a.size < 16384:
        np.maximum(a, lo, out=out)
        np.minimum(out, hi, out=out)
    else:
        np.clip(a, lo, hi, out=out)


def update_relation_graph(
    previous: RelationGraphState | None,
    nodes: GraphNodes,
    params: RelationParams,
    omega: float,
    attention: NodeAttention | None = None,
    dtype: type = np.float32,
) -> RelationGraphState:
    """One tick of the relation graph: ``reference_relation_graph``'s formulas, fast.

    The (N, N) matrices come out in ``dtype`` (float32: strengths live in [0, 1], where
    its 6e-8 resolution is far below any threshold). Constant factors are folded into
    per-node vectors (positions scaled by α/d_max, velocities by -β/v_max, eq 5's
    (1 - ω)/max_k W_ik into one side of corr's outer product); on large graphs eq 1's γF
    is added as constants on the rectangles where node classes are constant
    (``graph_nodes`` groups nodes by type); rows are processed in blocks of about
    ``BLOCK_PAIRS`` pairs.

    Against the float64 reference it differs by float32 rounding (< 1e-5 here), and in
    one corner: a node farther than ~130 m from every other node (d/d_th > 87) has
    weights that underflow to 0 in float32, so its row is treated as unrelated (it only
    decays as ω R) where float64 would still normalise weights of ~1e-38.
    """
    p = params
    ids, types, pos, vel = nodes.ids, nodes.types, nodes.positions, nodes.velocities
    n = len(ids)
    f = np.dtype(dtype)
    attn = None if attention is None else external_attention(attention, ids)
    if n <= KERNEL_MAX_NODES:
        return _update_small(previous, nodes, p, omega, attn, f)

    # Per-node vectors in float64, rounded once: q = κ p with κ = α/d_max (so the pair
    # distance comes out as eq 1's α d/d_max), m = -β v / v_max (eq 1's motion term is
    # (q_i - q_j)·(m_i - m_j) / |q_i - q_j|), u = v / (√2 max(|v|, v_still)) and 1/2
    # (eq 5's corr = 1/2 + u_i·u_j).
    # With α = 0 any κ > 0 works: min(κ d, α) = 0 leaves no spatial term.
    kappa = (p.alpha if p.alpha > 0.0 else 1.0) / p.d_max
    per_node = np.empty((7, n))
    np.multiply(pos.T, kappa, out=per_node[0:2])
    np.multiply(vel.T, -p.beta / p.v_max, out=per_node[2:4])
    speed = np.sqrt(np.einsum("ij,ij->i", vel, vel))
    np.divide(vel.T, np.sqrt(2.0) * np.maximum(speed, p.v_still), out=per_node[4:6])
    per_node[6] = 0.5
    per_node = per_node.astype(f)
    geo, unit, corr_rows = per_node[0:4], per_node[4:6], per_node[4:7]
    cls = node_classes(types)
    table = p.gamma * p.table()
    rects = _functional_rects(cls, table) if n >= _MIN_NODES_FOR_RECTS else None
    base = 0.0 if rects is None else rects[0]
    # α + γF_ij = gathered[i, cls[j]]
    gathered = (table + p.alpha)[cls].astype(f) if rects is None else None
    clip_top = p.alpha + p.beta + float(table.max()) > 1.0
    exp_scale = -1.0 / (kappa * p.d_th)
    tiny = float(np.finfo(f).tiny)

    # eq 5's history R(t), re-indexed by node id.
    prev_r = previous.raw_strength if previous is not None else None
    prev_ids = previous.node_ids if previous is not None else ids[:0]
    if prev_r is None or len(prev_r) != len(prev_ids) or len(prev_r) == 0:
        history = "new"
    elif len(prev_ids) == n and bool((prev_ids == ids).all()):
        history = "same"
    else:
        history = "aligned"
        src, found = _lookup(prev_ids, ids)
        found_cols = np.flatnonzero(found)
        src_cols = src[found_cols]

    weights = np.empty((n, n), dtype=f)
    raw = np.empty((n, n), dtype=f)
    rows = max(1, min(n, BLOCK_PAIRS // max(n, 1)))
    # eq 1 and exp(-d/d_th) are symmetric: with several blocks, each block computes its
    # columns from its own first row on and copies the rest, transposed, from the rows
    # above. With a learned Attn, W is not symmetric and every pair is computed.
    symmetric = attn is None and n > rows
    r0_full = np.empty((n, n), dtype=f) if symmetric and history != "same" else None
    scratch = np.empty((5, rows * n), dtype=f)
    arange = np.arange(rows)
    for i0 in range(0, n, rows):
        i1 = min(n, i0 + rows)
        blk = i1 - i0
        c0 = i0 if symmetric else 0
        s5 = scratch[:, :blk * (n - c0)].reshape(5, blk, n - c0)
        a_, b_, c_, d_, _ = s5
        diag = (arange[:blk], arange[:blk] + (i0 - c0))
        # eq 1's geometry: a_ = α d_ij / d_max, c_ = (q_i - q_j)·(m_i - m_j).
        np.subtract(geo[:, i0:i1, None], geo[:, None, c0:], out=s5[0:4])
        np.multiply(s5[2:4], s5[0:2], out=s5[2:4])
        np.multiply(s5[0:2], s5[0:2], out=s5[0:2])
        np.add(a_, b_, out=a_)
        np.add(c_, d_, out=c_)
        # A pair at one point (a node with itself, too) has no line of sight: the 1e-30
        # keeps its motion term at 0/1e-15 = 0 and is below rounding for any other pair.
        np.add(a_, 1e-30, out=a_)
        np.sqrt(a_, out=a_)
        # eq 1's motion term β closing / v_max, clipped to [-β, β].
        np.divide(c_, a_, out=c_)
        _clip(c_, -p.beta, p.beta, out=c_)
        # eq 1: b_ = R⁰ = max(0, α - min(α d/d_max, α) + motion + γF).
        np.minimum(a_, p.alpha, out=b_)
        if rects is None:
            gathered[i0:i1].take(cls[c0:], axis=1, out=d_)
            np.subtract(d_, b_, out=b_)
            np.add(b_, c_, out=b_)
        else:
            np.subtract(p.alpha + base, b_, out=b_)
            np.add(b_, c_, out=b_)
            for ra, rb, ca, cb, value in rects[1]:
                lo, hi, left = max(ra, i0), min(rb, i1), max(ca, c0)
                if lo < hi and left < cb:
                    b_[lo - i0:hi - i0, left - c0:cb - c0] += value
        if clip_top:
            _clip(b_, 0.0, 1.0, out=b_)
        else:
            np.maximum(b_, 0.0, out=b_)
        b_[diag] = 0.0
        # eq 4: W = Attn exp(-d/d_th).
        w_ = weights[i0:i1, c0:]
        np.multiply(a_, exp_scale, out=w_)
        np.exp(w_, out=w_)
        if attn is None:
            np.multiply(w_, b_, out=w_)  # R⁰'s zero diagonal zeroes W's
        else:
            np.multiply(w_, attn[i0:i1], out=w_)
            w_[diag] = 0.0
        r0_rows = b_
        if symmetric:
            if i0:
                weights[i0:i1, :i0] = weights[:i0, i0:i1].T
            if r0_full is not None:
                r0_full[i0:i1, c0:] = b_
                if i0:
                    r0_full[i0:i1, :i0] = r0_full[:i0, i0:i1].T
                r0_rows = r0_full[i0:i1]
        # eq 5 on whole rows: c_ = (1 - ω) W corr / max_k W_ik = W s_i (1/2 + u_i·u_j),
        # s_i the row factor: finite (at most 0.5/tiny) for a row of zero weights, whose
        # terms stay 0. (In float32, W underflows only beyond ~130 m: exp(-87).)
        w_ = weights[i0:i1]
        s5 = scratch[:, :blk * n].reshape(5, blk, n)
        c_, d_ = s5[2], s5[3]
        scale = np.maximum(np.maximum.reduce(w_, axis=1), tiny)
        np.divide(1.0 - omega, scale, out=scale)
        scaled = np.multiply(corr_rows[:, i0:i1], scale)  # s u_x, s u_y, s/2
        np.multiply(scaled[0:2, :, None], unit[:, None, :], out=s5[2:4])
        np.add(c_, d_, out=c_)
        np.add(c_, scaled[2, :, None], out=c_)
        np.multiply(c_, w_, out=c_)
        # eq 5: + ω R(t); a pair with a new node takes R⁰ as its R(t).
        if history == "same":
            np.multiply(prev_r[i0:i1], omega, out=d_)
        else:
            np.multiply(r0_rows, omega, out=d_)
            if history == "aligned":
                fr = np.flatnonzero(found[i0:i1])
                d_[np.ix_(fr, found_cols)] = prev_r[np.ix_(src[i0 + fr], src_cols)] * omega
        np.add(c_, d_, out=c_)
        # Rounding may step a hair outside the convex blend's [0, 1].
        r_ = raw[i0:i1]
        _clip(c_, 0.0, 1.0, out=r_)
        r_[arange[:blk], arange[:blk] + i0] = 0.0
    # Pruning at τr, over the whole matrix at once.
    edges = np.greater_equal(raw, p.tau_r)
    if p.tau_r <= 0.0:  # else R's zero diagonal already keeps self pairs out
        edges.reshape(-1)[:: n + 1] = False
    pruned = np.multiply(raw, edges)
    count = int(np.count_nonzero(edges))
    # ``pruned`` is 0 off the edges, so its plain sum is Conf(t)'s sum over E.
    conf = 0.0 if nodes.degraded or count == 0 else float(np.einsum("ij->", pruned)) / count
    return _finish(nodes, p, raw, pruned, edges, weights, conf, attn is not None)
