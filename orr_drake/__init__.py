"""orr_drake: adaptive robot navigation with object-relationship reasoning and
reinforcement learning, built as a Drake systems diagram.

The main entry points::

    from orr_drake import load_scenario, build_navigation_diagram, simulate
    nav = build_navigation_diagram(load_scenario("indoor_dynamic"), method="goal_seeker", seed=0)
    result = simulate(nav)

The names below are loaded on first use (PEP 562), so ``import orr_drake`` itself is cheap
(it registers the gymnasium environment ``OrrNav-v0``) and a command that never builds a
diagram never loads Drake's systems.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_EXPORTS = {
    "ScenarioConfig": "orr_drake.config",
    "builtin_scenario_names": "orr_drake.config",
    "load_scenario": "orr_drake.config",
    "LayoutError": "orr_drake.errors",
    "OrrError": "orr_drake.errors",
    "ScenarioError": "orr_drake.errors",
    "Layout": "orr_drake.plants.layout",
    "generate_layout": "orr_drake.plants.layout",
    "method_names": "orr_drake.methods.registry",
    "register_method": "orr_drake.methods.registry",
    "NavigationDiagram": "orr_drake.diagram",
    "add_world_and_sensors": "orr_drake.diagram",
    "build_navigation_diagram": "orr_drake.diagram",
    "FleetDiagram": "orr_drake.diagram",
    "build_fleet_diagram": "orr_drake.diagram",
    "EpisodeResult": "orr_drake.runner",
    "FleetResult": "orr_drake.runner",
    "run_fleet_episode": "orr_drake.runner",
    "simulate_fleet": "orr_drake.runner",
    "run_episode": "orr_drake.runner",
    "simulate": "orr_drake.runner",
}

# Register the gymnasium environment ``OrrNav-v0`` (an entry-point string: the environment
# module, Drake and the whole diagram load only when the environment is made), so that
# ``gym.make("OrrNav-v0")`` works after ``import orr_drake`` and ``gym.make("orr_drake:OrrNav-v0")``
# works without it. This imports gymnasium itself (~0.2 s), nothing of ours that is heavy.
from orr_drake.learning import ENV_ID as ENV_ID  # noqa: E402  (registers it)

__all__ = ["ENV_ID", *sorted(_EXPORTS)]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        # ``orr_drake.diagram`` and the like, as attributes, as an eager package would give them.
        try:
            return importlib.import_module(f"orr_drake.{name}")
        except ModuleNotFoundError:
            raise AttributeError(f"module 'orr_drake' has no attribute '{name}'") from None
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))
