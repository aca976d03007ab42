"""Scenario loading: built-ins, user files, overrides and every kind of bad input."""

from __future__ import annotations

import pytest

from orr_drake.config import ScenarioConfig, builtin_scenario_names, load_scenario, scenario_from_dict
from orr_drake.errors import LayoutError, ScenarioError
from orr_drake.plants.layout import generate_layout

BUILTINS = ["indoor_dynamic", "outdoor_semistructured", "corridor", "office", "campus", "cooperative",
            "crowdnav_circle", "two_rooms_map"]


def test_builtin_names_are_the_documented_ones():
    assert sorted(BUILTINS) == builtin_scenario_names()


@pytest.mark.parametrize("name", BUILTINS)
def test_builtins_load_and_make_layouts(name):
    cfg = load_scenario(name)
    assert isinstance(cfg, ScenarioConfig)
    assert cfg.name == name
    assert cfg.control_period_s == 0.05
    layout = generate_layout(cfg, 0)
    assert layout.size == tuple(cfg.world.size)


def test_paper_parameters_of_the_two_main_scenes():
    indoor = load_scenario("indoor_dynamic")
    assert indoor.world.size == (10.0, 15.0)
    assert indoor.pedestrians.count == (3, 8)
    assert indoor.pedestrians.speed == (0.5, 1.2)
    assert indoor.robots.count == (2, 2)
    assert indoor.static.density == (0.3, 0.6)
    assert indoor.world.illumination_lux == (800.0, 800.0)
    outdoor = load_scenario("outdoor_semistructured")
    assert outdoor.world.size == (30.0, 40.0)
    assert outdoor.vehicles.count == (2, 6)
    assert outdoor.vehicles.speed == (1.5, 3.0)
    assert outdoor.world.illumination_lux == (500.0, 1500.0)
    assert load_scenario("corridor").world.friction == (0.35, 0.45)
    assert load_scenario("campus").world.friction == (0.28, 0.32)


def test_counts_follow_the_seed_within_the_configured_ranges():
    cfg = load_scenario("indoor_dynamic")
    counts = set()
    for seed in range(12):
        lay = generate_layout(cfg, seed)
        n_ped = lay.agent_kinds.count("pedestrian")
        assert 3 <= n_ped <= 8
        assert lay.agent_kinds.count("robot") == 2
        counts.add(n_ped)
        speeds = lay.agent_speeds[[k == "pedestrian" for k in lay.agent_kinds]]
        assert speeds.min() >= 0.5 and speeds.max() <= 1.2
        area = 150.0
        assert 0.3 * area * 0.6 <= lay.num_static <= 0.6 * area + 1
    assert len(counts) > 1


def test_user_file_and_overrides(tmp_path):
    f = tmp_path / "mine.yaml"
    f.write_text("name: mine\nworld:\n  size: [6, 6]\npedestrians:\n  count: 2\n")
    cfg = load_scenario(f, {"sensors.lidar.sigma": 0.1, "task.time_limit_s": 12})
    assert cfg.name == "mine"
    assert cfg.world.size == (6.0, 6.0)
    assert cfg.pedestrians.count == (2, 2)
    assert cfg.sensors.lidar.sigma == 0.1
    assert cfg.task.time_limit_s == 12.0
    assert cfg.source == str(f)


def _err(tmp_path, text: str) -> str:
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(f)
    msg = str(info.value)
    assert "\n" not in msg
    assert str(f) in msg
    return msg


def test_unknown_key_names_file_field_and_choices(tmp_path):
    msg = _err(tmp_path, "world:\n  sizee: [1, 2]\n")
    assert "world.sizee" in msg and "unknown key" in msg and "size" in msg


def test_wrong_type(tmp_path):
    msg = _err(tmp_path, "pedestrians:\n  count: many\n")
    assert "pedestrians.count" in msg and "expected" in msg


def test_negative_size(tmp_path):
    msg = _err(tmp_path, "world:\n  size: [10, -3]\n")
    assert "world.size" in msg and "> 0" in msg


def test_reversed_range(tmp_path):
    msg = _err(tmp_path, "pedestrians:\n  speed: [2.0, 1.0]\n")
    assert "pedestrians.speed" in msg and "lo <= hi" in msg


def test_bool_is_not_a_number(tmp_path):
    msg = _err(tmp_path, "control_period_s: true\n")
    assert "control_period_s" in msg


def test_bad_shape_and_missing_routes(tmp_path):
    assert "shape" in _err(
        tmp_path, "static:\n  density: 0.1\n  kinds: [{name: x, shape: blob, size: [0.1, 0.2]}]\n"
    )
    assert "vehicles.routes" in _err(tmp_path, "vehicles:\n  count: 2\n")


def test_invalid_yaml_and_non_mapping(tmp_path):
    assert "invalid YAML" in _err(tmp_path, "world: [1, 2\n")
    assert "mapping" in _err(tmp_path, "- 1\n- 2\n")


def test_unknown_name_lists_builtins():
    with pytest.raises(ScenarioError) as info:
        load_scenario("nosuch")
    assert "indoor_dynamic" in str(info.value)


def test_override_unknown_key_is_an_error():
    with pytest.raises(ScenarioError) as info:
        load_scenario("indoor_dynamic", {"sensors.lidar.sigmaa": 0.1})
    assert "sensors.lidar.sigmaa" in str(info.value)


def test_infeasible_layout_is_one_clear_line():
    cfg = scenario_from_dict(
        {
            "name": "walled",
            "world": {"size": [6, 6]},
            # A wall across the whole room separates start and goal.
            "static": {"fixed_boxes": [{"center": [3, 3], "size": [6, 0.2]}]},
            "task": {"start_regions": [{"center": [3, 1], "size": [4, 1]}],
                     "goal_regions": [{"center": [3, 5], "size": [4, 1]}], "min_distance": 2.0},
        },
        "walled.yaml",
    )
    with pytest.raises(LayoutError) as info:
        generate_layout(cfg, 0)
    msg = str(info.value)
    assert "\n" not in msg and "walled.yaml" in msg and "start-to-goal" in msg
