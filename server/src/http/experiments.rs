//! `/api/v1/experiments`: submit, list, get (with long-poll), cancel, delete, samples.

use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

use super::access::{from, lease_epoch, require, require_owner, require_visible};
use super::error::{ApiError, ApiResult, Problem};
use super::extract::{ApiJson, ApiQuery};
use super::records::{check_wait, ended, load, record_for, submit_as, view};
use crate::auth::{Principal, Scope};
use crate::domain::ExperimentId;
use crate::dto::{AcceptedDto, ExperimentPage, ExperimentRequest, ExperimentView, LinksDto, Status};
use crate::state::AppState;
use crate::store::{ExperimentRow, ListFilter};

/// Path parameter: an experiment id. For the OpenAPI document only: handlers parse the id
/// themselves, so that any id that names no experiment is a 404.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Path)]
#[allow(dead_code)]
pub(crate) struct IdPath {
    /// Experiment id (positive integer).
    #[param(minimum = 1)]
    id: i64,
}

fn parse_id(s: &str) -> ApiResult<ExperimentId> {
    ExperimentId::parse(s).ok_or_else(|| ApiError::NotFound(format!("no experiment {s:?}")))
}

/// Record `id` (a path segment) as `p` may read it: their own, shared with them, or staff.
pub(super) async fn visible(state: &AppState, p: &Principal, id: &str) -> ApiResult<(ExperimentId, ExperimentRow)> {
    let id = parse_id(id)?;
    let row = load(state, id).await?;
    require_visible(state, p, &row.owner, id).await?;
    Ok((id, row))
}

/// Record `id` (a path segment) as `p` may act on it: their own, or staff.
async fn owned(state: &AppState, p: &Principal, id: &str) -> ApiResult<(ExperimentId, ExperimentRow)> {
    let id = parse_id(id)?;
    let row = load(state, id).await?;
    require_owner(p, &row.owner, id)?;
    Ok((id, row))
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct SubmitQuery {
    /// Run and wait: once queued, wait up to this many seconds (0..=60) for the experiment to
    /// end, and answer 201 with its record (metrics included), as `GET
    /// /api/v1/experiments/{id}?wait=` would; a record still queued or running when the
    /// time is up (or the gateway shuts down) comes as it is. Without it: 202 at once.
    /// Through a fleet hub, a run on another gateway waits at most 10 s per request.
    #[param(minimum = 0.0, maximum = 60.0)]
    wait: Option<f64>,
}

/// Submit an experiment.
///
/// Every field but `rig` has the paper's default. The design is checked by Eq. (23) and the
/// closed-loop poles over [0, 0.3] kg before it is queued. With `?wait=S` the one request
/// also waits for the end (what a CI job wants: one call, then the metrics).
#[utoipa::path(post, path = "/api/v1/experiments", tag = "experiments", request_body = ExperimentRequest,
    params(SubmitQuery, ("Lease-Epoch" = Option<u64>, Header, description = "The lease epoch from GET /api/v1/rigs a realtime run belongs to; a stale one is refused (409)")),
    responses(
        (status = 202, body = AcceptedDto, description = "Queued",
            headers(("location" = String, description = "The experiment's URL"))),
        (status = 201, body = ExperimentView,
            description = "With `wait`: the record once it ended (or as it is when the wait was up)",
            headers(("location" = String, description = "The experiment's URL"),
                ("lease-epoch" = Option<u64>, description = "The lease epoch of a realtime run, as `lease_epoch` of a 202"))),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "A realtime run on a rig booked by someone else (the detail names the slot), or a plant that is another user's identified model"),
        (status = 404, body = Problem, content_type = "application/problem+json",
            description = "The plant names no identified model"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "A realtime run with a payload other than the rig's mounted one, or a stale Lease-Epoch"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json",
            description = "A field is invalid, or the design is unstable"),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "A per-student quota is used up (Retry-After says when to try again)",
            headers(("retry-after" = u64, description = "Seconds"))),
        (status = 503, body = Problem, content_type = "application/problem+json",
            description = "Shutting down, or a storage fault (I/O error, read-only, locked): the detail names it"),
        (status = 507, body = Problem, content_type = "application/problem+json",
            description = "Insufficient storage: the disk is full, the record would not fit above the free-space \
            watermark, or the owner's quota is used up")))]
pub async fn submit(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    headers: HeaderMap,
    ApiQuery(q): ApiQuery<SubmitQuery>,
    ApiJson(req): ApiJson<ExperimentRequest>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsWrite)?;
    // A bad `wait` is refused before anything is queued.
    q.wait.map(check_wait).transpose()?;
    if !state.jobs.rigs().contains_key(&req.rig) && state.fleet.is_remote(&req.rig) {
        return super::fleet::forward_submit(&state, &p, &headers, req, q.wait).await;
    }
    let body = submit_as(&state, &p, lease_epoch(&headers)?, from(&p), req).await?;
    let loc = format!("/api/v1/experiments/{}", body.id);
    let Some(wait) = q.wait else {
        return Ok((StatusCode::ACCEPTED, [(header::LOCATION, loc)], Json(body)).into_response());
    };
    // The run is queued whatever happens next: if its record cannot be read now (a storage
    // fault), the answer is the 202 with its id, to read later.
    let record = match ended(&state, body.id, wait).await {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!(id = body.id.0, error = %e, "a submission's wait ended without its record: answered 202");
            return Ok((StatusCode::ACCEPTED, [(header::LOCATION, loc)], Json(body)).into_response());
        }
    };
    let mut r = (StatusCode::CREATED, [(header::LOCATION, loc)], Json(record)).into_response();
    if let Some(e) = body.lease_epoch {
        r.headers_mut().insert("lease-epoch", e.into());
    }
    Ok(r)
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct ListQuery {
    /// Only this rig's.
    #[param(min_length = 1)]
    rig: Option<String>,
    /// Only experiments in this state.
    #[param(inline)]
    status: Option<Status>,
    /// Only this owner's.
    #[param(min_length = 1)]
    owner: Option<String>,
    /// Created at or after: RFC 3339 (any offset); a date (YYYY-MM-DD, midnight UTC) works too.
    /// Every list of the API filters time with `from` and `to`.
    #[param(format = DateTime)]
    from: Option<String>,
    /// Created before (same forms as `from`).
    #[param(format = DateTime)]
    to: Option<String>,
    /// The former name of `from`, still accepted.
    #[param(format = DateTime)]
    since: Option<String>,
    /// The former name of `to`, still accepted.
    #[param(format = DateTime)]
    until: Option<String>,
    /// Page size, 1..=500.
    #[param(minimum = 1, maximum = 500, default = 50)]
    limit: Option<u32>,
    /// From the previous page's `next_cursor` (opaque).
    #[param(pattern = "^[1-9][0-9]{0,17}$")]
    cursor: Option<String>,
}

/// List experiments, newest first.
#[utoipa::path(get, path = "/api/v1/experiments", tag = "experiments", params(ListQuery),
    responses((status = 200, body = ExperimentPage),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn list(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    ApiQuery(q): ApiQuery<ListQuery>,
) -> ApiResult<Json<ExperimentPage>> {
    require(&p, Scope::ExperimentsRead)?;
    // Students list their own experiments and those shared with them.
    let visible_to = (!p.role.staff()).then(|| p.name.clone());
    let limit = q.limit.unwrap_or(50);
    if !(1..=500).contains(&limit) {
        return Err(ApiError::invalid("limit", format!("must be an integer in [1, 500], got {limit}")));
    }
    let time = |name: &str, v: Option<String>| -> ApiResult<Option<String>> {
        v.map(|v| {
            crate::time::parse_filter(&v).ok_or_else(|| {
                ApiError::invalid(name, format!("must be an RFC 3339 time or a date (YYYY-MM-DD), got {v:?}"))
            })
        })
        .transpose()
    };
    for (name, v) in [("rig", &q.rig), ("owner", &q.owner)] {
        if v.as_deref() == Some("") {
            return Err(ApiError::invalid(name, "must not be empty (leave it out to match every value)"));
        }
    }
    // `since`/`until` are the older names of `from`/`to`; given both, both bounds hold.
    // (The stored form sorts in time order, so the tighter bound is the larger or smaller.)
    let since = [time("from", q.from)?, time("since", q.since)?].into_iter().flatten().max();
    let until = [time("to", q.to)?, time("until", q.until)?].into_iter().flatten().min();
    let before_id = match q.cursor.as_deref() {
        None => None,
        Some(c) => Some(
            ExperimentId::parse(c)
                .ok_or_else(|| ApiError::invalid("cursor", format!("not a cursor from this API: {c:?}")))?,
        ),
    };
    let f = ListFilter { rig: q.rig, status: q.status, owner: q.owner, since, until, before_id, limit, visible_to };
    let rows = state.jobs.store().list(&f).await?;
    let next_cursor = (rows.len() == limit as usize).then(|| rows.last().map(|r| r.id.to_string())).flatten();
    let mut items = Vec::with_capacity(rows.len());
    for r in rows {
        items.push(state.jobs.view(r).await?);
    }
    Ok(Json(ExperimentPage { items, next_cursor }))
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct WaitQuery {
    /// Long-poll: wait up to this many seconds (0..=60) for the experiment to end. The
    /// gateway answers early, with the state as it is, when it shuts down.
    #[param(minimum = 0.0, maximum = 60.0)]
    wait: Option<f64>,
}

/// One experiment: status, progress, parameters, verdict, metrics.
#[utoipa::path(get, path = "/api/v1/experiments/{id}", tag = "experiments", params(IdPath, WaitQuery),
    responses((status = 200, body = ExperimentView),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn get_one(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiQuery(q): ApiQuery<WaitQuery>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsRead)?;
    if let Some((rig, rid)) = crate::fleet::parse_id(&id) {
        if state.fleet.is_remote(rig) {
            return super::fleet::forward_get(&state, &p, rig, rid, q.wait).await;
        }
    }
    let (id, _) = visible(&state, &p, &id).await?;
    Ok(Json(record_for(&state, &p, id, q.wait).await?).into_response())
}

/// Carry on with the digital twin: run experiment `id`'s request again on the simulated
/// arm of its rig (the rig's payload, the same gains, trajectory, plant and seed), as a batch
/// job that never touches the arm. For when a real rig faults during a booked slot: its
/// holder keeps working in one request. The owner of the record and staff may; during a slot
/// on the rig, only its holder (and staff), like any run of the rig.
#[utoipa::path(post, path = "/api/v1/experiments/{id}/twin", tag = "experiments", params(IdPath,
        ("Lease-Epoch" = Option<u64>, Header, description = "As for a submission: a stale one is refused (409)")),
    responses(
        (status = 202, body = AcceptedDto, description = "The twin run, queued (`continues` names the record)",
            headers(("location" = String, description = "The twin run's URL"))),
        (status = 403, body = Problem, content_type = "application/problem+json",
            description = "Not the record's owner, or the rig is booked by someone else"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "The record is of a simulated rig or is itself a twin run, or a stale Lease-Epoch"),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "A per-student quota is used up", headers(("retry-after" = u64, description = "Seconds"))),
        (status = 503, body = Problem, content_type = "application/problem+json",
            description = "Shutting down, or a storage fault"),
        (status = 507, body = Problem, content_type = "application/problem+json", description = "Insufficient storage")))]
pub async fn twin(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    headers: HeaderMap,
    Path(id): Path<String>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsWrite)?;
    let (id, row) = owned(&state, &p, &id).await?;
    let mut req: ExperimentRequest = crate::store::rows::column(&row, "request", &row.request)?;
    if req.twin {
        return Err(ApiError::Conflict(format!(
            "experiment {id} is already a run of rig {:?}'s twin: run it again with POST /api/v1/experiments",
            row.rig
        )));
    }
    match state.jobs.rigs().get(&row.rig) {
        Some(r) if r.kind().is_hardware() => {}
        Some(_) => {
            return Err(ApiError::Conflict(format!(
                "experiment {id} ran on the simulated rig {:?}: it has no twin; run it again with POST \
                 /api/v1/experiments",
                row.rig
            )))
        }
        None => {
            return Err(ApiError::Conflict(format!("rig {:?} of experiment {id} is no longer configured", row.rig)))
        }
    }
    req.twin = true;
    req.pacing = crate::dto::RunMode::Batch;
    req.owner = Some(p.name.clone());
    let rig = req.rig.clone();
    let epoch = lease_epoch(&headers)?;
    let ended = match &row.error {
        Some(e) => format!("{}: {e}", row.status.as_str()),
        None => row.status.as_str().to_string(),
    };
    let note = format!("carries on from experiment {id} ({ended}) on the digital twin of rig {rig:?}");
    let target = format!("experiment {} on the twin of {rig}", crate::store::audit::NEW_ID);
    let audit = state.accounts.audit_entry(
        &p.name,
        "experiment.twin",
        Some(&target),
        from(&p).as_deref(),
        Some(&format!("carries on from experiment {id}")),
    );
    let a = state.jobs.submit_noted(req, &p, epoch, Some(note), Some(audit)).await?;
    let new = a.id;
    let body = AcceptedDto {
        id: new,
        status: Status::Queued,
        queue_position: a.queue_position,
        eta_s: state.jobs.eta(new),
        lease_epoch: None,
        links: LinksDto::new(new),
        stability: a.stability,
        derived: a.derived,
        continues: Some(id),
    };
    let loc = format!("/api/v1/experiments/{new}");
    Ok((StatusCode::ACCEPTED, [(header::LOCATION, loc)], Json(body)).into_response())
}

/// Cancel an experiment: a queued one leaves its queue, a running one is stopped safely
/// (the arm ramps down). The record stays, as `cancelled`.
#[utoipa::path(post, path = "/api/v1/experiments/{id}/cancel", tag = "experiments", params(IdPath),
    responses((status = 200, body = ExperimentView, description = "The record after the cancel"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 409, body = Problem, content_type = "application/problem+json", description = "Already ended")))]
pub async fn cancel(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<ExperimentView>> {
    require(&p, Scope::ExperimentsWrite)?;
    let (id, row) = owned(&state, &p, &id).await?;
    state
        .accounts
        .audit(&p.name, "experiment.cancel", Some(&format!("experiment {id}")), from(&p).as_deref(), None)
        .await;
    if row.status.is_terminal() {
        return Err(ApiError::Conflict(format!("experiment {id} has already ended ({})", row.status.as_str())));
    }
    if state.jobs.cancel(id).await? {
        if let Some(h) = state.jobs.handle(id) {
            let mut rx = h.status.subscribe();
            let _ = tokio::time::timeout(Duration::from_secs(5), rx.wait_for(|s| s.is_terminal())).await;
        }
    }
    Ok(Json(view(&state, id).await?))
}

/// Delete a finished experiment: its record, history and samples are removed for good.
/// A queued or running one must be cancelled first (409).
#[utoipa::path(delete, path = "/api/v1/experiments/{id}", tag = "experiments", params(IdPath),
    responses((status = 204, description = "Removed"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "Still queued or running: cancel it first")))]
pub async fn delete(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<StatusCode> {
    require(&p, Scope::ExperimentsWrite)?;
    let (id, row) = owned(&state, &p, &id).await?;
    state
        .accounts
        .audit(&p.name, "experiment.delete", Some(&format!("experiment {id}")), from(&p).as_deref(), None)
        .await;
    if !row.status.is_terminal() {
        return Err(ApiError::Conflict(format!(
            "experiment {id} is {}: cancel it first (POST /api/v1/experiments/{id}/cancel)",
            row.status.as_str()
        )));
    }
    if state.jobs.store().delete(id).await? {
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(ApiError::NotFound(format!("no experiment {id}")))
    }
}

/// Export formats of the samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SampleFormat {
    /// `# key: value` metadata lines, then a header and one line per sample.
    #[default]
    Csv,
    /// `{"metadata": {...}, "samples": [...]}`.
    Json,
    /// MCAP (Foxglove, PlotJuggler): a JSON channel, one message per sample, and the
    /// experiment's metadata record.
    Mcap,
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct SamplesQuery {
    /// csv (default), json or mcap.
    #[param(inline)]
    format: Option<SampleFormat>,
    /// CSV only: `comments` (default: the `# key: value` lines of the metadata, then the
    /// column names) or `none` (the column names alone, for tools that take no comments;
    /// the metadata is in `GET /api/v1/experiments/{id}` and `?format=json`).
    #[param(inline)]
    header: Option<CsvHeader>,
}

/// What comes before a CSV's column names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum CsvHeader {
    #[default]
    Comments,
    None,
}

/// Every 500 Hz sample, streamed, with a metadata header.
#[utoipa::path(get, path = "/api/v1/experiments/{id}/samples", tag = "experiments", params(IdPath, SamplesQuery),
    responses(
        (status = 200, description = "The samples (fields t, seq, theta_t_ref, theta_m_ref, theta_m, theta_t, \
            theta_t_est, gamma_c, voltage, flags; SI units)",
            content((String = "text/csv"), (crate::dto::SampleExport = "application/json"),
                (Vec<u8> = "application/x-mcap"))),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 410, body = Problem, content_type = "application/problem+json",
            description = "The samples were removed by the retention policy (the record stays)"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn samples(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiQuery(q): ApiQuery<SamplesQuery>,
) -> ApiResult<Response> {
    require(&p, Scope::ExperimentsRead)?;
    let (id, row) = visible(&state, &p, &id).await?;
    if let Some(at) = &row.samples_pruned_at {
        return Err(ApiError::Gone(format!(
            "the samples of experiment {id} were removed at {at} by the retention policy \
             (storage.retention_days); its record and metrics are kept (GET /api/v1/experiments/{id})"
        )));
    }
    let meta = crate::export::metadata(&row)?;
    let twin = row.twin.is_some();
    let rows = crate::export::rows_from(state.jobs.store(), &row, 0);
    Ok(match q.format.unwrap_or_default() {
        SampleFormat::Csv => (
            [(header::CONTENT_TYPE, "text/csv; charset=utf-8")],
            crate::export::csv_body((q.header.unwrap_or_default() == CsvHeader::Comments).then_some(meta), twin, rows),
        )
            .into_response(),
        SampleFormat::Json => {
            ([(header::CONTENT_TYPE, "application/json")], crate::export::json_body(meta, rows)).into_response()
        }
        SampleFormat::Mcap => {
            let name = format!("attachment; filename=\"experiment-{id}.mcap\"");
            let video = Some(state.jobs.store().frames(id));
            let run = crate::export::mcap::Run { row, meta, pages: rows, video };
            let body = crate::export::mcap::body(vec![run], None).map_err(|e| ApiError::Internal(e.to_string()))?;
            (
                [
                    (header::CONTENT_TYPE, crate::export::mcap::CONTENT_TYPE.to_string()),
                    (header::CONTENT_DISPOSITION, name),
                ],
                body,
            )
                .into_response()
        }
    })
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct FrfQuery {
    /// The FRF's input signal (default theta_m: with gamma_c, the paper's G2).
    #[param(inline)]
    input: Option<crate::dto::SignalDto>,
    /// The output signal (default gamma_c).
    #[param(inline)]
    output: Option<crate::dto::SignalDto>,
    /// Samples per Welch segment, 64..=65536 and at most half the record (default: the power
    /// of two nearest a sixth of the record).
    #[param(minimum = 64, maximum = 65536)]
    nperseg: Option<u32>,
    /// Highest frequency in the answer, Hz (default 250, the Nyquist frequency).
    #[param(exclusive_minimum = 0.0, maximum = 250.0)]
    f_max_hz: Option<f64>,
}

/// The frequency response of a stored record (Fig. 5): Welch's H1 estimate of `output` over
/// `input` (default theta_m -> gamma_c, the paper's G2), Hann windows with 50 % overlap, and
/// the coherence. Refused (422, naming the reason) for a record that cannot give one: too
/// short, a signal it does not measure, or no excitation in its band: 409, as the record,
/// not the request, is at fault.
#[utoipa::path(get, path = "/api/v1/experiments/{id}/frf", tag = "experiments", params(IdPath, FrfQuery),
    responses((status = 200, body = crate::dto::RecordFrfDto),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "The caller's analysis quota: one at a time, quotas.analyses_per_hour an hour",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Every analysis place is taken; retry"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not visible to the caller"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 410, body = Problem, content_type = "application/problem+json", description = "Samples pruned"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "The record cannot give an FRF (too short, not measured, not excited: the detail says why), or it has not ended"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A bad parameter")))]
pub async fn frf(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiQuery(q): ApiQuery<FrfQuery>,
) -> ApiResult<Json<crate::dto::RecordFrfDto>> {
    require(&p, Scope::ExperimentsRead)?;
    let (id, row) = visible(&state, &p, &id).await?;
    let _place = state.jobs.heavy().enter(&p, "a record's FRF").await?;
    if !row.status.is_terminal() {
        return Err(ApiError::Conflict(format!(
            "experiment {id} is {}: its FRF is estimated once it ends",
            row.status.as_str()
        )));
    }
    let f_max = q.f_max_hz.unwrap_or(250.0);
    if !(f_max.is_finite() && f_max > 0.0 && f_max <= 250.0) {
        return Err(ApiError::invalid("f_max_hz", format!("must be in (0, 250] Hz, got {f_max}")));
    }
    let (input, output) =
        (q.input.unwrap_or(crate::dto::SignalDto::ThetaM), q.output.unwrap_or(crate::dto::SignalDto::GammaC));
    let r = crate::workflow::frf::record_frf(state.jobs.store(), &row, input, output, q.nperseg).await?;
    let keep = r.est.frequency_hz.iter().take_while(|f| **f <= f_max + 1e-9).count();
    let e = &r.est;
    Ok(Json(crate::dto::RecordFrfDto {
        experiment: id,
        input,
        output,
        estimator: "H1 (Welch)".into(),
        window: "hann".into(),
        overlap: 0.5,
        nperseg: r.nperseg as u32,
        segments: e.segments as u32,
        sample_rate_hz: 1.0 / rt_core::params::TS,
        resolution_hz: 1.0 / (rt_core::params::TS * r.nperseg as f64),
        frequency_hz: e.frequency_hz[..keep].to_vec(),
        magnitude_db: e.h[..keep].iter().map(|h| 20.0 * h.norm().log10()).collect(),
        phase_deg: e.h[..keep].iter().map(|h| h.arg().to_degrees()).collect(),
        coherence: e.coherence[..keep].to_vec(),
    }))
}

/// Replay a stored record: run its request again (every default and the seed are stored
/// with it) and compare the samples with the record's bit for bit (the host's timing flag
/// aside) and by digest. A simulated record is deterministic, so the verdict is
/// "identical", or "model-changed" when the record was made by another version of the
/// simulation, or "different" (a fault: report it). A run on a real arm cannot be replayed
/// (409); its twin can.
#[utoipa::path(post, path = "/api/v1/experiments/{id}/replay", tag = "experiments", params(IdPath),
    responses((status = 200, body = crate::dto::ReplayDto),
        (status = 429, body = Problem, content_type = "application/problem+json",
            description = "The caller's analysis quota: one at a time, quotas.analyses_per_hour an hour",
            headers(("retry-after" = u64, description = "Seconds to wait"))),
        (status = 503, body = Problem, content_type = "application/problem+json", description = "Every analysis place is taken; retry"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "Not visible to the caller"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 409, body = Problem, content_type = "application/problem+json",
            description = "Not ended yet, or a run on a real arm")))]
pub async fn replay(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
) -> ApiResult<Json<crate::dto::ReplayDto>> {
    require(&p, Scope::ExperimentsWrite)?;
    let (_, row) = visible(&state, &p, &id).await?;
    let _place = state.jobs.heavy().enter(&p, "a replay").await?;
    let hardware = state.jobs.rigs().get(&row.rig).is_some_and(|r| r.kind().is_hardware());
    Ok(Json(crate::workflow::replay::replay(state.jobs.store(), &row, hardware).await?))
}

/// Path parameters of a share: an experiment id and a user name. For the OpenAPI document only.
#[derive(Debug, IntoParams)]
#[into_params(parameter_in = Path)]
#[allow(dead_code)]
pub struct SharePath {
    /// Experiment id (positive integer).
    #[param(minimum = 1)]
    id: i64,
    /// A user name.
    user: String,
}

/// Share an experiment with another user, who may then read it (record, samples, live
/// events), never cancel or delete it. The owner and staff may share.
#[utoipa::path(post, path = "/api/v1/experiments/{id}/shares", tag = "experiments", params(IdPath),
    request_body = crate::dto::ShareRequest,
    responses((status = 200, body = crate::dto::SharesDto, description = "Who it is shared with now"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 413, body = Problem, content_type = "application/problem+json", description = "Body too large"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "No such user")))]
pub async fn share(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path(id): Path<String>,
    ApiJson(req): ApiJson<crate::dto::ShareRequest>,
) -> ApiResult<Json<crate::dto::SharesDto>> {
    require(&p, Scope::ExperimentsWrite)?;
    let (id, _) = owned(&state, &p, &id).await?;
    if !state.accounts.user_exists(&req.user).await? {
        return Err(ApiError::invalid("user", format!("no user {:?}", req.user)));
    }
    state.accounts.share(id, &req.user).await?;
    state.live.share(id, &req.user);
    let target = format!("experiment {id}");
    state.accounts.audit(&p.name, "experiment.share", Some(&target), from(&p).as_deref(), Some(&req.user)).await;
    Ok(Json(crate::dto::SharesDto { experiment: id, users: state.jobs.store().shares(id).await? }))
}

/// Stop sharing an experiment with a user.
#[utoipa::path(delete, path = "/api/v1/experiments/{id}/shares/{user}", tag = "experiments", params(SharePath),
    responses((status = 204, description = "No longer shared"),
        (status = 404, body = Problem, content_type = "application/problem+json",
            description = "No such experiment, or not shared with that user")))]
pub async fn unshare(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    Path((id, user)): Path<(String, String)>,
) -> ApiResult<StatusCode> {
    require(&p, Scope::ExperimentsWrite)?;
    let (id, _) = owned(&state, &p, &id).await?;
    if !state.accounts.unshare(id, &user).await? {
        return Err(ApiError::NotFound(format!("experiment {id} is not shared with {user:?}")));
    }
    state.live.unshare(id, &user);
    let target = format!("experiment {id}");
    state.accounts.audit(&p.name, "experiment.unshare", Some(&target), from(&p).as_deref(), Some(&user)).await;
    Ok(StatusCode::NO_CONTENT)
}
