//! PMM's per-coefficient passes as plain loops over arrays, compiled twice: for any
//! x86-64 and, picked at run time, with AVX2 (8 lanes). Both do the same IEEE operations
//! in the same order (no fused multiply-add), so results do not depend on the CPU.

use rustfft::num_complex::Complex32;

use super::fastmath;

/// phase += arg(c · conj(prev)); prev = c.
#[inline(always)]
fn unwrap_body(c: &[Complex32], prev: &mut [Complex32], phase: &mut [f32]) {
    for ((z, p), ph) in c.iter().zip(prev.iter_mut()).zip(phase.iter_mut()) {
        let re = z.re * p.re + z.im * p.im;
        let im = z.im * p.re - z.re * p.im;
        *p = *z;
        *ph += fastmath::atan2(im, re);
    }
}

/// One band-pass section over all coefficients (transposed direct form II).
#[inline(always)]
fn section_body(v: &mut [f32], s0: &mut [f32], s1: &mut [f32], [b0, b2, a1, a2]: [f32; 4]) {
    for ((v, s0), s1) in v.iter_mut().zip(s0.iter_mut()).zip(s1.iter_mut()) {
        let x = *v;
        let y = b0 * x + *s0;
        *s0 = *s1 - a1 * y;
        *s1 = b2 * x - a2 * y;
        *v = y;
    }
}

#[inline(always)]
fn amplitude_body(c: &[Complex32], a: &mut [f32]) {
    for (a, z) in a.iter_mut().zip(c) {
        *a = (z.re * z.re + z.im * z.im).sqrt();
    }
}

/// c ← c · e^{i·clamp(α p)}, or, attenuating, |c| · ref · e^{i(p + clamp(α p))}.
#[inline(always)]
fn rotate_body(
    c: &mut [Complex32],
    passed: &[f32],
    amplitude: &[f32],
    reference: &[Complex32],
    alpha: f32,
    bound: f32,
) {
    if reference.is_empty() {
        for (z, &p) in c.iter_mut().zip(passed) {
            let m = (alpha * p).clamp(-bound, bound);
            let (s, co) = fastmath::sin_cos(m);
            *z = Complex32::new(z.re * co - z.im * s, z.re * s + z.im * co);
        }
    } else {
        for (((z, &p), &a), r) in c.iter_mut().zip(passed).zip(amplitude).zip(reference) {
            let m = (alpha * p).clamp(-bound, bound);
            let (s, co) = fastmath::sin_cos(super::wrap(p + m));
            let (re, im) = (a * co, a * s);
            *z = Complex32::new(r.re * re - r.im * im, r.re * im + r.im * re);
        }
    }
}

macro_rules! dispatch {
    ($(#[$doc:meta])* $name:ident, $avx:ident, $body:ident, ($($arg:ident: $ty:ty),*)) => {
        $(#[$doc])*
        pub fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU has AVX2, checked just above.
                return unsafe { $avx($($arg),*) };
            }
            $body($($arg),*)
        }

        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2")]
        fn $avx($($arg: $ty),*) {
            $body($($arg),*)
        }
    };
}

dispatch!(
    /// Unwraps each coefficient's phase by the step since the previous frame.
    unwrap, unwrap_avx2, unwrap_body,
    (c: &[Complex32], prev: &mut [Complex32], phase: &mut [f32])
);
dispatch!(
    /// One band-pass section over every coefficient's state.
    section, section_avx2, section_body,
    (v: &mut [f32], s0: &mut [f32], s1: &mut [f32], coefficients: [f32; 4])
);
dispatch!(
    /// |c| of every coefficient.
    amplitude, amplitude_avx2, amplitude_body,
    (c: &[Complex32], a: &mut [f32])
);
dispatch!(
    /// The magnified coefficients.
    rotate, rotate_avx2, rotate_body,
    (c: &mut [Complex32], passed: &[f32], amplitude: &[f32], reference: &[Complex32], alpha: f32, bound: f32)
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Stream;

    #[test]
    fn section_major_passes_filter_each_coefficient_as_the_per_sample_cascade() {
        let filter = crate::magnify::temporal::BandPass::butterworth(4.0, 6.0, 50.0, 3);
        let c = filter.coefficients_f32();
        let (n, frames) = (37, 60);
        let s = Stream::new(5, 6);
        let input = |t: usize, i: usize| s.normal((t * n + i) as u64) as f32;
        let mut reference = vec![vec![0f32; 2 * c.len()]; n];
        let mut state = vec![0f32; 2 * c.len() * n];
        for t in 0..frames {
            let mut v: Vec<f32> = (0..n).map(|i| input(t, i)).collect();
            for (k, &coefficients) in c.iter().enumerate() {
                let (s0, s1) = state[2 * k * n..2 * (k + 1) * n].split_at_mut(n);
                section(&mut v, s0, s1, coefficients);
            }
            for (i, r) in reference.iter_mut().enumerate() {
                let want = crate::magnify::temporal::step(&c, r, input(t, i));
                assert_eq!(v[i], want, "frame {t}, coefficient {i}");
            }
        }
    }

    #[test]
    fn the_avx2_passes_give_the_portable_results_bit_for_bit() {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            let s = Stream::new(9, 4);
            let n = 1003;
            let z = |k: u64| -> Vec<Complex32> {
                (0..n as u64)
                    .map(|i| {
                        Complex32::new(
                            s.normal(k * 4000 + 2 * i) as f32,
                            s.normal(k * 4000 + 2 * i + 1) as f32,
                        )
                    })
                    .collect()
            };
            let (c, prev0, reference) = (z(0), z(1), z(2));
            let (mut p1, mut p2) = (prev0.clone(), prev0.clone());
            let (mut ph1, mut ph2) = (vec![0.3f32; n], vec![0.3f32; n]);
            unwrap_body(&c, &mut p1, &mut ph1);
            unsafe { unwrap_avx2(&c, &mut p2, &mut ph2) };
            assert_eq!(ph1, ph2);
            let (mut v1, mut v2) = (ph1.clone(), ph1.clone());
            let (mut a0, mut a1) = (vec![0.1f32; n], vec![0.1f32; n]);
            let (mut b0, mut b1) = (vec![-0.2f32; n], vec![-0.2f32; n]);
            let k = [0.01, -0.01, -1.9, 0.95];
            section_body(&mut v1, &mut a0, &mut b0, k);
            unsafe { section_avx2(&mut v2, &mut a1, &mut b1, k) };
            assert_eq!((v1.clone(), a0, b0), (v2, a1, b1));
            let (mut m1, mut m2) = (vec![0f32; n], vec![0f32; n]);
            amplitude_body(&c, &mut m1);
            unsafe { amplitude_avx2(&c, &mut m2) };
            assert_eq!(m1, m2);
            for r in [&[][..], &reference[..]] {
                let (mut c1, mut c2) = (c.clone(), c.clone());
                rotate_body(&mut c1, &v1, &m1, r, 10.0, 3.1);
                unsafe { rotate_avx2(&mut c2, &v1, &m1, r, 10.0, 3.1) };
                assert_eq!(c1, c2);
            }
        }
    }
}
