"""The relation-graph formulas (eqs 1, 2, 4, 5, 6, 10, pruning, Conf, C) on hand-computed
cases, their properties, the fast tick against the reference, and the RelationGraph
LeafSystem (latency, history, determinism, robustness)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator

from orr_drake.bench.relation_graph import bench_relation_graph
from orr_drake.config import load_scenario
from orr_drake.objects import DYNAMIC, STATIC, TARGET, Tracks
from orr_drake.reasoning import (
    GOAL_ID,
    PAPER_OMEGA,
    ROBOT,
    ROBOT_ID,
    GraphNodes,
    NodeAttention,
    RelationParams,
    adaptive_rates,
    adjacency,
    complexity,
    confidence,
    functional_coefficients,
    graph_density,
    graph_nodes,
    mean_dynamic_speed,
    motion_correlation,
    omega_for_period,
    pair_geometry,
    pairwise_distances,
    params_for_scenario,
    prune,
    reference_relation_graph,
    relation_embedding,
    relation_strength,
    relation_weights,
    temporal_update,
    update_relation_graph,
)
from orr_drake.systems.relation_graph import RelationGraph


def sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-x))


# The hand-worked scene: robot R at (0, 0) driving +x at 1 m/s, goal G at (4, 0),
# a pedestrian D at (0, 3) walking (0.6, -0.8), a chair S at (4, 3).
P4 = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 3.0], [4.0, 3.0]])
V4 = np.array([[1.0, 0.0], [0.0, 0.0], [0.6, -0.8], [0.0, 0.0]])
T4 = np.array([ROBOT, TARGET, DYNAMIC, STATIC])
R, G, D, S = range(4)


def sym(pairs: dict[tuple[int, int], float], n: int = 4) -> np.ndarray:
    m = np.zeros((n, n))
    for (i, j), v in pairs.items():
        m[i, j] = m[j, i] = v
    return m


# Distances 3-4-5 triangles; closing speed = -(p_j - p_i)·(v_j - v_i) / d.
D4 = sym({(R, G): 4, (R, D): 3, (R, S): 5, (G, D): 5, (G, S): 3, (D, S): 4})
CLOSING4 = sym({
    (R, G): -(4 * -1 + 0 * 0) / 4,  # 1.0: the robot drives at the goal
    (R, D): -(0 * -0.4 + 3 * -0.8) / 3,  # 0.8
    (R, S): -(4 * -1 + 3 * 0) / 5,  # 0.8
    (G, D): -(-4 * 0.6 + 3 * -0.8) / 5,  # 0.96
    (G, S): 0.0,
    (D, S): -(4 * -0.6 + 0 * 0.8) / 4,  # 0.6
})
F4 = sym({(R, G): 0.8, (R, D): 0.5, (R, S): 0.2, (G, D): 0.2, (G, S): 0.2, (D, S): 0.2})
# eq 1 with d_max = 10, v_max = 4: 0.4 (10 - d)/10 + 0.3 closing/4 + 0.3 F.
R0_4 = sym({
    (R, G): 0.4 * 6 / 10 + 0.3 * 1.0 / 4 + 0.3 * 0.8,  # 0.555
    (R, D): 0.4 * 7 / 10 + 0.3 * 0.8 / 4 + 0.3 * 0.5,  # 0.49
    (R, S): 0.4 * 5 / 10 + 0.3 * 0.8 / 4 + 0.3 * 0.2,  # 0.32
    (G, D): 0.4 * 5 / 10 + 0.3 * 0.96 / 4 + 0.3 * 0.2,  # 0.332
    (G, S): 0.4 * 7 / 10 + 0.0 + 0.3 * 0.2,  # 0.34
    (D, S): 0.4 * 6 / 10 + 0.3 * 0.6 / 4 + 0.3 * 0.2,  # 0.345
})


# ---------------------------------------------------------------- eq 1


def test_pair_geometry_hand_case():
    d, closing = pair_geometry(P4, V4)
    np.testing.assert_allclose(d, D4, atol=1e-12)
    np.testing.assert_allclose(closing, CLOSING4, atol=1e-12)
    np.testing.assert_allclose(pairwise_distances(P4), D4, atol=1e-12)


def test_closing_speed_sign_and_coincident_points():
    p = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 0.0]])
    v = np.array([[0.0, 0.0], [-1.5, 0.0], [1.0, 0.0]])  # 1 approaches 0, 2 recedes
    d, closing = pair_geometry(p, v)
    assert closing[0, 1] == pytest.approx(1.5) and closing[0, 2] == pytest.approx(-1.0)
    assert d[1, 2] == 0.0 and closing[1, 2] == 0.0  # same point: no line of sight


def test_functional_coefficients_table():
    f = functional_coefficients(T4, T4)
    np.testing.assert_allclose(f[np.triu_indices(4, 1)], F4[np.triu_indices(4, 1)])
    types = np.array([ROBOT, DYNAMIC, STATIC, TARGET, 7])  # 7: unknown -> static
    f = functional_coefficients(types, types)
    assert f[0, 3] == 0.8 and f[0, 1] == 0.5 and f[1, 1] == 0.5 and f[0, 2] == 0.2
    assert f[2, 2] == 0.2 and f[1, 3] == 0.2 and f[2, 3] == 0.2 and f[3, 3] == 0.0
    assert f[0, 0] == 0.0 and f[0, 4] == 0.2 and f[1, 4] == 0.2
    np.testing.assert_array_equal(f, f.T)


def test_relation_strength_hand_case():
    r = relation_strength(D4, CLOSING4, F4)
    np.testing.assert_allclose(r, R0_4, atol=1e-12)
    assert r[R, G] == pytest.approx(0.555) and r[D, S] == pytest.approx(0.345)


def test_relation_strength_clips_each_term_and_the_sum():
    # Beyond d_max the spatial term is 0 (not negative); a fast receding pair is clipped
    # at -β; a negative sum is clipped to 0; weights summing over 1 are clipped to 1.
    d = np.array([[0.0, 15.0], [15.0, 0.0]])
    receding = np.array([[0.0, -40.0], [-40.0, 0.0]])
    f = np.array([[0.0, 0.2], [0.2, 0.0]])
    assert relation_strength(d, np.zeros((2, 2)), f)[0, 1] == pytest.approx(0.3 * 0.2)
    assert relation_strength(d, receding, f)[0, 1] == 0.0  # 0 - 0.3 + 0.06 < 0
    near = np.array([[0.0, 1.0], [1.0, 0.0]])
    approaching = -receding
    r = relation_strength(near, approaching, f * 5, alpha=1.0, beta=1.0, gamma=1.0)
    assert r[0, 1] == 1.0 and r[0, 0] == 0.0


# ---------------------------------------------------------------- eq 2


def test_adjacency_hand_case():
    r = sym({(0, 1): 0.5, (0, 2): 0.1, (1, 2): 0.3}, 3)
    mean = (0.5 + 0.1 + 0.3) * 2 / 6  # 0.3
    std = math.sqrt((0.5**2 + 0.1**2 + 0.3**2) * 2 / 6 - mean**2)  # 0.1633
    a = adjacency(r, tau=0.3)
    expected = sym({(0, 1): sigmoid((0.5 - mean) / std), (0, 2): 0.0, (1, 2): sigmoid((0.3 - mean) / std)}, 3)
    np.testing.assert_allclose(a, expected, atol=1e-12)
    assert a[1, 2] == pytest.approx(0.5)  # R = mean: sigmoid(0)


def test_adjacency_constant_strength_and_tiny_graphs():
    r = np.full((3, 3), 0.4)
    np.fill_diagonal(r, 0.0)
    a = adjacency(r)
    assert np.all(a[~np.eye(3, dtype=bool)] == 0.5) and np.all(np.diag(a) == 0.0)
    assert adjacency(np.zeros((1, 1))).shape == (1, 1) and adjacency(np.zeros((0, 0))).shape == (0, 0)


# ---------------------------------------------------------------- eq 4


def test_relation_weights_hand_case():
    w = relation_weights(R0_4, P4)
    assert w[R, G] == pytest.approx(0.555 * math.exp(-4 / 1.5))
    assert w[D, S] == pytest.approx(0.345 * math.exp(-4 / 1.5))
    assert w[G, S] == pytest.approx(0.34 * math.exp(-3 / 1.5))
    assert np.all(np.diag(w) == 0.0)
    np.testing.assert_array_equal(w, relation_weights(R0_4, distances=D4))


# ---------------------------------------------------------------- eq 5


def test_motion_correlation_hand_case():
    v = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, 0.0], [0.05, 0.0], [0.0, 0.0]])
    c = motion_correlation(v, v_still=0.1)
    assert c[0, 1] == pytest.approx(0.5)  # perpendicular
    assert c[0, 2] == pytest.approx(0.0)  # opposite
    assert c[1, 2] == pytest.approx(0.5)
    # A slow object's direction counts in proportion to its speed over v_still:
    # c = 0.05 / (1 * 0.1) = 0.5 -> corr 0.75; with the opposite mover -0.5 -> 0.25.
    assert c[0, 3] == pytest.approx((1 + 0.05 / (1 * 0.1)) / 2)
    assert c[2, 3] == pytest.approx((1 - 3 * 0.05 / (3 * 0.1)) / 2)
    assert np.all(c[4, :4] == 0.5)  # a standing object is neutral
    np.testing.assert_array_equal(c, c.T)


def test_temporal_update_hand_case():
    r_prev = sym({(0, 1): 0.2, (0, 2): 0.6, (1, 2): 0.1, (0, 3): 0.5}, 4)
    w = sym({(0, 1): 0.4, (0, 2): 0.2}, 4)  # node 3 has no weights at all
    corr = np.full((4, 4), 0.5)
    corr[0, 1] = corr[1, 0] = 1.0
    r = temporal_update(r_prev, w, corr, omega=0.3)
    assert r[0, 1] == pytest.approx(0.3 * 0.2 + 0.7 * 0.4 * 1.0 / 0.4)  # 0.76
    assert r[0, 2] == pytest.approx(0.3 * 0.6 + 0.7 * 0.2 * 0.5 / 0.4)  # 0.355
    assert r[2, 0] == pytest.approx(0.3 * 0.6 + 0.7 * 0.2 * 0.5 / 0.2)  # 0.53: row 2's max is 0.2
    assert r[1, 2] == pytest.approx(0.3 * 0.1 + 0.0)  # 0.03
    assert r[3, 0] == pytest.approx(0.3 * 0.5)  # an all-zero row only decays
    assert r[0, 3] == pytest.approx(0.3 * 0.5)
    assert np.all(np.diag(r) == 0.0)


def test_omega_for_period():
    for hz, omega in PAPER_OMEGA.items():
        assert omega_for_period(1.0 / hz, "linear") == pytest.approx(omega)
    assert omega_for_period(0.05, "linear") == pytest.approx(0.05)  # 0.3 - 0.025 * 10
    assert omega_for_period(0.1) == pytest.approx(0.3)
    assert omega_for_period(0.05) == pytest.approx(0.3**0.5)  # 0.548: the 10 Hz memory per second
    assert omega_for_period(10.0) == 0.05 and omega_for_period(1e-4) == 0.95  # clipped
    assert RelationParams(omega=0.42).omega_at(0.05) == 0.42
    assert RelationParams(omega_rule="linear").omega_at(0.125) == pytest.approx(0.35)
    with pytest.raises(ValueError):
        omega_for_period(0.05, "cubic")
    with pytest.raises(ValueError):
        RelationParams(omega=1.5)


# ---------------------------------------------------------------- pruning, section 3.4


def test_prune_hand_case():
    r = np.array([[0.0, 0.1, 0.05], [0.2, 0.0, 0.0999], [0.3, 0.09, 0.0]])
    pruned, edges = prune(r, tau_r=0.1)
    np.testing.assert_array_equal(edges, [[False, True, False], [True, False, False], [True, False, False]])
    np.testing.assert_array_equal(pruned, [[0.0, 0.1, 0.0], [0.2, 0.0, 0.0], [0.3, 0.0, 0.0]])
    assert confidence(pruned, edges) == pytest.approx((0.1 + 0.2 + 0.3) / 3)
    assert confidence(r, edges) == pytest.approx(0.2)  # pruned or not: only edges count
    assert confidence(r, np.zeros((3, 3), dtype=bool)) == 0.0  # no edge: fallback


def test_complexity_and_adaptive_rates_hand_case():
    edges = np.zeros((4, 4), dtype=bool)
    edges[0, 1] = edges[1, 0] = edges[0, 2] = edges[2, 0] = edges[2, 3] = edges[3, 2] = True
    assert graph_density(edges) == pytest.approx(3 / (4 * 3 / 2))  # 3 pairs of 6
    velocities = np.array([[9.0, 9.0], [3.0, 4.0], [0.0, 1.0], [5.0, 5.0]])
    dynamic = np.array([False, True, True, False])
    assert mean_dynamic_speed(velocities, dynamic) == pytest.approx((5.0 + 1.0) / 2)
    c = complexity(edges, velocities, dynamic)
    assert c == pytest.approx(0.6 * 0.5 + 0.4 * 3.0)  # 1.5
    eta, eps = adaptive_rates(c)
    assert eta == pytest.approx(0.001 * math.exp(-0.8 * 1.5))
    assert eps == pytest.approx(0.1 * math.exp(1.2 * 1.5))
    assert adaptive_rates(0.0) == (0.001, 0.1)
    assert adaptive_rates(3.0)[1] == 1.0  # ε is a probability
    assert mean_dynamic_speed(velocities, np.zeros(4, dtype=bool)) == 0.0
    assert graph_density(np.zeros((1, 1), dtype=bool)) == 0.0


def test_relation_embedding_hand_case():
    a = np.array([[0.0, 1.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    h = np.array([[1.0, 2.0], [0.0, -1.0], [3.0, 3.0]])
    w_h = np.array([[1.0, 0.0], [1.0, -1.0]])
    b_h = np.array([0.0, 0.5])
    # ReLU(W h_i + b): node 0 [1, 0], node 1 [0, 1.5], node 2 [3, 0.5]; rows sums 2, 1, 0.
    expected = (2 * np.array([1.0, 0.0]) + 1 * np.array([0.0, 1.5]) + 0 * np.array([3.0, 0.5])) / 3
    np.testing.assert_allclose(relation_embedding(a, h, w_h, b_h), expected)
    assert relation_embedding(np.zeros((0, 0)), np.zeros((0, 2)), w_h, b_h).shape == (2,)


# ---------------------------------------------------------------- properties

finite = st.floats(-30.0, 30.0, allow_nan=False)
speed = st.floats(-3.0, 3.0, allow_nan=False)


@st.composite
def scenes(draw, max_nodes: int = 12):
    n = draw(st.integers(2, max_nodes))
    pos = np.array(draw(st.lists(st.tuples(finite, finite), min_size=n, max_size=n)))
    vel = np.array(draw(st.lists(st.tuples(speed, speed), min_size=n, max_size=n)))
    types = np.array([ROBOT, TARGET] + draw(st.lists(st.sampled_from([STATIC, DYNAMIC, TARGET]),
                                                     min_size=n - 2, max_size=n - 2)))
    return pos, vel, types


@settings(max_examples=60, deadline=None)
@given(scenes())
def test_strength_in_unit_interval(scene):
    pos, vel, types = scene
    d, closing = pair_geometry(pos, vel)
    r = relation_strength(d, closing, functional_coefficients(types, types))
    assert np.all(r >= 0.0) and np.all(r <= 1.0)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.1, 9.0), st.floats(0.05, 5.0), st.floats(0.0, 2 * np.pi), speed, speed,
       st.sampled_from([STATIC, DYNAMIC, TARGET]))
def test_closer_and_approaching_are_stronger(d_near, extra, angle, vx, vy, kind):
    """Same velocities and types; only the distance (or the direction of motion) differs."""
    direction = np.array([np.cos(angle), np.sin(angle)])
    types = np.array([ROBOT, kind])

    def strength(dist: float, v_obj: np.ndarray) -> float:
        pos = np.array([[0.0, 0.0], dist * direction])
        d, closing = pair_geometry(pos, np.array([[vx, vy], v_obj]))
        return float(relation_strength(d, closing, functional_coefficients(types, types))[0, 1])

    v_obj = np.array([0.3, -0.2])
    near, far = strength(d_near, v_obj), strength(d_near + extra, v_obj)
    assert near >= far
    if far > 0.0 and d_near + extra < 10.0:
        assert near > far
    # At one distance, an object coming at the robot beats one going away (unless the
    # robot outruns both, so that both pairs separate and clip to 0).
    approach, recede = strength(d_near, -direction), strength(d_near, direction)
    assert approach > recede or approach == recede == 0.0


unit_matrices = st.integers(2, 9).flatmap(
    lambda n: st.lists(st.floats(0.0, 1.0), min_size=n * n, max_size=n * n).map(
        lambda v: np.array(v).reshape(n, n)))


@settings(max_examples=60, deadline=None)
@given(unit_matrices, st.floats(0.0, 1.0))
def test_pruning_removes_exactly_the_edges_under_tau_r(r, tau_r):
    pruned, edges = prune(r, tau_r)
    off = ~np.eye(len(r), dtype=bool)
    np.testing.assert_array_equal(edges, (r >= tau_r) & off)
    np.testing.assert_array_equal(pruned[edges], r[edges])
    assert np.all(pruned[~edges] == 0.0)


@settings(max_examples=60, deadline=None)
@given(unit_matrices, st.floats(0.0, 1.0))
def test_adjacency_is_zero_below_tau(r, tau):
    a = adjacency(r, tau)
    assert np.all(a[r < tau] == 0.0)
    assert np.all(np.diag(a) == 0.0) and np.all(a >= 0.0) and np.all(a <= 1.0)


@settings(max_examples=60, deadline=None)
@given(unit_matrices, st.data(), st.floats(0.0, 1.0))
def test_temporal_update_is_a_convex_blend(r_prev, data, omega):
    n = len(r_prev)
    flat = st.lists(st.floats(0.0, 1.0), min_size=n * n, max_size=n * n)
    w = np.array(data.draw(flat)).reshape(n, n)
    corr = np.array(data.draw(flat)).reshape(n, n)
    r = temporal_update(r_prev, w, corr, omega)
    off = ~np.eye(n, dtype=bool)
    assert np.all(r >= 0.0) and np.all(r <= 1.0)
    # R = ω R(t) + (1 - ω) x with x in [0, 1]: R lies between ω R(t) and ω R(t) + 1 - ω.
    lo, hi = omega * r_prev, omega * r_prev + (1.0 - omega)
    assert np.all(r[off] >= lo[off] - 1e-12) and np.all(r[off] <= hi[off] + 1e-12)
    np.testing.assert_allclose(temporal_update(r_prev, w, corr, 1.0)[off], r_prev[off])


# ---------------------------------------------------------------- the tick


def make_tracks(ids, types, pos, vel) -> Tracks:
    n = len(ids)
    return Tracks(np.asarray(ids), np.asarray(types), np.zeros(n, dtype=int), np.asarray(pos, float),
                  np.asarray(vel, float), np.zeros((n, 2)), np.full((n, 2), 0.3), np.zeros((n, 6, 6)),
                  np.ones(n), np.asarray(ids))


def test_tick_hand_case_first_and_second_update():
    """Robot + goal + pedestrian + chair: the first tick's history is eq 1's R⁰ itself."""
    p = RelationParams()
    tracks = make_tracks([7, 3], [DYNAMIC, STATIC], P4[2:], V4[2:])
    nodes = graph_nodes(P4[1], np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0]), tracks)
    # Grouped static before dynamic: nodes are robot, goal, chair, pedestrian.
    np.testing.assert_array_equal(nodes.ids, [ROBOT_ID, GOAL_ID, 3, 7])
    order = [R, G, S, D]
    r0 = R0_4[np.ix_(order, order)]
    d = D4[np.ix_(order, order)]
    omega = 0.3
    g = reference_relation_graph(None, nodes, p, omega)
    w = r0 * np.exp(-d / 1.5)
    np.fill_diagonal(w, 0.0)
    np.testing.assert_allclose(g.weights, w, atol=1e-12)
    corr = motion_correlation(nodes.velocities)
    expected = omega * r0 + (1 - omega) * w * corr / w.max(axis=1, keepdims=True)
    np.fill_diagonal(expected, 0.0)
    np.testing.assert_allclose(g.raw_strength, expected, atol=1e-12)
    # Robot row by hand: its largest weight is the pedestrian's (3 m), so that pair
    # normalises to 1 and gets corr(robot, pedestrian) = (1 + 0.6)/2 = 0.8.
    assert g.raw_strength[0, 3] == pytest.approx(0.3 * 0.49 + 0.7 * 1.0 * 0.8)
    fast = update_relation_graph(None, nodes, p, omega)
    np.testing.assert_allclose(fast.raw_strength, g.raw_strength, atol=2e-6)
    g2 = reference_relation_graph(g, nodes, p, omega)  # same scene: history is g's R
    np.testing.assert_allclose(g2.raw_strength, omega * g.raw_strength + (expected - omega * r0), atol=1e-12)
    assert g2.confidence == pytest.approx(g2.strength[g2.edges].mean())


def random_tracks(rng: np.random.Generator, n: int, ids: np.ndarray | None = None) -> Tracks:
    ids = np.arange(n) * 3 + 5 if ids is None else ids
    types = np.where(rng.random(n) < 0.4, DYNAMIC, STATIC)
    pos = rng.uniform(0.0, 12.0, (n, 2))
    vel = rng.normal(0.0, 1.0, (n, 2)) * (types == DYNAMIC)[:, None]
    return make_tracks(ids, types, pos, vel)


def assert_graphs_close(fast, ref, p: RelationParams, atol: float = 2e-5) -> None:
    np.testing.assert_array_equal(fast.node_ids, ref.node_ids)
    for name in ("raw_strength", "weights"):
        np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), atol=atol, err_msg=name)
    # Eq 2 keeps a pair at R >= τ: one whose strength sits right at τ in float32 may be kept
    # by one and dropped by the other (seed 495, n 170: 0.3 against 0.29999999).
    at_tau = np.abs(ref.strength - p.tau) < atol
    close = np.isclose(fast.adjacency, ref.adjacency, rtol=1e-7, atol=atol)
    assert np.all(close | at_tau), "adjacency"
    # Edges agree except for a pair sitting right at τr in float32.
    near = np.abs(ref.raw_strength - p.tau_r) < atol
    assert np.all((fast.edges == ref.edges) | near)
    assert fast.confidence == pytest.approx(ref.confidence, abs=1e-4)
    assert fast.complexity == pytest.approx(ref.complexity, abs=1e-4)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31), st.sampled_from([0, 3, 40, 170, 300]), st.booleans())
@example(seed=495, n=170, vary_params=False)  # a kept pair's strength at τ in float32
def test_fast_tick_matches_reference(seed, n, vary_params):
    """Births, deaths and reordering between ticks; blocks, symmetry and rectangles."""
    rng = np.random.default_rng(seed)
    p = RelationParams()
    if vary_params:
        alpha, beta, gamma = rng.choice([0.0, 0.5, 1.0], 3)
        p = RelationParams(alpha=alpha, beta=beta, gamma=gamma, d_th=rng.uniform(0.5, 3.0),
                           v_still=rng.uniform(0.01, 0.5), f_obstacle=rng.uniform(0, 1))
    omega = p.omega_at(0.05)
    g_fast = g_ref = None
    ids = np.arange(n) * 3 + 5
    for _ in range(3):
        tracks = random_tracks(rng, len(ids), ids)
        pose = np.array([*rng.uniform(0, 12, 2), rng.uniform(-3, 3)])
        nodes = graph_nodes(np.array([6.0, 6.0]), pose, np.array([0.7, 0.1]), tracks, g_ref)
        g_fast = update_relation_graph(g_fast, nodes, p, omega)
        g_ref = reference_relation_graph(g_ref, nodes, p, omega)
        assert_graphs_close(g_fast, g_ref, p)
        for m in (g_fast.raw_strength, g_fast.strength, g_fast.adjacency):
            assert np.all(m >= 0.0) and np.all(m <= 1.0)
        keep = rng.random(len(ids)) < 0.8  # some tracks die, some are born
        ids = rng.permutation(np.concatenate([ids[keep], 10_000 + rng.integers(0, 1000, 3)]))
        ids = np.unique(ids)


def test_fast_tick_handles_fragmented_types_and_coincident_nodes():
    rng = np.random.default_rng(3)
    p = RelationParams()
    n = 200
    types = np.tile([STATIC, DYNAMIC, TARGET], n)[:n]  # many runs: the gathered F path
    pos = rng.uniform(0, 10, (n, 2))
    pos[5] = pos[6]  # two tracks at one point
    vel = rng.normal(0, 1, (n, 2))
    nodes = GraphNodes(np.arange(n), types, pos, vel, 0, False)  # not grouped by type
    fast, ref = update_relation_graph(None, nodes, p, 0.5), reference_relation_graph(None, nodes, p, 0.5)
    assert_graphs_close(fast, ref, p)


def test_fast_tick_far_goal_and_isolated_nodes():
    """A goal 100 m away (and a chair 101 m beyond it) have weights of ~1e-29, which
    float32 keeps: their rows are normalised like any other."""
    p = RelationParams()
    tracks = make_tracks([1, 2, 3], [STATIC, DYNAMIC, STATIC], [[1, 1], [2, 0], [201, 0]],
                         [[0, 0], [0.5, 0], [0, 0]])
    g_fast = g_ref = None
    for k in range(3):
        nodes = graph_nodes(np.array([100.0, 0.0]), np.array([0.1 * k, 0.0, 0.0]), np.array([1.0, 0.0]),
                            tracks, g_ref)
        g_fast = update_relation_graph(g_fast, nodes, p, 0.5)
        g_ref = reference_relation_graph(g_ref, nodes, p, 0.5)
        assert_graphs_close(g_fast, g_ref, p)
    assert g_ref.raw_strength[1].max() > 0.1  # the goal's row is normalised, not lost


def test_external_attention_used_only_when_it_covers_every_node():
    rng = np.random.default_rng(1)
    p = RelationParams()
    tracks = random_tracks(rng, 6)
    nodes = graph_nodes(np.array([6.0, 6.0]), np.array([1.0, 1.0, 0.0]), np.array([0.5, 0.0]), tracks)
    n = len(nodes.ids)
    values = rng.random((n, n))
    perm = rng.permutation(n)  # ids in any order
    att = NodeAttention(nodes.ids[perm], values[np.ix_(perm, perm)])
    for fn in (update_relation_graph, reference_relation_graph):
        g = fn(None, nodes, p, 0.5, att)
        assert g.external_attention
        expected = values * np.exp(-pairwise_distances(nodes.positions) / 1.5)
        np.fill_diagonal(expected, 0.0)
        np.testing.assert_allclose(g.weights, expected, rtol=1e-5, atol=1e-7)
    missing = NodeAttention(nodes.ids[1:], values[1:, 1:])
    for bad in (missing, NodeAttention(nodes.ids, -values), NodeAttention(nodes.ids, values[:2])):
        g = update_relation_graph(None, nodes, p, 0.5, bad)
        assert not g.external_attention
        np.testing.assert_allclose(g.weights, update_relation_graph(None, nodes, p, 0.5).weights)


def test_graph_nodes_drops_bad_rows_and_degrades_on_bad_pose():
    tracks = make_tracks([4, 2, 2, -3, 9], [STATIC, DYNAMIC, STATIC, STATIC, DYNAMIC],
                         [[1, 1], [2, 2], [3, 3], [4, 4], [np.nan, 5]], np.zeros((5, 2)))
    nodes = graph_nodes(np.array([5.0, 5.0]), np.array([0.0, 0.0, 0.0]), np.zeros(2), tracks)
    np.testing.assert_array_equal(nodes.ids, [ROBOT_ID, GOAL_ID, 4, 2])  # repeat, negative, NaN out
    assert nodes.num_dropped == 3 and not nodes.degraded
    prev = reference_relation_graph(None, nodes, RelationParams(), 0.5)
    bad = graph_nodes(np.array([5.0, 5.0]), np.array([np.nan, 0.0, 0.0]), np.zeros(2), tracks, prev)
    assert bad.degraded and np.all(np.isfinite(bad.positions))
    g = update_relation_graph(prev, bad, RelationParams(), 0.5)
    assert g.degraded and g.confidence == 0.0 and np.all(np.isfinite(g.raw_strength))


# ---------------------------------------------------------------- the LeafSystem


def make_system(goal=(6.0, 6.0), params=None):
    system = RelationGraph(np.array(goal), 0.05, params)
    sim = Simulator(system)
    ctx = sim.get_mutable_context()
    system.GetInputPort("tracks").FixValue(ctx, Tracks.empty())
    system.GetInputPort("pose_estimate").FixValue(ctx, np.array([0.0, 0.0, 0.0]))
    system.GetInputPort("velocity_estimate").FixValue(ctx, np.array([0.5, 0.0]))
    sim.Initialize()
    return system, sim, ctx


def run_ticks(system, sim, ctx, inputs):
    """Feed (tracks, pose) per tick; return the graph each tick's consumers read."""
    graphs = []
    for k, (tracks, pose) in enumerate(inputs):
        system.GetInputPort("tracks").FixValue(ctx, tracks)
        system.GetInputPort("pose_estimate").FixValue(ctx, pose)
        graphs.append(system.GetOutputPort("graph").Eval(ctx))
        sim.AdvanceTo((k + 1) * 0.05)
        assert system.previous_graph(ctx) is graphs[-1]  # the update stored what was read
    return graphs


def scripted_inputs(seed: int, n: int, ticks: int):
    rng = np.random.default_rng(seed)
    return [(random_tracks(rng, n), np.array([0.1 * k, 1.0, 0.2])) for k in range(ticks)]


def test_system_zero_latency_and_history():
    system, sim, ctx = make_system()
    inputs = scripted_inputs(0, 8, 3)
    graphs = run_ticks(system, sim, ctx, inputs)
    p = system.params
    prev = None
    for g, (tracks, pose) in zip(graphs, inputs, strict=True):
        nodes = graph_nodes(np.array([6.0, 6.0]), pose, np.array([0.5, 0.0]), tracks, prev)
        expected = update_relation_graph(prev, nodes, p, system.omega)
        # The output already reflects this tick's tracks (no added tick of delay).
        np.testing.assert_array_equal(g.positions, nodes.positions)
        np.testing.assert_array_equal(g.raw_strength, expected.raw_strength)
        prev = g
    assert system.omega == pytest.approx(0.3**0.5)
    with pytest.raises(ValueError):
        graphs[-1].raw_strength[0, 1] = 0.5  # read-only: shared safely between contexts


def test_system_is_deterministic():
    inputs = scripted_inputs(5, 30, 4)
    runs = []
    for _ in range(2):
        system, sim, ctx = make_system()
        runs.append(run_ticks(system, sim, ctx, inputs))
    for a, b in zip(*runs, strict=True):
        for name in ("node_ids", "strength", "raw_strength", "adjacency", "weights", "edges"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert (a.confidence, a.complexity, a.learning_rate, a.exploration) == (
            b.confidence, b.complexity, b.learning_rate, b.exploration)


def test_system_handles_no_tracks_nans_and_500_tracks():
    system, sim, ctx = make_system()
    rng = np.random.default_rng(2)
    nan_tracks = random_tracks(rng, 20)
    nan_tracks.positions[3] = np.nan
    nan_tracks.velocities[7, 1] = np.inf
    inputs = [
        (Tracks.empty(), np.array([0.0, 0.0, 0.0])),
        (nan_tracks, np.array([0.1, 0.0, 0.0])),
        (random_tracks(rng, 500), np.array([0.2, 0.0, 0.0])),
        (Tracks.empty(), np.array([np.nan, 0.0, 0.0])),
    ]
    empty, nans, big, degraded = run_ticks(system, sim, ctx, inputs)
    assert len(empty) == 2 and empty.edges.shape == (2, 2)
    np.testing.assert_array_equal(empty.node_ids, [ROBOT_ID, GOAL_ID])
    assert len(nans) == 20 and nans.num_dropped == 2
    assert len(big) == 502 and big.strength.dtype == np.float32
    for g in (empty, nans, big, degraded):
        for m in (g.strength, g.adjacency, g.weights, g.raw_strength):
            assert np.all(np.isfinite(m)) and np.all(m >= 0.0) and np.all(m <= 1.0)
    assert degraded.degraded and degraded.confidence == 0.0
    np.testing.assert_array_equal(degraded.positions[0], big.positions[0])  # held


def test_system_unconnected_inputs_degrade_instead_of_raising():
    system = RelationGraph(np.array([1.0, 2.0]))
    ctx = system.CreateDefaultContext()
    g = system.GetOutputPort("graph").Eval(ctx)
    assert len(g) == 2 and g.degraded and g.confidence == 0.0
    with pytest.raises(ValueError):
        RelationGraph(np.array([np.nan, 0.0]))


def test_params_for_scenario_and_bench_helper():
    cfg = load_scenario("outdoor_semistructured")
    p = params_for_scenario(cfg, tau_r=0.15)
    assert p.d_max == max(cfg.sensors.lidar.range_max, cfg.sensors.detector.range_max)
    assert p.v_max >= cfg.robot.v_max + 1.0 and p.tau_r == 0.15
    out = bench_relation_graph(10, 5)
    assert out["num_nodes"] == 12 and out["median_ms"] > 0.0 and out["system"]["median_ms"] > 0.0


def test_system_discrete_update_after_the_tick_reads_the_stored_graph():
    """Another system's discrete update runs after the graph's unrestricted update of the
    same tick; it must see the graph that tick stored, not eq 5 applied a second time."""
    from pydrake.common.value import AbstractValue
    from pydrake.systems.framework import DiagramBuilder, LeafSystem

    from orr_drake.reasoning.pipeline import empty_graph

    seen = []

    class Reader(LeafSystem):
        def __init__(self):
            super().__init__()
            self._in = self.DeclareAbstractInputPort("graph", AbstractValue.Make(empty_graph()))
            self.DeclareDiscreteState(1)
            self.DeclarePeriodicDiscreteUpdateEvent(0.05, 0.0, self._update)

        def _update(self, context, state):
            seen.append(self._in.Eval(context))

    b = DiagramBuilder()
    graph = b.AddSystem(RelationGraph(np.array([6.0, 6.0]), 0.05))
    reader = b.AddSystem(Reader())
    b.Connect(graph.GetOutputPort("graph"), reader.get_input_port())
    for name in ("tracks", "pose_estimate", "velocity_estimate"):
        b.ExportInput(graph.GetInputPort(name), name)
    diagram = b.Build()
    sim = Simulator(diagram)
    root = sim.get_mutable_context()
    rng = np.random.default_rng(4)
    diagram.GetInputPort("tracks").FixValue(root, random_tracks(rng, 6))
    diagram.GetInputPort("pose_estimate").FixValue(root, np.array([0.0, 0.0, 0.0]))
    diagram.GetInputPort("velocity_estimate").FixValue(root, np.array([0.5, 0.0]))
    sim.Initialize()
    sim.AdvanceTo(0.12)  # the ticks at 0, 0.05 and 0.1
    assert len(seen) == 3
    assert seen[-1] is graph.previous_graph(graph.GetMyContextFromRoot(root))


@pytest.mark.parametrize("rule, period, omega", [("linear", 0.125, 0.35), ("linear", 0.1, 0.3),
                                                 ("linear", 1 / 12, 0.25),
                                                 ("time_constant", 0.05, 0.3 ** 0.5)])
def test_the_scenario_chooses_eq5s_omega_rule(rule, period, omega):
    from orr_drake.config import load_scenario

    cfg = load_scenario("indoor_dynamic", {"relation.omega_rule": rule, "control_period_s": period})
    assert params_for_scenario(cfg).omega_at(period) == pytest.approx(omega)


def test_an_unknown_omega_rule_names_its_field():
    from orr_drake.config import load_scenario
    from orr_drake.errors import ScenarioError

    with pytest.raises(ScenarioError, match="field 'relation.omega_rule'"):
        load_scenario("indoor_dynamic", {"relation.omega_rule": "cubic"})
