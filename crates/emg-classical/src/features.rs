//! Window features, as `emg_hand.classical` computes them: a window is `[T, C]` channels-last
//! in the units the model was fitted in (mV), and thresholds are in the same units.

use serde::{Deserialize, Serialize};

/// Amplitude below which a zero crossing or a slope sign change is noise, mV (the simulator's
/// and a dry electrode's baseline noise is a few microvolts RMS).
pub const THRESHOLD_MV: f64 = 0.005;

/// Most channels a window may have (a 256-channel grid gives 33,920 log-TD + covariance
/// features, the most a model file may hold).
pub const MAX_CHANNELS: usize = 256;

/// Added inside every logarithm, so that a silent channel gives a finite feature.
const LOG_EPS: f64 = 1e-9;

/// Which features a window gives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureSet {
    /// Hudgins' time-domain set per channel: mean absolute value, waveform length, zero
    /// crossings, slope sign changes (`[MAV; C] [WL; C] [ZC; C] [SSC; C]`).
    HudginsTd,
    /// log MAV, log WL, ZC and SSC as rates, log variance per channel, then the channels'
    /// correlations (upper triangle, row by row): the spatial pattern that tells neighbouring
    /// fingers apart.
    LogTdCov,
}

impl FeatureSet {
    /// Every set, in the order `--features` lists them.
    pub const ALL: [FeatureSet; 2] = [FeatureSet::HudginsTd, FeatureSet::LogTdCov];

    /// The name files and flags use.
    pub fn name(self) -> &'static str {
        match self {
            FeatureSet::HudginsTd => "hudgins_td",
            FeatureSet::LogTdCov => "log_td_cov",
        }
    }

    /// The set named `name`.
    pub fn parse(name: &str) -> Option<FeatureSet> {
        FeatureSet::ALL.into_iter().find(|f| f.name() == name)
    }

    /// Features per window for `channels` channels.
    pub fn len(self, channels: usize) -> usize {
        match self {
            FeatureSet::HudginsTd => 4 * channels,
            FeatureSet::LogTdCov => 5 * channels + channels * channels.saturating_sub(1) / 2,
        }
    }
}

/// Computes one feature set on windows of one shape; holds its scratch, so a window costs no
/// allocation.
#[derive(Debug, Clone)]
pub struct Extractor {
    set: FeatureSet,
    channels: usize,
    frames: usize,
    threshold: f64,
    mean: Vec<f64>,
    cov: Vec<f64>,
    centred: Vec<f64>,
    scratch: Vec<f64>,
}

/// Equal when they compute the same features (the scratch is not compared).
impl PartialEq for Extractor {
    fn eq(&self, o: &Self) -> bool {
        (self.set, self.channels, self.frames, self.threshold) == (o.set, o.channels, o.frames, o.threshold)
    }
}

impl Extractor {
    /// For windows of `frames` x `channels` (at least 3 frames, 1 to [`MAX_CHANNELS`] channels).
    pub fn new(set: FeatureSet, frames: usize, channels: usize, threshold: f64) -> Option<Extractor> {
        if frames < 3 || channels == 0 || channels > MAX_CHANNELS || !(threshold.is_finite() && threshold >= 0.0) {
            return None;
        }
        let cov = if set == FeatureSet::LogTdCov { channels * channels } else { 0 };
        Some(Extractor { set, channels, frames, threshold, mean: vec![0.0; channels], cov: vec![0.0; cov], centred: vec![0.0; channels], scratch: vec![0.0; 6 * channels] })
    }

    /// The feature set.
    pub fn set(&self) -> FeatureSet {
        self.set
    }

    /// Features per window.
    pub fn len(&self) -> usize {
        self.set.len(self.channels)
    }

    /// Whether a window gives no feature (never: at least one channel).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Frames per window.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Channels per frame.
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// The window's features into `out` (`len()` values). `window` is `frames x channels`,
    /// channels-last; a shorter or longer one is refused (false), nothing written. One pass over
    /// the frames for the time-domain counts (branch-free: the comparisons are added, not
    /// branched on), a second, centred one for the covariance.
    pub fn compute(&mut self, window: &[f32], out: &mut [f64]) -> bool {
        let (t, c) = (self.frames, self.channels);
        if window.len() != t * c || out.len() != self.len() {
            return false;
        }
        let thr = self.threshold;
        let tf = t as f64;
        // Scratch, by quantity: sum |x|, WL, ZC, SSC, the previous sample, the previous step.
        let (abs, rest) = self.scratch.split_at_mut(c);
        let (wl, rest) = rest.split_at_mut(c);
        let (zc, rest) = rest.split_at_mut(c);
        let (ssc, rest) = rest.split_at_mut(c);
        let (prev, step) = rest.split_at_mut(c);
        for (ch, &v) in window[..c].iter().enumerate() {
            let v = f64::from(v);
            (abs[ch], wl[ch], zc[ch], ssc[ch], prev[ch], step[ch]) = (v.abs(), 0.0, 0.0, 0.0, v, 0.0);
        }
        for frame in window.chunks_exact(c).skip(1) {
            for ch in 0..c {
                let v = f64::from(frame[ch]);
                let (a, d) = (prev[ch], v - prev[ch]);
                abs[ch] += v.abs();
                wl[ch] += d.abs();
                zc[ch] += f64::from(u8::from(a * v < 0.0 && d.abs() >= thr));
                // The first step is 0, so the first frame pair counts no slope change.
                let d1 = step[ch];
                ssc[ch] += f64::from(u8::from(d1 * d < 0.0 && (d1.abs() >= thr || d.abs() >= thr)));
                prev[ch] = v;
                step[ch] = d;
            }
        }
        let log = self.set == FeatureSet::LogTdCov;
        for ch in 0..c {
            let mav = abs[ch] / tf;
            if log {
                out[ch] = (mav + LOG_EPS).ln();
                out[c + ch] = (wl[ch] + LOG_EPS).ln();
                out[2 * c + ch] = zc[ch] / tf;
                out[3 * c + ch] = ssc[ch] / tf;
            } else {
                out[ch] = mav;
                out[c + ch] = wl[ch];
                out[2 * c + ch] = zc[ch];
                out[3 * c + ch] = ssc[ch];
            }
        }
        if !log {
            return true;
        }
        self.mean.fill(0.0);
        for frame in window.chunks_exact(c) {
            for (m, &v) in self.mean.iter_mut().zip(frame) {
                *m += f64::from(v);
            }
        }
        for m in &mut self.mean {
            *m /= tf;
        }
        self.cov.fill(0.0);
        let centred = &mut self.centred;
        for frame in window.chunks_exact(c) {
            for ((x, &v), m) in centred.iter_mut().zip(frame).zip(&self.mean) {
                *x = f64::from(v) - m;
            }
            for i in 0..c {
                let di = centred[i];
                let row = &mut self.cov[i * c..(i + 1) * c];
                for j in i..c {
                    row[j] += di * centred[j];
                }
            }
        }
        for v in &mut self.cov {
            *v /= tf;
        }
        for ch in 0..c {
            out[4 * c + ch] = (self.cov[ch * c + ch] + LOG_EPS).ln();
        }
        let sd = |i: usize, cov: &[f64]| cov[i * c + i].max(1e-18).sqrt();
        let mut k = 5 * c;
        for i in 0..c {
            for j in i + 1..c {
                out[k] = self.cov[i * c + j] / (sd(i, &self.cov) * sd(j, &self.cov));
                k += 1;
            }
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hudgins_features_count_what_a_person_would_count() {
        // One channel: 0.1, -0.1, 0.1, 0.1, -0.002 (mV).
        let w = [0.1f32, -0.1, 0.1, 0.1, -0.002];
        let mut e = Extractor::new(FeatureSet::HudginsTd, 5, 1, THRESHOLD_MV).unwrap();
        let mut out = [0.0; 4];
        assert!(e.compute(&w, &mut out));
        let mav = (0.1f64 + 0.1 + 0.1 + 0.1 + 0.002) / 5.0;
        assert!((out[0] - mav).abs() < 1e-7, "{out:?}");
        // Crossings: 0.1 -> -0.1, -0.1 -> 0.1, 0.1 -> -0.002 (step 0.102 >= 0.005): 3.
        assert_eq!(out[2], 3.0);
        // Slope changes: down-up, up-flat (no: 0 * x), flat-down (no): 1.
        assert_eq!(out[3], 1.0);
        assert!(!e.compute(&w[..4], &mut out), "a short window must be refused");
    }

    #[test]
    fn correlation_of_a_channel_with_its_copy_is_one_and_with_its_negative_minus_one() {
        let t = 50;
        let mut w = vec![0.0f32; t * 3];
        for f in 0..t {
            let v = ((f * 7 % 11) as f32 - 5.0) * 0.01;
            w[f * 3] = v;
            w[f * 3 + 1] = v;
            w[f * 3 + 2] = -v;
        }
        let mut e = Extractor::new(FeatureSet::LogTdCov, t, 3, THRESHOLD_MV).unwrap();
        let mut out = vec![0.0; e.len()];
        assert_eq!(out.len(), 15 + 3);
        assert!(e.compute(&w, &mut out));
        let corr = &out[15..];
        assert!((corr[0] - 1.0).abs() < 1e-6 && (corr[1] + 1.0).abs() < 1e-6 && (corr[2] + 1.0).abs() < 1e-6, "{corr:?}");
    }
}
