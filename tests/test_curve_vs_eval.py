"""benchmarks/curve_vs_eval.py: validation curves beside checkpoints on the evaluation seeds."""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "curve_vs_eval.py"
MOD = runpy.run_path(str(SCRIPT))

HEAD = "scenario,method,episode,seed,outcome,success,collision"


def _episodes(path: Path, rows: list[tuple[str, int]]) -> Path:
    path.write_text(HEAD + "\n" + "".join(f"indoor_dynamic,{m},{i},{i},x,{1 - c},{c}\n"
                                         for i, (m, c) in enumerate(rows)))
    return path


def test_eval_points_count_collisions_per_checkpoint_and_added_method(tmp_path):
    f = _episodes(tmp_path / "e.csv", [("s100", 1), ("s100", 0), ("s200", 0), ("other", 1)])
    assert MOD["read_eval"](f) == [(100, 1, 2), (200, 0, 1)]
    assert MOD["read_eval"](f, "other", 300) == [(300, 1, 1)]
    lo, hi = MOD["wilson"](2, 100)
    assert 0.5 < lo < 2.0 < hi < 7.1  # Wilson's interval around 2 of 100


def test_writes_the_png_and_refuses_bad_input_with_status_2(tmp_path, capsys):
    curve = tmp_path / "curve.csv"
    curve.write_text("steps,collision_pct,collision_pct_lo,collision_pct_hi\n0,20,8,32\n100,4,-1.6,9.6\n")
    f = _episodes(tmp_path / "e.csv", [("s100", 0), ("s100", 1), ("end", 0)])
    out = tmp_path / "p.png"
    assert MOD["main"]([str(out), "--curve", f"val={curve}", "--eval", f"eval={f}",
                        "--add", f"200={f}:end"]) == 0
    assert out.stat().st_size > 0
    for argv in (["--add", f"5={f}:end"], ["--curve", "novalue"], []):
        with pytest.raises(SystemExit) as err:
            MOD["main"]([str(tmp_path / "q.png"), *argv])
        assert err.value.code == 2
        msg = capsys.readouterr().err
        assert msg.startswith("curve_vs_eval: ") and msg.count("\n") == 1
    assert not (tmp_path / "q.png").exists()


def test_tb_stretches_means_per_stretch_and_bad_run_is_status_2(tmp_path, capsys):
    mod = runpy.run_path(str(SCRIPT.parent / "tb_stretches.py"))
    series = [(0, 1.0), (99, 3.0), (100, 5.0), (250, 7.0)]
    assert mod["stretch_means"](series, 100) == {0: 2.0, 1: 5.0, 2: 7.0}
    assert mod["main"]([str(tmp_path / "none")]) == 2
    assert capsys.readouterr().err.startswith("tb_stretches: RUN: ")
