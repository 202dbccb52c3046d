//! Normal restitution of wall and pair contacts against the corrected Eq. (18),
//! `e = exp(-eta pi / sqrt(4 m_eff k - eta^2))`, with m_eff = m_p for the wall
//! and m_p / 2 for a pair of equal grains (physics-notes items 1-2).
//!
//! At the paper's step a contact lasts only 6.4 (pair) or 9 (wall) steps, so a
//! single collision's restitution depends on where in a step the contact
//! begins; as the LAMMPS peer does, we sample 10 phase offsets of the first gap.

mod common;
use common::*;
use saltecs::scenario::restitution;

const PHASES: usize = 10;

fn phases(f: impl Fn(f64) -> f64) -> Vec<f64> {
    (0..PHASES).map(|k| f(5.0 + k as f64 / PHASES as f64)).collect()
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn restitution_wall_matches_eq18_with_particle_mass() {
    let e = restitution(ETA, mass(), K);
    assert!((e - 0.6937).abs() < 1e-4, "formula e = {e}");
    // Paper step: each phase within 0.06, the mean within 0.01. saltecs gives
    // 0.679-0.747 over the phases; the peer's LAMMPS runs give 0.679-0.748
    // (mean 0.691): the same scheme, the same spread.
    let coarse = phases(|g| wall_restitution(2e-6, 1.0, g));
    for &c in &coarse {
        assert!((c - e).abs() < 0.06, "dt = 2e-6: e = {c}, formula {e}; all {coarse:?}");
    }
    assert!((mean(&coarse) - e).abs() < 0.01, "dt = 2e-6: mean {} vs {e}", mean(&coarse));
    // 10x finer: each phase within 0.003.
    let fine = phases(|g| wall_restitution(2e-7, 1.0, g));
    for &f in &fine {
        assert!((f - e).abs() < 0.003, "dt = 2e-7: e = {f}, formula {e}; all {fine:?}");
    }
}

#[test]
fn restitution_pair_matches_eq18_with_half_mass() {
    let e = restitution(ETA, 0.5 * mass(), K);
    assert!((e - 0.5941).abs() < 1e-4, "formula e = {e}");
    // Paper step: each phase within 0.1, the mean within 0.02. saltecs gives
    // 0.501-0.608; LAMMPS 0.496-0.611 (mean 0.587). A phase whose contact
    // ends just after a step keeps a last step of mostly dashpot (attractive)
    // force: the outliers at both ends.
    let coarse = phases(|g| pair_restitution(2e-6, 1.0, g));
    for &c in &coarse {
        assert!((c - e).abs() < 0.1, "dt = 2e-6: e = {c}, formula {e}; all {coarse:?}");
    }
    assert!((mean(&coarse) - e).abs() < 0.02, "dt = 2e-6: mean {} vs {e}", mean(&coarse));
    // 10x finer (64 steps a contact): each phase within 0.008, ten times
    // tighter than at the paper's step, since the phase error scales with dt.
    let fine = phases(|g| pair_restitution(2e-7, 1.0, g));
    for &f in &fine {
        assert!((f - e).abs() < 0.008, "dt = 2e-7: e = {f}, formula {e}; all {fine:?}");
    }
}

#[test]
fn restitution_does_not_depend_on_impact_speed() {
    // A linear spring-dashpot has a speed-independent restitution.
    let e1 = wall_restitution(2e-7, 0.5, 5.0);
    let e2 = wall_restitution(2e-7, 4.0, 5.0);
    assert!((e1 - e2).abs() < 0.003, "e(0.5 m/s) = {e1}, e(4 m/s) = {e2}");
}
