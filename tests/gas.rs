//! The gas phase and its coupling with the grains.

// Rows of the grid are walked by index, as the solver does.
#![allow(clippy::needless_range_loop)]

mod common;
use common::*;
use saltecs::components::scenario::GasModel;
use saltecs::components::{DVec2, GasField, GasParams, KAPPA};
use std::f64::consts::PI;

const RHO_F: f64 = 1.2;
const MU_F: f64 = 1.785e-5;

/// Di Felice drag on an isolated grain (alpha = 1), written out independently
/// of the engine: `F = (C_d0/8) pi d^2 rho |w| w`, `C_d0 = (0.63 + 4.8/sqrt(Re))^2`.
fn drag(w: DVec2) -> DVec2 {
    let s = w.length();
    if s == 0.0 {
        return DVec2::ZERO;
    }
    let re = RHO_F * D * s / MU_F;
    let cd = (0.63 + 4.8 / re.sqrt()).powi(2);
    cd / 8.0 * PI * D * D * RHO_F * s * w
}

fn gas_scene(model: GasModel, tau: f64) -> saltecs::components::scenario::Scenario {
    let mut s = base_scenario();
    s.physics.gas = model;
    s.gas.top_shear_stress_pa = tau;
    s
}

#[test]
fn terminal_speed_in_still_air_matches_the_di_felice_drag_law() {
    // The terminal speed solves m g = |F(w)|; bisect it here, then drop a grain.
    let m = mass();
    let g = 9.81;
    let (mut lo, mut hi) = (0.0, 20.0);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if drag(DVec2::new(0.0, mid)).y < m * g { lo = mid } else { hi = mid }
    }
    let wt = 0.5 * (lo + hi);
    assert!(wt > 1.5 && wt < 4.0, "terminal speed {wt} m/s for 0.33 mm sand");
    let mut s = gas_scene(GasModel::LogProfile, 0.0); // u* = 0: still air
    s.physics.gravity_m_s2 = g;
    s.domain.height_m = 12.0;
    s.time.substeps_per_gas_step = 100;
    let mut sim = sim(s, &[grain(0, 0.005, 11.9, 0.0, 0.0)], 1);
    // 2.5 s, eight relaxation times w_t / g.
    sim.advance(12_500);
    let v = sim.snapshot()[0].vel;
    assert!((-v.y / wt - 1.0).abs() < 1e-3, "fell at {} m/s, terminal speed {wt} m/s", -v.y);
    assert!(v.x.abs() < 1e-12);
}

#[test]
fn trajectory_in_the_log_wind_matches_an_independent_ode_integration() {
    // A grain launched at (1, 2) m/s from 2 mm into the paper's wind (u* = 3.5 m/s),
    // with Magnus force and fluid torque, for 0.08 s; the reference integrates
    // m dv/dt = m g + F_drag + F_Magnus, I dw/dt = T_f with RK4 at dt/10.
    let u_star = (14.7f64 / RHO_F).sqrt();
    let y0 = D / 30.0;
    let wind = |y: f64| if y > y0 { (u_star / KAPPA * (y / y0).ln(), -u_star / (KAPPA * y)) } else { (0.0, 0.0) };
    let m = mass();
    let inertia = m * D * D / 10.0;
    let deriv = |s: [f64; 5]| -> [f64; 5] {
        let (y, u, v, w) = (s[1], s[2], s[3], s[4]);
        let (uf, curl) = wind(y);
        let slip = DVec2::new(uf - u, -v);
        let a = PI / 8.0 * D.powi(3) * RHO_F * (0.5 * curl - w);
        let f = drag(slip) + DVec2::new(-a * slip.y, a * slip.x);
        let tq = PI * MU_F * D.powi(3) * (0.5 * curl - w);
        [u, v, f.x / m, f.y / m - 9.81, tq / inertia]
    };
    let mut st = [0.005, 0.002, 1.0, 2.0, 0.0];
    let h = DT / 10.0;
    let steps = (0.08 / h).round() as usize;
    for _ in 0..steps {
        let k1 = deriv(st);
        let add = |s: [f64; 5], k: [f64; 5], c: f64| std::array::from_fn::<f64, 5, _>(|i| s[i] + c * k[i]);
        let k2 = deriv(add(st, k1, 0.5 * h));
        let k3 = deriv(add(st, k2, 0.5 * h));
        let k4 = deriv(add(st, k3, h));
        st = std::array::from_fn(|i| st[i] + h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
    }
    let mut s = gas_scene(GasModel::LogProfile, 14.7);
    s.physics.gravity_m_s2 = 9.81;
    s.physics.magnus = true;
    s.physics.fluid_torque = true;
    s.domain = saltecs::components::scenario::Domain { width_m: 0.15, height_m: 0.35 };
    s.time.substeps_per_gas_step = 10;
    let mut sim = sim(s, &[grain(0, 0.005, 0.002, 1.0, 2.0)], 1);
    sim.advance(4000); // 0.08 s
    let g = sim.snapshot()[0];
    let x_engine = g.pos.x + 0.15 * ((st[0] - g.pos.x) / 0.15).round(); // unwrap the periodic x
    let travelled = ((st[0] - 0.005).powi(2) + (st[1] - 0.002).powi(2)).sqrt();
    let err = ((x_engine - st[0]).powi(2) + (g.pos.y - st[1]).powi(2)).sqrt();
    assert!(travelled > 0.1, "the grain went somewhere ({travelled} m)");
    assert!(
        err < 3e-3 * travelled,
        "position error {err} m over {travelled} m: engine ({x_engine}, {}) ode ({}, {})",
        g.pos.y,
        st[0],
        st[1]
    );
    let verr = (g.vel - DVec2::new(st[2], st[3])).length();
    assert!(verr < 3e-3 * DVec2::new(st[2], st[3]).length(), "velocity {:?} vs ({}, {})", g.vel, st[2], st[3]);
    assert!((g.omega - st[4]).abs() < 3e-3 * st[4].abs().max(1.0), "spin {} vs {}", g.omega, st[4]);
}

#[test]
fn fluid_torque_spins_a_grain_down_as_eq15() {
    // Still air: I dw/dt = -pi mu d^3 w, so w(t) = w0 exp(-pi mu d^3 t / I).
    let mut s = gas_scene(GasModel::LogProfile, 0.0);
    s.physics.fluid_torque = true;
    s.time.substeps_per_gas_step = 100;
    let mut g0 = grain(0, 0.005, 0.005, 0.0, 0.0);
    g0.omega = 1000.0;
    let mut sim = sim(s, &[g0], 1);
    sim.advance(500); // 0.1 s
    let w = sim.snapshot()[0].omega;
    let rate = PI * MU_F * D.powi(3) / (mass() * D * D / 10.0);
    let expect = 1000.0 * (-rate * sim.time_s()).exp();
    assert!((w / expect - 1.0).abs() < 1e-4, "omega {w} vs {expect} rad/s (time constant {} s)", 1.0 / rate);
}

/// An empty channel with the column model, started from a uniform 20 m/s wind
/// (not the answer). Without grains the particle step is irrelevant, so the
/// gas steps at dt_f = 1e-4 s: the approach to steady state takes seconds of
/// simulated time (its slowest mode has a time constant near 1.1 s).
fn empty_column(origin: &str) -> saltecs::sim::Simulation {
    let mut s = empty_channel_scene(GasModel::Column, 1e-4);
    s.gas.turbulence_origin = Some(ron::from_str(origin).unwrap());
    let mut sim = sim(s, &[], 1);
    sim.world.resource_mut::<GasField>().u.iter_mut().for_each(|u| *u = 20.0);
    sim
}

#[test]
fn log_law_column_empty_channel_reaches_the_log_law_with_constant_stress() {
    // Driven only by 14.7 Pa at the top, the column must settle to the log law:
    // u = (u*/kappa) ln(y/y0). Fitted over the cells from 5 dy to 0.8 H, kappa
    // within 2% of 0.4 and the intercept's y0 within 20% of d/30; the total
    // stress at every face within 1% of tau_top; and steady (no cell changes
    // by more than 1e-4 over the last 0.1 s of 10 s). With both closures (no
    // bed: the bed surface is the wall). The paper's (`Wall`) has its stress
    // written out here, `(mu + rho (kappa y)^2 |du/dy|) du/dy` at each face;
    // the bed-surface one takes the log law's own difference between cell
    // centres, so its face stress is the model's (`face_stress`).
    for origin in ["Wall", "BedSurface"] {
        let mut sim = empty_column(origin);
        sim.advance(99_000);
        let f = sim.world.resource::<GasField>().clone();
        sim.advance(1_000);
        let f2 = sim.world.resource::<GasField>().clone();
        let g = sim.world.resource::<GasParams>().clone();
        for j in 0..f.ny {
            assert!(
                (f.u[j] - f2.u[j]).abs() < 1e-4 * f.u[j].abs(),
                "{origin}: cell {j} still moving: {} -> {}",
                f.u[j],
                f2.u[j]
            );
        }
        let pts: Vec<(f64, f64)> = (0..f.ny)
            .map(|j| ((j as f64 + 0.5) * f.dy_m, f.u[j]))
            .filter(|&(y, _)| y > 5.0 * f.dy_m && y < 0.8 * 0.35)
            .map(|(y, u)| (y.ln(), u))
            .collect();
        let n = pts.len() as f64;
        let (mx, my) = (pts.iter().map(|p| p.0).sum::<f64>() / n, pts.iter().map(|p| p.1).sum::<f64>() / n);
        let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
            / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
        let kappa = g.u_star_m_s / slope;
        let y0_fit = (mx - my / slope).exp();
        println!("{origin}: kappa {kappa:.4}, y0 {:.3} d/30", y0_fit / (D / 30.0));
        assert!((kappa / KAPPA - 1.0).abs() < 0.02, "{origin}: fitted kappa {kappa}");
        assert!((y0_fit / (D / 30.0) - 1.0).abs() < 0.2, "{origin}: fitted y0 {y0_fit} vs {}", D / 30.0);
        let model = saltecs::systems::gas_column::face_stress(&g, &f2);
        for jf in 1..f.ny {
            let y = jf as f64 * f.dy_m;
            let dudy = (f2.u[jf] - f2.u[jf - 1]) / f.dy_m;
            let tau = match origin {
                "Wall" => (MU_F + RHO_F * (KAPPA * y).powi(2) * dudy.abs()) * dudy,
                _ => model[jf],
            };
            assert!((tau / 14.7 - 1.0).abs() < 0.01, "{origin}: stress {tau} Pa at y = {y} m");
        }
    }
}

#[test]
fn column_gas_field_loses_the_momentum_the_grains_gain_over_a_saltating_bed() {
    // Each phase's horizontal momentum measured on its own over 0.02 s of
    // saltation (1000 gas steps, from 0.1 s): the gas from its field (the
    // change of sum alpha rho u dV, the top and wall stresses), the grains
    // from their velocities less the wall's impulse. The column solves its
    // implicit step exactly (one tridiagonal solve), and its diffusion fluxes
    // cancel between neighbouring cells, so the two agree to round-off: 1e-9
    // of the exchange (measured: see the printed line). A drag left out of the
    // gas's equation, or with its sign flipped, misses by the whole exchange.
    // With both closures (the bed-surface one's wall function passes its
    // stress into the bed cell: a sink would show as the whole wall stress missing).
    check_momentum_budget("Column", 1e-9);
}

#[test]
fn a_gas_solved_beside_the_particles_gives_the_grains_its_loss_one_step_late() {
    // `gas.solve_beside_particles`: the grains feel the gas of the step
    // before, so the momentum the gas loses in a step (measured from its
    // field) reaches the grains (measured from their velocities) with the
    // gas velocity one step old. Over 1000 gas steps of saltation the two
    // then differ by more than the paper's order's round-off (1e-9, the test
    // above) but by little: measured 2.0e-4 and 1.7e-4 of the exchange with
    // the column gas (both closures, 0.02 s of the paper's gas steps in the
    // 4 cm box; the lag's error in the drag, beta (u^(n+1) - u^n), summed
    // over the steps, the grains getting slightly more than the gas lost).
    // The bound, 1e-3, is five times that; a gas left out of the exchange
    // or a lag of many steps would miss by far more.
    for origin in ["BedSurface", "Wall"] {
        let set = format!("gas.turbulence_origin={origin}");
        let extra = ["gas.solve_beside_particles=true", &set];
        let mut sim = saltating_quick("Column", &extra, 0.1);
        let b = momentum_budget(&mut sim, 1000);
        let miss = (b.gas_loss_n_s - b.grain_gain_n_s) / b.grain_gain_n_s;
        println!("lagged Column {origin}: {b:?}; relative mismatch {miss:.3e}");
        assert!(b.min_airborne >= 20, "{origin}: saltation ({b:?})");
        assert!(miss.abs() > 1e-9 && miss.abs() < 1e-3, "{origin}: mismatch {miss:.3e} ({b:?})");
    }
}

/// The gas solved beside the particle steps gives the same numbers on one
/// thread and on two (the two halves share no data), and not those of the
/// paper's order (the lag is real).
#[test]
fn a_gas_solved_beside_the_particles_is_the_same_on_one_thread_and_two() {
    let run = |threads: usize, lagged: bool| {
        let path = saltecs::scenario::resolve_path("quick");
        let sets = vec![format!("gas.solve_beside_particles={lagged}")];
        let scene = saltecs::scenario::load(&path, &sets).unwrap();
        let grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
        let mut sim = saltecs::sim::Simulation::new(&scene, &grains, threads).unwrap();
        sim.advance(200); // 0.004 s of SIMPLEC steps, the splash under way
        let f = sim.world.resource::<GasField>();
        let gas: Vec<u64> = f.u.iter().chain(&f.v).chain(&f.k).chain(&f.eps).map(|x| x.to_bits()).collect();
        let grains: Vec<u64> = sim
            .snapshot()
            .iter()
            .flat_map(|g| [g.pos.x, g.pos.y, g.vel.x, g.vel.y, g.omega])
            .map(f64::to_bits)
            .collect();
        (gas, grains)
    };
    let one = run(1, true);
    assert!(one == run(2, true), "lagged: one thread and two differ");
    assert!(one != run(1, false), "the lag changes nothing: is the gas still solved first?");
}

#[test]
fn implicit_drag_keeps_the_column_stable_inside_the_packed_bed() {
    // The 2000-grain quick bed under 14.7 Pa. The drag's stiffness in a bed
    // cell, S = beta_sum dt_f / (alpha rho), is measured: about 0.4 at the
    // paper's dt_f = 2e-5 s, and about 4 at dt_f = 2e-4 s (100 substeps), where
    // an explicit drag (stable only for S < 2) would diverge. At both the gas
    // stays finite, slower inside the bed than above it, and the grains stay
    // in the box.
    for (substeps, min_stiffness) in [(10u32, 0.1), (100, 2.0)] {
        let path = saltecs::scenario::resolve_path("quick");
        let sets = vec!["physics.gas=Column".to_string(), format!("time.substeps_per_gas_step={substeps}")];
        let scene = saltecs::scenario::load(&path, &sets).unwrap();
        let grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
        let mut sim = saltecs::sim::Simulation::new(&scene, &grains, 1).unwrap();
        sim.advance(10_000 / substeps as u64); // 0.02 s
        check_bed_gas(&mut sim, min_stiffness);
    }
}

fn check_bed_gas(sim: &mut saltecs::sim::Simulation, min_stiffness: f64) {
    let f = sim.world.resource::<GasField>().clone();
    let g = sim.world.resource::<GasParams>().clone();
    let dt_f = sim.world.resource::<saltecs::components::TimeSteps>().gas_step_s();
    let stiffness = f.drag_coef[0] * dt_f / (f.alpha[0] * g.rho_kg_m3);
    assert!(stiffness > min_stiffness, "drag stiffness in the bed cell {stiffness} (dt_f {dt_f})");
    assert!(f.u.iter().all(|u| u.is_finite() && u.abs() < 200.0), "{:?}", f.u);
    assert!(f.u[0].abs() < 0.2 * f.u[f.ny - 1], "bed {} vs top {}", f.u[0], f.u[f.ny - 1]);
    for gr in sim.snapshot() {
        assert!(gr.pos.y > 0.0 && gr.pos.y < 0.1 && gr.vel.is_finite(), "{gr:?}");
    }
}

#[test]
fn only_the_chosen_gas_model_is_scheduled() {
    let names = |model: GasModel, magnus: bool| {
        let mut s = gas_scene(model, 1.0);
        s.physics.magnus = magnus && model != GasModel::None;
        s.domain.height_m = 0.1;
        let mut sim = sim(s, &[grain(0, 0.005, 0.005, 0.0, 0.0)], 1);
        sim.scheduled_systems()
    };
    let none = names(GasModel::None, false);
    assert!(none.iter().any(|n| n.contains("contacts_and_kick")), "{none:?}");
    assert!(!none.iter().any(|n| n.contains("fluid") || n.contains("gas") || n.contains("couple")), "{none:?}");
    let log = names(GasModel::LogProfile, true);
    assert!(log.iter().any(|n| n.contains("log_profile_forces")), "{log:?}");
    assert!(!log.iter().any(|n| n.contains("couple") || n.contains("column")), "{log:?}");
    let col = names(GasModel::Column, false);
    for want in ["couple_prepare", "column_solve", "couple_finish"] {
        assert!(col.iter().any(|n| n.contains(want)), "{want} missing from {col:?}");
    }
    assert!(!col.iter().any(|n| n.contains("log_profile") || n.contains("simplec")), "{col:?}");
    let sk = names(GasModel::SimplecKEpsilon, true);
    for want in ["couple_prepare", "simplec_solve", "couple_finish"] {
        assert!(sk.iter().any(|n| n.contains(want)), "{want} missing from {sk:?}");
    }
    assert!(!sk.iter().any(|n| n.contains("column")), "{sk:?}");
}

/// Horizontal momentum above each plane of the stress profile [N s]: the
/// grains' (centres at or above it) and the column gas's (cells above it;
/// the planes lie on cell faces).
fn momentum_above(sim: &saltecs::sim::Simulation) -> (Vec<f64>, Vec<f64>) {
    let st = sim.world.resource::<saltecs::components::StressSums>();
    let s = sim.world.resource::<saltecs::components::GrainStore>();
    let f = sim.world.resource::<GasField>();
    let g = sim.world.resource::<GasParams>();
    let dv = f.cell_volume(g.depth_m);
    let planes: Vec<f64> = (0..st.planes).map(|b| st.plane_y_m(b)).collect();
    let grains = planes
        .iter()
        .map(|&y| (0..s.len()).filter(|&k| s.inv_mass[k] != 0.0 && s.pos[k].y >= y).map(|k| mass() * s.vel[k].x).sum())
        .collect();
    let gas = planes
        .iter()
        .map(|&y| {
            let j0 = (y / f.dy_m).round() as usize;
            (j0..f.ny).map(|j| f.alpha[j] * g.rho_kg_m3 * dv * f.u[j]).sum()
        })
        .collect();
    (grains, gas)
}

#[test]
fn column_fluid_and_grain_borne_stress_add_up_to_the_top_stress_above_the_bed() {
    // The quick scene with the column gas on 1 mm cells, its stress planes
    // every 2 mm on cell faces (1, 3, 5 ... mm). After 0.3 s of saltation,
    // over 0.6 s: at every plane above the bed surface the gas's mean shear
    // stress plus the grain-borne stress measured from the grains alone
    // (their momentum carried across the plane and their contacts across it)
    // is the top stress, within 2% of it (measured: 1.4% at worst, from the
    // contact forces sampled once per gas step and crossings counted per gas
    // step), once the change of the momentum stored above the plane (grains
    // and gas, measured at both ends) is counted. It is the balance's
    // unsteady form: a steady state makes the storage zero on average, but
    // this scene's column gas still gains momentum (storage up to 2.3 Pa,
    // 16% of tau_top, printed), and a window long enough for that to be
    // under 2% would take minutes. A drag missing from the gas's equation, a
    // mis-signed one, or a drag the grains feel but the gas does not, breaks
    // this at every height where grains fly.
    let mut sim = saltating_quick("Column", &["gas.ny=100", "output.profile_bin_m=0.002"], 0.3);
    let g = sim.world.resource::<GasParams>().clone();
    let area = 0.04 * g.depth_m;
    let s0 = sim.world.resource::<saltecs::components::StressSums>().clone();
    let (pg0, pf0) = momentum_above(&sim);
    let steps = 30_000;
    let mut bed = 0.0;
    for _ in 0..60 {
        sim.advance(steps / 60);
        bed = f64::max(bed, sim.world.resource::<saltecs::components::BedSurface>().y_m);
    }
    let s1 = sim.world.resource::<saltecs::components::StressSums>().clone();
    let (pg1, pf1) = momentum_above(&sim);
    let n = (s1.steps - s0.steps) as f64;
    let t = n * sim.world.resource::<saltecs::components::TimeSteps>().gas_step_s();
    let mut checked = 0;
    for b in 0..s1.planes {
        let y = s1.plane_y_m(b);
        let fluid = (s1.fluid_pa[b] - s0.fluid_pa[b]) / n;
        let grain =
            (s1.crossing_n_s[b] - s0.crossing_n_s[b]) / (t * area) + (s1.contact_n[b] - s0.contact_n[b]) / (n * area);
        let storage = (pg1[b] - pg0[b] + pf1[b] - pf0[b]) / (t * area);
        let sum = fluid + grain + storage;
        println!(
            "y {:.1} mm: fluid {fluid:.3} grain {grain:.3} storage {storage:.4} sum {sum:.3} Pa ({:+.2}%)",
            y * 1e3,
            100.0 * (sum / g.tau_top_pa - 1.0)
        );
        if y > bed && y < 0.095 {
            assert!(
                (sum / g.tau_top_pa - 1.0).abs() < 0.02,
                "y = {y} m: fluid {fluid} + grain {grain} + storage {storage} Pa"
            );
            checked += 1;
        }
    }
    assert!(checked > 30, "{checked} planes above the bed at {bed} m");
}

#[test]
fn column_gas_over_a_static_bed_is_a_rough_wall_log_law_from_the_bed_surface() {
    // The bed-surface closure, at u* = 0.1 to 3.5 m/s. Fitted over the cells
    // from 2 mm above the bed surface to 80 mm: kappa within 3% of the
    // column's 0.40, y0 within a factor 1.5 of d/30 (measured 1.01 d/30 at
    // u* = 3.5 up to 1.31 at 0.1: the closure's wall function is the rough
    // law at every grain Reynolds number u* d / nu, 2.2 to 77 here, and
    // only the viscosity of the faces above it adds a little at small u*;
    // the smooth-to-rough interpolation nu / (9 u*) + d/30 would be 2.5
    // d/30 at 0.1), the displacement z_d within one diameter of the measured
    // surface (measured -0.61 to -0.05 d), and the fluid shear stress at every
    // face above the bed within 2% of the top stress (measured 0.00%).
    let failed = static_bed_misses(GasModel::Column, 1e-3, KAPPA, saltecs::systems::gas_column::face_stress);
    assert!(failed.is_empty(), "{failed:#?}");
}

#[test]
fn column_gas_from_the_wall_makes_the_bed_a_roughness_as_tall_as_itself() {
    // The paper's literal closure (kappa y from the wall, through the bed),
    // kept as `turbulence_origin: Wall`: over the same static bed at u* = 0.6
    // m/s the wind is a log law whose roughness is of the bed's own height
    // (measured: see the printed line), far above d/30, which starves the
    // grains at real winds.
    let y0 = static_bed_wall_roughness(GasModel::Column, 1e-3);
    assert!(y0 > 10.0 * D / 30.0, "y0 {y0} m");
}
