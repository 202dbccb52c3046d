//! The periodic seam and thread-count independence.

mod common;
use common::*;
use saltecs::components::GrainState;

/// An oblique pair collision (vertical offset 0.3 d, so friction and spin take
/// part) centred at `xc`; returns the final states.
fn oblique_pair_at(xc: f64) -> Vec<GrainState> {
    let mut s = base_scenario();
    s.domain.width_m = 0.004;
    let v = 1.0;
    let gap = 5.0 * v * DT;
    let dy = 0.3 * D;
    let dx = ((D + gap) * (D + gap) - dy * dy).sqrt();
    let w = s.domain.width_m;
    let grains = [
        grain(0, (xc - 0.5 * dx).rem_euclid(w), 0.005 - 0.5 * dy, 0.5 * v, 0.0),
        grain(1, (xc + 0.5 * dx).rem_euclid(w), 0.005 + 0.5 * dy, -0.5 * v, 0.0),
    ];
    let mut sim = sim(s, &grains, 1);
    run_through_contact(&mut sim, 1000);
    sim.snapshot()
}

#[test]
fn collision_across_the_periodic_seam_matches_one_in_the_middle() {
    // The same collision centred on the seam x = 0 and in the middle of the
    // box: velocities and spins agree to 1e-9 relative (positions differ by
    // the box width, so round-off differs in the last bits), and the contact
    // really happened (spin and deflection are not zero).
    let middle = oblique_pair_at(0.002);
    let seam = oblique_pair_at(0.0);
    for (a, b) in middle.iter().zip(&seam) {
        assert!(a.vel.distance(b.vel) < 1e-9 * a.vel.length(), "velocity {:?} vs {:?}", a.vel, b.vel);
        assert!((a.omega - b.omega).abs() < 1e-9 * a.omega.abs(), "spin {} vs {}", a.omega, b.omega);
    }
    assert!(middle[0].omega.abs() > 1.0 && middle[0].vel.y.abs() > 1e-3, "the collision was oblique: {middle:?}");
}

#[test]
fn grains_wrap_across_the_seam() {
    let mut s = base_scenario();
    s.domain.width_m = 0.004;
    let mut sim = sim(s, &[grain(0, 0.0039, 0.005, 1.0, 0.0), grain(1, 0.0001, 0.006, -1.0, 0.0)], 1);
    sim.advance(100); // 2e-4 s: 0.2 mm at 1 m/s
    let g = sim.snapshot();
    assert!((g[0].pos.x - 0.0001).abs() < 1e-9, "grain 0 at {}", g[0].pos.x);
    assert!((g[1].pos.x - 0.0039).abs() < 1e-9, "grain 1 at {}", g[1].pos.x);
}

fn state_hash(grains: &[GrainState]) -> u64 {
    // FNV-1a over the bits of every state variable, in id order.
    let mut h: u64 = 0xcbf29ce484222325;
    for g in grains {
        for x in [g.pos.x, g.pos.y, g.vel.x, g.vel.y, g.omega] {
            for b in x.to_bits().to_le_bytes() {
                h = (h ^ b as u64).wrapping_mul(0x100000001b3);
            }
        }
    }
    h
}

#[test]
fn final_state_is_bit_identical_for_one_two_and_three_threads() {
    // The quick scene's bed hit by its launched grains, 2e4 particle steps:
    // enough grains (2030) and pairs that every parallel loop splits into
    // several tasks, and enough motion for many pair-list rebuilds.
    let path = saltecs::scenario::resolve_path("quick");
    let scene = saltecs::scenario::load(&path, &["time.duration_s=0.04".into()]).unwrap();
    let grains = saltecs::init::initial_state(&scene.scenario, &scene.base_dir).unwrap();
    let run = |threads: usize| {
        let mut sim = saltecs::sim::Simulation::new(&scene, &grains, threads).unwrap();
        sim.advance(2000);
        let builds = sim.world.resource::<saltecs::components::PairList>().builds;
        (state_hash(&sim.snapshot()), builds)
    };
    let (h1, b1) = run(1);
    let (h2, b2) = run(2);
    let (h3, b3) = run(3);
    assert!(b1 > 10, "the run must rebuild the pair list (it did {b1} times)");
    assert_eq!((h1, b1), (h2, b2), "1 vs 2 threads");
    assert_eq!((h1, b1), (h3, b3), "1 vs 3 threads");
}
