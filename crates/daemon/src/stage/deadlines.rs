//! Deadline accounting per minute: how many windows were classified, dropped (not classified
//! in time) and late (their command reached the hand after the next window was due) in each
//! minute of the run. The stages keep running totals; [`MinuteLedger`] turns them into
//! per-minute counts at each minute boundary. Time is passed in, so it is deterministic.

use std::time::Duration;

use super::off_cpu::OffCpu;

/// The running totals a minute is cut from.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Totals {
    /// Windows classified.
    pub windows: u64,
    /// Windows not classified because inference fell behind.
    pub dropped: u64,
    /// Commands that reached the hand after the next window was due.
    pub late: u64,
    /// The engine's time off its CPU.
    pub off_cpu: OffCpu,
}

impl Totals {
    /// Both spans together (saturating: only forged health messages hold counts that overflow).
    pub fn plus(self, o: Totals) -> Totals {
        Totals { windows: self.windows.saturating_add(o.windows), dropped: self.dropped.saturating_add(o.dropped), late: self.late.saturating_add(o.late), off_cpu: self.off_cpu.plus(o.off_cpu) }
    }

    /// What happened between `o` and these totals.
    pub fn minus(self, o: Totals) -> Totals {
        Totals { windows: self.windows.saturating_sub(o.windows), dropped: self.dropped.saturating_sub(o.dropped), late: self.late.saturating_sub(o.late), off_cpu: self.off_cpu.minus(o.off_cpu) }
    }
}

impl Minute {
    /// The minute said in the recording's `deadlines` event and the closing line.
    pub fn detail(&self) -> String {
        let c = &self.counts;
        format!("{} windows classified, {} dropped, {} late commands; {}", c.windows, c.dropped, c.late, c.off_cpu.detail())
    }
}

/// One minute's counts.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Minute {
    /// Index from the start of the run (0 = the first 60 s).
    pub index: u32,
    /// What happened in it.
    pub counts: Totals,
}

/// Cuts running totals into minutes.
#[derive(Debug, Clone, Default)]
pub struct MinuteLedger {
    /// Totals at the start of the current minute.
    at_start: Totals,
    /// The current minute's index.
    current: u32,
    /// The last complete minute.
    last: Option<Minute>,
}

impl MinuteLedger {
    /// Length of one accounting period.
    pub const PERIOD: Duration = Duration::from_secs(60);

    /// Updates with the totals seen `elapsed` after the start; returns the last complete
    /// minute. Totals seen late (a minute boundary passed some time ago) are charged to the
    /// minute that just ended: the caller looks once a second, so that is at most a second's
    /// worth. A jump over several minutes (the process was stopped) closes one minute with
    /// everything since the last look and skips the silent ones.
    pub fn update(&mut self, elapsed: Duration, totals: Totals) -> Option<Minute> {
        let index = (elapsed.as_secs() / Self::PERIOD.as_secs()).min(u64::from(u32::MAX - 1)) as u32;
        if index > self.current {
            self.last = Some(Minute { index: self.current, counts: totals.minus(self.at_start) });
            self.at_start = totals;
            self.current = index;
        }
        self.last
    }

    /// What the current, incomplete minute holds so far.
    pub fn partial(&self, totals: Totals) -> Minute {
        Minute { index: self.current, counts: totals.minus(self.at_start) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(windows: u64, dropped: u64, late: u64) -> Totals {
        Totals { windows, dropped, late, off_cpu: OffCpu::default() }
    }

    #[test]
    fn the_first_minute_knows_what_took_the_engines_core() {
        // The ledger starts from nothing known to be zero, not from "not known": the first
        // minute's shares are numbers, as every later one's.
        let mut l = MinuteLedger::default();
        let off = OffCpu { ns: 9_000_000, windows: 3, preempted_ns: Some(1_000_000), stolen_ns: Some(20_000_000), asleep_ns: 2_000_000 };
        let m = l.update(Duration::from_secs(60), Totals { windows: 6000, off_cpu: off, ..Totals::default() }).unwrap();
        assert_eq!(m.counts.off_cpu, off);
        assert!(!m.detail().contains("not known"), "{}", m.detail());
    }

    #[test]
    fn totals_become_per_minute_counts_at_each_boundary() {
        let mut l = MinuteLedger::default();
        let s = Duration::from_secs;
        assert_eq!(l.update(s(1), t(100, 0, 0)), None);
        assert_eq!(l.update(s(59), t(5900, 1, 2)), None);
        let m0 = Minute { index: 0, counts: t(6000, 1, 2) };
        assert_eq!(l.update(s(60), t(6000, 1, 2)), Some(m0));
        // Within minute 1 the last complete one stays minute 0.
        assert_eq!(l.update(s(90), t(9000, 1, 5)), Some(m0));
        assert_eq!(l.partial(t(9000, 1, 5)), Minute { index: 1, counts: t(3000, 0, 3) });
        assert_eq!(l.update(s(121), t(12_100, 4, 5)), Some(Minute { index: 1, counts: t(6100, 3, 3) }));
        // A stopped process: one minute closes with all since, the silent ones are skipped.
        assert_eq!(l.update(s(600), t(12_200, 4, 5)), Some(Minute { index: 2, counts: t(100, 0, 0) }));
        assert_eq!(l.partial(t(12_200, 4, 5)).index, 10);
    }
}
