//! Why a job could not be taken or recorded.

use rt_core::error::ParamError;

use crate::store::StoreError;

#[derive(Debug, thiserror::Error)]
pub enum JobError {
    #[error("the gateway is shutting down")]
    ShuttingDown,
    /// A field is out of range or refused (the stability gate), named by its JSON path.
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    /// The rig's state does not allow it (e.g. another payload is mounted).
    #[error("{0}")]
    Conflict(String),
    /// The caller may not do this now (someone else's slot); the detail says why (403).
    #[error("{0}")]
    Forbidden(String),
    /// A per-user quota is used up (429): retry after this many seconds.
    #[error("{detail}")]
    TooMany { detail: String, retry_after_s: u64 },
    /// Every place for heavy work is taken (503); try again shortly.
    #[error("{0}")]
    Busy(String),
    #[error(transparent)]
    Store(#[from] StoreError),
    /// A bug or a panic below us; logged, never shown to clients.
    #[error("{0}")]
    Internal(String),
}

impl JobError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid { field: field.into(), reason: reason.into() }
    }
}

impl From<ParamError> for JobError {
    fn from(e: ParamError) -> Self {
        Self::Invalid { field: e.field, reason: e.reason }
    }
}

pub type JobResult<T> = Result<T, JobError>;
