//! Bindings for `pg_core::sampling` (issue 6): farthest-point sampling,
//! ball-query grouping, 3-NN interpolation and nearest-neighbour label
//! mapping for the PointNet++ handle segmenter.
//!
//! Numpy contract: points `(N, 3)` float32 (zero-copy) or float64
//! (converted). Indices come back as int64, the dtype ONNX `Gather` takes,
//! so they feed the graph without a copy; weights as float32.

use crate::arrays;
use crate::errors::invalid;
use crate::run;
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::prelude::*;

/// `(indices (Q, 3) int64, weights (Q, 3) float32)` of `three_nn`.
type NeighboursOut<'py> = (Bound<'py, PyArray2<i64>>, Bound<'py, PyArray2<f32>>);

fn to_i64(v: Vec<u32>) -> Vec<i64> {
    v.into_iter().map(i64::from).collect()
}

/// Farthest-point sampling: indices (M,) int64 of `m` points of `points`
/// (N, 3), the first being `start_index`, each next one the farthest from
/// those chosen so far (ties to the lower index). O(N·M).
#[pyfunction]
#[pyo3(signature = (points, m, *, start_index=0))]
fn farthest_point_sampling<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    m: usize,
    start_index: usize,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let idx = run(py, || {
        pg_core::sampling::farthest_point_sampling(pts, m, start_index)
    })?;
    Ok(PyArray1::from_vec(py, to_i64(idx)))
}

/// Ball query: (Q, k) int64 indices into `points` (N, 3) for each of
/// `queries` (Q, 3): the lowest `k` indices of points strictly within
/// `radius_m`, ascending, padded by repeating the first; a query with no
/// point in range gets its nearest point.
#[pyfunction]
fn ball_query<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    queries: &Bound<'py, PyAny>,
    radius_m: f64,
    k: usize,
) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let p = arrays::points(points, "points")?;
    let q = arrays::points(queries, "queries")?;
    let (pts, qs) = (p.as_slice("points")?, q.as_slice("queries")?);
    if k == 0 {
        return Err(invalid("k", "must be >= 1"));
    }
    let n_q = qs.len();
    let idx = run(py, || pg_core::sampling::ball_query(pts, qs, radius_m, k))?;
    PyArray1::from_vec(py, to_i64(idx)).reshape([n_q, k])
}

/// Three nearest `known` (K, 3) points of each of `queries` (Q, 3) and
/// their normalised inverse-distance weights. Returns `(indices (Q, 3)
/// int64, weights (Q, 3) float32)`.
#[pyfunction]
fn three_nn<'py>(
    py: Python<'py>,
    known: &Bound<'py, PyAny>,
    queries: &Bound<'py, PyAny>,
) -> PyResult<NeighboursOut<'py>> {
    let k = arrays::points(known, "known")?;
    let q = arrays::points(queries, "queries")?;
    let (kn, qs) = (k.as_slice("known")?, q.as_slice("queries")?);
    let n_q = qs.len();
    let (idx, w) = run(py, || pg_core::sampling::three_nn(kn, qs))?;
    Ok((
        PyArray1::from_vec(py, to_i64(idx)).reshape([n_q, 3])?,
        PyArray1::from_vec(py, w).reshape([n_q, 3])?,
    ))
}

/// Index (Q,) int64 of the nearest `known` (K, 3) point of each of
/// `queries` (Q, 3); exact, ties to the lower index.
#[pyfunction]
fn nearest_neighbour<'py>(
    py: Python<'py>,
    known: &Bound<'py, PyAny>,
    queries: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let k = arrays::points(known, "known")?;
    let q = arrays::points(queries, "queries")?;
    let (kn, qs) = (k.as_slice("known")?, q.as_slice("queries")?);
    let idx = run(py, || pg_core::sampling::nearest_index(kn, qs))?;
    Ok(PyArray1::from_vec(py, to_i64(idx)))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(farthest_point_sampling, m)?)?;
    m.add_function(wrap_pyfunction!(ball_query, m)?)?;
    m.add_function(wrap_pyfunction!(three_nn, m)?)?;
    m.add_function(wrap_pyfunction!(nearest_neighbour, m)?)?;
    Ok(())
}
