//! Experiments as jobs: validation, queues, workers, cancellation, and the record of how
//! each one ended.
//!
//! * Batch jobs (simulated rigs) run unpaced on a pool of `workers` tasks, concurrently,
//!   each in `spawn_blocking`, streaming samples to the store in batches.
//! * Realtime jobs go to their rig's queue and run one at a time through its 500 Hz loop.
//!
//! A job's live state (progress, cancel flag, status channel for long-polls) lives here
//! while it is queued or running; everything else is in the store.

use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use rt_core::experiment::ExperimentSpec;
use rt_core::metrics;
use rt_core::rt::timing::Summary;
use rt_core::rt::{Experiment, Outcome};
use rt_core::runner::run_with;
use tokio::sync::{watch, Notify};

use super::error::{JobError, JobResult};
use super::lease::{self, Admit, Change, Leases, Stamp};
use super::quota;
use super::twin;
use super::validate::{refusal, stability};
use crate::booking::{now_ms, rfc3339, Kind};
use crate::config::Quotas;
use crate::config::RigKind;
use crate::dto::{DerivedGainsDto, ExperimentRequest, MetricsDto, PacingDto, StabilityDto, Status, TimingDto, TwinDto};
use crate::live::hub::Live;
use crate::live::wire::EventFrame;
use crate::rig::{Pick, Rig};
use crate::store::space::{record_bytes, Ticket};
use crate::store::{Fault, Finish, NewExperiment, Store, TwinWrite};

/// The owner of experiments submitted without one.
const ANONYMOUS: &str = "anonymous";
/// Samples per store batch from a batch worker.
const BATCH: usize = 1000;

/// Live state of a queued or running job.
#[derive(Debug)]
pub(crate) struct JobHandle {
    pub id: i64,
    pub rig: String,
    pub owner: String,
    pub pacing: PacingDto,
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
}

/// Who submits, as the lease and the quotas see them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller {
    pub name: String,
    /// Instructors and admins: they drive a booked rig too, and no quota binds them.
    pub staff: bool,
    /// The lease epoch the client believes in (header `Lease-Epoch`); a stale one is refused.
    pub lease_epoch: Option<u64>,
}

/// The cause recorded when a slot's end stops its experiment.
pub const BOOKING_ENDED: &str = "booking ended";
/// The cause recorded when a walk-up run is stopped because a booked slot begins.
pub const BOOKING_STARTED: &str = "a booked slot began";

impl JobHandle {
    fn storage_fault(&self) -> Option<Fault> {
        *self.storage.lock().expect("storage lock")
    }
}

/// All jobs.
#[derive(Debug)]
pub struct Jobs {
    store: Store,
    rigs: HashMap<String, Arc<Rig>>,
    live: Mutex<HashMap<i64, Arc<JobHandle>>>,
    batch: Mutex<VecDeque<i64>>,
    batch_notify: Notify,
    workers: usize,
    /// Mean wall seconds per simulated second of batch jobs (f64 bits), for ETAs.
    batch_rate: AtomicU64,
    shutting_down: AtomicBool,
    /// Turns true when the gateway starts to shut down (long-polls answer at once).
    closing: watch::Sender<bool>,
    /// Live events for WebSocket viewers and Zenoh.
    bus: Arc<Live>,
    /// Who holds each rig (bookings) and the epochs.
    leases: Arc<Leases>,
    /// Per-user limits on submissions.
    quotas: Quotas,
}

impl Jobs {
    pub fn new(
        store: Store,
        rigs: HashMap<String, Arc<Rig>>,
        workers: usize,
        live: Arc<Live>,
        leases: Arc<Leases>,
        quotas: Quotas,
    ) -> Arc<Self> {
        Arc::new(Self {
            store,
            rigs,
            live: Mutex::new(HashMap::new()),
            batch: Mutex::new(VecDeque::new()),
            batch_notify: Notify::new(),
            workers,
            batch_rate: AtomicU64::new((0.0006f64).to_bits()),
            shutting_down: AtomicBool::new(false),
            closing: watch::channel(false).0,
            bus: live,
            leases,
            quotas,
        })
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
        for _ in 0..self.workers {
            let me = self.clone();
            tokio::spawn(async move { me.batch_worker().await });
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
            tokio::spawn(async move { retention(store, days).await });
        }
        if let Some(lost) = self.store.take_lost_writes() {
            let me = self.clone();
            tokio::spawn(async move { me.lost_writes(lost).await });
        }
        for row in queued {
            let Ok(req) = serde_json::from_str::<ExperimentRequest>(&row.request) else {
                tracing::error!(id = row.id, "stored request does not parse; failing it");
                let _ = self.store.finish(row.id, fail("the stored request could not be read")).await;
                continue;
            };
            if !self.rigs.contains_key(&req.rig) {
                let _ = self.store.finish(row.id, fail(&format!("rig {:?} is no longer configured", req.rig))).await;
                continue;
            }
            let ticket = self.store.space().promise(record_bytes(row.ticks));
            // A realtime job from before the restart: its slot's lease is over (the epoch
            // moved); it waits for the walk-up queue.
            let stamp = (req.pacing == PacingDto::Realtime).then_some(Stamp::WalkUp);
            self.register_audience(row.id, &req);
            self.enqueue(row.id, &req, ticket, stamp);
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
            if h.pacing == PacingDto::Realtime {
                let _ = self.rigs[&h.rig].abort(id);
            }
            tracing::error!(id, cause = fault.cause(), "stopping an experiment whose record cannot be written");
            // Viewers hear it now; "finished" (failed) follows once the status is stored.
            let mut e = EventFrame::new(&h.rig, "storage-fault", Some(id));
            e.status = Some("running".into());
            e.detail = serde_json::json!({"fault": fault.as_str(), "error": fault.cause(),
                "action": "the run is being stopped and will be recorded failed"});
            self.bus.event(e);
        }
    }

    /// Why a run must not start now: a storage fault, or too little room for its record.
    fn storage_refusal(&self, h: &JobHandle) -> Option<String> {
        if let Some((fault, _)) = self.store.fault() {
            return Some(format!("{}; the run was not started", fault.cause()));
        }
        match self.store.space().fits_now(h.ticket.bytes()) {
            Ok(()) => None,
            Err(e) => Some(format!("storage: {e}; the run was not started")),
        }
    }

    /// The lease a realtime submission by `who` on `rig` joins, or why it may not.
    fn lease_for(&self, rig: &str, who: &Caller) -> JobResult<(Stamp, u64)> {
        let l = self.leases.get(rig);
        if let Some(e) = who.lease_epoch {
            if e != l.epoch {
                return Err(JobError::Conflict(stale(rig, e, l.epoch)));
            }
        }
        Ok(match &l.holder {
            Some(b) if who.staff || (b.kind == Kind::Slot && b.holder == who.name) => (Stamp::Slot(l.epoch), l.epoch),
            Some(b) => return Err(JobError::Forbidden(lease::refusal(rig, b, false))),
            None => (Stamp::WalkUp, l.epoch),
        })
    }

    /// Whether `who` may act on `rig` now (payload, clear a fault): during a slot only its
    /// holder and instructors; a stale `Lease-Epoch` is refused.
    pub fn may_control(&self, rig: &str, who: &Caller) -> JobResult<u64> {
        self.lease_for(rig, who).map(|(_, e)| e)
    }

    /// Validates, stores and queues a request.
    pub async fn submit(
        &self,
        req: ExperimentRequest,
        who: &Caller,
    ) -> JobResult<(i64, u64, StabilityDto, DerivedGainsDto, Option<u64>)> {
        self.submit_noted(req, who, None).await
    }

    /// [`Jobs::submit`], with the detail of the record's first status (`note`).
    pub async fn submit_noted(
        &self,
        req: ExperimentRequest,
        who: &Caller,
        note: Option<String>,
    ) -> JobResult<(i64, u64, StabilityDto, DerivedGainsDto, Option<u64>)> {
        if self.shutting_down.load(Ordering::Acquire) {
            return Err(JobError::ShuttingDown);
        }
        let Some(rig) = self.rigs.get(&req.rig) else {
            let mut ids: Vec<&String> = self.rigs.keys().collect();
            ids.sort();
            return Err(JobError::invalid("rig", format!("must be one of {ids:?}, got {:?}", req.rig)));
        };
        if let Some(o) = &req.owner {
            if o.is_empty() || o.chars().count() > 64 || o.chars().any(char::is_control) {
                return Err(JobError::invalid("owner", "must be 1-64 printable characters"));
            }
        }
        let spec = req.spec();
        spec.validate()?;
        if req.twin && !rig.kind().is_hardware() {
            return Err(JobError::invalid(
                "twin",
                format!("rig {:?} is simulated: it has no twin (submit without \"twin\")", rig.id()),
            ));
        }
        if req.twin && req.pacing == PacingDto::Realtime {
            return Err(JobError::invalid(
                "pacing",
                format!("a twin run simulates rig {:?} unpaced: pacing must be \"batch\" (the default)", rig.id()),
            ));
        }
        if rig.kind().is_hardware() && req.pacing == PacingDto::Batch && !req.twin {
            return Err(JobError::invalid(
                "pacing",
                format!(
                    "rig {:?} is a real arm: only \"realtime\" experiments run on it (run batch simulations on a \
                     sim rig, or on this rig's digital twin with \"twin\": true)",
                    rig.id()
                ),
            ));
        }
        let lease = match req.pacing {
            PacingDto::Realtime => Some(self.lease_for(&req.rig, who)?),
            // A twin run does not touch the arm, but during a slot it belongs to the slot's
            // holder like the rig does.
            PacingDto::Batch if req.twin => {
                self.lease_for(&req.rig, who)?;
                None
            }
            PacingDto::Batch => None,
        };
        if !who.staff {
            quota::check(
                &self.quotas,
                &self.store,
                req.owner.as_deref().unwrap_or(ANONYMOUS),
                self.live_of(req.owner.as_deref()),
            )
            .await?;
        }
        if req.pacing == PacingDto::Realtime {
            // Realtime runs use the arm as mounted, exactly like the real rig.
            let mounted = rig.mounted_payload();
            if mounted != spec.payload {
                return Err(JobError::Conflict(format!(
                    "rig {:?} has {} kg ({} kg m^2) mounted; a realtime experiment must use the mounted payload \
                     (change it with PUT /api/v1/rigs/{}/payload, or run it as a batch job)",
                    rig.id(),
                    mounted.mass_kg,
                    mounted.inertia_kgm2,
                    rig.id()
                )));
            }
        }
        let stab = {
            let spec = spec.clone();
            tokio::task::spawn_blocking(move || stability(&spec, [0.0, rt_core::params::MAX_PAYLOAD_KG], 7))
                .await
                .map_err(|e| JobError::Internal(e.to_string()))??
        };
        if let Some(why) = refusal(&spec, &stab) {
            if !(req.allow_unstable && (rig.kind() == RigKind::Sim || req.twin)) {
                return Err(JobError::invalid(
                    "gains",
                    format!(
                        "unstable design refused: {why}. Set allow_unstable: true to run it on a simulated rig anyway"
                    ),
                ));
            }
        }
        let derived: DerivedGainsDto = spec.gains.derive(&spec.design).into();
        // A run on a real arm stores its twin's prediction too.
        let ticks = if rig.kind().is_hardware() && !req.twin { 2 * spec.ticks() } else { spec.ticks() };
        let new = NewExperiment {
            rig: req.rig.clone(),
            owner: req.owner.clone().unwrap_or_else(|| ANONYMOUS.into()),
            pacing: req.pacing.as_str().into(),
            request: to_json(&req)?,
            derived: to_json(&derived)?,
            stability: to_json(&stab)?,
            ticks: spec.ticks(),
            note,
        };
        // Room on disk for the whole record, promised before the row exists.
        self.check_quota(&new.owner, ticks).await?;
        let ticket = self.store.admit(ticks)?;
        let id = self.store.insert(new).await?;
        self.register_audience(id, &req);
        let pos = self.enqueue(id, &req, ticket, lease.map(|l| l.0));
        let mut e = EventFrame::new(&req.rig, "queued", Some(id));
        e.status = Some("queued".into());
        e.detail = serde_json::json!({"queue_position": pos, "eta_s": self.eta(id), "pacing": req.pacing,
            "lease_epoch": lease.map(|l| l.1)});
        self.bus.event(e);
        Ok((id, pos, stab, derived, lease.map(|l| l.1)))
    }

    /// Jobs of `owner` queued or running now.
    fn live_of(&self, owner: Option<&str>) -> u64 {
        let owner = owner.unwrap_or(ANONYMOUS);
        self.live.lock().expect("live lock").values().filter(|h| h.owner == owner).count() as u64
    }

    /// Tells the live streams who may see experiment `id` (its owner, those it is shared
    /// with, staff).
    fn register_audience(&self, id: i64, req: &ExperimentRequest) {
        self.bus.register(id, req.owner.as_deref().unwrap_or(ANONYMOUS));
    }

    /// Refuses a record that would take its owner past `storage.quota_mb_per_owner`.
    async fn check_quota(&self, owner: &str, ticks: u64) -> JobResult<()> {
        let Some(quota) = self.store.options().quota_bytes_per_owner else { return Ok(()) };
        let stored = self.store.owner_bytes(owner).await?;
        let pending: u64 = {
            let live = self.live.lock().expect("live lock");
            live.values().filter(|h| h.owner == owner).map(|h| h.ticket.bytes()).sum()
        };
        let needed = record_bytes(ticks);
        if stored + pending + needed > quota {
            return Err(
                crate::store::StoreError::Quota { owner: owner.into(), used: stored + pending, needed, quota }.into()
            );
        }
        Ok(())
    }

    fn enqueue(&self, id: i64, req: &ExperimentRequest, ticket: Ticket, stamp: Option<Stamp>) -> u64 {
        let spec = req.spec();
        let (status, _) = watch::channel(Status::Queued);
        let h = Arc::new(JobHandle {
            id,
            rig: req.rig.clone(),
            owner: req.owner.clone().unwrap_or_else(|| ANONYMOUS.into()),
            pacing: req.pacing,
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
        });
        self.live.lock().expect("live lock").insert(id, h);
        match req.pacing {
            PacingDto::Batch => {
                let mut q = self.batch.lock().expect("batch lock");
                q.push_back(id);
                drop(q);
                self.batch_notify.notify_one();
                self.position(id).unwrap_or(0)
            }
            PacingDto::Realtime => self.rigs[&req.rig].enqueue(id),
        }
    }

    /// Jobs running now.
    fn running(&self) -> Vec<Arc<JobHandle>> {
        let live = self.live.lock().expect("live lock");
        live.values().filter(|h| *h.status.borrow() == Status::Running).cloned().collect()
    }

    pub fn handle(&self, id: i64) -> Option<Arc<JobHandle>> {
        self.live.lock().expect("live lock").get(&id).cloned()
    }

    /// Jobs ahead of `id` in its queue (None unless queued).
    pub fn position(&self, id: i64) -> Option<u64> {
        let h = self.handle(id)?;
        if *h.status.borrow() != Status::Queued {
            return None;
        }
        let pos = match h.pacing {
            PacingDto::Batch => self.batch.lock().expect("batch lock").iter().position(|x| *x == id),
            PacingDto::Realtime => return self.rigs[&h.rig].position(id),
        };
        pos.map(|p| p as u64)
    }

    /// Seconds until the job should end.
    pub fn eta(&self, id: i64) -> Option<f64> {
        let h = self.handle(id)?;
        let status = *h.status.borrow();
        match h.pacing {
            PacingDto::Batch => {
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
            PacingDto::Realtime => {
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
                            t = t.max(l.walk_up_wait_ms(now_ms(), own_ms) as f64 / 1000.0);
                        }
                        Some(t + h.spec.duration_s)
                    }
                    _ => None,
                }
            }
        }
    }

    /// Cancels a queued or running job. Returns false if it is not live (already ended).
    pub async fn cancel(&self, id: i64) -> JobResult<bool> {
        let Some(h) = self.handle(id) else { return Ok(false) };
        h.cancel.store(true, Ordering::Release);
        let removed = match h.pacing {
            PacingDto::Batch => remove(&self.batch, id),
            PacingDto::Realtime => self.rigs[&h.rig].dequeue(id),
        };
        if removed {
            self.end(&h, finish(Status::Cancelled, "cancelled while queued", None, None, None)).await?;
        } else if h.pacing == PacingDto::Realtime {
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
            if h.pacing == PacingDto::Realtime {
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

    async fn end(&self, h: &JobHandle, f: Finish) -> JobResult<()> {
        let status = f.status;
        let mut e = EventFrame::new(&h.rig, "finished", Some(h.id));
        e.status = Some(status.as_str().into());
        e.progress = Some(h.progress.load(Ordering::Relaxed) as f64 / h.ticks.max(1) as f64);
        e.detail = serde_json::json!({
            "metrics": f.metrics.as_deref().and_then(|m| serde_json::from_str::<serde_json::Value>(m).ok()),
            "error": f.error,
        });
        // The store retries a final status through a storage fault (see store/writer.rs);
        // if it still fails, the job ends here anyway (waiters are answered, the rig moves
        // on) and the next start marks the record aborted.
        let stored = self.store.finish(h.id, f).await;
        if stored.is_ok() {
            self.bus.event(e);
        }
        self.bus.unregister(h.id);
        self.live.lock().expect("live lock").remove(&h.id);
        h.status.send_replace(status);
        Ok(stored?)
    }

    async fn batch_worker(self: Arc<Self>) {
        loop {
            let next = self.batch.lock().expect("batch lock").pop_front();
            let Some(id) = next else {
                self.batch_notify.notified().await;
                continue;
            };
            if self.batch.lock().expect("batch lock").front().is_some() {
                self.batch_notify.notify_one();
            }
            let Some(h) = self.handle(id) else { continue };
            if let Err(e) = self.run_batch(&h).await {
                tracing::error!(id, error = %e, "batch job failed to record");
            }
        }
    }

    async fn run_batch(&self, h: &Arc<JobHandle>) -> JobResult<()> {
        if self.shutting_down.load(Ordering::Acquire) {
            return Ok(()); // stays queued; resumes after a restart
        }
        if let Some(why) = self.storage_refusal(h) {
            return self.end(h, fail(&why)).await;
        }
        self.store.set_running(h.id).await?;
        h.status.send_replace(Status::Running);
        *h.started.lock().expect("started lock") = Some(Instant::now());
        self.started_event(h);
        let sink = self.store.sink();
        let job = h.clone();
        let t0 = Instant::now();
        let result = tokio::task::spawn_blocking(move || {
            let mut acc = metrics::Accumulator::new(job.spec.trajectory.target());
            let mut n = 0u64;
            let mut buf = Vec::with_capacity(BATCH);
            let mut store_error = None;
            let r = run_with(&job.spec, |s| {
                acc.push(s);
                n += 1;
                buf.push(*s);
                if buf.len() == BATCH {
                    if let Err(e) = sink.blocking_send(job.id, std::mem::replace(&mut buf, Vec::with_capacity(BATCH))) {
                        store_error = Some(e);
                        return false;
                    }
                    job.progress.store(s.seq + 1, Ordering::Relaxed);
                }
                !job.cancel.load(Ordering::Relaxed)
            });
            if !buf.is_empty() && store_error.is_none() {
                if let Err(e) = sink.blocking_send(job.id, buf) {
                    store_error = Some(e);
                }
            }
            job.progress.store(n, Ordering::Relaxed);
            (r, (n, acc.finish()), store_error)
        })
        .await;
        let wall = t0.elapsed().as_secs_f64();
        let f = match result {
            _ if h.storage_fault().is_some() => fail(h.storage_fault().map_or("storage", Fault::cause)),
            Err(e) => fail(&format!("the simulation panicked: {e}")),
            Ok((Err(e), _, _)) => fail(&e.to_string()),
            Ok((_, _, Some(e))) => fail(&format!("samples could not be stored: {e}")),
            Ok((Ok(_), (ticks, m), None)) => {
                let timing = TimingDto {
                    mode: "batch".into(),
                    ticks,
                    wall_s: wall,
                    realtime_factor: ticks as f64 * rt_core::params::TS / wall.max(1e-9),
                    wake_latency_us: None,
                    compute_us: None,
                    overruns: None,
                };
                if ticks == h.ticks {
                    let rate = wall / h.spec.duration_s.max(1e-9);
                    let old = f64::from_bits(self.batch_rate.load(Ordering::Relaxed));
                    self.batch_rate.store((0.8 * old + 0.2 * rate).to_bits(), Ordering::Relaxed);
                    finish(Status::Succeeded, "", Some(m.into()), Some(timing), None)
                } else if self.shutting_down.load(Ordering::Acquire) {
                    finish(Status::Aborted, "the gateway shut down", None, Some(timing), Some("aborted by shutdown"))
                } else {
                    finish(Status::Cancelled, "cancelled while running", None, Some(timing), None)
                }
            }
        };
        self.end(h, f).await
    }

    /// Whether queued realtime job `id` may start now (its lease).
    fn pick(&self, rig: &str, id: i64) -> Pick {
        let Some(h) = self.handle(id) else { return Pick::Drop };
        let Some(stamp) = h.stamp else { return Pick::Run };
        let ms = (h.spec.duration_s * 1000.0) as i64 + 1000;
        match self.leases.get(rig).admits(stamp, now_ms(), ms) {
            Admit::Now => Pick::Run,
            Admit::Later => Pick::Wait,
            Admit::Never => Pick::Drop,
        }
    }

    async fn rig_runner(self: Arc<Self>, rig: Arc<Rig>) {
        loop {
            self.queue_events(&rig);
            let (id, pick) = rig.next_job(|id| self.pick(rig.id(), id)).await;
            let Some(h) = self.handle(id) else {
                rig.job_done();
                continue;
            };
            if pick == Pick::Drop {
                let why = "its booking ended before it could run";
                let _ = self.end(&h, finish(Status::Cancelled, why, None, None, Some(BOOKING_ENDED))).await;
                continue;
            }
            if !self.shutting_down.load(Ordering::Acquire) {
                self.queue_events(&rig);
                if let Err(e) = self.run_realtime(&rig, &h).await {
                    tracing::error!(id, error = %e, "realtime job failed to record");
                }
            }
            rig.job_done();
        }
    }

    /// Every job waiting in `rig`'s queue hears its position and ETA.
    fn queue_events(&self, rig: &Rig) {
        for (pos, id) in rig.queued().into_iter().enumerate() {
            let mut e = EventFrame::new(rig.id(), "queue", Some(id));
            e.status = Some("queued".into());
            e.detail = serde_json::json!({"queue_position": pos, "eta_s": self.eta(id)});
            self.bus.event(e);
        }
    }

    async fn run_realtime(&self, rig: &Rig, h: &Arc<JobHandle>) -> JobResult<()> {
        let spec = h.spec.clone();
        let id = h.id;
        let pacing = rig.pacing();
        // A simulated rig runs each experiment on a fresh arm (its seed); a real rig on its own.
        let hardware = rig.kind().is_hardware();
        let exp = tokio::task::spawn_blocking(move || {
            if hardware {
                Experiment::with_backend(id as u64, &spec, None)
            } else {
                Experiment::simulated(id as u64, &spec, pacing)
            }
        })
        .await
        .map_err(|e| JobError::Internal(e.to_string()))??;
        if let Some(why) = self.storage_refusal(h) {
            return self.end(h, fail(&why)).await;
        }
        // A run stopped just before this one may still be ramping the arm down.
        rig.wait_until_stopped(std::time::Duration::from_secs(30)).await;
        let before = rig.snapshot().timing;
        self.store.set_running(h.id).await?;
        h.status.send_replace(Status::Running);
        *h.started.lock().expect("started lock") = Some(Instant::now());
        self.started_event(h);
        let t0 = Instant::now();
        let target = h.spec.trajectory.target();
        // The lease is checked, and the run started, under the lease's lock: a change of
        // hands comes wholly before (refused here) or after (it stops the run it finds).
        let started = {
            let lease = self.leases.dispatch(rig.id());
            let ms = (h.spec.duration_s * 1000.0) as i64;
            let admit = match (&lease, h.stamp) {
                (Some(l), Some(s)) => l.admits(s, now_ms(), ms),
                _ => Admit::Now,
            };
            match admit {
                Admit::Never => Err(Some(BOOKING_ENDED)),
                Admit::Later => Err(Some(BOOKING_STARTED)),
                Admit::Now if h.cancel.load(Ordering::Acquire) => Err(*h.stop_cause.lock().expect("cause lock")),
                Admit::Now => Ok(rig.run(exp, h.progress.clone(), target)),
            }
        };
        let rx = match started {
            Ok(Ok(rx)) => rx,
            Ok(Err(e)) => return self.end(h, fail(&e.to_string())).await,
            Err(Some(cause)) => {
                let detail = format!("not started: {cause}");
                return self.end(h, finish(Status::Cancelled, &detail, None, None, Some(cause))).await;
            }
            Err(None) => {
                return self.end(h, finish(Status::Cancelled, "cancelled before it started", None, None, None)).await
            }
        };
        let res = rx.await.map_err(|_| JobError::Internal("the rig's drain stopped".into()))?;
        let wall = t0.elapsed().as_secs_f64();
        let twin = match hardware && res.recorded > 0 && h.storage_fault().is_none() {
            true => self.twin(h, res.offset, res.recorded).await,
            false => None,
        };
        let after = rig.snapshot().timing;
        let wake = after.wake_latency.since(&before.wake_latency);
        let comp = after.compute.since(&before.compute);
        let timing = TimingDto {
            mode: "realtime".into(),
            ticks: res.recorded,
            wall_s: wall,
            realtime_factor: res.recorded as f64 * rt_core::params::TS / wall.max(1e-9),
            wake_latency_us: Some(Summary::from(&wake).into()),
            compute_us: Some(Summary::from(&comp).into()),
            overruns: Some(after.overruns - before.overruns),
        };
        let f = match res.outcome {
            _ if h.storage_fault().is_some() => {
                let cause = h.storage_fault().map_or("storage", Fault::cause);
                finish(Status::Failed, &format!("{cause}; the arm was stopped safely"), None, Some(timing), Some(cause))
            }
            Ok(Outcome::Succeeded) => {
                let mut m = MetricsDto::from(res.metrics);
                m.twin_error = twin.as_ref().map(|(t, _)| t.error);
                finish(Status::Succeeded, "", Some(m), Some(timing), None)
            }
            Ok(Outcome::Aborted) if h.stop_cause.lock().expect("cause lock").is_some() => {
                let cause = h.stop_cause.lock().expect("cause lock").unwrap_or(BOOKING_ENDED);
                let detail = format!("{cause}; the arm was stopped safely");
                finish(Status::Aborted, &detail, None, Some(timing), Some(cause))
            }
            Ok(Outcome::Aborted) if self.shutting_down.load(Ordering::Acquire) => finish(
                Status::Aborted,
                "the gateway shut down; the arm was stopped safely",
                None,
                Some(timing),
                Some("aborted by shutdown"),
            ),
            Ok(Outcome::Aborted) => finish(
                Status::Cancelled,
                "cancelled while running; the arm was stopped safely",
                None,
                Some(timing),
                None,
            ),
            Ok(Outcome::Failed(reason)) => finish(Status::Failed, reason, None, Some(timing), Some(reason)),
            Err(reason) => {
                finish(Status::Failed, reason, None, None, Some(&format!("the rig refused to start: {reason}")))
            }
        };
        let f = Finish {
            twin: twin.and_then(|(t, samples)| Some(TwinWrite { summary: serde_json::to_string(&t).ok()?, samples })),
            ..f
        };
        self.end(h, f).await
    }

    /// The digital twin of the realtime run `h` on a real rig: its prediction of the
    /// `recorded` ticks from start angle `offset`, compared with the stored measurement.
    /// None (logged) if it cannot be made; the run's own record never depends on it.
    async fn twin(&self, h: &JobHandle, offset: f64, recorded: u64) -> Option<(TwinDto, Vec<rt_core::sample::Sample>)> {
        let t0 = Instant::now();
        let spec = h.spec.clone();
        let predicted = tokio::task::spawn_blocking(move || twin::predict(&spec, offset, recorded)).await;
        let predicted = match predicted {
            Ok(Ok(p)) => p,
            Ok(Err(e)) => {
                tracing::warn!(id = h.id, error = %e, "no digital twin for this run");
                return None;
            }
            Err(e) => {
                tracing::warn!(id = h.id, error = %e, "the digital twin's thread failed");
                return None;
            }
        };
        // The measured record is read back from the store: wait until its last samples are
        // committed.
        if let Err(e) = self.store.flush().await {
            tracing::warn!(id = h.id, error = %e, "no digital twin: the record cannot be read back");
            return None;
        }
        let mut cmp = twin::Compare::new(h.spec.trajectory.target() + offset);
        let mut pages = std::pin::pin!(self.store.samples(h.id));
        let mut next = predicted.iter().peekable();
        while let Some(page) = futures::StreamExt::next(&mut pages).await {
            let page = match page {
                Ok(p) => p,
                Err(e) => {
                    tracing::warn!(id = h.id, error = %e, "no digital twin: the record cannot be read back");
                    return None;
                }
            };
            for m in &page {
                while next.next_if(|t| t.seq < m.seq).is_some() {}
                if let Some(t) = next.next_if(|t| t.seq == m.seq) {
                    cmp.push(m, t);
                }
            }
        }
        let summary = cmp.finish(offset, predicted.len() as u64);
        tracing::info!(
            id = h.id,
            ticks = predicted.len(),
            ms = t0.elapsed().as_secs_f64() * 1e3,
            theta_m_rms_rad = summary.error.theta_m_rms_rad,
            "digital twin compared"
        );
        Some((summary, predicted))
    }

    fn started_event(&self, h: &JobHandle) {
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

impl Jobs {
    /// Follows the bookings: hands each rig's lease over at a slot's start and end (bumping
    /// the epoch, stopping what no longer belongs on the arm), and warns the holder before
    /// the end. Wakes at the next boundary, when bookings change, and at least every second.
    async fn lease_loop(self: Arc<Self>) {
        let rigs: Vec<String> = self.leases.rigs().cloned().collect();
        loop {
            let mut wake = now_ms() + 1000;
            for rig in &rigs {
                match self.lease_step(rig).await {
                    Ok(w) => wake = wake.min(w),
                    Err(e) => tracing::warn!(rig = %rig, error = %e, "lease: bookings unreadable; retrying"),
                }
            }
            let ms = (wake - now_ms()).clamp(1, 1000) as u64;
            tokio::select! {
                _ = tokio::time::sleep(std::time::Duration::from_millis(ms)) => {}
                _ = self.leases.changed.notified() => {}
            }
        }
    }

    async fn lease_step(&self, rig: &str) -> Result<i64, crate::booking::BookingError> {
        let now = now_ms();
        let (cur, next) = self.leases.bookings.current_and_next(rig, now).await?;
        let warn = self.leases.policy.warn_before_s.clone();
        let mut st = self.leases.get(rig);
        let (changes, wake) = lease::step(&mut st, now, cur, next, &warn);
        let new_epoch = match changes.iter().any(|c| matches!(c, Change::Holder { .. })) {
            true => Some(self.leases.bookings.bump_epoch(rig).await?),
            false => None,
        };
        let running = {
            let Some(mut l) = self.leases.dispatch(rig) else { return Ok(wake) };
            if let Some(e) = new_epoch {
                st.epoch = e;
            }
            *l = st.clone();
            self.rigs[rig].current()
        };
        for c in changes {
            match c {
                Change::Holder { old, new } => {
                    if let Some(h) = running.and_then(|id| self.handle(id)) {
                        self.stop_for_lease(&h, &st);
                    }
                    let mut e = EventFrame::new(rig, "lease", None);
                    e.detail = serde_json::json!({
                        "epoch": st.epoch,
                        "booking": new.as_ref().map(|b| b.id),
                        "kind": new.as_ref().map(|b| b.kind),
                        "ends_at": new.as_ref().map(|b| rfc3339(b.end_ms)),
                        "previous_booking": old.as_ref().map(|b| b.id),
                    });
                    self.bus.event(e);
                    tracing::info!(rig, epoch = st.epoch, booking = ?new.as_ref().map(|b| b.id), "lease changed hands");
                    self.rigs[rig].wake();
                }
                Change::Warn { booking, threshold_s, left_ms } => {
                    let mut e = EventFrame::new(rig, "booking-ending", None);
                    let extendable = st.next.as_ref().is_none_or(|n| n.start_ms > booking.end_ms);
                    e.detail = serde_json::json!({
                        "booking": booking.id,
                        "ends_at": rfc3339(booking.end_ms),
                        "seconds_left": (left_ms as f64 / 1000.0).round(),
                        "warning_s": threshold_s,
                        "extendable": extendable,
                        "epoch": st.epoch,
                    });
                    self.bus.event_for(e, Some(&booking.holder));
                }
            }
        }
        Ok(wake)
    }

    /// Stops the run on the arm when the new lease does not cover it.
    fn stop_for_lease(&self, h: &JobHandle, st: &lease::LeaseState) {
        let Some(stamp) = h.stamp else { return };
        let cause = match stamp {
            Stamp::Slot(e) if e != st.epoch => BOOKING_ENDED,
            Stamp::WalkUp if st.holder.is_some() => BOOKING_STARTED,
            _ => return,
        };
        *h.stop_cause.lock().expect("cause lock") = Some(cause);
        h.cancel.store(true, Ordering::Release);
        let _ = self.rigs[&h.rig].abort(h.id);
        tracing::info!(id = h.id, rig = %h.rig, cause, "stopping a run its lease no longer covers");
    }
}

fn stale(rig: &str, sent: u64, now: u64) -> String {
    format!(
        "Lease-Epoch {sent} is stale: the lease of rig {rig:?} is at epoch {now} (it changed hands since); reload the \
         rig's state (GET /api/v1/rigs) and try again"
    )
}

/// The retention policy: hourly, the samples of experiments finished more than `days` days
/// ago are removed (their records and metrics stay).
async fn retention(store: Store, days: u32) {
    let mut every = tokio::time::interval(std::time::Duration::from_secs(3600));
    loop {
        every.tick().await;
        match store.prune(&crate::time::days_ago(days)).await {
            Ok(p) if p.experiments > 0 => tracing::info!(
                experiments = p.experiments,
                samples = p.samples,
                bytes = p.bytes,
                days,
                "retention: removed the samples of old experiments"
            ),
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "retention: prune failed; will retry in an hour"),
        }
    }
}

fn remove(q: &Mutex<VecDeque<i64>>, id: i64) -> bool {
    let mut q = q.lock().expect("queue lock");
    match q.iter().position(|x| *x == id) {
        Some(p) => {
            q.remove(p);
            true
        }
        None => false,
    }
}

fn fail(reason: &str) -> Finish {
    finish(Status::Failed, reason, None, None, Some(reason))
}

fn finish(status: Status, detail: &str, m: Option<MetricsDto>, t: Option<TimingDto>, error: Option<&str>) -> Finish {
    Finish {
        status,
        detail: (!detail.is_empty()).then(|| detail.to_string()),
        metrics: m.and_then(|m| serde_json::to_string(&m).ok()),
        timing: t.and_then(|t| serde_json::to_string(&t).ok()),
        error: error.map(str::to_string),
        twin: None,
    }
}

fn to_json<T: serde::Serialize>(v: &T) -> JobResult<String> {
    serde_json::to_string(v).map_err(|e| JobError::Internal(format!("encoding a record: {e}")))
}
