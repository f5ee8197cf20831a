//! SQLite storage (sqlx, WAL): experiments, their status history and every sample.
//!
//! [`db`] is the handle (`Store`: reads on a read-only pool, writes sent to the one
//! [`writer`] task; `Store::write` for the other tables), [`ops`] each write and its SQL,
//! [`recorder`] the store-and-score path of a run, [`rows`] the row types, [`schema`] the embedded migrations, [`blocks`] the
//! bit-exact sample layout, [`audit`] the audit log's write, [`checkpointer`] the log copied into the database file beside the writer, [`fault`] storage faults and the store's health, [`space`] the
//! free-space watermark and the reserve, [`integrity`] the check before opening and the
//! backup, and [`error`] the typed failures the HTTP layer maps to answers.

pub(crate) mod audit;
pub mod blocks;
mod checkpointer;
pub mod db;
pub(crate) mod error;
pub(crate) mod fault;
pub mod frames;
pub(crate) mod integrity;
mod ops;
mod recorder;
pub(crate) mod rows;
mod schema;
pub(crate) mod space;
mod writer;

#[cfg(test)]
mod tests;

pub use audit::AuditEntry;
pub use db::{SampleSink, Store, StoreOptions};
pub use error::StoreError;
pub use fault::Fault;
pub use frames::StoredFrame;
pub use recorder::Recorder;
pub use rows::{ExperimentRow, Finish, ListFilter, NewExperiment, TwinWrite, Viewed};
