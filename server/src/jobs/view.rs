//! An experiment as clients see it ([`ExperimentView`]): the stored row with its JSON
//! columns decoded, plus the live figures (progress, queue position, ETA) of a job that is
//! still queued or running. HTTP and the Zenoh queryable both answer with this one view.

use std::sync::atomic::Ordering;

use super::error::JobResult;
use super::scheduler::Jobs;
use crate::auth::Principal;
use crate::domain::ExperimentId;
use crate::dto::{ExperimentView, LinksDto, Status, StatusChangeDto};
use crate::store::rows::column;
use crate::store::{ExperimentRow, Viewed};

impl Jobs {
    /// Whether `who` may read stored experiment `id` of `owner`, by the one visibility rule
    /// ([`Principal::sees`]); the shares are looked up only when the rule needs them.
    pub async fn may_see(&self, who: &Principal, owner: &str, id: ExperimentId) -> JobResult<bool> {
        let shared = !who.owns_or_staff(owner) && self.store().shared_with(id, &who.name).await?;
        Ok(who.sees(owner, shared))
    }

    /// The API's view of a stored experiment.
    pub async fn view(&self, row: ExperimentRow) -> JobResult<ExperimentView> {
        let history = self.store().history(row.id).await?;
        let shared_with = self.store().shares(row.id).await?;
        self.view_of(Viewed { row, history, shared_with })
    }

    /// Record `id`'s view, read in one go; `None` if there is no such record.
    pub async fn view_id(&self, id: ExperimentId) -> JobResult<Option<ExperimentView>> {
        self.store().get_viewed(id).await?.map(|v| self.view_of(v)).transpose()
    }

    fn view_of(&self, Viewed { row, history, shared_with }: Viewed) -> JobResult<ExperimentView> {
        let live = self.handle(row.id);
        let progress = match (&live, row.status) {
            (_, Status::Succeeded) => 1.0,
            (Some(h), _) => h.progress.load(Ordering::Relaxed) as f64 / h.ticks.max(1) as f64,
            (None, _) => row.sample_count as f64 / row.ticks.max(1) as f64,
        };
        let metrics = row.metrics.as_deref().map(|m| column(&row, "metrics", m)).transpose()?;
        let timing = row.timing.as_deref().map(|t| column(&row, "timing", t)).transpose()?;
        let twin = row.twin.as_deref().map(|t| column(&row, "digital twin", t)).transpose()?;
        Ok(ExperimentView {
            id: row.id,
            rig: row.rig.clone(),
            owner: row.owner.clone(),
            status: row.status,
            progress: progress.min(1.0),
            queue_position: self.position(row.id),
            eta_s: self.eta(row.id),
            created_at: row.created_at.clone(),
            started_at: row.started_at.clone(),
            finished_at: row.finished_at.clone(),
            request: column(&row, "request", &row.request)?,
            derived: column(&row, "derived gains", &row.derived)?,
            stability: column(&row, "stability verdict", &row.stability)?,
            metrics,
            timing,
            error: row.error.clone(),
            sample_count: row.sample_count,
            twin,
            samples_pruned_at: row.samples_pruned_at.clone(),
            status_history: history
                .into_iter()
                .map(|(status, at, detail)| StatusChangeDto { status, at, detail })
                .collect(),
            shared_with,
            digest: row.digest.clone(),
            model_version: row.model_version.clone(),
            links: LinksDto::new(row.id),
        })
    }
}
