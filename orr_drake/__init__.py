"""orr_drake: adaptive robot navigation with object-relationship reasoning and
reinforcement learning, built as a Drake systems diagram.

The main entry points::

    from orr_drake import load_scenario, build_navigation_diagram, simulate
    nav = build_navigation_diagram(load_scenario("indoor_dynamic"), method="goal_seeker", seed=0)
    result = simulate(nav)
"""

from orr_drake.config import ScenarioConfig, builtin_scenario_names, load_scenario
from orr_drake.diagram import (
    NavigationDiagram,
    add_world_and_sensors,
    build_navigation_diagram,
    method_names,
    register_method,
)
from orr_drake.errors import LayoutError, OrrError, ScenarioError
from orr_drake.plants.layout import Layout, generate_layout
from orr_drake.runner import EpisodeResult, run_episode, simulate

__version__ = "0.1.0"

__all__ = [
    "EpisodeResult", "Layout", "LayoutError", "NavigationDiagram", "OrrError", "ScenarioConfig",
    "ScenarioError", "add_world_and_sensors", "build_navigation_diagram", "builtin_scenario_names",
    "generate_layout", "load_scenario", "method_names", "register_method", "run_episode", "simulate",
]
