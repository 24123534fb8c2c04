//! Records a simulated session (raw EMG with true labels, and a label event at every gesture
//! change) to MCAP.
//!
//! `cargo run -p emg-io --example record_sim -- OUT.mcap [--seconds S] [--subject N] [--session N] [--reps N] [--killed]`
//!
//! The paper's schedule: each of the 15 gestures held `S / 15` seconds, `reps` times (the
//! recording lasts `reps * S` seconds).
//!
//! `--killed` stops without writing the summary or footer, as a recorder killed mid-session
//! would (chunks are flushed once a second of stream time).

use std::collections::BTreeMap;

use emg_io::mcap_io::{Compression, EventMsg, Recorder};
use emg_io::sim::{Schedule, SimConfig, Simulator};
use emg_io::Source;

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("Error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = args.next().ok_or("usage: record_sim OUT.mcap [--seconds S] [--subject N] [--session N] [--reps N] [--killed]")?;
    let (mut seconds, mut subject, mut killed) = (15.0f64, 1u64, false);
    let (mut session, mut reps) = (None::<u64>, 1u32);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => seconds = args.next().ok_or("--seconds needs a value")?.parse()?,
            "--subject" => subject = args.next().ok_or("--subject needs a value")?.parse()?,
            "--session" => session = Some(args.next().ok_or("--session needs a value")?.parse()?),
            "--reps" => reps = args.next().ok_or("--reps needs a value")?.parse()?,
            "--killed" => killed = true,
            other => return Err(format!("unknown argument {other}").into()),
        }
    }
    let cfg = SimConfig { subject_seed: subject, schedule: Schedule::Paper { reps, hold_s: seconds / 15.0, rest_s: 0.0 }, ..SimConfig::default() };
    let cfg = SimConfig { session_seed: session.unwrap_or(cfg.session_seed), ..cfg };
    let session_seed = cfg.session_seed;
    let mut sim = Simulator::new(cfg)?;
    let info = sim.info().clone();
    let mut rec = Recorder::create(&out, Compression::Zstd)?;
    rec.metadata(
        "session",
        BTreeMap::from([
            ("software_version".to_string(), format!("emg-io {}", env!("CARGO_PKG_VERSION"))),
            ("source".to_string(), format!("simulator subject {subject} session {session_seed}")),
            ("sample_rate_hz".to_string(), info.sample_rate_hz.to_string()),
        ]),
    )?;
    let (mut buf, mut labels) = (vec![0.0f32; 20 * info.channels], vec![None; 20]);
    let mut last_label = Some(255u8);
    let mut next_flush = 1_000_000_000u64;
    while let Some(c) = sim.read(&mut buf, &mut labels)? {
        if labels[0] != last_label {
            last_label = labels[0];
            let detail = last_label.map_or("rest".to_string(), |g| format!("gesture {g}"));
            rec.event(&EventMsg { timestamp_ns: c.timestamp_ns, kind: "label".into(), detail, label: Some(last_label.map_or(-1, i32::from)) })?;
        }
        rec.raw(&info, &c, &buf, &labels)?;
        if c.timestamp_ns >= next_flush {
            rec.flush()?;
            next_flush += 1_000_000_000;
        }
    }
    if killed {
        rec.flush()?;
        std::process::exit(0); // no summary, no footer
    }
    rec.finish()?;
    Ok(())
}
