//! Per-grain ECS components.
//!
//! The contact loops do not read these: they run on the cell-sorted arrays of
//! [`crate::GrainStore`]. The components are the public, per-entity view of a
//! grain that probes, output and user systems query; they are written back
//! from the store whenever a sample is due and at the end of a run.

use bevy_ecs::prelude::*;
use glam::DVec2;

/// Stable grain id (0-based, as given in the initial state; never reused).
#[derive(Component, Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct GrainId(pub u32);

/// Centre position `(x, y)` [m]; x in `[0, width)` (periodic), y above the bottom wall at y = 0.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct Position(pub DVec2);

/// Translational velocity `(u, v)` [m/s].
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct Velocity(pub DVec2);

/// Spin: angular velocity about z [rad/s], counter-clockwise positive.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct Spin(pub f64);

/// Contact state of a grain at the last particle step.
#[derive(Component, Clone, Copy, Debug, Default, PartialEq)]
pub struct Contact {
    /// Number of grains and walls touching this grain.
    pub count: u16,
    /// True while the grain touches the bottom wall.
    pub on_wall: bool,
    /// Sum of the forces on the grain at the last step except gravity [N]:
    /// contacts and, with a gas model, drag and Magnus.
    pub force_n: DVec2,
}

/// Fixed material properties of a grain (a sphere moving in the x-y plane).
#[derive(Component, Clone, Copy, Debug, PartialEq)]
pub struct GrainProps {
    /// Diameter [m].
    pub diameter_m: f64,
    /// Mass `rho pi d^3 / 6` [kg].
    pub mass_kg: f64,
    /// Moment of inertia of a sphere `m d^2 / 10` [kg m^2].
    pub inertia_kg_m2: f64,
}

impl GrainProps {
    /// A solid sphere of diameter `diameter_m` [m] and density `density_kg_m3` [kg/m^3].
    pub fn sphere(density_kg_m3: f64, diameter_m: f64) -> GrainProps {
        let mass_kg = GrainProps::sphere_mass_kg(density_kg_m3, diameter_m);
        GrainProps { diameter_m, mass_kg, inertia_kg_m2: GrainProps::sphere_inertia_kg_m2(mass_kg, diameter_m) }
    }

    /// Mass of a sphere `rho pi d^3 / 6` [kg]: the one definition every
    /// part of saltecs uses (the expression's order fixes its last bit).
    pub fn sphere_mass_kg(density_kg_m3: f64, diameter_m: f64) -> f64 {
        density_kg_m3 * std::f64::consts::PI * diameter_m.powi(3) / 6.0
    }

    /// Moment of inertia of a solid sphere of mass `mass_kg` [kg], `m d^2 / 10` [kg m^2].
    pub fn sphere_inertia_kg_m2(mass_kg: f64, diameter_m: f64) -> f64 {
        mass_kg * diameter_m * diameter_m / 10.0
    }
}

/// Marker: the grain is held fixed (a rough-wall grain, Case 2 of the paper).
#[derive(Component, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Fixed;

/// One grain's state as plain data: the rows of an initial-state CSV
/// (`id,x_m,y_m,u_m_s,v_m_s,omega_rad_s,diameter_m`) and of a snapshot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GrainState {
    pub id: u32,
    /// Centre [m].
    pub pos: DVec2,
    /// Velocity [m/s].
    pub vel: DVec2,
    /// Spin [rad/s].
    pub omega: f64,
    /// Diameter [m].
    pub diameter_m: f64,
    /// Held fixed (rough wall).
    pub fixed: bool,
}
