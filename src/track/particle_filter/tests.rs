//! The filter's tests: kernels against the portable code, the fast path against the
//! reference, and the method against known motion.

use super::resample::*;
#[cfg(target_arch = "x86_64")]
use super::weigh::kernels::{avx2, avx512};
use super::weigh::*;
use super::*;

/// 40×30 maps of a ridge wobbling 0.8 px about x = 20, `frames` of them.
fn wobbling_ridge(frames: usize) -> Vec<Vec<f32>> {
    let centres: Vec<f64> = (0..frames)
        .map(|i| 20.0 + 0.8 * (i as f64 * 0.4).sin())
        .collect();
    ridge_maps(&centres, 40, 30)
}

/// A vertical ridge at x = c(t) with a Gaussian profile, as an edge model gives.
fn ridge_maps(centres: &[f64], w: usize, h: usize) -> Vec<Vec<f32>> {
    centres
        .iter()
        .map(|c| {
            (0..w * h)
                .map(|i| {
                    let x = (i % w) as f64 + 0.5;
                    (0.93 * (-(x - c).powi(2) / (2.0 * 1.2f64.powi(2))).exp()) as f32
                })
                .collect()
        })
        .collect()
}

fn views(maps: &[Vec<f32>], w: usize, h: usize) -> Vec<EdgeView<'_>> {
    maps.iter().map(|d| view(d, w, h)).collect()
}

#[cfg(target_arch = "x86_64")]
#[test]
fn the_vector_kernels_give_the_portable_kernels_bits() {
    if !std::arch::is_x86_feature_detected!("avx2") {
        eprintln!("no AVX2 here; nothing to compare");
        return;
    }
    let s = Stream::new(3, 4);
    let (w, h) = (37usize, 23usize);
    let data: Vec<f32> = (0..w * h).map(|i| s.uniform(i as u64) as f32).collect();
    let map = EdgeView {
        data: &data,
        width: w,
        height: h,
        roi_x: 2,
        roi_y: 1,
    };
    let n = 1003; // not a multiple of 8 or 16: the tails go the portable way
    // Positions inside, outside and on the borders of the map, and one NaN.
    let mut x: Vec<f32> = (0..n)
        .map(|i| (s.uniform(10_000 + i as u64) * 44.0 - 4.0) as f32)
        .collect();
    let y: Vec<f32> = (0..n)
        .map(|i| (s.uniform(20_000 + i as u64) * 30.0 - 4.0) as f32)
        .collect();
    x[5] = f32::NAN;
    x[6] = 0.0;
    x[7] = (w - 1) as f32;
    let prev: Vec<f32> = (0..n)
        .map(|i| s.uniform(30_000 + i as u64) as f32)
        .collect();
    let params = FilterParams::map_reading();
    let mut a = vec![0f32; n];
    weigh_portable(&map, &params, &prev, &x, &y, &mut a);
    let mut kernels = vec![("AVX2", vec![0f32; n])];
    // SAFETY: the CPU has AVX2 (checked above).
    unsafe { avx2::weigh(&map, &params, &prev, &x, &y, &mut kernels[0].1) };
    if Level::detected() == Level::Avx512 {
        let mut b = vec![0f32; n];
        // SAFETY: the CPU has AVX-512 F (checked).
        unsafe { avx512::weigh(&map, &params, &prev, &x, &y, &mut b) };
        kernels.push(("AVX-512", b));
    }
    for (name, b) in &kernels {
        for i in 0..n {
            assert_eq!(
                a[i].to_bits(),
                b[i].to_bits(),
                "{name}, particle {i}: {} vs {}",
                a[i],
                b[i]
            );
        }
    }
    // The exponential alone, over its whole range.
    for k in 0..=10_000 {
        let v = -90.0 * k as f32 / 10_000.0;
        // SAFETY: as above.
        let lanes: [f32; 8] = unsafe {
            std::mem::transmute(avx2::exp_nonpositive(std::arch::x86_64::_mm256_set1_ps(v)))
        };
        assert_eq!(lanes[0].to_bits(), exp_nonpositive(v).to_bits(), "e^{v}");
        if Level::detected() == Level::Avx512 {
            // SAFETY: the CPU has AVX-512 F (checked).
            let lanes: [f32; 16] = unsafe {
                std::mem::transmute(avx512::exp_nonpositive(std::arch::x86_64::_mm512_set1_ps(
                    v,
                )))
            };
            assert_eq!(lanes[0].to_bits(), exp_nonpositive(v).to_bits(), "e^{v}");
        }
    }
}

#[test]
fn the_inline_exponential_matches_libm_to_two_ulp() {
    let mut worst = 0f64;
    for i in 0..=200_000 {
        let x = -87.0 * i as f32 / 200_000.0;
        let (got, want) = (exp_nonpositive(x) as f64, (x as f64).exp());
        worst = worst.max(((got - want) / want).abs());
    }
    assert!(worst < 2.5e-7, "relative error {worst}");
    assert_eq!(exp_nonpositive(0.0), 1.0);
    // Below −87 the answer is e^−87 (≈ 1.6e−38), the smallest it gives.
    assert_eq!(exp_nonpositive(-1e4), exp_nonpositive(-87.0));
}

/// How far one step of the fast filter is from the reference's step from the same state,
/// along the fast filter's run over `maps`: the worst estimate difference in the
/// filter's own standard errors, the worst relative ESS difference, the most particles
/// whose state differs after the step (a resampling pointer within rounding of a
/// boundary of the cumulative weight: f32 weights there, f64 here), and the worst
/// difference of the edge's direction. `reference_sigma` scales the reference's σ_RGB.
fn step_against_reference(
    params: FilterParams,
    seed: u64,
    maps: &[Vec<f32>],
    reference_sigma: f32,
) -> (f64, f64, usize, f64) {
    let normals = std::sync::Arc::new(NormalTable::new());
    let mut fast = ParticleFilter::new(params, 40, 30, Stream::new(seed, 7), normals);
    let mut first: Option<reference::Reference> = None;
    let (mut estimate, mut ess, mut picks, mut direction) = (0f64, 0f64, 0usize, 0f64);
    for (k, map) in views(maps, 40, 30).iter().enumerate() {
        let mut slow = reference::Reference::take_over(&fast, first.as_ref())
            .with_sigma_rgb(params.sigma_rgb * reference_sigma);
        let f = fast.step(map);
        let s = slow.step(map);
        estimate = estimate
            .max(((f.x - s.x) / s.std_x()).abs())
            .max(((f.y - s.y) / s.std_y()).abs());
        ess = ess.max(((f.ess - s.ess) / s.ess).abs());
        let differing = slow
            .cloud()
            .iter()
            .enumerate()
            .filter(|(i, r)| {
                let state = [fast.x[*i], fast.y[*i], fast.vx[*i], fast.vy[*i]];
                r.iter()
                    .zip(state)
                    .any(|(a, b)| (a - b as f64).abs() > 1e-3)
            })
            .count();
        picks = picks.max(differing);
        if k == 0 {
            let ((tx, ty), pull) = slow.pull();
            assert_eq!(pull, fast.anchor.k as f64);
            direction = (tx - fast.anchor.tx as f64)
                .abs()
                .max((ty - fast.anchor.ty as f64).abs());
            first = Some(slow);
        }
    }
    (estimate, ess, picks, direction)
}

/// Each step of the fast filter against the reference's step from the same state (the
/// reference has its own prediction, reading, likelihood, moments, edge direction and
/// resampler, in f64; only the draws are shared), along the fast filter's whole run on a
/// wobbling ridge, at M = 400, 1500 and 5000, seeds 1–3, with both readings' tunings.
/// What separates them is the fast path's f32 state: measured, estimates within 7.8·10⁻⁶
/// of a standard error, ESS within 1.9·10⁻⁷, at most 3 of 5000 particles picked
/// differently per step, the edge's tangent within 2.7·10⁻⁸ (half an f32 ulp at 1 is
/// 6·10⁻⁸). The same bounds see a reference whose σ_RGB is 1 % wider (measured 2·10⁻² of
/// a standard error, ESS 1 % apart).
#[test]
fn each_step_of_the_fast_filter_is_the_reference_s_step_from_its_state() {
    const ESTIMATE_STD: f64 = 3e-5;
    const ESS_RELATIVE: f64 = 1e-6;
    const TANGENT: f64 = 6e-8;
    let maps = wobbling_ridge(40);
    for base in [FilterParams::map_reading(), FilterParams::default()] {
        for m in [400, 1500, 5000] {
            for seed in [1, 2, 3] {
                let params = FilterParams {
                    particles: m,
                    ..base
                };
                let (estimate, ess, picks, direction) =
                    step_against_reference(params, seed, &maps, 1.0);
                let at = format!("{:?} M {m} seed {seed}", base.reading);
                assert!(
                    estimate < ESTIMATE_STD,
                    "{at}: estimates {estimate:.2e} std apart"
                );
                assert!(ess < ESS_RELATIVE, "{at}: ESS {ess:.2e} apart");
                assert!(
                    picks <= 2 + m / 1000,
                    "{at}: {picks} particles picked differently"
                );
                assert!(
                    direction < TANGENT,
                    "{at}: edge direction {direction:.2e} apart"
                );
            }
        }
    }
    // The bounds see a method that differs a little: σ_RGB 1 % wider.
    let params = FilterParams {
        particles: 1500,
        ..FilterParams::map_reading()
    };
    let (estimate, ess, _, _) = step_against_reference(params, 1, &maps, 1.01);
    assert!(
        estimate > 100.0 * ESTIMATE_STD && ess > 100.0 * ESS_RELATIVE,
        "a 1 % wider likelihood read as the same: {estimate:.2e} std, ESS {ess:.2e}"
    );
}

/// The bias of the posterior mean as the edge moves through one pixel, on the built-in
/// model's map of a step from 40 to 200 gray levels: the likelihood times the filter's
/// own prior (a Gaussian of σ = the position noise, centred on the edge), integrated
/// finely along a row, at 20 sub-pixel phases. The README's "up to about 0.01 px" of
/// peak locking, with and without a lens blur of σ = 0.5 px; and the curve's slope at
/// a pixel boundary, the gain error of tiny motions there: negative for a perfect step
/// (the square's 0.02–0.2 px motions read 0.87–0.96), smaller behind the lens.
#[test]
fn sub_pixel_bias_stays_under_a_hundredth_of_a_pixel_and_its_slope_is_smaller_behind_a_lens() {
    let (w, h) = (48usize, 32usize);
    let params = FilterParams::map_reading();
    let s2 = (params.position_noise() as f64).powi(2);
    let curve = |psf: f64| {
        let mut worst = 0f64;
        let mut biases = Vec::new();
        for k in 0..20 {
            let c = 24.0 + k as f64 / 20.0;
            // The step at x = c of the map; the model's input carries 12 px more on
            // every side.
            let (iw, ih) = (w + 24, h + 24);
            let img: Vec<f32> = (0..iw * ih)
                .map(|i| {
                    let x = (i % iw) as f64 - 12.0;
                    let cover = crate::raster::blurred_overlap(x, x + 1.0, c, 1e9, psf);
                    ((40.0 + 160.0 * cover) / 255.0) as f32
                })
                .collect();
            let e = crate::edges::builtin::reference(&img, ih, iw);
            let map = view(&e, w, h);
            let (mut s, mut sx) = (0f64, 0f64);
            for j in 0..8000 {
                let x = 14.0 + 20.0 * j as f64 / 8000.0;
                let prior = (-(x - c).powi(2) / (2.0 * s2)).exp();
                let l = likelihood(&params, map.sample(x as f32, 16.0)) as f64 * prior;
                s += l;
                sx += l * (x - c);
            }
            biases.push(sx / s);
        }
        // Relative to the mean: a constant offset is removed with the first frame.
        let mean = biases.iter().sum::<f64>() / biases.len() as f64;
        for b in &biases {
            worst = worst.max((b - mean).abs());
        }
        // The bias curve's slope where the edge crosses a pixel boundary: the gain
        // error of motions much smaller than a pixel about that position.
        (worst, (biases[1] - biases[19]) / 0.1)
    };
    let ((sharp, sharp_slope), (blurred, blurred_slope)) = (curve(0.0), curve(0.5));
    eprintln!(
        "sub-pixel bias: perfect step {sharp:.4} px (slope {sharp_slope:+.3} at a pixel boundary), lens blur 0.5 px {blurred:.4} px (slope {blurred_slope:+.3})"
    );
    assert!(sharp < 0.01 && blurred < 0.01, "{sharp} px, {blurred} px");
    // Measured −0.070 and +0.043.
    assert!(
        sharp_slope < 0.0 && blurred_slope.abs() < sharp_slope.abs(),
        "slopes {sharp_slope} and {blurred_slope}"
    );
}

#[test]
fn a_moving_ridge_is_followed_to_a_few_hundredths_of_a_pixel() {
    let centres: Vec<f64> = (0..120)
        .map(|i| 20.0 + (i as f64 * std::f64::consts::TAU / 40.0).sin())
        .collect();
    let maps = ridge_maps(&centres, 40, 60);
    let est = track(
        FilterParams::map_reading(),
        40,
        60,
        Stream::new(3, 0),
        views(&maps, 40, 60),
    );
    let err: Vec<f64> = est.iter().zip(&centres).map(|(e, c)| e.x - c).collect();
    let mean = err.iter().sum::<f64>() / err.len() as f64;
    let rmse = (err.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / err.len() as f64).sqrt();
    assert!(rmse < 0.02, "rmse {rmse}");
}

/// A straight ridge through the map's centre at angle θ (radians from the x axis),
/// whose crest brightens by `tilt` per px along it: where a free cloud would gather.
fn oblique_ridge(w: usize, h: usize, theta: f64, tilt: f64) -> Vec<f32> {
    let (c, s) = (theta.cos(), theta.sin());
    (0..w * h)
        .map(|i| {
            let x = (i % w) as f64 + 0.5 - w as f64 / 2.0;
            let y = (i / w) as f64 + 0.5 - h as f64 / 2.0;
            let (along, across) = (x * c + y * s, -x * s + y * c);
            let crest = (0.8 + tilt * along).clamp(0.3, 0.97);
            (crest * (-(across * across) / (2.0 * 1.2f64.powi(2))).exp()) as f32
        })
        .collect()
}

fn view(map: &[f32], w: usize, h: usize) -> EdgeView<'_> {
    EdgeView {
        data: map,
        width: w,
        height: h,
        roi_x: 0,
        roi_y: 0,
    }
}

#[test]
fn the_cloud_is_held_at_the_roi_s_centre_along_the_edge_and_free_across_it() {
    let (w, h) = (48usize, 32usize);
    for theta in [0.0f64, 0.3] {
        let maps = vec![oblique_ridge(w, h, theta, 0.004); 150];
        let (c, s) = (theta.cos(), theta.sin());
        let along = |e: &Estimate| (e.x - 24.0) * c + (e.y - 16.0) * s;
        let across = |e: &Estimate| -(e.x - 24.0) * s + (e.y - 16.0) * c;
        let late = |est: &[Estimate], f: &dyn Fn(&Estimate) -> f64| {
            est[100..].iter().map(f).sum::<f64>() / 50.0
        };
        let free = FilterParams {
            along_edge_pull: 0.0,
            ..FilterParams::map_reading()
        };
        let drift = track(free, w, h, Stream::new(8, 0), views(&maps, w, h));
        let held = track(
            FilterParams::map_reading(),
            w,
            h,
            Stream::new(8, 0),
            views(&maps, w, h),
        );
        // Without the pull the cloud walks to the bright end; with it, it stays.
        let (a_free, a_held) = (late(&drift, &along), late(&held, &along));
        assert!(a_free > 8.0, "θ {theta}: free cloud at {a_free} px");
        assert!(a_held.abs() < 1.5, "θ {theta}: held cloud at {a_held} px");
        // Across the edge both sit on the ridge.
        for est in [&drift, &held] {
            let a = late(est, &across);
            assert!(a.abs() < 0.05, "θ {theta}: {a} px off the ridge");
        }
    }
}

#[test]
fn the_edge_s_direction_comes_from_the_first_posterior_and_a_blob_gets_no_pull() {
    let (w, h) = (48usize, 32usize);
    let normals = std::sync::Arc::new(NormalTable::new());
    let first = |map: &[f32]| {
        let mut f = ParticleFilter::new(
            FilterParams::map_reading(),
            w,
            h,
            Stream::new(1, 2),
            normals.clone(),
        );
        f.step(&view(map, w, h));
        f.anchor
    };
    for theta in [0.0f64, 0.3, -1.2, std::f64::consts::FRAC_PI_2] {
        let a = first(&oblique_ridge(w, h, theta, 0.0));
        let dot = (a.tx as f64 * theta.cos() + a.ty as f64 * theta.sin()).abs();
        assert!(dot > 0.999, "θ {theta}: tangent ({}, {})", a.tx, a.ty);
        assert_eq!((a.cx, a.cy, a.k), (24.0, 16.0, 0.2));
    }
    let blob: Vec<f32> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64 - 23.5, (i / w) as f64 - 15.5);
            (0.93 * (-(x * x + y * y) / 8.0).exp()) as f32
        })
        .collect();
    assert_eq!(first(&blob), Anchor::default());
}

#[test]
fn resampling_by_slots_picks_what_a_pointer_walk_picks() {
    let s = Stream::new(21, 5);
    for (m, zeros) in [(1000usize, 0.0), (5000, 0.3), (30_000, 0.9)] {
        // Seeded weights: some zero, some heavy (a particle may own many slots).
        let w: Vec<f32> = (0..m)
            .map(|i| {
                let u = s.uniform(i as u64);
                if u < zeros {
                    0.0
                } else if u > 0.999 {
                    50.0
                } else {
                    u as f32
                }
            })
            .collect();
        let u0 = s.uniform(u64::MAX);
        let totals: Vec<f64> = w.chunks(CHUNK).map(chunk_total).collect();
        let plan = Resampling::new(&totals, u0, m, Level::detected());
        let mut picks = vec![0u32; m];
        for (c, chunk) in w.chunks(CHUNK).enumerate() {
            let (lo, hi) = (plan.bounds[c], plan.bounds[c + 1]);
            plan.ancestors(c, chunk, (c * CHUNK) as u32, &mut picks[lo..hi]);
        }
        // The naive walk: pointer k goes to the first particle whose cumulative
        // weight reaches it.
        let step = totals.iter().sum::<f64>() / m as f64;
        let (mut j, mut cumulative) = (0usize, w[0] as f64);
        for (k, &pick) in picks.iter().enumerate() {
            let pointer = (u0 + k as f64) * step;
            while pointer > cumulative && j + 1 < m {
                j += 1;
                cumulative += w[j] as f64;
            }
            assert_eq!(pick as usize, j, "M = {m}, slot {k}");
        }
    }
}

/// The whole filter, frame after frame (prediction, weights, sums, resampling), on
/// every kernel level the CPU has and on one and two threads: the same bits.
#[test]
fn every_kernel_level_and_thread_count_tracks_the_same_bits() {
    let maps = wobbling_ridge(24);
    // 9 chunks and a tail of 1003 (not a multiple of 8 or 16); resampling every frame.
    let params = FilterParams {
        particles: 8 * CHUNK + 1003,
        ..FilterParams::map_reading()
    };
    let run = |level: Level, threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool");
        pool.install(|| {
            let normals = std::sync::Arc::new(NormalTable::new());
            let mut f =
                ParticleFilter::new(params, 40, 30, Stream::new(5, 2), normals).with_kernels(level);
            views(&maps, 40, 30)
                .iter()
                .map(|m| {
                    let e = f.step(m);
                    [e.x, e.y, e.spread_x, e.spread_y, e.ess].map(f64::to_bits)
                })
                .collect::<Vec<_>>()
        })
    };
    let want = run(Level::Portable, 1);
    for level in Level::available() {
        for threads in [1, 2] {
            assert_eq!(
                run(level, threads),
                want,
                "{}, {threads} threads",
                level.name()
            );
        }
    }
}

#[test]
fn every_resampler_kernel_picks_and_copies_what_the_portable_one_does() {
    let s = Stream::new(22, 6);
    // M not a multiple of 8 or 16, so that both tails run; weights with zeros, heavy
    // particles (one owning many slots, across a chunk's end) and tiny ones (many
    // particles starting at one slot, so that the scatter's lane order matters).
    for (m, zeros, heavy) in [
        (1000usize, 0.0, 0.999),
        (5003, 0.3, 0.99),
        (30_011, 0.9, 0.9999),
    ] {
        let w: Vec<f32> = (0..m)
            .map(|i| {
                let u = s.uniform(i as u64 + 7 * m as u64);
                if u < zeros {
                    0.0
                } else if u > heavy {
                    400.0
                } else if u < zeros + 0.05 {
                    1e-6
                } else {
                    u as f32
                }
            })
            .collect();
        let totals: Vec<f64> = w.chunks(CHUNK).map(chunk_total).collect();
        let u0 = s.uniform(u64::MAX - m as u64);
        let plans: Vec<Resampling> = Level::available()
            .into_iter()
            .map(|level| Resampling::new(&totals, u0, m, level))
            .collect();
        let plan = &plans[0];
        let src: Vec<Vec<f32>> = (0..4)
            .map(|q| (0..m).map(|i| (q * m + i) as f32).collect())
            .collect();
        for (c, chunk) in w.chunks(CHUNK).enumerate() {
            let (lo, hi) = (plan.bounds[c], plan.bounds[c + 1]);
            let first = (c * CHUNK) as u32;
            let mut a = vec![0u32; hi - lo];
            plan.first_slots(c, chunk, first, &mut a);
            for other in &plans {
                assert_eq!(other.bounds, plan.bounds);
                let mut b = vec![0u32; hi - lo];
                other.first_slots(c, chunk, first, &mut b);
                assert_eq!(a, b, "{}: M = {m}, chunk {c}", other.kernels.name());
            }
            if Level::detected() < Level::Avx512 {
                continue;
            }
            let mut outs = [(); 2].map(|_| vec![vec![0f32; hi - lo]; 4]);
            for (k, out) in outs.iter_mut().enumerate() {
                let [o0, o1, o2, o3] = &mut out[..] else {
                    unreachable!()
                };
                let sources = [&src[0][..], &src[1][..], &src[2][..], &src[3][..]];
                let dst = [&mut o0[..], &mut o1[..], &mut o2[..], &mut o3[..]];
                if k == 0 {
                    copy_picks_portable(first, &a, sources, dst);
                } else {
                    // SAFETY: AVX-512 F and VL (checked); indices below m.
                    unsafe { copy_picks_avx512(first, &a, sources, dst) };
                }
            }
            assert_eq!(outs[0], outs[1], "M = {m}, chunk {c}");
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[test]
fn the_vector_predictions_and_sums_give_the_portable_bits() {
    if !std::arch::is_x86_feature_detected!("avx2") {
        eprintln!("no AVX2 here; nothing to compare");
        return;
    }
    let s = Stream::new(4, 4);
    let n = 1003;
    let draw = |k: u64, lo: f64, hi: f64| -> Vec<f32> {
        (0..n)
            .map(|i| (lo + (hi - lo) * s.uniform(k * 10_000 + i as u64)) as f32)
            .collect()
    };
    let mut nrm = Box::new([[0f32; CHUNK]; 4]);
    for (q, column) in nrm.iter_mut().enumerate() {
        column[..n].copy_from_slice(&draw(q as u64, -4.0, 4.0));
    }
    // Positions past both borders, so that both reflections happen.
    let (x0, y0, vx0, vy0) = (
        draw(5, -3.0, 43.0),
        draw(6, -3.0, 33.0),
        draw(7, -0.5, 0.5),
        draw(8, -0.5, 0.5),
    );
    let params = FilterParams::map_reading();
    let anchor = Anchor {
        tx: 0.8,
        ty: 0.6,
        cx: 20.0,
        cy: 15.0,
        k: 0.2,
    };
    let ctx = Weigh {
        params: &params,
        map: &EdgeView {
            data: &[0.0],
            width: 1,
            height: 1,
            roi_x: 0,
            roi_y: 0,
        },
        normals: &NormalTable::new(),
        draws: s,
        predict: true,
        anchor,
        width: 40.0,
        height: 30.0,
        norm: 1.0,
        base: 0,
        kernels: Level::Portable,
    };
    let (mut a, mut b) = (
        [x0.clone(), y0.clone(), vx0.clone(), vy0.clone()],
        [x0, y0, vx0, vy0],
    );
    let [ax, ay, avx, avy] = &mut a;
    ctx.predict_portable(&nrm, ax, ay, avx, avy);
    let c = b.clone();
    let [bx, by, bvx, bvy] = &mut b;
    // SAFETY: the CPU has AVX2 (checked above).
    unsafe { avx2::predict(&params, &anchor, &nrm, bx, by, bvx, bvy, 40.0, 30.0) };
    let mut kernels = vec![("AVX2", b)];
    if Level::detected() == Level::Avx512 {
        let mut c = c;
        let [cx, cy, cvx, cvy] = &mut c;
        // SAFETY: the CPU has AVX-512 F (checked).
        unsafe { avx512::predict(&params, &anchor, &nrm, cx, cy, cvx, cvy, 40.0, 30.0) };
        kernels.push(("AVX-512", c));
    }
    for (name, b) in &kernels {
        for (q, (p, v)) in a.iter().zip(b).enumerate() {
            for i in 0..n {
                assert_eq!(
                    p[i].to_bits(),
                    v[i].to_bits(),
                    "{name}: state {q}, particle {i}"
                );
            }
        }
    }
    let (prev, w) = (draw(9, 0.0, 1.0), draw(10, 0.0, 1.0));
    let portable = lane_sums_portable(&prev, &a[0], &a[1], &w);
    // SAFETY: the CPU has AVX2 (checked above).
    let mut sums = vec![("AVX2", unsafe { avx2::lane_sums(&prev, &a[0], &a[1], &w) })];
    if Level::detected() == Level::Avx512 {
        // SAFETY: the CPU has AVX-512 F (checked).
        sums.push(("AVX-512", unsafe {
            avx512::lane_sums(&prev, &a[0], &a[1], &w)
        }));
    }
    for (name, vector) in &sums {
        for (p, v) in portable.s.iter().zip(&vector.s) {
            for k in 0..LANES {
                assert_eq!(p[k].to_bits(), v[k].to_bits(), "{name}: lane {k}");
            }
        }
    }
}
