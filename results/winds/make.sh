#!/usr/bin/env bash
# The wind study: the runs (raw tables in out/winds/, not committed), their
# reports, then results/winds/ (runs.csv, runs.md, PNG figures) from them.
#   results/winds/make.sh            # runs what is missing, then the tables
#   results/winds/make.sh --tables   # the tables and figures only
# Each run one core, `jobs` side by side (default: the machine's cores).
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=./target/release/saltecs
jobs=${JOBS:-$(nproc)}
tau() { python3 -c "print(f'{1.2 * $1 ** 2:.6g}')"; }   # rho u*^2 [Pa]
# label u* seed launched duration_s [more --set]; u* = 3.5 m/s gets the paper's
# 0.35 m column (its flux decays over 4 cm: Case 1)
runs=(
  "u0.60 0.60 1 30 2.5" "u0.40 0.40 1 30 2.5" "u1.00 1.00 1 30 2.5" "u0.25 0.25 1 30 2.5"
  "u0.20 0.20 1 30 2.5" "u0.30 0.30 1 30 2.5" "u0.50 0.50 1 30 2.5" "u0.80 0.80 1 30 2.5"
  "u3.50 3.50 1 30 2.5 --set domain.height_m=0.35 --set gas.ny=350" "u0.40_s2 0.40 2 30 2.5" "u1.00_s2 1.00 2 30 2.5"
  "fluid_u0.40 0.40 1 0 1.5" "fluid_u0.60 0.60 1 0 1.5" "fluid_u1.00 1.00 1 0 1.5"
  "fluid_u1.50 1.50 1 0 1.5" "fluid_u2.50 2.50 1 0 1.5"
  "u0.60_5s 0.60 1 30 5" "u1.00_5s 1.00 1 30 5"
  # Continued to 6 s (bit-for-bit the same as the shorter runs over their
  # first seconds): the settings whose 2.5 s runs had not settled.
  "u0.25_6s 0.25 1 30 6" "u0.30_6s 0.30 1 30 6" "u0.40_6s 0.40 1 30 6" "u0.40_s2_6s 0.40 2 30 6"
  "u0.50_6s 0.50 1 30 6" "u0.80_6s 0.80 1 30 6" "u1.00_s2_6s 1.00 2 30 6"
)
if [[ "${1:-}" != --tables ]]; then
  for r in "${runs[@]}"; do
    read -r label u seed launched dur more <<<"$r"
    [[ -f out/winds/$label/run.json ]] && continue
    echo "$bin scenario wind --threads 1 --force --out out/winds/$label --duration $dur \
--set gas.top_shear_stress_pa=$(tau "$u") --set grains.seed=$seed --set grains.launched_count=$launched ${more:-} \
> out/winds/$label.log 2>&1"
  done | { mkdir -p out/winds; xargs -P "$jobs" -I{} bash -c {}; }
  for r in "${runs[@]}"; do
    read -r label _ <<<"$r"
    # The fits over make.py's window: the second half of the run.
    from=$(python3 -c "import json; print(json.load(open('out/winds/$label/run.json'))['simulated_s'] / 2)")
    $bin report out/winds/$label --from "$from" > /dev/null || echo "report of $label failed"
  done
fi
venv=target/tmp/winds-venv
if [[ ! -x $venv/bin/python ]]; then
  python3 -m venv $venv
  $venv/bin/pip install -q -r results/winds/requirements.txt
fi
$venv/bin/python results/winds/make.py out/winds results/winds
