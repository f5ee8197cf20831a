//! Bookings and lease epochs in SQLite (tables of `migrations/0005_bookings.sql`).
//!
//! A booking is created in one `BEGIN IMMEDIATE` transaction: the policy counts (upcoming
//! slots, slots this week) and the insert see the same database, and the overlap trigger
//! refuses a clash inside that transaction. So however many requests race for one slot,
//! exactly one commits; the others get [`BookingError::Overlap`]. The transaction is
//! sqlx's: dropped (a client that hung up), it rolls back.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions};
use sqlx::{Row, SqlitePool};

use super::error::BookingError;
use super::policy::{Policy, Request};
use super::{Booking, Kind};
use crate::time::now_rfc3339;

/// The bookings of one gateway database.
#[derive(Debug, Clone)]
pub struct Bookings {
    pool: SqlitePool,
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

impl Bookings {
    /// Opens the bookings of the database at `path` (migrated already by the store).
    pub async fn open(path: &Path) -> Result<Self, BookingError> {
        let opts = SqliteConnectOptions::from_str(&format!("sqlite://{}", path.display()))?
            .journal_mode(SqliteJournalMode::Wal)
            .busy_timeout(Duration::from_secs(10));
        let pool = SqlitePoolOptions::new().max_connections(4).connect_with(opts).await?;
        Ok(Self { pool })
    }

    /// Checks `req` against `policy` and stores it, atomically (see the module's doc).
    pub async fn create(&self, req: &Request, policy: &Policy, now_ms: i64) -> Result<Booking, BookingError> {
        policy.check_shape(req, now_ms)?;
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        if policy.applies_to(req) {
            let upcoming: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM bookings WHERE holder = ? AND cancelled_at IS NULL AND end_ms > ?",
            )
            .bind(&req.holder)
            .bind(now_ms)
            .fetch_one(&mut *tx)
            .await?;
            let week_start = req.start_ms - req.start_ms.rem_euclid(WEEK_MS);
            let this_week: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM bookings WHERE holder = ? AND cancelled_at IS NULL AND start_ms >= ? AND \
                 start_ms < ?",
            )
            .bind(&req.holder)
            .bind(week_start)
            .bind(week_start + WEEK_MS)
            .fetch_one(&mut *tx)
            .await?;
            policy.check_counts(upcoming as u64, this_week as u64)?;
        }
        let r = sqlx::query(&format!(
            "INSERT INTO bookings (rig, holder, kind, start_ms, end_ms, note, created_by, created_at) VALUES (?, ?, ?, \
             ?, ?, ?, ?, ?) RETURNING {COLUMNS}"
        ))
        .bind(&req.rig)
        .bind(&req.holder)
        .bind(req.kind.as_str())
        .bind(req.start_ms)
        .bind(req.end_ms)
        .bind(&req.note)
        .bind(&req.created_by)
        .bind(now_rfc3339())
        .fetch_one(&mut *tx)
        .await;
        let b = match r {
            Ok(r) => row(&r),
            Err(e) if overlap(&e) => {
                drop(tx);
                return Err(self.overlap_error(&req.rig, req.start_ms, req.end_ms, None).await);
            }
            Err(e) => return Err(e.into()),
        };
        tx.commit().await?;
        Ok(b)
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
            .fetch_optional(&self.pool)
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
        .fetch_all(&self.pool)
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
        .fetch_all(&self.pool)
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
        .fetch_optional(&self.pool)
        .await?;
        let next = sqlx::query(&format!(
            "SELECT {COLUMNS} FROM bookings WHERE rig = ? AND cancelled_at IS NULL AND start_ms > ? ORDER BY start_ms \
             LIMIT 1"
        ))
        .bind(rig)
        .bind(at_ms)
        .fetch_optional(&self.pool)
        .await?;
        Ok((cur.as_ref().map(row), next.as_ref().map(row)))
    }

    /// Cancels a live booking; returns it as it was.
    pub async fn cancel(&self, id: i64) -> Result<Booking, BookingError> {
        let r = sqlx::query(&format!(
            "UPDATE bookings SET cancelled_at = ? WHERE id = ? AND cancelled_at IS NULL RETURNING {COLUMNS}"
        ))
        .bind(now_rfc3339())
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        match r {
            Some(r) => Ok(row(&r)),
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
        let r = sqlx::query(&format!(
            "UPDATE bookings SET end_ms = ? WHERE id = ? AND cancelled_at IS NULL AND end_ms > ? RETURNING {COLUMNS}"
        ))
        .bind(end_ms)
        .bind(b.id)
        .bind(now_ms)
        .fetch_optional(&self.pool)
        .await;
        match r {
            Ok(Some(r)) => Ok(row(&r)),
            Ok(None) => Err(BookingError::Ended(format!("booking {} has ended or was cancelled", b.id))),
            Err(e) if overlap(&e) => Err(self.overlap_error(&b.rig, b.end_ms, end_ms, Some(b.id)).await),
            Err(e) => Err(e.into()),
        }
    }

    /// Bumps `rig`'s lease epoch and returns the new one.
    pub async fn bump_epoch(&self, rig: &str) -> Result<u64, BookingError> {
        let e: i64 = sqlx::query_scalar(
            "INSERT INTO leases (rig, epoch) VALUES (?, 1) ON CONFLICT (rig) DO UPDATE SET epoch = epoch + 1 \
             RETURNING epoch",
        )
        .bind(rig)
        .fetch_one(&self.pool)
        .await?;
        Ok(e as u64)
    }

    /// Sets `user`'s calendar feed key (its SHA-256); false if there is no such user.
    pub async fn set_calendar_key(&self, user: &str, hash: &[u8]) -> Result<bool, BookingError> {
        let r = sqlx::query("UPDATE users SET calendar_key = ? WHERE name = ?")
            .bind(hash)
            .bind(user)
            .execute(&self.pool)
            .await?;
        Ok(r.rows_affected() > 0)
    }

    /// The enabled user whose calendar feed key hashes to `hash`.
    pub async fn calendar_owner(&self, hash: &[u8]) -> Result<Option<String>, BookingError> {
        Ok(sqlx::query_scalar("SELECT name FROM users WHERE calendar_key = ? AND disabled = 0")
            .bind(hash)
            .fetch_optional(&self.pool)
            .await?)
    }
}
