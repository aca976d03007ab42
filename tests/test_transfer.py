"""orr-nav transfer: DAgger on a scene from scratch against fine-tuning a policy of another."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from test_evaluation import _short_corridor  # noqa: E402

from orr_drake.cli import main  # noqa: E402
from orr_drake.errors import OrrError  # noqa: E402
from orr_drake.evaluation.transfer import transfer_experiment  # noqa: E402
from orr_drake.learning.imitation import DaggerConfig, run_dagger  # noqa: E402
from orr_drake.learning.train import policy_config_for  # noqa: E402
from orr_drake.policy.checkpoint import load_policy  # noqa: E402

MODELS = Path(__file__).resolve().parent.parent / "models"
SOURCE = MODELS / "orr_indoor_dynamic" / "policy.pt"
TINY = {"grad_steps": 2, "batch_size": 16}


def test_dagger_from_an_init_policy_starts_from_its_weights_and_keeps_each_round(tmp_path):
    source, config = load_policy(SOURCE)
    kwargs = {"scenario": str(_short_corridor(tmp_path)), "relation_features": True, "reward": "two_layer"}
    cfg = DaggerConfig(iterations=2, episodes=1, beta0=0.5, grad_steps=1, batch_size=16, lr=0.0)
    record = run_dagger(config, kwargs, tmp_path / "ft", seed=100_000, cfg=cfg, workers=1, torch_threads=1,
                        log=lambda _: None, init_policy=SOURCE, keep_rounds=True)
    assert [r["round"] for r in record["history"]] == [0, 1]
    assert record["history"][1]["wall_s"] >= record["history"][0]["wall_s"] > 0
    for k in (0, 1):  # lr 0: every round's policy is still the source's weights
        kept, _ = load_policy(tmp_path / "ft" / "rounds" / f"round_{k}.pt")
        assert all(torch.equal(a, b) for a, b in zip(kept.state_dict().values(), source.state_dict().values(),
                                                     strict=True))
    other = policy_config_for("no_orr", config["sizes"])
    with pytest.raises(OrrError, match="field 'config'"):
        run_dagger(other, kwargs, tmp_path / "x", seed=0, cfg=cfg, workers=1, init_policy=SOURCE)


def test_transfer_experiment_times_both_arms_to_the_target(tmp_path):
    scen = str(_short_corridor(tmp_path))
    out = tmp_path / "transfer"
    said = []
    summary = transfer_experiment(SOURCE, scen, "orr", out, rounds=1, episodes_per_round=1,
                                  validation_episodes=1, workers=1, progress=False, log=said.append,
                                  dagger_overrides=TINY)
    points = summary["points"]
    assert [p["env_steps"] for p in points["fine-tune"]][0] == 0  # the source zero-shot
    assert len(points["scratch"]) == 1 and len(points["fine-tune"]) == 2
    assert points["scratch"][0]["env_steps"] > 0
    assert summary["target_success_pct"] == points["scratch"][0]["success_pct"]["mean"]
    assert summary["meta"]["dagger"]["fine-tune"]["beta0"] == 0.5
    with (out / "transfer.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["arm"] for r in rows] == ["scratch", "fine-tune", "fine-tune"]
    for name in ("summary.md", "summary.json", "transfer.png"):
        assert (out / name).is_file()
    # A rerun reuses both arms and every point.
    again = []
    transfer_experiment(SOURCE, scen, "orr", out, rounds=1, episodes_per_round=1, validation_episodes=1,
                        workers=1, progress=False, log=again.append, dagger_overrides=TINY)
    assert not again
    # A given target: each arm is timed to its first point at or above it, or not reached.
    summary = transfer_experiment(SOURCE, scen, "orr", out, rounds=1, episodes_per_round=1,
                                  validation_episodes=1, workers=1, progress=False, log=again.append,
                                  dagger_overrides=TINY, target_success=100.0)
    assert not again  # the same arms: only the target changed
    for arm in ("scratch", "fine-tune"):
        hit = [p for p in points[arm] if p["success_pct"]["mean"] >= 100.0]
        assert summary["reached"][arm] == (None if not hit else {"env_steps": hit[0]["env_steps"],
                                                                 "wall_s": hit[0]["wall_s"]})
    if summary["reached"]["scratch"] is None:
        assert summary["saved"]["env_steps"] is None and "not reached" in (out / "summary.md").read_text()
    # Evaluated as another method: new points and files of their own, the arms reused.
    said = []
    raw = transfer_experiment(SOURCE, scen, "orr", out, rounds=1, episodes_per_round=1, validation_episodes=1,
                              workers=1, progress=False, log=said.append, dagger_overrides=TINY,
                              evaluate_as="orr_raw")
    assert not any("DAgger rounds" in str(s) for s in said) and raw["meta"]["evaluated_as"] == "orr_raw"
    assert (out / "scratch" / "points_orr_raw" / "0" / "episodes.csv").is_file()
    for name in ("summary_orr_raw.md", "summary_orr_raw.json", "transfer_orr_raw.csv",
                 "transfer_orr_raw.png"):
        assert (out / name).is_file()
    assert "evaluated as `orr_raw`" in (out / "summary_orr_raw.md").read_text()
    # Another source is another fine-tune arm: rerun, its old points gone; scratch reused.
    other = tmp_path / "other.pt"
    torch.save({**torch.load(SOURCE, weights_only=True), "note": "another file"}, other)  # same weights
    said = []
    transfer_experiment(other, scen, "orr", out, rounds=1, episodes_per_round=1, validation_episodes=1,
                        workers=1, progress=False, log=said.append, dagger_overrides=TINY)
    assert any("fine-tune arm, 1 DAgger rounds" in str(s) for s in said)
    assert not any("scratch arm" in str(s) for s in said)
    (out / "scratch" / "dagger.json").write_text("{not json")
    with pytest.raises(OrrError, match="dagger.json: not a JSON record"):
        transfer_experiment(SOURCE, scen, "orr", out, rounds=1, episodes_per_round=1, validation_episodes=1,
                            workers=1, progress=False, log=said.append, dagger_overrides=TINY)


@pytest.mark.parametrize("argv,message", [
    (["--source", "NOPE.pt", "--scenario", "office"], "--source: no policy checkpoint"),
    (["--source", str(SOURCE), "--scenario", "no_such_scene"], "no_such_scene"),
    (["--source", str(SOURCE), "--scenario", "office", "--method", "ppo"], "--method: expected orr"),
    (["--source", str(SOURCE), "--scenario", "office", "--method", "no_orr"], "field 'config'"),
    (["--source", str(SOURCE), "--scenario", "office", "--rounds", "0"], "--rounds: expected an"),
    (["--source", str(SOURCE), "--scenario", "office", "--target-success", "150"], "--target-success"),
    (["--source", str(SOURCE), "--scenario", "office", "--evaluate-as", "classical"], "--evaluate-as"),
])
def test_transfer_bad_input_is_one_line(tmp_path, capsys, argv, message):
    assert main(["transfer", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "o" / "scratch").exists()  # nothing was run
