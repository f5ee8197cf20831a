//! The store's rows, as plain structs: what a new experiment is, what a stored one is, how
//! one ends, and how to filter a list. JSON columns stay strings here; the jobs layer
//! decodes them (and reports a corrupt one as such).

use super::error::StoreError;
use crate::domain::{ExperimentId, Status};

/// A new experiment row.
#[derive(Debug, Clone)]
pub struct NewExperiment {
    pub rig: String,
    pub owner: String,
    pub pacing: String,
    pub request: String,
    pub derived: String,
    pub stability: String,
    pub ticks: u64,
    /// Detail of its first ("queued") status, e.g. which run a twin run carries on from.
    pub note: Option<String>,
    /// The audit-log entry of its submission, stored in the same transaction.
    pub audit: Option<super::AuditEntry>,
}

/// A record with what its view shows beside it ([`super::Store::get_viewed`]).
#[derive(Debug, Clone)]
pub struct Viewed {
    pub row: ExperimentRow,
    /// (status, at, detail), oldest first.
    pub history: Vec<(Status, String, Option<String>)>,
    /// Who it is shared with, by name.
    pub shared_with: Vec<String>,
}

/// An experiment row.
#[derive(Debug, Clone)]
pub struct ExperimentRow {
    pub id: ExperimentId,
    pub rig: String,
    pub owner: String,
    pub pacing: String,
    pub status: Status,
    pub request: String,
    pub derived: String,
    pub stability: String,
    pub metrics: Option<String>,
    pub timing: Option<String>,
    pub error: Option<String>,
    pub ticks: u64,
    pub sample_count: u64,
    pub created_at: String,
    pub started_at: Option<String>,
    pub finished_at: Option<String>,
    /// When the retention policy removed the samples (the record stays).
    pub samples_pruned_at: Option<String>,
    /// The digital twin's summary (JSON), on records of real rigs.
    pub twin: Option<String>,
    /// Samples of the twin's prediction stored.
    pub twin_count: u64,
    /// rt-core's MODEL_VERSION when it was made (None: made before replay existed).
    pub model_version: Option<String>,
    /// SHA-256 of its samples, written with its end (see `blocks::Digest`).
    pub digest: Option<String>,
    /// The gateway's version that made it.
    pub version: String,
}

/// The end of an experiment, written in one transaction.
#[derive(Debug, Clone)]
pub struct Finish {
    pub status: Status,
    pub detail: Option<String>,
    pub metrics: Option<String>,
    pub timing: Option<String>,
    pub error: Option<String>,
    /// The digital twin's prediction, stored with the end (records of real rigs).
    pub twin: Option<TwinWrite>,
}

/// A twin's prediction as the store writes it: its summary (JSON) and its samples.
#[derive(Clone)]
pub struct TwinWrite {
    pub summary: String,
    pub samples: Vec<rt_core::sample::Sample>,
}

impl std::fmt::Debug for TwinWrite {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TwinWrite").field("summary", &self.summary).field("samples", &self.samples.len()).finish()
    }
}

/// List filters.
#[derive(Debug, Clone, Default)]
pub struct ListFilter {
    pub rig: Option<String>,
    pub status: Option<Status>,
    pub owner: Option<String>,
    pub since: Option<String>,
    pub until: Option<String>,
    /// Only ids below this (cursor).
    pub before_id: Option<ExperimentId>,
    pub limit: u32,
    /// Only what this user may see: their own experiments and those shared with them.
    pub visible_to: Option<String>,
}

/// Decodes one JSON column of a stored row; a damaged one is a `Corrupt` store error.
pub(crate) fn column<T: serde::de::DeserializeOwned>(
    row: &ExperimentRow,
    what: &'static str,
    text: &str,
) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::Corrupt { id: row.id.0, what, detail: e.to_string() })
}
