//! The bf16 convolution on AMX tiles (`asm!`: the AMX intrinsics are not stable), f32
//! accumulation, bias + activation on the f32 accumulators with AVX-512, output rounded to
//! bf16 when the next layer is a convolution.
//!
//! `out [M, N] = patches [M, K] * W [K, N]`: the A tiles are read straight from the padded
//! channels-last bf16 activations (row `m` at `m * stride * C`, the row stride given to
//! `tileloadd`), so there is no im2col copy here either. `W` is packed once into 16 x 64-byte
//! B tiles in the VNNI pair layout (`[k / 2][n][k % 2]`), 32 K x 16 filters each, K and N
//! zero-padded to 32 and 16. A window's rows go in chunks of up to 64 (four C tiles of 16
//! rows, the last one shorter); for each 16-filter block the whole K loop runs in one `asm!`
//! block with the C tiles resident, then the C tiles are stored and finished.
//!
//! K padding: the last A tile of a row reads up to 31 bf16 past the row's `K` values; they
//! lie in the same window's buffer (later time steps, or the 32 zeroed slack values every
//! window buffer carries) and meet zero weights.

#![cfg(target_arch = "x86_64")]

use core::arch::asm;
use core::arch::x86_64::*;

/// Tile register use: tmm0..tmm3 C (accumulators), tmm4 / tmm5 A (full 16-row tiles), tmm6 B,
/// tmm7 A of the last m-tile (its rows may be fewer than 16).
const ROWS: usize = 16;
/// K per tile: 32 bf16 = 64 bytes per row.
pub(crate) const KT: usize = 32;
/// N per tile: 16 f32 accumulators per row.
pub(crate) const NT: usize = 16;
/// Rows per chunk: four C tiles.
const CHUNK: usize = 4 * ROWS;
/// bf16 values every window buffer carries past its end (zeros), for the K padding reads.
pub(crate) const SLACK: usize = KT;

/// One 64-byte tile row.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
pub(crate) struct Row(pub(crate) [u16; 32]);

/// A conv layer's weights as B tiles: `[N / 16][K / 32]` tiles of 16 rows x 64 bytes.
#[derive(Clone)]
pub(crate) struct PackedAmx {
    pub(crate) k: usize,
    pub(crate) n: usize,
    kb: usize,
    data: Vec<Row>,
}

impl std::fmt::Debug for PackedAmx {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedAmx").field("k", &self.k).field("n", &self.n).finish()
    }
}

impl PackedAmx {
    /// Packs `[k, n]` row-major f32 weights, rounded to bf16. `None` if the allocation is
    /// refused.
    pub(crate) fn pack(weight: &[f32], k: usize, n: usize) -> Option<PackedAmx> {
        debug_assert_eq!(weight.len(), k * n);
        let kb = k.div_ceil(KT);
        let nb = n.div_ceil(NT);
        let rows = nb.checked_mul(kb)?.checked_mul(ROWS)?;
        let mut data = Vec::new();
        data.try_reserve_exact(rows).ok()?;
        data.resize(rows, Row([0; 32]));
        for kk in 0..k {
            let (tk, r, pair) = (kk / KT, (kk % KT) / 2, kk % 2);
            for col in 0..n {
                let (tn, j) = (col / NT, col % NT);
                data[(tn * kb + tk) * ROWS + r].0[2 * j + pair] = crate::cpu::bf16_bits(weight[kk * n + col]);
            }
        }
        Some(PackedAmx { k, n, kb, data })
    }

    /// [`PackedAmx::pack`] with the arguments in the order of `Model::per_conv`.
    pub(crate) fn pack_kn(k: usize, n: usize, weight: &[f32]) -> Option<PackedAmx> {
        Self::pack(weight, k, n)
    }

    /// 16-filter blocks.
    pub(crate) fn blocks(&self) -> usize {
        self.n.div_ceil(NT)
    }

    pub(crate) fn bytes(&self) -> usize {
        self.data.len() * 64
    }

    /// 32-deep K tiles per block (K padded to 32).
    pub(crate) fn k_tiles(&self) -> usize {
        self.kb
    }

    /// Start of 16-filter block `blk`: its `k_tiles()` B tiles, one after the other, i.e.
    /// `k_tiles() * 16` rows of 64 bytes, one per K pair.
    pub(crate) fn block(&self, blk: usize) -> *const u8 {
        debug_assert!(blk < self.blocks());
        self.data[blk * self.kb * ROWS..].as_ptr() as *const u8
    }
}

/// Where a convolution's outputs go.
#[derive(Clone, Copy)]
pub(crate) enum Dst {
    /// f32 (the next layer is dense, or this is the last one).
    F32(*mut f32),
    /// bf16 bits (the next layer is a convolution).
    Bf16(*mut u16),
}

impl crate::kernels::job::Dest for Dst {
    unsafe fn add(self, at: usize) -> Dst {
        // SAFETY: forwarded.
        unsafe {
            match self {
                Dst::F32(p) => Dst::F32(p.add(at)),
                Dst::Bf16(p) => Dst::Bf16(p.add(at)),
            }
        }
    }
}

/// One window of one convolution on the bf16 layout (`round` unused: `dst` says it).
pub(crate) type ConvArgs = crate::kernels::job::ConvArgs<u16, Dst>;

/// The 64-byte tile configuration (palette 1).
#[repr(C, align(64))]
struct TileConfig {
    palette: u8,
    start_row: u8,
    _reserved: [u8; 14],
    colsb: [u16; 16],
    rows: [u8; 16],
}

impl TileConfig {
    /// C tiles 0..mt (the last one `last` rows), A tiles 4 and 5 full, B tile 6, A tile 7 of
    /// `last` rows.
    fn new(mt: usize, last: usize) -> TileConfig {
        let mut c = TileConfig { palette: 1, start_row: 0, _reserved: [0; 14], colsb: [0; 16], rows: [0; 16] };
        for i in 0..mt {
            c.colsb[i] = 64;
            c.rows[i] = if i + 1 == mt { last as u8 } else { ROWS as u8 };
        }
        for i in [4, 5, 6] {
            c.colsb[i] = 64;
            c.rows[i] = ROWS as u8;
        }
        c.colsb[7] = 64;
        c.rows[7] = last as u8;
        c
    }
}

/// Stored accumulators of one chunk: 4 tiles x 16 rows x 16 f32.
#[repr(C, align(64))]
struct Acc([f32; CHUNK * NT]);

/// Computes 16-filter blocks `[b0, b1)` of one window.
///
/// # Safety
/// AMX must be usable (see [`crate::cpu::amx_usable`]) and AVX-512F present. `src` must be
/// readable for `(m - 1) * src_row + ceil(k / 32) * 32` values, the destination writable for
/// `(m - 1) * dst_row + n` values (only the columns of blocks `[b0, b1)` below `n` are
/// written), `bias` readable for `n` floats.
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn conv(a: &ConvArgs, w: &PackedAmx, b0: usize, b1: usize) {
    let mut acc = Acc([0.0; CHUNK * NT]);
    let lda = a.src_row * 2; // bytes
    let mut m0 = 0;
    while m0 < a.m {
        let mc = CHUNK.min(a.m - m0);
        let mt = mc.div_ceil(ROWS);
        let last = mc - (mt - 1) * ROWS;
        let cfg = TileConfig::new(mt, last);
        // SAFETY: AMX is usable; the configuration is valid for palette 1.
        unsafe { asm!("ldtilecfg [{}]", in(reg) &cfg as *const TileConfig, options(nostack, readonly)) };
        // SAFETY: the pointers stay within the buffers the caller vouched for.
        let a_at = |t: usize| unsafe { a.src.add((m0 + t * ROWS) * a.src_row) } as *const u8;
        for blk in b0..b1 {
            let b = unsafe { (w.data.as_ptr() as *const u8).add(blk * w.kb * ROWS * 64) };
            let c = acc.0.as_mut_ptr() as *mut u8;
            // SAFETY: A reads: `mt` tiles of up to 16 rows x 64 bytes per K step, within the
            // window's buffer and its slack; B reads: `kb` tiles of this block; C stores: the
            // `mt` x 1 KiB of `acc`.
            unsafe {
                match mt {
                    1 => kloop1(a_at(0), lda, b, w.kb, c),
                    2 => kloop2(a_at(0), a_at(1), lda, b, w.kb, c),
                    3 => kloop3(a_at(0), a_at(1), a_at(2), lda, b, w.kb, c),
                    _ => kloop4(a_at(0), a_at(1), a_at(2), a_at(3), lda, b, w.kb, c),
                }
            }
            // SAFETY: as in the caller's contract.
            unsafe { finish(a, &acc, m0, mc, blk, w.n) };
        }
        m0 += mc;
    }
    // SAFETY: AMX is usable; returns the tile state to its initial (unsaved) state.
    unsafe { asm!("tilerelease", options(nostack, nomem)) };
}

/// Bias, activation, conversion and store of rows `[m0, m0 + mc)` of filter block `blk`.
#[target_feature(enable = "avx512f")]
unsafe fn finish(a: &ConvArgs, acc: &Acc, m0: usize, mc: usize, blk: usize, n: usize) {
    let col0 = blk * NT;
    let valid = (n - col0).min(NT);
    let mask = crate::kernels::tiles::lanes(valid);
    // SAFETY: masked to the valid columns; rows within `m`.
    unsafe {
        let bias = _mm512_maskz_loadu_ps(mask, a.bias.add(col0));
        for r in 0..mc {
            let v = _mm512_add_ps(_mm512_load_ps(acc.0.as_ptr().add(r * NT)), bias);
            let v = if a.relu { _mm512_max_ps(v, _mm512_setzero_ps()) } else { v };
            let at = (m0 + r) * a.dst_row + col0;
            match a.dst {
                Dst::F32(d) => _mm512_mask_storeu_ps(d.add(at), mask, v),
                Dst::Bf16(d) => _mm512_mask_cvtepi32_storeu_epi16(d.add(at) as *mut i16, mask, crate::kernels::avx512::bf16_bits16(v)),
            }
        }
    }
}

// The K loops. `b` advances one 1 KiB B tile per step, every A pointer 64 bytes (32 bf16).
// C tiles are stored 1 KiB apart into the accumulator block, rows 64 bytes apart.

unsafe fn kloop1(a0: *const u8, lda: usize, b: *const u8, kb: usize, c: *mut u8) {
    // SAFETY: see `conv`.
    unsafe {
        asm!(
            "tilezero tmm0",
            "2:",
            "tileloadd tmm6, [{b} + {s64}*1]",
            "tileloadd tmm7, [{a0} + {lda}*1]",
            "tdpbf16ps tmm0, tmm7, tmm6",
            "add {a0}, 64",
            "add {b}, 1024",
            "dec {n}",
            "jnz 2b",
            "tilestored [{c} + {s64}*1], tmm0",
            a0 = inout(reg) a0 => _,
            b = inout(reg) b => _,
            n = inout(reg) kb => _,
            lda = in(reg) lda,
            s64 = in(reg) 64usize,
            c = in(reg) c,
            options(nostack),
        );
    }
}

unsafe fn kloop2(a0: *const u8, a1: *const u8, lda: usize, b: *const u8, kb: usize, c: *mut u8) {
    // SAFETY: see `conv`.
    unsafe {
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "2:",
            "tileloadd tmm6, [{b} + {s64}*1]",
            "tileloadd tmm4, [{a0} + {lda}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tileloadd tmm7, [{a1} + {lda}*1]",
            "tdpbf16ps tmm1, tmm7, tmm6",
            "add {a0}, 64",
            "add {a1}, 64",
            "add {b}, 1024",
            "dec {n}",
            "jnz 2b",
            "tilestored [{c} + {s64}*1], tmm0",
            "tilestored [{c} + {s64}*1 + 1024], tmm1",
            a0 = inout(reg) a0 => _,
            a1 = inout(reg) a1 => _,
            b = inout(reg) b => _,
            n = inout(reg) kb => _,
            lda = in(reg) lda,
            s64 = in(reg) 64usize,
            c = in(reg) c,
            options(nostack),
        );
    }
}

#[allow(clippy::too_many_arguments)]
unsafe fn kloop3(a0: *const u8, a1: *const u8, a2: *const u8, lda: usize, b: *const u8, kb: usize, c: *mut u8) {
    // SAFETY: see `conv`.
    unsafe {
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "2:",
            "tileloadd tmm6, [{b} + {s64}*1]",
            "tileloadd tmm4, [{a0} + {lda}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tileloadd tmm5, [{a1} + {lda}*1]",
            "tdpbf16ps tmm1, tmm5, tmm6",
            "tileloadd tmm7, [{a2} + {lda}*1]",
            "tdpbf16ps tmm2, tmm7, tmm6",
            "add {a0}, 64",
            "add {a1}, 64",
            "add {a2}, 64",
            "add {b}, 1024",
            "dec {n}",
            "jnz 2b",
            "tilestored [{c} + {s64}*1], tmm0",
            "tilestored [{c} + {s64}*1 + 1024], tmm1",
            "tilestored [{c} + {s64}*1 + 2048], tmm2",
            a0 = inout(reg) a0 => _,
            a1 = inout(reg) a1 => _,
            a2 = inout(reg) a2 => _,
            b = inout(reg) b => _,
            n = inout(reg) kb => _,
            lda = in(reg) lda,
            s64 = in(reg) 64usize,
            c = in(reg) c,
            options(nostack),
        );
    }
}

#[allow(clippy::too_many_arguments)]
unsafe fn kloop4(a0: *const u8, a1: *const u8, a2: *const u8, a3: *const u8, lda: usize, b: *const u8, kb: usize, c: *mut u8) {
    // SAFETY: see `conv`.
    unsafe {
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            "2:",
            "tileloadd tmm6, [{b} + {s64}*1]",
            "tileloadd tmm4, [{a0} + {lda}*1]",
            "tdpbf16ps tmm0, tmm4, tmm6",
            "tileloadd tmm5, [{a1} + {lda}*1]",
            "tdpbf16ps tmm1, tmm5, tmm6",
            "tileloadd tmm4, [{a2} + {lda}*1]",
            "tdpbf16ps tmm2, tmm4, tmm6",
            "tileloadd tmm7, [{a3} + {lda}*1]",
            "tdpbf16ps tmm3, tmm7, tmm6",
            "add {a0}, 64",
            "add {a1}, 64",
            "add {a2}, 64",
            "add {a3}, 64",
            "add {b}, 1024",
            "dec {n}",
            "jnz 2b",
            "tilestored [{c} + {s64}*1], tmm0",
            "tilestored [{c} + {s64}*1 + 1024], tmm1",
            "tilestored [{c} + {s64}*1 + 2048], tmm2",
            "tilestored [{c} + {s64}*1 + 3072], tmm3",
            a0 = inout(reg) a0 => _,
            a1 = inout(reg) a1 => _,
            a2 = inout(reg) a2 => _,
            a3 = inout(reg) a3 => _,
            b = inout(reg) b => _,
            n = inout(reg) kb => _,
            lda = in(reg) lda,
            s64 = in(reg) 64usize,
            c = in(reg) c,
            options(nostack),
        );
    }
}
