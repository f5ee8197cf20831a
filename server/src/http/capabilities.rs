//! `POST /api/v1/zenoh/capabilities`: a short-lived capability to read one stored record
//! over Zenoh (`auth/capability.rs`, TELEMETRY.md "Zenoh"). API tokens are not accepted in
//! Zenoh selectors: another participant of the network can read a selector.

use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::error::{ApiError, ApiResult, Problem};
use super::extract::ApiJson;
use crate::auth::Principal;
use crate::domain::ExperimentId;
use crate::state::AppState;

/// What the capability is for.
#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CapabilityRequest {
    /// The experiment whose record and samples it reads.
    #[schema(minimum = 1)]
    #[serde(deserialize_with = "crate::dto::integer::de")]
    pub experiment: i64,
}

/// A capability and how to use it.
#[derive(Debug, Serialize, ToSchema)]
pub struct CapabilityDto {
    /// For the selector parameter `cap` (`...?cap=CAPABILITY`).
    pub capability: String,
    /// Hex. Each reply's attachment is HMAC-SHA256 of its payload under this key (decoded
    /// from hex); a reply whose attachment does not match is not the gateway's.
    pub reply_key: String,
    pub expires_at: String,
    pub experiment: i64,
    pub rig: String,
    /// The selectors of the record and of its samples, ready to use.
    pub record_selector: String,
    pub samples_selector: String,
}

/// A capability to read one experiment's record and samples over Zenoh for 10 minutes.
#[utoipa::path(post, path = "/api/v1/zenoh/capabilities", tag = "live", request_body = CapabilityRequest,
    responses((status = 201, body = CapabilityDto, description = "The capability and its reply key"),
        (status = 400, body = Problem, content_type = "application/problem+json", description = "Malformed JSON"),
        (status = 403, body = Problem, content_type = "application/problem+json", description = "The record is not visible to the caller"),
        (status = 404, body = Problem, content_type = "application/problem+json", description = "No such experiment"),
        (status = 415, body = Problem, content_type = "application/problem+json", description = "Not JSON"),
        (status = 422, body = Problem, content_type = "application/problem+json", description = "A field is invalid")))]
pub async fn mint(
    State(state): State<AppState>,
    Extension(p): Extension<Principal>,
    ApiJson(r): ApiJson<CapabilityRequest>,
) -> ApiResult<Response> {
    let id = ExperimentId(r.experiment);
    if r.experiment < 1 {
        return Err(ApiError::invalid("experiment", format!("must be a positive integer, got {}", r.experiment)));
    }
    let row = state.jobs.store().get(id).await?.ok_or_else(|| ApiError::NotFound(format!("no experiment {id}")))?;
    super::access::require_visible(&state, &p, &row.owner, id).await?;
    let m = state.capabilities.mint(p.user_id, r.experiment, &row.rig, crate::time::now_ms());
    let prefix = &state.config.zenoh_prefix;
    let expires = jiff::Timestamp::from_millisecond(m.expires_ms).map(|t| t.to_string()).unwrap_or_default();
    let dto = CapabilityDto {
        record_selector: format!("{prefix}/rigs/{}/experiments/{}?cap={}", row.rig, r.experiment, m.capability),
        samples_selector: format!(
            "{prefix}/rigs/{}/experiments/{}/samples?cap={}",
            row.rig, r.experiment, m.capability
        ),
        capability: m.capability,
        reply_key: m.reply_key,
        expires_at: expires,
        experiment: r.experiment,
        rig: row.rig,
    };
    Ok((StatusCode::CREATED, Json(dto)).into_response())
}
