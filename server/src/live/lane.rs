//! A rig's telemetry lane to Zenoh: paced ticks are published by the hub itself, bursts go
//! through a pacing task.
//!
//! Why two paths: a Zenoh subscriber wants a paced tick within a fraction of a millisecond,
//! and every task hop between the loop and the socket (drain -> hub -> publisher task ->
//! Zenoh's transmit task) is one more wake-up for a noisy scheduler to delay. So a small batch
//! (the one or two samples a paced tick's doorbell hands the drain) is `put` on the rig's
//! publisher by the hub that encoded it: `put` with `CongestionControl::Drop` never waits for
//! the network. An unpaced burst (hundreds of samples a pass) instead goes to the publisher
//! task, which paces large messages so that Zenoh's transmission queue is not overrun (see
//! [`super::zenoh`]).
//!
//! Invariant: telemetry reaches Zenoh in tick order. A batch is published directly only when
//! no earlier batch is still on the burst path (`backlog == 0`); the burst path decrements the
//! backlog only after it has `put` (or dropped) a batch's last message.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

use rt_core::rt::LoopSample;
use zenoh::pubsub::Publisher;
use zenoh::Wait;

use super::counters::Counters;
use super::wire;

/// Batches up to this many samples are published by the hub directly (~14 kB of JSON).
const DIRECT_MAX: usize = 64;

/// The rig's telemetry lane (one per rig, shared by its drain, hub and publisher task).
#[derive(Debug)]
pub struct Lane {
    rig: Arc<str>,
    /// The rig's publisher while the Zenoh session is up.
    publisher: Mutex<Option<Publisher<'static>>>,
    /// Batches handed to the burst path and not yet published.
    backlog: AtomicUsize,
    counters: Arc<Counters>,
    /// `zenoh_telemetry = "idle"`: experiments' samples are not published, only the idle
    /// arm's (the Zenoh network has no per-subscriber filter).
    pub private: bool,
}

/// Where the drain's batch goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Route {
    /// Nowhere: there is no session (live means now, nothing is kept for later).
    Done,
    /// Published at once by the hub: the batch's JSON message.
    Direct(Vec<u8>),
    /// The burst path (the lane counts it in its backlog).
    Burst,
}

impl Lane {
    pub fn new(rig: &str, counters: Arc<Counters>, private: bool) -> Arc<Self> {
        Arc::new(Self { rig: rig.into(), publisher: Mutex::new(None), backlog: AtomicUsize::new(0), counters, private })
    }

    pub fn rig(&self) -> &str {
        &self.rig
    }

    /// Sets (session up) or takes back (session closing) the rig's publisher.
    pub fn install(&self, p: Option<Publisher<'static>>) -> Option<Publisher<'static>> {
        std::mem::replace(&mut *self.publisher.lock().expect("lane lock"), p)
    }

    /// From the hub: decides where a batch goes. A small batch while no burst is in flight
    /// comes back encoded, to [`Lane::publish`] at once; anything else takes the burst path.
    pub fn route(&self, batch: &[LoopSample]) -> Route {
        if self.publisher.lock().expect("lane lock").is_none() {
            return Route::Done;
        }
        if batch.len() > DIRECT_MAX || self.backlog.load(Ordering::Acquire) > 0 {
            self.backlog.fetch_add(1, Ordering::AcqRel);
            return Route::Burst;
        }
        Route::Direct(wire::json_full(&self.rig, batch).into_bytes())
    }

    /// Publishes one message (a paced batch, or one message of a burst).
    pub fn publish(&self, payload: Vec<u8>) {
        let guard = self.publisher.lock().expect("lane lock");
        match guard.as_ref() {
            Some(p) => self.put(p, payload),
            None => {
                self.counters.zenoh_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// The burst path is done with a batch (its last message published or dropped).
    pub fn batch_done(&self) {
        // Saturating: a session restart may forget batches that were counted.
        let _ = self.backlog.fetch_update(Ordering::AcqRel, Ordering::Acquire, |n| n.checked_sub(1));
    }

    fn put(&self, p: &Publisher<'static>, payload: Vec<u8>) {
        // `put` with CongestionControl::Drop queues the message for Zenoh's transmit task or
        // drops it; it does not wait for the network.
        if p.put(payload).wait().is_ok() {
            self.counters.zenoh_publications.fetch_add(1, Ordering::Relaxed);
        } else {
            self.counters.zenoh_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}
