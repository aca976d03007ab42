"""The fast per-tick paths (world, detector, fusion, relation graph, policy observation)
against the plain code they replace, bit for bit.

Inputs are recorded from a short ``classical`` episode (every call the diagram makes) and
then perturbed at random, with NaN, inf, signed zeros, ties, empty and malformed arrays.
Where a numba kernel replaced numpy code, the module keeps that code as ``*_reference``;
where plain Python replaced it, the old code is copied here (``old_*``). Equality is on
the bits: same dtype, same shape, same bytes (tests/test_golden.py checks whole episodes).
"""

from __future__ import annotations

import copy
import dataclasses
import math

import numpy as np
import pytest

import orr_drake.policy.observation as obs_mod
import orr_drake.reasoning.pipeline as pipe
import orr_drake.reasoning.relations as rel
import orr_drake.systems.detector as det_mod
import orr_drake.systems.fusion as fus_mod
import orr_drake.systems.relation_graph as rg_sys
from orr_drake._kernels import (
    clip_scalar_bounds,
    nan_last_less_nb,
    np_clip_nb,
    np_maximum_nb,
    np_minimum_nb,
    relation_core_nb,
)
from orr_drake.config import DetectorConfig, LidarConfig, load_scenario
from orr_drake.geometry import lookahead_point
from orr_drake.objects import DYNAMIC, STATIC, TARGET, Detections, ObjectSet, RelationGraphState, Tracks
from orr_drake.plants.layout import generate_layout
from orr_drake.plants.world import (
    AGENT_FIELDS,
    FROZEN_PATIENCE,
    FROZEN_SPEED,
    GOAL_PATIENCE,
    GOAL_REACHED,
    PREF_JITTER,
    VEHICLE_FIELDS,
    ObstacleWorld,
)
from orr_drake.policy.observation import ObservationParams
from orr_drake.reasoning.relations import RelationParams, node_classes
from orr_drake.seeding import tick_of
from orr_drake.systems.lidar import beam_angles

DT = 0.05
SPECIALS = (np.nan, np.inf, -np.inf, 0.0, -0.0, 1e300, -1e-300)


# ----------------------------------------------------------------------------- helpers


def same(a, b, path="out"):
    """None when ``a`` and ``b`` are bit-identical (dtype, shape, bytes), else a message."""
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        if type(a) is not type(b):
            return f"{path}: {type(a).__name__} vs {type(b).__name__}"
        for f in dataclasses.fields(a):
            msg = same(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
            if msg:
                return msg
        return None
    if isinstance(a, dict):
        if list(a) != list(b):
            return f"{path}: keys {list(a)} vs {list(b)}"
        for k in a:
            msg = same(a[k], b[k], f"{path}[{k!r}]")
            if msg:
                return msg
        return None
    if isinstance(a, (tuple, list)):
        if type(a) is not type(b) or len(a) != len(b):
            return f"{path}: {type(a).__name__}[{len(a)}] vs {type(b).__name__}"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            msg = same(x, y, f"{path}[{i}]")
            if msg:
                return msg
        return None
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)):
            return f"{path}: {type(a).__name__} vs {type(b).__name__}"
        if a.dtype != b.dtype or a.shape != b.shape:
            return f"{path}: {a.dtype}{a.shape} vs {b.dtype}{b.shape}"
        bytes_differ = np.ascontiguousarray(a).tobytes() != np.ascontiguousarray(b).tobytes()
        if bytes_differ and not _same_but_nan_bits(a, b):
            return f"{path}: values differ\n{a!r}\n{b!r}"
        return None
    if isinstance(a, float) or isinstance(b, float):
        if type(a) is not type(b) or np.float64(a).tobytes() != np.float64(b).tobytes():
            return f"{path}: {a!r} ({type(a).__name__}) vs {b!r} ({type(b).__name__})"
        return None
    if type(a) is not type(b) or a != b:
        return f"{path}: {a!r} vs {b!r}"
    return None


def _same_but_nan_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """Float arrays with NaN in the same places and the same bytes everywhere else. A NaN's
    sign and payload carry no value, and numpy's SIMD kernels (AVX-512) set them by vector
    lane: exp of one NaN over a whole matrix and over the kept pairs alone can differ there."""
    if a.dtype.kind != "f":
        return False
    na, nb = np.isnan(a), np.isnan(b)
    return bool(np.array_equal(na, nb)) and a[~na].tobytes() == b[~nb].tobytes()


def assert_same(a, b):
    msg = same(a, b)
    assert msg is None, msg


def outcome(fn, *args):
    """``fn(*args)``, or the type of what it raised."""
    try:
        return fn(*args)
    except Exception as e:  # noqa: BLE001 - the exception type is compared
        return ("raised", type(e).__name__)


def sprinkle(rng, a, p=0.1):
    """A float copy of ``a`` with special values at a fraction ``p`` of its entries."""
    a = np.array(a, dtype=float)
    flat = a.reshape(-1)
    hit = rng.random(flat.size) < p
    flat[hit] = rng.choice(SPECIALS, int(hit.sum()))
    return a


def generator(state):
    g = np.random.Generator(np.random.Philox())
    g.bit_generator.state = copy.deepcopy(state)
    return g


# ----------------------------------------------------------------------------- recording


def _record(scenario, seed, seconds):
    """Every call a ``classical`` episode makes to the fast functions, for ``seconds``."""
    from pydrake.systems.analysis import Simulator

    from orr_drake.diagram import build_navigation_diagram

    calls = {k: [] for k in ("detect", "fuse", "graph_nodes", "update_small", "adjacency", "world")}

    def wrap(name, fn):
        def rec(*args):
            kept = [("rng", copy.deepcopy(a.bit_generator.state)) if isinstance(a, np.random.Generator)
                    else a for a in args]
            calls[name].append(tuple(kept))
            return fn(*args)
        return rec

    patches = [(det_mod, "detect", "detect"), (fus_mod, "fuse", "fuse"),
               (rg_sys, "graph_nodes", "graph_nodes"), (pipe, "_update_small", "update_small"),
               (pipe, "adjacency", "adjacency")]
    saved = [(mod, attr, getattr(mod, attr)) for mod, attr, _ in patches]
    real_update = ObstacleWorld._update

    def world_update(self, context, discrete_state):
        calls["world"].append((np.array(context.get_discrete_state(0).get_value()), context.get_time(),
                               np.array(self._robot_pose.Eval(context)),
                               np.array(self._robot_velocity.Eval(context))))
        return real_update(self, context, discrete_state)

    try:
        for mod, attr, name in patches:
            setattr(mod, attr, wrap(name, getattr(mod, attr)))
        ObstacleWorld._update = world_update
        nav = build_navigation_diagram(load_scenario(scenario), method="classical", seed=seed)
        sim = Simulator(nav.diagram)
        sim.Initialize()
        sim.AdvanceTo(seconds)
    finally:
        for mod, attr, fn in saved:
            setattr(mod, attr, fn)
        ObstacleWorld._update = real_update
    return nav, calls


@pytest.fixture(scope="module")
def indoor():
    return _record("indoor_dynamic", 92, 4.0)


@pytest.fixture(scope="module")
def outdoor():
    return _record("outdoor_semistructured", 15, 3.0)


# ----------------------------------------------------------------------------- small helpers


def test_numpy_rules_of_the_scalar_helpers():
    vals = np.array([-0.0, 0.0, -1.0, 1.0, 0.5, np.nan, np.inf, -np.inf])
    grid = np.array(np.meshgrid(vals, vals, vals, indexing="ij")).reshape(3, -1).T
    for x, lo, hi in grid:
        want = np.clip(np.float64(x), lo, hi)
        for clip in (np_clip_nb, clip_scalar_bounds):
            assert_same(np.float64(clip(x, lo, hi)), want)
    for a, b in grid[:, :2]:
        assert_same(np.float64(np_minimum_nb(a, b)), np.minimum(np.float64(a), np.float64(b)))
        assert_same(np.float64(np_maximum_nb(a, b)), np.maximum(np.float64(a), np.float64(b)))
        # NaN sorts after everything (np.sort's order).
        assert bool(nan_last_less_nb(a, b)) == bool(a < b or (np.isnan(b) and not np.isnan(a)))


def test_block_sum_is_numpys():
    rng = np.random.default_rng(0)
    for n in range(0, 129):
        a = rng.uniform(0.0, 10.0, n + 3) * 10.0 ** rng.integers(-8, 8, n + 3)
        assert_same(np.float64(fus_mod._block_sum(a, 0, n)), a[:n].sum())
        assert_same(np.float64(fus_mod._block_sum(a, 2, n)), a[2:n + 2].sum())


def test_stable_argsort_is_numpys():
    rng = np.random.default_rng(1)
    for n in range(0, 70):
        d = rng.integers(0, 5, n).astype(float)
        d[rng.random(n) < 0.2] = np.nan
        d[rng.random(n) < 0.1] = -0.0
        assert_same(obs_mod._stable_argsort(d), np.argsort(d, kind="stable"))


# ----------------------------------------------------------------------------- world


def old_update(self, context, discrete_state):
    """``ObstacleWorld._update`` before the compiled loops (its helpers are the references)."""
    x = context.get_discrete_state(self._state_index).get_value()
    new = x.copy()
    dt = self._dt
    step = tick_of(context.get_time(), dt)
    agents = x[: self._na * AGENT_FIELDS].reshape(self._na, AGENT_FIELDS)
    veh = x[self._na * AGENT_FIELDS :].reshape(self._nv, VEHICLE_FIELDS)
    new_agents = new[: self._na * AGENT_FIELDS].reshape(self._na, AGENT_FIELDS)
    new_veh = new[self._na * AGENT_FIELDS :].reshape(self._nv, VEHICLE_FIELDS)
    robot = self._robot_pose.Eval(context)
    rv = self._robot_velocity.Eval(context)
    veh_pos, veh_dir = self._vehicle_kinematics_reference(veh)
    if self._na:
        lay = self._layout
        rng = self._orca_rng.at(step)
        to_goal = agents[:, 6:8] - agents[:, 0:2]
        dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
        speed = np.minimum(lay.agent_speeds, lay.agent_speeds * dist)
        pref = to_goal * (speed / np.maximum(dist, 1e-9))[:, None]
        pref += PREF_JITTER * rng.standard_normal((self._na, 2))
        sim = self._sim
        rows = agents[:, 0:4].tolist()
        prefs = pref.tolist()
        for i in range(self._na):
            px, py, vx, vy = rows[i]
            sim.set_agent_position(i, (px, py))
            sim.set_agent_velocity(i, (vx, vy))
            sim.set_agent_pref_velocity(i, tuple(prefs[i]))
        k = self._na
        if self._robot_visible:
            vel = (rv[0] * np.cos(robot[2]), rv[0] * np.sin(robot[2]))
            sim.set_agent_position(k, (robot[0], robot[1]))
            sim.set_agent_velocity(k, vel)
            sim.set_agent_pref_velocity(k, vel)
            k += 1
        for j in range(self._nv):
            vel = tuple(veh_dir[j] * veh[j, 1])
            sim.set_agent_position(k + j, tuple(veh_pos[j]))
            sim.set_agent_velocity(k + j, vel)
            sim.set_agent_pref_velocity(k + j, vel)
        sim.do_step()
        out = []
        for i in range(self._na):
            p = sim.get_agent_position(i)
            v = sim.get_agent_velocity(i)
            out.append((p.x, p.y, v.x, v.y))
        new_agents[:, 0:4] = out
        new_agents[:, 4:6] = (new_agents[:, 2:4] - agents[:, 2:4]) / dt
        new_agents[:, 8] = agents[:, 8] + dt
        gap = new_agents[:, 6:8] - new_agents[:, 0:2]
        reached = np.hypot(gap[:, 0], gap[:, 1]) < GOAL_REACHED
        speed = np.hypot(new_agents[:, 2], new_agents[:, 3])
        frozen = (speed < FROZEN_SPEED) & (new_agents[:, 8] > FROZEN_PATIENCE)
        for i in np.flatnonzero(reached | frozen | (new_agents[:, 8] > GOAL_PATIENCE)):
            g = self._new_goal(int(i), new_agents[i, 0:2], step)
            if g is not None:
                new_agents[i, 6:8] = g
            new_agents[i, 8] = 0.0
    if self._nv:
        self._update_vehicles_reference(veh, new_veh, veh_pos, veh_dir, robot)
    discrete_state.set_value(self._state_index, new)


def _bits(args):
    """pyrvo arguments as comparable bits (ints and the doubles pybind receives)."""
    if isinstance(args, (tuple, list)):
        return tuple(_bits(a) for a in args)
    if isinstance(args, (int, np.integer)) and not isinstance(args, bool):
        return ("i", int(args))
    return ("f", float(args).hex())


class _RecordingSim:
    """The world's pyrvo simulator, logging every call (and every value read back)."""

    def __init__(self, sim):
        self._sim_ = sim
        self.log = []

    def __getattr__(self, name):
        fn = getattr(self._sim_, name)

        def call(*args):
            self.log.append((name, _bits(args)))
            out = fn(*args)
            if name.startswith("get_"):
                self.log.append(("->", _bits((out.x, out.y))))
            return out
        return call


def _states(world, calls, rng, n_random):
    """Recorded world inputs plus perturbed ones: agents at their goals, frozen, at the
    patience limits; vehicles on equal, negative, huge or non-finite arc lengths."""
    na, nv = world.num_agents, world.num_vehicles
    out = list(calls)
    base = calls or [(np.array(world.CreateDefaultContext().get_discrete_state(0).get_value()), 0.0,
                      np.array([*world.layout.start[:2], 0.3]), np.array([0.5, 0.1]))]
    for _ in range(n_random):
        x, t, robot, rv = base[int(rng.integers(len(base)))]
        x = x.copy()
        agents = x[: na * AGENT_FIELDS].reshape(na, AGENT_FIELDS)
        veh = x[na * AGENT_FIELDS :].reshape(nv, VEHICLE_FIELDS)
        if na:
            i = int(rng.integers(na))
            choice = rng.integers(5)
            if choice == 0:
                agents[i, 0:2] = agents[i, 6:8] + rng.normal(0, 0.2, 2)
            elif choice == 1:
                agents[i, 2:4] = 0.0
                agents[i, 8] = FROZEN_PATIENCE + rng.choice([-DT, 0.0, DT])
            elif choice == 2:
                agents[i, 8] = GOAL_PATIENCE + rng.choice([-DT, 0.0])
            elif choice == 3:
                agents[i, 0:2] = agents[i, 6:8]  # exactly at the goal
            agents[:, 2:4] += rng.normal(0, 0.1, (na, 2))
        if nv:
            choice = rng.integers(6)
            if choice == 0 and nv > 1:
                veh[1, 0] = veh[0, 0]  # a tie: numpy's argsort decides
            elif choice == 1:
                veh[:, 0] = -rng.uniform(0, 50, nv)
            elif choice == 2:
                veh[:, 0] += rng.uniform(0, 1e4, nv)
            elif choice == 3 and not na:
                veh[int(rng.integers(nv)), 0] = rng.choice([np.nan, np.inf])
            veh[:, 1] = rng.uniform(-0.5, 3.5, nv)
            veh[:, 2] = rng.normal(0, 1, nv)
        robot = robot.copy()
        if nv and rng.random() < 0.5:  # stand in a vehicle's lane, a few metres ahead of it
            pos, dirs = world._vehicle_kinematics_reference(veh)
            j = int(rng.integers(nv))
            robot[:2] = pos[j] + dirs[j] * rng.uniform(-1, 7) + rng.normal(0, 0.5, 2)
        else:
            robot[:2] += rng.normal(0, 1.0, 2)
        robot[2] = rng.uniform(-4, 4)
        rv = np.array([rng.uniform(-0.3, 1.0), rng.uniform(-1.5, 1.5)])
        out.append((x, t + DT * int(rng.integers(0, 40)), robot, rv))
    return out


def _check_world(world, inputs):
    ctx = world.CreateDefaultContext()
    pose, velocity = world.GetInputPort("robot_pose"), world.GetInputPort("robot_velocity")
    sim = world._sim
    results = []
    try:
        for update in (old_update, ObstacleWorld._update):
            world._sim = log = _RecordingSim(sim)
            states = []
            for x, t, robot, rv in inputs:
                ctx.SetTime(t)
                ctx.SetDiscreteState(x)
                pose.FixValue(ctx, robot)
                velocity.FixValue(ctx, rv)
                ds = world.AllocateDiscreteVariables()
                update(world, ctx, ds)
                states.append(np.array(ds.get_vector(0).get_value()))
            results.append((states, log.log))
    finally:
        world._sim = sim
    (old_states, old_log), (new_states, new_log) = results
    for a, b in zip(old_states, new_states, strict=True):
        assert_same(a, b)
    assert new_log == old_log  # what pyrvo is fed: same calls, same order, same doubles
    for x, _, _, _ in inputs:
        assert_same(world.objects_from_state(x), world._objects_from_state_reference(x))
        na = world.num_agents
        veh = x[na * AGENT_FIELDS :].reshape(world.num_vehicles, VEHICLE_FIELDS)
        assert_same(world.vehicle_kinematics(veh), world._vehicle_kinematics_reference(veh))


def test_world_indoor_matches_the_old_update(indoor):
    nav, calls = indoor
    world = nav.system("world")
    assert world.num_agents and world._robot_visible
    _check_world(world, _states(world, calls["world"], np.random.default_rng(2), 60))


def test_world_vehicles_match_the_old_update(outdoor):
    nav, calls = outdoor
    world = nav.system("world")
    assert world.num_vehicles > 1 and not world.num_agents
    _check_world(world, _states(world, calls["world"], np.random.default_rng(3), 200))


@pytest.mark.parametrize("yield_to_robot", [True, False])
def test_world_agents_and_vehicles_match_the_old_update(yield_to_robot):
    cfg = load_scenario("outdoor_semistructured", {"pedestrians.count": [3, 3],
                                                   "vehicles.yield_to_robot": yield_to_robot})
    world = ObstacleWorld(generate_layout(cfg, 7), DT)
    assert world.num_agents and world.num_vehicles and world._robot_visible
    inputs = _states(world, [], np.random.default_rng(4), 80)
    _check_world(world, inputs)
    # ... and along a trajectory of its own.
    ctx = world.CreateDefaultContext()
    world.GetInputPort("robot_pose").FixValue(ctx, np.array([*world.layout.start[:2], 0.2]))
    world.GetInputPort("robot_velocity").FixValue(ctx, np.array([0.6, 0.0]))
    track = []
    for k in range(40):
        ctx.SetTime(k * DT)
        track.append((np.array(ctx.get_discrete_state(0).get_value()), k * DT,
                      np.array([*world.layout.start[:2], 0.2]), np.array([0.6, 0.0])))
        ctx.SetDiscreteState(world.EvalUniquePeriodicDiscreteUpdate(ctx))
    _check_world(world, track)


# ----------------------------------------------------------------------------- detector


def old_miss_probability(cfg, lux):
    glare = max(lux - cfg.glare_lux, 0.0) / 1000.0
    return float(np.clip(cfg.miss_rate + cfg.glare_miss_per_klux * glare, 0.0, 1.0))


def _check_detect(args):
    pose, objects, cfg, lux, room, occluders, state = args
    g_ref, g_new = generator(state), generator(state)
    ref = outcome(det_mod.detect_reference, pose, objects, cfg, lux, room, occluders, g_ref)
    new = outcome(det_mod.detect, pose, objects, cfg, lux, room, occluders, g_new)
    assert_same(new, ref)
    assert same(g_new.bit_generator.state, g_ref.bit_generator.state) is None  # the same draws


def test_detect_matches_the_reference(indoor, outdoor):
    rng = np.random.default_rng(5)
    calls = indoor[1]["detect"] + outdoor[1]["detect"]
    assert calls
    for pose, objects, cfg, lux, room, occluders, (_, state) in calls:
        _check_detect((pose, objects, cfg, lux, room, occluders, state))
    for _ in range(400):
        pose, objects, cfg, lux, room, occluders, (_, state) = calls[int(rng.integers(len(calls)))]
        pose = pose + rng.normal(0, 1.0, 3)
        n = len(objects)
        choice = rng.integers(6)
        pos = objects.positions + rng.normal(0, 0.5, (n, 2))
        types, half = objects.types, objects.half_extents
        if choice == 0:
            pos = sprinkle(rng, pos)
        elif choice == 1:
            types = rng.choice([STATIC, DYNAMIC, TARGET], n)
        elif choice == 2:
            half = sprinkle(rng, half, 0.05)
        objects = dataclasses.replace(objects, positions=pos, types=types, half_extents=half,
                                      velocities=objects.velocities + rng.normal(0, 0.3, (n, 2)))
        if choice == 3:
            objects = dataclasses.replace(objects, types=np.full(n, TARGET))
        cfg = DetectorConfig(fov_deg=float(rng.choice([87.0, 30.0, 360.0])), range_max=cfg.range_max,
                             miss_rate=float(rng.choice([0.0, 0.05, 0.5])))
        lux = float(rng.choice([800.0, 2500.0, 6000.0]))
        _check_detect((pose, objects, cfg, lux, room, occluders, state))
    # Empty inputs and a float32 pose (off the fast path).
    pose, objects, cfg, lux, room, occluders, (_, state) = calls[0]
    _check_detect((pose, ObjectSet.empty(), cfg, lux, room, occluders, state))
    _check_detect((pose.astype(np.float32), objects, cfg, lux, room, occluders, state))
    _check_detect((pose, objects, cfg, lux, None, (np.zeros((0, 4)), np.zeros((0, 3))), state))
    for lux in (-1e9, 0.0, 2000.0, 2000.0 + 1e-9, 5333.0, 1e9, np.nan, np.inf):
        for cfg in (DetectorConfig(), DetectorConfig(miss_rate=0.0, glare_miss_per_klux=0.0)):
            assert_same(det_mod.miss_probability(cfg, lux), old_miss_probability(cfg, lux))


# ----------------------------------------------------------------------------- fusion


LIDARS = (LidarConfig(), LidarConfig(beams=90, fov_deg=270.0), LidarConfig(beams=1), LidarConfig(beams=7))


def _random_detections(rng, n):
    pos = rng.normal(0, 4.0, (n, 2))
    sizes = np.abs(rng.normal(0.3, 0.2, (n, 2)))
    round_ = rng.random(n) < 0.4
    sizes[round_, 1] = sizes[round_, 0]
    conf = rng.uniform(0.0, 1.2, n)
    vel = rng.normal(0, 1, (n, 2))
    if rng.random() < 0.5:
        pos, sizes = sprinkle(rng, pos, 0.05), sprinkle(rng, sizes, 0.05)
        conf, vel = sprinkle(rng, conf, 0.05), sprinkle(rng, vel, 0.05)
    if n and rng.random() < 0.2:
        pos[0] = 0.0
    return Detections(types=rng.integers(0, 3, n), kinds=rng.integers(0, 15, n), positions=pos,
                      velocities=vel, sizes=sizes, confidences=conf, truth_ids=rng.integers(0, 50, n))


def _random_scan(rng, lidar, obs):
    """A scan with returns near the detections, noise, NaN / inf / clipped beams."""
    scan = np.full(lidar.beams, lidar.range_max)
    ang = beam_angles(lidar)
    for p in obs.positions[np.isfinite(obs.positions).all(axis=1)]:
        b = math.atan2(p[1], p[0])
        near = np.abs((ang - b + np.pi) % (2 * np.pi) - np.pi) < 0.15
        scan[near] = np.hypot(*p) - 0.25 + rng.normal(0, 0.03, int(near.sum()))
    special = rng.random(lidar.beams) < 0.05
    scan[special] = rng.choice([np.nan, np.inf, lidar.range_min, lidar.range_max, -1.0], int(special.sum()))
    return scan


def test_fuse_matches_the_reference(indoor, outdoor):
    calls = indoor[1]["fuse"] + outdoor[1]["fuse"]
    assert calls
    for args in calls:
        assert_same(fus_mod.fuse(*args), fus_mod.fuse_reference(*args))
    rng = np.random.default_rng(6)
    for k in range(500):
        lidar = LIDARS[k % len(LIDARS)]
        d = _random_detections(rng, int(rng.integers(0, 9)))
        scan = _random_scan(rng, lidar, d)
        det = DetectorConfig(range_max=float(rng.choice([8.0, 15.0])))
        gate = float(rng.choice([3.0, 0.0, 1e9]))
        angles = beam_angles(lidar)
        assert_same(fus_mod.fuse(d, scan, angles, lidar, det, gate),
                    fus_mod.fuse_reference(d, scan, angles, lidar, det, gate))
    # Unsorted angles, no beams, a malformed row count, a mismatched scan.
    lidar = LidarConfig()
    d = _random_detections(rng, 5)
    scan = _random_scan(rng, lidar, d)
    bad = beam_angles(lidar)[::-1].copy()
    for args in ((d, scan, bad, lidar, DetectorConfig()),
                 (d, np.zeros(0), np.zeros(0), lidar, DetectorConfig()),
                 (dataclasses.replace(d, confidences=d.confidences[:3]), scan, beam_angles(lidar), lidar,
                  DetectorConfig()),
                 (d, scan[:-1], beam_angles(lidar), lidar, DetectorConfig()),
                 (Detections.empty(), scan, beam_angles(lidar), lidar, DetectorConfig())):
        assert_same(outcome(fus_mod.fuse, *args), outcome(fus_mod.fuse_reference, *args))


def test_closest_surface_matches_the_reference():
    rng = np.random.default_rng(7)
    for k in range(400):
        lidar = LIDARS[k % len(LIDARS)]
        n = int(rng.integers(0, 7))
        pos = rng.normal(0, 3.0, (n, 2))
        if k % 3 == 0:
            pos = sprinkle(rng, pos, 0.1)
        bearing, rng_ = np.arctan2(pos[:, 1], pos[:, 0]), np.hypot(pos[:, 0], pos[:, 1])
        inner = np.abs(rng.normal(0.3, 0.5, n))
        if k % 5 == 0:
            inner = sprinkle(rng, inner, 0.2)
        zi = np.zeros(n, int)
        d = Detections(zi, zi, pos, pos, np.zeros((n, 2)), np.ones(n), zi)
        scan = _random_scan(rng, lidar, d)
        angles = beam_angles(lidar)
        assert_same(outcome(fus_mod._closest_surface, bearing, rng_, inner, scan, angles, lidar),
                    outcome(fus_mod._closest_surface_reference, bearing, rng_, inner, scan, angles, lidar))
    # A big object right in front: a window of more than 128 beams (left to the reference).
    lidar = LidarConfig()
    d = _random_detections(rng, 3)
    d = dataclasses.replace(d, positions=np.array([[0.6, 0.0], [3.0, 1.0], [-2.0, 0.5]]),
                            sizes=np.array([[0.59, 0.59], [0.3, 0.3], [0.2, 0.4]]), confidences=np.ones(3))
    scan = _random_scan(rng, lidar, d)
    assert_same(fus_mod.fuse(d, scan, beam_angles(lidar), lidar, DetectorConfig()),
                fus_mod.fuse_reference(d, scan, beam_angles(lidar), lidar, DetectorConfig()))


# ----------------------------------------------------------------------------- relation graph


def old_update_small(previous, nodes, p, omega, attn, f):
    """``pipeline._update_small`` before the compiled pruning and lookups."""
    ids, n = nodes.ids, len(nodes.ids)
    prev_r = previous.raw_strength if previous is not None else None
    prev_ids = previous.node_ids if previous is not None else ids[:0]
    src = np.full(n, -1, dtype=np.int64)
    if prev_r is not None and len(prev_r) == len(prev_ids) and len(prev_r):
        rows, found = pipe._lookup(prev_ids, ids)
        src[found] = rows[found]
    else:
        prev_r = np.zeros((0, 0))
    weights = np.empty((n, n))
    raw = np.empty((n, n))
    relation_core_nb(
        np.ascontiguousarray(nodes.positions, dtype=np.float64),
        np.ascontiguousarray(nodes.velocities, dtype=np.float64),
        node_classes(nodes.types).astype(np.int64),
        np.ascontiguousarray(p.gamma * p.table(), dtype=np.float64),
        float(p.alpha), float(p.beta), float(p.d_max), float(p.v_max), float(p.d_th), float(p.v_still),
        float(omega), np.ascontiguousarray(prev_r, dtype=np.float64), src,
        np.zeros((0, 0)) if attn is None else np.ascontiguousarray(attn, dtype=np.float64),
        weights, raw,
    )
    weights, raw = weights.astype(f, copy=False), raw.astype(f, copy=False)
    edges = np.greater_equal(raw, p.tau_r)
    if p.tau_r <= 0.0:
        edges.reshape(-1)[:: n + 1] = False
    pruned = np.multiply(raw, edges)
    count = int(np.count_nonzero(edges))
    conf = 0.0 if nodes.degraded or count == 0 else float(pruned.sum(dtype=np.float64)) / count
    return pipe._finish(nodes, p, raw, pruned, edges, weights, conf, attn is not None)


def _random_tracks(rng, n):
    ids = np.sort(rng.choice(40, n, replace=False)) if n <= 40 else np.arange(n)
    if rng.random() < 0.3 and n > 1:
        ids = rng.integers(-2, 8, n)  # repeated, negative, unordered
    pos, vel = rng.normal(5, 3, (n, 2)), rng.normal(0, 1, (n, 2))
    if rng.random() < 0.3:
        pos, vel = sprinkle(rng, pos, 0.05), sprinkle(rng, vel, 0.05)
    sizes = np.abs(rng.normal(0.3, 0.2, (n, 2)))
    if rng.random() < 0.2:
        sizes = sprinkle(rng, sizes, 0.1)
    return Tracks(ids=ids, types=rng.integers(-1, 4, n), kinds=np.zeros(n, int), positions=pos,
                  velocities=vel, accelerations=np.zeros((n, 2)), sizes=sizes,
                  covariances=np.zeros((n, 6, 6)), confidences=np.ones(n), truth_ids=np.zeros(n, int))


def test_graph_nodes_matches_the_reference(indoor, outdoor):
    calls = indoor[1]["graph_nodes"] + outdoor[1]["graph_nodes"]
    assert calls
    for args in calls:
        assert_same(pipe.graph_nodes(*args), pipe.graph_nodes_reference(*args))
    rng = np.random.default_rng(8)
    for _ in range(400):
        goal, pose, velocity, tracks, previous = calls[int(rng.integers(len(calls)))]
        tracks = _random_tracks(rng, int(rng.integers(0, 30)))
        if rng.random() < 0.2:
            tracks = dataclasses.replace(tracks, types=tracks.types[: len(tracks) // 2])  # malformed
        pose = sprinkle(rng, pose, 0.1)
        velocity = sprinkle(rng, velocity, 0.1)
        if rng.random() < 0.1:
            pose = pose[:2]
        for prev in (previous, None):
            assert_same(outcome(pipe.graph_nodes, goal, pose, velocity, tracks, prev),
                        outcome(pipe.graph_nodes_reference, goal, pose, velocity, tracks, prev))
    big = np.array([1e308, 1e308, 0.0])
    assert_same(pipe.graph_nodes(np.zeros(2), big, np.zeros(2), Tracks.empty()),
                pipe.graph_nodes_reference(np.zeros(2), big, np.zeros(2), Tracks.empty()))


def test_update_small_matches_the_old_code(indoor, outdoor):
    calls = indoor[1]["update_small"] + outdoor[1]["update_small"]
    assert calls
    for args in calls:
        assert_same(pipe._update_small(*args), old_update_small(*args))
    rng = np.random.default_rng(9)
    goal = np.array([5.0, 5.0])
    params = (RelationParams(), RelationParams(tau_r=0.0), RelationParams(tau_r=0.7, tau=0.9))
    previous = None
    for k in range(150):
        tracks = _random_tracks(rng, int(rng.integers(0, 25)))
        nodes = pipe.graph_nodes(goal, np.array([1.0, 2.0, 0.3]), np.array([0.5, 0.1]), tracks, previous)
        n = len(nodes.ids)
        p = params[k % 3]
        attn = None if k % 4 else np.abs(rng.normal(0, 1, (n, n)))
        f = np.dtype(np.float64 if k % 5 == 0 else np.float32)
        if k % 7 == 0:
            nodes = dataclasses.replace(nodes, degraded=True)
        prev = previous if k % 6 else None
        new = pipe._update_small(prev, nodes, p, 0.55, attn, f)
        assert_same(new, old_update_small(prev, nodes, p, 0.55, attn, f))
        previous = new


def test_adjacency_matches_the_reference(indoor, outdoor):
    calls = indoor[1]["adjacency"] + outdoor[1]["adjacency"]
    assert calls
    for args in calls:
        assert_same(rel.adjacency(*args), rel.adjacency_reference(*args))
    rng = np.random.default_rng(10)
    for k in range(400):
        n = int(rng.integers(0, 40))
        r = rng.random((n, n)) * (rng.random((n, n)) < 0.5)
        if k % 4 == 0:
            r = sprinkle(rng, r, 0.05)
        if k % 9 == 0:
            r[:] = 0.25  # std 0
        r = r.astype(np.float32 if k % 3 else np.float64)
        tau = float(rng.choice([0.3, 0.0, 0.7, -1.0]))
        assert_same(outcome(rel.adjacency, r, tau), outcome(rel.adjacency_reference, r, tau))
    for r in (np.zeros((2, 3)), np.zeros(4), np.ones((3, 3), dtype=int), np.ones((1, 1))):
        assert_same(outcome(rel.adjacency, r), outcome(rel.adjacency_reference, r))


# ----------------------------------------------------------------------------- observation


def old_action_to_velocity(action, v_min, v_max, w_max):
    a = np.clip(np.nan_to_num(np.asarray(action, dtype=float).reshape(2), nan=0.0), -1.0, 1.0)
    return np.array([np.clip(a[0] * v_max, v_min, v_max), a[1] * w_max])


def test_action_to_velocity_matches_the_old_code():
    rng = np.random.default_rng(11)
    actions = [rng.normal(0, 1.5, 2) for _ in range(300)]
    actions += [np.array([a, b]) for a in SPECIALS + (1.0, -1.0, 2.0) for b in SPECIALS + (0.5,)]
    actions += [np.array([0.3, -0.2], dtype=np.float32), [0.4, 0.1], np.array([[0.2], [0.9]])]
    for action in actions:
        for limits in ((-0.3, 1.0, 1.5), (0.0, 0.0, 0.0), (-1.0, np.inf, 2.0), (0.5, np.float32(0.7), 1)):
            assert_same(obs_mod.action_to_velocity(action, *limits), old_action_to_velocity(action, *limits))
    assert_same(outcome(obs_mod.action_to_velocity, np.zeros(3), -0.3, 1.0, 1.5),
                outcome(old_action_to_velocity, np.zeros(3), -0.3, 1.0, 1.5))


def _graph_cases(indoor, outdoor):
    """(graph, tracks, pose, velocity) of the recorded relation-graph ticks."""
    cases = []
    for _goal, pose, velocity, tracks, previous in indoor[1]["graph_nodes"] + outdoor[1]["graph_nodes"]:
        cases.append((previous, tracks, np.asarray(pose, dtype=float), np.asarray(velocity, dtype=float)))
    return cases


def _random_graph(rng, tracks):
    n = 2 + int(rng.integers(0, 40))
    ids = np.concatenate([[-1, -2], rng.choice(np.concatenate([tracks.ids, rng.integers(0, 60, 5)]), n - 2)])
    pos = rng.normal(4, 3, (n, 2))
    vel = rng.normal(0, 1, (n, 2))
    adj = rng.random((n, n))
    if rng.random() < 0.4:
        pos, vel, adj = sprinkle(rng, pos, 0.05), sprinkle(rng, vel, 0.05), sprinkle(rng, adj, 0.05)
    if n > 2 and rng.random() < 0.3:
        pos[3:6] = pos[2]  # equal distances: the stable order decides
    z = np.zeros((n, n))
    return RelationGraphState(
        node_ids=ids.astype(np.int64), node_types=np.concatenate([[-1, 2], rng.integers(-1, 4, n - 2)]),
        positions=pos, velocities=vel, strength=z, adjacency=adj.astype(rng.choice([np.float32, np.float64])),
        weights=z, edges=z.astype(bool), confidence=0.5, complexity=0.1, learning_rate=1e-3, exploration=0.1)


def test_graph_observation_matches_the_reference(indoor, outdoor):
    rng = np.random.default_rng(12)
    cases = _graph_cases(indoor, outdoor)
    for graph, tracks, pose, _ in cases:
        if graph is None:
            continue
        for max_nodes, relation in ((32, True), (32, False), (5, True), (2, True), (1, True)):
            args = (graph, tracks, pose, max_nodes, 0.25, 0.3, relation)
            assert_same(outcome(obs_mod.graph_observation, *args),
                        outcome(obs_mod.graph_observation_reference, *args))
    for k in range(400):
        tracks = _random_tracks(rng, int(rng.integers(0, 20)))
        if k % 10 == 0:
            tracks = dataclasses.replace(tracks, sizes=tracks.sizes[: len(tracks) // 2])  # malformed
        graph = _random_graph(rng, tracks)
        pose = rng.normal(3, 3, 3)
        if k % 8 == 0:
            pose = sprinkle(rng, pose, 0.3)
        args = (graph, tracks, pose, int(rng.choice([32, 8, 3])), 0.25, 0.3, bool(k % 5))
        assert_same(outcome(obs_mod.graph_observation, *args),
                    outcome(obs_mod.graph_observation_reference, *args))


def _params(rng, goal, relation=True, beam_angles_=None):
    return ObservationParams(
        goal=goal, time_limit=60.0, beam_index=(np.arange(90) * 360) // 90, range_max=10.0,
        max_nodes=int(rng.choice([32, 4])), robot_radius=0.25, goal_tolerance=0.3,
        relation_features=relation, waypoint_ahead=float(rng.choice([1.5, 0.0, 50.0])),
        beam_angles=beam_angles_, scan_near_scale=float(rng.choice([0.0, 1.0, 0.3])))


def _random_path(rng, pose, goal):
    k = int(rng.choice([1, 2, 3, 8, 20]))
    pts = np.linspace(pose[:2], goal, k) + rng.normal(0, 0.5, (k, 2))
    if k > 2 and rng.random() < 0.3:
        pts[1] = pts[0]  # a zero-length segment
    if rng.random() < 0.1:
        pts = sprinkle(rng, pts, 0.2)
    return pts


def test_build_observation_matches_the_reference(indoor, outdoor):
    rng = np.random.default_rng(13)
    cases = [c for c in _graph_cases(indoor, outdoor) if c[0] is not None]
    scans = [args[1] for args in indoor[1]["fuse"] + outdoor[1]["fuse"]]
    goal = np.array([7.4, 13.5])
    for k in range(400):
        graph, tracks, pose, velocity = cases[int(rng.integers(len(cases)))]
        if k % 3 == 0:
            graph = _random_graph(rng, tracks)
        scan = scans[int(rng.integers(len(scans)))].copy()
        if k % 4 == 0:
            scan = sprinkle(rng, scan, 0.05)
        if k % 7 == 0:
            scan[100:140] = np.nan  # a blind sector
        if k % 6 == 0:
            pose = sprinkle(rng, pose, 0.3)
        if k % 11 == 0:
            velocity = velocity.astype(np.float32)
        params = _params(rng, goal, bool(k % 5), beam_angles(LidarConfig()) if k % 2 else None)
        path = _random_path(rng, np.nan_to_num(pose), goal)
        args = (params, pose, velocity, scan, graph, tracks, path, 0.05 * k)
        assert_same(outcome(obs_mod.build_observation, *args),
                    outcome(obs_mod.build_observation_reference, *args))
    # Off the fast path: a list goal, a short pose, an empty path, an index out of range.
    graph, tracks, pose, velocity = cases[0]
    scan = scans[0]
    path = np.array([[0.0, 0.0], [3.0, 4.0]])
    for params, pose_, path_ in (
        (dataclasses.replace(_params(rng, goal), goal=[7.4, 13.5]), pose, path),
        (_params(rng, goal), pose[:2], path),
        (_params(rng, goal), pose, np.zeros((0, 2))),
        (dataclasses.replace(_params(rng, goal), beam_index=np.array([0, 400])), pose, path),
        (dataclasses.replace(_params(rng, goal), beam_index=np.array([-1, 5])), pose, path),
    ):
        args = (params, pose_, velocity, scan, graph, tracks, path_, 1.0)
        assert_same(outcome(obs_mod.build_observation, *args),
                    outcome(obs_mod.build_observation_reference, *args))


def test_lookahead_matches_geometry():
    rng = np.random.default_rng(14)
    for k in range(600):
        n = int(rng.integers(2, 25))
        path = np.cumsum(rng.normal(0, 1, (n, 2)), axis=0)
        if k % 5 == 0:
            path[rng.integers(n)] = path[rng.integers(n)]
        if k % 9 == 0:
            path *= 1e200
        point = rng.normal(0, 3, 2)
        ahead = float(rng.choice([0.0, 1.5, 1e3, -2.0]))
        ok, x, y = obs_mod._lookahead_nb(path, float(point[0]), float(point[1]), ahead)
        assert ok
        assert_same(np.array([x, y]), lookahead_point(path, point, ahead))
    assert not obs_mod._lookahead_nb(np.array([[0.0, 0.0], [np.nan, 1.0]]), 0.0, 0.0, 1.0)[0]
