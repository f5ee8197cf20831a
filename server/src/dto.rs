//! Wire types of the HTTP API (serde + OpenAPI schemas), and their conversion to and from
//! rt-core's types. Only this module knows both sides; nothing serialisable goes deeper.
//!
//! Every request field but `rig` has the paper's default, so `{"rig": "sim"}` is the
//! paper's experiment. Unknown fields are refused.

use rt_core::analysis::closed_loop::{LoopStability, Pole};
use rt_core::analysis::eq23::Eq23;
use rt_core::controller::{ControllerKind, DerivedGains, Gains};
use rt_core::experiment::ExperimentSpec;
use rt_core::metrics::Metrics;
use rt_core::params::{Payload, PlantPreset};
use rt_core::sample::Sample;
use rt_core::trajectory::TrajectorySpec;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

/// The controller: the modified IRC of Fig. 3(b) (default), the inner PD loop alone, or
/// the classic IRC of Fig. 3(a).
/// Signals carried per sample (the f64 fields after t and seq).
pub const SIGNALS: usize = 7;

/// A signal as JSON: NaN (no value) is null.
pub fn opt(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

/// The 7 signals of a sample, in wire order.
pub fn sample_signals(s: &Sample) -> [f64; SIGNALS] {
    [s.theta_t_ref, s.theta_m_ref, s.theta_m, s.theta_t, s.theta_t_est, s.gamma_c, s.voltage]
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerDto {
    #[default]
    Irc,
    Pd,
    IrcClassic,
}

impl From<ControllerDto> for ControllerKind {
    fn from(c: ControllerDto) -> Self {
        match c {
            ControllerDto::Irc => Self::Irc,
            ControllerDto::Pd => Self::Pd,
            ControllerDto::IrcClassic => Self::IrcClassic,
        }
    }
}

/// The simulated arm's model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PlantDto {
    /// Physics from Table I.
    #[default]
    Table1,
    /// The identified model of Eq. (24).
    Eq24,
}

impl From<PlantDto> for PlantPreset {
    fn from(p: PlantDto) -> Self {
        match p {
            PlantDto::Table1 => Self::Table1,
            PlantDto::Eq24 => Self::Eq24,
        }
    }
}

/// The plant of a request: a preset (`"table1"`, `"eq24"`) or a model identified from a
/// record (`{"identified": ID}`, from `POST /api/v1/analysis/identify`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum PlantSpecDto {
    Preset(PlantDto),
    Identified(IdentifiedPlantRef),
}

impl Default for PlantSpecDto {
    fn default() -> Self {
        Self::Preset(PlantDto::Table1)
    }
}

impl From<PlantDto> for PlantSpecDto {
    fn from(p: PlantDto) -> Self {
        Self::Preset(p)
    }
}

/// `{"identified": ID}`: a stored model as the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct IdentifiedPlantRef {
    /// The model's id.
    #[serde(deserialize_with = "integer::de")]
    #[schema(minimum = 1)]
    pub identified: i64,
    /// The model itself, filled in by the gateway from the stored one when the request is
    /// taken (whatever the client sent), so that a record keeps the plant it ran on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<IdentifiedPlantDto>,
}

/// An identified model's parameters as a plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct IdentifiedPlantDto {
    /// The payload the record it was fitted to carried, kg.
    pub payload_kg: f64,
    /// J_res, kg m^2 (a negative fit is taken as 0).
    pub feedthrough_kgm2: f64,
    pub modes: Vec<IdentifiedModeDto>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct IdentifiedModeDto {
    pub omega_rad_s: f64,
    pub damping_ratio: f64,
    pub residue: f64,
}

impl From<&PlantSpecDto> for PlantPreset {
    /// An unresolved `{"identified": ID}` (no `model`) is refused by the handlers before it
    /// gets here; it would build Table I.
    fn from(p: &PlantSpecDto) -> Self {
        match p {
            PlantSpecDto::Preset(p) => (*p).into(),
            PlantSpecDto::Identified(IdentifiedPlantRef { model: Some(m), .. }) => {
                let mut id = rt_core::params::IdentifiedPlant {
                    modes: m.modes.len().min(rt_core::params::MAX_MODES),
                    omega: [0.0; rt_core::params::MAX_MODES],
                    zeta: [0.0; rt_core::params::MAX_MODES],
                    residue: [0.0; rt_core::params::MAX_MODES],
                    j_res: m.feedthrough_kgm2.max(0.0),
                    payload_kg: m.payload_kg,
                };
                for (i, x) in m.modes.iter().take(rt_core::params::MAX_MODES).enumerate() {
                    id.omega[i] = x.omega_rad_s;
                    id.zeta[i] = x.damping_ratio;
                    id.residue[i] = x.residue;
                }
                Self::Identified(id)
            }
            PlantSpecDto::Identified(_) => Self::Table1,
        }
    }
}

impl From<&IdentifiedModelDto> for IdentifiedPlantDto {
    fn from(m: &IdentifiedModelDto) -> Self {
        Self {
            payload_kg: m.payload.mass_kg,
            feedthrough_kgm2: m.feedthrough_kgm2,
            modes: m
                .modes
                .iter()
                .map(|x| IdentifiedModeDto {
                    omega_rad_s: x.omega_rad_s,
                    damping_ratio: x.damping_ratio,
                    residue: x.residue,
                })
                .collect(),
        }
    }
}

/// How an experiment runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, ToSchema, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PacingDto {
    /// As fast as the CPU allows, concurrently with other batch jobs (simulated rigs).
    #[default]
    Batch,
    /// Paced at 500 Hz through the rig's real-time loop, one at a time, like the real arm.
    Realtime,
}

impl PacingDto {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Batch => "batch",
            Self::Realtime => "realtime",
        }
    }
}

fn d_alpha() -> f64 {
    0.01
}
fn d_beta() -> f64 {
    0.001
}
fn d_kc() -> f64 {
    0.7
}
fn d_df() -> f64 {
    1.0
}

/// Controller gains (Sec. V defaults). `kp`/`kv` come from Eq. (14) unless given.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GainsDto {
    /// Inner-loop time constant, s, in [0.002, 0.1] (at least the sample period; Eq. 14
    /// derives Kp, Kv from it).
    #[serde(default = "d_alpha")]
    #[schema(minimum = 0.002, maximum = 0.1, default = 0.01)]
    pub alpha: f64,
    /// The controller's estimate of alpha for the G_m inversion, s, in (0, 0.1].
    #[serde(default = "d_alpha")]
    #[schema(exclusive_minimum = 0.0, maximum = 0.1, default = 0.01)]
    pub alpha_hat: f64,
    /// Low-pass time constant of the outer loop, s, in (0, 0.1].
    #[serde(default = "d_beta")]
    #[schema(exclusive_minimum = 0.0, maximum = 0.1, default = 0.001)]
    pub beta: f64,
    /// IRC gain, in (0, 100].
    #[serde(default = "d_kc")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = 0.7)]
    pub kc: f64,
    /// IRC feed-through, N m/rad, in (0, 100].
    #[serde(default = "d_df")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = 1.0)]
    pub df: f64,
    /// Joint stiffness gain, V/rad, in (0, 10000]; from Eq. (14) if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 10000.0)]
    pub kp: Option<f64>,
    /// Joint damping gain, V s/rad, in [0, 1000]; from Eq. (14) if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 1000.0)]
    pub kv: Option<f64>,
}

impl Default for GainsDto {
    fn default() -> Self {
        Self { alpha: 0.01, alpha_hat: 0.01, beta: 0.001, kc: 0.7, df: 1.0, kp: None, kv: None }
    }
}

impl From<Gains> for GainsDto {
    fn from(g: Gains) -> Self {
        Self { alpha: g.alpha, alpha_hat: g.alpha_hat, beta: g.beta, kc: g.kc, df: g.df, kp: g.kp, kv: g.kv }
    }
}

impl From<GainsDto> for Gains {
    fn from(g: GainsDto) -> Self {
        Self { alpha: g.alpha, alpha_hat: g.alpha_hat, beta: g.beta, kc: g.kc, df: g.df, kp: g.kp, kv: g.kv }
    }
}

fn d_order() -> u32 {
    4
}
fn d_target() -> f64 {
    0.5
}
fn d_tdur() -> f64 {
    1.0
}

/// The reference trajectory, by `kind`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum TrajectoryDto {
    /// Rest-to-rest Bezier polynomial (the paper's, order 4).
    Bezier {
        /// Order, 3..=15.
        #[serde(default = "d_order", deserialize_with = "integer::de")]
        #[schema(minimum = 3, maximum = 15, default = 4)]
        order: u32,
        /// Final joint angle, rad, in [-1.5, 1.5].
        #[serde(default = "d_target")]
        #[schema(minimum = -1.5, maximum = 1.5, default = 0.5)]
        target_rad: f64,
        /// Time to reach it, s, in [0.01, 600].
        #[serde(default = "d_tdur")]
        #[schema(minimum = 0.01, maximum = 600.0, default = 1.0)]
        duration_s: f64,
    },
    /// Minimum-jerk move.
    MinJerk {
        /// rad, in [-1.5, 1.5].
        #[serde(default = "d_target")]
        #[schema(minimum = -1.5, maximum = 1.5, default = 0.5)]
        target_rad: f64,
        /// s, in [0.01, 600].
        #[serde(default = "d_tdur")]
        #[schema(minimum = 0.01, maximum = 600.0, default = 1.0)]
        duration_s: f64,
    },
    /// A step (its derivatives are zero: the controller sees a jump).
    Step {
        /// rad, in [-1.5, 1.5].
        #[serde(default = "d_target")]
        #[schema(minimum = -1.5, maximum = 1.5, default = 0.5)]
        target_rad: f64,
    },
    /// Linear sweep from f0 to f1.
    Chirp {
        /// rad, in (0, 0.5].
        #[schema(exclusive_minimum = 0.0, maximum = 0.5)]
        amplitude_rad: f64,
        /// Hz, in [0.01, 100].
        #[schema(minimum = 0.01, maximum = 100.0)]
        f0_hz: f64,
        /// Hz, in [0.01, 100].
        #[schema(minimum = 0.01, maximum = 100.0)]
        f1_hz: f64,
        /// s, in [0.01, 600].
        #[schema(minimum = 0.01, maximum = 600.0)]
        duration_s: f64,
    },
    /// Band-limited multisine noise for identification (Fig. 5: 0.3-25 Hz).
    Noise {
        /// rad, in (0, 0.5].
        #[schema(exclusive_minimum = 0.0, maximum = 0.5)]
        rms_rad: f64,
        /// Hz, in [0.01, 100].
        #[schema(minimum = 0.01, maximum = 100.0)]
        f_lo_hz: f64,
        /// Hz, in (f_lo_hz, 100].
        #[schema(exclusive_minimum = 0.01, maximum = 100.0)]
        f_hi_hz: f64,
    },
}

impl Default for TrajectoryDto {
    fn default() -> Self {
        Self::Bezier { order: 4, target_rad: 0.5, duration_s: 1.0 }
    }
}

impl From<TrajectoryDto> for TrajectorySpec {
    fn from(t: TrajectoryDto) -> Self {
        match t {
            TrajectoryDto::Bezier { order, target_rad, duration_s } => Self::Bezier { order, target_rad, duration_s },
            TrajectoryDto::MinJerk { target_rad, duration_s } => Self::MinJerk { target_rad, duration_s },
            TrajectoryDto::Step { target_rad } => Self::Step { target_rad },
            TrajectoryDto::Chirp { amplitude_rad, f0_hz, f1_hz, duration_s } => {
                Self::Chirp { amplitude_rad, f0_hz, f1_hz, duration_s }
            }
            TrajectoryDto::Noise { rms_rad, f_lo_hz, f_hi_hz } => Self::Noise { rms_rad, f_lo_hz, f_hi_hz },
        }
    }
}

/// Payload at the tip.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PayloadDto {
    /// kg, in [0, 0.3].
    #[serde(default)]
    #[schema(minimum = 0.0, maximum = 0.3, default = 0.0)]
    pub mass_kg: f64,
    /// kg m^2, in [0, 0.01].
    #[serde(default)]
    #[schema(minimum = 0.0, maximum = 0.01, default = 0.0)]
    pub inertia_kgm2: f64,
}

impl From<PayloadDto> for Payload {
    fn from(p: PayloadDto) -> Self {
        Self { mass_kg: p.mass_kg, inertia_kgm2: p.inertia_kgm2 }
    }
}
impl From<Payload> for PayloadDto {
    fn from(p: Payload) -> Self {
        Self { mass_kg: p.mass_kg, inertia_kgm2: p.inertia_kgm2 }
    }
}

fn d_duration() -> f64 {
    5.0
}
fn d_seed() -> u64 {
    1
}

/// `POST /api/v1/experiments` body. Every field but `rig` has the paper's default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExperimentRequest {
    /// A rig id from `GET /api/v1/rigs`.
    #[schema(min_length = 1, max_length = 32, pattern = "^[A-Za-z0-9_-]+$")]
    pub rig: String,
    #[serde(default)]
    pub controller: ControllerDto,
    #[serde(default)]
    pub gains: GainsDto,
    #[serde(default)]
    pub trajectory: TrajectoryDto,
    #[serde(default)]
    pub payload: PayloadDto,
    /// Length of the record, s, in [0.002, 600].
    #[serde(default = "d_duration")]
    #[schema(minimum = 0.002, maximum = 600.0, default = 5.0)]
    pub duration_s: f64,
    #[serde(default)]
    pub plant: PlantSpecDto,
    /// Seed of the simulated sensor noise (and the noise trajectory).
    #[serde(default = "d_seed", deserialize_with = "integer::de")]
    #[schema(default = 1)]
    pub seed: u64,
    #[serde(default)]
    pub pacing: PacingDto,
    /// Who submits (free text, 1-64 printable characters); "anonymous" if absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 64, pattern = "^[^\\x00-\\x1f\\x7f]+$")]
    pub owner: Option<String>,
    /// Run even if the stability analysis refuses the design (simulated rigs only).
    #[serde(default)]
    pub allow_unstable: bool,
    /// Run on the digital twin of a real rig: the simulated arm with this request, as a
    /// batch job; it never touches the arm (for when the rig is down or busy).
    #[serde(default)]
    pub twin: bool,
}

impl ExperimentRequest {
    /// The rt-core spec (not validated yet).
    pub fn spec(&self) -> ExperimentSpec {
        ExperimentSpec {
            controller: self.controller.into(),
            gains: self.gains.into(),
            trajectory: self.trajectory.into(),
            payload: self.payload.into(),
            duration_s: self.duration_s,
            plant: (&self.plant).into(),
            seed: self.seed,
            ..ExperimentSpec::default()
        }
    }
}

/// Analysis request bodies share the experiment's model fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct StabilityRequest {
    #[serde(default)]
    pub controller: ControllerDto,
    #[serde(default)]
    pub gains: GainsDto,
    #[serde(default)]
    pub payload: PayloadDto,
    #[serde(default)]
    pub plant: PlantSpecDto,
    /// Payload range for the sweep, kg, [low, high] within [0, 0.3] (default [0, 0.3]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Vec<f64>>, min_items = 2, max_items = 2)]
    pub payload_range_kg: Option<[f64; 2]>,
    /// Points in the sweep, 2..=31 (default 7).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 2, maximum = 31, default = 7)]
    pub points: Option<u32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrfRequest {
    #[serde(default)]
    pub controller: ControllerDto,
    #[serde(default)]
    pub gains: GainsDto,
    #[serde(default)]
    pub payload: PayloadDto,
    #[serde(default)]
    pub plant: PlantSpecDto,
    /// Hz, in [0.001, 240), default 0.1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.001, exclusive_maximum = 240.0, default = 0.1)]
    pub f_min_hz: Option<f64>,
    /// Hz, in (f_min_hz, 240] (below Nyquist), default 50.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.001, maximum = 240.0, default = 50.0)]
    pub f_max_hz: Option<f64>,
    /// Grid points, 2..=2000, default 400.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 2, maximum = 2000, default = 400)]
    pub points: Option<u32>,
}

/// `POST /api/v1/analysis/trajectory`: a reference trajectory sampled for a preview.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryRequest {
    #[serde(default)]
    pub trajectory: TrajectoryDto,
    /// Seconds to sample, in (0, 600], default 5 (the experiment's duration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 600.0, default = 5.0)]
    pub duration_s: Option<f64>,
    /// Points, 2..=2000, default 250.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 2, maximum = 2000, default = 250)]
    pub points: Option<u32>,
    /// Seed of the noise trajectory, as in an experiment.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 0)]
    pub seed: Option<u64>,
}

/// The reference and its exact derivatives (rad, rad/s, rad/s^2) at evenly spaced times.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrajectoryPreviewDto {
    pub t: Vec<f64>,
    pub theta: Vec<f64>,
    pub dtheta: Vec<f64>,
    pub ddtheta: Vec<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct DerivedGainsDto {
    pub kp: f64,
    pub kv: f64,
    /// 1/(Kc Df); null where not finite.
    #[schema(value_type = Option<f64>)]
    pub gamma: f64,
    /// Kp and Kv were derived by Eq. (14).
    pub from_eq14: bool,
}

impl From<DerivedGains> for DerivedGainsDto {
    fn from(d: DerivedGains) -> Self {
        Self { kp: d.kp, kv: d.kv, gamma: d.gamma, from_eq14: d.from_eq14 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Eq23Dto {
    pub holds: bool,
    /// Open interval of alpha allowed with the other gains fixed; null if none (a bound is
    /// null where it is not finite).
    #[schema(value_type = Option<Vec<Option<f64>>>)]
    pub alpha_interval: Option<[f64; 2]>,
    /// null where not finite (degenerate gains).
    #[schema(value_type = Option<f64>)]
    pub c1: f64,
    #[schema(value_type = Option<f64>)]
    pub c2: f64,
}

impl From<Eq23> for Eq23Dto {
    fn from(e: Eq23) -> Self {
        Self { holds: e.holds, alpha_interval: e.alpha_interval.map(|(a, b)| [a, b]), c1: e.c1, c2: e.c2 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct PoleDto {
    /// rad/s (s = ln(z)/Ts); null where not finite.
    #[schema(value_type = Option<f64>)]
    pub re: f64,
    #[schema(value_type = Option<f64>)]
    pub im: f64,
    #[schema(value_type = Option<f64>)]
    pub z_abs: f64,
}

impl From<&Pole> for PoleDto {
    fn from(p: &Pole) -> Self {
        Self { re: p.re, im: p.im, z_abs: p.z_abs }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SweepPointDto {
    pub payload_kg: f64,
    pub stable: bool,
    #[schema(value_type = Option<f64>)]
    pub max_z_abs: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ClosedLoopDto {
    /// Stable at the requested payload and at every payload of the sweep.
    pub stable: bool,
    /// Poles at the requested payload.
    pub poles: Vec<PoleDto>,
    #[schema(value_type = Option<f64>)]
    pub max_z_abs: f64,
    pub sweep: Vec<SweepPointDto>,
}

impl ClosedLoopDto {
    pub fn new(at: &LoopStability, sweep: &[LoopStability]) -> Self {
        Self {
            stable: at.stable && sweep.iter().all(|s| s.stable),
            poles: at.poles.iter().map(PoleDto::from).collect(),
            max_z_abs: at.max_z_abs,
            sweep: sweep
                .iter()
                .map(|s| SweepPointDto { payload_kg: s.payload_kg, stable: s.stable, max_z_abs: s.max_z_abs })
                .collect(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StabilityDto {
    pub eq23: Eq23Dto,
    pub closed_loop: ClosedLoopDto,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ModeDto {
    pub frequency_hz: f64,
    pub damping_ratio: f64,
    /// Residue of Gamma_coup/theta_m, N m/rad.
    pub residue: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ModelDto {
    pub plant: PlantDto,
    pub payload_kg: f64,
    pub modes: Vec<ModeDto>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FrfDto {
    pub frequency_hz: Vec<f64>,
    /// dB; null where not finite (a pole on the grid, degenerate gains).
    #[schema(value_type = Vec<Option<f64>>)]
    pub open_loop_db: Vec<f64>,
    #[schema(value_type = Vec<Option<f64>>)]
    pub closed_loop_db: Vec<f64>,
    /// Per mode, dB.
    #[schema(value_type = Vec<Option<f64>>)]
    pub attenuation_db: Vec<f64>,
    #[schema(value_type = Option<f64>)]
    pub tip_dc_gain: f64,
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

/// `GET /api/v1/experiments/{id}/frf`: the FRF of a stored record (Fig. 5), Welch's H1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RecordFrfDto {
    pub experiment: i64,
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
    /// The stored experiment whose theta_m -> Gamma_c FRF (G2) is fitted: a noise
    /// trajectory's record (Fig. 5).
    #[serde(deserialize_with = "integer::de")]
    #[schema(minimum = 1)]
    pub experiment: i64,
    /// Modes to fit, 1..=8 (default 3, as Eq. 24).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 1, maximum = 8, default = 3)]
    pub modes: Option<u32>,
    /// The band fitted, Hz; default the record's noise band (else 0.3-25 Hz).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 250.0)]
    pub f_min_hz: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 250.0)]
    pub f_max_hz: Option<f64>,
    /// Samples per Welch segment (default: the power of two nearest a sixth of the record).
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
    /// Mean coherence over [0.8, 1.25] of the mode's frequency.
    pub coherence: f64,
    /// Relative RMS misfit over that band.
    pub local_error: f64,
}

/// An identified model of the arm (stored; usable by its id).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct IdentifiedModelDto {
    pub id: i64,
    /// The record it was fitted to, and what that record's arm carried.
    pub experiment: i64,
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
    pub nperseg: u32,
    pub segments: u32,
}

/// `POST /api/v1/experiments/{id}/replay` (and `rig-gateway verify ID`): the record run
/// again from what it stored, and whether the samples are the same bit for bit.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ReplayDto {
    pub experiment: i64,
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
    /// Payload range, kg, within [0, 0.3] (default 0 to 0.3; the two ends in either order).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 0.3, default = 0.0)]
    pub payload_min_kg: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 0.3, default = 0.3)]
    pub payload_max_kg: Option<f64>,
    /// Payloads across the range the damping is taken over, 1..=16 (default 4).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 1, maximum = 16, default = 4)]
    pub payloads: Option<u32>,
    /// The Kc and Df ranges searched (a log grid), each end in (0, 100] (defaults 0.1 to 4
    /// and 0.2 to 4; the ends in either order; equal ends search one value).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = 0.1)]
    pub kc_min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = 4.0)]
    pub kc_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = 0.2)]
    pub df_min: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = 4.0)]
    pub df_max: Option<f64>,
    /// Grid points per axis, 2..=60 (default 40).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 2, maximum = 60, default = 40)]
    pub points: Option<u32>,
    /// The first modes whose damping counts, 1..=4 (default 2).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 1, maximum = 4, default = 2)]
    pub modes: Option<u32>,
    /// Stability margin: every pole within |z| <= 1 - margin, in [0, 0.5) (default 1e-4).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, exclusive_maximum = 0.5, default = 0.0001)]
    pub margin: Option<f64>,
    /// Slowest decay rate any pole may have, 1/s (default: that of the base gains).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 1000.0)]
    pub min_decay_per_s: Option<f64>,
    /// Also vary alpha_hat (x 0.7 to 1.4) and beta (x 0.5 to 4) around the base gains' at the
    /// best Kc, Df points (default false).
    #[serde(default)]
    pub tune_alpha_beta: bool,
    /// Candidates checked by simulation, 1..=20 (default 5).
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 1, maximum = 20, default = 5)]
    pub verify: Option<u32>,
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
        Self { t: s.t, seq: s.seq, signals: sample_signals(s).into(), flags: s.flags }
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
    pub fn new(id: i64) -> Self {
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
    /// Realtime runs: the loop's figures over the run, microseconds.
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
    pub id: i64,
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
    pub links: LinksDto,
}

/// `GET /api/v1/experiments` page.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ExperimentPage {
    pub items: Vec<ExperimentView>,
    /// Pass as `cursor` for the next page; null on the last.
    pub next_cursor: Option<String>,
}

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
    pub current_job: Option<i64>,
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
    pub experiment: Option<i64>,
    pub yours: bool,
    /// Estimated seconds until it ends.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub eta_s: Option<f64>,
    /// "walk-up" or "slot".
    pub lease: String,
}

/// `POST /api/v1/bookings`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct BookingRequest {
    /// A rig id from `GET /api/v1/rigs`.
    pub rig: String,
    /// RFC 3339, any offset: `2026-12-14T09:00:00Z`.
    #[schema(format = DateTime)]
    pub start: String,
    #[schema(format = DateTime)]
    pub end: String,
    /// Instructors and admins book for another user (default: the caller).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
    /// "slot" (default) or "maintenance" (instructors and admins: blocks the rig).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<crate::booking::Kind>,
    /// Up to 200 characters.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_length = 200)]
    pub note: Option<String>,
}

/// `POST /api/v1/bookings/{id}/extend`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ExtendRequest {
    /// The new end, RFC 3339; the time up to it must be free.
    #[schema(format = DateTime)]
    pub end: String,
}

/// A booking. Other users' bookings show only when the rig is taken.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BookingView {
    pub id: i64,
    pub rig: String,
    pub kind: crate::booking::Kind,
    pub start: String,
    pub end: String,
    /// "upcoming", "active", "ended" or "cancelled".
    pub status: String,
    /// The caller holds it.
    pub yours: bool,
    /// The holder (shown to the holder and to staff; a maintenance block's always).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub created_by: Option<String>,
    #[serde(rename = "self")]
    pub this: String,
}

/// `GET /api/v1/bookings`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct BookingPage {
    pub items: Vec<BookingView>,
    pub from: String,
    pub to: String,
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
    pub experiment: i64,
    pub users: Vec<String>,
}

/// `POST /api/v1/auth/calendar-key`: the calendar feed's address, shown once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CalendarKeyDto {
    /// Subscribe to this in a calendar app; it shows the caller's bookings. Making a new
    /// one turns the old one off.
    pub url: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct AcceptedDto {
    pub id: i64,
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
    pub continues: Option<i64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RigActionDto {
    pub rig: String,
    pub state: String,
    pub detail: String,
}

/// The JSON export of a record (`?format=json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SampleExport {
    /// How the record was made: controller, gains, trajectory, payload, plant, seed, version.
    #[schema(value_type = Object)]
    pub metadata: serde_json::Value,
    pub samples: Vec<ExportSampleDto>,
}

/// One health check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct HealthCheckDto {
    pub ok: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// A rig's loop, as the health check sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RigHealthDto {
    pub id: String,
    /// The loop ticked within the last second.
    pub ok: bool,
    /// idle, arming, running, settling, stopping, faulted.
    pub state: String,
    pub ticks: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// The Zenoh session, as the health check sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ZenohHealthDto {
    /// peer, client or off.
    pub mode: String,
    /// The session is open.
    pub session: bool,
    /// As configured: a peer's session is open (a client waiting for its router is still ok).
    pub ok: bool,
    pub routers: u64,
    pub peers: u64,
}

/// `GET /api/v1/health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct HealthDto {
    /// "ready" or "unavailable".
    pub status: String,
    /// The process answers (always true in an answer).
    pub live: bool,
    /// Every check passed (and the gateway is not shutting down).
    pub ready: bool,
    pub version: String,
    /// The database takes a write.
    pub database: HealthCheckDto,
    /// Free space above the watermark, and no storage fault.
    pub storage: StorageHealthDto,
    pub rigs: Vec<RigHealthDto>,
    pub zenoh: ZenohHealthDto,
}

/// `GET /api/v1/storage`: the figures to plan a disk with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StorageDto {
    pub data_dir: String,
    /// Free bytes on the data directory's filesystem.
    pub free_bytes: u64,
    /// New records are refused (507) when they would leave less than this free.
    pub min_free_bytes: u64,
    /// Bytes promised to records queued or running.
    pub promised_bytes: u64,
    /// The reserve file is in place.
    pub reserve: bool,
    pub database_bytes: u64,
    /// The write-ahead log now; it is cut back to `wal_limit_bytes` after each checkpoint
    /// (it can only grow past that while another process holds a read transaction open).
    pub wal_bytes: u64,
    pub wal_limit_bytes: u64,
    /// What a stored sample costs, bytes (as admission counts it).
    pub bytes_per_sample: u64,
    /// What a minute of 500 Hz record costs, bytes.
    pub bytes_per_minute_of_record: u64,
    /// Samples older than this many days are removed (records kept); absent: kept forever.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub retention_days: Option<u32>,
    /// Largest storage per owner, bytes; absent: unlimited.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub quota_bytes_per_owner: Option<u64>,
    /// The storage fault now, if any.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    /// Largest first.
    pub owners: Vec<OwnerUsageDto>,
}

/// What one owner's records take.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct OwnerUsageDto {
    pub owner: String,
    pub experiments: u64,
    /// Samples stored (pruned ones not counted).
    pub stored_samples: u64,
    /// Estimated bytes, as the quota counts them.
    pub bytes: u64,
}

/// The data directory's state in `GET /api/v1/health`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StorageHealthDto {
    pub ok: bool,
    /// Free bytes on the data directory's filesystem.
    pub free_bytes: u64,
    /// New records are refused below this (`storage.min_free_mb`).
    pub min_free_bytes: u64,
    /// Bytes promised to records queued or running.
    pub promised_bytes: u64,
    /// The reserve file is in place (it is released at the first "disk full").
    pub reserve: bool,
    /// The storage fault now: full, io, read_only, busy, corrupt or other.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fault: Option<String>,
    /// Why it is not ok.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// An error, as RFC 9457 `application/problem+json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Problem {
    /// A URI naming the problem kind (`.../problems/validation`, `.../not-found`, ...).
    #[serde(rename = "type")]
    pub kind: String,
    /// The status code's reason phrase.
    pub title: String,
    /// The HTTP status code.
    pub status: u16,
    /// What went wrong and what to change.
    pub detail: String,
    /// For validation errors: the field path, e.g. `gains.alpha`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// Integer fields that also take a JSON number with no fractional part (`6.0`), as JSON
/// Schema's `integer` does; anything else is refused with the field's path.
mod integer {
    use serde::de::{Deserializer, Error};
    use serde::Deserialize;

    fn integral<'de, D: Deserializer<'de>, T: TryFrom<u64>>(n: serde_json::Number) -> Result<T, D::Error> {
        let v = match (n.as_u64(), n.as_f64()) {
            (Some(v), _) => v,
            (None, Some(f)) if f >= 0.0 && f.fract() == 0.0 && f <= u64::MAX as f64 => f as u64,
            _ => return Err(D::Error::custom(format!("must be a non-negative integer, got {n}"))),
        };
        T::try_from(v).map_err(|_| D::Error::custom(format!("{v} is out of range")))
    }

    pub fn de<'de, D: Deserializer<'de>, T: TryFrom<u64>>(d: D) -> Result<T, D::Error> {
        integral::<D, T>(serde_json::Number::deserialize(d)?)
    }

    pub fn de_opt<'de, D: Deserializer<'de>, T: TryFrom<u64>>(d: D) -> Result<Option<T>, D::Error> {
        match Option::<serde_json::Number>::deserialize(d)? {
            None => Ok(None),
            Some(n) => integral::<D, T>(n).map(Some),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_and_round_trip() {
        let r: ExperimentRequest = serde_json::from_str(r#"{"rig":"sim"}"#).unwrap();
        assert_eq!(r.spec().controller, ControllerKind::Irc);
        assert_eq!(r.spec().gains, Gains::default());
        assert_eq!(r.spec().trajectory, TrajectorySpec::default());
        assert_eq!(r.duration_s, 5.0);
        let back: ExperimentRequest = serde_json::from_str(&serde_json::to_string(&r).unwrap()).unwrap();
        assert_eq!(back, r);
        let t: TrajectoryDto =
            serde_json::from_str(r#"{"kind":"noise","rms_rad":0.01,"f_lo_hz":0.3,"f_hi_hz":25}"#).unwrap();
        assert!(matches!(t, TrajectoryDto::Noise { .. }));
        assert!(serde_json::from_str::<ExperimentRequest>(r#"{"rig":"sim","colour":"red"}"#).is_err());
        let r: StabilityRequest = serde_json::from_str(r#"{"points": 6.0}"#).unwrap();
        assert_eq!(r.points, Some(6));
        assert!(serde_json::from_str::<StabilityRequest>(r#"{"points": 6.5}"#).is_err());
        let r: ExperimentRequest = serde_json::from_str(r#"{"rig": "sim", "seed": 7.0}"#).unwrap();
        assert_eq!(r.seed, 7);
        let s = Sample { theta_t: f64::NAN, ..Sample::default() };
        let j = serde_json::to_value(SampleDto::from(&s)).unwrap();
        assert!(j["theta_t"].is_null());
    }
}
