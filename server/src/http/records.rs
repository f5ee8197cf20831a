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
    Ok(state.jobs.view(load(state, id).await?).await?)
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
    let rig = req.rig.clone();
    let a = state.jobs.submit(req, p, lease_epoch).await?;
    let id = a.id;
    state
        .accounts
        .audit(&p.name, "experiment.submit", Some(&format!("experiment {id} on {rig}")), from.as_deref(), None)
        .await;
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
        if !(0.0..=60.0).contains(&w) {
            return Err(ApiError::invalid("wait", format!("must be a number of seconds in [0, 60], got {w}")));
        }
        if !row.status.is_terminal() {
            if let Some(h) = state.jobs.handle(id) {
                let mut rx = h.status.subscribe();
                let mut closing = state.jobs.closing();
                let _waiting = state.jobs.long_poll();
                tokio::select! {
                    _ = tokio::time::timeout(Duration::from_secs_f64(w), rx.wait_for(|s| s.is_terminal())) => {}
                    _ = closing.wait_for(|c| *c) => {}
                }
            }
            return view(state, id).await;
        }
    }
    Ok(state.jobs.view(row).await?)
}
