//! Live telemetry: the per-rig hub that encodes each frame once ([`hub`]), the frame and
//! event formats ([`wire`]), the WebSocket sessions ([`ws`], and [`foxglove`] in the
//! Foxglove WebSocket protocol), and the Zenoh side
//! ([`zenoh`]: publishers and liveliness; the queryable of stored records is
//! `crate::queryable`, above the jobs it reads) with its key expressions ([`keys`]) and
//! each rig's telemetry lane to it ([`lane`]).
//! Video of each rig is [`camera`]: its sources, viewers and recording.
//! Live is lossy by design: a slow viewer loses the oldest frames, never the stored record.

pub(crate) mod camera;
pub(crate) mod counters;
pub mod foxglove;
pub(crate) mod guard;
pub(crate) mod hub;
pub(crate) mod keys;
pub(crate) mod lane;
pub mod wire;
pub(crate) mod ws;
pub(crate) mod zenoh;
