//! `saltecs sweep` end to end on a small scene: variants run into their own
//! folders, the table has one row per variant with the reference at zero
//! error, the measured restitution follows the step, bad variants are refused
//! before anything runs, and `saltecs report` draws the Pareto charts.

use std::path::{Path, PathBuf};
use std::process::Command;

use saltecs::arrow;
use saltecs::arrow::array::Array;

fn saltecs() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_saltecs"));
    c.current_dir(env!("CARGO_MANIFEST_DIR"));
    c
}

fn temp_out(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("saltecs-sweep-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A small quick scene: 300 grains, 0.01 s, column gas (cheap).
fn base_args(out: &Path) -> Vec<String> {
    [
        "sweep",
        "quick",
        "--set",
        "grains.bed_count=300",
        "--set",
        "grains.bed_csv=none",
        "--set",
        "physics.gas=Column",
        "--duration",
        "0.01",
        "--jobs",
        "2",
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([out.display().to_string()])
    .collect()
}

/// The sweep's table, `sweep.parquet` (one batch: a row per variant).
fn read_sweep(out: &Path) -> arrow::array::RecordBatch {
    let file = std::fs::File::open(out.join("sweep.parquet")).unwrap();
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap();
    let batches: Vec<_> = reader.map(|b| b.unwrap()).collect();
    assert_eq!(batches.len(), 1);
    batches.into_iter().next().unwrap()
}

fn f64_col(b: &arrow::array::RecordBatch, name: &str) -> Vec<f64> {
    let c = b.column_by_name(name).unwrap_or_else(|| panic!("column {name}"));
    let c = arrow::compute::cast(c, &arrow::datatypes::DataType::Float64).unwrap();
    let c = c.as_any().downcast_ref::<arrow::array::Float64Array>().unwrap();
    (0..c.len()).map(|i| if c.is_null(i) { f64::NAN } else { c.value(i) }).collect()
}

fn bool_col(b: &arrow::array::RecordBatch, name: &str) -> Vec<bool> {
    let c = b.column_by_name(name).unwrap_or_else(|| panic!("column {name}"));
    let c = c.as_any().downcast_ref::<arrow::array::BooleanArray>().unwrap();
    (0..c.len()).map(|i| c.value(i)).collect()
}

#[test]
fn sweep_tabulates_variants_against_the_finest_and_reports_the_pareto_front() {
    let out = temp_out("steps");
    let mut args = base_args(&out);
    // 1 us and 3.5 us (near the Eq. 19 limit of 3.9 us), with the stiffness
    // fixed. The reference is named, not left to the measured cost (the
    // default), so that what the test checks does not hang on timing.
    args.extend(["--vary".into(), "time.particle_step_s=1e-6,3.5e-6".into()]);
    args.extend(["--reference".into(), "particle_step_s=1e-6".into()]);
    let o = saltecs().args(&args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("particle_step_s=1e-6") && stdout.contains("(ref)"), "{stdout}");
    for v in ["v00_particle_step_s=1e-6", "v01_particle_step_s=3.5e-6"] {
        assert!(out.join(v).join("run.json").exists(), "{v} has its own output folder");
    }
    // sweep.parquet: one row per variant.
    let b = read_sweep(&out);
    assert_eq!(b.num_rows(), 2);
    let col = |name: &str| f64_col(&b, name);
    // The named variant, and only it, is the reference.
    assert_eq!(bool_col(&b, "is_reference"), [true, false]);
    // The cost columns are measured, not compared: only their presence is checked.
    for c in ["wall_s", "cpu_s", "particle_steps_per_s"] {
        assert!(col(c).iter().all(|x| x.is_finite() && *x > 0.0), "{c}: {:?}", col(c));
    }
    assert!(col("peak_memory_mib").iter().all(|m| *m > 1.0 && *m < 4096.0));
    assert_eq!(col("flux_rel_error")[0], 0.0);
    assert_eq!(col("ks_max")[0], 0.0);
    // Measured restitution: the fine step is within 0.01 of Eq. (18) (0.694); at
    // 3.5 us a wall contact lasts ~5 steps and the step's own error shows, but
    // stays within 0.1.
    let (e, e18) = (col("restitution_wall_measured"), col("restitution_wall_eq18"));
    assert!((e18[0] - 0.6937).abs() < 1e-3, "{e18:?}");
    assert!((e[0] - e18[0]).abs() < 0.01, "1 us: {} vs {}", e[0], e18[0]);
    assert!((e[1] - e18[1]).abs() < 0.1 && (e[1] - e[0]).abs() > 1e-4, "3.5 us: {} vs {}", e[1], e[0]);
    let ew = col("restitution_wall_error");
    assert!((ew[1] - (e[1] - e[0])).abs() < 1e-12);
    // Measured again from the folders, nothing run: the same table.
    let before = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(
        before.contains("Reference: `particle_step_s=1e-6` (named with --reference particle_step_s=1e-6)"),
        "{before}"
    );
    let mut again = args.clone();
    again.push("--analyse-only".into());
    let o = saltecs().args(&again).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!String::from_utf8_lossy(&o.stderr).contains("started"), "nothing is run again");
    assert_eq!(std::fs::read_to_string(out.join("summary.md")).unwrap(), before);
    // Never clobbered without --force.
    let o = saltecs().args(&args).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--force"));
    // The Pareto report.
    let o = saltecs().args(["report", &out.display().to_string()]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in ["pareto_ks.png", "pareto_flux.png", "pareto_restitution.png", "report.md"] {
        let len = std::fs::metadata(out.join("report").join(f)).map(|m| m.len()).unwrap_or(0);
        assert!(len > 1000, "{f}: {len} bytes");
    }
    let md = std::fs::read_to_string(out.join("report/report.md")).unwrap();
    assert!(md.contains("Pareto") && md.contains("particle_step_s=3.5e-6"), "{md}");
    // Naming the other variant makes it the reference, though it cost less
    // (the default rule would never pick it): measured again, nothing run.
    let mut other = base_args(&out);
    other
        .extend(["--vary", "time.particle_step_s=1e-6,3.5e-6", "--reference", "1", "--analyse-only"].map(String::from));
    let o = saltecs().args(&other).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let b = read_sweep(&out);
    assert_eq!(bool_col(&b, "is_reference"), [false, true]);
    assert_eq!(f64_col(&b, "flux_rel_error")[1], 0.0);
    assert!((f64_col(&b, "restitution_wall_error")[0] - (e[0] - e[1])).abs() < 1e-12);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_bad_variant_is_refused_before_anything_runs() {
    let out = temp_out("bad");
    let mut args = base_args(&out);
    args.extend(["--vary".into(), "contact.stiffness_n_m=1500,-1".into()]);
    let o = saltecs().args(&args).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("variant `stiffness_n_m=-1`") && err.contains("contact.stiffness_n_m"), "{err}");
    assert!(!out.exists(), "nothing was created");
    let mut args = base_args(&out);
    args.extend(["--vary".into(), "contact.stiffness_n_m=375,1500;time.particle_step_s=4e-6".into()]);
    let o = saltecs().args(&args).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("equal lists"));
}

/// `--from CHECKPOINT --seeds 3`: every variant is three perturbed copies of
/// one state. The reference's copies differ from each other (the noise floor
/// is above zero: the perturbation takes), a variant with the reference's
/// own physics is its copies again, bit for bit (flux change exactly 0, not
/// significant), and each variant's flux change is its copies' mean against
/// the reference's, recomputed here from the per-run table.
#[test]
fn copies_of_a_checkpoint_give_each_variant_a_spread_and_the_reference_a_noise_floor() {
    let base = temp_out("copies-base");
    // SIMPLEC gas (the scene's): enough samples in 0.01 s for KS distances;
    // the grains dropped from 5 mm hit the bed by 0.03 s: collisions make the copies part.
    let small =
        ["--set", "grains.bed_count=300", "--set", "grains.bed_csv=none", "--set", "grains.launch_height_m=0.005"];
    let o = saltecs()
        .args(["scenario", "quick", "--quiet", "--duration", "0.04", "--out"])
        .arg(&base)
        .args(small)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = temp_out("copies");
    // Three variants of three copies each from `base`, with `extra` arguments; returns sweep.json.
    let run_sweep = |extra: &[&str]| -> serde_json::Value {
        let o = saltecs()
            .args(["sweep", "quick", "--duration", "0.01", "--jobs", "2", "--seeds", "3", "--from"])
            .arg(&base)
            .args(small)
            .args(["--set", "output.steady_state.statistics_start_s=0"])
            .args(["--vary", "contact.friction_coefficient=0.4,0.40,0.1"])
            .args(extra)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap()
    };
    let first = run_sweep(&["--reference", "friction_coefficient=0.4"]);
    let groups = first["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 3);
    let (reference, twin) = (&groups[0], &groups[1]);
    assert_eq!(reference["is_reference"], true);
    assert_eq!(reference["copies_ok"], 3);
    let noise = reference["ks_max"]["mean"].as_f64().unwrap();
    assert!(noise > 0.0 && reference["ks_max"]["n"] == 2, "noise floor {noise}: {}", reference["ks_max"]);
    assert_eq!(twin["flux_rel_change"].as_f64().unwrap(), 0.0);
    assert_eq!((&twin["flux_significant"], &twin["ks_significant"]), (&false.into(), &false.into()));

    let table = read_sweep(&out);
    let flux = f64_col(&table, "flux_kg_m_s");
    assert_eq!(flux.len(), 9, "three copies of three variants");
    let mean = |g: usize| flux[3 * g..3 * g + 3].iter().sum::<f64>() / 3.0;
    for (g, group) in groups.iter().enumerate() {
        let change = group["flux_rel_change"].as_f64().unwrap();
        assert!((change - (mean(g) - mean(0)) / mean(0)).abs() < 1e-12, "variant {g}: {change}");
    }
    // The same runs measured again over a later window only, against the
    // third variant (a number names a variant, not one of the nine runs).
    let late = run_sweep(&["--reference", "2", "--analyse-only", "--statistics-from", "0.005"]);
    assert_eq!(late["statistics_from_s"], 0.005);
    assert_eq!(late["groups"][2]["is_reference"], true, "--reference 2 is the third variant");
    assert_eq!(late["reference"], 6, "its first copy is run 6");
    assert!(late["results"].as_array().unwrap().iter().all(|r| r["statistics_start_s"] == 0.005));
    let late_flux = f64_col(&read_sweep(&out), "flux_kg_m_s");
    assert!(late_flux.iter().zip(&flux).all(|(a, b)| a != b), "another window, other means: {late_flux:?}");
    for c in 1..=3u64 {
        let run = out.join(format!("v02_friction_coefficient=0.1_c{c}/run.json"));
        let run: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run).unwrap()).unwrap();
        assert_eq!(run["branched_from"]["perturbation_seed"], c);
    }
    let _ = std::fs::remove_dir_all(&base);
    let _ = std::fs::remove_dir_all(&out);
}
