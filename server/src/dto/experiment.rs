//! `POST /api/v1/experiments`: the request, every field with the paper's default, and its
//! parts (controller, gains, trajectory, payload, plant) with their conversion to rt-core's
//! `ExperimentSpec`. Unknown fields are refused.

use rt_core::controller::{ControllerKind, Gains};
use rt_core::experiment::ExperimentSpec;
use rt_core::params::{Payload, PlantPreset};
use rt_core::trajectory::TrajectorySpec;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::*;

/// The controller: the modified IRC of Fig. 3(b) (default), the inner PD loop alone, or
/// the classic IRC of Fig. 3(a).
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
    #[schema(minimum = 0.002, maximum = 0.1, default = d_alpha)]
    pub alpha: f64,
    /// The controller's estimate of alpha for the G_m inversion, s, in (0, 0.1].
    #[serde(default = "d_alpha")]
    #[schema(exclusive_minimum = 0.0, maximum = 0.1, default = d_alpha)]
    pub alpha_hat: f64,
    /// Low-pass time constant of the outer loop, s, in (0, 0.1].
    #[serde(default = "d_beta")]
    #[schema(exclusive_minimum = 0.0, maximum = 0.1, default = d_beta)]
    pub beta: f64,
    /// IRC gain, in (0, 100].
    #[serde(default = "d_kc")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = d_kc)]
    pub kc: f64,
    /// IRC feed-through, N m/rad, in (0, 100].
    #[serde(default = "d_df")]
    #[schema(exclusive_minimum = 0.0, maximum = 100.0, default = d_df)]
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
        Self { alpha: d_alpha(), alpha_hat: d_alpha(), beta: d_beta(), kc: d_kc(), df: d_df(), kp: None, kv: None }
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
        #[schema(minimum = 3, maximum = 15, default = d_order)]
        order: u32,
        /// Final joint angle, rad, in [-1.5, 1.5].
        #[serde(default = "d_target")]
        #[schema(minimum = -1.5, maximum = 1.5, default = d_target)]
        target_rad: f64,
        /// Time to reach it, s, in [0.01, 600].
        #[serde(default = "d_tdur")]
        #[schema(minimum = 0.01, maximum = 600.0, default = d_tdur)]
        duration_s: f64,
    },
    /// Minimum-jerk move.
    MinJerk {
        /// rad, in [-1.5, 1.5].
        #[serde(default = "d_target")]
        #[schema(minimum = -1.5, maximum = 1.5, default = d_target)]
        target_rad: f64,
        /// s, in [0.01, 600].
        #[serde(default = "d_tdur")]
        #[schema(minimum = 0.01, maximum = 600.0, default = d_tdur)]
        duration_s: f64,
    },
    /// A step (its derivatives are zero: the controller sees a jump).
    Step {
        /// rad, in [-1.5, 1.5].
        #[serde(default = "d_target")]
        #[schema(minimum = -1.5, maximum = 1.5, default = d_target)]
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
    /// The periodic multisine of the identification experiment the gateway designs
    /// (`POST /api/v1/analysis/identification-design` fills every field): harmonics of
    /// 1/period_s in the band, all of them near `focus_hz`, a sparse logarithmic set between,
    /// Schroeder phases, a fade-in of settle_s, then whole periods.
    Multisine {
        /// rad, in (0, 0.5].
        #[schema(exclusive_minimum = 0.0, maximum = 0.5)]
        rms_rad: f64,
        /// Hz, in [0.01, 100].
        #[schema(minimum = 0.01, maximum = 100.0)]
        f_lo_hz: f64,
        /// Hz, in (f_lo_hz, 100].
        #[schema(exclusive_minimum = 0.01, maximum = 100.0)]
        f_hi_hz: f64,
        /// s, in [1, 300], a whole number of 2 ms ticks.
        #[schema(minimum = 1.0, maximum = 300.0)]
        period_s: f64,
        /// The fade-in before the first whole period, s, in [0, 300].
        #[schema(minimum = 0.0, maximum = 300.0)]
        settle_s: f64,
        /// Up to 4 mode frequencies (Hz, in the band) whose neighbourhoods get every line.
        #[serde(default)]
        #[schema(value_type = Vec<f64>, max_items = 4)]
        focus_hz: Focus,
    },
}

/// Up to [`MAX_FOCUS`](rt_core::trajectory::MAX_FOCUS) frequencies, a list on the wire (the
/// unused places, 0, left out).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Focus(pub [f64; rt_core::trajectory::MAX_FOCUS]);

impl Focus {
    pub fn from_slice(v: &[f64]) -> Self {
        let mut f = [0.0; rt_core::trajectory::MAX_FOCUS];
        for (a, b) in f.iter_mut().zip(v.iter().filter(|x| **x != 0.0)) {
            *a = *b;
        }
        Self(f)
    }
}

impl Serialize for Focus {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<f64> = self.0.iter().copied().filter(|f| *f != 0.0).collect();
        v.serialize(s)
    }
}

impl<'de> Deserialize<'de> for Focus {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let v = Vec::<f64>::deserialize(d)?;
        if v.len() > rt_core::trajectory::MAX_FOCUS {
            return Err(serde::de::Error::custom(format!(
                "at most {} focus frequencies, got {}",
                rt_core::trajectory::MAX_FOCUS,
                v.len()
            )));
        }
        let mut f = [0.0; rt_core::trajectory::MAX_FOCUS];
        f[..v.len()].copy_from_slice(&v);
        Ok(Self(f))
    }
}

impl Default for TrajectoryDto {
    fn default() -> Self {
        Self::Bezier { order: d_order(), target_rad: d_target(), duration_s: d_tdur() }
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
            TrajectoryDto::Multisine { rms_rad, f_lo_hz, f_hi_hz, period_s, settle_s, focus_hz } => {
                Self::Multisine { rms_rad, f_lo_hz, f_hi_hz, period_s, settle_s, focus_hz: focus_hz.0 }
            }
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
    #[schema(minimum = 0.002, maximum = 600.0, default = d_duration)]
    pub duration_s: f64,
    #[serde(default)]
    pub plant: PlantSpecDto,
    /// Seed of the simulated sensor noise (and the noise trajectory).
    #[serde(default = "d_seed", deserialize_with = "integer::de")]
    #[schema(default = d_seed)]
    pub seed: u64,
    #[serde(default)]
    pub pacing: RunMode,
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

#[cfg(test)]
mod tests {
    use rt_core::sample::Sample;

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
