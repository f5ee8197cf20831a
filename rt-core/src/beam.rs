//! Modes of the link clamped to the hub in the rotating frame (Eq. 1, 4), by finite elements.
//!
//! With the joint angle theta_m prescribed, the link is a clamped-free Euler-Bernoulli beam
//! carrying the payload (M_P, J_P) at its tip, driven by the frame's acceleration x theta_m''.
//! Hermite cubic elements give M and K; their mass-normalised eigenvectors phi_i give, per
//! mode, the natural frequency omega_i, the participation gamma_i = phi_i' m_c (m_c couples
//! theta_m'' into the beam) and the tip deflection phi_i(L). In these coordinates
//!
//!   eta_i'' + 2 zeta_i omega_i eta_i' + omega_i^2 eta_i = -gamma_i theta_m''
//!   Gamma_coup = J_b theta_m'' + sum gamma_i eta_i''           (angular momentum of link + payload)
//!
//! and sum over *all* modes of gamma_i^2 equals J_b (rigid inertia of link and payload about
//! the hub). Keeping N modes leaves J_res = J_b - sum_{i<=N} gamma_i^2 > 0: the quasi-static
//! inertia of the truncated modes, which still loads the hub.

use nalgebra::{DMatrix, DVector};

use crate::params::{ArmParams, Payload};

/// One clamped mode of the link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BeamMode {
    /// omega_i, rad/s.
    pub omega: f64,
    /// gamma_i = phi_i' m_c, sqrt(kg) m (mass-normalised); sign chosen positive.
    pub gamma: f64,
    /// phi_i(L) / L, tip angle per unit modal coordinate.
    pub tip: f64,
}

/// The link's modes for one payload.
#[derive(Debug, Clone, PartialEq)]
pub struct BeamModes {
    /// Rigid inertia of link + payload about the hub, kg m^2.
    pub j_b: f64,
    /// Sorted by frequency; as many as the elements give (2 per element).
    pub modes: Vec<BeamMode>,
}

impl BeamModes {
    /// J_res for `n` kept modes.
    pub fn residual_inertia(&self, n: usize) -> f64 {
        self.j_b - self.modes.iter().take(n).map(|m| m.gamma * m.gamma).sum::<f64>()
    }
}

/// Computes the clamped modes of the link for `payload`.
pub fn beam_modes(arm: &ArmParams, payload: &Payload) -> BeamModes {
    let ne = arm.elements;
    let le = arm.length / ne as f64;
    let ndof = 2 * ne; // (w, w') at nodes 1..=ne; node 0 is clamped.
    let mut m = DMatrix::<f64>::zeros(ndof, ndof);
    let mut k = DMatrix::<f64>::zeros(ndof, ndof);
    let mut mc = DVector::<f64>::zeros(ndof);

    let (l2, l3) = (le * le, le * le * le);
    let ke = [
        [12.0, 6.0 * le, -12.0, 6.0 * le],
        [6.0 * le, 4.0 * l2, -6.0 * le, 2.0 * l2],
        [-12.0, -6.0 * le, 12.0, -6.0 * le],
        [6.0 * le, 2.0 * l2, -6.0 * le, 4.0 * l2],
    ];
    let me = [
        [156.0, 22.0 * le, 54.0, -13.0 * le],
        [22.0 * le, 4.0 * l2, 13.0 * le, -3.0 * l2],
        [54.0, 13.0 * le, 156.0, -22.0 * le],
        [-13.0 * le, -3.0 * l2, -22.0 * le, 4.0 * l2],
    ];
    // Integrals of the shape functions over the element: int N dxi and int xi N dxi.
    let int_n = [0.5, le / 12.0, 0.5, -le / 12.0];
    let int_xn = [3.0 / 20.0, le / 30.0, 7.0 / 20.0, -le / 20.0];
    let (kf, mf) = (arm.ei / l3, arm.rho * le / 420.0);

    for e in 0..ne {
        let xa = e as f64 * le;
        // Global indices of the element's 4 dofs; None for the clamped root node.
        let idx = |a: usize| -> Option<usize> {
            let node = e + a / 2;
            (node > 0).then(|| 2 * (node - 1) + a % 2)
        };
        for a in 0..4 {
            let Some(ga) = idx(a) else { continue };
            mc[ga] += arm.rho * le * (xa * int_n[a] + le * int_xn[a]);
            for b in 0..4 {
                let Some(gb) = idx(b) else { continue };
                k[(ga, gb)] += kf * ke[a][b];
                m[(ga, gb)] += mf * me[a][b];
            }
        }
    }
    let tip_w = ndof - 2;
    let tip_r = ndof - 1;
    m[(tip_w, tip_w)] += payload.mass_kg;
    m[(tip_r, tip_r)] += payload.inertia_kgm2;
    mc[tip_w] += payload.mass_kg * arm.length;
    mc[tip_r] += payload.inertia_kgm2;
    let l = arm.length;
    let j_b = arm.rho * l * l * l / 3.0 + payload.mass_kg * l * l + payload.inertia_kgm2;

    // K phi = w^2 M phi  ->  (L^-1 K L^-T) v = w^2 v with M = L L^T, phi = L^-T v.
    let chol = m.cholesky().expect("the FEM mass matrix is positive definite");
    let lmat = chol.l();
    let linv = lmat.clone().try_inverse().expect("Cholesky factor is invertible");
    let a = &linv * &k * linv.transpose();
    let a = (&a + a.transpose()) * 0.5;
    let eig = a.symmetric_eigen();
    let mut order: Vec<usize> = (0..ndof).collect();
    order.sort_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]));
    let linv_t = linv.transpose();
    let modes = order
        .into_iter()
        .map(|i| {
            let phi = &linv_t * eig.eigenvectors.column(i);
            let mut gamma = phi.dot(&mc);
            let mut tip = phi[tip_w] / l;
            if gamma < 0.0 {
                gamma = -gamma;
                tip = -tip;
            }
            BeamMode { omega: eig.eigenvalues[i].max(0.0).sqrt(), gamma, tip }
        })
        .collect();
    BeamModes { j_b, modes }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clamped_free_frequencies_match_the_closed_form() {
        // Uniform clamped-free beam: omega_i = (beta_i L)^2 sqrt(EI / (rho L^4)).
        let arm = ArmParams::default();
        let bm = beam_modes(&arm, &Payload::default());
        let base = (arm.ei / arm.rho).sqrt() / (arm.length * arm.length);
        for (i, bl) in [1.875_104_07_f64, 4.694_091_13, 7.854_757_44, 10.995_540_73].iter().enumerate() {
            let exact = bl * bl * base;
            let rel = (bm.modes[i].omega - exact).abs() / exact;
            assert!(rel < 1e-4, "mode {} omega {} vs {exact}", i + 1, bm.modes[i].omega);
        }
    }

    #[test]
    fn participations_sum_to_the_rigid_inertia() {
        let arm = ArmParams::default();
        for m in [0.0, 0.1, 0.3] {
            let bm = beam_modes(&arm, &Payload::new(m));
            let all: f64 = bm.modes.iter().map(|x| x.gamma * x.gamma).sum();
            assert!((all - bm.j_b).abs() < 1e-5 * bm.j_b, "sum gamma^2 {all} vs J_b {}", bm.j_b);
            assert!(bm.residual_inertia(4) > 0.0);
            assert!(bm.residual_inertia(4) < 0.05 * bm.j_b);
        }
    }
}
