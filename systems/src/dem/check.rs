//! Health of the state: a NaN or an infinity in any grain's position,
//! velocity or spin stops the run at the particle step where it appears.
//!
//! The check costs almost nothing because it is folded into the second half
//! kick (`integrate::kick_kernel`), where every force reaches the state: the
//! kernel adds `(u + v + omega) * 0` of each grain's new values into a probe
//! that stays 0 while they are finite. Only when a probe is NaN is the store
//! searched, for the grain the failure most likely started from
//! ([`origin`]). State put into the store from outside, between two calls
//! to `Simulation::advance`, is found by a scan ([`scan`]) before the next
//! step. Either way a [`NonFinite`] goes into the [`Health`] resource, and
//! the `Simulation` stops stepping.

use std::fmt;

use bevy_ecs::prelude::*;
use glam::DVec2;
use saltecs_components::*;

/// The first non-finite value found in the state.
#[derive(Clone, Debug, PartialEq)]
pub struct NonFinite {
    /// The particle step whose state it is (`Clock::step` once that step is
    /// done): the step being integrated when the integration found it, or,
    /// for a value put into the store between two calls to `advance`, the
    /// last step completed (no further step is taken).
    pub step: u64,
    /// Simulated time at the end of that step [s].
    pub time_s: f64,
    /// Stable id of the grain.
    pub grain_id: u32,
    /// The quantity: `position.x`, `position.y`, `velocity.x`, `velocity.y` or `spin`.
    pub quantity: &'static str,
    /// Its value (NaN, inf or -inf).
    pub value: f64,
    /// The grain's whole state and the force on it at the last step, in words.
    pub detail: String,
}

impl fmt::Display for NonFinite {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "non-finite state in particle step {} (t = {} s): grain {} {} = {} ({})",
            self.step,
            seconds(self.time_s),
            self.grain_id,
            self.quantity,
            self.value,
            self.detail
        )
    }
}

/// A time as a plain decimal to the nanosecond, without trailing zeros (`0.002002`).
fn seconds(t: f64) -> String {
    let s = format!("{t:.9}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// Whether the state is still finite (a resource; `failure` is set once, by
/// the first step that finds a non-finite value, and never cleared).
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct Health {
    pub failure: Option<NonFinite>,
}

/// Describes the non-finite entry `k` of the store, found in the state of
/// particle step `step` (see [`NonFinite::step`]). The state's own quantities come first (velocity, spin,
/// then position: a bad velocity makes the position bad at the next drift, not
/// the other way round); when all of them are finite, the force or torque is
/// named instead.
pub fn describe(store: &GrainStore, k: usize, step: u64, dt_s: f64) -> NonFinite {
    let (p, v, w, f, t) = (store.pos[k], store.vel[k], store.omega[k], store.force[k], store.torque[k]);
    let candidates: [(&'static str, f64); 9] = [
        ("velocity.x", v.x),
        ("velocity.y", v.y),
        ("spin", w),
        ("position.x", p.x),
        ("position.y", p.y),
        ("force.x", f.x),
        ("force.y", f.y),
        ("torque", t),
        ("state", f64::NAN),
    ];
    let (quantity, value) = candidates.into_iter().find(|c| !c.1.is_finite()).expect("the last candidate is NaN");
    NonFinite {
        step,
        time_s: step as f64 * dt_s,
        grain_id: store.id[k],
        quantity,
        value,
        detail: format!(
            "position ({:e}, {:e}) m, velocity ({:e}, {:e}) m/s, spin {:e} rad/s; contact, wall and fluid \
             force at the last step ({:e}, {:e}) N, torque {:e} N m",
            p.x, p.y, v.x, v.y, w, f.x, f.y, t
        ),
    }
}

/// Index of the first entry whose position (when given: pass `&[]` to skip
/// it), velocity or spin is not finite.
pub fn first_non_finite(pos: &[DVec2], vel: &[DVec2], omega: &[f64]) -> Option<usize> {
    (0..vel.len()).find(|&l| !(vel[l].is_finite() && omega[l].is_finite() && pos.get(l).is_none_or(|p| p.is_finite())))
}

/// Scans the whole store (one pass over its position, velocity and spin
/// arrays): for state put into the store from outside the steps.
pub fn scan(store: &GrainStore) -> Option<usize> {
    first_non_finite(&store.pos, &store.vel, &store.omega)
}

/// The store entry a non-finite state most likely started from, after a
/// step in which it appeared: the first grain whose position is not finite
/// (it was bad before this step's forces: a bad position spreads to its
/// neighbours only through their forces); else the first whose velocity or
/// spin is not finite although its force and torque are; else the first
/// whose velocity or spin is not finite (its force went bad in this step).
/// `None` when every value is finite.
pub fn origin(store: &GrainStore) -> Option<usize> {
    let n = store.len();
    let bad_state = |k: usize| !(store.vel[k].is_finite() && store.omega[k].is_finite());
    let bad_force = |k: usize| !(store.force[k].is_finite() && store.torque[k].is_finite());
    (0..n)
        .find(|&k| !store.pos[k].is_finite())
        .or_else(|| (0..n).find(|&k| bad_state(k) && !bad_force(k)))
        .or_else(|| (0..n).find(|&k| bad_state(k)))
}

/// Records the first failure (a later one is the consequence of the first).
pub fn record(health: &mut Health, store: &GrainStore, k: usize, step: u64, dt_s: f64) {
    if health.failure.is_none() {
        health.failure = Some(describe(store, k, step, dt_s));
    }
}
