//! Lemma 2 (model §6): the Hurwitz test for a monic complex quadratic, and its closed-form roots.
//!
//! z² + (a1 + i·b1)z + (a2 + i·b2) has both roots in the open left half-plane iff
//! m1 = a1 > 0 and m2 = a1²·a2 + a1·b1·b2 − b2² > 0.

use nalgebra::Complex;
use serde::{Deserialize, Serialize};

/// A complex number as plain serialisable data.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Cplx {
    /// Real part.
    pub re: f64,
    /// Imaginary part.
    pub im: f64,
}

impl From<Complex<f64>> for Cplx {
    fn from(z: Complex<f64>) -> Self {
        Self { re: z.re, im: z.im }
    }
}

impl From<Cplx> for Complex<f64> {
    fn from(z: Cplx) -> Self {
        Complex::new(z.re, z.im)
    }
}

/// Lemma 2's two margins (m1, m2) for z² + (a1 + i·b1)z + (a2 + i·b2):
/// m1 = a1 and m2 = a1²·a2 + a1·b1·b2 − b2². The quadratic is Hurwitz iff both are > 0.
pub fn hurwitz_margins(a1: f64, b1: f64, a2: f64, b2: f64) -> (f64, f64) {
    (a1, a1 * a1 * a2 + a1 * b1 * b2 - b2 * b2)
}

/// Lemma 2's verdict: both margins strictly positive.
pub fn is_hurwitz(a1: f64, b1: f64, a2: f64, b2: f64) -> bool {
    let (m1, m2) = hurwitz_margins(a1, b1, a2, b2);
    m1 > 0.0 && m2 > 0.0
}

/// Both roots of z² + p·z + q (complex p, q) by the quadratic formula, in the cancellation-free
/// form z1 = −(p + s)/2 with s = ±√(p² − 4q) chosen so that |p + s| is largest, z2 = q / z1.
/// The roots are ordered by decreasing real part.
pub fn quadratic_roots(p: Complex<f64>, q: Complex<f64>) -> [Complex<f64>; 2] {
    let sq = (p * p - q * 4.0).sqrt();
    let s = if (p.conj() * sq).re >= 0.0 { sq } else { -sq };
    let big = -(p + s) * 0.5;
    let (z1, z2) = if big.norm() == 0.0 {
        // p + s = 0 only when p = 0 and p² = 4q, i.e. q = 0: a double root at 0.
        (Complex::new(0.0, 0.0), Complex::new(0.0, 0.0))
    } else {
        (big, q / big)
    };
    if z1.re >= z2.re {
        [z1, z2]
    } else {
        [z2, z1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix2;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn roots_satisfy_the_polynomial_and_vieta() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..2000 {
            let p = Complex::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
            let q = Complex::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
            let [z1, z2] = quadratic_roots(p, q);
            let scale = 1.0 + p.norm() + q.norm();
            for z in [z1, z2] {
                let r = z * z + p * z + q;
                assert!(r.norm() <= 1e-12 * scale * (1.0 + z.norm_sqr()), "residual {r} for p={p} q={q}");
            }
            assert!((z1 + z2 + p).norm() <= 1e-12 * scale);
            assert!((z1 * z2 - q).norm() <= 1e-11 * scale * scale);
        }
        // Degenerate cases.
        let z = quadratic_roots(Complex::new(0.0, 0.0), Complex::new(0.0, 0.0));
        assert_eq!(z, [Complex::new(0.0, 0.0); 2]);
        let z = quadratic_roots(Complex::new(2.0, 0.0), Complex::new(1.0, 0.0));
        assert!((z[0] + 1.0).norm() < 1e-12 && (z[1] + 1.0).norm() < 1e-12);
    }

    /// Roots from an independent route: the eigenvalues (complex Schur form) of the companion
    /// matrix [[0, 1], [−q, −p]].
    fn companion_roots(p: Complex<f64>, q: Complex<f64>) -> Vec<Complex<f64>> {
        let zero = Complex::new(0.0, 0.0);
        let one = Complex::new(1.0, 0.0);
        let m = Matrix2::new(zero, one, -q, -p);
        m.schur().eigenvalues().expect("complex Schur always gives eigenvalues").iter().copied().collect()
    }

    /// Lemma 2 in both directions against roots computed two independent ways, on random
    /// quadratics; instances whose slowest root has |Re z| < 1e-6 (the boundary) are skipped.
    #[test]
    fn lemma2_agrees_with_computed_roots_both_directions() {
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let (mut stable, mut unstable, mut skipped) = (0, 0, 0);
        for k in 0..20000 {
            // Mix wide and narrow ranges so both verdicts and near-real cases occur often.
            let w = if k % 2 == 0 { 3.0 } else { 0.5 };
            let a1 = rng.random_range(-w..3.0 * w);
            let b1 = if k % 5 == 0 { 0.0 } else { rng.random_range(-w..w) };
            let a2 = rng.random_range(-w..3.0 * w);
            let b2 = if k % 7 == 0 { 0.0 } else { rng.random_range(-w..w) };
            let p = Complex::new(a1, b1);
            let q = Complex::new(a2, b2);
            let roots = quadratic_roots(p, q);
            let max_re = roots[0].re.max(roots[1].re);
            let comp = companion_roots(p, q);
            let comp_max = comp.iter().map(|z| z.re).fold(f64::NEG_INFINITY, f64::max);
            assert!((comp_max - max_re).abs() < 1e-7 * (1.0 + max_re.abs()), "{comp:?} vs {roots:?}");
            if max_re.abs() < 1e-6 {
                skipped += 1;
                continue;
            }
            let lemma = is_hurwitz(a1, b1, a2, b2);
            assert_eq!(lemma, max_re < 0.0, "a1={a1} b1={b1} a2={a2} b2={b2} roots={roots:?}");
            if lemma {
                stable += 1;
            } else {
                unstable += 1;
            }
        }
        assert!(stable > 3000 && unstable > 3000, "stable {stable} unstable {unstable} skipped {skipped}");
        assert!(skipped < 200);
    }

    /// Real coefficients reduce to the Routh–Hurwitz rule a1 > 0, a2 > 0.
    #[test]
    fn real_case_is_routh_hurwitz() {
        for &(a1, a2, expected) in &[(1.0, 1.0, true), (1.0, -1.0, false), (-1.0, 1.0, false), (0.1, 5.0, true)] {
            assert_eq!(is_hurwitz(a1, 0.0, a2, 0.0), expected);
        }
        assert_eq!(hurwitz_margins(2.0, 0.5, 1.0, 0.25), (2.0, 4.0 + 0.25 - 0.0625));
    }
}
