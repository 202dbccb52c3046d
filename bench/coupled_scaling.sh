#!/usr/bin/env bash
# The coupled step (Case 1's grains and forcing, column gas, all probes) at
# 8e3, 1e5 and 1e6 grains (the box 1, 12.5 and 125 times wider): if the cost
# grows linearly with the grains, particle-steps per second stay put.
#   bench/coupled_scaling.sh [THREADS] [ROUNDS]
# With several rounds the three sizes run in turn, round after round, and the
# medians are compared: this VM's speed drifts by up to 1.5x within minutes,
# so one run of each size (the default, one round) can differ by the drift.
source "$(dirname "$0")/common.sh"
threads=${1:-1}
rounds=${2:-1}
declare -A rates
for ((k = 0; k < rounds; k++)); do
  for scale in 1 12.5 125; do
    # Fewer steps for the big boxes: the figure is a rate, and a warm-up of 200
    # gas steps gets the splash going at every size.
    steps=$(awk -v s="$scale" 'BEGIN {print (s > 100) ? 20 : (s > 10 ? 50 : 200)}')
    out=$(./target/release/saltecs bench coupled --gas column --threads "$threads" --scale "$scale" --warmup 200 --steps "$steps")
    echo "$out" | grep -E "bench coupled|peak memory|particle_steps_per_s"
    rates[$scale]+="$(echo "$out" | sed -n 's/^particle_steps_per_s=//p') "
  done
done
m=()
for scale in 1 12.5 125; do
  m+=("$(printf '%s\n' ${rates[$scale]} | median)")
  echo "scale=$scale particle_steps_per_s=[${rates[$scale]% }] median=${m[-1]}"
done
printf '%s\n' "${m[@]}" | awk '{v[NR]=$1} END {lo=v[1]; hi=v[1]; for (k in v) {if (v[k]<lo) lo=v[k]; if (v[k]>hi) hi=v[k]}
  printf "medians: slowest %.3e, fastest %.3e: the slowest is %.0f%% below the fastest (bar: 15%%)\n", lo, hi, 100*(1-lo/hi)}'
