//! The paper's workflow on stored records (issue 15): estimate a record's FRF ([`frf`]),
//! identify the arm from it ([`identify`]), run a record again and check it bit for bit
//! ([`replay`]), and choose the IRC gains for the best damping over the payload range
//! ([`tune`]), and design the experiment that identifies an arm best ([`design`], issue 26).
//!
//! Pure computation lives in rt-core (`analysis::welch`, `analysis::identify`); this layer
//! reads the record from the store, checks that it can give what is asked (long enough,
//! excited, measured) and says why not in terms of the record, and stores what it makes.

pub mod design;
pub mod frf;
pub mod identify;
pub mod replay;
pub mod tune;

use crate::store::StoreError;

/// Why a record cannot give what was asked.
#[derive(Debug, thiserror::Error)]
pub enum WorkflowError {
    /// A parameter, or the record itself (`field` "experiment"), is unfit; the reason says why.
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    /// The record cannot give what is asked (too short, not measured, not excited, too few
    /// points in the band): a conflict with the record, not a bad request (409).
    #[error("{0}")]
    Unfit(String),
    /// The samples were removed by the retention policy.
    #[error("{0}")]
    Gone(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    Forbidden(String),
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl WorkflowError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid { field: field.into(), reason: reason.into() }
    }
}

impl From<rt_core::error::ParamError> for WorkflowError {
    fn from(e: rt_core::error::ParamError) -> Self {
        Self::Invalid { field: e.field, reason: e.reason }
    }
}
