//! Live telemetry: the per-rig hub that encodes each frame once ([`hub`]), the frame and
//! event formats ([`wire`]), the WebSocket sessions ([`ws`]), and the Zenoh side
//! ([`zenoh`]: publishers, liveliness, queryable) with its key expressions ([`keys`]).
//! Live is lossy by design: a slow viewer loses the oldest frames, never the stored record.

pub(crate) mod hub;
pub(crate) mod keys;
pub mod wire;
pub(crate) mod ws;
pub(crate) mod zenoh;
