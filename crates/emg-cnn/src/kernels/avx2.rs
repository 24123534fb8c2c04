//! The f32 convolution on AVX2 + FMA, for x86_64 CPUs without AVX-512 (AMD Zen 1 to 3, Intel
//! Haswell to Alder Lake's P-cores with AVX-512 fused off): the same packed 32-filter panels as
//! the AVX-512F kernel ([`PackedF32`], shared by both through the model), read half a panel at
//! a time.
//!
//! Sixteen 256-bit registers hold a micro-tile of up to 6 output time steps x 16 filters: 12
//! accumulators, the two weight registers of one K step and one broadcast input. Half a panel
//! is one of the two cache lines of a K step, so a micro-tile streams every other line of its
//! panel and the other half reads the rest from L2 in the next call. Loop order as in the
//! AVX-512F kernel: K block outermost (every panel's K block of this call stays in L2 and the
//! next one is prefetched while it is computed), then micro-tile (its A rows copied into an L1
//! block), then panel and half.
//!
//! At the bf16 precision the panels hold bf16 pairs along K and each half-line is widened in
//! registers as the AVX-512F kernel does (even weight: the lane shifted left by 16, odd: the
//! lane's low half cleared): 5 rows per micro-tile, for the two packed and two widened weights.
//!
//! Each output element is one f32 FMA chain over `k` in order: the same sums as the AVX-512F
//! kernel's, so the two kernels give the same bits, and 1 and 2 threads give the same bits.

#![cfg(target_arch = "x86_64")]

use core::arch::x86_64::*;

use crate::kernels::avx512::{k_blocks, ConvArgs, Line, PackedF32, LDA, NR};

/// Filters per micro-tile: half a panel, two AVX2 registers.
const HALF: usize = 16;
/// Most output rows per micro-tile: 2 x 6 accumulators + 2 weight registers + 1 broadcast.
pub(crate) const MR_MAX: usize = 6;
/// Most output rows per micro-tile with bf16 weights: 2 x 5 accumulators + 2 packed pairs + 2
/// widened weights + 1 broadcast (the high-half mask is a memory operand).
pub(crate) const MR_MAX_BF16: usize = 5;
/// K steps ahead at which the micro-kernel prefetches its weights into L1.
const PF_AHEAD: usize = 16;

/// Computes panels `[p0, p1)` of one window.
///
/// # Safety
/// AVX2 and FMA must be present. `src` must be readable for `(m - 1) * src_row + k` floats,
/// `dst` writable for `(m - 1) * dst_row + n` floats (only columns of panels `[p0, p1)` below
/// `n` are written), `bias` readable for `n` floats.
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn conv(a: &ConvArgs, w: &PackedF32, p0: usize, p1: usize) {
    let n = w.n;
    let bf16 = w.is_bf16();
    let base = w.as_ptr();
    let (step, panel_bytes) = (w.step_bytes(), w.panel_bytes());
    let mut apack = [Line([0.0; 16]); MR_MAX * LDA / 16];
    let ap = apack.as_mut_ptr() as *mut f32;
    // SAFETY (all pointer arithmetic below): within the buffers the caller vouched for;
    // `apack` holds MR_MAX rows of LDA floats.
    unsafe {
        k_blocks(a, w, if bf16 { MR_MAX_BF16 } else { MR_MAX }, ap, p0, p1, |p, kb| {
            let panel = base.add(p * panel_bytes);
            for h in 0..NR / HALF {
                let col0 = p * NR + h * HALF;
                if col0 >= n {
                    break;
                }
                let tile = Tile {
                    a: ap,
                    b: panel.add(kb.kc0 * step + h * 64),
                    kc: kb.kc,
                    c: a.dst.add(kb.row * a.dst_row + col0),
                    ldc: a.dst_row,
                    valid: (n - col0).min(HALF),
                    load_c: !kb.first,
                    epilogue: kb.last.then(|| a.bias.add(col0)),
                    relu: a.relu,
                    round: a.round,
                    // The first half's calls prefetch the panel's next K block.
                    pf: panel.wrapping_add((kb.kc0 + kb.kc) * step + kb.pf0 * 64),
                    pf_lines: if h == 0 { kb.pf1 - kb.pf0 } else { 0 },
                };
                if bf16 {
                    crate::kernels::tiles::by_rows!(kb.mr, R => micro_bf16::<R>(&tile); 1 2 3 4 5)
                } else {
                    crate::kernels::tiles::by_rows!(kb.mr, R => micro::<R>(&tile); 1 2 3 4 5 6)
                }
            }
        })
    }
}

struct Tile {
    /// The packed A block (`LDA` floats per row).
    a: *const f32,
    /// This half-panel's weights at the K block's first step (one K step, or K pair, is 128
    /// bytes further).
    b: *const u8,
    kc: usize,
    c: *mut f32,
    ldc: usize,
    /// Columns of the 16 below `n`.
    valid: usize,
    load_c: bool,
    /// `Some(bias of these columns)` on the last K block: add it, activate, store final values.
    epilogue: Option<*const f32>,
    relu: bool,
    round: bool,
    /// First cache line to prefetch into L2 (part of this panel's next K block).
    pf: *const u8,
    /// Lines to prefetch, spread over the `kc` steps.
    pf_lines: usize,
}

/// Bytes between K steps (f32) or K pairs (bf16) of one half-panel: both lines of the step.
const ROW_BYTES: usize = 128;

/// `MR` rows x 16 columns, `kc` deep.
#[target_feature(enable = "avx2,fma")]
unsafe fn micro<const MR: usize>(t: &Tile) {
    // SAFETY: every address is inside the buffers `conv` was given (masked at the N edge);
    // prefetches do not fault.
    unsafe {
        // The accumulators are a local array whose address never escapes (partial sums come in
        // and go out by value), so they live in registers: passed by reference to `store`,
        // LLVM kept a copy on the stack and wrote it after every FMA, half the speed here.
        let mut c = load_partial::<MR>(t);
        let mut a = t.a;
        let mut b = t.b;
        let mut l2 = crate::kernels::tiles::L2Spread::new(t.pf, t.pf_lines, t.kc);
        for _ in 0..t.kc {
            l2.step();
            // The weights a few steps ahead, from L2 into L1 (never faults: only an address).
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PF_AHEAD * ROW_BYTES) as *const i8);
            let b0 = _mm256_load_ps(b as *const f32);
            let b1 = _mm256_load_ps(b.add(32) as *const f32);
            for (i, ci) in c.iter_mut().enumerate() {
                let x = _mm256_broadcast_ss(&*a.add(i * LDA));
                ci[0] = _mm256_fmadd_ps(x, b0, ci[0]);
                ci[1] = _mm256_fmadd_ps(x, b1, ci[1]);
            }
            a = a.add(1);
            b = b.add(ROW_BYTES);
        }
        store(t, c);
    }
}

/// [`micro`] on bf16 weight pairs: `MR` rows x 16 columns, `kc` deep (an odd `kc` only on a
/// layer's last K block, whose missing odd weight is zero).
#[target_feature(enable = "avx2,fma")]
unsafe fn micro_bf16<const MR: usize>(t: &Tile) {
    // SAFETY: as in `micro`; a pair's line lies inside the panel (packed to ceil(K / 2)
    // pairs), and the odd K past a row's end is never used (the loop stops at `kc`).
    unsafe {
        let mut c = load_partial::<MR>(t);
        let high = _mm256_set1_epi32(0xFFFF_0000_u32 as i32);
        let mut a = t.a;
        let mut b = t.b;
        let pairs = t.kc.div_ceil(2);
        // `pf_lines` prefetches evenly over the block's pairs.
        let mut l2 = crate::kernels::tiles::L2Spread::new(t.pf, t.pf_lines, pairs);
        for q in 0..pairs {
            l2.step();
            _mm_prefetch::<_MM_HINT_T0>(b.wrapping_add(PF_AHEAD * ROW_BYTES) as *const i8);
            let x0 = _mm256_load_si256(b as *const __m256i);
            let x1 = _mm256_load_si256(b.add(32) as *const __m256i);
            // K even: the low halves, moved up.
            let w0 = _mm256_castsi256_ps(_mm256_slli_epi32::<16>(x0));
            let w1 = _mm256_castsi256_ps(_mm256_slli_epi32::<16>(x1));
            for (i, ci) in c.iter_mut().enumerate() {
                let x = _mm256_broadcast_ss(&*a.add(i * LDA));
                ci[0] = _mm256_fmadd_ps(x, w0, ci[0]);
                ci[1] = _mm256_fmadd_ps(x, w1, ci[1]);
            }
            if 2 * q + 1 < t.kc {
                // K odd: the high halves.
                let w0 = _mm256_castsi256_ps(_mm256_and_si256(x0, high));
                let w1 = _mm256_castsi256_ps(_mm256_and_si256(x1, high));
                for (i, ci) in c.iter_mut().enumerate() {
                    let x = _mm256_broadcast_ss(&*a.add(i * LDA + 1));
                    ci[0] = _mm256_fmadd_ps(x, w0, ci[0]);
                    ci[1] = _mm256_fmadd_ps(x, w1, ci[1]);
                }
            }
            a = a.add(2);
            b = b.add(ROW_BYTES);
        }
        store(t, c);
    }
}

/// Lane masks for the first `valid` of 16 columns: all ones where a column is below `n`.
#[inline]
#[target_feature(enable = "avx2")]
fn masks(valid: usize) -> [__m256i; 2] {
    let v = _mm256_set1_epi32(valid as i32);
    let lo = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    let hi = _mm256_setr_epi32(8, 9, 10, 11, 12, 13, 14, 15);
    [_mm256_cmpgt_epi32(v, lo), _mm256_cmpgt_epi32(v, hi)]
}

/// The partial sums of the K blocks before this one (zeros on the first).
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn load_partial<const MR: usize>(t: &Tile) -> [[__m256; 2]; MR] {
    let mut c = [[_mm256_setzero_ps(); 2]; MR];
    if !t.load_c {
        return c;
    }
    // SAFETY: rows of the micro-tile inside `dst`, masked at the N edge.
    unsafe {
        if t.valid == HALF {
            for (i, ci) in c.iter_mut().enumerate() {
                let row = t.c.add(i * t.ldc);
                *ci = [_mm256_loadu_ps(row), _mm256_loadu_ps(row.add(8))];
            }
        } else {
            let m = masks(t.valid);
            for (i, ci) in c.iter_mut().enumerate() {
                let row = t.c.add(i * t.ldc);
                *ci = [_mm256_maskload_ps(row, m[0]), _mm256_maskload_ps(row.add(8), m[1])];
            }
        }
    }
    c
}

/// Stores the sums: partial, or on the last K block with bias, activation and rounding.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn store<const MR: usize>(t: &Tile, mut c: [[__m256; 2]; MR]) {
    let m = masks(t.valid);
    // SAFETY: as in `load_partial`; the bias holds `n` floats, masked.
    unsafe {
        if let Some(bias) = t.epilogue {
            let b = [_mm256_maskload_ps(bias, m[0]), _mm256_maskload_ps(bias.add(8), m[1])];
            for ci in c.iter_mut() {
                for j in 0..2 {
                    ci[j] = finish(_mm256_add_ps(ci[j], b[j]), t.relu, t.round);
                }
            }
        }
        for (i, ci) in c.iter().enumerate() {
            let row = t.c.add(i * t.ldc);
            if t.valid == HALF {
                _mm256_storeu_ps(row, ci[0]);
                _mm256_storeu_ps(row.add(8), ci[1]);
            } else {
                _mm256_maskstore_ps(row, m[0], ci[0]);
                _mm256_maskstore_ps(row.add(8), m[1], ci[1]);
            }
        }
    }
}

/// Activation, then optional rounding to bf16 (nearest, ties to even; kept as f32; NaN stays
/// a quiet NaN), as the AVX-512 kernel's `finish`.
#[inline]
#[target_feature(enable = "avx2")]
pub(crate) fn finish(v: __m256, relu: bool, round: bool) -> __m256 {
    let v = if relu { _mm256_max_ps(v, _mm256_setzero_ps()) } else { v };
    if !round {
        return v;
    }
    let bits = _mm256_castps_si256(v);
    let lsb = _mm256_and_si256(_mm256_srli_epi32::<16>(bits), _mm256_set1_epi32(1));
    let rounded = _mm256_add_epi32(bits, _mm256_add_epi32(lsb, _mm256_set1_epi32(0x7FFF)));
    let quiet = _mm256_or_si256(bits, _mm256_set1_epi32(0x0040_0000));
    let nan = _mm256_castps_si256(_mm256_cmp_ps::<_CMP_UNORD_Q>(v, v));
    let rounded = _mm256_blendv_epi8(rounded, quiet, nan);
    _mm256_castsi256_ps(_mm256_and_si256(rounded, _mm256_set1_epi32(0xFFFF_0000_u32 as i32)))
}
