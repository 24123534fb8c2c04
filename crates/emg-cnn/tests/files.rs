//! Weights-file loading: every broken file gives a one-line error that names the file and the
//! tensor or field, with expected and found values. Nothing panics.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;
use std::path::PathBuf;

use emg_cnn::{expected_tensors, LoadError, Model, ModelSpec, StorageDtype, META_FORMAT, META_SPEC};
use proptest::prelude::*;

fn small_spec() -> ModelSpec {
    serde_json::from_str(
        r#"{"input": {"time": 20, "channels": 2}, "sample_rate_hz": 200.0, "units": "mV",
            "class_names": ["a", "b", "c"],
            "layers": [
              {"type": "conv1d", "filters": 4, "kernel": 3, "stride": 2, "padding": "same", "activation": "relu"},
              {"type": "flatten"},
              {"type": "dense", "units": 3},
              {"type": "softmax"}]}"#,
    )
    .unwrap()
}

struct Raw {
    shape: Vec<usize>,
    bytes: Vec<u8>,
    dtype: safetensors::Dtype,
}

impl safetensors::View for Raw {
    fn dtype(&self) -> safetensors::Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> std::borrow::Cow<'_, [u8]> {
        (&self.bytes[..]).into()
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

fn f32_raw(shape: Vec<usize>, fill: f32) -> Raw {
    let n: usize = shape.iter().product();
    Raw { shape, bytes: (0..n).flat_map(|i| (fill + i as f32 * 1e-3).to_le_bytes()).collect(), dtype: safetensors::Dtype::F32 }
}

/// A valid file's tensors and metadata, to break one thing at a time.
fn parts(spec: &ModelSpec) -> (Vec<(String, Raw)>, HashMap<String, String>) {
    let tensors = expected_tensors(&spec.plan().unwrap()).into_iter().map(|(n, s)| (n, f32_raw(s, 0.01))).collect();
    let meta = HashMap::from([(META_FORMAT.to_string(), "1".to_string()), (META_SPEC.to_string(), serde_json::to_string(spec).unwrap())]);
    (tensors, meta)
}

fn write(name: &str, tensors: Vec<(String, Raw)>, meta: HashMap<String, String>) -> PathBuf {
    let bytes = safetensors::serialize(tensors, Some(meta)).unwrap();
    write_bytes(name, &bytes)
}

fn write_bytes(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("emg-cnn-files-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

fn load_err(p: &PathBuf) -> String {
    let e = Model::load(p).unwrap_err();
    let msg = e.to_string();
    assert!(!msg.contains('\n'), "one line: {msg}");
    assert!(msg.starts_with(&p.display().to_string()), "names the file: {msg}");
    msg
}

#[test]
fn valid_file_loads() {
    let (t, m) = parts(&small_spec());
    let p = write("valid.safetensors", t, m);
    let model = Model::load(&p).unwrap();
    assert_eq!(model.spec(), &small_spec());
}

#[test]
fn truncated_file() {
    let (t, m) = parts(&small_spec());
    let bytes = safetensors::serialize(t, Some(m)).unwrap();
    for cut in [0usize, 4, 8, 20, bytes.len() / 2, bytes.len() - 1] {
        let p = write_bytes(&format!("truncated-{cut}.safetensors"), &bytes[..cut]);
        let msg = load_err(&p);
        assert!(msg.contains("not a valid safetensors file"), "{msg}");
    }
}

#[test]
fn missing_tensor() {
    let (mut t, m) = parts(&small_spec());
    t.retain(|(n, _)| n != "layers.2.bias");
    let msg = load_err(&write("missing.safetensors", t, m));
    assert!(msg.ends_with("tensor layers.2.bias is missing (expected shape [3])"), "{msg}");
}

#[test]
fn wrong_shape() {
    let (mut t, m) = parts(&small_spec());
    for (n, r) in t.iter_mut() {
        if n == "layers.0.weight" {
            *r = f32_raw(vec![4, 2, 3], 0.0); // PyTorch [out, in, k] layout left unconverted
        }
    }
    let msg = load_err(&write("shape.safetensors", t, m));
    assert!(msg.ends_with("tensor layers.0.weight has shape [4, 2, 3], expected [3, 2, 4]"), "{msg}");
}

#[test]
fn nan_and_inf_weights() {
    for (bad, shown) in [(f32::NAN, "NaN"), (f32::INFINITY, "inf")] {
        let (mut t, m) = parts(&small_spec());
        for (n, r) in t.iter_mut() {
            if n == "layers.2.weight" {
                r.bytes[12..16].copy_from_slice(&bad.to_le_bytes());
            }
        }
        let msg = load_err(&write(&format!("nonfinite-{shown}.safetensors"), t, m));
        assert!(msg.ends_with(&format!("tensor layers.2.weight holds a non-finite value {shown} at flat index 3")), "{msg}");
    }
}

#[test]
fn unsupported_dtype() {
    let (mut t, m) = parts(&small_spec());
    for (n, r) in t.iter_mut() {
        if n == "layers.0.bias" {
            r.dtype = safetensors::Dtype::I32;
        }
    }
    let msg = load_err(&write("dtype.safetensors", t, m));
    assert!(msg.ends_with("tensor layers.0.bias has dtype I32, expected F32, F16 or BF16"), "{msg}");
}

#[test]
fn inconsistent_metadata() {
    // The spec says 5 filters, the tensors were made for 4.
    let (t, _) = parts(&small_spec());
    let mut other = small_spec();
    other.layers[0] = emg_cnn::Layer::Conv1d { filters: 5, kernel: 3, stride: 2, padding: emg_cnn::Padding::Same, activation: emg_cnn::Activation::Relu };
    let (_, m) = parts(&other);
    let msg = load_err(&write("inconsistent.safetensors", t, m));
    assert!(msg.ends_with("tensor layers.0.weight has shape [3, 2, 4], expected [3, 2, 5]"), "{msg}");

    // A tensor the architecture does not use.
    let (mut t, m) = parts(&small_spec());
    t.push(("layers.1.weight".into(), f32_raw(vec![2], 0.0)));
    let msg = load_err(&write("extra.safetensors", t, m));
    assert!(msg.ends_with("tensor layers.1.weight is not used by the architecture in the metadata"), "{msg}");

    // Class names that do not match the output width.
    let mut spec = small_spec();
    spec.class_names.push("d".into());
    let (t, _) = parts(&small_spec());
    let (_, m) = parts_unchecked(&spec);
    let msg = load_err(&write("classes.safetensors", t, m));
    assert!(msg.ends_with("architecture: model: field `class_names`: the network has 3 outputs but 4 class names are given"), "{msg}");
}

fn parts_unchecked(spec: &ModelSpec) -> ((), HashMap<String, String>) {
    let meta = HashMap::from([(META_FORMAT.to_string(), "1".to_string()), (META_SPEC.to_string(), serde_json::to_string(spec).unwrap())]);
    ((), meta)
}

#[test]
fn missing_or_bad_metadata() {
    let (t, mut m) = parts(&small_spec());
    m.remove(META_FORMAT);
    let msg = load_err(&write("nometa.safetensors", t, m));
    assert!(msg.ends_with("metadata field `emg_cnn.format`: missing: this is not an emg-cnn model file"), "{msg}");

    let (t, mut m) = parts(&small_spec());
    m.insert(META_FORMAT.into(), "7".into());
    let msg = load_err(&write("version.safetensors", t, m));
    assert!(msg.contains("unsupported version \"7\", expected \"1\""), "{msg}");

    let (t, mut m) = parts(&small_spec());
    m.insert(META_SPEC.into(), r#"{"input": {"time": 20, "channels": 2}, "layers": [{"type": "lstm"}]}"#.into());
    let msg = load_err(&write("badspec.safetensors", t, m));
    assert!(msg.contains("metadata field `emg_cnn.spec`: invalid JSON model description"), "{msg}");
}

#[test]
fn missing_file_names_it() {
    let p = std::env::temp_dir().join("emg-cnn-no-such-dir/none.safetensors");
    let e = Model::load(&p).unwrap_err();
    assert!(matches!(e, LoadError::Io { .. }));
    assert!(e.to_string().starts_with(&p.display().to_string()));
}

#[test]
fn f16_and_bf16_storage_round_trip() {
    let model = Model::random(ModelSpec::table1(), 11).unwrap();
    for (dtype, tol) in [(StorageDtype::F32, 0.0f32), (StorageDtype::F16, 1e-3), (StorageDtype::Bf16, 8e-3)] {
        let bytes = model.to_safetensors_bytes(dtype).unwrap();
        let back = Model::from_safetensors_bytes(&bytes, "mem").unwrap();
        let a = model.tensor("layers.1.weight").unwrap();
        let b = back.tensor("layers.1.weight").unwrap();
        let worst = a.iter().zip(b).map(|(x, y)| (x - y).abs() / x.abs().max(1e-2)).fold(0.0f32, f32::max);
        assert!(worst <= tol, "{dtype:?}: relative error {worst}");
    }
    // f16 halves the file.
    let f32_len = model.to_safetensors_bytes(StorageDtype::F32).unwrap().len();
    let f16_len = model.to_safetensors_bytes(StorageDtype::F16).unwrap().len();
    assert!(f16_len * 2 < f32_len + 100_000, "{f16_len} vs {f32_len}");
}

#[test]
fn extra_metadata_is_kept() {
    let mut model = Model::random(small_spec(), 1).unwrap();
    model.set_metadata("trained_on", "sim subjects 0-5");
    let back = Model::from_safetensors_bytes(&model.to_safetensors_bytes(StorageDtype::F32).unwrap(), "m").unwrap();
    assert_eq!(back.metadata().get("trained_on").map(String::as_str), Some("sim subjects 0-5"));
}

proptest! {
    /// Arbitrary bytes, and a valid file with arbitrary bytes overwritten, never panic.
    #[test]
    fn arbitrary_bytes_never_panic(noise in prop::collection::vec(any::<u8>(), 0..600), at in 0usize..2000, len in 0usize..64) {
        let _ = Model::from_safetensors_bytes(&noise, "noise");
        let (t, m) = parts(&small_spec());
        let mut bytes = safetensors::serialize(t, Some(m)).unwrap();
        let at = at % bytes.len();
        let end = (at + len).min(bytes.len());
        for (i, b) in bytes[at..end].iter_mut().enumerate() {
            *b = noise.get(i).copied().unwrap_or(0xff);
        }
        let _ = Model::from_safetensors_bytes(&bytes, "corrupted");
    }
}
