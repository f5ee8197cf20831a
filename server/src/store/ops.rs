//! The writes the one writer applies: what each op is, and the SQL it runs inside the
//! writer's transaction (the records' own ops, and `Exec`, a savepoint for the other
//! tables). The writer ([`super::writer`]) decides when they run and what a failure becomes.

use std::any::Any;
use std::collections::HashMap;

use futures::future::BoxFuture;
use rt_core::sample::Sample;
use sqlx::{Connection, SqliteConnection};
use tokio::sync::oneshot;

use super::audit;
use super::blocks::{decode, Batch, Block, Digest, BLOCK};
use super::error::StoreError;
use super::rows::{Finish, NewExperiment};
use crate::domain::ExperimentId;
use crate::time::now_rfc3339;

/// Experiments pruned per transaction.
pub(crate) const PRUNE_BATCH: i64 = 20;

pub(crate) type Ack<T> = oneshot::Sender<Result<T, StoreError>>;

/// What a [`WriteOp::Exec`] yields: `Ok` is committed with the group, `Err` is a refusal
/// whose savepoint is rolled back. Typed again by `Store::write`, which made it.
pub(crate) type Outcome = Result<Box<dyn Any + Send>, Box<dyn Any + Send>>;

/// A write of the other tables: run inside the writer's transaction, in a savepoint. It may
/// run more than once (a failed group is redone one write at a time), so it reads what it
/// needs inside and keeps no state between runs.
pub(crate) type ExecFn =
    Box<dyn for<'c> Fn(&'c mut SqliteConnection) -> BoxFuture<'c, Result<Outcome, sqlx::Error>> + Send + Sync>;

/// One write, with where to acknowledge it.
pub(crate) enum WriteOp {
    Insert(NewExperiment, Ack<ExperimentId>),
    /// An identified model: (experiment, owner, model JSON); acks its id.
    Model(ExperimentId, String, String, Ack<i64>),
    Running(ExperimentId),
    Samples(ExperimentId, Batch),
    Finish(ExperimentId, Finish, Ack<()>),
    /// Removes a finished experiment, its history and its samples; acks whether it existed.
    Delete(ExperimentId, Ack<i64>),
    /// Removes the samples of up to [`PRUNE_BATCH`] experiments finished before the cutoff
    /// (stored form), marking them pruned; acks how many.
    Prune(String, Ack<i64>),
    /// Rewrites the health probe row (proves the database takes writes); the writer sends
    /// its own, without an ack, while a fault is set.
    Probe(Option<Ack<()>>),
    Barrier(Ack<()>),
    /// Copies the WAL into the database and empties it (a clean stop leaves one file).
    Checkpoint(Ack<()>),
    /// Any other write (accounts, sessions, bookings, the audit log), see [`ExecFn`].
    Exec(ExecFn, Ack<Outcome>),
}

/// What an applied op acknowledges with.
pub(super) enum Done {
    /// An id or a count (records), or nothing.
    Value(Option<i64>),
    /// What an [`WriteOp::Exec`] returned.
    Exec(Outcome),
}

impl Done {
    pub(super) fn value(self) -> Option<i64> {
        match self {
            Done::Value(v) => v,
            Done::Exec(_) => None,
        }
    }
}

impl std::fmt::Debug for WriteOp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("WriteOp")
    }
}

/// A new record and its first status; binds rig, owner, pacing, request, derived, stability,
/// ticks, version, created_at, model_version, then the status's at and detail.
const INSERT_EXPERIMENT: &str =
    "INSERT INTO experiments (rig, owner, pacing, status, request, derived, stability, ticks, version, created_at, \
     model_version) VALUES (?, ?, ?, 'queued', ?, ?, ?, ?, ?, ?, ?) RETURNING id; \
     INSERT INTO status_history (experiment_id, at, status, detail) VALUES (last_insert_rowid(), ?, 'queued', ?)";

const INSERT_SAMPLES: &str =
    "INSERT INTO sample_blocks (experiment_id, first_seq, count, data, layout) VALUES (?, ?, ?, ?, ?)";
const INSERT_TWIN: &str =
    "INSERT INTO twin_blocks (experiment_id, first_seq, count, data, layout) VALUES (?, ?, ?, ?, ?)";

/// Inserts `samples` as blocks with `sql` ([`INSERT_SAMPLES`] or [`INSERT_TWIN`]).
async fn insert_blocks(
    conn: &mut SqliteConnection,
    sql: &'static str,
    id: ExperimentId,
    samples: &[Sample],
) -> Result<(), sqlx::Error> {
    for block in samples.chunks(BLOCK).map(Block::of) {
        sqlx::query(sql)
            .bind(id)
            .bind(block.first as i64)
            .bind(block.count as i64)
            .bind(block.data)
            .bind(block.layout)
            .execute(&mut *conn)
            .await?;
    }
    Ok(())
}

/// A batch's blocks and its count in one round trip to the connection's thread (issue 30:
/// each statement is two thread hand-offs, and the one writer waited on them).
async fn insert_samples(conn: &mut SqliteConnection, id: ExperimentId, b: &Batch) -> Result<(), sqlx::Error> {
    let mut sql = String::new();
    for _ in &b.blocks {
        sql.push_str(INSERT_SAMPLES);
        sql.push_str("; ");
    }
    sql.push_str("UPDATE experiments SET sample_count = sample_count + ? WHERE id = ?");
    let mut query = sqlx::query(&sql);
    for k in &b.blocks {
        query = query.bind(id).bind(k.first as i64).bind(k.count as i64).bind(k.data.as_slice()).bind(k.layout);
    }
    query.bind(b.count() as i64).bind(id).execute(&mut *conn).await?;
    Ok(())
}

/// A record's digest as its samples are applied, so that closing it need not read every
/// block back (issue 30: that read was the larger part of a batch job's end). It is used
/// only if it saw every stored sample, in order; otherwise the record is read back.
#[derive(Debug, Clone, Default)]
pub(super) struct Running {
    digest: Digest,
    count: u64,
    next_seq: Option<u64>,
    /// Batches applied.
    batches: u64,
    /// A batch arrived out of order: read back at the end.
    broken: bool,
}

impl Running {
    fn update(&mut self, b: &Batch) {
        if b.count() == 0 {
            return;
        }
        if self.next_seq.is_some_and(|n| n != b.first_seq()) {
            self.broken = true;
        }
        // Its producer's digest covers every sample it sent from the record's first: it is
        // the record's if the writer stored all of them, in order, which the count and the
        // sequence check at the end confirm (else the record is read back).
        if b.digest.is_some() && b.index != self.batches {
            self.broken = true;
        }
        self.batches += 1;
        self.next_seq = Some(b.next_seq);
        self.count += b.count() as u64;
        match &b.digest {
            Some(d) => self.digest = d.clone(),
            None => self.digest.update(&b.samples),
        }
    }
}

/// The running digests of the records being written: those of committed writes (kept by
/// the writer), and the changes of the transaction being applied, which join them only if
/// it commits (`None`: the record was closed or removed).
#[derive(Debug)]
pub(super) struct Digests<'a> {
    pub committed: &'a HashMap<ExperimentId, Running>,
    pub pending: HashMap<ExperimentId, Option<Running>>,
}

impl Digests<'_> {
    fn update(&mut self, id: ExperimentId, b: &Batch) {
        let committed = self.committed;
        let r = self.pending.entry(id).or_insert_with(|| Some(committed.get(&id).cloned().unwrap_or_default()));
        r.get_or_insert_with(Running::default).update(b);
    }

    fn take(&mut self, id: ExperimentId) -> Option<Running> {
        match self.pending.insert(id, None) {
            Some(r) => r,
            None => self.committed.get(&id).cloned(),
        }
    }
}

/// The digest of what is stored of experiment `id` (see [`Digest`]), read back inside the
/// transaction that closes the record; none if a block does not decode (the file edited by
/// hand): the record then closes without a digest rather than with one of other samples, and
/// every read of its samples names the bad block.
async fn digest_of(conn: &mut SqliteConnection, id: ExperimentId) -> Result<Option<String>, sqlx::Error> {
    use sqlx::Row as _;
    let rows = sqlx::query(
        "SELECT first_seq, count, layout, data FROM sample_blocks WHERE experiment_id = ? ORDER BY first_seq",
    )
    .bind(id)
    .fetch_all(&mut *conn)
    .await?;
    let mut d = Digest::default();
    let mut page = Vec::with_capacity(BLOCK);
    for r in rows {
        page.clear();
        if let Err(e) = decode(r.get(0), r.get(1), r.get(2), r.get::<&[u8], _>(3), &mut page) {
            tracing::error!(id = id.0, error = %e, "a stored sample block does not decode; the record closes without a digest");
            return Ok(None);
        }
        d.update(&page);
    }
    Ok(Some(d.finish()))
}

/// Applies one op inside the current transaction; returns what to acknowledge with.
pub(super) async fn apply(conn: &mut SqliteConnection, op: &WriteOp, d: &mut Digests<'_>) -> Result<Done, sqlx::Error> {
    if let WriteOp::Exec(f, _) = op {
        // A savepoint (sqlx nests `begin` inside the open transaction): a refusal undoes
        // this op's writes only.
        let mut sp = conn.begin().await?;
        let out = f(&mut sp).await?;
        if out.is_ok() {
            sp.commit().await?;
        } else {
            sp.rollback().await?;
        }
        return Ok(Done::Exec(out));
    }
    apply_record(conn, op, d).await.map(Done::Value)
}

/// Applies one op of the experiment records.
async fn apply_record(
    conn: &mut SqliteConnection,
    op: &WriteOp,
    d: &mut Digests<'_>,
) -> Result<Option<i64>, sqlx::Error> {
    match op {
        WriteOp::Insert(e, _) => {
            let now = now_rfc3339();
            // The record, its first status and its submission's audit entry: one round trip.
            let mut sql = String::from(INSERT_EXPERIMENT);
            // (A DELETE leaves last_insert_rowid() alone: the entry still finds the record.)
            if let Some(a) = &e.audit {
                if a.prune.is_some() {
                    sql.push_str("; ");
                    sql.push_str(audit::PRUNE);
                }
                sql.push_str("; ");
                sql.push_str(audit::INSERT_FOR_NEW);
            }
            let mut q = sqlx::query_scalar::<_, i64>(&sql)
                .bind(&e.rig)
                .bind(&e.owner)
                .bind(&e.pacing)
                .bind(&e.request)
                .bind(&e.derived)
                .bind(&e.stability)
                .bind(e.ticks as i64)
                .bind(env!("CARGO_PKG_VERSION"))
                .bind(&now)
                .bind(rt_core::MODEL_VERSION)
                .bind(&now)
                .bind(e.note.as_deref());
            if let Some(a) = &e.audit {
                if let Some((oldest, keep)) = &a.prune {
                    q = q.bind(oldest).bind(*keep);
                }
                q = q.bind(now.clone()).bind(&a.actor).bind(&a.action).bind(&a.target).bind(&a.origin).bind(&a.detail);
            }
            // Every statement runs (fetch_all: a fetch_one would stop after the first row).
            let id = q.fetch_all(&mut *conn).await?.first().copied().ok_or(sqlx::Error::RowNotFound)?;
            Ok(Some(id))
        }
        WriteOp::Model(experiment, owner, model, _) => {
            let id: i64 = sqlx::query_scalar(
                "INSERT INTO models (experiment_id, owner, created_at, model) VALUES (?, ?, ?, ?) RETURNING id",
            )
            .bind(experiment)
            .bind(owner)
            .bind(now_rfc3339())
            .bind(model)
            .fetch_one(&mut *conn)
            .await?;
            Ok(Some(id))
        }
        WriteOp::Running(id) => {
            let now = now_rfc3339();
            sqlx::query(
                "UPDATE experiments SET status = 'running', started_at = ? WHERE id = ? AND status = 'queued'; \
                 INSERT INTO status_history (experiment_id, at, status, detail) VALUES (?, ?, 'running', NULL)",
            )
            .bind(&now)
            .bind(id)
            .bind(id)
            .bind(&now)
            .execute(&mut *conn)
            .await?;
            Ok(None)
        }
        WriteOp::Samples(id, s) => {
            insert_samples(conn, *id, s).await?;
            d.update(*id, s);
            Ok(None)
        }
        WriteOp::Finish(id, f, _) => {
            let stored: i64 = sqlx::query_scalar(
                "UPDATE experiments SET status = ?, metrics = ?, timing = ?, error = ?, finished_at = ?, \
                 started_at = COALESCE(started_at, ?) WHERE id = ? RETURNING sample_count",
            )
            .bind(f.status.as_str())
            .bind(&f.metrics)
            .bind(&f.timing)
            .bind(&f.error)
            .bind(now_rfc3339())
            .bind(now_rfc3339())
            .bind(id)
            .fetch_optional(&mut *conn)
            .await?
            .unwrap_or(-1);
            let digest = match d.take(*id) {
                Some(r) if !r.broken && r.count as i64 == stored => Some(r.digest.finish()),
                _ => digest_of(conn, *id).await?,
            };
            if let Some(t) = &f.twin {
                // A retried end must not insert the prediction twice.
                sqlx::query("DELETE FROM twin_blocks WHERE experiment_id = ?").bind(id).execute(&mut *conn).await?;
                insert_blocks(conn, INSERT_TWIN, *id, &t.samples).await?;
                sqlx::query("UPDATE experiments SET twin = ?, twin_count = ? WHERE id = ?")
                    .bind(&t.summary)
                    .bind(t.samples.len() as i64)
                    .bind(id)
                    .execute(&mut *conn)
                    .await?;
            }
            // The digest and the history's last row in one round trip.
            sqlx::query(
                "UPDATE experiments SET digest = ? WHERE id = ?; \
                 INSERT INTO status_history (experiment_id, at, status, detail) VALUES (?, ?, ?, ?)",
            )
            .bind(digest)
            .bind(id)
            .bind(id)
            .bind(now_rfc3339())
            .bind(f.status.as_str())
            .bind(f.detail.as_deref())
            .execute(&mut *conn)
            .await?;
            Ok(None)
        }
        WriteOp::Delete(id, _) => {
            d.take(*id);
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
            sqlx::query("DELETE FROM twin_blocks WHERE experiment_id = ?").bind(id).execute(&mut *conn).await?;
            sqlx::query("DELETE FROM camera_frames WHERE experiment_id = ?").bind(id).execute(&mut *conn).await?;
            sqlx::query("DELETE FROM experiments WHERE id = ?").bind(id).execute(&mut *conn).await?;
            Ok(Some(1))
        }
        WriteOp::Prune(cutoff, _) => {
            let ids: Vec<i64> = sqlx::query_scalar(
                "UPDATE experiments SET samples_pruned_at = ? WHERE id IN (SELECT id FROM experiments \
                 WHERE status NOT IN ('queued', 'running') AND finished_at < ? AND samples_pruned_at IS NULL \
                 AND EXISTS (SELECT 1 FROM sample_blocks WHERE experiment_id = experiments.id) LIMIT ?) RETURNING id",
            )
            .bind(now_rfc3339())
            .bind(cutoff)
            .bind(PRUNE_BATCH)
            .fetch_all(&mut *conn)
            .await?;
            for id in &ids {
                sqlx::query("DELETE FROM sample_blocks WHERE experiment_id = ?").bind(id).execute(&mut *conn).await?;
                sqlx::query("DELETE FROM twin_blocks WHERE experiment_id = ?").bind(id).execute(&mut *conn).await?;
                sqlx::query("DELETE FROM camera_frames WHERE experiment_id = ?").bind(id).execute(&mut *conn).await?;
            }
            Ok(Some(ids.len() as i64))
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
        WriteOp::Barrier(_) | WriteOp::Checkpoint(_) | WriteOp::Exec(..) => Ok(None),
    }
}
