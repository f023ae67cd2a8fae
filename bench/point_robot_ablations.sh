#!/usr/bin/env bash
# Effect of the paper's knobs on the default Point-Robot job, one seed, expert warm-start.
# Usage: bash bench/point_robot_ablations.sh BASE_RUN_DIR [SEED]
# Planner knobs (lambda, omega, guide scale, solver) re-evaluate the base run's model; training knobs
# (beta, h, H, K) train a new model in BASE_RUN_DIR-<name>, reusing the base run's data (and its
# context model where the context config is unchanged). Prints one table (metadiffuser report).
set -euo pipefail
base=${1:?usage: $0 BASE_RUN_DIR [SEED]}
seed=${2:-0}
common=(--quiet --seeds "$seed" --eval.warm-starts expert)
evals=()
for spec in "lam0:--planner.lam 0" "lam1:--planner.lam 1" "lam2:--planner.lam 2" \
            "omega1:--planner.omega 1.0" "omega2:--planner.omega 2.0" "noguide:--planner.guide-scale 0"; do
  tag=${spec%%:*}; flags=${spec#*:}
  metadiffuser evaluate --out "$base" --tag "ab-$tag" "${common[@]}" $flags > /dev/null
  evals+=("$base/results-ab-$tag.json")
done
for spec in "beta1:--diffusion.beta 1" "beta0:--diffusion.beta 0" "K10:--diffusion.n-steps 10" \
            "H8:--diffusion.horizon 8" "h2:--context.h 2"; do
  name=${spec%%:*}; flags=${spec#*:}; dir="$base-$name"
  mkdir -p "$dir/seed_$seed"
  [ -d "$dir/data" ] || cp -r "$base/data" "$dir/data"
  case "$name" in h*) ;; *) cp "$base/seed_$seed"/context.* "$dir/seed_$seed/" ;; esac
  metadiffuser run --out "$dir" --config "$base/config.json" "${common[@]}" $flags > /dev/null
  evals+=("$dir/results.json")
done
metadiffuser report "$base/results.json" "${evals[@]}" --by run,method,warm_start
