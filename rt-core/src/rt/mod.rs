//! The real-time side: the 500 Hz loop, its backends, its clock, its timing figures and its
//! safety supervisor. The loop thread is the only place in rt-core that touches the OS
//! (the clock, scheduling, memory locking).

pub mod backend;
pub mod clock;
pub mod doorbell;
pub mod messages;
pub mod rtloop;
pub mod safety;
pub mod thread;
pub mod timing;

pub use backend::{Backend, BackendFault, Pacing, Reading, SimBackend};
pub use clock::{Clock, ManualClock, MonotonicClock, SpinClock};
pub use doorbell::{Doorbell, QUIET_RING_TICKS};
pub use messages::{
    CommandKind, Experiment, Garbage, LoopSample, Outcome, Phase, RtCommand, RtEvent, RtSched, Snapshot,
};
pub use rtloop::{LoopConfig, RtLoop, RtPorts, TICK_NS};
pub use safety::{SafetyLimits, Trip, TripCause};
