#!/usr/bin/env bash
# More threads than free cores: the DEM benchmark beside HOGS CPU-bound
# processes (busy shell loops at the benchmark's own niceness), on one, two
# and three threads, alternating, N rounds; prints every run and the
# medians. On a 2-core machine with one hog, two threads have one free core
# between them: they must not be slower than one thread.
#   bench/shared_machine.sh [N] [BED] [HOGS]   (default 3 rounds, settled, 1 hog)
# BIN=... measures another build; BASE=... alternates a second build with
# it in every round (base first); THREADS="1 2" picks the thread counts,
# STEPS=... the particle steps of a run.
source "$(dirname "$0")/common.sh"
n=${1:-3}
bed=${2:-settled}
hogs=${3:-1}
steps=${STEPS:-10000}
bin=${BIN:-./target/release/saltecs}
bins=(${BASE:+"$BASE"} "$bin")
threads=(${THREADS:-1 2 3})
rate() { sed -n 's/^particle_steps_per_s=//p'; }
pids=()
for ((h = 0; h < hogs; h++)); do
  bash -c 'while :; do :; done' &
  pids+=($!)
done
trap 'kill "${pids[@]}" 2>/dev/null' EXIT
declare -A runs
for ((k = 0; k < n; k++)); do
  for b in "${!bins[@]}"; do
    for t in "${threads[@]}"; do
      r=$(${bins[$b]} bench dem --bed "$bed" --steps $steps --threads $t | rate)
      echo "round=$k bin=${bins[$b]} threads=$t particle_steps_per_s=$r"
      runs[$b,$t]+="$r "
    done
  done
done
for b in "${!bins[@]}"; do
  for t in "${threads[@]}"; do
    m=$(printf '%s\n' ${runs[$b,$t]} | median)
    echo "bin=${bins[$b]} bed=$bed hogs=$hogs cores=$(nproc) threads=$t runs=[${runs[$b,$t]% }] median=$m"
  done
done
