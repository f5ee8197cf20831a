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

    /// The signals (the f64 fields between `seq` and `flags`) in their one order. Every
    /// format follows it: the stored blocks, CSV and JSON, the live streams, the dashboard
    /// (`web-ui/js/plot.js`) and the Python client (tested against this list).
    pub const SIGNALS: [&'static str; 7] =
        ["theta_t_ref", "theta_m_ref", "theta_m", "theta_t", "theta_t_est", "gamma_c", "voltage"];

    /// The signals' values, in [`Sample::SIGNALS`] order.
    pub fn signals(&self) -> [f64; 7] {
        [self.theta_t_ref, self.theta_m_ref, self.theta_m, self.theta_t, self.theta_t_est, self.gamma_c, self.voltage]
    }

    /// A sample from its values, the signals in [`Sample::SIGNALS`] order.
    pub fn from_signals(t: f64, seq: u64, v: [f64; 7], flags: u32) -> Self {
        let [theta_t_ref, theta_m_ref, theta_m, theta_t, theta_t_est, gamma_c, voltage] = v;
        Self { t, seq, theta_t_ref, theta_m_ref, theta_m, theta_t, theta_t_est, gamma_c, voltage, flags }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fields_are_t_seq_the_signals_and_flags() {
        assert_eq!(&Sample::FIELDS[2..9], &Sample::SIGNALS[..]);
        assert_eq!((Sample::FIELDS[0], Sample::FIELDS[1], Sample::FIELDS[9]), ("t", "seq", "flags"));
        let s = Sample::from_signals(0.5, 3, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0], 9);
        assert_eq!((s.theta_t_ref, s.theta_m, s.voltage, s.flags), (1.0, 3.0, 7.0, 9));
        assert_eq!(s.signals(), [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
    }
}
