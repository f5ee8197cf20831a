//! The loop's messages: what goes in ([`RtCommand`], carrying a ready [`Experiment`]), what
//! comes out ([`LoopSample`], [`RtEvent`], [`Garbage`], [`Snapshot`]), and the states they
//! name ([`Phase`], [`Outcome`]). They live apart from the tick so that a consumer (the
//! server's drain, a test) reads what it may receive without reading how the tick works.
//! None of them allocates once built; boxes travel in and come back as `Garbage`.

use super::backend::{Backend, Pacing, SimBackend};
use super::safety::Trip;
use super::timing::TimingStats;
use crate::controller::Controller;
use crate::error::ParamError;
use crate::experiment::{ExperimentSpec, Pipeline};
use crate::params::{Payload, TS};
use crate::sample::Sample;
use crate::sim::{SimArm, DEFAULT_SUBSTEPS};

/// Where the loop is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Phase {
    /// Motor at 0 V, waiting for an experiment.
    #[default]
    Idle,
    /// Experiment accepted; checking the arm before it starts.
    Arming,
    /// Following the trajectory.
    Running,
    /// Trajectory over; holding at the target until the record is complete.
    Settling,
    /// Safe stop (or abort) under way.
    Stopping,
    /// Stopped on a latched fault; refuses experiments until cleared.
    Faulted,
}

impl Phase {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Idle => "idle",
            Self::Arming => "arming",
            Self::Running => "running",
            Self::Settling => "settling",
            Self::Stopping => "stopping",
            Self::Faulted => "faulted",
        }
    }
    /// Samples in these phases belong to an experiment's stored record.
    pub fn recorded(self) -> bool {
        matches!(self, Self::Running | Self::Settling)
    }
    /// The motor is under the controller's command.
    pub fn energised(self) -> bool {
        matches!(self, Self::Arming | Self::Running | Self::Settling)
    }
}

/// An experiment ready to run: built off the real-time thread (it allocates), handed in.
pub struct Experiment {
    pub id: u64,
    pub pipeline: Pipeline,
    /// For simulated rigs, a fresh arm for this experiment (its seed and payload); it
    /// replaces the rig's backend when the experiment starts. None on hardware.
    pub backend: Option<Box<dyn Backend>>,
    /// Record length in ticks.
    pub ticks: u64,
    /// Tick at which the trajectory's motion is over (settling starts).
    pub motion_ticks: u64,
    /// Offset the trajectory by the joint angle at start (hardware); sim arms start at 0.
    pub relative: bool,
}

impl std::fmt::Debug for Experiment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Experiment").field("id", &self.id).field("ticks", &self.ticks).finish_non_exhaustive()
    }
}

impl Experiment {
    /// An experiment for a simulated rig: a fresh [`SimArm`] from the spec with the given pacing.
    pub fn simulated(id: u64, spec: &ExperimentSpec, pacing: Pacing) -> Result<Box<Self>, ParamError> {
        spec.validate()?;
        let model = spec.model();
        let arm = SimArm::from_model(&model, &spec.arm, &spec.sensors, spec.seed, DEFAULT_SUBSTEPS);
        Self::with_backend(id, spec, Some(Box::new(SimBackend::new(arm, pacing))))
    }

    /// An experiment on whatever backend the rig has (hardware), or on `backend`.
    pub fn with_backend(
        id: u64,
        spec: &ExperimentSpec,
        backend: Option<Box<dyn Backend>>,
    ) -> Result<Box<Self>, ParamError> {
        spec.validate()?;
        let model = spec.model();
        let relative = backend.is_none();
        let ticks = spec.ticks();
        let motion = spec.trajectory.motion_end_s().map_or(ticks, |s| ((s / TS).round() as u64).min(ticks));
        Ok(Box::new(Self {
            id,
            pipeline: Pipeline::new(spec, &model)?,
            backend,
            ticks,
            motion_ticks: motion,
            relative,
        }))
    }
}

/// Which command the loop refused (in [`RtEvent::Rejected`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandKind {
    Start,
    Abort,
    EStop,
    ClearFault,
    SetPayload,
    LoadController,
}

impl CommandKind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Start => "start",
            Self::Abort => "abort",
            Self::EStop => "estop",
            Self::ClearFault => "clear-fault",
            Self::SetPayload => "set-payload",
            Self::LoadController => "load-controller",
        }
    }
}

/// Commands into the loop (bounded queue, polled without waiting).
pub enum RtCommand {
    Start(Box<Experiment>),
    /// Stop experiment `id` safely (0: whichever runs).
    Abort {
        id: u64,
    },
    EStop,
    ClearFault,
    /// Mount a payload (idle only); a simulated rig passes the arm rebuilt for it.
    SetPayload {
        payload: Payload,
        backend: Option<Box<dyn Backend>>,
    },
    /// Replace the running experiment's controller (new gains), reset at the current state.
    LoadController {
        id: u64,
        controller: Box<Controller>,
    },
}

impl std::fmt::Debug for RtCommand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Start(e) => write!(f, "Start({})", e.id),
            Self::Abort { id } => write!(f, "Abort({id})"),
            Self::EStop => write!(f, "EStop"),
            Self::ClearFault => write!(f, "ClearFault"),
            Self::SetPayload { payload, .. } => write!(f, "SetPayload({payload:?})"),
            Self::LoadController { id, .. } => write!(f, "LoadController({id})"),
        }
    }
}

/// How an experiment ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Succeeded,
    Aborted,
    Failed(&'static str),
}

/// Things that happened, in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RtEvent {
    Phase {
        tick: u64,
        phase: Phase,
        experiment: u64,
    },
    Started {
        id: u64,
        tick: u64,
        offset: f64,
    },
    /// The experiment's record is final: `samples` recorded samples were pushed.
    Ended {
        id: u64,
        tick: u64,
        outcome: Outcome,
        samples: u64,
    },
    Trip(Trip),
    Rejected {
        what: CommandKind,
        id: u64,
        reason: &'static str,
    },
    PayloadSet {
        payload: Payload,
    },
    FaultCleared {
        tick: u64,
    },
}

/// A sample as it leaves the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopSample {
    /// Global tick counter.
    pub tick: u64,
    /// Monotonic time the tick woke at, ns (for end-to-end latency figures).
    pub wake_ns: u64,
    /// Experiment the sample belongs to (0: none).
    pub experiment: u64,
    pub phase: Phase,
    pub sample: Sample,
}

/// Boxes the tick is finished with; the consumer drops them.
pub enum Garbage {
    Experiment(Box<Experiment>),
    Backend(Box<dyn Backend>),
    Controller(Box<Controller>),
}

impl std::fmt::Debug for Garbage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Experiment(_) => "Garbage::Experiment",
            Self::Backend(_) => "Garbage::Backend",
            Self::Controller(_) => "Garbage::Controller",
        })
    }
}

/// Whether the thread got real-time scheduling and locked memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RtSched {
    /// The thread has applied its configuration (the fields below are final).
    pub applied: bool,
    pub fifo: bool,
    pub priority: i32,
    pub mlock: bool,
    /// Pinned to the configured CPU.
    pub pinned: bool,
    /// Why not, when not (errno text).
    pub fifo_error: Option<&'static str>,
    pub mlock_error: Option<&'static str>,
}

/// Latest state, readable at any time without disturbing the loop.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Snapshot {
    pub tick: u64,
    pub phase: Phase,
    pub experiment: u64,
    /// Recorded samples of the current experiment so far, and its length.
    pub exp_seq: u64,
    pub exp_ticks: u64,
    pub fault: Option<Trip>,
    pub last: Sample,
    pub payload: Payload,
    pub backend_kind: &'static str,
    pub pacing: Option<Pacing>,
    pub timing: TimingStats,
    pub rt: RtSched,
    /// Live-only samples not pushed because the consumer was behind.
    pub live_dropped: u64,
    pub events_dropped: u64,
    /// Boxes that could not be handed back (ring full) and were leaked rather than freed.
    pub garbage_leaked: u64,
    pub heartbeat_age_ns: u64,
    /// The backend has no sensor data while the arm is unpowered (a real rig's I/O node
    /// not answering): not a fault, but no experiment can start.
    pub offline: bool,
}

impl Snapshot {
    /// Fraction of the current experiment done, 0..=1.
    pub fn progress(&self) -> f64 {
        if self.exp_ticks == 0 {
            0.0
        } else {
            self.exp_seq as f64 / self.exp_ticks as f64
        }
    }
}
