//! Beds split over MPI ranks (`--features mpi`; needs Open MPI's `mpirun`).
//!
//! Each test here starts this test binary under `mpirun` on 1, 2 and 3
//! ranks (3 oversubscribed on a 2-core machine), running one of the
//! `inner_*` functions below, which are ignored in a plain run. Rank 0
//! writes the gathered state, every number as its bits, and the outer test
//! compares the runs with each other and with the same scene run without MPI.
#![cfg(feature = "mpi")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::*;
use saltecs::components::scenario::GasModel;
use saltecs::components::{DVec2, GrainState};
use saltecs::sim::Simulation;

/// Where the inner runs write (set by the outer test).
const OUT: &str = "SALTECS_MPI_OUT";

fn out_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("mpi").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs the inner test `inner` on `np` ranks; returns rank 0's table.
fn mpirun(np: usize, inner: &str, dir: &Path, env: &[(&str, &str)]) -> Vec<GrainState> {
    let file = dir.join(format!("{inner}_{np}.txt"));
    let exe = std::env::current_exe().unwrap();
    let out = Command::new("mpirun")
        .envs(env.iter().copied())
        .args(["--allow-run-as-root", "--oversubscribe", "-np", &np.to_string()])
        .arg(&exe)
        .args([inner, "--exact", "--ignored", "--nocapture", "--test-threads=1"])
        .env(OUT, &file)
        .output()
        .expect("mpirun runs (Open MPI: apt-get install openmpi-bin libopenmpi-dev)");
    assert!(
        out.status.success(),
        "{inner} on {np} ranks failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    read_states(&file)
}

/// Every number as its bits, so that equality is bit-for-bit.
fn write_states(path: &Path, grains: &[GrainState]) {
    let mut s = String::new();
    for g in grains {
        let bits = [g.pos.x, g.pos.y, g.vel.x, g.vel.y, g.omega].map(|v| format!("{:016x}", v.to_bits()));
        s.push_str(&format!("{} {} {}\n", g.id, bits.join(" "), g.fixed as u8));
    }
    std::fs::write(path, s).unwrap();
}

fn read_states(path: &Path) -> Vec<GrainState> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| {
            let w: Vec<&str> = l.split(' ').collect();
            let f = |k: usize| f64::from_bits(u64::from_str_radix(w[k], 16).unwrap());
            GrainState {
                id: w[0].parse().unwrap(),
                pos: DVec2::new(f(1), f(2)),
                vel: DVec2::new(f(3), f(4)),
                omega: f(5),
                diameter_m: D,
                fixed: w[6] == "1",
            }
        })
        .collect()
}

/// The inner runs: the decomposed run of `grains` under `scene`, `gas_steps`
/// gas steps; rank 0 writes the gathered state to `$SALTECS_MPI_OUT`.
/// `check_every` > 0: every that many gas steps, the ranks' grains must add
/// up to the bed.
fn inner_run(scene: &saltecs::scenario::LoadedScenario, grains: &[GrainState], gas_steps: u64, check_every: u64) {
    let Ok(path) = std::env::var(OUT) else {
        return; // a plain run of an ignored test: nothing to do outside mpirun
    };
    let _universe = saltecs::mpi::init().unwrap();
    let mut sim = saltecs::mpi::decomposed(scene, grains, 1).unwrap();
    let n = grains.len() as u64;
    let mut done = 0;
    while done < gas_steps {
        let k = if check_every > 0 { check_every.min(gas_steps - done) } else { gas_steps - done };
        sim.advance(k);
        done += k;
        assert!(sim.health().is_none(), "{:?}", sim.health());
        assert_eq!(saltecs::mpi::total_grains(&sim), n, "grains on all ranks after {done} gas steps");
    }
    let st = saltecs::mpi::stats(&sim);
    eprintln!("rank stats: {st:?}");
    if let Some(all) = saltecs::mpi::gather_snapshot(&mut sim) {
        write_states(Path::new(&path), &all);
    }
}

/// Three pairs that collide obliquely: across the two-rank boundary
/// (x = W/2), the three-rank boundary (x = W/3) and the periodic seam, each
/// closing at 1.2 m/s so that the grains cross the boundary while in contact.
fn pairs_scene() -> (saltecs::scenario::LoadedScenario, Vec<GrainState>) {
    let s = base_scenario();
    let w = s.domain.width_m;
    let mut grains = Vec::new();
    for (k, (xb, y)) in [(0.5 * w, 0.002), (w / 3.0, 0.005), (0.0, 0.008)].into_iter().enumerate() {
        let k = 2 * k as u32;
        let a = (xb - 0.0004).rem_euclid(w);
        grains.push(grain(k, a, y, 1.0, 0.0));
        grains.push(grain(k + 1, xb + 0.0001, y + 0.6 * R, -0.2, 0.0));
    }
    (load(s), grains)
}

const PAIR_GAS_STEPS: u64 = 1500;

#[test]
#[ignore = "run by pair_collisions_across_ranks_and_the_seam_match_one_process under mpirun"]
fn inner_pairs() {
    let (scene, grains) = pairs_scene();
    inner_run(&scene, &grains, PAIR_GAS_STEPS, 100);
}

#[test]
fn pair_collisions_across_ranks_and_the_seam_match_one_process() {
    let (scene, grains) = pairs_scene();
    let mut sim = Simulation::new(&scene, &grains, 1).unwrap();
    sim.advance(PAIR_GAS_STEPS);
    let want = sim.snapshot();
    // They touched, crossed the boundaries and spun.
    assert!(want.iter().all(|g| g.omega != 0.0), "{want:?}");
    let dir = out_dir("pairs");
    for np in [1, 2, 3] {
        let got = mpirun(np, "inner_pairs", &dir, &[]);
        assert_eq!(got.len(), want.len(), "{np} ranks");
        for (g, w) in got.iter().zip(&want) {
            assert_eq!((g.id, g.pos, g.vel, g.omega), (w.id, w.pos, w.vel, w.omega), "grain {} on {np} ranks", g.id);
        }
    }
}

/// The quick scene's settled 2000-grain bed without gas. `splash`: gravity
/// off, the bed sliding at 0.3 m/s as a block, with its 30 grains thrown at
/// it at (0.5, -1) m/s from 1.2 cm, so that grains move between ranks in
/// contact with their neighbours, with their contacts' history. Else the bed
/// under gravity, nudged along the wall at 0.05 m/s, and no grains thrown.
fn bed_scene(splash: bool) -> (saltecs::scenario::LoadedScenario, Vec<GrainState>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/quick.ron");
    let mut sets = vec!["physics.gas=None".to_string(), "grains.launch_height_m=0.012".to_string()];
    if splash {
        sets.push("physics.gravity_m_s2=0".into());
    } else {
        sets.push("grains.launched_count=0".into());
    }
    let scene = saltecs::scenario::load(&path, &sets).unwrap();
    assert_eq!(scene.scenario.physics.gas, GasModel::None);
    let mut grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
    for g in grains.iter_mut().filter(|g| g.pos.y < 0.01) {
        g.vel.x = if splash { 0.3 } else { 0.05 };
    }
    (scene, grains)
}

/// Gas steps of the inner bed run: `$SALTECS_MPI_STEPS`, or 1000 (10 000 particle steps, 20 ms).
fn bed_gas_steps() -> u64 {
    std::env::var("SALTECS_MPI_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(1000)
}

#[test]
#[ignore = "run by a_bed_gives_the_same_trajectories_on_one_two_and_three_ranks under mpirun"]
fn inner_bed() {
    let splash = std::env::var("SALTECS_MPI_STILL").is_err();
    let (scene, grains) = bed_scene(splash);
    inner_run(&scene, &grains, bed_gas_steps(), 100);
}

#[test]
fn a_bed_gives_the_same_trajectories_on_one_two_and_three_ranks() {
    let (scene, grains) = bed_scene(true);
    let dir = out_dir("bed");
    let one = mpirun(1, "inner_bed", &dir, &[]);
    assert_eq!(one.len(), grains.len());
    // Grains that changed slab on two or on three ranks (the bed is below 1 cm).
    let w = scene.scenario.domain.width_m;
    let slab = |x: f64, n: f64| (x / w * n) as usize;
    let crossed = one
        .iter()
        .zip(&grains)
        .filter(|(a, b)| [2.0, 3.0].iter().any(|&n| slab(a.pos.x, n) != slab(b.pos.x, n)))
        .count();
    assert!(crossed > 200, "only {crossed} grains changed rank");
    for np in [2, 3] {
        let got = mpirun(np, "inner_bed", &dir, &[]);
        assert_eq!(got.len(), one.len(), "{np} ranks");
        for (g, w) in got.iter().zip(&one) {
            assert_eq!((g.id, g.pos, g.vel, g.omega), (w.id, w.pos, w.vel, w.omega), "grain {} on {np} ranks", g.id);
        }
    }
}

#[test]
fn a_bed_without_mpi_differs_at_round_off() {
    // Without MPI the grains of a cell are in another order once grains
    // change cells, so force sums differ in their last bits, and a bed's
    // contacts grow the difference as they grow any (measured on this bed:
    // 3e-16 m after 500 particle steps, 8e-9 m after 1000, 6e-5 m after
    // 10 000, when the grains have crept 1 mm).
    let (scene, grains) = bed_scene(false);
    // 500 particle steps: about 80 contact times.
    let gas_steps: u64 = 50;
    let dir = out_dir("bed_plain");
    let split =
        mpirun(2, "inner_bed", &dir, &[("SALTECS_MPI_STEPS", &gas_steps.to_string()), ("SALTECS_MPI_STILL", "1")]);
    let mut sim = Simulation::new(&scene, &grains, 1).unwrap();
    sim.advance(gas_steps);
    let plain = sim.snapshot();
    let w = scene.scenario.domain.width_m;
    let (mut worst, mut same) = (0.0f64, 0);
    for (a, b) in split.iter().zip(&plain) {
        assert_eq!(a.id, b.id);
        let mut d = a.pos - b.pos;
        d.x -= w * (d.x / w).round();
        worst = worst.max(d.length());
        same += (a.pos == b.pos) as usize;
    }
    let moved = split.iter().zip(&grains).filter(|(a, b)| (a.pos - b.pos).length() > 0.1 * R).count();
    eprintln!(
        "after {gas_steps} gas steps: largest distance {worst:.3e} m, {same} of {} grains bit-identical, {moved} moved",
        split.len()
    );
    assert!(same < split.len(), "the order of a cell's grains changes some sums");
    assert!(worst < 1e-12, "decomposed and plain runs {worst:.3e} m apart after {gas_steps} gas steps");
}

/// 300 grains flying about a 1 cm box without gravity at 0.3-1 m/s, in all
/// directions: over 100 000 particle steps each crosses the box many times.
fn gas_of_grains() -> (saltecs::scenario::LoadedScenario, Vec<GrainState>) {
    let mut s = base_scenario();
    s.time.substeps_per_gas_step = 10;
    let mut x = 0x2545f4914f6cdd1du64;
    let mut uniform = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut grains = Vec::new();
    for k in 0..300u32 {
        // On a lattice of 20 x 15 sites 0.5 mm apart (no overlaps), random velocities.
        let (cx, cy) = ((k % 20) as f64, (k / 20) as f64);
        let (speed, angle) = (0.3 + 0.7 * uniform(), std::f64::consts::TAU * uniform());
        grains.push(grain(k, 0.00025 + 0.0005 * cx, 0.0005 + 0.0005 * cy, speed * angle.cos(), speed * angle.sin()));
    }
    (load(s), grains)
}

#[test]
#[ignore = "run by no_grain_is_lost_or_doubled_over_1e5_steps_of_migration under mpirun"]
fn inner_migration() {
    let (scene, grains) = gas_of_grains();
    inner_run(&scene, &grains, 10_000, 250);
}

#[test]
fn no_grain_is_lost_or_doubled_over_1e5_steps_of_migration() {
    let (_, grains) = gas_of_grains();
    let dir = out_dir("migration");
    let mut runs = Vec::new();
    for np in [2, 3] {
        // The inner run checks the grains of all ranks add up every 2500 particle steps.
        let got = mpirun(np, "inner_migration", &dir, &[]);
        let ids: Vec<u32> = got.iter().map(|g| g.id).collect();
        assert_eq!(ids, (0..grains.len() as u32).collect::<Vec<_>>(), "every grain once, on {np} ranks");
        let travelled = got.iter().zip(&grains).filter(|(a, b)| a.pos != b.pos).count();
        assert_eq!(travelled, grains.len());
        runs.push(got);
    }
    for (a, b) in runs[0].iter().zip(&runs[1]) {
        assert_eq!((a.pos, a.vel, a.omega), (b.pos, b.vel, b.omega), "grain {} on 2 and 3 ranks", a.id);
    }
}
