"""The decision-latency pie chart (the paper's Fig 6 inset): where one tick's decision time
goes, stage by stage, from the JSON of ``orr-nav bench``.

    orr-nav bench --sections decision --json runs/bench.json
    python benchmarks/latency_pie.py runs/bench.json docs/results/latency_pie.png [--objects 60]

The stages are the bench's own (fusion, tracking, relation graph, the classical planner,
observation, policy, shield, arbiter, PID), their median milliseconds at ``--objects``
tracked objects; the title gives the median total and the reference tick of that run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

STAGES = ("fusion", "tracking", "relation_graph", "planner", "observation", "policy", "shield", "arbiter",
          "pid")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bench_json", help="a JSON written by orr-nav bench --json (decision section)")
    ap.add_argument("out", help="PNG to write")
    ap.add_argument("--objects", default="60", help="object count of the decision figure (10, 60 or 200)")
    args = ap.parse_args(argv)
    try:
        data = json.loads(Path(args.bench_json).read_text(encoding="utf-8"))
        figure = data["decision"][args.objects]
        ms = [float(figure[s]["median_ms"]) for s in STAGES]
    except (OSError, ValueError) as e:
        print(f"latency_pie: {args.bench_json}: unreadable ({type(e).__name__})", file=sys.stderr)
        return 2
    except (KeyError, TypeError):
        print(f"latency_pie: {args.bench_json}: no decision figure at {args.objects} objects "
              "(run orr-nav bench --sections decision --json FILE)", file=sys.stderr)
        return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # Stages under 3% of the tick share one slice, so their labels stay readable.
    total = sum(ms)
    big = [(s.replace("_", " "), v) for s, v in zip(STAGES, ms, strict=True) if v >= 0.03 * total]
    small = [(s.replace("_", " "), v) for s, v in zip(STAGES, ms, strict=True) if v < 0.03 * total]
    if small:
        big.append((" + ".join(n for n, _ in small), sum(v for _, v in small)))
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    labels = [f"{name} {v:.2f} ms" for name, v in big]
    ax.pie([v for _, v in big], labels=labels, autopct=lambda p: f"{p:.0f}%" if p >= 4 else "", startangle=90,
           counterclock=False, textprops={"fontsize": 8})
    ref = data.get("reference_tick", {}).get("median_ms")
    ax.set_title(f"decision response, {args.objects} objects: median {figure['total']['median_ms']:.2f} ms"
                 + (f" (reference tick {ref:.4f} ms)" if ref else ""), fontsize=9)
    fig.tight_layout()
    out = Path(args.out)
    tmp = out.with_name(f".{out.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
