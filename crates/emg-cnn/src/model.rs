//! The immutable [`Model`]: a checked [`ModelSpec`] and its parameters, laid out for the engine.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;
use std::sync::Arc;

use safetensors::{Dtype, SafeTensors};

use crate::error::LoadError;
use crate::limits::{footprint_of, load_peak, Footprint, LoadLimits};
use crate::packed::PackCache;
use crate::precision::SessionConfig;
use crate::session::Session;
use crate::spec::{LayerPlan, ModelSpec};
use splitmix::SplitMix64;

/// Metadata key holding the format version (currently `"1"`).
pub const META_FORMAT: &str = "emg_cnn.format";
/// Metadata key holding the [`ModelSpec`] as JSON.
pub const META_SPEC: &str = "emg_cnn.spec";
/// The format version this crate writes and reads.
pub const FORMAT_VERSION: &str = "1";

/// How tensors are stored when saving. Computation is always f32.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StorageDtype {
    /// 4 bytes per parameter, exact.
    #[default]
    F32,
    /// 2 bytes per parameter (IEEE half): halves the file.
    F16,
    /// 2 bytes per parameter (bfloat16).
    Bf16,
}

/// Parameters of one convolution or dense layer, in the engine's layout.
#[derive(Debug, Clone)]
pub(crate) struct Params {
    /// Convolution: `[kernel * in_channels, filters]` row-major (canonical `[k, in, out]`).
    /// Dense: `[inputs, units]` row-major.
    pub weight: Vec<f32>,
    /// `[filters]` or `[units]`.
    pub bias: Vec<f32>,
}

/// A checked, immutable model. Share it between threads (`Arc<Model>`); each thread runs it
/// through its own [`crate::Session`].
///
/// Every constructor checks the model's [`Footprint`] against [`LoadLimits`] before it
/// allocates, and the ones that take weights from outside ([`Model::load`],
/// [`Model::from_safetensors_bytes`], [`Model::from_tensors`] and their `_with_limits` forms)
/// also run the forward pass on four probe windows and refuse non-finite outputs.
#[derive(Debug, Clone)]
pub struct Model {
    spec: ModelSpec,
    pub(crate) plan: Vec<LayerPlan>,
    /// One entry per layer of `spec.layers`; `Some` for conv and dense layers.
    params: Vec<Option<Params>>,
    metadata: BTreeMap<String, String>,
    footprint: Footprint,
    limits: LoadLimits,
    /// Weights laid out for the fast kernels, built once per layout by the first session that
    /// needs it and shared by every later one.
    pub(crate) packed: PackCache,
}

/// Canonical tensor name of layer `i`'s weight.
pub fn weight_name(layer: usize) -> String {
    format!("layers.{layer}.weight")
}

/// Canonical tensor name of layer `i`'s bias.
pub fn bias_name(layer: usize) -> String {
    format!("layers.{layer}.bias")
}

/// Tensor names and canonical shapes the architecture needs, in layer order.
pub fn expected_tensors(plan: &[LayerPlan]) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    for (i, p) in plan.iter().enumerate() {
        match p {
            LayerPlan::Conv(c) => {
                out.push((weight_name(i), c.weight_shape().to_vec()));
                out.push((bias_name(i), vec![c.filters]));
            }
            LayerPlan::Dense(d) => {
                out.push((weight_name(i), vec![d.inputs, d.units]));
                out.push((bias_name(i), vec![d.units]));
            }
            _ => {}
        }
    }
    out
}

/// A tensor handed over in memory: canonical shape and row-major f32 data.
#[derive(Debug, Clone, Copy)]
pub struct TensorRef<'a> {
    /// Shape.
    pub shape: &'a [usize],
    /// Row-major data.
    pub data: &'a [f32],
}

const MEMORY: &str = "<memory>";

/// A tensor as the builder gets it: shape, and data borrowed or already decoded.
type Tensor<'a> = (Vec<usize>, Cow<'a, [f32]>);

/// The seed of the pseudo-random probe windows of [`Model::load`].
pub const PROBE_SEED: u64 = 0x5EED_0FE3_C000_0001;

/// The largest amplitude probed, mV: twice the daemon's default rail (5 mV), past which its
/// signal check takes a window as saturated before the model sees it.
pub const PROBE_AMPLITUDE_MV: f32 = 10.0;

/// Checks what loading makes the process hold at its peak against the limit, before any of
/// it is allocated: while decoding, the file's bytes (`file_bytes`, 0 for tensors in memory)
/// and the decoded parameters; while probing, the parameters, one packed copy of them (a
/// session's kernel layout), one session's scratch and the probe window.
fn check_peak(spec: &ModelSpec, fp: &Footprint, limits: &LoadLimits, file: &str, file_bytes: u64) -> Result<(), LoadError> {
    let probe_bytes = (spec.input.time as u64).saturating_mul(spec.input.channels as u64).saturating_mul(4);
    let parts = [file_bytes, fp.param_bytes, fp.param_bytes, fp.scratch_bytes_per_window, probe_bytes];
    match load_peak(&parts) {
        Some(p) if p <= limits.max_bytes => Ok(()),
        _ => Err(LoadError::PeakTooLarge { file: file.to_string(), parts, limit: limits.max_bytes }),
    }
}

/// Checks a footprint against limits; `file` names the model in the error.
fn check_limits(fp: &Footprint, limits: &LoadLimits, file: &str) -> Result<(), LoadError> {
    match fp.total_bytes(1) {
        Some(total) if total <= limits.max_bytes => {}
        _ => return Err(LoadError::TooLarge { file: file.to_string(), param_bytes: fp.param_bytes, scratch_bytes_per_window: fp.scratch_bytes_per_window, max_batch: 1, limit: limits.max_bytes }),
    }
    if fp.flops_per_window > limits.max_flops {
        return Err(LoadError::TooManyFlops { file: file.to_string(), flops: fp.flops_per_window, limit: limits.max_flops });
    }
    Ok(())
}

/// The data bytes a safetensors header (its JSON) says follow it: the largest tensor end.
fn data_extent(header: &[u8]) -> Result<u64, String> {
    let map: BTreeMap<String, serde_json::Value> = serde_json::from_slice(header).map_err(|e| format!("header is not a safetensors JSON header: {e}"))?;
    let mut end = 0u64;
    for (name, v) in map.iter().filter(|(k, _)| k.as_str() != "__metadata__") {
        let e = v.get("data_offsets").and_then(|o| o.get(1)).and_then(serde_json::Value::as_u64);
        end = end.max(e.ok_or_else(|| format!("tensor {name}: no data_offsets [start, end] in the header"))?);
    }
    Ok(end)
}

/// What differs between a file's status before and after it was read (`read` bytes), if
/// anything: a regular file written while it was read changes its size, mtime or ctime.
fn changed(before: &std::fs::Metadata, after: &std::fs::Metadata, read: u64) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    if !before.is_file() {
        return None; // a pipe or device has no such status
    }
    if before.len() != after.len() || after.len() != read {
        return Some(format!("{} bytes when opened, {} after, {read} read", before.len(), after.len()));
    }
    if (before.mtime(), before.mtime_nsec(), before.ctime(), before.ctime_nsec()) != (after.mtime(), after.mtime_nsec(), after.ctime(), after.ctime_nsec()) {
        return Some("its modification time moved while it was read".into());
    }
    None
}

impl Model {
    /// Loads a self-describing safetensors file (see the crate docs for the format) within
    /// [`LoadLimits::DEFAULT`] (4 GiB, 32 GFLOP per window), and probes it (see
    /// [`Model::load_with_limits`]).
    pub fn load(path: impl AsRef<Path>) -> Result<Model, LoadError> {
        Self::load_with_limits(path, &LoadLimits::DEFAULT)
    }

    /// Loads a weights file within `limits`: the file size is checked before reading, the
    /// header size, the architecture's parameter memory, session scratch and operations per
    /// window are checked (with checked arithmetic) before any tensor is decoded; then every
    /// tensor is checked (name, shape, dtype, finite values), a file that changed while it was
    /// read is refused ([`LoadError::Changed`]), and the forward pass runs on four
    /// probe windows (zeros, pseudo-random, and at [`PROBE_AMPLITUDE_MV`]): a model
    /// whose outputs are not finite there is refused. Errors name the file.
    pub fn load_with_limits(path: impl AsRef<Path>, limits: &LoadLimits) -> Result<Model, LoadError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let io = |source| LoadError::Io { file: file.clone(), source };
        let f = std::fs::File::open(path).map_err(io)?;
        let too_large = |bytes| LoadError::FileTooLarge { file: file.clone(), bytes, limit: limits.max_bytes };
        // The size the file system reports, if any (a pipe or device reports none, or 0).
        let declared = f.metadata().map_err(io)?.len();
        if declared > limits.max_bytes {
            return Err(too_large(declared));
        }
        let before = f.metadata().map_err(io)?;
        // The header first: it says how many bytes follow, so nothing past them is read (a
        // device or FIFO reports no size: `/dev/zero` is refused at its first 8 bytes).
        let format = |reason: String| LoadError::Format { file: file.clone(), reason };
        let mut bytes = Vec::new();
        (&f).take(8).read_to_end(&mut bytes).map_err(io)?;
        let Ok(len) = <[u8; 8]>::try_from(&bytes[..]) else {
            return Err(format(format!("{} bytes: shorter than the 8-byte length that starts a safetensors file", bytes.len())));
        };
        let header_len = u64::from_le_bytes(len);
        if header_len > limits.max_header_bytes {
            return Err(LoadError::HeaderTooLarge { file, bytes: header_len, limit: limits.max_header_bytes });
        }
        (&f).take(header_len).read_to_end(&mut bytes).map_err(io)?;
        if (bytes.len() as u64) < 8 + header_len {
            return Err(format(format!("the file ends inside its {header_len}-byte header")));
        }
        let data_len = data_extent(&bytes[8..]).map_err(format)?;
        let total = (8 + header_len).saturating_add(data_len);
        if total > limits.max_bytes {
            return Err(too_large(total));
        }
        // One byte past what the header names, so that trailing bytes are seen (and refused).
        (&f).take(data_len.saturating_add(1)).read_to_end(&mut bytes).map_err(io)?;
        if let Some(what) = changed(&before, &f.metadata().map_err(io)?, bytes.len() as u64) {
            return Err(LoadError::Changed { file, what });
        }
        // The file's bytes are freed before the probe: they and the probe's buffers are never
        // held at once.
        let model = Self::decode_safetensors(&bytes, &file, limits)?;
        drop(bytes);
        model.probe(&file)
    }

    /// Parses a safetensors file already in memory; `file` names it in errors. Within
    /// [`LoadLimits::DEFAULT`], probed like [`Model::load`].
    pub fn from_safetensors_bytes(bytes: &[u8], file: &str) -> Result<Model, LoadError> {
        Self::from_safetensors_bytes_with_limits(bytes, file, &LoadLimits::DEFAULT)
    }

    /// [`Model::from_safetensors_bytes`] within `limits` (see [`Model::load_with_limits`]).
    pub fn from_safetensors_bytes_with_limits(bytes: &[u8], file: &str, limits: &LoadLimits) -> Result<Model, LoadError> {
        Self::decode_safetensors(bytes, file, limits)?.probe(file)
    }

    /// The model a safetensors file describes, decoded and checked, not yet probed (so that a
    /// caller can free the file's bytes first).
    fn decode_safetensors(bytes: &[u8], file: &str, limits: &LoadLimits) -> Result<Model, LoadError> {
        let file_s = || file.to_string();
        if bytes.len() as u64 > limits.max_bytes {
            return Err(LoadError::FileTooLarge { file: file_s(), bytes: bytes.len() as u64, limit: limits.max_bytes });
        }
        if let Some(head) = bytes.get(..8) {
            let mut n = [0u8; 8];
            n.copy_from_slice(head);
            let n = u64::from_le_bytes(n);
            if n > limits.max_header_bytes {
                return Err(LoadError::HeaderTooLarge { file: file_s(), bytes: n, limit: limits.max_header_bytes });
            }
        }
        let (header_len, header) = SafeTensors::read_metadata(bytes).map_err(|e| LoadError::Format { file: file_s(), reason: e.to_string() })?;
        let data = bytes.get(8 + header_len..).unwrap_or_default();
        let meta: BTreeMap<String, String> = header.metadata().clone().unwrap_or_default().into_iter().collect();
        let meta_err = |field: &str, reason: String| LoadError::Metadata { file: file_s(), field: field.to_string(), reason };
        match meta.get(META_FORMAT) {
            None => return Err(meta_err(META_FORMAT, "missing: this is not an emg-cnn model file".into())),
            Some(v) if v != FORMAT_VERSION => return Err(meta_err(META_FORMAT, format!("unsupported version {v:?}, expected {FORMAT_VERSION:?}"))),
            Some(_) => {}
        }
        let spec_json = meta.get(META_SPEC).ok_or_else(|| meta_err(META_SPEC, "missing".into()))?;
        let spec: ModelSpec = serde_json::from_str(spec_json).map_err(|e| meta_err(META_SPEC, format!("invalid JSON model description: {e}")))?;
        let plan = spec.plan().map_err(|source| LoadError::Spec { file: file_s(), source })?;
        let footprint = footprint_of(&spec, &plan).map_err(|source| LoadError::Spec { file: file_s(), source })?;
        // Before a single tensor is decoded: does the architecture fit at all?
        check_limits(&footprint, limits, file)?;
        check_peak(&spec, &footprint, limits, file, bytes.len() as u64)?;
        let expected: HashMap<String, Vec<usize>> = expected_tensors(&plan).into_iter().collect();

        // The file and its metadata must agree: no tensor may be left unused.
        let mut names: Vec<String> = header.offset_keys();
        names.sort();
        for name in &names {
            if !expected.contains_key(name) {
                return Err(LoadError::UnexpectedTensor { file: file_s(), tensor: name.clone() });
            }
        }
        let tensor = |name: &str| -> Result<Option<Tensor<'static>>, LoadError> {
            let Some(info) = header.info(name) else { return Ok(None) };
            if Some(&info.shape) != expected.get(name) {
                // Reported by the builder with the expected shape; nothing decoded.
                return Ok(Some((info.shape.clone(), Cow::Owned(Vec::new()))));
            }
            let (start, end) = info.data_offsets;
            let raw = data.get(start..end).ok_or_else(|| LoadError::Format { file: file_s(), reason: format!("tensor {name}: data offsets [{start}, {end}) outside the data") })?;
            let values = decode(info.dtype, raw).ok_or_else(|| LoadError::Dtype { file: file_s(), tensor: name.to_string(), found: format!("{:?}", info.dtype) })?;
            Ok(Some((info.shape.clone(), Cow::Owned(values))))
        };
        let mut model = Self::build(spec, plan, footprint, *limits, tensor, file)?;
        model.metadata = meta.into_iter().filter(|(k, _)| k != META_SPEC && k != META_FORMAT).collect();
        Ok(model)
    }

    /// Builds a model from canonical tensors in memory (`layers.{i}.weight`, `layers.{i}.bias`),
    /// with the same checks as [`Model::load`] (limits [`LoadLimits::DEFAULT`], probe
    /// included); errors name the file `<memory>`.
    pub fn from_tensors<'a>(spec: ModelSpec, tensors: impl Fn(&str) -> Option<TensorRef<'a>>) -> Result<Model, LoadError> {
        Self::from_tensors_with_limits(spec, tensors, &LoadLimits::DEFAULT)
    }

    /// [`Model::from_tensors`] within `limits`.
    pub fn from_tensors_with_limits<'a>(spec: ModelSpec, tensors: impl Fn(&str) -> Option<TensorRef<'a>>, limits: &LoadLimits) -> Result<Model, LoadError> {
        let plan = spec.plan().map_err(|source| LoadError::Spec { file: MEMORY.into(), source })?;
        let footprint = footprint_of(&spec, &plan).map_err(|source| LoadError::Spec { file: MEMORY.into(), source })?;
        check_limits(&footprint, limits, MEMORY)?;
        check_peak(&spec, &footprint, limits, MEMORY, 0)?;
        let get = |name: &str| Ok(tensors(name).map(|t| (t.shape.to_vec(), Cow::Borrowed(t.data))));
        Self::build(spec, plan, footprint, *limits, get, MEMORY)?.probe(MEMORY)
    }

    fn build<'a>(
        spec: ModelSpec,
        plan: Vec<LayerPlan>,
        footprint: Footprint,
        limits: LoadLimits,
        tensors: impl Fn(&str) -> Result<Option<Tensor<'a>>, LoadError>,
        file: &str,
    ) -> Result<Model, LoadError> {
        let mut params: Vec<Option<Params>> = vec![None; plan.len()];
        let take = |name: String, shape: Vec<usize>| -> Result<Vec<f32>, LoadError> {
            let (found, data) = tensors(&name)?.ok_or_else(|| LoadError::MissingTensor { file: file.to_string(), tensor: name.clone(), expected: shape.clone() })?;
            if found != shape {
                return Err(LoadError::Shape { file: file.to_string(), tensor: name, expected: shape, found });
            }
            // `plan` checked that this product fits.
            let n: usize = shape.iter().product();
            if data.len() != n {
                return Err(LoadError::Shape { file: file.to_string(), tensor: name, expected: shape, found: vec![data.len()] });
            }
            if let Some(index) = data.iter().position(|v| !v.is_finite()) {
                return Err(LoadError::NonFinite { file: file.to_string(), tensor: name, index, value: data[index] });
            }
            Ok(data.into_owned())
        };
        for (i, p) in plan.iter().enumerate() {
            let (wshape, n) = match p {
                LayerPlan::Conv(c) => (c.weight_shape().to_vec(), c.filters),
                LayerPlan::Dense(d) => (vec![d.inputs, d.units], d.units),
                _ => continue,
            };
            // The canonical layouts, [k, in, out] and [in, out] row-major, are already the
            // [K, N] row-major matrices the engine multiplies by: no re-layout needed.
            let weight = take(weight_name(i), wshape)?;
            let bias = take(bias_name(i), vec![n])?;
            params[i] = Some(Params { weight, bias });
        }
        Ok(Model { spec, plan, params, metadata: BTreeMap::new(), footprint, limits, packed: PackCache::default() })
    }

    /// Runs the forward pass on the probe windows (zeros, a fixed pseudo-random window in
    /// [-1, 1), the same scaled to [`PROBE_AMPLITUDE_MV`], and channels held at +/- that) on one
    /// thread and refuses non-finite outputs. Costs four windows' compute (Table I: about 4.7
    /// GFLOP) and one batch-1 session's scratch, both within the limits.
    fn probe(self, file: &str) -> Result<Model, LoadError> {
        let model = Arc::new(self);
        let verdict = (|| {
            let mut session = Session::build(Arc::clone(&model), SessionConfig { threads: 1, max_batch: 1, ..SessionConfig::default() }, false)
                .map_err(|e| LoadError::Io { file: file.to_string(), source: std::io::Error::new(std::io::ErrorKind::OutOfMemory, e.to_string()) })?;
            let mut window = vec![0.0f32; model.window_len()];
            let mut out = vec![0.0f32; model.num_classes()];
            let mut rng = SplitMix64(PROBE_SEED);
            let channels = model.spec().input.channels.max(1);
            for probe in ["zeros", "pseudo-random", "pseudo-random at the largest amplitude", "channels at both rails"] {
                match probe {
                    "zeros" => {}
                    "pseudo-random" => window.iter_mut().for_each(|v| *v = (rng.next_f64() * 2.0 - 1.0) as f32),
                    "pseudo-random at the largest amplitude" => window.iter_mut().for_each(|v| *v = (rng.next_f64() * 2.0 - 1.0) as f32 * PROBE_AMPLITUDE_MV),
                    _ => window.iter_mut().enumerate().for_each(|(i, v)| *v = if (i % channels).is_multiple_of(2) { PROBE_AMPLITUDE_MV } else { -PROBE_AMPLITUDE_MV }),
                }
                // Lengths match the model by construction; a mismatch would be a bug here.
                if let Err(e) = session.run_one(&window, &mut out) {
                    return Err(LoadError::Metadata { file: file.to_string(), field: META_SPEC.into(), reason: format!("probe window: {e}") });
                }
                if let Some(index) = out.iter().position(|v| !v.is_finite()) {
                    return Err(LoadError::NonFiniteOutput { file: file.to_string(), probe, index, value: out[index] });
                }
            }
            Ok(())
        })();
        verdict?;
        Ok(Arc::unwrap_or_clone(model))
    }

    /// A model with deterministic pseudo-random weights (Glorot-uniform weights, small biases):
    /// for benchmarks and tests, not for use on a person.
    /// Checked against [`LoadLimits::DEFAULT`] before allocating; not probed.
    pub fn random(spec: ModelSpec, seed: u64) -> Result<Model, LoadError> {
        let plan = spec.plan().map_err(|source| LoadError::Spec { file: MEMORY.into(), source })?;
        let footprint = footprint_of(&spec, &plan).map_err(|source| LoadError::Spec { file: MEMORY.into(), source })?;
        let limits = LoadLimits::DEFAULT;
        check_limits(&footprint, &limits, MEMORY)?;
        let mut rng = SplitMix64(seed);
        let mut params: Vec<Option<Params>> = vec![None; plan.len()];
        for (i, p) in plan.iter().enumerate() {
            let (fan_in, fan_out, len, n) = match p {
                LayerPlan::Conv(c) => (c.kernel * c.in_channels, c.kernel * c.filters, c.kernel * c.in_channels * c.filters, c.filters),
                LayerPlan::Dense(d) => (d.inputs, d.units, d.inputs * d.units, d.units),
                _ => continue,
            };
            let limit = (6.0 / (fan_in + fan_out) as f64).sqrt();
            let weight = (0..len).map(|_| ((rng.next_f64() * 2.0 - 1.0) * limit) as f32).collect();
            let bias = (0..n).map(|_| ((rng.next_f64() * 2.0 - 1.0) * 0.05) as f32).collect();
            params[i] = Some(Params { weight, bias });
        }
        Ok(Model { spec, plan, params, metadata: BTreeMap::new(), footprint, limits, packed: PackCache::default() })
    }

    /// Serialises to safetensors bytes: canonical tensors plus the spec in the metadata.
    pub fn to_safetensors_bytes(&self, dtype: StorageDtype) -> Result<Vec<u8>, LoadError> {
        let mut views = Vec::new();
        for (i, p) in self.plan.iter().enumerate() {
            let Some(params) = &self.params[i] else { continue };
            let wshape = match p {
                LayerPlan::Conv(c) => c.weight_shape().to_vec(),
                LayerPlan::Dense(d) => vec![d.inputs, d.units],
                _ => continue,
            };
            views.push((weight_name(i), Encoded::new(wshape, &params.weight, dtype)));
            views.push((bias_name(i), Encoded::new(vec![params.bias.len()], &params.bias, dtype)));
        }
        let mut meta: HashMap<String, String> = self.metadata.clone().into_iter().collect();
        meta.insert(META_FORMAT.into(), FORMAT_VERSION.into());
        let spec = serde_json::to_string(&self.spec).map_err(|e| LoadError::Metadata { file: MEMORY.into(), field: META_SPEC.into(), reason: e.to_string() })?;
        meta.insert(META_SPEC.into(), spec);
        safetensors::serialize(views, Some(meta)).map_err(|e| LoadError::Format { file: MEMORY.into(), reason: e.to_string() })
    }

    /// Writes the model to `path` (see [`Model::to_safetensors_bytes`]).
    pub fn save(&self, path: impl AsRef<Path>, dtype: StorageDtype) -> Result<(), LoadError> {
        let path = path.as_ref();
        let bytes = self.to_safetensors_bytes(dtype)?;
        std::fs::write(path, bytes).map_err(|source| LoadError::Io { file: path.display().to_string(), source })
    }

    /// The architecture.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Per-layer shapes.
    pub fn plan(&self) -> &[LayerPlan] {
        &self.plan
    }

    /// Extra metadata found in the file (everything but the `emg_cnn.*` keys), kept on save.
    pub fn metadata(&self) -> &BTreeMap<String, String> {
        &self.metadata
    }

    /// Sets an extra metadata entry (e.g. training provenance), written on save.
    pub fn set_metadata(&mut self, key: impl Into<String>, value: impl Into<String>) {
        self.metadata.insert(key.into(), value.into());
    }

    /// Memory and compute this model needs (parameters, session scratch per window, operations
    /// per window).
    pub fn footprint(&self) -> &Footprint {
        &self.footprint
    }

    /// The limits the model was built within; [`crate::Session::try_new`] sizes sessions
    /// against its `max_bytes`.
    pub fn limits(&self) -> &LoadLimits {
        &self.limits
    }

    /// Number of output classes.
    pub fn num_classes(&self) -> usize {
        self.spec.class_names.len()
    }

    /// Floats in one input window (`time * channels`).
    pub fn window_len(&self) -> usize {
        self.spec.input.time * self.spec.input.channels
    }

    /// Canonical tensor of `name` as row-major f32, if the model has it.
    pub fn tensor(&self, name: &str) -> Option<&[f32]> {
        let (idx, kind) = name.strip_prefix("layers.")?.split_once('.')?;
        let p = self.params.get(idx.parse::<usize>().ok()?)?.as_ref()?;
        match kind {
            "weight" => Some(&p.weight),
            "bias" => Some(&p.bias),
            _ => None,
        }
    }

    pub(crate) fn params(&self, layer: usize) -> Option<&Params> {
        self.params.get(layer).and_then(Option::as_ref)
    }
}

/// Decodes little-endian F32/F16/BF16 bytes to f32; `None` for other dtypes.
fn decode(dtype: Dtype, bytes: &[u8]) -> Option<Vec<f32>> {
    Some(match dtype {
        Dtype::F32 => bytes.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect(),
        Dtype::F16 => bytes.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        Dtype::BF16 => bytes.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f32()).collect(),
        _ => return None,
    })
}

struct Encoded {
    shape: Vec<usize>,
    dtype: Dtype,
    bytes: Vec<u8>,
}

impl Encoded {
    fn new(shape: Vec<usize>, data: &[f32], dtype: StorageDtype) -> Self {
        let (dtype, bytes) = match dtype {
            StorageDtype::F32 => (Dtype::F32, data.iter().flat_map(|v| v.to_le_bytes()).collect()),
            StorageDtype::F16 => (Dtype::F16, data.iter().flat_map(|v| half::f16::from_f32(*v).to_le_bytes()).collect()),
            StorageDtype::Bf16 => (Dtype::BF16, data.iter().flat_map(|v| half::bf16::from_f32(*v).to_le_bytes()).collect()),
        };
        Encoded { shape, dtype, bytes }
    }
}

impl safetensors::View for Encoded {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        std::borrow::Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}
