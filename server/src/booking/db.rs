//! Bookings and lease epochs in SQLite (tables of `migrations/0005_bookings.sql`).
//!
//! Every write goes through the store's one writer ([`Store::write`]), which runs writes one
//! after another: a booking's policy counts (upcoming slots, slots this week) and its insert
//! run in one transaction of that writer, and the overlap trigger refuses a clash inside
//! it. So however many requests race for one slot, exactly one commits; the others get
//! [`BookingError::Overlap`] (their savepoint rolled back, nothing stored). A storage fault
//! reaches the caller as the store's error. Reads use the store's read-only pool.

use sqlx::{Row, SqliteConnection};

use super::error::BookingError;
use super::policy::{Policy, Request};
use super::{Booking, Kind};
use crate::store::Store;
use crate::time::now_rfc3339;

/// The bookings of one gateway database.
#[derive(Debug, Clone)]
pub struct Bookings {
    store: Store,
}

const COLUMNS: &str = "id, rig, holder, kind, start_ms, end_ms, note, created_by, created_at, cancelled_at";

fn row(r: &sqlx::sqlite::SqliteRow) -> Booking {
    Booking {
        id: r.get(0),
        rig: r.get(1),
        holder: r.get(2),
        kind: Kind::parse(r.get::<&str, _>(3)).unwrap_or(Kind::Slot),
        start_ms: r.get(4),
        end_ms: r.get(5),
        note: r.get(6),
        created_by: r.get(7),
        created_at: r.get(8),
        cancelled_at: r.get(9),
    }
}

fn overlap(e: &sqlx::Error) -> bool {
    matches!(e, sqlx::Error::Database(d) if d.message().contains("booking overlaps"))
}

/// Milliseconds in a week.
const WEEK_MS: i64 = 7 * 24 * 3600 * 1000;

/// The policy counts and the insert of one booking, inside the writer's transaction. A
/// clash is `Ok(Err(Overlap))` (its detail is made by the caller, from a read).
async fn insert(
    c: &mut SqliteConnection,
    req: &Request,
    policy: &Policy,
    now_ms: i64,
) -> Result<Result<Booking, BookingError>, sqlx::Error> {
    if policy.applies_to(req) {
        let upcoming: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM bookings WHERE holder = ? AND cancelled_at IS NULL AND end_ms > ? \
             AND (? IS NULL OR course_id = ?)",
        )
        .bind(&req.holder)
        .bind(now_ms)
        .bind(req.course)
        .bind(req.course)
        .fetch_one(&mut *c)
        .await?;
        let week_start = req.start_ms - req.start_ms.rem_euclid(WEEK_MS);
        let this_week: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM bookings WHERE holder = ? AND cancelled_at IS NULL AND start_ms >= ? AND start_ms < ? \
             AND (? IS NULL OR course_id = ?)",
        )
        .bind(&req.holder)
        .bind(week_start)
        .bind(week_start + WEEK_MS)
        .bind(req.course)
        .bind(req.course)
        .fetch_one(&mut *c)
        .await?;
        if let Err(e) = policy.check_counts(upcoming as u64, this_week as u64) {
            return Ok(Err(e));
        }
    }
    let r = sqlx::query(&format!(
        "INSERT INTO bookings (rig, holder, kind, start_ms, end_ms, note, created_by, created_at, course_id) VALUES (?, \
         ?, ?, ?, ?, ?, ?, ?, ?) RETURNING {COLUMNS}"
    ))
    .bind(&req.rig)
    .bind(&req.holder)
    .bind(req.kind.as_str())
    .bind(req.start_ms)
    .bind(req.end_ms)
    .bind(&req.note)
    .bind(&req.created_by)
    .bind(now_rfc3339())
    .bind(req.course)
    .fetch_one(&mut *c)
    .await;
    match r {
        Ok(r) => Ok(Ok(row(&r))),
        Err(e) if overlap(&e) => Ok(Err(BookingError::Overlap(String::new()))),
        Err(e) => Err(e),
    }
}

impl Bookings {
    /// The bookings of the store's database (its migrations made the tables).
    pub fn new(store: Store) -> Self {
        Self { store }
    }

    /// Checks `req` against `policy` and stores it, atomically (see the module's doc).
    pub async fn create(&self, req: &Request, policy: &Policy, now_ms: i64) -> Result<Booking, BookingError> {
        policy.check_shape(req, now_ms)?;
        let (r, p) = (req.clone(), policy.clone());
        let made = self
            .store
            .write(move |c| {
                let (req, policy) = (r.clone(), p.clone());
                Box::pin(async move { insert(c, &req, &policy, now_ms).await })
            })
            .await?;
        match made {
            Err(BookingError::Overlap(_)) => Err(self.overlap_error(&req.rig, req.start_ms, req.end_ms, None).await),
            other => other,
        }
    }

    async fn overlap_error(&self, rig: &str, start_ms: i64, end_ms: i64, except: Option<i64>) -> BookingError {
        let clash =
            self.between(Some(rig), start_ms, end_ms).await.ok().and_then(|v| {
                v.into_iter().find(|b| Some(b.id) != except).map(|b| (b.id, b.start_ms, b.end_ms, b.kind))
            });
        BookingError::Overlap(match clash {
            Some((id, s, e, kind)) => format!(
                "rig {rig:?} is already booked from {} to {} ({} {id}); choose a free time (GET \
                 /api/v1/bookings?rig={rig})",
                crate::time::rfc3339(s),
                crate::time::rfc3339(e),
                if kind == Kind::Maintenance { "maintenance block" } else { "booking" },
            ),
            None => format!("rig {rig:?} is already booked in that time"),
        })
    }

    /// One booking (cancelled ones too).
    pub async fn get(&self, id: i64) -> Result<Option<Booking>, BookingError> {
        let r = sqlx::query(&format!("SELECT {COLUMNS} FROM bookings WHERE id = ?"))
            .bind(id)
            .fetch_optional(self.store.reader())
            .await?;
        Ok(r.as_ref().map(row))
    }

    /// Live bookings that overlap `[from_ms, to_ms)`, on one rig or all, by start.
    pub async fn between(&self, rig: Option<&str>, from_ms: i64, to_ms: i64) -> Result<Vec<Booking>, BookingError> {
        let rows = sqlx::query(&format!(
            "SELECT {COLUMNS} FROM bookings WHERE cancelled_at IS NULL AND (?1 IS NULL OR rig = ?1) AND start_ms < ?3 \
             AND end_ms > ?2 ORDER BY start_ms, id LIMIT 1000"
        ))
        .bind(rig)
        .bind(from_ms)
        .bind(to_ms)
        .fetch_all(self.store.reader())
        .await?;
        Ok(rows.iter().map(row).collect())
    }

    /// A user's bookings that end after `from_ms`, cancelled ones included (a calendar feed
    /// tells its subscribers about a cancellation).
    pub async fn of_holder(&self, holder: &str, from_ms: i64) -> Result<Vec<Booking>, BookingError> {
        let rows = sqlx::query(&format!(
            "SELECT {COLUMNS} FROM bookings WHERE holder = ? AND end_ms > ? ORDER BY start_ms, id LIMIT 1000"
        ))
        .bind(holder)
        .bind(from_ms)
        .fetch_all(self.store.reader())
        .await?;
        Ok(rows.iter().map(row).collect())
    }

    /// The live booking of `rig` at `at_ms`, and the next one to start after it.
    pub async fn current_and_next(
        &self,
        rig: &str,
        at_ms: i64,
    ) -> Result<(Option<Booking>, Option<Booking>), BookingError> {
        let cur = sqlx::query(&format!(
            "SELECT {COLUMNS} FROM bookings WHERE rig = ? AND cancelled_at IS NULL AND start_ms <= ? AND end_ms > ? \
             LIMIT 1"
        ))
        .bind(rig)
        .bind(at_ms)
        .bind(at_ms)
        .fetch_optional(self.store.reader())
        .await?;
        let next = sqlx::query(&format!(
            "SELECT {COLUMNS} FROM bookings WHERE rig = ? AND cancelled_at IS NULL AND start_ms > ? ORDER BY start_ms \
             LIMIT 1"
        ))
        .bind(rig)
        .bind(at_ms)
        .fetch_optional(self.store.reader())
        .await?;
        Ok((cur.as_ref().map(row), next.as_ref().map(row)))
    }

    /// Cancels a live booking; returns it as it was.
    pub async fn cancel(&self, id: i64) -> Result<Booking, BookingError> {
        let r = self
            .store
            .write(move |c| {
                Box::pin(async move {
                    let r = sqlx::query(&format!(
                        "UPDATE bookings SET cancelled_at = ? WHERE id = ? AND cancelled_at IS NULL RETURNING {COLUMNS}"
                    ))
                    .bind(now_rfc3339())
                    .bind(id)
                    .fetch_optional(&mut *c)
                    .await?;
                    Ok(Ok::<_, BookingError>(r.as_ref().map(row)))
                })
            })
            .await??;
        match r {
            Some(b) => Ok(b),
            None => match self.get(id).await? {
                Some(_) => Err(BookingError::Ended(format!("booking {id} was cancelled already"))),
                None => Err(BookingError::NotFound(id)),
            },
        }
    }

    /// Moves a live booking's end to `end_ms` (an extension); the overlap trigger refuses it
    /// when the time after is booked.
    pub async fn extend(
        &self,
        b: &Booking,
        end_ms: i64,
        policy: &Policy,
        staff: bool,
        now_ms: i64,
    ) -> Result<Booking, BookingError> {
        policy.check_extension(b, end_ms, staff, now_ms)?;
        let id = b.id;
        let r = self
            .store
            .write(move |c| {
                Box::pin(async move {
                    let r = sqlx::query(&format!(
                        "UPDATE bookings SET end_ms = ? WHERE id = ? AND cancelled_at IS NULL AND end_ms > ? RETURNING \
                         {COLUMNS}"
                    ))
                    .bind(end_ms)
                    .bind(id)
                    .bind(now_ms)
                    .fetch_optional(&mut *c)
                    .await;
                    match r {
                        Ok(Some(r)) => Ok(Ok(row(&r))),
                        Ok(None) => Ok(Err(BookingError::Ended(format!("booking {id} has ended or was cancelled")))),
                        Err(e) if overlap(&e) => Ok(Err(BookingError::Overlap(String::new()))),
                        Err(e) => Err(e),
                    }
                })
            })
            .await?;
        match r {
            Err(BookingError::Overlap(_)) => Err(self.overlap_error(&b.rig, b.end_ms, end_ms, Some(b.id)).await),
            other => other,
        }
    }

    /// Bumps `rig`'s lease epoch and returns the new one.
    pub async fn bump_epoch(&self, rig: &str) -> Result<u64, BookingError> {
        let rig = rig.to_string();
        self.store
            .write(move |c| {
                let rig = rig.clone();
                Box::pin(async move {
                    let e: i64 = sqlx::query_scalar(
                        "INSERT INTO leases (rig, epoch) VALUES (?, 1) ON CONFLICT (rig) DO UPDATE SET epoch = epoch + \
                         1 RETURNING epoch",
                    )
                    .bind(rig)
                    .fetch_one(&mut *c)
                    .await?;
                    Ok(Ok::<_, BookingError>(e as u64))
                })
            })
            .await?
    }

    /// Sets `user`'s calendar feed key (its SHA-256); false if there is no such user.
    pub async fn set_calendar_key(&self, user: &str, hash: &[u8]) -> Result<bool, BookingError> {
        let (user, hash) = (user.to_string(), hash.to_vec());
        self.store
            .write(move |c| {
                let (user, hash) = (user.clone(), hash.clone());
                Box::pin(async move {
                    let r = sqlx::query("UPDATE users SET calendar_key = ? WHERE name = ?")
                        .bind(hash)
                        .bind(user)
                        .execute(&mut *c)
                        .await?;
                    Ok(Ok::<_, BookingError>(r.rows_affected() > 0))
                })
            })
            .await?
    }

    /// The enabled user whose calendar feed key hashes to `hash`.
    pub async fn calendar_owner(&self, hash: &[u8]) -> Result<Option<String>, BookingError> {
        Ok(sqlx::query_scalar("SELECT name FROM users WHERE calendar_key = ? AND disabled = 0")
            .bind(hash)
            .fetch_optional(self.store.reader())
            .await?)
    }
}
