//! Fluid forces on grains and their reaction on the gas: Di Felice drag
//! Eqs. (7)-(9), Magnus force Eq. (10), fluid torque Eq. (15).
//!
//! 2D conventions: spin and curl are scalars about z; `curl = dv/dx - du/dy`
//! and `a x (u, v) = a (-v, u)` for a scalar `a` along z.
//!
//! Gridded gas models couple the phases exactly: at the start of a gas step
//! each grain's drag is linearised, `F = beta (u_f - u_p)` with `beta` from
//! the current slip; the gas is advanced with that drag treated implicitly
//! (stable inside the packed bed, where `beta dt / (alpha rho dV)` is huge);
//! each grain then receives `beta (u_f^{n+1} - u_p)` from its cell, frozen for
//! the gas step's particle substeps (added in the second half kick,
//! `integrate::kick_kernel`). The gas loses exactly what the grains
//! gain, to round-off ([`CouplingLedger`]).

use std::f64::consts::PI;

use bevy_ecs::prelude::*;
use glam::DVec2;
use rayon::prelude::*;
use saltecs_components::*;

use crate::dem::integrate::GRAIN_CHUNK;

/// Di Felice exponent `chi = 3.7 - 0.65 exp(-(1.5 - log10 Re)^2 / 2)` (physics-notes item 4).
#[inline]
pub fn di_felice_chi(re: f64) -> f64 {
    if re <= 0.0 {
        return 3.7;
    }
    let l = 1.5 - re.log10();
    3.7 - 0.65 * (-0.5 * l * l).exp()
}

/// Drag coefficient `beta` such that `F_drag = beta (u_f - u_p)` [kg/s], Eqs. (7)-(9):
/// `beta = (C_d0 / 8) pi d^2 rho alpha^(2 - chi) |w|` with `C_d0 = (0.63 + 4.8 / sqrt(Re))^2`,
/// `Re = alpha rho d |w| / mu`. Written as `C_d0 |w| = (0.63 sqrt|w| + 4.8 sqrt(mu/(alpha rho d)))^2`
/// so that it stays finite (Stokes) as the slip `|w|` goes to zero.
#[inline]
pub fn drag_beta(d: f64, rho: f64, mu: f64, alpha: f64, slip: f64) -> f64 {
    let re = alpha * rho * d * slip / mu;
    let cd_w = (0.63 * slip.sqrt() + 4.8 * (mu / (alpha * rho * d)).sqrt()).powi(2);
    cd_w / 8.0 * PI * d * d * rho * alpha.powf(2.0 - di_felice_chi(re))
}

/// Magnus force Eq. (10): `(pi/8) d^3 rho [(curl/2 - omega) z] x (u_f - u_p)` [N].
#[inline]
pub fn magnus_force(d: f64, rho: f64, curl: f64, omega: f64, slip: DVec2) -> DVec2 {
    let a = PI / 8.0 * d * d * d * rho * (0.5 * curl - omega);
    DVec2::new(-a * slip.y, a * slip.x)
}

/// Fluid torque Eq. (15): `pi mu d^3 (curl/2 - omega)` [N m].
#[inline]
pub fn fluid_torque(d: f64, mu: f64, curl: f64, omega: f64) -> f64 {
    PI * mu * d * d * d * (0.5 * curl - omega)
}

/// The prescribed log wind `(u*/kappa) ln(y/y0)` (zero below y0) and its curl `-du/dy`.
#[inline]
pub fn log_wind(g: &GasParams, y: f64) -> (f64, f64) {
    if y <= g.y0_m || g.u_star_m_s == 0.0 {
        (0.0, 0.0)
    } else {
        (g.u_star_m_s / KAPPA * (y / g.y0_m).ln(), -g.u_star_m_s / (KAPPA * y))
    }
}

/// System (`SubstepSet::FluidForces`, `LogProfile`): drag, Magnus and torque from the
/// prescribed wind at each grain's exact height above the bed surface (still
/// air below it), every particle step. One-way: nothing goes back to the gas.
pub fn log_profile_forces(mut store: ResMut<GrainStore>, gas: Res<GasParams>, bed: Res<BedSurface>) {
    let d = gas.grain_diameter_m;
    let GrainStore { pos, vel, omega, inv_mass, force, torque, .. } = &mut *store;
    for k in 0..pos.len() {
        if inv_mass[k] == 0.0 {
            continue;
        }
        let (u, curl) = log_wind(&gas, pos[k].y - bed.y_m);
        let slip = DVec2::new(u, 0.0) - vel[k];
        let mut f = drag_beta(d, gas.rho_kg_m3, gas.mu_pa_s, 1.0, slip.length()) * slip;
        if gas.magnus {
            f += magnus_force(d, gas.rho_kg_m3, curl, omega[k], slip);
        }
        force[k] += f;
        if gas.fluid_torque {
            torque[k] += fluid_torque(d, gas.mu_pa_s, curl, omega[k]);
        }
    }
}

/// Per-grain drag linearisation of one gas step.
#[derive(Resource, Clone, Debug, Default)]
pub struct DragLinearisation {
    /// Gas cell of each grain (store order at the start of the gas step).
    pub cell: Vec<u32>,
    /// Drag coefficient beta [kg/s].
    pub beta: Vec<f64>,
    /// Magnus force, explicit [N].
    pub magnus: Vec<DVec2>,
}

/// System (`GasSet::Prepare`): void fraction Eq. (4) per cell, each
/// grain's drag coefficient from its slip against its cell's gas, and their
/// sums per cell for the implicit solve. The Magnus force is
/// [`magnus_prepare`]'s, scheduled only when it is on.
pub fn couple_prepare(
    store: Res<GrainStore>,
    gas: Res<GasParams>,
    mut field: ResMut<GasField>,
    mut lin: ResMut<DragLinearisation>,
    ranks: Option<Res<RankSums>>,
) {
    let f = &mut *field;
    let n = store.len();
    let dv = f.cell_volume(gas.depth_m);
    let d = gas.grain_diameter_m;
    lin.cell.resize(n, 0);
    lin.beta.resize(n, 0.0);
    lin.magnus.resize(n, DVec2::ZERO);
    void_fraction_over(&store, f, gas.depth_m, &mut lin.cell, ranks.as_deref());
    f.drag_coef.iter_mut().for_each(|x| *x = 0.0);
    f.drag_coef_up.iter_mut().for_each(|x| *x = DVec2::ZERO);
    f.magnus_reaction.iter_mut().for_each(|x| *x = DVec2::ZERO);
    lin.magnus.iter_mut().for_each(|x| *x = DVec2::ZERO);
    // Each grain's beta in parallel (its log10, exp and powf were most of this
    // system's time, serial); the sums per cell stay serial, in grain order,
    // so they are the same numbers for any thread count.
    let DragLinearisation { cell, beta, .. } = &mut *lin;
    let (u, v, alpha) = (&f.u, &f.v, &f.alpha);
    let GrainStore { vel, inv_mass, .. } = &*store;
    beta.par_chunks_mut(GRAIN_CHUNK).enumerate().for_each(|(ch, beta)| {
        let base = ch * GRAIN_CHUNK;
        for (l, b) in beta.iter_mut().enumerate() {
            let (k, c) = (base + l, cell[base + l] as usize);
            *b = if inv_mass[k] == 0.0 {
                0.0
            } else {
                let slip = DVec2::new(u[c], v[c]) - vel[k];
                drag_beta(d, gas.rho_kg_m3, gas.mu_pa_s, alpha[c], slip.length())
            };
        }
    });
    for k in 0..n {
        if inv_mass[k] == 0.0 || !store.is_own(k) {
            continue;
        }
        let c = cell[k] as usize;
        f.drag_coef[c] += beta[k] / dv;
        f.drag_coef_up[c] += beta[k] * vel[k] / dv;
    }
    if let Some(r) = ranks {
        (r.sum)(&mut f.drag_coef);
        r.sum_vec2(&mut f.drag_coef_up);
    }
}

/// System (`GasSet::Lift`, after [`couple_prepare`], before the solve; only with
/// `physics.magnus`): each grain's Magnus force Eq. (10) from its slip and
/// spin against its cell's gas, explicit and frozen for the gas step, and its
/// reaction on the gas per cell.
pub fn magnus_prepare(
    store: Res<GrainStore>,
    gas: Res<GasParams>,
    mut field: ResMut<GasField>,
    mut lin: ResMut<DragLinearisation>,
    ranks: Option<Res<RankSums>>,
) {
    let f = &mut *field;
    let dv = f.cell_volume(gas.depth_m);
    let d = gas.grain_diameter_m;
    let curl = curl_field(f);
    for k in 0..store.len() {
        if store.inv_mass[k] == 0.0 {
            continue;
        }
        let c = lin.cell[k] as usize;
        let slip = DVec2::new(f.u[c], f.v[c]) - store.vel[k];
        lin.magnus[k] = magnus_force(d, gas.rho_kg_m3, curl[c], store.omega[k], slip);
        if store.is_own(k) {
            f.magnus_reaction[c] -= lin.magnus[k] / dv;
        }
    }
    if let Some(r) = ranks {
        r.sum_vec2(&mut f.magnus_reaction);
    }
}

/// [`void_fraction`] of a bed split over ranks (`ranks`; `None`: every grain
/// is here): each rank's grains' volumes per cell (ghosts left out), summed
/// over the ranks.
pub fn void_fraction_over(
    store: &GrainStore,
    f: &mut GasField,
    depth_m: f64,
    cell: &mut [u32],
    ranks: Option<&RankSums>,
) {
    let Some(r) = ranks else {
        return void_fraction(store, f, depth_m, cell);
    };
    let dv = f.cell_volume(depth_m);
    let mut solid = vec![0.0; f.alpha.len()];
    for k in 0..store.len() {
        let c = f.cell_of(store.pos[k]);
        cell[k] = c as u32;
        if store.is_own(k) {
            let r = store.radius[k];
            solid[c] += 4.0 / 3.0 * PI * r * r * r / dv;
        }
    }
    (r.sum)(&mut solid);
    for (a, s) in f.alpha.iter_mut().zip(&solid) {
        *a = (1.0 - s).max(0.05);
    }
}

/// Gas volume fraction Eq. (4) of every cell, each grain's volume counted in
/// the cell of its centre; `cell` receives each grain's cell.
pub fn void_fraction(store: &GrainStore, f: &mut GasField, depth_m: f64, cell: &mut [u32]) {
    let dv = f.cell_volume(depth_m);
    f.alpha.iter_mut().for_each(|a| *a = 1.0);
    for k in 0..store.len() {
        let c = f.cell_of(store.pos[k]);
        cell[k] = c as u32;
        let r = store.radius[k];
        f.alpha[c] -= 4.0 / 3.0 * PI * r * r * r / dv;
    }
    // A cell more than 95% full of grain volume (possible with overlaps or
    // very small cells) is held at 5% gas, so that the gas equations keep a mass.
    f.alpha.iter_mut().for_each(|a| *a = a.max(0.05));
}

/// Curl `dv/dx - du/dy` at cell centres (central differences, periodic in x,
/// one-sided at the bottom and top rows).
pub fn curl_field(f: &GasField) -> Vec<f64> {
    let (nx, ny) = (f.nx, f.ny);
    let mut out = vec![0.0; nx * ny];
    for j in 0..ny {
        for i in 0..nx {
            let c = j * nx + i;
            let dvdx = if nx > 1 {
                let (e, w) = (j * nx + (i + 1) % nx, j * nx + (i + nx - 1) % nx);
                (f.v[e] - f.v[w]) / (2.0 * f.dx_m)
            } else {
                0.0
            };
            let dudy = if ny == 1 {
                0.0
            } else if j == 0 {
                (f.u[c + nx] - f.u[c]) / f.dy_m
            } else if j == ny - 1 {
                (f.u[c] - f.u[c - nx]) / f.dy_m
            } else {
                (f.u[c + nx] - f.u[c - nx]) / (2.0 * f.dy_m)
            };
            out[c] = dvdx - dudy;
        }
    }
    out
}

/// System (`GasSet::Finish`, after the solve): each grain's fluid force from the new gas
/// velocity of its cell, frozen for this gas step, and the momentum the gas
/// lost, for the ledger.
pub fn couple_finish(
    mut store: ResMut<GrainStore>,
    gas: Res<GasParams>,
    steps: Res<TimeSteps>,
    field: Res<GasField>,
    lin: Res<DragLinearisation>,
    mut ledger: ResMut<CouplingLedger>,
) {
    let n = store.len();
    let GrainStore { vel, fluid_force, fluid_torque: ftq, .. } = &mut *store;
    fluid_force.resize(n, DVec2::ZERO);
    ftq.resize(n, 0.0);
    ftq.iter_mut().for_each(|t| *t = 0.0);
    for k in 0..n {
        let c = lin.cell[k] as usize;
        let uf = DVec2::new(field.u[c], field.v[c]);
        fluid_force[k] = lin.beta[k] * (uf - vel[k]) + lin.magnus[k];
    }
    // What the gas lost in the step: the implicit drag sum at the new velocity
    // plus the explicit Magnus reaction.
    let dv = field.cell_volume(gas.depth_m);
    let mut loss = DVec2::ZERO;
    for c in 0..field.u.len() {
        let uf = DVec2::new(field.u[c], field.v[c]);
        loss += (field.drag_coef[c] * uf - field.drag_coef_up[c] - field.magnus_reaction[c]) * dv * steps.gas_step_s();
    }
    *ledger = CouplingLedger { gas_loss_n_s: loss, grain_gain_n_s: DVec2::ZERO };
}

/// System (`GasSet::Torque`, after [`couple_finish`]; only with `physics.fluid_torque`):
/// each grain's fluid torque Eq. (15) from the new gas's curl in its cell,
/// frozen for the gas step.
pub fn fluid_torque_finish(
    mut store: ResMut<GrainStore>,
    gas: Res<GasParams>,
    field: Res<GasField>,
    lin: Res<DragLinearisation>,
) {
    let d = gas.grain_diameter_m;
    let curl = curl_field(&field);
    let GrainStore { omega, inv_mass, fluid_torque: ftq, .. } = &mut *store;
    for k in 0..ftq.len() {
        if inv_mass[k] != 0.0 {
            ftq[k] = fluid_torque(d, gas.mu_pa_s, curl[lin.cell[k] as usize], omega[k]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn magnus_force_in_a_uniform_stream_has_the_sign_and_size_of_eq10() {
        // Stream (U, 0) past a grain at rest spinning counter-clockwise (omega > 0),
        // no fluid rotation: F = (pi/8) d^3 rho (-omega z) x (U x) = -(pi/8) d^3 rho omega U y:
        // downwards (the side whose surface moves with the stream, the bottom, is the fast side).
        let (d, rho, w, u) = (3.3e-4, 1.2, 500.0, 5.0);
        let f = magnus_force(d, rho, 0.0, w, DVec2::new(u, 0.0));
        let expect = -PI / 8.0 * d.powi(3) * rho * w * u;
        assert_eq!(f.x, 0.0);
        assert!((f.y / expect - 1.0).abs() < 1e-14 && f.y < 0.0, "{f:?} vs {expect}");
        // Reversed spin, reversed force; half the fluid rotation cancels the spin.
        assert!(magnus_force(d, rho, 0.0, -w, DVec2::new(u, 0.0)).y > 0.0);
        assert!(magnus_force(d, rho, 2.0 * w, w, DVec2::new(u, 0.0)).length() == 0.0);
    }

    #[test]
    fn drag_is_finite_at_zero_slip_and_stokes_like_at_low_reynolds() {
        let (d, rho, mu) = (3.3e-4, 1.2, 1.785e-5);
        let b0 = drag_beta(d, rho, mu, 1.0, 0.0);
        // Re -> 0: C_d0 |w| -> 4.8^2 mu / (rho d), beta -> (4.8^2 / 8) pi mu d (chi = 3.7, alpha = 1).
        assert!((b0 / (4.8f64.powi(2) / 8.0 * PI * mu * d) - 1.0).abs() < 1e-12);
        assert!(drag_beta(d, rho, mu, 1.0, 1.0) > b0);
        // A packed bed (alpha = 0.4) drags far more than free air.
        assert!(drag_beta(d, rho, mu, 0.4, 1.0) > 3.0 * drag_beta(d, rho, mu, 1.0, 1.0));
    }

    /// Eqs. (7)-(9) evaluated independently, in 50-digit decimal arithmetic
    /// from the paper's force `F = 0.5 C_d0 rho (pi d^2 / 4) alpha^2 |w| w alpha^-chi`
    /// (not from this code), by `tests/python/di_felice_reference.py`, whose
    /// output this is: (Re, alpha, slip [m/s], beta = F / w [kg/s]) for
    /// d = 3.3e-4 m, rho = 1.2 kg/m^3, mu = 1.785e-5 Pa s. Re 10^1.5 is where chi is smallest.
    const DI_FELICE: [(f64, f64, f64, f64); 30] = [
        (0.1, 0.4, 0.011268939393939394, 6.684830549980499e-07),
        (0.1, 0.55, 0.008195592286501378, 2.8551103981273386e-07),
        (0.1, 0.7, 0.00643939393939394, 1.4990930713232065e-07),
        (0.1, 0.85, 0.005303030303030303, 8.924221197601465e-08),
        (0.1, 1.0, 0.004507575757575758, 5.781188779108697e-08),
        (1.0, 0.4, 0.11268939393939394, 6.672288171788738e-07),
        (1.0, 0.55, 0.08195592286501377, 3.020248746920005e-07),
        (1.0, 0.7, 0.0643939393939394, 1.657139044008954e-07),
        (1.0, 0.85, 0.05303030303030303, 1.0220833129465622e-07),
        (1.0, 1.0, 0.04507575757575758, 6.82042920235116e-08),
        (10.0, 0.4, 1.1268939393939394, 7.488725821159471e-07),
        (10.0, 0.55, 0.8195592286501377, 3.8047335860894916e-07),
        (10.0, 0.7, 0.643939393939394, 2.2783340998962462e-07),
        (10.0, 0.85, 0.5303030303030304, 1.507715561138972e-07),
        (10.0, 1.0, 0.4507575757575758, 1.0671794243344974e-07),
        (31.62277660168379, 0.4, 3.563551529924594, 1.053434553372868e-06),
        (31.62277660168379, 0.55, 2.591673839945159, 5.483868450229297e-07),
        (31.62277660168379, 0.7, 2.036315159956911, 3.344872435620397e-07),
        (31.62277660168379, 0.85, 1.6769654258468678, 2.2465792531610043e-07),
        (31.62277660168379, 1.0, 1.4254206119698376, 1.6100172962323961e-07),
        (100.0, 0.4, 11.268939393939394, 1.9999930694989486e-06),
        (100.0, 0.55, 8.195592286501377, 1.01611956228499e-06),
        (100.0, 0.7, 6.43939393939394, 6.084683187252965e-07),
        (100.0, 0.85, 5.303030303030304, 4.0266137992842e-07),
        (100.0, 1.0, 4.507575757575758, 2.850086254393559e-07),
        (1000.0, 0.4, 112.68939393939394, 1.3831032785898974e-05),
        (1000.0, 0.55, 81.95592286501378, 6.260694736903449e-06),
        (1000.0, 0.7, 64.3939393939394, 3.435095106561718e-06),
        (1000.0, 0.85, 53.03030303030303, 2.1186836430499036e-06),
        (1000.0, 1.0, 45.07575757575758, 1.4138115363553357e-06),
    ];

    #[test]
    fn drag_matches_di_felice_1994_across_reynolds_numbers_and_void_fractions() {
        let (d, rho, mu) = (3.3e-4, 1.2, 1.785e-5);
        for &(re, alpha, slip, beta) in &DI_FELICE {
            // The table's slip gives its Re as the model defines it (Eq. 9), to round-off.
            assert!((alpha * rho * d * slip / mu / re - 1.0).abs() < 1e-12, "Re {re}, alpha {alpha}");
            // 1e-6: both sides are exact to ~1e-15, so only a different formula
            // (the voidage exponent, chi, C_d0) can move beta this far.
            let got = drag_beta(d, rho, mu, alpha, slip);
            assert!((got / beta - 1.0).abs() < 1e-6, "Re {re}, alpha {alpha}: beta {got:e} vs Di Felice {beta:e}");
        }
    }
}
