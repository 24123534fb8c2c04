//! A fitted classical model with what it was fitted on, and the runner that classifies a window.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::discriminant::{posteriors, Classifier, Discriminant};
use crate::error::FitError;
use crate::features::{Extractor, FeatureSet, THRESHOLD_MV};

/// What a model was fitted on: the stream it expects and where its data came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// One name per class, in output order.
    pub class_names: Vec<String>,
    /// Samples per second per channel.
    pub sample_rate_hz: f64,
    /// Unit of the samples (the thresholds are in it).
    pub units: String,
    /// Channels per frame.
    pub channels: usize,
    /// Frames per window.
    pub window: usize,
    /// Frames between windows at fit time.
    pub hop: usize,
    /// What the model was fitted from (the sessions' fingerprints or names).
    #[serde(default)]
    pub sources: Vec<String>,
}

/// How to fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    /// The window features.
    pub features: FeatureSet,
    /// The discriminant.
    pub classifier: Classifier,
    /// Shrinkage of the covariances towards their diagonal, in [0, 1].
    pub shrinkage: f64,
    /// Zero-crossing and slope-change threshold, in the model's units.
    pub threshold: f64,
}

impl Default for FitConfig {
    /// log-TD + covariance with LDA, 5 % shrinkage, 5 uV: the per-person default (DESIGN.md,
    /// "Two families of classifier").
    fn default() -> Self {
        FitConfig { features: FeatureSet::LogTdCov, classifier: Classifier::Lda, shrinkage: 0.05, threshold: THRESHOLD_MV }
    }
}

/// A fitted model.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassicalModel {
    /// What it expects.
    pub info: ModelInfo,
    /// How it was fitted.
    pub fit: FitConfig,
    /// The discriminant.
    pub discriminant: Discriminant,
    /// The feature extractor for its windows (a runner takes a copy).
    extractor: Extractor,
}

impl ClassicalModel {
    /// Fits to `windows` (each `info.window x info.channels`, channels-last, back to back) and
    /// their labels (indices into `info.class_names`).
    pub fn fit(info: ModelInfo, fit: FitConfig, windows: &[f32], labels: &[usize]) -> Result<ClassicalModel, FitError> {
        let mut ex = Self::extractor_for(&info, &fit)?;
        let per = info.window * info.channels;
        if windows.len() != labels.len() * per {
            return Err(FitError::Shape(format!("{} samples for {} windows of {} x {}", windows.len(), labels.len(), info.window, info.channels)));
        }
        let d = ex.len();
        let mut f = vec![0.0; labels.len() * d];
        for (w, out) in windows.chunks_exact(per).zip(f.chunks_exact_mut(d)) {
            ex.compute(w, out);
        }
        Self::fit_features(info, fit, &f, labels)
    }

    /// Fits to the features of windows already computed (`features` is `labels.len()` rows of
    /// [`ClassicalModel::extractor_for`]'s length): a long recording is held as its features,
    /// not as its windows.
    pub fn fit_features(info: ModelInfo, fit: FitConfig, features: &[f64], labels: &[usize]) -> Result<ClassicalModel, FitError> {
        let ex = Self::extractor_for(&info, &fit)?;
        let discriminant = Discriminant::fit(fit.classifier, features, ex.len(), labels, &info.class_names, fit.shrinkage)?;
        Ok(ClassicalModel { info, fit, discriminant, extractor: ex })
    }

    /// The extractor a model of `info` and `fit` computes its features with; refused, naming
    /// the field, where the description is not one a model file may hold.
    pub fn extractor_for(info: &ModelInfo, fit: &FitConfig) -> Result<Extractor, FitError> {
        crate::file::check_info(info).map_err(|(field, why)| FitError::Shape(format!("{field}: {why}")))?;
        if !(fit.threshold.is_finite() && fit.threshold >= 0.0) {
            return Err(FitError::Range { field: "threshold", range: "a finite value >= 0", value: fit.threshold.to_string() });
        }
        Extractor::new(fit.features, info.window, info.channels, fit.threshold).ok_or_else(|| FitError::Shape(format!("a window of {} x {} channels", info.window, info.channels)))
    }

    /// The index of the largest score of one feature row; `scratch` is 2 x features + classes.
    pub fn classify_features(&self, f: &[f64], scratch: &mut [f64]) -> usize {
        let d = self.discriminant.features();
        let (z, rest) = scratch.split_at_mut(d);
        let (tmp, scores) = rest.split_at_mut(d);
        self.discriminant.scores(f, z, tmp, scores);
        scores.iter().enumerate().fold(0, |b, (i, v)| if *v > scores[b] { i } else { b })
    }

    /// A model from its parts, as a file holds them; `Err` names what disagrees.
    pub fn from_parts(info: ModelInfo, fit: FitConfig, discriminant: Discriminant) -> Result<ClassicalModel, String> {
        let extractor = Extractor::new(fit.features, info.window, info.channels, fit.threshold)
            .ok_or_else(|| format!("window {} x {} channels with threshold {} (at least 3 frames, 1 channel, a finite threshold >= 0)", info.window, info.channels, fit.threshold))?;
        if extractor.len() != discriminant.features() {
            return Err(format!("{} features over {} channels give {} values, the discriminant takes {}", fit.features.name(), info.channels, extractor.len(), discriminant.features()));
        }
        if info.class_names.len() != discriminant.classes() {
            return Err(format!("{} class names for {} classes", info.class_names.len(), discriminant.classes()));
        }
        if fit.classifier != discriminant.kind() {
            return Err(format!("classifier {} but {} parameters", fit.classifier.name(), discriminant.kind().name()));
        }
        discriminant.check()?;
        Ok(ClassicalModel { info, fit, discriminant, extractor })
    }

    /// Multiply-adds a window costs, roughly (features plus the discriminant).
    pub fn ops_per_window(&self) -> u64 {
        let (t, c) = (self.info.window as u64, self.info.channels as u64);
        let d = self.discriminant.features() as u64;
        let k = self.discriminant.classes() as u64;
        let features = 4 * t * c + if self.fit.features == FeatureSet::LogTdCov { t * c * (c + 1) / 2 } else { 0 };
        features
            + match self.discriminant.kind() {
                Classifier::Lda => k * d,
                Classifier::Qda => k * d * (d + 1),
            }
    }
}

/// Classifies windows of one model into posteriors; its scratch is allocated once.
#[derive(Debug, Clone)]
pub struct Runner {
    model: Arc<ClassicalModel>,
    extractor: Extractor,
    features: Vec<f64>,
    z: Vec<f64>,
    tmp: Vec<f64>,
    scores: Vec<f64>,
}

impl Runner {
    /// A runner for `model`.
    pub fn new(model: Arc<ClassicalModel>) -> Runner {
        let extractor = model.extractor.clone();
        let d = extractor.len();
        let k = model.discriminant.classes();
        Runner { extractor, features: vec![0.0; d], z: vec![0.0; d], tmp: vec![0.0; d], scores: vec![0.0; k], model }
    }

    /// The model.
    pub fn model(&self) -> &Arc<ClassicalModel> {
        &self.model
    }

    /// The posteriors of one window (`window x channels`, channels-last) into `probabilities`
    /// (one per class). False, nothing written, when a length is wrong.
    pub fn run(&mut self, window: &[f32], probabilities: &mut [f32]) -> bool {
        if probabilities.len() != self.scores.len() || !self.extractor.compute(window, &mut self.features) {
            return false;
        }
        self.model.discriminant.scores(&self.features, &mut self.z, &mut self.tmp, &mut self.scores);
        posteriors(&self.scores, probabilities);
        true
    }

    /// The scores (log-posteriors up to a constant) of the last window run.
    pub fn scores(&self) -> &[f64] {
        &self.scores
    }

    /// The features of the last window run.
    pub fn features(&self) -> &[f64] {
        &self.features
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_model_fitted_on_two_rhythms_tells_them_apart() {
        // Class 0: a slow sine on channel 0; class 1: a fast one on channel 1 (mV).
        let (t, c) = (40, 2);
        let mut windows = Vec::new();
        let mut labels = Vec::new();
        for i in 0..30 {
            let k = i % 2;
            for f in 0..t {
                let ph = (f + i * 3) as f32;
                let slow = (ph * 0.2).sin() * 0.5;
                let fast = (ph * 1.3).sin() * 0.5;
                let noise = ((f * 31 + i * 7) % 13) as f32 * 1e-3;
                windows.extend(if k == 0 { [slow + noise, noise] } else { [noise, fast + noise] });
            }
            labels.push(k);
        }
        let info = ModelInfo { class_names: vec!["slow".into(), "fast".into()], sample_rate_hz: 2000.0, units: "mV".into(), channels: c, window: t, hop: 20, sources: vec![] };
        for classifier in Classifier::ALL {
            let m = Arc::new(ClassicalModel::fit(info.clone(), FitConfig { classifier, ..FitConfig::default() }, &windows, &labels).unwrap());
            let mut r = Runner::new(m);
            let mut p = [0.0f32; 2];
            for (w, &k) in windows.chunks_exact(t * c).zip(&labels) {
                assert!(r.run(w, &mut p));
                assert!(p[k] > 0.5, "{classifier:?}: {p:?} for class {k}");
            }
            assert!(!r.run(&windows[..10], &mut p));
        }
    }
}
