//! Authentication of every request: `Authorization: Bearer rgw_...` (scripts, tools, CI) or
//! the `rgw_session` cookie (the browser, after `POST /api/v1/auth/login`). Anonymous callers
//! reach only [`ANONYMOUS`] and the dashboard's static pages; anything else without a good credential is 401 problem+json with
//! `WWW-Authenticate: Bearer`. A cookie-authenticated write or WebSocket upgrade must come
//! from the gateway's own origin (or one listed in `cors_origins`): a page elsewhere cannot
//! make a student's browser act for them.

use axum::extract::{Request, State};
use axum::http::{header, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::ApiError;
use crate::auth::{AuthError, Principal};
use crate::live::guard::Credential;
use crate::state::AppState;

/// Paths anyone may call.
/// The LTI and SSO entry points are here: the LMS and the provider send the browser to them
/// before it has a session, and each checks its own signed token or bound state.
pub const ANONYMOUS: [&str; 10] = [
    "/api/v1/health",
    "/api/v1/openapi.json",
    "/api/v1/auth/login",
    "/api/v1/auth/once",
    "/api/v1/auth/methods",
    "/api/v1/auth/sso/login",
    "/api/v1/auth/sso/callback",
    "/api/v1/lti/jwks",
    "/api/v1/lti/login",
    "/api/v1/lti/launch",
];
/// The session cookie's name.
pub const COOKIE: &str = "rgw_session";

/// The value of cookie `name` in the `Cookie` headers.
pub fn cookie(headers: &axum::http::HeaderMap, name: &str) -> Option<String> {
    headers.get_all(header::COOKIE).iter().filter_map(|v| v.to_str().ok()).flat_map(|v| v.split(';')).find_map(|kv| {
        let (k, v) = kv.trim().split_once('=')?;
        (k == name && !v.is_empty()).then(|| v.to_string())
    })
}

/// The session cookie's value in a `Cookie` header.
pub fn session_cookie(headers: &axum::http::HeaderMap) -> Option<String> {
    cookie(headers, COOKIE)
}

/// The `?token=` of a WebSocket upgrade to a live route (`http::ws`): tools that open a
/// WebSocket from a browser, or Foxglove, cannot set a header.
fn upgrade_token(req: &Request) -> Option<String> {
    let path = req.uri().path();
    if !(path == "/api/v1/ws" || path == "/api/v1/foxglove") || !req.headers().contains_key(header::UPGRADE) {
        return None;
    }
    form_urlencoded::parse(req.uri().query()?.as_bytes()).find(|(k, _)| k == "token").map(|(_, v)| v.into_owned())
}

/// The caller, and the credential it came with (kept by a live session: `live::guard`).
async fn principal(
    state: &AppState,
    headers: &axum::http::HeaderMap,
    query_token: Option<String>,
) -> Result<(Principal, Credential), AuthError> {
    if let Some(v) = headers.get(header::AUTHORIZATION) {
        let v = v.to_str().unwrap_or("");
        let token = v
            .strip_prefix("Bearer ")
            .or_else(|| v.strip_prefix("bearer "))
            .ok_or_else(|| AuthError::Unauthenticated("the Authorization header must be `Bearer TOKEN`".into()))?;
        let t = token.trim();
        return Ok((state.accounts.authenticate_token(t).await?, Credential::Token(t.into())));
    }
    if let Some(t) = query_token {
        let t = t.trim();
        return Ok((state.accounts.authenticate_token(t).await?, Credential::Token(t.into())));
    }
    match session_cookie(headers) {
        Some(c) => Ok((state.accounts.authenticate_session(&c).await?, Credential::Cookie(c))),
        None => Err(AuthError::Unauthenticated(
            "this needs a credential: `Authorization: Bearer TOKEN` (rig-gateway token create) or a session \
             (POST /api/v1/auth/login)"
                .into(),
        )),
    }
}

/// The caller of a request on an anonymous route that says more to a known one (health),
/// if its credential holds.
pub async fn principal_of(state: &AppState, headers: &axum::http::HeaderMap) -> Option<Principal> {
    if !headers.contains_key(header::AUTHORIZATION) && session_cookie(headers).is_none() {
        return None;
    }
    principal(state, headers, None).await.ok().map(|(p, _)| p)
}

/// Whether the request's `Origin` is the gateway's own (its `Host`, or `public_url` when a
/// proxy rewrites `Host`) or an allowed one. No `Origin` (not a browser) passes.
fn same_origin(state: &AppState, req: &Request) -> bool {
    let Some(origin) = req.headers().get(header::ORIGIN).and_then(|v| v.to_str().ok()) else { return true };
    let host = req.headers().get(header::HOST).and_then(|v| v.to_str().ok()).unwrap_or("");
    origin == format!("http://{host}")
        || origin == format!("https://{host}")
        || state.config.public_url.as_deref() == Some(origin)
        || state.config.cors_origins.iter().any(|o| o == origin)
}

/// The dashboard's pages and files (`http::web`) are public: they hold no data, and the API
/// they call authenticates. Everything under `/api/` and `/metrics` needs a credential.
fn dashboard(path: &str) -> bool {
    !path.starts_with("/api/") && path != "/metrics"
}

/// The calendar feed authenticates by its `?key=` when it has one (calendar apps send no
/// header); the handler checks the key.
fn calendar_by_key(req: &Request) -> bool {
    req.uri().path() == "/api/v1/calendar.ics"
        && !req.headers().contains_key(header::AUTHORIZATION)
        && req.uri().query().is_some_and(|q| q.split('&').any(|kv| kv.starts_with("key=")))
}

pub async fn authenticate(State(state): State<AppState>, mut req: Request, next: Next) -> Response {
    // A path no route has is the fallback's 404 for anyone: a caller learns nothing from it
    // (every route is in the OpenAPI document), and a typo is not mistaken for a credential
    // problem.
    let unrouted = req.extensions().get::<axum::extract::MatchedPath>().is_none();
    if unrouted || ANONYMOUS.contains(&req.uri().path()) || calendar_by_key(&req) || dashboard(req.uri().path()) {
        return next.run(req).await;
    }
    match principal(&state, req.headers(), upgrade_token(&req)).await {
        Ok((mut p, credential)) => {
            p.from = req.extensions().get::<super::client::Client>().and_then(super::client::Client::addr);
            let upgrade = req.headers().contains_key(header::UPGRADE);
            let write = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS) || upgrade;
            if p.by_cookie && write && !same_origin(&state, &req) {
                return ApiError::Forbidden(
                    "a write with the session cookie from another site's page is refused (Origin does not match)"
                        .into(),
                )
                .into_response();
            }
            req.extensions_mut().insert(p);
            // Live sessions keep their credential, to end when it stops holding: WebSockets,
            // and a camera's MJPEG stream (`http::camera`).
            let path = req.uri().path();
            if upgrade || (path.starts_with("/api/v1/rigs/") && path.ends_with("/camera")) {
                req.extensions_mut().insert(credential);
            }
            next.run(req).await
        }
        Err(AuthError::Db(e)) => ApiError::from(crate::store::StoreError::from(e)).into_response(),
        Err(AuthError::Store(e)) => ApiError::from(e).into_response(),
        Err(e) => ApiError::Unauthenticated(e.to_string()).into_response(),
    }
}
