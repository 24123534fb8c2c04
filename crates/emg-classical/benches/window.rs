//! `cargo bench -p emg-classical`: per-window cost of the classical models at the paper's
//! window (200 x 8, 15 classes) and the time a fit takes, every feature set and classifier side
//! by side in one run. A plain binary printing medians (machines here are shared and noisy:
//! compare rows of one run). DESIGN.md quotes them.

use std::hint::black_box;
use std::sync::Arc;
use std::time::Instant;

use emg_classical::{ClassicalModel, Classifier, FeatureSet, FitConfig, ModelInfo, Runner};

fn data(t: usize, c: usize, classes: usize, n: usize) -> (Vec<f32>, Vec<usize>) {
    let mut s = 11u64;
    let mut next = || {
        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((s >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.2
    };
    let (mut w, mut y) = (Vec::new(), Vec::new());
    for i in 0..n {
        let k = i % classes;
        for _ in 0..t {
            for ch in 0..c {
                w.push(next() * (1.0 + ((ch + k) % c) as f32));
            }
        }
        y.push(k);
    }
    (w, y)
}

/// Median and p99 of `runs` timings of `f`, microseconds.
fn time(runs: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e6
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[runs / 2], t[(runs * 99 / 100).min(runs - 1)])
}

fn main() {
    let (t, c, k) = (200, 8, 15);
    let (w, y) = data(t, c, k, 6000);
    let info = ModelInfo { class_names: (0..k).map(|i| format!("g{i}")).collect(), sample_rate_hz: 2000.0, units: "mV".into(), channels: c, window: t, hop: 20, sources: vec![] };
    println!("{:<12} {:<4} {:>12} {:>12} {:>16}", "features", "clf", "window p50", "window p99", "fit 6000 windows");
    for features in FeatureSet::ALL {
        for classifier in Classifier::ALL {
            let fit = FitConfig { features, classifier, ..FitConfig::default() };
            let (fit_us, _) = time(3, || {
                black_box(ClassicalModel::fit(info.clone(), fit, &w, &y).ok());
            });
            let Ok(m) = ClassicalModel::fit(info.clone(), fit, &w, &y) else { continue };
            let mut r = Runner::new(Arc::new(m));
            let mut p = vec![0.0f32; k];
            let mut i = 0;
            let (p50, p99) = time(20_000, || {
                let win = &w[(i % 6000) * t * c..(i % 6000 + 1) * t * c];
                black_box(r.run(black_box(win), &mut p));
                i += 1;
            });
            println!("{:<12} {:<4} {:>9.1} us {:>9.1} us {:>13.0} ms", features.name(), classifier.name(), p50, p99, fit_us / 1e3);
        }
    }
}
