//! The real rig's path. The arm's encoder, strain bridge and amplifier sit behind an I/O
//! node (a microcontroller board) that owns the 500 Hz clock; this crate talks to it and
//! gives the loop a [`Backend`](rt_core::rt::Backend) like the simulated one:
//!
//! * [`link`]: the transports (UDP, serial), thin over `rig-proto`'s codec;
//! * [`backend`]: [`HwBackend`], paced by the node's frames, every check of the protocol a
//!   safety trip with its cause, the tolerated conditions counted in [`stats::HwStats`];
//! * [`calib`]: counts and ADC codes to SI units;
//! * [`emulator`]: the simulated arm behind the protocol, with faults (the `rig-emulator`
//!   binary), for rehearsals and tests;
//! * [`host`]: can this host give the loop real-time scheduling (`rig-gateway check-rt`).
//!
//! It depends on rt-core and never on the server. `hw/PROTOCOL.md` is the wire protocol.

pub mod backend;
pub mod calib;
pub mod emulator;
pub mod error;
pub mod host;
pub mod link;
pub mod stats;

pub use backend::HwBackend;
pub use calib::Calibration;
pub use error::HwError;
pub use rig_proto as proto;
pub use stats::{HwSnapshot, HwStats};
