"""A sweep's values compared seed by seed on per-episode figures: each value against the
first, per method, the paired difference of the means with its 95% interval and the paired
t-test's p-value (every value runs the same seeds, so the layout and the noise cancel).

    python benchmarks/paired_values.py docs/results/figures/fig6_sim_to_real/campus \
        --metrics tracking_v_rms,tracking_w_rms,slip_v_rms,slip_w_rms

For Fig 6: on one scene the friction-adapted PID gain (`robot.pid_kp` 0) against the fixed
one (1.5), where success cannot separate them. Reads the sweep's per-value
``episodes.csv`` or, for a sweep copied without them, its ``sweep.csv``. Prints one Markdown
row per method, metric and value; episodes missing a figure on either side are left out
of that pair. Exit status 2 with one line for a missing sweep or an unknown column.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from scipy import stats

from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import COLUMNS
from orr_drake.evaluation.stats import mean_ci
from orr_drake.evaluation.sweep import sweep_value_rows


def paired_differences(first: list[dict], other: list[dict], method: str, column: str) -> dict[str, float]:
    """Mean of ``other − first`` over the seeds both have a value for, its 95% t interval,
    the paired t-test's p and the number of pairs (NaN figures with fewer than two)."""
    a = {r["seed"]: r[column] for r in first if r["method"] == method and r.get(column) is not None}
    b = {r["seed"]: r[column] for r in other if r["method"] == method and r.get(column) is not None}
    seeds = sorted(set(a) & set(b))
    d = [float(b[s]) - float(a[s]) for s in seeds]
    n = len(d)
    if n < 2:
        return {"n": n, "diff": math.nan, "lo": math.nan, "hi": math.nan, "p": math.nan}
    ci = mean_ci(d)  # the paired t interval is the one-sample interval of the differences
    same = ci["lo"] == ci["hi"]
    p = 1.0 if same else float(stats.ttest_1samp(d, 0.0).pvalue)
    return {"n": n, "diff": ci["mean"], "lo": ci["lo"], "hi": ci["hi"], "p": p}


def _figures(rows: list[dict], method: str, column: str) -> list[float]:
    return [float(r[column]) for r in rows if r["method"] == method and r.get(column) is not None]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", help="a sweep directory (sweep.json)")
    ap.add_argument("--metrics", default="tracking_v_rms,tracking_w_rms,slip_v_rms,slip_w_rms",
                    help="episodes.csv columns, comma-separated")
    args = ap.parse_args(argv)
    try:
        meta_path = Path(args.sweep) / "sweep.json"
        if not meta_path.is_file():
            raise OrrError(f"{meta_path}: no such file (not an orr-nav sweep directory)")
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
        metrics = [m for m in args.metrics.split(",") if m]
        unknown = [m for m in metrics if m not in COLUMNS]
        if unknown:
            raise OrrError(f"--metrics: unknown column(s) {', '.join(unknown)}; "
                           "expected episodes.csv columns")
        by_value = sweep_value_rows(Path(args.sweep), meta["values"])
    except OrrError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    values = meta["values"]
    methods = [m["label"] for m in meta["methods"]]
    print(f"`{meta['param']}`: each value against {json.dumps(values[0])}, paired by seed "
          f"({meta['scenario']}, {meta['episodes']} episodes from seed {meta['seed']})\n")
    print(f"| method | metric | {meta['param']} | pairs | first | this | difference (95% CI) | paired t p |")
    print("|---|---|---|---|---|---|---|---|")
    for method in methods:
        for column in metrics:
            base = _figures(by_value[0], method, column)
            for v, rows in zip(values[1:], by_value[1:], strict=True):
                mine = _figures(rows, method, column)
                d = paired_differences(by_value[0], rows, method, column)
                first = sum(base) / len(base) if base else math.nan
                this = sum(mine) / len(mine) if mine else math.nan
                p = "–" if math.isnan(d["p"]) else ("< 0.001" if d["p"] < 1e-3 else f"{d['p']:.3f}")
                print(f"| {method} | {column} | {json.dumps(v)} | {d['n']} | {first:.4g} | {this:.4g} | "
                      f"{d['diff']:+.3g} ({d['lo']:+.3g} to {d['hi']:+.3g}) | {p} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
