//! Probes: bevy systems that sample the run and write rows to their own Parquet table.
//!
//! A probe is a function system whose first parameter is its sink,
//! [`InMut<Rows>`](bevy_ecs::system::InMut); after it come any system
//! parameters it wants: [`Grains`] (the grains as they are now, their ids,
//! heights above the bed and whether they are fixed, and the clock),
//! `Res<BedSurface>`, `Option<Res<GasField>>`, a `Query` of the ECS
//! components. Its [`Table`] (folder name, columns, [`Sampling`]) is given
//! when it is added, and says when it runs: the probe checks nothing itself.
//! Each table's rows go to the folder `<out>/<table>/` as numbered parts
//! (see [`crate::output::TableWriter`]). Several probes, of one function or
//! of many, may run, each with its own table. The built-in tables
//! (`events`, `probes`, `profiles`, `timeseries`) are probes of this kind
//! ([`crate::probes`]).
//!
//! ```no_run
//! use std::sync::Arc;
//! use saltecs::arrow::array::Float64Array;
//! use saltecs::arrow::datatypes::{DataType, Field, Schema};
//! use saltecs::bevy_ecs::system::InMut;
//! use saltecs::probe::{Grains, Rows, Sampling, Table};
//!
//! /// The fastest mobile grain at each of the scene's samples.
//! fn fastest(mut rows: InMut<Rows>, grains: Grains) {
//!     let v = grains.mobile().map(|k| grains.vel(k).length()).fold(0.0, f64::max);
//!     rows.push(vec![
//!         Arc::new(Float64Array::from(vec![grains.time_s()])),
//!         Arc::new(Float64Array::from(vec![v])),
//!     ]);
//! }
//!
//! fn main() -> std::process::ExitCode {
//!     let schema = Schema::new(vec![
//!         Field::new("time_s", DataType::Float64, false),
//!         Field::new("speed_m_s", DataType::Float64, false),
//!     ]);
//!     saltecs::App::new().probe(Table::new("fastest", schema, Sampling::AtSamples), fastest).run()
//! }
//! ```
//!
//! The ECS components (`Position`, `Velocity`, ...) are written back from the
//! cell-sorted arrays at every one of the scene's samples, before the probes
//! run; [`Grains`] reads the arrays themselves and is current at every gas step.

use std::path::Path;
use std::time::Instant;

use arrow::array::{ArrayRef, RecordBatch};
use arrow::datatypes::{Schema, SchemaRef};
use bevy_ecs::prelude::*;
use bevy_ecs::system::{BoxedSystem, InMut, SystemParam};
use saltecs_components::*;

use crate::checkpoint::TableState;
use crate::output::{RunMetadata, TableWriter};
use crate::sim::Simulation;

/// When a table's probe runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Sampling {
    /// At the scene's sampling instants (`output.sample_interval_s`), after
    /// the write-back and the bed surface are measured.
    AtSamples,
    /// At the end of every gas step.
    EveryGasStep,
    /// Every so many seconds of simulated time [s] (at the first gas step at
    /// or past each multiple).
    Every(f64),
}

/// The grains as a probe sees them: the cell-sorted arrays (entry `k` is
/// not grain id `k`: see [`Grains::id`]), the bed surface and the clock. A
/// system parameter: add it to any probe.
#[derive(SystemParam)]
pub struct Grains<'w> {
    store: Res<'w, GrainStore>,
    bed: Res<'w, BedSurface>,
    clock: Res<'w, Clock>,
    samples: Res<'w, SampleClock>,
    steps: Res<'w, TimeSteps>,
    ranks: Option<Res<'w, RankSums>>,
}

/// Split over MPI ranks, a probe runs on every rank and sees that rank's
/// grains ([`Grains::mobile`], [`Grains::own`]); its rows go to parts of
/// the same table folder, one set per rank. A sum over the whole bed is
/// [`Grains::sum_over_ranks`] of each rank's sum.
impl Grains<'_> {
    /// Number of entries in the store (fixed ones included; split over
    /// MPI ranks, this rank's grains and its ghosts).
    pub fn len(&self) -> usize {
        self.store.len()
    }
    /// True when the run has no grains.
    pub fn is_empty(&self) -> bool {
        self.store.len() == 0
    }
    /// The entries of the mobile grains (fixed ones skipped), in store order;
    /// split over MPI ranks, this rank's own (no ghosts).
    pub fn mobile(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.store.len()).filter(|&k| !self.store.is_fixed(k) && self.store.is_own(k))
    }
    /// The entries of this process's grains, fixed ones included (all of
    /// them, unless the bed is split over MPI ranks: then no ghosts).
    pub fn own(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.store.len()).filter(|&k| self.store.is_own(k))
    }
    /// False for a ghost, a copy of a grain another MPI rank owns, here for
    /// the contacts. A probe that keeps a grain's last state across gas
    /// steps (a crossing) should keep it for ghosts too: a grain that moves
    /// to this rank was one of its ghosts before.
    pub fn is_own(&self, k: usize) -> bool {
        self.store.is_own(k)
    }
    /// Every entry, ghosts included, mobile ones only.
    pub fn mobile_and_ghosts(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.store.len()).filter(|&k| !self.store.is_fixed(k))
    }
    /// Whether the bed is split over MPI ranks (every rank runs the probe).
    pub fn split(&self) -> bool {
        self.ranks.is_some()
    }
    /// Each entry's sum over the MPI ranks (unchanged when not split).
    pub fn sum_over_ranks(&self, v: &mut [f64]) {
        if let Some(r) = &self.ranks {
            (r.sum)(v);
        }
    }
    /// The largest value of any rank (`x` when not split).
    pub fn max_over_ranks(&self, x: f64) -> f64 {
        self.ranks.as_ref().map_or(x, |r| (r.max)(x))
    }
    /// The grain's stable id (its row in the initial state).
    pub fn id(&self, k: usize) -> u32 {
        self.store.id[k]
    }
    /// Centre [m].
    pub fn pos(&self, k: usize) -> DVec2 {
        self.store.pos[k]
    }
    /// Velocity [m/s].
    pub fn vel(&self, k: usize) -> DVec2 {
        self.store.vel[k]
    }
    /// Angular velocity, counter-clockwise positive [rad/s].
    pub fn spin(&self, k: usize) -> f64 {
        self.store.omega[k]
    }
    /// Diameter [m].
    pub fn diameter_m(&self, k: usize) -> f64 {
        2.0 * self.store.radius[k]
    }
    /// Mass [kg].
    pub fn mass_kg(&self, k: usize) -> f64 {
        self.store.mass[k]
    }
    /// Fixed grains (a rough wall's) do not move and are skipped by the built-in probes.
    pub fn is_fixed(&self, k: usize) -> bool {
        self.store.is_fixed(k)
    }
    /// Height of the centre above the bed surface [m].
    #[inline]
    pub fn z_above_bed(&self, k: usize) -> f64 {
        self.store.pos[k].y - self.bed.y_m
    }
    /// The bed surface, as last measured (every sample, and every gas step
    /// with the bed-surface closure).
    pub fn bed(&self) -> BedSurface {
        *self.bed
    }
    /// Simulated time [s].
    pub fn time_s(&self) -> f64 {
        self.clock.time_s
    }
    /// Particle steps taken.
    pub fn step(&self) -> u64 {
        self.clock.step
    }
    /// True at the scene's sampling instants (for a probe that runs every
    /// gas step and writes some rows only at samples).
    pub fn at_sample(&self) -> bool {
        self.samples.due(&self.clock, self.steps.particle_step_s)
    }
    /// The whole store (structure of arrays, cell-sorted), for kernels that take it.
    pub fn store(&self) -> &GrainStore {
        &self.store
    }
}

/// A probe's sink: the rows it returns, and its state when it has one.
pub struct Rows {
    table: String,
    schema: SchemaRef,
    buffer: Vec<RecordBatch>,
    buffered_rows: usize,
    error: Option<String>,
    state: Option<Box<dyn ProbeState>>,
}

impl Rows {
    /// The table's name.
    pub fn table(&self) -> &str {
        &self.table
    }
    /// The table's columns.
    pub fn schema(&self) -> SchemaRef {
        self.schema.clone()
    }
    /// Adds rows: one array per column of the schema, all of one length (no
    /// rows: nothing written). Columns that do not match the schema fail the
    /// run at its next flush, naming the table.
    pub fn push(&mut self, columns: Vec<ArrayRef>) {
        match RecordBatch::try_new(self.schema.clone(), columns) {
            Ok(b) => self.push_batch(b),
            Err(e) => self.fail(format!("probe `{}` returned rows that do not fit its columns: {e}", self.table)),
        }
    }
    /// Adds a batch of rows whose schema is the table's.
    pub fn push_batch(&mut self, batch: RecordBatch) {
        if batch.num_rows() == 0 {
            return;
        }
        if batch.schema() != self.schema {
            self.fail(format!("probe `{}` returned rows whose columns differ from its schema", self.table));
            return;
        }
        self.buffered_rows += batch.num_rows();
        self.buffer.push(batch);
    }
    /// Fails the run (at the next flush) with this message; the first failure is kept.
    pub fn fail(&mut self, msg: String) {
        self.error.get_or_insert(msg);
    }
    /// The state the table was given with [`Table::with_state`].
    ///
    /// # Panics
    /// When the table has no state of type `S` (a programming error, at the first sample).
    pub fn state<S: ProbeState>(&mut self) -> &mut S {
        let table = &self.table;
        self.state
            .as_mut()
            .and_then(|s| s.as_any_mut().downcast_mut::<S>())
            .unwrap_or_else(|| panic!("probe `{table}` has no state of type {}", std::any::type_name::<S>()))
    }
    /// The state, to read after or between runs.
    pub fn state_ref<S: ProbeState>(&self) -> Option<&S> {
        self.state.as_ref().and_then(|s| s.as_any().downcast_ref::<S>())
    }
}

/// What a probe carries from one sample to the next (running sums, previous
/// positions), saved in checkpoints as JSON so that a resumed run writes the
/// uninterrupted run's rows. Any `Serialize + Deserialize` type is one.
pub trait ProbeState: Send + Sync + 'static {
    fn save(&self) -> serde_json::Value;
    fn load(&mut self, state: &serde_json::Value) -> Result<(), String>;
    fn as_any(&self) -> &dyn std::any::Any;
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any;
}

impl<T: serde::Serialize + serde::de::DeserializeOwned + Send + Sync + 'static> ProbeState for T {
    fn save(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or_default()
    }
    fn load(&mut self, state: &serde_json::Value) -> Result<(), String> {
        *self = serde_json::from_value(state.clone()).map_err(|e| e.to_string())?;
        Ok(())
    }
    fn as_any(&self) -> &dyn std::any::Any {
        self
    }
    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

/// A probe system: its sink first, then any system parameters.
pub type ProbeSystem = BoxedSystem<InMut<'static, Rows>, ()>;

/// A table: its folder name, its columns (units in the names: `u_m_s`,
/// `z_above_bed_m`), when its probe runs, and optionally the probe's state
/// and a system that writes the last rows at the end of the run.
pub struct Table {
    name: String,
    schema: SchemaRef,
    sampling: Sampling,
    state: Option<Box<dyn ProbeState>>,
    on_finish: Option<ProbeSystem>,
    whole_bed: bool,
}

impl Table {
    pub fn new(name: impl Into<String>, schema: impl Into<SchemaRef>, sampling: Sampling) -> Table {
        Table { name: name.into(), schema: schema.into(), sampling, state: None, on_finish: None, whole_bed: false }
    }
    /// Rows about the whole bed (sums over the MPI ranks, the same on every
    /// rank: a time series, profiles), written by rank 0 alone. Without it
    /// every rank writes the rows of its own grains.
    pub fn whole_bed(mut self) -> Table {
        self.whole_bed = true;
        self
    }
    /// The probe's state, reached in the probe with [`Rows::state`] and kept in checkpoints.
    pub fn with_state(mut self, state: impl ProbeState) -> Table {
        self.state = Some(Box::new(state));
        self
    }
    /// A system run once at the end of the run (not after a failure), for
    /// rows still held (a partly filled average).
    pub fn on_finish<M>(mut self, system: impl IntoSystem<InMut<'static, Rows>, (), M>) -> Table {
        self.on_finish = Some(Box::new(IntoSystem::into_system(system)));
        self
    }
    /// The table's name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// The table's columns.
    pub fn schema(&self) -> &Schema {
        &self.schema
    }
    /// When its probe runs.
    pub fn sampling(&self) -> Sampling {
        self.sampling
    }
}

/// One table of a run: its probe, sink and writer.
struct Driver {
    sampling: Sampling,
    next_s: f64,
    rows: Rows,
    writer: TableWriter,
    system: ProbeSystem,
    on_finish: Option<ProbeSystem>,
    /// A whole-bed table on an MPI rank other than 0: its rows are rank 0's too, and not written here.
    discard: bool,
}

/// Rows buffered before a part is written: big enough for fast scans, small
/// enough that a killed run loses little.
const ROWS_PER_PART: usize = 256 * 1024;

impl Driver {
    /// Whether the probe runs now (advancing its own clock when it has one).
    fn due(&mut self, clock: &Clock, dt_s: f64, at_sample: bool) -> bool {
        match self.sampling {
            Sampling::AtSamples => at_sample,
            Sampling::EveryGasStep => true,
            Sampling::Every(iv) => {
                // The scene's sample rule, on the probe's own clock.
                let mut own = SampleClock { interval_s: iv, next_s: self.next_s };
                let due = own.due(clock, dt_s);
                own.advance(clock, dt_s);
                self.next_s = own.next_s;
                due
            }
        }
    }

    /// Writes the buffered rows as one part.
    fn flush(&mut self) -> Result<(), String> {
        if let Some(e) = self.rows.error.take() {
            return Err(e);
        }
        if self.rows.buffer.is_empty() {
            return Ok(());
        }
        if self.discard {
            self.rows.buffer.clear();
            self.rows.buffered_rows = 0;
            return Ok(());
        }
        let batch =
            arrow::compute::concat_batches(&self.writer.schema(), &self.rows.buffer).map_err(|e| e.to_string())?;
        self.writer.write_part(&batch)?;
        self.rows.buffer.clear();
        self.rows.buffered_rows = 0;
        Ok(())
    }
}

/// Every table of a run, in the order they were added (the order their probes run in).
#[derive(Resource, Default)]
pub struct ProbeTables {
    list: Vec<Driver>,
}

/// The one system of the `Probe` set: runs each table's probe when its
/// sampling says so, and writes a part when a table has buffered enough.
pub fn run_probes(world: &mut World) {
    let Some(mut tables) = world.remove_resource::<ProbeTables>() else {
        return;
    };
    let clock = *world.resource::<Clock>();
    let dt = world.resource::<TimeSteps>().particle_step_s;
    let at_sample = world.resource::<SampleClock>().due(&clock, dt);
    for d in &mut tables.list {
        if !d.due(&clock, dt, at_sample) {
            continue;
        }
        if let Err(e) = d.system.run(&mut d.rows, world) {
            d.rows.fail(format!("probe `{}` could not run at t = {} s: {e}", d.rows.table, clock.time_s));
        }
        if d.rows.buffered_rows >= ROWS_PER_PART
            && let Err(e) = d.flush()
        {
            d.rows.fail(e);
        }
    }
    world.insert_resource(tables);
}

/// The probes as a feature of the step: [`run_probes`] in its `Probe` set.
pub struct Probes;
impl saltecs_systems::Plugin for Probes {
    fn build(&self, s: &mut saltecs_systems::Schedules) {
        s.step.add_systems(run_probes.in_set(saltecs_systems::StepSet::Probe));
    }
}

/// Rows and parts a table holds.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TableStats {
    pub rows: u64,
    pub parts: u32,
}

impl Simulation {
    /// Adds a table and its probe: rows go to `<out>/<table>/`, and the probe
    /// runs in the step's `Probe` set, after the write-back and the bed
    /// surface, when its [`Sampling`] says so. Refused when another table has
    /// the name, or the name is not a plain folder name.
    pub fn add_table<M>(
        &mut self,
        table: Table,
        probe: impl IntoSystem<InMut<'static, Rows>, (), M>,
        out: &Path,
        meta: &RunMetadata,
    ) -> Result<(), String> {
        self.add_table_boxed(table, Box::new(IntoSystem::into_system(probe)), out, meta)
    }

    /// [`Simulation::add_table`] with the probe already a boxed system.
    pub fn add_table_boxed(
        &mut self,
        table: Table,
        mut system: ProbeSystem,
        out: &Path,
        meta: &RunMetadata,
    ) -> Result<(), String> {
        let Table { name, schema, sampling, state, on_finish, whole_bed } = table;
        // Split over MPI ranks: each rank's parts carry its rank in their names.
        let rank = self.world.get_resource::<RankSums>().map(|r| r.rank);
        if !self.world.contains_resource::<ProbeTables>() {
            // The probes' plugin, added with the first table: a run without tables schedules nothing for them.
            self.world.insert_resource(ProbeTables::default());
            self.add_plugin(&Probes);
        }
        let tables = self.world.resource::<ProbeTables>();
        if tables.list.iter().any(|d| d.rows.table == name) {
            return Err(format!("two probes write the table `{name}`"));
        }
        if name.is_empty() || name.contains(['/', '\\', '.']) {
            return Err(format!("probe table name `{name}` must be a plain folder name"));
        }
        if let Sampling::Every(iv) = sampling
            && !(iv > 0.0 && iv.is_finite())
        {
            return Err(format!("probe table `{name}`: Sampling::Every({iv:e}) needs a positive interval [s]"));
        }
        let writer = TableWriter::new(out.join(&name), schema.clone(), meta, rank)?;
        system.initialize(&mut self.world);
        let on_finish = on_finish.map(|mut f| {
            f.initialize(&mut self.world);
            f
        });
        let rows = Rows { table: name, schema, buffer: Vec::new(), buffered_rows: 0, error: None, state };
        let discard = whole_bed && rank.is_some_and(|r| r != 0);
        let driver = Driver { sampling, next_s: 0.0, rows, writer, system, on_finish, discard };
        self.world.resource_mut::<ProbeTables>().list.push(driver);
        Ok(())
    }

    /// The state of table `table`, to read what its probe gathered.
    pub fn table_state<S: ProbeState>(&self, table: &str) -> Option<&S> {
        let tables = self.world.get_resource::<ProbeTables>()?;
        tables.list.iter().find(|d| d.rows.table == table).and_then(|d| d.rows.state_ref::<S>())
    }

    /// The names of the tables and of their probe systems, in the order they run.
    pub fn probe_systems(&self) -> Vec<(String, String)> {
        let Some(tables) = self.world.get_resource::<ProbeTables>() else {
            return Vec::new();
        };
        tables.list.iter().map(|d| (d.rows.table.clone(), d.system.name().to_string())).collect()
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
        let Some(tables) = self.world.get_resource::<ProbeTables>() else {
            return Vec::new();
        };
        tables
            .list
            .iter()
            .map(|d| {
                debug_assert!(d.rows.buffer.is_empty(), "a checkpoint follows a flush");
                TableState {
                    table: d.rows.table.clone(),
                    next_part: d.writer.parts(),
                    rows: d.writer.rows(),
                    next_s: d.next_s,
                    state: d.rows.state.as_ref().map_or(serde_json::Value::Null, |s| s.save()),
                }
            })
            .collect()
    }

    /// Restores every table's writer and probe from a checkpoint: the probes
    /// of this run and of the checkpoint must be the same tables. Every
    /// probe's state is taken before any table's files are touched.
    pub fn load_tables(&mut self, saved: &[TableState]) -> Result<(), String> {
        let Some(mut tables) = self.world.remove_resource::<ProbeTables>() else {
            return match saved.first() {
                None => Ok(()),
                Some(t) => {
                    Err(format!("the checkpoint holds the table `{}`, which this run has no probe for", t.table))
                }
            };
        };
        let result = load_into(&mut tables, saved);
        self.world.insert_resource(tables);
        result
    }

    fn flush_or_finish(&mut self, finish: bool) -> Result<Vec<(String, TableStats)>, String> {
        let t0 = Instant::now();
        let Some(mut tables) = self.world.remove_resource::<ProbeTables>() else {
            return Ok(Vec::new());
        };
        let mut out = Vec::new();
        let mut result = Ok(());
        for d in &mut tables.list {
            if finish
                && let Some(f) = d.on_finish.as_mut()
                && let Err(e) = f.run(&mut d.rows, &mut self.world)
            {
                d.rows.fail(format!("probe `{}` failed to finish: {e}", d.rows.table));
            }
            if let Err(e) = d.flush() {
                result = result.and(Err(e));
                continue;
            }
            out.push((d.rows.table.clone(), TableStats { rows: d.writer.rows(), parts: d.writer.parts() }));
        }
        self.world.insert_resource(tables);
        self.world.resource_mut::<PhaseTimes>().add(Phase::Output, t0);
        result.map(|()| out)
    }
}

fn load_into(tables: &mut ProbeTables, saved: &[TableState]) -> Result<(), String> {
    if let Some(extra) = saved.iter().find(|s| !tables.list.iter().any(|d| d.rows.table == s.table)) {
        return Err(format!(
            "the checkpoint holds the table `{}`, which this run has no probe for (add the probe that wrote it)",
            extra.table
        ));
    }
    let mut pairs = Vec::new();
    for d in &tables.list {
        let table = &d.rows.table;
        let st = saved.iter().find(|s| s.table == *table).ok_or_else(|| {
            format!("the checkpoint has no state for the table `{table}`: it was written by a run without that probe")
        })?;
        pairs.push(st);
    }
    for (d, st) in tables.list.iter_mut().zip(&pairs) {
        match (&mut d.rows.state, &st.state) {
            (Some(s), v) => {
                s.load(v).map_err(|e| format!("the checkpoint's state of the table `{}`: {e}", d.rows.table))?
            }
            (None, serde_json::Value::Null) => {}
            (None, _) => {
                return Err(format!(
                    "the checkpoint holds a state for the table `{}`, whose probe keeps none",
                    d.rows.table
                ));
            }
        }
        d.next_s = st.next_s;
    }
    for (d, st) in tables.list.iter_mut().zip(&pairs) {
        d.writer.continue_at(st.next_part, st.rows);
    }
    Ok(())
}
