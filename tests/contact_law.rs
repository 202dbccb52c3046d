//! Energy, oblique impacts and sliding-to-rolling, run through the real schedules.

mod common;
use common::*;
use saltecs::scenario::restitution;

#[test]
fn undamped_head_on_collision_returns_the_kinetic_energy() {
    // eta = 0: velocity Verlet (symplectic) gives the energy back up to the
    // error of resolving a contact in a few steps, which depends on where in a
    // step it begins. Measured over 10 phases: within 4.5% at the paper's step
    // (6.4 steps a contact; mean over phases 1.002), 8e-5 at 10x finer, 6e-6 at
    // 100x finer. Tolerances: 6%, 1.5e-4, 1.5e-5 per phase, and the mean
    // within 1% at the paper's step.
    for (dt, tol) in [(2e-6, 0.06), (2e-7, 1.5e-4), (2e-8, 1.5e-5)] {
        let mut ratios = Vec::new();
        for phase in [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9] {
            let mut s = base_scenario();
            s.contact.damping_n_s_m = Some(0.0);
            s.time.particle_step_s = dt;
            let v = 1.0;
            let gap = v * dt * (5.0 + phase);
            let grains = [
                grain(0, 0.005 - R - 0.5 * gap, 0.005, 0.5 * v, 0.0),
                grain(1, 0.005 + R + 0.5 * gap, 0.005, -0.5 * v, 0.0),
            ];
            let mut sim = sim(s, &grains, 1);
            let before = sim.kinetic_energy_j();
            run_through_contact(&mut sim, 10_000);
            let after = sim.kinetic_energy_j();
            let g = sim.snapshot();
            assert!((after / before - 1.0).abs() < tol, "dt {dt}, phase {phase}: KE ratio {}", after / before);
            ratios.push(after / before);
            // Equal masses exchange velocities.
            assert!((g[0].vel.x + 0.5 * v).abs() < tol * v && (g[1].vel.x - 0.5 * v).abs() < tol * v, "{g:?}");
        }
        let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
        assert!((mean - 1.0).abs() < 0.01, "dt {dt}: mean KE ratio {mean}");
    }
}

#[test]
fn oblique_grazing_impact_slides_throughout_and_loses_mu_times_normal_impulse() {
    // v_n = 1 m/s, v_t = 5 m/s on the wall: the contact point slides for the
    // whole contact, so the tangential impulse is mu times the normal one:
    // dv_t = mu (1 + e) v_n (within 3%: the normal force turns slightly
    // attractive near separation and |f_n| enters the cap). The angular impulse
    // is r times the tangential one: d(omega) = r m dv_t / I = 2.5 dv_t / r.
    let dt = 2e-7;
    let (vn, vt) = (1.0, 5.0);
    let mut s = base_scenario();
    s.time.particle_step_s = dt;
    let mut sim = sim(s, &[grain(0, 0.005, R + vn * dt * 5.0, vt, -vn)], 1);
    run_through_contact(&mut sim, 100_000);
    let g = sim.snapshot()[0];
    let e = restitution(ETA, mass(), K);
    let dvt = vt - g.vel.x;
    let expect = MU * (1.0 + e) * vn;
    assert!((dvt / expect - 1.0).abs() < 0.03, "dv_t = {dvt}, mu (1+e) v_n = {expect}");
    assert!((g.vel.y / vn - e).abs() < 0.003, "normal restitution {}", g.vel.y / vn);
    let domega = -g.omega; // spin clockwise (negative) for a grain dragged backwards at its base
    assert!((domega * R / (2.5 * dvt) - 1.0).abs() < 1e-9, "omega {} vs 2.5 dv_t / r = {}", g.omega, 2.5 * dvt / R);
}

#[test]
fn oblique_slow_impact_sticks_and_spins_the_grain() {
    // v_t = 0.1 m/s with v_n = 1 m/s: the Coulomb bound mu (1+e) v_n = 0.68 m/s
    // far exceeds what stopping the slip needs (2/7 v_t = 0.029 m/s), so the
    // contact point sticks: the tangential impulse stays far under the bound
    // (dv_t < 0.5 v_t = 0.05 m/s, against 0.68 m/s if it slid) and the grain
    // leaves close to rolling, |u + omega r| under 30% of v_t (the tangential
    // spring stores and returns part of the motion, as in LAMMPS).
    let dt = 2e-7;
    let (vn, vt) = (1.0, 0.1);
    let mut s = base_scenario();
    s.time.particle_step_s = dt;
    let mut sim = sim(s, &[grain(0, 0.005, R + vn * dt * 5.0, vt, -vn)], 1);
    run_through_contact(&mut sim, 100_000);
    let g = sim.snapshot()[0];
    assert_stuck_and_spun(&g, vt);
}

#[test]
fn sliding_grain_ends_rolling_at_five_sevenths_after_decelerating_at_mu_g() {
    // A sphere (I = m d^2 / 10) sliding on the wall with no spin: friction
    // mu m g decelerates it until u + omega r = 0, at u = 5/7 u0.
    let g_acc = 9.81;
    let u0 = 1.0;
    let mut s = base_scenario();
    s.physics.gravity_m_s2 = g_acc;
    s.time.substeps_per_gas_step = 10;
    s.domain.width_m = 0.2;
    // Start at the static overlap m g / k so the normal contact starts at rest.
    let y0 = R - mass() * g_acc / K;
    let mut sim = sim(s, &[grain(0, 0.01, y0, u0, 0.0)], 1);
    assert_slides_then_rolls(&mut sim, u0, g_acc, 10.0 * DT);
}
