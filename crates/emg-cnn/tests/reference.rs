//! A slow, obvious float64 forward pass, written from the layer definitions and nothing else,
//! shared by the numerics tests. Returns (logits before softmax, output).

// A test fails by panicking: unwrap, expect and panic are its asserts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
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

/// bf16 unit roundoff: 8 significant bits, round to nearest.
pub const U_BF16: f64 = 1.0 / 256.0;

/// f32 accumulation of `n` terms: gamma_n = n u / (1 - n u), u = 2^-24.
fn gamma(n: usize) -> f64 {
    let nu = n as f64 * (1.0f64 / 16_777_216.0);
    nu / (1.0 - nu)
}

/// The float64 forward pass of the exact model, together with a rigorous bound on how far the
/// engine's bf16 precision can be from it (see the crate docs, "bf16 error bound"): every conv
/// input rounded to bf16 (relative error <= u = 2^-8), every conv weight rounded to bf16,
/// products exact in f32, f32 accumulation of K + 1 terms in any order (gamma_{K+2}), dense
/// layers in f32. Per activation `e` bounds |computed - exact|:
///
/// - into a conv: e' = e + u (|x| + e)
/// - conv: e_z = sum_k |w_k| ((1 + u) e'_k + u |x_k| + gamma (1 + u) (|x_k| + e'_k))
/// - dense: e_z = sum_j |w_j| (e_j + gamma (|x_j| + e_j))
/// - ReLU is 1-Lipschitz; softmax: |p' - p| <= p (exp(2 L) - 1), L the largest logit bound.
///
/// This worst case is rigorous but, over Table I's K = 16384 products, far above what
/// rounding errors do. Alongside it the same pass propagates a statistical bound: every
/// rounding error an independent zero-mean variable of variance (u |x|)^2 / 3, so variances add
/// through the linear layers (var_z = sum w^2 var_in + the f32 accumulation's
/// K (2^-24)^2 / 3 (sum |w x|)^2) and ReLU does not increase them; the tests hold logit
/// differences to 6 standard deviations.
///
/// Returns a [`Bounded`].
pub fn forward_bf16_bound(model: &Model, window: &[f32]) -> Bounded {
    forward_bound(model, window, &vec![false; model.plan().len()])
}

/// (logits, output, logit error bound, output error bound, logit standard deviation), each per
/// class.
pub type Bounded = (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

/// The layers `Precision::Int8` quantizes, by the rule of the crate docs: a convolution whose
/// input is a ReLU convolution's output and which has at least 32 output rows.
pub fn int8_layers(model: &Model) -> Vec<bool> {
    let mut relu_conv_before = false;
    model
        .plan()
        .iter()
        .map(|p| match p {
            LayerPlan::Conv(c) => {
                let q = relu_conv_before && c.out_time >= 32;
                relu_conv_before = c.activation == Activation::Relu;
                q
            }
            LayerPlan::Dense(_) => {
                relu_conv_before = false;
                false
            }
            _ => false,
        })
        .collect()
}

/// [`forward_bf16_bound`] for `Precision::Int8`: the layers of [`int8_layers`] take their input
/// quantized to u8 with one scale per window, `a = max x / 255` (|error| <= a / 2, variance
/// a^2 / 12), and their weights to int8 with one scale per filter and group of 512 K values,
/// `s = max |w| / 127` (|error| <= s / 2, variance s^2 / 12); each group's i32 sum is exact, the
/// scaling back and the f32 sum over the groups a few roundings each.
/// Every other convolution is bf16, as above.
pub fn forward_int8_bound(model: &Model, window: &[f32]) -> Bounded {
    forward_bound(model, window, &int8_layers(model))
}

fn forward_bound(model: &Model, window: &[f32], int8: &[bool]) -> Bounded {
    let u3 = U_BF16 * U_BF16 / 3.0;
    let f3 = (1.0f64 / 16_777_216.0).powi(2) / 3.0;
    let u = U_BF16;
    let spec = model.spec();
    let (mut t, mut c) = (spec.input.time, spec.input.channels);
    let mut x: Vec<f64> = window.iter().map(|&v| v as f64).collect();
    let mut e: Vec<f64> = vec![0.0; x.len()];
    let mut var: Vec<f64> = vec![0.0; x.len()];
    let mut logits = Vec::new();
    let mut logit_err = Vec::new();
    let mut logit_var = Vec::new();
    for (i, p) in model.plan().iter().enumerate() {
        match p {
            LayerPlan::Conv(cv) if int8[i] => {
                let w = model.tensor(&weight_name(i)).unwrap();
                let b = model.tensor(&bias_name(i)).unwrap();
                // The engine's scale comes from its own activations, within `e` of these.
                let top = x.iter().zip(&e).map(|(xv, ev)| xv + ev).fold(0.0f64, f64::max);
                let qa = 0.5001 * top / 255.0;
                let va = (top / 255.0).powi(2) / 12.0;
                const GROUP_K: usize = 512;
                let groups = (cv.kernel * cv.in_channels).div_ceil(GROUP_K);
                let mut sw = vec![vec![0.0f64; cv.filters]; groups];
                for (kk, row) in w.chunks_exact(cv.filters).enumerate() {
                    for (f, wv) in row.iter().enumerate() {
                        sw[kk / GROUP_K][f] = sw[kk / GROUP_K][f].max((*wv as f64).abs() / 127.0);
                    }
                }
                // f32 roundings of the scaling back: per group the i32 sum to f32 and its fused
                // multiply-add into the f32 sum, then times the window's scale plus the bias.
                let g = (2.0 * groups as f64 + 4.0) / 16_777_216.0;
                let mut y = vec![0.0f64; cv.out_time * cv.filters];
                let mut ey = vec![0.0f64; cv.out_time * cv.filters];
                let mut vy = vec![0.0f64; cv.out_time * cv.filters];
                let mut mag = vec![0.0f64; cv.filters];
                for o in 0..cv.out_time {
                    let yo = &mut y[o * cv.filters..(o + 1) * cv.filters];
                    let eo = &mut ey[o * cv.filters..(o + 1) * cv.filters];
                    let vo = &mut vy[o * cv.filters..(o + 1) * cv.filters];
                    for (f, v) in yo.iter_mut().enumerate() {
                        *v = b[f] as f64;
                        mag[f] = (b[f] as f64).abs();
                    }
                    for k in 0..cv.kernel {
                        let pos = (o * cv.stride + k) as isize - cv.pad_left as isize;
                        if pos < 0 || pos >= t as isize {
                            continue;
                        }
                        for ci in 0..c {
                            let at = pos as usize * c + ci;
                            let (xv, ev) = (x[at], e[at] + qa);
                            let kk = k * cv.in_channels + ci;
                            let row = &w[kk * cv.filters..][..cv.filters];
                            let sw = &sw[kk / GROUP_K];
                            for (f, wv) in row.iter().enumerate() {
                                let wv = *wv as f64;
                                let qw = 0.5001 * sw[f];
                                yo[f] += xv * wv;
                                eo[f] += wv.abs() * ev + qw * (xv.abs() + ev);
                                vo[f] += wv * wv * (var[at] + va) + (xv * xv + var[at]) * sw[f] * sw[f] / 12.0;
                                mag[f] += ((wv.abs() + qw) * (xv.abs() + ev)).abs();
                            }
                        }
                    }
                    for f in 0..cv.filters {
                        eo[f] += g * mag[f];
                        vo[f] += f3 * mag[f] * mag[f];
                    }
                    for v in yo.iter_mut() {
                        *v = act(*v, cv.activation);
                    }
                }
                x = y;
                e = ey;
                var = vy;
                t = cv.out_time;
                c = cv.filters;
            }
            LayerPlan::Conv(cv) => {
                let w = model.tensor(&weight_name(i)).unwrap();
                let b = model.tensor(&bias_name(i)).unwrap();
                let er: Vec<f64> = x.iter().zip(&e).map(|(xv, ev)| ev + u * (xv.abs() + ev)).collect();
                let vr: Vec<f64> = x.iter().zip(&var).map(|(xv, vv)| vv + u3 * (xv * xv + vv)).collect();
                let mut vy = vec![0.0f64; cv.out_time * cv.filters];
                let mut mag = vec![0.0f64; cv.filters];
                let g = gamma(cv.kernel * cv.in_channels + 2);
                let mut y = vec![0.0f64; cv.out_time * cv.filters];
                let mut ey = vec![0.0f64; cv.out_time * cv.filters];
                for o in 0..cv.out_time {
                    let yo = &mut y[o * cv.filters..(o + 1) * cv.filters];
                    let eo = &mut ey[o * cv.filters..(o + 1) * cv.filters];
                    let vo = &mut vy[o * cv.filters..(o + 1) * cv.filters];
                    for (f, v) in yo.iter_mut().enumerate() {
                        *v = b[f] as f64;
                        eo[f] = g * (b[f] as f64).abs();
                        mag[f] = (b[f] as f64).abs();
                    }
                    for k in 0..cv.kernel {
                        let pos = (o * cv.stride + k) as isize - cv.pad_left as isize;
                        if pos < 0 || pos >= t as isize {
                            continue;
                        }
                        for ci in 0..c {
                            let at = pos as usize * c + ci;
                            let (xv, ev) = (x[at], er[at]);
                            let coef = (1.0 + u) * ev + u * xv.abs() + g * (1.0 + u) * (xv.abs() + ev);
                            let vcoef = vr[at] * (1.0 + u) * (1.0 + u) + u3 * xv * xv;
                            let row = &w[(k * cv.in_channels + ci) * cv.filters..][..cv.filters];
                            for (f, wv) in row.iter().enumerate() {
                                let wv = *wv as f64;
                                yo[f] += xv * wv;
                                eo[f] += wv.abs() * coef;
                                vo[f] += wv * wv * vcoef;
                                mag[f] += (wv * xv).abs();
                            }
                        }
                    }
                    let kk = (cv.kernel * cv.in_channels + 1) as f64;
                    for (vv, m) in vo.iter_mut().zip(&mag) {
                        *vv += kk * f3 * m * m;
                    }
                    for v in yo.iter_mut() {
                        *v = act(*v, cv.activation);
                    }
                }
                x = y;
                e = ey;
                var = vy;
                t = cv.out_time;
                c = cv.filters;
            }
            LayerPlan::Flatten { len } => {
                c = *len;
                t = 1;
            }
            LayerPlan::Dense(d) => {
                let w = model.tensor(&weight_name(i)).unwrap();
                let b = model.tensor(&bias_name(i)).unwrap();
                let g = gamma(d.inputs + 2);
                let mut y = vec![0.0f64; d.units];
                let mut ey = vec![0.0f64; d.units];
                let mut vy = vec![0.0f64; d.units];
                for u_ in 0..d.units {
                    let mut acc = b[u_] as f64;
                    let mut err = g * (b[u_] as f64).abs();
                    let (mut vv, mut m) = (0.0f64, (b[u_] as f64).abs());
                    for j in 0..d.inputs {
                        let wv = w[j * d.units + u_] as f64;
                        acc += x[j] * wv;
                        err += wv.abs() * (e[j] + g * (x[j].abs() + e[j]));
                        vv += wv * wv * var[j];
                        m += (wv * x[j]).abs();
                    }
                    y[u_] = act(acc, d.activation);
                    ey[u_] = err;
                    vy[u_] = vv + (d.inputs + 1) as f64 * f3 * m * m;
                }
                x = y;
                e = ey;
                var = vy;
                t = 1;
                c = d.units;
            }
            LayerPlan::Identity => {}
            LayerPlan::Softmax => {
                logits = x.clone();
                logit_err = e.clone();
                logit_var = var.clone();
                let l = e.iter().cloned().fold(0.0, f64::max);
                let m = x.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
                let ex: Vec<f64> = x.iter().map(|v| (v - m).exp()).collect();
                let s: f64 = ex.iter().sum();
                x = ex.into_iter().map(|v| v / s).collect();
                e = x.iter().map(|p| p * ((2.0 * l).exp() - 1.0)).collect();
            }
        }
    }
    if logits.is_empty() {
        logits = x.clone();
        logit_err = e.clone();
        logit_var = var.clone();
    }
    (logits, x, logit_err, e, logit_var.iter().map(|v| v.sqrt()).collect())
}
