"""The index table of ``docs/results/learning_curves/README.md``, rebuilt from the copied
curve files: one row per ``*_summary.md`` (which names its run, method and scene) with the
matching ``*_curve.csv`` (first and last point's success and collision %).

    python benchmarks/curve_index.py docs/results/learning_curves            # print the table
    python benchmarks/curve_index.py docs/results/learning_curves --write    # replace it in README.md

``--write`` replaces the table under the README's first heading (everything from the
``| run |`` header line to the first line that is not a table row) and writes atomically.
Exit status 2 with one line when a directory, summary or CSV is not as expected.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
from pathlib import Path

from orr_drake.errors import OrrError
from orr_drake.fileio import atomic_write_text

HEADER = ["| run | method | points | success: first → last | collision: first → last |",
          "|---|---|---|---|---|"]
SCENE_ORDER = ("indoor_dynamic", "outdoor_semistructured")
RUN_LINE = re.compile(r"Run `models/runs/(?P<run>[^`]+)`, method `(?P<method>[^`]+)` on (?P<scene>[\w.-]+):")


def _row(summary: Path) -> tuple[tuple, str]:
    match = RUN_LINE.search(summary.read_text())
    if match is None:
        raise OrrError(f"{summary}: no line 'Run `models/runs/RUN`, method `M` on SCENE:'")
    run, method, scene = match["run"], match["method"], match["scene"]
    stem = summary.name.removesuffix("_summary.md")
    table = summary.with_name(f"{stem}_curve.csv")
    if not table.is_file():
        raise OrrError(f"{summary}: no curve file '{table.name}' beside it")
    with table.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or not {"steps", "success_pct", "collision_pct"} <= set(rows[0]):
        raise OrrError(f"{table}: expected columns steps, success_pct, collision_pct and at least one row")
    first, last = rows[0], rows[-1]

    def pct(r: dict, key: str) -> str:
        return f"{float(r[key]):.0f}"

    link = f"[`{run}`](../../../models/runs/{run}/RUN.md)"
    files = f"[png]({stem}_curve.png), [table]({summary.name})"
    text = (f"| {link} | `{method}` ({files}) | {len(rows)} ({int(first['steps']):,} → "
            f"{int(last['steps']):,} steps) | {pct(first, 'success_pct')} → {pct(last, 'success_pct')} | "
            f"{pct(first, 'collision_pct')} → {pct(last, 'collision_pct')} |")
    order = SCENE_ORDER.index(scene) if scene in SCENE_ORDER else len(SCENE_ORDER)
    return (order, scene, stem), text


def index_table(directory: Path) -> list[str]:
    """The table's lines for the curve files in ``directory``."""
    if not directory.is_dir():
        raise OrrError(f"{directory}: not a directory")
    rows = sorted(_row(p) for p in directory.glob("*_summary.md"))
    if not rows:
        raise OrrError(f"{directory}: no *_summary.md curve files")
    return HEADER + [text for _, text in rows]


def replace_table(readme: str, table: list[str]) -> str:
    """``readme`` with its curve table (from the ``| run |`` header to the table's end) replaced."""
    lines = readme.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.startswith("| run | method |"))
    except StopIteration:
        raise OrrError("README.md: no table starting '| run | method |'") from None
    end = start
    while end < len(lines) and lines[end].startswith("|"):
        end += 1
    return "\n".join(lines[:start] + table + lines[end:]) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("directory", type=Path)
    ap.add_argument("--write", action="store_true", help="replace the table in DIRECTORY/README.md")
    args = ap.parse_args(argv)
    try:
        table = index_table(args.directory)
        if args.write:
            readme = args.directory / "README.md"
            if not readme.is_file():
                raise OrrError(f"{readme}: no such file")
            atomic_write_text(readme, replace_table(readme.read_text(), table))
        else:
            print("\n".join(table))
    except OrrError as e:
        print(f"curve_index: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
