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
