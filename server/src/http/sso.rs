//! `/api/v1/auth/methods` (how one may sign in here: a password, the university's provider)
//! and `/api/v1/auth/sso/*`: the OpenID Connect login (`auth/sso.rs`) as the browser goes
//! through it: to the provider, and back with a code that becomes a session.

use axum::extract::State;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::auth::set_cookie;
use super::client::Client;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::ApiQuery;
use super::users::base_url;
use crate::state::AppState;

/// The cookie that binds a login to the browser that began it.
const SSO_COOKIE: &str = "rgw_sso";

/// How users sign in here.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct MethodsDto {
    /// The local name-and-password login is on.
    pub password: bool,
    /// The university's provider, when configured.
    pub sso: Option<SsoMethod>,
}

#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct SsoMethod {
    /// The button's words: "Sign in with {name}".
    pub name: String,
    /// Where the button goes.
    pub login_url: String,
}

/// How one may sign in (the login page asks).
#[utoipa::path(get, path = "/api/v1/auth/methods", tag = "auth", responses((status = 200, body = MethodsDto)))]
pub async fn methods(State(state): State<AppState>) -> Json<MethodsDto> {
    Json(MethodsDto {
        password: state.config.password_login,
        sso: state
            .sso
            .as_ref()
            .map(|s| SsoMethod { name: s.config.name.clone(), login_url: "/api/v1/auth/sso/login".into() }),
    })
}

fn sso_cookie(client: &Client, value: &str, max_age: i64) -> String {
    format!(
        "{SSO_COOKIE}={value}; Path=/api/v1/auth/sso; HttpOnly; SameSite=Lax; Max-Age={max_age}{}",
        if client.tls { "; Secure" } else { "" }
    )
}

/// Begins the single sign-on: to the provider's authorization endpoint.
#[utoipa::path(get, path = "/api/v1/auth/sso/login", tag = "auth",
    responses((status = 302, description = "To the provider"),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "Too many sign-in attempts from this address (300 a minute)",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No [sso] is configured"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "The provider cannot be reached")))]
pub async fn login(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    let sso =
        state.sso.clone().ok_or_else(|| ApiError::NotFound("single sign-on is not configured here ([sso])".into()))?;
    super::lti::entry_gate(&state, &client)?;
    let redirect = format!("{}/api/v1/auth/sso/callback", base_url(&state, &client, &headers));
    let (to, binding) = sso.begin(&redirect).await?;
    Ok((StatusCode::FOUND, [(header::LOCATION, to), (header::SET_COOKIE, sso_cookie(&client, &binding, 600))])
        .into_response())
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct CallbackQuery {
    pub code: Option<String>,
    pub state: Option<String>,
    /// Set by the provider when the user (or the provider) refused.
    pub error: Option<String>,
    pub error_description: Option<String>,
}

/// The provider's answer: the code exchanged, the id_token checked, a session made.
#[utoipa::path(get, path = "/api/v1/auth/sso/callback", tag = "auth", params(CallbackQuery),
    responses((status = 303, description = "Signed in; to the dashboard"),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "Too many sign-in attempts from this address (300 a minute)",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 401, body = Problem, content_type = "application/problem+json",
            description = "Refused: the provider said no, or the state, code or id_token does not check out"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No [sso] is configured")))]
pub async fn callback(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    ApiQuery(q): ApiQuery<CallbackQuery>,
) -> ApiResult<Response> {
    let sso =
        state.sso.clone().ok_or_else(|| ApiError::NotFound("single sign-on is not configured here ([sso])".into()))?;
    super::lti::entry_gate(&state, &client)?;
    if let Some(e) = q.error {
        let why = q.error_description.unwrap_or_default();
        return Err(ApiError::Unauthenticated(format!("the provider refused the sign-in: {e} {why}")));
    }
    let (Some(code), Some(st)) = (q.code, q.state) else {
        return Err(ApiError::invalid("code", "the provider's answer has no code and state"));
    };
    let x = match sso.finish(&code, &st, super::authn::cookie(&headers, SSO_COOKIE).as_deref()).await {
        Ok(x) => x,
        Err(e) => {
            super::lti::audit_refusal(&state, &client, "sso", "sso.login-refused", &e.to_string()).await;
            return Err(e.into());
        }
    };
    let (session, p) = state.accounts.sign_in_external(&x).await?;
    state
        .accounts
        .audit(&p.name, "sso.login", None, client.addr().as_deref(), Some(&format!("as {}", p.role.as_str())))
        .await;
    let mut r = (StatusCode::SEE_OTHER, [(header::LOCATION, "/".to_string())]).into_response();
    for c in [set_cookie(&client, &session, crate::auth::accounts::SESSION_HOURS * 3600), sso_cookie(&client, "", 0)] {
        if let Ok(v) = HeaderValue::from_str(&c) {
            r.headers_mut().append(header::SET_COOKIE, v);
        }
    }
    Ok(r)
}
