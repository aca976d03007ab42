"""Means of a training run's TensorBoard scalars over stretches of env steps.

    python benchmarks/tb_stretches.py RUN [--every 100000] [--tags TAG,TAG,...]

Reads every event file under ``RUN/tb`` (``evaluation.curve.tb_scalars``) and prints a
Markdown table: one row per tag, one column per stretch ``[k · every, (k + 1) · every)``.
Used for the drift analysis in docs/results/scan_encoding/.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orr_drake.evaluation.curve import tb_scalars

DEFAULT_TAGS = ("train/approx_kl", "train/clip_fraction", "train/learning_rate", "train/imitation_coef",
                "train/imitation_loss", "train/explained_variance", "train/entropy_loss",
                "rollout/success_rate")


def stretch_means(series: list[tuple[int, float]], every: int) -> dict[int, float]:
    """Mean value per stretch index ``steps // every``."""
    sums: dict[int, list[float]] = {}
    for steps, value in series:
        acc = sums.setdefault(steps // every, [0.0, 0.0])
        acc[0] += value
        acc[1] += 1.0
    return {k: total / n for k, (total, n) in sorted(sums.items())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="a training run directory (with tb/)")
    ap.add_argument("--every", type=int, default=100_000, help="env steps per stretch")
    ap.add_argument("--tags", default=",".join(DEFAULT_TAGS), help="comma-separated scalar tags")
    args = ap.parse_args(argv)
    tb = Path(args.run) / "tb"
    if not tb.is_dir() or args.every < 1:
        print(f"tb_stretches: RUN: expected a run directory with tb/ and --every >= 1, got "
              f"'{args.run}', {args.every}", file=sys.stderr)
        return 2
    tags = [t for t in args.tags.split(",") if t]
    means = {tag: stretch_means(tb_scalars(tb, tag), args.every) for tag in tags}
    stretches = sorted({k for m in means.values() for k in m})
    print("| tag | " + " | ".join(f"{k * args.every // 1000}k–" for k in stretches) + " |")
    print("|---|" + "---|" * len(stretches))
    for tag in tags:
        print(f"| {tag} | " + " | ".join(f"{means[tag][k]:.4g}" if k in means[tag] else "–"
                                         for k in stretches) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
