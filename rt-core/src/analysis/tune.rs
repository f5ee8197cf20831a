//! Choosing the IRC gains (the paper's "future work"): the Kc x Df pair that damps the first
//! modes most over the payload range, under Eq. (23) and a stability margin, then checked by
//! simulating the best candidates.
//!
//! For every grid point and payload the loop the simulator runs is built (the same
//! discretised controller and ZOH plant as [`super::closed_loop`]; the plant is discretised
//! once per payload) and its poles matched to the arm's modes (the closed-loop pole nearest
//! each open-loop frequency, on a log scale). A point's damping is the smallest damping
//! ratio of the first `modes` modes over all payloads; a point is feasible if Eq. (23)
//! holds, every payload's loop has all poles inside |z| <= 1 - margin, and no pole decays
//! slower than with the base (paper's) gains: the IRC's integrator pole can be made very slow
//! by gains that damp the modes beautifully, and the tip would then never settle. The best few
//! feasible points by damping are then run through the simulated arm (the paper's
//! trajectory, every verification payload) and the one with the best worst-case settling
//! time and residual vibration, relative to the paper's gains, is chosen: damping in the
//! linear model is the search's guide, the simulated arm (friction, saturation,
//! quantisation) its judge. (The best-damped points are not always the best on the arm: the
//! candidates also include the points whose slowest pole decays fastest.)

use num_complex::Complex64;

use super::closed_loop::{ClosedLoop, Plant};
use super::eq23;
use crate::controller::{ControllerKind, Gains};
use crate::error::ParamError;
use crate::experiment::ExperimentSpec;
use crate::metrics::{self, Metrics};
use crate::model::ModalModel;
use crate::params::{Payload, TS};
use crate::runner::run_with;

/// What to search.
#[derive(Debug, Clone)]
pub struct TuneSpec {
    /// The experiment whose gains are tuned (plant, arm, sensors, design, trajectory, the
    /// other gains); its payload is ignored: `payloads` are used.
    pub base: ExperimentSpec,
    /// Kc and Df ranges, searched on a log grid of `points` x `points`.
    pub kc: [f64; 2],
    pub df: [f64; 2],
    pub points: usize,
    /// Payloads (kg) the damping is taken over.
    pub payloads: Vec<f64>,
    /// Payloads the candidates are simulated at.
    pub verify_payloads: Vec<f64>,
    /// First modes whose damping counts.
    pub modes: usize,
    /// Required distance of every pole from the unit circle.
    pub margin: f64,
    /// Slowest decay rate any pole may have, 1/s (-Re s): the loop must settle at least
    /// this fast. None: as fast as with the base gains (the paper's), so that damping the
    /// modes is never bought with a slower loop.
    pub min_decay: Option<f64>,
    /// Candidates simulated: this many best by damping, and as many best by decay rate.
    pub verify: usize,
    /// Also vary alpha_hat and beta around the base's (x 0.7 .. 1.4 and x 0.5 .. 4) at the
    /// best Kc, Df points, and simulate the best of those too.
    pub alpha_beta: bool,
}

/// Factors applied to the base alpha_hat and beta when `alpha_beta` is asked.
pub const ALPHA_HAT_FACTORS: [f64; 5] = [0.7, 0.85, 1.0, 1.2, 1.4];
pub const BETA_FACTORS: [f64; 4] = [0.5, 1.0, 2.0, 4.0];

/// A gain pair, evaluated.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluated {
    pub gains: Gains,
    /// Smallest damping ratio of the first modes over the payloads (None: unstable).
    pub damping: Option<f64>,
    /// Per payload, the damping ratio of each counted mode.
    pub per_payload: Vec<Vec<f64>>,
    pub eq23: bool,
    /// Largest |z| of any pole over the payloads.
    pub max_z_abs: f64,
    /// Slowest decay rate of any pole over the payloads, 1/s.
    pub decay: f64,
    pub feasible: bool,
}

/// A simulated check of a candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Verified {
    pub gains: Gains,
    /// Metrics at each verification payload.
    pub metrics: Vec<Metrics>,
    /// Worst case over the payloads of (settling / paper's + residual / paper's) / 2: below 1
    /// beats the paper's gains.
    pub score: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct TuneResult {
    pub kc: Vec<f64>,
    pub df: Vec<f64>,
    /// `damping[i][j]` for kc[i], df[j]; None where infeasible.
    pub damping: Vec<Vec<Option<f64>>>,
    pub best: Evaluated,
    pub paper: Evaluated,
    /// The simulated candidates, best first, and the paper's gains' own run.
    pub verified: Vec<Verified>,
    pub paper_verified: Verified,
}

fn log_grid(r: [f64; 2], n: usize) -> Vec<f64> {
    (0..n).map(|i| r[0] * (r[1] / r[0]).powf(i as f64 / (n - 1).max(1) as f64)).collect()
}

/// The damping ratio of each of the first `modes` modes in a loop's poles.
pub fn modal_damping(poles_z: &[Complex64], open_loop_omega: &[f64]) -> Vec<f64> {
    let mut s: Vec<Complex64> =
        poles_z.iter().filter(|z| z.norm() > 1e-9).map(|z| z.ln() / TS).filter(|s| s.im > 1e-6).collect();
    open_loop_omega
        .iter()
        .map(|w| {
            let k = (0..s.len()).min_by(|&a, &b| (s[a].norm() / w).ln().abs().total_cmp(&(s[b].norm() / w).ln().abs()));
            match k {
                Some(k) => {
                    let p = s.swap_remove(k);
                    -p.re / p.norm()
                }
                None => 0.0,
            }
        })
        .collect()
}

/// The plants of the search, one per payload.
struct Plants {
    plants: Vec<Plant>,
    omegas: Vec<Vec<f64>>,
}

fn plants(t: &TuneSpec) -> Result<Plants, ParamError> {
    let mut plants = Vec::new();
    let mut omegas = Vec::new();
    for &m in &t.payloads {
        let payload = Payload { mass_kg: m, inertia_kgm2: t.base.payload.inertia_kgm2 };
        payload.validate()?;
        let model = ModalModel::new(t.base.plant, &t.base.arm, &t.base.sensors, &payload);
        omegas.push(model.modes.iter().take(t.modes).map(|x| x.omega).collect());
        plants.push(Plant::new(&model));
    }
    Ok(Plants { plants, omegas })
}

fn evaluate(t: &TuneSpec, p: &Plants, gains: Gains, min_decay: f64) -> Evaluated {
    let eq = eq23::check(&gains).holds;
    let mut per = Vec::with_capacity(p.plants.len());
    let (mut max_z, mut decay): (f64, f64) = (0.0, f64::INFINITY);
    for (plant, omegas) in p.plants.iter().zip(&p.omegas) {
        let Ok(cl) = ClosedLoop::with_plant(plant, ControllerKind::Irc, &gains, &t.base.design, t.base.arm.nk()) else {
            return Evaluated {
                gains,
                damping: None,
                per_payload: Vec::new(),
                eq23: eq,
                max_z_abs: f64::INFINITY,
                decay: 0.0,
                feasible: false,
            };
        };
        let z = cl.poles_z();
        max_z = max_z.max(z.iter().map(|z| z.norm()).fold(0.0, f64::max));
        decay =
            decay.min(z.iter().filter(|z| z.norm() > 1e-9).map(|z| -z.norm().ln() / TS).fold(f64::INFINITY, f64::min));
        per.push(modal_damping(&z, omegas));
    }
    let stable = max_z < 1.0;
    let damping = stable.then(|| per.iter().flatten().copied().fold(f64::INFINITY, f64::min));
    let feasible = eq && stable && max_z <= 1.0 - t.margin && decay >= min_decay;
    Evaluated { gains, damping, per_payload: per, eq23: eq, max_z_abs: max_z, decay, feasible }
}

fn simulate(t: &TuneSpec, gains: &Gains) -> Result<Vec<Metrics>, ParamError> {
    t.verify_payloads
        .iter()
        .map(|&m| {
            let spec = ExperimentSpec {
                gains: *gains,
                controller: ControllerKind::Irc,
                payload: Payload { mass_kg: m, inertia_kgm2: t.base.payload.inertia_kgm2 },
                ..t.base.clone()
            };
            let mut acc = metrics::Accumulator::new(spec.trajectory.target());
            run_with(&spec, |s| {
                acc.push(s);
                true
            })?;
            Ok(acc.finish())
        })
        .collect()
}

fn score(m: &[Metrics], paper: &[Metrics]) -> f64 {
    m.iter()
        .zip(paper)
        .map(|(a, b)| {
            let settle = match (a.settling_time_s, b.settling_time_s) {
                (Some(x), Some(y)) => x / y,
                (Some(_), None) => 0.5,
                (None, _) => f64::INFINITY,
            };
            let rv = a.residual_vibration_rms_rad / b.residual_vibration_rms_rad.max(1e-12);
            0.5 * (settle + rv)
        })
        .fold(0.0, f64::max)
}

/// Checks a search's parameters; the field names are the request's.
pub fn validate(t: &TuneSpec) -> Result<(), ParamError> {
    for (f, r) in [("kc", t.kc), ("df", t.df)] {
        if !(r[0].is_finite() && r[1].is_finite() && r[0] > 0.0 && r[1] >= r[0] && r[1] <= 100.0) {
            return Err(ParamError::new(f, format!("must be [low, high] with 0 < low <= high <= 100, got {r:?}")));
        }
    }
    if !(2..=60).contains(&t.points) {
        return Err(ParamError::new("points", format!("must be an integer in [2, 60], got {}", t.points)));
    }
    if t.payloads.is_empty() || t.payloads.len() > 16 {
        return Err(ParamError::new("payloads_kg", "must list 1 to 16 payloads"));
    }
    if !(1..=t.base.arm.modes).contains(&t.modes) {
        return Err(ParamError::new(
            "modes",
            format!("must be an integer in [1, {}], got {}", t.base.arm.modes, t.modes),
        ));
    }
    if !(t.margin.is_finite() && (0.0..0.5).contains(&t.margin)) {
        return Err(ParamError::new("margin", format!("must be in [0, 0.5), got {}", t.margin)));
    }
    if !(1..=20).contains(&t.verify) {
        return Err(ParamError::new("verify", format!("must be an integer in [1, 20], got {}", t.verify)));
    }
    Ok(())
}

/// Searches the grid, then simulates the best candidates.
pub fn tune(t: &TuneSpec) -> Result<TuneResult, ParamError> {
    validate(t)?;
    let p = plants(t)?;
    let kc = log_grid(t.kc, t.points);
    let df = log_grid(t.df, t.points);
    let paper = evaluate(t, &p, t.base.gains, 0.0);
    // 0.999: the base gains themselves stay feasible despite rounding.
    let min_decay = t.min_decay.unwrap_or(0.999 * paper.decay);
    let mut grid = vec![vec![None; df.len()]; kc.len()];
    let mut all = Vec::with_capacity(kc.len() * df.len());
    for (i, &k) in kc.iter().enumerate() {
        for (j, &d) in df.iter().enumerate() {
            let e = evaluate(t, &p, Gains { kc: k, df: d, ..t.base.gains }, min_decay);
            if e.feasible {
                grid[i][j] = e.damping;
                all.push(e);
            }
        }
    }
    if all.is_empty() {
        return Err(ParamError::new(
            "kc",
            "no gain pair in the grid passes Eq. (23) with every pole inside the margin: widen kc and df or lower margin",
        ));
    }
    // Candidates: the best by damping, and the best by decay rate (the linear model's guide
    // to settling), `verify` of each.
    all.sort_by(|a, b| b.damping.unwrap_or(0.0).total_cmp(&a.damping.unwrap_or(0.0)));
    let mut by_decay: Vec<Evaluated> = {
        let mut v: Vec<Evaluated> = all.clone();
        v.sort_by(|a, b| b.decay.total_cmp(&a.decay));
        v.truncate(t.verify);
        v
    };
    let mut candidates: Vec<Evaluated> = all.iter().take(t.verify).cloned().collect();
    by_decay.retain(|e| !candidates.iter().any(|c| c.gains == e.gains));
    candidates.append(&mut by_decay);
    if t.alpha_beta {
        let seeds: Vec<Gains> = candidates.iter().map(|c| c.gains).collect();
        let mut more: Vec<Evaluated> = Vec::new();
        for g in seeds {
            for fa in ALPHA_HAT_FACTORS {
                for fb in BETA_FACTORS {
                    if fa == 1.0 && fb == 1.0 {
                        continue;
                    }
                    let g2 = Gains { alpha_hat: t.base.gains.alpha_hat * fa, beta: t.base.gains.beta * fb, ..g };
                    if g2.validate().is_err() {
                        continue;
                    }
                    let e = evaluate(t, &p, g2, min_decay);
                    if e.feasible {
                        more.push(e);
                    }
                }
            }
        }
        more.sort_by(|a, b| b.decay.total_cmp(&a.decay));
        more.truncate(t.verify);
        candidates.append(&mut more);
    }
    let paper_metrics = simulate(t, &t.base.gains)?;
    let paper_verified = Verified { gains: t.base.gains, metrics: paper_metrics.clone(), score: 1.0 };
    let mut verified: Vec<(Verified, usize)> = candidates
        .iter()
        .enumerate()
        .map(|(k, e)| {
            let m = simulate(t, &e.gains)?;
            let s = score(&m, &paper_metrics);
            Ok((Verified { gains: e.gains, metrics: m, score: s }, k))
        })
        .collect::<Result<_, ParamError>>()?;
    verified.sort_by(|a, b| a.0.score.total_cmp(&b.0.score));
    let best = candidates[verified[0].1].clone();
    Ok(TuneResult {
        kc,
        df,
        damping: grid,
        best,
        paper,
        verified: verified.into_iter().map(|(v, _)| v).collect(),
        paper_verified,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pole_is_matched_to_the_nearest_mode() {
        let s = |re: f64, im: f64| (Complex64::new(re, im) * TS).exp();
        let z = [s(-0.1, 6.5), s(-0.1, -6.5), s(-2.0, 40.0), s(-300.0, 200.0), Complex64::new(0.5, 0.0)];
        let d = modal_damping(&z, &[6.6, 40.8]);
        assert!((d[0] - 0.1 / 6.5f64.hypot(0.1)).abs() < 1e-6, "{d:?}");
        assert!((d[1] - 2.0 / 40.0f64.hypot(2.0)).abs() < 1e-6, "{d:?}");
    }
}
