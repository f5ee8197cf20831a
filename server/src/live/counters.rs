//! The live side's counters for /metrics, shared by the hub, the viewers' sessions and the
//! Zenoh side (a leaf module, so none of them depends on another for it).

use std::sync::atomic::AtomicU64;

/// Counters for /metrics.
#[derive(Debug, Default)]
pub struct Counters {
    pub ws_clients: AtomicU64,
    pub ws_frames_sent: AtomicU64,
    pub ws_frames_dropped: AtomicU64,
    pub foxglove_clients: AtomicU64,
    pub foxglove_messages_sent: AtomicU64,
    pub foxglove_frames_dropped: AtomicU64,
    pub live_batches_dropped: AtomicU64,
    pub zenoh_publications: AtomicU64,
    pub zenoh_dropped: AtomicU64,
    pub zenoh_queries: AtomicU64,
    pub events: AtomicU64,
}
