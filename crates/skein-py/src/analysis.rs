//! `skein.analyze`: the stability analysis `skein analyze --json` prints, as a dict, with the
//! Lyapunov certificate's matrices P_h as numpy arrays.

use crate::scenario::Scenario;
use crate::{compute, to_py};
use numpy::PyArray2;
use pyo3::prelude::*;
use pyo3::types::PyList;
use skein::analysis::AnalysisSettings;
use skein_cli::load::Overrides;

/// The stability analysis of `scenario` (model §6): Theorem 1(b) per topology, the
/// sampled-data check at the scenario's dt, the references (Theorem 1(a)), and Theorem 3's
/// Lyapunov certificate and dwell time — the dict `skein analyze --json` prints, except that
/// `lyapunov["P"]` is a list of numpy arrays (one 2N×2N matrix P_h per mode in
/// `lyapunov["modes"]`) instead of nested lists. Sized to N like the command: parts past their
/// size limit are skipped and listed in `skipped`. The GIL is released while it computes.
#[pyfunction]
pub fn analyze<'py>(py: Python<'py>, scenario: &Bound<'py, Scenario>) -> PyResult<Bound<'py, PyAny>> {
    // Analysis never records a trajectory, so its size is no concern here (as `skein analyze`).
    let checked = scenario.get().checked(py, Overrides { no_trajectory: true, ..Default::default() })?;
    let system = &checked.system;
    let report = compute(py, || skein::analysis::analyze(system, &AnalysisSettings::default()))?;
    let dict = to_py(py, &report)?;
    if let Some(l) = &report.lyapunov {
        let matrices = PyList::empty(py);
        for p in &l.p {
            let a = PyArray2::from_vec2(py, p)
                .map_err(|e| crate::InternalError::new_err(format!("P_h is not square: {e}")))?;
            matrices.append(a)?;
        }
        dict.get_item("lyapunov")?.set_item("P", matrices)?;
    }
    Ok(dict)
}
