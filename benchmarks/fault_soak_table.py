"""The fault-soak table of docs/results/fault_soak/README.md: the same seeds with and without
the fault profile, per scene and method, from the committed episodes files.

    python benchmarks/fault_soak_table.py
"""

from __future__ import annotations

import csv
from pathlib import Path

from orr_drake.evaluation.stats import compare_methods, mean_ci

RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results"
SCENES = ("indoor_dynamic", "outdoor_semistructured", "corridor", "office", "campus", "cooperative")


def load(name: str) -> list[dict[str, str]]:
    with (RESULTS / name).open(newline="") as f:
        return list(csv.DictReader(f))


def pct(rows: list[dict[str, str]], key: str) -> str:
    ci = mean_ci([100.0 * int(r[key]) for r in rows])
    half = ci["hi"] - ci["mean"] if ci["hi"] == ci["hi"] else 0.0
    return f"{ci['mean']:.0f} ± {half:.0f}"


def main() -> None:
    clean = load("eval_full/episodes.csv") + load("fault_soak/clean_other_scenes_classical.csv")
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
            ps = []
            for key in ("success", "collision"):
                tukey = compare_methods({"clean": [int(r[key]) for r in a],
                                         "faults": [int(r[key]) for r in b]}).get("tukey", {})
                p = next(iter(tukey.values()))["p"] if tukey else float("nan")
                ps.append("–" if p != p else f"{p:.2f}")
            print(f"| {scene} | {method} | {len(b)} | {pct(a, 'success')} → {pct(b, 'success')} | "
                  f"{pct(a, 'collision')} → {pct(b, 'collision')} | {ps[0]}, {ps[1]} |")
    print(f"\n{len(faulty)} episodes with faults, {sum(int(r['collision']) for r in faulty)} collisions")


if __name__ == "__main__":
    main()
