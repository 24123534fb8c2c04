//! The classical model file: what is written reads back the same and predicts the same; what a
//! hostile or broken file holds is refused naming the file and the field.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;

use emg_classical::{ClassicalModel, Classifier, FeatureSet, FitConfig, LoadError, ModelInfo, Runner};

/// Three classes, each a different channel active, 4 channels, 60-frame windows (mV).
fn data() -> (ModelInfo, Vec<f32>, Vec<usize>) {
    let (t, c) = (60, 4);
    let mut w = Vec::new();
    let mut y = Vec::new();
    let mut s = 0x2545f4914f6cdd1du64;
    let mut noise = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) as f32
    };
    for i in 0..45 {
        let k = i % 3;
        for _ in 0..t {
            for ch in 0..c {
                let gain = if ch == k { 0.4 } else { 0.03 };
                w.push(gain * noise());
            }
        }
        y.push(k);
    }
    let info =
        ModelInfo { class_names: vec!["rest".into(), "close".into(), "open".into()], sample_rate_hz: 2000.0, units: "mV".into(), channels: c, window: t, hop: 20, sources: vec!["session a".into()] };
    (info, w, y)
}

fn fitted(classifier: Classifier, features: FeatureSet) -> ClassicalModel {
    let (info, w, y) = data();
    ClassicalModel::fit(info, FitConfig { classifier, features, ..FitConfig::default() }, &w, &y).unwrap()
}

#[test]
fn a_saved_model_reads_back_equal_and_predicts_the_same() {
    let dir = std::env::temp_dir().join(format!("emg-classical-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (_, w, _) = data();
    for classifier in Classifier::ALL {
        for features in FeatureSet::ALL {
            let m = fitted(classifier, features);
            let path = dir.join(format!("{}-{}.safetensors", classifier.name(), features.name()));
            m.save(&path).unwrap();
            let back = ClassicalModel::load(&path).unwrap();
            assert_eq!(back, m, "{classifier:?} {features:?}");
            let (mut a, mut b) = (Runner::new(Arc::new(m)), Runner::new(Arc::new(back)));
            let (mut pa, mut pb) = ([0.0f32; 3], [0.0f32; 3]);
            for win in w.chunks_exact(240) {
                assert!(a.run(win, &mut pa) && b.run(win, &mut pb));
                assert_eq!(pa, pb);
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hostile_files_are_refused_naming_the_file_and_the_field() {
    let dir = std::env::temp_dir().join(format!("emg-classical-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let good = fitted(Classifier::Lda, FeatureSet::LogTdCov).to_bytes().unwrap();
    let path = dir.join("m.safetensors");
    let refused = |bytes: &[u8]| -> String {
        std::fs::write(&path, bytes).unwrap();
        let e = ClassicalModel::load(&path).unwrap_err().to_string();
        assert!(e.contains("m.safetensors"), "names the file: {e}");
        e
    };
    // Truncated, empty, not safetensors.
    assert!(refused(&good[..good.len() - 9]).contains("safetensors"));
    assert!(refused(b"").contains("safetensors"));
    // A CNN file (or any other safetensors) is not a classical model.
    let other = safetensors::serialize(Vec::<(String, safetensors::tensor::TensorView)>::new(), Some(std::collections::HashMap::from([("emg_cnn.format".to_string(), "1".to_string())]))).unwrap();
    assert!(refused(&other).contains("emg_classical.format: missing"));
    // Edited metadata: each field with its range.
    let edit = |from: &str, to: &str| -> Vec<u8> {
        let m = fitted(Classifier::Lda, FeatureSet::LogTdCov);
        let st = safetensors::SafeTensors::deserialize(&good).unwrap();
        let (_, header) = safetensors::SafeTensors::read_metadata(&good).unwrap();
        let mut meta = header.metadata().clone().unwrap();
        let described = meta["emg_classical.model"].replace(from, to);
        assert_ne!(described, meta["emg_classical.model"], "{from} not in the metadata");
        meta.insert("emg_classical.model".into(), described);
        let views: Vec<(String, safetensors::tensor::TensorView)> = st.tensors();
        let _ = m;
        safetensors::serialize(views, Some(meta)).unwrap()
    };
    assert!(refused(&edit("\"sample_rate_hz\":2000.0", "\"sample_rate_hz\":1e308")).contains("sample_rate_hz: must be in [50, 100000]"));
    assert!(refused(&edit("\"channels\":4", "\"channels\":5")).contains("scaler.mean"));
    assert!(refused(&edit("\"rest\"", "\"open\"")).contains("\"open\" is named twice"));
    assert!(refused(&edit("\"shrinkage\":0.05", "\"shrinkage\":-1")).contains("shrinkage: must be in [0, 1]"));
    assert!(refused(&edit("\"classifier\":\"lda\"", "\"classifier\":\"qda\"")).contains("qda.mean: missing"));
    assert!(refused(&edit("\"units\":\"mV\"", "\"units\":\"\"")).contains("units"));
    // A non-finite parameter.
    let mut nan = good.clone();
    let st = safetensors::SafeTensors::deserialize(&good).unwrap();
    let first = st.tensor("lda.bias").unwrap().data().to_vec();
    let at = good.windows(8).position(|w| w == &first[..8]).unwrap();
    nan[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
    let e = refused(&nan);
    assert!(e.contains("bias[0] is NaN"), "{e}");
    // /dev/zero: refused at once, bounded, not read to the end of memory.
    let e = ClassicalModel::load("/dev/zero").unwrap_err();
    assert!(matches!(e, LoadError::TooLarge { .. } | LoadError::Field { .. }), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Random damage to a good file (bytes flipped, cut, grown): every load returns, Ok or a
/// refusal, never a panic, and what loads runs a window without one (whether its posteriors
/// are finite is the daemon's probe to judge, `daemon::model`).
#[test]
fn damaged_files_are_refused_or_loaded_never_a_panic() {
    let dir = std::env::temp_dir().join(format!("emg-classical-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (_, w, _) = data();
    let mut s = 0x5eedu64;
    let mut rnd = |n: usize| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s % n.max(1) as u64) as usize
    };
    for classifier in Classifier::ALL {
        let good = fitted(classifier, FeatureSet::LogTdCov).to_bytes().unwrap();
        let path = dir.join("f.safetensors");
        for _ in 0..1500 {
            let mut b = good.clone();
            match rnd(3) {
                0 => {
                    for _ in 0..1 + rnd(8) {
                        let i = rnd(b.len());
                        b[i] ^= 1 << rnd(8);
                    }
                }
                1 => b.truncate(rnd(b.len())),
                _ => {
                    let i = rnd(b.len());
                    let extra: Vec<u8> = (0..1 + rnd(64)).map(|_| rnd(256) as u8).collect();
                    b.splice(i..i, extra);
                }
            }
            std::fs::write(&path, &b).unwrap();
            if let Ok(m) = ClassicalModel::load(&path) {
                let mut r = Runner::new(Arc::new(m));
                let mut p = vec![0.0f32; r.model().info.class_names.len()];
                let per = r.model().info.window * r.model().info.channels;
                if per == 240 {
                    r.run(&w[..240], &mut p);
                }
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
