"""The ``orr`` method: policy + Arbiter + D* Lite fallback + PID, wired from a checkpoint."""

from __future__ import annotations

import pytest

from orr_drake.cli import main
from orr_drake.config import load_scenario
from orr_drake.runner import run_episode


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    """A policy trained for a few dozen steps: enough to exercise the wiring, not to drive."""
    from orr_drake.learning.train import train

    out = tmp_path_factory.mktemp("tiny_orr")
    train("OrrNav-v0", "orr", steps=64, seed=0, out_dir=str(out), n_envs=1,
          env_kwargs={"scenario": "corridor"}, progress=False)
    return out / "policy.pt"


def test_orr_episode_runs_deterministically_and_reports_switches(tiny_policy):
    cfg = load_scenario("corridor", {"task.time_limit_s": 3.0})
    a = run_episode(cfg, method="orr", seed=0, method_kwargs={"policy": str(tiny_policy)})
    b = run_episode(cfg, method="orr", seed=0, method_kwargs={"policy": str(tiny_policy)})
    assert a.trajectory_hash == b.trajectory_hash and a.steps == b.steps > 0
    assert isinstance(a.fallback_switches, int)


def test_missing_or_misplaced_policy_is_one_clear_line(tmp_path, capsys):
    assert main(["run", "corridor", "--method", "orr", "--policy", str(tmp_path / "none.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "none.pt" in err
    assert main(["run", "corridor", "--method", "classical", "--policy", "x.pt"]) == 2
    assert "only the learned methods" in capsys.readouterr().err


def test_run_defaults_to_orr_only_where_a_policy_ships(tmp_path, monkeypatch):
    import orr_drake.paths as paths
    from orr_drake.cli import default_method

    monkeypatch.setattr(paths, "MODELS_DIR", tmp_path)
    assert default_method("corridor") == "classical"
    (tmp_path / "orr_corridor").mkdir()
    (tmp_path / "orr_corridor" / "policy.pt").write_bytes(b"")
    assert default_method("corridor") == "orr"


def test_stall_gate_hands_over_after_a_hold():
    from pydrake.systems.analysis import Simulator

    from orr_drake.controllers.arbiter import StallGate

    gate = StallGate(stuck_after_s=1.0, hold_s=2.0, min_motion=0.25, dt=0.05)
    sim = Simulator(gate)
    ctx = sim.get_mutable_context()
    pose = gate.GetInputPort("pose_estimate")
    out = gate.GetOutputPort("policy_available")
    pose.FixValue(ctx, [0.0, 0.0, 0.0])
    sim.Initialize()
    for k in range(1, 10):  # moving 0.1 m a tick: never stalled
        pose.FixValue(ctx, [0.1 * k, 0.0, 0.0])
        sim.AdvanceTo(0.05 * k)
        assert out.Eval(ctx)[0] == 1.0
    pose.FixValue(ctx, [2.0, 0.0, 0.0])
    sim.AdvanceTo(0.5)  # the update at t = 0.45 anchors the clock at (2, 0)
    t = 0.45
    sim.AdvanceTo(t + 0.9)  # standing still for 0.9 s: still the policy
    assert out.Eval(ctx)[0] == 1.0
    sim.AdvanceTo(t + 1.05)  # stalled for 1 s (update at t + 1): held for 2 s
    assert out.Eval(ctx)[0] == 0.0
    sim.AdvanceTo(t + 2.9)
    assert out.Eval(ctx)[0] == 0.0
    pose.FixValue(ctx, [5.0, 0.0, 0.0])  # the fallback moved it on
    sim.AdvanceTo(t + 3.15)
    assert out.Eval(ctx)[0] == 1.0


def test_shipped_yaml_picks_the_default_policy_and_bad_entries_are_one_line(tmp_path):
    from orr_drake.errors import OrrError
    from orr_drake.paths import shipped_entries, shipped_policy

    # No file: the folder convention.
    assert shipped_policy("orr", "corridor", tmp_path) == tmp_path / "orr_corridor" / "policy.pt"
    (tmp_path / "runs" / "long").mkdir(parents=True)
    (tmp_path / "runs" / "long" / "policy.pt").write_bytes(b"")
    (tmp_path / "shipped.yaml").write_text("orr:\n  corridor: runs/long/policy.pt\n")
    assert shipped_policy("orr", "corridor", tmp_path) == tmp_path / "runs" / "long" / "policy.pt"
    # Entries are per method and scenario; the others keep the convention.
    assert shipped_policy("orr", "office", tmp_path) == tmp_path / "orr_office" / "policy.pt"
    assert shipped_policy("no_orr", "corridor", tmp_path) == tmp_path / "no_orr_corridor" / "policy.pt"
    for text, words in (("orr:\n  corridor: runs/none/policy.pt\n", "field 'orr.corridor': no file at"),
                        ("orr:\n  corridor: 3\n", "field 'orr.corridor': expected a .pt path"),
                        ("orr:\n  corridor: /abs/policy.pt\n", "field 'orr.corridor': expected a .pt path"),
                        ("orr: [a]\n", "field 'orr': expected a mapping"),
                        ("- orr\n", "expected a mapping of method names"),
                        ("orr: {corridor: [\n", "cannot read")):
        (tmp_path / "shipped.yaml").write_text(text)
        with pytest.raises(OrrError) as e:
            shipped_entries(tmp_path)
        assert str(e.value).startswith(str(tmp_path / "shipped.yaml")) and words in str(e.value)
        assert len(str(e.value).splitlines()) == 1


def test_every_entry_of_the_repositorys_shipped_yaml_exists():
    from orr_drake.paths import MODELS_DIR, shipped_entries

    for (method, scenario), path in shipped_entries(MODELS_DIR).items():
        assert path.is_file() and path.is_relative_to(MODELS_DIR), (method, scenario, path)


def test_every_shipped_checkpoint_loads_as_a_drake_system_weights_only():
    """Each default policy of ``models/shipped.yaml`` builds its Drake system (both loaders
    read with ``weights_only=True``) and answers a fixed input with a finite command; the
    near-encoding runs carry their scan encoding into the system."""
    import numpy as np

    from orr_drake.paths import MODELS_DIR, shipped_entries
    from orr_drake.policy.dqn import DqnPolicySystem
    from orr_drake.policy.system import PolicySystem

    entries = shipped_entries(MODELS_DIR)
    assert entries
    for (method, scenario), path in entries.items():
        system = (DqnPolicySystem(path, -0.3, 1.0, 1.5) if method == "dqn_slam"
                  else PolicySystem(path, trace=False))
        context = system.CreateDefaultContext()
        for i in range(system.num_input_ports()):
            port = system.get_input_port(i)
            if port.get_data_type().name == "kVectorValued":
                port.FixValue(context, np.zeros(port.size()))
            else:
                port.FixValue(context, system.empty_graph_obs())
        command = system.get_output_port(0).Eval(context)
        assert command.shape == (2,) and np.all(np.isfinite(command)), (method, scenario)
        if method != "dqn_slam" and "near1" in str(path):
            assert system.scan_near_scale == 1.0, (method, scenario)
