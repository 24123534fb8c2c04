//! What the register-tiled kernels share: the arguments of one window ([`ConvArgs`]) and the
//! job that runs a kernel over a batch, split across the pool ([`Job`]).

#![cfg(target_arch = "x86_64")]

use super::Bounds;
use crate::spec::{Activation, ConvPlan};

/// One window of one convolution, as every register-tiled kernel takes it: `I` the input
/// values (f32, bf16 bits, u8), `O` where the outputs go.
pub(crate) struct ConvArgs<I, O> {
    /// First patch row (the padded input of this window).
    pub(crate) src: *const I,
    /// Values between patch rows (`stride * in_channels`).
    pub(crate) src_row: usize,
    /// Output time steps.
    pub(crate) m: usize,
    /// Output row 0, channel 0.
    pub(crate) dst: O,
    /// Values between output rows (`filters`).
    pub(crate) dst_row: usize,
    pub(crate) bias: *const f32,
    pub(crate) relu: bool,
    /// Round the outputs to bf16 (bf16 precision, the next layer a convolution); the bf16
    /// layout's kernels say it with their destination instead.
    pub(crate) round: bool,
    /// The window's activation scale: the int8 kernel's inputs are `u8 x scale`; 1 elsewhere.
    pub(crate) scale: f32,
}

/// A kernel's entry: computes units `[u0, u1)` (32-filter panels or 16-filter blocks) of one
/// window. Each one's `# Safety` says what it needs: CPU features and buffers in bounds.
pub(crate) type ConvFn<W, I, O> = unsafe fn(&ConvArgs<I, O>, &W, usize, usize);

/// Where a convolution writes: a pointer that a window's offset moves on.
pub(crate) trait Dest: Copy {
    /// `self`, `at` values on.
    ///
    /// # Safety
    /// The result must stay inside the buffer `self` points into.
    unsafe fn add(self, at: usize) -> Self;
}

impl Dest for *mut f32 {
    unsafe fn add(self, at: usize) -> Self {
        // SAFETY: forwarded.
        unsafe { <*mut f32>::add(self, at) }
    }
}

/// One convolution over a batch on a register-tiled kernel, splittable by unit across the
/// pool: every window's buffers are checked against [`Bounds`] before a pointer is taken.
pub(crate) struct Job<'a, W, I, O> {
    pub(crate) conv: ConvPlan,
    /// The kernel: the session builds a job only with one this CPU runs.
    pub(crate) kernel: ConvFn<W, I, O>,
    pub(crate) weight: &'a W,
    pub(crate) bias: &'a [f32],
    pub(crate) src: &'a [I],
    /// Values a window's last patch row reads: K rounded up to what the kernel reads at once.
    pub(crate) row_k: usize,
    /// Where each window is read and written.
    pub(crate) bounds: Bounds,
    /// Parts write disjoint units: shared as a raw pointer.
    pub(crate) dst: O,
    pub(crate) batch: usize,
    pub(crate) round: bool,
    /// One activation scale per window (int8); none: 1.
    pub(crate) scales: Option<&'a [f32]>,
}

// SAFETY: parts only read the shared slices and write disjoint units (channel ranges) of `dst`.
unsafe impl<W: Sync, I: Sync, O> Sync for Job<'_, W, I, O> {}

impl<W, I, O: Dest> Job<'_, W, I, O> {
    /// Computes units `[u0, u1)` of every window.
    pub(crate) fn run(&self, u0: usize, u1: usize) {
        if u0 >= u1 {
            return;
        }
        let c = &self.conv;
        self.bounds.check_layer(c, self.row_k, self.bias.len());
        assert!(self.scales.is_none_or(|s| s.len() == self.batch), "one activation scale per window");
        for b in 0..self.batch {
            let (src_at, out_at) = self.bounds.window(c, b);
            let args = ConvArgs {
                // SAFETY: in bounds (checked above).
                src: unsafe { self.src.as_ptr().add(src_at) },
                src_row: c.stride * c.in_channels,
                m: c.out_time,
                // SAFETY: in bounds (checked above).
                dst: unsafe { self.dst.add(out_at) },
                dst_row: c.filters,
                bias: self.bias.as_ptr(),
                relu: c.activation == Activation::Relu,
                round: self.round,
                scale: self.scales.map_or(1.0, |s| s[b]),
            };
            // SAFETY: the session builds a job only with a kernel whose CPU features it checked;
            // the window's buffers were checked above (with the K-padding slack the kernel
            // reads, `row_k`); parts write disjoint units, and the caller waits for all.
            unsafe { (self.kernel)(&args, self.weight, u0, u1) };
        }
    }
}
