//! `skein.SafetyFilter`: the library's CBF-QP safety filter as a plain function of the swarm's
//! state, for anyone's simulator loop (the Robotarium way). It is
//! [`skein::safety::SafetyFilter::apply`] over a [`FilterState`] kept between calls: the
//! centralized stage (one joint QP), or each agent's own QP as the per-agent controller solves
//! it (decentralized). Nothing of the filter is re-implemented here.

use crate::scenario::{scenario_error, Scenario};
use crate::{compute, to_py, ScenarioError};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyReadwriteArray2, PyUntypedArrayMethods};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use skein::qp::FilterQp;
use skein::safety::{Blocker, FilterState, FilterStep, SafetyError, SafetySettings};
use skein::Vec3;
use skein_cli::load::Rejected;
use std::sync::{Mutex, PoisonError};

/// Keyword arguments accepted besides the `[safety]` table's own keys, and the key each names.
const ALIASES: &[(&str, &str)] = &[
    ("safety_distance", "safety_distance_m"),
    ("sensing_range", "sensing_range_m"),
    ("speed_max", "speed_max_mps"),
    ("altitude_min", "altitude_min_m"),
    ("altitude_max", "altitude_max_m"),
];

/// The CBF-QP safety filter (model §7) over a swarm of `n_agents` double integrators whose
/// inputs are held for `dt` seconds:
///
///     u = argmin Σ‖u_i − û_i‖²  subject to every sensed pair's barrier rows, obstacle, floor,
///                              ceiling and speed rows, and |u_i|∞ ≤ accel_max if set.
///
/// Settings are the keys of a scenario's `[safety]` table, as keyword arguments: `gamma`
/// (decay rate γ, 1/s, default 2), `safety_distance` or `safety_distance_m` (D_s, m, default 2),
/// `mode` ("centralized": one joint QP; "decentralized": one QP per agent), `cbf`
/// ("second-order", "braking", "backup"), `accel_max` (m/s²), `sensing_range` (m), `solver`
/// ("dual-active-set", "clarabel"), `obstacles` ([{"centre": [x, y, z], "radius": r}]),
/// `altitude_min`, `altitude_max` (m), `speed_max` (m/s), `share`, `share_rule`,
/// `slack_weight`, `sensing_speed_limit`, `robust`, `enabled` (False passes û through). Bad
/// settings raise ScenarioError naming the key; `deadlock` is refused (the deadlock rule shapes
/// the nominal input, which the caller gives here). With `capture=True` every QP the filter hands its solver is kept for `info.qps`.
///
/// The filter keeps solver warm starts between calls (`reset()` clears them): call it once per
/// step of one simulation. One filter may be shared by several threads: its calls take turns
/// (a lock inside the filter, taken with the GIL released, so that a call waiting for it lets
/// every other thread run), and each call sees the warm starts the call before it left — so
/// threads that interleave steps of different simulations should each have their own filter.
#[pyclass(module = "skein._skein", frozen)]
pub struct SafetyFilter {
    filter: skein::safety::SafetyFilter,
    // The solver workspace and warm starts, one call at a time. Locked only with the GIL
    // released (`compute`): a thread holding the GIL never waits for it, so no call can
    // deadlock against another thread that needs the GIL.
    state: Mutex<FilterState>,
    n: usize,
    dt: f64,
    capture: bool,
}

/// What the filter did in one call. Nothing is hidden: an infeasible QP was relaxed (a slack on
/// every barrier row) and says so here, with the largest slack.
#[pyclass(module = "skein._skein", frozen)]
pub struct FilterInfo {
    step: FilterStep,
    relaxed: Vec<usize>,
    modification: Vec<f64>,
    blockers: Vec<Option<Blocker>>,
    qps: Vec<(Option<usize>, FilterQp)>,
}

/// A (N, 3) float64 array, C-contiguous: the caller's own when it is one, else a converted copy.
fn vectors<'py>(obj: &Bound<'py, PyAny>, name: &str, n: usize) -> PyResult<PyReadonlyArray2<'py, f64>> {
    let arr = match obj.extract::<PyReadonlyArray2<'py, f64>>() {
        Ok(a) if a.is_c_contiguous() => a,
        _ => {
            let np = obj.py().import("numpy")?;
            let a = np.call_method1("ascontiguousarray", (obj, "float64")).map_err(|e| {
                PyTypeError::new_err(format!("{name}: expected an array of shape ({n}, 3) of floats: {e}"))
            })?;
            a.extract::<PyReadonlyArray2<'py, f64>>().map_err(|_| {
                let shape: Vec<usize> = a.getattr("shape").and_then(|s| s.extract()).unwrap_or_default();
                PyValueError::new_err(format!("{name}: expected shape ({n}, 3), found {shape:?}"))
            })?
        }
    };
    if arr.shape() != [n, 3] {
        return Err(PyValueError::new_err(format!("{name}: expected shape ({n}, 3), found {:?}", arr.shape())));
    }
    Ok(arr)
}

/// The rows of a C-contiguous (N, 3) array as 3-vectors, without a copy.
fn as_vec3<'a>(a: &'a PyReadonlyArray2<'_, f64>) -> &'a [Vec3] {
    bytemuck::cast_slice(a.as_slice().expect("checked C-contiguous"))
}

/// The first entry of `x` that is not finite, as an error naming it.
fn finite(x: &[Vec3], name: &str) -> PyResult<()> {
    for (i, v) in x.iter().enumerate() {
        for (k, c) in v.iter().enumerate() {
            if !c.is_finite() {
                return Err(PyValueError::new_err(format!(
                    "{name}[{i}, {k}] is {c}: the filter needs finite states and inputs"
                )));
            }
        }
    }
    Ok(())
}

fn bad_setting(py: Python<'_>, path: &str, detail: String) -> PyErr {
    let mut r = Rejected::one("SafetyFilter", detail);
    r.diagnostics[0].path = path.to_string();
    scenario_error(py, r, true)
}

/// A workspace for `n` agents with no warm start, recording QPs when `capture`.
fn fresh_state(filter: &skein::safety::SafetyFilter, n: usize, capture: bool) -> FilterState {
    let mut state = FilterState::new(filter.settings(), n);
    state.set_capture(capture);
    state
}

impl SafetyFilter {
    fn make(settings: SafetySettings, n: usize, dt: f64, capture: bool) -> Result<Self, SafetyError> {
        let filter = skein::safety::SafetyFilter::new(settings)?;
        let state = Mutex::new(fresh_state(&filter, n, capture));
        Ok(Self { filter, state, n, dt, capture })
    }
}

#[pymethods]
impl SafetyFilter {
    #[new]
    #[pyo3(signature = (n_agents, dt = 0.01, capture = false, **settings))]
    fn new(
        py: Python<'_>,
        n_agents: usize,
        dt: f64,
        capture: bool,
        settings: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        if n_agents == 0 {
            return Err(PyValueError::new_err("n_agents must be at least 1"));
        }
        // The limit a scenario's validation holds swarms to: the workspace is sized to N.
        let most = skein::scenario::Limits::default().max_agents;
        if n_agents > most {
            return Err(PyValueError::new_err(format!(
                "n_agents = {n_agents}: at most {most} agents (the limit a scenario's validation sets)"
            )));
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(PyValueError::new_err(format!("dt = {dt} s: must be a positive number of seconds")));
        }
        let mut table = toml::Table::new();
        if let Some(kw) = settings {
            for (k, v) in kw.iter() {
                let key: String = k.extract()?;
                if key == "deadlock" {
                    let why = "the deadlock rule changes the nominal input, not the filter's QP, so a \
                               SafetyFilter has none (it filters the u_nominal it is given); run a \
                               scenario to have it";
                    return Err(bad_setting(py, "safety.deadlock", why.into()));
                }
                let key = ALIASES.iter().find(|(a, _)| *a == key).map_or(key.clone(), |(_, to)| to.to_string());
                let value =
                    crate::scenario::to_toml(&v, &format!("safety.{key}")).map_err(|m| bad_setting(py, "", m))?;
                if table.insert(key.clone(), value).is_some() {
                    return Err(bad_setting(py, &format!("safety.{key}"), "given twice (once by its alias)".into()));
                }
            }
        }
        let de = toml::Value::Table(table);
        let settings: SafetySettings = serde_path_to_error::deserialize(de).map_err(|e| {
            let path = e.path().to_string();
            let path = if path == "." { "safety".to_string() } else { format!("safety.{path}") };
            bad_setting(py, &path, e.into_inner().to_string())
        })?;
        Self::make(settings, n_agents, dt, capture).map_err(|e| {
            let detail = match e {
                // A missing value (NaN) has nothing to quote.
                SafetyError::Bad { value, why, .. } if value.is_nan() => why.to_string(),
                SafetyError::Bad { value, why, .. } => format!("{value} is invalid: {why}"),
                SafetyError::Conflict { why, .. } => why.to_string(),
            };
            bad_setting(py, &e.key(), detail)
        })
    }

    /// The engine's own filter for `scenario`: its `[safety]` settings (with its agents' own
    /// acceleration bounds), its N and its dt.
    #[staticmethod]
    #[pyo3(signature = (scenario, capture = false))]
    fn from_scenario(py: Python<'_>, scenario: &Bound<'_, Scenario>, capture: bool) -> PyResult<Self> {
        let checked = scenario.get().checked(py, Default::default())?;
        let system = &checked.system;
        let settings = system.safety().clone();
        Self::make(settings, system.agents(), system.sim().dt_s, capture)
            .map_err(|e| ScenarioError::new_err(format!("{}: {e}", scenario.get().scenario.name)))
    }

    /// Filters the nominal inputs `u_nominal` (m/s², shape (N, 3)) of agents at positions `p`
    /// (m) and velocities `v` (m/s), both (N, 3), into safe inputs u (m/s², (N, 3)), written
    /// into `out` when given (an (N, 3) float64 C-contiguous array sharing no memory with the
    /// inputs). Returns `(u, info)`. C-contiguous float64 inputs are read in place; others are
    /// converted first. The GIL is released while the QP is solved.
    #[pyo3(signature = (p, v, u_nominal, out = None))]
    fn filter<'py>(
        &self,
        py: Python<'py>,
        p: &Bound<'py, PyAny>,
        v: &Bound<'py, PyAny>,
        u_nominal: &Bound<'py, PyAny>,
        out: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<(Bound<'py, PyAny>, FilterInfo)> {
        let n = self.n;
        let (pa, va, ua) = (vectors(p, "p", n)?, vectors(v, "v", n)?, vectors(u_nominal, "u_nominal", n)?);
        let (ps, vs, us) = (as_vec3(&pa), as_vec3(&va), as_vec3(&ua));
        finite(ps, "p")?;
        finite(vs, "v")?;
        finite(us, "u_nominal")?;
        let target = match out {
            Some(o) => o.clone(),
            None => PyArray2::<f64>::zeros(py, [n, 3], false).into_any(),
        };
        let mut rw: PyReadwriteArray2<'py, f64> = target.extract().map_err(|e| {
            PyValueError::new_err(format!(
                "out: expected a writable float64 array of shape ({n}, 3) sharing no memory with p, v or u_nominal: {e}"
            ))
        })?;
        if rw.shape() != [n, 3] || !rw.is_c_contiguous() {
            return Err(PyValueError::new_err(format!(
                "out: expected a C-contiguous array of shape ({n}, 3), found {:?}",
                rw.shape()
            )));
        }
        let u: &mut [Vec3] = bytemuck::cast_slice_mut(rw.as_slice_mut().expect("checked C-contiguous"));
        let (filter, dt, capture, lock) = (&self.filter, self.dt, self.capture, &self.state);
        // The lock is taken, and what the call reports read from the state, with the GIL
        // released: calls from several threads take turns without blocking the interpreter.
        let info = compute(py, || {
            let mut state = lock.lock().unwrap_or_else(PoisonError::into_inner);
            let step = filter.apply(ps, vs, us, dt, &mut state, u);
            let mut relaxed = Vec::new();
            state.for_each_relaxed(|i| relaxed.push(i));
            FilterInfo {
                step,
                relaxed,
                modification: u.iter().zip(us).map(|(a, b)| (a - b).norm()).collect(),
                blockers: state.blockers.clone(),
                qps: if capture { state.take_captured_by_agent() } else { Vec::new() },
            }
        })?;
        drop(rw);
        Ok((target, info))
    }

    /// Forgets the solvers' warm starts and the last blockers (a new simulation). Waits for a
    /// call in progress on another thread to finish.
    fn reset(&self, py: Python<'_>) -> PyResult<()> {
        let fresh = fresh_state(&self.filter, self.n, self.capture);
        let lock = &self.state;
        compute(py, move || *lock.lock().unwrap_or_else(PoisonError::into_inner) = fresh)
    }

    /// Number of agents N.
    #[getter]
    fn n_agents(&self) -> usize {
        self.n
    }
    /// The hold time of an input (s).
    #[getter]
    fn dt(&self) -> f64 {
        self.dt
    }
    /// "centralized" or "decentralized".
    #[getter]
    fn mode(&self, py: Python<'_>) -> PyResult<String> {
        to_py(py, &self.filter.settings().mode)?.extract()
    }
    /// Every setting, as the `[safety]` table's keys.
    #[getter]
    fn settings<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        to_py(py, self.filter.settings())
    }
    /// The QP solver's name.
    #[getter]
    fn solver(&self, py: Python<'_>) -> PyResult<&'static str> {
        let lock = &self.state;
        compute(py, || lock.lock().unwrap_or_else(PoisonError::into_inner).solver_name())
    }

    fn __repr__(&self, py: Python<'_>) -> PyResult<String> {
        let s = self.filter.settings();
        Ok(format!(
            "SafetyFilter(n_agents={}, dt={}, mode={:?}, gamma={}, safety_distance_m={})",
            self.n,
            self.dt,
            self.mode(py)?,
            s.gamma,
            s.safety_distance_m
        ))
    }
}

#[pymethods]
impl FilterInfo {
    /// Whether the filter changed any input (by more than 1e-9 m/s²).
    #[getter]
    fn active(&self) -> bool {
        self.step.active
    }
    /// Whether a QP was infeasible and was relaxed (a slack on every barrier row).
    #[getter]
    fn infeasible(&self) -> bool {
        self.step.infeasible
    }
    /// Whether a solver failed outright (the relaxed problem too).
    #[getter]
    fn failed(&self) -> bool {
        self.step.failed
    }
    /// The largest slack used when relaxed (units of the rows' right-hand sides), 0 otherwise.
    #[getter]
    fn max_slack(&self) -> f64 {
        self.step.max_slack
    }
    /// QPs solved (centralized: at most 1; decentralized: one per agent with a constraint the
    /// nominal input breaks).
    #[getter]
    fn solves(&self) -> usize {
        self.step.solves
    }
    /// Solver time (s).
    #[getter]
    fn solve_time_s(&self) -> f64 {
        self.step.solve_time_s
    }
    /// Agents whose QP was relaxed or failed (every agent when the joint QP was).
    #[getter]
    fn relaxed(&self) -> Vec<usize> {
        self.relaxed.clone()
    }
    /// ‖u_i − û_i‖ per agent (m/s²), shape (N,).
    #[getter]
    fn modification<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.modification)
    }
    /// The constraint holding each held agent — the one with the largest QP multiplier — as
    /// dicts: `agent` (0-based), `kind` ("agent", "obstacle", "floor", "ceiling",
    /// "speed-limit", "accel-box"), `index` (the other agent or the obstacle, 0-based, when
    /// there is one) and `towards` (unit vector from the agent towards it).
    #[getter]
    fn active_constraints<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for (i, b) in self.blockers.iter().enumerate() {
            let Some(b) = b else { continue };
            let d = to_py(py, &b.what)?;
            d.set_item("agent", i)?;
            d.set_item("towards", (b.towards.x, b.towards.y, b.towards.z))?;
            list.append(d)?;
        }
        Ok(list)
    }
    /// With `capture=True`: every QP handed to the solver in this call, as stated before any
    /// relaxation, as dicts: `agent` (its own QP, decentralized) or None (the joint QP over all
    /// 3N inputs, variables ordered u_1x, u_1y, u_1z, u_2x, …), `G` (rows, shape (m, vars)),
    /// `h` (m,), the rows being G·u ≤ h, `target` (û), `weights`, `lower` and `upper` (the
    /// per-variable box). A call whose nominal inputs break no row solves no QP.
    #[getter]
    fn qps<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyList>> {
        let list = PyList::empty(py);
        for (agent, qp) in &self.qps {
            let (m, vars) = (qp.rows.len(), qp.vars());
            let mut g = vec![0.0; m * vars];
            for k in 0..m {
                for (j, c) in qp.rows.row(k) {
                    g[k * vars + j] += c;
                }
            }
            let d = PyDict::new(py);
            d.set_item("agent", *agent)?;
            d.set_item("G", PyArray1::from_vec(py, g).reshape([m, vars])?)?;
            d.set_item("h", PyArray1::from_slice(py, &qp.rhs))?;
            d.set_item("target", PyArray1::from_slice(py, &qp.target))?;
            d.set_item("weights", PyArray1::from_slice(py, &qp.weights))?;
            d.set_item("lower", PyArray1::from_slice(py, &qp.lower))?;
            d.set_item("upper", PyArray1::from_slice(py, &qp.upper))?;
            list.append(d)?;
        }
        Ok(list)
    }

    fn __repr__(&self) -> String {
        let b = |x: bool| if x { "True" } else { "False" };
        format!(
            "FilterInfo(active={}, infeasible={}, failed={}, max_slack={}, solves={}, relaxed={:?})",
            b(self.step.active),
            b(self.step.infeasible),
            b(self.step.failed),
            self.step.max_slack,
            self.step.solves,
            self.relaxed
        )
    }
}
