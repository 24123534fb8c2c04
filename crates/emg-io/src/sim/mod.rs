//! A surface-EMG simulator for an 8-electrode forearm ring, with the paper's 15 finger
//! gestures. See the crate docs ("The simulator") for the model and its parameters.

mod anatomy;
mod filter;
pub(crate) mod rng;

use std::f64::consts::PI;

use anatomy::{nominal_activation, MUSCLES};
use filter::{BandPass, Biquad};
use rng::Rng;

use crate::stream::{Chunk, Label, Source, StreamInfo};

pub use anatomy::THUMB;

/// Names of the simulated muscles / compartments, in model order.
pub fn muscle_names() -> impl Iterator<Item = &'static str> {
    MUSCLES.iter().map(|m| m.name)
}

/// Number of gestures (the paper's Table VI).
pub const GESTURES: usize = 15;

/// One constant-gesture (or rest) segment of a schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    /// Gesture class, or `None` for rest.
    pub gesture: Label,
    /// Repetition index (0-based) of this gesture in the schedule.
    pub rep: u32,
    /// First frame.
    pub start: u64,
    /// Frames.
    pub frames: u64,
}

/// What the simulated subject does.
#[derive(Debug, Clone, PartialEq)]
pub enum Schedule {
    /// Like the paper's data set: for each repetition, each gesture held `hold_s`, each followed
    /// by `rest_s` of rest (0 for none).
    Paper {
        /// Repetitions (3 in the data set).
        reps: u32,
        /// Seconds per gesture (20 in the data set).
        hold_s: f64,
        /// Seconds of rest after each gesture.
        rest_s: f64,
    },
    /// Random gestures, each held for a uniform time in `hold_s`, with rest of `rest_s` between
    /// (0 for none); `count` segments, or endless when `None`.
    Random {
        /// Hold-time range, seconds.
        hold_s: (f64, f64),
        /// Rest between gestures, seconds.
        rest_s: f64,
        /// Gestures before the stream ends, or endless.
        count: Option<u32>,
    },
    /// A given sequence: each step a gesture (or rest, `None`) held for its seconds, then the
    /// stream ends. What a prompted recording asks of a person (`daemon collect`), performed
    /// by the simulated subject.
    Script(Vec<(Label, f64)>),
}

/// A lift-off fault on one electrode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiftOff {
    /// Electrode.
    pub channel: usize,
    /// From this time, seconds.
    pub at_s: f64,
    /// Flat (a disconnected, shorted input) or railed (a floating input saturating the amplifier).
    pub kind: LiftOffKind,
}

/// How a lifted electrode reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiftOffKind {
    /// 0 mV.
    Flat,
    /// Large low-frequency drift plus strong mains pick-up, clipped at the amplifier's rail.
    Railed,
}

/// Simulator configuration. Everything random derives from `subject_seed` (the person: anatomy,
/// armband placement, gains, muscle strategy) and `session_seed` (this sitting: noise,
/// small re-placement, schedule order for random schedules).
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Frames per second.
    pub sample_rate_hz: f64,
    /// Electrodes, evenly spaced around the forearm.
    pub channels: usize,
    /// The person.
    pub subject_seed: u64,
    /// This session.
    pub session_seed: u64,
    /// What they do.
    pub schedule: Schedule,
    /// Mains frequency, Hz (50 or 60).
    pub powerline_hz: f64,
    /// Range of the armband's rotation between subjects, +- degrees (electrodes are 360/channels
    /// degrees apart).
    pub rotation_range_deg: f64,
    /// Motion artefacts per second (0 for none).
    pub artefact_rate_hz: f64,
    /// Electrode lift-off faults.
    pub lift_off: Vec<LiftOff>,
    /// Amplifier rail, mV at the electrode: outputs are clipped here.
    pub rail_mv: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            sample_rate_hz: 2000.0,
            channels: 8,
            subject_seed: 1,
            session_seed: 1,
            schedule: Schedule::Paper { reps: 3, hold_s: 20.0, rest_s: 2.0 },
            powerline_hz: 50.0,
            rotation_range_deg: 30.0,
            artefact_rate_hz: 0.0,
            lift_off: Vec::new(),
            rail_mv: 5.0,
        }
    }
}

/// Bad simulator configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// A field out of range.
    #[error("simulator field `{field}`: {reason}")]
    Field {
        /// Field.
        field: &'static str,
        /// Why.
        reason: String,
    },
}

/// Everything that makes one person's EMG theirs.
#[derive(Debug, Clone)]
struct Subject {
    /// mixing[e][m]: skin gain from muscle m to electrode e.
    mixing: Vec<[f64; 18]>,
    /// Per-muscle amplitude at full activation, mV at an electrode right above it.
    mvc_mv: [f64; 18],
    /// Per-gesture, per-muscle activation (the person's strategy).
    activation: Vec<[f64; 18]>,
    /// Per-muscle spectral low-pass corner, Hz (fibre type, conduction velocity).
    corner_hz: [f64; 18],
    /// Per-electrode gain (skin contact, amplifier).
    gain: Vec<f64>,
    /// Per-electrode baseline noise, mV RMS.
    noise_mv: Vec<f64>,
    /// Per-electrode mains pick-up amplitude (mV) and phase.
    mains: Vec<(f64, f64)>,
}

impl Subject {
    fn new(cfg: &SimConfig) -> Self {
        let mut r = Rng::derive(cfg.subject_seed, 0x5B1EC7);
        let mut s = Rng::derive(cfg.session_seed ^ cfg.subject_seed.rotate_left(17), 0x5E55);
        let c = cfg.channels;
        let rotation = r.range(-cfg.rotation_range_deg, cfg.rotation_range_deg) + 4.0 * s.normal();
        let girth = r.lognormal(0.12); // a thicker forearm spreads signals wider
        let muscles: Vec<(f64, f64, f64)> = MUSCLES.iter().map(|m| (m.angle + 8.0 * r.normal(), m.depth * r.lognormal(0.15), m.spread * girth * r.lognormal(0.12))).collect();
        let mixing = (0..c)
            .map(|e| {
                let phi = 360.0 * e as f64 / c as f64 + rotation;
                let mut row = [0.0; 18];
                for (m, &(angle, depth, spread)) in muscles.iter().enumerate() {
                    let d = wrap_deg(phi - angle);
                    row[m] = depth * (-(d * d) / (2.0 * spread * spread)).exp();
                }
                row
            })
            .collect();
        let mut mvc_mv = [0.0; 18];
        let mut corner_hz = [0.0; 18];
        for m in 0..18 {
            mvc_mv[m] = 0.6 * r.lognormal(0.3);
            corner_hz[m] = r.range(110.0, 260.0);
        }
        let activation = (0..GESTURES)
            .map(|g| {
                let nominal = nominal_activation(g);
                let mut a = [0.0; 18];
                for m in 0..18 {
                    a[m] = (nominal[m] * r.lognormal(0.3) + 0.03 * r.uniform()).min(1.0);
                }
                a
            })
            .collect();
        let gain = (0..c).map(|_| r.lognormal(0.2) * s.lognormal(0.08)).collect();
        let noise_level = r.range(0.003, 0.012);
        let noise_mv = (0..c).map(|_| noise_level * s.lognormal(0.2)).collect();
        let mains_level = s.range(0.004, 0.03);
        let mains = (0..c).map(|_| (mains_level * s.lognormal(0.4), s.range(0.0, 2.0 * PI))).collect();
        Subject { mixing, mvc_mv, activation, corner_hz, gain, noise_mv, mains }
    }
}

fn wrap_deg(d: f64) -> f64 {
    (d + 180.0).rem_euclid(360.0) - 180.0
}

/// Per-muscle signal generator state.
#[derive(Debug, Clone)]
struct MuscleState {
    band: BandPass,
    shape: Biquad,
    /// 1 / RMS of the shaped noise, so the source has unit RMS.
    norm: f64,
    fluct: Biquad,
    fluct_norm: f64,
    act: f64,
}

/// The simulator: a [`Source`] of labelled frames.
#[derive(Debug, Clone)]
pub struct Simulator {
    cfg: SimConfig,
    info: StreamInfo,
    subject: Subject,
    muscles: Vec<MuscleState>,
    noise_rng: Rng,
    sched_rng: Rng,
    segments: Vec<Segment>,
    seg_index: usize,
    current: Option<Segment>,
    seq: u64,
    reps: [u32; GESTURES],
    artefacts: Vec<Artefact>,
    drift: Vec<Biquad>,
    /// 1 / RMS of the drift filter's output on unit white noise.
    drift_norm: f64,
    /// Activation smoothing per sample (onset / offset ramps of about 120 ms).
    alpha: f64,
}

#[derive(Debug, Clone, Copy)]
struct Artefact {
    channel_mask: u32,
    start: u64,
    frames: u64,
    amplitude: f64,
}

impl Simulator {
    /// A simulator; checks the configuration.
    // `!(x > 0.0)` on purpose: it refuses NaN too, which `x <= 0.0` would let through.
    #[allow(clippy::neg_cmp_op_on_partial_ord, clippy::nonminimal_bool)]
    pub fn new(cfg: SimConfig) -> Result<Self, SimError> {
        let bad = |field, reason: String| Err(SimError::Field { field, reason });
        if !(cfg.sample_rate_hz.is_finite() && cfg.sample_rate_hz >= 100.0) {
            return bad("sample_rate_hz", format!("must be >= 100, found {}", cfg.sample_rate_hz));
        }
        if cfg.channels == 0 || cfg.channels > 32 {
            return bad("channels", format!("must be in 1..=32, found {}", cfg.channels));
        }
        if !(cfg.powerline_hz > 0.0 && cfg.powerline_hz < cfg.sample_rate_hz / 2.0) {
            return bad("powerline_hz", format!("must be in (0, fs/2), found {}", cfg.powerline_hz));
        }
        if !(cfg.rail_mv > 0.0) {
            return bad("rail_mv", format!("must be positive, found {}", cfg.rail_mv));
        }
        if !(cfg.artefact_rate_hz >= 0.0 && cfg.artefact_rate_hz.is_finite()) {
            return bad("artefact_rate_hz", format!("must be >= 0, found {}", cfg.artefact_rate_hz));
        }
        for l in &cfg.lift_off {
            if l.channel >= cfg.channels || !(l.at_s >= 0.0) {
                return bad("lift_off", format!("channel {} at {} s is out of range", l.channel, l.at_s));
            }
        }
        match &cfg.schedule {
            &Schedule::Paper { reps, hold_s, rest_s } => {
                if reps == 0 || !(hold_s > 0.0) || !(rest_s >= 0.0) {
                    return bad("schedule", format!("paper schedule needs reps >= 1, hold > 0, rest >= 0; found {reps}, {hold_s}, {rest_s}"));
                }
            }
            &Schedule::Random { hold_s: (lo, hi), rest_s, count } => {
                if !(lo > 0.0 && hi >= lo) || !(rest_s >= 0.0) || count == Some(0) {
                    return bad("schedule", format!("random schedule needs 0 < min hold <= max hold, rest >= 0, count >= 1; found ({lo}, {hi}), {rest_s}, {count:?}"));
                }
            }
            Schedule::Script(steps) => {
                if steps.is_empty() {
                    return bad("schedule", "a script needs at least one step".into());
                }
                if let Some((i, (g, secs))) = steps.iter().enumerate().find(|(_, (g, secs))| !(secs.is_finite() && *secs > 0.0 && *secs <= 86_400.0) || g.is_some_and(|g| usize::from(g) >= GESTURES)) {
                    return bad("schedule", format!("script step {i}: gesture {g:?} for {secs} s (gestures 0..{GESTURES}, 0 < seconds <= 86400)"));
                }
            }
        }
        let fs = cfg.sample_rate_hz;
        let subject = Subject::new(&cfg);
        let mut calib = Rng::derive(cfg.subject_seed, 0xCA11B);
        let hi = (0.45 * fs).min(450.0);
        let muscles = (0..18)
            .map(|m| {
                let band = BandPass::new(20.0, hi, fs);
                let shape = Biquad::lowpass(subject.corner_hz[m].min(0.45 * fs), fs);
                let fluct = Biquad::lowpass(2.0, fs);
                // Measure the filters' noise gains once so sources have unit RMS.
                let (mut b, mut s, mut f) = (band, shape, fluct);
                let n = (2.0 * fs) as usize;
                let (mut e1, mut e2) = (0.0, 0.0);
                for i in 0..n {
                    let v = s.step(b.step(calib.normal()));
                    let w = f.step(calib.normal());
                    if i > n / 4 {
                        e1 += v * v;
                        e2 += w * w;
                    }
                }
                let k = (n - n / 4 - 1) as f64;
                MuscleState { band, shape, norm: 1.0 / (e1 / k).sqrt().max(1e-12), fluct, fluct_norm: 1.0 / (e2 / k).sqrt().max(1e-12), act: 0.0 }
            })
            .collect();
        let sched_rng = Rng::derive(cfg.session_seed, 0x5C4ED);
        let segments = match &cfg.schedule {
            &Schedule::Paper { reps, hold_s, rest_s } => {
                let mut v = Vec::new();
                let mut start = 0u64;
                for rep in 0..reps {
                    for g in 0..GESTURES {
                        let frames = (hold_s * fs).round() as u64;
                        v.push(Segment { gesture: Some(g as u8), rep, start, frames });
                        start += frames;
                        let rest = (rest_s * fs).round() as u64;
                        if rest > 0 {
                            v.push(Segment { gesture: None, rep, start, frames: rest });
                            start += rest;
                        }
                    }
                }
                v
            }
            Schedule::Random { .. } => Vec::new(),
            Schedule::Script(steps) => {
                let mut reps = [0u32; GESTURES];
                let mut start = 0u64;
                steps
                    .iter()
                    .map(|&(gesture, secs)| {
                        let frames = (secs * fs).round().max(1.0) as u64;
                        let rep = gesture.map_or(0, |g| {
                            reps[usize::from(g)] += 1;
                            reps[usize::from(g)] - 1
                        });
                        let seg = Segment { gesture, rep, start, frames };
                        start += frames;
                        seg
                    })
                    .collect()
            }
        };
        let info = StreamInfo { channels: cfg.channels, sample_rate_hz: fs, units: "mV".into() };
        let noise_rng = Rng::derive(cfg.session_seed, 0x901E ^ cfg.subject_seed);
        let drift: Vec<Biquad> = (0..cfg.channels).map(|_| Biquad::lowpass(1.5, fs)).collect();
        let drift_norm = {
            let mut f = Biquad::lowpass(1.5, fs);
            let n = (20.0 * fs) as usize;
            let mut e = 0.0;
            for i in 0..n {
                let v = f.step(calib.normal());
                if i > n / 4 {
                    e += v * v;
                }
            }
            1.0 / (e / (n - n / 4 - 1) as f64).sqrt().max(1e-12)
        };
        let alpha = 1.0 - (-1.0 / (0.12 * fs)).exp();
        Ok(Simulator { cfg, info, subject, muscles, noise_rng, sched_rng, segments, seg_index: 0, current: None, seq: 0, reps: [0; GESTURES], artefacts: Vec::new(), drift, drift_norm, alpha })
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// The whole schedule, for finite precomputed (paper) schedules; empty for random ones.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// Frames in the whole session, if finite.
    pub fn total_frames(&self) -> Option<u64> {
        match self.cfg.schedule {
            Schedule::Paper { .. } | Schedule::Script(_) => self.segments.last().map(|s| s.start + s.frames),
            Schedule::Random { .. } => None,
        }
    }

    /// The segment the next frame belongs to (None once a finite schedule has ended).
    fn segment_for(&mut self, seq: u64) -> Option<Segment> {
        if let Some(c) = self.current {
            if seq < c.start + c.frames {
                return Some(c);
            }
        }
        let fs = self.cfg.sample_rate_hz;
        let next = match self.cfg.schedule {
            Schedule::Paper { .. } | Schedule::Script(_) => {
                let s = self.segments.get(self.seg_index).copied();
                self.seg_index += 1;
                s
            }
            Schedule::Random { hold_s: (lo, hi), rest_s, count } => {
                let prev_was_gesture = self.current.is_some_and(|c| c.gesture.is_some());
                if rest_s > 0.0 && prev_was_gesture {
                    Some(Segment { gesture: None, rep: 0, start: seq, frames: (rest_s * fs).round().max(1.0) as u64 })
                } else if count.is_some_and(|n| self.seg_index as u32 >= n) {
                    None
                } else {
                    self.seg_index += 1;
                    let prev = self.current.and_then(|c| c.gesture);
                    let mut g = (self.sched_rng.uniform() * GESTURES as f64) as u8 % GESTURES as u8;
                    if Some(g) == prev {
                        g = (g + 1 + (self.sched_rng.uniform() * (GESTURES - 1) as f64) as u8) % GESTURES as u8;
                    }
                    let rep = self.reps[g as usize];
                    self.reps[g as usize] += 1;
                    let frames = (self.sched_rng.range(lo, hi) * fs).round().max(1.0) as u64;
                    Some(Segment { gesture: Some(g), rep, start: seq, frames })
                }
            }
        };
        self.current = next;
        next
    }

    fn maybe_start_artefact(&mut self, seq: u64) {
        let fs = self.cfg.sample_rate_hz;
        if self.cfg.artefact_rate_hz <= 0.0 || self.noise_rng.uniform() >= self.cfg.artefact_rate_hz / fs {
            return;
        }
        let mut mask = 0u32;
        let first = (self.noise_rng.uniform() * self.cfg.channels as f64) as usize % self.cfg.channels;
        let width = 1 + (self.noise_rng.uniform() * 3.0) as usize;
        for k in 0..width {
            mask |= 1 << ((first + k) % self.cfg.channels);
        }
        let frames = (self.noise_rng.range(0.05, 0.3) * fs) as u64;
        let amplitude = self.noise_rng.range(0.5, 3.0) * if self.noise_rng.uniform() < 0.5 { -1.0 } else { 1.0 };
        self.artefacts.retain(|a| a.start + a.frames > seq);
        if self.artefacts.len() < 8 {
            self.artefacts.push(Artefact { channel_mask: mask, start: seq, frames, amplitude });
        }
    }

    fn frame(&mut self, seq: u64, segment: Segment, out: &mut [f32]) {
        let fs = self.cfg.sample_rate_hz;
        let t = seq as f64 / fs;
        let target: [f64; 18] = match segment.gesture {
            Some(g) => self.subject.activation[g as usize],
            None => [0.01; 18],
        };
        let mut amp = [0.0f64; 18];
        for (m, st) in self.muscles.iter_mut().enumerate() {
            st.act += self.alpha * (target[m] - st.act);
            let fluct = 1.0 + 0.15 * st.fluct.step(self.noise_rng.normal()) * st.fluct_norm;
            let source = st.shape.step(st.band.step(self.noise_rng.normal())) * st.norm;
            amp[m] = self.subject.mvc_mv[m] * st.act * fluct.max(0.0) * source;
        }
        self.maybe_start_artefact(seq);
        let mains_w = 2.0 * PI * self.cfg.powerline_hz;
        let rail = self.cfg.rail_mv;
        for (e, o) in out.iter_mut().enumerate() {
            let row = &self.subject.mixing[e];
            let emg: f64 = row.iter().zip(&amp).map(|(g, a)| g * a).sum();
            let (ma, mp) = self.subject.mains[e];
            let mut v = self.subject.gain[e] * emg + self.subject.noise_mv[e] * self.noise_rng.normal() + ma * (mains_w * t + mp).sin();
            for a in &self.artefacts {
                if a.channel_mask & (1 << e) != 0 && seq >= a.start && seq < a.start + a.frames {
                    let phase = (seq - a.start) as f64 / a.frames as f64;
                    v += a.amplitude * (PI * phase).sin();
                }
            }
            let drift = self.drift[e].step(self.noise_rng.normal());
            for l in &self.cfg.lift_off {
                if l.channel == e && t >= l.at_s {
                    v = match l.kind {
                        LiftOffKind::Flat => 0.0,
                        // A floating input wanders several rails wide and picks up strong mains.
                        LiftOffKind::Railed => 3.0 * rail * drift * self.drift_norm + 0.5 * rail * (mains_w * t).sin(),
                    };
                }
            }
            *o = v.clamp(-rail, rail) as f32;
        }
    }
}

impl Source for Simulator {
    type Error = std::convert::Infallible;

    fn info(&self) -> &StreamInfo {
        &self.info
    }

    fn read(&mut self, frames: &mut [f32], labels: &mut [Label]) -> Result<Option<Chunk>, Self::Error> {
        let c = self.cfg.channels;
        let cap = (frames.len() / c).min(labels.len());
        let first_seq = self.seq;
        let mut n = 0;
        while n < cap {
            let Some(seg) = self.segment_for(self.seq) else { break };
            let seq = self.seq;
            self.frame(seq, seg, &mut frames[n * c..(n + 1) * c]);
            labels[n] = seg.gesture;
            self.seq += 1;
            n += 1;
        }
        if n == 0 {
            return Ok(None);
        }
        let timestamp_ns = (first_seq as f64 * 1e9 / self.cfg.sample_rate_hz).round() as u64;
        Ok(Some(Chunk { frames: n, first_seq, timestamp_ns }))
    }
}
