//! What took the engine's core: per window, the time its thread was not running (wall time
//! minus the thread's CPU time) and, of that, the time it waited runnable while another thread
//! had the core (`run_delay` of `/proc/thread-self/schedstat`); per second, the time the host took
//! from that CPU (the `steal` column of `/proc/stat`, which a guest kernel with steal accounting
//! keeps out of every thread's CPU time). Together they tell a window that ran slow (cold caches)
//! from one whose core was taken, and by whom, minute by minute. The thread's own sleep waiting
//! for the engine's other threads at a layer's end is counted apart (the engine's pool times it);
//! what is left is the host's, an interrupt's, or another wait of the thread's own (a page
//! fault that reads the disk, a slowed engine's sleep).

use std::fs::File;
use std::os::unix::fs::FileExt;
use std::sync::atomic::{fence, AtomicU64, Ordering};
use std::time::Duration;

use crate::os::{now_ns, thread_cpu_ns};

/// The running totals of time off the CPU that a minute of the ledger is cut from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OffCpu {
    /// Time the engine's thread was not running while it classified a window, summed.
    pub ns: u64,
    /// Windows in which that was [`OffCpu::COUNTED`] or more.
    pub windows: u64,
    /// Of `ns`, the time the thread waited runnable while another thread of this machine had its
    /// core, `None` where it is not known (no `schedstat`).
    pub preempted_ns: Option<u64>,
    /// Time the host took from the engine's CPU (`/proc/stat` steal), `None` where it is not
    /// known (no `/proc/stat`, a kernel without the column, or the thread moved to another CPU).
    pub stolen_ns: Option<u64>,
    /// Of `ns`, the time the thread slept waiting for the engine's other threads to finish their
    /// parts of a layer (0 for an engine on one thread).
    pub asleep_ns: u64,
}

impl OffCpu {
    /// A window off its CPU this long or longer is counted in [`OffCpu::windows`]: a tenth of
    /// the 10 ms hop, far above a context switch.
    pub const COUNTED: Duration = Duration::from_millis(1);

    /// Nothing yet, every part known.
    pub const ZERO: OffCpu = OffCpu { ns: 0, windows: 0, preempted_ns: Some(0), stolen_ns: Some(0), asleep_ns: 0 };

    /// Nothing seen yet: the parts not known.
    pub const UNKNOWN: OffCpu = OffCpu { ns: 0, windows: 0, preempted_ns: None, stolen_ns: None, asleep_ns: 0 };

    /// Adds one window's time off the CPU and its parts.
    pub fn window(&mut self, off: Window) {
        self.ns = self.ns.saturating_add(off.off_ns); // 584 years of windows
        self.windows += u64::from(off.off_ns >= Self::COUNTED.as_nanos() as u64);
        self.preempted_ns = sum(self.preempted_ns, off.preempted_ns);
        self.asleep_ns = self.asleep_ns.saturating_add(off.asleep_ns);
    }

    /// What happened between `earlier` and these totals.
    pub fn minus(self, earlier: OffCpu) -> OffCpu {
        OffCpu {
            ns: self.ns.saturating_sub(earlier.ns),
            windows: self.windows.saturating_sub(earlier.windows),
            preempted_ns: difference(self.preempted_ns, earlier.preempted_ns),
            stolen_ns: difference(self.stolen_ns, earlier.stolen_ns),
            asleep_ns: self.asleep_ns.saturating_sub(earlier.asleep_ns),
        }
    }

    /// Both spans together. Only a forged health message can make the sums overflow: the
    /// counts and the sleep then stop at `u64::MAX` and the other parts become not known.
    pub fn plus(self, o: OffCpu) -> OffCpu {
        OffCpu {
            ns: self.ns.saturating_add(o.ns),
            windows: self.windows.saturating_add(o.windows),
            preempted_ns: sum(self.preempted_ns, o.preempted_ns),
            stolen_ns: sum(self.stolen_ns, o.stolen_ns),
            asleep_ns: self.asleep_ns.saturating_add(o.asleep_ns),
        }
    }

    /// As message fields: `ns`, `windows`, `preempted_ns`, `stolen_ns` (`u64::MAX`: not known),
    /// `asleep_ns`.
    pub fn fields(self) -> [u64; 5] {
        [self.ns, self.windows, self.preempted_ns.unwrap_or(u64::MAX), self.stolen_ns.unwrap_or(u64::MAX), self.asleep_ns]
    }

    /// From the message fields.
    pub fn from_fields([ns, windows, preempted, stolen, asleep_ns]: [u64; 5]) -> OffCpu {
        let known = |v: u64| (v != u64::MAX).then_some(v);
        OffCpu { ns, windows, preempted_ns: known(preempted), stolen_ns: known(stolen), asleep_ns }
    }

    /// Said after a minute's deadlines: how long the engine was off its CPU while classifying,
    /// how much of that it slept for its other threads, other threads had its core, and was
    /// taken while it ran, and how much of its CPU the host took in the whole span (windows or
    /// not).
    pub fn detail(self) -> String {
        let host = self
            .stolen_ns
            .map_or("what the host took from the engine's CPU is not known".to_string(), |s| format!("the host took {:.0} ms from the engine's CPU in all (10 ms ticks)", s as f64 / 1e6));
        format!(
            "engine's first thread off its CPU while classifying {:.1} ms ({} window(s) {} ms or more): {}; {host}",
            self.ns as f64 / 1e6,
            self.windows,
            Self::COUNTED.as_millis(),
            parts(self.ns, self.asleep_ns, self.preempted_ns, 1),
        )
    }
}

impl Default for OffCpu {
    /// [`OffCpu::ZERO`]: a ledger starts from nothing, known.
    fn default() -> OffCpu {
        OffCpu::ZERO
    }
}

/// The parts of `off` ns off the CPU, in ms with `decimals`: asleep for the engine's other
/// threads (until the last one finished; the wait for the core after it is the scheduler's),
/// waiting runnable for the core, and the rest. The first two are read from different clocks
/// and can overlap by the microseconds of going to sleep: a sum over `off` is said, not hidden.
fn parts(off: u64, asleep: u64, preempted: Option<u64>, decimals: usize) -> String {
    let ms = |ns: u64| format!("{:.*} ms", decimals, ns as f64 / 1e6);
    let (waiting, rest) = match preempted {
        Some(p) => {
            let rest = match off.checked_sub(asleep.saturating_add(p)) {
                Some(r) => ms(r),
                None => format!("none (the two parts overlap by {})", ms(asleep.saturating_add(p) - off)),
            };
            (ms(p), rest)
        }
        None => ("not known".to_string(), "not known".to_string()),
    };
    format!("asleep until the engine's other threads finished {}, waiting for the core while runnable {waiting}, the rest (the host's, an interrupt's or another wait of its own) {rest}", ms(asleep))
}

/// `a + b`, not known where either is or the sum overflows.
fn sum(a: Option<u64>, b: Option<u64>) -> Option<u64> {
    a?.checked_add(b?)
}

/// `a - b` (running totals: never below 0), not known where either is.
fn difference(a: Option<u64>, b: Option<u64>) -> Option<u64> {
    Some(a?.saturating_sub(b?))
}

/// The four running totals of an [`OffCpu`], shared by the inference stage (the one writer)
/// with the observer and the daemon: a reader never pairs one window's sum with another's.
#[derive(Debug)]
pub struct SharedOffCpu {
    /// Odd while the writer is between its stores.
    version: AtomicU64,
    fields: [AtomicU64; 5],
}

impl Default for SharedOffCpu {
    /// Nothing known before the inference stage first stores.
    fn default() -> SharedOffCpu {
        let f = OffCpu::UNKNOWN.fields();
        SharedOffCpu { version: AtomicU64::new(0), fields: f.map(AtomicU64::new) }
    }
}

impl SharedOffCpu {
    /// Stores new totals (one thread only).
    pub fn store(&self, v: OffCpu) {
        let n = self.version.load(Ordering::Relaxed);
        self.version.store(n + 1, Ordering::Relaxed);
        fence(Ordering::Release);
        for (a, x) in self.fields.iter().zip(v.fields()) {
            a.store(x, Ordering::Relaxed);
        }
        self.version.store(n + 2, Ordering::Release);
    }

    /// The totals last stored, all from one store. The writer stores for nanoseconds;
    /// a reader that caught it preempted mid-store (sharing its CPU) yields to it.
    pub fn load(&self) -> OffCpu {
        let mut tries = 0u32;
        loop {
            tries = tries.wrapping_add(1);
            let n = self.version.load(Ordering::Acquire);
            let f = self.fields.each_ref().map(|a| a.load(Ordering::Relaxed));
            fence(Ordering::Acquire);
            if n.is_multiple_of(2) && self.version.load(Ordering::Relaxed) == n {
                return OffCpu::from_fields(f);
            }
            if tries.is_multiple_of(64) {
                std::thread::yield_now();
            } else {
                std::hint::spin_loop();
            }
        }
    }
}

/// One window's time off the CPU, ns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Window {
    /// Wall time minus the thread's CPU time.
    pub off_ns: u64,
    /// Of it, runnable while another thread had the core (`None`: not known).
    pub preempted_ns: Option<u64>,
    /// Of it, asleep waiting for the engine's other threads.
    pub asleep_ns: u64,
}

impl Window {
    /// Said of the slowest window (`wall_ns` the engine's time for it; 0: no window classified).
    pub fn detail(self, wall_ns: u64) -> String {
        if wall_ns == 0 {
            return "no window classified".to_string();
        }
        format!("slowest window received {:.2} ms, {:.2} ms of it off its CPU ({})", wall_ns as f64 / 1e6, self.off_ns as f64 / 1e6, parts(self.off_ns, self.asleep_ns, self.preempted_ns, 2))
    }
}

/// The calling thread's clocks, read at a window's start and end without allocating: its CPU
/// time and its `run_delay` (time runnable but waiting for its core). Open it on the thread it
/// measures: `/proc/thread-self` is the thread that opens it.
#[derive(Debug)]
pub struct ThreadClocks {
    schedstat: Option<File>,
}

/// A reading of [`ThreadClocks`].
#[derive(Debug, Clone, Copy)]
pub struct Reading {
    /// `CLOCK_MONOTONIC` ([`now_ns`]) when it was taken: at a window's end, when it finished.
    pub wall_ns: u64,
    cpu_ns: u64,
    delay_ns: Option<u64>,
    asleep_ns: u64,
}

impl ThreadClocks {
    /// For the calling thread.
    pub fn open() -> ThreadClocks {
        ThreadClocks { schedstat: File::open("/proc/thread-self/schedstat").ok() }
    }

    fn run_delay(&self) -> Option<u64> {
        let mut buf = [0u8; 96];
        let n = self.schedstat.as_ref()?.read_at(&mut buf, 0).ok()?;
        let mut fields = buf[..n].split(|b| b.is_ascii_whitespace()).filter(|f| !f.is_empty());
        std::str::from_utf8(fields.nth(1)?).ok()?.parse().ok()
    }

    /// At a window's start, with the engine's running total of sleep for its other threads:
    /// the wall clock first, so that every wait `run_delay` counts after it lies inside the
    /// window's wall time.
    pub fn start(&self, asleep: Duration) -> Reading {
        let wall_ns = now_ns();
        let cpu_ns = thread_cpu_ns();
        Reading { wall_ns, cpu_ns, delay_ns: self.run_delay(), asleep_ns: nanos(asleep) }
    }

    /// At its end: the wall clock last.
    pub fn end(&self, asleep: Duration) -> Reading {
        let delay_ns = self.run_delay();
        let cpu_ns = thread_cpu_ns();
        Reading { wall_ns: now_ns(), cpu_ns, delay_ns, asleep_ns: nanos(asleep) }
    }

    /// The window between two readings: the engine's wall time and its time off the CPU.
    pub fn window(start: Reading, end: Reading) -> (u64, Window) {
        let wall = end.wall_ns.saturating_sub(start.wall_ns);
        let off_ns = wall.saturating_sub(end.cpu_ns.saturating_sub(start.cpu_ns));
        let preempted_ns = end.delay_ns.zip(start.delay_ns).map(|(e, s)| e.saturating_sub(s));
        (wall, Window { off_ns, preempted_ns, asleep_ns: end.asleep_ns.saturating_sub(start.asleep_ns) })
    }
}

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Reads the time the host took from the calling thread's CPU, without allocating after
/// [`StealClock::open`]: a running total from the first read, kept while the thread stays on
/// one CPU (the inference thread is pinned to its own by default) and `None` from a move on.
#[derive(Debug)]
pub struct StealClock {
    file: Option<File>,
    buf: Vec<u8>,
    ns_per_tick: u64,
    /// The CPU and its steal at the first read.
    base: Option<(usize, u64)>,
    moved: bool,
}

impl StealClock {
    /// `/proc/stat` opened once; `None` readings where it cannot be.
    pub fn open() -> StealClock {
        // SAFETY: sysconf has no preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        let ns_per_tick = if hz > 0 { 1_000_000_000 / hz as u64 } else { 0 };
        // The per-CPU lines come first; 64 KiB holds them for about a thousand CPUs.
        StealClock { file: File::open("/proc/stat").ok(), buf: vec![0; 64 * 1024], ns_per_tick, base: None, moved: false }
    }

    /// Stolen from the calling thread's CPU since the first read, or `None` (not known).
    pub fn read(&mut self) -> Option<u64> {
        if self.moved || self.ns_per_tick == 0 {
            return None;
        }
        // SAFETY: sched_getcpu has no preconditions.
        let cpu = usize::try_from(unsafe { libc::sched_getcpu() }).ok()?;
        let n = self.file.as_ref()?.read_at(&mut self.buf, 0).ok()?;
        let ticks = steal_ticks(&self.buf[..n], cpu)?;
        match self.base {
            None => {
                self.base = Some((cpu, ticks));
                Some(0)
            }
            Some((c, t0)) if c == cpu => Some(ticks.saturating_sub(t0).saturating_mul(self.ns_per_tick)),
            Some(_) => {
                self.moved = true;
                None
            }
        }
    }
}

/// The steal ticks of `cpu` in the text of `/proc/stat` (the eighth number of its `cpuN` line).
fn steal_ticks(stat: &[u8], cpu: usize) -> Option<u64> {
    let mut name = [0u8; 24];
    let name = {
        use std::io::Write;
        let mut w = &mut name[..];
        write!(w, "cpu{cpu} ").ok()?;
        let len = 24 - w.len();
        &name[..len]
    };
    // Complete lines only: one cut off by the end of the buffer could end in part of a number.
    let complete = &stat[..stat.iter().rposition(|&b| b == b'\n')?];
    let line = complete.split(|&b| b == b'\n').find(|l| l.starts_with(name))?;
    let mut fields = line[name.len()..].split(|&b| b == b' ').filter(|f| !f.is_empty());
    let steal = fields.nth(7)?;
    std::str::from_utf8(steal).ok()?.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_the_eighth_number_of_the_cpus_own_line() {
        let stat = b"cpu  5724219 169279 361336 2895451 11314 0 7603 10298 0 0\n\
                     cpu1 2938211 82825 194929 1335749 8039 0 3509 5056 0 0\n\
                     cpu10 1 2 3 4 5 6 7 999 0 0\n\
                     intr 1 2 3\n";
        assert_eq!(steal_ticks(stat, 1), Some(5056));
        assert_eq!(steal_ticks(stat, 10), Some(999));
        // Not "cpu1" for cpu 11, not the all-CPU line for cpu 0.
        assert_eq!(steal_ticks(stat, 11), None);
        assert_eq!(steal_ticks(stat, 0), None);
        // A kernel without the column (before 2.6.11): not known, not zero.
        assert_eq!(steal_ticks(b"cpu3 1 2 3 4 5 6 7\n", 3), None);
        // A line cut off by the end of the buffer: its last number may be cut too.
        assert_eq!(steal_ticks(b"cpu2 1 2 3 4 5 6 7 8 9 10\ncpu3 1 2 3 4 5 6 7 12", 3), None);
        assert_eq!(steal_ticks(b"cpu2 1 2 3 4 5 6 7 8 9 10\ncpu3 1 2 3 4 5 6 7 12", 2), Some(8));
    }

    #[test]
    fn a_minute_is_the_difference_and_an_unknown_steal_stays_unknown() {
        let mut a = OffCpu { stolen_ns: None, ..OffCpu::ZERO };
        a.window(Window { off_ns: 300_000, preempted_ns: Some(100_000), asleep_ns: 0 });
        a.window(Window { off_ns: 2_500_000, preempted_ns: Some(0), asleep_ns: 2_000_000 });
        assert_eq!((a.ns, a.windows, a.preempted_ns, a.asleep_ns), (2_800_000, 1, Some(100_000), 2_000_000));
        let b = OffCpu { ns: 10_000_000, windows: 4, preempted_ns: Some(1_100_000), stolen_ns: Some(50_000_000), asleep_ns: 3_000_000 };
        let m = b.minus(OffCpu { stolen_ns: Some(20_000_000), ..a });
        assert_eq!(m, OffCpu { ns: 7_200_000, windows: 3, preempted_ns: Some(1_000_000), stolen_ns: Some(30_000_000), asleep_ns: 1_000_000 });
        assert_eq!(b.minus(a).stolen_ns, None);
        assert_eq!(OffCpu::from_fields(m.fields()), m);
        assert_eq!(OffCpu::from_fields(a.fields()), a);
        // 7.2 ms off: 1.0 asleep for the other threads, 1.0 waiting for the core, 5.2 taken.
        let said = m.detail();
        assert!(said.contains("7.2 ms (3 window(s) 1 ms or more): asleep until the engine's other threads finished 1.0 ms, waiting for the core while runnable 1.0 ms, the rest (the host's, an interrupt's or another wait of its own) 5.2 ms; the host took 30 ms from the engine's CPU"), "{said}");
        assert!(a.detail().contains("what the host took from the engine's CPU is not known"), "{}", a.detail());
        // Parts that exceed the whole say by how much, not a rest of 0; an unknown wait leaves
        // the rest unknown.
        let w = Window { off_ns: 2_000_000, preempted_ns: Some(500_000), asleep_ns: 1_800_000 };
        assert!(w.detail(5_000_000).contains("another wait of its own) none (the two parts overlap by 0.30 ms)"), "{}", w.detail(5_000_000));
        let w = Window { preempted_ns: None, ..w };
        assert!(w.detail(5_000_000).contains("waiting for the core while runnable not known, the rest (the host's, an interrupt's or another wait of its own) not known"), "{}", w.detail(5_000_000));
        // A sum that overflows (only forged messages hold such values) is not known.
        let huge = OffCpu { preempted_ns: Some(u64::MAX - 1), ..OffCpu::ZERO };
        assert_eq!(huge.plus(huge).preempted_ns, None);
        assert_eq!(huge.plus(OffCpu::ZERO), huge);
        // A window whose preemption is not known makes the sum not known, not smaller.
        a.window(Window { off_ns: 1, preempted_ns: None, asleep_ns: 0 });
        assert_eq!(a.preempted_ns, None);
    }

    #[test]
    fn a_sleeping_thread_is_off_its_cpu_and_not_preempted_a_busy_one_is_on_it() {
        let clocks = ThreadClocks::open();
        let r0 = clocks.start(Duration::ZERO);
        std::thread::sleep(Duration::from_millis(30));
        let (wall, slept) = ThreadClocks::window(r0, clocks.end(Duration::from_millis(12)));
        assert_eq!(slept.asleep_ns, 12_000_000, "the engine's sleep for its threads, from its totals");
        assert!(wall >= 30_000_000 && slept.off_ns >= 25_000_000, "asleep 30 ms: {wall} ns wall, {slept:?}");
        // Asleep is not waiting for the core: at most the wake-up's wait counts as preempted.
        if let Some(p) = slept.preempted_ns {
            assert!(p < slept.off_ns / 2, "{slept:?}");
        }
        // Busy until the thread's CPU time has grown by 30 ms (however loaded the host): its
        // clock counts what it ran, and never more than the wall time.
        let r1 = clocks.start(Duration::ZERO);
        while thread_cpu_ns() - r1.cpu_ns < 30_000_000 {
            assert!(now_ns() - r1.wall_ns < 30_000_000_000, "30 s busy and the thread's CPU clock has not counted 30 ms");
            std::hint::spin_loop();
        }
        let (wall, busy) = ThreadClocks::window(r1, clocks.end(Duration::ZERO));
        assert!(wall >= 30_000_000 - slack(wall), "{wall} ns wall, {busy:?}");
        if std::path::Path::new("/proc/thread-self/schedstat").exists() {
            assert!(busy.preempted_ns.is_some() && slept.preempted_ns.is_some(), "{busy:?}");
            // Every wait counted lies inside the window (the clocks' reading order).
            assert!(busy.preempted_ns.unwrap() <= busy.off_ns + slack(wall), "{busy:?}");
        }
    }

    /// What two clocks may differ by over `wall` ns: the wall clock (`CLOCK_MONOTONIC`) is slewed
    /// by NTP, the scheduler's clock is not (100 ppm and 10 us).
    fn slack(wall: u64) -> u64 {
        wall / 10_000 + 10_000
    }

    /// Pins the calling thread to the first CPU it may use; that CPU, where it can.
    fn pin_to_first() -> Option<usize> {
        // SAFETY: a zeroed cpu_set_t is an empty set; the calls read and write within it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
                return None;
            }
            let cpu = (0..libc::CPU_SETSIZE as usize).find(|&c| libc::CPU_ISSET(c, &set))?;
            let mut one: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut one);
            (libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &one) == 0).then_some(cpu)
        }
    }

    #[test]
    fn a_thread_sharing_its_core_with_a_busy_one_is_preempted_for_the_time_it_lost() {
        // SAFETY: sched_getscheduler(0) has no preconditions.
        let policy = unsafe { libc::sched_getscheduler(0) };
        if !std::path::Path::new("/proc/thread-self/schedstat").exists() || policy != libc::SCHED_OTHER {
            eprintln!("skipped: no schedstat, or a real-time policy ({policy}) under which a busy thread never yields");
            return;
        }
        let Some(cpu) = pin_to_first() else {
            eprintln!("skipped: this thread may not be pinned");
            return;
        };
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let s = stop.clone();
        // The busy thread inherits the pinning: both share `cpu`.
        let hog = std::thread::spawn(move || {
            while !s.load(Ordering::Relaxed) {
                std::hint::spin_loop();
            }
        });
        let clocks = ThreadClocks::open();
        let r0 = clocks.start(Duration::ZERO);
        while now_ns() - r0.wall_ns < 200_000_000 {
            std::hint::spin_loop();
        }
        let (wall, w) = ThreadClocks::window(r0, clocks.end(Duration::ZERO));
        stop.store(true, Ordering::Relaxed);
        hog.join().unwrap();
        // Two busy threads on one core: each runs about half the time, and the half lost is
        // waiting runnable, preempted (the host's share, if any, is neither).
        assert!(w.off_ns >= wall / 5, "CPU {cpu}: {wall} ns wall, {w:?}");
        let p = w.preempted_ns.unwrap();
        assert!(p >= w.off_ns / 2 && p <= w.off_ns + slack(wall), "CPU {cpu}: {wall} ns wall, {w:?}");
    }

    #[test]
    fn the_steal_clock_starts_at_zero_and_counts_on() {
        if pin_to_first().is_none() || !std::path::Path::new("/proc/stat").exists() {
            return;
        }
        let mut s = StealClock::open();
        assert_eq!(s.read(), Some(0), "the first read is the base");
        assert!(s.read().is_some(), "the same CPU again");
    }

    #[test]
    fn a_reader_sees_one_store_whole() {
        let shared = std::sync::Arc::new(SharedOffCpu::default());
        assert_eq!(shared.load(), OffCpu::UNKNOWN, "not known before the first store");
        // A writer storing the fields equal, a reader on another thread: never a mix.
        let w = shared.clone();
        let writer = std::thread::spawn(move || {
            for i in 1..=200_000u64 {
                w.store(OffCpu { ns: i, windows: i, preempted_ns: Some(i), stolen_ns: Some(i), asleep_ns: i });
            }
        });
        let mut seen = 0;
        while seen < 200_000 {
            let v = shared.load();
            seen = v.ns;
            assert!(v.windows == v.ns && v.asleep_ns == v.ns && v.preempted_ns.is_none_or(|p| p == v.ns) && v.stolen_ns.is_none_or(|s| s == v.ns), "{v:?}");
            assert!(v.ns == 0 || v.preempted_ns.is_some(), "{v:?}");
        }
        writer.join().unwrap();
    }
}
