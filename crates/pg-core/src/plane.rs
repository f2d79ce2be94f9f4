//! Seeded, deterministic RANSAC plane segmentation (Fischler & Bolles 1981)
//! for the support surface.
//!
//! Hypotheses are planes through three distinct random points drawn from a
//! PCG stream seeded by the caller. They are scored in fixed-size batches:
//! inside a batch hypotheses are counted in parallel, and the batch winner is
//! chosen serially (most inliers, then lowest summed squared residual, then
//! lowest hypothesis index). After each batch the number of iterations still
//! needed for the requested confidence, `log(1-p) / log(1-w^3)` with `w` the
//! best inlier ratio so far, is recomputed; batches never depend on the pool
//! size, so the same seed gives the same plane on any number of threads
//! (unlike Open3D's `segment_plane`, whose early stop races).
//!
//! The winner is refined: least-squares plane (smallest PCA axis) of its
//! inliers, inliers recomputed with the refined plane, twice. With a prior
//! normal (gravity from the IMU), hypotheses and the refit whose normal is
//! more than `max_angle` from it (either sign) are rejected, so a wall or a
//! large box top is not taken for the table. The normal is oriented toward
//! the viewpoint (the camera centre by default): `n . viewpoint + d > 0`.
//!
//! Complexity: O(I N) for I hypotheses scored (typically tens with early
//! stop on a table-dominated frame), O(N) per refit.

use crate::linalg::{mean_and_covariance, sorted_eigen, to_f64};
use crate::{PgError, Point3, Result};
use nalgebra::Vector3;
use rand_core::{RngCore, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;

/// Hypotheses scored per batch between early-stop checks. Fixed, so the
/// early stop sees the same history on any number of threads.
const BATCH: usize = 16;
const REFITS: usize = 2;

/// RANSAC parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneOptions {
    /// Inlier band half-width, metres.
    pub distance_threshold: f64,
    /// Upper bound on hypotheses scored.
    pub max_iterations: usize,
    /// Early-stop confidence in (0, 1]; 1 disables the early stop.
    pub confidence: f64,
    pub seed: u64,
    /// Expected normal direction (any length, either sign), e.g. gravity.
    pub prior_normal: Option<[f64; 3]>,
    /// Maximum angle between the plane normal and `prior_normal`, radians.
    pub max_angle_rad: f64,
    /// The normal is flipped to face this point.
    pub viewpoint: [f64; 3],
}

impl Default for PlaneOptions {
    fn default() -> Self {
        Self {
            distance_threshold: 0.01,
            max_iterations: 1000,
            confidence: 0.999,
            seed: 0,
            prior_normal: None,
            max_angle_rad: 20f64.to_radians(),
            viewpoint: [0.0; 3],
        }
    }
}

/// A fitted plane `n . p + d = 0` (unit `n`) and its inliers (ascending).
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    pub plane: [f64; 4],
    pub inliers: Vec<u32>,
    /// Hypotheses scored before stopping.
    pub iterations: usize,
}

impl PlaneFit {
    pub fn normal(&self) -> Vector3<f64> {
        Vector3::new(self.plane[0], self.plane[1], self.plane[2])
    }
}

#[derive(Clone, Copy)]
struct Score {
    count: usize,
    sse: f64,
}

fn score(points: &[Point3], n: &Vector3<f64>, d: f64, thr: f64) -> Score {
    // f32 arithmetic vectorises; a 1e-7 relative error is far below any threshold.
    let (nx, ny, nz, d32, t32) = (n.x as f32, n.y as f32, n.z as f32, d as f32, thr as f32);
    let mut count = 0usize;
    let mut sse = 0f64;
    for p in points {
        let r = nx * p[0] + ny * p[1] + nz * p[2] + d32;
        if r.abs() < t32 {
            count += 1;
            sse += (r * r) as f64;
        }
    }
    Score { count, sse }
}

fn inliers_of(points: &[Point3], n: &Vector3<f64>, d: f64, thr: f64) -> Vec<u32> {
    let (nx, ny, nz, d32, t32) = (n.x as f32, n.y as f32, n.z as f32, d as f32, thr as f32);
    points
        .iter()
        .enumerate()
        .filter(|(_, p)| (nx * p[0] + ny * p[1] + nz * p[2] + d32).abs() < t32)
        .map(|(i, _)| i as u32)
        .collect()
}

fn within_prior(n: &Vector3<f64>, prior: &Option<Vector3<f64>>, cos_max: f64) -> bool {
    prior.as_ref().is_none_or(|g| n.dot(g).abs() >= cos_max)
}

/// Least-squares plane through points: normal = smallest principal axis.
pub(crate) fn fit_plane_lsq(points: &[Point3], idx: &[u32]) -> Result<(Vector3<f64>, f64)> {
    let (mean, cov, _) = mean_and_covariance(idx.iter().map(|&i| points[i as usize]))
        .ok_or_else(|| PgError::too_few("plane refit", 0, 3))?;
    let (_, vecs) = sorted_eigen(&cov, "plane refit")?;
    let n = vecs.column(2).into_owned().normalize();
    Ok((n, -n.dot(&mean)))
}

fn draw_index(rng: &mut Pcg64, n: usize) -> usize {
    // Lemire's multiply-shift: unbiased enough for n << 2^64 and deterministic.
    ((rng.next_u64() as u128 * n as u128) >> 64) as usize
}

/// Segment the dominant plane of `points` (see the module doc).
///
/// # Errors
/// [`PgError::TooFewPoints`] under 3 points, [`PgError::InvalidArgument`] for
/// bad options or non-finite points, [`PgError::Degenerate`] when all points
/// are (nearly) collinear or identical, [`PgError::NotFound`] when no
/// hypothesis satisfies the prior.
pub fn segment_plane(points: &[Point3], opts: &PlaneOptions) -> Result<PlaneFit> {
    crate::check_positive(opts.distance_threshold, "distance_threshold")?;
    if opts.max_iterations == 0 {
        return Err(PgError::invalid("max_iterations", "must be >= 1"));
    }
    if !(opts.confidence > 0.0 && opts.confidence <= 1.0) {
        return Err(PgError::invalid("confidence", format!("must be in (0, 1], got {}", opts.confidence)));
    }
    if !(opts.max_angle_rad.is_finite() && opts.max_angle_rad >= 0.0) {
        return Err(PgError::invalid("max_angle", format!("must be finite and >= 0, got {}", opts.max_angle_rad)));
    }
    if !opts.viewpoint.iter().all(|v| v.is_finite()) {
        return Err(PgError::invalid("viewpoint", "must be finite"));
    }
    let prior = match opts.prior_normal {
        None => None,
        Some(g) => {
            let g = Vector3::new(g[0], g[1], g[2]);
            let norm = g.norm();
            if !(norm.is_finite() && norm > 1e-9) {
                return Err(PgError::invalid("prior_normal", "must be a finite, non-zero vector"));
            }
            Some(g / norm)
        }
    };
    let cos_max = opts.max_angle_rad.min(std::f64::consts::FRAC_PI_2).cos();
    if points.len() < 3 {
        return Err(PgError::too_few("segment_plane", points.len(), 3));
    }
    crate::check_finite(points, "points")?;

    let n_pts = points.len();
    let mut rng = Pcg64::seed_from_u64(opts.seed);
    let mut best: Option<(Score, Vector3<f64>, f64)> = None;
    let mut needed = opts.max_iterations;
    let mut done = 0usize;
    let mut any_nondegenerate = false;
    let log_fail = (1.0 - opts.confidence).ln();
    while done < needed.min(opts.max_iterations) {
        let batch = BATCH.min(opts.max_iterations - done);
        // Draw serially (the RNG stream fixes the hypotheses), score in parallel.
        let hyps: Vec<Option<(Vector3<f64>, f64)>> = (0..batch)
            .map(|_| {
                let a = draw_index(&mut rng, n_pts);
                let b = draw_index(&mut rng, n_pts);
                let c = draw_index(&mut rng, n_pts);
                let (pa, pb, pc) = (to_f64(&points[a]), to_f64(&points[b]), to_f64(&points[c]));
                let n = (pb - pa).cross(&(pc - pa));
                let len = n.norm();
                let scale = (pb - pa).norm() * (pc - pa).norm();
                (len > 1e-12 * scale.max(1e-30) && len > 0.0).then(|| {
                    let n = n / len;
                    (n, -n.dot(&pa))
                })
            })
            .collect();
        any_nondegenerate |= hyps.iter().any(Option::is_some);
        let scores: Vec<Option<(Score, Vector3<f64>, f64)>> = hyps
            .par_iter()
            .map(|h| {
                h.and_then(|(n, d)| {
                    within_prior(&n, &prior, cos_max)
                        .then(|| (score(points, &n, d, opts.distance_threshold), n, d))
                })
            })
            .collect();
        for (s, n, d) in scores.into_iter().flatten() {
            let better = match &best {
                None => true,
                Some((b, _, _)) => s.count > b.count || (s.count == b.count && s.sse < b.sse),
            };
            if better {
                best = Some((s, n, d));
            }
        }
        done += batch;
        if let Some((b, _, _)) = &best {
            let w = b.count as f64 / n_pts as f64;
            let p_all = w * w * w;
            if p_all >= 1.0 - 1e-12 {
                needed = done;
            } else if p_all > 0.0 && opts.confidence < 1.0 {
                let k = (log_fail / (1.0 - p_all).ln()).ceil();
                if k.is_finite() && k >= 0.0 {
                    needed = (k as usize).max(1);
                }
            }
        }
    }
    let Some((_, mut n, mut d)) = best else {
        return if any_nondegenerate {
            Err(PgError::not_found("segment_plane", "no plane within max_angle of prior_normal"))
        } else {
            Err(PgError::degenerate("segment_plane", "all sampled triples are collinear (points identical or on a line)"))
        };
    };
    let mut inliers = inliers_of(points, &n, d, opts.distance_threshold);
    for _ in 0..REFITS {
        if inliers.len() < 3 {
            break;
        }
        let (rn, rd) = fit_plane_lsq(points, &inliers)?;
        if !within_prior(&rn, &prior, cos_max) {
            break;
        }
        let refit_inliers = inliers_of(points, &rn, rd, opts.distance_threshold);
        if refit_inliers.len() < inliers.len() {
            break;
        }
        n = rn;
        d = rd;
        inliers = refit_inliers;
    }
    let view = Vector3::new(opts.viewpoint[0], opts.viewpoint[1], opts.viewpoint[2]);
    if n.dot(&view) + d < 0.0 {
        n = -n;
        d = -d;
    }
    Ok(PlaneFit { plane: [n.x, n.y, n.z, d], inliers, iterations: done })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table_with_box() -> Vec<Point3> {
        let mut pts = Vec::new();
        // Table z = 1 (camera looking down +z), 60x60 grid.
        for i in 0..60 {
            for j in 0..60 {
                pts.push([i as f32 * 0.01 - 0.3, j as f32 * 0.01 - 0.3, 1.0]);
            }
        }
        // A box face (smaller plane) 10 cm closer.
        for i in 0..20 {
            for j in 0..20 {
                pts.push([i as f32 * 0.005, j as f32 * 0.005, 0.9]);
            }
        }
        pts
    }

    #[test]
    fn finds_table_and_orients_to_camera() {
        let pts = table_with_box();
        let fit = segment_plane(&pts, &PlaneOptions::default()).unwrap();
        assert_eq!(fit.inliers.len(), 3600);
        assert!((fit.plane[2] + 1.0).abs() < 1e-9, "{:?}", fit.plane);
        assert!((fit.plane[3] - 1.0).abs() < 1e-6);
        assert!(fit.iterations < 1000, "early stop");
    }

    #[test]
    fn prior_selects_the_wall_over_the_table() {
        let mut pts = table_with_box();
        for i in 0..30 {
            for j in 0..30 {
                pts.push([0.35, i as f32 * 0.01 - 0.15, 0.7 + j as f32 * 0.01]);
            }
        }
        let opts = PlaneOptions { prior_normal: Some([1.0, 0.0, 0.0]), ..Default::default() };
        let fit = segment_plane(&pts, &opts).unwrap();
        assert!(fit.plane[0].abs() > 0.999, "{:?}", fit.plane);
        assert_eq!(fit.inliers.len(), 900);
        let tilted = PlaneOptions { prior_normal: Some([1.0, 1.0, 0.0]), max_angle_rad: 0.01, ..Default::default() };
        assert!(matches!(segment_plane(&table_with_box(), &tilted), Err(PgError::NotFound { .. })));
    }

    #[test]
    fn degenerate_inputs() {
        assert!(matches!(segment_plane(&[[0.0; 3]; 2], &PlaneOptions::default()), Err(PgError::TooFewPoints { .. })));
        assert!(matches!(segment_plane(&[[1.0; 3]; 50], &PlaneOptions::default()), Err(PgError::Degenerate { .. })));
        let line: Vec<Point3> = (0..50).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert!(segment_plane(&line, &PlaneOptions::default()).is_err());
    }

    #[test]
    fn same_seed_same_result_any_pool() {
        let pts = table_with_box();
        let opts = PlaneOptions { seed: 42, ..Default::default() };
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| segment_plane(&pts, &opts));
        let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap().install(|| segment_plane(&pts, &opts));
        assert_eq!(one.unwrap(), two.unwrap());
    }
}
