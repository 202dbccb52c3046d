//! A probe of your own: the spin of every mobile grain near a chosen height
//! above the bed, at each of the scene's samples, into its own table `out/spin/`.
//!
//! ```text
//! cargo run --release --example custom_probe -- [scene] [height_m] [out]
//! ```
//! then, in DuckDB: `SELECT avg(spin_rad_s), stddev(spin_rad_s) FROM read_parquet('out/spin-example/spin/*.parquet')`.
//! (`examples/user_main.rs` gives a probe the whole command line instead.)

use std::path::{Path, PathBuf};
use std::sync::Arc;

use saltecs::arrow::array::{Float64Array, UInt64Array};
use saltecs::arrow::datatypes::{DataType, Field, Schema};
use saltecs::bevy_ecs::system::InMut;
use saltecs::probe::{Grains, Rows, Sampling, Table};
use saltecs::run::{RunOptions, RunSummary, run_scene_with};

/// The probe at `height_m`: every mobile grain whose centre is within
/// `band_m / 2` of that height above the bed, with its spin.
pub fn spin_at(height_m: f64, band_m: f64) -> impl FnMut(InMut<Rows>, Grains) {
    move |mut rows: InMut<Rows>, g: Grains| {
        let near: Vec<usize> = g.mobile().filter(|&k| (g.z_above_bed(k) - height_m).abs() <= 0.5 * band_m).collect();
        rows.push(vec![
            Arc::new(Float64Array::from(vec![g.time_s(); near.len()])),
            Arc::new(UInt64Array::from_iter_values(near.iter().map(|&k| g.id(k) as u64))),
            Arc::new(Float64Array::from_iter_values(near.iter().map(|&k| g.z_above_bed(k)))),
            Arc::new(Float64Array::from_iter_values(near.iter().map(|&k| g.spin(k)))),
        ]);
    }
}

/// Its table: name, columns (units in the names) and when it runs.
pub fn spin_table(name: &str) -> Table {
    let cols = Schema::new(vec![
        Field::new("time_s", DataType::Float64, false),
        Field::new("grain_id", DataType::UInt64, false),
        Field::new("z_above_bed_m", DataType::Float64, false),
        Field::new("spin_rad_s", DataType::Float64, false),
    ]);
    Table::new(name, cols, Sampling::AtSamples)
}

/// Runs `scene` (a file or a bare name under `scenarios/`) with one spin
/// probe per `(table, height_m)`: several instances of one probe, each with its own table.
pub fn run(scene: &str, sets: &[String], probes: &[(&str, f64)], out: &Path) -> Result<RunSummary, String> {
    let scene = saltecs::scenario::load(&saltecs::scenario::resolve_path(scene), sets).map_err(|e| e.to_string())?;
    let opts = RunOptions { out: Some(out.to_path_buf()), force: true, threads: 1, progress: false };
    run_scene_with(&scene, &opts, |sim, out, meta| {
        probes.iter().try_for_each(|&(name, z)| sim.add_table(spin_table(name), spin_at(z, 1e-3), out, meta))
    })
}

#[allow(dead_code)] // the test includes this file as a module and calls `run`
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scene = args.get(1).map_or("quick", |s| s.as_str());
    let height: f64 = args.get(2).and_then(|h| h.parse().ok()).unwrap_or(0.004);
    let out = PathBuf::from(args.get(3).map_or("out/spin-example", |s| s.as_str()));
    let sets = ["physics.gas=Column".to_string(), "time.duration_s=0.1".to_string()];
    match run(scene, &sets, &[("spin", height)], &out) {
        Ok(s) => println!("{} particle steps; spin table in {}/spin", s.particle_steps, out.display()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
