//! The paper's two-loop controller (Section IV), discretised at Ts = 2 ms.
//!
//! Inner loop, Eq. (10): `V = Gamma_c/(n K) + Kp (theta_m_ref - theta_m) - Kv dtheta_m`, with
//! dtheta_m the backward difference of the encoder angle and Kp, Kv from Eq. (14).
//!
//! Outer loop (ARCHITECTURE.md, "Controller discretisation"), the modified IRC of Fig. 3(b)/Fig. 4 as one filter:
//!
//!   theta_m_ref = P(s) [r + 2 alpha_hat r' + alpha_hat^2 r''] - H(s) Gamma_c
//!   P(s) = 1/(beta s + 1),   H(s) = Kc (alpha_hat s + 1)^2 / ((s + Kc Df)(beta s + 1))
//!
//! where the inversion (alpha_hat s + 1)^2 of G_m acts on the reference through the exact
//! derivatives the trajectory provides. `irc-classic` is Fig. 3(a), whose reference path is
//! s/(s + Kc Df) (Eq. 15: DC gain 0 to the tip). We give it the same G_m inversion and beta
//! as the modified IRC, so its feedback loop (and so its damping and Eq. 23) is identical and
//! the two differ only in what Fig. 3 is about, the DC gain:
//! theta_m_ref = s/((s + Kc Df)(beta s + 1)) [r + 2 alpha_hat r' + alpha_hat^2 r''] - H(s) Gamma_c.
//! (Without the inversion, G_m's phase lag destabilises the 4th mode of the `table1` arm.)
//! `pd` is the inner loop alone (theta_m_ref = r).
//!
//! P and H are discretised by Tustin ([`crate::filter`]). One step is a few dozen flops and
//! never allocates.

use crate::error::{ParamError, Range};
use crate::filter::Biquad;
use crate::params::TS;
use crate::signals::{Command, Measurement, Reference};

/// Which controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ControllerKind {
    /// Inner PD loop with decoupling only.
    Pd,
    /// Modified IRC (Fig. 3(b), Fig. 4) around the inner loop: the paper's controller.
    #[default]
    Irc,
    /// Classic IRC (Fig. 3(a)): damps, but its tip DC gain is 0.
    IrcClassic,
}

impl ControllerKind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Pd => "pd",
            Self::Irc => "irc",
            Self::IrcClassic => "irc-classic",
        }
    }
}

/// Controller gains as a user gives them; the paper's values by default (Sec. V).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// alpha, s: time constant of the inner loop G_m = 1/(alpha s + 1)^2 (0.01).
    pub alpha: f64,
    /// alpha_hat, s: the controller's model of alpha in the inversion (0.01).
    pub alpha_hat: f64,
    /// beta, s: makes the outer filter proper (0.001).
    pub beta: f64,
    /// Kc, IRC gain (0.7).
    pub kc: f64,
    /// Df, IRC feed-through (1.0).
    pub df: f64,
    /// Kp, V/rad; from Eq. (14) when None.
    pub kp: Option<f64>,
    /// Kv, V s/rad; from Eq. (14) when None.
    pub kv: Option<f64>,
}

impl Default for Gains {
    fn default() -> Self {
        Self { alpha: 0.01, alpha_hat: 0.01, beta: 0.001, kc: 0.7, df: 1.0, kp: None, kv: None }
    }
}

/// Nominal values the design equations use (Table I; nu is not given there, so 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DesignModel {
    pub j0: f64,
    pub nk: f64,
    pub nu: f64,
}

impl Default for DesignModel {
    fn default() -> Self {
        Self { j0: 0.79, nk: 50.0 * 0.474, nu: 0.0 }
    }
}

/// Gains after derivation: what the loop actually runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DerivedGains {
    pub kp: f64,
    pub kv: f64,
    /// gamma = 1/(Kc Df) of Eq. (20).
    pub gamma: f64,
    /// Whether Kp/Kv came from Eq. (14) (false: given by the user).
    pub from_eq14: bool,
}

/// Eq. (14): Kp = J0/(n K alpha^2), Kv = (2 J0 - nu alpha)/(n K alpha).
///
/// With Table I (J0 = 0.79, n K = 23.7) and nu = 0 this gives Kp = 333.3 V/rad and
/// Kv = 6.667 V s/rad, not the 350.9 and 6.9 printed in Sec. V. No single J0 explains both
/// printed values with nu = 0 (Kp needs J0 = 0.832, Kv needs 0.818); they are consistent
/// with J0 = 0.832 kg m^2 (5 % above Table I, e.g. an inertia measured with part of the
/// link attached) together with a viscous friction nu = 2.8 N m s/rad, or with a motor
/// constant 5 % lower than Table I's and nu = 2.7. We follow Eq. (14) with Table I as
/// printed; users who want the paper's numbers pass `kp` and `kv` explicitly.
pub fn eq14(design: &DesignModel, alpha: f64) -> (f64, f64) {
    (design.j0 / (design.nk * alpha * alpha), (2.0 * design.j0 - design.nu * alpha) / (design.nk * alpha))
}

impl Gains {
    pub fn validate(&self) -> Result<(), ParamError> {
        // A time constant below the sample period means nothing in discrete time (and Eq. 14
        // would give Kp beyond 8 333 V/rad).
        Range::closed(TS, 0.1, "s").check("gains.alpha", self.alpha)?;
        Range::open_closed(0.0, 0.1, "s").check("gains.alpha_hat", self.alpha_hat)?;
        Range::open_closed(0.0, 0.1, "s").check("gains.beta", self.beta)?;
        Range::open_closed(0.0, 100.0, "").check("gains.kc", self.kc)?;
        Range::open_closed(0.0, 100.0, "N m/rad").check("gains.df", self.df)?;
        if let Some(kp) = self.kp {
            Range::open_closed(0.0, 10_000.0, "V/rad").check("gains.kp", kp)?;
        }
        if let Some(kv) = self.kv {
            Range::closed(0.0, 1_000.0, "V s/rad").check("gains.kv", kv)?;
        }
        Ok(())
    }

    pub fn derive(&self, design: &DesignModel) -> DerivedGains {
        let (kp14, kv14) = eq14(design, self.alpha);
        DerivedGains {
            kp: self.kp.unwrap_or(kp14),
            kv: self.kv.unwrap_or(kv14),
            gamma: 1.0 / (self.kc * self.df),
            from_eq14: self.kp.is_none() && self.kv.is_none(),
        }
    }
}

/// The discretised controller.
#[derive(Debug, Clone)]
pub struct Controller {
    kind: ControllerKind,
    kp: f64,
    kv: f64,
    inv_nk: f64,
    /// u_ref = r + c1 r' + c2 r''
    c1: f64,
    c2: f64,
    pre: Biquad,
    fb: Biquad,
    prev_theta: f64,
    started: bool,
}

impl Controller {
    pub fn new(kind: ControllerKind, gains: &Gains, design: &DesignModel) -> Result<Self, ParamError> {
        gains.validate()?;
        let d = gains.derive(design);
        let Gains { alpha_hat: ah, beta, kc, df, .. } = *gains;
        let (c1, c2, pre, fb) = match kind {
            ControllerKind::Pd => (0.0, 0.0, Biquad::gain(1.0), Biquad::gain(0.0)),
            ControllerKind::Irc => (
                2.0 * ah,
                ah * ah,
                Biquad::tustin([1.0, 0.0, 0.0], [1.0, beta, 0.0], TS),
                Biquad::tustin([kc, 2.0 * kc * ah, kc * ah * ah], [kc * df, 1.0 + beta * kc * df, beta], TS),
            ),
            ControllerKind::IrcClassic => (
                2.0 * ah,
                ah * ah,
                Biquad::tustin([0.0, 1.0, 0.0], [kc * df, 1.0 + beta * kc * df, beta], TS),
                Biquad::tustin([kc, 2.0 * kc * ah, kc * ah * ah], [kc * df, 1.0 + beta * kc * df, beta], TS),
            ),
        };
        Ok(Self { kind, kp: d.kp, kv: d.kv, inv_nk: 1.0 / design.nk, c1, c2, pre, fb, prev_theta: 0.0, started: false })
    }

    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    /// Puts every state at rest for the given measurement and reference.
    pub fn reset(&mut self, m: &Measurement, r: &Reference) {
        self.pre.reset(r.theta + self.c1 * r.dtheta + self.c2 * r.ddtheta);
        self.fb.reset(m.gamma_c);
        self.prev_theta = m.theta_m;
        self.started = true;
    }

    /// One tick: measurement and reference in, voltage out.
    #[inline]
    pub fn step(&mut self, m: &Measurement, r: &Reference) -> Command {
        if !self.started {
            self.reset(m, r);
        }
        let u_ref = r.theta + self.c1 * r.dtheta + self.c2 * r.ddtheta;
        let theta_m_ref = self.pre.step(u_ref) - self.fb.step(m.gamma_c);
        let dtheta = (m.theta_m - self.prev_theta) * (1.0 / TS);
        self.prev_theta = m.theta_m;
        let voltage = m.gamma_c * self.inv_nk + self.kp * (theta_m_ref - m.theta_m) - self.kv * dtheta;
        Command { voltage, theta_m_ref }
    }

    /// Pieces for the linearised-loop analysis.
    pub(crate) fn parts(&self) -> ControllerParts {
        ControllerParts {
            kp: self.kp,
            kv: self.kv,
            inv_nk: self.inv_nk,
            c1: self.c1,
            c2: self.c2,
            pre: self.pre,
            fb: self.fb,
        }
    }
}

/// The controller's linear pieces, for [`crate::analysis`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct ControllerParts {
    pub kp: f64,
    pub kv: f64,
    pub inv_nk: f64,
    pub c1: f64,
    pub c2: f64,
    pub pre: Biquad,
    pub fb: Biquad,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq14_with_table1() {
        let (kp, kv) = eq14(&DesignModel::default(), 0.01);
        assert!((kp - 333.333).abs() < 1e-2, "Kp {kp}");
        assert!((kv - 6.6667).abs() < 1e-3, "Kv {kv}");
        // The printed 350.9 / 6.9 follow from J0 = 0.8316 and nu = 2.79 (see eq14's doc).
        let (kp2, kv2) = eq14(&DesignModel { j0: 0.8316, nk: 23.7, nu: 2.79 }, 0.01);
        assert!((kp2 - 350.9).abs() < 0.1 && (kv2 - 6.9).abs() < 0.01, "{kp2} {kv2}");
    }

    #[test]
    fn bad_gains_name_their_field() {
        for (g, field) in [
            (Gains { alpha: 0.0, ..Gains::default() }, "gains.alpha"),
            (Gains { alpha: -1.0, ..Gains::default() }, "gains.alpha"),
            (Gains { beta: f64::NAN, ..Gains::default() }, "gains.beta"),
            (Gains { kc: f64::INFINITY, ..Gains::default() }, "gains.kc"),
            (Gains { kp: Some(-3.0), ..Gains::default() }, "gains.kp"),
        ] {
            let e = Controller::new(ControllerKind::Irc, &g, &DesignModel::default()).unwrap_err();
            assert_eq!(e.field, field);
            assert!(e.reason.contains("must be"), "{e}");
        }
    }

    #[test]
    fn at_rest_on_target_the_command_is_zero() {
        for kind in [ControllerKind::Pd, ControllerKind::Irc] {
            let mut c = Controller::new(kind, &Gains::default(), &DesignModel::default()).unwrap();
            let m = Measurement { theta_m: 0.5, gamma_c: 0.0 };
            let r = Reference { theta: 0.5, ..Reference::default() };
            for _ in 0..100 {
                let cmd = c.step(&m, &r);
                assert!(cmd.voltage.abs() < 1e-9 && (cmd.theta_m_ref - 0.5).abs() < 1e-9, "{kind:?} {cmd:?}");
            }
        }
    }
}
