//! The retention policy (`storage.retention_days`): the samples of old experiments are
//! removed hourly; their records and metrics stay.

use crate::store::Store;

/// The retention policy: hourly, the samples of experiments finished more than `days` days
/// ago are removed (their records and metrics stay).
pub(super) async fn retention(store: Store, days: u32) {
    let mut every = tokio::time::interval(std::time::Duration::from_secs(3600));
    loop {
        every.tick().await;
        match store.prune(&crate::time::days_ago(days)).await {
            Ok(p) if p.experiments > 0 => tracing::info!(
                experiments = p.experiments,
                samples = p.samples,
                bytes = p.bytes,
                days,
                "retention: removed the samples of old experiments"
            ),
            Ok(_) => {}
            Err(e) => tracing::warn!(error = %e, "retention: prune failed; will retry in an hour"),
        }
    }
}
