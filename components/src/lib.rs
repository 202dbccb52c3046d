//! Plain data for saltecs: ECS components, resources and the serde types of a
//! scenario. No behaviour lives here (that is the `saltecs-systems` crate).
//!
//! Units are SI throughout and stated in every doc comment.

pub mod gas;
pub mod grain;
pub mod resources;
pub mod scenario;

pub use gas::*;
pub use grain::*;
pub use resources::*;

/// Re-exported so that downstream crates use the same vector type.
pub use glam::DVec2;
