//! `write_session`: NumPy arrays -> an MCAP session in the daemon's layout, through
//! [`emg_io::session_write`] (the Rust recorder; Python writes no MCAP itself).

use std::collections::{BTreeMap, HashMap};

use numpy::{PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::errors::{RunError, SessionError};

fn arg_err(argument: &str, reason: String) -> PyErr {
    RunError::new_err(format!("{argument}: {reason}"))
}

/// One integer per frame -> `Option<T>` (-1: none), named `argument` in errors.
fn per_frame<T: TryFrom<i64>>(argument: &str, a: &PyReadonlyArrayDyn<'_, i64>, frames: usize, what: &str) -> PyResult<Vec<Option<T>>> {
    if a.ndim() != 1 || a.shape()[0] != frames {
        return Err(arg_err(argument, format!("expected shape ({frames},), one {what} per frame of data, found {:?}", a.shape())));
    }
    let v = a.as_slice().map_err(|_| arg_err(argument, "must be C-contiguous".into()))?;
    v.iter()
        .enumerate()
        .map(|(i, &x)| match x {
            -1 => Ok(None),
            x => T::try_from(x).map(Some).map_err(|_| arg_err(argument, format!("frame {i}: {x} is not -1 (none) or a valid {what}"))),
        })
        .collect()
}

/// Writes a session (see `emg_hand.write_session`). `data` [frames, channels] float32 mV,
/// `labels` / `reps` [frames] int64 with -1 for none. Returns `frames`, `labelled`, `trials`
/// and `chunks` written. Bad arguments raise `RunError` naming the argument; a file that cannot
/// be written raises `SessionError`.
#[pyfunction]
#[pyo3(signature = (path, data, labels, sample_rate_hz, reps = None, class_names = None, metadata = None, chunk_frames = 20, compression = "zstd", source = None, units = "mV", mv_per_count = None))]
#[allow(clippy::too_many_arguments)]
pub fn write_session<'py>(
    py: Python<'py>,
    path: &str,
    data: PyReadonlyArrayDyn<'py, f32>,
    labels: Option<PyReadonlyArrayDyn<'py, i64>>,
    sample_rate_hz: f64,
    reps: Option<PyReadonlyArrayDyn<'py, i64>>,
    class_names: Option<Vec<String>>,
    metadata: Option<HashMap<String, String>>,
    chunk_frames: usize,
    compression: &str,
    source: Option<String>,
    units: &str,
    mv_per_count: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    let input_units = emg_io::units::InputUnits::parse(units, mv_per_count).map_err(|e| arg_err("units", e))?;
    use emg_io::mcap_io::Compression;
    use emg_io::session_write::{write_session, WriteError, WriteOptions};
    if data.ndim() != 2 {
        return Err(arg_err("data", format!("expected a 2-D array [frames, channels], found shape {:?}", data.shape())));
    }
    let (frames, channels) = (data.shape()[0], data.shape()[1]);
    if frames == 0 || channels == 0 {
        return Err(arg_err("data", format!("needs at least one frame and one channel, found shape {:?}", data.shape())));
    }
    let samples = data.as_slice().map_err(|_| arg_err("data", "must be C-contiguous".into()))?;
    let labels: Vec<Option<u8>> = match &labels {
        Some(l) => per_frame("labels", l, frames, "class (0..=255)")?,
        None => vec![None; frames],
    };
    let reps: Option<Vec<Option<u32>>> = reps.as_ref().map(|r| per_frame("reps", r, frames, "repetition (>= 0)")).transpose()?;
    let compression = match compression {
        "zstd" => Compression::Zstd,
        "lz4" => Compression::Lz4,
        "none" => Compression::None,
        other => return Err(arg_err("compression", format!("{other:?} is not one of \"zstd\", \"lz4\", \"none\""))),
    };
    let opts = WriteOptions {
        chunk_frames,
        compression,
        class_names: class_names.unwrap_or_default(),
        source: source.unwrap_or_else(|| "emg_hand.write_session (Python)".into()),
        metadata: metadata.unwrap_or_default().into_iter().collect::<BTreeMap<_, _>>(),
        input_units,
    };
    let info = emg_io::StreamInfo { channels, sample_rate_hz, units: "mV".into() };
    let written = py.detach(|| write_session(path, &info, samples, &labels, reps.as_deref(), &opts)).map_err(|e| match e {
        WriteError::Argument { .. } => RunError::new_err(e.to_string()),
        WriteError::Mcap(e) => SessionError::new_err(e.to_string()),
    })?;
    let d = PyDict::new(py);
    d.set_item("frames", written.frames)?;
    d.set_item("labelled", written.labelled)?;
    d.set_item("trials", written.trials)?;
    d.set_item("chunks", written.chunks)?;
    Ok(d)
}

/// The unit rule every import path applies (`emg_io::units`): `(scale_to_mv, takes_integers)`
/// of `units` (`mV`, `uV`, `V`, or `counts` with `mv_per_count`); a bad pair raises `RunError`
/// saying what is taken.
#[pyfunction]
#[pyo3(signature = (units, mv_per_count = None))]
pub fn input_units(units: &str, mv_per_count: Option<f64>) -> PyResult<(f64, bool, String)> {
    let u = emg_io::units::InputUnits::parse(units, mv_per_count).map_err(|e| arg_err("units", e))?;
    Ok((u.scale_to_mv(), u.takes_integers(), u.integer_refusal("data")))
}
