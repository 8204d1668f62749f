//! `skein.run`: the engine's run of a scenario, its recorded samples as numpy arrays and its
//! summary as the dict summary.json holds.

use crate::scenario::Scenario;
use crate::{compute, to_py, DivergedError};
use numpy::{PyArray1, PyArrayMethods};
use pyo3::prelude::*;
use skein::sim::{Frame, NoObserver, Observer};
use skein_cli::load::Overrides;

/// The samples the engine reports (every `simulation.record_every`-th step, the last step and
/// a diverging one), flat, in the order trajectory.csv has them.
#[derive(Default)]
struct Samples {
    step: Vec<u64>,
    t: Vec<f64>,
    mode: Vec<i64>,
    p: Vec<f64>,
    v: Vec<f64>,
    u: Vec<f64>,
    u_hat: Vec<f64>,
    r: Vec<f64>,
}

impl Observer for Samples {
    fn frame(&mut self, f: &Frame<'_>) {
        self.step.push(f.step);
        self.t.push(f.t);
        self.mode.push(f.mode as i64);
        for (out, q) in [(&mut self.p, f.p), (&mut self.v, f.v), (&mut self.u, f.u), (&mut self.u_hat, f.u_hat)] {
            out.extend(q.iter().flat_map(|x| [x.x, x.y, x.z]));
        }
        self.r.extend(f.r.iter().flat_map(|x| [x.p.x, x.p.y, x.p.z]));
    }
}

impl Samples {
    /// Room for `samples` frames of `n` agents, so that pushing never reallocates.
    fn with_capacity(samples: usize, n: usize) -> Self {
        let block = || Vec::with_capacity(samples * n * 3);
        Self {
            step: Vec::with_capacity(samples),
            t: Vec::with_capacity(samples),
            mode: Vec::with_capacity(samples),
            p: block(),
            v: block(),
            u: block(),
            u_hat: block(),
            r: block(),
        }
    }
}

/// One run of a scenario: the recorded samples as numpy arrays (units in each attribute's
/// doc), the summary as summary.json has it, and the wall times apart (timing.json).
#[pyclass(module = "skein._skein", frozen)]
pub struct Run {
    /// Sample times (s), shape (S,).
    #[pyo3(get)]
    t: Py<PyAny>,
    /// Step index of each sample, shape (S,).
    #[pyo3(get)]
    step: Py<PyAny>,
    /// Positions p_i (m), shape (S, N, 3).
    #[pyo3(get)]
    p: Py<PyAny>,
    /// Velocities v_i (m/s), shape (S, N, 3).
    #[pyo3(get)]
    v: Py<PyAny>,
    /// Applied inputs u*_i (m/s²), after the safety filter, shape (S, N, 3).
    #[pyo3(get)]
    u: Py<PyAny>,
    /// Nominal inputs û_i (m/s²): the protocol's, with the deadlock rule's push, before the
    /// filter, shape (S, N, 3).
    #[pyo3(get)]
    u_nominal: Py<PyAny>,
    /// Reference positions r_ip (m), shape (S, N, 3).
    #[pyo3(get)]
    r: Py<PyAny>,
    /// Active topology σ(t) of each sample as a 0-based index into `topology_names`, shape (S,)
    /// (trajectory.csv's `topology` column is 1-based).
    #[pyo3(get)]
    topology: Py<PyAny>,
    /// The scenario's topologies, by name.
    #[pyo3(get)]
    topology_names: Vec<String>,
    /// The summary: the dict summary.json holds (wall times are in `timing`).
    #[pyo3(get)]
    summary: Py<PyAny>,
    /// Wall time and solver times (timing.json): `wall_time_s`, `mean_solve_us`, `max_solve_us`.
    #[pyo3(get)]
    timing: Py<PyAny>,
    /// The scenario as it ran (with the filter off when `cbf=False`), as TOML.
    #[pyo3(get)]
    scenario_toml: String,
}

#[pymethods]
impl Run {
    /// Number of agents N.
    #[getter]
    fn agents(&self, py: Python<'_>) -> PyResult<usize> {
        self.summary.bind(py).get_item("agents")?.extract()
    }
    /// "completed" or "diverged" (the summary's `status`).
    #[getter]
    fn status(&self, py: Python<'_>) -> PyResult<String> {
        self.summary.bind(py).get_item("status")?.extract()
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let s = self.summary.bind(py);
        let shape: Vec<usize> = self.p.bind(py).getattr("shape")?.extract()?;
        Ok(format!(
            "Run({}, status={}, samples={}, agents={}, min_distance={} m)",
            s.get_item("scenario")?.repr()?,
            s.get_item("status")?,
            shape[0],
            shape[1],
            s.get_item("min_distance_m")?
        ))
    }
}

/// A flat vector as a numpy array of `shape` (moved, not copied).
fn array<'py, T: numpy::Element>(py: Python<'py>, data: Vec<T>, shape: &[usize]) -> PyResult<Py<PyAny>> {
    let a = PyArray1::from_vec(py, data);
    Ok(a.reshape(shape)?.into_any().unbind())
}

/// Runs `scenario` on the engine, as `skein run` does: the filter on unless `cbf=False`,
/// `duration` (s) replacing the scenario's, and — when the scenario does not set
/// `simulation.record_every` and every step would make trajectory.csv larger than 100 MB — one
/// step in k recorded (the summary says so), exactly as `skein run` records it. The GIL is
/// released while it runs.
///
/// With `record=False` no sample is kept (the arrays have no rows): the summary alone, for
/// Monte Carlo campaigns. A run whose state stops being finite raises DivergedError (its
/// `.run` holds the run up to then) unless `check=False`, which returns it with
/// `status == "diverged"`.
#[pyfunction]
#[pyo3(signature = (scenario, cbf = true, duration = None, check = true, record = true))]
pub fn run(
    py: Python<'_>,
    scenario: &Bound<'_, Scenario>,
    cbf: bool,
    duration: Option<f64>,
    check: bool,
    record: bool,
) -> PyResult<Run> {
    let overrides = Overrides { duration_s: duration, auto_record_every: true, no_trajectory: false };
    let mut checked = scenario.get().checked(py, overrides)?;
    if !cbf {
        checked.scenario.safety.enabled = false;
        checked.system = checked.scenario.build().map_err(|e| crate::InternalError::new_err(e.to_string()))?;
    }
    let system = &checked.system;
    let n = system.agents();
    let every = system.sim().record_every as u64;
    let samples = if record { (system.steps() / every + 2) as usize } else { 0 };
    let (summary, rec) = compute(py, || {
        let mut rec = Samples::with_capacity(samples, n);
        let summary = if record { system.run(&mut rec) } else { system.run(&mut NoObserver) };
        (summary, rec)
    })?;
    let scenario_toml = toml::to_string(&checked.scenario).map_err(|e| crate::InternalError::new_err(e.to_string()))?;
    let json = skein_cli::load::summary_json(&summary, checked.auto_record.as_ref(), &scenario_toml)
        .map_err(|e| crate::InternalError::new_err(e.to_string()))?;
    let s = rec.t.len();
    let out = Run {
        t: array(py, rec.t, &[s])?,
        step: array(py, rec.step, &[s])?,
        p: array(py, rec.p, &[s, n, 3])?,
        v: array(py, rec.v, &[s, n, 3])?,
        u: array(py, rec.u, &[s, n, 3])?,
        u_nominal: array(py, rec.u_hat, &[s, n, 3])?,
        r: array(py, rec.r, &[s, n, 3])?,
        topology: array(py, rec.mode, &[s])?,
        topology_names: system.topologies().iter().map(|t| t.name().to_string()).collect(),
        summary: crate::json_to_py(py, &json)?.unbind(),
        timing: to_py(py, &summary.timing)?.unbind(),
        scenario_toml,
    };
    // Arrays are the run's own: read-only, so that a slip cannot change what the run recorded.
    for a in [&out.t, &out.step, &out.p, &out.v, &out.u, &out.u_nominal, &out.r, &out.topology] {
        let flags = a.bind(py).getattr("flags")?;
        flags.setattr("writeable", false)?;
    }
    match (&summary.divergence, check) {
        (Some(d), true) => {
            let err = DivergedError::new_err(format!("{}: {d}", summary.scenario));
            err.value(py).setattr("run", Bound::new(py, out)?)?;
            Err(err)
        }
        _ => Ok(out),
    }
}
