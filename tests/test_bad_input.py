"""A corpus of malformed inputs: each is one line on stderr, exit status 2, no traceback,
nothing written, and no hang.

Every case runs ``orr-nav`` in-process on a command line (and the files it names, made in
a fresh directory). A 60 s alarm guards each case against a hang: the inputs here used to
allocate hundreds of GB, loop for hours or run whole episodes before failing. The classes
of input covered are listed in README's "Bad input" table.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest
import torch

from orr_drake.cli import main
from orr_drake.policy.checkpoint import POLICY_FORMAT

LAUGHS = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{c}: &{c} [{', '.join(['*' + p] * 9)}]\n" for p, c in zip("abcdefgh", "bcdefghi", strict=True))

#: name -> file text (str) or bytes, made in the case's directory before it runs.
FILES: dict[str, str | bytes] = {
    "binary.yaml": bytes(range(256)),
    "latin1.yaml": "name: caf\xe9\n".encode("latin-1"),
    "broken.yaml": "name: [unclosed\n",
    "duplicate.yaml": "name: a\nname: b\n",
    "toplist.yaml": "- 1\n- 2\n",
    "laughs.yaml": LAUGHS,
    "unknown_key.yaml": "name: x\ncolour: red\n",
    "nested_unknown.yaml": "name: x\nrobot: {wheels: 3}\n",
    "wrong_type.yaml": "name: x\ncontrol_period_s: fast\n",
    "nan_field.yaml": "name: x\nrobot: {v_max: .nan}\n",
    "huge_room.yaml": "name: x\nworld: {size: [100000, 100000]}\n",
    "zero_weights.yaml": "name: x\nstatic: {density: 0.5, kinds: [{name: a, weight: 0}]}\n",
    "not_a_csv/episodes.csv": "hello\n",
    "junk.pt": b"not a checkpoint",
    "absurd.pt": b"",  # written by _absurd_checkpoint
    "orr_trained.pt": b"",  # a copy of the shipped orr policy
}

SET = "--set"
CASES: dict[str, list[str]] = {
    # scenario names and files
    "unknown scenario": ["run", "nowhere"],
    "missing yaml": ["run", "{d}/missing.yaml"],
    "directory as scenario": ["run", "{d}/not_a_csv"],
    "binary yaml": ["run", "{d}/binary.yaml"],
    "latin-1 yaml": ["run", "{d}/latin1.yaml"],
    "invalid yaml": ["run", "{d}/broken.yaml"],
    "duplicate key": ["run", "{d}/duplicate.yaml"],
    "top-level list": ["run", "{d}/toplist.yaml"],
    "billion laughs": ["run", "{d}/laughs.yaml"],
    "unknown key": ["run", "{d}/unknown_key.yaml"],
    "nested unknown key": ["run", "{d}/nested_unknown.yaml"],
    "wrong type": ["run", "{d}/wrong_type.yaml"],
    "nan in file": ["run", "{d}/nan_field.yaml"],
    "huge room in file": ["run", "{d}/huge_room.yaml"],
    "all weights zero": ["run", "{d}/zero_weights.yaml"],
    "evaluate bad scenario": ["evaluate", "nowhere", "--methods", "classical", "--out", "{d}/ev"],
    # numeric fields through --set: non-finite, out of range, would hang or exhaust memory
    "v_min nan": ["run", "office", SET, "robot.v_min=.nan"],
    "v_max inf": ["run", "office", SET, "robot.v_max=.inf"],
    "a_motor nan": ["run", "office", SET, "robot.a_motor=.nan"],
    "track_width inf": ["run", "office", SET, "robot.track_width=.inf"],
    "odometry_sigma nan": ["run", "office", SET, "robot.odometry_sigma=.nan"],
    "v_min below -v_max": ["run", "office", SET, "robot.v_min=-5"],
    "time limit nan": ["run", "office", SET, "task.time_limit_s=.nan"],
    "time limit inf": ["run", "office", SET, "task.time_limit_s=.inf"],
    "time limit huge": ["run", "office", SET, "task.time_limit_s=1e9"],
    "control period nan": ["run", "office", SET, "control_period_s=.nan"],
    "control period 1e-9": ["run", "office", SET, "control_period_s=1e-9"],
    "too many ticks": ["run", "office", SET, "control_period_s=0.005", SET, "task.time_limit_s=3600"],
    "lidar sigma nan": ["run", "office", SET, "sensors.lidar.sigma=.nan"],
    "lidar range inf": ["run", "office", SET, "sensors.lidar.range_max=.inf"],
    "ten million beams": ["run", "office", SET, "sensors.lidar.beams=10000000"],
    "imu noise inf": ["run", "office", SET, "sensors.imu.noise_deg_s=.inf"],
    "room inf": ["run", "office", SET, "world.size=[.inf, .inf]"],
    "room 100 km": ["run", "office", SET, "world.size=[100000, 100000]"],
    "friction inf": ["run", "office", SET, "world.friction=.inf"],
    "pedestrian speed inf": ["run", "office", SET, "pedestrians.speed=.inf"],
    "100000 pedestrians": ["run", "office", SET, "pedestrians.count=100000"],
    "negative radius": ["run", "office", SET, "robot.radius=-1"],
    "range lo > hi": ["run", "office", SET, "pedestrians.speed=[2, 1]"],
    "furniture beyond count": ["run", "outdoor_semistructured", SET, "static.density=90"],
    "miss rate above 1": ["run", "office", SET, "sensors.detector.miss_rate=2"],
    # --set syntax
    "set without =": ["run", "office", SET, "robot.v_max"],
    "set empty key": ["run", "office", SET, "=3"],
    "set bad yaml": ["run", "office", SET, "robot.v_max=[1,"],
    "set inside a number": ["run", "office", SET, "control_period_s.x=1"],
    # seeds
    "negative seed": ["run", "office", "--seed", "-1"],
    "seed 2^63": ["run", "office", "--seed", str(2**63)],
    "seed 2^64 aliasing 0": ["run", "office", "--seed", str(2**64)],
    "seed not an integer": ["run", "office", "--seed", "1.5"],
    "evaluate seed too big": ["evaluate", "office", "--methods", "classical", "--seed", str(2**63 - 1),
                              "--episodes", "2", "--out", "{d}/ev"],
    # methods and checkpoints
    "unknown method": ["run", "office", "--method", "teleport"],
    "policy on classical": ["run", "office", "--method", "classical", "--policy", "{d}/junk.pt"],
    "missing checkpoint": ["run", "office", "--method", "orr", "--policy", "{d}/none.pt"],
    "junk checkpoint": ["run", "office", "--method", "orr", "--policy", "{d}/junk.pt"],
    "absurd checkpoint sizes": ["run", "office", "--method", "orr", "--policy", "{d}/absurd.pt"],
    "checkpoint of another method": ["run", "office", "--method", "no_orr", "--policy", "{d}/orr_trained.pt"],
    "dqn given an orr checkpoint": ["run", "office", "--method", "dqn_slam", "--policy",
                                    "{d}/orr_trained.pt"],
    # output paths, checked before the episode runs
    "json empty": ["run", "office", "--json", ""],
    "json a directory": ["run", "office", "--json", "{d}"],
    "json missing dir": ["run", "office", "--json", "{d}/no/such/dir/r.json"],
    "json in /proc": ["run", "office", "--json", "/proc/r.json"],
    "html in /proc": ["run", "office", "--html", "/proc/r.html"],
    "evaluate out is a file": ["evaluate", "office", "--methods", "classical", "--out", "{d}/junk.pt"],
    "evaluate out missing parent": ["evaluate", "office", "--methods", "classical", "--out", "{d}/a/b/c"],
    # evaluate options
    "zero episodes": ["evaluate", "office", "--methods", "classical", "--episodes", "0", "--out", "{d}/ev"],
    "zero workers": ["evaluate", "office", "--methods", "classical", "--workers", "0", "--out", "{d}/ev"],
    "empty method list": ["evaluate", "office", "--methods", ",", "--out", "{d}/ev"],
    "unknown method in list": ["evaluate", "office", "--methods", "classical,teleport", "--out", "{d}/ev"],
    "duplicate labels": ["evaluate", "office", "--methods", "classical,classical", "--out", "{d}/ev"],
    "missing policy in list": ["evaluate", "office", "--methods", "orr:{d}/none.pt", "--out", "{d}/ev"],
    "evaluate bad --set value": ["evaluate", "office", "--methods", "classical", SET,
                                 "faults.lidar_dropout=2", "--out", "{d}/ev"],
    "evaluate --set without =": ["evaluate", "office", "--methods", "classical", SET, "faults", "--out",
                                 "{d}/ev"],
    "fault window reversed": ["run", "office", SET, "faults.lidar_blackout=[[5, 2]]"],
    # bench, report, compare
    "bench few ticks": ["bench", "--ticks", "5"],
    "bench unknown section": ["bench", "--sections", "world,nope"],
    "bench json a directory": ["bench", "--sections", "world", "--json", "{d}"],
    "bench policy missing": ["bench", "--sections", "decision", "--policy", "{d}/none.pt"],
    "bench policy not a checkpoint": ["bench", "--sections", "decision", "--policy", "{d}/junk.pt"],
    "bench policy without its sections": ["bench", "--sections", "world", "--policy", "{d}/orr_trained.pt"],
    "report missing dir": ["report", "{d}/nowhere"],
    "report not a csv": ["report", "{d}/not_a_csv"],
    "compare missing file": ["compare", "{d}/a.csv", "{d}/b.csv"],
    # the command line itself
    "no arguments": [],
    "unknown command": ["fly"],
    "run without scenario": ["run"],
    "unknown option": ["run", "office", "--speed", "3"],
    "bad integer": ["run", "office", "--seed", "x"],
    "negative realtime rate": ["run", "office", "--realtime-rate", "-1"],
    "nan realtime rate": ["run", "office", "--realtime-rate", "nan"],
    # fleets (--robots, fleet.*)
    "zero robots": ["run", "cooperative", "--robots", "0"],
    "too many robots": ["run", "cooperative", "--robots", "99"],
    "fractional robots": ["run", "cooperative", "--robots", "2.5"],
    "methods for another fleet size": ["run", "cooperative", "--robots", "4", "--method", "classical,orca"],
    "method list without a fleet": ["run", "cooperative", "--method", "classical,orca"],
    "unknown method in a fleet list": ["run", "cooperative", "--robots", "2", "--method", "classical,warp"],
    "unknown fleet pattern": ["run", "cooperative", "--robots", "4", SET, "fleet.pattern=spiral"],
    "fleet circle outside the room": ["run", "cooperative", "--robots", "4", SET, "fleet.circle_radius=30"],
    "fleet centre outside the room": ["run", "cooperative", "--robots", "4", SET, "fleet.center=[40,4]"],
    "fleet with vehicles": ["run", "outdoor_semistructured", "--robots", "2"],
    "fleet with a fixed start": ["run", "cooperative", "--robots", "2", SET, "task.start=[2,2]"],
    "negative separation": ["run", "cooperative", "--robots", "2", SET, "fleet.min_separation=-1"],
    "negative route commitment": ["run", "office", SET, "navigation.route_commitment_s=-1"],
    "negative blocked memory": ["run", "office", SET, "navigation.blocked_memory_s=-1"],
    # scripted agents, fixed tasks, crossing patterns, occupancy maps
    "unknown pattern": ["run", "crowdnav_circle", SET, "pedestrians.pattern=spiral"],
    "unknown at_goal": ["run", "crowdnav_circle", SET, "pedestrians.at_goal=fly"],
    "start outside the room": ["run", "crowdnav_circle", SET, "task.start=[99, 1]"],
    "start of one number": ["run", "crowdnav_circle", SET, "task.start=[1]"],
    "scripted agent outside": ["run", "office", SET, "pedestrians.agents=[{start: [1, 1], goal: [1, 99]}]"],
    "scripted agent no speed": ["run", "office", SET,
                                "pedestrians.agents=[{start: [1, 1], goal: [2, 2], speed: 0}]"],
    "missing map": ["run", "office", SET, "static.map={d}/nowhere.yaml"],
    "map not yaml": ["run", "office", SET, "static.map={d}/binary.yaml"],
    "start in a wall of the map": ["run", "two_rooms_map", SET, "task.start=[0.1, 0.1]"],
}


def _make_files(d: Path) -> None:
    for name, content in FILES.items():
        path = d / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content if isinstance(content, bytes) else content.encode("utf-8"))
    config = {"policy": "orr", "method": "orr",
              "sizes": {"robot_dim": 8, "scan_beams": 90, "max_nodes": 1_000_000, "node_dim": 9},
              "net_arch": {"pi": [], "vf": [64, 64]}, "features_kwargs": {"graph": "gat", "relation": True}}
    torch.save({"format": POLICY_FORMAT, "config": config, "state_dict": {}}, d / "absurd.pt")
    shipped = Path(__file__).resolve().parents[1] / "models" / "orr_indoor_dynamic" / "policy.pt"
    (d / "orr_trained.pt").write_bytes(shipped.read_bytes())


def _hang(signum, frame):
    raise TimeoutError("the input was not refused within 60 s")


def test_the_corpus_is_large_enough():
    assert len(CASES) >= 60


@pytest.mark.parametrize("argv", list(CASES.values()), ids=list(CASES))
def test_bad_input_is_one_line_exit_2_and_writes_nothing(argv, tmp_path, capsys):
    _make_files(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    argv = [a.replace("{d}", str(tmp_path)) for a in argv]
    previous = signal.signal(signal.SIGALRM, _hang)
    signal.alarm(60)  # a hang guard, generous for a loaded 2-core machine, not a speed test
    try:
        try:
            code = main(argv)
        except SystemExit as exc:  # argparse's errors
            code = exc.code
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    out, err = capsys.readouterr()
    assert code == 2, f"exit {code}; stderr: {err[-300:]}"
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err and len(lines[0]) < 400
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before, "something was written"
