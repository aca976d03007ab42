"""Two methods of one evaluation compared seed by seed: success and collision rates, Welch's
test on the two groups (what Tukey's HSD gives for two methods) and McNemar's exact test on
the seeds where the outcomes differ (``evaluation.stats.mcnemar_exact``).

    python benchmarks/paired_outcomes.py docs/results/table1_orr_floor/episodes.csv \
        orr_floor_raw orr_dagger_raw
    python benchmarks/paired_outcomes.py FILE A B --scenario indoor_dynamic
    python benchmarks/paired_outcomes.py runs/t2_gcn/episodes.csv gcn_raw orr_floor_raw \
        --b-file docs/results/table1_orr_floor/episodes.csv     # B from another recording

Prints one Markdown row per scenario and outcome. Exit status 2 with one line when a file,
scenario or method is not there.
"""

from __future__ import annotations

import argparse
import sys

from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import read_episodes
from orr_drake.evaluation.stats import difference_ci, mcnemar_exact


def paired_rows(rows: list[dict], a: str, b: str, scenario: str | None = None) -> list[str]:
    """The Markdown rows of ``a`` against ``b`` on their common seeds, per scenario."""
    scenarios = sorted({r["scenario"] for r in rows}) if scenario is None else [scenario]
    out = []
    for scene in scenarios:
        by = {m: {r["seed"]: r for r in rows if r["scenario"] == scene and r["method"] == m} for m in (a, b)}
        for m in (a, b):
            if not by[m]:
                raise OrrError(f"no episodes of method '{m}' in scenario '{scene}'")
        seeds = sorted(set(by[a]) & set(by[b]))
        for key in ("success", "collision"):
            x = [bool(by[a][s][key]) for s in seeds]
            y = [bool(by[b][s][key]) for s in seeds]
            welch = difference_ci([float(v) for v in x], [float(v) for v in y])
            mc = mcnemar_exact(x, y)
            out.append(f"| {scene} | {key} | {len(seeds)} | {100 * sum(x) / len(seeds):.0f} | "
                       f"{100 * sum(y) / len(seeds):.0f} | {100 * welch['diff']:+.0f} | {welch['p']:.3f} | "
                       f"{mc['a_only']} / {mc['b_only']} | {mc['p']:.3f} |")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("episodes", help="an episodes.csv of orr-nav evaluate")
    ap.add_argument("a", help="method label A")
    ap.add_argument("b", help="method label B")
    ap.add_argument("--scenario", default=None, help="one scenario (default: every one in the file)")
    ap.add_argument("--b-file", default=None,
                    help="read method B from this episodes.csv instead (two recordings on the same seeds)")
    args = ap.parse_args(argv)
    try:
        rows = read_episodes(args.episodes)
        if args.b_file:
            if args.a == args.b:
                raise OrrError("with --b-file, A and B need different labels")
            rows = [r for r in rows if r["method"] == args.a] + [
                r for r in read_episodes(args.b_file) if r["method"] == args.b]
        rows = paired_rows(rows, args.a, args.b, args.scenario)
    except OrrError as e:
        print(f"paired_outcomes: {args.episodes}: {e}", file=sys.stderr)
        return 2
    print(f"| scenario | outcome | seeds | {args.a} % | {args.b} % | diff | Welch p | "
          f"seeds only {args.a} / only {args.b} | McNemar p |")
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
