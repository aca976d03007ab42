"""``orr-nav conditions``: several evaluated conditions side by side, each against a baseline
(the paper's noise bars of Fig 5 and the scene gaps of Fig 6).

A condition is one evaluation directory (``episodes.csv``) or one value of a sweep directory
(``sweep.json`` and its ``values/<k>/episodes.csv``, or its ``sweep.csv`` where those are not
kept: a sweep's files copied into ``docs/results``). Every condition is compared, method by
method, with a baseline: the first condition (the noise-free run the noise figure measures
drops from), or, with ``match_values``, the first input's condition at the same value (a
sweep of ``robot.pid_kp`` per scene, each scene against the reference scene with the same
gain). The difference of the means comes with Welch's 95% interval and p-value
(``stats.difference_ci``); the written files are ``conditions.csv``, ``summary.json``,
``summary.md`` and ``conditions.png`` (grouped bars with 95% intervals).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import read_episodes
from orr_drake.evaluation.report import METRICS, ci_cell, format_p, json_safe, plotted_interval
from orr_drake.evaluation.stats import difference_ci, mean_ci
from orr_drake.evaluation.sweep import sweep_value_rows
from orr_drake.fileio import atomic_write_text, write_json_atomic

#: The metrics compared (key in ``report.METRICS``, axis label).
CONDITION_METRICS = (("success_pct", "success %"), ("collision_pct", "collision %"),
                     ("nav_time_s", "nav time (s)"),
                     ("tracking_v_cms", "velocity tracking error (cm/s RMS)"),
                     ("tracking_w_mrads", "yaw-rate tracking error (mrad/s RMS)"),
                     ("slip_v_cms", "wheel slip, linear (cm/s RMS)"),
                     ("slip_w_mrads", "wheel slip, yaw (mrad/s RMS)"))


@dataclass
class Condition:
    """One evaluated condition: its label, the input it came from, the sweep value (None for
    an evaluation directory) and its episode rows."""

    label: str
    source: str
    value: Any
    rows: list[dict[str, Any]]


def parse_input(text: str) -> tuple[str, Path]:
    """``LABEL=DIR`` or ``DIR`` (labelled by the directory's name)."""
    label, sep, path = text.partition("=")
    if not sep:
        label, path = Path(text).name or text, text
    if not label or not path:
        raise OrrError(f"conditions: '{text}': expected DIR or LABEL=DIR")
    return label, Path(path)


def load_conditions(inputs: list[tuple[str, Path]]) -> list[Condition]:
    """The conditions of each input, in order (a sweep gives one per value)."""
    out: list[Condition] = []
    for label, where in inputs:
        meta_path = where / "sweep.json"
        if meta_path.is_file():
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
            for v, rows in zip(meta["values"], sweep_value_rows(where, meta["values"]), strict=True):
                # The field's last name is enough beside the label (the summary names the field).
                name = str(meta["param"]).rsplit(".", 1)[-1]
                out.append(Condition(f"{label} {name}={json.dumps(v)}", label, v, rows))
        elif (where / "episodes.csv").is_file():
            out.append(Condition(label, label, None, read_episodes(where / "episodes.csv")))
        else:
            raise OrrError(f"{where}: neither a sweep directory (sweep.json) nor an evaluation "
                           "directory (episodes.csv)")
    return out


def _baselines(conditions: list[Condition], match_values: bool) -> list[Condition]:
    if not match_values:
        return [conditions[0]] * len(conditions)
    reference = {json.dumps(c.value): c for c in conditions if c.source == conditions[0].source}
    out = []
    for c in conditions:
        if c.value is None or json.dumps(c.value) not in reference:
            raise OrrError(f"conditions: --match-values: '{c.label}' has no condition of the same value "
                           f"in the first input '{conditions[0].source}' (every input must be a sweep "
                           "over the same values)")
        out.append(reference[json.dumps(c.value)])
    return out


def compare_conditions(conditions: list[Condition], match_values: bool = False) -> dict[str, Any]:
    """Per condition and method: each metric's mean with its 95% interval and its difference
    from the baseline condition (``difference_ci``; None for the baseline itself)."""
    if not conditions:
        raise OrrError("conditions: expected at least one input directory")
    columns = {key: (col, scale, succ) for key, col, scale, succ in METRICS}
    methods: list[str] = []
    for c in conditions:
        methods += [m for m in dict.fromkeys(r["method"] for r in c.rows) if m not in methods]

    def values(c: Condition, method: str, key: str) -> list[float]:
        col, scale, succ = columns[key]
        return [float(r[col]) * scale for r in c.rows if r["method"] == method and r.get(col) is not None
                and (not succ or r.get("success"))]

    table = []
    for c, base in zip(conditions, _baselines(conditions, match_values), strict=True):
        entry: dict[str, Any] = {"label": c.label, "source": c.source, "value": c.value,
                                 "baseline": base.label, "methods": {}}
        for m in methods:
            if not any(r["method"] == m for r in c.rows):
                continue
            stats = {}
            for key, _ in CONDITION_METRICS:
                stats[key] = {"stats": mean_ci(values(c, m, key)),
                              "vs_baseline": None if base is c else difference_ci(values(c, m, key),
                                                                                 values(base, m, key))}
            entry["methods"][m] = stats
        table.append(entry)
    return {"methods": methods, "match_values": match_values, "conditions": table}


def _swept_field(where: Path) -> str | None:
    """The field a sweep directory swept (None for an evaluation directory)."""
    meta = where / "sweep.json"
    return str(json.loads(meta.read_text(encoding="utf-8"))["param"]) if meta.is_file() else None


def write_conditions_report(inputs: list[tuple[str, Path]], out_dir: str | Path,
                            match_values: bool = False) -> dict[str, Any]:
    """Compare the inputs' conditions and write ``conditions.csv``, ``summary.json``,
    ``summary.md`` and ``conditions.png`` into ``out_dir``."""
    summary = compare_conditions(load_conditions(inputs), match_values)
    summary["inputs"] = [[label, str(path), _swept_field(path)] for label, path in inputs]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(("condition", "method", "metric", "mean", "lo", "hi", "n", "baseline", "diff", "diff_lo",
                "diff_hi", "p"))
    for entry in summary["conditions"]:
        for m, metrics in entry["methods"].items():
            for key, s in metrics.items():
                d = s["vs_baseline"] or {}
                st = s["stats"]
                w.writerow((entry["label"], m, key, st["mean"], st["lo"], st["hi"], st["n"],
                            entry["baseline"], d.get("diff", ""), d.get("lo", ""), d.get("hi", ""),
                            d.get("p", "")))
    atomic_write_text(out / "conditions.csv", buf.getvalue())
    write_json_atomic(out / "summary.json", json_safe(summary))
    atomic_write_text(out / "summary.md", _markdown(summary))
    plot_conditions(summary, out / "conditions.png")
    return summary


def _markdown(summary: dict[str, Any]) -> str:
    base = ("the first input's condition of the same value" if summary["match_values"]
            else f"the first condition ({summary['conditions'][0]['label']})")
    lines = ["# Conditions", "",
             "Inputs: " + ", ".join(f"{label} = `{path}`" + (f" (a sweep of `{field}`)" if field else "")
                                    for label, path, field in summary["inputs"]) + ".",
             f"Each cell: mean ± the 95% confidence half-width; below it the difference from {base} "
             "(condition − baseline, Welch's t) and its p-value.", ""]
    for key, label in CONDITION_METRICS:
        lines += [f"## {label}", "", "| condition | " + " | ".join(summary["methods"]) + " |",
                  "|---|" + "---|" * len(summary["methods"])]
        for entry in summary["conditions"]:
            cells = []
            for m in summary["methods"]:
                s = entry["methods"].get(m, {}).get(key)
                if s is None:
                    cells.append("–")
                    continue
                d = s["vs_baseline"]
                shown = d is not None and not math.isnan(d["diff"])
                extra = f" ({d['diff']:+.1f}, p {format_p(d['p'])})" if shown else ""
                cells.append(ci_cell(s["stats"]) + extra)
            lines.append(f"| {entry['label']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plot_conditions(summary: dict[str, Any], path: Path) -> None:
    """Success and collision per condition (a bar per method, 95% intervals) and the success
    difference from the baseline with Welch's 95% interval."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    conds = summary["conditions"]
    methods = summary["methods"]
    x = np.arange(len(conds))
    width = 0.8 / max(len(methods), 1)
    panels = (("success_pct", "success %", False), ("collision_pct", "collision %", False),
              ("success_pct", "success change from baseline (points)", True))
    # Panels stacked: a row of several conditions × methods grows wide, not tall.
    fig, axes = plt.subplots(len(panels), 1, figsize=(max(8.0, 1.1 * len(conds) + 2.0), 3.0 * len(panels)),
                             sharex=True)
    for ax, (key, label, change) in zip(axes, panels, strict=True):
        for j, m in enumerate(methods):
            mean, lo, hi = [], [], []
            for entry in conds:
                s = entry["methods"].get(m, {}).get(key)
                d = None if s is None else (s["vs_baseline"] if change else
                                            {"diff": s["stats"]["mean"], "lo": s["stats"]["lo"],
                                             "hi": s["stats"]["hi"]})
                mean.append(np.nan if d is None else d["diff"])
                lo.append(np.nan if d is None else d["lo"])
                hi.append(np.nan if d is None else d["hi"])
            mean_a, lo_a, hi_a = (np.asarray(a, dtype=float) for a in (mean, lo, hi))
            if not change:
                lo_a, hi_a = plotted_interval(key, lo_a, hi_a)
            err = np.nan_to_num(np.vstack([mean_a - lo_a, hi_a - mean_a]))
            ax.bar(x + j * width, mean_a, width, yerr=err, capsize=2, label=m)
        ax.set_xticks(x + 0.4 - width / 2)
        if change:
            ax.axhline(0.0, color="black", lw=0.8)
        else:
            ax.set_ylim(0, 105)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3, axis="y")
    axes[-1].set_xticklabels([e["label"] for e in conds], rotation=30, ha="right", fontsize=8)
    handles, names = axes[0].get_legend_handles_labels()
    axes[0].legend(handles, names, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


__all__ = ["CONDITION_METRICS", "Condition", "compare_conditions", "load_conditions", "parse_input",
           "write_conditions_report"]
