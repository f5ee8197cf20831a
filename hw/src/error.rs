//! The crate's one error type: a setting out of its range, named by its field, as the
//! gateway's config and the emulator's flags report it.

/// A calibration, fault or emulator setting that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum HwError {
    /// `field` is out of its allowed range, or unknown; `reason` says what is allowed.
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
}

impl HwError {
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Invalid { field: field.into(), reason: reason.into() }
    }
}
