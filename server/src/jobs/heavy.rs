//! Heavy work on a caller's behalf that is not an experiment: the analyses (stability,
//! FRF, trajectory, tune, identify), a stored record's FRF and a replay. Each can take
//! seconds of CPU and a whole record in memory, so they are bounded like submissions:
//!
//! * at most `workers` run at once, gateway-wide (a caller waits up to [`WAIT`] for a
//!   place, then gets 503);
//! * a student runs one at a time (429 while another of theirs runs);
//! * a student runs at most `quotas.analyses_per_hour` an hour (429 with `Retry-After`).
//!
//! Staff are bound by the gateway-wide cap only. The work itself runs off the async runtime
//! (`spawn_blocking` in the handlers).

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::error::{JobError, JobResult};
use crate::auth::Principal;

/// How long a caller waits for a place among the running analyses.
pub const WAIT: Duration = Duration::from_secs(5);
const HOUR: Duration = Duration::from_secs(3600);

/// The gate every heavy route passes.
#[derive(Debug)]
pub struct Heavy {
    places: Arc<tokio::sync::Semaphore>,
    total: usize,
    per_hour: Option<u64>,
    /// Per student: running now, and the starts of the last hour.
    users: Mutex<HashMap<String, (u32, VecDeque<Instant>)>>,
}

/// A running analysis's place; given back when dropped.
#[derive(Debug)]
pub struct HeavyPlace<'a> {
    _place: tokio::sync::OwnedSemaphorePermit,
    _user: UserSlot<'a>,
}

/// A student's one running analysis, counted while it lives.
#[derive(Debug)]
struct UserSlot<'a>(Option<(&'a Heavy, String)>);

impl Drop for UserSlot<'_> {
    fn drop(&mut self) {
        if let Some((h, name)) = self.0.take() {
            if let Some(u) = h.users.lock().expect("heavy lock").get_mut(&name) {
                u.0 = u.0.saturating_sub(1);
            }
        }
    }
}

impl Heavy {
    pub fn new(places: usize, per_hour: Option<u64>) -> Self {
        Self {
            places: Arc::new(tokio::sync::Semaphore::new(places.max(1))),
            total: places.max(1),
            per_hour,
            users: Mutex::new(HashMap::new()),
        }
    }

    /// Analyses running now.
    pub fn running(&self) -> usize {
        self.total.saturating_sub(self.places.available_permits())
    }

    /// A place for `who`'s analysis `what`, or why not.
    pub async fn enter(&self, who: &Principal, what: &str) -> JobResult<HeavyPlace<'_>> {
        let user = if who.role.staff() {
            None
        } else {
            let now = Instant::now();
            let mut users = self.users.lock().expect("heavy lock");
            if users.len() > 10_000 {
                users.retain(|_, (n, starts)| *n > 0 || starts.back().is_some_and(|t| now.duration_since(*t) < HOUR));
            }
            let (running, starts) = users.entry(who.name.clone()).or_default();
            while starts.front().is_some_and(|t| now.duration_since(*t) >= HOUR) {
                starts.pop_front();
            }
            if *running > 0 {
                return Err(JobError::TooMany {
                    detail: format!("{:?} has an analysis running; a student runs one at a time ({what})", who.name),
                    retry_after_s: 1,
                });
            }
            if let Some(max) = self.per_hour.filter(|m| starts.len() as u64 >= *m) {
                let wait = starts.front().map_or(60, |t| (HOUR - now.duration_since(*t)).as_secs().max(1));
                return Err(JobError::TooMany {
                    detail: format!(
                        "quota: {:?} ran {max} analyses in the last hour, the most a student may; the next is \
                         taken in {wait} s (quotas.analyses_per_hour)",
                        who.name
                    ),
                    retry_after_s: wait,
                });
            }
            *running += 1;
            starts.push_back(now);
            Some((self, who.name.clone()))
        };
        // Counted from here: a refusal below gives the student's place back (the drop).
        let user = UserSlot(user);
        let place = tokio::time::timeout(WAIT, self.places.clone().acquire_owned())
            .await
            .map_err(|_| JobError::Busy(format!("every analysis place is taken; try {what} again in a few seconds")))?
            .map_err(|_| JobError::ShuttingDown)?;
        Ok(HeavyPlace { _place: place, _user: user })
    }
}
