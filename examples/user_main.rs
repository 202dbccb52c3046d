//! Your own `saltecs`: the whole command line (`scenario`, `resume`, `sweep`,
//! `report`, `check`, ...) with a probe of yours added to every run.
//!
//! ```text
//! cargo run --release --example user_main -- scenario quick --out out/lofted
//! ```
//! then, in DuckDB: `SELECT * FROM read_parquet('out/lofted/lofted/*.parquet')`.
//! In a crate of your own this file is `src/main.rs`, with `saltecs` as a dependency.

use std::sync::Arc;

use saltecs::arrow::array::{Float64Array, UInt64Array};
use saltecs::arrow::datatypes::{DataType, Field, Schema};
use saltecs::bevy_ecs::system::InMut;
use saltecs::probe::{Grains, Rows, Sampling, Table};

/// Mobile grains whose centre is more than one of their diameters above the bed surface.
fn lofted(mut rows: InMut<Rows>, g: Grains) {
    let n = g.mobile().filter(|&k| g.z_above_bed(k) > g.diameter_m(k)).count() as u64;
    rows.push(vec![Arc::new(Float64Array::from(vec![g.time_s()])), Arc::new(UInt64Array::from(vec![n]))]);
}

fn main() -> std::process::ExitCode {
    let cols = Schema::new(vec![
        Field::new("time_s", DataType::Float64, false),
        Field::new("lofted", DataType::UInt64, false),
    ]);
    saltecs::App::new().probe(Table::new("lofted", cols, Sampling::AtSamples), lofted).run()
}
