//! A window costs no allocation once a runner exists, for every feature set and classifier,
//! counted on the calling thread only (libtest's own threads allocate while a test starts).

use std::sync::Arc;

use emg_classical::{ClassicalModel, Classifier, FeatureSet, FitConfig, ModelInfo, Runner};
use test_support::alloc::{count_allocations, CountingAlloc};

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc::new();

#[test]
fn a_window_allocates_nothing() {
    let (t, c) = (200, 8);
    let mut s = 7u64;
    let mut next = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.2
    };
    let mut windows = Vec::new();
    let mut labels = Vec::new();
    for i in 0..60 {
        let k = i % 3;
        for _ in 0..t {
            for ch in 0..c {
                windows.push(next() * if ch % 3 == k { 4.0 } else { 1.0 });
            }
        }
        labels.push(k);
    }
    let info = ModelInfo { class_names: vec!["a".into(), "b".into(), "c".into()], sample_rate_hz: 2000.0, units: "mV".into(), channels: c, window: t, hop: 20, sources: vec![] };
    for features in FeatureSet::ALL {
        for classifier in Classifier::ALL {
            let m = ClassicalModel::fit(info.clone(), FitConfig { features, classifier, ..FitConfig::default() }, &windows, &labels).unwrap();
            let mut r = Runner::new(Arc::new(m));
            let mut p = [0.0f32; 3];
            assert!(r.run(&windows[..t * c], &mut p));
            let (ok, n) = count_allocations(|| windows.chunks_exact(t * c).all(|w| r.run(w, &mut p)));
            assert!(ok);
            assert_eq!(n, 0, "{features:?} {classifier:?}: {n} allocations over 60 windows");
        }
    }
}
