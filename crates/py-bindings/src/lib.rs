//! The `emg_hand._emg_hand` native module. The Python package `emg_hand` (in `python/`)
//! wraps it; see its `__init__.pyi` for the API.
//!
//! Every Rust error becomes a Python exception carrying the same message: `ModelError` for
//! weights files and architectures, `RunError` for calls with bad inputs, `SessionError` for
//! MCAP files, `VoterError` for the voter and the look-up table, `SimError` for the simulator;
//! all derive from `EmgHandError`.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyMemoryError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

mod classical;
mod errors;
mod layout;
mod session_write;

use errors::{model_err, run_err, EmgHandError, ModelError, RunError, SessionError, SimError, VoterError};

/// Maps PyTorch / Keras weight layouts onto the engine's canonical one (PyTorch through
/// [`layout::convert`], the one place that knows its order; Keras's is canonical already).
fn to_canonical(spec: &emg_cnn::ModelSpec, name: &str, shape: &[usize], data: &[f32], layout: &str) -> Result<(Vec<usize>, Vec<f32>), PyErr> {
    match layout {
        "canonical" | "keras" => Ok((shape.to_vec(), data.to_vec())),
        "torch" => layout::convert(spec, name, shape, data, layout::Direction::FromTorch).map_err(model_err),
        other => Err(model_err(format!("layout must be \"canonical\", \"torch\" or \"keras\", found {other:?}"))),
    }
}

/// One tensor between PyTorch's layout and the canonical one, for `export` and `train`.
fn convert_array<'py>(py: Python<'py>, spec_json: &str, name: &str, array: PyReadonlyArrayDyn<'py, f32>, dir: layout::Direction) -> PyResult<Bound<'py, PyAny>> {
    let spec: emg_cnn::ModelSpec = serde_json::from_str(spec_json).map_err(|e| model_err(format!("architecture: invalid JSON model description: {e}")))?;
    let shape = array.shape().to_vec();
    let data: Vec<f32> = array.as_array().iter().copied().collect();
    let (shape, data) = layout::convert(&spec, name, &shape, &data, dir).map_err(model_err)?;
    Ok(PyArray1::from_vec(py, data).reshape(shape)?.into_any())
}

/// A PyTorch weight (`layers.{i}.weight`: Conv1d `[out, in, k]`, Linear `[out, in]`, the first
/// Linear after a flatten in PyTorch's channel-major order) in the engine's canonical layout.
#[pyfunction]
fn torch_to_canonical<'py>(py: Python<'py>, spec_json: &str, name: &str, array: PyReadonlyArrayDyn<'py, f32>) -> PyResult<Bound<'py, PyAny>> {
    convert_array(py, spec_json, name, array, layout::Direction::FromTorch)
}

/// The inverse of `torch_to_canonical`: an engine weight in PyTorch's layout.
#[pyfunction]
fn canonical_to_torch<'py>(py: Python<'py>, spec_json: &str, name: &str, array: PyReadonlyArrayDyn<'py, f32>) -> PyResult<Bound<'py, PyAny>> {
    convert_array(py, spec_json, name, array, layout::Direction::ToTorch)
}

/// A loaded model and its session. `predict` releases the interpreter while it runs.
#[pyclass(module = "emg_hand._emg_hand", name = "Model", frozen)]
struct PyModel {
    model: Arc<emg_cnn::Model>,
    session: Mutex<emg_cnn::Session>,
    max_batch: usize,
}

impl PyModel {
    /// Builds the session with the fallible constructor: a `max_batch` (or `threads`) whose
    /// scratch exceeds the model's limit is a `ValueError` naming it and the limit, not an
    /// abort of the interpreter.
    fn wrap(model: emg_cnn::Model, threads: usize, max_batch: usize) -> PyResult<Self> {
        Self::wrap_with(model, emg_cnn::SessionConfig { threads, max_batch, ..Default::default() })
    }

    /// [`PyModel::wrap`] with a full session configuration (precision, kernel).
    fn wrap_with(model: emg_cnn::Model, config: emg_cnn::SessionConfig) -> PyResult<Self> {
        let model = Arc::new(model);
        let session = emg_cnn::Session::try_new(Arc::clone(&model), config).map_err(|e| match e {
            emg_cnn::SessionError::TooLarge { .. } | emg_cnn::SessionError::Threads { .. } | emg_cnn::SessionError::Kernel { .. } => run_err(e.to_string()),
            emg_cnn::SessionError::Alloc { .. } => PyMemoryError::new_err(e.to_string()),
        })?;
        let max_batch = session.config().max_batch;
        Ok(PyModel { model, session: Mutex::new(session), max_batch })
    }
}

#[pymethods]
impl PyModel {
    /// Loads a weights file (within the engine's default limits: 4 GiB, 32 GFLOP per window).
    /// A `max_batch` whose session would exceed the memory limit raises `RunError`.
    /// `precision` is `"f32"` (default), `"bf16"`, `"int8"` (AVX512_VNNI, else AVX2) or `"auto"`
    /// (bf16 where the CPU has AVX-512); `kernel` is `"auto"` (default), `"faer"`, `"avx2"`,
    /// `"avx512"`, `"avx512bf16"`, `"amx"`, `"avx512vnni"` or `"avx2int8"`; a kernel this CPU cannot run (or one that does
    /// not compute the precision) raises `RunError`.
    #[staticmethod]
    #[pyo3(signature = (path, threads = 1, max_batch = 64, precision = "f32", kernel = "auto"))]
    fn load(path: &str, threads: usize, max_batch: usize, precision: &str, kernel: &str) -> PyResult<Self> {
        let precision: emg_cnn::Precision = precision.parse().map_err(run_err)?;
        let kernel: emg_cnn::Kernel = kernel.parse().map_err(run_err)?;
        let m = emg_cnn::Model::load(path).map_err(model_err)?;
        Self::wrap_with(m, emg_cnn::SessionConfig { threads, max_batch, precision, kernel })
    }

    /// Builds a model from an architecture (JSON text) and named float32 arrays.
    #[staticmethod]
    #[pyo3(signature = (spec_json, arrays, layout = "canonical", threads = 1, max_batch = 64))]
    fn from_arrays(spec_json: &str, arrays: &Bound<'_, PyDict>, layout: &str, threads: usize, max_batch: usize) -> PyResult<Self> {
        let spec: emg_cnn::ModelSpec = serde_json::from_str(spec_json).map_err(|e| model_err(format!("architecture: invalid JSON model description: {e}")))?;
        let mut tensors: HashMap<String, (Vec<usize>, Vec<f32>)> = HashMap::new();
        for (k, v) in arrays.iter() {
            let name: String = k.extract()?;
            let arr: PyReadonlyArrayDyn<'_, f32> = v.extract().map_err(|_| model_err(format!("tensor {name}: expected a float32 NumPy array")))?;
            let shape = arr.shape().to_vec();
            let data: Vec<f32> = arr.as_array().iter().copied().collect();
            let (shape, data) = to_canonical(&spec, &name, &shape, &data, layout)?;
            tensors.insert(name, (shape, data));
        }
        let expected = spec.plan().map(|p| emg_cnn::expected_tensors(&p)).map_err(model_err)?;
        if let Some(extra) = tensors.keys().find(|k| !expected.iter().any(|(n, _)| n == *k)) {
            return Err(model_err(format!("<memory>: tensor {extra} is not used by the architecture")));
        }
        let model = emg_cnn::Model::from_tensors(spec, |name| tensors.get(name).map(|(s, d)| emg_cnn::TensorRef { shape: s, data: d })).map_err(model_err)?;
        Self::wrap(model, threads, max_batch)
    }

    /// Saves to a weights file; `dtype` is "f32", "f16" or "bf16".
    #[pyo3(signature = (path, dtype = "f32", metadata = None))]
    fn save(&self, path: &str, dtype: &str, metadata: Option<HashMap<String, String>>) -> PyResult<()> {
        let d = match dtype {
            "f32" => emg_cnn::StorageDtype::F32,
            "f16" => emg_cnn::StorageDtype::F16,
            "bf16" => emg_cnn::StorageDtype::Bf16,
            other => return Err(model_err(format!("dtype must be \"f32\", \"f16\" or \"bf16\", found {other:?}"))),
        };
        let mut m = (*self.model).clone();
        for (k, v) in metadata.unwrap_or_default() {
            m.set_metadata(k, v);
        }
        m.save(path, d).map_err(model_err)
    }

    /// Class probabilities of one window [T, C] (returns [classes]) or a batch [N, T, C]
    /// (returns [N, classes]). The input must be C-contiguous float32; it is read in place.
    fn predict<'py>(&self, py: Python<'py>, x: PyReadonlyArrayDyn<'py, f32>) -> PyResult<Bound<'py, PyAny>> {
        let spec = self.model.spec();
        let (t, c, k) = (spec.input.time, spec.input.channels, spec.class_names.len());
        let shape = x.shape().to_vec();
        let batch = match shape.as_slice() {
            [tt, cc] if *tt == t && *cc == c => None,
            [n, tt, cc] if *tt == t && *cc == c => Some(*n),
            _ => return Err(run_err(format!("input has shape {shape:?}, expected [{t}, {c}] or [N, {t}, {c}]"))),
        };
        let data = x.as_slice().map_err(|_| run_err("input must be a C-contiguous float32 array"))?;
        let n = batch.unwrap_or(1);
        let mut out = vec![0.0f32; n * k];
        let win = t * c;
        let max_batch = self.max_batch;
        let result: Result<(), emg_cnn::RunError> = py.detach(|| {
            let mut session = self.session.lock().unwrap_or_else(|e| e.into_inner());
            let mut start = 0;
            while start < n {
                let b = (n - start).min(max_batch);
                session.run(&data[start * win..(start + b) * win], b, &mut out[start * k..(start + b) * k])?;
                start += b;
            }
            Ok(())
        });
        if n == 0 {
            return Ok(PyArray2::<f32>::zeros(py, [0, k], false).into_any());
        }
        result.map_err(run_err)?;
        Ok(match batch {
            None => PyArray1::from_vec(py, out).into_any(),
            Some(n) => PyArray1::from_vec(py, out).reshape([n, k])?.into_any(),
        })
    }

    /// The architecture as JSON text.
    #[getter]
    fn spec_json(&self) -> PyResult<String> {
        serde_json::to_string(self.model.spec()).map_err(model_err)
    }

    /// (time, channels) of one window.
    #[getter]
    fn input_shape(&self) -> (usize, usize) {
        (self.model.spec().input.time, self.model.spec().input.channels)
    }

    /// Class names in output order.
    #[getter]
    fn class_names(&self) -> Vec<String> {
        self.model.spec().class_names.clone()
    }

    /// Sample rate the model expects, Hz.
    #[getter]
    fn sample_rate_hz(&self) -> f64 {
        self.model.spec().sample_rate_hz
    }

    /// Trainable parameters.
    #[getter]
    fn param_count(&self) -> PyResult<usize> {
        self.model.spec().param_count().map_err(model_err)
    }

    /// Extra metadata stored with the weights.
    #[getter]
    fn metadata(&self) -> HashMap<String, String> {
        self.model.metadata().clone().into_iter().collect()
    }

    /// A canonical tensor as a float32 array.
    fn tensor<'py>(&self, py: Python<'py>, name: &str) -> PyResult<Bound<'py, PyAny>> {
        let data = self.model.tensor(name).ok_or_else(|| model_err(format!("no tensor {name}")))?;
        let shape = emg_cnn::expected_tensors(self.model.plan()).into_iter().find(|(n, _)| n == name).map(|(_, s)| s).ok_or_else(|| model_err(format!("no tensor {name}")))?;
        Ok(PyArray1::from_slice(py, data).reshape(shape)?.into_any())
    }

    fn __repr__(&self) -> String {
        let s = self.model.spec();
        format!("Model({} x {} -> {} classes, {} layers)", s.input.time, s.input.channels, s.class_names.len(), s.layers.len())
    }
}

/// The paper's FIFO voter.
#[pyclass(module = "emg_hand._emg_hand", name = "Voter")]
struct PyVoter(aggregator::Voter);

#[pymethods]
impl PyVoter {
    #[new]
    #[pyo3(signature = (n = 5, classes = 15, reject_below = None, rest_class = None))]
    fn new(n: usize, classes: usize, reject_below: Option<f32>, rest_class: Option<usize>) -> PyResult<Self> {
        let size = aggregator::FifoSize::new(n).map_err(|e| VoterError::new_err(e.to_string()))?;
        let mut v = aggregator::Voter::new(size, classes).map_err(|e| VoterError::new_err(e.to_string()))?;
        if let Some(t) = reject_below {
            let r = match rest_class {
                Some(c) => aggregator::Rejection::to_class(t, c),
                None => aggregator::Rejection::relax(t),
            };
            let r = r.map_err(|e| VoterError::new_err(e.to_string()))?;
            v = v.with_rejection(r).map_err(|e| VoterError::new_err(e.to_string()))?;
        }
        Ok(PyVoter(v))
    }

    /// Pushes a class; returns (voted class, True if from a majority).
    fn push(&mut self, class_: usize) -> PyResult<(usize, bool)> {
        let o = self.0.push(class_).map_err(|e| VoterError::new_err(e.to_string()))?;
        Ok((o.class, o.source == aggregator::VoteSource::Majority))
    }

    /// Pushes the arg-max of probabilities (with rejection if configured); the class is None
    /// for a window rejected without a rest class (the hand relaxes).
    fn push_probabilities(&mut self, probs: Vec<f32>) -> PyResult<(Option<usize>, bool)> {
        let o = self.0.push_probabilities(&probs).map_err(|e| VoterError::new_err(e.to_string()))?;
        Ok((if o.uncertain { None } else { Some(o.class) }, o.source == aggregator::VoteSource::Majority))
    }

    /// Votes over a whole sequence of predicted classes (a fresh FIFO).
    #[staticmethod]
    #[pyo3(signature = (classes, n = 5, num_classes = 15))]
    fn vote_sequence(classes: Vec<usize>, n: usize, num_classes: usize) -> PyResult<Vec<usize>> {
        let mut v = PyVoter::new(n, num_classes, None, None)?;
        classes.into_iter().map(|c| v.push(c).map(|o| o.0)).collect()
    }

    fn reset(&mut self) {
        self.0.reset();
    }
}

/// Class -> finger commands (Table VI, "Hand Close" = all ones unless `verbatim`).
#[pyfunction]
#[pyo3(signature = (path = None, verbatim = false))]
fn finger_table(path: Option<&str>, verbatim: bool) -> PyResult<Vec<(String, [f32; 5])>> {
    let t = match (path, verbatim) {
        (Some(p), _) => aggregator::FingerTable::load(p).map_err(|e| VoterError::new_err(e.to_string()))?,
        (None, true) => aggregator::FingerTable::paper_verbatim(),
        (None, false) => aggregator::FingerTable::default(),
    };
    Ok(t.rows().iter().map(|g| (g.name.clone(), g.fingers.values())).collect())
}

/// `simulate`'s (data, labels, reps).
type SimulatedSession<'py> = (Bound<'py, PyAny>, Bound<'py, PyArray1<i16>>, Bound<'py, PyArray1<i16>>);

/// Simulates a session: returns (data [N, channels] float32 mV, labels [N] int16 with -1 for
/// rest, reps [N] int16 repetition index with -1 for rest).
#[pyfunction]
#[pyo3(signature = (subject_seed = 1, session_seed = 1, reps = 3, hold_s = 20.0, rest_s = 2.0, sample_rate_hz = 2000.0, channels = 8, rotation_range_deg = 30.0, artefact_rate_hz = 0.0, powerline_hz = 50.0))]
#[allow(clippy::too_many_arguments)]
fn simulate<'py>(
    py: Python<'py>,
    subject_seed: u64,
    session_seed: u64,
    reps: u32,
    hold_s: f64,
    rest_s: f64,
    sample_rate_hz: f64,
    channels: usize,
    rotation_range_deg: f64,
    artefact_rate_hz: f64,
    powerline_hz: f64,
) -> PyResult<SimulatedSession<'py>> {
    use emg_io::Source;
    let cfg = emg_io::sim::SimConfig {
        sample_rate_hz,
        channels,
        subject_seed,
        session_seed,
        schedule: emg_io::sim::Schedule::Paper { reps, hold_s, rest_s },
        powerline_hz,
        rotation_range_deg,
        artefact_rate_hz,
        ..emg_io::sim::SimConfig::default()
    };
    let (data, labels, rep_of) = py
        .detach(|| -> Result<_, String> {
            let mut sim = emg_io::sim::Simulator::new(cfg).map_err(|e| e.to_string())?;
            let total = sim.total_frames().unwrap_or(0) as usize;
            let segs = sim.segments().to_vec();
            let mut data = vec![0.0f32; total * channels];
            let mut labels = vec![None; total];
            let mut at = 0;
            while at < total {
                let end = (at + 4096).min(total);
                let Ok(Some(c)) = sim.read(&mut data[at * channels..end * channels], &mut labels[at..end]) else { break };
                at += c.frames;
            }
            let mut rep_of = vec![-1i16; total];
            for s in segs {
                if s.gesture.is_some() {
                    rep_of[s.start as usize..(s.start + s.frames) as usize].fill(s.rep as i16);
                }
            }
            let labels: Vec<i16> = labels.into_iter().map(|l| l.map_or(-1, i16::from)).collect();
            Ok((data, labels, rep_of))
        })
        .map_err(SimError::new_err)?;
    let n = labels.len();
    let arr = PyArray1::from_vec(py, data).reshape([n, channels])?.into_any();
    Ok((arr, PyArray1::from_vec(py, labels), PyArray1::from_vec(py, rep_of)))
}

/// Reads an MCAP session: a dict with `data` [N, channels] float32, `labels` [N] int16,
/// `seq` [N] uint64, `reps` [N] int32 (the repetition from the session's `trial` events, -1 for
/// none), `sample_rate_hz`, `metadata`, `complete`, `lost_bytes`, and the decoded
/// `predictions`, `votes`, `commands`, `positions` and `events` as lists of dicts.
#[pyfunction]
fn read_session<'py>(py: Python<'py>, path: &str) -> PyResult<Bound<'py, PyDict>> {
    use emg_io::mcap_io::SessionMessage as M;
    let s = py.detach(|| emg_io::mcap_io::read_session(path)).map_err(|e| SessionError::new_err(e.to_string()))?;
    let channels = s.raw().next().map_or(0, |r| r.channels as usize);
    let fs = s.raw().next().map_or(0.0, |r| r.sample_rate_hz);
    let (mut data, mut labels, mut seq, mut reps) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    // The repetition of each frame: from the latest `trial` event before it in the file.
    let mut rep: i32 = -1;
    for (_, m) in &s.messages {
        let r = match m {
            M::Event(e) if e.kind == "trial" => {
                rep = e.label.unwrap_or(-1);
                continue;
            }
            M::Raw(r) => r,
            _ => continue,
        };
        if r.channels as usize != channels {
            return Err(SessionError::new_err(format!("{path}: raw chunk {} has {} channels, the first has {channels}", r.seq, r.channels)));
        }
        data.extend_from_slice(&r.data);
        labels.extend_from_slice(&r.labels);
        seq.extend((0..r.frames as u64).map(|i| r.seq + i));
        reps.extend(std::iter::repeat_n(rep, r.frames as usize));
    }
    let d = PyDict::new(py);
    let n = labels.len();
    d.set_item("data", PyArray1::from_vec(py, data).reshape([n, channels])?)?;
    d.set_item("labels", PyArray1::from_vec(py, labels))?;
    d.set_item("seq", PyArray1::from_vec(py, seq))?;
    d.set_item("reps", PyArray1::from_vec(py, reps))?;
    d.set_item("sample_rate_hz", fs)?;
    d.set_item("metadata", s.metadata.clone())?;
    d.set_item("complete", s.recovery.complete)?;
    d.set_item("lost_bytes", s.recovery.lost_bytes())?;
    let (mut preds, mut votes, mut cmds, mut pos, mut events) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (_, m) in &s.messages {
        let item = PyDict::new(py);
        match m {
            M::Raw(_) => continue,
            M::Prediction(p) => {
                item.set_item("timestamp_ns", p.timestamp_ns)?;
                item.set_item("window_seq", p.window_seq)?;
                item.set_item("class", p.class)?;
                item.set_item("probabilities", p.probabilities.clone())?;
                preds.push(item);
            }
            M::Vote(v) => {
                item.set_item("timestamp_ns", v.timestamp_ns)?;
                item.set_item("class", v.class)?;
                item.set_item("majority", v.majority)?;
                votes.push(item);
            }
            M::Command(f) | M::Position(f) => {
                item.set_item("timestamp_ns", f.timestamp_ns)?;
                item.set_item("fingers", f.values())?;
                if matches!(m, M::Command(_)) {
                    cmds.push(item)
                } else {
                    pos.push(item)
                }
            }
            M::Event(e) => {
                item.set_item("timestamp_ns", e.timestamp_ns)?;
                item.set_item("kind", e.kind.clone())?;
                item.set_item("detail", e.detail.clone())?;
                item.set_item("label", e.label)?;
                events.push(item);
            }
        }
    }
    d.set_item("predictions", preds)?;
    d.set_item("votes", votes)?;
    d.set_item("commands", cmds)?;
    d.set_item("positions", pos)?;
    d.set_item("events", events)?;
    Ok(d)
}

/// The Table I architecture as JSON text.
#[pyfunction]
fn table1_spec_json() -> PyResult<String> {
    serde_json::to_string(&emg_cnn::ModelSpec::table1()).map_err(model_err)
}

#[pymodule]
fn _emg_hand(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<PyModel>()?;
    m.add_class::<PyVoter>()?;
    m.add_class::<classical::PyClassical>()?;
    m.add_function(wrap_pyfunction!(classical::classical_features, m)?)?;
    m.add_function(wrap_pyfunction!(classical::is_classical_file, m)?)?;
    m.add_function(wrap_pyfunction!(finger_table, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(read_session, m)?)?;
    m.add_function(wrap_pyfunction!(session_write::write_session, m)?)?;
    m.add_function(wrap_pyfunction!(session_write::input_units, m)?)?;
    m.add_function(wrap_pyfunction!(table1_spec_json, m)?)?;
    m.add_function(wrap_pyfunction!(torch_to_canonical, m)?)?;
    m.add_function(wrap_pyfunction!(canonical_to_torch, m)?)?;
    m.add("EmgHandError", py.get_type::<EmgHandError>())?;
    m.add("ModelError", py.get_type::<ModelError>())?;
    m.add("RunError", py.get_type::<RunError>())?;
    m.add("SessionError", py.get_type::<SessionError>())?;
    m.add("VoterError", py.get_type::<VoterError>())?;
    m.add("SimError", py.get_type::<SimError>())?;
    Ok(())
}
