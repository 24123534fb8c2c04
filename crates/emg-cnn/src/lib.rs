//! # emg-cnn
//!
//! A Conv1D inference engine for raw-EMG gesture classifiers: the network of Jafarzadeh, Hussey
//! and Tadesse (2019), Table I, or any other stack of `conv1d`, `flatten`, `dense`, `dropout`
//! and a final `softmax`, computed in f32 on [faer](https://docs.rs/faer) matrix products.
//!
//! - A [`ModelSpec`] describes the stack; [`ModelSpec::table1`] is the paper's network.
//! - A [`Model`] is the checked spec plus its weights, immutable, shareable across threads.
//!   [`Model::load`] reads a self-describing safetensors file.
//! - A [`Session`] owns every scratch buffer: after [`Session::try_new`] (or [`Session::new`]),
//!   [`Session::run`] performs no heap allocation.
//!
//! ## Untrusted files
//!
//! A weights file decides, through its metadata, how much memory and compute a model needs.
//! Loading checks it all before allocating: every dimension >= 1 and every product checked
//! ([`ModelSpec::plan`]); parameters, session scratch ([`Footprint`]) and operations per window
//! within [`LoadLimits`] (default 4 GiB and 32 GFLOP, [`Model::load_with_limits`] for others);
//! every tensor's name, shape, dtype and values; and the forward pass on four probe windows (zeros, pseudo-random, and at 10 mV) must
//! give finite outputs. [`Session::try_new`] refuses a `max_batch` whose scratch exceeds the
//! model's limit instead of aborting on the allocation.
//!
//! ```
//! use std::sync::Arc;
//! use emg_cnn::{Model, ModelSpec, Session, SessionConfig};
//!
//! // A small network for an 8-channel, 200 Hz armband: 40 samples (200 ms) per window.
//! let spec: ModelSpec = serde_json::from_str(r#"{
//!     "input": {"time": 40, "channels": 8}, "sample_rate_hz": 200.0, "units": "mV",
//!     "class_names": ["rest", "fist", "open"],
//!     "layers": [
//!         {"type": "conv1d", "filters": 16, "kernel": 5, "stride": 2, "padding": "same", "activation": "relu"},
//!         {"type": "flatten"},
//!         {"type": "dense", "units": 3},
//!         {"type": "softmax"}
//!     ]}"#).unwrap();
//! let model = Arc::new(Model::random(spec, 7).unwrap());
//!
//! // Save and load it back: the file carries the architecture in its metadata.
//! let path = std::env::temp_dir().join("emg-cnn-doc-example.safetensors");
//! model.save(&path, emg_cnn::StorageDtype::F32).unwrap();
//! let model = Arc::new(Model::load(&path).unwrap());
//!
//! let mut session = Session::new(model, SessionConfig { threads: 1, max_batch: 1, ..SessionConfig::default() });
//! let window = vec![0.01f32; 40 * 8]; // [time, channels], channels-last
//! let mut probs = [0.0f32; 3];
//! session.run_one(&window, &mut probs).unwrap();
//! assert!((probs.iter().sum::<f32>() - 1.0).abs() < 1e-5);
//! ```
//!
//! ## Weights file
//!
//! One safetensors file holds everything:
//!
//! - metadata `emg_cnn.format` = `"1"` and `emg_cnn.spec` = the [`ModelSpec`] as JSON (input
//!   shape, sample rate, units, class names, layers); any other metadata is kept;
//! - for every conv or dense layer at index `i` of `layers`: `layers.{i}.weight` and
//!   `layers.{i}.bias`, as F32, F16 or BF16 (computed in f32).
//!
//! Canonical layouts (row-major):
//!
//! | layer | weight | bias | from PyTorch | from Keras |
//! |---|---|---|---|---|
//! | conv1d | `[kernel, in, filters]` | `[filters]` | `Conv1d.weight` `[out, in, k]`: `permute(2, 1, 0)` | `Conv1D` kernel `[k, in, out]`: as is |
//! | dense | `[inputs, units]` | `[units]` | `Linear.weight` `[out, in]`: transpose | `Dense` kernel `[in, out]`: as is |
//!
//! Flatten is channels-last (`t * C + c`), as Keras does. PyTorch's `flatten` of a `[C, T]`
//! activation orders `c * T + t`, so the first dense layer after a flatten needs its input rows
//! permuted when exporting from PyTorch: row `t * C + c` of ours is column `c * T + t` of
//! `Linear.weight`.
//!
//! `same` padding is TensorFlow's: `out = ceil(in / stride)`,
//! `pad_total = max((out - 1) * stride + kernel - in, 0)`, `pad_left = floor(pad_total / 2)`,
//! the rest on the right. PyTorch's `padding="same"` only exists for stride 1 and pads
//! differently, so a PyTorch model must pad explicitly with `F.pad(x, (left, right))`.
//!
//! ## How it computes
//!
//! Input is channels-last `[T, C]`. A stride-`s` convolution's patch matrix over channels-last
//! data is a strided view of the (pre-padded) input: row `i` starts at `i * s * C` and spans
//! `k * C` contiguous floats, so each convolution is one matrix product against the
//! `[k * C, filters]` weight matrix with no im2col copy, followed by a fused bias + ReLU pass.
//! Each layer writes straight into the interior of the next layer's zero-padded buffer.
//!
//! ## Kernels and precision
//!
//! [`SessionConfig::precision`] picks the numerics, [`SessionConfig::kernel`] the
//! implementation; [`Session::config`] tells what was resolved.
//!
//! | kernel | precision | needs | what |
//! |---|---|---|---|
//! | [`Kernel::Faer`] | f32, bf16 (emulated) | nothing | faer products on the canonical weights (the portable reference) |
//! | [`Kernel::Avx512F32`] | f32, bf16 (emulated) | AVX-512F | packed 32-filter weight panels (bf16 pairs at bf16, widened in registers), 14 x 32 (13 x 32) register-tiled FMA micro-kernel |
//! | [`Kernel::Avx2F32`] | f32, bf16 (emulated) | AVX2 + FMA | the same panels, half a panel at a time: 6 x 16 (5 x 16) register-tiled FMA micro-kernel, the AVX-512F kernel's sums in the same order (CPUs without AVX-512: AMD Zen 1-3, Intel Haswell onwards) |
//! | [`Kernel::Avx512Bf16`] | bf16 | AVX-512F + AVX512_BF16 | the AMX layout, `vdpbf16ps` into 14 x 32 f32 register tiles (CPUs without AMX: Cooper Lake, Zen 4 / 5) |
//! | [`Kernel::AmxBf16`] | bf16 | AMX-TILE + AMX-BF16, Linux permission | bf16 B tiles in VNNI pairs, `tdpbf16ps` into f32 tiles |
//! | [`Kernel::Avx512Vnni`] | int8 | AVX-512F + AVX512_VNNI | int8 weights in 4-deep K quads, `vpdpbusd` into 14 x 32 i32 register tiles on the quantized layers; the AVX-512F kernel with bf16 weights on the others |
//! | [`Kernel::Avx2Int8`] | int8 | AVX2 + FMA | the same int8 quads widened to i16, `vpmaddwd` on u16 levels into 6 x 8 i32 register tiles (per block, K blocks of 512); the AVX2 kernel with bf16 weights on the others: the same bits as `Avx512Vnni` |
//!
//! [`Kernel::Auto`] (the default) takes AMX for bf16, AVX-512 for f32 (and for bf16 without AMX)
//! where present, else AVX2 + FMA, else faer, and for int8 `avx512vnni`, else `avx2int8`;
//! `EMG_CNN_KERNEL=faer|avx2|avx512|avx512bf16|amx|avx512vnni|avx2int8|auto` ([`KERNEL_ENV`])
//! steers `Auto` to another kernel that runs here at the session's precision.
//! [`Precision::Auto`] is bf16 where an AVX-512 kernel runs (AMX, AVX512_BF16, or the AVX-512F
//! kernel with bf16 weights: 18 % faster than f32 on an AVX-512F Xeon without either), f32 on
//! AVX2 and faer.
//!
//! Why `Auto` never picks [`Kernel::Avx512Bf16`]: measured on one core of this project's
//! machine (`cargo bench -p emg-cnn`, Table I, batch 1), `vdpbf16ps` peaks at 109 GFLOP/s from
//! registers against 216 for f32 FMA, and with the weights coming from memory (a 256 MiB sweep
//! between windows) the window takes 14.0 ms on it, 8.0 ms on the AVX-512F kernel with bf16
//! weights, 9.1 ms in f32 and 3.7 ms on AMX (back to back: 11.2, 7.6, 7.7, 2.4 ms): a bf16
//! session without AMX runs
//! on the AVX-512F kernel (bf16 weights, f32 FMAs). A CPU where `vdpbf16ps` runs at
//! the FMA rate (AMD documents that for Zen 4) may find it faster: name it to compare. The
//! choice is fixed, not timed at start-up, so that a recording replays bit for bit. Packed weights are made once per layout, by the first session that needs it
//! (the load-time probe makes the default one), and shared by every session of the model;
//! [`Model::packed_bytes`] tells how much memory they take beside the canonical weights. Every
//! kernel splits filters across threads without changing any sum: 1 and 2 threads give the
//! same bits.
//!
//! At [`Precision::Bf16`] the conv weights and every activation entering a convolution (the
//! input window included) are rounded to bfloat16 (nearest, ties to even), products are exact
//! in f32, sums are f32, bias and activation are applied to the f32 sums; dense layers stay
//! f32. AMX and `vdpbf16ps` flush bf16 subnormals (below 1.2e-38) to zero.
//!
//! At [`Precision::Int8`] (opt-in; `Auto` never picks it) the convolutions whose input is a
//! ReLU convolution's output and that have at least 32 output rows (Table I: conv2, 71 % of the
//! operations) compute u8 activations times int8 weights, summed exactly in i32: each
//! window's input to such a layer is quantized with one scale (`max / 255`, nearest, so nothing
//! is clamped), each filter's weights with one per group of 512 K values (`max |w| / 127`,
//! packed once), and each group's sum is scaled back and added in f32 before bias and
//! activation. Every other convolution runs as at `Precision::Bf16`. Why only those layers: the rule keeps int8 where the FMA rate bounds the
//! layer (one `vpdpbusd` does 64 multiply-adds to an FMA's 16: 2.6 times the rate measured on
//! an AVX-512 Xeon without AMX) and bf16's finer rounding where the weight stream does; every
//! quantized layer adds error (on the shipped model, quantizing conv2 alone agreed with f32
//! about as often as bf16 does, all five ReLU-input layers clearly less often). The error bound
//! is the bf16 one below with, on a quantized layer, an input error of `a / 2` (variance
//! `a^2 / 12`, `a` the window's scale) in place of bf16 rounding and a weight error of `s / 2`
//! (variance `s^2 / 12`, `s` the filter's group scale); `tests/numerics.rs` checks it on Table I and on
//! odd shapes, and `src/kernels/vnni.rs` and `avx2int8.rs` check the kernels against the exact
//! integer product (and `tests/numerics.rs` the two kernels against each other: the same bits).
//!
//! ### bf16 error bound
//!
//! With u = 2^-8 (bf16 unit roundoff) and gamma_n = n 2^-24 / (1 - n 2^-24), for exact
//! activations `x` and a bound `e` on the computed ones' error:
//!
//! - rounding into a convolution: e' = e + u (|x| + e);
//! - convolution over K = kernel * in_channels products:
//!   e_z <= sum_k |w_k| ((1 + u) e'_k + u |x_k| + gamma_{K+2} (1 + u) (|x_k| + e'_k)) + gamma_{K+2} |b|;
//! - dense: e_z <= sum_j |w_j| (e_j + gamma_{n+2} (|x_j| + e_j)) + gamma_{n+2} |b|;
//! - ReLU is 1-Lipschitz; softmax: |p' - p| <= p (exp(2 L) - 1), L the largest logit bound.
//!
//! This worst case holds whatever the summation order, and `tests/numerics.rs` checks it, but
//! it is loose for long sums. Taking every rounding error as an independent zero-mean variable
//! of variance (u |x|)^2 / 3 instead, variances add through the layers
//! (var_z = sum w^2 var' + (K + 1) (2^-24)^2 / 3 (sum |w x|)^2); the tests also hold logit
//! differences within 6 such standard deviations (measured on He- and Glorot-initialised Table I: errors below 0.06 of
//! that, on every bf16 kernel).

#![warn(missing_docs)]

mod cpu;
mod error;
mod kernels;
mod layout;
mod limits;
mod model;
mod packed;
mod pool;
mod precision;
mod session;
pub mod spec;

pub use error::{LoadError, RunError, SessionError};
pub use limits::{Footprint, LoadLimits, DEFAULT_MAX_BYTES, DEFAULT_MAX_FLOPS, DEFAULT_MAX_HEADER_BYTES, MAX_THREADS};
pub use model::{bias_name, expected_tensors, weight_name, Model, StorageDtype, TensorRef, FORMAT_VERSION, META_FORMAT, META_SPEC, PROBE_AMPLITUDE_MV, PROBE_SEED};
pub use pool::on_worker_thread;
pub use precision::{Kernel, Precision, SessionConfig, KERNEL_ENV};
pub use session::Session;
pub use spec::{Activation, InputShape, Layer, LayerPlan, ModelSpec, Padding, SpecError, PAPER_CLASSES};
