//! The fixed-size `#[repr(C)]` payloads published on the daemon's iceoryx2 services.
//!
//! | service (`emg_hand/<instance>/...`) | payload | published by | rate |
//! |---|---|---|---|
//! | `raw` | [`RawFrames`] | source stage | every 10 ms chunk (20 frames at 2 kHz) |
//! | `prediction` | [`Prediction`] | inference stage | every hop |
//! | `vote` | [`Vote`] | decision stage | every hop |
//! | `command` | [`Command`] | decision stage (a finger command, or a fault: the hand goes safe) | every hop |
//! | `hand` | [`HandState`] | hand stage | every control period (`hal.period_ms`, 5 ms) |
//! | `control` | [`Control`] | another process (`daemon control reload`) | read only with `ipc.control = true` |
//! | `health` | [`Health`] | inference stage (once a second and on signal faults), hand stage (stalls, hand errors) | see [`Health`] |
//!
//! Times are `CLOCK_MONOTONIC` nanoseconds ([`crate::os::now_ns`]), comparable across processes
//! on one machine.

use iceoryx2::prelude::ZeroCopySend;

/// Frames per raw payload.
pub const CHUNK_FRAMES: usize = 20;
/// Maximum channels.
pub const MAX_CHANNELS: usize = 8;
/// Maximum classes.
pub const MAX_CLASSES: usize = 32;

/// A chunk of raw EMG.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct RawFrames {
    /// Sequence number of the first frame.
    pub seq: u64,
    /// Stream timestamp of the first frame, ns from the stream's start.
    pub stream_ns: u64,
    /// Monotonic time the chunk was published.
    pub published_ns: u64,
    /// Frames per second of the stream (the source's `StreamInfo`).
    pub sample_rate_hz: f64,
    /// Frames used (<= CHUNK_FRAMES).
    pub frames: u32,
    /// Channels used (<= MAX_CHANNELS).
    pub channels: u32,
    /// Samples, channels-last, mV.
    pub data: [f32; CHUNK_FRAMES * MAX_CHANNELS],
    /// True gesture per frame (simulation), -1 for none.
    pub labels: [i16; CHUNK_FRAMES],
}

/// One CNN decision.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct Prediction {
    /// Sequence number of the window's last frame.
    pub window_seq: u64,
    /// Stream time of the window's last frame, ns.
    pub stream_ns: u64,
    /// When the window's last frame reached the daemon (monotonic ns).
    pub ingest_ns: u64,
    /// When the inference stage took the window's last chunk from `raw` (monotonic ns):
    /// `received_ns - ingest_ns` is the IPC hop and the stage's wake-up.
    pub received_ns: u64,
    /// Time the engine took for this window, ns (0 for a window not classified).
    pub compute_ns: u64,
    /// Of that, the time the engine's thread was not running, ns ...
    pub off_cpu_ns: u64,
    /// ... and of that, the time another thread had its core (`u64::MAX`: not known) ...
    pub preempted_ns: u64,
    /// ... and the time it slept waiting for the engine's other threads.
    pub asleep_ns: u64,
    /// When the prediction was published.
    pub published_ns: u64,
    /// Arg-max class.
    pub class: u32,
    /// Classes used.
    pub classes: u32,
    /// True gesture of the window's last frame, -1 for none.
    pub truth: i32,
    /// 0 when classified; otherwise the [`FaultKind`] code of the signal check the window
    /// failed (not classified: `class` and `probabilities` are unused, the decision stage
    /// empties its FIFO and commands the safe state).
    pub fault: u32,
    /// Channel of the signal fault, or -1.
    pub fault_channel: i32,
    /// Probabilities.
    pub probabilities: [f32; MAX_CLASSES],
}

impl RawFrames {
    /// Why this chunk cannot be used by a stream of `channels` channels, if it cannot.
    pub fn check(&self, channels: usize, sample_rate_hz: f64) -> Result<(), &'static str> {
        if self.sample_rate_hz.to_bits() != sample_rate_hz.to_bits() {
            return Err("raw chunk: sample rate differs from the stream's");
        }
        if self.frames == 0 || self.frames as usize > CHUNK_FRAMES {
            return Err("raw chunk: frames outside 1..=CHUNK_FRAMES");
        }
        if self.channels as usize != channels {
            return Err("raw chunk: channel count differs from the stream's");
        }
        Ok(())
    }
}

impl Prediction {
    /// Why this prediction cannot be used by a model of `classes` classes, if it cannot.
    pub fn check(&self, classes: usize) -> Result<(), &'static str> {
        if self.fault != 0 {
            return match FaultKind::try_from_code(self.fault) {
                Some(FaultKind::FlatLine | FaultKind::Saturation | FaultKind::NotANumber) => Ok(()),
                _ => Err("prediction: unknown signal fault code"),
            };
        }
        if self.classes as usize != classes {
            return Err("prediction: class count differs from the model's");
        }
        if self.class as usize >= classes {
            return Err("prediction: class out of range");
        }
        if self.probabilities[..classes].iter().any(|p| !p.is_finite() || *p < 0.0 || *p > 1.0 + 1e-4) {
            return Err("prediction: probabilities not finite or outside [0, 1]");
        }
        Ok(())
    }
}

impl Command {
    /// Why this command cannot drive a hand, if it cannot.
    pub fn check(&self) -> Result<(), &'static str> {
        if self.fault != 0 {
            return FaultKind::try_from_code(self.fault).map(|_| ()).ok_or("command: unknown fault code");
        }
        if self.fingers.iter().any(|f| !f.is_finite() || *f < 0.0 || *f > 1.0) {
            return Err("command: finger values not finite or outside [0, 1]");
        }
        Ok(())
    }
}

impl Vote {
    /// Why this vote cannot be used with a model of `classes` classes, if it cannot.
    pub fn check(&self, classes: usize) -> Result<(), &'static str> {
        if self.class as usize >= classes {
            return Err("vote: class out of range");
        }
        if self.majority > 1 {
            return Err("vote: majority flag neither 0 nor 1");
        }
        if self.uncertain > 1 {
            return Err("vote: uncertain flag neither 0 nor 1");
        }
        Ok(())
    }
}

/// One voter decision.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct Vote {
    /// Window.
    pub window_seq: u64,
    /// Stream time.
    pub stream_ns: u64,
    /// Ingest time of the window's last frame.
    pub ingest_ns: u64,
    /// Voted class.
    pub class: u32,
    /// 1 if from a majority, 0 if the latest-class fallback.
    pub majority: u32,
    /// True gesture, -1 for none.
    pub truth: i32,
    /// 1 if the window was rejected with no rest class (the hand relaxed; `class` is its
    /// arg-max), else 0.
    pub uncertain: u32,
}

/// Finger commands from the look-up table, or a fault.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct Command {
    /// Window.
    pub window_seq: u64,
    /// Ingest time of the window's last frame.
    pub ingest_ns: u64,
    /// When the command was published.
    pub published_ns: u64,
    /// Stream time of the window's last frame, ns.
    pub stream_ns: u64,
    /// Finger commands in [0, 1].
    pub fingers: [f32; 5],
    /// 0 = normal command; otherwise a [`FaultKind`] code: the hand must enter its safe state.
    pub fault: u32,
}

/// What the hand stage did.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct HandState {
    /// Monotonic time.
    pub time_ns: u64,
    /// Ingest time of the window behind the last command (0 if none).
    pub ingest_ns: u64,
    /// When the last command applied was published by the decision stage (0 if none).
    pub command_ns: u64,
    /// When the hand stage wrote it to the hand (after the limiter).
    pub applied_ns: u64,
    /// Output sent to the actuators (after the limiter).
    pub output: [f32; 5],
    /// Positions read back.
    pub positions: [f32; 5],
    /// 0 = active, 1 = safe state (watchdog), 2 = safe state (fault), 3 = safe state (startup),
    /// 4 = safe state (the daemon stopped: the last state it publishes).
    pub safe: u32,
    /// Hand errors since start.
    pub hand_errors: u32,
}

/// Signal and stage faults.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum FaultKind {
    /// No fault.
    None = 0,
    /// A channel is flat (disconnected or shorted).
    FlatLine = 1,
    /// A channel sits at the amplifier rail.
    Saturation = 2,
    /// NaN or infinite samples.
    NotANumber = 3,
    /// No samples within the timeout.
    SourceStall = 4,
    /// A stage stopped producing.
    StageStall = 5,
    /// The hand reported an error.
    Hand = 6,
    /// The source failed to read (a bus error on the EMG board).
    SourceError = 7,
    /// The model gave a NaN or infinite output on a window that passed the signal checks.
    ModelOutput = 8,
}

impl FaultKind {
    /// From a payload code; unknown codes read as `None` (for display only: validation uses
    /// [`FaultKind::try_from_code`]).
    pub fn from_code(c: u32) -> FaultKind {
        FaultKind::try_from_code(c).unwrap_or(FaultKind::None)
    }
    /// From a payload code, `None` for a code that names no fault kind.
    pub fn try_from_code(c: u32) -> Option<FaultKind> {
        Some(match c {
            0 => FaultKind::None,
            1 => FaultKind::FlatLine,
            2 => FaultKind::Saturation,
            3 => FaultKind::NotANumber,
            4 => FaultKind::SourceStall,
            5 => FaultKind::StageStall,
            6 => FaultKind::Hand,
            7 => FaultKind::SourceError,
            8 => FaultKind::ModelOutput,
            _ => return None,
        })
    }
    /// Name for logs and recordings.
    pub fn name(self) -> &'static str {
        match self {
            FaultKind::None => "none",
            FaultKind::FlatLine => "flat line",
            FaultKind::Saturation => "saturation",
            FaultKind::NotANumber => "not a number",
            FaultKind::SourceStall => "source stall",
            FaultKind::StageStall => "stage stall",
            FaultKind::Hand => "hand error",
            FaultKind::SourceError => "source error",
            FaultKind::ModelOutput => "model output not finite",
        }
    }
}

/// Which stage a [`Health`] message speaks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum Stage {
    /// The sample source.
    Source = 0,
    /// Windowing, signal checks, CNN.
    Inference = 1,
    /// Voter and look-up table.
    Decision = 2,
    /// Limiter, safe state, the hand.
    Hand = 3,
}

impl Stage {
    /// The stage of a payload code.
    pub fn from_code(c: u32) -> Option<Stage> {
        [Stage::Source, Stage::Inference, Stage::Decision, Stage::Hand].into_iter().find(|s| *s as u32 == c)
    }
    /// Name for logs and recordings.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Source => "source",
            Stage::Inference => "inference",
            Stage::Decision => "decision",
            Stage::Hand => "hand",
        }
    }
}

/// Health and metrics. The inference stage publishes one every second (metrics, `fault` = its
/// current signal fault) and one at every change of its fault; the hand stage publishes one when
/// it enters or leaves a safe state for a stall (`fault` = source or stage stall, `stalled` =
/// the [`Stage`] that stopped producing) or a hand error. Each publishing stage's faults are
/// independent: a subscriber tracks them per `stage`.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct Health {
    /// Monotonic time.
    pub time_ns: u64,
    /// Windows classified since start.
    pub windows: u64,
    /// Windows not classified because inference fell behind (a newer window was due, or the
    /// window was already a hop old when the engine was free: its command would be late).
    pub dropped_windows: u64,
    /// Raw chunks lost (sequence gaps seen by the inference stage).
    pub dropped_chunks: u64,
    /// Current fault of the publishing stage, as a [`FaultKind`] code (0 for none).
    pub fault: u32,
    /// Channel of a signal fault, or -1.
    pub channel: i32,
    /// The publishing [`Stage`].
    pub stage: u32,
    /// For a stall: the [`Stage`] that stopped producing; otherwise `u32::MAX`.
    pub stalled: u32,
    /// Inference time of the last window, us.
    pub infer_us: f32,
    /// Padding.
    pub _pad: u32,
    /// IPC messages the stages refused since start: sent by a publisher other than the
    /// daemon's own (a forged command, chunk or prediction), or malformed.
    pub rejected: u64,
    /// The low 64 bits of the last foreign publisher's iceoryx2 id, 0 if none.
    pub foreign_publisher: u64,
    /// Commands that reached the hand after the next window was due (one hop after their
    /// window's last sample came in), since start.
    pub late_commands: u64,
    /// The last complete minute of the run (counted from the start), or `u32::MAX` before the
    /// first minute ends; the three `minute_*` fields are its counts.
    pub minute: u32,
    /// Padding.
    pub _pad2: u32,
    /// Windows classified in [`Health::minute`].
    pub minute_windows: u64,
    /// Windows dropped in [`Health::minute`].
    pub minute_dropped: u64,
    /// Late commands in [`Health::minute`].
    pub minute_late: u64,
    /// Model reloads swapped in since start (SIGHUP, `daemon control reload`): a tool that asked
    /// for a reload sees it done here.
    pub reloads: u64,
    /// Model reloads refused since start (the file failed its checks; the running model stayed).
    pub reload_failures: u64,
    /// `sent_ns` of the latest [`Control`] reload request whose reload has finished, 0 if none:
    /// the answer to that request (and to every earlier one taken in the same reload).
    pub control_answered_ns: u64,
    /// 1 if that reload was refused, 0 if it swapped the model in.
    pub control_refused: u32,
    /// The hop in force, samples (0 from a stage other than inference).
    pub hop: u32,
    /// The first sample of the hop in force: 0 for the hop the daemon started with, else where
    /// the automatic hop last changed (windows ending there or later take it).
    pub hop_from: u64,
    /// The first sample of the chunk after the decision of that change.
    pub hop_decided_at: u64,
    /// How the last change went: 0 none, 1 lengthened, 2 shortened.
    pub hop_change: u32,
    /// The engine's median time per window over the span that decided it, us.
    pub hop_engine_us: f32,
    /// Windows dropped or late in that span ...
    pub hop_missed: u64,
    /// ... of these windows.
    pub hop_windows: u64,
    /// The engine's time off its CPU since start, as `stage::off_cpu::OffCpu::fields`.
    pub off_cpu: [u64; 5],
    /// The same in [`Health::minute`].
    pub minute_off_cpu: [u64; 5],
}

impl Health {
    /// A message from `stage` with no metrics.
    pub fn event(stage: Stage, fault: FaultKind, channel: i32, stalled: Option<Stage>) -> Health {
        Health {
            time_ns: crate::os::now_ns(),
            windows: 0,
            dropped_windows: 0,
            dropped_chunks: 0,
            fault: fault as u32,
            channel,
            stage: stage as u32,
            stalled: stalled.map_or(u32::MAX, |s| s as u32),
            infer_us: 0.0,
            _pad: 0,
            rejected: 0,
            foreign_publisher: 0,
            late_commands: 0,
            minute: u32::MAX,
            _pad2: 0,
            minute_windows: 0,
            minute_dropped: 0,
            minute_late: 0,
            reloads: 0,
            reload_failures: 0,
            control_answered_ns: 0,
            control_refused: 0,
            hop: 0,
            hop_from: 0,
            hop_decided_at: 0,
            hop_change: 0,
            hop_engine_us: 0.0,
            hop_missed: 0,
            hop_windows: 0,
            off_cpu: crate::stage::off_cpu::OffCpu::UNKNOWN.fields(),
            minute_off_cpu: crate::stage::off_cpu::OffCpu::UNKNOWN.fields(),
        }
    }
}

/// A control command to the daemon, heeded only when `ipc.control = true`.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
pub struct Control {
    /// When it was sent (monotonic ns).
    pub sent_ns: u64,
    /// [`Control::RELOAD_MODEL`].
    pub kind: u32,
    /// Padding.
    pub _pad: u32,
}

impl Control {
    /// Re-read `model.path`, validate it off the hot path and swap it in (what SIGHUP does).
    pub const RELOAD_MODEL: u32 = 1;
}
