"""Recorded trajectories: a few episodes of the published Table 1 rerun cell for cell.

``docs/results/eval_full/episodes.csv`` holds the evaluation that README's Table 1 reports,
with each episode's SHA-256 trajectory hash. Here the shortest episode of every
(scene, method) pair in that file is run again and every column but the ``wall_*`` ones
must match the recorded text exactly. A change of behaviour therefore fails here until the
published evaluation is rerun and committed with it: a deliberate, reviewed update, not a
silent drift. (Determinism tests elsewhere compare a run with another run of the same code.)

Bit-for-bit replay holds only on machines whose floating-point kernels agree with the
recording machine's (numpy picks its float64 sin/cos/exp/arctan2 kernels by CPU: AVX2 and
AVX-512 differ in the last bit, and an episode grows that into another trajectory). The
recording stores ``provenance.numerics_fingerprint()`` in ``summary.json``; elsewhere these
tests skip, saying so, and the same-machine determinism tests still hold.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from orr_drake.evaluation.harness import WALL_COLUMNS, MethodSpec, format_cell, run_one
from orr_drake.provenance import numerics_fingerprint

RECORDED = Path(__file__).resolve().parents[1] / "docs" / "results" / "eval_full" / "episodes.csv"
RECORDED_ON = json.loads((RECORDED.parent / "summary.json").read_text())["meta"].get("numerics")


def shortest_rows() -> list[dict[str, str]]:
    """The recorded row with the fewest steps for each (scenario, method), in file order."""
    with RECORDED.open(newline="") as f:
        rows = list(csv.DictReader(f))
    best: dict[tuple[str, str], dict[str, str]] = {}
    for r in rows:
        key = (r["scenario"], r["method"])
        if key not in best or int(r["steps"]) < int(best[key]["steps"]):
            best[key] = r
    return list(best.values())


ROWS = shortest_rows()


def test_every_scene_and_method_is_covered() -> None:
    assert {r["method"] for r in ROWS} == {"orr", "no_orr", "ppo", "dqn_slam", "classical"}
    assert {r["scenario"] for r in ROWS} == {"indoor_dynamic", "outdoor_semistructured"}


@pytest.mark.parametrize("row", ROWS, ids=[f"{r['scenario']}-{r['method']}-seed{r['seed']}" for r in ROWS])
def test_recorded_episode_is_reproduced_cell_for_cell(row: dict[str, str]) -> None:
    here = numerics_fingerprint()
    if RECORDED_ON != here:
        pytest.skip(f"{RECORDED.parent}: recorded where the float kernels give fingerprint {RECORDED_ON}, "
                    f"here {here}: replays agree there only to ~1e-8")
    got = run_one(row["scenario"], MethodSpec(row["method"], row["method"]), int(row["episode"]),
                  int(row["seed"]))
    diffs = [f"{c}: recorded {row[c]} != now {format_cell(got[c])}" for c in row
             if c not in WALL_COLUMNS and format_cell(got[c]) != row[c]]
    assert not diffs, "; ".join(diffs)
