//! The writer's other tables (`Store::write`) against a real SQLite file: a refusal undoes
//! only its own writes and sets no fault; a storage fault reaches an account's or a
//! booking's caller as the store's error, and the next commit heals it.

use super::{Fault, Store, StoreError, StoreOptions};
use crate::auth::{Accounts, AuthError, Role};
use crate::booking::policy::Request;
use crate::booking::{BookingError, Bookings, Kind, Policy};
use crate::testing::TempDir;

async fn actions(store: &Store) -> Vec<String> {
    sqlx::query_scalar("SELECT action FROM audit_log ORDER BY id").fetch_all(store.reader()).await.expect("read")
}

#[tokio::test(flavor = "multi_thread")]
async fn a_refused_write_rolls_back_only_itself_and_sets_no_fault() {
    let dir = TempDir::new("store-refusal");
    let store = Store::open(&dir.0).await.expect("store");
    let refused = store.write(|c| {
        Box::pin(async move {
            sqlx::query("INSERT INTO audit_log (at, actor, action) VALUES ('t', 'a', 'refused')")
                .execute(&mut *c)
                .await?;
            Ok(Err::<(), _>("refused"))
        })
    });
    let kept = store.write(|c| {
        Box::pin(async move {
            sqlx::query("INSERT INTO audit_log (at, actor, action) VALUES ('t', 'b', 'kept')").execute(&mut *c).await?;
            Ok(Ok::<_, &'static str>(7_u32))
        })
    });
    // Sent together, so the writer may commit both in one group.
    let (refused, kept) = tokio::join!(refused, kept);
    assert_eq!(refused.expect("no fault"), Err("refused"));
    assert_eq!(kept.expect("no fault"), Ok(7));
    assert_eq!(actions(&store).await, ["kept"], "the refusal's insert was rolled back, the other one kept");
    assert!(store.fault().is_none(), "a refusal is not a storage fault");
}

#[tokio::test(flavor = "multi_thread")]
async fn a_storage_fault_reaches_accounts_and_bookings_and_the_next_commit_heals_it() {
    let dir = TempDir::new("store-fault");
    let inject = dir.0.join("inject-fault");
    let opts = StoreOptions { fault_injection_file: Some(inject.clone()), ..StoreOptions::default() };
    let store = Store::open_with(&dir.0, &opts).await.expect("store");
    let accounts = Accounts::new(store.clone());
    let bookings = Bookings::new(store.clone());
    accounts.add_user("ada", Role::Student, "a long password").await.expect("add ada");

    std::fs::write(&inject, "io").expect("inject");
    let e = accounts.add_user("bob", Role::Student, "a long password").await.expect_err("the write fails");
    assert!(matches!(e, AuthError::Store(StoreError::Fault { fault: Fault::Io, .. })), "{e:?}");
    assert_eq!(store.fault().map(|f| f.0), Some(Fault::Io), "the fault is the store's health");
    let now = crate::time::now_ms();
    let req = Request {
        rig: "sim".into(),
        holder: "ada".into(),
        kind: Kind::Slot,
        start_ms: now + 3_600_000,
        end_ms: now + 5_400_000,
        note: None,
        created_by: "ada".into(),
        course: None,
        by_staff: false,
    };
    let e = bookings.create(&req, &Policy::default(), now).await.expect_err("the booking fails");
    assert!(matches!(e, BookingError::Store(StoreError::Fault { fault: Fault::Io, .. })), "{e:?}");
    assert!(accounts.user_role("bob").await.expect("read").is_none(), "nothing half-written");

    std::fs::remove_file(&inject).expect("heal");
    accounts.add_user("bob", Role::Student, "a long password").await.expect("writes again");
    assert!(store.fault().is_none(), "the first commit clears the fault");
    let b = bookings.create(&req, &Policy::default(), now).await.expect("booked");
    // A clash and a taken name are refusals, not faults.
    let clash = bookings.create(&req, &Policy::default(), now).await.expect_err("overlaps");
    assert!(matches!(&clash, BookingError::Overlap(d) if d.contains(&format!("booking {}", b.id))), "{clash:?}");
    let taken = accounts.add_user("ada", Role::Student, "a long password").await.expect_err("taken");
    assert!(matches!(taken, AuthError::Exists(_)), "{taken:?}");
    assert!(store.fault().is_none());
}

/// The embedded list is the `migrations/` folder exactly as sqlx's own resolver reads it:
/// every file, in order, with the same version, description and checksum (so a database
/// migrated by an earlier build, which used `sqlx::migrate!`, opens without a checksum error).
#[tokio::test]
async fn schema_matches_the_migration_files() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../migrations");
    let from_files = sqlx::migrate::Migrator::new(dir).await.expect("resolve migrations/");
    let embedded = super::schema::migrator();
    let key = |m: &sqlx::migrate::Migration| {
        (m.version, m.description.to_string(), m.checksum.to_vec(), m.no_tx, m.migration_type)
    };
    let a: Vec<_> = from_files.iter().map(key).collect();
    let b: Vec<_> = embedded.iter().map(key).collect();
    assert!(!a.is_empty(), "no migration files found");
    assert_eq!(b, a, "store/schema.rs must list every file of migrations/ in order");
}

/// `n` samples from `seq`, one with the overrun flag (which the digest leaves out).
fn samples(seq: u64, n: u64) -> Vec<rt_core::sample::Sample> {
    (seq..seq + n)
        .map(|k| rt_core::sample::Sample {
            t: k as f64 * 0.002,
            seq: k,
            theta_m: (k as f64).sin(),
            flags: if k == 5 { rt_core::sample::flags::OVERRUN } else { 0 },
            ..Default::default()
        })
        .collect()
}

/// The digest of `id`'s stored samples, read back and hashed here.
async fn read_back(store: &Store, id: crate::domain::ExperimentId) -> String {
    use futures::StreamExt;
    let mut d = super::blocks::Digest::default();
    let mut s = std::pin::pin!(store.samples(id));
    while let Some(b) = s.next().await {
        d.update(&b.expect("read"));
    }
    d.finish()
}

async fn record_in(store: &Store, batches: &[(u64, u64)]) -> String {
    let id = new_record(store).await;
    for &(seq, n) in batches {
        store.sink().send(id, samples(seq, n)).await.expect("queued");
    }
    let stored = close(store, id).await;
    assert_eq!(stored, read_back(store, id).await, "batches {batches:?}");
    stored
}

/// The digest kept as samples are written (issue 30) is the digest of what is stored: in
/// order, out of order (read back then), and the same samples give the same digest however
/// they were batched.
#[tokio::test(flavor = "multi_thread")]
async fn the_running_digest_is_the_digest_of_what_is_stored() {
    let dir = TempDir::new("store-digest");
    let store = Store::open(&dir.0).await.expect("store");
    let one = record_in(&store, &[(0, 2500)]).await;
    let three = record_in(&store, &[(0, 1000), (1000, 1000), (2000, 500)]).await;
    let shuffled = record_in(&store, &[(1000, 1000), (0, 1000), (2000, 500)]).await;
    assert_eq!(one, three);
    assert_eq!(one, shuffled);
    // And a record with other samples has another digest.
    assert_ne!(one, record_in(&store, &[(0, 2499)]).await);
}

/// The checkpointer (issue 30) copies the log into the database file beside the writer,
/// long before the writer's own checkpoint at the WAL limit would; an explicit checkpoint
/// (a clean stop) still empties the log while it runs; and every record reads back whole.
#[tokio::test(flavor = "multi_thread")]
async fn the_checkpointer_copies_the_log_beside_the_writer_and_a_stop_still_empties_it() {
    let dir = TempDir::new("store-checkpointer");
    let store = Store::open(&dir.0).await.expect("store");
    let (db0, _) = store.file_sizes();
    let mut digests = Vec::new();
    // About 6 MB of samples: far below the WAL limit (40 MB), where the writer's own
    // checkpoint would start.
    for _ in 0..30 {
        digests.push(record_in(&store, &[(0, 1000), (1000, 1000), (2000, 500)]).await);
    }
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    loop {
        let (db, _) = store.file_sizes();
        if store.checkpoint_times().count > 0 && db > db0 + 4_000_000 {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "the log never reached the database file: {db} bytes");
        // More commits wake the checkpointer again.
        digests.push(record_in(&store, &[(0, 500)]).await);
    }
    assert!(store.fault().is_none());
    store.checkpoint().await.expect("the stop's checkpoint waits for the checkpointer");
    assert_eq!(store.file_sizes().1, 0, "a clean stop leaves an empty log");
    let ids: Vec<i64> =
        sqlx::query_scalar("SELECT id FROM experiments ORDER BY id").fetch_all(store.reader()).await.expect("ids");
    assert_eq!(ids.len(), digests.len());
    for (id, d) in ids.into_iter().zip(&digests) {
        assert_eq!(&read_back(&store, crate::domain::ExperimentId(id)).await, d);
    }
}

async fn new_record(store: &Store) -> crate::domain::ExperimentId {
    record_with(store, None).await.expect("insert")
}

/// A batch record of 3 000 ticks, with `audit` as its submission's entry.
async fn record_with(
    store: &Store,
    audit: Option<super::AuditEntry>,
) -> Result<crate::domain::ExperimentId, StoreError> {
    store
        .insert(super::NewExperiment {
            rig: "sim".into(),
            owner: "ada".into(),
            pacing: "batch".into(),
            request: "{}".into(),
            derived: "{}".into(),
            stability: "{}".into(),
            ticks: 3000,
            note: None,
            audit,
        })
        .await
}

/// A succeeded end with nothing else.
fn succeeded() -> super::Finish {
    super::Finish {
        status: crate::domain::Status::Succeeded,
        detail: None,
        metrics: None,
        timing: None,
        error: None,
        twin: None,
    }
}

async fn close(store: &Store, id: crate::domain::ExperimentId) -> String {
    store.finish(id, succeeded()).await.expect("finish");
    store.get(id).await.expect("get").expect("row").digest.expect("a digest")
}

/// A producer encodes and hashes its batches itself (issue 30: off the one writer). The
/// digest it hands over is the record's when the writer stored every batch it sent, and is
/// not trusted when one is missing: that record is read back.
#[tokio::test(flavor = "multi_thread")]
async fn a_producers_own_digest_is_used_only_when_every_batch_it_sent_is_stored() {
    use super::blocks::{Batch, Digest};
    let dir = TempDir::new("store-producer-digest");
    let store = Store::open(&dir.0).await.expect("store");
    let writer_hashed = record_in(&store, &[(0, 1000), (1000, 1000), (2000, 500)]).await;

    // Through a Recorder, as the batch workers and the drains send: the same digest.
    let id = new_record(&store).await;
    let sink = store.sink();
    tokio::task::spawn_blocking(move || {
        let mut rec = super::Recorder::new(id, sink, 0.5, 1000);
        for s in samples(0, 2500) {
            rec.push(&s).expect("queued");
        }
        assert!(rec.finish().error.is_none());
    })
    .await
    .expect("recorder");
    let recorded = close(&store, id).await;
    assert_eq!(recorded, writer_hashed);
    assert_eq!(recorded, read_back(&store, id).await);

    // A producer whose first or middle batch never reached the store: its digest (which
    // hashed that batch) must not become the record's.
    for lost in [0, 1] {
        let id = new_record(&store).await;
        let mut running = Digest::default();
        let sink = store.sink();
        for (i, (seq, n)) in [(0, 1000), (1000, 1000), (2000, 500)].into_iter().enumerate() {
            let b = Batch::hashed(&samples(seq, n), &mut running, i as u64);
            if i != lost {
                sink.send_batch(id, b).await.expect("queued");
            }
        }
        let gap = close(&store, id).await;
        assert_eq!(gap, read_back(&store, id).await, "batch {lost} lost: the record is read back, not taken on trust");
        assert_ne!(gap, writer_hashed);
    }
}

/// A recorder hands the writer exactly the batches that hashing and encoding each batch's
/// samples whole (`Batch::hashed`, what it did before encoding block by block) gives: the same
/// blocks, next seq, index and digest, for runs that end on a block, inside one, and with a
/// batch's blocks sealed but not yet sent.
#[test]
fn a_recorders_batches_are_those_of_each_batch_hashed_whole() {
    use super::blocks::{Batch, Digest};
    use super::ops::WriteOp;
    let fields = |b: &Batch| {
        let blocks: Vec<_> = b.blocks.iter().map(|k| (k.first, k.count, k.layout, k.data.clone())).collect();
        (blocks, b.next_seq, b.index, b.digest.clone().map(Digest::finish), b.samples.len())
    };
    for (n, batch) in [(2500, 7), (2500, 1000), (2500, 3000), (2000, 3000), (3000, 3000), (2000, 1000), (10, 250)] {
        let run = samples(0, n);
        let (sink, mut rx) = super::SampleSink::to_channel(1 << 16);
        let mut rec = super::Recorder::new(crate::domain::ExperimentId(1), sink, 0.5, batch);
        for s in &run {
            rec.push(s).expect("queued");
        }
        assert!(rec.finish().error.is_none());
        let mut got = Vec::new();
        while let Ok(op) = rx.try_recv() {
            match op {
                WriteOp::Samples(_, b) => got.push(fields(&b)),
                _ => panic!("a recorder sends samples only"),
            }
        }
        let mut running = Digest::default();
        let want: Vec<_> =
            run.chunks(batch).enumerate().map(|(i, c)| fields(&Batch::hashed(c, &mut running, i as u64))).collect();
        assert_eq!(got.len(), want.len(), "{n} samples in batches of {batch}");
        assert!(got == want, "{n} samples in batches of {batch}: the batches differ");
    }
}

/// A recorder encodes a block at a time as samples come (issue 30), yet stores the blocks
/// that `chunks(BLOCK)` of each of its batches would make, whatever the batch size (below a
/// block, not a multiple of one, above the run), with the samples' digest.
#[tokio::test(flavor = "multi_thread")]
async fn a_recorders_blocks_are_each_batchs_chunks_of_a_block_whatever_the_batch() {
    use super::blocks::BLOCK;
    let dir = TempDir::new("store-recorder-blocks");
    let store = Store::open(&dir.0).await.expect("store");
    let want_digest = record_in(&store, &[(0, 2500)]).await;
    for batch in [7, 250, 1000, 2500, 3000, 10_000] {
        let id = new_record(&store).await;
        let sink = store.sink();
        tokio::task::spawn_blocking(move || {
            let mut rec = super::Recorder::new(id, sink, 0.5, batch);
            for s in samples(0, 2500) {
                rec.push(&s).expect("queued");
            }
            let done = rec.finish();
            assert!(done.error.is_none(), "batch {batch}");
            assert_eq!(done.count, 2500, "batch {batch}");
        })
        .await
        .expect("recorder");
        let got = close(&store, id).await;
        assert_eq!(got, want_digest, "batch {batch}");
        assert_eq!(got, read_back(&store, id).await, "batch {batch}");
        let blocks: Vec<(i64, i64)> =
            sqlx::query_as("SELECT first_seq, count FROM sample_blocks WHERE experiment_id = ? ORDER BY first_seq")
                .bind(id)
                .fetch_all(store.reader())
                .await
                .expect("blocks");
        let mut want = Vec::new();
        for start in (0..2500).step_by(batch) {
            let end = (start + batch).min(2500);
            for b in (start..end).step_by(BLOCK) {
                want.push((b as i64, ((b + BLOCK).min(end) - b) as i64));
            }
        }
        assert_eq!(blocks, want, "batch {batch}");
    }
}

/// A block that does not decode (the file edited by hand) closes its record without a
/// digest, never with the digest of other samples, and is no storage fault (the writer does
/// not retry the record's end, the store stays healthy); a read of the samples names it.
#[tokio::test(flavor = "multi_thread")]
async fn a_block_that_does_not_decode_closes_its_record_without_a_digest_and_no_fault() {
    use futures::StreamExt;
    let dir = TempDir::new("store-bad-block");
    let store = Store::open(&dir.0).await.expect("store");
    let id = new_record(&store).await;
    // Out of order, so that the end reads the record back.
    for (seq, n) in [(1000, 1000), (0, 1000)] {
        store.sink().send(id, samples(seq, n)).await.expect("queued");
    }
    let raw = id.0;
    let damaged = store
        .write(move |c| {
            Box::pin(async move {
                let n = sqlx::query(
                    "UPDATE sample_blocks SET data = substr(data, 2) WHERE experiment_id = ? AND first_seq = 1000",
                )
                .bind(raw)
                .execute(&mut *c)
                .await?
                .rows_affected();
                Ok(Ok::<_, &'static str>(n))
            })
        })
        .await;
    assert_eq!(damaged.expect("no fault"), Ok(1), "the block was stored before the edit");
    store.finish(id, succeeded()).await.expect("the record's end is stored");
    let row = store.get(id).await.expect("get").expect("row");
    assert_eq!(row.digest, None, "no digest of other samples");
    assert!(store.fault().is_none(), "a damaged block is not a storage fault");
    let mut s = std::pin::pin!(store.samples(id));
    let mut err = None;
    while let Some(b) = s.next().await {
        if let Err(e) = b {
            err = Some(e);
            break;
        }
    }
    let e = err.expect("the read reports the block");
    assert!(matches!(e, StoreError::Corrupt { what: "sample block", .. }), "{e}");
    // The next record is unaffected.
    assert_eq!(record_in(&store, &[(0, 500)]).await.len(), 71);
}

/// (actor, target, origin) of an audit entry.
type AuditRow = (String, Option<String>, Option<String>);

/// A submission's audit entry is written by the record's insert: it names the new record's
/// id, and when it prunes, the pruning runs before it (never removing the entry itself).
#[tokio::test(flavor = "multi_thread")]
async fn a_records_audit_entry_is_stored_with_it_and_names_its_id() {
    let dir = TempDir::new("store-audit-entry");
    let store = Store::open(&dir.0).await.expect("store");
    let entry = |prune: Option<(String, i64)>| super::AuditEntry {
        actor: "ada".into(),
        action: "experiment.submit".into(),
        target: Some(format!("experiment {} on sim", super::audit::NEW_ID)),
        origin: Some("10.0.0.7".into()),
        detail: None,
        prune,
    };
    let insert = |audit| record_with(&store, Some(audit));
    let plain = new_record(&store).await;
    let a = insert(entry(None)).await.expect("insert");
    let b = insert(entry(None)).await.expect("insert");
    assert!(plain.0 < a.0 && a.0 < b.0);
    let rows = || async {
        let r: Result<Vec<AuditRow>, _> =
            sqlx::query_as("SELECT actor, target, origin FROM audit_log ORDER BY id").fetch_all(store.reader()).await;
        r.expect("read")
    };
    let on = |id: crate::domain::ExperimentId| Some(format!("experiment {id} on sim"));
    assert_eq!(
        rows().await,
        [("ada".into(), on(a), Some("10.0.0.7".into())), ("ada".into(), on(b), Some("10.0.0.7".into()))],
        "one entry per audited record, each naming its own id; none for the record without one"
    );
    // Pruning everything older than an hour from now, or beyond the newest one: only the
    // new entry stays.
    let c = insert(entry(Some((crate::time::hours_ago(-1), 1)))).await.expect("insert");
    assert_eq!(rows().await, [("ada".into(), on(c), Some("10.0.0.7".into()))]);
}
