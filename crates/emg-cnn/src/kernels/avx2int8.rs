//! The int8 convolution on AVX2 (`vpmaddwd`), for CPUs without AVX512_VNNI: the same
//! quantization and the same packed weights as [`crate::kernels::vnni`], so the same i32 sums
//! and the same bits.
//!
//! Why i16 x i16 and not `vpmaddubsw`: `vpmaddubsw` saturates its i16 pair sums, and a u8 x
//! int8 pair reaches 2 x 255 x 127 = 64,770; fitting it would cost a bit of every activation or
//! weight. `vpmaddwd` on the u8 levels widened to i16 and the int8 weights widened to i16 adds
//! each pair into i32 exactly, at the same multiply count per K value as `vpmaddubsw` followed
//! by its `vpmaddwd` by ones (DESIGN.md: "The AVX2 int8 kernel").
//!
//! Layout: the activations are quantized to u16 levels (`0..=255`, [`quantize`]), so that one
//! K quad of a patch row is one 8-byte broadcast. A 16-byte quarter of a [`PackedI8`] row (4
//! filters x 4 K) widens to one register whose lane `2f + h` holds filter `f`'s K pair `h`;
//! `vpmaddwd` against the broadcast quad gives that pair's sum, and the two lanes of a filter
//! are added once, when the sums are stored. A micro-tile is up to 6 output rows x 8 filters
//! (half a block): 12 accumulators, 2 widened weights, 1 broadcast, 1 product.
//!
//! Loop order: block, then K block (128 quads: 8 KB of the block's weights, which stay in L1),
//! then row tile and half, so the weights come from memory once a window and only the
//! activations (Table I's conv2: 100 KB) need to stay in L2. A K block is a weight-scale group:
//! its exact i32 sum is scaled and added to the f32 sums of the blocks before, kept in the
//! output, in the VNNI kernel's order and operations; the last one adds the bias and activates. (K block outermost, as the f32 panel kernels do,
//! measured the same here, within 2 %, and needs every block's K block in L2.)

#![cfg(target_arch = "x86_64")]

use core::arch::x86_64::*;

use crate::kernels::vnni::{PackedI8, NT};

/// Most output rows per micro-tile.
const MR_MAX: usize = 6;
/// K quads per K block: one weight-scale group, 128 quads (512 K), 8 KB of one block's
/// weights.
const QB: usize = crate::kernels::vnni::GROUP_QUADS;
/// Filters per micro-tile: half a block.
const HALF: usize = 8;

/// One window of one int8 convolution on this kernel: the inputs are u16 levels.
pub(crate) type ConvArgs = crate::kernels::job::ConvArgs<u16, *mut f32>;

/// [`crate::kernels::vnni::quantize`] on AVX2, writing the same levels as u16: returns the
/// scale `a` (`x ~ q * a`), `max / 255`; 0 when every value is 0 (all levels 0); NaN when a
/// value is not finite (all levels 0).
///
/// # Safety
/// AVX2 must be present.
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn quantize(src: &[f32], dst: &mut [u16]) -> f32 {
    debug_assert_eq!(src.len(), dst.len());
    let n = src.len();
    let body = n / 8 * 8;
    let mut vmax = _mm256_setzero_ps();
    let mut bad = _mm256_setzero_ps();
    let big = _mm256_set1_ps(f32::MAX);
    // SAFETY: every load is inside `src`, every store inside `dst` (the tail is scalar).
    unsafe {
        let p = src.as_ptr();
        let mut i = 0;
        while i < body {
            let v = _mm256_loadu_ps(p.add(i));
            bad = _mm256_or_ps(bad, _mm256_or_ps(_mm256_cmp_ps::<_CMP_UNORD_Q>(v, v), _mm256_cmp_ps::<_CMP_GT_OQ>(v, big)));
            vmax = _mm256_max_ps(vmax, v);
            i += 8;
        }
        let mut lanes = [0.0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), vmax);
        let mut max = lanes.iter().copied().fold(0.0f32, f32::max);
        let mut any_bad = _mm256_movemask_ps(bad) != 0;
        for &v in &src[body..] {
            // As the vectors above: NaN or +inf (a ReLU's output is never negative).
            any_bad |= v.is_nan() || v > f32::MAX;
            max = max.max(v);
        }
        if any_bad {
            dst.fill(0);
            return f32::NAN;
        }
        if max <= 0.0 {
            dst.fill(0);
            return 0.0;
        }
        let (pre_s, inv_s) = crate::kernels::vnni::level_factors(max);
        let (pre, inv) = (_mm256_set1_ps(pre_s), _mm256_set1_ps(inv_s));
        let top = _mm256_set1_epi32(255);
        let d = dst.as_mut_ptr();
        let mut i = 0;
        while i < body {
            let v = _mm256_mul_ps(_mm256_loadu_ps(p.add(i)), pre);
            // Nearest, ties to even (the default MXCSR rounding); one ulp above 255 stays 255,
            // as the VNNI quantizer's unsigned saturation keeps it.
            let q = _mm256_min_epi32(_mm256_cvtps_epi32(_mm256_max_ps(_mm256_mul_ps(v, inv), _mm256_setzero_ps())), top);
            // 8 i32 levels to 8 u16: pack within each 128-bit half, then gather the halves.
            let packed = _mm256_permute4x64_epi64::<0b1000>(_mm256_packus_epi32(q, q));
            _mm_storeu_si128(d.add(i) as *mut __m128i, _mm256_castsi256_si128(packed));
            i += 8;
        }
        for (q, &v) in dst[body..].iter_mut().zip(&src[body..]) {
            *q = ((v * pre_s) * inv_s).max(0.0).round_ties_even().min(255.0) as u16;
        }
        max / 255.0
    }
}

/// Computes 16-filter blocks `[b0, b1)` of one window.
///
/// # Safety
/// AVX2 and FMA must be present. `src` must be readable for `(m - 1) * src_row + ceil(k / 4) * 4`
/// values, the destination writable for `(m - 1) * dst_row + n` floats (only the columns of
/// blocks `[b0, b1)` below `n` are written), `bias` readable for `n` floats.
#[target_feature(enable = "avx2,fma")]
pub(crate) unsafe fn conv(a: &ConvArgs, w: &PackedI8, b0: usize, b1: usize) {
    let quads = w.quads();
    let tiles = a.m.div_ceil(MR_MAX);
    for blk in b0..b1 {
        let mut q0 = 0;
        while q0 < quads {
            let qn = QB.min(quads - q0);
            let mut row = 0;
            for t in 0..tiles {
                let mr = a.m / tiles + usize::from(t < a.m % tiles);
                for h in 0..NT / HALF {
                    let col0 = blk * NT + h * HALF;
                    if col0 >= w.n {
                        break;
                    }
                    let tile = Tile { a, w, row, col0, valid: (w.n - col0).min(HALF), q0, qn, first: q0 == 0, last: q0 + qn == quads };
                    // SAFETY: forwarded from the caller.
                    unsafe { crate::kernels::tiles::by_rows!(mr, R => micro::<R>(&tile); 1 2 3 4 5 6) }
                }
                row += mr;
            }
            q0 += qn;
        }
    }
}

struct Tile<'a> {
    a: &'a ConvArgs,
    w: &'a PackedI8,
    /// First output row.
    row: usize,
    /// First filter: 8 of them from here, `valid` of those below `n`.
    col0: usize,
    valid: usize,
    /// The K block: quads `[q0, q0 + qn)`.
    q0: usize,
    qn: usize,
    /// No sums before this block / the layer's last block (the epilogue).
    first: bool,
    last: bool,
}

/// `MR` rows x 8 filters over one K block.
#[target_feature(enable = "avx2,fma")]
unsafe fn micro<const MR: usize>(t: &Tile) {
    let a = t.a;
    // Lanes `2f + h`: filter `f` (of 4), K pair `h` of the quad.
    let mut c = [[_mm256_setzero_si256(); 2]; MR];
    // SAFETY: every read is inside the window's buffer (and its slack) or the block of the
    // packed weights holding `col0`, as `conv`'s caller vouched.
    unsafe {
        let mut wp = (t.w.block(t.col0 / NT) as *const u8).add(t.q0 * 64 + (t.col0 % NT) * 4);
        let mut rows = [core::ptr::null::<i64>(); MR];
        for (i, r) in rows.iter_mut().enumerate() {
            *r = (a.src.add((t.row + i) * a.src_row) as *const i64).add(t.q0);
        }
        for q in 0..t.qn {
            let w0 = _mm256_cvtepi8_epi16(_mm_loadu_si128(wp as *const __m128i));
            let w1 = _mm256_cvtepi8_epi16(_mm_loadu_si128(wp.add(16) as *const __m128i));
            for i in 0..MR {
                let x = _mm256_set1_epi64x(rows[i].add(q).read_unaligned());
                c[i][0] = _mm256_add_epi32(c[i][0], _mm256_madd_epi16(x, w0));
                c[i][1] = _mm256_add_epi32(c[i][1], _mm256_madd_epi16(x, w1));
            }
            wp = wp.add(64);
        }
        store::<MR>(t, &c);
    }
}

/// Adds each filter's two K-pair lanes, scales the K block's sums by their group scales, adds
/// the sums of the K blocks before (kept as f32 in the output), and stores them, or after the
/// last block the scaled, biased and activated outputs.
#[target_feature(enable = "avx2,fma")]
unsafe fn store<const MR: usize>(t: &Tile, c: &[[__m256i; 2]; MR]) {
    let a = t.a;
    let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32(t.valid as i32), _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7));
    // SAFETY: masked to the valid columns of rows within `m`; the scales are padded to blocks
    // and the bias holds `n` floats (masked).
    unsafe {
        let scale = _mm256_loadu_ps(t.w.group_scales(t.col0 / NT, t.q0 / QB).as_ptr().add(t.col0 % NT));
        let bias = _mm256_maskload_ps(a.bias.add(t.col0), mask);
        let a_scale = _mm256_set1_ps(a.scale);
        for (i, ci) in c.iter().enumerate() {
            let out = a.dst.add((t.row + i) * a.dst_row + t.col0);
            // Lanes [f0 f1 f4 f5 | f2 f3 f6 f7], then in filter order.
            let x = _mm256_cvtepi32_ps(_mm256_permute4x64_epi64::<0b1101_1000>(_mm256_hadd_epi32(ci[0], ci[1])));
            let sum = if t.first { _mm256_mul_ps(x, scale) } else { _mm256_fmadd_ps(x, scale, _mm256_maskload_ps(out, mask)) };
            let v = if t.last { crate::kernels::avx2::finish(_mm256_fmadd_ps(sum, a_scale, bias), a.relu, a.round) } else { sum };
            _mm256_maskstore_ps(out, mask, v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::vnni::tests::{unit, ExactCase};

    #[test]
    fn quantize_gives_the_levels_of_the_vnni_quantizer() {
        if !crate::cpu::has_avx2_fma() {
            println!("skipped: this CPU has no AVX2");
            return;
        }
        let mut seed = 3;
        for n in [1usize, 7, 8, 9, 100, 333, 1000] {
            let src: Vec<f32> = (0..n).map(|i| if i % 5 == 1 { 0.0 } else { (unit(&mut seed) * 3.0) as f32 }).collect();
            let mut dst = vec![7u16; n];
            // SAFETY: AVX2 checked above.
            let a = unsafe { quantize(&src, &mut dst) };
            let max = src.iter().cloned().fold(0.0f32, f32::max);
            assert_eq!(a, max / 255.0, "n {n}");
            for (x, q) in src.iter().zip(&dst) {
                let exact = *x as f64 * 255.0 / max as f64;
                assert!((*q as f64 - exact).abs() <= 0.5 + 1e-4, "n {n}: {x} -> {q}, exact {exact}");
            }
            if crate::cpu::has_avx512f() {
                let mut q8 = vec![0u8; n];
                // SAFETY: AVX-512F checked.
                let a8 = unsafe { crate::kernels::vnni::quantize(&src, &mut q8) };
                assert_eq!(a8.to_bits(), a.to_bits());
                assert!(q8.iter().zip(&dst).all(|(x, y)| *x as u16 == *y), "n {n}: levels differ from the VNNI quantizer's");
            }
        }
        // A window whose largest value is tiny (255 / max would overflow f32) or subnormal still
        // spans the 255 levels, the same in both quantizers.
        for max in [1e-38f32, 7e-37, 1e-30, 1e-31, 3e-42] {
            let src: Vec<f32> = (0..19).map(|i| max * (i as f32 / 18.0)).collect();
            let mut dst = vec![0u16; 19];
            let a = unsafe { quantize(&src, &mut dst) };
            assert_eq!(a, max / 255.0);
            assert_eq!(dst[18], 255, "max {max}: {dst:?}");
            for (x, q) in src.iter().zip(&dst) {
                let exact = *x as f64 * 255.0 / max as f64;
                // Subnormal inputs carry fewer bits: within one level there.
                let tol = if max < f32::MIN_POSITIVE * 256.0 { 1.0 } else { 0.5 + 1e-4 };
                assert!((*q as f64 - exact).abs() <= tol, "max {max}: {x} -> {q}, exact {exact}");
            }
            if crate::cpu::has_avx512f() {
                let mut q8 = vec![0u8; 19];
                let a8 = unsafe { crate::kernels::vnni::quantize(&src, &mut q8) };
                assert_eq!(a8.to_bits(), a.to_bits());
                assert!(q8.iter().zip(&dst).all(|(x, y)| *x as u16 == *y), "max {max}: {q8:?} vs {dst:?}");
            }
        }
        for bad in [f32::INFINITY, f32::NAN, f32::MAX * 2.0] {
            for at in [3usize, 18] {
                let mut src = [1.0f32; 19];
                src[at] = bad;
                let mut dst = [9u16; 19];
                assert!(unsafe { quantize(&src, &mut dst) }.is_nan(), "{bad} at {at}");
                assert_eq!(dst, [0; 19]);
            }
        }
        let mut dst = [9u16; 20];
        assert_eq!(unsafe { quantize(&[0.0; 20], &mut dst) }, 0.0);
        assert_eq!(dst, [0; 20]);
    }

    /// The same bits as the VNNI kernel on its own cases: one and several K groups, a partial
    /// last group, partial blocks and halves, with the activation, the bf16 rounding, and a
    /// window scale that is 0 or NaN.
    #[test]
    fn conv_gives_the_vnni_kernels_bits() {
        if !crate::cpu::has_avx512vnni() || !crate::cpu::has_avx2_fma() {
            println!("skipped: this CPU lacks AVX512_VNNI or AVX2");
            return;
        }
        let mut seed = 13;
        for (k, n, m, src_row) in [(2049usize, 20usize, 7usize, 2049usize), (1100, 50, 15, 1100), (512, 24, 9, 512), (350, 40, 33, 100), (5, 3, 14, 3)] {
            let case = ExactCase::new(&mut seed, k, n, m, src_row);
            let levels: Vec<u16> = case.levels.iter().map(|&v| v as u16).collect();
            for (a_scale, relu, round) in [(0.003f32, false, false), (0.003, true, false), (0.003, true, true), (0.0, true, true), (f32::NAN, true, false)] {
                let (mut d8, mut d16) = (vec![f32::NAN; m * n], vec![f32::NAN; m * n]);
                let a8 = crate::kernels::vnni::ConvArgs { src: case.levels.as_ptr(), src_row, scale: a_scale, m, dst: d8.as_mut_ptr(), dst_row: n, bias: case.bias.as_ptr(), relu, round };
                let a16 = ConvArgs { src: levels.as_ptr(), src_row, scale: a_scale, m, dst: d16.as_mut_ptr(), dst_row: n, bias: case.bias.as_ptr(), relu, round };
                // SAFETY: both kernels' features checked above; buffers sized per `conv`'s contract.
                unsafe {
                    crate::kernels::vnni::conv(&a8, &case.w, 0, case.w.blocks());
                    conv(&a16, &case.w, 0, case.w.blocks());
                }
                let differ = d8.iter().zip(&d16).position(|(x, y)| x.to_bits() != y.to_bits());
                assert_eq!(differ, None, "k {k} n {n} scale {a_scale} relu {relu} round {round}: {:?}", differ.map(|i| (d8[i], d16[i])));
            }
        }
    }

    /// The VNNI kernel's exact-product cases, and more: several K blocks, odd K, partial blocks
    /// and halves, any row count, and a guard column after each row's last filter proving
    /// nothing past `n` is written.
    #[test]
    fn conv_computes_the_exact_int8_product() {
        if !crate::cpu::has_avx2_fma() {
            println!("skipped: this CPU has no AVX2");
            return;
        }
        let mut seed = 11;
        for (k, n, m, src_row) in [(1100usize, 50usize, 45usize, 1100usize), (350, 40, 33, 100), (5, 3, 14, 3), (64, 16, 50, 64), (2049, 20, 7, 2049)] {
            let case = ExactCase::new(&mut seed, k, n, m, src_row);
            let levels: Vec<u16> = case.levels.iter().map(|&v| v as u16).collect();
            let dst_row = n + 1;
            let mut dst = vec![f32::NAN; m * dst_row];
            let a_scale = 0.003f32;
            let args = ConvArgs { src: levels.as_ptr(), src_row, scale: a_scale, m, dst: dst.as_mut_ptr(), dst_row, bias: case.bias.as_ptr(), relu: false, round: false };
            // SAFETY: AVX2 checked above; buffers sized per `conv`'s contract.
            unsafe { conv(&args, &case.w, 0, case.w.blocks()) };
            case.check(&dst, dst_row, a_scale);
            assert!((0..m).all(|r| dst[r * dst_row + n].is_nan()), "k {k} n {n}: a guard column was written");
        }
    }
}
