//! One error type for the whole API, rendered as RFC 9457 problem+json.
//!
//! Every module below the HTTP layer has its own typed error (`StoreError`, `RigError`,
//! `JobError`, rt-core's `ParamError`); each converts into [`ApiError`] here with `From`, so
//! the same fault gets the same answer on every route. Internal failures (database, I/O,
//! a corrupt stored value) are logged with their detail and answered with a generic 500 that
//! hides it; client errors say exactly what to change, with the field path for validation
//! errors.

pub use crate::dto::Problem;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};

#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("{0}")]
    BadRequest(String),
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    /// 401: no credential, or a bad one.
    #[error("{0}")]
    Unauthenticated(String),
    /// 403: a known caller who may not do this; the detail says why.
    #[error("{0}")]
    Forbidden(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    /// 410: it existed and was removed on purpose (pruned samples).
    #[error("{0}")]
    Gone(String),
    #[error("{0}")]
    PayloadTooLarge(String),
    #[error("{0}")]
    Unsupported(String),
    #[error("service unavailable: {0}")]
    Unavailable(String),
    /// 429: too many attempts; retry after this many seconds.
    #[error("{detail}")]
    TooMany { detail: String, retry_after_s: u64 },
    /// 507: the disk is full or a record would not fit above the watermark.
    #[error("insufficient storage: {0}")]
    InsufficientStorage(String),
    #[error("internal error: {0}")]
    Internal(String),
}

impl From<rt_core::error::ParamError> for ApiError {
    fn from(e: rt_core::error::ParamError) -> Self {
        Self::Invalid { field: e.field, reason: e.reason }
    }
}

impl From<crate::workflow::WorkflowError> for ApiError {
    fn from(e: crate::workflow::WorkflowError) -> Self {
        use crate::workflow::WorkflowError as W;
        match e {
            W::Invalid { field, reason } => Self::Invalid { field, reason },
            W::Unfit(m) => Self::Conflict(m),
            W::Gone(m) => Self::Gone(m),
            W::NotFound(m) => Self::NotFound(m),
            W::Forbidden(m) => Self::Forbidden(m),
            W::Store(s) => s.into(),
        }
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        use crate::store::{Fault, StoreError};
        match e {
            StoreError::Closed => Self::Unavailable("the gateway is shutting down".into()),
            StoreError::NoSpace(_) | StoreError::Quota { .. } => Self::InsufficientStorage(e.to_string()),
            other => match other.fault() {
                Some(Fault::Full) => Self::InsufficientStorage(format!(
                    "{}: nothing new is accepted until space is freed in the data directory",
                    Fault::Full.cause()
                )),
                Some(f) => {
                    tracing::warn!(error = %other, "storage fault");
                    Self::Unavailable(format!("{}; try again later", f.cause()))
                }
                None => Self::Internal(other.to_string()),
            },
        }
    }
}

impl From<crate::auth::AuthError> for ApiError {
    fn from(e: crate::auth::AuthError) -> Self {
        use crate::auth::AuthError;
        match e {
            AuthError::Unauthenticated(d) => Self::Unauthenticated(d),
            AuthError::Invalid { field, reason } => Self::Invalid { field: field.into(), reason },
            AuthError::Exists(_) => Self::Conflict(e.to_string()),
            AuthError::NoUser(_) => Self::NotFound(e.to_string()),
            AuthError::Db(d) => crate::store::StoreError::from(d).into(),
            AuthError::Store(s) => s.into(),
            AuthError::Busy => Self::Unavailable(e.to_string()),
        }
    }
}

impl From<crate::classes::ClassError> for ApiError {
    fn from(e: crate::classes::ClassError) -> Self {
        use crate::classes::ClassError as C;
        match e {
            C::Invalid { field, reason } => Self::Invalid { field, reason },
            C::NotFound(m) => Self::NotFound(m),
            C::Conflict(m) => Self::Conflict(m),
            C::Db(d) => crate::store::StoreError::from(d).into(),
            C::Store(s) => s.into(),
        }
    }
}

impl From<crate::lti::LtiError> for ApiError {
    fn from(e: crate::lti::LtiError) -> Self {
        use crate::lti::LtiError as L;
        match e {
            L::Refused(m) => Self::Unauthenticated(m),
            L::Unknown(m) => Self::Forbidden(m),
            L::Invalid { field, reason } => Self::Invalid { field: field.into(), reason },
            L::Platform(m) => Self::Unavailable(format!("the LMS: {m}")),
            L::Internal(m) => Self::Internal(m),
        }
    }
}

impl From<crate::auth::sso::SsoError> for ApiError {
    fn from(e: crate::auth::sso::SsoError) -> Self {
        use crate::auth::sso::SsoError as S;
        match e {
            S::Refused(m) => Self::Unauthenticated(m),
            S::Provider(m) => Self::Unavailable(format!("the sign-in provider: {m}")),
        }
    }
}

impl From<crate::booking::BookingError> for ApiError {
    fn from(e: crate::booking::BookingError) -> Self {
        use crate::booking::BookingError;
        match e {
            BookingError::Overlap(d) | BookingError::Ended(d) => Self::Conflict(d),
            BookingError::Policy { field, reason } => Self::Invalid { field: field.into(), reason },
            BookingError::NotFound(id) => Self::NotFound(format!("no booking {id}")),
            BookingError::Db(d) => crate::store::StoreError::from(d).into(),
            BookingError::Store(s) => s.into(),
        }
    }
}

impl From<crate::rig::RigError> for ApiError {
    fn from(e: crate::rig::RigError) -> Self {
        use crate::rig::RigError;
        match e {
            RigError::QueueFull => Self::Unavailable(e.to_string()),
            RigError::Busy { .. } | RigError::NothingToClear { .. } => Self::Conflict(e.to_string()),
        }
    }
}

impl From<crate::jobs::JobError> for ApiError {
    fn from(e: crate::jobs::JobError) -> Self {
        use crate::jobs::JobError;
        match e {
            JobError::ShuttingDown => Self::Unavailable(e.to_string()),
            JobError::Busy(d) => Self::Unavailable(d),
            JobError::Invalid { field, reason } => Self::Invalid { field, reason },
            JobError::Conflict(d) => Self::Conflict(d),
            JobError::Forbidden(d) => Self::Forbidden(d),
            JobError::TooMany { detail, retry_after_s } => Self::TooMany { detail, retry_after_s },
            JobError::Store(s) => s.into(),
            JobError::Internal(d) => Self::Internal(d),
        }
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
            Self::Unauthenticated(_) => StatusCode::UNAUTHORIZED,
            Self::Forbidden(_) => StatusCode::FORBIDDEN,
            Self::NotFound(_) => StatusCode::NOT_FOUND,
            Self::Conflict(_) => StatusCode::CONFLICT,
            Self::Gone(_) => StatusCode::GONE,
            Self::PayloadTooLarge(_) => StatusCode::PAYLOAD_TOO_LARGE,
            Self::Unsupported(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Self::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            Self::InsufficientStorage(_) => StatusCode::INSUFFICIENT_STORAGE,
            Self::TooMany { .. } => StatusCode::TOO_MANY_REQUESTS,
            Self::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    pub fn problem(&self) -> Problem {
        let status = self.status();
        let (slug, detail, field) = match self {
            Self::BadRequest(d) => ("bad-request", d.clone(), None),
            Self::Invalid { field, reason } => ("validation", format!("{field}: {reason}"), Some(field.clone())),
            Self::Unauthenticated(d) => ("unauthenticated", d.clone(), None),
            Self::Forbidden(d) => ("forbidden", d.clone(), None),
            Self::NotFound(d) => ("not-found", d.clone(), None),
            Self::Conflict(d) => ("conflict", d.clone(), None),
            Self::Gone(d) => ("gone", d.clone(), None),
            Self::PayloadTooLarge(d) => ("payload-too-large", d.clone(), None),
            Self::Unsupported(d) => ("unsupported-media-type", d.clone(), None),
            Self::Unavailable(d) => ("unavailable", d.clone(), None),
            Self::InsufficientStorage(d) => ("insufficient-storage", d.clone(), None),
            Self::TooMany { detail, .. } => ("too-many-requests", detail.clone(), None),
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
        let mut r = (self.status(), [(header::CONTENT_TYPE, PROBLEM_JSON)], body).into_response();
        if let Self::TooMany { retry_after_s, .. } = &self {
            r.headers_mut().insert(header::RETRY_AFTER, header::HeaderValue::from(*retry_after_s));
        }
        if matches!(self, Self::Unauthenticated(_)) {
            r.headers_mut()
                .insert(header::WWW_AUTHENTICATE, header::HeaderValue::from_static("Bearer realm=\"rig-gateway\""));
        }
        r
    }
}

pub type ApiResult<T> = Result<T, ApiError>;

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";
