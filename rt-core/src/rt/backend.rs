//! What the loop drives: a [`Backend`] reads a measurement, writes a command, and says who
//! owns the clock. [`SimBackend`] is the simulated arm; the hardware backend (crate `hw`)
//! talks to the rig's I/O node and paces the loop by it.

use crate::signals::Measurement;
use crate::sim::SimArm;

/// Who decides when a tick happens.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// The loop sleeps to absolute 2 ms deadlines (live simulated sessions).
    Paced,
    /// Ticks run back to back as fast as the CPU allows (batch simulation).
    Unpaced,
    /// `read` blocks until the backend's own clock (the rig's I/O node) says it is time.
    External,
}

/// A failure of the I/O path; the loop answers it with a safe stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BackendFault(pub &'static str);

/// One reading.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    pub meas: Measurement,
    /// Ground-truth tip angle (simulation only; NaN on a real rig).
    pub theta_t: f64,
}

/// The loop's view of an arm. Implementations must not block (except `Pacing::External`
/// reads, which wait for the I/O node's frame), allocate or lock in `read`/`write`.
pub trait Backend: Send {
    /// "sim" or "hardware".
    fn kind(&self) -> &'static str;
    fn pacing(&self) -> Pacing;
    fn read(&mut self) -> Result<Reading, BackendFault>;
    /// Applies `voltage` until the next tick; returns what was really applied.
    fn write(&mut self, voltage: f64) -> Result<f64, BackendFault>;
    /// The loop has the arm under power (arming, running, settling, or a safe stop's hold
    /// and ramp) or not (idle, faulted). A real rig enables its amplifier only while it is.
    fn set_energised(&mut self, _on: bool) {}
    /// A user cleared the latched fault: forget what led to it (a rebooted or latched I/O
    /// node is accepted again).
    fn clear(&mut self) {}
    /// False while a real rig's I/O node is not answering. A read that fails while the
    /// backend is offline and the arm unpowered is not a fault (the rig is just not
    /// available); while the arm is powered it trips like any other.
    fn online(&self) -> bool {
        true
    }
}

/// The simulated arm as a backend. Simulated time advances exactly Ts per `write`, in both
/// pacings, so paced and unpaced runs of one experiment give the same samples.
#[derive(Debug, Clone)]
pub struct SimBackend {
    arm: SimArm,
    pacing: Pacing,
    /// Simulated I/O failure after this many writes (for drills and tests).
    fail_after: Option<u64>,
    writes: u64,
}

impl SimBackend {
    pub fn new(arm: SimArm, pacing: Pacing) -> Self {
        Self { arm, pacing, fail_after: None, writes: 0 }
    }

    /// Makes the I/O fail (reads and writes) once `writes` ticks have been written.
    pub fn fail_after(mut self, writes: u64) -> Self {
        self.fail_after = Some(writes);
        self
    }

    pub fn arm(&self) -> &SimArm {
        &self.arm
    }

    fn failed(&self) -> bool {
        self.fail_after.is_some_and(|n| self.writes >= n)
    }
}

impl Backend for SimBackend {
    fn kind(&self) -> &'static str {
        "sim"
    }

    fn pacing(&self) -> Pacing {
        self.pacing
    }

    fn read(&mut self) -> Result<Reading, BackendFault> {
        if self.failed() {
            return Err(BackendFault("simulated I/O failure"));
        }
        if let Some(f) = self.arm.fault() {
            return Err(BackendFault(f));
        }
        let theta_t = self.arm.truth().theta_t;
        Ok(Reading { meas: self.arm.measure(), theta_t })
    }

    fn write(&mut self, voltage: f64) -> Result<f64, BackendFault> {
        if self.failed() {
            return Err(BackendFault("simulated I/O failure"));
        }
        self.writes += 1;
        Ok(self.arm.apply(voltage))
    }
}
