//! [`Session`]: the scratch buffers and the forward pass.

use std::sync::Arc;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::error::{RunError, SessionError};
use crate::limits::MAX_THREADS;
use crate::model::Model;
use crate::pool::Pool;
use crate::spec::{Activation, ConvPlan, LayerPlan, ModelSpec};

/// How a session runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionConfig {
    /// Threads for the matrix products. 1 runs on the calling thread with no pool at all.
    pub threads: usize,
    /// Largest batch (windows per call) the session allocates for. Scratch grows linearly
    /// with it (Table I: about 0.5 MiB per window); see [`crate::Footprint`].
    pub max_batch: usize,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig { threads: 1, max_batch: 1 }
    }
}

/// Layout of one activation tensor between compute layers, per window.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Slot {
    /// Floats per window, padding included.
    pub(crate) window_stride: usize,
    /// Offset of the first real value in a window (left padding * channels).
    offset: usize,
    /// Real floats per window (time * channels, or the flat length).
    len: usize,
}

#[derive(Debug, Clone, Copy)]
pub(crate) enum Step {
    Conv { layer: usize },
    Dense { layer: usize },
}

impl Step {
    pub(crate) fn layer(&self) -> usize {
        match *self {
            Step::Conv { layer } | Step::Dense { layer } => layer,
        }
    }
}

/// The compute steps of a checked plan, the per-window layout of every activation buffer
/// (`slots[i]` is the input of `steps[i]`, the last one the output) and whether a softmax ends
/// the stack. [`crate::Footprint`] sums the same slots, so the limits check exactly what a
/// session allocates. Every product here was checked by [`ModelSpec::plan`].
pub(crate) fn layout(spec: &ModelSpec, plan: &[LayerPlan]) -> (Vec<Step>, Vec<Slot>, bool) {
    let mut steps = Vec::new();
    let mut slots = Vec::new();
    let mut cur_len = spec.input.time * spec.input.channels;
    let mut softmax = false;
    for (i, p) in plan.iter().enumerate() {
        match p {
            LayerPlan::Conv(c) => {
                let window_stride = (c.pad_left + c.in_time + c.pad_right) * c.in_channels;
                debug_assert!((c.out_time - 1) * c.stride + c.kernel <= c.pad_left + c.in_time + c.pad_right);
                slots.push(Slot { window_stride, offset: c.pad_left * c.in_channels, len: c.in_time * c.in_channels });
                steps.push(Step::Conv { layer: i });
                cur_len = c.out_time * c.filters;
            }
            LayerPlan::Dense(d) => {
                slots.push(Slot { window_stride: d.inputs, offset: 0, len: d.inputs });
                steps.push(Step::Dense { layer: i });
                cur_len = d.units;
            }
            LayerPlan::Softmax => softmax = true,
            LayerPlan::Flatten { .. } | LayerPlan::Identity => {}
        }
    }
    slots.push(Slot { window_stride: cur_len, offset: 0, len: cur_len });
    (steps, slots, softmax)
}

/// `n` zeroed floats, or `None` if the allocator refuses (instead of aborting the process).
fn try_zeroed(n: usize) -> Option<Vec<f32>> {
    if n == 0 {
        return Some(Vec::new());
    }
    let layout = std::alloc::Layout::array::<f32>(n).ok()?;
    // SAFETY: the layout has a non-zero size. A non-null result is a zeroed allocation from the
    // global allocator with exactly the layout `Vec<f32>` uses for capacity `n`, and all-zero
    // bytes are `n` valid `0.0f32` values.
    unsafe {
        let p = std::alloc::alloc_zeroed(layout) as *mut f32;
        if p.is_null() {
            return None;
        }
        Some(Vec::from_raw_parts(p, n, n))
    }
}

/// Owns every buffer a forward pass needs; once built, [`Session::run`] allocates nothing.
///
/// The padding regions of the convolution input buffers are zeroed once here and never written
/// again, so "same" padding costs nothing per call.
#[derive(Debug)]
pub struct Session {
    model: Arc<Model>,
    config: SessionConfig,
    /// `None` for one thread: everything runs on the caller, no pool exists.
    pool: Option<Pool>,
    steps: Vec<Step>,
    /// `slots[i]` is the input of `steps[i]`; the last one is the output.
    slots: Vec<Slot>,
    bufs: Vec<Vec<f32>>,
    softmax: bool,
}

impl Session {
    /// Checks the session's size against the model's [`crate::LoadLimits::max_bytes`]
    /// (parameters plus scratch for `max_batch` windows, computed with checked arithmetic
    /// before anything is allocated), allocates the buffers and runs one warm-up pass, so that
    /// the matrix kernels' own per-thread buffers exist before the first real call.
    ///
    /// `max_batch` and `threads` of 0 mean 1. Errors: a `max_batch` above the limit (or one
    /// whose size overflows), more than [`crate::MAX_THREADS`] threads, or an allocation the
    /// system refuses; none of them aborts the process.
    pub fn try_new(model: Arc<Model>, config: SessionConfig) -> Result<Session, SessionError> {
        let config = SessionConfig { threads: config.threads.max(1), max_batch: config.max_batch.max(1) };
        if config.threads > MAX_THREADS {
            return Err(SessionError::Threads { threads: config.threads, max: MAX_THREADS });
        }
        let fp = *model.footprint();
        let limit = model.limits().max_bytes;
        let too_large = || SessionError::TooLarge {
            max_batch: config.max_batch,
            param_bytes: fp.param_bytes,
            scratch_bytes_per_window: fp.scratch_bytes_per_window,
            limit,
        };
        match fp.total_bytes(config.max_batch) {
            Some(total) if total <= limit => {}
            _ => return Err(too_large()),
        }
        Self::build(model, config, true)
    }

    /// Like [`Session::try_new`], but never fails and never aborts on a large `max_batch`: a
    /// `max_batch` above the model's [`crate::LoadLimits::max_bytes`] is lowered to the largest
    /// one that fits (at least 1: a model is only built if one window fits), and `threads` to
    /// [`crate::MAX_THREADS`]. [`Session::config`] tells what is in force, and a batch above it
    /// is a [`RunError::BatchTooLarge`]. Prefer [`Session::try_new`] for sizes from outside.
    pub fn new(model: Arc<Model>, config: SessionConfig) -> Session {
        let fits = model.footprint().max_batch_within(model.limits().max_bytes).max(1);
        let config = SessionConfig {
            threads: config.threads.clamp(1, MAX_THREADS),
            max_batch: config.max_batch.clamp(1, fits),
        };
        match Self::build(Arc::clone(&model), config, true) {
            Ok(s) => s,
            // The system refused the scratch: fall back to one window, allocated the ordinary
            // way (that fits the limits, and failing it is out-of-memory like any allocation).
            Err(_) => {
                let config = SessionConfig { threads: config.threads, max_batch: 1 };
                let (steps, slots, softmax) = layout(model.spec(), model.plan());
                let bufs = slots.iter().map(|s| vec![0.0f32; s.window_stride]).collect();
                let pool = (config.threads > 1).then(|| Pool::new(config.threads));
                let mut session = Session { model, config, pool, steps, slots, bufs, softmax };
                session.forward(1, None);
                session
            }
        }
    }

    /// Allocates (fallibly) and optionally runs the warm-up pass (on zero windows).
    pub(crate) fn build(model: Arc<Model>, config: SessionConfig, warm: bool) -> Result<Session, SessionError> {
        let (steps, slots, softmax) = layout(model.spec(), model.plan());
        let mut bufs = Vec::with_capacity(slots.len());
        for s in &slots {
            let n = s.window_stride.checked_mul(config.max_batch);
            match n.and_then(try_zeroed) {
                Some(b) => bufs.push(b),
                None => {
                    return Err(SessionError::Alloc {
                        max_batch: config.max_batch,
                        bytes: n.map_or(u64::MAX, |n| (n as u64).saturating_mul(4)),
                    })
                }
            }
        }
        let pool = (config.threads > 1).then(|| Pool::new(config.threads));
        let mut session = Session { model, config, pool, steps, slots, bufs, softmax };
        if warm {
            session.forward(1, None);
        }
        Ok(session)
    }

    /// The model this session runs.
    pub fn model(&self) -> &Arc<Model> {
        &self.model
    }

    /// The configuration in force.
    pub fn config(&self) -> SessionConfig {
        self.config
    }

    /// Classifies `batch` windows. `input` is `[batch, time, channels]` row-major f32
    /// (channels-last, as samples arrive); `output` receives `[batch, classes]` probabilities
    /// (or raw outputs if the model has no softmax).
    pub fn run(&mut self, input: &[f32], batch: usize, output: &mut [f32]) -> Result<(), RunError> {
        self.run_inner(input, batch, output, None)
    }

    fn run_inner(
        &mut self,
        input: &[f32],
        batch: usize,
        output: &mut [f32],
        times: Option<&mut [std::time::Duration]>,
    ) -> Result<(), RunError> {
        let spec = self.model.spec();
        let (time, channels) = (spec.input.time, spec.input.channels);
        let classes = spec.class_names.len();
        if batch == 0 {
            return Err(RunError::EmptyBatch);
        }
        if batch > self.config.max_batch {
            return Err(RunError::BatchTooLarge { found: batch, max: self.config.max_batch });
        }
        let expected = batch * time * channels;
        if input.len() != expected {
            return Err(RunError::InputLength { found: input.len(), expected, batch, time, channels });
        }
        if output.len() != batch * classes {
            return Err(RunError::OutputLength { found: output.len(), expected: batch * classes, batch, classes });
        }
        let s0 = self.slots[0];
        for (b, window) in input.chunks_exact(s0.len).enumerate() {
            let at = b * s0.window_stride + s0.offset;
            self.bufs[0][at..at + s0.len].copy_from_slice(window);
        }
        self.forward(batch, times);
        let last = self.slots.len() - 1;
        let sl = self.slots[last];
        for (b, out) in output.chunks_exact_mut(classes).enumerate() {
            let at = b * sl.window_stride;
            out.copy_from_slice(&self.bufs[last][at..at + classes]);
        }
        Ok(())
    }

    /// Classifies one `[time, channels]` window into `output` (`[classes]`).
    pub fn run_one(&mut self, window: &[f32], output: &mut [f32]) -> Result<(), RunError> {
        self.run(window, 1, output)
    }

    /// Number of compute steps (convolution and dense layers), for [`Session::run_timed`].
    pub fn num_steps(&self) -> usize {
        self.steps.len()
    }

    /// Like [`Session::run`], and also writes the wall time of each compute step into `times`
    /// (`times.len()` must be [`Session::num_steps`]). For profiling; allocates nothing either.
    pub fn run_timed(
        &mut self,
        input: &[f32],
        batch: usize,
        output: &mut [f32],
        times: &mut [std::time::Duration],
    ) -> Result<(), RunError> {
        if times.len() != self.steps.len() {
            return Err(RunError::TimesLength { found: times.len(), expected: self.steps.len() });
        }
        self.run_inner(input, batch, output, Some(times))
    }

    fn forward(&mut self, batch: usize, mut times: Option<&mut [std::time::Duration]>) {
        let model = Arc::clone(&self.model);
        for (si, step) in self.steps.iter().enumerate() {
            let t0 = times.as_ref().map(|_| std::time::Instant::now());
            let (src_slot, dst_slot) = (self.slots[si], self.slots[si + 1]);
            let (head, tail) = self.bufs.split_at_mut(si + 1);
            let src = &head[si];
            let dst = &mut tail[0];
            match *step {
                Step::Conv { layer } => {
                    let LayerPlan::Conv(c) = model.plan()[layer] else { unreachable!() };
                    let Some(p) = model.params(layer) else { unreachable!() };
                    let job = ConvJob {
                        conv: c,
                        weight: &p.weight,
                        bias: &p.bias,
                        src,
                        src_stride: src_slot.window_stride,
                        dst: dst.as_mut_ptr(),
                        dst_len: dst.len(),
                        dst_stride: dst_slot.window_stride,
                        dst_offset: dst_slot.offset,
                        batch,
                    };
                    match &self.pool {
                        None => job.run(0, c.filters),
                        Some(pool) => {
                            let parts = pool.threads();
                            pool.run(&|i| {
                                let (n0, n1) = split(c.filters, parts, i);
                                job.run(n0, n1);
                            });
                        }
                    }
                }
                Step::Dense { layer } => {
                    let LayerPlan::Dense(d) = model.plan()[layer] else { unreachable!() };
                    let Some(p) = model.params(layer) else { unreachable!() };
                    let w = MatRef::from_row_major_slice(&p.weight, d.inputs, d.units);
                    let x = MatRef::from_row_major_slice_with_stride(
                        &src[..(batch - 1) * src_slot.window_stride + d.inputs],
                        batch,
                        d.inputs,
                        src_slot.window_stride,
                    );
                    let out = &mut dst[..batch * dst_slot.window_stride];
                    let out_m = MatMut::from_row_major_slice_mut(out, batch, d.units);
                    // Dense layers are small (Table I: 2048 x 64 and 64 x 15): one thread.
                    matmul(out_m.transpose_mut(), Accum::Replace, w.transpose(), x.transpose(), 1.0f32, Par::Seq);
                    bias_activation(out, &p.bias, d.activation);
                }
            }
            if let (Some(t), Some(t0)) = (times.as_deref_mut(), t0) {
                t[si] = t0.elapsed();
            }
        }
        if self.softmax {
            let last = self.slots.len() - 1;
            let sl = self.slots[last];
            for b in 0..batch {
                softmax(&mut self.bufs[last][b * sl.window_stride..b * sl.window_stride + sl.len]);
            }
        }
    }
}

/// Output channels `[n0, n1)` of part `i` of `parts`, on 16-float (one AVX-512 register)
/// boundaries where possible.
fn split(n: usize, parts: usize, i: usize) -> (usize, usize) {
    let edge = |j: usize| if j >= parts { n } else { ((n * j / parts + 8) / 16 * 16).min(n) };
    (edge(i), edge(i + 1))
}

/// One convolution over a batch, splittable by output channel across threads.
struct ConvJob<'a> {
    conv: ConvPlan,
    weight: &'a [f32],
    bias: &'a [f32],
    src: &'a [f32],
    src_stride: usize,
    /// The destination buffer. Parts write disjoint column ranges of it, so it is shared as a
    /// raw pointer rather than a `&mut`.
    dst: *mut f32,
    dst_len: usize,
    dst_stride: usize,
    dst_offset: usize,
    batch: usize,
}

// SAFETY: parts only read the shared slices and write disjoint channel ranges of `dst`.
unsafe impl Sync for ConvJob<'_> {}

impl ConvJob<'_> {
    /// Computes output channels `[n0, n1)` of every window.
    fn run(&self, n0: usize, n1: usize) {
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
            let patches = MatRef::from_row_major_slice_with_stride(
                &self.src[base..base + self.src_stride],
                c.out_time,
                k,
                c.stride * c.in_channels,
            );
            let out_at = b * self.dst_stride + self.dst_offset + n0;
            let span = (c.out_time - 1) * c.filters + nf;
            assert!(out_at + span <= self.dst_len, "conv output out of bounds");
            // SAFETY: in bounds (checked above); parts write disjoint channel ranges, and the
            // caller waits for all of them before touching the buffer again.
            let out_t = unsafe {
                MatMut::from_raw_parts_mut(self.dst.add(out_at), nf, c.out_time, 1, c.filters as isize)
            };
            // out^T [N, M] = W^T [N, K] * patches^T [K, M]; out^T is column-major, which is
            // the channels-last [M, N] output the next layer reads.
            matmul(out_t, Accum::Replace, w, patches.transpose(), 1.0f32, Par::Seq);
            for t in 0..c.out_time {
                // SAFETY: the same in-bounds, disjoint range, one output time step at a time.
                let row = unsafe { std::slice::from_raw_parts_mut(self.dst.add(out_at + t * c.filters), nf) };
                bias_activation(row, &self.bias[n0..n1], c.activation);
            }
        }
    }
}

/// Adds the bias to every row of `out` (`[rows, bias.len()]`) and applies the activation, in one
/// pass over memory the product just wrote.
fn bias_activation(out: &mut [f32], bias: &[f32], act: Activation) {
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
fn softmax(x: &mut [f32]) {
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
