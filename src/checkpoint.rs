//! Checkpoints: the whole state of a run at a gas-step boundary, enough to
//! continue it bit for bit (`saltecs resume`) or to start another scene from
//! it (`saltecs scenario OTHER --from CHECKPOINT`).
//!
//! A checkpoint is a folder `<out>/checkpoints/step-<particle step>/`:
//!
//! - `grains.parquet`: the cell-sorted grain arrays, one row per grain in
//!   store order (the order fixes the summation order of the forces, so it is
//!   kept), with the pair list's offsets by first and second grain;
//! - `pairs.parquet`: the pair list with its contact history (tangential
//!   spring and force of each pair), one row per pair;
//! - `gas.parquet` and `gas_faces.parquet`: every array of the gas field, one
//!   row per cell (per north face), for the gridded gas models;
//! - `manifest.json`: the format version, the saltecs version, the effective
//!   scenario, clocks and counters, the ledgers, the bed surface, the stress
//!   sums, and each table's part counter and probe state;
//! - `checksums.txt`: the CRC-32 and size of each file above, written last.
//!
//! It is written as a temporary folder, each file flushed to disk, then
//! renamed into place: a run killed at any moment leaves whole checkpoints
//! and, at most, a temporary folder that nothing reads. The last two are kept.
//! Floats in the Parquet files are the raw IEEE values; those in
//! `manifest.json` are printed as the shortest decimal that reads back to the
//! same bits (serde_json's `float_roundtrip`), NaN as null.
//!
//! No random generator is drawn from after the initial state is made, so none
//! has a state to keep.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{Array, ArrayRef, Float64Array, RecordBatch, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use saltecs_components::*;
use serde::{Deserialize, Serialize};

/// What `manifest.json` says it is.
pub const FORMAT: &str = "saltecs-checkpoint";
/// The checkpoint format this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;
/// Checkpoints kept in a run's `checkpoints/` folder (older ones are deleted).
pub const KEPT: usize = 2;

/// The small part of a checkpoint, `manifest.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Manifest {
    pub format: String,
    pub format_version: u32,
    pub saltecs_version: String,
    /// The effective scenario the run was under (RON).
    pub scenario_ron: String,
    pub grains: usize,
    pub pairs: usize,
    pub clock: Clock,
    pub sample_clock: SampleClock,
    pub neighbour: NeighbourState,
    pub step_stats: StepStats,
    pub bed: BedSurface,
    pub wall_ledger: WallLedger,
    pub coupling_ledger: Option<CouplingLedger>,
    pub phase_times: PhaseTimes,
    pub pair_list_builds: u64,
    /// The gas grid's shape (`None`: no gridded gas).
    pub gas: Option<GasGrid>,
    /// The stress-profile sums (`None`: not measured).
    pub stress: Option<StressSums>,
    /// Each table's writer and probe.
    pub tables: Vec<TableState>,
    /// Wall time the run had spent up to this checkpoint [s].
    pub wall_s: f64,
    /// Where the run's state came from before its own steps.
    pub lineage: Lineage,
    /// Why no random generator state is stored.
    pub random_generators: String,
    /// An MPI rank's part of a split run: the rank, the number of ranks and
    /// who sends whom which ghosts (`crate::mpi`); absent for a whole run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub decomposition: Option<serde_json::Value>,
}

/// Where a run's state came from.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Lineage {
    /// The checkpoint a branch started from (its folder, as given), and that
    /// checkpoint's simulated time and particle step in its own run.
    pub branched_from: Option<BranchOrigin>,
    /// How often the run was resumed.
    pub resumes: u32,
}

/// The checkpoint a branch started from.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct BranchOrigin {
    pub checkpoint: String,
    /// Simulated time and particle step of the checkpoint in the run that wrote it.
    pub time_s: f64,
    pub step: u64,
    /// How the branch's gas started: `checkpoint` (the checkpoint's field) or
    /// `log law above the bed at y = ... m` (the model or grid changed).
    pub gas_start: String,
    /// The seed of the copy's velocity perturbation (`--perturb`), if any.
    pub perturbation_seed: Option<u64>,
    /// Scenario fields the branch changed, as `path: old -> new`.
    pub changed: Vec<String>,
}

/// The gas grid's shape and scalars (its arrays are in `gas.parquet`).
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct GasGrid {
    pub nx: usize,
    pub ny: usize,
    pub dx_m: f64,
    pub dy_m: f64,
    pub bed_surface_m: f64,
}

/// One table's writer and probe at the checkpoint.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct TableState {
    pub table: String,
    /// Parts written so far (`part-00000` .. `part-<next_part - 1>`): a resume
    /// deletes the parts after them, which hold rows sampled after the checkpoint.
    pub next_part: u32,
    pub rows: u64,
    /// Next sampling time of a probe with its own interval [s].
    pub next_s: f64,
    /// The probe's own state (`Table::with_state`, saved by `crate::probe::ProbeState::save`).
    pub state: serde_json::Value,
}

/// A whole checkpoint in memory.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    pub manifest: Manifest,
    /// The grain arrays (`entity` empty: entities are spawned anew).
    pub store: GrainStore,
    pub pairs: PairParts,
    pub gas: Option<GasField>,
}

// ------------------------------------------------------------------ writing

fn f64_field(name: &str) -> Field {
    Field::new(name, DataType::Float64, false)
}

fn f64s(v: impl IntoIterator<Item = f64>) -> ArrayRef {
    Arc::new(Float64Array::from_iter_values(v))
}

fn u32s(v: impl IntoIterator<Item = u32>) -> ArrayRef {
    Arc::new(UInt32Array::from_iter_values(v))
}

/// A table of named columns as the bytes of a Parquet file (zstd level 1:
/// positions and velocities hardly compress, but the constant and mostly-zero
/// columns (radii, masses, springs of grains out of contact) do).
fn parquet_bytes(cols: Vec<(&str, ArrayRef)>, meta: &str) -> Result<Vec<u8>, String> {
    let fields: Vec<Field> = cols
        .iter()
        .map(|(n, a)| match a.data_type() {
            DataType::UInt32 => Field::new(*n, DataType::UInt32, false),
            _ => f64_field(n),
        })
        .collect();
    let schema = Arc::new(Schema::new(fields));
    let batch = RecordBatch::try_new(schema.clone(), cols.into_iter().map(|(_, a)| a).collect())
        .map_err(|e| format!("checkpoint table: {e}"))?;
    let zstd = parquet::basic::ZstdLevel::try_new(1).expect("zstd level 1 exists");
    let props = parquet::file::properties::WriterProperties::builder()
        .set_compression(parquet::basic::Compression::ZSTD(zstd))
        .set_key_value_metadata(Some(vec![parquet::file::metadata::KeyValue::new(
            "saltecs.checkpoint".into(),
            meta.to_string(),
        )]))
        .build();
    let mut w = ArrowWriter::try_new(Vec::new(), schema, Some(props)).map_err(|e| e.to_string())?;
    w.write(&batch).map_err(|e| e.to_string())?;
    w.into_inner().map_err(|e| e.to_string())
}

fn grain_columns(s: &GrainStore, p: &PairParts) -> Vec<(&'static str, ArrayRef)> {
    let n = s.len();
    let x = |v: &[DVec2]| f64s(v.iter().map(|p| p.x));
    let y = |v: &[DVec2]| f64s(v.iter().map(|p| p.y));
    let mut cols: Vec<(&'static str, ArrayRef)> = vec![
        ("grain_id", u32s(s.id.iter().copied())),
        ("x_m", x(&s.pos)),
        ("y_m", y(&s.pos)),
        ("u_m_s", x(&s.vel)),
        ("v_m_s", y(&s.vel)),
        ("omega_rad_s", f64s(s.omega.iter().copied())),
        ("radius_m", f64s(s.radius.iter().copied())),
        ("mass_kg", f64s(s.mass.iter().copied())),
        ("inv_mass_1_kg", f64s(s.inv_mass.iter().copied())),
        ("inv_inertia_1_kg_m2", f64s(s.inv_inertia.iter().copied())),
        ("force_x_n", x(&s.force)),
        ("force_y_n", y(&s.force)),
        ("torque_n_m", f64s(s.torque.iter().copied())),
        ("wall_shear_m", f64s(s.wall_shear.iter().copied())),
        ("contacts", u32s(s.contacts.iter().map(|&c| c as u32))),
        ("x_at_build_m", x(&s.pos_at_build)),
        ("y_at_build_m", y(&s.pos_at_build)),
        ("inv_reach2_1_m2", f64s(s.inv_reach2.iter().copied())),
    ];
    if !s.fluid_force.is_empty() {
        cols.push(("fluid_force_x_n", x(&s.fluid_force)));
        cols.push(("fluid_force_y_n", y(&s.fluid_force)));
        cols.push(("fluid_torque_n_m", f64s(s.fluid_torque.iter().copied())));
    }
    // An MPI rank's store: which entries are its ghosts.
    if !s.ghost.is_empty() {
        cols.push(("ghost", u32s(s.ghost.iter().map(|&g| g as u32))));
    }
    // The pair list's offsets (n + 1 of them, the last the pair count) per grain.
    if p.first.len() == n + 1 {
        cols.push(("pair_first", u32s(p.first[..n].iter().copied())));
        cols.push(("pair_second", u32s(p.second[..n].iter().copied())));
    }
    cols
}

fn pair_columns(p: &PairParts) -> Vec<(&'static str, ArrayRef)> {
    vec![
        ("i", u32s(p.i.iter().copied())),
        ("j", u32s(p.j.iter().copied())),
        ("shear_m", f64s(p.shear.iter().copied())),
        ("fx_n", f64s(p.force.iter().map(|f| f.f.x))),
        ("fy_n", f64s(p.force.iter().map(|f| f.f.y))),
        ("ft_n", f64s(p.force.iter().map(|f| f.ft))),
        ("second_pairs", u32s(p.second_pairs.iter().copied())),
    ]
}

/// The gas field's per-cell arrays, by column name (the `DVec2` ones as two columns each).
fn gas_scalar_arrays(f: &GasField) -> [(&'static str, &Vec<f64>); 10] {
    [
        ("u_m_s", &f.u),
        ("v_m_s", &f.v),
        ("p_pa", &f.p),
        ("k_m2_s2", &f.k),
        ("epsilon_m2_s3", &f.eps),
        ("u_east_m_s", &f.u_east),
        ("alpha_prev", &f.alpha_prev),
        ("mu_t_pa_s", &f.mu_t),
        ("alpha", &f.alpha),
        ("drag_coef_kg_m3_s", &f.drag_coef),
    ]
}

fn gas_scalar_arrays_mut(f: &mut GasField) -> [(&'static str, &mut Vec<f64>); 10] {
    [
        ("u_m_s", &mut f.u),
        ("v_m_s", &mut f.v),
        ("p_pa", &mut f.p),
        ("k_m2_s2", &mut f.k),
        ("epsilon_m2_s3", &mut f.eps),
        ("u_east_m_s", &mut f.u_east),
        ("alpha_prev", &mut f.alpha_prev),
        ("mu_t_pa_s", &mut f.mu_t),
        ("alpha", &mut f.alpha),
        ("drag_coef_kg_m3_s", &mut f.drag_coef),
    ]
}

fn gas_columns(f: &GasField) -> Vec<(&'static str, ArrayRef)> {
    let mut cols: Vec<(&'static str, ArrayRef)> = gas_scalar_arrays(f)
        .into_iter()
        .filter(|(_, v)| !v.is_empty())
        .map(|(n, v)| (n, f64s(v.iter().copied())))
        .collect();
    cols.push(("drag_coef_up_x", f64s(f.drag_coef_up.iter().map(|p| p.x))));
    cols.push(("drag_coef_up_y", f64s(f.drag_coef_up.iter().map(|p| p.y))));
    cols.push(("magnus_reaction_x_n_m3", f64s(f.magnus_reaction.iter().map(|p| p.x))));
    cols.push(("magnus_reaction_y_n_m3", f64s(f.magnus_reaction.iter().map(|p| p.y))));
    cols
}

/// Writes `ck` as `<dir>/checkpoints/step-<step>/` (atomically: a temporary
/// folder renamed into place) and deletes all but the newest [`KEPT`]. Returns its folder.
pub fn write(dir: &Path, ck: &Checkpoint) -> Result<PathBuf, String> {
    use std::io::Write as _;
    let root = dir.join("checkpoints");
    fs::create_dir_all(&root).map_err(|e| format!("cannot create `{}`: {e}", root.display()))?;
    let name = format!("step-{:012}", ck.manifest.clock.step);
    let fin = root.join(&name);
    let tmp = root.join(format!(".{name}.tmp-{}", std::process::id()));
    let err = |p: &Path, e: &dyn std::fmt::Display| format!("writing checkpoint `{}`: {e}", p.display());
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| err(&tmp, &e))?;
    }
    fs::create_dir_all(&tmp).map_err(|e| err(&tmp, &e))?;
    let meta = format!("format {FORMAT_VERSION}, saltecs {}", env!("CARGO_PKG_VERSION"));
    let mut files: Vec<(&str, Vec<u8>)> = vec![
        ("grains.parquet", parquet_bytes(grain_columns(&ck.store, &ck.pairs), &meta)?),
        ("pairs.parquet", parquet_bytes(pair_columns(&ck.pairs), &meta)?),
    ];
    if let Some(g) = &ck.gas {
        files.push(("gas.parquet", parquet_bytes(gas_columns(g), &meta)?));
        if !g.v_north.is_empty() {
            files.push(("gas_faces.parquet", parquet_bytes(vec![("v_north_m_s", f64s(g.v_north.clone()))], &meta)?));
        }
    }
    let manifest = serde_json::to_vec(&ck.manifest).map_err(|e| err(&tmp, &e))?;
    files.push(("manifest.json", manifest));
    let mut sums = String::from("# crc32 bytes file: every file of this checkpoint, written last\n");
    for (file, bytes) in &files {
        let path = tmp.join(file);
        let mut f = fs::File::create(&path).map_err(|e| err(&path, &e))?;
        f.write_all(bytes).map_err(|e| err(&path, &e))?;
        f.sync_all().map_err(|e| err(&path, &e))?;
        sums += &format!("{:08x} {} {file}\n", crc32fast::hash(bytes), bytes.len());
    }
    let path = tmp.join("checksums.txt");
    let mut f = fs::File::create(&path).map_err(|e| err(&path, &e))?;
    f.write_all(sums.as_bytes()).map_err(|e| err(&path, &e))?;
    f.sync_all().map_err(|e| err(&path, &e))?;
    sync_dir(&tmp);
    if fin.exists() {
        // The same step again (a resumed run that checkpoints where it started): replaced whole.
        let old = root.join(format!(".{name}.old-{}", std::process::id()));
        fs::rename(&fin, &old).map_err(|e| err(&fin, &e))?;
        fs::remove_dir_all(&old).map_err(|e| err(&old, &e))?;
    }
    fs::rename(&tmp, &fin).map_err(|e| err(&fin, &e))?;
    sync_dir(&root);
    prune(&root)?;
    Ok(fin)
}

/// Makes a rename inside `dir` durable (Unix; a no-op elsewhere).
fn sync_dir(dir: &Path) {
    if let Ok(d) = fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// The finished checkpoints in a `checkpoints/` folder, oldest first.
fn listed(root: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = fs::read_dir(root)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_dir() && p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("step-")))
        .collect();
    v.sort();
    v
}

/// Deletes all but the newest [`KEPT`] checkpoints, and temporary folders of
/// writers that died (renamed away first, so that a kill during the deletion
/// leaves no half-deleted folder under a checkpoint's name).
fn prune(root: &Path) -> Result<(), String> {
    let all = listed(root);
    for old in &all[..all.len().saturating_sub(KEPT)] {
        let trash = root.join(format!(".trash-{}", old.file_name().unwrap_or_default().to_string_lossy()));
        fs::rename(old, &trash).map_err(|e| format!("cannot remove old checkpoint `{}`: {e}", old.display()))?;
        let _ = fs::remove_dir_all(&trash);
    }
    let me = std::process::id().to_string();
    for e in fs::read_dir(root).into_iter().flatten().flatten() {
        let n = e.file_name().to_string_lossy().into_owned();
        if n.starts_with('.') && !n.ends_with(&me) {
            let _ = fs::remove_dir_all(e.path());
        }
    }
    Ok(())
}

// ------------------------------------------------------------------ reading

/// Reads and checks the checkpoint in `path`: a checkpoint folder, or a run
/// folder (its newest checkpoint). Every file is checked against
/// `checksums.txt` before it is parsed; the format version must be this build's.
pub fn read(path: &Path) -> Result<(PathBuf, Checkpoint), String> {
    let dir = locate(path)?;
    let files = verify(&dir)?;
    let text = fs::read_to_string(dir.join("manifest.json")).map_err(|e| format!("{}: {e}", dir.display()))?;
    let value: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format!("checkpoint `{}`: manifest.json is not JSON ({e})", dir.display()))?;
    let format = value.get("format").and_then(|v| v.as_str()).unwrap_or("");
    if format != FORMAT {
        return Err(format!("`{}` is not a saltecs checkpoint (manifest.json format `{format}`)", dir.display()));
    }
    let version = value.get("format_version").and_then(|v| v.as_u64()).unwrap_or(0);
    if version != FORMAT_VERSION as u64 {
        let by = value.get("saltecs_version").and_then(|v| v.as_str()).unwrap_or("unknown");
        return Err(format!(
            "checkpoint `{}` has format version {version} (written by saltecs {by}); this saltecs ({}) reads version \
             {FORMAT_VERSION}: resume it with the saltecs that wrote it",
            dir.display(),
            env!("CARGO_PKG_VERSION")
        ));
    }
    let manifest: Manifest = serde_json::from_value(value)
        .map_err(|e| format!("checkpoint `{}`: manifest.json lacks a field or has a wrong one: {e}", dir.display()))?;
    let bad = |what: String| format!("checkpoint `{}`: {what}", dir.display());
    let grains = read_table(&dir.join("grains.parquet"))?;
    let pairs = read_table(&dir.join("pairs.parquet"))?;
    let (store, first, second) = store_from(&grains).map_err(|e| bad(format!("grains.parquet: {e}")))?;
    if store.len() != manifest.grains {
        return Err(bad(format!("grains.parquet has {} grains, manifest.json {}", store.len(), manifest.grains)));
    }
    let pairs = pairs_from(&pairs, first, second).map_err(|e| bad(format!("pairs.parquet: {e}")))?;
    if pairs.i.len() != manifest.pairs {
        return Err(bad(format!("pairs.parquet has {} pairs, manifest.json {}", pairs.i.len(), manifest.pairs)));
    }
    let gas = match &manifest.gas {
        None => None,
        Some(grid) => {
            let cells = read_table(&dir.join("gas.parquet"))?;
            let faces = files.contains_key("gas_faces.parquet").then(|| read_table(&dir.join("gas_faces.parquet")));
            Some(gas_from(grid, &cells, faces.transpose()?.as_ref()).map_err(|e| bad(format!("gas: {e}")))?)
        }
    };
    Ok((dir, Checkpoint { manifest, store, pairs, gas }))
}

/// The checkpoint folder `path` names: itself, or a run folder's newest checkpoint.
fn locate(path: &Path) -> Result<PathBuf, String> {
    if path.join("manifest.json").exists() || path.join("checksums.txt").exists() {
        return Ok(path.to_path_buf());
    }
    let root = path.join("checkpoints");
    if !path.exists() {
        return Err(format!("no checkpoint at `{}`: it does not exist", path.display()));
    }
    match listed(&root).pop() {
        Some(newest) => Ok(newest),
        None if path.join("rank-000").is_dir() => Err(format!(
            "`{}` is a run split over MPI ranks (its checkpoints are in rank-NNN/checkpoints/): resume it under \
             mpirun with as many ranks as wrote it, from a build with the `mpi` feature",
            path.display()
        )),
        None => Err(format!(
            "no checkpoint in `{}`: give a run folder with a `checkpoints/` folder, or a checkpoint folder \
             (one holding manifest.json)",
            path.display()
        )),
    }
}

/// Checks every file against `checksums.txt`; returns the listed files.
fn verify(dir: &Path) -> Result<BTreeMap<String, (u32, u64)>, String> {
    let other = || {
        let root = dir.parent().map(listed).unwrap_or_default();
        let others: Vec<String> = root.iter().filter(|p| *p != dir).map(|p| p.display().to_string()).collect();
        if others.is_empty() {
            String::new()
        } else {
            format!("; resume from the other one with --checkpoint {}", others.join(" or "))
        }
    };
    let sums = fs::read_to_string(dir.join("checksums.txt")).map_err(|_| {
        format!("checkpoint `{}` is incomplete: it has no checksums.txt (written last){}", dir.display(), other())
    })?;
    let mut files = BTreeMap::new();
    for line in sums.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
        let parts: Vec<&str> = line.split_whitespace().collect();
        let parsed = match parts.as_slice() {
            [crc, len, name] => u32::from_str_radix(crc, 16).ok().zip(len.parse::<u64>().ok()).map(|c| (c, *name)),
            _ => None,
        };
        let Some(((crc, len), name)) = parsed else {
            return Err(format!("checkpoint `{}`: checksums.txt is corrupt (line `{line}`){}", dir.display(), other()));
        };
        files.insert(name.to_string(), (crc, len));
    }
    for need in ["manifest.json", "grains.parquet", "pairs.parquet"] {
        if !files.contains_key(need) {
            return Err(format!("checkpoint `{}`: checksums.txt does not list {need}{}", dir.display(), other()));
        }
    }
    for (name, &(crc, len)) in &files {
        let path = dir.join(name);
        let bytes = fs::read(&path)
            .map_err(|e| format!("checkpoint `{}`: cannot read {name}: {e}{}", dir.display(), other()))?;
        if bytes.len() as u64 != len {
            return Err(format!(
                "checkpoint `{}` is truncated: {name} has {} bytes, checksums.txt says {len}{}",
                dir.display(),
                bytes.len(),
                other()
            ));
        }
        let got = crc32fast::hash(&bytes);
        if got != crc {
            return Err(format!(
                "checkpoint `{}` is corrupt: {name} has CRC-32 {got:08x}, checksums.txt says {crc:08x}{}",
                dir.display(),
                other()
            ));
        }
    }
    Ok(files)
}

fn read_table(path: &Path) -> Result<RecordBatch, String> {
    let err = |e: &dyn std::fmt::Display| format!("checkpoint file `{}`: {e}", path.display());
    let file = fs::File::open(path).map_err(|e| err(&e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| err(&e))?;
    let schema = reader.schema().clone();
    let batches: Vec<RecordBatch> =
        reader.build().map_err(|e| err(&e))?.collect::<Result<_, _>>().map_err(|e| err(&e))?;
    arrow::compute::concat_batches(&schema, &batches).map_err(|e| err(&e))
}

fn col_f64(b: &RecordBatch, name: &str) -> Result<Vec<f64>, String> {
    let c = b.column_by_name(name).ok_or_else(|| format!("no column `{name}`"))?;
    let a = c.as_any().downcast_ref::<Float64Array>().ok_or_else(|| format!("column `{name}` is not Float64"))?;
    Ok(a.values().to_vec())
}

fn col_u32(b: &RecordBatch, name: &str) -> Result<Vec<u32>, String> {
    let c = b.column_by_name(name).ok_or_else(|| format!("no column `{name}`"))?;
    let a = c.as_any().downcast_ref::<UInt32Array>().ok_or_else(|| format!("column `{name}` is not UInt32"))?;
    Ok(a.values().to_vec())
}

fn vec2(x: Vec<f64>, y: Vec<f64>) -> Vec<DVec2> {
    x.into_iter().zip(y).map(|(x, y)| DVec2::new(x, y)).collect()
}

/// The store, and the pair list's offsets by first and second grain (without their last entries).
fn store_from(b: &RecordBatch) -> Result<(GrainStore, Vec<u32>, Vec<u32>), String> {
    let xy = |x: &str, y: &str| -> Result<Vec<DVec2>, String> { Ok(vec2(col_f64(b, x)?, col_f64(b, y)?)) };
    let has = |n: &str| b.column_by_name(n).is_some();
    let store = GrainStore {
        entity: Vec::new(),
        id: col_u32(b, "grain_id")?,
        pos: xy("x_m", "y_m")?,
        vel: xy("u_m_s", "v_m_s")?,
        omega: col_f64(b, "omega_rad_s")?,
        radius: col_f64(b, "radius_m")?,
        inv_mass: col_f64(b, "inv_mass_1_kg")?,
        inv_inertia: col_f64(b, "inv_inertia_1_kg_m2")?,
        mass: col_f64(b, "mass_kg")?,
        force: xy("force_x_n", "force_y_n")?,
        torque: col_f64(b, "torque_n_m")?,
        wall_shear: col_f64(b, "wall_shear_m")?,
        contacts: col_u32(b, "contacts")?.into_iter().map(|c| c.min(u16::MAX as u32) as u16).collect(),
        pos_at_build: xy("x_at_build_m", "y_at_build_m")?,
        inv_reach2: col_f64(b, "inv_reach2_1_m2")?,
        fluid_force: if has("fluid_force_x_n") { xy("fluid_force_x_n", "fluid_force_y_n")? } else { Vec::new() },
        fluid_torque: if has("fluid_torque_n_m") { col_f64(b, "fluid_torque_n_m")? } else { Vec::new() },
        ghost: if has("ghost") { col_u32(b, "ghost")?.into_iter().map(|g| g != 0).collect() } else { Vec::new() },
        // Found again at the next build; until then the wall pass looks at every grain (the same numbers).
        wall_reach_end: None,
    };
    let (first, second) =
        if has("pair_first") { (col_u32(b, "pair_first")?, col_u32(b, "pair_second")?) } else { (vec![], vec![]) };
    let mut ids = store.id.clone();
    ids.sort_unstable();
    if ids.windows(2).any(|w| w[0] == w[1]) {
        return Err("a grain id appears twice".into());
    }
    Ok((store, first, second))
}

fn pairs_from(b: &RecordBatch, mut first: Vec<u32>, mut second: Vec<u32>) -> Result<PairParts, String> {
    let i = col_u32(b, "i")?;
    let np = i.len() as u32;
    if !first.is_empty() {
        first.push(np);
        second.push(np);
    }
    let parts = PairParts {
        j: col_u32(b, "j")?,
        shear: col_f64(b, "shear_m")?,
        force: col_f64(b, "fx_n")?
            .into_iter()
            .zip(col_f64(b, "fy_n")?)
            .zip(col_f64(b, "ft_n")?)
            .map(|((x, y), ft)| PairForce { f: DVec2::new(x, y), ft })
            .collect(),
        second_pairs: col_u32(b, "second_pairs")?,
        first,
        second,
        i,
    };
    // The kernels index grains by the list without bounds checks: a list that
    // fails its check must not be made (a corrupt file that passed its CRC, say).
    parts.check().map_err(|e| format!("the pair list is not well formed: {e}"))?;
    Ok(parts)
}

fn gas_from(grid: &GasGrid, cells: &RecordBatch, faces: Option<&RecordBatch>) -> Result<GasField, String> {
    let mut f = GasField {
        nx: grid.nx,
        ny: grid.ny,
        dx_m: grid.dx_m,
        dy_m: grid.dy_m,
        bed_surface_m: grid.bed_surface_m,
        ..Default::default()
    };
    let n = grid.nx * grid.ny;
    if cells.num_rows() != n {
        return Err(format!("gas.parquet has {} cells for a {} x {} grid", cells.num_rows(), grid.nx, grid.ny));
    }
    for (name, v) in gas_scalar_arrays_mut(&mut f) {
        if cells.column_by_name(name).is_some() {
            *v = col_f64(cells, name)?;
        }
    }
    f.drag_coef_up = vec2(col_f64(cells, "drag_coef_up_x")?, col_f64(cells, "drag_coef_up_y")?);
    f.magnus_reaction = vec2(col_f64(cells, "magnus_reaction_x_n_m3")?, col_f64(cells, "magnus_reaction_y_n_m3")?);
    if let Some(faces) = faces {
        f.v_north = col_f64(faces, "v_north_m_s")?;
    }
    Ok(f)
}

/// Which of a gas field's arrays are in use, and how long: two fields of the
/// same model and grid have the same shape.
pub fn gas_shape(f: &GasField) -> Vec<(&'static str, usize)> {
    let mut v: Vec<(&'static str, usize)> = gas_scalar_arrays(f).iter().map(|(n, a)| (*n, a.len())).collect();
    v.push(("drag_coef_up", f.drag_coef_up.len()));
    v.push(("magnus_reaction", f.magnus_reaction.len()));
    v.push(("v_north_m_s", f.v_north.len()));
    v.push(("nx", f.nx));
    v.push(("ny", f.ny));
    v
}

// ------------------------------------------------------------------ scenes

/// Every field where two scenes differ, as `(path, a, b)` with the values as
/// compact JSON, in the order of the scenario file.
pub fn differences(a: &scenario_types::Scenario, b: &scenario_types::Scenario) -> Vec<(String, String, String)> {
    let (va, vb) = (serde_json::to_value(a).unwrap_or_default(), serde_json::to_value(b).unwrap_or_default());
    let mut out = Vec::new();
    diff_values("", &va, &vb, &mut out);
    out
}

use saltecs_components::scenario as scenario_types;

fn diff_values(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<(String, String, String)>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(ma), Value::Object(mb)) => {
            // serde_json's map is sorted by key: the scenario file's order is the struct's.
            let keys: Vec<&String> = ma.keys().chain(mb.keys().filter(|k| !ma.contains_key(*k))).collect();
            for k in keys {
                let p = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                let null = Value::Null;
                diff_values(&p, ma.get(k).unwrap_or(&null), mb.get(k).unwrap_or(&null), out);
            }
        }
        _ if a != b => out.push((path.to_string(), a.to_string(), b.to_string())),
        _ => {}
    }
}

/// The scene of a checkpoint (its effective scenario, parsed).
pub fn scene_of(ck: &Checkpoint) -> Result<scenario_types::Scenario, String> {
    crate::scenario::parse(&ck.manifest.scenario_ron, "manifest.json scenario_ron").map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    #[test]
    fn manifest_floats_read_back_to_the_same_bits() {
        // Values whose shortest decimal needs all 17 digits, and subnormals.
        let xs = [0.1 + 0.2, 1.0 / 3.0, 2.0e-6 * 12345.0, f64::MIN_POSITIVE / 3.0, 6.02214076e23, -0.0];
        let text = serde_json::to_string(&xs.to_vec()).unwrap();
        let back: Vec<f64> = serde_json::from_str(&text).unwrap();
        for (a, b) in xs.iter().zip(&back) {
            assert_eq!(a.to_bits(), b.to_bits(), "{a:e} read back as {b:e} from {text}");
        }
    }
}
