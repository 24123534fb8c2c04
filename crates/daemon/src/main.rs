//! `daemon`: the emg-hand real-time pipeline.
//!
//! ```text
//! daemon --sim [--hal sim|i2c] [--config FILE] [--model FILE] [--hop N] [--duration S] [--record FILE.mcap] [--quiet]
//! daemon [--lsl-name NAME] [--lsl-type TYPE] [--lsl-source-id ID] [...]   EMG from an LSL stream
//! daemon config generate
//! daemon record --out FILE.mcap [--duration S] [--instance NAME]
//! daemon replay FILE.mcap [--config FILE] [--model FILE]
//! daemon calibrate FILE.mcap [--config FILE] [--model FILE] [--hop N] [--max-n N] [--write-config FILE]
//! daemon import-csv DIR --pattern "S{subject}_G{class}_R{rep}.csv" --gestures NAMES --units mV --rate HZ --out FILE.mcap
//! daemon collect --out FILE.mcap [--gestures A,B,..] [--reps R] [--hold S] [--rest S] [--in-order] [--quiet]
//! daemon control reload [--instance NAME]
//! ```

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use anyhow::Context;
use clap::{Parser, Subcommand};
use emg_daemon::config::{Config, HandKind, SourceKind};
use emg_daemon::hal::AfterDaemon;
use emg_daemon::monitor::{observe, View};
use emg_daemon::{replay, run_pipeline, RunOptions};
use iceoryx2::prelude::*;

/// `println!` that loses the line when standard output is gone (`daemon | head`, a closed ssh
/// session) instead of panicking: the closing lines come before the files written after them
/// (`--latency-out`), and the exit code says how the run ended, not how the terminal did.
macro_rules! say {
    ($($t:tt)*) => {
        emg_daemon::monitor::log_line(format_args!($($t)*))
    };
}

#[derive(Debug, Parser)]
#[command(name = "daemon", version, about = "emg-hand: raw EMG -> CNN -> voter -> look-up table -> hand, in real time")]
struct Cli {
    #[command(subcommand)]
    command: Option<Cmd>,
    /// Run with the simulated subject and the simulated hand (unless --hal says otherwise).
    #[arg(long)]
    sim: bool,
    /// The hand: `sim`, or `i2c` (bus, addresses and channel map from [hal] of the config).
    #[arg(long, value_enum)]
    hal: Option<HalArg>,
    /// Configuration file (TOML); flags override it.
    #[arg(long, global = true)]
    config: Option<PathBuf>,
    /// Weights file (default: the shipped models/table1-sim.safetensors).
    #[arg(long, global = true)]
    model: Option<PathBuf>,
    /// Window hop: auto (the default: the smallest multiple of 10 ms the engine holds here) or samples (20 = 10 ms, 200 = 100 ms), taken exactly.
    #[arg(long, global = true)]
    hop: Option<emg_daemon::config::Hop>,
    /// Engine threads: auto (one on AMX, two elsewhere) or a count.
    #[arg(long)]
    threads: Option<emg_daemon::config::Threads>,
    /// Engine precision: auto (bf16 where the CPU has AVX-512: AMX, AVX512_BF16 or bf16 weights on AVX-512F), f32, bf16 or int8 (AVX512_VNNI, else AVX2: u8 x int8 on the layers the FMA rate bounds).
    #[arg(long, global = true)]
    precision: Option<String>,
    /// Stop after this many seconds.
    #[arg(long)]
    duration: Option<f64>,
    /// Record the session to this MCAP file (refused if it exists, unless --overwrite).
    #[arg(long)]
    record: Option<PathBuf>,
    /// With --record: replace an existing file (never the model or table in use).
    #[arg(long)]
    overwrite: bool,
    /// Plain log lines instead of the live view.
    #[arg(long)]
    quiet: bool,
    /// At the end, write the latency histograms (CSV: histogram, bin's upper edge in ms,
    /// count) here, e.g. for bench/latency_plot.py.
    #[arg(long)]
    latency_out: Option<PathBuf>,
    /// Service instance name (emg_hand/<instance>/...).
    #[arg(long, global = true)]
    instance: Option<String>,
    /// Read EMG from the LSL stream of this name (source.kind = "lsl"; see [source.lsl]).
    #[arg(long)]
    lsl_name: Option<String>,
    /// Read EMG from the LSL stream of this type (e.g. EMG).
    #[arg(long)]
    lsl_type: Option<String>,
    /// Read EMG from the LSL stream with this source id.
    #[arg(long)]
    lsl_source_id: Option<String>,
}

/// The hand, on the command line.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum HalArg {
    /// The simulated hand.
    Sim,
    /// The paper's boards over I2C ([hal] of the config).
    I2c,
}

#[derive(Debug, Subcommand)]
#[allow(clippy::large_enum_variant)] // parsed once per run
enum Cmd {
    /// Configuration helpers.
    Config {
        #[command(subcommand)]
        what: ConfigCmd,
    },
    /// Record a running daemon's services to MCAP, from a separate process.
    Record {
        /// Output file.
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many seconds.
        #[arg(long)]
        duration: Option<f64>,
        /// Replace the output file if it exists.
        #[arg(long)]
        overwrite: bool,
    },
    /// Send a control command to a running daemon (it needs ipc.control = true).
    Control {
        #[command(subcommand)]
        what: ControlCmd,
    },
    /// Replay a recorded session and check every decision against the recording.
    Replay {
        /// The session.
        file: PathBuf,
    },
    /// Calibrate the voter's FIFO size on a labelled session: the per-n table and the odd n to use.
    Calibrate {
        /// The session (recorded, written by emg_hand.write_session, or imported).
        file: PathBuf,
        /// Largest odd n to evaluate.
        #[arg(long, default_value_t = 15)]
        max_n: usize,
        /// Write the recommended n as voter.fifo into this TOML file (the rest of it is kept;
        /// created if missing; a file that does not parse is not touched).
        #[arg(long)]
        write_config: Option<PathBuf>,
    },
    /// Turn a directory of CSV trials into a session (class and repetition from file names).
    ImportCsv(emg_daemon::import_csv::ImportArgs),
    /// Prompted recording: tell the person which gesture to hold, record the live source
    /// labelled by the prompts (a session for training and calibration).
    Collect(emg_daemon::collect::CollectArgs),
    /// Score model files of either family on one labelled session, side by side: window and
    /// voted accuracy, the voter's n each needs, the switching delay and the cost of a window.
    Compare {
        /// The labelled session (a later sitting than the one fitted on).
        session: PathBuf,
        /// The model files.
        #[arg(required = true)]
        models: Vec<PathBuf>,
        /// Largest odd n to evaluate.
        #[arg(long, default_value_t = 15)]
        max_n: usize,
    },
    /// Fit a person's own classical model (features + LDA / QDA) to labelled sessions, in
    /// seconds: prints held-out-hold accuracy and, with --eval-session, a later session's.
    Fit(emg_daemon::fit::FitArgs),
    /// Put the configured hand in its safe state after the daemon ended without doing so
    /// (killed, aborted): what the systemd unit's ExecStopPost runs. Not while a daemon drives it.
    SafeState,
}

#[derive(Debug, Subcommand)]
enum ControlCmd {
    /// Reload the model file (what SIGHUP does).
    Reload,
}

#[derive(Debug, Subcommand)]
enum ConfigCmd {
    /// Print the default configuration.
    Generate,
}

fn config(cli: &Cli) -> anyhow::Result<Config> {
    let mut cfg = match &cli.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    if let Some(m) = &cli.model {
        cfg.model.path = m.clone();
    }
    if let Some(h) = cli.hop {
        cfg.window.hop = h;
    }
    if let Some(t) = cli.threads {
        cfg.model.threads = t;
    }
    if let Some(p) = &cli.precision {
        cfg.model.precision = emg_daemon::config::Precision(p.parse().map_err(|e: String| anyhow::anyhow!("--precision: {e}"))?);
    }
    if let Some(i) = &cli.instance {
        cfg.ipc.instance = i.clone();
    }
    if cli.lsl_name.is_some() || cli.lsl_type.is_some() || cli.lsl_source_id.is_some() {
        cfg.source.kind = SourceKind::Lsl;
        cfg.source.lsl.name = cli.lsl_name.clone().or(cfg.source.lsl.name);
        cfg.source.lsl.stream_type = cli.lsl_type.clone().or(cfg.source.lsl.stream_type);
        cfg.source.lsl.source_id = cli.lsl_source_id.clone().or(cfg.source.lsl.source_id);
    }
    if cli.sim {
        cfg.source.kind = SourceKind::Sim;
        cfg.hal.kind = HandKind::Sim;
    }
    if let Some(h) = cli.hal {
        cfg.hal.kind = match h {
            HalArg::Sim => HandKind::Sim,
            HalArg::I2c => HandKind::I2c,
        };
    }
    cfg.validate("<command line>")?;
    Ok(cfg)
}

fn seconds(s: Option<f64>) -> anyhow::Result<Option<Duration>> {
    s.map(|v| Duration::try_from_secs_f64(v).map_err(|_| anyhow::anyhow!("--duration must be a non-negative number of seconds, found {v}"))).transpose()
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match &cli.command {
        Some(Cmd::Config { what: ConfigCmd::Generate }) => {
            say!("{}", Config::generate().trim_end());
            Ok(())
        }
        Some(Cmd::Record { out, duration, overwrite }) => {
            let cfg = config(&cli)?;
            emg_daemon::os::install_signal_handlers();
            // A recorder's ports are shared memory too: room first, and a SIGBUS said, not silent.
            emg_daemon::shm::check_room("a recorder")?;
            let _sigbus = emg_daemon::shm::SigbusGuard::install();
            if !emg_daemon::daemon_running::<ipc::Service>(&cfg.ipc.instance) {
                anyhow::bail!("record: no daemon runs on instance {:?} (start one, or name its instance with --instance)", cfg.ipc.instance);
            }
            // A recorder is an observer: off the daemon's engine core, like its own observer.
            let layout = emg_daemon::os::Layout::plan(&cfg.realtime);
            let _cpus = layout.observe_here();
            let node = emg_daemon::ipc::node::<ipc::Service>()?;
            let mut meta: std::collections::BTreeMap<String, String> = [("software_version".to_string(), format!("emg-hand daemon record {}", env!("CARGO_PKG_VERSION")))].into();
            let stop = AtomicBool::new(false);
            // Gesture names for the recording's label events and its class names: the configured
            // model's (a session that names no classes where the model cannot be read).
            let names = match emg_daemon::model::AnyModel::load(&cfg.model.path) {
                Ok(m) => {
                    let names = m.desc().class_names;
                    meta.insert("class_names".into(), serde_json::to_string(&names).unwrap_or_default());
                    names
                }
                Err(_) => (0..emg_daemon::payload::MAX_CLASSES).map(|c| format!("class {c}")).collect(),
            };
            let rec = emg_daemon::recording::Recording::create(out, *overwrite, &[&cfg.model.path], emg_daemon::recording::OnFailure::StopRun)?;
            let ports = emg_daemon::monitor::Ports::open(&node, &cfg.ipc.instance)?;
            let rep = observe::<ipc::Service>(&cfg, &names, ports, View::Silent, Some(rec), meta, seconds(*duration)?, &stop, None)?;
            say!("recorded {} predictions to {}", rep.predictions, out.display());
            if rep.frames_missing > 0 {
                say!("{}", frames_missing_line(rep.frames_missing));
            }
            Ok(())
        }
        Some(Cmd::Control { what: ControlCmd::Reload }) => {
            let cfg = config(&cli)?;
            match emg_daemon::reload_model::<ipc::Service>(&cfg.ipc.instance, Duration::from_secs(30))? {
                emg_daemon::ReloadOutcome::SwappedIn => {
                    say!("model reloaded on instance {}", cfg.ipc.instance);
                    Ok(())
                }
                emg_daemon::ReloadOutcome::Refused => anyhow::bail!("the daemon on instance {} refused the model file (its log says why); the running model stays", cfg.ipc.instance),
            }
        }
        Some(Cmd::Compare { session, models, max_n }) => {
            let cfg = config(&cli)?;
            let rows = emg_daemon::compare::compare(&cfg, session, models, *max_n)?;
            say!("{}", emg_daemon::compare::table(session, &rows).trim_end());
            Ok(())
        }
        Some(Cmd::Fit(args)) => {
            let cfg = config(&cli)?;
            let r = emg_daemon::fit::fit(&cfg, args)?;
            for l in r.lines(&args.out) {
                say!("{l}");
            }
            Ok(())
        }
        Some(Cmd::Calibrate { file, max_n, write_config }) => {
            let cfg = config(&cli)?;
            let r = emg_daemon::calibrate::calibrate(&cfg, file, *max_n)?;
            say!("{}: model {}", file.display(), cfg.model.path.display());
            print!("{}", r.table());
            if let Some(p) = write_config {
                emg_daemon::calibrate::write_fifo(p, r.recommended)?;
                say!("wrote voter.fifo = {} to {}", r.recommended, p.display());
            }
            Ok(())
        }
        Some(Cmd::SafeState) => {
            // Only [hal], the safe state and the instance are read: see Config::for_safe_state.
            let (mut call, note) = match &cli.config {
                Some(p) => {
                    let file = p.display().to_string();
                    let text = aggregator::text_file::read_settings(p).map_err(|e| anyhow::anyhow!("safe-state: {file}: {e}"))?;
                    Config::for_safe_state(&text, &file).context("safe-state")?
                }
                None => Config::for_safe_state("", "<defaults>").context("safe-state")?,
            };
            if let Some(i) = &cli.instance {
                call.instance = i.clone();
            }
            if let Some(n) = note {
                log::warn!("{n}");
            }
            if emg_daemon::daemon_running::<ipc::Service>(&call.instance) {
                anyhow::bail!(
                    "safe-state: a daemon runs on instance {:?} and drives the hand; it puts the hand in its safe state itself when it stops (Ctrl-C, SIGTERM); this command is for after a daemon ended without doing so",
                    call.instance
                );
            }
            match emg_daemon::hal::put_in_safe_state(&call.hal, call.safe_state.hal()).context("safe-state")? {
                AfterDaemon::Relaxed(Ok(p)) => say!("hand relaxed: 0 written to every actuator; the flex sensors now read {:.2?}", p),
                AfterDaemon::Relaxed(Err(e)) => say!("hand relaxed: 0 written to every actuator; the flex sensors could not be read: {e}"),
                AfterDaemon::Held => say!("safety.safe_state = \"hold\": the hand keeps its last output; nothing written"),
                AfterDaemon::NothingToDrive => say!("hal.kind = \"sim\": the simulated hand ended with the daemon; nothing to drive"),
            }
            Ok(())
        }
        Some(Cmd::ImportCsv(a)) => {
            say!("{}", a.run()?.trim_end());
            Ok(())
        }
        Some(Cmd::Collect(a)) => {
            let cfg = config(&cli)?;
            let r = emg_daemon::collect::collect(&cfg, a)?;
            say!(
                "{}: {} frames, {} labelled by the prompts, {} repetitions{}{}{}",
                a.out.display(),
                r.written.frames,
                r.written.labelled,
                r.written.trials,
                if r.complete { "" } else { " (stopped before the end of the protocol)" },
                if r.lost_frames > 0 { format!(", {} frames lost by the source (recorded as gaps)", r.lost_frames) } else { String::new() },
                r.agreement.map_or(String::new(), |a| format!("; labels agree with what the simulated subject did on {:.2} % of the labelled frames", 100.0 * a))
            );
            Ok(())
        }
        Some(Cmd::Replay { file }) => {
            let cfg = config(&cli)?;
            let r = replay::replay(&cfg, file)?;
            say!(
                "{}: {} predictions and {} votes compared{} at a hop of {} samples ({}){}; {} windows due that the live run did not classify (it fell behind and classified a newer one)",
                file.display(),
                r.predictions,
                r.votes,
                if r.complete { "" } else { " (file truncated, read up to its last complete chunk)" },
                r.hop,
                match (r.settings_from_recording, r.hop_from_predictions) {
                    (true, _) => "the recording's hop and voter",
                    (false, true) => "the recording does not say its configuration: the hop of its predictions, this configuration's voter",
                    (false, false) => "the recording does not say its configuration: this configuration's hop and voter",
                },
                if r.hop_changes > 0 { format!(", changed {} times where the live run's automatic hop changed", r.hop_changes) } else { String::new() },
                r.skipped_live
            );
            match r.first_mismatch {
                None if r.predictions == 0 => {
                    anyhow::bail!("{}: nothing to compare: the session holds no predictions classified live (a session written or imported for training; `daemon calibrate` scores it)", file.display())
                }
                None => {
                    say!("every decision matches the recording bit for bit");
                    Ok(())
                }
                Some(m) => anyhow::bail!("first difference: {m}"),
            }
        }
        None => {
            let cfg = config(&cli)?;
            let opts = RunOptions { duration: seconds(cli.duration)?, record: cli.record.clone(), overwrite: cli.overwrite, view: View::auto(cli.quiet), fault: None, slow_engine: None };
            let rep = run_pipeline::<ipc::Service>(&cfg, &opts).context("daemon")?;
            say!(
                "stopped: {} windows, accuracy {:.1} % (voted {:.1} %), window in -> command published {}, {} late commands, {} dropped windows, {} lost chunks, {} rejected IPC messages, iceoryx2 hop (raw chunk send -> observer woken and received) {}; model reloads {} (refused {})",
                rep.predictions, 100.0 * rep.accuracy(), 100.0 * rep.voted_accuracy(), rep.latency.summary(), rep.late_commands,
                rep.dropped_windows, rep.dropped_chunks, rep.rejected, rep.ipc_hop.summary(), rep.reloads.0, rep.reloads.1
            );
            // The observer runs at normal priority beside the real-time stages; on a starved core
            // it can wait longer than its buffers hold and see fewer predictions than were made.
            // One can be in flight as it stops reading, which is not a loss.
            let (made, after) = (rep.windows_observed, rep.totals.windows.saturating_sub(rep.windows_observed));
            if made > rep.predictions + 1 {
                say!(
                    "the observer received {} of the {made} predictions the inference stage made while it ran (its core was busy; {after} more were made as the stages stopped): the accuracy above and a recording hold those it received",
                    rep.predictions
                );
            }
            if let Some(last) = &rep.hop_last {
                say!("automatic hop: changed {} time(s) while running (the recording's \"hop\" events say where; replay follows them); the last at {last}", rep.hop_changes);
            }
            say!("engine: {}; real time: {}", rep.engine_name, rep.realtime);
            say!(
                "per stage: inference wake-up (chunk published -> taken) {}; engine {}; inference (window in -> prediction) {}; decision (prediction -> command) {}; hand (command -> written to the hand) {}; window in -> hand {}",
                rep.inference_wake.summary(), rep.engine.summary(), rep.inference_stage.summary(), rep.decision_stage.summary(), rep.hand_stage.summary(), rep.to_hand.summary()
            );
            match rep.worst_minute() {
                None => say!("deadlines per minute: no window dropped and no command late in any of the {} minute(s)", rep.minutes.len()),
                Some(w) => say!(
                    "deadlines per minute: {} of {} minute(s) missed; worst minute {}: {}",
                    rep.minutes.iter().filter(|m| m.counts.dropped.saturating_add(m.counts.late) > 0).count(),
                    rep.minutes.len(),
                    w.index + 1,
                    w.detail()
                ),
            }
            let (slowest, off) = rep.slowest_window;
            say!("what took the engine's core: {}; {}", rep.totals.off_cpu.detail(), off.detail(slowest));
            if let Some(p) = &cli.latency_out {
                emg_daemon::latency::write_csv(
                    p,
                    &[
                        ("to_hand", &rep.to_hand),
                        ("command", &rep.latency),
                        ("inference_wake", &rep.inference_wake),
                        ("engine", &rep.engine),
                        ("inference", &rep.inference_stage),
                        ("decision", &rep.decision_stage),
                        ("hand", &rep.hand_stage),
                        ("ipc_hop", &rep.ipc_hop),
                    ],
                )?;
            }
            if let Some(lsl) = &rep.lsl {
                say!("{}", lsl.summary());
            }
            if let Some((pushed, refused)) = rep.lsl_outlets {
                say!("LSL outlets: {pushed} samples pushed, {refused} refused");
            }
            if rep.stopped_safe {
                say!("hand left in its safe state ({})", cfg.safety.safe_state);
            } else {
                say!("warning: the hand stage could not confirm the hand's safe state at stop");
            }
            if let Some(r) = &cli.record {
                match &rep.recording_failed {
                    None => say!("recorded to {}", r.display()),
                    Some(why) => say!("the recording to {} stopped early ({why}); it reads up to its last complete chunk", r.display()),
                }
            }
            if rep.frames_missing > 0 {
                say!("{}", frames_missing_line(rep.frames_missing));
            }
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    // Closed standard streams become /dev/null first; then every diagnostic line, ours and
    // iceoryx2's, goes through one writer that cannot fail.
    emg_daemon::diag::reopen_closed_std_fds();
    emg_daemon::diag::init(log::LevelFilter::Info);
    // iceoryx2 warns that it runs on its built-in defaults; that is how the daemon uses it.
    set_log_level(LogLevel::Error);
    let cli = Cli::parse();
    let code = match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            log::error!("Error: {e:#}");
            ExitCode::FAILURE
        }
    };
    emg_daemon::diag::flush(Duration::from_secs(1));
    let lost = emg_daemon::diag::lost_lines();
    if lost > 0 {
        say!("{lost} diagnostic lines could not be written to standard error");
    }
    code
}

/// The closing line for frames the observer (and its recording) did not receive.
fn frames_missing_line(frames: u64) -> String {
    format!(
        "the observer did not receive {frames} frames of the stream (the recording has gaps there): the source's own gaps (lost chunks) and waits longer than its buffers hold (about 2.5 s; its core was busy)"
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cli_parses() {
        let c = Cli::try_parse_from(["daemon", "--sim", "--hop", "200", "--duration", "3", "--quiet"]).unwrap();
        assert!(c.sim && c.quiet);
        let cfg = config(&c).unwrap();
        assert_eq!(cfg.window.hop, emg_daemon::config::Hop::Samples(200));
        assert!(Cli::try_parse_from(["daemon", "--hop", "x"]).is_err());
        let c = Cli::try_parse_from(["daemon", "--sim", "--hop", "auto"]).unwrap();
        assert_eq!(config(&c).unwrap().window.hop, emg_daemon::config::Hop::Auto);
        let c = Cli::try_parse_from(["daemon", "replay", "s.mcap", "--model", "m.safetensors"]).unwrap();
        assert!(matches!(c.command, Some(Cmd::Replay { .. })));
        let c = Cli::try_parse_from(["daemon", "--hop", "0"]).unwrap();
        assert!(config(&c).unwrap_err().to_string().contains("window.hop"));
        let c = Cli::try_parse_from(["daemon", "--sim", "--hal", "i2c"]).unwrap();
        assert_eq!(config(&c).unwrap().hal.kind, HandKind::I2c, "--hal overrides what --sim implies");
        assert!(Cli::try_parse_from(["daemon", "--hal", "can"]).is_err());
    }
}
