//! Experiments as jobs, by stage: admission (`admission.rs`: every check of a submission,
//! the stability gate in [`validate`]), the queues and the one way a job ends
//! ([`scheduler`]), batch runs (`batch.rs`), realtime runs (`realtime.rs`), the lease loop
//! (`handover.rs`), retention (`retention.rs`); the view clients get of a record
//! ([`view`]) and the typed errors ([`error`]).
//!
//! * Batch jobs (simulated rigs) run unpaced on a pool of workers, concurrently, each on a
//!   thread of its own at a lower CPU priority (`sim_thread.rs`), streaming samples to the
//!   store in batches.
//! * Realtime jobs go to their rig's queue and run one at a time through its 500 Hz loop,
//!   while the lease they were submitted under holds ([`lease`]: booked slots, walk-up).
//! * Students' submissions count against per-user quotas ([`quota`]).
//! * A run on a real rig is also simulated by its digital twin ([`twin`]), stored beside it.
//!
//! A job's live state (progress, cancel flag, status channel for long-polls) lives here
//! while it is queued or running; everything else is in the store. An experiment's final
//! state is written once, in one transaction.

mod admission;
mod batch;
mod caches;
pub mod error;
mod handover;
pub mod heavy;
pub mod lease;
pub mod quota;
mod realtime;
mod retention;
pub mod scheduler;
mod sim_thread;
pub mod twin;
pub mod validate;
pub mod view;

#[cfg(test)]
mod tests;

pub use error::JobError;
pub use scheduler::Jobs;
