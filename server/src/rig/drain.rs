//! The drain thread: the only consumer of a rig loop's sample and event rings.
//!
//! It beats the heartbeat, routes a running experiment's recorded samples to the store in
//! batches (and keeps them for the metrics), hands every sample to the live hub, drops the
//! boxes the loop hands back, and reports the end of an experiment to whoever waits for it.
//! It sleeps on the loop's doorbell (rung after every paced tick), so a sample reaches the
//! hub microseconds after its tick instead of up to a polling period later; an unpaced
//! burst does not ring, and the drain takes it a millisecond's worth at a time. It is an ordinary
//! thread: it may block on the store; the 16 s ring in front of it absorbs that, and if it
//! ever does not, the loop fails the experiment loudly rather than losing samples.
//!
//! Invariant: an experiment's end is handled only after every sample pushed before it was
//! taken, and success is never reported when the stored count differs from the loop's.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use rt_core::metrics::Metrics;
use rt_core::rt::clock::monotonic_ns;
use rt_core::rt::{CommandKind, Doorbell, Garbage, LoopSample, Outcome, RtEvent};
use tokio::sync::oneshot;

use crate::domain::ExperimentId;
use crate::live::hub::{Live, LiveTx};
use crate::live::wire::EventFrame;
use crate::store::Recorder;

/// Samples per store batch from the drain.
pub(super) const BATCH: usize = 500;
/// Longest sleep between two passes: the polling period of unpaced bursts (which do not
/// ring), and how often the heartbeat and stop flag are checked when nothing rings.
const IDLE_WAKE: Duration = Duration::from_millis(1);
/// Longest sleep while the loop rings (paced, hardware): it rings every tick, or every
/// `QUIET_RING_TICKS` (20 ms) while quiet and idle; this bounds the heartbeat's age if a loop
/// ticks slower than that (a hardware loop waiting for its node).
const RUNG_WAKE: Duration = Duration::from_millis(20);
/// How often the drain asks whether anyone takes the rig's live samples.
const WATCH_CHECK: Duration = Duration::from_millis(20);

/// What the drain reports when a realtime experiment ends.
#[derive(Debug)]
pub(crate) struct RtResult {
    pub outcome: Result<Outcome, &'static str>,
    pub metrics: Metrics,
    pub recorded: u64,
    /// Where the joint was when the run started (a real rig's trajectory is relative to
    /// it; 0 on a simulated arm).
    pub offset: f64,
}

/// The experiment whose samples are being recorded.
pub(super) struct Active {
    /// Its samples on their way to the store, and its metrics.
    pub rec: Recorder,
    /// The trajectory's end, relative to where the joint starts.
    pub target: f64,
    /// The joint angle the run started from (see [`RtResult::offset`]).
    pub offset: f64,
    pub progress: Arc<AtomicU64>,
    pub done: Option<oneshot::Sender<RtResult>>,
}

pub(super) struct Drain {
    pub rig: String,
    pub samples: rtrb::Consumer<LoopSample>,
    pub events: rtrb::Consumer<RtEvent>,
    pub garbage: rtrb::Consumer<Garbage>,
    pub heartbeat: Arc<AtomicU64>,
    pub doorbell: Arc<Doorbell>,
    pub active: Arc<Mutex<Option<Active>>>,
    pub stop: Arc<AtomicBool>,
    pub live_tx: LiveTx,
    pub live: Arc<Live>,
    /// The rig's camera: told the arm's pose and a run's start, once a pass.
    pub camera: Option<Arc<crate::live::camera::Camera>>,
}

/// Moves every sample the loop has pushed so far to the store (a running experiment's) and
/// to the live hub.
fn pump_samples(d: &mut Drain) {
    let n = d.samples.slots();
    if n == 0 {
        return;
    }
    let mut batch = Vec::with_capacity(n);
    while let Ok(ls) = d.samples.pop() {
        batch.push(ls);
    }
    let mut guard = d.active.lock().expect("active lock");
    if let Some(a) = guard.as_mut() {
        let id = a.rec.id().to_loop();
        for ls in batch.iter().filter(|ls| ls.phase.recorded() && ls.experiment == id) {
            if let Err(e) = a.rec.push(&ls.sample) {
                tracing::error!(rig = d.rig, error = %e, "cannot store samples");
            }
            a.progress.store(ls.sample.seq + 1, Ordering::Relaxed);
        }
    }
    drop(guard);
    if let Some(c) = &d.camera {
        c.observe(&batch);
    }
    // Live viewers get everything, through a channel that never blocks the drain.
    d.live_tx.offer(batch);
}

pub(super) fn drain_loop(mut d: Drain) {
    d.doorbell.register_current();
    let mut checked: Option<std::time::Instant> = None;
    loop {
        let stopping = d.stop.load(Ordering::Acquire);
        d.heartbeat.store(monotonic_ns(), Ordering::Release);
        pump_samples(&mut d);
        handle_events(&mut d);
        while d.garbage.pop().is_ok() {}
        if stopping {
            break;
        }
        if checked.is_none_or(|t| t.elapsed() >= WATCH_CHECK) {
            checked = Some(std::time::Instant::now());
            // Nobody watching (no viewer, no Zenoh subscriber, no camera): the idle loop
            // rings in batches and this thread sleeps (rt-core's `Doorbell`, "Quiet").
            let wanted = d.live.watched(&d.rig) || d.camera.as_ref().is_some_and(|c| c.wanted());
            d.doorbell.set_quiet(!wanted);
        }
        // An unpaced run does not ring: poll it (`IDLE_WAKE`), as before quiet existed.
        d.doorbell.wait(if d.doorbell.ringing() { RUNG_WAKE } else { IDLE_WAKE });
    }
}

/// Acts on the loop's events, in order.
pub(super) fn handle_events(d: &mut Drain) {
    while let Ok(ev) = d.events.pop() {
        match ev {
            RtEvent::Ended { id, outcome, samples: n, .. } => {
                // The loop pushed the experiment's last samples before this event, maybe
                // after the pump above: take them first, or the record would lose its tail.
                pump_samples(d);
                finish(&d.active, id, Ok(outcome), n)
            }
            RtEvent::Rejected { what: CommandKind::Start, id, reason } => finish(&d.active, id, Err(reason), 0),
            RtEvent::Trip(t) => {
                tracing::warn!(
                    rig = d.rig,
                    cause = t.cause.as_str(),
                    tick = t.tick,
                    value = t.value,
                    detail = t.detail,
                    "safety trip"
                );
                let mut e = EventFrame::new(&d.rig, "trip", ExperimentId::from_loop(t.experiment));
                e.detail = serde_json::to_value(crate::dto::FaultDto::from(t)).unwrap_or_default();
                d.live.event(e);
            }
            RtEvent::Rejected { what, id, reason } => {
                tracing::info!(rig = d.rig, what = what.as_str(), id, reason, "command refused by the loop")
            }
            RtEvent::Phase { phase, experiment, tick } => {
                // The experiment it names is for that experiment's audience: the hub sends
                // everyone else the state without it.
                let mut e = EventFrame::new(&d.rig, "rig-state", ExperimentId::from_loop(experiment));
                e.status = Some(phase.as_str().into());
                e.detail =
                    serde_json::json!({"tick": tick, "experiment": ExperimentId::from_loop(experiment).map(|e| e.0)});
                d.live.event(e);
            }
            RtEvent::Started { id, offset, .. } if offset != 0.0 => {
                // A real rig starts from wherever the joint is: score against where it goes.
                if let Some(a) = d.active.lock().expect("active lock").as_mut().filter(|a| a.rec.id().to_loop() == id) {
                    a.rec.rescore(a.target + offset);
                    a.offset = offset;
                }
            }
            RtEvent::Started { .. } | RtEvent::PayloadSet { .. } | RtEvent::FaultCleared { .. } => {}
        }
    }
}

fn finish(active: &Mutex<Option<Active>>, id: u64, outcome: Result<Outcome, &'static str>, n: u64) {
    let mut guard = active.lock().expect("active lock");
    let Some(mut a) = guard.take_if(|a| a.rec.id().to_loop() == id) else { return };
    let done = a.done.take();
    let rec = a.rec.finish();
    // Never report success on a record with a gap.
    let outcome = match outcome {
        Ok(Outcome::Succeeded) if rec.count != n || rec.error.is_some() => {
            tracing::error!(id, stored = rec.count, pushed = n, "the record of a realtime experiment is incomplete");
            Ok(Outcome::Failed("the stored record is incomplete: samples were lost between the loop and the store"))
        }
        o => o,
    };
    if let Some(done) = done {
        let _ = done.send(RtResult { outcome, metrics: rec.metrics, recorded: n, offset: a.offset });
    }
}
