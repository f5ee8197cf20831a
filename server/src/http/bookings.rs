//! `/api/v1/bookings`: book a rig, list what is booked, cancel, extend; and
//! `/api/v1/calendar.ics`, a user's bookings for calendar apps.
//!
//! Everyone signed in sees when a rig is taken (to choose a free time); only the holder and
//! staff see who holds it. Students book for themselves within the policy (`[bookings]`);
//! instructors and admins book for anyone, any length, and block a rig for maintenance.

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::Deserialize;
use utoipa::IntoParams;

use super::access::{from, require};
use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiJson, ApiQuery};
use crate::auth::{Principal, Scope};
use crate::booking::policy::Request;
use crate::booking::{Booking, Kind};
use crate::dto::{BookingPage, BookingRequest, BookingView, CalendarKeyDto, ExtendRequest};
use crate::state::AppState;
use crate::time::{parse_rfc3339, rfc3339};

/// Path parameter: a booking id. For the OpenAPI document only.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Path)]
#[allow(dead_code)]
pub struct BookingPath {
    /// Booking id (positive integer).
    #[param(minimum = 1)]
    id: i64,
}

fn parse_id(s: &str) -> ApiResult<i64> {
    s.parse::<i64>().ok().filter(|v| *v > 0).ok_or_else(|| ApiError::NotFound(format!("no booking {s:?}")))
}

fn time(field: &str, v: &str) -> ApiResult<i64> {
    parse_rfc3339(v).ok_or_else(|| {
        ApiError::invalid(field, format!("must be an RFC 3339 time with an offset (2026-12-14T09:00:00Z), got {v:?}"))
    })
}

/// A list filter (`from`, `to`): an RFC 3339 time, or a date (its midnight UTC), as every
/// list of the API takes them.
fn filter_time(field: &str, v: &str) -> ApiResult<i64> {
    crate::time::parse_filter(v).and_then(|s| parse_rfc3339(&s)).ok_or_else(|| {
        ApiError::invalid(
            field,
            format!("must be an RFC 3339 time (2026-12-14T09:00:00Z) or a date (2026-12-14), got {v:?}"),
        )
    })
}

/// A booking as `p` may see it.
pub(crate) fn view(b: &Booking, p: &Principal, now: i64) -> BookingView {
    let yours = b.holder == p.name;
    let open = yours || p.role.staff() || b.kind == Kind::Maintenance;
    let status = if b.cancelled_at.is_some() {
        "cancelled"
    } else if b.end_ms <= now {
        "ended"
    } else if b.start_ms <= now {
        "active"
    } else {
        "upcoming"
    };
    BookingView {
        id: b.id,
        rig: b.rig.clone(),
        kind: b.kind,
        start: rfc3339(b.start_ms),
        end: rfc3339(b.end_ms),
        status: status.into(),
        yours,
        user: open.then(|| b.holder.clone()),
        note: if yours || p.role.staff() { b.note.clone() } else { None },
        created_by: p.role.staff().then(|| b.created_by.clone()),
        this: format!("/api/v1/bookings/{}", b.id),
    }
}

async fn load(state: &AppState, id: &str) -> ApiResult<Booking> {
    let id = parse_id(id)?;
    state.jobs.leases().bookings.get(id).await?.ok_or_else(|| ApiError::NotFound(format!("no booking {id}")))
}

/// Book a rig.
///
/// The slot is the caller's (instructors and admins may name another `user`, or block the rig
/// with `kind: "maintenance"`). Students' slots last 1 minute to 2 hours, start at most 14
/// days ahead, and a student holds at most 10 upcoming ones (defaults; see `[bookings]`).
/// Two bookings of a rig never overlap: of simultaneous requests for one time, one wins.
#[utoipa::path(post, path = "/api/v1/bookings", tag = "bookings", request_body = BookingRequest,
    responses(
        (status = 201, body = BookingView, description = "Booked",
            headers(("location" = String, description = "The booking's URL"))),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "A student booking for someone else, or blocking a rig"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "The time overlaps another booking of the rig (the detail names it)"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json",
            description = "A field is invalid, or a policy refuses it (slot length, horizon, slots per student)")))]
pub async fn create(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    ApiJson(req): ApiJson<BookingRequest>,
) -> ApiResult<Response> {
    require(&p, Scope::RigsControl)?;
    if !state.jobs.rigs().contains_key(&req.rig) {
        let mut ids: Vec<&String> = state.jobs.rigs().keys().collect();
        ids.sort();
        return Err(ApiError::invalid("rig", format!("must be one of {ids:?}, got {:?}", req.rig)));
    }
    let start_ms = time("start", &req.start)?;
    let end_ms = time("end", &req.end)?;
    let kind = req.kind.unwrap_or(Kind::Slot);
    let staff = p.role.staff();
    let holder = match &req.user {
        Some(u) if *u != p.name && !staff => {
            return Err(ApiError::Forbidden(format!(
                "user: students book for themselves ({:?}); leave user out",
                p.name
            )))
        }
        Some(u) => u.clone(),
        None => p.name.clone(),
    };
    if kind == Kind::Maintenance && !staff {
        return Err(ApiError::Forbidden("kind: only instructors and admins block a rig for maintenance".into()));
    }
    if holder != p.name && !state.accounts.user_exists(&holder).await? {
        return Err(ApiError::invalid("user", format!("no user {holder:?} (or the user is disabled)")));
    }
    if let Some(n) = &req.note {
        if n.chars().count() > 200 || n.chars().any(|c| c.is_control() && c != '\n') {
            return Err(ApiError::invalid("note", "must be at most 200 printable characters"));
        }
    }
    // A student's slot follows their course: its rigs, its policy over the gateway's.
    let mut policy = state.jobs.leases().policy.clone();
    let mut course = None;
    if !staff || req.course.is_some() {
        let holder_id =
            if holder == p.name { Some(p.user_id) } else { state.accounts.user_id(&holder).await?.map(|x| x.0) };
        if let Some(uid) = holder_id {
            if let Some(c) = state.classes.booking_course(uid, req.course).await? {
                if c.rigs.as_ref().is_some_and(|r| !r.contains(&req.rig)) {
                    return Err(ApiError::invalid(
                        "rig",
                        format!(
                            "course {} {:?} uses the rigs {:?}, not {:?}",
                            c.id,
                            c.title,
                            c.rigs.unwrap_or_default(),
                            req.rig
                        ),
                    ));
                }
                policy = c.policy.over(&policy);
                course = Some(c.id);
            }
        }
    }
    let r = Request {
        course,
        rig: req.rig,
        holder,
        kind,
        start_ms,
        end_ms,
        note: req.note,
        created_by: p.name.clone(),
        by_staff: staff,
    };
    let leases = state.jobs.leases().clone();
    let now = state.jobs.leases().now_ms();
    // Not cancelled with the request: a client that hangs up leaves a whole booking or none.
    let b = tokio::spawn(async move { leases.bookings.create(&r, &policy, now).await })
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))??;
    state.jobs.leases().poke();
    let what = format!("{} {} to {} for {}", b.kind.as_str(), rfc3339(b.start_ms), rfc3339(b.end_ms), b.holder);
    let target = format!("booking {} on {}", b.id, b.rig);
    state.accounts.audit(&p.name, "booking.create", Some(&target), from(&p).as_deref(), Some(&what)).await;
    let loc = format!("/api/v1/bookings/{}", b.id);
    Ok((StatusCode::CREATED, [(header::LOCATION, loc)], Json(view(&b, &p, state.jobs.leases().now_ms())))
        .into_response())
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Only this rig's.
    #[param(min_length = 1)]
    rig: Option<String>,
    /// Bookings that end after this (RFC 3339; default: now).
    #[param(format = DateTime)]
    from: Option<String>,
    /// Bookings that start before this (RFC 3339; default: 14 days after `from`; at most 366
    /// days after it).
    #[param(format = DateTime)]
    to: Option<String>,
    /// Only the caller's own bookings.
    mine: Option<bool>,
}

/// What is booked, by start time.
#[utoipa::path(get, path = "/api/v1/bookings", tag = "bookings", params(ListQuery),
    responses((status = 200, body = BookingPage),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn list(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    ApiQuery(q): ApiQuery<ListQuery>,
) -> ApiResult<Json<BookingPage>> {
    require(&p, Scope::ExperimentsRead)?;
    let now = state.jobs.leases().now_ms();
    let from_ms = q.from.as_deref().map(|v| filter_time("from", v)).transpose()?.unwrap_or(now);
    let to_ms = q.to.as_deref().map(|v| filter_time("to", v)).transpose()?.unwrap_or(from_ms + 14 * 86_400_000);
    if to_ms <= from_ms || to_ms - from_ms > 366 * 86_400_000 {
        return Err(ApiError::invalid("to", "must be after from, by at most 366 days"));
    }
    if let Some(r) = &q.rig {
        if !state.jobs.rigs().contains_key(r) {
            return Err(ApiError::invalid("rig", format!("no rig {r:?}")));
        }
    }
    let mut items = state.jobs.leases().bookings.between(q.rig.as_deref(), from_ms, to_ms).await?;
    if q.mine == Some(true) {
        items.retain(|b| b.holder == p.name);
    }
    Ok(Json(BookingPage {
        items: items.iter().map(|b| view(b, &p, now)).collect(),
        from: rfc3339(from_ms),
        to: rfc3339(to_ms),
    }))
}

/// One booking.
#[utoipa::path(get, path = "/api/v1/bookings/{id}", tag = "bookings", params(BookingPath),
    responses((status = 200, body = BookingView),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such booking")))]
pub async fn get_one(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<BookingView>> {
    require(&p, Scope::ExperimentsRead)?;
    let b = load(&state, &id).await?;
    Ok(Json(view(&b, &p, state.jobs.leases().now_ms())))
}

fn require_holder(p: &Principal, b: &Booking, what: &str) -> ApiResult<()> {
    if b.holder == p.name || p.role.staff() {
        return Ok(());
    }
    Err(ApiError::Forbidden(format!("booking {} is another user's: only its holder and instructors {what} it", b.id)))
}

/// Cancel a booking. An active slot ends now: its running experiment stops safely and is
/// recorded with the cause `booking ended`.
#[utoipa::path(delete, path = "/api/v1/bookings/{id}", tag = "bookings", params(BookingPath),
    responses((status = 204, description = "Cancelled"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Another user's"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such booking"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "Cancelled already, or over")))]
pub async fn cancel(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<StatusCode> {
    require(&p, Scope::RigsControl)?;
    let b = load(&state, &id).await?;
    require_holder(&p, &b, "cancel")?;
    if b.cancelled_at.is_none() && b.end_ms <= state.jobs.leases().now_ms() {
        return Err(ApiError::Conflict(format!("booking {} is over; there is nothing to cancel", b.id)));
    }
    let b = state.jobs.leases().bookings.cancel(b.id).await?;
    state.jobs.leases().poke();
    let target = format!("booking {} on {}", b.id, b.rig);
    state.accounts.audit(&p.name, "booking.cancel", Some(&target), from(&p).as_deref(), None).await;
    Ok(StatusCode::NO_CONTENT)
}

/// Extend a booking: its holder (or an instructor) moves its end later, if nobody has booked
/// the time after it. A student's slot stays within the longest slot, extensions included.
#[utoipa::path(post, path = "/api/v1/bookings/{id}/extend", tag = "bookings", params(BookingPath),
    request_body = ExtendRequest,
    responses((status = 200, body = BookingView, description = "The booking with its new end"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Another user's"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such booking"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "The time after it is booked, or it has ended"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json",
            description = "A bad time, or longer than the policy allows")))]
pub async fn extend(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<ExtendRequest>,
) -> ApiResult<Json<BookingView>> {
    require(&p, Scope::RigsControl)?;
    let b = load(&state, &id).await?;
    require_holder(&p, &b, "extend")?;
    if b.cancelled_at.is_some() {
        return Err(ApiError::Conflict(format!("booking {} was cancelled", b.id)));
    }
    let end_ms = time("end", &req.end)?;
    let leases = state.jobs.leases();
    // A slot booked under a course is extended by the course's policy.
    let policy = match state.classes.course_of_booking(b.id).await? {
        Some(c) => c.policy.over(&leases.policy),
        None => leases.policy.clone(),
    };
    let b = leases.bookings.extend(&b, end_ms, &policy, p.role.staff(), leases.now_ms()).await?;
    leases.poke();
    let target = format!("booking {} on {}", b.id, b.rig);
    let what = format!("to {}", rfc3339(b.end_ms));
    state.accounts.audit(&p.name, "booking.extend", Some(&target), from(&p).as_deref(), Some(&what)).await;
    Ok(Json(view(&b, &p, state.jobs.leases().now_ms())))
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct CalendarQuery {
    /// The calendar feed key (`POST /api/v1/auth/calendar-key`), for calendar apps that
    /// cannot send a header; without it the request needs a credential.
    key: Option<String>,
}

/// The caller's bookings as an iCalendar feed (RFC 5545): the last 30 days and everything
/// ahead, cancelled ones marked so.
#[utoipa::path(get, path = "/api/v1/calendar.ics", tag = "bookings", params(CalendarQuery),
    responses((status = 200, description = "text/calendar", content_type = "text/calendar"),
        (status = 401, body = Problem, content_type = "application/problem+json",
            description = "No credential, or an unknown key"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn calendar(
    State(state): State<AppState>,
    p: Option<Extension<Principal>>,
    headers: HeaderMap,
    ApiQuery(q): ApiQuery<CalendarQuery>,
) -> ApiResult<Response> {
    let user = match (p, q.key) {
        (_, Some(k)) => {
            let hash = crate::auth::secret::sha256(&k);
            state
                .jobs
                .leases()
                .bookings
                .calendar_owner(&hash)
                .await?
                .ok_or_else(|| ApiError::Unauthenticated("unknown calendar key (make a new one)".into()))?
        }
        (Some(Extension(p)), None) => {
            require(&p, Scope::ExperimentsRead)?;
            p.name
        }
        (None, None) => return Err(ApiError::Unauthenticated("this needs a credential or ?key=".into())),
    };
    let now = state.jobs.leases().now_ms();
    let items = state.jobs.leases().bookings.of_holder(&user, now - 30 * 86_400_000).await?;
    let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("rig-gateway");
    let body = crate::booking::ics::calendar(&items, host, now);
    Ok(([(header::CONTENT_TYPE, "text/calendar; charset=utf-8")], body).into_response())
}

/// Make the caller's calendar feed address (shown once; the previous one stops working).
#[utoipa::path(post, path = "/api/v1/auth/calendar-key", tag = "auth",
    responses((status = 201, body = CalendarKeyDto)))]
pub async fn calendar_key(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Extension(client): Extension<super::client::Client>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    require(&p, Scope::RigsControl)?;
    let key = crate::auth::secret::random_hex(32);
    state.jobs.leases().bookings.set_calendar_key(&p.name, &crate::auth::secret::sha256(&key)).await?;
    state.accounts.audit(&p.name, "calendar.key", None, from(&p).as_deref(), None).await;
    // Absolute: a calendar app is given this address alone (`public_url` behind a proxy).
    let url = format!("{}/api/v1/calendar.ics?key={key}", super::users::base_url(&state, &client, &headers));
    Ok((StatusCode::CREATED, Json(CalendarKeyDto { url })).into_response())
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct SessionSamplesQuery {
    /// mcap (the only format of a session: one file, a channel per run).
    #[param(inline)]
    format: Option<SessionFormat>,
}

/// Export formats of a booked session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SessionFormat {
    /// MCAP: each run of the slot a channel `/experiments/{id}/samples` and an `experiment`
    /// metadata record; a `session` record names the booking.
    #[default]
    Mcap,
}

/// Every run of a booked slot in one MCAP file (holder and staff).
///
/// The runs are the holder's experiments on the slot's rig created during the slot (until it
/// was cancelled, if it was), oldest first, that have ended and still have their samples;
/// the `session` metadata record lists them and those left out, with why.
#[utoipa::path(get, path = "/api/v1/bookings/{id}/samples", tag = "bookings", params(BookingPath, SessionSamplesQuery),
    responses((status = 200, content_type = "application/x-mcap", body = Vec<u8>,
            description = "The session's MCAP file"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Another user's"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such booking"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "A maintenance block, which has no runs"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn session_samples(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiQuery(q): ApiQuery<SessionSamplesQuery>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsRead)?;
    let SessionFormat::Mcap = q.format.unwrap_or_default();
    let b = load(&state, &id).await?;
    require_holder(&p, &b, "export")?;
    if b.kind == Kind::Maintenance {
        return Err(ApiError::Conflict(format!("booking {} is a maintenance block: it has no runs", b.id)));
    }
    let end = b.cancelled_at.as_deref().and_then(parse_rfc3339).map_or(b.end_ms, |c| c.min(b.end_ms));
    let stored = |ms: i64| crate::time::parse_filter(&rfc3339(ms));
    let f = crate::store::ListFilter {
        rig: Some(b.rig.clone()),
        owner: Some(b.holder.clone()),
        since: stored(b.start_ms),
        until: stored(end),
        limit: 10_000,
        ..Default::default()
    };
    let store = state.jobs.store();
    let mut rows = store.list(&f).await?;
    rows.reverse();
    let (mut runs, mut included, mut left_out) = (Vec::new(), Vec::new(), Vec::new());
    for row in rows {
        let why = if !row.status.is_terminal() {
            Some("not ended")
        } else if row.samples_pruned_at.is_some() {
            Some("samples removed by the retention policy")
        } else {
            None
        };
        if let Some(why) = why {
            left_out.push(format!("{}: {why}", row.id));
            continue;
        }
        let meta = crate::export::metadata(&row)?;
        let pages = crate::export::rows_from(store, &row, 0);
        included.push(row.id.to_string());
        let video = Some(store.frames(row.id));
        runs.push(crate::export::mcap::Run { row, meta, pages, video });
    }
    let session = std::collections::BTreeMap::from([
        ("booking".to_string(), b.id.to_string()),
        ("rig".to_string(), b.rig.clone()),
        ("holder".to_string(), b.holder.clone()),
        ("start".to_string(), rfc3339(b.start_ms)),
        ("end".to_string(), rfc3339(end)),
        ("experiments".to_string(), included.join(",")),
        ("left_out".to_string(), left_out.join("; ")),
    ]);
    let body = crate::export::mcap::body(runs, Some(session)).map_err(|e| ApiError::Internal(e.to_string()))?;
    let name = format!("attachment; filename=\"session-{}.mcap\"", b.id);
    Ok((
        [(header::CONTENT_TYPE, crate::export::mcap::CONTENT_TYPE.to_string()), (header::CONTENT_DISPOSITION, name)],
        body,
    )
        .into_response())
}
