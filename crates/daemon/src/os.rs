//! What the daemon asks of the operating system: signals, real-time scheduling, sd_notify, the
//! monotonic clock, and a private place for its shared memory.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::config;

static RELOAD: AtomicBool = AtomicBool::new(false);
static SHUTDOWN: AtomicBool = AtomicBool::new(false);

/// Asks the running pipeline to reload its model file (what SIGHUP does).
pub fn request_reload() {
    RELOAD.store(true, Ordering::SeqCst);
}

/// Takes a pending reload request.
pub(crate) fn take_reload() -> bool {
    RELOAD.swap(false, Ordering::SeqCst)
}

/// Forgets a reload requested before the pipeline started.
pub(crate) fn clear_reload() {
    RELOAD.store(false, Ordering::SeqCst);
}

/// Whether SIGINT or SIGTERM asked the process to stop (or [`request_shutdown`]).
pub fn shutdown_requested() -> bool {
    SHUTDOWN.load(Ordering::SeqCst)
}

/// What SIGTERM does: the pipeline puts the hand in its safe state, closes the recording, prints
/// its summary and returns.
pub fn request_shutdown() {
    SHUTDOWN.store(true, Ordering::SeqCst);
}

extern "C" fn on_signal(sig: libc::c_int) {
    // Async-signal-safe: one atomic store each.
    if sig == libc::SIGHUP {
        RELOAD.store(true, Ordering::SeqCst);
    } else {
        SHUTDOWN.store(true, Ordering::SeqCst);
    }
}

/// SIGHUP reloads the model, SIGINT / SIGTERM stop the pipeline cleanly, job-control signals
/// (SIGTSTP, SIGCONT, ...) do what a terminal user expects. Handlers use `SA_RESTART`, and every
/// wait in the daemon treats an interruption as a spurious wake-up, so no signal ends a stage.
///
/// iceoryx2 installs its own handlers for SIGINT, SIGTERM, SIGCONT, SIGTSTP and others the first
/// time it touches shared memory (without `SA_RESTART`, which made SIGHUP and SIGSTOP / SIGCONT end
/// the daemon with `InterruptSignal`); its handler table is initialised here first, then replaced.
pub fn install_signal_handlers() {
    let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();
    // SAFETY: sigaction with a zeroed struct, a handler that only stores to atomics, and an
    // empty mask; SIG_DFL for the others.
    unsafe {
        let mut sa: libc::sigaction = std::mem::zeroed();
        sa.sa_sigaction = on_signal as *const () as libc::sighandler_t;
        sa.sa_flags = libc::SA_RESTART;
        libc::sigemptyset(&mut sa.sa_mask);
        for s in [libc::SIGHUP, libc::SIGINT, libc::SIGTERM] {
            libc::sigaction(s, &sa, std::ptr::null_mut());
        }
        let mut dfl: libc::sigaction = std::mem::zeroed();
        dfl.sa_sigaction = libc::SIG_DFL;
        libc::sigemptyset(&mut dfl.sa_mask);
        for s in [libc::SIGCONT, libc::SIGTSTP, libc::SIGTTIN, libc::SIGTTOU, libc::SIGQUIT] {
            libc::sigaction(s, &dfl, std::ptr::null_mut());
        }
    }
}

/// The real user id of this process.
pub fn uid() -> u32 {
    // SAFETY: getuid cannot fail.
    unsafe { libc::getuid() }
}

/// A directory only this user can enter, for iceoryx2's files: `$XDG_RUNTIME_DIR/emg-hand` when
/// that is this user's, else `/tmp/emg-hand-<uid>`. Created mode 0700; an existing one must be a
/// real directory (not a link) owned by this user with no group or other permissions, else the
/// start fails naming it.
pub fn private_runtime_dir() -> anyhow::Result<PathBuf> {
    use std::os::unix::fs::{DirBuilderExt, MetadataExt, PermissionsExt};
    let uid = uid();
    let base = std::env::var_os("XDG_RUNTIME_DIR")
        .map(PathBuf::from)
        .filter(|d| std::fs::symlink_metadata(d).is_ok_and(|m| m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o077 == 0));
    let dir = match base {
        Some(b) => b.join("emg-hand"),
        None => std::env::temp_dir().join(format!("emg-hand-{uid}")),
    };
    match std::fs::DirBuilder::new().mode(0o700).create(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => anyhow::bail!("creating the private directory {} for shared-memory files: {e}", dir.display()),
    }
    let m = std::fs::symlink_metadata(&dir).map_err(|e| anyhow::anyhow!("{}: {e}", dir.display()))?;
    if !m.is_dir() || m.file_type().is_symlink() {
        anyhow::bail!("{} is not a directory (a link or file put there by someone else?); remove it", dir.display());
    }
    if m.uid() != uid {
        anyhow::bail!("{} belongs to uid {}, not to this user (uid {uid}): another user may be squatting it; remove it", dir.display(), m.uid());
    }
    if m.permissions().mode() & 0o077 != 0 {
        anyhow::bail!("{} has mode {:o}: other users could reach the daemon's files; chmod 700 it", dir.display(), m.permissions().mode() & 0o777);
    }
    Ok(dir)
}

/// Checks iceoryx2's POSIX shared-memory files of this user's prefix (`/dev/shm/iox2_emg<uid>_*`):
/// one owned by another user is refused (it could feed or block the daemon), and any with group
/// or other permissions is narrowed to 0600. iceoryx2 creates one segment (`*.global_mgmt`, its
/// node counter) world-writable by design; another user who wrote into it stopped every later
/// start (`UnableToGenerateUniqueNodeId`).
pub fn check_shared_memory() -> anyhow::Result<()> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let uid = uid();
    let prefix = format!("iox2_emg{uid}_");
    let Ok(entries) = std::fs::read_dir("/dev/shm") else { return Ok(()) };
    for e in entries.flatten() {
        let name = e.file_name();
        if !name.to_string_lossy().starts_with(&prefix) {
            continue;
        }
        let path = e.path();
        let Ok(m) = std::fs::symlink_metadata(&path) else { continue };
        if m.uid() != uid {
            anyhow::bail!("shared-memory file {} belongs to uid {}, not to this user (uid {uid}): another user may be interfering with the daemon; remove it (as root)", path.display(), m.uid());
        }
        if m.permissions().mode() & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600)).map_err(|e| anyhow::anyhow!("narrowing {} to mode 600: {e}", path.display()))?;
        }
    }
    Ok(())
}

/// Applies the real-time options to the calling thread; returns one warning per option the
/// system refused.
pub fn apply_realtime(rt: &config::RealtimeConfig, pin: bool) -> Vec<String> {
    let mut warnings = Vec::new();
    if rt.sched_fifo {
        let param = libc::sched_param { sched_priority: rt.priority };
        // SAFETY: plain syscall on the calling thread (pid 0) with a valid parameter struct.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            warnings.push(format!("SCHED_FIFO priority {} not permitted ({}); running with normal scheduling (needs root or CAP_SYS_NICE)", rt.priority, std::io::Error::last_os_error()));
        }
    }
    if pin && !rt.cpus.is_empty() {
        // SAFETY: cpu_set_t is plain data; CPU_SET indexes within it (cpus < 1024 is validated).
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for &c in &rt.cpus {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            warnings.push(format!("pinning to CPUs {:?} refused ({})", rt.cpus, std::io::Error::last_os_error()));
        }
    }
    warnings
}

/// Tells systemd (if it started us with `Type=notify`) something: `READY=1`, `WATCHDOG=1`.
pub fn sd_notify(state: &str) {
    let Some(path) = std::env::var_os("NOTIFY_SOCKET") else { return };
    let Ok(sock) = std::os::unix::net::UnixDatagram::unbound() else { return };
    let _ = sock.send_to(state.as_bytes(), path);
}

/// `CLOCK_MONOTONIC` in nanoseconds.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the struct we pass; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
