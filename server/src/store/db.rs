//! SQLite storage (sqlx, WAL): experiments, their status history and every sample.
//!
//! All writes go through one writer task that owns one connection and commits whatever
//! is waiting in one transaction (group commit): many concurrent jobs' sample batches cost
//! one fsync. Writes are ordered, so an experiment's final status is committed only after
//! all its samples are. Reads use a separate pool (WAL lets them run during writes).
//!
//! Crash safety: sample batches are committed as they come, so a kill loses at most the
//! batch in flight; the final status, metrics and timing of an experiment are written in a
//! single transaction (never half a record); `recover` marks experiments that were running
//! when the gateway died as `aborted` and returns the queue to resume.

use std::path::Path;
use std::str::FromStr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures::Stream;
use rt_core::rt::timing::Histogram;
use rt_core::sample::Sample;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Connection, Row, SqliteConnection, SqlitePool};
use tokio::sync::{mpsc, oneshot};

use super::blocks::{decode, BLOCK, LAYOUT};
use super::error::{StoreError, StoreResult};
use super::rows::{ExperimentRow, Finish, ListFilter, NewExperiment};
use super::writer::{writer, Ack, CommitTimes, WriteOp};
use crate::dto::Status;

/// Handle to the store; cheap to clone.
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
    writer: mpsc::Sender<WriteOp>,
    commits: CommitTimes,
}

/// A sender of sample batches usable from blocking threads.
#[derive(Debug, Clone)]
pub struct SampleSink {
    tx: mpsc::Sender<WriteOp>,
}

impl SampleSink {
    /// Queues a batch (waits while the writer is behind: back-pressure on batch jobs only).
    pub fn blocking_send(&self, id: i64, batch: Vec<Sample>) -> StoreResult<()> {
        self.tx.blocking_send(WriteOp::Samples(id, batch)).map_err(|_| StoreError::Closed)
    }
    /// Queues a batch from async code (the ingest benchmark).
    pub async fn send(&self, id: i64, batch: Vec<Sample>) -> StoreResult<()> {
        self.tx.send(WriteOp::Samples(id, batch)).await.map_err(|_| StoreError::Closed)
    }
}

fn options(path: &Path) -> Result<SqliteConnectOptions, sqlx::Error> {
    Ok(SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))?
        .create_if_missing(true)
        .journal_mode(SqliteJournalMode::Wal)
        .synchronous(SqliteSynchronous::Normal)
        .busy_timeout(Duration::from_secs(10))
        .foreign_keys(true)
        // Checkpoint every ~40 MB of WAL instead of every 4 MB.
        .pragma("wal_autocheckpoint", "10000"))
}

impl Store {
    /// Opens (creating and migrating) `dir/gateway.sqlite`.
    pub async fn open(dir: &Path) -> StoreResult<Self> {
        std::fs::create_dir_all(dir).map_err(sqlx::Error::Io)?;
        let path = dir.join("gateway.sqlite");
        let opts = options(&path)?;
        let mut conn = SqliteConnection::connect_with(&opts).await?;
        sqlx::migrate!("../migrations").run(&mut conn).await.map_err(sqlx::Error::from)?;
        let pool = SqlitePoolOptions::new().max_connections(8).connect_with(opts.clone().read_only(true)).await?;
        let (tx, rx) = mpsc::channel(1024);
        let commits: CommitTimes = Arc::new(Mutex::new(Histogram::default()));
        tokio::spawn(writer(conn, rx, commits.clone()));
        Ok(Self { pool, writer: tx, commits })
    }

    /// Durations of the group commits so far, ns.
    pub fn commit_times(&self) -> Histogram {
        self.commits.lock().map(|h| *h).unwrap_or_default()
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
        rx.await.map_err(|_| StoreError::Closed)?.map_err(StoreError::Write)
    }

    pub async fn insert(&self, e: NewExperiment) -> StoreResult<i64> {
        self.call(|ack| WriteOp::Insert(e, ack)).await
    }

    pub async fn set_running(&self, id: i64) -> StoreResult<()> {
        self.writer.send(WriteOp::Running(id)).await.map_err(|_| StoreError::Closed)
    }

    /// Removes a finished experiment with its samples; false if there is no finished one.
    pub async fn delete(&self, id: i64) -> StoreResult<bool> {
        Ok(self.call(|ack| WriteOp::Delete(id, ack)).await? > 0)
    }

    /// Proves the database takes writes: rewrites one row through the writer.
    pub async fn probe(&self) -> StoreResult<()> {
        self.call(WriteOp::Probe).await
    }

    pub async fn finish(&self, id: i64, f: Finish) -> StoreResult<()> {
        self.call(|ack| WriteOp::Finish(id, f, ack)).await
    }

    /// Waits until everything queued before it is committed.
    pub async fn flush(&self) -> StoreResult<()> {
        self.call(WriteOp::Barrier).await
    }

    pub async fn get(&self, id: i64) -> StoreResult<Option<ExperimentRow>> {
        let row = sqlx::query("SELECT * FROM experiments WHERE id = ?").bind(id).fetch_optional(&self.pool).await?;
        Ok(row.map(|r| to_row(&r)).transpose()?)
    }

    pub async fn history(&self, id: i64) -> StoreResult<Vec<(Status, String, Option<String>)>> {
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
        q.push(" ORDER BY id DESC LIMIT ").push_bind(i64::from(f.limit));
        let rows = q.build().fetch_all(&self.pool).await?;
        Ok(rows.iter().map(to_row).collect::<Result<_, _>>()?)
    }

    /// At start-up: experiments left `running` by a crash become `aborted`; returns the
    /// ids marked and the queued experiments (oldest first) to resume.
    pub async fn recover(&self) -> StoreResult<(Vec<i64>, Vec<ExperimentRow>)> {
        let running = sqlx::query("SELECT id FROM experiments WHERE status = 'running' ORDER BY id")
            .fetch_all(&self.pool)
            .await?;
        let mut aborted = Vec::new();
        for r in running {
            let id: i64 = r.get("id");
            self.finish(
                id,
                Finish {
                    status: Status::Aborted,
                    detail: Some("the gateway stopped while it was running; committed samples kept".into()),
                    metrics: None,
                    timing: None,
                    error: Some("aborted: the gateway stopped while the experiment was running".into()),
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

    /// Streams an experiment's samples in order, a page of blocks at a time (no
    /// whole-record buffer).
    pub fn samples(&self, id: i64) -> impl Stream<Item = StoreResult<Vec<Sample>>> + Send + 'static {
        self.samples_from(id, 0)
    }

    /// Like [`Store::samples`], from the block holding sample `from` on (the first page may
    /// start up to one block earlier: callers skip `seq < from`).
    pub fn samples_from(&self, id: i64, from: u64) -> impl Stream<Item = StoreResult<Vec<Sample>>> + Send + 'static {
        const PAGE: i64 = 8;
        let pool = self.pool.clone();
        let from = i64::try_from(from).unwrap_or(i64::MAX);
        futures::stream::try_unfold(Some(-1i64), move |after| {
            let pool = pool.clone();
            async move {
                let Some(after) = after else { return Ok(None) };
                let rows = sqlx::query(
                    "SELECT first_seq, data, layout FROM sample_blocks WHERE experiment_id = ? AND first_seq > ? \
                     AND first_seq + count > ? ORDER BY first_seq LIMIT ?",
                )
                .bind(id)
                .bind(after)
                .bind(from)
                .bind(PAGE)
                .fetch_all(&pool)
                .await?;
                if rows.is_empty() {
                    return Ok(None);
                }
                let mut page = Vec::with_capacity(rows.len() * BLOCK);
                let mut last = after;
                for r in &rows {
                    last = r.get(0);
                    let layout: i64 = r.get(2);
                    if layout != LAYOUT {
                        return Err(StoreError::Corrupt {
                            id,
                            what: "sample block",
                            detail: format!("layout {layout} is not one this build reads ({LAYOUT})"),
                        });
                    }
                    decode(r.get::<&[u8], _>(1), &mut page);
                }
                let next = (rows.len() as i64 == PAGE).then_some(last);
                Ok(Some((page, next)))
            }
        })
    }

    pub async fn sample_count(&self, id: i64) -> StoreResult<u64> {
        let n: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(count), 0) FROM sample_blocks WHERE experiment_id = ?")
            .bind(id)
            .fetch_one(&self.pool)
            .await?;
        Ok(n as u64)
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
    })
}
