//! Bindings for `pg_core::render` (owned by the synth work; see issue 3).

use pyo3::prelude::*;

pub fn register(_m: &Bound<'_, PyModule>) -> PyResult<()> {
    Ok(())
}
