"""Tables 1 and 2 of §4.2 and comparison plots from an ``episodes.csv`` (``orr-nav report``)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from orr_drake.evaluation.stats import compare_methods, mean_ci
from orr_drake.fileio import atomic_write_text, write_json_atomic

#: (key, column, unit scale, only successful episodes?) of the per-method statistics.
METRICS = (
    ("success_pct", "success", 100.0, False),
    ("collision_pct", "collision", 100.0, False),
    ("nav_time_s", "nav_time", 1.0, True),
    ("path_length_m", "path_length", 1.0, True),
    ("path_ratio", "path_ratio", 1.0, True),
    ("fallback_switches", "fallback_switches", 1.0, False),
    ("relation_ms", "wall_relation_ms", 1.0, False),
    ("decision_ms", "wall_decision_ms", 1.0, False),
    ("discomfort_pct", "discomfort_frequency", 100.0, False),
    ("min_pedestrian_gap_m", "min_pedestrian_gap", 1.0, False),
    # Fleet episodes only (the rows' ``robots`` > 1; ``evaluation.harness`` explains them).
    ("robot_success_pct", "robot_success_share", 100.0, False),
    ("min_robot_distance_m", "min_robot_distance", 1.0, False),
    ("time_below_separation_s", "time_below_separation", 1.0, False),
    ("robot_collisions", "robot_collisions", 1.0, False),
    ("deadlock_pct", "deadlocked", 100.0, False),
    # The local-navigation behaviours (``navigation:``) and standstills.
    ("timeout_pct", "timeout", 100.0, False),
    ("recoveries", "recoveries", 1.0, False),
    ("route_switches", "route_switches", 1.0, False),
    ("evasion_ticks", "evasion_ticks", 1.0, False),
    ("longest_stop_s", "longest_stop_s", 1.0, False),
    # How the body followed the PID's reference and how the wheels slipped (RMS per
    # episode, ``systems.motion_meter``): cm/s and mrad/s.
    ("tracking_v_cms", "tracking_v_rms", 100.0, False),
    ("tracking_w_mrads", "tracking_w_rms", 1000.0, False),
    ("slip_v_cms", "slip_v_rms", 100.0, False),
    ("slip_w_mrads", "slip_w_rms", 1000.0, False),
)
#: Metrics compared between methods with ANOVA and Tukey's HSD.
TESTED = ("success_pct", "collision_pct", "nav_time_s", "path_length_m")
#: ... and, where the rows are fleet episodes, these too.
FLEET_TESTED = ("robot_success_pct", "min_robot_distance_m", "deadlock_pct")
ABLATION_METHODS = ("orr", "orr_raw", "no_orr")


def _values(rows: list[dict[str, Any]], column: str, scale: float, successful: bool) -> list[float]:
    out = []
    for r in rows:
        v = r.get(column)
        if v is None or (successful and not r.get("success")):
            continue
        out.append(float(v) * scale)
    return out


def summarize(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """``{scenario: {"methods": {label: {metric: mean_ci}}, "tests": {metric: compare_methods}}}``."""
    scenarios: dict[str, Any] = {}
    for r in rows:
        if (r.get("robots") or 1) > 1:  # a fleet row: the derived shares
            r = {**r, "robot_success_share": float(r.get("robots_success") or 0) / float(r["robots"]),
                 "deadlocked": float((r.get("deadlocks") or 0) > 0)}
        scenarios.setdefault(r["scenario"], {}).setdefault(r["method"], []).append(r)
    out: dict[str, Any] = {}
    for scen, by_method in scenarios.items():
        methods = {m: {key: mean_ci(_values(rs, col, scale, succ)) for key, col, scale, succ in METRICS}
                   | {"episodes": len(rs)} for m, rs in by_method.items()}
        tests = {}
        fleet = any("robot_success_share" in r for rs in by_method.values() for r in rs)
        for key, col, scale, succ in METRICS:
            if key in TESTED or (fleet and key in FLEET_TESTED):
                groups = {m: _values(rs, col, scale, succ) for m, rs in by_method.items()}
                tests[key] = compare_methods(groups)
        out[scen] = {"methods": methods, "tests": tests}
    return out


def ci_cell(s: dict[str, float], digits: int = 1) -> str:
    """``mean ± half-width`` of a ``mean_ci`` result (``–`` without values)."""
    if s["n"] == 0 or math.isnan(s["mean"]):
        return "–"
    if math.isnan(s["lo"]):
        return f"{s['mean']:.{digits}f}"
    return f"{s['mean']:.{digits}f} ± {(s['hi'] - s['lo']) / 2:.{digits}f}"


def format_p(p: float) -> str:
    """A p-value for a table: three decimals, ``< 0.001`` below that, ``–`` for NaN."""
    if math.isnan(p):
        return "–"
    return "< 0.001" if p < 1e-3 else f"{p:.3f}"


def render_markdown(summary: dict[str, Any], meta: dict[str, Any]) -> str:
    """``summary.md``: Table 1, the statistical tests and (when its methods ran) Table 2."""
    lines = ["# Evaluation summary", ""]
    if meta.get("episodes") is not None:
        methods = ", ".join(m["label"] for m in meta.get("methods", []))
        lines += [f"Scenarios: {', '.join(meta.get('scenarios', []))}; methods: {methods}; "
                  f"{meta.get('episodes')} episodes each from seed {meta.get('seed')}; "
                  f"{meta.get('workers')} workers, wall time {meta.get('wall_time_s')} s.", ""]
    if meta.get("checkpoints"):
        ran = "; ".join(f"{label} on {scen}: `{c['path']}` ({c['sha256']})"
                        for label, scenes in meta["checkpoints"].items() for scen, c in scenes.items())
        lines += [f"Checkpoints (path, SHA-256 prefix): {ran}.", ""]
    if meta.get("partial"):
        counts = ", ".join(f"{scen} / {m}: {st['episodes']}" for scen, block in summary.items()
                           for m, st in block["methods"].items())
        lines += [f"**Partial**: from `episodes.partial.csv` of a run that has not finished; episodes "
                  f"so far per scenario / method: {counts}.", ""]
    lines += ["Values are means ± the half-width of the 95% confidence interval (Student t). Navigation "
              "time, path length and path ratio are over successful episodes only. Relation and decision "
              "times are wall-clock milliseconds per tick measured inside the episode.", "",
              "## Table 1: navigation performance", "",
              "| scenario | method | success % | nav time (s) | path length (m) | path ratio | collision % |"
              " fallback switches | relation (ms) | decision (ms) |",
              "|---|---|---|---|---|---|---|---|---|---|"]
    for scen, block in summary.items():
        for m, s in block["methods"].items():
            lines.append(f"| {scen} | {m} | {ci_cell(s['success_pct'])} | {ci_cell(s['nav_time_s'])} | "
                         f"{ci_cell(s['path_length_m'])} | {ci_cell(s['path_ratio'], 3)} | "
                         f"{ci_cell(s['collision_pct'])} | {ci_cell(s['fallback_switches'])} | "
                         f"{ci_cell(s['relation_ms'], 2)} | {ci_cell(s['decision_ms'], 2)} |")
    lines += ["", "## Statistical tests (one-way ANOVA, Tukey's HSD)", ""]
    for scen, block in summary.items():
        names = list(block["methods"])
        if len(names) < 2:
            continue
        first = names[0]
        lines += [f"### {scen}: {first} against each method", "",
                  "| metric | ANOVA F | ANOVA p | " + " | ".join(f"vs {n}: diff (p)" for n in names[1:])
                  + " |",
                  "|---|---|---|" + "---|" * (len(names) - 1)]
        for key, test in block["tests"].items():
            cells = []
            for n in names[1:]:
                t = test["tukey"].get(f"{first} vs {n}")
                cells.append("–" if t is None else f"{t['diff']:+.2f} ({format_p(t['p'])})")
            f = test["anova"]["F"]
            f_cell = "–" if math.isnan(f) else f"{f:.2f}"
            note = f" {test['note']}" if test.get("note") else ""
            lines.append(f"| {key} | {f_cell} | {format_p(test['anova']['p'])} | "
                         + " | ".join(cells) + " |" + note)
        lines.append("")
    comfort = [(scen, m, s) for scen, block in summary.items() for m, s in block["methods"].items()
               if s["min_pedestrian_gap_m"]["n"] > 0]
    if comfort:
        lines += ["## Pedestrian comfort", "",
                  "Discomfort: the share of an episode's ticks at whose end a pedestrian's disc was closer "
                  "than 0.2 m to the robot's (CrowdNav's discomfort frequency, per tick of 0.05 s); the "
                  "gap is each episode's smallest disc-to-disc distance to a pedestrian, averaged.", "",
                  "| scenario | method | discomfort % of ticks | min pedestrian gap (m) |",
                  "|---|---|---|---|"]
        lines += [f"| {scen} | {m} | {ci_cell(s['discomfort_pct'], 2)} | "
                  f"{ci_cell(s['min_pedestrian_gap_m'], 3)} |" for scen, m, s in comfort]
        lines.append("")
    fleet = [(scen, m, s) for scen, block in summary.items() for m, s in block["methods"].items()
             if s["min_robot_distance_m"]["n"] > 0]
    if fleet:
        lines += ["## Fleets", "",
                  "Fleet episodes (several robots of ours, each with its own stack): success in Table 1 "
                  "is all robots at their goals without contact; here the share of robots that reached "
                  "theirs, the episode's smallest centre distance between two robots, the time any pair "
                  "spent below the separation constraint, robot–robot contacts per episode and the share "
                  "of episodes with a deadlock (no unfinished robot getting closer to its goal for the "
                  "deadlock window).", "",
                  "| scenario | method | robots at goal % | min robot distance (m) | time below separation "
                  "(s) | robot contacts | deadlock episodes % |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {scen} | {m} | {ci_cell(s['robot_success_pct'])} | "
                  f"{ci_cell(s['min_robot_distance_m'], 3)} | {ci_cell(s['time_below_separation_s'], 2)} | "
                  f"{ci_cell(s['robot_collisions'], 2)} | "
                  f"{ci_cell(s['deadlock_pct'])} |" for scen, m, s in fleet]
        lines.append("")
    nav = [(scen, m, s) for scen, block in summary.items() for m, s in block["methods"].items()
           if s["recoveries"]["n"] > 0 or s["route_switches"]["n"] > 0 or s["evasion_ticks"]["n"] > 0]
    if nav:
        lines += ["## Local navigation", "",
                  "Per episode: timeouts, recovery behaviours run, route switches between the global path "
                  "and a D* Lite detour, ticks of evasive action (each counted only where the method has "
                  "that behaviour, `navigation:`), and the longest time the robot stayed within 0.1 m of "
                  "one spot (s).", "",
                  "| scenario | method | timeout % | recoveries | route switches | evasion ticks | "
                  "longest standstill (s) |",
                  "|---|---|---|---|---|---|---|"]
        lines += [f"| {scen} | {m} | {ci_cell(s['timeout_pct'])} | {ci_cell(s['recoveries'], 2)} | "
                  f"{ci_cell(s['route_switches'], 2)} | {ci_cell(s['evasion_ticks'], 1)} | "
                  f"{ci_cell(s['longest_stop_s'], 1)} |" for scen, m, s in nav]
        lines.append("")
    specs = {m["label"]: m["method"] for m in meta.get("methods", [])}
    ablation = [label for label, method in specs.items() if method in ABLATION_METHODS]
    if len(ablation) >= 2:
        lines += ["## Table 2: ablation", "",
                  "| scenario | variant | success % | collision % | path length (m) | decision (ms) |",
                  "|---|---|---|---|---|---|"]
        for scen, block in summary.items():
            for label in ablation:
                s = block["methods"].get(label)
                if s is None:
                    continue
                lines.append(f"| {scen} | {label} | {ci_cell(s['success_pct'])} | "
                             f"{ci_cell(s['collision_pct'])} | "
                             f"{ci_cell(s['path_length_m'])} | {ci_cell(s['decision_ms'], 2)} |")
        lines.append("")
    return "\n".join(lines)


#: The values a metric can take (the Student-t interval of a share near 0 or 100%, or of a
#: time from two episodes, reaches past them); plots draw the interval within this range.
METRIC_RANGE = {"success_pct": (0.0, 100.0), "collision_pct": (0.0, 100.0), "discomfort_pct": (0.0, 100.0),
                "robot_success_pct": (0.0, 100.0), "nav_time_s": (0.0, math.inf),
                "path_length_m": (0.0, math.inf), "path_ratio": (0.0, math.inf),
                "fallback_switches": (0.0, math.inf), "relation_ms": (0.0, math.inf),
                "decision_ms": (0.0, math.inf)}


def plotted_interval(key: str, lo: Any, hi: Any) -> tuple[Any, Any]:
    """``(lo, hi)`` clipped to ``METRIC_RANGE[key]`` (unchanged for other metrics); works
    on floats and numpy arrays, NaN stays NaN. The tables keep the unclipped interval."""
    import numpy as np

    low, high = METRIC_RANGE.get(key, (-math.inf, math.inf))
    return np.clip(lo, low, high), np.clip(hi, low, high)


def plot_summary(summary: dict[str, Any], out_dir: Path) -> list[Path]:
    """One PNG per scenario: success, collision, navigation time and path length per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    paths = []
    panels = (("success_pct", "success (%)"), ("collision_pct", "collision (%)"),
              ("nav_time_s", "navigation time (s)"), ("path_length_m", "path length (m)"))
    for scen, block in summary.items():
        names = list(block["methods"])
        fig, axes = plt.subplots(1, 4, figsize=(14, 3.4))
        for ax, (key, title) in zip(axes, panels, strict=True):
            means = np.array([block["methods"][n][key]["mean"] for n in names], dtype=float)
            lo, hi = plotted_interval(
                key, np.array([block["methods"][n][key]["lo"] for n in names], dtype=float),
                np.array([block["methods"][n][key]["hi"] for n in names], dtype=float))
            errs = np.nan_to_num(np.vstack([means - lo, hi - means]))
            ax.bar(range(len(names)), np.nan_to_num(means), yerr=errs, capsize=3, color="#4c72b0")
            ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
            ax.set_title(title, fontsize=10)
        fig.suptitle(f"{scen}: means with 95% confidence intervals", fontsize=11)
        fig.tight_layout()
        path = out_dir / f"plot_{scen}.png"
        tmp = out_dir / f".plot_{scen}.tmp.png"
        fig.savefig(tmp, dpi=110)
        plt.close(fig)
        tmp.replace(path)
        paths.append(path)
    return paths


def json_safe(value: Any) -> Any:
    """NaN / inf → None, recursively (strict JSON has no NaN)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def write_report(out_dir: str | Path, rows: list[dict[str, Any]], meta: dict[str, Any] | None = None,
                 partial: bool = False) -> dict[str, Any]:
    """Write ``summary.json``, ``summary.md`` and ``plot_<scenario>.png`` into ``out_dir``.

    ``meta`` (what ran) is stored in ``summary.json``; without it the previous
    ``summary.json``'s is kept (``orr-nav report`` on an existing directory). ``partial``:
    the rows are a run's ``episodes.partial.csv``; the summary says so.
    """
    out = Path(out_dir)
    if meta is None:
        old = out / "summary.json"
        meta = json.loads(old.read_text()).get("meta", {}) if old.is_file() else {}
        if not meta.get("methods"):
            meta["methods"] = [{"label": m, "method": m, "policy": None}
                               for m in dict.fromkeys(r["method"] for r in rows)]
    meta = {**meta, "partial": True} if partial else {k: v for k, v in meta.items() if k != "partial"}
    summary = summarize(rows)
    write_json_atomic(out / "summary.json", json_safe({"meta": meta, "scenarios": summary}))
    atomic_write_text(out / "summary.md", render_markdown(summary, meta))
    plot_summary(summary, out)
    return summary


__all__ = ["METRICS", "METRIC_RANGE", "ci_cell", "format_p", "json_safe", "plot_summary", "plotted_interval",
           "render_markdown", "summarize", "write_report"]
