#!/usr/bin/env bash
# The coupled Case 1 step (issue 5's bar: 1.5e7 particle-steps per second on
# two threads), column and SIMPLEC k-epsilon gas in turn, N rounds (default
# 3), and the medians: alternating, so that the VM's drift hits both alike.
#   bench/coupled_case1.sh [N] [THREADS]     (a round takes about a minute here)
source "$(dirname "$0")/common.sh"
n=${1:-3}
threads=${2:-2}
col=(); sim=()
rate() { ./target/release/saltecs bench coupled --gas "$1" --threads "$threads" --warmup 1000 --steps 300 | sed -n 's/^particle_steps_per_s=//p'; }
for ((k = 0; k < n; k++)); do
  col+=("$(rate column)")
  sim+=("$(rate simplec-k-epsilon)")
done
echo "threads=$threads column=[${col[*]}] simplec_k_epsilon=[${sim[*]}]"
echo "threads=$threads median column=$(printf '%s\n' "${col[@]}" | median) simplec_k_epsilon=$(printf '%s\n' "${sim[@]}" | median)"
