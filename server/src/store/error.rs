//! What can go wrong in the store, typed: the HTTP layer maps each kind to one answer.

/// A store failure.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// SQLite or the connection failed (I/O, full disk, busy, ...).
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    /// The writer task is gone (the gateway is stopping).
    #[error("the store is closed")]
    Closed,
    /// A stored value does not decode: a column written by something else, or damaged.
    #[error("stored {what} of experiment {id} does not decode: {detail}")]
    Corrupt { id: i64, what: &'static str, detail: String },
    /// A write failed inside the writer's transaction.
    #[error("write failed: {0}")]
    Write(String),
}

pub type StoreResult<T> = Result<T, StoreError>;
