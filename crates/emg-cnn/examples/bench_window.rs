//! Times Table I (or a given model file) per window, for `bench/peers`.
//!
//! `cargo run --release -p emg-cnn --example bench_window -- [--model FILE] [--threads N]
//!  [--batch N] [--iters N] [--warmup N] [--kernel auto|faer|avx2|avx512|avx512bf16|amx|avx512vnni|avx2int8] [--precision f32|bf16|int8|auto]
//!  [--idle-ms MS [--spin-ms MS]]`
//!
//! `--idle-ms` sleeps that long between windows (not timed), as the daemon's engine thread does
//! between two 10 ms hops: what an idle core costs the next window; `--spin-ms` busy-waits the
//! last that long of it instead (the calling thread only): as long as `--idle-ms`, it tells a
//! core that slept from caches that went cold.
//!
//! Prints one line of JSON: per-window latency samples summarised as median and p99 (ms), the
//! batch, the thread count, the kernel and precision in force and the model's FLOP count.

use std::sync::Arc;
use std::time::Instant;

use emg_cnn::{Kernel, Model, ModelSpec, Precision, Session, SessionConfig};

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), String> {
    let mut model_path = None;
    let (mut threads, mut batch, mut iters, mut warmup) = (1usize, 1usize, 200usize, 20usize);
    let (mut kernel, mut precision) = (Kernel::Auto, Precision::F32);
    let (mut idle_ms, mut spin_ms) = (0.0f64, 0.0f64);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().ok_or_else(|| format!("{a} needs a value"));
        match a.as_str() {
            "--model" => model_path = Some(val()?),
            "--threads" => threads = val()?.parse().map_err(|e| format!("--threads: {e}"))?,
            "--batch" => batch = val()?.parse().map_err(|e| format!("--batch: {e}"))?,
            "--iters" => iters = val()?.parse().map_err(|e| format!("--iters: {e}"))?,
            "--warmup" => warmup = val()?.parse().map_err(|e| format!("--warmup: {e}"))?,
            "--kernel" => kernel = val()?.parse().map_err(|e| format!("--kernel: {e}"))?,
            "--precision" => precision = val()?.parse().map_err(|e| format!("--precision: {e}"))?,
            "--idle-ms" => idle_ms = val()?.parse().map_err(|e| format!("--idle-ms: {e}"))?,
            "--spin-ms" => spin_ms = val()?.parse().map_err(|e| format!("--spin-ms: {e}"))?,
            other => return Err(format!("unknown argument {other}")),
        }
    }
    let model = match &model_path {
        Some(p) => Model::load(p).map_err(|e| e.to_string())?,
        None => Model::random(ModelSpec::table1(), 1).map_err(|e| e.to_string())?,
    };
    let flops = model.spec().flops().map_err(|e| e.to_string())?;
    let model = Arc::new(model);
    let n = model.window_len();
    let classes = model.num_classes();
    let mut session = Session::try_new(model, SessionConfig { threads, max_batch: batch, kernel, precision }).map_err(|e| e.to_string())?;
    let (kernel, precision) = (session.config().kernel, session.config().precision);
    let input: Vec<f32> = (0..n * batch).map(|i| ((i * 7919) % 2003) as f32 / 2003.0 - 0.5).collect();
    let mut out = vec![0.0f32; classes * batch];
    for _ in 0..warmup {
        session.run(&input, batch, &mut out).map_err(|e| e.to_string())?;
    }
    let mut ms = Vec::with_capacity(iters);
    if !(idle_ms.is_finite() && (0.0..=10_000.0).contains(&idle_ms)) {
        return Err(format!("--idle-ms: must be in [0, 10000], found {idle_ms}"));
    }
    if !(spin_ms.is_finite() && (0.0..=idle_ms).contains(&spin_ms)) {
        return Err(format!("--spin-ms: must be in [0, --idle-ms = {idle_ms}], found {spin_ms}"));
    }
    for _ in 0..iters {
        if idle_ms > 0.0 {
            let t = Instant::now();
            std::thread::sleep(std::time::Duration::from_secs_f64((idle_ms - spin_ms) / 1e3));
            let idle = std::time::Duration::from_secs_f64(idle_ms / 1e3);
            while t.elapsed() < idle {
                std::hint::spin_loop();
            }
        }
        let t = Instant::now();
        session.run(&input, batch, &mut out).map_err(|e| e.to_string())?;
        ms.push(t.elapsed().as_secs_f64() * 1e3 / batch as f64);
    }
    ms.sort_by(f64::total_cmp);
    let median = ms[ms.len() / 2];
    let p99 = ms[((ms.len() as f64 * 0.99).ceil() as usize).min(ms.len()) - 1];
    println!(
        "{{\"engine\": \"emg-cnn\", \"threads\": {threads}, \"batch\": {batch}, \"kernel\": \"{kernel}\", \"precision\": \"{}\", \"iters\": {iters}, \"idle_ms\": {idle_ms}, \"spin_ms\": {spin_ms}, \
         \"median_ms_per_window\": {median:.4}, \"p99_ms_per_window\": {p99:.4}, \"gflops\": {:.1}, \"out0\": {:.6}}}",
        format!("{precision:?}").to_lowercase(),
        flops as f64 / (median * 1e-3) / 1e9,
        out[0]
    );
    Ok(())
}
