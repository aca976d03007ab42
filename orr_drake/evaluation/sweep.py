"""``orr-nav sweep``: one scenario field over a list of values, every method on the same seeds
at every value (the paper's density, noise, λ_r-style and control-frequency figures).

Each value runs as an ordinary evaluation in ``DIR/values/<k>/`` (``evaluate`` with the field
as an override, so ``--resume`` and durability come with it); the sweep then writes
``sweep.csv`` (every episode row with its ``value`` first), ``summary.json``, ``summary.md``
and ``sweep.png``: success and collision rates against the value, a line per method with its
95% confidence band for numeric values, grouped bars for categorical ones.
``orr-nav report DIR`` rebuilds the sweep files from the per-value results.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

from orr_drake.config import brief
from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import (
    COLUMNS,
    MethodSpec,
    check_episodes_and_seed,
    check_layouts,
    evaluate,
    read_episodes,
)
from orr_drake.evaluation.report import METRICS, ci_cell, format_p, json_safe, plotted_interval, summarize
from orr_drake.evaluation.stats import compare_methods
from orr_drake.fileio import atomic_write_text, write_json_atomic

#: The metrics the sweep tables and plots (key in ``summarize``'s output, axis label).
SWEEP_METRICS = (("success_pct", "success %"), ("collision_pct", "collision %"),
                 ("nav_time_s", "nav time (s)"), ("decision_ms", "decision (ms per tick, wall)"))


def sweep(scenario: str, field: str, values: list[Any], methods: list[MethodSpec], episodes: int, seed: int,
          out_dir: str | Path, workers: int | None = None, progress: bool = True, log: Any = print,
          resume: bool = False, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Evaluate ``methods`` on ``scenario`` at each of ``values`` of the dotted ``field``
    (episodes ``seed .. seed + episodes - 1`` at every value) and write the sweep files."""
    if not values:
        raise OrrError("--values: expected a comma-separated list of at least one value")
    check_episodes_and_seed(episodes, seed)
    if not isinstance(field, str) or not field or field in (overrides or {}):
        raise OrrError("--param: expected a dotted scenario field not also given with --set, "
                       f"got {brief(field)}")
    for v in values:  # every value must make a valid scenario and its layouts before anything runs
        try:
            check_layouts([scenario], {**(overrides or {}), field: v}, episodes, seed)
        except OrrError as e:
            raise OrrError(f"--values: {field} = {brief(v)}: {e}") from None
    out = Path(out_dir)
    meta = {"scenario": scenario, "param": field, "values": values, "episodes": episodes, "seed": seed,
            "methods": [m.__dict__ for m in methods], "overrides": dict(overrides or {})}
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "sweep.json", meta)
    for k, v in enumerate(values):
        where = out / "values" / str(k)
        wanted = {**(overrides or {}), field: v}
        if resume and _finished(where, wanted, episodes, seed):
            log(f"sweep {field} = {brief(v)} ({k + 1} of {len(values)}): finished before, reused")
            continue
        log(f"sweep {field} = {brief(v)} ({k + 1} of {len(values)})")
        evaluate([scenario], methods, episodes, seed, where, workers, progress, log, resume, overrides=wanted)
    return write_sweep_report(out)


def _finished(where: Path, overrides: dict[str, Any], episodes: int, seed: int) -> bool:
    """Whether the value in ``where`` completed with these overrides, episodes and seed."""
    summary = where / "summary.json"
    if not (where / "episodes.csv").is_file() or not summary.is_file():
        return False
    meta = json.loads(summary.read_text(encoding="utf-8")).get("meta", {})
    return (meta.get("overrides") == json.loads(json.dumps(overrides)) and meta.get("episodes") == episodes
            and meta.get("seed") == seed)


def sweep_value_rows(out: Path, values: list[Any]) -> list[list[dict[str, Any]]]:
    """Each value's episode rows of the sweep in ``out``: from ``values/<k>/episodes.csv``, or,
    for a sweep kept without those (its files copied into ``docs/results``), from its
    ``sweep.csv``."""
    if not (out / "values").is_dir() and (out / "sweep.csv").is_file():
        flat = read_episodes(out / "sweep.csv", text_columns=("value",))
        by_value = []
        for v in values:
            rows = [r for r in flat if r["value"] == json.dumps(v)]
            if not rows:
                raise OrrError(f"{out / 'sweep.csv'}: no episodes of value {brief(v)}")
            by_value.append(rows)
        return by_value
    by_value = []
    for k, v in enumerate(values):
        path = out / "values" / str(k) / "episodes.csv"
        if not path.is_file():
            raise OrrError(f"{path}: missing (the sweep stopped before value {brief(v)}; "
                           "rerun it with --resume)")
        by_value.append(read_episodes(path))
    return by_value


def write_sweep_report(out_dir: str | Path) -> dict[str, Any]:
    """(Re)build ``sweep.csv``, ``summary.json``, ``summary.md`` and ``sweep.png`` of a sweep
    directory from ``sweep.json`` and each value's ``episodes.csv``; a sweep kept without its
    per-value directories (its files copied into ``docs/results``) is rebuilt from its
    ``sweep.csv``, which is then left as it is."""
    out = Path(out_dir)
    meta_path = out / "sweep.json"
    if not meta_path.is_file():
        raise OrrError(f"{meta_path}: no such file (not an orr-nav sweep directory)")
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    values = meta["values"]
    rows_by_value = sweep_value_rows(out, values)
    per_value = [summarize(rows) for rows in rows_by_value]
    if (out / "values").is_dir():
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(("value", *COLUMNS))
        for k, v in enumerate(values):
            with (out / "values" / str(k) / "episodes.csv").open(newline="") as f:
                for row in csv.DictReader(f):
                    w.writerow((json.dumps(v), *(row.get(c, "") for c in COLUMNS)))
        atomic_write_text(out / "sweep.csv", buf.getvalue())
    name = next(iter(per_value[0])) if per_value and per_value[0] else meta["scenario"]
    labels = [m["label"] for m in meta["methods"]]
    summary = _values_summary(meta, name, values, rows_by_value, per_value, labels)
    write_json_atomic(out / "summary.json", json_safe(summary))
    atomic_write_text(out / "summary.md", _markdown(summary))
    plot_lines(summary, out / "sweep.png")
    return summary


def _values_summary(meta: dict[str, Any], name: str, values: list[Any],
                    rows_by_value: list[list[dict[str, Any]]], per_value: list[dict[str, Any]],
                    labels: list[str]) -> dict[str, Any]:
    """A sweep's summary: per method the metrics at each value, and the tests across them."""
    table = {label: {key: [pv.get(name, {}).get("methods", {}).get(label, {}).get(key) for pv in per_value]
                     for key, _ in SWEEP_METRICS} for label in labels}
    return {"meta": meta, "scenario": name, "values": values, "methods": table,
            "tests": value_tests(values, rows_by_value, labels)}


def parse_variant_lines(specs: list[str]) -> tuple[list[Any], dict[str, list[str]]]:
    """``--lines LINE=LABEL:X,LABEL:X,...`` (repeatable) → the x values and, per line, the
    evaluation's method label at each of them. Every line has the same x values in the same
    order; an x is a JSON number or else kept as text."""
    values: list[Any] | None = None
    lines: dict[str, list[str]] = {}
    for spec in specs:
        line, sep, points = spec.partition("=")
        if not sep or not line or not points:
            raise OrrError(f"--lines: expected LINE=LABEL:X,LABEL:X,..., got {brief(spec)}")
        if line in lines:
            raise OrrError(f"--lines: line '{line}' given twice")
        xs, labels = [], []
        for point in points.split(","):
            label, sep, x = point.rpartition(":")
            if not sep or not label or not x:
                raise OrrError(f"--lines: '{line}': expected LABEL:X, got {brief(point)}")
            try:
                xs.append(json.loads(x))
            except json.JSONDecodeError:
                xs.append(x)
            labels.append(label)
        if values is None:
            values = xs
        elif xs != values:
            raise OrrError(f"--lines: '{line}' has x values {brief(xs)}, the first line {brief(values)}: "
                           "every line needs the same ones in the same order")
        lines[line] = labels
    if values is None:
        raise OrrError("--lines: expected at least one LINE=LABEL:X,... spec")
    return values, lines


def write_variant_report(out_dir: str | Path, rows: list[dict[str, Any]], specs: list[str],
                         param: str = "variant") -> dict[str, Any]:
    """Methods of one evaluation as lines against a value they stand for — e.g. the λ_r
    variants of a policy (Figs 3–4: ``orr=l0.1:0.1,l0.4:0.4,l0.7:0.7``) — written as a sweep
    is (``summary.json``, ``summary.md``, ``lines.png``, with the tests across the values)
    into ``DIR/lines/``."""
    values, lines = parse_variant_lines(specs)
    known = {r["method"] for r in rows}
    for line, labels in lines.items():
        for label in labels:
            if label not in known:
                raise OrrError(f"--lines: '{line}': no episodes of method '{label}' in this evaluation "
                               f"(it has {', '.join(sorted(known))})")
    wanted = {label for labels in lines.values() for label in labels}
    scenarios = sorted({r["scenario"] for r in rows if r["method"] in wanted})
    if len(scenarios) != 1:
        raise OrrError(f"--lines: the labels' episodes span scenarios {', '.join(scenarios)}; "
                       "expected one (evaluate each scene into its own directory)")
    rows_by_value = [[{**r, "method": line} for line, labels in lines.items() for r in rows
                      if r["method"] == labels[k]] for k in range(len(values))]
    per_value = [summarize(rs) for rs in rows_by_value]
    seeds = [r["seed"] for rs in rows_by_value for r in rs if r.get("seed") is not None]
    counts = {len(rs) // len(lines) for rs in rows_by_value}
    meta = {"scenario": scenarios[0], "param": param, "values": values,
            "episodes": counts.pop() if len(counts) == 1 else "varying",
            "seed": int(min(seeds)) if seeds else None,
            "methods": [{"label": line, "labels": labels} for line, labels in lines.items()]}
    summary = _values_summary(meta, scenarios[0], values, rows_by_value, per_value, list(lines))
    out = Path(out_dir) / "lines"
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "summary.json", json_safe(summary))
    atomic_write_text(out / "summary.md", _markdown(summary))
    plot_lines(summary, out / "lines.png")
    return summary


def value_tests(values: list[Any], rows_by_value: list[list[dict[str, Any]]],
                labels: list[str]) -> dict[str, dict[str, Any]]:
    """Per method and metric, one-way ANOVA across the values and Tukey's HSD of every value
    against the first (the baseline the figure measures a drop from, e.g. noise-free):
    ``{label: {metric: {"anova": {"F", "p"}, "vs_first": [{"diff", "p", "lo", "hi"} | None]}}}``,
    ``diff`` being mean(value) − mean(first value)."""
    columns = {key: (col, scale, succ) for key, col, scale, succ in METRICS}
    keys = [str(k) for k in range(len(values))]
    out: dict[str, dict[str, Any]] = {}
    for label in labels:
        out[label] = {}
        for key, _ in SWEEP_METRICS:
            col, scale, succ = columns[key]
            groups = {k: [float(r[col]) * scale for r in rows if r["method"] == label
                          and r.get(col) is not None and (not succ or r.get("success"))]
                      for k, rows in zip(keys, rows_by_value, strict=True)}
            test = compare_methods(groups)
            vs_first = []
            for k in keys:
                pair = test["tukey"].get(f"{keys[0]} vs {k}")
                vs_first.append(None if pair is None else
                                {"diff": -pair["diff"], "p": pair["p"], "lo": -pair["hi"], "hi": -pair["lo"]})
            out[label][key] = {"anova": test["anova"], "vs_first": vs_first, "note": test["note"]}
    return out


def _markdown(summary: dict[str, Any]) -> str:
    meta = summary["meta"]
    lines = ["# Sweep summary", "",
             f"Scenario {meta['scenario']}; `{meta['param']}` over "
             f"{', '.join(json.dumps(v) for v in meta['values'])}; {meta['episodes']} episodes per value "
             f"and method from seed {meta['seed']} (the same seeds at every value); ± is the 95% "
             "confidence half-width.", ""]
    for key, label in SWEEP_METRICS:
        header = " | ".join(json.dumps(v) for v in summary["values"])
        lines += [f"## {label}", "", f"| method | {header} |", "|---|" + "---|" * len(summary["values"])]
        for method, metrics in summary["methods"].items():
            lines.append(f"| {method} | " + " | ".join(ci_cell(s) if s else "–" for s in metrics[key]) + " |")
        lines.append("")
    tests = summary.get("tests")
    if tests:
        first = json.dumps(summary["values"][0])
        lines += ["## Tests across the values", "",
                  f"Per method, one-way ANOVA across the values, and Tukey's HSD of each value against "
                  f"the first ({first}): the difference of the means (value − first) and its p-value.", ""]
        for key, label in SWEEP_METRICS:
            header = " | ".join(json.dumps(v) for v in summary["values"][1:])
            lines += [f"### {label}", "", f"| method | ANOVA F | ANOVA p | {header} |",
                      "|---|---|---|" + "---|" * (len(summary["values"]) - 1)]
            for method, metrics in tests.items():
                t = metrics[key]
                cells = ["–" if c is None else f"{c['diff']:+.1f} ({format_p(c['p'])})"
                         for c in t["vs_first"][1:]]
                f_cell = "–" if math.isnan(t["anova"]["F"]) else f"{t['anova']['F']:.2f}"
                lines.append(f"| {method} | {f_cell} | {format_p(t['anova']['p'])} | "
                             + " | ".join(cells) + " |")
            lines.append("")
    return "\n".join(lines)


def plot_lines(summary: dict[str, Any], path: Path) -> None:
    """Success, collision and navigation time against ``summary["values"]`` (``meta.param``
    on the x axis): a line per method with its 95% band, or grouped bars for categories."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    values = summary["values"]
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    fig, axes = plt.subplots(1, len(SWEEP_METRICS), figsize=(4.5 * len(SWEEP_METRICS), 3.8))
    methods = list(summary["methods"])
    for ax, (key, label) in zip(axes, SWEEP_METRICS, strict=True):
        for j, method in enumerate(methods):
            stats = summary["methods"][method][key]
            mean = np.array([s["mean"] if s else np.nan for s in stats], dtype=float)
            lo = np.array([s["lo"] if s else np.nan for s in stats], dtype=float)
            hi = np.array([s["hi"] if s else np.nan for s in stats], dtype=float)
            lo, hi = plotted_interval(key, lo, hi)
            if numeric:
                x = np.asarray(values, dtype=float)
                ax.plot(x, mean, marker="o", label=method)
                ax.fill_between(x, lo, hi, alpha=0.2)
            else:
                width = 0.8 / max(len(methods), 1)
                x = np.arange(len(values)) + j * width
                ax.bar(x, mean, width, yerr=np.nan_to_num(np.vstack([mean - lo, hi - mean])), label=method,
                       capsize=3)
                ax.set_xticks(np.arange(len(values)) + 0.4 - width / 2, [json.dumps(v) for v in values])
        if key.endswith("_pct"):
            ax.set_ylim(-5, 105)
        ax.set_xlabel(summary["meta"]["param"])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    # One legend below the panels: inside one it hides the lines it names.
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=min(len(methods), 6), frameon=False)
    fig.suptitle(f"{summary['scenario']}: {summary['meta']['param']} sweep")
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


__all__ = ["SWEEP_METRICS", "parse_variant_lines", "plot_lines", "sweep", "write_sweep_report",
           "write_variant_report"]
