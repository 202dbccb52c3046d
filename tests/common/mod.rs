//! Helpers shared by the integration tests: small scenes built in code and run
//! through the real schedules.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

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
