//! Stability at the extremes (issue 6 §3): each extreme either runs stably
//! with physically sane results, checked against analytic numbers where
//! there are any, or is refused before it starts with a message that says
//! why and what to change.

mod common;

use std::path::{Path, PathBuf};

use bevy_ecs::prelude::*;
use common::*;
use saltecs::components::scenario::*;
use saltecs::components::*;
use saltecs::run::{RunOptions, run_scene, run_scene_with};
use saltecs::scenario::{from_scenario, restitution};
use saltecs::sim::Simulation;

/// Phase offsets of the first gap, in particle steps (kept off whole steps,
/// where round-off decides on which step the contact begins).
fn phases() -> Vec<f64> {
    (0..10).map(|k| 5.05 + 0.1 * k as f64).collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn max_dev(v: &[f64], e: f64) -> f64 {
    v.iter().map(|x| (x - e).abs()).fold(0.0, f64::max)
}

fn grain_mass(d: f64) -> f64 {
    RHO * std::f64::consts::PI * d.powi(3) / 6.0
}

/// The Eq. (19) limit `(pi/5) sqrt(m_p / k)` [s], computed here, not taken from the code.
fn eq19_limit(d: f64, k: f64) -> f64 {
    std::f64::consts::PI / 5.0 * (grain_mass(d) / k).sqrt()
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("saltecs-extremes-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

// ------------------------------------------------------------ Eq. (19) limit

#[test]
fn steps_at_and_just_under_the_eq19_limit_run_and_rebound_as_eq18() {
    let limit = eq19_limit(D, K);
    assert!((limit - 3.6227e-6).abs() < 1e-10, "Eq. (19) limit {limit:e}");
    assert_eq!(load(base_scenario()).derived.tsuji_limit_s, limit);
    let e_pair = restitution(ETA, 0.5 * mass(), K);
    let e_wall = restitution(ETA, mass(), K);
    for f in [0.99, 1.0] {
        let mut s = base_scenario();
        s.time.particle_step_s = f * limit;
        // Accepted without the flag.
        from_scenario(s.clone(), PathBuf::new(), &[]).unwrap_or_else(|e| panic!("{f} x limit refused: {e}"));
        let pair: Vec<f64> = phases().iter().map(|&g| pair_restitution_in(s.clone(), 1.0, g)).collect();
        let wall: Vec<f64> = phases().iter().map(|&g| wall_restitution_in(s.clone(), 1.0, g)).collect();
        println!(
            "{f} x limit: pair {:.4} (max dev {:.3}), wall {:.4} (max dev {:.3})",
            mean(&pair),
            max_dev(&pair, e_pair),
            mean(&wall),
            max_dev(&wall, e_wall)
        );
        // A pair contact lasts 3.5 steps here, a wall contact 5: a single
        // collision depends on the phase (measured: the farthest phase 0.19
        // from Eq. 18 for a pair, 0.10 for the wall), the mean over phases
        // much less (pair 0.582-0.590 for 0.594, wall 0.691-0.696 for 0.694).
        // No phase gains energy.
        assert!((mean(&pair) - e_pair).abs() < 0.02, "{f}: pair mean {} vs {e_pair}; {pair:?}", mean(&pair));
        assert!((mean(&wall) - e_wall).abs() < 0.015, "{f}: wall mean {} vs {e_wall}; {wall:?}", mean(&wall));
        assert!(max_dev(&pair, e_pair) < 0.2 && max_dev(&wall, e_wall) < 0.15, "{f}: {pair:?} {wall:?}");
        assert!(pair.iter().chain(&wall).all(|&e| e > 0.0 && e < 1.0), "{f}: {pair:?} {wall:?}");
    }
}

#[test]
fn a_step_above_the_eq19_limit_is_refused_naming_field_value_limit_and_flag() {
    let mut s = base_scenario();
    s.time.particle_step_s = 4e-6;
    let e = from_scenario(s.clone(), PathBuf::new(), &[]).unwrap_err().to_string();
    for want in [
        "`time.particle_step_s`",
        "4e-6 s",
        "Eq. (19) limit",
        "3.6227e-6 s",
        "time.allow_above_tsuji_limit",
        "--allow-large-step",
    ] {
        assert!(e.contains(want), "`{want}` missing from: {e}");
    }
    // With the flag the scene is accepted.
    s.time.allow_above_tsuji_limit = true;
    assert!(from_scenario(s, PathBuf::new(), &[]).is_ok());
}

#[test]
fn with_the_flag_a_step_above_the_limit_runs_finite_and_the_pair_energy_gain_stays_bounded() {
    // What the flag lets through: the wall contact (m_eff = m_p, the mass
    // Eq. 19 is written for) still rebounds as Eq. (18) says on average, but
    // a pair contact (m_eff = m_p / 2, so its own limit is 1/sqrt(2) of
    // Eq. 19) resolved in 2.4 (1.5 x) or 1.8 (2 x) steps rebounds with e > 1
    // at some phases: the explicit integrator makes energy, a known defect.
    // The flag is for scenes where contacts do not matter (an empty channel's
    // gas), as its warning says. Measured (the phases are fixed, so these
    // are deterministic): at 1.5 x pair 0.44-1.12, wall mean 0.693; at 2 x
    // pair 0.32-2.58 (mean 1.30), wall mean 0.710, for Eq. (18)'s 0.594 and
    // 0.694. Guarded: the run stays finite, every grain rebounds, the wall
    // mean stays near Eq. (18), and the pair gain does not grow: its worst
    // phase and the 2 x mean are bounded about 5% above what they measure.
    // Nothing asks for e > 1, so a fix that brings pairs toward Eq. (18)
    // passes.
    let limit = eq19_limit(D, K);
    let e_wall = restitution(ETA, mass(), K);
    let run = |f: f64| {
        let mut s = base_scenario();
        s.time.particle_step_s = f * limit;
        s.time.allow_above_tsuji_limit = true;
        let pair: Vec<f64> = phases().iter().map(|&g| pair_restitution_in(s.clone(), 1.0, g)).collect();
        let wall: Vec<f64> = phases().iter().map(|&g| wall_restitution_in(s.clone(), 1.0, g)).collect();
        println!("{f} x limit: pair {pair:.3?} (mean {:.3}), wall mean {:.4}", mean(&pair), mean(&wall));
        assert!(pair.iter().chain(&wall).all(|&e| e.is_finite() && e > 0.0), "{f} x: {pair:?} {wall:?}");
        (pair, wall)
    };
    let worst = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (pair, wall) = run(1.5);
    // Wall: 0.02, the pair-mean tolerance at the limit (measured 0.0004 off here).
    assert!((mean(&wall) - e_wall).abs() < 0.02, "1.5 x: wall mean {} vs {e_wall}", mean(&wall));
    assert!(worst(&pair) < 1.2, "1.5 x: a pair phase rebounds with e = {} (measured 1.124): {pair:?}", worst(&pair));
    let (pair, wall) = run(2.0);
    // Wall: a contact of 2.5 steps; measured 0.016 off, allowed about twice that.
    assert!((mean(&wall) - e_wall).abs() < 0.03, "2 x: wall mean {} vs {e_wall}", mean(&wall));
    assert!(worst(&pair) < 2.7, "2 x: a pair phase rebounds with e = {} (measured 2.582): {pair:?}", worst(&pair));
    assert!(mean(&pair) < 1.37, "2 x: pair mean {} (measured 1.30): {pair:?}", mean(&pair));
}

#[test]
fn stiffer_springs_with_a_step_scaled_by_sqrt_k0_over_k_rebound_the_same() {
    // With a target restitution (eta follows from k) and dt ~ 1/sqrt(k), a
    // collision is the same in dimensionless time: the restitution may not
    // depend on k (no hidden length or force scale). Measured: equal to 1e-12.
    let e_of = |k: f64| {
        let mut s = base_scenario();
        s.contact.stiffness_n_m = k;
        s.contact.damping_n_s_m = None;
        s.contact.restitution = Some(0.7);
        s.time.particle_step_s = DT * (K / k).sqrt();
        let eta = load(s.clone()).derived.eta_n_s_m;
        let analytic = restitution(eta, 0.5 * mass(), k);
        let sim: Vec<f64> = phases().iter().map(|&g| pair_restitution_in(s.clone(), 1.0, g)).collect();
        (analytic, sim)
    };
    let (a0, e0) = e_of(K);
    assert!((mean(&e0) - a0).abs() < 0.02 && max_dev(&e0, a0) < 0.1, "k0: {e0:?} vs {a0}");
    for k in [1e4, 1e5] {
        let (a, e) = e_of(k);
        assert!((a - a0).abs() < 1e-12, "analytic pair restitution {a} at k = {k} vs {a0}");
        for (x, y) in e.iter().zip(&e0) {
            assert!((x - y).abs() < 1e-6, "k = {k}: {e:?} vs k0 {e0:?}");
        }
    }
}

// ------------------------------------------------------------ grain size

/// A scene for grains of diameter `d` with a target restitution of 0.7 and
/// a step at the same fraction (0.55) of their Eq. (19) limit as the paper's.
fn sized_scene(d: f64) -> Scenario {
    let mut s = base_scenario();
    s.grains.diameter_m = d;
    let side = (30.0 * d).max(0.01);
    s.domain = Domain { width_m: side, height_m: side };
    s.grains.launch_height_m = 0.5 * side;
    s.contact.damping_n_s_m = None;
    s.contact.restitution = Some(0.7);
    s.time.particle_step_s = DT / 3.6227e-6 * eq19_limit(d, K);
    s.output.probe_heights_m = vec![0.4 * side];
    s.output.probe_band_m = 0.05 * side;
    s
}

#[test]
fn tiny_and_large_grains_with_the_step_they_need_rebound_as_eq18() {
    for d in [5e-5, 2e-3] {
        let s = sized_scene(d);
        let l = load(s.clone());
        let (e_pair, e_wall) = (restitution(l.derived.eta_n_s_m, 0.5 * grain_mass(d), K), l.derived.restitution_wall);
        assert!((e_wall - 0.7).abs() < 1e-12);
        let pair: Vec<f64> = phases().iter().map(|&g| pair_restitution_in(s.clone(), 1.0, g)).collect();
        let wall: Vec<f64> = phases().iter().map(|&g| wall_restitution_in(s.clone(), 1.0, g)).collect();
        println!(
            "d = {d}: dt {:e}, pair {:.4} for {e_pair:.4}, wall {:.4} for {e_wall:.4}",
            s.time.particle_step_s,
            mean(&pair),
            mean(&wall)
        );
        // The tolerances of tests/restitution.rs at the paper's step
        // (measured: pair 0.514-0.623, mean 0.603 for 0.602; wall mean 0.692).
        assert!((mean(&pair) - e_pair).abs() < 0.02 && max_dev(&pair, e_pair) < 0.1, "d = {d}: {pair:?} vs {e_pair}");
        assert!((mean(&wall) - e_wall).abs() < 0.01 && max_dev(&wall, e_wall) < 0.06, "d = {d}: {wall:?} vs {e_wall}");
    }
}

/// Drops `n` grains of the scene's diameter at random, non-overlapping places
/// in the lower 80% of the box.
fn drop_pile(s: &Scenario, n: usize, seed: u64) -> Vec<GrainState> {
    let d = s.grains.diameter_m;
    let mut rng = saltecs::init::Rng::new(seed);
    let mut grains: Vec<GrainState> = Vec::new();
    while grains.len() < n {
        let p = DVec2::new(rng.range(0.0, s.domain.width_m), rng.range(0.5 * d, 0.8 * s.domain.height_m));
        if grains.iter().all(|q| q.pos.distance(p) > 1.1 * d) {
            let mut g = grain(grains.len() as u32, p.x, p.y, 0.0, 0.0);
            g.diameter_m = d;
            grains.push(g);
        }
    }
    grains
}

#[test]
fn tiny_and_large_grains_settle_into_a_finite_pile() {
    // 60 grains dropped under gravity, settled for 40 free-fall times
    // sqrt(d / g) (0.09 s for 0.05 mm, 0.57 s for 2 mm), without the
    // tangential dashpot (README known limits). Measured: KE at the end 1e-25
    // (0.05 mm) and 2e-13 (2 mm) of its peak, deepest overlap during the fall
    // 1.3e-3 d and 1.2e-2 d, at rest 1.4e-7 d and 6.8e-4 d.
    for d in [5e-5, 2e-3] {
        let mut s = sized_scene(d);
        s.physics.gravity_m_s2 = 9.81;
        s.contact.tangential_damping_n_s_m = Some(0.0);
        s.domain.width_m = 10.0 * d;
        s.time.substeps_per_gas_step = 100;
        let grains = drop_pile(&s, 60, 11);
        let (w, h) = (s.domain.width_m, s.domain.height_m);
        let dt = s.time.particle_step_s;
        let gas_steps = (40.0 * (d / 9.81).sqrt() / (100.0 * dt)).ceil() as u64;
        let mut sim = sim(s, &grains, 1);
        let mut peak: f64 = 0.0;
        let mut max_overlap: f64 = 0.0;
        for _ in 0..gas_steps {
            sim.step();
            peak = peak.max(sim.kinetic_energy_j());
            max_overlap = max_overlap.max(sim.world.resource::<StepStats>().max_overlap_m);
        }
        let ke = sim.kinetic_energy_j();
        let end_overlap = sim.world.resource::<StepStats>().max_overlap_m;
        println!(
            "d = {d}: {gas_steps} gas steps, KE {ke:.3e} of peak {peak:.3e}, overlap max {:.3e} d, at the end {:.3e} d",
            max_overlap / d,
            end_overlap / d
        );
        assert!(sim.health().is_none(), "{:?}", sim.health());
        assert!(peak > 0.0 && ke < 1e-8 * peak, "d = {d}: KE {ke:.3e} J of peak {peak:.3e} J");
        // Static overlap under n grains is n m g / k: 1e-7 d (0.05 mm), 2e-3 d (2 mm) for 10 rows.
        assert!(end_overlap < 0.01 * d, "d = {d}: overlap {:.3e} d at rest", end_overlap / d);
        for g in sim.snapshot() {
            assert!(g.pos.is_finite() && g.vel.is_finite() && g.omega.is_finite(), "{g:?}");
            assert!(g.pos.x >= 0.0 && g.pos.x < w && g.pos.y > 0.4 * d && g.pos.y < h, "{g:?}");
        }
    }
}

// ------------------------------------------------------------ no wind

/// The still-air scene of the rest tests: a 5 mm box, gravity, `model` with
/// tau = 0 at the top, no tangential dashpot (as the README's known limits
/// advise for a bed that must be at rest).
fn rest_scene(model: GasModel) -> Scenario {
    let mut s = base_scenario();
    s.physics.gravity_m_s2 = 9.81;
    s.physics.gas = model;
    s.gas.top_shear_stress_pa = 0.0;
    s.domain = Domain { width_m: 0.005, height_m: 0.02 };
    s.grains.launch_height_m = 0.01;
    s.contact.tangential_damping_n_s_m = Some(0.0);
    s.time.substeps_per_gas_step = 10;
    s
}

/// Where the settled pile of the rest tests is kept: a checkpoint, so that
/// the tests start from a bed known to be at rest, with its contact history.
fn rest_pile_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/rest_pile")
}

/// Makes `tests/fixtures/rest_pile`: 150 grains dropped at random into the
/// rest scene without gas and stepped until the whole pile is at rest,
/// checked every 0.01 s (the fastest grain below 1e-7 m/s and the kinetic
/// energy below 1e-13 of its peak during the fall), for at most 0.5 s; the
/// first seed from 5 on whose pile does. Many piles never come fully to
/// rest: the model has no rolling resistance, and a grain left in a gap of
/// the bottom row can roll along the wall for ever (measured: seed 5 at the
/// reach of 30 steps, one grain at 5-11 um/s for 2 s). Which pile that is
/// depends on the round-off (another pair order gives another pile), so the
/// tests start from this committed one instead of settling one themselves.
/// Run by hand after a change to the checkpoint format: `cargo test --test
/// extremes -- --ignored make_the_rest_pile --nocapture` (it refuses to
/// replace an existing pile).
#[test]
#[ignore = "makes the committed fixture tests/fixtures/rest_pile"]
fn make_the_rest_pile() {
    let dir = rest_pile_dir();
    assert!(!dir.exists(), "{} exists: delete it first to make it anew", dir.display());
    let s = rest_scene(GasModel::None);
    let ron = saltecs::scenario::to_ron(&load(s.clone()).scenario);
    let settled = (5..25).find_map(|seed| {
        let mut sim = sim(s.clone(), &drop_pile(&s, 150, seed), 1);
        let mut peak = 0.0f64;
        for window in 1..=50 {
            for _ in 0..500 {
                sim.step();
                peak = peak.max(sim.kinetic_energy_j());
            }
            let ke = sim.kinetic_energy_j();
            let fastest = sim.snapshot().iter().map(|g| g.vel.length()).fold(0.0, f64::max);
            if ke < 1e-13 * peak && fastest < 1e-7 {
                let t = 0.01 * window as f64;
                println!(
                    "seed {seed}: at rest after {t:.2} s, KE {ke:.3e} J of peak {peak:.3e} J, fastest {fastest:.3e} m/s"
                );
                return Some(sim);
            }
        }
        println!("seed {seed}: not at rest after 0.5 s");
        None
    });
    let sim = settled.expect("no pile of seeds 5-24 came to rest in 0.5 s");
    // As a run folder (`checkpoints/step-N/`), which `checkpoint::read` takes.
    saltecs::checkpoint::write(&dir, &sim.checkpoint(&ron, 0.0, &Default::default())).unwrap();
}

fn rest_test(model: GasModel) {
    // The settled pile (`make_the_rest_pile`) branched into still air of
    // each model: over 0.05 s (25000 steps) its kinetic energy keeps falling
    // and no grain moves or creeps, whatever the pair order (the reach) of
    // this build. A bed at rest has the smallest reach at every setting, so
    // the reach does not enter. Measured: KE 3.3e-21 J -> 6e-27 to 9e-27 J,
    // largest displacement 2.7e-10 d, fastest grain 7e-11 m/s, for each
    // model; with the contact history dropped the pile slips (KE up to
    // 1.6e-17 J). The bounds: 1e-11 N m g d (2.4e-19 J) is an r.m.s. speed
    // of 2.5e-7 m/s, under the 1e-6 m/s allowed to the fastest grain; 2e-3 d
    // in 0.05 s is a mean creep of 1.3e-5 m/s; a grain rolling on the wall
    // at 5-11 um/s stays inside that and is caught by the speed bound.
    let (_, ck) = saltecs::checkpoint::read(&rest_pile_dir()).expect("the committed rest pile reads");
    let (mut sim, gas_start) =
        Simulation::from_checkpoint(&load(rest_scene(model)), &ck, true, 1).expect("the rest scene branches from it");
    let n = ck.store.len();
    // The scale of the energies: a grain falling one diameter.
    let mgd = n as f64 * grain_mass(D) * 9.81 * D;
    let ke_start = sim.kinetic_energy_j();
    let before = sim.snapshot();
    let mut ke_high = ke_start;
    for _ in 0..50 {
        sim.advance(50);
        ke_high = ke_high.max(sim.kinetic_energy_j());
    }
    let ke = sim.kinetic_energy_j();
    let after = sim.snapshot();
    let moved = before.iter().zip(&after).map(|(a, b)| a.pos.distance(b.pos)).fold(0.0, f64::max);
    let fastest = after.iter().map(|g| g.vel.length()).fold(0.0, f64::max);
    println!(
        "{model:?} (gas from {gas_start}): KE {ke_start:.3e} -> {ke:.3e} J (highest {ke_high:.3e}; N m g d {mgd:.3e} J), \
         moved {:.3e} d, fastest {fastest:.3e} m/s",
        moved / D
    );
    assert_eq!(n, 150);
    assert!(ke_start < 1e-11 * mgd, "{model:?}: the committed pile is not at rest: KE {ke_start:.3e} J");
    assert!(
        ke <= ke_start && ke_high < 1e-11 * mgd,
        "{model:?}: KE {ke_start:.3e} -> {ke:.3e} J, highest {ke_high:.3e} J"
    );
    assert!(moved < 2e-3 * D, "{model:?}: a grain crept {:.3e} d in 0.05 s", moved / D);
    assert!(fastest < 1e-6, "{model:?}: a grain moves at {fastest:.3e} m/s");
    if let Some(f) = sim.world.get_resource::<GasField>() {
        assert!(f.u.iter().all(|u| u.abs() < 1e-3), "{model:?}: still air moves: {:?}", f.u);
    }
}

#[test]
fn no_wind_no_gas_a_settled_bed_stays_at_rest() {
    rest_test(GasModel::None);
}

#[test]
fn no_wind_column_gas_with_zero_stress_a_settled_bed_stays_at_rest() {
    rest_test(GasModel::Column);
}

#[test]
fn no_wind_log_profile_with_zero_stress_a_settled_bed_stays_at_rest() {
    rest_test(GasModel::LogProfile);
}

// ------------------------------------------------------------ strong forcing, fast grains

/// Checks every grain of the store: finite, inside the periodic box, centre
/// above `y_min` and below the reflective top. Returns the lowest and highest centre.
fn check_inside(store: &GrainStore, w: f64, h: f64, y_min: f64, what: &str) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, 0.0f64);
    for k in 0..store.len() {
        let (p, v, r) = (store.pos[k], store.vel[k], store.radius[k]);
        assert!(
            p.is_finite() && v.is_finite() && store.omega[k].is_finite(),
            "{what}: grain {} {p:?} {v:?}",
            store.id[k]
        );
        assert!(p.x >= 0.0 && p.x < w, "{what}: grain {} left the periodic box: x = {}", store.id[k], p.x);
        assert!(p.y > y_min, "{what}: grain {} went through the wall: y = {:.3} d", store.id[k], p.y / (2.0 * r));
        assert!(p.y <= h - r + 1e-15, "{what}: grain {} above the reflective top: y = {}", store.id[k], p.y);
        lo = lo.min(p.y);
        hi = hi.max(p.y);
    }
    (lo, hi)
}

fn strong_forcing(model: GasModel) -> (f64, f64, f64, f64) {
    // 60 Pa (4 x the paper's 14.7 Pa, u* = 7.1 m/s) on a 410-grain bed in a
    // 2 cm x 5 cm box, 0.05 s, checked at every particle step.
    let mut s = base_scenario();
    s.physics.gravity_m_s2 = 9.81;
    s.physics.gas = model;
    s.gas.top_shear_stress_pa = 60.0;
    s.gas.ny = 25;
    s.domain = Domain { width_m: 0.02, height_m: 0.05 };
    s.grains.bed_count = 400;
    s.grains.launched_count = 10;
    s.grains.launch_height_m = 0.02;
    s.grains.launch_velocity_m_s = (1.0, -1.0);
    s.time.substeps_per_gas_step = 1;
    let l = load(s);
    let grains = saltecs::init::initial_state(&l.scenario, &l.base_dir).unwrap();
    let mut sim = Simulation::new(&l, &grains, 1).unwrap();
    let (mut lo, mut hi, mut overlap, mut fastest) = (f64::INFINITY, 0.0f64, 0.0f64, 0.0f64);
    for _ in 0..25_000 {
        sim.step();
        let st = sim.world.resource::<GrainStore>();
        let (a, b) = check_inside(st, 0.02, 0.05, 0.25 * D, &format!("{model:?} at 60 Pa"));
        lo = lo.min(a);
        hi = hi.max(b);
        fastest = st.vel.iter().map(|v| v.length()).fold(fastest, f64::max);
        overlap = overlap.max(sim.world.resource::<StepStats>().max_overlap_m);
    }
    assert!(sim.health().is_none(), "{:?}", sim.health());
    println!(
        "{model:?} at 60 Pa: lowest centre {:.3} d, highest {hi:.5} m, deepest overlap {:.3} d, fastest {fastest:.1} m/s",
        lo / D,
        overlap / D
    );
    (lo, hi, overlap, fastest)
}

#[test]
fn sixty_pascals_of_column_gas_keep_every_grain_in_the_box() {
    // Measured: fastest 35 m/s, deepest overlap 0.23 d, lowest centre 0.47 d; grains reach the top.
    let (_, hi, overlap, fastest) = strong_forcing(GasModel::Column);
    assert!(fastest > 10.0, "the forcing must be strong: fastest grain {fastest} m/s");
    assert!(hi > 0.05 - 2.0 * D, "no grain reached the top (highest {hi} m)");
    assert!(overlap < 0.5 * D, "deepest overlap {:.3} d", overlap / D);
}

#[test]
fn sixty_pascals_of_log_profile_wind_keep_every_grain_in_the_box() {
    // The prescribed wind reaches 150 m/s at the top. Measured: fastest 104 m/s,
    // deepest overlap 0.36 d, lowest centre 0.34 d; grains reach the top.
    let (_, hi, overlap, fastest) = strong_forcing(GasModel::LogProfile);
    assert!(fastest > 30.0, "the forcing must be strong: fastest grain {fastest} m/s");
    assert!(hi > 0.05 - 2.0 * D, "no grain reached the top (highest {hi} m)");
    assert!(overlap < 0.5 * D, "deepest overlap {:.3} d", overlap / D);
}

/// Kinetic + potential + the elastic energy of every spring (normal and
/// tangential, pairs and wall) [J].
fn total_energy(sim: &Simulation, k: f64, g: f64) -> f64 {
    let st = sim.world.resource::<GrainStore>();
    let pairs = sim.world.resource::<PairList>().parts();
    let w = sim.world.resource::<DemParams>().width_m;
    let mut e = sim.kinetic_energy_j();
    for i in 0..st.len() {
        e += st.mass[i] * g * st.pos[i].y;
        let wall = (st.radius[i] - st.pos[i].y).max(0.0);
        e += 0.5 * k * (wall * wall + st.wall_shear[i] * st.wall_shear[i]);
    }
    for q in 0..pairs.i.len() {
        let (a, b) = (pairs.i[q] as usize, pairs.j[q] as usize);
        let mut d = st.pos[b] - st.pos[a];
        d.x -= w * (d.x / w).round();
        let delta = (st.radius[a] + st.radius[b] - d.length()).max(0.0);
        e += 0.5 * k * (delta * delta + pairs.shear[q] * pairs.shear[q]);
    }
    e
}

#[test]
fn a_grain_fired_into_the_bed_at_50_m_s_neither_tunnels_nor_makes_energy() {
    // One grain fired at 50 m/s (straight down, and at 37 degrees) into a
    // 300-grain bed (10 rows, top row at 9.3 d), 10 ms, every particle step
    // checked. Measured: it digs 0.6-0.8 d below the top row's centres and
    // bounces out; the deepest overlap is 0.47 d; the total energy (kinetic,
    // potential, every spring) never exceeds its start by more than
    // round-off (4e-15 relative), and by the end most of the impact is dissipated.
    for v in [(0.0, -50.0), (30.0, -40.0)] {
        let mut s = base_scenario();
        s.physics.gravity_m_s2 = 9.81;
        s.domain = Domain { width_m: 0.01, height_m: 0.02 };
        s.grains.bed_count = 300;
        s.grains.launched_count = 1;
        s.grains.launch_height_m = 0.0025;
        s.grains.launch_velocity_m_s = v;
        s.time.substeps_per_gas_step = 1;
        let l = load(s);
        let grains = saltecs::init::initial_state(&l.scenario, &l.base_dir).unwrap();
        let fired = grains[300].id;
        let bed_top = grains[..300].iter().map(|g| g.pos.y).fold(0.0, f64::max);
        let mut sim = Simulation::new(&l, &grains, 1).unwrap();
        let e0 = total_energy(&sim, K, 9.81);
        let (mut lowest_fired, mut overlap, mut gain) = (f64::INFINITY, 0.0f64, f64::NEG_INFINITY);
        for _ in 0..5000 {
            sim.step();
            let st = sim.world.resource::<GrainStore>();
            check_inside(st, 0.01, 0.02, 0.25 * D, &format!("fired at {v:?}"));
            let k = st.id.iter().position(|&i| i == fired).unwrap();
            lowest_fired = lowest_fired.min(st.pos[k].y);
            overlap = overlap.max(sim.world.resource::<StepStats>().max_overlap_m);
            gain = gain.max(total_energy(&sim, K, 9.81) - e0);
        }
        let e_end = total_energy(&sim, K, 9.81);
        let end = sim.snapshot().into_iter().find(|g| g.id == fired).unwrap();
        println!(
            "fired at {v:?}: lowest {:.3} d below the top row, end y {:.2} d, deepest overlap {:.3} d, \
                  energy gain {gain:.3e} J of {e0:.3e} J, at the end {:.3e} J",
            (bed_top - lowest_fired) / D,
            end.pos.y / D,
            overlap / D,
            e_end - e0
        );
        assert!(sim.health().is_none(), "{:?}", sim.health());
        assert!(
            bed_top - lowest_fired < 1.5 * D,
            "the grain tunnelled {:.2} d into the bed",
            (bed_top - lowest_fired) / D
        );
        assert!(end.pos.y > bed_top, "the grain ended in the bed at {:.2} d", end.pos.y / D);
        assert!(overlap < 0.6 * D, "deepest overlap {:.3} d", overlap / D);
        assert!(gain < 1e-12 * e0, "energy grew by {gain:.3e} J of {e0:.3e} J");
        let ke_fired = 0.5 * mass() * 2500.0;
        assert!(e0 - e_end > 0.5 * ke_fired, "the bed must have dissipated the impact: {:.3e} J", e0 - e_end);
    }
}

#[test]
fn a_grain_fired_at_the_bare_wall_at_50_m_s_comes_back_as_eq18_says() {
    // The soft wall cannot stop 50 m/s within a radius: the damped spring's
    // deepest overlap is (v / w_d) exp(-gamma t*) sin(w_d t*), 0.74 d, so the
    // centre dips below the wall plane; the spring stays repulsive at any
    // depth, and the grain comes back with the speed-independent Eq. (18)
    // restitution (within the phase tolerance of the paper's step).
    let v = 50.0;
    let m = mass();
    let gamma = ETA / (2.0 * m);
    let wd = (K / m - gamma * gamma).sqrt();
    let t_star = (wd / gamma).atan() / wd;
    let deepest = v / wd * (-gamma * t_star).exp() * (wd * t_star).sin();
    let e_wall = restitution(ETA, m, K);
    let (mut es, mut overlaps) = (Vec::new(), Vec::new());
    for g in phases() {
        let s = base_scenario();
        let y0 = R + v * DT * g;
        let mut sim = sim(s, &[grain(0, 0.005, y0, 0.0, -v)], 1);
        let mut lowest = f64::INFINITY;
        for _ in 0..60 {
            sim.step();
            lowest = lowest.min(sim.world.resource::<GrainStore>().pos[0].y);
        }
        let out = sim.snapshot()[0];
        assert!(out.vel.y > 0.0 && out.pos.y > R, "{out:?}");
        overlaps.push((R - lowest) / deepest);
        es.push(out.vel.y / v);
    }
    println!(
        "50 m/s at the wall: deepest overlap {:.4} d (analytic), measured / analytic {overlaps:.4?}, e {es:.3?} for {e_wall:.4}",
        deepest / D
    );
    // A step at 50 m/s covers 0.3 d, so how deep a contact starts depends on
    // its phase (measured: 0.95-1.03 of the analytic peak, seen at step ends).
    assert!(overlaps.iter().all(|r| (r - 1.0).abs() < 0.08), "deepest overlap / analytic: {overlaps:?}");
    assert!(deepest > R, "the analytic overlap {:.3} d should exceed a radius", deepest / D);
    assert!((mean(&es) - e_wall).abs() < 0.01 && max_dev(&es, e_wall) < 0.06, "{es:?} vs {e_wall}");
}

// ------------------------------------------------------------ initial overlaps

/// A bed CSV of `n` grains in rows 1.05 d apart, in the peer's format.
fn bed_csv(dir: &Path, rows: &[(u32, f64, f64)]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let mut text = String::from("id,x_m,y_m,u_m_s,v_m_s,omega_rad_s,diameter_m\n");
    for &(id, x, y) in rows {
        text += &format!("{id},{x},{y},0,0,0,{D}\n");
    }
    let path = dir.join("bed.csv");
    std::fs::write(&path, text).unwrap();
    path
}

fn lattice(n: u32) -> Vec<(u32, f64, f64)> {
    (0..n).map(|k| (k, (0.5 + (k % 20) as f64) * 1.05 * D, R + (k / 20) as f64 * 1.05 * D)).collect()
}

fn csv_scene(dir: &Path, n: u32) -> saltecs::scenario::LoadedScenario {
    let mut s = base_scenario();
    s.grains.bed_count = n;
    s.grains.bed_csv = Some("bed.csv".into());
    from_scenario(s, dir.to_path_buf(), &[]).unwrap()
}

#[test]
fn heavily_overlapping_initial_grains_are_refused_with_their_count_and_the_worst() {
    let dir = temp_dir("overlap");
    let mut rows = lattice(60);
    // Three pairs pushed together: overlaps of 0.30 d, 0.20 d and 0.10 d.
    for (k, ov) in [(21usize, 0.30), (25, 0.20), (29, 0.10)] {
        rows[k].1 = rows[k - 1].1 + (1.0 - ov) * D;
    }
    bed_csv(&dir, &rows);
    let scene = csv_scene(&dir, 60);
    let e = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap_err();
    println!("{e}");
    for want in
        ["bed.csv", "3 pairs", "0.01 of a diameter", "grains 20 at", "and 21 at", "0.300 d", "Move the grains apart"]
    {
        assert!(e.contains(want), "`{want}` missing from: {e}");
    }
    // The release speed it quotes is delta sqrt(k / (m/2)).
    let speed = 0.3 * D * (K / (0.5 * mass())).sqrt();
    assert!(e.contains(&format!("{speed:.2} m/s")), "{speed:.2} m/s missing from: {e}");
    // run_scene refuses it before it starts: no output folder.
    let out = dir.join("out");
    let opts = RunOptions { out: Some(out.clone()), force: false, threads: 1, progress: false };
    assert!(run_scene(&scene, &opts).unwrap_err().contains("3 pairs"));
    assert!(!out.exists(), "a refused scene must not leave an output folder");

    // An overlap of 0.008 d passes.
    let mut rows = lattice(60);
    rows[21].1 = rows[20].1 + 0.992 * D;
    bed_csv(&dir, &rows);
    let scene = csv_scene(&dir, 60);
    assert!(saltecs::init::initial_state(&scene.scenario, &scene.base_dir).is_ok());
    // Across the periodic seam too: grain 0 at x = 0.3 R and the row's last grain moved to the far edge.
    let mut rows = lattice(20);
    rows[0].1 = 0.3 * R;
    rows[19].1 = 0.01 - 0.3 * R;
    bed_csv(&dir, &rows);
    let scene = csv_scene(&dir, 20);
    let e = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap_err();
    assert!(e.contains("1 pair of") && e.contains("0.700 d"), "{e}");
    // A grain sunk into the wall.
    let mut rows = lattice(20);
    rows[5].2 = 0.3 * D;
    bed_csv(&dir, &rows);
    let scene = csv_scene(&dir, 20);
    let e = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap_err();
    assert!(e.contains("1 grain overlapping the bottom wall") && e.contains("grain 5") && e.contains("0.200 d"), "{e}");
    // A non-finite value in the CSV.
    let mut text = std::fs::read_to_string(dir.join("bed.csv")).unwrap();
    text = text.replacen(",0,0,0,", ",NaN,0,0,", 1);
    std::fs::write(dir.join("bed.csv"), text).unwrap();
    let e = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap_err();
    assert!(e.contains("bed.csv:2: not a finite number"), "{e}");
    // A grain beyond the box's width (a bed written for a wider box) is
    // refused, not wrapped onto the grains already there; `saltecs check`
    // refuses it as `scenario` does.
    let mut rows = lattice(20);
    rows[7].1 += 0.01;
    bed_csv(&dir, &rows);
    let scene = csv_scene(&dir, 20);
    let e = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap_err();
    assert!(
        e.contains("data row 8: grain 7") && e.contains("outside the domain") && e.contains("domain.width_m"),
        "{e}"
    );
    std::fs::write(dir.join("scene.ron"), saltecs::scenario::to_ron(&scene.scenario)).unwrap();
    let run_check = || {
        std::process::Command::new(env!("CARGO_BIN_EXE_saltecs"))
            .arg("check")
            .arg(dir.join("scene.ron"))
            .output()
            .unwrap()
    };
    let check = run_check();
    let stderr = String::from_utf8_lossy(&check.stderr);
    assert!(!check.status.success() && stderr.contains("data row 8: grain 7"), "check passed a bad bed: {stderr}");
    bed_csv(&dir, &lattice(20));
    let check = run_check();
    let stdout = String::from_utf8_lossy(&check.stdout);
    assert!(check.status.success() && stdout.contains("initial state") && stdout.contains("20 grains"), "{stdout}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn generated_beds_pass_the_overlap_check() {
    // The paper's generated bed (hex lattice, 1.02 d, 1% jitter) plus its 30 launched grains.
    let case1 = saltecs::scenario::resolve_path("case1");
    let scene = saltecs::scenario::load(&case1, &["grains.bed_csv=none".into()]).unwrap();
    let grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
    assert_eq!(grains.len(), 8030);
    let (n, worst) = saltecs::init::deep_overlaps(&grains, scene.scenario.domain.width_m, 0.0);
    assert_eq!(n, 0, "generated bed overlaps: {worst:?}");
    // The settled beds the committed scenes start from, with their launched
    // grains: at rest under gravity a bed 18 rows deep overlaps by about
    // m g 18 / k_s = 2e-5 d at its foot, well under the 2e-4 d allowed.
    for name in ["quick", "case1", "case2", "case3", "wind"] {
        let scene = saltecs::scenario::load(&saltecs::scenario::resolve_path(name), &[]).unwrap();
        assert!(scene.scenario.grains.bed_csv.is_some(), "{name} starts from a settled bed");
        let grains =
            saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap_or_else(|e| panic!("{name}: {e}"));
        let (n, worst) = saltecs::init::deep_overlaps(&grains, scene.scenario.domain.width_m, 2e-4);
        assert_eq!(n, 0, "{name}: {worst:?}");
    }
    // The LAMMPS peer's beds (what `saltecs bench dem` runs), carried as
    // fixtures (tests/fixtures/peer/README.md): their deepest overlap is
    // 1.2e-4 d, under the 2e-4 d this allows.
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/peer");
    for bed in ["bed_settled.csv", "bed_agitated.csv"] {
        let path = fixtures.join(bed);
        assert!(path.is_file(), "fixture {} is missing", path.display());
        let scene = saltecs::bench::peer_scene(&path, Rebuild::WhenMoved).unwrap();
        let grains =
            saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap_or_else(|e| panic!("{bed}: {e}"));
        assert_eq!(grains.len(), 8000, "{bed}");
        let (n, worst) = saltecs::init::deep_overlaps(&grains, 0.15, 2e-4);
        assert_eq!(n, 0, "{bed}: {worst:?}");
    }
}

// ------------------------------------------------------------ NaN and infinity

/// A 60-grain bed in a 1 cm box under gravity with the column gas at 1 Pa.
fn nan_scene() -> Scenario {
    let mut s = base_scenario();
    s.physics.gravity_m_s2 = 9.81;
    s.physics.gas = GasModel::Column;
    s.gas.top_shear_stress_pa = 1.0;
    s.gas.ny = 25;
    s.grains.bed_count = 60;
    s.time.substeps_per_gas_step = 10;
    s.time.duration_s = 0.01;
    s.output.sample_interval_s = 1e-4;
    s
}

fn store_index(sim: &Simulation, id: u32) -> usize {
    sim.world.resource::<GrainStore>().id.iter().position(|&i| i == id).unwrap()
}

#[test]
fn a_non_finite_value_put_into_the_store_stops_the_simulation_before_the_next_step() {
    for (quantity, value) in [("position.y", f64::INFINITY), ("spin", f64::NAN), ("velocity.y", f64::NEG_INFINITY)] {
        let l = load(nan_scene());
        let grains = saltecs::init::initial_state(&l.scenario, &l.base_dir).unwrap();
        let mut sim = Simulation::new(&l, &grains, 2).unwrap();
        sim.advance(30);
        assert!(sim.health().is_none());
        let k = store_index(&sim, 17);
        {
            let mut st = sim.world.resource_mut::<GrainStore>();
            match quantity {
                "position.y" => st.pos[k].y = value,
                "spin" => st.omega[k] = value,
                _ => st.vel[k].y = value,
            }
        }
        let e = sim.try_advance(10).unwrap_err();
        assert_eq!((e.step, e.grain_id, e.quantity), (300, 17, quantity), "{e}");
        assert!(e.value.is_nan() == value.is_nan() && (value.is_nan() || e.value == value), "{e}");
        assert_eq!(e.time_s, 300.0 * DT);
        let text = e.to_string();
        assert!(text.contains("particle step 300 (t = 0.0006 s): grain 17") && text.contains(quantity), "{text}");
        // No step was taken with it, and none is taken after.
        assert_eq!(sim.steps(), 300);
        sim.advance(5);
        assert_eq!(sim.steps(), 300);
        assert_eq!(sim.try_advance(1).unwrap_err().to_string(), e.to_string());
        assert_eq!(sim.health().map(|h| h.to_string()), Some(e.to_string()));
        // The gas never saw it.
        assert!(sim.world.resource::<GasField>().u.iter().all(|u| u.is_finite()));
    }
}

#[test]
fn a_non_finite_force_is_found_in_the_step_it_appears() {
    // A system that puts NaN into grain 4's force in particle step 123 (as a
    // broken force law would): the second half kick of that very step finds it.
    fn break_force(mut store: ResMut<GrainStore>, clock: Res<Clock>) {
        if clock.step == 122 {
            let k = store.id.iter().position(|&i| i == 4).unwrap();
            store.force[k].y = f64::NAN;
        }
    }
    let l = load(nan_scene());
    let grains = saltecs::init::initial_state(&l.scenario, &l.base_dir).unwrap();
    let mut sim = Simulation::new(&l, &grains, 1).unwrap();
    sim.substep_mut().add_systems(break_force.in_set(saltecs::systems::SubstepSet::FluidForces));
    let e = sim.try_advance(100).unwrap_err();
    assert_eq!((e.step, e.grain_id, e.quantity), (123, 4, "velocity.y"), "{e}");
    assert!(e.detail.contains(", NaN) N"), "the force is named: {e}");
    assert_eq!(sim.steps(), 123);
}

#[test]
fn a_nan_mid_run_stops_run_scene_with_step_grain_and_quantity_and_keeps_the_output() {
    // After 1000 particle steps (t = 2 ms) grain 7's horizontal velocity becomes NaN.
    fn inject(mut store: ResMut<GrainStore>, clock: Res<Clock>) {
        if clock.step == 1000 {
            let k = store.id.iter().position(|&i| i == 7).unwrap();
            store.vel[k].x = f64::NAN;
        }
    }
    let out = temp_dir("nan-run");
    let scene = load(nan_scene());
    let opts = RunOptions { out: Some(out.clone()), force: false, threads: 1, progress: false };
    let err = run_scene_with(&scene, &opts, |sim, _, _| {
        sim.substep_mut().add_systems(inject.before(saltecs::systems::SubstepSet::Drift));
        Ok(())
    })
    .unwrap_err();
    println!("{err}");
    for want in ["particle step 1001", "t = 0.002002 s", "grain 7 velocity.x = NaN", "run.json", "time.particle_step_s"]
    {
        assert!(err.contains(want), "`{want}` missing from: {err}");
    }
    // run.json is written, with the error.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(summary["error"].as_str(), Some(err.as_str()));
    assert_eq!(summary["particle_steps"], 1001);
    // Every table's parts are readable; the time series holds every sample
    // up to the last good one (0, 0.1, ..., 2.0 ms), all finite.
    let mut tables = 0;
    for table in ["events", "probes", "profiles", "timeseries"] {
        let batches = read_table_parts(&out.join(table));
        tables += 1;
        if table == "timeseries" {
            let t = f64s(&batches, "time_s");
            assert_eq!(t.len(), 21, "{t:?}");
            assert!((t[20] - 0.002).abs() < 1e-12, "{t:?}");
            assert!(f64s(&batches, "kinetic_energy_j").iter().all(|e| e.is_finite() && *e > 0.0));
        }
    }
    assert_eq!(tables, 4);
    assert_eq!(summary["tables"]["timeseries"]["rows"], 21);
    std::fs::remove_dir_all(&out).unwrap();
}
