//! The model boundary: a model file of either family (the Table I network, or classical
//! features with a Gaussian discriminant), what it says about the stream it classifies, and the
//! engine that turns a window into class probabilities. Live, replay, calibrate, collect and
//! the reload all go through [`AnyModel`]; the stages see only [`WindowClassifier`].

use std::path::Path;
use std::sync::Arc;

use anyhow::Context;

use crate::config::ModelConfig;

/// Which family a model file is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// A Conv1D network on the raw window (emg-cnn).
    Network,
    /// Window features and LDA / QDA (emg-classical).
    Classical,
}

impl Family {
    /// The name the daemon prints.
    pub fn name(self) -> &'static str {
        match self {
            Family::Network => "network",
            Family::Classical => "classical",
        }
    }
}

/// What a model says about the stream it classifies: what the source, the voter, the look-up
/// table and a reload are judged against.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDesc {
    /// One name per output, in output order.
    pub class_names: Vec<String>,
    /// Samples per second per channel.
    pub sample_rate_hz: f64,
    /// The samples' unit.
    pub units: String,
    /// Channels per frame.
    pub channels: usize,
    /// Frames per window.
    pub window: usize,
}

impl From<&emg_cnn::ModelSpec> for ModelDesc {
    fn from(s: &emg_cnn::ModelSpec) -> ModelDesc {
        ModelDesc { class_names: s.class_names.clone(), sample_rate_hz: s.sample_rate_hz, units: s.units.clone(), channels: s.input.channels, window: s.input.time }
    }
}

impl ModelDesc {
    /// Refuses a session (or a stream) that is not this model's input, naming the first
    /// difference and both sides: channels, rate, units, then the classes its labels name (a
    /// session that names none is taken on its shape). `what` names the session, `model` the
    /// model's file.
    pub fn check_session(&self, s: &emg_io::session_desc::SessionDesc, what: &str, model: &std::path::Path) -> anyhow::Result<()> {
        let m = format!("the model {}", model.display());
        if s.channels != self.channels {
            anyhow::bail!("{what} has {} channels, {m} takes {}", s.channels, self.channels);
        }
        if s.sample_rate_hz != self.sample_rate_hz {
            anyhow::bail!("{what} was recorded at {} Hz, {m} expects {} Hz", s.sample_rate_hz, self.sample_rate_hz);
        }
        if s.units != self.units {
            anyhow::bail!("{what} holds {}, {m} takes {}", s.units, self.units);
        }
        if let Some(d) = s.class_names.as_deref().and_then(|names| emg_io::session_desc::class_difference(names, &self.class_names, what, &m)) {
            anyhow::bail!("{d}: its labels would be scored (or trained) as other gestures");
        }
        Ok(())
    }
}

/// A window in, class probabilities out: what the inference stage runs.
pub trait WindowClassifier: Send + std::fmt::Debug {
    /// The probabilities of one `window x channels` channels-last window into `probabilities`
    /// (one per class). False when the engine could not run (a shape it was not built for).
    fn classify(&mut self, window: &[f32], probabilities: &mut [f32]) -> bool;
    /// What runs it (kernel, precision, threads; or features and discriminant), for the logs.
    fn engine(&self) -> String;
    /// The time the calling thread has slept so far waiting for the engine's other threads,
    /// summed over every window (zero for an engine on one thread). No default: a wrapper
    /// that did not pass it on would hide the engine's.
    fn asleep_for_workers(&self) -> std::time::Duration;
}

/// The median time of `runs` windows of zeros (`window x channels`) on the calling thread:
/// what a reload that changes the family measures, since the work of a window does not carry
/// over from one family's engine to the other's. It allocates the window and the times.
pub fn time_engine(engine: &mut dyn WindowClassifier, desc: &ModelDesc, runs: usize) -> std::time::Duration {
    let w = vec![0.0f32; desc.window * desc.channels];
    let mut p = vec![0.0f32; desc.class_names.len()];
    let _ = engine.classify(&w, &mut p);
    let mut t: Vec<std::time::Duration> = (0..runs.max(1))
        .map(|_| {
            let t0 = std::time::Instant::now();
            let _ = engine.classify(&w, &mut p);
            t0.elapsed()
        })
        .collect();
    t.sort_unstable();
    t[t.len() / 2]
}

impl WindowClassifier for emg_cnn::Session {
    fn classify(&mut self, window: &[f32], probabilities: &mut [f32]) -> bool {
        self.run_one(window, probabilities).is_ok()
    }

    fn asleep_for_workers(&self) -> std::time::Duration {
        emg_cnn::Session::asleep_for_workers(self)
    }

    fn engine(&self) -> String {
        let c = self.config();
        format!("{} {:?}, {} thread{}", c.kernel, c.precision, c.threads, if c.threads == 1 { "" } else { "s" }).to_lowercase()
    }
}

impl WindowClassifier for emg_classical::Runner {
    fn classify(&mut self, window: &[f32], probabilities: &mut [f32]) -> bool {
        self.run(window, probabilities)
    }

    fn asleep_for_workers(&self) -> std::time::Duration {
        std::time::Duration::ZERO // one thread
    }

    fn engine(&self) -> String {
        let m = self.model();
        format!("classical {} on {} ({} features), 1 thread", m.fit.classifier.name(), m.fit.features.name(), m.discriminant.features())
    }
}

/// A loaded, checked model of either family.
#[derive(Debug, Clone)]
pub enum AnyModel {
    /// The network.
    Network(Arc<emg_cnn::Model>),
    /// The classical model.
    Classical(Arc<emg_classical::ClassicalModel>),
}

/// Why a model file was refused; `size` when a size limit refused it (a reload says where
/// its limit came from).
#[derive(Debug)]
pub struct Refused {
    /// Whether a size limit refused it.
    pub size: bool,
    /// What was wrong, naming the file.
    pub error: anyhow::Error,
}

impl AnyModel {
    /// Reads either family's file under the start-up limits.
    pub fn load(path: &Path) -> anyhow::Result<AnyModel> {
        Self::load_with_limits(path, &emg_cnn::LoadLimits::DEFAULT).map_err(|r| r.error)
    }

    /// Reads either family's file: the safetensors header's metadata says which; a network
    /// under `limits`, a classical model under its own file limits. Both are probed on the
    /// windows a live stream can bring (zeros, noise at the largest amplitude, both rails):
    /// a model whose outputs are not finite there is refused.
    pub fn load_with_limits(path: &Path, limits: &emg_cnn::LoadLimits) -> Result<AnyModel, Refused> {
        let not_size = |error| Refused { size: false, error };
        if sniff(path).map_err(not_size)? == Family::Classical {
            let m = emg_classical::ClassicalModel::load(path).map_err(|e| Refused { size: matches!(e, emg_classical::LoadError::TooLarge { .. }), error: e.into() })?;
            // The probe's windows are what the file's window and channels ask for: bounded,
            // with the parameters, by the same limit as a network's, before they are made.
            let any = AnyModel::Classical(Arc::new(m));
            let need = any.footprint_bytes().unwrap_or(u64::MAX);
            if need > limits.max_bytes {
                return Err(Refused {
                    size: true,
                    error: anyhow::anyhow!("{}: its parameters, scratch and probe windows take {need} bytes, above the limit of {} bytes", path.display(), limits.max_bytes),
                });
            }
            if let AnyModel::Classical(m) = &any {
                probe_classical(m).map_err(|why| not_size(anyhow::anyhow!("{}: {why}", path.display())))?;
            }
            return Ok(any);
        }
        emg_cnn::Model::load_with_limits(path, limits)
            .map(|m| AnyModel::Network(Arc::new(m)))
            .map_err(|e| Refused { size: matches!(e, emg_cnn::LoadError::FileTooLarge { .. } | emg_cnn::LoadError::TooLarge { .. }), error: e.into() })
    }

    /// The family.
    pub fn family(&self) -> Family {
        match self {
            AnyModel::Network(_) => Family::Network,
            AnyModel::Classical(_) => Family::Classical,
        }
    }

    /// What it says about its stream.
    pub fn desc(&self) -> ModelDesc {
        match self {
            AnyModel::Network(m) => ModelDesc::from(m.spec()),
            AnyModel::Classical(m) => {
                let i = &m.info;
                ModelDesc { class_names: i.class_names.clone(), sample_rate_hz: i.sample_rate_hz, units: i.units.clone(), channels: i.channels, window: i.window }
            }
        }
    }

    /// Multiply-adds per window (what a reload's engine time is scaled by).
    pub fn ops_per_window(&self) -> u64 {
        match self {
            AnyModel::Network(m) => m.spec().flops().unwrap_or(0) / 2,
            AnyModel::Classical(m) => m.ops_per_window(),
        }
    }

    /// Bytes its parameters and one window's scratch take (for a classical model, with the
    /// three windows its load probe runs).
    pub fn footprint_bytes(&self) -> Option<u64> {
        match self {
            AnyModel::Network(m) => m.footprint().total_bytes(1),
            AnyModel::Classical(m) => {
                let d = &m.discriminant;
                let k = d.classes() as u64;
                let f = d.features() as u64;
                let window = (m.info.window as u64).saturating_mul(m.info.channels as u64).saturating_mul(4);
                Some((8 * (2 * f + k * f * (f + 2) + 4 * f)).saturating_add(window.saturating_mul(4)))
            }
        }
    }

    /// The engine that runs it: a network session with the configured kernel, precision and
    /// threads; a classical runner (one thread, f64).
    pub fn classifier(&self, cfg: &ModelConfig) -> anyhow::Result<Box<dyn WindowClassifier>> {
        Ok(match self {
            AnyModel::Network(m) => Box::new(emg_cnn::Session::try_new(Arc::clone(m), cfg.session_config())?),
            AnyModel::Classical(m) => Box::new(emg_classical::Runner::new(Arc::clone(m))),
        })
    }
}

/// Which family `path` holds, from its safetensors header; a file that is not safetensors is
/// left to the network's loader, whose errors name it.
fn sniff(path: &Path) -> anyhow::Result<Family> {
    let classical = emg_classical::file::is_classical_file(path).with_context(|| format!("{}", path.display()))?;
    Ok(if classical { Family::Classical } else { Family::Network })
}

/// The classical model's posteriors on the windows a live stream can bring must be finite
/// (parameters at the edge of f64 can overflow a score).
fn probe_classical(m: &emg_classical::ClassicalModel) -> Result<(), String> {
    let (t, c) = (m.info.window, m.info.channels);
    let mut r = emg_classical::Runner::new(Arc::new(m.clone()));
    let mut p = vec![0.0f32; m.info.class_names.len()];
    let a = emg_cnn::PROBE_AMPLITUDE_MV;
    let mut rng = splitmix::SplitMix64(emg_cnn::PROBE_SEED);
    let noise: Vec<f32> = (0..t * c).map(|_| (rng.next_f64() * 2.0 - 1.0) as f32 * a).collect();
    let rails: Vec<f32> = (0..t * c).map(|i| if (i / c) % 2 == 0 { a } else { -a }).collect();
    for (what, w) in [("zeros", vec![0.0f32; t * c]), ("noise at the largest amplitude", noise), ("channels at both rails", rails)] {
        if !r.run(&w, &mut p) || p.iter().any(|v| !v.is_finite()) {
            return Err(format!("the model's posteriors are not finite on a probe window ({what}): its parameters overflow"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A classical file whose parameters overflow a score is refused at load, naming the probe;
    /// the same model with sane parameters loads, as the classical family.
    #[test]
    fn a_classical_file_whose_posteriors_overflow_is_refused_at_load() {
        let (t, c) = (20, 2);
        let windows: Vec<f32> = (0..4 * t * c).map(|i| ((i * 7919 % 101) as f32 / 101.0 - 0.5) * (1.0 + (i / (t * c)) as f32)).collect();
        let info = emg_classical::ModelInfo { class_names: vec!["a".into(), "b".into()], sample_rate_hz: 200.0, units: "mV".into(), channels: c, window: t, hop: 5, sources: vec![] };
        let fit = emg_classical::FitConfig { features: emg_classical::FeatureSet::HudginsTd, ..emg_classical::FitConfig::default() };
        let good = emg_classical::ClassicalModel::fit(info, fit, &windows, &[0, 1, 0, 1]).unwrap();
        let dir = std::env::temp_dir().join(format!("emg-daemon-model-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("m.safetensors");
        good.save(&path).unwrap();
        assert_eq!(AnyModel::load(&path).unwrap().family(), Family::Classical);
        let mut d = good.discriminant.clone();
        if let emg_classical::discriminant::Params::Lda { weight, .. } = &mut d.params {
            weight.iter_mut().for_each(|w| *w = 1e300);
        }
        let bad = emg_classical::ClassicalModel::from_parts(good.info.clone(), good.fit, d).unwrap();
        bad.save(&path).unwrap();
        let e = format!("{:#}", AnyModel::load(&path).unwrap_err());
        assert!(e.contains("m.safetensors") && e.contains("posteriors are not finite on a probe window"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

#[cfg(test)]
mod limit_tests {
    use super::*;

    /// A small classical file that declares a window of 2^20 frames x 256 channels asks the load
    /// probe for 4 GB: refused by the limit (a reload's quarter of the free memory) before any
    /// of it is allocated, as a size refusal.
    #[test]
    fn a_classical_file_whose_probe_windows_exceed_the_limit_is_refused_before_they_are_made() {
        let (k, c) = (2usize, 256usize);
        let d = 4 * c;
        let info = emg_classical::ModelInfo { class_names: vec!["a".into(), "b".into()], sample_rate_hz: 2000.0, units: "mV".into(), channels: c, window: 1 << 20, hop: 20, sources: vec![] };
        let fit = emg_classical::FitConfig { features: emg_classical::FeatureSet::HudginsTd, ..emg_classical::FitConfig::default() };
        let disc = emg_classical::Discriminant {
            mean: vec![0.0; d],
            scale: vec![1.0; d],
            present: vec![true; k],
            params: emg_classical::discriminant::Params::Lda { weight: vec![0.0; k * d], bias: vec![0.0; k] },
        };
        let m = emg_classical::ClassicalModel::from_parts(info, fit, disc).unwrap();
        let path = std::env::temp_dir().join(format!("emg-daemon-bigwindow-{}.safetensors", std::process::id()));
        m.save(&path).unwrap();
        assert!(std::fs::metadata(&path).unwrap().len() < 100_000);
        let limits = emg_cnn::LoadLimits { max_bytes: 100_000_000, ..emg_cnn::LoadLimits::DEFAULT };
        let r = AnyModel::load_with_limits(&path, &limits).unwrap_err();
        assert!(r.size && format!("{:#}", r.error).contains("probe windows take"), "{:#}", r.error);
        let _ = std::fs::remove_file(&path);
    }
}
