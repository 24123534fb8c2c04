//! The FIFO memory and aggregation unit of the paper (section II, Fig. 4).

use std::num::NonZeroUsize;

/// A FIFO size: odd and at least 1. The only way to build one is [`FifoSize::new`], so an even
/// or zero size cannot reach a [`Voter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct FifoSize(NonZeroUsize);

impl FifoSize {
    /// The paper's choice.
    pub const PAPER: FifoSize = FifoSize(match NonZeroUsize::new(5) {
        Some(n) => n,
        None => unreachable!(),
    });

    /// `n` must be odd and >= 1; anything else is refused (never rounded).
    pub fn new(n: usize) -> Result<FifoSize, VoterError> {
        match NonZeroUsize::new(n) {
            None => Err(VoterError::FifoSizeZero),
            Some(_) if n.is_multiple_of(2) => Err(VoterError::FifoSizeEven { n }),
            Some(nz) => Ok(FifoSize(nz)),
        }
    }

    /// The size.
    pub fn get(self) -> usize {
        self.0.get()
    }

    /// Occurrences a class needs to be the majority: more than n/2, i.e. (n + 1) / 2.
    pub fn majority(self) -> usize {
        self.get() / 2 + 1
    }
}

/// Errors when building a voter.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum VoterError {
    /// n = 0.
    #[error("FIFO size must be an odd number >= 1, found 0")]
    FifoSizeZero,
    /// Even n.
    #[error("FIFO size must be odd so that a majority (more than n/2) is well defined, found {n}")]
    FifoSizeEven {
        /// The size given.
        n: usize,
    },
    /// No classes.
    #[error("number of classes must be >= 1, found 0")]
    NoClasses,
    /// Rejection threshold outside (0, 1].
    #[error("rejection threshold must be in (0, 1], found {threshold}")]
    BadThreshold {
        /// The threshold given.
        threshold: f32,
    },
    /// Rest class outside the class range.
    #[error("rejection rest class {class} is out of range: there are {classes} classes")]
    BadRestClass {
        /// Rest class given.
        class: usize,
        /// Classes.
        classes: usize,
    },
}

/// Errors of a single push. `Copy`, never allocates.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PushError {
    /// A class id outside `0..classes`.
    #[error("class {class} is out of range: there are {classes} classes")]
    ClassOutOfRange {
        /// Class pushed.
        class: usize,
        /// Classes.
        classes: usize,
    },
    /// Probabilities of the wrong length.
    #[error("{found} probabilities given, expected {classes}")]
    ProbabilityCount {
        /// Length given.
        found: usize,
        /// Classes.
        classes: usize,
    },
    /// A NaN or infinite probability.
    #[error("probability {index} is {value}, not a finite number")]
    NonFiniteProbability {
        /// Index.
        index: usize,
        /// Value.
        value: f32,
    },
}

/// Where the voted class came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VoteSource {
    /// A class holds more than n/2 of the FIFO.
    Majority,
    /// No class does: the latest prediction.
    Latest,
}

/// The outcome of one push.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Vote {
    /// The aggregated class.
    pub class: usize,
    /// Majority or fallback.
    pub source: VoteSource,
    /// The class actually pushed (the rest class when the prediction was rejected).
    pub pushed: usize,
    /// Whether [`Voter::push_probabilities`] found the window's top probability below the
    /// rejection threshold.
    pub rejected: bool,
    /// Rejected with no rest class: nothing was pushed and the hand should relax; `class` and
    /// `pushed` are then the window's arg-max, for display only.
    pub uncertain: bool,
}

/// Optional rejection of low-confidence predictions (off by default, as in the paper): a top
/// probability below `threshold` is an uncertain window. With a rest class (a class of the
/// model that means rest) it pushes that class; without one nothing is pushed and the vote says
/// `uncertain`, so that the hand relaxes instead of following whichever class index stands in.
/// The literature uses 0.6-0.75.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejection {
    threshold: f32,
    rest_class: Option<usize>,
}

impl Rejection {
    /// Rejection below `threshold` (in (0, 1]) to an uncertain vote: the hand relaxes.
    pub fn relax(threshold: f32) -> Result<Rejection, VoterError> {
        Self::checked(threshold, None)
    }

    /// Rejection below `threshold` (in (0, 1]) to `rest_class`, checked against the voter's
    /// classes when set.
    pub fn to_class(threshold: f32, rest_class: usize) -> Result<Rejection, VoterError> {
        Self::checked(threshold, Some(rest_class))
    }

    fn checked(threshold: f32, rest_class: Option<usize>) -> Result<Rejection, VoterError> {
        if !(threshold > 0.0 && threshold <= 1.0) {
            return Err(VoterError::BadThreshold { threshold });
        }
        Ok(Rejection { threshold, rest_class })
    }

    /// The threshold.
    pub fn threshold(&self) -> f32 {
        self.threshold
    }

    /// The class pushed on rejection, if any.
    pub fn rest_class(&self) -> Option<usize> {
        self.rest_class
    }
}

/// FIFO of the last n predicted classes and the paper's aggregation rule: output the class that
/// occurs more than n/2 times, else the latest. Before the FIFO has filled the same rule applies
/// over capacity n (a class still needs more than n/2 occurrences).
///
/// O(1) per push (a count per class, and the one class that can hold a majority), no allocation
/// after construction.
#[derive(Debug, Clone)]
pub struct Voter {
    size: FifoSize,
    ring: Box<[u32]>,
    head: usize,
    len: usize,
    counts: Box<[u32]>,
    majority: Option<usize>,
    latest: Option<usize>,
    rejection: Option<Rejection>,
}

impl Voter {
    /// A voter over `classes` classes with FIFO size `size`.
    pub fn new(size: FifoSize, classes: usize) -> Result<Voter, VoterError> {
        if classes == 0 {
            return Err(VoterError::NoClasses);
        }
        Ok(Voter { size, ring: vec![0; size.get()].into_boxed_slice(), head: 0, len: 0, counts: vec![0; classes].into_boxed_slice(), majority: None, latest: None, rejection: None })
    }

    /// Enables rejection for [`Voter::push_probabilities`].
    pub fn with_rejection(mut self, rejection: Rejection) -> Result<Voter, VoterError> {
        if let Some(class) = rejection.rest_class.filter(|&c| c >= self.classes()) {
            return Err(VoterError::BadRestClass { class, classes: self.classes() });
        }
        self.rejection = Some(rejection);
        Ok(self)
    }

    /// FIFO size.
    pub fn size(&self) -> FifoSize {
        self.size
    }

    /// Number of classes.
    pub fn classes(&self) -> usize {
        self.counts.len()
    }

    /// Predictions currently held (n once filled).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing has been pushed since construction or [`Voter::reset`].
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Occurrences of `class` in the FIFO (0 for an out-of-range class).
    pub fn count(&self, class: usize) -> usize {
        self.counts.get(class).map_or(0, |&c| c as usize)
    }

    /// Empties the FIFO (e.g. after a fault), keeping the configuration.
    pub fn reset(&mut self) {
        self.counts.iter_mut().for_each(|c| *c = 0);
        self.head = 0;
        self.len = 0;
        self.majority = None;
        self.latest = None;
    }

    /// Pushes one predicted class and returns the aggregated decision.
    pub fn push(&mut self, class: usize) -> Result<Vote, PushError> {
        if class >= self.counts.len() {
            return Err(PushError::ClassOutOfRange { class, classes: self.counts.len() });
        }
        Ok(self.push_checked(class, false))
    }

    /// Pushes the arg-max of a probability vector; if rejection is enabled and the top
    /// probability is below its threshold, the rest class instead, or with none nothing (an
    /// `uncertain` vote, the FIFO unchanged).
    pub fn push_probabilities(&mut self, probs: &[f32]) -> Result<Vote, PushError> {
        if probs.len() != self.counts.len() {
            return Err(PushError::ProbabilityCount { found: probs.len(), classes: self.counts.len() });
        }
        let mut best = 0;
        for (i, &p) in probs.iter().enumerate() {
            if !p.is_finite() {
                return Err(PushError::NonFiniteProbability { index: i, value: p });
            }
            if p > probs[best] {
                best = i;
            }
        }
        match self.rejection {
            Some(r) if probs[best] < r.threshold => match r.rest_class {
                Some(rest) => Ok(self.push_checked(rest, true)),
                None => Ok(Vote { class: best, source: VoteSource::Latest, pushed: best, rejected: true, uncertain: true }),
            },
            _ => Ok(self.push_checked(best, false)),
        }
    }

    fn push_checked(&mut self, class: usize, rejected: bool) -> Vote {
        let n = self.size.get();
        if self.len == n {
            let old = self.ring[self.head] as usize;
            self.counts[old] -= 1;
        } else {
            self.len += 1;
        }
        self.ring[self.head] = class as u32;
        self.head = if self.head + 1 == n { 0 } else { self.head + 1 };
        self.counts[class] += 1;
        self.latest = Some(class);
        // Only `class` gained a vote, so the only new majority can be `class`; otherwise the old
        // majority holds if it kept enough votes (it may have been the one evicted).
        let need = self.size.majority() as u32;
        self.majority = if self.counts[class] >= need { Some(class) } else { self.majority.filter(|&m| self.counts[m] >= need) };
        match self.majority {
            Some(m) => Vote { class: m, source: VoteSource::Majority, pushed: class, rejected, uncertain: false },
            None => Vote { class, source: VoteSource::Latest, pushed: class, rejected, uncertain: false },
        }
    }

    /// The current decision without pushing (`None` before the first push).
    pub fn current(&self) -> Option<(usize, VoteSource)> {
        match (self.majority, self.latest) {
            (Some(m), _) => Some((m, VoteSource::Majority)),
            (None, Some(l)) => Some((l, VoteSource::Latest)),
            (None, None) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_sizes_are_refused_with_the_reason() {
        assert_eq!(FifoSize::new(0).unwrap_err().to_string(), "FIFO size must be an odd number >= 1, found 0");
        assert_eq!(FifoSize::new(4).unwrap_err().to_string(), "FIFO size must be odd so that a majority (more than n/2) is well defined, found 4");
        assert_eq!(FifoSize::new(5).unwrap(), FifoSize::PAPER);
        assert_eq!(FifoSize::PAPER.majority(), 3);
        assert!(Voter::new(FifoSize::PAPER, 0).is_err());
    }

    #[test]
    fn paper_fig4_example() {
        // n = 5: a class needs 3 of the last 5.
        let mut v = Voter::new(FifoSize::PAPER, 15).unwrap();
        let outs: Vec<(usize, VoteSource)> = [2, 2, 7, 2, 7, 7, 9].iter().map(|&c| v.push(c).map(|o| (o.class, o.source)).unwrap()).collect();
        use VoteSource::*;
        assert_eq!(outs, [(2, Latest), (2, Latest), (7, Latest), (2, Majority), (2, Majority), (7, Majority), (7, Majority)]);
        // FIFO now [7, 2, 7, 7, 9]: 7 holds 3.
        assert_eq!(v.count(7), 3);
        // Push 1, evicting a 7: [2, 7, 7, 9, 1], no class holds 3, so the latest wins.
        let o = v.push(1).unwrap();
        assert_eq!((o.class, o.source), (1, Latest));
    }

    #[test]
    fn out_of_range_class_is_an_error() {
        let mut v = Voter::new(FifoSize::new(3).unwrap(), 4).unwrap();
        assert_eq!(v.push(4), Err(PushError::ClassOutOfRange { class: 4, classes: 4 }));
        assert!(v.is_empty(), "a refused push changes nothing");
    }

    #[test]
    fn rejection_pushes_rest_below_threshold() {
        let v = Voter::new(FifoSize::new(1).unwrap(), 3).unwrap();
        assert!(v.clone().with_rejection(Rejection::to_class(0.7, 3).unwrap()).is_err());
        assert!(Rejection::to_class(0.0, 0).is_err());
        assert!(Rejection::relax(f32::NAN).is_err());
        let mut v = v.with_rejection(Rejection::to_class(0.7, 0).unwrap()).unwrap();
        let o = v.push_probabilities(&[0.1, 0.5, 0.4]).unwrap();
        assert_eq!((o.class, o.pushed, o.rejected), (0, 0, true));
        let o = v.push_probabilities(&[0.1, 0.8, 0.1]).unwrap();
        assert_eq!((o.class, o.rejected), (1, false));
        assert!(matches!(v.push_probabilities(&[0.1, f32::NAN, 0.1]), Err(PushError::NonFiniteProbability { index: 1, .. })));
        assert!(matches!(v.push_probabilities(&[0.1, 0.9]), Err(PushError::ProbabilityCount { found: 2, classes: 3 })));
    }

    /// Without a rest class a rejected window pushes nothing (no class index stands in for
    /// rest) and says uncertain; the FIFO votes on as before it.
    #[test]
    fn rejection_without_a_rest_class_is_uncertain_and_pushes_nothing() {
        let mut v = Voter::new(FifoSize::new(3).unwrap(), 3).unwrap().with_rejection(Rejection::relax(0.7).unwrap()).unwrap();
        let o = v.push_probabilities(&[0.1, 0.8, 0.1]).unwrap();
        assert_eq!((o.class, o.rejected, o.uncertain), (1, false, false));
        let o = v.push_probabilities(&[0.5, 0.3, 0.2]).unwrap();
        assert_eq!((o.class, o.rejected, o.uncertain), (0, true, true));
        assert_eq!((v.len(), v.count(0)), (1, 0), "nothing pushed");
        assert_eq!(v.current(), Some((1, VoteSource::Latest)));
    }
}
