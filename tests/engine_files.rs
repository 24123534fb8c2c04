//! End-to-end: weights files written by Python (the committed golden fixture, made by
//! `crates/emg-cnn/tests/fixtures/make_tiny.py` with numpy and the `safetensors` package) load
//! in the engine and give the outputs the script computed independently in float64.

use std::path::PathBuf;
use std::sync::Arc;

use emg_cnn::{Model, Session, SessionConfig};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../crates/emg-cnn/tests/fixtures")
}

#[derive(serde::Deserialize)]
struct Expected {
    inputs: Vec<Vec<f32>>,
    probabilities: Vec<Vec<f64>>,
}

#[test]
fn python_written_fixtures_match_their_float64_expectations() {
    for name in ["tiny", "tiny_f16"] {
        let dir = fixtures();
        let model = Arc::new(Model::load(dir.join(format!("{name}.safetensors"))).unwrap());
        let text = std::fs::read_to_string(dir.join(format!("{name}.expected.json"))).unwrap();
        let expected: Expected = serde_json::from_str(&text).unwrap();
        assert!(!expected.inputs.is_empty());
        let k = model.num_classes();
        let mut session = Session::new(Arc::clone(&model), SessionConfig::default());
        for (x, want) in expected.inputs.iter().zip(&expected.probabilities) {
            let mut got = vec![0.0f32; k];
            session.run_one(x, &mut got).unwrap();
            for (g, w) in got.iter().zip(want) {
                assert!((*g as f64 - w).abs() <= 1e-5, "{name}: {g} vs {w}");
            }
        }
    }
}
