"""The benchmark helpers run and report what they measured (no timing is asserted)."""

from __future__ import annotations

from pathlib import Path

import pytest

from orr_drake.bench.decision import STAGES, bench_decision


def test_bench_decision_carries_every_object_through_the_chain():
    out = bench_decision(10, ticks=5, warmup=30)
    assert set(STAGES) <= set(out) and out["total"]["median_ms"] > 0
    assert out["tracks"] == 10  # every circling object is confirmed and tracked
    assert out["graph_nodes"] == 12  # robot, goal and the tracks


def test_bench_layout_overrides_leave_the_scene_as_it_is():
    from orr_drake.bench.core import bench_layout

    plain, windowed = bench_layout(), bench_layout(overrides={"navigation.track_window_m": 3.0})
    assert windowed.seed == plain.seed and windowed.num_static == plain.num_static
    assert windowed.scenario.navigation.track_window_m == 3.0
    assert plain.scenario.navigation.track_window_m == 0.0
    out = bench_decision(10, ticks=5, warmup=30, overrides={"navigation.track_window_m": 3.0})
    assert out["tracks"] == 10  # the window bounds what D* Lite stamps, not what is tracked


def test_bench_cli_rejects_unknown_sections(capsys):
    from orr_drake.cli import main

    assert main(["bench", "--sections", "world,nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "nope" in err


def test_bench_policy_reaches_the_decision_and_loop_figures(monkeypatch, tmp_path, capsys):
    """``orr-nav bench --policy FILE`` times that checkpoint: the decision figures and the
    loop's ``orr`` episode load it (not the shipped one), and the JSON names it."""
    import json as _json

    import orr_drake.bench.decision as decision
    import orr_drake.bench.loop as loop
    from orr_drake.cli import main

    chosen = Path(__file__).resolve().parents[1] / "models" / "orr_indoor_dynamic" / "policy.pt"
    seen: list = []
    def fake_decision(n, ticks, policy, **kw):
        seen.append(("decision", policy))
        return {"total": {"median_ms": 1.0, "p99_ms": 1.0}, "tracks": n, "graph_nodes": n + 2,
                **{s: {"median_ms": 0.1, "p99_ms": 0.1} for s in decision.STAGES}}

    monkeypatch.setattr(decision, "bench_decision", fake_decision)
    monkeypatch.setattr(loop, "bench_episode", lambda method, policy=None: seen.append((method, policy))
                        or {"steps": 1, "tick_ms": 1.0, "first_tick_ms": 1.0, "build_s": 0.1})
    monkeypatch.setattr(loop, "bench_env", lambda: {"reset_median_ms": 3.0, "reset_layout_median_ms": 1.0,
                                                    "reset_plan_median_ms": 1.0, "step_ms": 1.0,
                                                    "steps_per_s": 1000.0})
    out = tmp_path / "bench.json"
    assert main(["bench", "--sections", "decision,loop", "--ticks", "10", "--policy", str(chosen),
                 "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    # Without the core sections the decision figures still carry their ratio to a reference tick.
    assert "reference tick" in printed.split("decision response")[1].splitlines()[0]
    assert "1.000 ms (" in printed and "x reference)" in printed
    assert {p for k, p in seen if k == "decision"} == {chosen}
    assert ("orr", str(chosen)) in seen and ("classical", None) in seen
    data = _json.loads(out.read_text())
    assert data["decision"]["policy"] == str(chosen) and data["loop"]["policy"] == str(chosen)
    assert data["decision"]["reference_tick"]["median_ms"] > 0


def test_bench_episode_reports_a_whole_episode():
    from orr_drake.bench.loop import bench_episode

    out = bench_episode("classical", scenario="corridor", seed=0)
    assert out["steps"] > 10 and out["tick_ms"] > 0 and out["first_tick_ms"] > 0 and out["build_s"] > 0


def test_bench_env_reports_resets_and_steps():
    from orr_drake.bench.loop import bench_env

    out = bench_env(steps=5, resets=1, scenario="corridor")
    assert out["steps"] == 5 and out["steps_per_s"] > 0 and out["reset_median_ms"] > 0
    assert out["reset_layout_median_ms"] > 0 and out["reset_plan_median_ms"] > 0


def test_latency_pie_from_a_bench_json(tmp_path, capsys):
    import importlib.util
    import json as _json

    spec = importlib.util.spec_from_file_location(
        "latency_pie", Path(__file__).resolve().parents[1] / "benchmarks" / "latency_pie.py")
    pie = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(pie)
    stages = {s: {"median_ms": 0.1 * (k + 1), "p99_ms": 1.0} for k, s in enumerate(pie.STAGES)}
    good = tmp_path / "bench.json"
    good.write_text(_json.dumps({"decision": {"60": {**stages, "total": {"median_ms": 4.5}}},
                                 "reference_tick": {"median_ms": 0.01}}))
    assert pie.main([str(good), str(tmp_path / "pie.png")]) == 0
    assert (tmp_path / "pie.png").stat().st_size > 1000
    bad = tmp_path / "other.json"
    bad.write_text(_json.dumps({"world_tick": {}}))
    assert pie.main([str(bad), str(tmp_path / "x.png")]) == 2
    assert "no decision figure at 60 objects" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


def test_bench_startup_times_whole_processes():
    from orr_drake.bench.startup import bench_startup

    out = bench_startup("classical", runs=1, scenario="corridor")
    assert out["runs"] == 1 and 0 < out["min_s"] == out["median_s"] == out["max_s"]
    with pytest.raises(ValueError, match="runs must be >= 1"):
        bench_startup("classical", runs=0)


def test_rollout_forward_times_three_batches_and_rejects_bad_flags(tmp_path, capsys):
    import importlib.util
    import json as _json

    spec = importlib.util.spec_from_file_location(
        "rollout_forward", Path(__file__).resolve().parents[1] / "benchmarks" / "rollout_forward.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    policy = str(Path(__file__).resolve().parents[1] / "models" / "no_orr_indoor_dynamic" / "policy.pt")
    assert bench.main(["--policy", policy, "--repeats", "1"]) == 0
    rows = [_json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [r["batch"] for r in rows] == [1, 2, 4] and all(r["forward_ms_median"] > 0 for r in rows)
    missing, foreign = tmp_path / "none.pt", tmp_path / "foreign.pt"
    foreign.write_text("not a checkpoint")
    for argv, what in ((["--repeats", "0"], "--repeats"), (["--policy", str(missing)], "--policy"),
                       (["--policy", str(foreign)], "foreign.pt")):
        assert bench.main(argv) == 2
        captured = capsys.readouterr()
        assert what in captured.err and "\n" not in captured.err.strip() and captured.out == ""


def test_loop_report_prints_the_reset_split(monkeypatch):
    from orr_drake.bench import loop, report

    episode = {"steps": 10, "tick_ms": 5.0, "first_tick_ms": 300.0, "build_s": 0.1}
    monkeypatch.setattr(loop, "bench_episode", lambda method, policy=None: dict(episode))
    monkeypatch.setattr(loop, "bench_env", lambda: {"reset_median_ms": 70.0, "reset_layout_median_ms": 12.0,
                                                    "reset_plan_median_ms": 8.0, "step_ms": 6.0,
                                                    "steps_per_s": 166.7})
    lines: list[str] = []
    report._run_loop_benchmark(lines.append, {"median_ms": 0.03})
    env_line = next(line for line in lines if "gym env" in line)
    assert "reset median 70 ms (target <= 100 ms: met; layout 12 ms, global plan 8 ms" in env_line
    assert "diagram and first observation ~50 ms" in env_line


def test_shipped_training_names_each_kind_of_step(tmp_path):
    import json

    from orr_drake.bench.report import shipped_training

    def folder(name, meta):
        (tmp_path / name).mkdir(parents=True)
        (tmp_path / name / "policy.pt").write_bytes(b"")
        (tmp_path / name / "metadata.json").write_text(json.dumps(meta))

    folder("orr_indoor_dynamic", {"method": "orr", "steps": 0, "wall_time_s": 60.0,
                                  "imitation": {"env_steps": 44798, "wall_time_s": 1200.0}})
    folder("dqn_slam_indoor_dynamic", {"method": "dqn_slam", "steps": 22000, "demo_transitions": 900,
                                       "wall_time_s": 600.0})
    folder("runs/long", {"method": "orr", "steps": 1000448, "wall_time_s": 100.0, "wall_time_total_s": 3600.0,
                         "init_policy": "models/orr_indoor_dynamic/policy.pt"})
    (tmp_path / "shipped.yaml").write_text("orr:\n  indoor_dynamic: runs/long/policy.pt\n")
    shipped, lines = shipped_training(tmp_path)
    dqn = next(line for line in lines if "folder dqn_slam_indoor_dynamic" in line)
    assert "900 demonstration steps + 22000 DQN steps" in dqn and "PPO" not in dqn
    warm = next(line for line in lines if "folder orr_indoor_dynamic" in line)
    assert "44798 DAgger env steps + 0 PPO steps" in warm and "21.0 min" in warm
    assert shipped["orr_indoor_dynamic"]["imitation_steps"] == 44798
    # The shipped run counts its whole training wall on top of its warm start's.
    long = next(line for line in lines if line.startswith("  shipped orr on indoor_dynamic"))
    assert "runs/long/policy.pt" in long and "81.0 min" in long
    assert "44798 DAgger env steps + 1000448 PPO steps" in long
    assert shipped["orr/indoor_dynamic"]["steps"] == 1000448


def test_shipped_selected_checkpoint_counts_its_own_steps_and_wall(tmp_path):
    """A curve's selected point ships with the steps and training wall its checkpoint stored
    (selected.json), not the run's endpoint figures, on top of a warm start under runs/."""
    import json

    from orr_drake.bench.report import checkpoint_training, shipped_training

    def folder(name, meta, policy="policy.pt"):
        (tmp_path / name).mkdir(parents=True, exist_ok=True)
        (tmp_path / name / policy).write_bytes(b"")
        (tmp_path / name / "metadata.json").write_text(json.dumps(meta))

    folder("runs/warm", {"method": "orr", "steps": 0,
                         "imitation": {"env_steps": 42989, "wall_time_s": 600.0}})
    folder("runs/long", {"method": "orr", "steps": 1000448, "wall_time_total_s": 9000.0,
                         "init_policy": "models/runs/warm/policy.pt"})
    (tmp_path / "runs/long/curve").mkdir()
    (tmp_path / "runs/long/curve/selected_policy.pt").write_bytes(b"")
    (tmp_path / "runs/long/curve/selected.json").write_text(json.dumps(
        {"policy": "selected_policy.pt", "steps": 204800, "training_wall_time_s": 1200.0}))
    (tmp_path / "shipped.yaml").write_text(
        "orr:\n  outdoor_semistructured: runs/long/curve/selected_policy.pt\n"
        "no_orr:\n  outdoor_semistructured: runs/long/policy.pt\n")
    picked = checkpoint_training(tmp_path / "runs/long/curve/selected_policy.pt")
    assert picked["steps"] == 204800 and picked["wall_time_s"] == 1200.0
    assert picked["init_policy"] == "models/runs/warm/policy.pt"  # the run's metadata underneath
    shipped, lines = shipped_training(tmp_path)
    assert shipped["orr/outdoor_semistructured"] == {
        "wall_time_s": 1800.0, "steps": 204800, "imitation_steps": 42989,
        "path": "runs/long/curve/selected_policy.pt"}
    # The endpoint of the same run: the run's whole wall, the same warm start.
    assert shipped["no_orr/outdoor_semistructured"]["wall_time_s"] == 9600.0
    line = next(x for x in lines if x.startswith("  shipped orr on outdoor_semistructured"))
    assert "30.0 min" in line and "42989 DAgger env steps + 204800 PPO steps" in line


def _benchmark(name: str):
    import importlib.util

    where = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, where)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_paired_values_pairs_a_sweeps_values_by_seed(tmp_path, capsys):
    import json as _json

    from orr_drake.evaluation.harness import COLUMNS

    bench = _benchmark("paired_values")
    first = [{"method": "m", "seed": s, "slip_v_rms": 1.0 + 0.1 * s} for s in range(4)]
    other = [{"method": "m", "seed": s, "slip_v_rms": 1.5 + 0.1 * s + (0.01 if s % 2 else -0.01)}
             for s in range(4)]
    other.append({"method": "m", "seed": 9, "slip_v_rms": 100.0})  # no partner: left out
    d = bench.paired_differences(first, other, "m", "slip_v_rms")
    assert d["n"] == 4 and d["diff"] == pytest.approx(0.5) and d["lo"] < 0.5 < d["hi"] and d["p"] < 0.001
    assert bench.paired_differences(first, other, "nobody", "slip_v_rms")["n"] == 0
    # A sweep kept as its sweep.csv, the way docs/results holds them.
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    meta = {"scenario": "s", "param": "robot.pid_kp", "values": [0, 1.5], "episodes": 2, "seed": 0,
            "methods": [{"label": "m", "method": "m", "policy": None}]}
    (sweep / "sweep.json").write_text(_json.dumps(meta))
    lines = [",".join(("value", *COLUMNS))]
    for value, slip in ((0, (1.0, 1.2)), (1.5, (2.0, 2.4))):
        for seed, x in enumerate(slip):
            row = dict.fromkeys(COLUMNS, "")
            row.update(scenario="s", method="m", episode=seed, seed=seed, outcome="success", success=1,
                       collision=0, timeout=0, trajectory_hash="a" * 64, slip_v_rms=x)
            lines.append(",".join((_json.dumps(value), *(str(row[c]) for c in COLUMNS))))
    (sweep / "sweep.csv").write_text("\n".join(lines) + "\n")
    assert bench.main([str(sweep), "--metrics", "slip_v_rms"]) == 0
    out = capsys.readouterr().out
    assert "| m | slip_v_rms | 1.5 | 2 | 1.1 | 2.2 | +1.1 " in out
    assert bench.main([str(sweep), "--metrics", "nonsense"]) == 2
    assert "--metrics: unknown column(s) nonsense" in capsys.readouterr().err
    assert bench.main([str(tmp_path / "none")]) == 2


def test_collision_kinds_replays_the_collisions_of_one_method(tmp_path, capsys):
    from orr_drake.evaluation.harness import MethodSpec, evaluate

    bench = _benchmark("collision_kinds")
    evaluate(["campus"], [MethodSpec.parse("goal_seeker")], 1, 1, tmp_path / "e", workers=1, progress=False,
             log=lambda *_: None)
    assert bench.main([str(tmp_path / "e" / "episodes.csv"), "goal_seeker"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("campus goal_seeker: 1 collisions: ") and "(1 of 1 replayed bit for bit)" in out
    assert bench.main([str(tmp_path / "e" / "episodes.csv"), "goal_seeker", "--detail"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    # The goal seeker drives straight at 0.8 m/s into what stands in its way, ahead of it.
    assert first.startswith("campus goal_seeker seed 1: static at +") and "deg, v +0.80 m/s" in first
    assert bench.main([str(tmp_path / "e" / "episodes.csv"), "nobody"]) == 2
    assert "no episodes of method 'nobody'" in capsys.readouterr().err


def test_collision_kinds_views_draw_the_recorded_episodes(tmp_path, capsys):
    from orr_drake.evaluation.harness import MethodSpec, evaluate

    bench = _benchmark("collision_kinds")
    evaluate(["campus"], [MethodSpec.parse("goal_seeker")], 1, 1, tmp_path / "e", workers=1, progress=False,
             log=lambda *_: None)
    file, png = str(tmp_path / "e" / "episodes.csv"), tmp_path / "v.png"
    assert bench.main([file, "goal_seeker", "--views", str(png)]) == 0  # its one collision, seed 1
    assert png.stat().st_size > 0 and capsys.readouterr().out == f"wrote {png}\n"
    assert bench.main([file, "goal_seeker", "--seeds", "7", "--views", str(png)]) == 2
    assert "no episode of 'goal_seeker' with seed 7" in capsys.readouterr().err
    assert bench.main([file, "goal_seeker", "--seeds", "x", "--views", str(png)]) == 2
    assert "--seeds: expected comma-separated integers" in capsys.readouterr().err


def test_paired_outcomes_pairs_two_recordings_by_seed(tmp_path, capsys):
    from orr_drake.evaluation.harness import COLUMNS

    bench = _benchmark("paired_outcomes")

    def write(path, method, successes):
        lines = [",".join(COLUMNS)]
        for seed, ok in enumerate(successes):
            row = dict.fromkeys(COLUMNS, "")
            row.update(scenario="s", method=method, episode=seed, seed=seed,
                       outcome="success" if ok else "collision", success=int(ok), collision=int(not ok),
                       timeout=0, trajectory_hash="a" * 64)
            lines.append(",".join(str(row[c]) for c in COLUMNS))
        path.write_text("\n".join(lines) + "\n")

    write(tmp_path / "a.csv", "new", [1, 1, 1, 0])
    write(tmp_path / "b.csv", "old", [1, 0, 0, 0])
    assert bench.main([str(tmp_path / "a.csv"), "new", "old", "--b-file", str(tmp_path / "b.csv")]) == 0
    out = capsys.readouterr().out
    assert "| s | success | 4 | 75 | 25 | +50 |" in out and "| 2 / 0 |" in out
    assert bench.main([str(tmp_path / "a.csv"), "new", "old"]) == 2  # B is not in A's file
    assert "no episodes of method 'old'" in capsys.readouterr().err
    assert bench.main([str(tmp_path / "a.csv"), "new", "new", "--b-file", str(tmp_path / "b.csv")]) == 2


def test_join_episodes_relabels_and_refuses_a_seed_twice(tmp_path, capsys):
    from orr_drake.evaluation.harness import COLUMNS, read_episodes

    bench = _benchmark("join_episodes")

    def write(path, method, n, scenario="s"):
        lines = [",".join(COLUMNS)]
        for seed in range(n):
            row = dict.fromkeys(COLUMNS, "")
            row.update(scenario=scenario, method=method, episode=seed, seed=seed, outcome="success",
                       success=1, collision=0, timeout=0, nav_time=1.25 + seed, trajectory_hash="a" * 64)
            lines.append(",".join(str(row[c]) for c in COLUMNS))
        path.write_text("\n".join(lines) + "\n")

    write(tmp_path / "new.csv", "l0.1", 3)
    write(tmp_path / "old.csv", "orr", 3)
    out = tmp_path / "j" / "episodes.csv"
    assert bench.main([str(out), str(tmp_path / "new.csv"), f"{tmp_path / 'old.csv'}:s:orr=l0.4"]) == 0
    rows = read_episodes(out)
    assert [r["method"] for r in rows] == ["l0.1"] * 3 + ["l0.4"] * 3
    assert [r["nav_time"] for r in rows[3:]] == [1.25, 2.25, 3.25]  # every other cell as recorded
    assert "wrote 6 rows" in capsys.readouterr().out
    before = out.read_text()
    for bad, says in (([str(tmp_path / "new.csv"), str(tmp_path / "new.csv")], "also in"),
                      ([f"{tmp_path / 'old.csv'}:s:nobody=x"], "no episodes of method 'nobody'"),
                      ([f"{tmp_path / 'old.csv'}:s"], "expected FILE or FILE:SCENARIO:METHOD=LABEL"),
                      ([str(tmp_path / "none.csv")], "no such episodes.csv")):
        assert bench.main([str(out), *bad]) == 2
        assert says in capsys.readouterr().err
    assert out.read_text() == before  # nothing written on bad input
