//! The package's exceptions, all under `EmgHandError`, and the mapping of a Rust error onto them.

use pyo3::create_exception;
use pyo3::exceptions::PyException;
use pyo3::prelude::*;

create_exception!(_emg_hand, EmgHandError, PyException, "Base class of every emg_hand error.");
create_exception!(_emg_hand, ModelError, EmgHandError, "A weights file or architecture that cannot be used.");
create_exception!(_emg_hand, RunError, EmgHandError, "A call with an argument of the wrong shape, type or value (a precision or kernel this CPU cannot run, a batch over the memory limit).");
create_exception!(_emg_hand, SessionError, EmgHandError, "An MCAP session that cannot be read.");
create_exception!(_emg_hand, VoterError, EmgHandError, "A voter or look-up table problem.");
create_exception!(_emg_hand, SimError, EmgHandError, "A bad simulator configuration.");

pub(crate) fn model_err(e: impl std::fmt::Display) -> PyErr {
    ModelError::new_err(e.to_string())
}
pub(crate) fn run_err(e: impl std::fmt::Display) -> PyErr {
    RunError::new_err(e.to_string())
}
