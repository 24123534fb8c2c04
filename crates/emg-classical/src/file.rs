//! The classical model file: safetensors whose metadata says what the model is
//! (`emg_classical.format`, `emg_classical.model`: the [`ModelInfo`] and [`FitConfig`] as JSON)
//! and whose f64 tensors hold the discriminant. Read as hostile input: the size is bounded
//! before anything is read, every tensor is named, shaped and finite, nothing is left over,
//! and a file that changes while it is read is refused.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};

use crate::discriminant::{Discriminant, Params};
use crate::error::LoadError;
use crate::model::{ClassicalModel, FitConfig, ModelInfo};

/// The metadata key whose presence makes a file a classical model.
pub const META_FORMAT: &str = "emg_classical.format";
/// The metadata key of the model's description.
pub const META_MODEL: &str = "emg_classical.model";
/// The format version written and read.
pub const FORMAT_VERSION: &str = "1";
/// The largest file read: 64 MiB (a 64-class QDA on 64 channels of log-TD + covariance is
/// well past anything fitted on a person's minute).
pub const MAX_FILE_BYTES: u64 = 64 << 20;
/// Most classes a file may declare.
pub const MAX_CLASSES: usize = 256;
/// Most channels a file may declare.
pub const MAX_CHANNELS: usize = crate::features::MAX_CHANNELS;
/// Most frames per window a file may declare.
pub const MAX_WINDOW: usize = 1 << 20;

#[derive(Serialize, Deserialize)]
struct Described {
    info: ModelInfo,
    fit: FitConfig,
}

/// Whether `path` is a classical model file, from its safetensors header's metadata (at most
/// 16 MiB of header is read; a file that is not safetensors is not one).
pub fn is_classical_file(path: &Path) -> std::io::Result<bool> {
    let f = std::fs::File::open(path)?;
    let mut head = Vec::new();
    (&f).take(8).read_to_end(&mut head)?;
    let Ok(len) = <[u8; 8]>::try_from(&head[..]) else { return Ok(false) };
    let n = u64::from_le_bytes(len);
    if n > 16 << 20 {
        return Ok(false);
    }
    let mut header = Vec::new();
    (&f).take(n).read_to_end(&mut header)?;
    #[derive(Deserialize)]
    struct Header {
        #[serde(rename = "__metadata__", default)]
        metadata: HashMap<String, serde_json::Value>,
    }
    Ok(serde_json::from_slice::<Header>(&header).is_ok_and(|h| h.metadata.contains_key(META_FORMAT)))
}

impl ClassicalModel {
    /// The model as safetensors bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, String> {
        let (k, d) = (self.discriminant.classes(), self.discriminant.features());
        let f64s = |v: &[f64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = vec![
            ("scaler.mean".into(), Dtype::F64, vec![d], f64s(&self.discriminant.mean)),
            ("scaler.scale".into(), Dtype::F64, vec![d], f64s(&self.discriminant.scale)),
            ("classes.present".into(), Dtype::U8, vec![k], self.discriminant.present.iter().map(|p| u8::from(*p)).collect()),
        ];
        match &self.discriminant.params {
            Params::Lda { weight, bias } => {
                tensors.push(("lda.weight".into(), Dtype::F64, vec![k, d], f64s(weight)));
                tensors.push(("lda.bias".into(), Dtype::F64, vec![k], f64s(bias)));
            }
            Params::Qda { mean, precision, log_det } => {
                tensors.push(("qda.mean".into(), Dtype::F64, vec![k, d], f64s(mean)));
                tensors.push(("qda.precision".into(), Dtype::F64, vec![k, d, d], f64s(precision)));
                tensors.push(("qda.log_det".into(), Dtype::F64, vec![k], f64s(log_det)));
            }
        }
        let views = tensors.iter().map(|(n, t, s, b)| TensorView::new(*t, s.clone(), b).map(|v| (n.clone(), v))).collect::<Result<Vec<_>, _>>().map_err(|e| e.to_string())?;
        let described = serde_json::to_string(&Described { info: self.info.clone(), fit: self.fit }).map_err(|e| e.to_string())?;
        let meta = HashMap::from([(META_FORMAT.to_string(), FORMAT_VERSION.to_string()), (META_MODEL.to_string(), described)]);
        safetensors::serialize(views, Some(meta)).map_err(|e| e.to_string())
    }

    /// Writes the model to `path`.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), LoadError> {
        let path = path.as_ref();
        let field = |why: String| LoadError::Field { path: path.to_path_buf(), field: "model".into(), why };
        let bytes = self.to_bytes().map_err(field)?;
        std::fs::write(path, bytes).map_err(|source| LoadError::Io { path: path.to_path_buf(), source })
    }

    /// Reads a model file (see the module's rules).
    pub fn load(path: impl AsRef<Path>) -> Result<ClassicalModel, LoadError> {
        let path = path.as_ref();
        let io = |source| LoadError::Io { path: path.to_path_buf(), source };
        let f = std::fs::File::open(path).map_err(io)?;
        let before = f.metadata().map_err(io)?;
        if before.len() > MAX_FILE_BYTES {
            return Err(LoadError::TooLarge { path: path.to_path_buf(), bytes: before.len(), limit: MAX_FILE_BYTES });
        }
        // Bounded whatever the file is (a FIFO or a device reports no size).
        let mut bytes = Vec::new();
        (&f).take(MAX_FILE_BYTES + 1).read_to_end(&mut bytes).map_err(io)?;
        if bytes.len() as u64 > MAX_FILE_BYTES {
            return Err(LoadError::TooLarge { path: path.to_path_buf(), bytes: bytes.len() as u64, limit: MAX_FILE_BYTES });
        }
        let after = f.metadata().map_err(io)?;
        if after.len() != before.len() || after.modified().ok() != before.modified().ok() || (before.is_file() && bytes.len() as u64 != before.len()) {
            return Err(LoadError::Changed { path: path.to_path_buf() });
        }
        Self::from_bytes(&bytes).map_err(|(field, why)| LoadError::Field { path: path.to_path_buf(), field, why })
    }

    /// A model from safetensors bytes; `Err` is (field, what is wrong).
    pub fn from_bytes(bytes: &[u8]) -> Result<ClassicalModel, (String, String)> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| ("safetensors".to_string(), e.to_string()))?;
        let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| ("safetensors".to_string(), e.to_string()))?;
        let meta: BTreeMap<String, String> = header.metadata().clone().unwrap_or_default().into_iter().collect();
        let field = |f: &str, why: String| (f.to_string(), why);
        match meta.get(META_FORMAT).map(String::as_str) {
            None => return Err(field(META_FORMAT, "missing: this is not a classical model file".into())),
            Some(FORMAT_VERSION) => {}
            Some(v) => return Err(field(META_FORMAT, format!("unsupported version {v:?}, expected {FORMAT_VERSION:?}"))),
        }
        let described: Described = serde_json::from_str(meta.get(META_MODEL).ok_or_else(|| field(META_MODEL, "missing".into()))?).map_err(|e| field(META_MODEL, e.to_string()))?;
        let (info, fit) = (described.info, described.fit);
        check_info(&info).map_err(|(f, why)| field(&format!("{META_MODEL}.info.{f}"), why))?;
        if !(fit.shrinkage.is_finite() && (0.0..=1.0).contains(&fit.shrinkage)) {
            return Err(field(&format!("{META_MODEL}.fit.shrinkage"), format!("must be in [0, 1], found {}", fit.shrinkage)));
        }
        if !(fit.threshold.is_finite() && fit.threshold >= 0.0) {
            return Err(field(&format!("{META_MODEL}.fit.threshold"), format!("must be a finite value >= 0, found {}", fit.threshold)));
        }
        let (k, d) = (info.class_names.len(), fit.features.len(info.channels));
        let mut used = Vec::new();
        let mut get = |name: &str, dtype: Dtype, shape: &[usize]| -> Result<Vec<u8>, (String, String)> {
            let t = st.tensor(name).map_err(|_| field(name, "missing".into()))?;
            if t.dtype() != dtype || t.shape() != shape {
                return Err(field(name, format!("{:?} {:?}, expected {dtype:?} {shape:?}", t.dtype(), t.shape())));
            }
            used.push(name.to_string());
            Ok(t.data().to_vec())
        };
        let as_f64 = |b: Vec<u8>| b.chunks_exact(8).map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])).collect::<Vec<f64>>();
        let mean = as_f64(get("scaler.mean", Dtype::F64, &[d])?);
        let scale = as_f64(get("scaler.scale", Dtype::F64, &[d])?);
        let present_bytes = get("classes.present", Dtype::U8, &[k])?;
        if let Some(i) = present_bytes.iter().position(|b| *b > 1) {
            return Err(field("classes.present", format!("element {i} is {}, expected 0 or 1", present_bytes[i])));
        }
        let present = present_bytes.iter().map(|b| *b == 1).collect();
        let params = match fit.classifier {
            crate::Classifier::Lda => Params::Lda { weight: as_f64(get("lda.weight", Dtype::F64, &[k, d])?), bias: as_f64(get("lda.bias", Dtype::F64, &[k])?) },
            crate::Classifier::Qda => Params::Qda {
                mean: as_f64(get("qda.mean", Dtype::F64, &[k, d])?),
                precision: as_f64(get("qda.precision", Dtype::F64, &[k, d, d])?),
                log_det: as_f64(get("qda.log_det", Dtype::F64, &[k])?),
            },
        };
        if let Some((name, _)) = st.tensors().into_iter().find(|(n, _)| !used.contains(n)) {
            return Err(field(&name, format!("not a tensor of a {} model", fit.classifier.name())));
        }
        ClassicalModel::from_parts(info, fit, Discriminant { mean, scale, present, params }).map_err(|why| field("model", why))
    }
}

/// What a model file may declare (see the limits above); `Err` is (field, what is wrong).
pub(crate) fn check_info(info: &ModelInfo) -> Result<(), (&'static str, String)> {
    if info.class_names.is_empty() || info.class_names.len() > MAX_CLASSES {
        return Err(("class_names", format!("{} classes (1 to {MAX_CLASSES})", info.class_names.len())));
    }
    if let Some(n) = info.class_names.iter().find(|n| n.trim().is_empty() || n.len() > 64 || n.chars().any(char::is_control)) {
        return Err(("class_names", format!("{n:?} is not a class name (1 to 64 printable characters)")));
    }
    for (i, n) in info.class_names.iter().enumerate() {
        if info.class_names[..i].contains(n) {
            return Err(("class_names", format!("{n:?} is named twice")));
        }
    }
    if !(info.sample_rate_hz.is_finite() && (50.0..=100_000.0).contains(&info.sample_rate_hz)) {
        return Err(("sample_rate_hz", format!("must be in [50, 100000] samples/s, found {}", info.sample_rate_hz)));
    }
    if info.units.trim().is_empty() || info.units.len() > 64 || info.units.chars().any(char::is_control) {
        return Err(("units", format!("must name the samples' unit, found {:?}", info.units)));
    }
    if info.channels == 0 || info.channels > MAX_CHANNELS {
        return Err(("channels", format!("{} (1 to {MAX_CHANNELS})", info.channels)));
    }
    if info.window < 3 || info.window > MAX_WINDOW {
        return Err(("window", format!("{} frames (3 to {MAX_WINDOW})", info.window)));
    }
    if info.hop == 0 || info.hop > MAX_WINDOW {
        return Err(("hop", format!("{} frames (1 to {MAX_WINDOW})", info.hop)));
    }
    Ok(())
}
