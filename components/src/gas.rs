//! Gas resources: parameters, the cell-centred field and the coupling ledger.

use bevy_ecs::prelude::*;
use glam::DVec2;

use crate::scenario::{GasModel, SimplecSolver, TurbulenceOrigin};

/// von Karman's constant (paper: 0.4).
pub const KAPPA: f64 = 0.4;

/// Gas parameters in the form the kernels use.
#[derive(Resource, Clone, Debug, PartialEq)]
pub struct GasParams {
    pub model: GasModel,
    /// Density [kg/m^3].
    pub rho_kg_m3: f64,
    /// Dynamic viscosity [Pa s].
    pub mu_pa_s: f64,
    /// Shear stress on the top boundary [Pa].
    pub tau_top_pa: f64,
    /// Friction velocity `sqrt(tau / rho)` [m/s].
    pub u_star_m_s: f64,
    /// Roughness length [m].
    pub y0_m: f64,
    /// Magnus force Eq. (10) on.
    pub magnus: bool,
    /// Fluid torque Eq. (15) on.
    pub fluid_torque: bool,
    /// Depth of a gas cell, the grain diameter (Sec. 2.1: dV = dx dy d_p) [m].
    pub depth_m: f64,
    /// Grain diameter for the drag law [m].
    pub grain_diameter_m: f64,
    /// Iterations and tolerances of the SIMPLEC solve.
    pub solver: SimplecSolver,
    /// Where turbulent mixing starts (the scene's choice, or the bed surface).
    pub turbulence_origin: TurbulenceOrigin,
    /// The gas solved beside the particle steps, the coupling lagged by one
    /// gas step (`gas.solve_beside_particles`).
    pub solve_beside_particles: bool,
}

/// The gas on a cell-centred grid, row-major: cell (i, j) is `j * nx + i`,
/// its centre at `((i + 1/2) dx, (j + 1/2) dy)`.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct GasField {
    pub nx: usize,
    pub ny: usize,
    /// Cell width [m].
    pub dx_m: f64,
    /// Cell height [m].
    pub dy_m: f64,
    /// Horizontal velocity [m/s].
    pub u: Vec<f64>,
    /// Vertical velocity [m/s].
    pub v: Vec<f64>,
    /// Pressure (relative; periodic in x) [Pa] (`SimplecKEpsilon` only).
    pub p: Vec<f64>,
    /// Turbulent kinetic energy k [m^2/s^2] (`SimplecKEpsilon` only).
    pub k: Vec<f64>,
    /// Dissipation rate epsilon [m^2/s^3] (`SimplecKEpsilon` only).
    pub eps: Vec<f64>,
    /// Rhie-Chow velocity on the east face of each cell [m/s] (`SimplecKEpsilon` only).
    pub u_east: Vec<f64>,
    /// Velocity on the north face of each cell, (ny + 1) rows with the bottom
    /// and top faces at 0 [m/s] (`SimplecKEpsilon` only).
    pub v_north: Vec<f64>,
    /// Gas volume fraction of the previous gas step, for d(alpha)/dt (`SimplecKEpsilon` only).
    pub alpha_prev: Vec<f64>,
    /// Turbulent viscosity [Pa s].
    pub mu_t: Vec<f64>,
    /// Gas volume fraction alpha_f, Eq. (4).
    pub alpha: Vec<f64>,
    /// Sum of the grains' linearised drag coefficients per unit volume [kg/(m^3 s)].
    pub drag_coef: Vec<f64>,
    /// Sum of drag coefficient times grain velocity per unit volume [N/m^3 per (m/s) x (m/s)].
    pub drag_coef_up: Vec<DVec2>,
    /// Explicit reaction of the Magnus force per unit volume [N/m^3].
    pub magnus_reaction: Vec<DVec2>,
    /// The bed surface the turbulence starts from, measured at the start of
    /// the gas step [m] (`TurbulenceOrigin::BedSurface`; 0 otherwise).
    pub bed_surface_m: f64,
}

impl GasField {
    /// Cell containing a point (clamped into the grid).
    #[inline]
    pub fn cell_of(&self, p: DVec2) -> usize {
        let i = ((p.x / self.dx_m) as isize).clamp(0, self.nx as isize - 1) as usize;
        let j = ((p.y / self.dy_m) as isize).clamp(0, self.ny as isize - 1) as usize;
        j * self.nx + i
    }

    /// Volume of a cell, `dx dy d_p` [m^3].
    pub fn cell_volume(&self, depth_m: f64) -> f64 {
        self.dx_m * self.dy_m * depth_m
    }
}

/// Momentum exchanged between the phases in the last gas step [N s]: what the
/// gas lost and what the grains received through the fluid forces.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CouplingLedger {
    pub gas_loss_n_s: DVec2,
    pub grain_gain_n_s: DVec2,
}
