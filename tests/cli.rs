//! The command line: runs, output folders, overrides, check.

use std::io::{BufRead, BufReader, Write};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::reader::{FileReader, SerializedFileReader};

fn saltecs() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_saltecs"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn temp_out(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("saltecs-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn scenario_run_writes_readable_parquet_and_never_clobbers_without_force() {
    let out = temp_out("run");
    let args = |extra: &[&str]| {
        let mut a: Vec<String> = [
            "scenario",
            "quick",
            "--set",
            "grains.bed_count=300",
            "--set",
            "grains.bed_csv=none",
            "--set",
            "grains.seed=5",
            "--duration",
            "0.004",
            "--quiet",
            "--out",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        a.push(out.display().to_string());
        a.extend(extra.iter().map(|s| s.to_string()));
        a
    };
    let first = saltecs().args(args(&[])).output().unwrap();
    assert!(first.status.success(), "first run failed: {}", String::from_utf8_lossy(&first.stderr));
    let stdout = String::from_utf8_lossy(&first.stdout);
    assert!(stdout.contains("particle-steps/s") && stdout.contains("contacts"), "summary and phase table: {stdout}");

    // The effective scene is recorded, with the overrides.
    let scene = std::fs::read_to_string(out.join("scenario.ron")).unwrap();
    assert!(scene.contains("bed_count: 300") && scene.contains("duration_s: 0.004"), "{scene}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(summary["grains"], 330);
    assert_eq!(summary["particle_steps"], 2000);

    // The time series: one row per 1 ms sample from t = 0 (5 rows), zstd, scenario in the metadata.
    let part = out.join("timeseries/part-00000.parquet");
    let file = std::fs::File::open(&part).unwrap();
    let reader = SerializedFileReader::new(file.try_clone().unwrap()).unwrap();
    let kv = reader.metadata().file_metadata().key_value_metadata().unwrap();
    let scen = kv.iter().find(|k| k.key == "saltecs.scenario").and_then(|k| k.value.clone()).unwrap();
    assert!(scen.contains("bed_count: 300"));
    assert!(kv.iter().any(|k| k.key == "saltecs.seed" && k.value.as_deref() == Some("5")));
    let batches: Vec<_> =
        ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap().map(|b| b.unwrap()).collect();
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    assert_eq!(rows, 5, "samples at 0, 1, 2, 3, 4 ms");
    let schema = batches[0].schema();
    for col in ["time_s", "step", "kinetic_energy_j", "max_overlap_frac_dp", "contacts", "airborne"] {
        assert!(schema.field_with_name(col).is_ok(), "column {col}");
    }
    // No temporary part is left behind.
    for e in std::fs::read_dir(out.join("timeseries")).unwrap() {
        let name = e.unwrap().file_name().into_string().unwrap();
        assert!(name.starts_with("part-") && name.ends_with(".parquet"), "stray file {name}");
    }

    // A second run into the same folder is refused and leaves it untouched.
    let before = std::fs::read(&part).unwrap();
    let second = saltecs().args(args(&[])).output().unwrap();
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains("already exists") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read(&part).unwrap(), before);
    // With --force it runs, and the same seed gives the same numbers.
    let third = saltecs().args(args(&["--force"])).output().unwrap();
    assert!(third.status.success(), "{}", String::from_utf8_lossy(&third.stderr));
    let s1: serde_json::Value = summary;
    let s3: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert_eq!(s1["pair_list_builds"], s3["pair_list_builds"]);
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn check_prints_the_derived_numbers() {
    let o = saltecs().args(["check", "case1"]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let s = String::from_utf8_lossy(&o.stdout);
    for want in
        ["4.9864e-8 kg", "0.6937", "0.5941", "1.8113e-5 s (9.1 steps)", "1.2808e-5 s (6.4 steps)", "3.6227e-6 s"]
    {
        assert!(s.contains(want), "missing `{want}` in:\n{s}");
    }
    let o = saltecs().args(["check", "case1", "--set", "time.particle_step_s=4e-6"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("Eq. (19) limit"));
    let o = saltecs()
        .args(["check", "case1", "--set", "time.particle_step_s=4e-6", "--allow-large-step"])
        .output()
        .unwrap();
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("warning"));
}

/// The run that the kill tests interrupt: 100 s simulated (it never ends by
/// itself in a test), parts flushed every 0.2 s of wall time.
fn long_run(out: &Path) -> Command {
    let mut c = saltecs();
    c.args([
        "scenario",
        "quick",
        "--set",
        "physics.gas=Column",
        "--set",
        "output.flush_interval_s=0.2",
        "--duration",
        "100",
        "--quiet",
        "--out",
    ])
    .arg(out)
    .stdin(Stdio::null())
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    c
}

/// What a killed run left in `out`: every file under a final name
/// (`part-NNNNN.parquet`) of every table is a readable Parquet file holding
/// exactly the rows its footer claims, the parts of a table are numbered from 0
/// without a gap, and the only other file a table may hold is one temporary part
/// (`.part-NNNNN.parquet.tmp`), numbered next. There is no run.json: it is
/// written once the run has ended, so its absence is what marks a folder as an
/// unfinished run. Returns the finished parts and the temporary ones.
fn check_killed_run(out: &Path, what: &str) -> (usize, usize) {
    let (mut finished, mut temporary) = (0, 0);
    for table in ["events", "probes", "profiles", "timeseries"] {
        let entries = match std::fs::read_dir(out.join(table)) {
            Ok(d) => d,
            // Killed before the run created this table.
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(e) => panic!("{what}: {table}: {e}"),
        };
        let mut names: Vec<String> = entries.map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        names.sort();
        let mut parts = 0;
        let mut tmp = Vec::new();
        for name in names {
            if name.starts_with('.') {
                tmp.push(name);
                continue;
            }
            assert_eq!(name, format!("part-{parts:05}.parquet"), "{what}: stray file or gap in {table}/");
            let f = std::fs::File::open(out.join(table).join(&name)).unwrap();
            let reader = ParquetRecordBatchReaderBuilder::try_new(f)
                .unwrap_or_else(|e| panic!("{what}: {table}/{name} is unreadable: {e}"));
            let claimed = reader.metadata().file_metadata().num_rows();
            let rows: usize = reader
                .build()
                .unwrap()
                .map(|b| b.unwrap_or_else(|e| panic!("{what}: {table}/{name} does not decode: {e}")).num_rows())
                .sum();
            assert_eq!(rows as i64, claimed, "{what}: {table}/{name} decodes other rows than its footer claims");
            assert!(rows > 0, "{what}: {table}/{name} is empty");
            parts += 1;
        }
        assert!(
            tmp.is_empty() || tmp == [format!(".part-{parts:05}.parquet.tmp")],
            "{what}: besides {parts} parts, {table}/ holds {tmp:?} (only the next part's temporary file may be there)"
        );
        finished += parts;
        temporary += tmp.len();
    }
    assert!(!out.join("run.json").exists(), "{what}: a killed run has no run.json");
    (finished, temporary)
}

/// Kills `child` with SIGKILL, which no process can catch.
fn sigkill(child: &mut Child, what: &str) {
    child.kill().unwrap();
    let status = child.wait().unwrap();
    if status.signal() != Some(9) {
        let mut err = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = std::io::Read::read_to_string(&mut e, &mut err);
        }
        panic!("{what}: the run ended by itself ({status}) before it was killed:\n{err}");
    }
}

/// Runs `long_run` with the pause points of `TableWriter::write_part` on (debug
/// builds only; see src/output.rs), lets it go on at every stop until the
/// `nth` stop at `stage`, and SIGKILLs it there. Returns the file that was being
/// written.
fn kill_at_pause(out: &Path, stage: &str, nth: usize) -> PathBuf {
    let mut child = long_run(out).env("SALTECS_TEST_PAUSE_IN_WRITE", "1").stdin(Stdio::piped()).spawn().unwrap();
    let mut stdin = child.stdin.take().unwrap();
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let (mut seen, mut log) = (0, String::new());
    let path = loop {
        let mut line = String::new();
        if stderr.read_line(&mut line).unwrap() == 0 {
            break None;
        }
        log += &line;
        let Some(stop) = line.trim_end().strip_prefix("test pause: ") else { continue };
        let (at, path) = stop.split_once(' ').unwrap();
        if at == stage {
            seen += 1;
            if seen == nth {
                break Some(PathBuf::from(path));
            }
        }
        stdin.write_all(b"\n").unwrap();
    };
    let what = match path {
        Some(_) => format!("kill at `{stage}`"),
        None => format!("the run's stop number {nth} at `{stage}` never came; its stderr:\n{log}"),
    };
    sigkill(&mut child, &what);
    path.unwrap_or_else(|| panic!("{what}"))
}

/// A SplitMix64 step: the random kill moments, from a printed seed.
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[test]
fn a_killed_run_leaves_every_finished_part_readable() {
    // A kill inside a write, made certain by the pause points: with the part
    // half-written (row groups, no footer), then complete but not yet renamed.
    // The five parts before it were finished, and only they have final names.
    // The pause points exist only with debug assertions (the dev and test
    // profiles the README's `cargo test` uses); a `--release` test binary
    // and the saltecs it runs have none, and would wait for them forever.
    let stages: &[&str] = if cfg!(debug_assertions) { &["half-written", "complete"] } else { &[] };
    for &stage in stages {
        let out = temp_out(&format!("killed-{stage}"));
        let what = format!("killed at the 6th `{stage}` stop");
        let path = kill_at_pause(&out, stage, 6);
        let (finished, temporary) = check_killed_run(&out, &what);
        assert_eq!((finished, temporary), (5, 1), "{what}: finished and temporary parts");
        let name = path.file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with(".part-") && name.ends_with(".parquet.tmp"), "{what}: it wrote {name}");
        let file = std::fs::File::open(&path).unwrap();
        assert!(file.metadata().unwrap().len() > 0, "{what}: {name} holds no bytes");
        let readable = ParquetRecordBatchReaderBuilder::try_new(file).is_ok();
        assert_eq!(readable, stage == "complete", "{what}: {name} readable");
        std::fs::remove_dir_all(&out).unwrap();
    }

    // Kills at random moments of a run, from startup to several flushes in:
    // nothing they leave may be broken either. SALTECS_TEST_SEED=N replays a seed.
    let seed = std::env::var("SALTECS_TEST_SEED").ok().map(|s| s.parse().unwrap()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
    });
    println!("random kills: SALTECS_TEST_SEED={seed}");
    let mut rng = seed;
    let (mut finished, mut inside_write) = (0, 0);
    for k in 0..5 {
        let ms = splitmix(&mut rng) % 3000;
        let out = temp_out(&format!("killed-{k}"));
        let what = format!("random kill {k} after {ms} ms (SALTECS_TEST_SEED={seed})");
        let mut child = long_run(&out).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(ms));
        sigkill(&mut child, &what);
        let (parts, temporary) = check_killed_run(&out, &what);
        println!("{what}: {parts} finished parts, {temporary} temporary");
        finished += parts;
        inside_write += (temporary > 0) as usize;
        let _ = std::fs::remove_dir_all(&out);
    }
    println!("random kills: {finished} finished parts in all; {inside_write} of 5 landed inside a write");
}
