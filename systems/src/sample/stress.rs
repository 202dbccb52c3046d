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

/// The crossings of this gas step and the contact forces across each plane,
/// added to `s` (see [`accumulate_stress`]). In AVX2 where the CPU has it
/// (checked at run time), else in the generic x86-64 build's SSE2: the same
/// operations either way (the planes' `floor`s are a libm call each without
/// SSE4.1, and a pass over every pair every gas step), so the same bits.
fn crossings_and_contacts(store: &GrainStore, pairs: &PairList, s: &mut StressSums) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { crossings_and_contacts_avx2(store, pairs, s) };
    }
    crossings_and_contacts_body(store, pairs, s)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn crossings_and_contacts_avx2(store: &GrainStore, pairs: &PairList, s: &mut StressSums) {
    crossings_and_contacts_body(store, pairs, s)
}

/// [`crossings_and_contacts`]'s body, inlined into each variant.
#[inline(always)]
fn crossings_and_contacts_body(store: &GrainStore, pairs: &PairList, s: &mut StressSums) {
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
    crossings_and_contacts(&store, &pairs, s);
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

    /// The crossings' and contacts' sums, in the CPU's widest variant and in
    /// the generic one, against sums over the planes by direct comparison of
    /// heights (plane b in `(min, max]`, not `planes_between`'s arithmetic):
    /// a jostled lattice and its pairs with made-up forces, seen at two gas
    /// steps with the grains moved between them. Each plane's terms come in
    /// the same order all three ways, so the sums agree to the bit unless a
    /// height sits on a plane to round-off; the tolerance, 1e-12 of a plane's
    /// summed magnitudes, allows for that.
    #[test]
    fn the_plane_sums_in_vectors_are_the_sums_by_comparison() {
        use glam::DVec2;
        let (mut store, p) = crate::test_lattice(30, 20, 1.65e-4, 5);
        let mut pairs = PairList::default();
        crate::dem::neighbour::rebuild(&mut store, &mut pairs, &p, 1e-6);
        assert!(pairs.len() > 500, "a bed with many pairs: {}", pairs.len());
        let mut unit = crate::test_unit(777);
        for f in pairs.state_mut().force.iter_mut() {
            // Some pairs apart (zero force), which the sums skip.
            f.f = if unit() < 0.2 { DVec2::ZERO } else { DVec2::new(unit() - 0.5, unit()) };
        }
        // The second gas step's heights and velocities.
        let (y0, n) = (store.pos.iter().map(|x| x.y).collect::<Vec<_>>(), store.len());
        let y1: Vec<f64> = y0.iter().map(|y| y + 4e-4 * (unit() - 0.5)).collect();
        let u1: Vec<f64> = (0..n).map(|_| unit() - 0.3).collect();
        let (spacing, planes) = (1.3e-4, 60);
        let run = |kernel: fn(&GrainStore, &PairList, &mut StressSums)| {
            let (mut s, mut at) = (StressSums::new(spacing, planes), store.clone());
            // The first call sees each grain for the first time: no crossing.
            kernel(&at, &pairs, &mut s);
            for k in 0..n {
                (at.pos[k].y, at.vel[k].x) = (y1[k], u1[k]);
            }
            kernel(&at, &pairs, &mut s);
            s
        };
        let (fast, generic) = (run(crossings_and_contacts), run(crossings_and_contacts_body));
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fast.crossing_n_s), bits(&generic.crossing_n_s), "crossings");
        assert_eq!(bits(&fast.contact_n), bits(&generic.contact_n), "contacts");
        let parts = pairs.parts();
        let between = |y: f64, a: f64, b: f64| a.min(b) < y && y <= a.max(b);
        let mut checked = [0usize; 2];
        for b in 0..planes {
            let y = fast.plane_y_m(b);
            let (mut crossing, mut size) = (0.0, 0.0);
            for k in 0..n {
                if between(y, y0[k], y1[k]) {
                    let mu = store.mass[k] * u1[k];
                    crossing += if y1[k] < y0[k] { mu } else { -mu };
                    size += mu.abs();
                }
            }
            let (mut contact, mut csize) = (0.0, 0.0);
            for ys in [&y0, &y1] {
                for q in 0..parts.i.len() {
                    let (f, yi, yj) = (parts.force[q].f, ys[parts.i[q] as usize], ys[parts.j[q] as usize]);
                    if f != DVec2::ZERO && between(y, yi, yj) {
                        contact += if yi < yj { f.x } else { -f.x };
                        csize += f.x.abs();
                    }
                }
            }
            assert!(
                (fast.crossing_n_s[b] - crossing).abs() <= 1e-12 * size,
                "plane {b}: crossings {} vs {crossing}",
                fast.crossing_n_s[b]
            );
            assert!(
                (fast.contact_n[b] - contact).abs() <= 1e-12 * csize,
                "plane {b}: contacts {} vs {contact}",
                fast.contact_n[b]
            );
            checked[0] += (size > 0.0) as usize;
            checked[1] += (csize > 0.0) as usize;
        }
        assert!(checked[0] > 10 && checked[1] > 10, "planes with crossings and with contacts: {checked:?}");
    }

    #[test]
    fn face_values_are_interpolated_linearly() {
        let faces = [0.0, 1.0, 3.0];
        assert_eq!(at_height(&faces, 0.5, 0.25), 0.5);
        assert_eq!(at_height(&faces, 0.5, 0.75), 2.0);
        assert_eq!(at_height(&faces, 0.5, 2.0), 3.0);
    }
}
