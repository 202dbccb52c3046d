#!/usr/bin/env bash
# The speed-accuracy sweeps of results/tradeoff/: the quick scene (the paper's
# grains, contact law, forcing and SIMPLEC gas at the paper's cell size in a
# 4 cm x 10 cm box, 2030 grains, 0.5 s), one knob at a time around the
# paper's settings. Raw outputs go to out/tradeoff/ (not committed); the
# tables, summaries and charts are copied here.
# Usage: bash results/tradeoff/make.sh [knob ...]   (default: all)
set -euo pipefail
cd "$(dirname "$0")/../.."
# SALTECS_BIN: a saltecs binary built elsewhere (default: build this tree).
bin=${SALTECS_BIN:-}
if [ -z "$bin" ]; then cargo build --release -q; bin=target/release/saltecs; fi
jobs=${JOBS:-1}
# ANALYSE=1: run nothing, measure the folders under out/tradeoff/ again.
mode=--force
if [ -n "${ANALYSE:-}" ]; then mode=--analyse-only; fi
run() {
    local knob=$1; shift
    # One statistics window for every variant (0.2 s to the end at 0.5 s), so
    # that the comparison is not of different stretches of the transient.
    "$bin" sweep quick --out "out/tradeoff/$knob" $mode --jobs "$jobs" \
        --set output.steady_state.statistics_start_s=0.2 "$@"
    "$bin" report "out/tradeoff/$knob"
    mkdir -p "results/tradeoff/$knob"
    cp "out/tradeoff/$knob"/{summary.md,sweep.parquet,sweep.json} "results/tradeoff/$knob/"
    cp "out/tradeoff/$knob"/report/{report.md,pareto_ks.png,pareto_flux.png,pareto_restitution.png} "results/tradeoff/$knob/"
}
# The two cheap settings (gas beside the particle steps, 20 particle steps per
# gas step), and with them the loosest solve (one outer iteration, one line
# sweep per equation), each against the paper's settings (variant 0).
cheap="gas.solve_beside_particles=false,true;time.substeps_per_gas_step=10,20"
cheapest="$cheap;gas.solver.outer_iterations=2,1;gas.solver.momentum_sweeps=2,1;gas.solver.turbulence_sweeps=2,1"
# Case 1 branched from its warm start (scenarios/warm/case1) with the cheapest
# settings, three perturbed copies of each, 0.4 s; copied to $1, the rest of
# the arguments given to the sweep (how it runs or which window it measures).
case1_copies() {
    local dest=$1; shift
    "$bin" sweep case1 --from scenarios/warm/case1 --seeds 3 --out out/tradeoff/fastest_case1 --jobs "$jobs" \
        --duration 0.4 --set output.steady_state.statistics_start_s=0.1 --vary "$cheapest" --reference 0 "$@"
    "$bin" report out/tradeoff/fastest_case1
    mkdir -p "$dest"
    cp out/tradeoff/fastest_case1/{summary.md,sweep.parquet,sweep.json} "$dest/"
    cp out/tradeoff/fastest_case1/report/{report.md,pareto_copies_ks.png,pareto_copies_flux.png} "$dest/"
}
knobs=${*:-"step stiffness grid gas substeps switches solver lagged fast fastest fastest_case1 seed"}
for k in $knobs; do
    case $k in
    # The gas step stays at ~20 us (the paper's) while the particle step varies:
    # substeps zipped with the step (3.5 us x 6 = 21 us).
    step) run step --vary "time.particle_step_s=0.5e-6,1e-6,2e-6,3.5e-6;time.substeps_per_gas_step=40,20,10,6" ;;
    # Steps per contact fixed: dt scales with 1/sqrt(k) (2 us at the paper's 1500 N/m),
    # the gas step again ~20 us; the damping keeps the paper's restitution (contact.restitution).
    stiffness) run stiffness --set contact.damping_n_s_m=none --set contact.restitution=0.694 \
        --vary "contact.stiffness_n_m=375,750,1500,3000,6000;time.particle_step_s=4e-6,2.828e-6,2e-6,1.414e-6,1e-6;time.substeps_per_gas_step=5,7,10,14,20" ;;
    grid) run grid --vary "gas.nx=10,20,30;gas.ny=14,28,42" ;;
    gas) run gas --vary physics.gas=Column,SimplecKEpsilon --reference 1 ;;
    substeps) run substeps --vary time.substeps_per_gas_step=1,10,20 ;;
    # The paper's claim that Magnus and the rough wall change nothing, on equal
    # windows and with a second seed: Case 3 also differs from Case 1 in its
    # domain height, these variants do not.
    switches) run switches --vary "physics.magnus=false,true,false;bottom_wall=Smooth,Smooth,Rough" \
        --vary grains.seed=7,8 --reference 0 ;;
    # The SIMPLEC solve's own convergence (outer iterations, line sweeps of the
    # momentum and k-epsilon equations, pressure-correction tolerance), one at a
    # time from the default (variant 0), against all three tightened at once.
    solver) run solver --set gas.solver.pressure_max_iterations=400 \
        --vary "gas.solver.outer_iterations=2,1,4,2,2,2,2,4;gas.solver.momentum_sweeps=2,2,2,1,4,2,2,4;gas.solver.turbulence_sweeps=2,2,2,1,4,2,2,4;gas.solver.pressure_tolerance=1e-3,1e-3,1e-3,1e-3,1e-3,1e-2,1e-5,1e-5" \
        --reference 7 ;;
    # The gas solved beside the particle steps (coupling lagged one gas step),
    # two seeds each, against the paper's order with seed 7.
    lagged) run lagged --vary gas.solve_beside_particles=false,true --vary grains.seed=7,8 --reference 0 ;;
    # The two cheap settings together (gas beside the particle steps, 20
    # particle steps per gas step), two seeds each, against the paper's
    # settings with seed 7: each alone is inside the noise, this checks both at once.
    fast) run fast --vary "$cheap" --vary grains.seed=7,8 --reference 0 ;;
    # The cheapest SIMPLEC step: the two cheap settings of fast/ with one outer
    # iteration and one line sweep per equation (each inside the noise alone in
    # solver/), three seeds each, against the paper's settings with seed 7
    # (variant 0); the paper's settings with seeds 8 and 9 are the noise floor.
    fastest) run fastest --vary "$cheapest" --vary grains.seed=7,8,9 --reference 0 ;;
    # The same in the paper's box: Case 1 as perturbed copies, measured over
    # 0.1-0.4 s and again over 0.25-0.4 s (late/), as warm/ does.
    fastest_case1)
        case1_copies results/tradeoff/fastest/case1 $mode
        case1_copies results/tradeoff/fastest/case1/late --analyse-only --statistics-from 0.25 ;;
    # The noise floor: the paper's settings with other seeds, against seed 7.
    seed) run seed --vary grains.seed=7,8,9 --reference 0 ;;
    *) echo "unknown knob $k" >&2; exit 2 ;;
    esac
done
