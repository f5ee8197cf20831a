//! `/api/v1/analysis/*` on a model (stability, FRF, trajectory preview) and the stability
//! figures every record carries.

use rt_core::analysis::closed_loop::{LoopStability, Pole};
use rt_core::analysis::eq23::Eq23;
use rt_core::controller::DerivedGains;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::*;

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
    /// Points in the sweep, 2..=31.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 2, maximum = 31, default = defaults::stability_points)]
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
    /// Hz, in [0.001, 240).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.001, exclusive_maximum = 240.0, default = defaults::frf_f_min_hz)]
    pub f_min_hz: Option<f64>,
    /// Hz, in (f_min_hz, 240] (below Nyquist).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.001, maximum = 240.0, default = defaults::frf_f_max_hz)]
    pub f_max_hz: Option<f64>,
    /// Grid points, 2..=2000.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 2, maximum = 2000, default = defaults::frf_points)]
    pub points: Option<u32>,
}

/// `POST /api/v1/analysis/trajectory`: a reference trajectory sampled for a preview.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct TrajectoryRequest {
    #[serde(default)]
    pub trajectory: TrajectoryDto,
    /// Seconds to sample, in (0, 600] (by default an experiment's default duration).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 600.0, default = defaults::preview_duration_s)]
    pub duration_s: Option<f64>,
    /// Points, 2..=2000.
    #[serde(default, skip_serializing_if = "Option::is_none", deserialize_with = "integer::de_opt")]
    #[schema(minimum = 2, maximum = 2000, default = defaults::preview_points)]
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
