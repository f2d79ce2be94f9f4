//! Polygonal-prism crop: the points above the table.
//!
//! PCL `ExtractPolygonalPrismData` semantics: a point is kept when its signed
//! height above the plane (positive on the normal's side, i.e. toward the
//! camera) lies in `[min_height, max_height]` and its projection onto the
//! plane falls inside the convex hull polygon. `margin` grows the polygon by
//! moving every edge outward by that distance (a mitred offset), so objects
//! standing on the table's rim are not clipped; negative values shrink it.
//!
//! An optional range-adaptive floor raises `min_height` to `k z^2` for
//! points at range `z` (the D435's axial noise grows with the square of
//! the range).
//!
//! The polygon must be convex and counter-clockwise in the plane frame of
//! [`crate::hull::plane_frame`] — what [`crate::hull::plane_hull`] returns.
//!
//! Complexity: O(N) height tests, O(N_above · H) polygon tests for the points
//! that pass the height test (most table points fail it first). The height
//! test runs first in f32 against a band widened by a bound on the f32
//! error; only points inside that band (the objects, and points within
//! micrometres of a limit) are decided in f64, so the result is the f64 one.

use crate::hull::{plane_frame, PlaneFrame};
use crate::linalg::{ColumnBlock, COLUMN_BLOCK};
use crate::{PgError, Point3, Result};

/// Height band and hull margin for [`prism_crop`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PrismOptions {
    pub min_height: f64,
    pub max_height: f64,
    pub margin: f64,
    /// Range-adaptive floor: a point at range z must also be at least
    /// `noise_floor_per_m2 * z^2` above the plane (depth noise grows with
    /// z^2, so a fixed floor passes table noise far away). 0 disables it.
    pub noise_floor_per_m2: f64,
}

impl PrismOptions {
    /// A plain band `[min_height, max_height]`, no margin, no noise floor.
    pub fn band(min_height: f64, max_height: f64) -> Self {
        Self {
            min_height,
            max_height,
            margin: 0.0,
            noise_floor_per_m2: 0.0,
        }
    }
}

/// Indices (ascending) of the points inside the prism.
///
/// # Errors
/// [`PgError::InvalidArgument`] for a bad plane, fewer than 3 polygon
/// vertices, a non-convex or clockwise polygon, `min_height > max_height`,
/// non-finite values.
pub fn prism_crop(
    points: &[Point3],
    plane: &[f64; 4],
    polygon: &[[f64; 2]],
    opts: &PrismOptions,
) -> Result<Vec<u32>> {
    let frame = plane_frame(plane)?;
    check_options(opts)?;
    let edges = edge_lines(polygon, opts.margin)?;
    let (candidates, finite) = height_band_candidates(points, &frame, opts);
    if !finite {
        return Err(crate::non_finite_error(points, "points"));
    }
    Ok(inside_prism(points, &candidates, &frame, &edges, opts))
}

simd_dispatch! {
    /// The `candidates` inside the prism, decided in f64: eight points at a
    /// time, each against every edge (no early exit), so the loops vectorise.
    fn inside_prism(
        points: &[Point3],
        candidates: &[u32],
        frame: &PlaneFrame,
        edges: &[[f64; 3]],
        opts: &PrismOptions,
    ) -> Vec<u32> {
        const W: usize = 8;
        let mut out = Vec::with_capacity(candidates.len());
        for chunk in candidates.chunks(W) {
            let (mut x, mut y, mut ok) = ([0f64; W], [0f64; W], [false; W]);
            for (k, &i) in chunk.iter().enumerate() {
                let p = &points[i as usize];
                let h = frame.height(p);
                let z = f64::from(p[2]);
                let floor = opts.min_height.max(opts.noise_floor_per_m2 * z * z);
                ok[k] = h >= floor && h <= opts.max_height;
                [x[k], y[k]] = frame.to_2d(p);
            }
            let mut depth = [f64::INFINITY; W];
            for e in edges {
                for k in 0..W {
                    let d = e[0] * x[k] + e[1] * y[k] + e[2];
                    depth[k] = if d < depth[k] { d } else { depth[k] };
                }
            }
            for (k, &i) in chunk.iter().enumerate() {
                if ok[k] && depth[k] >= 0.0 {
                    out.push(i);
                }
            }
        }
        out
    }
}

simd_dispatch! {
    /// Indices (ascending) of the points whose f32 height is in the band
    /// widened by a bound on its f32 error: a superset of the f64 answer.
    /// Branch-free but for a block with a hit. Also whether every coordinate
    /// is finite, found in the same pass (instead of a pass of its own over
    /// a cloud larger than L2): `c * 0` is 0 for a finite `c`, NaN otherwise.
    fn height_band_candidates(
        points: &[Point3],
        frame: &PlaneFrame,
        opts: &PrismOptions,
    ) -> (Vec<u32>, bool) {
        let [nx, ny, nz] = [frame.n.x as f32, frame.n.y as f32, frame.n.z as f32];
        let d = frame.d as f32;
        let (lo_h, hi_h) = (opts.min_height as f32, opts.max_height as f32);
        // |h_f32 - h| is a few ulps of |n_x x| + |n_y y| + |n_z z| + |d| (|n| = 1,
        // plus the f32 rounding of n, d and the limits); 16 ulps is safe.
        let (ulps, d_abs) = (16.0 * f32::EPSILON, d.abs() + lo_h.abs().max(hi_h.abs()));
        let maybe = |p: &Point3| {
            let h = nx * p[0] + ny * p[1] + nz * p[2] + d;
            let guard = ulps * (p[0].abs() + p[1].abs() + p[2].abs() + d_abs);
            (h + guard >= lo_h) & (h - guard <= hi_h)
        };
        // Blocks of points as coordinate columns first (a transpose), so
        // the test is a plain loop over columns that vectorises 8 wide.
        const BLOCK: usize = COLUMN_BLOCK;
        // Room for every point: reserved, not touched, so no candidate's push
        // reallocates (and copies) the list.
        let mut out = Vec::with_capacity(points.len());
        let blocks = points.chunks_exact(BLOCK);
        let tail = blocks.len() * BLOCK;
        let mut columns = ColumnBlock::new();
        let mut zeros = [0f32; BLOCK];
        for (b, block) in blocks.enumerate() {
            // A whole block: no padding.
            columns.load(block, [0.0; 3]);
            let ColumnBlock { xs, ys, zs } = &columns;
            let mut flags = [false; BLOCK];
            let cols = xs.iter().zip(ys).zip(zs);
            for ((f, zero), ((&x, &y), &z)) in flags.iter_mut().zip(&mut zeros).zip(cols) {
                *f = maybe(&[x, y, z]);
                *zero += x * 0.0 + y * 0.0 + z * 0.0;
            }
            crate::simd::push_flagged(&mut out, (b * BLOCK) as u32, &flags);
        }
        out.extend((tail..points.len()).filter(|&i| maybe(&points[i])).map(|i| i as u32));
        let finite = zeros.iter().all(|&z| z == 0.0)
            && points[tail..].iter().flatten().all(|c| c.is_finite());
        (out, finite)
    }
}

fn check_options(opts: &PrismOptions) -> Result<()> {
    if !(opts.min_height.is_finite() && opts.max_height.is_finite() && opts.margin.is_finite()) {
        return Err(PgError::invalid(
            "min_height/max_height/margin",
            "must be finite",
        ));
    }
    if !(opts.noise_floor_per_m2.is_finite() && opts.noise_floor_per_m2 >= 0.0) {
        return Err(PgError::invalid(
            "noise_sigmas * sigma_per_m2",
            format!("must be finite and >= 0, got {}", opts.noise_floor_per_m2),
        ));
    }
    if opts.min_height > opts.max_height {
        return Err(PgError::invalid(
            "min_height",
            format!("{} > max_height {}", opts.min_height, opts.max_height),
        ));
    }
    Ok(())
}

/// Each edge as an inward unit normal `(a, b)` and offset `c` with
/// `a x + b y + c >= 0` inside (after the margin).
fn edge_lines(polygon: &[[f64; 2]], margin: f64) -> Result<Vec<[f64; 3]>> {
    if polygon.len() < 3 {
        return Err(PgError::too_few("prism polygon", polygon.len(), 3));
    }
    if polygon
        .iter()
        .any(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        return Err(PgError::invalid("polygon", "non-finite vertex"));
    }
    let n = polygon.len();
    let mut lines = Vec::with_capacity(n);
    for i in 0..n {
        let (a, b) = (polygon[i], polygon[(i + 1) % n]);
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let len = (ex * ex + ey * ey).sqrt();
        if len == 0.0 {
            return Err(PgError::invalid("polygon", format!("repeated vertex {i}")));
        }
        // Left normal of a CCW edge points inside.
        let (nx, ny) = (-ey / len, ex / len);
        lines.push([nx, ny, -(nx * a[0] + ny * a[1]) + margin]);
    }
    for i in 0..n {
        let (a, b, c) = (polygon[i], polygon[(i + 1) % n], polygon[(i + 2) % n]);
        let turn = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
        if turn < 0.0 {
            return Err(PgError::invalid(
                "polygon",
                "must be convex and counter-clockwise (as plane_hull returns it)",
            ));
        }
    }
    Ok(lines)
}

#[cfg(test)]
fn inside(frame: &PlaneFrame, edges: &[[f64; 3]], p: &Point3, opts: &PrismOptions) -> bool {
    let h = frame.height(p);
    let z = f64::from(p[2]);
    let floor = opts.min_height.max(opts.noise_floor_per_m2 * z * z);
    if !(h >= floor && h <= opts.max_height) {
        return false;
    }
    let [x, y] = frame.to_2d(p);
    edges.iter().all(|e| e[0] * x + e[1] * y + e[2] >= 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The two-stage crop (f32 band, then eight points at a time in f64)
    /// keeps exactly the points the plain f64 test keeps, margins and noise
    /// floor included, points near every limit included.
    #[test]
    fn matches_the_plain_f64_test() {
        let plane = [0.1, -0.2, -0.97, 0.8];
        let f = plane_frame(&plane).unwrap();
        let cloud = crate::test_cloud(6000, 5, 1.0);
        let pts: Vec<Point3> = cloud
            .iter()
            .map(|p| [p[0] - 0.5, p[1] - 0.5, p[2] * 0.6 + 0.5])
            .collect();
        let ring: Vec<[f64; 2]> = (0..9)
            .map(|k| {
                let (s, c) = (k as f64 * std::f64::consts::TAU / 9.0).sin_cos();
                [0.3 * c + 0.05, 0.25 * s]
            })
            .collect();
        let hull = crate::hull::convex_hull_2d(&ring).unwrap();
        let poly: Vec<[f64; 2]> = hull.iter().map(|&i| ring[i]).collect();
        for opts in [
            PrismOptions::band(0.01, 0.2),
            PrismOptions::band(-0.05, 0.05),
            PrismOptions {
                margin: 0.02,
                noise_floor_per_m2: 0.05,
                ..PrismOptions::band(0.0, 0.3)
            },
        ] {
            let edges = edge_lines(&poly, opts.margin).unwrap();
            let want: Vec<u32> = (0..pts.len() as u32)
                .filter(|&i| inside(&f, &edges, &pts[i as usize], &opts))
                .collect();
            assert!(!want.is_empty());
            assert_eq!(
                prism_crop(&pts, &plane, &poly, &opts).unwrap(),
                want,
                "{opts:?}"
            );
        }
    }

    /// The finiteness test rides on the height pass: a NaN or an infinity
    /// anywhere (in a block or in the tail) is an error naming `points`;
    /// huge finite coordinates are not.
    #[test]
    fn non_finite_points_are_errors_wherever_they_are() {
        let plane = [0.0, 0.0, -1.0, 1.0];
        let poly = [[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]];
        let opts = PrismOptions::band(0.01, 0.5);
        let pts: Vec<Point3> = (0..200).map(|i| [0.001 * i as f32, 0.0, 0.9]).collect();
        for at in [0, 63, 64, 150, 199] {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                for axis in 0..3 {
                    let mut p = pts.clone();
                    p[at][axis] = bad;
                    assert!(
                        matches!(
                            prism_crop(&p, &plane, &poly, &opts),
                            Err(PgError::InvalidArgument { arg: "points", .. })
                        ),
                        "{bad} at {at}.{axis}"
                    );
                }
            }
        }
        let mut p = pts.clone();
        p[5] = [3e38, -3e38, 3e38];
        assert!(prism_crop(&p, &plane, &poly, &opts).is_ok());
    }

    #[test]
    fn keeps_points_above_inside() {
        // Table z = 1 facing the camera at the origin: normal (0,0,-1), d = 1.
        let plane = [0.0, 0.0, -1.0, 1.0];
        let f = plane_frame(&plane).unwrap();
        let corners: Vec<[f64; 2]> = [
            [-0.2f32, -0.2, 1.0],
            [0.2, -0.2, 1.0],
            [0.2, 0.2, 1.0],
            [-0.2, 0.2, 1.0],
        ]
        .iter()
        .map(|p| f.to_2d(p))
        .collect();
        let hull = crate::hull::convex_hull_2d(&corners).unwrap();
        let poly: Vec<[f64; 2]> = hull.iter().map(|&i| corners[i]).collect();
        let pts = [
            [0.0, 0.0, 0.95],
            [0.0, 0.0, 1.0],
            [0.3, 0.0, 0.95],
            [0.0, 0.0, 0.5],
            [0.21, 0.0, 0.95],
        ];
        let opts = PrismOptions::band(0.01, 0.3);
        assert_eq!(prism_crop(&pts, &plane, &poly, &opts).unwrap(), vec![0]);
        // A noise floor of 0.06 z^2 (5.4 cm at z = 0.95) drops the 5 cm point.
        let floor = PrismOptions {
            noise_floor_per_m2: 0.06,
            ..opts
        };
        assert!(prism_crop(&pts, &plane, &poly, &floor).unwrap().is_empty());
        let floor = PrismOptions {
            noise_floor_per_m2: 0.05,
            ..opts
        };
        assert_eq!(prism_crop(&pts, &plane, &poly, &floor).unwrap(), vec![0]);
        let opts = PrismOptions {
            margin: 0.02,
            ..opts
        };
        assert_eq!(prism_crop(&pts, &plane, &poly, &opts).unwrap(), vec![0, 4]);
        let cw: Vec<[f64; 2]> = poly.iter().rev().copied().collect();
        assert!(prism_crop(&pts, &plane, &cw, &opts).is_err());
    }
}
