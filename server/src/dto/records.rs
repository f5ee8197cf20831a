//! An experiment's record as the API shows it: status history, metrics, timing, the
//! twin's summary, links, shares, and the 202 answer of a submission.

use rt_core::metrics::Metrics;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::*;
use crate::domain::ExperimentId;

/// Metrics of a finished experiment (SI units).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MetricsDto {
    pub settling_time_s: Option<f64>,
    pub overshoot_pct: f64,
    pub steady_state_error_m_rad: f64,
    pub steady_state_error_t_rad: f64,
    pub residual_vibration_rms_rad: f64,
    pub peak_gamma_c_nm: f64,
    pub peak_voltage_v: f64,
    pub saturated_s: f64,
    pub observer_error_rms_rad: Option<f64>,
    /// Runs on a real rig: the digital twin's error (see the record's `twin`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub twin_error: Option<TwinErrorDto>,
}

impl From<Metrics> for MetricsDto {
    fn from(m: Metrics) -> Self {
        Self {
            settling_time_s: m.settling_time_s,
            overshoot_pct: m.overshoot_pct,
            steady_state_error_m_rad: m.steady_state_error_m_rad,
            steady_state_error_t_rad: m.steady_state_error_t_rad,
            residual_vibration_rms_rad: m.residual_vibration_rms_rad,
            peak_gamma_c_nm: m.peak_gamma_c_nm,
            peak_voltage_v: m.peak_voltage_v,
            saturated_s: m.saturated_s,
            observer_error_rms_rad: m.observer_error_rms_rad,
            twin_error: None,
        }
    }
}

/// The digital twin of a run on a real rig (the `twin` of its record): the simulated arm
/// run with the same request (gains, trajectory, payload, plant, seed), open loop (its own
/// controller closes its own loop; it is not fed the measured angles), shifted to the joint
/// angle the real run started from. Its samples are exported beside the measured ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TwinDto {
    /// How the twin ran: always "open-loop" in this version.
    pub mode: String,
    /// The joint angle the real run started from, rad (added to the twin's angles).
    pub offset_rad: f64,
    /// Samples of the prediction stored (as many as the measured record has).
    pub samples: u64,
    /// The metrics the twin predicts (scored like the measured run's).
    pub metrics: MetricsDto,
    /// How far the measurement is from the prediction.
    pub error: TwinErrorDto,
}

/// The twin's error: measured minus predicted, over the ticks both have.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TwinErrorDto {
    /// Ticks compared.
    pub samples: u64,
    /// RMS and largest |error| of the joint angle theta_m, rad.
    pub theta_m_rms_rad: f64,
    pub theta_m_max_rad: f64,
    /// RMS error of the observer's tip estimate theta_t_est, rad (a real rig has no ground
    /// truth of the tip; both sides estimate it the same way).
    pub theta_t_est_rms_rad: f64,
    /// RMS error of the coupling torque Gamma_c (the strain gauge), N m.
    pub gamma_c_rms_nm: f64,
    /// RMS error of the applied voltage, V.
    pub voltage_rms_v: f64,
    /// Measured minus predicted overshoot, percentage points.
    pub overshoot_delta_pct: f64,
    /// Measured minus predicted settling time, s; null if either never settled.
    pub settling_time_delta_s: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StatusChangeDto {
    pub status: Status,
    /// RFC 3339.
    pub at: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct LinksDto {
    #[serde(rename = "self")]
    pub this: String,
    pub samples_csv: String,
    pub samples_json: String,
}

impl LinksDto {
    pub fn new(id: ExperimentId) -> Self {
        Self {
            this: format!("/api/v1/experiments/{id}"),
            samples_csv: format!("/api/v1/experiments/{id}/samples?format=csv"),
            samples_json: format!("/api/v1/experiments/{id}/samples?format=json"),
        }
    }
}

/// Timing figures of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TimingDto {
    /// "batch" (headless worker) or "realtime" (the rig's loop).
    pub mode: String,
    pub ticks: u64,
    /// Wall-clock time of the run, s.
    pub wall_s: f64,
    /// Simulated seconds per wall-clock second.
    pub realtime_factor: f64,
    /// Realtime runs: the loop's figures over the run, microseconds. `wake_latency_us` is
    /// each tick's start against its deadline; a pinned loop wakes `spin_us` early and spins
    /// to the deadline, so for it this is what a late early wake left (ARCHITECTURE.md).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub wake_latency_us: Option<DistDto>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub compute_us: Option<DistDto>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub overruns: Option<u64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DistDto {
    pub min: f64,
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl From<rt_core::rt::timing::Summary> for DistDto {
    fn from(s: rt_core::rt::timing::Summary) -> Self {
        let us = |v: u64| v as f64 / 1e3;
        Self { min: us(s.min), p50: us(s.p50), p99: us(s.p99), p999: us(s.p999), max: us(s.max) }
    }
}

/// An experiment as the API shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExperimentView {
    #[schema(value_type = i64)]
    pub id: ExperimentId,
    pub rig: String,
    pub owner: String,
    pub status: Status,
    /// 0..=1.
    pub progress: f64,
    /// Jobs ahead of this one in its queue (queued only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub queue_position: Option<u64>,
    /// Estimated seconds until it ends (queued or running).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta_s: Option<f64>,
    pub created_at: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub started_at: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finished_at: Option<String>,
    /// The request with every default filled in.
    pub request: ExperimentRequest,
    pub derived: DerivedGainsDto,
    pub stability: StabilityDto,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub metrics: Option<MetricsDto>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub timing: Option<TimingDto>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Samples stored so far (the count the record had, after a prune too).
    pub sample_count: u64,
    /// Runs on a real rig: the digital twin's prediction of this run (its samples are in
    /// the export, its error in `metrics.twin_error`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub twin: Option<TwinDto>,
    /// When the retention policy removed the samples (`storage.retention_days`); the record
    /// and its metrics stay, the samples route answers 410.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples_pruned_at: Option<String>,
    pub status_history: Vec<StatusChangeDto>,
    /// Users the owner shared it with (they may read it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub shared_with: Vec<String>,
    /// SHA-256 of its samples, `sha256:` and 64 hex digits, written when it ended: what
    /// `rig-gateway verify` and the export's metadata carry (ARCHITECTURE.md, "Sample
    /// blocks", says what it covers). None while it runs, and for a record whose samples
    /// did not read back whole.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub digest: Option<String>,
    /// The simulation model's version (rt-core's `MODEL_VERSION`) it was made with: a replay
    /// by another version may differ. None for a record from before replays existed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model_version: Option<String>,
    pub links: LinksDto,
}

/// `GET /api/v1/experiments` page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExperimentPage {
    pub items: Vec<ExperimentView>,
    /// Pass as `cursor` for the next page; null on the last.
    pub next_cursor: Option<String>,
}

/// `POST /api/v1/experiments/{id}/shares`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ShareRequest {
    /// The user who may see the experiment (read-only).
    pub user: String,
}

/// Who an experiment is shared with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SharesDto {
    #[schema(value_type = i64)]
    pub experiment: ExperimentId,
    pub users: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AcceptedDto {
    #[schema(value_type = i64)]
    pub id: ExperimentId,
    pub status: Status,
    pub queue_position: u64,
    /// Estimated seconds until it ends.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta_s: Option<f64>,
    /// Realtime runs: the lease epoch they were queued under.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lease_epoch: Option<u64>,
    pub links: LinksDto,
    pub stability: StabilityDto,
    pub derived: DerivedGainsDto,
    /// A twin run started with `POST /api/v1/experiments/{id}/twin`: the run it carries on from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<i64>)]
    pub continues: Option<ExperimentId>,
}
