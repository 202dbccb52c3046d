#!/usr/bin/env bash
# The coupled Case 1 step in saltation, from its committed warm start
# (scenarios/warm/case1, 5 s in, ~2000 grains airborne): the SIMPLEC gas in
# the paper's order, the SIMPLEC gas solved beside the particle steps
# (gas.solve_beside_particles), and the column gas (its field started from
# the log law over the same grains), alternating, N rounds of a branch of
# DURATION simulated seconds each; prints every run's particle-steps/s
# (wall time of the whole branch, set-up and output included) and the
# medians, with their ratios to the column gas's. SETS (optional) is added to
# every variant, e.g. "--set time.substeps_per_gas_step=20".
#   bench/coupled_warm_case1.sh [N] [THREADS] [DURATION] [SETS]   (default 3, 2, 0.1, none)
source "$(dirname "$0")/common.sh"
n=${1:-3}
threads=${2:-2}
duration=${3:-0.1}
extra=${4:-}
bin=${BIN:-./target/release/saltecs}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
declare -A sets=(
  [simplec]=""
  [simplec_beside]="--set gas.solve_beside_particles=true"
  [column]="--set physics.gas=Column"
)
order=(simplec simplec_beside column)
declare -A runs
for ((k = 0; k < n; k++)); do
  for v in "${order[@]}"; do
    # shellcheck disable=SC2086
    r=$($bin scenario case1 --from scenarios/warm/case1 --duration "$duration" --threads "$threads" \
      --out "$out/$v" --force --quiet ${sets[$v]} $extra | sed -n 's/.* \([0-9.e+]*\) particle-steps\/s.*/\1/p')
    runs[$v]+="$r "
  done
done
col=$(printf '%s\n' ${runs[column]} | median)
for v in "${order[@]}"; do
  m=$(printf '%s\n' ${runs[$v]} | median)
  awk -v v="$v" -v r="${runs[$v]% }" -v m="$m" -v c="$col" -v t="$threads" \
    'BEGIN {printf "%s threads=%d runs=[%s] median=%.3e cost_vs_column=%.2f\n", v, t, r, m, c / m}'
done
