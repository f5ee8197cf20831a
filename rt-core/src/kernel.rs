//! The one product the simulation and the observer spend their time in: x' = gam u + Phi x,
//! with Phi column-major.
//!
//! Why a module of its own (issue 30): the plant's Phi is n x n with n = 4 + 2 modes (6 to
//! 20), done four times a tick, and the observer's once. Written over slices of a length
//! known only at run time, every column reads and writes the whole result back through
//! memory; for the sizes a model can have, [`affine`] instead runs a copy compiled for that
//! size, which keeps the n sums in registers (and, where the CPU has AVX, four lanes wide).
//!
//! Every row still adds its terms in the same order as the plain loop (the bias term where
//! the [`Bias`] says, then column 0, 1, ...), one multiplication and one addition each, never
//! fused: the numbers are the plain loop's bit for bit on every CPU, which the tests below
//! check for every size against [`affine_plain`], and `tests/paper.rs` pins for whole
//! experiments. Nothing here allocates, locks or branches on the data.

/// Where a row's bias term `gam[i] u` goes in its sum: first (`gam u + Phi x`, the plant's
/// order) or last (`(Phi x) + gam u`, the observer's). Floating-point addition is not
/// associative, so the two differ in the last bits and each caller keeps its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bias {
    First,
    Last,
}

/// `out = gam u + Phi x` for column-major `phi` (`n x n`, `n = x.len()`), each row summed in
/// the order [`Bias`] names. `out`, `gam` and `x` have length n, `phi` n * n (other lengths
/// take the plain loop, which stops at the shortest).
#[inline]
pub fn affine(out: &mut [f64], phi: &[f64], x: &[f64], gam: &[f64], u: f64, bias: Bias) {
    let n = x.len();
    if out.len() == n && gam.len() == n && phi.len() == n * n {
        macro_rules! sized {
            ($($n:literal)*) => {
                match (n, bias) {
                    $(
                        ($n, Bias::First) => return sized::<$n, true>(out, phi, x, gam, u),
                        ($n, Bias::Last) => return sized::<$n, false>(out, phi, x, gam, u),
                    )*
                    _ => {}
                }
            };
        }
        sized!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24);
    }
    affine_plain(out, phi, x, gam, u, bias);
}

/// The same product over slices of any length: the reference the sized copies must equal,
/// and what runs for a size without one.
pub fn affine_plain(out: &mut [f64], phi: &[f64], x: &[f64], gam: &[f64], u: f64, bias: Bias) {
    let n = x.len().max(1);
    let mut cols = phi.chunks_exact(n).zip(x);
    match bias {
        Bias::First => {
            for (t, g) in out.iter_mut().zip(gam) {
                *t = g * u;
            }
        }
        Bias::Last => {
            if let Some((col, &x0)) = cols.next() {
                for (t, p) in out.iter_mut().zip(col) {
                    *t = p * x0;
                }
            }
        }
    }
    for (col, &xj) in cols {
        for (t, p) in out.iter_mut().zip(col) {
            *t += p * xj;
        }
    }
    if bias == Bias::Last {
        for (t, g) in out.iter_mut().zip(gam) {
            *t += g * u;
        }
    }
}

/// Runs CPU feature detection now, so that the first tick need not: its first call executes
/// `cpuid`, which on a virtual machine is a trip to the hypervisor. The simulated arm and the
/// observer call it when they are built; after it, the check in the tick is one load of a
/// cached flag.
pub fn prepare() {
    #[cfg(target_arch = "x86_64")]
    let _ = std::arch::is_x86_feature_detected!("avx");
}

/// Runs the copy for size `N` (the caller checked every length), with AVX where the CPU has
/// it.
#[inline]
fn sized<const N: usize, const FIRST: bool>(out: &mut [f64], phi: &[f64], x: &[f64], gam: &[f64], u: f64) {
    if let (Ok(o), Ok(xa), Ok(g), Ok(p)) = (
        <&mut [f64; N]>::try_from(&mut *out),
        <&[f64; N]>::try_from(x),
        <&[f64; N]>::try_from(gam),
        <&[[f64; N]; N]>::try_from(phi.as_chunks::<N>().0),
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU has AVX (checked just above), all `affine_avx` needs.
            unsafe { affine_avx::<N, FIRST>(o, p, xa, g, u) };
            return;
        }
        affine_n::<N, FIRST>(o, p, xa, g, u);
        return;
    }
    // Not reached (`affine` checked every length); were it, the plain loop still gives the
    // right numbers rather than leaving `out` as it was.
    debug_assert!(false, "kernel::sized::<{N}> called with other lengths");
    affine_plain(out, phi, x, gam, u, if FIRST { Bias::First } else { Bias::Last });
}

/// The sized product: the sums in a local array the compiler keeps in registers. `FIRST`:
/// the bias term starts each row's sum, else it ends it. Index loops over a constant `N`,
/// which the compiler unrolls with `acc` in registers.
#[inline(always)]
#[allow(clippy::needless_range_loop)]
fn affine_n<const N: usize, const FIRST: bool>(
    out: &mut [f64; N],
    phi: &[[f64; N]; N],
    x: &[f64; N],
    gam: &[f64; N],
    u: f64,
) {
    let mut acc = [0.0_f64; N];
    let start = if FIRST {
        for i in 0..N {
            acc[i] = gam[i] * u;
        }
        0
    } else {
        for i in 0..N {
            acc[i] = phi[0][i] * x[0];
        }
        1
    };
    for j in start..N {
        let xj = x[j];
        for i in 0..N {
            acc[i] += phi[j][i] * xj;
        }
    }
    if !FIRST {
        for i in 0..N {
            acc[i] += gam[i] * u;
        }
    }
    *out = acc;
}

/// [`affine_n`] compiled with AVX (four lanes; no FMA, so each term is rounded as before).
///
/// # Safety
/// The CPU must support AVX.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn affine_avx<const N: usize, const FIRST: bool>(
    out: &mut [f64; N],
    phi: &[[f64; N]; N],
    x: &[f64; N],
    gam: &[f64; N],
    u: f64,
) {
    affine_n::<N, FIRST>(out, phi, x, gam, u);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A value's bits, every NaN as one: which NaN a product of two of them keeps depends on
    /// the operands' order in the instruction, which Rust does not promise (a NaN state is a
    /// fault whatever its bits).
    fn bits(v: f64) -> u64 {
        if v.is_nan() {
            u64::MAX
        } else {
            v.to_bits()
        }
    }

    /// Values spread over many magnitudes (so that the order of the additions shows in the
    /// last bits), with NaN, infinities, zeros of both signs and subnormals among them.
    fn draw(rng: &mut Rng) -> f64 {
        const ODD: [f64; 7] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 0.0, -0.0, 5e-324, -2.2e-308];
        let g = rng.gaussian();
        if g.abs() > 2.3 {
            ODD[(g.abs() * 1e6) as usize % ODD.len()]
        } else {
            g * 10f64.powi((rng.gaussian() * 4.0) as i32)
        }
    }

    /// Every size a copy is compiled for, both orders, the values of [`draw`]: the sized copies
    /// (with AVX on a CPU that has it) give the plain loop's bits.
    #[test]
    fn every_size_gives_the_plain_loops_bits() {
        let mut rng = Rng::new(30);
        let mut draw = || draw(&mut rng);
        for n in 1..=24 {
            for bias in [Bias::First, Bias::Last] {
                for _ in 0..20 {
                    let phi: Vec<f64> = (0..n * n).map(|_| draw()).collect();
                    let x: Vec<f64> = (0..n).map(|_| draw()).collect();
                    let gam: Vec<f64> = (0..n).map(|_| draw()).collect();
                    let u = draw();
                    let (mut want, mut got) = (vec![f64::NAN; n], vec![f64::NAN; n]);
                    affine_plain(&mut want, &phi, &x, &gam, u, bias);
                    affine(&mut got, &phi, &x, &gam, u, bias);
                    let all = |v: &[f64]| v.iter().copied().map(bits).collect::<Vec<_>>();
                    assert_eq!(all(&got), all(&want), "n = {n}, {bias:?}");
                }
            }
        }
    }

    /// The copy without AVX (what a CPU without it runs) gives the same bits as well, for
    /// every size, with NaN, infinities, zeros of both signs and subnormals among the values.
    #[test]
    fn the_copies_without_avx_give_the_plain_loops_bits() {
        fn check<const N: usize>(rng: &mut Rng) {
            let mut draw = || draw(rng);
            let phi: Vec<[f64; N]> = (0..N).map(|_| std::array::from_fn(|_| draw())).collect();
            let (x, gam, u): ([f64; N], [f64; N], f64) =
                (std::array::from_fn(|_| draw()), std::array::from_fn(|_| draw()), draw());
            let phi: &[[f64; N]; N] = phi.as_slice().try_into().expect("N columns");
            let flat: Vec<f64> = phi.iter().flatten().copied().collect();
            for (first, bias) in [(true, Bias::First), (false, Bias::Last)] {
                let (mut want, mut got) = ([f64::NAN; N], [f64::NAN; N]);
                affine_plain(&mut want, &flat, &x, &gam, u, bias);
                if first {
                    affine_n::<N, true>(&mut got, phi, &x, &gam, u);
                } else {
                    affine_n::<N, false>(&mut got, phi, &x, &gam, u);
                }
                assert_eq!(got.map(bits), want.map(bits), "n = {N}, {bias:?}");
            }
        }
        macro_rules! every {
            ($rng:ident, $($n:literal)*) => { $(check::<$n>(&mut $rng);)* };
        }
        let mut rng = Rng::new(31);
        for _ in 0..20 {
            every!(rng, 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24);
        }
    }

    /// The two orders really differ (else the test above could not tell them apart): a term
    /// lost to rounding in one order is kept in the other.
    #[test]
    fn the_two_orders_differ_in_the_last_bits() {
        // Row 0 of [[1, 1], [0, 0]] (column-major) with x = (1e16, 1), gam u = -1e16:
        // first, (-1e16 + 1e16) + 1 = 1; last, (1e16 + 1) - 1e16 = 0 (the 1 is lost).
        let (phi, x, gam) = ([1.0, 0.0, 1.0, 0.0], [1e16, 1.0], [-1e16, 0.0]);
        let (mut first, mut last) = ([0.0; 2], [0.0; 2]);
        affine(&mut first, &phi, &x, &gam, 1.0, Bias::First);
        affine(&mut last, &phi, &x, &gam, 1.0, Bias::Last);
        assert_eq!((first[0], last[0]), (1.0, 0.0));
    }
}
