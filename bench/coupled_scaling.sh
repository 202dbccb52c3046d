#!/usr/bin/env bash
# The coupled step (Case 1's grains and forcing, column gas, all probes) at
# 8e3, 1e5 and 1e6 grains (the box 1, 12.5 and 125 times wider): if the cost
# grows linearly with the grains, particle-steps per second stay put.
#   bench/coupled_scaling.sh [THREADS] [ROUNDS]
# The rates: the three sizes in one process, each warmed up 200 gas steps,
# then ROUNDS rounds (default 20) in which each size in turn steps about
# 1e7 grain-steps, timed. This VM's speed drifts by up to 1.6x between runs
# a minute apart; in one process a slow minute falls on every size alike,
# and each size over the smallest in the same round is printed too.
# The peak memory: one run of each size on its own (a process's peak is its
# largest size's), 200 gas steps of warm-up and a few timed, the probes'
# buffers unflushed (output buffers included).
source "$(dirname "$0")/common.sh"
threads=${1:-1}
rounds=${2:-20}
./target/release/saltecs bench coupled --gas column --threads "$threads" \
  --scale 1 --scale 12.5 --scale 125 --warmup 200 --rounds "$rounds"
for scale in 1 12.5 125; do
  steps=$(awk -v s="$scale" 'BEGIN {print (s > 100) ? 20 : (s > 10 ? 50 : 200)}')
  out=$(./target/release/saltecs bench coupled --gas column --threads "$threads" --scale "$scale" --warmup 200 --steps "$steps")
  echo "scale=$scale run on its own: $(echo "$out" | grep -E "peak memory" | sed 's/  */ /g'), $(echo "$out" | grep particle_steps_per_s)"
done
