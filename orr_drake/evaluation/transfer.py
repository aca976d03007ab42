"""``orr-nav transfer``: how much training a policy from another scene saves (§4.3).

The paper pretrains on ``indoor_dynamic``, fine-tunes on ``office`` and ``corridor`` and
reports 60% less training time than training from scratch. Our policies' training is the
DAgger warm start (PPO beyond it has not improved the deterministic policy:
docs/results/ppo_probe/), so both arms here run the same DAgger schedule
(``learning.imitation``) on the target scene and differ only in where they start:

* **scratch**: random weights; round 0 is the expert's demonstrations (β0 = 1, then ×0.5
  a round, the shipped policies' schedule);
* **fine-tune**: the source policy's weights; its own actions drive from round 0 on (β0 =
  0.5: the schedule from the scratch arm's round 1, the learner already being trained).

After each round its policy is evaluated with the method on validation seeds (10^9 on, as
``orr-nav curve``: never Table 1's seeds nor the training seeds); the source policy as it
is (zero-shot) is the fine-tune arm's point at 0 steps, random weights are not evaluated.
The target is the scratch arm's best validation success (or ``--target-success``); for
each arm the env steps and training wall time (collection and fit, evaluations excluded)
until its first point at or above the target, and what the fine-tune arm saves: ``1 −
fine-tune / scratch``. One training run per arm: the savings carry no interval; each
point's success has its 95% interval.

Writes ``transfer.csv`` (one row per arm and point), ``summary.json``, ``summary.md`` and
``transfer.png``; a rerun reuses the arms and points already done where nothing they
depend on changed (the schedule, seeds, scenario, method, workers, the source's bytes).
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import shutil
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

from orr_drake.errors import OrrError
from orr_drake.evaluation.curve import VALIDATION_SEED, evaluation_done
from orr_drake.evaluation.harness import MethodSpec, check_episodes_and_seed, evaluate, read_episodes
from orr_drake.evaluation.report import ci_cell, json_safe, summarize
from orr_drake.fileio import atomic_write_text, write_json_atomic

#: The two arms, in the order they run.
ARMS = ("scratch", "fine-tune")


def file_tag(method: str, evaluate_as: str | None) -> str:
    """What the files of an evaluation as another method carry in their names
    (``summary<tag>.md``, ``points<tag>/``, ...): empty when evaluated as ``method`` itself."""
    return "" if evaluate_as in (None, method) else f"_{evaluate_as}"


def transfer_experiment(source: str | Path, scenario: str, method: str, out_dir: str | Path,
                        rounds: int = 5, episodes_per_round: int = 16, validation_episodes: int = 50,
                        seed: int = 100_000, validation_seed: int = VALIDATION_SEED,
                        target_success: float | None = None, workers: int = 2, progress: bool = True,
                        log: Any = print, dagger_overrides: dict[str, Any] | None = None,
                        evaluate_as: str | None = None) -> dict[str, Any]:
    """Run both arms (see the module docstring) and return the summary it writes.

    ``evaluate_as``: the method the round policies are evaluated as (default ``method``);
    e.g. ``orr_raw``, the policy driving alone, where ``orr``'s speed governor and planner
    fallback would reach the goal whatever the policy does. Its points and files are kept
    apart (``points_<evaluate_as>/``, ``summary_<evaluate_as>.md``, ...), the arms shared."""
    from orr_drake.learning.env import OrrNavEnv
    from orr_drake.learning.imitation import DaggerConfig, run_dagger
    from orr_drake.learning.train import (
        METHOD_ENV_KWARGS,
        observation_contract,
        policy_config_for,
        space_sizes,
    )
    from orr_drake.methods.registry import learned_method_names
    from orr_drake.policy.checkpoint import load_policy

    check_episodes_and_seed(validation_episodes, validation_seed)
    for name, value, low in (("--rounds", rounds, 1), ("--episodes-per-round", episodes_per_round, 1),
                             ("--workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise OrrError(f"{name}: expected an integer >= {low}, got {value!r}")
    if target_success is not None and not (math.isfinite(target_success) and 0 < target_success <= 100):
        raise OrrError(f"--target-success: expected a percentage in (0, 100], got {target_success!r}")
    if method not in METHOD_ENV_KWARGS or method == "ppo":
        raise OrrError(f"--method: expected orr or no_orr (the DAgger-trained networks), got '{method}'")
    evaluated = method if evaluate_as is None else evaluate_as
    if evaluated not in learned_method_names():
        raise OrrError(f"--evaluate-as: expected a learned method ({', '.join(learned_method_names())}), "
                       f"got '{evaluated}'")
    tag = file_tag(method, evaluated)
    source = Path(source)
    _, source_config = load_policy(source)  # one line if it is not a policy
    # The source's observation options (its scan encoding) carry over to both arms.
    env_kwargs = {**METHOD_ENV_KWARGS[method], "scenario": scenario, **source_config.get("observation", {})}
    config = policy_config_for(method, space_sizes(OrrNavEnv(**env_kwargs).observation_space),
                               source_config.get("features_kwargs", {}).get("graph", "gat"),
                               observation=observation_contract(env_kwargs))
    if source_config != config:
        raise OrrError(f"{source}: field 'config': a {source_config.get('method')!r} network of sizes "
                       f"{source_config.get('sizes')}, not the {method!r} network of {scenario} "
                       f"(sizes {config.get('sizes')})")
    base = replace(DaggerConfig(iterations=rounds, episodes=episodes_per_round), **(dagger_overrides or {}))
    schedules = {"scratch": base, "fine-tune": replace(base, beta0=base.beta0 * base.beta_decay)}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    points: dict[str, list[dict[str, Any]]] = {}
    source_hash = hashlib.sha256(source.read_bytes()).hexdigest()
    for arm in ARMS:
        where = out / arm.replace("-", "_")
        cfg = schedules[arm]
        # What an arm's result depends on (the workers too: DAgger's data order follows them).
        identity = {"config": asdict(cfg), "seed": seed, "scenario": str(scenario), "method": method,
                    "workers": workers, "source_sha256": source_hash if arm == "fine-tune" else None}
        record_path = where / "dagger.json"
        record = None
        if record_path.is_file():
            try:
                record = json.loads(record_path.read_text(encoding="utf-8"))
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise OrrError(f"{record_path}: not a JSON record of a DAgger arm (delete it to rerun "
                               "the arm)") from None
        if not isinstance(record, dict) or record.get("identity") != identity:
            for stale in [where / "rounds", *where.glob("points*")]:  # an earlier arm's results
                shutil.rmtree(stale, ignore_errors=True)
            log(f"transfer: {arm} arm, {rounds} DAgger rounds on {scenario}")
            record = run_dagger(config, env_kwargs, where, seed, cfg, workers=workers, log=log,
                                init_policy=source if arm == "fine-tune" else None, keep_rounds=True)
            record["identity"] = identity
            write_json_atomic(record_path, record)
        todo = [(0, 0.0, source)] if arm == "fine-tune" else []
        todo += [(row["samples"], row["wall_s"], where / "rounds" / f"round_{row['round']}.pt")
                 for row in record["history"]]
        points[arm] = []
        for k, (steps, wall, policy) in enumerate(todo):
            at = where / f"points{tag}" / str(k)
            if not evaluation_done(at, validation_episodes, validation_seed):
                log(f"transfer: {arm} arm, validation at {steps} env steps")
                evaluate([scenario], [MethodSpec(evaluated, evaluated, str(policy))], validation_episodes,
                         validation_seed, at, workers, progress, log)
            stats = next(iter(summarize(read_episodes(at / "episodes.csv")).values()))["methods"][evaluated]
            points[arm].append({"arm": arm, "env_steps": int(steps), "wall_s": float(wall),
                                "success_pct": stats["success_pct"], "collision_pct": stats["collision_pct"]})
    target = (target_success if target_success is not None
              else max(p["success_pct"]["mean"] for p in points["scratch"]))
    reached = {arm: next((p for p in points[arm] if p["success_pct"]["mean"] >= target - 1e-9), None)
               for arm in ARMS}
    saved = {}
    for key in ("env_steps", "wall_s"):
        a, b = reached["scratch"], reached["fine-tune"]
        saved[key] = (1.0 - b[key] / a[key]) if a is not None and b is not None and a[key] > 0 else None
    summary = {"meta": {"source": str(source), "scenario": scenario, "method": method,
                        "evaluated_as": evaluated, "rounds": rounds,
                        "episodes_per_round": episodes_per_round, "validation_episodes": validation_episodes,
                        "validation_seed": validation_seed, "seed": seed,
                        "target_given": target_success is not None,
                        "dagger": {arm: asdict(schedules[arm]) for arm in ARMS}},
               "target_success_pct": target, "points": points,
               "reached": {arm: (None if r is None else {"env_steps": r["env_steps"], "wall_s": r["wall_s"]})
                           for arm, r in reached.items()},
               "saved": saved}
    write_json_atomic(out / f"summary{tag}.json", json_safe(summary))
    atomic_write_text(out / f"transfer{tag}.csv", _csv(points))
    atomic_write_text(out / f"summary{tag}.md", _markdown(summary))
    _plot(summary, out / f"transfer{tag}.png")
    return summary


def _csv(points: dict[str, list[dict[str, Any]]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["arm", "env_steps", "wall_s", "success_pct", "success_pct_lo", "success_pct_hi",
                "collision_pct", "collision_pct_lo", "collision_pct_hi"])
    for arm in ARMS:
        for p in points[arm]:
            w.writerow([arm, p["env_steps"], round(p["wall_s"], 1),
                        *(round(p[key][part], 3) for key in ("success_pct", "collision_pct")
                          for part in ("mean", "lo", "hi"))])
    return buf.getvalue()


def _markdown(summary: dict[str, Any]) -> str:
    meta = summary["meta"]
    how = "given" if meta["target_given"] else "the scratch arm's best"
    lines = ["# Transfer", "",
             f"`{meta['method']}` on {meta['scenario']}, evaluated as `{meta['evaluated_as']}`: "
             "DAgger from random weights (scratch) against "
             f"DAgger from `{meta['source']}` (fine-tune), {meta['rounds']} rounds of "
             f"{meta['episodes_per_round']} episodes, seed {meta['seed']}; each point on "
             f"{meta['validation_episodes']} validation episodes from seed {meta['validation_seed']} "
             "(± the 95% confidence half-width). Wall: collection and fit, evaluations excluded.", "",
             "| arm | env steps | training wall (s) | success % | collision % |", "|---|---|---|---|---|"]
    for arm in ARMS:
        for p in summary["points"][arm]:
            lines.append(f"| {arm} | {p['env_steps']} | {p['wall_s']:.0f} | {ci_cell(p['success_pct'])} | "
                         f"{ci_cell(p['collision_pct'])} |")
    lines += ["", f"Target: {summary['target_success_pct']:.1f}% success ({how})."]
    for arm in ARMS:
        r = summary["reached"][arm]
        said = "not reached" if r is None else f"reached at {r['env_steps']} env steps, {r['wall_s']:.0f} s"
        lines.append(f"- {arm}: {said}")
    for key, label in (("env_steps", "env steps"), ("wall_s", "training wall time")):
        value = summary["saved"][key]
        lines.append(f"- fine-tuning saves {'–' if value is None else f'{100 * value:.0f}%'} of the {label} "
                     "(one run per arm: no interval)")
    return "\n".join(lines) + "\n"


def _plot(summary: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, label in ((axes[0], "success_pct", "success %"), (axes[1], "collision_pct", "collision %")):
        for arm in ARMS:
            pts = summary["points"][arm]
            x = np.array([p["env_steps"] for p in pts], dtype=float)
            mean = np.array([p[key]["mean"] for p in pts], dtype=float)
            ax.plot(x, mean, marker="o", label=arm)
            ax.fill_between(x, [p[key]["lo"] for p in pts], [p[key]["hi"] for p in pts], alpha=0.2)
        if key == "success_pct":
            ax.axhline(summary["target_success_pct"], color="grey", linestyle="--", linewidth=1,
                       label="target")
        ax.set_ylim(-5, 105)
        ax.set_xlabel("DAgger env steps on the target scene")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend()
    meta = summary["meta"]
    fig.suptitle(f"{meta['method']} (evaluated as {meta['evaluated_as']}) on {meta['scenario']}: scratch vs "
                 f"fine-tuned from {Path(meta['source']).parent.name}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


__all__ = ["ARMS", "file_tag", "transfer_experiment"]
