//! `/api/v1/lti/*`: the gateway as an LTI 1.3 tool. The platform's login initiation
//! (`login`), the launch (`launch`: the user signed in, the LMS course made or found, the
//! member enrolled with the role the LMS gives, the browser sent to the course or the
//! assignment), the tool's keys (`jwks`), the Deep Linking choice (`deep-links/{id}`: the
//! instructor picks an assignment, the page posts the signed answer back to the LMS), the
//! values to paste into the LMS (`tool`), and the admins' registry of platforms.

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::{Extension, Form, Json};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};
use utoipa::ToSchema;

use super::access::{from, require, require_admin};
use super::auth::set_cookie;
use super::client::Client;
use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiJson, ApiQuery};
use super::users::base_url;
use crate::auth::identity::{External, RoleRule};
use crate::auth::{Principal, Role, Scope};
use crate::lti::platforms::NewPlatform;
use crate::lti::{LoginRequest, Platform};
use crate::state::AppState;

/// The anonymous sign-in entry points take [`crate::state::SIGN_INS_PER_MINUTE`] calls a
/// minute from one address (429 after).
pub(super) fn entry_gate(state: &AppState, client: &Client) -> ApiResult<()> {
    state.sign_ins.hit(&client.addr().unwrap_or_default()).map_err(|wait| ApiError::TooMany {
        detail: format!("too many sign-in attempts from this address; try again in {wait} s"),
        retry_after_s: wait,
    })
}

/// A refused sign-in, audited (at most [`crate::state::REFUSALS_AUDITED_PER_MINUTE`] a
/// minute per address; the rest only logged).
pub(super) async fn audit_refusal(state: &AppState, client: &Client, actor: &str, action: &str, why: &str) {
    let addr = client.addr();
    if state.refusals.hit(addr.as_deref().unwrap_or_default()).is_ok() {
        state.accounts.audit(actor, action, None, addr.as_deref(), Some(why)).await;
    } else {
        // Said once per hundred, not once each: the flood is not to fill the log either.
        static UNAUDITED: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = UNAUDITED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        if n.is_multiple_of(100) {
            tracing::warn!(
                action,
                from = addr.as_deref().unwrap_or(""),
                so_far = n + 1,
                "refused sign-ins not audited (too many from one address)"
            );
        }
    }
}

/// The cookie binding a login to the browser that began it.
const LOGIN_COOKIE: &str = "rgw_lti";

/// What to paste into the LMS's tool registration.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ToolConfig {
    /// Moodle "Tool URL", Canvas "Target Link URI".
    pub tool_url: String,
    /// Moodle "Initiate login URL", Canvas "OpenID Connect Initiation Url".
    pub login_url: String,
    /// Moodle "Redirection URI(s)", Canvas "Redirect URIs".
    pub redirect_uris: Vec<String>,
    /// Moodle "Public keyset URL", Canvas "JWK Method: Public JWK URL".
    pub jwks_url: String,
    /// Moodle "Content Selection URL" (Deep Linking).
    pub deep_linking_url: String,
}

fn tool(base: &str) -> ToolConfig {
    ToolConfig {
        tool_url: format!("{base}/api/v1/lti/launch"),
        login_url: format!("{base}/api/v1/lti/login"),
        redirect_uris: vec![format!("{base}/api/v1/lti/launch")],
        jwks_url: format!("{base}/api/v1/lti/jwks"),
        deep_linking_url: format!("{base}/api/v1/lti/launch"),
    }
}

/// The login cookie: SameSite=None (the launch is a cross-site POST from the LMS) needs
/// Secure, so behind TLS only; without TLS (a loopback trial) it is Lax and not required.
fn login_cookie(client: &Client, value: &str, max_age: i64) -> String {
    let site = if client.tls { "SameSite=None; Secure" } else { "SameSite=Lax" };
    format!("{LOGIN_COOKIE}={value}; Path=/api/v1/lti; HttpOnly; {site}; Max-Age={max_age}")
}

/// The tool's public keys (the LMS checks the tool's messages with them).
#[utoipa::path(get, path = "/api/v1/lti/jwks", tag = "lti",
    responses((status = 200, body = Object, description = "A JWK set")))]
pub async fn jwks(State(state): State<AppState>) -> ApiResult<Json<Value>> {
    Ok(Json(state.lti.key().await?.jwks()))
}

/// The values to paste into the LMS when registering the tool.
#[utoipa::path(get, path = "/api/v1/lti/tool", tag = "lti",
    responses((status = 200, body = ToolConfig)))]
pub async fn tool_config(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
) -> ApiResult<Json<ToolConfig>> {
    Ok(Json(tool(&base_url(&state, &client, &headers))))
}

async fn login(state: AppState, client: Client, headers: HeaderMap, q: LoginRequest) -> ApiResult<Response> {
    entry_gate(&state, &client)?;
    let launch = tool(&base_url(&state, &client, &headers)).tool_url;
    let (to, binding) = state.lti.begin_login(&q, &launch).await?;
    Ok((StatusCode::FOUND, [(header::LOCATION, to), (header::SET_COOKIE, login_cookie(&client, &binding, 600))])
        .into_response())
}

/// The platform's third-party-initiated login (GET): sends the browser back to the
/// platform with a new state and nonce.
#[utoipa::path(get, path = "/api/v1/lti/login", tag = "lti", params(LoginRequest),
    responses((status = 302, description = "To the platform's authorization URL"),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "Too many sign-in attempts from this address (300 a minute)",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 401, body = Problem, content_type = "application/problem+json", description = "A bad login_hint or target_link_uri"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A parameter is missing"),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "No such platform, client or deployment is registered")))]
pub async fn login_get(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    ApiQuery(q): ApiQuery<LoginRequest>,
) -> ApiResult<Response> {
    login(state, client, headers, q).await
}

/// The same login initiation as a form post.
#[utoipa::path(post, path = "/api/v1/lti/login", tag = "lti",
    request_body(content = LoginRequest, content_type = "application/x-www-form-urlencoded"),
    responses((status = 302, description = "To the platform's authorization URL"),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "Too many sign-in attempts from this address (300 a minute)",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 401, body = Problem, content_type = "application/problem+json", description = "A bad login_hint or target_link_uri"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "A malformed form"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not a form (application/x-www-form-urlencoded)"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is missing or of the wrong type"),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "No such platform, client or deployment is registered")))]
pub async fn login_post(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    Form(q): Form<LoginRequest>,
) -> ApiResult<Response> {
    login(state, client, headers, q).await
}

/// The platform's launch (its form post).
#[derive(Debug, Deserialize, ToSchema)]
pub struct LaunchForm {
    pub id_token: String,
    pub state: String,
}

/// The launch: the id_token checked (see `lti/launch.rs`), the user signed in with a
/// session, the course and membership made or updated, and the browser sent on.
#[utoipa::path(post, path = "/api/v1/lti/launch", tag = "lti",
    request_body(content = LaunchForm, content_type = "application/x-www-form-urlencoded"),
    responses((status = 303, description = "Signed in; to the course, the assignment or the deep-linking choice"),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "Too many sign-in attempts from this address (300 a minute)",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "A malformed form"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not a form (application/x-www-form-urlencoded)"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is missing or of the wrong type"),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "The LMS's keys cannot be read"),
        (status = 401, body = Problem, content_type = "application/problem+json",
            description = "The launch does not check out (signature, audience, expiry, nonce, state)"),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "An unknown deployment, or a student asking to place content")))]
pub async fn launch(
    State(state): State<AppState>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    Form(f): Form<LaunchForm>,
) -> ApiResult<Response> {
    entry_gate(&state, &client)?;
    let binding = super::authn::cookie(&headers, LOGIN_COOKIE);
    let (platform, claims) = match state.lti.launch(&f.id_token, &f.state, binding.as_deref(), client.tls).await {
        Ok(x) => x,
        Err(e) => {
            audit_refusal(&state, &client, "lti", "lti.launch-refused", &e.to_string()).await;
            return Err(e.into());
        }
    };
    let role = claims.course_role();
    // Refused before anything is made: placing content is an instructor's, in a course.
    if claims.deep_link.is_some() {
        let why = if role != Role::Instructor {
            Some(ApiError::Forbidden("only the course's instructors place assignments".into()))
        } else if claims.context_id.is_none() {
            Some(ApiError::invalid("id_token", "a deep-linking request must come from a course (context)"))
        } else {
            None
        };
        if let Some(e) = why {
            audit_refusal(&state, &client, "lti", "lti.launch-refused", &e.to_string()).await;
            return Err(e);
        }
    }
    let x = External {
        issuer: platform.issuer.clone(),
        subject: claims.subject.clone(),
        names: claims.names.clone(),
        email: claims.email.clone(),
        role,
        rule: RoleRule::Course,
    };
    let (session, p) = state.accounts.sign_in_external(&x).await?;
    let mut to = "/".to_string();
    let mut course_id = None;
    if let Some(ctx) = &claims.context_id {
        let title = claims.context_title.clone().unwrap_or_else(|| format!("{} course {ctx}", platform.name));
        let id = state
            .classes
            .course_of_context(platform.id, ctx, &title, claims.nrps_url.clone(), claims.lineitems_url.clone())
            .await?;
        state.classes.enrol(id, p.user_id, role, "lti").await?;
        course_id = Some(id);
        to = format!("/courses/{id}");
    }
    if let (Some(cid), true) = (course_id, claims.deep_link.is_some()) {
        let id = state.lti.hold_deep_link(platform.clone(), &claims, cid, p.user_id).unwrap_or_default();
        to = format!("/api/v1/lti/deep-links/{id}");
    } else if let (Some(cid), Some(a)) = (course_id, claims.custom.get("assignment")) {
        let aid = a.as_i64().or_else(|| a.as_str().and_then(|s| s.parse().ok()));
        if let Some(a) = match aid {
            Some(aid) => state.classes.assignment(aid).await.ok().filter(|a| a.course_id == cid),
            None => None,
        } {
            if let Some(li) = &claims.lineitem_url {
                state.classes.set_lineitem(a.id, li).await?;
            }
            to = format!("/assignments/{}", a.id);
        }
    }
    let what = format!("{} as {} from {}", p.name, role.as_str(), platform.name);
    state
        .accounts
        .audit(
            &p.name,
            "lti.launch",
            course_id.map(|c| format!("course {c}")).as_deref(),
            client.addr().as_deref(),
            Some(&what),
        )
        .await;
    let mut r = (StatusCode::SEE_OTHER, [(header::LOCATION, to)]).into_response();
    let h = r.headers_mut();
    for c in [set_cookie(&client, &session, crate::auth::accounts::SESSION_HOURS * 3600), login_cookie(&client, "", 0)]
    {
        if let Ok(v) = HeaderValue::from_str(&c) {
            h.append(header::SET_COOKIE, v);
        }
    }
    Ok(r)
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;").replace('\'', "&#39;")
}

fn page(title: &str, body: &str, csp: &str) -> Response {
    let html = format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><meta name=\"viewport\" content=\"width=device-width\">\
         <title>{t}</title><link rel=\"stylesheet\" href=\"/style.css\"></head><body><main id=\"main\"><h1>{t}</h1>{body}</main></body></html>",
        t = esc(title)
    );
    let mut r = Html(html).into_response();
    if let Ok(v) = HeaderValue::from_str(csp) {
        r.headers_mut().insert(header::CONTENT_SECURITY_POLICY, v);
    }
    r
}

/// The Deep Linking choice: the course's assignments, one to place in the LMS.
#[utoipa::path(get, path = "/api/v1/lti/deep-links/{id}", tag = "lti", params(("id" = String, Path)),
    responses((status = 200, content_type = "text/html", description = "A page listing the assignments"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "The LMS takes no LTI links here (its accept_types)"),
        (status = 404, body = Problem, content_type = "application/problem+json",
            description = "Unknown, someone else's, or older than an hour")))]
pub async fn deep_link_page(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsWrite)?;
    let d = state.lti.deep_link(&id, p.user_id).ok_or_else(|| {
        ApiError::NotFound("no such deep-linking request (they last an hour); place the tool again from the LMS".into())
    })?;
    let course = state.classes.course(d.course_id).await?;
    let list = state.classes.assignments(d.course_id).await?;
    let types = &d.settings.accept_types;
    if !types.is_empty() && !types.iter().any(|t| t == "ltiResourceLink") {
        return Err(ApiError::Conflict(format!("the LMS accepts {types:?} here, not an LTI link (ltiResourceLink)")));
    }
    let mut body =
        format!("<p>Choose the assignment of <b>{}</b> to place in {}.</p>", esc(&course.title), esc(&d.platform.name));
    if list.is_empty() {
        body.push_str(&format!(
            "<p>The course has no assignment yet. <a href=\"/courses/{}\" target=\"_blank\">Make one in the dashboard</a>, then reload this page.</p>",
            course.id
        ));
    }
    for a in &list {
        let pts: f64 = a.criteria.iter().map(|c| c.points).sum();
        body.push_str(&format!(
            "<form method=\"post\" action=\"/api/v1/lti/deep-links/{}\" class=\"card\"><input type=\"hidden\" name=\"assignment\" value=\"{}\">\
             <h2>{}</h2><p>{} points; {} criteria</p><button type=\"submit\">Place this assignment</button></form>",
            esc(&id),
            a.id,
            esc(&a.title),
            pts,
            a.criteria.len()
        ));
    }
    Ok(page(
        "Place an assignment",
        &body,
        "default-src 'self'; form-action 'self'; frame-ancestors 'none'; base-uri 'none'",
    ))
}

#[derive(Debug, Deserialize, ToSchema)]
pub struct DeepLinkChoice {
    pub assignment: i64,
}

/// Answers the Deep Linking request with the chosen assignment: a page that posts the
/// signed answer to the LMS (the LMS makes the link and its gradebook column).
#[utoipa::path(post, path = "/api/v1/lti/deep-links/{id}", tag = "lti", params(("id" = String, Path)),
    request_body(content = DeepLinkChoice, content_type = "application/x-www-form-urlencoded"),
    responses((status = 200, content_type = "text/html", description = "The form that returns to the LMS"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "A malformed form"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not a form (application/x-www-form-urlencoded)"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is missing or of the wrong type"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "Unknown request or assignment")))]
pub async fn deep_link_answer(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Extension(client): Extension<Client>,
    headers: HeaderMap,
    Path(id): Path<String>,
    Form(c): Form<DeepLinkChoice>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsWrite)?;
    let d = state
        .lti
        .deep_link(&id, p.user_id)
        .ok_or_else(|| ApiError::NotFound("no such deep-linking request (they last an hour)".into()))?;
    let a = state
        .classes
        .assignment(c.assignment)
        .await
        .ok()
        .filter(|a| a.course_id == d.course_id)
        .ok_or_else(|| ApiError::NotFound(format!("no assignment {} in this course", c.assignment)))?;
    let base = base_url(&state, &client, &headers);
    let points: f64 = a.criteria.iter().map(|c| c.points).sum();
    let item = json!({
        "type": "ltiResourceLink",
        "title": a.title,
        "text": a.instructions.chars().take(500).collect::<String>(),
        "url": format!("{base}/api/v1/lti/launch"),
        "custom": {"assignment": a.id.to_string()},
        "lineItem": {"scoreMaximum": points, "label": a.title, "resourceId": format!("assignment-{}", a.id)},
    });
    let jwt = state.lti.deep_link_answer(&d.platform, &d.deployment_id, d.settings.data.as_ref(), vec![item]).await?;
    state.lti.end_deep_link(&id);
    state
        .accounts
        .audit(
            &p.name,
            "lti.deep-link",
            Some(&format!("assignment {}", a.id)),
            from(&p).as_deref(),
            Some(&d.platform.name),
        )
        .await;
    let origin = crate::lti::launch::origin(&d.settings.return_url);
    let nonce = crate::auth::secret::random_hex(16);
    let body = format!(
        "<p>Placing <b>{}</b> in {}...</p><form id=\"back\" method=\"post\" action=\"{}\"><input type=\"hidden\" name=\"JWT\" value=\"{}\">\
         <button type=\"submit\">Back to the LMS</button></form><script nonce=\"{nonce}\">document.getElementById('back').submit();</script>",
        esc(&a.title),
        esc(&d.platform.name),
        esc(&d.settings.return_url),
        esc(&jwt)
    );
    let csp = format!(
        "default-src 'self'; script-src 'nonce-{nonce}'; form-action {origin}; frame-ancestors 'none'; base-uri 'none'"
    );
    Ok(page("Back to the LMS", &body, &csp))
}

/// The registered platforms (admins).
#[utoipa::path(get, path = "/api/v1/lti/platforms", tag = "lti",
    responses((status = 200, body = Vec<Platform>),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not an admin")))]
pub async fn platforms(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
) -> ApiResult<Json<Vec<Platform>>> {
    require_admin(&p)?;
    Ok(Json(state.lti.platforms().await?))
}

/// Registers a platform (admins): the values its LTI 1.3 tool registration shows.
#[utoipa::path(post, path = "/api/v1/lti/platforms", tag = "lti", request_body = NewPlatform,
    responses((status = 201, body = Platform, description = "Registered"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not an admin"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn add_platform(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    ApiJson(n): ApiJson<NewPlatform>,
) -> ApiResult<Response> {
    require_admin(&p)?;
    let pl = state.lti.add_platform(n).await?;
    state
        .accounts
        .audit(&p.name, "lti.platform-add", Some(&format!("platform {}", pl.id)), from(&p).as_deref(), Some(&pl.issuer))
        .await;
    Ok((StatusCode::CREATED, [(header::LOCATION, format!("/api/v1/lti/platforms/{}", pl.id))], Json(pl))
        .into_response())
}

/// Unregisters a platform (admins): its launches are refused from now on; its courses stay.
#[utoipa::path(delete, path = "/api/v1/lti/platforms/{id}", tag = "lti", params(("id" = i64, Path)),
    responses((status = 204, description = "Unregistered"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not an admin"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such platform")))]
pub async fn remove_platform(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<StatusCode> {
    require_admin(&p)?;
    let id = super::courses::id_of("platform", &id)?;
    if !state.lti.remove_platform(id).await? {
        return Err(ApiError::NotFound(format!("no platform {id}")));
    }
    state
        .accounts
        .audit(&p.name, "lti.platform-remove", Some(&format!("platform {id}")), from(&p).as_deref(), None)
        .await;
    Ok(StatusCode::NO_CONTENT)
}
