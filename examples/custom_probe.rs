//! A probe of your own: the spin of every grain near a chosen height above
//! the bed, sampled every millisecond into its own table `out/spin/`.
//!
//! ```text
//! cargo run --release --example custom_probe -- [scene] [height_m] [out]
//! ```
//! then, in DuckDB: `SELECT avg(spin_rad_s), stddev(spin_rad_s) FROM read_parquet('out/spin-example/spin/*.parquet')`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use saltecs::arrow::array::{Float64Array, RecordBatch, UInt64Array};
use saltecs::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use saltecs::arrow::error::ArrowError;
use saltecs::probe::{Probe, SampleContext};
use saltecs::run::{RunOptions, RunSummary, run_scene_with};

/// Spin of the grains whose centre is within `band_m / 2` of `height_m` above the bed.
pub struct SpinAtHeight {
    pub height_m: f64,
    pub band_m: f64,
    pub interval_s: f64,
}

impl Probe for SpinAtHeight {
    fn table(&self) -> String {
        "spin".into()
    }

    fn schema(&self) -> SchemaRef {
        Arc::new(Schema::new(vec![
            Field::new("time_s", DataType::Float64, false),
            Field::new("grain_id", DataType::UInt64, false),
            Field::new("z_above_bed_m", DataType::Float64, false),
            Field::new("spin_rad_s", DataType::Float64, false),
        ]))
    }

    fn interval_s(&self) -> Option<f64> {
        Some(self.interval_s)
    }

    fn sample(&mut self, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
        let g = ctx.grains;
        let near: Vec<usize> =
            (0..g.len()).filter(|&k| (ctx.z_above_bed(k) - self.height_m).abs() <= 0.5 * self.band_m).collect();
        if near.is_empty() {
            return Ok(None);
        }
        let cols = vec![
            Arc::new(Float64Array::from(vec![ctx.time_s; near.len()])) as _,
            Arc::new(UInt64Array::from_iter_values(near.iter().map(|&k| g.id[k] as u64))) as _,
            Arc::new(Float64Array::from_iter_values(near.iter().map(|&k| ctx.z_above_bed(k)))) as _,
            Arc::new(Float64Array::from_iter_values(near.iter().map(|&k| g.omega[k]))) as _,
        ];
        Ok(Some(RecordBatch::try_new(self.schema(), cols)?))
    }
}

/// Runs `scene` (a file or a bare name under `scenarios/`) with the spin probe at `height_m`.
pub fn run(scene: &str, sets: &[String], height_m: f64, out: &Path) -> Result<RunSummary, String> {
    let scene = saltecs::scenario::load(&saltecs::scenario::resolve_path(scene), sets).map_err(|e| e.to_string())?;
    let interval_s = scene.scenario.output.sample_interval_s;
    let opts = RunOptions { out: Some(out.to_path_buf()), force: true, threads: 1, progress: false };
    run_scene_with(&scene, &opts, |sim, out, meta| {
        sim.add_probe(SpinAtHeight { height_m, band_m: 1e-3, interval_s }, out, meta)
    })
}

#[allow(dead_code)] // the test includes this file as a module and calls `run`
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let scene = args.get(1).map_or("quick", |s| s.as_str());
    let height: f64 = args.get(2).and_then(|h| h.parse().ok()).unwrap_or(0.004);
    let out = PathBuf::from(args.get(3).map_or("out/spin-example", |s| s.as_str()));
    let sets = ["physics.gas=Column".to_string(), "time.duration_s=0.1".to_string()];
    match run(scene, &sets, height, &out) {
        Ok(s) => println!("{} particle steps; spin table in {}/spin", s.particle_steps, out.display()),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
