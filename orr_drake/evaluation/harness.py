"""``orr-nav evaluate``: every method on the same seeded episodes, in parallel processes.

Episode ``i`` of a scenario uses seed ``seed + i`` for every method, so every method meets
the same layouts, agents and sensor noise draws. Each (scenario, method, episode) runs in
a worker process of its own diagram; the rows are sorted before they are written, so
``episodes.csv`` does not depend on the number of workers or on which finished first.

A method is given by name (``orr-nav methods``), optionally with a policy checkpoint for
the learned ones: ``orr:models/orr_l01/policy.pt`` runs ``orr`` with that policy and is
labelled ``orr:models/orr_l01/policy.pt`` unless a label is given as ``LABEL=METHOD[:POLICY]``
(``orr_l0.1=orr:runs/l01/policy.pt``).

Columns of ``episodes.csv`` (``WALL_COLUMNS`` are wall-clock figures, the only ones that
differ between reruns): scenario, method, episode, seed, outcome, success, collision,
timeout, collisions, path_length, optimal_length, path_ratio, nav_time, steps,
min_clearance, fallback_switches, discomfort_frequency, min_pedestrian_gap, trajectory_hash,
wall_episode_s, wall_relation_ms, wall_decision_ms, then the fleet columns (``FLEET_COLUMNS``),
then ``NAV_COLUMNS``: recoveries, route_switches and evasion_ticks (the counts of the
``navigation:`` behaviours, empty where the method has none) and longest_stop_s (the longest
time the robot stayed within 0.1 m of one spot), then ``MOTION_COLUMNS``: tracking_v_rms,
tracking_w_rms (the root-mean-square gap between the velocity the method asked its PID for
and the body's velocity a tick later, m/s and rad/s) and slip_v_rms, slip_w_rms (the driven
wheels' velocity against the body's; ``systems.motion_meter``; empty for methods without a
velocity reference), and collided_with (what the first contact hit: wall, static or
dynamic; empty without a contact). Files written before the two pedestrian-comfort columns,
the fleet columns or these existed still read and compare (on the columns both have).

A fleet scene (``fleet.size`` N > 1, ``--robots N``) gives one row per episode for the
whole fleet: ``success`` when every robot reached its goal without contact, ``collision``
when any robot touched anything (``collisions`` counts those robots), ``timeout`` when
some robot ran out of time and none collided; ``path_length`` and ``optimal_length`` are
sums over the robots, ``nav_time`` the makespan (the last robot's time), ``steps`` the
longest robot's, ``min_clearance`` and ``min_pedestrian_gap`` the smallest,
``discomfort_frequency`` the robots' mean, ``fallback_switches`` the sum and
``trajectory_hash`` a hash of the robots' hashes in order. The fleet columns add
``robots`` (N; 1 for a single robot), ``robots_success`` (how many reached their goals),
``min_robot_distance`` (centre to centre), ``time_below_separation`` (s below
``fleet.min_separation``), ``robot_collisions`` (robot–robot contacts), ``deadlocks`` and
``robot_outcomes`` (each robot's outcome, in order, joined by ``|``): per-robot figures in
the row of their episode. Single-robot rows leave the fleet columns but ``robots`` and
``robots_success`` empty.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import signal
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from orr_drake.config import brief
from orr_drake.errors import OrrError, Stopped
from orr_drake.fileio import atomic_write_text, write_json_atomic
from orr_drake.provenance import numerics_fingerprint

COLUMNS = ("scenario", "method", "episode", "seed", "outcome", "success", "collision", "timeout",
           "collisions", "path_length", "optimal_length", "path_ratio", "nav_time", "steps", "min_clearance",
           "fallback_switches", "discomfort_frequency", "min_pedestrian_gap", "trajectory_hash",
           "wall_episode_s", "wall_relation_ms", "wall_decision_ms")
#: The fleet's columns (the module docstring), after the others.
FLEET_COLUMNS = ("robots", "robots_success", "min_robot_distance", "time_below_separation",
                 "robot_collisions", "deadlocks", "robot_outcomes")
#: The local-navigation behaviours' counts (``navigation:``; empty for methods without them,
#: summed over a fleet's robots) and the longest standstill (s within 0.1 m; a fleet's
#: longest), after the fleet's.
NAV_COLUMNS = ("recoveries", "route_switches", "evasion_ticks", "longest_stop_s")
#: How the body followed the PID's reference and how the wheels slipped (RMS over the
#: episode; ``systems.motion_meter``; empty where the method has no reference and for
#: fleet rows), after the behaviours'.
MOTION_COLUMNS = ("tracking_v_rms", "tracking_w_rms", "slip_v_rms", "slip_w_rms")
#: What a collision hit (``EpisodeMonitor.HIT_KINDS``: wall, static, dynamic; empty without
#: one; for a fleet, each robot's joined by ``|``), last.
HIT_COLUMNS = ("collided_with",)
COLUMNS = COLUMNS + FLEET_COLUMNS + NAV_COLUMNS + MOTION_COLUMNS + HIT_COLUMNS
WALL_COLUMNS = ("wall_episode_s", "wall_relation_ms", "wall_decision_ms")
#: Columns added later: older files without them still read and compare.
LATER_COLUMNS = ("discomfort_frequency", "min_pedestrian_gap", *FLEET_COLUMNS, *NAV_COLUMNS, *MOTION_COLUMNS,
                 *HIT_COLUMNS)
#: Columns read as text (the rest are numbers or empty).
TEXT_COLUMNS = ("scenario", "method", "outcome", "trajectory_hash", "robot_outcomes", "collided_with")
#: Where the episodes of ``evaluate`` run.
BACKENDS = ("process", "ray")


@dataclass(frozen=True)
class MethodSpec:
    """One evaluated method: ``label`` in the tables, registered ``method``, optional ``policy``."""

    label: str
    method: str
    policy: str | None = None

    @staticmethod
    def parse(text: str) -> MethodSpec:
        """``METHOD``, ``METHOD:POLICY`` or ``LABEL=METHOD[:POLICY]``."""
        from orr_drake.methods.registry import method_names

        text = text.strip()
        label, _, rest = text.partition("=") if "=" in text else (text, "", text)
        method, _, policy = rest.partition(":")
        if method not in method_names():
            raise OrrError(f"--methods: unknown method '{method}' in '{text}'; expected one of: "
                           f"{', '.join(method_names())}")
        if policy and not Path(policy).is_file():
            raise OrrError(f"--methods: '{text}': no policy checkpoint at '{policy}'")
        return MethodSpec(label.strip(), method, policy or None)

    def method_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for the method factory (the policy, when given)."""
        return {"policy": self.policy} if self.policy else {}


def _init_worker(in_worker: bool = True) -> None:
    if in_worker:
        # First, before the slow imports: the parent decides how a Ctrl-C ends the run, and a
        # worker must not die with a traceback of its own (a terminal signals the whole group).
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    import torch

    from orr_drake.timing import STAGE_CLOCK

    torch.set_num_threads(1)
    STAGE_CLOCK.enabled = True


#: Shortest static path per (scenario, seed) in this process: every method of an episode
#: has the same layout, and the grid A* behind it costs ~1 s on an outdoor map.
_OPTIMAL: dict[tuple[str, int], float] = {}


def decision_stages(nav: Any) -> tuple[str, ...]:
    """The timed stages between the sensors and the wheel command of ``nav``'s method: every
    decision stage, less the relation graph where the method does not read it (the
    diagram builds the graph for every method, but only graph-reading methods wait for it)."""

    return decision_stages_of(nav.diagram.GetSubsystemByName("method"))


def decision_stages_of(method: Any) -> tuple[str, ...]:
    """``decision_stages`` for a method system."""
    from orr_drake.timing import DECISION_STAGES

    if method.HasInputPort("graph"):
        return DECISION_STAGES
    return tuple(s for s in DECISION_STAGES if s != "relation_graph")


def run_one(scenario: str, spec: MethodSpec, episode: int, seed: int,
            overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run one episode (of ``scenario`` with the dotted ``overrides``) and return its
    ``episodes.csv`` row."""
    from orr_drake.config import load_scenario
    from orr_drake.diagram import build_navigation_diagram, release_diagram
    from orr_drake.evaluation.metrics import count_collisions, path_ratio, shortest_static_path
    from orr_drake.runner import simulate
    from orr_drake.timing import STAGE_CLOCK

    cfg = load_scenario(scenario, overrides)
    if cfg.fleet.size > 1:
        return _run_fleet_one(cfg, spec, episode, seed)
    nav = build_navigation_diagram(cfg, method=spec.method, seed=seed, method_kwargs=spec.method_kwargs())
    STAGE_CLOCK.reset()
    r = simulate(nav)
    ticks = max(r.steps, 1)
    key = (str(scenario), int(seed), repr(sorted((overrides or {}).items())))
    if key not in _OPTIMAL:
        if len(_OPTIMAL) >= 512:
            _OPTIMAL.clear()
        _OPTIMAL[key] = shortest_static_path(nav.layout)
    optimal = _OPTIMAL[key]
    # The monitor ends an episode at its first contact, so its count is 0 or 1; the
    # trajectory check confirms the static part of it independently.
    static_hits = count_collisions(r.trajectory, cfg.robot.radius, nav.layout.size, nav.layout.boxes,
                                   nav.layout.circles)
    collisions = max(int(r.collision), static_hits)
    decision_ms = 1e3 * STAGE_CLOCK.total(decision_stages(nav)) / ticks
    release_diagram(nav.diagram)  # a worker runs many episodes: free this one's systems
    return {
        "scenario": cfg.name, "method": spec.label, "episode": episode, "seed": seed, "outcome": r.outcome,
        "success": int(r.success and collisions == 0), "collision": int(collisions > 0),
        "timeout": int(r.timeout), "collisions": collisions,
        "path_length": r.path_length, "optimal_length": optimal,
        "path_ratio": path_ratio(r.path_length, optimal, r.success), "nav_time": r.nav_time,
        "steps": r.steps, "min_clearance": r.min_clearance,
        "fallback_switches": "" if r.fallback_switches is None else r.fallback_switches,
        "discomfort_frequency": r.discomfort_frequency,
        "min_pedestrian_gap": "" if r.min_pedestrian_gap is None else r.min_pedestrian_gap,
        "trajectory_hash": r.trajectory_hash, "wall_episode_s": r.wall_s,
        "wall_relation_ms": 1e3 * STAGE_CLOCK.total(("relation_graph",)) / ticks,
        "wall_decision_ms": decision_ms,
        "robots": 1, "robots_success": int(r.success and collisions == 0), "min_robot_distance": "",
        "time_below_separation": "", "robot_collisions": "", "deadlocks": "", "robot_outcomes": "",
        **_nav_counts([r], cfg.control_period_s),
        **{k: "" if getattr(r, k) is None else getattr(r, k) for k in MOTION_COLUMNS},
        # The trajectory check can find a static contact the monitor's swept test missed.
        "collided_with": r.collided_with or ("static" if static_hits else ""),
    }


def _nav_counts(results: list, dt: float) -> dict[str, Any]:
    """``NAV_COLUMNS`` of one episode's robots (``EpisodeResult``s): counts summed (empty
    where no robot's method has that behaviour), the longest standstill of any robot."""
    from orr_drake.evaluation.metrics import longest_stop

    out: dict[str, Any] = {}
    for name in ("recoveries", "route_switches", "evasion_ticks"):
        counts = [getattr(x, name) for x in results if getattr(x, name) is not None]
        out[name] = sum(counts) if counts else ""
    out["longest_stop_s"] = round(max(longest_stop(x.trajectory, dt) for x in results), 9)
    return out


def _run_fleet_one(cfg: Any, spec: MethodSpec, episode: int, seed: int) -> dict[str, Any]:
    """The ``episodes.csv`` row of one fleet episode (the module docstring says how the
    fleet's figures fill the columns). ``wall_episode_s`` is the whole episode's; the
    relation and decision figures are per robot and tick."""
    import hashlib

    from orr_drake.diagram import build_fleet_diagram, release_diagram
    from orr_drake.evaluation.metrics import count_collisions, path_ratio, shortest_static_path
    from orr_drake.runner import simulate_fleet
    from orr_drake.timing import STAGE_CLOCK

    fleet = build_fleet_diagram(cfg, spec.method, seed=seed, method_kwargs=spec.method_kwargs())
    STAGE_CLOCK.reset()
    r = simulate_fleet(fleet)
    robot_ticks = max(sum(x.steps for x in r.robots), 1)
    hits = [max(int(x.collision), count_collisions(x.trajectory, cfg.robot.radius, fleet.layout.size,
                                                   fleet.layout.boxes, fleet.layout.circles))
            for x in r.robots]
    ok = [x.success and h == 0 for x, h in zip(r.robots, hits, strict=True)]
    optimal = float(sum(shortest_static_path(lay) for lay in fleet.robot_layouts))
    success = all(ok)
    collided = any(h > 0 for h in hits)
    switches = [x.fallback_switches for x in r.robots if x.fallback_switches is not None]
    gaps = [x.min_pedestrian_gap for x in r.robots if x.min_pedestrian_gap is not None]
    outcome = "success" if success else "collision" if collided else "timeout"
    decision = decision_stages_of(fleet.stacks[0].GetSubsystemByName("method"))
    release_diagram(fleet.diagram)
    return {
        "scenario": cfg.name, "method": spec.label, "episode": episode, "seed": seed, "outcome": outcome,
        "success": int(success), "collision": int(collided),
        "timeout": int(not success and not collided and any(x.timeout for x in r.robots)),
        "collisions": sum(h > 0 for h in hits), "path_length": r.total_path_length, "optimal_length": optimal,
        "path_ratio": path_ratio(r.total_path_length, optimal, success),
        "nav_time": max(x.nav_time for x in r.robots), "steps": r.steps,
        "min_clearance": min(x.min_clearance for x in r.robots),
        "fallback_switches": sum(switches) if switches else "",
        "discomfort_frequency": sum(x.discomfort_frequency for x in r.robots) / len(r.robots),
        "min_pedestrian_gap": min(gaps) if gaps else "",
        "trajectory_hash": hashlib.sha256("".join(x.trajectory_hash for x in r.robots).encode()).hexdigest(),
        "wall_episode_s": r.wall_s,
        "wall_relation_ms": 1e3 * STAGE_CLOCK.total(("relation_graph",)) / robot_ticks,
        "wall_decision_ms": 1e3 * STAGE_CLOCK.total(decision) / robot_ticks,
        "robots": len(r.robots), "robots_success": sum(ok), "min_robot_distance": r.min_robot_distance,
        "time_below_separation": r.time_below_separation, "robot_collisions": r.robot_collisions,
        "deadlocks": r.deadlocks, "robot_outcomes": "|".join(x.outcome for x in r.robots),
        **_nav_counts(r.robots, cfg.control_period_s),
        **dict.fromkeys(MOTION_COLUMNS, ""),
        "collided_with": "|".join(x.collided_with for x in r.robots) if collided else "",
    }


def format_cell(v: Any) -> str:
    """A cell of ``episodes.csv`` as written: floats to 9 decimals (``nan`` spelled out)."""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else repr(round(v, 9))
    return str(v)


def rows_to_csv(rows: list[dict[str, Any]]) -> str:
    """``episodes.csv`` text (floats rounded to 1e-9, so reruns compare textually)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(COLUMNS)
    for row in rows:
        w.writerow([format_cell(row[c]) for c in COLUMNS])
    return buf.getvalue()


def read_episodes(path: str | Path, text_columns: tuple[str, ...] = ()) -> list[dict[str, Any]]:
    """Rows of an ``episodes.csv`` with numbers parsed (empty → None); ``text_columns`` are
    kept as text besides the usual ones (a sweep.csv's JSON ``value``)."""
    path = Path(path)
    if not path.is_file():
        raise OrrError(f"{path}: no such episodes.csv (run `orr-nav evaluate ... --out DIR` first)")
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        missing = [c for c in ("scenario", "method", "episode", "success", "collision") if c not in
                   (reader.fieldnames or [])]
        if missing:
            raise OrrError(f"{path}: not an orr-nav episodes.csv (missing columns {', '.join(missing)})")
        rows = []
        for row in reader:
            parsed: dict[str, Any] = {}
            for k, v in row.items():
                if k in TEXT_COLUMNS or k in text_columns:
                    parsed[k] = v
                elif v == "":
                    parsed[k] = None
                else:
                    try:
                        parsed[k] = float(v)
                    except ValueError:
                        raise OrrError(f"{path}: column '{k}' holds '{v}', expected a number") from None
            rows.append(parsed)
    return rows


class PartialLog:
    """``episodes.partial.csv``: every finished row appended, flushed and synced to disk
    before the next one is reported, so a run stopped at any point (a signal, a crash, a
    power cut) keeps every episode it finished. At most the row being written can be cut
    short; ``read_partial_rows`` drops such a row."""

    def __init__(self, path: Path, rows: list[dict[str, Any]]) -> None:
        self.path = path
        # Start from a clean file holding exactly the kept rows (atomic: an old partial file
        # survives a failure here untouched).
        atomic_write_text(path, rows_to_csv(rows))
        self._f = path.open("a", encoding="utf-8", newline="")
        self._w = csv.writer(self._f, lineterminator="\n")

    def append(self, row: dict[str, Any]) -> None:
        self._w.writerow([format_cell(row[c]) for c in COLUMNS])
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


def read_partial_rows(path: Path, log: Any = print) -> list[dict[str, str]]:
    """The complete rows of a stopped run's ``episodes.partial.csv``, as the text written.

    A row that is cut short or malformed (a stop while it was being written) is dropped
    with a warning through ``log``; a file with another header gives no rows."""
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    elif lines:  # no newline at the end: the last row was still being written
        log(f"warning: {path}: dropped an unfinished last row")
        lines.pop()
    if not lines:
        return []
    reader = csv.reader(lines)
    header = next(reader)
    if tuple(header) != COLUMNS:
        log(f"warning: {path}: not written by this version (other columns); not reused")
        return []
    rows = []
    for k, fields in enumerate(reader, start=2):
        if len(fields) != len(COLUMNS) or not _well_formed(fields):
            log(f"warning: {path}: dropped malformed row {k}")
            continue
        rows.append(dict(zip(COLUMNS, fields, strict=True)))
    return rows


def _well_formed(fields: list[str]) -> bool:
    row = dict(zip(COLUMNS, fields, strict=True))
    if not row["scenario"] or not row["method"] or len(row["trajectory_hash"]) != 64:
        return False
    try:
        int(row["episode"]), int(row["seed"]), int(row["steps"])
        for c in ("success", "collision", "timeout", "path_length", "nav_time", *WALL_COLUMNS):
            float(row[c])
    except ValueError:
        return False
    return True


def _check_resume_identity(out: Path, identity: dict[str, Any], log: Any) -> None:
    """Refuse to resume rows run with other ``--set`` overrides or other method specs."""
    path = out / "episodes.partial.json"
    if not (out / "episodes.partial.csv").is_file():
        return
    if not path.is_file():
        log(f"warning: {path} is missing: cannot check that the rows were run with the same --set "
            "and methods")
        return
    try:
        before = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise OrrError(f"{path}: unreadable; move it away to resume without the check") from None
    checks = [("overrides", "--set overrides"), ("methods", "method specs")]
    if "numerics" in before:  # runs stopped before fingerprints were recorded lack it
        checks.append(("numerics", "floating-point kernels (another machine: "
                                   "provenance.numerics_fingerprint)"))
    for key, what in checks:
        if json.loads(json.dumps(identity[key])) != before.get(key):
            raise OrrError(f"--resume: the stopped run in {out} used other {what} "
                           f"({brief(before.get(key))}); rerun it with the same options, or use "
                           "another --out")


def _resumable_rows(out: Path, tasks: list[tuple], names: dict[str, str], log: Any = print
                    ) -> list[dict[str, Any]]:
    """Rows of ``out/episodes.partial.csv`` (a stopped run) that belong to ``tasks``, kept
    as the text they were written as, so a resumed run writes the same file. ``names``
    maps each task's scenario argument to the scenario name its rows carry."""
    wanted = {(names[t[0]], t[1].label, str(t[2]), str(t[3])) for t in tasks}
    seen: set[tuple[str, ...]] = set()
    rows, foreign = [], 0
    for r in read_partial_rows(out / "episodes.partial.csv", log):
        key = (r["scenario"], r["method"], r["episode"], r["seed"])
        if key not in wanted:
            foreign += 1
        elif key not in seen:
            seen.add(key)
            rows.append(r)
    if foreign:
        # Dropping them would lose finished work of a different command.
        raise OrrError(f"--resume: {out / 'episodes.partial.csv'} holds {foreign} finished episodes this "
                       "command does not ask for (other scenarios, methods, --episodes or --seed); resume "
                       "with the command that wrote it, or use another --out")
    return rows


def check_episodes_and_seed(episodes: Any, seed: Any) -> None:
    """One-line ``OrrError`` unless ``episodes >= 1`` and seeds ``seed .. seed + episodes - 1``
    are all valid episode seeds (integers in [0, 2^63))."""
    from orr_drake.seeding import MAX_SEED, seed_problem

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise OrrError(f"--episodes: expected an integer >= 1, got {episodes!r}")
    if seed_problem(seed) or seed + episodes > MAX_SEED:
        raise OrrError(f"--seed: expected an integer in [0, 2^63 - EPISODES], got {str(seed)[:40]}")


def check_layouts(scenarios: list[str], overrides: dict[str, Any] | None, episodes: int, seed: int) -> None:
    """One-line ``OrrError`` unless every scenario makes a layout for every episode seed
    ``seed .. seed + episodes - 1`` (a density whose furniture blocks every route, say), so
    that an evaluation or a sweep stops before any work rather than at the first such
    episode. Drawing a layout costs milliseconds; an episode draws the same one again."""
    from orr_drake.config import load_scenario
    from orr_drake.errors import LayoutError
    from orr_drake.plants.layout import generate_layout

    for name in scenarios:
        cfg = load_scenario(name, overrides)
        for i in range(episodes):
            try:
                generate_layout(cfg, seed + i)
            except LayoutError as e:
                raise OrrError(f"episode {i} (seed {seed + i}): {e}") from None


def evaluate(scenarios: list[str], methods: list[MethodSpec], episodes: int, seed: int, out_dir: str | Path,
             workers: int | None = None, progress: bool = True, log: Any = print,
             resume: bool = False, overrides: dict[str, Any] | None = None, backend: str = "process",
             address: str | None = None) -> dict[str, Any]:
    """Run every (scenario, method, episode), write ``episodes.csv``, ``summary.json``,
    ``summary.md`` and the plots into ``out_dir``; return the summary. ``resume`` reuses
    the rows of a stopped run's ``episodes.partial.csv`` instead of running them again
    (every row is a function of its scenario, method and seed, so the result is the same).
    ``backend``: "process" (local worker processes) or "ray" (Ray tasks on a local Ray, or
    on the cluster at ``address``; ``evaluation.ray_backend``), the same rows either way."""
    from orr_drake.config import load_scenario
    from orr_drake.evaluation.report import write_report
    check_episodes_and_seed(episodes, seed)
    if backend not in BACKENDS:
        raise OrrError(f"--backend: expected one of {', '.join(BACKENDS)}, got {brief(backend, 40)}")
    if address is not None and backend != "ray":
        raise OrrError("--address: names a Ray cluster; it needs --backend ray")
    # Bad names and overrides fail here, before any worker starts.
    names = [load_scenario(s, overrides).name for s in scenarios]
    check_layouts(scenarios, overrides, episodes, seed)
    labels = [m.label for m in methods]
    if len(set(labels)) != len(labels):
        raise OrrError(f"--methods: labels must be unique, got {', '.join(labels)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = [(s, m, i, seed + i) for i in range(episodes) for s in scenarios for m in methods]
    rows: list[dict[str, Any]] = []
    resumed = 0
    # Rows are bit-identical only between machines whose float kernels agree
    # (provenance.numerics_fingerprint): a resume elsewhere would mix two machines' rows.
    identity = {"overrides": dict(overrides or {}),
                "methods": {m.label: [m.method, m.policy] for m in methods},
                "numerics": numerics_fingerprint()}
    if resume:
        _check_resume_identity(out, identity, log)
        rows = _resumable_rows(out, tasks, dict(zip(scenarios, names, strict=True)), log)
        resumed = len(rows)
        done = {(r["scenario"], r["method"], int(r["episode"])) for r in rows}
        tasks = [t for t in tasks if (names[scenarios.index(t[0])], t[1].label, t[2]) not in done]
        log(f"resuming: {len(rows)} episodes reused from episodes.partial.csv, {len(tasks)} to run")
    workers = max(1, min(workers or os.cpu_count() or 1, max(len(tasks), 1)))
    write_json_atomic(out / "episodes.partial.json", identity)  # what the rows were run with
    partial = PartialLog(out / "episodes.partial.csv", rows)
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks), unit="episode", dynamic_ncols=True)

    def finished(row: dict[str, Any]) -> None:
        partial.append(row)  # on disk before it counts
        rows.append(row)
        if bar is not None:
            bar.update(1)

    stop: list[int] = []
    cluster_cpus = 0

    def on_signal(signum: int, _frame: Any) -> None:
        # Only note it: the loops below stop between episodes, keep every finished one and
        # clean up; a second signal changes nothing (it must not break the clean-up).
        if not stop:
            stop.append(signum)

    on_main = threading.current_thread() is threading.main_thread()  # signals: main thread only
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)} if on_main else {}
    try:
        if backend == "ray":
            from orr_drake.evaluation.ray_backend import run_on_ray

            cluster_cpus = run_on_ray(tasks, overrides, finished, lambda: bool(stop), workers, address,
                                      identity["numerics"], run_one, _init_worker)
        elif workers == 1:
            _init_worker(in_worker=False)
            for t in tasks:
                if stop:
                    break
                finished(run_one(*t, overrides))
        else:
            pool = ProcessPoolExecutor(workers, mp_context=get_context("forkserver"),
                                       initializer=_init_worker)
            try:
                pending = {pool.submit(run_one, *t, overrides) for t in tasks}
                while pending and not stop:
                    done, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                    for f in done:
                        finished(f.result())
                # Stopped: keep what finished meanwhile; the episodes still running are lost.
                for f in [f for f in pending if f.done() and not f.cancelled() and f.exception() is None]:
                    finished(f.result())
            finally:
                if stop:
                    for proc in list(getattr(pool, "_processes", {}).values()):
                        proc.terminate()
                pool.shutdown(wait=True, cancel_futures=True)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        partial.close()
        if bar is not None:
            bar.close()
    if stop:
        raise Stopped(f"stopped by {signal.Signals(stop[0]).name}: {len(rows)} finished episodes are in "
                      f"{partial.path}; rerun the same command with --resume to go on", stop[0])
    wall = time.perf_counter() - t0
    order = {m.label: k for k, m in enumerate(methods)}
    rows.sort(key=lambda r: (names.index(r["scenario"]), order[r["method"]], int(r["episode"])))
    atomic_write_text(out / "episodes.csv", rows_to_csv(rows))
    summary = write_report(out, read_episodes(out / "episodes.csv"), meta={
        "scenarios": scenarios, "methods": [m.__dict__ for m in methods], "episodes": episodes, "seed": seed,
        "workers": workers, "backend": backend,
        **({"ray_cluster_cpus": cluster_cpus} if backend == "ray" else {}),
        "wall_time_s": round(wall, 1), "resumed_episodes": resumed,
        "overrides": dict(overrides or {}), "numerics": identity["numerics"],
        "checkpoints": checkpoints_used(methods, names),
        # Summed over every row, resumed ones included: what the whole table cost.
        "episode_wall_sum_s": round(sum(float(r["wall_episode_s"]) for r in rows), 3)})
    # Only now that every final file is written may the record of finished episodes go.
    (out / "episodes.partial.csv").unlink(missing_ok=True)
    (out / "episodes.partial.json").unlink(missing_ok=True)
    log(f"evaluated {len(tasks)} episodes on {workers} workers in {wall:.0f} s -> {out}")
    return summary



def checkpoints_used(methods: list[MethodSpec], scenario_names: list[str]) -> dict[str, dict[str, Any]]:
    """For each learned method: per scenario, the checkpoint it ran (the given policy, or
    ``paths.default_policy``, what the loader picks), relative to the repository where it lies
    inside, with the file's SHA-256 prefix (``provenance.file_digest``)."""
    from orr_drake.methods.registry import default_checkpoint
    from orr_drake.paths import MODELS_DIR, default_policy
    from orr_drake.provenance import file_digest

    repo = MODELS_DIR.parent
    out: dict[str, dict[str, Any]] = {}
    for m in methods:
        owner = default_checkpoint(m.method)
        if m.policy is None and owner is None:
            continue
        per_scene = {}
        for name in scenario_names:
            path = Path(m.policy) if m.policy else default_policy(owner, name)
            shown = path.resolve()
            shown = shown.relative_to(repo) if shown.is_relative_to(repo) else shown
            per_scene[name] = {"path": str(shown),
                               "sha256": file_digest(path) if path.is_file() else None}
        out[m.label] = per_scene
    return out


def compare_episode_files(path_a: str | Path, path_b: str | Path) -> tuple[int, list[str]]:
    """Compare two ``episodes.csv`` files row by row on the rows both hold (same scenario,
    method, episode and seed), every column but the ``wall_*`` ones, as the text written.

    Returns ``(common_rows, differences)``, one line per differing cell.
    """
    def load(path: str | Path) -> dict[tuple[str, ...], dict[str, str]]:
        path = Path(path)
        if not path.is_file():
            raise OrrError(f"{path}: no such episodes file")
        with path.open(newline="") as f:
            reader = csv.DictReader(f)
            missing = [c for c in COLUMNS if c not in (reader.fieldnames or ()) and c not in LATER_COLUMNS]
            if missing:
                raise OrrError(f"{path}: missing columns {', '.join(missing)}")
            return {(r["scenario"], r["method"], r["episode"], r["seed"]): r for r in reader}

    a, b = load(path_a), load(path_b)
    common = [k for k in a if k in b]
    both = [c for c in COLUMNS if c not in WALL_COLUMNS
            and all(c in next(iter(rows.values()), {c: ""}) for rows in (a, b))]
    diffs = [f"{'/'.join(k)}: {c} {a[k][c]} != {b[k][c]}" for k in common for c in both
             if a[k][c] != b[k][c]]
    return len(common), diffs


__all__ = ["COLUMNS", "FLEET_COLUMNS", "MOTION_COLUMNS", "WALL_COLUMNS", "MethodSpec", "PartialLog",
           "check_episodes_and_seed",
           "check_layouts",
           "compare_episode_files", "evaluate",
           "format_cell", "read_episodes", "read_partial_rows", "rows_to_csv", "run_one"]
