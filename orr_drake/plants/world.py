"""The world around the robot: static obstacles, ORCA agents and vehicles on routes."""

from __future__ import annotations

import numpy as np
import pyrvo
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, Context, DiscreteValues, LeafSystem

from orr_drake.objects import BOX, CIRCLE, DYNAMIC, STATIC, TARGET, ObjectSet, kind_code
from orr_drake.plants.layout import Layout, RouteTable, regions_or_room, sample_free_point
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
        robot_pose: ``[x, y, theta]`` of our robot.
        robot_velocity: ``[v, w]`` of our robot.
    Output ports:
        objects: ``ObjectSet`` of static obstacles, dynamic obstacles and the target.
    """

    def __init__(self, layout: Layout, dt: float = 0.05) -> None:
        super().__init__()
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
        self._robot_pose = self.DeclareVectorInputPort("robot_pose", 3)
        self._robot_velocity = self.DeclareVectorInputPort("robot_velocity", 2)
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

    @property
    def layout(self) -> Layout:
        """The episode layout this world was built from."""
        return self._layout

    @property
    def num_agents(self) -> int:
        """Number of ORCA agents (pedestrians and other robots)."""
        return self._na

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
        pts = [sample_free_point(rng, self._layout, float(radii.max()) + 0.05, regions, tries=10)
               for _ in range(n)]
        return np.array([p for p in pts if p is not None]).reshape(-1, 2)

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
        # neighborDist, maxNeighbors, timeHorizon, timeHorizonObst, radius, maxSpeed
        sim.set_agent_defaults(4.0, 8, 2.5, 1.0, 0.3, 1.0)
        add_static_obstacles(sim, lay)
        for i in range(self._na):
            k = sim.add_agent(tuple(lay.agent_positions[i]))
            sim.set_agent_radius(k, float(lay.agent_radii[i]))
            sim.set_agent_max_speed(k, float(lay.agent_speeds[i]) * 1.2)
        if self._robot_visible:
            k = sim.add_agent((float(lay.start[0]), float(lay.start[1])))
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
        pos = np.zeros((self._nv, 2))
        dirs = np.zeros((self._nv, 2))
        for r, table in enumerate(self._route_tables):
            on = self._layout.vehicle_routes == r
            if np.any(on):
                pos[on], dirs[on] = table.locate(veh[on, 0])
        return pos, dirs

    def _update(self, context: Context, discrete_state: DiscreteValues) -> None:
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
        veh_pos, veh_dir = self.vehicle_kinematics(veh)

        if self._na:
            lay = self._layout
            rng = self._orca_rng.at(step)
            to_goal = agents[:, 6:8] - agents[:, 0:2]
            dist = np.hypot(to_goal[:, 0], to_goal[:, 1])
            speed = np.minimum(lay.agent_speeds, lay.agent_speeds * dist)  # slow near goal
            pref = to_goal * (speed / np.maximum(dist, 1e-9))[:, None]
            pref += PREF_JITTER * rng.standard_normal((self._na, 2))
            sim = self._sim
            # Plain floats: pybind converts them far faster than numpy scalars.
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
            # ORCA is local: an agent whose straight line to its goal runs into furniture (or
            # into a crowd that will not part) stops dead. After a while it picks another goal.
            speed = np.hypot(new_agents[:, 2], new_agents[:, 3])
            frozen = (speed < FROZEN_SPEED) & (new_agents[:, 8] > FROZEN_PATIENCE)
            for i in np.flatnonzero(reached | frozen | (new_agents[:, 8] > GOAL_PATIENCE)):
                g = self._new_goal(int(i), new_agents[i, 0:2], step)
                if g is not None:
                    new_agents[i, 6:8] = g
                new_agents[i, 8] = 0.0

        if self._nv:
            self._update_vehicles(veh, new_veh, veh_pos, veh_dir, robot)
        discrete_state.set_value(self._state_index, new)

    def _update_vehicles(
        self, veh: np.ndarray, new_veh: np.ndarray, pos: np.ndarray, dirs: np.ndarray,
        robot: np.ndarray,
    ) -> None:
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
        agents = x[: self._na * AGENT_FIELDS].reshape(self._na, AGENT_FIELDS)
        veh = x[self._na * AGENT_FIELDS :].reshape(self._nv, VEHICLE_FIELDS)
        vpos, vdir = self.vehicle_kinematics(veh)
        t = self._template
        ns, na = len(self._static), self._na
        dyn = slice(ns, ns + na + self._nv)
        pos, vel, acc = t.positions.copy(), t.velocities.copy(), t.accelerations.copy()
        pos[dyn] = np.vstack([agents[:, 0:2], vpos])
        vel[dyn] = np.vstack([agents[:, 2:4], vdir * veh[:, 1:2]])
        acc[dyn] = np.vstack([agents[:, 4:6], vdir * veh[:, 2:3]])
        # Rows that never change are shared between ticks; ObjectSet users never mutate.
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
