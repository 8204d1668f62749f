//! `skein._skein`: the Python module's native half (the package `skein` re-exports it).
//!
//! Everything here calls the `skein` library and the loader of the `skein` command
//! (`skein_cli::load`): scenarios are validated with the command's placed messages, runs are
//! the engine's own, the filter is the library's [`skein::safety::SafetyFilter`] over its
//! [`skein::safety::FilterState`]. Nothing is re-implemented.
//!
//! Two rules: the GIL is released while Rust computes (`compute`), and no panic reaches
//! Python as a `PanicException`: it becomes a [`InternalError`] with the panic's message.

use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use std::panic::{catch_unwind, AssertUnwindSafe};

mod analysis;
mod filter;
mod run;
mod scenario;

create_exception!(
    _skein,
    ScenarioError,
    PyValueError,
    "A scenario (file, text, dict or built-in) that does not validate. `str(e)` is the message \
     `skein validate` prints; `e.key_path` is the first error's key path (e.g. \
     'safety.gamma'), `e.errors` every error as a dict (path, line, column, detail, origin)."
);
create_exception!(
    _skein,
    DivergedError,
    PyRuntimeError,
    "A run whose state or input stopped being finite. `e.run` is the Run up to that step \
     (its summary says where and what), so nothing of it is lost."
);
create_exception!(
    _skein,
    InternalError,
    PyRuntimeError,
    "A bug in skein (a Rust panic), with the panic's message. Please report it."
);

/// Runs `f` with the GIL released, turning a panic into [`InternalError`].
pub(crate) fn compute<T: Send>(py: Python<'_>, f: impl FnOnce() -> T + Send) -> PyResult<T> {
    py.detach(|| catch_unwind(AssertUnwindSafe(f))).map_err(panic_error)
}

fn panic_error(payload: Box<dyn std::any::Any + Send>) -> PyErr {
    let msg = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic with no message".to_string());
    InternalError::new_err(format!("internal error in skein (please report it): {msg}"))
}

/// A JSON text as Python objects (`json.loads`): the same dict a reader of the file gets.
pub(crate) fn json_to_py<'py>(py: Python<'py>, text: &str) -> PyResult<Bound<'py, PyAny>> {
    py.import("json")?.call_method1("loads", (text,))
}

/// A serde value as Python objects, through its JSON (so dicts equal summary.json's).
pub(crate) fn to_py<'py>(py: Python<'py>, value: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value).map_err(|e| InternalError::new_err(format!("cannot serialise: {e}")))?;
    json_to_py(py, &text)
}

/// Panics inside Rust with `message` (GIL released, as every computation): the tests' proof
/// that a panic arrives as InternalError, never as PanicException.
#[pyfunction]
fn _panic(py: Python<'_>, message: String) -> PyResult<()> {
    compute(py, move || -> () { panic!("{message}") })
}

#[pymodule]
fn _skein(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add("ScenarioError", py.get_type::<ScenarioError>())?;
    m.add("DivergedError", py.get_type::<DivergedError>())?;
    m.add("InternalError", py.get_type::<InternalError>())?;
    m.add_class::<scenario::Scenario>()?;
    m.add_class::<run::Run>()?;
    m.add_class::<filter::SafetyFilter>()?;
    m.add_class::<filter::FilterInfo>()?;
    m.add_function(wrap_pyfunction!(run::run, m)?)?;
    m.add_function(wrap_pyfunction!(analysis::analyze, m)?)?;
    m.add_function(wrap_pyfunction!(scenario::builtin_names, m)?)?;
    m.add_function(wrap_pyfunction!(_panic, m)?)?;
    Ok(())
}
