//! The command line: runs, output folders, overrides, check.

use std::path::PathBuf;
use std::process::Command;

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

#[test]
fn a_killed_run_leaves_every_finished_part_readable() {
    let out = temp_out("killed");
    let mut child = saltecs()
        .args([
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
        .arg(&out)
        .spawn()
        .unwrap();
    // Kill it at some moment after a few flushes, without warning (SIGKILL).
    std::thread::sleep(std::time::Duration::from_millis(2500));
    child.kill().unwrap();
    child.wait().unwrap();
    let mut parts = 0;
    for table in ["events", "probes", "profiles", "timeseries"] {
        for e in std::fs::read_dir(out.join(table)).unwrap() {
            let path = e.unwrap().path();
            let name = path.file_name().unwrap().to_str().unwrap().to_string();
            if name.starts_with('.') {
                assert!(name.ends_with(".tmp"), "only temporary parts are hidden: {name}");
                continue;
            }
            assert!(name.starts_with("part-") && name.ends_with(".parquet"), "stray file {name}");
            let f = std::fs::File::open(&path).unwrap();
            let rows: usize = ParquetRecordBatchReaderBuilder::try_new(f)
                .unwrap_or_else(|e| panic!("{name} unreadable: {e}"))
                .build()
                .unwrap()
                .map(|b| b.unwrap().num_rows())
                .sum();
            assert!(rows > 0, "{table}/{name} is empty");
            parts += 1;
        }
    }
    assert!(parts >= 4, "flushes every 0.2 s left parts behind ({parts})");
    assert!(!out.join("run.json").exists(), "a killed run has no summary");
    std::fs::remove_dir_all(&out).unwrap();
}
