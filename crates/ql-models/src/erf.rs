//! The exact (`erf`) GELU and its slope over a slice, bit for bit as through `libm::erff`, in a
//! form the compiler vectorises.
//!
//! `libm::erff` (FreeBSD's `s_erff.c`, with its `e_expf.c`) picks one of five rational
//! approximations by the size of `|x|` and branches on it, so a loop of it runs one element at
//! a time: a `perf` profile of `quadlink generate` put `erff`, `erfc2` and their `expf` at 12% of
//! all samples, more than the decoder's matrix products that feed them.
//!
//! Here every approximation is computed for every element and the one `erff` would take is
//! selected, with the same operations in the same order (IEEE `f32` arithmetic rounds the same
//! in a vector lane as in a scalar register, and Rust does not fuse a multiply and an add on its
//! own), so the loop has no branch and each value is `libm::erff`'s to the bit. The two
//! approximations that need `exp` call [`expf_branch_free`], `e_expf.c` in the same form for
//! the arguments they give it. Elements outside the range the branch-free form covers (|x| below
//! 2⁻²⁸, infinities and NaN) are passed to `libm::erff` afterwards.
//!
//! `libm::erff` stays the reference: [`crate::fused::gelu_value`] and
//! [`crate::fused::gelu_slope`] are GELU and its slope through it, the tests
//! below hold [`erff_into`] to it on every 1,021st `f32` and on every value near a branch of
//! either function, and `every_f32_matches_libm` (ignored by default: about two minutes of the
//! test build on two cores) on all 2³² of them, each compiled both for the baseline instructions
//! and for the widest this CPU has.

/// Elements per block of [`gelu_in_place`]: its scratch lives on the stack.
const BLOCK: usize = 64;

// `s_erff.c`'s constants, by their bits (the ones `libm`'s comments give beside its decimals).
const ERX: f32 = f32::from_bits(0x3f58560b); // 8.4506291151e-01
const PP0: f32 = f32::from_bits(0x3e0375d4); // 1.2837916613e-01
const PP1: f32 = f32::from_bits(0xbea66beb); // -3.2504209876e-01
const PP2: f32 = f32::from_bits(0xbce9528f); // -2.8481749818e-02
const PP3: f32 = f32::from_bits(0xbbbd1489); // -5.7702702470e-03
const PP4: f32 = f32::from_bits(0xb7c756b1); // -2.3763017452e-05
const QQ1: f32 = f32::from_bits(0x3ecbbbce); // 3.9791721106e-01
const QQ2: f32 = f32::from_bits(0x3d852a63); // 6.5022252500e-02
const QQ3: f32 = f32::from_bits(0x3ba68116); // 5.0813062117e-03
const QQ4: f32 = f32::from_bits(0x390aee49); // 1.3249473704e-04
const QQ5: f32 = f32::from_bits(0xb684e21a); // -3.9602282413e-06
const PA0: f32 = f32::from_bits(0xbb1acdc6); // -2.3621185683e-03
const PA1: f32 = f32::from_bits(0x3ed46805); // 4.1485610604e-01
const PA2: f32 = f32::from_bits(0xbebe9208); // -3.7220788002e-01
const PA3: f32 = f32::from_bits(0x3ea2fe54); // 3.1834661961e-01
const PA4: f32 = f32::from_bits(0xbde31cc2); // -1.1089469492e-01
const PA5: f32 = f32::from_bits(0x3d1151b3); // 3.5478305072e-02
const PA6: f32 = f32::from_bits(0xbb0df9c0); // -2.1663755178e-03
const QA1: f32 = f32::from_bits(0x3dd9f331); // 1.0642088205e-01
const QA2: f32 = f32::from_bits(0x3f0a5785); // 5.4039794207e-01
const QA3: f32 = f32::from_bits(0x3d931ae7); // 7.1828655899e-02
const QA4: f32 = f32::from_bits(0x3e013307); // 1.2617121637e-01
const QA5: f32 = f32::from_bits(0x3c5f6e13); // 1.3637083583e-02
const QA6: f32 = f32::from_bits(0x3c445aa3); // 1.1984500103e-02
const RA0: f32 = f32::from_bits(0xbc21a093); // -9.8649440333e-03
const RA1: f32 = f32::from_bits(0xbf31a0b7); // -6.9385856390e-01
const RA2: f32 = f32::from_bits(0xc128f022); // -1.0558626175e+01
const RA3: f32 = f32::from_bits(0xc2798057); // -6.2375331879e+01
const RA4: f32 = f32::from_bits(0xc322658c); // -1.6239666748e+02
const RA5: f32 = f32::from_bits(0xc3389ae7); // -1.8460508728e+02
const RA6: f32 = f32::from_bits(0xc2a2932b); // -8.1287437439e+01
const RA7: f32 = f32::from_bits(0xc11d077e); // -9.8143291473e+00
const SA1: f32 = f32::from_bits(0x419d35ce); // 1.9651271820e+01
const SA2: f32 = f32::from_bits(0x4309a863); // 1.3765776062e+02
const SA3: f32 = f32::from_bits(0x43d9486f); // 4.3456588745e+02
const SA4: f32 = f32::from_bits(0x442158c9); // 6.4538726807e+02
const SA5: f32 = f32::from_bits(0x43d6810b); // 4.2900814819e+02
const SA6: f32 = f32::from_bits(0x42d9451f); // 1.0863500214e+02
const SA7: f32 = f32::from_bits(0x40d23f7c); // 6.5702495575e+00
const SA8: f32 = f32::from_bits(0xbd777f97); // -6.0424413532e-02
const RB0: f32 = f32::from_bits(0xbc21a092); // -9.8649431020e-03
const RB1: f32 = f32::from_bits(0xbf4c9dd4); // -7.9928326607e-01
const RB2: f32 = f32::from_bits(0xc18e104b); // -1.7757955551e+01
const RB3: f32 = f32::from_bits(0xc320a2ea); // -1.6063638306e+02
const RB4: f32 = f32::from_bits(0xc41f6441); // -6.3756646729e+02
const RB5: f32 = f32::from_bits(0xc480230b); // -1.0250950928e+03
const RB6: f32 = f32::from_bits(0xc3f1c275); // -4.8351919556e+02
const SB1: f32 = f32::from_bits(0x41f2b459); // 3.0338060379e+01
const SB2: f32 = f32::from_bits(0x43a2e571); // 3.2579251099e+02
const SB3: f32 = f32::from_bits(0x44c01759); // 1.5367296143e+03
const SB4: f32 = f32::from_bits(0x4547fdbb); // 3.1998581543e+03
const SB5: f32 = f32::from_bits(0x451f90ce); // 2.5530502930e+03
const SB6: f32 = f32::from_bits(0x43ed43a7); // 4.7452853394e+02
const SB7: f32 = f32::from_bits(0xc1b38712); // -2.2440952301e+01

// `e_expf.c`'s.
const LN2_HI: f32 = f32::from_bits(0x3f317200); // 6.9314575195e-01
const LN2_LO: f32 = f32::from_bits(0x35bfbe8e); // 1.4286067653e-06
const INV_LN2: f32 = f32::from_bits(0x3fb8aa3b); // 1.4426950216e+00
const P1: f32 = f32::from_bits(0x3e2aaa8f); // 1.6666625440e-1
const P2: f32 = f32::from_bits(0xbb355215); // -2.7667332906e-3

/// The bits of `|x|` from which [`erff_branch_free`] gives `erff(x)`: 2⁻²⁸ up to, not
/// including, infinity. Below, `erff` avoids an underflow its own way; above are the infinities
/// and NaN.
const BRANCH_FREE: std::ops::Range<u32> = 0x3180_0000..0x7f80_0000;

/// `GELU(x) = ½ x (1 + erf(x/√2))` of every element, in place: each one
/// [`crate::fused::gelu_value`] to the bit.
#[inline(always)]
pub(crate) fn gelu_in_place(values: &mut [f32]) {
    with_erf(values, |_, block, erf| {
        for (x, &e) in block.iter_mut().zip(erf) {
            *x = 0.5 * *x * (1.0 + e);
        }
    });
}

/// `GELU′(x) · g` of every element, in place over `x` (the input of the forward pass) with the
/// incoming gradient `g`: each one `g · gelu_slope(x)` of `fused.rs` to the bit, the `erf` of
/// the slope's `Φ(x)` branch-free as in [`gelu_in_place`].
///
/// # Panics
/// If the slices' lengths differ (a programmer's error).
#[inline(always)]
pub(crate) fn gelu_grad_in_place(x: &mut [f32], g: &[f32]) {
    assert_eq!(x.len(), g.len(), "gelu_grad_in_place: one gradient per input");
    let inv_sqrt_2pi = 0.5 * std::f32::consts::FRAC_2_SQRT_PI * std::f32::consts::FRAC_1_SQRT_2;
    with_erf(x, |start, block, erf| {
        for ((x, &e), &g) in block.iter_mut().zip(erf).zip(&g[start..]) {
            let slope = 0.5 * (1.0 + e) + *x * inv_sqrt_2pi * crate::fused::exp_or_zero(-0.5 * *x * *x);
            *x = g * slope;
        }
    });
}

/// Calls `f(start, block, erf)` for each run of [`BLOCK`] elements of `values` from `start`,
/// with `erf[i] = erf(block[i] / √2)` ([`erff_into`]) computed before `f` may change `block`.
#[inline(always)]
fn with_erf(values: &mut [f32], mut f: impl FnMut(usize, &mut [f32], &[f32])) {
    let mut scaled = [0.0f32; BLOCK];
    let mut erf = [0.0f32; BLOCK];
    for (k, block) in values.chunks_mut(BLOCK).enumerate() {
        let n = block.len();
        for (s, &x) in scaled[..n].iter_mut().zip(block.iter()) {
            *s = x / std::f32::consts::SQRT_2;
        }
        erff_into(&scaled[..n], &mut erf[..n]);
        f(k * BLOCK, block, &erf[..n]);
    }
}

/// [`gelu_grad_in_place`] compiled for the widest vector instructions this CPU has.
pub(crate) fn gelu_grad_dispatched(x: &mut [f32], g: &[f32]) {
    struct GeluGrad<'a>(&'a mut [f32], &'a [f32]);
    impl pulp::WithSimd for GeluGrad<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _simd: S) {
            gelu_grad_in_place(self.0, self.1);
        }
    }
    pulp::Arch::new().dispatch(GeluGrad(x, g));
}

/// [`gelu_in_place`] compiled for the widest vector instructions this CPU has (`pulp`'s
/// dispatch; the host decoder instead calls [`gelu_in_place`] inside its own dispatched step).
pub(crate) fn gelu_dispatched(values: &mut [f32]) {
    struct Gelu<'a>(&'a mut [f32]);
    impl pulp::WithSimd for Gelu<'_> {
        type Output = ();
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _simd: S) {
            gelu_in_place(self.0);
        }
    }
    pulp::Arch::new().dispatch(Gelu(values));
}

/// `out[i] = libm::erff(x[i])`, bit for bit.
///
/// # Panics
/// If the slices' lengths differ (a programmer's error).
#[inline(always)]
pub(crate) fn erff_into(x: &[f32], out: &mut [f32]) {
    assert_eq!(x.len(), out.len(), "erff_into: one output per input");
    for (o, &x) in out.iter_mut().zip(x) {
        *o = erff_branch_free(x);
    }
    for (o, &x) in out.iter_mut().zip(x) {
        if !BRANCH_FREE.contains(&(x.to_bits() & 0x7fff_ffff)) {
            *o = libm::erff(x);
        }
    }
}

/// `libm::erff(x)` for `|x|` in [`BRANCH_FREE`], every approximation computed and the one
/// `erff` takes selected; outside that range the value is meaningless (and computed without a
/// panic).
#[inline(always)]
fn erff_branch_free(x: f32) -> f32 {
    let bits = x.to_bits();
    let ix = bits & 0x7fff_ffff;
    let negative = bits >> 31 != 0;
    let ax = f32::from_bits(ix);

    // |x| < 0.84375: erf itself.
    let z = x * x;
    let r = PP0 + z * (PP1 + z * (PP2 + z * (PP3 + z * PP4)));
    let s = 1.0 + z * (QQ1 + z * (QQ2 + z * (QQ3 + z * (QQ4 + z * QQ5))));
    let small = x + x * (r / s);

    // 0.84375 ≤ |x| < 1.25: `erfc1`.
    let s = ax - 1.0;
    let p = PA0 + s * (PA1 + s * (PA2 + s * (PA3 + s * (PA4 + s * (PA5 + s * PA6)))));
    let q = 1.0 + s * (QA1 + s * (QA2 + s * (QA3 + s * (QA4 + s * (QA5 + s * QA6)))));
    let erfc_near = 1.0 - ERX - p / q;

    // 1.25 ≤ |x| < 6: `erfc2`, with its two rational forms split at 1/0.35.
    let s = 1.0 / (ax * ax);
    let ra = RA0 + s * (RA1 + s * (RA2 + s * (RA3 + s * (RA4 + s * (RA5 + s * (RA6 + s * RA7))))));
    let sa = 1.0 + s * (SA1 + s * (SA2 + s * (SA3 + s * (SA4 + s * (SA5 + s * (SA6 + s * (SA7 + s * SA8)))))));
    let rb = RB0 + s * (RB1 + s * (RB2 + s * (RB3 + s * (RB4 + s * (RB5 + s * RB6)))));
    let sb = 1.0 + s * (SB1 + s * (SB2 + s * (SB3 + s * (SB4 + s * (SB5 + s * (SB6 + s * SB7))))));
    let (r, big_s) = if ix < 0x4036_db6d { (ra, sa) } else { (rb, sb) };
    let z = f32::from_bits(ix & 0xffff_e000);
    let erfc_far = expf_branch_free(-z * z - 0.5625) * expf_branch_free((z - ax) * (z + ax) + r / big_s) / ax;

    let erfc = if ix < 0x3fa0_0000 { erfc_near } else { erfc_far };
    // |x| ≥ 6: 1 − 2⁻¹²⁰, which rounds to 1.
    let y = if ix < 0x40c0_0000 { 1.0 - erfc } else { 1.0 - f32::from_bits(0x0380_0000) };
    let y = if negative { -y } else { y };
    if ix < 0x3f58_0000 { small } else { y }
}

/// `libm`'s `expf(x)` (`e_expf.c`) for `|x|` below 87.33 (where it neither overflows nor
/// returns a subnormal), with its three argument reductions computed as one and the
/// power-of-two scaling as the one multiplication `scalbnf` makes in that range.
#[inline(always)]
fn expf_branch_free(x: f32) -> f32 {
    let hx = x.to_bits();
    let negative = hx >> 31 != 0;
    let ahx = hx & 0x7fff_ffff;
    let k_far = (INV_LN2 * x + if negative { -0.5 } else { 0.5 }) as i32;
    let k_near = if negative { -1 } else { 1 };
    // |x| > 1.5 ln 2, > 0.5 ln 2, or neither (then `expf` takes hi = x, lo = 0, which is
    // what k = 0 gives below, and returns y unscaled, which the scaling by 2⁰ leaves).
    let k = if ahx > 0x3f85_1592 { k_far } else if ahx > 0x3eb1_7218 { k_near } else { 0 };
    let kf = k as f32;
    let hi = x - kf * LN2_HI;
    let lo = kf * LN2_LO;
    let r = hi - lo;
    let rr = r * r;
    let c = r - rr * (P1 + rr * P2);
    let y = 1.0 + (r * c / (2.0 - c) - lo + hi);
    let scaled = y * f32::from_bits(((k.clamp(-126, 127) + 127) as u32) << 23);
    // |x| ≤ 2⁻¹⁴: 1 + x.
    if ahx > 0x3900_0000 { scaled } else { 1.0 + x }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`erff_into`] compiled for the widest vector instructions this CPU has, as the host
    /// decoder and [`gelu_dispatched`] run it.
    fn erff_dispatched(x: &[f32], out: &mut [f32]) {
        struct Erf<'a>(&'a [f32], &'a mut [f32]);
        impl pulp::WithSimd for Erf<'_> {
            type Output = ();
            #[inline(always)]
            fn with_simd<S: pulp::Simd>(self, _simd: S) {
                erff_into(self.0, self.1);
            }
        }
        pulp::Arch::new().dispatch(Erf(x, out));
    }

    /// Checks [`erff_into`], as compiled for the baseline instructions and dispatched, against
    /// `libm::erff` on `xs`, to the bit (NaN as NaN).
    fn check(xs: &[f32]) {
        let (mut baseline, mut widest) = (vec![0.0; xs.len()], vec![0.0; xs.len()]);
        erff_into(xs, &mut baseline);
        erff_dispatched(xs, &mut widest);
        for ((&x, &b), &w) in xs.iter().zip(&baseline).zip(&widest) {
            let want = libm::erff(x);
            for got in [b, w] {
                assert!(got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()), "erff({x:e} = {:#010x}): {got:e} against libm's {want:e}", x.to_bits());
            }
        }
    }

    /// `n` values on each side of `bits` and of `-bits`.
    fn around(bits: u32, n: u32) -> impl Iterator<Item = f32> {
        (bits.saturating_sub(n)..=bits.saturating_add(n).min(0x7fff_ffff)).flat_map(|b| [f32::from_bits(b), -f32::from_bits(b)])
    }

    #[test]
    fn every_1021st_f32_matches_libm() {
        let xs: Vec<f32> = (0..=u32::MAX / 1021).map(|i| f32::from_bits(i * 1021)).collect();
        check(&xs);
    }

    #[test]
    fn values_near_each_branch_match_libm() {
        // erff's branches on |x| (2⁻²⁸, 0.84375, 1.25, 1/0.35, 6, infinity), and the arguments
        // where expf changes its reduction (0.5 ln 2, 1.5 ln 2, 2⁻¹⁴) and where its `k` changes
        // (every half of ln 2 up to the 36.6 that erfc2's first expf reaches).
        let erf_branches = [0x3180_0000, 0x3f58_0000, 0x3fa0_0000, 0x4036_db6d, 0x40c0_0000, 0x7f80_0000];
        let mut xs: Vec<f32> = erf_branches.iter().flat_map(|&b| around(b, 4096)).collect();
        // x such that erfc2's first argument, −z² − 0.5625, is near each reduction boundary: z
        // is x with its low 13 bits cleared, so every x of a 2¹³ run gives the same argument.
        let boundaries = (1..=106).map(|h| h as f32 * 0.5 * std::f32::consts::LN_2);
        for t in boundaries {
            let x = (t - 0.5625).max(0.0).sqrt();
            if (1.25..6.0).contains(&x) {
                xs.extend(around(x.to_bits(), 1 << 14));
            }
        }
        xs.extend([0.0, -0.0, f32::MIN_POSITIVE, -f32::MIN_POSITIVE, f32::from_bits(1), f32::INFINITY, f32::NEG_INFINITY, f32::NAN, f32::MAX, f32::MIN]);
        check(&xs);
        // The branch-free expf on its own, where it is used: around each of its boundaries.
        let exp_branches = [0x3900_0000u32, 0x3eb1_7218, 0x3f85_1592];
        for x in exp_branches.iter().flat_map(|&b| around(b, 4096)).chain((-37 * 256..=2 * 256).map(|i| i as f32 / 256.0)) {
            let (got, want) = (expf_branch_free(x), libm::expf(x));
            assert_eq!(got.to_bits(), want.to_bits(), "expf({x:e}): {got:e} against libm's {want:e}");
        }
    }

    #[test]
    fn gelu_in_place_is_gelu_value_for_any_length() {
        // Lengths around the block size, values over GELU's whole range.
        for n in [0, 1, 7, 63, 64, 65, 129, 300] {
            let xs: Vec<f32> = (0..n).map(|i| (i as f32 * 0.731).sin() * 12.0 - (i % 5) as f32).collect();
            let (mut baseline, mut widest) = (xs.clone(), xs.clone());
            gelu_in_place(&mut baseline);
            gelu_dispatched(&mut widest);
            for ((&x, &b), &w) in xs.iter().zip(&baseline).zip(&widest) {
                let want = crate::fused::gelu_value(x).to_bits();
                assert_eq!((b.to_bits(), w.to_bits()), (want, want), "GELU({x}) at length {n}");
            }
        }
    }

    #[test]
    fn gelu_grad_in_place_is_the_slope_times_the_gradient_for_any_length() {
        for n in [0, 1, 7, 63, 64, 65, 129, 300] {
            let xs: Vec<f32> = (0..n).map(|i| (i as f32 * 0.731).sin() * 12.0 - (i % 5) as f32).collect();
            let gs: Vec<f32> = (0..n).map(|i| (i as f32 * 1.37).cos() * 3.0).collect();
            let (mut baseline, mut widest) = (xs.clone(), xs.clone());
            gelu_grad_in_place(&mut baseline, &gs);
            gelu_grad_dispatched(&mut widest, &gs);
            for (((&x, &g), &b), &w) in xs.iter().zip(&gs).zip(&baseline).zip(&widest) {
                let want = (g * crate::fused::gelu_slope(x)).to_bits();
                assert_eq!((b.to_bits(), w.to_bits()), (want, want), "GELU′({x}) · {g} at length {n}");
            }
        }
    }

    #[test]
    #[ignore = "all 2³² f32 values, twice: about two minutes of the test build on two cores; run with --ignored"]
    fn every_f32_matches_libm() {
        use rayon::prelude::*;
        (0u32..=0xffff).into_par_iter().for_each(|high| {
            let xs: Vec<f32> = (0..=0xffffu32).map(|low| f32::from_bits(high << 16 | low)).collect();
            check(&xs);
        });
    }
}
