//! The convolution kernels, each with the job that splits one layer of a batch across the pool:
//! `faer` (any CPU), `avx512` (AVX-512F, and AVX2 + FMA on the same panels), `amx` (AMX tiles,
//! and AVX512_BF16 on the same layout), `vnni` (int8 on AVX512_VNNI) and `avx2int8` (the same int8
//! on AVX2).

#[cfg(target_arch = "x86_64")]
pub(crate) mod amx;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx2int8;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512;
#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512bf16;
pub(crate) mod faer;
#[cfg(target_arch = "x86_64")]
pub(crate) mod job;
#[cfg(target_arch = "x86_64")]
pub(crate) mod tiles;
#[cfg(target_arch = "x86_64")]
pub(crate) mod vnni;

use crate::pool::Pool;
use crate::spec::{Activation, ConvPlan};

/// Output channels `[n0, n1)` of part `i` of `parts`, on 16-float (one AVX-512 register)
/// boundaries where possible.
pub(crate) fn split(n: usize, parts: usize, i: usize) -> (usize, usize) {
    let edge = |j: usize| if j >= parts { n } else { ((n * j / parts + 8) / 16 * 16).min(n) };
    (edge(i), edge(i + 1))
}

/// Runs `f(u0, u1)` over `units` work units, split evenly across the pool's threads (or all
/// of them on the caller).
pub(crate) fn run_parts(pool: &Option<Pool>, units: usize, f: &(dyn Fn(usize, usize) + Sync)) {
    match pool {
        None => f(0, units),
        Some(pool) => {
            let parts = pool.threads();
            pool.run(&|i| f(units * i / parts, units * (i + 1) / parts));
        }
    }
}

/// Adds the bias to every row of `out` (`[rows, bias.len()]`) and applies the activation, in one
/// pass over memory the product just wrote.
pub(crate) fn bias_activation(out: &mut [f32], bias: &[f32], act: Activation) {
    match act {
        Activation::Relu => {
            for row in out.chunks_exact_mut(bias.len()) {
                for (v, b) in row.iter_mut().zip(bias) {
                    *v = (*v + b).max(0.0);
                }
            }
        }
        Activation::None => {
            for row in out.chunks_exact_mut(bias.len()) {
                for (v, b) in row.iter_mut().zip(bias) {
                    *v += b;
                }
            }
        }
    }
}

/// Numerically stable softmax in place.
pub(crate) fn softmax(x: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f32;
    for v in x.iter_mut() {
        *v = (*v - max).exp();
        sum += *v;
    }
    let inv = 1.0 / sum;
    for v in x.iter_mut() {
        *v *= inv;
    }
}

/// Where one conv layer's buffers meet a kernel, checked once per layer and once per window,
/// so that the kernels can take raw pointers at the offsets [`Bounds::window`] gives.
#[derive(Debug, Clone, Copy)]
#[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))] // the portable path checks its own
pub(crate) struct Bounds {
    pub(crate) src_stride: usize,
    pub(crate) src_len: usize,
    pub(crate) dst_stride: usize,
    pub(crate) dst_offset: usize,
    pub(crate) dst_len: usize,
}

impl Bounds {
    /// The layer fits a window's stride: its last output row reads `row_k` values (the kernel's
    /// K rounded up to what the kernel reads at once), and there is one bias per filter.
    pub(crate) fn check_layer(&self, c: &ConvPlan, row_k: usize, bias_len: usize) {
        assert!((c.out_time - 1) * c.stride * c.in_channels + row_k <= self.src_stride && bias_len == c.filters, "conv layer does not fit its buffers");
    }

    /// Window `b`'s first input value and first output value, both in bounds for the whole
    /// window (`out_time` rows of `filters` outputs).
    pub(crate) fn window(&self, c: &ConvPlan, b: usize) -> (usize, usize) {
        let out_at = b * self.dst_stride + self.dst_offset;
        assert!(out_at + c.out_time * c.filters <= self.dst_len, "conv output out of bounds");
        assert!((b + 1) * self.src_stride <= self.src_len, "conv input out of bounds");
        (b * self.src_stride, out_at)
    }
}
