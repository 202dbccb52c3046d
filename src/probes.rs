//! The built-in probes, written with the public [`Probe`] trait:
//!
//! - [`ImpactBand`] -> `events/`: grains in the band just above the bed
//!   (paper Sec. 4.2-4.3), as snapshots at each sampling instant (the paper's
//!   way) and as crossings of the band's top plane (flux-weighted);
//! - [`HeightProbes`] -> `probes/`: every grain in a thin band around each
//!   probe height above the bed (Sec. 4.4);
//! - [`Profiles`] -> `profiles/`: window averages along x of gas and grain
//!   quantities against height (Fig. 4, Fig. 16);
//! - [`TimeSeries`] -> `timeseries/`: one row per sample, and the steady state.

use std::collections::{BTreeMap, VecDeque};
use std::sync::Arc;
use std::time::Instant;

use arrow::array::{ArrayRef, BooleanArray, DictionaryArray, Float64Array, RecordBatch, UInt64Array};
use arrow::datatypes::{DataType, Field, Int32Type, Schema, SchemaRef};
use arrow::error::ArrowError;
use saltecs_components::scenario::{GasModel, Scenario};
use saltecs_components::*;

use crate::probe::{Probe, SampleContext};

fn f64_col(v: Vec<f64>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}
fn u64_col(v: Vec<u64>) -> ArrayRef {
    Arc::new(UInt64Array::from(v))
}
fn opt_col(v: Vec<Option<f64>>) -> ArrayRef {
    Arc::new(Float64Array::from(v))
}
/// A dictionary-encoded string column: a kind repeated over many rows costs a few bits each.
fn dict_col(v: Vec<&str>) -> ArrayRef {
    Arc::new(v.into_iter().collect::<DictionaryArray<Int32Type>>())
}
fn dict_field(name: &str) -> Field {
    Field::new(name, DataType::Dictionary(Box::new(DataType::Int32), Box::new(DataType::Utf8)), false)
}
fn f64_field(name: &str) -> Field {
    Field::new(name, DataType::Float64, false)
}
fn u64_field(name: &str) -> Field {
    Field::new(name, DataType::UInt64, false)
}

/// Angle of a velocity from the horizontal [degrees], `atan2(|v|, u)` in [0, 180].
pub fn angle_from_horizontal_deg(vel: DVec2) -> f64 {
    vel.y.abs().atan2(vel.x).to_degrees()
}

/// Label of a probe height, e.g. `z_4mm` for 0.004 m.
pub fn probe_label(z_m: f64) -> String {
    let mm = format!("{:.3}", z_m * 1000.0);
    let mm = mm.trim_end_matches('0').trim_end_matches('.');
    format!("z_{mm}mm")
}

// ---------------------------------------------------------------- events

/// Method of an `events` row.
pub const SNAPSHOT: &str = "snapshot";
/// Method of an `events` row: a crossing of the band's top plane.
pub const CROSSING: &str = "crossing";
/// Kind of an `events` row: moving down (v < 0).
pub const IMPACT: &str = "impact";
/// Kind of an `events` row: moving up (v > 0).
pub const LIFT_OFF: &str = "lift_off";

/// Impact and lift-off (paper Sec. 4.2-4.3), table `events`.
///
/// - `snapshot` rows: at each sampling instant, every mobile grain whose centre
///   is between the bed surface and `band_m` above it, `impact` when it moves
///   down, `lift_off` when it moves up (grains with v = 0 exactly are skipped).
///   A grain is counted once per sample while it stays in the band, so slow
///   grains weigh more: the paper's concentration-weighted statistics.
/// - `crossing` rows: at every gas step, each grain whose centre crossed the
///   plane `band_m` above the bed since the last gas step, downwards (`impact`)
///   or upwards (`lift_off`): each passage counted once, a flux-weighted
///   statistic. Both positions are compared with the current plane, so a bed
///   surface that moves between samples does not make resting grains "cross".
pub struct ImpactBand {
    band_m: f64,
    /// Height of each grain at the previous gas step, by grain id [m] (NaN: unknown).
    prev_y: Vec<f64>,
    /// Rows written per `method/kind` (the engine's own count, to check the tables against).
    pub counts: BTreeMap<String, u64>,
}

impl ImpactBand {
    pub fn new(band_m: f64) -> ImpactBand {
        ImpactBand { band_m, prev_y: Vec::new(), counts: BTreeMap::new() }
    }
}

#[derive(Default)]
struct EventRows {
    method: Vec<&'static str>,
    kind: Vec<&'static str>,
    time: Vec<f64>,
    step: Vec<u64>,
    id: Vec<u64>,
    z: Vec<f64>,
    u: Vec<f64>,
    v: Vec<f64>,
    speed: Vec<f64>,
    angle: Vec<f64>,
    spin: Vec<f64>,
}

impl EventRows {
    fn push(&mut self, method: &'static str, ctx: &SampleContext, k: usize) {
        let g = ctx.grains;
        let vel = g.vel[k];
        self.method.push(method);
        self.kind.push(if vel.y < 0.0 { IMPACT } else { LIFT_OFF });
        self.time.push(ctx.time_s);
        self.step.push(ctx.step);
        self.id.push(g.id[k] as u64);
        self.z.push(ctx.z_above_bed(k));
        self.u.push(vel.x);
        self.v.push(vel.y);
        self.speed.push(vel.length());
        self.angle.push(angle_from_horizontal_deg(vel));
        self.spin.push(g.omega[k]);
    }
}

impl Probe for ImpactBand {
    fn table(&self) -> String {
        "events".into()
    }

    fn schema(&self) -> SchemaRef {
        Arc::new(Schema::new(vec![
            dict_field("method"),
            dict_field("kind"),
            f64_field("time_s"),
            u64_field("step"),
            u64_field("grain_id"),
            f64_field("z_above_bed_m"),
            f64_field("u_m_s"),
            f64_field("v_m_s"),
            f64_field("speed_m_s"),
            f64_field("angle_deg"),
            f64_field("spin_rad_s"),
        ]))
    }

    fn interval_s(&self) -> Option<f64> {
        None // crossings are looked for at every gas step
    }

    fn sample(&mut self, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
        let g = ctx.grains;
        let plane = ctx.bed.y_m + self.band_m;
        let mut rows = EventRows::default();
        if self.prev_y.is_empty() {
            let max_id = g.id.iter().copied().max().map_or(0, |m| m as usize + 1);
            self.prev_y = vec![f64::NAN; max_id];
        }
        for k in 0..g.len() {
            if g.is_fixed(k) {
                continue;
            }
            let y = g.pos[k].y;
            let prev = std::mem::replace(&mut self.prev_y[g.id[k] as usize], y);
            let down = prev >= plane && y < plane;
            let up = prev < plane && y >= plane;
            if down || up {
                rows.push(CROSSING, ctx, k);
            }
            if ctx.sample_due {
                let z = y - ctx.bed.y_m;
                if (0.0..=self.band_m).contains(&z) && g.vel[k].y != 0.0 {
                    rows.push(SNAPSHOT, ctx, k);
                }
            }
        }
        if rows.time.is_empty() {
            return Ok(None);
        }
        for (m, k) in rows.method.iter().zip(&rows.kind) {
            *self.counts.entry(format!("{m}/{k}")).or_default() += 1;
        }
        let r = rows;
        let cols = vec![
            dict_col(r.method),
            dict_col(r.kind),
            f64_col(r.time),
            u64_col(r.step),
            u64_col(r.id),
            f64_col(r.z),
            f64_col(r.u),
            f64_col(r.v),
            f64_col(r.speed),
            f64_col(r.angle),
            f64_col(r.spin),
        ];
        RecordBatch::try_new(self.schema(), cols).map(Some)
    }

    fn save_state(&self) -> serde_json::Value {
        let st = EventsState { prev_y_m: self.prev_y.clone(), counts: self.counts.clone() };
        serde_json::to_value(st).unwrap_or_default()
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), String> {
        let st: EventsState = state_of(state, "events")?;
        (self.prev_y, self.counts) = (st.prev_y_m, st.counts);
        Ok(())
    }
}

/// What [`ImpactBand`] carries between samples (NaN heights, not seen yet, as null).
#[derive(serde::Serialize, serde::Deserialize)]
struct EventsState {
    #[serde(with = "saltecs_components::nan_as_null")]
    prev_y_m: Vec<f64>,
    counts: BTreeMap<String, u64>,
}

/// A probe's saved state, parsed, or an error that names the table.
fn state_of<T: serde::de::DeserializeOwned>(state: &serde_json::Value, table: &str) -> Result<T, String> {
    serde_json::from_value(state.clone()).map_err(|e| format!("the checkpoint's state of the table `{table}`: {e}"))
}

// ---------------------------------------------------------------- probes

/// Velocity probes at heights above the bed (paper Sec. 4.4), table `probes`:
/// at each sampling instant, every mobile grain whose centre lies within
/// `band_m / 2` of a probe height above the bed surface.
pub struct HeightProbes {
    heights_m: Vec<f64>,
    labels: Vec<String>,
    band_m: f64,
    /// Rows written and the sum of their `u_m_s`, per probe label (the engine's
    /// own count, to check the tables against).
    pub counts: BTreeMap<String, (u64, f64)>,
}

impl HeightProbes {
    pub fn new(heights_m: &[f64], band_m: f64) -> HeightProbes {
        HeightProbes {
            heights_m: heights_m.to_vec(),
            labels: heights_m.iter().map(|&z| probe_label(z)).collect(),
            band_m,
            counts: BTreeMap::new(),
        }
    }
}

impl Probe for HeightProbes {
    fn table(&self) -> String {
        "probes".into()
    }

    fn schema(&self) -> SchemaRef {
        Arc::new(Schema::new(vec![
            dict_field("probe"),
            f64_field("z_probe_m"),
            f64_field("time_s"),
            u64_field("step"),
            u64_field("grain_id"),
            f64_field("z_above_bed_m"),
            f64_field("u_m_s"),
            f64_field("v_m_s"),
            f64_field("spin_rad_s"),
        ]))
    }

    fn interval_s(&self) -> Option<f64> {
        None // at the scene's sampling instants (`ctx.sample_due`), with the write-back and the bed surface
    }

    fn sample(&mut self, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
        if !ctx.sample_due {
            return Ok(None);
        }
        let g = ctx.grains;
        let (mut probe, mut zp, mut id, mut z, mut u, mut v, mut spin) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (h, label) in self.heights_m.iter().zip(&self.labels) {
            for k in 0..g.len() {
                let zk = ctx.z_above_bed(k);
                if (zk - h).abs() <= 0.5 * self.band_m && !g.is_fixed(k) {
                    probe.push(label.as_str());
                    let c = self.counts.entry(label.clone()).or_default();
                    c.0 += 1;
                    c.1 += g.vel[k].x;
                    zp.push(*h);
                    id.push(g.id[k] as u64);
                    z.push(zk);
                    u.push(g.vel[k].x);
                    v.push(g.vel[k].y);
                    spin.push(g.omega[k]);
                }
            }
        }
        if id.is_empty() {
            return Ok(None);
        }
        let n = id.len();
        let cols = vec![
            dict_col(probe),
            f64_col(zp),
            f64_col(vec![ctx.time_s; n]),
            u64_col(vec![ctx.step; n]),
            u64_col(id),
            f64_col(z),
            f64_col(u),
            f64_col(v),
            f64_col(spin),
        ];
        RecordBatch::try_new(self.schema(), cols).map(Some)
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::json!({ "counts": self.counts })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), String> {
        #[derive(serde::Deserialize)]
        struct S {
            counts: BTreeMap<String, (u64, f64)>,
        }
        self.counts = state_of::<S>(state, "probes")?.counts;
        Ok(())
    }
}

// ---------------------------------------------------------------- profiles

/// Profiles against height, averaged along x and over windows of
/// `window_s`, table `profiles` (one row per bin per window). Bins are fixed
/// in y (`bin_m` high, from the wall up); `z_above_bed_m` is the bin centre
/// minus the window's mean bed surface.
///
/// Per bin: the solid volume fraction (each grain's sphere cut exactly by the
/// bin), its complement the void fraction, the mass-weighted mean grain
/// velocity of the grains centred in the bin, the horizontal mass flux
/// density `q = sum m u / (W dz d)` and the upward one `q_v = sum_{v>0} m v / (W dz d)`
/// [kg/(m^2 s)], with `W` the width and `d` the depth of the 2D box (one grain
/// diameter); and the gas velocity, k and epsilon of the gas row holding the
/// bin centre, averaged along x (null where the gas model has no such field).
/// And the shear-stress profile through the plane at the bin centre, each
/// gas step of the window (`systems::stress`): the gas model's shear stress
/// `tau_fluid_pa` (null without a gridded gas), the grain-borne stress
/// `tau_grain_pa` (the x-momentum the grains carry down through the plane
/// per unit area and time, plus the contact forces across it) and its
/// contact part `tau_contact_pa`. At steady state the two add to the top
/// stress at every height (to within the window's noise).
pub struct Profiles {
    bin_m: f64,
    bins: usize,
    depth_m: f64,
    window_s: f64,
    interval_s: f64,
    model: GasModel,
    acc: ProfileSums,
    /// Gas step [s] and cross-section `W d` [m^2], for the stress profile.
    gas_step_s: f64,
    area_m2: f64,
    /// The stress sums (gas steps, crossings, contacts, fluid) when the last window closed.
    stress_at_close: (u64, Vec<f64>, Vec<f64>, Vec<f64>),
}

#[derive(Clone, serde::Serialize, serde::Deserialize)]
struct ProfileSums {
    start_s: Option<f64>,
    samples: u64,
    bed_sum_m: f64,
    solid: Vec<f64>,
    mass: Vec<f64>,
    mom_u: Vec<f64>,
    mom_v: Vec<f64>,
    mom_v_up: Vec<f64>,
    gas_u: Vec<f64>,
    gas_k: Vec<f64>,
    gas_eps: Vec<f64>,
}

impl ProfileSums {
    fn zeroed(n: usize) -> ProfileSums {
        let z = vec![0.0; n];
        ProfileSums {
            start_s: None,
            samples: 0,
            bed_sum_m: 0.0,
            solid: z.clone(),
            mass: z.clone(),
            mom_u: z.clone(),
            mom_v: z.clone(),
            mom_v_up: z.clone(),
            gas_u: z.clone(),
            gas_k: z.clone(),
            gas_eps: z,
        }
    }
}

impl Profiles {
    pub fn new(s: &Scenario) -> Profiles {
        let o = &s.output;
        let bins = (s.domain.height_m / o.profile_bin_m).ceil() as usize;
        Profiles {
            bin_m: o.profile_bin_m,
            bins,
            depth_m: s.grains.diameter_m,
            window_s: o.profile_window_s,
            interval_s: o.sample_interval_s,
            model: s.physics.gas,
            acc: ProfileSums::zeroed(bins),
            gas_step_s: s.time.gas_step_s(),
            area_m2: s.domain.width_m * s.grains.diameter_m,
            stress_at_close: (0, vec![0.0; bins], vec![0.0; bins], vec![0.0; bins]),
        }
    }

    /// The window's shear-stress profile from the engine's running sums
    /// (`systems::stress`): the fluid's and the grains' (crossings plus
    /// contacts), and the contacts' part [Pa], per bin centre; the sums are
    /// then kept as the next window's start.
    fn close_stress(&mut self, ctx: &SampleContext) -> (Vec<Option<f64>>, Vec<f64>, Vec<f64>) {
        let n = self.bins;
        let Some(st) = ctx.world.get_resource::<StressSums>() else {
            return (vec![None; n], vec![0.0; n], vec![0.0; n]);
        };
        let (steps0, cross0, contact0, fluid0) = &self.stress_at_close;
        let steps = (st.steps - steps0).max(1) as f64;
        let gridded = matches!(self.model, GasModel::Column | GasModel::SimplecKEpsilon);
        let fluid = (0..n).map(|b| gridded.then(|| (st.fluid_pa[b] - fluid0[b]) / steps)).collect();
        let contact: Vec<f64> = (0..n).map(|b| (st.contact_n[b] - contact0[b]) / (steps * self.area_m2)).collect();
        let grain = (0..n)
            .map(|b| (st.crossing_n_s[b] - cross0[b]) / (steps * self.gas_step_s * self.area_m2) + contact[b])
            .collect();
        self.stress_at_close = (st.steps, st.crossing_n_s.clone(), st.contact_n.clone(), st.fluid_pa.clone());
        (fluid, grain, contact)
    }

    fn reset(&mut self) {
        self.acc = ProfileSums::zeroed(self.bins);
    }

    fn accumulate(&mut self, ctx: &SampleContext) {
        let g = ctx.grains;
        let (bin, n) = (self.bin_m, self.bins);
        let a = &mut self.acc;
        a.start_s.get_or_insert(ctx.time_s);
        a.samples += 1;
        a.bed_sum_m += ctx.bed.y_m;
        let phi = saltecs_systems::measure::solid_fraction_profile(g, ctx.params.width_m, self.depth_m, bin, n);
        a.solid.iter_mut().zip(&phi).for_each(|(s, p)| *s += p);
        for k in 0..g.len() {
            if g.is_fixed(k) {
                continue;
            }
            let b = ((g.pos[k].y / bin) as usize).min(n - 1);
            let (m, vel) = (g.mass[k], g.vel[k]);
            a.mass[b] += m;
            a.mom_u[b] += m * vel.x;
            a.mom_v[b] += m * vel.y;
            if vel.y > 0.0 {
                a.mom_v_up[b] += m * vel.y;
            }
        }
        for b in 0..n {
            let y = (b as f64 + 0.5) * bin;
            let (u, k, e) = gas_at(ctx, y);
            a.gas_u[b] += u.unwrap_or(0.0);
            a.gas_k[b] += k.unwrap_or(0.0);
            a.gas_eps[b] += e.unwrap_or(0.0);
        }
    }

    fn rows(&mut self, end_s: f64, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
        if self.acc.samples == 0 {
            return Ok(None);
        }
        let (tau_fluid, tau_grain, tau_contact) = self.close_stress(ctx);
        let a = &self.acc;
        let (n, ns) = (self.bins, a.samples as f64);
        let bed = a.bed_sum_m / ns;
        let vol = ctx.params.width_m * self.bin_m * self.depth_m;
        let y: Vec<f64> = (0..n).map(|b| (b as f64 + 0.5) * self.bin_m).collect();
        let has_gas = self.model != GasModel::None;
        let has_turb = self.model == GasModel::SimplecKEpsilon;
        let mean = |v: &[f64], on: bool| -> Vec<Option<f64>> { v.iter().map(|x| on.then_some(x / ns)).collect() };
        let cols = vec![
            f64_col(vec![end_s; n]),
            f64_col(vec![a.start_s.unwrap_or(end_s); n]),
            u64_col(vec![a.samples; n]),
            f64_col(y.clone()),
            f64_col(y.iter().map(|y| y - bed).collect()),
            f64_col(a.solid.iter().map(|s| s / ns).collect()),
            f64_col(a.solid.iter().map(|s| 1.0 - s / ns).collect()),
            opt_col((0..n).map(|b| (a.mass[b] > 0.0).then(|| a.mom_u[b] / a.mass[b])).collect()),
            opt_col((0..n).map(|b| (a.mass[b] > 0.0).then(|| a.mom_v[b] / a.mass[b])).collect()),
            f64_col(a.mom_u.iter().map(|m| m / (vol * ns)).collect()),
            f64_col(a.mom_v_up.iter().map(|m| m / (vol * ns)).collect()),
            opt_col(mean(&a.gas_u, has_gas)),
            opt_col(mean(&a.gas_k, has_turb)),
            opt_col(mean(&a.gas_eps, has_turb)),
            opt_col(tau_fluid),
            f64_col(tau_grain),
            f64_col(tau_contact),
        ];
        RecordBatch::try_new(self.schema(), cols).map(Some)
    }
}

/// Gas velocity, k and epsilon at height `y`, averaged along x (`None` where the model has no such field).
fn gas_at(ctx: &SampleContext, y: f64) -> (Option<f64>, Option<f64>, Option<f64>) {
    if let Some(f) = ctx.gas {
        let j = ((y / f.dy_m) as usize).min(f.ny - 1);
        let row = j * f.nx..(j + 1) * f.nx;
        let avg = |v: &[f64]| (!v.is_empty()).then(|| v[row.clone()].iter().sum::<f64>() / f.nx as f64);
        return (avg(&f.u), avg(&f.k), avg(&f.eps));
    }
    match ctx.gas_params {
        Some(gp) if gp.model == GasModel::LogProfile => {
            (Some(saltecs_systems::fluid::log_wind(gp, y - ctx.bed.y_m).0), None, None)
        }
        _ => (None, None, None),
    }
}

impl Probe for Profiles {
    fn table(&self) -> String {
        "profiles".into()
    }

    fn schema(&self) -> SchemaRef {
        let opt = |n: &str| Field::new(n, DataType::Float64, true);
        Arc::new(Schema::new(vec![
            f64_field("time_s"),
            f64_field("window_start_s"),
            u64_field("samples"),
            f64_field("y_m"),
            f64_field("z_above_bed_m"),
            f64_field("concentration"),
            f64_field("void_fraction"),
            opt("grain_u_m_s"),
            opt("grain_v_m_s"),
            f64_field("q_kg_m2_s"),
            f64_field("q_v_up_kg_m2_s"),
            opt("gas_u_m_s"),
            opt("k_m2_s2"),
            opt("epsilon_m2_s3"),
            opt("tau_fluid_pa"),
            f64_field("tau_grain_pa"),
            f64_field("tau_contact_pa"),
        ]))
    }

    fn interval_s(&self) -> Option<f64> {
        None // at the scene's sampling instants (`ctx.sample_due`), with the write-back and the bed surface
    }

    fn sample(&mut self, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
        if !ctx.sample_due {
            return Ok(None);
        }
        self.accumulate(ctx);
        let start = self.acc.start_s.unwrap_or(ctx.time_s);
        // The window closes at the sample that reaches its length (half a sample of slack).
        if ctx.time_s - start + 0.5 * self.interval_s >= self.window_s {
            let out = self.rows(ctx.time_s, ctx);
            self.reset();
            return out;
        }
        Ok(None)
    }

    fn finish(&mut self, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
        let out = self.rows(ctx.time_s, ctx);
        self.reset();
        out
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::json!({ "window": self.acc, "stress_at_close": self.stress_at_close })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), String> {
        #[derive(serde::Deserialize)]
        struct S {
            window: ProfileSums,
            stress_at_close: (u64, Vec<f64>, Vec<f64>, Vec<f64>),
        }
        let st: S = state_of(state, "profiles")?;
        if st.window.solid.len() != self.bins || st.stress_at_close.1.len() != self.bins {
            return Err(format!(
                "the checkpoint's profiles have {} bins, this scene {}",
                st.window.solid.len(),
                self.bins
            ));
        }
        self.acc = st.window;
        self.stress_at_close = st.stress_at_close;
        Ok(())
    }
}

// ---------------------------------------------------------------- time series

/// One time-series row's quantities that the steady-state criterion watches.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
struct Watched {
    time_s: f64,
    airborne: f64,
    flux: f64,
}

/// The steady-state detector (criterion in [`saltecs_components::scenario::SteadyState`]).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct SteadyDetector {
    window_s: f64,
    tolerance: f64,
    flux_floor: f64,
    history: VecDeque<Watched>,
    /// Time the steady state was detected [s].
    pub detected_s: Option<f64>,
}

impl SteadyDetector {
    /// `flux_floor`: the flux below which changes do not count [kg/(m s)].
    pub fn new(window_s: f64, tolerance: f64, flux_floor: f64) -> SteadyDetector {
        SteadyDetector { window_s, tolerance, flux_floor, history: VecDeque::new(), detected_s: None }
    }

    /// Adds a sample; returns true once the steady state has been reached.
    pub fn update(&mut self, time_s: f64, airborne: f64, flux: f64) -> bool {
        if self.detected_s.is_some() {
            return true;
        }
        let w = self.window_s;
        self.history.push_back(Watched { time_s, airborne, flux });
        while self.history.front().is_some_and(|h| h.time_s <= time_s - 3.0 * w) {
            self.history.pop_front();
        }
        if time_s < 3.0 * w {
            return false;
        }
        let mean = |lo: f64, hi: f64, f: fn(&Watched) -> f64| {
            let it = self.history.iter().filter(|h| h.time_s > lo && h.time_s <= hi);
            let (s, n) = it.fold((0.0, 0usize), |(s, n), h| (s + f(h), n + 1));
            if n == 0 { f64::NAN } else { s / n as f64 }
        };
        // The last window against each of the two before it: a flat top
        // between a rise and a slow decay passes one comparison, not both.
        let win = |k: f64, f: fn(&Watched) -> f64| mean(time_s - (k + 1.0) * w, time_s - k * w, f);
        let (a, q) = ([0.0, 1.0, 2.0].map(|k| win(k, |h| h.airborne)), [0.0, 1.0, 2.0].map(|k| win(k, |h| h.flux)));
        let rel = |a: f64, b: f64, floor: f64| (a - b).abs() / a.abs().max(b.abs()).max(floor);
        let still = |x: [f64; 3], floor: f64| {
            rel(x[0], x[1], floor) < self.tolerance && rel(x[0], x[2], floor) < self.tolerance
        };
        if still(a, 1.0) && still(q, self.flux_floor) {
            self.detected_s = Some(time_s);
            return true;
        }
        false
    }
}

/// The time series, table `timeseries`: one row per sampling instant with the
/// kinetic energy, the largest overlap, the contact count, the airborne count
/// (mobile grains whose centre is more than one diameter above the bed surface), the bed
/// surface, the total horizontal mass flux `Q = sum m u / (W d)` [kg/(m s)] of
/// the mobile grains, the particle-steps per second of wall time since the
/// previous row (the one column that differs between identical runs), and
/// whether the steady state has been reached.
pub struct TimeSeries {
    width_m: f64,
    depth_m: f64,
    diameter_m: f64,
    last: Option<(Instant, u64)>,
    pub steady: SteadyDetector,
    pub transport: TransportWatch,
}

/// Whether saltation outlives the run: the airborne count at each sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TransportWatch {
    /// Some grain was airborne at some sample.
    pub ever_airborne: bool,
    /// First sample of the latest unbroken run of samples with no grain airborne [s].
    pub none_airborne_since_s: Option<f64>,
    /// Airborne grains at the latest sample.
    pub airborne_last: u64,
}

impl TransportWatch {
    pub fn update(&mut self, time_s: f64, airborne: u64) {
        self.airborne_last = airborne;
        if airborne == 0 {
            self.none_airborne_since_s.get_or_insert(time_s);
        } else {
            self.ever_airborne = true;
            self.none_airborne_since_s = None;
        }
    }

    /// When transport died: grains flew, and none has been airborne from this
    /// sample to the last one [s]; `None` while it goes on (or never began).
    pub fn died_s(&self) -> Option<f64> {
        if self.ever_airborne { self.none_airborne_since_s } else { None }
    }
}

impl TimeSeries {
    pub fn new(s: &Scenario) -> TimeSeries {
        let d = s.grains.diameter_m;
        let m = saltecs_components::GrainProps::sphere_mass_kg(s.grains.density_kg_m3, d);
        let w = s.domain.width_m;
        let st = &s.output.steady_state;
        TimeSeries {
            width_m: w,
            depth_m: d,
            diameter_m: d,
            last: None,
            // One grain at 1 m/s: below that, flux changes are noise.
            steady: SteadyDetector::new(st.window_s, st.tolerance, m * 1.0 / (w * d)),
            transport: TransportWatch::default(),
        }
    }
}

impl Probe for TimeSeries {
    fn table(&self) -> String {
        "timeseries".into()
    }

    fn schema(&self) -> SchemaRef {
        Arc::new(Schema::new(vec![
            f64_field("time_s"),
            u64_field("step"),
            f64_field("kinetic_energy_j"),
            f64_field("max_overlap_frac_dp"),
            u64_field("contacts"),
            u64_field("airborne"),
            f64_field("bed_surface_m"),
            f64_field("flux_kg_m_s"),
            f64_field("particle_steps_per_s"),
            Field::new("steady", DataType::Boolean, false),
        ]))
    }

    fn interval_s(&self) -> Option<f64> {
        None // at the scene's sampling instants (`ctx.sample_due`), with the write-back and the bed surface
    }

    fn sample(&mut self, ctx: &SampleContext) -> Result<Option<RecordBatch>, ArrowError> {
        if !ctx.sample_due {
            return Ok(None);
        }
        let g = ctx.grains;
        let stats = ctx.world.resource::<StepStats>();
        // Airborne: the centre more than one diameter above the bed surface
        // (a grain of an agitated bed that touches nothing for a moment is not).
        let mut airborne = 0u64;
        let mut mom = 0.0;
        for k in 0..g.len() {
            if g.is_fixed(k) {
                continue;
            }
            if ctx.z_above_bed(k) > self.diameter_m {
                airborne += 1;
            }
            mom += g.mass[k] * g.vel[k].x;
        }
        let flux = mom / (self.width_m * self.depth_m);
        let now = Instant::now();
        let rate = match self.last {
            Some((t, step)) => {
                (ctx.step - step) as f64 * g.len() as f64 / now.duration_since(t).as_secs_f64().max(1e-9)
            }
            None => 0.0,
        };
        self.last = Some((now, ctx.step));
        let steady = self.steady.update(ctx.time_s, airborne as f64, flux);
        self.transport.update(ctx.time_s, airborne);
        let cols = vec![
            f64_col(vec![ctx.time_s]),
            u64_col(vec![ctx.step]),
            f64_col(vec![crate::sim::kinetic_energy(g)]),
            f64_col(vec![stats.max_overlap_m / self.diameter_m]),
            u64_col(vec![stats.pair_contacts + stats.wall_contacts]),
            u64_col(vec![airborne]),
            f64_col(vec![ctx.bed.y_m]),
            f64_col(vec![flux]),
            f64_col(vec![rate]),
            Arc::new(BooleanArray::from(vec![steady])) as ArrayRef,
        ];
        RecordBatch::try_new(self.schema(), cols).map(Some)
    }

    fn save_state(&self) -> serde_json::Value {
        serde_json::json!({ "steady": self.steady, "transport": self.transport })
    }

    fn load_state(&mut self, state: &serde_json::Value) -> Result<(), String> {
        #[derive(serde::Deserialize)]
        struct S {
            steady: SteadyDetector,
            transport: TransportWatch,
        }
        let st: S = state_of(state, "timeseries")?;
        (self.steady, self.transport) = (st.steady, st.transport);
        Ok(())
    }
}
