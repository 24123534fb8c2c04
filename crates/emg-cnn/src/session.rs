//! [`Session`]: the scratch buffers and the forward pass.

use std::sync::Arc;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::error::{RunError, SessionError};
use crate::limits::MAX_THREADS;
use crate::model::Model;
use crate::pool::Pool;
use crate::spec::{Activation, ConvPlan, LayerPlan, ModelSpec};

/// Numeric precision of the convolutions (dense layers always compute in f32).
///
/// `Bf16` rounds the conv weights and every activation that enters a convolution (the input
/// window included) to bfloat16, multiplies them exactly and accumulates in f32; bias and
/// activation are applied to the f32 accumulators. See the crate docs for its error bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Precision {
    /// f32 everywhere (the default).
    #[default]
    F32,
    /// bf16 weights and conv inputs, f32 accumulation.
    Bf16,
    /// With [`Kernel::Auto`]: `Bf16` where an AVX-512 kernel runs (AMX, AVX512_BF16, or AVX-512F
    /// with bf16 weights), `F32` on AVX2 and faer. With a kernel named explicitly: `Bf16` on the bf16-only
    /// kernels, `Int8` on [`Kernel::Avx512Vnni`], else `F32`.
    Auto,
    /// u8 activations x int8 weights summed exactly in i32 on the convolutions where the f32
    /// FMA rate bounds the layer (ReLU input, at least 32 output rows: Table I's conv2), `Bf16`
    /// on the others; the [`Kernel::Avx512Vnni`] kernel only (AVX512_VNNI). Never chosen by
    /// `Auto`: opt in where a CPU without AMX needs the speed (the crate docs give the error).
    /// A session also holds a u8 copy of each quantized layer's input (one byte per value, Table
    /// I: about 67 KB per window), which [`crate::Footprint`] does not count.
    Int8,
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "f32" => Ok(Precision::F32),
            "bf16" => Ok(Precision::Bf16),
            "auto" => Ok(Precision::Auto),
            "int8" => Ok(Precision::Int8),
            _ => Err(format!("unknown precision {s:?}: expected f32, bf16, int8 or auto")),
        }
    }
}

/// Which implementation computes the convolutions.
///
/// `Auto` picks the fastest one this CPU runs for the precision, unless the environment
/// variable [`KERNEL_ENV`] (`EMG_CNN_KERNEL=faer|avx512|avx512bf16|amx|avx512vnni|auto`) names another one that runs
/// here at that precision. An explicit kernel is used as is ([`Session::try_new`] refuses one
/// the CPU cannot run; [`Session::new`] falls back to `Auto`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Kernel {
    /// Pick at run time (see above).
    #[default]
    Auto,
    /// Portable: faer matrix products on the canonical weights. At `Bf16` precision the
    /// weights and conv inputs are rounded to bf16 and computed in f32 (emulated bf16).
    Faer,
    /// AVX-512F micro-kernel on packed f32 weights (x86_64 with AVX-512F). At `Bf16` precision
    /// the packed weights are bf16 (half the bytes to stream), widened to f32 in registers:
    /// emulated bf16 like `Faer`, any AVX-512F CPU.
    Avx512F32,
    /// AVX2 + FMA micro-kernel on the same packed panels as `Avx512F32` (f32, or bf16 weights
    /// widened in registers), for x86_64 CPUs without AVX-512: the same sums in the same order.
    Avx2F32,
    /// AVX512_BF16 `vdpbf16ps` on the AMX layout (bf16 weights, bf16 conv inputs), bf16 only,
    /// for CPUs with AVX512_BF16 and no AMX (Cooper Lake, AMD Zen 4 and 5). Chosen only when
    /// named: where it was measured (a Sapphire-Rapids-class core) `vdpbf16ps` ran at half the
    /// f32 FMA rate and `Avx512F32` with bf16 weights was faster (see the crate docs).
    Avx512Bf16,
    /// AMX tiles, bf16 only (x86_64 with AMX-BF16 and the OS's permission).
    AmxBf16,
    /// AVX512_VNNI `vpdpbusd` on the layers [`Precision::Int8`] quantizes, the AVX-512F kernel
    /// with bf16 weights on the others; int8 only.
    Avx512Vnni,
}

/// The environment variable that steers [`Kernel::Auto`]: `faer`, `avx2`, `avx512`, `avx512bf16`, `amx`, `avx512vnni` or `auto`.
pub const KERNEL_ENV: &str = "EMG_CNN_KERNEL";

impl std::str::FromStr for Kernel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "auto" | "" => Ok(Kernel::Auto),
            "faer" => Ok(Kernel::Faer),
            "avx2" | "avx2f32" | "avx2-f32" => Ok(Kernel::Avx2F32),
            "avx512" | "avx512f32" | "avx512-f32" => Ok(Kernel::Avx512F32),
            "avx512bf16" | "avx512-bf16" => Ok(Kernel::Avx512Bf16),
            "amx" | "amxbf16" | "amx-bf16" => Ok(Kernel::AmxBf16),
            "avx512vnni" | "avx512-vnni" | "vnni" => Ok(Kernel::Avx512Vnni),
            _ => Err(format!("unknown kernel {s:?}: expected faer, avx2, avx512, avx512bf16, amx, avx512vnni or auto")),
        }
    }
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Kernel::Auto => "auto",
            Kernel::Faer => "faer",
            Kernel::Avx2F32 => "avx2",
            Kernel::Avx512F32 => "avx512",
            Kernel::Avx512Bf16 => "avx512bf16",
            Kernel::AmxBf16 => "amx",
            Kernel::Avx512Vnni => "avx512vnni",
        })
    }
}

impl Kernel {
    /// Whether this CPU (and OS) runs the kernel. `Auto` and `Faer` always do.
    pub fn is_supported(self) -> bool {
        match self {
            Kernel::Auto | Kernel::Faer => true,
            Kernel::Avx512F32 => cfg!(target_arch = "x86_64") && crate::cpu::has_avx512f(),
            Kernel::Avx2F32 => cfg!(target_arch = "x86_64") && crate::cpu::has_avx2_fma(),
            Kernel::Avx512Bf16 => cfg!(target_arch = "x86_64") && crate::cpu::has_avx512bf16(),
            Kernel::AmxBf16 => cfg!(target_arch = "x86_64") && crate::cpu::amx_usable(),
            Kernel::Avx512Vnni => cfg!(target_arch = "x86_64") && crate::cpu::has_avx512vnni(),
        }
    }

    /// The kernels this machine runs (not `Auto`), portable first.
    pub fn available() -> Vec<Kernel> {
        [Kernel::Faer, Kernel::Avx2F32, Kernel::Avx512F32, Kernel::Avx512Bf16, Kernel::AmxBf16, Kernel::Avx512Vnni].into_iter().filter(|k| k.is_supported()).collect()
    }

    /// Whether the kernel computes at `precision` (`Auto` resolved): the AMX and AVX512_BF16
    /// kernels compute bf16 only, `Avx512Vnni` int8 only, faer and the AVX-512F kernel f32 and bf16.
    pub fn computes(self, precision: Precision) -> bool {
        match self {
            Kernel::Avx512Vnni => precision == Precision::Int8,
            _ if precision == Precision::Int8 => false,
            Kernel::AmxBf16 | Kernel::Avx512Bf16 => precision != Precision::F32,
            _ => true,
        }
    }

    /// The fastest kernel here for a resolved precision.
    fn fastest(precision: Precision) -> Kernel {
        if precision == Precision::Int8 {
            // The one int8 kernel (`resolve` refuses int8 where it does not run).
            Kernel::Avx512Vnni
        } else if precision == Precision::Bf16 && Kernel::AmxBf16.is_supported() {
            Kernel::AmxBf16
        } else if Kernel::Avx512F32.is_supported() {
            Kernel::Avx512F32
        } else if Kernel::Avx2F32.is_supported() {
            Kernel::Avx2F32
        } else {
            Kernel::Faer
        }
    }
}

/// How a session runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SessionConfig {
    /// Threads for the matrix products. 1 runs on the calling thread with no pool at all.
    pub threads: usize,
    /// Largest batch (windows per call) the session allocates for. Scratch grows linearly
    /// with it (Table I: about 0.5 MiB per window); see [`crate::Footprint`].
    pub max_batch: usize,
    /// Numeric precision of the convolutions (default [`Precision::F32`]).
    pub precision: Precision,
    /// Which implementation runs them (default [`Kernel::Auto`]).
    pub kernel: Kernel,
}

impl Default for SessionConfig {
    fn default() -> Self {
        SessionConfig { threads: 1, max_batch: 1, precision: Precision::F32, kernel: Kernel::Auto }
    }
}

impl SessionConfig {
    /// The kernel and precision this configuration runs with here (neither `Auto`), or why it
    /// cannot run.
    pub fn resolve(&self) -> Result<(Kernel, Precision), SessionError> {
        let err = |reason| SessionError::Kernel { kernel: self.kernel, precision: self.precision, reason };
        match self.kernel {
            Kernel::Auto => {
                let precision = match self.precision {
                    // bf16 wherever the kernel that would run it is an AVX-512 one: AMX, or the
                    // AVX-512F kernel's bf16 weights (half the bytes to stream; lib.rs). On faer
                    // bf16 is emulated at f32's speed, and on AVX2 the FMA rate bounds the
                    // window, not the weight stream.
                    Precision::Auto if !matches!(Kernel::fastest(Precision::Bf16), Kernel::Faer | Kernel::Avx2F32) => Precision::Bf16,
                    Precision::Auto => Precision::F32,
                    p => p,
                };
                if precision == Precision::Int8 && !Kernel::Avx512Vnni.is_supported() {
                    return Err(err("int8 needs AVX512_VNNI (the avx512vnni kernel), which this CPU lacks"));
                }
                let wanted = match std::env::var(KERNEL_ENV) {
                    Ok(v) => v.parse::<Kernel>().map_err(|_| SessionError::Kernel {
                        kernel: self.kernel,
                        precision: self.precision,
                        reason: "EMG_CNN_KERNEL is not one of faer, avx2, avx512, avx512bf16, amx, avx512vnni, auto",
                    })?,
                    Err(_) => Kernel::Auto,
                };
                let kernel = if wanted != Kernel::Auto && wanted.is_supported() && wanted.computes(precision) { wanted } else { Kernel::fastest(precision) };
                Ok((kernel, precision))
            }
            k => {
                if !k.is_supported() {
                    return Err(err("this CPU (or OS) does not run it"));
                }
                let precision = match self.precision {
                    Precision::Auto if k == Kernel::Avx512Vnni => Precision::Int8,
                    Precision::Auto if !k.computes(Precision::F32) => Precision::Bf16,
                    Precision::Auto => Precision::F32,
                    p => p,
                };
                if !k.computes(precision) {
                    return Err(err(match k {
                        Kernel::Avx512Vnni => "this kernel computes int8 only",
                        _ if precision == Precision::Int8 => "int8 runs on the avx512vnni kernel only",
                        _ => "this kernel computes bf16 only",
                    }));
                }
                Ok((k, precision))
            }
        }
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

/// `n` zeroed bf16 slots, or `None` if the allocator refuses.
fn try_zeroed16(n: usize) -> Option<Vec<u16>> {
    let mut v = Vec::new();
    v.try_reserve_exact(n).ok()?;
    v.resize(n, 0);
    Some(v)
}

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
    /// empty otherwise.
    bufs16: Vec<Vec<u16>>,
    /// Int8: the u8 inputs of the int8 layers (window stride `window_stride + vnni::SLACK`),
    /// beside their f32 inputs; empty for every other slot, and for every other precision.
    bufs8: Vec<Vec<u8>>,
    /// Int8: the activation scale of each window of the layer being computed.
    scales: Vec<f32>,
    softmax: bool,
}

/// bf16 values between windows of a bf16 buffer of `slot`.
#[cfg(target_arch = "x86_64")]
fn stride16(slot: &Slot) -> usize {
    slot.window_stride + crate::amx::SLACK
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
        if exec == Exec::Vnni {
            let int8 = model.packed_i8().ok_or_else(packing)?;
            for (i, s) in slots.iter().enumerate() {
                let quantized = matches!(steps.get(i), Some(Step::Conv { layer }) if int8[*layer].is_some());
                if quantized {
                    let n = (s.window_stride + crate::vnni::SLACK).checked_mul(config.max_batch);
                    let mut v = Vec::new();
                    n.and_then(|n| v.try_reserve_exact(n).ok().map(|_| v.resize(n, 0u8))).ok_or_else(|| alloc_err(n, 1))?;
                    bufs8.push(v);
                } else {
                    bufs8.push(Vec::new());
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

    /// The layers (indices into the model's plan) this session computes in int8: the ones
    /// [`Precision::Int8`] quantizes (Table I: `[1]`, conv2), empty at every other precision.
    pub fn int8_layers(&self) -> Vec<usize> {
        #[cfg(target_arch = "x86_64")]
        if self.exec == Exec::Vnni {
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
                        Exec::Avx512 | Exec::Avx2 | Exec::Vnni => {
                            let int8 = |l: usize| {
                                if self.exec == Exec::Vnni {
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
                                let ws = src_slot.window_stride;
                                let ws8 = ws + crate::vnni::SLACK;
                                let q = &mut self.bufs8[si];
                                for b in 0..batch {
                                    // SAFETY: this kernel runs only where AVX512_VNNI (and so
                                    // AVX-512F) is present.
                                    self.scales[b] = unsafe { crate::vnni::quantize(&src[b * ws..(b + 1) * ws], &mut q[b * ws8..b * ws8 + ws]) };
                                }
                                let job = VnniJob {
                                    conv: c,
                                    weight: w,
                                    bias: &p.bias,
                                    src: &self.bufs8[si],
                                    src_stride: ws8,
                                    scales: &self.scales[..batch],
                                    dst: dst.as_mut_ptr(),
                                    dst_len: dst.len(),
                                    dst_stride: dst_slot.window_stride,
                                    dst_offset: dst_slot.offset,
                                    round,
                                };
                                run_parts(&self.pool, w.blocks(), &|u0, u1| job.run(u0, u1));
                                if let (Some(t), Some(t0)) = (times.as_deref_mut(), t0) {
                                    t[si] = t0.elapsed();
                                }
                                continue;
                            }
                            let Some(Some(w)) = model.packed_f32(self.bf16).map(|v| &v[layer]) else { unreachable!() };
                            let job = AvxJob {
                                conv: c,
                                weight: w,
                                bias: &p.bias,
                                src,
                                src_stride: src_slot.window_stride,
                                dst: dst.as_mut_ptr(),
                                dst_len: dst.len(),
                                dst_stride: dst_slot.window_stride,
                                dst_offset: dst_slot.offset,
                                batch,
                                round,
                                avx2: self.exec == Exec::Avx2,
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
                                (crate::amx::Dst::Bf16(d.as_mut_ptr()), d.len(), stride16(&dst_slot))
                            } else {
                                (crate::amx::Dst::F32(dst.as_mut_ptr()), dst.len(), dst_slot.window_stride)
                            };
                            let job = Bf16Job {
                                tiles: self.exec == Exec::Amx,
                                conv: c,
                                weight: w,
                                bias: &p.bias,
                                src: src16,
                                src_stride: stride16(&src_slot),
                                dst,
                                dst_len,
                                dst_stride,
                                dst_offset: dst_slot.offset,
                                batch,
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

/// Output channels `[n0, n1)` of part `i` of `parts`, on 16-float (one AVX-512 register)
/// boundaries where possible.
fn split(n: usize, parts: usize, i: usize) -> (usize, usize) {
    let edge = |j: usize| if j >= parts { n } else { ((n * j / parts + 8) / 16 * 16).min(n) };
    (edge(i), edge(i + 1))
}

/// Runs `f(u0, u1)` over `units` work units, split evenly across the pool's threads (or all
/// of them on the caller).
fn run_parts(pool: &Option<Pool>, units: usize, f: &(dyn Fn(usize, usize) + Sync)) {
    match pool {
        None => f(0, units),
        Some(pool) => {
            let parts = pool.threads();
            pool.run(&|i| f(units * i / parts, units * (i + 1) / parts));
        }
    }
}

/// One convolution over a batch on the AVX-512 kernel, splittable by 32-filter panel.
#[cfg(target_arch = "x86_64")]
struct AvxJob<'a> {
    conv: ConvPlan,
    weight: &'a crate::avx512::PackedF32,
    bias: &'a [f32],
    src: &'a [f32],
    src_stride: usize,
    /// Parts write disjoint column ranges: shared as a raw pointer.
    dst: *mut f32,
    dst_len: usize,
    dst_stride: usize,
    dst_offset: usize,
    batch: usize,
    round: bool,
    /// The AVX2 + FMA micro-kernel on the same panels.
    avx2: bool,
}

// SAFETY: parts only read the shared slices and write disjoint channel ranges of `dst`.
#[cfg(target_arch = "x86_64")]
unsafe impl Sync for AvxJob<'_> {}

#[cfg(target_arch = "x86_64")]
impl AvxJob<'_> {
    /// Computes panels `[p0, p1)` of every window.
    fn run(&self, p0: usize, p1: usize) {
        let c = &self.conv;
        if p0 >= p1 {
            return;
        }
        let k = c.kernel * c.in_channels;
        let src_row = c.stride * c.in_channels;
        assert!((c.out_time - 1) * src_row + k <= self.src_stride && self.bias.len() == c.filters);
        for b in 0..self.batch {
            let out_at = b * self.dst_stride + self.dst_offset;
            assert!(out_at + (c.out_time - 1) * c.filters + c.filters <= self.dst_len, "conv output out of bounds");
            assert!((b + 1) * self.src_stride <= self.src.len(), "conv input out of bounds");
            let args = crate::avx512::ConvArgs {
                // SAFETY: in bounds (checked above).
                src: unsafe { self.src.as_ptr().add(b * self.src_stride) },
                src_row,
                m: c.out_time,
                dst: unsafe { self.dst.add(out_at) },
                dst_row: c.filters,
                bias: self.bias.as_ptr(),
                relu: c.activation == Activation::Relu,
                round: self.round,
            };
            // SAFETY: the session picks these kernels only when AVX-512F (AVX2 + FMA) is
            // present; the buffers were checked above; parts write disjoint panels, and the
            // caller waits for all.
            unsafe {
                if self.avx2 {
                    crate::avx2::conv(&args, self.weight, p0, p1)
                } else {
                    crate::avx512::conv(&args, self.weight, p0, p1)
                }
            };
        }
    }
}

/// One convolution over a batch on the bf16 layout (AMX tiles, or AVX512_BF16), splittable by
/// 16-filter block.
#[cfg(target_arch = "x86_64")]
struct Bf16Job<'a> {
    /// AMX tiles; `false`: `vdpbf16ps`.
    tiles: bool,
    conv: ConvPlan,
    weight: &'a crate::amx::PackedAmx,
    bias: &'a [f32],
    src: &'a [u16],
    src_stride: usize,
    dst: crate::amx::Dst,
    dst_len: usize,
    dst_stride: usize,
    dst_offset: usize,
    batch: usize,
}

// SAFETY: parts only read the shared slices and write disjoint channel ranges of `dst`.
#[cfg(target_arch = "x86_64")]
unsafe impl Sync for Bf16Job<'_> {}

#[cfg(target_arch = "x86_64")]
impl Bf16Job<'_> {
    /// Computes blocks `[b0, b1)` of every window.
    fn run(&self, b0: usize, b1: usize) {
        use crate::amx::{Dst, KT};
        let c = &self.conv;
        if b0 >= b1 {
            return;
        }
        let k = c.kernel * c.in_channels;
        let src_row = c.stride * c.in_channels;
        assert!((c.out_time - 1) * src_row + k.div_ceil(KT) * KT <= self.src_stride && self.bias.len() == c.filters);
        for b in 0..self.batch {
            let out_at = b * self.dst_stride + self.dst_offset;
            assert!(out_at + (c.out_time - 1) * c.filters + c.filters <= self.dst_len, "conv output out of bounds");
            assert!((b + 1) * self.src_stride <= self.src.len(), "conv input out of bounds");
            // SAFETY: in bounds (checked above).
            let dst = unsafe {
                match self.dst {
                    Dst::F32(p) => Dst::F32(p.add(out_at)),
                    Dst::Bf16(p) => Dst::Bf16(p.add(out_at)),
                }
            };
            let args = crate::amx::ConvArgs {
                src: unsafe { self.src.as_ptr().add(b * self.src_stride) },
                src_row,
                m: c.out_time,
                dst,
                dst_row: c.filters,
                bias: self.bias.as_ptr(),
                relu: c.activation == Activation::Relu,
            };
            // SAFETY: the session picks these kernels only when AMX is usable (AVX-512F
            // included) or AVX512_BF16 is present (AVX-512F included); the buffers were checked
            // above (the bf16 buffers carry the K-padding slack); parts write disjoint blocks,
            // and the caller waits for all.
            unsafe {
                if self.tiles {
                    crate::amx::conv(&args, self.weight, b0, b1)
                } else {
                    crate::avx512bf16::conv(&args, self.weight, b0, b1)
                }
            };
        }
    }
}

/// One int8 convolution over a batch (`vpdpbusd`), splittable by 16-filter block.
#[cfg(target_arch = "x86_64")]
struct VnniJob<'a> {
    conv: ConvPlan,
    weight: &'a crate::vnni::PackedI8,
    bias: &'a [f32],
    /// The quantized inputs, `src_stride` bytes per window (the K-padding slack included).
    src: &'a [u8],
    src_stride: usize,
    /// One activation scale per window.
    scales: &'a [f32],
    dst: *mut f32,
    dst_len: usize,
    dst_stride: usize,
    dst_offset: usize,
    round: bool,
}

// SAFETY: parts only read the shared slices and write disjoint channel ranges of `dst`.
#[cfg(target_arch = "x86_64")]
unsafe impl Sync for VnniJob<'_> {}

#[cfg(target_arch = "x86_64")]
impl VnniJob<'_> {
    /// Computes blocks `[b0, b1)` of every window.
    fn run(&self, b0: usize, b1: usize) {
        let c = &self.conv;
        if b0 >= b1 {
            return;
        }
        let k = c.kernel * c.in_channels;
        let src_row = c.stride * c.in_channels;
        assert!((c.out_time - 1) * src_row + k.div_ceil(4) * 4 <= self.src_stride && self.bias.len() == c.filters);
        for (b, &scale) in self.scales.iter().enumerate() {
            let out_at = b * self.dst_stride + self.dst_offset;
            assert!(out_at + (c.out_time - 1) * c.filters + c.filters <= self.dst_len, "conv output out of bounds");
            assert!((b + 1) * self.src_stride <= self.src.len(), "conv input out of bounds");
            let args = crate::vnni::ConvArgs {
                // SAFETY: in bounds (checked above).
                src: unsafe { self.src.as_ptr().add(b * self.src_stride) },
                src_row,
                scale,
                m: c.out_time,
                dst: unsafe { self.dst.add(out_at) },
                dst_row: c.filters,
                bias: self.bias.as_ptr(),
                relu: c.activation == Activation::Relu,
                round: self.round,
            };
            // SAFETY: the session picks this kernel only where AVX512_VNNI and AVX-512F are
            // present; the buffers were checked above (the u8 buffers carry the K-padding
            // slack); parts write disjoint blocks, and the caller waits for all.
            unsafe { crate::vnni::conv(&args, self.weight, b0, b1) };
        }
    }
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
    /// Round the outputs to bf16 (emulated bf16 precision, next layer a convolution).
    round: bool,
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
