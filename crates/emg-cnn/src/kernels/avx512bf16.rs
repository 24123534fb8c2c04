//! The bf16 convolution on AVX512_BF16 (`vdpbf16ps`), for CPUs that have it without AMX
//! (Cooper Lake, AMD Zen 4 and 5): f32 accumulation in registers, bias + activation on the f32
//! sums, output rounded to bf16 when the next layer is a convolution, exactly as on AMX.
//!
//! It runs on the AMX path's data: the padded channels-last bf16 activations (patch row `m` at
//! `m * stride * C`, read in place) and the weights packed once as AMX B tiles
//! ([`PackedAmx`]). A B tile row is 16 filters x one pair of K values, `[n][k % 2]` in 64 bytes:
//! exactly one `vdpbf16ps` operand, which adds `a[2j] b[2j] + a[2j+1] b[2j+1]` into f32 lane
//! `j`. A block's tiles follow each other along K, so its weights are one linear stream of K / 2
//! such rows. The micro-kernel holds up to 14 output time steps x 32 filters (two blocks) in 28
//! accumulators; each K pair of a time step is one 4-byte broadcast of the activations.
//!
//! K padding: like the AMX kernel, the last pairs of a row read up to 31 bf16 past the row's
//! `K` values, inside the window's buffer and its zeroed slack, against zero weights.

#![cfg(target_arch = "x86_64")]

use core::arch::x86_64::*;

use crate::kernels::amx::{ConvArgs, Dst, PackedAmx, NT};

/// Most output rows per micro-tile: 2 x 14 accumulators + 2 weight registers + 1 broadcast.
const MR_MAX: usize = 14;

crate::kernels::tiles::block_kernel! {
    /// Computes 16-filter blocks `[b0, b1)` of one window, two blocks at a time.
    ///
    /// # Safety
    /// AVX-512F and AVX512_BF16 must be present. `src` must be readable for
    /// `(m - 1) * src_row + ceil(k / 32) * 32` values, the destination writable for
    /// `(m - 1) * dst_row + n` values (only the columns of blocks `[b0, b1)` below `n` are
    /// written), `bias` readable for `n` floats.
    features = "avx512f,avx512bf16",
    weights = PackedAmx,
    rows = 1 2 3 4 5 6 7 8 9 10 11 12 13 14
}

/// `MR` rows x 16 (or, `TWO`, 32) filters over the whole (padded) K.
#[target_feature(enable = "avx512f,avx512bf16")]
unsafe fn micro<const MR: usize, const TWO: bool>(t: &Tile) {
    let a = t.a;
    let mut c0 = [_mm512_setzero_ps(); MR];
    let mut c1 = [_mm512_setzero_ps(); MR];
    let pairs = t.w.k_tiles() * (crate::kernels::amx::KT / 2);
    // SAFETY: every read is inside the window's buffer (and its slack) or block `blk` (and
    // `blk + 1`) of the packed weights, as `conv`'s caller vouched.
    unsafe {
        let mut b0 = t.w.block(t.blk) as *const __m512i;
        let mut b1 = if TWO { t.w.block(t.blk + 1) as *const __m512i } else { b0 };
        // Patch rows start `stride * C` bf16 apart, which may be odd: a pointer per row, each
        // read as unaligned 4-byte pairs.
        let mut rows = [core::ptr::null::<u32>(); MR];
        for (i, r) in rows.iter_mut().enumerate() {
            *r = a.src.add((t.row + i) * a.src_row) as *const u32;
        }
        for kp in 0..pairs {
            let w0: __m512bh = core::mem::transmute(_mm512_load_si512(b0));
            let w1: __m512bh = if TWO { core::mem::transmute::<__m512i, __m512bh>(_mm512_load_si512(b1)) } else { w0 };
            for i in 0..MR {
                let x: __m512bh = core::mem::transmute::<__m512i, __m512bh>(_mm512_set1_epi32(rows[i].add(kp).read_unaligned() as i32));
                c0[i] = _mm512_dpbf16_ps(c0[i], x, w0);
                if TWO {
                    c1[i] = _mm512_dpbf16_ps(c1[i], x, w1);
                }
            }
            b0 = b0.add(1);
            b1 = b1.add(1);
        }
        store::<MR>(t, t.blk, &c0);
        if TWO {
            store::<MR>(t, t.blk + 1, &c1);
        }
    }
}

/// Bias, activation, conversion and store of `MR` rows of filter block `blk`.
#[target_feature(enable = "avx512f")]
unsafe fn store<const MR: usize>(t: &Tile, blk: usize, acc: &[__m512; MR]) {
    let a = t.a;
    let col0 = blk * NT;
    let valid = (t.w.n - col0).min(NT);
    let mask = crate::kernels::tiles::lanes(valid);
    // SAFETY: masked to the valid columns; rows within `m`.
    unsafe {
        let bias = _mm512_maskz_loadu_ps(mask, a.bias.add(col0));
        for (i, v) in acc.iter().enumerate() {
            let v = crate::kernels::avx512::finish(_mm512_add_ps(*v, bias), a.relu, false);
            let at = (t.row + i) * a.dst_row + col0;
            match a.dst {
                Dst::F32(d) => _mm512_mask_storeu_ps(d.add(at), mask, v),
                Dst::Bf16(d) => _mm512_mask_cvtepi32_storeu_epi16(d.add(at) as *mut i16, mask, crate::kernels::avx512::bf16_bits16(v)),
            }
        }
    }
}
