//! The wire protocol between the gateway and the rig's I/O node (the microcontroller next to
//! the arm that owns the 500 Hz clock), as `hw/PROTOCOL.md` specifies it: fixed little-endian
//! frames with a version, a kind and a CRC-32, framed by COBS on a serial line or sent one per
//! datagram over UDP; and both sides' rules: the node's watchdog ([`node`]) and the gateway's
//! checks ([`link`]).
//!
//! Why its own crate: a firmware can use it unchanged. It is `no_std`, allocates nothing,
//! and does no I/O (sans-IO): callers hand it bytes and get frames, or the reverse. Nothing
//! here panics on any input.

#![cfg_attr(not(test), no_std)]

pub mod cobs;
pub mod crc;
pub mod frame;
pub mod link;
pub mod node;

pub use frame::{Command, DecodeError, Frame, Measurement, COMMAND_LEN, MEASUREMENT_LEN, VERSION};
