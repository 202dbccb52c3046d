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

/// `mpirun` on `np` ranks (as root and oversubscribed, as CI runs it), to be
/// given the program and its arguments.
fn mpirun_cmd(np: usize) -> Command {
    let mut cmd = Command::new("mpirun");
    cmd.args(["--allow-run-as-root", "--oversubscribe", "-np", &np.to_string()]);
    cmd
}

/// Runs the inner test `inner` of this file on `np` ranks, writing to `file`
/// (`$SALTECS_MPI_OUT`), with `env` besides; fails when any rank failed.
fn run_inner(np: usize, inner: &str, file: &Path, env: &[(&str, &str)]) {
    let out = mpirun_cmd(np)
        .envs(env.iter().copied())
        .arg(std::env::current_exe().unwrap())
        .args([inner, "--exact", "--ignored", "--nocapture", "--test-threads=1"])
        .env(OUT, file)
        .output()
        .expect("mpirun runs (Open MPI: apt-get install openmpi-bin libopenmpi-dev)");
    assert!(
        out.status.success(),
        "{inner} on {np} ranks failed:\n{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs the inner test `inner` on `np` ranks; returns rank 0's table.
fn mpirun(np: usize, inner: &str, dir: &Path, env: &[(&str, &str)]) -> Vec<GrainState> {
    let file = dir.join(format!("{inner}_{np}.txt"));
    run_inner(np, inner, &file, env);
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

/// Where an inner part writes; it runs only under mpirun, started by its
/// outer test (run alone it would check nothing, so it fails).
fn inner_output() -> String {
    std::env::var(OUT).unwrap_or_else(|_| panic!("an inner part of an MPI test: its outer test runs it under mpirun"))
}

/// The inner runs: the decomposed run of `grains` under `scene`, `gas_steps`
/// gas steps; rank 0 writes the gathered state to `$SALTECS_MPI_OUT`.
/// `check_every` > 0: every that many gas steps, the ranks' grains must add
/// up to the bed.
fn inner_run(scene: &saltecs::scenario::LoadedScenario, grains: &[GrainState], gas_steps: u64, check_every: u64) {
    let path = inner_output();
    let _universe = saltecs::mpi::init().unwrap();
    let mut sim = saltecs::mpi::decomposed(scene, grains, 1).unwrap();
    let n = grains.len() as u64;
    let mut done = 0;
    while done < gas_steps {
        let k = if check_every > 0 { check_every.min(gas_steps - done) } else { gas_steps - done };
        sim.advance(k);
        done += k;
        assert!(sim.health().is_none(), "{:?}", sim.health());
        assert_eq!(saltecs::ranks::total_grains(&sim) as u64, n, "grains on all ranks after {done} gas steps");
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

/// The quick scene in saltation with the column gas (its 14.7 Pa), from its
/// settled bed: `$SALTECS_MPI_SEED` its seed (where the 30 dropped grains start).
fn coupled_scene(seed: u64) -> (saltecs::scenario::LoadedScenario, Vec<GrainState>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/quick.ron");
    let sets: Vec<String> = ["physics.gas=Column".to_string(), format!("grains.seed={seed}")].into_iter().collect();
    let scene = saltecs::scenario::load(&path, &sets).unwrap();
    let grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
    (scene, grains)
}

/// Gas steps of the coupled runs (0.15 s) and the sampling: the horizontal
/// velocity of every grain more than 2 mm above the bed, every 1 ms from 50 ms on.
const COUPLED_GAS_STEPS: u64 = 7500;
const COUPLED_FROM: u64 = 2500;
const COUPLED_EVERY: u64 = 50;

#[test]
#[ignore = "run by a_coupled_run_gives_the_same_distributions_on_one_and_two_ranks under mpirun"]
fn inner_coupled() {
    let path = inner_output();
    let seed: u64 = std::env::var("SALTECS_MPI_SEED").unwrap().parse().unwrap();
    let (scene, grains) = coupled_scene(seed);
    let _universe = saltecs::mpi::init().unwrap();
    let mut sim = saltecs::mpi::decomposed(&scene, &grains, 1).unwrap();
    let mut u = Vec::new();
    sim.advance(COUPLED_FROM);
    for _ in 0..(COUPLED_GAS_STEPS - COUPLED_FROM) / COUPLED_EVERY {
        sim.advance(COUPLED_EVERY);
        assert!(sim.health().is_none(), "{:?}", sim.health());
        let bed = sim.world.resource::<saltecs::components::BedSurface>().y_m;
        if let Some(all) = saltecs::mpi::gather_snapshot(&mut sim) {
            u.extend(all.iter().filter(|g| g.pos.y > bed + 0.002).map(|g| g.vel.x));
        }
    }
    if saltecs::mpi::rank_and_size().0 == 0 {
        let text: Vec<String> = u.iter().map(|x| format!("{:016x}", x.to_bits())).collect();
        std::fs::write(&path, text.join("\n")).unwrap();
    }
}

fn coupled_u(np: usize, seed: u64, dir: &Path) -> Vec<f64> {
    let file = dir.join(format!("coupled_{np}_{seed}.txt"));
    run_inner(np, "inner_coupled", &file, &[("SALTECS_MPI_SEED", &seed.to_string())]);
    let text = std::fs::read_to_string(&file).unwrap();
    text.lines().map(|l| f64::from_bits(u64::from_str_radix(l, 16).unwrap())).collect()
}

#[test]
fn a_coupled_run_gives_the_same_distributions_on_one_and_two_ranks() {
    // Split over ranks, the gas's cell sums add in another order, so the
    // runs part at round-off and then as two seeds do: the two-rank run
    // must be as close to the one-rank run as another seed is.
    // The seed noise floor: the largest KS D between one-rank runs of three
    // seeds (the samples are of the same grains again and again, so D of
    // independent runs is well above the classical critical value).
    let dir = out_dir("coupled");
    let one = coupled_u(1, 7, &dir);
    let two = coupled_u(2, 7, &dir);
    let seeds = [coupled_u(1, 8, &dir), coupled_u(1, 9, &dir)];
    for u in [&one, &two, &seeds[0], &seeds[1]] {
        assert!(u.len() > 5000, "{} samples", u.len());
    }
    let ks = |a: &[f64], b: &[f64]| saltecs::report::compare::ks_two_sample(a, b).unwrap().0;
    let d_ranks = ks(&one, &two);
    let floor = [ks(&one, &seeds[0]), ks(&one, &seeds[1]), ks(&seeds[0], &seeds[1])];
    let top = floor.iter().copied().fold(0.0, f64::max);
    eprintln!("u above 2 mm: KS D one against two ranks {d_ranks:.3}; between seeds {floor:.3?}");
    // A quarter above the floor's largest: three pairs of seeds give a noisy floor.
    assert!(d_ranks <= 1.25 * top, "KS D {d_ranks:.3} between 1 and 2 ranks, seed floor {floor:.3?}");
}

/// `saltecs ARGS` under mpirun on `np` ranks.
fn saltecs_mpirun(np: usize, args: &[&str]) {
    let mut cmd = mpirun_cmd(np);
    cmd.arg(env!("CARGO_BIN_EXE_saltecs")).args(args);
    run(&mut cmd, &format!("saltecs {} on {np} ranks", args.join(" ")));
}

/// `saltecs scenario quick` without gas (its 30 grains fall onto the bed
/// and splash it), quietly, for `duration` [s] into `out`, with `extra` arguments.
fn quick_without_gas(duration: &str, out: &Path, extra: &[&str]) -> Vec<String> {
    let out = out.display().to_string();
    ["scenario", "quick", "--set", "physics.gas=None", "--quiet", "--duration", duration, "--out", &out]
        .iter()
        .chain(extra)
        .map(|s| s.to_string())
        .collect()
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// The Parquet parts of a table folder, by name.
fn parts(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".parquet"))
        .collect();
    v.sort();
    v
}

/// Every row of a table (all its parts), each column as text (floats as bits),
/// leaving out `skip` (columns that hold the bed surface, which the ranks sum in another order).
fn table_rows(dir: &Path, skip: &[&str]) -> std::collections::BTreeSet<Vec<String>> {
    use saltecs::arrow::array::{Array, AsArray};
    use saltecs::arrow::datatypes::{DataType, Float64Type, UInt64Type};
    let mut out = std::collections::BTreeSet::new();
    for p in parts(dir) {
        let f = std::fs::File::open(dir.join(&p)).unwrap();
        let reader =
            parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap();
        for b in reader {
            let b = b.unwrap();
            let schema = b.schema();
            for i in 0..b.num_rows() {
                let mut row = Vec::new();
                for (c, field) in schema.fields().iter().enumerate() {
                    if skip.contains(&field.name().as_str()) {
                        continue;
                    }
                    let col = b.column(c);
                    row.push(match field.data_type() {
                        DataType::Float64 if col.is_null(i) => "null".into(),
                        DataType::Float64 => format!("{:x}", col.as_primitive::<Float64Type>().value(i).to_bits()),
                        DataType::UInt64 => col.as_primitive::<UInt64Type>().value(i).to_string(),
                        _ => saltecs::arrow::util::display::array_value_to_string(col, i).unwrap(),
                    });
                }
                out.insert(row);
            }
        }
    }
    out
}

#[test]
fn a_scene_under_mpirun_writes_one_dataset_and_resumes_bit_for_bit() {
    // The quick scene without gas: its 30 grains fall onto the bed and
    // splash it, so events and probes have rows. Split over ranks its grains
    // move exactly as on one (module docs of saltecs::mpi), so each rank's
    // rows together are the one-rank run's rows.
    let dir = out_dir("scene");
    let (one, two, resumed) = (dir.join("one"), dir.join("two"), dir.join("resumed"));
    for (np, out, d) in [(1, &one, "0.04"), (2, &two, "0.04"), (2, &resumed, "0.02")] {
        saltecs_mpirun(np, &strs(&quick_without_gas(d, out, &[])));
    }
    let r = resumed.display().to_string();
    saltecs_mpirun(2, &["resume", &r, "--duration", "0.04", "--quiet"]);

    // Per-grain tables: one set of parts per rank; whole-bed tables: rank 0's.
    for t in ["events", "probes"] {
        let p = parts(&two.join(t));
        assert!(
            p.iter().any(|n| n.starts_with("part-r000-")) && p.iter().any(|n| n.starts_with("part-r001-")),
            "{t}: {p:?}"
        );
    }
    for t in ["timeseries", "profiles"] {
        let p = parts(&two.join(t));
        assert!(!p.is_empty() && p.iter().all(|n| n.starts_with("part-r000-")), "{t}: {p:?}");
    }
    assert!(two.join("rank-000/checkpoints").is_dir() && two.join("rank-001/checkpoints").is_dir());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(two.join("run.json")).unwrap()).unwrap();
    assert_eq!(summary["grains"], 2030, "run.json counts every rank's grains");

    let skip = ["z_above_bed_m", "z_m"];
    for t in ["events", "probes"] {
        let (a, b, c) =
            (table_rows(&one.join(t), &skip), table_rows(&two.join(t), &skip), table_rows(&resumed.join(t), &skip));
        assert!(a.len() > 20, "{t}: {} rows", a.len());
        assert_eq!(a, b, "{t}: one rank and two");
        assert_eq!(b, c, "{t}: two ranks straight and resumed");
    }
    // The time series' counts (its sums are added in another order on two ranks).
    let col = |out: &Path| {
        table_rows(
            &out.join("timeseries"),
            &["kinetic_energy_j", "bed_surface_m", "flux_kg_m_s", "particle_steps_per_s", "max_overlap_frac_dp"],
        )
    };
    assert_eq!(col(&one), col(&two));

    // DuckDB and pandas read each table folder as one dataset.
    let python = venv_python(&Path::new(env!("CARGO_TARGET_TMPDIR")).join("python-venv"));
    let events = two.join("events").display().to_string();
    let want = table_rows(&two.join("events"), &[]).len();
    let code = format!(
        "import duckdb, pandas as pd\n\
         n = duckdb.sql(\"select count(*) from read_parquet('{events}/*.parquet')\").fetchall()[0][0]\n\
         m = len(pd.read_parquet('{events}'))\n\
         assert n == m == {want}, (n, m)\n\
         print(n)"
    );
    run(Command::new(python).args(["-c", &code]), "DuckDB and pandas on the split run's events");
}

#[test]
fn a_whole_run_branches_onto_any_number_of_ranks() {
    // A checkpoint of a run without MPI, branched onto one and onto three
    // ranks: each rank takes its slab's grains with their contacts' history,
    // and the two branches are the same run.
    let dir = out_dir("branch");
    let (whole, b1, b3) = (dir.join("whole"), dir.join("b1"), dir.join("b3"));
    run(Command::new(env!("CARGO_BIN_EXE_saltecs")).args(quick_without_gas("0.025", &whole, &[])), "the whole run");
    let w = whole.display().to_string();
    for (np, out) in [(1, &b1), (3, &b3)] {
        saltecs_mpirun(np, &strs(&quick_without_gas("0.015", out, &["--from", &w])));
    }
    let skip = ["z_above_bed_m", "z_m"];
    let (a, b) = (table_rows(&b1.join("events"), &skip), table_rows(&b3.join("events"), &skip));
    assert!(a.len() > 100, "{} rows", a.len());
    assert_eq!(a, b, "the branch on one rank and on three");
    // Resuming a split run without mpirun is refused, and says how.
    let o = Command::new(env!("CARGO_BIN_EXE_saltecs")).args(["resume", &b3.display().to_string()]).output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("mpirun"), "{err}");
}

#[test]
fn under_mpirun_nothing_is_overwritten_and_other_commands_refuse() {
    let dir = out_dir("refusals");
    let out = dir.join("run");
    let args = quick_without_gas("0.002", &out, &[]);
    let args = strs(&args);
    saltecs_mpirun(2, &args);
    let before = std::fs::read(out.join("run.json")).unwrap();
    let mpirun = |args: &[&str]| mpirun_cmd(2).arg(env!("CARGO_BIN_EXE_saltecs")).args(args).output().unwrap();
    // The same folder again without --force: every rank stops, nothing is touched.
    let again = mpirun(&args);
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(!again.status.success() && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(out.join("run.json")).unwrap(), before);
    // A command that is not split over ranks says which are.
    let check = mpirun(&["check", "quick"]);
    let err = String::from_utf8_lossy(&check.stderr);
    assert!(!check.status.success() && err.contains("only `saltecs scenario`, `resume` and `bench`"), "{err}");
}
