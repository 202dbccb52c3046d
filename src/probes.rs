//! The built-in probes, written as any user's probe is (bevy systems with
//! an [`InMut<Rows>`] sink, see [`crate::probe`]):
//!
//! - [`events`] -> `events/`: grains in the band just above the bed
//!   (paper Sec. 4.2-4.3), as snapshots at each sampling instant (the paper's
//!   way) and as crossings of the band's top plane (flux-weighted);
//! - [`height_probes`] -> `probes/`: every grain in a thin band around each
//!   probe height above the bed (Sec. 4.4);
//! - [`profiles`] -> `profiles/`: window averages along x of gas and grain
//!   quantities against height (Fig. 4, Fig. 16);
//! - [`timeseries`] -> `timeseries/`: one row per sample, and the steady state.
//!
//! [`add_builtin_probes`] adds all four, as every run does.

use std::collections::{BTreeMap, VecDeque};
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use arrow::array::{ArrayRef, BooleanArray, DictionaryArray, Float64Array, UInt64Array};
use arrow::datatypes::{DataType, Field, Int32Type, Schema};
use bevy_ecs::prelude::*;
use bevy_ecs::system::InMut;
use saltecs_components::scenario::{GasModel, Scenario};
use saltecs_components::*;

use crate::output::RunMetadata;
use crate::probe::{Grains, Rows, Sampling, Table};
use crate::sim::Simulation;

/// Table names of the built-in probes.
pub const EVENTS: &str = "events";
pub const PROBES: &str = "probes";
pub const PROFILES: &str = "profiles";
pub const TIMESERIES: &str = "timeseries";

/// Adds the four built-in tables to a run (and the stress sums the
/// profiles read), in the order their probes run.
pub fn add_builtin_probes(sim: &mut Simulation, s: &Scenario, out: &Path, meta: &RunMetadata) -> Result<(), String> {
    let o = &s.output;
    sim.add_table(timeseries_table(s), timeseries(s), out, meta)?;
    sim.add_table(events_table(), events(o.impact_band_m), out, meta)?;
    sim.add_table(height_probes_table(), height_probes(&o.probe_heights_m, o.probe_band_m), out, meta)?;
    sim.enable_stress_profile(s);
    let p = ProfileSetup::new(s);
    sim.add_table(profiles_table(p.bins).on_finish(profiles_finish(p.clone())), profiles(p), out, meta)
}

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

/// Impact and lift-off (paper Sec. 4.2-4.3), table `events`, at every gas step.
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
pub fn events(band_m: f64) -> impl FnMut(InMut<Rows>, Grains) {
    move |mut rows: InMut<Rows>, g: Grains| {
        let plane = g.bed().y_m + band_m;
        let at_sample = g.at_sample();
        let mut out = EventRows::default();
        let st = rows.state::<EventsState>();
        if st.prev_y_m.is_empty() {
            let max_id = g.store().id.iter().copied().max().map_or(0, |m| m as usize + 1);
            st.prev_y_m = vec![f64::NAN; max_id];
        }
        // Ghosts' heights are kept too (a grain that comes to this MPI rank
        // was its ghost before); only this rank's own grains give rows.
        for k in g.mobile_and_ghosts() {
            let y = g.pos(k).y;
            let id = g.id(k) as usize;
            if id >= st.prev_y_m.len() {
                st.prev_y_m.resize(id + 1, f64::NAN);
            }
            let prev = std::mem::replace(&mut st.prev_y_m[id], y);
            if !g.is_own(k) {
                continue;
            }
            let down = prev >= plane && y < plane;
            let up = prev < plane && y >= plane;
            if down || up {
                out.push(CROSSING, &g, k);
            }
            if at_sample {
                let z = g.z_above_bed(k);
                if (0.0..=band_m).contains(&z) && g.vel(k).y != 0.0 {
                    out.push(SNAPSHOT, &g, k);
                }
            }
        }
        if out.time.is_empty() {
            return;
        }
        for (m, k) in out.method.iter().zip(&out.kind) {
            *st.counts.entry(format!("{m}/{k}")).or_default() += 1;
        }
        let r = out;
        rows.push(vec![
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
        ]);
    }
}

/// The `events` table: its columns, every gas step, and the probe's state.
pub fn events_table() -> Table {
    let schema = Schema::new(vec![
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
    ]);
    Table::new(EVENTS, schema, Sampling::EveryGasStep).with_state(EventsState::default())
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
    fn push(&mut self, method: &'static str, g: &Grains, k: usize) {
        let vel = g.vel(k);
        self.method.push(method);
        self.kind.push(if vel.y < 0.0 { IMPACT } else { LIFT_OFF });
        self.time.push(g.time_s());
        self.step.push(g.step());
        self.id.push(g.id(k) as u64);
        self.z.push(g.z_above_bed(k));
        self.u.push(vel.x);
        self.v.push(vel.y);
        self.speed.push(vel.length());
        self.angle.push(angle_from_horizontal_deg(vel));
        self.spin.push(g.spin(k));
    }
}

/// What the `events` probe carries between gas steps (NaN heights, not seen yet, as null).
#[derive(Default, serde::Serialize, serde::Deserialize)]
pub struct EventsState {
    /// Height of each grain at the previous gas step, by grain id [m] (NaN: unknown).
    #[serde(with = "saltecs_components::nan_as_null")]
    prev_y_m: Vec<f64>,
    /// Rows written per `method/kind` (the engine's own count, to check the tables against).
    pub counts: BTreeMap<String, u64>,
}

// ---------------------------------------------------------------- probes

/// Velocity probes at heights above the bed (paper Sec. 4.4), table `probes`:
/// at each sampling instant, every mobile grain whose centre lies within
/// `band_m / 2` of a probe height above the bed surface.
pub fn height_probes(heights_m: &[f64], band_m: f64) -> impl FnMut(InMut<Rows>, Grains) + use<> {
    let heights_m = heights_m.to_vec();
    let labels: Vec<String> = heights_m.iter().map(|&z| probe_label(z)).collect();
    move |mut rows: InMut<Rows>, g: Grains| {
        let counts = &mut rows.state::<HeightProbesState>().counts;
        let (mut probe, mut zp, mut id, mut z, mut u, mut v, mut spin) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (h, label) in heights_m.iter().zip(&labels) {
            for k in g.own() {
                let zk = g.z_above_bed(k);
                if (zk - h).abs() <= 0.5 * band_m && !g.is_fixed(k) {
                    probe.push(label.as_str());
                    let c = counts.entry(label.clone()).or_default();
                    let vel = g.vel(k);
                    c.0 += 1;
                    c.1 += vel.x;
                    zp.push(*h);
                    id.push(g.id(k) as u64);
                    z.push(zk);
                    u.push(vel.x);
                    v.push(vel.y);
                    spin.push(g.spin(k));
                }
            }
        }
        let n = id.len();
        rows.push(vec![
            dict_col(probe),
            f64_col(zp),
            f64_col(vec![g.time_s(); n]),
            u64_col(vec![g.step(); n]),
            u64_col(id),
            f64_col(z),
            f64_col(u),
            f64_col(v),
            f64_col(spin),
        ]);
    }
}

/// The `probes` table: its columns, at the scene's samples, and the probe's state.
pub fn height_probes_table() -> Table {
    let schema = Schema::new(vec![
        dict_field("probe"),
        f64_field("z_probe_m"),
        f64_field("time_s"),
        u64_field("step"),
        u64_field("grain_id"),
        f64_field("z_above_bed_m"),
        f64_field("u_m_s"),
        f64_field("v_m_s"),
        f64_field("spin_rad_s"),
    ]);
    Table::new(PROBES, schema, Sampling::AtSamples).with_state(HeightProbesState::default())
}

/// What the `probes` probe counts.
#[derive(Default, serde::Serialize, serde::Deserialize)]
pub struct HeightProbesState {
    /// Rows written and the sum of their `u_m_s`, per probe label (the engine's
    /// own count, to check the tables against).
    pub counts: BTreeMap<String, (u64, f64)>,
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
pub fn profiles(p: ProfileSetup) -> impl FnMut(InMut<Rows>, Grains, ProfileInputs) {
    move |mut rows: InMut<Rows>, g: Grains, inputs: ProfileInputs| {
        let st = rows.state::<ProfilesState>();
        p.accumulate(st, &g, &inputs);
        let start = st.window.start_s.unwrap_or(g.time_s());
        // The window closes at the sample that reaches its length (half a sample of slack).
        if g.time_s() - start + 0.5 * p.interval_s >= p.window_s {
            let cols = p.close(st, g.time_s(), &inputs, &g);
            if let Some(cols) = cols {
                rows.push(cols);
            }
        }
    }
}

/// The `profiles` table's last, partly filled window, at the end of the run.
pub fn profiles_finish(p: ProfileSetup) -> impl FnMut(InMut<Rows>, Grains, ProfileInputs) {
    move |mut rows: InMut<Rows>, g: Grains, inputs: ProfileInputs| {
        if let Some(cols) = p.close(rows.state::<ProfilesState>(), g.time_s(), &inputs, &g) {
            rows.push(cols);
        }
    }
}

/// The `profiles` table: its columns, at the scene's samples, and the probe's
/// state for `bins` bins.
pub fn profiles_table(bins: usize) -> Table {
    let opt = |n: &str| Field::new(n, DataType::Float64, true);
    let schema = Schema::new(vec![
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
    ]);
    let state = ProfilesState {
        window: ProfileSums::zeroed(bins),
        stress_at_close: (0, vec![0.0; bins], vec![0.0; bins], vec![0.0; bins]),
    };
    Table::new(PROFILES, schema, Sampling::AtSamples).with_state(state).whole_bed()
}

/// What the profiles read besides the grains: the box, the gas and the stress sums.
#[derive(bevy_ecs::system::SystemParam)]
pub struct ProfileInputs<'w> {
    dem: Res<'w, DemParams>,
    bed: Res<'w, BedSurface>,
    gas: Option<Res<'w, GasField>>,
    gas_params: Option<Res<'w, GasParams>>,
    stress: Option<Res<'w, StressSums>>,
}

/// The profiles' bins and windows, from the scene.
#[derive(Clone, Debug)]
pub struct ProfileSetup {
    bin_m: f64,
    bins: usize,
    depth_m: f64,
    window_s: f64,
    interval_s: f64,
    model: GasModel,
    /// Gas step [s] and cross-section `W d` [m^2], for the stress profile.
    gas_step_s: f64,
    area_m2: f64,
}

/// The window being filled, and the stress sums (gas steps, crossings,
/// contacts, fluid) when the last window closed.
#[derive(serde::Serialize, serde::Deserialize)]
pub struct ProfilesState {
    window: ProfileSums,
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

impl ProfileSetup {
    pub fn new(s: &Scenario) -> ProfileSetup {
        let o = &s.output;
        ProfileSetup {
            bin_m: o.profile_bin_m,
            bins: (s.domain.height_m / o.profile_bin_m).ceil() as usize,
            depth_m: s.grains.diameter_m,
            window_s: o.profile_window_s,
            interval_s: o.sample_interval_s,
            model: s.physics.gas,
            gas_step_s: s.time.gas_step_s(),
            area_m2: s.domain.width_m * s.grains.diameter_m,
        }
    }

    /// The window's shear-stress profile from the engine's running sums
    /// (`systems::stress`): the fluid's and the grains' (crossings plus
    /// contacts), and the contacts' part [Pa], per bin centre; the sums are
    /// then kept as the next window's start.
    fn close_stress(
        &self,
        st: &mut ProfilesState,
        sums: Option<&StressSums>,
        g: &Grains,
    ) -> (Vec<Option<f64>>, Vec<f64>, Vec<f64>) {
        let n = self.bins;
        let Some(sums) = sums else {
            return (vec![None; n], vec![0.0; n], vec![0.0; n]);
        };
        let (steps0, cross0, contact0, fluid0) = &st.stress_at_close;
        let steps = (sums.steps - steps0).max(1) as f64;
        let gridded = self.model.is_gridded();
        let fluid = (0..n).map(|b| gridded.then(|| (sums.fluid_pa[b] - fluid0[b]) / steps)).collect();
        // The window's grain sums of this rank, then of the bed (the fluid's
        // is the gas's, the same on every rank).
        let mut d_contact: Vec<f64> = (0..n).map(|b| sums.contact_n[b] - contact0[b]).collect();
        let mut d_cross: Vec<f64> = (0..n).map(|b| sums.crossing_n_s[b] - cross0[b]).collect();
        g.sum_over_ranks(&mut d_contact);
        g.sum_over_ranks(&mut d_cross);
        let contact: Vec<f64> = d_contact.iter().map(|c| c / (steps * self.area_m2)).collect();
        let grain = (0..n).map(|b| d_cross[b] / (steps * self.gas_step_s * self.area_m2) + contact[b]).collect();
        st.stress_at_close = (sums.steps, sums.crossing_n_s.clone(), sums.contact_n.clone(), sums.fluid_pa.clone());
        (fluid, grain, contact)
    }

    fn accumulate(&self, st: &mut ProfilesState, g: &Grains, inputs: &ProfileInputs) {
        let store = g.store();
        let (bin, n) = (self.bin_m, self.bins);
        let a = &mut st.window;
        a.start_s.get_or_insert(g.time_s());
        a.samples += 1;
        a.bed_sum_m += g.bed().y_m;
        let phi = saltecs_systems::measure::solid_fraction_profile(store, inputs.dem.width_m, self.depth_m, bin, n);
        a.solid.iter_mut().zip(&phi).for_each(|(s, p)| *s += p);
        for k in g.mobile() {
            let b = ((store.pos[k].y / bin) as usize).min(n - 1);
            let (m, vel) = (store.mass[k], store.vel[k]);
            a.mass[b] += m;
            a.mom_u[b] += m * vel.x;
            a.mom_v[b] += m * vel.y;
            if vel.y > 0.0 {
                a.mom_v_up[b] += m * vel.y;
            }
        }
        for b in 0..n {
            let y = (b as f64 + 0.5) * bin;
            let (u, k, e) = gas_at(inputs, y);
            a.gas_u[b] += u.unwrap_or(0.0);
            a.gas_k[b] += k.unwrap_or(0.0);
            a.gas_eps[b] += e.unwrap_or(0.0);
        }
    }

    /// The window's rows ending at `end_s` (none for an empty window), and a fresh window.
    fn close(&self, st: &mut ProfilesState, end_s: f64, inputs: &ProfileInputs, g: &Grains) -> Option<Vec<ArrayRef>> {
        if st.window.samples == 0 {
            return None;
        }
        let (tau_fluid, tau_grain, tau_contact) = self.close_stress(st, inputs.stress.as_deref(), g);
        let mut a = std::mem::replace(&mut st.window, ProfileSums::zeroed(self.bins));
        // The grains' sums of every rank (the bed and the gas are the same on each).
        for v in [&mut a.solid, &mut a.mass, &mut a.mom_u, &mut a.mom_v, &mut a.mom_v_up] {
            g.sum_over_ranks(v);
        }
        let (n, ns) = (self.bins, a.samples as f64);
        let bed = a.bed_sum_m / ns;
        let vol = inputs.dem.width_m * self.bin_m * self.depth_m;
        let y: Vec<f64> = (0..n).map(|b| (b as f64 + 0.5) * self.bin_m).collect();
        let has_gas = self.model != GasModel::None;
        let has_turb = self.model == GasModel::SimplecKEpsilon;
        let mean = |v: &[f64], on: bool| -> Vec<Option<f64>> { v.iter().map(|x| on.then_some(x / ns)).collect() };
        Some(vec![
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
        ])
    }
}

/// Gas velocity, k and epsilon at height `y`, averaged along x (`None` where the model has no such field).
fn gas_at(inputs: &ProfileInputs, y: f64) -> (Option<f64>, Option<f64>, Option<f64>) {
    if let Some(f) = inputs.gas.as_deref() {
        let j = ((y / f.dy_m) as usize).min(f.ny - 1);
        let row = j * f.nx..(j + 1) * f.nx;
        let avg = |v: &[f64]| (!v.is_empty()).then(|| v[row.clone()].iter().sum::<f64>() / f.nx as f64);
        return (avg(&f.u), avg(&f.k), avg(&f.eps));
    }
    match inputs.gas_params.as_deref() {
        Some(gp) if gp.model == GasModel::LogProfile => {
            (Some(saltecs_systems::fluid::log_wind(gp, y - inputs.bed.y_m).0), None, None)
        }
        _ => (None, None, None),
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
pub fn timeseries(s: &Scenario) -> impl FnMut(InMut<Rows>, Grains, Res<StepStats>, Res<PairList>) + use<> {
    let d = s.grains.diameter_m;
    let (width_m, depth_m, diameter_m) = (s.domain.width_m, d, d);
    let mut last: Option<(Instant, u64)> = None;
    move |mut rows: InMut<Rows>, g: Grains, stats: Res<StepStats>, pairs: Res<PairList>| {
        // Airborne: the centre more than one diameter above the bed surface
        // (a grain of an agitated bed that touches nothing for a moment is not).
        let mut airborne = 0u64;
        let mut mom = 0.0;
        for k in g.mobile() {
            if g.z_above_bed(k) > diameter_m {
                airborne += 1;
            }
            mom += g.mass_kg(k) * g.vel(k).x;
        }
        let own: Vec<usize> = g.own().collect();
        let mut ke = crate::sim::kinetic_energy_of(g.store(), own.iter().copied());
        let mut contacts = (stats.pair_contacts + stats.wall_contacts) as f64;
        let mut grains = own.len() as f64;
        // Split over MPI ranks: the whole bed's. A pair with a ghost is on
        // two ranks: the rank that owns its lower-id grain counts it.
        if g.split() {
            let (st, p) = (g.store(), pairs.parts());
            let lower = |q: usize| {
                let (i, j) = (p.i[q] as usize, p.j[q] as usize);
                if st.id[i] < st.id[j] { i } else { j }
            };
            let touching = (0..p.i.len()).filter(|&q| p.force[q].f != DVec2::ZERO && st.is_own(lower(q))).count();
            let on_wall = own.iter().filter(|&&k| st.radius[k] - st.pos[k].y > 0.0).count();
            contacts = (touching + on_wall) as f64;
            let mut v = [airborne as f64, mom, ke, contacts, grains];
            g.sum_over_ranks(&mut v);
            (airborne, mom, ke, contacts, grains) = (v[0] as u64, v[1], v[2], v[3], v[4]);
        }
        let max_overlap = g.max_over_ranks(stats.max_overlap_m);
        let flux = mom / (width_m * depth_m);
        let now = Instant::now();
        let rate = match last {
            Some((t, step)) => (g.step() - step) as f64 * grains / now.duration_since(t).as_secs_f64().max(1e-9),
            None => 0.0,
        };
        last = Some((now, g.step()));
        let st = rows.state::<TimeSeriesState>();
        let steady = st.steady.update(g.time_s(), airborne as f64, flux);
        st.transport.update(g.time_s(), airborne);
        rows.push(vec![
            f64_col(vec![g.time_s()]),
            u64_col(vec![g.step()]),
            f64_col(vec![ke]),
            f64_col(vec![max_overlap / diameter_m]),
            u64_col(vec![contacts as u64]),
            u64_col(vec![airborne]),
            f64_col(vec![g.bed().y_m]),
            f64_col(vec![flux]),
            f64_col(vec![rate]),
            Arc::new(BooleanArray::from(vec![steady])) as ArrayRef,
        ]);
    }
}

/// The `timeseries` table: its columns, at the scene's samples, and the
/// steady-state detector and transport watch of scene `s`.
pub fn timeseries_table(s: &Scenario) -> Table {
    let d = s.grains.diameter_m;
    let m = saltecs_components::GrainProps::sphere_mass_kg(s.grains.density_kg_m3, d);
    let w = s.domain.width_m;
    let st = &s.output.steady_state;
    let state = TimeSeriesState {
        // One grain at 1 m/s: below that, flux changes are noise.
        steady: SteadyDetector::new(st.window_s, st.tolerance, m * 1.0 / (w * d)),
        transport: TransportWatch::default(),
    };
    let schema = Schema::new(vec![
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
    ]);
    Table::new(TIMESERIES, schema, Sampling::AtSamples).with_state(state).whole_bed()
}

/// What the `timeseries` probe carries: the steady-state detector and whether transport goes on.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct TimeSeriesState {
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
