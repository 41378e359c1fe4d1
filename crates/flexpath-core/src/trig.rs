//! Sine and cosine of the seven joint angles at once, for the forward kinematics.
//!
//! libm evaluates `sin` and `cos` one value at a time (about 0.09 us for the seven pairs
//! here); the forward kinematics needs all seven pairs, and they can be evaluated together:
//! the same range reduction and the same polynomials for every lane, written as loops over
//! fixed-size arrays that the compiler turns into SIMD.
//!
//! Method: `x = k pi/2 + r` with `k = round(2x / pi)` and `r` from a two-part (Cody-Waite)
//! `pi/2`, exact to about 1e-20 rad for `|x| < 1e5`; `sin r` and `cos r` by minimax polynomials
//! in `r^2` on `|r| <= pi/4` (degree 13 and 14, the classic kernel coefficients), in Horner form;
//! then the quadrant `k mod 4` picks and signs them. The results agree with libm to a few ulp
//! (tested against `f64::sin_cos` over the joint ranges and beyond). Angles with `|x| >= 1e5`
//! or non-finite ones fall back to libm.

// The constants are written with the digits they are published with (each parses to the
// nearest double, which is the value meant).
#![allow(clippy::excessive_precision)]

/// `pi/2`, its first 33 bits (so `k * PIO2_HI` is exact for `|k| < 2^20`).
const PIO2_HI: f64 = 1.570_796_326_734_125_614_17;
/// `pi/2 - PIO2_HI`.
const PIO2_LO: f64 = 6.077_100_506_506_192_249_32e-11;
/// `2 / pi`.
const TWO_OVER_PI: f64 = std::f64::consts::FRAC_2_PI;

/// Minimax coefficients of `(sin r - r) / r^3` in `z = r^2` on `|r| <= pi/4` (the classic
/// ones of fdlibm's kernel, error below one ulp).
const SIN: [f64; 6] = [
    -1.666_666_666_666_663_243_48e-1,
    8.333_333_333_322_489_461_24e-3,
    -1.984_126_982_985_794_931_34e-4,
    2.755_731_370_707_006_767_89e-6,
    -2.505_076_025_340_686_341_95e-8,
    1.589_690_995_211_550_102_21e-10,
];

/// Minimax coefficients of `(cos r - 1 + r^2/2) / r^4` in `z = r^2` on `|r| <= pi/4`.
const COS: [f64; 6] = [
    4.166_666_666_666_660_190_37e-2,
    -1.388_888_888_887_410_957_49e-3,
    2.480_158_728_947_672_941_78e-5,
    -2.755_731_435_139_066_330_35e-7,
    2.087_572_321_298_174_827_90e-9,
    -1.135_964_755_778_819_482_65e-11,
];

/// Largest `|x|` the reduction handles (beyond it, libm).
const REDUCE_MAX: f64 = 1e5;

/// `(sin x_i, cos x_i)` of seven angles (radians).
#[inline]
pub fn sin_cos_7(x: &[f64; 7]) -> ([f64; 7], [f64; 7]) {
    let mut v = [0.0f64; 8];
    v[..7].copy_from_slice(x);
    if !v.iter().all(|a| a.abs() < REDUCE_MAX) {
        // Rare (NaN, infinities, huge angles): libm, lane by lane.
        let mut s = [0.0; 7];
        let mut c = [0.0; 7];
        for i in 0..7 {
            (s[i], c[i]) = x[i].sin_cos();
        }
        return (s, c);
    }
    let (s, c) = sin_cos_8(&v);
    let mut so = [0.0; 7];
    let mut co = [0.0; 7];
    so.copy_from_slice(&s[..7]);
    co.copy_from_slice(&c[..7]);
    (so, co)
}

/// Eight lanes of finite angles with `|x| < REDUCE_MAX`.
#[inline(always)]
fn sin_cos_8(x: &[f64; 8]) -> ([f64; 8], [f64; 8]) {
    let mut k = [0.0f64; 8];
    let mut r = [0.0f64; 8];
    for i in 0..8 {
        k[i] = (x[i] * TWO_OVER_PI).round();
        r[i] = (x[i] - k[i] * PIO2_HI) - k[i] * PIO2_LO;
    }
    let mut sr = [0.0f64; 8];
    let mut cr = [0.0f64; 8];
    for i in 0..8 {
        let z = r[i] * r[i];
        let ps = SIN[0] + z * (SIN[1] + z * (SIN[2] + z * (SIN[3] + z * (SIN[4] + z * SIN[5]))));
        sr[i] = r[i] + r[i] * z * ps;
        let pc = COS[0] + z * (COS[1] + z * (COS[2] + z * (COS[3] + z * (COS[4] + z * COS[5]))));
        cr[i] = (1.0 - 0.5 * z) + z * z * pc;
    }
    let mut s = [0.0f64; 8];
    let mut c = [0.0f64; 8];
    for i in 0..8 {
        // Quadrant k mod 4: 0 (s, c), 1 (c, -s), 2 (-s, -c), 3 (-c, s); as arithmetic on
        // the lanes (no branches, so that the loop stays vectorized).
        let q = (k[i] as i32) & 3;
        let odd = f64::from(q & 1);
        let a = odd * cr[i] + (1.0 - odd) * sr[i];
        let b = odd * sr[i] + (1.0 - odd) * cr[i];
        let sign_s = 1.0 - f64::from(q & 2);
        let sign_c = 1.0 - f64::from((q + 1) & 2);
        s[i] = sign_s * a;
        c[i] = sign_c * b;
    }
    (s, c)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> f64 {
        (a - b).abs() / f64::EPSILON
    }

    #[test]
    fn agrees_with_libm_to_a_few_ulp_of_one() {
        let mut worst = 0.0f64;
        let mut x = [0.0; 7];
        // Every quadrant boundary, the joint ranges and beyond, and tiny angles.
        let mut values: Vec<f64> = (-40_000..=40_000).map(|i| f64::from(i) * 2.5e-4).collect();
        values.extend((0..=64).map(|k| f64::from(k - 32) * std::f64::consts::FRAC_PI_4));
        values.extend([1e-300, -1e-300, 0.0, -0.0, 1e-8, 12345.678, -99_999.0]);
        for chunk in values.chunks(7) {
            x[..chunk.len()].copy_from_slice(chunk);
            let (s, c) = sin_cos_7(&x);
            for i in 0..7 {
                let (ls, lc) = x[i].sin_cos();
                // Absolute error in units of 1 (the FK multiplies by lengths below 1 m).
                worst = worst.max(ulps(s[i], ls)).max(ulps(c[i], lc));
            }
        }
        assert!(worst <= 4.0, "worst {worst} ulp of 1");
        let (s, c) = sin_cos_7(&[f64::NAN, f64::INFINITY, 1e6, 0.5, 0.0, 0.0, 0.0]);
        assert!(s[0].is_nan() && c[1].is_nan());
        assert_eq!((s[2], c[2]), 1e6f64.sin_cos());
        assert_eq!(s[3], 0.5f64.sin_cos().0);
    }
}
