//! Physical parameters of the arm and its instrumentation, with their defaults and limits.
//!
//! Table I of the paper gives the mechanics; what it leaves out (friction, sensor scales,
//! noise) is chosen here and documented on each field, so a user can see exactly which
//! numbers are the paper's and which are ours.

use crate::error::{ParamError, Range};

/// Sampling period of the controller, 2 ms (Sec. II).
pub const TS: f64 = 0.002;
/// Largest number of kept flexible modes.
pub const MAX_MODES: usize = 8;
/// Longest experiment a single run may last, in seconds (bounds memory: 500 Hz x 600 s).
pub const MAX_DURATION_S: f64 = 600.0;
/// Largest payload the rig is rated for (Table I).
pub const MAX_PAYLOAD_KG: f64 = 0.3;
/// Largest payload rotational inertia accepted (a 0.3 kg point mass of 5 cm radius is 7.5e-4).
pub const MAX_PAYLOAD_INERTIA: f64 = 0.01;

/// Which simulated arm to build.
// 224 bytes with an identified model inline: on purpose, so that a spec stays `Copy` and
// allocation-free (it is copied into the loop thread's experiment).
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum PlantPreset {
    /// Physics from Table I: Euler-Bernoulli link by finite elements, truncated modes.
    #[default]
    Table1,
    /// The identified model of Eq. (24), a linear 3-mode plant in measured units.
    Eq24,
    /// A model identified from a record (`analysis::identify`), used like Eq. (24).
    Identified(IdentifiedPlant),
}

impl PlantPreset {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Table1 => "table1",
            Self::Eq24 => "eq24",
            Self::Identified(_) => "identified",
        }
    }
}

/// An identified modal model as a plant (fixed size, so a spec stays `Copy` and the loop
/// never allocates for it): omega_i, zeta_i, r_i of G2 and the feed-through J_res, fitted at
/// payload `payload_kg`. For another payload each mode is scaled by the ratio Table I's
/// physics predicts between the two payloads, as the `eq24` plant is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IdentifiedPlant {
    pub modes: usize,
    pub omega: [f64; MAX_MODES],
    pub zeta: [f64; MAX_MODES],
    pub residue: [f64; MAX_MODES],
    pub j_res: f64,
    pub payload_kg: f64,
}

impl IdentifiedPlant {
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(1..=MAX_MODES).contains(&self.modes) {
            return Err(ParamError::new(
                "plant.modes",
                format!("must hold 1 to {MAX_MODES} modes, got {}", self.modes),
            ));
        }
        for i in 0..self.modes {
            let (w, z, r) = (self.omega[i], self.zeta[i], self.residue[i]);
            if !(w.is_finite() && w > 0.0 && z.is_finite() && (0.0..1.0).contains(&z) && r.is_finite() && r > 0.0) {
                return Err(ParamError::new(
                    format!("plant.modes[{i}]"),
                    format!("needs omega > 0, 0 <= zeta < 1 and a residue > 0, got {w}, {z}, {r}"),
                ));
            }
        }
        if !(self.j_res.is_finite() && self.j_res >= 0.0) {
            return Err(ParamError::new("plant.feedthrough_kgm2", format!("must be >= 0, got {}", self.j_res)));
        }
        Payload::new(self.payload_kg).validate()
    }
}

/// The payload at the tip.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Payload {
    /// M_P, kg, in [0, 0.3].
    pub mass_kg: f64,
    /// J_P, kg m^2, in [0, 0.01].
    pub inertia_kgm2: f64,
}

impl Payload {
    pub fn new(mass_kg: f64) -> Self {
        Self { mass_kg, inertia_kgm2: 0.0 }
    }
    pub fn validate(&self) -> Result<(), ParamError> {
        Range::closed(0.0, MAX_PAYLOAD_KG, "kg").check("payload.mass_kg", self.mass_kg)?;
        Range::closed(0.0, MAX_PAYLOAD_INERTIA, "kg m^2").check("payload.inertia_kgm2", self.inertia_kgm2)?;
        Ok(())
    }
}

/// Mechanics of the arm (Section III, Table I) plus friction.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmParams {
    /// EI, N m^2 (Table I: 2.40).
    pub ei: f64,
    /// L, m (Table I: 1.26).
    pub length: f64,
    /// rho, kg/m (Table I: 0.268).
    pub rho: f64,
    /// J0, motor + hub inertia at the joint, kg m^2 (Table I: 0.79).
    pub j0: f64,
    /// n, gear ratio (Table I: 50).
    pub gear: f64,
    /// K, N m/V (Table I: 0.474); the joint torque is n K V.
    pub motor_k: f64,
    /// nu, viscous friction at the joint, N m s/rad. Not in Table I; 0.05 (small, as for a
    /// harmonic drive at these speeds). The controller's Eq. (14) uses its own `nu_design`.
    pub nu: f64,
    /// Coulomb friction at the joint, N m. Chosen so that with the paper's gains the joint
    /// stops within ~1e-4 rad (0.02 % of 0.5 rad) of its target, as Sec. V reports:
    /// the PD stiffness is n K Kp = J0/alpha^2 = 7900 N m/rad.
    pub coulomb_nm: f64,
    /// Static (break-away) friction, N m, >= Coulomb; the Stribeck curve joins the two.
    pub stiction_nm: f64,
    /// Stribeck velocity, rad/s.
    pub stribeck_rad_s: f64,
    /// Amplifier saturation, V (+-10 V).
    pub v_max: f64,
    /// Number of flexible modes kept, 1..=8 (default 4). The `eq24` plant has 3 and uses
    /// min(modes, 3).
    pub modes: usize,
    /// Modal damping ratios. Modes 1-3 from Eq. (24)'s denominators
    /// (0.07 = 2 zeta_1 omega_1, ...); higher modes take mode 3's.
    pub damping: [f64; MAX_MODES],
    /// Finite elements along the link for the `table1` modes.
    pub elements: usize,
}

/// zeta_i = c_i / (2 sqrt(k_i)) from Eq. (24): s^2 + 0.07 s + 43.5, + 0.25 s + 1668, + 0.41 s + 1.32e4.
pub const EQ24_DAMPING: [f64; 3] =
    [0.07 / (2.0 * 6.595_452_979_136_46), 0.25 / (2.0 * 40.841_155_713_324_26), 0.41 / (2.0 * 114.891_252_930_760_6)];
/// Eq. (24) residues (numerators), N m/rad in measured units.
pub const EQ24_RESIDUES: [f64; 3] = [3.95, 3.69, 2.68];
/// Eq. (24) squared natural frequencies, (rad/s)^2.
pub const EQ24_OMEGA_SQ: [f64; 3] = [43.5, 1668.0, 1.32e4];

impl Default for ArmParams {
    fn default() -> Self {
        let mut damping = [EQ24_DAMPING[2]; MAX_MODES];
        damping[..3].copy_from_slice(&EQ24_DAMPING);
        Self {
            ei: 2.40,
            length: 1.26,
            rho: 0.268,
            j0: 0.79,
            gear: 50.0,
            motor_k: 0.474,
            nu: 0.05,
            coulomb_nm: 0.6,
            stiction_nm: 0.8,
            stribeck_rad_s: 0.01,
            v_max: 10.0,
            modes: 4,
            damping,
            elements: 24,
        }
    }
}

impl ArmParams {
    /// n K, joint torque per volt.
    pub fn nk(&self) -> f64 {
        self.gear * self.motor_k
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        let pos = |f: &str, v: f64| Range::open_closed(0.0, 1e6, "").check(f, v).map(|_| ());
        pos("arm.ei", self.ei)?;
        pos("arm.length", self.length)?;
        pos("arm.rho", self.rho)?;
        pos("arm.j0", self.j0)?;
        pos("arm.gear", self.gear)?;
        pos("arm.motor_k", self.motor_k)?;
        pos("arm.v_max", self.v_max)?;
        Range::closed(0.0, 100.0, "N m s/rad").check("arm.nu", self.nu)?;
        Range::closed(0.0, 100.0, "N m").check("arm.coulomb_nm", self.coulomb_nm)?;
        Range::closed(self.coulomb_nm, 100.0, "N m").check("arm.stiction_nm", self.stiction_nm)?;
        Range::open_closed(0.0, 10.0, "rad/s").check("arm.stribeck_rad_s", self.stribeck_rad_s)?;
        if !(1..=MAX_MODES).contains(&self.modes) {
            return Err(ParamError::new(
                "arm.modes",
                format!("must be an integer in [1, {MAX_MODES}], got {}", self.modes),
            ));
        }
        if !(4..=200).contains(&self.elements) {
            return Err(ParamError::new(
                "arm.elements",
                format!("must be an integer in [4, 200], got {}", self.elements),
            ));
        }
        for (i, z) in self.damping.iter().enumerate() {
            Range::closed(0.0, 1.0, "").check(&format!("arm.damping[{i}]"), *z)?;
        }
        Ok(())
    }
}

/// Sensors and actuator: encoder, strain bridge, Butterworth, ADC/DAC, noise.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorParams {
    /// Encoder counts per motor revolution (before the gear), after quadrature. 4096
    /// (a 1024-line encoder): 204 800 counts per joint revolution, 3.07e-5 rad.
    pub encoder_cpr: u32,
    /// Strain bridge + amplifier scale, V per N m of coupling torque at the ADC input.
    /// 2 V/(N m): the +-10 V ADC spans +-5 N m.
    pub gauge_v_per_nm: f64,
    /// Calibration error of the bridge: measured Gamma_c = gain x true Gamma_coup.
    /// 1 = perfectly calibrated (the Eq. (24) residues are ~0.5x what Table I's physics
    /// predicts; set 0.5 to reproduce that).
    pub gauge_gain: f64,
    /// Cut-off of the 2nd-order Butterworth after the strain amplifier, Hz (300).
    pub filter_hz: f64,
    /// ADC resolution in bits (12) over +-`adc_range_v`.
    pub adc_bits: u32,
    pub adc_range_v: f64,
    /// DAC resolution in bits (12) over +-`v_max`.
    pub dac_bits: u32,
    /// RMS noise at the ADC input, V (electrical noise of the bridge amplifier).
    pub gauge_noise_v: f64,
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            encoder_cpr: 4096,
            gauge_v_per_nm: 2.0,
            gauge_gain: 1.0,
            filter_hz: 300.0,
            adc_bits: 12,
            adc_range_v: 10.0,
            dac_bits: 12,
            gauge_noise_v: 0.002,
        }
    }
}

impl SensorParams {
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(16..=1 << 24).contains(&self.encoder_cpr) {
            return Err(ParamError::new(
                "sensors.encoder_cpr",
                format!("must be an integer in [16, 16777216], got {}", self.encoder_cpr),
            ));
        }
        Range::open_closed(0.0, 1000.0, "V/(N m)").check("sensors.gauge_v_per_nm", self.gauge_v_per_nm)?;
        Range::closed(0.1, 10.0, "").check("sensors.gauge_gain", self.gauge_gain)?;
        Range::closed(50.0, 2000.0, "Hz").check("sensors.filter_hz", self.filter_hz)?;
        Range::open_closed(0.0, 100.0, "V").check("sensors.adc_range_v", self.adc_range_v)?;
        Range::closed(0.0, 1.0, "V").check("sensors.gauge_noise_v", self.gauge_noise_v)?;
        for (f, b) in [("sensors.adc_bits", self.adc_bits), ("sensors.dac_bits", self.dac_bits)] {
            if !(4..=24).contains(&b) {
                return Err(ParamError::new(f, format!("must be an integer in [4, 24], got {b}")));
            }
        }
        Ok(())
    }
}
