"""The ``orca`` reference method: ORCA velocity → unicycle reference, with FixValue'd inputs."""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue

from orr_drake.config import load_scenario
from orr_drake.controllers.orca import OrcaController, orca_to_unicycle
from orr_drake.objects import DYNAMIC, Tracks
from orr_drake.plants.layout import generate_layout

EMPTY = {"static.density": [0.0, 0.0], "pedestrians.count": [0, 0], "robots.count": [0, 0]}


def test_orca_to_unicycle():
    np.testing.assert_allclose(orca_to_unicycle(np.array([0.8, 0.0]), 0.0, 1.0, 1.5), [0.8, 0.0])
    v, w = orca_to_unicycle(np.array([0.0, 1.0]), 0.0, 1.0, 1.5)  # 90° left: turn in place
    assert abs(v) < 1e-12 and w == 1.5
    v, w = orca_to_unicycle(np.array([math.cos(0.2), math.sin(0.2)]), 0.0, 0.5, 1.5)
    assert v == 0.5 and math.isclose(w, 2.5 * 0.2)
    np.testing.assert_array_equal(orca_to_unicycle(np.zeros(2), 1.0, 1.0, 1.5), [0.0, 0.0])
    assert orca_to_unicycle(np.array([-1.0, 0.0]), 0.0, 1.0, 1.5)[0] == 0.0  # never backwards


def _tracks(pos, vel) -> Tracks:
    n = len(pos)
    return Tracks(ids=np.arange(n), types=np.full(n, DYNAMIC), kinds=np.zeros(n, dtype=int),
                  positions=np.asarray(pos, float), velocities=np.asarray(vel, float),
                  accelerations=np.zeros((n, 2)), sizes=np.full((n, 2), 0.3), covariances=np.zeros((n, 6, 6)),
                  confidences=np.ones(n), truth_ids=np.arange(n))


def _command(tracks: Tracks) -> np.ndarray:
    layout = generate_layout(load_scenario("indoor_dynamic", EMPTY), 0)
    ctl = OrcaController(layout)
    ctx = ctl.CreateDefaultContext()
    pose = np.array([3.0, 5.0, 0.0])
    ctl.GetInputPort("pose_estimate").FixValue(ctx, pose)
    ctl.GetInputPort("velocity_estimate").FixValue(ctx, np.array([0.8, 0.0]))
    ctl.GetInputPort("tracks").FixValue(ctx, AbstractValue.Make(tracks))
    path = np.array([[3.0, 5.0], [8.0, 5.0]])
    ctl.GetInputPort("global_path").FixValue(ctx, AbstractValue.Make(path))
    return np.array(ctl.GetOutputPort("velocity_reference").Eval(ctx))


def test_orca_controller_follows_the_path_and_avoids_a_head_on_agent():
    free = _command(Tracks.empty())
    assert free[0] > 0.9 and abs(free[1]) < 1e-6  # straight along the path at full speed
    head_on = _command(_tracks([[4.2, 5.0]], [[-0.8, 0.0]]))
    assert head_on[0] < free[0] - 0.1 or abs(head_on[1]) > 0.1  # slows or swerves
    again = _command(_tracks([[4.2, 5.0]], [[-0.8, 0.0]]))
    np.testing.assert_array_equal(head_on, again)  # a function of the inputs alone
