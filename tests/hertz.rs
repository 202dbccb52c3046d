//! Hertz-Mindlin, the second contact law, run through the real schedules:
//! restitution against its target, contact duration against Hertz's
//! formula, its own step limit, oblique impacts and sliding-to-rolling as
//! for the linear law (tests/contact_law.rs).

mod common;
use common::*;
use saltecs::components::scenario::*;
use saltecs::scenario::from_scenario;

/// A grain material softened as DEM codes do (quartz is about 7e10 Pa).
const E_PA: f64 = 1e7;
const NU: f64 = 0.3;

fn hertz_scene(e: f64, dt: f64) -> Scenario {
    let mut s = base_scenario();
    s.contact.law = ContactLawKind::HertzMindlin;
    s.contact.damping_n_s_m = None;
    s.contact.restitution = Some(e);
    s.contact.youngs_modulus_pa = Some(E_PA);
    s.contact.poisson_ratio = Some(NU);
    s.time.particle_step_s = dt;
    s
}

/// `(4/3) E*` for two grains of one material, computed here from E and nu.
fn normal_pa() -> f64 {
    4.0 / 3.0 * E_PA / (2.0 * (1.0 - NU * NU))
}

/// Johnson's undamped contact duration, written out here: the deepest overlap
/// from the energy balance `m v^2 / 2 = (2/5) K delta^(5/2)`, and
/// `t_c = 2.9432 delta_max / v`.
fn johnson_time(r_eff: f64, m_eff: f64, v: f64) -> f64 {
    let k = normal_pa() * r_eff.sqrt();
    let delta_max = (5.0 * m_eff * v * v / (4.0 * k)).powf(0.4);
    2.9432 * delta_max / v
}

/// Particle steps during which the grains touch, times the step.
fn measured_contact_time(s: Scenario, grains: &[saltecs::components::GrainState]) -> f64 {
    let dt = s.time.particle_step_s;
    let mut sim = sim(s, grains, 1);
    let (mut steps, mut touched) = (0u64, false);
    for _ in 0..2_000_000 {
        sim.step();
        let st = *sim.world.resource::<saltecs::components::StepStats>();
        if st.pair_contacts + st.wall_contacts > 0 {
            steps += 1;
            touched = true;
        } else if touched {
            return steps as f64 * dt;
        }
    }
    panic!("the contact did not end");
}

#[test]
fn restitution_is_the_target_at_every_speed_for_wall_and_pair() {
    // Tsuji's alpha comes from integrating the dimensionless contact with
    // Runge-Kutta (saltecs::systems::contact::tsuji_alpha); here the grains
    // are stepped by the schedules' velocity Verlet through the kernels, at
    // 1e-8 s (2000 steps and more a contact). Measured: within 3e-5 of the
    // target; tolerance 2e-3. The law's restitution does not depend on the
    // impact speed or on the effective mass (wall m, pair m/2).
    for e in [0.5, 0.7, 0.9] {
        for v in [0.3, 3.0] {
            let s = hertz_scene(e, 1e-8);
            let wall = wall_restitution_in(s.clone(), v, 5.3);
            let pair = pair_restitution_in(s, v, 5.3);
            println!("e {e}, v {v} m/s: wall {wall:.5}, pair {pair:.5}");
            assert!((wall - e).abs() < 2e-3, "wall restitution {wall} for the target {e} at {v} m/s");
            assert!((pair - e).abs() < 2e-3, "pair restitution {pair} for the target {e} at {v} m/s");
        }
    }
}

#[test]
fn undamped_contact_lasts_as_hertz_says_and_shortens_as_v_to_the_minus_one_fifth() {
    // e = 1 (alpha = 0) at 1e-8 s: measured within 0.03% of Johnson's
    // duration from 0.1 to 10 m/s; tolerance 0.5% (one step in 2000 and the
    // step's phase).
    for v in [0.1, 1.0, 10.0] {
        let s = hertz_scene(1.0, 1e-8);
        let wall_grain = [grain(0, 0.005, R + v * 1e-8 * 3.5, 0.0, -v)];
        let wall = measured_contact_time(s.clone(), &wall_grain);
        let pair_grains =
            [grain(0, 0.005 - R - v * 1e-8 * 2.0, 0.005, 0.5 * v, 0.0), grain(1, 0.005 + R, 0.005, -0.5 * v, 0.0)];
        let pair = measured_contact_time(s, &pair_grains);
        let (tw, tp) = (johnson_time(R, mass(), v), johnson_time(0.5 * R, 0.5 * mass(), v));
        println!("v {v} m/s: wall {wall:.4e} s (Johnson {tw:.4e}), pair {pair:.4e} s (Johnson {tp:.4e})");
        assert!((wall / tw - 1.0).abs() < 5e-3, "wall contact {wall} s, Johnson {tw} s at {v} m/s");
        assert!((pair / tp - 1.0).abs() < 5e-3, "pair contact {pair} s, Johnson {tp} s at {v} m/s");
    }
}

#[test]
fn the_step_is_refused_above_a_fifth_of_the_wall_contact_at_the_reference_speed() {
    let limit = johnson_time(R, mass(), 10.0) / 5.0;
    let loaded = load(hertz_scene(0.7, 0.99 * limit));
    assert!((loaded.derived.step_limit_s / limit - 1.0).abs() < 1e-9, "{} vs {limit}", loaded.derived.step_limit_s);
    let e = from_scenario(hertz_scene(0.7, 1.01 * limit), Default::default(), &[]).unwrap_err().to_string();
    for want in
        ["`time.particle_step_s`", "Hertz-Mindlin limit", "10 m/s", &format!("{limit:.4e} s"), "--allow-large-step"]
    {
        assert!(e.contains(want), "`{want}` missing from: {e}");
    }
    // A slower reference impact allows a longer step (t_c ~ v^(-1/5)).
    let mut s = hertz_scene(0.7, 1.01 * limit);
    s.contact.reference_impact_speed_m_s = Some(1.0);
    assert!((load(s).derived.step_limit_s / (johnson_time(R, mass(), 1.0) / 5.0) - 1.0).abs() < 1e-9);
    // The linear law's fields are refused with Hertz, and Hertz's with the linear law.
    let mut s = hertz_scene(0.7, 1e-7);
    s.contact.damping_n_s_m = Some(0.002);
    let e = from_scenario(s, Default::default(), &[]).unwrap_err().to_string();
    assert!(e.contains("`contact.damping_n_s_m` = 0.002") && e.contains("does not read it"), "{e}");
    let mut s = base_scenario();
    s.contact.youngs_modulus_pa = Some(E_PA);
    let e = from_scenario(s, Default::default(), &[]).unwrap_err().to_string();
    assert!(e.contains("`contact.youngs_modulus_pa`") && e.contains("linear contact law"), "{e}");
    let mut s = hertz_scene(0.7, 1e-7);
    s.contact.poisson_ratio = None;
    let e = from_scenario(s, Default::default(), &[]).unwrap_err().to_string();
    assert!(e.contains("`contact.poisson_ratio` = missing"), "{e}");
}

#[test]
fn oblique_grazing_impact_slides_throughout_and_loses_mu_times_normal_impulse() {
    // As for the linear law: v_n = 1 m/s, v_t = 5 m/s, the contact point
    // slides throughout, dv_t = mu (1 + e) v_n (within 3%), and the angular
    // impulse is r times the tangential one.
    let (dt, e) = (1e-8, 0.7);
    let (vn, vt) = (1.0, 5.0);
    let mut sim = sim(hertz_scene(e, dt), &[grain(0, 0.005, R + vn * dt * 5.0, vt, -vn)], 1);
    run_through_contact(&mut sim, 1_000_000);
    let g = sim.snapshot()[0];
    let dvt = vt - g.vel.x;
    let expect = MU * (1.0 + e) * vn;
    assert!((dvt / expect - 1.0).abs() < 0.03, "dv_t = {dvt}, mu (1+e) v_n = {expect}");
    assert!((g.vel.y / vn - e).abs() < 3e-3, "normal restitution {}", g.vel.y / vn);
    assert!((-g.omega * R / (2.5 * dvt) - 1.0).abs() < 1e-9, "omega {} vs 2.5 dv_t / r", g.omega);
}

#[test]
fn oblique_slow_impact_sticks_and_spins_the_grain() {
    // v_t = 0.1 m/s with v_n = 1 m/s: far under the Coulomb bound, the
    // contact point sticks (Mindlin's spring), the grain leaves close to
    // rolling and the tangential impulse stays far under mu (1 + e) v_n.
    let (dt, e) = (1e-8, 0.7);
    let (vn, vt) = (1.0, 0.1);
    let mut sim = sim(hertz_scene(e, dt), &[grain(0, 0.005, R + vn * dt * 5.0, vt, -vn)], 1);
    run_through_contact(&mut sim, 1_000_000);
    let g = sim.snapshot()[0];
    assert_stuck_and_spun(&g, vt);
}

#[test]
fn sliding_grain_ends_rolling_at_five_sevenths_after_decelerating_at_mu_g() {
    // Under gravity on the wall, started at Hertz's static overlap
    // (m g / (normal_pa sqrt(r)))^(2/3): friction mu m g decelerates the
    // grain until it rolls at 5/7 of its speed.
    let (g_acc, u0, dt) = (9.81, 1.0, 1e-6);
    let mut s = hertz_scene(0.7, dt);
    s.physics.gravity_m_s2 = g_acc;
    s.time.substeps_per_gas_step = 10;
    s.domain.width_m = 0.2;
    let static_overlap = (mass() * g_acc / (normal_pa() * R.sqrt())).powf(2.0 / 3.0);
    let mut sim = sim(s, &[grain(0, 0.01, R - static_overlap, u0, 0.0)], 1);
    assert_slides_then_rolls(&mut sim, u0, g_acc, 10.0 * dt);
}
