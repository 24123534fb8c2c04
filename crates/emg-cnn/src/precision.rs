//! Which numbers a session computes in and which kernel computes them: [`Precision`],
//! [`Kernel`] and the [`SessionConfig`] that resolves them against the CPU.

use crate::error::SessionError;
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
    /// kernels, `Int8` on the int8 kernels, else `F32`.
    Auto,
    /// u8 activations x int8 weights summed exactly in i32 on the convolutions where the f32
    /// FMA rate bounds the layer (ReLU input, at least 32 output rows: Table I's conv2), `Bf16`
    /// on the others; on [`Kernel::Avx512Vnni`] (AVX512_VNNI) or, without it, [`Kernel::Avx2Int8`]
    /// (AVX2 + FMA; the same bits). Never chosen by `Auto`: opt in where a CPU without AMX needs
    /// the speed (the crate docs give the error).
    /// A session also holds a copy of each quantized layer's input as levels (one byte per value
    /// on `Avx512Vnni`, two on `Avx2Int8`; Table I: about 67 / 134 KB per window), which
    /// [`crate::Footprint`] does not count.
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
/// variable [`KERNEL_ENV`] (`EMG_CNN_KERNEL=faer|avx2|avx512|avx512bf16|amx|avx512vnni|avx2int8|auto`) names another one that runs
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
    /// AVX2 `vpmaddwd` on the layers [`Precision::Int8`] quantizes (the same quantization, packed
    /// weights and i32 sums as `Avx512Vnni`, so the same bits), the AVX2 + FMA kernel with bf16
    /// weights on the others; int8 only, for CPUs without AVX512_VNNI.
    Avx2Int8,
}

/// The environment variable that steers [`Kernel::Auto`]: `faer`, `avx2`, `avx512`, `avx512bf16`, `amx`, `avx512vnni`, `avx2int8` or `auto`.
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
            "avx2int8" | "avx2-int8" => Ok(Kernel::Avx2Int8),
            _ => Err(format!("unknown kernel {s:?}: expected faer, avx2, avx512, avx512bf16, amx, avx512vnni, avx2int8 or auto")),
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
            Kernel::Avx2Int8 => "avx2int8",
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
            Kernel::Avx2Int8 => cfg!(target_arch = "x86_64") && crate::cpu::has_avx2_fma(),
        }
    }

    /// The kernels this machine runs (not `Auto`), portable first.
    pub fn available() -> Vec<Kernel> {
        [Kernel::Faer, Kernel::Avx2F32, Kernel::Avx512F32, Kernel::Avx512Bf16, Kernel::AmxBf16, Kernel::Avx512Vnni, Kernel::Avx2Int8].into_iter().filter(|k| k.is_supported()).collect()
    }

    /// Whether the kernel computes at `precision` (`Auto` resolved): the AMX and AVX512_BF16
    /// kernels compute bf16 only, `Avx512Vnni` and `Avx2Int8` int8 only, faer and the AVX-512F
    /// and AVX2 kernels f32 and bf16.
    pub fn computes(self, precision: Precision) -> bool {
        match self {
            Kernel::Avx512Vnni | Kernel::Avx2Int8 => precision == Precision::Int8,
            _ if precision == Precision::Int8 => false,
            Kernel::AmxBf16 | Kernel::Avx512Bf16 => precision != Precision::F32,
            _ => true,
        }
    }

    /// The fastest kernel here for a resolved precision.
    fn fastest(precision: Precision) -> Kernel {
        if precision == Precision::Int8 {
            // `resolve` refuses int8 where neither runs.
            if Kernel::Avx512Vnni.is_supported() {
                Kernel::Avx512Vnni
            } else {
                Kernel::Avx2Int8
            }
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
                if precision == Precision::Int8 && !(Kernel::Avx512Vnni.is_supported() || Kernel::Avx2Int8.is_supported()) {
                    return Err(err("int8 needs AVX512_VNNI (the avx512vnni kernel) or AVX2 + FMA (avx2int8), which this CPU lacks"));
                }
                let wanted = match std::env::var(KERNEL_ENV) {
                    Ok(v) => v.parse::<Kernel>().map_err(|_| SessionError::Kernel {
                        kernel: self.kernel,
                        precision: self.precision,
                        reason: "EMG_CNN_KERNEL is not one of faer, avx2, avx512, avx512bf16, amx, avx512vnni, avx2int8, auto",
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
                    Precision::Auto if matches!(k, Kernel::Avx512Vnni | Kernel::Avx2Int8) => Precision::Int8,
                    Precision::Auto if !k.computes(Precision::F32) => Precision::Bf16,
                    Precision::Auto => Precision::F32,
                    p => p,
                };
                if !k.computes(precision) {
                    return Err(err(match k {
                        Kernel::Avx512Vnni | Kernel::Avx2Int8 => "this kernel computes int8 only",
                        _ if precision == Precision::Int8 => "int8 runs on the avx512vnni and avx2int8 kernels only",
                        _ => "this kernel computes bf16 only",
                    }));
                }
                Ok((k, precision))
            }
        }
    }
}
