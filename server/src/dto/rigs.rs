//! `GET /api/v1/rigs` and the rig actions: a rig's state, fault, lease, queue and link.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::*;
use crate::domain::ExperimentId;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FaultDto {
    pub cause: String,
    pub tick: u64,
    pub value: Option<f64>,
    pub experiment: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

impl From<rt_core::rt::Trip> for FaultDto {
    fn from(t: rt_core::rt::Trip) -> Self {
        Self {
            cause: t.cause.as_str().to_string(),
            tick: t.tick,
            value: opt(t.value),
            experiment: (t.experiment != 0).then_some(t.experiment),
            detail: (!t.detail.is_empty()).then(|| t.detail.to_string()),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RigView {
    pub id: String,
    /// "sim" or "hardware".
    pub backend: String,
    /// idle, arming, running, settling, stopping, faulted; "offline" for a real rig whose
    /// I/O node does not answer while the arm is unpowered.
    pub state: String,
    pub mounted_payload: PayloadDto,
    #[schema(value_type = Option<i64>)]
    pub current_job: Option<ExperimentId>,
    pub fault: Option<FaultDto>,
    /// Realtime jobs waiting.
    pub queue_length: u64,
    /// Whether the loop thread got SCHED_FIFO and mlockall.
    pub realtime_scheduling: bool,
    pub memory_locked: bool,
    /// Whether the loop thread is pinned to the rig's configured `cpu`.
    pub loop_pinned: bool,
    pub overruns: u64,
    pub ticks: u64,
    /// Who may drive the rig now: a booked slot, a maintenance block, or walk-up.
    pub lease: LeaseDto,
    /// The realtime queue, first to run first.
    pub queue: Vec<QueueEntryDto>,
    /// A real rig's link to its I/O node (absent on a simulated rig).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link: Option<LinkDto>,
    /// The gateway that owns the rig (`[fleet] name`). A gateway started with `--fleet` also
    /// lists the other gateways' rigs: their state comes from the fleet, their queue, lease
    /// and timing from their own gateway (here zero, lease state "remote").
    pub gateway: String,
    /// False once a remote rig's gateway has left the fleet (the rig stays listed).
    pub online: bool,
    /// The rig's camera (absent: it has none). Its stream: `GET /api/v1/rigs/{id}/camera`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<CameraDto>,
}

/// A rig's camera and whether it is giving frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CameraDto {
    /// "synthetic", "mjpeg", "rtsp" or "v4l2".
    pub source: String,
    /// "connecting", "live" or "lost".
    pub state: String,
    /// Since when (RFC 3339).
    pub since: String,
    /// Why it is lost (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// The frames' size (0 before the first) and the rate the gateway takes, frames a second.
    pub width: u32,
    pub height: u32,
    pub fps: u32,
}

/// A run's video: its frames' index (`GET /api/v1/experiments/{id}/video`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct VideoDto {
    pub experiment: i64,
    pub rig: String,
    /// Why there is no video, or why it ends before the run (its budget).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    /// Bytes of video kept.
    pub bytes: u64,
    /// In time order; none for a batch run, or a rig without a camera.
    pub frames: Vec<VideoFrameDto>,
}

/// One stored frame: `GET /api/v1/experiments/{id}/video/{n}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct VideoFrameDto {
    pub n: u32,
    /// Seconds from the run's first sample (the samples' `t`).
    pub t: f64,
    pub width: u32,
    pub height: u32,
    pub bytes: u64,
}

/// A real rig's link to its I/O node: where it is, whether it answers, and what the
/// gateway's checks tolerated (counts since the gateway started; `hw/PROTOCOL.md`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LinkDto {
    /// "udp" or "serial".
    pub transport: String,
    /// The node's address, or the serial device.
    pub node: String,
    /// A valid frame came within the silence limit. While the arm is unpowered a silent
    /// node makes the rig "offline", not faulted.
    pub online: bool,
    /// The node's last tick.
    pub node_tick: u64,
    pub frames: u64,
    pub lost: u64,
    pub late: u64,
    pub duplicated: u64,
    pub reordered: u64,
    pub corrupted: u64,
    pub stale_adc: u64,
    /// Measurements showing that the node applied an older tick's command.
    pub late_commands: u64,
    /// Link faults raised (each a safety trip while the arm was powered).
    pub faults: u64,
    pub commands_sent: u64,
    /// Frame received to command sent, microseconds (1 us buckets).
    pub latency_p50_us: Option<u32>,
    pub latency_p99_us: Option<u32>,
}

impl LinkDto {
    pub fn new(transport: &str, node: &str, s: &hw::HwSnapshot) -> Self {
        let c = &s.link;
        Self {
            transport: transport.into(),
            node: node.into(),
            online: s.online,
            node_tick: s.node_tick,
            frames: c.frames,
            lost: c.lost,
            late: c.late,
            duplicated: c.duplicated,
            reordered: c.reordered,
            corrupted: c.corrupted,
            stale_adc: c.stale_adc,
            late_commands: c.late_commands,
            faults: c.faults,
            commands_sent: s.commands_sent,
            latency_p50_us: s.latency_p50_us,
            latency_p99_us: s.latency_p99_us,
        }
    }
}

/// A rig's lease, as `GET /api/v1/rigs` shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LeaseDto {
    /// Grows every time the lease changes hands. Send it back as the `Lease-Epoch` header
    /// with a command: a stale one is refused (409).
    pub epoch: u64,
    /// "walk-up" (no booking: realtime runs queue first come, first served), "booked",
    /// "maintenance", or "remote" (another gateway's rig: ask it).
    pub state: String,
    /// Whether the caller holds the lease now (their slot; or walk-up: anyone).
    pub yours: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub booking: Option<i64>,
    /// The holder's name (shown to the holder and to staff only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub holder: Option<String>,
    /// When the current slot ends, RFC 3339.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ends_at: Option<String>,
    /// When the next booking starts, RFC 3339.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub next_booking_at: Option<String>,
}

/// One realtime job in a rig's queue.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct QueueEntryDto {
    pub position: u64,
    /// The experiment (shown to its owner and to staff only).
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<i64>)]
    pub experiment: Option<ExperimentId>,
    pub yours: bool,
    /// Estimated seconds until it ends.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta_s: Option<f64>,
    /// "walk-up" or "slot".
    pub lease: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RigActionDto {
    pub rig: String,
    pub state: String,
    pub detail: String,
}
