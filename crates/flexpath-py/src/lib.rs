//! # flexpath-py
//!
//! The compiled half of the Python package `flexpath` (`flexpath._core`): a thin layer of
//! PyO3 classes over the flexpath crates. Nothing of the algorithms is here: kinematics, IK,
//! planning, verification, the executor, the compensators, the 1 kHz loop and the run
//! analysis are the crates' own functions; this module converts numpy arrays and keyword
//! arguments into their inputs and their results and errors into Python objects.
//!
//! - The GIL is released while planning, verifying, simulating and in `fk_batch`; planning
//!   and simulation run on a worker thread while the calling thread checks for signals, so
//!   Ctrl-C interrupts them (planning stops at the next sampling point, a simulation stops
//!   along the path as `flexpath run` does on Ctrl-C) and raises `KeyboardInterrupt`.
//! - Every error of the crates becomes `flexpath.FlexpathError` (a `ValueError`) with the
//!   message the command-line tool prints; files that cannot be read raise `OSError`.

mod arrays;
mod kin;
mod planning;
mod run;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::Duration;

use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;

pyo3::create_exception!(
    _core,
    FlexpathError,
    pyo3::exceptions::PyValueError,
    "An input flexpath cannot use, or a result it cannot give (the message says which and where)."
);

/// A flexpath error with the message the command-line tool prints.
pub(crate) fn error(message: impl std::fmt::Display) -> PyErr {
    FlexpathError::new_err(message.to_string())
}

/// `OSError` for a file that cannot be read or written.
pub(crate) fn os_error(what: &str, path: &str, e: &std::io::Error) -> PyErr {
    pyo3::exceptions::PyOSError::new_err(format!("cannot {what} {path}: {e}"))
}

/// How often the calling thread looks for a signal while a worker runs.
const SIGNAL_POLL: Duration = Duration::from_millis(50);

/// Runs `work` on a worker thread with the GIL released, while this thread checks for
/// signals: a signal (Ctrl-C) raises `stop` and its exception is raised once the worker has
/// returned (the worker is expected to end soon after `stop` is raised).
pub(crate) fn interruptible<T, F>(py: Python<'_>, work: F) -> PyResult<T>
where
    T: Send,
    F: FnOnce(&AtomicBool) -> T + Send,
{
    let stop = AtomicBool::new(false);
    let mut signal: Option<PyErr> = None;
    let out = py.detach(|| {
        std::thread::scope(|s| {
            let (tx, rx) = mpsc::channel::<()>();
            let stop = &stop;
            let worker = s.spawn(move || {
                let out = work(stop);
                let _ = tx.send(());
                out
            });
            // Until the worker has sent (or ended without sending: it panicked).
            while let Err(mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(SIGNAL_POLL) {
                if signal.is_none() {
                    if let Err(e) = Python::attach(|py| py.check_signals()) {
                        signal = Some(e);
                        stop.store(true, Ordering::Relaxed);
                    }
                }
            }
            worker.join()
        })
    });
    if let Some(e) = signal {
        return Err(e);
    }
    out.map_err(|_| PyRuntimeError::new_err("flexpath worker thread panicked (please report)"))
}

/// Python's `json.loads` of a value serialized by serde (summaries and reports as dicts).
pub(crate) fn to_python<'py>(
    py: Python<'py>,
    value: &impl serde::Serialize,
) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(value).map_err(error)?;
    py.import("json")?.call_method1("loads", (text,))
}

/// The compiled module `flexpath._core` (use it through the package `flexpath`).
#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("FlexpathError", m.py().get_type::<FlexpathError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add(
        "BUILTIN_ROBOTS",
        flexpath_core::RobotModel::BUILTIN_NAMES.to_vec(),
    )?;
    m.add_class::<kin::Robot>()?;
    m.add_class::<kin::IkSolution>()?;
    m.add_class::<planning::Path>()?;
    m.add_class::<planning::Plan>()?;
    m.add_class::<run::Run>()?;
    m.add_class::<run::Executor>()?;
    m.add_class::<run::Command>()?;
    m.add_function(wrap_pyfunction!(planning::plan, m)?)?;
    m.add_function(wrap_pyfunction!(planning::load_plan, m)?)?;
    m.add_function(wrap_pyfunction!(planning::open_plan, m)?)?;
    m.add_function(wrap_pyfunction!(planning::verify_file, m)?)?;
    m.add_function(wrap_pyfunction!(run::simulate, m)?)?;
    Ok(())
}
