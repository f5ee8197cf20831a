//! Live telemetry: from the drain thread to every viewer, without ever pushing back.
//!
//! The drain hands each batch of loop samples to its rig's hub over a bounded channel
//! (`try_send`: a full channel drops the batch for live viewers and counts it; the stored
//! record is written separately and is never affected). The hub encodes each frame once per
//! format (JSON, binary) and publishes it on a `tokio::sync::broadcast` per stream (full
//! rate, 100/50/10 Hz min/max windows); each viewer holds a receiver, so a slow viewer lags
//! (drop-oldest, with a lag notice) and memory stays bounded by the broadcast capacity.
//! Each frame and event carries its [`Audience`]: the samples and events of an experiment
//! reach only the viewers who may see its record over HTTP (owner, those it is shared with,
//! instructors and admins); the idle arm's samples reach every viewer of the rig.
//! Zenoh gets the full-rate JSON too: a paced tick's batch is put on the rig's publisher from
//! here, a burst's go over another bounded channel to a task that paces them (see
//! [`super::lane`]).

use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::ws::Utf8Bytes;
use rt_core::rt::LoopSample;
use rt_core::sample::flags;
use tokio::sync::{broadcast, mpsc};

pub use super::counters::Counters;
use super::lane::{Lane, Route};
use super::wire::{self, EventFrame, Window};
use crate::domain::ExperimentId;

/// Decimated rates offered, Hz (500 Hz = full rate).
pub const RATES: [u32; 3] = [100, 50, 10];
/// Frames a viewer may fall behind before it loses the oldest.
const CAPACITY: usize = 256;
/// Samples at most per full-rate frame (WebSocket).
const MAX_FRAME: usize = 50;
/// Samples at most per Zenoh telemetry message.
const MAX_ZENOH_FRAME: usize = 1000;

/// Who may see an experiment's live samples and events, besides instructors and admins.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Audience {
    pub owner: String,
    pub shared: Vec<String>,
}

/// A viewer of the live streams: the authenticated caller.
pub type Viewer = crate::auth::Principal;

/// Whether `viewer` may see what `a` restricts (None: public to the rig's viewers), by the
/// one visibility rule ([`crate::auth::Principal::sees`]).
pub fn sees(viewer: &Viewer, a: Option<&Audience>) -> bool {
    a.is_none_or(|a| viewer.sees(&a.owner, a.shared.contains(&viewer.name)))
}

/// One encoded frame, shared by every viewer.
#[derive(Debug)]
pub struct Frame {
    pub json: Utf8Bytes,
    pub binary: Bytes,
    pub mono_ns: u64,
    /// Set when the frame holds an experiment's samples.
    pub audience: Option<Arc<Audience>>,
}

/// An event, encoded once.
#[derive(Debug)]
pub struct Event {
    pub rig: String,
    pub experiment: Option<ExperimentId>,
    pub frame: EventFrame,
    pub json: Utf8Bytes,
    /// Who may hear it (None: everyone watching the rig).
    pub audience: Option<Arc<Audience>>,
    /// What the others hear instead, if anything: a rig's state names the experiment it
    /// runs only to that experiment's audience (`experiment: null` to everyone else).
    pub redacted: Option<Utf8Bytes>,
}

impl Event {
    /// The JSON `viewer` may hear of this event, if any.
    pub fn json_for(&self, viewer: &Viewer) -> Option<&Utf8Bytes> {
        if sees(viewer, self.audience.as_deref()) {
            Some(&self.json)
        } else {
            self.redacted.as_ref()
        }
    }
}

/// Samples one message each (the Foxglove channel's), encoded once for every viewer.
#[derive(Debug)]
pub struct SampleMessages {
    /// (the tick's time as UNIX ns, the sample's JSON).
    pub messages: Vec<(u64, Bytes)>,
    /// Set when the samples are an experiment's.
    pub audience: Option<Arc<Audience>>,
}

/// A rig's live streams.
#[derive(Debug)]
pub struct RigLive {
    pub full: broadcast::Sender<Arc<Frame>>,
    pub decimated: HashMap<u32, broadcast::Sender<Arc<Frame>>>,
    /// Full rate, one JSON message per sample (`live::foxglove`).
    pub per_sample: broadcast::Sender<Arc<SampleMessages>>,
    /// Whether a Zenoh subscriber matches the rig's telemetry publisher (its matching
    /// listener, `live::zenoh`): none, and the hub does not encode for Zenoh.
    pub zenoh_watched: std::sync::atomic::AtomicBool,
}

/// All live streams of the gateway.
#[derive(Debug)]
pub struct Live {
    pub rigs: HashMap<String, RigLive>,
    pub events: broadcast::Sender<Arc<Event>>,
    pub counters: Arc<Counters>,
    /// Turns true when the gateway shuts down.
    pub closing: tokio::sync::watch::Sender<bool>,
    /// The live sessions' credentials, re-checked while they stream (`guard.rs`).
    pub guards: Arc<super::guard::Guards>,
    /// Who may see each live experiment (registered by the jobs while it is queued or
    /// running). An experiment not in here is seen by staff only.
    audiences: std::sync::Mutex<HashMap<ExperimentId, Arc<Audience>>>,
    /// UNIX time minus CLOCK_MONOTONIC at start, ns: a tick's wall-clock time for tools that
    /// show one (Foxglove).
    unix_minus_mono_ns: i128,
}

/// The drain's end of a rig's hub.
#[derive(Debug, Clone)]
pub struct LiveTx {
    tx: mpsc::Sender<Vec<LoopSample>>,
    counters: Arc<Counters>,
}

impl LiveTx {
    /// Never blocks: a full hub drops the batch (counted).
    pub fn offer(&self, batch: Vec<LoopSample>) {
        if self.tx.try_send(batch).is_err() {
            self.counters.live_batches_dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// A burst's JSON message on its way to the Zenoh publisher task:
/// (lane, payload, last message of its batch).
pub type BurstMessage = (Arc<Lane>, Vec<u8>, bool);
/// The hubs' end of the burst feed.
pub type ZenohFeed = mpsc::Sender<BurstMessage>;

impl Live {
    pub fn new(rigs: &[String]) -> Arc<Self> {
        let rigs = rigs
            .iter()
            .map(|r| {
                let decimated = RATES.iter().map(|&hz| (hz, broadcast::channel(CAPACITY).0)).collect();
                let per_sample = broadcast::channel(CAPACITY).0;
                let zenoh_watched = std::sync::atomic::AtomicBool::new(false);
                (r.clone(), RigLive { full: broadcast::channel(CAPACITY).0, decimated, per_sample, zenoh_watched })
            })
            .collect();
        Arc::new(Self {
            rigs,
            events: broadcast::channel(4096).0,
            counters: Arc::new(Counters::default()),
            closing: tokio::sync::watch::channel(false).0,
            guards: Arc::default(),
            audiences: std::sync::Mutex::new(HashMap::new()),
            unix_minus_mono_ns: unix_now_ns() - i128::from(rt_core::rt::clock::monotonic_ns()),
        })
    }

    /// Whether anyone takes the rig's live samples now: a WebSocket or Foxglove viewer (at any
    /// rate) or a Zenoh subscriber. Nobody, and the rig's drain lets an idle loop ring
    /// quietly (`rt_core::rt::Doorbell::set_quiet`).
    pub fn watched(&self, rig: &str) -> bool {
        self.rigs.get(rig).is_some_and(|s| {
            s.zenoh_watched.load(Ordering::Relaxed)
                || s.full.receiver_count() > 0
                || s.per_sample.receiver_count() > 0
                || s.decimated.values().any(|d| d.receiver_count() > 0)
        })
    }

    /// The UNIX time (ns) of CLOCK_MONOTONIC `mono_ns`.
    pub fn unix_ns(&self, mono_ns: u64) -> u64 {
        u64::try_from(i128::from(mono_ns) + self.unix_minus_mono_ns).unwrap_or(0)
    }

    /// Experiment `id`, owned by `owner`, is live: its samples and events go to its audience.
    pub fn register(&self, id: ExperimentId, owner: &str) {
        let a = Arc::new(Audience { owner: owner.into(), shared: Vec::new() });
        self.audiences.lock().expect("audiences lock").insert(id, a);
    }

    /// Experiment `id` is now also shared with `user` (if it is live).
    pub fn share(&self, id: ExperimentId, user: &str) {
        let mut m = self.audiences.lock().expect("audiences lock");
        if let Some(a) = m.get_mut(&id) {
            let mut n = (**a).clone();
            if !n.shared.iter().any(|u| u == user) {
                n.shared.push(user.into());
            }
            *a = Arc::new(n);
        }
    }

    /// Experiment `id` is no longer shared with `user`: the next frame is withheld from them.
    pub fn unshare(&self, id: ExperimentId, user: &str) {
        let mut m = self.audiences.lock().expect("audiences lock");
        if let Some(a) = m.get_mut(&id) {
            let mut n = (**a).clone();
            n.shared.retain(|u| u != user);
            *a = Arc::new(n);
        }
    }

    /// Experiment `id` has ended.
    pub fn unregister(&self, id: ExperimentId) {
        self.audiences.lock().expect("audiences lock").remove(&id);
    }

    /// The audience of experiment `id` (staff only if it is not live).
    pub(crate) fn audience(&self, id: ExperimentId) -> Arc<Audience> {
        static NOBODY: std::sync::OnceLock<Arc<Audience>> = std::sync::OnceLock::new();
        match self.audiences.lock().expect("audiences lock").get(&id) {
            Some(a) => a.clone(),
            None => NOBODY.get_or_init(|| Arc::new(Audience::default())).clone(),
        }
    }

    fn audience_of(&self, samples: &[LoopSample]) -> Option<Arc<Audience>> {
        samples.iter().find_map(|l| ExperimentId::from_loop(l.experiment)).map(|e| self.audience(e))
    }

    /// Starts the hub of `rig`; returns the drain's sender. With `zenoh` (the rig's lane and
    /// the burst feed), telemetry also goes to Zenoh.
    pub fn start_hub(self: &Arc<Self>, rig: &str, zenoh: Option<(Arc<Lane>, ZenohFeed)>) -> LiveTx {
        let (tx, rx) = mpsc::channel(1024);
        let me = self.clone();
        let rig: Arc<str> = rig.into();
        tokio::spawn(async move { me.hub(rig, rx, zenoh).await });
        LiveTx { tx, counters: self.counters.clone() }
    }

    async fn hub(
        self: Arc<Self>,
        rig: Arc<str>,
        mut rx: mpsc::Receiver<Vec<LoopSample>>,
        zenoh: Option<(Arc<Lane>, ZenohFeed)>,
    ) {
        let Some(streams) = self.rigs.get(&*rig) else { return };
        let mut windows: HashMap<u32, Option<Window>> = RATES.iter().map(|&hz| (hz, None)).collect();
        let mut last_tick: Option<u64> = None;
        // The experiment the arm ran last, until the rig is idle again.
        let mut last_experiment = 0u64;
        while let Some(mut batch) = rx.recv().await {
            // Every tick has a sample: a jump in `tick` means the live path lost samples
            // (the loop skipped live-only ones, or a batch was dropped here). Say so on the
            // first sample after the gap (live copies only; the stored record is separate).
            for l in batch.iter_mut() {
                if last_tick.is_some_and(|t| l.tick != t + 1) {
                    l.sample.flags |= flags::GAP;
                }
                last_tick = Some(l.tick);
                // The safe stop after an experiment is that experiment's arm: its samples
                // go to its audience, not to every viewer as the idle arm's do.
                match (l.experiment, l.phase) {
                    (0, rt_core::rt::Phase::Stopping) if last_experiment != 0 => l.experiment = last_experiment,
                    (0, _) => last_experiment = 0,
                    (e, _) => last_experiment = e,
                }
            }
            // A private lane publishes the idle arm only.
            let public: std::borrow::Cow<'_, [LoopSample]> = match &zenoh {
                Some((lane, _)) if lane.private && batch.iter().any(|l| l.experiment != 0) => {
                    batch.iter().filter(|l| l.experiment == 0).copied().collect::<Vec<_>>().into()
                }
                _ => batch.as_slice().into(),
            };
            let zenoh_wanted = !public.is_empty() && streams.zenoh_watched.load(Ordering::Relaxed);
            if let Some((lane, feed)) = zenoh.as_ref().filter(|_| zenoh_wanted) {
                match lane.route(&public) {
                    // A paced tick: straight to the publisher, no further task hop.
                    Route::Direct(json) => lane.publish(json),
                    // A burst (an unpaced run): fewer, larger messages, paced by the
                    // publisher task; a few fit Zenoh's transmission queue where hundreds
                    // would overflow it.
                    Route::Burst => {
                        let n = public.len().div_ceil(MAX_ZENOH_FRAME);
                        for (i, chunk) in public.chunks(MAX_ZENOH_FRAME).enumerate() {
                            let last = i + 1 == n;
                            let json = wire::json_full(&rig, chunk).into_bytes();
                            if feed.try_send((lane.clone(), json, last)).is_err() {
                                self.counters.zenoh_dropped.fetch_add(1, Ordering::Relaxed);
                                if last {
                                    lane.batch_done();
                                }
                            }
                        }
                    }
                    Route::Done => {}
                }
            }
            for chunk in batch.chunks(MAX_FRAME) {
                let (full, per_sample) = (streams.full.receiver_count() > 0, streams.per_sample.receiver_count() > 0);
                if !(full || per_sample) {
                    continue;
                }
                let audience = self.audience_of(chunk);
                if full {
                    let mono_ns = chunk[0].wake_ns;
                    let json = wire::json_full(&rig, chunk);
                    let audience = audience.clone();
                    let f =
                        Frame { json: json.into(), binary: Bytes::from(wire::binary_full(chunk)), mono_ns, audience };
                    let _ = streams.full.send(Arc::new(f));
                }
                if per_sample {
                    let messages = chunk
                        .iter()
                        .map(|l| {
                            let json = serde_json::to_vec(&wire::WireSample::from(l)).unwrap_or_default();
                            (self.unix_ns(l.wake_ns), Bytes::from(json))
                        })
                        .collect();
                    let _ = streams.per_sample.send(Arc::new(SampleMessages { messages, audience }));
                }
            }
            for (&hz, slot) in windows.iter_mut() {
                let factor = u64::from(500 / hz);
                let tx = &streams.decimated[&hz];
                for l in &batch {
                    // Windows are aligned on the tick counter, so every viewer sees the same ones.
                    match slot {
                        Some(w) if l.tick / factor == w.tick / factor && l.experiment == w.experiment => w.add(l),
                        _ => {
                            if let Some(done) = slot.take() {
                                self.emit(tx, &rig, &done, l.wake_ns);
                            }
                            *slot = Some(Window::start(l));
                        }
                    }
                    if let Some(w) = slot {
                        if u64::from(w.n) == factor {
                            self.emit(tx, &rig, w, l.wake_ns);
                            *slot = None;
                        }
                    }
                }
            }
        }
    }

    /// Publishes an event to WebSocket viewers (and, through its subscriber, Zenoh). An
    /// experiment's event goes to that experiment's audience; a rig's state to everyone, the
    /// experiment it names to its audience only.
    pub fn event(&self, frame: EventFrame) {
        let audience = frame.experiment.map(|id| self.audience(id));
        let redacted = (frame.event == "rig-state" && frame.experiment.is_some()).then(|| {
            let mut r = frame.clone();
            r.experiment = None;
            if let Some(d) = r.detail.as_object_mut() {
                d.remove("experiment");
            }
            serde_json::to_string(&r).unwrap_or_default().into()
        });
        self.send_event_redacted(frame, audience, redacted);
    }

    /// Publishes an event for one user (and staff) only, e.g. their slot is ending.
    pub fn event_for(&self, frame: EventFrame, user: Option<&str>) {
        let audience = user.map(|u| Arc::new(Audience { owner: u.into(), shared: Vec::new() }));
        self.send_event(frame, audience);
    }

    fn send_event(&self, frame: EventFrame, audience: Option<Arc<Audience>>) {
        self.send_event_redacted(frame, audience, None);
    }

    fn send_event_redacted(&self, frame: EventFrame, audience: Option<Arc<Audience>>, redacted: Option<Utf8Bytes>) {
        self.counters.events.fetch_add(1, Ordering::Relaxed);
        let json = serde_json::to_string(&frame).unwrap_or_default();
        let e = Event {
            rig: frame.rig.clone(),
            experiment: frame.experiment,
            json: json.into(),
            frame,
            audience,
            redacted,
        };
        let _ = self.events.send(Arc::new(e));
    }

    fn emit(&self, tx: &broadcast::Sender<Arc<Frame>>, rig: &str, w: &Window, mono_ns: u64) {
        if tx.receiver_count() == 0 {
            return;
        }
        let ws = std::slice::from_ref(w);
        let audience = ExperimentId::from_loop(w.experiment).map(|e| self.audience(e));
        let f = Frame {
            json: wire::json_decimated(rig, ws, mono_ns).into(),
            binary: Bytes::from(wire::binary_decimated(ws, mono_ns)),
            mono_ns,
            audience,
        };
        let _ = tx.send(Arc::new(f));
    }
}

/// The wall clock, ns since the UNIX epoch.
pub fn unix_now_ns() -> i128 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i128)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rt_core::rt::Phase;
    use rt_core::sample::Sample;

    fn ls(tick: u64) -> LoopSample {
        LoopSample { tick, wake_ns: tick, experiment: 0, phase: Phase::Idle, sample: Sample::default() }
    }

    #[tokio::test]
    async fn a_jump_in_tick_is_flagged_on_the_live_stream() {
        let live = Live::new(&["sim".to_string()]);
        let mut rx = live.rigs["sim"].full.subscribe();
        let tx = live.start_hub("sim", None);
        tx.offer((10..13).map(ls).collect());
        tx.offer((20..22).map(ls).collect()); // ticks 13-19 never reached the hub
        let mut seen = Vec::new();
        while seen.len() < 5 {
            let f = tokio::time::timeout(std::time::Duration::from_secs(10), rx.recv()).await.unwrap().unwrap();
            let j: serde_json::Value = serde_json::from_str(f.json.as_str()).unwrap();
            for s in j["samples"].as_array().unwrap() {
                seen.push((s["tick"].as_u64().unwrap(), s["flags"].as_u64().unwrap() as u32 & flags::GAP));
            }
        }
        assert_eq!(seen, vec![(10, 0), (11, 0), (12, 0), (20, flags::GAP), (21, 0)]);
    }
}
