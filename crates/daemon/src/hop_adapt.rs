//! The automatic hop while the daemon runs (`window.hop = "auto"`): lengthened within a span of
//! seconds once windows are dropped or their commands late, to a hop the engine holds; shortened
//! again, at most halved at a time, after each long quiet spell in which the engine's times fit
//! a shorter hop. Time and counts are passed in (as in hand-hal's safety supervisor): no clock, no thread.
//! A change takes effect at a sample, so that replay makes it at the same window.

use std::time::Duration;

use crate::hop::Hop;
use crate::stage::deadlines::Totals;

/// Which way the hop went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HopChange {
    /// Windows were dropped or late.
    Lengthened,
    /// A quiet spell, and the engine fits the shorter hop.
    Shortened,
}

impl HopChange {
    /// Its code in a health message (`Health::hop_change`; 0 is none).
    pub fn code(self) -> u32 {
        match self {
            HopChange::Lengthened => 1,
            HopChange::Shortened => 2,
        }
    }

    /// The change a code names.
    pub fn from_code(code: u32) -> Option<HopChange> {
        match code {
            1 => Some(HopChange::Lengthened),
            2 => Some(HopChange::Shortened),
            _ => None,
        }
    }
}

/// A new hop: windows that end on sample `from` or later end every `samples` samples. It was
/// decided before the chunk that starts at sample `decided_at` was fed (where replay makes it
/// again); `from` is the first old-hop window boundary from there ([`HopStep::at`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HopStep {
    /// The first sample the new hop applies to.
    pub from: u64,
    /// The new hop, samples.
    pub samples: usize,
    /// The first sample of the chunk after the decision.
    pub decided_at: u64,
}

impl HopStep {
    /// The recording's event kind of a hop change.
    pub const EVENT: &'static str = "hop";

    /// A change to `samples`, decided before sample `next` at an `old` hop: from the end of
    /// the old hop's window in progress, so that no gap between two commands is longer than
    /// the longer hop (a gap of old + new would trip a watchdog set for two of the new hop).
    pub fn at(next: u64, old: usize, samples: usize) -> HopStep {
        let old = old.max(1) as u64;
        HopStep { from: next.div_ceil(old).saturating_mul(old), samples, decided_at: next }
    }

    /// The event's detail: the step first (what replay reads back, [`HopStep::parse`]), then why.
    pub fn detail(&self, rate: f64, why: &str) -> String {
        format!("hop {} samples from sample {} decided at sample {} ({:.0} ms): {why}", self.samples, self.from, self.decided_at, self.samples as f64 * 1000.0 / rate)
    }

    /// The step an event's detail names ([`HopStep::detail`]), or `None` for any other text.
    pub fn parse(detail: &str) -> Option<HopStep> {
        let rest = detail.strip_prefix("hop ")?;
        let (samples, rest) = rest.split_once(" samples from sample ")?;
        let (from, rest) = rest.split_once(" decided at sample ")?;
        let decided_at = rest.split(' ').next()?;
        let samples: usize = samples.parse().ok()?;
        let step = HopStep { from: from.parse().ok()?, samples, decided_at: decided_at.parse().ok()? };
        ((1..=Hop::MAX_SAMPLES).contains(&samples) && step.decided_at <= step.from).then_some(step)
    }
}

/// Why a step was taken, for the recording and the live view.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decided {
    /// Which way.
    pub change: HopChange,
    /// The new hop, samples.
    pub samples: usize,
    /// Windows dropped or late in the span that decided it (0 for a shortening) ...
    pub missed: u64,
    /// ... of these windows.
    pub windows: u64,
    /// The engine's median time per window over the span.
    pub engine: Duration,
}

impl Decided {
    /// One line: what changed and why.
    pub fn why(&self) -> String {
        let engine = self.engine.as_secs_f64() * 1e3;
        match self.change {
            HopChange::Lengthened => format!("lengthened: {} of the last {} windows dropped or late (engine median {engine:.1} ms)", self.missed, self.windows),
            HopChange::Shortened => format!("shortened: no window dropped or late for {:.0} s (engine median {engine:.1} ms)", (HopGovernor::SPAN * HopGovernor::QUIET_SPANS).as_secs_f64()),
        }
    }

    /// [`Decided::why`] in a few words, for the live view's line.
    pub fn short(&self) -> String {
        let engine = self.engine.as_secs_f64() * 1e3;
        match self.change {
            HopChange::Lengthened => format!("lengthened, {} of {} windows missed (engine {engine:.1} ms)", self.missed, self.windows),
            HopChange::Shortened => format!("shortened, none missed for {:.0} s (engine {engine:.1} ms)", (HopGovernor::SPAN * HopGovernor::QUIET_SPANS).as_secs_f64()),
        }
    }
}

/// Engine times kept for the median: the latest windows, few enough that the median follows a
/// slowdown within a span (a slow engine classifies few windows).
const RECENT: usize = 32;

/// The automatic hop's state.
#[derive(Debug, Clone)]
pub struct HopGovernor {
    rate: f64,
    base: usize,
    hop: usize,
    largest: usize,
    span_start: Duration,
    at_span_start: Totals,
    quiet: u32,
    /// The latest engine times, us (a ring; `count` of them valid).
    times: [u32; RECENT],
    count: usize,
    next: usize,
}

impl HopGovernor {
    /// The span over which windows are counted.
    pub const SPAN: Duration = Duration::from_secs(2);
    /// The share of a span's windows dropped or late above which the hop lengthens.
    pub const MISSED: f64 = 0.02;
    /// Quiet spans (nothing dropped or late, the engine fitting a shorter hop) before the hop
    /// shortens, and again before the next shortening.
    pub const QUIET_SPANS: u32 = 15;

    /// Governs a hop of `hop` samples at `rate`, never above `largest` samples (a set watchdog
    /// bounds it), from `now` and the stage's `totals`.
    pub fn new(hop: usize, rate: f64, largest: usize, now: Duration, totals: Totals) -> HopGovernor {
        let base = Hop::base_samples(rate);
        let largest = (largest.min(Hop::MAX_SAMPLES) / base).max(1) * base;
        HopGovernor { rate, base, hop, largest: largest.max(hop), span_start: now, at_span_start: totals, quiet: 0, times: [0; RECENT], count: 0, next: 0 }
    }

    /// The hop in force, samples.
    pub fn hop(&self) -> usize {
        self.hop
    }

    /// One window's engine time.
    pub fn engine_time(&mut self, t: Duration) {
        self.times[self.next] = u32::try_from(t.as_micros()).unwrap_or(u32::MAX);
        self.next = (self.next + 1) % RECENT;
        self.count = (self.count + 1).min(RECENT);
    }

    fn median(&self) -> Duration {
        let mut t = self.times;
        let v = &mut t[..self.count];
        if v.is_empty() {
            return Duration::ZERO;
        }
        let mid = v.len() / 2;
        Duration::from_micros(u64::from(*v.select_nth_unstable(mid).1))
    }

    /// At `now`, with the running `totals`: a new hop when a span has ended and it calls for one.
    pub fn update(&mut self, now: Duration, totals: Totals) -> Option<Decided> {
        if now.saturating_sub(self.span_start) < Self::SPAN {
            return None;
        }
        let s = self.at_span_start;
        let (dropped, late) = (totals.dropped.saturating_sub(s.dropped), totals.late.saturating_sub(s.late));
        let windows = totals.windows.saturating_sub(s.windows) + dropped;
        let missed = dropped + late;
        (self.span_start, self.at_span_start) = (now, totals);
        let engine = self.median();
        let fits = Hop::choose(engine, self.rate);
        let decided = |change, samples| Decided { change, samples, missed, windows, engine };
        if missed >= 2 && missed as f64 > Self::MISSED * windows as f64 {
            self.quiet = 0;
            let new = (self.hop + self.base).max(fits).min(self.largest);
            if new <= self.hop {
                return None; // at the largest hop already
            }
            self.hop = new;
            return Some(decided(HopChange::Lengthened, new));
        }
        // Quiet spans count where the engine fits the shorter hop; a few misses, a stalled
        // source (no windows) or an engine that needs this hop start the count again.
        if missed > 0 || windows == 0 || self.hop <= self.base || fits > self.hop - self.base {
            self.quiet = 0;
            return None;
        }
        self.quiet += 1;
        if self.quiet < Self::QUIET_SPANS {
            return None;
        }
        // At most halved a spell (hysteresis), never below what the engine fits.
        self.quiet = 0;
        let half = (self.hop / 2).div_ceil(self.base) * self.base;
        self.hop = fits.max(half).min(self.hop - self.base);
        Some(decided(HopChange::Shortened, self.hop))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RATE: f64 = 2000.0;

    fn totals(windows: u64, dropped: u64, late: u64) -> Totals {
        Totals { windows, dropped, late, ..Totals::default() }
    }

    /// Feeds `spans` spans of `per_span` windows each with `missed` dropped per span, the engine
    /// at `engine_ms`; returns the decisions.
    fn run(g: &mut HopGovernor, t: &mut Duration, tot: &mut Totals, spans: u32, per_span: u64, missed: u64, engine_ms: f64) -> Vec<Decided> {
        let mut out = Vec::new();
        for _ in 0..spans {
            for _ in 0..per_span {
                g.engine_time(Duration::from_secs_f64(engine_ms / 1e3));
            }
            *t += HopGovernor::SPAN;
            *tot = totals(tot.windows + per_span - missed, tot.dropped + missed, tot.late);
            out.extend(g.update(*t, *tot));
        }
        out
    }

    #[test]
    fn a_slow_engine_lengthens_the_hop_within_a_span_to_one_it_holds() {
        let (mut t, mut tot) = (Duration::ZERO, totals(0, 0, 0));
        let mut g = HopGovernor::new(20, RATE, 2000, t, tot);
        assert_eq!(g.update(Duration::from_millis(1999), tot), None, "not before a span has passed");
        // 200 windows a span at 10 ms, 30 of them dropped; the engine now takes 7 ms.
        let d = run(&mut g, &mut t, &mut tot, 1, 200, 30, 7.0);
        assert_eq!(d.len(), 1);
        assert_eq!((d[0].change, d[0].samples, d[0].missed, d[0].windows), (HopChange::Lengthened, 60, 30, 200), "3 x 7 ms = 21 ms: 30 ms, in steps of 10");
        assert_eq!(g.hop(), 60);
        assert!(d[0].why().starts_with("lengthened: 30 of the last 200 windows dropped or late (engine median 7.0 ms)"), "{}", d[0].why());
        // One or two misses in a span (under 2 %) do not move it.
        assert!(run(&mut g, &mut t, &mut tot, 5, 66, 1, 7.0).is_empty());
    }

    #[test]
    fn it_shortens_one_step_per_quiet_spell_only_where_the_engine_fits() {
        let (mut t, mut tot) = (Duration::ZERO, totals(0, 0, 0));
        let mut g = HopGovernor::new(80, RATE, 2000, t, tot);
        // Quiet, but the engine (9 ms: 27 ms needed) does not fit 30 ms: 40 ms -> 30 ms only.
        let d = run(&mut g, &mut t, &mut tot, 15 * 10, 50, 0, 9.0);
        assert_eq!(d.iter().map(|d| (d.change, d.samples)).collect::<Vec<_>>(), vec![(HopChange::Shortened, 60)], "{d:?}");
        assert!(d[0].why().starts_with("shortened: no window dropped or late for 30 s"), "{}", d[0].why());
        // A fast engine: the next step only after 15 quiet spans in which it fits.
        let first = (1..=40).find(|_| !run(&mut g, &mut t, &mut tot, 1, 50, 0, 1.0).is_empty());
        assert!(first.is_some_and(|n| n >= 15), "shortened after {first:?} spans");
        assert_eq!(g.hop(), 40);
        // One miss restarts the count.
        assert!(run(&mut g, &mut t, &mut tot, 10, 50, 0, 1.0).is_empty());
        assert!(run(&mut g, &mut t, &mut tot, 1, 50, 1, 1.0).is_empty());
        assert!(run(&mut g, &mut t, &mut tot, 14, 50, 0, 1.0).is_empty());
        // Down to the base hop, never below.
        let d = run(&mut g, &mut t, &mut tot, 15 * 5, 50, 0, 1.0);
        assert_eq!(d.iter().map(|d| d.samples).collect::<Vec<_>>(), vec![20]);
        assert_eq!(g.hop(), 20);
        // From a long hop, at most halved a spell: 220 ms -> 110 -> 60 -> 30 -> 20 -> 10.
        let mut g = HopGovernor::new(440, RATE, 2000, t, tot);
        let d = run(&mut g, &mut t, &mut tot, 15 * 6, 20, 0, 1.0);
        assert_eq!(d.iter().map(|d| d.samples).collect::<Vec<_>>(), vec![220, 120, 60, 40, 20]);
    }

    #[test]
    fn a_stalled_source_is_no_evidence_and_the_largest_hop_bounds_it() {
        let (mut t, mut tot) = (Duration::ZERO, totals(0, 0, 0));
        let mut g = HopGovernor::new(40, RATE, 100, t, tot);
        // Spans without windows never count as quiet.
        assert!(run(&mut g, &mut t, &mut tot, 40, 0, 0, 1.0).is_empty());
        // A very slow engine: at most 100 samples (a set watchdog's bound, in steps of the base hop).
        let d = run(&mut g, &mut t, &mut tot, 3, 100, 50, 40.0);
        assert_eq!(d.iter().map(|d| d.samples).collect::<Vec<_>>(), vec![100]);
        // Late commands count like dropped windows.
        let mut g = HopGovernor::new(20, RATE, 2000, Duration::ZERO, totals(0, 0, 0));
        assert_eq!(g.update(HopGovernor::SPAN, totals(200, 0, 10)).map(|d| (d.change, d.missed)), Some((HopChange::Lengthened, 10)));
    }

    #[test]
    fn a_step_starts_at_the_old_hop_s_boundary_and_reads_back_from_its_event_detail() {
        // Decided before sample 1380 at a 100-sample hop: the old window in progress ends at
        // 1399, so the new hop starts at 1400 (from 1380, a window at 1299 then one at 1439 is a
        // 70 ms gap, over two 30 ms hops + 5 ms).
        let s = HopStep::at(1380, 100, 60);
        assert_eq!(s, HopStep { from: 1400, samples: 60, decided_at: 1380 });
        assert_eq!(HopStep::at(1400, 100, 60).from, 1400, "on a boundary already");
        let detail = s.detail(RATE, "shortened: no window dropped or late for 30 s");
        assert_eq!(detail, "hop 60 samples from sample 1400 decided at sample 1380 (30 ms): shortened: no window dropped or late for 30 s");
        assert_eq!(HopStep::parse(&detail), Some(s));
        for bad in [
            "hop 0 samples from sample 5 decided at sample 5 (0 ms)",
            "hop 60 samples",
            "hop 60 samples from sample 5 (30 ms)",
            "model reloads: 1 swapped in",
            "hop 99999 samples from sample 5 decided at sample 5 (x)",
            "hop 60 samples from sample x decided at sample 1",
            "hop 60 samples from sample 5 decided at sample 9 (30 ms)",
        ] {
            assert_eq!(HopStep::parse(bad), None, "{bad}");
        }
    }
}
