"""Top-down Meshcat view of a navigation episode, recordable as a self-contained HTML replay.

``NavigationVisualizer`` draws the static scene once (floor, walls, furniture, goal,
vehicle routes) and, on a periodic publish event, moves the dynamic obstacles, the robot,
a subsample of its LiDAR rays and a breadcrumb trail. Every update passes
``time_in_recording``, so ``meshcat.StartRecording()`` before simulating and
``StopRecording()`` + ``PublishRecording()`` after turn the episode into an animation that
``meshcat.StaticHtml()`` embeds (see ``orr_drake.runner.write_html_replay``).

Meshcat animations can move, scale and show/hide existing objects but cannot create
geometry over time (``SetObject`` and ``SetLine`` are never recorded), so the trail is a
pool of spheres switched visible as the robot passes, and ``finish(trajectory)`` draws
the whole path as one line once the episode is over.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Box, Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import Context, EventStatus, LeafSystem

from orr_drake.objects import DYNAMIC, KIND_NAMES, ObjectSet, RelationGraphState
from orr_drake.plants.layout import Layout
from orr_drake.reasoning.pipeline import empty_graph
from orr_drake.systems.lidar import beam_angles

#: Root of everything this visualizer draws in the Meshcat scene tree.
ROOT = "/navigation"

#: Where a fleet's second and later robots are drawn (``robot_<i>`` below it).
FLEET_ROOT = f"{ROOT}/fleet"
#: Body, trail and path colours of a fleet's robots, by index (robot 0 is ``COLORS["ego"]``).
FLEET_COLORS = (
    Rgba(0.10, 0.35, 0.90, 1.0), Rgba(0.05, 0.60, 0.45, 1.0), Rgba(0.85, 0.45, 0.05, 1.0),
    Rgba(0.75, 0.10, 0.55, 1.0), Rgba(0.45, 0.30, 0.15, 1.0), Rgba(0.30, 0.30, 0.30, 1.0),
)

#: Colours by object type / kind.
COLORS = {
    "floor": Rgba(0.96, 0.95, 0.92, 1.0),
    "wall": Rgba(0.25, 0.25, 0.28, 1.0),
    "fixed": Rgba(0.35, 0.35, 0.40, 1.0),
    "static": Rgba(0.55, 0.50, 0.45, 1.0),
    "pedestrian": Rgba(0.95, 0.55, 0.10, 1.0),
    "robot": Rgba(0.60, 0.30, 0.80, 1.0),
    "vehicle": Rgba(0.85, 0.15, 0.15, 1.0),
    "dynamic": Rgba(0.90, 0.20, 0.60, 1.0),
    "goal": Rgba(0.10, 0.75, 0.25, 0.85),
    "route": Rgba(0.85, 0.15, 0.15, 0.6),
    "ego": Rgba(0.10, 0.35, 0.90, 1.0),
    "heading": Rgba(1.0, 1.0, 1.0, 1.0),
    "ray": Rgba(0.95, 0.15, 0.15, 0.45),
    "trail": Rgba(0.10, 0.35, 0.90, 0.8),
    "path": Rgba(0.05, 0.20, 0.70, 1.0),
    "edge": Rgba(0.10, 0.60, 0.85, 0.75),
}

#: Heights (m) of the drawn shapes; in the top-down view a taller shape hides a lower one.
_WALL_H, _STATIC_H, _EGO_H, _RAY_Z, _TRAIL_Z, _PATH_Z = 1.0, 0.6, 0.4, 0.05, 0.08, 0.09
_EDGE_Z = 1.3  # above everything: the relation graph is an overlay
_DYNAMIC_H = {"pedestrian": 1.0, "robot": 0.5, "vehicle": 1.2}
#: Window aspect ratio the camera frames the room for (the viewer keeps the height and
#: widens or narrows to the right for other windows).
_ASPECT = 1280 / 900


class NavigationVisualizer(LeafSystem):
    """Draws a navigation episode in Meshcat, top-down, with periodic (recordable) updates.

    Input ports:
        pose: ``[x, y, theta]`` of the robot.
        objects: ``ObjectSet`` from the world (its ``DYNAMIC`` rows are drawn and moved).
        scan: LiDAR ranges, ``scenario.sensors.lidar.beams`` long.
        graph: (optional) ``RelationGraphState``; its ``max_edges`` strongest kept edges
            are drawn as bars between the nodes, width proportional to R_ij.

    Drawing happens on a periodic publish event (every ``publish_period``) and on
    ``ForcedPublish``.

    Paths (under ``ROOT``): ``floor``, ``walls/*``, ``static/box_i``, ``static/circle_i``,
    ``goal``, ``routes/route_i``, ``dynamic/obj_<id>``, ``robot`` (with ``robot/body``,
    ``robot/heading`` and ``robot/rays/ray_k``), ``trail/crumb_k`` and, after
    ``finish``, ``path``.

    The visualizer keeps Python-side bookkeeping (which obstacles and breadcrumbs exist);
    it resets itself when a publish goes back in time, i.e. when a new simulation starts.
    """

    def __init__(
        self,
        meshcat: Meshcat,
        layout: Layout,
        publish_period: float = 0.1,
        num_rays: int = 60,
        trail_spacing: float = 0.2,
        max_crumbs: int = 300,
        max_edges: int = 40,
        root: str = ROOT,
        color: Rgba | None = None,
        scene: bool = True,
    ) -> None:
        """Draw the static scene in ``meshcat``, set the top-down view, declare the ports.

        Args:
            meshcat: Drake's Meshcat to draw in.
            layout: the episode layout (static scene, goal, routes, scenario).
            publish_period: seconds between drawn frames (also the replay's frame period).
            num_rays: how many of the LiDAR's beams to draw (evenly subsampled).
            trail_spacing: distance (m) the robot travels between breadcrumbs.
            max_crumbs: most breadcrumbs drawn; later motion shows only in ``finish``.
            max_edges: most relation-graph edges drawn per frame (the strongest).
            root: where in the scene tree to draw (a fleet's robots draw under ``FLEET_ROOT``).
            color: the robot's body, trail and path colour (default ``COLORS["ego"]``).
            scene: draw the room, its static obstacles, routes and moving obstacles and set
                the camera; False for a fleet's second and later robots, which draw only
                themselves, their goal, rays, trail and path (their ``objects`` input may
                then stay unconnected).
        """
        super().__init__()
        cfg = layout.scenario
        self._meshcat = meshcat
        self._layout = layout
        self._root = str(root)
        self._color = color if color is not None else COLORS["ego"]
        self._scene = bool(scene)
        self._period = float(publish_period)
        self._radius = float(cfg.robot.radius)
        self._trail_spacing = float(trail_spacing)
        self._max_crumbs = int(max_crumbs)
        # Thin marks in metres would vanish below a pixel in a large scene.
        self._mark = max(0.02, 0.002 * max(layout.size))
        lidar = cfg.sensors.lidar
        n = max(1, min(int(num_rays), lidar.beams))
        self._ray_idx = np.unique(np.linspace(0, lidar.beams, n, endpoint=False).astype(int))
        self._ray_angles = beam_angles(lidar)[self._ray_idx]
        self._pose = self.DeclareVectorInputPort("pose", 3)
        self._objects = self.DeclareAbstractInputPort("objects", AbstractValue.Make(ObjectSet.empty()))
        self._scan = self.DeclareVectorInputPort("scan", lidar.beams)
        self._graph = self.DeclareAbstractInputPort("graph", AbstractValue.Make(_NO_GRAPH))
        self._max_edges = int(max_edges)
        self._edges_drawn = 0  # edge bars created so far
        self._edges_visible = 0  # of them visible in the last frame
        self.DeclarePeriodicPublishEvent(self._period, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)
        self._dynamic: dict[int, bool] = {}  # drawn obstacle id -> visible now
        self._crumbs = 0  # dropped in this episode
        self._crumb_objects = 0  # spheres created so far (reused by a later episode)
        self._last_crumb: np.ndarray | None = None
        self._last_time = -np.inf
        if self._scene:
            self._draw_scene()
            self._set_view()
        else:
            self._meshcat.Delete(self._root)
        self._draw_goal()
        self._draw_robot()

    @property
    def meshcat(self) -> Meshcat:
        """The Meshcat this visualizer draws in."""
        return self._meshcat

    @property
    def publish_period(self) -> float:
        """Seconds between drawn (and recorded) frames."""
        return self._period

    @property
    def num_crumbs(self) -> int:
        """Breadcrumbs dropped so far in this episode."""
        return self._crumbs

    # --- static scene ------------------------------------------------------------------

    def _draw_scene(self) -> None:
        mc, lay = self._meshcat, self._layout
        mc.Delete(self._root)
        w, h = lay.size
        mc.SetObject(f"{self._root}/floor", Box(w, h, 0.02), COLORS["floor"])
        mc.SetTransform(f"{self._root}/floor", RigidTransform([w / 2, h / 2, -0.011]))
        t = 0.15  # walls sit just outside the room so they do not hide its border region
        walls = [
            (w / 2, -t / 2, w + 2 * t, t),
            (w / 2, h + t / 2, w + 2 * t, t),
            (-t / 2, h / 2, t, h),
            (w + t / 2, h / 2, t, h),
        ]
        for i, (cx, cy, sx, sy) in enumerate(walls):
            self._box(f"{self._root}/walls/wall_{i}", cx, cy, sx, sy, _WALL_H, COLORS["wall"])
        kinds = self._kinds(lay.box_kinds, len(lay.boxes))
        for i, (b, kind) in enumerate(zip(lay.boxes, kinds, strict=True)):
            color = COLORS["fixed"] if kind == "fixed" else COLORS["static"]
            self._box(f"{self._root}/static/box_{i}", (b[0] + b[2]) / 2, (b[1] + b[3]) / 2,
                      b[2] - b[0], b[3] - b[1], _STATIC_H, color)
        kinds = self._kinds(lay.circle_kinds, len(lay.circles))
        for i, (c, kind) in enumerate(zip(lay.circles, kinds, strict=True)):
            color = COLORS["fixed"] if kind == "fixed" else COLORS["static"]
            path = f"{self._root}/static/circle_{i}"
            mc.SetObject(path, Cylinder(c[2], _STATIC_H), color)
            mc.SetTransform(path, RigidTransform([c[0], c[1], _STATIC_H / 2]))
        for i, route in enumerate(lay.routes):
            pts = np.vstack([route, route[:1]])
            verts = np.vstack([pts.T, np.full(len(pts), 0.01)])
            mc.SetLine(f"{self._root}/routes/route_{i}", verts, 2.0, COLORS["route"])

    def _draw_goal(self) -> None:
        mc, lay = self._meshcat, self._layout
        goal = f"{self._root}/goal"
        c = self._color
        color = COLORS["goal"] if self._scene else Rgba(c.r(), c.g(), c.b(), 0.5)
        mc.SetObject(goal, Cylinder(lay.scenario.task.goal_tolerance, 0.03), color)
        mc.SetTransform(goal, RigidTransform([lay.goal[0], lay.goal[1], 0.015]))

    @staticmethod
    def _kinds(kinds: tuple[str, ...], n: int) -> tuple[str, ...]:
        # Layouts built by hand may leave the kind names out.
        return kinds if len(kinds) == n else ("static",) * n

    def _box(self, path: str, cx: float, cy: float, sx: float, sy: float, sz: float, color: Rgba) -> None:
        self._meshcat.SetObject(path, Box(sx, sy, sz), color)
        self._meshcat.SetTransform(path, RigidTransform([cx, cy, sz / 2]))

    def _draw_robot(self) -> None:
        mc, r = self._meshcat, self._radius
        robot = f"{self._root}/robot"
        mc.SetObject(f"{robot}/body", Cylinder(r, _EGO_H), self._color)
        mc.SetTransform(f"{robot}/body", RigidTransform([0, 0, _EGO_H / 2]))
        mc.SetObject(f"{robot}/heading", Box(r, 0.3 * r, 0.02), COLORS["heading"])
        mc.SetTransform(f"{robot}/heading", RigidTransform([r / 2, 0, _EGO_H + 0.01]))
        # Each ray is a fixed rotation (its beam angle) holding a unit-length bar that
        # starts at the robot; only the scale along the beam is animated, which keeps the
        # replay small (one 3-vector per ray and frame).
        for k, a in enumerate(self._ray_angles):
            ray = f"{robot}/rays/ray_{k}"
            mc.SetTransform(ray, RigidTransform(RotationMatrix.MakeZRotation(a), [0, 0, _RAY_Z]))
            mc.SetObject(f"{ray}/length/bar", Box(1.0, self._mark, 0.005), COLORS["ray"])
            mc.SetTransform(f"{ray}/length/bar", RigidTransform([0.5, 0, 0]))
        start = self._layout.start
        mc.SetTransform(robot, self._pose_transform(start))

    def _set_view(self) -> None:
        mc = self._meshcat
        w, h = self._layout.size
        m = 0.8
        height = max(h + 2 * m, (w + 2 * m) / _ASPECT)
        width = height * _ASPECT
        # Not Set2dRenderMode: its orbit controls keep looking at the world origin, which
        # tilts the view of a room that is not centred there. SetCameraPose also stores
        # the target, so the replay opens looking straight down at the room's centre.
        mc.SetCamera(Meshcat.OrthographicCamera(left=-width / 2, right=width / 2, top=height / 2,
                                                bottom=-height / 2, near=-1000.0, far=1000.0))
        # A hair of offset in y keeps the view direction off the (degenerate) up vector,
        # so world +y is screen-up.
        mc.SetCameraPose([w / 2, h / 2 - 1e-3, 50.0], [w / 2, h / 2, 0.0])
        for path in ("/Grid", "/Axes", "/Background"):
            mc.SetProperty(path, "visible", False)
        # The default point lights sit near the origin and leave most of a large room dark;
        # even ambient light plus one light from above keeps the colours readable.
        for path in ("/Lights/PointLightNegativeX", "/Lights/PointLightPositiveX"):
            mc.SetProperty(path, "visible", False)
        mc.SetProperty("/Lights/AmbientLight/<object>", "intensity", 2.0)
        mc.SetProperty("/Lights/FillLight/<object>", "intensity", 1.2)
        mc.SetProperty("/Lights/FillLight/<object>", "position", [0.3 * w, -0.2 * h, 10.0])

    # --- periodic update ---------------------------------------------------------------

    @staticmethod
    def _pose_transform(pose: np.ndarray) -> RigidTransform:
        x, y, theta = (float(v) for v in pose[:3])
        return RigidTransform(RotationMatrix.MakeZRotation(theta), [x, y, 0.0])

    def _reset_episode(self, t: float) -> None:
        mc = self._meshcat
        for oid in self._dynamic:
            mc.SetProperty(f"{self._root}/dynamic/obj_{oid}", "visible", False, t)
        for k in range(self._crumbs):
            mc.SetProperty(f"{self._root}/trail/crumb_{k}", "visible", False, t)
        for k in range(self._edges_visible):
            mc.SetProperty(f"{self._root}/graph/edge_{k}", "visible", False, t)
        self._edges_visible = 0
        self._dynamic = {oid: False for oid in self._dynamic}
        self._crumbs = 0
        self._last_crumb = None

    def _publish(self, context: Context) -> EventStatus:
        t = context.get_time()
        if t < self._last_time:
            self._reset_episode(t)
        self._last_time = t
        pose = np.asarray(self._pose.Eval(context), dtype=float)
        mc = self._meshcat
        mc.SetTransform(f"{self._root}/robot", self._pose_transform(pose), t)
        scan = np.asarray(self._scan.Eval(context))[self._ray_idx]
        for k, r in enumerate(scan):
            r = float(r) if np.isfinite(r) else 1e-3  # an invalid beam (a fault) draws no ray
            mc.SetProperty(f"{self._root}/robot/rays/ray_{k}/length", "scale", [max(r, 1e-3), 1.0, 1.0], t)
        if self._scene:
            self._update_dynamic(self._objects.Eval(context), t)
        self._update_trail(pose, t)
        if self._graph.HasValue(context):
            self._update_graph(self._graph.Eval(context), t)
        return EventStatus.Succeeded()

    def _update_dynamic(self, objects: ObjectSet, t: float) -> None:
        mc = self._meshcat
        rows = np.flatnonzero(objects.types == DYNAMIC)
        seen = set()
        for i in rows:
            oid = int(objects.ids[i])
            seen.add(oid)
            path = f"{self._root}/dynamic/obj_{oid}"
            kind = KIND_NAMES[int(objects.kinds[i])]
            height = _DYNAMIC_H.get(kind, 0.8)
            if oid not in self._dynamic:
                mc.SetObject(path, Cylinder(float(objects.half_extents[i, 0]), height),
                             COLORS.get(kind, COLORS["dynamic"]))
                if t > 0:
                    # The replay starts at 0: hide what appeared later until it appears.
                    mc.SetProperty(path, "visible", False, 0.0)
            if not self._dynamic.get(oid, False):
                mc.SetProperty(path, "visible", True, t)
                self._dynamic[oid] = True
            x, y = objects.positions[i]
            mc.SetTransform(path, RigidTransform([float(x), float(y), height / 2]), t)
        for oid, visible in self._dynamic.items():
            if visible and oid not in seen:
                mc.SetProperty(f"{self._root}/dynamic/obj_{oid}", "visible", False, t)
                self._dynamic[oid] = False

    def _update_trail(self, pose: np.ndarray, t: float) -> None:
        p = pose[:2]
        if self._last_crumb is not None and np.linalg.norm(p - self._last_crumb) < self._trail_spacing:
            return
        if self._crumbs >= self._max_crumbs:
            return
        mc = self._meshcat
        path = f"{self._root}/trail/crumb_{self._crumbs}"
        if self._crumbs >= self._crumb_objects:
            trail = COLORS["trail"] if self._color is COLORS["ego"] else self._color
            mc.SetObject(path, Sphere(2.5 * self._mark), trail)
            self._crumb_objects += 1
        # A crumb is placed once and never moves: hidden until the robot passes it.
        if t > 0:
            mc.SetProperty(path, "visible", False, 0.0)
        mc.SetTransform(path, RigidTransform([float(p[0]), float(p[1]), _TRAIL_Z]), t)
        mc.SetProperty(path, "visible", True, t)
        self._crumbs += 1
        self._last_crumb = p.copy()

    def _update_graph(self, graph: RelationGraphState, t: float) -> None:
        mc = self._meshcat
        n = len(graph)
        pairs = np.zeros((0, 2), dtype=int)
        if n > 1:
            r = np.where(graph.edges, graph.strength, 0.0)
            iu, ju = np.triu_indices(n, 1)
            # An undirected bar per pair, as strong as the stronger direction.
            strength = np.maximum(r[iu, ju], r[ju, iu])
            keep = np.flatnonzero(strength > 0)
            order = keep[np.argsort(-strength[keep], kind="stable")][: self._max_edges]
            pairs = np.column_stack([iu[order], ju[order]])
            strength = strength[order]
        for k, (i, j) in enumerate(pairs):
            path = f"{self._root}/graph/edge_{k}"
            if k >= self._edges_drawn:
                mc.SetObject(f"{path}/bar", Box(1.0, 1.0, 0.01), COLORS["edge"])
                mc.SetTransform(f"{path}/bar", RigidTransform([0.5, 0, 0]))
                if t > 0:
                    mc.SetProperty(path, "visible", False, 0.0)
                self._edges_drawn += 1
            a, b = graph.positions[i], graph.positions[j]
            d = b - a
            length = max(float(np.hypot(*d)), 1e-3)
            angle = float(np.arctan2(d[1], d[0]))
            mc.SetTransform(path, RigidTransform(RotationMatrix.MakeZRotation(angle),
                                                 [float(a[0]), float(a[1]), _EDGE_Z]), t)
            width = self._mark * (1.0 + 6.0 * float(strength[k]))
            mc.SetProperty(path, "scale", [length, width, 1.0], t)
            mc.SetProperty(path, "visible", True, t)
        for k in range(len(pairs), self._edges_visible):
            mc.SetProperty(f"{self._root}/graph/edge_{k}", "visible", False, t)
        self._edges_visible = len(pairs)

    # --- after the episode -------------------------------------------------------------

    def finish(self, trajectory: np.ndarray) -> None:
        """Draw the robot's whole path (``(T, >=2)`` rows of ``[x, y, ...]``) as one line.

        Lines cannot be animated, so the path is static in a replay: call this after
        ``StopRecording()``/``PublishRecording()``; the breadcrumbs show the progress.
        """
        traj = np.asarray(trajectory, dtype=float)
        if traj.ndim != 2 or len(traj) < 2:
            return
        verts = np.vstack([traj[:, 0], traj[:, 1], np.full(len(traj), _PATH_Z)])
        color = COLORS["path"] if self._color is COLORS["ego"] else self._color
        self._meshcat.SetLine(f"{self._root}/path", verts, 3.0, color)


_NO_GRAPH = empty_graph()
