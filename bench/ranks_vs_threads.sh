#!/usr/bin/env bash
# Two threads against two MPI ranks on the same two cores, alternating, N
# rounds (default 5): on each of the peer's 8000-grain beds, particle-steps/s
# of `bench dem` on one thread, on two threads (every call on both:
# --fixed-pool), split over two MPI ranks of one thread each, and two
# one-thread runs at once (the machine's ceiling in those seconds: what two
# runs that share nothing get, summed). The ranks split the bed in x and meet
# two or three times a step; the threads meet at the end of every phase.
# COPIES lays that many copies of each bed side by side (13: 104 000 grains).
#   bench/ranks_vs_threads.sh [N] [STEPS] [COPIES]   (needs Open MPI, as bench/mpi_vs_lammps.sh)
source "$(dirname "$0")/common.sh"
n=${1:-5}
steps=${2:-20000}
copies=${3:-1}
# The ranks' build in its own folder, so that the threads' (common.sh's) stays.
CARGO_TARGET_DIR=target/mpi cargo build --release --quiet --features mpi
dir=$(mktemp -d)
cp target/release/saltecs "$dir/threads" && cp target/mpi/release/saltecs "$dir/ranks"
peer=$(cd ../shared/peer && pwd)
rate() { sed -n 's/^particle_steps_per_s=//p'; }
dem() { "$dir/threads" bench dem --peer "$peer" --steps "$steps" --copies "$copies" "$@" | rate; }
echo "saltecs $(git rev-parse --short HEAD), $(nproc) cores: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2)"
for bed in settled agitated; do
  one=(); two=(); ranks=(); ceil=()
  for ((k = 0; k < n; k++)); do
    one+=("$(dem --bed "$bed" --threads 1)")
    two+=("$(dem --bed "$bed" --threads 2 --fixed-pool)")
    ranks+=("$(mpirun --allow-run-as-root --oversubscribe -np 2 "$dir/ranks" bench dem --peer "$peer" --steps "$steps" --copies "$copies" --bed "$bed" --threads 1 | rate)")
    dem --bed "$bed" --threads 1 >"$dir/a" & dem --bed "$bed" --threads 1 >"$dir/b"; wait
    ceil+=("$(awk '{s += $1} END {print s}' "$dir/a" "$dir/b")")
  done
  m() { printf '%s\n' "$@" | median; }
  a=$(m "${one[@]}")
  echo "bed=$bed copies=$copies one=[${one[*]}] two_threads=[${two[*]}] two_ranks=[${ranks[*]}] two_runs_at_once=[${ceil[*]}]"
  # Each round's own ratios (a round's runs are seconds apart), then their medians.
  r() { local -n xs=$1; for ((k = 0; k < n; k++)); do awk -v x="${xs[k]}" -v o="${one[k]}" 'BEGIN {printf "%.3f\n", x / o}'; done; }
  echo "bed=$bed rounds' ratios to one thread: threads [$(r two | paste -sd' ')] ranks [$(r ranks | paste -sd' ')] ceiling [$(r ceil | paste -sd' ')]"
  awk -v a="$a" -v t="$(r two | median)" -v rk="$(r ranks | median)" -v c="$(r ceil | median)" -v bed="$bed" 'BEGIN {
    printf "bed=%s one thread %.3e; medians of the rounds: two threads %.2f, two ranks %.2f, ceiling %.2f\n", bed, a, t, rk, c }'
done
rm -rf "$dir"
