//! The `Column` gas model: one column of cells, horizontally averaged,
//! as in most saltation codes (Anderson & Haff; Kok & Renno's COMSALT):
//!
//! `alpha rho du/dt = d(alpha tau)/dy - (f_drag,x - Magnus reaction)`,
//! `tau = (mu + rho l^2 |du/dy|) du/dy` with the mixing length `l` of
//! [`mixing_length`] (from the bed surface by default, `kappa y` from the wall
//! as the paper writes it),
//! the shear stress `tau_top` at the top, and at the wall the rough log law
//! `tau_w = rho (kappa u_1 / ln(y_1/y0))^2` in the first cell (a wall
//! function: the viscous sublayer, 4 um thick at u* = 3.5 m/s, is far
//! thinner than a cell). Implicit Euler with the turbulent viscosity and the
//! wall coefficient from the old velocity, and the grains' drag implicit, so
//! the step is stable at any dt_f; one tridiagonal solve per gas step.
//!
//! The column carries horizontal momentum only: the vertical drag on grains
//! has no reaction in this model.

use bevy_ecs::prelude::*;
use saltecs_components::scenario::TurbulenceOrigin;
use saltecs_components::*;

/// Thomas algorithm for `a_j x_{j-1} + b_j x_j + c_j x_{j+1} = r_j` (a_0 = c_{n-1} = 0).
pub fn solve_tridiagonal(a: &[f64], b: &[f64], c: &[f64], r: &mut [f64]) {
    let n = b.len();
    let mut cp = vec![0.0; n];
    let mut m = b[0];
    cp[0] = c[0] / m;
    r[0] /= m;
    for j in 1..n {
        m = b[j] - a[j] * cp[j - 1];
        cp[j] = c[j] / m;
        r[j] = (r[j] - a[j] * r[j - 1]) / m;
    }
    for j in (0..n - 1).rev() {
        r[j] -= cp[j] * r[j + 1];
    }
}

/// The mixing length at height `y` above the wall [m].
///
/// `Wall`: `kappa y`, through the bed as the paper writes it. `BedSurface`:
/// `kappa (y - y_s + y0)` above `y_s - y0` and zero below, with `y_s` the bed
/// surface measured at the start of the gas step: Prandtl's rough-wall mixing
/// length with its wall at the bed surface, as DEM-RANS saltation models have
/// it (turbulent mixing grows from the bed surface and vanishes inside the
/// packed bed, where the grains' drag stops the gas). The shear stress reaches
/// the top grains through the viscosity and the drag takes it out there, so
/// the closure has no momentum sink of its own (the bottom wall function
/// stays, under the bed, where the gas is at rest).
#[inline]
pub fn mixing_length(g: &GasParams, f: &GasField, y: f64) -> f64 {
    match g.turbulence_origin {
        TurbulenceOrigin::Wall => KAPPA * y,
        TurbulenceOrigin::BedSurface => KAPPA * (y - f.bed_surface_m + g.y0_m).max(0.0),
    }
}

/// Mixing-length turbulent viscosity `rho l^2 |du/dy|` at the faces between cells.
fn face_viscosity(g: &GasParams, f: &GasField, jf: usize) -> f64 {
    let y = jf as f64 * f.dy_m;
    let dudy = (f.u[jf] - f.u[jf - 1]) / f.dy_m;
    g.mu_pa_s + g.rho_kg_m3 * mixing_length(g, f, y).powi(2) * dudy.abs()
}

/// The momentum flux down through face `jf` (between cells `a = jf - 1` and
/// `b = jf`) as `tau = k_b u_b - k_a u_a`, returned as `(k_a, k_b) / dy`
/// [kg/(m^3 s)], the coefficients the implicit step puts in its rows.
///
/// `Wall`: diffusion with the face's mixing length, `k_a = k_b = alpha_f
/// (mu + rho (kappa y)^2 |du/dy|) / dy`. `BedSurface`, with `y_s` the bed
/// surface and `zeta = y - y_s + y0`:
/// - faces above the wall face (below): the log law's own difference between centres,
///   `tau = rho (kappa (u_b - u_a) / ln(zeta_b / zeta_a))^2` (plus viscosity),
///   which is `rho l^2 (du/dy)^2` where the cells are small against their
///   height above the bed, and exact for the log law on any cells;
/// - the lowest face at or above `y_s` ([`bed_face`]): the rough wall function
///   `tau = alpha_b rho (kappa u_b / ln(zeta_b / y0))^2`, the bed surface as
///   the wall: the gas of the lowest cell above the bed passes the stress
///   into the cell holding the surface, whose grains take it by their drag
///   (so it is no sink of momentum: the cell below gains what b loses). A
///   mixing length sampled at that face instead left a viscous jump a cell
///   tall: y0 = 0.08 d/30 at u* = 0.3 m/s on 1 mm cells, and the gas's slip
///   inside the bed cell set y0 where the surface lay in a cell;
/// - the faces above it: the log law's difference between centres (above);
/// - lower faces, inside the bed: viscosity only.
fn face_coefficients(g: &GasParams, f: &GasField, jf: usize) -> (f64, f64) {
    let dy = f.dy_m;
    let alpha_f = 0.5 * (f.alpha[jf - 1] + f.alpha[jf]);
    let diffusive = |visc: f64| {
        let d = alpha_f * visc / (dy * dy);
        (d, d)
    };
    match g.turbulence_origin {
        TurbulenceOrigin::Wall => diffusive(face_viscosity(g, f, jf)),
        TurbulenceOrigin::BedSurface => {
            let (ya, yb) = ((jf as f64 - 0.5) * dy, (jf as f64 + 0.5) * dy);
            let ys = f.bed_surface_m;
            let jw = bed_face(ys, dy, f.ny);
            if jf < jw {
                diffusive(g.mu_pa_s)
            } else if jf == jw {
                let ln = ((yb - ys + g.y0_m) / g.y0_m).ln().max(1.0);
                let c = f.alpha[jf] * g.rho_kg_m3 * (KAPPA / ln).powi(2) * f.u[jf].abs();
                (0.0, c / dy)
            } else {
                let ln = ((yb - ys + g.y0_m) / (ya - ys + g.y0_m)).ln();
                let du = (f.u[jf] - f.u[jf - 1]).abs();
                diffusive(g.mu_pa_s + g.rho_kg_m3 * KAPPA * KAPPA * du * dy / (ln * ln))
            }
        }
    }
}

/// The lowest face at or above the bed surface `y_s` of a column of `ny`
/// cells `dy` tall: the wall the bed-surface closure's wall function acts at.
/// The cell above it lies wholly above the surface (the bed's top grains,
/// whose centres lie below the surface, are in the cells below it); a face
/// under the lowest cell centre above the surface instead left that cell
/// holding top grains whenever the surface lay just below its centre, and
/// their drag made y0 23 d/30 there.
pub fn bed_face(y_s: f64, dy: f64, ny: usize) -> usize {
    ((y_s / dy).ceil().max(0.0) as usize).min(ny - 1)
}

/// Wall-function coefficient: `tau_w = c_w u_1` [Pa s/m].
pub fn wall_coefficient(g: &GasParams, f: &GasField) -> f64 {
    let y1 = 0.5 * f.dy_m;
    let ln = (y1 / g.y0_m).ln().max(1.0);
    g.rho_kg_m3 * (KAPPA / ln).powi(2) * f.u[0].abs()
}

/// The column's shear stress at its `ny + 1` faces [Pa]: the wall stress
/// `alpha_1 c_w u_1`, the flux of [`face_coefficients`] between cells, and
/// `tau_top` at the top (what its momentum equation passes through each face).
pub fn face_stress(g: &GasParams, f: &GasField) -> Vec<f64> {
    let ny = f.ny;
    let mut out = Vec::with_capacity(ny + 1);
    out.push(f.alpha[0] * wall_coefficient(g, f) * f.u[0]);
    for jf in 1..ny {
        let (ka, kb) = face_coefficients(g, f, jf);
        out.push((kb * f.u[jf] - ka * f.u[jf - 1]) * f.dy_m);
    }
    out.push(g.tau_top_pa);
    out
}

/// One implicit gas step of the column, `dt_s` [s] long.
pub fn column_step(g: &GasParams, f: &mut GasField, dt_s: f64) {
    let ny = f.ny;
    let (dy, dt, rho) = (f.dy_m, dt_s, g.rho_kg_m3);
    let mut a = vec![0.0; ny];
    let mut b = vec![0.0; ny];
    let mut c = vec![0.0; ny];
    let mut r = vec![0.0; ny];
    for j in 0..ny {
        let inertia = f.alpha[j] * rho / dt;
        b[j] = inertia + f.drag_coef[j];
        r[j] = inertia * f.u[j] + f.drag_coef_up[j].x + f.magnus_reaction[j].x;
    }
    for jf in 1..ny {
        // Down through the face: k_b u_b - k_a u_a, out of b's row and into a's.
        let (ka, kb) = face_coefficients(g, f, jf);
        b[jf - 1] += ka;
        c[jf - 1] = -kb;
        b[jf] += kb;
        a[jf] = -ka;
    }
    b[0] += f.alpha[0] * wall_coefficient(g, f) / dy;
    r[ny - 1] += g.tau_top_pa / dy;
    solve_tridiagonal(&a, &b, &c, &mut r);
    f.u.copy_from_slice(&r);
    for j in 0..ny {
        let y = (j as f64 + 0.5) * dy;
        let dudy = if j + 1 < ny { (f.u[j + 1] - f.u[j]) / dy } else { g.tau_top_pa / (g.mu_pa_s + f.mu_t[j]) };
        f.mu_t[j] = rho * mixing_length(g, f, y).powi(2) * dudy.abs();
    }
}

/// System (`GasSet::Solve`): the column's step.
pub fn column_solve(gas: Res<GasParams>, steps: Res<TimeSteps>, mut field: ResMut<GasField>) {
    column_step(&gas, &mut field, steps.gas_step_s());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thomas_solves_a_small_system() {
        // [2 1 0; 1 3 1; 0 1 2] x = [3, 5, 3] -> x = [1, 1, 1]
        let mut r = vec![3.0, 5.0, 3.0];
        solve_tridiagonal(&[0.0, 1.0, 1.0], &[2.0, 3.0, 2.0], &[1.0, 1.0, 0.0], &mut r);
        for x in r {
            assert!((x - 1.0).abs() < 1e-14);
        }
    }
}
