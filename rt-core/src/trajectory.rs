//! Reference trajectories for the tip, each with its exact first two derivatives.
//!
//! The IRC's inversion of G_m needs r' and r'' (ARCHITECTURE.md, "Controller discretisation"), so every generator here
//! is analytic: no numerical differentiation anywhere.
//!
//! * `Bezier { order n }`: rest-to-rest Bezier polynomial with control points 0 for k < n/2,
//!   the target for k > n/2 and half the target for k = n/2. Zero velocity at both ends;
//!   from order 5 on, zero acceleration too. The paper (Sec. V) uses a 4th-order one but does
//!   not print its control points; with this symmetric choice order 4 equals the cubic
//!   3 s^2 - 2 s^3 raised to degree 4, and order 5 is the minimum-jerk quintic.
//! * `MinJerk`: 10 s^3 - 15 s^4 + 6 s^5.
//! * `Step`: the target from t = 0 on (derivatives 0: a step has no finite ones).
//! * `Chirp`: A sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T))) for 0 <= t <= T, then 0.
//! * `Noise`: band-limited random noise for identification (Fig. 5 used 0.3-25 Hz), as a
//!   seeded multisine of 96 components at random frequencies in the band with random phases,
//!   scaled to the requested RMS; not periodic over any practical record length.
//! * `Multisine`: the identification experiment the gateway designs
//!   ([`crate::analysis::multisine`]): harmonics of 1/period_s in the band, every one near the
//!   modes the model predicts (`focus_hz`) and a sparse logarithmic set between them
//!   ([`multisine_lines`]), equal amplitudes, Schroeder phases (a low crest factor), scaled to
//!   the requested RMS. It fades in over `settle_s` (a C2-smooth ramp, so the arm starts from
//!   rest without a jump) and is exactly periodic after it: the analysis drops the fade and
//!   averages whole periods.

use crate::error::{ParamError, Range};
use crate::params::MAX_DURATION_S;
use crate::rng::Rng;
use crate::signals::Reference;

/// Largest commanded joint/tip target, rad (the rig's travel is +-1.6 rad).
pub const MAX_TARGET_RAD: f64 = 1.5;
/// Components of the noise multisine.
pub const NOISE_COMPONENTS: usize = 96;
const MAX_BEZIER_ORDER: u32 = 15;

/// A trajectory as a user describes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrajectorySpec {
    Bezier { order: u32, target_rad: f64, duration_s: f64 },
    MinJerk { target_rad: f64, duration_s: f64 },
    Step { target_rad: f64 },
    Chirp { amplitude_rad: f64, f0_hz: f64, f1_hz: f64, duration_s: f64 },
    Noise { rms_rad: f64, f_lo_hz: f64, f_hi_hz: f64 },
    Multisine { rms_rad: f64, f_lo_hz: f64, f_hi_hz: f64, period_s: f64, settle_s: f64, focus_hz: [f64; MAX_FOCUS] },
}

/// How many mode frequencies a multisine may concentrate its lines around.
pub const MAX_FOCUS: usize = 4;
/// Most lines a multisine may have.
pub const MAX_MULTISINE_LINES: usize = 600;
/// Lines of the sparse logarithmic set between the focus bands.
const SPARSE_LINES: usize = 48;
/// A focus band: +-12 % of the mode's frequency, and at least three lines on each side.
const FOCUS_SPAN: f64 = 0.12;
const FOCUS_MIN_LINES: f64 = 3.0;

/// The harmonic numbers k (frequency k / period_s) a multisine excites, ascending: every one
/// within a focus band of each `focus_hz` (0: unused), and a logarithmic set over the band.
pub fn multisine_lines(f_lo_hz: f64, f_hi_hz: f64, period_s: f64, focus_hz: &[f64]) -> Vec<u32> {
    let k_lo = (f_lo_hz * period_s).ceil().max(1.0) as u32;
    let k_hi = (f_hi_hz * period_s).floor() as u32;
    if k_hi < k_lo {
        return Vec::new();
    }
    let mut ks: Vec<u32> = Vec::new();
    for &f in focus_hz.iter().filter(|f| **f > 0.0) {
        let half = (FOCUS_SPAN * f).max(FOCUS_MIN_LINES / period_s);
        let a = ((f - half) * period_s).ceil().max(k_lo as f64) as u32;
        let b = ((f + half) * period_s).floor().min(k_hi as f64) as u32;
        ks.extend(a..=b.max(a.saturating_sub(1)));
    }
    let ratio = k_hi as f64 / k_lo as f64;
    for i in 0..SPARSE_LINES {
        let k = (k_lo as f64 * ratio.powf(i as f64 / (SPARSE_LINES - 1) as f64)).round() as u32;
        ks.push(k.clamp(k_lo, k_hi));
    }
    ks.sort_unstable();
    ks.dedup();
    ks.retain(|k| (k_lo..=k_hi).contains(k));
    ks
}

impl Default for TrajectorySpec {
    /// The paper's: 4th-order Bezier, 0.5 rad in 1 s.
    fn default() -> Self {
        Self::Bezier { order: 4, target_rad: 0.5, duration_s: 1.0 }
    }
}

impl TrajectorySpec {
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Bezier { .. } => "bezier",
            Self::MinJerk { .. } => "min-jerk",
            Self::Step { .. } => "step",
            Self::Chirp { .. } => "chirp",
            Self::Noise { .. } => "noise",
            Self::Multisine { .. } => "multisine",
        }
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        let target = Range::closed(-MAX_TARGET_RAD, MAX_TARGET_RAD, "rad");
        let dur = Range::closed(0.01, MAX_DURATION_S, "s");
        let freq = Range::closed(0.01, 100.0, "Hz");
        let amp = Range::open_closed(0.0, 0.5, "rad");
        match *self {
            Self::Bezier { order, target_rad, duration_s } => {
                if !(3..=MAX_BEZIER_ORDER).contains(&order) {
                    return Err(ParamError::new(
                        "trajectory.order",
                        format!("must be an integer in [3, {MAX_BEZIER_ORDER}], got {order}"),
                    ));
                }
                target.check("trajectory.target_rad", target_rad)?;
                dur.check("trajectory.duration_s", duration_s)?;
            }
            Self::MinJerk { target_rad, duration_s } => {
                target.check("trajectory.target_rad", target_rad)?;
                dur.check("trajectory.duration_s", duration_s)?;
            }
            Self::Step { target_rad } => {
                target.check("trajectory.target_rad", target_rad)?;
            }
            Self::Chirp { amplitude_rad, f0_hz, f1_hz, duration_s } => {
                amp.check("trajectory.amplitude_rad", amplitude_rad)?;
                freq.check("trajectory.f0_hz", f0_hz)?;
                freq.check("trajectory.f1_hz", f1_hz)?;
                dur.check("trajectory.duration_s", duration_s)?;
            }
            Self::Noise { rms_rad, f_lo_hz, f_hi_hz } => {
                amp.check("trajectory.rms_rad", rms_rad)?;
                freq.check("trajectory.f_lo_hz", f_lo_hz)?;
                Range::open_closed(f_lo_hz, 100.0, "Hz").check("trajectory.f_hi_hz", f_hi_hz)?;
            }
            Self::Multisine { rms_rad, f_lo_hz, f_hi_hz, period_s, settle_s, focus_hz } => {
                amp.check("trajectory.rms_rad", rms_rad)?;
                freq.check("trajectory.f_lo_hz", f_lo_hz)?;
                Range::open_closed(f_lo_hz, 100.0, "Hz").check("trajectory.f_hi_hz", f_hi_hz)?;
                Range::closed(1.0, 300.0, "s").check("trajectory.period_s", period_s)?;
                // A period is a whole number of ticks, so that periods line up sample for sample.
                let ticks = period_s / crate::params::TS;
                if (ticks - ticks.round()).abs() > 1e-6 {
                    return Err(ParamError::new(
                        "trajectory.period_s",
                        format!("must be a whole number of 2 ms ticks, got {period_s} s"),
                    ));
                }
                Range::closed(0.0, 300.0, "s").check("trajectory.settle_s", settle_s)?;
                for (i, f) in focus_hz.iter().enumerate() {
                    if !(f.is_finite() && (*f == 0.0 || (f_lo_hz..=f_hi_hz).contains(f))) {
                        return Err(ParamError::new(
                            format!("trajectory.focus_hz[{i}]"),
                            format!("must be 0 (unused) or in the band [{f_lo_hz}, {f_hi_hz}] Hz, got {f}"),
                        ));
                    }
                }
                let ks = multisine_lines(f_lo_hz, f_hi_hz, period_s, &focus_hz);
                for (i, f) in focus_hz.iter().enumerate().filter(|(_, f)| **f > 0.0) {
                    if !ks
                        .iter()
                        .any(|&k| (k as f64 / period_s - f).abs() <= (FOCUS_SPAN * f).max(FOCUS_MIN_LINES / period_s))
                    {
                        return Err(ParamError::new(
                            format!("trajectory.focus_hz[{i}]"),
                            format!(
                                "{f} Hz has no line near it with period_s {period_s} (lines are {} Hz apart from \
                                 {} Hz): a longer period",
                                1.0 / period_s,
                                1.0 / period_s
                            ),
                        ));
                    }
                }
                let n = ks.len();
                if !(2..=MAX_MULTISINE_LINES).contains(&n) {
                    return Err(ParamError::new(
                        "trajectory.period_s",
                        format!(
                            "gives {n} lines in {f_lo_hz}-{f_hi_hz} Hz; a multisine needs 2 to \
                             {MAX_MULTISINE_LINES} (a longer period resolves more, a shorter one fewer)"
                        ),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Where the reference ends up (0 for the identification signals).
    pub fn target(&self) -> f64 {
        match *self {
            Self::Bezier { target_rad, .. } | Self::MinJerk { target_rad, .. } | Self::Step { target_rad } => {
                target_rad
            }
            Self::Chirp { .. } | Self::Noise { .. } | Self::Multisine { .. } => 0.0,
        }
    }

    /// When the commanded motion is over, s (None: it never is).
    pub fn motion_end_s(&self) -> Option<f64> {
        match *self {
            Self::Bezier { duration_s, .. } | Self::MinJerk { duration_s, .. } | Self::Chirp { duration_s, .. } => {
                Some(duration_s)
            }
            Self::Step { .. } => Some(0.0),
            Self::Noise { .. } | Self::Multisine { .. } => None,
        }
    }

    /// Whether the experiment is a rest-to-rest move (metrics like settling time apply).
    pub fn is_move(&self) -> bool {
        matches!(self, Self::Bezier { .. } | Self::MinJerk { .. } | Self::Step { .. })
    }
}

#[derive(Debug, Clone)]
enum Gen {
    /// Polynomial in s = t/T on [0, 1]: control points (value, 1st and 2nd differences).
    Bezier {
        p: [f64; 16],
        n: usize,
        t_end: f64,
        target: f64,
    },
    Step {
        target: f64,
    },
    Chirp {
        a: f64,
        f0: f64,
        k: f64,
        t_end: f64,
    },
    Noise {
        w: Vec<f64>,
        phase: Vec<f64>,
        amp: f64,
    },
    /// A noise-like sum that fades in over `fade` s.
    Multisine {
        w: Vec<f64>,
        phase: Vec<f64>,
        amp: f64,
        fade: f64,
    },
}

/// A ready-to-evaluate trajectory. `eval` never allocates.
#[derive(Debug, Clone)]
pub struct Trajectory {
    spec: TrajectorySpec,
    gen: Gen,
}

impl Trajectory {
    pub fn new(spec: TrajectorySpec, seed: u64) -> Result<Self, ParamError> {
        spec.validate()?;
        let gen = match spec {
            TrajectorySpec::Bezier { order, target_rad, duration_s } => {
                let n = order as usize;
                let mut p = [0.0; 16];
                for (k, pk) in p.iter_mut().enumerate().take(n + 1) {
                    *pk = match (2 * k).cmp(&n) {
                        std::cmp::Ordering::Less => 0.0,
                        std::cmp::Ordering::Equal => 0.5 * target_rad,
                        std::cmp::Ordering::Greater => target_rad,
                    };
                }
                Gen::Bezier { p, n, t_end: duration_s, target: target_rad }
            }
            TrajectorySpec::MinJerk { target_rad, duration_s } => {
                // The quintic 10s^3-15s^4+6s^5 is the order-5 rest-to-rest Bezier.
                let mut p = [0.0; 16];
                p[3..6].fill(target_rad);
                Gen::Bezier { p, n: 5, t_end: duration_s, target: target_rad }
            }
            TrajectorySpec::Step { target_rad } => Gen::Step { target: target_rad },
            TrajectorySpec::Chirp { amplitude_rad, f0_hz, f1_hz, duration_s } => {
                Gen::Chirp { a: amplitude_rad, f0: f0_hz, k: (f1_hz - f0_hz) / duration_s, t_end: duration_s }
            }
            TrajectorySpec::Noise { rms_rad, f_lo_hz, f_hi_hz } => {
                let mut rng = Rng::new(seed ^ 0x6e6f_6973_655f_7472);
                let w = (0..NOISE_COMPONENTS)
                    .map(|_| std::f64::consts::TAU * (f_lo_hz + (f_hi_hz - f_lo_hz) * rng.uniform()))
                    .collect();
                let phase = (0..NOISE_COMPONENTS).map(|_| std::f64::consts::TAU * rng.uniform()).collect();
                Gen::Noise { w, phase, amp: rms_rad * (2.0 / NOISE_COMPONENTS as f64).sqrt() }
            }
            TrajectorySpec::Multisine { rms_rad, f_lo_hz, f_hi_hz, period_s, settle_s, focus_hz } => {
                let ks = multisine_lines(f_lo_hz, f_hi_hz, period_s, &focus_hz);
                let n = ks.len() as f64;
                let w = ks.iter().map(|&k| std::f64::consts::TAU * k as f64 / period_s).collect();
                // Schroeder's phases for a flat spectrum: -pi k (k - 1) / n over the lines.
                let phase = (0..ks.len()).map(|i| -std::f64::consts::PI * (i * (i + 1)) as f64 / n).collect();
                Gen::Multisine { w, phase, amp: rms_rad * (2.0 / n).sqrt(), fade: settle_s }
            }
        };
        Ok(Self { spec, gen })
    }

    pub fn spec(&self) -> &TrajectorySpec {
        &self.spec
    }

    /// Value and exact derivatives at time `t` (s, from the start of the experiment).
    pub fn eval(&self, t: f64) -> Reference {
        match &self.gen {
            Gen::Bezier { p, n, t_end, target } => {
                if t <= 0.0 {
                    return Reference::default();
                }
                if t >= *t_end {
                    return Reference { theta: *target, dtheta: 0.0, ddtheta: 0.0 };
                }
                let s = t / t_end;
                let n = *n;
                let mut d1 = [0.0; 16];
                let mut d2 = [0.0; 16];
                for k in 0..n {
                    d1[k] = p[k + 1] - p[k];
                }
                for k in 0..n - 1 {
                    d2[k] = d1[k + 1] - d1[k];
                }
                let nf = n as f64;
                Reference {
                    theta: de_casteljau(p, n, s),
                    dtheta: nf * de_casteljau(&d1, n - 1, s) / t_end,
                    ddtheta: nf * (nf - 1.0) * de_casteljau(&d2, n - 2, s) / (t_end * t_end),
                }
            }
            Gen::Step { target } => Reference { theta: if t >= 0.0 { *target } else { 0.0 }, ..Reference::default() },
            Gen::Chirp { a, f0, k, t_end } => {
                if !(0.0..=*t_end).contains(&t) {
                    return Reference::default();
                }
                let tau = std::f64::consts::TAU;
                let ph = tau * (f0 * t + 0.5 * k * t * t);
                let w = tau * (f0 + k * t);
                let dw = tau * k;
                let (s, c) = ph.sin_cos();
                Reference { theta: a * s, dtheta: a * c * w, ddtheta: a * (c * dw - s * w * w) }
            }
            Gen::Noise { w, phase, amp } => sines(w, phase, *amp, t),
            Gen::Multisine { w, phase, amp, fade } => {
                if t <= 0.0 {
                    return Reference::default();
                }
                let m = sines(w, phase, *amp, t);
                if t >= *fade {
                    return m;
                }
                // The fade-in g(t) = 10 s^3 - 15 s^4 + 6 s^5 (s = t / fade), product rule.
                let s = t / fade;
                let g = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
                let dg = 30.0 * s * s * (1.0 - s) * (1.0 - s) / fade;
                let ddg = 60.0 * s * (1.0 - s) * (1.0 - 2.0 * s) / (fade * fade);
                Reference {
                    theta: g * m.theta,
                    dtheta: dg * m.theta + g * m.dtheta,
                    ddtheta: ddg * m.theta + 2.0 * dg * m.dtheta + g * m.ddtheta,
                }
            }
        }
    }
}

/// amp * sum_i sin(w_i t + phase_i) and its exact derivatives.
fn sines(w: &[f64], phase: &[f64], amp: f64, t: f64) -> Reference {
    let mut r = Reference::default();
    for (wi, ph) in w.iter().zip(phase) {
        let (s, c) = (wi * t + ph).sin_cos();
        r.theta += s;
        r.dtheta += c * wi;
        r.ddtheta -= s * wi * wi;
    }
    r.theta *= amp;
    r.dtheta *= amp;
    r.ddtheta *= amp;
    r
}

/// Evaluates the Bezier curve of degree `n` with control points `p[..=n]` at `s`.
fn de_casteljau(p: &[f64; 16], n: usize, s: f64) -> f64 {
    let mut b = *p;
    for r in 1..=n {
        for k in 0..=n - r {
            b[k] = (1.0 - s) * b[k] + s * b[k + 1];
        }
    }
    b[0]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_derivatives(tr: &Trajectory, t0: f64, t1: f64) {
        let h = 1e-5;
        let mut t = t0;
        while t < t1 {
            let (a, m, b) = (tr.eval(t - h), tr.eval(t), tr.eval(t + h));
            let d_num = (b.theta - a.theta) / (2.0 * h);
            let dd_num = (b.dtheta - a.dtheta) / (2.0 * h);
            let scale = 1.0 + m.dtheta.abs() + m.ddtheta.abs();
            assert!((d_num - m.dtheta).abs() < 1e-5 * scale, "{:?} t={t}: d {d_num} vs {}", tr.spec(), m.dtheta);
            assert!((dd_num - m.ddtheta).abs() < 1e-4 * scale, "{:?} t={t}: dd {dd_num} vs {}", tr.spec(), m.ddtheta);
            t += 0.0137;
        }
    }

    #[test]
    fn derivatives_are_exact() {
        for spec in [
            TrajectorySpec::default(),
            TrajectorySpec::Bezier { order: 7, target_rad: -0.3, duration_s: 2.0 },
            TrajectorySpec::MinJerk { target_rad: 0.5, duration_s: 1.0 },
            TrajectorySpec::Chirp { amplitude_rad: 0.01, f0_hz: 0.5, f1_hz: 10.0, duration_s: 5.0 },
            TrajectorySpec::Noise { rms_rad: 0.01, f_lo_hz: 0.3, f_hi_hz: 25.0 },
        ] {
            let tr = Trajectory::new(spec, 3).unwrap();
            check_derivatives(&tr, 0.001, 0.99);
        }
    }

    #[test]
    fn bezier_is_rest_to_rest_and_order4_is_the_cubic() {
        let tr = Trajectory::new(TrajectorySpec::default(), 0).unwrap();
        for s in [0.1, 0.3, 0.5, 0.8] {
            let want = 0.5 * (3.0 * s * s - 2.0 * s * s * s);
            assert!((tr.eval(s).theta - want).abs() < 1e-12);
        }
        let end = tr.eval(1.0 - 1e-9);
        assert!(end.dtheta.abs() < 1e-6 && (end.theta - 0.5).abs() < 1e-8);
        assert_eq!(tr.eval(3.0), Reference { theta: 0.5, dtheta: 0.0, ddtheta: 0.0 });
        let q = Trajectory::new(TrajectorySpec::Bezier { order: 5, target_rad: 1.0, duration_s: 1.0 }, 0).unwrap();
        let mj = Trajectory::new(TrajectorySpec::MinJerk { target_rad: 1.0, duration_s: 1.0 }, 0).unwrap();
        assert_eq!(q.eval(0.37).theta.to_bits(), mj.eval(0.37).theta.to_bits());
        assert!(q.eval(1e-6).ddtheta.abs() < 1e-3 && tr.eval(1e-6).ddtheta > 2.9);
    }

    #[test]
    fn noise_has_the_requested_rms_and_depends_on_the_seed() {
        let spec = TrajectorySpec::Noise { rms_rad: 0.02, f_lo_hz: 0.3, f_hi_hz: 25.0 };
        let tr = Trajectory::new(spec, 1).unwrap();
        let n = 50_000;
        let rms = ((0..n).map(|k| tr.eval(k as f64 * 0.002).theta.powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!((rms - 0.02).abs() < 0.004, "rms {rms}");
        let other = Trajectory::new(spec, 2).unwrap();
        assert_ne!(tr.eval(1.0).theta, other.eval(1.0).theta);
    }

    #[test]
    fn bad_trajectories_name_their_field() {
        let e = TrajectorySpec::Bezier { order: 2, target_rad: 0.5, duration_s: 1.0 }.validate().unwrap_err();
        assert_eq!(e.field, "trajectory.order");
        let e = TrajectorySpec::Step { target_rad: 9.0 }.validate().unwrap_err();
        assert_eq!(e.field, "trajectory.target_rad");
        let e = TrajectorySpec::Noise { rms_rad: 0.01, f_lo_hz: 5.0, f_hi_hz: 1.0 }.validate().unwrap_err();
        assert_eq!(e.field, "trajectory.f_hi_hz");
    }
}
