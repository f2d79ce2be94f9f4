//! Simple-geometry grasps: one object's points -> its footprint box, the
//! primitive it is, and two grasp points across it.
//!
//! The paper (Sec. II-C) grips across the PCA box's axis parallel to the
//! table. A single view sees only the front of an object, so a box fitted to
//! the visible points under-estimates every depth-wise extent. Here each
//! object is measured by the solid it most likely is:
//!
//! 1. up to `max_fit_points` points (a fixed stride), optionally cleaned by
//!    statistical outlier removal;
//! 2. the plane-aligned footprint box with trimmed sides
//!    ([`crate::pca::trimmed_plane_aligned_box`]); objects too small, too
//!    large, or no taller than the depth noise are rejected;
//! 3. every primitive of [`crate::fit`] is fitted; curved fits must explain
//!    enough points and be *plausible* for the footprint (see
//!    [`plausible`]); among fits whose residual is within a tolerance of the
//!    best, the simplest wins (sphere < cylinder < box); a best residual
//!    above the noise-adjusted limit means "irregular";
//! 4. the grasp axis is parallel to the table: across the line of sight for
//!    round solids (the hand approaches from the camera), across the narrow
//!    side of elongated boxes and lying cylinders; the width is the solid's
//!    (a sphere's or cylinder's diameter, a box side), or for irregular
//!    objects the trimmed extent of the points in a slab through their
//!    median.
//!
//! Deterministic (seeded fits). Complexity: O(N) for the subsample and the
//! centroid, O(M log M) for the footprint hull (M <= max_fit_points), plus
//! the fits' O(I S + K M).

use crate::fit::{
    fit_box, fit_lying_cylinder, fit_sphere, fit_upright_cylinder, Fit, FitOptions, Primitive,
};
use crate::hull::plane_frame;
use crate::pca::{plane_toward_camera, quantile_linear, trimmed_plane_aligned_box, OrientedBox};
use crate::{PgError, Point3, Result};
use nalgebra::Vector3;

/// Thresholds of the object measurement (the pipeline's config sections
/// `cluster`, `prism`, `outlier` and `shape`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspOptions {
    /// Fitting more points than this adds time, not accuracy.
    pub max_fit_points: usize,
    /// Statistical outlier removal on the fitting points: neighbours (0: off)
    /// and std ratio; its result is used only if it keeps at least
    /// `min_kept_points`.
    pub outlier_neighbours: usize,
    pub outlier_std_ratio: f64,
    pub min_kept_points: usize,
    /// Quantile trimmed from each side of the footprint.
    pub footprint_trim: f64,
    /// Footprint sides outside `[min_extent_m, max_extent_m]` are not objects.
    pub min_extent_m: f64,
    pub max_extent_m: f64,
    /// Height floor at range z: `max(min_height_m, noise_sigmas * sigma(z))`,
    /// `sigma(z) = sigma_per_m2 * z^2`; an object must rise 1.5 mm above it.
    pub min_height_m: f64,
    pub noise_sigmas: f64,
    pub sigma_per_m2: f64,
    pub fit: FitOptions,
    /// Fraction of points within the fit threshold a curved fit needs.
    pub min_inlier_fraction: f64,
    /// A simpler shape wins when its residual is within this factor of the best.
    pub simpler_shape_tolerance: f64,
    /// Best residual above this plus twice the sensor sigma: irregular.
    pub irregular_rms_m: f64,
    /// Footprints more elongated than this are gripped across the narrow side
    /// (boxes; irregular shapes use the second ratio).
    pub elongation_ratio: f64,
    pub irregular_elongation_ratio: f64,
}

impl Default for GraspOptions {
    fn default() -> Self {
        Self {
            max_fit_points: 1000,
            outlier_neighbours: 0,
            outlier_std_ratio: 2.5,
            min_kept_points: 100,
            footprint_trim: 0.004,
            min_extent_m: 0.007,
            max_extent_m: 0.6,
            min_height_m: 0.0025,
            noise_sigmas: 4.0,
            sigma_per_m2: 0.08 / (450.0 * 0.05),
            fit: FitOptions::default(),
            min_inlier_fraction: 0.5,
            simpler_shape_tolerance: 1.05,
            irregular_rms_m: 0.004,
            elongation_ratio: 1.2,
            irregular_elongation_ratio: 1.6,
        }
    }
}

/// What the object is, as far as the grasp is concerned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    Sphere,
    Cylinder,
    Box,
    Irregular,
}

impl Shape {
    pub fn name(self) -> &'static str {
        match self {
            Self::Sphere => "sphere",
            Self::Cylinder => "cylinder",
            Self::Box => "box",
            Self::Irregular => "irregular",
        }
    }

    /// Preference among fits of similar residual (lower wins).
    fn simplicity(self) -> u8 {
        match self {
            Self::Sphere => 0,
            Self::Cylinder => 1,
            Self::Box | Self::Irregular => 2,
        }
    }
}

/// One object, measured.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectGrasp {
    pub shape: Shape,
    /// Mean of all the object's points.
    pub centroid: [f64; 3],
    /// Unit vector parallel to the table, across the line of sight, x >= 0.
    pub lateral: [f64; 3],
    /// The trimmed plane-aligned footprint box.
    pub footprint: OrientedBox,
    /// Middle of the grasp, the grasp axis (unit, `axis . lateral >= 0`) and
    /// the width; the grasp points are `center -+ axis * width / 2`.
    pub center: [f64; 3],
    pub axis: [f64; 3],
    pub width: f64,
    pub grasp_points: [[f64; 3]; 2],
    /// 0..1: inlier fraction discounted by the residual (0.5 for irregular).
    pub confidence: f64,
}

/// Why a cluster is not an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NotAnObject {
    /// Its footprint has no area (all points on a line).
    Degenerate,
    TooLarge,
    TooSmall,
    /// No taller than the table's depth noise at its range.
    TooFlat,
}

impl NotAnObject {
    pub fn name(self) -> &'static str {
        match self {
            Self::Degenerate => "degenerate",
            Self::TooLarge => "too_large",
            Self::TooSmall => "too_small",
            Self::TooFlat => "too_flat",
        }
    }
}

fn unit(v: Vector3<f64>) -> Vector3<f64> {
    let n = v.norm();
    if n > 1e-12 {
        v / n
    } else {
        v
    }
}

fn arr(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn check(opts: &GraspOptions) -> Result<()> {
    if opts.max_fit_points < 3 {
        return Err(PgError::invalid("max_fit_points", "must be >= 3"));
    }
    crate::check_iterations(opts.fit.iterations, "iterations")?;
    for (name, v) in [
        ("min_extent_m", opts.min_extent_m),
        ("max_extent_m", opts.max_extent_m),
        ("min_height_m", opts.min_height_m),
        ("noise_sigmas", opts.noise_sigmas),
        ("sigma_per_m2", opts.sigma_per_m2),
        ("min_inlier_fraction", opts.min_inlier_fraction),
        ("simpler_shape_tolerance", opts.simpler_shape_tolerance),
        ("irregular_rms_m", opts.irregular_rms_m),
        ("elongation_ratio", opts.elongation_ratio),
        (
            "irregular_elongation_ratio",
            opts.irregular_elongation_ratio,
        ),
        ("outlier_std_ratio", opts.outlier_std_ratio),
    ] {
        if !v.is_finite() {
            return Err(PgError::invalid(name, format!("must be finite, got {v}")));
        }
    }
    Ok(())
}

/// Measure one object standing on `plane` (of either sign: heights are
/// measured toward the camera, [`plane_toward_camera`]) and place its grasp.
/// `Ok(Err(reason))` when the cluster is not an object.
///
/// # Errors
/// [`PgError`] for bad options, a bad plane, non-finite points, or fewer
/// than 3 points.
pub fn grasp_object(
    points: &[Point3],
    plane: &[f64; 4],
    opts: &GraspOptions,
) -> Result<std::result::Result<ObjectGrasp, NotAnObject>> {
    check(opts)?;
    // Heights toward the camera whichever sign the plane was given with,
    // as the crop and the boxes measure them.
    let plane = &plane_toward_camera(plane);
    let frame = plane_frame(plane)?;
    crate::check_finite(points, "points")?;
    if points.len() < 3 {
        return Err(PgError::too_few("grasp_object", points.len(), 3));
    }
    let n = frame.n;
    let mut fit_pts: Vec<Point3> = if points.len() > opts.max_fit_points {
        let step = points.len().div_ceil(opts.max_fit_points);
        points.iter().step_by(step).copied().collect()
    } else {
        points.to_vec()
    };
    if opts.outlier_neighbours > 0 {
        let kept = crate::outlier::statistical_outlier_removal(
            &fit_pts,
            opts.outlier_neighbours,
            opts.outlier_std_ratio,
        )?;
        if kept.len() >= opts.min_kept_points && kept.len() >= 3 {
            fit_pts = kept.iter().map(|&i| fit_pts[i as usize]).collect();
        }
    }
    let footprint = match trimmed_plane_aligned_box(&fit_pts, plane, opts.footprint_trim) {
        Ok(b) => b,
        Err(PgError::Degenerate { .. } | PgError::TooFewPoints { .. }) => {
            return Ok(Err(NotAnObject::Degenerate))
        }
        Err(e) => return Err(e),
    };
    let [long_m, short_m, tall_m] = footprint.extent;
    if long_m.max(short_m) > opts.max_extent_m {
        return Ok(Err(NotAnObject::TooLarge));
    }
    if long_m.min(short_m) < opts.min_extent_m {
        return Ok(Err(NotAnObject::TooSmall));
    }
    let mut z: Vec<f64> = fit_pts.iter().map(|p| f64::from(p[2])).collect();
    let median_z = quantile_linear(&mut z, 0.5);
    let sigma = opts.sigma_per_m2 * median_z * median_z;
    if tall_m < opts.min_height_m.max(opts.noise_sigmas * sigma) + 0.0015 {
        return Ok(Err(NotAnObject::TooFlat));
    }
    let mut sum = Vector3::<f64>::zeros();
    for p in points {
        sum += Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
    }
    let centroid = sum / points.len() as f64;
    // The hand approaches from the camera: "lateral" is the table-parallel
    // direction across the line of sight, left to right in the image.
    let approach = centroid - n * centroid.dot(&n);
    let mut lateral = unit(n.cross(&unit(approach)));
    if lateral.x < 0.0 {
        lateral = -lateral;
    }
    let (shape, center, axis, width, confidence) =
        choose_grasp(&fit_pts, plane, &footprint, &lateral, sigma, opts);
    let half = axis * (width * 0.5);
    Ok(Ok(ObjectGrasp {
        shape,
        centroid: arr(&centroid),
        lateral: arr(&lateral),
        footprint,
        center: arr(&center),
        axis: arr(&axis),
        width,
        grasp_points: [arr(&(center - half)), arr(&(center + half))],
        confidence,
    }))
}

type Choice = (Shape, Vector3<f64>, Vector3<f64>, f64, f64);

fn choose_grasp(
    pts: &[Point3],
    plane: &[f64; 4],
    footprint: &OrientedBox,
    lateral: &Vector3<f64>,
    sigma: f64,
    opts: &GraspOptions,
) -> Choice {
    let n = Vector3::new(plane[0], plane[1], plane[2]).normalize();
    let fits: Vec<Fit> = [
        fit_sphere(pts, &opts.fit),
        fit_upright_cylinder(pts, plane, &opts.fit),
        fit_lying_cylinder(pts, plane, &opts.fit),
        fit_box(pts, plane, &opts.fit),
    ]
    .into_iter()
    .filter_map(|r| r.ok())
    .collect();
    let candidates: Vec<&Fit> = fits
        .iter()
        .filter(|f| {
            matches!(f.primitive, Primitive::Box(_))
                || (f.inlier_fraction >= opts.min_inlier_fraction
                    && plausible(&f.primitive, plane, footprint))
        })
        .collect();
    let limit = opts.irregular_rms_m + 2.0 * sigma;
    let best_rms = candidates
        .iter()
        .map(|f| f.rms)
        .fold(f64::INFINITY, f64::min);
    let mut chosen: Option<&Fit> = None;
    if best_rms <= limit {
        for f in &candidates {
            if f.rms > best_rms * opts.simpler_shape_tolerance + 1e-5 {
                continue;
            }
            let better = chosen.is_none_or(|c| {
                let (a, b) = (shape_of(&f.primitive), shape_of(&c.primitive));
                (a.simplicity(), f.rms) < (b.simplicity(), c.rms)
            });
            if better {
                chosen = Some(f);
            }
        }
    }
    let Some(fit) = chosen else {
        return irregular_grasp(pts, footprint, lateral, opts);
    };
    // `limit` is 0 with a zero residual limit and no sensor noise: an exact fit
    // then has confidence 1, not 0 / 0.
    let confidence = fit.inlier_fraction * (-fit.rms / limit.max(f64::MIN_POSITIVE)).exp();
    match fit.primitive {
        Primitive::Sphere { center, radius } => (
            Shape::Sphere,
            Vector3::from(center),
            *lateral,
            2.0 * radius,
            confidence,
        ),
        Primitive::Cylinder {
            center,
            axis,
            radius,
            upright,
            ..
        } => {
            let grip = if upright {
                *lateral
            } else {
                let a = unit(n.cross(&Vector3::from(axis)));
                if a.dot(lateral) < 0.0 {
                    -a
                } else {
                    a
                }
            };
            (
                Shape::Cylinder,
                Vector3::from(center),
                grip,
                2.0 * radius,
                confidence,
            )
        }
        Primitive::Box(_) => box_grasp(footprint, lateral, confidence, opts),
    }
}

fn shape_of(p: &Primitive) -> Shape {
    match p {
        Primitive::Sphere { .. } => Shape::Sphere,
        Primitive::Cylinder { .. } => Shape::Cylinder,
        Primitive::Box(_) => Shape::Box,
    }
}

/// Reject curved fits that explain the points but not the object.
///
/// The visible points' footprint can never be wider than the solid they lie
/// on (a lying cylinder seen from elevation e shows r (1 + sin e) to 2r of
/// its width), and the camera sees at least half of the solid's width
/// across the line of sight: so the solid's diameter must lie between the
/// footprint's extent (minus noise) and ~1.3x it. Balls and lying cylinders
/// rest on the table: their centre is ~r above it, and they stand ~2r tall.
/// This rejects a huge sphere through a flat face or a bowl's wall and a
/// "cylinder" fitted to a studded brick.
pub fn plausible(prim: &Primitive, plane: &[f64; 4], footprint: &OrientedBox) -> bool {
    let [foot_long, foot_short, tall] = footprint.extent;
    let over = 1.3; // the solid may be wider than what is seen of it
    let under = 1.1; // ... but not narrower than the seen footprint (noise margin)
    let noise_m = 0.003;
    let plane = &plane_toward_camera(plane);
    let norm = (plane[0] * plane[0] + plane[1] * plane[1] + plane[2] * plane[2]).sqrt();
    let height =
        |c: &[f64; 3]| (c[0] * plane[0] + c[1] * plane[1] + c[2] * plane[2] + plane[3]) / norm;
    let resting = |c: &[f64; 3], r: f64| (height(c) - r).abs() <= (0.3 * r).max(0.006);
    // A ball or a lying cylinder stands 2r tall, and the camera sees most of that
    // (the part hidden near the table is small): a bowl's shallow cap, which a big
    // sphere fits well, is not one.
    let tall_enough = |r: f64| tall + noise_m >= 1.2 * r;
    match *prim {
        Primitive::Cylinder {
            radius: r,
            upright: true,
            ..
        } => foot_long <= under * 2.0 * r + noise_m && 2.0 * r <= over * foot_long,
        Primitive::Sphere { center, radius: r } => {
            resting(&center, r)
                && tall_enough(r)
                && foot_long <= under * 2.0 * r + noise_m
                && 2.0 * r <= over * foot_long
        }
        Primitive::Cylinder {
            center, radius: r, ..
        } => {
            resting(&center, r)
                && tall_enough(r)
                && foot_short <= under * 2.0 * r + noise_m
                && 2.0 * r <= over * foot_short.max(tall)
        }
        Primitive::Box(_) => true,
    }
}

/// No primitive fits: grip across the line of sight (the silhouette gives
/// that width exactly), unless the footprint is clearly elongated, then
/// across its narrow side. The width is the trimmed extent of the points
/// along the chosen axis, measured directly rather than read off a rotated
/// box, in the slab of points through their median position along the other
/// axis (for a banana the box's centre lies beside the fruit).
fn irregular_grasp(
    pts: &[Point3],
    footprint: &OrientedBox,
    lateral: &Vector3<f64>,
    opts: &GraspOptions,
) -> Choice {
    let [long_m, short_m, _] = footprint.extent;
    let c = Vector3::from(footprint.center);
    let (mut axis, mut along) = (*lateral, unit(footprint.axis(2)).cross(lateral));
    if long_m > opts.irregular_elongation_ratio * short_m {
        let short = footprint.axis(1);
        axis = if short.dot(lateral) >= 0.0 {
            short
        } else {
            -short
        };
        along = footprint.axis(0);
    }
    let rel: Vec<Vector3<f64>> = pts
        .iter()
        .map(|p| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])) - c)
        .collect();
    let s: Vec<f64> = rel.iter().map(|r| r.dot(&along)).collect();
    let mid = quantile_linear(&mut s.clone(), 0.5);
    let half_slab = (0.1 * long_m).max(0.004);
    let mut t: Vec<f64> = rel
        .iter()
        .zip(&s)
        .filter(|(_, &si)| (si - mid).abs() <= half_slab)
        .map(|(r, _)| r.dot(&axis))
        .collect();
    if t.len() < 20 {
        t = rel.iter().map(|r| r.dot(&axis)).collect();
    }
    let q = opts.footprint_trim;
    let lo = quantile_linear(&mut t, q);
    let hi = quantile_linear(&mut t, 1.0 - q);
    let width = (hi - lo) / (1.0 - 2.0 * q);
    let center = c + along * mid + axis * ((lo + hi) * 0.5);
    (Shape::Irregular, center, axis, width, 0.5)
}

/// A box: across the narrow side if elongated (the paper's minor axis),
/// otherwise along whichever side is closer to the line-of-sight crossing.
fn box_grasp(
    footprint: &OrientedBox,
    lateral: &Vector3<f64>,
    confidence: f64,
    opts: &GraspOptions,
) -> Choice {
    let (ax_long, ax_short) = (footprint.axis(0), footprint.axis(1));
    let [long_m, short_m, _] = footprint.extent;
    let (axis, width) = if long_m > opts.elongation_ratio * short_m {
        (ax_short, short_m)
    } else if ax_long.dot(lateral).abs() >= ax_short.dot(lateral).abs() {
        (ax_long, long_m)
    } else {
        (ax_short, short_m)
    };
    let axis = if axis.dot(lateral) >= 0.0 {
        axis
    } else {
        -axis
    };
    (
        Shape::Box,
        Vector3::from(footprint.center),
        axis,
        width,
        confidence,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Table z = 0.5 facing the camera; plane (0, 0, -1, 0.5).
    const PLANE: [f64; 4] = [0.0, 0.0, -1.0, 0.5];

    /// The camera-facing half of a sphere of radius r resting on the table.
    fn sphere_front(r: f64) -> Vec<Point3> {
        let c = [0.02, 0.01, 0.5 - r];
        let mut pts = Vec::new();
        for i in 0..40 {
            for j in 0..40 {
                let th = std::f64::consts::PI * (i as f64 + 0.5) / 40.0;
                let ph = std::f64::consts::PI * (j as f64 + 0.5) / 40.0;
                // Directions with a negative z component face the camera.
                let d = [th.sin() * ph.cos(), th.cos(), -th.sin() * ph.sin()];
                pts.push([
                    (c[0] + r * d[0]) as f32,
                    (c[1] + r * d[1]) as f32,
                    (c[2] + r * d[2]) as f32,
                ]);
            }
        }
        pts
    }

    #[test]
    fn a_sphere_is_gripped_across_its_diameter() {
        let g = grasp_object(&sphere_front(0.035), &PLANE, &GraspOptions::default())
            .unwrap()
            .unwrap();
        assert_eq!(g.shape, Shape::Sphere);
        assert!((g.width - 0.07).abs() < 1e-3, "{}", g.width);
        // Parallel to the table, across the line of sight.
        assert!(g.axis[2].abs() < 1e-9 && g.axis[0] > 0.0, "{:?}", g.axis);
        let gap: f64 = (0..3)
            .map(|k| (g.grasp_points[1][k] - g.grasp_points[0][k]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!((gap - g.width).abs() < 1e-12);
    }

    #[test]
    fn a_flat_patch_or_a_line_is_not_an_object() {
        let flat: Vec<Point3> = (0..400)
            .map(|i| [(i % 20) as f32 * 0.002, (i / 20) as f32 * 0.002, 0.4995])
            .collect();
        let r = grasp_object(&flat, &PLANE, &GraspOptions::default()).unwrap();
        assert_eq!(r, Err(NotAnObject::TooFlat));
        let line: Vec<Point3> = (0..100).map(|i| [i as f32 * 0.001, 0.0, 0.45]).collect();
        let r = grasp_object(&line, &PLANE, &GraspOptions::default()).unwrap();
        assert!(
            matches!(r, Err(NotAnObject::Degenerate | NotAnObject::TooSmall)),
            "{r:?}"
        );
        let big: Vec<Point3> = sphere_front(0.35);
        let r = grasp_object(&big, &PLANE, &GraspOptions::default()).unwrap();
        assert_eq!(r, Err(NotAnObject::TooLarge));
    }

    /// The top and front faces of a 12 x 4 x 3 cm box on PLANE's table.
    fn box_top_and_front() -> Vec<Point3> {
        let mut pts = Vec::new();
        for i in 0..60 {
            for j in 0..20 {
                pts.push([i as f32 * 0.002 - 0.06, j as f32 * 0.002 - 0.02, 0.47]);
            }
            for k in 0..15 {
                pts.push([i as f32 * 0.002 - 0.06, -0.02, 0.47 + k as f32 * 0.002]);
            }
        }
        pts
    }

    #[test]
    fn an_elongated_box_is_gripped_across_its_narrow_side() {
        let pts = box_top_and_front();
        let g = grasp_object(&pts, &PLANE, &GraspOptions::default())
            .unwrap()
            .unwrap();
        assert_eq!(g.shape, Shape::Box);
        assert!((g.width - 0.04).abs() < 2e-3, "{}", g.width);
        assert!(g.axis[1].abs() > 0.99, "{:?}", g.axis);
    }

    /// Table y = 0.1 (camera frame, y down; the camera looks along z at
    /// elevation 0, so the line of sight lies in the table plane).
    const SIDE_PLANE: [f64; 4] = [0.0, -1.0, 0.0, 0.1];

    /// The footprint and lateral axis `grasp_object` would give `pts`.
    fn irregular_of(pts: &[Point3]) -> Choice {
        let footprint = crate::pca::plane_aligned_box(pts, &SIDE_PLANE).unwrap();
        let lateral = Vector3::new(1.0, 0.0, 0.0);
        irregular_grasp(pts, &footprint, &lateral, &GraspOptions::default())
    }

    /// The top and front faces of a block on SIDE_PLANE's table, its long side
    /// across the view and its front at z = 0.4, sampled every 2 mm: `long`,
    /// `deep` and `tall` samples along x, z and up.
    fn side_block(long: usize, deep: usize, tall: usize) -> Vec<Point3> {
        let mut pts = Vec::new();
        for i in 0..long {
            let x = i as f32 * 0.002 - long as f32 * 0.001;
            for j in 0..deep {
                pts.push([x, 0.1 - tall as f32 * 0.002, 0.4 + j as f32 * 0.002]);
            }
            for k in 0..tall {
                pts.push([x, 0.1 - k as f32 * 0.002, 0.4]);
            }
        }
        pts
    }

    #[test]
    fn a_laterally_elongated_irregular_object_is_gripped_across_its_narrow_side() {
        // A 180 x 30 mm bar across the view, seen whole from above (its top
        // and its front): a 6:1 footprint.
        let (_, _, axis, width, _) = irregular_of(&side_block(90, 15, 15));
        assert!(axis.z.abs() > 0.99, "not across the narrow side: {axis:?}");
        assert!((width - 0.03).abs() < 0.003, "width {width}");
    }

    #[test]
    fn a_sphere_is_not_plausible_for_a_shallow_bowl_but_is_for_a_ball() {
        // PLANE: table z = 0.5, the camera above it (heights grow toward -z).
        let sphere_at = |r: f64| Primitive::Sphere {
            center: [0.02, 0.01, 0.5 - r],
            radius: r,
        };
        let ball = sphere_front(0.035);
        let ball_box = crate::pca::plane_aligned_box(&ball, &PLANE).unwrap();
        assert!(plausible(&sphere_at(0.035), &PLANE, &ball_box));
        // A bowl's wall: the band of a 10 cm sphere 4-7 cm above the table, 19 cm
        // across but 3 cm tall, which the sphere fits exactly.
        let mut bowl: Vec<Point3> = Vec::new();
        for i in 0..120 {
            let a = std::f64::consts::TAU * i as f64 / 120.0;
            for k in 0..10 {
                let h = 0.04 + 0.003 * k as f64;
                let rh = (0.1f64 * 0.1 - (h - 0.1) * (h - 0.1)).sqrt();
                bowl.push([
                    (0.02 + rh * a.cos()) as f32,
                    (0.01 + rh * a.sin()) as f32,
                    (0.5 - h) as f32,
                ]);
            }
        }
        let bowl_box = crate::pca::plane_aligned_box(&bowl, &PLANE).unwrap();
        assert!(bowl_box.extent[0] > 0.18, "{:?}", bowl_box.extent);
        assert!(!plausible(&sphere_at(0.1), &PLANE, &bowl_box));
    }

    #[test]
    fn a_tall_elongated_object_with_a_visible_top_is_gripped_across_its_narrow_side() {
        // A drill-like block 140 x 64 mm, 190 mm tall, its long side across
        // the view, seen from above the table: its flat front and its top give
        // a 2.2:1 footprint with the whole depth visible, so it is elongated.
        let (_, _, axis, width, _) = irregular_of(&side_block(70, 32, 95));
        assert!(axis.z.abs() > 0.99, "gripped along its length: {axis:?}");
        assert!((width - 0.064).abs() < 0.004, "width {width}");
    }

    #[test]
    fn confidence_is_finite_with_a_zero_residual_limit_and_no_noise() {
        let opts = GraspOptions {
            irregular_rms_m: 0.0,
            sigma_per_m2: 0.0,
            ..Default::default()
        };
        // An axis-aligned box: the box fit's residual is exactly 0, and so is
        // the limit.
        let pts = box_top_and_front();
        let g = grasp_object(&pts, &PLANE, &opts).unwrap().unwrap();
        assert!(g.confidence.is_finite(), "{}", g.confidence);
    }

    /// Either sign of the same plane gives the same grasp and the same
    /// plausibility: heights are measured toward the camera, as the crop and
    /// the boxes measure them (Open3D's `segment_plane` returns either sign).
    #[test]
    fn either_sign_of_the_plane_gives_the_same_grasp() {
        let away = PLANE.map(|c| 0.0 - c);
        let opts = GraspOptions::default();
        for pts in [sphere_front(0.035), box_top_and_front()] {
            let toward = grasp_object(&pts, &PLANE, &opts).unwrap().unwrap();
            let flipped = grasp_object(&pts, &away, &opts).unwrap().unwrap();
            assert_eq!(toward, flipped);
        }
        let ball = sphere_front(0.035);
        let ball_box = crate::pca::plane_aligned_box(&ball, &PLANE).unwrap();
        let sphere = Primitive::Sphere {
            center: [0.02, 0.01, 0.5 - 0.035],
            radius: 0.035,
        };
        assert!(plausible(&sphere, &away, &ball_box));
        let fit_opts = FitOptions::default();
        for fit in [fit_upright_cylinder, fit_lying_cylinder] {
            let (a, b) = (fit(&ball, &PLANE, &fit_opts), fit(&ball, &away, &fit_opts));
            assert_eq!(a.unwrap().primitive, b.unwrap().primitive);
        }
    }

    #[test]
    fn rejects_bad_input() {
        let pts = sphere_front(0.03);
        assert!(grasp_object(&pts[..2], &PLANE, &GraspOptions::default()).is_err());
        assert!(grasp_object(&pts, &[0.0; 4], &GraspOptions::default()).is_err());
        let bad = GraspOptions {
            irregular_rms_m: f64::NAN,
            ..Default::default()
        };
        assert!(grasp_object(&pts, &PLANE, &bad).is_err());
        let mut nan = pts.clone();
        nan[3][1] = f32::NAN;
        assert!(grasp_object(&nan, &PLANE, &GraspOptions::default()).is_err());
    }
}
