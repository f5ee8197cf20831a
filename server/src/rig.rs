//! A rig: its real-time loop thread, the drain thread that empties the loop's rings, and
//! the queue of realtime jobs it runs one at a time.
//!
//! The drain thread is the only consumer of the loop's sample and event rings. It beats the
//! heartbeat, routes a running experiment's recorded samples to the store in batches (and
//! keeps them for the metrics), hands finished boxes back for dropping, and reports the
//! end of an experiment to whoever waits for it. It is an ordinary thread: it may block on
//! the store; the 16 s ring in front of it absorbs that, and if it ever does not, the loop
//! fails the experiment loudly rather than losing samples.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use rt_core::metrics::{Accumulator, Metrics};
use rt_core::params::Payload;
use rt_core::rt::clock::monotonic_ns;
use rt_core::rt::thread::{RtThread, ThreadConfig};
use rt_core::rt::{
    Experiment, LoopConfig, MonotonicClock, Outcome, Pacing, RtCommand, RtEvent, RtLoop, RtPorts, SafetyLimits,
    SimBackend, Snapshot, Trip,
};
use rt_core::runner::ExperimentSpec;
use rt_core::sample::Sample;
use rt_core::sim::SimArm;
use tokio::sync::{oneshot, Notify};

use crate::config::RigConfig;
use crate::store::SampleSink;
use crate::telemetry::{Live, LiveTx};
use crate::wire::EventFrame;

/// Samples per store batch from the drain.
const BATCH: usize = 500;

/// What the drain reports when a realtime experiment ends.
#[derive(Debug)]
pub struct RtResult {
    pub outcome: Result<Outcome, &'static str>,
    pub metrics: Metrics,
    pub recorded: u64,
}

struct Active {
    id: i64,
    buf: Vec<Sample>,
    acc: Accumulator,
    /// Samples routed to the store.
    count: u64,
    progress: Arc<AtomicU64>,
    done: Option<oneshot::Sender<RtResult>>,
}

/// One rig.
pub struct Rig {
    pub id: String,
    pub kind: String,
    /// Realtime jobs run unpaced (see [`RigConfig::unpaced`]).
    pub unpaced: bool,
    commands: Mutex<rtrb::Producer<RtCommand>>,
    snapshot: Mutex<triple_buffer::Output<Snapshot>>,
    active: Arc<Mutex<Option<Active>>>,
    pub queue: Mutex<VecDeque<i64>>,
    pub notify: Notify,
    pub current: Mutex<Option<i64>>,
    payload: Mutex<Payload>,
    thread: Mutex<Option<RtThread<MonotonicClock>>>,
    drain: Mutex<Option<JoinHandle<()>>>,
    stop_drain: Arc<AtomicBool>,
    last_trip: Arc<Mutex<Option<Trip>>>,
}

impl std::fmt::Debug for Rig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Rig").field("id", &self.id).finish_non_exhaustive()
    }
}

fn idle_arm(payload: &Payload) -> Box<SimBackend> {
    let spec = ExperimentSpec { payload: *payload, ..ExperimentSpec::default() };
    let arm = SimArm::from_model(&spec.model(), &spec.arm, &spec.sensors, 0, rt_core::sim::DEFAULT_SUBSTEPS);
    Box::new(SimBackend::new(arm, Pacing::Paced))
}

impl Rig {
    /// Starts the rig's loop and drain threads.
    pub fn start(
        cfg: &RigConfig,
        rt_priority: Option<i32>,
        heartbeat_ms: u64,
        limits: SafetyLimits,
        sink: SampleSink,
        live_tx: LiveTx,
        live: Arc<Live>,
    ) -> std::io::Result<Arc<Self>> {
        let limits = SafetyLimits { heartbeat_timeout_ns: heartbeat_ms * 1_000_000, ..limits };
        let lcfg = LoopConfig { limits, ..LoopConfig::default() };
        let (lp, ports) = RtLoop::new(idle_arm(&cfg.payload), cfg.payload, lcfg, MonotonicClock);
        let RtPorts { commands, samples, events, garbage, snapshot, heartbeat } = ports;
        let th = RtThread::spawn(
            lp,
            ThreadConfig { fifo_priority: rt_priority, lock_memory: rt_priority.is_some(), cpu: None },
        )?;
        let active: Arc<Mutex<Option<Active>>> = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let last_trip = Arc::new(Mutex::new(None));
        let drain = {
            let (active, stop, last_trip, rig) = (active.clone(), stop.clone(), last_trip.clone(), cfg.id.clone());
            std::thread::Builder::new().name(format!("drain-{}", cfg.id)).spawn(move || {
                drain_loop(Drain {
                    rig,
                    samples,
                    events,
                    garbage,
                    heartbeat,
                    active,
                    sink,
                    stop,
                    last_trip,
                    live_tx,
                    live,
                })
            })?
        };
        let rig = Arc::new(Self {
            id: cfg.id.clone(),
            kind: cfg.kind.clone(),
            unpaced: cfg.unpaced,
            commands: Mutex::new(commands),
            snapshot: Mutex::new(snapshot),
            active,
            queue: Mutex::new(VecDeque::new()),
            notify: Notify::new(),
            current: Mutex::new(None),
            payload: Mutex::new(cfg.payload),
            thread: Mutex::new(Some(th)),
            drain: Mutex::new(Some(drain)),
            stop_drain: stop,
            last_trip,
        });
        // Wait (bounded) until the loop thread says what scheduling it got.
        let deadline = std::time::Instant::now() + Duration::from_secs(2);
        while !rig.snapshot().rt.applied && std::time::Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(rig)
    }

    pub fn snapshot(&self) -> Snapshot {
        *self.snapshot.lock().expect("snapshot lock").read()
    }

    pub fn mounted_payload(&self) -> Payload {
        *self.payload.lock().expect("payload lock")
    }

    /// Sends a command to the loop.
    pub fn send(&self, cmd: RtCommand) -> Result<(), &'static str> {
        self.commands.lock().expect("command lock").push(cmd).map_err(|_| "the rig's command queue is full")
    }

    /// Starts a realtime experiment; the receiver resolves when its record is final.
    pub fn run(
        &self,
        exp: Box<Experiment>,
        progress: Arc<AtomicU64>,
        target: f64,
    ) -> Result<oneshot::Receiver<RtResult>, &'static str> {
        let (tx, rx) = oneshot::channel();
        let id = exp.id as i64;
        {
            let mut a = self.active.lock().expect("active lock");
            *a = Some(Active {
                id,
                buf: Vec::with_capacity(BATCH),
                acc: Accumulator::new(target),
                count: 0,
                progress,
                done: Some(tx),
            });
        }
        if let Err(e) = self.send(RtCommand::Start(exp)) {
            *self.active.lock().expect("active lock") = None;
            return Err(e);
        }
        Ok(rx)
    }

    /// Mounts a payload (the loop refuses unless idle).
    pub fn set_payload(&self, p: Payload) -> Result<(), &'static str> {
        self.send(RtCommand::SetPayload { payload: p, backend: Some(idle_arm(&p)) })?;
        *self.payload.lock().expect("payload lock") = p;
        Ok(())
    }

    pub fn last_trip(&self) -> Option<Trip> {
        *self.last_trip.lock().expect("trip lock")
    }

    /// Stops the loop safely (a running experiment is aborted first), then the drain.
    pub fn shutdown(&self) {
        if let Some(th) = self.thread.lock().expect("thread lock").take() {
            let _ = th.stop();
        }
        // Let the drain see the final events, then stop it.
        std::thread::sleep(Duration::from_millis(20));
        self.stop_drain.store(true, Ordering::Release);
        if let Some(d) = self.drain.lock().expect("drain lock").take() {
            let _ = d.join();
        }
    }
}

struct Drain {
    rig: String,
    samples: rtrb::Consumer<rt_core::rt::LoopSample>,
    events: rtrb::Consumer<RtEvent>,
    garbage: rtrb::Consumer<rt_core::rt::Garbage>,
    heartbeat: Arc<AtomicU64>,
    active: Arc<Mutex<Option<Active>>>,
    sink: SampleSink,
    stop: Arc<AtomicBool>,
    last_trip: Arc<Mutex<Option<Trip>>>,
    live_tx: LiveTx,
    live: Arc<Live>,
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
        for ls in batch.iter().filter(|ls| ls.phase.recorded() && ls.experiment == a.id as u64) {
            a.buf.push(ls.sample);
            a.acc.push(&ls.sample);
            a.count += 1;
            a.progress.store(ls.sample.seq + 1, Ordering::Relaxed);
            if a.buf.len() >= BATCH {
                let b = std::mem::replace(&mut a.buf, Vec::with_capacity(BATCH));
                if let Err(e) = d.sink.blocking_send(a.id, b) {
                    tracing::error!(rig = d.rig, error = %e, "cannot store samples");
                }
            }
        }
    }
    drop(guard);
    // Live viewers get everything, through a channel that never blocks the drain.
    d.live_tx.offer(batch);
}

fn drain_loop(mut d: Drain) {
    loop {
        let stopping = d.stop.load(Ordering::Acquire);
        d.heartbeat.store(monotonic_ns(), Ordering::Release);
        pump_samples(&mut d);
        handle_events(&mut d);
        while d.garbage.pop().is_ok() {}
        if stopping {
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Acts on the loop's events, in order.
fn handle_events(d: &mut Drain) {
    while let Ok(ev) = d.events.pop() {
        match ev {
            RtEvent::Ended { id, outcome, samples: n, .. } => {
                // The loop pushed the experiment's last samples before this event, maybe
                // after the pump above: take them first, or the record would lose its tail.
                pump_samples(d);
                finish(&d.active, &d.sink, id, Ok(outcome), n)
            }
            RtEvent::Rejected { what: "start", id, reason } => finish(&d.active, &d.sink, id, Err(reason), 0),
            RtEvent::Trip(t) => {
                tracing::warn!(
                    rig = d.rig,
                    cause = t.cause.as_str(),
                    tick = t.tick,
                    value = t.value,
                    detail = t.detail,
                    "safety trip"
                );
                *d.last_trip.lock().expect("trip lock") = Some(t);
                let mut e = EventFrame::new(&d.rig, "trip", (t.experiment != 0).then_some(t.experiment as i64));
                e.detail = serde_json::to_value(crate::dto::FaultDto::from(t)).unwrap_or_default();
                d.live.event(e);
            }
            RtEvent::Rejected { what, id, reason } => {
                tracing::info!(rig = d.rig, what, id, reason, "command refused by the loop")
            }
            RtEvent::Phase { phase, experiment, tick } => {
                let mut e = EventFrame::new(&d.rig, "rig-state", None);
                e.status = Some(phase.as_str().into());
                e.detail = serde_json::json!({"tick": tick, "experiment": (experiment != 0).then_some(experiment)});
                d.live.event(e);
            }
            _ => {}
        }
    }
}

fn finish(active: &Mutex<Option<Active>>, sink: &SampleSink, id: u64, outcome: Result<Outcome, &'static str>, n: u64) {
    let mut guard = active.lock().expect("active lock");
    let Some(mut a) = guard.take_if(|a| a.id as u64 == id) else { return };
    if !a.buf.is_empty() {
        let _ = sink.blocking_send(a.id, std::mem::take(&mut a.buf));
    }
    // Never report success on a record with a gap.
    let outcome = match outcome {
        Ok(Outcome::Succeeded) if a.count != n => {
            tracing::error!(id, stored = a.count, pushed = n, "the record of a realtime experiment is incomplete");
            Ok(Outcome::Failed("the stored record is incomplete: samples were lost between the loop and the store"))
        }
        o => o,
    };
    if let Some(done) = a.done.take() {
        let _ = done.send(RtResult { outcome, metrics: a.acc.finish(), recorded: n });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::{NewExperiment, Store};
    use rt_core::rt::{Clock, ManualClock, TICK_NS};

    /// The loop may push an experiment's last samples and then its end between two pumps of
    /// the drain. Here the whole experiment happens between two pumps: handling its end must
    /// still store every sample (this once lost the tail of unpaced runs).
    #[tokio::test(flavor = "multi_thread")]
    async fn an_experiment_that_ends_between_two_pumps_keeps_every_sample() {
        let dir = std::env::temp_dir().join(format!("rig-gw-drain-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir).await.unwrap();
        let spec = ExperimentSpec { duration_s: 0.2, ..ExperimentSpec::default() };
        let new = NewExperiment {
            rig: "sim".into(),
            owner: "test".into(),
            pacing: "realtime".into(),
            request: "{}".into(),
            derived: "{}".into(),
            stability: "{}".into(),
            ticks: spec.ticks(),
        };
        let id = store.insert(new).await.unwrap();

        // Run the whole experiment by hand, reading nothing.
        let clock = ManualClock::new(1_000_000_000);
        let payload = Payload::default();
        let (mut lp, ports) = RtLoop::new(idle_arm(&payload), payload, LoopConfig::default(), clock.clone());
        let RtPorts { mut commands, samples, events, garbage, heartbeat, .. } = ports;
        let exp = Experiment::simulated(id as u64, &spec, Pacing::Unpaced).unwrap();
        let (done, result) = oneshot::channel();
        let active = Arc::new(Mutex::new(Some(Active {
            id,
            buf: Vec::new(),
            acc: Accumulator::new(spec.trajectory.target()),
            count: 0,
            progress: Arc::new(AtomicU64::new(0)),
            done: Some(done),
        })));
        assert!(commands.push(RtCommand::Start(exp)).is_ok());
        let mut ticks = 0;
        while ticks < 5 || lp.phase() != rt_core::rt::Phase::Idle {
            clock.advance(TICK_NS);
            heartbeat.store(clock.now_ns(), Ordering::Release);
            lp.step(clock.now_ns());
            ticks += 1;
            assert!(ticks < 10_000, "the experiment never ended");
        }

        let live = Live::new(&["sim".to_string()]);
        let mut d = Drain {
            rig: "sim".into(),
            samples,
            events,
            garbage,
            heartbeat,
            active,
            sink: store.sink(),
            stop: Arc::new(AtomicBool::new(false)),
            last_trip: Arc::new(Mutex::new(None)),
            live_tx: live.start_hub("sim", None),
            live: live.clone(),
        };
        // The events first, as if the pump before them had found the ring empty.
        tokio::task::spawn_blocking(move || handle_events(&mut d)).await.unwrap();
        let r = result.await.unwrap();
        assert!(matches!(r.outcome, Ok(Outcome::Succeeded)), "{:?}", r.outcome);
        assert_eq!(r.recorded, spec.ticks());
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while store.sample_count(id).await.unwrap() < spec.ticks() {
            assert!(std::time::Instant::now() < deadline, "samples not stored");
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        assert_eq!(store.sample_count(id).await.unwrap(), spec.ticks());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
