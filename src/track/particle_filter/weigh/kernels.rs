//! The filter's vector kernels: the prediction, the map's reading with the likelihood,
//! and the f64 sums, written once (the `kernels!` template) over a small vocabulary of
//! lane-wise operations that each instruction set defines: `avx2` with 8 f32 lanes (4 f64),
//! `avx512` with 16 (8 f64). Every kernel does the portable code's operations in the same
//! order, with no fused multiply-adds, so every level computes the same bits (the parent
//! module's tests compare them).

/// The kernels over the vocabulary in scope: `V`/`I`/`D` the f32, i32 and f64 vectors,
/// `W` and `DW` their lane counts, and the operations below. `$feature` is the target
/// feature every function is compiled for.
#[cfg(target_arch = "x86_64")]
macro_rules! kernels {
    ($feature:literal) => {
        use crate::track::particle_filter::weigh::{
            LANES, LaneSums, Weigh, predict_one, weigh_portable,
        };
        use crate::track::particle_filter::{Anchor, CHUNK, EdgeView, FilterParams, Sums};

        /// One chunk's step ([`Weigh::blocks`]) on these kernels.
        #[target_feature(enable = $feature)]
        pub(crate) fn run(
            ctx: &Weigh<'_>,
            x: &mut [f32],
            y: &mut [f32],
            vx: &mut [f32],
            vy: &mut [f32],
            w: &mut [f32],
        ) -> Sums {
            ctx.blocks(
                x,
                y,
                vx,
                vy,
                w,
                (
                    |nrm, x, y, vx, vy| {
                        predict(
                            ctx.params,
                            &ctx.anchor,
                            nrm,
                            x,
                            y,
                            vx,
                            vy,
                            ctx.width,
                            ctx.height,
                        )
                    },
                    |prev, x, y, w| weigh(ctx.map, ctx.params, prev, x, y, w),
                    |prev, x, y, w| lane_sums(prev, x, y, w),
                ),
            )
        }

        /// [`predict_one`] `W` particles at a time; the tail one at a time.
        #[target_feature(enable = $feature)]
        #[allow(clippy::too_many_arguments)]
        pub(crate) fn predict(
            p: &FilterParams,
            a: &Anchor,
            nrm: &[[f32; CHUNK]; 4],
            x: &mut [f32],
            y: &mut [f32],
            vx: &mut [f32],
            vy: &mut [f32],
            width: f32,
            height: f32,
        ) {
            let n = x.len();
            assert!(y.len() == n && vx.len() == n && vy.len() == n && n <= CHUNK);
            let full = n - n % W;
            let (vn, pn) = (splat(p.velocity_noise_px), splat(p.position_noise()));
            let (tx, ty) = (splat(a.tx), splat(a.ty));
            let (cx, cy, k) = (splat(a.cx), splat(a.cy), splat(a.k));
            // reflect: |v|, past the limit folded back, clamped into [0, limit − 1e-3].
            let reflect = |v: V, limit: f32| {
                let r = abs(v);
                let far = sub(sub(splat(2.0 * limit), r), splat(1e-3));
                let r = select_ge(r, splat(limit), far, r);
                min(max(r, splat(0.0)), splat(limit - 1e-3))
            };
            for b in (0..full).step_by(W) {
                // SAFETY: b + W ≤ n ≤ every slice's length (asserted).
                unsafe {
                    let (n0, n1) = (load(&nrm[0], b), load(&nrm[1], b));
                    let (n2, n3) = (load(&nrm[2], b), load(&nrm[3], b));
                    let mut ux = add(load(vx, b), mul(vn, n2));
                    let mut uy = add(load(vy, b), mul(vn, n3));
                    let sv = mul(k, add(mul(ux, tx), mul(uy, ty)));
                    ux = sub(ux, mul(sv, tx));
                    uy = sub(uy, mul(sv, ty));
                    let mut px = add(add(load(x, b), ux), mul(pn, n0));
                    let mut py = add(add(load(y, b), uy), mul(pn, n1));
                    let sp = mul(k, add(mul(sub(px, cx), tx), mul(sub(py, cy), ty)));
                    px = sub(px, mul(sp, tx));
                    py = sub(py, mul(sp, ty));
                    store(vx, b, ux);
                    store(vy, b, uy);
                    store(x, b, reflect(px, width));
                    store(y, b, reflect(py, height));
                }
            }
            for i in full..n {
                predict_one(
                    p,
                    a,
                    [nrm[0][i], nrm[1][i], nrm[2][i], nrm[3][i]],
                    &mut x[i],
                    &mut y[i],
                    &mut vx[i],
                    &mut vy[i],
                    width,
                    height,
                );
            }
        }

        /// [`weigh_portable`] `W` particles at a time, in two passes: the map's bilinear
        /// reading (four gathers) into `w`, then the likelihood. Each loop's dependency
        /// chain is half as long as a fused one's, so more iterations overlap (3–7 %
        /// faster).
        #[target_feature(enable = $feature)]
        pub(crate) fn weigh(
            map: &EdgeView<'_>,
            params: &FilterParams,
            prev: &[f32],
            x: &[f32],
            y: &[f32],
            w: &mut [f32],
        ) {
            let n = w.len();
            assert!(prev.len() >= n && x.len() >= n && y.len() >= n);
            assert!(map.is_valid() && map.width * map.height < i32::MAX as usize);
            let full = n - n % W;
            let (roi_x, roi_y) = (splat(map.roi_x as f32), splat(map.roi_y as f32));
            let (wmax, hmax) = (
                splat((map.width - 1) as f32),
                splat((map.height - 1) as f32),
            );
            let (wmax_i, hmax_i) = (isplat(map.width as i32 - 1), isplat(map.height as i32 - 1));
            let (width_i, one_i) = (isplat(map.width as i32), isplat(1));
            let (half, zero) = (splat(0.5), splat(0.0));
            let data = map.data.as_ptr();
            for b in (0..full).step_by(W) {
                // SAFETY: b + W ≤ n ≤ every slice's length (asserted); the gather indices
                // are row · width + column with the row and column clamped into the map,
                // which holds width × height values.
                unsafe {
                    let u = sub(add(load(x, b), roi_x), half);
                    let v = sub(add(load(y, b), roi_y), half);
                    // max(·, 0) first: a NaN becomes 0, as f32::max does.
                    let u = min(max(u, zero), wmax);
                    let v = min(max(v, zero), hmax);
                    let (x0, y0) = (trunc(u), trunc(v));
                    let x1 = imin(iadd(x0, one_i), wmax_i);
                    let y1 = imin(iadd(y0, one_i), hmax_i);
                    let (fx, fy) = (sub(u, float(x0)), sub(v, float(y0)));
                    let (row0, row1) = (imul(y0, width_i), imul(y1, width_i));
                    let a00 = gather(data, iadd(row0, x0));
                    let a01 = gather(data, iadd(row0, x1));
                    let a10 = gather(data, iadd(row1, x0));
                    let a11 = gather(data, iadd(row1, x1));
                    let top = add(a00, mul(fx, sub(a01, a00)));
                    let bottom = add(a10, mul(fx, sub(a11, a10)));
                    store(w, b, mul(splat(255.0), add(top, mul(fy, sub(bottom, top)))));
                }
            }
            let (target, mu) = (splat(params.target), splat(params.mu));
            let scale = splat(0.5 / (params.sigma_rgb * params.sigma_rgb));
            for b in (0..full).step_by(W) {
                // SAFETY: b + W ≤ n ≤ every slice's length (asserted).
                unsafe {
                    // likelihood: ζ = |target − value|, d = ζ − μ, e^(−d·d·scale).
                    let d = sub(abs(sub(target, load(w, b))), mu);
                    let lik = exp_nonpositive(mul(mul(neg(d), d), scale));
                    store(w, b, mul(load(prev, b), lik));
                }
            }
            weigh_portable(
                map,
                params,
                &prev[full..n],
                &x[full..n],
                &y[full..n],
                &mut w[full..n],
            );
        }

        /// [`super::super::exp_nonpositive`] on `W` lanes, operation for operation.
        #[target_feature(enable = $feature)]
        pub(crate) fn exp_nonpositive(x: V) -> V {
            let x = max(min(x, splat(0.0)), splat(-87.0));
            let round = splat(12_582_912.0);
            let n = sub(add(mul(x, splat(std::f32::consts::LOG2_E)), round), round);
            let r = sub(
                sub(x, mul(n, splat(0.693_145_75))),
                mul(n, splat(1.428_606_8e-6)),
            );
            let term = |c: f32, inner: V| add(splat(c), mul(r, inner));
            let p = term(
                1.0,
                term(
                    1.0,
                    term(
                        0.5,
                        term(
                            1.0 / 6.0,
                            term(
                                1.0 / 24.0,
                                term(1.0 / 120.0, term(1.0 / 720.0, splat(1.0 / 5040.0))),
                            ),
                        ),
                    ),
                ),
            );
            mul(p, exponent_bits(iadd(trunc(n), isplat(127))))
        }

        /// [`super::super::lane_sums_portable`]: lanes `half..half + DW` of every block
        /// of [`LANES`] in one pass (one f64 vector per sum, twelve accumulators), so
        /// AVX2 takes two passes and AVX-512 one. The same operations per lane in the same
        /// order, so the same bits.
        #[target_feature(enable = $feature)]
        pub(crate) fn lane_sums(prev: &[f32], x: &[f32], y: &[f32], w: &[f32]) -> LaneSums {
            const _: () = assert!(LANES % DW == 0);
            let n = w.len() - w.len() % LANES;
            assert!(prev.len() >= n && x.len() >= n && y.len() >= n);
            let mut lanes = LaneSums::default();
            for half in (0..LANES).step_by(DW) {
                let mut acc = [dsplat(0.0); 12];
                for b in (half..n).step_by(LANES) {
                    // SAFETY: b + DW ≤ n ≤ every slice's length (asserted).
                    unsafe {
                        let (pd, xd) = (load_wide(prev, b), load_wide(x, b));
                        let (yd, wd) = (load_wide(y, b), load_wide(w, b));
                        let (px, wx) = (dmul(pd, xd), dmul(wd, xd));
                        let terms = [
                            pd,
                            px,
                            dmul(pd, yd),
                            dmul(px, xd),
                            dmul(dmul(pd, yd), yd),
                            wd,
                            wx,
                            dmul(wd, yd),
                            dmul(wx, xd),
                            dmul(dmul(wd, yd), yd),
                            dmul(wd, wd),
                            dmul(wx, yd),
                        ];
                        for (a, t) in acc.iter_mut().zip(terms) {
                            *a = dadd(*a, t);
                        }
                    }
                }
                for (lane, a) in lanes.s.iter_mut().zip(acc) {
                    // SAFETY: half + DW ≤ LANES, the lane array's length.
                    unsafe { dstore(lane, half, a) };
                }
            }
            lanes
        }
    };
}

/// Defines one safe lane-wise operation per line: `name(args) -> type = intrinsic(...)`,
/// compiled for `$feature` and inlined into the kernels.
#[cfg(target_arch = "x86_64")]
macro_rules! ops {
    ($feature:literal; $($name:ident($($arg:ident: $ty:ty),*) -> $ret:ty = $body:expr;)*) => {
        $(
            #[inline]
            #[target_feature(enable = $feature)]
            fn $name($($arg: $ty),*) -> $ret {
                $body
            }
        )*
    };
}

/// The same for the operations that read or write through a pointer; each one's safety
/// contract is its doc line.
#[cfg(target_arch = "x86_64")]
macro_rules! unsafe_ops {
    ($feature:literal; $(#[doc = $doc:literal] $name:ident($($arg:ident: $ty:ty),*) -> $ret:ty = $body:expr;)*) => {
        $(
            /// # Safety
            #[doc = $doc]
            #[inline]
            #[target_feature(enable = $feature)]
            unsafe fn $name($($arg: $ty),*) -> $ret {
                // SAFETY: by the caller's contract, the doc line above.
                unsafe { $body }
            }
        )*
    };
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2 {
    use std::arch::x86_64::*;

    type V = __m256;
    type I = __m256i;
    type D = __m256d;
    const W: usize = 8;
    const DW: usize = 4;

    ops! { "avx2";
        splat(v: f32) -> V = _mm256_set1_ps(v);
        add(a: V, b: V) -> V = _mm256_add_ps(a, b);
        sub(a: V, b: V) -> V = _mm256_sub_ps(a, b);
        mul(a: V, b: V) -> V = _mm256_mul_ps(a, b);
        min(a: V, b: V) -> V = _mm256_min_ps(a, b);
        max(a: V, b: V) -> V = _mm256_max_ps(a, b);
        abs(v: V) -> V = _mm256_andnot_ps(_mm256_set1_ps(-0.0), v);
        neg(v: V) -> V = _mm256_xor_ps(v, _mm256_set1_ps(-0.0));
        select_ge(a: V, b: V, yes: V, no: V) -> V =
            _mm256_blendv_ps(no, yes, _mm256_cmp_ps::<_CMP_GE_OQ>(a, b));
        trunc(v: V) -> I = _mm256_cvttps_epi32(v);
        float(i: I) -> V = _mm256_cvtepi32_ps(i);
        isplat(v: i32) -> I = _mm256_set1_epi32(v);
        iadd(a: I, b: I) -> I = _mm256_add_epi32(a, b);
        imin(a: I, b: I) -> I = _mm256_min_epi32(a, b);
        imul(a: I, b: I) -> I = _mm256_mullo_epi32(a, b);
        exponent_bits(e: I) -> V = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(e));
        dsplat(v: f64) -> D = _mm256_set1_pd(v);
        dadd(a: D, b: D) -> D = _mm256_add_pd(a, b);
        dmul(a: D, b: D) -> D = _mm256_mul_pd(a, b);
    }

    unsafe_ops! { "avx2";
        /// `at + W ≤ s.len()`.
        load(s: &[f32], at: usize) -> V = _mm256_loadu_ps(s.as_ptr().add(at));
        /// `at + W ≤ s.len()`.
        store(s: &mut [f32], at: usize, v: V) -> () = _mm256_storeu_ps(s.as_mut_ptr().add(at), v);
        /// Every index is inside the allocation `data` points into.
        gather(data: *const f32, idx: I) -> V = _mm256_i32gather_ps::<4>(data, idx);
        /// `at + DW ≤ s.len()`.
        load_wide(s: &[f32], at: usize) -> D = _mm256_cvtps_pd(_mm_loadu_ps(s.as_ptr().add(at)));
        /// `at + DW ≤ s.len()`.
        dstore(s: &mut [f64], at: usize, v: D) -> () = _mm256_storeu_pd(s.as_mut_ptr().add(at), v);
    }

    kernels!("avx2");
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512 {
    use std::arch::x86_64::*;

    type V = __m512;
    type I = __m512i;
    type D = __m512d;
    const W: usize = 16;
    const DW: usize = 8;

    ops! { "avx512f";
        splat(v: f32) -> V = _mm512_set1_ps(v);
        add(a: V, b: V) -> V = _mm512_add_ps(a, b);
        sub(a: V, b: V) -> V = _mm512_sub_ps(a, b);
        mul(a: V, b: V) -> V = _mm512_mul_ps(a, b);
        min(a: V, b: V) -> V = _mm512_min_ps(a, b);
        max(a: V, b: V) -> V = _mm512_max_ps(a, b);
        abs(v: V) -> V = _mm512_abs_ps(v);
        neg(v: V) -> V = _mm512_castsi512_ps(_mm512_xor_si512(
            _mm512_castps_si512(v),
            _mm512_set1_epi32(i32::MIN),
        ));
        select_ge(a: V, b: V, yes: V, no: V) -> V =
            _mm512_mask_blend_ps(_mm512_cmp_ps_mask::<_CMP_GE_OQ>(a, b), no, yes);
        trunc(v: V) -> I = _mm512_cvttps_epi32(v);
        float(i: I) -> V = _mm512_cvtepi32_ps(i);
        isplat(v: i32) -> I = _mm512_set1_epi32(v);
        iadd(a: I, b: I) -> I = _mm512_add_epi32(a, b);
        imin(a: I, b: I) -> I = _mm512_min_epi32(a, b);
        imul(a: I, b: I) -> I = _mm512_mullo_epi32(a, b);
        exponent_bits(e: I) -> V = _mm512_castsi512_ps(_mm512_slli_epi32::<23>(e));
        dsplat(v: f64) -> D = _mm512_set1_pd(v);
        dadd(a: D, b: D) -> D = _mm512_add_pd(a, b);
        dmul(a: D, b: D) -> D = _mm512_mul_pd(a, b);
    }

    unsafe_ops! { "avx512f";
        /// `at + W ≤ s.len()`.
        load(s: &[f32], at: usize) -> V = _mm512_loadu_ps(s.as_ptr().add(at));
        /// `at + W ≤ s.len()`.
        store(s: &mut [f32], at: usize, v: V) -> () = _mm512_storeu_ps(s.as_mut_ptr().add(at), v);
        /// Every index is inside the allocation `data` points into.
        gather(data: *const f32, idx: I) -> V = _mm512_i32gather_ps::<4>(idx, data);
        /// `at + DW ≤ s.len()`.
        load_wide(s: &[f32], at: usize) -> D = _mm512_cvtps_pd(_mm256_loadu_ps(s.as_ptr().add(at)));
        /// `at + DW ≤ s.len()`.
        dstore(s: &mut [f64], at: usize, v: D) -> () = _mm512_storeu_pd(s.as_mut_ptr().add(at), v);
    }

    kernels!("avx512f");
}
