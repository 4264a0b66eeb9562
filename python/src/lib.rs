//! `tenon._tenon`: the extension module behind the `tenon` Python package. It holds tenon's
//! simulated peg-in-hole task, one environment (`Env`) or a vector of them stepped on Rust
//! threads (`VecEnv`), and hands observations to Python as packed bytes (the package's
//! Gymnasium classes turn them into numpy arrays without a copy per value).
//!
//! Settings arrive as one JSON object (the package writes it from keyword arguments) and are
//! read by [`tenon_task::settings::TaskSettings`]: a bad key or value is a `ValueError` before
//! any environment exists. Stepping releases the GIL, so other Python threads run meanwhile
//! and a vector's environments step in parallel.

use std::sync::Mutex;

use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use tenon_core::Action;
use tenon_core::image::ROI_SIZE as IMAGE_SIDE;
use tenon_task::settings::TaskSettings;
use tenon_task::{Level, Observation, PegInHoleEnv, SimCell, StepResult, TaskError};

/// The wrench values an observation carries: the paper's five (`Fx Fy Fz Mx My`), or six with
/// `Mz`.
fn wrench_len(with_mz: bool) -> usize {
    if with_mz { 6 } else { 5 }
}

fn settings_from_json(json: &str) -> PyResult<TaskSettings> {
    let value: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| PyValueError::new_err(format!("tenon settings: {e}")))?;
    let table = toml::Table::try_from(value).map_err(|e| {
        PyValueError::new_err(format!(
            "tenon settings: {e} (give a dict of numbers, strings, booleans, lists and dicts)"
        ))
    })?;
    TaskSettings::from_table(&table).map_err(value_error)
}

/// A task error as Python's `ValueError`, its causes on one line, each said once.
fn value_error(e: TaskError) -> PyErr {
    PyValueError::new_err(tenon_core::error::chain(&e))
}

/// A task error as Python's `RuntimeError`, its causes on one line, each said once.
fn runtime_error(e: TaskError) -> PyErr {
    PyRuntimeError::new_err(tenon_core::error::chain(&e))
}

fn action(index: usize) -> PyResult<Action> {
    Action::new(index).map_err(|e| PyValueError::new_err(e.to_string()))
}

fn level_name(level: Level) -> &'static str {
    match level {
        Level::Safe => "safe",
        Level::Warning => "warning",
        Level::Dangerous => "dangerous",
    }
}

/// Appends an observation to packed buffers: the image's bytes (zeros for a cell without a
/// camera), the pose and the wrench as little-endian f32.
fn pack(obs: &Observation, with_mz: bool, out: &mut Packed) {
    match &obs.image {
        Some(px) => out.images.extend_from_slice(px),
        None => out
            .images
            .extend(std::iter::repeat_n(0, IMAGE_SIDE * IMAGE_SIDE)),
    }
    for v in obs.pose {
        out.poses.extend_from_slice(&(v as f32).to_le_bytes());
    }
    for v in &obs.wrench[..wrench_len(with_mz)] {
        out.wrenches.extend_from_slice(&(*v as f32).to_le_bytes());
    }
}

/// An observation (or a vector's) as packed bytes: image, pose, wrench.
type PyObs<'py> = (
    Bound<'py, PyBytes>,
    Bound<'py, PyBytes>,
    Bound<'py, PyBytes>,
);

/// Observations packed for numpy: `images` (`n * 100 * 100` bytes), `poses` (`n * 6` f32) and
/// `wrenches` (`n * 5` or `n * 6` f32).
#[derive(Default)]
struct Packed {
    images: Vec<u8>,
    poses: Vec<u8>,
    wrenches: Vec<u8>,
}

impl Packed {
    fn into_py<'py>(self, py: Python<'py>) -> PyObs<'py> {
        (
            PyBytes::new(py, &self.images),
            PyBytes::new(py, &self.poses),
            PyBytes::new(py, &self.wrenches),
        )
    }
}

/// A step's `info`: the TCS level of its last reading, success, abort, the offset from the
/// estimated hole centre and the rest of the task's side information.
fn info_dict<'py>(py: Python<'py>, r: &StepResult) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("tcs_level", level_name(r.info.tcs_level))?;
    d.set_item("success", r.info.success)?;
    d.set_item("aborted", r.info.aborted)?;
    d.set_item("offset_mm", r.info.offset_m * 1e3)?;
    d.set_item("retreats", r.info.retreats)?;
    d.set_item("stopped", r.info.stopped)?;
    d.set_item("penalty", r.info.penalty)?;
    d.set_item("steps", r.info.steps)?;
    d.set_item("polls", r.info.polls.len())?;
    Ok(d)
}

/// The exclusive access a `&mut self` method has, without locking (a Python object may be
/// shared between threads, so the environment sits behind a mutex: the simulator is `Send`,
/// not `Sync`).
fn exclusive<T>(m: &mut Mutex<T>) -> &mut T {
    m.get_mut()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// One simulated peg-in-hole environment.
#[pyclass(module = "tenon._tenon")]
struct Env {
    inner: Mutex<PegInHoleEnv<SimCell>>,
    with_mz: bool,
}

#[pymethods]
impl Env {
    /// An environment of the settings in `settings_json`; `seed` seeds its cell (every
    /// episode is then a function of its reset seed alone).
    #[new]
    #[pyo3(signature = (settings_json, seed, with_mz = false))]
    fn new(settings_json: &str, seed: u64, with_mz: bool) -> PyResult<Self> {
        let s = settings_from_json(settings_json)?;
        let inner = PegInHoleEnv::simulated(s.env, &s.cell, seed).map_err(value_error)?;
        Ok(Self {
            inner: Mutex::new(inner),
            with_mz,
        })
    }

    /// Starts the episode of `seed`: `(image, pose, wrench)` as packed bytes.
    fn reset<'py>(&mut self, py: Python<'py>, seed: u64) -> PyResult<PyObs<'py>> {
        let env = exclusive(&mut self.inner);
        let obs = py.detach(|| env.reset(seed)).map_err(runtime_error)?;
        let mut p = Packed::default();
        pack(&obs, self.with_mz, &mut p);
        Ok(p.into_py(py))
    }

    /// One step of action index `action` (0..33): `((image, pose, wrench), reward,
    /// terminated, truncated, info)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: usize,
    ) -> PyResult<(PyObs<'py>, f64, bool, bool, Bound<'py, PyDict>)> {
        let a = self::action(action)?;
        let env = exclusive(&mut self.inner);
        let r = py.detach(|| env.step(a)).map_err(runtime_error)?;
        let mut p = Packed::default();
        pack(&r.observation, self.with_mz, &mut p);
        let info = info_dict(py, &r)?;
        Ok((p.into_py(py), r.reward, r.terminated, r.truncated, info))
    }
}

/// `num_envs` environments of one setting stepped together on Rust threads, with same-step
/// autoreset ([`tenon_task::VecEnv`]): the results do not depend on the thread count.
#[pyclass(module = "tenon._tenon")]
struct VecEnv {
    inner: Mutex<tenon_task::VecEnv<SimCell>>,
    with_mz: bool,
}

#[pymethods]
impl VecEnv {
    /// `num_envs` environments of the settings in `settings_json` on `threads` threads.
    #[new]
    #[pyo3(signature = (num_envs, settings_json, seed, threads, with_mz = false))]
    fn new(
        num_envs: usize,
        settings_json: &str,
        seed: u64,
        threads: usize,
        with_mz: bool,
    ) -> PyResult<Self> {
        let s = settings_from_json(settings_json)?;
        let inner = tenon_task::VecEnv::simulated(num_envs, &s.env, &s.cell, seed, threads)
            .map_err(value_error)?;
        Ok(Self {
            inner: Mutex::new(inner),
            with_mz,
        })
    }

    /// Starts the next episode of every environment (with `seed`, the vector starts over
    /// from it): `(images, poses, wrenches)` packed, environment after environment.
    #[pyo3(signature = (seed = None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<PyObs<'py>> {
        let env = exclusive(&mut self.inner);
        let obs = py.detach(|| env.reset(seed)).map_err(runtime_error)?;
        let mut p = Packed::default();
        for o in &obs {
            pack(o, self.with_mz, &mut p);
        }
        Ok(p.into_py(py))
    }

    /// One step of every environment: `((images, poses, wrenches), rewards, terminated,
    /// truncated, infos, finals)`. For an environment whose episode ended, the observation is
    /// the first of its next episode and `finals[i]` is `(image, pose, wrench)` of the last
    /// one (`None` for the others).
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: Vec<usize>,
    ) -> PyResult<(
        PyObs<'py>,
        Vec<f64>,
        Vec<bool>,
        Vec<bool>,
        Vec<Bound<'py, PyDict>>,
        Vec<Option<PyObs<'py>>>,
    )> {
        let actions = actions
            .into_iter()
            .map(self::action)
            .collect::<PyResult<Vec<_>>>()?;
        let env = exclusive(&mut self.inner);
        let out = py.detach(|| env.step(&actions)).map_err(runtime_error)?;
        let mut p = Packed::default();
        let (mut rewards, mut terminated, mut truncated) = (Vec::new(), Vec::new(), Vec::new());
        let mut infos = Vec::new();
        let mut finals = Vec::new();
        for (r, reset) in out.results.iter().zip(&out.reset) {
            match reset {
                Some(first) => {
                    pack(first, self.with_mz, &mut p);
                    let mut last = Packed::default();
                    pack(&r.observation, self.with_mz, &mut last);
                    finals.push(Some(last.into_py(py)));
                }
                None => {
                    pack(&r.observation, self.with_mz, &mut p);
                    finals.push(None);
                }
            }
            rewards.push(r.reward);
            terminated.push(r.terminated);
            truncated.push(r.truncated);
            infos.push(info_dict(py, r)?);
        }
        Ok((p.into_py(py), rewards, terminated, truncated, infos, finals))
    }
}

/// The Python module.
#[pymodule]
fn _tenon(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Env>()?;
    m.add_class::<VecEnv>()?;
    m.add("NUM_ACTIONS", tenon_core::action::NUM_ACTIONS)?;
    m.add("IMAGE_SIDE", IMAGE_SIDE)?;
    Ok(())
}
