"""The ``orr-nav`` command line: outputs, determinism and clean errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from orr_drake.cli import main
from orr_drake.fileio import write_json_atomic


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "orr_drake", *args], capture_output=True, text=True, timeout=300
    )


def test_run_writes_identical_json_twice_and_seed_changes_trajectory(tmp_path):
    a, b, c = tmp_path / "a.json", tmp_path / "b.json", tmp_path / "c.json"
    assert main(["run", "corridor", "--seed", "0", "--json", str(a)]) == 0
    assert main(["run", "corridor", "--seed", "0", "--json", str(b)]) == 0
    assert main(["run", "corridor", "--seed", "1", "--json", str(c)]) == 0
    ja, jb, jc = (json.loads(p.read_text()) for p in (a, b, c))
    ja.pop("wall_s")
    jb.pop("wall_s")
    assert ja == jb
    assert ja["trajectory_hash"] != jc["trajectory_hash"]
    for key in ("success", "collision", "timeout", "path_length", "nav_time", "steps", "trajectory_hash"):
        assert key in ja
    assert sum([ja["success"], ja["collision"], ja["timeout"]]) == 1


def test_scenarios_lists_one_line_each(capsys):
    assert main(["scenarios"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    from orr_drake.config import builtin_scenario_names

    assert len(lines) == len(builtin_scenario_names()) >= 8
    assert any(line.startswith("indoor_dynamic") for line in lines)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["run", "nosuch"], "unknown scenario"),
        (["run", "indoor_dynamic", "--method", "teleport"], "unknown method"),
        (["run", "indoor_dynamic", "--seed", "-1"], "--seed"),
        (["run", "corridor", "--set", "static.fixed_boxes=[{center: [4, 10], size: [8, 0.4]}]"],
         "static.fixed_boxes"),
        (["run", "indoor_dynamic", "--set", "nonsense"], "KEY=VALUE"),
        (["run", "indoor_dynamic", "--json", "/nonexistent/dir/a.json"], "does not exist"),
    ],
)
def test_bad_input_exits_nonzero_with_one_line(args, needle, capsys):
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("orr-nav: error:") and needle in err


def test_bad_files_in_a_real_process(tmp_path):
    cases = {
        "unknown_key.yaml": ("world:\n  sizee: [1, 2]\n", "world.sizee"),
        "wrong_type.yaml": ("pedestrians:\n  count: many\n", "pedestrians.count"),
        "negative.yaml": ("world:\n  size: [10, -3]\n", "world.size"),
    }
    for name, (text, field) in cases.items():
        path = tmp_path / name
        path.write_text(text)
        proc = _cli("run", str(path), "--json", str(tmp_path / "out.json"))
        assert proc.returncode == 2
        assert "Traceback" not in proc.stderr
        line = proc.stderr.strip()
        assert len(line.splitlines()) == 1 and str(path) in line and field in line
        assert not (tmp_path / "out.json").exists()


def test_write_json_atomic_keeps_old_file_on_failure(tmp_path):
    target = tmp_path / "r.json"
    write_json_atomic(target, {"a": 1})
    with pytest.raises(TypeError):
        write_json_atomic(target, {"a": object()})
    assert json.loads(target.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


@pytest.mark.parametrize("argv", [
    ["run", "corridor", "--seed", str(2**64)],
    ["run", "corridor", "--seed", "-1"],
    ["evaluate", "corridor", "--methods", "classical", "--episodes", "2", "--seed", str(2**63 - 1)],
])
def test_seed_out_of_range_is_one_line_and_status_2(argv, tmp_path, capsys):
    if argv[0] == "evaluate":
        argv = [*argv, "--out", str(tmp_path / "ev")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--seed" in err
    assert not (tmp_path / "ev").exists()


def test_gym_make_works_with_and_without_importing_orr_drake():
    code = ("import sys, gymnasium as gym\n"
            "e = gym.make('orr_drake:OrrNav-v0', scenario='crowdnav_circle')\n"
            "assert sorted(e.reset(seed=0)[0]) == ['adjacency', 'mask', 'nodes', 'robot', 'scan']\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)
    code = ("import sys, orr_drake, gymnasium as gym\n"
            "assert 'OrrNav-v0' in gym.registry\n"
            "assert 'orr_drake.learning.env' not in sys.modules and 'pydrake' not in sys.modules\n"
            "assert gym.spec('OrrNav-v0').entry_point == 'orr_drake.learning.env:OrrNavEnv'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def test_train_says_why_it_rounds_the_steps():
    from orr_drake.learning.train import rounding_note

    assert rounding_note(2048, 512, 2) is None
    note = rounding_note(1500, 512, 2)
    assert "1024" in note and "trains to 2048" in note and "\n" not in note


def test_meshcat_run_stays_up_until_ctrl_c():
    import signal

    proc = subprocess.Popen(
        [sys.executable, "-m", "orr_drake", "run", "office", "--method", "classical", "--meshcat",
         "--realtime-rate", "0", "--set", "task.time_limit_s=1"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        for line in proc.stdout:
            lines.append(line)
            if "Ctrl-C to quit" in line:
                break
        assert any("animation controls" in line for line in lines), "".join(lines)
        assert proc.poll() is None  # still serving the replay
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_train_lets_openmp_threads_sleep_unless_told_otherwise(monkeypatch: pytest.MonkeyPatch) -> None:
    from orr_drake.cli import quiet_openmp

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    monkeypatch.delitem(sys.modules, "torch", raising=False)
    assert quiet_openmp() is True
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")  # the caller's choice stands
    assert quiet_openmp() is False and os.environ["OMP_WAIT_POLICY"] == "ACTIVE"
    monkeypatch.delenv("OMP_WAIT_POLICY")
    monkeypatch.setitem(sys.modules, "torch", object())  # too late: libgomp has read it
    assert quiet_openmp() is False and "OMP_WAIT_POLICY" not in os.environ
