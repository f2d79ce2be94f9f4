//! The numpy contract: how arrays come in and go out.
//!
//! - Points: `(N, 3)` float32, C-contiguous → borrowed zero-copy as
//!   `&[[f32; 3]]`; non-contiguous float32 raises `InvalidInputError` (the
//!   caller decides whether to pay for `np.ascontiguousarray`). float64
//!   `(N, 3)` of any layout is converted (one copy, which a dtype change needs
//!   anyway; the core stores f32); a finite float64 beyond float32's range
//!   raises `InvalidInputError` (it would become an infinity). Any other
//!   dtype, ndim or shape raises `InvalidInputError` naming the argument.
//! - Unaligned arrays (e.g. `np.frombuffer(buf, offset=1)`), which numpy
//!   allows and Rust slices do not, are copied once into an aligned buffer
//!   (numpy's `copy()`): only such input pays for it; aligned input keeps the
//!   zero-copy path.
//! - `numpy.ma.MaskedArray` input raises `InvalidInputError`: the core would
//!   read the data under the mask as if it were valid, and which value a
//!   masked entry should take is the caller's decision (`.filled(...)`,
//!   `.compressed()`, or indexing with `~a.mask`).
//! - Every copy this layer makes of an input (a dtype conversion) is
//!   reserved fallibly: an allocation that fails raises `MemoryError` naming
//!   the argument and the size, instead of aborting the interpreter.
//! - Outputs are freshly allocated numpy arrays that take ownership of the
//!   core's `Vec`s (no copy).

use crate::errors::invalid;
use numpy::{
    PyArray1, PyArray2, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pg_core::Point3;
use pyo3::exceptions::PyMemoryError;
use pyo3::prelude::*;
use pyo3::sync::PyOnceLock;
use pyo3::types::PyType;

/// The message for an array that `as_slice` refuses: it needs the data
/// C-contiguous and aligned (`np.ascontiguousarray` returns an unaligned
/// array unchanged, so it is not the advice).
pub const NOT_CONTIGUOUS: &str =
    "array must be C-contiguous and aligned (use np.ascontiguousarray(x), or x.copy())";

/// An empty `Vec` with room for `len` elements, or Python's `MemoryError`
/// naming `name`, the size and `what` the buffer is (a failed
/// infallible reservation aborts the process instead).
pub fn try_vec<T>(len: usize, name: &str, what: &str) -> PyResult<Vec<T>> {
    let mut v = Vec::new();
    v.try_reserve_exact(len).map_err(|_| {
        let bytes = len.saturating_mul(std::mem::size_of::<T>());
        PyMemoryError::new_err(format!(
            "cannot allocate {bytes} bytes ({:.2} GiB) for {what} of `{name}` ({len} elements)",
            bytes as f64 / f64::from(1u32 << 30)
        ))
    })?;
    Ok(v)
}

/// `numpy.ma.MaskedArray`, imported once.
static MASKED_ARRAY: PyOnceLock<Py<PyType>> = PyOnceLock::new();

/// Refuse a masked array (see the module doc). Plain `ndarray`s, the common
/// case, are told apart by their exact type without touching `numpy.ma`.
pub fn reject_masked(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<()> {
    let py = obj.py();
    // SAFETY: a type check on a valid object pointer; numpy's C API is
    // initialised by rust-numpy on first use.
    if unsafe { numpy::npyffi::PyArray_CheckExact(py, obj.as_ptr()) } != 0 {
        return Ok(());
    }
    if obj.cast::<PyUntypedArray>().is_err() {
        // Not an ndarray subclass: a list, a tuple, a number.
        return Ok(());
    }
    let masked = MASKED_ARRAY.import(py, "numpy.ma", "MaskedArray")?;
    if obj.is_instance(masked)? {
        return Err(invalid(
            name,
            "numpy masked arrays are not supported (the data under the mask would be used \
             as valid): pass x.filled(value) or the unmasked entries only \
             (x.compressed(), or x.data[~x.mask] row-wise)",
        ));
    }
    Ok(())
}

/// `obj` itself, or when it is an unaligned numpy array, an aligned copy
/// (numpy's `copy()`; numpy raises `MemoryError` if that fails).
pub fn aligned<'py>(obj: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    match obj.cast::<PyUntypedArray>() {
        Ok(arr) if !arr.is_aligned() => obj.call_method0("copy"),
        _ => Ok(obj.clone()),
    }
}

/// A borrowed or converted `(N, 3)` point array.
pub enum Points<'py> {
    Borrowed(PyReadonlyArray2<'py, f32>),
    Converted(Vec<Point3>),
}

impl Points<'_> {
    pub fn as_slice(&self, name: &'static str) -> PyResult<&[Point3]> {
        match self {
            Self::Borrowed(a) => {
                let flat = a.as_slice().map_err(|_| invalid(name, NOT_CONTIGUOUS))?;
                pg_core::as_points(flat, name).map_err(crate::errors::to_py)
            }
            Self::Converted(v) => Ok(v),
        }
    }
}

fn describe(arr: &Bound<'_, PyUntypedArray>) -> String {
    format!("array of dtype {} and shape {:?}", arr.dtype(), arr.shape())
}

/// `obj` as a numpy array (not a masked one), or an error naming `name`.
fn untyped<'a, 'py>(
    obj: &'a Bound<'py, PyAny>,
    name: &str,
) -> PyResult<&'a Bound<'py, PyUntypedArray>> {
    let arr = obj.cast::<PyUntypedArray>().map_err(|_| {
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
    })?;
    reject_masked(obj, name)?;
    Ok(arr)
}

/// float64 points to the core's float32, in a fallibly reserved buffer; a
/// finite coordinate beyond float32's range is an error (it would become
/// an infinity, and then be reported as one the caller never passed).
fn convert_points(
    view: numpy::ndarray::ArrayView2<'_, f64>,
    name: &'static str,
) -> PyResult<Vec<Point3>> {
    let mut v: Vec<Point3> = try_vec(view.nrows(), name, "the float32 copy")?;
    for (i, r) in view.rows().into_iter().enumerate() {
        let p = [r[0] as f32, r[1] as f32, r[2] as f32];
        if let Some(k) = (0..3).find(|&k| r[k].is_finite() && !p[k].is_finite()) {
            return Err(invalid(
                name,
                format!(
                    "point {i} coordinate {k} is {:e}, which overflows float32 (largest {:e}); \
                     the core computes in float32",
                    r[k],
                    f32::MAX
                ),
            ));
        }
        v.push(p);
    }
    Ok(v)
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
        if !arr.is_c_contiguous() {
            return Err(invalid(
                name,
                "array must be C-contiguous (use np.ascontiguousarray)",
            ));
        }
        let a: PyReadonlyArray2<'py, f32> = aligned(obj)?.extract()?;
        return Ok(Points::Borrowed(a));
    }
    if arr.dtype().is_equiv_to(&numpy::dtype::<f64>(py)) {
        let a: PyReadonlyArray2<'py, f64> = aligned(obj)?.extract()?;
        return Ok(Points::Converted(convert_points(a.as_array(), name)?));
    }
    Err(invalid(
        name,
        format!("expected float32 or float64, got {}", describe(arr)),
    ))
}

/// A C-contiguous float32 array of `D`'s dimensions, borrowed without a
/// copy (`shape` is the expected shape, for the message); any other
/// dtype, ndim or layout raises `InvalidInputError` naming the argument.
/// An unaligned one is copied (see the module doc).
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
    aligned(obj)?.extract()
}

/// Accept a 1-D array of `len` floats (any float dtype) or a sequence.
pub fn vector<const N: usize>(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<[f64; N]> {
    reject_masked(obj, name)?;
    let obj = &aligned(obj)?;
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
    let py = obj.py();
    let obj = &aligned(obj)?;
    let mut out = try_vec(arr.shape()[0], name, "the copy")?;
    if arr.dtype().is_equiv_to(&numpy::dtype::<f64>(py)) {
        let a: PyReadonlyArray2<'_, f64> = obj.extract()?;
        out.extend(a.as_array().rows().into_iter().map(|r| [r[0], r[1]]));
    } else if arr.dtype().is_equiv_to(&numpy::dtype::<f32>(py)) {
        let a: PyReadonlyArray2<'_, f32> = obj.extract()?;
        out.extend(
            a.as_array()
                .rows()
                .into_iter()
                .map(|r| [f64::from(r[0]), f64::from(r[1])]),
        );
    } else {
        return Err(invalid(
            name,
            format!("expected float64 or float32, got {}", describe(arr)),
        ));
    }
    Ok(out)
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
            // Contiguous and aligned by construction (see `indices`).
            Self::Borrowed(a) => a.as_slice().map_err(|_| invalid(name, NOT_CONTIGUOUS)),
            Self::Converted(v) => Ok(v),
        }
    }
}

/// Integers of a 1-D array view into u32 indices (fallibly reserved;
/// out-of-range values are errors naming `name`).
fn indices_from<T>(view: numpy::ndarray::ArrayView1<'_, T>, name: &str) -> PyResult<Vec<u32>>
where
    T: Copy + std::fmt::Display,
    u32: TryFrom<T>,
{
    let mut v = try_vec(view.len(), name, "the uint32 copy")?;
    for &i in view.iter() {
        v.push(u32::try_from(i).map_err(|_| invalid(name, format!("index {i} out of range")))?);
    }
    Ok(v)
}

/// Accept a 1-D uint32 index array, any other 1-D integer array
/// (converted), or a sequence of integers.
pub fn indices<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Indices<'py>> {
    reject_masked(obj, name)?;
    let obj = &aligned(obj)?;
    if let Ok(a) = obj.extract::<PyReadonlyArray1<'py, u32>>() {
        if a.as_slice().is_ok() {
            return Ok(Indices::Borrowed(a));
        }
        return indices_from(a.as_array(), name).map(Indices::Converted);
    }
    if let Ok(a) = obj.extract::<PyReadonlyArray1<'_, i64>>() {
        return indices_from(a.as_array(), name).map(Indices::Converted);
    }
    if let Ok(arr) = obj.cast::<PyUntypedArray>() {
        // Other integer dtypes (widths, byte orders): widened by numpy,
        // which raises MemoryError itself if it cannot.
        let kind = arr.dtype().kind();
        if arr.ndim() == 1 && (kind == b'i' || kind == b'u') {
            let wide = if kind == b'u' { "uint64" } else { "int64" };
            let w = obj.call_method1("astype", (wide,))?;
            if let Ok(a) = w.extract::<PyReadonlyArray1<'_, i64>>() {
                return indices_from(a.as_array(), name).map(Indices::Converted);
            }
            if let Ok(a) = w.extract::<PyReadonlyArray1<'_, u64>>() {
                return indices_from(a.as_array(), name).map(Indices::Converted);
            }
        }
    }
    obj.extract::<Vec<u32>>()
        .map(Indices::Converted)
        .map_err(|_| invalid(name, "expected a 1-D array of non-negative integer indices"))
}

/// A borrowed 1-D int32 label array (DBSCAN's output).
pub struct Labels<'py>(PyReadonlyArray1<'py, i32>);

impl Labels<'_> {
    pub fn as_slice(&self, name: &str) -> PyResult<&[i32]> {
        self.0.as_slice().map_err(|_| invalid(name, NOT_CONTIGUOUS))
    }
}

/// Accept a 1-D int32 label array, borrowed (`as_slice` then checks that it
/// is contiguous); an unaligned one is copied.
pub fn labels<'py>(obj: &Bound<'py, PyAny>, name: &str) -> PyResult<Labels<'py>> {
    reject_masked(obj, name)?;
    aligned(obj)?
        .extract()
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
