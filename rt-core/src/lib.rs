//! rt-core: the flexible arm, the paper's two-loop controller and the 500 Hz loop, as pure
//! computation. No I/O but the loop thread's clock and scheduling; no tokio, sqlx, zenoh,
//! axum or serde, so a firmware, a test or a benchmark can use any part of it alone.
//!
//! # Layout
//!
//! * The arm: [`params`] (Table I, sensors, limits), [`beam`] (finite-element modes of the
//!   link), [`model`] (the one modal model every consumer shares), [`sim`] (the simulated
//!   arm: plant, friction, sensors, actuator), [`rng`] (bit-stable noise).
//! * One tick's signals: [`signals`] (`Measurement`, `Reference`, `Command`) and
//!   [`sample`] (the record every consumer stores or streams).
//! * Control: [`trajectory`] (references with exact derivatives), [`filter`],
//!   [`controller`] (PD, IRC, IRC-classic; Eq. 10, 14, 19), [`observer`] (tip estimate).
//! * Experiments: [`experiment`] (`ExperimentSpec`, the per-tick `Pipeline`),
//!   [`runner`] (headless runs), [`metrics`] (settling, overshoot, residual vibration).
//! * [`kernel`]: x' = gam u + Phi x, the product the plant and the observer spend their
//!   time in, compiled per model size.
//! * Analysis: [`analysis`] (modes, Eq. 23, closed-loop poles and FRFs, Welch H1).
//! * Real time: [`rt`] (the loop, its messages, the `Backend` trait, clock, doorbell, safety
//!   supervisor, timing histograms, the loop thread).
//! * [`error`]: `ParamError` naming the field and the allowed range.

/// The version of the simulated arm and the controller as they compute samples: bumped
/// whenever the same request would give different samples (the plant, the sensors, the
/// integrator, the controller, the noise streams). A record keeps the one it was made with,
/// so a replay can tell a model change from an unexplained difference.
pub const MODEL_VERSION: &str = "1";

pub mod analysis;
pub mod beam;
pub mod controller;
pub mod error;
pub mod experiment;
pub mod filter;
pub mod kernel;
pub mod metrics;
pub mod model;
pub mod observer;
pub mod params;
pub mod rng;
pub mod rt;
pub mod runner;
pub mod sample;
pub mod signals;
pub mod sim;
pub mod trajectory;
