//! One 500 Hz telemetry sample: the record every consumer (store, WebSocket, Zenoh) shares.

/// Sample flags (bit set).
pub mod flags {
    /// The controller asked for more than the amplifier gives (|V| > V_max).
    pub const SATURATED: u32 = 1 << 0;
    /// The tick woke up later than its deadline (real-time loop only).
    pub const OVERRUN: u32 = 1 << 1;
    /// The safety supervisor overrode the controller.
    pub const SAFETY: u32 = 1 << 2;
    /// Live streams only: the gateway lost samples just before this one (set by its hub on
    /// a jump in `tick`; never in a stored record).
    pub const GAP: u32 = 1 << 3;
}

/// Fields in CSV header order (the export format of the OpenAPI document), SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sample {
    /// Time since the experiment started, s (exactly seq x Ts).
    pub t: f64,
    pub seq: u64,
    pub theta_t_ref: f64,
    pub theta_m_ref: f64,
    pub theta_m: f64,
    /// Ground-truth tip angle; NaN on a real rig.
    pub theta_t: f64,
    /// Observer estimate of the tip angle (footnote 3).
    pub theta_t_est: f64,
    pub gamma_c: f64,
    /// Voltage actually applied (after saturation and the DAC).
    pub voltage: f64,
    pub flags: u32,
}

impl Sample {
    pub const FIELDS: [&'static str; 10] =
        ["t", "seq", "theta_t_ref", "theta_m_ref", "theta_m", "theta_t", "theta_t_est", "gamma_c", "voltage", "flags"];
}
