"""Run one episode of a built-in scenario from Python and print its metrics.

    python examples/run_episode.py [SCENARIO] [SEED]
"""

from __future__ import annotations

import sys

from orr_drake import build_navigation_diagram, load_scenario, simulate

scenario = load_scenario(sys.argv[1] if len(sys.argv) > 1 else "indoor_dynamic",
                         overrides={"sensors.lidar.sigma": 0.05})
seed = int(sys.argv[2]) if len(sys.argv) > 2 else 0
nav = build_navigation_diagram(scenario, method="goal_seeker", seed=seed)
print(f"layout: {nav.layout.num_static} static obstacles, {len(nav.layout.agent_kinds)} agents, "
      f"{len(nav.layout.vehicle_s0)} vehicles, friction {nav.layout.friction:.2f}")
result = simulate(nav)
print(result.to_json_dict())
