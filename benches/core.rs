//! Criterion benchmarks of every pg-core stage and of the whole chain, on
//! one thread.
//!
//! The input is a synthetic 848x480 D435-like depth frame made here: a table
//! seen from 30 cm above at a 50 deg pitch, with three boxes and two spheres
//! 0.3-0.6 m from the camera, D435 stereo noise (`RMS(z) = z^2 s / (fx B)`),
//! 1 % dropout and 1 mm quantisation — the scene of
//! `benches/synthetic_frame.py` (`DEFAULT_OBJECTS`), rendered with a
//! different noise stream.
//!
//! The chain is the pipeline's per-frame geometry: depth -> points (max 1 m)
//! -> 4 mm voxel down-sample -> RANSAC plane (1 cm, 1000 iterations) -> hull
//! of its inliers -> prism crop (1-50 cm above the table) -> DBSCAN (2 cm, 10
//! points) -> PCA box and plane-aligned box per cluster.
//!
//! Everything runs inside a 1-thread rayon pool, so the numbers are
//! single-core; then the voxel pass and the whole chain again in a 2-thread
//! pool (the voxel pass of a depth image is the stage that splits), and the
//! voxel pass once more in two bands from outside a pool, as from Python. The
//! allocator is mimalloc with the purge delay of the `pointgrasp` wheel.
//! `cargo bench -p pg-core` takes about a minute.

use criterion::{black_box, Criterion};
use pg_core::cluster::dbscan;
use pg_core::depth::{depth_to_points, DepthImage, DepthOptions, Intrinsics};
use pg_core::hull::plane_hull;
use pg_core::outlier::statistical_outlier_removal;
use pg_core::pca::{pca_box, plane_aligned_box};
use pg_core::plane::{segment_plane, PlaneOptions};
use pg_core::prism::{prism_crop, PrismOptions};
use pg_core::voxel::{depth_to_voxels_in, voxel_down_sample, Bands, DepthVoxels};
use pg_core::Point3;
use rand_core::{RngCore, SeedableRng};
use rand_pcg::Pcg64;
use std::time::Duration;

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

type BoxError = Box<dyn std::error::Error + Send + Sync>;

const CAMERA_HEIGHT_M: f64 = 0.30;
const CAMERA_PITCH_DEG: f64 = 50.0;
const TABLE_HEIGHT_M: f64 = 0.72;
const TABLE_X_M: [f64; 2] = [-0.6, 0.6];
const TABLE_Y_M: [f64; 2] = [0.0, 1.0];
const STEREO_BASELINE_M: f64 = 0.050;
const SUBPIXEL_RMS_PX: f64 = 0.08;

const VOXEL_M: f64 = 0.004;
const MAX_DEPTH_M: f64 = 1.0;
const PRISM: PrismOptions = PrismOptions {
    min_height: 0.01,
    max_height: 0.5,
    margin: 0.0,
    noise_floor_per_m2: 0.0,
};
const DBSCAN_EPS_M: f64 = 0.02;
const DBSCAN_MIN_POINTS: usize = 10;

enum Object {
    /// Footprint centre (x, y), size (x, y, height), yaw about z.
    Box {
        xy: [f64; 2],
        size: [f64; 3],
        yaw: f64,
    },
    /// Centre (x, y) on the table, radius.
    Sphere { xy: [f64; 2], r: f64 },
}

/// `DEFAULT_OBJECTS` of `benches/synthetic_frame.py`.
const OBJECTS: [Object; 5] = [
    Object::Box {
        xy: [-0.12, 0.28],
        size: [0.08, 0.06, 0.12],
        yaw: 0.4,
    },
    Object::Box {
        xy: [0.10, 0.22],
        size: [0.10, 0.07, 0.05],
        yaw: -0.3,
    },
    Object::Box {
        xy: [0.02, 0.45],
        size: [0.06, 0.06, 0.15],
        yaw: 0.9,
    },
    Object::Sphere {
        xy: [-0.16, 0.45],
        r: 0.04,
    },
    Object::Sphere {
        xy: [0.18, 0.40],
        r: 0.03,
    },
];

type V3 = [f64; 3];

fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// First positive ray parameter of a hit with `obj` (world frame), if any.
fn hit(obj: &Object, o: V3, d: V3) -> Option<f64> {
    match *obj {
        Object::Box { xy, size, yaw } => {
            // Slab test in the box frame (rotated by -yaw about its footprint centre).
            let (c, s) = (yaw.cos(), yaw.sin());
            let rel = sub(o, [xy[0], xy[1], 0.0]);
            let ob = [c * rel[0] + s * rel[1], -s * rel[0] + c * rel[1], rel[2]];
            let db = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
            let lo = [-size[0] / 2.0, -size[1] / 2.0, 0.0];
            let hi = [size[0] / 2.0, size[1] / 2.0, size[2]];
            let (mut t_near, mut t_far) = (f64::NEG_INFINITY, f64::INFINITY);
            for k in 0..3 {
                if db[k] == 0.0 {
                    if ob[k] < lo[k] || ob[k] > hi[k] {
                        return None;
                    }
                    continue;
                }
                let (t1, t2) = ((lo[k] - ob[k]) / db[k], (hi[k] - ob[k]) / db[k]);
                t_near = t_near.max(t1.min(t2));
                t_far = t_far.min(t1.max(t2));
            }
            (t_near <= t_far && t_near > 0.0).then_some(t_near)
        }
        Object::Sphere { xy, r } => {
            let oc = sub(o, [xy[0], xy[1], r]);
            let (a, b) = (dot(d, d), dot(d, oc));
            let disc = b * b - a * (dot(oc, oc) - r * r);
            let t = (-b - disc.max(0.0).sqrt()) / a;
            (disc >= 0.0 && t > 0.0).then_some(t)
        }
    }
}

/// Standard normal deviate (Box-Muller; one of the pair is enough here).
fn gaussian(rng: &mut Pcg64) -> f64 {
    let u1 = ((rng.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A rendered uint16 (mm) frame and its intrinsics.
struct Frame {
    depth_mm: Vec<u16>,
    intr: Intrinsics,
}

fn render(width: u32, height: u32, seed: u64) -> Result<Frame, BoxError> {
    let f = if width as f64 / height as f64 > 1.5 {
        0.5 * width as f64
    } else {
        0.6 * width as f64
    };
    let intr = Intrinsics::new(
        width,
        height,
        f,
        f,
        (width as f64 - 1.0) / 2.0,
        (height as f64 - 1.0) / 2.0,
    )?;
    let t = CAMERA_PITCH_DEG.to_radians();
    // Camera axes in the world frame (z up, camera looking along +y).
    let x_c = [1.0, 0.0, 0.0];
    let z_c = [0.0, t.cos(), -t.sin()];
    let y_c = [0.0, -t.sin(), -t.cos()]; // z_c x x_c
    let cam = [0.0, 0.0, CAMERA_HEIGHT_M];
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut depth_mm = Vec::with_capacity(intr.pixel_count());
    for v in 0..height {
        for u in 0..width {
            let (dx, dy) = (
                (u as f64 - intr.cx) / intr.fx,
                (v as f64 - intr.cy) / intr.fy,
            );
            // Unit-z camera ray, so the ray parameter is the depth.
            let d: V3 = std::array::from_fn(|k| x_c[k] * dx + y_c[k] * dy + z_c[k]);
            let mut z = f64::INFINITY;
            if d[2] < 0.0 {
                let t_table = -cam[2] / d[2];
                let (hx, hy) = (cam[0] + t_table * d[0], cam[1] + t_table * d[1]);
                if (TABLE_X_M[0]..=TABLE_X_M[1]).contains(&hx)
                    && (TABLE_Y_M[0]..=TABLE_Y_M[1]).contains(&hy)
                {
                    z = t_table;
                }
                z = z.min((-TABLE_HEIGHT_M - cam[2]) / d[2]);
            }
            for obj in &OBJECTS {
                if let Some(t_obj) = hit(obj, cam, d) {
                    z = z.min(t_obj);
                }
            }
            let sigma = z * z * SUBPIXEL_RMS_PX / (intr.fx * STEREO_BASELINE_M);
            let noisy = z + sigma * gaussian(&mut rng);
            let dropped = rng.next_u32() < u32::MAX / 100;
            let mm = if z.is_finite() && !dropped {
                (noisy * 1000.0).round().clamp(0.0, 65535.0) as u16
            } else {
                0
            };
            depth_mm.push(mm);
        }
    }
    Ok(Frame { depth_mm, intr })
}

/// Every intermediate of the chain, so each stage can be benched on real input.
struct Stages {
    points: Vec<Point3>,
    down: Vec<Point3>,
    plane: [f64; 4],
    inliers: Vec<u32>,
    polygon: Vec<[f64; 2]>,
    objects: Vec<Point3>,
    clusters: Vec<Vec<Point3>>,
}

fn depth_opts() -> DepthOptions {
    DepthOptions {
        max_depth_m: MAX_DEPTH_M,
        ..DepthOptions::default()
    }
}

fn plane_opts() -> PlaneOptions {
    PlaneOptions {
        distance_threshold: 0.01,
        max_iterations: 1000,
        ..PlaneOptions::default()
    }
}

/// The frame's voxels (the bench's depth options and voxel), the voxel pass
/// spread as `bands` says ([`Bands::Pool`]: what `depth_to_voxels` does).
fn frame_voxels(frame: &Frame, bands: Bands) -> pg_core::Result<DepthVoxels> {
    let image = DepthImage::U16(black_box(&frame.depth_mm));
    depth_to_voxels_in(image, &frame.intr, &depth_opts(), VOXEL_M, false, bands)
}

/// The whole chain (depth to voxels in one pass, `depth_to_voxels`);
/// returns its intermediates, and the full cloud for the per-stage benches.
fn chain(frame: &Frame) -> pg_core::Result<Stages> {
    let down = frame_voxels(frame, Bands::Pool)?.points;
    let fit = segment_plane(&down, &plane_opts())?;
    let hull = plane_hull(&down, Some(&fit.inliers), &fit.plane)?;
    let crop = prism_crop(&down, &fit.plane, &hull.polygon, &PRISM)?;
    let objects: Vec<Point3> = crop.iter().map(|&i| down[i as usize]).collect();
    let labels = dbscan(&objects, DBSCAN_EPS_M, DBSCAN_MIN_POINTS)?;
    let mut clusters = vec![Vec::new(); labels.n_clusters];
    for (p, &l) in objects.iter().zip(&labels.labels) {
        if l >= 0 {
            clusters[l as usize].push(*p);
        }
    }
    for c in &clusters {
        black_box(pca_box(c)?);
        black_box(plane_aligned_box(c, &fit.plane)?);
    }
    Ok(Stages {
        points: Vec::new(),
        down,
        plane: fit.plane,
        inliers: fit.inliers,
        polygon: hull.polygon,
        objects,
        clusters,
    })
}

fn bench_all(c: &mut Criterion, frame: &Frame) -> Result<(), BoxError> {
    let mut s = chain(frame)?;
    s.points =
        depth_to_points(DepthImage::U16(&frame.depth_mm), &frame.intr, &depth_opts())?.points;
    eprintln!(
        "848x480 frame: {} points, {} after voxel, {} plane inliers, {}-gon hull, {} above the table, {} clusters",
        s.points.len(),
        s.down.len(),
        s.inliers.len(),
        s.polygon.len(),
        s.objects.len(),
        s.clusters.len()
    );
    let biggest = s
        .clusters
        .iter()
        .max_by_key(|c| c.len())
        .ok_or("no cluster in the synthetic frame")?;

    let mut g = c.benchmark_group("848x480");
    g.bench_function("depth_to_points", |b| {
        b.iter(|| {
            depth_to_points(
                DepthImage::U16(black_box(&frame.depth_mm)),
                &frame.intr,
                &depth_opts(),
            )
        })
    });
    g.bench_function("voxel_down_sample", |b| {
        b.iter(|| voxel_down_sample(black_box(&s.points), VOXEL_M))
    });
    g.bench_function("depth_to_voxels", |b| {
        b.iter(|| frame_voxels(frame, Bands::Pool))
    });
    g.bench_function("segment_plane", |b| {
        b.iter(|| segment_plane(black_box(&s.down), &plane_opts()))
    });
    g.bench_function("plane_hull", |b| {
        b.iter(|| plane_hull(black_box(&s.down), Some(&s.inliers), &s.plane))
    });
    g.bench_function("prism_crop", |b| {
        b.iter(|| prism_crop(black_box(&s.down), &s.plane, &s.polygon, &PRISM))
    });
    g.bench_function("dbscan", |b| {
        b.iter(|| dbscan(black_box(&s.objects), DBSCAN_EPS_M, DBSCAN_MIN_POINTS))
    });
    g.bench_function("statistical_outlier_removal(objects, 20, 2.0)", |b| {
        b.iter(|| statistical_outlier_removal(black_box(&s.objects), 20, 2.0))
    });
    g.bench_function("pca_box(largest cluster)", |b| {
        b.iter(|| pca_box(black_box(biggest)))
    });
    g.bench_function("plane_aligned_box(largest cluster)", |b| {
        b.iter(|| plane_aligned_box(black_box(biggest), &s.plane))
    });
    g.bench_function("whole chain", |b| {
        b.iter(|| chain(black_box(frame)).map(|s| s.clusters.len()))
    });
    g.finish();
    Ok(())
}

/// The stages that use a second thread, and the whole chain, in a 2-thread
/// pool: the voxel pass of the depth image runs as two bands of rows
/// (`pg_core::voxel`), bit-identical to one pass.
fn bench_two_threads(c: &mut Criterion, frame: &Frame) {
    let mut g = c.benchmark_group("848x480, 2 threads");
    g.bench_function("depth_to_voxels", |b| {
        b.iter(|| frame_voxels(frame, Bands::Pool))
    });
    g.bench_function("whole chain", |b| {
        b.iter(|| chain(black_box(frame)).map(|s| s.clusters.len()))
    });
    g.finish();
}

/// The voxel pass in two bands from outside a pool, the second on a thread
/// started for the call ([`Bands::Threads`]): what `depth_to_voxels` does
/// from Python after `set_num_threads(2)`.
fn bench_own_threads(c: &mut Criterion, frame: &Frame) {
    let mut g = c.benchmark_group("848x480, 2 threads of the call's own");
    g.bench_function("depth_to_voxels", |b| {
        b.iter(|| frame_voxels(frame, Bands::Threads(2)))
    });
    g.finish();
}

/// The settings of every group: 20 samples of 2 s after 0.5 s of warm-up,
/// then what the command line says.
fn criterion() -> Criterion {
    Criterion::default()
        .sample_size(20)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2))
        .configure_from_args()
}

fn main() -> Result<(), BoxError> {
    // The wheel's purge delay (see pg-py): freed pages stay for a second.
    // SAFETY: sets a plain integer option (15: `mi_option_purge_delay`).
    unsafe { libmimalloc_sys::mi_option_set(15, 1000) };
    let frame = render(848, 480, 0)?;
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    pool.install(|| {
        let mut c = criterion();
        bench_all(&mut c, &frame)?;
        c.final_summary();
        Ok::<(), BoxError>(())
    })?;
    let two = rayon::ThreadPoolBuilder::new().num_threads(2).build()?;
    two.install(|| {
        let mut c = criterion();
        bench_two_threads(&mut c, &frame);
        c.final_summary();
    });
    // Outside any pool, as the Python bindings call it.
    let mut c = criterion();
    bench_own_threads(&mut c, &frame);
    c.final_summary();
    Ok(())
}
