//! A user's own `saltecs` (`examples/user_main.rs`: one probe and a 3-line
//! `main` over `saltecs::App`) has the whole command line, and its probe
//! writes its table in every run it makes: `scenario`, `resume`, `sweep`
//! (whose variants are runs of the same binary); `report` and `check` work on them. Its table is
//! checked row for row against the built-in time series' airborne count
//! (the same rule, computed by other code over the same grains).

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{f64s, read_table_parts};
use saltecs::arrow::array::AsArray;
use saltecs::arrow::datatypes::UInt64Type;

/// The example binary, which `cargo test` builds beside the test binaries.
fn user_main() -> Command {
    let exe = std::env::current_exe().unwrap();
    let examples = exe.parent().unwrap().parent().unwrap().join("examples");
    let mut c = Command::new(examples.join(format!("user_main{}", std::env::consts::EXE_SUFFIX)));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn temp_out(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("saltecs-user-main-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A small quick scene: 400 grains, column gas (cheap), plus `extra`.
fn small(extra: &[&str]) -> Vec<String> {
    let mut v: Vec<String> = ["quick", "--set", "grains.bed_count=400", "--set", "grains.bed_csv=none"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    v.extend(["--set", "physics.gas=Column", "--set", "domain.width_m=0.02"].iter().map(|s| s.to_string()));
    v.extend(extra.iter().map(|s| s.to_string()));
    v
}

fn ok(c: &mut Command) -> String {
    let o = c.output().expect("the example binary runs (cargo test builds it)");
    let (out, err) = (String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{c:?} failed:\n{out}\n{err}");
    out.into_owned()
}

fn u64s(batches: &[saltecs::arrow::array::RecordBatch], col: &str) -> Vec<u64> {
    batches.iter().flat_map(|b| b.column_by_name(col).unwrap().as_primitive::<UInt64Type>().values().to_vec()).collect()
}

/// The user's table equals the time series' airborne count, sample for sample.
fn assert_matches_timeseries(run: &Path) {
    let (mine, series) = (read_table_parts(&run.join("lofted")), read_table_parts(&run.join("timeseries")));
    let (t, n) = (f64s(&mine, "time_s"), u64s(&mine, "lofted"));
    let (ts, airborne) = (f64s(&series, "time_s"), u64s(&series, "airborne"));
    assert!(!t.is_empty(), "the user's table has rows");
    assert!(t.windows(2).all(|w| w[0] < w[1]), "each sample once, in order");
    assert_eq!(t, ts, "one row per sample, at the same instants");
    assert_eq!(n, airborne, "the same grains counted");
    assert!(n.iter().any(|&n| n > 0), "grains fly in the scene: the comparison can fail");
}

#[test]
fn a_user_binary_runs_scenario_resume_sweep_report_and_check_with_its_probe() {
    // scenario, then resume with a longer duration: the table continues, each sample once.
    let run = temp_out("run");
    let mut args = vec!["scenario".to_string()];
    args.extend(small(&["--duration", "0.03", "--threads", "1", "--quiet", "--out"]));
    args.push(run.display().to_string());
    ok(user_main().args(&args));
    assert_matches_timeseries(&run);
    let before = f64s(&read_table_parts(&run.join("lofted")), "time_s").len();
    ok(user_main().args(["resume", run.to_str().unwrap(), "--duration", "0.05", "--threads", "1", "--quiet"]));
    assert_matches_timeseries(&run);
    let after = f64s(&read_table_parts(&run.join("lofted")), "time_s").len();
    assert!(after > before, "the resumed run added rows: {before} -> {after}");

    // sweep: every variant is a run of the user's binary, with its table.
    let sweep = temp_out("sweep");
    let mut args = vec!["sweep".to_string()];
    args.extend(small(&["--duration", "0.02", "--vary", "contact.friction_coefficient=0.3,0.5", "--jobs", "2"]));
    args.extend(["--out".to_string(), sweep.display().to_string()]);
    ok(user_main().args(&args));
    for v in ["v00_friction_coefficient=0.3", "v01_friction_coefficient=0.5"] {
        assert_matches_timeseries(&sweep.join(v));
    }

    // report reads the run it made.
    let printed = ok(user_main().args(["report", run.to_str().unwrap()]));
    assert!(printed.contains("fits"), "{printed}");
    assert!(run.join("report/report.md").exists());

    // check names the user's table.
    let mut args = vec!["check".to_string()];
    args.extend(small(&[]));
    let printed = ok(user_main().args(&args));
    assert!(printed.contains("user table `lofted`"), "{printed}");
    for d in [run, sweep] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
