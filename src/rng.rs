//! Counter-based random numbers: every draw is a pure function of (key, counter), so a
//! job's numbers depend on its seed alone — not on thread count, chunking or order of
//! evaluation. The mixer is SplitMix64's finaliser, which passes BigCrush as a counter
//! generator.

use crate::simd::Level;

/// A stream of draws identified by a key (derived from a seed and a purpose).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stream {
    key: u64,
}

/// The golden-ratio increment of SplitMix64 (a counter's step) and its finaliser's two
/// multipliers; the vector draws in [`NormalTable::fill_at`] use the same three.
const GOLDEN: u64 = 0x9e37_79b9_7f4a_7c15;
const MIX1: u64 = 0xbf58_476d_1ce4_e5b9;
const MIX2: u64 = 0x94d0_49bb_1331_11eb;

#[inline(always)]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(MIX1);
    z = (z ^ (z >> 27)).wrapping_mul(MIX2);
    z ^ (z >> 31)
}

impl Stream {
    /// A stream for `seed` and a purpose tag (e.g. ROI index, "noise" vs "resample").
    pub fn new(seed: u64, purpose: u64) -> Self {
        Self {
            key: mix(mix(seed ^ GOLDEN).wrapping_add(purpose.wrapping_mul(0xd1b5_4a32_d192_ed03))),
        }
    }

    /// A sub-stream, e.g. one per frame.
    pub fn child(self, index: u64) -> Self {
        Self {
            key: mix(self.key ^ mix(index.wrapping_add(0x632b_e59b_d9b4_e019))),
        }
    }

    /// 64 random bits for `counter`.
    #[inline(always)]
    pub fn bits(self, counter: u64) -> u64 {
        mix(self.key.wrapping_add(counter.wrapping_mul(GOLDEN)))
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn uniform(self, counter: u64) -> f64 {
        (self.bits(counter) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A standard normal draw (Box–Muller on two 32-bit halves).
    #[inline]
    pub fn normal(self, counter: u64) -> f64 {
        let b = self.bits(counter);
        let u1 = ((b >> 32) as f64 + 0.5) * (1.0 / 4_294_967_296.0);
        let u2 = ((b & 0xffff_ffff) as f64) * (1.0 / 4_294_967_296.0);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// Entries of the normal table: 4096 × 4 bytes stays in L1 cache.
const TABLE_BITS: u32 = 12;
const TABLE_LEN: usize = 1 << TABLE_BITS;

/// A fast, table-driven standard normal for hot loops: 12 bits pick one of 4096 equally
/// likely quantiles of N(0, 1) (the centres of 4096 equal-probability bins; tails clipped
/// at ±3.7 σ, variance 0.9986). Ample for process noise, where only the spread matters.
pub struct NormalTable {
    table: Box<[f32; TABLE_LEN]>,
}

impl NormalTable {
    pub fn new() -> Self {
        let mut table = Box::new([0f32; TABLE_LEN]);
        for (i, v) in table.iter_mut().enumerate() {
            *v = inverse_normal_cdf((i as f64 + 0.5) / TABLE_LEN as f64) as f32;
        }
        Self { table }
    }

    /// Four normals from one 64-bit draw (its four 16-bit lanes, top 12 bits of each).
    #[inline(always)]
    pub fn four(&self, bits: u64) -> [f32; 4] {
        let lane = |k: u32| ((bits >> (16 * k + 16 - TABLE_BITS)) as usize) & (TABLE_LEN - 1);
        [
            self.table[lane(0)],
            self.table[lane(1)],
            self.table[lane(2)],
            self.table[lane(3)],
        ]
    }

    /// `four(stream.bits(base + i))` for i in 0..n, column q into `out[q][i]`: the
    /// particle filter's draws for a chunk, with the best kernels the CPU has.
    pub fn fill<const N: usize>(
        &self,
        stream: Stream,
        base: u64,
        n: usize,
        out: &mut [[f32; N]; 4],
    ) {
        self.fill_at(Level::detected(), stream, base, n, out);
    }

    /// [`Self::fill`] with kernels of at most `level` (the same bits at every level).
    /// With AVX2, eight counters at a time (the 64-bit products from 32-bit ones, the
    /// table read by gathers); with AVX-512, sixteen.
    pub fn fill_at<const N: usize>(
        &self,
        level: Level,
        stream: Stream,
        base: u64,
        n: usize,
        out: &mut [[f32; N]; 4],
    ) {
        assert!(n <= N);
        #[cfg(target_arch = "x86_64")]
        match level.min(Level::detected()) {
            // SAFETY: the CPU has AVX-512 F and DQ (the detected level says so).
            Level::Avx512 => return unsafe { self.fill_avx512(stream, base, n, out) },
            // SAFETY: the CPU has AVX2 (the detected level says so).
            Level::Avx2 => return unsafe { self.fill_avx2(stream, base, n, out) },
            Level::Portable => {}
        }
        self.fill_portable(stream, base, 0, n, out);
    }

    fn fill_portable<const N: usize>(
        &self,
        stream: Stream,
        base: u64,
        from: usize,
        n: usize,
        out: &mut [[f32; N]; 4],
    ) {
        for i in from..n {
            let q = self.four(stream.bits(base.wrapping_add(i as u64)));
            for (column, v) in out.iter_mut().zip(q) {
                column[i] = v;
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn fill_avx2<const N: usize>(
        &self,
        stream: Stream,
        base: u64,
        n: usize,
        out: &mut [[f32; N]; 4],
    ) {
        use std::arch::x86_64::*;
        // a · c mod 2^64 on four lanes, from 32×32 → 64-bit products.
        let mul = |a: __m256i, c: __m256i| {
            let lo = _mm256_mul_epu32(a, c);
            let cross = _mm256_add_epi64(
                _mm256_mul_epu32(_mm256_srli_epi64::<32>(a), c),
                _mm256_mul_epu32(a, _mm256_srli_epi64::<32>(c)),
            );
            _mm256_add_epi64(lo, _mm256_slli_epi64::<32>(cross))
        };
        let c1 = _mm256_set1_epi64x(MIX1 as i64);
        let c2 = _mm256_set1_epi64x(MIX2 as i64);
        let golden = _mm256_set1_epi64x(GOLDEN as i64);
        let key = _mm256_set1_epi64x(stream.key as i64);
        // The mixer's input key + counter · golden as a running sum, as in `fill_avx512`.
        let mix = |mut z: __m256i| {
            z = mul(_mm256_xor_si256(z, _mm256_srli_epi64::<30>(z)), c1);
            z = mul(_mm256_xor_si256(z, _mm256_srli_epi64::<27>(z)), c2);
            _mm256_xor_si256(z, _mm256_srli_epi64::<31>(z))
        };
        let mask = _mm256_set1_epi64x((TABLE_LEN - 1) as i64);
        // The low 32 bits of four 64-bit lanes into the low half.
        let low_dwords = _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6);
        let table = self.table.as_ptr();
        let full = n - n % 8;
        let start = |k: u64| {
            let c = |j: u64| base.wrapping_add(k + j) as i64;
            _mm256_add_epi64(key, mul(_mm256_setr_epi64x(c(0), c(1), c(2), c(3)), golden))
        };
        let (mut z_lo, mut z_hi) = (start(0), start(4));
        let eight = _mm256_set1_epi64x(GOLDEN.wrapping_mul(8) as i64);
        for b in (0..full).step_by(8) {
            let (lo, hi) = (mix(z_lo), mix(z_hi));
            z_lo = _mm256_add_epi64(z_lo, eight);
            z_hi = _mm256_add_epi64(z_hi, eight);
            macro_rules! column {
                ($q:literal) => {{
                    const SHIFT: i32 = 16 * $q + 16 - TABLE_BITS as i32;
                    let l = _mm256_and_si256(_mm256_srli_epi64::<SHIFT>(lo), mask);
                    let h = _mm256_and_si256(_mm256_srli_epi64::<SHIFT>(hi), mask);
                    let idx = _mm256_permute2x128_si256::<0x20>(
                        _mm256_permutevar8x32_epi32(l, low_dwords),
                        _mm256_permutevar8x32_epi32(h, low_dwords),
                    );
                    // SAFETY: every index is below TABLE_LEN, the table's length; b + 8 ≤ n ≤ N.
                    unsafe {
                        let v = _mm256_i32gather_ps::<4>(table, idx);
                        _mm256_storeu_ps(out[$q].as_mut_ptr().add(b), v);
                    }
                }};
            }
            column!(0);
            column!(1);
            column!(2);
            column!(3);
        }
        self.fill_portable(stream, base, full, n, out);
    }

    /// [`Self::fill_avx2`] with AVX-512: sixteen counters at a time, the 64-bit products
    /// in one instruction each.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq")]
    fn fill_avx512<const N: usize>(
        &self,
        stream: Stream,
        base: u64,
        n: usize,
        out: &mut [[f32; N]; 4],
    ) {
        use std::arch::x86_64::*;
        let c1 = _mm512_set1_epi64(MIX1 as i64);
        let c2 = _mm512_set1_epi64(MIX2 as i64);
        let golden = _mm512_set1_epi64(GOLDEN as i64);
        let key = _mm512_set1_epi64(stream.key as i64);
        // The mixer's input key + counter · golden, kept as a running sum: + 8 · golden per
        // eight counters (the same value mod 2^64, one multiplication fewer).
        let mix = |mut z: __m512i| {
            z = _mm512_mullo_epi64(_mm512_xor_si512(z, _mm512_srli_epi64::<30>(z)), c1);
            z = _mm512_mullo_epi64(_mm512_xor_si512(z, _mm512_srli_epi64::<27>(z)), c2);
            _mm512_xor_si512(z, _mm512_srli_epi64::<31>(z))
        };
        let mask = _mm512_set1_epi64((TABLE_LEN - 1) as i64);
        let lanes = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7);
        let mut z = _mm512_add_epi64(
            key,
            _mm512_mullo_epi64(
                _mm512_add_epi64(_mm512_set1_epi64(base as i64), lanes),
                golden,
            ),
        );
        let eight = _mm512_set1_epi64(GOLDEN.wrapping_mul(8) as i64);
        let table = self.table.as_ptr();
        let full = n - n % 16;
        for b in (0..full).step_by(16) {
            let lo = mix(z);
            z = _mm512_add_epi64(z, eight);
            let hi = mix(z);
            z = _mm512_add_epi64(z, eight);
            macro_rules! column {
                ($q:literal) => {{
                    const SHIFT: u32 = 16 * $q + 16 - TABLE_BITS;
                    let l = _mm512_and_si512(_mm512_srli_epi64::<SHIFT>(lo), mask);
                    let h = _mm512_and_si512(_mm512_srli_epi64::<SHIFT>(hi), mask);
                    let idx = _mm512_inserti64x4::<1>(
                        _mm512_castsi256_si512(_mm512_cvtepi64_epi32(l)),
                        _mm512_cvtepi64_epi32(h),
                    );
                    // SAFETY: every index is below TABLE_LEN, the table's length; b + 16 ≤ n ≤ N.
                    unsafe {
                        let v = _mm512_i32gather_ps::<4>(idx, table);
                        _mm512_storeu_ps(out[$q].as_mut_ptr().add(b), v);
                    }
                }};
            }
            column!(0);
            column!(1);
            column!(2);
            column!(3);
        }
        self.fill_portable(stream, base, full, n, out);
    }
}

impl Default for NormalTable {
    fn default() -> Self {
        Self::new()
    }
}

/// Acklam's rational approximation (relative error < 1.2e-9).
pub fn inverse_normal_cdf(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] = [
        -5.447609879822406e1,
        1.615858368580409e2,
        -1.556989798598866e2,
        6.680131188771972e1,
        -1.328068155288572e1,
    ];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [
        7.784695709041462e-3,
        3.224671290700398e-1,
        2.445134137142996,
        3.754408661907416,
    ];
    let low = 0.02425;
    if p < low {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - low {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        let q = (-2.0 * (1.0 - p).ln()).sqrt();
        -(((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_draws_have_unit_variance() {
        let s = Stream::new(7, 1);
        let n = 200_000;
        let (mut sum, mut sq) = (0.0, 0.0);
        for i in 0..n {
            let v = s.normal(i);
            sum += v;
            sq += v * v;
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        // Standard errors: 1/sqrt(n) = 0.0022 for the mean, sqrt(2/n) = 0.0032 for the variance.
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.015, "{var}");
    }

    #[test]
    fn the_table_matches_the_inverse_cdf() {
        let t = NormalTable::new();
        assert!((t.table[TABLE_LEN / 2] - 0.000306).abs() < 1e-5);
        assert!((inverse_normal_cdf(0.975) - 1.959964).abs() < 1e-6);
        assert!(inverse_normal_cdf(0.5).abs() < 1e-9);
        let mut sq = 0.0f64;
        for v in t.table.iter() {
            sq += (*v as f64).powi(2);
        }
        // Binning at 4096 quantiles loses a little of the tails' variance.
        assert!(
            (sq / TABLE_LEN as f64 - 1.0).abs() < 3e-3,
            "{}",
            sq / TABLE_LEN as f64
        );
    }

    #[test]
    fn streams_differ_by_seed_and_purpose() {
        assert_ne!(Stream::new(1, 0).bits(0), Stream::new(2, 0).bits(0));
        assert_ne!(Stream::new(1, 0).bits(0), Stream::new(1, 1).bits(0));
        assert_eq!(
            Stream::new(1, 0).child(5).bits(3),
            Stream::new(1, 0).child(5).bits(3)
        );
    }

    #[test]
    fn the_vector_fill_gives_the_table_draws_bits() {
        let table = NormalTable::new();
        let stream = Stream::new(3, 9).child(17);
        // 1003: not a multiple of 8, so the tail goes one at a time; a base near 2^32
        // checks the 64-bit products' carries.
        for base in [0u64, 5, (1 << 32) - 3, u64::MAX - 2000] {
            let mut kernels: Vec<(&str, Box<[[f32; 1003]; 4]>)> = Vec::new();
            for level in Level::available() {
                let mut v = Box::new([[0f32; 1003]; 4]);
                table.fill_at(level, stream, base, 1003, &mut v);
                kernels.push((level.name(), v));
            }
            for (name, fast) in &kernels {
                for i in 0..1003 {
                    let want = table.four(stream.bits(base.wrapping_add(i as u64)));
                    for q in 0..4 {
                        assert_eq!(
                            fast[q][i].to_bits(),
                            want[q].to_bits(),
                            "{name}: base {base}, {i}, {q}"
                        );
                    }
                }
            }
        }
    }
}
