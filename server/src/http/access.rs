//! Who may do what, in one place: each handler asks here with the caller it was given by the
//! authentication middleware. A refusal is 403 naming what is missing.

use axum::extract::{MatchedPath, Request};
use axum::http::{HeaderMap, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use crate::auth::{Principal, Role, Scope};
use crate::domain::ExperimentId;
use crate::state::AppState;

/// What a route needs of its caller's credential, besides being authenticated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Any credential (who am I, log out).
    Credential,
    /// This scope (and the handler's own rules: ownership, staff, the lease).
    Scope(Scope),
}

/// Every route of the API and the scope it needs: reading stored things (a record's FRF
/// too) is `experiments:read`; anything that computes or changes on the caller's behalf
/// `experiments:write`; bookings and the rig `rigs:control`; the gateway's operation
/// `ops:read`; the audit log `admin`. E-stop needs only to see the rig (`experiments:read`):
/// stopping the arm never waits for a role, and it is rate-limited and audited. The routes
/// anyone may call (health, the document, login, the one-time link, the calendar by key)
/// are not here: authentication lets them through before. A route missing from this table
/// is refused (403) and fails the unit test that holds it against the OpenAPI document.
pub const ROUTES: &[(&str, &str, Need)] = {
    use Need::{Credential as C, Scope as S};
    use Scope::*;
    &[
        ("GET", "/api/v1/auth/me", C),
        ("POST", "/api/v1/auth/logout", C),
        ("GET", "/api/v1/audit", S(Admin)),
        ("PUT", "/api/v1/auth/password", C),
        ("GET", "/api/v1/users", S(ExperimentsRead)),
        ("POST", "/api/v1/users", S(Admin)),
        ("PATCH", "/api/v1/users/{name}", S(Admin)),
        ("DELETE", "/api/v1/users/{name}", S(Admin)),
        ("POST", "/api/v1/users/{name}/reset", S(Admin)),
        ("GET", "/metrics", S(OpsRead)),
        ("GET", "/api/v1/storage", S(OpsRead)),
        ("GET", "/api/v1/ws", S(ExperimentsRead)),
        ("GET", "/api/v1/foxglove", S(ExperimentsRead)),
        ("POST", "/api/v1/zenoh/capabilities", S(ExperimentsRead)),
        ("GET", "/api/v1/model", S(ExperimentsRead)),
        ("GET", "/api/v1/models/{id}", S(ExperimentsRead)),
        ("POST", "/api/v1/analysis/stability", S(ExperimentsWrite)),
        ("POST", "/api/v1/analysis/frf", S(ExperimentsWrite)),
        ("POST", "/api/v1/analysis/trajectory", S(ExperimentsWrite)),
        ("POST", "/api/v1/analysis/tune", S(ExperimentsWrite)),
        ("POST", "/api/v1/analysis/identify", S(ExperimentsWrite)),
        ("POST", "/api/v1/analysis/identification-design", S(ExperimentsWrite)),
        ("GET", "/api/v1/experiments", S(ExperimentsRead)),
        ("POST", "/api/v1/experiments", S(ExperimentsWrite)),
        ("GET", "/api/v1/experiments/{id}", S(ExperimentsRead)),
        ("DELETE", "/api/v1/experiments/{id}", S(ExperimentsWrite)),
        ("POST", "/api/v1/experiments/{id}/cancel", S(ExperimentsWrite)),
        ("GET", "/api/v1/experiments/{id}/samples", S(ExperimentsRead)),
        ("GET", "/api/v1/experiments/{id}/frf", S(ExperimentsRead)),
        ("POST", "/api/v1/experiments/{id}/replay", S(ExperimentsWrite)),
        ("POST", "/api/v1/experiments/{id}/twin", S(ExperimentsWrite)),
        ("POST", "/api/v1/experiments/{id}/shares", S(ExperimentsWrite)),
        ("DELETE", "/api/v1/experiments/{id}/shares/{user}", S(ExperimentsWrite)),
        ("GET", "/api/v1/bookings", S(ExperimentsRead)),
        ("POST", "/api/v1/bookings", S(RigsControl)),
        ("GET", "/api/v1/bookings/{id}", S(ExperimentsRead)),
        ("DELETE", "/api/v1/bookings/{id}", S(RigsControl)),
        ("POST", "/api/v1/bookings/{id}/extend", S(RigsControl)),
        ("GET", "/api/v1/bookings/{id}/samples", S(ExperimentsRead)),
        ("GET", "/api/v1/calendar.ics", S(ExperimentsRead)),
        ("POST", "/api/v1/auth/calendar-key", S(RigsControl)),
        ("GET", "/api/v1/rigs", S(ExperimentsRead)),
        ("POST", "/api/v1/rigs/{id}/estop", S(ExperimentsRead)),
        ("POST", "/api/v1/rigs/{id}/clear-fault", S(RigsControl)),
        ("PUT", "/api/v1/rigs/{id}/payload", S(RigsControl)),
        ("GET", "/api/v1/rigs/{id}/camera", S(ExperimentsRead)),
        ("GET", "/api/v1/rigs/{id}/camera/frame", S(ExperimentsRead)),
        ("GET", "/api/v1/experiments/{id}/video", S(ExperimentsRead)),
        ("GET", "/api/v1/experiments/{id}/video/{n}", S(ExperimentsRead)),
        ("GET", "/api/v1/courses", S(ExperimentsRead)),
        ("POST", "/api/v1/courses", S(ExperimentsWrite)),
        ("GET", "/api/v1/courses/{id}", S(ExperimentsRead)),
        ("GET", "/api/v1/courses/{id}/members", S(ExperimentsRead)),
        ("PUT", "/api/v1/courses/{id}/members/{name}", S(ExperimentsWrite)),
        ("DELETE", "/api/v1/courses/{id}/members/{name}", S(ExperimentsWrite)),
        ("POST", "/api/v1/courses/{id}/roster/sync", S(ExperimentsWrite)),
        ("POST", "/api/v1/courses/{id}/assignments", S(ExperimentsWrite)),
        ("GET", "/api/v1/assignments/{id}", S(ExperimentsRead)),
        ("POST", "/api/v1/assignments/{id}/runs", S(ExperimentsWrite)),
        ("GET", "/api/v1/assignments/{id}/scores", S(ExperimentsRead)),
        ("GET", "/api/v1/lti/tool", C),
        ("GET", "/api/v1/lti/deep-links/{id}", S(ExperimentsWrite)),
        ("POST", "/api/v1/lti/deep-links/{id}", S(ExperimentsWrite)),
        ("GET", "/api/v1/lti/platforms", S(Admin)),
        ("POST", "/api/v1/lti/platforms", S(Admin)),
        ("DELETE", "/api/v1/lti/platforms/{id}", S(Admin)),
    ]
};

/// What `method path` needs (a route template, as the router matched it).
pub fn need(method: &Method, path: &str) -> Option<Need> {
    let m = if *method == Method::HEAD { "GET" } else { method.as_str() };
    ROUTES.iter().find(|(rm, rp, _)| *rm == m && *rp == path).map(|r| r.2)
}

/// The middleware (inside authentication): an authenticated request's route must be in
/// [`ROUTES`] and its credential carry what the route needs.
pub async fn scoped(req: Request, next: Next) -> Response {
    let Some(p) = req.extensions().get::<Principal>() else { return next.run(req).await };
    let path = req.extensions().get::<MatchedPath>().map(|m| m.as_str().to_string());
    let api = req.uri().path().starts_with("/api/") || req.uri().path() == "/metrics";
    match path.as_deref().and_then(|path| need(req.method(), path)) {
        Some(Need::Credential) => {}
        Some(Need::Scope(s)) => {
            if let Err(e) = require(p, s) {
                return e.into_response();
            }
        }
        // An unmatched path is the fallback's 404, a method the route does not take the
        // router's 405; a matched route that is not in the table is refused.
        None if api && path.as_deref().is_some_and(|p| !ROUTES.iter().any(|r| r.1 == p)) => {
            return ApiError::Forbidden("this route names no scope; it is refused until it does".into()).into_response()
        }
        None => {}
    }
    next.run(req).await
}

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
