"""Meshcat visualizer and HTML replay: what is drawn, and that a replay is self-contained."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import Meshcat, MeshcatParams

from orr_drake.config import load_scenario
from orr_drake.diagram import build_navigation_diagram
from orr_drake.objects import CIRCLE, DYNAMIC, KIND_NAMES, ObjectSet, kind_code
from orr_drake.plants.layout import generate_layout
from orr_drake.runner import simulate, write_html_replay
from orr_drake.systems.visualizer import ROOT, NavigationVisualizer

# A remote resource in any tag: <script src="https://...">, <link href="//...">, <img src=...>.
REMOTE_TAG = re.compile(r"<(script|link|img|iframe)\b[^>]*\b(src|href)\s*=\s*[\"']?\s*(https?:)?//", re.I)


@pytest.fixture(scope="module")
def meshcat() -> Meshcat:
    # Never the default params: they bind every interface.
    return Meshcat(MeshcatParams(host="localhost"))


@pytest.fixture(scope="module")
def short_scenario():
    return load_scenario("indoor_dynamic", overrides={"task.time_limit_s": 2.0})


def _embedded_commands(html: str) -> list[bytes]:
    """The msgpack commands StaticHtml inlines as base64 data URLs."""
    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [base64.b64decode(b) for b in blobs]


def test_replay_is_self_contained_and_animated(tmp_path: Path, short_scenario) -> None:
    out = tmp_path / "sub" / "replay.html"
    result = write_html_replay(short_scenario, "goal_seeker", 0, out)
    assert result.steps > 0
    html = out.read_text(encoding="utf-8")
    assert REMOTE_TAG.search(html) is None
    assert not re.search(r"<script[^>]*src=", html, re.I)  # every script is inline
    commands = _embedded_commands(html)
    assert any(b"set_animation" in c for c in commands)
    assert any(b"OrthographicCamera" in c for c in commands)
    assert [p.name for p in out.parent.iterdir()] == ["replay.html"]  # no temp file left
    assert out.stat().st_size < 6_000_000


def test_visualizer_draws_scene_agents_and_path(meshcat: Meshcat, short_scenario) -> None:
    nav = build_navigation_diagram(short_scenario, "goal_seeker", seed=0, meshcat=meshcat)
    lay = nav.layout
    vis = nav.system("visualizer")
    assert isinstance(vis, NavigationVisualizer)
    for path in ("floor", "walls/wall_0", "walls/wall_3", "goal", "robot/body", "robot/heading",
                 "robot/rays/ray_0", "robot/rays/ray_59"):
        assert meshcat.HasPath(f"{ROOT}/{path}"), path
    assert not meshcat.HasPath(f"{ROOT}/robot/rays/ray_60")  # 60 of 360 beams
    for i in range(len(lay.boxes)):
        assert meshcat.HasPath(f"{ROOT}/static/box_{i}")
    for i in range(len(lay.circles)):
        assert meshcat.HasPath(f"{ROOT}/static/circle_{i}")
    result = simulate(nav)
    # The world's ObjectSet lists every agent from the first tick: each one is drawn.
    world = nav.system("world")
    objects = world.GetOutputPort("objects").Eval(world.CreateDefaultContext())
    ids = objects.ids[objects.types == DYNAMIC]
    assert len(ids) == len(lay.agent_positions) > 0
    for oid in ids:
        assert meshcat.HasPath(f"{ROOT}/dynamic/obj_{oid}")
    if result.path_length > 0.3:
        assert vis.num_crumbs >= 1 and meshcat.HasPath(f"{ROOT}/trail/crumb_0")
    vis.finish(result.trajectory)
    assert meshcat.HasPath(f"{ROOT}/path")


def test_forced_publish_draws_dynamic_kinds(meshcat: Meshcat) -> None:
    cfg = load_scenario("campus")
    lay = generate_layout(cfg, 1)
    vis = NavigationVisualizer(meshcat, lay, num_rays=12)
    assert meshcat.HasPath(f"{ROOT}/routes/route_0")
    assert not meshcat.HasPath(f"{ROOT}/robot/rays/ray_12")
    kinds = ["pedestrian", "robot", "vehicle"]
    objects = ObjectSet(
        ids=np.array([7, 8, 9]), types=np.full(3, DYNAMIC),
        kinds=np.array([kind_code(k) for k in kinds]), shapes=np.full(3, CIRCLE),
        positions=np.array([[2.0, 3.0], [4.0, 5.0], [12.0, 20.0]]), velocities=np.zeros((3, 2)),
        accelerations=np.zeros((3, 2)), half_extents=np.array([[0.25, 0.25], [0.3, 0.3], [0.8, 0.8]]),
    )
    assert [KIND_NAMES[k] for k in objects.kinds] == kinds
    ctx = vis.CreateDefaultContext()
    vis.GetInputPort("pose").FixValue(ctx, np.array([3.0, 4.0, 0.5]))
    vis.GetInputPort("objects").FixValue(ctx, objects)
    vis.GetInputPort("scan").FixValue(ctx, np.full(cfg.sensors.lidar.beams, 5.0))
    vis.ForcedPublish(ctx)
    for oid in (7, 8, 9):
        assert meshcat.HasPath(f"{ROOT}/dynamic/obj_{oid}")
    assert vis.num_crumbs == 1
    # Drawing again in place drops no new breadcrumb; a move of more than the spacing does.
    vis.ForcedPublish(ctx)
    assert vis.num_crumbs == 1
    ctx.SetTime(0.5)
    vis.GetInputPort("pose").FixValue(ctx, np.array([3.5, 4.0, 0.5]))
    vis.ForcedPublish(ctx)
    assert vis.num_crumbs == 2
    # A publish back in time is a new episode: the trail starts over.
    ctx.SetTime(0.0)
    vis.ForcedPublish(ctx)
    assert vis.num_crumbs == 1


def test_relation_graph_edges_are_drawn():
    from pydrake.geometry import Meshcat, MeshcatParams

    from orr_drake.config import load_scenario
    from orr_drake.diagram import build_navigation_diagram
    from orr_drake.runner import simulate

    meshcat = Meshcat(MeshcatParams(host="localhost"))
    cfg = load_scenario("indoor_dynamic", {"task.time_limit_s": 2.0})
    nav = build_navigation_diagram(cfg, seed=1, meshcat=meshcat)
    simulate(nav)
    assert meshcat.HasPath("/navigation/graph/edge_0")
