//! LSL outlets (`[lsl] outlets = ["prediction", "vote", "command"]`): the daemon's own
//! predictions, votes and finger commands as Lab Streaming Layer streams, so that a lab records
//! them beside the EMG (LabRecorder, or any inlet).
//!
//! The outlets are created on the calling thread before anything runs ([`Outlets::open`]); the
//! thread ([`lsl_outlet_stage`]) subscribes to the daemon's `prediction`, `vote` and `command`
//! services like the monitor does, reads only this daemon's publishers ([`Trust`]), validates
//! every payload with its `check()` and pushes one LSL sample per message. It is an observer:
//! nothing it does reaches the hand, and a push that liblsl refuses is counted, not fatal.
//!
//! | outlet | name | type | channels |
//! |---|---|---|---|
//! | prediction | `emg-hand <instance> prediction` | `EMGHandPrediction` | `class` (-1: window not classified, a signal fault), then `p(<class name>)` per class |
//! | vote | `emg-hand <instance> vote` | `EMGHandVote` | `class`, `majority` (1: a majority, 0: the latest-class fallback) |
//! | command | `emg-hand <instance> command` | `EMGHandCommand` | `thumb`, `index`, `middle`, `ring`, `little` (0 relaxed .. 1 contracted), `fault` (0, or the fault code: the hand goes safe) |
//!
//! Every sample is stamped with the LSL time of the last EMG sample of its window: for an LSL
//! source, that sample's own timestamp (mapped to this machine's LSL clock, see
//! [`emg_io::lsl::ClockMap`]), so a recording lines each decision up with the EMG it came from;
//! for any other source, the moment that sample reached the daemon, on the LSL clock.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;

use emg_io::lsl::{ChannelMeta, ClockMap, Lsl, LslOutlet, OutletSpec};
use iceoryx2::prelude::*;

use super::{Gate, IDLE_WAIT};
use crate::config::{Config, LslOutlet as Kind};
use crate::ipc::{listener, observer_subscriber, topic_ready, wait, Inbox, Open, Received, Trust};
use crate::os::now_ns;
use crate::payload::*;
use crate::topic::{Commands, Predictions, Votes};

/// Where the outlets' timestamps come from.
#[derive(Debug)]
enum Clock {
    /// The LSL source's map from sample index to LSL time.
    Stream(Arc<ClockMap>),
    /// Monotonic ns + this offset = LSL time, s (liblsl's clock is the monotonic clock; the
    /// offset is measured at start rather than assumed).
    Monotonic(f64),
}

/// The configured outlets, created and described, ready to push.
#[derive(Debug)]
pub struct Outlets {
    prediction: Option<LslOutlet>,
    vote: Option<LslOutlet>,
    command: Option<LslOutlet>,
    clock: Clock,
    lsl: Lsl,
    classes: usize,
    /// Samples pushed.
    pub pushed: Arc<AtomicU64>,
    /// Pushes liblsl refused, and payloads that failed their check.
    pub refused: Arc<AtomicU64>,
}

/// The outlets' nominal rate and their `hop_samples` description: one sample per hop where the
/// hop is fixed; where the automatic hop may change it while running, LSL's irregular rate (0),
/// as a nominal rate of the hop at start would turn wrong at the first change (every sample's
/// timestamp is its window's last EMG sample, which needs no nominal rate).
fn nominal_rate(hop: usize, sample_rate_hz: f64, adaptive: bool) -> (f64, String) {
    if adaptive {
        (0.0, format!("auto (started at {hop})"))
    } else {
        (sample_rate_hz / hop as f64, hop.to_string())
    }
}

fn meta(label: &str, unit: &str, kind: &str) -> ChannelMeta {
    ChannelMeta { label: label.into(), unit: unit.into(), kind: kind.into() }
}

impl Outlets {
    /// Creates the outlets `[lsl] outlets` asks for. `clock` is the LSL source's, if the source
    /// is LSL; `sample_rate_hz` the model's; `adaptive`: the automatic hop may change while
    /// running ([`nominal_rate`]).
    pub fn open(cfg: &Config, lsl: Lsl, class_names: &[String], sample_rate_hz: f64, clock: Option<Arc<ClockMap>>, adaptive: bool) -> anyhow::Result<Outlets> {
        let inst = &cfg.ipc.instance;
        let hop = cfg.window.hop.samples_at(sample_rate_hz);
        let (rate, hop_meta) = nominal_rate(hop, sample_rate_hz, adaptive);
        let common = vec![
            ("manufacturer".to_string(), "emg-hand".to_string()),
            ("software".to_string(), format!("emg-hand daemon {}", env!("CARGO_PKG_VERSION"))),
            ("model".to_string(), cfg.model.path.display().to_string()),
            ("hop_samples".to_string(), hop_meta),
            ("emg_rate_hz".to_string(), sample_rate_hz.to_string()),
            ("class_names".to_string(), class_names.join("|")),
        ];
        let spec = |leaf: &str, ty: &str, channels: Vec<ChannelMeta>| OutletSpec {
            name: format!("emg-hand {inst} {leaf}"),
            stream_type: ty.into(),
            source_id: format!("emg-hand/{inst}/{leaf}"),
            nominal_rate_hz: rate,
            channels,
            meta: common.clone(),
        };
        let make = |kind: Kind| -> anyhow::Result<Option<LslOutlet>> {
            if !cfg.lsl.outlets.contains(&kind) {
                return Ok(None);
            }
            let s = match kind {
                Kind::Prediction => {
                    let mut ch = vec![meta("class", "class index", "Prediction")];
                    ch.extend(class_names.iter().map(|n| meta(&format!("p({n})"), "probability", "Prediction")));
                    spec("prediction", "EMGHandPrediction", ch)
                }
                Kind::Vote => spec("vote", "EMGHandVote", vec![meta("class", "class index", "Vote"), meta("majority", "boolean", "Vote")]),
                Kind::Command => {
                    let mut ch: Vec<ChannelMeta> = ["thumb", "index", "middle", "ring", "little"].iter().map(|f| meta(f, "normalized", "Command")).collect();
                    ch.push(meta("fault", "fault code", "Command"));
                    spec("command", "EMGHandCommand", ch)
                }
            };
            Ok(Some(LslOutlet::new(lsl, &s).map_err(|e| anyhow::anyhow!("LSL outlet {}: {e}", s.name))?))
        };
        let clock = match clock {
            Some(c) => Clock::Stream(c),
            None => Clock::Monotonic(lsl.local_clock() - now_ns() as f64 / 1e9),
        };
        Ok(Outlets {
            prediction: make(Kind::Prediction)?,
            vote: make(Kind::Vote)?,
            command: make(Kind::Command)?,
            clock,
            lsl,
            classes: class_names.len().min(MAX_CLASSES),
            pushed: Arc::default(),
            refused: Arc::default(),
        })
    }

    /// The LSL time of a window's last sample.
    fn stamp(&self, window_seq: u64, ingest_ns: u64) -> f64 {
        match &self.clock {
            Clock::Stream(c) => c.lsl_time(window_seq).unwrap_or_else(|| self.lsl.local_clock()),
            Clock::Monotonic(offset) => ingest_ns as f64 / 1e9 + offset,
        }
    }

    fn push(&self, outlet: &LslOutlet, sample: &[f32], t: f64) {
        match outlet.push(sample, t) {
            Ok(()) => self.pushed.fetch_add(1, Ordering::Relaxed),
            Err(_) => self.refused.fetch_add(1, Ordering::Relaxed),
        };
    }
}

/// Pushes every prediction, vote and command of this daemon to the configured outlets until
/// `stop`; woken by each command (the decision stage sends the vote and then the command of a
/// window), at the latest every 20 ms.
pub fn lsl_outlet_stage<S: Service>(instance: &str, outlets: Outlets, stop: &AtomicBool, gate: &Gate, trust: &Trust) -> anyhow::Result<()> {
    let node = crate::ipc::node::<S>()?;
    let inst = instance;
    let classes = outlets.classes;
    // The observer's buffers (about 2.5 s): this thread runs at normal priority beside the
    // real-time stages and must not lose what the lab records while it waits for a core.
    let pred = match outlets.prediction {
        Some(_) => Some(Inbox::new(observer_subscriber::<S, Predictions>(&node, inst)?, &trust.prediction, trust)),
        None => None,
    };
    let vote = match outlets.vote {
        Some(_) => Some(Inbox::new(observer_subscriber::<S, Votes>(&node, inst)?, &trust.vote, trust)),
        None => None,
    };
    let cmd = match outlets.command {
        Some(_) => Some(Inbox::new(observer_subscriber::<S, Commands>(&node, inst)?, &trust.command, trust)),
        None => None,
    };
    let cmd_ready = listener(&topic_ready::<S, Commands>(&node, inst, Open::Existing)?)?;
    // Subscribers and listeners only: their publishers connect to them.
    if !gate.pass(stop, || Ok(()))? {
        return Ok(());
    }
    let mut sample = [0.0f32; 1 + MAX_CLASSES];
    super::mark_stage_thread();
    while !stop.load(Ordering::Relaxed) {
        wait(&cmd_ready, IDLE_WAIT)?;
        if let (Some(inbox), Some(out)) = (&pred, &outlets.prediction) {
            while let Some(r) = inbox.receive(|p| p.check(classes))? {
                let Received::Valid(p) = r else {
                    outlets.refused.fetch_add(1, Ordering::Relaxed);
                    continue;
                };
                if p.fault == 0 {
                    sample[0] = p.class as f32;
                    sample[1..=classes].copy_from_slice(&p.probabilities[..classes]);
                } else {
                    sample[0] = -1.0;
                    sample[1..=classes].fill(f32::NAN);
                }
                outlets.push(out, &sample[..=classes], outlets.stamp(p.window_seq, p.ingest_ns));
            }
        }
        if let (Some(inbox), Some(out)) = (&vote, &outlets.vote) {
            while let Some(r) = inbox.receive(|v| v.check(classes))? {
                let Received::Valid(v) = r else {
                    outlets.refused.fetch_add(1, Ordering::Relaxed);
                    continue;
                };
                outlets.push(out, &[v.class as f32, v.majority as f32], outlets.stamp(v.window_seq, v.ingest_ns));
            }
        }
        if let (Some(inbox), Some(out)) = (&cmd, &outlets.command) {
            while let Some(r) = inbox.receive(Command::check)? {
                let Received::Valid(c) = r else {
                    outlets.refused.fetch_add(1, Ordering::Relaxed);
                    continue;
                };
                let f = c.fingers;
                outlets.push(out, &[f[0], f[1], f[2], f[3], f[4], c.fault as f32], outlets.stamp(c.window_seq, c.ingest_ns));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::nominal_rate;

    #[test]
    fn a_fixed_hop_is_a_regular_rate_and_the_automatic_hop_an_irregular_one() {
        assert_eq!(nominal_rate(200, 2000.0, false), (10.0, "200".to_string()));
        // The automatic hop changes while running: no nominal rate is true for the whole stream.
        assert_eq!(nominal_rate(20, 2000.0, true), (0.0, "auto (started at 20)".to_string()));
    }
}
