//! The pipeline's stages, one per file, each a thread generic over the iceoryx2 service type
//! `S`: [`source`] -> `raw` -> [`inference`] -> `prediction` -> [`decision`] -> `command` ->
//! [`hand`]. `crate::pipeline::run_pipeline` builds what they need, spawns and supervises them.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use crate::payload::{FaultKind, Stage};

pub mod deadlines;
pub mod decision;
pub mod fault;
pub mod gate;
pub mod hand;
pub mod inference;
pub mod lsl_out;
pub mod off_cpu;
pub mod source;

pub use crate::ipc::LOANS;
pub use decision::decision_stage;
pub use fault::{InjectedFault, SlowEngine};
pub use gate::Gate;
pub use hand::{force_safe, hand_stage, HandSettings, SHUTDOWN_RAMP};
pub use inference::inference_stage;
pub use source::source_stage;

thread_local! {
    static STAGE_THREAD: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Whether the calling thread is a pipeline stage past its start-up (ports created, buffers
/// allocated). Reading it never allocates, so a counting allocator can use it to prove that the
/// steady state allocates nothing (`tests/steady_state_alloc.rs`).
pub fn on_stage_thread() -> bool {
    STAGE_THREAD.with(|s| s.get())
}

pub(crate) fn mark_stage_thread() {
    STAGE_THREAD.with(|s| s.set(true));
}

/// How long a stage waiting for input blocks before it looks at its stop flag again.
pub(crate) const IDLE_WAIT: Duration = Duration::from_millis(20);

/// Counters shared with the monitor (read off the hot path).
#[derive(Debug, Default)]
pub struct Counters {
    /// Windows classified.
    pub windows: AtomicU64,
    /// Windows not classified because inference fell behind: a newer one was already due, or
    /// the window was a hop old when the engine got to it and a newer chunk was waiting.
    pub dropped_windows: AtomicU64,
    /// Commands that reached the hand after the next window was due (counted by the hand stage).
    pub late_commands: AtomicU64,
    /// Raw chunks missing (sequence gaps).
    pub dropped_chunks: AtomicU64,
    /// Last inference time, ns.
    pub infer_ns: AtomicU64,
    /// Model reloads swapped in.
    pub reloads: AtomicU64,
    /// Model reloads refused (bad file).
    pub reload_failures: AtomicU64,
    /// `sent_ns` of the latest `control` reload request whose reload has finished (0: none);
    /// written after [`Counters::control_refused`].
    pub control_answered_ns: AtomicU64,
    /// Whether that reload was refused.
    pub control_refused: AtomicBool,
    /// When the source stage last published samples (monotonic ns), for stall detection.
    pub source_ns: AtomicU64,
    /// When the inference stage last finished a window.
    pub inference_ns: AtomicU64,
    /// When the decision stage last published a command.
    pub decision_ns: AtomicU64,
    /// Set by the hand stage once the hand is in its safe state after `stop`.
    pub stopped_safe: AtomicBool,
    /// The watchdog timeout in force, ns (0: the one the hand stage started with). A model reload
    /// that changes the engine's work per window changes the automatic one; the hand stage
    /// takes it up on its next period.
    pub watchdog_ns: AtomicU64,
    /// The hop in force, ns (0: the one the daemon started with): the automatic hop changes it
    /// while running; the hand stage counts late commands against it, and an automatic
    /// watchdog is at least two of it plus 5 ms.
    pub hop_ns: AtomicU64,
    /// The engine's time off its CPU since start (the inference stage is the one writer).
    pub off_cpu: off_cpu::SharedOffCpu,
}

impl Counters {
    /// The running totals that deadlines are accounted from.
    pub fn totals(&self) -> deadlines::Totals {
        deadlines::Totals {
            windows: self.windows.load(Ordering::Relaxed),
            dropped: self.dropped_windows.load(Ordering::Relaxed),
            late: self.late_commands.load(Ordering::Relaxed),
            off_cpu: self.off_cpu.load(),
        }
    }
}

/// Which stage stopped producing, judged from the progress stamps: the first one (upstream
/// first) whose last output is older than `watchdog_ns`.
pub fn stalled_stage(counters: &Counters, now: u64, watchdog_ns: u64) -> (FaultKind, Stage) {
    let stale = |a: &AtomicU64| now.saturating_sub(a.load(Ordering::Relaxed)) > watchdog_ns;
    if stale(&counters.source_ns) {
        (FaultKind::SourceStall, Stage::Source)
    } else if stale(&counters.inference_ns) {
        (FaultKind::StageStall, Stage::Inference)
    } else {
        (FaultKind::StageStall, Stage::Decision)
    }
}
