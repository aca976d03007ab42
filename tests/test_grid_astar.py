"""The compiled grid A* (``_kernels.grid_astar_nb``) against its pure-Python reference."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from numba import njit

from orr_drake.config import load_scenario
from orr_drake.controllers import global_planner as gp
from orr_drake.plants.layout import generate_layout

SCENARIOS = ("indoor_dynamic", "outdoor_semistructured", "corridor", "office", "campus", "cooperative")


@pytest.fixture(scope="module")
def layouts():
    return {(n, s): generate_layout(load_scenario(n), s) for n in SCENARIOS for s in (0, 1)}


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    return (a is None and b is None) or (a is not None and b is not None and np.array_equal(a, b))


@njit(cache=False)
def _compiled_hypot(n):  # pragma: no cover
    out = np.empty((2 * n + 1, 2 * n + 1))
    for a in range(-n, n + 1):
        for b in range(-n, n + 1):
            out[a + n, b + n] = math.hypot(a, b)
    return out


def test_compiled_hypot_is_numpy_hypot_on_cell_offsets():
    # The kernel's heuristic: numba's math.hypot on int64 must round as np.hypot does.
    n = 600
    k = np.arange(-n, n + 1)
    ref = np.hypot(k[:, None], k[None, :])
    assert np.array_equal(_compiled_hypot(n).view(np.int64), ref.view(np.int64))


def test_kernel_matches_reference_on_scenario_layouts(layouts):
    for (name, seed), layout in layouts.items():
        r = layout.scenario.robot.radius
        start, goal = layout.start[:2], layout.goal
        # As plan_global_path calls it (largest and smallest margin), and as metrics.py does.
        calls = [dict(radius=r + m, clearance_band=0.4, clearance_cost=3.0,
                      shortcut_radius=r + max(m, 0.12)) for m in (0.3, 0.0)]
        calls.append(dict(radius=r))
        for kw in calls:
            occ, penalty, s, g = gp._astar_grids(layout, start, goal, kw["radius"], 0.1,
                                                 kw.get("clearance_band", 0.0),
                                                 kw.get("clearance_cost", 0.0))
            ref_cells = gp._grid_astar_cells_py(occ, penalty, s, g)
            assert _same(gp._grid_astar_cells(occ, penalty, s, g), ref_cells), (name, seed, kw)
            # grid_astar_path with the Python search in place of the kernel:
            ref_path = None if ref_cells is None else gp._cells_to_path(
                layout, ref_cells, start, goal, 0.1, kw.get("shortcut_radius", kw["radius"]))
            path = gp.grid_astar_path(layout, start, goal, **kw)
            assert _same(path, ref_path), (name, seed, kw)
            if kw["radius"] == r:
                assert path is not None, (name, seed)  # generate_layout guarantees a route


def test_kernel_matches_reference_on_random_grids():
    # Small grids, many ties: coarse penalties make equal f and d values common, so the
    # (f, d, i, j) heap order decides the route.
    rng = np.random.default_rng(0)
    for trial in range(60):
        nx, ny = rng.integers(1, 30, size=2)
        occ = rng.random((nx, ny)) < rng.uniform(0.0, 0.45)
        penalty = None if trial % 3 == 0 else rng.integers(1, 4, size=(nx, ny)) * rng.choice([0.5, 1.0])
        s = (int(rng.integers(nx)), int(rng.integers(ny)))
        g = s if trial % 10 == 0 else (int(rng.integers(nx)), int(rng.integers(ny)))
        occ[s] = occ[g] = False
        ref = gp._grid_astar_cells_py(occ, penalty, s, g)
        assert _same(gp._grid_astar_cells(occ, penalty, s, g), ref), trial
        if ref is not None:
            assert tuple(ref[0]) == s and tuple(ref[-1]) == g


def test_walled_in_start_is_unreachable(layouts):
    layout = layouts[("indoor_dynamic", 0)]
    x, y = layout.start[:2]
    ring = np.array([[x - 1.0, y - 1.0, x + 1.0, y - 0.9], [x - 1.0, y + 0.9, x + 1.0, y + 1.0],
                     [x - 1.0, y - 1.0, x - 0.9, y + 1.0], [x + 0.9, y - 1.0, x + 1.0, y + 1.0]])
    walled = dataclasses.replace(layout, boxes=np.vstack([layout.boxes.reshape(-1, 4), ring]))
    r = layout.scenario.robot.radius
    assert gp.grid_astar_path(walled, layout.start[:2], layout.goal, r) is None
    assert gp.grid_astar_path(walled, layout.start[:2], layout.goal, r, clearance_band=0.4,
                              clearance_cost=3.0) is None
    occ, penalty, s, g = gp._astar_grids(walled, layout.start[:2], layout.goal, r, 0.1, 0.4, 3.0)
    assert gp._grid_astar_cells_py(occ, penalty, s, g) is None
    assert gp._grid_astar_cells(occ, penalty, s, g) is None
