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
//! every tensor's name, shape, dtype and values; and the forward pass on two probe windows must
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
//! let mut session = Session::new(model, SessionConfig { threads: 1, max_batch: 1 });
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

#![warn(missing_docs)]

mod error;
mod limits;
mod model;
mod pool;
mod session;
pub mod spec;

pub use error::{LoadError, RunError, SessionError};
pub use limits::{Footprint, LoadLimits, DEFAULT_MAX_BYTES, DEFAULT_MAX_FLOPS, DEFAULT_MAX_HEADER_BYTES, MAX_THREADS};
pub use model::{bias_name, expected_tensors, weight_name, Model, StorageDtype, TensorRef, FORMAT_VERSION, META_FORMAT, META_SPEC};
pub use session::{Session, SessionConfig};
pub use spec::{Activation, InputShape, Layer, LayerPlan, ModelSpec, Padding, SpecError, PAPER_CLASSES};
