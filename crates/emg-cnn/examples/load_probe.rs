//! What the load-time probe costs: `cargo run --release -p emg-cnn --example load_probe [FILE]`
//! (default `models/table1-sim.safetensors`). Prints the median of `Model::load` (which reads,
//! checks, decodes and probes) and of the probe's own work measured apart (a batch-1,
//! one-thread session built without warm-up plus two windows), over a few repetitions.

use std::sync::Arc;
use std::time::Instant;

use emg_cnn::{Model, Session, SessionConfig};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<(), String> {
    let path = std::env::args().nth(1).unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/table1-sim.safetensors").to_string());
    let reps = 15;
    let mut load_ms = Vec::new();
    let mut model = None;
    for _ in 0..reps {
        let t = Instant::now();
        let m = Model::load(&path).map_err(|e| e.to_string())?;
        load_ms.push(t.elapsed().as_secs_f64() * 1e3);
        model = Some(m);
    }
    let model = Arc::new(model.ok_or("no model")?);
    let n = model.window_len();
    let k = model.num_classes();
    let mut probe_ms = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        // Session::new runs one warm-up window (zeros); one more window: the probe's work.
        let mut s = Session::new(Arc::clone(&model), SessionConfig { threads: 1, max_batch: 1, ..Default::default() });
        let window: Vec<f32> = (0..n).map(|i| ((i * 7919) % 2003) as f32 / 1001.5 - 1.0).collect();
        let mut out = vec![0.0f32; k];
        s.run_one(&window, &mut out).map_err(|e| e.to_string())?;
        probe_ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    let fp = model.footprint();
    println!(
        "{path}: {:.3} GFLOP/window, params {} B, scratch {} B/window; Model::load median {:.1} ms (probe included); \
         probe-equivalent work (batch-1 session + 2 windows, 1 thread) median {:.1} ms",
        fp.flops_per_window as f64 / 1e9,
        fp.param_bytes,
        fp.scratch_bytes_per_window,
        median(load_ms),
        median(probe_ms)
    );
    Ok(())
}
