//! The measurements: bed surface, impact band (snapshots and crossings), height
//! probes, profiles and the steady state, checked against what the grains
//! were set up to do.

mod common;

use std::path::{Path, PathBuf};

use arrow::array::{Array, AsArray, RecordBatch};
use arrow::datatypes::{Float64Type, UInt64Type};
use common::*;
use saltecs::components::scenario::Domain;
use saltecs::components::{BedSurface, GrainState};
use saltecs::init::{Rng, generate_bed};
use saltecs::output::RunMetadata;
use saltecs::probes::{SteadyDetector, add_builtin_probes};

fn temp_out(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("saltecs-probes-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn u64s(batches: &[RecordBatch], col: &str) -> Vec<u64> {
    batches.iter().flat_map(|b| b.column_by_name(col).unwrap().as_primitive::<UInt64Type>().values().to_vec()).collect()
}

fn strings(batches: &[RecordBatch], col: &str) -> Vec<String> {
    batches
        .iter()
        .flat_map(|b| {
            let c = arrow::compute::cast(b.column_by_name(col).unwrap(), &arrow::datatypes::DataType::Utf8).unwrap();
            let s = c.as_string::<i32>();
            (0..s.len()).map(|i| s.value(i).to_string()).collect::<Vec<_>>()
        })
        .collect()
}

/// A generated bed of `n` grains in a `w`-wide box, no gravity (it stays where it is put).
fn lattice_scene(n: u32, w: f64) -> (saltecs::components::scenario::Scenario, Vec<GrainState>) {
    let mut s = base_scenario();
    s.domain = Domain { width_m: w, height_m: 0.1 };
    s.output.probe_heights_m = vec![0.004, 0.02, 0.08];
    s.grains.bed_count = n;
    let grains = generate_bed(&s, &mut Rng::new(3));
    (s, grains)
}

/// Grains in `rows` full rows of the generated lattice in a `w`-wide box.
fn full_rows(rows: u32, w: f64) -> u32 {
    rows * (w / (1.02 * D)).floor() as u32
}

/// The expected bed surface of the generated lattice of `n` grains, and its
/// row spacing [m]: half a row spacing above the top full row's centres, plus
/// the filled fraction of a partial top row times the row spacing.
fn lattice_surface(n: u32, w: f64) -> (f64, f64) {
    let spacing = 1.02 * D;
    let per_row = (w / spacing).floor() as u32;
    let dy = spacing * 3f64.sqrt() / 2.0;
    let (full, partial) = (n / per_row, (n % per_row) as f64 / per_row as f64);
    (0.5 * D + (full - 1) as f64 * dy + 0.5 * dy + partial * dy, dy)
}

#[test]
fn bed_surface_is_half_a_layer_above_the_top_row_and_ignores_airborne_grains() {
    // The smoothed solid fraction of a layered bed steps down across the top
    // layer; its half point is where that layer's share of the profile ends,
    // half a row spacing above the top row's centres. Tolerance: a tenth of a
    // grain (the layering left after smoothing over two diameters).
    for (n, w) in [(8000u32, 0.15), (full_rows(12, 0.04), 0.04), (full_rows(7, 0.02), 0.02)] {
        let (s, grains) = lattice_scene(n, w);
        let (want, _) = lattice_surface(n, w);
        let bed = *sim(s, &grains, 1).world.resource::<BedSurface>();
        assert!((bed.y_m - want).abs() < 0.1 * D, "{n} grains: surface {} m, expected {want} m", bed.y_m);
        // A bed of hex-packed spheres in a plane at 1.02 d spacing: phi = (pi/6) d^2 / (s^2 sqrt(3)/2).
        let phi = std::f64::consts::PI / 6.0 / (1.02f64.powi(2) * 3f64.sqrt() / 2.0);
        assert!((bed.phi_bed - phi).abs() < 0.03, "phi_bed {} vs {phi}", bed.phi_bed);
        // The paper's bed: about 5 mm at the start (physics-notes item 8).
        if n == 8000 {
            assert!((bed.y_m - 5.2e-3).abs() < 0.2e-3, "{}", bed.y_m);
        }
        // Thirty grains in the air above it do not move the surface.
        let mut more = grains.clone();
        for k in 0..30 {
            more.push(grain(n + k, (k as f64 + 0.5) * w / 30.0, want + 5e-3 + 1e-4 * k as f64, 1.0, 0.0));
        }
        let bed2 = *common::sim(lattice_scene(n, w).0, &more, 1).world.resource::<BedSurface>();
        assert!(
            (bed2.y_m - bed.y_m).abs() < 0.02 * D,
            "airborne grains moved the surface: {} vs {}",
            bed2.y_m,
            bed.y_m
        );
    }
}

#[test]
fn removing_half_the_top_row_lowers_the_surface_by_about_half_a_row() {
    let w = 0.04;
    let full = full_rows(12, w);
    let (s, grains) = lattice_scene(full, w);
    let (surface, dy) = lattice_surface(full, w);
    let top = surface - 0.5 * dy;
    let surface = |gs: &[GrainState]| *common::sim(s.clone(), gs, 1).world.resource::<BedSurface>();
    let a = surface(&grains).y_m;
    let half: Vec<GrainState> =
        grains.iter().filter(|g| g.pos.y < top - 0.5 * dy || g.pos.x < 0.5 * w).cloned().collect();
    let b = surface(&half).y_m;
    assert!((a - b - 0.5 * dy).abs() < 0.15 * dy, "full {a}, half a top row {b}, row spacing {dy}");
}

/// A bed without gravity plus test grains; returns the simulation with all four built-in probes writing into `out`.
fn probe_sim(
    s: saltecs::components::scenario::Scenario,
    grains: &[GrainState],
    out: &Path,
) -> saltecs::sim::Simulation {
    let mut sim = sim(s.clone(), grains, 1);
    let meta = RunMetadata { scenario_ron: "test".into(), seed: 1, branched_from: None };
    add_builtin_probes(&mut sim, &s, out, &meta).unwrap();
    sim
}

#[test]
fn grains_crossing_the_band_are_counted_once_with_their_velocity() {
    // No gravity: the lattice bed stays put and the grains fly straight.
    let w = 0.02;
    let n = full_rows(10, w);
    let (mut s, mut grains) = lattice_scene(n, w);
    s.time.substeps_per_gas_step = 10;
    s.output.sample_interval_s = 2e-4;
    s.output.profile_window_s = 2e-3;
    let (surface, _) = lattice_surface(n, w);
    // Grain n falls from 3 mm above the bed at 1 m/s: it crosses the 1 mm plane at t = 2 ms.
    grains.push(grain(n, 0.25 * w, surface + 3e-3, 0.3, -1.0));
    // Grain n + 1 rises from 0.5 mm at 1 m/s: it crosses the plane at t = 0.5 ms.
    grains.push(grain(n + 1, 0.75 * w, surface + 0.5e-3, -0.2, 1.0));
    let out = temp_out("crossing");
    let mut sim = probe_sim(s, &grains, &out);
    sim.advance(125); // 2.5 ms, before the falling grain reaches the bed
    let bed = sim.world.resource::<BedSurface>().y_m;
    assert!((bed - surface).abs() < 0.1 * D, "{bed} vs {surface}");
    sim.finish_probes().unwrap();
    let ev = read_table_parts(&out.join("events"));
    let (method, kind, id) = (strings(&ev, "method"), strings(&ev, "kind"), u64s(&ev, "grain_id"));
    let (t, z, v) = (f64s(&ev, "time_s"), f64s(&ev, "z_above_bed_m"), f64s(&ev, "v_m_s"));
    let (speed, angle) = (f64s(&ev, "speed_m_s"), f64s(&ev, "angle_deg"));
    let crossing =
        |g: u32| -> Vec<usize> { (0..id.len()).filter(|&i| method[i] == "crossing" && id[i] == g as u64).collect() };
    let (down, up) = (crossing(n), crossing(n + 1));
    assert_eq!((down.len(), up.len()), (1, 1), "each grain crosses once");
    assert!(id.iter().zip(&method).all(|(&g, m)| m != "crossing" || g >= n as u64), "no bed grain crosses");
    let (i, j) = (down[0], up[0]);
    assert_eq!((kind[i].as_str(), kind[j].as_str()), ("impact", "lift_off"));
    // Recorded at the first gas step past the plane: within one gas step (2e-5 s) of the crossing.
    // Crossing times from the measured surface (a bed at rest: it does not move).
    let (t_down, t_up) = (surface + 3e-3 - (bed + 1e-3), (bed + 1e-3) - (surface + 0.5e-3));
    for (k, t_cross) in [(i, t_down), (j, t_up)] {
        assert!(t[k] >= t_cross - 1e-9 && t[k] < t_cross + 2e-5 + 1e-9, "crossing at {} s, expected {t_cross} s", t[k]);
        assert!((z[k] - 1e-3).abs() <= 2e-5 + 1e-9, "z {} at the plane", z[k]);
    }
    assert_eq!(v[i], -1.0);
    assert!((speed[i] - 1.09f64.sqrt()).abs() < 1e-12);
    assert!((angle[i] - (1.0f64).atan2(0.3).to_degrees()).abs() < 1e-9, "{}", angle[i]);
    assert!((angle[j] - (1.0f64).atan2(-0.2).to_degrees()).abs() < 1e-9, "backwards: above 90 degrees");
    // Snapshots: the falling grain is in the band [0, 1 mm] from t = 2 ms on,
    // sampled every 0.2 ms up to 2.5 ms; the rising one from 0 to 0.5 ms.
    let snaps = |g: u32| (0..id.len()).filter(|&i| method[i] == "snapshot" && id[i] == g as u64).count();
    assert!((2..=3).contains(&snaps(n)), "{}", snaps(n));
    assert!((2..=4).contains(&snaps(n + 1)), "{}", snaps(n + 1));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn height_probes_and_profiles_see_exactly_the_grains_set_at_those_heights() {
    // No gravity: the bed stays put and grains moving horizontally keep their height.
    let w = 0.02;
    let n = full_rows(10, w);
    let (mut s, mut grains) = lattice_scene(n, w);
    s.output.sample_interval_s = 1e-4;
    s.output.profile_window_s = 1e-3;
    s.time.substeps_per_gas_step = 10;
    let (surface, _) = lattice_surface(n, w);
    // 5 grains within 0.5 mm of 4 mm, 3 grains outside the band, 4 grains at 20 mm moving backwards.
    let mut id = n;
    let mut add = |z: f64, u: f64, grains: &mut Vec<GrainState>| {
        grains.push(grain(id, (id - n) as f64 * 1e-3 + 5e-4, surface + z, u, 0.0));
        id += 1;
    };
    for dz in [-0.4e-3, -0.2e-3, 0.0, 0.2e-3, 0.45e-3] {
        add(4e-3 + dz, 2.0, &mut grains);
    }
    for dz in [-0.6e-3, 0.6e-3, 1.5e-3] {
        add(4e-3 + dz, 2.0, &mut grains);
    }
    for _ in 0..4 {
        add(20e-3, -1.0, &mut grains);
    }
    let out = temp_out("heights");
    let mut sim = probe_sim(s, &grains, &out);
    sim.advance(50); // 1 ms: 11 samples (the first at the first gas step), one profile window
    sim.finish_probes().unwrap();
    let p = read_table_parts(&out.join("probes"));
    let probe = strings(&p, "probe");
    let u = f64s(&p, "u_m_s");
    let z = f64s(&p, "z_above_bed_m");
    let samples = 11;
    assert_eq!(probe.iter().filter(|p| *p == "z_4mm").count(), 5 * samples);
    assert_eq!(probe.iter().filter(|p| *p == "z_20mm").count(), 4 * samples);
    assert_eq!(probe.iter().filter(|p| *p == "z_80mm").count(), 0);
    for i in 0..probe.len() {
        let (zp, up) = if probe[i] == "z_4mm" { (4e-3, 2.0) } else { (20e-3, -1.0) };
        assert!((z[i] - zp).abs() <= 0.5e-3 + 0.02 * D, "z {} for {}", z[i], probe[i]);
        assert_eq!(u[i], up);
    }

    // Profiles: one window; the bin holding the 20 mm grains carries
    // q = 4 m u / (W dz d) and its mean grain velocity is theirs.
    let pr = read_table_parts(&out.join("profiles"));
    let y = f64s(&pr, "y_m");
    let q = f64s(&pr, "q_kg_m2_s");
    let c = f64s(&pr, "concentration");
    let samples_col = u64s(&pr, "samples");
    assert!(samples_col.iter().all(|&s| s == samples as u64), "{samples_col:?}");
    let bin = 1e-3;
    let b20 = ((surface + 20e-3) / bin) as usize;
    assert!((y[b20] - (b20 as f64 + 0.5) * bin).abs() < 1e-12);
    let q_expect = -4.0 * mass() / (w * bin * D);
    assert!((q[b20] - q_expect).abs() < 1e-9 * q_expect.abs(), "{} vs {q_expect}", q[b20]);
    let gu = pr[0].column_by_name("grain_u_m_s").unwrap().as_primitive::<Float64Type>();
    assert_eq!(gu.value(b20), -1.0);
    assert!(gu.is_null(b20 + 5), "an empty bin has no grain velocity");
    assert!(pr[0].column_by_name("gas_u_m_s").unwrap().is_null(0), "no gas model, no gas velocity");
    // Inside the bed the concentration is the lattice's packing fraction; the
    // total solid volume of the profile is the grains' volume.
    let phi = std::f64::consts::PI / 6.0 / (1.02f64.powi(2) * 3f64.sqrt() / 2.0);
    assert!((c[1] - phi).abs() < 0.03, "bed concentration {}", c[1]);
    let solid: f64 = c.iter().sum::<f64>() * w * bin * D;
    let grains_volume = grains.len() as f64 * std::f64::consts::PI * D.powi(3) / 6.0;
    assert!((solid - grains_volume).abs() < 1e-9 * grains_volume, "{solid} vs {grains_volume}");

    // The time series: flux of the mobile grains, nothing steady-state yet (too short).
    let ts = read_table_parts(&out.join("timeseries"));
    let flux = f64s(&ts, "flux_kg_m_s");
    let q_total = (5.0 + 3.0) * mass() * 2.0 / (w * D) - 4.0 * mass() / (w * D);
    assert!(flux.iter().all(|f| (f - q_total).abs() < 1e-9 * q_total.abs()), "{flux:?} vs {q_total}");
    let bed = f64s(&ts, "bed_surface_m");
    assert!(bed.iter().all(|b| (b - surface).abs() < 0.1 * D));
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn steady_state_is_found_after_a_ramp_and_not_during_it() {
    // Airborne count ramps linearly for 1 s, then holds at 400 with +-2% noise.
    let mut d = SteadyDetector::new(0.1, 0.05, 1e-3);
    let mut rng = Rng::new(9);
    let mut found = None;
    for i in 1..=3000 {
        let t = i as f64 * 1e-3;
        let base = if t < 1.0 { 400.0 * t } else { 400.0 };
        let a = base * (1.0 + rng.range(-0.02, 0.02));
        if d.update(t, a, 0.01 * a) && found.is_none() {
            found = Some(t);
        }
    }
    let t = found.expect("steady state reached");
    // The three windows agree within 5% once the oldest is nearly past the end
    // of the ramp (a ramp at 400/s changes the window mean by 10% per 0.1 s at t = 1).
    assert!(t > 1.05 && t < 1.35, "detected at {t} s");
    // A series that keeps growing by 20% per window never is.
    let mut g = SteadyDetector::new(0.1, 0.05, 1e-3);
    assert!(!(1..=3000).any(|i| {
        let t = i as f64 * 1e-3;
        g.update(t, 10.0 * (1.8 * t).exp(), 0.1 * (1.8 * t).exp())
    }));
    // A bed at rest is steady once three windows have passed.
    let mut r = SteadyDetector::new(0.1, 0.05, 1e-3);
    let t_rest = (1..=400).map(|i| i as f64 * 1e-3).find(|&t| r.update(t, 0.0, 0.0)).unwrap();
    assert!((t_rest - 0.3).abs() < 1.5e-3, "{t_rest}");
    // An overshoot (what the paper's cases do: the initial wind's momentum
    // lifts a burst, then the flux decays by 8% per 0.2 s) is not steady at its
    // flat top: Case 1's flux series at 0.2 s resolution, interpolated.
    let case1 = [4.84, 14.77, 19.69, 19.58, 18.09, 16.34, 14.67, 13.12, 11.85, 10.82, 10.03];
    let mut o = SteadyDetector::new(0.25, 0.05, 1e-3);
    let hit = (1..=2000).map(|i| i as f64 * 1e-3).find(|&t| {
        let x = t / 0.2;
        let k = (x as usize).min(case1.len() - 2);
        let q = case1[k] + (x - k as f64) * (case1[k + 1] - case1[k]);
        o.update(t, 100.0 * q, q)
    });
    assert!(hit.is_none(), "a 40%-per-second decay taken for steady at {hit:?}");
}

#[test]
fn the_wind_starts_at_the_bed_surface_not_at_the_wall() {
    use saltecs::components::GasField;
    use saltecs::components::scenario::GasModel;
    // The initial gridded wind: still air in cells below the bed surface, the log law above it.
    let w = 0.02;
    let n = full_rows(12, w);
    let (mut s, grains) = lattice_scene(n, w);
    s.physics.gas = GasModel::Column;
    s.gas.ny = 100; // 1 mm cells
    let (surface, _) = lattice_surface(n, w);
    let sim0 = sim(s.clone(), &grains, 1);
    let f = sim0.world.resource::<GasField>();
    let bed = sim0.world.resource::<BedSurface>().y_m;
    assert!((bed - surface).abs() < 0.1 * D);
    let u_star = (14.7f64 / 1.2).sqrt();
    for j in 0..f.ny {
        let z = (j as f64 + 0.5) * f.dy_m - bed;
        let want = if z > D / 30.0 { u_star / 0.4 * (z / (D / 30.0)).ln() } else { 0.0 };
        assert!((f.u[j] - want).abs() < 1e-9 * want.max(1.0), "cell {j} at z = {z}: {} vs {want}", f.u[j]);
    }
    // The prescribed log profile: a grain 5 mm above the bed is blown along, the bed grains feel nothing.
    s.physics.gas = GasModel::LogProfile;
    let mut with_flyer = grains.clone();
    with_flyer.push(grain(n, 0.5 * w, bed + 5e-3, 0.0, 0.0));
    let mut sim1 = sim(s, &with_flyer, 1);
    sim1.advance(10);
    let after = sim1.snapshot();
    assert!(after[n as usize].vel.x > 0.01, "the grain in the wind: {:?}", after[n as usize].vel);
    let bed_speed = after[..n as usize].iter().map(|g| g.vel.length()).fold(0.0, f64::max);
    assert_eq!(bed_speed, 0.0, "no wind inside the bed");
}

#[test]
fn a_run_whose_transport_dies_says_when_in_run_json() {
    // A bed of two rows in still air with three grains dropped from up to
    // 5 mm: they bounce (restitution 0.69), settle within about 0.1 s, and
    // nothing flies after that. run.json says `died` and when; the time is
    // the first sample of the final stretch with no grain airborne, so every
    // later row of the time series has airborne = 0 and the row before has more.
    let (mut s, _) = lattice_scene(full_rows(2, 0.01), 0.01);
    s.physics.gravity_m_s2 = 9.81;
    s.grains.launched_count = 3;
    s.grains.launch_height_m = 0.005;
    s.time.duration_s = 0.3;
    s.output.sample_interval_s = 1e-3;
    s.output.probe_heights_m = vec![0.004];
    let out = temp_out("transport_dies");
    let opts = saltecs::run::RunOptions { out: Some(out.clone()), force: true, threads: 1, progress: false };
    let summary = saltecs::run::run_scene(&load(s), &opts).unwrap();
    assert_eq!(summary.transport, "died", "{summary:?}");
    assert_eq!(summary.airborne_final, 0);
    let died = summary.transport_died_s.expect("a time");
    assert!(died > 0.02 && died < 0.25, "died at {died} s");
    let ts = read_table_parts(&out.join("timeseries"));
    let (t, air) = (f64s(&ts, "time_s"), u64s(&ts, "airborne"));
    let first = t.iter().position(|&x| (x - died).abs() < 1e-9).expect("the time is a sample's");
    assert!(
        first > 0 && air[first - 1] > 0 && air[first..].iter().all(|&a| a == 0),
        "{:?}",
        &air[first.saturating_sub(3)..]
    );
    let json = std::fs::read_to_string(out.join("run.json")).unwrap();
    assert!(json.contains("\"transport\": \"died\"") && json.contains("\"transport_died_s\""), "{json}");
    std::fs::remove_dir_all(&out).unwrap();
}

#[test]
fn transport_watch_tells_sustained_died_and_never() {
    use saltecs::probes::TransportWatch;
    let mut w = TransportWatch::default();
    w.update(0.0, 0);
    assert_eq!(w.died_s(), None, "nothing flew yet: not died");
    w.update(0.1, 5);
    w.update(0.2, 0);
    w.update(0.3, 2);
    assert_eq!(w.died_s(), None, "flying again at the end");
    w.update(0.4, 0);
    w.update(0.5, 0);
    assert_eq!(w.died_s(), Some(0.4));
    assert_eq!(w.airborne_last, 0);
}

#[test]
fn the_profiles_table_carries_the_grain_borne_stress_in_pascals() {
    // Ten grains 1 mm apart in a row at y = 1 mm, moving at (2, 0.5) m/s in
    // a 1 cm box without gravity or gas, for 0.01 s (one profile window):
    // each crosses the planes at 1.5 ... 5.5 mm once, upwards, carrying its
    // x momentum m u up through each. So there the grain-borne stress is
    // -10 m u / (W d T) = -10 m u / (0.01 m x d x 0.01 s), exactly (no force
    // acts); below 1 mm and above 6 mm it is zero; no contacts; and without a
    // gridded gas the fluid stress is null.
    let out = temp_out("stress_columns");
    let mut s = base_scenario();
    s.grains.bed_csv = Some("bed.csv".into());
    s.grains.bed_count = 10;
    s.time.duration_s = 0.01;
    s.output.sample_interval_s = 1e-3;
    s.output.profile_window_s = 0.01;
    s.output.profile_bin_m = 1e-3;
    let mut csv = String::from("id,x_m,y_m,u_m_s,v_m_s,omega_rad_s,diameter_m\n");
    for k in 0..10 {
        csv += &format!("{k},{},0.001,2,0.5,0,{D}\n", 0.0005 + 0.001 * k as f64);
    }
    std::fs::write(out.join("bed.csv"), csv).unwrap();
    let scene = saltecs::scenario::from_scenario(s, out.clone(), &[]).unwrap();
    let run = out.join("run");
    let opts = saltecs::run::RunOptions { out: Some(run.clone()), force: true, threads: 1, progress: false };
    saltecs::run::run_scene(&scene, &opts).unwrap();
    let p = read_table_parts(&run.join("profiles"));
    let (y, grain, contact) = (f64s(&p, "y_m"), f64s(&p, "tau_grain_pa"), f64s(&p, "tau_contact_pa"));
    let fluid = p[0].column_by_name("tau_fluid_pa").unwrap();
    assert_eq!(fluid.null_count(), fluid.len(), "no gridded gas: the fluid stress is null");
    let expect = -10.0 * mass() * 2.0 / (0.01 * D * 0.01);
    for k in 0..y.len() {
        let want = if y[k] > 1e-3 && y[k] < 6e-3 { expect } else { 0.0 };
        assert!((grain[k] - want).abs() <= 1e-9 * expect.abs(), "y {} m: {} Pa, expected {want}", y[k], grain[k]);
        assert_eq!(contact[k], 0.0);
    }
    assert!(y.iter().filter(|&&y| y > 1e-3 && y < 6e-3).count() == 5, "{y:?}");
    std::fs::remove_dir_all(&out).unwrap();
}
