//! Hostile weights files: a file decides, through its metadata, how much memory and compute a
//! model needs, so every such figure is checked (overflow-free) against `LoadLimits` before
//! anything is allocated, and a model whose outputs are not finite is refused at load. Crafted
//! files for each case, then a seeded fuzz of the tiny fixture (`EMG_FUZZ_CASES`, default 300):
//! every case is `Ok` or a one-line `Err`, never a panic or an abort.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;
use std::sync::Arc;

use emg_cnn::{LoadError, LoadLimits, Model, ModelSpec, Session, SessionConfig, SessionError, DEFAULT_MAX_BYTES, MAX_THREADS, META_FORMAT, META_SPEC};

const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/tiny.safetensors");

fn tiny_bytes() -> Vec<u8> {
    std::fs::read(TINY).unwrap()
}

fn write_bytes(name: &str, bytes: &[u8]) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("emg-cnn-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// A safetensors file from a header JSON object (without the length prefix) and its data.
fn raw_file(header: &serde_json::Value, data: &[u8]) -> Vec<u8> {
    let mut h = serde_json::to_vec(header).unwrap();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(data);
    out
}

/// A file with `spec` in its metadata and the given `(name, shape, n_floats)` F32 tensors
/// (data of `n_floats` floats each, which need not match the shape: safetensors checks that).
fn crafted(spec: &serde_json::Value, tensors: &[(&str, serde_json::Value, usize)], fill: f32) -> Vec<u8> {
    let mut header = serde_json::json!({
        "__metadata__": { META_FORMAT: "1", META_SPEC: spec.to_string() }
    });
    let mut data = Vec::new();
    for (name, shape, n) in tensors {
        let start = data.len();
        for i in 0..*n {
            data.extend_from_slice(&(fill * (1.0 + (i % 7) as f32 * 0.1)).to_le_bytes());
        }
        header[*name] = serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [start, data.len()]});
    }
    raw_file(&header, &data)
}

/// Loads `bytes` through a file; the error must be one line naming the file.
fn load_err(name: &str, bytes: &[u8], limits: &LoadLimits) -> (LoadError, String) {
    let p = write_bytes(name, bytes);
    let e = Model::load_with_limits(&p, limits).unwrap_err();
    let msg = e.to_string();
    assert!(!msg.contains('\n'), "one line: {msg}");
    assert!(msg.starts_with(&p.display().to_string()), "names the file: {msg}");
    (e, msg)
}

fn small_spec(time: u64, channels: u64, layers: serde_json::Value, classes: usize) -> serde_json::Value {
    let names: Vec<String> = (0..classes).map(|i| format!("c{i}")).collect();
    serde_json::json!({
        "input": {"time": time, "channels": channels}, "sample_rate_hz": 200.0, "units": "mV",
        "class_names": names, "layers": layers
    })
}

#[test]
fn the_tiny_fixture_loads_and_its_footprint_is_small() {
    let m = Model::load(TINY).unwrap();
    let fp = *m.footprint();
    // 2 convs + 2 dense: 52 + 65 + 96 + 28 = 241 parameters.
    assert_eq!(fp.param_bytes, 241 * 4);
    assert!(fp.scratch_bytes_per_window > 0 && fp.scratch_bytes_per_window < 1024, "{fp:?}");
    assert_eq!(m.limits(), &LoadLimits::DEFAULT);
}

#[test]
fn huge_tensor_shape_in_the_header_is_a_format_error() {
    // Shapes whose element count overflows, or does not match the few bytes present.
    let spec = small_spec(9, 3, serde_json::json!([{"type": "flatten"}, {"type": "dense", "units": 2}, {"type": "softmax"}]), 2);
    for (i, shape) in [serde_json::json!([1u64 << 40, 1u64 << 40]), serde_json::json!([u64::MAX, 2]), serde_json::json!([1u64 << 35, 2])].into_iter().enumerate() {
        let bytes = crafted(&spec, &[("layers.1.weight", shape, 54), ("layers.1.bias", serde_json::json!([2]), 2)], 0.1);
        let (e, msg) = load_err(&format!("hugeshape-{i}.safetensors"), &bytes, &LoadLimits::DEFAULT);
        assert!(matches!(e, LoadError::Format { .. }), "{msg}");
    }
}

#[test]
fn a_small_file_whose_spec_needs_huge_parameters_is_refused_before_decoding() {
    // A hidden dense layer of 2^30 units: 30 x 2^30 parameters = 120 GiB, in a file of a few
    // hundred bytes (the tensor is not even there: the limit comes first).
    let spec = small_spec(
        9,
        3,
        serde_json::json!([
            {"type": "flatten"},
            {"type": "dense", "units": 1u64 << 30},
            {"type": "dense", "units": 2},
            {"type": "softmax"}
        ]),
        2,
    );
    let bytes = crafted(&spec, &[("layers.2.bias", serde_json::json!([2]), 2)], 0.1);
    assert!(bytes.len() < 1000, "{}", bytes.len());
    let (e, msg) = load_err("hugeparams.safetensors", &bytes, &LoadLimits::DEFAULT);
    assert!(matches!(e, LoadError::TooLarge { max_batch: 1, limit: DEFAULT_MAX_BYTES, .. }), "{msg}");
    // (27 + 1 + 2) x 2^30 + 2 + 2 parameters, x 4 bytes.
    assert!(msg.contains(&format!("parameters {} bytes", (30u64 << 30) * 4 + 8)), "{msg}");
    assert!(msg.contains("above the limit of 4294967296 bytes (4.0 GiB, LoadLimits::max_bytes)"), "{msg}");
}

#[test]
fn a_small_file_whose_spec_needs_huge_scratch_is_refused() {
    // The probe's 128 GiB: a 2^35-sample input, reduced by a single stride-2^35 convolution, so
    // the parameters are 6 floats and only the session's input buffer is huge.
    let spec = small_spec(
        1 << 35,
        1,
        serde_json::json!([
            {"type": "conv1d", "filters": 3, "kernel": 1, "stride": 1u64 << 35, "padding": "valid"},
            {"type": "flatten"},
            {"type": "softmax"}
        ]),
        3,
    );
    let bytes = crafted(&spec, &[("layers.0.weight", serde_json::json!([1, 1, 3]), 3), ("layers.0.bias", serde_json::json!([3]), 3)], 0.1);
    assert!(bytes.len() < 800, "{}", bytes.len());
    let (e, msg) = load_err("hugescratch.safetensors", &bytes, &LoadLimits::DEFAULT);
    let LoadError::TooLarge { param_bytes, scratch_bytes_per_window, .. } = e else { panic!("{msg}") };
    assert_eq!(param_bytes, 24);
    assert_eq!(scratch_bytes_per_window, ((1u64 << 35) + 3) * 4, "{msg}");
    assert!(msg.contains("needs 137438953508 bytes (128.0 GiB)"), "{msg}");
}

#[test]
fn overflowing_specs_name_the_layer_and_field() {
    let flat = serde_json::json!([{"type": "flatten"}, {"type": "dense", "units": 2}, {"type": "softmax"}]);
    let cases: Vec<(serde_json::Value, &str)> = vec![
        // time x channels wraps to 0 in release: the window length itself.
        (small_spec(1 << 32, 1 << 32, flat.clone(), 2), "model: field `input`: time x channels overflows: 4294967296 x 4294967296"),
        // A convolution whose output (time x filters) overflows.
        (
            small_spec(1 << 33, 1, serde_json::json!([{"type": "conv1d", "filters": 1u64 << 31, "kernel": 1, "stride": 1, "padding": "valid"}, {"type": "flatten"}, {"type": "dense", "units": 2}]), 2),
            "layer 0: field `filters`: ",
        ),
        // Weight element count overflows (kernel x in x filters).
        (
            small_spec(8, 1 << 32, serde_json::json!([{"type": "conv1d", "filters": 1u64 << 32, "kernel": 1, "stride": 1, "padding": "same"}, {"type": "flatten"}, {"type": "dense", "units": 2}]), 2),
            "layer 0: field `filters`: weight [1, 4294967296, 4294967296] element count overflows",
        ),
        // "same" padding span (out - 1) x stride + kernel overflows.
        (
            small_spec(8, 1, serde_json::json!([{"type": "conv1d", "filters": 1, "kernel": u64::MAX, "stride": 1, "padding": "same"}, {"type": "flatten"}, {"type": "dense", "units": 2}]), 2),
            "layer 0: field `kernel`: (output 8 - 1) x stride 1 + kernel 18446744073709551615 overflows",
        ),
        // Dense inputs x units overflows to a 0-element weight in release.
        (
            small_spec(1 << 32, 1, serde_json::json!([{"type": "flatten"}, {"type": "dense", "units": 1u64 << 32}, {"type": "dense", "units": 2}]), 2),
            "layer 1: field `units`: weight [4294967296, 4294967296] element count overflows",
        ),
        // A zero dimension.
        (small_spec(0, 3, flat.clone(), 2), "model: field `input`: time and channels must be >= 1, found 0 x 3"),
        (
            small_spec(9, 3, serde_json::json!([{"type": "conv1d", "filters": 2, "kernel": 2, "stride": 0, "padding": "same"}, {"type": "flatten"}, {"type": "dense", "units": 2}]), 2),
            "layer 0: field `stride`: must be >= 1, found 0",
        ),
    ];
    for (i, (spec, want)) in cases.into_iter().enumerate() {
        // Zero-element tensors pass safetensors' own checks: give the shapes the spec implies
        // where they have a zero, else nothing.
        let bytes = crafted(&spec, &[("layers.1.weight", serde_json::json!([0, 2]), 0)], 0.0);
        let (e, msg) = load_err(&format!("overflow-{i}.safetensors"), &bytes, &LoadLimits::DEFAULT);
        assert!(matches!(e, LoadError::Spec { .. }), "{msg}");
        assert!(msg.contains(want), "case {i}: {msg}\n  wanted: {want}");
        // The spec alone says the same.
        let spec: ModelSpec = serde_json::from_value(spec).unwrap();
        assert!(spec.footprint().is_err());
        assert!(Model::random(spec, 1).is_err());
    }
}

#[test]
fn huge_max_batch_is_an_error_not_an_abort() {
    let model = Arc::new(Model::load(TINY).unwrap());
    let fp = *model.footprint();
    for max_batch in [1usize << 40, usize::MAX, (DEFAULT_MAX_BYTES / fp.scratch_bytes_per_window) as usize + 1] {
        let e = Session::try_new(Arc::clone(&model), SessionConfig { threads: 1, max_batch, ..Default::default() }).unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, SessionError::TooLarge { .. }), "{msg}");
        assert!(msg.starts_with(&format!("session: max_batch {max_batch} needs ")), "{msg}");
        assert!(msg.contains("above the limit of 4294967296 bytes (4.0 GiB, LoadLimits::max_bytes)"), "{msg}");
    }
    // The largest that fits is named, and works.
    let fits = fp.max_batch_within(DEFAULT_MAX_BYTES);
    let e = Session::try_new(Arc::clone(&model), SessionConfig { threads: 1, max_batch: usize::MAX, ..Default::default() }).unwrap_err();
    assert!(e.to_string().ends_with(&format!("the most that fits is max_batch {fits}")), "{e}");
    assert!(e.to_string().contains(&format!("needs more than {} bytes", u64::MAX)), "{e}");

    // `new` never aborts: it caps max_batch at what the limit allows (or, if the system
    // refuses that much, falls back to 1).
    let mut s = Session::new(Arc::clone(&model), SessionConfig { threads: 1, max_batch: 1 << 40, ..Default::default() });
    assert!(s.config().max_batch == fits || s.config().max_batch == 1, "{:?}", s.config());
    let mut out = [0.0f32; 4];
    s.run_one(&[0.1f32; 27], &mut out).unwrap();
    drop(s);

    // A model loaded within a smaller limit sizes sessions within it.
    let limits = LoadLimits { max_bytes: 64 << 10, ..LoadLimits::DEFAULT };
    let small = Arc::new(Model::load_with_limits(TINY, &limits).unwrap());
    let e = Session::try_new(Arc::clone(&small), SessionConfig { threads: 1, max_batch: 1 << 20, ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("above the limit of 65536 bytes (64.0 KiB"), "{e}");
    let s = Session::new(small, SessionConfig { threads: 1, max_batch: 1 << 20, ..Default::default() });
    assert_eq!(s.config().max_batch, fp.max_batch_within(64 << 10));

    // Threads are bounded too.
    let e = Session::try_new(Arc::clone(&model), SessionConfig { threads: 1 << 40, max_batch: 1, ..Default::default() }).unwrap_err();
    assert_eq!(e, SessionError::Threads { threads: 1 << 40, max: MAX_THREADS });
    assert!(e.to_string().contains("threads 1099511627776 is above the limit of 1024"), "{e}");
}

#[test]
fn file_header_and_compute_limits() {
    let bytes = tiny_bytes();
    let limits = LoadLimits { max_bytes: 1000, ..LoadLimits::DEFAULT };
    let (e, msg) = load_err("big.safetensors", &bytes, &limits);
    assert!(matches!(e, LoadError::FileTooLarge { bytes: 2204, limit: 1000, .. }), "{msg}");
    assert!(msg.ends_with("the file is 2204 bytes (2.2 KiB), above the limit of 1000 bytes (1000 B, LoadLimits::max_bytes)"), "{msg}");

    let limits = LoadLimits { max_header_bytes: 1000, ..LoadLimits::DEFAULT };
    let (e, msg) = load_err("header.safetensors", &bytes, &limits);
    assert!(msg.ends_with("the safetensors header is 1232 bytes, above the limit of 1000 bytes (LoadLimits::max_header_bytes)"), "{msg}");
    assert!(matches!(e, LoadError::HeaderTooLarge { .. }));
    // A declared header length of 2^64 - 1 under the default limits.
    let mut b = bytes.clone();
    b[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    let (e, _) = load_err("header-max.safetensors", &b, &LoadLimits::DEFAULT);
    assert!(matches!(e, LoadError::HeaderTooLarge { bytes: u64::MAX, .. }));

    let limits = LoadLimits { max_flops: 100, ..LoadLimits::DEFAULT };
    let (e, msg) = load_err("flops.safetensors", &bytes, &limits);
    assert!(msg.ends_with("one window needs 1068 floating-point operations, above the limit of 100 (LoadLimits::max_flops)"), "{msg}");
    assert!(matches!(e, LoadError::TooManyFlops { flops: 1068, .. }));
}

/// The tiny model's spec with every weight and bias set to `w` and `b`.
fn tiny_with(w: f32, b: f32) -> Vec<u8> {
    let model = Model::load(TINY).unwrap();
    let spec = serde_json::to_value(model.spec()).unwrap();
    let mut tensors = Vec::new();
    for (name, shape) in emg_cnn::expected_tensors(model.plan()) {
        let n: usize = shape.iter().product();
        tensors.push((name, shape, n));
    }
    let mut header = serde_json::json!({"__metadata__": { META_FORMAT: "1", META_SPEC: spec.to_string() }});
    let mut data = Vec::new();
    for (name, shape, n) in &tensors {
        let start = data.len();
        let v = if name.ends_with("weight") { w } else { b };
        for _ in 0..*n {
            data.extend_from_slice(&v.to_le_bytes());
        }
        header[name.as_str()] = serde_json::json!({"dtype": "F32", "shape": shape, "data_offsets": [start, data.len()]});
    }
    raw_file(&header, &data)
}

#[test]
fn finite_weights_with_non_finite_outputs_are_refused_at_load() {
    // Huge biases: already the zero window overflows (relu(3e38) x 3e38 summed is inf, and the
    // softmax of inf is NaN).
    let (e, msg) = load_err("nan-out-zeros.safetensors", &tiny_with(3e38, 3e38), &LoadLimits::DEFAULT);
    assert!(matches!(e, LoadError::NonFiniteOutput { probe: "zeros", .. }), "{msg}");
    assert!(msg.ends_with("outputs are not finite on a probe window (zeros): output 0 is NaN"), "{msg}");
    // Zero biases, huge weights: the zero window gives a uniform softmax, the pseudo-random
    // one overflows.
    let (e, msg) = load_err("nan-out-random.safetensors", &tiny_with(1e30, 0.0), &LoadLimits::DEFAULT);
    assert!(matches!(e, LoadError::NonFiniteOutput { probe: "pseudo-random", .. }), "{msg}");
    assert!(msg.contains("outputs are not finite on a probe window (pseudo-random)"), "{msg}");
    // The same through from_tensors, which names <memory>.
    let model = Model::load(TINY).unwrap();
    let spec = model.spec().clone();
    let big: Vec<Vec<f32>> = emg_cnn::expected_tensors(model.plan()).iter().map(|(_, s)| vec![3e38f32; s.iter().product()]).collect();
    let shapes: Vec<(String, Vec<usize>)> = emg_cnn::expected_tensors(model.plan());
    let e = Model::from_tensors(spec, |name| {
        let i = shapes.iter().position(|(n, _)| n == name)?;
        Some(emg_cnn::TensorRef { shape: &shapes[i].1, data: &big[i] })
    })
    .unwrap_err();
    assert!(e.to_string().starts_with("<memory>: outputs are not finite on a probe window (zeros)"), "{e}");
    // Sane values load.
    let p = write_bytes("sane.safetensors", &tiny_with(0.05, 0.01));
    Model::load(p).unwrap();
}

#[test]
fn nan_weights_are_still_named_by_tensor() {
    // The tensor check comes before the probe: the error names the tensor.
    let (e, msg) = load_err("nan-weights.safetensors", &tiny_with(f32::NAN, 0.0), &LoadLimits::DEFAULT);
    assert!(matches!(e, LoadError::NonFinite { .. }), "{msg}");
    assert!(msg.ends_with("tensor layers.0.weight holds a non-finite value NaN at flat index 0"), "{msg}");
}

// ---------------------------------------------------------------------------------------------
// Fuzz

use test_support::rng::Rng;

/// Numbers an attacker (or a corrupted file) would put in a header.
fn nasty_number(rng: &mut Rng) -> String {
    const CHOICES: [&str; 22] = [
        "0",
        "1",
        "2",
        "3",
        "7",
        "255",
        "65536",
        "2147483648",
        "4294967295",
        "4294967296",
        "4294967297",
        "1099511627776",
        "34359738368",
        "9007199254740993",
        "9223372036854775807",
        "9223372036854775808",
        "18446744073709551615",
        "18446744073709551616",
        "-1",
        "1e9",
        "0.5",
        "",
    ];
    match rng.below(4) {
        0 => rng.next_u64().to_string(),
        1 => (rng.next_u64() % 64).to_string(),
        _ => CHOICES[rng.below(CHOICES.len())].to_string(),
    }
}

/// Replaces one run of ASCII digits in the header JSON (a shape, an offset, or a number of the
/// escaped spec: time, channels, filters, kernel, stride, units...) and fixes the length prefix
/// (most of the time).
fn edit_header_number(bytes: &[u8], rng: &mut Rng) -> Vec<u8> {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = &bytes[8..8 + n];
    let mut runs = Vec::new();
    let mut i = 0;
    while i < header.len() {
        if header[i].is_ascii_digit() {
            let s = i;
            while i < header.len() && header[i].is_ascii_digit() {
                i += 1;
            }
            runs.push((s, i));
        } else {
            i += 1;
        }
    }
    let (s, e) = runs[rng.below(runs.len())];
    let mut h = header[..s].to_vec();
    h.extend_from_slice(nasty_number(rng).as_bytes());
    h.extend_from_slice(&header[e..]);
    let len = if rng.below(10) == 0 { n } else { h.len() };
    let mut out = (len as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(&bytes[8 + n..]);
    out
}

/// Sets one numeric field of the spec (time, channels, filters, kernel, stride, units,
/// sample_rate_hz) to a nasty value, keeping the header valid JSON and its length right: these
/// reach the architecture checks rather than the safetensors parser.
fn edit_spec_field(bytes: &[u8], rng: &mut Rng) -> Option<Vec<u8>> {
    fn numbers<'a>(v: &'a mut serde_json::Value, out: &mut Vec<&'a mut serde_json::Value>) {
        match v {
            serde_json::Value::Number(_) => out.push(v),
            serde_json::Value::Array(a) => a.iter_mut().for_each(|x| numbers(x, out)),
            serde_json::Value::Object(o) => o.values_mut().for_each(|x| numbers(x, out)),
            _ => {}
        }
    }
    let n = u64::from_le_bytes(bytes.get(..8)?.try_into().ok()?) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(bytes.get(8..8usize.checked_add(n)?)?).ok()?;
    let spec_text = header.get("__metadata__")?.get(META_SPEC)?.as_str()?.to_string();
    let mut spec: serde_json::Value = serde_json::from_str(&spec_text).ok()?;
    {
        let mut nums = Vec::new();
        numbers(&mut spec, &mut nums);
        let k = rng.below(nums.len());
        let v = nums.swap_remove(k);
        let n: u64 = match rng.below(5) {
            0 => rng.next_u64(),
            1 => rng.next_u64() % 64,
            2 => 1 << rng.below(64),
            3 => (1u64 << rng.below(64)).wrapping_add(rng.below(3) as u64).wrapping_sub(1),
            _ => [0, 1, 2, 1 << 20, 1 << 31, 1 << 32, 1 << 35, 1 << 40, u64::MAX][rng.below(9)],
        };
        *v = serde_json::Value::from(n);
    }
    header["__metadata__"][META_SPEC] = serde_json::Value::String(spec.to_string());
    let h = serde_json::to_vec(&header).ok()?;
    let mut out = (h.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(&h);
    out.extend_from_slice(bytes.get(8 + n..)?);
    Some(out)
}

fn mutate(base: &[u8], rng: &mut Rng) -> Vec<u8> {
    let mut b = base.to_vec();
    // Mostly one mutation (so that a spec edit is not masked by a broken byte), sometimes more.
    let rounds = if rng.below(4) == 0 { 2 + rng.below(2) } else { 1 };
    for _ in 0..rounds {
        if b.len() < 9 {
            break;
        }
        match rng.below(8) {
            // A numeric field of the spec, the JSON kept valid.
            6 | 7 => {
                if let Some(e) = edit_spec_field(&b, rng) {
                    b = e;
                }
            }
            // Byte flips anywhere (length prefix, header, data).
            0 => {
                for _ in 0..1 + rng.below(8) {
                    let at = rng.below(b.len());
                    b[at] ^= 1 << rng.below(8);
                }
            }
            // A random byte value.
            1 => {
                let at = rng.below(b.len());
                b[at] = rng.next_u64() as u8;
            }
            // Header number edits (the most productive: they keep the JSON valid).
            2 | 3 => {
                let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
                if 8 + n <= b.len() {
                    b = edit_header_number(&b, rng);
                }
            }
            // Truncation.
            4 => {
                let cut = rng.below(b.len());
                b.truncate(cut);
            }
            // Insert or delete a byte.
            _ => {
                let at = rng.below(b.len());
                if rng.below(2) == 0 {
                    b.insert(at, rng.next_u64() as u8);
                } else {
                    b.remove(at);
                }
            }
        }
    }
    b
}

#[derive(Default, Debug)]
struct Tally {
    ok: usize,
    err: usize,
    /// Refusals by error variant.
    kinds: std::collections::BTreeMap<String, usize>,
    sessions: usize,
    session_refused: usize,
}

/// One case: load; if it loads, build a session (some max_batch, sane or not) and run a window.
/// Returns whether it loaded.
fn one_case(bytes: &[u8], rng_batch: usize, tally: &mut Tally) {
    match Model::from_safetensors_bytes(bytes, "fuzz") {
        Ok(model) => {
            tally.ok += 1;
            let model = Arc::new(model);
            let max_batch = [1usize, 2, 3, 64, 1 << 40, usize::MAX][rng_batch % 6];
            match Session::try_new(Arc::clone(&model), SessionConfig { threads: 1, max_batch, ..Default::default() }) {
                Ok(mut s) => {
                    tally.sessions += 1;
                    let window = vec![0.25f32; model.window_len()];
                    let mut out = vec![0.0f32; model.num_classes()];
                    s.run_one(&window, &mut out).unwrap();
                }
                Err(e) => {
                    tally.session_refused += 1;
                    assert!(matches!(e, SessionError::TooLarge { .. }), "{e}");
                }
            }
        }
        Err(e) => {
            tally.err += 1;
            let kind = format!("{e:?}").split([' ', '{', '(']).next().unwrap_or_default().to_string();
            *tally.kinds.entry(kind).or_default() += 1;
            let msg = e.to_string();
            assert!(msg.starts_with("fuzz: ") && !msg.contains('\n'), "{msg}");
        }
    }
}

#[test]
fn fuzz_mutated_tiny_model_never_panics() {
    let cases: usize = std::env::var("EMG_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(300);
    let seed: u64 = std::env::var("EMG_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0xE3C_F022);
    let base = tiny_bytes();
    let mut rng = Rng(seed);
    let mut tally = Tally::default();
    let t0 = std::time::Instant::now();
    // Panics are caught per case and reported with the case's bytes; the default hook's
    // message is kept (it names the line).
    for case in 0..cases {
        let bytes = mutate(&base, &mut rng);
        let batch = rng.below(6);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| one_case(&bytes, batch, &mut tally)));
        if r.is_err() {
            let p = write_bytes(&format!("fuzz-case-{case}.safetensors"), &bytes);
            panic!("case {case} (seed {seed}) panicked; its bytes are in {}", p.display());
        }
    }
    eprintln!(
        "fuzz: {cases} cases (seed {seed}) in {:.2?}: {} loaded ({} sessions, {} sessions refused), {} refused: {:?}",
        t0.elapsed(),
        tally.ok,
        tally.sessions,
        tally.session_refused,
        tally.err,
        tally.kinds
    );
    println!("fuzz cases run: {cases}");
    if cases >= 300 {
        // The mutations reach both outcomes (else they test nothing).
        assert!(tally.ok > 0 && tally.err > 0, "{tally:?}");
    }
}

#[test]
fn fuzz_corpus_of_known_hostile_files_never_panics() {
    // Whole-file byte noise of every small length, and the valid file cut at every byte.
    let base = tiny_bytes();
    let mut tally = Tally::default();
    for cut in 0..base.len() {
        one_case(&base[..cut], cut, &mut tally);
    }
    assert_eq!(tally.ok, 0);
    let mut rng = Rng(7);
    for len in 0..64 {
        let noise: Vec<u8> = (0..len).map(|_| rng.next_u64() as u8).collect();
        one_case(&noise, len, &mut tally);
    }
}

/// A model that is finite on small windows but overflows on real EMG amplitudes (a few mV) is
/// refused at load: the probes include a window at 10 mV and channels at both rails. Zero
/// biases make the network's logits grow with the amplitude, so as its weights grow there is
/// a model that passes the [-1, 1) probe and fails the 10 mV ones; before, it loaded, and each
/// window above 1 mV sent the hand to its fault state as "rejected IPC messages".
#[test]
fn a_model_finite_below_1_mv_but_not_at_10_mv_is_refused_at_load() {
    let mut refused_at_amplitude = None;
    let mut w = 1e3f32;
    while w < 1e36 && refused_at_amplitude.is_none() {
        match Model::load(write_bytes("amplitude.safetensors", &tiny_with(w, 0.0))) {
            Ok(_) => {}
            Err(LoadError::NonFiniteOutput { probe: "pseudo-random at the largest amplitude" | "channels at both rails", .. }) => refused_at_amplitude = Some(w),
            Err(LoadError::NonFiniteOutput { probe, .. }) => panic!("weights {w:e} failed the {probe} probe before any amplitude probe"),
            Err(e) => panic!("{e}"),
        }
        w *= 2.0;
    }
    let w = refused_at_amplitude.expect("no weight scale overflowed at 10 mV only");
    let (_, msg) = load_err("amplitude.safetensors", &tiny_with(w, 0.0), &LoadLimits::DEFAULT);
    assert!(msg.contains("outputs are not finite on a probe window (pseudo-random at the largest amplitude)") || msg.contains("(channels at both rails)"), "{msg}");
}

/// The 756-byte file: an input of 2^26 x 8 samples reduced by one stride-2^26
/// convolution. Its session scratch (2 GiB) fits the 4 GiB limit, but loading also holds the
/// probe window (2 GiB more): refused from the header, before any of it is allocated. Before,
/// the daemon aborted after 46 s and 4.2 GB ("memory allocation of 2147483648 bytes failed").
#[test]
fn a_tiny_file_whose_window_needs_gigabytes_is_refused_from_its_header() {
    let spec = small_spec(
        1 << 26,
        8,
        serde_json::json!([
            {"type": "conv1d", "filters": 3, "kernel": 1, "stride": 1u64 << 26, "padding": "valid"},
            {"type": "flatten"},
            {"type": "softmax"}
        ]),
        3,
    );
    let bytes = crafted(&spec, &[("layers.0.weight", serde_json::json!([1, 8, 3]), 24), ("layers.0.bias", serde_json::json!([3]), 3)], 0.1);
    assert!(bytes.len() < 1000, "{}", bytes.len());
    let (e, msg) = load_err("hugewindow.safetensors", &bytes, &LoadLimits::DEFAULT);
    let LoadError::PeakTooLarge { parts, .. } = e else { panic!("{msg}") };
    assert_eq!(parts[4], (1u64 << 29) * 4, "the probe window: {msg}");
    assert!(msg.contains("the probe window 2.0 GiB") && msg.contains("above the limit of 4294967296 bytes"), "{msg}");
}

/// A device with no size (`--model /dev/zero`) is refused at its first bytes, naming it; before,
/// 4 GiB of zeros were read (17 s) before the size limit said no.
#[test]
fn a_device_with_no_size_is_refused_at_its_header() {
    let e = Model::load("/dev/zero").unwrap_err().to_string();
    assert!(e.starts_with("/dev/zero: ") && e.contains("safetensors JSON header"), "{e}");
}
