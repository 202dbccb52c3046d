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
#
# The column variant's grains do other DEM work: its gas starts from the log
# law, and the column model's saltation is stronger than SIMPLEC's at the
# same stress (after 1 s of it, 2951 grains airborne against 1994, and 1.5x
# the pair-list builds). So each variant also prints its builds and bin
# phase, and its cost on the SIMPLEC grains: its wall time over the SIMPLEC
# runs' (paper's order) with their gas and coupling phases replaced by the
# column runs' (medians), the gas's cost on top of one and the same DEM step.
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
declare -A runs phases
# wall_s gas_s coupling_s bin_s builds particle-steps/s of a run, from its run.json.
phases_of() {
  python3 -c 'import json, sys; d = json.load(open(sys.argv[1])); p = d["phase_seconds"]
print(d["wall_s"], p.get("gas", 0), p.get("coupling", 0), p.get("bin", 0), d["pair_list_builds"], "%.3e" % d["particle_steps_per_s"])' "$1/run.json"
}
for ((k = 0; k < n; k++)); do
  for v in "${order[@]}"; do
    # shellcheck disable=SC2086
    $bin scenario case1 --from scenarios/warm/case1 --duration "$duration" --threads "$threads" \
      --out "$out/$v" --force --quiet ${sets[$v]} $extra > /dev/null
    p=$(phases_of "$out/$v")
    runs[$v]+="${p##* } "
    phases[$v]+="$p;"
  done
done
col=$(printf '%s\n' ${runs[column]} | median)
# The column runs' gas + coupling seconds, and the SIMPLEC runs' wall time
# without theirs (medians): the same DEM step with the column's gas.
col_gas=$(tr ';' '\n' <<< "${phases[column]}" | awk 'NF {print $2 + $3}' | median)
dem=$(tr ';' '\n' <<< "${phases[simplec]}" | awk 'NF {print $1 - $2 - $3}' | median)
ref=$(awk -v d="$dem" -v g="$col_gas" 'BEGIN {print d + g}')
for v in "${order[@]}"; do
  m=$(printf '%s\n' ${runs[$v]} | median)
  wall=$(tr ';' '\n' <<< "${phases[$v]}" | awk 'NF {print $1}' | median)
  bins=$(tr ';' '\n' <<< "${phases[$v]}" | awk 'NF {printf "%.2f/%d ", $4, $5}')
  awk -v v="$v" -v r="${runs[$v]% }" -v m="$m" -v c="$col" -v t="$threads" -v b="${bins% }" -v w="$wall" -v ref="$ref" \
    'BEGIN {printf "%s threads=%d runs=[%s] median=%.3e cost_vs_column=%.2f bin_s/builds=[%s] cost_on_simplec_grains=%.2f\n", v, t, r, m, c / m, b, w / ref}'
done
