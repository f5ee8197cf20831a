//! The paper's identify-design-verify workflow on stored records: a record's FRF, the
//! identified model, the gain search (tune) and the replay of a record.

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::*;
use crate::domain::ExperimentId;

/// `GET /api/v1/experiments/{id}/frf`: the FRF of a stored record (Fig. 5), Welch's H1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RecordFrfDto {
    #[schema(value_type = i64)]
    pub experiment: ExperimentId,
    pub input: SignalDto,
    pub output: SignalDto,
    /// "H1 (Welch)": S_uy / S_uu averaged over segments.
    pub estimator: String,
    /// "hann".
    pub window: String,
    /// Fraction of a segment shared with the next (0.5).
    pub overlap: f64,
    /// Samples per segment, and how many segments were averaged.
    pub nperseg: u32,
    pub segments: u32,
    pub sample_rate_hz: f64,
    /// Frequency spacing, Hz (sample rate / nperseg).
    pub resolution_hz: f64,
    pub frequency_hz: Vec<f64>,
    /// |H| in dB; null where H is 0.
    #[schema(value_type = Vec<Option<f64>>)]
    pub magnitude_db: Vec<f64>,
    pub phase_deg: Vec<f64>,
    /// Magnitude-squared coherence, 0..1: where the estimate can be trusted.
    pub coherence: Vec<f64>,
}

/// `POST /api/v1/analysis/identify` body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct IdentifyRequest {
    /// The stored experiment whose theta_m -> Gamma_c FRF (G2) is fitted, once it has
    /// succeeded: the multisine record of the identification experiment the gateway designs
    /// (periodic: intervals and a verdict), or a noise trajectory's (Fig. 5; Welch).
    #[serde(deserialize_with = "integer::de")]
    #[schema(minimum = 1)]
    pub experiment: i64,
    /// Modes to fit, 1..=8 (Eq. 24 has three): a noise record's fit has exactly this many; a
    /// periodic record's (the gateway's identification experiment) at most this many, its
    /// order chosen by the data.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 1, maximum = 8, default = defaults::identify_modes)]
    pub modes: Option<u32>,
    /// The band fitted, Hz; default the record's noise band (else 0.3-25 Hz).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 250.0)]
    pub f_min_hz: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 250.0)]
    pub f_max_hz: Option<f64>,
    /// Samples per Welch segment (default: the power of two nearest a sixth of the record); a
    /// noise record's only (a periodic record is averaged period by period).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 64, maximum = 65536)]
    pub nperseg: Option<u32>,
}

/// One identified mode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FittedModeDto {
    pub frequency_hz: f64,
    pub omega_rad_s: f64,
    pub damping_ratio: f64,
    /// r_i = b0_i, N m/rad: Eq. (24)'s numerator.
    pub residue: f64,
    /// The numerator's s term, N m s/rad.
    pub b1: f64,
    /// 0..1: the coherence around the mode less the misfit there.
    pub confidence: f64,
    /// Mean coherence over [0.8, 1.25] of the mode's frequency (1 for a periodic record,
    /// which has intervals instead).
    pub coherence: f64,
    /// Relative RMS misfit over that band.
    pub local_error: f64,
    /// The confidence interval of the frequency (Hz) and of the damping ratio, at `level`
    /// (a periodic record's; absent for a noise record, which gives none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frequency_ci_hz: Option<[f64; 2]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub damping_ci: Option<[f64; 2]>,
    /// The median signal-to-noise ratio of the lines around the mode, dB.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub snr_db: Option<f64>,
}

/// Why a model is not to be trusted, and what to do about it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ReasonDto {
    /// `too-few-periods`, `low-snr`, `uncertain`, `not-settled`, `saturated`, `outside-band`,
    /// `mode-missing`, `misfit`, `unresolved-damping`, `low-coherence`, `unjudged`.
    pub code: String,
    /// The mode it concerns (1-based), if one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<u32>,
    pub message: String,
    pub advice: String,
}

/// An identified model of the arm (stored; usable by its id).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct IdentifiedModelDto {
    pub id: i64,
    /// The record it was fitted to, and what that record's arm carried.
    #[schema(value_type = i64)]
    pub experiment: ExperimentId,
    pub rig: String,
    pub payload: PayloadDto,
    pub owner: String,
    pub created_at: String,
    /// "vector fitting (Gustavsen and Semlyen), G2 = theta_m -> Gamma_c, sensor divided out".
    pub method: String,
    pub modes: Vec<FittedModeDto>,
    /// J_res: the inertia of the modes left out (the fit's feed-through), kg m^2.
    pub feedthrough_kgm2: f64,
    /// Relative RMS misfit over the band, coherence-weighted.
    pub fit_error: f64,
    pub band_hz: [f64; 2],
    /// FRF points fitted.
    pub points: u32,
    /// Welch only: samples per segment and segments averaged (0 for a periodic record).
    pub nperseg: u32,
    pub segments: u32,
    /// "periodic" (the multisine of the identification experiment: periods averaged, their
    /// spread the uncertainty) or "welch" (a noise record).
    #[serde(default = "welch")]
    pub estimator: String,
    /// Periods averaged (periodic only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub periods: Option<u32>,
    /// The level of the modes' intervals (0.95).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub level: Option<f64>,
    /// Periodic only: the weighted misfit over its degrees of freedom (about 1: the model
    /// explains the data to its noise), for the order chosen and for each order tried (1..).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub misfit: Option<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub misfit_by_order: Vec<f64>,
    /// Periodic only: the output's power at the lines not excited against the excited ones,
    /// dB (how far the excitation stands above the noise and the non-linearities).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_floor_db: Option<f64>,
    /// Whether the model can be trusted; if not, every reason. A tune refuses an unreliable
    /// model unless asked (`allow_unreliable`).
    #[serde(default)]
    pub reliable: bool,
    #[serde(default)]
    pub reasons: Vec<ReasonDto>,
}

fn welch() -> String {
    "welch".into()
}

/// `POST /api/v1/analysis/identification-design` body: the arm to identify.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct IdentificationDesignRequest {
    /// The rig the request will name (default "sim").
    #[serde(default = "d_rig")]
    #[schema(min_length = 1, max_length = 32, pattern = "^[A-Za-z0-9_-]+$", default = d_rig)]
    pub rig: String,
    /// The payload the arm carries: the model's modes for it place the lines.
    #[serde(default)]
    pub payload: PayloadDto,
    /// The model that predicts the modes (default table1).
    #[serde(default)]
    pub plant: PlantSpecDto,
    /// The IRC gains the experiment runs with (default the paper's).
    #[serde(default)]
    pub gains: GainsDto,
    /// quick (about 2 min), standard (about 4.5 min) or thorough (about 9 min).
    #[serde(default = "d_quality")]
    #[schema(default = d_quality)]
    pub quality: IdentificationQuality,
    #[serde(default)]
    pub pacing: RunMode,
    #[serde(default = "d_design_seed", deserialize_with = "integer::de")]
    #[schema(default = d_design_seed)]
    pub seed: u64,
}

fn d_rig() -> String {
    "sim".into()
}
fn d_quality() -> IdentificationQuality {
    IdentificationQuality::Standard
}
fn d_design_seed() -> u64 {
    1
}

/// The designed experiment's length and certainty.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum IdentificationQuality {
    Quick,
    Standard,
    Thorough,
}

impl From<IdentificationQuality> for rt_core::analysis::multisine::Quality {
    fn from(q: IdentificationQuality) -> Self {
        match q {
            IdentificationQuality::Quick => Self::Quick,
            IdentificationQuality::Standard => Self::Standard,
            IdentificationQuality::Thorough => Self::Thorough,
        }
    }
}

/// One design length, as offered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DesignOptionDto {
    pub quality: IdentificationQuality,
    pub duration_s: f64,
    /// What it gives, stated before it runs.
    pub promise: String,
}

/// The designed identification experiment: a request ready for `POST /api/v1/experiments`,
/// then `POST /api/v1/analysis/identify` with the record's id.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct IdentificationDesignDto {
    pub request: ExperimentRequest,
    pub quality: IdentificationQuality,
    pub promise: String,
    pub duration_s: f64,
    pub period_s: f64,
    pub periods: u32,
    pub settle_s: f64,
    /// Lines excited, and their spacing (1 / period), Hz.
    pub lines: u32,
    pub resolution_hz: f64,
    /// The amplitude chosen (RMS of the tip reference), rad, and why: the simulated record's
    /// peaks against the limits (40 % of the amplifier, 30 % of the link and velocity limits).
    pub rms_rad: f64,
    /// The modes the model predicts (Hz), where the lines are dense.
    pub predicted_modes_hz: Vec<f64>,
    /// Every length on offer.
    pub options: Vec<DesignOptionDto>,
}

/// `POST /api/v1/experiments/{id}/replay` (and `rig-gateway verify ID`): the record run
/// again from what it stored, and whether the samples are the same bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ReplayDto {
    #[schema(value_type = i64)]
    pub experiment: ExperimentId,
    /// "identical"; "different" (same model version: unexplained); "model-changed" (the
    /// record was made by another version of the simulation: a difference is expected).
    pub verdict: String,
    pub identical: bool,
    /// Samples compared one by one (0 when the samples were pruned: digests only).
    pub compared: u64,
    pub stored_samples: u64,
    pub replayed_samples: u64,
    /// SHA-256 of the samples (the timing flag cleared); null for a record made before
    /// digests were kept.
    pub digest_stored: Option<String>,
    pub digest_replayed: String,
    pub model_version_stored: Option<String>,
    pub model_version_now: String,
    pub code_version_stored: String,
    pub code_version_now: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub first_difference: Option<DifferenceDto>,
    /// What the verdict means for this record, in a sentence.
    pub detail: String,
}

/// The first sample where a replay differs from the record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DifferenceDto {
    pub seq: u64,
    /// A sample field (`t`, `seq`, a signal, `flags`), or "length".
    pub field: String,
    pub stored: Option<f64>,
    pub replayed: Option<f64>,
}

/// `POST /api/v1/analysis/tune` body: every field has a default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TuneRequest {
    /// The plant the search designs on (default table1).
    #[serde(default)]
    pub plant: PlantSpecDto,
    /// The base gains: alpha, alpha_hat, beta are kept; their Kc, Df are the reference the
    /// answer compares with (default the paper's).
    #[serde(default)]
    pub gains: GainsDto,
    /// Payload range, kg, within [0, 0.3]; the two ends in either order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 0.3, default = defaults::tune_payload_min_kg)]
    pub payload_min_kg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 0.3, default = defaults::tune_payload_max_kg)]
    pub payload_max_kg: Option<f64>,
    /// Payloads across the range the damping is taken over, 1..=16.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 1, maximum = 16, default = defaults::tune_payloads)]
    pub payloads: Option<u32>,
    /// The Kc and Df ranges searched (a log grid), each end in (0, 100] (the ends in either
    /// order; equal ends search one value).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = defaults::tune_kc_min)]
    pub kc_min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = defaults::tune_kc_max)]
    pub kc_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = defaults::tune_df_min)]
    pub df_min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = defaults::tune_df_max)]
    pub df_max: Option<f64>,
    /// Grid points per axis, 2..=60.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 2, maximum = 60, default = defaults::tune_points)]
    pub points: Option<u32>,
    /// The first modes whose damping counts, 1..=4.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 1, maximum = 4, default = defaults::tune_modes)]
    pub modes: Option<u32>,
    /// Stability margin: every pole within |z| <= 1 - margin, in [0, 0.5).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, exclusive_maximum = 0.5, default = defaults::tune_margin)]
    pub margin: Option<f64>,
    /// Slowest decay rate any pole may have, 1/s (default: that of the base gains).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 1000.0)]
    pub min_decay_per_s: Option<f64>,
    /// Also vary alpha_hat (x 0.7 to 1.4) and beta (x 0.5 to 4) around the base gains' at the
    /// best Kc, Df points (default false).
    #[serde(default)]
    pub tune_alpha_beta: bool,
    /// Candidates checked by simulation, 1..=20.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 1, maximum = 20, default = defaults::tune_verify)]
    pub verify: Option<u32>,
    /// Design on an identified model that is marked unreliable (default false: refused).
    #[serde(default)]
    pub allow_unreliable: bool,
}

/// A gain pair as the search judged it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneCandidateDto {
    pub gains: GainsDto,
    /// The smallest damping ratio of the counted modes over the payloads (null: unstable).
    pub min_damping: Option<f64>,
    /// Per payload: the damping ratio of each counted mode.
    pub damping: Vec<Vec<f64>>,
    /// The slowest pole's decay rate over the payloads, 1/s.
    pub decay_per_s: f64,
    pub max_z_abs: f64,
    pub eq23_holds: bool,
    pub feasible: bool,
    /// Per verification payload, the attenuation of each mode, dB (Fig. 6).
    #[schema(value_type = Vec<Vec<Option<f64>>>)]
    pub attenuation_db: Vec<Vec<f64>>,
}

/// One candidate run on the simulated arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneRunDto {
    pub kc: f64,
    pub df: f64,
    /// Worst case over the payloads of (settling / base's + residual vibration / base's)/2;
    /// below 1 beats the base gains; null when a run never settled.
    pub score: Option<f64>,
    pub runs: Vec<TuneMetricsDto>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneMetricsDto {
    pub payload_kg: f64,
    pub settling_time_s: Option<f64>,
    pub residual_vibration_rms_rad: f64,
    pub overshoot_pct: f64,
}

/// The damping the search found over Kc x Df, for a map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneMapDto {
    pub kc: Vec<f64>,
    pub df: Vec<f64>,
    /// `damping[i][j]` at kc[i], df[j]; null where the point is infeasible.
    pub damping: Vec<Vec<Option<f64>>>,
}

/// `POST /api/v1/analysis/tune` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneDto {
    /// The model designed on: the plant and the payloads.
    pub plant: PlantSpecDto,
    pub payloads_kg: Vec<f64>,
    pub verify_payloads_kg: Vec<f64>,
    pub modes: u32,
    /// What was maximised, under which constraints.
    pub objective: String,
    /// The gains proposed (the best simulated candidate).
    pub best: TuneCandidateDto,
    /// The base gains, judged the same way.
    pub base: TuneCandidateDto,
    /// The simulated candidates, best first, and the base gains' runs.
    pub verification: Vec<TuneRunDto>,
    pub base_verification: TuneRunDto,
    pub map: TuneMapDto,
    /// Time the search and its simulations took, s.
    pub elapsed_s: f64,
}
