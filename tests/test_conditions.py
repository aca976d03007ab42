"""``orr-nav conditions``: evaluations and sweep values side by side, each against a baseline
(Welch's interval of the difference), and ``stats.difference_ci`` itself."""

from __future__ import annotations

import csv
import json
import math

from scipy import stats

from orr_drake.cli import main
from orr_drake.evaluation.conditions import CONDITION_METRICS
from orr_drake.evaluation.stats import difference_ci


def _episodes(path, rows):
    """An episodes.csv of ``(method, success, nav_time)`` rows."""
    path.mkdir(parents=True, exist_ok=True)
    with (path / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(("scenario", "method", "episode", "seed", "outcome", "success", "collision", "nav_time"))
        for k, (method, success, nav) in enumerate(rows):
            w.writerow(("s", method, k, k, "success" if success else "collision", int(success),
                        int(not success), "" if nav is None else nav))


def _sweep(path, param, values, rows_per_value):
    path.mkdir(parents=True, exist_ok=True)
    (path / "sweep.json").write_text(json.dumps({"param": param, "values": values}))
    for k, rows in enumerate(rows_per_value):
        _episodes(path / "values" / str(k), rows)


def test_difference_ci_is_welchs_interval_and_handles_degenerate_groups():
    a, b = [1.0, 2.0, 4.0, 7.0], [0.0, 1.0, 1.0]
    d = difference_ci(a, b)
    ref = stats.ttest_ind(a, b, equal_var=False)
    ci = ref.confidence_interval(0.95)
    assert d == {"diff": 3.5 - 2.0 / 3.0, "lo": ci.low, "hi": ci.high, "p": ref.pvalue}
    assert difference_ci([1.0, 1.0], [1.0, 1.0]) == {"diff": 0.0, "lo": 0.0, "hi": 0.0, "p": 1.0}
    assert difference_ci([1.0, 1.0], [0.0, 0.0])["p"] == 0.0
    one = difference_ci([1.0], [0.0, 1.0])
    assert one["diff"] == 0.5 and math.isnan(one["lo"]) and math.isnan(one["p"])


def test_every_condition_against_the_first(tmp_path, capsys):
    _episodes(tmp_path / "clean", [("m", 1, 10.0), ("m", 1, 12.0), ("m", 1, 11.0), ("m", 0, None),
                                   ("k", 1, 5.0), ("k", 1, 6.0)])
    _sweep(tmp_path / "noise", "sensors.lidar.sigma", [0.1, 0.2],
           [[("m", 1, 13.0), ("m", 0, None), ("m", 0, None), ("m", 1, 15.0)],
            [("m", 0, None), ("m", 0, None), ("m", 0, None), ("m", 1, 20.0)]])
    out = tmp_path / "out"
    argv = ["conditions", f"clean={tmp_path / 'clean'}", str(tmp_path / "noise"), "--out", str(out)]
    assert main(argv) == 0
    assert "# Conditions" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    labels = [c["label"] for c in summary["conditions"]]
    assert labels == ["clean", "noise sigma=0.1", "noise sigma=0.2"]
    assert summary["methods"] == ["m", "k"]
    first, second, third = summary["conditions"]
    assert first["methods"]["m"]["success_pct"]["vs_baseline"] is None
    assert "k" not in second["methods"]  # a method a condition did not run is left out
    d = third["methods"]["m"]["success_pct"]["vs_baseline"]
    assert d == json.loads(json.dumps(difference_ci([0, 0, 0, 100.0], [100.0, 100, 100, 0])))
    assert d["diff"] == -50.0
    # Navigation time over successful episodes only: 13, 15 against 10, 12, 11.
    assert second["methods"]["m"]["nav_time_s"]["vs_baseline"]["diff"] == 14.0 - 11.0
    with (out / "conditions.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == (2 + 1 + 1) * len(CONDITION_METRICS)  # (condition, method) pairs × metrics
    assert (out / "conditions.png").stat().st_size > 1000
    assert "-50.0, p" in (out / "summary.md").read_text()
    assert "a sweep of `sensors.lidar.sigma`" in (out / "summary.md").read_text()
    # A sweep copied without its per-value directories (sweep.json and sweep.csv, as in
    # docs/results) gives the same conditions.
    copied = tmp_path / "copied"
    copied.mkdir()
    (copied / "sweep.json").write_text((tmp_path / "noise" / "sweep.json").read_text())
    with (copied / "sweep.csv").open("w", newline="") as f:
        w = csv.writer(f)
        for k, value in enumerate(("0.1", "0.2")):
            with (tmp_path / "noise" / "values" / str(k) / "episodes.csv").open(newline="") as g:
                reader = csv.reader(g)
                header = next(reader)
                if k == 0:
                    w.writerow(("value", *header))
                w.writerows((value, *row) for row in reader)
    assert main(["conditions", f"clean={tmp_path / 'clean'}", f"noise={copied}",
                 "--out", str(tmp_path / "o2")]) == 0
    again = json.loads((tmp_path / "o2" / "summary.json").read_text())
    assert again["conditions"] == summary["conditions"]


def test_match_values_compares_each_scene_with_the_reference_scene_at_the_same_value(tmp_path):
    _sweep(tmp_path / "indoor", "robot.pid_kp", [0, 1.5], [[("m", 1, 10.0), ("m", 1, 10.0)],
                                                           [("m", 1, 10.0), ("m", 0, None)]])
    _sweep(tmp_path / "campus", "robot.pid_kp", [0, 1.5], [[("m", 0, None), ("m", 1, 9.0)],
                                                           [("m", 0, None), ("m", 0, None)]])
    out = tmp_path / "out"
    assert main(["conditions", str(tmp_path / "indoor"), str(tmp_path / "campus"), "--match-values",
                 "--out", str(out)]) == 0
    conds = json.loads((out / "summary.json").read_text())["conditions"]
    assert [c["baseline"] for c in conds] == ["indoor pid_kp=0", "indoor pid_kp=1.5"] * 2
    assert conds[2]["methods"]["m"]["success_pct"]["vs_baseline"]["diff"] == 50.0 - 100.0
    assert conds[3]["methods"]["m"]["success_pct"]["vs_baseline"]["diff"] == 0.0 - 50.0


def test_bad_input_is_one_line_and_writes_nothing(tmp_path, capsys):
    _episodes(tmp_path / "a", [("m", 1, 10.0), ("m", 0, None)])
    out = tmp_path / "out"
    for argv in ([str(tmp_path / "missing")], [str(tmp_path / "a"), "=x"],
                 [str(tmp_path / "a"), str(tmp_path / "a"), "--match-values"]):
        assert main(["conditions", *argv, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and err.startswith("orr-nav: error:")
    assert not out.exists()
