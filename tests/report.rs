//! The report's fits on samples from known distributions, and `run_report` end
//! to end on synthetic run folders written in the output contract's schemas.

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use arrow::array::{ArrayRef, BooleanArray, DictionaryArray, Float64Array, RecordBatch, StringArray, UInt64Array};
use arrow::datatypes::{DataType, Field, Int32Type, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use saltecs::report::fit::{self, EQ43_SIGMA, Model};
use saltecs::report::{Fit, ReportOptions, StartSource, run_report, run_report_with};

const N: usize = 20000;

/// SplitMix64 with Box-Muller normals: deterministic, no dependency.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in (0, 1), never 0 (so ln is finite).
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let (u1, u2) = (self.uniform(), self.uniform());
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    fn lognormal(&mut self, a: f64, b: f64) -> f64 {
        (b.ln() + a * self.normal()).exp()
    }

    fn exponential(&mut self, mean: f64) -> f64 {
        -mean * self.uniform().ln()
    }
}

fn sample(seed: u64, n: usize, mut f: impl FnMut(&mut Rng) -> f64) -> Vec<f64> {
    let mut rng = Rng(seed);
    (0..n).map(|_| f(&mut rng)).collect()
}

fn within(est: f64, se: f64, truth: f64, what: &str) {
    assert!(se > 0.0 && se.is_finite(), "{what}: se {se}");
    assert!((est - truth).abs() < 3.0 * se, "{what}: {est} ± {se}, truth {truth}");
}

fn ks_bound(n: usize) -> f64 {
    1.36 / (n as f64).sqrt()
}

#[test]
fn lognormal_mle_recovers_eq20() {
    let x = sample(1, N, |r| r.lognormal(0.45, 1.3));
    let f = fit::fit_lognormal(&x).unwrap();
    assert_eq!(f.n, N);
    within(f.a, f.a_se, 0.45, "A");
    within(f.b, f.b_se, 1.3, "B");
    within(f.ln_b, f.ln_b_se, 1.3f64.ln(), "ln B");
    assert!((f.a_se - 0.45 / (2.0 * N as f64).sqrt()).abs() < 1e-4);
    let ks = fit::ks_test(&x, |v| f.model().cdf(v)).unwrap();
    assert!(ks.d < ks_bound(N), "D = {}", ks.d);
    assert!(ks.p > 0.05, "p = {}", ks.p);
    let h = fit::histogram_fd(&x).unwrap();
    let r2 = fit::r2_histogram(&h, |v| f.model().cdf(v));
    assert!(r2 > 0.98, "R^2 = {r2}");
    // Non-positive values are outside Eq. (20) and are skipped.
    let mut y = x.clone();
    y.extend([0.0, -1.0, f64::NAN]);
    assert_eq!(fit::fit_lognormal(&y).unwrap().n, N);
}

#[test]
fn exponential_mle_recovers_eq21() {
    let x = sample(2, N, |r| r.exponential(14.0));
    let f = fit::fit_exponential(&x).unwrap();
    within(f.a, f.a_se, 14.0, "A");
    assert!((f.a_se - f.a / (N as f64).sqrt()).abs() < 1e-12);
    let ks = fit::ks_test(&x, |v| f.model().cdf(v)).unwrap();
    assert!(ks.d < ks_bound(N), "D = {}", ks.d);
    let h = fit::histogram_fd(&x).unwrap();
    assert!(fit::r2_histogram(&h, |v| f.model().cdf(v)) > 0.98);
    let m = fit::moments(&x).unwrap();
    assert!((m.skewness - 2.0).abs() < 0.15, "exponential skewness {}", m.skewness);
}

#[test]
fn normal_mle_and_skewness() {
    let x = sample(3, N, |r| 2.0 + 0.7 * r.normal());
    let f = fit::fit_normal(&x).unwrap();
    within(f.mean, f.mean_se, 2.0, "mean");
    within(f.sd, f.sd_se, 0.7, "sd");
    let ks = fit::ks_test(&x, |v| f.model().cdf(v)).unwrap();
    assert!(ks.d < ks_bound(N));
    let h = fit::histogram_fd(&x).unwrap();
    assert!(fit::r2_histogram(&h, |v| f.model().cdf(v)) > 0.98);
    let m = fit::moments(&x).unwrap();
    assert!(m.skewness.abs() < 3.0 * (6.0 / N as f64).sqrt(), "normal skewness {}", m.skewness);
}

#[test]
fn moments_match_hand_values() {
    // mean 4; sample sd sqrt(50/4); m2 = 10, m3 = 36, G1 = sqrt(20)/3 * 36/10^1.5.
    let m = fit::moments(&[1.0, 2.0, 3.0, 4.0, 10.0]).unwrap();
    assert!((m.mean - 4.0).abs() < 1e-12);
    assert!((m.sd - 12.5f64.sqrt()).abs() < 1e-12);
    let g1 = 20f64.sqrt() / 3.0 * 36.0 / 10f64.powf(1.5);
    assert!((m.skewness - g1).abs() < 1e-12, "{} vs {g1}", m.skewness);
    assert!(fit::moments(&[1.0]).is_none());
}

#[test]
fn halfnormal_and_eq43() {
    let x = sample(4, N, |r| 0.8 * r.normal().abs());
    let f = fit::fit_halfnormal(&x).unwrap();
    within(f.sigma, f.sigma_se, 0.8, "sigma");
    // Ascending grains of a normal vertical velocity: v* = v/mean(v) follows Eq. (43).
    let v = sample(5, 2 * N, |r| 0.9 * r.normal());
    let (vs, mean) = fit::nondimensional_ascending(&v);
    assert!((mean - 0.9 * (2.0 / std::f64::consts::PI).sqrt()).abs() < 0.02, "mean v_up {mean}");
    assert!((vs.iter().sum::<f64>() / vs.len() as f64 - 1.0).abs() < 1e-12);
    let g = fit::fit_halfnormal(&vs).unwrap();
    within(g.sigma, g.sigma_se, EQ43_SIGMA, "sigma of v*");
    let eq43 = Model::eq43();
    // Eq. (43)'s own form, (2/pi) exp(-v^2/pi).
    for v in [0.0, 0.5, 1.0, 2.5] {
        let direct = 2.0 / std::f64::consts::PI * (-v * v / std::f64::consts::PI).exp();
        assert!((eq43.pdf(v) - direct).abs() < 1e-12);
    }
    let ks = fit::ks_test(&vs, |v| eq43.cdf(v)).unwrap();
    assert!(ks.d < ks_bound(vs.len()), "D = {}", ks.d);
    let h = fit::histogram_fd(&vs).unwrap();
    assert!(fit::r2_histogram(&h, |v| eq43.cdf(v)) > 0.98);
}

#[test]
fn wrong_models_are_rejected() {
    // An exponential sample against its best log-normal.
    let x = sample(6, N, |r| r.exponential(1.0));
    let ln = fit::fit_lognormal(&x).unwrap().model();
    let ks = fit::ks_test(&x, |v| ln.cdf(v)).unwrap();
    assert!(ks.d > 3.0 * ks_bound(N), "D = {}", ks.d);
    assert!(ks.p < 1e-6, "p = {}", ks.p);
    let h = fit::histogram_fd(&x).unwrap();
    let r2_wrong = fit::r2_histogram(&h, |v| ln.cdf(v));
    let r2_right = fit::r2_histogram(&h, |v| fit::fit_exponential(&x).unwrap().model().cdf(v));
    assert!(r2_wrong < r2_right, "{r2_wrong} vs {r2_right}");
    // v* of an exponential sample is not Eq. (43).
    let (vs, _) = fit::nondimensional_ascending(&x);
    let ks = fit::ks_test(&vs, |v| Model::eq43().cdf(v)).unwrap();
    assert!(ks.p < 1e-6, "p = {}", ks.p);
    // A uniform sample against a normal.
    let u = sample(7, N, |r| r.uniform());
    let nf = fit::fit_normal(&u).unwrap().model();
    assert!(fit::ks_test(&u, |v| nf.cdf(v)).unwrap().p < 1e-6);
}

#[test]
fn kolmogorov_distribution() {
    // Tabulated P(K > x): 0.9639 at 0.5, 0.2700 at 1.0, 0.05 at 1.358.
    assert!((fit::kolmogorov_sf(0.5) - 0.9639).abs() < 1e-3);
    assert!((fit::kolmogorov_sf(1.0) - 0.2700).abs() < 1e-3);
    assert!((fit::kolmogorov_sf(1.358) - 0.05).abs() < 1e-3);
    assert_eq!(fit::kolmogorov_sf(0.0), 1.0);
    assert!(fit::kolmogorov_sf(5.0) < 1e-20);
    // The two series meet at the switch.
    assert!((fit::kolmogorov_sf(1.1799999) - fit::kolmogorov_sf(1.18)).abs() < 1e-7);
}

#[test]
fn histogram_and_binning() {
    let x = sample(8, N, |r| r.normal());
    let h = fit::histogram_fd(&x).unwrap();
    assert_eq!(h.counts.iter().sum::<u64>() as usize, N);
    assert_eq!(h.edges.len(), h.bins() + 1);
    let area: f64 = (0..h.bins()).map(|i| h.density[i] * (h.edges[i + 1] - h.edges[i])).sum();
    assert!((area - 1.0).abs() < 1e-9);
    let bins = fit::freedman_diaconis_bins(&x);
    assert!((5..=200).contains(&bins));
    // Values outside the edges count in the total only.
    let h = fit::histogram_on(&[0.5, 1.5, 2.5, 9.0], &[0.0, 1.0, 2.0, 3.0]);
    assert_eq!(h.counts, vec![1, 1, 1]);
    assert_eq!(h.total, 4);
    assert!((h.density[0] - 0.25).abs() < 1e-12);
}

#[test]
fn eq25_decay_fit() {
    let d = 3.3e-4;
    let z: Vec<f64> = (0..40).map(|i| 0.0025 + 0.005 * i as f64).collect();
    // Above 2 cm an exact exponential with a = 0.04; below, the excess the paper sees.
    let q: Vec<f64> = z.iter().map(|z| 0.3 * (-0.04 * z / d).exp() * if *z < 0.02 { 3.0 } else { 1.0 }).collect();
    let f = fit::fit_exp_decay(&z, &q, d, 0.02).unwrap();
    assert_eq!(f.n, z.iter().filter(|z| **z > 0.02).count());
    assert!((f.a - 0.04).abs() < 1e-9, "a = {}", f.a);
    assert!((f.q0 - 0.3).abs() < 1e-9);
    assert!((f.decay_length_m - d / 0.04).abs() < 1e-12);
    assert!(f.r2 > 1.0 - 1e-12);
    // Noise gives a finite se that covers the truth.
    let mut rng = Rng(9);
    let qn: Vec<f64> = q.iter().map(|q| q * (0.1 * rng.normal()).exp()).collect();
    let g = fit::fit_exp_decay(&z, &qn, d, 0.02).unwrap();
    within(g.a, g.a_se, 0.04, "a with noise");
    assert!(fit::fit_exp_decay(&z[..4], &q[..4], d, 0.02).is_none());
}

// ---------------------------------------------------------------------------
// End to end: synthetic run folders.

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("saltecs-report-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

fn dict() -> DataType {
    DataType::Dictionary(Box::new(DataType::Int32), Box::new(DataType::Utf8))
}

fn f64_col(v: &[f64]) -> ArrayRef {
    Arc::new(Float64Array::from(v.to_vec()))
}

fn u64_col(v: &[u64]) -> ArrayRef {
    Arc::new(UInt64Array::from(v.to_vec()))
}

fn dict_col(v: &[&str]) -> ArrayRef {
    Arc::new(v.iter().copied().collect::<DictionaryArray<Int32Type>>())
}

fn write_part(dir: &Path, part: usize, schema: &SchemaRef, cols: Vec<ArrayRef>) {
    fs::create_dir_all(dir).unwrap();
    let file = fs::File::create(dir.join(format!("part-{part:05}.parquet"))).unwrap();
    let mut w = ArrowWriter::try_new(file, schema.clone(), None).unwrap();
    if cols.first().is_some_and(|c| !c.is_empty()) {
        w.write(&RecordBatch::try_new(schema.clone(), cols).unwrap()).unwrap();
    }
    w.close().unwrap();
}

fn events_schema() -> SchemaRef {
    let f = |n: &str| Field::new(n, DataType::Float64, false);
    Arc::new(Schema::new(vec![
        Field::new("method", dict(), false),
        Field::new("kind", dict(), false),
        f("time_s"),
        Field::new("step", DataType::UInt64, false),
        Field::new("grain_id", DataType::UInt64, false),
        f("z_above_bed_m"),
        f("u_m_s"),
        f("v_m_s"),
        f("speed_m_s"),
        f("angle_deg"),
        f("spin_rad_s"),
    ]))
}

/// Events: impact speeds log-normal (A = 0.4, B = 1.5 m/s for crossing, B = 1.2 for snapshot),
/// lift-off speeds log-normal (A = 0.6, B = 0.8), angles exponential (mean 12 and 25 deg).
/// Rows before t = 1 s have absurd values that the statistics start must drop.
fn write_events(dir: &Path, rng: &mut Rng, part: usize, t0: f64, t1: f64, n: usize) {
    let mut cols: (Vec<&str>, Vec<&str>, Vec<f64>, Vec<u64>) = Default::default();
    let mut vals: Vec<[f64; 6]> = Vec::new();
    for i in 0..n {
        let method = if i % 2 == 0 { "crossing" } else { "snapshot" };
        let impact = (i / 2) % 2 == 0;
        let t = t0 + (t1 - t0) * i as f64 / n as f64;
        let (speed, angle) = if t < 1.0 {
            (100.0, 90.0)
        } else if impact {
            (rng.lognormal(0.4, if method == "crossing" { 1.5 } else { 1.2 }), rng.exponential(12.0))
        } else {
            (rng.lognormal(0.6, 0.8), rng.exponential(25.0))
        };
        let a = angle.to_radians();
        let v = if impact { -speed * a.sin() } else { speed * a.sin() };
        vals.push([1e-3, speed * a.cos(), v, speed, angle, 0.0]);
        cols.0.push(method);
        cols.1.push(if impact { "impact" } else { "lift_off" });
        cols.2.push(t);
        cols.3.push(i as u64);
    }
    let col = |k: usize| f64_col(&vals.iter().map(|v| v[k]).collect::<Vec<_>>());
    write_part(
        dir,
        part,
        &events_schema(),
        vec![
            dict_col(&cols.0),
            dict_col(&cols.1),
            f64_col(&cols.2),
            u64_col(&cols.3),
            u64_col(&cols.3),
            col(0),
            col(1),
            col(2),
            col(3),
            col(4),
            col(5),
        ],
    );
}

fn probes_schema() -> SchemaRef {
    let f = |n: &str| Field::new(n, DataType::Float64, false);
    Arc::new(Schema::new(vec![
        Field::new("probe", dict(), false),
        f("z_probe_m"),
        f("time_s"),
        Field::new("step", DataType::UInt64, false),
        Field::new("grain_id", DataType::UInt64, false),
        f("z_above_bed_m"),
        f("u_m_s"),
        f("v_m_s"),
        f("spin_rad_s"),
    ]))
}

/// Probes at 4, 20, 80 mm: u normal (mean 1 + 20 z, sd 0.5), v normal (mean 0, sd 0.6).
fn write_probes(dir: &Path, rng: &mut Rng, n_per_probe: usize) {
    let names = ["z_4mm", "z_20mm", "z_80mm"];
    let zs = [0.004, 0.02, 0.08];
    let (mut probe, mut z, mut t, mut id, mut u, mut v) = (vec![], vec![], vec![], vec![], vec![], vec![]);
    for i in 0..3 * n_per_probe {
        let k = i % 3;
        probe.push(names[k]);
        z.push(zs[k]);
        t.push(1.0 + i as f64 * 1e-4);
        id.push(i as u64);
        u.push(1.0 + 20.0 * zs[k] + 0.5 * rng.normal());
        v.push(0.6 * rng.normal());
    }
    let zeros = vec![0.0; z.len()];
    write_part(
        dir,
        0,
        &probes_schema(),
        vec![
            dict_col(&probe),
            f64_col(&z),
            f64_col(&t),
            u64_col(&id),
            u64_col(&id),
            f64_col(&z),
            f64_col(&u),
            f64_col(&v),
            f64_col(&zeros),
        ],
    );
}

fn profiles_schema() -> SchemaRef {
    let f = |n: &str, null| Field::new(n, DataType::Float64, null);
    Arc::new(Schema::new(vec![
        f("time_s", false),
        f("window_start_s", false),
        Field::new("samples", DataType::UInt64, false),
        f("y_m", false),
        f("z_above_bed_m", false),
        f("concentration", false),
        f("void_fraction", false),
        f("grain_u_m_s", true),
        f("grain_v_m_s", true),
        f("q_kg_m2_s", false),
        f("q_v_up_kg_m2_s", false),
        f("gas_u_m_s", true),
        f("k_m2_s2", true),
        f("epsilon_m2_s3", true),
    ]))
}

/// Profiles in fixed y bins over a bed at y = 2.5 mm that moves a little between
/// windows: q_v = 0.4 exp(-0.05 z / d_p); the window ending at 0.5 s (before
/// the start) has q_v = 1000.
fn write_profiles(dir: &Path) {
    let d = 3.3e-4;
    let mut c: Vec<Vec<f64>> = vec![Vec::new(); 14];
    for (w, t) in [0.5, 1.5, 2.0].iter().enumerate() {
        let bed = 0.0025 + 1e-4 * w as f64;
        for b in 0..60 {
            let y = 0.0005 + 0.002 * b as f64;
            let z = y - bed;
            if z <= 0.0 {
                continue;
            }
            let q = if *t < 1.0 { 1000.0 } else { 0.4 * (-0.05 * z / d).exp() };
            for (k, v) in [*t, t - 0.5, 100.0, y, z, 0.01, 0.99, 1.0, 0.0, 2.0 * q, q, 5.0, 0.1, 1.0].iter().enumerate()
            {
                c[k].push(*v);
            }
        }
    }
    let mut cols: Vec<ArrayRef> = c.iter().map(|v| f64_col(v)).collect();
    cols[2] = u64_col(&c[2].iter().map(|v| *v as u64).collect::<Vec<_>>());
    // Nullable columns carry nulls, as a window without grains would.
    cols[7] = Arc::new(Float64Array::from(
        c[7].iter().enumerate().map(|(i, v)| (i % 5 != 0).then_some(*v)).collect::<Vec<_>>(),
    ));
    write_part(dir, 0, &profiles_schema(), cols);
}

fn write_timeseries(dir: &Path) {
    let f = |n: &str| Field::new(n, DataType::Float64, false);
    let u = |n: &str| Field::new(n, DataType::UInt64, false);
    let schema = Arc::new(Schema::new(vec![
        f("time_s"),
        u("step"),
        f("kinetic_energy_j"),
        f("max_overlap_frac_dp"),
        u("contacts"),
        u("airborne"),
        f("bed_surface_m"),
        f("flux_kg_m_s"),
        f("particle_steps_per_s"),
        Field::new("steady", DataType::Boolean, false),
    ]));
    let t: Vec<f64> = (0..30).map(|i| i as f64 * 0.1).collect();
    let k: Vec<u64> = (0..30).collect();
    let c = |v: f64| f64_col(&vec![v; 30]);
    let steady: ArrayRef = Arc::new(BooleanArray::from(t.iter().map(|t| *t >= 1.0).collect::<Vec<_>>()));
    write_part(
        dir,
        0,
        &schema,
        vec![f64_col(&t), u64_col(&k), c(1e-6), c(0.01), u64_col(&k), u64_col(&k), c(0.0025), c(0.02), c(1e6), steady],
    );
}

fn find<'a>(fits: &'a [Fit], quantity: &str, source: &str) -> &'a Fit {
    fits.iter()
        .find(|f| f.quantity == quantity && f.source == source)
        .unwrap_or_else(|| panic!("no fit {quantity} {source}"))
}

fn png_size(path: &Path) -> (u32, u32) {
    let b = fs::read(path).unwrap();
    assert_eq!(&b[1..4], b"PNG", "{} is not a PNG", path.display());
    let w = u32::from_be_bytes(b[16..20].try_into().unwrap());
    let h = u32::from_be_bytes(b[20..24].try_into().unwrap());
    (w, h)
}

#[test]
fn report_end_to_end() {
    let out = temp_dir("full");
    fs::write(
        out.join("run.json"),
        r#"{"name": "synthetic", "statistics_start_s": 1.0, "grain_diameter_m": 0.00033,
            "probe_heights_m": [0.004, 0.02, 0.08], "other": {"ignored": true}}"#,
    )
    .unwrap();
    let mut rng = Rng(42);
    write_events(&out.join("events"), &mut rng, 0, 0.0, 2.0, 40000);
    write_events(&out.join("events"), &mut rng, 1, 2.0, 3.0, 20000);
    // A part being written: must be ignored (it is not even Parquet).
    fs::write(out.join("events/.part-00002.parquet.tmp"), b"garbage").unwrap();
    write_probes(&out.join("probes"), &mut rng, 8000);
    write_profiles(&out.join("profiles"));
    write_timeseries(&out.join("timeseries"));

    let r = run_report(&out, None).unwrap();
    assert_eq!(r.name, "synthetic");
    assert_eq!(r.start_source, StartSource::RunJson);
    assert_eq!(r.start_s, 1.0);
    assert!(r.no_samples.is_empty(), "{:?}", r.no_samples);

    // Events: 40000 rows after t = 1 s, a quarter per (method, kind).
    let f = find(&r.fits, "impact_speed", "events/crossing");
    assert_eq!(f.model, "lognormal_eq20");
    assert_eq!(f.n, 10000);
    within(f.p1, f.p1_se, 0.4, "A impact crossing");
    within(f.p2.unwrap(), f.p2_se.unwrap(), 1.5, "B impact crossing");
    assert!(f.r2 > 0.95, "R^2 {}", f.r2);
    assert!(f.ks_d.unwrap() < ks_bound(10000));
    let f = find(&r.fits, "impact_speed", "events/snapshot");
    within(f.p2.unwrap(), f.p2_se.unwrap(), 1.2, "B impact snapshot");
    let f = find(&r.fits, "lift_off_speed", "events/crossing");
    within(f.p1, f.p1_se, 0.6, "A lift-off");
    within(f.p2.unwrap(), f.p2_se.unwrap(), 0.8, "B lift-off");
    let f = find(&r.fits, "impact_angle", "events/snapshot");
    assert_eq!(f.model, "exponential_eq21");
    within(f.p1, f.p1_se, 12.0, "impact angle");
    let f = find(&r.fits, "lift_off_angle", "events/crossing");
    within(f.p1, f.p1_se, 25.0, "lift-off angle");

    // Probes.
    for (name, z) in [("z_4mm", 0.004), ("z_20mm", 0.02), ("z_80mm", 0.08)] {
        let src = format!("probes/{name}");
        let u = find(&r.fits, "u", &src);
        assert_eq!(u.z_probe_m, Some(z));
        assert_eq!(u.n, 8000);
        within(u.p1, u.p1_se, 1.0 + 20.0 * z, "mean u");
        within(u.p2.unwrap(), u.p2_se.unwrap(), 0.5, "sd u");
        assert!(u.skewness.unwrap().abs() < 0.1);
        let v = find(&r.fits, "v", &src);
        within(v.p2.unwrap(), v.p2_se.unwrap(), 0.6, "sd v");
        let vs = find(&r.fits, "ascending_v_star", &src);
        assert_eq!(vs.model, "halfnormal_eq43");
        within(vs.p1, vs.p1_se, EQ43_SIGMA, "sigma v*");
        within(vs.p2.unwrap(), vs.p2_se.unwrap(), 0.6 * (2.0 / std::f64::consts::PI).sqrt(), "mean v_up");
        assert!(vs.r2 > 0.95 && vs.ks_p.unwrap() > 1e-3, "R^2 {} p {:?}", vs.r2, vs.ks_p);
    }

    // q_v decay: exact exponential above 2 cm, and the early window is excluded.
    let q = find(&r.fits, "q_v_decay", "profiles");
    assert_eq!(q.model, "exponential_eq25");
    assert!((q.p1 - 0.05).abs() < 1e-6, "a = {}", q.p1);
    assert!((q.p2.unwrap() - 3.3e-4 / 0.05).abs() < 1e-8);
    assert!(q.r2 > 0.999999);

    // fits.parquet round trip.
    let rd = out.join("report");
    let file = fs::File::open(rd.join("fits.parquet")).unwrap();
    let batches: Vec<RecordBatch> =
        ParquetRecordBatchReaderBuilder::try_new(file).unwrap().build().unwrap().map(|b| b.unwrap()).collect();
    let rows: usize = batches.iter().map(|b| b.num_rows()).sum();
    assert_eq!(rows, r.fits.len());
    assert_eq!(rows, 4 * 2 + 3 * 3 + 1);
    let b = &batches[0];
    assert_eq!(b.schema().fields().len(), 17);
    let quantity = b.column_by_name("quantity").unwrap().as_any().downcast_ref::<StringArray>().unwrap();
    let p1 = b.column_by_name("p1").unwrap().as_any().downcast_ref::<Float64Array>().unwrap();
    let n = b.column_by_name("n").unwrap().as_any().downcast_ref::<UInt64Array>().unwrap();
    for (i, f) in r.fits.iter().enumerate() {
        assert_eq!(quantity.value(i), f.quantity);
        assert_eq!(p1.value(i), f.p1);
        assert_eq!(n.value(i), f.n);
    }

    // report.md and the figures.
    let md = fs::read_to_string(rd.join("report.md")).unwrap();
    assert!(md.contains("# Report: synthetic"));
    assert!(md.contains("statistics_start_s"));
    assert!(md.contains("Freedman-Diaconis"));
    assert!(!md.contains("no samples"), "{md}");
    for fig in [
        "fig06_impact_speed.png",
        "fig07_lift_off_speed.png",
        "fig09_impact_angle.png",
        "fig10_lift_off_angle.png",
        "fig12_u_at_heights.png",
        "fig14_v_at_heights.png",
        "fig16_q_v_profile.png",
        "fig17_ascending_v.png",
        "fig19_v_star_eq43.png",
    ] {
        assert!(md.contains(&format!("]({fig})")), "report.md links {fig}");
        let (w, h) = png_size(&rd.join(fig));
        assert!(w >= 800 && h >= 500, "{fig} is {w} x {h}");
    }
    assert_eq!(png_size(&rd.join("fig06_impact_speed.png")), (800, 600));
    assert_eq!(r.plots.len(), 9);

    // --from overrides run.json and takes in the early, absurd rows.
    let r0 = run_report(&out, Some(0.0)).unwrap();
    assert_eq!(r0.start_source, StartSource::Cli);
    let f0 = find(&r0.fits, "impact_speed", "events/crossing");
    assert_eq!(f0.n, 15000);
    assert!(f0.p2.unwrap() > 2.0, "B with the transient {}", f0.p2.unwrap());
    let q0 = find(&r0.fits, "q_v_decay", "profiles");
    assert!((q0.p1 - 0.05).abs() > 1e-3, "the 0.5 s window must change the profile");
    // A report rewrites its folder's files.
    let again = run_report(&out, None).unwrap();
    // (Debug strings, since the q_v_decay row's NaN mean is not equal to itself.)
    assert_eq!(format!("{:?}", again.fits), format!("{:?}", r.fits));

    // Charts without text still come out.
    let nt = run_report_with(&out, &ReportOptions { from: None, draw_text: false }).unwrap();
    assert!(nt.font.is_none());
    assert_eq!(nt.plots.len(), 9);
    assert!(fs::read_to_string(rd.join("report.md")).unwrap().contains("without text"));
    let _ = fs::remove_dir_all(&out);
}

#[test]
fn report_without_samples() {
    // statistics_start_s null (never steady), an events table with an empty part,
    // no probes, profiles or timeseries at all.
    let out = temp_dir("empty");
    fs::write(out.join("run.json"), r#"{"name": "calm", "statistics_start_s": null}"#).unwrap();
    write_part(&out.join("events"), 0, &events_schema(), vec![]);
    let r = run_report(&out, None).unwrap();
    assert_eq!(r.start_source, StartSource::NeverSteady);
    assert_eq!(r.start_s, 0.0);
    assert!(r.fits.is_empty());
    assert!(r.plots.is_empty());
    assert!(r.no_samples.iter().any(|s| s == "impact_speed (events/crossing)"), "{:?}", r.no_samples);
    let md = fs::read_to_string(out.join("report/report.md")).unwrap();
    assert!(md.contains("no samples"));
    assert!(md.contains("never detected"));
    assert!(md.contains("grain_diameter_m"));
    assert!(out.join("report/fits.parquet").is_file());
    // No run.json at all, and not even the events folder.
    let bare = temp_dir("bare");
    let r = run_report(&bare, None).unwrap();
    assert_eq!(r.start_source, StartSource::Default);
    assert!(r.name.starts_with("saltecs-report-"));
    assert!(fs::read_to_string(bare.join("report/report.md")).unwrap().contains("no samples"));
    // Not a folder: an error, not a panic.
    assert!(run_report(&bare.join("nope"), None).is_err());
    let _ = fs::remove_dir_all(&out);
    let _ = fs::remove_dir_all(&bare);
}
