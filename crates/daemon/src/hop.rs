//! The window hop: as the configuration sets it (`"auto"` or a number of samples) and, for
//! `"auto"`, as the daemon chooses it at start from the engine's time on this CPU.

use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::payload::CHUNK_FRAMES;

/// `window.hop` (and `--hop`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Hop {
    /// The smallest multiple of the base hop ([`Hop::base_samples`]) that the engine holds on this CPU, measured at
    /// start (the default).
    #[default]
    Auto,
    /// Exactly this many samples (1..=[`Hop::MAX_SAMPLES`]).
    Samples(usize),
}

/// Windows timed at start for the automatic hop and watchdog: a median that one preempted window
/// does not move, under a second where a window takes 20 ms.
pub const TIMED_WINDOWS: usize = 31;

impl Hop {
    /// The shortest base hop. The base hop, the step of an automatic hop and the hop of
    /// `"auto"` where nothing runs live (fit, a session that does not say its hop), is this and
    /// at least one source chunk ([`CHUNK_FRAMES`]): a shorter hop would put several due
    /// windows in one chunk, of which only the last is classified.
    pub const BASE: Duration = Duration::from_millis(10);
    /// An automatic hop is at least this many times the engine's median time per window in a
    /// tight loop: in the running daemon a window after the core idled takes about twice a
    /// back-to-back one, and the other stages share the cores (DESIGN.md "A hop that holds").
    /// The automatic watchdog counts commands' gaps with the same factor.
    pub const ENGINE_FACTOR: f64 = 3.0;
    /// The largest hop, samples.
    pub const MAX_SAMPLES: usize = 2000;

    /// The base hop in samples at `rate`: [`Hop::BASE`], and at least one source chunk.
    pub fn base_samples(rate: f64) -> usize {
        let n = (rate * Self::BASE.as_secs_f64()).round();
        let n = if n.is_finite() && n >= 1.0 { (n as usize).min(Self::MAX_SAMPLES) } else { 1 };
        n.max(CHUNK_FRAMES)
    }

    /// The hop in samples at `rate`: as set, or the base hop for `Auto` (offline work, or
    /// before the daemon has chosen).
    pub fn samples_at(self, rate: f64) -> usize {
        match self {
            Hop::Samples(n) => n,
            Hop::Auto => Self::base_samples(rate),
        }
    }

    /// The automatic hop, samples, for an engine whose median time per window is `median`: the
    /// smallest multiple of the base hop at least [`Hop::ENGINE_FACTOR`] times that, at most
    /// [`Hop::MAX_SAMPLES`].
    pub fn choose(median: Duration, rate: f64) -> usize {
        let base = Self::base_samples(rate);
        Self::choose_unbounded(median, rate).min((Self::MAX_SAMPLES / base).max(1) * base)
    }

    /// [`Hop::choose`] without the largest hop (saturating).
    fn choose_unbounded(median: Duration, rate: f64) -> usize {
        let base = Self::base_samples(rate);
        let needed = Self::ENGINE_FACTOR * median.as_secs_f64() * rate / base as f64;
        let steps = if needed.is_finite() { (needed.ceil().min(usize::MAX as f64) as usize).max(1) } else { usize::MAX };
        steps.saturating_mul(base)
    }
}

impl super::config::auto::AutoOrCount for Hop {
    const WHAT: &'static str = "a hop in samples";
    fn from_count(n: Option<usize>) -> Hop {
        n.map_or(Hop::Auto, Hop::Samples)
    }
    fn count(self) -> Option<usize> {
        match self {
            Hop::Auto => None,
            Hop::Samples(n) => Some(n),
        }
    }
}

impl std::str::FromStr for Hop {
    type Err = String;
    fn from_str(s: &str) -> Result<Hop, String> {
        super::config::auto::parse(s)
    }
}

impl Serialize for Hop {
    fn serialize<Z: serde::Serializer>(&self, z: Z) -> Result<Z::Ok, Z::Error> {
        super::config::auto::serialize(*self, z)
    }
}

impl<'de> Deserialize<'de> for Hop {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Hop, D::Error> {
        super::config::auto::deserialize(d)
    }
}

/// The engine's time per window in a tight loop, measured at start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EngineTiming {
    /// The median.
    pub median: Duration,
    /// Windows timed.
    pub runs: usize,
}

/// The hop in force and how it came to be, for the first line, the live view and the recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HopChoice {
    /// Samples.
    pub samples: usize,
    /// The stream's rate.
    pub rate: f64,
    /// `Some` where `"auto"` chose it from this timing.
    pub chosen_from: Option<EngineTiming>,
}

impl HopChoice {
    /// The hop in force for `setting` on an engine timed as `timing`.
    pub fn new(setting: Hop, timing: EngineTiming, rate: f64) -> HopChoice {
        match setting {
            Hop::Samples(samples) => HopChoice { samples, rate, chosen_from: None },
            Hop::Auto => HopChoice { samples: Hop::choose(timing.median, rate), rate, chosen_from: Some(timing) },
        }
    }

    /// The hop, ms.
    pub fn ms(&self) -> f64 {
        self.samples as f64 * 1000.0 / self.rate
    }

    /// One line: the hop, why, and how long a decision of `fifo` windows spans.
    pub fn describe(&self, fifo: usize) -> String {
        let why = match self.chosen_from {
            None => "as set (window.hop or --hop)".to_string(),
            Some(t) => format!(
                "chosen at start (window.hop = \"auto\"): the engine took {:.1} ms a window here (median of {}), and the hop is the smallest multiple of {:.1} ms of at least {}x that{}; --hop N sets it exactly",
                t.median.as_secs_f64() * 1e3,
                t.runs,
                Hop::base_samples(self.rate) as f64 * 1000.0 / self.rate,
                Hop::ENGINE_FACTOR,
                if self.samples < Hop::choose_unbounded(t.median, self.rate) { format!(" (cut to the largest hop, {} samples: the engine cannot keep up with it)", Hop::MAX_SAMPLES) } else { String::new() }
            ),
        };
        format!("hop {:.1} ms ({} samples), {why}; a vote of voter.fifo = {fifo} windows spans {:.0} ms", self.ms(), self.samples, fifo as f64 * self.ms())
    }

    /// The live view's line: `hop 30.0 ms, chosen at start (engine 9.0 ms a window, median); ...`.
    pub fn view_line(&self, fifo: usize) -> String {
        let why = match self.chosen_from {
            None => "as set".to_string(),
            Some(t) => format!("chosen at start (engine {:.1} ms a window, median)", t.median.as_secs_f64() * 1e3),
        };
        format!("hop {:.1} ms, {why}; a vote of {fifo} windows spans {:.0} ms", self.ms(), fifo as f64 * self.ms())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(x: f64) -> Duration {
        Duration::from_secs_f64(x / 1e3)
    }

    #[test]
    fn an_automatic_hop_is_the_smallest_base_step_that_holds_three_times_the_engines_median() {
        // 2 kHz: the base hop is 20 samples.
        assert_eq!(Hop::choose(ms(2.8), 2000.0), 20); // AMX: 8.4 ms fits 10 ms
        assert_eq!(Hop::choose(ms(10.0 / 3.0), 2000.0), 20); // exactly 10 ms
        assert_eq!(Hop::choose(ms(3.4), 2000.0), 40);
        assert_eq!(Hop::choose(ms(9.0), 2000.0), 60); // AVX2, two threads: 27 ms -> 30 ms
        assert_eq!(Hop::choose(Duration::ZERO, 2000.0), 20);
        // An engine slower than the largest hop allows: the largest, and the line says so.
        assert_eq!(Hop::choose(Duration::from_secs(5), 2000.0), 2000);
        let cut = HopChoice::new(Hop::Auto, EngineTiming { median: Duration::from_secs(5), runs: 31 }, 2000.0).describe(5);
        assert!(cut.contains("cut to the largest hop, 2000 samples"), "{cut}");
        // 200 Hz (an armband): the base hop is one source chunk, 20 samples (100 ms), not the
        // 2 samples of 10 ms: the source delivers 20 frames at a time.
        assert_eq!(Hop::base_samples(200.0), 20);
        assert_eq!(Hop::choose(ms(9.0), 200.0), 20);
        assert_eq!(Hop::choose(ms(40.0), 200.0), 40);
        assert_eq!(Hop::base_samples(4000.0), 40);
        // Odd rates and times never panic.
        for rate in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e300] {
            let h = Hop::choose(Duration::MAX, rate);
            assert!((1..=Hop::MAX_SAMPLES).contains(&h), "{rate}: {h}");
        }
    }

    #[test]
    fn a_set_hop_is_taken_exactly_and_auto_offline_is_the_base_hop() {
        let slow = EngineTiming { median: ms(9.0), runs: 31 };
        assert_eq!(HopChoice::new(Hop::Samples(20), slow, 2000.0).samples, 20);
        assert_eq!(HopChoice::new(Hop::Auto, slow, 2000.0).samples, 60);
        assert_eq!(Hop::Auto.samples_at(2000.0), 20);
        assert_eq!(Hop::Samples(200).samples_at(2000.0), 200);
    }

    #[test]
    fn the_line_says_the_hop_why_and_the_votes_span() {
        let t = EngineTiming { median: ms(9.0), runs: 31 };
        let auto = HopChoice::new(Hop::Auto, t, 2000.0).describe(5);
        assert!(auto.starts_with("hop 30.0 ms (60 samples), chosen at start"), "{auto}");
        assert!(auto.contains("9.0 ms a window here (median of 31)") && auto.contains("multiple of 10.0 ms of at least 3x that;") && auto.contains("spans 150 ms"), "{auto}");
        let set = HopChoice::new(Hop::Samples(200), t, 2000.0).describe(3);
        assert_eq!(set, "hop 100.0 ms (200 samples), as set (window.hop or --hop); a vote of voter.fifo = 3 windows spans 300 ms");
        assert_eq!(HopChoice::new(Hop::Auto, t, 2000.0).view_line(5), "hop 30.0 ms, chosen at start (engine 9.0 ms a window, median); a vote of 5 windows spans 150 ms");
    }

    #[test]
    fn the_setting_reads_auto_or_samples_and_writes_them_back() {
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct W {
            hop: Hop,
        }
        let read = |t: &str| toml::from_str::<W>(t).map(|w| w.hop);
        assert_eq!(read("hop = \"auto\"").unwrap(), Hop::Auto);
        assert_eq!(read("hop = 40").unwrap(), Hop::Samples(40));
        assert!(read("hop = \"fast\"").unwrap_err().to_string().contains("expected a hop in samples or \"auto\""));
        for h in [Hop::Auto, Hop::Samples(60)] {
            assert_eq!(read(&toml::to_string(&W { hop: h }).unwrap()).unwrap(), h);
        }
        assert_eq!("auto".parse::<Hop>(), Ok(Hop::Auto));
        assert_eq!("200".parse::<Hop>(), Ok(Hop::Samples(200)));
        assert!("x".parse::<Hop>().is_err());
    }
}
