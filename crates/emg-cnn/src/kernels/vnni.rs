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
//! - weights per output filter: `q = round(w / s)`, `s = max |w| / 127` over the filter (ties
//!   to even), packed once at load, so `|q| <= 127`;
//! - activations per window and layer: the layer's input is the output of a ReLU (never
//!   negative), `q = round(x / a)`, `a = max x / 255` over the window, computed from the f32
//!   values the previous layer wrote, so `q <= 255`. The zero padding stays exactly 0.
//! - the sums are exact: `K * 255 * 127` fits in i32 for `K <=` [`MAX_K`] (larger layers keep
//!   bf16), and `out = sum * a * s_n + bias_n`, activated in f32.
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
/// The largest `K` whose sums cannot overflow i32: `K * 255 * 127 <= i32::MAX`.
pub(crate) const MAX_K: usize = i32::MAX as usize / (255 * 127);
/// Fewest output rows for which a layer is quantized (see [`int8_layer`]).
pub(crate) const MIN_ROWS: usize = 32;
/// Most output rows per micro-tile: 2 x 14 accumulators + 2 weight registers + 1 broadcast.
const MR_MAX: usize = 14;

/// Whether [`crate::Precision::Int8`] computes this convolution in int8 (else in bf16, as
/// `Precision::Bf16` would): its input is the output of a ReLU convolution (never negative,
/// so unsigned 8 bits lose no sign; the network's input is raw signed EMG), its `K` fits the
/// exact i32 sums, and it reuses each weight on at least [`MIN_ROWS`] output rows. That last
/// rule keeps int8 where the FMA rate bounds the layer (Table I: conv2, 50 rows, 71 % of the
/// operations) and bf16 rounding where the weight stream does (conv3-conv6, 25 rows and
/// fewer): every quantized layer adds error, and on the shipped model quantizing conv2 alone
/// agreed with f32 about as often as bf16 does, all five layers clearly less often (DESIGN.md).
pub(crate) fn int8_layer(c: &ConvPlan, input_from_relu_conv: bool) -> bool {
    input_from_relu_conv && c.kernel * c.in_channels <= MAX_K && c.out_time >= MIN_ROWS
}

/// One 64-byte weight row.
#[repr(C, align(64))]
#[derive(Clone, Copy)]
pub(crate) struct Row([i8; 64]);

/// A conv layer's weights quantized to int8: `[N / 16][ceil(K / 4)]` rows, and one f32 scale
/// per filter.
#[derive(Clone)]
pub(crate) struct PackedI8 {
    pub(crate) k: usize,
    pub(crate) n: usize,
    quads: usize,
    data: Vec<Row>,
    /// Per filter (padded to whole blocks with zeros): `max |w| / 127`.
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
        let blocks = n.div_ceil(NT);
        let rows = blocks.checked_mul(quads)?;
        let mut data = Vec::new();
        data.try_reserve_exact(rows).ok()?;
        data.resize(rows, Row([0; 64]));
        let mut scale = Vec::new();
        scale.try_reserve_exact(blocks * NT).ok()?;
        scale.resize(blocks * NT, 0.0f32);
        for (col, s) in scale.iter_mut().enumerate().take(n) {
            let max = (0..k).map(|kk| weight[kk * n + col].abs()).fold(0.0f32, f32::max);
            *s = max / 127.0;
        }
        for kk in 0..k {
            for col in 0..n {
                let s = scale[col] as f64;
                // In f64, so that a subnormal scale loses nothing; |w| <= max, so |w / s| <= 127
                // up to the rounding of `s` itself, which the clamp absorbs (it never moves a
                // value by more than that rounding).
                let q = if s > 0.0 { (weight[kk * n + col] as f64 / s).round_ties_even().clamp(-127.0, 127.0) } else { 0.0 };
                data[(col / NT) * quads + kk / KQ].0[(col % NT) * KQ + kk % KQ] = q as i8;
            }
        }
        Some(PackedI8 { k, n, quads, data, scale })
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

    /// Per filter, padded to whole blocks: `max |w| / 127`.
    pub(crate) fn scales(&self) -> &[f32] {
        &self.scale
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

/// `MR` rows x 16 (or, `TWO`, 32) filters over the whole (padded) K.
#[target_feature(enable = "avx512f,avx512vnni")]
unsafe fn micro<const MR: usize, const TWO: bool>(t: &Tile) {
    let a = t.a;
    let mut c0 = [_mm512_setzero_si512(); MR];
    let mut c1 = [_mm512_setzero_si512(); MR];
    // SAFETY: every read is inside the window's buffer (and its slack) or block `blk` (and
    // `blk + 1`) of the packed weights, as `conv`'s caller vouched.
    unsafe {
        let mut w0p = t.w.block(t.blk) as *const __m512i;
        let mut w1p = if TWO { t.w.block(t.blk + 1) as *const __m512i } else { w0p };
        // Patch rows start `stride * C` bytes apart: a pointer per row, each read as
        // unaligned 4-byte quads.
        let mut rows = [core::ptr::null::<i32>(); MR];
        for (i, r) in rows.iter_mut().enumerate() {
            *r = a.src.add((t.row + i) * a.src_row) as *const i32;
        }
        for q in 0..t.w.quads {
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
        store::<MR>(t, t.blk, &c0);
        if TWO {
            store::<MR>(t, t.blk + 1, &c1);
        }
    }
}

/// Scale, bias, activation and store of `MR` rows of filter block `blk`.
#[target_feature(enable = "avx512f")]
unsafe fn store<const MR: usize>(t: &Tile, blk: usize, acc: &[__m512i; MR]) {
    let a = t.a;
    let col0 = blk * NT;
    let valid = (t.w.n - col0).min(NT);
    let mask = crate::kernels::tiles::lanes(valid);
    // SAFETY: masked to the valid columns; rows within `m`; the scales are padded to blocks.
    unsafe {
        let bias = _mm512_maskz_loadu_ps(mask, a.bias.add(col0));
        let scale = _mm512_mul_ps(_mm512_loadu_ps(t.w.scale.as_ptr().add(col0)), _mm512_set1_ps(a.scale));
        for (i, v) in acc.iter().enumerate() {
            let v = _mm512_fmadd_ps(_mm512_cvtepi32_ps(*v), scale, bias);
            let v = crate::kernels::avx512::finish(v, a.relu, a.round);
            _mm512_mask_storeu_ps(a.dst.add((t.row + i) * a.dst_row + col0), mask, v);
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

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
    /// their filter's scale (so quantizing them loses nothing), packed, and random levels for
    /// `m` patch rows `src_row` apart (zero slack after them).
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
            let scales: Vec<f32> = (0..n).map(|j| 0.01 * (j + 1) as f32).collect();
            let mut qw = vec![0i32; k * n];
            for (i, q) in qw.iter_mut().enumerate() {
                *q = (unit(seed) * 255.0) as i32 - 127;
                // Every filter's largest |q| is 127, so its scale is recovered exactly.
                if i / n == 0 {
                    *q = 127;
                }
            }
            let weight: Vec<f32> = (0..k * n).map(|i| qw[i] as f32 * scales[i % n]).collect();
            let w = PackedI8::pack(k, n, &weight).unwrap();
            for (j, s) in scales.iter().enumerate() {
                assert!((w.scale[j] - s).abs() <= 1e-6 * s, "filter {j}: scale {} vs {s}", w.scale[j]);
            }
            let len = (m - 1) * src_row + k;
            let mut levels = vec![0u8; len + SLACK];
            for v in levels[..len].iter_mut() {
                *v = (unit(seed) * 256.0) as u8;
            }
            let bias = (0..n).map(|j| j as f32 * 0.5 - 3.0).collect();
            ExactCase { k, n, m, src_row, qw, w, levels, bias }
        }

        /// `dst` (rows `dst_row` apart) against `sum q_a q_w * a_scale * s + bias`, to f32 rounding.
        pub(crate) fn check(&self, dst: &[f32], dst_row: usize, a_scale: f32) {
            let (k, n) = (self.k, self.n);
            for r in 0..self.m {
                for j in 0..n {
                    let sum: i64 = (0..k).map(|kk| self.levels[r * self.src_row + kk] as i64 * self.qw[kk * n + j] as i64).sum();
                    let want = sum as f64 * a_scale as f64 * self.w.scale[j] as f64 + self.bias[j] as f64;
                    let got = dst[r * dst_row + j] as f64;
                    assert!((got - want).abs() <= 1e-6 * (want.abs() + 1.0), "k {k} n {n} row {r} filter {j}: {got} vs {want}");
                }
            }
        }
    }

    /// Weights that are exact multiples of their filter's scale and u8 activations make the
    /// int8 product exact: the kernel must give `sum q_a q_w * a * s + bias` to f32 rounding.
    #[test]
    fn conv_computes_the_exact_int8_product() {
        if !crate::cpu::has_avx512vnni() {
            println!("skipped: this CPU has no AVX512_VNNI");
            return;
        }
        let mut seed = 7;
        for (k, n, m, src_row) in [(350usize, 50usize, 45usize, 100usize), (280, 40, 33, 80), (5, 3, 14, 3), (64, 16, 50, 64)] {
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
