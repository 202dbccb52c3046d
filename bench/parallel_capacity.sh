#!/usr/bin/env bash
# What the second core can give at all: the DEM benchmark on one thread alone,
# then two one-thread copies at once (independent processes: no sharing, no
# synchronisation), then one run on two threads. If the two copies together
# do only 1.3x the work of one, the 1.7x bar for two threads is out of reach
# of any threading on this machine (shared core resources or memory), and the
# two-thread figure should be read against that ceiling.
#   bench/parallel_capacity.sh [N] [BED]     (N rounds, default 3; bed settled|agitated)
source "$(dirname "$0")/common.sh"
n=${1:-3}
bed=${2:-settled}
steps=10000
bin=./target/release/saltecs
rate() { sed -n 's/^particle_steps_per_s=//p'; }
solo=(); pair=(); two=()
for ((k = 0; k < n; k++)); do
  solo+=("$($bin bench dem --bed "$bed" --steps $steps --threads 1 | rate)")
  a=$(mktemp); b=$(mktemp)
  $bin bench dem --bed "$bed" --steps $steps --threads 1 | rate > "$a" &
  $bin bench dem --bed "$bed" --steps $steps --threads 1 | rate > "$b" &
  wait
  pair+=("$(awk '{s += $1} END {print s}' "$a" "$b")")
  rm -f "$a" "$b"
  two+=("$($bin bench dem --bed "$bed" --steps $steps --threads 2 | rate)")
done
m1=$(printf '%s\n' "${solo[@]}" | median); mp=$(printf '%s\n' "${pair[@]}" | median); m2=$(printf '%s\n' "${two[@]}" | median)
echo "bed=$bed one_thread=[${solo[*]}] two_copies_summed=[${pair[*]}] two_threads=[${two[*]}]"
awk -v a="$m1" -v p="$mp" -v t="$m2" -v bed="$bed" 'BEGIN {
  printf "bed=%s median one_thread=%.3e two_copies_summed=%.3e (machine ceiling %.2fx) two_threads=%.3e (%.2fx of one thread, %.0f%% of the ceiling)\n",
    bed, a, p, p / a, t, t / a, 100 * (t / a - 1) / (p / a - 1) }'
