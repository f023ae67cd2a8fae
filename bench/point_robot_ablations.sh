#!/usr/bin/env bash
# Effect of the paper's knobs on the default Point-Robot job (one seed, expert warm-start).
# Usage: bash bench/point_robot_ablations.sh BASE_RUN_DIR [SEED] [JOBS]
# Planner knobs (lambda, omega, guide scale) re-evaluate the base run's model (`evaluate --tag`);
# training knobs (beta, K, H, h) train a new model in BASE_RUN_DIR-<name> from the base run's
# config.json, reusing its data and, where the context config is unchanged, its context model.
# JOBS training ablations run at once (1 torch thread each). Prints one table.
set -euo pipefail
base=${1:?usage: $0 BASE_RUN_DIR [SEED] [JOBS]}
seed=${2:-0}
jobs=${3:-2}
common=(--quiet --seeds "$seed" --eval.warm-starts expert)
results=()
for spec in "lam0:--planner.lam 0" "lam1:--planner.lam 1" "lam2:--planner.lam 2" \
            "omega1.0:--planner.omega 1.0" "omega2.0:--planner.omega 2.0" "noguide:--planner.guide-scale 0"; do
  tag=${spec%%:*}; flags=${spec#*:}
  [ -f "$base/results-ab-$tag.json" ] || metadiffuser evaluate --out "$base" --tag "ab-$tag" "${common[@]}" $flags > /dev/null
  results+=("$base/results-ab-$tag.json")
done
train_one() {  # name flags...
  local name=$1; shift
  local dir="$base-$name"
  mkdir -p "$dir/seed_$seed"
  [ -d "$dir/data" ] || cp -r "$base/data" "$dir/data"
  case "$name" in h*) ;; *) cp -n "$base/seed_$seed"/context.* "$dir/seed_$seed/" ;; esac
  metadiffuser run --out "$dir" --config "$base/config.json" --threads 1 "${common[@]}" "$@" > "$dir.log" 2>&1
}
running=0
for spec in "beta0:--diffusion.beta 0" "K10:--diffusion.n-steps 10" "H8:--diffusion.horizon 8" "h2:--context.h 2"; do
  name=${spec%%:*}; flags=${spec#*:}
  results+=("$base-$name/results.json")
  [ -f "$base-$name/results.json" ] && continue
  train_one "$name" $flags &
  running=$((running + 1))
  if [ "$running" -ge "$jobs" ]; then wait -n; running=$((running - 1)); fi
done
wait
metadiffuser report "$base/results.json" "${results[@]}" --by run,method,warm_start
