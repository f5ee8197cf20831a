//! Why a booking was refused: every layer below HTTP names its own errors.

/// Why a booking was refused.
#[derive(Debug, thiserror::Error)]
pub enum BookingError {
    /// Another live booking of the rig overlaps (409).
    #[error("{0}")]
    Overlap(String),
    /// A policy (slot length, horizon, bookings per student) says no (422, naming the field).
    #[error("{field}: {reason}")]
    Policy { field: &'static str, reason: String },
    #[error("no booking {0}")]
    NotFound(i64),
    /// The booking has ended or was cancelled (409).
    #[error("{0}")]
    Ended(String),
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    /// A write the store could not make (a storage fault, or the gateway stopping).
    #[error("{0}")]
    Store(#[from] crate::store::StoreError),
}
