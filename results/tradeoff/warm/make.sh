#!/usr/bin/env bash
# The speed-accuracy sweeps again, each variant branched from one steady
# state of the real-wind scene (scenarios/warm/wind: u* = 0.6 m/s, column gas,
# 1530 grains in a 10 cm x 10 cm box, 5 s in) as COPIES perturbed copies
# (saltecs sweep --from --seeds), so that no variant pays for its own spin-up
# and every chart shows the noise floor. One knob at a time around the scene's
# settings (the paper's grains, contact law and steps). Raw outputs go to
# out/tradeoff_warm/ (not committed); tables, summaries and charts are copied here.
# Usage: bash results/tradeoff/warm/make.sh [knob ...]   (default: all)
set -euo pipefail
cd "$(dirname "$0")/../../.."
bin=${SALTECS_BIN:-}
if [ -z "$bin" ]; then cargo build --release -q; bin=target/release/saltecs; fi
jobs=${JOBS:-2}
copies=${COPIES:-4}
mode=--force
if [ -n "${ANALYSE:-}" ]; then mode=--analyse-only; fi
run() {
    local knob=$1; shift
    # 0.4 s from the checkpoint; statistics over the last 0.3 s, after the
    # changed knob's own transient (and after the copies have parted: README).
    "$bin" sweep wind --from scenarios/warm/wind --seeds "$copies" --out "out/tradeoff_warm/$knob" $mode \
        --jobs "$jobs" --duration 0.4 --set output.steady_state.statistics_start_s=0.1 "$@"
    keep "$knob" "results/tradeoff/warm/$knob"
    # Again over the last 0.15 s only, where the copies have parted (README:
    # 1e-6 grows to independent fluxes in 0.2-0.3 s): a fair noise floor.
    "$bin" sweep wind --from scenarios/warm/wind --seeds "$copies" --out "out/tradeoff_warm/$knob" --analyse-only \
        --duration 0.4 --set output.steady_state.statistics_start_s=0.1 --statistics-from 0.25 "$@"
    keep "$knob" "results/tradeoff/warm/$knob/late"
}
keep() {
    "$bin" report "out/tradeoff_warm/$1"
    mkdir -p "$2"
    cp "out/tradeoff_warm/$1"/{summary.md,sweep.parquet,sweep.json} "$2/"
    cp "out/tradeoff_warm/$1"/report/{report.md,pareto_copies_ks.png,pareto_copies_flux.png} "$2/"
}
knobs=${*:-"step stiffness substeps switches rebuild"}
for k in $knobs; do
    case $k in
    # The gas step stays at ~20 us while the particle step varies (substeps zipped).
    step) run step --vary "time.particle_step_s=1e-6,2e-6,3.5e-6;time.substeps_per_gas_step=20,10,6" --reference 0 ;;
    # Steps per contact fixed: dt ~ 1/sqrt(k), restitution kept (contact.restitution).
    stiffness) run stiffness --set contact.damping_n_s_m=none --set contact.restitution=0.694 \
        --vary "contact.stiffness_n_m=750,1500,6000;time.particle_step_s=2.828e-6,2e-6,1e-6;time.substeps_per_gas_step=7,10,20" \
        --reference 2 ;;
    substeps) run substeps --vary time.substeps_per_gas_step=1,10,20 --reference 0 ;;
    # Magnus and the fluid torque, each alone, against neither (the scene's).
    switches) run switches --vary "physics.magnus=false,true,false;physics.fluid_torque=false,false,true" --reference 0 ;;
    # A control: rebuilding the pair list every step changes only the
    # summation order, never the physics: it must stay inside the noise floor.
    rebuild) run rebuild --vary neighbour.rebuild=WhenMoved,EveryStep --reference 0 ;;
    *) echo "unknown knob $k" >&2; exit 2 ;;
    esac
done
# How soon the copies part: the reference copies of the step and stiffness sweeps.
venv=target/tmp/winds-venv
if [[ ! -x $venv/bin/python ]]; then
  python3 -m venv $venv
  $venv/bin/pip install -q -r results/winds/requirements.txt
fi
[[ -d out/tradeoff_warm/step && -d out/tradeoff_warm/stiffness ]] && {
  for sweep in step stiffness; do
    ref=$(basename "$(ls -d out/tradeoff_warm/$sweep/v*_c1 | sed -n "$([ $sweep = step ] && echo 1 || echo 3)p")")
    $venv/bin/python results/tradeoff/warm/decorrelation.py "out/tradeoff_warm/$sweep" "${ref%_c1}"
    echo
  done
} > results/tradeoff/warm/decorrelation.md
$venv/bin/python results/tradeoff/warm/tables.py results/tradeoff/warm > results/tradeoff/warm/tables.md
