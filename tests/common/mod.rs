//! Helpers shared by the integration tests: small scenes built in code and run
//! through the real schedules.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

use saltecs::components::scenario::*;
use saltecs::components::{DVec2, GrainState};
use saltecs::scenario::{LoadedScenario, from_scenario};
use saltecs::sim::Simulation;

pub const D: f64 = 3.3e-4;
pub const R: f64 = 0.5 * D;
pub const RHO: f64 = 2650.0;
pub const K: f64 = 1500.0;
pub const ETA: f64 = 0.002;
pub const MU: f64 = 0.4;
pub const DT: f64 = 2e-6;

/// Grain mass [kg].
pub fn mass() -> f64 {
    RHO * std::f64::consts::PI * D.powi(3) / 6.0
}

/// The paper's grains and contact law in a small box, no gravity, one particle step per gas step.
pub fn base_scenario() -> Scenario {
    Scenario {
        version: SCENARIO_VERSION,
        name: "test".into(),
        domain: Domain { width_m: 0.01, height_m: 0.01 },
        grains: Grains {
            diameter_m: D,
            density_kg_m3: RHO,
            bed_count: 1,
            launched_count: 0,
            seed: 1,
            bed_csv: None,
            launch_height_m: 0.005,
            launch_velocity_m_s: (0.0, 0.0),
        },
        contact: ContactParams {
            stiffness_n_m: K,
            damping_n_s_m: Some(ETA),
            restitution: None,
            friction_coefficient: MU,
            tangential_damping_n_s_m: None,
            law: ContactLawKind::Linear,
            youngs_modulus_pa: None,
            poisson_ratio: None,
            reference_impact_speed_m_s: None,
        },
        bottom_wall: BottomWall::Smooth,
        top: TopBoundary::Reflective,
        time: TimeParams {
            particle_step_s: DT,
            substeps_per_gas_step: 1,
            duration_s: 1.0,
            allow_above_tsuji_limit: false,
        },
        physics: Physics { gravity_m_s2: 0.0, gas: GasModel::None, magnus: false, fluid_torque: false },
        neighbour: Neighbour::default(),
        gas: Gas::default(),
        // The 1 cm box holds only the lowest of the default probe heights.
        output: Output { probe_heights_m: vec![0.004], ..Output::new("out/test", 1.0) },
    }
}

pub fn load(s: Scenario) -> LoadedScenario {
    from_scenario(s, PathBuf::new(), &[]).expect("test scene is valid")
}

pub fn grain(id: u32, x: f64, y: f64, u: f64, v: f64) -> GrainState {
    GrainState { id, pos: DVec2::new(x, y), vel: DVec2::new(u, v), omega: 0.0, diameter_m: D, fixed: false }
}

pub fn sim(s: Scenario, grains: &[GrainState], threads: usize) -> Simulation {
    Simulation::new(&load(s), grains, threads).expect("simulation starts")
}

/// Runs gas steps until the grains have touched and separated again, plus a margin.
pub fn run_through_contact(sim: &mut Simulation, max_steps: usize) {
    let mut touched = false;
    for _ in 0..max_steps {
        sim.step();
        let stats = *sim.world.resource::<saltecs::components::StepStats>();
        let n = stats.pair_contacts + stats.wall_contacts;
        if n > 0 {
            touched = true;
        } else if touched {
            for _ in 0..5 {
                sim.step();
            }
            return;
        }
    }
    panic!("contact did not end within {max_steps} steps (touched: {touched})");
}

/// Restitution of a grain thrown at the wall with speed `v` [m/s], the first
/// surface gap being `gap_steps` particle steps of approach.
pub fn wall_restitution(dt: f64, v: f64, gap_steps: f64) -> f64 {
    let mut s = base_scenario();
    s.time.particle_step_s = dt;
    wall_restitution_in(s, v, gap_steps)
}

/// Restitution of a head-on pair closing at `v` [m/s].
pub fn pair_restitution(dt: f64, v: f64, gap_steps: f64) -> f64 {
    let mut s = base_scenario();
    s.time.particle_step_s = dt;
    pair_restitution_in(s, v, gap_steps)
}

/// Steps a collision may take before `run_through_contact` gives up: 200
/// paper steps' worth of the scene's contact time.
fn contact_step_budget(s: &Scenario) -> usize {
    let d = s.grains.diameter_m;
    let m = s.grains.density_kg_m3 * std::f64::consts::PI * d.powi(3) / 6.0;
    let t_contact = std::f64::consts::PI * (m / s.contact.stiffness_n_m).sqrt();
    (200.0 * t_contact / (9.06 * s.time.particle_step_s)).max(200.0) as usize
}

/// [`wall_restitution`] in any scene (its grain diameter, contact law and step),
/// the grain thrown down in the middle of the box.
pub fn wall_restitution_in(s: Scenario, v: f64, gap_steps: f64) -> f64 {
    let (d, dt) = (s.grains.diameter_m, s.time.particle_step_s);
    let x = 0.5 * s.domain.width_m;
    let y = 0.5 * d + v * dt * gap_steps;
    let budget = contact_step_budget(&s);
    let mut g = grain(0, x, y, 0.0, -v);
    g.diameter_m = d;
    let mut sim = sim(s, &[g], 1);
    run_through_contact(&mut sim, budget);
    let out = sim.snapshot()[0];
    assert!(out.pos.is_finite() && out.vel.is_finite(), "{out:?}");
    out.vel.y / v
}

/// [`pair_restitution`] in any scene (its grain diameter, contact law and
/// step), the pair centred in the box.
pub fn pair_restitution_in(s: Scenario, v: f64, gap_steps: f64) -> f64 {
    let (d, dt) = (s.grains.diameter_m, s.time.particle_step_s);
    let (xc, yc) = (0.5 * s.domain.width_m, 0.5 * s.domain.height_m);
    let gap = v * dt * gap_steps;
    let (x1, x2) = (xc - 0.5 * d - 0.5 * gap, xc + 0.5 * d + 0.5 * gap);
    let budget = contact_step_budget(&s);
    let mut a = grain(0, x1, yc, 0.5 * v, 0.0);
    let mut b = grain(1, x2, yc, -0.5 * v, 0.0);
    a.diameter_m = d;
    b.diameter_m = d;
    let mut sim = sim(s, &[a, b], 1);
    run_through_contact(&mut sim, budget);
    let g = sim.snapshot();
    assert!(g.iter().all(|g| g.pos.is_finite() && g.vel.is_finite()), "{g:?}");
    (g[1].vel.x - g[0].vel.x) / v
}

/// The paper's empty 0.15 m x 0.35 m channel under 14.7 Pa with a gridded gas
/// model and no grains. Without grains the particle step is irrelevant, so
/// the gas steps at `gas_step_s` (one particle step per gas step, above the
/// Eq. 19 limit on purpose).
pub fn empty_channel_scene(model: GasModel, gas_step_s: f64) -> Scenario {
    let mut s = base_scenario();
    s.physics.gas = model;
    s.gas.top_shear_stress_pa = 14.7;
    s.grains.bed_count = 0;
    s.domain = Domain { width_m: 0.15, height_m: 0.35 };
    s.time.particle_step_s = gas_step_s;
    s.time.allow_above_tsuji_limit = true;
    s.time.substeps_per_gas_step = 1;
    s
}

/// Every row of a table folder, its finished parts (`part-*.parquet`) in order.
pub fn read_table_parts(dir: &Path) -> Vec<saltecs::arrow::array::RecordBatch> {
    let mut parts: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_str().unwrap().starts_with("part-"))
        .collect();
    parts.sort();
    parts
        .iter()
        .flat_map(|p| {
            let f = std::fs::File::open(p).unwrap();
            parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f)
                .unwrap_or_else(|e| panic!("{} unreadable: {e}", p.display()))
                .build()
                .unwrap()
                .map(|b| b.unwrap())
        })
        .collect()
}

/// A Float64 column of every batch, in order.
pub fn f64s(batches: &[saltecs::arrow::array::RecordBatch], col: &str) -> Vec<f64> {
    use saltecs::arrow::array::AsArray;
    batches
        .iter()
        .flat_map(|b| {
            b.column_by_name(col).unwrap().as_primitive::<saltecs::arrow::datatypes::Float64Type>().values().to_vec()
        })
        .collect()
}

/// The horizontal momentum budget of a coupled run, each phase measured on
/// its own [N s], summed over a window of gas steps.
#[derive(Clone, Copy, Debug, Default)]
pub struct MomentumBudget {
    /// What the gas lost to the grains, from the field alone: the impulse of
    /// the top stress, of the wall stress and (SIMPLEC) of the pressure on
    /// the gas, less the change of the field's own momentum.
    pub gas_loss_n_s: f64,
    /// What the grains gained from the gas, from the grains alone: the change
    /// of their momentum (from their velocities), less the wall's impulse.
    pub grain_gain_n_s: f64,
    /// The parts of `gas_loss_n_s`: the top stress's impulse, the wall stress's
    /// (taken from the gas), the pressure's, and the field's momentum change.
    pub top_n_s: f64,
    pub gas_wall_n_s: f64,
    pub pressure_n_s: f64,
    pub field_change_n_s: f64,
    /// The bottom wall's impulse on the grains (`WallLedger`).
    pub grain_wall_n_s: f64,
    /// Fewest grains more than 5 d above the bed surface at any gas step of the window.
    pub min_airborne: usize,
}

/// The grains' horizontal momentum in the velocity-Verlet sense, `sum m (u +
/// F_x dt_p / 2m)`: with the last step's force `F` (contacts, wall, fluid),
/// its change over any number of particle steps is exactly `dt_p` times the
/// sum of the forces of those steps, where `sum m u` alone would carry the
/// half kick of the window's first and last step. Fixed grains carry none.
fn grain_momentum_x(sim: &Simulation, dt_p: f64) -> f64 {
    let s = sim.world.resource::<saltecs::components::GrainStore>();
    (0..s.len()).filter(|&k| s.inv_mass[k] != 0.0).map(|k| mass() * s.vel[k].x + 0.5 * dt_p * s.force[k].x).sum()
}

/// Runs `steps` gas steps of a coupled scene with a gridded gas (the grains
/// of diameter [`D`] and density [`RHO`]) and measures its horizontal
/// momentum budget. The field's momentum is the model's own discrete one:
/// each gas step changes it by `sum alpha^(n+1) rho dV (u^(n+1) - u^n)` (both
/// gridded models write the transient term with the new gas fraction).
pub fn momentum_budget(sim: &mut Simulation, steps: usize) -> MomentumBudget {
    use saltecs::components::{BedSurface, GasField, GasParams, WallLedger};
    let g = sim.world.resource::<GasParams>().clone();
    let steps_of = *sim.world.resource::<saltecs::components::TimeSteps>();
    let (dt_p, dt_f) = (steps_of.particle_step_s, steps_of.gas_step_s());
    let mut b = MomentumBudget { min_airborne: usize::MAX, ..Default::default() };
    let p0 = grain_momentum_x(sim, dt_p);
    let w0 = sim.world.resource::<WallLedger>().impulse_n_s.x;
    for _ in 0..steps {
        let before = sim.world.resource::<GasField>().clone();
        sim.step();
        let f = sim.world.resource::<GasField>();
        let (nx, ny) = (f.nx, f.ny);
        let dv = f.cell_volume(g.depth_m);
        let width = f.dx_m * nx as f64;
        b.field_change_n_s += (0..nx * ny).map(|c| f.alpha[c] * g.rho_kg_m3 * dv * (f.u[c] - before.u[c])).sum::<f64>();
        b.top_n_s += g.tau_top_pa * width * g.depth_m * dt_f;
        // The wall stress on the first row of cells, as each model writes it
        // (implicit in u, its coefficient from the values the step started from).
        let wall: f64 = match g.model {
            GasModel::Column => {
                let ln = (0.5 * f.dy_m / g.y0_m).ln().max(1.0);
                f.alpha[0]
                    * g.rho_kg_m3
                    * (saltecs::components::KAPPA / ln).powi(2)
                    * before.u[0].abs()
                    * f.u[0]
                    * width
            }
            // The 2D model's own stress at its bottom face (zero when its wall
            // functions act at the bed surface instead), from the new field.
            _ => saltecs::systems::gas_simplec::face_stress(&g, f)[0] * width,
        };
        b.gas_wall_n_s += wall * g.depth_m * dt_f;
        // The pressure's force on the gas, -alpha dp/dx dV summed (central
        // differences, periodic in x, as the momentum equation has it); it is
        // not zero where alpha varies along x, and the model gives the grains no
        // reaction to it (Eqs. 11-12 have none).
        if g.model == GasModel::SimplecKEpsilon {
            let px: f64 = (0..nx * ny)
                .map(|c| {
                    let (i, j) = (c % nx, c / nx);
                    let (e, w) = (j * nx + (i + 1) % nx, j * nx + (i + nx - 1) % nx);
                    -f.alpha[c] * 0.5 * (f.p[e] - f.p[w]) * f.dy_m
                })
                .sum();
            b.pressure_n_s += px * g.depth_m * dt_f;
        }
        let bed = sim.world.resource::<BedSurface>().y_m;
        let s = sim.world.resource::<saltecs::components::GrainStore>();
        b.min_airborne = b.min_airborne.min(s.pos.iter().filter(|p| p.y > bed + 5.0 * D).count());
    }
    b.gas_loss_n_s = b.top_n_s - b.gas_wall_n_s + b.pressure_n_s - b.field_change_n_s;
    b.grain_wall_n_s = sim.world.resource::<WallLedger>().impulse_n_s.x - w0;
    b.grain_gain_n_s = grain_momentum_x(sim, dt_p) - p0 - b.grain_wall_n_s;
    b
}

/// The quick scene (2030 grains, the paper's 14.7 Pa) with `model` and
/// extra `--set`s, measuring its stress profile, after `spinup_s` of saltation.
pub fn saltating_quick(model: &str, extra: &[&str], spinup_s: f64) -> saltecs::sim::Simulation {
    let path = saltecs::scenario::resolve_path("quick");
    let sets: Vec<String> =
        [format!("physics.gas={model}")].into_iter().chain(extra.iter().map(|s| s.to_string())).collect();
    let scene = saltecs::scenario::load(&path, &sets).unwrap();
    let grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
    let mut sim = saltecs::sim::Simulation::new(&scene, &grains, 1).unwrap();
    sim.enable_stress_profile(&scene.scenario);
    let dt_f = scene.scenario.time.particle_step_s * scene.scenario.time.substeps_per_gas_step as f64;
    sim.advance((spinup_s / dt_f).round() as u64);
    sim
}

/// A bed that cannot move under a gridded gas at friction velocity `u_star`:
/// `rows` rows of the generated lattice (1.02 d apart, so no contacts) in a 1 cm x
/// 10 cm box on 1 mm rows of cells (2 mm wide for SIMPLEC), no gravity, and
/// inverse masses of 1e-30 /kg set after the start (the drag still acts on
/// them, so the bed slows the gas, but nothing it does moves them). The gas
/// starts uniform at 10 u* (not the answer) and steps at `dt_f` for 40 times
/// the channel's turnover time H / (kappa u*). Returns the gas and the
/// measured bed surface [m].
pub fn static_bed(
    rows: u32,
    model: GasModel,
    u_star: f64,
    origin: &str,
    dt_f: f64,
) -> (saltecs::components::GasParams, saltecs::components::GasField, f64) {
    use saltecs::components::{GasField, GasParams, GrainStore, KAPPA};
    let mut s = base_scenario();
    s.domain = saltecs::components::scenario::Domain { width_m: 0.01, height_m: 0.1 };
    s.grains.bed_count = rows * (0.01 / (1.02 * D)).floor() as u32;
    s.physics.gas = model;
    s.gas.nx = 5;
    s.gas.ny = 100;
    s.gas.top_shear_stress_pa = 1.2 * u_star * u_star;
    s.gas.solver.outer_iterations = 4;
    s.gas.solver.momentum_sweeps = 8;
    s.gas.turbulence_origin = Some(ron::from_str(origin).unwrap());
    s.time.particle_step_s = dt_f;
    s.time.allow_above_tsuji_limit = true;
    s.output.probe_heights_m = vec![0.004];
    let grains = saltecs::init::initial_state(&s, std::path::Path::new(".")).unwrap();
    let mut sim = sim(s, &grains, 1);
    {
        let mut st = sim.world.resource_mut::<GrainStore>();
        st.inv_mass.iter_mut().for_each(|m| *m = 1e-30);
        st.inv_inertia.iter_mut().for_each(|m| *m = 1e-30);
    }
    sim.world.resource_mut::<GasField>().u.iter_mut().for_each(|u| *u = 10.0 * u_star);
    let steps = (40.0 * 0.1 / (KAPPA * u_star) / dt_f).ceil() as u64;
    sim.advance(steps);
    let f = sim.world.resource::<GasField>().clone();
    sim.advance(steps / 100);
    let f2 = sim.world.resource::<GasField>().clone();
    let top = f.u[f.u.len() - 1];
    for j in 0..f.u.len() {
        assert!((f.u[j] - f2.u[j]).abs() < 1e-4 * top, "u* {u_star}: cell {j} still moving: {} -> {}", f.u[j], f2.u[j]);
    }
    let bed = saltecs::systems::measure::measure_bed(
        sim.world.resource::<GrainStore>(),
        sim.world.resource::<saltecs::components::DemParams>(),
        0.0,
    );
    (sim.world.resource::<GasParams>().clone(), f2, bed.y_m)
}

/// The mean of u along row `j` of a gas field [m/s].
pub fn row_mean_u(f: &saltecs::components::GasField, j: usize) -> f64 {
    f.u[j * f.nx..(j + 1) * f.nx].iter().sum::<f64>() / f.nx as f64
}

/// Least-squares fit of `u = (u*/kappa) ln((y - z_d)/y0)` to the cells
/// between `lo` and `hi` [m]: the displacement z_d by a search over a grid
/// of d/100 (each a straight-line fit in ln(y - z_d)), then kappa and y0.
/// Returns (kappa, y0, z_d, rms residual / u at hi).
pub fn fit_log_law(
    f: &saltecs::components::GasField,
    u_star: f64,
    lo: f64,
    hi: f64,
    zd_range: (f64, f64),
) -> (f64, f64, f64, f64) {
    let cells: Vec<(f64, f64)> =
        (0..f.ny).map(|j| ((j as f64 + 0.5) * f.dy_m, row_mean_u(f, j))).filter(|&(y, _)| y > lo && y < hi).collect();
    let mut best = (f64::INFINITY, 0.0, 0.0, 0.0);
    let n_zd = ((zd_range.1 - zd_range.0) / (D / 100.0)).ceil() as usize;
    for k in 0..=n_zd {
        let zd = zd_range.0 + k as f64 * D / 100.0;
        let pts: Vec<(f64, f64)> = cells.iter().map(|&(y, u)| ((y - zd).ln(), u)).collect();
        let n = pts.len() as f64;
        let (mx, my) = (pts.iter().map(|p| p.0).sum::<f64>() / n, pts.iter().map(|p| p.1).sum::<f64>() / n);
        let slope = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>()
            / pts.iter().map(|p| (p.0 - mx).powi(2)).sum::<f64>();
        let icpt = my - slope * mx;
        let rss = pts.iter().map(|p| (p.1 - icpt - slope * p.0).powi(2)).sum::<f64>();
        if rss < best.0 {
            best = (rss, slope, icpt, zd);
        }
    }
    let (rss, slope, icpt, zd) = best;
    let top = cells.last().unwrap().1;
    (u_star / slope, (-icpt / slope).exp(), zd, (rss / cells.len() as f64).sqrt() / top)
}

/// Over a [`static_bed`] of `model` with the bed-surface closure at u* = 0.1,
/// 0.3, 0.6, 1.5 and 3.5 m/s, on beds of 9 to 13 rows (their surfaces 2.6 to
/// 3.8 mm, at five places within the 1 mm cells: the closure's wall must not
/// depend on where in a cell the surface lies), the fit of [`fit_log_law`] over the cells from
/// 2 mm above the bed surface to 80 mm and the worst fluid stress at a face
/// more than d above it (from `face_stress`, the model's own), each printed.
/// Returns the lines that miss: kappa more than 3% off `kappa_model`, y0 off
/// d/30 by more than a factor 1.5, the displacement more than one diameter
/// from the measured surface, or a stress more than 2% off the top stress.
pub fn static_bed_misses(
    model: GasModel,
    dt_f: f64,
    kappa_model: f64,
    face_stress: fn(&saltecs::components::GasParams, &saltecs::components::GasField) -> Vec<f64>,
) -> Vec<String> {
    let mut failed = Vec::new();
    for (u_star, rows) in [(0.1, 9), (0.3, 10), (0.6, 11), (1.5, 12), (3.5, 13)] {
        let (g, f, bed) = static_bed(rows, model, u_star, "BedSurface", dt_f);
        let (kappa, y0, zd, rms) = fit_log_law(&f, u_star, bed + 2e-3, 0.08, (bed - 3.0 * D, bed + 3.0 * D));
        let stress = face_stress(&g, &f);
        let worst = (1..f.ny)
            .filter(|&jf| jf as f64 * f.dy_m > bed + D)
            .map(|jf| (stress[jf] / g.tau_top_pa - 1.0).abs())
            .fold(0.0, f64::max);
        let y0_d30 = y0 / (D / 30.0);
        let line = format!(
            "u* {u_star}: kappa {kappa:.4}, y0 {y0_d30:.3} d/30, z_d - surface {:+.3} d (surface {:.3} mm), rms {rms:.1e}, stress off by {:.2}%",
            (zd - bed) / D,
            bed * 1e3,
            worst * 100.0
        );
        println!("{line}");
        let ok = (kappa / kappa_model - 1.0).abs() < 0.03
            && y0_d30 < 1.5
            && y0_d30 > 1.0 / 1.5
            && (zd - bed).abs() < D
            && worst < 0.02;
        if !ok {
            failed.push(line);
        }
    }
    failed
}

/// The [`static_bed`] wind of `model` at u* = 0.6 m/s with the paper's
/// closure (`Wall`), fitted as [`static_bed_misses`] does, with the
/// displacement free from the wall up: its roughness length [m] (printed).
pub fn static_bed_wall_roughness(model: GasModel, dt_f: f64) -> f64 {
    let (_, f, bed) = static_bed(10, model, 0.6, "Wall", dt_f);
    let (kappa, y0, zd, rms) = fit_log_law(&f, 0.6, bed + 2e-3, 0.08, (0.0, bed + 3.0 * D));
    println!(
        "Wall: kappa {kappa:.4} y0 {y0:.3e} m = {:.1} d/30, z_d {:.3} mm, surface {:.3} mm, rms {rms:.1e}",
        y0 / (D / 30.0),
        zd * 1e3,
        bed * 1e3
    );
    y0
}

/// The momentum budget of `model` over 1000 gas steps of [`saltating_quick`]
/// (Magnus and fluid torque on, from 0.1 s) with each closure, checked: still
/// saltating (at least 20 grains 5 d above the bed at every step), the grains
/// taking more than a tenth of the top stress's impulse, and the gas's loss
/// equal to the grains' gain within `tolerance` of it (each budget printed).
pub fn check_momentum_budget(model: &str, tolerance: f64) {
    check_momentum_budget_with(model, &[], 1000, tolerance);
}

/// [`check_momentum_budget`] with `extra` scenario settings, over `gas_steps` gas steps.
pub fn check_momentum_budget_with(model: &str, extra: &[&str], gas_steps: usize, tolerance: f64) {
    for origin in ["BedSurface", "Wall"] {
        let set = format!("gas.turbulence_origin={origin}");
        let sets: Vec<&str> = ["physics.magnus=true", "physics.fluid_torque=true", &set]
            .into_iter()
            .chain(extra.iter().copied())
            .collect();
        let mut sim = saltating_quick(model, &sets, 0.1);
        let b = momentum_budget(&mut sim, gas_steps);
        let miss = (b.gas_loss_n_s - b.grain_gain_n_s) / b.grain_gain_n_s;
        println!("{model} {origin}: {b:?}; relative mismatch {miss:.3e}");
        assert!(b.min_airborne >= 20, "{model} {origin}: saltation: at least 20 grains 5 d above the bed ({b:?})");
        assert!(b.grain_gain_n_s > 0.1 * b.top_n_s, "{model} {origin}: {b:?}");
        assert!(miss.abs() < tolerance, "{model} {origin}: mismatch {miss:.3e} ({b:?})");
    }
}

/// Steps a grain sliding on the wall without spin (started at `u0` [m/s]) for
/// 1.5 times its sliding time `2/7 u0 / (mu g)`, one sample per gas step of
/// `gas_step_s` [s], and checks what a sphere (I = m d^2 / 10) does: it
/// decelerates at mu g (least-squares slope over the middle 80% of the
/// slide, within 1%), then rolls at 5/7 u0 (the last 20%, within 0.5%) with
/// no slip (|u + omega r| < 1e-3 u0).
pub fn assert_slides_then_rolls(sim: &mut Simulation, u0: f64, g_acc: f64, gas_step_s: f64) {
    let slide_time = 2.0 / 7.0 * u0 / (MU * g_acc);
    let steps = ((1.5 * slide_time) / gas_step_s) as usize;
    let mut samples = Vec::new();
    for _ in 0..steps {
        sim.step();
        let st = sim.snapshot()[0];
        samples.push((sim.time_s(), st.vel.x, st.omega));
    }
    let pts: Vec<(f64, f64)> =
        samples.iter().filter(|s| s.0 > 0.1 * slide_time && s.0 < 0.9 * slide_time).map(|s| (s.0, s.1)).collect();
    let n = pts.len() as f64;
    let (mt, mu_) = (pts.iter().map(|p| p.0).sum::<f64>() / n, pts.iter().map(|p| p.1).sum::<f64>() / n);
    let slope =
        pts.iter().map(|p| (p.0 - mt) * (p.1 - mu_)).sum::<f64>() / pts.iter().map(|p| (p.0 - mt).powi(2)).sum::<f64>();
    assert!((-slope / (MU * g_acc) - 1.0).abs() < 0.01, "deceleration {} vs mu g = {}", -slope, MU * g_acc);
    let tail: Vec<_> = samples.iter().filter(|s| s.0 > 1.2 * slide_time).collect();
    let u_end = tail.iter().map(|s| s.1).sum::<f64>() / tail.len() as f64;
    assert!((u_end / (5.0 / 7.0 * u0) - 1.0).abs() < 0.005, "final speed {u_end}, 5/7 u0 = {}", 5.0 / 7.0 * u0);
    for s in &tail {
        assert!((s.1 + s.2 * R).abs() < 1e-3 * u0, "still slipping at t = {}: u = {}, omega r = {}", s.0, s.1, s.2 * R);
    }
}

/// After a slow oblique impact at tangential speed `vt` [m/s] whose contact
/// point sticks: the grain spins forward-rolling, leaves with a contact-point
/// slip under 30% of `vt`, has lost less than half of `vt`, and its angular
/// impulse is r times its tangential one (`d omega = 2.5 dv_t / r`).
pub fn assert_stuck_and_spun(g: &GrainState, vt: f64) {
    assert!(g.omega < 0.0, "grain spins forward-rolling (clockwise): omega = {}", g.omega);
    let slip = g.vel.x + g.omega * R;
    assert!(slip.abs() < 0.3 * vt, "contact-point slip {slip} m/s after a sticking impact");
    let dvt = vt - g.vel.x;
    assert!(dvt > 0.0 && dvt < 0.5 * vt, "tangential speed lost {dvt} m/s");
    assert!((-g.omega * R / (2.5 * dvt) - 1.0).abs() < 1e-9, "angular impulse is r times the tangential impulse");
}

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `cmd`, panicking with `what` and the command's output unless it succeeds.
pub fn run(cmd: &mut Command, what: &str) -> std::process::Output {
    let o = cmd.output().unwrap_or_else(|e| panic!("{what}: cannot start {cmd:?}: {e}"));
    if !o.status.success() {
        panic!(
            "{what}: {cmd:?} failed ({})\n--- stdout\n{}\n--- stderr\n{}",
            o.status,
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
    }
    o
}

/// The venv's interpreter, made (and the requirements installed) if needed.
/// The requirements it was last installed with are kept beside it, so that a
/// later run needs no network unless they change.
pub fn venv_python(venv: &Path) -> PathBuf {
    let python = venv.join("bin/python");
    let reqs_path = root().join("tests/python/requirements.txt");
    let reqs = std::fs::read_to_string(&reqs_path).unwrap();
    let stamp = venv.join("saltecs-requirements.txt");
    if python.exists() && std::fs::read_to_string(&stamp).is_ok_and(|s| s == reqs) {
        return python;
    }
    if !python.exists() {
        let found = Command::new("python3").arg("--version").output();
        assert!(
            found.is_ok_and(|o| o.status.success()),
            "python3 not found: the output tests (tests/python) need Python >= 3.11 with its venv module"
        );
        run(
            Command::new("python3").arg("-m").arg("venv").arg(venv),
            "making the venv for tests/python (Debian/Ubuntu: apt install python3-venv)",
        );
    }
    run(
        Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-r"])
            .arg(&reqs_path),
        "installing tests/python/requirements.txt (the first run needs the package index)",
    );
    std::fs::write(&stamp, reqs).unwrap();
    python
}
