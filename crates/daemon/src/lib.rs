//! # emg_daemon
//!
//! The real-time pipeline of emg-hand: source -> windowing -> CNN -> voter -> look-up table ->
//! limiter -> hand. Each stage runs in its own thread and publishes its output on an iceoryx2
//! publish-subscribe service ([`payload`] lists them), so any other process (a recorder, a
//! monitor, Python) can subscribe without the daemon changing. Stages are generic over the
//! iceoryx2 service type: `local::Service` in one-process tests, `ipc::Service` in the binary.
//!
//! Nothing received over IPC commands the hand: each stage accepts samples only from the one
//! publisher of this daemon that feeds it ([`ipc::Trust`]), validates every payload before use,
//! and other processes can only observe (and, with `ipc.control = true`, ask for a model
//! reload). Any stage that fails stops the daemon with the hand in its safe state.
//!
//! The source is the simulated subject or the paper's EMG board over I2C ([`emg_source`]); the
//! hand is the simulated hand or the paper's boards over I2C ([`hal`]); both I2C paths also run
//! on register models of the chips (`bus = "sim"`), with the real drivers.
//!
//! ```
//! use emg_daemon::config::Config;
//!
//! // The I2C hand on a rewired DAC, from a TOML file's text; bad values are named.
//! let cfg = Config::parse(
//!     "[hal]\nkind = \"i2c\"\nbus = \"/dev/i2c-1\"\n[hal.dac]\nchannels = [\"E\", \"D\", \"C\", \"B\", \"A\"]\n",
//!     "hand.toml",
//! )?;
//! assert_eq!(cfg.hal.dac.channels[0], emg_daemon::config::DacChannel::E);
//! let err = Config::parse("[voter]\nfifo = 4\n", "hand.toml").unwrap_err();
//! assert_eq!(err.to_string(), "hand.toml: field `voter.fifo`: must be an odd number >= 1, found 4");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`run_pipeline`] runs the whole pipeline with such a configuration (`tests/pipeline.rs` runs
//! it in one process over `local` services and across processes over `ipc` ones).

#![warn(missing_docs)]

pub mod calibrate;
pub mod collect;
pub mod compare;
pub mod config;
pub mod decide;
pub mod diag;
pub mod emg_source;
pub mod file_source;
pub mod fingerprint;
pub mod fit;
pub mod hal;
pub mod hop;
pub mod hop_adapt;
pub mod import_csv;
pub mod ipc;
pub mod latency;
pub mod model;
pub mod monitor;
pub mod os;
pub mod payload;
pub mod pipeline;
pub mod recording;
pub mod reload;
pub mod replay;
pub mod shm;
pub mod stage;
pub mod topic;
pub mod tui;

pub use fingerprint::file_fingerprint;
pub use os::{now_ns, request_reload, request_shutdown, sd_notify, shutdown_requested};
pub use pipeline::{run_pipeline, RunOptions};
pub use reload::{daemon_running, reload_model, ReloadOutcome};
pub use stage::on_stage_thread;
