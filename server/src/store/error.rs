//! What can go wrong in the store, typed: the HTTP layer maps each kind to one answer.

use super::fault::Fault;
use super::space::NoSpace;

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
    /// The storage failed (full, I/O, read-only, busy, damaged): see [`Fault`].
    #[error("{}: {detail}", fault.cause())]
    Fault { fault: Fault, detail: String },
    /// The database file is not one the gateway may open (another program's, damaged).
    #[error("{0}")]
    Refused(Box<super::integrity::Refusal>),
    /// A new record would not fit above the free-space watermark.
    #[error("{0}")]
    NoSpace(NoSpace),
    /// A new record would take its owner past their quota.
    #[error(
        "storage quota: owner {owner:?} has {:.1} MB of records (queued and running ones included) and this one \
         needs {:.1} MB, over the {:.1} MB each owner may keep (storage.quota_mb_per_owner); delete old \
         experiments (DELETE /api/v1/experiments/{{id}}) or ask an instructor",
        *used as f64 / 1e6, *needed as f64 / 1e6, *quota as f64 / 1e6
    )]
    Quota { owner: String, used: u64, needed: u64, quota: u64 },
    /// A command other than `serve` was pointed at a directory without a gateway database.
    #[error(
        "no gateway database in {}: this is not a gateway's data directory; pass --data-dir (or \
         RIG_GATEWAY_DATA_DIR, or --config with its data_dir) with the one the gateway serves from (a \
         systemd install: --data-dir /var/lib/rig-gateway, as the rig-gateway user); a new gateway makes its \
         database at its first start (or `user add --init` / `user import --init` before it)",
        .0.display()
    )]
    NoDatabase(std::path::PathBuf),
}

impl StoreError {
    /// The storage fault behind this error, if it is one.
    pub fn fault(&self) -> Option<Fault> {
        match self {
            Self::Fault { fault, .. } => Some(*fault),
            Self::NoSpace(_) | Self::Quota { .. } => Some(Fault::Full),
            Self::Db(e) => match Fault::of(e) {
                Fault::Other => None,
                f => Some(f),
            },
            _ => None,
        }
    }
}

pub type StoreResult<T> = Result<T, StoreError>;
