//! The gas and its coupling to the grains: the one-dimensional column, the
//! SIMPLEC k-epsilon grid, and the drag, Magnus and fluid torque they exert
//! (frozen for a gas step). Uses the granular core's arrays, not the reverse.

pub mod column;
pub mod fluid;
pub mod simplec;
