//! The granular core, one particle step: integration (half kicks and drift),
//! neighbour binning and the pair list, the contact laws and their kernels,
//! and the finite-state check. Depends on nothing above it.

pub mod check;
pub mod contact;
pub mod integrate;
pub mod neighbour;
