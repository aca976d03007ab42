"""The fault-soak table of docs/results/fault_soak/README.md: the same seeds with and without
the fault profile, per scene and method, from the committed episodes files.

    python benchmarks/fault_soak_table.py

The rows without faults of the two Table 1 scenes are Table 1's recording at the time of the
soak (commit 99fc07a: each Table 1 rerun overwrites ``docs/results/eval_full/``), read from
git, so the table stays the one the page reports.
"""

from __future__ import annotations

import csv
import io
import subprocess
from pathlib import Path

from fault_soak_by_kind import with_without  # the same directory

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
SCENES = ("indoor_dynamic", "outdoor_semistructured", "corridor", "office", "campus", "cooperative")


SOAK_COMMIT = "99fc07a"  # Table 1 as recorded when the soak ran


def load(name: str) -> list[dict[str, str]]:
    with (RESULTS / name).open(newline="") as f:
        return list(csv.DictReader(f))


def load_at(commit: str, name: str) -> list[dict[str, str]]:
    """``docs/results/NAME`` as committed at ``commit``."""
    text = subprocess.run(["git", "show", f"{commit}:docs/results/{name}"], cwd=RESULTS, check=True,
                          capture_output=True, text=True).stdout
    return list(csv.DictReader(io.StringIO(text)))


def main() -> None:
    clean = (load_at(SOAK_COMMIT, "eval_full/episodes.csv")
             + load("fault_soak/clean_other_scenes_classical.csv"))
    clean = [r for r in clean if int(r["seed"]) < 10 and r["method"] in ("classical", "orr")]
    faulty = [r for name in ("faults_indoor_outdoor_classical", "faults_indoor_outdoor_orr",
                             "faults_other_scenes_classical") for r in load(f"fault_soak/{name}.csv")]
    print("| scene | method | n | success % without → with faults | collision % without → with "
          "| Tukey p (success, collision) |")
    print("|---|---|---|---|---|---|")
    for scene in SCENES:
        for method in ("classical", "orr"):
            a = [r for r in clean if r["scenario"] == scene and r["method"] == method]
            b = [r for r in faulty if r["scenario"] == scene and r["method"] == method]
            if not b:
                continue
            print(with_without(scene, method, a, b, digits=0))
    print(f"\n{len(faulty)} episodes with faults, {sum(int(r['collision']) for r in faulty)} collisions")


if __name__ == "__main__":
    main()
