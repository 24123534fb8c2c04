//! The engine against the float64 reference: Table I and random small architectures.

mod reference;

use std::sync::Arc;

use emg_cnn::{Activation, InputShape, Layer, Model, ModelSpec, Padding, Session, SessionConfig};
use proptest::prelude::*;

/// Compares the engine's probabilities and the logits implied by them with the reference.
fn check(model: Model, batch: usize, threads: usize, seed: u64) -> Result<(), TestCaseError> {
    let model = Arc::new(model);
    let n = model.window_len();
    let k = model.num_classes();
    let has_softmax = matches!(model.spec().layers.last(), Some(Layer::Softmax));
    let input = reference::input(n * batch, seed);
    let mut out = vec![0.0f32; k * batch];
    let mut session = Session::new(Arc::clone(&model), SessionConfig { threads, max_batch: batch });
    session.run(&input, batch, &mut out).unwrap();
    for b in 0..batch {
        let (logits, probs) = reference::forward(&model, &input[b * n..(b + 1) * n]);
        let got = &out[b * k..(b + 1) * k];
        for (g, p) in got.iter().zip(&probs) {
            prop_assert!((*g as f64 - p).abs() <= 1e-5, "window {b}: prob {g} vs reference {p}");
        }
        if has_softmax {
            // Logits are recovered up to a constant: compare log-prob differences to class 0.
            let scale = logits.iter().map(|v| v.abs()).fold(1e-3, f64::max);
            for j in 1..k {
                let g = (got[j] as f64).ln() - (got[0] as f64).ln();
                let r = logits[j] - logits[0];
                if got[j] > 1e-30 && got[0] > 1e-30 {
                    prop_assert!((g - r).abs() <= 1e-4 * scale, "window {b} class {j}: logit diff {g} vs {r} (scale {scale})");
                }
            }
        } else {
            let scale = logits.iter().map(|v| v.abs()).fold(1e-3, f64::max);
            for (g, r) in got.iter().zip(&logits) {
                prop_assert!((*g as f64 - r).abs() <= 1e-4 * scale, "window {b}: output {g} vs {r}");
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

#[test]
fn table1_batch_equals_single_windows() {
    let model = Arc::new(Model::random(ModelSpec::table1(), 3).unwrap());
    let n = model.window_len();
    let input = reference::input(n * 4, 9);
    let mut batched = vec![0.0f32; 15 * 4];
    Session::new(Arc::clone(&model), SessionConfig { threads: 1, max_batch: 4 }).run(&input, 4, &mut batched).unwrap();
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
    (1usize..12, 1usize..9, 1usize..4, prop::bool::ANY, prop::bool::ANY).prop_map(|(filters, kernel, stride, same, relu)| {
        Layer::Conv1d {
            filters,
            kernel,
            stride,
            padding: if same { Padding::Same } else { Padding::Valid },
            activation: if relu { Activation::Relu } else { Activation::None },
        }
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
}
