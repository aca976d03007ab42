"""Reasoning layer: the paper's dynamic object relation graph (sections 2.1, 3.2 - 3.4).

- ``relations``: one plain vectorised function per formula (eqs 1, 2, 4, 5, 6, 10,
  pruning, Conf(t), C(t)) with the paper's values as defaults, and ``RelationParams``;
- ``pipeline``: one tick of the graph from the estimates (``update_relation_graph``,
  fast; ``reference_relation_graph``, the same from the public formulas);

The Drake system is ``orr_drake.systems.relation_graph.RelationGraph``.
"""

from orr_drake.reasoning.pipeline import (
    BLOCK_PAIRS,
    GOAL_ID,
    ROBOT_ID,
    GraphNodes,
    NodeAttention,
    align_strength,
    empty_graph,
    external_attention,
    graph_nodes,
    reference_relation_graph,
    update_relation_graph,
)
from orr_drake.reasoning.relations import (
    PAPER_OMEGA,
    ROBOT,
    RelationParams,
    adaptive_rates,
    adjacency,
    complexity,
    confidence,
    functional_coefficients,
    functional_table,
    graph_density,
    mean_dynamic_speed,
    motion_correlation,
    node_classes,
    omega_for_period,
    pair_geometry,
    pairwise_distances,
    params_for_scenario,
    prune,
    relation_embedding,
    relation_strength,
    relation_weights,
    temporal_update,
)

__all__ = [
    "BLOCK_PAIRS", "GOAL_ID", "PAPER_OMEGA", "ROBOT", "ROBOT_ID", "GraphNodes", "NodeAttention",
    "RelationParams", "adaptive_rates", "adjacency", "align_strength", "bench_relation_graph",
    "complexity", "confidence", "empty_graph", "external_attention", "functional_coefficients",
    "functional_table", "graph_density", "graph_nodes", "mean_dynamic_speed", "motion_correlation",
    "node_classes", "omega_for_period", "pair_geometry", "pairwise_distances", "params_for_scenario",
    "prune", "reference_relation_graph", "relation_embedding", "relation_strength", "relation_weights",
    "temporal_update", "update_relation_graph",
]
