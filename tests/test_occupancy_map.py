"""ROS map_server maps as the static world: reading, thresholds, boxes, errors, scenarios."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from orr_drake.config import load_scenario
from orr_drake.errors import LayoutError, ScenarioError
from orr_drake.occupancy_map import cells_to_boxes, load_occupancy_map
from orr_drake.plants.layout import generate_layout


def write_map(d: Path, pixels: np.ndarray, name: str = "m", suffix: str = "pgm", **meta) -> Path:
    Image.fromarray(pixels.astype(np.uint8)).save(d / f"{name}.{suffix}")
    fields = {"image": f"{name}.{suffix}", "resolution": 0.1, "origin": [0.0, 0.0, 0.0], "negate": 0,
              "occupied_thresh": 0.65, "free_thresh": 0.196, **meta}
    text = "".join(f"{k}: {v}\n" for k, v in fields.items() if v is not None)
    (d / f"{name}.yaml").write_text(text)
    return d / f"{name}.yaml"


def rasterize(boxes: np.ndarray, shape: tuple[int, int], res: float) -> np.ndarray:
    out = np.zeros(shape, dtype=int)
    for x0, y0, x1, y1 in np.rint(boxes / res).astype(int):
        out[y0:y1, x0:x1] += 1
    return out


@pytest.mark.parametrize("seed", range(5))
def test_boxes_cover_exactly_the_occupied_cells(seed):
    occ = np.random.default_rng(seed).random((23, 31)) < 0.3
    cover = rasterize(cells_to_boxes(occ, 0.1), occ.shape, 0.1)
    assert np.array_equal(cover, occ.astype(int))  # every cell once, no overlap


def test_merged_boxes_are_few_for_walls():
    occ = np.zeros((50, 80), bool)
    occ[:3] = occ[-3:] = True
    occ[:, :3] = occ[:, -3:] = True
    assert len(cells_to_boxes(occ, 0.05)) <= 4


def test_thresholds_negate_and_unknown(tmp_path):
    # Top image row is the map's top: y = 0 is the image's last row.
    px = np.array([[0, 254, 180], [254, 254, 254]])
    m = load_occupancy_map(write_map(tmp_path, px))
    assert m.size == pytest.approx((0.3, 0.2))
    assert m.occupied.tolist() == [[False, False, False], [True, False, True]]  # 180: unknown → occupied
    neg = load_occupancy_map(write_map(tmp_path, px, name="n", negate=1))
    assert neg.occupied.tolist() == [[True, True, True], [False, True, True]]


def test_png_colour_maps_read_as_grey(tmp_path):
    px = np.zeros((4, 4, 3), np.uint8) + 254
    px[0, 0] = 0
    Image.fromarray(px).save(tmp_path / "c.png")
    (tmp_path / "c.yaml").write_text("image: c.png\nresolution: 0.5\norigin: [1.0, 2.0, 0]\n"
                                     "occupied_thresh: 0.65\nfree_thresh: 0.196\nnegate: 0\n")
    m = load_occupancy_map(tmp_path / "c.yaml")
    assert m.origin == (1.0, 2.0) and m.occupied.sum() == 1 and m.occupied[3, 0]


@pytest.mark.parametrize("meta, field", [
    ({"image": None}, "image"),
    ({"image": "missing.pgm"}, "image"),
    ({"resolution": 0}, "resolution"),
    ({"resolution": "fine"}, "resolution"),
    ({"origin": [0, 0, 0.5]}, "origin"),
    ({"origin": "here"}, "origin"),
    ({"free_thresh": 0.7}, "free_thresh"),
    ({"occupied_thresh": 1.5}, "free_thresh"),
    ({"negate": 2}, "negate"),
    ({"mode": "fancy"}, "mode"),
])
def test_bad_maps_are_one_line_errors_naming_the_field(tmp_path, meta, field):
    path = write_map(tmp_path, np.full((5, 5), 254), **meta)
    with pytest.raises(ScenarioError, match=f"field '{field}'") as e:
        load_occupancy_map(path)
    assert "\n" not in str(e.value) and str(path) in str(e.value)


def test_unreadable_image_and_all_occupied(tmp_path):
    (tmp_path / "bad.pgm").write_bytes(b"not an image")
    (tmp_path / "bad.yaml").write_text("image: bad.pgm\nresolution: 0.1\n")
    with pytest.raises(ScenarioError, match="cannot read 'bad.pgm'"):
        load_occupancy_map(tmp_path / "bad.yaml")
    with pytest.raises(ScenarioError, match="no free cell"):
        load_occupancy_map(write_map(tmp_path, np.zeros((4, 4))))
    with pytest.raises(ScenarioError, match="no such map file"):
        load_occupancy_map(tmp_path / "none.yaml")


def _scenario(tmp_path: Path, map_line: str, start=(1.0, 1.0), goal=(5.0, 1.0)) -> Path:
    p = tmp_path / "scene.yaml"
    p.write_text(f"name: mapped\nstatic: {{map: {map_line}}}\n"
                 f"task: {{start: [{start[0]}, {start[1]}], goal: [{goal[0]}, {goal[1]}], "
                 f"min_distance: 1.0}}\n")
    return p


def test_a_scenario_takes_the_map_as_room_and_fixed_structure(tmp_path):
    px = np.full((30, 60), 254)  # 6 m x 3 m at 0.1 m
    px[:, 29:31] = 0  # a wall across the middle ...
    px[5:15, 29:31] = 254  # ... with a 1 m door (image rows 5-15 from the top: y 1.5-2.5 m)
    write_map(tmp_path, px)
    cfg = load_scenario(_scenario(tmp_path, "m.yaml"))
    assert cfg.world.size == pytest.approx((6.0, 3.0))
    lay = generate_layout(cfg, 0)
    assert lay.static_clearance(np.array([[3.0, 0.5]]))[0] == pytest.approx(0.0, abs=1e-12)  # in the wall
    assert lay.static_clearance(np.array([[3.0, 2.0]]))[0] > 0.4  # in the door
    blocked = px.copy()
    blocked[5:15, 29:31] = 0
    write_map(tmp_path, blocked, name="shut")
    with pytest.raises(LayoutError, match="field 'static.map'.*fixed structure blocks every route"):
        generate_layout(load_scenario(_scenario(tmp_path, "shut.yaml")), 0)


def test_a_missing_map_names_static_map(tmp_path):
    with pytest.raises(ScenarioError, match="field 'static.map': no map file"):
        load_scenario(_scenario(tmp_path, "nowhere.yaml"))


def test_the_shipped_example_map_scenario_loads():
    cfg = load_scenario("two_rooms_map")
    assert cfg.world.size == pytest.approx((12.4, 8.4)) and len(cfg.static.fixed_boxes) >= 8
