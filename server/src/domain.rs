//! The experiment's own vocabulary, below the store and the wire: how a run is carried out
//! (its [`RunMode`]) and where it stands ([`Status`]). The store keeps them as their
//! `as_str` names; the API shows them as the same lowercase words.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// How an experiment runs: its run mode (the request's `pacing` field). Not to be confused
/// with how a rig's loop is clocked (`config::RigPacing`, `rt_core::rt::Pacing`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RunMode {
    /// As fast as the CPU allows, concurrently with other batch jobs (simulated rigs).
    #[default]
    Batch,
    /// Paced at 500 Hz through the rig's real-time loop, one at a time, like the real arm.
    Realtime,
}

impl RunMode {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Batch => "batch",
            Self::Realtime => "realtime",
        }
    }
}

/// Status of an experiment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
    Aborted,
}

impl std::str::FromStr for Status {
    type Err = ();
    fn from_str(s: &str) -> Result<Self, ()> {
        Ok(match s {
            "queued" => Self::Queued,
            "running" => Self::Running,
            "succeeded" => Self::Succeeded,
            "failed" => Self::Failed,
            "cancelled" => Self::Cancelled,
            "aborted" => Self::Aborted,
            _ => return Err(()),
        })
    }
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Succeeded => "succeeded",
            Self::Failed => "failed",
            Self::Cancelled => "cancelled",
            Self::Aborted => "aborted",
        }
    }
    pub fn is_terminal(self) -> bool {
        !matches!(self, Self::Queued | Self::Running)
    }
}

/// An experiment's id as the gateway knows it: its record's row id (positive, `i64` as
/// SQLite keeps it, a plain integer on the wire). rt-core's loop carries ids as `u64` with 0
/// for "no experiment"; [`ExperimentId::to_loop`] and [`ExperimentId::from_loop`] are the
/// only place the two conventions meet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct ExperimentId(pub i64);

// SQLite stores it as its INTEGER: what `#[derive(sqlx::Type)] #[sqlx(transparent)]` would
// write, by hand so that the build needs no sqlx macros (see `store/schema.rs`).
impl sqlx::Type<sqlx::Sqlite> for ExperimentId {
    fn type_info() -> sqlx::sqlite::SqliteTypeInfo {
        <i64 as sqlx::Type<sqlx::Sqlite>>::type_info()
    }

    fn compatible(ty: &sqlx::sqlite::SqliteTypeInfo) -> bool {
        <i64 as sqlx::Type<sqlx::Sqlite>>::compatible(ty)
    }
}

impl<'q> sqlx::Encode<'q, sqlx::Sqlite> for ExperimentId {
    fn encode_by_ref(
        &self,
        buf: &mut <sqlx::Sqlite as sqlx::Database>::ArgumentBuffer<'q>,
    ) -> Result<sqlx::encode::IsNull, sqlx::error::BoxDynError> {
        <i64 as sqlx::Encode<'q, sqlx::Sqlite>>::encode_by_ref(&self.0, buf)
    }
}

impl<'r> sqlx::Decode<'r, sqlx::Sqlite> for ExperimentId {
    fn decode(value: sqlx::sqlite::SqliteValueRef<'r>) -> Result<Self, sqlx::error::BoxDynError> {
        <i64 as sqlx::Decode<'r, sqlx::Sqlite>>::decode(value).map(Self)
    }
}

impl std::fmt::Display for ExperimentId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

impl ExperimentId {
    /// An id from a path or a query (`"42"`), if it is one (positive).
    pub fn parse(s: &str) -> Option<Self> {
        s.parse::<i64>().ok().filter(|v| *v > 0).map(Self)
    }

    /// The id as the loop carries it.
    pub fn to_loop(self) -> u64 {
        u64::try_from(self.0).unwrap_or(0)
    }

    /// The loop's id, or None for its 0 ("no experiment").
    pub fn from_loop(v: u64) -> Option<Self> {
        i64::try_from(v).ok().filter(|v| *v > 0).map(Self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_loops_zero_is_no_experiment_and_ids_round_trip() {
        assert_eq!(ExperimentId::from_loop(0), None);
        assert_eq!(ExperimentId::from_loop(7), Some(ExperimentId(7)));
        assert_eq!(ExperimentId(7).to_loop(), 7);
        assert_eq!(ExperimentId::from_loop(u64::MAX), None);
        for s in
            [Status::Queued, Status::Running, Status::Succeeded, Status::Failed, Status::Cancelled, Status::Aborted]
        {
            assert_eq!(s.as_str().parse::<Status>(), Ok(s));
        }
    }
}
