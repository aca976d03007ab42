#!/usr/bin/env bash
# PPO throughput against the number of env processes (the README's Learning section): the
# `orr` network with the kick recipe, 5,120 steps (five 1,024-step rollouts) from the warm
# start, twice for each of 2, 4 and 8 processes, interleaved. Prints env steps/s per run
# (``wall_time_s`` of metadata.json: learn() only, env start-up excluded). Needs idle cores.
set -euo pipefail
out=${1:-/tmp/orr_n_envs}
for rep in 1 2; do
  for n in 2 4 8; do
    rm -rf "$out/$n"
    orr-nav train --method orr --scenario indoor_dynamic --init-policy models/orr_indoor_dynamic/policy.pt \
      --seed 7 --out "$out/$n" --n-envs "$n" --n-steps $((1024 / n)) --batch-size 128 --n-epochs 4 \
      --checkpoint-every 100000 --steps 5120 --critic detached --critic-lr-scale 10 --lr0 1e-4 \
      --target-kl 0.02 --eps0 0.1 --imitation-coef 1.0 --imitation-decay-steps 200000 \
      --update-threads 2 > "$out/$n.log" 2>&1
    python - "$out/$n/metadata.json" "$n" "$rep" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
print(f"n_envs {sys.argv[2]} repeat {sys.argv[3]}: {m['steps_this_run'] / m['wall_time_s']:.1f} env steps/s")
PY
  done
done
