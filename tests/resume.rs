//! Checkpoints, resume and branch, through the command line: a run killed
//! with SIGKILL at random moments and resumed each time writes the tables of
//! the uninterrupted run, row for row, and ends in the same state, bit for
//! bit; a damaged checkpoint or one of another scene is refused with what
//! is wrong, touching nothing; a branch keeps the grains and refuses another box.
//!
//! `SALTECS_KILLS=20 cargo test --release --test resume` kills 20 times
//! (`bench/kill_resume.sh`); the default, 3, is what CI runs. The kill times
//! come from `SALTECS_KILL_SEED` (default: the clock), printed for a rerun;
//! `SALTECS_KILL_SETS="a=1;b=2"` adds `--set` overrides to the killed scene.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use saltecs::arrow::array::{Array, ArrayRef, RecordBatch};
use saltecs::arrow::datatypes::DataType;

fn saltecs() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_saltecs"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn temp_out(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("saltecs-resume-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `saltecs scenario quick` into `out` with checkpoints every 0.2 s and parts every 0.1 s of wall time.
fn quick(out: &Path, duration_s: f64, extra: &[&str]) -> Command {
    let mut c = saltecs();
    c.args(["scenario", "quick", "--quiet", "--threads", "2", "--duration", &duration_s.to_string()]);
    c.args(["--set", "output.checkpoint_interval_s=0.2", "--set", "output.flush_interval_s=0.1"]);
    c.args(extra).arg("--out").arg(out);
    c
}

fn run_ok(mut c: Command) -> String {
    let o = c.output().unwrap();
    assert!(o.status.success(), "{c:?} failed: {}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn run_err(mut c: Command) -> String {
    let o = c.output().unwrap();
    assert!(!o.status.success(), "{c:?} should have been refused");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn resume(out: &Path) -> Command {
    let mut c = saltecs();
    c.args(["resume", "--quiet", "--threads", "2"]).arg(out);
    c
}

/// A column with dictionary strings as plain strings: two runs that split
/// their rows into parts differently encode the same strings differently.
fn plain(a: &ArrayRef) -> ArrayRef {
    match a.data_type() {
        DataType::Dictionary(_, _) => saltecs::arrow::compute::cast(a, &DataType::Utf8).unwrap(),
        _ => a.clone(),
    }
}

/// Every row of a table, its parts in order, as one batch without the wall-clock column.
fn whole_table(run: &Path, table: &str) -> RecordBatch {
    let parts = common::read_table_parts(&run.join(table));
    assert!(!parts.is_empty(), "{} has no rows", run.join(table).display());
    let b = saltecs::arrow::compute::concat_batches(&parts[0].schema(), &parts).unwrap();
    let keep: Vec<usize> =
        (0..b.num_columns()).filter(|&i| b.schema().field(i).name() != "particle_steps_per_s").collect();
    b.project(&keep).unwrap()
}

/// The tables of two runs, row for row.
fn assert_same_tables(a: &Path, b: &Path) {
    for table in ["events", "probes", "profiles", "timeseries"] {
        let (ta, tb) = (whole_table(a, table), whole_table(b, table));
        assert_eq!(ta.num_rows(), tb.num_rows(), "{table}: rows");
        for (i, f) in ta.schema().fields().iter().enumerate() {
            let (ca, cb) = (plain(ta.column(i)), plain(tb.column(i)));
            if ca.as_ref() != cb.as_ref() {
                let row = (0..ca.len()).find(|&r| ca.slice(r, 1).as_ref() != cb.slice(r, 1).as_ref()).unwrap();
                panic!("{table}: column {} first differs at row {row}", f.name());
            }
        }
    }
}

/// The newest checkpoint folder of a run.
fn newest_checkpoint(run: &Path) -> PathBuf {
    let mut v: Vec<PathBuf> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("step-"))
        .collect();
    v.sort();
    v.pop().unwrap()
}

/// The state files of two checkpoints, byte for byte (grains, pairs, gas).
fn assert_same_state(a: &Path, b: &Path) {
    for f in ["grains.parquet", "pairs.parquet", "gas.parquet", "gas_faces.parquet"] {
        let (x, y) = (std::fs::read(a.join(f)).ok(), std::fs::read(b.join(f)).ok());
        assert!(x == y, "{f} of {} and {} differ (or one lacks it)", a.display(), b.display());
        assert!(x.is_some() || f.starts_with("gas"), "no {f} in {}", a.display());
    }
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Part files and sizes of every table: what a refused resume must leave as it was.
fn table_files(run: &Path) -> Vec<(String, u64)> {
    let mut v = Vec::new();
    for t in ["events", "probes", "profiles", "timeseries"] {
        for e in std::fs::read_dir(run.join(t)).unwrap() {
            let e = e.unwrap();
            v.push((format!("{t}/{}", e.file_name().to_string_lossy()), e.metadata().unwrap().len()));
        }
    }
    v.sort();
    v
}

#[test]
fn a_run_killed_at_random_moments_and_resumed_writes_the_uninterrupted_tables() {
    let kills: u32 = std::env::var("SALTECS_KILLS").ok().and_then(|v| v.parse().ok()).unwrap_or(3);
    let seed: u64 = std::env::var("SALTECS_KILL_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or_else(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos() as u64
    });
    let sets: Vec<String> = std::env::var("SALTECS_KILL_SETS")
        .map(|v| v.split(';').filter(|s| !s.is_empty()).flat_map(|s| ["--set".to_string(), s.to_string()]).collect())
        .unwrap_or_default();
    let sets: Vec<&str> = sets.iter().map(String::as_str).collect();
    eprintln!("kills {kills}, SALTECS_KILL_SEED={seed}, sets {sets:?}");
    let mut rng = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let mut next_ms = || {
        rng = rng.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        150 + (rng >> 33) % 1100
    };
    // Long enough that every kill lands before the end on a fast machine (each leg gains about its time
    // less the start-up; 0.006 s a kill ended before the third kill here).
    let duration = 0.015 * kills.max(3) as f64;
    let reference = temp_out("reference");
    run_ok(quick(&reference, duration, &sets));

    let killed = temp_out("killed");
    let (mut landed, mut legs) = (0u32, 0u32);
    loop {
        let started = legs > 0 && killed.join("checkpoints").exists();
        let mut cmd =
            if started { resume(&killed) } else { quick(&killed, duration, &[&sets[..], &["--force"]].concat()) };
        let mut child = cmd.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
        legs += 1;
        let wait = Duration::from_millis(next_ms());
        let t0 = Instant::now();
        let ended = loop {
            if let Some(status) = child.try_wait().unwrap() {
                break Some(status);
            }
            if t0.elapsed() >= wait {
                break None;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        match ended {
            Some(status) => {
                let err = std::io::read_to_string(child.stderr.take().unwrap()).unwrap();
                assert!(status.success(), "leg {legs} failed: {err}");
                break;
            }
            None if landed < kills => {
                child.kill().unwrap(); // SIGKILL
                child.wait().unwrap();
                landed += 1;
            }
            None => {
                // Every kill has landed: let this leg finish.
                let o = child.wait_with_output().unwrap();
                assert!(o.status.success(), "last leg failed: {}", String::from_utf8_lossy(&o.stderr));
                break;
            }
        }
    }
    assert_eq!(landed, kills, "the run ended after {landed} of {kills} kills: lengthen it");
    assert_same_tables(&reference, &killed);
    assert_same_state(&newest_checkpoint(&reference), &newest_checkpoint(&killed));
    let (a, b) = (json(&reference.join("run.json")), json(&killed.join("run.json")));
    for key in ["particle_steps", "counts", "probe_mean_u_m_s", "steady_state_s", "bed_surface_final_m"] {
        assert_eq!(a[key], b[key], "run.json {key}");
    }
    // Rows, not parts: a part is written every output.flush_interval_s of
    // wall time, so how many there are depends on the machine's speed.
    for t in ["events", "probes", "profiles", "timeseries"] {
        assert_eq!(a["tables"][t]["rows"], b["tables"][t]["rows"], "run.json tables.{t}.rows");
    }
    assert!(b["resumes"].as_u64().unwrap() >= 1, "run.json counts the resumes: {}", b["resumes"]);
    let _ = std::fs::remove_dir_all(&reference);
    let _ = std::fs::remove_dir_all(&killed);
}

/// A small run (330 grains, 0.004 s) with its checkpoints.
fn small_run(name: &str, duration_s: f64) -> PathBuf {
    let out = temp_out(name);
    run_ok(quick(&out, duration_s, &["--set", "grains.bed_count=300", "--set", "grains.bed_csv=none"]));
    out
}

#[test]
fn a_damaged_checkpoint_or_one_of_another_scene_is_refused_and_nothing_is_touched() {
    let run = small_run("refused", 0.004);
    let ck = newest_checkpoint(&run);
    let before = table_files(&run);
    let refused = |what: &str, damage: &dyn Fn(&Path), expect: &[&str]| {
        let copy = temp_out(&format!("refused-{}", what.replace(' ', "-")));
        std::fs::create_dir_all(&copy).unwrap();
        assert!(Command::new("cp").arg("-r").arg(&ck).arg(&copy).status().unwrap().success());
        let damaged = copy.join(ck.file_name().unwrap());
        damage(&damaged);
        let mut c = resume(&run);
        c.arg("--checkpoint").arg(&damaged);
        let err = run_err(c);
        for e in expect {
            assert!(err.contains(e), "{what}: `{e}` not in: {err}");
        }
        assert_eq!(table_files(&run), before, "{what}: a refused resume changed the tables");
        let _ = std::fs::remove_dir_all(&copy);
    };
    let set_len = |p: &Path, f: &str, keep: u64| {
        std::fs::OpenOptions::new().write(true).open(p.join(f)).unwrap().set_len(keep).unwrap();
    };
    refused("truncated", &|d| set_len(d, "grains.parquet", 100), &["is truncated", "grains.parquet", "bytes"]);
    refused(
        "corrupt",
        &|d| {
            let mut b = std::fs::read(d.join("pairs.parquet")).unwrap();
            let k = b.len() / 2;
            b[k] ^= 0x10;
            std::fs::write(d.join("pairs.parquet"), b).unwrap();
        },
        &["is corrupt", "pairs.parquet", "CRC-32"],
    );
    refused(
        "unfinished",
        &|d| std::fs::remove_file(d.join("checksums.txt")).unwrap(),
        &["incomplete", "checksums.txt"],
    );
    // Another format version, with checksums that match it: refused by its version, not its CRC.
    refused(
        "other version",
        &|d| {
            let mut manifest = json(&d.join("manifest.json"));
            manifest["format_version"] = 99.into();
            let text = manifest.to_string();
            std::fs::write(d.join("manifest.json"), &text).unwrap();
            let sums = std::fs::read_to_string(d.join("checksums.txt")).unwrap();
            let fixed: String = sums
                .lines()
                .map(|l| match l.split_whitespace().collect::<Vec<_>>().as_slice() {
                    [_, _, "manifest.json"] => {
                        format!("{:08x} {} manifest.json\n", crc32fast::hash(text.as_bytes()), text.len())
                    }
                    _ => format!("{l}\n"),
                })
                .collect();
            std::fs::write(d.join("checksums.txt"), fixed).unwrap();
        },
        &["format version 99", "reads version 1"],
    );
    // The run's own scene changed since: the checkpoint does not match it.
    let scene = std::fs::read_to_string(run.join("scenario.ron")).unwrap();
    std::fs::write(run.join("scenario.ron"), scene.replace("top_shear_stress_pa: 14.7", "top_shear_stress_pa: 9.0"))
        .unwrap();
    let err = run_err(resume(&run));
    assert!(err.contains("gas.top_shear_stress_pa is 14.7 there and 9.0 here") && err.contains("--from"), "{err}");
    assert_eq!(table_files(&run), before);
    std::fs::write(run.join("scenario.ron"), scene).unwrap();

    // A finished run resumed as it is is finished again, unchanged.
    let tables = whole_table(&run, "timeseries");
    run_ok(resume(&run));
    assert_eq!(whole_table(&run, "timeseries"), tables);
    let _ = std::fs::remove_dir_all(&run);
}

#[test]
fn a_branch_keeps_the_grains_says_where_it_came_from_and_refuses_another_box() {
    let base = small_run("branch-base", 0.012);
    let ck = newest_checkpoint(&base);
    let small = ["--set", "grains.bed_count=300", "--set", "grains.bed_csv=none"];
    let from = |out: &Path, extra: &[&str], duration: f64| {
        let mut c = quick(out, duration, &small);
        c.args(extra).arg("--from").arg(&base);
        c
    };
    let other = temp_out("branch-box");
    let err = run_err(from(&other, &["--set", "domain.width_m=0.05"], 0.004));
    assert!(err.contains("domain.width_m is 0.04 there and 0.05 in this scene"), "{err}");
    assert!(!other.join("timeseries").exists(), "a refused branch made its output folder");

    // Another wind: the state and the gas are the checkpoint's.
    let windy = temp_out("branch-windy");
    run_ok(from(&windy, &["--set", "gas.top_shear_stress_pa=10"], 0.004));
    let sum = json(&windy.join("run.json"));
    let origin = &sum["branched_from"];
    assert_eq!(origin["checkpoint"], ck.display().to_string());
    assert_eq!(origin["gas_start"], "checkpoint");
    let changed = serde_json::json!(["gas.top_shear_stress_pa: 14.7 -> 10.0", "time.duration_s: 0.012 -> 0.004"]);
    assert_eq!(origin["changed"], changed);
    assert_eq!(origin["step"], json(&ck.join("manifest.json"))["clock"]["step"]);
    assert_eq!(sum["grains"], 330);
    assert_eq!(sum["particle_steps"], 2000, "the branch's clock starts at 0");
    let part = windy.join("timeseries/part-00000.parquet");
    let meta = parquet::file::reader::SerializedFileReader::new(std::fs::File::open(&part).unwrap()).unwrap();
    use parquet::file::reader::FileReader;
    let kv = meta.metadata().file_metadata().key_value_metadata().unwrap();
    let named = kv.iter().find(|k| k.key == "saltecs.branched_from").and_then(|k| k.value.clone());
    assert_eq!(named, Some(ck.display().to_string()), "the Parquet metadata names the checkpoint");

    // Another gas model: the gas starts as the log law above the measured bed.
    let column = temp_out("branch-column");
    run_ok(from(&column, &["--set", "physics.gas=Column", "--set", "gas.nx=1"], 0.004));
    let gas_start = json(&column.join("run.json"))["branched_from"]["gas_start"].as_str().unwrap().to_string();
    assert!(gas_start.starts_with("log law above the bed at y = "), "{gas_start}");

    // Under the checkpoint's own scene, a branch is the run going on: the
    // state after 0.008 s more is that of one run to 0.02 s, bit for bit.
    let on = temp_out("branch-same");
    let mut c = saltecs();
    c.arg("scenario").arg(base.join("scenario.ron")).args(["--quiet", "--duration", "0.008", "--from"]);
    c.arg(&base).arg("--out").arg(&on);
    run_ok(c);
    let whole = small_run("branch-whole", 0.02);
    assert_same_state(&newest_checkpoint(&whole), &newest_checkpoint(&on));
    for d in [base, windy, column, on, whole] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A branch may make a smooth wall rough: the grains that touch the wall in
/// the checkpoint are held from the branch's start (at their checkpointed
/// positions, at rest, to the end: held before the first drift, or they
/// would have moved); the reverse, letting held grains go, is refused.
#[test]
fn a_branch_makes_a_smooth_wall_rough_holding_the_grains_on_it_and_refuses_the_reverse() {
    let base = small_run("rough-base", 0.004);
    let (_, ck) = saltecs::checkpoint::read(&base).unwrap();
    let s0 = &ck.store;
    let touching: Vec<u32> = (0..s0.len()).filter(|&k| s0.radius[k] - s0.pos[k].y > 0.0).map(|k| s0.id[k]).collect();
    assert!(!touching.is_empty() && touching.len() < s0.len() / 2, "{} of {} on the wall", touching.len(), s0.len());
    assert!((0..s0.len()).all(|k| !s0.is_fixed(k)), "a smooth wall holds nothing");
    let rough = temp_out("rough-branch");
    let small = ["--set", "grains.bed_count=300", "--set", "grains.bed_csv=none", "--set", "bottom_wall=Rough"];
    let mut c = quick(&rough, 0.004, &small);
    c.arg("--from").arg(&base);
    run_ok(c);
    let (_, end) = saltecs::checkpoint::read(&rough).unwrap();
    let at = |store: &saltecs::components::GrainStore, id: u32| store.id.iter().position(|&i| i == id).unwrap();
    for &id in &touching {
        let (k0, k1) = (at(s0, id), at(&end.store, id));
        assert!(end.store.is_fixed(k1), "grain {id} on the wall is held");
        assert_eq!(end.store.pos[k1], s0.pos[k0], "grain {id} never moved");
        assert_eq!(end.store.vel[k1], saltecs::components::DVec2::ZERO);
    }
    // The reverse: a branch of the rough run back to a smooth wall.
    let smooth = temp_out("rough-to-smooth");
    let mut c = quick(&smooth, 0.004, &small[..4]);
    c.arg("--from").arg(&rough);
    let err = run_err(c);
    assert!(err.contains("bottom_wall is Rough there and Smooth in this scene"), "{err}");
    assert!(!smooth.join("timeseries").exists(), "a refused branch made its output folder");
    for d in [base, rough] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// The committed warm start of the wind scene: a branch that changes only its
/// duration and the pair list's reach (which changes when the list is built,
/// not which contacts it finds) takes its statistics from its first sample,
/// and its grains move (saltation goes on from the checkpoint instead of
/// starting from a bed at rest).
#[test]
fn the_wind_warm_start_gives_statistics_from_its_start() {
    let out = temp_out("warm");
    let mut c = saltecs();
    c.args(["scenario", "wind", "--quiet", "--duration", "0.02", "--from", "scenarios/warm/wind"]);
    c.args(["--set", "neighbour.adaptive_skin_steps=17", "--out"]).arg(&out);
    run_ok(c);
    let sum = json(&out.join("run.json"));
    let changed = sum["branched_from"]["changed"].as_array().expect("the branch lists what it changed");
    assert!(
        changed.iter().any(|c| c.as_str().is_some_and(|c| c.starts_with("neighbour.adaptive_skin_steps:"))),
        "the branch changed the reach: {changed:?}"
    );
    assert_eq!(sum["statistics_start_source"], "branch_of_steady_state");
    assert_eq!(sum["statistics_start_s"], 0.0);
    assert_eq!(sum["branched_from"]["gas_start"], "checkpoint");
    let flux = common::f64s(&common::read_table_parts(&out.join("timeseries")), "flux_kg_m_s");
    assert!(flux[0] > 0.01, "saltation goes on from the first sample: flux {} kg/(m s)", flux[0]);
    let _ = std::fs::remove_dir_all(&out);
}

/// The committed warm start of Case 1 (SIMPLEC, smooth wall, at its steady
/// state): Case 1 from it takes its statistics from its first sample with
/// saltation going on, and Case 2 (the rough wall) starts from it with the
/// grains on the wall held and the same saltation at its first sample.
#[test]
fn the_case1_warm_start_starts_case1_and_case2_in_saltation() {
    for scene in ["case1", "case2"] {
        let out = temp_out(&format!("warm-{scene}"));
        let mut c = saltecs();
        c.args(["scenario", scene, "--quiet", "--duration", "0.004", "--from", "scenarios/warm/case1", "--out"]);
        c.arg(&out);
        run_ok(c);
        let sum = json(&out.join("run.json"));
        assert_eq!(sum["branched_from"]["gas_start"], "checkpoint", "{scene}");
        if scene == "case1" {
            assert_eq!(sum["statistics_start_source"], "branch_of_steady_state");
            assert_eq!(sum["statistics_start_s"], 0.0);
        }
        let series = common::read_table_parts(&out.join("timeseries"));
        let flux = common::f64s(&series, "flux_kg_m_s");
        // Case 1's steady flux is about 10 kg/(m s); a bed at rest would give about 0.
        assert!(flux[0] > 2.0, "{scene}: saltation goes on from the first sample: flux {} kg/(m s)", flux[0]);
        let _ = std::fs::remove_dir_all(&out);
    }
}

/// SIGTERM (a batch system's time limit) or Ctrl-C: the run writes a
/// checkpoint at the step it reached, its tables and run.json, says how to
/// go on, and exits with an error; the checkpoint resumes.
#[test]
fn a_run_stopped_by_sigterm_writes_a_checkpoint_first_and_resumes() {
    let out = temp_out("sigterm");
    let child = quick(&out, 1.0, &["--set", "grains.bed_count=300", "--set", "grains.bed_csv=none"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Until the start's checkpoint exists and some steps were taken.
    let t0 = Instant::now();
    while !out.join("checkpoints").exists() && t0.elapsed() < Duration::from_secs(60) {
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(800));
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    // A run that ignored the signal would finish its 1 s and succeed.
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "{err}");
    assert!(err.contains("stopped by SIGTERM") && err.contains("saltecs resume"), "{err}");
    let sum = json(&out.join("run.json"));
    assert!(sum["error"].as_str().unwrap().contains("stopped by SIGTERM"), "{}", sum["error"]);
    let ck = newest_checkpoint(&out);
    let steps = json(&ck.join("manifest.json"))["clock"]["step"].as_u64().unwrap();
    assert!(steps > 0 && sum["particle_steps"] == steps, "checkpoint at {steps}, run.json {}", sum["particle_steps"]);
    // It goes on from there: a little further, then finished.
    let t = json(&ck.join("manifest.json"))["clock"]["time_s"].as_f64().unwrap();
    let mut c = resume(&out);
    c.args(["--duration", &format!("{}", t + 0.002)]);
    run_ok(c);
    assert_eq!(json(&out.join("run.json"))["resumes"], 1);
    let _ = std::fs::remove_dir_all(&out);
}
