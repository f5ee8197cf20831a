//! `/api/v1/auth/*`: the browser's login (a session cookie), logout, who am I, the first
//! start's one-time login link; and `GET /api/v1/audit` for admins.

use axum::extract::State;
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::access::{from, require_admin};
use super::client::Client;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::ApiJson;
use crate::auth::accounts::{AuditRow, SESSION_HOURS};
use crate::auth::{Principal, Role};
use crate::http::authn::{session_cookie, COOKIE};
use crate::state::AppState;

/// `POST /api/v1/auth/login`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LoginDto {
    #[schema(min_length = 1, max_length = 64)]
    pub username: String,
    /// At most 1024 characters.
    #[schema(max_length = 1024)]
    pub password: String,
}

/// The caller.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct MeDto {
    pub name: String,
    pub role: Role,
    /// What this credential may do.
    pub scopes: Vec<String>,
    /// "token" or "session".
    pub via: String,
    /// The user came in by a one-time link and must choose a password
    /// (`PUT /api/v1/auth/password`); the dashboard asks for one first.
    #[serde(default)]
    pub must_set_password: bool,
}

impl From<&Principal> for MeDto {
    fn from(p: &Principal) -> Self {
        Self {
            name: p.name.clone(),
            role: p.role,
            // What acts for this caller: a student's session holds the admin scope, which
            // acts only for admins, so it is not listed.
            scopes: crate::auth::principal::ALL_SCOPES
                .iter()
                .filter(|s| p.may(**s))
                .map(|s| s.as_str().to_string())
                .collect(),
            via: if p.by_cookie { "session" } else { "token" }.into(),
            must_set_password: false,
        }
    }
}

pub(super) fn set_cookie(client: &Client, value: &str, max_age: i64) -> String {
    // Secure when the gateway is reached through TLS (a trusted proxy says so, in any case:
    // the same rule as HSTS).
    let tls = client.tls;
    format!("{COOKIE}={value}; Path=/; HttpOnly; SameSite=Lax; Max-Age={max_age}{}", if tls { "; Secure" } else { "" })
}

/// Logs in with a password; answers with a session cookie (HttpOnly, SameSite=Lax).
#[utoipa::path(post, path = "/api/v1/auth/login", tag = "auth", request_body = LoginDto,
    responses((status = 200, body = MeDto, description = "Logged in; the session cookie is set",
            headers(("set-cookie" = String, description = "rgw_session, HttpOnly, SameSite=Lax"))),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 401, body = Problem, content_type = "application/problem+json", description = "Wrong name or password"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is missing"),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "Too many wrong passwords for the account or from the address",
            headers(("retry-after" = u64, description = "Seconds to wait")))))]
pub async fn login(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    ApiJson(l): ApiJson<LoginDto>,
) -> ApiResult<Response> {
    let from = client.addr();
    if !state.config.password_login {
        let how = state.sso.as_ref().map(|s| s.config.name.clone()).unwrap_or_default();
        return Err(ApiError::Forbidden(format!(
            "password login is turned off here; sign in with {how} (GET /api/v1/auth/sso/login)"
        )));
    }
    // Bounded before anything is counted, hashed or written (the audit log keeps the name).
    let n = l.username.chars().count();
    if !(1..=64).contains(&n) {
        return Err(ApiError::invalid("username", format!("must be 1-64 characters, got {n}")));
    }
    let max = crate::auth::accounts::MAX_PASSWORD_CHARS;
    let n = l.password.chars().count();
    if n > max {
        return Err(ApiError::invalid("password", format!("must be at most {max} characters, got {n}")));
    }
    if let Err(wait) = state.logins.begin(&l.username, from.as_deref()) {
        return Err(ApiError::TooMany {
            detail: format!(
                "too many wrong passwords for this account or from this address; try again in {wait} s \
                 (API tokens are not affected)"
            ),
            retry_after_s: wait,
        });
    }
    match state.accounts.login(&l.username, &l.password).await {
        Ok((cookie, p)) => {
            // A new session id at every login; the one the browser came with ends (no fixation).
            if let Some(old) = session_cookie(&headers) {
                state.accounts.logout(&old).await?;
            }
            state.logins.succeeded(&l.username, from.as_deref());
            state.accounts.audit(&p.name, "login", None, from.as_deref(), None).await;
            let c = set_cookie(&client, &cookie, SESSION_HOURS * 3600);
            Ok(([(header::SET_COOKIE, c)], Json(MeDto::from(&p))).into_response())
        }
        Err(e) => {
            state.accounts.audit(&l.username, "login-failed", None, from.as_deref(), None).await;
            Err(e.into())
        }
    }
}

/// Ends the browser session.
#[utoipa::path(post, path = "/api/v1/auth/logout", tag = "auth",
    responses((status = 204, description = "Logged out; the cookie is cleared"),
        (status = 401, body = Problem, content_type = "application/problem+json", description = "Not logged in")))]
pub async fn logout(
    State(state): State<AppState>,
    headers: HeaderMap,
    Extension(client): Extension<Client>,
    Extension(p): Extension<Principal>,
) -> ApiResult<Response> {
    if let Some(c) = session_cookie(&headers) {
        state.accounts.logout(&c).await?;
    }
    state.accounts.audit(&p.name, "logout", None, from(&p).as_deref(), None).await;
    Ok((StatusCode::NO_CONTENT, [(header::SET_COOKIE, set_cookie(&client, "", 0))]).into_response())
}

/// Who the credential stands for.
#[utoipa::path(get, path = "/api/v1/auth/me", tag = "auth",
    responses((status = 200, body = MeDto, description = "The caller"),
        (status = 401, body = Problem, content_type = "application/problem+json", description = "No or a bad credential")))]
pub async fn me(State(state): State<AppState>, Extension(p): Extension<Principal>) -> ApiResult<Json<MeDto>> {
    let must_set_password = state.accounts.must_set_password(p.user_id).await?;
    Ok(Json(MeDto { must_set_password, ..MeDto::from(&p) }))
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct OnceQuery {
    /// The code of the link (printed at the first start, by `user reset` or an import).
    pub code: String,
}

/// A one-time login link (the first start's, a reset's, a roster's): sets a session cookie
/// and goes to the dashboard, which asks for a new password when one is due.
#[utoipa::path(get, path = "/api/v1/auth/once", tag = "auth", params(OnceQuery),
    responses((status = 303, description = "Logged in; to the dashboard (/)"),
        (status = 401, body = Problem, content_type = "application/problem+json", description = "Used already or expired"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "No code")))]
pub async fn once(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    super::extract::ApiQuery(q): super::extract::ApiQuery<OnceQuery>,
) -> ApiResult<Response> {
    let (cookie, p) = state.accounts.redeem_once(&q.code).await?;
    state.accounts.audit(&p.name, "login-once", None, client.addr().as_deref(), None).await;
    let c = set_cookie(&client, &cookie, SESSION_HOURS * 3600);
    Ok((StatusCode::SEE_OTHER, [(header::SET_COOKIE, c), (header::LOCATION, "/".to_string())]).into_response())
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct AuditQuery {
    /// Newest entries, 1-1000 [default: 100].
    #[param(minimum = 1, maximum = 1000)]
    pub limit: Option<u32>,
}

/// The audit log (admins): every state change, newest first.
#[utoipa::path(get, path = "/api/v1/audit", tag = "auth", params(AuditQuery),
    responses((status = 200, body = Vec<AuditRow>, description = "Newest first"),
        (status = 401, body = Problem, content_type = "application/problem+json", description = "No or a bad credential"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not an admin"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn audit(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    super::extract::ApiQuery(q): super::extract::ApiQuery<AuditQuery>,
) -> ApiResult<Json<Vec<AuditRow>>> {
    require_admin(&p)?;
    let limit = q.limit.unwrap_or(100);
    if !(1..=1000).contains(&limit) {
        return Err(ApiError::invalid("limit", format!("must be in [1, 1000], got {limit}")));
    }
    Ok(Json(state.accounts.audit_log(limit).await?))
}
