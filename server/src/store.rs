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
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::Stream;
use rt_core::sample::Sample;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Connection, Row, SqliteConnection, SqlitePool};
use tokio::sync::{mpsc, oneshot};

use crate::dto::Status;
use crate::time::now_rfc3339;

/// Samples per stored block.
const BLOCK: usize = 1000;
/// Bytes per sample in a block.
pub const RECORD: usize = 76;
/// Writes the writer commits together at most.
const GROUP: usize = 256;

/// A new experiment row.
#[derive(Debug, Clone)]
pub struct NewExperiment {
    pub rig: String,
    pub owner: String,
    pub pacing: String,
    pub request: String,
    pub derived: String,
    pub stability: String,
    pub ticks: u64,
}

/// An experiment row.
#[derive(Debug, Clone)]
pub struct ExperimentRow {
    pub id: i64,
    pub rig: String,
    pub owner: String,
    pub pacing: String,
    pub status: Status,
    pub request: String,
    pub derived: String,
    pub stability: String,
    pub metrics: Option<String>,
    pub timing: Option<String>,
    pub error: Option<String>,
    pub ticks: u64,
    pub sample_count: u64,
    pub created_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
}

/// The end of an experiment, written in one transaction.
#[derive(Debug, Clone)]
pub struct Finish {
    pub status: Status,
    pub detail: Option<String>,
    pub metrics: Option<String>,
    pub timing: Option<String>,
    pub error: Option<String>,
}

/// List filters.
#[derive(Debug, Clone, Default)]
pub struct ListFilter {
    pub rig: Option<String>,
    pub status: Option<Status>,
    pub owner: Option<String>,
    pub since: Option<String>,
    pub until: Option<String>,
    /// Only ids below this (cursor).
    pub before_id: Option<i64>,
    pub limit: u32,
}

type Ack<T> = oneshot::Sender<Result<T, String>>;

enum WriteOp {
    Insert(NewExperiment, Ack<i64>),
    Running(i64),
    Samples(i64, Vec<Sample>),
    Finish(i64, Finish, Ack<()>),
    Barrier(Ack<()>),
}

/// Handle to the store; cheap to clone.
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
    writer: mpsc::Sender<WriteOp>,
    stats: Arc<WriteStats>,
}

/// Group-commit durations, for /metrics.
#[derive(Debug, Default)]
pub struct WriteStats {
    pub sum_ns: AtomicU64,
    pub count: AtomicU64,
    pub max_ns: AtomicU64,
}

impl std::fmt::Debug for WriteOp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("WriteOp")
    }
}

/// A sender of sample batches usable from blocking threads.
#[derive(Debug, Clone)]
pub struct SampleSink {
    tx: mpsc::Sender<WriteOp>,
}

impl SampleSink {
    /// Queues a batch (waits while the writer is behind: back-pressure on batch jobs only).
    pub fn blocking_send(&self, id: i64, batch: Vec<Sample>) -> Result<(), String> {
        self.tx.blocking_send(WriteOp::Samples(id, batch)).map_err(|_| "the store is closed".to_string())
    }
    pub async fn send(&self, id: i64, batch: Vec<Sample>) -> Result<(), String> {
        self.tx.send(WriteOp::Samples(id, batch)).await.map_err(|_| "the store is closed".to_string())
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
    pub async fn open(dir: &Path) -> Result<Self, sqlx::Error> {
        std::fs::create_dir_all(dir).map_err(sqlx::Error::Io)?;
        let path = dir.join("gateway.sqlite");
        let opts = options(&path)?;
        let mut conn = SqliteConnection::connect_with(&opts).await?;
        sqlx::migrate!("../migrations").run(&mut conn).await?;
        let pool = SqlitePoolOptions::new().max_connections(8).connect_with(opts.clone().read_only(true)).await?;
        let (tx, rx) = mpsc::channel(1024);
        let stats = Arc::new(WriteStats::default());
        tokio::spawn(writer(conn, rx, stats.clone()));
        Ok(Self { pool, writer: tx, stats })
    }

    /// (sum ns, count, max ns) of group commits.
    pub fn write_stats(&self) -> (u64, u64, u64) {
        let s = &self.stats;
        (s.sum_ns.load(Ordering::Relaxed), s.count.load(Ordering::Relaxed), s.max_ns.load(Ordering::Relaxed))
    }

    pub async fn counts_by_status(&self) -> Result<Vec<(String, i64)>, sqlx::Error> {
        let rows = sqlx::query("SELECT status, COUNT(*) FROM experiments GROUP BY status ORDER BY status")
            .fetch_all(&self.pool)
            .await?;
        Ok(rows.iter().map(|r| (r.get(0), r.get(1))).collect())
    }

    pub fn sink(&self) -> SampleSink {
        SampleSink { tx: self.writer.clone() }
    }

    async fn call<T>(&self, make: impl FnOnce(Ack<T>) -> WriteOp) -> Result<T, sqlx::Error> {
        let (tx, rx) = oneshot::channel();
        self.writer.send(make(tx)).await.map_err(|_| sqlx::Error::PoolClosed)?;
        rx.await.map_err(|_| sqlx::Error::PoolClosed)?.map_err(sqlx::Error::Protocol)
    }

    pub async fn insert(&self, e: NewExperiment) -> Result<i64, sqlx::Error> {
        self.call(|ack| WriteOp::Insert(e, ack)).await
    }

    pub async fn set_running(&self, id: i64) -> Result<(), sqlx::Error> {
        self.writer.send(WriteOp::Running(id)).await.map_err(|_| sqlx::Error::PoolClosed)
    }

    pub async fn finish(&self, id: i64, f: Finish) -> Result<(), sqlx::Error> {
        self.call(|ack| WriteOp::Finish(id, f, ack)).await
    }

    /// Waits until everything queued before it is committed.
    pub async fn flush(&self) -> Result<(), sqlx::Error> {
        self.call(WriteOp::Barrier).await
    }

    pub async fn get(&self, id: i64) -> Result<Option<ExperimentRow>, sqlx::Error> {
        let row = sqlx::query("SELECT * FROM experiments WHERE id = ?").bind(id).fetch_optional(&self.pool).await?;
        row.map(|r| to_row(&r)).transpose()
    }

    pub async fn history(&self, id: i64) -> Result<Vec<(Status, String, Option<String>)>, sqlx::Error> {
        let rows = sqlx::query("SELECT status, at, detail FROM status_history WHERE experiment_id = ? ORDER BY rowid")
            .bind(id)
            .fetch_all(&self.pool)
            .await?;
        Ok(rows
            .iter()
            .map(|r| {
                let s: String = r.get("status");
                (Status::parse(&s).unwrap_or(Status::Failed), r.get("at"), r.get("detail"))
            })
            .collect())
    }

    pub async fn list(&self, f: &ListFilter) -> Result<Vec<ExperimentRow>, sqlx::Error> {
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
        rows.iter().map(to_row).collect()
    }

    /// At start-up: experiments left `running` by a crash become `aborted`; returns the
    /// ids marked and the queued experiments (oldest first) to resume.
    pub async fn recover(&self) -> Result<(Vec<i64>, Vec<ExperimentRow>), sqlx::Error> {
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
    pub fn samples(&self, id: i64) -> impl Stream<Item = Result<Vec<Sample>, sqlx::Error>> + Send + 'static {
        self.samples_from(id, 0)
    }

    /// Like [`Store::samples`], from the block holding sample `from` on (the first page may
    /// start up to one block earlier: callers skip `seq < from`).
    pub fn samples_from(
        &self,
        id: i64,
        from: u64,
    ) -> impl Stream<Item = Result<Vec<Sample>, sqlx::Error>> + Send + 'static {
        const PAGE: i64 = 8;
        let pool = self.pool.clone();
        let from = i64::try_from(from).unwrap_or(i64::MAX);
        futures::stream::try_unfold(Some(-1i64), move |after| {
            let pool = pool.clone();
            async move {
                let Some(after) = after else { return Ok(None) };
                let rows = sqlx::query(
                    "SELECT first_seq, data FROM sample_blocks WHERE experiment_id = ? AND first_seq > ? \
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
                    decode(r.get::<&[u8], _>(1), &mut page);
                }
                let next = (rows.len() as i64 == PAGE).then_some(last);
                Ok(Some((page, next)))
            }
        })
    }

    pub async fn sample_count(&self, id: i64) -> Result<u64, sqlx::Error> {
        let n: i64 = sqlx::query_scalar("SELECT COALESCE(SUM(count), 0) FROM sample_blocks WHERE experiment_id = ?")
            .bind(id)
            .fetch_one(&self.pool)
            .await?;
        Ok(n as u64)
    }
}

/// Appends the records of a block to `out`.
pub fn decode(data: &[u8], out: &mut Vec<Sample>) {
    let f = |b: &[u8], i: usize| f64::from_le_bytes(b[i..i + 8].try_into().expect("8 bytes"));
    for b in data.chunks_exact(RECORD) {
        out.push(Sample {
            t: f(b, 0),
            seq: u64::from_le_bytes(b[8..16].try_into().expect("8 bytes")),
            theta_t_ref: f(b, 16),
            theta_m_ref: f(b, 24),
            theta_m: f(b, 32),
            theta_t: f(b, 40),
            theta_t_est: f(b, 48),
            gamma_c: f(b, 56),
            voltage: f(b, 64),
            flags: u32::from_le_bytes(b[72..76].try_into().expect("4 bytes")),
        });
    }
}

/// Encodes samples as one block.
pub fn encode(samples: &[Sample]) -> Vec<u8> {
    let mut v = Vec::with_capacity(samples.len() * RECORD);
    for s in samples {
        v.extend_from_slice(&s.t.to_le_bytes());
        v.extend_from_slice(&s.seq.to_le_bytes());
        for x in [s.theta_t_ref, s.theta_m_ref, s.theta_m, s.theta_t, s.theta_t_est, s.gamma_c, s.voltage] {
            v.extend_from_slice(&x.to_le_bytes());
        }
        v.extend_from_slice(&s.flags.to_le_bytes());
    }
    v
}

fn to_row(r: &sqlx::sqlite::SqliteRow) -> Result<ExperimentRow, sqlx::Error> {
    let status: String = r.try_get("status")?;
    Ok(ExperimentRow {
        id: r.try_get("id")?,
        rig: r.try_get("rig")?,
        owner: r.try_get("owner")?,
        pacing: r.try_get("pacing")?,
        status: Status::parse(&status).ok_or_else(|| sqlx::Error::Decode(format!("status {status:?}").into()))?,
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

async fn insert_samples(conn: &mut SqliteConnection, id: i64, samples: &[Sample]) -> Result<(), sqlx::Error> {
    for block in samples.chunks(BLOCK) {
        sqlx::query("INSERT INTO sample_blocks (experiment_id, first_seq, count, data) VALUES (?, ?, ?, ?)")
            .bind(id)
            .bind(block[0].seq as i64)
            .bind(block.len() as i64)
            .bind(encode(block))
            .execute(&mut *conn)
            .await?;
    }
    sqlx::query("UPDATE experiments SET sample_count = sample_count + ? WHERE id = ?")
        .bind(samples.len() as i64)
        .bind(id)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

async fn history(
    conn: &mut SqliteConnection,
    id: i64,
    status: Status,
    detail: Option<&str>,
) -> Result<(), sqlx::Error> {
    sqlx::query("INSERT INTO status_history (experiment_id, at, status, detail) VALUES (?, ?, ?, ?)")
        .bind(id)
        .bind(now_rfc3339())
        .bind(status.as_str())
        .bind(detail)
        .execute(&mut *conn)
        .await?;
    Ok(())
}

/// Applies one op inside the current transaction; returns what to acknowledge with.
async fn apply(conn: &mut SqliteConnection, op: &WriteOp) -> Result<Option<i64>, sqlx::Error> {
    match op {
        WriteOp::Insert(e, _) => {
            let now = now_rfc3339();
            let id: i64 = sqlx::query_scalar(
                "INSERT INTO experiments (rig, owner, pacing, status, request, derived, stability, ticks, version, created_at) \
                 VALUES (?, ?, ?, 'queued', ?, ?, ?, ?, ?, ?) RETURNING id",
            )
            .bind(&e.rig)
            .bind(&e.owner)
            .bind(&e.pacing)
            .bind(&e.request)
            .bind(&e.derived)
            .bind(&e.stability)
            .bind(e.ticks as i64)
            .bind(env!("CARGO_PKG_VERSION"))
            .bind(&now)
            .fetch_one(&mut *conn)
            .await?;
            history(conn, id, Status::Queued, None).await?;
            Ok(Some(id))
        }
        WriteOp::Running(id) => {
            sqlx::query("UPDATE experiments SET status = 'running', started_at = ? WHERE id = ? AND status = 'queued'")
                .bind(now_rfc3339())
                .bind(id)
                .execute(&mut *conn)
                .await?;
            history(conn, *id, Status::Running, None).await?;
            Ok(None)
        }
        WriteOp::Samples(id, s) => {
            insert_samples(conn, *id, s).await?;
            Ok(None)
        }
        WriteOp::Finish(id, f, _) => {
            sqlx::query(
                "UPDATE experiments SET status = ?, metrics = ?, timing = ?, error = ?, finished_at = ?, \
                 started_at = COALESCE(started_at, ?) WHERE id = ?",
            )
            .bind(f.status.as_str())
            .bind(&f.metrics)
            .bind(&f.timing)
            .bind(&f.error)
            .bind(now_rfc3339())
            .bind(now_rfc3339())
            .bind(id)
            .execute(&mut *conn)
            .await?;
            history(conn, *id, f.status, f.detail.as_deref()).await?;
            Ok(None)
        }
        WriteOp::Barrier(_) => Ok(None),
    }
}

fn ack(op: WriteOp, r: Result<Option<i64>, String>) {
    match op {
        WriteOp::Insert(_, a) => {
            let _ = a.send(r.and_then(|id| id.ok_or_else(|| "no id".to_string())));
        }
        WriteOp::Finish(_, _, a) | WriteOp::Barrier(a) => {
            let _ = a.send(r.map(|_| ()));
        }
        WriteOp::Running(_) | WriteOp::Samples(..) => {
            if let Err(e) = r {
                tracing::error!(error = %e, "a background write failed");
            }
        }
    }
}

async fn writer(mut conn: SqliteConnection, mut rx: mpsc::Receiver<WriteOp>, stats: Arc<WriteStats>) {
    let mut ops = Vec::with_capacity(GROUP);
    while let Some(first) = rx.recv().await {
        ops.push(first);
        while ops.len() < GROUP {
            match rx.try_recv() {
                Ok(op) => ops.push(op),
                Err(_) => break,
            }
        }
        let t0 = Instant::now();
        let group: Result<Vec<Option<i64>>, sqlx::Error> = async {
            let mut tx = conn.begin().await?;
            let mut out = Vec::with_capacity(ops.len());
            for op in &ops {
                out.push(apply(&mut tx, op).await?);
            }
            tx.commit().await?;
            Ok(out)
        }
        .await;
        let ns = t0.elapsed().as_nanos() as u64;
        stats.sum_ns.fetch_add(ns, Ordering::Relaxed);
        stats.count.fetch_add(1, Ordering::Relaxed);
        stats.max_ns.fetch_max(ns, Ordering::Relaxed);
        match group {
            Ok(results) => {
                for (op, r) in ops.drain(..).zip(results) {
                    ack(op, Ok(r));
                }
            }
            Err(e) => {
                // One bad op must not sink the others: redo them one transaction each.
                tracing::warn!(error = %e, "group commit failed; retrying one by one");
                for op in ops.drain(..) {
                    let r = async {
                        let mut tx = conn.begin().await?;
                        let r = apply(&mut tx, &op).await?;
                        tx.commit().await?;
                        Ok::<_, sqlx::Error>(r)
                    }
                    .await;
                    ack(op, r.map_err(|e| e.to_string()));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_round_trip_bit_for_bit() {
        let s: Vec<Sample> = (0..7)
            .map(|k| Sample {
                t: k as f64 * 0.002,
                seq: k,
                theta_t_ref: -0.0,
                theta_m_ref: f64::NAN,
                theta_m: 1.0 / 3.0,
                theta_t: -1e-300,
                theta_t_est: f64::INFINITY,
                gamma_c: 2.5,
                voltage: -10.0,
                flags: 0xdead_beef,
            })
            .collect();
        let b = encode(&s);
        assert_eq!(b.len(), 7 * RECORD);
        let mut out = Vec::new();
        decode(&b, &mut out);
        let bits = |x: &Sample| {
            [x.t, x.theta_t_ref, x.theta_m_ref, x.theta_m, x.theta_t, x.theta_t_est, x.gamma_c, x.voltage]
                .map(f64::to_bits)
        };
        for (a, b) in s.iter().zip(&out) {
            assert_eq!(bits(a), bits(b));
            assert_eq!((a.seq, a.flags), (b.seq, b.flags));
        }
    }
}
