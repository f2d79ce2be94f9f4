//! `pointgrasp._core`: thin PyO3 bindings over `pg-core`.
//!
//! Every function follows one shape: borrow and check the numpy inputs
//! (`arrays`), then run the core inside [`run`], which releases the GIL,
//! executes on PointGrasp's own rayon pool (sized by `set_num_threads`), and
//! turns core errors — and, defensively, any panic — into Python exceptions
//! (`errors`). Nothing here computes geometry.

mod arrays;
mod errors;
mod render;
mod sampling;

use arrays::{mat3_out, points_out, polygon, rows_out, vector};
use errors::{invalid, to_py};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::prelude::*;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};

/// mimalloc serves every Rust allocation of the extension, including the
/// buffers handed to numpy (freed by Rust when the array dies). The core
/// allocates a few megabytes per frame; glibc unmaps such blocks on free and
/// the next frame pays page faults for them (about 1.5 ms of an 8 ms chain
/// here), while mimalloc keeps them for reuse. polars' wheel does the same.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc's `mi_option_e` (v2 and v3 alike;
/// the binding crate names only some options).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Milliseconds a freed page stays committed before mimalloc returns it to
/// the kernel (default 10). A frame loop frees its buffers and asks for them
/// again 33 ms later (30 fps), so the default hands them back in between
/// and every frame pays the page faults again — 1.5 ms of the chain here.
/// A second keeps them across frames and still trims an idle process.
const PURGE_DELAY_MS: std::os::raw::c_long = 1000;

/// `obj` as `T`, or, when it is a Python int too large for `T` (pyo3's
/// `OverflowError`, which is not a `ValueError` and names no argument),
/// the bound of its sign: `[below, above]`. The argument's own check then
/// rejects the bound by name, or takes it as "no limit".
fn saturating<'py, T>(obj: &Bound<'py, PyAny>, [below, above]: [T; 2]) -> PyResult<T>
where
    T: for<'a> FromPyObject<'a, 'py, Error = PyErr>,
{
    match obj.extract::<T>() {
        Err(e) if e.is_instance_of::<pyo3::exceptions::PyOverflowError>(obj.py()) => {
            Ok(if obj.gt(0)? { above } else { below })
        }
        other => other,
    }
}

/// `None` stays `None`; anything else goes through `extract`.
fn optional<T>(
    obj: &Bound<'_, PyAny>,
    extract: fn(&Bound<'_, PyAny>) -> PyResult<T>,
) -> PyResult<Option<T>> {
    if obj.is_none() {
        Ok(None)
    } else {
        extract(obj).map(Some)
    }
}

/// An int argument of any size (`#[pyo3(from_py_with = int_arg)]`),
/// saturated to `i128`; [`count`] rejects what is out of range.
pub(crate) fn int_arg(obj: &Bound<'_, PyAny>) -> PyResult<i128> {
    saturating(obj, [i128::MIN, i128::MAX])
}

fn opt_int_arg(obj: &Bound<'_, PyAny>) -> PyResult<Option<i128>> {
    optional(obj, int_arg)
}

/// A float argument (`#[pyo3(from_py_with = float_arg)]`): an int too large
/// for a double becomes an infinity of its sign.
pub(crate) fn float_arg(obj: &Bound<'_, PyAny>) -> PyResult<f64> {
    saturating(obj, [f64::NEG_INFINITY, f64::INFINITY])
}

fn opt_float_arg(obj: &Bound<'_, PyAny>) -> PyResult<Option<f64>> {
    optional(obj, float_arg)
}

/// A non-negative integer argument in `T`'s range, or an error naming the
/// argument (Python ints are signed and unbounded).
pub(crate) fn count<T: TryFrom<i128>>(value: i128, name: &str) -> PyResult<T> {
    T::try_from(value).map_err(|_| {
        let shown = if value == i128::MAX || value == i128::MIN {
            "an int beyond 128 bits".to_string()
        } else {
            value.to_string()
        };
        invalid(
            name,
            format!("must be a non-negative integer in range, got {shown}"),
        )
    })
}

/// Clouds smaller than this are segmented on the calling thread.
const PLANE_PARALLEL_MIN_POINTS: usize = 250_000;

/// Upper bound for `set_num_threads`: four threads per core (past that more
/// threads only add contention), and never past 1024. Each thread reserves
/// tens of megabytes of address space, so an unbounded count aborted the
/// process under an address-space limit (`ulimit -v`) instead of raising.
fn max_threads() -> usize {
    (4 * default_threads()).min(1024)
}

static POOL: Mutex<Option<Arc<rayon::ThreadPool>>> = Mutex::new(None);
/// The thread count `set_num_threads` last set (0: never, the default).
/// Read by calls that start threads of their own, so that asking for the
/// count does not start the pool's workers.
static THREADS: AtomicUsize = AtomicUsize::new(0);

/// The default thread count: one per core.
fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, usize::from)
}

/// The number of threads the core uses: what `set_num_threads` set, or one
/// per core.
fn thread_count() -> usize {
    match THREADS.load(Ordering::Relaxed) {
        0 => default_threads(),
        n => n,
    }
}

fn build_pool(n: usize) -> PyResult<Arc<rayon::ThreadPool>> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|i| format!("pointgrasp-{i}"))
        .build()
        .map(Arc::new)
        .map_err(|e| errors::InternalError::new_err(format!("cannot start thread pool: {e}")))
}

fn pool() -> PyResult<Arc<rayon::ThreadPool>> {
    let mut guard = POOL
        .lock()
        .map_err(|_| errors::InternalError::new_err("thread pool lock poisoned"))?;
    if let Some(p) = guard.as_ref() {
        return Ok(p.clone());
    }
    let p = build_pool(thread_count())?;
    *guard = Some(p.clone());
    Ok(p)
}

/// Release the GIL, run `f` on the pool, map errors and panics.
///
/// With one thread, `f` runs on the calling thread: outside a rayon pool the
/// core's parallel loops run inline (pg-core's crate doc), and handing the
/// call to a pool worker would cost a wake-up and a context switch each way
/// (~70 us per call here, more than most calls compute).
fn run<T: Send>(py: Python<'_>, f: impl FnOnce() -> pg_core::Result<T> + Send) -> PyResult<T> {
    let pool = pool()?;
    let inline = pool.current_num_threads() == 1;
    run_on(py, f, (!inline).then_some(&pool))
}

/// As [`run`], always on the calling thread, whatever the pool size: for
/// core functions without parallel loops (depth, voxel, hull, prism, PCA,
/// primitive fits, object recovery, the grasp without outlier removal), and
/// DBSCAN (only its sparse-cloud fallback has one). On the pool they would
/// gain nothing, pay the hand-off (with 2 threads the pipeline's per-object
/// grasps and recovery took 30-80 % longer), and share the cores with the
/// pool's idle workers, which spin before they sleep.
fn run_serial<T: Send>(
    py: Python<'_>,
    f: impl FnOnce() -> pg_core::Result<T> + Send,
) -> PyResult<T> {
    run_on(py, f, None)
}

/// Release the GIL and run `f` on `pool` (or inline), mapping errors and
/// panics to Python exceptions.
fn run_on<T: Send>(
    py: Python<'_>,
    f: impl FnOnce() -> pg_core::Result<T> + Send,
    pool: Option<&rayon::ThreadPool>,
) -> PyResult<T> {
    let out = py.detach(|| {
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match pool {
            Some(pool) => pool.install(f),
            None => f(),
        }))
    });
    match out {
        Ok(r) => r.map_err(to_py),
        Err(payload) => Err(panic_error(payload)),
    }
}

/// The exception for a caught Rust panic (a bug in the core), with its message.
fn panic_error(payload: Box<dyn std::any::Any + Send>) -> PyErr {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    errors::InternalError::new_err(format!("internal error in pointgrasp core: {what}"))
}

/// How often [`run_interruptible`] looks for a Python signal.
const SIGNAL_POLL: std::time::Duration = std::time::Duration::from_millis(50);

/// As [`run`], for calls that can take seconds (rendering a large image):
/// `f` runs on a helper thread (on the pool with more than one thread)
/// while the calling thread waits without the GIL and, every
/// [`SIGNAL_POLL`], takes it to check for Python signals. On one (Ctrl-C)
/// it sets the flag `f` tests, waits for `f` to stop (the rows in flight)
/// and raises the signal's exception, so a long render is interruptible
/// like any Python loop. A helper thread costs tens of microseconds, far
/// below what such calls compute.
fn run_interruptible<T: Send>(
    py: Python<'_>,
    f: impl FnOnce(&AtomicBool) -> pg_core::Result<T> + Send,
) -> PyResult<T> {
    let pool = pool()?;
    let pool = (pool.current_num_threads() > 1).then_some(&*pool);
    let cancel = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let (done_tx, done_rx) = std::sync::mpsc::channel::<()>();
        let cancel = &cancel;
        let worker = std::thread::Builder::new()
            .name("pointgrasp-call".into())
            .spawn_scoped(scope, move || {
                let out = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| match pool {
                    Some(pool) => pool.install(|| f(cancel)),
                    None => f(cancel),
                }));
                // The receiver outlives this thread (same scope); a failed
                // send only means nobody waits any more.
                let _ = done_tx.send(());
                out
            })
            .map_err(|e| errors::InternalError::new_err(format!("cannot start a thread: {e}")))?;
        // In a mutex only because `detach` wants what it borrows to be Sync.
        let done_rx = Mutex::new(done_rx);
        let mut interrupted = None;
        loop {
            let waited = py.detach(|| {
                done_rx
                    .lock()
                    .map(|rx| rx.recv_timeout(SIGNAL_POLL))
                    .map_err(|_| ())
            });
            match waited {
                Ok(Err(std::sync::mpsc::RecvTimeoutError::Timeout)) => {}
                // Done, or the worker is gone (it panicked past catch_unwind).
                _ => break,
            }
            if interrupted.is_none() {
                if let Err(signal) = py.check_signals() {
                    cancel.store(true, Ordering::Relaxed);
                    interrupted = Some(signal);
                }
            }
        }
        let out = py.detach(|| worker.join());
        if let Some(signal) = interrupted {
            return Err(signal);
        }
        match out {
            Ok(Ok(r)) => r.map_err(to_py),
            Ok(Err(payload)) | Err(payload) => Err(panic_error(payload)),
        }
    })
}

/// Set the number of worker threads the core uses (>= 1). Results do not
/// depend on it; only speed does.
#[pyfunction]
fn set_num_threads(#[pyo3(from_py_with = int_arg)] n: i128) -> PyResult<()> {
    let n: usize = count(n, "n")?;
    let max = max_threads();
    if !(1..=max).contains(&n) {
        return Err(invalid(
            "n",
            format!("must be in 1..={max} (four per core), got {n}"),
        ));
    }
    let p = build_pool(n)?;
    let mut guard = POOL
        .lock()
        .map_err(|_| errors::InternalError::new_err("thread pool lock poisoned"))?;
    *guard = Some(p);
    // Under the pool's lock, so that the count and the pool agree.
    THREADS.store(n, Ordering::Relaxed);
    Ok(())
}

/// The number of worker threads the core uses.
#[pyfunction]
fn get_num_threads() -> usize {
    thread_count()
}

/// (points (N, 3) f32, one u32 index per point).
type PointsAndIndices<'py> = (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<u32>>);
type PointsAndPixelMap<'py> = (Bound<'py, PyArray2<f32>>, Option<Bound<'py, PyArray2<i32>>>);
/// (plane (4,), inliers, iterations).
type PlaneOut<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<u32>>, usize);
/// (polygon (H, 2), vertices (H, 3), vertex indices).
type HullOut<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<u32>>,
);

enum DepthBuf<'py> {
    U16(PyReadonlyArray2<'py, u16>),
    F32(PyReadonlyArray2<'py, f32>),
}

/// Borrow a (H, W) uint16 or float32 C-contiguous depth image (an
/// unaligned one is copied; a masked one is refused, see `arrays`).
fn depth_buffer<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
) -> PyResult<(DepthBuf<'py>, u32, u32)> {
    let arr = depth
        .cast::<PyUntypedArray>()
        .map_err(|_| invalid("depth", "expected a numpy array of shape (H, W)"))?;
    arrays::reject_masked(depth, "depth")?;
    if arr.ndim() != 2 {
        return Err(invalid(
            "depth",
            format!("expected shape (H, W), got shape {:?}", arr.shape()),
        ));
    }
    let (h, w) = (arr.shape()[0], arr.shape()[1]);
    if h == 0 || w == 0 {
        return Err(invalid("depth", format!("empty image: size {w}x{h}")));
    }
    if !arr.is_c_contiguous() {
        // A Fortran-ordered or transposed view is contiguous too, but not row-major.
        return Err(invalid(
            "depth",
            "array must be C-contiguous (use np.ascontiguousarray)",
        ));
    }
    let (width, height) = (
        u32::try_from(w).map_err(|_| invalid("depth", "image too wide"))?,
        u32::try_from(h).map_err(|_| invalid("depth", "image too tall"))?,
    );
    let buf = if arr.dtype().is_equiv_to(&numpy::dtype::<u16>(py)) {
        DepthBuf::U16(arrays::aligned(depth)?.extract()?)
    } else if arr.dtype().is_equiv_to(&numpy::dtype::<f32>(py)) {
        DepthBuf::F32(arrays::aligned(depth)?.extract()?)
    } else {
        return Err(invalid(
            "depth",
            format!(
                "expected uint16 (raw units) or float32 (metres), got {}",
                arr.dtype()
            ),
        ));
    };
    Ok((buf, width, height))
}

impl DepthBuf<'_> {
    fn image(&self) -> PyResult<pg_core::depth::DepthImage<'_>> {
        let not_contig = || invalid("depth", arrays::NOT_CONTIGUOUS);
        Ok(match self {
            DepthBuf::U16(a) => {
                pg_core::depth::DepthImage::U16(a.as_slice().map_err(|_| not_contig())?)
            }
            DepthBuf::F32(a) => {
                pg_core::depth::DepthImage::F32(a.as_slice().map_err(|_| not_contig())?)
            }
        })
    }
}

/// The intrinsics and options shared by the depth-image functions.
struct DepthArgs {
    width: u32,
    height: u32,
    /// fx, fy, cx, cy in pixels.
    pinhole: [f64; 4],
    depth_scale: f64,
    /// min_depth_m, max_depth_m.
    range_m: [f64; 2],
    border_px: i128,
    stride: i128,
}

impl DepthArgs {
    fn into_core(self) -> PyResult<(pg_core::depth::Intrinsics, pg_core::depth::DepthOptions)> {
        let [fx, fy, cx, cy] = self.pinhole;
        let intr = pg_core::depth::Intrinsics {
            width: self.width,
            height: self.height,
            fx,
            fy,
            cx,
            cy,
        };
        let opts = pg_core::depth::DepthOptions {
            depth_scale: self.depth_scale,
            min_depth_m: self.range_m[0],
            max_depth_m: self.range_m[1],
            border_px: count(self.border_px, "border_px")?,
            stride: count(self.stride, "stride")?,
        };
        Ok((intr, opts))
    }
}

/// Back-project a depth image (H, W) uint16 (raw units, divided by
/// `depth_scale`) or float32 (metres) into camera-frame points.
/// Returns `(points (N, 3) float32, pixels (N,) uint32)` where
/// `pixels = v * W + u`.
#[pyfunction]
#[pyo3(signature = (depth, fx, fy, cx, cy, *, depth_scale=1000.0, min_depth_m=0.0, max_depth_m=f64::INFINITY, border_px=0, stride=1))]
#[allow(clippy::too_many_arguments)]
fn depth_to_points<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] fx: f64,
    #[pyo3(from_py_with = float_arg)] fy: f64,
    #[pyo3(from_py_with = float_arg)] cx: f64,
    #[pyo3(from_py_with = float_arg)] cy: f64,
    #[pyo3(from_py_with = float_arg)] depth_scale: f64,
    #[pyo3(from_py_with = float_arg)] min_depth_m: f64,
    #[pyo3(from_py_with = float_arg)] max_depth_m: f64,
    #[pyo3(from_py_with = int_arg)] border_px: i128,
    #[pyo3(from_py_with = int_arg)] stride: i128,
) -> PyResult<PointsAndIndices<'py>> {
    let (buf, width, height) = depth_buffer(py, depth)?;
    let image = buf.image()?;
    let (intr, opts) = DepthArgs {
        width,
        height,
        pinhole: [fx, fy, cx, cy],
        depth_scale,
        range_m: [min_depth_m, max_depth_m],
        border_px,
        stride,
    }
    .into_core()?;
    let cloud = run_serial(py, || pg_core::depth::depth_to_points(image, &intr, &opts))?;
    Ok((
        points_out(py, cloud.points)?,
        PyArray1::from_vec(py, cloud.pixels),
    ))
}

/// Depth image straight to voxel centroids: exactly
/// `voxel_down_sample(depth_to_points(depth, ...)[0], voxel)[0]` (the same
/// points, voxels, order and sums) without materialising the full cloud.
/// Returns `(points (M, 3) float32, voxel_of_pixel)`, where
/// `voxel_of_pixel` is `None`, or with `pixel_map=True` an (H, W) int32
/// image of each pixel's voxel (-1: no point). With `set_num_threads(n)`,
/// n > 1, an image with 65,536 pixels or more kept by the border band and
/// the stride is read in up to n bands of rows at once (at least 32 kept
/// rows each); the result is the same to the bit.
#[pyfunction]
#[pyo3(signature = (depth, fx, fy, cx, cy, voxel, *, depth_scale=1000.0, min_depth_m=0.0, max_depth_m=f64::INFINITY, border_px=0, stride=1, pixel_map=false))]
#[allow(clippy::too_many_arguments)]
fn depth_to_voxels<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] fx: f64,
    #[pyo3(from_py_with = float_arg)] fy: f64,
    #[pyo3(from_py_with = float_arg)] cx: f64,
    #[pyo3(from_py_with = float_arg)] cy: f64,
    #[pyo3(from_py_with = float_arg)] voxel: f64,
    #[pyo3(from_py_with = float_arg)] depth_scale: f64,
    #[pyo3(from_py_with = float_arg)] min_depth_m: f64,
    #[pyo3(from_py_with = float_arg)] max_depth_m: f64,
    #[pyo3(from_py_with = int_arg)] border_px: i128,
    #[pyo3(from_py_with = int_arg)] stride: i128,
    pixel_map: bool,
) -> PyResult<PointsAndPixelMap<'py>> {
    let (buf, width, height) = depth_buffer(py, depth)?;
    let image = buf.image()?;
    let (intr, opts) = DepthArgs {
        width,
        height,
        pinhole: [fx, fy, cx, cy],
        depth_scale,
        range_m: [min_depth_m, max_depth_m],
        border_px,
        stride,
    }
    .into_core()?;
    // Bands of rows on threads of the call's own, as many as
    // `set_num_threads` allows (bit-identical to one pass): the pool's
    // hand-off and its spinning idle workers cost more than the split saves.
    let bands = pg_core::voxel::Bands::Threads(thread_count());
    let out = run_serial(py, || {
        pg_core::voxel::depth_to_voxels_in(image, &intr, &opts, voxel, pixel_map, bands)
    })?;
    let map = match out.voxel_of_pixel {
        Some(map) => Some(PyArray1::from_vec(py, map).reshape([height as usize, width as usize])?),
        None => None,
    };
    Ok((points_out(py, out.points)?, map))
}

/// Voxel-grid down-sampling (centroid per voxel, Open3D's grid).
/// Returns `(points (M, 3) float32, voxel_of_input (N,) uint32)`.
#[pyfunction]
fn voxel_down_sample<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] voxel: f64,
) -> PyResult<PointsAndIndices<'py>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let out = run_serial(py, || pg_core::voxel::voxel_down_sample(pts, voxel))?;
    Ok((
        points_out(py, out.points)?,
        PyArray1::from_vec(py, out.voxel_of_input),
    ))
}

/// Seeded RANSAC plane segmentation. Returns `(plane (4,) float64 [a, b, c, d]
/// with a unit normal facing the viewpoint, inliers (K,) uint32, iterations)`.
/// `max_iterations` is at most 1,000,000. On clouds of 16384 points or more,
/// hypotheses are scored on a fixed subsample (every k-th point, 8192 to
/// 16383 of them), and so are the two least-squares refits; the returned
/// inliers are those of the final plane among every point.
#[pyfunction]
#[pyo3(signature = (points, *, distance_threshold=0.01, max_iterations=1000, confidence=0.999, seed=0, prior_normal=None, max_angle_deg=20.0, viewpoint=None))]
#[allow(clippy::too_many_arguments)]
fn segment_plane<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] distance_threshold: f64,
    #[pyo3(from_py_with = int_arg)] max_iterations: i128,
    #[pyo3(from_py_with = float_arg)] confidence: f64,
    #[pyo3(from_py_with = int_arg)] seed: i128,
    prior_normal: Option<&Bound<'py, PyAny>>,
    #[pyo3(from_py_with = float_arg)] max_angle_deg: f64,
    viewpoint: Option<&Bound<'py, PyAny>>,
) -> PyResult<PlaneOut<'py>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    // Checked here, in the caller's unit: the core sees radians.
    if !(max_angle_deg.is_finite() && max_angle_deg >= 0.0) {
        return Err(invalid(
            "max_angle_deg",
            format!("must be finite and >= 0 (degrees), got {max_angle_deg}"),
        ));
    }
    let opts = pg_core::plane::PlaneOptions {
        distance_threshold,
        max_iterations: count(max_iterations, "max_iterations")?,
        confidence,
        seed: count(seed, "seed")?,
        prior_normal: prior_normal
            .map(|g| vector::<3>(g, "prior_normal"))
            .transpose()?,
        max_angle_rad: max_angle_deg.to_radians(),
        viewpoint: viewpoint
            .map(|v| vector::<3>(v, "viewpoint"))
            .transpose()?
            .unwrap_or([0.0; 3]),
    };
    // A batch of hypotheses scores a few tens of microseconds of work on a
    // frame's ~60k voxels, less than handing it to the pool costs: small
    // clouds stay on the calling thread (the result is the same either way).
    let fit = if pts.len() < PLANE_PARALLEL_MIN_POINTS {
        run_serial(py, || pg_core::plane::segment_plane(pts, &opts))?
    } else {
        run(py, || pg_core::plane::segment_plane(pts, &opts))?
    };
    Ok((
        PyArray1::from_vec(py, fit.plane.to_vec()),
        PyArray1::from_vec(py, fit.inliers),
        fit.iterations,
    ))
}

/// Convex hull of `points[indices]` (all points if None) projected onto
/// `plane`, in the plane's own 2-D basis. Returns `(polygon (H, 2) float64
/// counter-clockwise, vertices (H, 3) float32 on the plane, vertex_indices (H,)
/// uint32 into points)`.
#[pyfunction]
#[pyo3(signature = (points, plane, indices=None))]
fn plane_hull<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    plane: &Bound<'py, PyAny>,
    indices: Option<&Bound<'py, PyAny>>,
) -> PyResult<HullOut<'py>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let plane = vector::<4>(plane, "plane")?;
    let idx = indices.map(|i| arrays::indices(i, "indices")).transpose()?;
    let idx = idx.as_ref().map(|i| i.as_slice("indices")).transpose()?;
    let hull = run_serial(py, || pg_core::hull::plane_hull(pts, idx, &plane))?;
    Ok((
        rows_out(py, hull.polygon)?,
        points_out(py, hull.vertices)?,
        PyArray1::from_vec(py, hull.indices),
    ))
}

/// Indices (counter-clockwise) of the convex hull of 2-D points (N, 2).
#[pyfunction]
fn convex_hull_2d<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let pts = polygon(points, "points")?;
    let hull = run_serial(py, || pg_core::hull::convex_hull_2d(&pts))?;
    let mut out = arrays::try_vec(hull.len(), "points", "the hull")?;
    out.extend(hull.into_iter().map(|i| i as u32));
    Ok(PyArray1::from_vec(py, out))
}

/// 2-D coordinates of points projected onto `plane`, in the basis
/// `plane_hull` uses. Returns (N, 2) float64.
#[pyfunction]
fn plane_coordinates<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    plane: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let plane = vector::<4>(plane, "plane")?;
    let mut out = arrays::try_vec(pts.len(), "points", "the plane coordinates")?;
    let out = run_serial(py, move || {
        let f = pg_core::hull::plane_frame(&plane)?;
        pg_core::check_finite(pts, "points")?;
        out.extend(pts.iter().map(|q| f.to_2d(q)));
        Ok(out)
    })?;
    rows_out(py, out)
}

/// Polygonal-prism crop (PCL ExtractPolygonalPrismData): indices of points
/// whose height above `plane` is in [min_height, max_height] and whose
/// projection is inside `polygon` (from `plane_hull` for the same plane)
/// grown by `margin`. Heights are positive toward the camera centre (the
/// origin) whichever sign `plane` has: as PCL does, a plane whose normal
/// faces away (d < 0) is flipped first, so both signs crop the same points
/// (Open3D's segment_plane returns either). A plane through the origin
/// (d == 0) keeps the sign given. Negative heights are under the plane:
/// `min_height=-0.03, max_height=-0.005` takes the points 5 mm to 3 cm
/// below it. With `noise_sigmas * sigma_per_m2 > 0`, a point at range z
/// must also be `noise_sigmas * sigma_per_m2 * z^2` from the plane on the
/// band's side (a floor that follows the depth noise, `sigma(z) =
/// sigma_per_m2 * z^2`): it raises `min_height` for a band reaching above
/// the plane (`max_height > 0`), lowers `max_height` for a band at or below
/// it.
#[pyfunction]
#[pyo3(signature = (points, plane, polygon, *, min_height, max_height, margin=0.0, noise_sigmas=0.0, sigma_per_m2=0.0))]
#[allow(clippy::too_many_arguments)]
fn prism_crop<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    plane: &Bound<'py, PyAny>,
    polygon: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] min_height: f64,
    #[pyo3(from_py_with = float_arg)] max_height: f64,
    #[pyo3(from_py_with = float_arg)] margin: f64,
    #[pyo3(from_py_with = float_arg)] noise_sigmas: f64,
    #[pyo3(from_py_with = float_arg)] sigma_per_m2: f64,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let plane = vector::<4>(plane, "plane")?;
    let poly = arrays::polygon(polygon, "polygon")?;
    let opts = pg_core::prism::PrismOptions {
        min_height,
        max_height,
        margin,
        noise_floor_per_m2: noise_sigmas * sigma_per_m2,
    };
    let idx = run_serial(py, || pg_core::prism::prism_crop(pts, &plane, &poly, &opts))?;
    Ok(PyArray1::from_vec(py, idx))
}

/// DBSCAN (Open3D semantics: min_points counts the point itself, noise = -1).
/// Returns labels (N,) int32.
#[pyfunction]
fn dbscan<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] eps: f64,
    #[pyo3(from_py_with = int_arg)] min_points: i128,
) -> PyResult<Bound<'py, PyArray1<i32>>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let min_points: usize = count(min_points, "min_points")?;
    let c = run_serial(py, || pg_core::cluster::dbscan(pts, eps, min_points))?;
    Ok(PyArray1::from_vec(py, c.labels))
}

/// Euclidean clustering (connected components within `eps`), clusters of
/// min_size..=max_size points; others labelled -1. Returns labels (N,) int32.
#[pyfunction]
#[pyo3(signature = (points, eps, *, min_size=1, max_size=None))]
fn euclidean_clusters<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] eps: f64,
    #[pyo3(from_py_with = int_arg)] min_size: i128,
    #[pyo3(from_py_with = opt_int_arg)] max_size: Option<i128>,
) -> PyResult<Bound<'py, PyArray1<i32>>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let min_size: usize = count(min_size, "min_size")?;
    // "No upper bound" is None; any huge value means the same.
    let max_size = match max_size {
        None => usize::MAX,
        Some(v) if v < 0 => {
            return Err(invalid(
                "max_size",
                format!("must be non-negative, got {v}"),
            ));
        }
        Some(v) => usize::try_from(v).unwrap_or(usize::MAX),
    };
    let c = run_serial(py, || {
        pg_core::cluster::euclidean_clusters(pts, eps, min_size, max_size)
    })?;
    Ok(PyArray1::from_vec(py, c.labels))
}

/// Statistical outlier removal (Open3D semantics). Returns kept indices (K,) uint32.
#[pyfunction]
fn statistical_outlier_removal<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = int_arg)] nb_neighbors: i128,
    #[pyo3(from_py_with = float_arg)] std_ratio: f64,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let nb_neighbors: usize = count(nb_neighbors, "nb_neighbors")?;
    let kept = run(py, || {
        pg_core::outlier::statistical_outlier_removal(pts, nb_neighbors, std_ratio)
    })?;
    Ok(PyArray1::from_vec(py, kept))
}

type Pca3<'py> = (
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray2<f64>>,
);

/// PCA: `(centroid (3,), eigenvalues (3,) descending, axes (3, 3))` where
/// `axes[k]` is the k-th principal axis; right-handed, deterministic signs.
#[pyfunction]
fn pca<'py>(py: Python<'py>, points: &Bound<'py, PyAny>) -> PyResult<Pca3<'py>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let r = run_serial(py, || pg_core::pca::pca(pts))?;
    Ok((
        PyArray1::from_vec(py, r.centroid.to_vec()),
        PyArray1::from_vec(py, r.eigenvalues.to_vec()),
        mat3_out(py, r.axes)?,
    ))
}

fn box_out<'py>(py: Python<'py>, b: pg_core::pca::OrientedBox) -> PyResult<Pca3<'py>> {
    Ok((
        PyArray1::from_vec(py, b.center.to_vec()),
        PyArray1::from_vec(py, b.extent.to_vec()),
        mat3_out(py, b.rotation)?,
    ))
}

/// Box along the PCA axes of all the points: `(center (3,), extent (3,),
/// rotation (3, 3))`, rotation columns = box axes. Not Open3D's
/// `get_oriented_bounding_box`, which takes the PCA of the 3-D convex hull's
/// vertices: the two agree when the hull vertices have the cloud's
/// principal axes (an evenly sampled symmetric solid, e.g. a cuboid's
/// corners and a symmetric grid inside) and differ by up to about 1 cm in
/// extent on an ordinary camera view (a box seen on three faces). PCA of
/// all points is deliberate: a few silhouette outliers, which are hull
/// vertices, do not turn the box.
#[pyfunction]
fn pca_box<'py>(py: Python<'py>, points: &Bound<'py, PyAny>) -> PyResult<Pca3<'py>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let b = run_serial(py, || pg_core::pca::pca_box(pts))?;
    box_out(py, b)
}

/// Box standing on `plane`: minimum-area footprint rectangle (rotating
/// calipers), height from the plane to the highest point. Axes: long side,
/// short side, plane normal toward the camera centre (the origin): a plane
/// facing away (d < 0) is flipped first, as PCL does, so either sign gives
/// the same box; a plane through the origin (d == 0) keeps its sign.
/// Returns `(center, extent, rotation)`.
/// `trim` in [0, 0.25]: the footprint sides come from the `trim` and
/// `1 - trim` quantiles of the points along the axes (rescaled, capped by the
/// hull's), so stray points do not widen the box.
#[pyfunction]
#[pyo3(signature = (points, plane, *, trim=0.0))]
fn plane_aligned_box<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    plane: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] trim: f64,
) -> PyResult<Pca3<'py>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let plane = vector::<4>(plane, "plane")?;
    let b = run_serial(py, || {
        pg_core::pca::trimmed_plane_aligned_box(pts, &plane, trim)
    })?;
    box_out(py, b)
}

/// `(centers (K, 3), extents (K, 3), rotations (K, 3, 3))` float64 for boxes
/// `0..K`; the rows of a cluster without a box are NaN.
type Boxes<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray3<f64>>,
);

fn boxes_out<'py>(
    py: Python<'py>,
    boxes: Vec<pg_core::Result<pg_core::pca::OrientedBox>>,
) -> PyResult<Boxes<'py>> {
    let k = boxes.len();
    let undefined = pg_core::pca::OrientedBox {
        center: [f64::NAN; 3],
        extent: [f64::NAN; 3],
        rotation: [[f64::NAN; 3]; 3],
    };
    let boxes: Vec<_> = boxes.into_iter().map(|b| b.unwrap_or(undefined)).collect();
    let rotations: Vec<f64> = boxes
        .iter()
        .flat_map(|b| b.rotation.into_iter().flatten())
        .collect();
    Ok((
        rows_out(py, boxes.iter().map(|b| b.center).collect())?,
        rows_out(py, boxes.iter().map(|b| b.extent).collect())?,
        PyArray1::from_vec(py, rotations).reshape([k, 3, 3])?,
    ))
}

/// The boxes of a labelled cloud's clusters (the shared body of
/// [`pca_boxes`] and [`plane_aligned_boxes`]).
fn boxes_of_clusters<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    fit: pg_core::pca::BoxFit,
) -> PyResult<Boxes<'py>> {
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let labels = arrays::labels(labels, "labels")?;
    let labels = labels.as_slice("labels")?;
    let boxes = run_serial(py, || pg_core::pca::cluster_boxes(pts, labels, fit))?;
    boxes_out(py, boxes)
}

/// `pca_box` of every cluster `0..=labels.max()` in one call (noise, -1,
/// ignored): `(centers (K, 3), extents (K, 3), rotations (K, 3, 3))`; a
/// cluster without a box (no points, all identical) gets NaN rows.
#[pyfunction]
fn pca_boxes<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
) -> PyResult<Boxes<'py>> {
    boxes_of_clusters(py, points, labels, pg_core::pca::BoxFit::Pca)
}

/// `plane_aligned_box` of every cluster `0..=labels.max()` in one call
/// (noise, -1, ignored; `plane` of either sign, turned toward the camera as
/// there): `(centers (K, 3), extents (K, 3), rotations (K, 3, 3))`; a
/// cluster without a box (fewer than three non-collinear footprint points)
/// gets NaN rows.
#[pyfunction]
#[pyo3(signature = (points, labels, plane, *, trim=0.0))]
fn plane_aligned_boxes<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    plane: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] trim: f64,
) -> PyResult<Boxes<'py>> {
    let plane = vector::<4>(plane, "plane")?;
    let fit = pg_core::pca::BoxFit::PlaneAligned { plane, trim };
    boxes_of_clusters(py, points, labels, fit)
}

/// Fit every primitive (sphere, upright cylinder, lying cylinder, plane-aligned
/// box) to an object's points standing on `plane`. Returns one dict per
/// candidate that could be fitted: `{"shape", "rms", "inlier_fraction", ...}`
/// with `center`/`radius` (sphere), `center`/`axis`/`radius`/`length`/`upright`
/// (cylinder) or `center`/`extent`/`rotation` (box). `rms` is the RMS distance
/// of the points to the fitted solid's surface.
#[pyfunction]
#[pyo3(signature = (points, plane, *, seed=0, iterations=200, threshold=0.002))]
fn fit_primitives<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    plane: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = int_arg)] seed: i128,
    #[pyo3(from_py_with = int_arg)] iterations: i128,
    #[pyo3(from_py_with = float_arg)] threshold: f64,
) -> PyResult<Bound<'py, pyo3::types::PyList>> {
    use pg_core::fit::{
        fit_box, fit_lying_cylinder, fit_sphere, fit_upright_cylinder, FitOptions, Primitive,
    };
    use pyo3::types::{PyDict, PyList};
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let plane = vector::<4>(plane, "plane")?;
    let (seed, iterations): (u64, usize) = (count(seed, "seed")?, count(iterations, "iterations")?);
    let opts = FitOptions {
        seed,
        iterations,
        threshold,
    };
    let fits = run_serial(py, || {
        // Validate shared arguments once so a bad call raises instead of returning [].
        pg_core::hull::plane_frame(&plane)?;
        pg_core::check_positive(threshold, "threshold")?;
        pg_core::check_finite(pts, "points")?;
        pg_core::check_iterations(iterations, "iterations")?;
        Ok([
            fit_sphere(pts, &opts),
            fit_upright_cylinder(pts, &plane, &opts),
            fit_lying_cylinder(pts, &plane, &opts),
            fit_box(pts, &plane, &opts),
        ]
        .into_iter()
        .filter_map(|r| r.ok())
        .collect::<Vec<_>>())
    })?;
    let out = PyList::empty(py);
    for f in fits {
        let d = PyDict::new(py);
        match f.primitive {
            Primitive::Sphere { center, radius } => {
                d.set_item("shape", "sphere")?;
                d.set_item("center", center.to_vec())?;
                d.set_item("radius", radius)?;
            }
            Primitive::Cylinder {
                center,
                axis,
                radius,
                length,
                upright,
            } => {
                d.set_item("shape", "cylinder")?;
                d.set_item("center", center.to_vec())?;
                d.set_item("axis", axis.to_vec())?;
                d.set_item("radius", radius)?;
                d.set_item("length", length)?;
                d.set_item("upright", upright)?;
            }
            Primitive::Box(b) => {
                d.set_item("shape", "box")?;
                d.set_item("center", b.center.to_vec())?;
                d.set_item("extent", b.extent.to_vec())?;
                d.set_item("rotation", mat3_out(py, b.rotation)?)?;
            }
        }
        d.set_item("rms", f.rms)?;
        d.set_item("inlier_fraction", f.inlier_fraction)?;
        out.append(d)?;
    }
    Ok(out)
}

/// Indices (ascending) of `queries` (M, 3) within `radius` of any point of
/// `reference` (K, 3).
#[pyfunction]
fn points_near<'py>(
    py: Python<'py>,
    reference: &Bound<'py, PyAny>,
    queries: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] radius: f64,
) -> PyResult<Bound<'py, PyArray1<u32>>> {
    let r = arrays::points(reference, "reference")?;
    let q = arrays::points(queries, "queries")?;
    let (r, q) = (r.as_slice("reference")?, q.as_slice("queries")?);
    let idx = run_serial(py, || pg_core::select::points_near(r, q, radius))?;
    Ok(PyArray1::from_vec(py, idx))
}

/// (points (N, 3) f32, pixels (N,) u32, offsets (K + 1,) u32, labels (K,) i32).
type Recovered<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<u32>>,
    Bound<'py, PyArray1<u32>>,
    Bound<'py, PyArray1<i32>>,
);

/// Each coarse cluster's full-resolution points (see `pg_core::recover`).
/// Returns `(points (N, 3) float32, pixels (N,) uint32, offsets (K + 1,)
/// uint32, labels (K,) int32)`: object k is `points[offsets[k]:offsets[k+1]]`,
/// recovered from coarse cluster `labels[k]`. With `join_surfaces`, clusters
/// that one surface runs between at full resolution are joined first (coarse
/// points on the `coarse_stride` pixel grid only).
#[pyfunction]
#[pyo3(signature = (depth, fx, fy, cx, cy, plane, coarse_points, coarse_pixels, labels, *, coarse_stride, radius_m, depth_scale=1000.0, min_depth_m=0.0, max_depth_m=f64::INFINITY, border_px=0, stride=1, min_height_m=0.0, noise_sigmas=0.0, sigma_per_m2=0.0, max_height_m=0.5, min_object_points=1, join_surfaces=false))]
#[allow(clippy::too_many_arguments)]
fn recover_objects<'py>(
    py: Python<'py>,
    depth: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = float_arg)] fx: f64,
    #[pyo3(from_py_with = float_arg)] fy: f64,
    #[pyo3(from_py_with = float_arg)] cx: f64,
    #[pyo3(from_py_with = float_arg)] cy: f64,
    plane: &Bound<'py, PyAny>,
    coarse_points: &Bound<'py, PyAny>,
    coarse_pixels: &Bound<'py, PyAny>,
    labels: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = int_arg)] coarse_stride: i128,
    #[pyo3(from_py_with = float_arg)] radius_m: f64,
    #[pyo3(from_py_with = float_arg)] depth_scale: f64,
    #[pyo3(from_py_with = float_arg)] min_depth_m: f64,
    #[pyo3(from_py_with = float_arg)] max_depth_m: f64,
    #[pyo3(from_py_with = int_arg)] border_px: i128,
    #[pyo3(from_py_with = int_arg)] stride: i128,
    #[pyo3(from_py_with = float_arg)] min_height_m: f64,
    #[pyo3(from_py_with = float_arg)] noise_sigmas: f64,
    #[pyo3(from_py_with = float_arg)] sigma_per_m2: f64,
    #[pyo3(from_py_with = float_arg)] max_height_m: f64,
    #[pyo3(from_py_with = int_arg)] min_object_points: i128,
    join_surfaces: bool,
) -> PyResult<Recovered<'py>> {
    let (buf, width, height) = depth_buffer(py, depth)?;
    let image = buf.image()?;
    let plane = vector::<4>(plane, "plane")?;
    let pts = arrays::points(coarse_points, "coarse_points")?;
    let pts = pts.as_slice("coarse_points")?;
    let pixels = arrays::indices(coarse_pixels, "coarse_pixels")?;
    let pixels = pixels.as_slice("coarse_pixels")?;
    let labels = arrays::labels(labels, "labels")?;
    let labels = labels.as_slice("labels")?;
    let intr = pg_core::depth::Intrinsics {
        width,
        height,
        fx,
        fy,
        cx,
        cy,
    };
    let opts = pg_core::recover::RecoverOptions {
        depth: pg_core::depth::DepthOptions {
            depth_scale,
            min_depth_m,
            max_depth_m,
            border_px: count(border_px, "border_px")?,
            stride: count(stride, "stride")?,
        },
        coarse_stride: count(coarse_stride, "coarse_stride")?,
        min_height_m,
        noise_sigmas,
        sigma_per_m2,
        max_height_m,
        radius_m,
        min_object_points: count(min_object_points, "min_object_points")?,
        join_surfaces,
    };
    let out = run_serial(py, || {
        pg_core::recover::recover_objects(image, &intr, plane, pts, pixels, labels, &opts)
    })?;
    Ok((
        points_out(py, out.points)?,
        PyArray1::from_vec(py, out.pixels),
        PyArray1::from_vec(py, out.offsets),
        PyArray1::from_vec(py, out.labels),
    ))
}

/// One simple-geometry object, measured and gripped (see `pg_core::grasp`).
/// Keyword options left as None take the core's defaults. Returns a dict:
/// `{"rejected": why}` when the cluster is not an object (`why`: "degenerate",
/// "too_small", "too_large" or "too_flat"), else `shape` ("sphere" |
/// "cylinder" | "box" | "irregular"), `centroid`, `lateral`, `box` (`center`,
/// `extent`, `rotation`), `center`, `axis`, `width`, `grasp_points` (2, 3),
/// `confidence`.
#[pyfunction]
#[pyo3(signature = (points, plane, *, max_fit_points=None, outlier_neighbours=None, outlier_std_ratio=None, min_kept_points=None, footprint_trim=None, min_extent_m=None, max_extent_m=None, min_height_m=None, noise_sigmas=None, sigma_per_m2=None, seed=None, iterations=None, threshold=None, min_inlier_fraction=None, simpler_shape_tolerance=None, irregular_rms_m=None, elongation_ratio=None, irregular_elongation_ratio=None))]
#[allow(clippy::too_many_arguments)]
fn grasp_object<'py>(
    py: Python<'py>,
    points: &Bound<'py, PyAny>,
    plane: &Bound<'py, PyAny>,
    #[pyo3(from_py_with = opt_int_arg)] max_fit_points: Option<i128>,
    #[pyo3(from_py_with = opt_int_arg)] outlier_neighbours: Option<i128>,
    #[pyo3(from_py_with = opt_float_arg)] outlier_std_ratio: Option<f64>,
    #[pyo3(from_py_with = opt_int_arg)] min_kept_points: Option<i128>,
    #[pyo3(from_py_with = opt_float_arg)] footprint_trim: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] min_extent_m: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] max_extent_m: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] min_height_m: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] noise_sigmas: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] sigma_per_m2: Option<f64>,
    #[pyo3(from_py_with = opt_int_arg)] seed: Option<i128>,
    #[pyo3(from_py_with = opt_int_arg)] iterations: Option<i128>,
    #[pyo3(from_py_with = opt_float_arg)] threshold: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] min_inlier_fraction: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] simpler_shape_tolerance: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] irregular_rms_m: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] elongation_ratio: Option<f64>,
    #[pyo3(from_py_with = opt_float_arg)] irregular_elongation_ratio: Option<f64>,
) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    use pg_core::grasp::GraspOptions;
    use pyo3::types::PyDict;
    let p = arrays::points(points, "points")?;
    let pts = p.as_slice("points")?;
    let plane = vector::<4>(plane, "plane")?;
    let d = GraspOptions::default();
    let int = |v: Option<i128>, default: usize, name: &str| -> PyResult<usize> {
        v.map_or(Ok(default), |v| count(v, name))
    };
    let opts = GraspOptions {
        max_fit_points: int(max_fit_points, d.max_fit_points, "max_fit_points")?,
        outlier_neighbours: int(
            outlier_neighbours,
            d.outlier_neighbours,
            "outlier_neighbours",
        )?,
        outlier_std_ratio: outlier_std_ratio.unwrap_or(d.outlier_std_ratio),
        min_kept_points: int(min_kept_points, d.min_kept_points, "min_kept_points")?,
        footprint_trim: footprint_trim.unwrap_or(d.footprint_trim),
        min_extent_m: min_extent_m.unwrap_or(d.min_extent_m),
        max_extent_m: max_extent_m.unwrap_or(d.max_extent_m),
        min_height_m: min_height_m.unwrap_or(d.min_height_m),
        noise_sigmas: noise_sigmas.unwrap_or(d.noise_sigmas),
        sigma_per_m2: sigma_per_m2.unwrap_or(d.sigma_per_m2),
        fit: pg_core::fit::FitOptions {
            seed: seed.map_or(Ok(d.fit.seed), |v| count(v, "seed"))?,
            iterations: int(iterations, d.fit.iterations, "iterations")?,
            threshold: threshold.unwrap_or(d.fit.threshold),
        },
        min_inlier_fraction: min_inlier_fraction.unwrap_or(d.min_inlier_fraction),
        simpler_shape_tolerance: simpler_shape_tolerance.unwrap_or(d.simpler_shape_tolerance),
        irregular_rms_m: irregular_rms_m.unwrap_or(d.irregular_rms_m),
        elongation_ratio: elongation_ratio.unwrap_or(d.elongation_ratio),
        irregular_elongation_ratio: irregular_elongation_ratio
            .unwrap_or(d.irregular_elongation_ratio),
    };
    let out = PyDict::new(py);
    // Its only parallel loop is the outlier removal's (off by default).
    let grasp = || pg_core::grasp::grasp_object(pts, &plane, &opts);
    let g = match if opts.outlier_neighbours > 0 {
        run(py, grasp)
    } else {
        run_serial(py, grasp)
    }? {
        Ok(g) => g,
        Err(why) => {
            out.set_item("rejected", why.name())?;
            return Ok(out);
        }
    };
    out.set_item("shape", g.shape.name())?;
    out.set_item("centroid", vec_out(py, g.centroid))?;
    out.set_item("lateral", vec_out(py, g.lateral))?;
    let b = PyDict::new(py);
    b.set_item("center", vec_out(py, g.footprint.center))?;
    b.set_item("extent", vec_out(py, g.footprint.extent))?;
    b.set_item("rotation", mat3_out(py, g.footprint.rotation)?)?;
    out.set_item("box", b)?;
    out.set_item("center", vec_out(py, g.center))?;
    out.set_item("axis", vec_out(py, g.axis))?;
    out.set_item("width", g.width)?;
    out.set_item("grasp_points", rows_out(py, g.grasp_points.to_vec())?)?;
    out.set_item("confidence", g.confidence)?;
    Ok(out)
}

fn vec_out(py: Python<'_>, v: [f64; 3]) -> Bound<'_, PyArray1<f64>> {
    PyArray1::from_vec(py, v.to_vec())
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    // SAFETY: sets a plain integer option; mimalloc allows it at any time.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, PURGE_DELAY_MS) };
    errors::register(m)?;
    render::register(m)?;
    sampling::register(m)?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    // Limits the core enforces, for callers that validate earlier (configs).
    m.add("MAX_RANSAC_ITERATIONS", pg_core::MAX_RANSAC_ITERATIONS)?;
    m.add("MAX_OUTLIER_NEIGHBOURS", pg_core::outlier::MAX_NEIGHBOURS)?;
    m.add_function(wrap_pyfunction!(set_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(get_num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(depth_to_points, m)?)?;
    m.add_function(wrap_pyfunction!(voxel_down_sample, m)?)?;
    m.add_function(wrap_pyfunction!(depth_to_voxels, m)?)?;
    m.add_function(wrap_pyfunction!(segment_plane, m)?)?;
    m.add_function(wrap_pyfunction!(plane_hull, m)?)?;
    m.add_function(wrap_pyfunction!(convex_hull_2d, m)?)?;
    m.add_function(wrap_pyfunction!(plane_coordinates, m)?)?;
    m.add_function(wrap_pyfunction!(prism_crop, m)?)?;
    m.add_function(wrap_pyfunction!(dbscan, m)?)?;
    m.add_function(wrap_pyfunction!(euclidean_clusters, m)?)?;
    m.add_function(wrap_pyfunction!(statistical_outlier_removal, m)?)?;
    m.add_function(wrap_pyfunction!(pca, m)?)?;
    m.add_function(wrap_pyfunction!(pca_box, m)?)?;
    m.add_function(wrap_pyfunction!(pca_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(plane_aligned_boxes, m)?)?;
    m.add_function(wrap_pyfunction!(plane_aligned_box, m)?)?;
    m.add_function(wrap_pyfunction!(fit_primitives, m)?)?;
    m.add_function(wrap_pyfunction!(points_near, m)?)?;
    m.add_function(wrap_pyfunction!(recover_objects, m)?)?;
    m.add_function(wrap_pyfunction!(grasp_object, m)?)?;
    Ok(())
}
