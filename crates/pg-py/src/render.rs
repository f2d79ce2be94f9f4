//! Bindings for `pg_core::render`: a `RenderScene` handle that owns the
//! meshes' BVHs (built once, with the GIL released) and renders any number
//! of camera poses.
//!
//! Numpy contract: vertices `(N, 3)` float32 (float64 converted), triangles
//! `(T, 3)` of any integer dtype (copied to u32, range-checked; float, bool,
//! string or object arrays raise `InvalidInputError` naming `triangles`
//! rather than being truncated to integers), poses
//! `(4, 4)` / `(M, 4, 4)` float64 row-major rigid transforms. Outputs are new
//! arrays that own the core's buffers.

use crate::arrays;
use crate::errors::invalid;
use crate::{run, run_interruptible};
use numpy::{
    PyArray1, PyArray2, PyArray3, PyArrayDescrMethods, PyArrayMethods, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArray, PyUntypedArrayMethods,
};
use pg_core::depth::Intrinsics;
use pg_core::render::{Camera, MeshData, Pose, Scene};
use pyo3::prelude::*;
use std::sync::Arc;

/// Triangle meshes with their bounding-volume hierarchies, built once.
///
/// `RenderScene([(vertices, triangles), ...])`: vertices `(N, 3)` float32
/// (metres, model frame), triangles `(T, 3)` integer indices. Render with
/// `render` (depth, ids, normals, barycentrics per pixel) and model stereo
/// occlusion with `shadow_mask`.
#[pyclass(frozen, module = "pointgrasp._core")]
#[derive(Debug)]
pub struct RenderScene {
    inner: Arc<Scene>,
}

type RenderOut<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray2<i32>>,
    Bound<'py, PyArray2<i32>>,
    Bound<'py, PyArray3<f32>>,
    Bound<'py, PyArray3<f32>>,
);

#[pymethods]
impl RenderScene {
    #[new]
    fn new(py: Python<'_>, meshes: &Bound<'_, PyAny>) -> PyResult<Self> {
        let mut data = Vec::new();
        for (i, item) in meshes
            .try_iter()
            .map_err(|_| {
                invalid(
                    "meshes",
                    "expected a sequence of (vertices, triangles) pairs",
                )
            })?
            .enumerate()
        {
            let item = item?;
            let (vertices, triangles): (Bound<'_, PyAny>, Bound<'_, PyAny>) =
                item.extract().map_err(|_| {
                    invalid(
                        "meshes",
                        format!("item {i} is not a (vertices, triangles) pair"),
                    )
                })?;
            let v = arrays::points(&vertices, "vertices")?;
            let v = v.as_slice("vertices")?;
            let mut owned = arrays::try_vec(v.len(), "vertices", "the copy")?;
            owned.extend_from_slice(v);
            data.push(MeshData {
                vertices: owned,
                triangles: triangle_array(&triangles, i)?,
            });
        }
        let scene = run(py, move || Scene::new(data))?;
        Ok(Self {
            inner: Arc::new(scene),
        })
    }

    /// Number of meshes.
    #[getter]
    fn num_meshes(&self) -> usize {
        self.inner.len()
    }

    /// Triangle count of each mesh, in scene order.
    #[getter]
    fn triangle_counts(&self) -> Vec<usize> {
        self.inner.triangle_counts()
    }

    /// Ray-cast every pixel. `world_from_mesh` (M, 4, 4), `camera_from_world`
    /// (4, 4), pinhole intrinsics in pixels. Returns `(depth_m (H, W) float32
    /// z-depth, 0 = no hit; mesh_id (H, W) int32, -1 = none; triangle_id
    /// (H, W) int32, -1 = none; normal_cam (H, W, 3) float32 facing the
    /// camera; barycentric (H, W, 3) float32)`. Ctrl-C (any Python signal
    /// whose handler raises) stops a long render and raises its exception.
    #[allow(clippy::too_many_arguments)]
    fn render<'py>(
        &self,
        py: Python<'py>,
        world_from_mesh: &Bound<'py, PyAny>,
        camera_from_world: &Bound<'py, PyAny>,
        #[pyo3(from_py_with = crate::int_arg)] width: i128,
        #[pyo3(from_py_with = crate::int_arg)] height: i128,
        #[pyo3(from_py_with = crate::float_arg)] fx: f64,
        #[pyo3(from_py_with = crate::float_arg)] fy: f64,
        #[pyo3(from_py_with = crate::float_arg)] cx: f64,
        #[pyo3(from_py_with = crate::float_arg)] cy: f64,
    ) -> PyResult<RenderOut<'py>> {
        let (width, height) = (
            crate::count(width, "width")?,
            crate::count(height, "height")?,
        );
        let poses = pose_stack(world_from_mesh, "world_from_mesh")?;
        let camera = Camera {
            intrinsics: Intrinsics {
                width,
                height,
                fx,
                fy,
                cx,
                cy,
            },
            camera_from_world: pose(camera_from_world, "camera_from_world")?,
        };
        let scene = self.inner.clone();
        let r = run_interruptible(py, move |cancel| {
            scene.render_cancellable(&poses, &camera, cancel)
        })?;
        let (h, w) = (height as usize, width as usize);
        Ok((
            PyArray1::from_vec(py, r.depth_m).reshape([h, w])?,
            PyArray1::from_vec(py, r.mesh_id).reshape([h, w])?,
            PyArray1::from_vec(py, r.triangle_id).reshape([h, w])?,
            PyArray1::from_vec(py, r.normal_cam.into_flattened()).reshape([h, w, 3])?,
            PyArray1::from_vec(py, r.barycentric.into_flattened()).reshape([h, w, 3])?,
        ))
    }

    /// Stereo-occlusion shadow: (H, W) bool, true where the surface point of
    /// a pixel with depth (`depth_m` (H, W) float32, metres) is hidden from
    /// `centre_cam` (camera-frame point, default the D435 right imager 50 mm
    /// along +x) by a mesh closer than the point minus `tolerance_m`. Ctrl-C
    /// stops it, as it does `render`.
    #[pyo3(signature = (world_from_mesh, camera_from_world, depth_m, fx, fy, cx, cy, *, centre_cam=None, tolerance_m=5e-4))]
    #[allow(clippy::too_many_arguments)]
    fn shadow_mask<'py>(
        &self,
        py: Python<'py>,
        world_from_mesh: &Bound<'py, PyAny>,
        camera_from_world: &Bound<'py, PyAny>,
        depth_m: &Bound<'py, PyAny>,
        #[pyo3(from_py_with = crate::float_arg)] fx: f64,
        #[pyo3(from_py_with = crate::float_arg)] fy: f64,
        #[pyo3(from_py_with = crate::float_arg)] cx: f64,
        #[pyo3(from_py_with = crate::float_arg)] cy: f64,
        centre_cam: Option<&Bound<'py, PyAny>>,
        #[pyo3(from_py_with = crate::float_arg)] tolerance_m: f64,
    ) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let depth_m = arrays::f32_array::<numpy::Ix2>(depth_m, "depth_m", "(H, W)")?;
        let poses = pose_stack(world_from_mesh, "world_from_mesh")?;
        let (h, w) = (depth_m.shape()[0], depth_m.shape()[1]);
        let width = u32::try_from(w).map_err(|_| invalid("depth_m", "image too wide"))?;
        let height = u32::try_from(h).map_err(|_| invalid("depth_m", "image too tall"))?;
        let camera = Camera {
            intrinsics: Intrinsics {
                width,
                height,
                fx,
                fy,
                cx,
                cy,
            },
            camera_from_world: pose(camera_from_world, "camera_from_world")?,
        };
        let centre = centre_cam
            .map(|c| arrays::vector::<3>(c, "centre_cam"))
            .transpose()?
            .unwrap_or([0.05, 0.0, 0.0]);
        let depth = depth_m
            .as_slice()
            .map_err(|_| invalid("depth_m", arrays::NOT_CONTIGUOUS))?;
        let scene = self.inner.clone();
        let mask = run_interruptible(py, move |cancel| {
            scene.shadow_mask_cancellable(&poses, &camera, depth, centre, tolerance_m, cancel)
        })?;
        PyArray1::from_vec(py, mask).reshape([h, w])
    }

    fn __repr__(&self) -> String {
        format!(
            "RenderScene(num_meshes={}, triangles={})",
            self.inner.len(),
            self.inner.triangle_counts().iter().sum::<usize>()
        )
    }
}

/// Rows of a `(T, 3)` integer view into u32 triangles (fallibly reserved,
/// range-checked).
fn triangles_from<T>(
    view: numpy::ndarray::ArrayView2<'_, T>,
    mesh: usize,
) -> PyResult<Vec<[u32; 3]>>
where
    T: Copy + std::fmt::Display,
    u32: TryFrom<T>,
{
    let to_u32 = |k: T| {
        u32::try_from(k)
            .map_err(|_| invalid("triangles", format!("mesh {mesh}: index {k} out of range")))
    };
    let mut out = arrays::try_vec(view.nrows(), "triangles", "the uint32 copy")?;
    for r in view.rows() {
        out.push([to_u32(r[0])?, to_u32(r[1])?, to_u32(r[2])?]);
    }
    Ok(out)
}

/// `(T, 3)` triangle indices of any integer dtype (signed or unsigned, any
/// width or byte order), range-checked into u32. Anything else (float,
/// bool, string, object) is an error: truncating 1.9 to vertex 1 would
/// render a different mesh.
fn triangle_array(obj: &Bound<'_, PyAny>, mesh: usize) -> PyResult<Vec<[u32; 3]>> {
    let arr = obj.cast::<PyUntypedArray>().map_err(|_| {
        invalid(
            "triangles",
            format!("mesh {mesh}: expected a numpy array of shape (T, 3)"),
        )
    })?;
    arrays::reject_masked(obj, "triangles")?;
    if arr.ndim() != 2 || arr.shape()[1] != 3 {
        return Err(invalid(
            "triangles",
            format!("mesh {mesh}: expected shape (T, 3), got {:?}", arr.shape()),
        ));
    }
    let kind = arr.dtype().kind();
    if kind != b'i' && kind != b'u' {
        return Err(invalid(
            "triangles",
            format!(
                "mesh {mesh}: expected integer vertex indices, got dtype {}",
                arr.dtype()
            ),
        ));
    }
    let obj = &arrays::aligned(obj)?;
    if let Ok(a) = obj.extract::<PyReadonlyArray2<'_, u32>>() {
        return triangles_from(a.as_array(), mesh);
    }
    if let Ok(a) = obj.extract::<PyReadonlyArray2<'_, i64>>() {
        return triangles_from(a.as_array(), mesh);
    }
    if let Ok(a) = obj.extract::<PyReadonlyArray2<'_, u64>>() {
        return triangles_from(a.as_array(), mesh);
    }
    // Narrower or non-native integers: widened by numpy (exactly; it raises
    // MemoryError itself if it cannot allocate).
    let wide = obj.call_method1("astype", (if kind == b'u' { "uint64" } else { "int64" },))?;
    if let Ok(a) = wide.extract::<PyReadonlyArray2<'_, i64>>() {
        return triangles_from(a.as_array(), mesh);
    }
    let a: PyReadonlyArray2<'_, u64> = wide.extract().map_err(|_| {
        invalid(
            "triangles",
            format!("mesh {mesh}: cannot read dtype {}", arr.dtype()),
        )
    })?;
    triangles_from(a.as_array(), mesh)
}

/// One `(4, 4)` float64 pose.
fn pose(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Pose> {
    arrays::reject_masked(obj, name)?;
    let a: PyReadonlyArray2<'_, f64> = arrays::aligned(obj)?
        .extract()
        .map_err(|_| invalid(name, "expected a (4, 4) float64 array"))?;
    let v = a.as_array();
    if v.shape() != [4, 4] {
        return Err(invalid(
            name,
            format!("expected shape (4, 4), got {:?}", v.shape()),
        ));
    }
    Ok(std::array::from_fn(|r| std::array::from_fn(|c| v[[r, c]])))
}

/// An `(M, 4, 4)` float64 stack of poses.
fn pose_stack(obj: &Bound<'_, PyAny>, name: &str) -> PyResult<Vec<Pose>> {
    arrays::reject_masked(obj, name)?;
    let a: PyReadonlyArray3<'_, f64> = arrays::aligned(obj)?
        .extract()
        .map_err(|_| invalid(name, "expected an (M, 4, 4) float64 array"))?;
    let v = a.as_array();
    if v.shape()[1..] != [4, 4] {
        return Err(invalid(
            name,
            format!("expected shape (M, 4, 4), got {:?}", v.shape()),
        ));
    }
    let mut out = arrays::try_vec(v.shape()[0], name, "the copy")?;
    out.extend(
        (0..v.shape()[0]).map(|m| std::array::from_fn(|r| std::array::from_fn(|c| v[[m, r, c]]))),
    );
    Ok(out)
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<RenderScene>()?;
    Ok(())
}
