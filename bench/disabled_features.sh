#!/usr/bin/env bash
# What a feature a scene does not use saves: runs `saltecs scenario quick`
# (2030 grains, the paper's physics, SIMPLEC gas on 20 x 28 cells) for a short
# time with one feature switched at a time, and prints each run's wall time
# and its ratio to the feature switched on. A left-out gas model, rough
# wall, Magnus force or fluid torque (gridded gas) schedules no system at all
# (tests/schedule.rs). So each ratio is what the feature costs.
#   bench/disabled_features.sh [DURATION_S] [REPEATS]    (default 0.05 s, 1)
# Takes about 30 s at the defaults on one core (2 min for 3 repeats). Wall times include the
# output (probes and Parquet), as a real run does; the median of REPEATS is shown.
source "$(dirname "$0")/common.sh"
duration=${1:-0.05}
repeats=${2:-1}
bin=./target/release/saltecs
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

# wall_of NAME --set ... : median wall time [s] of the scene with those overrides.
wall_of() {
  local name=$1
  shift
  local w=()
  for ((k = 0; k < repeats; k++)); do
    "$bin" scenario quick --duration "$duration" --quiet --threads 1 --out "$tmp/$name-$k" "$@" >/dev/null
    w+=("$(sed -n 's/^ *"wall_s": \([0-9.eE+-]*\),*$/\1/p' "$tmp/$name-$k/run.json")")
  done
  printf '%s\n' "${w[@]}" | median
}

# compare LABEL ON_WALL OFF_WALL
compare() {
  awk -v l="$1" -v on="$2" -v off="$3" \
    'BEGIN {printf "%-44s on %7.3f s  off %7.3f s  off/on %.3f  (saves %.1f%%)\n", l, on, off, off/on, 100 * (1 - off/on)}'
}

echo "saltecs scenario quick, --duration $duration, 1 thread, median of $repeats"
simplec=$(wall_of simplec)
magnus=$(wall_of magnus --set physics.magnus=true)
torque=$(wall_of torque --set physics.fluid_torque=true)
column=$(wall_of column --set physics.gas=Column)
logp=$(wall_of log --set physics.gas=LogProfile)
none=$(wall_of none --set 'physics.gas="None"') # quoted: a bare none clears a field
rough=$(wall_of rough --set bottom_wall=Rough)
compare "Magnus force (SIMPLEC gas)" "$magnus" "$simplec"
compare "fluid torque (SIMPLEC gas)" "$torque" "$simplec"
compare "rough wall (vs smooth)" "$rough" "$simplec"
compare "SIMPLEC gas -> Column gas" "$simplec" "$column"
compare "SIMPLEC gas -> LogProfile (one-way)" "$simplec" "$logp"
compare "SIMPLEC gas -> no gas" "$simplec" "$none"
compare "Column gas -> no gas" "$column" "$none"
