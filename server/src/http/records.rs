//! What the experiment routes and the fleet's owner side share (`http/experiments.rs`,
//! `http/fleet.rs`): loading a record, a submission by a caller, a record as a caller may
//! see it (with the long-poll). No route here: a leaf below both.

use std::time::Duration;

use super::access::require_visible;
use super::error::{ApiError, ApiResult};
use crate::auth::Principal;
use crate::domain::ExperimentId;
use crate::dto::{AcceptedDto, ExperimentRequest, ExperimentView, LinksDto, Status};
use crate::state::AppState;
use crate::store::ExperimentRow;

/// A stored record, or 404.
pub(crate) async fn load(state: &AppState, id: ExperimentId) -> ApiResult<ExperimentRow> {
    state.jobs.store().get(id).await?.ok_or_else(|| ApiError::NotFound(format!("no experiment {id}")))
}

/// Record `id`'s view now.
pub(crate) async fn view(state: &AppState, id: ExperimentId) -> ApiResult<ExperimentView> {
    state.jobs.view_id(id).await?.ok_or_else(|| ApiError::NotFound(format!("no experiment {id}")))
}

/// A submission by `p` (from HTTP, or forwarded by another gateway of the fleet).
pub(crate) async fn submit_as(
    state: &AppState,
    p: &Principal,
    lease_epoch: Option<u64>,
    from: Option<String>,
    mut req: ExperimentRequest,
) -> ApiResult<AcceptedDto> {
    // Students submit as themselves; instructors may name another owner.
    match &req.owner {
        Some(o) if *o != p.name && !p.role.staff() => {
            return Err(ApiError::Forbidden(format!(
                "owner: students submit as themselves ({:?}); leave owner out",
                p.name
            )))
        }
        Some(_) => {}
        None => req.owner = Some(p.name.clone()),
    }
    crate::workflow::identify::resolve(state.jobs.store(), &mut req.plant, p).await?;
    let target = format!("experiment {} on {}", crate::store::audit::NEW_ID, req.rig);
    let audit = state.accounts.audit_entry(&p.name, "experiment.submit", Some(&target), from.as_deref(), None);
    let a = state.jobs.submit_noted(req, p, lease_epoch, None, Some(audit)).await?;
    let id = a.id;
    Ok(AcceptedDto {
        id,
        status: Status::Queued,
        queue_position: a.queue_position,
        eta_s: state.jobs.eta(id),
        lease_epoch: a.lease_epoch,
        links: LinksDto::new(id),
        stability: a.stability,
        derived: a.derived,
        continues: None,
    })
}

/// Record `id` as `p` may see it; with `wait`, once it has ended or `wait` seconds passed.
pub(crate) async fn record_for(
    state: &AppState,
    p: &Principal,
    id: ExperimentId,
    wait: Option<f64>,
) -> ApiResult<ExperimentView> {
    let row = load(state, id).await?;
    require_visible(state, p, &row.owner, id).await?;
    if let Some(w) = wait {
        check_wait(w)?;
        if !row.status.is_terminal() {
            return ended(state, id, w).await;
        }
    }
    Ok(state.jobs.view(row).await?)
}

/// A long-poll's `wait`: seconds in [0, 60].
pub(crate) fn check_wait(w: f64) -> ApiResult<()> {
    if !(0.0..=60.0).contains(&w) {
        return Err(ApiError::invalid("wait", format!("must be a number of seconds in [0, 60], got {w}")));
    }
    Ok(())
}

/// Record `id`'s view once it has ended, `wait` seconds passed or the gateway shuts down,
/// whichever is first. For a record the caller may see.
pub(crate) async fn ended(state: &AppState, id: ExperimentId, wait: f64) -> ApiResult<ExperimentView> {
    if let Some(h) = state.jobs.handle(id) {
        let mut rx = h.status.subscribe();
        let mut closing = state.jobs.closing();
        let _waiting = state.jobs.long_poll();
        tokio::select! {
            _ = tokio::time::timeout(Duration::from_secs_f64(wait), rx.wait_for(|s| s.is_terminal())) => {}
            _ = closing.wait_for(|c| *c) => {}
        }
    }
    view(state, id).await
}
