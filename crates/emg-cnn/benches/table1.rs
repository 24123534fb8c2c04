//! `cargo bench -p emg-cnn`: Table I per-window latency and GFLOP/s at batch 1 and 16, on 1 and
//! 2 threads, plus where the time goes per layer at batch 1. A plain binary printing medians
//! (machines here are shared and noisy: compare rows of one run, not runs).

use std::sync::Arc;
use std::time::{Duration, Instant};

use emg_cnn::{Model, ModelSpec, Session, SessionConfig};

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // `cargo bench` passes --bench; a filter argument is accepted and ignored.
    let spec = ModelSpec::table1();
    let flops = spec.flops().unwrap_or(0) as f64;
    let model = Arc::new(Model::random(spec, 1).unwrap_or_else(|e| panic!("{e}")));
    let n = model.window_len();
    println!("Table I, f32, {:.4} GFLOP per window", flops / 1e9);
    println!("{:>7} {:>5} {:>16} {:>16} {:>9}", "threads", "batch", "median ms/call", "median ms/window", "GFLOP/s");
    for threads in [1usize, 2] {
        for batch in [1usize, 16] {
            let mut s = Session::new(Arc::clone(&model), SessionConfig { threads, max_batch: batch, ..Default::default() });
            let input: Vec<f32> = (0..n * batch).map(|i| ((i * 7919) % 2003) as f32 / 2003.0 - 0.5).collect();
            let mut out = vec![0.0f32; 15 * batch];
            let iters = if batch == 1 { 200 } else { 20 };
            for _ in 0..iters / 10 {
                s.run(&input, batch, &mut out).unwrap_or_else(|e| panic!("{e}"));
            }
            let mut ms: Vec<f64> = (0..iters)
                .map(|_| {
                    let t = Instant::now();
                    s.run(&input, batch, &mut out).unwrap_or_else(|e| panic!("{e}"));
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            let m = median(&mut ms);
            let per = m / batch as f64;
            println!("{threads:>7} {batch:>5} {m:>16.3} {per:>16.3} {:>9.1}", flops / (per * 1e-3) / 1e9);
        }
    }
    for threads in [1usize, 2] {
        let mut s = Session::new(Arc::clone(&model), SessionConfig { threads, max_batch: 1, ..Default::default() });
        let input = vec![0.1f32; n];
        let mut out = vec![0.0f32; 15];
        let steps = s.num_steps();
        let mut t = vec![Duration::ZERO; steps];
        let mut per_step: Vec<Vec<f64>> = vec![Vec::new(); steps];
        for _ in 0..200 {
            s.run_timed(&input, 1, &mut out, &mut t).unwrap_or_else(|e| panic!("{e}"));
            for (acc, d) in per_step.iter_mut().zip(&t) {
                acc.push(d.as_secs_f64() * 1e3);
            }
        }
        let plan: Vec<_> = model.plan().iter().filter(|p| p.param_count() > 0).cloned().collect();
        println!("per layer, batch 1, {threads} thread(s): median ms (GFLOP/s)");
        for (i, (acc, p)) in per_step.iter_mut().zip(&plan).enumerate() {
            let f = match p {
                emg_cnn::LayerPlan::Conv(c) => 2.0 * (c.out_time * c.kernel * c.in_channels * c.filters) as f64,
                emg_cnn::LayerPlan::Dense(d) => 2.0 * (d.inputs * d.units) as f64,
                _ => 0.0,
            };
            let m = median(acc);
            println!("  step {i}: {m:.3} ms ({:.1} GFLOP/s)", f / (m * 1e-3) / 1e9);
        }
    }
}
