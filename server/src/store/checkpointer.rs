//! The checkpointer: copies the write-ahead log's committed pages into the database file on
//! a connection of its own, beside the writer, so that the writer's commits do not wait for
//! that copy and its two fsyncs (issue 30: with 32 batch jobs in flight the writer was busy
//! 99 % of the time, much of it in the checkpoints SQLite ran inside its commits).
//!
//! It only ever runs `PRAGMA wal_checkpoint(PASSIVE)`, which writes no row: it takes no
//! write lock, never waits for the writer or a reader, and copies only frames no reader
//! still needs. The invariant `only_the_writer_opens_a_write_connection` checks that this
//! file runs nothing else.
//!
//! It is woken by the writer's commits, and runs at most once per [`PACE`]; an idle store
//! wakes it never. The writer keeps SQLite's own automatic checkpoint at the WAL limit as
//! the backstop: while the writer commits without pause a passive checkpoint can never
//! catch up with the end of the log, so the log is rewound (and cut back to the limit) by
//! the writer's checkpoint, which finds only the last [`PACE`]'s frames left to copy.
//!
//! A checkpoint that fails (a full disk, an injected fault) loses nothing: the frames stay
//! in the log, which readers and the next checkpoint use. While the store has a fault it
//! copies nothing.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rt_core::rt::timing::Histogram;
use sqlx::sqlite::SqliteConnectOptions;
use sqlx::{Connection, Row, SqliteConnection};
use tokio::sync::watch;

/// The checkpointer runs at most this often while the writer commits.
pub(crate) const PACE: Duration = Duration::from_millis(50);

/// Durations of the checkpoints, ns, for /metrics.
pub(crate) type CheckpointTimes = Arc<Mutex<Histogram>>;

/// What the checkpointer needs.
#[derive(Debug)]
pub(crate) struct CheckpointerDeps {
    pub opts: SqliteConnectOptions,
    /// Commits so far, from the writer; closed when the writer stops.
    pub commits: watch::Receiver<u64>,
    /// The writer's fault-injection file: while it names a fault, nothing is copied.
    pub inject: Option<PathBuf>,
    /// The store's health: while a fault is set (a full disk), nothing is copied, so that
    /// what room is left goes to the records' ends.
    pub health: Arc<super::fault::Health>,
    pub times: CheckpointTimes,
}

/// One passive checkpoint: (frames in the log, frames copied so far), or the error.
async fn passive(conn: &mut SqliteConnection) -> Result<(i64, i64), sqlx::Error> {
    let row = sqlx::query("PRAGMA wal_checkpoint(PASSIVE)").fetch_one(&mut *conn).await?;
    Ok((row.try_get(1)?, row.try_get(2)?))
}

/// Runs until the writer stops.
pub(crate) async fn checkpointer(mut deps: CheckpointerDeps) {
    let mut conn: Option<SqliteConnection> = None;
    while deps.commits.changed().await.is_ok() {
        if super::fault::injected(deps.inject.as_deref()).is_some() || deps.health.current().is_some() {
            tokio::time::sleep(PACE).await;
            continue;
        }
        if conn.is_none() {
            match SqliteConnection::connect_with(&deps.opts).await {
                Ok(c) => conn = Some(c),
                Err(e) => {
                    tracing::debug!(error = %e, "the checkpointer cannot open its connection; the writer's checkpoint stands in");
                    tokio::time::sleep(PACE).await;
                    continue;
                }
            }
        }
        let t0 = Instant::now();
        let r = passive(conn.as_mut().expect("connection")).await;
        let ns = t0.elapsed().as_nanos() as u64;
        match r {
            Ok((log, copied)) => {
                tracing::trace!(log, copied, "checkpoint");
                if let Ok(mut h) = deps.times.lock() {
                    h.record(ns);
                }
            }
            Err(e) => {
                tracing::debug!(error = %e, "a passive checkpoint failed; the frames stay in the log");
                if let Some(c) = conn.take() {
                    let _ = c.close().await;
                }
            }
        }
        tokio::time::sleep(PACE.saturating_sub(t0.elapsed())).await;
    }
    if let Some(c) = conn {
        let _ = c.close().await;
    }
}
