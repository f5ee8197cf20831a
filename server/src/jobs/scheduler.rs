//! The jobs' hub: [`Jobs`] holds every queued or running job's live state (progress, cancel
//! flag, status channel for long-polls), the queues, and the one way a job ends
//! ([`Jobs::end`]: its final state stored in one transaction, then the viewers told).
//! The stages live beside it: admission (`admission.rs`), batch runs (`batch.rs`),
//! realtime runs (`realtime.rs`), the lease loop (`handover.rs`), retention
//! (`retention.rs`). Everything that outlives a job is in the store.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rt_core::experiment::ExperimentSpec;
use rt_core::sample::Sample;
use tokio::sync::{watch, Notify};

use super::error::JobResult;
use super::lease::{Leases, Stamp};
use crate::config::Quotas;
use crate::domain::ExperimentId;
use crate::dto::{ExperimentRequest, MetricsDto, RunMode, Status, TimingDto, TwinDto};
use crate::live::hub::Live;
use crate::live::wire::EventFrame;
use crate::rig::Rig;
use crate::store::space::{record_bytes, Ticket};
use crate::store::{Fault, Finish, Store, TwinWrite};

/// The owner of experiments submitted without one.
pub(super) const ANONYMOUS: &str = "anonymous";

/// Live state of a queued or running job.
#[derive(Debug)]
pub(crate) struct JobHandle {
    pub id: ExperimentId,
    pub rig: String,
    pub owner: String,
    /// Batch or realtime (the request's `pacing`).
    pub mode: RunMode,
    pub spec: ExperimentSpec,
    pub ticks: u64,
    pub progress: Arc<AtomicU64>,
    pub cancel: AtomicBool,
    pub status: watch::Sender<Status>,
    pub started: Mutex<Option<Instant>>,
    /// Set when the store lost one of this job's writes: the run stops and fails with it.
    pub storage: Mutex<Option<Fault>>,
    /// Room promised on disk for the record, given back when the job ends.
    pub ticket: Ticket,
    /// The lease a realtime job belongs to (None: batch).
    pub stamp: Option<Stamp>,
    /// Why the gateway stopped it (the lease ended), recorded as its error.
    pub stop_cause: Mutex<Option<&'static str>>,
    /// Bytes of video the ticket promises (a realtime run on a rig with a camera; 0: none
    /// is kept).
    pub video_bytes: AtomicU64,
    /// When it was queued, and how long its admission took (ns), for [`BatchPhases`].
    pub queued: Instant,
    pub admission_ns: AtomicU64,
}

/// Where batch experiments' wall time goes, summed over the batch jobs that succeeded (ns),
/// for /metrics (`rig_gateway_batch_phase_seconds_total`): admission (from the request's
/// arrival at the jobs layer to its record stored and queued), the queue, the run (the
/// simulation, its metrics and the hand-over of its samples, on a blocking thread), and the
/// end (until the writer committed every sample and the record's end). The writer's own
/// share is in `rig_gateway_db_op_seconds_total`.
#[derive(Debug, Default)]
pub struct BatchPhases {
    pub jobs: AtomicU64,
    pub admission_ns: AtomicU64,
    pub queue_ns: AtomicU64,
    pub run_ns: AtomicU64,
    pub end_ns: AtomicU64,
}

impl BatchPhases {
    pub(super) fn add(&self, admission: Duration, queue: Duration, run: Duration, end: Duration) {
        let ns = |d: Duration| d.as_nanos() as u64;
        self.jobs.fetch_add(1, Ordering::Relaxed);
        self.admission_ns.fetch_add(ns(admission), Ordering::Relaxed);
        self.queue_ns.fetch_add(ns(queue), Ordering::Relaxed);
        self.run_ns.fetch_add(ns(run), Ordering::Relaxed);
        self.end_ns.fetch_add(ns(end), Ordering::Relaxed);
    }
}

/// The cause recorded when a slot's end stops its experiment.
pub const BOOKING_ENDED: &str = "booking ended";
/// The cause recorded when a walk-up run is stopped because a booked slot begins.
pub const BOOKING_STARTED: &str = "a booked slot began";

impl JobHandle {
    pub(super) fn storage_fault(&self) -> Option<Fault> {
        *self.storage.lock().expect("storage lock")
    }
}

/// All jobs.
#[derive(Debug)]
pub struct Jobs {
    pub(super) store: Store,
    pub(super) rigs: HashMap<String, Arc<Rig>>,
    pub(super) live: Mutex<HashMap<ExperimentId, Arc<JobHandle>>>,
    pub(super) batch: Mutex<VecDeque<ExperimentId>>,
    pub(super) batch_notify: Notify,
    pub(super) workers: usize,
    /// The batch simulations' nice increment (`sim_thread.rs`).
    pub(super) batch_nice: i32,
    /// Mean wall seconds per simulated second of batch jobs (f64 bits), for ETAs.
    pub(super) batch_rate: AtomicU64,
    pub(super) shutting_down: AtomicBool,
    /// Turns true when the gateway starts to shut down (long-polls answer at once).
    pub(super) closing: watch::Sender<bool>,
    /// Live events for WebSocket viewers and Zenoh.
    pub(super) bus: Arc<Live>,
    /// Who holds each rig (bookings) and the epochs.
    pub(super) leases: Arc<Leases>,
    /// Per-user limits on submissions.
    pub(super) quotas: Quotas,
    /// Long-polls (`GET /api/v1/experiments/{id}?wait=`) waiting now, for `/metrics`.
    long_polls: AtomicU64,
    /// One admission at a time per owner, from the quota checks to the queue
    /// (`admission.rs`): concurrent submissions cannot all pass a check none has counted yet.
    pub(super) admitting: Mutex<HashMap<String, Arc<tokio::sync::Mutex<()>>>>,
    /// Analyses and replays: bounded like submissions (`heavy.rs`).
    heavy: super::heavy::Heavy,
    /// How realtime runs' video is kept (the default unless the config set it).
    camera_record: std::sync::OnceLock<crate::config::camera::RecordPolicy>,
    /// Told the id of every experiment whose end was stored (the grader of `classes`).
    ended: std::sync::OnceLock<tokio::sync::mpsc::UnboundedSender<ExperimentId>>,
    /// Where batch jobs' time goes.
    pub(super) phases: BatchPhases,
    /// Recent designs' stability verdicts (`admission.rs`).
    pub(super) stability: super::caches::StabilityCache,
    /// Recent arms' modal models (`batch.rs`).
    pub(super) models: super::caches::Models,
}

/// A long-poll waiting for its experiment to end, counted while it lives.
#[derive(Debug)]
pub(crate) struct LongPoll<'a>(&'a AtomicU64);

impl Drop for LongPoll<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

impl Jobs {
    pub fn new(
        store: Store,
        rigs: HashMap<String, Arc<Rig>>,
        (workers, batch_nice): (usize, i32),
        live: Arc<Live>,
        leases: Arc<Leases>,
        quotas: Quotas,
    ) -> Arc<Self> {
        Arc::new(Self {
            store,
            rigs,
            live: Mutex::new(HashMap::new()),
            admitting: Mutex::new(HashMap::new()),
            heavy: super::heavy::Heavy::new(workers, quotas.analyses_per_hour),
            batch: Mutex::new(VecDeque::new()),
            batch_notify: Notify::new(),
            workers,
            batch_nice,
            batch_rate: AtomicU64::new((0.0006f64).to_bits()),
            shutting_down: AtomicBool::new(false),
            closing: watch::channel(false).0,
            bus: live,
            leases,
            quotas,
            long_polls: AtomicU64::new(0),
            camera_record: std::sync::OnceLock::new(),
            ended: std::sync::OnceLock::new(),
            phases: BatchPhases::default(),
            stability: super::caches::StabilityCache::default(),
            models: super::caches::Models::default(),
        })
    }

    /// Where batch experiments' wall time went so far.
    pub fn batch_phases(&self) -> &BatchPhases {
        &self.phases
    }

    /// Where the ids of ended experiments go (set once, at start: the grader).
    pub fn on_end(&self, tx: tokio::sync::mpsc::UnboundedSender<ExperimentId>) {
        let _ = self.ended.set(tx);
    }

    /// How realtime runs' video is kept (`[storage] camera_*`); set once, at start.
    pub fn set_camera_record(&self, p: crate::config::camera::RecordPolicy) {
        let _ = self.camera_record.set(p);
    }

    pub(super) fn camera_record(&self) -> crate::config::camera::RecordPolicy {
        self.camera_record.get().copied().unwrap_or_default()
    }

    /// Counts a long-poll as waiting until the returned guard drops.
    pub(crate) fn long_poll(&self) -> LongPoll<'_> {
        self.long_polls.fetch_add(1, Ordering::AcqRel);
        LongPoll(&self.long_polls)
    }

    /// The gate of analyses and replays.
    pub fn heavy(&self) -> &super::heavy::Heavy {
        &self.heavy
    }

    /// Long-polls waiting now.
    pub fn long_polls(&self) -> u64 {
        self.long_polls.load(Ordering::Acquire)
    }

    pub fn store(&self) -> &Store {
        &self.store
    }
    pub fn rigs(&self) -> &HashMap<String, Arc<Rig>> {
        &self.rigs
    }
    pub fn leases(&self) -> &Arc<Leases> {
        &self.leases
    }
    /// Resolves once the gateway has begun to shut down.
    pub fn closing(&self) -> watch::Receiver<bool> {
        self.closing.subscribe()
    }

    /// Starts the worker pool and the rigs' runners; resumes what the store says is queued.
    pub async fn start(self: &Arc<Self>) -> JobResult<()> {
        let (aborted, queued) = self.store.recover().await?;
        if !aborted.is_empty() {
            tracing::warn!(?aborted, "experiments that were running when the gateway stopped are marked aborted");
        }
        for n in 0..self.workers {
            let me = self.clone();
            tokio::spawn(async move { me.batch_worker(n).await });
        }
        for rig in self.rigs.values() {
            let (me, rig) = (self.clone(), rig.clone());
            tokio::spawn(async move { me.rig_runner(rig).await });
        }
        let me = self.clone();
        tokio::spawn(async move { me.progress_events().await });
        let me = self.clone();
        tokio::spawn(async move { me.lease_loop().await });
        if let Some(days) = self.store.options().retention_days {
            let store = self.store.clone();
            tokio::spawn(async move { super::retention::retention(store, days).await });
        }
        if let Some(lost) = self.store.take_lost_writes() {
            let me = self.clone();
            tokio::spawn(async move { me.lost_writes(lost).await });
        }
        for row in queued {
            let Ok(req) = serde_json::from_str::<ExperimentRequest>(&row.request) else {
                tracing::error!(id = row.id.0, "stored request does not parse; failing it");
                let _ = self.store.finish(row.id, fail_row("the stored request could not be read")).await;
                continue;
            };
            if !self.rigs.contains_key(&req.rig) {
                let _ =
                    self.store.finish(row.id, fail_row(&format!("rig {:?} is no longer configured", req.rig))).await;
                continue;
            }
            let ticket = self.store.space().promise(record_bytes(row.ticks));
            // A realtime job from before the restart: its slot's lease is over (the epoch
            // moved); it waits for the walk-up queue.
            let stamp = (req.pacing == RunMode::Realtime).then_some(Stamp::WalkUp);
            self.register_audience(row.id, &req);
            self.enqueue(row.id, &req, req.spec(), ticket, stamp);
        }
        Ok(())
    }

    /// Stops the jobs that lost a write to a storage fault: a batch run at its next batch, a
    /// realtime run through the loop's safe stop. Their runners record them `failed` with the
    /// cause.
    async fn lost_writes(self: Arc<Self>, mut lost: crate::store::db::LostWrites) {
        while let Some((id, fault)) = lost.recv().await {
            let Some(h) = self.handle(id) else { continue };
            *h.storage.lock().expect("storage lock") = Some(fault);
            h.cancel.store(true, Ordering::Release);
            if h.mode == RunMode::Realtime {
                let _ = self.rigs[&h.rig].abort(id);
            }
            tracing::error!(id = id.0, cause = fault.cause(), "stopping an experiment whose record cannot be written");
            // Viewers hear it now; "finished" (failed) follows once the status is stored.
            let mut e = EventFrame::new(&h.rig, "storage-fault", Some(id));
            e.status = Some("running".into());
            e.detail = serde_json::json!({"fault": fault.as_str(), "error": fault.cause(),
                "action": "the run is being stopped and will be recorded failed"});
            self.bus.event(e);
        }
    }

    /// Why a run must not start now: a storage fault, or too little room for its record.
    pub(super) fn storage_refusal(&self, h: &JobHandle) -> Option<String> {
        if let Some((fault, _)) = self.store.fault() {
            return Some(format!("{}; the run was not started", fault.cause()));
        }
        match self.store.space().fits_now(h.ticket.bytes()) {
            Ok(()) => None,
            Err(e) => Some(format!("storage: {e}; the run was not started")),
        }
    }

    pub(super) fn enqueue(
        &self,
        id: ExperimentId,
        req: &ExperimentRequest,
        spec: ExperimentSpec,
        ticket: Ticket,
        stamp: Option<Stamp>,
    ) -> u64 {
        let (status, _) = watch::channel(Status::Queued);
        let h = Arc::new(JobHandle {
            id,
            rig: req.rig.clone(),
            owner: req.owner.clone().unwrap_or_else(|| ANONYMOUS.into()),
            mode: req.pacing,
            ticks: spec.ticks(),
            spec,
            progress: Arc::new(AtomicU64::new(0)),
            cancel: AtomicBool::new(false),
            status,
            started: Mutex::new(None),
            storage: Mutex::new(None),
            ticket,
            stamp,
            stop_cause: Mutex::new(None),
            video_bytes: AtomicU64::new(0),
            queued: Instant::now(),
            admission_ns: AtomicU64::new(0),
        });
        self.live.lock().expect("live lock").insert(id, h);
        match req.pacing {
            RunMode::Batch => {
                let mut q = self.batch.lock().expect("batch lock");
                q.push_back(id);
                drop(q);
                self.batch_notify.notify_one();
                self.position(id).unwrap_or(0)
            }
            RunMode::Realtime => self.rigs[&req.rig].enqueue(id),
        }
    }

    /// Jobs running now.
    pub(super) fn running(&self) -> Vec<Arc<JobHandle>> {
        let live = self.live.lock().expect("live lock");
        live.values().filter(|h| *h.status.borrow() == Status::Running).cloned().collect()
    }

    pub fn handle(&self, id: ExperimentId) -> Option<Arc<JobHandle>> {
        self.live.lock().expect("live lock").get(&id).cloned()
    }

    /// Jobs ahead of `id` in its queue (None unless queued).
    pub fn position(&self, id: ExperimentId) -> Option<u64> {
        let h = self.handle(id)?;
        if *h.status.borrow() != Status::Queued {
            return None;
        }
        let pos = match h.mode {
            RunMode::Batch => self.batch.lock().expect("batch lock").iter().position(|x| *x == id),
            RunMode::Realtime => return self.rigs[&h.rig].position(id),
        };
        pos.map(|p| p as u64)
    }

    /// Seconds until the job should end.
    pub fn eta(&self, id: ExperimentId) -> Option<f64> {
        let h = self.handle(id)?;
        let status = *h.status.borrow();
        match h.mode {
            RunMode::Batch => {
                let rate = f64::from_bits(self.batch_rate.load(Ordering::Relaxed));
                let own = h.spec.duration_s * rate;
                match status {
                    Status::Running => {
                        Some(own * (1.0 - h.progress.load(Ordering::Relaxed) as f64 / h.ticks.max(1) as f64))
                    }
                    Status::Queued => {
                        let ahead = self.position(id).unwrap_or(0) as f64;
                        Some(own * (1.0 + ahead / self.workers as f64))
                    }
                    _ => None,
                }
            }
            RunMode::Realtime => {
                let rig = &self.rigs[&h.rig];
                let remaining = |j: &JobHandle| {
                    (j.ticks.saturating_sub(j.progress.load(Ordering::Relaxed))) as f64 * rt_core::params::TS
                };
                match status {
                    Status::Running => Some(remaining(&h)),
                    Status::Queued => {
                        let q = rig.queued();
                        let mut t = 0.0;
                        if let Some(cur) = rig.current() {
                            if let Some(c) = self.handle(cur) {
                                t += remaining(&c);
                            }
                        }
                        for j in q.iter().take_while(|x| **x != id) {
                            if let Some(jh) = self.handle(*j) {
                                t += jh.spec.duration_s;
                            }
                        }
                        // A walk-up run also waits for the booked slots in its way.
                        if h.stamp == Some(Stamp::WalkUp) {
                            let l = self.leases.get(&h.rig);
                            let own_ms = ((t + h.spec.duration_s) * 1000.0) as i64;
                            t = t.max(l.walk_up_wait_ms(self.leases.now_ms(), own_ms) as f64 / 1000.0);
                        }
                        Some(t + h.spec.duration_s)
                    }
                    _ => None,
                }
            }
        }
    }

    /// Cancels a queued or running job. Returns false if it is not live (already ended).
    pub async fn cancel(&self, id: ExperimentId) -> JobResult<bool> {
        let Some(h) = self.handle(id) else { return Ok(false) };
        h.cancel.store(true, Ordering::Release);
        let removed = match h.mode {
            RunMode::Batch => remove(&self.batch, id),
            RunMode::Realtime => self.rigs[&h.rig].dequeue(id),
        };
        if removed {
            self.end(&h, finish(Status::Cancelled, "cancelled while queued", None, None, None)).await?;
        } else if h.mode == RunMode::Realtime {
            // Running on the rig: the loop stops the arm safely; the runner records the end.
            let _ = self.rigs[&h.rig].abort(id);
        }
        Ok(true)
    }

    /// Stops taking jobs, aborts the running ones and waits (bounded) until they are recorded.
    pub async fn shutdown(&self) {
        self.shutting_down.store(true, Ordering::Release);
        let running = self.running();
        for h in &running {
            h.cancel.store(true, Ordering::Release);
            if h.mode == RunMode::Realtime {
                let _ = self.rigs[&h.rig].abort(h.id);
            }
        }
        let deadline = Instant::now() + std::time::Duration::from_secs(10);
        for h in running {
            let mut rx = h.status.subscribe();
            let left = deadline.saturating_duration_since(Instant::now());
            let _ = tokio::time::timeout(left, rx.wait_for(|s| s.is_terminal())).await;
        }
        // Long-polls answer now, with the state as it is.
        self.closing.send_replace(true);
        let _ = self.store.flush().await;
    }

    /// The one way a job ends: its final state stored (one transaction), the viewers told,
    /// its live state dropped, and its waiters answered.
    pub(super) async fn end(&self, h: &JobHandle, end: Ending) -> JobResult<()> {
        let status = end.status;
        let mut e = EventFrame::new(&h.rig, "finished", Some(h.id));
        e.status = Some(status.as_str().into());
        e.progress = Some(h.progress.load(Ordering::Relaxed) as f64 / h.ticks.max(1) as f64);
        e.detail = serde_json::json!({"metrics": end.metrics, "error": end.error});
        let f = end.into_finish();
        // The store retries a final status through a storage fault (see store/writer.rs);
        // if it still fails, the job ends here anyway (waiters are answered, the rig moves
        // on) and the next start marks the record aborted.
        let stored = self.store.finish(h.id, f).await;
        if stored.is_ok() {
            self.bus.event(e);
            if let Some(tx) = self.ended.get() {
                let _ = tx.send(h.id);
            }
        }
        self.bus.unregister(h.id);
        self.live.lock().expect("live lock").remove(&h.id);
        h.status.send_replace(status);
        Ok(stored?)
    }

    pub(super) fn started_event(&self, h: &JobHandle) {
        let mut e = EventFrame::new(&h.rig, "started", Some(h.id));
        e.status = Some("running".into());
        e.progress = Some(0.0);
        self.bus.event(e);
    }

    /// A progress event per running job every second.
    async fn progress_events(self: Arc<Self>) {
        let mut tick = tokio::time::interval(std::time::Duration::from_secs(1));
        loop {
            tick.tick().await;
            let running = self.running();
            for h in running {
                let mut e = EventFrame::new(&h.rig, "progress", Some(h.id));
                e.status = Some("running".into());
                e.progress = Some(h.progress.load(Ordering::Relaxed) as f64 / h.ticks.max(1) as f64);
                e.detail = serde_json::json!({"eta_s": self.eta(h.id)});
                self.bus.event(e);
            }
        }
    }
}

impl Jobs {}

fn remove(q: &Mutex<VecDeque<ExperimentId>>, id: ExperimentId) -> bool {
    let mut q = q.lock().expect("queue lock");
    match q.iter().position(|x| *x == id) {
        Some(p) => {
            q.remove(p);
            true
        }
        None => false,
    }
}

/// How a job ended, as values; [`Jobs::end`] stores it and tells the viewers.
#[derive(Debug)]
pub(super) struct Ending {
    pub status: Status,
    /// The detail of the final status.
    pub detail: Option<String>,
    pub metrics: Option<MetricsDto>,
    pub timing: Option<TimingDto>,
    /// The record's `error`.
    pub error: Option<String>,
    /// A run on a real rig: its twin's summary and prediction.
    pub twin: Option<(TwinDto, Vec<Sample>)>,
}

impl Ending {
    /// The store's row update (JSON columns encoded here, once).
    fn into_finish(self) -> Finish {
        Finish {
            status: self.status,
            detail: self.detail,
            metrics: self.metrics.and_then(|m| serde_json::to_string(&m).ok()),
            timing: self.timing.and_then(|t| serde_json::to_string(&t).ok()),
            error: self.error,
            twin: self
                .twin
                .and_then(|(t, samples)| Some(TwinWrite { summary: serde_json::to_string(&t).ok()?, samples })),
        }
    }
}

/// A record failed at start-up, before it had a job.
fn fail_row(reason: &str) -> Finish {
    fail(reason).into_finish()
}

pub(super) fn fail(reason: &str) -> Ending {
    finish(Status::Failed, reason, None, None, Some(reason))
}

pub(super) fn finish(
    status: Status,
    detail: &str,
    m: Option<MetricsDto>,
    t: Option<TimingDto>,
    error: Option<&str>,
) -> Ending {
    Ending {
        status,
        detail: (!detail.is_empty()).then(|| detail.to_string()),
        metrics: m,
        timing: t,
        error: error.map(str::to_string),
        twin: None,
    }
}
