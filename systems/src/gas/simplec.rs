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
//!    first row of cells. Its production comes from step 1's velocities, so
//!    that it is solved beside step 3 (on a second thread) rather than after.
//!
//! Equations per unit depth; every term carries the gas fraction alpha of
//! Eqs. (1)-(2), (11)-(12).

use bevy_ecs::prelude::*;
use rayon::prelude::*;
use rustfft::num_complex::Complex;
use saltecs_components::scenario::TurbulenceOrigin;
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
#[derive(Default)]
struct Coefs {
    ap: Vec<f64>,
    ae: Vec<f64>,
    aw: Vec<f64>,
    an: Vec<f64>,
    as_: Vec<f64>,
    b: Vec<f64>,
}

/// One grid row of a [`Coefs`], for the loops that fill the rows in parallel.
struct CoefRow<'a> {
    ap: &'a mut [f64],
    ae: &'a mut [f64],
    aw: &'a mut [f64],
    an: &'a mut [f64],
    as_: &'a mut [f64],
    b: &'a mut [f64],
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

    /// The rows of the grid (`nx` cells each), to be filled in parallel.
    fn rows(&mut self, nx: usize) -> impl IndexedParallelIterator<Item = CoefRow<'_>> {
        let Coefs { ap, ae, aw, an, as_, b } = self;
        ap.par_chunks_mut(nx)
            .zip(ae.par_chunks_mut(nx))
            .zip(aw.par_chunks_mut(nx))
            .zip(an.par_chunks_mut(nx))
            .zip(as_.par_chunks_mut(nx))
            .zip(b.par_chunks_mut(nx))
            .map(|(((((ap, ae), aw), an), as_), b)| CoefRow { ap, ae, aw, an, as_, b })
    }
}

/// Rows per task of the loops over grid rows: a few tasks per thread, so that
/// the two halves of a two-thread pool balance without a task per row.
fn rows_per_task(ny: usize) -> usize {
    ny.div_ceil(4 * rayon::current_num_threads()).max(1)
}

/// Many tridiagonal systems solved side by side: `lanes` independent lines of
/// `len` unknowns, stored position-major (`k * lanes + l` is unknown `k` of
/// line `l`), each optionally periodic (`x_{-1} = x_{len-1}`, `x_len = x_0`).
///
/// Why side by side: the Thomas recurrence of one line is latency bound (each
/// unknown waits for the one before it); with the lines interleaved every
/// inner loop runs over the lanes with unit stride, so the CPU works on many
/// lines at once (SIMD) and the divisions of the factorisation pipeline.
/// [`LineSet`] gathers a set of the grid's rows or columns into this layout.
/// One factorisation serves every sweep of an equation; the arrays are kept
/// and refilled for the next equation.
struct Lines {
    lanes: usize,
    len: usize,
    periodic: bool,
    /// The matrix `a_k x_{k-1} + b_k x_k + c_k x_{k+1}` as gathered;
    /// [`Lines::factorise`] overwrites it (`a` stays the sub-diagonal).
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
    /// Thomas factors: `c_k / m_k` and `1 / m_k`.
    cp: Vec<f64>,
    inv_m: Vec<f64>,
    /// Periodic lines of three or more unknowns: Sherman-Morrison on the
    /// non-periodic factorisation (`gamma = -b_0`). `z = T^-1 u` with
    /// `u = (gamma, 0, ..., 0, c_{len-1})`, per lane; `fact` is each solve's
    /// multiple of `z`. Empty otherwise.
    z: Vec<f64>,
    a0_over_gamma: Vec<f64>,
    inv_denom: Vec<f64>,
    fact: Vec<f64>,
}

impl Lines {
    /// Room for `lanes` lines of `len` unknowns, to be filled and factorised.
    fn with_size(lanes: usize, len: usize, periodic: bool) -> Lines {
        let m = lanes * len;
        let sm = if periodic && len >= 3 { lanes } else { 0 };
        Lines {
            lanes,
            len,
            periodic,
            a: vec![0.0; m],
            b: vec![0.0; m],
            c: vec![0.0; m],
            cp: vec![0.0; m],
            inv_m: vec![0.0; m],
            z: vec![0.0; sm * len],
            a0_over_gamma: vec![0.0; sm],
            inv_denom: vec![0.0; sm],
            fact: vec![0.0; sm],
        }
    }

    /// Factorises the lines `a_k x_{k-1} + b_k x_k + c_k x_{k+1} = r_k` (arrays in
    /// the position-major layout). Non-periodic lines ignore `a_0` and `c_{len-1}`.
    #[cfg(test)]
    fn new(lanes: usize, len: usize, periodic: bool, a: Vec<f64>, b: Vec<f64>, c: Vec<f64>) -> Lines {
        let mut lines = Lines::with_size(lanes, len, periodic);
        (lines.a, lines.b, lines.c) = (a, b, c);
        lines.factorise();
        lines
    }

    fn sherman_morrison(&self) -> bool {
        self.periodic && self.len >= 3
    }

    /// Factorises the matrix in `a`, `b`, `c` in place.
    // Inlined into the wide loops that call it (`wide!`).
    #[inline(always)]
    fn factorise(&mut self) {
        let (lanes, len) = (self.lanes, self.len);
        let last = (len - 1) * lanes;
        let sm = self.sherman_morrison();
        // Slices: indexed through `self`, the loops reloaded every pointer.
        let (a, b, c) = (&mut self.a[..], &mut self.b[..], &mut self.c[..]);
        if self.periodic && len < 3 {
            // One or two unknowns: the periodic neighbours are the line itself
            // or its other unknown, so the line folds into a plain one.
            for l in 0..lanes {
                if len == 1 {
                    b[l] += a[l] + c[l];
                } else {
                    let (c0, a1) = (a[l] + c[l], a[lanes + l] + c[lanes + l]);
                    c[l] = c0;
                    a[lanes + l] = a1;
                }
            }
        } else if sm {
            self.z.fill(0.0);
            for l in 0..lanes {
                let gamma = -b[l];
                self.a0_over_gamma[l] = a[l] / gamma;
                b[l] -= gamma;
                b[last + l] -= a[l] * c[last + l] / gamma;
                self.z[l] = gamma;
                self.z[last + l] = c[last + l];
            }
        }
        a[..lanes].iter_mut().for_each(|v| *v = 0.0);
        c[last..].iter_mut().for_each(|v| *v = 0.0);
        let (cp, inv_m) = (&mut self.cp[..], &mut self.inv_m[..]);
        for l in 0..lanes {
            inv_m[l] = 1.0 / b[l];
            cp[l] = c[l] * inv_m[l];
        }
        for k in 1..len {
            let (row, prev) = (k * lanes..(k + 1) * lanes, (k - 1) * lanes);
            for (q, l) in row.zip(0..) {
                inv_m[q] = 1.0 / (b[q] - a[q] * cp[prev + l]);
                cp[q] = c[q] * inv_m[q];
            }
        }
        if sm {
            let mut z = std::mem::take(&mut self.z);
            self.solve_plain(&mut z);
            for l in 0..lanes {
                self.inv_denom[l] = 1.0 / (1.0 + z[l] + self.a0_over_gamma[l] * z[last + l]);
            }
            self.z = z;
        }
    }

    /// Forward elimination and back substitution of the non-periodic part.
    // Inlined into the wide loops that call it (`wide!`).
    #[inline(always)]
    fn solve_plain(&self, r: &mut [f64]) {
        let m = self.lanes;
        r[..m].iter_mut().zip(&self.inv_m[..m]).for_each(|(x, i)| *x *= i);
        for k in 1..self.len {
            let (done, rest) = r.split_at_mut(k * m);
            let prev = &done[(k - 1) * m..];
            let (a, inv) = (&self.a[k * m..(k + 1) * m], &self.inv_m[k * m..(k + 1) * m]);
            for (((x, p), a), i) in rest[..m].iter_mut().zip(prev).zip(a).zip(inv) {
                *x = (*x - a * p) * i;
            }
        }
        for k in (0..self.len - 1).rev() {
            let (head, tail) = r.split_at_mut((k + 1) * m);
            let cp = &self.cp[k * m..(k + 1) * m];
            for ((x, n), c) in head[k * m..].iter_mut().zip(&tail[..m]).zip(cp) {
                *x -= c * n;
            }
        }
    }

    /// Solves every line for the right-hand sides in `r`, in place.
    // Inlined into the wide loops that call it (`wide!`).
    #[inline(always)]
    fn solve(&mut self, r: &mut [f64]) {
        self.solve_plain(r);
        if self.sherman_morrison() {
            let m = self.lanes;
            let last = (self.len - 1) * m;
            for l in 0..m {
                self.fact[l] = (r[l] + self.a0_over_gamma[l] * r[last + l]) * self.inv_denom[l];
            }
            for (rk, zk) in r.chunks_exact_mut(m).zip(self.z.chunks_exact(m)) {
                for ((x, z), f) in rk.iter_mut().zip(zk).zip(&self.fact) {
                    *x -= f * z;
                }
            }
        }
    }
}

/// Grid lines solved side by side ([`Lines`]): unknown `k` of lane `l` is the
/// grid cell `cells[k * lanes + l]`. The set also keeps, per unknown, its
/// equation's right-hand side and its two couplings across the lines
/// ([`Across`]), gathered once per equation so that a sweep's inner loop has
/// no branches. The cells and neighbours are fixed; the coefficients are
/// gathered anew for each equation ([`LineSet::fill`]).
struct LineSet {
    lines: Lines,
    /// Lines along x (rows, periodic) rather than along y (columns, closed).
    rows: bool,
    cells: Vec<u32>,
    across: Across,
    /// Right-hand sides, then solutions, of one solve.
    t: Vec<f64>,
}

/// `b + c1 x[n1] + c2 x[n2]` per unknown of a [`LineSet`] (coefficient 0 and
/// the cell itself where there is no neighbour).
struct Across {
    b: Vec<f64>,
    c1: Vec<f64>,
    n1: Vec<u32>,
    c2: Vec<f64>,
    n2: Vec<u32>,
}

impl LineSet {
    /// The rows (`rows`, lines along x) or columns listed in `lanes_at`, with
    /// room for their couplings across.
    fn new(nx: usize, ny: usize, lanes_at: &[usize], rows: bool) -> LineSet {
        let (lanes, len) = (lanes_at.len(), if rows { nx } else { ny });
        let m = lanes * len;
        let mut cells = vec![0u32; m];
        let (mut n1, mut n2) = (vec![0u32; m], vec![0u32; m]);
        for k in 0..len {
            for (l, &line) in lanes_at.iter().enumerate() {
                let q = k * lanes + l;
                let (i, j) = if rows { (k, line) } else { (line, k) };
                let p = j * nx + i;
                cells[q] = p as u32;
                if rows {
                    // Across: south and north (none at the bottom and the top).
                    n1[q] = if j > 0 { p - nx } else { p } as u32;
                    n2[q] = if j + 1 < ny { p + nx } else { p } as u32;
                } else {
                    // Across: west and east (periodic).
                    n1[q] = if i == 0 { p + nx - 1 } else { p - 1 } as u32;
                    n2[q] = if i + 1 == nx { p + 1 - nx } else { p + 1 } as u32;
                }
            }
        }
        let across = Across { b: vec![0.0; m], c1: vec![0.0; m], n1, c2: vec![0.0; m], n2 };
        LineSet { lines: Lines::with_size(lanes, len, rows), rows, cells, across, t: vec![0.0; m] }
    }

    /// Gathers the lines' coefficients (and their couplings across) from `c`
    /// and factorises them.
    // Inlined into the wide loops that call it (`wide!`).
    #[inline(always)]
    fn fill(&mut self, c: &Coefs) {
        // Position-major, as the arrays are written: the reads stride instead.
        // Slices, not the `Vec`s: indexed through `self` the loops reloaded
        // every pointer per element.
        let (cells, lb) = (&self.cells[..], &mut self.lines.b[..]);
        let (la, lc) = (&mut self.lines.a[..], &mut self.lines.c[..]);
        let (minus, plus) = if self.rows { (&c.aw, &c.ae) } else { (&c.as_, &c.an) };
        for (q, &p) in cells.iter().enumerate() {
            let p = p as usize;
            (la[q], lb[q], lc[q]) = (-minus[p], c.ap[p], -plus[p]);
        }
        {
            let a = &mut self.across;
            let (b, c1, c2, n1, n2) = (&mut a.b[..], &mut a.c1[..], &mut a.c2[..], &a.n1[..], &a.n2[..]);
            for (q, &p) in cells.iter().enumerate() {
                b[q] = c.b[p as usize];
            }
            if self.rows {
                // The neighbour is the cell itself where there is none.
                for (q, &p) in cells.iter().enumerate() {
                    c1[q] = if n1[q] != p { c.as_[p as usize] } else { 0.0 };
                    c2[q] = if n2[q] != p { c.an[p as usize] } else { 0.0 };
                }
            } else {
                for (q, &p) in cells.iter().enumerate() {
                    (c1[q], c2[q]) = (c.aw[p as usize], c.ae[p as usize]);
                }
            }
        }
        self.lines.factorise();
    }

    /// These lines' equations with the couplings across them taken from `x`,
    /// solved; the solution stays in `self.t` for [`LineSet::scatter`].
    // Inlined into the wide loops that call it (`wide!`).
    #[inline(always)]
    fn relax(&mut self, x: &[f64]) {
        let a = &self.across;
        let t = &mut self.t[..];
        let (b, c1, c2, n1, n2) = (&a.b[..], &a.c1[..], &a.c2[..], &a.n1[..], &a.n2[..]);
        for q in 0..t.len() {
            t[q] = b[q] + c1[q] * x[n1[q] as usize] + c2[q] * x[n2[q] as usize];
        }
        self.lines.solve(t);
    }

    /// Writes the last solve's values into their cells of `x`.
    // Inlined into the wide loops that call it (`wide!`).
    #[inline(always)]
    fn scatter(&self, x: &mut [f64]) {
        for (v, &p) in self.t.iter().zip(&self.cells) {
            x[p as usize] = *v;
        }
    }
}

/// The row sums of an equation's coefficients for [`block_correction`]:
/// summed along a periodic row the x couplings cancel, leaving a tridiagonal
/// system in y for the row means (`a_j m_{j-1} + b_j m_j + c_j m_{j+1}`).
#[derive(Default)]
struct RowSums {
    a: Vec<f64>,
    b: Vec<f64>,
    c: Vec<f64>,
}

impl RowSums {
    // Inlined into the wide loops that call it (`wide!`).
    #[inline(always)]
    fn fill(&mut self, c: &Coefs, nx: usize, ny: usize) {
        let row = |v: &[f64], j: usize| sum(&v[j * nx..(j + 1) * nx]);
        self.a.resize(ny, 0.0);
        self.b.resize(ny, 0.0);
        self.c.resize(ny, 0.0);
        (self.a.par_iter_mut().zip(&mut self.b).zip(&mut self.c)).enumerate().for_each(|(j, ((a, b), cc))| {
            *a = -row(&c.as_, j);
            *b = row(&c.ap, j) - row(&c.ae, j) - row(&c.aw, j);
            *cc = -row(&c.an, j);
        });
    }
}

/// `sum f(a_k, b_k)` with eight partial sums, so that the adds do not form one
/// serial chain (a reduction over the grid was latency bound); fixed order,
/// so deterministic.
#[inline]
fn sum_pairs(a: &[f64], b: &[f64], f: impl Fn(f64, f64) -> f64) -> f64 {
    let (ac, bc) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f64 = ac.remainder().iter().zip(bc.remainder()).map(|(x, y)| f(*x, *y)).sum();
    let mut acc = [0.0; 8];
    for (aa, bb) in ac.zip(bc) {
        for k in 0..8 {
            acc[k] += f(aa[k], bb[k]);
        }
    }
    sum_of_partials(&acc, tail)
}

/// The eight partial sums of [`sum_pairs`] and [`step_and_norm`] and their
/// tail, added in one fixed order.
#[inline]
fn sum_of_partials(acc: &[f64; 8], tail: f64) -> f64 {
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7])) + tail
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    sum_pairs(a, b, |x, y| x * y)
}

fn sum(a: &[f64]) -> f64 {
    sum_pairs(a, a, |x, _| x)
}

/// Additive block correction (Hutchinson & Raithby 1986): one correction per
/// row, from the equations summed along the row (the x couplings cancel), so
/// that the row-averaged part of the solution, slow for line sweeps when the x
/// coupling dominates, converges at once. `q` is scratch of the grid's size;
/// the corrections are left in `r`.
// Inlined into its callers, which are compiled wide (`wide!`).
#[inline(always)]
fn block_correction(c: &Coefs, sums: &RowSums, x: &[f64], q: &mut [f64], r: &mut Vec<f64>, nx: usize, ny: usize) {
    apply_operator(c, x, q, nx, ny);
    r.clear();
    r.extend((0..ny).map(|j| sum_pairs(&c.b[j * nx..(j + 1) * nx], &q[j * nx..(j + 1) * nx], |b, q| b - q)));
    crate::gas::column::solve_tridiagonal(&sums.a, &sums.b, &sums.c, r);
}

/// Alternating line relaxation, red-black: each sweep corrects the row means
/// (block correction), solves the even rows (x lines, cyclic) with the y
/// neighbours of the last iterate, then the odd rows with the even ones just
/// found, then the even and the odd columns (y lines) the same way. The lines
/// of one colour do not couple, so they are solved side by side ([`Lines`],
/// vectorised; 1.5-2.5x cheaper per sweep than one line at a time). At the
/// paper's gas step (transient diagonal dominant) two sweeps converge as far
/// as the sequential line Gauss-Seidel they replace; at much longer gas steps
/// they converge more slowly per sweep (numbers in the test below). The line sets are kept from equation to equation.
///
/// Each colour's lines are held in a few sets, one per thread (at least 8
/// lines each), relaxed in parallel: the k-epsilon sweeps run beside the
/// pressure solve, and once that is done its thread takes half of them.
/// Every line is solved the same way whatever the split.
struct Relaxation {
    /// Even rows, odd rows, even columns, odd columns, each in sets.
    colours: Vec<Vec<LineSet>>,
    sums: RowSums,
    q: Vec<f64>,
    corr: Vec<f64>,
}

impl Relaxation {
    fn new(nx: usize, ny: usize) -> Relaxation {
        let pick = |n: usize, q: usize| (0..n).filter(|k| k % 2 == q).collect::<Vec<_>>();
        let parts = rayon::current_num_threads().clamp(1, 8);
        let colours = [(pick(ny, 0), true), (pick(ny, 1), true), (pick(nx, 0), false), (pick(nx, 1), false)]
            .iter()
            .filter(|(at, _)| !at.is_empty()) // e.g. the odd rows of a one-row grid
            .map(|(at, rows)| {
                at.chunks(at.len().div_ceil(parts).max(8)).map(|l| LineSet::new(nx, ny, l, *rows)).collect()
            })
            .collect();
        Relaxation { colours, sums: RowSums::default(), q: vec![0.0; nx * ny], corr: Vec::new() }
    }

    /// `sweeps` sweeps of the equation `c` from the iterate in `x`.
    fn sweeps(&mut self, c: &Coefs, x: &mut [f64], nx: usize, ny: usize, sweeps: usize) {
        relaxation_sweeps(self, c, x, nx, ny, sweeps);
    }
}

wide! {
    /// [`Relaxation::sweeps`], its line loops compiled as wide as the CPU allows
    /// (the line sets' methods inlined into them).
    fn relaxation_sweeps(r: &mut Relaxation, c: &Coefs, x: &mut [f64], nx: usize, ny: usize, sweeps: usize) {
        // The lines' matrices do not change between sweeps: factorise each once.
        r.colours.par_iter_mut().flat_map(|sets| sets.par_iter_mut()).for_each(|s| s.fill(c));
        r.sums.fill(c, nx, ny);
        for _ in 0..sweeps {
            block_correction(c, &r.sums, x, &mut r.q, &mut r.corr, nx, ny);
            for (row, d) in x.chunks_exact_mut(nx).zip(&r.corr) {
                row.iter_mut().for_each(|v| *v += d);
            }
            for sets in &mut r.colours {
                let from = &*x;
                sets.par_iter_mut().for_each(|s| s.relax(from));
                sets.iter().for_each(|s| s.scatter(x));
            }
        }
    }
}

#[cfg(test)]
fn line_sweeps(c: &Coefs, x: &mut [f64], nx: usize, ny: usize, sweeps: usize) {
    Relaxation::new(nx, ny).sweeps(c, x, nx, ny, sweeps);
}

/// `out = A v` for the five-point operator `a_P v_P - sum a_nb v_nb`, periodic
/// in x. Row by row in slices (the first and last cell of each row apart, for
/// the wrap), so that every inner loop vectorises. Used by the block
/// correction of the relaxations and by the pressure CG. Serial: split over
/// two threads, the same operator made the pressure solve slower (0.53 ->
/// 0.64 s per 300 gas steps; a few microseconds of work per call, and the
/// vectors then move between the cores' caches).
// Inlined into its callers, which are compiled wide (`wide!`).
#[inline(always)]
fn apply_operator(c: &Coefs, v: &[f64], out: &mut [f64], nx: usize, ny: usize) {
    out.chunks_mut(nx).enumerate().for_each(|(j, o)| {
        let row = j * nx..(j + 1) * nx;
        let vr = &v[row.clone()];
        let (ap, ae, aw) = (&c.ap[row.clone()], &c.ae[row.clone()], &c.aw[row.clone()]);
        if nx == 1 {
            o[0] = (ap[0] - ae[0] - aw[0]) * vr[0];
        } else {
            o[0] = ap[0] * vr[0] - ae[0] * vr[1] - aw[0] * vr[nx - 1];
            for i in 1..nx - 1 {
                o[i] = ap[i] * vr[i] - ae[i] * vr[i + 1] - aw[i] * vr[i - 1];
            }
            o[nx - 1] = ap[nx - 1] * vr[nx - 1] - ae[nx - 1] * vr[0] - aw[nx - 1] * vr[nx - 2];
        }
        if j + 1 < ny {
            for ((o, a), x) in o.iter_mut().zip(&c.an[row.clone()]).zip(&v[row.end..row.end + nx]) {
                *o -= a * x;
            }
        }
        if j > 0 {
            for ((o, a), x) in o.iter_mut().zip(&c.as_[row.clone()]).zip(&v[row.start - nx..row.start]) {
                *o -= a * x;
            }
        }
    });
}

/// The pressure CG's preconditioner: the exact inverse of the row-averaged
/// operator (each row's five coefficients replaced by their means along the
/// row). Along a periodic row of constant coefficients the Fourier modes
/// decouple, so the inverse is a transform of each row (FFT), one tridiagonal
/// system in y per mode, and the transform back. Above the bed the gas
/// fraction is one and the coefficients are uniform along each row (to 1.5%
/// in Case 1), so there it is the operator itself; CG mends the bed's rows.
///
/// The rows are real: two rows go through one complex transform (row `m` as
/// the real part, row `m + pairs` as the imaginary part), and only the modes
/// `0..=nx/2` are solved (the others are their conjugates).
///
/// Mode 0 of the pressure operator is singular (a constant on the whole
/// grid): its top row is pinned to zero, which on the zero-mean residuals of
/// the CG gives a solution up to a constant.
struct RowMeanFourier {
    nx: usize,
    ny: usize,
    /// Rows per half: row `m` pairs with row `m + pairs` (none past `ny`).
    pairs: usize,
    /// Modes solved: `0..modes`, `modes = nx / 2 + 1`.
    modes: usize,
    forward: std::sync::Arc<dyn rustfft::Fft<f64>>,
    inverse: std::sync::Arc<dyn rustfft::Fft<f64>>,
    scratch: Vec<Complex<f64>>,
    /// The paired rows' transforms, `m * nx + k`.
    packed: Vec<Complex<f64>>,
    /// Each row's modes `0..modes` as (re, im) reals, `j * 2 modes + 2 k (+1)`:
    /// the position-major layout of `lines`.
    half: Vec<f64>,
    /// The tridiagonal systems in y, one lane per real and imaginary part of
    /// each mode.
    lines: Lines,
    /// `2 cos(2 pi k / nx)` per mode.
    two_cos: Vec<f64>,
}

impl RowMeanFourier {
    fn new(nx: usize, ny: usize) -> RowMeanFourier {
        let mut planner = rustfft::FftPlanner::new();
        let (forward, inverse) = (planner.plan_fft_forward(nx), planner.plan_fft_inverse(nx));
        let scratch_len = forward.get_inplace_scratch_len().max(inverse.get_inplace_scratch_len());
        let (pairs, modes) = (ny.div_ceil(2), nx / 2 + 1);
        let zero = Complex::new(0.0, 0.0);
        RowMeanFourier {
            nx,
            ny,
            pairs,
            modes,
            forward,
            inverse,
            scratch: vec![zero; scratch_len],
            packed: vec![zero; pairs * nx],
            half: vec![0.0; 2 * modes * ny],
            lines: Lines::with_size(2 * modes, ny, false),
            two_cos: (0..modes).map(|k| 2.0 * (std::f64::consts::TAU * k as f64 / nx as f64).cos()).collect(),
        }
    }

    /// The row means of `c`, and the modes' systems factorised.
    // Inlined into the wide pressure solve (`wide!`).
    #[inline(always)]
    fn fill(&mut self, c: &Coefs) {
        let (nx, ny) = (self.nx, self.ny);
        let lanes = 2 * self.modes;
        // The transforms are unnormalised (there and back multiplies by nx):
        // the systems are scaled by nx instead.
        let s = nx as f64;
        let (la, lb, lc) = (&mut self.lines.a[..], &mut self.lines.b[..], &mut self.lines.c[..]);
        for j in 0..ny {
            let row = j * nx..(j + 1) * nx;
            let mean = |v: &[f64]| sum(&v[row.clone()]) / s;
            let (ap, ex, an, as_) = (mean(&c.ap), 0.5 * (mean(&c.ae) + mean(&c.aw)), mean(&c.an), mean(&c.as_));
            for l in 0..lanes {
                let q = j * lanes + l;
                (la[q], lb[q], lc[q]) = (-as_ * s, (ap - ex * self.two_cos[l / 2]) * s, -an * s);
            }
        }
        let top = (ny - 1) * lanes;
        for l in 0..2 {
            (la[top + l], lb[top + l], lc[top + l]) = (0.0, 1.0, 0.0);
        }
        self.lines.factorise();
    }

    /// `z = M^-1 r`, both in grid order.
    // Inlined into the wide pressure solve (`wide!`).
    #[inline(always)]
    fn apply(&mut self, r: &[f64], z: &mut [f64]) {
        let (nx, ny, pairs, modes) = (self.nx, self.ny, self.pairs, self.modes);
        let lanes = 2 * modes;
        // Row m + pairs, when there is one (an odd ny leaves the last pair's empty).
        let other = |m: usize| (m + pairs < ny).then_some((m + pairs) * nx);
        for m in 0..pairs {
            let (lo, hi) = (m * nx, other(m));
            for (i, p) in self.packed[m * nx..(m + 1) * nx].iter_mut().enumerate() {
                *p = Complex::new(r[lo + i], hi.map_or(0.0, |h| r[h + i]));
            }
        }
        self.forward.process_with_scratch(&mut self.packed, &mut self.scratch);
        // Unpack: X_k = (Z_k + conj Z_-k) / 2 is row m's, Y_k = (Z_k - conj Z_-k) / 2i row m + pairs'.
        for m in 0..pairs {
            let zr = &self.packed[m * nx..(m + 1) * nx];
            let has_hi = other(m).is_some();
            for k in 0..modes {
                let (zk, zc) = (zr[k], zr[if k == 0 { 0 } else { nx - k }].conj());
                let x = (zk + zc) * 0.5;
                let q = m * lanes + 2 * k;
                (self.half[q], self.half[q + 1]) = (x.re, x.im);
                if has_hi {
                    let d = (zk - zc) * 0.5;
                    let q = (m + pairs) * lanes + 2 * k;
                    (self.half[q], self.half[q + 1]) = (d.im, -d.re);
                }
            }
        }
        let top = (ny - 1) * lanes;
        (self.half[top], self.half[top + 1]) = (0.0, 0.0);
        self.lines.solve(&mut self.half);
        // Pack back: Z_k = X_k + i Y_k over all modes, X_-k = conj X_k.
        for m in 0..pairs {
            let has_hi = other(m).is_some();
            let (xs, ys) = (m * lanes, (m + pairs) * lanes);
            for (k, p) in self.packed[m * nx..(m + 1) * nx].iter_mut().enumerate() {
                let (kk, sign) = if k < modes { (k, 1.0) } else { (nx - k, -1.0) };
                let x = Complex::new(self.half[xs + 2 * kk], sign * self.half[xs + 2 * kk + 1]);
                let y = if has_hi {
                    Complex::new(self.half[ys + 2 * kk], sign * self.half[ys + 2 * kk + 1])
                } else {
                    Complex::new(0.0, 0.0)
                };
                *p = Complex::new(x.re - y.im, x.im + y.re);
            }
        }
        self.inverse.process_with_scratch(&mut self.packed, &mut self.scratch);
        for m in 0..pairs {
            let (lo, hi) = (m * nx, other(m));
            for (i, p) in self.packed[m * nx..(m + 1) * nx].iter().enumerate() {
                z[lo + i] = p.re;
                if let Some(h) = hi {
                    z[h + i] = p.im;
                }
            }
        }
    }
}

/// Preconditioned conjugate gradients for the pressure correction (symmetric,
/// singular up to a constant: the right-hand side is projected to zero mean
/// and so is the result), preconditioned by [`RowMeanFourier`]. In Case 1's
/// coupled state it takes 2.5 iterations per solve to the default 1e-3
/// (a preconditioner that solved each row exactly took 23.6 iterations,
/// each about 0.4x as costly). The arrays are kept from gas step to
/// gas step.
struct PressureSolver {
    pre: RowMeanFourier,
    x: Vec<f64>,
    r: Vec<f64>,
    z: Vec<f64>,
    p: Vec<f64>,
    q: Vec<f64>,
}

impl PressureSolver {
    fn new(nx: usize, ny: usize) -> PressureSolver {
        let n = nx * ny;
        PressureSolver {
            pre: RowMeanFourier::new(nx, ny),
            x: vec![0.0; n],
            r: vec![0.0; n],
            z: vec![0.0; n],
            p: vec![0.0; n],
            q: vec![0.0; n],
        }
    }
}

wide! {
    /// Solves `c` into `out` (grid order) by `solver`'s preconditioned CG to
    /// `tol` of the first residual (or `abs_tol`), at most `max_iter`
    /// iterations; returns the iterations taken. Compiled as wide as the CPU
    /// allows (the preconditioner's and the operator's loops inlined into it).
    #[allow(clippy::too_many_arguments)]
    fn pressure_solve(
        solver: &mut PressureSolver,
        c: &Coefs,
        out: &mut [f64],
        nx: usize,
        ny: usize,
        tol: f64,
        abs_tol: f64,
        max_iter: usize,
    ) -> usize {
        let n = nx * ny;
        let PressureSolver { pre, x, r, z, p, q } = solver;
        let (x, r, z, p, q) = (&mut x[..], &mut r[..], &mut z[..], &mut p[..], &mut q[..]);
        r.copy_from_slice(&c.b);
        let mean = sum(r) / n as f64;
        r.iter_mut().for_each(|r| *r -= mean);
        x.iter_mut().for_each(|v| *v = 0.0);
        let norm0 = dot(r, r).sqrt();
        if norm0 <= abs_tol {
            out.iter_mut().for_each(|v| *v = 0.0);
            return 0;
        }
        pre.fill(c);
        pre.apply(r, z);
        p.copy_from_slice(z);
        let mut rz = dot(r, z);
        let mut it = 0;
        while it < max_iter {
            apply_operator(c, p, q, nx, ny);
            let pq = dot(p, q);
            if pq <= 0.0 {
                break;
            }
            let rr = step_and_norm(rz / pq, x, r, p, q);
            it += 1;
            if rr.sqrt() < (tol * norm0).max(abs_tol) {
                break;
            }
            pre.apply(r, z);
            let rz_new = dot(r, z);
            let beta = rz_new / rz;
            rz = rz_new;
            for (p, z) in p.iter_mut().zip(&*z) {
                *p = z + beta * *p;
            }
        }
        let m = sum(x) / n as f64;
        for (o, v) in out.iter_mut().zip(&*x) {
            *o = v - m;
        }
        it
    }
}

/// `x += a p`, `r -= a q`, and returns `r . r`: one pass instead of two (the
/// CG is bound by moving its vectors through the cache).
#[inline(always)]
fn step_and_norm(a: f64, x: &mut [f64], r: &mut [f64], p: &[f64], q: &[f64]) -> f64 {
    let mut acc = [0.0; 8];
    let (mut xc, mut rc, mut pc, mut qc) =
        (x.chunks_exact_mut(8), r.chunks_exact_mut(8), p.chunks_exact(8), q.chunks_exact(8));
    for (((x, r), p), q) in (&mut xc).zip(&mut rc).zip(&mut pc).zip(&mut qc) {
        for k in 0..8 {
            x[k] += a * p[k];
            r[k] -= a * q[k];
            acc[k] += r[k] * r[k];
        }
    }
    let mut tail = 0.0;
    for (((x, r), p), q) in
        xc.into_remainder().iter_mut().zip(rc.into_remainder()).zip(pc.remainder()).zip(qc.remainder())
    {
        *x += a * p;
        *r -= a * q;
        tail += *r * *r;
    }
    sum_of_partials(&acc, tail)
}

#[cfg(test)]
fn pressure_cg(c: &Coefs, x: &mut [f64], nx: usize, ny: usize, tol: f64, abs_tol: f64, max_iter: usize) -> usize {
    pressure_solve(&mut PressureSolver::new(nx, ny), c, x, nx, ny, tol, abs_tol, max_iter)
}

/// QUICK face value minus the upwind one, for the deferred correction; `None`
/// where the far upstream node is missing (next to the bottom or the top).
#[inline(always)]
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

/// The row the wall functions act in and its centre's distance from their
/// wall [m]: row 0 at `dy / 2` from the wall (`Wall`, the paper's); or, with
/// `BedSurface`, the lowest row wholly above the bed surface `y_s` (above
/// the lowest face at or above it, `gas_column::bed_face`), at `y_c - y_s +
/// y0` from the surface, the rows below it holding the bed
/// (no turbulence there: `mu_t = 0`, no production, no k-epsilon diffusion
/// across the surface; u crosses it by the wall function, into the grains'
/// drag).
pub fn wall_row(g: &GasParams, y_s: f64, dy: f64, ny: usize) -> (usize, f64) {
    match g.turbulence_origin {
        TurbulenceOrigin::Wall => (0, 0.5 * dy),
        TurbulenceOrigin::BedSurface => {
            let j = crate::gas::column::bed_face(y_s, dy, ny);
            (j, (j as f64 + 0.5) * dy - y_s + g.y0_m)
        }
    }
}

/// What a SIMPLEC step needs besides the field, kept from gas step to gas step
/// for one grid: allocating and zeroing it every outer iteration, and
/// gathering the line sets' cells, cost about an eighth of the gas on one
/// thread (1.80 -> 1.57 s per 300 coupled gas steps without it).
pub struct SimplecWork {
    nx: usize,
    ny: usize,
    east: Vec<usize>,
    west: Vec<usize>,
    u_old: Vec<f64>,
    v_old: Vec<f64>,
    k_old: Vec<f64>,
    e_old: Vec<f64>,
    mu_eff: Vec<f64>,
    /// Face mass fluxes per unit depth (east faces; north faces with the
    /// bottom and top rows 0) and diffusion conductances (0 at the top).
    fe: Vec<f64>,
    fnn: Vec<f64>,
    de: Vec<f64>,
    dn: Vec<f64>,
    /// Central pressure differences of each cell, `(p_E - p_W) / 2` and
    /// `(p_N - p_S) / 2` (zero gradient at bottom and top) [Pa]: the momentum
    /// sources and the Rhie-Chow faces both use them.
    gpx: Vec<f64>,
    gpy: Vec<f64>,
    eu: Vec<f64>,
    ev: Vec<f64>,
    du: Vec<f64>,
    dv: Vec<f64>,
    pc: Vec<f64>,
    prod: Vec<f64>,
    gam: Vec<f64>,
    cu: Coefs,
    cv: Coefs,
    cp: Coefs,
    ct: Coefs,
    /// u's line sets also serve k and epsilon, which are solved after it.
    relax_u: Relaxation,
    relax_v: Relaxation,
    pressure: PressureSolver,
}

impl SimplecWork {
    pub fn new(nx: usize, ny: usize) -> SimplecWork {
        let n = nx * ny;
        let z = || vec![0.0; n];
        SimplecWork {
            nx,
            ny,
            // Periodic neighbours from tables: an integer `%` per lookup was a
            // measurable share of the step.
            east: (0..nx).map(|i| (i + 1) % nx).collect(),
            west: (0..nx).map(|i| (i + nx - 1) % nx).collect(),
            u_old: z(),
            v_old: z(),
            k_old: z(),
            e_old: z(),
            mu_eff: z(),
            fe: z(),
            fnn: vec![0.0; n + nx],
            de: z(),
            dn: z(),
            gpx: z(),
            gpy: z(),
            eu: z(),
            ev: z(),
            du: z(),
            dv: z(),
            pc: z(),
            prod: z(),
            gam: z(),
            cu: Coefs::new(n),
            cv: Coefs::new(n),
            cp: Coefs::new(n),
            ct: Coefs::new(n),
            relax_u: Relaxation::new(nx, ny),
            relax_v: Relaxation::new(nx, ny),
            pressure: PressureSolver::new(nx, ny),
        }
    }
}

/// The constants of one SIMPLEC step that all its parts share: the grid, the
/// gas, the wall row and the per-cell quotients, divided once (a division per
/// cell and term was a visible share of the assembly). The index helpers are
/// its methods.
#[derive(Clone, Copy)]
struct Grid<'a> {
    /// The gas: the wall functions, the solver's settings, `tau_top`.
    gas: &'a GasParams,
    nx: usize,
    ny: usize,
    /// Cell width and height [m].
    dx: f64,
    dy: f64,
    /// Density [kg/m^3] and dynamic viscosity [Pa s].
    rho: f64,
    mu: f64,
    /// Cell volume per unit depth, `dx dy` [m^2].
    vol: f64,
    /// `dy / dx` and `dx / dy`, the diffusion conductances' geometry.
    dy_dx: f64,
    dx_dy: f64,
    /// `rho vol / dt` [kg/(m s)], the implicit Euler transient.
    rho_vol_dt: f64,
    /// `1 / (2 dx)`, `1 / dy` and `1 / (2 dy)` [1/m], the production's velocity gradients.
    inv_2dx: f64,
    inv_dy: f64,
    inv_2dy: f64,
    /// The bottom and top rows' centres' distance from the bottom and the top, `dy / 2` [m].
    y_p: f64,
    /// The row of cells whose lower face is the wall the wall functions act
    /// at, and its centre's distance from that wall [m]: row 0 and dy/2 from
    /// the wall (`Wall`), or the lowest row wholly above the bed surface and
    /// its centre's height above it plus y0 (`BedSurface`; see [`wall_row`]).
    jw: usize,
    y_w: f64,
    /// Rows per task of the loops over grid rows ([`rows_per_task`]).
    rows: usize,
    /// Each column's periodic east and west neighbour ([`SimplecWork`]'s tables).
    east: &'a [usize],
    west: &'a [usize],
}

impl<'a> Grid<'a> {
    fn new(g: &'a GasParams, f: &GasField, dt_s: f64, east: &'a [usize], west: &'a [usize]) -> Grid<'a> {
        let (nx, ny) = (f.nx, f.ny);
        let (dx, dy, dt, rho) = (f.dx_m, f.dy_m, dt_s, g.rho_kg_m3);
        let vol = dx * dy;
        let (jw, y_w) = wall_row(g, f.bed_surface_m, dy, ny);
        Grid {
            gas: g,
            nx,
            ny,
            dx,
            dy,
            rho,
            mu: g.mu_pa_s,
            vol,
            dy_dx: dy / dx,
            dx_dy: dx / dy,
            rho_vol_dt: rho * vol / dt,
            inv_2dx: 1.0 / (2.0 * dx),
            inv_dy: 1.0 / dy,
            inv_2dy: 1.0 / (2.0 * dy),
            y_p: 0.5 * dy,
            jw,
            y_w,
            rows: rows_per_task(ny),
            east,
            west,
        }
    }

    /// Cell (i, j), row-major.
    #[inline]
    fn idx(&self, i: usize, j: usize) -> usize {
        j * self.nx + i
    }

    /// Column i's east neighbour (periodic).
    #[inline]
    fn ea(&self, i: usize) -> usize {
        self.east[i]
    }

    /// Column i's west neighbour (periodic).
    #[inline]
    fn we(&self, i: usize) -> usize {
        self.west[i]
    }

    /// `p` of cell (i, j) with j clamped into the grid: zero gradient at the
    /// bottom and the top.
    #[inline]
    fn pval(&self, p: &[f64], i: usize, j: isize) -> f64 {
        p[self.idx(i, j.clamp(0, self.ny as isize - 1) as usize)]
    }

    /// [`wall_coef`] at the wall row's distance from its wall [kg/(m^2 s)].
    #[inline]
    fn wall_coef(&self, k: f64) -> f64 {
        wall_coef(self.gas, k, self.y_w)
    }

    /// `(d phi/dx, d phi/dy)` of cell (i, j) [phi/m]: central, one-sided in y
    /// at the bottom and the top row.
    #[inline]
    fn grad(&self, phi: &[f64], i: usize, j: usize) -> (f64, f64) {
        let ny = self.ny;
        let ddx = (phi[self.idx(self.ea(i), j)] - phi[self.idx(self.we(i), j)]) * self.inv_2dx;
        let ddy = if ny == 1 {
            0.0
        } else if j == 0 {
            (phi[self.idx(i, 1)] - phi[self.idx(i, 0)]) * self.inv_dy
        } else if j + 1 == ny {
            (phi[self.idx(i, j)] - phi[self.idx(i, j - 1)]) * self.inv_dy
        } else {
            (phi[self.idx(i, j + 1)] - phi[self.idx(i, j - 1)]) * self.inv_2dy
        };
        (ddx, ddy)
    }
}

/// Row `j` of a grid-ordered field (`nx` values; the slice's length known
/// to the loops that index it).
#[inline(always)]
fn row_of(v: &[f64], j: usize, nx: usize) -> &[f64] {
    &v[j * nx..][..nx]
}

/// `each_column!(grid, |i, e, w| body)` runs `body` for every column `i` of
/// a row, with its periodic east and west neighbours `e` and `w`: the first
/// and the last column through the grid's tables, the ones between as
/// `i + 1` and `i - 1`, so that their loop loads no table and vectorises.
/// The same cells in the same order as a loop over the tables (which it is,
/// with `par::Lever::WideGas` off, for the tests). A macro, not
/// a function taking a closure: the closure was not inlined, and a call a
/// cell does not vectorise.
macro_rules! each_column {
    ($grid:expr, |$i:ident, $e:ident, $w:ident, $ee:ident, $ww:ident| $body:block) => {{
        // With the next neighbours `ee` and `ww` too: the first and the last
        // two columns through the tables.
        let nx = $grid.nx;
        let at = |i: usize| ($grid.ea(i), $grid.we(i), $grid.ea($grid.ea(i)), $grid.we($grid.we(i)));
        if nx < 5 || !$crate::par::Lever::WideGas.is_on() {
            for $i in 0..nx {
                let ($e, $w, $ee, $ww) = at($i);
                $body
            }
        } else {
            for $i in [0, 1] {
                let ($e, $w, $ee, $ww) = at($i);
                $body
            }
            for $i in 2..nx - 2 {
                let ($e, $w, $ee, $ww) = ($i + 1, $i - 1, $i + 2, $i - 2);
                $body
            }
            for $i in [nx - 2, nx - 1] {
                let ($e, $w, $ee, $ww) = at($i);
                $body
            }
        }
    }};
    ($grid:expr, |$i:ident, $e:ident, $w:ident| $body:block) => {{
        let nx = $grid.nx;
        if nx < 3 || !$crate::par::Lever::WideGas.is_on() {
            for $i in 0..nx {
                let ($e, $w) = ($grid.ea($i), $grid.we($i));
                $body
            }
        } else {
            {
                let $i = 0;
                let ($e, $w) = ($grid.ea($i), $grid.we($i));
                $body
            }
            for $i in 1..nx - 1 {
                let ($e, $w) = ($i + 1, $i - 1);
                $body
            }
            {
                let $i = nx - 1;
                let ($e, $w) = ($grid.ea($i), $grid.we($i));
                $body
            }
        }
    }};
}

/// One gas step of the SIMPLEC k-epsilon model: `solver.outer_iterations`
/// outer iterations of the parts below (the module comment's steps 1-4):
/// `face_fluxes`, `pressure_differences`, `momentum_coefficients` and the
/// u and v relaxations, `rhie_chow`, `pressure_coefficients`, `production`,
/// then `correct` beside `k_epsilon`, then `mu_t`. The
/// loops over cells run over grid rows in parallel; every cell's arithmetic
/// is the same whatever the number of threads, so the result is too.
pub fn simplec_step(g: &GasParams, f: &mut GasField, w: &mut SimplecWork, dt_s: f64) {
    assert!((w.nx, w.ny) == (f.nx, f.ny), "SimplecWork made for another grid");
    let SimplecWork {
        east,
        west,
        u_old,
        v_old,
        k_old,
        e_old,
        mu_eff,
        fe,
        fnn,
        de,
        dn,
        gpx,
        gpy,
        eu,
        ev,
        du,
        dv,
        pc,
        prod,
        gam,
        cu,
        cv,
        cp,
        ct,
        relax_u,
        relax_v,
        pressure,
        ..
    } = w;
    let grid = Grid::new(g, f, dt_s, east, west);
    let Grid { nx, ny, rho, jw, .. } = grid;
    let GasField {
        u,
        v,
        p: pr,
        k,
        eps,
        u_east,
        v_north,
        alpha_prev,
        mu_t,
        alpha,
        drag_coef,
        drag_coef_up,
        magnus_reaction,
        ..
    } = f;
    let alpha = &*alpha;
    u_old.copy_from_slice(u);
    v_old.copy_from_slice(v);
    k_old.copy_from_slice(k);
    e_old.copy_from_slice(eps);
    let sv = g.solver;
    // No turbulent mixing inside the bed (rows below the wall row).
    mu_t[..jw * nx].iter_mut().for_each(|m| *m = 0.0);
    for _outer in 0..sv.outer_iterations {
        face_fluxes(&grid, alpha, mu_t, u_east, v_north, mu_eff, fe, fnn, de, dn);
        pressure_differences(&grid, pr, gpx, gpy);
        momentum_coefficients(
            &grid,
            alpha,
            u,
            v,
            k,
            u_old,
            v_old,
            drag_coef,
            drag_coef_up,
            magnus_reaction,
            mu_eff,
            fe,
            fnn,
            de,
            dn,
            gpx,
            gpy,
            cu,
            cv,
        );
        // u and v are independent systems: on two threads they relax side by side.
        let sweeps = sv.momentum_sweeps as usize;
        rayon::join(|| relax_u.sweeps(cu, u, nx, ny, sweeps), || relax_v.sweeps(cv, v, nx, ny, sweeps));
        rhie_chow(&grid, alpha, u, v, pr, gpx, gpy, cu, cv, eu, ev, du, dv, u_east, v_north);
        pressure_coefficients(&grid, alpha, alpha_prev, du, dv, u_east, v_north, cp);
        // Production of turbulence from the momentum predictor's velocities:
        // k and epsilon are then solved beside the pressure correction, on the
        // other thread (the outer iterations converge to the same fixed
        // point; after the correction they would wait for it).
        production(&grid, u, v, k, mu_t, prod);
        // The pressure correction and k-epsilon, their row loops taking
        // whichever thread is free.
        rayon::join(
            || correct(&grid, cp, du, dv, pressure, pc, pr, u, v, u_east, v_north),
            || k_epsilon(&grid, alpha, mu_t, fe, fnn, prod, k_old, e_old, gam, ct, relax_u, k, eps),
        );

        mu_t.par_iter_mut().zip(&*k).zip(&*eps).for_each(|((m, k), e)| *m = rho * C_MU * k * k / e);
        mu_t[..jw * nx].iter_mut().for_each(|m| *m = 0.0);
    }
    alpha_prev.copy_from_slice(alpha);
}

wide! {
    /// Each cell's effective viscosity `mu + mu_t` [Pa s] (`mu_eff`), and from
    /// the face velocities the face mass fluxes per unit depth [kg/(m s)] and the
    /// diffusion conductances [kg/(m s)] of the east (`fe`, `de`) and north
    /// (`fnn`, `dn`) faces, which every equation of the step convects and
    /// diffuses with. The north faces of row j are row j + 1 of `fnn` (row 0,
    /// the bottom, is 0); the top's flux and conductance are 0.
    #[allow(clippy::too_many_arguments)]
    fn face_fluxes(
        grid: &Grid,
        alpha: &[f64],
        mu_t: &[f64],
        u_east: &[f64],
        v_north: &[f64],
        mu_eff: &mut [f64],
        fe: &mut [f64],
        fnn: &mut [f64],
        de: &mut [f64],
        dn: &mut [f64],
    ) {
        let Grid { nx, ny, dx, dy, rho, mu, dy_dx, dx_dy, rows, .. } = *grid;
        // By rows: a call a row from rayon's loop to the wide closure, not a call a cell.
        mu_eff.par_chunks_mut(nx).zip(mu_t.par_chunks(nx)).for_each(|(m, t)| m.iter_mut().zip(t).for_each(|(m, t)| *m = mu + t));
        let mu_eff = &*mu_eff;
        fnn[..nx].iter_mut().for_each(|v| *v = 0.0);
        (fe.par_chunks_mut(nx).zip(de.par_chunks_mut(nx)).zip(dn.par_chunks_mut(nx)).zip(fnn[nx..].par_chunks_mut(nx)))
            .enumerate()
            .with_min_len(rows)
            .for_each(|(j, (((fe, de), dn), fnn))| {
                for i in 0..nx {
                    let p = grid.idx(i, j);
                    let e = grid.idx(grid.ea(i), j);
                    let ae = 0.5 * (alpha[p] + alpha[e]);
                    fe[i] = rho * ae * u_east[p] * dy;
                    de[i] = ae * 0.5 * (mu_eff[p] + mu_eff[e]) * dy_dx;
                    if j + 1 < ny {
                        let nn = grid.idx(i, j + 1);
                        let an = 0.5 * (alpha[p] + alpha[nn]);
                        fnn[i] = rho * an * v_north[(j + 1) * nx + i] * dx;
                        dn[i] = an * 0.5 * (mu_eff[p] + mu_eff[nn]) * dx_dy;
                    } else {
                        (fnn[i], dn[i]) = (0.0, 0.0); // the top
                    }
                }
            });
    }
}

wide! {
    /// Each cell's central pressure differences `(p_E - p_W) / 2` and
    /// `(p_N - p_S) / 2` [Pa] (zero gradient at the bottom and the top), once:
    /// the momentum sources and the Rhie-Chow faces both use them.
    fn pressure_differences(grid: &Grid, pr: &[f64], gpx: &mut [f64], gpy: &mut [f64]) {
        let Grid { nx, rows, .. } = *grid;
        (gpx.par_chunks_mut(nx).zip(gpy.par_chunks_mut(nx))).enumerate().with_min_len(rows).for_each(|(j, (gx, gy))| {
            for i in 0..nx {
                gx[i] = (grid.pval(pr, grid.ea(i), j as isize) - grid.pval(pr, grid.we(i), j as isize)) / 2.0;
                gy[i] = (grid.pval(pr, i, j as isize + 1) - grid.pval(pr, i, j as isize - 1)) / 2.0;
            }
        });
    }
}

/// A cell's place in a field for [`deferred_quick`]: itself and its east,
/// west, next east and next west (periodic), and its north, next north,
/// south and next south where the grid has them.
#[derive(Clone, Copy)]
struct Window {
    c: usize,
    e: usize,
    w: usize,
    ee: usize,
    ww: usize,
    n: Option<usize>,
    nn: Option<usize>,
    s: Option<usize>,
    ss: Option<usize>,
}

/// The deferred QUICK correction of a field `phi` at one cell ([`Window`])
/// with its four faces' fluxes: the faces' QUICK values minus the upwind
/// ones, times the fluxes (no north face at the top, no south face at the
/// bottom). Inlined: as a closure it was called out of line, twice a cell,
/// and reloaded the grid through a pointer (most of the momentum loop's
/// time); in a row with every neighbour the `Some`s fold away.
#[inline(always)]
fn deferred_quick(phi: &[f64], at: &Window, f_e: f64, f_w: f64, f_n: f64, f_s: f64) -> f64 {
    let (pp, pe, pw, pee, pww) = (phi[at.c], phi[at.e], phi[at.w], phi[at.ee], phi[at.ww]);
    let value = |q: Option<usize>| q.map(|q| phi[q]);
    let east = quick_minus_upwind(f_e, Some(pw), pp, pe, pp, Some(pee));
    let west = quick_minus_upwind(f_w, Some(pww), pw, pp, pw, Some(pe));
    let north = match at.n {
        Some(n) => quick_minus_upwind(f_n, value(at.s), pp, phi[n], pp, value(at.nn)),
        None => 0.0,
    };
    let south = match at.s {
        Some(q) => quick_minus_upwind(f_s, value(at.ss), phi[q], pp, phi[q], value(at.n)),
        None => 0.0,
    };
    -(f_e * east - f_w * west + f_n * north - f_s * south)
}

/// One row j of [`momentum_coefficients`] away from the bottom, the top and
/// the bed surface (2 <= j < ny - 2, j and j + 1 not the wall row): u's
/// coefficients into `u_*`, v's into `v_*`, the same arithmetic as the
/// general loop there with every neighbour present. `u5` and `v5` are rows
/// j - 2 to j + 2 of u and v, `fnn2` rows j and j + 1 of the north fluxes,
/// `dn2` rows j - 1 and j of the north conductances; the rest row j. The
/// slices are arguments, not captures, so that the compiler knows they do
/// not overlap and vectorises the loop.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn momentum_row(
    grid: &Grid,
    u_ae: &mut [f64],
    u_aw: &mut [f64],
    u_an: &mut [f64],
    u_as: &mut [f64],
    u_ap: &mut [f64],
    u_b: &mut [f64],
    v_ae: &mut [f64],
    v_aw: &mut [f64],
    v_an: &mut [f64],
    v_as: &mut [f64],
    v_ap: &mut [f64],
    v_b: &mut [f64],
    al: &[f64],
    u5: &[f64],
    v5: &[f64],
    u_old: &[f64],
    v_old: &[f64],
    drag: &[f64],
    drag_up: &[DVec2],
    magnus: &[DVec2],
    fe: &[f64],
    fnn2: &[f64],
    de: &[f64],
    dn2: &[f64],
    gpx: &[f64],
    gpy: &[f64],
) {
    let Grid { nx, dx, dy, vol, rho_vol_dt, .. } = *grid;
    let (c, n, nn, s, ss) = (2 * nx, 3 * nx, 4 * nx, nx, 0);
    each_column!(grid, |i, e, w, ee, ww| {
        let (f_e, f_w) = (fe[i], fe[w]);
        let (f_n, f_s) = (fnn2[nx + i], fnn2[i]);
        let a_e = de[i] + (-f_e).max(0.0);
        let a_w = de[w] + f_w.max(0.0);
        let a_n = dn2[nx + i] + (-f_n).max(0.0);
        let a_s = dn2[i] + f_s.max(0.0);
        let sum = a_e + a_w + a_n + a_s;
        let a_p = sum + al[i] * rho_vol_dt + drag[i] * vol;
        (u_ae[i], u_aw[i], u_an[i], u_as[i]) = (a_e, a_w, a_n, a_s);
        (v_ae[i], v_aw[i], v_an[i], v_as[i]) = (a_e, a_w, a_n, a_s);
        let transient = al[i] * rho_vol_dt;
        let at = Window {
            c: c + i,
            e: c + e,
            w: c + w,
            ee: c + ee,
            ww: c + ww,
            n: Some(n + i),
            nn: Some(nn + i),
            s: Some(s + i),
            ss: Some(ss + i),
        };
        let dc = |phi: &[f64]| deferred_quick(phi, &at, f_e, f_w, f_n, f_s);
        u_b[i] = transient * u_old[i] + dc(u5) - al[i] * gpx[i] * dy + (drag_up[i].x + magnus[i].x) * vol;
        v_b[i] = transient * v_old[i] + dc(v5) - al[i] * gpy[i] * dx + (drag_up[i].y + magnus[i].y) * vol;
        (u_ap[i], v_ap[i]) = (a_p, a_p);
    });
}

wide! {
    /// The momentum predictor's equations for u (`cu`) and v (`cv`): upwind
    /// implicit, QUICK as a deferred correction, the transient, the grains' drag
    /// (implicit, and `drag_coef_up` explicit) and the Magnus reaction [N/m^3],
    /// the pressure differences, the wall functions (the bottom or the bed
    /// surface), `tau_top` [Pa] and no penetration at the bottom and the top.
    /// The neighbour coefficients are shared by u and v apart from the bed
    /// surface's.
    #[allow(clippy::too_many_arguments)]
    fn momentum_coefficients(
        grid: &Grid,
        alpha: &[f64],
        u: &[f64],
        v: &[f64],
        k: &[f64],
        u_old: &[f64],
        v_old: &[f64],
        drag_coef: &[f64],
        drag_coef_up: &[DVec2],
        magnus_reaction: &[DVec2],
        mu_eff: &[f64],
        fe: &[f64],
        fnn: &[f64],
        de: &[f64],
        dn: &[f64],
        gpx: &[f64],
        gpy: &[f64],
        cu: &mut Coefs,
        cv: &mut Coefs,
    ) {
        let Grid { nx, ny, dx, dy, vol, rho_vol_dt, y_p, jw, rows, .. } = *grid;
        let tau_top = grid.gas.tau_top_pa;
        // Off with the lever (`par::Lever::WideGas`), so that the tests can
        // compare these rows with the general loop.
        let fast_rows = crate::par::Lever::WideGas.is_on();
        cu.rows(nx).zip(cv.rows(nx)).enumerate().with_min_len(rows).for_each(|(j, (ru, rv))| {
            // The rows away from the bottom, the top and the bed surface
            // (every neighbour there, no wall function): one vectorised row.
            if fast_rows && nx >= 5 && j >= 2 && j + 2 < ny && j != jw && j + 1 != jw {
                momentum_row(
                    grid,
                    &mut ru.ae[..nx],
                    &mut ru.aw[..nx],
                    &mut ru.an[..nx],
                    &mut ru.as_[..nx],
                    &mut ru.ap[..nx],
                    &mut ru.b[..nx],
                    &mut rv.ae[..nx],
                    &mut rv.aw[..nx],
                    &mut rv.an[..nx],
                    &mut rv.as_[..nx],
                    &mut rv.ap[..nx],
                    &mut rv.b[..nx],
                    row_of(alpha, j, nx),
                    &u[(j - 2) * nx..][..5 * nx],
                    &v[(j - 2) * nx..][..5 * nx],
                    row_of(u_old, j, nx),
                    row_of(v_old, j, nx),
                    row_of(drag_coef, j, nx),
                    &drag_coef_up[j * nx..][..nx],
                    &magnus_reaction[j * nx..][..nx],
                    row_of(fe, j, nx),
                    &fnn[j * nx..][..2 * nx],
                    row_of(de, j, nx),
                    &dn[(j - 1) * nx..][..2 * nx],
                    row_of(gpx, j, nx),
                    row_of(gpy, j, nx),
                );
                return;
            }
            for i in 0..nx {
                let p = grid.idx(i, j);
                let (e, w) = (grid.idx(grid.ea(i), j), grid.idx(grid.we(i), j));
                let (ee, ww) = (grid.idx(grid.ea(grid.ea(i)), j), grid.idx(grid.we(grid.we(i)), j));
                let (f_e, f_w) = (fe[p], fe[w]);
                let (f_n, f_s) = (fnn[(j + 1) * nx + i], fnn[j * nx + i]);
                let a_e = de[p] + (-f_e).max(0.0);
                let a_w = de[w] + f_w.max(0.0);
                let a_n = if j + 1 < ny { dn[p] + (-f_n).max(0.0) } else { 0.0 };
                let a_s = if j > 0 { dn[grid.idx(i, j - 1)] + f_s.max(0.0) } else { 0.0 };
                let sum = a_e + a_w + a_n + a_s;
                let a_p = sum + alpha[p] * rho_vol_dt + drag_coef[p] * vol;
                (ru.ae[i], ru.aw[i], ru.an[i], ru.as_[i]) = (a_e, a_w, a_n, a_s);
                (rv.ae[i], rv.aw[i], rv.an[i], rv.as_[i]) = (a_e, a_w, a_n, a_s);
                // u across the bed surface (the lower face of row jw > 0):
                // the wall function instead of diffusion, its stress
                // `alpha c_w u` taken from row jw and given to the row
                // below, whose grains take it by drag (no sink).
                let mut apu_bed = a_p;
                if jw > 0 && j == jw {
                    ru.as_[i] = f_s.max(0.0);
                    apu_bed = a_p - dn[grid.idx(i, j - 1)] + alpha[p] * grid.wall_coef(k[p]) * dx;
                } else if jw > 0 && j + 1 == jw {
                    let up = grid.idx(i, j + 1);
                    ru.an[i] = (-f_n).max(0.0) + alpha[up] * grid.wall_coef(k[up]) * dx;
                    apu_bed = a_p - dn[p];
                }
                let transient = alpha[p] * rho_vol_dt;
                // (i, j +- m) is p +- m nx.
                let at = Window {
                    c: p,
                    e,
                    w,
                    ee,
                    ww,
                    n: (j + 1 < ny).then(|| p + nx),
                    nn: (j + 2 < ny).then(|| p + 2 * nx),
                    s: (j >= 1).then(|| p - nx),
                    ss: (j >= 2).then(|| p - 2 * nx),
                };
                let dc = |phi: &[f64]| deferred_quick(phi, &at, f_e, f_w, f_n, f_s);
                let (dpdx, dpdy) = (gpx[p], gpy[p]);
                let mut bu =
                    transient * u_old[p] + dc(u) - alpha[p] * dpdx * dy + (drag_coef_up[p].x + magnus_reaction[p].x) * vol;
                let bv =
                    transient * v_old[p] + dc(v) - alpha[p] * dpdy * dx + (drag_coef_up[p].y + magnus_reaction[p].y) * vol;
                let (mut apu, mut apv) = (apu_bed, a_p);
                if j == 0 {
                    if jw == 0 {
                        apu += alpha[p] * grid.wall_coef(k[p]) * dx;
                    }
                    apv += alpha[p] * mu_eff[p] * dx / y_p; // v = 0 at the wall
                }
                if j + 1 == ny {
                    bu += tau_top * dx;
                    apv += alpha[p] * mu_eff[p] * dx / y_p; // v = 0 at the top (no penetration)
                }
                (ru.ap[i], ru.b[i], rv.ap[i], rv.b[i]) = (apu, bu, apv, bv);
            }
        });
    }
}

wide! {
    /// Rhie-Chow face velocities [m/s] (`u_east`, `v_north`) from the predicted
    /// cell velocities, so that pressure and velocity stay coupled on the
    /// collocated grid (no checkerboard); on the way, the pressure-gradient
    /// coefficients `eu`, `ev` and SIMPLEC's `d = A / (a_P - sum a_nb)` (`du`,
    /// `dv`) [m^2 s/kg] that the pressure correction needs.
    #[allow(clippy::too_many_arguments)]
    fn rhie_chow(
        grid: &Grid,
        alpha: &[f64],
        u: &[f64],
        v: &[f64],
        pr: &[f64],
        gpx: &[f64],
        gpy: &[f64],
        cu: &Coefs,
        cv: &Coefs,
        eu: &mut [f64],
        ev: &mut [f64],
        du: &mut [f64],
        dv: &mut [f64],
        u_east: &mut [f64],
        v_north: &mut [f64],
    ) {
        let Grid { nx, ny, dx, dy, jw, rows, .. } = *grid;
        // By rows, not cells: a cell at a time, the closure (compiled wide)
        // was called once a cell from rayon's loop.
        (eu.par_chunks_mut(nx).zip(ev.par_chunks_mut(nx)).zip(du.par_chunks_mut(nx)).zip(dv.par_chunks_mut(nx)))
            .enumerate()
            .with_min_len(rows)
            .for_each(|(j, (((eu, ev), du), dv))| {
                // Row jw - 1's north coefficient is the bed's wall function,
                // a flux out of the row above, not a neighbour of its own
                // sum: SIMPLEC's d counts it as if it were on the diagonal.
                let bed_row = jw > 0 && j + 1 == jw;
                for i in 0..nx {
                    let p = j * nx + i;
                    eu[i] = alpha[p] * dy / cu.ap[p];
                    ev[i] = alpha[p] * dx / cv.ap[p];
                    let bed_face = if bed_row { cu.an[p] } else { 0.0 };
                    du[i] = alpha[p] * dy / (cu.ap[p] - cu.ae[p] - cu.aw[p] - cu.an[p] - cu.as_[p] + bed_face);
                    dv[i] = alpha[p] * dx / (cv.ap[p] - cv.ae[p] - cv.aw[p] - cv.an[p] - cv.as_[p]);
                }
            });
        let (eu, ev) = (&*eu, &*ev);
        (u_east.par_chunks_mut(nx).zip(v_north[nx..].par_chunks_mut(nx))).enumerate().with_min_len(rows).for_each(
            |(j, (ue, vn))| {
                for i in 0..nx {
                    let p = grid.idx(i, j);
                    let e = grid.idx(grid.ea(i), j);
                    let (gp, ge) = (gpx[p], gpx[e]);
                    ue[i] = 0.5 * (u[p] + u[e]) + 0.5 * (eu[p] + eu[e]) * (0.5 * (gp + ge) - (pr[e] - pr[p]));
                    if j + 1 < ny {
                        let nn = grid.idx(i, j + 1);
                        let (gp, gn) = (gpy[p], gpy[nn]);
                        vn[i] = 0.5 * (v[p] + v[nn]) + 0.5 * (ev[p] + ev[nn]) * (0.5 * (gp + gn) - (pr[nn] - pr[p]));
                    }
                }
            },
        );
    }
}

/// A face's mass flux per unit depth [kg/(m s)]: `rho`, the mean gas
/// fraction of its two cells `a1`, `a2`, the face velocity and its area.
#[inline(always)]
fn face_flux(rho: f64, a1: f64, a2: f64, vel: f64, area: f64) -> f64 {
    rho * 0.5 * (a1 + a2) * vel * area
}

/// One row j of [`pressure_coefficients`] with rows below and above it
/// (0 < j < ny - 1): the same arithmetic as the general loop there. `al3`
/// and `dv3` are rows j - 1 to j + 1 of the gas fraction and of v's `d`,
/// `vn2` rows j and j + 1 of the north faces' velocities; the rest row j.
/// Arguments, not captures, so that the loop vectorises.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn pressure_row(
    grid: &Grid,
    ae: &mut [f64],
    aw: &mut [f64],
    an: &mut [f64],
    as_: &mut [f64],
    ap: &mut [f64],
    b: &mut [f64],
    al3: &[f64],
    al_prev: &[f64],
    du: &[f64],
    dv3: &[f64],
    ue: &[f64],
    vn2: &[f64],
) {
    let Grid { nx, dx, dy, rho, rho_vol_dt, .. } = *grid;
    each_column!(grid, |i, e, w| {
        let (c, n, s) = (nx + i, 2 * nx + i, i);
        let (al, al_e, al_w) = (al3[c], al3[nx + e], al3[nx + w]);
        let a_e = rho * 0.5 * (al + al_e) * 0.5 * (du[i] + du[e]) * dy;
        let a_w = rho * 0.5 * (al + al_w) * 0.5 * (du[i] + du[w]) * dy;
        let a_n = rho * 0.5 * (al + al3[n]) * 0.5 * (dv3[c] + dv3[n]) * dx;
        let a_s = rho * 0.5 * (al + al3[s]) * 0.5 * (dv3[c] + dv3[s]) * dx;
        let out = face_flux(rho, al, al_e, ue[i], dy) - face_flux(rho, al_w, al, ue[w], dy)
            + face_flux(rho, al, al3[n], vn2[nx + i], dx)
            - face_flux(rho, al3[s], al, vn2[i], dx);
        (ae[i], aw[i], an[i], as_[i]) = (a_e, a_w, a_n, a_s);
        ap[i] = a_e + a_w + a_n + a_s;
        b[i] = -out - (al - al_prev[i]) * rho_vol_dt;
    });
}

wide! {
    /// The pressure-correction equation (`cp`): continuity of `alpha rho u`
    /// with `d(alpha)/dt`, its coefficients from SIMPLEC's `d` and its right-hand
    /// side the faces' mass imbalance [kg/(m s)] per cell.
    #[allow(clippy::too_many_arguments)]
    fn pressure_coefficients(
        grid: &Grid,
        alpha: &[f64],
        alpha_prev: &[f64],
        du: &[f64],
        dv: &[f64],
        u_east: &[f64],
        v_north: &[f64],
        cp: &mut Coefs,
    ) {
        let Grid { nx, ny, dx, dy, rho, rho_vol_dt, rows, .. } = *grid;
        // Off with the lever (`par::Lever::WideGas`), as the momentum's rows.
        let fast_rows = crate::par::Lever::WideGas.is_on();
        cp.rows(nx).enumerate().with_min_len(rows).for_each(|(j, c)| {
            if fast_rows && j >= 1 && j + 1 < ny {
                // A row with both neighbours: one vectorised row.
                pressure_row(
                    grid,
                    &mut c.ae[..nx],
                    &mut c.aw[..nx],
                    &mut c.an[..nx],
                    &mut c.as_[..nx],
                    &mut c.ap[..nx],
                    &mut c.b[..nx],
                    &alpha[(j - 1) * nx..][..3 * nx],
                    row_of(alpha_prev, j, nx),
                    row_of(du, j, nx),
                    &dv[(j - 1) * nx..][..3 * nx],
                    row_of(u_east, j, nx),
                    &v_north[j * nx..][..2 * nx],
                );
                return;
            }
            for i in 0..nx {
                let p = grid.idx(i, j);
                let (e, w) = (grid.idx(grid.ea(i), j), grid.idx(grid.we(i), j));
                let a_e = rho * 0.5 * (alpha[p] + alpha[e]) * 0.5 * (du[p] + du[e]) * dy;
                let a_w = rho * 0.5 * (alpha[p] + alpha[w]) * 0.5 * (du[p] + du[w]) * dy;
                let a_n = if j + 1 < ny {
                    let nn = grid.idx(i, j + 1);
                    rho * 0.5 * (alpha[p] + alpha[nn]) * 0.5 * (dv[p] + dv[nn]) * dx
                } else {
                    0.0
                };
                let a_s = if j > 0 {
                    let s = grid.idx(i, j - 1);
                    rho * 0.5 * (alpha[p] + alpha[s]) * 0.5 * (dv[p] + dv[s]) * dx
                } else {
                    0.0
                };
                let flux = |pp: usize, q: usize, vel: f64, area: f64| rho * 0.5 * (alpha[pp] + alpha[q]) * vel * area;
                let out = flux(p, e, u_east[p], dy) - flux(w, p, u_east[w], dy)
                    + if j + 1 < ny { flux(p, grid.idx(i, j + 1), v_north[(j + 1) * nx + i], dx) } else { 0.0 }
                    - if j > 0 { flux(grid.idx(i, j - 1), p, v_north[j * nx + i], dx) } else { 0.0 };
                (c.ae[i], c.aw[i], c.an[i], c.as_[i]) = (a_e, a_w, a_n, a_s);
                c.ap[i] = a_e + a_w + a_n + a_s;
                c.b[i] = -out - (alpha[p] - alpha_prev[p]) * rho_vol_dt;
            }
        });
    }
}

wide! {
    /// The production of turbulence `G` [W/m^3] with `mu_t` (physics-notes item
    /// 3): none inside the bed, the wall function's `tau_w du/dy` in the wall
    /// row, the strain rate's elsewhere.
    fn production(grid: &Grid, u: &[f64], v: &[f64], k: &[f64], mu_t: &[f64], prod: &mut [f64]) {
        let Grid { nx, jw, y_w, rows, .. } = *grid;
        prod.par_chunks_mut(nx).enumerate().with_min_len(rows).for_each(|(j, prod)| {
            for i in 0..nx {
                let p = grid.idx(i, j);
                if j < jw {
                    prod[i] = 0.0; // inside the bed
                } else if j == jw {
                    // Wall function: G = tau_w du/dy with du/dy = u_tau / (kappa y_P).
                    let tau_w = grid.wall_coef(k[p]) * u[p].abs();
                    prod[i] = tau_w * C_MU.powf(0.25) * k[p].max(0.0).sqrt() / (implied_kappa() * y_w);
                } else {
                    let (ux, uy) = grid.grad(u, i, j);
                    let (vx, vy) = grid.grad(v, i, j);
                    prod[i] = mu_t[p] * (2.0 * ux * ux + 2.0 * vy * vy + (uy + vx).powi(2));
                }
            }
        });
    }
}

wide! {
    /// Solves the pressure correction `cp` into `pc` [Pa] by conjugate gradients
    /// and corrects with it p (`pr`), the cell velocities and the face
    /// velocities [m/s].
    ///
    /// Inexact by design (gas.solver.pressure_tolerance, 1e-3 by default, or
    /// its iteration cap): what is left is corrected in the next outer
    /// iteration (the step's mass balance is measured by the tests).
    #[allow(clippy::too_many_arguments)]
    fn correct(
        grid: &Grid,
        cp: &Coefs,
        du: &[f64],
        dv: &[f64],
        pressure: &mut PressureSolver,
        pc: &mut [f64],
        pr: &mut [f64],
        u: &mut [f64],
        v: &mut [f64],
        u_east: &mut [f64],
        v_north: &mut [f64],
    ) {
        let Grid { nx, ny, rows, .. } = *grid;
        let sv = grid.gas.solver;
        // Mass imbalance below 1e-12 kg/(m s) per cell is round-off of fluxes of order rho u dy.
        let abs_tol = 1e-12 * ((nx * ny) as f64).sqrt();
        pressure_solve(pressure, cp, pc, nx, ny, sv.pressure_tolerance, abs_tol, sv.pressure_max_iterations as usize);
        let pc = &*pc;
        (u.par_chunks_mut(nx)
            .zip(v.par_chunks_mut(nx))
            .zip(u_east.par_chunks_mut(nx))
            .zip(v_north[nx..].par_chunks_mut(nx)))
        .enumerate()
        .with_min_len(rows)
        .for_each(|(j, (((u, v), ue), vn))| {
            for i in 0..nx {
                let p = grid.idx(i, j);
                let e = grid.idx(grid.ea(i), j);
                u[i] -= du[p] * (grid.pval(pc, grid.ea(i), j as isize) - grid.pval(pc, grid.we(i), j as isize)) / 2.0;
                v[i] -= dv[p] * (grid.pval(pc, i, j as isize + 1) - grid.pval(pc, i, j as isize - 1)) / 2.0;
                ue[i] -= 0.5 * (du[p] + du[e]) * (pc[e] - pc[p]);
                if j + 1 < ny {
                    let nn = grid.idx(i, j + 1);
                    vn[i] -= 0.5 * (dv[p] + dv[nn]) * (pc[nn] - pc[p]);
                }
            }
        });
        // By rows, as `face_fluxes`' effective viscosity.
        pr.par_chunks_mut(nx).zip(pc.par_chunks(nx)).for_each(|(p, c)| p.iter_mut().zip(c).for_each(|(p, c)| *p += c));
    }
}

/// Standard k-epsilon, upwind convection: k [m^2/s^2] and then epsilon
/// [m^2/s^3], each assembled into `ct` and relaxed with u's line sets
/// (`relax_u`, free once u is solved), then kept positive.
#[allow(clippy::too_many_arguments)]
fn k_epsilon(
    grid: &Grid,
    alpha: &[f64],
    mu_t: &[f64],
    fe: &[f64],
    fnn: &[f64],
    prod: &[f64],
    k_old: &[f64],
    e_old: &[f64],
    gam: &mut [f64],
    ct: &mut Coefs,
    relax_u: &mut Relaxation,
    k: &mut [f64],
    eps: &mut [f64],
) {
    let Grid { nx, ny, mu, rows, .. } = *grid;
    for (which, sigma) in [(0, SIGMA_K), (1, SIGMA_EPS)] {
        // Diffusivity of each cell, once (five uses per cell).
        gam.par_iter_mut().enumerate().with_min_len(rows * nx).for_each(|(q, gm)| {
            *gm = alpha[q] * (mu + mu_t[q] / sigma);
        });
        k_epsilon_coefficients(grid, which, alpha, mu_t, fe, fnn, prod, k_old, e_old, gam, k, eps, ct);
        let target: &mut [f64] = if which == 0 { &mut *k } else { &mut *eps };
        relax_u.sweeps(ct, target, nx, ny, grid.gas.solver.turbulence_sweeps as usize);
        target.iter_mut().for_each(|x| *x = x.max(1e-10));
    }
}

/// One row of [`k_epsilon_coefficients`] (every field a row's slice, `g_n`
/// and `g_s` the rows above and below, `f_n` and `f_s` the north faces'
/// fluxes above and below, `old` k's or epsilon's last step), but the wall
/// row's fixed epsilon. The slices are arguments, not captures, so that the
/// compiler knows they do not overlap and vectorises the loop.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn k_epsilon_row(
    grid: &Grid,
    j: usize,
    which: usize,
    ae: &mut [f64],
    aw: &mut [f64],
    an: &mut [f64],
    as_: &mut [f64],
    ap: &mut [f64],
    b: &mut [f64],
    g: &[f64],
    g_n: &[f64],
    g_s: &[f64],
    fe: &[f64],
    f_north: &[f64],
    f_south: &[f64],
    al: &[f64],
    kr: &[f64],
    er: &[f64],
    mt: &[f64],
    pr: &[f64],
    old: &[f64],
) {
    let Grid { ny, dx, dy, rho, vol, dy_dx, dx_dy, rho_vol_dt, jw, .. } = *grid;
    let y_top = ny as f64 * dy;
    // The row's place, once a row, so that the loop over its columns has no
    // branches on j. The bed surface is a wall for k and epsilon too: no
    // diffusion across it.
    let (has_n, has_s, top) = (j + 1 < ny, j > 0, j + 1 == ny);
    let (bed_s, bed_n) = (jw > 0 && j == jw, jw > 0 && j + 1 == jw);
    each_column!(grid, |i, e, w| {
        let (f_e, f_w) = (fe[i], fe[w]);
        let (f_n, f_s) = (f_north[i], f_south[i]);
        let a_e = 0.5 * (g[i] + g[e]) * dy_dx + (-f_e).max(0.0);
        let a_w = 0.5 * (g[i] + g[w]) * dy_dx + f_w.max(0.0);
        let a_n = if bed_n {
            (-f_n).max(0.0)
        } else if has_n {
            0.5 * (g[i] + g_n[i]) * dx_dy + (-f_n).max(0.0)
        } else {
            0.0
        };
        let a_s = if bed_s {
            f_s.max(0.0)
        } else if has_s {
            0.5 * (g[i] + g_s[i]) * dx_dy + f_s.max(0.0)
        } else {
            0.0
        };
        (ae[i], aw[i], an[i], as_[i]) = (a_e, a_w, a_n, a_s);
        let transient = al[i] * rho_vol_dt;
        let sum = a_e + a_w + a_n + a_s;
        let (kp, ep) = (kr[i].max(1e-12), er[i].max(1e-12));
        let e_k = ep / kp;
        if which == 0 {
            ap[i] = sum + transient + al[i] * rho * e_k * vol;
            b[i] = transient * old[i] + al[i] * pr[i] * vol;
        } else {
            let a_p = sum + transient + al[i] * C2 * rho * e_k * vol;
            // Top: the log layer's own gradient, d(eps)/dy = -eps / y, leaves
            // through the top face (zero gradient would pile epsilon up there).
            ap[i] = if top { a_p + al[i] * (mt[i] / SIGMA_EPS) * dx / y_top } else { a_p };
            b[i] = transient * old[i] + al[i] * C1 * e_k * pr[i] * vol;
        }
    });
}

wide! {
    /// The equation of k (`which` 0) or epsilon (1) into `ct`: diffusion with
    /// each cell's diffusivity `gam` [Pa s], none across the bed surface; the
    /// sink `rho eps` (`c2 rho eps^2 / k`) implicit, the production `G`
    /// (`c1 G eps / k`) explicit; epsilon fixed by the wall function in the wall
    /// row, and leaving through the top at the log layer's own gradient.
    #[allow(clippy::too_many_arguments)]
    fn k_epsilon_coefficients(
        grid: &Grid,
        which: usize,
        alpha: &[f64],
        mu_t: &[f64],
        fe: &[f64],
        fnn: &[f64],
        prod: &[f64],
        k_old: &[f64],
        e_old: &[f64],
        gam: &[f64],
        k: &[f64],
        eps: &[f64],
        ct: &mut Coefs,
    ) {
        let Grid { nx, ny, jw, y_w, rows, .. } = *grid;
        ct.rows(nx).enumerate().with_min_len(rows).for_each(|(j, c)| {
            // The rows above and below are the row itself where there is
            // none (read, never used).
            let (has_n, has_s) = (j + 1 < ny, j > 0);
            let here = |v| row_of(v, j, nx);
            k_epsilon_row(
                grid,
                j,
                which,
                &mut c.ae[..nx],
                &mut c.aw[..nx],
                &mut c.an[..nx],
                &mut c.as_[..nx],
                &mut c.ap[..nx],
                &mut c.b[..nx],
                here(gam),
                row_of(gam, j + has_n as usize, nx),
                row_of(gam, j - has_s as usize, nx),
                here(fe),
                row_of(fnn, j + 1, nx),
                row_of(fnn, j, nx),
                here(alpha),
                here(k),
                here(eps),
                here(mu_t),
                here(prod),
                here(if which == 0 { k_old } else { e_old }),
            );
            if which == 1 && j == jw {
                // Wall function: epsilon fixed in the wall row.
                for i in 0..nx {
                    let kp = k[j * nx + i].max(1e-12);
                    let fixed = C_MU.powf(0.75) * kp.powf(1.5) / (implied_kappa() * y_w);
                    c.ap[i] = 1e30;
                    c.b[i] = 1e30 * fixed;
                }
            }
        });
    }
}

/// The 2D model's horizontally averaged shear stress at its `ny + 1` rows
/// of faces [Pa]: the wall functions' stress at their wall (the bottom, or
/// with `BedSurface` the lower face of the wall row), then at every
/// interior row of faces the mean over x of `alpha (mu + mu_t) du/dy` (the
/// face values as the momentum equation takes them) minus the resolved
/// flux `rho alpha v u` through the face (u the mean of the two cells), and
/// `tau_top` at the top.
pub fn face_stress(g: &GasParams, f: &GasField) -> Vec<f64> {
    let (nx, ny) = (f.nx, f.ny);
    let (jw, y_w) = wall_row(g, f.bed_surface_m, f.dy_m, ny);
    let wall = |j: usize| {
        (0..nx).map(|i| f.alpha[j * nx + i] * wall_coef(g, f.k[j * nx + i], y_w) * f.u[j * nx + i]).sum::<f64>()
            / nx as f64
    };
    let mut out = Vec::with_capacity(ny + 1);
    out.push(if jw == 0 { wall(0) } else { 0.0 });
    for jf in 1..ny {
        if jf == jw {
            out.push(wall(jw)); // the bed surface's wall function
            continue;
        }
        let sum: f64 = (0..nx)
            .map(|i| {
                let (s, n) = ((jf - 1) * nx + i, jf * nx + i);
                let alpha_f = 0.5 * (f.alpha[s] + f.alpha[n]);
                let mu_eff = g.mu_pa_s + 0.5 * (f.mu_t[s] + f.mu_t[n]);
                let viscous = mu_eff * (f.u[n] - f.u[s]) / f.dy_m;
                let resolved = g.rho_kg_m3 * f.v_north[jf * nx + i] * 0.5 * (f.u[s] + f.u[n]);
                alpha_f * (viscous - resolved)
            })
            .sum();
        out.push(sum / nx as f64);
    }
    out.push(g.tau_top_pa);
    out
}

/// System (`GasSet::Solve`): one SIMPLEC k-epsilon step. Its work arrays live with the
/// system and are made on the first step.
pub fn simplec_solve(
    gas: Res<GasParams>,
    steps: Res<TimeSteps>,
    mut field: ResMut<GasField>,
    mut work: Local<Option<SimplecWork>>,
) {
    let f = &mut *field;
    let w = work.get_or_insert_with(|| SimplecWork::new(f.nx, f.ny));
    simplec_step(&gas, f, w, steps.gas_step_s());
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
    fn lines_solve_periodic_and_closed_lines_of_any_length_side_by_side() {
        // Three diagonally dominant lines per system, different coefficients in
        // each lane; the residual of every line's solution must vanish.
        let lanes = 3;
        for periodic in [true, false] {
            for len in [1usize, 2, 3, 7, 20] {
                let at = |k: usize, l: usize| k * lanes + l;
                let (mut a, mut b, mut c, mut rhs) =
                    (vec![0.0; len * lanes], vec![0.0; len * lanes], vec![0.0; len * lanes], vec![0.0; len * lanes]);
                for k in 0..len {
                    for l in 0..lanes {
                        let s = 1.0 + 0.3 * l as f64;
                        a[at(k, l)] = -s - 0.1 * k as f64;
                        c[at(k, l)] = -0.5 * s - 0.05 * k as f64;
                        b[at(k, l)] = 4.0 * s + 0.3 * k as f64;
                        rhs[at(k, l)] = (k as f64 * 0.7 + l as f64).sin() + 1.0;
                    }
                }
                let mut f = Lines::new(lanes, len, periodic, a.clone(), b.clone(), c.clone());
                for _ in 0..2 {
                    // Solved twice with one factorisation, as the sweeps do.
                    let mut x = rhs.clone();
                    f.solve(&mut x);
                    for l in 0..lanes {
                        for k in 0..len {
                            let (q, w, e) = (at(k, l), at((k + len - 1) % len, l), at((k + 1) % len, l));
                            let mut lhs = b[q] * x[q];
                            if periodic || k > 0 {
                                lhs += a[q] * x[w];
                            }
                            if periodic || k + 1 < len {
                                lhs += c[q] * x[e];
                            }
                            assert!(
                                (lhs - rhs[q]).abs() < 1e-12,
                                "periodic {periodic}, len {len}, lane {l}, unknown {k}: {lhs} vs {}",
                                rhs[q]
                            );
                        }
                    }
                }
            }
        }
    }

    /// The preconditioner is the exact inverse of an operator whose
    /// coefficients are uniform along each row (varying from row to row, x
    /// couplings stronger than y): on `r = A x` it returns `x` up to a
    /// constant, for even and odd row lengths and row counts (an odd count
    /// leaves a row unpaired), one-cell rows and a single row.
    #[test]
    fn row_mean_fourier_inverts_an_operator_uniform_along_rows() {
        for (nx, ny) in [(75, 100), (8, 7), (9, 6), (1, 4), (6, 1), (2, 3)] {
            let n = nx * ny;
            let mut c = Coefs::new(n);
            let (ex, ny_coef) = (|j: usize| 3.0 + 0.5 * (j as f64 * 0.7).sin(), |j: usize| 1.0 + 0.1 * j as f64);
            for j in 0..ny {
                for i in 0..nx {
                    let p = j * nx + i;
                    (c.ae[p], c.aw[p]) = (ex(j), ex(j));
                    c.an[p] = if j + 1 < ny { ny_coef(j) } else { 0.0 };
                    c.as_[p] = if j > 0 { ny_coef(j - 1) } else { 0.0 };
                    c.ap[p] = c.ae[p] + c.aw[p] + c.an[p] + c.as_[p];
                }
            }
            let x: Vec<f64> = (0..n).map(|p| ((p * 37 % 101) as f64 * 0.13).sin()).collect();
            let mut r = vec![0.0; n];
            apply_operator(&c, &x, &mut r, nx, ny);
            let mut pre = RowMeanFourier::new(nx, ny);
            pre.fill(&c);
            let mut z = vec![0.0; n];
            pre.apply(&r, &mut z);
            let (mx, mz) = (x.iter().sum::<f64>() / n as f64, z.iter().sum::<f64>() / n as f64);
            let err = x.iter().zip(&z).map(|(x, z)| ((x - mx) - (z - mz)).abs()).fold(0.0, f64::max);
            // Exact up to round-off: |x| <= 1 and the errors are 1e-14 on
            // 75 x 100, 1e-16 on the small grids (the pinned mode 0 has a
            // condition number ~ny^2, so the bound leaves room for larger
            // grids); a wrong transform, scaling or pairing gives O(1).
            assert!(err < 1e-10, "{nx} x {ny}: largest error {err:e}");
        }
    }

    /// A pressure-correction-like system (periodic x, closed top and bottom,
    /// x couplings 3x the y ones, coefficients varying along the rows by up
    /// to 1.8x everywhere, far more than over a bed): the preconditioned CG
    /// must reach the requested residual in few iterations, and leave the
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
        // 9 with the row-mean Fourier preconditioner (71 with exact row solves):
        // many more means it no longer takes the x couplings and the rows' y
        // structure out.
        assert!(its <= 15, "{its} iterations");
        assert!(x.iter().sum::<f64>().abs() < 1e-9 * n as f64, "the result keeps a constant");
    }

    /// A momentum-like system: periodic x, convection along +x with a log-like
    /// profile, eddy diffusion, transient diagonal, grains' drag in the bed.
    fn momentum_system(nx: usize, ny: usize, dt: f64, drag: f64) -> Coefs {
        let (dx, dy, rho) = (2e-3, 3.5e-3, 1.2);
        let n = nx * ny;
        let mut c = Coefs::new(n);
        for j in 0..ny {
            let y = (j as f64 + 0.5) * dy;
            let u = (0.35 / 0.4 * (y / 1e-5).ln()).max(0.1);
            let mu_t = rho * 0.4 * 0.35 * y;
            for i in 0..nx {
                let p = j * nx + i;
                let ue = u * (1.0 + 0.2 * (i as f64 * 0.3).sin());
                let f_e = rho * ue * dy;
                let d_x = mu_t * dy / dx;
                let d_y = mu_t * dx / dy;
                c.ae[p] = d_x;
                c.aw[p] = d_x + f_e;
                c.an[p] = if j + 1 < ny { d_y } else { 0.0 };
                c.as_[p] = if j > 0 { d_y } else { 0.0 };
                let bed = if j < 20 { drag * (1.0 + (i * 7 % 5) as f64) } else { 0.0 };
                c.ap[p] = c.ae[p] + c.aw[p] + c.an[p] + c.as_[p] + rho * dx * dy / dt + bed * dx * dy;
                c.b[p] = ((i * 7 + j * 13) % 11) as f64 * 1e-3 + rho * dx * dy / dt * u;
            }
        }
        c
    }

    fn residual(c: &Coefs, x: &[f64], nx: usize, ny: usize) -> f64 {
        let mut q = vec![0.0; x.len()];
        apply_operator(c, x, &mut q, nx, ny);
        q.iter().zip(&c.b).map(|(a, b)| (b - a).powi(2)).sum::<f64>().sqrt()
    }

    /// The relaxation on a momentum-like system: at the paper's gas step the
    /// transient diagonal dominates and two sweeps take the residual down by
    /// more than 1e5 (measured 1.8e-6; the former sequential line Gauss-Seidel
    /// reached 3.8e-6); at a 500 times longer step with drag in the bed it is
    /// slower (1.4e-2 after three sweeps, sequential 1.5e-3; 4e-6 after 60):
    /// a user who lengthens the gas step needs more `momentum_sweeps`.
    #[test]
    fn line_sweeps_converge_on_momentum_like_systems() {
        let (nx, ny) = (75, 100);
        for (dt, drag, sweeps, bound) in
            [(2e-5, 0.0, 2, 1e-5), (2e-5, 1e4, 2, 1e-5), (1e-2, 1e3, 3, 3e-2), (1e-2, 1e3, 60, 1e-4)]
        {
            let c = momentum_system(nx, ny, dt, drag);
            let x0: Vec<f64> = (0..nx * ny).map(|p| ((p % 17) as f64) * 0.1).collect();
            let r0 = residual(&c, &x0, nx, ny);
            let mut x = x0.clone();
            line_sweeps(&c, &mut x, nx, ny, sweeps);
            let rel = residual(&c, &x, nx, ny) / r0;
            assert!(rel < bound, "dt {dt:e}, drag {drag:e}, {sweeps} sweeps: residual {rel:e} of the start");
        }
    }
}
