//! The rigs: each one a real-time loop thread (rt-core) plus the drain thread that empties
//! its rings ([`drain`]), driven only through the methods of [`control::Rig`].

pub mod affinity;
pub mod control;
mod drain;
#[cfg(test)]
mod tests;

pub use control::{Pick, Rig, RigDeps, RigError};
