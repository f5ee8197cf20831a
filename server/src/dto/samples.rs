//! Samples on the wire: the seven signals in their one order, a stored or exported sample,
//! the twin's prediction beside it, and the JSON export of a record.

use rt_core::sample::Sample;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// Signals carried per sample (rt-core's `Sample::SIGNALS`, in that order).
pub const SIGNALS: usize = Sample::SIGNALS.len();

/// A signal as JSON: NaN (no value) is null.
pub fn opt(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The 7 signals as JSON fields (every sample format: live, stored, exported); NaN is null.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Signals {
    pub theta_t_ref: Option<f64>,
    pub theta_m_ref: Option<f64>,
    pub theta_m: Option<f64>,
    pub theta_t: Option<f64>,
    pub theta_t_est: Option<f64>,
    pub gamma_c: Option<f64>,
    pub voltage: Option<f64>,
}

impl From<[f64; SIGNALS]> for Signals {
    fn from(v: [f64; SIGNALS]) -> Self {
        Self {
            theta_t_ref: opt(v[0]),
            theta_m_ref: opt(v[1]),
            theta_m: opt(v[2]),
            theta_t: opt(v[3]),
            theta_t_est: opt(v[4]),
            gamma_c: opt(v[5]),
            voltage: opt(v[6]),
        }
    }
}

/// A signal of a record, as the FRF of a record names its input and output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SignalDto {
    ThetaTRef,
    ThetaMRef,
    ThetaM,
    ThetaT,
    ThetaTEst,
    GammaC,
    Voltage,
}

impl SignalDto {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::ThetaTRef => "theta_t_ref",
            Self::ThetaMRef => "theta_m_ref",
            Self::ThetaM => "theta_m",
            Self::ThetaT => "theta_t",
            Self::ThetaTEst => "theta_t_est",
            Self::GammaC => "gamma_c",
            Self::Voltage => "voltage",
        }
    }
    pub fn of(self, s: &Sample) -> f64 {
        match self {
            Self::ThetaTRef => s.theta_t_ref,
            Self::ThetaMRef => s.theta_m_ref,
            Self::ThetaM => s.theta_m,
            Self::ThetaT => s.theta_t,
            Self::ThetaTEst => s.theta_t_est,
            Self::GammaC => s.gamma_c,
            Self::Voltage => s.voltage,
        }
    }
}

/// The twin's prediction at one tick, as exported beside the measured sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TwinSignalsDto {
    pub theta_m: Option<f64>,
    /// The simulated tip's angle (the twin's ground truth).
    pub theta_t: Option<f64>,
    pub theta_t_est: Option<f64>,
    pub gamma_c: Option<f64>,
    pub voltage: Option<f64>,
}

impl From<&Sample> for TwinSignalsDto {
    fn from(s: &Sample) -> Self {
        Self {
            theta_m: opt(s.theta_m),
            theta_t: opt(s.theta_t),
            theta_t_est: opt(s.theta_t_est),
            gamma_c: opt(s.gamma_c),
            voltage: opt(s.voltage),
        }
    }
}

/// One exported sample: the measured one and, on a record of a real rig, the twin's
/// prediction at the same tick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExportSampleDto {
    #[serde(flatten)]
    pub sample: SampleDto,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub twin: Option<TwinSignalsDto>,
}

/// One sample as JSON (CSV has the same fields in this order). NaN (e.g. the ground truth on
/// a real rig) is written as null.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SampleDto {
    pub t: f64,
    pub seq: u64,
    #[serde(flatten)]
    pub signals: Signals,
    pub flags: u32,
}

impl From<&Sample> for SampleDto {
    fn from(s: &Sample) -> Self {
        Self { t: s.t, seq: s.seq, signals: s.signals().into(), flags: s.flags }
    }
}

/// The JSON export of a record (`?format=json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SampleExport {
    /// How the record was made: controller, gains, trajectory, payload, plant, seed, version.
    #[schema(value_type = Object)]
    pub metadata: serde_json::Value,
    pub samples: Vec<ExportSampleDto>,
}
