//! SQLite storage (sqlx, WAL): experiments, their status history and every sample.
//!
//! [`db`] is the handle (`Store`: reads on a read-only pool, writes sent to the one
//! [`writer`] task), [`rows`] the row types, [`blocks`] the bit-exact sample layout, and
//! [`error`] the typed failures the HTTP layer maps to answers.

pub(crate) mod blocks;
pub(crate) mod db;
pub(crate) mod error;
pub(crate) mod rows;
mod writer;

pub use db::{SampleSink, Store};
pub use error::{StoreError, StoreResult};
pub use rows::{ExperimentRow, Finish, ListFilter, NewExperiment};
