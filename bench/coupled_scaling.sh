#!/usr/bin/env bash
# The coupled step (Case 1's grains and forcing, column gas, all probes) at
# 8e3, 1e5 and 1e6 grains (the box 1, 12.5 and 125 times wider): if the cost
# grows linearly with the grains, particle-steps per second stay put.
#   bench/coupled_scaling.sh [THREADS]
set -euo pipefail
cd "$(dirname "$0")/.."
threads=${1:-1}
cargo build --release --quiet
for scale in 1 12.5 125; do
  # Fewer steps for the big boxes: the figure is a rate, and a warm-up of 200
  # gas steps gets the splash going at every size.
  steps=$(awk -v s="$scale" 'BEGIN {print (s > 100) ? 20 : (s > 10 ? 50 : 200)}')
  ./target/release/saltecs bench coupled --gas column --threads "$threads" --scale "$scale" --warmup 200 --steps "$steps" \
    | grep -E "bench coupled|peak memory|particle_steps_per_s"
done
