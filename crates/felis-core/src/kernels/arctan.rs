//! A branch-free arctan that vectorises, with the standard library's accuracy.
use super::*;

pub(super) const TAN_3PI_8: f64 = 2.414_213_562_373_095;
pub(super) const TAN_PI_8: f64 = 0.414_213_562_373_095_03;
/// pi/2 - (pi/2 rounded to f64): added back so the offsets lose no accuracy.
const PI_2_TAIL: f64 = 6.123_233_995_736_766e-17;
/// atan(t) = t + t z R(z), z = t^2, on |t| <= tan(pi/8): R's coefficients, lowest degree first,
/// from `tools/atan_coefficients.py` (weighted least squares in 50-digit arithmetic).
const ATAN_R: [f64; 11] = [
    -0.333_333_333_333_331_87,
    0.199_999_999_999_509_4,
    -0.142_857_142_799_591_3,
    0.111_111_107_726_676_18,
    -0.090_908_974_719_081_12,
    0.076_920_554_905_882_58,
    -0.066_630_538_141_615_33,
    0.058_475_455_697_872_096,
    -0.050_378_420_221_120_136,
    0.038_029_343_584_793_096,
    -0.017_870_555_997_701_647,
];

/// arctan with the accuracy of the standard library's (within 2 ulp) and no branches, so that a
/// loop over it vectorises. The argument is reduced by selects, not jumps, to |t| <= tan(pi/8),
/// where a polynomial suffices: one division per value (the reduction's), which is what bounds
/// the speed of this loop.
#[inline(always)]
pub fn atan_generic<M: MulAdd>(x: f64) -> f64 {
    let ax = x.abs();
    let big = ax > TAN_3PI_8;
    let mid = ax > TAN_PI_8;
    // atan(x) = pi/2 + atan(-1/x) for big x, pi/4 + atan((x-1)/(x+1)) for middling x.
    let num = if big {
        -1.0
    } else if mid {
        ax - 1.0
    } else {
        ax
    };
    let den = if big {
        ax
    } else if mid {
        ax + 1.0
    } else {
        1.0
    };
    let offset = if big {
        std::f64::consts::FRAC_PI_2
    } else if mid {
        std::f64::consts::FRAC_PI_4
    } else {
        0.0
    };
    // pi/2 - (pi/2 in f64), scaled to the offset: a multiply where a select costs two blends.
    let tail = offset * (PI_2_TAIL / std::f64::consts::FRAC_PI_2);
    let t = num / den;
    let z = t * t;
    // Estrin's scheme: a dependency chain of 4 multiply-adds instead of Horner's 10, so that
    // the out-of-order core overlaps many values (the loop is latency-bound otherwise).
    let c = &ATAN_R;
    let (z2, z4) = (z * z, (z * z) * (z * z));
    let q0 = M::madd(M::madd(c[3], z, c[2]), z2, M::madd(c[1], z, c[0]));
    let q1 = M::madd(M::madd(c[7], z, c[6]), z2, M::madd(c[5], z, c[4]));
    let q2 = M::madd(c[10], z2, M::madd(c[9], z, c[8]));
    let p = M::madd(M::madd(q2, z4, q1), z4, q0);
    let r = M::madd(t, z * p, t);
    (offset + (r + tail)).copysign(x)
}

#[inline(always)]
pub(super) fn atan_slice_generic<M: MulAdd>(z: &[f64], out: &mut [f64]) {
    for (o, &v) in out.iter_mut().zip(z) {
        *o = atan_generic::<M>(v);
    }
}

dispatched! {
    /// `out[i] = atan(z[i])`.
    pub fn atan_slice(z: &[f64], out: &mut [f64]) => atan_slice_generic
}
