//! Output: the run folder, Parquet tables written as parts, and the time series.
//!
//! A table is a folder of `part-00000.parquet`, `part-00001.parquet`, ...; each
//! part is written under a temporary name and renamed once complete, so a run
//! killed at any moment leaves every finished part readable and no broken file
//! under a final name.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, RecordBatch, UInt64Array};
use arrow::datatypes::{DataType, Field, Schema, SchemaRef};
use bevy_ecs::prelude::*;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use saltecs_components::*;

/// Creates the run folder. An existing, non-empty folder is refused unless
/// `force` is set (then it is emptied first): nothing is overwritten silently.
pub fn create_run_dir(dir: &Path, force: bool) -> Result<(), String> {
    if dir.exists() {
        let non_empty = fs::read_dir(dir).map(|mut d| d.next().is_some()).unwrap_or(true);
        if non_empty {
            if !force {
                return Err(format!(
                    "output folder `{}` already exists; pass --force to replace it, or --out DIR for another",
                    dir.display()
                ));
            }
            fs::remove_dir_all(dir).map_err(|e| format!("cannot clear `{}`: {e}", dir.display()))?;
        }
    }
    fs::create_dir_all(dir).map_err(|e| format!("cannot create `{}`: {e}", dir.display()))
}

/// Metadata stored in every Parquet file of a run.
#[derive(Clone, Debug)]
pub struct RunMetadata {
    pub scenario_ron: String,
    pub seed: u64,
}

/// Writes record batches of one schema as numbered Parquet parts in a folder.
pub struct TableWriter {
    dir: PathBuf,
    schema: SchemaRef,
    props: WriterProperties,
    next_part: u32,
    rows: u64,
}

impl TableWriter {
    pub fn new(dir: PathBuf, schema: SchemaRef, meta: &RunMetadata) -> Result<TableWriter, String> {
        fs::create_dir_all(&dir).map_err(|e| format!("cannot create `{}`: {e}", dir.display()))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).expect("zstd level 3 exists")))
            .set_max_row_group_row_count(Some(128 * 1024))
            .set_key_value_metadata(Some(vec![
                KeyValue::new("saltecs.version".into(), env!("CARGO_PKG_VERSION").to_string()),
                KeyValue::new("saltecs.seed".into(), meta.seed.to_string()),
                KeyValue::new("saltecs.scenario".into(), meta.scenario_ron.clone()),
            ]))
            .build();
        Ok(TableWriter { dir, schema, props, next_part: 0, rows: 0 })
    }

    pub fn schema(&self) -> SchemaRef {
        self.schema.clone()
    }

    /// Writes one complete part (temporary name, then rename).
    pub fn write_part(&mut self, batch: &RecordBatch) -> Result<(), String> {
        if batch.num_rows() == 0 {
            return Ok(());
        }
        let name = format!("part-{:05}.parquet", self.next_part);
        let tmp = self.dir.join(format!(".{name}.tmp"));
        let fin = self.dir.join(&name);
        let err = |e: &dyn std::fmt::Display| format!("writing `{}`: {e}", fin.display());
        let file = fs::File::create(&tmp).map_err(|e| err(&e))?;
        let mut w = ArrowWriter::try_new(file, self.schema.clone(), Some(self.props.clone())).map_err(|e| err(&e))?;
        w.write(batch).map_err(|e| err(&e))?;
        let file = w.into_inner().map_err(|e| err(&e))?;
        file.sync_all().map_err(|e| err(&e))?;
        fs::rename(&tmp, &fin).map_err(|e| err(&e))?;
        self.next_part += 1;
        self.rows += batch.num_rows() as u64;
        Ok(())
    }

    /// Rows written so far.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Parts written so far.
    pub fn parts(&self) -> u32 {
        self.next_part
    }
}

/// One row of the time series.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TimeSeriesRow {
    pub time_s: f64,
    pub step: u64,
    pub kinetic_energy_j: f64,
    pub max_overlap_frac_dp: f64,
    pub contacts: u64,
    pub airborne: u64,
}

/// The time-series table: rows are buffered and written as a part every
/// `rows_per_part` rows and at the end.
#[derive(Resource)]
pub struct TimeSeries {
    pub writer: TableWriter,
    pub buffer: Vec<TimeSeriesRow>,
    pub rows_per_part: usize,
    /// Reference diameter for the overlap fraction [m].
    pub diameter_m: f64,
    /// First write error, reported at the end of the run.
    pub error: Option<String>,
}

impl TimeSeries {
    pub fn schema() -> SchemaRef {
        Arc::new(Schema::new(vec![
            Field::new("time_s", DataType::Float64, false),
            Field::new("step", DataType::UInt64, false),
            Field::new("kinetic_energy_j", DataType::Float64, false),
            Field::new("max_overlap_frac_dp", DataType::Float64, false),
            Field::new("contacts", DataType::UInt64, false),
            Field::new("airborne", DataType::UInt64, false),
        ]))
    }

    pub fn new(out: &Path, meta: &RunMetadata, diameter_m: f64) -> Result<TimeSeries, String> {
        Ok(TimeSeries {
            writer: TableWriter::new(out.join("timeseries"), Self::schema(), meta)?,
            buffer: Vec::new(),
            rows_per_part: 4096,
            diameter_m,
            error: None,
        })
    }

    /// Writes the buffered rows as one part.
    pub fn flush(&mut self) -> Result<(), String> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let b = &self.buffer;
        let cols: Vec<ArrayRef> = vec![
            Arc::new(Float64Array::from_iter_values(b.iter().map(|r| r.time_s))),
            Arc::new(UInt64Array::from_iter_values(b.iter().map(|r| r.step))),
            Arc::new(Float64Array::from_iter_values(b.iter().map(|r| r.kinetic_energy_j))),
            Arc::new(Float64Array::from_iter_values(b.iter().map(|r| r.max_overlap_frac_dp))),
            Arc::new(UInt64Array::from_iter_values(b.iter().map(|r| r.contacts))),
            Arc::new(UInt64Array::from_iter_values(b.iter().map(|r| r.airborne))),
        ];
        let batch = RecordBatch::try_new(self.writer.schema(), cols).map_err(|e| e.to_string())?;
        self.writer.write_part(&batch)?;
        self.buffer.clear();
        Ok(())
    }
}

/// System (probe set): one time-series row from the store and the step counters.
/// A grain is airborne when it touches nothing (no grain, no wall) and is not fixed.
pub fn record_timeseries(
    mut ts: ResMut<TimeSeries>,
    store: Res<GrainStore>,
    stats: Res<StepStats>,
    clock: Res<Clock>,
    mut times: ResMut<PhaseTimes>,
) {
    let t0 = std::time::Instant::now();
    let airborne = (0..store.len()).filter(|&k| store.contacts[k] == 0 && !store.is_fixed(k)).count() as u64;
    let row = TimeSeriesRow {
        time_s: clock.time_s,
        step: clock.step,
        kinetic_energy_j: crate::sim::kinetic_energy(&store),
        max_overlap_frac_dp: stats.max_overlap_m / ts.diameter_m,
        contacts: stats.pair_contacts + stats.wall_contacts,
        airborne,
    };
    ts.buffer.push(row);
    if ts.buffer.len() >= ts.rows_per_part {
        if let Err(e) = ts.flush() {
            ts.error.get_or_insert(e);
        }
    }
    times.add(Phase::Output, t0);
}
