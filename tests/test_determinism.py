"""Same scenario and seed give bit-identical episodes, in any order, in one process."""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator

from orr_drake.config import load_scenario
from orr_drake.diagram import build_navigation_diagram
from orr_drake.runner import run_episode


def _short(name: str):
    return load_scenario(name, {"task.time_limit_s": 6.0})


def test_same_seed_identical_trajectory_exactly():
    cfg = _short("indoor_dynamic")
    a = run_episode(cfg, seed=3)
    b = run_episode(cfg, seed=3)
    assert a.steps == b.steps
    np.testing.assert_array_equal(a.trajectory, b.trajectory)
    assert a.trajectory_hash == b.trajectory_hash


def test_other_seed_other_trajectory():
    cfg = _short("indoor_dynamic")
    assert run_episode(cfg, seed=0).trajectory_hash != run_episode(cfg, seed=1).trajectory_hash


def test_order_of_episodes_does_not_matter():
    cfgs = [_short("indoor_dynamic"), _short("outdoor_semistructured")]
    forward = [run_episode(c, seed=s).trajectory_hash for c in cfgs for s in (0, 1)]
    backward = [run_episode(c, seed=s).trajectory_hash for c in reversed(cfgs) for s in (1, 0)]
    assert forward == list(reversed(backward))


def test_world_state_identical_for_same_seed():
    cfg = _short("indoor_dynamic")
    states = []
    for _ in range(2):
        nav = build_navigation_diagram(cfg, seed=5)
        sim = Simulator(nav.diagram)
        sim.AdvanceTo(2.0)
        ctx = nav.system("world").GetMyContextFromRoot(sim.get_context())
        states.append(ctx.get_discrete_state_vector().CopyToVector())
    np.testing.assert_array_equal(states[0], states[1])


def _chain_outputs(cfg, seed: int, t_end: float):
    nav = build_navigation_diagram(cfg, seed=seed)
    sim = Simulator(nav.diagram)
    sim.AdvanceTo(t_end)
    root = sim.get_context()
    tracker, graph_sys = nav.system("tracker"), nav.system("relation_graph")
    tracks = tracker.GetOutputPort("tracks").Eval(tracker.GetMyContextFromRoot(root))
    graph = graph_sys.GetOutputPort("graph").Eval(graph_sys.GetMyContextFromRoot(root))
    pose = nav.diagram.GetOutputPort("pose_estimate").Eval(root).copy()
    return tracks, graph, pose


def test_whole_perception_chain_is_deterministic():
    cfg = load_scenario("indoor_dynamic", {"task.time_limit_s": 6.0, "sensors.lidar.sigma": 0.1,
                                           "sensors.imu.drift_deg_s": 0.05})
    (t1, g1, p1), (t2, g2, p2) = _chain_outputs(cfg, 4, 1.5), _chain_outputs(cfg, 4, 1.5)
    assert len(t1) > 0 and len(g1) >= 2
    np.testing.assert_array_equal(p1, p2)
    for name in ("ids", "positions", "velocities", "accelerations", "covariances"):
        np.testing.assert_array_equal(getattr(t1, name), getattr(t2, name))
    for name in ("node_ids", "strength", "adjacency", "weights", "edges"):
        np.testing.assert_array_equal(getattr(g1, name), getattr(g2, name))
    assert g1.confidence == g2.confidence and g1.complexity == g2.complexity


def test_methods_see_the_estimate_not_the_truth():
    cfg = load_scenario("indoor_dynamic", {"sensors.lidar.sigma": 0.1, "sensors.imu.drift_deg_s": 0.05})
    nav = build_navigation_diagram(cfg, seed=2)
    sim = Simulator(nav.diagram)
    sim.AdvanceTo(1.0)
    root = sim.get_context()
    truth = nav.diagram.GetOutputPort("pose").Eval(root)
    est = nav.diagram.GetOutputPort("pose_estimate").Eval(root)
    method = nav.system("method")
    seen = method.GetInputPort("pose_estimate").Eval(method.GetMyContextFromRoot(root))
    np.testing.assert_array_equal(seen, est)
    assert not np.array_equal(est, truth)  # noisy sensors: the estimate is not the truth...
    assert np.linalg.norm(est[:2] - truth[:2]) < 0.1  # ...but close to it


def _array_bytes(value) -> bytes:
    import dataclasses

    fields = dataclasses.fields(value) if dataclasses.is_dataclass(value) else []
    parts = [np.asarray(getattr(value, f.name)).tobytes() for f in fields
             if isinstance(getattr(value, f.name), np.ndarray)]
    return b"|".join(parts)


def test_tick_values_are_shared_by_copies_and_never_mutated():
    # pydrake deep-copies Python values when it allocates ports and updates abstract state;
    # the tick values share themselves instead (objects.SharedOnCopy), which is sound only
    # because nothing mutates them: every value an `orr` episode's abstract outputs handed
    # out must hold the same bytes at the end as when it was handed out.
    import copy

    from pydrake.systems.framework import PortDataType

    from orr_drake.objects import ObjectSet, SharedOnCopy

    value = ObjectSet.empty()
    assert copy.deepcopy(value) is value and copy.copy(value) is value

    nav = build_navigation_diagram(_short("indoor_dynamic"), method="orr", seed=2)
    sim = Simulator(nav.diagram)
    ctx = sim.get_context()
    ports = [(sub, sub.get_output_port(k)) for sub in nav.diagram.GetSystems()
             for k in range(sub.num_output_ports())
             if sub.get_output_port(k).get_data_type() == PortDataType.kAbstractValued]
    seen: dict[int, tuple[object, bytes]] = {}
    kinds: set[str] = set()
    for tick in range(1, 61):
        sim.AdvanceTo(tick * 0.05)
        for sub, port in ports:
            v = port.Eval(nav.diagram.GetSubsystemContext(sub, ctx))
            if isinstance(v, SharedOnCopy) and id(v) not in seen:
                seen[id(v)] = (v, _array_bytes(v))
                kinds.add(type(v).__name__)
    assert {"ObjectSet", "Detections", "Tracks", "RelationGraphState"} <= kinds
    changed = [type(v).__name__ for v, before in seen.values() if _array_bytes(v) != before]
    assert not changed
