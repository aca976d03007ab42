"""Several recordings on the same seeds as one ``episodes.csv``, so that ``orr-nav report DIR
--lines`` can read variants evaluated at different times (for instance Table 2's λ_r rows: the
new λ_r 0.1 and 0.7 evaluations beside the λ_r 0.4 rows Table 1 and Table 2 already hold).

    python benchmarks/join_episodes.py OUT.csv runs/a/episodes.csv \\
        "docs/results/eval_full/episodes.csv:indoor_dynamic:orr=l0.4"

Each input is ``FILE`` (every row) or ``FILE:SCENARIO:METHOD=LABEL`` (that scenario's rows of
that method, relabelled). Rows keep every other cell as recorded; the output is written
atomically in the evaluation's own format (``evaluation.harness.rows_to_csv``). Exit status 2
with one line when an input is missing or malformed, selects no row, or two inputs give the
same (scenario, method, seed).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import COLUMNS, read_episodes, rows_to_csv
from orr_drake.fileio import atomic_write_text


def selected_rows(spec: str) -> list[dict]:
    """The rows an input ``FILE`` or ``FILE:SCENARIO:METHOD=LABEL`` names."""
    parts = spec.split(":")
    if len(parts) == 1:
        return read_episodes(parts[0], text_columns=COLUMNS)
    if len(parts) != 3 or parts[2].count("=") != 1 or not all(parts[2].split("=")):
        raise OrrError(f"'{spec}': expected FILE or FILE:SCENARIO:METHOD=LABEL")
    path, scenario, (method, label) = parts[0], parts[1], parts[2].split("=")
    rows = [dict(r, method=label) for r in read_episodes(path, text_columns=COLUMNS)
            if r["scenario"] == scenario and r["method"] == method]
    if not rows:
        raise OrrError(f"{path}: no episodes of method '{method}' in scenario '{scenario}'")
    return rows


def join(specs: list[str]) -> list[dict]:
    """Every input's rows, in order; a (scenario, method, seed) given twice is an error."""
    out, seen = [], {}
    for spec in specs:
        for row in selected_rows(spec):
            key = (row["scenario"], row["method"], row["seed"])
            if key in seen:
                raise OrrError(f"'{spec}': {key[1]} seed {key[2]} in {key[0]} is also in '{seen[key]}'")
            missing = [c for c in COLUMNS if c not in row]
            if missing:
                raise OrrError(f"'{spec}': missing columns {', '.join(missing)}")
            seen[key] = spec
            out.append(row)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="the episodes.csv to write")
    ap.add_argument("inputs", nargs="+", help="FILE or FILE:SCENARIO:METHOD=LABEL")
    args = ap.parse_args(argv)
    try:
        rows = join(args.inputs)
    except OrrError as e:
        print(f"join_episodes: {e}", file=sys.stderr)
        return 2
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, rows_to_csv(rows))
    print(f"wrote {len(rows)} rows to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
