//! The one writer: a task that owns the only write connection and commits whatever is
//! waiting in one transaction (group commit), so many concurrent jobs' sample batches cost
//! one fsync. Writes are applied in order, so an experiment's final status is committed only
//! after all its samples are. A group that fails is redone one operation per transaction, so
//! one bad write cannot sink the others.
//!
//! Faults (see [`super::fault`]): after any failure the connection is closed and a new one
//! opened for the next attempt, so no half-open transaction can swallow later writes (SQLite
//! rolls a transaction back by itself on some errors, and statements after that would run in
//! autocommit). What each write becomes when it fails:
//! * a new experiment: its submitter hears the fault (no id is handed out without a commit);
//! * samples or a "running" mark: the experiment is lost to the fault. Its later samples are
//!   dropped (no record with a hole), the jobs layer is told (it stops the run, a realtime one
//!   safely, and fails it with the cause), and its final status is written as `failed`;
//! * a final status: kept and retried every second until it commits, for up to
//!   [`DEFER_FOR`] (then its waiter hears the fault; a restart marks the run aborted);
//! * a busy database: retried a few times at once;
//! * any other write ([`WriteOp::Exec`]: accounts, sessions, shares, bookings, lease epochs,
//!   the audit log): its caller hears the fault (507 for a full disk, else 503). These run
//!   in a savepoint of their own, so a refusal (a clash, a name taken) rolls back only them.
//!
//! At the first "disk full" the writer deletes the reserve file (see [`super::space`]) so
//! final statuses still fit. While a fault is set it probes every second, and the first
//! commit clears it: the store heals without a restart.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rt_core::rt::timing::Histogram;
use sqlx::sqlite::SqliteConnectOptions;
use sqlx::{Connection, SqliteConnection};
use tokio::sync::mpsc;

use super::error::StoreError;
use super::fault::{Fault, Health};
use super::ops::{apply, Digests, Done, Running, WriteOp};
use super::space::Space;
use crate::domain::{ExperimentId, Status};

/// Writes the writer commits together at most.
const GROUP: usize = 256;

/// How long a final status is retried before its waiter hears the fault.
const DEFER_FOR: Duration = Duration::from_secs(30 * 60);
/// The writer's pace while a fault is set: probe, retry what waits.
const RETRY_EVERY: Duration = Duration::from_secs(1);
/// Immediate attempts at a busy database (each after SQLite's own busy timeout).
const BUSY_TRIES: usize = 3;
/// How long an explicit checkpoint (at a clean stop) retries while the checkpointer's pass
/// holds the log (each attempt may also wait SQLite's busy timeout for readers, once).
const CHECKPOINT_WAIT: Duration = Duration::from_secs(2);

/// Durations of the group commits, ns (the loop's log-linear histogram), for /metrics.
pub(crate) type CommitTimes = Arc<Mutex<Histogram>>;

/// Time spent applying each kind of record write inside the writer's transactions (ns, and
/// how many), for /metrics: where a batch experiment's storage time goes (issue 30).
#[derive(Debug, Default)]
pub struct OpTimes {
    pub samples_ns: AtomicU64,
    pub samples_ops: AtomicU64,
    /// A record's end: its status, metrics and digest.
    pub finish_ns: AtomicU64,
    pub finish_ops: AtomicU64,
}

/// A failed write attempt, sorted.
#[derive(Debug, Clone)]
struct Failure {
    fault: Fault,
    detail: String,
}

impl From<sqlx::Error> for Failure {
    fn from(e: sqlx::Error) -> Self {
        Self { fault: Fault::of(&e), detail: e.to_string() }
    }
}

impl Failure {
    fn error(&self) -> StoreError {
        StoreError::Fault { fault: self.fault, detail: self.detail.clone() }
    }
}

/// What the writer needs besides its queue.
#[derive(Debug)]
pub(crate) struct WriterDeps {
    pub opts: SqliteConnectOptions,
    pub health: Arc<Health>,
    pub space: Arc<Space>,
    /// Experiments that lost a write, with the cause, for the jobs layer.
    pub lost: mpsc::UnboundedSender<(ExperimentId, Fault)>,
    /// Test hook (`storage.fault_injection_file`): while this file exists and names a fault
    /// (`full`, `io`, `read_only`, `busy`), every write attempt fails with it.
    pub inject: Option<PathBuf>,
    pub times: CommitTimes,
    pub op_times: Arc<OpTimes>,
    /// Commits so far, for the checkpointer ([`super::checkpointer`]), which they wake.
    pub commits: tokio::sync::watch::Sender<u64>,
}

fn injected(deps: &WriterDeps) -> Result<(), Failure> {
    let (Some(p), Some(fault)) = (&deps.inject, super::fault::injected(deps.inject.as_deref())) else { return Ok(()) };
    Err(Failure { fault, detail: format!("injected by {}", p.display()) })
}

fn ack(op: WriteOp, r: Result<Done, StoreError>) {
    if let WriteOp::Exec(_, a) = op {
        let _ = a.send(r.and_then(|d| match d {
            Done::Exec(o) => Ok(o),
            Done::Value(_) => Err(StoreError::Write("a write without its outcome".into())),
        }));
        return;
    }
    let r = r.map(Done::value);
    match op {
        WriteOp::Insert(_, a) => {
            let _ = a.send(r.and_then(|id| id.map(ExperimentId).ok_or_else(|| StoreError::Write("no id".into()))));
        }
        WriteOp::Model(_, _, _, a) => {
            let _ = a.send(r.and_then(|id| id.ok_or_else(|| StoreError::Write("no id".into()))));
        }
        WriteOp::Delete(_, a) | WriteOp::Prune(_, a) => {
            let _ = a.send(r.map(|n| n.unwrap_or(0)));
        }
        WriteOp::Finish(_, _, a) | WriteOp::Barrier(a) | WriteOp::Checkpoint(a) => {
            let _ = a.send(r.map(|_| ()));
        }
        WriteOp::Probe(a) => {
            if let Some(a) = a {
                let _ = a.send(r.map(|_| ()));
            }
        }
        WriteOp::Running(_) | WriteOp::Samples(..) | WriteOp::Exec(..) => {}
    }
}

/// A final status waiting for the fault to clear.
struct Deferred {
    op: WriteOp,
    since: Instant,
}

struct Writer {
    conn: Option<SqliteConnection>,
    deps: WriterDeps,
    /// Experiments that lost a write: their later samples are dropped, their end is `failed`.
    lost: HashMap<ExperimentId, Fault>,
    deferred: Vec<Deferred>,
    /// The running digests of the records being written (`ops::Running`).
    digests: HashMap<ExperimentId, Running>,
}

impl Writer {
    /// One transaction over `ops`; on failure the connection is closed (next attempt opens
    /// a fresh one).
    async fn commit(&mut self, ops: &[WriteOp]) -> Result<Vec<Done>, Failure> {
        injected(&self.deps)?;
        let times = self.deps.op_times.clone();
        let committed = std::mem::take(&mut self.digests);
        let mut digests = Digests { committed: &committed, pending: HashMap::new() };
        let conn = match self.connection().await {
            Ok(c) => c,
            Err(e) => {
                self.digests = committed;
                return Err(e.into());
            }
        };
        let r: Result<Vec<Done>, sqlx::Error> = async {
            let mut tx = conn.begin().await?;
            let mut out = Vec::with_capacity(ops.len());
            for op in ops {
                let t0 = Instant::now();
                out.push(apply(&mut tx, op, &mut digests).await?);
                let ns = t0.elapsed().as_nanos() as u64;
                match op {
                    WriteOp::Samples(..) => {
                        times.samples_ns.fetch_add(ns, Ordering::Relaxed);
                        times.samples_ops.fetch_add(1, Ordering::Relaxed);
                    }
                    WriteOp::Finish(..) => {
                        times.finish_ns.fetch_add(ns, Ordering::Relaxed);
                        times.finish_ops.fetch_add(1, Ordering::Relaxed);
                    }
                    _ => {}
                }
            }
            tx.commit().await?;
            Ok(out)
        }
        .await;
        let pending = digests.pending;
        let mut committed = committed;
        if r.is_ok() {
            for (id, d) in pending {
                match d {
                    Some(d) => committed.insert(id, d),
                    None => committed.remove(&id),
                };
            }
        }
        self.digests = committed;
        match r {
            Ok(out) => Ok(out),
            Err(e) => {
                if let Some(c) = self.conn.take() {
                    let _ = c.close().await;
                }
                Err(e.into())
            }
        }
    }

    /// The write connection, opened anew if the last failure closed it.
    async fn connection(&mut self) -> Result<&mut SqliteConnection, sqlx::Error> {
        if self.conn.is_none() {
            self.conn = Some(SqliteConnection::connect_with(&self.deps.opts).await?);
        }
        Ok(self.conn.as_mut().expect("connection"))
    }

    /// An experiment that lost samples ends `failed`, whatever its runner saw.
    fn amend(&self, op: &mut WriteOp) {
        if let WriteOp::Finish(id, f, _) = op {
            if let Some(fault) = self.lost.get(id) {
                if f.status != Status::Failed || f.error.as_deref().is_none_or(|e| !e.starts_with("storage:")) {
                    let was = f.status.as_str();
                    f.status = Status::Failed;
                    f.error = Some(fault.cause().to_string());
                    f.detail = Some(format!("{}; the run ended {was} but its record is incomplete", fault.cause()));
                }
            }
        }
    }

    /// Drops the writes of experiments already lost to a fault.
    fn keep(&self, op: &WriteOp) -> bool {
        !matches!(op, WriteOp::Samples(id, _) | WriteOp::Running(id) if self.lost.contains_key(id))
    }

    fn committed(&mut self, ops: &[WriteOp]) {
        self.deps.commits.send_modify(|n| *n += 1);
        for op in ops {
            if let WriteOp::Finish(id, ..) = op {
                self.lost.remove(id);
            }
        }
        if let Some(f) = self.deps.health.clear() {
            tracing::info!(was = f.as_str(), "storage recovered: writes commit again");
        }
        if !self.deps.space.reserve_present() {
            self.deps.space.ensure_reserve();
        }
    }

    fn failed(&mut self, f: &Failure) {
        if self.deps.health.current().is_none() {
            tracing::error!(fault = f.fault.as_str(), detail = %f.detail, "storage fault: writes fail");
        }
        self.deps.health.set(f.fault, f.detail.clone());
    }

    /// One op in its own transaction, with the retries its fault allows; then its fate.
    async fn alone(&mut self, mut op: WriteOp) {
        self.amend(&mut op);
        if let (WriteOp::Samples(id, _) | WriteOp::Running(id), Some((Fault::Full, _))) =
            (&op, self.deps.health.current())
        {
            // The disk is full: what room there is (the reserve) is for final statuses.
            self.lose(*id, Fault::Full);
            return;
        }
        let mut tries = 0;
        let mut freed = false;
        let r = loop {
            match self.commit(std::slice::from_ref(&op)).await {
                Ok(mut r) => break Ok(r.pop().unwrap_or(Done::Value(None))),
                Err(f) => {
                    self.failed(&f);
                    tries += 1;
                    if f.fault.transient() && tries < BUSY_TRIES {
                        continue;
                    }
                    // The reserve is for closing records, not for the other tables.
                    let record = !matches!(op, WriteOp::Exec(..));
                    if f.fault == Fault::Full && record && !freed && self.deps.space.release_reserve() {
                        tracing::warn!("disk full: released the reserve file so that records can be closed");
                        freed = true;
                        continue;
                    }
                    break Err(f);
                }
            }
        };
        match r {
            Ok(v) => {
                self.committed(std::slice::from_ref(&op));
                ack(op, Ok(v));
            }
            Err(f) => match op {
                WriteOp::Samples(id, _) | WriteOp::Running(id) => self.lose(id, f.fault),
                WriteOp::Finish(..) => self.deferred.push(Deferred { op, since: Instant::now() }),
                WriteOp::Barrier(a) => {
                    let _ = a.send(Ok(()));
                }
                other => ack(other, Err(f.error())),
            },
        }
    }

    /// `PRAGMA wal_checkpoint(TRUNCATE)`: waits (busy timeout) for readers to let go, and
    /// for the checkpointer's pass to end (SQLite answers a checkpoint that finds another
    /// running "busy" at once, without its busy timeout).
    async fn checkpoint(&mut self) -> Result<(), StoreError> {
        let deadline = Instant::now() + CHECKPOINT_WAIT;
        loop {
            let conn = self.connection().await?;
            let t0 = Instant::now();
            let row = sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)").fetch_one(&mut *conn).await?;
            let busy: i64 = sqlx::Row::try_get(&row, 0)?;
            if busy == 0 {
                return Ok(());
            }
            // Only the checkpointer's pass answers "busy" at once; a reader that kept the log
            // past SQLite's busy timeout is not waited for again.
            if Instant::now() >= deadline || t0.elapsed() > CHECKPOINT_WAIT {
                return Err(StoreError::Fault {
                    fault: Fault::Busy,
                    detail: "the WAL could not be emptied: another connection kept it busy".into(),
                });
            }
            tokio::time::sleep(super::checkpointer::PACE / 5).await;
        }
    }

    /// Experiment `id` lost a write: tell the jobs layer (once).
    fn lose(&mut self, id: ExperimentId, fault: Fault) {
        if self.lost.insert(id, fault).is_none() {
            tracing::error!(id = id.0, fault = fault.as_str(), "an experiment lost a write; it fails");
            let _ = self.deps.lost.send((id, fault));
        }
    }

    /// Retries the final statuses that wait; gives up on those older than [`DEFER_FOR`].
    async fn retry_deferred(&mut self) {
        let waiting = std::mem::take(&mut self.deferred);
        for d in waiting {
            if d.since.elapsed() > DEFER_FOR {
                ack(d.op, Err(StoreError::Fault { fault: Fault::Other, detail: "gave up after 30 min".into() }));
                continue;
            }
            let since = d.since;
            let before = self.deferred.len();
            self.alone(d.op).await;
            if let Some(again) = self.deferred.get_mut(before) {
                again.since = since;
            }
        }
    }
}

pub(crate) async fn writer(conn: SqliteConnection, mut rx: mpsc::Receiver<WriteOp>, deps: WriterDeps) {
    let mut w = Writer { conn: Some(conn), deps, lost: HashMap::new(), deferred: Vec::new(), digests: HashMap::new() };
    w.deps.space.ensure_reserve();
    let mut ops = Vec::with_capacity(GROUP);
    loop {
        let faulted = w.deps.health.current().is_some() || !w.deferred.is_empty();
        let first = if faulted {
            match tokio::time::timeout(RETRY_EVERY, rx.recv()).await {
                Ok(Some(op)) => Some(op),
                Ok(None) => break,
                Err(_) => None,
            }
        } else {
            match rx.recv().await {
                Some(op) => Some(op),
                None => break,
            }
        };
        if !w.deferred.is_empty() {
            w.retry_deferred().await;
        }
        let Some(first) = first else {
            if w.deps.health.current().is_some() {
                // Nothing to write, a fault set: see whether it has cleared.
                w.alone(WriteOp::Probe(None)).await;
            }
            continue;
        };
        ops.push(first);
        while ops.len() < GROUP {
            match rx.try_recv() {
                Ok(op) => ops.push(op),
                Err(_) => break,
            }
        }
        ops.retain(|op| w.keep(op));
        if let Some(i) = ops.iter().position(|op| matches!(op, WriteOp::Checkpoint(_))) {
            // Outside any transaction, after what came before it.
            let rest = ops.split_off(i);
            let mut rest = rest.into_iter();
            let cp = rest.next().expect("checkpoint op");
            if !ops.is_empty() {
                for op in std::mem::take(&mut ops) {
                    w.alone(op).await;
                }
            }
            let r = w.checkpoint().await;
            ack(cp, r.map(|_| Done::Value(None)));
            for op in rest {
                w.alone(op).await;
            }
            continue;
        }
        for op in ops.iter_mut() {
            w.amend(op);
        }
        if ops.is_empty() {
            continue;
        }
        let t0 = Instant::now();
        let group = w.commit(&ops).await;
        let ns = t0.elapsed().as_nanos() as u64;
        if let Ok(mut h) = w.deps.times.lock() {
            h.record(ns);
        }
        match group {
            Ok(results) => {
                w.committed(&ops);
                for (op, r) in ops.drain(..).zip(results) {
                    ack(op, Ok(r));
                }
            }
            Err(f) => {
                // One bad op must not sink the others: redo them one transaction each.
                tracing::warn!(fault = f.fault.as_str(), error = %f.detail, "group commit failed; retrying one by one");
                w.failed(&f);
                for op in std::mem::take(&mut ops) {
                    if w.keep(&op) {
                        w.alone(op).await;
                    }
                }
            }
        }
    }
}
