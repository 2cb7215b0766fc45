//! Vectorizable f32 kernels for the field evaluator: ELU and sine/cosine, written so that the
//! compiler turns each loop into SIMD code (multiversioned for AVX2/AVX-512/NEON). Written
//! here: no maintained crate offers vectorizable f32 exp and sin_cos over slices (libm's are a
//! call per element, and `wide`'s types are chosen at compile time, which is SSE2 for a
//! portable build).

/// ELU(z + bias) in place with a branch-free exponential that vectorizes (libm's `expm1f` is
/// a call per element and took most of the evaluation time): the textbook range reduction
/// e^x = 2^n e^r, |r| ≤ ln2/2, with a degree-6 Taylor polynomial for e^r (relative error
/// < 2e-7 on r's range, near f32's 6e-8 rounding) in Estrin's form (a dependency chain of 3
/// multiply-adds, not 6), for x ≥ −87 (below, e^x − 1 = −1 in f32). n is rounded by adding 1.5 · 2^23, which leaves
/// it in the low mantissa bits, and 2^n is built from those bits with integer lane operations
/// (Rust's saturating `as i32` had compiled to eight scalar conversions per vector). The
/// result is max(z, 0) + (e^min(z, 0) − 1), with no select: `if z > 0 { z } else { e }` had
/// compiled to a masked store, microcoded on AMD cores and most of this function's time.
/// `mul_add` is one instruction on the targets listed; elsewhere it is a correct libm call.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
pub fn elu(z: &mut [f32], bias: f32) {
    // 1.5 · 2^23: t = y + SHIFTER has ulp 1 for |y| < 2^22, so t − SHIFTER = round(y).
    const SHIFTER: f32 = 12_582_912.0;
    for v in z.iter_mut() {
        let z = *v + bias;
        // clamp keeps a NaN a NaN, which the evaluator then reports.
        let x = z.clamp(-87.0, 0.0);
        let t = x.mul_add(std::f32::consts::LOG2_E, SHIFTER);
        let n = t - SHIFTER;
        let r = n.mul_add(-std::f32::consts::LN_2, x);
        // 1 + r + r²(1/2 + r/6) + r⁴(1/24 + r/120 + r²/720)
        let r2 = r * r;
        let low = r2.mul_add(r.mul_add(1.0 / 6.0, 0.5), r + 1.0);
        let high = r2.mul_add(1.0 / 720.0, r.mul_add(1.0 / 120.0, 1.0 / 24.0));
        let p = (r2 * r2).mul_add(high, low);
        // n ∈ [−126, 0] as a two's-complement integer, then the biased exponent n + 127 ≥ 1.
        let k = t.to_bits().wrapping_sub(SHIFTER.to_bits());
        let scale = f32::from_bits(k.wrapping_add(127) << 23);
        // e^x − 1 is exactly 0 for x = 0 (p = 1, scale = 1), so positive z pass unchanged.
        *v = z.max(0.0) + p.mul_add(scale, -1.0);
    }
}

/// sin(a) and cos(a) in f32 for f64 arguments a (any size): the reduction a = n·π/2 + r,
/// |r| ≤ π/4, in f64 (to ~1e-16 for |a| < 1e6, where an f32 reduction would lose digits
/// for |a| of tens), then Cephes' minimax polynomials for sinf/cosf on r (~1 ulp) and the
/// quadrant n mod 4 applied with bit operations on the results. Accuracy ~1e-7 absolute: the
/// f32 rounding of the result itself.
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512vl+fma",
    "x86_64+avx2+fma",
    "aarch64+neon"
))]
pub fn sin_cos(args: &[f64], sin: &mut [f32], cos: &mut [f32]) {
    // 1.5 · 2^52: t = y + SHIFTER has ulp 1 for |y| < 2^51, so t − SHIFTER = round(y).
    const SHIFTER: f64 = 6_755_399_441_055_744.0;
    // π/2 as the f64 nearest it plus the remainder: with multiply-adds each product enters
    // exactly, before its one rounding.
    const PIO2_HI: f64 = std::f64::consts::FRAC_PI_2;
    const PIO2_LO: f64 = 6.123_233_995_736_766e-17;
    for ((&a, s), c) in args.iter().zip(sin.iter_mut()).zip(cos.iter_mut()) {
        let t = a.mul_add(std::f64::consts::FRAC_2_PI, SHIFTER);
        let n = t - SHIFTER;
        let r = n.mul_add(-PIO2_LO, n.mul_add(-PIO2_HI, a)) as f32;
        let q = t.to_bits() as u32;
        let r2 = r * r;
        let sr = (r2 * r).mul_add(
            r2.mul_add(r2.mul_add(-1.951_529_6e-4, 8.332_161e-3), -1.666_665_5e-1),
            r,
        );
        let cr = (r2 * r2).mul_add(
            r2.mul_add(r2.mul_add(2.443_315_7e-5, -1.388_731_6e-3), 4.166_664_6e-2),
            r2.mul_add(-0.5, 1.0),
        );
        // Quadrant q: (sin, cos) = (s, c), (c, −s), (−s, −c), (−c, s) for q = 0, 1, 2, 3.
        let swap = 0u32.wrapping_sub(q & 1);
        let (sb, cb) = (sr.to_bits(), cr.to_bits());
        let sin_bits = (cb & swap) | (sb & !swap);
        let cos_bits = (sb & swap) | (cb & !swap);
        *s = f32::from_bits(sin_bits ^ ((q & 2) << 30));
        *c = f32::from_bits(cos_bits ^ ((q.wrapping_add(1) & 2) << 30));
    }
}

#[cfg(test)]
mod tests {
    /// Against f64 `exp_m1` over z + bias ∈ [−99.75, 110.3], through the cut-off at −87.
    #[test]
    fn fast_elu_matches_expm1() {
        let mut worst: f64 = 0.0;
        // Pre-activations z with a bias b: the function sees z + b, rounded in f32.
        let bias = 0.25f32;
        let zs: Vec<f32> = (0..20_001).map(|i| -100.0 + i as f32 * 0.0105).collect();
        let mut ys = zs.clone();
        super::elu(&mut ys, bias);
        for (&z, &y) in zs.iter().zip(&ys) {
            let x = z + bias;
            let exact = if x > 0.0 {
                x as f64
            } else {
                (x as f64).exp_m1()
            };
            // Absolute error against f32 rounding of values in [−1, 0] (the cancellation in
            // e^x − 1 near 0 costs relative, not absolute, accuracy).
            worst = worst.max((y as f64 - exact).abs() / exact.abs().max(1.0));
        }
        eprintln!("fast ELU: worst error {worst:e}");
        assert!(worst < 3e-7, "fast ELU off by {worst:e}");
    }

    /// Against libm's f64 sin and cos, over arguments up to ±200 rad (the features' largest
    /// are tens) and around the quadrant boundaries.
    #[test]
    fn fast_sin_cos_matches_libm() {
        let mut args: Vec<f64> = (0..40_001).map(|i| -200.0 + i as f64 * 0.01).collect();
        for k in -20..=20 {
            let b = k as f64 * std::f64::consts::FRAC_PI_4;
            args.extend([b - 1e-9, b, b + 1e-9]);
        }
        let (mut s, mut c) = (vec![0f32; args.len()], vec![0f32; args.len()]);
        super::sin_cos(&args, &mut s, &mut c);
        let mut worst: f64 = 0.0;
        for ((&a, &s), &c) in args.iter().zip(&s).zip(&c) {
            worst = worst
                .max((s as f64 - a.sin()).abs())
                .max((c as f64 - a.cos()).abs());
        }
        eprintln!("fast sin_cos: worst error {worst:e}");
        assert!(worst < 1.5e-7, "fast sin_cos off by {worst:e}");
    }
}
