//! The shear-stress profile: how the wind's stress `tau_top` is shared
//! between the gas and the grains at each height (the horizontally averaged
//! x-momentum balance that every saltation model must obey).
//!
//! Above a plane at height y, at steady state, the gas gets `tau_top` through
//! the top and passes `tau_fluid(y)` down through the plane and the drag
//! `D(y)` to the grains above it; those grains pass `D(y)` on down through
//! the plane, as the momentum they carry across it (`m u` of grains that
//! cross it downwards, minus that of grains that cross it upwards) and as the
//! contact forces between grains on either side. So
//! `tau_fluid(y) + tau_grain(y) = tau_top`, with `tau_grain` measured from the
//! grains alone (their crossings and contacts), not from the drag.
//!
//! Sampled once per gas step (after the gas solve and its particle steps):
//! a grain that crosses a plane and comes back within one gas step (at most
//! a few tenths of a millimetre of travel) carries nothing, which is right for
//! the net flux; the contact forces are those of that instant (an unbiased
//! sample of their time mean).

use bevy_ecs::prelude::*;
use saltecs_components::scenario::GasModel;
use saltecs_components::*;

/// The gas model's shear stress at the cell faces of a column of `ny`
/// cells, `ny + 1` values from the wall up [Pa]: the wall stress, then at
/// every interior face the horizontal mean of `alpha (mu + mu_t) du/dy`
/// (with `mu_t` as the model has it at the face) and, in the 2D model, the
/// resolved flux `-rho alpha u v` of the horizontal variations, and the top stress.
pub fn fluid_face_stress(g: &GasParams, f: &GasField) -> Vec<f64> {
    match g.model {
        GasModel::Column => crate::gas::column::face_stress(g, f),
        GasModel::SimplecKEpsilon => crate::gas::simplec::face_stress(g, f),
        GasModel::None | GasModel::LogProfile => Vec::new(),
    }
}

/// Linear interpolation of face values (faces at `j dy`, j = 0..=ny) at height `y` [m].
fn at_height(faces: &[f64], dy: f64, y: f64) -> f64 {
    let n = faces.len() - 1;
    let s = (y / dy).clamp(0.0, n as f64);
    let j = (s.floor() as usize).min(n.saturating_sub(1));
    let t = s - j as f64;
    faces[j] * (1.0 - t) + faces[(j + 1).min(n)] * t
}

/// System (`StepSet::Accumulate`, every gas step): adds this gas step's crossings,
/// contact forces and fluid stress to the [`StressSums`].
pub fn accumulate_stress(
    store: Res<GrainStore>,
    pairs: Res<PairList>,
    gas: Option<Res<GasParams>>,
    field: Option<Res<GasField>>,
    mut sums: ResMut<StressSums>,
) {
    let s = &mut *sums;
    for k in 0..store.len() {
        let (id, y) = (store.id[k] as usize, store.pos[k].y);
        // Grown as ids are first seen (rather than a scan for the largest id every gas step).
        if id >= s.last_y_m.len() {
            s.last_y_m.resize(id + 1, f64::NAN);
        }
        let last = std::mem::replace(&mut s.last_y_m[id], y);
        // A ghost's height is kept (its crossing is its owner's, but a grain
        // that arrives from another rank was a ghost here before).
        if store.inv_mass[k] == 0.0 || last.is_nan() || !store.is_own(k) {
            continue;
        }
        let mu = store.mass[k] * store.vel[k].x;
        let down = if y < last { mu } else { -mu };
        for b in s.planes_between(last, y) {
            s.crossing_n_s[b] += down;
        }
    }
    let parts = pairs.parts();
    if parts.first.len() == store.len() + 1 {
        for p in 0..parts.i.len() {
            let f = parts.force[p].f;
            if f == DVec2::ZERO {
                continue;
            }
            let (i, j) = (parts.i[p] as usize, parts.j[p] as usize);
            // Split over MPI ranks, a pair with a ghost is on two ranks: the
            // rank that owns its lower-id grain counts it.
            if !store.is_own(if store.id[i] < store.id[j] { i } else { j }) {
                continue;
            }
            let (yi, yj) = (store.pos[i].y, store.pos[j].y);
            // `f` acts on i, `-f` on j: the lower grain gets its force from the upper one.
            let on_lower = if yi < yj { f.x } else { -f.x };
            for b in s.planes_between(yi, yj) {
                s.contact_n[b] += on_lower;
            }
        }
    }
    if let (Some(g), Some(f)) = (gas, field) {
        let faces = fluid_face_stress(&g, &f);
        if !faces.is_empty() {
            for b in 0..s.planes {
                let y = s.plane_y_m(b);
                s.fluid_pa[b] += at_height(&faces, f.dy_m, y);
            }
        }
    }
    s.steps += 1;
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planes_between_takes_those_in_the_half_open_interval() {
        let s = StressSums::new(1.0, 10); // planes at 0.5, 1.5, ... 9.5 (exact in binary)
        assert_eq!(s.planes_between(0.0, 0.4), 0..0);
        assert_eq!(s.planes_between(0.4, 0.5), 0..1);
        assert_eq!(s.planes_between(0.5, 0.6), 1..1, "a grain leaving a plane upwards was already above it");
        assert_eq!(s.planes_between(2.6, 0.7), 1..3);
        assert_eq!(s.planes_between(-10.0, 100.0), 0..10);
    }

    #[test]
    fn face_values_are_interpolated_linearly() {
        let faces = [0.0, 1.0, 3.0];
        assert_eq!(at_height(&faces, 0.5, 0.25), 0.5);
        assert_eq!(at_height(&faces, 0.5, 0.75), 2.0);
        assert_eq!(at_height(&faces, 0.5, 2.0), 3.0);
    }
}
