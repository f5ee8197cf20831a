//! The stability condition of Eq. (23) and the interval of alpha it allows.
//!
//! With gamma = 1/(Kc Df), Eq. (23) asks
//!   c1 = 1 - 2 (alpha_hat - alpha)/(beta + gamma) > 0
//!   c2 = 4 (alpha alpha_hat - beta^2)(gamma^2 - alpha alpha_hat) - (alpha_hat - alpha)^2 (beta + gamma)^2
//!        - 4 (alpha_hat - alpha)(beta + gamma)(alpha alpha_hat - beta gamma) > 0.
//! For fixed (alpha_hat, beta, Kc, Df), c1 is linear and c2 quadratic in alpha, so the set of
//! alpha > 0 satisfying both is an interval found in closed form. Sec. V: (0.0012, 0.056).

use crate::controller::Gains;

/// Verdict of Eq. (23).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Eq23 {
    pub holds: bool,
    pub c1: f64,
    pub c2: f64,
    /// Interval of alpha (open) for which Eq. (23) holds with the other gains fixed; None if
    /// no alpha > 0 satisfies it.
    pub alpha_interval: Option<(f64, f64)>,
}

fn conditions(alpha: f64, ah: f64, beta: f64, gamma: f64) -> (f64, f64) {
    let bg = beta + gamma;
    let d = ah - alpha;
    let c1 = 1.0 - 2.0 * d / bg;
    let c2 = 4.0 * (alpha * ah - beta * beta) * (gamma * gamma - alpha * ah)
        - d * d * bg * bg
        - 4.0 * d * bg * (alpha * ah - beta * gamma);
    (c1, c2)
}

/// Evaluates Eq. (23) for the gains.
pub fn check(g: &Gains) -> Eq23 {
    let gamma = 1.0 / (g.kc * g.df);
    let (c1, c2) = conditions(g.alpha, g.alpha_hat, g.beta, gamma);
    Eq23 { holds: c1 > 0.0 && c2 > 0.0, c1, c2, alpha_interval: alpha_interval(g.alpha_hat, g.beta, gamma) }
}

/// The open interval of alpha > 0 where both conditions hold.
fn alpha_interval(ah: f64, beta: f64, gamma: f64) -> Option<(f64, f64)> {
    // c2(alpha) is exactly quadratic: recover its coefficients from three evaluations.
    let f = |a: f64| conditions(a, ah, beta, gamma).1;
    let s = ah.max(1e-3);
    let (f0, fp, fm) = (f(0.0), f(s), f(-s));
    let qa = (fp + fm - 2.0 * f0) / (2.0 * s * s);
    let qb = (fp - fm) / (2.0 * s);
    let qc = f0;
    // c1 > 0  <=>  alpha > ah - (beta + gamma)/2.
    let c1_lo = (ah - 0.5 * (beta + gamma)).max(0.0);
    let (lo, hi) = if qa.abs() < 1e-300 {
        if qb > 0.0 {
            (-qc / qb, f64::INFINITY)
        } else if qb < 0.0 {
            (f64::NEG_INFINITY, -qc / qb)
        } else {
            return (qc > 0.0).then_some((c1_lo, f64::INFINITY));
        }
    } else {
        let disc = qb * qb - 4.0 * qa * qc;
        if disc <= 0.0 {
            return (qa > 0.0).then_some((c1_lo, f64::INFINITY));
        }
        let r = disc.sqrt();
        // Numerically stable roots.
        let q = -0.5 * (qb + r.copysign(qb));
        let (r1, r2) = (q / qa, qc / q);
        let (a, b) = if r1 < r2 { (r1, r2) } else { (r2, r1) };
        if qa < 0.0 {
            (a, b)
        } else {
            // Positive outside the roots: report the part above the larger root.
            (b, f64::INFINITY)
        }
    };
    let lo = lo.max(c1_lo);
    (lo < hi).then_some((lo, hi))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_gains_give_the_papers_interval() {
        let v = check(&Gains::default());
        assert!(v.holds);
        let (lo, hi) = v.alpha_interval.unwrap();
        // Sec. V: alpha in (0.0012, 0.056).
        assert!((lo - 0.0012).abs() < 0.00005, "lo {lo}");
        assert!((hi - 0.056).abs() < 0.0005, "hi {hi}");
        // Just outside on either side it fails; inside it holds.
        for (a, ok) in [(lo * 0.95, false), (lo * 1.05, true), (0.03, true), (hi * 1.02, false)] {
            assert_eq!(check(&Gains { alpha: a, ..Gains::default() }).holds, ok, "alpha {a}");
        }
    }
}
