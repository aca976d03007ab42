"""The scan entry's encoding (``policy.observation.scan_encoding``, ``--scan-near-scale``):
the same numbers in training and in the diagram, recorded with the policy, refused where a
warm start observed another."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_policy import StubNavEnv  # noqa: E402

from orr_drake.config import load_scenario  # noqa: E402
from orr_drake.errors import OrrError  # noqa: E402
from orr_drake.learning.env import OrrNavEnv  # noqa: E402
from orr_drake.learning.train import observation_contract, train  # noqa: E402
from orr_drake.methods.orr import make_orr  # noqa: E402
from orr_drake.plants.layout import generate_layout  # noqa: E402
from orr_drake.policy.checkpoint import load_policy  # noqa: E402
from orr_drake.policy.observation import scan_encoding  # noqa: E402
from orr_drake.policy.system import PolicySystem, trained_scan_near_scale  # noqa: E402


def test_scan_encoding_values():
    d = np.array([0.0, 0.25, 0.30, 1.0, 10.0, np.inf])
    np.testing.assert_allclose(scan_encoding(d, 10.0), d / 10.0)
    near = scan_encoding(d, 10.0, 1.0)
    np.testing.assert_allclose(near[:5], 1.0 - np.exp(-d[:5]))
    assert near[0] == 0.0 and near[-1] == 1.0  # 0 at the sensor, 1 far off, as the linear one
    assert np.all(np.diff(near) > 0)
    # 5 cm at the footprint's edge (radius 0.25 m) spans ~7.6x more of the input than linear.
    assert (near[2] - near[1]) / ((d[2] - d[1]) / 10.0) == pytest.approx(10 * np.exp(-0.275), rel=0.01)


def test_the_option_is_in_the_config_only_when_set():
    assert observation_contract({}) == {} and observation_contract({"scan_near_scale": 0.0}) == {}
    assert observation_contract({"scan_near_scale": 0.5}) == {"scan_near_scale": 0.5}
    assert trained_scan_near_scale({}) == 0.0
    with pytest.raises(ValueError, match="scan_near_scale"):
        OrrNavEnv("indoor_dynamic", scan_near_scale=-1.0)


def test_env_observes_the_encoded_scan():
    linear = OrrNavEnv("indoor_dynamic", seed=3)
    near = OrrNavEnv("indoor_dynamic", seed=3, scan_near_scale=1.0)
    a, b = linear.reset(seed=3)[0]["scan"], near.reset(seed=3)[0]["scan"]
    # The same ranges (the same episode), encoded two ways.
    ranges = a.astype(float) * 10.0
    np.testing.assert_allclose(b, np.clip(1.0 - np.exp(-ranges), 0, 1), atol=2e-6)
    assert not np.allclose(a, b)


def test_a_policy_keeps_its_encoding_into_the_diagram(tmp_path):
    res = train(StubNavEnv, "orr", steps=64, seed=0, out_dir=tmp_path / "near", n_envs=1, n_steps=64,
                batch_size=32, n_epochs=1, progress=False, env_kwargs={"scan_near_scale": 0.5})
    _, config = load_policy(res.policy_path)
    assert config["observation"] == {"scan_near_scale": 0.5}
    assert PolicySystem(res.policy_path).scan_near_scale == 0.5
    layout = generate_layout(load_scenario("indoor_dynamic"), 0)
    obs = make_orr(layout, res.policy_path).GetSubsystemByName("observation")
    ctx = obs.CreateDefaultContext()
    beams = layout.scenario.sensors.lidar.beams
    ranges = np.linspace(0.2, 12.0, beams)
    for port, value in (("pose_estimate", np.zeros(3)), ("velocity_estimate", np.zeros(2)), ("scan", ranges),
                        ("global_path", np.array([[0.0, 0.0], [3.0, 0.0]]))):
        obs.GetInputPort(port).FixValue(ctx, value)
    for port in ("graph", "tracks"):
        obs.GetInputPort(port).FixValue(ctx, obs.GetInputPort(port).Allocate().get_value())
    got = obs.GetOutputPort("scan_obs").Eval(ctx)
    idx = (np.arange(len(got)) * beams) // len(got)
    np.testing.assert_allclose(got, 1.0 - np.exp(-ranges[idx] / 0.5), rtol=1e-6)


def test_a_warm_start_of_another_encoding_is_refused(tmp_path):
    res = train(StubNavEnv, "orr", steps=64, seed=0, out_dir=tmp_path / "linear", n_envs=1, n_steps=64,
                batch_size=32, n_epochs=1, progress=False)
    with pytest.raises(OrrError, match="config.observation") as err:
        train(StubNavEnv, "orr", steps=64, seed=0, out_dir=tmp_path / "near", n_envs=1, n_steps=64,
              batch_size=32, n_epochs=1, progress=False, env_kwargs={"scan_near_scale": 1.0},
              init_policy=res.policy_path)
    assert "\n" not in str(err.value)
