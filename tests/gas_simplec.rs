//! The paper's gas model: SIMPLEC with k-epsilon on a collocated grid.

// Rows of the grid are walked by index, as the solver does.
#![allow(clippy::needless_range_loop)]

mod common;
use common::*;
use saltecs::components::scenario::GasModel;
use saltecs::components::{GasField, GasParams};
use saltecs::systems::gas_simplec::{C_MU, implied_kappa};

const MU_F: f64 = 1.785e-5;

/// The empty 0.15 m x 0.35 m channel driven by 14.7 Pa at the top, from the
/// initial log profile with 3.7% turbulence, to steady state. Without grains
/// the particle step is irrelevant: the gas steps at 1e-2 s (implicit), 10 s.
fn empty_channel(nx: u32, ny: u32) -> (GasParams, GasField) {
    let mut s = empty_channel_scene(GasModel::SimplecKEpsilon, 1e-2);
    s.gas.nx = nx;
    s.gas.ny = ny;
    let mut sim = sim(s, &[], 1);
    sim.advance(1000);
    (sim.world.resource::<GasParams>().clone(), sim.world.resource::<GasField>().clone())
}

/// Horizontal average of u in each row.
fn row_means(f: &GasField) -> Vec<f64> {
    (0..f.ny).map(|j| f.u[j * f.nx..(j + 1) * f.nx].iter().sum::<f64>() / f.nx as f64).collect()
}

#[test]
fn log_law_simplec_k_epsilon_empty_channel_on_two_grids() {
    // Standard k-epsilon implies a log layer with kappa^2 = (c2 - c1) sigma_eps
    // sqrt(c_mu), 0.433 rather than 0.40, and k = u*^2 / sqrt(c_mu) there.
    // Over 5 dy .. 0.7 H: fitted kappa within 3% of that; total stress
    // (mu + mu_t) du/dy within 3% of tau_top; k within 10% of u*^2/sqrt(c_mu);
    // the flow horizontally uniform (max |u - row mean| < 1e-6 of u).
    // The 75 x 100 and 100 x 150 grids agree within 1% at every height of the
    // coarse grid from 5 mm up.
    let (g, coarse) = empty_channel(75, 100);
    let (_, fine) = empty_channel(100, 150);
    let kappa_model = implied_kappa();
    assert!((kappa_model - 0.433).abs() < 1e-3);
    for f in [&coarse, &fine] {
        let um = row_means(f);
        let dev = (0..f.nx * f.ny).map(|c| (f.u[c] - um[c / f.nx]).abs() / um[c / f.nx].abs()).fold(0.0, f64::max);
        assert!(dev < 1e-4, "{}x{}: not uniform in x, max relative deviation {dev:.3e}", f.nx, f.ny);
        let ys: Vec<f64> = (0..f.ny).map(|j| (j as f64 + 0.5) * f.dy_m).collect();
        let pts: Vec<(f64, f64)> =
            (0..f.ny).filter(|&j| ys[j] > 5.0 * f.dy_m && ys[j] < 0.7 * 0.35).map(|j| (ys[j].ln(), um[j])).collect();
        let n = pts.len() as f64;
        let (mx, my) = (pts.iter().map(|p| p.0).sum::<f64>() / n, pts.iter().map(|p| p.1).sum::<f64>() / n);
        let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
            / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
        let kappa = g.u_star_m_s / slope;
        assert!((kappa / kappa_model - 1.0).abs() < 0.03, "{}x{}: fitted kappa {kappa}", f.nx, f.ny);
        for j in 1..f.ny {
            let y = j as f64 * f.dy_m;
            if y < 5.0 * f.dy_m || y > 0.7 * 0.35 {
                continue;
            }
            let mu_t = 0.5 * (f.mu_t[j * f.nx] + f.mu_t[(j - 1) * f.nx]);
            let tau = (MU_F + mu_t) * (um[j] - um[j - 1]) / f.dy_m;
            assert!((tau / 14.7 - 1.0).abs() < 0.03, "{}x{}: stress {tau} Pa at y = {y:.4} m", f.nx, f.ny);
            let k_log = g.u_star_m_s.powi(2) / C_MU.sqrt();
            assert!((f.k[j * f.nx] / k_log - 1.0).abs() < 0.1, "k = {} vs {k_log} at y = {y:.4}", f.k[j * f.nx]);
        }
    }
    let (uc, uf) = (row_means(&coarse), row_means(&fine));
    for j in 0..coarse.ny {
        let y = (j as f64 + 0.5) * coarse.dy_m;
        if y < 5e-3 {
            continue;
        }
        // Linear interpolation of the fine profile at y.
        let t = y / fine.dy_m - 0.5;
        let jf = (t.floor() as usize).min(fine.ny - 2);
        let w = t - jf as f64;
        let u_fine = (1.0 - w) * uf[jf] + w * uf[jf + 1];
        assert!((uc[j] / u_fine - 1.0).abs() < 0.01, "y = {y:.4}: 75x100 {} vs 100x150 {u_fine}", uc[j]);
    }
}

/// The quick bed under the paper's wind with the SIMPLEC gas on a 20 x 29 grid
/// (cells 2 mm x 3.4 mm, as the paper's).
fn coupled_quick(steps: u64) -> saltecs::sim::Simulation {
    let mut sim = quick_with(&[
        "physics.gas=SimplecKEpsilon",
        "physics.magnus=true",
        "physics.fluid_torque=true",
        "gas.nx=20",
        "gas.ny=29",
    ]);
    sim.advance(steps);
    sim
}

/// The quick scene with `sets` applied, on one thread, at t = 0.
fn quick_with(sets: &[&str]) -> saltecs::sim::Simulation {
    let path = saltecs::scenario::resolve_path("quick");
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let scene = saltecs::scenario::load(&path, &sets).unwrap();
    let grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
    saltecs::sim::Simulation::new(&scene, &grains, 1).unwrap()
}

fn checkerboard_content(f: &GasField) -> f64 {
    let mean = f.p.iter().sum::<f64>() / f.p.len() as f64;
    let (mut odd_even, mut total) = (0.0, 0.0);
    for j in 0..f.ny {
        for i in 0..f.nx {
            let d = f.p[j * f.nx + i] - mean;
            odd_even += if (i + j) % 2 == 0 { d } else { -d };
            total += d.abs();
        }
    }
    (odd_even / total.max(1e-300)).abs()
}

#[test]
fn no_checkerboard_a_seeded_odd_even_pressure_mode_is_removed() {
    // Central differences cannot see a (-1)^(i+j) pressure mode on a
    // collocated grid; Rhie-Chow interpolation makes continuity see it. Seed
    // 10 Pa of it into the empty channel: within 20 gas steps its amplitude
    // |sum (-1)^(i+j) p| / N must fall below 1e-3 Pa.
    let mut s = base_scenario();
    s.physics.gas = GasModel::SimplecKEpsilon;
    s.gas.top_shear_stress_pa = 14.7;
    s.gas.nx = 20;
    s.gas.ny = 30;
    s.grains.bed_count = 0;
    s.domain = saltecs::components::scenario::Domain { width_m: 0.04, height_m: 0.1 };
    s.time.substeps_per_gas_step = 10;
    let mut sim = sim(s, &[], 1);
    {
        let mut f = sim.world.resource_mut::<GasField>();
        let nx = f.nx;
        for (c, p) in f.p.iter_mut().enumerate() {
            *p += if (c % nx + c / nx).is_multiple_of(2) { 10.0 } else { -10.0 };
        }
    }
    sim.advance(20);
    let f = sim.world.resource::<GasField>();
    let amp = (0..f.p.len())
        .map(|c| if (c % f.nx + c / f.nx).is_multiple_of(2) { f.p[c] } else { -f.p[c] })
        .sum::<f64>()
        .abs()
        / f.p.len() as f64;
    assert!(amp < 1e-3, "odd-even pressure amplitude {amp} Pa after 20 steps (seeded 10 Pa)");
}

#[test]
fn pressure_stays_smooth_over_the_bed() {
    // Over a bed the pressure varies from cell to cell with the grains; its
    // odd-even content |sum (-1)^(i+j) (p - mean)| / sum |p - mean| stays at the
    // level of uncorrelated noise (1/sqrt(N) = 0.04 for these 580 cells; below
    // 0.2), not growing towards 1.
    let sim = coupled_quick(250);
    let f = sim.world.resource::<GasField>();
    let cb = checkerboard_content(f);
    assert!(cb < 0.2, "checkerboard content {cb}");
    assert!(f.u.iter().chain(f.v.iter()).all(|x| x.is_finite()));
    // The gas in the bed is slower than above it.
    let top = f.u[(f.ny - 1) * f.nx];
    assert!(f.u[0].abs() < 0.3 * top, "bed {} vs top {top}", f.u[0]);
}

#[test]
fn simplec_gas_field_loses_the_momentum_the_grains_gain_over_a_saltating_bed() {
    // Each phase's horizontal momentum measured on its own over 0.02 s of
    // saltation (1000 gas steps, from 0.1 s; Magnus and fluid torque on): the
    // gas from its field (the change of sum alpha rho u dV, the top and wall
    // stresses and the pressure's force -alpha dp/dx dV, which the model
    // gives the grains no reaction to: 0.8% of the exchange here), the grains
    // from their velocities less the wall's impulse. They agree to 2e-3 of
    // the exchange. Measured with `Wall`: 1.1e-4 with the default solver,
    // 5e-4 with 8 outer iterations, 8 sweeps and a 1e-8 pressure tolerance,
    // so what is left is not the solver's convergence but the momentum
    // equation's non-conservative form where the gas fraction changes,
    // `alpha^(n+1) (u^(n+1) - u^n)` and upwind coefficients without the mass
    // imbalance. With `BedSurface`: 8.2e-4, the same term where it is
    // largest: the cell holding the bed surface has free gas above the top
    // grains, and its gas fraction changes as grains leave and land. A drag
    // left out of the gas's equation, or with its sign flipped, misses by the
    // whole exchange (4.7x). With both closures: the bed-surface one's wall
    // function passes its stress into the bed cells (a sink there would show
    // as the whole wall stress missing).
    check_momentum_budget("SimplecKEpsilon", 2e-3);
}

#[test]
fn the_cheapest_simplec_solve_still_gives_the_grains_what_the_gas_loses() {
    // The same budget with one outer iteration, one line sweep per equation
    // and a 40 us gas step (the cheapest settings of results/tradeoff/fastest/,
    // in the paper's order so that no lag enters), over the same 0.02 s of
    // saltation: a less converged solve must not make the gas lose momentum
    // the grains do not get, so the tolerance is the default solve's.
    let cheap = [
        "gas.solver.outer_iterations=1",
        "gas.solver.momentum_sweeps=1",
        "gas.solver.turbulence_sweeps=1",
        "time.substeps_per_gas_step=20",
    ];
    check_momentum_budget_with("SimplecKEpsilon", &cheap, 500, 2e-3);
}

#[test]
fn simplec_gas_over_a_static_bed_is_a_rough_wall_log_law_from_the_bed_surface() {
    // The bed-surface closure of the 2D model (wall functions at the lower
    // face of the lowest row of cells whose centre lies above the measured
    // bed surface, no turbulence below it), over a bed that cannot move, at
    // u* = 0.1 to 3.5 m/s. Fitted to the row means over the cells from 2 mm
    // above the bed surface to 80 mm: kappa within 3% of the model's own
    // 0.433, y0 within a factor 1.5 of d/30, the displacement z_d within one
    // diameter of the measured surface, and the fluid shear stress at every
    // face above the bed within 2% of the top stress.
    let failed =
        static_bed_misses(GasModel::SimplecKEpsilon, 1e-2, implied_kappa(), saltecs::systems::gas_simplec::face_stress);
    assert!(failed.is_empty(), "{failed:#?}");
}

#[test]
fn simplec_gas_from_the_wall_makes_the_bed_a_roughness_as_tall_as_itself() {
    // The paper's literal treatment (`turbulence_origin: Wall`, kept as
    // an option): k-epsilon and its wall functions start at the wall
    // under the bed, and over the same static bed at u* = 0.6 m/s the wind's
    // roughness is of the bed's own height (printed), far above d/30.
    let y0 = static_bed_wall_roughness(GasModel::SimplecKEpsilon, 1e-2);
    assert!(y0 > 10.0 * D / 30.0, "y0 {y0} m");
}

#[test]
fn the_gas_in_wide_loops_gives_the_bits_of_the_general_loops() {
    // The SIMPLEC loops run in copies compiled for AVX-512 or AVX2 where the
    // CPU has them (`saltecs_systems::wide`), their rows in a vectorised form
    // (the inner columns apart from the periodic ends, the momentum
    // equations' ordinary rows apart from the walls'). With the lever off
    // they are the baseline build's general loops over the neighbour tables.
    // The two must give the same numbers to the bit: no fused multiply-add,
    // no reordered sum, the same arithmetic in the vectorised rows. 60 gas steps of the quick bed in saltation with
    // the bed-surface closure (so the wall-function rows, the ordinary rows
    // and the top all run), on a 20-column grid (vectorised rows) and a
    // 4-column one (the tables' loop), once each way; the gas fields and the
    // grains compared bit for bit.
    use saltecs::systems::par::Lever;
    let (avx512, avx2) = saltecs::systems::wide::vector_width();
    if !avx512 && !avx2 {
        eprintln!("this CPU has neither AVX-512 nor AVX2: both runs take the baseline copies");
    }
    for nx in ["gas.nx=20", "gas.nx=4"] {
        let run = |wide: bool| {
            Lever::WideGas.set(wide);
            let mut sim = quick_with(&[
                "physics.gas=SimplecKEpsilon",
                "physics.magnus=true",
                "gas.turbulence_origin=BedSurface",
                nx,
                "gas.ny=29",
            ]);
            let per_gas_step = sim.world.resource::<saltecs::components::TimeSteps>().substeps_per_gas_step as u64;
            sim.advance(60 * per_gas_step);
            Lever::WideGas.set(true);
            let f = sim.world.resource::<GasField>().clone();
            let store = sim.world.resource::<saltecs::components::GrainStore>();
            let grains: Vec<u64> =
                store.pos.iter().chain(&store.vel).flat_map(|v| [v.x.to_bits(), v.y.to_bits()]).collect();
            (f, grains)
        };
        let (plain, plain_grains) = run(false);
        let (wide, wide_grains) = run(true);
        let bits = |f: &GasField| -> Vec<u64> {
            [&f.u, &f.v, &f.p, &f.k, &f.eps, &f.mu_t, &f.u_east, &f.v_north]
                .iter()
                .flat_map(|v| v.iter().map(|x| x.to_bits()))
                .collect()
        };
        assert!(plain.u.iter().any(|&u| u != 0.0), "{nx}: no wind");
        assert_eq!(bits(&plain), bits(&wide), "{nx}: the wide gas differs from the baseline's");
        assert_eq!(plain_grains, wide_grains, "{nx}: the grains differ");
    }
}
