//! Loading, overriding and validating scenario files, and the numbers that
//! follow from them.

use std::fmt;
use std::path::{Path, PathBuf};

use ron::extensions::Extensions;
use saltecs_components::scenario::*;
use saltecs_components::{ContactLaw, GrainProps, HertzMindlin};
use saltecs_systems as sys;
use serde_json::Value;

/// Why a scene cannot run.
#[derive(Debug, Clone, PartialEq)]
pub enum ScenarioError {
    /// The file could not be read.
    Io { path: String, message: String },
    /// RON syntax or type error, with its position.
    Syntax { path: String, line: usize, col: usize, message: String },
    /// A `--set` override that does not apply.
    Override { set: String, message: String },
    /// A field outside its allowed range.
    Invalid { field: &'static str, value: String, limit: String },
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ScenarioError::Io { path, message } => {
                write!(f, "cannot read scenario `{path}`: {message}")
            }
            ScenarioError::Syntax { path, line, col, message } => write!(f, "{path}:{line}:{col}: {message}"),
            ScenarioError::Override { set, message } => write!(f, "--set {set}: {message}"),
            ScenarioError::Invalid { field, value, limit } => {
                write!(f, "scenario field `{field}` = {value} is not allowed: {limit}")
            }
        }
    }
}

impl std::error::Error for ScenarioError {}

/// A scene ready to run: the validated scenario, the folder its relative paths
/// start from, and the effective scene as RON text (what the output records).
#[derive(Debug, Clone)]
pub struct LoadedScenario {
    pub scenario: Scenario,
    pub base_dir: PathBuf,
    pub text: String,
    pub derived: Derived,
}

/// Finds a scene: a path as given, or a bare name under `scenarios/`.
pub fn resolve_path(name: &str) -> PathBuf {
    let p = PathBuf::from(name);
    if p.exists() {
        return p;
    }
    let file = if name.ends_with(".ron") { name.to_string() } else { format!("{name}.ron") };
    for dir in [PathBuf::from("scenarios"), Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios")] {
        let c = dir.join(&file);
        if c.exists() {
            return c;
        }
    }
    p
}

fn ron_options() -> ron::Options {
    // `field: 0.7` for an `Option` field, without `Some(...)`.
    ron::Options::default().with_default_extension(Extensions::IMPLICIT_SOME)
}

/// Parses RON text (no validation).
pub fn parse(text: &str, path: &str) -> Result<Scenario, ScenarioError> {
    ron_options().from_str::<Scenario>(text).map_err(|e| ScenarioError::Syntax {
        path: path.to_string(),
        line: e.span.start.line,
        col: e.span.start.col,
        message: e.code.to_string(),
    })
}

/// Reads, overrides (`path.to.field=value`) and validates a scene.
pub fn load(path: &Path, sets: &[String]) -> Result<LoadedScenario, ScenarioError> {
    let shown = path.display().to_string();
    let text =
        std::fs::read_to_string(path).map_err(|e| ScenarioError::Io { path: shown.clone(), message: e.to_string() })?;
    let scenario = parse(&text, &shown)?;
    let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    from_scenario(scenario, base_dir, sets)
}

/// Overrides and validates a scene given as a value.
pub fn from_scenario(
    mut scenario: Scenario,
    base_dir: PathBuf,
    sets: &[String],
) -> Result<LoadedScenario, ScenarioError> {
    let base = scenario.clone();
    if !sets.is_empty() {
        scenario = apply_overrides(&scenario, sets)?;
    }
    let derived = validate(&scenario).map_err(|e| blame_override(&base, sets, e))?;
    // The effective scene names the closure it ran with, so that its
    // `scenario.ron` reruns the same physics whatever a later default is.
    if scenario.physics.gas.is_gridded() && scenario.gas.turbulence_origin.is_none() {
        scenario.gas.turbulence_origin = Some(turbulence_origin(&scenario));
    }
    let text = to_ron(&scenario);
    Ok(LoadedScenario { scenario, base_dir, text, derived })
}

/// A scene that passes on its own but not with its overrides: the first
/// `--set` that makes it fail is named when it set another field than the
/// one refused (a density that lowers the damping's limit, say), so that
/// the user sees the value they changed, not only the one it moved.
fn blame_override(base: &Scenario, sets: &[String], e: ScenarioError) -> ScenarioError {
    let ScenarioError::Invalid { field, .. } = &e else { return e };
    if sets.is_empty() || validate(base).is_err() {
        return e;
    }
    for n in 1..=sets.len() {
        let fails = apply_overrides(base, &sets[..n]).map(|s| validate(&s).is_err()).unwrap_or(false);
        if fails {
            let set = &sets[n - 1];
            let set_field = set.split_once('=').map(|(f, _)| f.trim()).unwrap_or(set);
            if set_field == *field {
                return e;
            }
            return ScenarioError::Override {
                set: set.clone(),
                message: format!("the scene passes without this override, which moves another field's limit: {e}"),
            };
        }
    }
    e
}

/// The scene as pretty RON.
pub fn to_ron(s: &Scenario) -> String {
    let cfg = ron::ser::PrettyConfig::new().struct_names(false).extensions(Extensions::IMPLICIT_SOME);
    ron::ser::to_string_pretty(s, cfg).expect("a scenario always serialises")
}

/// Applies `path.to.field=value` overrides through a generic value tree, so
/// any field can be set and the result is checked by the same deserialiser as
/// the file (unknown fields, wrong types).
pub fn apply_overrides(s: &Scenario, sets: &[String]) -> Result<Scenario, ScenarioError> {
    let mut tree = serde_json::to_value(s).expect("a scenario always serialises");
    for set in sets {
        let err = |message: String| ScenarioError::Override { set: set.clone(), message };
        let (path, raw) = set.split_once('=').ok_or_else(|| err("expected path.to.field=value".into()))?;
        let keys: Vec<&str> = path.trim().split('.').collect();
        let mut node = &mut tree;
        for (depth, key) in keys.iter().enumerate() {
            let here = keys[..depth].join(".");
            let Value::Object(map) = node else {
                return Err(err(format!("`{here}` is a value, not a group of fields")));
            };
            if !map.contains_key(*key) {
                let mut names: Vec<&String> = map.keys().collect();
                names.sort();
                let names: Vec<&str> = names.iter().map(|s| s.as_str()).collect();
                let at = if here.is_empty() { "the scenario".to_string() } else { format!("`{here}`") };
                return Err(err(format!("{at} has no field `{key}` (fields: {})", names.join(", "))));
            }
            node = map.get_mut(*key).unwrap();
        }
        let value = parse_value(raw.trim());
        let cleared = value.is_null();
        *node = value;
        // Deserialised after each override, so that a type error names the
        // one `--set` at fault rather than every one of the command.
        if let Err(e) = serde_json::from_value::<Scenario>(tree.clone()) {
            // `none` clears an optional field, but it is also a variant's
            // name (`physics.gas=None`, still air): tried as that next.
            let pointer = format!("/{}", keys.join("/"));
            let retried = cleared && {
                *tree.pointer_mut(&pointer).expect("the path was walked above") = Value::String("None".into());
                serde_json::from_value::<Scenario>(tree.clone()).is_ok()
            };
            if !retried {
                return Err(err(e.to_string()));
            }
        }
    }
    Ok(serde_json::from_value::<Scenario>(tree).expect("checked after the last override"))
}

/// An override's value: `none` or `null` clears an optional field (or, where
/// the field is an enum, names its `None` variant: `apply_overrides`); JSON
/// literals (numbers, booleans, quoted strings, `[a, b]`) and RON tuples
/// `(a, b)` are read as such; anything else is a string (enum variants, paths).
fn parse_value(raw: &str) -> Value {
    if raw.eq_ignore_ascii_case("none") || raw == "null" {
        return Value::Null;
    }
    let json = if raw.starts_with('(') && raw.ends_with(')') {
        format!("[{}]", &raw[1..raw.len() - 1])
    } else {
        raw.to_string()
    };
    serde_json::from_str(&json).unwrap_or_else(|_| Value::String(raw.to_string()))
}

/// Numbers that follow from a scene's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Derived {
    /// Grain mass `rho pi d^3 / 6` [kg].
    pub mass_kg: f64,
    /// Moment of inertia `m d^2 / 10` [kg m^2].
    pub inertia_kg_m2: f64,
    /// Normal damping eta [N s/m] (given, or from the target restitution).
    pub eta_n_s_m: f64,
    /// Tangential damping [N s/m].
    pub eta_t_n_s_m: f64,
    /// Restitution of a particle-wall contact (m_eff = m_p), corrected Eq. (18).
    pub restitution_wall: f64,
    /// Restitution of a particle-particle contact (m_eff = m_p / 2).
    pub restitution_pair: f64,
    /// Undamped contact duration, particle-wall [s]: `pi sqrt(m_eff/k)`
    /// (linear), or Hertz's at the reference impact speed.
    pub contact_time_wall_s: f64,
    /// Same, particle-particle [s].
    pub contact_time_pair_s: f64,
    /// Eq. (19) limit `(pi/5) sqrt(m_p/k)` [s] of the linear law.
    pub tsuji_limit_s: f64,
    /// The particle step's limit under the scene's law [s]: Eq. (19) for the
    /// linear law; for Hertz-Mindlin the same fraction (1/5) of a wall
    /// contact's duration at `contact.reference_impact_speed_m_s`.
    pub step_limit_s: f64,
    /// The law the kernels run, with its constants.
    pub law: ContactLaw,
}

impl Derived {
    /// What the step limit is, for messages.
    pub fn step_limit_name(&self) -> &'static str {
        match self.law {
            ContactLaw::Linear => "Eq. (19) limit",
            ContactLaw::HertzMindlin(_) => "Hertz-Mindlin step limit",
        }
    }
    /// Particle steps per pair contact.
    pub fn steps_per_pair_contact(&self, dt: f64) -> f64 {
        self.contact_time_pair_s / dt
    }
    /// Particle steps per wall contact.
    pub fn steps_per_wall_contact(&self, dt: f64) -> f64 {
        self.contact_time_wall_s / dt
    }
}

/// Corrected Eq. (18): restitution of a linear spring-dashpot contact,
/// `e = exp(-eta pi / sqrt(4 m k - eta^2))` with the contact's effective mass m.
///
/// ```
/// use saltecs::scenario::restitution;
/// let m_p = 2650.0 * std::f64::consts::PI * 3.3e-4f64.powi(3) / 6.0;
/// // The paper's "0.7": particle-wall, effective mass m_p (physics-notes item 1).
/// assert!((restitution(0.002, m_p, 1500.0) - 0.694).abs() < 1e-3);
/// // A pair of equal grains has effective mass m_p / 2 and rebounds less.
/// assert!((restitution(0.002, 0.5 * m_p, 1500.0) - 0.594).abs() < 1e-3);
/// ```
pub fn restitution(eta: f64, m_eff: f64, k: f64) -> f64 {
    (-eta * std::f64::consts::PI / (4.0 * m_eff * k - eta * eta).sqrt()).exp()
}

/// Eq. (18) solved for eta: `eta = -2 ln(e) sqrt(m k) / sqrt(pi^2 + ln^2 e)`.
pub fn damping_for_restitution(e: f64, m_eff: f64, k: f64) -> f64 {
    let l = e.ln();
    -2.0 * l * (m_eff * k).sqrt() / (std::f64::consts::PI.powi(2) + l * l).sqrt()
}

fn invalid(field: &'static str, value: impl fmt::Display, limit: impl Into<String>) -> ScenarioError {
    ScenarioError::Invalid { field, value: value.to_string(), limit: limit.into() }
}

fn check(ok: bool, field: &'static str, value: f64, limit: &str) -> Result<(), ScenarioError> {
    if ok && value.is_finite() { Ok(()) } else { Err(invalid(field, shown(value), limit)) }
}

/// A number as the user would write it: plain at everyday magnitudes, with
/// an exponent beyond them (`1e300`, not three hundred digits).
fn shown(x: f64) -> String {
    let a = x.abs();
    if x == 0.0 || !x.is_finite() || (1e-6..1e9).contains(&a) { format!("{x}") } else { format!("{x:e}") }
}

fn validate_measurements(s: &Scenario) -> Result<(), ScenarioError> {
    let o = &s.output;
    let h = s.domain.height_m;
    for &z in &o.probe_heights_m {
        check(
            z > 0.0 && z < h,
            "output.probe_heights_m",
            z,
            &format!("each must be in (0, {h}) m (the domain height)"),
        )?;
    }
    // Bands and windows thinner than a tenth of a grain, or shorter than
    // what they are made of (a particle step, a sample), catch nothing.
    let tenth_d = 0.1 * s.grains.diameter_m;
    let dt = s.time.particle_step_s;
    check(
        o.probe_band_m >= tenth_d && o.probe_band_m <= 0.1 * h,
        "output.probe_band_m",
        o.probe_band_m,
        &format!(
            "must be in [{tenth_d:e}, {}] m (a tenth of a grain diameter to a tenth of the domain height)",
            0.1 * h
        ),
    )?;
    check(
        o.impact_band_m >= tenth_d && o.impact_band_m < h,
        "output.impact_band_m",
        o.impact_band_m,
        &format!("must be in [{tenth_d:e}, {h}) m (a tenth of a grain diameter to the domain height)"),
    )?;
    check(
        o.profile_bin_m >= 0.1 * s.grains.diameter_m && o.profile_bin_m <= h,
        "output.profile_bin_m",
        o.profile_bin_m,
        &format!(
            "must be in [{:e}, {h}] m (a tenth of a grain diameter to the domain height)",
            0.1 * s.grains.diameter_m
        ),
    )?;
    // Windows shorter than the sampling interval hold one sample each: allowed.
    check(
        o.profile_window_s >= dt,
        "output.profile_window_s",
        o.profile_window_s,
        &format!("must be at least one particle step ({dt:e} s)"),
    )?;
    check(
        o.flush_interval_s >= 0.01,
        "output.flush_interval_s",
        o.flush_interval_s,
        "must be at least 0.01 s (wall clock; each flush writes a Parquet part per table)",
    )?;
    check(
        o.checkpoint_interval_s >= 0.01,
        "output.checkpoint_interval_s",
        o.checkpoint_interval_s,
        "must be at least 0.01 s (wall clock; each checkpoint writes the whole state)",
    )?;
    let st = &o.steady_state;
    check(
        st.window_s >= dt,
        "output.steady_state.window_s",
        st.window_s,
        &format!("must be at least one particle step ({dt:e} s)"),
    )?;
    check(
        st.tolerance > 0.0 && st.tolerance < 1.0,
        "output.steady_state.tolerance",
        st.tolerance,
        "must be in (0, 1)",
    )?;
    if let Some(t0) = st.statistics_start_s {
        check(t0 >= 0.0, "output.steady_state.statistics_start_s", t0, "must be >= 0 s")?;
    }
    Ok(())
}

/// Roughness length of a scene [m]: given, or d_p / 30 (physics-notes item 9).
pub fn roughness_length(s: &Scenario) -> f64 {
    s.gas.roughness_length_m.unwrap_or(s.grains.diameter_m / 30.0)
}

/// Where the scene's gas turbulence starts: its `gas.turbulence_origin`, or
/// the bed surface (`Wall`, the paper's literal treatment, is the option).
pub fn turbulence_origin(s: &Scenario) -> TurbulenceOrigin {
    s.gas.turbulence_origin.unwrap_or(TurbulenceOrigin::BedSurface)
}

fn validate_gas(s: &Scenario) -> Result<(), ScenarioError> {
    let g = &s.gas;
    check(
        g.density_kg_m3 > 0.0 && g.density_kg_m3 <= 2000.0,
        "gas.density_kg_m3",
        g.density_kg_m3,
        "must be in (0, 2000] kg/m^3",
    )?;
    check(
        g.viscosity_pa_s > 0.0 && g.viscosity_pa_s <= 10.0,
        "gas.viscosity_pa_s",
        g.viscosity_pa_s,
        "must be in (0, 10] Pa s",
    )?;
    check(
        g.top_shear_stress_pa >= 0.0 && g.top_shear_stress_pa <= 1000.0,
        "gas.top_shear_stress_pa",
        g.top_shear_stress_pa,
        "must be in [0, 1000] Pa",
    )?;
    check(
        g.turbulence_intensity >= 0.0 && g.turbulence_intensity <= 1.0,
        "gas.turbulence_intensity",
        g.turbulence_intensity,
        "must be in [0, 1]",
    )?;
    if g.solve_beside_particles && !s.physics.gas.is_gridded() {
        return Err(invalid(
            "gas.solve_beside_particles",
            true,
            format!("needs a gridded gas (Column or SimplecKEpsilon); physics.gas is {:?}", s.physics.gas),
        ));
    }
    let sv = &g.solver;
    if sv.outer_iterations == 0 || sv.outer_iterations > 50 {
        return Err(invalid("gas.solver.outer_iterations", sv.outer_iterations, "must be in [1, 50]"));
    }
    if sv.momentum_sweeps == 0 || sv.momentum_sweeps > 100 {
        return Err(invalid("gas.solver.momentum_sweeps", sv.momentum_sweeps, "must be in [1, 100]"));
    }
    if sv.turbulence_sweeps == 0 || sv.turbulence_sweeps > 100 {
        return Err(invalid("gas.solver.turbulence_sweeps", sv.turbulence_sweeps, "must be in [1, 100]"));
    }
    check(
        sv.pressure_tolerance > 0.0 && sv.pressure_tolerance < 1.0,
        "gas.solver.pressure_tolerance",
        sv.pressure_tolerance,
        "must be in (0, 1), relative to the initial mass imbalance",
    )?;
    if sv.pressure_max_iterations == 0 || sv.pressure_max_iterations > 10_000 {
        return Err(invalid("gas.solver.pressure_max_iterations", sv.pressure_max_iterations, "must be in [1, 10000]"));
    }
    if g.nx == 0 || g.nx > 4096 {
        return Err(invalid("gas.nx", g.nx, "must be in [1, 4096] cells"));
    }
    if g.ny < 4 || g.ny > 4096 {
        return Err(invalid("gas.ny", g.ny, "must be in [4, 4096] cells"));
    }
    let y0 = roughness_length(s);
    check(
        y0 > 0.0 && y0 < 0.1 * s.domain.height_m,
        "gas.roughness_length_m",
        y0,
        "must be in (0, domain.height_m / 10) m",
    )?;
    if s.physics.gas == GasModel::LogProfile {
        return Ok(()); // no grid
    }
    let dy = s.domain.height_m / g.ny as f64;
    check(
        y0 < 0.1 * dy,
        "gas.roughness_length_m",
        y0,
        &format!("must be in (0, dy/10 = {:.3e}) m, so that the first cell lies in the log layer", 0.1 * dy),
    )?;
    Ok(())
}

/// Checks every field against its allowed range and computes the derived
/// numbers. Each group of fields has its own check, in the order a scene
/// reads: domain and grains, contact, time, physics and gas, output.
pub fn validate(s: &Scenario) -> Result<Derived, ScenarioError> {
    if s.version != SCENARIO_VERSION {
        return Err(invalid("version", s.version, format!("this saltecs reads version {SCENARIO_VERSION}")));
    }
    if s.name.is_empty() || s.name.contains(['/', '\\']) {
        return Err(invalid("name", format!("{:?}", s.name), "must be a non-empty name without `/`"));
    }
    validate_domain_and_grains(s)?;
    // Both laws cap the tangential force at mu |f_n|.
    let mu = s.contact.friction_coefficient;
    check((0.0..=10.0).contains(&mu), "contact.friction_coefficient", mu, "must be in [0, 10]")?;
    let contact = match s.contact.law {
        ContactLawKind::Linear => validate_linear_contact(s)?,
        ContactLawKind::HertzMindlin => validate_hertz_contact(s)?,
    };
    validate_time(s, &contact)?;
    validate_physics(s)?;
    validate_output(s)?;
    validate_measurements(s)?;
    Ok(contact)
}

/// Smallest grain [m]: finer dust is cohesive, which no contact law here models.
const MIN_DIAMETER_M: f64 = 1e-6;
/// Lightest grain material [kg/m^3] (expanded polystyrene beads, the
/// lightest grains used in wind tunnels, are 10-30).
const MIN_GRAIN_DENSITY_KG_M3: f64 = 10.0;

fn validate_domain_and_grains(s: &Scenario) -> Result<(), ScenarioError> {
    let d = &s.domain;
    check(d.width_m > 0.0 && d.width_m <= 100.0, "domain.width_m", d.width_m, "must be in (0, 100] m")?;
    check(d.height_m > 0.0 && d.height_m <= 100.0, "domain.height_m", d.height_m, "must be in (0, 100] m")?;
    let g = &s.grains;
    check(g.diameter_m > 0.0 && g.diameter_m <= 0.01, "grains.diameter_m", g.diameter_m, "must be in (0, 0.01] m")?;
    check(
        g.diameter_m >= MIN_DIAMETER_M,
        "grains.diameter_m",
        g.diameter_m,
        &format!("must be at least {MIN_DIAMETER_M:e} m (finer dust is cohesive, which no contact law here models)"),
    )?;
    check(
        g.density_kg_m3 > 0.0 && g.density_kg_m3 <= 25_000.0,
        "grains.density_kg_m3",
        g.density_kg_m3,
        "must be in (0, 25000] kg/m^3",
    )?;
    check(
        g.density_kg_m3 >= MIN_GRAIN_DENSITY_KG_M3,
        "grains.density_kg_m3",
        g.density_kg_m3,
        &format!(
            "must be at least {MIN_GRAIN_DENSITY_KG_M3} kg/m^3 (expanded polystyrene, the lightest grains in use)"
        ),
    )?;
    let nb = &s.neighbour;
    check(
        nb.skin_fraction > 0.0 && nb.skin_fraction <= 2.0,
        "neighbour.skin_fraction",
        nb.skin_fraction,
        "must be in (0, 2] diameters",
    )?;
    check(
        nb.adaptive_skin_steps <= 1000,
        "neighbour.adaptive_skin_steps",
        nb.adaptive_skin_steps as f64,
        "must be in [0, 1000] particle steps",
    )?;
    let min_width = 3.0 * g.diameter_m * (1.0 + nb.skin_fraction);
    check(
        d.width_m >= min_width,
        "domain.width_m",
        d.width_m,
        &format!("must be at least 3 neighbour cells, 3 d (1 + skin) = {min_width:.4e} m"),
    )?;
    check(
        d.height_m >= 10.0 * g.diameter_m,
        "domain.height_m",
        d.height_m,
        &format!("must be at least 10 diameters = {:.4e} m", 10.0 * g.diameter_m),
    )?;
    let total = g.bed_count as u64 + g.launched_count as u64;
    // An empty channel (no grains) is a valid scene once there is a gas.
    let min_grains = if s.physics.gas == GasModel::None { 1 } else { 0 };
    if total < min_grains || total > 50_000_000 {
        return Err(invalid(
            "grains.bed_count",
            g.bed_count,
            format!("bed_count + launched_count must be in [{min_grains}, 5e7]"),
        ));
    }
    check(
        g.launch_height_m > 5.0 * g.diameter_m && g.launch_height_m < d.height_m,
        "grains.launch_height_m",
        g.launch_height_m,
        &format!("must be above 5 diameters ({:.3e} m) and below domain.height_m", 5.0 * g.diameter_m),
    )?;
    check(
        g.launch_velocity_m_s.0.abs() < 1e3,
        "grains.launch_velocity_m_s",
        g.launch_velocity_m_s.0,
        "|u| < 1000 m/s",
    )?;
    check(g.launch_velocity_m_s.1.abs() < 1e3, "grains.launch_velocity_m_s", g.launch_velocity_m_s.1, "|v| < 1000 m/s")
}

/// Fields of the other law, refused so that a scene says only what it runs.
fn refuse_unused(field: &'static str, given: Option<f64>, law: &str) -> Result<(), ScenarioError> {
    match given {
        Some(v) => Err(invalid(
            field,
            shown(v),
            format!("the {law} contact law (contact.law) does not read it; clear it (`--set {field}=none`)"),
        )),
        None => Ok(()),
    }
}

fn validate_linear_contact(s: &Scenario) -> Result<Derived, ScenarioError> {
    let (g, c) = (&s.grains, &s.contact);
    refuse_unused("contact.youngs_modulus_pa", c.youngs_modulus_pa, "linear")?;
    refuse_unused("contact.poisson_ratio", c.poisson_ratio, "linear")?;
    refuse_unused("contact.reference_impact_speed_m_s", c.reference_impact_speed_m_s, "linear")?;
    check(
        c.stiffness_n_m > 0.0 && c.stiffness_n_m <= 1e9,
        "contact.stiffness_n_m",
        c.stiffness_n_m,
        "must be in (0, 1e9] N/m",
    )?;
    let mass = GrainProps::sphere_mass_kg(g.density_kg_m3, g.diameter_m);
    let k = c.stiffness_n_m;
    // Above critical damping 2 sqrt(m_eff k) a contact no longer rebounds and
    // Eq. (18) has no meaning; the pair contact (m/2) is the first to get there.
    let critical = 2.0 * (0.5 * mass * k).sqrt();
    // The limit follows from three other fields: named, so that a user who
    // changed one of them sees why a damping they did not touch is refused.
    let critical_from = format!(
        "critical damping of a pair contact, 2 sqrt(k m_p / 2) from contact.stiffness_n_m = {}, \
         grains.density_kg_m3 = {} and grains.diameter_m = {}",
        shown(k),
        shown(g.density_kg_m3),
        shown(g.diameter_m)
    );
    let eta = match (c.damping_n_s_m, c.restitution) {
        (Some(eta), None) => {
            check(
                eta >= 0.0 && eta < critical,
                "contact.damping_n_s_m",
                eta,
                &format!("must be in [0, {critical:.4e}) N s/m ({critical_from})"),
            )?;
            eta
        }
        (None, Some(e)) => {
            check(e > 0.0 && e <= 1.0, "contact.restitution", e, "must be in (0, 1]")?;
            let eta = damping_for_restitution(e, mass, k);
            check(
                eta < critical,
                "contact.restitution",
                e,
                &format!("gives eta = {eta:.4e} N s/m, at or above {critical:.4e} N s/m ({critical_from})"),
            )?;
            eta
        }
        (Some(eta), Some(e)) => {
            return Err(invalid(
                "contact.restitution",
                e,
                format!(
                    "contact.damping_n_s_m = {eta} is given too; give one of the two \
                     (with --set, clear the other: `--set contact.damping_n_s_m=none`)"
                ),
            ));
        }
        (None, None) => {
            return Err(invalid(
                "contact.damping_n_s_m",
                "missing",
                "give contact.damping_n_s_m or contact.restitution",
            ));
        }
    };
    let eta_t = c.tangential_damping_n_s_m.unwrap_or(eta);
    check(
        eta_t >= 0.0 && eta_t < critical,
        "contact.tangential_damping_n_s_m",
        eta_t,
        &format!("must be in [0, {critical:.4e}) N s/m ({critical_from})"),
    )?;
    let tsuji = std::f64::consts::PI / 5.0 * (mass / k).sqrt();
    Ok(Derived {
        mass_kg: mass,
        inertia_kg_m2: GrainProps::sphere_inertia_kg_m2(mass, g.diameter_m),
        eta_n_s_m: eta,
        eta_t_n_s_m: eta_t,
        restitution_wall: restitution(eta, mass, k),
        restitution_pair: restitution(eta, 0.5 * mass, k),
        contact_time_wall_s: std::f64::consts::PI * (mass / k).sqrt(),
        contact_time_pair_s: std::f64::consts::PI * (0.5 * mass / k).sqrt(),
        tsuji_limit_s: tsuji,
        step_limit_s: tsuji,
        law: ContactLaw::Linear,
    })
}

/// Hertz-Mindlin: the material, a target restitution (Tsuji's alpha from
/// it), friction; its step limit from the contact at the reference speed.
fn validate_hertz_contact(s: &Scenario) -> Result<Derived, ScenarioError> {
    let (g, c) = (&s.grains, &s.contact);
    let law = "Hertz-Mindlin";
    refuse_unused("contact.damping_n_s_m", c.damping_n_s_m, law)?;
    refuse_unused("contact.tangential_damping_n_s_m", c.tangential_damping_n_s_m, law)?;
    let need = |field: &'static str, v: Option<f64>| {
        v.ok_or_else(|| invalid(field, "missing", "the Hertz-Mindlin law (contact.law) needs it"))
    };
    let young = need("contact.youngs_modulus_pa", c.youngs_modulus_pa)?;
    let nu = need("contact.poisson_ratio", c.poisson_ratio)?;
    let e = need("contact.restitution", c.restitution)?;
    check((1e4..=1e12).contains(&young), "contact.youngs_modulus_pa", young, "must be in [1e4, 1e12] Pa")?;
    check(nu > -1.0 && nu < 0.5, "contact.poisson_ratio", nu, "must be in (-1, 0.5)")?;
    check(e > 0.0 && e <= 1.0, "contact.restitution", e, "must be in (0, 1]")?;
    let alpha = sys::contact::tsuji_alpha(e).ok_or_else(|| {
        invalid("contact.restitution", e, "is below what Tsuji's dashpot reaches (alpha <= 10): the grains would stick")
    })?;
    let v_ref = c.reference_impact_speed_m_s.unwrap_or(10.0);
    check((1e-3..=1e3).contains(&v_ref), "contact.reference_impact_speed_m_s", v_ref, "must be in [1e-3, 1e3] m/s")?;
    let h = HertzMindlin {
        normal_pa: 4.0 / 3.0 * young / (2.0 * (1.0 - nu * nu)),
        tangential_pa: 8.0 * young / (4.0 * (2.0 - nu) * (1.0 + nu)),
        alpha,
    };
    let mass = GrainProps::sphere_mass_kg(g.density_kg_m3, g.diameter_m);
    let r = 0.5 * g.diameter_m;
    let wall = sys::contact::hertz_contact_time_s(h.normal_pa, r, mass, v_ref);
    let pair = sys::contact::hertz_contact_time_s(h.normal_pa, 0.5 * r, 0.5 * mass, v_ref);
    Ok(Derived {
        mass_kg: mass,
        inertia_kg_m2: GrainProps::sphere_inertia_kg_m2(mass, g.diameter_m),
        eta_n_s_m: 0.0,
        eta_t_n_s_m: 0.0,
        restitution_wall: e,
        restitution_pair: e,
        contact_time_wall_s: wall,
        contact_time_pair_s: pair,
        tsuji_limit_s: f64::NAN,
        step_limit_s: wall / 5.0,
        law: ContactLaw::HertzMindlin(h),
    })
}

/// Shortest particle step accepted [s]: below it a second of simulated time
/// is more than 1e10 steps, a run that never ends (a typo, not a choice).
const MIN_PARTICLE_STEP_S: f64 = 1e-10;

fn validate_time(s: &Scenario, c: &Derived) -> Result<(), ScenarioError> {
    let t = &s.time;
    let limit = c.step_limit_s;
    check(t.particle_step_s > 0.0, "time.particle_step_s", t.particle_step_s, "must be > 0 s")?;
    check(
        t.particle_step_s >= MIN_PARTICLE_STEP_S,
        "time.particle_step_s",
        t.particle_step_s,
        &format!("must be at least {MIN_PARTICLE_STEP_S:e} s (1e10 steps per simulated second)"),
    )?;
    if t.particle_step_s > limit && !t.allow_above_tsuji_limit {
        let which = match c.law {
            ContactLaw::Linear => "the Eq. (19) limit (pi/5) sqrt(m_p/k_s)".to_string(),
            ContactLaw::HertzMindlin(_) => format!(
                "the Hertz-Mindlin limit, a fifth of a wall contact at {} m/s (contact.reference_impact_speed_m_s),",
                shown(s.contact.reference_impact_speed_m_s.unwrap_or(10.0))
            ),
        };
        return Err(invalid(
            "time.particle_step_s",
            format!("{:e} s", t.particle_step_s),
            format!(
                "exceeds {which} = {limit:.4e} s; lower it, or pass \
                 --allow-large-step (time.allow_above_tsuji_limit = true) to run anyway"
            ),
        ));
    }
    if t.substeps_per_gas_step == 0 || t.substeps_per_gas_step > 10_000 {
        return Err(invalid("time.substeps_per_gas_step", t.substeps_per_gas_step, "must be in [1, 10000]"));
    }
    check(t.duration_s > 0.0 && t.duration_s <= 1e5, "time.duration_s", t.duration_s, "must be in (0, 1e5] s")?;
    check(
        t.duration_s >= t.particle_step_s,
        "time.duration_s",
        t.duration_s,
        &format!("must be at least one particle step ({:e} s)", t.particle_step_s),
    )
}

fn validate_physics(s: &Scenario) -> Result<(), ScenarioError> {
    let p = &s.physics;
    check(
        p.gravity_m_s2 >= 0.0 && p.gravity_m_s2 <= 1000.0,
        "physics.gravity_m_s2",
        p.gravity_m_s2,
        "must be in [0, 1000] m/s^2",
    )?;
    if p.magnus && p.gas == GasModel::None {
        return Err(invalid("physics.magnus", true, "the Magnus force needs a gas model (physics.gas is None)"));
    }
    if p.fluid_torque && p.gas == GasModel::None {
        return Err(invalid("physics.fluid_torque", true, "the fluid torque needs a gas model (physics.gas is None)"));
    }
    if p.gas != GasModel::None {
        validate_gas(s)?;
    }
    Ok(())
}

fn validate_output(s: &Scenario) -> Result<(), ScenarioError> {
    let (o, t) = (&s.output, &s.time);
    if o.folder.is_empty() {
        return Err(invalid("output.folder", "\"\"", "must name a folder"));
    }
    check(
        o.sample_interval_s >= t.particle_step_s,
        "output.sample_interval_s",
        o.sample_interval_s,
        &format!("must be at least one particle step ({:e} s)", t.particle_step_s),
    )
}
