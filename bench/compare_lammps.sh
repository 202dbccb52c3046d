#!/usr/bin/env bash
# Runs saltecs's DEM benchmark and the LAMMPS peer on the same beds, alternating,
# N times each (default 3), and prints every figure and the medians, and the
# median of the rounds' own ratios (each saltecs run over the LAMMPS run right
# after it: steadier than the ratio of medians on a VM whose speed drifts).
#   bench/compare_lammps.sh [N]       (needs ../shared/peer/lammps.sh setup once)
source "$(dirname "$0")/common.sh"
n=${1:-3}
peer=../shared/peer
for bed in settled agitated; do
  s1=(); s2=(); l1=()
  for ((k = 0; k < n; k++)); do
    s1+=("$(./target/release/saltecs bench dem --bed $bed --threads 1 | sed -n 's/^particle_steps_per_s=//p')")
    l1+=("$($peer/lammps.sh bench $bed | sed -n 's/^particle_steps_per_s=//p')")
    s2+=("$(./target/release/saltecs bench dem --bed $bed --threads 2 | sed -n 's/^particle_steps_per_s=//p')")
  done
  ms1=$(printf '%s\n' "${s1[@]}" | median); ml1=$(printf '%s\n' "${l1[@]}" | median); ms2=$(printf '%s\n' "${s2[@]}" | median)
  echo "bed=$bed saltecs_1t=[${s1[*]}] lammps_1rank=[${l1[*]}] saltecs_2t=[${s2[*]}]"
  rr=(); for ((k = 0; k < n; k++)); do rr+=("$(awk -v a="${s1[k]}" -v b="${l1[k]}" 'BEGIN {printf "%.3f", a / b}')"); done
  mr=$(printf '%s\n' "${rr[@]}" | median)
  awk -v a="$ms1" -v b="$ml1" -v c="$ms2" -v bed="$bed" -v r="$mr" -v rs="${rr[*]}" 'BEGIN {printf "bed=%s median saltecs_1t=%.3e lammps_1rank=%.3e ratio=%.2f (rounds %s, median %.2f) saltecs_2t=%.3e (2t/1t %.2f)\n", bed, a, b, a/b, rs, r, c, c/a}'
done
