//! A rig: its real-time loop thread, its drain thread ([`super::drain`]) and the queue of
//! realtime jobs it runs one at a time. Everything the rest of the gateway does to a rig
//! goes through the methods here: the command queue into the loop, the job queue and the
//! job on the arm are private, so their rules (one job at a time; the payload changes only
//! while idle; a fault clears only when latched) hold in one place.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use rt_core::experiment::ExperimentSpec;
use rt_core::params::Payload;
use rt_core::rt::thread::{RtThread, ThreadConfig};
use rt_core::rt::{
    Experiment, LoopConfig, Pacing, Phase, RtCommand, RtLoop, RtPorts, SafetyLimits, SimBackend, Snapshot, SpinClock,
};
use rt_core::sim::SimArm;
use tokio::sync::{oneshot, Notify};

use super::drain::{drain_loop, Active, Drain, RtResult, BATCH};
use crate::config::{NodeLink, RigConfig, RigKind, RigPacing};
use crate::domain::ExperimentId;
use crate::live::camera::Camera;
use crate::live::hub::{Live, LiveTx};
use crate::store::{Recorder, SampleSink};

/// The loop counts as stalled when its tick has not moved for this long.
const STALLED_AFTER: Duration = Duration::from_secs(1);

/// Why a rig refused a command.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("the rig's command queue is full; try again")]
    QueueFull,
    #[error("rig {rig:?} is {state}: {what} only while it is idle")]
    Busy { rig: String, state: &'static str, what: &'static str },
    #[error("rig {rig:?} is {state}: nothing to clear")]
    NothingToClear { rig: String, state: &'static str },
}

/// What the job runner says of a queued job.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pick {
    /// Start it now.
    Run,
    /// Not yet: leave it queued.
    Wait,
    /// It will never run (its lease is over): take it out.
    Drop,
}

/// One rig.
pub struct Rig {
    id: String,
    kind: RigKind,
    pacing: RigPacing,
    /// A real rig's link figures (the hardware backend writes them on the tick).
    hw_stats: Option<Arc<hw::HwStats>>,
    /// A real rig's node address or device.
    node: Option<String>,
    commands: Mutex<rtrb::Producer<RtCommand>>,
    snapshot: Mutex<triple_buffer::Output<Snapshot>>,
    active: Arc<Mutex<Option<Active>>>,
    /// Where a run's samples go (through its `Recorder`).
    sink: SampleSink,
    /// Realtime jobs waiting, oldest first.
    queue: Mutex<VecDeque<ExperimentId>>,
    queued: Notify,
    /// The realtime job on the arm now.
    current: Mutex<Option<ExperimentId>>,
    payload: Mutex<Payload>,
    thread: Mutex<Option<RtThread<SpinClock>>>,
    drain: Mutex<Option<JoinHandle<()>>>,
    stop_drain: Arc<AtomicBool>,
    /// (tick, when it last changed), for the health check.
    last_tick: Mutex<(u64, Instant)>,
    /// The rig's camera, if it has one.
    camera: Option<Arc<Camera>>,
    /// The loop's doorbell (its rings are a figure of `/metrics`).
    doorbell: Arc<rt_core::rt::Doorbell>,
}

impl std::fmt::Debug for Rig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Rig").field("id", &self.id).finish_non_exhaustive()
    }
}

pub(super) fn idle_arm(payload: &Payload) -> Box<SimBackend> {
    let spec = ExperimentSpec { payload: *payload, ..ExperimentSpec::default() };
    let arm = SimArm::from_model(&spec.model(), &spec.arm, &spec.sensors, 0, rt_core::sim::DEFAULT_SUBSTEPS);
    Box::new(SimBackend::new(arm, Pacing::Paced))
}

/// What a rig needs from the gateway around it.
#[derive(Debug, Clone)]
pub struct RigDeps {
    pub rt_priority: Option<i32>,
    pub heartbeat_ms: u64,
    pub limits: SafetyLimits,
    pub sink: SampleSink,
    pub live: Arc<Live>,
}

impl Rig {
    /// Starts the rig's loop and drain threads.
    pub fn start(
        cfg: &RigConfig,
        deps: RigDeps,
        live_tx: LiveTx,
        camera: Option<Arc<Camera>>,
    ) -> std::io::Result<Arc<Self>> {
        let limits = SafetyLimits { heartbeat_timeout_ns: deps.heartbeat_ms * 1_000_000, ..deps.limits };
        let lcfg = LoopConfig { limits, ..LoopConfig::default() };
        let (backend, hw_stats): (Box<dyn rt_core::rt::Backend>, _) = match &cfg.hw {
            None => (idle_arm(&cfg.payload), None),
            Some(h) => {
                let link: Box<dyn hw::link::Link> = match &h.link {
                    NodeLink::Udp(addr) => Box::new(hw::link::udp::UdpLink::to(*addr)?),
                    NodeLink::Serial(path) => Box::new(hw::link::serial::SerialLink::lazy(path)),
                };
                let stats = Arc::new(hw::HwStats::default());
                (Box::new(hw::HwBackend::new(link, h.calibration, h.limits, stats.clone())), Some(stats))
            }
        };
        let clock = SpinClock::new(u64::from(cfg.spin_us) * 1000);
        let (lp, ports) = RtLoop::new(backend, cfg.payload, lcfg, clock);
        let RtPorts { commands, samples, events, garbage, snapshot, heartbeat, doorbell } = ports;
        let active: Arc<Mutex<Option<Active>>> = Arc::new(Mutex::new(None));
        let stop = Arc::new(AtomicBool::new(false));
        let drain = {
            let d = Drain {
                rig: cfg.id.clone(),
                samples,
                events,
                garbage,
                heartbeat,
                doorbell: doorbell.clone(),
                active: active.clone(),
                stop: stop.clone(),
                live_tx,
                live: deps.live,
                camera: camera.clone(),
            };
            std::thread::Builder::new().name(format!("drain-{}", cfg.id)).spawn(move || drain_loop(d))?
        };
        let prio = deps.rt_priority;
        let th = RtThread::spawn(lp, ThreadConfig { fifo_priority: prio, lock_memory: prio.is_some(), cpu: cfg.cpu })?;
        let rig = Arc::new(Self {
            id: cfg.id.clone(),
            kind: cfg.kind,
            pacing: cfg.pacing,
            hw_stats,
            node: cfg.hw.as_ref().map(|h| match &h.link {
                NodeLink::Udp(a) => a.to_string(),
                NodeLink::Serial(p) => p.display().to_string(),
            }),
            commands: Mutex::new(commands),
            snapshot: Mutex::new(snapshot),
            active,
            sink: deps.sink,
            queue: Mutex::new(VecDeque::new()),
            queued: Notify::new(),
            current: Mutex::new(None),
            payload: Mutex::new(cfg.payload),
            thread: Mutex::new(Some(th)),
            drain: Mutex::new(Some(drain)),
            stop_drain: stop,
            last_tick: Mutex::new((0, Instant::now())),
            camera,
            doorbell,
        });
        // Wait (bounded) until the loop thread says what scheduling it got.
        let deadline = Instant::now() + Duration::from_secs(2);
        while !rig.snapshot().rt.applied && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(1));
        }
        Ok(rig)
    }

    pub fn id(&self) -> &str {
        &self.id
    }
    /// The rig's camera, if it has one.
    pub fn camera(&self) -> Option<&Arc<Camera>> {
        self.camera.as_ref()
    }

    /// Times the loop has woken its drain: every paced tick while anyone watches or it is
    /// not idle, every `QUIET_RING_TICKS` ticks while idle and unwatched, none while an
    /// unpaced run goes (its drain polls).
    pub fn doorbell_rings(&self) -> u64 {
        self.doorbell.rings()
    }

    pub fn kind(&self) -> RigKind {
        self.kind
    }
    /// A real rig's link figures, and where its node is.
    pub fn link(&self) -> Option<(hw::HwSnapshot, &str)> {
        Some((self.hw_stats.as_ref()?.snapshot(), self.node.as_deref()?))
    }
    /// Realtime jobs run unpaced (see [`RigPacing::Unpaced`]).
    pub fn pacing(&self) -> Pacing {
        match self.pacing {
            RigPacing::Paced => Pacing::Paced,
            RigPacing::Unpaced => Pacing::Unpaced,
        }
    }

    pub fn snapshot(&self) -> Snapshot {
        *self.snapshot.lock().expect("snapshot lock").read()
    }

    pub fn mounted_payload(&self) -> Payload {
        *self.payload.lock().expect("payload lock")
    }

    /// Whether the loop's tick has moved within the last second.
    pub fn loop_ticking(&self) -> bool {
        let tick = self.snapshot().tick;
        let mut last = self.last_tick.lock().expect("tick lock");
        if tick != last.0 {
            *last = (tick, Instant::now());
            return true;
        }
        last.1.elapsed() < STALLED_AFTER
    }

    fn send(&self, cmd: RtCommand) -> Result<(), RigError> {
        self.commands.lock().expect("command lock").push(cmd).map_err(|_| RigError::QueueFull)
    }

    /// E-stop: 0 V in the next tick; the fault latches until cleared.
    pub fn estop(&self) -> Result<(), RigError> {
        self.send(RtCommand::EStop)
    }

    /// Clears a latched fault (the loop refuses while its safe stop is still under way).
    pub fn clear_fault(&self) -> Result<(), RigError> {
        let phase = self.snapshot().phase;
        if phase != Phase::Faulted {
            return Err(RigError::NothingToClear { rig: self.id.clone(), state: phase.as_str() });
        }
        self.send(RtCommand::ClearFault)
    }

    /// Stops experiment `id` safely, if it is the one on the arm.
    pub fn abort(&self, id: ExperimentId) -> Result<(), RigError> {
        self.send(RtCommand::Abort { id: id.to_loop() })
    }

    /// Waits (bounded) until the arm has finished the safe stop of a previous run: the loop
    /// closes a record at once when a run is aborted, but ramps the arm down before it takes
    /// the next one. Returns the phase it ended in.
    pub async fn wait_until_stopped(&self, limit: Duration) -> Phase {
        let deadline = Instant::now() + limit;
        loop {
            let phase = self.snapshot().phase;
            if !matches!(phase, Phase::Stopping | Phase::Settling) || Instant::now() >= deadline {
                return phase;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
    }

    /// Starts a realtime experiment; the receiver resolves when its record is final.
    pub(crate) fn run(
        &self,
        exp: Box<Experiment>,
        progress: Arc<AtomicU64>,
        target: f64,
    ) -> Result<oneshot::Receiver<RtResult>, RigError> {
        let (tx, rx) = oneshot::channel();
        // Ids come from the store (positive); the loop's 0 would match no sample.
        let id = ExperimentId::from_loop(exp.id).unwrap_or(ExperimentId(0));
        *self.active.lock().expect("active lock") = Some(Active {
            rec: Recorder::new(id, self.sink.clone(), target, BATCH),
            target,
            offset: 0.0,
            progress,
            done: Some(tx),
        });
        if let Err(e) = self.send(RtCommand::Start(exp)) {
            *self.active.lock().expect("active lock") = None;
            return Err(e);
        }
        Ok(rx)
    }

    /// Mounts a payload: only while the arm is idle and no realtime job holds it.
    pub fn set_payload(&self, p: Payload) -> Result<(), RigError> {
        let phase = self.snapshot().phase;
        if phase != Phase::Idle || self.current().is_some() {
            return Err(RigError::Busy { rig: self.id.clone(), state: phase.as_str(), what: "the payload changes" });
        }
        self.send(RtCommand::SetPayload { payload: p, backend: Some(idle_arm(&p)) })?;
        *self.payload.lock().expect("payload lock") = p;
        Ok(())
    }

    /// Adds a realtime job to the queue; returns its position (0: next).
    pub fn enqueue(&self, id: ExperimentId) -> u64 {
        let mut q = self.queue.lock().expect("queue lock");
        q.push_back(id);
        let pos = q.len() as u64 - 1;
        drop(q);
        self.queued.notify_one();
        pos
    }

    /// Takes a queued job out; false if it is not queued here.
    pub fn dequeue(&self, id: ExperimentId) -> bool {
        let mut q = self.queue.lock().expect("queue lock");
        match q.iter().position(|x| *x == id) {
            Some(p) => q.remove(p).is_some(),
            None => false,
        }
    }

    /// Jobs ahead of `id` in the queue.
    pub fn position(&self, id: ExperimentId) -> Option<u64> {
        self.queue.lock().expect("queue lock").iter().position(|x| *x == id).map(|p| p as u64)
    }

    /// Realtime jobs waiting.
    pub fn queue_len(&self) -> usize {
        self.queue.lock().expect("queue lock").len()
    }

    /// The queue, oldest first.
    pub fn queued(&self) -> Vec<ExperimentId> {
        self.queue.lock().expect("queue lock").iter().copied().collect()
    }

    /// Waits for the first queued job `pick` lets run and marks it as the one on the arm.
    /// Jobs `pick` says will never run leave the queue and are returned as dropped, for the
    /// caller to record. `pick` runs under the queue's lock: it must not touch the queue.
    pub async fn next_job(&self, pick: impl Fn(ExperimentId) -> Pick) -> (ExperimentId, Pick) {
        loop {
            let notified = self.queued.notified();
            {
                let mut q = self.queue.lock().expect("queue lock");
                let mut found = None;
                for (i, id) in q.iter().enumerate() {
                    match pick(*id) {
                        Pick::Wait => {}
                        p => {
                            found = Some((i, *id, p));
                            break;
                        }
                    }
                }
                if let Some((i, id, p)) = found {
                    q.remove(i);
                    if p == Pick::Run {
                        *self.current.lock().expect("current lock") = Some(id);
                    }
                    return (id, p);
                }
            }
            notified.await;
        }
    }

    /// Something a queued job waits for has changed (the lease): look at the queue again.
    pub fn wake(&self) {
        self.queued.notify_one();
    }

    /// The realtime job on the arm now.
    pub fn current(&self) -> Option<ExperimentId> {
        *self.current.lock().expect("current lock")
    }

    /// The job on the arm has ended (recorded).
    pub fn job_done(&self) {
        *self.current.lock().expect("current lock") = None;
    }

    /// Stops the loop safely (a running experiment is aborted first), then the drain.
    pub fn shutdown(&self) {
        if let Some(th) = self.thread.lock().expect("thread lock").take() {
            let _ = th.stop();
        }
        // Let the drain see the final events, then stop it.
        std::thread::sleep(Duration::from_millis(20));
        self.stop_drain.store(true, Ordering::Release);
        self.doorbell.ring(); // the loop has stopped: nothing else wakes the drain now
        if let Some(d) = self.drain.lock().expect("drain lock").take() {
            let _ = d.join();
        }
    }
}
