//! SQLite storage (sqlx, WAL): experiments, their status history and every sample.
//!
//! All writes go through one writer task that owns one connection and commits whatever
//! is waiting in one transaction (group commit): many concurrent jobs' sample batches cost
//! one fsync. Writes are ordered, so an experiment's final status is committed only after
//! all its samples are. Reads use a separate pool (WAL lets them run during writes), and
//! the checkpointer copies the log into the database file on a connection of its own.
//!
//! Crash safety: sample batches are committed as they come, so a kill loses at most the
//! batch in flight; the final status, metrics and timing of an experiment are written in a
//! single transaction (never half a record); `recover` marks experiments that were running
//! when the gateway died as `aborted` and returns the queue to resume.

use std::any::Any;
use std::path::Path;
use std::str::FromStr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures::future::BoxFuture;
use futures::Stream;
use rt_core::rt::timing::Histogram;
use rt_core::sample::Sample;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Connection, Row, SqliteConnection, SqlitePool};
use tokio::sync::{mpsc, oneshot};

use super::blocks::{decode, Batch, BLOCK};
use super::checkpointer::{checkpointer, CheckpointTimes, CheckpointerDeps};
use super::error::{StoreError, StoreResult};
use super::fault::{Fault, Health};
use super::ops::{Ack, ExecFn, WriteOp};
use super::rows::{ExperimentRow, Finish, ListFilter, NewExperiment, Viewed};
use super::space::{Space, Ticket};
use super::writer::{writer, CommitTimes, OpTimes, WriterDeps};
use crate::domain::{ExperimentId, Status};

/// How the store guards its disk (TOML `[storage]`).
#[derive(Debug, Clone, PartialEq)]
pub struct StoreOptions {
    /// New records are refused (507) when they would leave less than this free.
    pub min_free_bytes: u64,
    /// Size of the reserve file released at the first "disk full" (0: none).
    pub reserve_bytes: u64,
    /// Test hook: while this file exists and names a fault, every write fails with it.
    pub fault_injection_file: Option<std::path::PathBuf>,
    /// Samples of experiments finished longer ago than this are removed (records kept).
    pub retention_days: Option<u32>,
    /// Largest storage one owner's records may take.
    pub quota_bytes_per_owner: Option<u64>,
}

impl Default for StoreOptions {
    fn default() -> Self {
        Self {
            min_free_bytes: 256_000_000,
            reserve_bytes: 16_000_000,
            fault_injection_file: None,
            retention_days: None,
            quota_bytes_per_owner: None,
        }
    }
}

/// What a prune removes (or would).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PrunePlan {
    pub experiments: u64,
    pub samples: u64,
    /// Bytes of sample data (the database file shrinks only by VACUUM; SQLite reuses the pages).
    pub bytes: u64,
}

/// Experiments that lost a write to a storage fault, with the fault.
pub type LostWrites = mpsc::UnboundedReceiver<(ExperimentId, Fault)>;

/// Handle to the store; cheap to clone.
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
    writer: mpsc::Sender<WriteOp>,
    commits: CommitTimes,
    checkpoints: CheckpointTimes,
    op_times: Arc<OpTimes>,
    health: Arc<Health>,
    space: Arc<Space>,
    lost: Arc<Mutex<Option<LostWrites>>>,
    path: std::path::PathBuf,
    options: Arc<StoreOptions>,
}

/// A sender of sample batches usable from blocking threads.
#[derive(Debug, Clone)]
pub struct SampleSink {
    tx: mpsc::Sender<WriteOp>,
}

impl SampleSink {
    /// Queues a batch made ready by its producer (waits while the writer is behind:
    /// back-pressure on batch jobs only).
    pub fn blocking_send_batch(&self, id: ExperimentId, batch: Batch) -> StoreResult<()> {
        self.tx.blocking_send(WriteOp::Samples(id, batch)).map_err(|_| StoreError::Closed)
    }
    /// A sink whose batches arrive on the receiver it returns instead of at a writer (tests
    /// of what producers send).
    #[cfg(test)]
    pub(crate) fn to_channel(capacity: usize) -> (Self, mpsc::Receiver<WriteOp>) {
        let (tx, rx) = mpsc::channel(capacity);
        (Self { tx }, rx)
    }
    /// Queues a batch made ready by its producer, from async code.
    #[cfg(test)]
    pub(crate) async fn send_batch(&self, id: ExperimentId, batch: Batch) -> StoreResult<()> {
        self.tx.send(WriteOp::Samples(id, batch)).await.map_err(|_| StoreError::Closed)
    }
    /// Queues a batch from async code, which the writer encodes and hashes (the ingest
    /// benchmark, tests).
    pub async fn send(&self, id: ExperimentId, batch: Vec<Sample>) -> StoreResult<()> {
        self.tx.send(WriteOp::Samples(id, Batch::unhashed(batch))).await.map_err(|_| StoreError::Closed)
    }
}

/// Bytes the write-ahead log may take before it is checkpointed and cut back: half the
/// free-space watermark, between 400 kB and 40 MB (so the WAL always fits in the space the
/// watermark keeps free, and large commits still checkpoint rarely).
pub fn wal_limit(min_free_bytes: u64) -> u64 {
    (min_free_bytes / 2).clamp(100 * 4096, 10_000 * 4096)
}

fn options(path: &Path, min_free_bytes: u64) -> Result<SqliteConnectOptions, sqlx::Error> {
    let wal = wal_limit(min_free_bytes);
    Ok(SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))?
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Normal)
        .busy_timeout(Duration::from_secs(10))
        .foreign_keys(true)
        // Checkpoint every `wal` bytes of WAL (4 kB pages), and cut the file back to that
        // size after a checkpoint has emptied it.
        .pragma("wal_autocheckpoint", (wal / 4096).to_string())
        .pragma("journal_size_limit", wal.to_string()))
}

/// The runs made for assignments of the courses a user (bound after it, by name) teaches.
const TAUGHT_RUNS: &str = "SELECT r.experiment_id FROM assignment_runs r JOIN assignments a ON a.id = r.assignment_id \
     JOIN course_members m ON m.course_id = a.course_id AND m.role = 'instructor' \
     JOIN users u ON u.id = m.user_id WHERE u.name = ";

impl Store {
    /// Opens (creating and migrating) `dir/gateway.sqlite` with the default options.
    pub async fn open(dir: &Path) -> StoreResult<Self> {
        Self::open_with(dir, &StoreOptions::default()).await
    }

    /// Opens the database a gateway has already made in `dir` (migrating it): the commands
    /// beside `serve` (`user`, `token`, `prune`, `verify`) never create one, so a wrong
    /// `--data-dir` is an error naming it, not a new empty database.
    pub async fn open_existing(dir: &Path) -> StoreResult<Self> {
        if !dir.join("gateway.sqlite").is_file() {
            return Err(StoreError::NoDatabase(dir.to_path_buf()));
        }
        Self::open(dir).await
    }

    /// Opens (creating and migrating) `dir/gateway.sqlite`.
    pub async fn open_with(dir: &Path, o: &StoreOptions) -> StoreResult<Self> {
        // The data directory holds password hashes and every record: only the gateway's user
        // may enter it (made 0700 here; an existing one keeps the mode its admin gave it).
        if !dir.exists() {
            use std::os::unix::fs::DirBuilderExt;
            std::fs::DirBuilder::new().recursive(true).mode(0o700).create(dir).map_err(sqlx::Error::Io)?;
        }
        let path = dir.join("gateway.sqlite");
        // Another program's file, or a damaged one, is refused before anything writes to it.
        super::integrity::check(&path).await.map_err(|e| StoreError::Refused(Box::new(e)))?;
        let opts = options(&path, o.min_free_bytes)?;
        let mut conn = SqliteConnection::connect_with(&opts).await?;
        Self::private(&path);
        super::schema::migrator().run(&mut conn).await.map_err(sqlx::Error::from)?;
        // SQLite gives its -wal and -shm files the database's mode; older ones are mended here.
        for ext in ["sqlite-wal", "sqlite-shm"] {
            Self::private(&path.with_extension(ext));
        }
        sqlx::query(&format!("PRAGMA application_id = {}", super::integrity::APPLICATION_ID))
            .execute(&mut conn)
            .await?;
        // No ping before each read (sqlx's default): a connection to a local file does not go
        // stale, and the ping was one more round trip to its thread per read (issue 30).
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
            .test_before_acquire(false)
            .connect_with(opts.clone().read_only(true))
            .await?;
        let (tx, rx) = mpsc::channel(1024);
        let commits: CommitTimes = Arc::new(Mutex::new(Histogram::default()));
        let op_times = Arc::new(OpTimes::default());
        let health = Arc::new(Health::default());
        let space = Space::new(dir, o.min_free_bytes, o.reserve_bytes);
        let (lost_tx, lost_rx) = mpsc::unbounded_channel();
        let (commits_tx, commits_rx) = tokio::sync::watch::channel(0);
        let checkpoints: CheckpointTimes = Arc::new(Mutex::new(Histogram::default()));
        tokio::spawn(checkpointer(CheckpointerDeps {
            opts: opts.clone(),
            commits: commits_rx,
            inject: o.fault_injection_file.clone(),
            health: health.clone(),
            times: checkpoints.clone(),
        }));
        let deps = WriterDeps {
            opts,
            health: health.clone(),
            space: space.clone(),
            lost: lost_tx,
            inject: o.fault_injection_file.clone(),
            times: commits.clone(),
            op_times: op_times.clone(),
            commits: commits_tx,
        };
        tokio::spawn(writer(conn, rx, deps));
        Ok(Self {
            pool,
            writer: tx,
            commits,
            checkpoints,
            op_times,
            health,
            space,
            lost: Arc::new(Mutex::new(Some(lost_rx))),
            path,
            options: Arc::new(o.clone()),
        })
    }

    /// Makes `path` readable and writable by its owner only (0600), if it exists. The database
    /// and its backups hold password hashes and every record; whatever the umask, other local
    /// users read none of it.
    pub fn private(path: &Path) {
        use std::os::unix::fs::PermissionsExt;
        if path.exists() {
            if let Err(e) = std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)) {
                tracing::warn!(path = %path.display(), error = %e, "cannot make the file private (0600)");
            }
        }
    }

    /// The experiments that lose writes to storage faults, as they do (taken once, by the
    /// jobs layer).
    pub fn take_lost_writes(&self) -> Option<LostWrites> {
        self.lost.lock().expect("lost lock").take()
    }

    /// The storage fault now (set by a failed write, cleared by the next commit).
    pub fn fault(&self) -> Option<(Fault, String)> {
        self.health.current()
    }

    /// Failed writes per kind since the start.
    pub fn errors(&self) -> Vec<(Fault, u64)> {
        self.health.errors()
    }

    pub fn options(&self) -> &StoreOptions {
        &self.options
    }

    /// The database file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Sizes of the database file and its WAL, bytes.
    pub fn file_sizes(&self) -> (u64, u64) {
        let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
        (size(&self.path), size(&self.path.with_extension("sqlite-wal")))
    }

    pub fn space(&self) -> &Arc<Space> {
        &self.space
    }

    /// Promises room for a new record of `samples` samples, or says why not: a storage
    /// fault now, or too little space above the watermark.
    pub fn admit(&self, samples: u64) -> StoreResult<Ticket> {
        self.admit_with(samples, 0)
    }

    /// [`Self::admit`] with `extra` bytes besides the samples (a realtime run's video).
    pub fn admit_with(&self, samples: u64, extra: u64) -> StoreResult<Ticket> {
        if let Some((fault, detail)) = self.fault() {
            return Err(StoreError::Fault { fault, detail });
        }
        self.space.admit(super::space::record_bytes(samples).saturating_add(extra)).map_err(StoreError::NoSpace)
    }

    /// Time spent applying sample batches and record ends so far.
    pub fn op_times(&self) -> &OpTimes {
        &self.op_times
    }

    /// Durations of the group commits so far, ns.
    pub fn commit_times(&self) -> Histogram {
        self.commits.lock().map(|h| *h).unwrap_or_default()
    }

    /// Durations of the checkpointer's passive checkpoints so far, ns.
    pub fn checkpoint_times(&self) -> Histogram {
        self.checkpoints.lock().map(|h| *h).unwrap_or_default()
    }

    pub async fn counts_by_status(&self) -> StoreResult<Vec<(String, i64)>> {
        let rows = sqlx::query("SELECT status, COUNT(*) FROM experiments GROUP BY status ORDER BY status")
            .fetch_all(&self.pool)
            .await?;
        Ok(rows.iter().map(|r| (r.get(0), r.get(1))).collect())
    }

    pub fn sink(&self) -> SampleSink {
        SampleSink { tx: self.writer.clone() }
    }

    async fn call<T>(&self, make: impl FnOnce(Ack<T>) -> WriteOp) -> StoreResult<T> {
        let (tx, rx) = oneshot::channel();
        self.writer.send(make(tx)).await.map_err(|_| StoreError::Closed)?;
        rx.await.map_err(|_| StoreError::Closed)?
    }

    /// [`Store::write`] for a write that refuses nothing (`f` returns its value alone).
    pub(crate) async fn write_ok<T, F>(&self, f: F) -> StoreResult<T>
    where
        T: Send + 'static,
        F: for<'c> Fn(&'c mut SqliteConnection) -> BoxFuture<'c, Result<T, sqlx::Error>> + Send + Sync + 'static,
    {
        let r = self
            .write(move |c| {
                let run = f(c);
                Box::pin(async move { run.await.map(Ok::<T, std::convert::Infallible>) })
            })
            .await?;
        match r {
            Ok(t) => Ok(t),
            Err(never) => match never {},
        }
    }

    /// Runs `f` in the one writer, in a savepoint of its transaction: how accounts,
    /// sessions, shares, bookings, lease epochs and the audit log write, so that the storage
    /// fault rules cover them too (their callers hear a fault as the store's error).
    ///
    /// `f` may run more than once (a failed group is redone one write at a time): it reads
    /// what it needs inside. `Ok(Err(e))` is a refusal (`e`, e.g. a clash): its writes are
    /// rolled back, the rest of the group commits, and no storage fault is set.
    pub(crate) async fn write<T, E, F>(&self, f: F) -> StoreResult<Result<T, E>>
    where
        T: Send + 'static,
        E: Send + 'static,
        F: for<'c> Fn(&'c mut SqliteConnection) -> BoxFuture<'c, Result<Result<T, E>, sqlx::Error>>
            + Send
            + Sync
            + 'static,
    {
        let op: ExecFn = Box::new(move |c| {
            let run = f(c);
            Box::pin(async move {
                Ok(match run.await? {
                    Ok(t) => Ok(Box::new(t) as Box<dyn Any + Send>),
                    Err(e) => Err(Box::new(e) as Box<dyn Any + Send>),
                })
            })
        });
        let mistyped = || StoreError::Write("a write came back with another type".into());
        Ok(match self.call(|ack| WriteOp::Exec(op, ack)).await? {
            Ok(t) => Ok(*t.downcast::<T>().map_err(|_| mistyped())?),
            Err(e) => Err(*e.downcast::<E>().map_err(|_| mistyped())?),
        })
    }

    /// The read-only pool, for the other tables' reads (accounts, bookings).
    pub(crate) fn reader(&self) -> &SqlitePool {
        &self.pool
    }

    pub async fn insert(&self, e: NewExperiment) -> StoreResult<ExperimentId> {
        self.call(|ack| WriteOp::Insert(e, ack)).await
    }

    /// Stores an identified model (JSON) made from `experiment` by `owner`; its id.
    pub async fn insert_model(&self, experiment: ExperimentId, owner: &str, model: String) -> StoreResult<i64> {
        let owner = owner.to_string();
        self.call(|ack| WriteOp::Model(experiment, owner, model, ack)).await
    }

    /// An identified model: (experiment, owner, created_at, model JSON).
    pub async fn model(&self, id: i64) -> StoreResult<Option<(ExperimentId, String, String, String)>> {
        let row = sqlx::query("SELECT experiment_id, owner, created_at, model FROM models WHERE id = ?")
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        Ok(row.map(|r| (r.get(0), r.get(1), r.get(2), r.get(3))))
    }

    pub async fn set_running(&self, id: ExperimentId) -> StoreResult<()> {
        self.writer.send(WriteOp::Running(id)).await.map_err(|_| StoreError::Closed)
    }

    /// Removes a finished experiment with its samples; false if there is no finished one.
    pub async fn delete(&self, id: ExperimentId) -> StoreResult<bool> {
        Ok(self.call(|ack| WriteOp::Delete(id, ack)).await? > 0)
    }

    /// Proves the database takes writes: rewrites one row through the writer.
    pub async fn probe(&self) -> StoreResult<()> {
        self.call(|a| WriteOp::Probe(Some(a))).await
    }

    pub async fn finish(&self, id: ExperimentId, f: Finish) -> StoreResult<()> {
        self.call(|ack| WriteOp::Finish(id, f, ack)).await
    }

    /// Commits what is queued, then checkpoints the WAL into the database file and empties
    /// it (at a clean stop, so the data directory holds one self-contained file).
    pub async fn checkpoint(&self) -> StoreResult<()> {
        self.call(WriteOp::Checkpoint).await
    }

    /// Waits until everything queued before it is committed.
    pub async fn flush(&self) -> StoreResult<()> {
        self.call(WriteOp::Barrier).await
    }

    pub async fn get(&self, id: ExperimentId) -> StoreResult<Option<ExperimentRow>> {
        let row = sqlx::query("SELECT * FROM experiments WHERE id = ?").bind(id).fetch_optional(&self.pool).await?;
        Ok(row.map(|r| to_row(&r)).transpose()?)
    }

    /// A record with its status history and who it is shared with ([`Store::get`],
    /// [`Store::history`], [`Store::shares`]) in one read: what a record's view needs, read
    /// once per long-poll's answer (issue 30: each read is two thread hand-offs).
    pub async fn get_viewed(&self, id: ExperimentId) -> StoreResult<Option<Viewed>> {
        let row = sqlx::query(
            "SELECT e.*, \
             (SELECT json_group_array(json_array(status, at, detail) ORDER BY rowid) FROM status_history \
               WHERE experiment_id = e.id) AS history_json, \
             (SELECT json_group_array(user ORDER BY user) FROM experiment_shares \
               WHERE experiment_id = e.id) AS shares_json \
             FROM experiments e WHERE e.id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        let Some(r) = row else { return Ok(None) };
        let corrupt =
            |what: &'static str, e: serde_json::Error| StoreError::Corrupt { id: id.0, what, detail: e.to_string() };
        let history: Vec<(String, String, Option<String>)> =
            serde_json::from_str(r.try_get("history_json")?).map_err(|e| corrupt("status history", e))?;
        let shared_with: Vec<String> =
            serde_json::from_str(r.try_get("shares_json")?).map_err(|e| corrupt("shares", e))?;
        Ok(Some(Viewed {
            row: to_row(&r)?,
            history: history.into_iter().map(|(s, at, d)| (s.parse().unwrap_or(Status::Failed), at, d)).collect(),
            shared_with,
        }))
    }

    pub async fn history(&self, id: ExperimentId) -> StoreResult<Vec<(Status, String, Option<String>)>> {
        let rows = sqlx::query("SELECT status, at, detail FROM status_history WHERE experiment_id = ? ORDER BY rowid")
            .bind(id)
            .fetch_all(&self.pool)
            .await?;
        Ok(rows
            .iter()
            .map(|r| {
                let s: String = r.get("status");
                (s.parse().unwrap_or(Status::Failed), r.get("at"), r.get("detail"))
            })
            .collect())
    }

    pub async fn list(&self, f: &ListFilter) -> StoreResult<Vec<ExperimentRow>> {
        let mut q = sqlx::QueryBuilder::new("SELECT * FROM experiments WHERE 1 = 1");
        if let Some(r) = &f.rig {
            q.push(" AND rig = ").push_bind(r.clone());
        }
        if let Some(s) = f.status {
            q.push(" AND status = ").push_bind(s.as_str());
        }
        if let Some(o) = &f.owner {
            q.push(" AND owner = ").push_bind(o.clone());
        }
        if let Some(s) = &f.since {
            q.push(" AND created_at >= ").push_bind(s.clone());
        }
        if let Some(u) = &f.until {
            q.push(" AND created_at < ").push_bind(u.clone());
        }
        if let Some(b) = f.before_id {
            q.push(" AND id < ").push_bind(b);
        }
        if let Some(v) = &f.visible_to {
            q.push(" AND (owner = ").push_bind(v.clone());
            q.push(" OR id IN (SELECT experiment_id FROM experiment_shares WHERE user = ").push_bind(v.clone());
            q.push(") OR id IN (").push(TAUGHT_RUNS).push_bind(v.clone());
            q.push("))");
        }
        q.push(" ORDER BY id DESC LIMIT ").push_bind(i64::from(f.limit));
        let rows = q.build().fetch_all(&self.pool).await?;
        Ok(rows.iter().map(to_row).collect::<Result<_, _>>()?)
    }

    /// At start-up: experiments left `running` by a crash become `aborted`; returns the
    /// ids marked and the queued experiments (oldest first) to resume.
    pub async fn recover(&self) -> StoreResult<(Vec<ExperimentId>, Vec<ExperimentRow>)> {
        let running = sqlx::query("SELECT id FROM experiments WHERE status = 'running' ORDER BY id")
            .fetch_all(&self.pool)
            .await?;
        let mut aborted = Vec::new();
        for r in running {
            let id: ExperimentId = r.get("id");
            self.finish(
                id,
                Finish {
                    status: Status::Aborted,
                    detail: Some("the gateway stopped while it was running; committed samples kept".into()),
                    metrics: None,
                    timing: None,
                    error: Some("aborted: the gateway stopped while the experiment was running".into()),
                    twin: None,
                },
            )
            .await?;
            aborted.push(id);
        }
        let queued = sqlx::query("SELECT * FROM experiments WHERE status = 'queued' ORDER BY id")
            .fetch_all(&self.pool)
            .await?
            .iter()
            .map(to_row)
            .collect::<Result<Vec<_>, _>>()?;
        Ok((aborted, queued))
    }

    /// What pruning the samples of experiments finished before `cutoff` (stored form) would
    /// remove: (experiments, samples, bytes).
    pub async fn prune_plan(&self, cutoff: &str) -> StoreResult<PrunePlan> {
        let r = sqlx::query(
            "SELECT COUNT(*), COALESCE(SUM(b.n), 0), COALESCE(SUM(b.bytes), 0) FROM experiments e \
             JOIN (SELECT experiment_id, SUM(count) AS n, SUM(length(data)) AS bytes FROM sample_blocks \
             GROUP BY experiment_id) b ON b.experiment_id = e.id \
             WHERE e.status NOT IN ('queued', 'running') AND e.finished_at < ?",
        )
        .bind(cutoff)
        .fetch_one(&self.pool)
        .await?;
        Ok(PrunePlan {
            experiments: r.get::<i64, _>(0) as u64,
            samples: r.get::<i64, _>(1) as u64,
            bytes: r.get::<i64, _>(2) as u64,
        })
    }

    /// Removes the samples of experiments finished before `cutoff`, keeping their records
    /// and metrics; a few experiments per transaction, so other writes are not held up.
    pub async fn prune(&self, cutoff: &str) -> StoreResult<PrunePlan> {
        let plan = self.prune_plan(cutoff).await?;
        while self.call(|a| WriteOp::Prune(cutoff.to_string(), a)).await? > 0 {}
        Ok(plan)
    }

    /// What each owner's records take: (owner, experiments, stored samples), largest first.
    pub async fn usage(&self) -> StoreResult<Vec<(String, u64, u64)>> {
        let rows = sqlx::query(
            "SELECT owner, COUNT(*), COALESCE(SUM(CASE WHEN samples_pruned_at IS NULL THEN sample_count ELSE 0 END), 0) \
             AS n FROM experiments GROUP BY owner ORDER BY n DESC, owner",
        )
        .fetch_all(&self.pool)
        .await?;
        Ok(rows.iter().map(|r| (r.get(0), r.get::<i64, _>(1) as u64, r.get::<i64, _>(2) as u64)).collect())
    }

    /// Bytes one owner's finished records take (estimated as admission counts them; queued
    /// and running ones are counted by their tickets instead).
    pub async fn owner_bytes(&self, owner: &str) -> StoreResult<u64> {
        let r = sqlx::query(
            "SELECT COUNT(*), \
             COALESCE(SUM(CASE WHEN samples_pruned_at IS NULL THEN sample_count + twin_count ELSE 0 END), 0) \
             FROM experiments WHERE owner = ? AND status NOT IN ('queued', 'running')",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        let (n, samples) = (r.get::<i64, _>(0) as u64, r.get::<i64, _>(1) as u64);
        let video: i64 = sqlx::query_scalar(
            "SELECT COALESCE(SUM(length(f.data)), 0) FROM camera_frames f JOIN experiments e ON e.id = f.experiment_id \
             WHERE e.owner = ? AND e.status NOT IN ('queued', 'running')",
        )
        .bind(owner)
        .fetch_one(&self.pool)
        .await?;
        Ok(samples * super::space::BYTES_PER_SAMPLE + n * super::space::BYTES_PER_RECORD + video as u64)
    }

    /// Experiments `owner` submitted at or after `since` (stored form), and the oldest
    /// such submission's time.
    pub async fn submissions_since(&self, owner: &str, since: &str) -> StoreResult<(u64, Option<String>)> {
        let r = sqlx::query("SELECT COUNT(*), MIN(created_at) FROM experiments WHERE owner = ? AND created_at >= ?")
            .bind(owner)
            .bind(since)
            .fetch_one(&self.pool)
            .await?;
        Ok((r.get::<i64, _>(0) as u64, r.get(1)))
    }

    /// Whether experiment `id` is shared with `user`: by a share, or as a run made for an
    /// assignment of a course `user` teaches (read-only, like a share: `classes/`).
    pub async fn shared_with(&self, id: ExperimentId, user: &str) -> StoreResult<bool> {
        let n: i64 = sqlx::query_scalar(&format!(
            "SELECT (SELECT COUNT(*) FROM experiment_shares WHERE experiment_id = ? AND user = ?) + \
             (SELECT COUNT(*) FROM ({TAUGHT_RUNS}?) WHERE experiment_id = ?)"
        ))
        .bind(id)
        .bind(user)
        .bind(user)
        .bind(id)
        .fetch_one(&self.pool)
        .await?;
        Ok(n > 0)
    }

    /// The users experiment `id` is shared with.
    pub async fn shares(&self, id: ExperimentId) -> StoreResult<Vec<String>> {
        Ok(sqlx::query_scalar("SELECT user FROM experiment_shares WHERE experiment_id = ? ORDER BY user")
            .bind(id)
            .fetch_all(&self.pool)
            .await?)
    }

    /// Streams an experiment's samples in order, a page of blocks at a time (no
    /// whole-record buffer).
    pub fn samples(&self, id: ExperimentId) -> impl Stream<Item = StoreResult<Vec<Sample>>> + Send + 'static {
        self.samples_from(id, 0)
    }

    /// Streams the digital twin's prediction of a hardware record, like [`Store::samples`]
    /// (empty when the record has none).
    pub fn twin_samples(&self, id: ExperimentId) -> impl Stream<Item = StoreResult<Vec<Sample>>> + Send + 'static {
        self.twin_samples_from(id, 0)
    }

    /// Like [`Store::twin_samples`], from the block holding sample `from` on.
    pub fn twin_samples_from(
        &self,
        id: ExperimentId,
        from: u64,
    ) -> impl Stream<Item = StoreResult<Vec<Sample>>> + Send + 'static {
        self.blocks(Series::Twin, id, from)
    }

    /// Like [`Store::samples`], from the block holding sample `from` on (the first page may
    /// start up to one block earlier: callers skip `seq < from`).
    pub fn samples_from(
        &self,
        id: ExperimentId,
        from: u64,
    ) -> impl Stream<Item = StoreResult<Vec<Sample>>> + Send + 'static {
        self.blocks(Series::Measured, id, from)
    }

    fn blocks(
        &self,
        series: Series,
        id: ExperimentId,
        from: u64,
    ) -> impl Stream<Item = StoreResult<Vec<Sample>>> + Send + 'static {
        const PAGE: i64 = 8;
        let pool = self.pool.clone();
        let from = i64::try_from(from).unwrap_or(i64::MAX);
        futures::stream::try_unfold(Some(-1i64), move |after| {
            let pool = pool.clone();
            async move {
                let Some(after) = after else { return Ok(None) };
                let rows =
                    sqlx::query(series.query()).bind(id).bind(after).bind(from).bind(PAGE).fetch_all(&pool).await?;
                if rows.is_empty() {
                    return Ok(None);
                }
                let mut page = Vec::with_capacity(rows.len() * BLOCK);
                let mut last = after;
                for r in &rows {
                    last = r.get(0);
                    decode(last, r.get(1), r.get(2), r.get::<&[u8], _>(3), &mut page)
                        .map_err(|e| StoreError::Corrupt { id: id.0, what: "sample block", detail: e.to_string() })?;
                }
                let next = (rows.len() as i64 == PAGE).then_some(last);
                Ok(Some((page, next)))
            }
        })
    }

    pub async fn sample_count(&self, id: ExperimentId) -> StoreResult<u64> {
        let n: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(count), 0) FROM sample_blocks WHERE experiment_id = ?")
            .bind(id)
            .fetch_one(&self.pool)
            .await?;
        Ok(n as u64)
    }
}

/// Which of a record's sample series a read is of.
#[derive(Debug, Clone, Copy)]
enum Series {
    Measured,
    Twin,
}

impl Series {
    fn query(self) -> &'static str {
        match self {
            Self::Measured => {
                "SELECT first_seq, count, layout, data FROM sample_blocks WHERE experiment_id = ? AND first_seq > ? \
                 AND first_seq + count > ? ORDER BY first_seq LIMIT ?"
            }
            Self::Twin => {
                "SELECT first_seq, count, layout, data FROM twin_blocks WHERE experiment_id = ? AND first_seq > ? \
                 AND first_seq + count > ? ORDER BY first_seq LIMIT ?"
            }
        }
    }
}

fn to_row(r: &sqlx::sqlite::SqliteRow) -> Result<ExperimentRow, sqlx::Error> {
    let status: String = r.try_get("status")?;
    Ok(ExperimentRow {
        id: r.try_get("id")?,
        rig: r.try_get("rig")?,
        owner: r.try_get("owner")?,
        pacing: r.try_get("pacing")?,
        status: status.parse().map_err(|_| sqlx::Error::Decode(format!("status {status:?}").into()))?,
        request: r.try_get("request")?,
        derived: r.try_get("derived")?,
        stability: r.try_get("stability")?,
        metrics: r.try_get("metrics")?,
        timing: r.try_get("timing")?,
        error: r.try_get("error")?,
        ticks: r.try_get::<i64, _>("ticks")? as u64,
        sample_count: r.try_get::<i64, _>("sample_count")? as u64,
        created_at: r.try_get("created_at")?,
        started_at: r.try_get("started_at")?,
        finished_at: r.try_get("finished_at")?,
        samples_pruned_at: r.try_get("samples_pruned_at")?,
        twin: r.try_get("twin")?,
        twin_count: r.try_get::<i64, _>("twin_count")? as u64,
        model_version: r.try_get("model_version")?,
        digest: r.try_get("digest")?,
        version: r.try_get("version")?,
    })
}
