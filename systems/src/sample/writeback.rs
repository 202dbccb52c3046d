//! Store -> ECS components.

use bevy_ecs::prelude::*;
use saltecs_components::*;

/// Run condition: a sample is due at this gas step.
pub fn sample_due(clock: Res<Clock>, sample: Res<SampleClock>, steps: Res<TimeSteps>) -> bool {
    sample.due(&clock, steps.particle_step_s)
}

/// Counts each grain's contacts (overlapping pairs and the wall) from the pair
/// list, into `store.contacts`. Done when a sample needs it, not every step.
pub fn count_contacts(store: &mut GrainStore, pairs: &PairList, width_m: f64) {
    let GrainStore { pos, radius, contacts, .. } = store;
    contacts.iter_mut().zip(pos.iter().zip(radius.iter())).for_each(|(c, (p, r))| *c = (p.y < *r) as u16);
    let PairParts { i, j, .. } = pairs.parts();
    for (&a, &b) in i.iter().zip(j) {
        let (a, b) = (a as usize, b as usize);
        let mut d = pos[b] - pos[a];
        // The kernels' minimum image, so that a probe counts what they see.
        d.x = crate::min_image_x(d.x, width_m);
        let rs = radius[a] + radius[b];
        if d.length_squared() < rs * rs {
            contacts[a] += 1;
            contacts[b] += 1;
        }
    }
}

/// Copies the hot arrays back into each grain's components and marks grains
/// that a rough wall has fixed.
pub fn write_back(
    mut store: ResMut<GrainStore>,
    pairs: Res<PairList>,
    params: Res<DemParams>,
    mut grains: Query<(&mut Position, &mut Velocity, &mut Spin, &mut Contact, Has<Fixed>)>,
    mut commands: Commands,
) {
    count_contacts(&mut store, &pairs, params.width_m);
    for k in 0..store.len() {
        let e = store.entity[k];
        let Ok((mut pos, mut vel, mut spin, mut contact, fixed)) = grains.get_mut(e) else {
            continue;
        };
        pos.0 = store.pos[k];
        vel.0 = store.vel[k];
        spin.0 = store.omega[k];
        *contact =
            Contact { count: store.contacts[k], on_wall: store.pos[k].y < store.radius[k], force_n: store.force[k] };
        if store.is_fixed(k) && !fixed {
            commands.entity(e).insert(Fixed);
        }
    }
}

/// System: moves the sample clock on once this gas step's sample is taken.
pub fn advance_sample_clock(mut sample: ResMut<SampleClock>, clock: Res<Clock>, steps: Res<TimeSteps>) {
    sample.advance(&clock, steps.particle_step_s);
}
