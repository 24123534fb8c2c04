//! The engine against the float64 reference: Table I and random small architectures.

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod reference;

use std::sync::Arc;

use emg_cnn::{bias_name, weight_name, Activation, InputShape, Kernel, Layer, LayerPlan, Model, ModelSpec, Padding, Precision, Session, SessionConfig, TensorRef};
use proptest::prelude::*;

/// The f32 kernels this machine runs (faer always; AVX-512 where present).
fn f32_kernels() -> Vec<Kernel> {
    Kernel::available().into_iter().filter(|k| k.computes(Precision::F32)).collect()
}

/// The kernels here that compute bf16 only (AVX512_BF16, AMX).
fn bf16_only_kernels() -> Vec<Kernel> {
    Kernel::available().into_iter().filter(|k| k.computes(Precision::Bf16) && !k.computes(Precision::F32)).collect()
}

/// Every kernel this machine runs at bf16 precision (faer and AVX-512 emulate it).
fn bf16_kernels() -> Vec<Kernel> {
    Kernel::available().into_iter().filter(|k| k.computes(Precision::Bf16)).collect()
}

/// The int8 kernel, where this machine runs it (AVX512_VNNI).
fn int8_kernels() -> Vec<Kernel> {
    Kernel::available().into_iter().filter(|k| k.computes(Precision::Int8)).collect()
}

fn config(threads: usize, max_batch: usize, kernel: Kernel, precision: Precision) -> SessionConfig {
    SessionConfig { threads, max_batch, kernel, precision }
}

/// Compares the engine's probabilities and the logits implied by them with the reference, on
/// every f32 kernel this machine runs.
fn check(model: Model, batch: usize, threads: usize, seed: u64) -> Result<(), TestCaseError> {
    let model = Arc::new(model);
    for kernel in f32_kernels() {
        check_kernel(&model, batch, config(threads, batch, kernel, Precision::F32), seed)?;
    }
    Ok(())
}

fn check_kernel(model: &Arc<Model>, batch: usize, cfg: SessionConfig, seed: u64) -> Result<(), TestCaseError> {
    let model = Arc::clone(model);
    let n = model.window_len();
    let k = model.num_classes();
    let has_softmax = matches!(model.spec().layers.last(), Some(Layer::Softmax));
    let input = reference::input(n * batch, seed);
    let mut out = vec![0.0f32; k * batch];
    let mut session = Session::try_new(Arc::clone(&model), cfg).unwrap();
    assert_eq!((session.config().kernel, session.config().precision), (cfg.kernel, cfg.precision));
    session.run(&input, batch, &mut out).unwrap();
    for b in 0..batch {
        let (logits, probs) = reference::forward(&model, &input[b * n..(b + 1) * n]);
        let got = &out[b * k..(b + 1) * k];
        for (g, p) in got.iter().zip(&probs) {
            prop_assert!((*g as f64 - p).abs() <= 1e-5, "{cfg:?} window {b}: prob {g} vs reference {p}");
        }
        if has_softmax {
            // Logits are recovered up to a constant: compare log-prob differences to class 0.
            let scale = logits.iter().map(|v| v.abs()).fold(1e-3, f64::max);
            for j in 1..k {
                let g = (got[j] as f64).ln() - (got[0] as f64).ln();
                let r = logits[j] - logits[0];
                if got[j] > 1e-30 && got[0] > 1e-30 {
                    prop_assert!((g - r).abs() <= 1e-4 * scale, "{cfg:?} window {b} class {j}: logit diff {g} vs {r} (scale {scale})");
                }
            }
        } else {
            let scale = logits.iter().map(|v| v.abs()).fold(1e-3, f64::max);
            for (g, r) in got.iter().zip(&logits) {
                prop_assert!((*g as f64 - r).abs() <= 1e-4 * scale, "{cfg:?} window {b}: output {g} vs {r}");
            }
        }
    }
    Ok(())
}

#[test]
fn table1_matches_reference_batch1_and_batch2_two_threads() {
    let model = Model::random(ModelSpec::table1(), 42).unwrap();
    check(model.clone(), 1, 1, 1).unwrap();
    check(model, 2, 2, 2).unwrap();
}

/// The bf16 precision (or, `cfg.precision` Int8, the int8 one) against the float64 reference of
/// the exact model, within the derived bounds of `reference::forward_bf16_bound` (or
/// `forward_int8_bound`): the rigorous worst case (probabilities and logit differences), and
/// logit differences within 6 of the propagated standard deviations. Returns the largest error
/// / (6 sigma) ratio seen.
fn check_bf16(model: &Arc<Model>, batch: usize, cfg: SessionConfig, seed: u64) -> Result<f64, TestCaseError> {
    check_bf16_on(model, &reference::input(model.window_len() * batch, seed), batch, cfg)
}

/// [`check_bf16`] on the given windows.
fn check_bf16_on(model: &Arc<Model>, input: &[f32], batch: usize, cfg: SessionConfig) -> Result<f64, TestCaseError> {
    let n = model.window_len();
    let k = model.num_classes();
    let has_softmax = matches!(model.spec().layers.last(), Some(Layer::Softmax));
    let mut out = vec![0.0f32; k * batch];
    let mut session = Session::try_new(Arc::clone(model), cfg).unwrap();
    let int8 = cfg.precision == Precision::Int8;
    assert_eq!((session.config().kernel, session.config().precision), (cfg.kernel, if int8 { Precision::Int8 } else { Precision::Bf16 }));
    // The layers the engine quantizes are the ones the reference quantizes (and some are).
    let expected: Vec<usize> = if int8 { reference::int8_layers(model).iter().enumerate().filter(|(_, q)| **q).map(|(i, _)| i).collect() } else { Vec::new() };
    prop_assert_eq!(session.int8_layers(), expected.clone());
    prop_assert!(!int8 || !expected.is_empty(), "{cfg:?}: no layer of this model is int8");
    session.run(input, batch, &mut out).unwrap();
    let mut worst = 0.0f64;
    for b in 0..batch {
        let window = &input[b * n..(b + 1) * n];
        let (logits, probs, logit_err, prob_err, sigma) = if int8 { reference::forward_int8_bound(model, window) } else { reference::forward_bf16_bound(model, window) };
        let got = &out[b * k..(b + 1) * k];
        for ((g, p), e) in got.iter().zip(&probs).zip(&prob_err) {
            // f32 output rounding and softmax arithmetic on top of the bound.
            let bound = e + 2e-6 * p.abs().max(1e-3) + 1e-30;
            let d = (*g as f64 - p).abs();
            prop_assert!(d <= bound, "{cfg:?} window {b}: output {g} vs reference {p}, bound {bound}");
        }
        if has_softmax {
            let l = logit_err.iter().cloned().fold(0.0, f64::max);
            for j in 1..k {
                if got[j] > 1e-30 && got[0] > 1e-30 {
                    let g = (got[j] as f64).ln() - (got[0] as f64).ln();
                    let r = logits[j] - logits[0];
                    let bound = 2.0 * l + 1e-5 * (1.0 + r.abs());
                    prop_assert!((g - r).abs() <= bound, "{cfg:?} window {b} class {j}: logit diff {g} vs {r}, bound {bound}");
                    // f32 softmax / log round trip: a few ulps of the logit scale.
                    let six = 6.0 * (sigma[j] * sigma[j] + sigma[0] * sigma[0]).sqrt() + 1e-5 * (1.0 + r.abs());
                    worst = worst.max((g - r).abs() / six);
                    prop_assert!((g - r).abs() <= six, "{cfg:?} window {b} class {j}: logit diff {g} vs {r}, 6 sigma {six}");
                }
            }
        }
    }
    Ok(worst)
}

/// Table I with He-uniform weights (limit sqrt(6 / fan_in)) and small biases: activations keep
/// their scale through the six ReLU convolutions, as in a trained model.
fn he_table1(seed: u64) -> Model {
    let spec = ModelSpec::table1();
    let plan = spec.plan().unwrap();
    let mut tensors = std::collections::HashMap::new();
    for (i, p) in plan.iter().enumerate() {
        let (shape, fan_in, n) = match p {
            LayerPlan::Conv(c) => (c.weight_shape().to_vec(), c.kernel * c.in_channels, c.filters),
            LayerPlan::Dense(d) => (vec![d.inputs, d.units], d.inputs, d.units),
            _ => continue,
        };
        let len: usize = shape.iter().product();
        let limit = (6.0 / fan_in as f64).sqrt() as f32;
        let w: Vec<f32> = reference::input(len, seed ^ (i as u64 * 7919)).iter().map(|v| v * limit).collect();
        let b: Vec<f32> = reference::input(n, seed ^ (i as u64 * 104729)).iter().map(|v| v * 0.01).collect();
        tensors.insert(weight_name(i), (shape, w));
        tensors.insert(bias_name(i), (vec![n], b));
    }
    Model::from_tensors(spec, |name| tensors.get(name).map(|(s, d)| TensorRef { shape: s, data: d })).unwrap()
}

#[test]
fn table1_every_f32_kernel_within_reference_bounds_1_and_2_threads() {
    let model = Arc::new(Model::random(ModelSpec::table1(), 42).unwrap());
    let he = Arc::new(he_table1(11));
    for kernel in f32_kernels() {
        for threads in [1, 2] {
            for m in [&model, &he] {
                check_kernel(m, 2, config(threads, 2, kernel, Precision::F32), 5).unwrap();
            }
        }
    }
}

#[test]
fn table1_f32_kernels_give_the_same_bits_on_1_and_2_threads() {
    let model = Arc::new(he_table1(3));
    let input = reference::input(model.window_len(), 21);
    for kernel in f32_kernels().into_iter().chain(bf16_only_kernels()).chain(int8_kernels()) {
        let precision = if kernel.computes(Precision::F32) {
            Precision::F32
        } else if kernel.computes(Precision::Bf16) {
            Precision::Bf16
        } else {
            Precision::Int8
        };
        let mut outs = Vec::new();
        for threads in [1, 2] {
            let mut out = [0.0f32; 15];
            Session::try_new(Arc::clone(&model), config(threads, 1, kernel, precision)).unwrap().run_one(&input, &mut out).unwrap();
            outs.push(out);
        }
        assert_eq!(outs[0], outs[1], "{kernel}: 1 vs 2 threads");
    }
}

/// The AVX2 kernel computes the AVX-512F kernel's FMA chains in the same order on the same
/// panels: the same bits, f32 and bf16 (where a CPU runs both).
#[test]
fn avx2_and_avx512_kernels_give_the_same_bits() {
    if !(Kernel::Avx2F32.is_supported() && Kernel::Avx512F32.is_supported()) {
        return;
    }
    let model = Arc::new(he_table1(4));
    let input = reference::input(model.window_len() * 2, 8);
    for precision in [Precision::F32, Precision::Bf16] {
        let run = |kernel| {
            let mut out = [0.0f32; 30];
            Session::try_new(Arc::clone(&model), config(2, 2, kernel, precision)).unwrap().run(&input, 2, &mut out).unwrap();
            out
        };
        assert_eq!(run(Kernel::Avx2F32), run(Kernel::Avx512F32), "{precision:?}");
    }
}

#[test]
fn table1_bf16_within_derived_bound_every_kernel() {
    let he = Arc::new(he_table1(7));
    let glorot = Arc::new(Model::random(ModelSpec::table1(), 42).unwrap());
    for kernel in bf16_kernels() {
        for threads in [1, 2] {
            for (name, m) in [("he", &he), ("glorot", &glorot)] {
                let worst = check_bf16(m, 2, config(threads, 2, kernel, Precision::Bf16), 13).unwrap();
                println!("bf16 {kernel} {threads} thread(s) {name}: largest logit error / (6 sigma) {worst:.3}");
            }
        }
    }
}

#[test]
fn table1_int8_within_derived_bound() {
    let he = Arc::new(he_table1(7));
    let glorot = Arc::new(Model::random(ModelSpec::table1(), 42).unwrap());
    // Table I quantizes conv2 only (the rule in the crate docs).
    let quantized: Vec<usize> = (0..he.plan().len()).filter(|&i| reference::int8_layers(&he)[i]).collect();
    assert_eq!(quantized, [1]);
    if int8_kernels().is_empty() {
        println!("skipped: this CPU has neither AVX512_VNNI nor AVX2");
    }
    for kernel in int8_kernels() {
        for threads in [1, 2] {
            for (name, m) in [("he", &he), ("glorot", &glorot)] {
                let worst = check_bf16(m, 2, config(threads, 2, kernel, Precision::Int8), 13).unwrap();
                println!("int8 {kernel} {threads} thread(s) {name}: largest logit error / (6 sigma) {worst:.3}");
            }
        }
    }
}

/// The int8 kernel's edge cases: K not a multiple of 4 (315 = 7 x 45) and a multiple (350 =
/// 7 x 50), patch rows an odd number of bytes apart (stride 1 x 45 channels) and a multiple of 4
/// (stride 2 x 50), a last patch row that ends at the end of its window's buffer (valid padding,
/// stride 1: the K-padding reads land in the slack), filters that fill no whole 16-filter block
/// (50: 16 + 16 + 16 + 2) and an odd block count (40), two int8 layers in a row; batch 1 and 3 on 1 and 2 threads, the
/// batch of 3 holding a window of zeros and one 100 times larger than the first (one scale
/// per window).
#[test]
fn int8_odd_shapes_within_derived_bound() {
    let conv = |filters, kernel, stride, padding| Layer::Conv1d { filters, kernel, stride, padding, activation: Activation::Relu };
    // With stride 1 the third layer has 45 output rows and is quantized too: two int8 layers in
    // a row (the first one's output goes to the second unrounded).
    for (filters1, filters2, stride2, quantized) in [(50, 40, 2, vec![1]), (45, 50, 1, vec![1, 2])] {
        let spec = ModelSpec {
            input: InputShape { time: 96, channels: 7 },
            sample_rate_hz: 200.0,
            units: "mV".into(),
            class_names: (0..5).map(|i| format!("c{i}")).collect(),
            layers: vec![
                conv(filters1, 37, 1, Padding::Same),
                conv(filters2, 7, stride2, Padding::Valid),
                conv(24, 5, 2, Padding::Same),
                Layer::Flatten,
                Layer::Dense { units: 5, activation: Activation::None },
                Layer::Softmax,
            ],
        };
        let model = Arc::new(Model::random(spec, 9).unwrap());
        let q: Vec<usize> = (0..model.plan().len()).filter(|&i| reference::int8_layers(&model)[i]).collect();
        assert_eq!(q, quantized);
        let n = model.window_len();
        let one = reference::input(n, 17);
        let three: Vec<f32> = one.iter().copied().chain(std::iter::repeat_n(0.0, n)).chain(one.iter().map(|v| v * 100.0)).collect();
        if int8_kernels().is_empty() {
            println!("skipped: this CPU has neither AVX512_VNNI nor AVX2");
        }
        for kernel in int8_kernels() {
            for threads in [1, 2] {
                check_bf16_on(&model, &one, 1, config(threads, 1, kernel, Precision::Int8)).unwrap();
                check_bf16_on(&model, &three, 3, config(threads, 3, kernel, Precision::Int8)).unwrap();
            }
        }
    }
}

/// The AVX2 int8 kernel quantizes as the VNNI one does and sums the same integers exactly, and
/// its other layers are the AVX2 kernel's FMA chains, the AVX-512F kernel's: the same bits, on
/// Table I and on odd shapes (partial blocks, two int8 layers in a row, a window of zeros and one
/// 100 times larger in one batch), 1 and 2 threads (where a CPU runs both).
#[test]
fn avx2int8_and_avx512vnni_give_the_same_bits() {
    if !(Kernel::Avx2Int8.is_supported() && Kernel::Avx512Vnni.is_supported()) {
        println!("skipped: this CPU does not run both int8 kernels");
        return;
    }
    let conv = |filters, kernel, stride, padding| Layer::Conv1d { filters, kernel, stride, padding, activation: Activation::Relu };
    let odd = ModelSpec {
        input: InputShape { time: 96, channels: 7 },
        sample_rate_hz: 200.0,
        units: "mV".into(),
        class_names: (0..5).map(|i| format!("c{i}")).collect(),
        layers: vec![
            conv(45, 37, 1, Padding::Same),
            conv(50, 7, 1, Padding::Valid),
            conv(24, 5, 2, Padding::Same),
            Layer::Flatten,
            Layer::Dense { units: 5, activation: Activation::None },
            Layer::Softmax,
        ],
    };
    for model in [Arc::new(he_table1(5)), Arc::new(Model::random(odd, 4).unwrap())] {
        let n = model.window_len();
        let one = reference::input(n, 23);
        let input: Vec<f32> = one.iter().copied().chain(std::iter::repeat_n(0.0, n)).chain(one.iter().map(|v| v * 100.0)).collect();
        let classes = model.spec().class_names.len();
        for threads in [1, 2] {
            let run = |kernel| {
                let mut out = vec![0.0f32; 3 * classes];
                let mut s = Session::try_new(Arc::clone(&model), config(threads, 3, kernel, Precision::Int8)).unwrap();
                assert!(!s.int8_layers().is_empty());
                s.run(&input, 3, &mut out).unwrap();
                out
            };
            assert_eq!(run(Kernel::Avx2Int8), run(Kernel::Avx512Vnni), "{threads} thread(s)");
        }
    }
}

#[test]
fn bf16_kernels_match_emulated_bf16_closely() {
    // Same rounded operands, only the f32 summation order differs (AMX tiles, vdpbf16ps pairs,
    // the emulation's FMA chain); a sum on either side of a bf16 rounding boundary then differs
    // by one bf16 ulp (2^-8 relative) in the next layer's input, so the outputs agree to about a
    // percent, far inside the derived bound.
    let model = Arc::new(he_table1(5));
    let input = reference::input(model.window_len(), 3);
    let run = |kernel| {
        let mut out = [0.0f32; 15];
        Session::try_new(Arc::clone(&model), config(1, 1, kernel, Precision::Bf16)).unwrap().run_one(&input, &mut out).unwrap();
        out
    };
    let emulated = run(Kernel::Faer);
    for kernel in bf16_only_kernels() {
        for (a, b) in run(kernel).iter().zip(&emulated) {
            assert!((a - b).abs() <= 1e-2 * a.abs().max(b.abs()).max(1e-3), "{kernel} {a} vs emulated {b}");
        }
    }
}

#[test]
fn kernels_resolve_and_refuse() {
    let model = Arc::new(Model::random(ModelSpec::table1(), 1).unwrap());
    // AMX and AVX512_BF16 compute bf16 only.
    for kernel in [Kernel::AmxBf16, Kernel::Avx512Bf16] {
        let e = Session::try_new(Arc::clone(&model), config(1, 1, kernel, Precision::F32)).unwrap_err();
        assert!(matches!(e, emg_cnn::SessionError::Kernel { .. }), "{e}");
    }
    // Session::new falls back to a kernel that runs.
    let s = Session::new(Arc::clone(&model), config(1, 1, Kernel::AmxBf16, Precision::F32));
    assert_eq!(s.config().precision, Precision::F32);
    assert_ne!(s.config().kernel, Kernel::AmxBf16);
    // Defaults: f32, a resolved kernel.
    let s = Session::new(Arc::clone(&model), SessionConfig::default());
    assert_eq!(s.config().precision, Precision::F32);
    assert_ne!(s.config().kernel, Kernel::Auto);
    // Precision::Auto is bf16 exactly where an AVX-512 kernel runs (AMX, AVX512_BF16, or
    // AVX-512F with bf16 weights); f32 on faer; on AMX where it runs.
    let s = Session::new(Arc::clone(&model), config(1, 1, Kernel::Auto, Precision::Auto));
    let amx = Kernel::AmxBf16.is_supported();
    let bf16_cpu = amx || Kernel::Avx512Bf16.is_supported() || Kernel::Avx512F32.is_supported();
    assert_eq!(s.config().precision, if bf16_cpu { Precision::Bf16 } else { Precision::F32 });
    // Which kernel `Auto` takes (unless EMG_CNN_KERNEL steers it, as when the suite is run
    // with a forced path).
    let steered = std::env::var(emg_cnn::KERNEL_ENV).is_ok();
    if amx && !steered {
        assert_eq!(s.config().kernel, Kernel::AmxBf16);
    }
    // bf16 without AMX runs on the AVX-512F kernel (bf16 weights) where present; AVX512_BF16
    // only when named.
    if Kernel::Avx512F32.is_supported() && !amx && !steered {
        let s = Session::new(Arc::clone(&model), config(1, 1, Kernel::Auto, Precision::Bf16));
        assert_eq!(s.config().kernel, Kernel::Avx512F32);
    }
    if !amx {
        assert!(Session::try_new(Arc::clone(&model), config(1, 1, Kernel::AmxBf16, Precision::Bf16)).is_err());
    }
    // Without AVX-512, AVX2 + FMA runs both f32 and bf16 (bf16 weights widened in registers),
    // and Precision::Auto stays f32 there (bf16 weights are not faster on it: DESIGN.md).
    if Kernel::Avx2F32.is_supported() && !Kernel::Avx512F32.is_supported() && !steered {
        for precision in [Precision::F32, Precision::Bf16, Precision::Auto] {
            let s = Session::new(Arc::clone(&model), config(1, 1, Kernel::Auto, precision));
            assert_eq!(s.config().kernel, Kernel::Avx2F32, "{precision:?}");
        }
    }
    if !Kernel::Avx2F32.is_supported() {
        let e = Session::try_new(Arc::clone(&model), config(1, 1, Kernel::Avx2F32, Precision::F32)).unwrap_err();
        assert!(matches!(e, emg_cnn::SessionError::Kernel { .. }), "{e}");
    }
    assert_eq!("avx2".parse::<Kernel>(), Ok(Kernel::Avx2F32));
    assert_eq!(Kernel::Avx2F32.to_string(), "avx2");
    assert!(Kernel::Avx2F32.computes(Precision::F32) && Kernel::Avx2F32.computes(Precision::Bf16));
    assert_eq!("avx512".parse::<Kernel>(), Ok(Kernel::Avx512F32));
    assert_eq!("avx512bf16".parse::<Kernel>(), Ok(Kernel::Avx512Bf16));
    assert_eq!(Kernel::Avx512Bf16.to_string().parse::<Kernel>(), Ok(Kernel::Avx512Bf16));
    assert_eq!("bf16".parse::<Precision>(), Ok(Precision::Bf16));
    // Int8 runs on the avx512vnni kernel or, without AVX512_VNNI, avx2int8: chosen by name or
    // by Auto, and never by Precision::Auto; where neither runs it is refused, naming why.
    assert_eq!("int8".parse::<Precision>(), Ok(Precision::Int8));
    assert_eq!("avx512vnni".parse::<Kernel>(), Ok(Kernel::Avx512Vnni));
    assert_eq!(Kernel::Avx512Vnni.to_string(), "avx512vnni");
    assert_eq!("avx2int8".parse::<Kernel>(), Ok(Kernel::Avx2Int8));
    assert_eq!(Kernel::Avx2Int8.to_string(), "avx2int8");
    for kernel in [Kernel::Faer, Kernel::Avx2F32, Kernel::Avx512F32, Kernel::Avx512Bf16, Kernel::AmxBf16] {
        assert!(!kernel.computes(Precision::Int8), "{kernel}");
    }
    for kernel in [Kernel::Avx512Vnni, Kernel::Avx2Int8] {
        assert!(!kernel.computes(Precision::F32) && !kernel.computes(Precision::Bf16), "{kernel}");
    }
    let e = Session::try_new(Arc::clone(&model), config(1, 1, Kernel::Faer, Precision::Int8)).unwrap_err();
    assert!(e.to_string().contains("avx512vnni and avx2int8"), "{e}");
    let auto_int8 = Session::try_new(Arc::clone(&model), config(1, 1, Kernel::Auto, Precision::Int8));
    let int8_here = [Kernel::Avx512Vnni, Kernel::Avx2Int8].into_iter().find(|k| k.is_supported());
    for kernel in [Kernel::Avx512Vnni, Kernel::Avx2Int8].into_iter().filter(|k| k.is_supported()) {
        let s = Session::try_new(Arc::clone(&model), config(1, 1, kernel, Precision::Auto)).unwrap();
        assert_eq!(s.config().precision, Precision::Int8);
        let e = Session::try_new(Arc::clone(&model), config(1, 1, kernel, Precision::F32)).unwrap_err();
        assert!(e.to_string().contains("int8 only"), "{e}");
    }
    match int8_here {
        Some(kernel) => {
            let s = auto_int8.unwrap();
            assert_eq!((s.config().kernel, s.config().precision), (kernel, Precision::Int8));
            // The infallible constructor, asked for int8 on a kernel that does not compute it,
            // keeps int8 on the kernel `Auto` picks.
            let s = Session::new(Arc::clone(&model), config(1, 1, Kernel::AmxBf16, Precision::Int8));
            assert_eq!((s.config().kernel, s.config().precision), (kernel, Precision::Int8));
        }
        None => {
            let e = auto_int8.unwrap_err();
            assert!(e.to_string().contains("AVX512_VNNI") && e.to_string().contains("AVX2"), "{e}");
            // The infallible constructor falls back to bf16 (the nearest precision).
            let s = Session::new(Arc::clone(&model), config(1, 1, Kernel::Auto, Precision::Int8));
            assert_eq!(s.config().precision, Precision::Bf16);
        }
    }
}

#[test]
fn table1_batch_equals_single_windows() {
    let model = Arc::new(Model::random(ModelSpec::table1(), 3).unwrap());
    let n = model.window_len();
    let input = reference::input(n * 4, 9);
    let mut batched = vec![0.0f32; 15 * 4];
    Session::new(Arc::clone(&model), SessionConfig { threads: 1, max_batch: 4, ..Default::default() }).run(&input, 4, &mut batched).unwrap();
    let mut one = Session::new(model, SessionConfig::default());
    for b in 0..4 {
        let mut out = [0.0f32; 15];
        one.run_one(&input[b * n..(b + 1) * n], &mut out).unwrap();
        for (a, c) in out.iter().zip(&batched[b * 15..(b + 1) * 15]) {
            assert!((a - c).abs() <= 1e-6, "window {b}: single {a} vs batched {c}");
        }
    }
}

fn arb_conv() -> impl Strategy<Value = Layer> {
    (1usize..12, 1usize..9, 1usize..4, prop::bool::ANY, prop::bool::ANY).prop_map(|(filters, kernel, stride, same, relu)| Layer::Conv1d {
        filters,
        kernel,
        stride,
        padding: if same { Padding::Same } else { Padding::Valid },
        activation: if relu { Activation::Relu } else { Activation::None },
    })
}

prop_compose! {
    fn arb_spec()(time in 1usize..40, channels in 1usize..6, convs in prop::collection::vec(arb_conv(), 0..4),
                  hidden in prop::option::of(1usize..20), classes in 1usize..7, softmax in prop::bool::ANY,
                  relu_hidden in prop::bool::ANY)
        -> ModelSpec {
        let mut layers = convs;
        layers.push(Layer::Flatten);
        layers.push(Layer::Dropout);
        if let Some(h) = hidden {
            layers.push(Layer::Dense { units: h, activation: if relu_hidden { Activation::Relu } else { Activation::None } });
        }
        layers.push(Layer::Dense { units: classes, activation: Activation::None });
        if softmax {
            layers.push(Layer::Softmax);
        }
        ModelSpec {
            input: InputShape { time, channels },
            sample_rate_hz: 200.0,
            units: "mV".into(),
            class_names: (0..classes).map(|i| format!("c{i}")).collect(),
            layers,
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, ..ProptestConfig::default() })]

    /// Random stacks: kernels, strides, both paddings, odd lengths (asymmetric `same` padding),
    /// batch 1..4 and 1 or 2 threads. Stacks whose `valid` convolutions do not fit are skipped.
    #[test]
    fn random_architectures_match_reference(spec in arb_spec(), seed in 0u64..1000, batch in 1usize..4, threads in 1usize..3) {
        prop_assume!(spec.plan().is_ok());
        let model = Model::random(spec, seed).unwrap();
        check(model, batch, threads, seed ^ 0xabc)?;
    }

    /// The same random stacks at bf16 precision on every kernel, within the derived bound.
    #[test]
    fn random_architectures_bf16_within_derived_bound(spec in arb_spec(), seed in 0u64..1000, batch in 1usize..4, threads in 1usize..3) {
        prop_assume!(spec.plan().is_ok());
        let model = Arc::new(Model::random(spec, seed).unwrap());
        for kernel in bf16_kernels() {
            check_bf16(&model, batch, config(threads, batch, kernel, Precision::Bf16), seed ^ 0x5eed)?;
        }
    }
}

/// Shapes the random stacks and Table I never reach, where the packed kernels have their edge
/// cases: an odd K spanning several 128-deep K blocks (259 = 7 channels x 37), patch rows an odd
/// number of values apart (stride 1 x 7 channels), filters that fill neither a 32-filter panel nor
/// a 16-filter block (50: panels 32 + 18, blocks 16 + 16 + 16 + 2; 40: three blocks, an odd
/// count, so the two-block micro-kernel ends on a single block), and a strided second layer. Every
/// kernel, f32 and bf16, 1 and 2 threads, batch 1 and 3.
#[test]
fn wide_odd_shapes_match_reference_on_every_kernel() {
    let conv = |filters, kernel, stride, padding| Layer::Conv1d { filters, kernel, stride, padding, activation: Activation::Relu };
    for (filters1, filters2) in [(50, 40), (40, 50)] {
        let spec = ModelSpec {
            input: InputShape { time: 64, channels: 7 },
            sample_rate_hz: 200.0,
            units: "mV".into(),
            class_names: (0..5).map(|i| format!("c{i}")).collect(),
            layers: vec![conv(filters1, 37, 1, Padding::Same), conv(filters2, 7, 3, Padding::Valid), Layer::Flatten, Layer::Dense { units: 5, activation: Activation::None }, Layer::Softmax],
        };
        let model = Arc::new(Model::random(spec, 9).unwrap());
        for threads in [1, 2] {
            for batch in [1, 3] {
                for kernel in f32_kernels() {
                    check_kernel(&model, batch, config(threads, batch, kernel, Precision::F32), 17).unwrap();
                }
                for kernel in bf16_kernels() {
                    check_bf16(&model, batch, config(threads, batch, kernel, Precision::Bf16), 17).unwrap();
                }
            }
        }
    }
}
