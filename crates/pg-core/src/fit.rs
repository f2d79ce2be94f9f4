//! Primitive fitting for grasp-width estimation: spheres, cylinders (upright
//! or lying on the support plane) and plane-aligned boxes.
//!
//! A single wrist-camera view sees only the front of an object, so a box
//! fitted to the visible points under-estimates every depth-wise extent
//! (the paper's PCA-box rule). Fitting the primitive the object actually is
//! recovers the hidden half: a sphere's radius from a visible cap, a lying
//! cylinder's radius from its visible arc.
//!
//! Each fit is RANSAC over minimal samples (Fischler & Bolles 1981) — 4
//! points for a sphere; 3 points for a circle in the plane (upright cylinder,
//! axis = plane normal) or in the cross-section perpendicular to the
//! footprint's long axis (lying cylinder) — scored on a fixed subsample,
//! then refined by Gauss-Newton on the geometric residual of the inliers.
//! Boxes come from [`crate::pca::plane_aligned_box`]. Every candidate is then
//! scored the same way, by the distance of every point to the surface of the
//! fitted *solid* ([`surface_distance`]), so the caller can pick the shape
//! with the lowest residual.
//!
//! RANSAC stops early once another sample is unlikely (99.9 %) to beat the
//! best so far, after at least 30 samples; a clean object needs a few dozen
//! samples, not the configured maximum.
//!
//! Deterministic: samples come from a PCG stream seeded by the caller; the
//! subsample is a fixed stride. Complexity: O(I·S) RANSAC scoring (I
//! iterations, S <= 512 scored points) + O(K·N) refinement (K <= 20).

use crate::hull::plane_frame;
use crate::linalg::to_f64;
use crate::pca::{plane_aligned_box, plane_toward_camera, OrientedBox};
use crate::{PgError, Point3, Result};
use nalgebra::{Matrix3, Matrix4, Vector2, Vector3, Vector4};
use rand_core::{RngCore, SeedableRng};
use rand_pcg::Pcg64;

const SCORE_POINTS: usize = 512;
const REFINE_STEPS: usize = 20;
/// RANSAC stops once a better sample is this unlikely to exist (the usual
/// `log(1 - p) / log(1 - w^s)` bound, w the best inlier ratio so far)...
const STOP_CONFIDENCE: f64 = 0.999;
/// ... but never before this many samples, so a lucky early sample on a
/// partly wrong model cannot end the search.
const MIN_ITERATIONS: usize = 30;

/// Samples needed for `STOP_CONFIDENCE` when `inliers` of `n` scored
/// points support the best model and a sample has `sample` points.
fn needed_iterations(inliers: usize, n: usize, sample: i32) -> usize {
    let w = inliers as f64 / n.max(1) as f64;
    let p_good = w.powi(sample);
    if p_good <= 1e-12 {
        return usize::MAX;
    }
    if p_good >= 1.0 {
        return MIN_ITERATIONS;
    }
    let k = (1.0 - STOP_CONFIDENCE).ln() / (1.0 - p_good).ln();
    if k.is_finite() {
        (k.ceil() as usize).max(MIN_ITERATIONS)
    } else {
        usize::MAX
    }
}

/// Whether |p - c| is within `t` of `r`, without a square root:
/// (r - t)^2 <= |p - c|^2 <= (r + t)^2 (the lower bound is 0 when r <= t).
#[inline]
fn in_band(d2: f64, r: f64, t: f64) -> bool {
    let lo = (r - t).max(0.0);
    d2 >= lo * lo && d2 <= (r + t) * (r + t)
}

/// A fitted solid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Primitive {
    Sphere {
        center: [f64; 3],
        radius: f64,
    },
    /// `center` is the middle of the axis segment of length `length`.
    Cylinder {
        center: [f64; 3],
        axis: [f64; 3],
        radius: f64,
        length: f64,
        upright: bool,
    },
    Box(OrientedBox),
}

/// One candidate fit and how well it explains the points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub primitive: Primitive,
    /// RMS distance of all points to the solid's surface, metres.
    pub rms: f64,
    /// Fraction of points within the inlier threshold of the surface.
    pub inlier_fraction: f64,
}

/// RANSAC parameters for the curved primitives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitOptions {
    pub seed: u64,
    pub iterations: usize,
    /// Inlier band half-width, metres.
    pub threshold: f64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            seed: 0,
            iterations: 200,
            threshold: 0.002,
        }
    }
}

fn v3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

/// Distance from `p` to the surface of the solid `prim`.
pub fn surface_distance(prim: &Primitive, p: &Vector3<f64>) -> f64 {
    match prim {
        Primitive::Sphere { center, radius } => {
            ((p - Vector3::from(*center)).norm() - radius).abs()
        }
        Primitive::Cylinder {
            center,
            axis,
            radius,
            length,
            ..
        } => {
            let a = Vector3::from(*axis);
            let d = p - Vector3::from(*center);
            let t = d.dot(&a).abs();
            let rho = (d - a * d.dot(&a)).norm();
            let half = length * 0.5;
            if rho <= *radius && t <= half {
                (radius - rho).min(half - t)
            } else {
                ((rho - radius).max(0.0).powi(2) + (t - half).max(0.0).powi(2)).sqrt()
            }
        }
        Primitive::Box(b) => {
            let d = p - Vector3::from(b.center);
            let q: Vec<f64> = (0..3)
                .map(|k| d.dot(&b.axis(k)).abs() - b.extent[k] * 0.5)
                .collect();
            if q.iter().all(|&x| x <= 0.0) {
                -q.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            } else {
                q.iter().map(|x| x.max(0.0).powi(2)).sum::<f64>().sqrt()
            }
        }
    }
}

fn score(prim: Primitive, pts: &[Vector3<f64>], threshold: f64) -> Fit {
    let mut sse = 0.0;
    let mut inl = 0usize;
    for p in pts {
        let d = surface_distance(&prim, p);
        sse += d * d;
        inl += usize::from(d <= threshold);
    }
    let n = pts.len().max(1) as f64;
    Fit {
        primitive: prim,
        rms: (sse / n).sqrt(),
        inlier_fraction: inl as f64 / n,
    }
}

fn draw(rng: &mut Pcg64, n: usize) -> usize {
    ((rng.next_u64() as u128 * n as u128) >> 64) as usize
}

fn subsample<T: Copy>(v: &[T]) -> Vec<T> {
    let step = v.len().div_ceil(SCORE_POINTS).max(1);
    v.iter().step_by(step).copied().collect()
}

// ---------- spheres ----------

fn sphere_from_4(p: [&Vector3<f64>; 4]) -> Option<(Vector3<f64>, f64)> {
    // |x - c|^2 = r^2 differenced against p0: 2 (pi - p0) . c = |pi|^2 - |p0|^2.
    let a = Matrix3::from_rows(&[
        (2.0 * (p[1] - p[0])).transpose(),
        (2.0 * (p[2] - p[0])).transpose(),
        (2.0 * (p[3] - p[0])).transpose(),
    ]);
    let b = Vector3::new(
        p[1].norm_squared() - p[0].norm_squared(),
        p[2].norm_squared() - p[0].norm_squared(),
        p[3].norm_squared() - p[0].norm_squared(),
    );
    let c = a.lu().solve(&b)?;
    let r = (p[0] - c).norm();
    r.is_finite().then_some((c, r))
}

fn refine_sphere(pts: &[Vector3<f64>], mut c: Vector3<f64>, mut r: f64) -> (Vector3<f64>, f64) {
    for _ in 0..REFINE_STEPS {
        let mut jtj = Matrix4::<f64>::zeros();
        let mut jtr = Vector4::<f64>::zeros();
        for p in pts {
            let d = p - c;
            let len = d.norm();
            if len < 1e-12 {
                continue;
            }
            let res = len - r;
            let j = Vector4::new(-d.x / len, -d.y / len, -d.z / len, -1.0);
            jtj += j * j.transpose();
            jtr += j * res;
        }
        let Some(step) = jtj.lu().solve(&(-jtr)) else {
            break;
        };
        c += Vector3::new(step[0], step[1], step[2]);
        r += step[3];
        if step.norm() < 1e-9 {
            break;
        }
    }
    (c, r.abs())
}

/// Fit a sphere (RANSAC + Gauss-Newton).
///
/// # Errors
/// [`PgError::TooFewPoints`] under 4 points; [`PgError::NotFound`] if no
/// sample gives a finite sphere.
pub fn fit_sphere(points: &[Point3], opts: &FitOptions) -> Result<Fit> {
    check(points, 4, opts)?;
    let all: Vec<Vector3<f64>> = points.iter().map(to_f64).collect();
    let sub = subsample(&all);
    let mut rng = Pcg64::seed_from_u64(opts.seed);
    let mut best: Option<(usize, Vector3<f64>, f64)> = None;
    let mut needed = opts.iterations;
    for it in 0..opts.iterations {
        if it >= needed {
            break;
        }
        let s = [
            draw(&mut rng, all.len()),
            draw(&mut rng, all.len()),
            draw(&mut rng, all.len()),
            draw(&mut rng, all.len()),
        ];
        let Some((c, r)) = sphere_from_4([&all[s[0]], &all[s[1]], &all[s[2]], &all[s[3]]]) else {
            continue;
        };
        let count = sub
            .iter()
            .filter(|p| in_band((*p - c).norm_squared(), r, opts.threshold))
            .count();
        if best.as_ref().is_none_or(|b| count > b.0) {
            best = Some((count, c, r));
            needed = needed_iterations(count, sub.len(), 4).min(opts.iterations);
        }
    }
    let (_, c, r) =
        best.ok_or_else(|| PgError::not_found("fit_sphere", "no non-degenerate sample"))?;
    let inliers: Vec<Vector3<f64>> = all
        .iter()
        .filter(|p| ((*p - c).norm() - r).abs() <= 2.0 * opts.threshold)
        .copied()
        .collect();
    let (c, r) = if inliers.len() >= 4 {
        refine_sphere(&inliers, c, r)
    } else {
        (c, r)
    };
    Ok(score(
        Primitive::Sphere {
            center: v3(&c),
            radius: r,
        },
        &all,
        opts.threshold,
    ))
}

// ---------- circles (cylinders) ----------

fn circle_from_3(
    a: &Vector2<f64>,
    b: &Vector2<f64>,
    c: &Vector2<f64>,
) -> Option<(Vector2<f64>, f64)> {
    let d = 2.0 * (a.x * (b.y - c.y) + b.x * (c.y - a.y) + c.x * (a.y - b.y));
    if d.abs() < 1e-15 {
        return None;
    }
    let (a2, b2, c2) = (a.norm_squared(), b.norm_squared(), c.norm_squared());
    let ux = (a2 * (b.y - c.y) + b2 * (c.y - a.y) + c2 * (a.y - b.y)) / d;
    let uy = (a2 * (c.x - b.x) + b2 * (a.x - c.x) + c2 * (b.x - a.x)) / d;
    let centre = Vector2::new(ux, uy);
    Some((centre, (a - centre).norm()))
}

fn refine_circle(pts: &[Vector2<f64>], mut c: Vector2<f64>, mut r: f64) -> (Vector2<f64>, f64) {
    for _ in 0..REFINE_STEPS {
        let mut jtj = Matrix3::<f64>::zeros();
        let mut jtr = Vector3::<f64>::zeros();
        for p in pts {
            let d = p - c;
            let len = d.norm();
            if len < 1e-12 {
                continue;
            }
            let j = Vector3::new(-d.x / len, -d.y / len, -1.0);
            jtj += j * j.transpose();
            jtr += j * (len - r);
        }
        let Some(step) = jtj.lu().solve(&(-jtr)) else {
            break;
        };
        c += Vector2::new(step[0], step[1]);
        r += step[2];
        if step.norm() < 1e-9 {
            break;
        }
    }
    (c, r.abs())
}

fn ransac_circle(pts: &[Vector2<f64>], opts: &FitOptions) -> Option<(Vector2<f64>, f64)> {
    let sub = subsample(pts);
    let mut rng = Pcg64::seed_from_u64(opts.seed);
    let mut best: Option<(usize, Vector2<f64>, f64)> = None;
    let mut needed = opts.iterations;
    for it in 0..opts.iterations {
        if it >= needed {
            break;
        }
        let (i, j, k) = (
            draw(&mut rng, pts.len()),
            draw(&mut rng, pts.len()),
            draw(&mut rng, pts.len()),
        );
        let Some((c, r)) = circle_from_3(&pts[i], &pts[j], &pts[k]) else {
            continue;
        };
        let count = sub
            .iter()
            .filter(|p| in_band((*p - c).norm_squared(), r, opts.threshold))
            .count();
        if best.as_ref().is_none_or(|b| count > b.0) {
            best = Some((count, c, r));
            needed = needed_iterations(count, sub.len(), 3).min(opts.iterations);
        }
    }
    let (_, c, r) = best?;
    let inliers: Vec<Vector2<f64>> = pts
        .iter()
        .filter(|p| ((*p - c).norm() - r).abs() <= 2.0 * opts.threshold)
        .copied()
        .collect();
    Some(if inliers.len() >= 3 {
        refine_circle(&inliers, c, r)
    } else {
        (c, r)
    })
}

fn check(points: &[Point3], need: usize, opts: &FitOptions) -> Result<()> {
    crate::check_positive(opts.threshold, "threshold")?;
    crate::check_iterations(opts.iterations, "iterations")?;
    crate::check_finite(points, "points")?;
    if points.len() < need {
        return Err(PgError::too_few("primitive fit", points.len(), need));
    }
    Ok(())
}

/// Fit a cylinder standing on `plane` (axis = plane normal, base on the
/// plane; either sign of the plane, turned toward the camera).
///
/// # Errors
/// As [`fit_sphere`]; bad plane.
pub fn fit_upright_cylinder(points: &[Point3], plane: &[f64; 4], opts: &FitOptions) -> Result<Fit> {
    check(points, 3, opts)?;
    let f = plane_frame(&plane_toward_camera(plane))?;
    let heights: Vec<f64> = points.iter().map(|p| f.height(p)).collect();
    let top = heights.iter().copied().fold(0.0f64, f64::max);
    // Top-cap points project inside the circle and would pull it inward:
    // fit the side wall only, unless too little of it is visible.
    let cap_band = (3.0 * opts.threshold).max(0.1 * top);
    let side: Vec<Vector2<f64>> = points
        .iter()
        .zip(&heights)
        .filter(|(_, &h)| h < top - cap_band)
        .map(|(p, _)| Vector2::from(f.to_2d(p)))
        .collect();
    let pts2: Vec<Vector2<f64>> = if side.len() >= 20 {
        side
    } else {
        points.iter().map(|p| Vector2::from(f.to_2d(p))).collect()
    };
    let (c, r) = ransac_circle(&pts2, opts)
        .ok_or_else(|| PgError::not_found("fit_upright_cylinder", "no circle"))?;
    let centre = f.to_3d([c.x, c.y], top * 0.5);
    let prim = Primitive::Cylinder {
        center: v3(&centre),
        axis: v3(&f.n),
        radius: r,
        length: top,
        upright: true,
    };
    let all: Vec<Vector3<f64>> = points.iter().map(to_f64).collect();
    Ok(score(prim, &all, opts.threshold))
}

/// Fit a cylinder lying on `plane` (either sign, turned toward the camera),
/// its axis along the footprint's long side.
///
/// # Errors
/// As [`fit_sphere`]; bad plane or a degenerate footprint.
pub fn fit_lying_cylinder(points: &[Point3], plane: &[f64; 4], opts: &FitOptions) -> Result<Fit> {
    check(points, 3, opts)?;
    let f = plane_frame(&plane_toward_camera(plane))?;
    // The axis is the major principal direction of the footprint: for a
    // long thin cylinder it is much steadier under noise than the edge
    // direction of the minimum-area rectangle.
    let axis = footprint_major_axis(points, &f)?;
    let across = f.n.cross(&axis);
    // Cross-section coordinates: (along `across`, height above the plane).
    let all: Vec<Vector3<f64>> = points.iter().map(to_f64).collect();
    let t: Vec<f64> = all.iter().map(|p| (p - f.origin).dot(&axis)).collect();
    let (t0, t1) = t
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| {
            (a.min(x), b.max(x))
        });
    // End-cap points project inside the cross-section circle and would pull
    // it inward: fit the curved wall only, unless too little of it is left.
    let cap_band = (3.0 * opts.threshold).max(0.05 * (t1 - t0));
    let section = |keep: &dyn Fn(f64) -> bool| -> Vec<Vector2<f64>> {
        all.iter()
            .zip(&t)
            .filter(|(_, &ti)| keep(ti))
            .map(|(p, _)| Vector2::new((p - f.origin).dot(&across), (p - f.origin).dot(&f.n)))
            .collect()
    };
    let mut sec = section(&|ti| ti > t0 + cap_band && ti < t1 - cap_band);
    if sec.len() < 20 {
        sec = section(&|_| true);
    }
    let (c, r) = ransac_circle(&sec, opts)
        .ok_or_else(|| PgError::not_found("fit_lying_cylinder", "no circle"))?;
    let centre = f.origin + across * c.x + f.n * c.y + axis * ((t0 + t1) * 0.5);
    let prim = Primitive::Cylinder {
        center: v3(&centre),
        axis: v3(&axis),
        radius: r,
        length: t1 - t0,
        upright: false,
    };
    Ok(score(prim, &all, opts.threshold))
}

fn footprint_major_axis(points: &[Point3], f: &crate::hull::PlaneFrame) -> Result<Vector3<f64>> {
    let (mut su, mut sv) = (0.0, 0.0);
    for p in points {
        let [u, v] = f.to_2d(p);
        su += u;
        sv += v;
    }
    let n = points.len() as f64;
    let (mu, mv) = (su / n, sv / n);
    let (mut cuu, mut cuv, mut cvv) = (0.0, 0.0, 0.0);
    for p in points {
        let [u, v] = f.to_2d(p);
        let (du, dv) = (u - mu, v - mv);
        cuu += du * du;
        cuv += du * dv;
        cvv += dv * dv;
    }
    if cuu + cvv <= 0.0 {
        return Err(PgError::degenerate(
            "fit_lying_cylinder",
            "footprint has no extent",
        ));
    }
    // Major eigenvector of the 2x2 covariance, in closed form.
    let angle = 0.5 * (2.0 * cuv).atan2(cuu - cvv);
    Ok(crate::linalg::canonical_sign(
        f.u * angle.cos() + f.v * angle.sin(),
    ))
}

/// The plane-aligned minimum-area box, scored like the other primitives.
///
/// # Errors
/// As [`plane_aligned_box`].
pub fn fit_box(points: &[Point3], plane: &[f64; 4], opts: &FitOptions) -> Result<Fit> {
    check(points, 3, opts)?;
    let b = plane_aligned_box(points, plane)?;
    let all: Vec<Vector3<f64>> = points.iter().map(to_f64).collect();
    Ok(score(Primitive::Box(b), &all, opts.threshold))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The camera-facing half of a sphere of radius r at c, seen from the origin.
    fn sphere_cap(c: Vector3<f64>, r: f64) -> Vec<Point3> {
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..80 {
                let th = std::f64::consts::PI * i as f64 / 39.0;
                let ph = 2.0 * std::f64::consts::PI * j as f64 / 80.0;
                let n = Vector3::new(th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos());
                let p = c + n * r;
                if n.dot(&(-p)) > 0.0 {
                    pts.push([p.x as f32, p.y as f32, p.z as f32]);
                }
            }
        }
        pts
    }

    #[test]
    fn sphere_from_half_view() {
        let c = Vector3::new(0.05, 0.1, 0.4);
        let fit = fit_sphere(&sphere_cap(c, 0.033), &FitOptions::default()).unwrap();
        let Primitive::Sphere { center, radius } = fit.primitive else {
            panic!()
        };
        assert!((radius - 0.033).abs() < 1e-5, "{radius}");
        assert!((Vector3::from(center) - c).norm() < 1e-5);
        assert!(fit.rms < 1e-5 && fit.inlier_fraction > 0.99);
    }

    #[test]
    fn lying_cylinder_radius_from_arc() {
        // Plane z = 0.5 facing the camera; cylinder axis along x, radius 1 cm, resting on it.
        let plane = [0.0, 0.0, -1.0, 0.5];
        let r = 0.01;
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..30 {
                let x = -0.06 + i as f64 * 0.002;
                let a = std::f64::consts::PI * (0.1 + 0.8 * j as f64 / 29.0); // upper arc, facing the camera
                let (y, z) = (r * a.cos(), 0.5 - r - r * a.sin());
                pts.push([x as f32, y as f32, z as f32]);
            }
        }
        let fit = fit_lying_cylinder(&pts, &plane, &FitOptions::default()).unwrap();
        let Primitive::Cylinder { radius, length, .. } = fit.primitive else {
            panic!()
        };
        assert!((radius - r).abs() < 2e-5, "{radius}");
        assert!((length - 0.118).abs() < 1e-3);
        let sphere = fit_sphere(&pts, &FitOptions::default()).unwrap();
        assert!(
            sphere.rms > 10.0 * fit.rms,
            "the cylinder must explain a cylinder better than a sphere"
        );
    }

    #[test]
    fn surface_distance_of_box_and_cylinder() {
        let b = OrientedBox {
            center: [0.0; 3],
            extent: [2.0, 2.0, 2.0],
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        };
        assert!(
            (surface_distance(&Primitive::Box(b), &Vector3::new(0.5, 0.0, 0.0)) - 0.5).abs()
                < 1e-12
        );
        assert!(
            (surface_distance(&Primitive::Box(b), &Vector3::new(2.0, 0.0, 0.0)) - 1.0).abs()
                < 1e-12
        );
        let c = Primitive::Cylinder {
            center: [0.0; 3],
            axis: [0.0, 0.0, 1.0],
            radius: 1.0,
            length: 2.0,
            upright: true,
        };
        assert!((surface_distance(&c, &Vector3::new(0.0, 0.0, 0.5)) - 0.5).abs() < 1e-12);
        assert!((surface_distance(&c, &Vector3::new(3.0, 0.0, 0.0)) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn early_stop_bound() {
        // Clean data stops at the floor; sparse support needs many samples.
        assert_eq!(needed_iterations(400, 500, 4), MIN_ITERATIONS);
        let k = needed_iterations(150, 500, 3); // w = 0.3: ln(1e-3) / ln(1 - 0.027)
        assert!((250..=256).contains(&k), "{k}");
        assert_eq!(needed_iterations(0, 500, 3), usize::MAX);
        assert_eq!(needed_iterations(500, 500, 3), MIN_ITERATIONS);
        assert!(in_band(1.0, 1.0, 0.1) && !in_band(1.3, 1.0, 0.1) && in_band(0.0, 0.05, 0.1));
    }

    #[test]
    fn too_few_points() {
        assert!(fit_sphere(&[[0.0; 3]; 3], &FitOptions::default()).is_err());
    }

    #[test]
    fn iteration_budget_is_bounded() {
        // Regression (fuzzing): 10^9 iterations on a flat patch (no sphere
        // ever explains it, so the confidence stop never comes) ran for
        // minutes; 2^63 on identical points forever.
        let endless = FitOptions {
            iterations: crate::MAX_RANSAC_ITERATIONS + 1,
            ..FitOptions::default()
        };
        assert!(matches!(
            fit_sphere(&[[0.5; 3]; 10], &endless),
            Err(PgError::InvalidArgument {
                arg: "iterations",
                ..
            })
        ));
    }
}
