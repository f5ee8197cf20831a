//! `/api/v1/users`: the class list for staff, and for admins the accounts' life (add with a
//! one-time link, reset, disable and enable, remove with the records kept); and `PUT
//! /api/v1/auth/password`, a user's own password. The same operations as `rig-gateway user
//! ...` (`auth/lifecycle.rs`). Links start with `public_url` when the config has one.

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::access::{from, require_admin, require_staff};
use super::client::Client;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiJson, ApiQuery};
use crate::auth::lifecycle::{Heir, Removed};
use crate::auth::{Principal, Role};
use crate::state::AppState;

/// A user, as staff see the class.
#[derive(Debug, Serialize, ToSchema)]
pub struct UserDto {
    pub name: String,
    pub role: Role,
    /// "active", "invited" (a one-time link not used yet) or "disabled".
    pub state: String,
    pub email: Option<String>,
    /// Live API tokens.
    pub tokens: u64,
    pub created_at: String,
}

/// `POST /api/v1/users`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewUserDto {
    /// 1-64 of [A-Za-z0-9._-].
    #[schema(pattern = "^[A-Za-z0-9._-]{1,64}$")]
    pub name: String,
    pub role: Role,
    #[schema(format = Email, max_length = 254)]
    pub email: Option<String>,
}

/// A one-time login link (24 h, works once), with which its user chooses a password.
#[derive(Debug, Serialize, ToSchema)]
pub struct LoginLinkDto {
    pub name: String,
    pub login_url: String,
    pub expires_in_s: u64,
}

/// `PATCH /api/v1/users/{name}`: what to change; absent fields stay.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UserPatchDto {
    pub disabled: Option<bool>,
    /// An address, or "" to clear it.
    #[schema(max_length = 254)]
    pub email: Option<String>,
}

/// `DELETE /api/v1/users/{name}`: who keeps the records.
#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct RemoveQuery {
    /// The user who keeps the removed user's experiments, models and past bookings.
    pub records_to: Option<String>,
    /// `true`: keep them under the anonymous name `removed-ID` instead.
    pub anonymise: Option<bool>,
}

/// `PUT /api/v1/auth/password`.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PasswordDto {
    /// The present password (not needed in a session opened by a reset or roster link).
    pub current: Option<String>,
    /// 8-1024 characters.
    pub new: String,
}

/// The gateway's address as its users reach it: `public_url`, else this request's scheme
/// and `Host`.
pub fn base_url(state: &AppState, client: &Client, headers: &HeaderMap) -> String {
    if let Some(u) = &state.config.public_url {
        return u.clone();
    }
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("127.0.0.1");
    format!("{}://{host}", if client.tls { "https" } else { "http" })
}

fn link(state: &AppState, client: &Client, headers: &HeaderMap, name: &str, code: &str) -> LoginLinkDto {
    LoginLinkDto {
        name: name.to_string(),
        login_url: crate::auth::accounts::once_url(&base_url(state, client, headers), code),
        expires_in_s: (crate::auth::accounts::ONCE_HOURS * 3600) as u64,
    }
}

/// The users (staff: instructors and admins).
#[utoipa::path(get, path = "/api/v1/users", tag = "users",
    responses((status = 200, body = [UserDto]),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not staff")))]
pub async fn list(State(state): State<AppState>, Extension(p): Extension<Principal>) -> ApiResult<Json<Vec<UserDto>>> {
    require_staff(&p)?;
    let users = state.accounts.list_users().await?;
    Ok(Json(
        users
            .into_iter()
            .map(|u| UserDto {
                state: u.state().into(),
                name: u.name,
                role: u.role,
                email: u.email,
                tokens: u.tokens,
                created_at: u.created_at,
            })
            .collect(),
    ))
}

/// Add a user (admin); the answer is their one-time login link, shown once.
#[utoipa::path(post, path = "/api/v1/users", tag = "users", request_body = NewUserDto,
    responses((status = 201, body = LoginLinkDto),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not an admin"),
        (status = 409, body = Problem, content_type = "application/problem+json", description = "The name is taken"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad name or e-mail")))]
pub async fn add(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    ApiJson(u): ApiJson<NewUserDto>,
) -> ApiResult<Response> {
    require_admin(&p)?;
    let code = state.accounts.add_with_link(&u.name, u.role, u.email.as_deref()).await?;
    state.accounts.audit(&p.name, "user.add", Some(&u.name), from(&p).as_deref(), Some(u.role.as_str())).await;
    Ok((StatusCode::CREATED, Json(link(&state, &client, &headers, &u.name, &code))).into_response())
}

/// A one-time login link for a user (admin): their password and earlier links stop working.
#[utoipa::path(post, path = "/api/v1/users/{name}/reset", tag = "users", params(("name" = String, Path)),
    responses((status = 201, body = LoginLinkDto),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not an admin"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such user"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "The user is disabled")))]
pub async fn reset(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    Path(name): Path<String>,
) -> ApiResult<Response> {
    require_admin(&p)?;
    let code = state.accounts.reset_code(&name).await?;
    state.accounts.audit(&p.name, "user.reset", Some(&name), from(&p).as_deref(), None).await;
    Ok((StatusCode::CREATED, Json(link(&state, &client, &headers, &name, &code))).into_response())
}

/// Disable or enable a user, or set their e-mail (admin).
#[utoipa::path(patch, path = "/api/v1/users/{name}", tag = "users", params(("name" = String, Path)),
    request_body = UserPatchDto,
    responses((status = 204, description = "Changed"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not an admin"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such user"),
        (status = 422, body = Problem, content_type = "application/problem+json",
            description = "A bad e-mail, or disabling your own account")))]
pub async fn patch(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(name): Path<String>,
    ApiJson(u): ApiJson<UserPatchDto>,
) -> ApiResult<StatusCode> {
    require_admin(&p)?;
    if u.disabled == Some(true) && name == p.name {
        return Err(ApiError::invalid("disabled", "you cannot disable your own account"));
    }
    if let Some(e) = &u.email {
        state.accounts.set_email(&name, Some(e.as_str()).filter(|e| !e.is_empty())).await?;
    }
    match u.disabled {
        Some(true) => {
            state.accounts.disable_user(&name).await?;
            state.accounts.audit(&p.name, "user.disable", Some(&name), from(&p).as_deref(), None).await;
        }
        Some(false) => {
            state.accounts.enable_user(&name).await?;
            state.accounts.audit(&p.name, "user.enable", Some(&name), from(&p).as_deref(), None).await;
        }
        None => {}
    }
    Ok(StatusCode::NO_CONTENT)
}

/// Remove a user (admin), their records kept by `records_to` or anonymised.
#[utoipa::path(delete, path = "/api/v1/users/{name}", tag = "users", params(("name" = String, Path), RemoveQuery),
    responses((status = 200, body = Removed),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not an admin"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such user"),
        (status = 422, body = Problem, content_type = "application/problem+json",
            description = "Neither or both of records_to and anonymise; the last admin")))]
pub async fn remove(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(name): Path<String>,
    ApiQuery(q): ApiQuery<RemoveQuery>,
) -> ApiResult<Json<Removed>> {
    require_admin(&p)?;
    let heir = match (q.records_to, q.anonymise.unwrap_or(false)) {
        (Some(h), false) => Heir::User(h),
        (None, true) => Heir::Anonymous,
        _ => return Err(ApiError::invalid("records_to", "give records_to=USER or anonymise=true (one of them)")),
    };
    let r = state.accounts.remove_user(&name, heir).await?;
    state.accounts.audit(&p.name, "user.remove", Some(&name), from(&p).as_deref(), Some(&r.heir)).await;
    Ok(Json(r))
}

/// Change your own password (a browser session). Your other sessions end; this browser gets
/// a fresh one.
#[utoipa::path(put, path = "/api/v1/auth/password", tag = "auth", request_body = PasswordDto,
    responses((status = 204, description = "Changed; a new session cookie is set"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not a browser session"),
        (status = 422, body = Problem, content_type = "application/problem+json",
            description = "The present password is wrong or missing, or the new one too short")))]
pub async fn password(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Extension(client): Extension<Client>,
    ApiJson(b): ApiJson<PasswordDto>,
) -> ApiResult<Response> {
    if !p.by_cookie {
        return Err(ApiError::Forbidden(
            "a password is changed in a browser session (POST /api/v1/auth/login), not with an API token".into(),
        ));
    }
    let cookie = state.accounts.change_own_password(p.user_id, b.current.as_deref(), &b.new).await?;
    state.accounts.audit(&p.name, "password", None, from(&p).as_deref(), None).await;
    let c = super::auth::set_cookie(&client, &cookie, crate::auth::accounts::SESSION_HOURS * 3600);
    Ok((StatusCode::NO_CONTENT, [(header::SET_COOKIE, c)]).into_response())
}
