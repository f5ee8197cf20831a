//! The one writer: a task that owns the only write connection and commits whatever is
//! waiting in one transaction (group commit), so many concurrent jobs' sample batches cost
//! one fsync. Writes are applied in order, so an experiment's final status is committed only
//! after all its samples are. A group that fails is redone one operation per transaction, so
//! one bad write cannot sink the others.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use rt_core::rt::timing::Histogram;
use rt_core::sample::Sample;
use sqlx::{Connection, SqliteConnection};
use tokio::sync::{mpsc, oneshot};

use super::blocks::{encode, BLOCK, LAYOUT};
use super::rows::{Finish, NewExperiment};
use crate::dto::Status;
use crate::time::now_rfc3339;

/// Writes the writer commits together at most.
const GROUP: usize = 256;

pub(crate) type Ack<T> = oneshot::Sender<Result<T, String>>;

/// One write, with where to acknowledge it.
pub(crate) enum WriteOp {
    Insert(NewExperiment, Ack<i64>),
    Running(i64),
    Samples(i64, Vec<Sample>),
    Finish(i64, Finish, Ack<()>),
    /// Removes a finished experiment, its history and its samples; acks whether it existed.
    Delete(i64, Ack<i64>),
    /// Rewrites the health probe row (proves the database takes writes).
    Probe(Ack<()>),
    Barrier(Ack<()>),
}

impl std::fmt::Debug for WriteOp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("WriteOp")
    }
}

/// Durations of the group commits, ns (the loop's log-linear histogram), for /metrics.
pub(crate) type CommitTimes = Arc<Mutex<Histogram>>;

async fn insert_samples(conn: &mut SqliteConnection, id: i64, samples: &[Sample]) -> Result<(), sqlx::Error> {
    for block in samples.chunks(BLOCK) {
        sqlx::query("INSERT INTO sample_blocks (experiment_id, first_seq, count, data, layout) VALUES (?, ?, ?, ?, ?)")
            .bind(id)
            .bind(block[0].seq as i64)
            .bind(block.len() as i64)
            .bind(encode(block))
            .bind(LAYOUT)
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
        WriteOp::Delete(id, _) => {
            let finished: Option<i64> =
                sqlx::query_scalar("SELECT id FROM experiments WHERE id = ? AND status NOT IN ('queued', 'running')")
                    .bind(id)
                    .fetch_optional(&mut *conn)
                    .await?;
            if finished.is_none() {
                return Ok(Some(0));
            }
            sqlx::query("DELETE FROM status_history WHERE experiment_id = ?").bind(id).execute(&mut *conn).await?;
            sqlx::query("DELETE FROM sample_blocks WHERE experiment_id = ?").bind(id).execute(&mut *conn).await?;
            sqlx::query("DELETE FROM experiments WHERE id = ?").bind(id).execute(&mut *conn).await?;
            Ok(Some(1))
        }
        WriteOp::Probe(_) => {
            sqlx::query(
                "INSERT INTO health_probe (id, at) VALUES (1, ?) ON CONFLICT (id) DO UPDATE SET at = excluded.at",
            )
            .bind(now_rfc3339())
            .execute(&mut *conn)
            .await?;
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
        WriteOp::Delete(_, a) => {
            let _ = a.send(r.map(|n| n.unwrap_or(0)));
        }
        WriteOp::Finish(_, _, a) | WriteOp::Barrier(a) | WriteOp::Probe(a) => {
            let _ = a.send(r.map(|_| ()));
        }
        WriteOp::Running(_) | WriteOp::Samples(..) => {
            if let Err(e) = r {
                tracing::error!(error = %e, "a background write failed");
            }
        }
    }
}

pub(crate) async fn writer(mut conn: SqliteConnection, mut rx: mpsc::Receiver<WriteOp>, times: CommitTimes) {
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
        if let Ok(mut h) = times.lock() {
            h.record(ns);
        }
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
