//! The int8 convolution on AVX512_VNNI (`vpdpbusd`): unsigned 8-bit activations times signed
//! 8-bit weights, summed exactly in i32, then scaled back to f32 with bias + activation, for
//! the layers [`crate::Precision::Int8`] quantizes (see [`int8_layer`]).
//!
//! Why: on a CPU without AMX the convolution that dominates Table I (conv2, 71 % of its
//! operations) is bound by the f32 FMA rate. One `vpdpbusd` does 64 multiply-adds where an FMA
//! does 16; measured on an AVX-512 Xeon without AMX (Ice Lake server, one core, from
//! registers) it retires 264 G multiply-adds/s against the FMA's 101, and the weights stream a
//! quarter of f32's bytes.
//!
//! Quantization, symmetric, chosen so that nothing is ever clamped:
//! - weights per output filter and K group (512 K values: one tap of a 512-channel input):
//!   `q = round(w / s)`, `s = max |w| / 127` over the group (ties to even), packed once at
//!   load, so `|q| <= 127`. One scale per whole filter let the largest tap set every tap's
//!   step, and that rounding was most of the int8 path's disagreement with f32 (DESIGN.md);
//! - activations per window and layer: the layer's input is the output of a ReLU (never
//!   negative), `q = round(x / a)`, `a = max x / 255` over the window, computed from the f32
//!   values the previous layer wrote, so `q <= 255`. The zero padding stays exactly 0.
//! - each group's sum is exact in i32 (`512 * 255 * 127` fits), scaled by its filter's group
//!   scale and added in f32 in group order (`acc = sum_0 * s_0`, then `acc = sum_g * s_g + acc`
//!   fused), and `out = acc * a + bias_n`, activated in f32: both int8 kernels do exactly
//!   these operations, so they give the same bits.
//!
//! Layout: the weights of a 16-filter block are `ceil(K / 4)` rows of 64 bytes, row `r`
//! holding `[filter][k % 4]` for `k` in `4r .. 4r + 4`: exactly one `vpdpbusd` operand, which
//! adds `sum_j a[4i + j] * b[4i + j]` into i32 lane `i`. A patch row of the u8 activations is
//! read in place (row `m` at `m * stride * C` bytes), four bytes broadcast per K quad. The
//! micro-kernel holds up to 14 output rows x 32 filters (two blocks) in 28 accumulators. The
//! last quad of a row reads up to 3 bytes past the row's `K`, inside the window's buffer or its
//! zeroed [`SLACK`], against zero weights.

#![cfg(target_arch = "x86_64")]

use core::arch::x86_64::*;

use crate::spec::ConvPlan;

/// K values per `vpdpbusd` lane.
const KQ: usize = 4;
/// Filters per block: 16 i32 lanes.
pub(crate) const NT: usize = 16;
/// Zero bytes every window's u8 buffer carries past its end, for the K padding reads.
pub(crate) const SLACK: usize = 64;
/// K quads per weight-scale group (512 K values); its exact i32 sum is at most
/// `512 * 255 * 127`, far inside i32.
pub(crate) const GROUP_QUADS: usize = 128;
/// Fewest output rows for which a layer is quantized (see [`int8_layer`]).
pub(crate) const MIN_ROWS: usize = 32;
/// Most output rows per micro-tile: 2 x 14 accumulators + 2 weight registers + 1 broadcast.
const MR_MAX: usize = 14;

/// Whether [`crate::Precision::Int8`] computes this convolution in int8 (else in bf16, as
/// `Precision::Bf16` would): its input is the output of a ReLU convolution (never negative,
/// so unsigned 8 bits lose no sign; the network's input is raw signed EMG), and it reuses each
/// weight on at least [`MIN_ROWS`] output rows. That last
/// rule keeps int8 where the FMA rate bounds the layer (Table I: conv2, 50 rows, 71 % of the
/// operations) and bf16 rounding where the weight stream does (conv3-conv6, 25 rows and
/// fewer): every quantized layer adds error, and on the shipped model quantizing conv2 alone
/// agreed with f32 about as often as bf16 does, all five layers clearly less often (DESIGN.md).
pub(crate) fn int8_layer(c: &ConvPlan, input_from_relu_conv: bool) -> bool {
    input_from_relu_conv && c.out_time >= MIN_ROWS
}

/// One 64-byte weight row.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
pub(crate) struct Row([i8; 64]);

/// A conv layer's weights quantized to int8: `[N / 16][ceil(K / 4)]` rows, and one f32 scale
/// per filter and K group.
#[derive(Clone)]
pub(crate) struct PackedI8 {
    pub(crate) k: usize,
    pub(crate) n: usize,
    quads: usize,
    groups: usize,
    data: Vec<Row>,
    /// `[N / 16][groups][16]` (padded to whole blocks with zeros): `max |w| / 127` over the
    /// filter's K values in the group.
    scale: Vec<f32>,
}

impl std::fmt::Debug for PackedI8 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PackedI8").field("k", &self.k).field("n", &self.n).finish()
    }
}

impl PackedI8 {
    /// Quantizes and packs `[k, n]` row-major f32 weights (finite, as every loaded model's
    /// are). `None` if an allocation is refused.
    pub(crate) fn pack(k: usize, n: usize, weight: &[f32]) -> Option<PackedI8> {
        debug_assert_eq!(weight.len(), k * n);
        let quads = k.div_ceil(KQ);
        let groups = quads.div_ceil(GROUP_QUADS);
        let blocks = n.div_ceil(NT);
        let rows = blocks.checked_mul(quads)?;
        let mut data = Vec::new();
        data.try_reserve_exact(rows).ok()?;
        data.resize(rows, Row([0; 64]));
        let len = blocks.checked_mul(groups)?.checked_mul(NT)?;
        let mut scale = Vec::new();
        scale.try_reserve_exact(len).ok()?;
        scale.resize(len, 0.0f32);
        let at = |col: usize, g: usize| ((col / NT) * groups + g) * NT + col % NT;
        let group_k = GROUP_QUADS * KQ;
        for col in 0..n {
            for g in 0..groups {
                let max = (g * group_k..k.min((g + 1) * group_k)).map(|kk| weight[kk * n + col].abs()).fold(0.0f32, f32::max);
                scale[at(col, g)] = max / 127.0;
            }
        }
        for kk in 0..k {
            for col in 0..n {
                let s = scale[at(col, kk / group_k)] as f64;
                // In f64; |w| <= max, so |w / s| <= 127 up to the rounding of `s` itself, which
                // the clamp absorbs. (Where `s` is subnormal, that rounding is coarse: a group
                // whose largest |w| is below about 1e-41 loses up to that much, or is all 0.)
                let q = if s > 0.0 { (weight[kk * n + col] as f64 / s).round_ties_even().clamp(-127.0, 127.0) } else { 0.0 };
                data[(col / NT) * quads + kk / KQ].0[(col % NT) * KQ + kk % KQ] = q as i8;
            }
        }
        Some(PackedI8 { k, n, quads, groups, data, scale })
    }

    /// 16-filter blocks.
    pub(crate) fn blocks(&self) -> usize {
        self.n.div_ceil(NT)
    }

    pub(crate) fn bytes(&self) -> usize {
        self.data.len() * 64 + self.scale.len() * 4
    }

    /// 64-byte rows (K quads) per block.
    pub(crate) fn quads(&self) -> usize {
        self.quads
    }

    /// The 16 scales of block `blk`'s filters in K group `g` (zero past `n`).
    pub(crate) fn group_scales(&self, blk: usize, g: usize) -> &[f32] {
        &self.scale[(blk * self.groups + g) * NT..][..NT]
    }

    /// Block `blk`'s first row.
    pub(crate) fn block(&self, blk: usize) -> *const Row {
        debug_assert!(blk < self.blocks());
        self.data[blk * self.quads..].as_ptr()
    }
}

/// The factors that take a window's values to levels, `q = round((x * pre) * inv)`: `pre` an
/// exact power of two (1, or 2^64 where `255 / max` would overflow f32: a largest value below
/// 1e-30, which would make every positive value level 255), `inv = 255 / (max * pre)`. Both
/// int8 quantizers use it, so that they give the same levels.
pub(crate) fn level_factors(max: f32) -> (f32, f32) {
    let pre = if max < 1e-30 { 18_446_744_073_709_551_616.0 } else { 1.0 };
    (pre, 255.0 / (max * pre))
}

/// Quantizes one window's activations (`src`, never negative: a ReLU's output, zero padding
/// included) to u8 in `dst` (same length) and returns the scale `a` (`x ~ q * a`): `max / 255`,
/// 0 when every value is 0, NaN when a value is not finite. With a NaN scale the layer's sums
/// are NaN before the activation, which a ReLU turns into 0 (`max(NaN, 0)` is 0 on every
/// AVX-512 path, f32 included); nothing non-finite is quantized as if it were a number.
///
/// # Safety
/// AVX-512F must be present.
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn quantize(src: &[f32], dst: &mut [u8]) -> f32 {
    debug_assert_eq!(src.len(), dst.len());
    let n = src.len();
    let mut vmax = _mm512_setzero_ps();
    let mut bad: u16 = 0;
    let big = _mm512_set1_ps(f32::MAX);
    // SAFETY: every load is inside `src` (masked for the tail), every store inside `dst`.
    unsafe {
        let p = src.as_ptr();
        let mut i = 0;
        while i < n {
            let mask = crate::kernels::tiles::lanes(n - i);
            let v = _mm512_maskz_loadu_ps(mask, p.add(i));
            bad |= _mm512_cmp_ps_mask::<_CMP_UNORD_Q>(v, v) | _mm512_cmp_ps_mask::<_CMP_GT_OQ>(v, big);
            vmax = _mm512_max_ps(vmax, v);
            i += 16;
        }
        let max = _mm512_reduce_max_ps(vmax);
        if bad != 0 {
            dst.fill(0);
            return f32::NAN;
        }
        if max <= 0.0 {
            dst.fill(0);
            return 0.0;
        }
        let (pre, inv) = level_factors(max);
        let (pre, inv) = (_mm512_set1_ps(pre), _mm512_set1_ps(inv));
        let d = dst.as_mut_ptr();
        let mut i = 0;
        while i < n {
            let mask = crate::kernels::tiles::lanes(n - i);
            let v = _mm512_mul_ps(_mm512_maskz_loadu_ps(mask, p.add(i)), pre);
            // Nearest, ties to even (the default MXCSR rounding); x * 255 / max <= 255 up to
            // one rounding, and the unsigned saturation keeps that one ulp at 255.
            let q = _mm512_cvtps_epi32(_mm512_max_ps(_mm512_mul_ps(v, inv), _mm512_setzero_ps()));
            _mm512_mask_cvtusepi32_storeu_epi8(d.add(i) as *mut i8, mask, q);
            i += 16;
        }
        max / 255.0
    }
}

/// One window of one int8 convolution (its `scale` from [`quantize`]).
pub(crate) type ConvArgs = crate::kernels::job::ConvArgs<u8, *mut f32>;

crate::kernels::tiles::block_kernel! {
    /// Computes 16-filter blocks `[b0, b1)` of one window, two blocks at a time.
    ///
    /// # Safety
    /// AVX-512F and AVX512_VNNI must be present. `src` must be readable for
    /// `(m - 1) * src_row + ceil(k / 4) * 4` bytes, the destination writable for
    /// `(m - 1) * dst_row + n` floats (only the columns of blocks `[b0, b1)` below `n` are
    /// written), `bias` readable for `n` floats.
    features = "avx512f,avx512vnni",
    weights = PackedI8,
    rows = 1 2 3 4 5 6 7 8 9 10 11 12 13 14
}

/// `MR` rows x 16 (or, `TWO`, 32) filters over the whole (padded) K, one K group at a time.
#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn micro<const MR: usize, const TWO: bool>(t: &Tile) {
    for g in 0..t.w.groups {
        let (q0, q1) = (g * GROUP_QUADS, t.w.quads.min((g + 1) * GROUP_QUADS));
        // SAFETY: forwarded from `conv`'s caller.
        unsafe { group::<MR, TWO>(t, g, q0, q1) };
    }
}

/// K group `g` (quads `[q0, q1)`) for `MR` rows of block `blk` (and `blk + 1` where `TWO`):
/// the exact i32 sums in registers, then [`store`]. (One call per group, so that the
/// accumulators stay in registers: a group loop around this one spilled them.)
///
/// # Safety
/// Every read is inside the window's buffer (and its slack) or the blocks of the packed
/// weights, as `conv`'s caller vouched.
#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn group<const MR: usize, const TWO: bool>(t: &Tile, g: usize, q0: usize, q1: usize) {
    let mut c0 = [_mm512_setzero_si512(); MR];
    let mut c1 = [_mm512_setzero_si512(); MR];
    // SAFETY: as the caller vouched.
    unsafe {
        let mut w0p = (t.w.block(t.blk) as *const __m512i).add(q0);
        let mut w1p = if TWO { (t.w.block(t.blk + 1) as *const __m512i).add(q0) } else { w0p };
        // Patch rows start `stride * C` bytes apart: a pointer per row, each read as
        // unaligned 4-byte quads.
        let mut rows = [core::ptr::null::<i32>(); MR];
        for (i, r) in rows.iter_mut().enumerate() {
            *r = t.a.src.add((t.row + i) * t.a.src_row) as *const i32;
        }
        for q in q0..q1 {
            let w0 = _mm512_load_si512(w0p);
            let w1 = if TWO { _mm512_load_si512(w1p) } else { w0 };
            for i in 0..MR {
                let x = _mm512_set1_epi32(rows[i].add(q).read_unaligned());
                c0[i] = _mm512_dpbusd_epi32(c0[i], x, w0);
                if TWO {
                    c1[i] = _mm512_dpbusd_epi32(c1[i], x, w1);
                }
            }
            w0p = w0p.add(1);
            w1p = w1p.add(1);
        }
        store::<MR>(t, t.blk, g, &c0);
        if TWO {
            store::<MR>(t, t.blk + 1, g, &c1);
        }
    }
}

/// Adds K group `g`'s sums of `MR` rows of filter block `blk`, scaled, to the sums of the
/// groups before (kept as f32 in the output), and stores them, or after the last group the
/// scaled, biased and activated outputs.
#[target_feature(enable = "avx512f")]
unsafe fn store<const MR: usize>(t: &Tile, blk: usize, g: usize, acc: &[__m512i; MR]) {
    let a = t.a;
    let col0 = blk * NT;
    let valid = (t.w.n - col0).min(NT);
    let mask = crate::kernels::tiles::lanes(valid);
    let last = g + 1 == t.w.groups;
    // SAFETY: masked to the valid columns; rows within `m`; the scales are padded to blocks.
    unsafe {
        let scale = _mm512_loadu_ps(t.w.group_scales(blk, g).as_ptr());
        let bias = _mm512_maskz_loadu_ps(mask, a.bias.add(col0));
        let a_scale = _mm512_set1_ps(a.scale);
        for (i, v) in acc.iter().enumerate() {
            let out = a.dst.add((t.row + i) * a.dst_row + col0);
            let x = _mm512_cvtepi32_ps(*v);
            let sum = if g == 0 { _mm512_mul_ps(x, scale) } else { _mm512_fmadd_ps(x, scale, _mm512_maskz_loadu_ps(mask, out)) };
            let v = if last { crate::kernels::avx512::finish(_mm512_fmadd_ps(sum, a_scale, bias), a.relu, a.round) } else { sum };
            _mm512_mask_storeu_ps(out, mask, v);
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// K values per scale group.
    const GROUP_K: usize = GROUP_QUADS * KQ;

    /// A small deterministic generator (no dependency): values in [0, 1).
    pub(crate) fn unit(seed: &mut u64) -> f64 {
        *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn quantize_rounds_to_the_nearest_step_of_max_over_255() {
        if !crate::cpu::has_avx512f() {
            println!("skipped: this CPU has no AVX-512F");
            return;
        }
        let mut seed = 1;
        for n in [2usize, 15, 16, 17, 100, 333] {
            let src: Vec<f32> = (0..n).map(|i| if i % 5 == 0 { 0.0 } else { (unit(&mut seed) * 3.0) as f32 }).collect();
            let mut dst = vec![7u8; n];
            // SAFETY: AVX-512F checked above.
            let a = unsafe { quantize(&src, &mut dst) };
            let max = src.iter().cloned().fold(0.0f32, f32::max);
            assert_eq!(a, max / 255.0);
            for (x, q) in src.iter().zip(&dst) {
                let exact = *x as f64 * 255.0 / max as f64;
                assert!((*q as f64 - exact).abs() <= 0.5 + 1e-4, "n {n}: {x} -> {q}, exact {exact}");
            }
            assert_eq!(dst.iter().copied().max(), Some(255));
        }
        let mut dst = [9u8; 20];
        assert_eq!(unsafe { quantize(&[0.0; 20], &mut dst) }, 0.0);
        assert_eq!(dst, [0; 20]);
        let mut src = [1.0f32; 20];
        src[19] = f32::INFINITY;
        assert!(unsafe { quantize(&src, &mut dst) }.is_nan());
    }

    /// One exact-product case for an int8 kernel: `[k, n]` weights that are exact multiples of
    /// their filter's group scale (so quantizing them loses nothing), packed, and random levels
    /// for `m` patch rows `src_row` apart (zero slack after them).
    pub(crate) struct ExactCase {
        pub(crate) k: usize,
        pub(crate) n: usize,
        pub(crate) m: usize,
        pub(crate) src_row: usize,
        qw: Vec<i32>,
        pub(crate) w: PackedI8,
        pub(crate) levels: Vec<u8>,
        pub(crate) bias: Vec<f32>,
    }

    impl ExactCase {
        pub(crate) fn new(seed: &mut u64, k: usize, n: usize, m: usize, src_row: usize) -> ExactCase {
            // A scale per filter and group, different in every group.
            let scale = |kk: usize, j: usize| 0.01 * (j + 1) as f32 * (1.0 + 0.75 * (kk / GROUP_K) as f32);
            let mut qw = vec![0i32; k * n];
            for (i, q) in qw.iter_mut().enumerate() {
                *q = (unit(seed) * 255.0) as i32 - 127;
                // Every group's largest |q| is 127, so its scale is recovered exactly.
                if (i / n).is_multiple_of(GROUP_K) {
                    *q = 127;
                }
            }
            let weight: Vec<f32> = (0..k * n).map(|i| qw[i] as f32 * scale(i / n, i % n)).collect();
            let w = PackedI8::pack(k, n, &weight).unwrap();
            for j in 0..n {
                for g in 0..w.groups {
                    let (got, s) = (w.group_scales(j / NT, g)[j % NT], scale(g * GROUP_K, j));
                    assert!((got - s).abs() <= 1e-6 * s, "filter {j} group {g}: scale {got} vs {s}");
                }
            }
            let len = (m - 1) * src_row + k;
            let mut levels = vec![0u8; len + SLACK];
            for v in levels[..len].iter_mut() {
                *v = (unit(seed) * 256.0) as u8;
            }
            let bias = (0..n).map(|j| j as f32 * 0.5 - 3.0).collect();
            ExactCase { k, n, m, src_row, qw, w, levels, bias }
        }

        /// `dst` (rows `dst_row` apart) against `sum_g (sum q_a q_w) * s_g * a_scale + bias`, to
        /// f32 rounding (of the terms' magnitudes: the group sums can cancel).
        pub(crate) fn check(&self, dst: &[f32], dst_row: usize, a_scale: f32) {
            let (k, n) = (self.k, self.n);
            for r in 0..self.m {
                for j in 0..n {
                    let (mut want, mut mag) = (self.bias[j] as f64, (self.bias[j] as f64).abs() + 1.0);
                    for g in 0..self.w.groups {
                        let sum: i64 = (g * GROUP_K..k.min((g + 1) * GROUP_K)).map(|kk| self.levels[r * self.src_row + kk] as i64 * self.qw[kk * n + j] as i64).sum();
                        let term = sum as f64 * self.w.group_scales(j / NT, g)[j % NT] as f64 * a_scale as f64;
                        want += term;
                        mag += term.abs();
                    }
                    let got = dst[r * dst_row + j] as f64;
                    assert!((got - want).abs() <= 1e-6 * mag, "k {k} n {n} row {r} filter {j}: {got} vs {want}");
                }
            }
        }
    }

    /// Each weight is within half a step of its filter's group scale, however much larger the
    /// filter's weights in another group are: a group of taps 1,000 times smaller than the
    /// first keeps its 8 bits (one scale per filter would round all of it to 0 or +-1).
    #[test]
    fn weights_are_quantized_per_filter_and_k_group() {
        let (k, n) = (GROUP_K * 2 + 100, 20);
        let mut seed = 5;
        let weight: Vec<f32> = (0..k * n).map(|i| ((unit(&mut seed) * 2.0 - 1.0) * if i / n < GROUP_K { 1.0 } else { 1e-3 }) as f32).collect();
        let w = PackedI8::pack(k, n, &weight).unwrap();
        assert_eq!(w.groups, 3);
        for kk in 0..k {
            for col in 0..n {
                let s = w.group_scales(col / NT, kk / GROUP_K)[col % NT];
                let max = (kk / GROUP_K * GROUP_K..k.min((kk / GROUP_K + 1) * GROUP_K)).map(|r| weight[r * n + col].abs()).fold(0.0f32, f32::max);
                assert_eq!(s, max / 127.0, "k {kk} filter {col}");
                let q = w.data[(col / NT) * w.quads + kk / KQ].0[(col % NT) * KQ + kk % KQ];
                let err = (q as f64 * s as f64 - weight[kk * n + col] as f64).abs();
                assert!(err <= 0.5 * s as f64 * (1.0 + 1e-6), "k {kk} filter {col}: {q} x {s} vs {}", weight[kk * n + col]);
            }
        }
    }

    /// Weights that are exact multiples of their group's scale and u8 activations make the
    /// int8 product exact: the kernel must give `sum_g (sum q_a q_w) * s_g * a + bias` to f32
    /// rounding.
    #[test]
    fn conv_computes_the_exact_int8_product() {
        if !crate::cpu::has_avx512vnni() {
            println!("skipped: this CPU has no AVX512_VNNI");
            return;
        }
        let mut seed = 7;
        for (k, n, m, src_row) in [(350usize, 50usize, 45usize, 100usize), (280, 40, 33, 80), (5, 3, 14, 3), (64, 16, 50, 64), (1100, 40, 20, 1100), (2049, 20, 7, 2049)] {
            let case = ExactCase::new(&mut seed, k, n, m, src_row);
            let mut dst = vec![f32::NAN; m * n];
            let a_scale = 0.003f32;
            let args = ConvArgs { src: case.levels.as_ptr(), src_row, scale: a_scale, m, dst: dst.as_mut_ptr(), dst_row: n, bias: case.bias.as_ptr(), relu: false, round: false };
            // SAFETY: AVX512_VNNI checked above; buffers sized per `conv`'s contract.
            unsafe { conv(&args, &case.w, 0, case.w.blocks()) };
            case.check(&dst, n, a_scale);
        }
    }
}
