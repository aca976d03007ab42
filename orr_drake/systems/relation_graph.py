"""The dynamic object relation graph as a Drake LeafSystem (paper section 3.2 - 3.4)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import Context, LeafSystem, State

from orr_drake.objects import RelationGraphState, SharedOnCopy, Tracks
from orr_drake.reasoning.pipeline import (
    NodeAttention,
    empty_graph,
    graph_nodes,
    update_relation_graph,
)
from orr_drake.reasoning.relations import RelationParams
from orr_drake.seeding import tick_of
from orr_drake.timing import timed


class HeldGraph(SharedOnCopy):
    """The previous graph, as held in the abstract state.

    pydrake deep-copies a Python value in abstract state twice per update (measured);
    for a graph of 500 nodes that is several MB per tick. The graph is immutable (frozen,
    read-only arrays) and each update stores a new holder, so a copy may share it.
    """

    __slots__ = ("graph", "tick")

    def __init__(self, graph: RelationGraphState, tick: int = -1) -> None:
        self.graph = graph
        self.tick = tick  # the tick this graph was built at (-1: none yet)


def _freeze(graph: RelationGraphState) -> RelationGraphState:
    """Mark the graph's arrays read-only, so that sharing it is safe."""
    for name in ("node_ids", "node_types", "positions", "velocities", "strength", "adjacency",
                 "weights", "edges", "raw_strength"):
        value = getattr(graph, name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return graph


class RelationGraph(LeafSystem):
    """Builds the dynamic relation graph each period from the tracks and the robot's
    estimates: eqs 1, 4, 5 (history over ticks), pruning at τr, eq 2, Conf(t), C(t),
    eq 10 (see ``orr_drake.reasoning``).

    Nodes: the robot (node 0, id -1, type -1), the goal (node 1, id -2, type TARGET,
    static), then every valid track (id = track id), grouped static, dynamic, target.
    eq 5's history R(t) is kept in the Context and aligned between ticks by node id; a
    new pair starts from eq 1's strength.

    Latency: none added. The output is computed from the previous tick's graph and the
    current inputs; the periodic update stores exactly that output (it evaluates the
    output port), so the graph a consumer reads during a tick is the one that becomes
    history at the next tick. Once the update of a tick is stored, evaluating the output
    at the same time (a discrete update of another system runs after this unrestricted
    one) returns the stored graph instead of applying eq 5 a second time.

    Robustness: empty tracks give a graph of robot and goal only; track rows with a
    non-finite value, a negative or a repeated id are dropped (``num_dropped``); a
    non-finite or missing pose / velocity estimate holds the robot at its last position,
    marks the graph ``degraded`` and forces Conf(t) = 0 so that the fallback engages.

    Input ports:
        tracks: ``Tracks`` (world frame); unconnected means no tracks.
        pose_estimate: ``[x, y, theta]`` of the robot.
        velocity_estimate: ``[v, w]`` of the robot (v along the heading).
        attention: optional ``NodeAttention`` (e.g. the policy's GAT attention of the
            previous tick) used as eq 4's Attn when it covers every current node;
            otherwise eq 1's strength is the attention.
    Output ports:
        graph: ``RelationGraphState`` (read-only arrays; float32 matrices).
    """

    def __init__(self, goal: np.ndarray, dt: float = 0.05, params: RelationParams | None = None) -> None:
        super().__init__()
        goal = np.asarray(goal, dtype=float).reshape(-1)
        if goal.shape != (2,) or not np.all(np.isfinite(goal)):
            raise ValueError(f"RelationGraph: goal must be 2 finite numbers [x, y], got {goal!r}")
        if not dt > 0:
            raise ValueError(f"RelationGraph: dt must be > 0, got {dt!r}")
        self._goal = goal
        self._goal.flags.writeable = False
        self._dt = float(dt)
        self._params = params if params is not None else RelationParams()
        self._omega = self._params.omega_at(self._dt)
        self._tracks = self.DeclareAbstractInputPort("tracks", AbstractValue.Make(Tracks.empty()))
        self._pose = self.DeclareVectorInputPort("pose_estimate", 3)
        self._velocity = self.DeclareVectorInputPort("velocity_estimate", 2)
        self._attention = self.DeclareAbstractInputPort(
            "attention", AbstractValue.Make(NodeAttention.empty())
        )
        self._state = self.DeclareAbstractState(AbstractValue.Make(HeldGraph(_freeze(empty_graph()))))
        self._graph = self.DeclareAbstractOutputPort(
            "graph", lambda: AbstractValue.Make(_freeze(empty_graph())), self._calc
        )
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._dt, 0.0, self._update)

    @property
    def params(self) -> RelationParams:
        """The relation-graph parameters."""
        return self._params

    @property
    def omega(self) -> float:
        """Eq 5's ω used at this system's period."""
        return self._omega

    def previous_graph(self, context: Context) -> RelationGraphState:
        """The graph stored at the last update (the eq 5 history)."""
        return context.get_abstract_state(self._state).get_value().graph

    @timed("relation_graph")
    def _calc(self, context: Context, output: AbstractValue) -> None:
        held: HeldGraph = context.get_abstract_state(self._state).get_value()
        tick = tick_of(context.get_time(), self._dt)
        if held.tick >= 0 and tick <= held.tick:
            output.set_value(held.graph)
            return
        previous = held.graph
        tracks = self._tracks.Eval(context) if self._tracks.HasValue(context) else Tracks.empty()
        pose = self._pose.Eval(context) if self._pose.HasValue(context) else np.full(3, np.nan)
        velocity = self._velocity.Eval(context) if self._velocity.HasValue(context) else np.full(2, np.nan)
        attention = self._attention.Eval(context) if self._attention.HasValue(context) else None
        nodes = graph_nodes(self._goal, pose, velocity, tracks, previous)
        graph = update_relation_graph(previous, nodes, self._params, self._omega, attention)
        output.set_value(_freeze(graph))

    def _update(self, context: Context, state: State) -> None:
        # Store exactly what the output computed from the pre-update context.
        state.get_mutable_abstract_state(self._state).set_value(
            HeldGraph(self._graph.Eval(context), tick_of(context.get_time(), self._dt)))
