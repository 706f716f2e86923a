//! `exp(x)` for `x ∈ [−64, 0]` from plain IEEE `+ − ×` and integer bit operations, so a loop of
//! them vectorises (libm's `exp` is a scalar call, and four of them per pixel were 40 % of the
//! splat's time).
//!
//! The result is the same on every instruction set: only `+`, `−`, `×` and integer shifts are
//! used, Rust never contracts them into FMAs, and each vector lane performs exactly the scalar
//! operations (see `simd.rs`). Accuracy is within 2 ulp of the correctly rounded `exp` on the
//! whole domain (tested against `f64::exp`).
//!
//! Method (Cody–Waite): `x = k·ln 2 + r` with `k = round(x / ln 2)` and `|r| ≤ ln 2 / 2`,
//! `exp(x) = 2^k · exp(r)`, `exp(r)` by its Taylor polynomial of degree 13 (truncation error
//! `0.347¹⁴/14! < 4·10⁻¹⁸`, far below an ulp), `2^k` built from its exponent bits.

/// `1.5 · 2⁵²`: adding it to `|t| < 2⁵¹` rounds `t` to the nearest integer (ties to even) and
/// leaves that integer in the low mantissa bits.
pub(crate) const ROUND_MAGIC: f64 = 6_755_399_441_055_744.0;

/// `ln 2` split so that `k · LN2_HI` is exact for `|k| < 2²¹` (fdlibm's constants: the low 21
/// bits of `LN2_HI` are zero, so its significand has 32 bits and `k`'s 21 more fit in 53) and `LN2_HI + LN2_LO = ln 2` to about 2⁻⁸⁵. Given by their bits
/// (`0x1.62e42fee00000p-1`, `0x1.a39ef35793c76p-33`): the decimals below are their shortest
/// round-trip forms, and a test checks the bits.
const LN2_HI: f64 = 0.693_147_180_369_123_8;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;

/// `1/n!` for `n = 13, 12, …, 0` (Horner order). `1/n!` is formed by successive division, each
/// step correctly rounded; a coefficient's relative error of a few ulp is multiplied by
/// `|r|ⁿ/n!`, so it does not reach the result's last bit for `n ≥ 3` (`n ≤ 2` are exact).
const TAYLOR: [f64; 14] = {
    let mut inv_fact = [1.0f64; 14];
    let mut n = 1;
    while n < 14 {
        inv_fact[n] = inv_fact[n - 1] / n as f64;
        n += 1;
    }
    let mut rev = [0.0f64; 14];
    let mut i = 0;
    while i < 14 {
        rev[i] = inv_fact[13 - i];
        i += 1;
    }
    rev
};

/// Smallest argument of [`exp_nonpositive`].
pub(crate) const EXP_MIN_ARG: f64 = -64.0;

/// `exp(x)` for `x ∈ [EXP_MIN_ARG, 0]` (NaN gives NaN). Outside that domain the value is
/// unspecified (callers keep their arguments inside it; checked in debug builds).
#[inline(always)]
pub(crate) fn exp_nonpositive(x: f64) -> f64 {
    debug_assert!(x.is_nan() || (EXP_MIN_ARG..=0.0).contains(&x), "exp_nonpositive({x}) outside [-64, 0]");
    let t = x * std::f64::consts::LOG2_E + ROUND_MAGIC;
    let k = t - ROUND_MAGIC; // round(x · log₂e), an exact integer in [−93, 0]
    let r = (x - k * LN2_HI) - k * LN2_LO;
    let mut p = TAYLOR[0];
    for &c in &TAYLOR[1..] {
        p = p * r + c;
    }
    // `t`'s bits are ROUND_MAGIC's plus k (ulp 1 in [2⁵², 2⁵³)); 2^k has biased exponent k + 1023.
    let k_int = (t.to_bits() as i64).wrapping_sub(ROUND_MAGIC.to_bits() as i64);
    let two_k = f64::from_bits((k_int.wrapping_add(1023) as u64).wrapping_shl(52));
    p * two_k
}

/// [`exp_nonpositive`] of every element, in place (a branch-free loop: it vectorises).
#[inline(always)]
pub(crate) fn exp_nonpositive_in_place(xs: &mut [f64]) {
    for x in xs.iter_mut() {
        *x = exp_nonpositive(*x);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in ulp between two positive finite doubles (their bit patterns are ordered).
    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    /// Within 2 ulp of libm's `exp` (itself within 1 ulp of the true value, glibc's documented
    /// bound is < 1 ulp) over a dense grid of the domain, the integers (where `r = 0`), the
    /// reduction boundaries `(k + ½)·ln 2` and the splat's own arguments (−d²/2, d ≤ √2).
    #[test]
    fn matches_libm_within_two_ulp() {
        let mut xs: Vec<f64> = (0..=2_000_000).map(|i| EXP_MIN_ARG * i as f64 / 2_000_000.0).collect();
        xs.extend((0..=64).map(|k| -(k as f64)));
        xs.extend((0..93).flat_map(|k| {
            let b = -(k as f64 + 0.5) * std::f64::consts::LN_2;
            [b, f64::from_bits(b.to_bits() - 1), f64::from_bits(b.to_bits() + 1)]
        }));
        xs.extend((0..10_000).map(|i| -(i as f64 / 10_000.0 * 2.0) / 2.0));
        let mut worst = 0;
        for &x in xs.iter().filter(|x| (EXP_MIN_ARG..=0.0).contains(*x)) {
            worst = worst.max(ulps(exp_nonpositive(x), x.exp()));
        }
        assert!(worst <= 2, "worst error {worst} ulp");
    }

    #[test]
    fn reduction_constants_are_fdlibms() {
        assert_eq!(LN2_HI.to_bits(), 0x3fe6_2e42_fee0_0000);
        assert_eq!(LN2_LO.to_bits(), 0x3dea_39ef_3579_3c76);
        assert_eq!(LN2_HI.to_bits() & 0x1f_ffff, 0, "k · LN2_HI must be exact");
    }

    /// The values the splat's tests spell out: a tap at distance 0 weighs exactly 1.
    #[test]
    fn exact_at_zero_and_nan_propagates() {
        assert_eq!(exp_nonpositive(0.0).to_bits(), 1.0f64.to_bits());
        assert_eq!(exp_nonpositive(-0.0).to_bits(), 1.0f64.to_bits());
        assert!(exp_nonpositive(f64::NAN).is_nan());
    }

    /// The slice version is the scalar one, lane for lane (also through the AVX2 copy).
    #[test]
    fn slice_version_is_the_scalar_version_bit_for_bit() {
        crate::simd::with_avx2! {
            fn exp_avx2 => exp_nonpositive_in_place(xs: &mut [f64]);
        }
        let xs: Vec<f64> = (0..4099).map(|i| -(i as f64 * 0.015_625_3) % 64.0).collect();
        let mut a = xs.clone();
        let mut b = xs.clone();
        exp_nonpositive_in_place(&mut a);
        exp_avx2(&mut b);
        for ((x, a), b) in xs.iter().zip(&a).zip(&b) {
            assert_eq!(a.to_bits(), exp_nonpositive(*x).to_bits());
            assert_eq!(a.to_bits(), b.to_bits());
        }
    }
}
