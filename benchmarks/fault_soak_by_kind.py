"""The fault soak per fault kind (docs/results/fault_soak/): every built-in scene, `classical`
and `orr`, each fault kind alone, the same seeds with and without it.

    python benchmarks/fault_soak_by_kind.py run [--episodes 11] [--workers 1] [--out runs/soak_kinds]
    python benchmarks/fault_soak_by_kind.py table [--out runs/soak_kinds]

`run` calls `orr-nav evaluate` once per (fault kind or none, policy group), resumable (a
rerun reuses finished episodes). `orr` drives with the shipped outdoor policy on
`outdoor_semistructured` and `campus` and the indoor one elsewhere. `table` prints, per
fault kind and method, the success and collision rates with the fault against without it
(95% confidence half-widths, Tukey p between the two), and the collisions with static
obstacles during a LiDAR blackout.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import sys
from pathlib import Path

from orr_drake.evaluation.stats import compare_methods, mean_ci

#: One fault kind at a time, each strong enough to matter (windows in seconds).
KINDS: dict[str, list[str]] = {
    "none": [],
    "lidar_dropout": ["faults.lidar_dropout=0.1"],
    "lidar_blackout": ["faults.lidar_blackout=[[5, 10]]"],
    "detector_false_positive_rate": ["faults.detector_false_positive_rate=1.0"],
    "detector_blackout": ["faults.detector_blackout=[[5, 15]]"],
    "imu_blackout": ["faults.imu_blackout=[[5, 10]]"],
    "odometry_blackout": ["faults.odometry_blackout=[[5, 10]]"],
}
GROUPS = {
    "indoor": (["indoor_dynamic", "corridor", "office", "cooperative", "crowdnav_circle", "two_rooms_map"],
               "models/orr_indoor_dynamic/policy.pt"),
    "outdoor": (["outdoor_semistructured", "campus"], "models/orr_outdoor_semistructured/policy.pt"),
}
ROOT = Path(__file__).resolve().parents[1]


def run(out: Path, episodes: int, workers: int, seed: int) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for kind, sets in KINDS.items():
        for group, (scenes, policy) in GROUPS.items():
            target = out / f"{kind}_{group}"
            if (target / "episodes.csv").is_file():
                continue
            cmd = [sys.executable, "-m", "orr_drake", "evaluate", *scenes, "--methods",
                   f"classical,orr=orr:{policy}", "--episodes", str(episodes), "--seed", str(seed),
                   "--workers", str(workers), "--out", str(target), "--no-progress", "--resume"]
            for s in sets:
                cmd += ["--set", s]
            print(" ".join(cmd), flush=True)
            subprocess.run(cmd, check=True, cwd=ROOT, stdout=subprocess.DEVNULL)


def _rows(out: Path, kind: str) -> list[dict[str, str]]:
    rows = []
    for group in GROUPS:
        path = out / f"{kind}_{group}" / "episodes.csv"
        if path.is_file():
            with path.open(newline="") as f:
                rows += list(csv.DictReader(f))
    return rows


def pct(rows: list[dict[str, str]], key: str, digits: int = 1) -> str:
    """``mean ± 95% half-width`` of a 0/1 column, in percent."""
    ci = mean_ci([100.0 * int(r[key]) for r in rows])
    half = ci["hi"] - ci["mean"] if ci["hi"] == ci["hi"] else 0.0
    return f"{ci['mean']:.{digits}f} ± {half:.{digits}f}"


def with_without(label: str, method: str, clean: list[dict[str, str]], faulty: list[dict[str, str]],
                 digits: int = 1) -> str:
    """A table row: success and collision without → with the fault, and Tukey's p of each."""
    ps = []
    for key in ("success", "collision"):
        tukey = compare_methods({"clean": [int(r[key]) for r in clean],
                                 "fault": [int(r[key]) for r in faulty]}).get("tukey", {})
        p = next(iter(tukey.values()))["p"] if tukey else float("nan")
        ps.append("–" if p != p else f"{p:.2f}")
    return (f"| {label} | {method} | {len(faulty)} | {pct(clean, 'success', digits)} → "
            f"{pct(faulty, 'success', digits)} | {pct(clean, 'collision', digits)} → "
            f"{pct(faulty, 'collision', digits)} | {ps[0]}, {ps[1]} |")


def table(out: Path) -> None:
    clean = _rows(out, "none")
    print("| fault kind | method | episodes | success % without → with | collision % without → with "
          "| Tukey p (success, collision) |")
    print("|---|---|---|---|---|---|")
    total = crashes = 0
    for kind in KINDS:
        if kind == "none":
            continue
        faulty = _rows(out, kind)
        total += len(faulty)
        crashes += sum(int(r["collision"]) for r in faulty)
        for method in ("classical", "orr"):
            a = [r for r in clean if r["method"] == method]
            b = [r for r in faulty if r["method"] == method]
            if not b:
                continue
            print(with_without(kind, method, a, b))
    print(f"\n{total} episodes with one fault kind each, {crashes} collisions; {len(clean)} without faults")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("what", choices=("run", "table"))
    ap.add_argument("--out", default="runs/soak_kinds")
    ap.add_argument("--episodes", type=int, default=11)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    out = Path(args.out)
    if args.what == "run":
        run(out, args.episodes, args.workers, args.seed)
    table(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
