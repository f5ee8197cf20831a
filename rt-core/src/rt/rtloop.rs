//! The 500 Hz loop itself: one [`RtLoop::step`] per tick, driven by the thread in
//! [`super::thread`] or by hand in tests.
//!
//! A tick: poll commands (bounded, never waiting) -> heartbeat and overrun checks -> read the
//! backend -> phase logic (idle, arming, running, settling, stopping, faulted) -> safety
//! supervisor -> write the backend -> push the sample -> publish the snapshot. Nothing in it
//! blocks, allocates, locks or logs: everything leaves through wait-free SPSC rings (samples,
//! events, and "garbage": boxes the tick is done with, dropped by the consumer so the tick
//! never frees memory) and a triple-buffered snapshot.
//!
//! Record completeness: samples of a running experiment must all reach the consumer. The
//! sample ring holds `sample_ring` samples (16 s by default); live-only samples (idle,
//! stopping) are pushed only while more than half the ring is free, so they can never crowd
//! out a record. If a recorded sample finds the ring full, the experiment fails at once with
//! that reason and the arm is stopped safely: a record is complete or it is failed, never
//! silently truncated. Unpaced (batch) runs wait for room instead, outside the tick.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

use rtrb::{Consumer, Producer, RingBuffer};

use super::backend::{Backend, Pacing};
use super::clock::Clock;
use super::doorbell::Doorbell;
use super::messages::{
    CommandKind, Experiment, Garbage, LoopSample, Outcome, Phase, RtCommand, RtEvent, RtSched, Snapshot,
};
use super::safety::{SafetyLimits, Supervisor, Trip, TripCause};
use super::timing::TimingStats;
use crate::params::{Payload, TS};
use crate::sample::{flags, Sample};
use crate::signals::Measurement;

/// Tick period, ns.
pub const TICK_NS: u64 = 2_000_000;

/// Loop configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopConfig {
    pub limits: SafetyLimits,
    /// Ticks in `Arming` before the experiment starts.
    pub arming_ticks: u64,
    /// Capacity of the sample ring (>= 500, one second).
    pub sample_ring: usize,
    /// Publish the snapshot every this many ticks (and on every phase change).
    pub snapshot_every: u64,
    /// Check the server's heartbeat while energised.
    pub heartbeat: bool,
    /// Keep raw wake-up latencies (ns, saturating at u32::MAX) for benchmarks: capacity.
    pub latency_log: usize,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            limits: SafetyLimits::default(),
            arming_ticks: 5,
            sample_ring: 8192,
            snapshot_every: 10,
            heartbeat: true,
            latency_log: 0,
        }
    }
}

/// The non-real-time ends of the loop's queues.
pub struct RtPorts {
    pub commands: Producer<RtCommand>,
    pub samples: Consumer<LoopSample>,
    pub events: Consumer<RtEvent>,
    pub garbage: Consumer<Garbage>,
    pub snapshot: triple_buffer::Output<Snapshot>,
    pub heartbeat: Arc<AtomicU64>,
    /// Rung after every tick; the consumer registers its thread and waits on it.
    pub doorbell: Arc<Doorbell>,
}

impl std::fmt::Debug for RtPorts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RtPorts").finish_non_exhaustive()
    }
}

impl RtPorts {
    /// Tells the loop the server is alive (monotonic ns, same clock as the loop's).
    pub fn beat(&self, now_ns: u64) {
        self.heartbeat.store(now_ns, Ordering::Release);
    }
    /// Sends a command; gives it back if the queue is full.
    pub fn send(&mut self, cmd: RtCommand) -> Result<(), RtCommand> {
        self.commands.push(cmd).map_err(|rtrb::PushError::Full(c)| c)
    }
    /// Drops whatever the loop handed back.
    pub fn collect_garbage(&mut self) -> usize {
        let mut n = 0;
        while self.garbage.pop().is_ok() {
            n += 1;
        }
        n
    }
}

const COMMANDS_PER_TICK: usize = 8;

/// The real-time loop.
pub struct RtLoop<C: Clock> {
    clock: C,
    backend: Box<dyn Backend>,
    /// The rig's own backend while an experiment runs on the one it brought.
    parked: Option<Box<dyn Backend>>,
    cfg: LoopConfig,
    sup: Supervisor,
    phase: Phase,
    exp: Option<Box<Experiment>>,
    exp_seq: u64,
    arming_left: u64,
    tick: u64,
    deadline: Option<u64>,
    last_wake: Option<u64>,
    last_meas: Measurement,
    last_v: f64,
    fault: Option<Trip>,
    payload: Payload,
    samples: Producer<LoopSample>,
    events: Producer<RtEvent>,
    garbage: Producer<Garbage>,
    commands: Consumer<RtCommand>,
    snap_in: triple_buffer::Input<Snapshot>,
    snap: Snapshot,
    heartbeat: Arc<AtomicU64>,
    doorbell: Arc<Doorbell>,
    timing: TimingStats,
    latency_log: Vec<u32>,
    shutting_down: bool,
    /// Ticks since the doorbell last rang, and whether an event was pushed since (quiet).
    since_ring: u64,
    evented: bool,
}

impl<C: Clock> std::fmt::Debug for RtLoop<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RtLoop").field("tick", &self.tick).field("phase", &self.phase).finish_non_exhaustive()
    }
}

impl<C: Clock> RtLoop<C> {
    pub fn new(backend: Box<dyn Backend>, payload: Payload, cfg: LoopConfig, clock: C) -> (Self, RtPorts) {
        let (cmd_tx, cmd_rx) = RingBuffer::new(64);
        let (smp_tx, smp_rx) = RingBuffer::new(cfg.sample_ring.max(500));
        let (ev_tx, ev_rx) = RingBuffer::new(1024);
        let (gb_tx, gb_rx) = RingBuffer::new(64);
        let snap =
            Snapshot { backend_kind: backend.kind(), pacing: Some(backend.pacing()), payload, ..Snapshot::default() };
        let (snap_in, snap_out) = triple_buffer::triple_buffer(&snap);
        let heartbeat = Arc::new(AtomicU64::new(clock.now_ns()));
        let doorbell = Arc::new(Doorbell::default());
        let lp = Self {
            sup: Supervisor::new(cfg.limits, TS),
            clock,
            backend,
            parked: None,
            cfg,
            phase: Phase::Idle,
            exp: None,
            exp_seq: 0,
            arming_left: 0,
            tick: 0,
            deadline: None,
            last_wake: None,
            last_meas: Measurement::default(),
            last_v: 0.0,
            fault: None,
            payload,
            samples: smp_tx,
            events: ev_tx,
            garbage: gb_tx,
            commands: cmd_rx,
            snap_in,
            snap,
            heartbeat: heartbeat.clone(),
            doorbell: doorbell.clone(),
            timing: TimingStats::default(),
            latency_log: Vec::with_capacity(cfg.latency_log),
            shutting_down: false,
            since_ring: 0,
            evented: false,
        };
        let ports = RtPorts {
            commands: cmd_tx,
            samples: smp_rx,
            events: ev_rx,
            garbage: gb_rx,
            snapshot: snap_out,
            heartbeat,
            doorbell,
        };
        (lp, ports)
    }

    pub fn clock(&self) -> &C {
        &self.clock
    }
    pub fn clock_mut(&mut self) -> &mut C {
        &mut self.clock
    }
    pub fn phase(&self) -> Phase {
        self.phase
    }
    pub fn pacing(&self) -> Pacing {
        self.backend.pacing()
    }
    /// The next absolute deadline for a paced backend.
    pub fn next_deadline(&self) -> Option<u64> {
        self.deadline
    }
    /// Free room in the sample ring.
    pub fn sample_room(&self) -> usize {
        self.samples.slots()
    }
    pub fn timing(&self) -> &TimingStats {
        &self.timing
    }
    /// Raw wake-up latencies (when `latency_log` > 0).
    pub fn latency_log(&self) -> &[u32] {
        &self.latency_log
    }
    pub fn set_rt_status(&mut self, rt: RtSched) {
        self.snap.rt = rt;
        self.publish();
    }

    /// Asks the loop to stop what it is doing safely before the thread exits.
    pub fn begin_shutdown(&mut self) {
        if !self.shutting_down {
            self.shutting_down = true;
            if self.exp.is_some() {
                self.abort_experiment(0);
            }
        }
    }
    /// Nothing energised any more.
    pub fn quiescent(&self) -> bool {
        matches!(self.phase, Phase::Idle | Phase::Faulted)
    }

    /// One tick, woken at `wake_ns`; then, on a paced backend, rings the consumer's doorbell.
    /// An unpaced burst does not ring: its consumer polls and takes large batches, which is
    /// what a burst needs (a wake per tick would hand the live path thousands of one-sample
    /// batches a second). A quiet consumer (`Doorbell::set_quiet`) of an idle loop is rung
    /// every `QUIET_RING_TICKS` ticks, or at once for an event.
    pub fn step(&mut self, wake_ns: u64) {
        self.tick_once(wake_ns);
        let rings = matches!(self.backend.pacing(), Pacing::Paced | Pacing::External);
        self.doorbell.set_ringing(rings);
        if rings {
            self.since_ring += 1;
            let quiet = self.phase == Phase::Idle && !self.evented && self.doorbell.is_quiet();
            if !quiet || self.since_ring >= super::doorbell::QUIET_RING_TICKS {
                self.doorbell.ring();
                self.since_ring = 0;
                self.evented = false;
            }
        }
    }

    fn tick_once(&mut self, wake_ns: u64) {
        let mut overrun = false;
        if self.backend.pacing() == Pacing::Paced {
            let deadline = self.deadline.unwrap_or(wake_ns);
            let late = wake_ns.saturating_sub(deadline);
            self.timing.wake_latency.record(late);
            if self.latency_log.len() < self.latency_log.capacity() {
                self.latency_log.push(late.min(u64::from(u32::MAX)) as u32);
            }
            if let Some(prev) = self.last_wake {
                self.timing.period_error.record((wake_ns.saturating_sub(prev)).abs_diff(TICK_NS));
            }
            let next = if late >= TICK_NS {
                // Missed at least one whole slot: count it and skip ahead, no catch-up burst.
                overrun = true;
                let skipped = late / TICK_NS;
                self.timing.skipped_deadlines += skipped;
                deadline + (skipped + 1) * TICK_NS
            } else {
                deadline + TICK_NS
            };
            self.deadline = Some(next);
            self.last_wake = Some(wake_ns);
        } else {
            self.deadline = None;
            self.last_wake = None;
        }
        self.timing.ticks += 1;
        if overrun {
            self.timing.overruns += 1;
            self.timing.overrun_streak += 1;
            self.timing.longest_streak = self.timing.longest_streak.max(self.timing.overrun_streak);
        } else {
            self.timing.overrun_streak = 0;
        }
        self.body(wake_ns, overrun);
        let end = self.clock.now_ns();
        self.timing.compute.record(end.saturating_sub(wake_ns));
        self.tick += 1;
        if self.tick.is_multiple_of(self.cfg.snapshot_every.max(1)) {
            self.publish();
        }
    }

    fn body(&mut self, now: u64, overrun: bool) {
        self.poll_commands();
        let hb_age = now.saturating_sub(self.heartbeat.load(Ordering::Acquire));
        self.snap.heartbeat_age_ns = hb_age;

        // Read.
        let (meas, theta_t) = match self.backend.read() {
            Ok(r) => {
                self.snap.offline = false;
                (r.meas, r.theta_t)
            }
            Err(_) if !self.backend.online() && matches!(self.phase, Phase::Idle | Phase::Faulted) => {
                self.snap.offline = true;
                (self.last_meas, f64::NAN)
            }
            Err(f) => {
                self.trip(TripCause::BackendFault, f64::NAN, f.0);
                (self.last_meas, f64::NAN)
            }
        };
        if self.phase.energised() {
            if self.cfg.heartbeat && hb_age > self.cfg.limits.heartbeat_timeout_ns {
                self.trip(TripCause::HeartbeatLost, hb_age as f64 * 1e-9, "");
            } else if self.timing.overrun_streak >= self.cfg.limits.max_overrun_streak {
                self.trip(TripCause::OverrunStreak, self.timing.overrun_streak as f64, "");
            } else if let Some((cause, value)) = self.sup.check_limits(&meas) {
                self.trip(cause, value, "");
            }
        }

        // Decide the voltage.
        let mut out = None; // (reference, command) while recording
        let mut overridden = false;
        let v = match self.phase {
            Phase::Idle | Phase::Faulted => 0.0,
            Phase::Arming => 0.0,
            Phase::Running | Phase::Settling => {
                let exp = self.exp.as_mut().expect("an experiment while running");
                let (r, cmd) = exp.pipeline.control(self.exp_seq, &meas);
                out = Some((r, cmd));
                if cmd.voltage.is_finite() {
                    cmd.voltage
                } else {
                    self.trip(TripCause::NonFinite, cmd.voltage, "");
                    out = None;
                    overridden = true;
                    self.stop_voltage(&meas)
                }
            }
            Phase::Stopping => {
                overridden = true;
                self.stop_voltage(&meas)
            }
        };
        let v = self.sup.clamp(v);

        // Write.
        let applied = match self.backend.write(v) {
            Ok(a) => a,
            Err(f) => {
                self.trip(TripCause::BackendFault, f64::NAN, f.0);
                out = None;
                f64::NAN
            }
        };
        self.last_meas = meas;
        self.last_v = if applied.is_finite() { applied } else { v };

        // Sample.
        let recorded = out.is_some() && self.phase.recorded();
        let sample = match (out, self.exp.as_mut()) {
            (Some((r, cmd)), Some(exp)) if recorded => {
                let mut s = exp.pipeline.finish(self.exp_seq, &meas, &r, &cmd, applied, theta_t);
                if overrun {
                    s.flags |= flags::OVERRUN;
                }
                s
            }
            _ => Sample {
                t: self.tick as f64 * TS,
                seq: self.tick,
                theta_t_ref: f64::NAN,
                theta_m_ref: f64::NAN,
                theta_m: meas.theta_m,
                theta_t,
                theta_t_est: f64::NAN,
                gamma_c: meas.gamma_c,
                voltage: applied,
                flags: if overrun { flags::OVERRUN } else { 0 } | if overridden { flags::SAFETY } else { 0 },
            },
        };
        let experiment = if recorded { self.exp.as_ref().map_or(0, |e| e.id) } else { 0 };
        let ls = LoopSample { tick: self.tick, wake_ns: now, experiment, phase: self.phase, sample };
        self.snap.last = sample;
        if recorded {
            if self.samples.push(ls).is_err() {
                self.fail_experiment(
                    "telemetry ring full: the consumer fell behind and the record would be incomplete",
                );
            } else {
                self.advance_experiment();
            }
        } else if self.samples.slots() > self.samples.buffer().capacity() / 2 {
            let _ = self.samples.push(ls);
        } else {
            self.snap.live_dropped += 1;
        }

        if self.phase == Phase::Arming {
            self.arming_left = self.arming_left.saturating_sub(1);
            if self.arming_left == 0 {
                self.begin_running();
            }
        }
    }

    fn stop_voltage(&mut self, meas: &Measurement) -> f64 {
        match self.sup.stop_voltage(meas) {
            Some(v) => v,
            None => {
                let next = if self.fault.is_some() { Phase::Faulted } else { Phase::Idle };
                self.set_phase(next);
                0.0
            }
        }
    }

    fn poll_commands(&mut self) {
        let mut any = false;
        for _ in 0..COMMANDS_PER_TICK {
            let Ok(cmd) = self.commands.pop() else { break };
            any = true;
            match cmd {
                RtCommand::Start(exp) => {
                    let reason = if self.fault.is_some() {
                        Some("a fault is latched: clear it first")
                    } else if self.snap.offline {
                        Some("the rig's I/O node is offline")
                    } else if exp.relative && self.last_meas.gamma_c.abs() > self.cfg.limits.rest_gamma_nm {
                        Some("the arm is not at rest (the link still vibrates): try again in a few seconds")
                    } else if self.phase != Phase::Idle {
                        Some("the rig is busy")
                    } else if self.shutting_down {
                        Some("the loop is shutting down")
                    } else {
                        None
                    };
                    match reason {
                        Some(reason) => {
                            self.event(RtEvent::Rejected { what: CommandKind::Start, id: exp.id, reason });
                            self.discard(Garbage::Experiment(exp));
                        }
                        None => {
                            self.arming_left = self.cfg.arming_ticks.max(1);
                            self.exp_seq = 0;
                            self.snap.experiment = exp.id;
                            self.snap.exp_ticks = exp.ticks;
                            self.snap.exp_seq = 0;
                            self.exp = Some(exp);
                            self.sup.reset_history();
                            self.set_phase(Phase::Arming);
                        }
                    }
                }
                RtCommand::Abort { id } => {
                    let matches = self.exp.as_ref().is_some_and(|e| id == 0 || e.id == id);
                    if matches {
                        self.abort_experiment(id);
                    } else {
                        self.event(RtEvent::Rejected {
                            what: CommandKind::Abort,
                            id,
                            reason: "no such experiment is running",
                        });
                    }
                }
                RtCommand::EStop => self.trip(TripCause::EStop, f64::NAN, ""),
                RtCommand::ClearFault => {
                    if self.phase == Phase::Faulted {
                        self.backend.clear();
                        self.fault = None;
                        self.snap.fault = None;
                        self.event(RtEvent::FaultCleared { tick: self.tick });
                        self.set_phase(Phase::Idle);
                    } else {
                        let reason = if self.phase == Phase::Stopping {
                            "a safe stop is under way"
                        } else {
                            "no fault is latched"
                        };
                        self.event(RtEvent::Rejected { what: CommandKind::ClearFault, id: 0, reason });
                    }
                }
                RtCommand::SetPayload { payload, backend } => {
                    if self.phase == Phase::Idle {
                        if let Some(b) = backend {
                            let old = std::mem::replace(&mut self.backend, b);
                            self.discard(Garbage::Backend(old));
                            self.sup.reset_history();
                            self.snap.backend_kind = self.backend.kind();
                            self.snap.pacing = Some(self.backend.pacing());
                        }
                        self.payload = payload;
                        self.snap.payload = payload;
                        self.event(RtEvent::PayloadSet { payload });
                    } else {
                        self.event(RtEvent::Rejected {
                            what: CommandKind::SetPayload,
                            id: 0,
                            reason: "only while idle",
                        });
                        if let Some(b) = backend {
                            self.discard(Garbage::Backend(b));
                        }
                    }
                }
                RtCommand::LoadController { id, controller } => match self.exp.as_mut() {
                    Some(e) if e.id == id && self.phase.recorded() => {
                        let old = std::mem::replace(&mut e.pipeline.controller, *controller);
                        self.discard(Garbage::Controller(Box::new(old)));
                    }
                    _ => {
                        self.event(RtEvent::Rejected {
                            what: CommandKind::LoadController,
                            id,
                            reason: "experiment is not running",
                        });
                        self.discard(Garbage::Controller(controller));
                    }
                },
            }
        }
        if any {
            self.publish();
        }
    }

    fn begin_running(&mut self) {
        let Some(exp) = self.exp.as_mut() else { return };
        if let Some(b) = exp.backend.take() {
            // The rig's own backend waits aside and comes back when the arm is at rest again
            // (a simulated experiment's arm, perhaps unpaced, never outlives it).
            let own = std::mem::replace(&mut self.backend, b);
            self.parked = Some(own);
            self.snap.backend_kind = self.backend.kind();
            self.snap.pacing = Some(self.backend.pacing());
            self.sup.reset_history();
        }
        let offset = if exp.relative { self.last_meas.theta_m } else { 0.0 };
        exp.pipeline.offset = offset;
        let id = exp.id;
        self.set_phase(Phase::Running);
        self.event(RtEvent::Started { id, tick: self.tick + 1, offset });
    }

    fn advance_experiment(&mut self) {
        let Some(exp) = self.exp.as_ref() else { return };
        self.exp_seq += 1;
        self.snap.exp_seq = self.exp_seq;
        if self.exp_seq >= exp.ticks {
            self.end_experiment(Outcome::Succeeded);
            self.set_phase(Phase::Idle);
        } else if self.exp_seq >= exp.motion_ticks && self.phase == Phase::Running {
            self.set_phase(Phase::Settling);
        }
    }

    /// Ends the current experiment's record now.
    fn end_experiment(&mut self, outcome: Outcome) {
        if let Some(exp) = self.exp.take() {
            let samples = if matches!(self.phase, Phase::Running | Phase::Settling) { self.exp_seq } else { 0 };
            self.event(RtEvent::Ended { id: exp.id, tick: self.tick, outcome, samples });
            self.discard(Garbage::Experiment(exp));
        }
    }

    fn abort_experiment(&mut self, _id: u64) {
        let was = self.phase;
        self.end_experiment(Outcome::Aborted);
        if was == Phase::Arming {
            self.set_phase(Phase::Idle);
        } else if was.recorded() {
            self.sup.begin_stop(None, &self.last_meas, self.last_v);
            self.set_phase(Phase::Stopping);
        }
    }

    fn fail_experiment(&mut self, reason: &'static str) {
        self.end_experiment(Outcome::Failed(reason));
        self.sup.begin_stop(None, &self.last_meas, self.last_v);
        self.set_phase(Phase::Stopping);
    }

    fn trip(&mut self, cause: TripCause, value: f64, detail: &'static str) {
        let experiment = self.exp.as_ref().map_or(0, |e| e.id);
        let t = Trip { cause, tick: self.tick, value, experiment, detail };
        if self.fault.is_some() {
            // Already stopping or stopped on a latched fault: only an e-stop (cut now) or
            // lost sensors during a hold (ramp instead) change what happens.
            if cause == TripCause::EStop {
                self.event(RtEvent::Trip(t));
                self.sup.begin_stop(Some(cause), &self.last_meas, self.last_v);
                self.set_phase(Phase::Stopping);
            } else if cause == TripCause::BackendFault && self.sup.stopping() {
                self.sup.begin_stop(Some(cause), &self.last_meas, self.last_v);
            }
            return;
        }
        self.event(RtEvent::Trip(t));
        self.fault = Some(t);
        self.snap.fault = Some(t);
        // A backend's own message (e.g. which check of the I/O link failed) says more than
        // "backend fault".
        let reason = if cause == TripCause::BackendFault && !t.detail.is_empty() { t.detail } else { cause.as_str() };
        self.end_experiment(Outcome::Failed(reason));
        self.sup.begin_stop(Some(cause), &self.last_meas, self.last_v);
        self.set_phase(Phase::Stopping);
    }

    fn set_phase(&mut self, phase: Phase) {
        if matches!(phase, Phase::Idle | Phase::Faulted) {
            if let Some(own) = self.parked.take() {
                let used = std::mem::replace(&mut self.backend, own);
                self.discard(Garbage::Backend(used));
                self.snap.backend_kind = self.backend.kind();
                self.snap.pacing = Some(self.backend.pacing());
                self.sup.reset_history();
                self.last_wake = None;
                self.deadline = None;
            }
        }
        if self.phase != phase {
            self.phase = phase;
            self.snap.phase = phase;
            self.backend.set_energised(phase.energised() || phase == Phase::Stopping);
            if !matches!(phase, Phase::Arming | Phase::Running | Phase::Settling) {
                self.snap.experiment = 0;
                self.snap.exp_seq = 0;
                self.snap.exp_ticks = 0;
            }
            let experiment = self.exp.as_ref().map_or(0, |e| e.id);
            self.event(RtEvent::Phase { tick: self.tick, phase, experiment });
            self.publish();
        }
    }

    fn event(&mut self, e: RtEvent) {
        self.evented = true;
        if self.events.push(e).is_err() {
            self.snap.events_dropped += 1;
        }
    }

    fn discard(&mut self, g: Garbage) {
        if let Err(rtrb::PushError::Full(g)) = self.garbage.push(g) {
            // Never free on the tick: leak instead, and count it.
            std::mem::forget(g);
            self.snap.garbage_leaked += 1;
        }
    }

    fn publish(&mut self) {
        self.snap.tick = self.tick;
        self.snap.timing = self.timing;
        *self.snap_in.input_buffer_mut() = self.snap;
        self.snap_in.publish();
    }
}
