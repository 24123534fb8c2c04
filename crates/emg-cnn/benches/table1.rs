//! `cargo bench -p emg-cnn`: Table I per-window latency (median and p99) and GFLOP/s at batch 1
//! and 16, on 1 and 2 threads, for every kernel / precision this machine runs, side by side in
//! one run; where the time goes per layer at batch 1; and a cold-cache figure (a 256 MiB buffer
//! swept between windows). A plain binary printing medians (machines here are shared and
//! noisy: compare rows of one run, not runs). `EMG_BENCH_ITERS` sets the batch-1 iterations.

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use emg_cnn::{Kernel, Model, ModelSpec, Precision, Session, SessionConfig};

fn pct(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[(((v.len() as f64) * q).ceil() as usize).clamp(1, v.len()) - 1]
}

fn paths() -> Vec<(Kernel, Precision)> {
    let mut p = Vec::new();
    for k in Kernel::available() {
        if k.computes(Precision::F32) {
            p.push((k, Precision::F32));
        }
    }
    for k in Kernel::available() {
        p.push((k, Precision::Bf16));
    }
    p
}

fn main() {
    let spec = ModelSpec::table1();
    let flops = spec.flops().unwrap_or(0) as f64;
    let model = Arc::new(Model::random(spec, 1).unwrap_or_else(|e| panic!("{e}")));
    let n = model.window_len();
    let iters1: usize = std::env::var("EMG_BENCH_ITERS").ok().and_then(|v| v.parse().ok()).unwrap_or(200);
    println!("Table I, {:.4} GFLOP per window; kernels here: {:?}", flops / 1e9, Kernel::available());
    println!(
        "{:>7} {:>5} {:>7} {:>5} {:>10} {:>10} {:>9}",
        "kernel", "prec", "threads", "batch", "median ms", "p99 ms", "GFLOP/s"
    );
    for threads in [1usize, 2] {
        for batch in [1usize, 16] {
            for (kernel, precision) in paths() {
                let cfg = SessionConfig { threads, max_batch: batch, kernel, precision };
                let mut s = Session::try_new(Arc::clone(&model), cfg).unwrap_or_else(|e| panic!("{e}"));
                let input: Vec<f32> = (0..n * batch).map(|i| ((i * 7919) % 2003) as f32 / 2003.0 - 0.5).collect();
                let mut out = vec![0.0f32; 15 * batch];
                let iters = if batch == 1 { iters1 } else { (iters1 / 10).max(5) };
                for _ in 0..iters / 10 + 1 {
                    s.run(&input, batch, &mut out).unwrap_or_else(|e| panic!("{e}"));
                }
                let mut ms: Vec<f64> = (0..iters)
                    .map(|_| {
                        let t = Instant::now();
                        s.run(&input, batch, &mut out).unwrap_or_else(|e| panic!("{e}"));
                        t.elapsed().as_secs_f64() * 1e3 / batch as f64
                    })
                    .collect();
                let (m, p99) = (pct(&mut ms, 0.5), pct(&mut ms, 0.99));
                println!(
                    "{:>7} {:>5} {threads:>7} {batch:>5} {m:>10.3} {p99:>10.3} {:>9.1}",
                    kernel.to_string(),
                    format!("{precision:?}").to_lowercase(),
                    flops / (m * 1e-3) / 1e9
                );
            }
        }
    }
    // Cold cache: every window after a sweep over 256 MiB (weights and activations evicted).
    let mut sweep = vec![1u8; 256 << 20];
    println!("cold cache (256 MiB swept between windows), batch 1:");
    for threads in [1usize, 2] {
        for (kernel, precision) in paths() {
            let cfg = SessionConfig { threads, max_batch: 1, kernel, precision };
            let mut s = Session::try_new(Arc::clone(&model), cfg).unwrap_or_else(|e| panic!("{e}"));
            let input = vec![0.1f32; n];
            let mut out = vec![0.0f32; 15];
            let mut ms = Vec::new();
            for it in 0..30u8 {
                for v in sweep.iter_mut().step_by(64) {
                    *v = v.wrapping_add(it);
                }
                black_box(&sweep);
                let t = Instant::now();
                s.run(&input, 1, &mut out).unwrap_or_else(|e| panic!("{e}"));
                ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let (m, p99) = (pct(&mut ms, 0.5), pct(&mut ms, 0.99));
            println!("  {kernel:>7} {:>5} {threads} thread(s): median {m:.3} ms, p99 {p99:.3} ms", format!("{precision:?}").to_lowercase());
        }
    }
    let plan: Vec<_> = model.plan().iter().filter(|p| p.param_count() > 0).cloned().collect();
    for threads in [1usize, 2] {
        println!("per layer, batch 1, {threads} thread(s): median ms (GFLOP/s)");
        let mut rows: Vec<String> = plan.iter().enumerate().map(|(i, _)| format!("  step {i}:")).collect();
        for (kernel, precision) in paths() {
            let cfg = SessionConfig { threads, max_batch: 1, kernel, precision };
            let mut s = Session::try_new(Arc::clone(&model), cfg).unwrap_or_else(|e| panic!("{e}"));
            let input = vec![0.1f32; n];
            let mut out = vec![0.0f32; 15];
            let steps = s.num_steps();
            let mut t = vec![Duration::ZERO; steps];
            let mut per_step: Vec<Vec<f64>> = vec![Vec::new(); steps];
            for _ in 0..iters1.max(10) / 2 {
                s.run_timed(&input, 1, &mut out, &mut t).unwrap_or_else(|e| panic!("{e}"));
                for (acc, d) in per_step.iter_mut().zip(&t) {
                    acc.push(d.as_secs_f64() * 1e3);
                }
            }
            for ((row, acc), p) in rows.iter_mut().zip(per_step.iter_mut()).zip(&plan) {
                let f = match p {
                    emg_cnn::LayerPlan::Conv(c) => 2.0 * (c.out_time * c.kernel * c.in_channels * c.filters) as f64,
                    emg_cnn::LayerPlan::Dense(d) => 2.0 * (d.inputs * d.units) as f64,
                    _ => 0.0,
                };
                let m = pct(acc, 0.5);
                row.push_str(&format!(
                    "  {kernel}/{}: {m:.3} ({:.0})",
                    format!("{precision:?}").to_lowercase(),
                    f / (m * 1e-3) / 1e9
                ));
            }
        }
        for r in rows {
            println!("{r}");
        }
    }
}
