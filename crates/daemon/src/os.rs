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

/// Whether SIGINT, SIGTERM or SIGQUIT asked the process to stop (or [`request_shutdown`]).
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

/// SIGHUP reloads the model, SIGINT / SIGTERM / SIGQUIT stop the pipeline cleanly (SIGQUIT's
/// default, a core dump, would leave the hand where it was: `Ctrl-\` in a terminal stops it
/// like Ctrl-C), job-control signals (SIGTSTP, SIGCONT, ...) do what a terminal user expects.
/// Handlers use `SA_RESTART`, and every wait in the daemon treats an interruption as a spurious
/// wake-up, so no signal ends a stage.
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
        for s in [libc::SIGHUP, libc::SIGINT, libc::SIGTERM, libc::SIGQUIT] {
            libc::sigaction(s, &sa, std::ptr::null_mut());
        }
        let mut dfl: libc::sigaction = std::mem::zeroed();
        dfl.sa_sigaction = libc::SIG_DFL;
        libc::sigemptyset(&mut dfl.sa_mask);
        for s in [libc::SIGCONT, libc::SIGTSTP, libc::SIGTTIN, libc::SIGTTOU] {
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
    let base = std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from).filter(|d| std::fs::symlink_metadata(d).is_ok_and(|m| m.is_dir() && m.uid() == uid && m.permissions().mode() & 0o077 == 0));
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

/// The role of a pipeline thread in the real-time layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// The engine: its own CPUs, the lowest real-time priority (nothing else runs there).
    Inference,
    /// The engine's second thread (`model.threads` > 1): the other CPUs, at the engine's
    /// priority, below every stage there (they preempt it) and above anything at normal
    /// priority (a busy process does not take its share of the window).
    EngineWorker,
    /// Voter and look-up table.
    Decision,
    /// The sample source.
    Source,
    /// The hand's control loop: the highest priority.
    Hand,
    /// Monitor, recorder, model loader: the other CPUs, normal priority.
    Observer,
}

impl Role {
    fn priority_offset(self) -> Option<i32> {
        match self {
            Role::Inference | Role::EngineWorker => Some(0),
            Role::Decision => Some(1),
            Role::Source => Some(2),
            Role::Hand => Some(3),
            Role::Observer => None,
        }
    }
}

type CpuSet = libc::cpu_set_t;

fn cpus_of(set: &CpuSet) -> Vec<usize> {
    // SAFETY: CPU_ISSET reads within the set for indexes below CPU_SETSIZE.
    (0..libc::CPU_SETSIZE as usize).filter(|&c| unsafe { libc::CPU_ISSET(c, set) }).collect()
}

fn set_of(cpus: &[usize]) -> CpuSet {
    // SAFETY: cpu_set_t is plain data; CPU_SET is called only below CPU_SETSIZE.
    unsafe {
        let mut set: CpuSet = std::mem::zeroed();
        for &c in cpus.iter().filter(|&&c| c < libc::CPU_SETSIZE as usize) {
            libc::CPU_SET(c, &mut set);
        }
        set
    }
}

fn thread_affinity() -> Option<CpuSet> {
    // SAFETY: sched_getaffinity writes at most size_of::<CpuSet>() bytes into the set.
    unsafe {
        let mut set: CpuSet = std::mem::zeroed();
        (libc::sched_getaffinity(0, std::mem::size_of::<CpuSet>(), &mut set) == 0).then_some(set)
    }
}

fn set_thread_affinity(set: &CpuSet) -> std::io::Result<()> {
    // SAFETY: plain syscall on the calling thread with a valid set.
    if unsafe { libc::sched_setaffinity(0, std::mem::size_of::<CpuSet>(), set) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// The pipeline's threads, cores and priorities (DESIGN.md, "Real time on two cores"), planned
/// once from `[realtime]` and the CPUs this process may use, and applied by each thread to
/// itself. What the system refuses is said once, on standard error, and the daemon runs on
/// best-effort.
#[derive(Debug)]
pub struct Layout {
    rt: config::RealtimeConfig,
    engine: Option<Vec<usize>>,
    others: Option<Vec<usize>>,
    warned_fifo: AtomicBool,
    warned_pin: AtomicBool,
}

impl Layout {
    /// Plans the layout for the CPUs the calling thread may use.
    pub fn plan(rt: &config::RealtimeConfig) -> Layout {
        let allowed = thread_affinity().map(|s| cpus_of(&s)).unwrap_or_default();
        let mut notes = Vec::new();
        let (mut engine, mut others) = (None, None);
        if rt.pin {
            let wanted: Vec<usize> = if rt.cpus.is_empty() { allowed.last().copied().into_iter().collect() } else { rt.cpus.clone() };
            let outside: Vec<usize> = wanted.iter().copied().filter(|c| !allowed.contains(c)).collect();
            let rest: Vec<usize> = allowed.iter().copied().filter(|c| !wanted.contains(c)).collect();
            if !outside.is_empty() {
                notes.push(format!("realtime.cpus {outside:?} are not among the CPUs this process may use ({allowed:?}); no thread is pinned"));
            } else if allowed.len() < 2 {
                notes.push(format!("this process may use {} CPU ({allowed:?}): the engine cannot have a core of its own; no thread is pinned", allowed.len()));
            } else {
                engine = Some(wanted);
                // All CPUs named for the engine: the others share them.
                others = Some(if rest.is_empty() { allowed.clone() } else { rest });
            }
        }
        for n in notes {
            log::warn!("real time: {n}");
        }
        Layout { rt: rt.clone(), engine, others, warned_fifo: AtomicBool::new(false), warned_pin: AtomicBool::new(false) }
    }

    /// The engine's CPUs and the others', when pinning applies.
    pub fn cpus(&self) -> Option<(&[usize], &[usize])> {
        Some((self.engine.as_deref()?, self.others.as_deref()?))
    }

    /// One line for the live view and the recording: what the layout is.
    pub fn describe(&self) -> String {
        let pin = match self.cpus() {
            Some((e, o)) => format!("inference on CPU {e:?}, the rest on {o:?}"),
            None => "no pinning".into(),
        };
        let fifo = if self.rt.sched_fifo { format!("SCHED_FIFO {}..{} where permitted", self.rt.priority, self.rt.priority + 3) } else { "normal scheduling".into() };
        format!("{pin}; {fifo}")
    }

    /// Applies the layout to the calling thread: its CPUs and, for the stages, SCHED_FIFO at
    /// their priority. Returns whether everything asked for was granted.
    pub fn apply(&self, role: Role) -> bool {
        let mut ok = true;
        let cpus = match role {
            Role::Inference => self.engine.as_deref(),
            _ => self.others.as_deref(),
        };
        if let Some(cpus) = cpus {
            if let Err(e) = set_thread_affinity(&set_of(cpus)) {
                ok = false;
                if !self.warned_pin.swap(true, Ordering::Relaxed) {
                    log::warn!("real time: pinning threads to CPUs {cpus:?} refused ({e}); threads run where the system puts them");
                }
            }
        }
        if let (true, Some(offset)) = (self.rt.sched_fifo, role.priority_offset()) {
            let param = libc::sched_param { sched_priority: self.rt.priority + offset };
            // SAFETY: plain syscall on the calling thread (pid 0) with a valid parameter struct.
            if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
                ok = false;
                if !self.warned_fifo.swap(true, Ordering::Relaxed) {
                    log::warn!(
                        "real time: SCHED_FIFO not permitted ({}); the stages run at normal priority, best-effort (grant CAP_SYS_NICE or an rtprio limit, see DESIGN.md, or set realtime.sched_fifo = false to silence this)",
                        std::io::Error::last_os_error()
                    );
                }
            }
        }
        ok
    }

    /// Runs `make` on a short-lived thread laid out as [`Role::EngineWorker`] and returns what it
    /// made: an engine session built there starts its worker threads there, and a thread
    /// inherits its creator's CPUs and scheduling, so the workers land where the layout puts
    /// them (the session's own thread, the inference stage, applies [`Role::Inference`]).
    /// Fails only when no thread can be started.
    pub fn build_for_engine<T: Send>(&self, make: impl FnOnce() -> T + Send) -> std::io::Result<T> {
        std::thread::scope(|s| {
            let h = std::thread::Builder::new().name("emg-engine-setup".into()).spawn_scoped(s, || {
                self.apply(Role::EngineWorker);
                make()
            })?;
            Ok(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
        })
    }

    /// Locks the process's memory when `realtime.mlockall` asks for it, as far as a later
    /// allocation cannot fail because of it ([`LockScope`]); says once what it could not lock.
    /// Call it before the stages start; call [`MemoryLock::after_start`] once they have.
    pub fn lock_memory(&self) -> MemoryLock {
        if !self.rt.mlockall {
            return MemoryLock(None);
        }
        let scope = LockScope::for_limits(memlock_limit(), has_cap_ipc_lock());
        if scope == LockScope::NowAndLater {
            // SAFETY: plain syscall.
            if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
                log::warn!("real time: mlockall refused ({}); memory is not locked and the hot path may page-fault (set realtime.mlockall = false to silence this)", std::io::Error::last_os_error());
            }
        }
        MemoryLock(Some(scope))
    }
    /// Pins the calling thread as [`Role::Observer`] until the guard is dropped, then gives it
    /// its CPUs back (the observer is the caller's thread, e.g. a test's).
    pub fn observe_here(&self) -> impl Drop {
        struct Restore(Option<CpuSet>);
        impl Drop for Restore {
            fn drop(&mut self) {
                if let Some(s) = &self.0 {
                    let _ = set_thread_affinity(s);
                }
            }
        }
        let before = thread_affinity();
        self.apply(Role::Observer);
        Restore(before)
    }
}

/// What `mlockall` may lock without making a later allocation fail.
///
/// With `MCL_FUTURE` every later mapping (heap growth, a thread's stack, a model loaded by a
/// reload) is locked as it is made, and under a finite `RLIMIT_MEMLOCK` a mapping past the limit
/// then fails: `malloc` returns null and Rust aborts the process, with the hand wherever its
/// last command left it. Without `CAP_IPC_LOCK` and with a finite limit the daemon therefore
/// locks only what is mapped once the engine and the stages after the source have started (the
/// model, the engine's buffers, their stacks and ports; the hot path allocates nothing later).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LockScope {
    /// No limit applies (unlimited, or `CAP_IPC_LOCK`): what is mapped now and later.
    NowAndLater,
    /// A finite limit applies: what is mapped after start-up, not later.
    AtStart {
        /// The soft `RLIMIT_MEMLOCK`, bytes.
        limit_bytes: u64,
    },
}

impl LockScope {
    /// `memlock` is the soft `RLIMIT_MEMLOCK` in bytes (`None`: unlimited).
    pub fn for_limits(memlock: Option<u64>, cap_ipc_lock: bool) -> LockScope {
        match memlock {
            Some(limit_bytes) if !cap_ipc_lock => LockScope::AtStart { limit_bytes },
            _ => LockScope::NowAndLater,
        }
    }
}

/// What [`Layout::lock_memory`] decided; [`MemoryLock::after_start`] completes it.
#[derive(Debug)]
#[must_use = "call after_start once the stages have started"]
pub struct MemoryLock(Option<LockScope>);

impl MemoryLock {
    /// Under a finite limit, locks what the started stages have mapped and says what stays
    /// unlocked, or why nothing could be locked.
    pub fn after_start(self) {
        let Some(LockScope::AtStart { limit_bytes }) = self.0 else { return };
        let mb = |b: u64| b as f64 / (1024.0 * 1024.0);
        // SAFETY: plain syscall.
        if unsafe { libc::mlockall(libc::MCL_CURRENT) } != 0 {
            log::warn!(
                "real time: mlockall refused ({}): the daemon has {:.0} MB mapped and the memlock limit is {:.0} MB; memory is not locked and the hot path may page-fault (set the limit to unlimited, LimitMEMLOCK=infinity as in the systemd unit, or grant CAP_IPC_LOCK; realtime.mlockall = false silences this)",
                std::io::Error::last_os_error(),
                mb(status_kb("VmSize:").unwrap_or(0) * 1024),
                mb(limit_bytes)
            );
        } else {
            log::warn!(
                "real time: memory locked as mapped at start ({:.0} MB) but not what is mapped later (a reloaded model): under the finite memlock limit of {:.0} MB a later allocation past it would fail and stop the daemon (set the limit to unlimited, LimitMEMLOCK=infinity as in the systemd unit, or grant CAP_IPC_LOCK, to lock it too)",
                mb(status_kb("VmLck:").unwrap_or(0) * 1024),
                mb(limit_bytes)
            );
        }
    }
}

/// The soft `RLIMIT_MEMLOCK` in bytes; `None` when unlimited.
fn memlock_limit() -> Option<u64> {
    let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes the struct we pass.
    if unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut r) } != 0 {
        return Some(0); // unknown: as if the smallest limit applied
    }
    #[allow(clippy::unnecessary_cast)] // rlim_t is u64 here, not on every libc
    (r.rlim_cur != libc::RLIM_INFINITY).then_some(r.rlim_cur as u64)
}

/// Whether the process may lock memory past its limit (`CAP_IPC_LOCK` in its effective set);
/// `false` when /proc says nothing readable.
fn has_cap_ipc_lock() -> bool {
    const CAP_IPC_LOCK: u32 = 14;
    status_field("CapEff:").and_then(|hex| u64::from_str_radix(&hex, 16).ok()).is_some_and(|caps| caps >> CAP_IPC_LOCK & 1 == 1)
}

/// A `kB` field of /proc/self/status (`VmLck:`, `VmSize:`).
fn status_kb(field: &str) -> Option<u64> {
    status_field(field)?.trim_end_matches("kB").trim().parse().ok()
}

/// The value of a /proc/self/status line (`CapEff:`, `VmLck:`, ...), trimmed.
fn status_field(field: &str) -> Option<String> {
    proc_field("/proc/self/status", field)
}

/// The value of a `name: value` line of a /proc file, trimmed.
fn proc_field(file: &str, field: &str) -> Option<String> {
    let text = std::fs::read_to_string(file).ok()?;
    text.lines().find_map(|l| l.strip_prefix(field)).map(|v| v.trim().to_string())
}

/// Tells systemd (if it started us with `Type=notify`) something: `READY=1`, `WATCHDOG=1`.
pub fn sd_notify(state: &str) {
    let Some(path) = std::env::var_os("NOTIFY_SOCKET") else { return };
    let Ok(sock) = std::os::unix::net::UnixDatagram::unbound() else { return };
    let _ = sock.send_to(state.as_bytes(), path);
}

/// `CLOCK_MONOTONIC` in nanoseconds.
pub fn now_ns() -> u64 {
    clock_ns(libc::CLOCK_MONOTONIC)
}

/// The calling thread's CPU time, ns: what it ran, without the time other threads had its core,
/// and without the host's where the guest kernel accounts steal (`CONFIG_PARAVIRT_TIME_ACCOUNTING`;
/// elsewhere the host's share counts as running).
pub fn thread_cpu_ns() -> u64 {
    clock_ns(libc::CLOCK_THREAD_CPUTIME_ID)
}

fn clock_ns(clock: libc::clockid_t) -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the struct we pass; both clocks above always exist on Linux.
    unsafe { libc::clock_gettime(clock, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// MCL_FUTURE only where no limit can make a later allocation (a reload's model) fail:
    /// with a finite limit and no CAP_IPC_LOCK, a malloc past the limit returns null and the
    /// process aborts with the hand wherever it was.
    #[test]
    fn memory_locked_later_only_where_no_limit_applies() {
        assert_eq!(LockScope::for_limits(None, false), LockScope::NowAndLater);
        assert_eq!(LockScope::for_limits(None, true), LockScope::NowAndLater);
        assert_eq!(LockScope::for_limits(Some(8 << 20), true), LockScope::NowAndLater);
        assert_eq!(LockScope::for_limits(Some(8 << 20), false), LockScope::AtStart { limit_bytes: 8 << 20 });
        assert_eq!(LockScope::for_limits(Some(u64::MAX - 1), false), LockScope::AtStart { limit_bytes: u64::MAX - 1 });
    }

    /// The facts the scope is decided from are read from this process, not guessed.
    #[test]
    fn the_memlock_facts_are_read_from_this_process() {
        let mut r = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
        assert_eq!(unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut r) }, 0);
        #[allow(clippy::unnecessary_cast)] // as in memlock_limit
        let cur = r.rlim_cur as u64;
        assert_eq!(memlock_limit(), (r.rlim_cur != libc::RLIM_INFINITY).then_some(cur));
        let caps = std::fs::read_to_string("/proc/self/status").unwrap();
        let eff = caps.lines().find(|l| l.starts_with("CapEff:")).unwrap();
        assert_eq!(has_cap_ipc_lock(), u64::from_str_radix(eff[7..].trim(), 16).unwrap() & (1 << 14) != 0, "{eff}");
        assert!(status_kb("VmSize:").is_some_and(|kb| kb > 0));
    }

    /// The engine's worker threads start on the CPUs the layout gives them (the others'), not
    /// on the engine's own core nor wherever the caller runs.
    #[test]
    fn threads_started_for_the_engine_land_on_the_other_cpus() {
        let rt = config::RealtimeConfig { sched_fifo: false, mlockall: false, ..Default::default() };
        let layout = Layout::plan(&rt);
        let Some((engine, others)) = layout.cpus() else {
            println!("one CPU here: no pinning to check");
            return;
        };
        let (engine, others) = (engine.to_vec(), others.to_vec());
        let started = layout.build_for_engine(|| std::thread::spawn(|| thread_affinity().map(|s| cpus_of(&s))).join().unwrap()).unwrap();
        assert_eq!(started.as_deref(), Some(&others[..]));
        assert!(!others.iter().any(|c| engine.contains(c)), "{others:?} / {engine:?}");
        // The caller keeps its own CPUs.
        assert!(thread_affinity().map(|s| cpus_of(&s)).unwrap().len() >= engine.len() + others.len());
    }
}
