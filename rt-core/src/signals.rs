//! The signals one tick passes between its parts: what the sensors give the controller
//! ([`Measurement`]), what the trajectory asks for ([`Reference`]) and what the controller
//! answers ([`Command`]). They sit apart from the simulator and the controller because every
//! backend (simulated or the real rig's I/O node) produces the same `Measurement`.

/// What the controller reads each tick (SI units, after quantisation).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Joint angle from the encoder, rad.
    pub theta_m: f64,
    /// Coupling torque from the strain bridge, N m.
    pub gamma_c: f64,
}

/// Reference from the trajectory: value and its exact first two derivatives.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reference {
    pub theta: f64,
    pub dtheta: f64,
    pub ddtheta: f64,
}

/// What the controller asks for.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    pub voltage: f64,
    pub theta_m_ref: f64,
}
