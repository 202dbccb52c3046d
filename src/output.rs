//! Output: the run folder, Parquet tables written as parts, and the time series.
//!
//! A table is a folder of `part-00000.parquet`, `part-00001.parquet`, ...; each
//! part is written under a temporary name and renamed once complete, so a run
//! killed at any moment leaves every finished part readable and no broken file
//! under a final name.

use std::fs;
use std::path::{Path, PathBuf};

use arrow::array::RecordBatch;
use arrow::datatypes::SchemaRef;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;

/// Writes `bytes` to `path` so that a reader (or a run killed half-way)
/// sees the old file or the new one, never a part: a temporary name in the
/// same folder, flushed to disk, then renamed over `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    use std::io::Write as _;
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let err = |e: std::io::Error| format!("cannot write `{}`: {e}", path.display());
    let mut f = fs::File::create(&tmp).map_err(err)?;
    f.write_all(bytes).map_err(err)?;
    f.sync_all().map_err(err)?;
    fs::rename(&tmp, path).map_err(err)
}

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
    /// The checkpoint a branch started from (`saltecs.branched_from`), if any.
    pub branched_from: Option<String>,
}

/// Writes record batches of one schema as numbered Parquet parts in a folder.
pub struct TableWriter {
    dir: PathBuf,
    schema: SchemaRef,
    props: WriterProperties,
    /// `part-`, or `part-r<rank>-` for an MPI rank's parts.
    prefix: String,
    next_part: u32,
    rows: u64,
}

impl TableWriter {
    /// A writer into `dir`; `rank`: the MPI rank whose parts these are
    /// (`part-r003-00012.parquet`), so that the ranks of a split run write
    /// one dataset; `None`: `part-00012.parquet`.
    pub fn new(
        dir: PathBuf,
        schema: SchemaRef,
        meta: &RunMetadata,
        rank: Option<usize>,
    ) -> Result<TableWriter, String> {
        fs::create_dir_all(&dir).map_err(|e| format!("cannot create `{}`: {e}", dir.display()))?;
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).expect("zstd level 3 exists")))
            .set_max_row_group_row_count(Some(128 * 1024))
            .set_key_value_metadata(Some(vec![
                KeyValue::new("saltecs.version".into(), env!("CARGO_PKG_VERSION").to_string()),
                KeyValue::new("saltecs.seed".into(), meta.seed.to_string()),
                KeyValue::new("saltecs.scenario".into(), meta.scenario_ron.clone()),
                KeyValue::new("saltecs.branched_from".into(), meta.branched_from.clone().unwrap_or_default()),
            ]))
            .build();
        let prefix = rank.map_or("part-".to_string(), |r| format!("part-r{r:03}-"));
        Ok(TableWriter { dir, schema, props, prefix, next_part: 0, rows: 0 })
    }

    pub fn schema(&self) -> SchemaRef {
        self.schema.clone()
    }

    /// Writes one complete part (temporary name, then rename).
    pub fn write_part(&mut self, batch: &RecordBatch) -> Result<(), String> {
        if batch.num_rows() == 0 {
            return Ok(());
        }
        let name = format!("{}{:05}.parquet", self.prefix, self.next_part);
        let tmp = self.dir.join(format!(".{name}.tmp"));
        let fin = self.dir.join(&name);
        let err = |e: &dyn std::fmt::Display| format!("writing `{}`: {e}", fin.display());
        let file = fs::File::create(&tmp).map_err(|e| err(&e))?;
        let mut w = ArrowWriter::try_new(file, self.schema.clone(), Some(self.props.clone())).map_err(|e| err(&e))?;
        w.write(batch).map_err(|e| err(&e))?;
        #[cfg(debug_assertions)]
        if test_pause_on() {
            w.flush().map_err(|e| err(&e))?;
            w.sync().map_err(|e| err(&e))?;
            test_pause("half-written", &tmp);
        }
        let file = w.into_inner().map_err(|e| err(&e))?;
        file.sync_all().map_err(|e| err(&e))?;
        #[cfg(debug_assertions)]
        if test_pause_on() {
            test_pause("complete", &tmp);
        }
        fs::rename(&tmp, &fin).map_err(|e| err(&e))?;
        self.next_part += 1;
        self.rows += batch.num_rows() as u64;
        Ok(())
    }

    /// Continues a table that a checkpoint left with `next_part` parts and
    /// `rows` rows: the parts after them (rows sampled after the checkpoint
    /// by the run that went on) and any temporary part are deleted, so that
    /// every row is written once.
    pub fn continue_at(&mut self, next_part: u32, rows: u64) {
        for e in fs::read_dir(&self.dir).into_iter().flatten().flatten() {
            let n = e.file_name().to_string_lossy().into_owned();
            let later = n
                .strip_prefix(&self.prefix)
                .and_then(|r| r.strip_suffix(".parquet"))
                .and_then(|k| k.parse::<u32>().ok())
                .is_some_and(|k| k >= next_part);
            if later || (n.starts_with(&format!(".{}", self.prefix)) && n.ends_with(".tmp")) {
                let _ = fs::remove_file(e.path());
            }
        }
        self.next_part = next_part;
        self.rows = rows;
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

/// A pause point inside `write_part`, only so that tests/cli.rs can SIGKILL a
/// run inside a write (a kill at a random moment seldom lands in one).
/// Debug builds only: release builds compile none of it. With the environment
/// variable `SALTECS_TEST_PAUSE_IN_WRITE` set, every part stops twice, once
/// half-written (its row groups on disk, no footer) and once complete but not
/// yet renamed; each stop prints `test pause: STAGE PATH` on stderr and waits
/// for a line on stdin (or its end), so the test chooses the stop it kills at.
#[cfg(debug_assertions)]
fn test_pause_on() -> bool {
    std::env::var_os("SALTECS_TEST_PAUSE_IN_WRITE").is_some()
}

#[cfg(debug_assertions)]
fn test_pause(stage: &str, path: &Path) {
    eprintln!("test pause: {stage} {}", path.display());
    let _ = std::io::stdin().read_line(&mut String::new());
}

#[cfg(test)]
mod atomic_tests {
    use super::*;

    #[test]
    fn write_atomic_replaces_the_file_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("saltecs-atomic-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.json");
        write_atomic(&path, b"{\"a\": 1}").unwrap();
        write_atomic(&path, b"{\"a\": 2}").unwrap();
        assert_eq!(fs::read_to_string(&path).unwrap(), "{\"a\": 2}");
        let names: Vec<_> = fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, vec![std::ffi::OsString::from("run.json")], "a temporary was left: {names:?}");
        fs::remove_dir_all(&dir).unwrap();
    }
}
