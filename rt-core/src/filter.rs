//! Tustin (bilinear) discretisation of first- and second-order transfer functions.
//!
//! The controller's filters are biproper and low order; Tustin keeps their DC gain exactly
//! and maps stable poles to stable poles at any step. Filters are transposed direct form II,
//! with a steady-state reset so a controller can start at rest without a transient.

/// A discrete filter of order 1 or 2: y = (b0 + b1 z^-1 + b2 z^-2)/(1 + a1 z^-1 + a2 z^-2) u.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Biquad {
    pub b: [f64; 3],
    pub a: [f64; 2],
    s1: f64,
    s2: f64,
    pub order: usize,
}

impl Biquad {
    /// y = g u.
    pub const fn gain(g: f64) -> Self {
        Self { b: [g, 0.0, 0.0], a: [0.0, 0.0], s1: 0.0, s2: 0.0, order: 0 }
    }

    /// Tustin of (n2 s^2 + n1 s + n0)/(d2 s^2 + d1 s + d0) at step `ts`; a first-order
    /// function (n2 = d2 = 0) gives a first-order filter (no cancelled pole at z = -1).
    pub fn tustin(n: [f64; 3], d: [f64; 3], ts: f64) -> Self {
        let [n0, n1, n2] = n;
        let [d0, d1, d2] = d;
        let k = 2.0 / ts;
        if n2 == 0.0 && d2 == 0.0 {
            let a0 = d1 * k + d0;
            return Self {
                b: [(n1 * k + n0) / a0, (n0 - n1 * k) / a0, 0.0],
                a: [(d0 - d1 * k) / a0, 0.0],
                s1: 0.0,
                s2: 0.0,
                order: 1,
            };
        }
        let k2 = k * k;
        let a0 = d2 * k2 + d1 * k + d0;
        Self {
            b: [(n2 * k2 + n1 * k + n0) / a0, (2.0 * n0 - 2.0 * n2 * k2) / a0, (n2 * k2 - n1 * k + n0) / a0],
            a: [(2.0 * d0 - 2.0 * d2 * k2) / a0, (d2 * k2 - d1 * k + d0) / a0],
            s1: 0.0,
            s2: 0.0,
            order: 2,
        }
    }

    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        let y = self.b[0] * u + self.s1;
        self.s1 = self.b[1] * u - self.a[0] * y + self.s2;
        self.s2 = self.b[2] * u - self.a[1] * y;
        y
    }

    /// DC gain.
    pub fn dc(&self) -> f64 {
        (self.b[0] + self.b[1] + self.b[2]) / (1.0 + self.a[0] + self.a[1])
    }

    /// Sets the state to the steady state for a constant input `u`.
    pub fn reset(&mut self, u: f64) {
        let y = self.dc() * u;
        self.s2 = self.b[2] * u - self.a[1] * y;
        self.s1 = self.b[1] * u - self.a[0] * y + self.s2;
    }

    /// The filter as a 2-state system: s+ = A s + B u, y = C s + D u (C = [1, 0]).
    pub fn state_space(&self) -> ([[f64; 2]; 2], [f64; 2], f64) {
        let [b0, b1, b2] = self.b;
        let [a1, a2] = self.a;
        ([[-a1, 1.0], [-a2, 0.0]], [b1 - a1 * b0, b2 - a2 * b0], b0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tustin_keeps_dc_gain_and_reset_is_a_fixed_point() {
        let mut f = Biquad::tustin([0.7, 0.014, 7e-5], [0.7, 1.0007, 0.001], 0.002);
        assert!((f.dc() - 1.0).abs() < 1e-12);
        f.reset(0.3);
        for _ in 0..10 {
            assert!((f.step(0.3) - 0.3).abs() < 1e-12);
        }
        let mut g = Biquad::tustin([1.0, 0.0, 0.0], [1.0, 0.01, 0.0], 0.002);
        assert_eq!(g.order, 1);
        let mut y = 0.0;
        for _ in 0..1000 {
            y = g.step(1.0);
        }
        assert!((y - 1.0).abs() < 1e-9);
    }
}
