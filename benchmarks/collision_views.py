"""Close-ups of collision episodes: the last seconds of the robot's path among the walls
and furniture, its disc every half second and at the contact, one panel per seed.

    python benchmarks/collision_views.py docs/results/table1_orr_floor/episodes.csv orr_floor_raw \
        --as orr_raw --policy models/runs/orr_indoor_dynamic_kick_floor/policy.pt --seeds 15,18,45,30 \
        --out docs/results/raw_collisions/views_gat.png

Each seed is rerun as METHOD (``--as``, default LABEL) with ``--policy`` and drawn only if its
trajectory hash equals the recorded one. Exit status 2 with one line when the file, a seed or
the policy is not there.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from orr_drake.config import load_scenario  # noqa: E402
from orr_drake.diagram import build_navigation_diagram, release_diagram  # noqa: E402
from orr_drake.errors import OrrError  # noqa: E402
from orr_drake.evaluation.harness import read_episodes  # noqa: E402
from orr_drake.runner import simulate  # noqa: E402

#: Seconds of path drawn before the contact, and the half-width of each panel (m).
TAIL_S, HALF = 4.0, 1.6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file", help="an episodes.csv")
    ap.add_argument("label", help="the method label whose episodes to draw")
    ap.add_argument("--as", dest="method", help="the registered method to run (default: the label)")
    ap.add_argument("--policy", help="the policy checkpoint the label ran")
    ap.add_argument("--seeds", required=True, help="comma-separated seeds of LABEL's episodes")
    ap.add_argument("--out", required=True, help="the PNG to write")
    args = ap.parse_args(argv)
    try:
        if not Path(args.file).is_file():
            raise OrrError(f"{args.file}: no such episodes file")
        if args.policy and not Path(args.policy).is_file():
            raise OrrError(f"--policy: no such file '{args.policy}'")
        try:
            seeds = [int(s) for s in args.seeds.split(",")]
        except ValueError:
            raise OrrError(f"--seeds: expected comma-separated integers, got '{args.seeds}'") from None
        rows = {int(r["seed"]): r for r in read_episodes(args.file) if r["method"] == args.label}
        missing = [s for s in seeds if s not in rows]
        if missing:
            raise OrrError(f"--seeds: no episode of '{args.label}' with seed {missing[0]} in {args.file}")
    except OrrError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    fig, axes = plt.subplots(1, len(seeds), figsize=(4 * len(seeds), 4.3), squeeze=False)
    for ax, seed in zip(axes[0], seeds, strict=True):
        r = rows[seed]
        nav = build_navigation_diagram(load_scenario(r["scenario"]), args.method or args.label, seed=seed,
                                       method_kwargs={"policy": args.policy} if args.policy else None)
        res = simulate(nav)
        lay, cfg = nav.layout, nav.layout.scenario
        release_diagram(nav.diagram)
        same = res.trajectory_hash == r["trajectory_hash"]
        for b in lay.boxes:
            ax.add_patch(plt.Rectangle((b[0], b[1]), b[2] - b[0], b[3] - b[1], color="0.6"))
        for c in lay.circles:
            ax.add_patch(plt.Circle((c[0], c[1]), c[2], color="0.6"))
        n = int(round(TAIL_S / cfg.control_period_s))
        tail = res.trajectory[-n:]
        ax.plot(tail[:, 0], tail[:, 1], "b-", lw=1.2)
        step = int(round(0.5 / cfg.control_period_s))
        for p in tail[::-step][1:]:
            ax.add_patch(plt.Circle(p[:2], cfg.robot.radius, fill=False, color="b", lw=0.5, alpha=0.5))
        x, y = tail[-1, :2]
        ax.add_patch(plt.Circle((x, y), cfg.robot.radius, fill=False, color="r", lw=1.5))
        ax.set_xlim(x - HALF, x + HALF)
        ax.set_ylim(y - HALF, y + HALF)
        ax.set_aspect("equal")
        ax.set_title(f"seed {seed}: {res.outcome} at {res.nav_time:.1f} s" + ("" if same else " (differs)"),
                     fontsize=9)
    fig.suptitle(f"{args.label}: the last {TAIL_S:g} s before the contact (disc every 0.5 s, red at contact)",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(args.out, dpi=80)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
