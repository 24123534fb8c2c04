//! A slow, obvious float64 forward pass, written from the layer definitions and nothing else,
//! shared by the numerics tests. Returns (logits before softmax, output).

#![allow(dead_code)]

use emg_cnn::{bias_name, weight_name, Activation, LayerPlan, Model};

pub fn forward(model: &Model, window: &[f32]) -> (Vec<f64>, Vec<f64>) {
    let spec = model.spec();
    let (mut t, mut c) = (spec.input.time, spec.input.channels);
    // x[t][c] as a flat vec, row-major.
    let mut x: Vec<f64> = window.iter().map(|&v| v as f64).collect();
    let mut logits = Vec::new();
    for (i, p) in model.plan().iter().enumerate() {
        match p {
            LayerPlan::Conv(cv) => {
                let w = model.tensor(&weight_name(i)).unwrap(); // [k, in, out]
                let b = model.tensor(&bias_name(i)).unwrap();
                let mut y = vec![0.0f64; cv.out_time * cv.filters];
                for o in 0..cv.out_time {
                    let yo = &mut y[o * cv.filters..(o + 1) * cv.filters];
                    for (f, v) in yo.iter_mut().enumerate() {
                        *v = b[f] as f64;
                    }
                    for k in 0..cv.kernel {
                        // Input position in unpadded coordinates; outside it is zero padding.
                        let pos = (o * cv.stride + k) as isize - cv.pad_left as isize;
                        if pos < 0 || pos >= t as isize {
                            continue;
                        }
                        for ci in 0..c {
                            let xv = x[pos as usize * c + ci];
                            let row = &w[(k * cv.in_channels + ci) * cv.filters..][..cv.filters];
                            for (v, wv) in yo.iter_mut().zip(row) {
                                *v += xv * *wv as f64;
                            }
                        }
                    }
                    for v in yo.iter_mut() {
                        *v = act(*v, cv.activation);
                    }
                }
                x = y;
                t = cv.out_time;
                c = cv.filters;
            }
            LayerPlan::Flatten { len } => {
                c = *len;
                t = 1;
            }
            LayerPlan::Dense(d) => {
                let w = model.tensor(&weight_name(i)).unwrap(); // [in, out]
                let b = model.tensor(&bias_name(i)).unwrap();
                let mut y = vec![0.0f64; d.units];
                for (u, yu) in y.iter_mut().enumerate() {
                    let mut acc = b[u] as f64;
                    for j in 0..d.inputs {
                        acc += x[j] * w[j * d.units + u] as f64;
                    }
                    *yu = act(acc, d.activation);
                }
                x = y;
                t = 1;
                c = d.units;
            }
            LayerPlan::Identity => {}
            LayerPlan::Softmax => {
                logits = x.clone();
                let m = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let e: Vec<f64> = x.iter().map(|v| (v - m).exp()).collect();
                let s: f64 = e.iter().sum();
                x = e.into_iter().map(|v| v / s).collect();
            }
        }
    }
    if logits.is_empty() {
        logits = x.clone();
    }
    (logits, x)
}

fn act(v: f64, a: Activation) -> f64 {
    match a {
        Activation::Relu => v.max(0.0),
        Activation::None => v,
    }
}

/// Deterministic pseudo-random input in [-1, 1] (about the mV range of raw surface EMG).
pub fn input(n: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            ((s >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32
        })
        .collect()
}
