"""Collision % against training steps: learning curves on the validation seeds beside the same
checkpoints evaluated on the evaluation seeds.

    python benchmarks/curve_vs_eval.py OUT.png --curve LABEL=RUN/curve_orr_raw/curve.csv ... \
        [--eval LABEL=EPISODES.csv ...] [--add STEPS=EPISODES.csv:METHOD ...] [--title TEXT]

``--curve``: a ``curve.csv`` of ``orr-nav curve`` (its ``collision_pct`` column, 95% band).
``--eval``: an ``episodes.csv`` whose methods are named ``s<steps>`` (one per checkpoint,
e.g. ``s608256=orr_raw:RUN/curve_orr_raw/policies/608256.pt``), plotted as points with their
Wilson 95% intervals; ``--add`` puts one more point on the last ``--eval`` series (a
checkpoint evaluated elsewhere under another name, e.g. the run's final ``policy.pt``). Used
for docs/results/scan_encoding/.
"""

from __future__ import annotations

import argparse
import csv
import math
import re
import sys
from pathlib import Path
from typing import NoReturn


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of ``k`` of ``n``, in percent."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return 100 * (centre - half), 100 * (centre + half)


def read_curve(path: Path) -> tuple[list[int], list[float], list[float], list[float]]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    steps = [int(r["steps"]) for r in rows]
    return (steps, [float(r["collision_pct"]) for r in rows],
            [max(0.0, float(r["collision_pct_lo"])) for r in rows],
            [min(100.0, float(r["collision_pct_hi"])) for r in rows])


def read_eval(path: Path, only: str | None = None, steps: int = 0) -> list[tuple[int, int, int]]:
    """``(steps, collisions, episodes)`` per ``s<steps>`` method of an episodes.csv (or, with
    ``only``, that one method's at ``steps``)."""
    counts: dict[int, list[int]] = {}
    with path.open() as f:
        for r in csv.DictReader(f):
            m = re.fullmatch(r"s(\d+)", r["method"])
            key = (steps if r["method"] == only else None) if only is not None else (
                int(m.group(1)) if m else None)
            if key is not None:
                c = counts.setdefault(key, [0, 0])
                c[0] += int(r["collision"])
                c[1] += 1
    return [(s, k, n) for s, (k, n) in sorted(counts.items())]


def _fail(message: str) -> NoReturn:
    print(f"curve_vs_eval: {message}", file=sys.stderr)
    raise SystemExit(2)


def _pair(text: str, flag: str) -> tuple[str, Path]:
    label, sep, path = text.partition("=")
    if not sep or not label or not Path(path).is_file():
        _fail(f"{flag}: expected LABEL=PATH of an existing file, got '{text}'")
    return label, Path(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="the PNG to write")
    ap.add_argument("--curve", action="append", default=[], help="LABEL=curve.csv (repeatable)")
    ap.add_argument("--eval", action="append", default=[], help="LABEL=episodes.csv with s<steps> methods")
    ap.add_argument("--add", action="append", default=[], help="STEPS=episodes.csv:METHOD (repeatable)")
    ap.add_argument("--title", default="policy alone: collision % against PPO steps")
    args = ap.parse_args(argv)
    curves = [_pair(c, "--curve") for c in args.curve]
    evals = [_pair(e, "--eval") for e in args.eval]
    extra: list[tuple[int, Path, str]] = []
    for a in args.add:
        steps, _, rest = a.partition("=")
        path, _, method = rest.rpartition(":")
        if not steps.isdigit() or not method or not Path(path).is_file() or not evals:
            _fail(f"--add: expected STEPS=EPISODES.csv:METHOD after an --eval, got '{a}'")
        extra.append((int(steps), Path(path), method))
    if not curves and not evals:
        _fail("give at least one --curve or --eval")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.2))
    for label, path in curves:
        steps, mean, lo, hi = read_curve(path)
        ax.plot(steps, mean, marker="o", ms=3, label=label)
        ax.fill_between(steps, lo, hi, alpha=0.12)
    for i, (label, path) in enumerate(evals):
        pts = read_eval(path)
        if i == len(evals) - 1:
            for steps, p, method in extra:
                pts += read_eval(p, method, steps)
        xs = [s for s, _, _ in pts]
        ys = [100 * k / n for _, k, n in pts]
        ci = [wilson(k, n) for _, k, n in pts]
        below = [y - c[0] for y, c in zip(ys, ci, strict=True)]
        above = [c[1] - y for y, c in zip(ys, ci, strict=True)]
        ax.errorbar(xs, ys, yerr=[below, above], fmt="s", ms=5, capsize=3, label=label)
    ax.axhline(5.0, color="grey", lw=0.8, ls="--")
    ax.text(ax.get_xlim()[0], 5.5, "target 5%", color="grey", fontsize=8)
    ax.set_xlabel("PPO steps")
    ax.set_ylabel("collision % (95% interval)")
    ax.set_ylim(0, 50)
    ax.grid(alpha=0.3)
    ax.set_title(args.title, fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(args.out, dpi=130)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
