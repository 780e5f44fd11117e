//! The weighing pass over one chunk of particles: the prediction of eq. 12, the map's
//! reading with the likelihood of eq. 17, and the f64 sums the estimate and the
//! resampler take, on the portable code or the vector kernels (the same bits).

pub(super) mod kernels;

#[cfg(target_arch = "x86_64")]
use kernels::{avx2, avx512};

use super::{Anchor, CHUNK, EdgeView, FilterParams, Sums};
use crate::rng::{NormalTable, Stream};
use crate::simd::Level;

/// The prediction of eq. 12 for one particle: velocity noise, the along-edge pull on the
/// velocity, the constant-velocity move with position noise, the pull on the position,
/// reflection into the ROI. `nrm` holds four standard normals. Shared by the chunked
/// filter and the scalar reference, so both compute the same bits.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn predict_one(
    p: &FilterParams,
    a: &Anchor,
    nrm: [f32; 4],
    x: &mut f32,
    y: &mut f32,
    vx: &mut f32,
    vy: &mut f32,
    width: f32,
    height: f32,
) {
    let mut ux = *vx + p.velocity_noise_px * nrm[2];
    let mut uy = *vy + p.velocity_noise_px * nrm[3];
    let sv = a.k * (ux * a.tx + uy * a.ty);
    ux -= sv * a.tx;
    uy -= sv * a.ty;
    let noise = p.position_noise();
    let mut px = *x + ux + noise * nrm[0];
    let mut py = *y + uy + noise * nrm[1];
    let sp = a.k * ((px - a.cx) * a.tx + (py - a.cy) * a.ty);
    px -= sp * a.tx;
    py -= sp * a.ty;
    *vx = ux;
    *vy = uy;
    *x = reflect(px, width);
    *y = reflect(py, height);
}

/// Lanes of the f64 sums in [`Weigh`]: particle i of a block adds to lane i mod LANES.
pub(super) const LANES: usize = 8;

/// One chunk's share of a step, in passes over its particles: the draws
/// ([`NormalTable::fill`]); the prediction; the weights; the f64 sums, in [`LANES`]
/// lanes. With AVX2 each pass runs eight particles per instruction (four f64 lanes for the
/// sums, the maps read by gathers), with AVX-512 sixteen (eight), else one at a time
/// ([`kernels`]); every level gives the same bits.
/// Each particle's arithmetic is exactly the scalar reference's, so the f32 states are
/// bit-identical to it on any CPU; only the order of the f64 sums differs (fixed by the
/// chunk, so not by the thread count).
pub(super) struct Weigh<'a> {
    pub(super) params: &'a FilterParams,
    pub(super) map: &'a EdgeView<'a>,
    pub(super) normals: &'a NormalTable,
    pub(super) draws: Stream,
    pub(super) predict: bool,
    pub(super) anchor: Anchor,
    pub(super) width: f32,
    pub(super) height: f32,
    pub(super) norm: f64,
    /// Index of the chunk's first particle.
    pub(super) base: usize,
    pub(super) kernels: Level,
}

/// The sums of [`Sums`], one lane per particle of a block.
#[derive(Default)]
pub(super) struct LaneSums {
    pub(super) s: [[f64; LANES]; 12],
}

impl Weigh<'_> {
    pub(super) fn run(
        &self,
        x: &mut [f32],
        y: &mut [f32],
        vx: &mut [f32],
        vy: &mut [f32],
        w: &mut [f32],
    ) -> Sums {
        #[cfg(target_arch = "x86_64")]
        match self.kernels.min(Level::detected()) {
            // SAFETY: the CPU has AVX-512 F and VL (the detected level says so).
            Level::Avx512 => return unsafe { avx512::run(self, x, y, vx, vy, w) },
            // SAFETY: the CPU has AVX2 (the detected level says so).
            Level::Avx2 => return unsafe { avx2::run(self, x, y, vx, vy, w) },
            Level::Portable => {}
        }
        self.blocks(
            x,
            y,
            vx,
            vy,
            w,
            (
                |nrm, x, y, vx, vy| self.predict_portable(nrm, x, y, vx, vy),
                |prev, x, y, w| weigh_portable(self.map, self.params, prev, x, y, w),
                lane_sums_portable,
            ),
        )
    }

    /// [`predict_one`] over a chunk, one particle at a time.
    pub(super) fn predict_portable(
        &self,
        nrm: &[[f32; CHUNK]; 4],
        x: &mut [f32],
        y: &mut [f32],
        vx: &mut [f32],
        vy: &mut [f32],
    ) {
        for i in 0..x.len() {
            predict_one(
                self.params,
                &self.anchor,
                [nrm[0][i], nrm[1][i], nrm[2][i], nrm[3][i]],
                &mut x[i],
                &mut y[i],
                &mut vx[i],
                &mut vy[i],
                self.width,
                self.height,
            );
        }
    }

    // The loops index several per-particle arrays in step; zipped iterators would hide it.
    #[allow(clippy::needless_range_loop)]
    #[inline(always)]
    pub(super) fn blocks(
        &self,
        x: &mut [f32],
        y: &mut [f32],
        vx: &mut [f32],
        vy: &mut [f32],
        w: &mut [f32],
        (move_, weigh, sum): (
            impl Fn(&[[f32; CHUNK]; 4], &mut [f32], &mut [f32], &mut [f32], &mut [f32]),
            impl Fn(&[f32], &[f32], &[f32], &mut [f32]),
            impl Fn(&[f32], &[f32], &[f32], &[f32]) -> LaneSums,
        ),
    ) -> Sums {
        let n = x.len().min(CHUNK);
        let (x, y, vx, vy, w) = (
            &mut x[..n],
            &mut y[..n],
            &mut vx[..n],
            &mut vy[..n],
            &mut w[..n],
        );
        // Pass 1, particle by particle with no branches and no calls: vectorisable.
        let mut prev = [0f32; CHUNK];
        if self.predict {
            // The draws first (integer hashing and table reads), then the arithmetic in a
            // loop of its own, which the compiler turns into vector code.
            let mut nrm = [[0f32; CHUNK]; 4];
            self.normals
                .fill_at(self.kernels, self.draws, self.base as u64, n, &mut nrm);
            move_(&nrm, x, y, vx, vy);
        }
        for i in 0..n {
            prev[i] = (w[i] as f64 * self.norm) as f32;
        }
        weigh(&prev[..n], x, y, w);
        // Pass 2: the f64 sums, one lane per particle of a block of LANES, then the tail.
        let full = n - n % LANES;
        let lanes = sum(&prev[..full], &x[..full], &y[..full], &w[..full]);
        let mut t = [0f64; 12];
        for (total, lane) in t.iter_mut().zip(&lanes.s) {
            *total = lane.iter().sum();
        }
        for i in full..n {
            for (total, v) in t.iter_mut().zip(terms(prev[i], x[i], y[i], w[i])) {
                *total += v;
            }
        }
        Sums {
            p: t[0],
            px: t[1],
            py: t[2],
            pxx: t[3],
            pyy: t[4],
            w: t[5],
            wx: t[6],
            wy: t[7],
            wxx: t[8],
            wyy: t[9],
            ww: t[10],
            wxy: t[11],
        }
    }
}

/// w[i] ← prev[i] · likelihood at (x[i], y[i]), one particle at a time.
#[inline(always)]
pub(super) fn weigh_portable(
    map: &EdgeView<'_>,
    params: &FilterParams,
    prev: &[f32],
    x: &[f32],
    y: &[f32],
    w: &mut [f32],
) {
    for i in 0..w.len() {
        w[i] = prev[i] * likelihood(params, map.sample(x[i], y[i]));
    }
}

/// Σ w over a chunk exactly as [`Weigh`] sums it (lanes, then the lanes in order, then
/// the tail): the chunk totals the scalar reference resamples with.
#[cfg(test)]
pub(super) fn chunk_total(w: &[f32]) -> f64 {
    let full = w.len() - w.len() % LANES;
    let mut lanes = [0f64; LANES];
    for b in (0..full).step_by(LANES) {
        for (k, lane) in lanes.iter_mut().enumerate() {
            *lane += w[b + k] as f64;
        }
    }
    let mut total: f64 = lanes.iter().sum();
    for &v in &w[full..] {
        total += v as f64;
    }
    total
}

/// The f64 sums of [`Sums`] over whole blocks of [`LANES`] particles, particle i adding to
/// lane i mod LANES (the prior's weight `prev`, the posterior's `w`).
#[allow(clippy::needless_range_loop)]
#[inline(always)]
pub(super) fn lane_sums_portable(prev: &[f32], x: &[f32], y: &[f32], w: &[f32]) -> LaneSums {
    let mut lanes = LaneSums::default();
    for b in (0..w.len() - w.len() % LANES).step_by(LANES) {
        for k in 0..LANES {
            let i = b + k;
            for (sum, v) in lanes.s.iter_mut().zip(terms(prev[i], x[i], y[i], w[i])) {
                sum[k] += v;
            }
        }
    }
    lanes
}

/// The twelve f64 terms one particle adds to the sums, in [`LaneSums`] order: the prior's
/// weight p, p·x, p·y, p·x², p·y², then the posterior's w, w·x, w·y, w·x², w·y², w²,
/// w·x·y. The vector kernels form the same products in the same order.
#[inline(always)]
pub(super) fn terms(prev: f32, x: f32, y: f32, w: f32) -> [f64; 12] {
    let (pd, xd, yd, wd) = (prev as f64, x as f64, y as f64, w as f64);
    [
        pd,
        pd * xd,
        pd * yd,
        pd * xd * xd,
        pd * yd * yd,
        wd,
        wd * xd,
        wd * yd,
        wd * xd * xd,
        wd * yd * yd,
        wd * wd,
        wd * xd * yd,
    ]
}

/// Reflects `v` into [0, limit).
#[inline(always)]
pub(super) fn reflect(v: f32, limit: f32) -> f32 {
    let r = v.abs();
    let r = if r >= limit {
        2.0 * limit - r - 1e-3
    } else {
        r
    };
    r.clamp(0.0, limit - 1e-3)
}

#[inline(always)]
pub(super) fn likelihood(params: &FilterParams, value: f32) -> f32 {
    let zeta = (params.target - value).abs();
    let d = zeta - params.mu;
    exp_nonpositive(-d * d * (0.5 / (params.sigma_rgb * params.sigma_rgb)))
}

/// e^x for x ≤ 0, to within 2 ulp of f32 (0 below −87): x = n·ln 2 + r with
/// |r| ≤ ln 2 / 2, e^r by its degree-7 Taylor polynomial, 2^n from the exponent bits.
/// Inline and branch-free, unlike the libm call it replaces (a fifth of the filter's
/// time); plain IEEE operations, so every machine computes the same bits.
#[inline(always)]
pub(super) fn exp_nonpositive(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 split so that n·LN2_HI is exact for the n that occur.
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    // Adding and subtracting 1.5·2^23 rounds to the nearest integer.
    const ROUND: f32 = 12_582_912.0;
    // min then max rather than clamp: a NaN comes out as 1, exactly as in the vector code.
    #[allow(clippy::manual_clamp)]
    let x = x.min(0.0).max(-87.0);
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = (x - n * LN2_HI) - n * LN2_LO;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}
