//! Systematic resampling by slots: each chunk finds its own share of the M pointers from
//! the cumulative weight at its start and copies its picks, in parallel, with the same
//! picks on every kernel level and thread count.

use crate::simd::Level;

/// A systematic resampling's plan. Pointer k is (u0 + k)·S/M; the number of pointers at
/// or below a cumulative weight C is `slots_below(C)` = ⌊C·M/S − u0⌋ + 1 (within
/// [0, M]), so particle j, whose weight spans (C_{j−1}, C_j], owns the slots from
/// `slots_below(C_{j−1})` to `slots_below(C_j)`. The cumulative weight runs per chunk:
/// C = the chunk's start (from the chunk totals the weighing pass summed) + the chunk's
/// own running sum, taken by blocks of [`SCAN`]. The two sums may differ in the last bits at
/// a chunk's end, so each chunk keeps to its own slots, [its start's slot, the next
/// chunk's): a slot past them is the next chunk's, and one its particles do not reach
/// takes its last particle. The scalar reference resamples with the same arithmetic.
pub(super) struct Resampling {
    /// Cumulative weight at each chunk's start.
    pub(super) starts: Vec<f64>,
    pub(super) scale: f64,
    pub(super) u0: f64,
    pub(super) m: usize,
    /// Each chunk's first slot, then M.
    pub(super) bounds: Vec<usize>,
    pub(super) kernels: Level,
}

impl Resampling {
    pub(super) fn new(chunk_totals: &[f64], u0: f64, m: usize, kernels: Level) -> Self {
        let mut starts = Vec::with_capacity(chunk_totals.len());
        let mut acc = 0.0;
        for t in chunk_totals {
            starts.push(acc);
            acc += t;
        }
        let mut plan = Resampling {
            starts,
            scale: m as f64 / acc,
            u0,
            m,
            bounds: Vec::new(),
            kernels: kernels.min(Level::detected()),
        };
        let mut bounds: Vec<usize> = std::iter::once(0)
            .chain(plan.starts[1..].iter().map(|&c| plan.slots_below(c)))
            .collect();
        bounds.push(m);
        plan.bounds = bounds;
        plan
    }

    /// `slots_below(C)`; the argument is above −1 (u0 < 1), so truncation is the floor,
    /// and a cast saturates at 0.
    #[inline(always)]
    pub(super) fn slots_below(&self, c: f64) -> usize {
        // Through i64, which x86 converts in one instruction (usize takes a branch); the
        // same value as `as usize` then `min(m)` for every input, NaN (0) included.
        ((c * self.scale - self.u0 + 1.0) as i64).clamp(0, self.m as i64) as usize
    }

    /// The ancestors of chunk `c`'s slots, into `out` (one per slot): every particle
    /// writes its index at its first slot, in order, so a slot ends with the last
    /// particle that starts there, the one whose weight reaches past it; slots no
    /// particle starts at (inside a heavy particle's run) take the index before them.
    /// Branch-free but for the end of the chunk's slots.
    #[cfg(test)]
    pub(super) fn ancestors(&self, c: usize, w: &[f32], first: u32, out: &mut [u32]) {
        self.first_slots(c, w, first, out);
        let mut running = first;
        for a in out.iter_mut() {
            running = running.max(*a);
            *a = running;
        }
    }

    /// Each particle's index at its first slot (0 elsewhere): [`Self::ancestors`] before
    /// the running maximum, which the filter takes while it copies. The whole blocks of
    /// [`SCAN`] particles go to the kernels, the rest one at a time.
    pub(super) fn first_slots(&self, c: usize, w: &[f32], first: u32, out: &mut [u32]) {
        let n = out.len();
        if n == 0 {
            return;
        }
        assert!(n < i32::MAX as usize && self.m < i32::MAX as usize);
        out.fill(0);
        let full = w.len() - w.len() % SCAN;
        let blocks = &w[..full];
        // The running weight after the whole blocks.
        let offset = match self.kernels {
            // SAFETY: the CPU has AVX-512 F and VL (the level is at most the detected one).
            #[cfg(target_arch = "x86_64")]
            Level::Avx512 => unsafe { self.slots_avx512(c, blocks, first, out) },
            // SAFETY: the CPU has AVX2 (the level is at most the detected one).
            #[cfg(target_arch = "x86_64")]
            Level::Avx2 => unsafe { self.slots_avx2(c, blocks, first, out) },
            _ => self.slots_portable(c, blocks, first, 0.0, out),
        };
        self.slots_portable(c, &w[full..], first + full as u32, offset, out);
    }

    /// [`Self::first_slots`] one particle at a time, for particles `first`… of chunk
    /// `c` whose running weight within the chunk starts at `offset`; returns it at their
    /// end. A last block shorter than [`SCAN`] is scanned as if zero-padded.
    pub(super) fn slots_portable(
        &self,
        c: usize,
        w: &[f32],
        first: u32,
        offset: f64,
        out: &mut [u32],
    ) -> f64 {
        let (lo, n, start) = (self.bounds[c], out.len(), self.starts[c]);
        let mut offset = offset;
        for (b, block) in w.chunks(SCAN).enumerate() {
            let (before, total) = block_scan(block);
            for (k, &within) in before[..block.len()].iter().enumerate() {
                let slot = self.slots_below(start + (offset + within)).wrapping_sub(lo);
                if slot < n {
                    out[slot] = first + (SCAN * b + k) as u32;
                }
            }
            offset += total;
        }
        offset
    }

    /// [`Self::slots_portable`] with AVX2: a block's scan and slots in two vectors of four
    /// f64 (the same operations), its writes one at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(super) fn slots_avx2(&self, c: usize, w: &[f32], first: u32, out: &mut [u32]) -> f64 {
        use std::arch::x86_64::*;
        const _: () = assert!(SCAN == 8);
        let (lo, n) = (self.bounds[c], out.len());
        let zero = _mm256_setzero_pd();
        // The eight lanes (l, h) shifted up by one lane, zero in.
        let shift1 = |l: __m256d, h: __m256d| {
            (
                _mm256_blend_pd::<0b0001>(_mm256_permute4x64_pd::<0b10_01_00_00>(l), zero),
                _mm256_blend_pd::<0b0001>(
                    _mm256_permute4x64_pd::<0b10_01_00_00>(h),
                    _mm256_permute4x64_pd::<0b11_11_11_11>(l),
                ),
            )
        };
        let (start, scale) = (_mm256_set1_pd(self.starts[c]), _mm256_set1_pd(self.scale));
        let (u0, one) = (_mm256_set1_pd(self.u0), _mm256_set1_pd(1.0));
        let (floor, m) = (_mm_setzero_si128(), _mm_set1_epi32(self.m as i32));
        let lo_i = _mm_set1_epi32(lo as i32);
        let mut offset = zero;
        let full = w.len() - w.len() % SCAN;
        for b in (0..full).step_by(SCAN) {
            let mut slots = [0u32; SCAN];
            // SAFETY: b + 8 ≤ full ≤ w.len(); the stores go to a local array of 8.
            unsafe {
                let l = _mm256_cvtps_pd(_mm_loadu_ps(w.as_ptr().add(b)));
                let h = _mm256_cvtps_pd(_mm_loadu_ps(w.as_ptr().add(b + 4)));
                let (sl, sh) = shift1(l, h);
                let (l, h) = (_mm256_add_pd(l, sl), _mm256_add_pd(h, sh));
                let (sl, sh) = (
                    _mm256_permute2f128_pd::<0x08>(l, l),
                    _mm256_permute2f128_pd::<0x21>(l, h),
                );
                let (l, h) = (_mm256_add_pd(l, sl), _mm256_add_pd(h, sh));
                let (l, h) = (_mm256_add_pd(l, zero), _mm256_add_pd(h, l));
                let (bl, bh) = shift1(l, h);
                for (k, before) in [bl, bh].into_iter().enumerate() {
                    let cum = _mm256_add_pd(start, _mm256_add_pd(offset, before));
                    let t = _mm256_add_pd(_mm256_sub_pd(_mm256_mul_pd(cum, scale), u0), one);
                    let slot = _mm_min_epi32(_mm_max_epi32(_mm256_cvttpd_epi32(t), floor), m);
                    _mm_storeu_si128(
                        slots.as_mut_ptr().add(4 * k) as *mut __m128i,
                        _mm_sub_epi32(slot, lo_i),
                    );
                }
                offset = _mm256_add_pd(offset, _mm256_permute4x64_pd::<0b11_11_11_11>(h));
            }
            for (k, &slot) in slots.iter().enumerate() {
                if (slot as usize) < n {
                    out[slot as usize] = first + (b + k) as u32;
                }
            }
        }
        _mm256_cvtsd_f64(offset)
    }

    /// [`Self::slots_portable`] with AVX-512, a block of [`SCAN`] particles per
    /// vector: the same scan, the same f64 operations, so the same slots; a block's
    /// writes go out by one scatter, whose overlapping lanes land in lane order, so a slot
    /// keeps the last particle that starts there, as in the one-at-a-time loop.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl")]
    pub(super) fn slots_avx512(&self, c: usize, w: &[f32], first: u32, out: &mut [u32]) -> f64 {
        use std::arch::x86_64::*;
        const _: () = assert!(SCAN == 8);
        let (lo, n) = (self.bounds[c], out.len());
        let zero = _mm512_setzero_pd();
        // Lane k takes lane k − d (0 below d): the scan's shifted copy.
        let shift = |v: __m512d, d: i32| -> __m512d {
            let (v, z) = (_mm512_castpd_si512(v), _mm512_castpd_si512(zero));
            _mm512_castsi512_pd(match d {
                1 => _mm512_alignr_epi64::<7>(v, z),
                2 => _mm512_alignr_epi64::<6>(v, z),
                _ => _mm512_alignr_epi64::<4>(v, z),
            })
        };
        let (start, scale) = (_mm512_set1_pd(self.starts[c]), _mm512_set1_pd(self.scale));
        let (u0, one) = (_mm512_set1_pd(self.u0), _mm512_set1_pd(1.0));
        let (m, lo_i, n_i) = (
            _mm256_set1_epi32(self.m as i32),
            _mm256_set1_epi32(lo as i32),
            _mm256_set1_epi32(n as i32),
        );
        let last = _mm512_set1_epi64(SCAN as i64 - 1);
        let mut index = _mm256_add_epi32(
            _mm256_set1_epi32(first as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        );
        let step = _mm256_set1_epi32(SCAN as i32);
        let mut offset = zero;
        let full = w.len() - w.len() % SCAN;
        for b in (0..full).step_by(SCAN) {
            // SAFETY: b + 8 ≤ full ≤ w.len(); the scatter writes only lanes whose slot is
            // below n = out.len() (the mask), as unsigned 32-bit indices.
            unsafe {
                let v = _mm512_cvtps_pd(_mm256_loadu_ps(w.as_ptr().add(b)));
                let v = _mm512_add_pd(v, shift(v, 1));
                let v = _mm512_add_pd(v, shift(v, 2));
                let v = _mm512_add_pd(v, shift(v, 4));
                let cum = _mm512_add_pd(start, _mm512_add_pd(offset, shift(v, 1)));
                let t = _mm512_add_pd(_mm512_sub_pd(_mm512_mul_pd(cum, scale), u0), one);
                let slot = _mm256_sub_epi32(_mm256_min_epi32(_mm512_cvttpd_epi32(t), m), lo_i);
                let inside = _mm256_cmplt_epu32_mask(slot, n_i);
                _mm256_mask_i32scatter_epi32::<4>(
                    out.as_mut_ptr() as *mut i32,
                    inside,
                    slot,
                    index,
                );
                offset = _mm512_add_pd(offset, _mm512_permutexvar_pd(last, v));
            }
            index = _mm256_add_epi32(index, step);
        }
        _mm512_cvtsd_f64(offset)
    }
}

/// Particles per block of the resampler's running weight.
pub(super) const SCAN: usize = 8;

/// The running weight before each particle of a block of up to [`SCAN`] (zero-padded),
/// and the block's total, taken the way a vector unit takes it: three steps of adding
/// the block shifted by 1, 2 and 4 lanes. The sums within a block do not wait on the
/// block before, so only one addition per block is on the critical path.
#[inline(always)]
pub(super) fn block_scan(block: &[f32]) -> ([f64; SCAN], f64) {
    const _: () = assert!(SCAN == 8);
    let a: [f64; SCAN] = match block.try_into() {
        Ok(full) => <[f32; SCAN]>::map(full, f64::from),
        Err(_) => std::array::from_fn(|k| block.get(k).map_or(0.0, |&w| w as f64)),
    };
    // Written out, so that every value stays in a register; + 0.0 where the vector unit
    // adds a lane shifted in from outside the block.
    let [a0, a1, a2, a3, a4, a5, a6, a7] = a;
    let (b0, b1, b2, b3) = (a0 + 0.0, a1 + a0, a2 + a1, a3 + a2);
    let (b4, b5, b6, b7) = (a4 + a3, a5 + a4, a6 + a5, a7 + a6);
    let (c0, c1, c2, c3) = (b0 + 0.0, b1 + 0.0, b2 + b0, b3 + b1);
    let (c4, c5, c6, c7) = (b4 + b2, b5 + b3, b6 + b4, b7 + b5);
    let (e0, e1, e2, e3) = (c0 + 0.0, c1 + 0.0, c2 + 0.0, c3 + 0.0);
    let (e4, e5, e6, e7) = (c4 + c0, c5 + c1, c6 + c2, c7 + c3);
    ([0.0, e0, e1, e2, e3, e4, e5, e6], e7)
}

/// The resampler's copy for one chunk's slots: `anc` holds each particle's index at its
/// first slot (see [`Resampling::first_slots`]); slot i takes the state of the running
/// maximum of `anc[..=i]` (at least `first`), from `src` (x, y, vx, vy) into `dst`.
pub(super) fn copy_picks(
    level: Level,
    first: u32,
    anc: &[u32],
    src: [&[f32]; 4],
    dst: [&mut [f32]; 4],
) {
    let m = src[0].len();
    assert!(src.iter().all(|s| s.len() == m) && dst.iter().all(|d| d.len() == anc.len()));
    assert!((first as usize) < m && m <= i32::MAX as usize);
    #[cfg(target_arch = "x86_64")]
    if level.min(Level::detected()) == Level::Avx512 {
        // SAFETY: the CPU has AVX-512 F and VL; the sources are m long (asserted), and
        // the kernel clamps its indices below m.
        unsafe { copy_picks_avx512(first, anc, src, dst) };
        return;
    }
    copy_picks_portable(first, anc, src, dst);
}

pub(super) fn copy_picks_portable(first: u32, anc: &[u32], src: [&[f32]; 4], dst: [&mut [f32]; 4]) {
    let n = anc.len();
    let [sx, sy, svx, svy] = src;
    let [ox, oy, ovx, ovy] = dst;
    let (ox, oy, ovx, ovy) = (&mut ox[..n], &mut oy[..n], &mut ovx[..n], &mut ovy[..n]);
    // Indices clamped below the sources' length, as in the vector copy: valid picks
    // always are, and the clamp lets the compiler drop the bounds checks.
    let last = sx.len() - 1;
    let (sx, sy, svx, svy) = (&sx[..=last], &sy[..=last], &svx[..=last], &svy[..=last]);
    let mut j = first as usize;
    for i in 0..n {
        j = j.max(anc[i] as usize);
        let k = j.min(last);
        ox[i] = sx[k];
        oy[i] = sy[k];
        ovx[i] = svx[k];
        ovy[i] = svy[k];
    }
}

/// [`copy_picks`] sixteen slots at a time: the running maximum by four shifted maxima
/// and a carry, the states read by gathers (at indices clamped below the sources'
/// length, which valid picks always are, so that a bad one cannot read outside them).
///
/// # Safety
/// The CPU has AVX-512 F and VL; the four sources have one length, at most `i32::MAX`,
/// and `first` is below it; each destination is `anc.len()` long.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
pub(super) unsafe fn copy_picks_avx512(
    first: u32,
    anc: &[u32],
    src: [&[f32]; 4],
    dst: [&mut [f32]; 4],
) {
    use std::arch::x86_64::*;
    let n = anc.len();
    let full = n - n % 16;
    let zero = _mm512_setzero_si512();
    let last = _mm512_set1_epi32(15);
    let mut running = _mm512_set1_epi32(first as i32);
    let top = _mm512_set1_epi32(src[0].len() as i32 - 1);
    let [ox, oy, ovx, ovy] = dst;
    for b in (0..full).step_by(16) {
        // SAFETY: b + 16 ≤ full ≤ n, the length of anc and of every destination; the
        // gathered indices are maxima of indices below the sources' length.
        unsafe {
            let a = _mm512_loadu_si512(anc.as_ptr().add(b) as *const _);
            let a = _mm512_max_epu32(a, _mm512_alignr_epi32::<15>(a, zero));
            let a = _mm512_max_epu32(a, _mm512_alignr_epi32::<14>(a, zero));
            let a = _mm512_max_epu32(a, _mm512_alignr_epi32::<12>(a, zero));
            let a = _mm512_max_epu32(a, _mm512_alignr_epi32::<8>(a, zero));
            let a = _mm512_max_epu32(a, running);
            running = _mm512_permutexvar_epi32(last, a);
            let a = _mm512_min_epu32(a, top);
            for (s, d) in src.iter().zip([&mut *ox, &mut *oy, &mut *ovx, &mut *ovy]) {
                let v = _mm512_i32gather_ps::<4>(a, s.as_ptr());
                _mm512_storeu_ps(d.as_mut_ptr().add(b), v);
            }
        }
    }
    // The tail one at a time, from the running maximum so far.
    let carry = _mm_cvtsi128_si32(_mm512_castsi512_si128(running)) as u32;
    copy_picks_portable(
        carry,
        &anc[full..],
        src,
        [
            &mut ox[full..],
            &mut oy[full..],
            &mut ovx[full..],
            &mut ovy[full..],
        ],
    );
}

/// `v` cut into consecutive slices at `bounds` (which start at 0 and end at v.len()).
pub(super) fn split_at_bounds<'a, T>(v: &'a mut [T], bounds: &[usize]) -> Vec<&'a mut [T]> {
    let mut out = Vec::with_capacity(bounds.len().saturating_sub(1));
    let mut rest = v;
    for pair in bounds.windows(2) {
        let (head, tail) = std::mem::take(&mut rest).split_at_mut(pair[1] - pair[0]);
        out.push(head);
        rest = tail;
    }
    out
}
