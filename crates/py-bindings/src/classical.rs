//! `emg_hand.ClassicalModel` and `emg_hand.classical_features`: the Rust classical family
//! (emg-classical) for Python, so that a model fitted in either language is one file and the
//! parity tests can hold the two to each other.

use std::sync::Arc;

use emg_classical::{ClassicalModel, Classifier, Extractor, FeatureSet, FitConfig, ModelInfo, Runner};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;

use crate::errors::{model_err, run_err};

fn feature_set(name: &str) -> PyResult<FeatureSet> {
    FeatureSet::parse(name).ok_or_else(|| run_err(format!("features must be one of {}, found {name:?}", FeatureSet::ALL.map(FeatureSet::name).join(", "))))
}

/// `[N, T, C]` (or `[T, C]`) float32 windows as (N, T, C, data).
fn windows<'a>(x: &'a PyReadonlyArrayDyn<'_, f32>) -> PyResult<(usize, usize, usize, &'a [f32])> {
    let shape = x.shape().to_vec();
    let (n, t, c) = match shape.as_slice() {
        [t, c] => (1, *t, *c),
        [n, t, c] => (*n, *t, *c),
        _ => return Err(run_err(format!("windows have shape {shape:?}, expected [T, C] or [N, T, C]"))),
    };
    let data = x.as_slice().map_err(|_| run_err("windows must be a C-contiguous float32 array"))?;
    Ok((n, t, c, data))
}

/// Features of `[N, T, C]` float32 windows (mV): `[N, F]` float64, as the daemon computes them.
#[pyfunction]
#[pyo3(signature = (windows, features = "log_td_cov", threshold = emg_classical::THRESHOLD_MV))]
pub fn classical_features<'py>(py: Python<'py>, windows: PyReadonlyArrayDyn<'py, f32>, features: &str, threshold: f64) -> PyResult<Bound<'py, PyAny>> {
    let set = feature_set(features)?;
    let (n, t, c, data) = self::windows(&windows)?;
    let mut ex = Extractor::new(set, t, c, threshold).ok_or_else(|| run_err(format!("windows of {t} x {c} with threshold {threshold}: at least 3 frames, 1 channel, a finite threshold >= 0")))?;
    let d = ex.len();
    let mut out = vec![0.0f64; n * d];
    for (w, o) in data.chunks_exact(t * c).zip(out.chunks_exact_mut(d)) {
        ex.compute(w, o);
    }
    Ok(PyArray1::from_vec(py, out).reshape([n, d])?.into_any())
}

/// Whether `path` is a classical model file (from its safetensors header).
#[pyfunction]
pub fn is_classical_file(path: &str) -> PyResult<bool> {
    emg_classical::file::is_classical_file(std::path::Path::new(path)).map_err(|e| model_err(format!("{path}: {e}")))
}

/// A classical model (window features + LDA / QDA): fitted here or read from a file that
/// `daemon fit` wrote; the daemon runs either.
#[derive(Debug)]
#[pyclass(module = "emg_hand._emg_hand", name = "ClassicalModel", frozen)]
pub struct PyClassical {
    model: Arc<ClassicalModel>,
}

#[pymethods]
impl PyClassical {
    /// Fits to `[N, T, C]` float32 windows (in `units`) and their int64 class labels.
    #[staticmethod]
    #[pyo3(signature = (windows, labels, class_names, sample_rate_hz, units = "mV", hop = 20, features = "log_td_cov", classifier = "lda", shrinkage = 0.05, threshold = emg_classical::THRESHOLD_MV, sources = Vec::new()))]
    #[allow(clippy::too_many_arguments)]
    fn fit(
        windows: PyReadonlyArrayDyn<'_, f32>,
        labels: PyReadonlyArrayDyn<'_, i64>,
        class_names: Vec<String>,
        sample_rate_hz: f64,
        units: &str,
        hop: usize,
        features: &str,
        classifier: &str,
        shrinkage: f64,
        threshold: f64,
        sources: Vec<String>,
    ) -> PyResult<Self> {
        let set = feature_set(features)?;
        let clf = Classifier::parse(classifier).ok_or_else(|| run_err(format!("classifier must be one of {}, found {classifier:?}", Classifier::ALL.map(Classifier::name).join(", "))))?;
        let (n, t, c, data) = self::windows(&windows)?;
        let labels = labels.as_slice().map_err(|_| run_err("labels must be a C-contiguous int64 array"))?;
        if labels.len() != n {
            return Err(run_err(format!("{} labels for {n} windows", labels.len())));
        }
        let labels: Vec<usize> = labels.iter().enumerate().map(|(i, l)| usize::try_from(*l).map_err(|_| run_err(format!("label {l} of window {i} is negative")))).collect::<PyResult<_>>()?;
        let info = ModelInfo { class_names, sample_rate_hz, units: units.into(), channels: c, window: t, hop, sources };
        let m = ClassicalModel::fit(info, FitConfig { features: set, classifier: clf, shrinkage, threshold }, data, &labels).map_err(model_err)?;
        Ok(PyClassical { model: Arc::new(m) })
    }

    /// Reads a classical model file.
    #[staticmethod]
    fn load(path: &str) -> PyResult<Self> {
        Ok(PyClassical { model: Arc::new(ClassicalModel::load(path).map_err(model_err)?) })
    }

    /// Writes the model file (what `daemon --model` and `Model.load`'s classical twin read).
    fn save(&self, path: &str) -> PyResult<()> {
        self.model.save(path).map_err(model_err)
    }

    /// Class posteriors of `[N, T, C]` float32 windows: `[N, K]` float32.
    fn predict_proba<'py>(&self, py: Python<'py>, windows: PyReadonlyArrayDyn<'py, f32>) -> PyResult<Bound<'py, PyAny>> {
        let (n, k, _, probs) = self.run(&windows)?;
        Ok(PyArray1::from_vec(py, probs).reshape([n, k])?.into_any())
    }

    /// Class posteriors as `Model.predict` gives them: one window `[T, C]` -> `[K]`, a batch
    /// `[N, T, C]` -> `[N, K]`.
    fn predict<'py>(&self, py: Python<'py>, windows: PyReadonlyArrayDyn<'py, f32>) -> PyResult<Bound<'py, PyAny>> {
        let one = windows.shape().len() == 2;
        let (n, k, _, probs) = self.run(&windows)?;
        Ok(if one { PyArray1::from_vec(py, probs).into_any() } else { PyArray1::from_vec(py, probs).reshape([n, k])?.into_any() })
    }

    /// (frames, channels) per window, as `Model.input_shape`.
    #[getter]
    fn input_shape(&self) -> (usize, usize) {
        (self.model.info.window, self.model.info.channels)
    }

    /// Discriminant scores (log-posteriors up to a constant per window): `[N, K]` float64;
    /// classes without windows at fit time score `-inf`.
    fn scores<'py>(&self, py: Python<'py>, windows: PyReadonlyArrayDyn<'py, f32>) -> PyResult<Bound<'py, PyAny>> {
        let (n, k, scores, _) = self.run(&windows)?;
        Ok(PyArray1::from_vec(py, scores).reshape([n, k])?.into_any())
    }

    /// Class names in output order.
    #[getter]
    fn class_names(&self) -> Vec<String> {
        self.model.info.class_names.clone()
    }

    /// Samples per second the model was fitted at.
    #[getter]
    fn sample_rate_hz(&self) -> f64 {
        self.model.info.sample_rate_hz
    }

    /// The samples' unit.
    #[getter]
    fn units(&self) -> String {
        self.model.info.units.clone()
    }

    /// (frames, channels) per window.
    #[getter]
    fn window(&self) -> (usize, usize) {
        (self.model.info.window, self.model.info.channels)
    }

    /// The feature set's name.
    #[getter]
    fn features(&self) -> &'static str {
        self.model.fit.features.name()
    }

    /// The classifier's name.
    #[getter]
    fn classifier(&self) -> &'static str {
        self.model.fit.classifier.name()
    }
}

impl PyClassical {
    /// (N, K, scores, posteriors) of the windows.
    fn run(&self, windows: &PyReadonlyArrayDyn<'_, f32>) -> PyResult<(usize, usize, Vec<f64>, Vec<f32>)> {
        let (n, t, c, data) = self::windows(windows)?;
        let (mt, mc) = (self.model.info.window, self.model.info.channels);
        if (t, c) != (mt, mc) {
            return Err(run_err(format!("windows of {t} x {c}, the model takes {mt} x {mc}")));
        }
        let k = self.model.info.class_names.len();
        let mut r = Runner::new(Arc::clone(&self.model));
        let (mut scores, mut probs) = (vec![0.0f64; n * k], vec![0.0f32; n * k]);
        for ((w, s), p) in data.chunks_exact(t * c).zip(scores.chunks_exact_mut(k)).zip(probs.chunks_exact_mut(k)) {
            r.run(w, p);
            s.copy_from_slice(r.scores());
        }
        Ok((n, k, scores, probs))
    }
}
