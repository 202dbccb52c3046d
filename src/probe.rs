//! Probes: systems that sample the run and write rows to their own Parquet table.
//!
//! A probe declares an Arrow schema and a sampling interval; each time it is
//! due it gets a [`SampleContext`] (the clock, the bed surface, the
//! cell-sorted grain arrays, the gas) and returns rows. Its rows go to the
//! folder `<out>/<table>/` as numbered parts (see [`crate::output::TableWriter`]).
//! The built-in tables (`events`, `probes`, `profiles`, `timeseries`) are
//! probes of this kind too ([`crate::probes`]).
//!
//! ```no_run
//! use std::sync::Arc;
//! use saltecs::arrow::array::{Float64Array, RecordBatch};
//! use saltecs::arrow::datatypes::{DataType, Field, Schema, SchemaRef};
//! use saltecs::arrow::error::ArrowError;
//! use saltecs::probe::{Probe, SampleContext};
//!
//! /// The fastest grain at each sample.
//! struct Fastest;
//! impl Probe for Fastest {
//!     fn table(&self) -> String { "fastest".into() }
//!     fn schema(&self) -> SchemaRef {
//!         Arc::new(Schema::new(vec![
//!             Field::new("time_s", DataType::Float64, false),
//!             Field::new("speed_m_s", DataType::Float64, false),
//!         ]))
//!     }
//!     fn interval_s(&self) -> Option<f64> { Some(1e-3) }
//!     fn sample(&mut self, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
//!         let v = ctx.grains.vel.iter().map(|v| v.length()).fold(0.0, f64::max);
//!         let cols = vec![
//!             Arc::new(Float64Array::from(vec![ctx.time_s])) as _,
//!             Arc::new(Float64Array::from(vec![v])) as _,
//!         ];
//!         Ok(Some(RecordBatch::try_new(self.schema(), cols)?))
//!     }
//! }
//! ```
//! and `sim.add_probe(Fastest, &out, &meta)?` before the run (see
//! `examples/custom_probe.rs`).

use std::path::Path;
use std::time::Instant;

use arrow::array::RecordBatch;
use arrow::datatypes::SchemaRef;
use arrow::error::ArrowError;
use bevy_ecs::prelude::*;
use saltecs_components::*;
use saltecs_systems::OuterSet;

use crate::checkpoint::TableState;
use crate::output::{RunMetadata, TableWriter};
use crate::sim::Simulation;

/// What a probe sees when it samples. The grain arrays are in cell order, not
/// id order (`grains.id[k]` is the id of entry `k`); they are current at
/// every gas step. The ECS components (`world`) are written back only at the
/// scene's sampling instants (`sample_due`).
pub struct SampleContext<'w> {
    /// Simulated time [s].
    pub time_s: f64,
    /// Particle steps taken.
    pub step: u64,
    /// True at the scene's sampling instants (`output.sample_interval_s`).
    pub sample_due: bool,
    /// The bed surface, measured at the latest sampling instant.
    pub bed: BedSurface,
    /// The grains, structure of arrays.
    pub grains: &'w GrainStore,
    /// Contact and box parameters (width, height, particle step).
    pub params: &'w DemParams,
    /// The gas grid, for the gridded gas models.
    pub gas: Option<&'w GasField>,
    /// The gas parameters, for every model with a gas.
    pub gas_params: Option<&'w GasParams>,
    /// The whole World, for probes that want components or other resources.
    pub world: &'w World,
}

impl<'w> SampleContext<'w> {
    fn new(world: &'w World) -> SampleContext<'w> {
        let clock = *world.resource::<Clock>();
        let params = world.resource::<DemParams>();
        SampleContext {
            time_s: clock.time_s,
            step: clock.step,
            sample_due: world.resource::<SampleClock>().due(&clock, params.dt_s),
            bed: *world.resource::<BedSurface>(),
            grains: world.resource::<GrainStore>(),
            params,
            gas: world.get_resource::<GasField>(),
            gas_params: world.get_resource::<GasParams>(),
            world,
        }
    }

    /// Height of grain entry `k` above the bed surface [m].
    #[inline]
    pub fn z_above_bed(&self, k: usize) -> f64 {
        self.grains.pos[k].y - self.bed.y_m
    }
}

/// A probe: a table, an interval and a sampling function.
pub trait Probe: Send + Sync + 'static {
    /// Name of the probe's table: the folder under the run folder.
    fn table(&self) -> String;
    /// Columns of the table (units in the names: `u_m_s`, `z_above_bed_m`).
    fn schema(&self) -> SchemaRef;
    /// Seconds between samples; `None` samples at every gas step.
    fn interval_s(&self) -> Option<f64>;
    /// Takes one sample: rows matching [`Probe::schema`], or `None` for no rows.
    fn sample(&mut self, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError>;
    /// Rows still held at the end of the run (a partly filled average, say).
    fn finish(&mut self, _ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
        Ok(None)
    }
    /// What the probe carries from one sample to the next (running sums, the
    /// previous positions), for a checkpoint; a resumed run hands it to
    /// [`Probe::load_state`]. The default, `null`, is for a probe that
    /// carries nothing: a probe with state must implement both, or its
    /// resumed rows will differ from an uninterrupted run's.
    fn save_state(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
    /// Takes back the state [`Probe::save_state`] gave (the default takes `null` only).
    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), String> {
        match state {
            serde_json::Value::Null => Ok(()),
            _ => Err(format!("probe `{}` has a saved state but does not implement load_state", self.table())),
        }
    }
}

/// A probe, its table writer and its buffered rows (a resource per probe type).
#[derive(Resource)]
pub struct ProbeTable<P: Probe> {
    pub probe: P,
    writer: TableWriter,
    buffer: Vec<RecordBatch>,
    buffered_rows: usize,
    next_s: f64,
    error: Option<String>,
}

/// Rows buffered before a part is written: big enough for fast scans, small
/// enough that a killed run loses little.
const ROWS_PER_PART: usize = 256 * 1024;

impl<P: Probe> ProbeTable<P> {
    fn push(&mut self, batch: RecordBatch) {
        if batch.num_rows() == 0 {
            return;
        }
        if batch.schema() != self.writer.schema() {
            self.error.get_or_insert(format!(
                "probe `{}` returned rows whose columns differ from its schema",
                self.probe.table()
            ));
            return;
        }
        self.buffered_rows += batch.num_rows();
        self.buffer.push(batch);
        if self.buffered_rows >= ROWS_PER_PART
            && let Err(e) = self.flush()
        {
            self.error.get_or_insert(e);
        }
    }

    /// Writes the buffered rows as one part.
    fn flush(&mut self) -> Result<(), String> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let batch = arrow::compute::concat_batches(&self.writer.schema(), &self.buffer).map_err(|e| e.to_string())?;
        self.writer.write_part(&batch)?;
        self.buffer.clear();
        self.buffered_rows = 0;
        Ok(())
    }
}

/// The system of probe `P`: samples when due, buffers the rows.
fn run_probe<P: Probe>(world: &mut World) {
    let t0 = Instant::now();
    world.resource_scope(|world, mut table: Mut<ProbeTable<P>>| {
        let clock = *world.resource::<Clock>();
        let dt = world.resource::<DemParams>().dt_s;
        let interval = table.probe.interval_s();
        if let Some(iv) = interval {
            if clock.time_s + 0.5 * dt < table.next_s {
                return;
            }
            while clock.time_s + 0.5 * dt >= table.next_s {
                table.next_s += iv;
            }
        }
        let ctx = SampleContext::new(world);
        match table.probe.sample(&ctx) {
            Ok(Some(batch)) => table.push(batch),
            Ok(None) => {}
            Err(e) => {
                let msg = format!("probe `{}` failed at t = {} s: {e}", table.probe.table(), clock.time_s);
                table.error.get_or_insert(msg);
            }
        }
    });
    world.resource_mut::<PhaseTimes>().add(Phase::Probes, t0);
}

/// Rows and parts a table holds.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TableStats {
    pub rows: u64,
    pub parts: u32,
}

type FlushFn = fn(&mut World, bool) -> Result<(String, TableStats), String>;
type SaveFn = fn(&World) -> TableState;
/// Restores a probe's state (`false`), or continues its table's parts (`true`).
type LoadFn = fn(&mut World, &TableState, bool) -> Result<(), String>;

/// Every probe of a run, so that the run can flush, finish, save and restore
/// them without knowing their types.
#[derive(Resource, Default)]
pub struct ProbeRegistry {
    flushers: Vec<FlushFn>,
    savers: Vec<SaveFn>,
    loaders: Vec<(String, LoadFn)>,
}

fn save_probe<P: Probe>(world: &World) -> TableState {
    let t = world.resource::<ProbeTable<P>>();
    debug_assert!(t.buffer.is_empty(), "a checkpoint follows a flush");
    TableState {
        table: t.probe.table(),
        next_part: t.writer.parts(),
        rows: t.writer.rows(),
        next_s: t.next_s,
        state: t.probe.save_state(),
    }
}

fn load_probe<P: Probe>(world: &mut World, st: &TableState, files: bool) -> Result<(), String> {
    let mut t = world.resource_mut::<ProbeTable<P>>();
    if files {
        t.writer.continue_at(st.next_part, st.rows);
    } else {
        t.probe.load_state(&st.state)?;
        t.next_s = st.next_s;
    }
    Ok(())
}

fn flush_probe<P: Probe>(world: &mut World, finish: bool) -> Result<(String, TableStats), String> {
    let t0 = Instant::now();
    let out = world.resource_scope(|world, mut table: Mut<ProbeTable<P>>| {
        if finish {
            let ctx = SampleContext::new(world);
            match table.probe.finish(&ctx) {
                Ok(Some(b)) => table.push(b),
                Ok(None) => {}
                Err(e) => return Err(format!("probe `{}` failed to finish: {e}", table.probe.table())),
            }
        }
        if let Some(e) = table.error.take() {
            return Err(e);
        }
        table.flush()?;
        Ok((table.probe.table(), TableStats { rows: table.writer.rows(), parts: table.writer.parts() }))
    });
    world.resource_mut::<PhaseTimes>().add(Phase::Output, t0);
    out
}

impl Simulation {
    /// Adds a probe: its table goes to `<out>/<probe.table()>/`, and its system
    /// runs in the gas step's `Probe` set, after the bed surface is measured.
    pub fn add_probe<P: Probe>(&mut self, probe: P, out: &Path, meta: &RunMetadata) -> Result<(), String> {
        if self.world.contains_resource::<ProbeTable<P>>() {
            return Err(format!("probe `{}` is added twice", probe.table()));
        }
        let table = probe.table();
        if self.world.get_resource::<ProbeRegistry>().is_some_and(|r| r.loaders.iter().any(|(t, _)| *t == table)) {
            return Err(format!("two probes write the table `{table}`"));
        }
        if table.is_empty() || table.contains(['/', '\\', '.']) {
            return Err(format!("probe table name `{table}` must be a plain folder name"));
        }
        let writer = TableWriter::new(out.join(&table), probe.schema(), meta)?;
        self.world.insert_resource(ProbeTable {
            probe,
            writer,
            buffer: Vec::new(),
            buffered_rows: 0,
            next_s: 0.0,
            error: None,
        });
        let mut reg = self.world.get_resource_or_insert_with(ProbeRegistry::default);
        reg.flushers.push(flush_probe::<P>);
        reg.savers.push(save_probe::<P>);
        reg.loaders.push((table, load_probe::<P>));
        self.outer_mut().add_systems(run_probe::<P>.in_set(OuterSet::Probe));
        Ok(())
    }

    /// The probe of type `P`, to read what it gathered.
    pub fn probe<P: Probe>(&self) -> Option<&P> {
        self.world.get_resource::<ProbeTable<P>>().map(|t| &t.probe)
    }

    /// Writes every probe's buffered rows as a part (so that a killed run keeps them).
    pub fn flush_probes(&mut self) -> Result<Vec<(String, TableStats)>, String> {
        self.flush_or_finish(false)
    }

    /// Ends every probe: its last rows, then a final part. Returns each table's totals.
    pub fn finish_probes(&mut self) -> Result<Vec<(String, TableStats)>, String> {
        self.flush_or_finish(true)
    }

    /// Every table's writer and probe state, after [`Simulation::flush_probes`]
    /// (a checkpoint holds no buffered rows: they are in parts).
    pub fn save_tables(&self) -> Vec<TableState> {
        self.world
            .get_resource::<ProbeRegistry>()
            .map(|r| r.savers.iter().map(|f| f(&self.world)).collect())
            .unwrap_or_default()
    }

    /// Restores every table's writer and probe from a checkpoint: the probes
    /// of this run and of the checkpoint must be the same tables.
    pub fn load_tables(&mut self, saved: &[TableState]) -> Result<(), String> {
        let loaders = self.world.get_resource::<ProbeRegistry>().map(|r| r.loaders.clone()).unwrap_or_default();
        if let Some(extra) = saved.iter().find(|s| !loaders.iter().any(|(t, _)| *t == s.table)) {
            return Err(format!(
                "the checkpoint holds the table `{}`, which this run has no probe for (add the probe that wrote it)",
                extra.table
            ));
        }
        let mut pairs = Vec::new();
        for (table, load) in &loaders {
            let st = saved.iter().find(|s| s.table == *table).ok_or_else(|| {
                format!(
                    "the checkpoint has no state for the table `{table}`: it was written by a run without that probe"
                )
            })?;
            pairs.push((*load, st));
        }
        // Every probe's state first; the table files are touched only once all are taken.
        for (load, st) in &pairs {
            load(&mut self.world, st, false)?;
        }
        for (load, st) in &pairs {
            load(&mut self.world, st, true)?;
        }
        Ok(())
    }

    fn flush_or_finish(&mut self, finish: bool) -> Result<Vec<(String, TableStats)>, String> {
        let Some(reg) = self.world.get_resource::<ProbeRegistry>() else {
            return Ok(Vec::new());
        };
        let flushers = reg.flushers.clone();
        flushers.iter().map(|f| f(&mut self.world, finish)).collect()
    }
}
