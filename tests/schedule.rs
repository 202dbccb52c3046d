//! Model only what a scene requires (issue 6 §4): the systems a scene
//! schedules, and nothing of the physics it leaves out.
//!
//! With a gridded gas the Magnus force and the fluid torque are systems of
//! their own (`magnus_prepare`, `fluid_torque_finish`), scheduled only when
//! `physics.magnus` / `physics.fluid_torque` are on; the tests also check what
//! is computed when they are off: nothing. (Under `LogProfile` both are
//! switches inside the one per-grain force system.)

mod common;

use common::*;
use saltecs::components::scenario::*;
use saltecs::components::*;
use saltecs::scenario::{LoadedScenario, load as load_file, resolve_path};
use saltecs::sim::Simulation;
use saltecs::systems::fluid::DragLinearisation;

/// The particle step and the rest of the gas step of every scene.
const CORE: [&str; 10] = [
    "kick_drift",
    "rebuild_neighbours",
    "pair_contacts",
    "sum_pair_forces",
    "wall_contacts",
    "kick",
    "write_back",
    "apply_deferred",
    "measure_bed_surface",
    "advance_sample_clock",
];

/// Names of the scheduled systems without their module paths.
fn names(sim: &mut Simulation) -> Vec<String> {
    sim.scheduled_systems().iter().map(|n| n.rsplit("::").next().unwrap().to_string()).collect()
}

/// What the core runs from its pair contacts to the next particle step, as
/// four systems when a feature's system runs between them.
const CONTACTS_AND_KICK: [&str; 4] = ["pair_contacts", "sum_pair_forces", "wall_contacts", "kick"];

/// The core list with each `(after, extra)` system inserted after `after`, in
/// the order given, and the gas solve `gas` in front. Nothing inserted
/// after the wall contacts: the pair sums, the wall and the kick are one
/// system (`Core::Fused`).
fn expected(gas: &[&str], inserts: &[(&str, &str)]) -> Vec<String> {
    let fused = !inserts.iter().any(|(after, _)| *after == "wall_contacts");
    let mut v: Vec<String> = gas.iter().map(|s| s.to_string()).collect();
    for c in CORE {
        if fused && CONTACTS_AND_KICK.contains(&c) {
            if c == CONTACTS_AND_KICK[0] {
                v.push("contacts_and_kick".to_string());
            }
            continue;
        }
        v.push(c.to_string());
        for (after, extra) in inserts {
            if *after == c {
                v.push(extra.to_string());
            }
        }
    }
    v
}

/// No system of a left-out feature: no name containing any of `words`.
fn assert_absent(list: &[String], words: &[&str], what: &str) {
    for w in words {
        assert!(!list.iter().any(|n| n.contains(w)), "{what}: `{w}` scheduled in {list:?}");
    }
}

fn build(scene: &LoadedScenario) -> Simulation {
    let grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
    Simulation::new(scene, &grains, 1).unwrap()
}

/// A small bed under the column gas (or none), with two grains spinning in the wind.
fn small_scene(model: GasModel, magnus: bool) -> (LoadedScenario, Vec<GrainState>) {
    let mut s = base_scenario();
    s.physics.gravity_m_s2 = 9.81;
    s.physics.gas = model;
    s.physics.magnus = magnus;
    s.gas.ny = 25;
    s.grains.bed_count = 60;
    let l = load(s);
    let mut grains = saltecs::init::initial_state(&l.scenario, &l.base_dir).unwrap();
    for (k, y) in [(0usize, 0.006), (1, 0.008)] {
        grains[k].pos = DVec2::new(0.002 + 0.004 * k as f64, y);
        grains[k].omega = 300.0;
    }
    (l, grains)
}

#[test]
fn a_scene_without_gas_schedules_no_gas_coupling_or_drag() {
    let (l, grains) = small_scene(GasModel::None, false);
    let mut sim = Simulation::new(&l, &grains, 1).unwrap();
    let list = names(&mut sim);
    assert_eq!(list, expected(&[], &[]), "no gas");
    assert_absent(
        &list,
        &["gas", "couple", "fluid", "drag", "magnus", "column", "simplec", "log_profile", "rough"],
        "no gas",
    );
    // No gas resources either.
    assert!(sim.world.get_resource::<GasField>().is_none() && sim.world.get_resource::<GasParams>().is_none());
    assert!(sim.world.get_resource::<DragLinearisation>().is_none());
}

#[test]
fn the_column_gas_without_magnus_schedules_its_solve_and_coupling_and_computes_no_magnus_force() {
    let (l, grains) = small_scene(GasModel::Column, false);
    let mut sim = Simulation::new(&l, &grains, 1).unwrap();
    let list = names(&mut sim);
    // The column's default closure follows the bed surface, measured before the coupling.
    assert_eq!(
        list,
        expected(&["follow_bed_surface", "couple_prepare", "column_solve", "couple_finish"], &[]),
        "column gas"
    );
    assert_absent(&list, &["magnus", "simplec", "log_profile", "rough"], "column gas");
    // One gas step: the spinning grains in the wind get drag and no Magnus force.
    sim.step();
    let lin = sim.world.resource::<DragLinearisation>();
    assert!(lin.beta.iter().all(|b| *b > 0.0), "drag on every grain");
    assert!(lin.magnus.iter().all(|m| *m == DVec2::ZERO), "Magnus force computed although off");
    assert!(sim.world.resource::<GasField>().magnus_reaction.iter().all(|m| *m == DVec2::ZERO));
    // The same scene with the switch on schedules and computes it (so the checks above can fail).
    let (l, grains) = small_scene(GasModel::Column, true);
    let mut on = Simulation::new(&l, &grains, 1).unwrap();
    assert_eq!(
        names(&mut on),
        expected(&["follow_bed_surface", "couple_prepare", "magnus_prepare", "column_solve", "couple_finish"], &[]),
        "column gas with Magnus"
    );
    on.step();
    let lin = on.world.resource::<DragLinearisation>();
    assert!(lin.magnus.iter().filter(|m| m.length() > 0.0).count() >= 2, "{:?}", &lin.magnus[..2]);
}

#[test]
fn the_log_profile_schedules_only_its_per_grain_forces() {
    let (l, grains) = small_scene(GasModel::LogProfile, false);
    let mut sim = Simulation::new(&l, &grains, 1).unwrap();
    let list = names(&mut sim);
    assert_eq!(list, expected(&[], &[("wall_contacts", "log_profile_forces")]), "log profile");
    assert_absent(&list, &["couple", "solve", "rough"], "log profile");
    assert!(sim.world.get_resource::<GasField>().is_none(), "a prescribed wind has no grid");
}

#[test]
fn the_papers_case3_schedules_simplec_and_coupling_with_magnus_and_no_rough_wall() {
    // Built, not run: 8030 grains and the 75 x 125 grid (tens of milliseconds).
    let scene = load_file(&resolve_path("case3"), &[]).unwrap();
    let s = &scene.scenario;
    assert_eq!((s.physics.gas, s.physics.magnus, s.bottom_wall), (GasModel::SimplecKEpsilon, true, BottomWall::Smooth));
    let mut sim = build(&scene);
    assert_eq!(sim.n_grains, 8030);
    let list = names(&mut sim);
    assert_eq!(
        list,
        expected(&["follow_bed_surface", "couple_prepare", "magnus_prepare", "simplec_solve", "couple_finish"], &[]),
        "case 3"
    );
    assert_absent(&list, &["column", "log_profile", "rough", "torque"], "case 3");
    // The paper's closure from the wall does not follow the bed surface.
    let wall = load_file(&resolve_path("case3"), &["gas.turbulence_origin=Wall".into()]).unwrap();
    assert_eq!(
        names(&mut build(&wall)),
        expected(&["couple_prepare", "magnus_prepare", "simplec_solve", "couple_finish"], &[]),
        "case 3, turbulence from the wall"
    );
    // The fluid torque (off in all three cases) is scheduled when switched on.
    let torque = load_file(&resolve_path("case3"), &["physics.fluid_torque=true".into()]).unwrap();
    assert!(names(&mut build(&torque)).contains(&"fluid_torque_finish".to_string()));
}

#[test]
fn the_rough_wall_system_is_scheduled_only_for_a_rough_wall_and_holds_the_grains() {
    let case2 = load_file(&resolve_path("case2"), &[]).unwrap();
    assert_eq!(case2.scenario.bottom_wall, BottomWall::Rough);
    let list = names(&mut build(&case2));
    assert_eq!(
        list,
        expected(
            &["follow_bed_surface", "couple_prepare", "simplec_solve", "couple_finish"],
            &[("wall_contacts", "hold_on_rough_wall")]
        ),
        "case 2"
    );
    let case1 = load_file(&resolve_path("case1"), &[]).unwrap();
    assert_absent(&names(&mut build(&case1)), &["rough"], "case 1 (smooth wall)");

    // What it does: a grain dropped onto a rough wall is held where it lands;
    // on a smooth one it bounces. A grain touching the rough wall at t = 0
    // never moves (the setup holds it too).
    let drop = |wall: BottomWall| {
        let mut s = base_scenario();
        s.bottom_wall = wall;
        let mut sim = sim(s, &[grain(0, 0.005, R + 1e-5, 0.0, -0.5), grain(1, 0.002, R - 1e-6, 0.3, 0.0)], 1);
        sim.advance(200);
        sim.snapshot()
    };
    let rough = drop(BottomWall::Rough);
    assert!(rough.iter().all(|g| g.fixed && g.vel == DVec2::ZERO), "{rough:?}");
    assert!(rough[0].pos.y < R && rough[0].pos.y > R - 1e-5, "held at first touch: {:?}", rough[0].pos);
    assert_eq!(rough[1].pos, DVec2::new(0.002, R - 1e-6), "touching at t = 0: never moves");
    let smooth = drop(BottomWall::Smooth);
    assert!(smooth.iter().all(|g| !g.fixed), "{smooth:?}");
    assert!(smooth[0].vel.y > 0.2 && smooth[0].pos.y > R, "bounced: {:?}", smooth[0]);
}

/// A system that does nothing in `set`: a feature there, which the core's
/// fused pass cannot step over.
struct Idle(saltecs::systems::SubstepSet);
impl saltecs::systems::Plugin for Idle {
    fn build(&self, s: &mut saltecs::systems::Schedules) {
        use saltecs::bevy_ecs::schedule::IntoScheduleConfigs;
        s.substep.add_systems((|| {}).in_set(self.0));
    }
}

/// The pair sums, wall and kick fused into one pass, with and without the
/// next particle step's first half kick and drift done ahead, step a scene
/// as the separate systems do, to the bit: the grains, the clock and the
/// ledgers of the wall and of the gas after 30 gas steps of five particle
/// steps, of a bed under the column gas on two threads (the fused system
/// holds the set-up pass's forces without a kick, the wall's impulse, the
/// gas's gain, the clock, and the drift of all but a gas step's last
/// particle step). A system in `Agree` keeps the drift apart, one in
/// `FluidForces` all of them, also when added to the built run.
#[test]
fn the_fused_contacts_and_kick_step_a_scene_as_the_separate_systems_do() {
    use saltecs::systems::SubstepSet;
    let (l, mut grains) = small_scene(GasModel::Column, true);
    let mut s = l.scenario.clone();
    s.time.substeps_per_gas_step = 5;
    let l = load(s);
    // A few grains pressed into the wall, so that the wall's part shows.
    for (k, g) in grains.iter_mut().enumerate().skip(2).take(4) {
        g.pos = DVec2::new(0.001 + 0.0015 * k as f64, 0.99 * R);
    }
    // `later`: a system in that set added once the run is built, before its first step.
    let run_with = |extra: &[&dyn saltecs::systems::Plugin], later: Option<SubstepSet>| {
        let mut sim = Simulation::new_with(&l, &grains, 2, extra, |_| {}).unwrap();
        if let Some(set) = later {
            use saltecs::bevy_ecs::schedule::IntoScheduleConfigs;
            sim.substep_mut().add_systems((|| {}).in_set(set));
        }
        sim.advance(1);
        let list = names(&mut sim);
        let ahead = sim.world.get_resource::<saltecs::systems::integrate::DriftAhead>().is_some();
        sim.advance(29);
        let ledgers = (
            *sim.world.resource::<Clock>(),
            sim.world.resource::<WallLedger>().impulse_n_s,
            sim.world.resource::<CouplingLedger>().grain_gain_n_s,
        );
        (list, ahead, sim.snapshot(), ledgers)
    };
    let run = |extra: &[&dyn saltecs::systems::Plugin]| run_with(extra, None);
    let (fused_list, ahead, fused, fused_ledgers) = run(&[]);
    assert!(fused_list.contains(&"contacts_and_kick".to_string()) && ahead, "{fused_list:?}");
    assert_eq!(fused_ledgers.0.step, 30 * 5);
    assert!(fused_ledgers.1.y > 0.0, "the bed should push on the wall: {:?}", fused_ledgers.1);
    // The first grain that differs (None: none).
    let first_diff =
        |a: &[GrainState]| (a.len() != fused.len()).then_some(0).or(a.iter().zip(&fused).position(|(x, y)| x != y));
    let (list, ahead, grains_now, ledgers) = run(&[&Idle(SubstepSet::Agree)]);
    assert!(list.contains(&"contacts_and_kick".to_string()) && !ahead, "{list:?}");
    assert_eq!(first_diff(&grains_now), None, "fused, no drift ahead: grains differ from this one on");
    assert_eq!(ledgers, fused_ledgers, "fused, no drift ahead");
    let (list, ahead, grains_now, ledgers) = run(&[&Idle(SubstepSet::FluidForces)]);
    for c in CONTACTS_AND_KICK {
        assert!(list.contains(&c.to_string()) && !ahead, "{c} not in {list:?}");
    }
    assert_eq!(first_diff(&grains_now), None, "split: grains differ from this one on");
    assert_eq!(ledgers, fused_ledgers, "split");
    // Systems added to the built run take the core apart as far as they need.
    let (list, ahead, grains_now, ledgers) = run_with(&[], Some(SubstepSet::FluidForces));
    assert!(list.contains(&"kick".to_string()) && !ahead, "added later in FluidForces: {list:?}");
    assert_eq!((first_diff(&grains_now), ledgers), (None, fused_ledgers), "added later in FluidForces");
    let (list, ahead, grains_now, ledgers) = run_with(&[], Some(SubstepSet::Agree));
    assert!(list.contains(&"contacts_and_kick".to_string()) && !ahead, "added later in Agree: {list:?}");
    assert_eq!((first_diff(&grains_now), ledgers), (None, fused_ledgers), "added later in Agree");
    // Added after the run stepped fused, and the schedule listed (so
    // initialised) before the next gas step: that step still takes the
    // core apart (the fit looks again when the schedule holds more systems
    // than at its last look, not only when it was rebuilt).
    let mut sim = Simulation::new_with(&l, &grains, 2, &[], |_| {}).unwrap();
    sim.advance(1);
    {
        use saltecs::bevy_ecs::schedule::IntoScheduleConfigs;
        sim.substep_mut().add_systems((|| {}).in_set(SubstepSet::FluidForces));
    }
    let listed = names(&mut sim);
    assert!(listed.contains(&"contacts_and_kick".to_string()), "split before the next gas step began: {listed:?}");
    sim.advance(1);
    let list = names(&mut sim);
    assert!(list.contains(&"kick".to_string()) && !list.contains(&"contacts_and_kick".to_string()), "{list:?}");
    assert!(sim.world.get_resource::<saltecs::systems::integrate::DriftAhead>().is_none(), "{list:?}");
}
