//! The lease loop: follows the bookings, hands each rig's lease over at a slot's start and
//! end (bumping the epoch, stopping what no longer belongs on the arm), and warns the holder
//! before the end. The pure rule is `lease::step`; this is its clock and its effects.

use std::sync::atomic::Ordering;
use std::sync::Arc;

use super::lease::{self, Change, Stamp};
use super::scheduler::{JobHandle, Jobs, BOOKING_ENDED, BOOKING_STARTED};
use crate::live::wire::EventFrame;
use crate::time::rfc3339;

impl Jobs {
    /// Follows the bookings: hands each rig's lease over at a slot's start and end (bumping
    /// the epoch, stopping what no longer belongs on the arm), and warns the holder before
    /// the end. Wakes at the next boundary, when bookings change, and at least every second.
    pub(super) async fn lease_loop(self: Arc<Self>) {
        let rigs: Vec<String> = self.leases.rigs().cloned().collect();
        loop {
            let mut wake = self.leases.now_ms() + 1000;
            for rig in &rigs {
                match self.lease_step(rig).await {
                    Ok(w) => wake = wake.min(w),
                    Err(e) => tracing::warn!(rig = %rig, error = %e, "lease: bookings unreadable; retrying"),
                }
            }
            let ms = (wake - self.leases.now_ms()).clamp(1, 1000) as u64;
            tokio::select! {
                _ = tokio::time::sleep(std::time::Duration::from_millis(ms)) => {}
                _ = self.leases.changed.notified() => {}
            }
        }
    }

    async fn lease_step(&self, rig: &str) -> Result<i64, crate::booking::BookingError> {
        let now = self.leases.now_ms();
        let (cur, next) = self.leases.bookings.current_and_next(rig, now).await?;
        let warn = self.leases.policy.warn_before_s.clone();
        let mut st = self.leases.get(rig);
        let (changes, wake) = lease::step(&mut st, now, cur, next, &warn);
        let new_epoch = match changes.iter().any(|c| matches!(c, Change::Holder { .. })) {
            true => Some(self.leases.bookings.bump_epoch(rig).await?),
            false => None,
        };
        let running = {
            let Some(mut l) = self.leases.dispatch(rig) else { return Ok(wake) };
            if let Some(e) = new_epoch {
                st.epoch = e;
            }
            *l = st.clone();
            self.rigs[rig].current()
        };
        for c in changes {
            match c {
                Change::Holder { old, new } => {
                    if let Some(h) = running.and_then(|id| self.handle(id)) {
                        self.stop_for_lease(&h, &st);
                    }
                    let mut e = EventFrame::new(rig, "lease", None);
                    e.detail = serde_json::json!({
                        "epoch": st.epoch,
                        "booking": new.as_ref().map(|b| b.id),
                        "kind": new.as_ref().map(|b| b.kind),
                        "ends_at": new.as_ref().map(|b| rfc3339(b.end_ms)),
                        "previous_booking": old.as_ref().map(|b| b.id),
                    });
                    self.bus.event(e);
                    tracing::info!(rig, epoch = st.epoch, booking = ?new.as_ref().map(|b| b.id), "lease changed hands");
                    self.rigs[rig].wake();
                }
                Change::Warn { booking, threshold_s, left_ms } => {
                    let mut e = EventFrame::new(rig, "booking-ending", None);
                    let extendable = st.next.as_ref().is_none_or(|n| n.start_ms > booking.end_ms);
                    e.detail = serde_json::json!({
                        "booking": booking.id,
                        "ends_at": rfc3339(booking.end_ms),
                        "seconds_left": (left_ms as f64 / 1000.0).round(),
                        "warning_s": threshold_s,
                        "extendable": extendable,
                        "epoch": st.epoch,
                    });
                    self.bus.event_for(e, Some(&booking.holder));
                }
            }
        }
        Ok(wake)
    }

    /// Stops the run on the arm when the new lease does not cover it.
    fn stop_for_lease(&self, h: &JobHandle, st: &lease::LeaseState) {
        let Some(stamp) = h.stamp else { return };
        let cause = match stamp {
            Stamp::Slot(e) if e != st.epoch => BOOKING_ENDED,
            Stamp::WalkUp if st.holder.is_some() => BOOKING_STARTED,
            _ => return,
        };
        *h.stop_cause.lock().expect("cause lock") = Some(cause);
        h.cancel.store(true, Ordering::Release);
        let _ = self.rigs[&h.rig].abort(h.id);
        tracing::info!(id = h.id.0, rig = %h.rig, cause, "stopping a run its lease no longer covers");
    }
}
