#!/usr/bin/env bash
# saltecs split over MPI ranks against LAMMPS on the same beds, alternating,
# N rounds (default 3): the peer's 8000-grain beds (20 000 steps) and 13 of
# them side by side (104 000 grains, 2000 steps; LAMMPS: bench/lammps_copies.in),
# each on 1 and 2 ranks; and weak scaling, 6 copies on 1 rank against 12 on 2.
#   bench/mpi_vs_lammps.sh [N]   (needs ../shared/peer/lammps.sh setup once, and
#                                 Open MPI: apt-get install libopenmpi-dev openmpi-bin libclang-dev)
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --quiet --features mpi
median() { sort -g | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
n=${1:-3}
peer=$(cd ../shared/peer && pwd)
bin=$(mktemp -d)/saltecs && cp target/release/saltecs "$bin"
PEER_HOME=${PEER_HOME:-$HOME/.cache/saltecs-peer}
site=$("$PEER_HOME/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
lmp=$site/lammps/lmp
mpich=$(ls -d "$PEER_HOME"/mpich/*/data | head -1)   # MPICH, which the LAMMPS wheel links
rate() { sed -n 's/^particle_steps_per_s=//p'; }
saltecs() { # ranks bed copies steps
  mpirun --allow-run-as-root --oversubscribe -np "$1" "$bin" bench dem --bed "$2" --copies "$3" --steps "$4" --peer "$peer" | tee -a "$log" | rate
}
lammps() { # ranks bed copies steps
  local w; w=$(mktemp -d); cp "$peer"/*.in "$peer"/*.data bench/lammps_copies.in "$w"/
  (cd "$w" && LD_LIBRARY_PATH=$mpich/lib OMP_NUM_THREADS=1 "$mpich/bin/mpiexec" -np "$1" "$lmp" -in lammps_copies.in \
    -var pdir "$w" -var state "$2" -var nsteps "$4" -var copies "$3" -log log.lammps -screen none)
  python3 -c "import sys; w=sys.argv[1].split(); print('particle_steps_per_s=%.4g' % (float(w[-2])*float(w[8])/float(w[3])))" \
    "$(grep '^Loop time of' "$w/log.lammps" | tail -1)" | rate
  rm -rf "$w"
}
log=$(mktemp)
echo "saltecs $(git rev-parse --short HEAD), $(nproc) cores: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2)"
for case in "settled 1 20000" "agitated 1 20000" "settled 13 2000" "agitated 13 2000"; do
  read -r bed copies steps <<<"$case"
  s1=(); s2=(); l1=(); l2=()
  for ((k = 0; k < n; k++)); do
    s1+=("$(saltecs 1 "$bed" "$copies" "$steps")")
    l1+=("$(lammps 1 "$bed" "$copies" "$steps")")
    s2+=("$(saltecs 2 "$bed" "$copies" "$steps")")
    l2+=("$(lammps 2 "$bed" "$copies" "$steps")")
  done
  m() { printf '%s\n' "$@" | median; }
  a=$(m "${s1[@]}"); b=$(m "${s2[@]}"); c=$(m "${l1[@]}"); d=$(m "${l2[@]}")
  echo "bed=$bed copies=$copies saltecs_1r=[${s1[*]}] saltecs_2r=[${s2[*]}] lammps_1r=[${l1[*]}] lammps_2r=[${l2[*]}]"
  awk -v a="$a" -v b="$b" -v c="$c" -v d="$d" -v bed="$bed" -v cp="$copies" 'BEGIN {
    printf "bed=%s copies=%s medians saltecs 1r=%.3e 2r=%.3e (2r/1r %.2f) lammps 1r=%.3e 2r=%.3e (2r/1r %.2f) saltecs/lammps 1r %.2f 2r %.2f\n",
      bed, cp, a, b, b/a, c, d, d/c, a/c, b/d }'
done
w1=(); w2=()
for ((k = 0; k < n; k++)); do
  w1+=("$(saltecs 1 agitated 6 2000)"); w2+=("$(saltecs 2 agitated 12 2000)")
done
a=$(printf '%s\n' "${w1[@]}" | median); b=$(printf '%s\n' "${w2[@]}" | median)
echo "weak scaling (agitated, 6 copies a rank): 1r=[${w1[*]}] 2r=[${w2[*]}]"
awk -v a="$a" -v b="$b" 'BEGIN {printf "weak scaling medians 1r=%.3e 2r=%.3e efficiency (2r / 2 x 1r) %.2f\n", a, b, b/(2*a)}'
echo "exchange shares (saltecs, 2 ranks):"; grep -h "^MPI ranks  *2" "$log" | sed 's/^/  /' | sort | uniq -c | sort -rn | head -5 || true
