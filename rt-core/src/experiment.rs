//! What one experiment is ([`ExperimentSpec`]: controller, gains, trajectory, payload,
//! plant, seed) and the per-tick computation every way of running it shares ([`Pipeline`]:
//! reference, controller, observer). The headless runner ([`crate::runner`]) and the
//! real-time loop ([`crate::rt`]) both build on these, which is why a batch, a paced and an
//! unpaced run of one spec give the same samples bit for bit.

use crate::controller::{Controller, ControllerKind, DesignModel, Gains};
use crate::error::{ParamError, Range};
use crate::model::ModalModel;
use crate::observer::Observer;
use crate::params::{ArmParams, Payload, PlantPreset, SensorParams, MAX_DURATION_S, TS};
use crate::sample::{flags, Sample};
use crate::signals::{Command, Measurement, Reference};
use crate::trajectory::{Trajectory, TrajectorySpec};

/// Everything that defines one experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentSpec {
    pub controller: ControllerKind,
    pub gains: Gains,
    pub trajectory: TrajectorySpec,
    pub payload: Payload,
    /// Length of the record, s, in (0, 600].
    pub duration_s: f64,
    pub plant: PlantPreset,
    pub seed: u64,
    pub arm: ArmParams,
    pub sensors: SensorParams,
    pub design: DesignModel,
}

impl Default for ExperimentSpec {
    /// The paper's experiment (Sec. V): IRC, 4th-order Bezier of 0.5 rad in 1 s, 5 s record.
    fn default() -> Self {
        Self {
            controller: ControllerKind::Irc,
            gains: Gains::default(),
            trajectory: TrajectorySpec::default(),
            payload: Payload::default(),
            duration_s: 5.0,
            plant: PlantPreset::Table1,
            seed: 1,
            arm: ArmParams::default(),
            sensors: SensorParams::default(),
            design: DesignModel::default(),
        }
    }
}

impl ExperimentSpec {
    pub fn validate(&self) -> Result<(), ParamError> {
        self.gains.validate()?;
        self.trajectory.validate()?;
        self.payload.validate()?;
        Range::closed(TS, MAX_DURATION_S, "s").check("duration_s", self.duration_s)?;
        if let crate::trajectory::TrajectorySpec::Multisine { period_s, settle_s, .. } = self.trajectory {
            // An estimate with an uncertainty needs two whole periods after the fade-in.
            let least = settle_s + 2.0 * period_s;
            if self.duration_s + 1e-9 < least {
                return Err(ParamError::new(
                    "duration_s",
                    format!(
                        "must hold the multisine's fade-in and two whole periods: at least {least} s \
                         (settle_s {settle_s} + 2 x period_s {period_s}), got {}",
                        self.duration_s
                    ),
                ));
            }
        }
        self.arm.validate()?;
        self.sensors.validate()?;
        if let PlantPreset::Identified(id) = &self.plant {
            id.validate()?;
        }
        Ok(())
    }

    /// Number of ticks (and samples) of the record.
    pub fn ticks(&self) -> u64 {
        (self.duration_s / TS).round() as u64
    }

    pub fn model(&self) -> ModalModel {
        ModalModel::new(self.plant, &self.arm, &self.sensors, &self.payload)
    }
}

/// The per-tick computation shared by the headless runner and the real-time loop:
/// reference, controller, observer. Allocation-free after construction.
#[derive(Debug, Clone)]
pub struct Pipeline {
    pub controller: Controller,
    pub trajectory: Trajectory,
    pub observer: Observer,
    /// Added to the trajectory: the joint angle the experiment started from (a real rig
    /// starts wherever it is; a fresh simulated arm starts at 0).
    pub offset: f64,
    v_max: f64,
}

impl Pipeline {
    pub fn new(spec: &ExperimentSpec, model: &ModalModel) -> Result<Self, ParamError> {
        Self::with_observer(spec, Observer::new(model, &spec.arm, &spec.sensors))
    }

    /// [`Pipeline::new`] with `observer`, which must be a fresh `Observer::new` of this
    /// spec's model, arm and sensors (its Kalman design, a Riccati solution, is the same for
    /// every run on one arm: `runner::Prepared`).
    pub fn with_observer(spec: &ExperimentSpec, observer: Observer) -> Result<Self, ParamError> {
        Ok(Self {
            controller: Controller::new(spec.controller, &spec.gains, &spec.design)?,
            trajectory: Trajectory::new(spec.trajectory, spec.seed)?,
            observer,
            offset: 0.0,
            v_max: spec.arm.v_max,
        })
    }

    /// Controller step at tick `seq` for measurement `m`.
    #[inline]
    pub fn control(&mut self, seq: u64, m: &Measurement) -> (Reference, Command) {
        let mut r = self.trajectory.eval(seq as f64 * TS);
        r.theta += self.offset;
        (r, self.controller.step(m, &r))
    }

    /// Completes the sample once the applied voltage is known, and feeds the observer.
    #[inline]
    pub fn finish(
        &mut self,
        seq: u64,
        m: &Measurement,
        r: &Reference,
        cmd: &Command,
        applied: f64,
        theta_t: f64,
    ) -> Sample {
        let theta_t_est = self.observer.step(m, applied);
        Sample {
            t: seq as f64 * TS,
            seq,
            theta_t_ref: r.theta,
            theta_m_ref: cmd.theta_m_ref,
            theta_m: m.theta_m,
            theta_t,
            theta_t_est,
            gamma_c: m.gamma_c,
            voltage: applied,
            flags: if cmd.voltage.abs() > self.v_max { flags::SATURATED } else { 0 },
        }
    }
}
