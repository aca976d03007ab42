"""``orr-nav curve RUN``: a training run's learning curve.

The run's checkpoints (``RUN/checkpoints/ppo_<steps>_steps.pt``, or ``dqn_<steps>_steps.pt``
for a ``dqn_slam`` run, and the optimizer-less
snapshots ``orr-nav train`` keeps of them in ``RUN/snapshots/``) are taken every ``--every``
environment steps (the first at or after each multiple), plus the warm start it began from
(``--init``), exported as ``policy.pt`` files and evaluated like any method on a validation
seed set (default seeds 10^9 on: never the evaluation seeds 0–99 of Table 1, nor the
training seeds). Each point is an ordinary evaluation in ``OUT/points/<steps>/``, so a rerun
reuses the points already done and adds the checkpoints written since (a curve grows with
its run). Writes ``curve.csv`` (steps, wall time, success and collision with 95% intervals),
``summary.md``, ``curve.png`` (the sweep plot, with PPO or DQN steps on the x axis) and TensorBoard
scalars under ``OUT/tb`` (``validation/success_pct``, ``validation/collision_pct``).

It also names the point the validation selects (``select_point``: the highest validation
success after the warm start, ties to the fewest collisions, then to the longer training) in
``selected.json`` and copies that point's policy to ``selected_policy.pt``: early stopping on
the validation seeds, the same rule for every run, so that a run which passes through a
better policy than the one it ends with can ship that one — judged afterwards on the
evaluation seeds like any other. ``selected.json`` is that policy's metadata, as a run's
``metadata.json`` is its endpoint's (``selection_provenance``): the steps and training wall
at that checkpoint, the file's SHA-256 prefix, and the run's seed, command and commit.
"""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import MethodSpec, check_episodes_and_seed, evaluate, read_episodes
from orr_drake.evaluation.report import ci_cell, json_safe, summarize
from orr_drake.evaluation.sweep import SWEEP_METRICS, plot_lines
from orr_drake.fileio import atomic_write_bytes, atomic_write_text, write_json_atomic
from orr_drake.provenance import file_digest

#: First validation seed: beyond every seed Table 1 (0–99), DAgger and PPO training (their
#: episode seeds stay below ~2e8, resumed runs included) can reach.
VALIDATION_SEED = 1_000_000_000


def pick_checkpoints(checkpoint_dir: Path | Sequence[Path], every: int, prefix: str = "ppo"
                     ) -> list[tuple[int, Path]]:
    """``(steps, path)`` of the first checkpoint ``<prefix>_<steps>_steps.pt`` at or after
    each multiple of ``every``, over one directory or several (a run's ``checkpoints/`` and
    ``snapshots/``; where both hold the same step count, the first directory's file)."""
    dirs = [checkpoint_dir] if isinstance(checkpoint_dir, Path) else list(checkpoint_dir)
    by_steps: dict[int, Path] = {}
    for directory in dirs:
        for p in sorted(directory.glob(f"{prefix}_*_steps.pt")):
            m = re.fullmatch(rf"{prefix}_(\d+)_steps\.pt", p.name)
            if m:
                by_steps.setdefault(int(m.group(1)), p)
    found = sorted(by_steps.items())
    picked: list[tuple[int, Path]] = []
    target = every
    for steps, path in found:
        if steps >= target:
            picked.append((steps, path))
            target = (steps // every + 1) * every
    return picked


def learning_curve(run_dir: str | Path, scenario: str, method: str, out_dir: str | Path, every: int = 100_000,
                   episodes: int = 50, seed: int = VALIDATION_SEED, init: str | Path | None = None,
                   workers: int | None = None, progress: bool = True, log: Any = print) -> dict[str, Any]:
    """Evaluate the checkpoints of ``run_dir`` (see the module docstring); return the curve.
    For ``dqn_slam`` the checkpoints are DQN's (``dqn_<steps>_steps.pt``), exported with the
    network config of the run's ``policy.pt`` (or ``init``)."""
    from orr_drake.learning.dqn import export_dqn_checkpoint_policy
    from orr_drake.learning.train import export_checkpoint_policy
    from orr_drake.policy.checkpoint import same_checkpoint

    check_episodes_and_seed(episodes, seed)
    if isinstance(every, bool) or not isinstance(every, int) or every < 1:
        raise OrrError(f"--every: expected an integer >= 1, got {every!r}")
    run = Path(run_dir)
    prefix = "dqn" if method == "dqn_slam" else "ppo"
    points = pick_checkpoints([run / "checkpoints", run / "snapshots"], every, prefix)
    if init is not None and not Path(init).is_file():
        raise OrrError(f"--init: no policy checkpoint at '{init}'")
    if not points and init is None:
        raise OrrError(f"{run / 'checkpoints'}: no {prefix}_<steps>_steps.pt checkpoint, none in snapshots/ "
                       f"either (and no --init)")
    like = Path(init) if init is not None else run / "policy.pt"  # a DQN run's network config
    if prefix == "dqn" and points and not like.is_file():
        raise OrrError(f"{like}: no policy.pt to take the Q-network's config from (pass --init)")
    out = Path(out_dir)
    (out / "policies").mkdir(parents=True, exist_ok=True)
    rows = []
    training = training_success(run / "tb")
    todo: list[tuple[int, Path | None, float]] = ([(0, Path(init), 0.0)] if init is not None else [])
    todo += [(steps, path, float("nan")) for steps, path in points]
    for steps, path, wall in todo:
        where = out / "points" / str(steps)
        policy = out / "policies" / f"{steps}.pt"
        if steps == 0:
            policy = Path(init)  # type: ignore[arg-type]
        else:
            wall = (export_dqn_checkpoint_policy(path, policy, like) if prefix == "dqn"
                    else export_checkpoint_policy(path, policy))["wall_time_s"]
        if not evaluation_done(where, episodes, seed):
            log(f"curve {run.name}: {steps} steps")
            evaluate([scenario], [MethodSpec(method, method, str(policy))], episodes, seed, where, workers,
                     progress, log)
        summary = summarize(read_episodes(where / "episodes.csv"))
        stats = next(iter(summary.values()))["methods"][method]
        rows.append({"steps": steps, "wall_time_s": wall, "train_success_pct": _at(training, steps),
                     **{key: stats[key] for key, _ in SWEEP_METRICS}})
    meta = {"run": str(run), "scenario": scenario, "method": method, "every": every, "episodes": episodes,
            "seed": seed, "init": None if init is None else str(init),
            "param": "DQN steps" if prefix == "dqn" else "PPO steps"}
    curve = {"meta": meta, "scenario": scenario, "values": [r["steps"] for r in rows],
             "methods": {method: {key: [r[key] for r in rows] for key, _ in SWEEP_METRICS}}}
    chosen = select_point(rows)
    if chosen is not None:
        picked = out / "policies" / f"{chosen['steps']}.pt"
        if not same_checkpoint(out / "selected_policy.pt", picked):  # an evaluated file stays as it is
            atomic_write_bytes(out / "selected_policy.pt", picked.read_bytes())
        curve["selected"] = chosen
        wall = next(r["wall_time_s"] for r in rows if r["steps"] == chosen["steps"])
        write_json_atomic(out / "selected.json", json_safe({
            **chosen, "rule": SELECTION_RULE, "policy": "selected_policy.pt", **meta,
            **selection_provenance(run, out / "selected_policy.pt", wall)}))
    write_json_atomic(out / "summary.json", json_safe(curve))
    atomic_write_text(out / "curve.csv", _csv(rows))
    atomic_write_text(out / "summary.md", _markdown(curve, rows))
    plot_lines(curve, out / "curve.png")
    _tensorboard(out / "tb", rows)
    return curve


#: What ``select_point`` picks, in words (written into ``selected.json``).
SELECTION_RULE = ("the trained point (steps > 0) with the highest validation success %, ties to the "
                  "lowest collision %, then to the most steps")


def select_point(rows: Sequence[dict[str, Any]]) -> dict[str, Any] | None:
    """The curve point a run ships when selected on its validation seeds (``SELECTION_RULE``):
    among the points after the warm start, the highest success %, ties broken by the lowest
    collision %, then by the most training steps (the longer-trained of equals). ``rows`` as
    ``learning_curve`` builds them (``success_pct`` / ``collision_pct`` as ``{"mean": ...}``).
    Returns ``{"steps", "success_pct", "collision_pct"}``, or None without a trained point."""
    trained = [r for r in rows if r["steps"] > 0 and r["success_pct"]["mean"] == r["success_pct"]["mean"]]
    if not trained:
        return None
    best = max(trained, key=lambda r: (r["success_pct"]["mean"], -r["collision_pct"]["mean"], r["steps"]))
    return {"steps": int(best["steps"]), "success_pct": float(best["success_pct"]["mean"]),
            "collision_pct": float(best["collision_pct"]["mean"])}


#: The keys of a run's ``metadata.json`` that say how its checkpoints were trained (the same
#: for every checkpoint of the run; its end-of-run figures are not copied).
TRAINING_KEYS = ("seed", "command", "git_commit", "init_policy", "env_kwargs", "graph", "n_envs", "torch")


def selection_provenance(run: Path, policy: Path, wall_time_s: float) -> dict[str, Any]:
    """What ``selected.json`` records of the selected policy beyond the curve: its training
    wall at that checkpoint (s; as the checkpoint stored it), its file's SHA-256 prefix
    (``provenance.file_digest``) and, where the run has a ``metadata.json``, the run's
    ``TRAINING_KEYS`` under ``training`` (a resumed run's ``command`` resumes the same run;
    its ``git_commit`` is the last part's)."""
    found = run / "metadata.json"
    run_meta = json.loads(found.read_text(encoding="utf-8")) if found.is_file() else {}
    return {"training_wall_time_s": wall_time_s, "sha256": file_digest(policy),
            "training": {k: run_meta[k] for k in TRAINING_KEYS if k in run_meta} or None}


def tb_scalars(tb_dir: Path, tag: str) -> list[tuple[int, float]]:
    """``(steps, value)`` of one TensorBoard scalar over every event file of a run's
    ``tb/`` (each resumed part writes its own; a later file's value wins at equal steps),
    sorted; empty when there are none."""
    files = sorted(tb_dir.glob("*/events.out.tfevents.*")) if tb_dir.is_dir() else []
    if not files:
        return []
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    points: dict[int, float] = {}
    for f in files:
        acc = EventAccumulator(str(f), size_guidance={"scalars": 0})
        acc.Reload()
        if tag in acc.Tags().get("scalars", []):
            points.update({int(e.step): float(e.value) for e in acc.Scalars(tag)})
    return sorted(points.items())


def training_success(tb_dir: Path) -> list[tuple[int, float]]:
    """``(steps, %)`` of the run's own training rollouts (SB3's ``rollout/success_rate``:
    the last 100 training episodes, stochastic actions, training seeds) from its
    TensorBoard logs, sorted; empty when there are none."""
    return [(steps, 100.0 * value) for steps, value in tb_scalars(tb_dir, "rollout/success_rate")]


def _at(series: list[tuple[int, float]], steps: int) -> float:
    """The last value logged at or before ``steps`` (NaN if none)."""
    before = [v for s, v in series if s <= steps]
    return before[-1] if before and steps > 0 else float("nan")


def evaluation_done(where: Path, episodes: int, seed: int) -> bool:
    """Whether ``where`` holds a finished evaluation of ``episodes`` episodes from ``seed``
    (a rerun of a curve or a transfer experiment reuses it)."""
    summary = where / "summary.json"
    if not (where / "episodes.csv").is_file() or not summary.is_file():
        return False
    meta = json.loads(summary.read_text(encoding="utf-8")).get("meta", {})
    return meta.get("episodes") == episodes and meta.get("seed") == seed


def _csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    head = ["steps", "wall_time_s", "train_success_pct"]
    for key, _ in SWEEP_METRICS:
        head += [key, f"{key}_lo", f"{key}_hi"]
    w.writerow(head)
    for r in rows:
        line: list[Any] = [r["steps"], round(r["wall_time_s"], 1), round(r["train_success_pct"], 1)]
        for key, _ in SWEEP_METRICS:
            line += [round(r[key]["mean"], 3), round(r[key]["lo"], 3), round(r[key]["hi"], 3)]
        w.writerow(line)
    return buf.getvalue()


def _markdown(curve: dict[str, Any], rows: list[dict[str, Any]]) -> str:
    meta = curve["meta"]
    lines = ["# Learning curve", "",
             f"Run `{meta['run']}`, method `{meta['method']}` on {meta['scenario']}: {meta['episodes']} "
             f"validation episodes from seed {meta['seed']} per point; ± is the 95% confidence "
             "half-width.", "",
             "Training success: the run's own last 100 training episodes before that checkpoint "
             "(stochastic actions, training seeds; SB3's rollout/success_rate).", "",
             f"| {meta['param']} | training wall (min) | training success % | "
             + " | ".join(label for _, label in SWEEP_METRICS) + " |",
             "|---|---|---|" + "---|" * len(SWEEP_METRICS)]
    for r in rows:
        wall = "–" if r["wall_time_s"] != r["wall_time_s"] else f"{r['wall_time_s'] / 60:.0f}"
        train = "–" if r["train_success_pct"] != r["train_success_pct"] else f"{r['train_success_pct']:.0f}"
        lines.append(f"| {r['steps']} | {wall} | {train} | "
                     + " | ".join(ci_cell(r[key]) for key, _ in SWEEP_METRICS) + " |")
    chosen = curve.get("selected")
    if chosen is not None:
        lines += ["", f"Selected on the validation seeds ({SELECTION_RULE}): **{chosen['steps']} steps**, "
                      f"{chosen['success_pct']:.0f}% success / {chosen['collision_pct']:.0f}% collisions "
                      "(`selected_policy.pt`, `selected.json`)."]
    return "\n".join(lines) + "\n"


def _tensorboard(where: Path, rows: list[dict[str, Any]]) -> None:
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(where))
    try:
        for r in rows:
            for key, _ in SWEEP_METRICS:
                if r[key]["mean"] == r[key]["mean"]:
                    writer.add_scalar(f"validation/{key}", r[key]["mean"], r["steps"])
    finally:
        writer.close()


__all__ = ["SELECTION_RULE", "TRAINING_KEYS", "VALIDATION_SEED", "evaluation_done", "learning_curve",
           "pick_checkpoints", "select_point", "selection_provenance", "tb_scalars", "training_success"]
