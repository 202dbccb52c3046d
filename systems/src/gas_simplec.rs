//! The paper's gas model (Sec. 2.1 and 3): 2D finite volumes on a
//! non-staggered (collocated) grid, periodic in x, no-slip wall with wall
//! functions at the bottom, constant shear stress and no penetration at the
//! top. Implicit Euler in time; each gas step does SIMPLEC outer iterations:
//!
//! 1. momentum for u and v: upwind implicit plus QUICK as a deferred
//!    correction (Hayase et al.), central diffusion with `alpha (mu + mu_t)`,
//!    the grains' drag implicit, the Magnus reaction explicit;
//! 2. Rhie-Chow face velocities, so that pressure and velocity stay coupled on
//!    the collocated grid (no checkerboard);
//! 3. the SIMPLEC pressure correction (`d = A / (a_P - sum a_nb)`), solved by
//!    conjugate gradients, and the corrections of p, cell and face velocities;
//! 4. standard k-epsilon (c1 = 1.44, c2 = 1.92, c_mu = 0.09, sigma_k = 1.0,
//!    sigma_eps = 1.3), production with the turbulent viscosity
//!    (physics-notes item 3), Launder-Spalding rough-wall functions in the
//!    first row of cells.
//!
//! Equations per unit depth; every term carries the gas fraction alpha of
//! Eqs. (1)-(2), (11)-(12).

use bevy_ecs::prelude::*;
use saltecs_components::*;

pub const C_MU: f64 = 0.09;
pub const C1: f64 = 1.44;
pub const C2: f64 = 1.92;
pub const SIGMA_K: f64 = 1.0;
pub const SIGMA_EPS: f64 = 1.3;

/// The log-law slope constant this k-epsilon model implies,
/// `kappa^2 = (c2 - c1) sigma_eps sqrt(c_mu)`: 0.433 for the standard constants.
pub fn implied_kappa() -> f64 {
    ((C2 - C1) * SIGMA_EPS * C_MU.sqrt()).sqrt()
}

/// Five-point coefficients of one scalar equation, `a_p x_P = sum a_nb x_nb + b`.
struct Coefs {
    ap: Vec<f64>,
    ae: Vec<f64>,
    aw: Vec<f64>,
    an: Vec<f64>,
    as_: Vec<f64>,
    b: Vec<f64>,
}

impl Coefs {
    fn new(n: usize) -> Coefs {
        Coefs {
            ap: vec![0.0; n],
            ae: vec![0.0; n],
            aw: vec![0.0; n],
            an: vec![0.0; n],
            as_: vec![0.0; n],
            b: vec![0.0; n],
        }
    }
}

/// A periodic row of one or two cells: the periodic neighbours fold into the
/// diagonal (longer rows go through [`CyclicFactor`]).
fn solve_cyclic_small(a: &[f64], b: &[f64], c: &[f64], r: &mut [f64]) {
    if b.len() == 1 {
        r[0] /= b[0] + a[0] + c[0];
    } else {
        let (a00, a01, a10, a11) = (b[0], a[0] + c[0], a[1] + c[1], b[1]);
        let det = a00 * a11 - a01 * a10;
        let (r0, r1) = (r[0], r[1]);
        r[0] = (r0 * a11 - a01 * r1) / det;
        r[1] = (a00 * r1 - a10 * r0) / det;
    }
}

/// A tridiagonal system `a_j x_{j-1} + b_j x_j + c_j x_{j+1} = r_j` factorised
/// once (Thomas algorithm) and solved for many right-hand sides: the line
/// sweeps keep their coefficients for all sweeps of one equation.
struct TriFactor {
    a: Vec<f64>,
    cp: Vec<f64>,
    inv_m: Vec<f64>,
}

impl TriFactor {
    fn new(a: &[f64], b: &[f64], c: &[f64]) -> TriFactor {
        let n = b.len();
        let (mut cp, mut inv_m) = (vec![0.0; n], vec![0.0; n]);
        inv_m[0] = 1.0 / b[0];
        cp[0] = c[0] * inv_m[0];
        for j in 1..n {
            inv_m[j] = 1.0 / (b[j] - a[j] * cp[j - 1]);
            cp[j] = c[j] * inv_m[j];
        }
        TriFactor { a: a.to_vec(), cp, inv_m }
    }

    fn solve(&self, r: &mut [f64]) {
        let n = r.len();
        r[0] *= self.inv_m[0];
        for j in 1..n {
            r[j] = (r[j] - self.a[j] * r[j - 1]) * self.inv_m[j];
        }
        for j in (0..n - 1).rev() {
            r[j] -= self.cp[j] * r[j + 1];
        }
    }
}

/// A cyclic tridiagonal system (periodic rows: `x_{-1} = x_{n-1}`, `x_n = x_0`)
/// factorised once: Sherman-Morrison on [`TriFactor`].
enum CyclicFactor {
    /// One or two cells: solved directly.
    Small {
        a: Vec<f64>,
        b: Vec<f64>,
        c: Vec<f64>,
    },
    Big {
        tri: TriFactor,
        z: Vec<f64>,
        a0_over_gamma: f64,
        denom: f64,
    },
}

impl CyclicFactor {
    fn new(a: &[f64], b: &[f64], c: &[f64]) -> CyclicFactor {
        let n = b.len();
        if n < 3 {
            return CyclicFactor::Small { a: a.to_vec(), b: b.to_vec(), c: c.to_vec() };
        }
        let gamma = -b[0];
        let mut bb = b.to_vec();
        bb[0] -= gamma;
        bb[n - 1] -= a[0] * c[n - 1] / gamma;
        let mut aa = a.to_vec();
        aa[0] = 0.0;
        let mut cc = c.to_vec();
        cc[n - 1] = 0.0;
        let tri = TriFactor::new(&aa, &bb, &cc);
        let mut z = vec![0.0; n];
        z[0] = gamma;
        z[n - 1] = c[n - 1];
        tri.solve(&mut z);
        let a0_over_gamma = a[0] / gamma;
        let denom = 1.0 + z[0] + a0_over_gamma * z[n - 1];
        CyclicFactor::Big { tri, z, a0_over_gamma, denom }
    }

    fn solve(&self, r: &mut [f64]) {
        match self {
            CyclicFactor::Small { a, b, c } => solve_cyclic_small(a, b, c, r),
            CyclicFactor::Big { tri, z, a0_over_gamma, denom } => {
                let n = r.len();
                tri.solve(r);
                let fact = (r[0] + a0_over_gamma * r[n - 1]) / denom;
                for (ri, zi) in r.iter_mut().zip(z) {
                    *ri -= fact * zi;
                }
            }
        }
    }
}

/// Additive block correction (Hutchinson & Raithby 1986): one correction per
/// row, from the equations summed along the row (the x couplings cancel), so
/// that the row-averaged part of the solution, slow for line sweeps when the x
/// coupling dominates, converges at once.
fn block_correction(c: &Coefs, x: &[f64], nx: usize, ny: usize) -> Vec<f64> {
    let (mut a, mut b, mut cc, mut r) = (vec![0.0; ny], vec![0.0; ny], vec![0.0; ny], vec![0.0; ny]);
    for j in 0..ny {
        for i in 0..nx {
            let p = j * nx + i;
            let (e, w) = (j * nx + if i + 1 == nx { 0 } else { i + 1 }, j * nx + if i == 0 { nx - 1 } else { i - 1 });
            let mut res = c.b[p] + c.ae[p] * x[e] + c.aw[p] * x[w] - c.ap[p] * x[p];
            if j > 0 {
                res += c.as_[p] * x[p - nx];
                a[j] -= c.as_[p];
            }
            if j + 1 < ny {
                res += c.an[p] * x[p + nx];
                cc[j] -= c.an[p];
            }
            b[j] += c.ap[p] - c.ae[p] - c.aw[p];
            r[j] += res;
        }
    }
    crate::gas_column::solve_tridiagonal(&a, &b, &cc, &mut r);
    r
}

/// Each row's cyclic tridiagonal matrix (the x couplings), factorised.
fn row_factors(c: &Coefs, nx: usize, ny: usize) -> Vec<CyclicFactor> {
    let (mut ax, mut bx, mut cx) = (vec![0.0; nx], vec![0.0; nx], vec![0.0; nx]);
    (0..ny)
        .map(|j| {
            for i in 0..nx {
                let p = j * nx + i;
                (ax[i], bx[i], cx[i]) = (-c.aw[p], c.ap[p], -c.ae[p]);
            }
            CyclicFactor::new(&ax, &bx, &cx)
        })
        .collect()
}

/// Alternating line Gauss-Seidel: each sweep solves every column (y lines,
/// tridiagonal) and then every row (x lines, cyclic tridiagonal), so that
/// both directions, and the horizontally uniform part of the solution, converge
/// in a few sweeps.
fn line_gauss_seidel(c: &Coefs, x: &mut [f64], nx: usize, ny: usize, sweeps: usize) {
    let (mut a, mut b, mut cc, mut r) = (vec![0.0; ny], vec![0.0; ny], vec![0.0; ny], vec![0.0; ny]);
    let mut rx = vec![0.0; nx];
    // The lines' matrices do not change between sweeps: factorise each once.
    let rows = row_factors(c, nx, ny);
    let cols: Vec<TriFactor> = (0..nx)
        .map(|i| {
            for j in 0..ny {
                let p = j * nx + i;
                (a[j], b[j], cc[j]) = (-c.as_[p], c.ap[p], -c.an[p]);
            }
            a[0] = 0.0;
            cc[ny - 1] = 0.0;
            TriFactor::new(&a, &b, &cc)
        })
        .collect();
    for s in 0..sweeps {
        let corr = block_correction(c, x, nx, ny);
        for (k, v) in x.iter_mut().enumerate() {
            *v += corr[k / nx];
        }
        for j in 0..ny {
            for i in 0..nx {
                let p = j * nx + i;
                rx[i] = c.b[p]
                    + if j > 0 { c.as_[p] * x[p - nx] } else { 0.0 }
                    + if j + 1 < ny { c.an[p] * x[p + nx] } else { 0.0 };
            }
            rows[j].solve(&mut rx);
            x[j * nx..(j + 1) * nx].copy_from_slice(&rx);
        }
        for step in 0..nx {
            let i = if s % 2 == 0 { step } else { nx - 1 - step };
            let (e, w) = (if i + 1 == nx { 0 } else { i + 1 }, if i == 0 { nx - 1 } else { i - 1 });
            for j in 0..ny {
                let p = j * nx + i;
                r[j] = c.b[p] + c.ae[p] * x[j * nx + e] + c.aw[p] * x[j * nx + w];
            }
            cols[i].solve(&mut r);
            for j in 0..ny {
                x[j * nx + i] = r[j];
            }
        }
    }
}

/// `out = A v` for the five-point operator `a_P v_P - sum a_nb v_nb`, periodic
/// in x; the first and last cell of each row handled apart so that the inner
/// loop has no wrap-around arithmetic.
fn apply_operator(c: &Coefs, v: &[f64], out: &mut [f64], nx: usize, ny: usize) {
    for j in 0..ny {
        let row = j * nx;
        let cell = |p: usize, e: usize, w: usize| {
            let mut s = c.ap[p] * v[p] - c.ae[p] * v[e] - c.aw[p] * v[w];
            if j + 1 < ny {
                s -= c.an[p] * v[p + nx];
            }
            if j > 0 {
                s -= c.as_[p] * v[p - nx];
            }
            s
        };
        if nx == 1 {
            out[row] = cell(row, row, row);
            continue;
        }
        out[row] = cell(row, row + 1, row + nx - 1);
        for p in row + 1..row + nx - 1 {
            out[p] = cell(p, p + 1, p - 1);
        }
        out[row + nx - 1] = cell(row + nx - 1, row, row + nx - 2);
    }
}

/// Preconditioned conjugate gradients for the pressure correction (symmetric,
/// singular up to a constant: the right-hand side is projected to zero mean
/// and so is the result). The preconditioner solves each row of cells exactly
/// (cyclic tridiagonal): the grid's cells are wider in y than in x (3.5 mm by
/// 2 mm in the paper), so the x couplings are the strong ones, and a row solve
/// takes them out; it costs about one operator apply and needs about half the
/// iterations of a diagonal preconditioner to the same residual.
fn pressure_cg(c: &Coefs, x: &mut [f64], nx: usize, ny: usize, tol: f64, abs_tol: f64, max_iter: usize) -> usize {
    let n = nx * ny;
    let mean = c.b.iter().sum::<f64>() / n as f64;
    let mut r: Vec<f64> = c.b.iter().map(|b| b - mean).collect();
    x.iter_mut().for_each(|v| *v = 0.0);
    let norm0 = r.iter().map(|v| v * v).sum::<f64>().sqrt();
    if norm0 <= abs_tol {
        return 0; // continuity already holds to round-off
    }
    let rows = row_factors(c, nx, ny);
    let precondition = |r: &[f64], z: &mut [f64]| {
        z.copy_from_slice(r);
        for (j, f) in rows.iter().enumerate() {
            f.solve(&mut z[j * nx..(j + 1) * nx]);
        }
    };
    let mut z = vec![0.0; n];
    precondition(&r, &mut z);
    let mut p = z.clone();
    let mut q = vec![0.0; n];
    let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
    let mut it = 0;
    while it < max_iter {
        apply_operator(c, &p, &mut q, nx, ny);
        let pq: f64 = p.iter().zip(&q).map(|(a, b)| a * b).sum();
        if pq <= 0.0 {
            break;
        }
        let a = rz / pq;
        let mut rr = 0.0;
        for k in 0..n {
            x[k] += a * p[k];
            r[k] -= a * q[k];
            rr += r[k] * r[k];
        }
        it += 1;
        if rr.sqrt() < (tol * norm0).max(abs_tol) {
            break;
        }
        precondition(&r, &mut z);
        let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        let beta = rz_new / rz;
        rz = rz_new;
        for k in 0..n {
            p[k] = z[k] + beta * p[k];
        }
    }
    let m = x.iter().sum::<f64>() / n as f64;
    x.iter_mut().for_each(|v| *v -= m);
    it
}

/// QUICK face value minus the upwind one, for the deferred correction; `None`
/// where the far upstream node is missing (next to the bottom or the top).
#[inline]
fn quick_minus_upwind(flux: f64, up2: Option<f64>, up: f64, down: f64, up_other: f64, down2: Option<f64>) -> f64 {
    // flux > 0: upstream `up` (far `up2`), downstream `down`.
    // flux < 0: upstream `down` (far `down2`), downstream `up`.
    if flux >= 0.0 {
        match up2 {
            Some(uu) => 0.75 * up + 0.375 * down - 0.125 * uu - up,
            None => 0.0,
        }
    } else {
        match down2 {
            Some(dd) => 0.75 * down + 0.375 * up_other - 0.125 * dd - down,
            None => 0.0,
        }
    }
}

/// Wall-function coefficient of the first row: `tau_w = c_w u_P` with
/// `c_w = rho kappa c_mu^(1/4) sqrt(k) / ln(y_P / y0)` (rough log law). The
/// wall functions use the kappa the model's constants imply (0.433), so that
/// the first row and the log layer above it follow one log law.
fn wall_coef(g: &GasParams, k: f64, y_p: f64) -> f64 {
    g.rho_kg_m3 * implied_kappa() * C_MU.powf(0.25) * k.max(0.0).sqrt() / (y_p / g.y0_m).ln().max(1.0)
}

/// One gas step of the SIMPLEC k-epsilon model.
pub fn simplec_step(g: &GasParams, f: &mut GasField) {
    let (nx, ny) = (f.nx, f.ny);
    let n = nx * ny;
    let (dx, dy, dt, rho) = (f.dx_m, f.dy_m, g.dt_s, g.rho_kg_m3);
    let vol = dx * dy;
    let idx = |i: usize, j: usize| j * nx + i;
    // Periodic neighbours from tables: an integer `%` per lookup was a
    // measurable share of the step.
    let east: Vec<usize> = (0..nx).map(|i| (i + 1) % nx).collect();
    let west: Vec<usize> = (0..nx).map(|i| (i + nx - 1) % nx).collect();
    let ea = |i: usize| east[i];
    let we = |i: usize| west[i];
    let (u_old, v_old, k_old, e_old) = (f.u.clone(), f.v.clone(), f.k.clone(), f.eps.clone());
    let y_p = 0.5 * dy;
    let sv = g.solver;
    for _outer in 0..sv.outer_iterations {
        let mu_eff: Vec<f64> = f.mu_t.iter().map(|m| g.mu_pa_s + m).collect();
        // Face mass fluxes (per unit depth) and diffusion conductances.
        let mut fe = vec![0.0; n];
        let mut fnn = vec![0.0; ny * nx + nx];
        let mut de = vec![0.0; n];
        let mut dn = vec![0.0; n]; // north face of each cell (0 at the top)
        for j in 0..ny {
            for i in 0..nx {
                let p = idx(i, j);
                let e = idx(ea(i), j);
                let ae = 0.5 * (f.alpha[p] + f.alpha[e]);
                fe[p] = rho * ae * f.u_east[p] * dy;
                de[p] = ae * 0.5 * (mu_eff[p] + mu_eff[e]) * dy / dx;
                if j + 1 < ny {
                    let nn = idx(i, j + 1);
                    let an = 0.5 * (f.alpha[p] + f.alpha[nn]);
                    fnn[(j + 1) * nx + i] = rho * an * f.v_north[(j + 1) * nx + i] * dx;
                    dn[p] = an * 0.5 * (mu_eff[p] + mu_eff[nn]) * dx / dy;
                }
            }
        }
        // Momentum coefficients, shared by u and v apart from the boundaries.
        let mut cu = Coefs::new(n);
        for j in 0..ny {
            for i in 0..nx {
                let p = idx(i, j);
                let w = idx(we(i), j);
                let (f_e, f_w) = (fe[p], fe[w]);
                let (f_n, f_s) = (fnn[(j + 1) * nx + i], fnn[j * nx + i]);
                cu.ae[p] = de[p] + (-f_e).max(0.0);
                cu.aw[p] = de[w] + f_w.max(0.0);
                cu.an[p] = if j + 1 < ny { dn[p] + (-f_n).max(0.0) } else { 0.0 };
                cu.as_[p] = if j > 0 { dn[idx(i, j - 1)] + f_s.max(0.0) } else { 0.0 };
                let sum = cu.ae[p] + cu.aw[p] + cu.an[p] + cu.as_[p];
                cu.ap[p] = sum + f.alpha[p] * rho * vol / dt + f.drag_coef[p] * vol;
            }
        }
        let mut cv = Coefs {
            ap: cu.ap.clone(),
            ae: cu.ae.clone(),
            aw: cu.aw.clone(),
            an: cu.an.clone(),
            as_: cu.as_.clone(),
            b: vec![0.0; n],
        };
        let pval = |p: &[f64], i: usize, j: isize| -> f64 {
            let jj = j.clamp(0, ny as isize - 1) as usize; // zero gradient at bottom and top
            p[idx(i, jj)]
        };
        for j in 0..ny {
            for i in 0..nx {
                let p = idx(i, j);
                let (e, w) = (idx(ea(i), j), idx(we(i), j));
                let (ee, ww) = (idx(ea(ea(i)), j), idx(we(we(i)), j));
                let transient = f.alpha[p] * rho * vol / dt;
                let (f_e, f_w) = (fe[p], fe[w]);
                let (f_n, f_s) = (fnn[(j + 1) * nx + i], fnn[j * nx + i]);
                // Deferred QUICK correction for a field phi.
                let dc = |phi: &[f64]| -> f64 {
                    let (pp, pe, pw, pee, pww) = (phi[p], phi[e], phi[w], phi[ee], phi[ww]);
                    let east = quick_minus_upwind(f_e, Some(pw), pp, pe, pp, Some(pee));
                    let west = quick_minus_upwind(f_w, Some(pww), pw, pp, pw, Some(pe));
                    let n_up2 = if j >= 1 { Some(phi[idx(i, j - 1)]) } else { None };
                    let north = if j + 1 < ny {
                        let nn2 = if j + 2 < ny { Some(phi[idx(i, j + 2)]) } else { None };
                        quick_minus_upwind(f_n, n_up2, pp, phi[idx(i, j + 1)], pp, nn2)
                    } else {
                        0.0
                    };
                    let south = if j >= 1 {
                        let s2 = if j >= 2 { Some(phi[idx(i, j - 2)]) } else { None };
                        let up2 = if j + 1 < ny { Some(phi[idx(i, j + 1)]) } else { None };
                        quick_minus_upwind(f_s, s2, phi[idx(i, j - 1)], pp, phi[idx(i, j - 1)], up2)
                    } else {
                        0.0
                    };
                    -(f_e * east - f_w * west + f_n * north - f_s * south)
                };
                let dpdx = (pval(&f.p, ea(i), j as isize) - pval(&f.p, we(i), j as isize)) / 2.0;
                let dpdy = (pval(&f.p, i, j as isize + 1) - pval(&f.p, i, j as isize - 1)) / 2.0;
                cu.b[p] = transient * u_old[p] + dc(&f.u) - f.alpha[p] * dpdx * dy
                    + (f.drag_coef_up[p].x + f.magnus_reaction[p].x) * vol;
                cv.b[p] = transient * v_old[p] + dc(&f.v) - f.alpha[p] * dpdy * dx
                    + (f.drag_coef_up[p].y + f.magnus_reaction[p].y) * vol;
                if j == 0 {
                    cu.ap[p] += f.alpha[p] * wall_coef(g, f.k[p], y_p) * dx;
                    cv.ap[p] += f.alpha[p] * mu_eff[p] * dx / y_p; // v = 0 at the wall
                }
                if j + 1 == ny {
                    cu.b[p] += g.tau_top_pa * dx;
                    cv.ap[p] += f.alpha[p] * mu_eff[p] * dx / y_p; // v = 0 at the top (no penetration)
                }
            }
        }
        line_gauss_seidel(&cu, &mut f.u, nx, ny, sv.momentum_sweeps as usize);
        line_gauss_seidel(&cv, &mut f.v, nx, ny, sv.momentum_sweeps as usize);

        // Rhie-Chow face velocities with the pressure-gradient coefficients.
        let eu: Vec<f64> = (0..n).map(|p| f.alpha[p] * dy / cu.ap[p]).collect();
        let ev: Vec<f64> = (0..n).map(|p| f.alpha[p] * dx / cv.ap[p]).collect();
        let du: Vec<f64> =
            (0..n).map(|p| f.alpha[p] * dy / (cu.ap[p] - cu.ae[p] - cu.aw[p] - cu.an[p] - cu.as_[p])).collect();
        let dv: Vec<f64> =
            (0..n).map(|p| f.alpha[p] * dx / (cv.ap[p] - cv.ae[p] - cv.aw[p] - cv.an[p] - cv.as_[p])).collect();
        for j in 0..ny {
            for i in 0..nx {
                let p = idx(i, j);
                let e = idx(ea(i), j);
                let gp = (pval(&f.p, ea(i), j as isize) - pval(&f.p, we(i), j as isize)) / 2.0;
                let ge = (pval(&f.p, ea(ea(i)), j as isize) - f.p[p]) / 2.0;
                f.u_east[p] = 0.5 * (f.u[p] + f.u[e]) + 0.5 * (eu[p] + eu[e]) * (0.5 * (gp + ge) - (f.p[e] - f.p[p]));
                if j + 1 < ny {
                    let nn = idx(i, j + 1);
                    let gp = (pval(&f.p, i, j as isize + 1) - pval(&f.p, i, j as isize - 1)) / 2.0;
                    let gn = (pval(&f.p, i, j as isize + 2) - f.p[p]) / 2.0;
                    f.v_north[(j + 1) * nx + i] =
                        0.5 * (f.v[p] + f.v[nn]) + 0.5 * (ev[p] + ev[nn]) * (0.5 * (gp + gn) - (f.p[nn] - f.p[p]));
                }
            }
        }
        // Pressure correction: continuity of alpha rho u with d(alpha)/dt.
        let mut cp = Coefs::new(n);
        for j in 0..ny {
            for i in 0..nx {
                let p = idx(i, j);
                let (e, w) = (idx(ea(i), j), idx(we(i), j));
                let a_e = rho * 0.5 * (f.alpha[p] + f.alpha[e]) * 0.5 * (du[p] + du[e]) * dy;
                let a_w = rho * 0.5 * (f.alpha[p] + f.alpha[w]) * 0.5 * (du[p] + du[w]) * dy;
                let a_n = if j + 1 < ny {
                    let nn = idx(i, j + 1);
                    rho * 0.5 * (f.alpha[p] + f.alpha[nn]) * 0.5 * (dv[p] + dv[nn]) * dx
                } else {
                    0.0
                };
                let a_s = if j > 0 {
                    let s = idx(i, j - 1);
                    rho * 0.5 * (f.alpha[p] + f.alpha[s]) * 0.5 * (dv[p] + dv[s]) * dx
                } else {
                    0.0
                };
                let flux =
                    |pp: usize, q: usize, vel: f64, area: f64| rho * 0.5 * (f.alpha[pp] + f.alpha[q]) * vel * area;
                let out = flux(p, e, f.u_east[p], dy) - flux(w, p, f.u_east[w], dy)
                    + if j + 1 < ny { flux(p, idx(i, j + 1), f.v_north[(j + 1) * nx + i], dx) } else { 0.0 }
                    - if j > 0 { flux(idx(i, j - 1), p, f.v_north[j * nx + i], dx) } else { 0.0 };
                cp.ae[p] = a_e;
                cp.aw[p] = a_w;
                cp.an[p] = a_n;
                cp.as_[p] = a_s;
                cp.ap[p] = a_e + a_w + a_n + a_s;
                cp.b[p] = -out - (f.alpha[p] - f.alpha_prev[p]) * rho * vol / dt;
            }
        }
        let mut pc = vec![0.0; n];
        // Mass imbalance below 1e-12 kg/(m s) per cell is round-off of fluxes of order rho u dy.
        let abs_tol = 1e-12 * (n as f64).sqrt();
        // Inexact by design (gas.solver.pressure_tolerance, 1e-3 by default, or
        // its iteration cap): what is left is corrected in the next outer
        // iteration (the step's mass balance is measured by the tests).
        pressure_cg(&cp, &mut pc, nx, ny, sv.pressure_tolerance, abs_tol, sv.pressure_max_iterations as usize);
        for j in 0..ny {
            for i in 0..nx {
                let p = idx(i, j);
                let e = idx(ea(i), j);
                f.u[p] -= du[p] * (pval(&pc, ea(i), j as isize) - pval(&pc, we(i), j as isize)) / 2.0;
                f.v[p] -= dv[p] * (pval(&pc, i, j as isize + 1) - pval(&pc, i, j as isize - 1)) / 2.0;
                f.u_east[p] -= 0.5 * (du[p] + du[e]) * (pc[e] - pc[p]);
                if j + 1 < ny {
                    let nn = idx(i, j + 1);
                    f.v_north[(j + 1) * nx + i] -= 0.5 * (dv[p] + dv[nn]) * (pc[nn] - pc[p]);
                }
            }
        }
        for k in 0..n {
            f.p[k] += pc[k];
        }

        // k and epsilon: upwind convection, production with mu_t.
        let grad = |phi: &[f64], i: usize, j: usize| -> (f64, f64) {
            let ddx = (phi[idx(ea(i), j)] - phi[idx(we(i), j)]) / (2.0 * dx);
            let ddy = if ny == 1 {
                0.0
            } else if j == 0 {
                (phi[idx(i, 1)] - phi[idx(i, 0)]) / dy
            } else if j + 1 == ny {
                (phi[idx(i, j)] - phi[idx(i, j - 1)]) / dy
            } else {
                (phi[idx(i, j + 1)] - phi[idx(i, j - 1)]) / (2.0 * dy)
            };
            (ddx, ddy)
        };
        let mut prod = vec![0.0; n];
        for j in 0..ny {
            for i in 0..nx {
                let p = idx(i, j);
                if j == 0 {
                    // Wall function: G = tau_w du/dy with du/dy = u_tau / (kappa y_P).
                    let tau_w = wall_coef(g, f.k[p], y_p) * f.u[p].abs();
                    prod[p] = tau_w * C_MU.powf(0.25) * f.k[p].max(0.0).sqrt() / (implied_kappa() * y_p);
                } else {
                    let (ux, uy) = grad(&f.u, i, j);
                    let (vx, vy) = grad(&f.v, i, j);
                    prod[p] = f.mu_t[p] * (2.0 * ux * ux + 2.0 * vy * vy + (uy + vx).powi(2));
                }
            }
        }
        for (which, sigma) in [(0, SIGMA_K), (1, SIGMA_EPS)] {
            let mut c = Coefs::new(n);
            for j in 0..ny {
                for i in 0..nx {
                    let p = idx(i, j);
                    let (e, w) = (idx(ea(i), j), idx(we(i), j));
                    let gam = |q: usize| f.alpha[q] * (g.mu_pa_s + f.mu_t[q] / sigma);
                    let (f_e, f_w) = (fe[p], fe[w]);
                    let (f_n, f_s) = (fnn[(j + 1) * nx + i], fnn[j * nx + i]);
                    c.ae[p] = 0.5 * (gam(p) + gam(e)) * dy / dx + (-f_e).max(0.0);
                    c.aw[p] = 0.5 * (gam(p) + gam(w)) * dy / dx + f_w.max(0.0);
                    c.an[p] =
                        if j + 1 < ny { 0.5 * (gam(p) + gam(idx(i, j + 1))) * dx / dy + (-f_n).max(0.0) } else { 0.0 };
                    c.as_[p] = if j > 0 { 0.5 * (gam(p) + gam(idx(i, j - 1))) * dx / dy + f_s.max(0.0) } else { 0.0 };
                    let transient = f.alpha[p] * rho * vol / dt;
                    let sum = c.ae[p] + c.aw[p] + c.an[p] + c.as_[p];
                    let (kp, ep) = (f.k[p].max(1e-12), f.eps[p].max(1e-12));
                    if which == 0 {
                        c.ap[p] = sum + transient + f.alpha[p] * rho * ep / kp * vol;
                        c.b[p] = transient * k_old[p] + f.alpha[p] * prod[p] * vol;
                    } else if j == 0 {
                        // Wall function: epsilon fixed in the first row.
                        let fixed = C_MU.powf(0.75) * kp.powf(1.5) / (implied_kappa() * y_p);
                        c.ap[p] = 1e30;
                        c.b[p] = 1e30 * fixed;
                    } else {
                        c.ap[p] = sum + transient + f.alpha[p] * C2 * rho * ep / kp * vol;
                        c.b[p] = transient * e_old[p] + f.alpha[p] * C1 * ep / kp * prod[p] * vol;
                        if j + 1 == ny {
                            // Top: the log layer's own gradient, d(eps)/dy = -eps / y, leaves
                            // through the top face (zero gradient would pile epsilon up there).
                            let y_top = ny as f64 * dy;
                            c.ap[p] += f.alpha[p] * (f.mu_t[p] / SIGMA_EPS) * dx / y_top;
                        }
                    }
                }
            }
            let target = if which == 0 { &mut f.k } else { &mut f.eps };
            line_gauss_seidel(&c, target, nx, ny, sv.turbulence_sweeps as usize);
            target.iter_mut().for_each(|x| *x = x.max(1e-10));
        }
        for p in 0..n {
            f.mu_t[p] = rho * C_MU * f.k[p] * f.k[p] / f.eps[p];
        }
    }
    f.alpha_prev.copy_from_slice(&f.alpha);
}

/// System (Gas): one SIMPLEC k-epsilon step.
pub fn simplec_solve(gas: Res<GasParams>, mut field: ResMut<GasField>, mut times: ResMut<PhaseTimes>) {
    let t0 = std::time::Instant::now();
    simplec_step(&gas, &mut field);
    times.add(Phase::Gas, t0);
}

/// Initial turbulence: `k = 1.5 (I u)^2` from the turbulence intensity I, and
/// `epsilon = c_mu^(3/4) k^(3/2) / (kappa y)` (mixing length kappa y).
pub fn initial_turbulence(f: &mut GasField, intensity: f64, rho: f64) {
    for j in 0..f.ny {
        let y = (j as f64 + 0.5) * f.dy_m;
        for i in 0..f.nx {
            let p = j * f.nx + i;
            let k = (1.5 * (intensity * f.u[p]).powi(2)).max(1e-8);
            f.k[p] = k;
            f.eps[p] = C_MU.powf(0.75) * k.powf(1.5) / (KAPPA * y);
            f.mu_t[p] = rho * C_MU * k * k / f.eps[p];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cyclic_factor_solves_periodic_rows_of_any_length() {
        // Diagonally dominant periodic rows; the residual of the solution must vanish.
        for n in [1usize, 2, 3, 7, 20] {
            let a: Vec<f64> = (0..n).map(|i| -1.0 - 0.1 * i as f64).collect();
            let c: Vec<f64> = (0..n).map(|i| -0.5 - 0.05 * i as f64).collect();
            let b: Vec<f64> = (0..n).map(|i| 4.0 + 0.3 * i as f64).collect();
            let rhs: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin() + 1.0).collect();
            let f = CyclicFactor::new(&a, &b, &c);
            for _ in 0..2 {
                // Solved twice with one factorisation, as the sweeps do.
                let mut x = rhs.clone();
                f.solve(&mut x);
                for i in 0..n {
                    let (w, e) = ((i + n - 1) % n, (i + 1) % n);
                    let lhs = if n == 1 {
                        (a[0] + b[0] + c[0]) * x[0]
                    } else if n == 2 {
                        b[i] * x[i] + (a[i] + c[i]) * x[1 - i]
                    } else {
                        a[i] * x[w] + b[i] * x[i] + c[i] * x[e]
                    };
                    assert!((lhs - rhs[i]).abs() < 1e-12, "n = {n}, row {i}: {lhs} vs {}", rhs[i]);
                }
            }
        }
    }

    /// A pressure-correction-like system (periodic x, closed top and bottom,
    /// x couplings 3x the y ones, coefficients varying as over a bed): the
    /// preconditioned CG must reach the requested residual, and leave the
    /// null space (a constant) out of the answer.
    #[test]
    fn pressure_cg_reaches_its_tolerance_on_a_variable_periodic_poisson_problem() {
        let (nx, ny) = (30, 40);
        let n = nx * ny;
        let mut c = Coefs::new(n);
        let coef = |i: usize, j: usize| 1.0 + 0.8 * ((i as f64 * 0.4).sin() * (j as f64 * 0.3).cos()).abs();
        for j in 0..ny {
            for i in 0..nx {
                let p = j * nx + i;
                c.ae[p] = 3.0 * 0.5 * (coef(i, j) + coef((i + 1) % nx, j));
                c.aw[p] = 3.0 * 0.5 * (coef(i, j) + coef((i + nx - 1) % nx, j));
                c.an[p] = if j + 1 < ny { 0.5 * (coef(i, j) + coef(i, j + 1)) } else { 0.0 };
                c.as_[p] = if j > 0 { 0.5 * (coef(i, j) + coef(i, j - 1)) } else { 0.0 };
                c.ap[p] = c.ae[p] + c.aw[p] + c.an[p] + c.as_[p];
                c.b[p] = ((i * 7 + j * 13) % 11) as f64 - 5.0;
            }
        }
        let mean = c.b.iter().sum::<f64>() / n as f64;
        let norm0 = c.b.iter().map(|b| (b - mean).powi(2)).sum::<f64>().sqrt();
        let mut x = vec![0.0; n];
        let its = pressure_cg(&c, &mut x, nx, ny, 1e-8, 0.0, 1000);
        // The residual written out cell by cell, not through `apply_operator`.
        let mut res = 0.0;
        for j in 0..ny {
            for i in 0..nx {
                let p = j * nx + i;
                let mut ax =
                    c.ap[p] * x[p] - c.ae[p] * x[j * nx + (i + 1) % nx] - c.aw[p] * x[j * nx + (i + nx - 1) % nx];
                if j + 1 < ny {
                    ax -= c.an[p] * x[p + nx];
                }
                if j > 0 {
                    ax -= c.as_[p] * x[p - nx];
                }
                res += (c.b[p] - mean - ax).powi(2);
            }
        }
        let res = res.sqrt();
        assert!(res < 1e-8 * norm0 * 1.0001, "residual {res:e} of {norm0:e} after {its} iterations");
        assert!(its < 200, "{its} iterations");
        assert!(x.iter().sum::<f64>().abs() < 1e-9 * n as f64, "the result keeps a constant");
    }
}
