//! Sine and cosine of the seven joint angles at once, for the forward kinematics; `atan2` of
//! eight pairs at once, for the locked-joint IK.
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
//!
//! [`atan2_8`]: `z = min(|x|, |y|) / max(|x|, |y|)` in `[0, 1]`; `atan z` by fdlibm's method
//! (`z` below 7/16 as it is, below 11/16 as `atan(1/2) + atan((2z - 1) / (2 + z))`, else as
//! `pi/4 + atan((z - 1) / (z + 1))`, with `atan t` by its 11-term minimax polynomial on
//! `|t| <= 7/16` and the two-part constants), then the octant: `pi/2 - r` where `|y| > |x|`,
//! `pi - r` where `x < 0`, the sign of `y`. Every lane takes the same operations (selects, no
//! branches), so the loops vectorize (four lanes wide where the CPU has AVX, chosen at run
//! time). Within 2 ulp of `pi` of libm (tested); a lane with a
//! non-finite value or `x = y = 0` sends the eight to libm.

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

/// fdlibm's `atan` kernel: the minimax coefficients of `(t - atan t) / t^3` in `t^2` on
/// `|t| <= 7/16`.
const ATAN: [f64; 11] = [
    3.333_333_333_333_293_180_27e-1,
    -1.999_999_999_987_648_324_76e-1,
    1.428_571_427_250_346_637_11e-1,
    -1.111_111_040_546_235_578_80e-1,
    9.090_887_133_436_506_561_96e-2,
    -7.691_876_205_044_829_994_95e-2,
    6.661_073_137_387_531_206_69e-2,
    -5.833_570_133_790_573_486_45e-2,
    4.976_877_994_615_932_360_17e-2,
    -3.653_157_274_421_691_552_70e-2,
    1.628_582_011_536_578_236_23e-2,
];
/// `atan(1/2)`, `atan(1) = pi/4`, `pi/2` and `pi` in two parts each: the nearest double and
/// what it is short of the value.
const ATAN_HALF: (f64, f64) = (
    4.636_476_090_008_060_935_15e-1,
    2.269_877_745_296_168_709_24e-17,
);
const ATAN_ONE: (f64, f64) = (
    std::f64::consts::FRAC_PI_4,
    3.061_616_997_868_383_017_93e-17,
);
const PIO2: (f64, f64) = (
    std::f64::consts::FRAC_PI_2,
    6.123_233_995_736_766_035_87e-17,
);
const PI: (f64, f64) = (std::f64::consts::PI, 1.224_646_799_147_353_207_2e-16);

/// `atan2(y_i, x_i)` of eight pairs (radians, in `[-pi, pi]`), as `f64::atan2` to within 2
/// ulp of `pi` (see the module docs).
///
/// On an x86-64 CPU with AVX the same operations run four lanes wide (about twice as fast
/// here); neither path fuses a multiply with an add, so both give the same bits.
#[inline]
pub fn atan2_8(y: &[f64; 8], x: &[f64; 8]) -> [f64; 8] {
    let mut bad = false;
    for i in 0..8 {
        // Not finite (an exponent of all ones), or both zero.
        let (by, bx) = (y[i].to_bits() << 1, x[i].to_bits() << 1);
        bad |= by >= 0xffe0_0000_0000_0000 || bx >= 0xffe0_0000_0000_0000 || (by | bx) == 0;
    }
    if bad {
        return std::array::from_fn(|i| y[i].atan2(x[i]));
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx") {
            return atan2_8_avx(y, x);
        }
    }
    atan2_8_lanes(y, x)
}

/// [`atan2_8_lanes`] compiled for AVX.
#[cfg(target_arch = "x86_64")]
#[allow(unsafe_code)]
#[inline]
fn atan2_8_avx(y: &[f64; 8], x: &[f64; 8]) -> [f64; 8] {
    #[target_feature(enable = "avx")]
    unsafe fn wide(y: &[f64; 8], x: &[f64; 8]) -> [f64; 8] {
        atan2_8_lanes(y, x)
    }
    // SAFETY: only called after `is_x86_feature_detected!("avx")`; `wide` only does arithmetic
    // on its arguments.
    unsafe { wide(y, x) }
}

/// The lanes of [`atan2_8`], for finite pairs that are not both zero.
#[inline(always)]
fn atan2_8_lanes(y: &[f64; 8], x: &[f64; 8]) -> [f64; 8] {
    let mut out = [0.0f64; 8];
    for i in 0..8 {
        let (ax, ay) = (x[i].abs(), y[i].abs());
        let (num, den) = (ax.min(ay), ax.max(ay));
        // The interval of z = num / den as 0/1 lanes: t = (a z - b) / (c + d z) (one
        // division: the numerator and denominator scaled by den; both differences are exact),
        // and atan z = hi + lo + atan t. Near a boundary either interval's t is in range.
        let high = f64::from(u8::from(num >= 0.6875 * den));
        let mid = f64::from(u8::from(num >= 0.4375 * den)) - high;
        let t = ((1.0 + mid) * num - (high + mid) * den) / ((1.0 + mid) * den + (high + mid) * num);
        let hi = high * ATAN_ONE.0 + mid * ATAN_HALF.0;
        let lo = high * ATAN_ONE.1 + mid * ATAN_HALF.1;
        let t2 = t * t;
        let t4 = t2 * t2;
        let s1 = t2
            * (ATAN[0]
                + t4 * (ATAN[2]
                    + t4 * (ATAN[4] + t4 * (ATAN[6] + t4 * (ATAN[8] + t4 * ATAN[10])))));
        let s2 = t4 * (ATAN[1] + t4 * (ATAN[3] + t4 * (ATAN[5] + t4 * (ATAN[7] + t4 * ATAN[9]))));
        let r = hi - ((t * (s1 + s2) - lo) - t);
        let r = if ay > ax { (PIO2.0 - r) + PIO2.1 } else { r };
        let r = if x[i] < 0.0 { (PI.0 - r) + PI.1 } else { r };
        out[i] = r.copysign(y[i]);
    }
    out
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
    #[test]
    fn atan2_agrees_with_libm_to_two_ulp_of_pi() {
        let mut pairs: Vec<(f64, f64)> = Vec::new();
        // Unit pairs around the circle (every interval boundary of the reduction among them),
        // pairs of other lengths, the axes, tiny and huge components, signed zeros.
        for i in 0..20_000 {
            let a = -std::f64::consts::PI + f64::from(i) * (std::f64::consts::TAU / 20_000.0);
            let (s, c) = a.sin_cos();
            pairs.push((s, c));
            pairs.push((3.7 * s, 3.7 * c));
        }
        for z in [0.4375, 0.6875, 1.0, 0.437_499_999_999, 0.687_500_000_001] {
            for (sy, sx) in [(1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)] {
                pairs.push((sy * z, sx));
                pairs.push((sy, sx * z));
            }
        }
        pairs.extend([
            (0.0, 1.0),
            (-0.0, 1.0),
            (0.0, -1.0),
            (-0.0, -1.0),
            (1.0, 0.0),
            (-1.0, -0.0),
            (1e-300, 1.0),
            (1.0, 1e-300),
            (1e300, -1e-300),
            (-1e-20, -1.0),
        ]);
        let mut worst = 0.0f64;
        for chunk in pairs.chunks(8) {
            let mut y = [0.0; 8];
            let mut x = [1.0; 8];
            for (k, &(a, b)) in chunk.iter().enumerate() {
                (y[k], x[k]) = (a, b);
            }
            let got = atan2_8(&y, &x);
            // The AVX path and the plain one give the same bits.
            assert_eq!(
                got.map(f64::to_bits),
                atan2_8_lanes(&y, &x).map(f64::to_bits)
            );
            for k in 0..8 {
                let want = y[k].atan2(x[k]);
                assert_eq!(
                    got[k].is_sign_negative(),
                    want.is_sign_negative(),
                    "{y:?} {x:?}"
                );
                worst = worst.max((got[k] - want).abs() / (std::f64::consts::PI * f64::EPSILON));
            }
        }
        assert!(worst <= 2.0, "worst {worst} ulp of pi");
        // Lanes libm must take: both zero, NaN, infinities (the others in the same call too).
        let y = [0.0, f64::NAN, f64::INFINITY, 1.0, -0.0, 0.5, 1.0, 2.0];
        let x = [
            -0.0,
            1.0,
            f64::INFINITY,
            f64::NEG_INFINITY,
            -0.0,
            0.5,
            0.0,
            -3.0,
        ];
        let got = atan2_8(&y, &x);
        for k in 0..8 {
            let want = y[k].atan2(x[k]);
            assert!(
                got[k] == want || (got[k].is_nan() && want.is_nan()),
                "{k}: {got:?}"
            );
        }
    }
}
