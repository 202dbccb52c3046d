#!/usr/bin/env bash
# More threads than free cores: the DEM benchmark beside HOGS CPU-bound
# processes (busy shell loops at the benchmark's own niceness), on one, two
# and three threads, alternating, N rounds; prints every run and the
# medians. On a 2-core machine with one hog, two threads have one free core
# between them: they must not be slower than one thread.
#   bench/shared_machine.sh [N] [BED] [HOGS]   (default 3 rounds, settled, 1 hog)
source "$(dirname "$0")/common.sh"
n=${1:-3}
bed=${2:-settled}
hogs=${3:-1}
steps=10000
bin=${BIN:-./target/release/saltecs}   # BIN=... measures another build
rate() { sed -n 's/^particle_steps_per_s=//p'; }
pids=()
for ((h = 0; h < hogs; h++)); do
  bash -c 'while :; do :; done' &
  pids+=($!)
done
trap 'kill "${pids[@]}" 2>/dev/null' EXIT
declare -A runs
for ((k = 0; k < n; k++)); do
  for t in 1 2 3; do
    runs[$t]+="$($bin bench dem --bed "$bed" --steps $steps --threads $t | rate) "
  done
done
for t in 1 2 3; do
  m=$(printf '%s\n' ${runs[$t]} | median)
  echo "bed=$bed hogs=$hogs cores=$(nproc) threads=$t runs=[${runs[$t]% }] median=$m"
done
