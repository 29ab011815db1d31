//! The pyo3 module `cgd` over [`crate::api`]: Python values go in through `json.dumps` (numpy
//! arrays and paths allowed) and are parsed by the crates' own serde types, so a bad field is
//! refused with the CLI's one-line message; values come out as dicts and lists, every
//! trajectory's knots and control points as numpy arrays. Planning and simulating release the
//! GIL. Bad input raises `ValueError`, a job without an acceptable answer `RuntimeError`.

use std::path::PathBuf;
use std::sync::Mutex;

use numpy::{PyArray1, PyArray2};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyString};
use serde_json::Value;

use crate::api::{self, ApiError, PlannerHandle, SimulateOptions};

fn raise(e: ApiError) -> PyErr {
    match e {
        ApiError::Input(m) => PyValueError::new_err(m),
        ApiError::Outcome(m) => PyRuntimeError::new_err(m),
    }
}

/// The message of a Python exception, without its type.
fn message(py: Python<'_>, e: &PyErr) -> String {
    e.value(py)
        .str()
        .map(|s| s.to_string())
        .unwrap_or_else(|_| e.to_string())
}

/// What `json.dumps` cannot write itself: numpy arrays and scalars (their `tolist()`) and
/// paths (`os.fspath`).
#[pyfunction]
fn _builtin<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let py = obj.py();
    if obj.hasattr("tolist")? {
        return obj.call_method0("tolist");
    }
    let os = py.import("os")?;
    if obj.is_instance(&os.getattr("PathLike")?)? {
        return os.call_method1("fspath", (obj,));
    }
    Err(PyTypeError::new_err(format!(
        "a value of type {} is not JSON",
        obj.get_type().name()?
    )))
}

/// `obj` as JSON text; `what` names it in errors.
fn dumps(obj: &Bound<'_, PyAny>, what: &str, indent: Option<usize>) -> PyResult<String> {
    let py = obj.py();
    let kwargs = PyDict::new(py);
    kwargs.set_item("default", wrap_pyfunction!(_builtin, py)?)?;
    kwargs.set_item("allow_nan", false)?;
    kwargs.set_item("indent", indent)?;
    py.import("json")?
        .call_method("dumps", (obj,), Some(&kwargs))
        .and_then(|s| s.extract::<String>())
        .map_err(|e| PyValueError::new_err(format!("{what}: {}", message(py, &e))))
}

/// A path given as `str` or `os.PathLike`, if `obj` is one.
fn as_path(obj: &Bound<'_, PyAny>) -> PyResult<Option<PathBuf>> {
    let py = obj.py();
    let os = py.import("os")?;
    if obj.is_instance_of::<PyString>() || obj.is_instance(&os.getattr("PathLike")?)? {
        let text: String = os.call_method1("fspath", (obj,))?.extract()?;
        return Ok(Some(PathBuf::from(text)));
    }
    Ok(None)
}

/// The JSON text of `obj` (a dict, or a path to a JSON file) and how errors name it.
fn text_of(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<(String, String)> {
    match as_path(obj)? {
        Some(path) => {
            let source = path.display().to_string();
            // a plan array (a table's plans file) may be large: the limit of a data input
            cgd_io::read_to_string_limited(&path, cgd_io::MAX_DATA_BYTES)
                .map(|text| (text, source.clone()))
                .map_err(|e| PyValueError::new_err(format!("{source}: cannot read: {e}")))
        }
        None => Ok((dumps(obj, what, None)?, what.to_string())),
    }
}

/// A JSON value as Python objects; inside a `trajectory`, every B-spline's knots and control
/// points become numpy arrays.
fn to_python<'py>(
    py: Python<'py>,
    value: &Value,
    in_trajectory: bool,
) -> PyResult<Bound<'py, PyAny>> {
    Ok(match value {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_pyobject(py)?.to_owned().into_any(),
        Value::Number(n) => match (n.as_i64(), n.as_u64(), n.as_f64()) {
            (Some(i), _, _) => i.into_pyobject(py)?.into_any(),
            (None, Some(u), _) => u.into_pyobject(py)?.into_any(),
            (_, _, f) => f.unwrap_or(f64::NAN).into_pyobject(py)?.into_any(),
        },
        Value::String(s) => PyString::new(py, s).into_any(),
        Value::Array(items) => {
            let items = items
                .iter()
                .map(|v| to_python(py, v, in_trajectory))
                .collect::<PyResult<Vec<_>>>()?;
            PyList::new(py, items)?.into_any()
        }
        Value::Object(map) => {
            let dict = PyDict::new(py);
            let spline = in_trajectory && map.contains_key("degree") && map.contains_key("knots");
            for (key, v) in map {
                let converted = match (spline, key.as_str()) {
                    (true, "knots" | "control_points") => numpy_array(py, v)?,
                    _ => None,
                };
                let item = match converted {
                    Some(array) => array,
                    None => to_python(py, v, in_trajectory || key == "trajectory")?,
                };
                dict.set_item(key, item)?;
            }
            dict.into_any()
        }
    })
}

/// A list of numbers as a 1-D float array, a list of equal-length lists as a 2-D one; `None`
/// for anything else (left as lists).
fn numpy_array<'py>(py: Python<'py>, value: &Value) -> PyResult<Option<Bound<'py, PyAny>>> {
    let Value::Array(items) = value else {
        return Ok(None);
    };
    let flat: Option<Vec<f64>> = items.iter().map(Value::as_f64).collect();
    if let Some(flat) = flat {
        return Ok(Some(PyArray1::from_vec(py, flat).into_any()));
    }
    let rows: Option<Vec<Vec<f64>>> = items
        .iter()
        .map(|row| row.as_array()?.iter().map(Value::as_f64).collect())
        .collect();
    match rows {
        Some(rows) => Ok(PyArray2::from_vec2(py, &rows).ok().map(Bound::into_any)),
        None => Ok(None),
    }
}

/// Scenario `seed` of `distribution` (id, ood-goal, ood-tight, id-multi-3, id-multi-5,
/// id-forest), as
/// `cgd scenario --dist DISTRIBUTION --seed SEED` writes it (docs/formats.md).
#[pyfunction]
#[pyo3(signature = (distribution = "id", seed = 0))]
fn scenario<'py>(py: Python<'py>, distribution: &str, seed: u64) -> PyResult<Bound<'py, PyAny>> {
    let value = api::scenario(distribution, seed).map_err(raise)?;
    to_python(py, &value, false)
}

/// The expert's plan of `scenario` (a dict or a scenario file), as `cgd expert` writes it;
/// every mode in `modes` with `all_modes`; `config` is an expert config (TOML).
#[pyfunction]
#[pyo3(signature = (scenario, all_modes = false, config = None))]
fn expert<'py>(
    py: Python<'py>,
    scenario: &Bound<'py, PyAny>,
    all_modes: bool,
    config: Option<PathBuf>,
) -> PyResult<Bound<'py, PyAny>> {
    let (text, _) = text_of(scenario, "scenario")?;
    let value = py
        .detach(|| api::expert(&text, all_modes, config.as_deref()))
        .map_err(raise)?;
    to_python(py, &value, false)
}

/// Checks a plan (a dict, or a plan file, also a table's `plans/ROW.json` array) from its own
/// scenario and trajectory, as `cgd check --json`: the recomputed metrics, `certificate`
/// (valid, invalid or absent), `passed`, `failures` and `warnings`.
#[pyfunction]
fn check<'py>(py: Python<'py>, plan: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    let (text, source) = text_of(plan, "plan")?;
    let value = py.detach(|| api::check(&text, &source)).map_err(raise)?;
    to_python(py, &value, false)
}

/// `cgd simulate --config CONFIG` (only the rows named in `rows`, with `episodes`, `seed` and
/// the output folder `out` instead of the config's when given): the summary it writes.
#[pyfunction]
#[pyo3(signature = (config, rows = None, episodes = None, seed = None, out = None))]
fn simulate<'py>(
    py: Python<'py>,
    config: PathBuf,
    rows: Option<Vec<Bound<'py, PyAny>>>,
    episodes: Option<usize>,
    seed: Option<u64>,
    out: Option<PathBuf>,
) -> PyResult<Bound<'py, PyAny>> {
    let rows = rows
        .unwrap_or_default()
        .iter()
        .map(|r| r.str().map(|s| s.to_string()))
        .collect::<PyResult<Vec<_>>>()?;
    let options = SimulateOptions {
        rows,
        episodes,
        seed,
        out,
    };
    let value = py
        .detach(|| api::simulate(&config, options))
        .map_err(raise)?;
    to_python(py, &value, false)
}

/// `obj` (a plan, a scenario, …) as JSON text, numpy arrays as lists: what `cgd check` and
/// the other commands read.
#[pyfunction]
#[pyo3(signature = (obj, indent = None))]
fn to_json(obj: &Bound<'_, PyAny>, indent: Option<usize>) -> PyResult<String> {
    dumps(obj, "value", indent)
}

/// The planner: a student (from a checkpoint directory, or a shipped one: ddpm by default,
/// mlp, ddpm-flight, mlp-flight) and the constraint-guided sampler, with `cgd sample`'s
/// options: rollouts, modules, start_step, all_steps, inference_steps, scheduler, seed, config.
#[pyclass(name = "Planner", module = "cgd")]
struct PyPlanner {
    /// Boxed: the planner holds values aligned to 64 bytes, more than Python aligns the
    /// objects it allocates for a class.
    inner: Mutex<Box<PlannerHandle>>,
}

#[pymethods]
impl PyPlanner {
    #[new]
    #[pyo3(signature = (checkpoint = None, **options))]
    fn new(
        py: Python<'_>,
        checkpoint: Option<&Bound<'_, PyAny>>,
        options: Option<&Bound<'_, PyDict>>,
    ) -> PyResult<Self> {
        let checkpoint = match checkpoint {
            Some(c) => Some(
                as_path(c)?
                    .ok_or_else(|| {
                        PyValueError::new_err("checkpoint: give a path or a shipped name")
                    })?
                    .display()
                    .to_string(),
            ),
            None => None,
        };
        let options = match options {
            Some(o) => dumps(o.as_any(), "Planner options", None)?,
            None => "{}".to_string(),
        };
        let handle = py
            .detach(|| PlannerHandle::new(checkpoint.as_deref(), &options))
            .map_err(raise)?;
        Ok(Self {
            inner: Mutex::new(Box::new(handle)),
        })
    }

    /// Plans `scenario` (a dict or a scenario file) with the noise seeded by `seed` (the
    /// planner's seed when None): the plan file `cgd sample` writes, as a dict.
    #[pyo3(signature = (scenario, seed = None))]
    fn plan<'py>(
        &self,
        py: Python<'py>,
        scenario: &Bound<'py, PyAny>,
        seed: Option<u64>,
    ) -> PyResult<Bound<'py, PyAny>> {
        let (text, _) = text_of(scenario, "scenario")?;
        let value = py
            .detach(|| match self.inner.lock() {
                Ok(mut handle) => handle.plan(&text, seed),
                Err(_) => Err(ApiError::Outcome(
                    "this planner failed earlier and cannot be used again: make a new one".into(),
                )),
            })
            .map_err(raise)?;
        to_python(py, &value, false)
    }

    /// How plan files name its checkpoint: a path, or `embedded:NAME`.
    #[getter]
    fn checkpoint(&self) -> PyResult<String> {
        self.with(|h| h.checkpoint())
    }

    /// `ddpm` or `mlp`.
    #[getter]
    fn student(&self) -> PyResult<&'static str> {
        self.with(|h| h.student())
    }

    /// What loading the checkpoint found lacking (no envelope, no weight hashes).
    #[getter]
    fn load_warnings(&self) -> PyResult<Vec<String>> {
        self.with(|h| h.load_warnings())
    }

    fn __repr__(&self) -> PyResult<String> {
        self.with(|h| {
            format!(
                "cgd.Planner(checkpoint={:?}, student={:?})",
                h.checkpoint(),
                h.student()
            )
        })
    }
}

impl PyPlanner {
    fn with<T>(&self, f: impl FnOnce(&PlannerHandle) -> T) -> PyResult<T> {
        self.inner
            .lock()
            .map(|h| f(&h))
            .map_err(|_| PyRuntimeError::new_err("this planner failed earlier: make a new one"))
    }
}

/// Constraint-guided diffusion policies for UAV trajectory planning: scenario samplers, the
/// planner, the expert, check and simulate, over the Rust crates of cgd.
#[pymodule(name = "cgd")]
fn cgd_module(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(scenario, m)?)?;
    m.add_function(wrap_pyfunction!(expert, m)?)?;
    m.add_function(wrap_pyfunction!(check, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(to_json, m)?)?;
    m.add_class::<PyPlanner>()?;
    m.add("DISTRIBUTIONS", api::DISTRIBUTIONS.to_vec())?;
    m.add(
        "SHIPPED_CHECKPOINTS",
        cgd_models::shipped::SHIPPED
            .iter()
            .map(|s| s.name)
            .collect::<Vec<_>>(),
    )?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
