//! Measurements the probes share: the solid-fraction profile and the bed surface.

use bevy_ecs::prelude::*;
use saltecs_components::*;

/// Volume of the part of a sphere (centre height `yc`, radius `r`) between the
/// horizontal planes `y0 < y1` [m^3]: `pi * integral (r^2 - (y - yc)^2) dy`.
#[inline]
pub fn sphere_slab_volume(yc: f64, r: f64, y0: f64, y1: f64) -> f64 {
    let a = (y0 - yc).clamp(-r, r);
    let b = (y1 - yc).clamp(-r, r);
    std::f64::consts::PI * (r * r * (b - a) - (b * b * b - a * a * a) / 3.0)
}

/// Horizontally averaged solid volume fraction in bins of height `bin_m` from
/// the wall up, over a box `width_m` wide and `depth_m` deep (the grain diameter
/// in this 2D model), dimensionless. Each grain's volume is shared exactly
/// between the slabs it cuts, so the profile does not depend on where the bins lie.
///
/// In AVX2 where the CPU has it (checked at run time), else in the generic
/// x86-64 build's SSE2: the same operations in the same order either way,
/// and no fused multiply-add (Rust contracts none), so the same bits. The
/// slabs' two divisions each are most of the work, every gas step for the
/// turbulence closure's bed surface, with the other threads waiting.
pub fn solid_fraction_profile(store: &GrainStore, width_m: f64, depth_m: f64, bin_m: f64, bins: usize) -> Vec<f64> {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { profile_avx2(store, width_m, depth_m, bin_m, bins) };
    }
    profile(store, width_m, depth_m, bin_m, bins)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn profile_avx2(store: &GrainStore, width_m: f64, depth_m: f64, bin_m: f64, bins: usize) -> Vec<f64> {
    profile(store, width_m, depth_m, bin_m, bins)
}

/// [`solid_fraction_profile`]'s body, inlined into each variant.
#[inline(always)]
fn profile(store: &GrainStore, width_m: f64, depth_m: f64, bin_m: f64, bins: usize) -> Vec<f64> {
    let mut phi = vec![0.0; bins];
    if bins == 0 {
        return phi;
    }
    let cell = width_m * depth_m * bin_m;
    // Split over MPI ranks: this rank's grains (their owners count the ghosts).
    for k in (0..store.len()).filter(|&k| store.is_own(k)) {
        let (yc, r) = (store.pos[k].y, store.radius[k]);
        let lo = (((yc - r) / bin_m).floor().max(0.0)) as usize;
        let hi = (((yc + r) / bin_m).floor() as usize).min(bins.saturating_sub(1));
        if lo > hi {
            continue; // above the top bin
        }
        for (j, p) in phi[lo..=hi].iter_mut().enumerate() {
            let b = (lo + j) as f64;
            *p += sphere_slab_volume(yc, r, b * bin_m, (b + 1.0) * bin_m) / cell;
        }
    }
    phi
}

/// The bed surface of a solid-fraction profile (see [`BedSurface`]): the
/// profile is smoothed by a running mean over `smooth_m`, and the surface is
/// where it first falls to half its maximum above that maximum, interpolated
/// linearly between bin centres. Returns `(surface_m, phi_bed)`, or `None`
/// when the profile is empty.
pub fn bed_surface(phi: &[f64], bin_m: f64, smooth_m: f64) -> Option<(f64, f64)> {
    let n = phi.len();
    let half = ((0.5 * smooth_m / bin_m).round() as usize).max(1);
    // Running mean with a window that shrinks at the ends.
    let mut prefix = vec![0.0; n + 1];
    for (i, p) in phi.iter().enumerate() {
        prefix[i + 1] = prefix[i] + p;
    }
    let smooth: Vec<f64> = (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(half), (i + half + 1).min(n));
            (prefix[b] - prefix[a]) / (b - a) as f64
        })
        .collect();
    let (imax, &phi_bed) = smooth.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
    if phi_bed < MIN_BED_FRACTION {
        return None; // a few grains, not a bed: heights count from the wall
    }
    let target = 0.5 * phi_bed;
    for i in imax..n.saturating_sub(1) {
        let (a, b) = (smooth[i], smooth[i + 1]);
        if b < target {
            let f = (a - target) / (a - b);
            return Some(((i as f64 + 0.5 + f) * bin_m, phi_bed));
        }
    }
    Some((n as f64 * bin_m, phi_bed))
}

/// Below this smoothed solid fraction there is no bed (packed beds are near 0.58).
pub const MIN_BED_FRACTION: f64 = 0.2;

/// Bin height of the bed-surface profile: an eighth of the grain diameter.
pub fn surface_bin_m(diameter_m: f64) -> f64 {
    diameter_m / 8.0
}

/// Measures the bed surface of the store into `bed` (see [`BedSurface`]).
pub fn measure_bed(store: &GrainStore, params: &DemParams, time_s: f64) -> BedSurface {
    measure_bed_over(store, params, time_s, None)
}

/// [`measure_bed`] of a bed split over ranks (`ranks`; `None`: every grain
/// is here): the profile of each rank's grains, summed.
pub fn measure_bed_over(store: &GrainStore, params: &DemParams, time_s: f64, ranks: Option<&RankSums>) -> BedSurface {
    let mut d = crate::largest(&store.radius, 0.0) * 2.0;
    if let Some(r) = ranks {
        d = (r.max)(d);
    }
    if d == 0.0 {
        return BedSurface { y_m: 0.0, phi_bed: 0.0, time_s };
    }
    let bin = surface_bin_m(d);
    let bins = (params.height_m / bin).ceil() as usize;
    let mut phi = solid_fraction_profile(store, params.width_m, d, bin, bins);
    if let Some(r) = ranks {
        (r.sum)(&mut phi);
    }
    match bed_surface(&phi, bin, 2.0 * d) {
        Some((y_m, phi_bed)) => BedSurface { y_m, phi_bed, time_s },
        None => BedSurface { y_m: 0.0, phi_bed: 0.0, time_s },
    }
}

/// System (`GasSet::Surface`; `TurbulenceOrigin::BedSurface` only): the
/// bed surface the turbulence starts from, measured from the grains at the
/// start of every gas step, so that the closure follows erosion and
/// deposition. Every gas step, not less often: measured every 1 ms instead
/// (6% fewer instructions in a coupled column step), a pile settling in still
/// air kept its grains moving at 7e-6 m/s (kinetic energy 4e-18 J, growing)
/// where it comes to rest (1e-28 J): the wall function under a stale surface
/// passes momentum from the cell above into a cell that is still moving.
pub fn follow_bed_surface(
    store: Res<GrainStore>,
    params: Res<DemParams>,
    mut field: ResMut<GasField>,
    ranks: Option<Res<RankSums>>,
) {
    field.bed_surface_m = measure_bed_over(&store, &params, 0.0, ranks.as_deref()).y_m;
}

/// System (`StepSet::Measure`, when a sample is due): the bed surface.
pub fn measure_bed_surface(
    store: Res<GrainStore>,
    params: Res<DemParams>,
    clock: Res<Clock>,
    mut bed: ResMut<BedSurface>,
    ranks: Option<Res<RankSums>>,
) {
    *bed = measure_bed_over(&store, &params, clock.time_s, ranks.as_deref());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slab_volumes_add_up_to_the_sphere() {
        let r = 1.5e-4;
        let whole = 4.0 / 3.0 * std::f64::consts::PI * r * r * r;
        let parts: f64 =
            (0..10).map(|b| sphere_slab_volume(1e-4, r, b as f64 * 4e-5 - 1e-4, (b + 1) as f64 * 4e-5 - 1e-4)).sum();
        assert!((parts - whole).abs() < 1e-12 * whole.max(1e-30) + 1e-24, "{parts} vs {whole}");
        assert!((sphere_slab_volume(0.0, r, -1.0, 0.0) - 0.5 * whole).abs() < 1e-6 * whole);
    }

    /// The profile, in the CPU's widest variant and in the generic one,
    /// against a plain loop over the grains and their bins (the same terms in
    /// the same order: the same bits); and its total solid volume against the
    /// grains' own, for a bed whose grains all lie inside the bins (analytic,
    /// to round-off).
    #[test]
    fn the_profile_in_vectors_is_the_plain_loop_and_holds_every_grain() {
        use glam::DVec2;
        let (w, d, bin, bins) = (0.02, 3.3e-4, 3.3e-4 / 8.0, 800);
        // Grains out of height order, from the wall to the top bin.
        let n = 2345;
        let mut unit = crate::test_unit(12345);
        let grains: Vec<(DVec2, f64)> = (0..n)
            .map(|_| {
                let r = 1.2e-4 + 0.6e-4 * unit();
                (DVec2::new(w * unit(), r + (bins as f64 * bin - 2.0 * r) * unit()), r)
            })
            .collect();
        let pos: Vec<DVec2> = grains.iter().map(|g| g.0).collect();
        let store = GrainStore { radius: grains.iter().map(|g| g.1).collect(), ..crate::test_store(&pos, 1.5e-4) };
        let mut plain = vec![0.0; bins];
        let cell = w * d * bin;
        for &(p, r) in &grains {
            let lo = (((p.y - r) / bin).floor().max(0.0)) as usize;
            let hi = (((p.y + r) / bin).floor() as usize).min(bins - 1);
            for (b, x) in plain.iter_mut().enumerate().take(hi + 1).skip(lo) {
                *x += sphere_slab_volume(p.y, r, b as f64 * bin, (b + 1) as f64 * bin) / cell;
            }
        }
        for (name, phi) in [
            ("dispatched", solid_fraction_profile(&store, w, d, bin, bins)),
            ("generic", profile(&store, w, d, bin, bins)),
        ] {
            let same = phi.iter().zip(&plain).all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "the {name} profile differs from the plain loop's");
        }
        assert!(solid_fraction_profile(&store, w, d, bin, 0).is_empty(), "no bins, no profile");
        let solid: f64 = plain.iter().sum::<f64>() * cell;
        let spheres: f64 = grains.iter().map(|&(_, r)| 4.0 / 3.0 * std::f64::consts::PI * r * r * r).sum();
        // Each slab's volume is exact to a few ulps of its sphere's (its
        // cancellation near a pole loses digits of a tiny term only), and the
        // sums add about 2e4 positive terms: at most ~2e4 x 1.1e-16 = 2.2e-12
        // relative, 1e-11 with room (measured: 4e-16).
        assert!((solid - spheres).abs() < 1e-11 * spheres, "{solid} vs {spheres}");
    }

    #[test]
    fn surface_of_a_step_profile_is_at_the_step() {
        // phi = 0.6 below 2.5 mm, 0 above: the half point is at the step.
        let bin = 1e-4;
        let phi: Vec<f64> = (0..100).map(|b| if (b as f64 + 0.5) * bin < 2.5e-3 { 0.6 } else { 0.0 }).collect();
        let (y, phi_bed) = bed_surface(&phi, bin, 6.6e-4).unwrap();
        assert!((y - 2.5e-3).abs() < 0.5 * bin, "{y}");
        assert!((phi_bed - 0.6).abs() < 1e-12);
        assert!(bed_surface(&[0.0; 10], bin, 6.6e-4).is_none());
    }
}
