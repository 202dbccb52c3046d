#!/usr/bin/env bash
# Two runs at once, as a sweep's `--jobs 2` runs them: two DEM benchmarks
# side by side on one thread each, then on two threads each (the thread
# chooser on), then on two threads with every call on both (`--fixed-pool`),
# N rounds; prints each round's summed particle-steps/s, the chooser's calls
# on all threads, and the medians. On a 2-core machine the runs of two
# threads each must not be slower than the runs of one.
#   bench/side_by_side.sh [N] [BED]   (default 5 rounds, settled)
# BIN=... measures another build; STEPS=... the particle steps of a run.
source "$(dirname "$0")/common.sh"
n=${1:-5}
bed=${2:-settled}
steps=${STEPS:-10000}
bin=${BIN:-./target/release/saltecs}
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
pair() { # label, then the bench's own arguments
  local label=$1
  shift
  $bin bench dem --bed "$bed" --steps "$steps" "$@" > "$tmp/a" &
  $bin bench dem --bed "$bed" --steps "$steps" "$@" > "$tmp/b"
  wait
  local sum calls
  sum=$(sed -n 's/^particle_steps_per_s=//p' "$tmp/a" "$tmp/b" | awk '{s += $1} END {printf "%.4e", s}')
  calls=$(awk '/^thread chooser/ {printf "%s/%s ", $3, $5}' "$tmp/a" "$tmp/b")
  echo "round=$k $label summed_particle_steps_per_s=$sum ${calls:+calls_on_all=[${calls% }]}"
  sums[$label]+="$sum "
}
declare -A sums
for ((k = 0; k < n; k++)); do
  pair one --threads 1
  pair two --threads 2
  pair two-fixed --threads 2 --fixed-pool
done
for label in one two two-fixed; do
  m=$(printf '%s\n' ${sums[$label]} | median)
  echo "$label bed=$bed cores=$(nproc) runs=[${sums[$label]% }] median=$m"
done
