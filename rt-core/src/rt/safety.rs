//! The safety supervisor, inside the tick: it checks every measurement and command against
//! the rig's limits and, when anything around the loop fails, brings the arm to a safe stop.
//!
//! Trips and what follows:
//! * e-stop: the voltage is cut to 0 in the same tick;
//! * backend fault (the sensors cannot be trusted): the last voltage ramps to 0;
//! * joint-angle, coupling-torque or velocity limit, overrun streak, lost heartbeat,
//!   non-finite command: the joint is held where it was (PD to the trip position, bounded
//!   voltage) for `hold_s`, then the voltage ramps to 0.
//!
//! Each trip latches a fault with its cause and sample index; the loop refuses new
//! experiments until it is cleared. The voltage clamp applies to every tick.

use crate::signals::Measurement;

/// Limits and safe-stop timing. Defaults suit the Table I arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    /// Amplifier range, V: every command is clamped to +-this.
    pub v_max: f64,
    /// |theta_m| beyond this trips, rad (the rig's travel is +-1.6 rad).
    pub joint_limit_rad: f64,
    /// |Gamma_c| beyond this trips (link overload), N m.
    pub gamma_limit_nm: f64,
    /// |dtheta_m| beyond this trips, rad/s.
    pub velocity_limit_rad_s: f64,
    /// This many consecutive overrunning ticks trip.
    pub max_overrun_streak: u64,
    /// No heartbeat from the server for this long while the arm is energised trips, ns.
    pub heartbeat_timeout_ns: u64,
    /// Hold phase of a safe stop, s.
    pub hold_s: f64,
    /// Ramp-to-zero phase, s.
    pub ramp_s: f64,
    /// Voltage bound while holding, V.
    pub hold_v_max: f64,
    /// PD gains used to hold the joint (Eq. 14 with alpha = 0.01 by default).
    pub hold_kp: f64,
    pub hold_kv: f64,
    /// An experiment on a real rig (which starts from wherever the joint is) starts only
    /// while |Gamma_c| is below this, N m: a link still vibrating would give the controller
    /// a violent first tick.
    pub rest_gamma_nm: f64,
}

impl Default for SafetyLimits {
    fn default() -> Self {
        Self {
            v_max: 10.0,
            joint_limit_rad: 1.6,
            gamma_limit_nm: 4.0,
            velocity_limit_rad_s: 4.0,
            max_overrun_streak: 25,
            heartbeat_timeout_ns: 1_000_000_000,
            hold_s: 0.5,
            ramp_s: 0.2,
            hold_v_max: 5.0,
            hold_kp: 1000.0 / 3.0,
            hold_kv: 20.0 / 3.0,
            rest_gamma_nm: 0.05,
        }
    }
}

/// Why the supervisor stopped the arm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum TripCause {
    EStop,
    BackendFault,
    JointLimit,
    CouplingTorque,
    Velocity,
    OverrunStreak,
    HeartbeatLost,
    NonFinite,
}

impl TripCause {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::EStop => "e-stop",
            Self::BackendFault => "backend fault",
            Self::JointLimit => "joint-angle limit",
            Self::CouplingTorque => "coupling-torque limit (link overload)",
            Self::Velocity => "joint-velocity limit",
            Self::OverrunStreak => "overrun streak",
            Self::HeartbeatLost => "heartbeat from the server lost",
            Self::NonFinite => "non-finite command",
        }
    }
}

/// A latched fault.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Trip {
    pub cause: TripCause,
    /// Global tick at which it happened.
    pub tick: u64,
    /// The offending value (angle, torque, velocity, streak...), NaN where none.
    pub value: f64,
    /// Experiment running at the time (0: none).
    pub experiment: u64,
    /// Backend's message for a backend fault.
    pub detail: &'static str,
}

/// How the arm is being brought to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StopPlan {
    /// 0 V now.
    Cut,
    /// Ramp from `from_v` to 0 over the ramp time.
    Ramp { from_v: f64, ticks: u64 },
    /// Hold at `theta` for the hold time, then ramp.
    Hold { theta: f64, ticks: u64, prev_theta: f64, last_v: f64 },
}

/// What the supervisor tells the tick to do with the voltage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Supervised {
    pub voltage: f64,
    /// The supervisor overrode the controller this tick.
    pub overridden: bool,
}

#[derive(Debug, Clone)]
pub struct Supervisor {
    pub limits: SafetyLimits,
    stop: Option<StopPlan>,
    prev_theta: Option<f64>,
    hold_ticks: u64,
    ramp_ticks: u64,
    ts: f64,
}

impl Supervisor {
    pub fn new(limits: SafetyLimits, ts: f64) -> Self {
        Self {
            limits,
            stop: None,
            prev_theta: None,
            hold_ticks: (limits.hold_s / ts).round() as u64,
            ramp_ticks: ((limits.ramp_s / ts).round() as u64).max(1),
            ts,
        }
    }

    /// Whether a safe stop is under way.
    pub fn stopping(&self) -> bool {
        self.stop.is_some()
    }

    /// Checks a measurement against the limits (only meaningful while energised).
    pub fn check_limits(&mut self, m: &Measurement) -> Option<(TripCause, f64)> {
        let l = &self.limits;
        let vel = self.prev_theta.map_or(0.0, |p| (m.theta_m - p) / self.ts);
        self.prev_theta = Some(m.theta_m);
        if !m.theta_m.is_finite() || m.theta_m.abs() > l.joint_limit_rad {
            Some((TripCause::JointLimit, m.theta_m))
        } else if !m.gamma_c.is_finite() || m.gamma_c.abs() > l.gamma_limit_nm {
            Some((TripCause::CouplingTorque, m.gamma_c))
        } else if vel.abs() > l.velocity_limit_rad_s {
            Some((TripCause::Velocity, vel))
        } else {
            None
        }
    }

    /// Forgets the velocity history (e.g. when a new backend is swapped in).
    pub fn reset_history(&mut self) {
        self.prev_theta = None;
    }

    /// Begins a safe stop appropriate to `cause` (a later, harsher cause replaces a softer
    /// plan: an e-stop always cuts).
    pub fn begin_stop(&mut self, cause: Option<TripCause>, m: &Measurement, last_v: f64) {
        let plan = match cause {
            Some(TripCause::EStop) => StopPlan::Cut,
            Some(TripCause::BackendFault) => StopPlan::Ramp { from_v: last_v, ticks: 0 },
            // abort (None) and every limit trip: hold where we are, then ramp.
            _ => StopPlan::Hold { theta: m.theta_m, ticks: 0, prev_theta: m.theta_m, last_v },
        };
        self.stop = match (self.stop, plan) {
            (_, StopPlan::Cut) | (Some(StopPlan::Cut), _) => Some(StopPlan::Cut),
            (None, p) => Some(p),
            // Sensors lost during a hold: stop holding, ramp from the hold voltage.
            (Some(StopPlan::Hold { last_v, .. }), StopPlan::Ramp { .. }) => {
                Some(StopPlan::Ramp { from_v: last_v, ticks: 0 })
            }
            // Otherwise the stop under way goes on as it is.
            (Some(current), _) => Some(current),
        };
    }

    /// Voltage during the safe stop; None once the arm is at 0 V and the stop is complete.
    pub fn stop_voltage(&mut self, m: &Measurement) -> Option<f64> {
        let l = self.limits;
        let plan = self.stop?;
        let (v, next) = match plan {
            StopPlan::Cut => (0.0, None),
            StopPlan::Ramp { from_v, ticks } => {
                let k = ticks + 1;
                if k >= self.ramp_ticks {
                    (0.0, None)
                } else {
                    (from_v * (1.0 - k as f64 / self.ramp_ticks as f64), Some(StopPlan::Ramp { from_v, ticks: k }))
                }
            }
            StopPlan::Hold { theta, ticks, prev_theta, .. } => {
                let vel = (m.theta_m - prev_theta) / self.ts;
                let v = (l.hold_kp * (theta - m.theta_m) - l.hold_kv * vel).clamp(-l.hold_v_max, l.hold_v_max);
                let v = if v.is_finite() { v } else { 0.0 };
                if ticks + 1 >= self.hold_ticks {
                    (v, Some(StopPlan::Ramp { from_v: v, ticks: 0 }))
                } else {
                    (v, Some(StopPlan::Hold { theta, ticks: ticks + 1, prev_theta: m.theta_m, last_v: v }))
                }
            }
        };
        self.stop = next;
        // A completed stop reports its last (zero) voltage once more via `None` next tick.
        Some(v)
    }

    /// Final clamp of every command.
    #[inline]
    pub fn clamp(&self, v: f64) -> f64 {
        if v.is_finite() {
            v.clamp(-self.limits.v_max, self.limits.v_max)
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stop_plans_end_at_zero_volts() {
        let mut s = Supervisor::new(SafetyLimits::default(), 0.002);
        let m = Measurement { theta_m: 0.2, gamma_c: 0.0 };
        s.begin_stop(Some(TripCause::BackendFault), &m, 3.0);
        let mut vs = Vec::new();
        while let Some(v) = s.stop_voltage(&m) {
            vs.push(v);
        }
        assert_eq!(vs.len(), 100, "0.2 s ramp at 2 ms");
        assert!(vs.windows(2).all(|w| w[1] <= w[0]) && vs[0] < 3.0 && *vs.last().unwrap() == 0.0);
        // An e-stop during a hold cuts at once.
        s.begin_stop(None, &m, 0.0);
        assert!(s.stopping());
        s.begin_stop(Some(TripCause::EStop), &m, 0.0);
        assert_eq!(s.stop_voltage(&m), Some(0.0));
        assert_eq!(s.stop_voltage(&m), None);
    }

    #[test]
    fn limits_trip_with_their_value() {
        let mut s = Supervisor::new(SafetyLimits::default(), 0.002);
        assert_eq!(s.check_limits(&Measurement { theta_m: 0.0, gamma_c: 0.0 }), None);
        assert_eq!(s.check_limits(&Measurement { theta_m: 0.02, gamma_c: 0.0 }).unwrap().0, TripCause::Velocity);
        assert_eq!(s.check_limits(&Measurement { theta_m: 2.0, gamma_c: 0.0 }).unwrap().0, TripCause::JointLimit);
        s.reset_history();
        assert_eq!(
            s.check_limits(&Measurement { theta_m: 0.0, gamma_c: -5.0 }).unwrap(),
            (TripCause::CouplingTorque, -5.0)
        );
    }
}
