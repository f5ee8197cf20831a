//! Time, in one place: UTC timestamps as fixed-width RFC 3339 strings
//! (`2026-12-13T07:30:00.123Z`), which sort lexicographically in time order, so SQLite can
//! filter on them as text; and Unix milliseconds, the bookings' and the lease's unit.
//! Parsing and formatting are jiff's; what this module adds is the one stored form.

use jiff::civil::Date;
use jiff::{Timestamp, Unit};

/// Now, RFC 3339 with milliseconds.
pub fn now_rfc3339() -> String {
    stored(Timestamp::now())
}

/// The instant `days` days ago, in the stored form (retention cut-offs).
pub fn days_ago(days: u32) -> String {
    let t =
        Timestamp::now().checked_sub(jiff::SignedDuration::from_hours(24 * i64::from(days))).unwrap_or(Timestamp::MIN);
    stored(t)
}

/// The instant `hours` hours ago, in the stored form.
pub fn hours_ago(hours: i64) -> String {
    let t = Timestamp::now().checked_sub(jiff::SignedDuration::from_hours(hours)).unwrap_or(Timestamp::MIN);
    stored(t)
}

/// The stored form of an instant: UTC, milliseconds, `Z`.
fn stored(t: Timestamp) -> String {
    let t = t.round(Unit::Millisecond).unwrap_or(t);
    format!("{t:.3}")
}

/// A list filter: an RFC 3339 time with any offset (`2026-12-13T08:00:00+01:00`), or a
/// date (`2026-12-13`, meaning its midnight UTC); returned in the stored form, or `None`
/// if it is neither.
pub fn parse_filter(s: &str) -> Option<String> {
    if let Ok(t) = s.parse::<Timestamp>() {
        return Some(stored(t));
    }
    let d: Date = s.parse().ok()?;
    if s.len() != 10 {
        return None;
    }
    d.to_zoned(jiff::tz::TimeZone::UTC).ok().map(|z| stored(z.timestamp()))
}

/// Now, in Unix milliseconds.
pub fn now_ms() -> i64 {
    jiff::Timestamp::now().as_millisecond()
}

/// The clock of bookings and the lease: the system's, plus an offset that only the crate's
/// own tests move ([`Clock::advance`]), so that a slot's start, its warnings and its end are
/// stepped by hand instead of waited for (`jobs::tests`). Stored timestamps and the fleet's
/// envelopes keep the system clock.
#[derive(Debug, Clone, Default)]
pub struct Clock {
    offset_ms: std::sync::Arc<std::sync::atomic::AtomicI64>,
}

impl Clock {
    /// Now, in Unix milliseconds, on this clock.
    pub fn now_ms(&self) -> i64 {
        now_ms() + self.offset_ms.load(std::sync::atomic::Ordering::Acquire)
    }

    /// Moves this clock `ms` milliseconds ahead.
    #[cfg(test)]
    pub(crate) fn advance(&self, ms: i64) {
        self.offset_ms.fetch_add(ms, std::sync::atomic::Ordering::AcqRel);
    }
}

/// Unix milliseconds as RFC 3339 UTC (`2026-12-14T09:00:00Z`, milliseconds only if any).
pub fn rfc3339(ms: i64) -> String {
    jiff::Timestamp::from_millisecond(ms).map(|t| t.to_string()).unwrap_or_else(|_| ms.to_string())
}

/// Parses an RFC 3339 time with any offset to Unix milliseconds.
pub fn parse_rfc3339(s: &str) -> Option<i64> {
    s.parse::<jiff::Timestamp>().ok().map(|t| t.as_millisecond())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stored_form_and_the_filters() {
        assert_eq!(stored(Timestamp::from_millisecond(0).unwrap()), "1970-01-01T00:00:00.000Z");
        assert_eq!(stored(Timestamp::from_millisecond(1_798_012_800_123).unwrap()), "2026-12-23T08:00:00.123Z");
        assert_eq!(now_rfc3339().len(), 24);
        assert_eq!(parse_filter("2026-12-13").as_deref(), Some("2026-12-13T00:00:00.000Z"));
        assert_eq!(parse_filter("2026-12-13T08:00:00+01:00").as_deref(), Some("2026-12-13T07:00:00.000Z"));
        assert_eq!(parse_filter("2026-12-13T08:00:00.5Z").as_deref(), Some("2026-12-13T08:00:00.500Z"));
        for bad in ["yesterday", "2026-13-01", "2026-02-30", "2026-12-13T25:00:00Z", "2026-12-13T08:00:00"] {
            assert_eq!(parse_filter(bad), None, "{bad}");
        }
    }
}
