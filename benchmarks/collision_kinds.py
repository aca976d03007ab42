"""What the collisions of one method in an ``episodes.csv`` hit (wall, static or dynamic),
by replaying those episodes: for files written before the ``collided_with`` column.

    python benchmarks/collision_kinds.py docs/results/table1_orr_floor/episodes.csv orr_floor_raw \
        --as orr_raw --policy models/runs/orr_indoor_dynamic_kick_floor/policy.pt

Each collision episode of LABEL is rerun as METHOD (``--as``, default LABEL) with ``--policy``
on its scenario and seed; the replay counts only if its trajectory hash equals the recorded
one (same code and machine numerics), and the script says how many did. Prints one line per
scenario; with ``--detail`` first one line per collision: where on the robot's disc the
contact lies (bearing from its heading, degrees, + to the left; walls and furniture only,
from the map), its forward speed and turn rate over the last five ticks, and how many of the
last 60 ticks (3 s) its disc was within 0.15 m of the map. With ``--views PNG`` it draws
instead close-ups of the collisions of ``--seeds`` (default: the first four): the last 4 s
of the path among the walls and furniture, the disc every half second and at the contact:

    python benchmarks/collision_kinds.py docs/results/table1_orr_floor/episodes.csv orr_floor_raw \
        --as orr_raw --policy models/runs/orr_indoor_dynamic_kick_floor/policy.pt --seeds 15,18,45,84 \
        --views docs/results/raw_collisions/views_gat.png

Exit status 2 with one line when the file, the method, a seed or the policy is not there.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
from pathlib import Path

import numpy as np

from orr_drake.config import load_scenario
from orr_drake.diagram import build_navigation_diagram, release_diagram
from orr_drake.errors import OrrError
from orr_drake.evaluation.harness import read_episodes
from orr_drake.runner import simulate

#: Bearings (rad from the heading) at which the contact is looked for on the disc's rim.
RIM = np.linspace(-math.pi, math.pi, 144, endpoint=False)


def contact_geometry(layout, trajectory: np.ndarray, radius: float, dt: float) -> dict:
    """Where the disc at the trajectory's last pose is nearest the map (``bearing_deg``, from
    the heading, + left), the forward speed ``v`` and turn rate ``w`` over the last five
    ticks, and ``near_ticks``: of the last 60 poses, those within 0.15 m of the map."""
    x, y, th = trajectory[-1]
    rim = np.stack([x + (radius + 0.02) * np.cos(th + RIM), y + (radius + 0.02) * np.sin(th + RIM)], axis=1)
    bearing = math.degrees(RIM[int(np.argmin(layout.static_clearance(rim)))])
    last = trajectory[-6:]
    heading = np.array([math.cos(th), math.sin(th)])
    v = float((np.diff(last[:, :2], axis=0) @ heading).mean() / dt) if len(last) > 1 else 0.0
    w = float(np.diff(np.unwrap(last[:, 2])).mean() / dt) if len(last) > 1 else 0.0
    clear = layout.static_clearance(trajectory[-60:, :2]) - radius
    return {"bearing_deg": bearing, "v": v, "w": w, "near_ticks": int(np.sum(clear < 0.15))}


def _replay(row: dict, method: str, policy: str | None, scenario: str | None):
    """Rerun ``row``'s episode as ``method`` (with ``policy``) on its scenario, or on
    ``scenario`` where the row holds only a YAML scene's name: ``(EpisodeResult, Layout)``."""
    nav = build_navigation_diagram(load_scenario(scenario or row["scenario"]), method, seed=int(row["seed"]),
                                   method_kwargs={"policy": policy} if policy else None)
    res = simulate(nav)
    release_diagram(nav.diagram)
    return res, nav.layout


def collision_kinds(rows: list[dict], label: str, method: str, policy: str | None,
                    scenario: str | None = None, detail: bool = False) -> dict[str, dict]:
    """Per scenario: ``{"episodes": n, "kinds": Counter, "replayed_exactly": k}`` over the
    collision episodes of ``label``; ``scenario`` names the scenario to load (a YAML path)
    where the rows hold only its name. With ``detail``, also ``"contacts"``: per episode its
    seed, kind and, for walls and furniture, ``contact_geometry``."""
    mine = [r for r in rows if r["method"] == label and r["collision"]]
    if not any(r["method"] == label for r in rows):
        raise OrrError(f"no episodes of method '{label}'")
    out: dict[str, dict] = {}
    for r in mine:
        entry = out.setdefault(r["scenario"], {"episodes": 0, "kinds": collections.Counter(),
                                               "replayed_exactly": 0})
        res, layout = _replay(r, method, policy, scenario)
        if detail:
            cfg = layout.scenario
            geometry = (contact_geometry(layout, res.trajectory, cfg.robot.radius, cfg.control_period_s)
                        if res.collided_with in ("wall", "static") else {})
            entry.setdefault("contacts", []).append({"seed": int(r["seed"]), "kind": res.collided_with,
                                                      **geometry})
        entry["episodes"] += 1
        entry["kinds"][res.collided_with or "none"] += 1
        entry["replayed_exactly"] += res.trajectory_hash == r["trajectory_hash"]
    return out


#: Seconds of path drawn before the contact, and the half-width of each close-up (m).
TAIL_S, HALF = 4.0, 1.6


def draw_views(rows: list[dict], label: str, method: str, policy: str | None, seeds: list[int],
               out: str, scenario: str | None = None) -> None:
    """``--views``: one close-up per seed of ``label``'s episodes (rerun, titled "differs"
    where the replay's hash is not the recorded one)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mine = {int(r["seed"]): r for r in rows if r["method"] == label}
    fig, axes = plt.subplots(1, len(seeds), figsize=(4 * len(seeds), 4.3), squeeze=False)
    for ax, seed in zip(axes[0], seeds, strict=True):
        r = mine[seed]
        res, lay = _replay(r, method, policy, scenario)
        cfg = lay.scenario
        for b in lay.boxes:
            ax.add_patch(plt.Rectangle((b[0], b[1]), b[2] - b[0], b[3] - b[1], color="0.6"))
        for c in lay.circles:
            ax.add_patch(plt.Circle((c[0], c[1]), c[2], color="0.6"))
        tail = res.trajectory[-int(round(TAIL_S / cfg.control_period_s)):]
        ax.plot(tail[:, 0], tail[:, 1], "b-", lw=1.2)
        for p in tail[::-int(round(0.5 / cfg.control_period_s))][1:]:
            ax.add_patch(plt.Circle(p[:2], cfg.robot.radius, fill=False, color="b", lw=0.5, alpha=0.5))
        x, y = tail[-1, :2]
        ax.add_patch(plt.Circle((x, y), cfg.robot.radius, fill=False, color="r", lw=1.5))
        ax.set_xlim(x - HALF, x + HALF)
        ax.set_ylim(y - HALF, y + HALF)
        ax.set_aspect("equal")
        same = "" if res.trajectory_hash == r["trajectory_hash"] else " (differs)"
        ax.set_title(f"seed {seed}: {res.outcome} at {res.nav_time:.1f} s{same}", fontsize=9)
    fig.suptitle(f"{label}: the last {TAIL_S:g} s before the contact (disc every 0.5 s, red at contact)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", help="an episodes.csv")
    ap.add_argument("label", help="the method label whose collisions to replay")
    ap.add_argument("--as", dest="method", help="the registered method to run (default: the label)")
    ap.add_argument("--policy", help="the policy checkpoint the label ran")
    ap.add_argument("--scenario", help="the scenario to load, where the file names a YAML scene")
    ap.add_argument("--detail", action="store_true", help="one line per collision: where and how it hit")
    ap.add_argument("--views", metavar="PNG", help="draw close-ups of the collisions instead")
    ap.add_argument("--seeds", help="with --views: comma-separated seeds (default: the first four collided)")
    args = ap.parse_args(argv)
    try:
        if not Path(args.file).is_file():
            raise OrrError(f"{args.file}: no such episodes file")
        if args.policy and not Path(args.policy).is_file():
            raise OrrError(f"--policy: no such file '{args.policy}'")
        rows = read_episodes(args.file)
        if args.views:
            seeds = _view_seeds(rows, args.label, args.seeds)
            draw_views(rows, args.label, args.method or args.label, args.policy, seeds, args.views,
                       args.scenario)
            print(f"wrote {args.views}")
            return 0
        result = collision_kinds(rows, args.label, args.method or args.label, args.policy, args.scenario,
                                 args.detail)
    except OrrError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if not result:
        print(f"{args.label}: no collision episodes")
    for scene, e in result.items():
        for c in e.get("contacts", []):
            where = (f" at {c['bearing_deg']:+.1f} deg, v {c['v']:+.2f} m/s, w {c['w']:+.2f} rad/s, "
                     f"{c['near_ticks']} of the last 60 ticks within 0.15 m" if "bearing_deg" in c else "")
            print(f"{scene} {args.label} seed {c['seed']}: {c['kind']}{where}")
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(e["kinds"].items()))
        print(f"{scene} {args.label}: {e['episodes']} collisions: {kinds} "
              f"({e['replayed_exactly']} of {e['episodes']} replayed bit for bit)")
    return 0


def _view_seeds(rows: list[dict], label: str, text: str | None) -> list[int]:
    """The seeds ``--views`` draws: ``text``'s, each an episode of ``label``, or its first
    four collisions."""
    mine = {int(r["seed"]) for r in rows if r["method"] == label}
    if not mine:
        raise OrrError(f"no episodes of method '{label}'")
    if text is None:
        seeds = [int(r["seed"]) for r in rows if r["method"] == label and r["collision"]][:4]
        if not seeds:
            raise OrrError(f"--views: '{label}' has no collision episodes")
        return seeds
    try:
        seeds = [int(s) for s in text.split(",")]
    except ValueError:
        raise OrrError(f"--seeds: expected comma-separated integers, got '{text}'") from None
    missing = [s for s in seeds if s not in mine]
    if missing:
        raise OrrError(f"--seeds: no episode of '{label}' with seed {missing[0]}")
    return seeds


if __name__ == "__main__":
    sys.exit(main())
