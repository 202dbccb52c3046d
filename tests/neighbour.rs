//! The pair list never misses a contact: with the per-grain reach (fast grains
//! get a longer skin), every overlapping pair found by brute force at every
//! step is in the list, while grains at up to 30 m/s splash into a bed.

mod common;

use common::*;
use saltecs::components::scenario::Domain;
use saltecs::components::{GrainStore, PairList};
use saltecs::init::{Rng, generate_bed};

fn missing_contacts(store: &GrainStore, pairs: &PairList, width: f64) -> usize {
    let n = store.len();
    let mut listed = std::collections::HashSet::new();
    let pairs = pairs.parts();
    for q in 0..pairs.i.len() {
        let (a, b) = (pairs.i[q], pairs.j[q]);
        assert!(a != b && listed.insert((a.min(b), a.max(b))), "pair ({a}, {b}) listed twice");
    }
    let mut missing = 0;
    for a in 0..n {
        for b in a + 1..n {
            let mut d = store.pos[b] - store.pos[a];
            d.x -= width * (d.x / width).round();
            let rs = store.radius[a] + store.radius[b];
            if d.length_squared() < rs * rs && !listed.contains(&(a as u32, b as u32)) {
                missing += 1;
            }
        }
    }
    missing
}

#[test]
fn fast_grains_splashing_into_a_bed_never_miss_a_contact() {
    let mut s = base_scenario();
    let w = 0.012;
    s.domain = Domain { width_m: w, height_m: 0.02 };
    s.physics.gravity_m_s2 = 9.81;
    s.grains.bed_count = 400;
    let mut grains = generate_bed(&s, &mut Rng::new(11));
    let top = grains.iter().map(|g| g.pos.y).fold(0.0, f64::max);
    // 40 grains a few diameters above the bed, 3 to 30 m/s, downwards at 10 to 80 degrees, some backwards.
    let mut rng = Rng::new(5);
    for k in 0..40u32 {
        let speed = rng.range(3.0, 30.0);
        let angle = rng.range(10.0f64, 80.0).to_radians();
        let dir = if k % 4 == 0 { -1.0 } else { 1.0 };
        let (x, y) = ((k as f64 + 0.5) * w / 40.0, top + rng.range(2.0, 8.0) * D);
        grains.push(grain(400 + k, x, y, dir * speed * angle.cos(), -speed * angle.sin()));
    }
    let mut sim = sim(s, &grains, 1);
    let (mut builds, mut steps) = (0u64, 0u64);
    for _ in 0..1500 {
        sim.step();
        steps += 1;
        let store = sim.world.resource::<GrainStore>();
        let pairs = sim.world.resource::<PairList>();
        builds = pairs.builds;
        let m = missing_contacts(store, pairs, w);
        assert_eq!(m, 0, "{m} overlapping pairs missing from the list at step {steps}");
    }
    // The reach kept the rebuilds well below one per step even with grains at 30 m/s.
    assert!(builds < steps / 2, "{builds} builds in {steps} steps");
}
