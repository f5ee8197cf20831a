//! The booking policy (TOML `[bookings]`): how long a slot may be, how far ahead a student
//! may book, how many upcoming slots (and slots a week) a student may hold, and when the
//! holder is warned that the slot is ending. Instructors and admins are not bound by the
//! length, horizon and count rules: they book for others and block rigs for maintenance.

use super::error::BookingError;
use super::{Booking, Kind};

/// The policy, with the defaults of the design (1 min to 2 h, 14 days ahead, 10 upcoming).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Policy {
    pub min_slot_s: u64,
    pub max_slot_s: u64,
    pub horizon_days: u64,
    pub max_upcoming: u64,
    /// Slots starting in one week (Monday 00:00 UTC to the next), per student; None: no limit.
    pub max_per_week: Option<u64>,
    /// Seconds before a slot's end at which its holder is warned, largest first.
    pub warn_before_s: Vec<u64>,
    /// A starting time this far in the past is taken as "now" (the request was in flight).
    pub grace_s: u64,
}

impl Default for Policy {
    fn default() -> Self {
        Self {
            min_slot_s: 60,
            max_slot_s: 7200,
            horizon_days: 14,
            max_upcoming: 10,
            max_per_week: None,
            warn_before_s: vec![300, 60],
            grace_s: 60,
        }
    }
}

/// Longest anything may be booked for, instructors included (a term).
pub const MAX_ANY_S: i64 = 200 * 24 * 3600;

/// A booking to be made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Request {
    pub rig: String,
    pub holder: String,
    pub kind: Kind,
    pub start_ms: i64,
    pub end_ms: i64,
    pub note: Option<String>,
    pub created_by: String,
    /// Made by an instructor or admin: the length, horizon and count rules do not apply.
    pub by_staff: bool,
    /// The course it is booked under (its policy applies, and its count rules count the
    /// holder's bookings of that course alone).
    pub course: Option<i64>,
}

fn policy(field: &'static str, reason: String) -> BookingError {
    BookingError::Policy { field, reason }
}

impl Policy {
    /// Whether the count rules apply (a student booking for themselves).
    pub fn applies_to(&self, r: &Request) -> bool {
        !r.by_staff
    }

    /// Length, start and horizon.
    pub fn check_shape(&self, r: &Request, now_ms: i64) -> Result<(), BookingError> {
        if r.end_ms <= r.start_ms {
            return Err(policy("end", "must be after start".into()));
        }
        if r.start_ms < now_ms - self.grace_s as i64 * 1000 {
            return Err(policy("start", "must not be in the past".into()));
        }
        let len_s = (r.end_ms - r.start_ms) / 1000;
        if len_s > MAX_ANY_S {
            return Err(policy("end", format!("a booking lasts at most {} days", MAX_ANY_S / 86_400)));
        }
        if r.by_staff {
            return Ok(());
        }
        let len_ms = r.end_ms - r.start_ms;
        if len_ms < self.min_slot_s as i64 * 1000 || len_ms > self.max_slot_s as i64 * 1000 {
            return Err(policy(
                "end",
                format!(
                    "a slot lasts {} to {} (this one: {})",
                    human(self.min_slot_s),
                    human(self.max_slot_s),
                    human((len_ms / 1000) as u64)
                ),
            ));
        }
        let horizon_ms = self.horizon_days as i64 * 86_400_000;
        if r.start_ms > now_ms + horizon_ms {
            return Err(policy("start", format!("slots can be booked at most {} days ahead", self.horizon_days)));
        }
        Ok(())
    }

    /// The count rules, given the holder's upcoming slots and slots in the new one's week.
    pub fn check_counts(&self, upcoming: u64, this_week: u64) -> Result<(), BookingError> {
        if upcoming >= self.max_upcoming {
            return Err(policy(
                "start",
                format!(
                    "a student holds at most {} upcoming slots (you hold {upcoming}); cancel one first",
                    self.max_upcoming
                ),
            ));
        }
        if let Some(w) = self.max_per_week {
            if this_week >= w {
                return Err(policy(
                    "start",
                    format!("a student books at most {w} slots a week (Monday to Sunday, UTC)"),
                ));
            }
        }
        Ok(())
    }

    /// An extension of `b` to `end_ms`: it must still be live, end later, and (for students)
    /// stay within the longest slot.
    pub fn check_extension(&self, b: &Booking, end_ms: i64, staff: bool, now_ms: i64) -> Result<(), BookingError> {
        if b.end_ms <= now_ms {
            return Err(BookingError::Ended(format!("booking {} has ended", b.id)));
        }
        if end_ms <= b.end_ms {
            return Err(policy(
                "end",
                format!("must be after the booking's current end, {}", crate::time::rfc3339(b.end_ms)),
            ));
        }
        if (end_ms - b.start_ms) / 1000 > MAX_ANY_S {
            return Err(policy("end", format!("a booking lasts at most {} days", MAX_ANY_S / 86_400)));
        }
        if !staff && end_ms - b.start_ms > self.max_slot_s as i64 * 1000 {
            return Err(policy(
                "end",
                format!("a slot lasts at most {} in all, extensions included", human(self.max_slot_s)),
            ));
        }
        Ok(())
    }
}

/// `90` -> "1 min 30 s", `7200` -> "2 h".
pub fn human(s: u64) -> String {
    let (h, m, sec) = (s / 3600, s / 60 % 60, s % 60);
    let mut parts = Vec::new();
    if h > 0 {
        parts.push(format!("{h} h"));
    }
    if m > 0 {
        parts.push(format!("{m} min"));
    }
    if sec > 0 || parts.is_empty() {
        parts.push(format!("{sec} s"));
    }
    parts.join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(start_ms: i64, end_ms: i64, by_staff: bool) -> Request {
        Request {
            rig: "sim".into(),
            holder: "ada".into(),
            kind: Kind::Slot,
            start_ms,
            end_ms,
            note: None,
            created_by: "ada".into(),
            by_staff,
            course: None,
        }
    }

    #[test]
    fn students_get_the_default_rules_and_staff_only_the_sanity_ones() {
        let p = Policy::default();
        let now = 1_800_000_000_000;
        let min = 60_000;
        assert!(p.check_shape(&req(now, now + 30 * min, false), now).is_ok());
        // Too short, too long, too far ahead, in the past, backwards: each names its field.
        let e = p.check_shape(&req(now, now + 30_000, false), now).unwrap_err().to_string();
        assert!(e.starts_with("end:") && e.contains("1 min to 2 h") && e.contains("30 s"), "{e}");
        assert!(p.check_shape(&req(now, now + 121 * min, false), now).unwrap_err().to_string().starts_with("end:"));
        let far = now + 15 * 86_400_000;
        assert!(p.check_shape(&req(far, far + min, false), now).unwrap_err().to_string().contains("14 days"));
        assert!(p
            .check_shape(&req(now - 2 * min, now + min, false), now)
            .unwrap_err()
            .to_string()
            .starts_with("start:"));
        assert!(p.check_shape(&req(now - 30_000, now + min, false), now).is_ok(), "a request in flight");
        assert!(p.check_shape(&req(now + min, now, false), now).unwrap_err().to_string().starts_with("end:"));
        // An instructor books a 3 s slot for a test, or a week of maintenance, 30 days ahead.
        assert!(p.check_shape(&req(now, now + 3000, true), now).is_ok());
        assert!(p.check_shape(&req(now + 30 * 86_400_000, now + 37 * 86_400_000, true), now).is_ok());
        assert!(p.check_counts(9, 0).is_ok());
        assert!(p.check_counts(10, 0).unwrap_err().to_string().contains("at most 10 upcoming"));
        let weekly = Policy { max_per_week: Some(3), ..Policy::default() };
        assert!(weekly.check_counts(0, 3).unwrap_err().to_string().contains("3 slots a week"));
        assert_eq!(human(90), "1 min 30 s");
        assert_eq!(human(7200), "2 h");
    }
}
