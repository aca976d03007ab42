"""benchmarks/curve_index.py: the learning-curve index rebuilt from the copied files."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

from orr_drake.errors import OrrError

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "curve_index.py"
MOD = runpy.run_path(str(SCRIPT))


def _curve(d: Path, stem: str, run: str, method: str, scene: str,
           points: list[tuple[int, float, float]]) -> None:
    (d / f"{stem}_summary.md").write_text(
        f"# Learning curve\n\nRun `models/runs/{run}`, method `{method}` on {scene}: 50 episodes\n")
    lines = ["steps,success_pct,collision_pct"] + [f"{s},{a},{b}" for s, a, b in points]
    (d / f"{stem}_curve.csv").write_text("\n".join(lines) + "\n")


def test_rows_come_from_the_files_scene_by_scene(tmp_path):
    _curve(tmp_path, "b_out", "b_run", "orr", "outdoor_semistructured",
           [(0, 38.0, 58.0), (1000448, 78.0, 22.0)])
    _curve(tmp_path, "a_in", "a_run", "no_orr", "indoor_dynamic", [(0, 74.0, 26.0), (500, 80.0, 20.0),
                                                                  (1000448, 84.0, 16.0)])
    table = MOD["index_table"](tmp_path)
    assert table[:2] == MOD["HEADER"]
    assert "`a_run`" in table[2] and "| 3 (0 → 1,000,448 steps) | 74 → 84 | 26 → 16 |" in table[2]
    assert "`b_run`" in table[3] and "38 → 78 | 58 → 22 |" in table[3]  # indoor before outdoor
    readme = "# Curves\n\ntext\n\n| run | method |\n|---|\n| old |\n\nafter\n"
    out = MOD["replace_table"](readme, table)
    assert "| old |" not in out and out.startswith("# Curves\n\ntext\n\n| run |")
    assert out.endswith("\nafter\n")


def test_bad_files_are_one_line_with_status_2(tmp_path, capsys):
    (tmp_path / "x_summary.md").write_text("no run line\n")
    assert MOD["main"]([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "x_summary.md" in err
    _curve(tmp_path, "x", "r", "orr", "indoor_dynamic", [(0, 1.0, 2.0)])
    (tmp_path / "x_curve.csv").unlink()
    assert MOD["main"]([str(tmp_path)]) == 2
    assert "no curve file 'x_curve.csv'" in capsys.readouterr().err
    with pytest.raises(OrrError, match="no table"):
        MOD["replace_table"]("# nothing\n", ["| run |"])
