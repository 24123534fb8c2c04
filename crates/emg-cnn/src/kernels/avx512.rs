//! The f32 convolution on AVX-512F: weights packed once into 32-column panels, a register-tiled
//! micro-kernel of up to 14 output time steps x 32 filters, bias + activation (and, for the
//! emulated bf16 precision, rounding to bf16) fused into the last K block; K blocks outermost,
//! each micro-tile's A rows copied into an L1 block, the next K block prefetched into L2.
//!
//! At the bf16 precision the weights are stored as bf16 (half the bytes to stream, which is
//! what bounds this kernel), in pairs along K: `[panel][k / 2][32][k % 2]`, two cache lines
//! per K pair. A bf16 is the top half of the f32 it stands for, so the even weight of a pair
//! is the 32-bit lane shifted left by 16 and the odd one the lane with its low half cleared:
//! two integer instructions per 16 weights, then the same f32 FMAs in the same K order. The
//! results are bit for bit those of f32 weights rounded to bf16 (13 rows per micro-tile here:
//! four weight registers instead of two).
//!
//! The product is `out [M, N] = patches [M, K] * W [K, N]`, with `M` the output time steps,
//! `K = kernel * in_channels` and `N` the filters. Patch row `m` is the strided view of the
//! padded channels-last input starting at `m * stride * C` (no im2col copy); it is read by
//! broadcasts. `W` is packed per 32-filter panel as `[K, 32]` contiguous floats, so the
//! kernel streams the weights linearly. Each output element is one f32 FMA chain over `k`
//! in order, whatever the thread split: 1 and 2 threads give bit-identical results.

#![cfg(target_arch = "x86_64")]

use core::arch::x86_64::*;

/// Filters per packed panel: two AVX-512 registers.
pub(crate) const NR: usize = 32;
/// Most output rows per micro-tile: 2 x 14 accumulators + 2 weight registers + 1 broadcast.
pub(crate) const MR_MAX: usize = 14;
/// K block: a 16 KiB slice of one panel (with the packed A block and the prefetched lines, it
/// stays in the 48 KiB L1).
pub(crate) const KC: usize = 128;

/// Most output rows per micro-tile with bf16 weights: 2 x 13 accumulators + 2 packed pairs + 2
/// widened weights + the high-half mask + 1 broadcast: all 32 registers.
pub(crate) const MR_MAX_BF16: usize = 13;

/// K steps ahead at which the micro-kernel prefetches its weights into L1.
const PF_AHEAD: usize = 16;

/// One cache line of floats.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
pub(crate) struct Line(pub(crate) [f32; 16]);

/// A conv layer's weights as `ceil(N / 32)` panels of `[K, 32]` floats (columns past `N` zero),
/// or, rounded to bf16, of `[ceil(K / 2), 32, 2]` bf16 (a missing last K zero).
#[derive(Clone)]
pub(crate) struct PackedF32 {
    pub(crate) k: usize,
    pub(crate) n: usize,
    /// bf16 pairs instead of floats.
    bf16: bool,
    data: Vec<Line>,
}

impl std::fmt::Debug for PackedF32 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedF32").field("k", &self.k).field("n", &self.n).finish()
    }
}

impl PackedF32 {
    /// Packs `[k, n]` row-major weights; `round` stores them rounded to bf16 (the bf16
    /// precision), in K pairs. `None` if the allocation is refused.
    pub(crate) fn pack(weight: &[f32], k: usize, n: usize, round: bool) -> Option<PackedF32> {
        debug_assert_eq!(weight.len(), k * n);
        let panels = n.div_ceil(NR);
        // Per panel and K step two lines of floats; per K pair two lines of bf16 pairs.
        let steps = if round { k.div_ceil(2) } else { k };
        let lines = panels.checked_mul(steps)?.checked_mul(NR / 16)?;
        let mut data = Vec::new();
        data.try_reserve_exact(lines).ok()?;
        data.resize(lines, Line([0.0; 16]));
        for p in 0..panels {
            for kk in 0..k {
                let row = &weight[kk * n..(kk + 1) * n];
                for j in 0..NR.min(n - p * NR) {
                    let v = row[p * NR + j];
                    if round {
                        let line = &mut data[(p * steps + kk / 2) * 2 + j / 16];
                        // Lane j % 16 holds the pair (k even, k odd): low half, high half.
                        let lane = line.0[j % 16].to_bits();
                        let b = u32::from(crate::cpu::bf16_bits(v));
                        let lane = if kk % 2 == 0 { (lane & 0xFFFF_0000) | b } else { (lane & 0xFFFF) | (b << 16) };
                        line.0[j % 16] = f32::from_bits(lane);
                    } else {
                        data[(p * k + kk) * 2 + j / 16].0[j % 16] = v;
                    }
                }
            }
        }
        Some(PackedF32 { k, n, bf16: round, data })
    }

    /// Whether the panels hold bf16 pairs (the bf16 precision) rather than floats.
    pub(crate) fn is_bf16(&self) -> bool {
        self.bf16
    }

    /// The first panel's first line.
    pub(crate) fn as_ptr(&self) -> *const u8 {
        self.data.as_ptr() as *const u8
    }

    /// Bytes of one panel's weights per K step (two steps share a pair's lines when bf16).
    pub(crate) fn step_bytes(&self) -> usize {
        if self.bf16 {
            NR * 2
        } else {
            NR * 4
        }
    }

    /// Bytes of one panel.
    pub(crate) fn panel_bytes(&self) -> usize {
        if self.bf16 {
            self.k.div_ceil(2) * NR * 4
        } else {
            self.k * NR * 4
        }
    }

    pub(crate) fn panels(&self) -> usize {
        self.n.div_ceil(NR)
    }

    pub(crate) fn bytes(&self) -> usize {
        self.data.len() * 64
    }
}

/// One window of one convolution.
pub(crate) type ConvArgs = crate::kernels::job::ConvArgs<f32, *mut f32>;

/// Floats between the rows of a packed A block: one K block plus a cache line, so that the
/// rows of a micro-tile fall in different L1 sets (patch rows of a 512-channel, stride-2 layer
/// are exactly 4 KiB apart and would all share one set).
pub(crate) const LDA: usize = KC + 16;

/// Computes panels `[p0, p1)` of one window.
///
/// Loop order: K block, then micro-tile (its A rows copied into an L1-resident block), then
/// panel. The K block of every panel of this call (`(p1 - p0) * 16 KiB`) is reused from L2 by
/// every micro-tile, and while one K block is computed the next one is prefetched into L2,
/// spread over its micro-kernel calls, so the weight stream overlaps the arithmetic.
///
/// # Safety
/// AVX-512F must be present. `src` must be readable for `(m - 1) * src_row + k` floats, `dst`
/// writable for `(m - 1) * dst_row + n` floats (only columns of panels `[p0, p1)` below `n` are
/// written), `bias` readable for `n` floats.
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn conv(a: &ConvArgs, w: &PackedF32, p0: usize, p1: usize) {
    let n = w.n;
    let base = w.data.as_ptr() as *const u8;
    let (step, panel_bytes) = (w.step_bytes(), w.panel_bytes());
    let mut apack = [Line([0.0; 16]); MR_MAX * LDA / 16];
    let ap = apack.as_mut_ptr() as *mut f32;
    let masks = |p: usize| {
        let valid = (n - p * NR).min(NR);
        (crate::kernels::tiles::lanes(valid), crate::kernels::tiles::lanes(valid.saturating_sub(16)))
    };
    // SAFETY (all pointer arithmetic below): within the buffers the caller vouched for;
    // `apack` holds MR_MAX rows of LDA floats.
    unsafe {
        k_blocks(a, w, if w.bf16 { MR_MAX_BF16 } else { MR_MAX }, ap, p0, p1, |p, kb| {
            let (mask0, mask1) = masks(p);
            let col0 = p * NR;
            let panel = base.add(p * panel_bytes);
            let tile = Tile {
                a: ap,
                lda: LDA,
                b: panel.add(kb.kc0 * step),
                kc: kb.kc,
                c: a.dst.add(kb.row * a.dst_row + col0),
                ldc: a.dst_row,
                mask0,
                mask1,
                load_c: !kb.first,
                epilogue: kb.last.then(|| a.bias.add(col0)),
                relu: a.relu,
                round: a.round,
                pf: panel.wrapping_add((kb.kc0 + kb.kc) * step + kb.pf0 * 64),
                pf_lines: kb.pf1 - kb.pf0,
            };
            if w.bf16 {
                dispatch_bf16(kb.mr, &tile)
            } else {
                dispatch(kb.mr, &tile)
            }
        })
    }
}

/// Where one micro-tile call of a panel kernel stands in [`k_blocks`].
pub(crate) struct KBlock {
    /// The micro-tile's first output row and its rows (copied into the A block).
    pub(crate) row: usize,
    pub(crate) mr: usize,
    /// The K block's first step and depth, and whether it is the first or the last one.
    pub(crate) kc0: usize,
    pub(crate) kc: usize,
    pub(crate) first: bool,
    pub(crate) last: bool,
    /// The micro-tile's share `[pf0, pf1)` of the cache lines of each panel's next K block, to
    /// prefetch into L2.
    pub(crate) pf0: usize,
    pub(crate) pf1: usize,
}

/// The loop of both panel kernels (this one and AVX2's, on the same packed panels): K block
/// outermost, then micro-tile of at most `mr_max` rows (its A rows copied into `ap`, [`LDA`]
/// floats apart), then `panel(p, &block)` for each panel `p` of `[p0, p1)`.
///
/// # Safety
/// `a.src` readable as the kernels' `conv` says, `ap` writable for `mr_max` rows of [`LDA`]
/// floats.
#[inline(always)]
pub(crate) unsafe fn k_blocks(a: &ConvArgs, w: &PackedF32, mr_max: usize, ap: *mut f32, p0: usize, p1: usize, mut panel: impl FnMut(usize, &KBlock)) {
    let (k, m, step) = (w.k, a.m, w.step_bytes());
    let tiles = m.div_ceil(mr_max);
    let mut kc0 = 0;
    while kc0 < k {
        let kc = KC.min(k - kc0);
        let last = kc0 + kc == k;
        // Lines of the next K block of one panel, shared out among the micro-tiles.
        let next_lines = if last { 0 } else { (KC.min(k - kc0 - kc) * step).div_ceil(64) };
        let mut row = 0;
        for t in 0..tiles {
            let mr = m / tiles + usize::from(t < m % tiles);
            // SAFETY: rows of the window's input, as the caller vouched; `ap` holds `mr_max`
            // rows of LDA >= kc floats.
            unsafe {
                for i in 0..mr {
                    core::ptr::copy_nonoverlapping(a.src.add((row + i) * a.src_row + kc0), ap.add(i * LDA), kc);
                }
            }
            let block = KBlock { row, mr, kc0, kc, first: kc0 == 0, last, pf0: next_lines * t / tiles, pf1: next_lines * (t + 1) / tiles };
            for p in p0..p1 {
                panel(p, &block);
            }
            row += mr;
        }
        kc0 += kc;
    }
}

struct Tile {
    a: *const f32,
    lda: usize,
    /// This panel's weights at the K block's first step.
    b: *const u8,
    kc: usize,
    c: *mut f32,
    ldc: usize,
    mask0: u16,
    mask1: u16,
    load_c: bool,
    /// `Some(bias of this panel)` on the last K block: add it, activate, store final values.
    epilogue: Option<*const f32>,
    relu: bool,
    round: bool,
    /// First cache line to prefetch into L2 (part of this panel's next K block).
    pf: *const u8,
    /// Lines to prefetch, spread over the `kc` steps.
    pf_lines: usize,
}

#[target_feature(enable = "avx512f")]
unsafe fn dispatch(mr: usize, t: &Tile) {
    // SAFETY: forwarded from `conv`.
    unsafe { crate::kernels::tiles::by_rows!(mr, R => micro::<R>(t); 1 2 3 4 5 6 7 8 9 10 11 12 13 14) }
}

/// `MR` rows x 32 columns, `kc` deep.
#[target_feature(enable = "avx512f")]
unsafe fn micro<const MR: usize>(t: &Tile) {
    let mut c0 = [_mm512_setzero_ps(); MR];
    let mut c1 = [_mm512_setzero_ps(); MR];
    // SAFETY: every address is inside the buffers `conv` was given (masked at the N edge);
    // prefetches do not fault.
    unsafe {
        load_partial(t, &mut c0, &mut c1);
        let mut a = t.a;
        let mut b = t.b as *const f32;
        let mut l2 = crate::kernels::tiles::L2Spread::new(t.pf, t.pf_lines, t.kc);
        for _ in 0..t.kc {
            l2.step();
            // The weights a few steps ahead, from L2 into L1 (prefetches never fault, so running
            // past the block's end is harmless; the address is only computed, never read).
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PF_AHEAD * NR) as *const i8);
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PF_AHEAD * NR + 16) as *const i8);
            let b0 = _mm512_load_ps(b);
            let b1 = _mm512_load_ps(b.add(16));
            for i in 0..MR {
                let x = _mm512_set1_ps(*a.add(i * t.lda));
                c0[i] = _mm512_fmadd_ps(x, b0, c0[i]);
                c1[i] = _mm512_fmadd_ps(x, b1, c1[i]);
            }
            a = a.add(1);
            b = b.add(NR);
        }
        store(t, &mut c0, &mut c1);
    }
}

#[target_feature(enable = "avx512f")]
unsafe fn dispatch_bf16(mr: usize, t: &Tile) {
    // SAFETY: forwarded from `conv`.
    unsafe { crate::kernels::tiles::by_rows!(mr, R => micro_bf16::<R>(t); 1 2 3 4 5 6 7 8 9 10 11 12 13) }
}

/// [`micro`] on bf16 weight pairs: `MR` rows x 32 columns, `kc` deep (an odd `kc` only on a
/// layer's last K block, whose missing odd weight is zero).
#[target_feature(enable = "avx512f")]
unsafe fn micro_bf16<const MR: usize>(t: &Tile) {
    let mut c0 = [_mm512_setzero_ps(); MR];
    let mut c1 = [_mm512_setzero_ps(); MR];
    // SAFETY: as in `micro`; a pair's two lines lie inside the panel (packed to ceil(K / 2)
    // pairs), and the odd K past a row's end is never used (the loop stops at `kc`).
    unsafe {
        load_partial(t, &mut c0, &mut c1);
        let high = _mm512_set1_epi32(0xFFFF_0000_u32 as i32);
        let mut a = t.a;
        let mut b = t.b as *const __m512i;
        let pairs = t.kc.div_ceil(2);
        // `pf_lines` prefetches evenly over the block's pairs.
        let mut l2 = crate::kernels::tiles::L2Spread::new(t.pf, t.pf_lines, pairs);
        for q in 0..pairs {
            l2.step();
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PF_AHEAD) as *const i8);
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PF_AHEAD + 1) as *const i8);
            let x0 = _mm512_load_si512(b);
            let x1 = _mm512_load_si512(b.add(1));
            // K even: the low halves, moved up.
            let w0 = _mm512_castsi512_ps(_mm512_slli_epi32::<16>(x0));
            let w1 = _mm512_castsi512_ps(_mm512_slli_epi32::<16>(x1));
            for i in 0..MR {
                let x = _mm512_set1_ps(*a.add(i * t.lda));
                c0[i] = _mm512_fmadd_ps(x, w0, c0[i]);
                c1[i] = _mm512_fmadd_ps(x, w1, c1[i]);
            }
            if 2 * q + 1 < t.kc {
                // K odd: the high halves.
                let w0 = _mm512_castsi512_ps(_mm512_and_si512(x0, high));
                let w1 = _mm512_castsi512_ps(_mm512_and_si512(x1, high));
                for i in 0..MR {
                    let x = _mm512_set1_ps(*a.add(i * t.lda + 1));
                    c0[i] = _mm512_fmadd_ps(x, w0, c0[i]);
                    c1[i] = _mm512_fmadd_ps(x, w1, c1[i]);
                }
            }
            a = a.add(2);
            b = b.add(2);
        }
        store(t, &mut c0, &mut c1);
    }
}

/// The partial sums of the K blocks before this one (none on the first).
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn load_partial<const MR: usize>(t: &Tile, c0: &mut [__m512; MR], c1: &mut [__m512; MR]) {
    if t.load_c {
        for i in 0..MR {
            // SAFETY: rows of the micro-tile inside `dst`, masked at the N edge.
            unsafe {
                c0[i] = _mm512_maskz_loadu_ps(t.mask0, t.c.add(i * t.ldc));
                c1[i] = _mm512_maskz_loadu_ps(t.mask1, t.c.add(i * t.ldc + 16));
            }
        }
    }
}

/// Stores the sums: partial, or on the last K block with bias, activation and rounding.
#[inline]
#[target_feature(enable = "avx512f")]
unsafe fn store<const MR: usize>(t: &Tile, c0: &mut [__m512; MR], c1: &mut [__m512; MR]) {
    // SAFETY: as in `load_partial`; the bias holds `n` floats, masked.
    unsafe {
        if let Some(bias) = t.epilogue {
            let bias0 = _mm512_maskz_loadu_ps(t.mask0, bias);
            let bias1 = _mm512_maskz_loadu_ps(t.mask1, bias.add(16));
            for i in 0..MR {
                c0[i] = finish(_mm512_add_ps(c0[i], bias0), t.relu, t.round);
                c1[i] = finish(_mm512_add_ps(c1[i], bias1), t.relu, t.round);
            }
        }
        for i in 0..MR {
            _mm512_mask_storeu_ps(t.c.add(i * t.ldc), t.mask0, c0[i]);
            _mm512_mask_storeu_ps(t.c.add(i * t.ldc + 16), t.mask1, c1[i]);
        }
    }
}

/// Activation, then optional rounding to bf16 (kept as f32).
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn finish(v: __m512, relu: bool, round: bool) -> __m512 {
    let v = if relu { _mm512_max_ps(v, _mm512_setzero_ps()) } else { v };
    if round {
        _mm512_castsi512_ps(_mm512_slli_epi32::<16>(bf16_bits16(v)))
    } else {
        v
    }
}

/// Each lane rounded to bf16 (nearest, ties to even), the 16 bf16 bits in the low half of the
/// lane. NaN stays a (quiet) NaN.
#[inline]
#[target_feature(enable = "avx512f")]
pub(crate) fn bf16_bits16(v: __m512) -> __m512i {
    let bits = _mm512_castps_si512(v);
    let lsb = _mm512_and_si512(_mm512_srli_epi32::<16>(bits), _mm512_set1_epi32(1));
    let rounded = _mm512_add_epi32(bits, _mm512_add_epi32(lsb, _mm512_set1_epi32(0x7FFF)));
    let nan = _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v);
    let rounded = _mm512_mask_mov_epi32(rounded, nan, _mm512_or_si512(bits, _mm512_set1_epi32(0x0040_0000)));
    _mm512_srli_epi32::<16>(rounded)
}
