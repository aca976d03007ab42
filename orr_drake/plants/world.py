"""The world around the robot: static obstacles, ORCA agents and vehicles on routes."""

from __future__ import annotations

import math

import numpy as np
import pyrvo
from numba import njit
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake._kernels import np_clip_nb, np_maximum_nb, np_minimum_nb
from orr_drake.config import AT_GOAL
from orr_drake.objects import BOX, CIRCLE, DYNAMIC, STATIC, TARGET, ObjectSet, kind_code
from orr_drake.plants.layout import Layout, RouteTable, regions_or_room, sample_free_points
from orr_drake.seeding import (
    STREAM_AGENT_GOALS,
    STREAM_GOAL_CANDIDATES,
    STREAM_ORCA,
    CounterRng,
    episode_rng,
    tick_of,
)

#: Per-agent state: position, velocity, acceleration, goal, time since the goal was set.
AGENT_FIELDS = 9
#: Per-vehicle state: arc length along its route, speed, tangential acceleration.
VEHICLE_FIELDS = 3

ROBOT_PERSONAL_SPACE = 0.1  # m: extra radius ORCA agents keep from our robot
GOAL_REACHED = 0.3  # m: an agent picks a new goal within this distance of its goal
GOAL_PATIENCE = 40.0  # s: an agent that has not reached its goal by then picks another
FROZEN_SPEED = 0.05  # m/s: an agent slower than this ...
FROZEN_PATIENCE = 2.0  # s: ... this long after picking its goal picks another
#: ORCA's agent defaults for people and robots: neighbour distance (m), most neighbours, time
#: horizons toward other agents and toward the static map (s), radius (m), top speed (m/s).
ORCA_AGENT_DEFAULTS = (4.0, 8, 2.5, 1.0, 0.3, 1.0)
#: An agent may walk this multiple of its preferred speed to get round others.
ORCA_SPEEDUP = 1.2
PREF_JITTER = 0.01  # m/s: breaks the symmetric deadlocks of ORCA (docs/design.md, measured facts)
VEHICLE_ACCEL = 2.0  # m/s^2
VEHICLE_BRAKE = 6.0  # m/s^2
VEHICLE_HEADWAY = 1.5  # s


def _box_polygon(b: np.ndarray) -> list[tuple[float, float]]:
    # Counter-clockwise, as RVO2 expects for solid obstacles.
    return [(b[0], b[1]), (b[2], b[1]), (b[2], b[3]), (b[0], b[3])]


def _circle_polygon(c: np.ndarray, sides: int = 8) -> list[tuple[float, float]]:
    # Circumscribed polygon, so the agent never cuts into the true circle.
    r = c[2] / np.cos(np.pi / sides)
    ang = np.arange(sides) * 2 * np.pi / sides
    return [(c[0] + r * np.cos(a), c[1] + r * np.sin(a)) for a in ang]


def add_static_obstacles(sim: pyrvo.RVOSimulator, layout: Layout) -> None:
    """The layout's boxes, circles and the four walls as RVO2 obstacles, processed."""
    for b in layout.boxes:
        sim.add_obstacle(_box_polygon(b))
    for c in layout.circles:
        sim.add_obstacle(_circle_polygon(c))
    w, h = layout.size
    for wall in ([-1, -1, w + 1, 0], [-1, h, w + 1, h + 1], [-1, 0, 0, h], [w, 0, w + 1, h]):
        sim.add_obstacle(_box_polygon(np.array(wall, dtype=float)))
    sim.process_obstacles()


class ObstacleWorld(LeafSystem):
    """Ground truth of everything that is not our robot.

    Pedestrians and other robots are ORCA agents (pyrvo) walking to random goals that
    they can see in a straight line, avoiding each other, the static obstacles, the
    vehicles and (when the scenario says so) our robot. Vehicles follow their closed
    routes, keeping a headway to the vehicle ahead and yielding to the robot.

    The pyrvo simulator held by this system is only a scratch pad: every update loads
    it from the Context's state, so results depend on the Context alone.

    Input ports:
        robot_pose: ``[x, y, theta]`` of our robot; with ``robot_starts`` of N robots (a
            fleet), the N poses one after the other (3N).
        robot_velocity: ``[v, w]`` of our robot (2N for a fleet).
    Output ports:
        objects: ``ObjectSet`` of static obstacles, dynamic obstacles and the target.
    """

    def __init__(self, layout: Layout, dt: float = 0.05, robot_starts: np.ndarray | None = None) -> None:
        """``robot_starts (N, >=2)``: where our N robots start (a fleet; default: the layout's
        one start). The ORCA agents avoid every one of them; vehicles need N = 1."""
        super().__init__()
        starts = np.asarray(layout.start if robot_starts is None else robot_starts, dtype=float)
        self._robot_starts = starts.reshape(-1, starts.shape[-1])[:, :2].copy()
        self._nr = len(self._robot_starts)
        self._layout = layout
        self._dt = float(dt)
        self._seed = layout.seed
        self._orca_rng = CounterRng(layout.seed, STREAM_ORCA)
        cfg = layout.scenario
        self._na = len(layout.agent_positions)
        self._nv = len(layout.vehicle_s0)
        self._robot_radius = cfg.robot.radius
        self._regions = {
            "pedestrian": regions_or_room(cfg.pedestrians.regions, layout.size),
            "robot": regions_or_room(cfg.robots.regions, layout.size),
        }
        self._static = self._static_objects()
        self._route_tables = [RouteTable(route) for route in layout.routes]
        self._template = self._make_template()
        self._goal_candidates = {
            kind: self._candidate_goals(kind, regions) for kind, regions in self._regions.items()
        }
        x0 = np.zeros(self._na * AGENT_FIELDS + self._nv * VEHICLE_FIELDS)
        agents = x0[: self._na * AGENT_FIELDS].reshape(self._na, AGENT_FIELDS)
        agents[:, 0:2] = layout.agent_positions
        agents[:, 6:8] = layout.agent_goals
        veh = x0[self._na * AGENT_FIELDS :].reshape(self._nv, VEHICLE_FIELDS)
        veh[:, 0] = layout.vehicle_s0
        veh[:, 1] = layout.vehicle_speeds
        self._state_index = self.DeclareDiscreteState(BasicVector(x0))
        if self._nr != 1 and self._nv:
            raise ValueError("ObstacleWorld: vehicles yield to one robot; a fleet needs a scene without them")
        self._robot_pose = self.DeclareVectorInputPort("robot_pose", 3 * self._nr)
        self._robot_velocity = self.DeclareVectorInputPort("robot_velocity", 2 * self._nr)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "objects",
            lambda: AbstractValue.Make(self._static),
            self._calc_objects,
            {self.xd_ticket()},
        )
        self._robot_visible = bool(
            (cfg.pedestrians.see_robot and cfg.pedestrians.count[1] > 0)
            or (cfg.robots.see_robot and cfg.robots.count[1] > 0)
        )
        self._sim = self._make_orca()
        # What each agent does at its goal (config.AT_GOAL: 0 next, 1 stop, 2 return).
        modes = layout.agent_modes if len(layout.agent_modes) == self._na else np.zeros(self._na, dtype=int)
        self._modes = modes.tolist()
        self._stop_agents = np.flatnonzero(modes == AT_GOAL.index("stop"))
        self._agent_starts = (layout.agent_starts if len(layout.agent_starts) == self._na
                              else layout.agent_positions)

    @property
    def layout(self) -> Layout:
        """The episode layout this world was built from."""
        return self._layout

    @property
    def num_agents(self) -> int:
        """Number of ORCA agents (pedestrians and other robots)."""
        return self._na

    @property
    def num_object_ids(self) -> int:
        """How many ids the ``objects`` output uses (0 .. this - 1: static, moving, target)."""
        return len(self._template)

    @property
    def num_robots(self) -> int:
        """Number of our robots the world takes poses of (1, or a fleet's size)."""
        return self._nr

    @property
    def num_vehicles(self) -> int:
        """Number of vehicles on routes."""
        return self._nv

    def _static_objects(self) -> ObjectSet:
        lay = self._layout
        nb, nc = len(lay.boxes), len(lay.circles)
        pos = np.vstack([(lay.boxes[:, :2] + lay.boxes[:, 2:]) / 2, lay.circles[:, :2]]) if nb + nc else (
            np.zeros((0, 2))
        )
        half = np.vstack([(lay.boxes[:, 2:] - lay.boxes[:, :2]) / 2,
                          np.repeat(lay.circles[:, 2:3], 2, axis=1)]) if nb + nc else np.zeros((0, 2))
        kinds = np.array([kind_code(k) for k in lay.box_kinds + lay.circle_kinds], dtype=int)
        n = nb + nc
        return ObjectSet(
            ids=np.arange(n), types=np.full(n, STATIC), kinds=kinds,
            shapes=np.array([BOX] * nb + [CIRCLE] * nc, dtype=int), positions=pos,
            velocities=np.zeros((n, 2)), accelerations=np.zeros((n, 2)), half_extents=half,
        )

    def _candidate_goals(self, kind: str, regions: np.ndarray, n: int = 128) -> np.ndarray:
        """Free points an agent of ``kind`` may walk to, drawn once per episode."""
        radii = self._layout.agent_radii[[k == kind for k in self._layout.agent_kinds]]
        if len(radii) == 0:
            return np.zeros((0, 2))
        rng = episode_rng(self._seed, STREAM_GOAL_CANDIDATES, 0 if kind == "pedestrian" else 1)
        return sample_free_points(rng, self._layout, float(radii.max()) + 0.05, regions, n, tries=10)

    def _new_goal(self, i: int, position: np.ndarray, step: int) -> np.ndarray | None:
        """A candidate goal visible from ``position`` (any candidate if none is)."""
        lay = self._layout
        cands = self._goal_candidates[lay.agent_kinds[i]]
        if len(cands) == 0:
            return None
        rng = episode_rng(self._seed, STREAM_AGENT_GOALS, step, i)
        order = rng.permutation(len(cands))
        radius = float(lay.agent_radii[i]) + 0.05
        for k in order[:12]:
            if np.linalg.norm(cands[k] - position) > 1.0 and lay.line_clear(position, cands[k], radius):
                return cands[k]
        return cands[order[0]]

    def _make_orca(self) -> pyrvo.RVOSimulator:
        lay = self._layout
        sim = pyrvo.RVOSimulator()
        sim.set_time_step(self._dt)
        sim.set_agent_defaults(*ORCA_AGENT_DEFAULTS)
        add_static_obstacles(sim, lay)
        for i in range(self._na):
            k = sim.add_agent(tuple(lay.agent_positions[i]))
            sim.set_agent_radius(k, float(lay.agent_radii[i]))
            sim.set_agent_max_speed(k, float(lay.agent_speeds[i]) * ORCA_SPEEDUP)
        if self._robot_visible:
            for start in self._robot_starts:
                k = sim.add_agent((float(start[0]), float(start[1])))
                # ORCA keeps agents exactly touching when squeezed; people leave a little room
                # around a robot, so they see it this much larger than it is.
                sim.set_agent_radius(k, float(self._robot_radius) + ROBOT_PERSONAL_SPACE)
        for _ in range(self._nv):
            k = sim.add_agent((-100.0, -100.0))
            sim.set_agent_radius(k, float(lay.vehicle_radius))
            sim.set_agent_max_speed(k, 10.0)
        return sim

    def vehicle_kinematics(self, veh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions and unit directions ``(Nv, 2)`` of vehicles with state rows ``veh``."""
        c = self._tick_constants()
        pos = np.zeros((self._nv, 2))
        dirs = np.zeros((self._nv, 2))
        if self._nv:
            _locate_nb(veh, c.routes, c.starts, c.units, c.cum, c.segments, c.totals, pos, dirs)
        return pos, dirs

    def _vehicle_kinematics_reference(self, veh: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Plain reference of ``vehicle_kinematics`` (``_locate_nb``): ``RouteTable.locate``."""
        pos = np.zeros((self._nv, 2))
        dirs = np.zeros((self._nv, 2))
        for r, table in enumerate(self._route_tables):
            on = self._layout.vehicle_routes == r
            if np.any(on):
                pos[on], dirs[on] = table.locate(veh[on, 0])
        return pos, dirs

    def _tick_constants(self) -> _TickConstants:
        """The per-episode constants of the per-tick path, built on first use."""
        try:
            return self._tick_consts
        except AttributeError:
            self._tick_consts = _TickConstants(self)
            return self._tick_consts

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
        x = context.get_discrete_state(self._state_index).get_value()
        new = x.copy()
        dt = self._dt
        step = tick_of(context.get_time(), dt)
        na, nv = self._na, self._nv
        agents = x[: na * AGENT_FIELDS].reshape(na, AGENT_FIELDS)
        veh = x[na * AGENT_FIELDS :].reshape(nv, VEHICLE_FIELDS)
        robot = self._robot_pose.Eval(context)
        rv = self._robot_velocity.Eval(context)
        c = self._tick_constants()
        veh_pos, veh_dir = self.vehicle_kinematics(veh)

        if na:
            noise = self._orca_rng.at(step).standard_normal((na, 2))
            sim = self._sim
            # Plain floats: pybind converts them far faster than numpy scalars.
            rows = agents[:, 0:4].tolist()
            prefs_arr = _agent_prefs_nb(agents, c.agent_speeds, noise, PREF_JITTER)
            if len(self._stop_agents):
                # An agent that stops at its goal stands there: no jitter (it still walks
                # back if pushed away).
                at = self._stop_agents
                gap = np.hypot(agents[at, 6] - agents[at, 0], agents[at, 7] - agents[at, 1])
                still = at[gap < GOAL_REACHED]
                prefs_arr[still] = (agents[still, 6:8] - agents[still, 0:2]) * c.agent_speeds[still, None]
            prefs = prefs_arr.tolist()
            set_pos, set_vel = sim.set_agent_position, sim.set_agent_velocity
            set_pref = sim.set_agent_pref_velocity
            for i in range(na):
                px, py, vx, vy = rows[i]
                set_pos(i, (px, py))
                set_vel(i, (vx, vy))
                set_pref(i, tuple(prefs[i]))
            k = na
            if self._robot_visible:
                for r in range(self._nr):
                    pose, v = robot[3 * r:3 * r + 3], rv[2 * r]
                    # numpy's cos / sin (not libm's: they differ on AVX-512 machines).
                    vel = (float(v * np.cos(pose[2])), float(v * np.sin(pose[2])))
                    rx, ry, _ = pose.tolist()
                    set_pos(k, (rx, ry))
                    set_vel(k, vel)
                    set_pref(k, vel)
                    k += 1
            if nv:
                vp = veh_pos.tolist()
                vv = (veh_dir * veh[:, 1:2]).tolist()
                for j in range(nv):
                    vel = tuple(vv[j])
                    set_pos(k + j, tuple(vp[j]))
                    set_vel(k + j, vel)
                    set_pref(k + j, vel)
            sim.do_step()
            get_pos, get_vel = sim.get_agent_position, sim.get_agent_velocity
            out = []
            for i in range(na):
                p = get_pos(i)
                v = get_vel(i)
                out += (p.x, p.y, v.x, v.y)
            new_agents = new[: na * AGENT_FIELDS].reshape(na, AGENT_FIELDS)
            # ORCA is local: an agent whose straight line to its goal runs into furniture (or
            # into a crowd that will not part) stops dead. After a while it picks another goal.
            renew = _agents_after_step_nb(agents, new_agents, np.array(out), dt, GOAL_REACHED,
                                          FROZEN_SPEED, FROZEN_PATIENCE, GOAL_PATIENCE)
            for i in renew.tolist():
                mode = self._modes[i]
                if mode == 0:  # next: another random goal
                    g = self._new_goal(i, new_agents[i, 0:2], step)
                    if g is not None:
                        new_agents[i, 6:8] = g
                elif mode == 2 and math.hypot(*(new_agents[i, 6:8] - new_agents[i, 0:2])) < GOAL_REACHED:
                    # return: head for the other end of its route.
                    start, goal = self._agent_starts[i], self._layout.agent_goals[i]
                    at_start = new_agents[i, 6] == start[0] and new_agents[i, 7] == start[1]
                    new_agents[i, 6:8] = goal if at_start else start
                # stop (and a return agent not yet there) keeps its goal.
                new_agents[i, 8] = 0.0

        if nv:
            new_veh = new[na * AGENT_FIELDS :].reshape(nv, VEHICLE_FIELDS)
            if not _update_vehicles_nb(
                veh, new_veh, veh_pos, veh_dir, float(robot[0]), float(robot[1]), c.routes, c.loop_lengths,
                c.vehicle_speeds, c.vehicle_radius, c.robot_radius, c.yield_to_robot, dt,
                VEHICLE_HEADWAY, VEHICLE_BRAKE, VEHICLE_ACCEL,
            ):
                # Vehicles at equal (or NaN) arc lengths: numpy's argsort order decides.
                self._update_vehicles_reference(veh, new_veh, veh_pos, veh_dir, robot)
        discrete_state.set_value(self._state_index, new)

    def _update_vehicles_reference(
        self, veh: np.ndarray, new_veh: np.ndarray, pos: np.ndarray, dirs: np.ndarray,
        robot: np.ndarray,
    ) -> None:
        """Plain reference of ``_update_vehicles_nb``: speeds, accelerations and arc lengths."""
        lay = self._layout
        dt = self._dt
        r = lay.vehicle_radius
        target = lay.vehicle_speeds.copy()
        for route_idx in np.unique(lay.vehicle_routes):
            on = np.flatnonzero(lay.vehicle_routes == route_idx)
            if len(on) < 2:
                continue
            total = float(np.linalg.norm(
                np.roll(lay.routes[route_idx], -1, axis=0) - lay.routes[route_idx], axis=1).sum())
            s = veh[on, 0] % total
            order = np.argsort(s)
            gaps = (np.roll(s[order], -1) - s[order]) % total - 2 * r - 1.0
            target[on[order]] = np.minimum(target[on[order]], np.maximum(gaps, 0.0) / VEHICLE_HEADWAY)
        if lay.scenario.vehicles.yield_to_robot:
            rel = robot[:2] - pos
            ahead = np.einsum("ij,ij->i", rel, dirs)
            lateral = np.abs(rel[:, 0] * dirs[:, 1] - rel[:, 1] * dirs[:, 0])
            blocking = (ahead > 0) & (ahead < 5.0 + r) & (lateral < r + self._robot_radius + 0.4)
            room = np.maximum(ahead - r - self._robot_radius - 0.5, 0.0) / VEHICLE_HEADWAY
            target = np.where(blocking, np.minimum(target, room), target)
        dv = np.clip(target - veh[:, 1], -VEHICLE_BRAKE * dt, VEHICLE_ACCEL * dt)
        new_veh[:, 1] = veh[:, 1] + dv
        new_veh[:, 2] = dv / dt
        new_veh[:, 0] = veh[:, 0] + 0.5 * (veh[:, 1] + new_veh[:, 1]) * dt

    def _calc_objects(self, context: Context, output: AbstractValue) -> None:
        output.set_value(self.objects_from_state(context.get_discrete_state(self._state_index).get_value()))

    def objects_from_state(self, x: np.ndarray) -> ObjectSet:
        """The ``ObjectSet`` for a world state vector ``x``."""
        t = self._template
        c = self._tick_constants()
        x = np.asarray(x, dtype=float)
        if x.shape != (self._na * AGENT_FIELDS + self._nv * VEHICLE_FIELDS,):
            return self._objects_from_state_reference(x)
        pos, vel, acc = t.positions.copy(), t.velocities.copy(), t.accelerations.copy()
        _dynamic_rows_nb(x, self._na, self._nv, len(self._static), c.routes, c.starts, c.units, c.cum,
                         c.segments, c.totals, pos, vel, acc)
        # Rows that never change are shared between ticks; ObjectSet users never mutate.
        return ObjectSet(t.ids, t.types, t.kinds, t.shapes, pos, vel, acc, t.half_extents)

    def _objects_from_state_reference(self, x: np.ndarray) -> ObjectSet:
        """Plain reference of ``objects_from_state`` (``_dynamic_rows_nb``)."""
        agents = x[: self._na * AGENT_FIELDS].reshape(self._na, AGENT_FIELDS)
        veh = x[self._na * AGENT_FIELDS :].reshape(self._nv, VEHICLE_FIELDS)
        vpos, vdir = self._vehicle_kinematics_reference(veh)
        t = self._template
        ns, na = len(self._static), self._na
        dyn = slice(ns, ns + na + self._nv)
        pos, vel, acc = t.positions.copy(), t.velocities.copy(), t.accelerations.copy()
        pos[dyn] = np.vstack([agents[:, 0:2], vpos])
        vel[dyn] = np.vstack([agents[:, 2:4], vdir * veh[:, 1:2]])
        acc[dyn] = np.vstack([agents[:, 4:6], vdir * veh[:, 2:3]])
        return ObjectSet(t.ids, t.types, t.kinds, t.shapes, pos, vel, acc, t.half_extents)

    def _make_template(self) -> ObjectSet:
        lay = self._layout
        st = self._static
        nd = self._na + self._nv
        dyn_half = np.concatenate([lay.agent_radii, np.full(self._nv, lay.vehicle_radius)])
        dyn_kinds = [kind_code(k) for k in lay.agent_kinds] + [kind_code("vehicle")] * self._nv
        z = np.zeros((nd, 2))
        return ObjectSet(
            ids=np.arange(len(st) + nd + 1),
            types=np.concatenate([st.types, np.full(nd, DYNAMIC), [TARGET]]),
            kinds=np.concatenate([st.kinds, np.array(dyn_kinds, dtype=int), [kind_code("goal")]]),
            shapes=np.concatenate([st.shapes, np.full(nd + 1, CIRCLE)]),
            positions=np.vstack([st.positions, z, lay.goal[None]]),
            velocities=np.vstack([st.velocities, z, np.zeros((1, 2))]),
            accelerations=np.vstack([st.accelerations, z, np.zeros((1, 2))]),
            half_extents=np.vstack(
                [st.half_extents, np.repeat(dyn_half[:, None], 2, axis=1),
                 np.full((1, 2), lay.scenario.task.goal_tolerance)]
            ),
        )


class _TickConstants:
    """What the per-tick path reads from the layout, packed once per episode for the
    compiled loops below (plain arrays and floats; never mutated)."""

    def __init__(self, world: ObstacleWorld) -> None:
        lay = world.layout
        tables = world._route_tables
        nseg = max((len(t.starts) for t in tables), default=0)
        self.routes = np.ascontiguousarray(lay.vehicle_routes, dtype=np.int64).reshape(-1)
        self.starts = np.zeros((len(tables), nseg, 2))
        self.units = np.zeros((len(tables), nseg, 2))
        self.cum = np.zeros((len(tables), nseg + 1))
        self.segments = np.array([len(t.starts) for t in tables], dtype=np.int64)
        for r, t in enumerate(tables):
            m = len(t.starts)
            self.starts[r, :m] = t.starts
            self.units[r, :m] = t.units
            self.cum[r, : m + 1] = t.cum
        self.totals = np.array([t.total for t in tables], dtype=float)
        # The closed length as ``_update_vehicles_reference`` sums it (pairwise, not cumsum).
        self.loop_lengths = np.array(
            [float(np.linalg.norm(np.roll(route, -1, axis=0) - route, axis=1).sum()) for route in lay.routes],
            dtype=float,
        )
        self.agent_speeds = np.ascontiguousarray(lay.agent_speeds, dtype=float)
        self.vehicle_speeds = np.ascontiguousarray(lay.vehicle_speeds, dtype=float)
        self.vehicle_radius = float(lay.vehicle_radius)
        self.robot_radius = float(world._robot_radius)
        self.yield_to_robot = bool(lay.scenario.vehicles.yield_to_robot)


# ----------------------------------------------------------------------------- compiled loops
# The per-tick arithmetic of ``ObstacleWorld`` on a few agents and vehicles, where numpy's
# per-call overhead dominated. Each loop does numpy's operations in numpy's order, element by
# element (no fastmath: no fused multiply-add, no reordering), with numpy's rules for
# NaN and ties in minimum / maximum / clip, and only functions whose numpy kernel is libm's
# on every CPU (hypot, sqrt; not sin / cos / arctan2, which numpy replaces on AVX-512);
# tests/test_fast_world_obs.py holds them to the plain references above bit for bit.


@njit(cache=True, error_model="numpy")
def _locate_one(r, s, starts, units, cum, segments, totals):  # pragma: no cover
    """``RouteTable.locate`` of one arc length ``s`` on route ``r``: x, y, ux, uy."""
    m = segments[r]
    s = s % totals[r]
    if s != s:  # searchsorted puts NaN after everything
        i = m + 1
    else:
        i = 0
        while i <= m and cum[r, i] <= s:
            i += 1
    k = min(max(i - 1, 0), m - 1)
    d = s - cum[r, k]
    ux, uy = units[r, k, 0], units[r, k, 1]
    return starts[r, k, 0] + d * ux, starts[r, k, 1] + d * uy, ux, uy


@njit(cache=True, error_model="numpy")
def _locate_nb(veh, routes, starts, units, cum, segments, totals, pos, dirs):  # pragma: no cover
    """``vehicle_kinematics`` into ``pos`` / ``dirs`` (rows on no known route stay 0)."""
    for j in range(veh.shape[0]):
        r = routes[j]
        if 0 <= r < segments.shape[0]:
            pos[j, 0], pos[j, 1], dirs[j, 0], dirs[j, 1] = _locate_one(
                r, veh[j, 0], starts, units, cum, segments, totals)


@njit(cache=True, error_model="numpy")
def _dynamic_rows_nb(x, na, nv, ns, routes, starts, units, cum, segments, totals,
                     pos, vel, acc):  # pragma: no cover
    """``objects_from_state``'s dynamic rows (agents, then vehicles) written into the
    template copies ``pos`` / ``vel`` / ``acc``."""
    for i in range(na):
        b = i * 9
        pos[ns + i, 0], pos[ns + i, 1] = x[b], x[b + 1]
        vel[ns + i, 0], vel[ns + i, 1] = x[b + 2], x[b + 3]
        acc[ns + i, 0], acc[ns + i, 1] = x[b + 4], x[b + 5]
    for j in range(nv):
        b = na * 9 + j * 3
        row = ns + na + j
        ux = uy = px = py = 0.0
        r = routes[j]
        if 0 <= r < segments.shape[0]:
            px, py, ux, uy = _locate_one(r, x[b], starts, units, cum, segments, totals)
        pos[row, 0], pos[row, 1] = px, py
        vel[row, 0], vel[row, 1] = ux * x[b + 1], uy * x[b + 1]
        acc[row, 0], acc[row, 1] = ux * x[b + 2], uy * x[b + 2]


@njit(cache=True, error_model="numpy")
def _agent_prefs_nb(agents, speeds, noise, jitter):  # pragma: no cover
    """Preferred velocities: toward the goal at the agent's speed, slower within 1 m of
    it, plus ``jitter`` times the unit normal draws ``noise`` (na, 2)."""
    na = agents.shape[0]
    out = np.empty((na, 2))
    for i in range(na):
        tx = agents[i, 6] - agents[i, 0]
        ty = agents[i, 7] - agents[i, 1]
        d = math.hypot(tx, ty)
        f = np_minimum_nb(speeds[i], speeds[i] * d) / np_maximum_nb(d, 1e-9)
        out[i, 0] = tx * f + jitter * noise[i, 0]
        out[i, 1] = ty * f + jitter * noise[i, 1]
    return out


@njit(cache=True, error_model="numpy")
def _agents_after_step_nb(agents, new_agents, out, dt, reached_d, frozen_speed, frozen_patience,
                          patience):  # pragma: no cover
    """Stores ORCA's positions and velocities ``out`` (4 na,), the accelerations and goal
    clocks; returns (ascending) the agents that need a new goal."""
    na = agents.shape[0]
    renew = np.empty(na, dtype=np.int64)
    n = 0
    for i in range(na):
        for c in range(4):
            new_agents[i, c] = out[4 * i + c]
        new_agents[i, 4] = (new_agents[i, 2] - agents[i, 2]) / dt
        new_agents[i, 5] = (new_agents[i, 3] - agents[i, 3]) / dt
        t = agents[i, 8] + dt
        new_agents[i, 8] = t
        gap = math.hypot(new_agents[i, 6] - new_agents[i, 0], new_agents[i, 7] - new_agents[i, 1])
        reached = gap < reached_d
        frozen = math.hypot(new_agents[i, 2], new_agents[i, 3]) < frozen_speed and t > frozen_patience
        if reached or frozen or t > patience:
            renew[n] = i
            n += 1
    return renew[:n]


@njit(cache=True, error_model="numpy")
def _update_vehicles_nb(veh, new_veh, pos, dirs, rx, ry, routes, loop_lengths, speeds, r, robot_radius,
                        yield_to_robot, dt, headway, brake, accel):  # pragma: no cover
    """``_update_vehicles_reference`` element by element. Returns False (having written
    nothing) when two vehicles of a route share an arc length or one is NaN: there the
    order of numpy's argsort decides, so the caller runs the reference."""
    nv = veh.shape[0]
    target = speeds.copy()
    idx = np.empty(nv, dtype=np.int64)
    s = np.empty(nv)
    order = np.empty(nv, dtype=np.int64)
    for route in range(loop_lengths.shape[0]):
        m = 0
        for j in range(nv):
            if routes[j] == route:
                idx[m] = j
                m += 1
        if m < 2:
            continue
        total = loop_lengths[route]
        for q in range(m):
            s[q] = veh[idx[q], 0] % total
            if s[q] != s[q]:
                return False
            order[q] = q
        for a in range(1, m):  # insertion sort of the arc lengths
            key = order[a]
            b = a - 1
            while b >= 0 and s[order[b]] > s[key]:
                order[b + 1] = order[b]
                b -= 1
            order[b + 1] = key
        for a in range(1, m):
            if s[order[a]] == s[order[a - 1]]:
                return False
        for a in range(m):
            gap = (s[order[(a + 1) % m]] - s[order[a]]) % total - 2 * r - 1.0
            j = idx[order[a]]
            target[j] = np_minimum_nb(target[j], np_maximum_nb(gap, 0.0) / headway)
    if yield_to_robot:
        for j in range(nv):
            relx = rx - pos[j, 0]
            rely = ry - pos[j, 1]
            ahead = relx * dirs[j, 0] + rely * dirs[j, 1]
            lateral = abs(relx * dirs[j, 1] - rely * dirs[j, 0])
            if ahead > 0 and ahead < 5.0 + r and lateral < r + robot_radius + 0.4:
                gap = np_maximum_nb(ahead - r - robot_radius - 0.5, 0.0)
                target[j] = np_minimum_nb(target[j], gap / headway)
    lo = -brake * dt
    hi = accel * dt
    for j in range(nv):
        v = veh[j, 1]
        dv = np_clip_nb(target[j] - v, lo, hi)
        new_v = v + dv
        new_veh[j, 1] = new_v
        new_veh[j, 2] = dv / dt
        new_veh[j, 0] = veh[j, 0] + 0.5 * (v + new_v) * dt
    return True
