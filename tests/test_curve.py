"""orr-nav curve: a training run's checkpoints exported and evaluated on validation seeds."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_evaluation import _short_corridor  # noqa: E402
from test_policy import StubNavEnv  # noqa: E402

from orr_drake.cli import main  # noqa: E402
from orr_drake.errors import OrrError  # noqa: E402
from orr_drake.evaluation.curve import SELECTION_RULE, learning_curve, pick_checkpoints, select_point  # noqa: E402
from orr_drake.learning.train import export_checkpoint_policy, train  # noqa: E402
from orr_drake.policy.checkpoint import load_policy  # noqa: E402
from orr_drake.provenance import file_digest  # noqa: E402


def test_pick_checkpoints_takes_the_first_at_or_after_each_multiple(tmp_path):
    for steps in (1024, 9216, 10240, 11264, 20480, 30720, 31744):
        (tmp_path / f"ppo_{steps}_steps.pt").write_bytes(b"")
    (tmp_path / "ppo_x_steps.pt").write_bytes(b"")
    assert [s for s, _ in pick_checkpoints(tmp_path, 10_000)] == [10240, 20480, 30720]
    assert pick_checkpoints(tmp_path / "none", 10) == []


def test_curve_of_a_tiny_run(tmp_path):
    run = tmp_path / "run"
    train(StubNavEnv, "orr", steps=256, seed=0, out_dir=run, n_envs=1, n_steps=128, batch_size=64,
          n_epochs=1, checkpoint_every=128, progress=False)
    ckpt = run / "checkpoints" / "ppo_128_steps.pt"
    info = export_checkpoint_policy(ckpt, tmp_path / "p.pt")
    assert info["steps"] == 128 and info["wall_time_s"] > 0
    load_policy(tmp_path / "p.pt")  # weights only, the same network
    with pytest.raises(OrrError, match="not an orr_drake training checkpoint"):
        export_checkpoint_policy(tmp_path / "p.pt", tmp_path / "q.pt")
    scen = str(_short_corridor(tmp_path))
    out = tmp_path / "curve"
    curve = learning_curve(run, scen, "orr", out, every=128, episodes=1, seed=10**9,
                           init=tmp_path / "p.pt",
                           workers=1, progress=False, log=lambda *_: None)
    assert curve["values"] == [0, 128, 256]
    with (out / "curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["steps"]) for r in rows] == [0, 128, 256]
    assert all(0.0 <= float(r["success_pct"]) <= 100.0 for r in rows)
    for name in ("curve.png", "summary.md", "summary.json"):
        assert (out / name).is_file()
    chosen = json.loads((out / "selected.json").read_text())
    assert chosen["steps"] in (128, 256) and chosen["rule"] == SELECTION_RULE
    assert chosen["steps"] == select_point(curve_rows(rows))["steps"]
    # selected.json is the selected policy's metadata: the run's seed, command and commit,
    # the checkpoint's training wall and the file's digest.
    run_meta = json.loads((run / "metadata.json").read_text())
    assert chosen["training"]["seed"] == run_meta["seed"] == 0
    assert chosen["training"]["command"] == run_meta["command"]
    assert chosen["training"]["git_commit"] == run_meta["git_commit"]
    assert chosen["training_wall_time_s"] == pytest.approx(
        float(next(r["wall_time_s"] for r in rows if int(r["steps"]) == chosen["steps"])), abs=0.06)
    assert chosen["sha256"] == file_digest(out / "selected_policy.pt")
    load_policy(out / "selected_policy.pt")  # weights only
    picked = out / "policies" / f"{chosen['steps']}.pt"
    assert (out / "selected_policy.pt").read_bytes() == picked.read_bytes()
    assert list((out / "tb").iterdir())
    # A rerun reuses every point already evaluated (nothing logged as run again).
    said = []
    learning_curve(run, scen, "orr", out, every=128, episodes=1, seed=10**9,
                           init=tmp_path / "p.pt",
                   workers=1, progress=False, log=said.append)
    assert not any("steps" in str(s) for s in said)


def curve_rows(csv_rows):
    return [{"steps": int(r["steps"]), "success_pct": {"mean": float(r["success_pct"])},
             "collision_pct": {"mean": float(r["collision_pct"])}} for r in csv_rows]


def test_select_point_takes_the_best_validation_success_then_fewest_collisions_then_longest():
    def row(steps, success, collision):
        return {"steps": steps, "success_pct": {"mean": success}, "collision_pct": {"mean": collision}}

    rows = [row(0, 100.0, 0.0), row(100, 90.0, 10.0), row(200, 96.0, 4.0), row(300, 96.0, 2.0),
            row(400, 96.0, 2.0), row(500, 80.0, 20.0), row(600, float("nan"), float("nan"))]
    # never the warm start; 96 / 2 twice: the longer-trained
    assert select_point(rows) == {"steps": 400, "success_pct": 96.0, "collision_pct": 2.0}
    assert select_point(rows[:4])["steps"] == 300
    assert select_point([row(0, 100.0, 0.0)]) is None


def test_pick_checkpoints_over_checkpoints_and_snapshots(tmp_path):
    ckpts, snaps = tmp_path / "checkpoints", tmp_path / "snapshots"
    ckpts.mkdir(), snaps.mkdir()
    for steps in (10240, 30720):
        (snaps / f"ppo_{steps}_steps.pt").write_bytes(b"")
    for steps in (30720, 31744):
        (ckpts / f"ppo_{steps}_steps.pt").write_bytes(b"")
    picked = pick_checkpoints([ckpts, snaps], 10_000)
    assert [s for s, _ in picked] == [10240, 30720]
    assert picked[1][1].parent == ckpts  # the same steps in both: the full checkpoint


def test_snapshots_keep_the_first_checkpoint_after_each_multiple_without_the_optimizer(tmp_path):
    import torch

    from orr_drake.learning.train import latest_checkpoint

    run = tmp_path / "run"
    kw = dict(seed=0, out_dir=run, n_envs=1, n_steps=64, batch_size=64, n_epochs=1, checkpoint_every=64,
              snapshot_every=128, progress=False)
    train(StubNavEnv, "orr", steps=256, **kw)
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == ["ppo_128_steps.pt", "ppo_256_steps.pt"]
    snap = torch.load(run / "snapshots" / "ppo_128_steps.pt", weights_only=True)
    full = torch.load(run / "checkpoints" / "ppo_128_steps.pt", weights_only=True)
    assert "optimizer" not in snap and "optimizer" in full
    assert all(torch.equal(snap["policy"][k], v) for k, v in full["policy"].items())
    assert latest_checkpoint(run / "checkpoints").name == "ppo_256_steps.pt"
    # Resumed, the multiples behind it are not taken again; the next one is.
    train(StubNavEnv, "orr", steps=384, **kw)
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == [
        "ppo_128_steps.pt", "ppo_256_steps.pt", "ppo_384_steps.pt"]
    # A multiple whose snapshot is missing (killed between the two writes) gets the resumed
    # checkpoint as its point.
    (run / "snapshots" / "ppo_384_steps.pt").unlink()
    train(StubNavEnv, "orr", steps=448, **kw)
    assert (run / "snapshots" / "ppo_384_steps.pt").is_file()
    assert not (run / "snapshots" / "ppo_448_steps.pt").exists()
    # A curve drawn after the checkpoints are gone reads the snapshots.
    for p in (run / "checkpoints").iterdir():
        p.unlink()
    info = export_checkpoint_policy(run / "snapshots" / "ppo_256_steps.pt", tmp_path / "p.pt")
    assert info["steps"] == 256 and info["wall_time_s"] > 0
    load_policy(tmp_path / "p.pt")
    picked = pick_checkpoints([run / "checkpoints", run / "snapshots"], 128)
    assert [s for s, _ in picked] == [128, 256, 384]  # 448's checkpoint is gone with the others


@pytest.mark.parametrize("argv,message", [
    (["curve", "RUN", "--method", "classical"], "--method: expected a learned method"),
    (["curve", "NO_SUCH_DIR"], "is not a training run directory"),
    (["curve", "RUN", "--every", "0"], "--every: expected an integer >= 1"),
])
def test_curve_bad_input_is_one_line(tmp_path, capsys, argv, message):
    (tmp_path / "RUN" / "checkpoints").mkdir(parents=True)
    argv = [str(tmp_path / a) if a in ("RUN", "NO_SUCH_DIR") else a for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1


def test_training_success_is_read_from_the_runs_tensorboard(tmp_path):
    from torch.utils.tensorboard import SummaryWriter

    from orr_drake.evaluation.curve import _at, training_success

    writer = SummaryWriter(str(tmp_path / "tb" / "orr_0"))
    for step, value in [(1024, 0.25), (2048, 0.5), (3072, 0.75)]:
        writer.add_scalar("rollout/success_rate", value, step)
    writer.close()
    series = training_success(tmp_path / "tb")
    assert series == [(1024, 25.0), (2048, 50.0), (3072, 75.0)]
    assert _at(series, 2500) == 50.0 and _at(series, 0) != _at(series, 0)  # NaN for the warm start
    assert training_success(tmp_path / "nowhere") == []


def test_a_rerun_keeps_an_evaluated_selected_policy_with_the_same_weights(tmp_path):
    # The evaluation that judged selected_policy.pt recorded its SHA-256; a rerun of the
    # curve (new points, provenance backfilled) must not rewrite the same weights as new bytes.
    from orr_drake.policy.checkpoint import same_checkpoint

    run = tmp_path / "run"
    train(StubNavEnv, "orr", steps=256, seed=0, out_dir=run, n_envs=1, n_steps=128, batch_size=64,
          n_epochs=1, checkpoint_every=128, progress=False)
    scen = str(_short_corridor(tmp_path))
    out = tmp_path / "curve"
    quiet = dict(every=128, episodes=1, seed=10**9, workers=1, progress=False, log=lambda *_: None)
    learning_curve(run, scen, "orr", out, **quiet)
    selected = out / "selected_policy.pt"
    # the same payload in other bytes, as files saved before stable archive names
    payload = torch.load(selected, weights_only=True)
    torch.save(payload, tmp_path / "other_name.pt")
    old = (tmp_path / "other_name.pt").read_bytes()
    assert old != selected.read_bytes() and same_checkpoint(tmp_path / "other_name.pt", selected)
    selected.write_bytes(old)
    learning_curve(run, scen, "orr", out, **quiet)
    assert selected.read_bytes() == old
    assert json.loads((out / "selected.json").read_text())["sha256"] == file_digest(selected)
    # different weights are replaced
    state = payload["state_dict"]
    payload["state_dict"] = {k: v + 1 if v.is_floating_point() else v for k, v in state.items()}
    torch.save(payload, selected)
    picked = out / "policies" / f"{json.loads((out / 'selected.json').read_text())['steps']}.pt"
    assert not same_checkpoint(selected, picked)
    learning_curve(run, scen, "orr", out, **quiet)
    chosen = json.loads((out / "selected.json").read_text())
    assert selected.read_bytes() == (out / "policies" / f"{chosen['steps']}.pt").read_bytes()
    assert not same_checkpoint(selected, tmp_path / "missing.pt")


def test_same_checkpoint_compares_payloads_not_bytes(tmp_path):
    from orr_drake.policy.checkpoint import same_checkpoint

    base = {"format": "f", "config": {"sizes": [8, 90]}, "state_dict": {"w": torch.ones(2)},
            "extra": [torch.zeros(1), 3]}
    torch.save(base, tmp_path / "a.pt")
    torch.save(base, tmp_path / "b_other_name.pt")
    assert same_checkpoint(tmp_path / "a.pt", tmp_path / "b_other_name.pt")
    for change in ({"extra": [torch.ones(1), 3]}, {"config": {"sizes": [8, 91]}},
                   {"state_dict": {"w": torch.ones(2, dtype=torch.float64)}}):
        torch.save({**base, **change}, tmp_path / "c.pt")
        assert not same_checkpoint(tmp_path / "a.pt", tmp_path / "c.pt"), change
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    assert not same_checkpoint(tmp_path / "a.pt", tmp_path / "bad.pt")
