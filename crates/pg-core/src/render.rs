//! Ray-cast rendering of triangle meshes into a pinhole depth camera.
//!
//! A [`Scene`] owns one bounding-volume hierarchy per mesh (parry3d's
//! [`TriMesh`], built once in [`Scene::new`]) in the mesh's own model frame.
//! Each render takes a rigid pose per mesh (`world_from_mesh`) and a camera
//! (`camera_from_world` + pinhole intrinsics), so one scene renders many
//! camera poses — and moved objects — without rebuilding anything.
//!
//! Conventions (the RealSense/Open3D ones used by [`crate::depth`]): camera
//! frame in metres, x right, y down, z forward. The ray of pixel `(u, v)`
//! goes through the point `((u - cx) / fx, (v - cy) / fy, 1)`, i.e. through
//! the integer pixel coordinate, exactly the inverse of
//! [`crate::depth::depth_to_points`], so back-projecting a rendered depth
//! image gives points on the surface. Because that direction has z = 1, the
//! ray parameter at the hit *is* the z-depth (distance along the optical
//! axis, not along the ray).
//!
//! Algorithm: for each mesh the camera-frame bounding box is projected to a
//! pixel rectangle (the whole image if the box reaches behind the camera);
//! each pixel then casts its ray only into meshes whose rectangle contains
//! it, in the mesh's local frame (the camera axes are mapped into each mesh
//! frame once per render, so a pixel's local ray costs six multiply-adds),
//! passing the nearest hit so far as the maximum time of impact so farther
//! BVHs are pruned at their root. The traversal is parry's best-first
//! [`Bvh::find_best`](parry3d::partitioning::Bvh::find_best) with a slab
//! test on a precomputed inverse direction and a two-sided Moller-Trumbore
//! triangle test (Moller & Trumbore, "Fast, minimum storage ray-triangle
//! intersection", JGT 1997) — several times faster than parry's generic
//! `RayCast` path. Rows run in parallel with rayon; every pixel is
//! independent, so the output does not depend on the number of threads.
//!
//! [`Scene::shadow_mask`] models the stereo occlusion of an active stereo
//! camera: a pixel whose surface point cannot be seen from a second centre
//! (the D435's right imager, 50 mm along camera +x) gets no depth. It casts
//! a segment from that centre to each surface point and reports any
//! occluder closer than the point (minus a tolerance that absorbs f32
//! round-off at the point's own surface), stopping at the first one. A mesh
//! is only tested when its projection into a camera at the second centre
//! contains the point's projection (the segment is that camera's ray), the
//! same exact culling as the render.
//!
//! Cancellation: [`Scene::render_cancellable`] and
//! [`Scene::shadow_mask_cancellable`] test a flag before each row and
//! return [`PgError::Cancelled`] once it is set, so a caller can stop a
//! render that takes long (a big image of a triangle soup, whose BVH prunes
//! little: seconds per megapixel) — the Python bindings set it on Ctrl-C.
//!
//! Complexity: building is O(T log T) per mesh of T triangles; a render is
//! O(W H (log T + M)) for M meshes (BVH descent per candidate mesh), memory
//! O(W H). Degenerate cases: empty meshes and out-of-range indices are
//! rejected; meshes entirely behind the camera are never hit; a pose must be
//! rigid (orthonormal rotation, last row `0 0 0 1`), scaling belongs in the
//! vertices.

use std::sync::atomic::{AtomicBool, Ordering};

use crate::depth::Intrinsics;
use crate::{PgError, Point3, Result};

/// Largest image [`RenderScene::render`] makes: 2^26 pixels (8192 x 8192),
/// 2.4 GB of output.
pub const MAX_RENDER_PIXELS: usize = 1 << 26;
use parry3d::math::{Isometry, Point, Real, Vector};
use parry3d::na::{Matrix3, Rotation3, Translation3, UnitQuaternion};
use parry3d::partitioning::{BvhLeafCost, BvhNode, TraversalAction};
use parry3d::shape::TriMesh;
use rayon::prelude::*;

/// A rigid transform as a row-major 4x4 matrix (`m[row][col]`), metres.
pub type Pose = [[f64; 4]; 4];

/// Largest deviation from orthonormality accepted in a pose's rotation.
const ROTATION_TOLERANCE: f64 = 1e-4;

/// A pinhole camera: intrinsics and where it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Image size and pinhole parameters (pixels).
    pub intrinsics: Intrinsics,
    /// Maps world points into the camera frame (x right, y down, z forward).
    pub camera_from_world: Pose,
}

/// What each pixel sees; every buffer is row-major `height x width`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Rendering {
    pub width: u32,
    pub height: u32,
    /// z-depth in metres along the optical axis; 0 where the ray hits nothing.
    pub depth_m: Vec<f32>,
    /// Index of the hit mesh in the scene; -1 where nothing is hit.
    pub mesh_id: Vec<i32>,
    /// Index of the hit triangle within its mesh; -1 where nothing is hit.
    pub triangle_id: Vec<i32>,
    /// Unit surface normal of the hit triangle in the camera frame, turned to
    /// face the camera (triangles are two-sided); zero where nothing is hit.
    pub normal_cam: Vec<[f32; 3]>,
    /// Barycentric coordinates `(w0, w1, w2)` of the hit point with respect
    /// to the triangle's vertices `(i0, i1, i2)`; zero where nothing is hit.
    pub barycentric: Vec<[f32; 3]>,
}

/// A set of triangle meshes with their BVHs, built once, rendered many times.
#[derive(Debug, Clone)]
pub struct Scene {
    meshes: Vec<TriMesh>,
}

/// One mesh for [`Scene::new`]: vertices in its model frame (metres) and
/// counter-clockwise-or-not triangles (rendering is two-sided).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MeshData {
    pub vertices: Vec<Point3>,
    pub triangles: Vec<[u32; 3]>,
}

/// Per-render state of one mesh: where it is relative to the camera and
/// which pixels it can cover.
struct Placed<'a> {
    /// Position of the mesh in the scene (the `mesh_id` it renders as).
    index: i32,
    mesh: &'a TriMesh,
    camera_from_mesh: Isometry<Real>,
    camera_from_mesh64: Isometry<f64>,
    /// Camera centre in the mesh's frame: the origin of every local ray.
    origin_local: Point<Real>,
    /// Camera axes in the mesh's frame: the local ray of camera direction
    /// `(x, y, 1)` is `x * axis_x + y * axis_y + axis_z` (no per-pixel rotation).
    axis_x: Vector<Real>,
    axis_y: Vector<Real>,
    axis_z: Vector<Real>,
    /// Inclusive pixel rectangle `[u0, u1] x [v0, v1]`; empty if u0 > u1.
    u0: i64,
    u1: i64,
    v0: i64,
    v1: i64,
}

#[derive(Clone, Copy)]
struct Hit {
    depth_m: f32,
    mesh_id: i32,
    triangle_id: i32,
    normal_cam: [f32; 3],
    barycentric: [f32; 3],
}

impl Scene {
    /// Build one BVH per mesh.
    ///
    /// # Errors
    /// [`PgError::InvalidArgument`] for an empty scene, a mesh without
    /// triangles, a non-finite vertex, or a triangle index out of range
    /// (`arg` names the mesh by position in the message).
    pub fn new(meshes: Vec<MeshData>) -> Result<Self> {
        if meshes.is_empty() {
            return Err(PgError::invalid(
                "meshes",
                "a scene needs at least one mesh",
            ));
        }
        let meshes = meshes
            .into_iter()
            .enumerate()
            .map(|(i, m)| build_mesh(i, m))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { meshes })
    }

    /// Number of meshes.
    pub fn len(&self) -> usize {
        self.meshes.len()
    }

    /// Always false: [`Scene::new`] rejects empty scenes.
    pub fn is_empty(&self) -> bool {
        self.meshes.is_empty()
    }

    /// Triangle count of each mesh, in scene order.
    pub fn triangle_counts(&self) -> Vec<usize> {
        self.meshes.iter().map(|m| m.indices().len()).collect()
    }

    /// Render depth, mesh and triangle ids, normals and barycentric
    /// coordinates for every pixel. `world_from_mesh[i]` places mesh `i`.
    ///
    /// # Errors
    /// [`PgError::Shape`] if there is not one pose per mesh;
    /// [`PgError::InvalidArgument`] for bad intrinsics or a non-rigid pose.
    pub fn render(&self, world_from_mesh: &[Pose], camera: &Camera) -> Result<Rendering> {
        self.render_cancellable(world_from_mesh, camera, &AtomicBool::new(false))
    }

    /// [`Scene::render`], stopping with [`PgError::Cancelled`] once `cancel`
    /// is set (tested before each row; the rows in flight finish).
    ///
    /// # Errors
    /// As [`Scene::render`], and [`PgError::Cancelled`].
    pub fn render_cancellable(
        &self,
        world_from_mesh: &[Pose],
        camera: &Camera,
        cancel: &AtomicBool,
    ) -> Result<Rendering> {
        let intr = &camera.intrinsics;
        intr.validate()?;
        if intr.pixel_count() > MAX_RENDER_PIXELS {
            // 36 bytes of output per pixel: past this it is a typo, and an
            // allocation that fails aborts the process.
            return Err(PgError::invalid(
                "intrinsics",
                format!(
                    "image of {}x{} pixels is larger than the {MAX_RENDER_PIXELS}-pixel limit",
                    intr.width, intr.height
                ),
            ));
        }
        let placed = self.place(world_from_mesh, camera)?;
        let (w, h) = (intr.width as usize, intr.height as usize);
        let n = w * h;
        let mut r = Rendering {
            width: intr.width,
            height: intr.height,
            depth_m: vec![0.0; n],
            mesh_id: vec![-1; n],
            triangle_id: vec![-1; n],
            normal_cam: vec![[0.0; 3]; n],
            barycentric: vec![[0.0; 3]; n],
        };
        let (fx, fy, cx, cy) = (intr.fx, intr.fy, intr.cx, intr.cy);
        // One zipped parallel iterator over the rows of all five outputs, so
        // each pixel writes its results in place.
        r.depth_m
            .par_chunks_mut(w)
            .zip(r.mesh_id.par_chunks_mut(w))
            .zip(r.triangle_id.par_chunks_mut(w))
            .zip(r.normal_cam.par_chunks_mut(w))
            .zip(r.barycentric.par_chunks_mut(w))
            .enumerate()
            .with_min_len(crate::par_min_len(1))
            .for_each(|(v, ((((depth, mesh), tri), normal), bary))| {
                if cancel.load(Ordering::Relaxed) {
                    return;
                }
                let y = ((v as f64 - cy) / fy) as Real;
                let vi = v as i64;
                // Meshes whose pixel rectangle spans this row, checked per pixel below.
                let in_row: Vec<&Placed<'_>> =
                    placed.iter().filter(|p| p.v0 <= vi && vi <= p.v1).collect();
                if in_row.is_empty() {
                    return;
                }
                for u in 0..w {
                    let x = ((u as f64 - cx) / fx) as Real;
                    if let Some(hit) = nearest_hit(&in_row, u as i64, x, y) {
                        depth[u] = hit.depth_m;
                        mesh[u] = hit.mesh_id;
                        tri[u] = hit.triangle_id;
                        normal[u] = hit.normal_cam;
                        bary[u] = hit.barycentric;
                    }
                }
            });
        if cancel.load(Ordering::Relaxed) {
            return Err(PgError::Cancelled { stage: "render" });
        }
        Ok(r)
    }

    /// Stereo-occlusion shadow: `true` for every pixel with depth whose
    /// surface point (back-projected from `depth_m`) is hidden from
    /// `centre_cam` (a point in the camera frame, e.g. the right imager at
    /// `[0.05, 0, 0]`) by any mesh closer than the point minus `tolerance_m`.
    /// Pixels without depth (0 or non-finite) are `false`.
    ///
    /// # Errors
    /// [`PgError::Shape`] if `depth_m` is not `width * height` or there is
    /// not one pose per mesh; [`PgError::InvalidArgument`] for bad
    /// intrinsics, a non-rigid pose, a non-finite centre or a negative or
    /// non-finite tolerance.
    pub fn shadow_mask(
        &self,
        world_from_mesh: &[Pose],
        camera: &Camera,
        depth_m: &[f32],
        centre_cam: [f64; 3],
        tolerance_m: f64,
    ) -> Result<Vec<bool>> {
        self.shadow_mask_cancellable(
            world_from_mesh,
            camera,
            depth_m,
            centre_cam,
            tolerance_m,
            &AtomicBool::new(false),
        )
    }

    /// [`Scene::shadow_mask`], stopping with [`PgError::Cancelled`] once
    /// `cancel` is set (tested before each row).
    ///
    /// # Errors
    /// As [`Scene::shadow_mask`], and [`PgError::Cancelled`].
    pub fn shadow_mask_cancellable(
        &self,
        world_from_mesh: &[Pose],
        camera: &Camera,
        depth_m: &[f32],
        centre_cam: [f64; 3],
        tolerance_m: f64,
        cancel: &AtomicBool,
    ) -> Result<Vec<bool>> {
        let intr = &camera.intrinsics;
        intr.validate()?;
        if depth_m.len() != intr.pixel_count() {
            return Err(PgError::shape(
                "depth_m",
                format!("{}x{} pixels (from intrinsics)", intr.height, intr.width),
                depth_m.len(),
            ));
        }
        if !centre_cam.iter().all(|c| c.is_finite()) {
            return Err(PgError::invalid(
                "centre_cam",
                format!("must be finite, got {centre_cam:?}"),
            ));
        }
        if !(tolerance_m.is_finite() && tolerance_m >= 0.0) {
            return Err(PgError::invalid(
                "tolerance_m",
                format!("must be finite and >= 0, got {tolerance_m}"),
            ));
        }
        let placed = self.place(world_from_mesh, camera)?;
        // The segment from the second centre to a surface point is a ray of
        // a camera at that centre (same orientation and intrinsics), so a
        // mesh can only block it if the mesh's projection in that camera
        // contains the point's projection: the same screen-space culling as
        // `render`, exact and conservative.
        let shift = Translation3::new(-centre_cam[0], -centre_cam[1], -centre_cam[2]);
        let second: Vec<(&Placed<'_>, Point<Real>, [f64; 4])> = placed
            .iter()
            .filter_map(|p| {
                let bounds = projected_bounds(p.mesh, &(shift * p.camera_from_mesh64), intr)?;
                let c = Point::new(
                    centre_cam[0] as Real,
                    centre_cam[1] as Real,
                    centre_cam[2] as Real,
                );
                Some((p, p.camera_from_mesh.inverse_transform_point(&c), bounds))
            })
            .collect();
        let (w, h) = (intr.width as usize, intr.height as usize);
        let (fx, fy, cx, cy) = (intr.fx, intr.fy, intr.cx, intr.cy);
        let mut mask = vec![false; w * h];
        mask.par_chunks_mut(w)
            .zip(depth_m.par_chunks(w))
            .enumerate()
            .with_min_len(crate::par_min_len(1))
            .for_each(|(v, (row, depth_row))| {
                if cancel.load(Ordering::Relaxed) {
                    return;
                }
                let y = (v as f64 - cy) / fy;
                for (u, (out, &z)) in row.iter_mut().zip(depth_row).enumerate() {
                    if !(z.is_finite() && z > 0.0) {
                        continue;
                    }
                    let z = z as f64;
                    let x = (u as f64 - cx) / fx;
                    let seg = [
                        x * z - centre_cam[0],
                        y * z - centre_cam[1],
                        z - centre_cam[2],
                    ];
                    let len = (seg[0] * seg[0] + seg[1] * seg[1] + seg[2] * seg[2]).sqrt();
                    if len <= tolerance_m || seg[2] <= 0.0 {
                        continue;
                    }
                    // Where the point projects in the second camera.
                    let (u2, v2) = (fx * seg[0] / seg[2] + cx, fy * seg[1] / seg[2] + cy);
                    // The ray's parameter runs 0..1 from the centre to the point.
                    let max_toi = (1.0 - tolerance_m / len) as Real;
                    let (xr, yr, zr) = (x as Real, y as Real, z as Real);
                    *out = second.iter().any(|(p, origin, b)| {
                        if u2 < b[0] || u2 > b[1] || v2 < b[2] || v2 > b[3] {
                            return false;
                        }
                        // Surface point in the mesh frame, without a per-pixel rotation.
                        let target =
                            p.origin_local + (p.axis_x * xr + p.axis_y * yr + p.axis_z) * zr;
                        any_hit(p.mesh, &LocalRay::new(*origin, target - origin), max_toi)
                    });
                }
            });
        if cancel.load(Ordering::Relaxed) {
            return Err(PgError::Cancelled {
                stage: "shadow_mask",
            });
        }
        Ok(mask)
    }

    /// Check the poses and compute each mesh's camera-relative placement
    /// and pixel rectangle.
    fn place(&self, world_from_mesh: &[Pose], camera: &Camera) -> Result<Vec<Placed<'_>>> {
        if world_from_mesh.len() != self.meshes.len() {
            return Err(PgError::shape(
                "world_from_mesh",
                format!("{} poses (one per mesh)", self.meshes.len()),
                world_from_mesh.len(),
            ));
        }
        let camera_from_world = rigid(&camera.camera_from_world, "camera_from_world")?;
        self.meshes
            .iter()
            .zip(world_from_mesh)
            .zip(0i32..)
            .map(|((mesh, pose), index)| {
                let world_from_mesh = rigid(pose, "world_from_mesh")?;
                let camera_from_mesh64 = camera_from_world * world_from_mesh;
                let camera_from_mesh: Isometry<Real> = camera_from_mesh64.cast::<Real>();
                let origin_local = camera_from_mesh.inverse_transform_point(&Point::origin());
                let [axis_x, axis_y, axis_z] = [Vector::x(), Vector::y(), Vector::z()]
                    .map(|a| camera_from_mesh.inverse_transform_vector(&a));
                let (u0, u1, v0, v1) = pixel_rect(mesh, &camera_from_mesh64, &camera.intrinsics);
                Ok(Placed {
                    index,
                    mesh,
                    camera_from_mesh,
                    camera_from_mesh64,
                    origin_local,
                    axis_x,
                    axis_y,
                    axis_z,
                    u0,
                    u1,
                    v0,
                    v1,
                })
            })
            .collect()
    }
}

/// A ray in a mesh's frame with its precomputed inverse direction (for the
/// slab test at every BVH node).
struct LocalRay {
    origin: Point<Real>,
    dir: Vector<Real>,
    inv_dir: Vector<Real>,
}

impl LocalRay {
    #[inline]
    fn new(origin: Point<Real>, dir: Vector<Real>) -> Self {
        // A zero component gives +-inf, which the slab test handles.
        Self {
            origin,
            dir,
            inv_dir: Vector::new(1.0 / dir.x, 1.0 / dir.y, 1.0 / dir.z),
        }
    }
}

/// Entry parameter of the ray into a BVH node's box, clipped to
/// `[0, best]`; `Real::MAX` when it misses (parry's generic AABB ray cast is
/// several times slower than this specialised slab test).
#[inline(always)]
fn slab(node: &BvhNode, r: &LocalRay, best: Real) -> Real {
    let (mins, maxs) = (node.mins(), node.maxs());
    let (mut t0, mut t1): (Real, Real) = (0.0, best);
    for k in 0..3 {
        let a = (mins[k] - r.origin[k]) * r.inv_dir[k];
        let b = (maxs[k] - r.origin[k]) * r.inv_dir[k];
        // `max`/`min` ignore the NaN of a ray lying in a slab's plane.
        t0 = t0.max(a.min(b));
        t1 = t1.min(a.max(b));
    }
    if t0 <= t1 {
        t0
    } else {
        Real::MAX
    }
}

/// A ray-triangle intersection: parameter `t` and barycentrics `(u, v)` of
/// the hit `a + u (b - a) + v (c - a)`.
#[derive(Clone, Copy)]
struct TriHit {
    t: Real,
    u: Real,
    v: Real,
}

impl BvhLeafCost for TriHit {
    #[inline(always)]
    fn cost(&self) -> Real {
        self.t
    }
}

/// Two-sided Moller-Trumbore, for `0 < t < max_toi`.
#[inline(always)]
fn ray_triangle(mesh: &TriMesh, tri: u32, r: &LocalRay, max_toi: Real) -> Option<TriHit> {
    let idx = mesh.indices()[tri as usize];
    let v = mesh.vertices();
    let a = v[idx[0] as usize];
    let e1 = v[idx[1] as usize] - a;
    let e2 = v[idx[2] as usize] - a;
    let p = r.dir.cross(&e2);
    let det = e1.dot(&p);
    if det.abs() < Real::MIN_POSITIVE {
        return None;
    }
    let inv = 1.0 / det;
    let s = r.origin - a;
    let u = s.dot(&p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(&e1);
    let w = r.dir.dot(&q) * inv;
    if w < 0.0 || u + w > 1.0 {
        return None;
    }
    let t = e2.dot(&q) * inv;
    (t > 0.0 && t < max_toi).then_some(TriHit { t, u, v: w })
}

/// Nearest triangle hit by `r` in `mesh` closer than `max_toi`.
#[inline]
fn cast(mesh: &TriMesh, r: &LocalRay, max_toi: Real) -> Option<(u32, TriHit)> {
    mesh.bvh().find_best(
        max_toi,
        |node: &BvhNode, best| slab(node, r, best),
        |tri, best| ray_triangle(mesh, tri, r, best),
    )
}

/// Whether anything in `mesh` is hit by `r` closer than `max_toi` (stops at
/// the first such triangle).
#[inline]
fn any_hit(mesh: &TriMesh, r: &LocalRay, max_toi: Real) -> bool {
    let mut hit = false;
    mesh.bvh().traverse(|node: &BvhNode| {
        if slab(node, r, max_toi) == Real::MAX {
            return TraversalAction::Prune;
        }
        if let Some(tri) = node.leaf_data() {
            if ray_triangle(mesh, tri, r, max_toi).is_some() {
                hit = true;
                return TraversalAction::EarlyExit;
            }
        }
        TraversalAction::Continue
    });
    hit
}

/// The nearest hit of the camera ray through `(x, y, 1)` among `candidates`.
#[inline]
fn nearest_hit(candidates: &[&Placed<'_>], u: i64, x: Real, y: Real) -> Option<Hit> {
    // (mesh, triangle, hit, local ray direction) of the nearest hit so far.
    let mut best: Option<(&Placed<'_>, u32, TriHit, Vector<Real>)> = None;
    let mut best_toi = Real::MAX;
    for p in candidates {
        if u < p.u0 || u > p.u1 {
            continue;
        }
        let dir = p.axis_x * x + p.axis_y * y + p.axis_z;
        let ray = LocalRay::new(p.origin_local, dir);
        if let Some((tri, hit)) = cast(p.mesh, &ray, best_toi) {
            best_toi = hit.t;
            best = Some((p, tri, hit, dir));
        }
    }
    let (p, tri, hit, dir) = best?;
    let tr = p.mesh.triangle(tri);
    let mut n = (tr.b - tr.a).cross(&(tr.c - tr.a));
    let len = n.norm();
    if len > 0.0 {
        n /= len;
    }
    // Two-sided: the normal that faces the camera.
    if n.dot(&dir) > 0.0 {
        n = -n;
    }
    let n_cam = p.camera_from_mesh.rotation * n;
    Some(Hit {
        depth_m: hit.t,
        mesh_id: p.index,
        triangle_id: tri as i32,
        normal_cam: [n_cam.x, n_cam.y, n_cam.z],
        barycentric: [1.0 - hit.u - hit.v, hit.u, hit.v],
    })
}

fn build_mesh(i: usize, m: MeshData) -> Result<TriMesh> {
    if m.triangles.is_empty() {
        return Err(PgError::invalid(
            "meshes",
            format!("mesh {i} has no triangles"),
        ));
    }
    if let Some(k) = m
        .vertices
        .iter()
        .position(|p| !p.iter().all(|c| c.is_finite()))
    {
        return Err(PgError::invalid(
            "meshes",
            format!("mesh {i}: vertex {k} is not finite: {:?}", m.vertices[k]),
        ));
    }
    let n = m.vertices.len();
    if let Some(t) = m
        .triangles
        .iter()
        .position(|t| t.iter().any(|&k| k as usize >= n))
    {
        return Err(PgError::invalid(
            "meshes",
            format!(
                "mesh {i}: triangle {t} {:?} indexes past its {n} vertices",
                m.triangles[t]
            ),
        ));
    }
    let vertices = m
        .vertices
        .into_iter()
        .map(|p| Point::new(p[0], p[1], p[2]))
        .collect();
    TriMesh::new(vertices, m.triangles)
        .map_err(|e| PgError::invalid("meshes", format!("mesh {i}: {e}")))
}

/// A row-major 4x4 rigid transform as an f64 isometry.
fn rigid(m: &Pose, arg: &'static str) -> Result<Isometry<f64>> {
    if !m.iter().flatten().all(|c| c.is_finite()) {
        return Err(PgError::invalid(arg, "pose has a non-finite entry"));
    }
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(PgError::invalid(
            arg,
            format!("last row must be [0, 0, 0, 1], got {:?}", m[3]),
        ));
    }
    let r = Matrix3::new(
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    );
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > ROTATION_TOLERANCE || r.determinant() <= 0.0 {
        return Err(PgError::invalid(
            arg,
            format!(
                "rotation must be orthonormal with determinant +1 (deviation {err:.2e}, det {:.4})",
                r.determinant()
            ),
        ));
    }
    let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Ok(Isometry::from_parts(
        Translation3::new(m[0][3], m[1][3], m[2][3]),
        rotation,
    ))
}

/// Bounds `[u_lo, u_hi, v_lo, v_hi]` (continuous pixel coordinates) of the
/// projection of the mesh's bounding box through a pinhole at the origin of
/// `camera_from_mesh`'s target frame: `None` when the box is entirely
/// behind the camera, unbounded when it reaches the centre plane (the
/// projection is unbounded there).
fn projected_bounds(
    mesh: &TriMesh,
    camera_from_mesh: &Isometry<f64>,
    intr: &Intrinsics,
) -> Option<[f64; 4]> {
    let aabb = mesh.local_aabb();
    let corners: Vec<parry3d::na::Point3<f64>> = aabb
        .vertices()
        .iter()
        .map(|c| camera_from_mesh * parry3d::na::Point3::new(c.x as f64, c.y as f64, c.z as f64))
        .collect();
    if corners.iter().all(|c| c.z <= 0.0) {
        return None;
    }
    if corners.iter().any(|c| c.z <= 1e-6) {
        return Some([
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
        ]);
    }
    let mut b = [f64::MAX, f64::MIN, f64::MAX, f64::MIN];
    for c in &corners {
        let u = intr.fx * c.x / c.z + intr.cx;
        let v = intr.fy * c.y / c.z + intr.cy;
        b = [b[0].min(u), b[1].max(u), b[2].min(v), b[3].max(v)];
    }
    // One pixel of slack absorbs the f32 round-off of the bounding box.
    Some([b[0] - 1.0, b[1] + 1.0, b[2] - 1.0, b[3] + 1.0])
}

/// Inclusive integer pixel rectangle covering [`projected_bounds`], clamped
/// to the image (empty, u0 > u1, when the mesh cannot be seen).
fn pixel_rect(
    mesh: &TriMesh,
    camera_from_mesh: &Isometry<f64>,
    intr: &Intrinsics,
) -> (i64, i64, i64, i64) {
    let (w, h) = (intr.width as i64, intr.height as i64);
    let Some(b) = projected_bounds(mesh, camera_from_mesh, intr) else {
        return (1, 0, 1, 0);
    };
    let clamp = |x: f64, hi: i64| x.clamp(-1.0, hi as f64) as i64;
    (
        clamp(b[0].floor(), w),
        clamp(b[1].ceil(), w),
        clamp(b[2].floor(), h),
        clamp(b[3].ceil(), h),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const IDENTITY: Pose = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];

    fn translation(x: f64, y: f64, z: f64) -> Pose {
        let mut m = IDENTITY;
        m[0][3] = x;
        m[1][3] = y;
        m[2][3] = z;
        m
    }

    fn camera(w: u32, h: u32, f: f64) -> Camera {
        Camera {
            intrinsics: Intrinsics::new(w, h, f, f, (w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0)
                .unwrap(),
            camera_from_world: IDENTITY,
        }
    }

    /// Unit icosphere subdivided `levels` times, scaled to `radius`.
    fn icosphere(radius: f32, levels: u32) -> MeshData {
        let t = (1.0 + 5f32.sqrt()) / 2.0;
        let mut v: Vec<Point3> = vec![
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ];
        let mut f: Vec<[u32; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..levels {
            let mut mids = std::collections::HashMap::new();
            let mut mid = |a: u32, b: u32, v: &mut Vec<Point3>| -> u32 {
                *mids.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    let (p, q) = (v[a as usize], v[b as usize]);
                    v.push([
                        (p[0] + q[0]) / 2.0,
                        (p[1] + q[1]) / 2.0,
                        (p[2] + q[2]) / 2.0,
                    ]);
                    (v.len() - 1) as u32
                })
            };
            let mut next = Vec::with_capacity(f.len() * 4);
            for [a, b, c] in f {
                let (ab, bc, ca) = (mid(a, b, &mut v), mid(b, c, &mut v), mid(c, a, &mut v));
                next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
            }
            f = next;
        }
        let vertices = v
            .into_iter()
            .map(|p| {
                let n = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                [p[0] / n * radius, p[1] / n * radius, p[2] / n * radius]
            })
            .collect();
        MeshData {
            vertices,
            triangles: f,
        }
    }

    /// A square of side `size` in the z = 0 plane of its frame.
    fn square(size: f32) -> MeshData {
        let s = size / 2.0;
        MeshData {
            vertices: vec![[-s, -s, 0.0], [s, -s, 0.0], [s, s, 0.0], [-s, s, 0.0]],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    fn back_project(cam: &Camera, r: &Rendering, i: usize) -> [f64; 3] {
        let intr = &cam.intrinsics;
        let (u, v) = ((i % r.width as usize) as f64, (i / r.width as usize) as f64);
        let z = r.depth_m[i] as f64;
        [(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z]
    }

    #[test]
    fn sphere_points_lie_on_the_sphere() {
        let radius = 0.05f64;
        let scene = Scene::new(vec![icosphere(radius as f32, 4)]).unwrap();
        let centre = [0.02, -0.01, 0.4];
        let cam = camera(160, 120, 150.0);
        let r = scene
            .render(&[translation(centre[0], centre[1], centre[2])], &cam)
            .unwrap();
        // Flat facets sit inside the sphere by at most the sagitta of a
        // facet (edge ~ 3.96 deg of arc at level 4): r (1 - cos(edge)) bound.
        let sagitta = radius * (1.0 - (4.0f64.to_radians()).cos());
        let mut hits = 0;
        for i in 0..r.depth_m.len() {
            if r.mesh_id[i] < 0 {
                assert_eq!(r.depth_m[i], 0.0);
                assert_eq!(r.triangle_id[i], -1);
                continue;
            }
            hits += 1;
            let p = back_project(&cam, &r, i);
            let d = ((p[0] - centre[0]).powi(2)
                + (p[1] - centre[1]).powi(2)
                + (p[2] - centre[2]).powi(2))
            .sqrt();
            assert!(
                d <= radius + 1e-5 && d >= radius - sagitta - 1e-5,
                "pixel {i}: distance {d}"
            );
            // Normals face the camera and point away from the centre on a
            // convex body seen from outside.
            let n = r.normal_cam[i];
            let outward = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
            assert!(
                (n[0] as f64 * outward[0] + n[1] as f64 * outward[1] + n[2] as f64 * outward[2])
                    > 0.0
            );
            let b = r.barycentric[i];
            assert!(
                b.iter().all(|&w| (-1e-4..=1.0 + 1e-4).contains(&w))
                    && (b[0] + b[1] + b[2] - 1.0).abs() < 1e-4
            );
        }
        // The silhouette: a disc of angular radius asin(r / dist) ~ 0.125 rad.
        let dist = (centre[0] * centre[0] + centre[1] * centre[1] + centre[2] * centre[2]).sqrt();
        let disc_px = std::f64::consts::PI * (150.0 * (radius / dist).asin()).powi(2);
        assert!(
            (hits as f64 - disc_px).abs() / disc_px < 0.05,
            "hits {hits} vs {disc_px}"
        );
    }

    #[test]
    fn tilted_plane_depth_is_analytic() {
        // Plane through (0, 0, 1) with normal n; z along the pixel ray
        // through (x, y, 1) is n.p0 / n.(x, y, 1).
        let (a, b) = (0.3f64, -0.2f64);
        let (ca, sa, cb, sb) = (a.cos(), a.sin(), b.cos(), b.sin());
        // Rotation about x by a, then about y by b.
        let r = [
            [cb, sa * sb, ca * sb],
            [0.0, ca, -sa],
            [-sb, sa * cb, ca * cb],
        ];
        let pose = [
            [r[0][0], r[0][1], r[0][2], 0.0],
            [r[1][0], r[1][1], r[1][2], 0.0],
            [r[2][0], r[2][1], r[2][2], 1.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let n = [r[0][2], r[1][2], r[2][2]];
        let cam = camera(64, 48, 60.0);
        let scene = Scene::new(vec![square(10.0)]).unwrap();
        let out = scene.render(&[pose], &cam).unwrap();
        for i in 0..out.depth_m.len() {
            let (u, v) = ((i % 64) as f64, (i / 64) as f64);
            let (x, y) = (
                (u - cam.intrinsics.cx) / 60.0,
                (v - cam.intrinsics.cy) / 60.0,
            );
            let z = n[2] / (n[0] * x + n[1] * y + n[2]);
            assert!(
                (out.depth_m[i] as f64 - z).abs() < 1e-5,
                "pixel {i}: {} vs {z}",
                out.depth_m[i]
            );
            assert_eq!(out.mesh_id[i], 0);
            assert!(out.triangle_id[i] == 0 || out.triangle_id[i] == 1);
        }
    }

    #[test]
    fn nearest_mesh_wins_and_camera_pose_is_applied() {
        let scene = Scene::new(vec![square(10.0), square(0.1)]).unwrap();
        // Camera 1 m above the world origin looking down (-z world): camera
        // z = -world z, camera y = -world y, x = x.
        let mut cam = camera(32, 32, 30.0);
        cam.camera_from_world = [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 1.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let out = scene
            .render(&[IDENTITY, translation(0.0, 0.0, 0.2)], &cam)
            .unwrap();
        let centre = 16 * 32 + 16;
        assert_eq!(out.mesh_id[centre], 1);
        assert!((out.depth_m[centre] - 0.8).abs() < 1e-6);
        assert_eq!(out.mesh_id[0], 0);
        assert!((out.depth_m[0] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn behind_the_camera_is_never_hit() {
        let scene = Scene::new(vec![square(10.0)]).unwrap();
        let out = scene
            .render(&[translation(0.0, 0.0, -1.0)], &camera(16, 16, 20.0))
            .unwrap();
        assert!(out.mesh_id.iter().all(|&m| m == -1));
        assert!(out.depth_m.iter().all(|&z| z == 0.0));
    }

    #[test]
    fn shadow_falls_beside_the_left_edge_of_a_foreground_object() {
        // A small square 0.5 m away in front of a wall at 1 m; the second
        // centre 50 mm to the right cannot see a band of the wall just left
        // of the square, of width B (1/z_fg - 1/z_bg) f = 0.05 * 1 * f px.
        let f = 200.0;
        let scene = Scene::new(vec![square(10.0), square(0.2)]).unwrap();
        let cam = camera(200, 100, f);
        let poses = [translation(0.0, 0.0, 1.0), translation(0.0, 0.0, 0.5)];
        let out = scene.render(&poses, &cam).unwrap();
        let mask = scene
            .shadow_mask(&poses, &cam, &out.depth_m, [0.05, 0.0, 0.0], 5e-4)
            .unwrap();
        let row = 50 * 200;
        let shadow: Vec<usize> = (0..200).filter(|&u| mask[row + u]).collect();
        assert!(!shadow.is_empty());
        // All shadow pixels are on the wall, immediately left of the square.
        let left_edge = (0..200).find(|&u| out.mesh_id[row + u] == 1).unwrap();
        assert!(shadow
            .iter()
            .all(|&u| out.mesh_id[row + u] == 0 && u < left_edge));
        assert_eq!(*shadow.last().unwrap(), left_edge - 1);
        let expected = 0.05 * (1.0 / 0.5 - 1.0 / 1.0) * f;
        assert!(
            (shadow.len() as f64 - expected).abs() <= 1.5,
            "{} vs {expected}",
            shadow.len()
        );
        // Nothing on the square itself, nothing on the right side.
        assert!((left_edge..200).all(|u| !mask[row + u]));
    }

    #[test]
    fn deterministic_across_thread_counts() {
        let scene = Scene::new(vec![icosphere(0.1, 3), square(2.0)]).unwrap();
        let cam = camera(80, 60, 70.0);
        let poses = [translation(0.0, 0.0, 0.6), translation(0.0, 0.0, 0.8)];
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let a = one.install(|| scene.render(&poses, &cam).unwrap());
        let b = scene.render(&poses, &cam).unwrap();
        assert_eq!(a, b);
    }

    #[test]
    fn a_set_cancel_flag_stops_a_render_and_an_unset_one_changes_nothing() {
        let scene = Scene::new(vec![icosphere(0.1, 3), square(2.0)]).unwrap();
        let cam = camera(80, 60, 70.0);
        let poses = [translation(0.0, 0.0, 0.6), translation(0.0, 0.0, 0.8)];
        let (unset, set) = (AtomicBool::new(false), AtomicBool::new(true));
        let full = scene.render(&poses, &cam).unwrap();
        assert_eq!(
            scene.render_cancellable(&poses, &cam, &unset).unwrap(),
            full
        );
        assert_eq!(
            scene.render_cancellable(&poses, &cam, &set),
            Err(PgError::Cancelled { stage: "render" })
        );
        let centre = [0.05, 0.0, 0.0];
        let mask = scene
            .shadow_mask(&poses, &cam, &full.depth_m, centre, 5e-4)
            .unwrap();
        let unset_mask = scene
            .shadow_mask_cancellable(&poses, &cam, &full.depth_m, centre, 5e-4, &unset)
            .unwrap();
        assert_eq!(unset_mask, mask);
        assert!(
            mask.iter().any(|&m| m),
            "the sphere casts no shadow on the square"
        );
        assert_eq!(
            scene.shadow_mask_cancellable(&poses, &cam, &full.depth_m, centre, 5e-4, &set),
            Err(PgError::Cancelled {
                stage: "shadow_mask"
            })
        );
    }

    #[test]
    fn bad_input_is_rejected() {
        assert!(Scene::new(vec![]).is_err());
        assert!(Scene::new(vec![MeshData {
            vertices: vec![[0.0; 3]; 3],
            triangles: vec![]
        }])
        .is_err());
        let oob = MeshData {
            vertices: vec![[0.0; 3]; 3],
            triangles: vec![[0, 1, 3]],
        };
        assert!(matches!(
            Scene::new(vec![oob]),
            Err(PgError::InvalidArgument { .. })
        ));
        let nan = MeshData {
            vertices: vec![[f32::NAN, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
            triangles: vec![[0, 1, 2]],
        };
        assert!(Scene::new(vec![nan]).is_err());
        let scene = Scene::new(vec![square(1.0)]).unwrap();
        let cam = camera(8, 8, 10.0);
        assert!(matches!(
            scene.render(&[], &cam),
            Err(PgError::Shape { .. })
        ));
        let mut scaled = IDENTITY;
        scaled[0][0] = 2.0;
        assert!(scene.render(&[scaled], &cam).is_err());
        let mut mirrored = IDENTITY;
        mirrored[0][0] = -1.0;
        assert!(scene.render(&[mirrored], &cam).is_err());
        assert!(scene
            .shadow_mask(&[IDENTITY], &cam, &[0.0; 3], [0.05, 0.0, 0.0], 1e-3)
            .is_err());
        assert!(scene
            .shadow_mask(&[IDENTITY], &cam, &[0.0; 64], [0.05, 0.0, 0.0], -1.0)
            .is_err());
        // Regression (fuzzing): 65536 x 65536 pixels asked for 150 GB, and
        // the failed allocation aborted the process.
        assert!(matches!(
            scene.render(&[IDENTITY], &camera(65536, 65536, 10.0)),
            Err(PgError::InvalidArgument {
                arg: "intrinsics",
                ..
            })
        ));
    }
}
