#!/usr/bin/env bash
# Instructions per particle step, saltecs (`bench dem`, one thread) and the
# LAMMPS peer (one rank), on the peer's two beds, under `valgrind
# --tool=callgrind`: a count that machine noise does not move. Each code runs
# N1 and N2 steps and the difference is divided by (N2 - N1) x 8000, so that
# set-up (reading the bed, the first neighbour build) drops out.
#   bench/instructions_vs_lammps.sh [N1] [N2]   (default 200 and 1200;
#   needs ../shared/peer/lammps.sh setup once, and valgrind)
source "$(dirname "$0")/common.sh"
n1=${1:-200}
n2=${2:-1200}
grains=8000
peer=$(cd ../shared/peer && pwd)
site=$(ls -d "${PEER_HOME:-$HOME/.cache/saltecs-peer}"/venv/lib/python3*/site-packages)
lmp=$site/lammps/lmp
mpich=$(ls -d "${PEER_HOME:-$HOME/.cache/saltecs-peer}"/mpich/*/data 2>/dev/null | head -1)
[[ -x $lmp ]] || { echo "LAMMPS not installed: run ../shared/peer/lammps.sh setup" >&2; exit 1; }
# Total instructions (Ir) of one command under callgrind.
count() {
  local f; f=$(mktemp)
  valgrind --tool=callgrind --callgrind-out-file="$f" "$@" > /dev/null 2>&1
  callgrind_annotate "$f" 2>/dev/null | awk '/PROGRAM TOTALS/ {gsub(",", "", $1); print $1; exit}'
  rm -f "$f"
}
saltecs() { count ./target/release/saltecs bench dem --bed "$1" --threads 1 --steps "$2"; }
lammps() {
  local w; w=$(mktemp -d); cp "$peer"/*.in "$peer"/*.data "$w"/
  (cd "$w" && LD_LIBRARY_PATH=$mpich/lib OMP_NUM_THREADS=1 count "$lmp" -in bed.in -var pdir "$w" -var state "$1" \
    -var nsteps "$2" -log none -screen none)
  rm -rf "$w"
}
for bed in settled agitated; do
  for code in saltecs lammps; do
    a=$($code $bed "$n1"); b=$($code $bed "$n2")
    awk -v c=$code -v bed=$bed -v a="$a" -v b="$b" -v d=$((n2 - n1)) -v g=$grains \
      'BEGIN {printf "bed=%s code=%s Ir(%d more steps)=%.5e instructions_per_particle_step=%.1f\n", bed, c, d, b - a, (b - a) / (d * g)}'
  done
done
