//! The serde types of a scenario file (RON). Every key carries its unit in its
//! name; dimensionless keys say what they are. Validation and derived numbers
//! live in the root crate (`saltecs::scenario`).

use serde::{Deserialize, Serialize};

/// The scenario format version this build reads.
pub const SCENARIO_VERSION: u32 = 1;

/// A complete scene.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Format version of the file; this build reads [`SCENARIO_VERSION`].
    pub version: u32,
    /// Short name of the scene (the default output folder is `out/<name>`).
    pub name: String,
    pub domain: Domain,
    pub grains: Grains,
    pub contact: ContactParams,
    /// Bottom wall for grains (default: `Smooth`).
    #[serde(default)]
    pub bottom_wall: BottomWall,
    /// Top boundary for grains (default: `Reflective`).
    #[serde(default)]
    pub top: TopBoundary,
    pub time: TimeParams,
    #[serde(default)]
    pub physics: Physics,
    #[serde(default)]
    pub neighbour: Neighbour,
    /// The gas and its grid (used when `physics.gas` is not `None`).
    #[serde(default)]
    pub gas: Gas,
    pub output: Output,
}

/// The 2D box: periodic in x, wall at y = 0, top boundary at y = height.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Domain {
    /// Width along the wind, periodic [m] (paper: 0.15).
    pub width_m: f64,
    /// Height [m] (paper: 0.35, Case 3: 0.5).
    pub height_m: f64,
}

/// The grains and their initial state.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Grains {
    /// Diameter [m] (paper: 3.3e-4).
    pub diameter_m: f64,
    /// Density [kg/m^3] (paper: 2650).
    pub density_kg_m3: f64,
    /// Grains in the initial bed (paper: 8000).
    pub bed_count: u32,
    /// Grains launched above the bed to start the splash (paper: 30).
    pub launched_count: u32,
    /// Seed of the random generator for the initial state.
    pub seed: u64,
    /// Optional CSV with the bed (`id,x_m,y_m,u_m_s,v_m_s,omega_rad_s,diameter_m`),
    /// relative to the scenario file. Without it the bed is generated.
    #[serde(default)]
    pub bed_csv: Option<String>,
    /// Launched grains start between 5 diameters and this height above the bed top [m]
    /// (default: 0.05).
    #[serde(default = "default_launch_height")]
    pub launch_height_m: f64,
    /// Initial velocity `(u, v)` of launched grains [m/s] (default: `(0.0, 0.0)`).
    #[serde(default)]
    pub launch_velocity_m_s: (f64, f64),
}

fn default_launch_height() -> f64 {
    0.05
}

/// Linear spring-dashpot contact law, Eqs. (16)-(17).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ContactParams {
    /// Normal and tangential stiffness k_s [N/m] (paper: 1500).
    pub stiffness_n_m: f64,
    /// Normal damping eta [N s/m] (paper: 0.002). Give this or `restitution`.
    #[serde(default)]
    pub damping_n_s_m: Option<f64>,
    /// Target particle-wall restitution (paper: 0.7); eta then follows from the
    /// corrected Eq. (18) with m = m_p. Give this or `damping_n_s_m`.
    #[serde(default)]
    pub restitution: Option<f64>,
    /// Coulomb friction coefficient mu_s, dimensionless (paper: 0.4).
    pub friction_coefficient: f64,
    /// Tangential damping [N s/m] (default: the normal eta, as Eq. 17 writes it;
    /// LAMMPS's peer runs use 0).
    #[serde(default)]
    pub tangential_damping_n_s_m: Option<f64>,
    /// The contact law (default: the paper's linear spring-dashpot, which
    /// `stiffness_n_m` and the dampings parametrise).
    #[serde(default)]
    pub law: ContactLawKind,
    /// Hertz-Mindlin: the grains' Young's modulus E [Pa] (quartz: about 7e10;
    /// DEM codes often soften it to 1e7-1e8 for a longer step).
    #[serde(default)]
    pub youngs_modulus_pa: Option<f64>,
    /// Hertz-Mindlin: the grains' Poisson ratio nu (quartz: about 0.17).
    #[serde(default)]
    pub poisson_ratio: Option<f64>,
    /// Hertz-Mindlin: the impact speed whose contact the particle step must
    /// resolve [m/s] (default 10: the fastest impacts of the paper's Case 1).
    /// A Hertz contact is shorter the faster the impact.
    #[serde(default)]
    pub reference_impact_speed_m_s: Option<f64>,
}

/// Which contact law the grains follow.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ContactLawKind {
    /// Linear spring-dashpot, Kang & Liu Eqs. (16)-(17): `stiffness_n_m`,
    /// `damping_n_s_m` or `restitution`, `friction_coefficient`.
    #[default]
    Linear,
    /// Hertz normal force `(4/3) E* sqrt(R*) delta^(3/2)` with a dashpot
    /// `alpha sqrt(m* k_n) delta^(1/4)` whose alpha gives `restitution` at
    /// any impact speed (Tsuji et al. 1992), Mindlin's tangential stiffness
    /// `8 G* sqrt(R* delta)` with the same damping ratio, Coulomb cap at
    /// `friction_coefficient`: `youngs_modulus_pa`, `poisson_ratio`,
    /// `restitution`. The wall is of the grains' material.
    HertzMindlin,
}

/// The bottom wall at y = 0, seen by grains.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum BottomWall {
    /// A flat wall of infinite mass (Cases 1 and 3).
    #[default]
    Smooth,
    /// Grains touching the wall are held fixed from then on (Case 2).
    Rough,
}

/// The top boundary at y = height, seen by grains.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TopBoundary {
    /// Specular reflection: the grain is mirrored back and its v reversed.
    #[default]
    Reflective,
}

/// Time stepping.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct TimeParams {
    /// Particle step dt_p [s] (paper: 2e-6); must stay below Eq. (19).
    pub particle_step_s: f64,
    /// Particle steps per gas step, dt_f / dt_p (paper: 10, default: 10).
    #[serde(default = "default_substeps")]
    pub substeps_per_gas_step: u32,
    /// Simulated time [s].
    pub duration_s: f64,
    /// Run even though `particle_step_s` exceeds the Eq. (19) limit (default: false).
    #[serde(default)]
    pub allow_above_tsuji_limit: bool,
}

impl TimeParams {
    /// The gas step dt_f = substeps x dt_p [s]: the one definition every
    /// part of saltecs reads.
    pub fn gas_step_s(&self) -> f64 {
        crate::TimeSteps::of(self).gas_step_s()
    }
}

fn default_substeps() -> u32 {
    10
}

/// Physics switches and constants.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Physics {
    /// Gravitational acceleration, pointing to -y [m/s^2] (default: 9.81).
    #[serde(default = "default_gravity")]
    pub gravity_m_s2: f64,
    /// Gas model (default: `None`, still air and no gas systems).
    #[serde(default)]
    pub gas: GasModel,
    /// Magnus force Eq. (10) (default: false; needs a gas model).
    #[serde(default)]
    pub magnus: bool,
    /// Fluid torque Eq. (15) (default: false; needs a gas model).
    #[serde(default)]
    pub fluid_torque: bool,
}

fn default_gravity() -> f64 {
    9.81
}

impl Default for Physics {
    fn default() -> Self {
        Physics { gravity_m_s2: default_gravity(), gas: GasModel::None, magnus: false, fluid_torque: false }
    }
}

/// Which gas model runs; only the chosen one is scheduled.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GasModel {
    /// Still air: no gas systems are scheduled.
    #[default]
    None,
    /// Prescribed wind `u = (u*/kappa) ln(y/y0)`, one-way: grains feel it, it feels nothing.
    LogProfile,
    /// Horizontally averaged column (one cell per row): `d(alpha rho u)/dt = d(tau)/dy - f_drag,x`
    /// with a mixing-length stress and the shear stress at the top; two-way.
    Column,
    /// The paper's model: 2D finite volumes on a non-staggered grid (Rhie-Chow),
    /// SIMPLEC, QUICK convection for momentum, standard k-epsilon with wall
    /// functions; two-way.
    SimplecKEpsilon,
}

impl GasModel {
    /// A model with gas equations on a grid and two-way coupling (`Column`,
    /// `SimplecKEpsilon`): the one definition the schedule, the checkpoint and the probes read.
    pub fn is_gridded(self) -> bool {
        matches!(self, GasModel::Column | GasModel::SimplecKEpsilon)
    }
}

/// The gas: properties, forcing and grid.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Gas {
    /// Density rho_f [kg/m^3] (paper: 1.2).
    #[serde(default = "default_rho_f")]
    pub density_kg_m3: f64,
    /// Dynamic viscosity mu_f [Pa s] (paper: 1.785e-5).
    #[serde(default = "default_mu_f")]
    pub viscosity_pa_s: f64,
    /// Constant shear stress on the top boundary [Pa] (paper: 14.7); sets u* = sqrt(tau / rho).
    #[serde(default = "default_tau")]
    pub top_shear_stress_pa: f64,
    /// Roughness length y0 of the log profile [m] (default: d_p / 30).
    #[serde(default)]
    pub roughness_length_m: Option<f64>,
    /// Cells along x (paper: 75; `Column` uses one).
    #[serde(default = "default_nx")]
    pub nx: u32,
    /// Cells along y (paper: 100, Case 3: 125).
    #[serde(default = "default_ny")]
    pub ny: u32,
    /// Initial turbulence intensity, dimensionless (paper: 0.037).
    #[serde(default = "default_ti")]
    pub turbulence_intensity: f64,
    /// Iteration counts and tolerances of the `SimplecKEpsilon` solve (ignored by the other models).
    #[serde(default)]
    pub solver: SimplecSolver,
    /// Where the gas's turbulence starts (default `BedSurface`, see
    /// [`TurbulenceOrigin`]).
    #[serde(default)]
    pub turbulence_origin: Option<TurbulenceOrigin>,
    /// `true`: a gridded gas is solved on its own thread while the particle
    /// steps of the same gas step run, and the grains feel the gas of the
    /// step before (the coupling lagged by one gas step, 2e-5 s in the
    /// paper's cases). Faster on two or more threads, the same work on one;
    /// it changes the numbers (what it costs and changes:
    /// `results/tradeoff/lagged/`). Default `false`: the paper's order, the
    /// gas solved first and the grains feeling the new gas.
    #[serde(default)]
    pub solve_beside_particles: bool,
}

/// Where a gridded gas's turbulent mixing starts.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TurbulenceOrigin {
    /// At the bed surface, measured every gas step (the default of every
    /// gridded model): the gas above the bed sees a rough wall of roughness
    /// `y0` at the bed surface and no turbulent mixing inside the packed bed
    /// (`Column`: the rough wall function at the lowest cell face at or above
    /// the surface, the log law's own difference between the cell centres
    /// above, viscous stress below; `SimplecKEpsilon`: its wall functions in
    /// the lowest row of cells wholly above the surface, `mu_t = 0` below).
    BedSurface,
    /// At the bottom wall `y = 0`, through the bed, as the paper writes its
    /// model (`kappa y`; SIMPLEC's wall functions at y = 0): the bed then acts
    /// as a roughness as tall as itself. The paper's literal treatment, kept
    /// so that its cases can be run as published.
    Wall,
}

/// How hard the SIMPLEC solve works per gas step: the cost and mass-balance
/// knobs of the paper's gas model. The defaults were set from measured
/// residuals (systems/src/gas/simplec.rs): two line sweeps left a momentum
/// residual ~1e-4 of its starting value at the paper's gas step (measured with
/// the earlier sequential sweeps; the red-black ones converge at least as far
/// at that step, and more slowly at much longer gas steps: unit test there).
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SimplecSolver {
    /// SIMPLEC outer iterations per gas step (momentum, pressure, k-epsilon).
    pub outer_iterations: u32,
    /// Alternating (red-black) line sweeps for u and v per outer iteration.
    pub momentum_sweeps: u32,
    /// Line sweeps for k and epsilon per outer iteration.
    pub turbulence_sweeps: u32,
    /// Pressure correction: relative residual at which conjugate gradients stop, dimensionless.
    pub pressure_tolerance: f64,
    /// Pressure correction: most conjugate-gradient iterations per outer iteration.
    pub pressure_max_iterations: u32,
}

impl Default for SimplecSolver {
    fn default() -> Self {
        SimplecSolver {
            outer_iterations: 2,
            momentum_sweeps: 2,
            turbulence_sweeps: 2,
            pressure_tolerance: 1e-3,
            pressure_max_iterations: 40,
        }
    }
}

fn default_rho_f() -> f64 {
    1.2
}
fn default_mu_f() -> f64 {
    1.785e-5
}
fn default_tau() -> f64 {
    14.7
}
fn default_nx() -> u32 {
    75
}
fn default_ny() -> u32 {
    100
}
fn default_ti() -> f64 {
    0.037
}

impl Default for Gas {
    fn default() -> Self {
        Gas {
            density_kg_m3: default_rho_f(),
            viscosity_pa_s: default_mu_f(),
            top_shear_stress_pa: default_tau(),
            roughness_length_m: None,
            nx: default_nx(),
            ny: default_ny(),
            turbulence_intensity: default_ti(),
            solver: SimplecSolver::default(),
            turbulence_origin: None,
            solve_beside_particles: false,
        }
    }
}

/// Neighbour search.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Neighbour {
    /// Verlet skin as a fraction of the diameter, dimensionless (default: 0.2, as the LAMMPS peer).
    #[serde(default = "default_skin")]
    pub skin_fraction: f64,
    /// When the pair list is rebuilt (default: `WhenMoved`).
    #[serde(default)]
    pub rebuild: Rebuild,
    /// Fast grains get a skin that lasts them this many particle steps at the
    /// speed they had at the build (capped at two diameters), so that saltating
    /// grains do not force a rebuild every step or two; 0: one skin for all
    /// (default 30: half the builds of 10 in saltation, what that saves
    /// measured in `bench/RESULTS.md`, "fast grains reach 30 steps by
    /// default"; the physics is the same at any value, only the pair order
    /// and with it the round-off differ; 10 gives the numbers of earlier
    /// versions).
    #[serde(default = "default_adaptive_skin_steps")]
    pub adaptive_skin_steps: u32,
}

fn default_adaptive_skin_steps() -> u32 {
    30
}

fn default_skin() -> f64 {
    0.2
}

impl Default for Neighbour {
    fn default() -> Self {
        Neighbour {
            skin_fraction: default_skin(),
            rebuild: Rebuild::WhenMoved,
            adaptive_skin_steps: default_adaptive_skin_steps(),
        }
    }
}

/// Pair-list rebuild policy.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Rebuild {
    /// When the largest displacement since the last build exceeds half the skin.
    #[default]
    WhenMoved,
    /// Every particle step (for measuring what the skin saves).
    EveryStep,
}

/// Output.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Output {
    /// Output folder, relative to the working directory (`--out` overrides it).
    pub folder: String,
    /// Interval between samples of the time series, the impact band and the probes [s].
    pub sample_interval_s: f64,
    /// Heights above the bed surface of the velocity probes [m] (paper Sec. 4.4: 4, 20, 80 mm).
    #[serde(default = "default_probe_heights")]
    pub probe_heights_m: Vec<f64>,
    /// Full width of the band around each probe height [m]: a grain is sampled
    /// when its centre is within half of it (default 1 mm).
    #[serde(default = "default_probe_band")]
    pub probe_band_m: f64,
    /// Height of the impact/lift-off band above the bed surface [m] (paper Sec. 4.2: 1 mm).
    #[serde(default = "default_impact_band")]
    pub impact_band_m: f64,
    /// Height bin of the profiles [m] (default 1 mm).
    #[serde(default = "default_profile_bin")]
    pub profile_bin_m: f64,
    /// Profiles are averaged over windows this long [s]; one row per bin per window (default 0.05 s).
    #[serde(default = "default_profile_window")]
    pub profile_window_s: f64,
    /// How the steady state is detected.
    #[serde(default)]
    pub steady_state: SteadyState,
    /// Wall-clock seconds between writes of the buffered rows as Parquet parts:
    /// what a killed run can lose at most (default 30 s).
    #[serde(default = "default_flush")]
    pub flush_interval_s: f64,
    /// Wall-clock seconds between checkpoints (`<out>/checkpoints/`): what a
    /// killed run can lose at most, once resumed with `saltecs resume`
    /// (default 300 s; one is also written at the start and at the end).
    #[serde(default = "default_checkpoint")]
    pub checkpoint_interval_s: f64,
}

fn default_flush() -> f64 {
    30.0
}

fn default_checkpoint() -> f64 {
    300.0
}

/// Steady-state criterion: the means of the airborne grain count and of the
/// total horizontal mass flux over the last `window_s` differ from those over
/// each of the two windows before by less than `tolerance` (relative, with a
/// floor of one grain and of one grain's flux at 1 m/s so that a bed at rest
/// counts as steady). Two comparisons, so that the flat top of an overshoot
/// is not taken for a steady state.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SteadyState {
    /// Length of each of the three compared windows [s] (default 0.25 s).
    #[serde(default = "default_steady_window")]
    pub window_s: f64,
    /// Largest relative change between the two windows, dimensionless (default 0.05).
    #[serde(default = "default_steady_tolerance")]
    pub tolerance: f64,
    /// Statistics start here instead of at the detected steady state [s] (default: detected).
    #[serde(default)]
    pub statistics_start_s: Option<f64>,
}

impl Default for SteadyState {
    fn default() -> Self {
        SteadyState {
            window_s: default_steady_window(),
            tolerance: default_steady_tolerance(),
            statistics_start_s: None,
        }
    }
}

impl Output {
    /// An output section with the default measurements.
    pub fn new(folder: &str, sample_interval_s: f64) -> Output {
        Output {
            folder: folder.to_string(),
            sample_interval_s,
            probe_heights_m: default_probe_heights(),
            probe_band_m: default_probe_band(),
            impact_band_m: default_impact_band(),
            profile_bin_m: default_profile_bin(),
            profile_window_s: default_profile_window(),
            steady_state: SteadyState::default(),
            flush_interval_s: default_flush(),
            checkpoint_interval_s: default_checkpoint(),
        }
    }
}

/// The default probe heights above the bed [m]: 4, 20 and 80 mm, the paper's.
pub fn default_probe_heights() -> Vec<f64> {
    vec![0.004, 0.02, 0.08]
}
fn default_probe_band() -> f64 {
    1e-3
}
fn default_impact_band() -> f64 {
    1e-3
}
fn default_profile_bin() -> f64 {
    1e-3
}
fn default_profile_window() -> f64 {
    0.05
}
fn default_steady_window() -> f64 {
    0.25
}
fn default_steady_tolerance() -> f64 {
    0.05
}
