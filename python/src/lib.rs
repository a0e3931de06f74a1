//! `paramix._native`: the engine's batched `VecEnv` for Python. The gymnasium layer
//! (`paramix.VecEnv`, spaces, info dicts, argument checks) is Python, in `paramix/`; this
//! module owns the engine, hands its outputs to NumPy without copying them (each array
//! takes ownership of the engine's `Vec`), reads actions in place from a C-contiguous
//! float32 array, and releases the GIL while the engine works. Engine errors become Python
//! exceptions carrying the engine's message; a panic becomes a `RuntimeError`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::{Arc, Mutex};

use numpy::ndarray::{Array2, Array3};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyOSError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use paramix::randomize::ParamFile;
use paramix::{
    AdapterChoice, Backend, CpuRunner, EnvConfig, EnvModel, EnvName, Error, GpuContext, GpuRunner,
    ParamSet, RunnerOptions, VecEnv,
};

/// A batch of envs, movable to another thread.
///
/// `Box<dyn VecEnv>` carries no `Send` bound, but every batch the engine builds is a
/// `CpuRunner<E>` or a `GpuRunner<E>` of an `E: EnvModel`, and both are `Send` for every
/// such `E` (checked at compile time below). Nothing in a batch refers to Python objects.
struct SendEnv(Box<dyn VecEnv>);

// SAFETY: see above: the concrete types behind the box are `Send` (asserted below).
unsafe impl Send for SendEnv {}

impl SendEnv {
    /// The batch (a method, so that a closure captures the whole `SendEnv`, not its field).
    fn get(&mut self) -> &mut dyn VecEnv {
        self.0.as_mut()
    }
}

#[allow(dead_code)]
fn runners_are_send<E: EnvModel>() {
    fn send<T: Send>() {}
    send::<CpuRunner<E>>();
    send::<GpuRunner<E>>();
}

/// An engine error as a Python exception: bad input (sizes, shapes, names, values, memory
/// budgets) is a `ValueError`, a device or run-time failure a `RuntimeError`, a file error
/// an `OSError`. `arg` names the argument the error is about ("" for none).
fn to_py(arg: &str, e: Error) -> PyErr {
    let msg = if arg.is_empty() {
        e.to_string()
    } else {
        format!("{arg}: {e}")
    };
    match e {
        Error::NoAdapter { .. }
        | Error::Device { .. }
        | Error::Shader { .. }
        | Error::Gpu(_)
        | Error::EpisodeDidNotEnd { .. }
        | Error::Diverged(_) => PyRuntimeError::new_err(msg),
        Error::Io { .. } | Error::Write { .. } | Error::Locked { .. } => PyOSError::new_err(msg),
        _ => PyValueError::new_err(msg),
    }
}

fn panic_message(p: Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic".into()
    }
}

/// Runs `f` on the batch with the GIL released; engine errors and panics become exceptions.
fn detached<T: Send>(
    py: Python<'_>,
    env: &mut SendEnv,
    arg: &str,
    f: impl FnOnce(&mut dyn VecEnv) -> paramix::Result<T> + Send,
) -> PyResult<T> {
    let out = py.detach(|| catch_unwind(AssertUnwindSafe(|| f(env.get()))));
    match out {
        Ok(r) => r.map_err(|e| to_py(arg, e)),
        Err(p) => Err(PyRuntimeError::new_err(format!(
            "the paramix engine panicked ({}); this batch may be inconsistent, build a new one",
            panic_message(p)
        ))),
    }
}

/// One device per adapter choice per process, shared by every batch on it.
static CONTEXTS: Mutex<Vec<(String, Arc<GpuContext>)>> = Mutex::new(Vec::new());

fn context(choice: &AdapterChoice) -> paramix::Result<Arc<GpuContext>> {
    let key = choice.to_string();
    let mut all = CONTEXTS.lock().unwrap_or_else(|p| p.into_inner());
    if let Some((_, c)) = all.iter().find(|(k, _)| *k == key) {
        return Ok(c.clone());
    }
    let c = GpuContext::new(choice)?;
    all.push((key, c.clone()));
    Ok(c)
}

/// The backend `kind` names: `cpu`, `cpu-serial`, `wgpu`, or `auto` (the wgpu adapter when
/// there is one, else the CPU runner; an adapter asked for by name or by `PARAMIX_ADAPTER`
/// must open). Returns the backend and its kind.
fn backend(py: Python<'_>, kind: &str, adapter: Option<&str>) -> PyResult<(Backend, &'static str)> {
    let choice = match adapter {
        Some(a) => a
            .parse::<AdapterChoice>()
            .map_err(|e| to_py("adapter", e))?,
        None => AdapterChoice::from_env().map_err(|e| to_py("PARAMIX_ADAPTER", e))?,
    };
    let open = |choice: AdapterChoice| {
        py.detach(move || catch_unwind(move || context(&choice)))
            .unwrap_or_else(|p| {
                Err(Error::Gpu(format!(
                    "opening the adapter panicked: {}",
                    panic_message(p)
                )))
            })
    };
    match kind {
        "cpu" => Ok((Backend::Cpu, "cpu")),
        "cpu-serial" => Ok((Backend::CpuSerial, "cpu-serial")),
        "wgpu" => Ok((
            Backend::Wgpu(open(choice).map_err(|e| to_py("backend", e))?),
            "wgpu",
        )),
        "auto" => {
            let asked = adapter.is_some()
                || std::env::var("PARAMIX_ADAPTER").is_ok_and(|v| !v.trim().is_empty());
            match open(choice) {
                Ok(c) => Ok((Backend::Wgpu(c), "wgpu")),
                Err(e) if asked => Err(to_py("backend", e)),
                Err(_) => Ok((Backend::Cpu, "cpu")),
            }
        }
        other => Err(PyValueError::new_err(format!(
            "backend: `{other}` is not one of auto, wgpu, cpu, cpu-serial"
        ))),
    }
}

/// Applies a parameter file (JSON text of the TOML parameter file's structure, or a TOML /
/// JSON file) over `set`.
fn apply_params(set: &mut ParamSet, json: Option<&str>, path: Option<&str>) -> PyResult<()> {
    if let Some(j) = json {
        let file: ParamFile =
            serde_json::from_str(j).map_err(|e| PyValueError::new_err(format!("params: {e}")))?;
        set.apply_file(&file).map_err(|e| to_py("params", e))?;
    }
    if let Some(p) = path {
        set.load_file(Path::new(p))
            .map_err(|e| to_py("params", e))?;
    }
    Ok(())
}

/// The env config: `config_json` (an object of the env config's keys; missing keys take
/// their defaults) or `config_path` (a TOML or JSON env config file), else the defaults.
fn env_config(
    name: EnvName,
    config_json: Option<&str>,
    config_path: Option<&str>,
) -> PyResult<EnvConfig> {
    let cfg = if let Some(j) = config_json {
        let mut v: serde_json::Value =
            serde_json::from_str(j).map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
        let obj = v
            .as_object_mut()
            .ok_or_else(|| PyValueError::new_err("config: must be a mapping of config keys"))?;
        obj.entry("name")
            .or_insert_with(|| serde_json::Value::String(name.as_str().into()));
        serde_json::from_value::<EnvConfig>(v)
            .map_err(|e| PyValueError::new_err(format!("config: {e} (env {})", name.as_str())))?
    } else if let Some(p) = config_path {
        EnvConfig::load(Path::new(p)).map_err(|e| to_py("config", e))?
    } else {
        EnvConfig::default_for(name)
    };
    if cfg.name() != name {
        return Err(PyValueError::new_err(format!(
            "config: it configures env `{}` but env = `{}`",
            cfg.name().as_str(),
            name.as_str()
        )));
    }
    Ok(cfg)
}

fn f32_array<'py>(py: Python<'py>, v: Vec<f32>) -> Bound<'py, PyArray1<f32>> {
    PyArray1::from_vec(py, v)
}

/// `[rows, cols]` over `v` without copying it.
fn matrix<'py, T: numpy::Element>(
    py: Python<'py>,
    v: Vec<T>,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<T>>> {
    let rows = v.len().checked_div(cols).unwrap_or(0);
    let a = Array2::from_shape_vec((rows, cols), v)
        .map_err(|e| PyRuntimeError::new_err(format!("engine output shape: {e}")))?;
    Ok(PyArray2::from_owned_array(py, a))
}

/// The actions as a slice of `[N, action_dim]` values, read in place.
fn action_slice<'a>(a: &'a PyReadonlyArray2<'_, f32>, n: usize, dim: usize) -> PyResult<&'a [f32]> {
    let shape = a.shape();
    if shape != [n, dim] {
        return Err(PyValueError::new_err(format!(
            "actions: expected shape ({n}, {dim}), got {shape:?}"
        )));
    }
    a.as_slice()
        .map_err(|_| PyValueError::new_err("actions: must be C-contiguous"))
}

/// The native batch behind `paramix.VecEnv`.
#[pyclass(module = "paramix._native", name = "Engine")]
struct Engine {
    env: Mutex<Option<SendEnv>>,
    n: usize,
    obs_dim: usize,
    act_dim: usize,
    num_params: usize,
    measure_dim: usize,
    trace_dim: usize,
    spec_json: String,
    backend: &'static str,
    adapter: String,
}

impl Engine {
    fn env(&mut self) -> PyResult<&mut SendEnv> {
        self.env
            .get_mut()
            .unwrap_or_else(|p| p.into_inner())
            .as_mut()
            .ok_or_else(|| PyRuntimeError::new_err("this VecEnv is closed"))
    }
}

/// Per env of an episode record: what `step` reports for the envs that ended and
/// `step_k` for the last episode of each env.
struct Episodes {
    mask: Vec<bool>,
    r: Vec<f32>,
    l: Vec<i32>,
    inner: Vec<u32>,
    metric_sum: Vec<f32>,
    metric_mean: Vec<f32>,
    aux: Vec<f32>,
    terminated: Vec<bool>,
}

impl Episodes {
    fn new(n: usize) -> Self {
        Self {
            mask: vec![false; n],
            r: vec![0.0; n],
            l: vec![0; n],
            inner: vec![0; n],
            metric_sum: vec![0.0; n],
            metric_mean: vec![0.0; n],
            aux: vec![0.0; n],
            terminated: vec![false; n],
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn put(
        &mut self,
        env: usize,
        ret: f32,
        len: u32,
        inner: u32,
        metric_sum: f32,
        aux: f32,
        terminated: bool,
    ) {
        self.mask[env] = true;
        self.r[env] = ret;
        self.l[env] = len.min(i32::MAX as u32) as i32;
        self.inner[env] = inner;
        self.metric_sum[env] = metric_sum;
        self.metric_mean[env] = metric_sum / inner.max(1) as f32;
        self.aux[env] = aux;
        self.terminated[env] = terminated;
    }

    fn into_dict(self, py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("mask", PyArray1::from_vec(py, self.mask))?;
        d.set_item("r", f32_array(py, self.r))?;
        d.set_item("l", PyArray1::from_vec(py, self.l))?;
        d.set_item("inner_steps", PyArray1::from_vec(py, self.inner))?;
        d.set_item("metric_sum", f32_array(py, self.metric_sum))?;
        d.set_item("metric_mean", f32_array(py, self.metric_mean))?;
        d.set_item("aux", f32_array(py, self.aux))?;
        d.set_item("terminated", PyArray1::from_vec(py, self.terminated))?;
        Ok(d)
    }
}

#[pymethods]
impl Engine {
    #[new]
    #[pyo3(signature = (env, num_envs, backend_kind, adapter=None, config_json=None,
        config_path=None, params_json=None, params_path=None, measure_steps=0,
        measure_sigma=None, trace_envs=0, trace_steps=0, desync=false, env_offset=0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        env: &str,
        num_envs: usize,
        backend_kind: &str,
        adapter: Option<&str>,
        config_json: Option<&str>,
        config_path: Option<&str>,
        params_json: Option<&str>,
        params_path: Option<&str>,
        measure_steps: usize,
        measure_sigma: Option<Vec<f32>>,
        trace_envs: usize,
        trace_steps: usize,
        desync: bool,
        env_offset: usize,
    ) -> PyResult<Self> {
        let name: EnvName = env.parse().map_err(|e| to_py("env", e))?;
        let mut cfg = env_config(name, config_json, config_path)?;
        apply_params(cfg.params_mut(), params_json, params_path)?;
        let spec = cfg.spec().map_err(|e| to_py("config", e))?;
        let (backend, kind) = backend(py, backend_kind, adapter)?;
        let opts = RunnerOptions {
            env_offset,
            measure_steps,
            measure_sigma: measure_sigma.unwrap_or_default(),
            trace_envs,
            trace_steps,
            desync,
            ..RunnerOptions::default()
        };
        let built = py.detach(|| {
            catch_unwind(AssertUnwindSafe(|| {
                cfg.make(num_envs, &backend, opts).map(SendEnv)
            }))
        });
        let vec = match built {
            // The size and memory refusals are about `num_envs`; the others name their option.
            Ok(r) => r.map_err(|e| match e {
                Error::InvalidSize { .. } | Error::OutOfMemory { .. } | Error::TooLarge { .. } => {
                    to_py("num_envs", e)
                }
                e => to_py("", e),
            })?,
            Err(p) => {
                return Err(PyRuntimeError::new_err(format!(
                    "the paramix engine panicked building the batch: {}",
                    panic_message(p)
                )))
            }
        };
        let adapter = vec.0.backend_name();
        Ok(Self {
            n: num_envs,
            obs_dim: spec.obs_dim(),
            act_dim: spec.action_dim(),
            num_params: spec.num_params(),
            measure_dim: spec.measure_dim(),
            trace_dim: spec.trace.len(),
            spec_json: serde_json::to_string(&spec)
                .map_err(|e| PyRuntimeError::new_err(e.to_string()))?,
            env: Mutex::new(Some(vec)),
            backend: kind,
            adapter,
        })
    }

    /// The env's spec as JSON (what `paramix spec --json` prints for this configuration).
    #[getter]
    fn spec_json(&self) -> &str {
        &self.spec_json
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.n
    }

    /// `wgpu`, `cpu` or `cpu-serial`.
    #[getter]
    fn backend(&self) -> &str {
        self.backend
    }

    /// The adapter's name on wgpu, `cpu-rayon-<threads>` or `cpu-serial` on the CPU.
    #[getter]
    fn adapter(&self) -> &str {
        &self.adapter
    }

    /// Frees the batch (device buffers included); later calls raise.
    fn close(&mut self) {
        *self.env.get_mut().unwrap_or_else(|p| p.into_inner()) = None;
    }

    /// Resets every env with `seed`; obs `[N, obs_dim]`.
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let od = self.obs_dim;
        let obs = detached(py, self.env()?, "reset", |e| e.reset(seed))?;
        matrix(py, obs, od)
    }

    /// One agent step: (obs, reward, terminated, truncated, final_obs, episodes, new NaN
    /// entries); `final_obs` and `episodes` are None when no env ended.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f32>>,
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Option<Bound<'py, PyArray2<f32>>>,
        Option<Bound<'py, PyDict>>,
        u64,
    )> {
        let (n, od) = (self.n, self.obs_dim);
        let a = action_slice(&actions, n, self.act_dim)?;
        let (batch, nan) = detached(py, self.env()?, "step", |e| {
            let before = e.nan_actions()?;
            let batch = e.step(a)?;
            Ok((batch, e.nan_actions()? - before))
        })?;
        let (final_obs, episodes) = if batch.ended.is_empty() {
            (None, None)
        } else {
            let mut ep = Episodes::new(n);
            for end in &batch.ended {
                ep.put(
                    end.env,
                    end.episode_return,
                    end.length,
                    end.inner_steps,
                    end.metric_sum,
                    end.aux,
                    end.terminated,
                );
            }
            (
                Some(matrix(py, batch.final_obs, od)?),
                Some(ep.into_dict(py)?),
            )
        };
        Ok((
            matrix(py, batch.obs, od)?,
            f32_array(py, batch.reward),
            PyArray1::from_vec(py, batch.terminated),
            PyArray1::from_vec(py, batch.truncated),
            final_obs,
            episodes,
            nan,
        ))
    }

    /// K agent steps with the actions held, in one dispatch: (reward sums `[N]`, episodes
    /// ended `[N]`, the last episode of each env, new NaN entries).
    #[allow(clippy::type_complexity)]
    fn step_k<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
        k: u32,
    ) -> PyResult<(
        Bound<'py, PyArray1<f32>>,
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyDict>,
        u64,
    )> {
        let n = self.n;
        let a = action_slice(&actions, n, self.act_dim)?;
        let (stats, nan) = detached(py, self.env()?, "k", |e| {
            let before = e.nan_actions()?;
            let stats = e.rollout(a, k)?;
            Ok((stats, e.nan_actions()? - before))
        })?;
        let mut ep = Episodes::new(n);
        for end in stats.last_episode.iter().flatten() {
            ep.put(
                end.env,
                end.episode_return,
                end.length,
                end.inner_steps,
                end.metric_sum,
                end.aux,
                end.terminated,
            );
        }
        Ok((
            f32_array(py, stats.reward_sum),
            PyArray1::from_vec(py, stats.episodes_done),
            ep.into_dict(py)?,
            nan,
        ))
    }

    /// Every env's ξ, `[N, P]`.
    fn xi<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let p = self.num_params;
        let xi = detached(py, self.env()?, "xi", |e| e.xi())?;
        matrix(py, xi, p)
    }

    /// Overwrites ξ of the envs `indices` with `rows` (`[len(indices), P]`).
    fn set_xi(
        &mut self,
        py: Python<'_>,
        indices: PyReadonlyArray1<'_, u64>,
        rows: PyReadonlyArray2<'_, f32>,
    ) -> PyResult<()> {
        let envs: Vec<usize> = indices.as_array().iter().map(|&i| i as usize).collect();
        let p = self.num_params;
        if rows.shape() != [envs.len(), p] {
            return Err(PyValueError::new_err(format!(
                "rows: expected shape ({}, {p}) for {} indices, got {:?}",
                envs.len(),
                envs.len(),
                rows.shape()
            )));
        }
        let r = rows
            .as_slice()
            .map_err(|_| PyValueError::new_err("rows: must be C-contiguous"))?;
        detached(py, self.env()?, "set_xi", |e| e.set_xi(&envs, r))
    }

    /// Applies a parameter file (JSON text, or a TOML/JSON file) over the batch's parameter
    /// set (`replace`: over every parameter fixed at its default); envs draw from the new set
    /// at their next reset.
    #[pyo3(signature = (json=None, path=None, replace=false))]
    fn set_params(
        &mut self,
        py: Python<'_>,
        json: Option<&str>,
        path: Option<&str>,
        replace: bool,
    ) -> PyResult<()> {
        let env = self.env()?;
        let mut set = env.0.param_set().clone();
        if replace {
            let mut fresh = ParamSet::defaults(set.specs());
            fresh.resample_on_reset = set.resample_on_reset;
            set = fresh;
        }
        apply_params(&mut set, json, path)?;
        detached(py, env, "params", move |e| e.set_param_set(set))
    }

    /// The parameter set the next draws use, as the JSON of a parameter file.
    fn params_json(&mut self) -> PyResult<String> {
        let env = self.env()?;
        serde_json::to_string(env.0.param_set()).map_err(|e| PyRuntimeError::new_err(e.to_string()))
    }

    /// Measurement rows of the last dispatch, `[measure_steps, N, M]` (empty unless measuring).
    fn measurements<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let (n, m) = (self.n, self.measure_dim);
        let rows = detached(py, self.env()?, "measurements", |e| e.measurements())?;
        let s = rows.len().checked_div(n * m).unwrap_or(0);
        let a = Array3::from_shape_vec((s, n, m), rows)
            .map_err(|e| PyRuntimeError::new_err(format!("measurement shape: {e}")))?;
        Ok(PyArray3::from_owned_array(py, a))
    }

    /// Trace rows of the last dispatch, `[t, trace_envs, trace_dim]`.
    fn trace<'py>(
        &mut self,
        py: Python<'py>,
        trace_envs: usize,
    ) -> PyResult<Bound<'py, PyArray3<f32>>> {
        let d = self.trace_dim;
        let rows = detached(py, self.env()?, "trace", |e| e.trace())?;
        let t = rows.len().checked_div(trace_envs * d).unwrap_or(0);
        let a = Array3::from_shape_vec((t, trace_envs, d), rows)
            .map_err(|e| PyRuntimeError::new_err(format!("trace shape: {e}")))?;
        Ok(PyArray3::from_owned_array(py, a))
    }

    /// NaN or infinite action entries replaced by the default action so far.
    fn nan_actions(&mut self, py: Python<'_>) -> PyResult<u64> {
        detached(py, self.env()?, "nan_actions", |e| e.nan_actions())
    }

    /// Every env's state, parameters and bookkeeping as bytes (restorable on either backend).
    fn snapshot<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyBytes>> {
        let bytes = detached(py, self.env()?, "snapshot", |e| e.snapshot())?;
        Ok(PyBytes::new(py, &bytes))
    }

    fn restore(&mut self, py: Python<'_>, data: &[u8]) -> PyResult<()> {
        let data = data.to_vec();
        detached(py, self.env()?, "snapshot", move |e| e.restore(&data))
    }
}

/// The spec JSON of env `env` with its default config (what `paramix spec --env ENV --json`
/// prints).
#[pyfunction]
fn default_spec_json(env: &str) -> PyResult<String> {
    let name: EnvName = env.parse().map_err(|e| to_py("env", e))?;
    let spec = EnvConfig::default_for(name)
        .spec()
        .map_err(|e| to_py("env", e))?;
    serde_json::to_string(&spec).map_err(|e| PyRuntimeError::new_err(e.to_string()))
}

/// The envs the engine knows.
#[pyfunction]
fn env_names() -> Vec<&'static str> {
    EnvName::ALL.iter().map(|e| e.as_str()).collect()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Engine>()?;
    m.add_function(wrap_pyfunction!(default_spec_json, m)?)?;
    m.add_function(wrap_pyfunction!(env_names, m)?)?;
    m.add("__engine_version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
