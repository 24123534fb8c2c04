//! One writer for every diagnostic line of the process: the `log` facade (the library crates'
//! and the daemon's `log::warn!` ...) and iceoryx2's own logger both end here.
//!
//! Lines go through a bounded queue to a thread of their own that writes standard error, so a
//! closed, full or blocked stderr (`2>/dev/full`, a reader gone, a stalled journald pipe) loses
//! lines, counted, and never panics or stalls the stage that logged. Log lines meant for
//! standard output ([`out_line`]) fall back to this writer when stdout cannot be written.

use std::io::Write;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::OnceLock;
use std::time::Duration;

/// Lines the queue holds before new ones are dropped (counted in [`lost_lines`]).
const QUEUE_LINES: usize = 1024;

enum Msg {
    Line(String),
    Flush(SyncSender<()>),
}

struct Writer {
    tx: Option<SyncSender<Msg>>,
    /// Lines dropped with the queue full, or whose write to stderr failed.
    lost: AtomicU64,
}

static WRITER: OnceLock<Writer> = OnceLock::new();

fn writer() -> &'static Writer {
    WRITER.get_or_init(|| {
        let (tx, rx) = mpsc::sync_channel(QUEUE_LINES);
        let spawned = std::thread::Builder::new().name("diag".into()).spawn(move || drain(rx));
        // Without the thread (no threads left) lines are written in place, errors ignored.
        Writer { tx: spawned.ok().map(|_| tx), lost: AtomicU64::new(0) }
    })
}

fn drain(rx: Receiver<Msg>) {
    for m in rx {
        match m {
            Msg::Line(l) => write_stderr(&l),
            Msg::Flush(ack) => {
                let _ = ack.try_send(());
            }
        }
    }
}

fn write_stderr(line: &str) {
    let mut e = std::io::stderr().lock();
    if writeln!(e, "{line}").and_then(|()| e.flush()).is_err() {
        if let Some(w) = WRITER.get() {
            w.lost.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Queues one diagnostic line for standard error; never blocks, never panics.
pub fn err_line(line: String) {
    let w = writer();
    match &w.tx {
        Some(tx) => match tx.try_send(Msg::Line(line)) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                w.lost.fetch_add(1, Ordering::Relaxed);
            }
        },
        None => write_stderr(&line),
    }
}

/// Writes one log line to standard output, or, where stdout cannot be written (closed, full),
/// to the diagnostic writer, so that a closing summary reaches whichever stream still works.
pub fn out_line(line: std::fmt::Arguments<'_>) {
    let mut o = std::io::stdout().lock();
    if writeln!(o, "{line}").and_then(|()| o.flush()).is_err() {
        drop(o);
        err_line(line.to_string());
    }
}

/// Waits up to `limit` for the queued lines to be written (before the process exits).
pub fn flush(limit: Duration) {
    let Some(tx) = &writer().tx else { return };
    let (ack_tx, ack_rx) = mpsc::sync_channel(1);
    if tx.try_send(Msg::Flush(ack_tx)).is_ok() {
        let _ = ack_rx.recv_timeout(limit);
    }
}

/// Lines lost: dropped because the queue was full, or whose write to stderr failed.
pub fn lost_lines() -> u64 {
    WRITER.get().map_or(0, |w| w.lost.load(Ordering::Relaxed))
}

struct Facade;

impl log::Log for Facade {
    fn enabled(&self, m: &log::Metadata<'_>) -> bool {
        m.level() <= log::max_level()
    }

    fn log(&self, r: &log::Record<'_>) {
        if self.enabled(r.metadata()) {
            err_line(r.args().to_string());
        }
    }

    fn flush(&self) {
        flush(Duration::from_millis(500));
    }
}

struct Iceoryx;

impl iceoryx2_log::Log for Iceoryx {
    fn log(&self, level: iceoryx2_log::LogLevel, origin: std::fmt::Arguments<'_>, msg: std::fmt::Arguments<'_>) {
        err_line(format!("iceoryx2 {level:?}: {origin}: {msg}"));
    }
}

static FACADE: Facade = Facade;
static ICEORYX: Iceoryx = Iceoryx;

/// Points standard input, output and error at `/dev/null` where they are closed (`2>&-`), before
/// anything else is opened: else the next file opened (a recording, a shared-memory segment)
/// would take descriptor 1 or 2 and receive the log lines.
pub fn reopen_closed_std_fds() {
    for fd in 0..=2 {
        // SAFETY: fcntl(F_GETFD) only queries the descriptor.
        if unsafe { libc::fcntl(fd, libc::F_GETFD) } == -1 {
            // SAFETY: open(2) of a constant path; the lowest free descriptor, `fd`, is taken.
            let _ = unsafe { libc::open(c"/dev/null".as_ptr(), libc::O_RDWR) };
        }
    }
}

/// Routes the `log` facade and iceoryx2's logger through this writer (once, at the start of
/// `main`); `level` is the most detailed level kept.
pub fn init(level: log::LevelFilter) {
    if log::set_logger(&FACADE).is_ok() {
        log::set_max_level(level);
    }
    iceoryx2_log::set_logger(&ICEORYX);
}
