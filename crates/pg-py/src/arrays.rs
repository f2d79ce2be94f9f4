//! The numpy contract: how arrays come in and go out.
//!
//! - Points: `(N, 3)` float32, C-contiguous → borrowed zero-copy as
//!   `&[[f32; 3]]`; non-contiguous float32 raises `InvalidInputError` (the
//!   caller decides whether to pay for `np.ascontiguousarray`). float64
//!   `(N, 3)` of any layout is converted (one copy, which a dtype change needs
//!   anyway; the core stores f32). Any other dtype, ndim or shape raises
//!   `InvalidInputError` naming the argument.
//! - Outputs are freshly allocated numpy arrays that take ownership of the
//!   core's `Vec`s (no copy).

use crate::errors::invalid;
use numpy::{
    PyArray1, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pg_core::Point3;
use pyo3::prelude::*;

/// A borrowed or converted `(N, 3)` point array.
pub enum Points<'py> {
    Borrowed(PyReadonlyArray2<'py, f32>),
    Converted(Vec<Point3>),
}

impl Points<'_> {
    pub fn as_slice(&self, name: &'static str) -> PyResult<&[Point3]> {
        match self {
            Self::Borrowed(a) => {
                let flat = a.as_slice().map_err(|_| {
                    invalid(
                        name,
                        "array must be C-contiguous (use np.ascontiguousarray)",
                    )
                })?;
                pg_core::as_points(flat, name).map_err(crate::errors::to_py)
            }
            Self::Converted(v) => Ok(v),
        }
    }
}

fn describe(arr: &Bound<'_, PyUntypedArray>) -> String {
    format!("array of dtype {} and shape {:?}", arr.dtype(), arr.shape())
}

fn untyped<'a, 'py>(
    obj: &'a Bound<'py, PyAny>,
    name: &str,
) -> PyResult<&'a Bound<'py, PyUntypedArray>> {
    obj.cast::<PyUntypedArray>().map_err(|_| {
        invalid(
            name,
            format!(
                "expected a numpy array, got {}",
                obj.get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_default()
            ),
        )
    })
}

/// Accept `(N, 3)` float32 (zero-copy) or float64 (converted) points.
pub fn points<'py>(obj: &Bound<'py, PyAny>, name: &'static str) -> PyResult<Points<'py>> {
    let arr = untyped(obj, name)?;
    if arr.ndim() != 2 || arr.shape()[1] != 3 {
        return Err(invalid(
            name,
            format!("expected shape (N, 3), got {}", describe(arr)),
        ));
    }
    let py = obj.py();
    if arr.dtype().is_equiv_to(&numpy::dtype::<f32>(py)) {
        let a: PyReadonlyArray2<'py, f32> = obj.extract()?;
        if !a.is_c_contiguous() {
            return Err(invalid(
                name,
                "array must be C-contiguous (use np.ascontiguousarray)",
            ));
        }
        return Ok(Points::Borrowed(a));
    }
    if arr.dtype().is_equiv_to(&numpy::dtype::<f64>(py)) {
        let a: PyReadonlyArray2<'py, f64> = obj.extract()?;
        let view = a.as_array();
        let v = view
            .rows()
            .into_iter()
            .map(|r| [r[0] as f32, r[1] as f32, r[2] as f32])
            .collect();
        return Ok(Points::Converted(v));
    }
    Err(invalid(
        name,
        format!("expected float32 or float64, got {}", describe(arr)),
    ))
}

/// A C-contiguous float32 array of `D`'s dimensions, borrowed without a
/// copy (`shape` is the expected shape, for the message); any other
/// dtype, ndim or layout raises `InvalidInputError` naming the argument.
pub fn f32_array<'py, D: numpy::ndarray::Dimension>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    shape: &str,
) -> PyResult<numpy::PyReadonlyArray<'py, f32, D>> {
    let arr = untyped(obj, name)?;
    let is_f32 = arr.dtype().is_equiv_to(&numpy::dtype::<f32>(obj.py()));
    if D::NDIM != Some(arr.ndim()) || !is_f32 {
        return Err(invalid(
            name,
            format!("expected float32 of shape {shape}, got {}", describe(arr)),
        ));
    }
    if !arr.is_c_contiguous() {
        return Err(invalid(
            name,
            "array must be C-contiguous (use np.ascontiguousarray)",
        ));
    }
    obj.extract()
}

/// Accept a 1-D array of `len` floats (any float dtype) or a sequence.
pub fn vector<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; N]> {
    let v: Vec<f64> = if let Ok(a) = obj.extract::<PyReadonlyArray1<'_, f64>>() {
        a.as_array().to_vec()
    } else {
        obj.extract::<Vec<f64>>()
            .map_err(|_| invalid(name, format!("expected {N} numbers")))?
    };
    v.as_slice()
        .try_into()
        .map_err(|_| invalid(name, format!("expected {N} numbers, got {}", v.len())))
}

/// Accept a `(H, 2)` float64 (or float32) polygon.
pub fn polygon(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<[f64; 2]>> {
    let arr = untyped(obj, name)?;
    if arr.ndim() != 2 || arr.shape()[1] != 2 {
        return Err(invalid(
            name,
            format!("expected shape (H, 2), got {}", describe(arr)),
        ));
    }
    let a: PyReadonlyArray2<'_, f64> = if arr.dtype().is_equiv_to(&numpy::dtype::<f64>(obj.py())) {
        obj.extract()?
    } else if arr.dtype().is_equiv_to(&numpy::dtype::<f32>(obj.py())) {
        let f: PyReadonlyArray2<'_, f32> = obj.extract()?;
        return Ok(f
            .as_array()
            .rows()
            .into_iter()
            .map(|r| [r[0] as f64, r[1] as f64])
            .collect());
    } else {
        return Err(invalid(
            name,
            format!("expected float64 or float32, got {}", describe(arr)),
        ));
    };
    Ok(a.as_array()
        .rows()
        .into_iter()
        .map(|r| [r[0], r[1]])
        .collect())
}

/// A 1-D index array: borrowed when it is a contiguous uint32 array (what
/// `segment_plane` returns; a plane's inliers are most of a cloud), else
/// converted.
pub enum Indices<'py> {
    Borrowed(PyReadonlyArray1<'py, u32>),
    Converted(Vec<u32>),
}

impl Indices<'_> {
    pub fn as_slice(&self, name: &str) -> PyResult<&[u32]> {
        match self {
            // Contiguous by construction (see `indices`).
            Self::Borrowed(a) => a
                .as_slice()
                .map_err(|_| invalid(name, "array must be contiguous")),
            Self::Converted(v) => Ok(v),
        }
    }
}

/// Accept a 1-D uint32 index array (or any integer sequence).
pub fn indices<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Indices<'py>> {
    if let Ok(a) = obj.extract::<PyReadonlyArray1<'py, u32>>() {
        if a.as_slice().is_ok() {
            return Ok(Indices::Borrowed(a));
        }
        return Ok(Indices::Converted(a.as_array().to_vec()));
    }
    if let Ok(a) = obj.extract::<PyReadonlyArray1<'_, i64>>() {
        return a
            .as_array()
            .iter()
            .map(|&i| {
                u32::try_from(i).map_err(|_| invalid(name, format!("index {i} out of range")))
            })
            .collect::<PyResult<Vec<u32>>>()
            .map(Indices::Converted);
    }
    obj.extract::<Vec<u32>>()
        .map(Indices::Converted)
        .map_err(|_| invalid(name, "expected a 1-D array of non-negative integer indices"))
}

/// A borrowed 1-D int32 label array (DBSCAN's output).
pub struct Labels<'py>(PyReadonlyArray1<'py, i32>);

impl Labels<'_> {
    pub fn as_slice(&self, name: &str) -> PyResult<&[i32]> {
        self.0
            .as_slice()
            .map_err(|_| invalid(name, "array must be contiguous"))
    }
}

/// Accept a 1-D int32 label array, borrowed (`as_slice` then checks that it
/// is contiguous).
pub fn labels<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Labels<'py>> {
    obj.extract()
        .map(Labels)
        .map_err(|_| invalid(name, "expected a 1-D int32 array (DBSCAN labels)"))
}

pub fn points_out<'py>(py: Python<'py>, pts: Vec<Point3>) -> PyResult<Bound<'py, PyArray2<f32>>> {
    let n = pts.len();
    let flat: Vec<f32> = pts.into_flattened();
    PyArray1::from_vec(py, flat).reshape([n, 3])
}

pub fn rows_out<'py, const N: usize>(
    py: Python<'py>,
    rows: Vec<[f64; N]>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let n = rows.len();
    PyArray1::from_vec(py, rows.into_flattened()).reshape([n, N])
}

pub fn mat3_out<'py>(py: Python<'py>, m: [[f64; 3]; 3]) -> PyResult<Bound<'py, PyArray2<f64>>> {
    rows_out(py, m.to_vec())
}
