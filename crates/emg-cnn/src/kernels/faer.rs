//! The portable path: each convolution as a faer matrix product per window, any CPU.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::kernels::bias_activation;
use crate::spec::ConvPlan;
/// One convolution over a batch, splittable by output channel across threads.
pub(crate) struct ConvJob<'a> {
    pub(crate) conv: ConvPlan,
    pub(crate) weight: &'a [f32],
    pub(crate) bias: &'a [f32],
    pub(crate) src: &'a [f32],
    pub(crate) src_stride: usize,
    /// The destination buffer. Parts write disjoint column ranges of it, so it is shared as a
    /// raw pointer rather than a `&mut`.
    pub(crate) dst: *mut f32,
    pub(crate) dst_len: usize,
    pub(crate) dst_stride: usize,
    pub(crate) dst_offset: usize,
    pub(crate) batch: usize,
    /// Round the outputs to bf16 (emulated bf16 precision, next layer a convolution).
    pub(crate) round: bool,
}

// SAFETY: parts only read the shared slices and write disjoint channel ranges of `dst`.
unsafe impl Sync for ConvJob<'_> {}

impl ConvJob<'_> {
    /// Computes output channels `[n0, n1)` of every window.
    pub(crate) fn run(&self, n0: usize, n1: usize) {
        let c = &self.conv;
        if n0 >= n1 {
            return;
        }
        let k = c.kernel * c.in_channels;
        let nf = n1 - n0;
        // Weights as the N x K matrix W^T over [K, N] row-major memory; this part's rows.
        let w = MatRef::from_row_major_slice(self.weight, k, c.filters).transpose().subrows(n0, nf);
        for b in 0..self.batch {
            // The patch matrix is a strided view of the padded input: row i starts at
            // i * stride * C and spans kernel * C contiguous floats. No im2col copy.
            let base = b * self.src_stride;
            let patches = MatRef::from_row_major_slice_with_stride(&self.src[base..base + self.src_stride], c.out_time, k, c.stride * c.in_channels);
            let out_at = b * self.dst_stride + self.dst_offset + n0;
            let span = (c.out_time - 1) * c.filters + nf;
            assert!(out_at + span <= self.dst_len, "conv output out of bounds");
            // SAFETY: in bounds (checked above); parts write disjoint channel ranges, and the
            // caller waits for all of them before touching the buffer again.
            let out_t = unsafe { MatMut::from_raw_parts_mut(self.dst.add(out_at), nf, c.out_time, 1, c.filters as isize) };
            // out^T [N, M] = W^T [N, K] * patches^T [K, M]; out^T is column-major, which is
            // the channels-last [M, N] output the next layer reads.
            matmul(out_t, Accum::Replace, w, patches.transpose(), 1.0f32, Par::Seq);
            for t in 0..c.out_time {
                // SAFETY: the same in-bounds, disjoint range, one output time step at a time.
                let row = unsafe { std::slice::from_raw_parts_mut(self.dst.add(out_at + t * c.filters), nf) };
                bias_activation(row, &self.bias[n0..n1], c.activation);
                if self.round {
                    row.iter_mut().for_each(|v| *v = crate::cpu::round_bf16(*v));
                }
            }
        }
    }
}
