//! bf16 against f32 on the shipped model over simulated subjects (the model card's figure).
//!
//! ```sh
//! cargo run --release -p emg-hand-tests --example bf16_agreement -- \
//!     --subjects 1,2,101,102 --windows 6000 --batch 1
//! ```
//!
//! Options: `--subjects a,b,..` (simulator subject seeds; the model card trains on 1-12 and
//! holds out 101, 102), `--windows N` per subject, `--hop S` samples (20 = 10 ms), `--fifo n`,
//! `--batch B` windows per engine call (1 = as the daemon runs), `--session-offset K`
//! (session seed = K + subject), `--model PATH`, `--break-bf16` (zero the bf16 session's
//! windows: a negative control), `--precision int8` (compare int8 with f32 instead of bf16).
//! EMG_CNN_KERNEL steers the f32 session's kernel.

#[path = "../support/agreement.rs"]
mod agreement;

use std::sync::Arc;
use std::time::Instant;

fn main() {
    let mut plan =
        agreement::Plan { subjects: vec![1, 2, 101, 102], session_offset: 1000, windows_per_subject: 6000, hop: 20, fifo: 5, batch: 1, break_bf16: false, precision: emg_cnn::Precision::Bf16 };
    let mut model_path = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut val = || args.next().unwrap_or_else(|| die(&format!("{a} needs a value")));
        match a.as_str() {
            "--subjects" => plan.subjects = val().split(',').map(|s| s.trim().parse().unwrap_or_else(|_| die("--subjects: integers"))).collect(),
            "--windows" => plan.windows_per_subject = num(&val()),
            "--hop" => plan.hop = num(&val()) as u64,
            "--fifo" => plan.fifo = num(&val()),
            "--batch" => plan.batch = num(&val()),
            "--session-offset" => plan.session_offset = num(&val()) as u64,
            "--model" => model_path = Some(val()),
            "--break-bf16" => plan.break_bf16 = true,
            "--precision" => plan.precision = val().parse().unwrap_or_else(|e: String| die(&e)),
            _ => die(&format!("unknown argument {a}")),
        }
    }
    let model = match model_path {
        Some(p) => Arc::new(emg_cnn::Model::load(&p).unwrap_or_else(|e| die(&format!("{p}: {e}")))),
        None => agreement::shipped_model(),
    };
    println!("{plan:?}");
    let t0 = Instant::now();
    let report = agreement::run(&model, &plan);
    report.print();
    println!("wall time: {:.1} s", t0.elapsed().as_secs_f64());
}

fn num(s: &str) -> usize {
    s.parse().unwrap_or_else(|_| die(&format!("{s}: not a number")))
}

fn die(msg: &str) -> ! {
    eprintln!("bf16_agreement: {msg}");
    std::process::exit(2)
}
