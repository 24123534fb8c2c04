//! [`Session`]: the scratch buffers and the forward pass.

use std::sync::Arc;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::error::{RunError, SessionError};
use crate::kernels::faer::ConvJob;
#[cfg(target_arch = "x86_64")]
use crate::kernels::job::{ConvFn, Job};
#[cfg(target_arch = "x86_64")]
use crate::kernels::Bounds;
use crate::kernels::{bias_activation, run_parts, softmax, split};
use crate::layout::{layout, stride16, try_zeroed, try_zeroed16, Slot, Step};
use crate::limits::MAX_THREADS;
use crate::model::Model;
use crate::pool::Pool;
use crate::precision::{Kernel, Precision, SessionConfig};
use crate::spec::LayerPlan;

/// The resolved implementation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Exec {
    Faer,
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// The AVX-512F kernel's panels on AVX2 + FMA.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    #[cfg(target_arch = "x86_64")]
    Amx,
    /// The AMX layout (bf16 conv inputs, B tiles) computed with `vdpbf16ps`.
    #[cfg(target_arch = "x86_64")]
    Avx512Bf16,
    /// `vpdpbusd` on the int8 layers, `Avx512` with bf16 weights on the others.
    #[cfg(target_arch = "x86_64")]
    Vnni,
    /// `vpmaddwd` on the int8 layers (the same bits as `Vnni`), `Avx2` with bf16 weights on the
    /// others.
    #[cfg(target_arch = "x86_64")]
    Avx2Int8,
}

/// Owns every buffer a forward pass needs; once built, [`Session::run`] allocates nothing.
///
/// The padding regions of the convolution input buffers are zeroed once here and never written
/// again, so "same" padding costs nothing per call.
#[derive(Debug)]
pub struct Session {
    model: Arc<Model>,
    /// In force: `kernel` and `precision` resolved (neither is `Auto`).
    config: SessionConfig,
    exec: Exec,
    /// bf16 precision (AMX, or emulated on the f32 kernels).
    bf16: bool,
    /// `None` for one thread: everything runs on the caller, no pool exists.
    pool: Option<Pool>,
    steps: Vec<Step>,
    /// `slots[i]` is the input of `steps[i]`; the last one is the output.
    slots: Vec<Slot>,
    /// f32 activations; empty for the slots the AMX kernel keeps in bf16.
    bufs: Vec<Vec<f32>>,
    /// AMX: the bf16 inputs of every convolution (window stride `window_stride + SLACK`);
    /// AVX2 int8: the u16 levels of the int8 layers' inputs (window stride `window_stride +
    /// vnni::SLACK`); empty otherwise.
    bufs16: Vec<Vec<u16>>,
    /// Int8: the u8 inputs of the int8 layers (window stride `window_stride + vnni::SLACK`),
    /// beside their f32 inputs; empty for every other slot, and for every other precision.
    bufs8: Vec<Vec<u8>>,
    /// Int8: the activation scale of each window of the layer being computed.
    scales: Vec<f32>,
    softmax: bool,
}

impl Session {
    /// Checks the session's size against the model's [`crate::LoadLimits::max_bytes`]
    /// (parameters plus scratch for `max_batch` windows, computed with checked arithmetic
    /// before anything is allocated), resolves the kernel and precision
    /// ([`SessionConfig::resolve`]), packs the model's weights for the kernel if no session did
    /// before (shared through the model), allocates the buffers and runs one warm-up pass, so
    /// that the matrix kernels' own per-thread buffers exist before the first real call.
    ///
    /// `max_batch` and `threads` of 0 mean 1. Errors: a `max_batch` above the limit (or one
    /// whose size overflows), more than [`crate::MAX_THREADS`] threads, a kernel this CPU
    /// cannot run, or an allocation the system refuses; none of them aborts the process.
    pub fn try_new(model: Arc<Model>, config: SessionConfig) -> Result<Session, SessionError> {
        let config = SessionConfig { threads: config.threads.max(1), max_batch: config.max_batch.max(1), ..config };
        if config.threads > MAX_THREADS {
            return Err(SessionError::Threads { threads: config.threads, max: MAX_THREADS });
        }
        let fp = *model.footprint();
        let limit = model.limits().max_bytes;
        let too_large = || SessionError::TooLarge { max_batch: config.max_batch, param_bytes: fp.param_bytes, scratch_bytes_per_window: fp.scratch_bytes_per_window, limit };
        match fp.total_bytes(config.max_batch) {
            Some(total) if total <= limit => {}
            _ => return Err(too_large()),
        }
        let (kernel, precision) = config.resolve()?;
        Self::build(model, SessionConfig { kernel, precision, ..config }, true)
    }

    /// Like [`Session::try_new`], but never fails and never aborts on a large `max_batch`: a
    /// `max_batch` above the model's [`crate::LoadLimits::max_bytes`] is lowered to the largest
    /// one that fits (at least 1: a model is only built if one window fits), `threads` to
    /// [`crate::MAX_THREADS`], and a kernel this CPU cannot run (or a refused weight packing)
    /// falls back to [`Kernel::Auto`], then to [`Kernel::Faer`]. [`Session::config`] tells
    /// what is in force, and a batch above it is a [`RunError::BatchTooLarge`]. Prefer
    /// [`Session::try_new`] for sizes from outside.
    pub fn new(model: Arc<Model>, config: SessionConfig) -> Session {
        let fits = model.footprint().max_batch_within(model.limits().max_bytes).max(1);
        let config = SessionConfig { threads: config.threads.clamp(1, MAX_THREADS), max_batch: config.max_batch.clamp(1, fits), ..config };
        let (kernel, precision) = config
            .resolve()
            // The precision on the kernel `Auto` picks here, then the nearest one to it (int8's
            // other layers are bf16).
            .or_else(|_| SessionConfig { kernel: Kernel::Auto, ..config }.resolve())
            .or_else(|_| {
                let p = if matches!(config.precision, Precision::Bf16 | Precision::Int8) { Precision::Bf16 } else { Precision::F32 };
                SessionConfig { kernel: Kernel::Auto, precision: p, ..config }.resolve()
            })
            .unwrap_or((Kernel::Faer, Precision::F32));
        let config = SessionConfig { kernel, precision, ..config };
        if let Ok(s) = Self::build(Arc::clone(&model), config, true) {
            return s;
        }
        // The system refused the scratch or the packing: fall back to one window on faer in
        // f32, allocated the ordinary way (that fits the limits, and failing it is
        // out-of-memory like any allocation).
        let config = SessionConfig { max_batch: 1, kernel: Kernel::Faer, precision: Precision::F32, ..config };
        let (steps, slots, softmax) = layout(model.spec(), model.plan());
        let bufs = slots.iter().map(|s| vec![0.0f32; s.window_stride]).collect();
        let pool = (config.threads > 1).then(|| Pool::new(config.threads));
        let mut session = Session { model, config, exec: Exec::Faer, bf16: false, pool, steps, slots, bufs, bufs16: Vec::new(), bufs8: Vec::new(), scales: Vec::new(), softmax };
        session.forward(1, None);
        session
    }

    /// Allocates (fallibly), packs the weights the kernel needs, and optionally runs the
    /// warm-up pass (on zero windows). `config.kernel` and `config.precision` are resolved.
    pub(crate) fn build(model: Arc<Model>, config: SessionConfig, warm: bool) -> Result<Session, SessionError> {
        let (kernel, precision) = match (config.kernel, config.precision) {
            (Kernel::Auto, _) | (_, Precision::Auto) => SessionConfig { ..config }.resolve()?,
            kp => kp,
        };
        let config = SessionConfig { kernel, precision, ..config };
        // Int8 computes its other layers as bf16 does.
        let bf16 = matches!(precision, Precision::Bf16 | Precision::Int8);
        let packing = || SessionError::Alloc { max_batch: config.max_batch, bytes: model.footprint().param_bytes };
        let exec = match kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512F32 => {
                model.packed_f32(bf16).ok_or_else(packing)?;
                Exec::Avx512
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2F32 => {
                model.packed_f32(bf16).ok_or_else(packing)?;
                Exec::Avx2
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::AmxBf16 => {
                model.packed_amx().ok_or_else(packing)?;
                Exec::Amx
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512Bf16 => {
                model.packed_amx().ok_or_else(packing)?;
                Exec::Avx512Bf16
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512Vnni => {
                model.packed_f32(true).ok_or_else(packing)?;
                model.packed_i8().ok_or_else(packing)?;
                Exec::Vnni
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Int8 => {
                model.packed_f32(true).ok_or_else(packing)?;
                model.packed_i8().ok_or_else(packing)?;
                Exec::Avx2Int8
            }
            _ => {
                if bf16 {
                    model.rounded_weights().ok_or_else(packing)?;
                }
                Exec::Faer
            }
        };
        let (steps, slots, softmax) = layout(model.spec(), model.plan());
        // Under AMX (and AVX512_BF16, on the same layout) the inputs of convolutions are bf16 only.
        let in_bf16 = |i: usize| {
            #[cfg(target_arch = "x86_64")]
            {
                matches!(exec, Exec::Amx | Exec::Avx512Bf16) && matches!(steps.get(i), Some(Step::Conv { .. }))
            }
            #[cfg(not(target_arch = "x86_64"))]
            {
                let _ = i;
                false
            }
        };
        let alloc_err = |n: Option<usize>, size: u64| SessionError::Alloc { max_batch: config.max_batch, bytes: n.map_or(u64::MAX, |n| (n as u64).saturating_mul(size)) };
        let mut bufs = Vec::with_capacity(slots.len());
        let mut bufs16 = Vec::new();
        for (i, s) in slots.iter().enumerate() {
            if in_bf16(i) {
                bufs.push(Vec::new());
                #[cfg(target_arch = "x86_64")]
                {
                    let n = stride16(s).checked_mul(config.max_batch);
                    bufs16.push(n.and_then(try_zeroed16).ok_or_else(|| alloc_err(n, 2))?);
                }
            } else {
                let n = s.window_stride.checked_mul(config.max_batch);
                bufs.push(n.and_then(try_zeroed).ok_or_else(|| alloc_err(n, 4))?);
                if exec != Exec::Faer {
                    bufs16.push(Vec::new());
                }
            }
        }
        #[cfg_attr(not(target_arch = "x86_64"), allow(unused_mut))]
        let mut bufs8 = Vec::new();
        #[cfg_attr(not(target_arch = "x86_64"), allow(unused_mut))]
        let mut scales = Vec::new();
        #[cfg(target_arch = "x86_64")]
        if matches!(exec, Exec::Vnni | Exec::Avx2Int8) {
            let int8 = model.packed_i8().ok_or_else(packing)?;
            for (i, s) in slots.iter().enumerate() {
                let quantized = matches!(steps.get(i), Some(Step::Conv { layer }) if int8[*layer].is_some());
                let n = (s.window_stride + crate::kernels::vnni::SLACK).checked_mul(config.max_batch);
                if quantized && exec == Exec::Vnni {
                    let mut v = Vec::new();
                    n.and_then(|n| v.try_reserve_exact(n).ok().map(|_| v.resize(n, 0u8))).ok_or_else(|| alloc_err(n, 1))?;
                    bufs8.push(v);
                } else {
                    bufs8.push(Vec::new());
                }
                if quantized && exec == Exec::Avx2Int8 {
                    bufs16[i] = n.and_then(try_zeroed16).ok_or_else(|| alloc_err(n, 2))?;
                }
            }
            scales.try_reserve_exact(config.max_batch).map_err(|_| alloc_err(Some(config.max_batch), 4))?;
            scales.resize(config.max_batch, 0.0f32);
        }
        let pool = (config.threads > 1).then(|| Pool::new(config.threads));
        let mut session = Session { model, config, exec, bf16, pool, steps, slots, bufs, bufs16, bufs8, scales, softmax };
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

    /// The time the calling thread has slept so far waiting for the session's worker threads to
    /// finish their parts of a layer (after a short spin), summed over every run; zero with one
    /// thread. Its growth across a run is the part of that run's time off the CPU that the
    /// engine's own threads account for (the daemon's per-window ledger).
    pub fn asleep_for_workers(&self) -> std::time::Duration {
        self.pool.as_ref().map_or(std::time::Duration::ZERO, Pool::asleep)
    }

    /// The layers (indices into the model's plan) this session computes in int8: the ones
    /// [`Precision::Int8`] quantizes (Table I: `[1]`, conv2), empty at every other precision.
    pub fn int8_layers(&self) -> Vec<usize> {
        #[cfg(target_arch = "x86_64")]
        if matches!(self.exec, Exec::Vnni | Exec::Avx2Int8) {
            if let Some(packed) = self.model.packed_i8() {
                return packed.iter().enumerate().filter(|(_, p)| p.is_some()).map(|(i, _)| i).collect();
            }
        }
        Vec::new()
    }

    /// Classifies `batch` windows. `input` is `[batch, time, channels]` row-major f32
    /// (channels-last, as samples arrive); `output` receives `[batch, classes]` probabilities
    /// (or raw outputs if the model has no softmax).
    pub fn run(&mut self, input: &[f32], batch: usize, output: &mut [f32]) -> Result<(), RunError> {
        self.run_inner(input, batch, output, None)
    }

    fn run_inner(&mut self, input: &[f32], batch: usize, output: &mut [f32], times: Option<&mut [std::time::Duration]>) -> Result<(), RunError> {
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
        let first_conv = matches!(self.steps.first(), Some(Step::Conv { .. }));
        for (b, window) in input.chunks_exact(s0.len).enumerate() {
            #[cfg(target_arch = "x86_64")]
            if matches!(self.exec, Exec::Amx | Exec::Avx512Bf16) && first_conv {
                let at = b * stride16(&s0) + s0.offset;
                for (d, &v) in self.bufs16[0][at..at + s0.len].iter_mut().zip(window) {
                    *d = crate::cpu::bf16_bits(v);
                }
                continue;
            }
            let at = b * s0.window_stride + s0.offset;
            let dst = &mut self.bufs[0][at..at + s0.len];
            if self.bf16 && first_conv {
                for (d, &v) in dst.iter_mut().zip(window) {
                    *d = crate::cpu::round_bf16(v);
                }
            } else {
                dst.copy_from_slice(window);
            }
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
    pub fn run_timed(&mut self, input: &[f32], batch: usize, output: &mut [f32], times: &mut [std::time::Duration]) -> Result<(), RunError> {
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
                    let next_conv = matches!(self.steps.get(si + 1), Some(Step::Conv { .. }));
                    match self.exec {
                        Exec::Faer => {
                            let weight = if self.bf16 {
                                let Some(Some(w)) = model.rounded_weights().map(|r| &r[layer]) else { unreachable!() };
                                w.as_slice()
                            } else {
                                &p.weight
                            };
                            let job = ConvJob {
                                conv: c,
                                weight,
                                bias: &p.bias,
                                src,
                                src_stride: src_slot.window_stride,
                                dst: dst.as_mut_ptr(),
                                dst_len: dst.len(),
                                dst_stride: dst_slot.window_stride,
                                dst_offset: dst_slot.offset,
                                batch,
                                round: self.bf16 && next_conv,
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
                        #[cfg(target_arch = "x86_64")]
                        Exec::Avx512 | Exec::Avx2 | Exec::Vnni | Exec::Avx2Int8 => {
                            let int8 = |l: usize| {
                                if matches!(self.exec, Exec::Vnni | Exec::Avx2Int8) {
                                    model.packed_i8().and_then(|v| v[l].as_ref())
                                } else {
                                    None
                                }
                            };
                            let next_int8 = match self.steps.get(si + 1) {
                                Some(Step::Conv { layer: l }) => int8(*l).is_some(),
                                _ => false,
                            };
                            // Outputs that the next layer quantizes are not rounded to bf16 first.
                            let round = self.bf16 && next_conv && !next_int8;
                            if let Some(w) = int8(layer) {
                                let layer = Int8Layer { conv: c, weight: w, bias: &p.bias, src, src_stride: src_slot.window_stride, dst: dst.as_mut_ptr(), dst_len: dst.len(), dst_slot, round };
                                let scales = &mut self.scales[..batch];
                                // SAFETY: each kernel runs only where its CPU features are
                                // present (AVX512_VNNI with AVX-512F; AVX2 with FMA).
                                unsafe {
                                    if self.exec == Exec::Vnni {
                                        layer.run(&self.pool, &mut self.bufs8[si], scales, crate::kernels::vnni::quantize, crate::kernels::vnni::conv);
                                    } else {
                                        layer.run(&self.pool, &mut self.bufs16[si], scales, crate::kernels::avx2int8::quantize, crate::kernels::avx2int8::conv);
                                    }
                                }
                                if let (Some(t), Some(t0)) = (times.as_deref_mut(), t0) {
                                    t[si] = t0.elapsed();
                                }
                                continue;
                            }
                            let Some(Some(w)) = model.packed_f32(self.bf16).map(|v| &v[layer]) else { unreachable!() };
                            // The AVX2 + FMA micro-kernel runs on the same panels.
                            let kernel: ConvFn<_, f32, *mut f32> = if matches!(self.exec, Exec::Avx2 | Exec::Avx2Int8) { crate::kernels::avx2::conv } else { crate::kernels::avx512::conv };
                            let job = Job {
                                conv: c,
                                kernel,
                                weight: w,
                                bias: &p.bias,
                                src,
                                row_k: c.kernel * c.in_channels,
                                bounds: Bounds { src_stride: src_slot.window_stride, src_len: src.len(), dst_stride: dst_slot.window_stride, dst_offset: dst_slot.offset, dst_len: dst.len() },
                                dst: dst.as_mut_ptr(),
                                batch,
                                round,
                                scales: None,
                            };
                            run_parts(&self.pool, w.panels(), &|u0, u1| job.run(u0, u1));
                        }
                        #[cfg(target_arch = "x86_64")]
                        Exec::Amx | Exec::Avx512Bf16 => {
                            let Some(Some(w)) = model.packed_amx().map(|v| &v[layer]) else { unreachable!() };
                            let (h16, t16) = self.bufs16.split_at_mut(si + 1);
                            let src16 = &h16[si];
                            let (dst, dst_len, dst_stride) = if next_conv {
                                let d = &mut t16[0];
                                (crate::kernels::amx::Dst::Bf16(d.as_mut_ptr()), d.len(), stride16(&dst_slot))
                            } else {
                                (crate::kernels::amx::Dst::F32(dst.as_mut_ptr()), dst.len(), dst_slot.window_stride)
                            };
                            // AMX tiles, or `vdpbf16ps` on the same layout.
                            let kernel: ConvFn<_, u16, _> = if self.exec == Exec::Amx { crate::kernels::amx::conv } else { crate::kernels::avx512bf16::conv };
                            let job = Job {
                                conv: c,
                                kernel,
                                weight: w,
                                bias: &p.bias,
                                src: src16,
                                row_k: (c.kernel * c.in_channels).div_ceil(crate::kernels::amx::KT) * crate::kernels::amx::KT,
                                bounds: Bounds { src_stride: stride16(&src_slot), src_len: src16.len(), dst_stride, dst_offset: dst_slot.offset, dst_len },
                                dst,
                                batch,
                                round: false,
                                scales: None,
                            };
                            run_parts(&self.pool, w.blocks(), &|u0, u1| job.run(u0, u1));
                        }
                    }
                }
                Step::Dense { layer } => {
                    let LayerPlan::Dense(d) = model.plan()[layer] else { unreachable!() };
                    let Some(p) = model.params(layer) else { unreachable!() };
                    let w = MatRef::from_row_major_slice(&p.weight, d.inputs, d.units);
                    let x = MatRef::from_row_major_slice_with_stride(&src[..(batch - 1) * src_slot.window_stride + d.inputs], batch, d.inputs, src_slot.window_stride);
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

/// One int8 convolution over a batch, on either int8 kernel: each window's input quantized to
/// `I` levels beside its f32 values, then the kernel's job split across the pool.
#[cfg(target_arch = "x86_64")]
struct Int8Layer<'a> {
    conv: crate::spec::ConvPlan,
    weight: &'a crate::kernels::vnni::PackedI8,
    bias: &'a [f32],
    /// The f32 input and its window stride.
    src: &'a [f32],
    src_stride: usize,
    dst: *mut f32,
    dst_len: usize,
    dst_slot: Slot,
    round: bool,
}

#[cfg(target_arch = "x86_64")]
impl Int8Layer<'_> {
    /// `levels` holds each window's levels at stride `src_stride + vnni::SLACK` (the slack
    /// zeroed), `scales` one scale per window of the batch.
    ///
    /// # Safety
    /// The CPU must have the features `quantize` and `kernel` need.
    unsafe fn run<I: Sync>(
        &self,
        pool: &Option<Pool>,
        levels: &mut [I],
        scales: &mut [f32],
        quantize: unsafe fn(&[f32], &mut [I]) -> f32,
        kernel: ConvFn<crate::kernels::vnni::PackedI8, I, *mut f32>,
    ) {
        let ws = self.src_stride;
        let wq = ws + crate::kernels::vnni::SLACK;
        for (b, scale) in scales.iter_mut().enumerate() {
            // SAFETY: forwarded from the caller.
            *scale = unsafe { quantize(&self.src[b * ws..(b + 1) * ws], &mut levels[b * wq..b * wq + ws]) };
        }
        let c = self.conv;
        let job = Job {
            conv: c,
            kernel,
            weight: self.weight,
            bias: self.bias,
            src: levels,
            row_k: (c.kernel * c.in_channels).div_ceil(4) * 4,
            bounds: Bounds { src_stride: wq, src_len: levels.len(), dst_stride: self.dst_slot.window_stride, dst_offset: self.dst_slot.offset, dst_len: self.dst_len },
            dst: self.dst,
            batch: scales.len(),
            round: self.round,
            scales: Some(scales),
        };
        run_parts(pool, self.weight.blocks(), &|u0, u1| job.run(u0, u1));
    }
}
