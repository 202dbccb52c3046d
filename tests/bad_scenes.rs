//! Every scene under `tests/bad_scenes/` must be refused with the message its
//! first line announces (`// expect: <text>`), and good scenes must pass.

use std::path::Path;

#[test]
fn bad_scenes_give_their_expected_errors() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bad_scenes");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("ron") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        let expect = text
            .lines()
            .next()
            .and_then(|l| l.strip_prefix("// expect: "))
            .unwrap_or_else(|| panic!("{} has no `// expect:` first line", path.display()))
            .trim();
        match saltecs::scenario::load(&path, &[]) {
            Ok(_) => panic!("{} was accepted; expected `{expect}`", path.display()),
            Err(e) => {
                let msg = e.to_string();
                assert!(msg.contains(expect), "{}:\n  got      {msg}\n  expected {expect}", path.display());
            }
        }
        checked += 1;
    }
    assert!(checked >= 10, "only {checked} bad scenes found");
}

#[test]
fn shipped_scenes_are_valid() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) == Some("ron") {
            saltecs::scenario::load(&path, &[]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        }
    }
}

#[test]
fn overrides_are_validated_like_the_file() {
    let path = saltecs::scenario::resolve_path("quick");
    let load = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        saltecs::scenario::load(&path, &sets).map_err(|e| e.to_string())
    };
    let ok = load(&["grains.seed=11", "bottom_wall=Rough", "grains.launch_velocity_m_s=(1.0, -2.0)"]).unwrap();
    assert_eq!(ok.scenario.grains.seed, 11);
    assert_eq!(ok.scenario.bottom_wall, saltecs::components::scenario::BottomWall::Rough);
    assert_eq!(ok.scenario.grains.launch_velocity_m_s, (1.0, -2.0));
    assert!(ok.text.contains("seed: 11"), "the effective scene records the override:\n{}", ok.text);
    let e = load(&["grains.diametr_m=1"]).unwrap_err();
    assert!(e.contains("`grains` has no field `diametr_m`") && e.contains("diameter_m"), "{e}");
    let e = load(&["grains.bed_count=many"]).unwrap_err();
    assert!(e.contains("--set") && e.contains("expected u32"), "{e}");
    let e = load(&["time.particle_step_s=1e-5"]).unwrap_err();
    assert!(e.contains("time.particle_step_s") && e.contains("3.6227e-6"), "{e}");
    // The override flag lets a large step through.
    assert!(load(&["time.particle_step_s=1e-5", "time.allow_above_tsuji_limit=true"]).is_ok());
    // Switching from eta to a restitution clears the other field.
    let r = load(&["contact.restitution=none", "contact.damping_n_s_m=0.002"]).unwrap();
    assert!((r.derived.restitution_wall - 0.6937).abs() < 1e-4);
    // `none` clears an optional field, and names the still-air gas model
    // (a variant called `None`), whichever the field is.
    use saltecs::components::scenario::GasModel;
    for word in ["None", "none"] {
        let still = load(&[&format!("physics.gas={word}"), "grains.bed_csv=none"]).unwrap();
        assert_eq!(still.scenario.physics.gas, GasModel::None);
        assert_eq!(still.scenario.grains.bed_csv, None);
    }
    let e = load(&["physics.gas=Nothing"]).unwrap_err();
    assert!(e.contains("physics.gas") && e.contains("Nothing"), "{e}");
}

/// Each refusal names the field the user touched, with its value as they
/// would write it, and bands and windows have physical lower bounds.
#[test]
fn refusals_name_the_culprit() {
    let path = saltecs::scenario::resolve_path("quick");
    let load = |sets: &[&str]| {
        let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
        saltecs::scenario::load(&path, &sets).map(|_| ()).map_err(|e| e.to_string())
    };
    // A density outside any material's range is refused as such, not as
    // the damping whose limit it would move.
    let e = load(&["grains.density_kg_m3=1e-300"]).unwrap_err();
    assert!(e.contains("`grains.density_kg_m3` = 1e-300") && e.contains("at least 10 kg/m^3"), "{e}");
    // A light material that makes the scene's damping supercritical: the
    // override that moved the limit is named first, then the field refused
    // and the fields its limit comes from.
    let e = load(&["grains.seed=3", "grains.density_kg_m3=10"]).unwrap_err();
    assert!(e.starts_with("--set grains.density_kg_m3=10:"), "{e}");
    assert!(e.contains("`contact.damping_n_s_m` = 0.002") && e.contains("grains.density_kg_m3 = 10"), "{e}");
    // Setting the refused field itself is blamed plainly.
    let e = load(&["contact.damping_n_s_m=1"]).unwrap_err();
    assert!(e.starts_with("scenario field `contact.damping_n_s_m` = 1 is not allowed"), "{e}");
    // A type error names its own override only.
    let e = load(&["grains.seed=3", "grains.bed_count=many", "time.duration_s=0.2"]).unwrap_err();
    assert!(e.starts_with("--set grains.bed_count=many:") && !e.contains("seed") && !e.contains("duration"), "{e}");
    // Extreme values are shown with an exponent.
    let e = load(&["time.duration_s=1e300"]).unwrap_err();
    assert!(e.contains("`time.duration_s` = 1e300 ") && e.len() < 200, "{e}");
    for (set, field) in [
        ("output.profile_window_s=1e-300", "output.profile_window_s"),
        ("output.steady_state.window_s=1e-300", "output.steady_state.window_s"),
        ("output.flush_interval_s=1e-300", "output.flush_interval_s"),
        ("output.probe_band_m=1e-300", "output.probe_band_m"),
        ("output.impact_band_m=1e-300", "output.impact_band_m"),
        ("time.particle_step_s=1e-300", "time.particle_step_s"),
        ("grains.diameter_m=1e-300", "grains.diameter_m"),
    ] {
        let e = load(&[set]).unwrap_err();
        assert!(e.contains(&format!("`{field}` = 1e-300 is not allowed: must be")), "{set}: {e}");
    }
    // The lower bounds leave room for what users run: the quick scene with
    // a band of half a diameter and windows of one sample.
    load(&["output.probe_band_m=1.65e-4", "output.steady_state.window_s=1e-3", "output.profile_window_s=2e-6"])
        .unwrap();
}
