//! `GET /api/v1/health` and `GET /api/v1/storage`.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// One health check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct HealthCheckDto {
    pub ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// A rig's loop, as the health check sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RigHealthDto {
    pub id: String,
    /// The loop ticked within the last second.
    pub ok: bool,
    /// idle, arming, running, settling, stopping, faulted.
    pub state: String,
    pub ticks: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// The Zenoh session, as the health check sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ZenohHealthDto {
    /// peer, client or off.
    pub mode: String,
    /// The session is open.
    pub session: bool,
    /// As configured: a peer's session is open (a client waiting for its router is still ok).
    pub ok: bool,
    pub routers: u64,
    pub peers: u64,
}

/// `GET /api/v1/health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct HealthDto {
    /// "ready" or "unavailable".
    pub status: String,
    /// The process answers (always true in an answer).
    pub live: bool,
    /// Every check passed (and the gateway is not shutting down).
    pub ready: bool,
    /// The checks that failed, by name ("database", "storage", "rigs", "zenoh", "closing").
    pub failing: Vec<String>,
    /// The details below are for staff (a credential with `ops:read`); an anonymous caller
    /// (a load balancer) gets the status and the names of the failing checks only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<String>,
    /// The database takes a write.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub database: Option<HealthCheckDto>,
    /// Free space above the watermark, and no storage fault.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub storage: Option<StorageHealthDto>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rigs: Option<Vec<RigHealthDto>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zenoh: Option<ZenohHealthDto>,
}

/// `GET /api/v1/storage`: the figures to plan a disk with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StorageDto {
    pub data_dir: String,
    /// Free bytes on the data directory's filesystem.
    pub free_bytes: u64,
    /// New records are refused (507) when they would leave less than this free.
    pub min_free_bytes: u64,
    /// Bytes promised to records queued or running.
    pub promised_bytes: u64,
    /// The reserve file is in place.
    pub reserve: bool,
    pub database_bytes: u64,
    /// The write-ahead log now; it is cut back to `wal_limit_bytes` after each checkpoint
    /// (it can only grow past that while another process holds a read transaction open).
    pub wal_bytes: u64,
    pub wal_limit_bytes: u64,
    /// What a stored sample costs, bytes (as admission counts it).
    pub bytes_per_sample: u64,
    /// What a minute of 500 Hz record costs, bytes.
    pub bytes_per_minute_of_record: u64,
    /// Samples older than this many days are removed (records kept); absent: kept forever.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub retention_days: Option<u32>,
    /// Largest storage per owner, bytes; absent: unlimited.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quota_bytes_per_owner: Option<u64>,
    /// The storage fault now, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    /// Largest first.
    pub owners: Vec<OwnerUsageDto>,
}

/// What one owner's records take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct OwnerUsageDto {
    pub owner: String,
    pub experiments: u64,
    /// Samples stored (pruned ones not counted).
    pub stored_samples: u64,
    /// Estimated bytes, as the quota counts them.
    pub bytes: u64,
}

/// The data directory's state in `GET /api/v1/health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StorageHealthDto {
    pub ok: bool,
    /// Free bytes on the data directory's filesystem.
    pub free_bytes: u64,
    /// New records are refused below this (`storage.min_free_mb`).
    pub min_free_bytes: u64,
    /// Bytes promised to records queued or running.
    pub promised_bytes: u64,
    /// The reserve file is in place (it is released at the first "disk full").
    pub reserve: bool,
    /// The storage fault now: full, io, read_only, busy, corrupt or other.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    /// Why it is not ok.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}
