"""``orr-nav sweep``: one field over values, the same seeds at every value, files rebuilt by
``orr-nav report``."""

from __future__ import annotations

import csv
import json
from importlib import resources

from orr_drake.cli import main


def _short_corridor(tmp_path):
    text = resources.files("orr_drake").joinpath("scenarios/corridor.yaml").read_text()
    path = tmp_path / "short_corridor.yaml"
    path.write_text(text.replace("time_limit_s: 60.0", "time_limit_s: 2.0"))
    return str(path)


def test_sweep_runs_every_value_on_the_same_seeds_and_report_rebuilds_it(tmp_path, capsys):
    out = tmp_path / "sw"
    argv = ["sweep", _short_corridor(tmp_path), "--param", "pedestrians.see_robot", "--values", "true,false",
            "--methods", "goal_seeker,classical", "--episodes", "2", "--seed", "5", "--workers", "1",
            "--no-progress", "--out", str(out)]
    assert main(argv) == 0
    assert "# Sweep summary" in capsys.readouterr().out
    with (out / "sweep.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 * 2 * 2 and {r["value"] for r in rows} == {"true", "false"}
    for value in ("true", "false"):
        seeds = sorted(r["seed"] for r in rows if r["value"] == value and r["method"] == "classical")
        assert seeds == ["5", "6"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["values"] == [True, False] and set(summary["methods"]) == {"goal_seeker", "classical"}
    assert len(summary["methods"]["classical"]["success_pct"]) == 2
    assert (out / "sweep.png").stat().st_size > 1000
    assert "pedestrians.see_robot" in (out / "summary.md").read_text()
    assert "Tests across the values" in (out / "summary.md").read_text()
    assert set(summary["tests"]["classical"]) == {"success_pct", "collision_pct", "nav_time_s", "decision_ms"}
    (out / "sweep.csv").unlink()
    assert main(["report", str(out)]) == 0
    assert (out / "sweep.csv").is_file()
    # Its files copied without the per-value directories (as in docs/results) rebuild the same.
    copied = tmp_path / "copied"
    copied.mkdir()
    for name in ("sweep.json", "sweep.csv"):
        (copied / name).write_text((out / name).read_text())
    assert main(["report", str(copied)]) == 0
    assert json.loads((copied / "summary.json").read_text()) == json.loads((out / "summary.json").read_text())
    assert (copied / "sweep.csv").read_text() == (out / "sweep.csv").read_text()
    # --resume reuses every finished value.
    capsys.readouterr()
    assert main([*argv, "--resume"]) == 0
    assert capsys.readouterr().out.count("finished before, reused") == 2


def test_numeric_sweep_plots_lines(tmp_path):
    out = tmp_path / "sw"
    assert main(["sweep", _short_corridor(tmp_path), "--param", "faults.lidar_dropout", "--values", "0,0.3",
                 "--methods", "classical", "--episodes", "1", "--workers", "1", "--no-progress",
                 "--out", str(out)]) == 0
    assert json.loads((out / "summary.json").read_text())["values"] == [0, 0.3]


def test_sweep_bad_input_is_one_line(tmp_path, capsys):
    base = ["sweep", "corridor", "--methods", "classical", "--out", str(tmp_path / "sw")]
    for extra in (["--param", "faults.lidar_dropout", "--values", "0,2"],
                  ["--param", "nope.x", "--values", "1"], ["--param", "static.density", "--values", ","]):
        assert main([*base, *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1
    assert not (tmp_path / "sw").exists()


def test_a_value_without_layouts_stops_before_any_work(tmp_path, capsys):
    # indoor_dynamic's furniture at 1.0 per m² blocks every route for every seed tried: the
    # sweep names the value and the episode before it runs even the values that would work.
    out = tmp_path / "sw"
    assert main(["sweep", "indoor_dynamic", "--param", "static.density", "--values", "0.3,1.0",
                 "--methods", "classical", "--episodes", "2", "--workers", "1", "--no-progress",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "static.density = 1.0" in err and "episode 0 (seed 0)" in err and "lower density" in err
    assert not out.exists()
    assert main(["evaluate", "indoor_dynamic", "--set", "static.density=1.0", "--methods", "classical",
                 "--episodes", "1", "--workers", "1", "--no-progress", "--out", str(out)]) == 2
    assert "episode 0 (seed 0)" in capsys.readouterr().err
    assert not out.exists()


def test_value_tests_compare_each_value_with_the_first():
    from orr_drake.evaluation.stats import compare_methods
    from orr_drake.evaluation.sweep import value_tests

    def rows(successes):
        return [{"method": "m", "success": s, "collision": 1 - s, "nav_time": 10.0 + k if s else None}
                for k, s in enumerate(successes)]

    first, second = [0, 1, 0, 1], [1, 1, 1, 0]
    tests = value_tests([0.1, 0.2], [rows(first), rows(second)], ["m"])["m"]
    assert tests["success_pct"]["vs_first"][0] is None
    pair = tests["success_pct"]["vs_first"][1]
    assert pair["diff"] == 25.0 and pair["lo"] < 25.0 < pair["hi"]  # value − first, in points
    reference = compare_methods({"a": [100.0 * s for s in first], "b": [100.0 * s for s in second]})
    assert pair["p"] == reference["tukey"]["a vs b"]["p"]
    assert tests["success_pct"]["anova"] == reference["anova"]
    # Navigation time counts successful episodes only: 10, 11, 12 against 11, 13.
    assert tests["nav_time_s"]["vs_first"][1]["diff"] == 11.0 - 12.0


def test_plotted_intervals_stay_within_what_the_metric_can_take():
    import numpy as np

    from orr_drake.evaluation.report import plotted_interval

    # A share of 1 in 30 has a Student-t interval below 0; a time's below 0 s with two episodes.
    lo, hi = plotted_interval("success_pct", np.array([-3.5, 40.0, np.nan]), np.array([10.2, 104.0, np.nan]))
    assert lo.tolist()[:2] == [0.0, 40.0] and hi.tolist()[:2] == [10.2, 100.0] and np.isnan(lo[2])
    assert plotted_interval("nav_time_s", -44.0, 99.0) == (0.0, 99.0)
    assert plotted_interval("min_pedestrian_gap_m", -0.1, 0.5) == (-0.1, 0.5)  # a gap can be negative


def _variant_rows(tmp_path):
    """An evaluation's episodes.csv with four labelled variants: two lines of two values."""
    from pathlib import Path

    src = Path(__file__).resolve().parents[1] / "docs" / "results" / "table1_orr_floor" / "episodes.csv"
    out = tmp_path / "ev"
    out.mkdir()
    (out / "episodes.csv").write_text(src.read_text())
    return out


def test_report_lines_plots_variants_against_their_value(tmp_path, capsys):
    ev = _variant_rows(tmp_path)
    assert main(["report", str(ev), "--lines", "raw=orr_dagger_raw:0,orr_floor_raw:1000448",
                 "--lines", "full=orr_dagger:0,orr_floor:1000448", "--param", "PPO steps"]) == 0
    summary = json.loads((ev / "lines" / "summary.json").read_text())
    assert summary["values"] == [0, 1000448] and set(summary["methods"]) == {"raw", "full"}
    with (ev / "episodes.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))

    def rate(label):
        return 100 * sum(int(r["success"]) for r in rows if r["method"] == label) / 100

    for line, labels in (("raw", ("orr_dagger_raw", "orr_floor_raw")), ("full", ("orr_dagger", "orr_floor"))):
        assert [s["mean"] for s in summary["methods"][line]["success_pct"]] == [rate(m) for m in labels]
    gain = summary["tests"]["raw"]["success_pct"]["vs_first"][1]["diff"]  # value − first value
    assert gain == rate("orr_floor_raw") - rate("orr_dagger_raw")
    assert (ev / "lines" / "lines.png").stat().st_size > 0
    assert "PPO steps" in capsys.readouterr().out


def test_report_lines_bad_input_is_one_line(tmp_path, capsys):
    ev = _variant_rows(tmp_path)
    for spec in (["raw=orr_dagger_raw:0,nope:1"], ["raw"], ["raw=orr_dagger_raw"],
                 ["raw=orr_dagger_raw:0", "full=orr_dagger:1"], ["raw=orr_dagger_raw:0", "raw=orr_dagger:0"]):
        args = ["report", str(ev)]
        for s in spec:
            args += ["--lines", s]
        assert main(args) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--lines" in err
    assert not (ev / "lines").exists()
