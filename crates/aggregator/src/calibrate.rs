//! FIFO-size calibration (paper, section II): "the minimum odd number such that for all hand
//! gestures in the dataset the aggregation of all elements in FIFO memory be constant over time
//! when the hand gesture is constant".
//!
//! Input: recorded streams of `(true class, predicted class)` per window. Each stream is split
//! into constant-gesture segments where the true class changes. For each odd n up to a bound a
//! fresh voter runs over every stream (continuously across segment boundaries, as in use), and
//! per segment we measure the *switching delay* (windows from the segment's start until the voted
//! class first equals the true class) and the *output changes inside the segment* after that.
//! A size is *stable* when every segment reaches its true class and never leaves it.
//!
//! Windows whose truth is unknown (a reaction-time transition, rest without a class; see
//! [`calibrate_windows`]) are pushed through the voter like any other, as the live voter sees
//! them, but nothing is scored on them, and they end the segment they interrupt: the next
//! labelled window starts a new one, whose switching delay counts from there.

use crate::voter::{FifoSize, Voter, VoterError};

/// One window of a recorded stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Labelled {
    /// Ground truth.
    pub truth: usize,
    /// The classifier's prediction.
    pub predicted: usize,
}

/// One window whose truth may be unknown ([`calibrate_windows`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// Ground truth, or `None` when the window has no label (not scored).
    pub truth: Option<usize>,
    /// The classifier's prediction (the voter sees it either way).
    pub predicted: usize,
}

impl From<Labelled> for Window {
    fn from(l: Labelled) -> Window {
        Window { truth: Some(l.truth), predicted: l.predicted }
    }
}

/// Calibration errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// A class id outside `0..classes`.
    #[error("stream {stream}, window {window}: class {class} is out of range: there are {classes} classes")]
    ClassOutOfRange {
        /// Stream index.
        stream: usize,
        /// Window index.
        window: usize,
        /// Offending class.
        class: usize,
        /// Classes.
        classes: usize,
    },
    /// No labelled windows at all.
    #[error("no windows to calibrate on")]
    Empty,
    /// Hop not a positive finite number of milliseconds.
    #[error("hop must be a positive number of milliseconds, found {hop_ms}")]
    BadHop {
        /// Hop given.
        hop_ms: f64,
    },
    /// Bad bound or class count.
    #[error(transparent)]
    Voter(#[from] VoterError),
}

/// Metrics of one FIFO size.
#[derive(Debug, Clone, PartialEq)]
pub struct SizeReport {
    /// FIFO size.
    pub n: usize,
    /// Fraction of windows whose voted class differs from the truth.
    pub window_error_rate: f64,
    /// Output changes inside segments after the output first reached the truth.
    pub changes_inside_segments: usize,
    /// Segments whose voted output never reached the true class.
    pub segments_never_reached: usize,
    /// Worst switching delay over segments that reached the truth, in windows.
    pub worst_delay_windows: usize,
    /// Mean switching delay, in windows.
    pub mean_delay_windows: f64,
    /// Worst switching delay in ms (`windows * hop_ms`).
    pub worst_delay_ms: f64,
    /// Mean switching delay in ms.
    pub mean_delay_ms: f64,
}

impl SizeReport {
    /// Constant output on every constant-gesture segment (the paper's criterion).
    pub fn is_stable(&self) -> bool {
        self.changes_inside_segments == 0 && self.segments_never_reached == 0
    }
}

/// Result of [`calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The minimum stable odd n, if one exists up to the bound.
    pub minimum_stable: Option<FifoSize>,
    /// One report per odd n from 1 to the bound.
    pub sizes: Vec<SizeReport>,
    /// Constant-gesture segments found.
    pub segments: usize,
    /// Labelled windows in all streams (the ones scored).
    pub windows: usize,
    /// Windows without a label (voted on, not scored).
    pub unscored: usize,
}

/// Evaluates every odd FIFO size from 1 to `max_n` on the streams. `hop_ms` is the window hop
/// (10 ms in the paper's offline evaluation, 100 ms in its real-time loop).
pub fn calibrate(streams: &[Vec<Labelled>], classes: usize, max_n: FifoSize, hop_ms: f64) -> Result<Calibration, CalibrationError> {
    let windows: Vec<Vec<Window>> = streams.iter().map(|s| s.iter().map(|&l| Window::from(l)).collect()).collect();
    calibrate_windows(&windows, classes, max_n, hop_ms)
}

/// As [`calibrate`], with windows whose truth may be unknown: the voter runs over them, they are
/// not scored, and they end the segment they interrupt (see the module docs).
pub fn calibrate_windows(streams: &[Vec<Window>], classes: usize, max_n: FifoSize, hop_ms: f64) -> Result<Calibration, CalibrationError> {
    if !(hop_ms.is_finite() && hop_ms > 0.0) {
        return Err(CalibrationError::BadHop { hop_ms });
    }
    let labelled = |w: &&Window| w.truth.is_some();
    let windows: usize = streams.iter().map(|s| s.iter().filter(labelled).count()).sum();
    let unscored = streams.iter().map(Vec::len).sum::<usize>() - windows;
    if windows == 0 {
        return Err(CalibrationError::Empty);
    }
    for (s, stream) in streams.iter().enumerate() {
        for (w, l) in stream.iter().enumerate() {
            for class in l.truth.into_iter().chain([l.predicted]) {
                if class >= classes {
                    return Err(CalibrationError::ClassOutOfRange { stream: s, window: w, class, classes });
                }
            }
        }
    }
    // A segment starts at every labelled window whose predecessor has another truth or none.
    let segments = streams.iter().map(|s| s.iter().enumerate().filter(|(i, w)| w.truth.is_some() && (*i == 0 || s[i - 1].truth != w.truth)).count()).sum();
    let mut sizes = Vec::new();
    let mut minimum_stable = None;
    for n in (1..=max_n.get()).step_by(2) {
        let size = FifoSize::new(n)?;
        let r = evaluate(streams, classes, size, hop_ms)?;
        if minimum_stable.is_none() && r.is_stable() {
            minimum_stable = Some(size);
        }
        sizes.push(r);
    }
    Ok(Calibration { minimum_stable, sizes, segments, windows, unscored })
}

fn evaluate(streams: &[Vec<Window>], classes: usize, size: FifoSize, hop_ms: f64) -> Result<SizeReport, CalibrationError> {
    let mut errors = 0usize;
    let mut windows = 0usize;
    let mut changes = 0usize;
    let mut never = 0usize;
    let mut delays: Vec<usize> = Vec::new();
    let mut voter = Voter::new(size, classes)?;
    for (si, stream) in streams.iter().enumerate() {
        voter.reset();
        // The current segment: its truth and first window.
        let mut segment: Option<(usize, usize)> = None;
        let mut reached: Option<usize> = None; // the output once the truth was reached
        let mut prev_out: Option<usize> = None;
        for (w, l) in stream.iter().enumerate() {
            let out = voter.push(l.predicted).map_err(|_| CalibrationError::ClassOutOfRange { stream: si, window: w, class: l.predicted, classes })?.class;
            let Some(truth) = l.truth else {
                // Not scored; the segment it interrupts ends here.
                if segment.take().is_some() && reached.is_none() {
                    never += 1;
                }
                reached = None;
                prev_out = Some(out);
                continue;
            };
            let seg_start = match segment {
                Some((t, start)) if t == truth => start,
                _ => {
                    if segment.is_some() && reached.is_none() {
                        never += 1;
                    }
                    segment = Some((truth, w));
                    reached = None;
                    w
                }
            };
            windows += 1;
            if out != truth {
                errors += 1;
            }
            match reached {
                None if out == truth => {
                    reached = Some(out);
                    delays.push(w - seg_start);
                }
                Some(_) if prev_out != Some(out) => changes += 1,
                _ => {}
            }
            prev_out = Some(out);
        }
        if segment.is_some() && reached.is_none() {
            never += 1;
        }
    }
    let worst = delays.iter().copied().max().unwrap_or(0);
    let mean = if delays.is_empty() { 0.0 } else { delays.iter().sum::<usize>() as f64 / delays.len() as f64 };
    Ok(SizeReport {
        n: size.get(),
        window_error_rate: errors as f64 / windows.max(1) as f64,
        changes_inside_segments: changes,
        segments_never_reached: never,
        worst_delay_windows: worst,
        mean_delay_windows: mean,
        worst_delay_ms: worst as f64 * hop_ms,
        mean_delay_ms: mean * hop_ms,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stream(parts: &[(usize, &[usize])]) -> Vec<Labelled> {
        parts.iter().flat_map(|(t, preds)| preds.iter().map(move |&p| Labelled { truth: *t, predicted: p })).collect()
    }

    #[test]
    fn isolated_errors_need_n3_and_pairs_need_n5() {
        // Gesture 0 then gesture 1; single wrong windows inside segment 0, and a pair of
        // consecutive wrong windows inside segment 1 (the paper saw at most two in a row).
        let s = stream(&[(0, &[0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, 0]), (1, &[1, 1, 1, 1, 4, 4, 1, 1, 1, 1, 1, 1])]);
        let c = calibrate(&[s], 5, FifoSize::new(7).unwrap(), 10.0).unwrap();
        assert_eq!(c.segments, 2);
        assert_eq!(c.windows, 24);
        let n: Vec<usize> = c.sizes.iter().map(|r| r.n).collect();
        assert_eq!(n, [1, 3, 5, 7]);
        assert!(!c.sizes[0].is_stable());
        assert_eq!(c.sizes[0].changes_inside_segments, 6); // 3 blips, 2 changes each
        assert!(!c.sizes[1].is_stable(), "n = 3 cannot hide two wrong windows in a row");
        assert!(c.sizes[2].is_stable());
        assert_eq!(c.minimum_stable, Some(FifoSize::new(5).unwrap()));
        // With n = 5 the switch to gesture 1 takes 3 windows (needs 3 of 5), and the first
        // segment, starting empty, is right at once (latest-class fallback).
        assert_eq!(c.sizes[2].worst_delay_windows, 2);
        assert_eq!(c.sizes[2].worst_delay_ms, 20.0);
        assert_eq!(c.sizes[0].window_error_rate, 4.0 / 24.0);
    }

    #[test]
    fn unlabelled_windows_are_voted_on_not_scored_and_end_their_segment() {
        let w = |t: Option<usize>, p: usize| Window { truth: t, predicted: p };
        // Gesture 0, a transition of three unlabelled windows, then gesture 1, at n = 5.
        let run = |transition: usize| {
            let s: Vec<Window> = [w(Some(0), 0), w(Some(0), 0), w(Some(0), 0), w(None, transition), w(None, transition), w(None, transition), w(Some(1), 1), w(Some(1), 1), w(Some(1), 1)].to_vec();
            calibrate_windows(&[s], 2, FifoSize::new(5).unwrap(), 10.0).unwrap()
        };
        let c = run(1);
        assert_eq!((c.segments, c.windows, c.unscored), (2, 6, 3));
        // The FIFO carries the transition's votes for 1: gesture 1 is voted at once.
        assert_eq!((c.sizes[2].window_error_rate, c.sizes[2].worst_delay_windows, c.sizes[2].segments_never_reached), (0.0, 0, 0));
        // A transition still voted 0 keeps the FIFO on 0: gesture 1 needs three of five windows,
        // as it would live (a voter restarted after the transition would switch at once).
        let c = run(0);
        assert_eq!((c.sizes[2].worst_delay_windows, c.sizes[2].worst_delay_ms), (2, 20.0));
        assert_eq!(c.sizes[2].window_error_rate, 2.0 / 6.0);
        // A labelled gesture interrupted by an unlabelled window is two segments.
        let split = [w(Some(0), 0), w(None, 0), w(Some(0), 0)].to_vec();
        assert_eq!(calibrate_windows(&[split], 2, FifoSize::new(1).unwrap(), 10.0).unwrap().segments, 2);
        // Only unlabelled windows: nothing to calibrate on.
        assert_eq!(calibrate_windows(&[vec![w(None, 0)]], 2, FifoSize::PAPER, 10.0).unwrap_err(), CalibrationError::Empty);
    }

    #[test]
    fn bad_input_is_refused() {
        let s = stream(&[(0, &[0, 7])]);
        assert_eq!(calibrate(&[s], 5, FifoSize::PAPER, 10.0).unwrap_err().to_string(), "stream 0, window 1: class 7 is out of range: there are 5 classes");
        assert_eq!(calibrate(&[], 5, FifoSize::PAPER, 10.0).unwrap_err(), CalibrationError::Empty);
        assert!(calibrate(&[stream(&[(0, &[0])])], 5, FifoSize::PAPER, 0.0).is_err());
    }
}
