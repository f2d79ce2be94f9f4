//! Bindings for `pg_core::sampling` (issue 6): farthest-point sampling,
//! ball-query grouping, 3-NN interpolation and nearest-neighbour label
//! mapping for the PointNet++ handle segmenter.
//!
//! Numpy contract: points `(N, 3)` float32 (zero-copy) or float64
//! (converted). Indices come back as int64, the dtype ONNX `Gather` takes,
//! so they feed the graph without a copy; weights as float32.

use crate::arrays;
use crate::errors::invalid;
use crate::{count, int_arg, run};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// `(indices (Q, 3) int64, weights (Q, 3) float32)` of `three_nn`.
type NeighboursOut<'py> = (Bound<'py, PyArray2<i64>>, Bound<'py, PyArray2<f32>>);

/// Core indices as int64 (ONNX's dtype), in a fallibly reserved buffer
/// (`name`: the output, for a `MemoryError`).
fn to_i64(v: Vec<u32>, name: &str) -> PyResult<Vec<i64>> {
    let mut out = arrays::try_vec(v.len(), name, "the int64 copy")?;
    out.extend(v.into_iter().map(i64::from));
    Ok(out)
}

/// `radius` finite and > 0, or an error naming `name` (the caller's name
/// for it; the core's would be `radius`).
fn check_radius(radius: f64, name: &str) -> PyResult<()> {
    if radius.is_finite() && radius > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            name,
            format!("must be finite and > 0 (metres), got {radius}"),
        ))
    }
}

/// Farthest-point sampling: indices (M,) int64 of `m` points of `points`
/// (N, 3), the first being `start_index`, each next one the farthest from
/// those chosen so far (ties to the lower index). O(N·M).
#[pyfunction]
#[pyo3(signature = (points, m, *, start_index=0))]
fn farthest_point_sampling<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = int_arg)] m: i128,
    #[pyo3(from_py_with = int_arg)] start_index: i128,
) -> PyResult<Bound<'py, PyArray1<i64>>> {
    let (m, start_index) = (count(m, "m")?, count(start_index, "start_index")?);
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let idx = run(py, || {
        pg_core::sampling::farthest_point_sampling(pts, m, start_index)
    })?;
    Ok(PyArray1::from_vec(py, to_i64(idx, "indices")?))
}

/// Ball query: (Q, k) int64 indices into `points` (N, 3) for each of
/// `queries` (Q, 3): the lowest `k` indices of points strictly within
/// `radius_m`, ascending, padded by repeating the first; a query with no
/// point in range gets its nearest point. `k` is at most 65536, and
/// `Q * k` at most 2^28.
#[pyfunction]
fn ball_query<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    queries: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = crate::float_arg)] radius_m: f64,
    #[pyo3(from_py_with = int_arg)] k: i128,
) -> PyResult<Bound<'py, PyArray2<i64>>> {
    let k: usize = count(k, "k")?;
    let p = arrays::points(points, "points")?;
    let q = arrays::points(queries, "queries")?;
    let (pts, qs) = (p.as_slice("points")?, q.as_slice("queries")?);
    if k == 0 {
        return Err(invalid("k", "must be >= 1"));
    }
    check_radius(radius_m, "radius_m")?;
    let n_q = qs.len();
    let idx = run(py, || pg_core::sampling::ball_query(pts, qs, radius_m, k))?;
    PyArray1::from_vec(py, to_i64(idx, "groups")?).reshape([n_q, k])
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
        PyArray1::from_vec(py, to_i64(idx, "indices")?).reshape([n_q, 3])?,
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
    Ok(PyArray1::from_vec(py, to_i64(idx, "indices")?))
}

/// All PointNet++ indices for a batch of objects in one call: `points`
/// (B, N, 3) float32 (C-contiguous), `levels` a sequence of
/// `(m, radius, k)`. Returns a dict of int64 / float32 arrays named as the
/// ONNX graph inputs: `sa{l}_centers` (B, m), `sa{l}_groups` (B, m, k),
/// `fp{l}_index` / `fp{l}_weight` (B, n_{l-1}, 3), l = 1..L. Parallel over
/// objects; identical to the separate functions.
#[pyfunction]
fn pointnet_indices<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    levels: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyDict>> {
    let points = arrays::f32_array::<numpy::Ix3>(points, "points", "(B, N, 3)")?;
    let shape = points.shape().to_vec();
    if shape[2] != 3 {
        return Err(invalid(
            "points",
            format!("expected shape (B, N, 3), got {shape:?}"),
        ));
    }
    let flat = points
        .as_slice()
        .map_err(|_| invalid("points", arrays::NOT_CONTIGUOUS))?;
    let all = pg_core::as_points(flat, "points").map_err(crate::errors::to_py)?;
    let (b, n) = (shape[0], shape[1]);
    let objects: Vec<&[pg_core::Point3]> = (0..b).map(|i| &all[i * n..(i + 1) * n]).collect();
    let lv = level_list(levels)?;
    let out = run(py, || pg_core::sampling::pointnet_indices(&objects, &lv))?;
    let d = PyDict::new(py);
    let mut sizes = vec![n];
    sizes.extend(lv.iter().map(|l| l.m));
    // Each output gathered over objects into one fallibly reserved buffer.
    fn gather<T: Copy, U: From<T>>(parts: Vec<&[T]>, name: &str) -> PyResult<Vec<U>> {
        let len = parts.iter().map(|p| p.len()).sum();
        let mut v = arrays::try_vec(len, name, "the batch")?;
        for p in parts {
            v.extend(p.iter().map(|&x| U::from(x)));
        }
        Ok(v)
    }
    for (l, level) in lv.iter().enumerate() {
        let centers: Vec<i64> = gather(
            out.iter().map(|o| &o.centers[l][..]).collect(),
            "sa_centers",
        )?;
        let groups: Vec<i64> = gather(out.iter().map(|o| &o.groups[l][..]).collect(), "sa_groups")?;
        let fp_index: Vec<i64> =
            gather(out.iter().map(|o| &o.fp_index[l][..]).collect(), "fp_index")?;
        let fp_weight: Vec<f32> = gather(
            out.iter().map(|o| &o.fp_weight[l][..]).collect(),
            "fp_weight",
        )?;
        d.set_item(
            format!("sa{}_centers", l + 1),
            PyArray1::from_vec(py, centers).reshape([b, level.m])?,
        )?;
        d.set_item(
            format!("sa{}_groups", l + 1),
            PyArray1::from_vec(py, groups).reshape([b, level.m, level.k])?,
        )?;
        d.set_item(
            format!("fp{}_index", l + 1),
            PyArray1::from_vec(py, fp_index).reshape([b, sizes[l], 3])?,
        )?;
        d.set_item(
            format!("fp{}_weight", l + 1),
            PyArray1::from_vec(py, fp_weight).reshape([b, sizes[l], 3])?,
        )?;
    }
    Ok(d)
}

/// `levels`: a sequence of `(m, radius, k)` (tuples or lists).
fn level_list(levels: &Bound<'_, PyAny>) -> PyResult<Vec<pg_core::sampling::Level>> {
    let bad = |what: String| {
        invalid(
            "levels",
            format!("expected a sequence of (m, radius, k), {what}"),
        )
    };
    let items: Vec<Bound<'_, PyAny>> = levels
        .try_iter()
        .map_err(|_| {
            bad(format!(
                "got {}",
                levels
                    .get_type()
                    .name()
                    .map_or("?".into(), |n| n.to_string())
            ))
        })?
        .collect::<PyResult<_>>()?;
    items
        .iter()
        .enumerate()
        .map(|(i, item)| {
            let fields: Vec<Bound<'_, PyAny>> = item
                .try_iter()
                .and_then(|it| it.collect::<PyResult<_>>())
                .map_err(|_| bad(format!("level {i} is not a sequence")))?;
            let [m, radius, k] = fields.as_slice() else {
                return Err(bad(format!("level {i} has {} entries", fields.len())));
            };
            let radius: f64 = radius
                .extract()
                .map_err(|_| bad(format!("level {i}: radius is not a number")))?;
            // Checked here so that the message names the level: the core's
            // would name a bare `radius`, `k` or `m`.
            check_radius(radius, &format!("levels[{i}].radius"))?;
            let m: usize = count(int_arg(m)?, &format!("levels[{i}].m"))?;
            if m == 0 {
                return Err(invalid(&format!("levels[{i}].m"), "must be >= 1"));
            }
            let k: usize = count(int_arg(k)?, &format!("levels[{i}].k"))?;
            if !(1..=pg_core::sampling::MAX_GROUP).contains(&k) {
                return Err(invalid(
                    &format!("levels[{i}].k"),
                    format!(
                        "must be in 1..={} (points per group), got {k}",
                        pg_core::sampling::MAX_GROUP
                    ),
                ));
            }
            Ok(pg_core::sampling::Level { m, radius, k })
        })
        .collect()
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(farthest_point_sampling, m)?)?;
    m.add_function(wrap_pyfunction!(ball_query, m)?)?;
    m.add_function(wrap_pyfunction!(three_nn, m)?)?;
    m.add_function(wrap_pyfunction!(nearest_neighbour, m)?)?;
    m.add_function(wrap_pyfunction!(pointnet_indices, m)?)?;
    Ok(())
}
