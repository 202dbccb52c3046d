#!/usr/bin/env bash
# Kills a run with SIGKILL at random moments (20 times by default), resumes it
# after each kill, and compares every table row for row, and the final state
# byte for byte, with an uninterrupted run (tests/resume.rs, the test CI runs
# with 3 kills). Two scenes: the quick scene (SIMPLEC k-epsilon gas, smooth
# wall) and the same with the Column gas, a rough wall (grains held where they
# touch it), Magnus and fluid torque.
#
#   bench/kill_resume.sh [KILLS]
set -euo pipefail
cd "$(dirname "$0")/.."
KILLS=${1:-20}
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); commit $(git rev-parse --short HEAD)"
for sets in "" "bottom_wall=Rough;physics.gas=Column;gas.nx=1;physics.magnus=true;physics.fluid_torque=true"; do
  echo "== scene quick ${sets:+with $sets}"
  SALTECS_KILLS=$KILLS SALTECS_KILL_SETS="$sets" cargo test --release --test resume -- --nocapture --exact \
    a_run_killed_at_random_moments_and_resumed_writes_the_uninterrupted_tables 2>&1 |
    grep -E "^kills|test result|panicked|differs|failed" 
done
