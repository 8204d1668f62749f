//! `skein.Scenario`: a validated scenario, from a file, TOML text, a dict or a built-in name,
//! checked by the `skein` command's own loader (the same messages, placed in the source).

use crate::{compute, ScenarioError};
use pyo3::exceptions::{PyFileNotFoundError, PyTypeError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyFloat, PyInt, PyList, PyString, PyTuple};
use skein::builtin::{FILES, GENERATED};
use skein::sim::System;
use skein_cli::diagnostics::Located;
use skein_cli::load::{self, AutoRecord, Overrides, Rejected};
use std::path::PathBuf;

/// Where a scenario came from: what it is checked again from when a run overrides a setting.
#[derive(Debug, Clone)]
enum Source {
    /// TOML text (a file's, a string's, or a dict written as TOML) and the name messages give it.
    Text { origin: String, text: String },
    /// A built-in generated in code (sphere-swap), sized to `agents`.
    Generated { name: String, agents: Option<usize> },
}

/// `Scenario._from_source`'s arguments: origin, text, agents.
type SourceArgs = (String, String, Option<usize>);

/// The origin messages give a dict: its line numbers would be those of the TOML skein wrote.
const DICT_ORIGIN: &str = "<dict>";

/// A scenario that passed validation, with what the checks found.
pub(crate) struct Checked {
    pub scenario: skein::scenario::Scenario,
    pub system: System,
    pub auto_record: Option<AutoRecord>,
}

/// A validated scenario (immutable). Build one with `Scenario.load(path)`,
/// `Scenario.from_toml(text)`, `Scenario.from_dict(d)` or `Scenario.builtin(name)`; a scenario
/// that does not validate raises `ScenarioError` with every problem, as `skein validate`
/// reports it.
#[pyclass(module = "skein._skein", frozen)]
pub struct Scenario {
    source: Source,
    pub(crate) scenario: skein::scenario::Scenario,
    warnings: Vec<String>,
    steps: u64,
    dwell_s: Option<f64>,
}

impl Scenario {
    fn from_source(py: Python<'_>, source: Source) -> PyResult<Self> {
        let checked = check(py, &source, Overrides::default())?;
        Ok(Self {
            steps: checked.0.steps,
            dwell_s: checked.0.dwell_s,
            warnings: checked.0.warnings.iter().map(|w| w.to_string()).collect(),
            scenario: checked.0.scenario,
            source,
        })
    }

    /// Checks the scenario again under `overrides` (e.g. a run's duration) and builds it.
    pub(crate) fn checked(&self, py: Python<'_>, overrides: Overrides) -> PyResult<Checked> {
        let (c, system) = check(py, &self.source, overrides)?;
        Ok(Checked { scenario: c.scenario, system, auto_record: c.auto_record })
    }
}

/// Validates `source` under `overrides` (GIL released), as `skein run` would.
fn check(py: Python<'_>, source: &Source, overrides: Overrides) -> PyResult<(load::Checked, System)> {
    let result = compute(py, || match source {
        Source::Text { origin, text } => load::check_source_system(origin, text, overrides),
        Source::Generated { name, agents } => load::check_sized(name, *agents, overrides).and_then(|c| {
            let system = c.scenario.build().map_err(|e| Rejected::one(&c.origin, e.to_string()))?;
            Ok((c, system))
        }),
    })?;
    result.map_err(|r| scenario_error(py, r, matches!(source, Source::Text { origin, .. } if origin == DICT_ORIGIN)))
}

/// A [`ScenarioError`] carrying the rejection: its message, the first key path, every error.
/// For a dict, lines and snippets are dropped (they would be those of skein's own TOML).
pub(crate) fn scenario_error(py: Python<'_>, mut r: Rejected, from_dict: bool) -> PyErr {
    for d in &mut r.diagnostics {
        if from_dict {
            d.line_col = None;
            d.snippet = None;
        }
        // An override is a keyword argument here, not a command-line flag.
        if d.origin == "--duration" {
            d.origin = "duration=".to_string();
        }
    }
    let err = ScenarioError::new_err(r.message());
    let errors: Vec<&Located> = r.errors().collect();
    let value = err.value(py);
    let attach = || -> PyResult<()> {
        value.setattr("key_path", errors.first().map(|d| d.path.clone()).unwrap_or_default())?;
        let list = PyList::empty(py);
        for d in &errors {
            let e = PyDict::new(py);
            e.set_item("path", &d.path)?;
            e.set_item("line", d.line_col.map(|(l, _)| l))?;
            e.set_item("column", d.line_col.map(|(_, c)| c))?;
            e.set_item("detail", &d.detail)?;
            e.set_item("origin", &d.origin)?;
            list.append(e)?;
        }
        value.setattr("errors", list)
    };
    match attach() {
        Ok(()) => err,
        Err(e) => e,
    }
}

/// A Python value as TOML, or the key path where it has no TOML form.
pub(crate) fn to_toml(obj: &Bound<'_, PyAny>, path: &str) -> Result<toml::Value, String> {
    let here = || if path.is_empty() { "the top level".to_string() } else { format!("`{path}`") };
    // bool before int: Python's bool is an int.
    if obj.is_instance_of::<PyBool>() {
        return Ok(toml::Value::Boolean(obj.extract::<bool>().map_err(|e| e.to_string())?));
    }
    if obj.is_instance_of::<PyString>() {
        return Ok(toml::Value::String(obj.extract::<String>().map_err(|e| e.to_string())?));
    }
    if obj.is_instance_of::<PyInt>() {
        return obj
            .extract::<i64>()
            .map(toml::Value::Integer)
            .map_err(|_| format!("{}: an integer beyond 64 bits has no TOML form", here()));
    }
    if obj.is_instance_of::<PyFloat>() {
        return Ok(toml::Value::Float(obj.extract::<f64>().map_err(|e| e.to_string())?));
    }
    if let Ok(d) = obj.cast::<PyDict>() {
        let mut table = toml::Table::new();
        for (k, v) in d.iter() {
            let key: String = k.extract().map_err(|_| format!("{}: keys must be strings, found {}", here(), k))?;
            let sub = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
            table.insert(key, to_toml(&v, &sub)?);
        }
        return Ok(toml::Value::Table(table));
    }
    if obj.is_instance_of::<PyList>() || obj.is_instance_of::<PyTuple>() {
        let items: Vec<Bound<'_, PyAny>> =
            obj.try_iter().map_err(|e| e.to_string())?.collect::<PyResult<_>>().map_err(|e| e.to_string())?;
        return items
            .iter()
            .enumerate()
            .map(|(i, v)| to_toml(v, &format!("{path}[{i}]")))
            .collect::<Result<_, _>>()
            .map(toml::Value::Array);
    }
    if obj.is_none() {
        return Err(format!("{}: None has no TOML form; leave the key out for its default", here()));
    }
    // numpy scalars and arrays: their Python values.
    if obj.hasattr("tolist").unwrap_or(false) {
        if let Ok(v) = obj.call_method0("tolist") {
            if !v.hasattr("tolist").unwrap_or(true) {
                return to_toml(&v, path);
            }
        }
    }
    let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
    Err(format!("{}: a {ty} has no TOML form (expected a dict, list, str, int, float or bool)", here()))
}

/// `name` as a built-in, or the error `skein run` gives for an unknown one.
fn builtin_source(name: &str, agents: Option<usize>) -> Result<Source, Rejected> {
    if GENERATED.iter().any(|g| g.0 == name) {
        return Ok(Source::Generated { name: name.to_string(), agents });
    }
    let Some((n, text)) = FILES.iter().find(|(n, _)| *n == name) else {
        return Err(Rejected::one(name, load::not_builtin(name)));
    };
    if agents.is_some() {
        let names: Vec<&str> = GENERATED.iter().map(|g| g.0).collect();
        return Err(Rejected::one(name, format!("agents= applies only to {}", names.join(", "))));
    }
    Ok(Source::Text { origin: format!("<built-in {n}>"), text: text.to_string() })
}

#[pymethods]
impl Scenario {
    /// Reads and validates the TOML scenario file at `path` (str or os.PathLike).
    /// Raises FileNotFoundError when there is no such file and ScenarioError when it does not
    /// validate (messages placed at FILE:LINE:COL, as `skein validate` prints them).
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Self> {
        let spec = path.to_string_lossy().into_owned();
        if !path.exists() {
            return Err(PyFileNotFoundError::new_err(format!("{spec}: no such scenario file")));
        }
        // A file that happens to share a built-in's name is still the file.
        let spec = if FILES.iter().any(|(n, _)| *n == spec) { format!("./{spec}") } else { spec };
        let (origin, text) = load::read_source(&spec).map_err(|r| scenario_error(py, r, false))?;
        Self::from_source(py, Source::Text { origin, text })
    }

    /// Validates a scenario given as TOML text; `origin` names it in messages.
    #[staticmethod]
    #[pyo3(signature = (text, origin = "<string>"))]
    fn from_toml(py: Python<'_>, text: &str, origin: &str) -> PyResult<Self> {
        Self::from_source(py, Source::Text { origin: origin.to_string(), text: text.to_string() })
    }

    /// Validates a scenario given as a dict of the TOML file's tables (nested dicts, lists,
    /// str, int, float, bool; numpy scalars and arrays are taken as their values). Messages
    /// give key paths, without line numbers.
    #[staticmethod]
    fn from_dict(py: Python<'_>, d: &Bound<'_, PyAny>) -> PyResult<Self> {
        if !d.is_instance_of::<PyDict>() {
            return Err(PyTypeError::new_err("Scenario.from_dict expects a dict of the scenario's tables"));
        }
        let bad = |m: String| scenario_error(py, Rejected::one(DICT_ORIGIN, m), true);
        let value = to_toml(d, "").map_err(bad)?;
        let text = toml::to_string(&value).map_err(|e| bad(format!("cannot be written as TOML: {e}")))?;
        Self::from_source(py, Source::Text { origin: DICT_ORIGIN.to_string(), text })
    }

    /// A built-in scenario (see `skein.builtin_names()`); `agents` sizes a generated one
    /// (sphere-swap, default 1000 agents).
    #[staticmethod]
    #[pyo3(signature = (name, agents = None))]
    fn builtin(py: Python<'_>, name: &str, agents: Option<usize>) -> PyResult<Self> {
        let source = builtin_source(name, agents).map_err(|r| scenario_error(py, r, false))?;
        Self::from_source(py, source)
    }

    /// The scenario as TOML, every setting written out (what `skein run` saves as
    /// scenario.toml); `Scenario.from_toml` reads it back to the same scenario.
    fn to_toml(&self) -> PyResult<String> {
        toml::to_string(&self.scenario).map_err(|e| crate::InternalError::new_err(format!("cannot write TOML: {e}")))
    }

    /// The scenario's name.
    #[getter]
    fn name(&self) -> &str {
        &self.scenario.name
    }
    /// Number of agents N.
    #[getter]
    fn agents(&self) -> usize {
        self.scenario.agent_count()
    }
    /// Time step dt (s).
    #[getter]
    fn dt(&self) -> f64 {
        self.scenario.simulation.dt_s
    }
    /// Duration of a run (s).
    #[getter]
    fn duration(&self) -> f64 {
        self.scenario.simulation.duration_s
    }
    /// Steps of a run.
    #[getter]
    fn steps(&self) -> u64 {
        self.steps
    }
    /// Dwell time τ_d of the switching signal (s), None when it never switches.
    #[getter]
    fn dwell_time(&self) -> Option<f64> {
        self.dwell_s
    }
    /// Where it came from: a file path, `<string>`, `<dict>` or `<built-in NAME>`.
    #[getter]
    fn origin(&self) -> String {
        match &self.source {
            Source::Text { origin, .. } => origin.clone(),
            Source::Generated { name, .. } => format!("<built-in {name}>"),
        }
    }
    /// Validation warnings, as `skein validate` prints them.
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    fn __repr__(&self) -> String {
        format!(
            "Scenario({:?}, agents={}, duration={} s, dt={} s, origin={:?})",
            self.scenario.name,
            self.agents(),
            self.duration(),
            self.dt(),
            self.origin()
        )
    }

    /// Pickling (dask, multiprocessing): the source, validated again when unpickled.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, SourceArgs)> {
        let ctor = slf.get_type().getattr("_from_source")?;
        let args = match &slf.get().source {
            Source::Text { origin, text } => (origin.clone(), text.clone(), None),
            Source::Generated { name, agents } => (format!("<generated {name}>"), String::new(), *agents),
        };
        Ok((ctor, args))
    }

    /// The inverse of `__reduce__`.
    #[staticmethod]
    #[pyo3(signature = (origin, text, agents = None))]
    fn _from_source(py: Python<'_>, origin: String, text: String, agents: Option<usize>) -> PyResult<Self> {
        let source = match origin.strip_prefix("<generated ").and_then(|s| s.strip_suffix('>')) {
            Some(name) => Source::Generated { name: name.to_string(), agents },
            None => Source::Text { origin, text },
        };
        Self::from_source(py, source)
    }
}

/// The built-in scenarios' names (for `Scenario.builtin`).
#[pyfunction]
pub fn builtin_names() -> Vec<&'static str> {
    skein::scenario::Scenario::builtin_names().to_vec()
}
