//! The one place where core errors become Python exceptions.
//!
//! Hierarchy (re-exported by `pointgrasp.errors`):
//! `PointGraspError(ValueError)` > `InvalidInputError`, `DegenerateInputError`,
//! `NoModelFoundError`; `InternalError` for a caught Rust panic (a bug).

use pg_core::PgError;
use pyo3::create_exception;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

create_exception!(
    _core,
    PointGraspError,
    PyValueError,
    "Base class of every error raised by pointgrasp's core."
);
create_exception!(
    _core,
    InvalidInputError,
    PointGraspError,
    "An argument has the wrong shape, dtype, or value."
);
create_exception!(
    _core,
    DegenerateInputError,
    PointGraspError,
    "Too few points, or points that define no geometry."
);
create_exception!(
    _core,
    NoModelFoundError,
    PointGraspError,
    "A model search (plane, shape fit) found nothing acceptable."
);
create_exception!(
    _core,
    InternalError,
    PointGraspError,
    "A bug in pointgrasp's core; please report it."
);

/// Convert a core error into the matching Python exception.
pub fn to_py(err: PgError) -> PyErr {
    let msg = err.to_string();
    match err {
        PgError::InvalidArgument { .. } | PgError::Shape { .. } => InvalidInputError::new_err(msg),
        PgError::TooFewPoints { .. } | PgError::Degenerate { .. } => {
            DegenerateInputError::new_err(msg)
        }
        PgError::NotFound { .. } => NoModelFoundError::new_err(msg),
        // Only `run_interruptible` sets a cancel flag, and it raises the
        // signal's own exception instead; this is the fallback.
        PgError::Cancelled { .. } => PointGraspError::new_err(msg),
        PgError::OutOfMemory { .. } => pyo3::exceptions::PyMemoryError::new_err(msg),
    }
}

/// An input-validation error raised in the binding layer itself.
pub fn invalid(arg: &str, msg: impl std::fmt::Display) -> PyErr {
    InvalidInputError::new_err(format!("invalid argument `{arg}`: {msg}"))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add("PointGraspError", py.get_type::<PointGraspError>())?;
    m.add("InvalidInputError", py.get_type::<InvalidInputError>())?;
    m.add(
        "DegenerateInputError",
        py.get_type::<DegenerateInputError>(),
    )?;
    m.add("NoModelFoundError", py.get_type::<NoModelFoundError>())?;
    m.add("InternalError", py.get_type::<InternalError>())?;
    Ok(())
}
