"""Benchmark of the relation graph for ``orr-nav bench``: one full graph update
(eqs 1, 4, 5, pruning, eq 2, Conf(t), C(t), eq 10) and one tick of the LeafSystem."""

from __future__ import annotations

import time

import numpy as np
from pydrake.systems.analysis import Simulator

from orr_drake.objects import DYNAMIC, STATIC, Tracks
from orr_drake.reasoning.pipeline import graph_nodes, update_relation_graph
from orr_drake.reasoning.relations import RelationParams
from orr_drake.systems.relation_graph import RelationGraph

#: Objects per m² of the benchmark scene (the paper's indoor static density is 0.3-0.6).
BENCH_DENSITY = 0.4
_DT = 0.05


class _BenchScene:
    """Objects on a square of ``BENCH_DENSITY`` per m², 30 % of them walking at
    0.5-1.5 m/s (bouncing off the square's sides), the robot crossing the middle."""

    def __init__(self, num_objects: int, seed: int = 0) -> None:
        rng = np.random.default_rng([seed, num_objects])
        self.side = max(np.sqrt(num_objects / BENCH_DENSITY), 4.0)
        self.ids = np.arange(num_objects)
        self.types = np.where(rng.random(num_objects) < 0.3, DYNAMIC, STATIC)
        self.positions = rng.uniform(0.0, self.side, (num_objects, 2))
        heading = rng.uniform(-np.pi, np.pi, num_objects)
        speed = rng.uniform(0.5, 1.5, num_objects) * (self.types == DYNAMIC)
        self.velocities = speed[:, None] * np.column_stack([np.cos(heading), np.sin(heading)])
        self.goal = np.array([self.side, self.side]) * 0.9
        self.tick = 0

    def step(self) -> None:
        self.positions = self.positions + self.velocities * _DT
        out = (self.positions < 0.0) | (self.positions > self.side)
        self.velocities = np.where(out, -self.velocities, self.velocities)
        self.tick += 1

    def tracks(self) -> Tracks:
        n = len(self.ids)
        return Tracks(self.ids, self.types, np.zeros(n, dtype=int), self.positions, self.velocities,
                      np.zeros((n, 2)), np.full((n, 2), 0.3), np.zeros((n, 6, 6)), np.ones(n), self.ids)

    def pose(self) -> np.ndarray:
        x = 0.1 * self.side + 0.8 * _DT * self.tick
        return np.array([x, 0.5 * self.side, 0.0])


def _stats(samples_s: list[float]) -> dict[str, float]:
    a = np.asarray(samples_s) * 1e3
    return {"median_ms": float(np.median(a)), "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99))}


def bench_relation_graph(num_objects: int, ticks: int, params: RelationParams | None = None) -> dict:
    """Time one full relation-graph update with ``num_objects`` tracks.

    The scene moves between ticks (30 % of the objects walk), the track ids stay, so each
    tick runs eq 5 on a carried history, as in an episode. The call does not pin the
    process to a core; ``orr-nav bench`` does that first.

    Returns:
        ``median_ms``, ``p90_ms``, ``p99_ms``: wall time of ``update_relation_graph`` (the
        graph formulas alone: eqs 1, 4, 5, pruning, eq 2, Conf(t), C(t), eq 10);
        ``cpu_median_ms``: the same in thread CPU time (robust to other processes);
        ``system``: stats of one tick of the ``RelationGraph`` LeafSystem in a Simulator
        (node building from the ports + the update + Drake's event handling);
        ``num_nodes``, ``edges_per_node``, ``confidence``: what the graph looked like.
    """
    params = params if params is not None else RelationParams()
    omega = params.omega_at(_DT)
    scene = _BenchScene(num_objects)
    velocity = np.array([0.8, 0.0])
    graph = None
    wall, cpu = [], []
    warmup = 5
    for k in range(ticks + warmup):
        scene.step()
        nodes = graph_nodes(scene.goal, scene.pose(), velocity, scene.tracks(), graph)
        t0, c0 = time.perf_counter(), time.thread_time()
        graph = update_relation_graph(graph, nodes, params, omega)
        t1, c1 = time.perf_counter(), time.thread_time()
        if k >= warmup:
            wall.append(t1 - t0)
            cpu.append(c1 - c0)

    scene = _BenchScene(num_objects)
    system = RelationGraph(scene.goal, _DT, params)
    sim = Simulator(system)
    ctx = sim.get_mutable_context()
    system.GetInputPort("velocity_estimate").FixValue(ctx, velocity)
    sim.Initialize()
    ticks_s = []
    for k in range(ticks + warmup):
        scene.step()
        system.GetInputPort("tracks").FixValue(ctx, scene.tracks())
        system.GetInputPort("pose_estimate").FixValue(ctx, scene.pose())
        t0 = time.perf_counter()
        sim.AdvanceTo((k + 1) * _DT)
        if k >= warmup:
            ticks_s.append(time.perf_counter() - t0)

    out = _stats(wall)
    out["cpu_median_ms"] = float(np.median(cpu) * 1e3)
    out["system"] = _stats(ticks_s)
    out["num_nodes"] = len(graph)
    out["edges_per_node"] = float(np.count_nonzero(graph.edges)) / len(graph)
    out["confidence"] = graph.confidence
    return out
