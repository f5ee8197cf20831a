//! Who may do what, in one place: each handler asks here with the caller it was given by the
//! authentication middleware. A refusal is 403 naming what is missing.

use axum::http::HeaderMap;

use super::error::ApiError;
use crate::auth::{Principal, Role, Scope};
use crate::domain::ExperimentId;
use crate::state::AppState;

/// The credential must carry scope `s`.
pub fn require(p: &Principal, s: Scope) -> Result<(), ApiError> {
    if p.may(s) {
        return Ok(());
    }
    Err(ApiError::Forbidden(format!(
        "this needs the {} scope, which this credential of {:?} does not have",
        s.as_str(),
        p.name
    )))
}

/// Instructors and admins only.
pub fn require_staff(p: &Principal) -> Result<(), ApiError> {
    if p.role.staff() {
        return Ok(());
    }
    Err(ApiError::Forbidden(format!("only instructors and admins may do this; {:?} is a {}", p.name, p.role.as_str())))
}

/// Admins with the admin scope only.
pub fn require_admin(p: &Principal) -> Result<(), ApiError> {
    if p.role == Role::Admin && p.may(Scope::Admin) {
        return Ok(());
    }
    Err(ApiError::Forbidden("only an admin's credential with the admin scope may do this".into()))
}

/// Students see and act on their own experiments only.
pub fn require_owner(p: &Principal, owner: &str, id: ExperimentId) -> Result<(), ApiError> {
    if p.owns_or_staff(owner) {
        return Ok(());
    }
    Err(ApiError::Forbidden(format!(
        "experiment {id} belongs to another user; students see their own experiments only"
    )))
}

/// Students see their own experiments and those shared with them.
pub async fn require_visible(state: &AppState, p: &Principal, owner: &str, id: ExperimentId) -> Result<(), ApiError> {
    if state.jobs.may_see(p, owner, id).await? {
        return Ok(());
    }
    Err(ApiError::Forbidden(format!(
        "experiment {id} belongs to another user and is not shared with {:?}; students see their own experiments \
         and those shared with them",
        p.name
    )))
}

/// The `Lease-Epoch` header a client sends with a rig command (see `GET /api/v1/rigs`).
pub fn lease_epoch(h: &HeaderMap) -> Result<Option<u64>, ApiError> {
    match h.get("lease-epoch") {
        None => Ok(None),
        Some(v) => v.to_str().ok().and_then(|v| v.trim().parse::<u64>().ok()).map(Some).ok_or_else(|| {
            ApiError::invalid("Lease-Epoch", "must be the non-negative integer epoch from GET /api/v1/rigs")
        }),
    }
}

/// Where the caller is, for the audit log: the client address `http::client` resolved (a
/// trusted proxy's `X-Forwarded-For`, else the peer), never a raw header.
pub fn from(p: &Principal) -> Option<String> {
    p.from.clone()
}
