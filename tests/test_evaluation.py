"""Evaluation (issue 6): metrics on hand-made trajectories, statistics, the harness end to end."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import MOTION_COLUMNS, WALL_COLUMNS, MethodSpec, evaluate, read_episodes
from orr_drake.evaluation.metrics import count_collisions, is_success, path_length, path_ratio
from orr_drake.evaluation.stats import compare_methods, mcnemar_exact, mean_ci

SCENARIOS = Path(__file__).resolve().parents[1] / "orr_drake" / "scenarios"


# ---------------------------------------------------------------------------- metrics
def test_path_length_of_hand_made_polylines():
    assert path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 1], [3, 0, 0]])) == pytest.approx(9.0)
    assert path_length(np.zeros((1, 3))) == 0.0
    assert path_length(np.zeros((0, 3))) == 0.0


def test_path_ratio_only_for_successes():
    assert path_ratio(12.0, 10.0, True) == pytest.approx(1.2)
    assert math.isnan(path_ratio(5.0, 10.0, False))  # a stop halfway is not a short path
    assert math.isnan(path_ratio(5.0, float("nan"), True))
    assert math.isnan(path_ratio(5.0, 0.0, True))


def test_count_collisions_counts_onsets():
    room = (10.0, 10.0)
    boxes = np.array([[4.5, 4.5, 5.5, 5.5]])  # [xmin, ymin, xmax, ymax]
    circles = np.array([[2.0, 8.0, 0.3]])
    r = 0.2
    # Drive along y = 5 through the box: enter once, stay inside, leave.
    xs = np.arange(2.0, 8.01, 0.25)
    through = np.column_stack([xs, np.full_like(xs, 5.0)])
    assert count_collisions(through, r, room, boxes, circles) == 1
    # Go through, come back: two onsets.
    back = np.vstack([through, through[::-1]])
    assert count_collisions(back, r, room, boxes, circles) == 2
    # Pass beside the box at a clearance of 0.05 m: none.
    beside = np.column_stack([xs, np.full_like(xs, 5.5 + r + 0.05)])
    assert count_collisions(beside, r, room, boxes, circles) == 0
    # Touch the circle, and separately the wall.
    to_circle = np.array([[1.0, 8.0], [1.6, 8.0], [1.0, 8.0], [0.8, 8.0], [0.1, 8.0]])
    assert count_collisions(to_circle, r, room, boxes, circles) == 2
    # A moving disc crossing a parked robot.
    parked = np.tile([[7.0, 2.0]], (5, 1))
    dyn = np.array([[[7.0 + dx, 2.0, 0.3]] for dx in (-2.0, -1.0, 0.0, 1.0, 2.0)])
    assert count_collisions(parked, r, room, boxes, circles, dynamic=dyn) == 1


def test_longest_stop_is_the_longest_stay_within_the_radius():
    from orr_drake.evaluation.metrics import longest_stop

    assert longest_stop(np.zeros((0, 3)), 0.05) == 0.0
    assert longest_stop(np.zeros((1, 3)), 0.05) == 0.0
    assert longest_stop(np.zeros((41, 3)), 0.05) == pytest.approx(2.0)  # 40 ticks standing
    # Drive 1 m, stand 60 ticks (turning in place counts), drive on: the stay spans the pose
    # one tick before the stop (0.05 m back is within 0.1 m) to the one after it, 62 poses.
    xs = np.r_[np.arange(0.0, 1.0, 0.05), np.ones(60), 1.0 + np.arange(1, 21) * 0.05]
    traj = np.column_stack([xs, np.zeros_like(xs), np.r_[np.zeros(20), np.linspace(0, 3, 60), np.zeros(20)]])
    assert longest_stop(traj, 0.05) == pytest.approx(61 * 0.05)
    # Creeping 1 cm a tick for 100 ticks is not standing.
    creep = np.column_stack([np.arange(100) * 0.01, np.zeros(100)])
    assert longest_stop(creep, 0.05) == pytest.approx(10 * 0.05)


def test_rows_count_the_navigation_behaviours(tmp_path):
    scen = str(_short_corridor(tmp_path))
    quiet = {"workers": 1, "progress": False, "log": lambda *_: None}
    on = {"navigation.recovery": True, "navigation.evasion": True, "navigation.route_commitment_s": 2.0}
    evaluate([scen], [MethodSpec.parse("classical"), MethodSpec.parse("goal_seeker")], 1, 0, tmp_path / "on",
             overrides=on, **quiet)
    rows = {r["method"]: r for r in read_episodes(tmp_path / "on" / "episodes.csv")}
    classical, seeker = rows["classical"], rows["goal_seeker"]
    assert all(classical[c] >= 0 for c in ("recoveries", "route_switches", "evasion_ticks"))
    assert seeker["recoveries"] is None and seeker["route_switches"] is None  # it has none of them
    assert 0.0 <= classical["longest_stop_s"] <= classical["steps"] * 0.05
    # The motion meter's columns: measured where the method has a PID reference, empty where not.
    assert all(classical[c] >= 0.0 for c in MOTION_COLUMNS)
    assert all(seeker[c] is None for c in MOTION_COLUMNS)
    # What a contact hit, named; empty without one.
    for row in (classical, seeker):
        hit = row["collided_with"]
        assert hit in ("wall", "static", "dynamic") if row["collision"] else hit == ""
    assert "## Local navigation" in (tmp_path / "on" / "summary.md").read_text()


def test_success_means_goal_in_time_without_collision():
    assert is_success(True, 30.0, 60.0, 0)
    assert not is_success(True, 61.0, 60.0, 0)
    assert not is_success(True, 30.0, 60.0, 1)
    assert not is_success(False, 30.0, 60.0, 0)


# ---------------------------------------------------------------------------- statistics
def test_mean_ci_matches_student_t():
    s = mean_ci([1.0, 2.0, 3.0, 4.0])
    # mean 2.5, sd 1.29099, sem 0.645497, t(0.975, 3) = 3.182446
    assert s["mean"] == pytest.approx(2.5)
    assert s["hi"] - s["mean"] == pytest.approx(3.182446 * 0.645497, rel=1e-5)
    assert mean_ci([float("nan"), 2.0])["n"] == 1
    assert mean_ci([])["n"] == 0
    assert mean_ci([3.0, 3.0, 3.0])["lo"] == 3.0


def test_compare_methods_anova_and_tukey():
    rng = np.random.default_rng(0)
    groups = {"a": rng.normal(0, 1, 40), "b": rng.normal(0, 1, 40), "c": rng.normal(3, 1, 40)}
    res = compare_methods(groups)
    assert res["anova"]["p"] < 1e-6
    assert res["tukey"]["a vs c"]["p"] < 1e-6 and res["tukey"]["a vs b"]["p"] > 0.01
    assert res["tukey"]["a vs c"]["diff"] == pytest.approx(groups["a"].mean() - groups["c"].mean())
    same = compare_methods({"a": [1.0, 1.0], "b": [1.0, 1.0]})
    assert same["note"] == "all values equal" and math.isnan(same["anova"]["p"])
    assert compare_methods({"a": [1.0, 2.0]})["note"]


# ---------------------------------------------------------------------------- harness
def _short_scenario(tmp_path: Path, name: str = "indoor_dynamic", limit: float = 3.0) -> str:
    text = (SCENARIOS / f"{name}.yaml").read_text().replace("time_limit_s: 60.0", f"time_limit_s: {limit}")
    assert f"time_limit_s: {limit}" in text
    path = tmp_path / f"{name}_short.yaml"
    path.write_text(text)
    return str(path)


def test_method_spec_parsing(tmp_path):
    assert MethodSpec.parse("classical") == MethodSpec("classical", "classical", None)
    pol = tmp_path / "p.pt"
    pol.write_bytes(b"x")
    assert MethodSpec.parse(f"orr_l0.1=orr:{pol}") == MethodSpec("orr_l0.1", "orr", str(pol))
    with pytest.raises(OrrError, match="unknown method 'nope'"):
        MethodSpec.parse("nope")
    with pytest.raises(OrrError, match="no policy checkpoint"):
        MethodSpec.parse("orr:/does/not/exist.pt")


def test_evaluate_is_deterministic_and_writes_tables(tmp_path):
    scen = _short_scenario(tmp_path)
    methods = [MethodSpec.parse("classical"), MethodSpec.parse("goal_seeker")]
    a = evaluate([scen], methods, episodes=2, seed=5, out_dir=tmp_path / "a", workers=2, progress=False,
                 log=lambda _: None)
    evaluate([scen], methods, episodes=2, seed=5, out_dir=tmp_path / "b", workers=1, progress=False,
             log=lambda _: None)
    rows_a = list(csv.DictReader((tmp_path / "a" / "episodes.csv").open()))
    rows_b = list(csv.DictReader((tmp_path / "b" / "episodes.csv").open()))
    assert len(rows_a) == 4
    assert [(r["method"], r["episode"], r["seed"]) for r in rows_a] == [
        ("classical", "0", "5"), ("classical", "1", "6"),
        ("goal_seeker", "0", "5"), ("goal_seeker", "1", "6")]
    for ra, rb in zip(rows_a, rows_b, strict=True):
        for k in ra:
            if k not in WALL_COLUMNS:
                assert ra[k] == rb[k], k  # the same seeds give the same rows, worker count aside
    # Same seed → same layout for every method: the optimal length depends on the episode only.
    assert rows_a[0]["optimal_length"] == rows_a[2]["optimal_length"]
    assert rows_a[0]["optimal_length"] != rows_a[1]["optimal_length"]
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    block = summary["scenarios"]["indoor_dynamic"]
    assert set(block["methods"]) == {"classical", "goal_seeker"}
    assert block["methods"]["classical"]["episodes"] == 2
    md = (tmp_path / "a" / "summary.md").read_text()
    assert "## Table 1" in md and "| indoor_dynamic | classical |" in md
    assert (tmp_path / "a" / "plot_indoor_dynamic.png").stat().st_size > 1000
    assert set(a) == {"indoor_dynamic"}
    assert float(rows_a[0]["wall_decision_ms"]) > 0  # the stage clock ran in the workers


def test_read_episodes_rejects_bad_files(tmp_path):
    with pytest.raises(OrrError, match="no such episodes.csv"):
        read_episodes(tmp_path / "episodes.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(OrrError, match="missing columns"):
        read_episodes(bad)


def test_cli_evaluate_bad_input_one_line(tmp_path, capsys):
    from orr_drake.cli import main

    assert main(["evaluate", "indoor_dynamic", "--methods", "nope", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "unknown method 'nope'" in err
    assert main(["evaluate", "indoor_dynamic", "--episodes", "0", "--out", str(tmp_path / "y")]) == 2
    assert "--episodes: expected an integer >= 1" in capsys.readouterr().err
    assert not (tmp_path / "y" / "episodes.csv").exists()


def test_resume_reuses_a_stopped_runs_rows(tmp_path):
    scen = _short_scenario(tmp_path, limit=1.0)
    methods = [MethodSpec.parse("goal_seeker")]
    evaluate([scen], methods, episodes=3, seed=2, out_dir=tmp_path / "full", workers=1, progress=False,
             log=lambda _: None)
    full = (tmp_path / "full" / "episodes.csv").read_text().splitlines()
    out = tmp_path / "resumed"
    out.mkdir()
    other = "outdoor_semistructured" + full[2][len("indoor_dynamic"):]  # another scenario's row
    assert other != full[2]
    # A row of another command is finished work: resuming over it would drop it, so it is refused.
    (out / "episodes.partial.csv").write_text("\n".join([*full[:2], other]) + "\n")
    with pytest.raises(OrrError, match="does not ask for"):
        evaluate([scen], methods, episodes=3, seed=2, out_dir=out, workers=1, progress=False,
                 log=lambda _: None, resume=True)
    assert len((out / "episodes.partial.csv").read_text().splitlines()) == 3  # untouched
    (out / "episodes.partial.csv").write_text("\n".join(full[:2]) + "\n")  # + episode 0
    messages = []
    evaluate([scen], methods, episodes=3, seed=2, out_dir=out, workers=1, progress=False, log=messages.append,
             resume=True)
    assert any("1 episodes reused" in m and "2 to run" in m for m in messages)
    resumed = (out / "episodes.csv").read_text().splitlines()
    strip = [c for c, name in enumerate(full[0].split(",")) if name.startswith("wall_")]
    def cut(line): return [v for c, v in enumerate(line.split(",")) if c not in strip]
    assert [cut(x) for x in resumed] == [cut(x) for x in full]
    assert not (out / "episodes.partial.csv").exists()
    meta = json.loads((out / "summary.json").read_text())["meta"]
    walls = [float(line.split(",")[c]) for line in resumed[1:] for c in strip[:1]]  # wall_episode_s
    assert meta["resumed_episodes"] == 1 and meta["episode_wall_sum_s"] == round(sum(walls), 3) > 0


def test_report_partial_run(tmp_path, capsys):
    from orr_drake.cli import main

    scen = _short_scenario(tmp_path, limit=1.0)
    evaluate([scen], [MethodSpec.parse("goal_seeker")], episodes=2, seed=0, out_dir=tmp_path / "run",
             workers=1, progress=False, log=lambda _: None)
    going = tmp_path / "going"
    going.mkdir()
    lines = (tmp_path / "run" / "episodes.csv").read_text().splitlines()
    (going / "episodes.partial.csv").write_text("\n".join(lines[:2]) + "\n")
    assert main(["report", str(going)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--partial" in err
    assert main(["report", str(going), "--partial"]) == 0
    md = (going / "summary.md").read_text()
    assert "**Partial**" in md and "indoor_dynamic / goal_seeker: 1" in md and "None" not in md
    assert json.loads((going / "summary.json").read_text())["meta"]["partial"] is True


def test_decision_time_counts_the_relation_graph_only_for_methods_that_read_it():
    from orr_drake.diagram import build_navigation_diagram
    from orr_drake.evaluation.harness import decision_stages

    classical = decision_stages(build_navigation_diagram("indoor_dynamic", "classical", seed=0))
    orr = decision_stages(build_navigation_diagram("indoor_dynamic", "orr", seed=0))
    assert "relation_graph" in orr and "relation_graph" not in classical
    assert set(orr) - set(classical) == {"relation_graph"}


def test_compare_reports_equal_and_differing_runs(tmp_path, capsys):
    from orr_drake.cli import main

    scen = _short_scenario(tmp_path, limit=1.0)
    for name, episodes in (("a", 2), ("b", 3)):
        evaluate([scen], [MethodSpec.parse("goal_seeker")], episodes=episodes, seed=0,
                 out_dir=tmp_path / name, workers=1, progress=False, log=lambda _: None)
    a, b = tmp_path / "a" / "episodes.csv", tmp_path / "b" / "episodes.csv"
    assert main(["compare", str(a), str(b)]) == 0
    assert "2 rows in both; 0 differing cells" in capsys.readouterr().out
    lines = a.read_text().splitlines()
    cols = lines[0].split(",")
    row = lines[1].split(",")
    row[cols.index("path_length")] = "99.0"
    row[cols.index("wall_episode_s")] = "123.0"  # wall columns never count
    (tmp_path / "c.csv").write_text("\n".join([lines[0], ",".join(row), lines[2]]) + "\n")
    assert main(["compare", str(tmp_path / "c.csv"), str(b)]) == 1
    out = capsys.readouterr().out
    assert "path_length 99.0 !=" in out and "1 differing cells" in out and "wall_episode_s" not in out
    assert main(["compare", str(a), str(tmp_path / "missing.csv")]) == 2
    assert "no such episodes file" in capsys.readouterr().err


# ---------------------------------------------------------------- durability


def _short_corridor(tmp_path):
    """The corridor with a 2 s time limit: 41-tick episodes, so a real run is quick."""
    from importlib import resources

    text = resources.files("orr_drake").joinpath("scenarios/corridor.yaml").read_text()
    path = tmp_path / "short_corridor.yaml"
    path.write_text(text.replace("time_limit_s: 60.0", "time_limit_s: 2.0"))
    return path


def test_partial_log_keeps_every_finished_row_and_drops_a_cut_one(tmp_path):
    from orr_drake.evaluation.harness import COLUMNS, PartialLog, read_partial_rows

    def row(i):
        r = {c: "0" for c in COLUMNS}
        r.update(scenario="corridor", method="classical", episode=i, seed=i, trajectory_hash="a" * 64,
                 outcome="success", fallback_switches="")
        return r

    path = tmp_path / "episodes.partial.csv"
    log = PartialLog(path, [])
    log.append(row(0))
    log.append(row(1))  # on disk now, before close: a killed process keeps it
    assert [r["episode"] for r in read_partial_rows(path)] == ["0", "1"]
    log.close()
    warnings = []
    with path.open("a") as f:
        f.write("corridor,classical,2,2,succ")  # a row cut short by a kill
    assert [r["episode"] for r in read_partial_rows(path, warnings.append)] == ["0", "1"]
    assert len(warnings) == 1 and "unfinished" in warnings[0]
    with path.open("a") as f:
        # The cut row is now ended but still short, and a second short row follows.
        f.write("\ncorridor,classical,3,3,success\n")
    warnings.clear()
    assert [r["episode"] for r in read_partial_rows(path, warnings.append)] == ["0", "1"]
    assert len(warnings) == 2 and all("malformed" in w for w in warnings)
    # Resuming from it starts from a clean copy of the kept rows.
    PartialLog(path, read_partial_rows(path, warnings.append)).close()
    assert path.read_text().count("\n") == 3


def test_partial_file_stays_until_the_final_files_are_written(tmp_path, monkeypatch):
    import orr_drake.evaluation.report as report
    from orr_drake.evaluation.harness import MethodSpec, evaluate

    def broken(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(report, "write_report", broken)
    with pytest.raises(OSError):
        evaluate([str(_short_corridor(tmp_path))], [MethodSpec.parse("goal_seeker")], 2, 0, tmp_path / "o",
                 workers=1, progress=False, log=lambda *_: None)
    assert len((tmp_path / "o" / "episodes.partial.csv").read_text().splitlines()) == 3


@pytest.mark.parametrize("workers", [1, 2])
def test_sigterm_loses_no_finished_episode_and_resume_matches_an_uninterrupted_run(tmp_path, workers):
    import signal
    import time

    from orr_drake.evaluation.harness import compare_episode_files

    scen = str(_short_corridor(tmp_path))
    base = [sys.executable, "-m", "orr_drake", "evaluate", scen, "--methods", "goal_seeker,classical",
            "--episodes", "12", "--seed", "0", "--workers", str(workers), "--no-progress"]
    stopped = tmp_path / "stopped"
    proc = subprocess.Popen([*base, "--out", str(stopped)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    partial = stopped / "episodes.partial.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if partial.is_file() and len(partial.read_text().splitlines()) >= 3:  # header + 2 rows
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be stopped"
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "--resume" in err.strip().splitlines()[-1] and "Traceback" not in err
    kept = len(partial.read_text().splitlines()) - 1
    assert 2 <= kept < 24 and not (stopped / "episodes.csv").exists()
    resumed = subprocess.run([*base, "--out", str(stopped), "--resume"], capture_output=True, text=True,
                             timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{kept} episodes reused" in resumed.stdout
    whole = tmp_path / "whole"
    done = subprocess.run([*base, "--out", str(whole)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    common, diffs = compare_episode_files(stopped / "episodes.csv", whole / "episodes.csv")
    assert common == 24 and diffs == []
    assert not partial.exists()


def test_evaluate_applies_overrides_to_every_scenario(tmp_path):
    scen = str(_short_corridor(tmp_path))
    spec = [MethodSpec.parse("goal_seeker")]
    quiet = {"workers": 1, "progress": False, "log": lambda *_: None}
    blind = {"faults.imu_blackout": [[0.0, 2.0]], "faults.odometry_blackout": [[0.0, 2.0]]}
    evaluate([scen], spec, 1, 0, tmp_path / "clean", **quiet)
    evaluate([scen], spec, 1, 0, tmp_path / "faulty", overrides=blind, **quiet)

    def meta(name):
        return json.loads((tmp_path / name / "summary.json").read_text())["meta"]

    assert meta("faulty")["overrides"]["faults.imu_blackout"] == [[0.0, 2.0]]
    assert meta("clean")["overrides"] == {}
    a = read_episodes(tmp_path / "clean" / "episodes.csv")[0]
    b = read_episodes(tmp_path / "faulty" / "episodes.csv")[0]
    assert a["trajectory_hash"] != b["trajectory_hash"]  # dead reckoning without odometry and IMU differs
    # Resuming a stopped faulty run without its --set is refused (its rows would be mixed in).
    (tmp_path / "faulty" / "episodes.partial.csv").write_text(
        (tmp_path / "faulty" / "episodes.csv").read_text())
    from orr_drake.fileio import write_json_atomic

    write_json_atomic(tmp_path / "faulty" / "episodes.partial.json",
                      {"overrides": blind, "methods": {"goal_seeker": ["goal_seeker", None]}})
    with pytest.raises(OrrError, match="other --set overrides"):
        evaluate([scen], spec, 1, 0, tmp_path / "faulty", resume=True, **quiet)


def test_rows_of_another_machines_kernels_are_not_resumed(tmp_path):
    # A stopped run records the float-kernel fingerprint; resuming where it differs would mix
    # two machines' rows, which agree only to ~1e-8 (provenance.numerics_fingerprint).
    from orr_drake.fileio import write_json_atomic
    from orr_drake.provenance import numerics_fingerprint

    here = numerics_fingerprint()
    assert here == numerics_fingerprint() and len(here) == 16
    scen = str(_short_corridor(tmp_path))
    spec = [MethodSpec.parse("goal_seeker")]
    quiet = {"workers": 1, "progress": False, "log": lambda *_: None}
    evaluate([scen], spec, 1, 0, tmp_path / "run", **quiet)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["meta"]["numerics"] == here
    (tmp_path / "run" / "episodes.partial.csv").write_text((tmp_path / "run" / "episodes.csv").read_text())
    write_json_atomic(tmp_path / "run" / "episodes.partial.json",
                      {"overrides": {}, "methods": {"goal_seeker": ["goal_seeker", None]},
                       "numerics": "0123456789abcdef"})
    with pytest.raises(OrrError, match="floating-point kernels"):
        evaluate([scen], spec, 1, 0, tmp_path / "run", resume=True, **quiet)


def test_ray_backend_gives_the_process_pool_rows_bit_for_bit(tmp_path):
    pytest.importorskip("ray", reason="the Ray extra (pip install -e '.[ray]', in the test extra)")
    methods = [MethodSpec("classical", "classical"), MethodSpec("goal_seeker", "goal_seeker")]
    evaluate(["office"], methods, 2, 5, tmp_path / "pool", workers=2, progress=False, log=lambda *_: None)
    summary = evaluate(["office"], methods, 2, 5, tmp_path / "ray", workers=2, progress=False,
                       log=lambda *_: None, backend="ray")
    from orr_drake.evaluation.harness import compare_episode_files

    common, diffs = compare_episode_files(tmp_path / "pool" / "episodes.csv",
                                          tmp_path / "ray" / "episodes.csv")
    assert common == 4 and diffs == []
    meta = json.loads((tmp_path / "ray" / "summary.json").read_text())["meta"]
    assert meta["backend"] == "ray" and meta["ray_cluster_cpus"] == 2
    assert summary


def test_backend_options_are_checked_before_any_episode(tmp_path):
    from orr_drake.errors import OrrError

    with pytest.raises(OrrError, match="--backend"):
        evaluate(["office"], [MethodSpec("classical", "classical")], 1, 0, tmp_path, backend="dask")
    with pytest.raises(OrrError, match="--address: names a Ray cluster"):
        evaluate(["office"], [MethodSpec("classical", "classical")], 1, 0, tmp_path, address="auto")
    assert not (tmp_path / "episodes.csv").exists()


def test_mcnemar_exact_counts_the_discordant_seeds_only():
    a = [True] * 17 + [False] * 5 + [True] * 60 + [False] * 18
    b = [False] * 17 + [True] * 5 + [True] * 60 + [False] * 18
    res = mcnemar_exact(a, b)
    assert (res["a_only"], res["b_only"]) == (17, 5)
    tail = sum(math.comb(22, k) for k in range(6)) / 2**22  # P(X <= 5), X ~ Bin(22, 1/2)
    assert res["p"] == pytest.approx(2 * tail)
    assert mcnemar_exact(a, a) == {"a_only": 0, "b_only": 0, "p": 1.0}  # never differ
    assert mcnemar_exact(b, a)["p"] == pytest.approx(res["p"])  # symmetric
    with pytest.raises(ValueError, match="one length"):
        mcnemar_exact([True, False], [True])


def test_the_meta_names_each_learned_methods_checkpoint_with_its_digest(tmp_path, monkeypatch):
    import hashlib

    from orr_drake.evaluation.harness import checkpoints_used
    from orr_drake.evaluation.report import render_markdown
    from orr_drake.paths import MODELS_DIR, shipped_policy

    mine = tmp_path / "mine.pt"
    mine.write_bytes(b"weights")
    methods = [MethodSpec.parse("classical"), MethodSpec.parse("orr_raw"),
               MethodSpec.parse(f"x=no_orr:{mine}")]
    got = checkpoints_used(methods, ["indoor_dynamic"])
    assert set(got) == {"orr_raw", "x"}  # the classical planner runs no checkpoint
    shipped = shipped_policy("orr", "indoor_dynamic")  # orr_raw runs orr's shipped policy
    assert got["orr_raw"]["indoor_dynamic"]["path"] == str(shipped.resolve().relative_to(MODELS_DIR.parent))
    assert got["x"]["indoor_dynamic"] == {"path": str(mine.resolve()),
                                          "sha256": hashlib.sha256(b"weights").hexdigest()[:16]}
    # $ORR_POLICY picks orr's (and orr_raw's) checkpoint for the loader; the record says so too.
    with monkeypatch.context() as m:
        m.setenv("ORR_POLICY", str(mine))
        assert checkpoints_used([MethodSpec.parse("orr_raw")], ["indoor_dynamic"])["orr_raw"][
            "indoor_dynamic"]["path"] == str(mine.resolve())
    # Once a method's factory is looked up (every evaluation builds one in this process
    # with --workers 1), it still names its checkpoint: the lazy import kept every field.
    from orr_drake.methods.registry import default_checkpoint, method_factory

    method_factory("orr_raw")
    assert default_checkpoint("orr_raw") == "orr"
    assert set(checkpoints_used(methods, ["indoor_dynamic"])) == {"orr_raw", "x"}
    text = render_markdown({}, {"episodes": 1, "checkpoints": got})
    assert f"x on indoor_dynamic: `{mine.resolve()}` ({hashlib.sha256(b'weights').hexdigest()[:16]})" in text


def test_a_collision_row_names_what_was_hit(tmp_path):
    # goal_seeker drives straight at the goal: on campus seed 1 it runs into something.
    evaluate(["campus"], [MethodSpec.parse("goal_seeker")], 1, 1, tmp_path / "hit", workers=1, progress=False,
             log=lambda *_: None)
    (row,) = read_episodes(tmp_path / "hit" / "episodes.csv")
    assert row["collision"] == 1 and row["collided_with"] in ("wall", "static", "dynamic")
