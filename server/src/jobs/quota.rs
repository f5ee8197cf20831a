//! Per-user submission quotas (TOML `[quotas]`): how many experiments a student may have
//! queued or running at once, and submit in an hour. Past either, a submission is refused
//! with 429 and a `Retry-After` that says when it would be taken. Instructors and admins are
//! not bound (they run the class's CI pipelines); the defaults keep one student's script
//! from filling the rig's queue for everyone.

use super::error::{JobError, JobResult};
use crate::config::Quotas;
use crate::store::Store;

/// Refuses a submission by `owner`, who has `live` jobs queued or running, past `q`.
pub async fn check(q: &Quotas, store: &Store, owner: &str, live: u64) -> JobResult<()> {
    if let Some(max) = q.max_live_jobs {
        if live >= max {
            return Err(JobError::TooMany {
                detail: format!(
                    "quota: {owner:?} has {live} experiments queued or running, the most a student may have at once \
                     ({max}); wait for one to end (quotas.max_live_jobs)"
                ),
                retry_after_s: 5,
            });
        }
    }
    if let Some(max) = q.jobs_per_hour {
        let since = crate::time::hours_ago(1);
        let (n, oldest) = store.submissions_since(owner, &since).await?;
        if n >= max {
            let retry = oldest
                .and_then(|o| o.parse::<jiff::Timestamp>().ok())
                .map(|o| {
                    let free = o + jiff::SignedDuration::from_hours(1);
                    (free.as_second() - jiff::Timestamp::now().as_second()).max(1) as u64
                })
                .unwrap_or(60);
            return Err(JobError::TooMany {
                detail: format!(
                    "quota: {owner:?} submitted {n} experiments in the last hour, the most a student may ({max}); \
                     the next is taken in {retry} s (quotas.jobs_per_hour)"
                ),
                retry_after_s: retry,
            });
        }
    }
    Ok(())
}
