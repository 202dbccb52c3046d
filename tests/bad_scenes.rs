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
}
