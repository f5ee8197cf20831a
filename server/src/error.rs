//! One error type for the whole API, rendered as RFC 9457 problem+json.
//!
//! Internal failures (database, I/O) are logged with their detail and answered with a
//! generic 500 that hides it; client errors say exactly what to change, with the field path
//! for validation errors.

use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;

/// problem+json body.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Problem {
    /// A URI naming the problem kind.
    #[serde(rename = "type")]
    pub kind: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    /// For validation errors: the field path, e.g. `gains.alpha`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{0}")]
    BadRequest(String),
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    PayloadTooLarge(String),
    #[error("{0}")]
    Unsupported(String),
    #[error("service unavailable: {0}")]
    Unavailable(String),
    #[error("internal error: {0}")]
    Internal(String),
}

impl From<rt_core::error::ParamError> for ApiError {
    fn from(e: rt_core::error::ParamError) -> Self {
        Self::Invalid { field: e.field, reason: e.reason }
    }
}

impl From<sqlx::Error> for ApiError {
    fn from(e: sqlx::Error) -> Self {
        Self::Internal(format!("database: {e}"))
    }
}

impl ApiError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid { field: field.into(), reason: reason.into() }
    }

    pub fn status(&self) -> StatusCode {
        match self {
            Self::BadRequest(_) => StatusCode::BAD_REQUEST,
            Self::Invalid { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            Self::Unsupported(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    pub fn problem(&self) -> Problem {
        let status = self.status();
        let (slug, detail, field) = match self {
            Self::BadRequest(d) => ("bad-request", d.clone(), None),
            Self::Invalid { field, reason } => ("validation", format!("{field}: {reason}"), Some(field.clone())),
            Self::NotFound(d) => ("not-found", d.clone(), None),
            Self::Conflict(d) => ("conflict", d.clone(), None),
            Self::PayloadTooLarge(d) => ("payload-too-large", d.clone(), None),
            Self::Unsupported(d) => ("unsupported-media-type", d.clone(), None),
            Self::Unavailable(d) => ("unavailable", d.clone(), None),
            Self::Internal(_) => ("internal", "internal error; see the gateway's log".to_string(), None),
        };
        Problem {
            kind: format!("https://rig-gateway.invalid/problems/{slug}"),
            title: status.canonical_reason().unwrap_or("error").to_string(),
            status: status.as_u16(),
            detail,
            field,
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        if let Self::Internal(detail) = &self {
            tracing::error!(%detail, "internal error");
        }
        let p = self.problem();
        let body = serde_json::to_vec(&p).unwrap_or_default();
        (self.status(), [(header::CONTENT_TYPE, "application/problem+json")], body).into_response()
    }
}

pub type ApiResult<T> = Result<T, ApiError>;
