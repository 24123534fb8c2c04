//! The immutable [`Model`]: a checked [`ModelSpec`] and its parameters, laid out for the engine.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::{Dtype, SafeTensors};

use crate::error::LoadError;
use crate::spec::{LayerPlan, ModelSpec};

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
#[derive(Debug, Clone)]
pub struct Model {
    spec: ModelSpec,
    plan: Vec<LayerPlan>,
    /// One entry per layer of `spec.layers`; `Some` for conv and dense layers.
    params: Vec<Option<Params>>,
    metadata: BTreeMap<String, String>,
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

impl Model {
    /// Loads a self-describing safetensors file (see the crate docs for the format).
    pub fn load(path: impl AsRef<Path>) -> Result<Model, LoadError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| LoadError::Io { file: file.clone(), source })?;
        Self::from_safetensors_bytes(&bytes, &file)
    }

    /// Parses a safetensors file already in memory; `file` names it in errors.
    pub fn from_safetensors_bytes(bytes: &[u8], file: &str) -> Result<Model, LoadError> {
        let file_s = || file.to_string();
        let st = SafeTensors::deserialize(bytes)
            .map_err(|e| LoadError::Format { file: file_s(), reason: e.to_string() })?;
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| LoadError::Format { file: file_s(), reason: e.to_string() })?;
        let meta: BTreeMap<String, String> =
            header.metadata().clone().unwrap_or_default().into_iter().collect();
        let meta_err = |field: &str, reason: String| LoadError::Metadata { file: file_s(), field: field.to_string(), reason };
        match meta.get(META_FORMAT) {
            None => return Err(meta_err(META_FORMAT, "missing: this is not an emg-cnn model file".into())),
            Some(v) if v != FORMAT_VERSION => {
                return Err(meta_err(META_FORMAT, format!("unsupported version {v:?}, expected {FORMAT_VERSION:?}")))
            }
            Some(_) => {}
        }
        let spec_json = meta.get(META_SPEC).ok_or_else(|| meta_err(META_SPEC, "missing".into()))?;
        let spec: ModelSpec =
            serde_json::from_str(spec_json).map_err(|e| meta_err(META_SPEC, format!("invalid JSON model description: {e}")))?;
        let plan = spec.plan().map_err(|source| LoadError::Spec { file: file_s(), source })?;
        let expected = expected_tensors(&plan);

        // The file and its metadata must agree: no tensor may be left unused.
        let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
        names.sort();
        for name in &names {
            if !expected.iter().any(|(n, _)| n == name) {
                return Err(LoadError::UnexpectedTensor { file: file_s(), tensor: name.clone() });
            }
        }
        let mut tensors: HashMap<String, (Vec<usize>, Vec<f32>)> = HashMap::new();
        for (name, shape) in &expected {
            let view = st.tensor(name).map_err(|_| LoadError::MissingTensor {
                file: file_s(),
                tensor: name.clone(),
                expected: shape.clone(),
            })?;
            let data = decode(view.dtype(), view.data()).ok_or_else(|| LoadError::Dtype {
                file: file_s(),
                tensor: name.clone(),
                found: format!("{:?}", view.dtype()),
            })?;
            tensors.insert(name.clone(), (view.shape().to_vec(), data));
        }
        let mut model = Self::build(spec, plan, |name| tensors.get(name).map(|(s, d)| TensorRef { shape: s, data: d }), file)?;
        model.metadata = meta.into_iter().filter(|(k, _)| k != META_SPEC && k != META_FORMAT).collect();
        Ok(model)
    }

    /// Builds a model from canonical tensors in memory (`layers.{i}.weight`, `layers.{i}.bias`),
    /// with the same checks as [`Model::load`].
    pub fn from_tensors<'a>(
        spec: ModelSpec,
        tensors: impl Fn(&str) -> Option<TensorRef<'a>>,
    ) -> Result<Model, LoadError> {
        let plan = spec.plan().map_err(|source| LoadError::Spec { file: MEMORY.into(), source })?;
        Self::build(spec, plan, tensors, MEMORY)
    }

    fn build<'a>(
        spec: ModelSpec,
        plan: Vec<LayerPlan>,
        tensors: impl Fn(&str) -> Option<TensorRef<'a>>,
        file: &str,
    ) -> Result<Model, LoadError> {
        let mut params: Vec<Option<Params>> = vec![None; plan.len()];
        let take = |name: String, shape: Vec<usize>| -> Result<Vec<f32>, LoadError> {
            let t = tensors(&name).ok_or_else(|| LoadError::MissingTensor {
                file: file.to_string(),
                tensor: name.clone(),
                expected: shape.clone(),
            })?;
            if t.shape != shape.as_slice() {
                return Err(LoadError::Shape { file: file.to_string(), tensor: name, expected: shape, found: t.shape.to_vec() });
            }
            let n: usize = shape.iter().product();
            if t.data.len() != n {
                return Err(LoadError::Shape {
                    file: file.to_string(),
                    tensor: name,
                    expected: shape,
                    found: vec![t.data.len()],
                });
            }
            if let Some(index) = t.data.iter().position(|v| !v.is_finite()) {
                return Err(LoadError::NonFinite { file: file.to_string(), tensor: name, index, value: t.data[index] });
            }
            Ok(t.data.to_vec())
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
        Ok(Model { spec, plan, params, metadata: BTreeMap::new() })
    }

    /// A model with deterministic pseudo-random weights (Glorot-uniform weights, small biases):
    /// for benchmarks and tests, not for use on a person.
    pub fn random(spec: ModelSpec, seed: u64) -> Result<Model, LoadError> {
        let plan = spec.plan().map_err(|source| LoadError::Spec { file: MEMORY.into(), source })?;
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
        Ok(Model { spec, plan, params, metadata: BTreeMap::new() })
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
        let spec = serde_json::to_string(&self.spec).map_err(|e| LoadError::Metadata {
            file: MEMORY.into(),
            field: META_SPEC.into(),
            reason: e.to_string(),
        })?;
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

/// A small deterministic generator for reproducible random weights.
pub(crate) struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}
