//! The rig lease: who may drive each rig now, and the epoch that says which lease a command
//! belongs to.
//!
//! A rig is either *booked* (a live booking covers now: its holder, and instructors, hold the
//! lease) or *walk-up* (no booking: realtime runs take a first-come queue). Every change of
//! hands bumps the rig's epoch, stored in SQLite so it never repeats across restarts. A
//! realtime job is stamped at submission with the lease it belongs to ([`Stamp`]); the rig
//! runs it only while that lease still holds, checked under the same lock that changes it
//! (see [`Leases::dispatch`]), so a job of a slot that has ended can never reach the arm —
//! the race that let two students into one WebLab-Deusto rig.
//!
//! [`step`] is the pure part: given the state, the time and what the database says is
//! booked now and next, it returns what changed (holder, warnings) and when to look again.
//! Tests step it by hand; the gateway's loop in `scheduler.rs` calls it and acts.

use std::collections::HashMap;
use std::sync::{Mutex, MutexGuard};

use crate::booking::{Booking, BookingError, Bookings, Kind, Policy};

/// Which lease a realtime job belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stamp {
    /// Submitted during a booked slot (by its holder or an instructor), at this epoch.
    Slot(u64),
    /// Submitted with no slot active: runs only while the rig is walk-up.
    WalkUp,
}

/// One rig's lease.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct LeaseState {
    pub epoch: u64,
    /// The booking that covers now.
    pub holder: Option<Booking>,
    /// The next booking to start.
    pub next: Option<Booking>,
    /// Warning thresholds (seconds before the end) already announced for the holder.
    warned: Vec<u64>,
}

/// What [`step`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Change {
    /// The lease changed hands (the epoch has been bumped by the caller).
    Holder { old: Option<Booking>, new: Option<Booking> },
    /// The holder's slot ends in `left_ms` (announced once per threshold).
    Warn { booking: Booking, threshold_s: u64, left_ms: i64 },
}

impl LeaseState {
    /// Whether a job with `stamp` may start now, lasting `duration_ms`: a slot job while its
    /// lease holds; a walk-up job while no slot is active and it can end before the next one
    /// starts.
    pub fn admits(&self, stamp: Stamp, now_ms: i64, duration_ms: i64) -> Admit {
        match stamp {
            Stamp::Slot(e) if e == self.epoch => Admit::Now,
            Stamp::Slot(_) => Admit::Never,
            Stamp::WalkUp if self.holder.is_some() => Admit::Later,
            Stamp::WalkUp => match &self.next {
                Some(n) if now_ms + duration_ms > n.start_ms => Admit::Later,
                _ => Admit::Now,
            },
        }
    }

    /// Milliseconds until the rig is walk-up again with room for `duration_ms` (0 if now).
    pub fn walk_up_wait_ms(&self, now_ms: i64, duration_ms: i64) -> i64 {
        let mut t = now_ms;
        if let Some(h) = &self.holder {
            t = t.max(h.end_ms);
        }
        if let Some(n) = &self.next {
            if t + duration_ms > n.start_ms && n.end_ms > t {
                t = n.end_ms;
            }
        }
        t - now_ms
    }
}

/// Whether a queued job may start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admit {
    Now,
    /// Not yet (someone's slot, or it would run into the next one).
    Later,
    /// Its lease is over: it will never run.
    Never,
}

/// Advances one rig's lease to `now_ms` given the booking that covers now (`cur`) and the
/// next one. Returns the changes and when to look again (ms). A holder change leaves the
/// epoch to the caller, who bumps it in the database first.
pub fn step(
    st: &mut LeaseState,
    now_ms: i64,
    cur: Option<Booking>,
    next: Option<Booking>,
    warn_before_s: &[u64],
) -> (Vec<Change>, i64) {
    let mut out = Vec::new();
    if st.holder.as_ref().map(|b| b.id) != cur.as_ref().map(|b| b.id) {
        out.push(Change::Holder { old: st.holder.clone(), new: cur.clone() });
        st.warned.clear();
    }
    st.holder = cur;
    st.next = next;
    let mut wake = now_ms + 1000;
    if let Some(h) = &st.holder {
        let left = h.end_ms - now_ms;
        // An extension re-arms the warnings it moved away from.
        st.warned.retain(|t| left <= *t as i64 * 1000);
        let due: Vec<u64> = warn_before_s.iter().copied().filter(|t| left <= *t as i64 * 1000).collect();
        if let Some(&smallest) = due.iter().min() {
            if !st.warned.contains(&smallest) {
                out.push(Change::Warn { booking: h.clone(), threshold_s: smallest, left_ms: left });
                for t in due {
                    if !st.warned.contains(&t) {
                        st.warned.push(t);
                    }
                }
            }
        }
        wake = wake.min(h.end_ms);
        for t in warn_before_s {
            let at = h.end_ms - *t as i64 * 1000;
            if at > now_ms {
                wake = wake.min(at);
            }
        }
    }
    if let Some(n) = &st.next {
        wake = wake.min(n.start_ms);
    }
    (out, wake.max(now_ms + 1))
}

/// Every rig's lease.
#[derive(Debug)]
pub struct Leases {
    pub(crate) bookings: Bookings,
    pub(crate) policy: Policy,
    rigs: HashMap<String, Mutex<LeaseState>>,
    /// Bookings changed: look again now.
    pub(crate) changed: tokio::sync::Notify,
    /// The time bookings are measured against.
    pub(crate) clock: crate::time::Clock,
}

impl Leases {
    /// Opens every rig's lease with a fresh epoch (commands from before a restart are stale).
    pub async fn open(bookings: Bookings, policy: Policy, rigs: &[String]) -> Result<Self, BookingError> {
        let mut m = HashMap::new();
        for r in rigs {
            let epoch = bookings.bump_epoch(r).await?;
            m.insert(r.clone(), Mutex::new(LeaseState { epoch, ..LeaseState::default() }));
        }
        Ok(Self {
            bookings,
            policy,
            rigs: m,
            changed: tokio::sync::Notify::new(),
            clock: crate::time::Clock::default(),
        })
    }

    /// The lease of `rig` now (a copy).
    pub fn get(&self, rig: &str) -> LeaseState {
        self.rigs.get(rig).map(|m| m.lock().expect("lease lock").clone()).unwrap_or_default()
    }

    /// The lease of `rig`, locked: a job is started on the arm, and the lease changes hands,
    /// only under this lock, so the two never interleave.
    pub fn dispatch(&self, rig: &str) -> Option<MutexGuard<'_, LeaseState>> {
        self.rigs.get(rig).map(|m| m.lock().expect("lease lock"))
    }

    pub fn rigs(&self) -> impl Iterator<Item = &String> {
        self.rigs.keys()
    }

    /// Now, on the bookings' clock.
    pub fn now_ms(&self) -> i64 {
        self.clock.now_ms()
    }

    /// Bookings changed: the lease loop looks again now.
    pub fn poke(&self) {
        self.changed.notify_one();
    }
}

/// Whether `who` may use a rig that booking `b` covers: its holder (a slot, not a
/// maintenance block) and staff. The one rule of driving a booked rig and of seeing its camera.
pub fn holds(b: &Booking, who: &crate::auth::Principal) -> bool {
    who.role.staff() || (b.kind == Kind::Slot && b.holder == who.name)
}

/// What a caller is told when the rig is booked by someone else.
pub fn refusal(rig: &str, b: &Booking, viewer_sees_holder: bool) -> String {
    let whose = match (b.kind, viewer_sees_holder) {
        (Kind::Maintenance, _) => "blocked for maintenance".to_string(),
        (Kind::Slot, true) => format!("booked by {:?}", b.holder),
        (Kind::Slot, false) => "booked by another user".to_string(),
    };
    format!(
        "rig {rig:?} is {whose} until {} (booking {}): during a slot only its holder and instructors run realtime \
         experiments, set the payload or clear a fault. Run it as a batch job (pacing \"batch\"), or book a free slot \
         (GET /api/v1/bookings?rig={rig})",
        crate::time::rfc3339(b.end_ms),
        b.id
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(id: i64, start_ms: i64, end_ms: i64) -> Booking {
        Booking {
            id,
            rig: "sim".into(),
            holder: "ada".into(),
            kind: Kind::Slot,
            start_ms,
            end_ms,
            note: None,
            created_by: "ada".into(),
            created_at: String::new(),
            cancelled_at: None,
        }
    }

    #[test]
    fn holder_changes_and_warnings_by_hand() {
        let warn = [300, 60];
        let mut st = LeaseState { epoch: 1, ..LeaseState::default() };
        let slot = b(1, 10_000, 10_000 + 600_000);
        // Before: walk-up, next slot known; wake at its start.
        let (ch, wake) = step(&mut st, 0, None, Some(slot.clone()), &warn);
        assert!(ch.is_empty());
        assert_eq!(wake, 1000, "never sleeps more than a second");
        let (ch, _) = step(&mut st, 9_999, None, Some(slot.clone()), &warn);
        assert!(ch.is_empty());
        assert_eq!(st.admits(Stamp::WalkUp, 9_999, 5_000), Admit::Later, "would run into the slot");
        assert_eq!(st.admits(Stamp::WalkUp, 0, 5_000), Admit::Now);
        // The slot starts.
        let (ch, wake) = step(&mut st, 10_000, Some(slot.clone()), None, &warn);
        assert_eq!(ch, vec![Change::Holder { old: None, new: Some(slot.clone()) }]);
        assert_eq!(wake, 11_000);
        st.epoch = 2;
        assert_eq!(st.admits(Stamp::Slot(2), 10_000, 1), Admit::Now);
        assert_eq!(st.admits(Stamp::Slot(1), 10_000, 1), Admit::Never);
        assert_eq!(st.admits(Stamp::WalkUp, 10_000, 1), Admit::Later);
        assert_eq!(st.walk_up_wait_ms(10_000, 1), 600_000);
        // 5 minutes before the end: one warning; nothing more until 1 minute before.
        let t5 = slot.end_ms - 300_000;
        let (_, wake) = step(&mut st, t5 - 1, Some(slot.clone()), None, &warn);
        assert_eq!(wake, t5);
        let (ch, _) = step(&mut st, t5, Some(slot.clone()), None, &warn);
        assert_eq!(ch, vec![Change::Warn { booking: slot.clone(), threshold_s: 300, left_ms: 300_000 }]);
        assert!(step(&mut st, t5 + 10, Some(slot.clone()), None, &warn).0.is_empty());
        let t1 = slot.end_ms - 60_000;
        let (ch, _) = step(&mut st, t1 + 5, Some(slot.clone()), None, &warn);
        assert!(matches!(&ch[..], [Change::Warn { threshold_s: 60, .. }]), "{ch:?}");
        // Extended by 10 minutes: the warnings come again later.
        let mut longer = slot.clone();
        longer.end_ms += 600_000;
        assert!(step(&mut st, t1 + 10, Some(longer.clone()), None, &warn).0.is_empty());
        let (ch, _) = step(&mut st, longer.end_ms - 299_000, Some(longer.clone()), None, &warn);
        assert!(matches!(&ch[..], [Change::Warn { threshold_s: 300, .. }]), "{ch:?}");
        // It ends.
        let (ch, _) = step(&mut st, longer.end_ms, None, None, &warn);
        assert_eq!(ch, vec![Change::Holder { old: Some(longer), new: None }]);
    }

    #[test]
    fn a_slot_shorter_than_a_warning_gets_only_the_nearest_one() {
        let mut st = LeaseState::default();
        let slot = b(3, 0, 3_000);
        let (ch, wake) = step(&mut st, 0, Some(slot.clone()), None, &[300, 60]);
        assert_eq!(ch.len(), 2);
        assert!(matches!(ch[1], Change::Warn { threshold_s: 60, left_ms: 3_000, .. }), "{ch:?}");
        assert_eq!(wake, 1000);
        assert!(step(&mut st, 2_000, Some(slot), None, &[300, 60]).0.is_empty());
    }
}
