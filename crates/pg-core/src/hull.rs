//! Convex hull of plane inliers, computed in the plane's own 2-D basis.
//!
//! Plane inliers are noisy but nearly planar, which 3-D hull codes (Qhull,
//! parry3d) treat as a thin 3-D body — slow and fragile. Projecting onto the
//! plane basis (u, v) (see [`plane_frame`]) and running Andrew's monotone
//! chain (1979) in f64 is exact for the projected points, handles duplicates
//! and collinear runs (collinear boundary points are dropped, so vertices are
//! strictly convex), and returns the polygon counter-clockwise in (u, v).
//!
//! Before sorting, the Akl–Toussaint heuristic (1978) discards every point
//! strictly inside the octagon of the extreme points in eight directions:
//! such points cannot be hull vertices, and for a table seen by a camera
//! (a convex region with a near-polygonal outline) that is all but a thin
//! band along the boundary, so the sort sees a few percent of the points.
//!
//! Complexity: O(N) for the filter, O(M log M) for the sort of the M
//! survivors (M = N in the worst case, a cloud on a circle), O(M) chain.

use crate::linalg::plane_basis;
use crate::{PgError, Point3, Result};
use nalgebra::Vector3;

/// An orthonormal frame on a plane: `origin` (the plane point closest to the
/// camera centre), in-plane axes `u`, `v` and the unit normal `n`, with
/// `(u, v, n)` right-handed. Deterministic for a given plane.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneFrame {
    pub origin: Vector3<f64>,
    pub u: Vector3<f64>,
    pub v: Vector3<f64>,
    pub n: Vector3<f64>,
    pub d: f64,
}

/// Build the frame of plane `[a, b, c, d]` (normal need not be unit length).
///
/// # Errors
/// [`PgError::InvalidArgument`] for a non-finite or zero normal.
pub fn plane_frame(plane: &[f64; 4]) -> Result<PlaneFrame> {
    let n = Vector3::new(plane[0], plane[1], plane[2]);
    let len = n.norm();
    if !(len.is_finite() && len > 1e-12 && plane[3].is_finite()) {
        return Err(PgError::invalid(
            "plane",
            format!("needs a finite non-zero normal, got {plane:?}"),
        ));
    }
    let (n, d) = (n / len, plane[3] / len);
    let (u, v) = plane_basis(&n);
    Ok(PlaneFrame {
        origin: -d * n,
        u,
        v,
        n,
        d,
    })
}

impl PlaneFrame {
    /// (u, v) coordinates of the projection of `p` onto the plane.
    #[inline]
    pub fn to_2d(&self, p: &Point3) -> [f64; 2] {
        let q = Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64) - self.origin;
        [q.dot(&self.u), q.dot(&self.v)]
    }

    /// Signed height of `p` above the plane (positive on the normal's side).
    #[inline]
    pub fn height(&self, p: &Point3) -> f64 {
        self.n.x * p[0] as f64 + self.n.y * p[1] as f64 + self.n.z * p[2] as f64 + self.d
    }

    /// The 3-D point at plane coordinates `(x, y)` and height `h`.
    #[inline]
    pub fn to_3d(&self, xy: [f64; 2], h: f64) -> Vector3<f64> {
        self.origin + self.u * xy[0] + self.v * xy[1] + self.n * h
    }
}

#[inline]
fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Below this many points the octagon filter costs more than it saves.
const FILTER_MIN_POINTS: usize = 64;

/// Indices of the points that are not strictly inside the octagon spanned by
/// extreme points in the directions of the eight compass points (all of them
/// when that octagon is degenerate).
///
/// Any input points make a valid octagon (it lies inside the hull), so for
/// large clouds the extremes are taken over every 8th point only; the
/// octagon is then slightly smaller and a few more points survive. A point
/// is dropped only when it is more than `tol` inside every edge, so the
/// octagon's own vertices and anything within rounding of its edges stay.
fn akl_toussaint(pts: &[[f64; 2]]) -> Vec<usize> {
    const DIRS: [[f64; 2]; 8] = [
        [1.0, 0.0],
        [1.0, 1.0],
        [0.0, 1.0],
        [-1.0, 1.0],
        [-1.0, 0.0],
        [-1.0, -1.0],
        [0.0, -1.0],
        [1.0, -1.0],
    ];
    let step = if pts.len() >= 4096 { 8 } else { 1 };
    let mut best = [0usize; 8];
    let mut best_dot = [f64::NEG_INFINITY; 8];
    let mut scale = 0f64;
    for i in (0..pts.len()).step_by(step) {
        let p = pts[i];
        scale = scale.max(p[0].abs()).max(p[1].abs());
        for k in 0..8 {
            let d = DIRS[k][0] * p[0] + DIRS[k][1] * p[1];
            if d > best_dot[k] {
                best_dot[k] = d;
                best[k] = i;
            }
        }
    }
    // Extremes in counter-clockwise direction order are the octagon's
    // vertices counter-clockwise; drop repeats (a vertex extreme in several directions).
    let mut octagon: Vec<[f64; 2]> = Vec::with_capacity(8);
    for &i in &best {
        if octagon.last() != Some(&pts[i]) && octagon.first() != Some(&pts[i]) {
            octagon.push(pts[i]);
        }
    }
    let n = octagon.len();
    if n < 3 || polygon_area(&octagon) <= 0.0 {
        return (0..pts.len()).collect();
    }
    // Edge k as a unit inward normal (a, b) and offset c: a x + b y + c is the
    // distance inside the edge's line. Padded to eight edges by repeating the
    // first, so the test below is a fixed-size, branch-free loop.
    let mut lines = [[0f64; 3]; 8];
    for (k, line) in lines.iter_mut().enumerate() {
        let (a, b) = (octagon[k % n], octagon[(k + 1) % n]);
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let len = (ex * ex + ey * ey).sqrt();
        let (nx, ny) = (-ey / len, ex / len);
        *line = [nx, ny, -(nx * a[0] + ny * a[1])];
    }
    let tol = 1e-9 * (1.0 + scale);
    let mut keep = Vec::with_capacity(pts.len() / 8 + 8);
    for (i, p) in pts.iter().enumerate() {
        let mut depth = f64::INFINITY;
        for l in &lines {
            let d = l[0] * p[0] + l[1] * p[1] + l[2];
            depth = if d < depth { d } else { depth };
        }
        if depth <= tol {
            keep.push(i);
        }
    }
    keep
}

/// Indices of the convex hull vertices of `pts`, counter-clockwise, no
/// collinear or repeated vertices.
///
/// # Errors
/// [`PgError::TooFewPoints`] / [`PgError::Degenerate`] when fewer than three
/// non-collinear distinct points exist; non-finite input is rejected.
pub fn convex_hull_2d(pts: &[[f64; 2]]) -> Result<Vec<usize>> {
    if pts.iter().any(|p| !(p[0].is_finite() && p[1].is_finite())) {
        return Err(PgError::invalid("points", "non-finite coordinate"));
    }
    if pts.len() < 3 {
        return Err(PgError::too_few("convex_hull", pts.len(), 3));
    }
    let order: Vec<usize> = if pts.len() >= FILTER_MIN_POINTS {
        akl_toussaint(pts)
    } else {
        (0..pts.len()).collect()
    };
    monotone_chain(pts, order)
}

/// Andrew's monotone chain over `pts[order]`.
fn monotone_chain(pts: &[[f64; 2]], mut order: Vec<usize>) -> Result<Vec<usize>> {
    order.sort_unstable_by(|&a, &b| {
        pts[a][0]
            .total_cmp(&pts[b][0])
            .then(pts[a][1].total_cmp(&pts[b][1]))
            .then(a.cmp(&b))
    });
    order.dedup_by(|a, b| pts[*a] == pts[*b]);
    if order.len() < 3 {
        return Err(PgError::degenerate(
            "convex_hull",
            format!("only {} distinct points", order.len()),
        ));
    }
    let mut hull: Vec<usize> = Vec::with_capacity(order.len() + 1);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &usize>> = if pass == 0 {
            Box::new(order.iter())
        } else {
            Box::new(order.iter().rev())
        };
        for &i in iter {
            while hull.len() >= start + 2
                && cross(pts[hull[hull.len() - 2]], pts[hull[hull.len() - 1]], pts[i]) <= 0.0
            {
                hull.pop();
            }
            hull.push(i);
        }
        hull.pop(); // the last point of each chain starts the other one
    }
    if hull.len() < 3 {
        return Err(PgError::degenerate(
            "convex_hull",
            "all points are collinear",
        ));
    }
    Ok(hull)
}

/// Signed area (positive for counter-clockwise) of a polygon.
pub fn polygon_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| cross([0.0, 0.0], poly[i], poly[(i + 1) % n]))
        .sum::<f64>()
        * 0.5
}

/// The hull of a plane's inliers: polygon in the plane frame and its 3-D
/// vertices (projected onto the plane), plus the input index of each vertex.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneHull {
    pub frame: PlaneFrame,
    pub polygon: Vec<[f64; 2]>,
    pub vertices: Vec<Point3>,
    pub indices: Vec<u32>,
}

/// Convex hull of `points[idx]` (all points when `idx` is `None`) projected
/// onto `plane`.
///
/// # Errors
/// As [`convex_hull_2d`] and [`plane_frame`]; out-of-range indices.
pub fn plane_hull(points: &[Point3], idx: Option<&[u32]>, plane: &[f64; 4]) -> Result<PlaneHull> {
    let frame = plane_frame(plane)?;
    crate::check_finite(points, "points")?;
    let sel: Vec<u32> = match idx {
        Some(ix) => {
            if let Some(&bad) = ix.iter().find(|&&i| i as usize >= points.len()) {
                return Err(PgError::invalid(
                    "indices",
                    format!("index {bad} out of range for {} points", points.len()),
                ));
            }
            ix.to_vec()
        }
        None => (0..points.len() as u32).collect(),
    };
    let pts2: Vec<[f64; 2]> = sel
        .iter()
        .map(|&i| frame.to_2d(&points[i as usize]))
        .collect();
    let hull = convex_hull_2d(&pts2)?;
    let polygon: Vec<[f64; 2]> = hull.iter().map(|&k| pts2[k]).collect();
    let vertices = polygon
        .iter()
        .map(|&xy| {
            let p = frame.to_3d(xy, 0.0);
            [p.x as f32, p.y as f32, p.z as f32]
        })
        .collect();
    let indices = hull.iter().map(|&k| sel[k]).collect();
    Ok(PlaneHull {
        frame,
        polygon,
        vertices,
        indices,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_with_collinear_and_duplicates() {
        let pts = [
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.0],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.0, 0.5],
        ];
        let h = convex_hull_2d(&pts).unwrap();
        assert_eq!(h.len(), 4);
        let poly: Vec<[f64; 2]> = h.iter().map(|&i| pts[i]).collect();
        assert!((polygon_area(&poly) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn degenerate_cases_are_errors() {
        assert!(convex_hull_2d(&[[0.0, 0.0], [1.0, 1.0]]).is_err());
        assert!(convex_hull_2d(&[[0.0, 0.0]; 5]).is_err());
        assert!(convex_hull_2d(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0], [3.0, 3.0]]).is_err());
        assert!(convex_hull_2d(&[[0.0, 0.0], [f64::NAN, 1.0], [2.0, 0.0]]).is_err());
    }

    #[test]
    fn filter_keeps_the_hull_of_random_clouds() {
        let mut s = 5u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        };
        for n in [64, 100, 1000, 5000] {
            let disc: Vec<[f64; 2]> = (0..n)
                .map(|_| {
                    let (r, t) = (rnd().sqrt(), rnd() * std::f64::consts::TAU);
                    [r * t.cos(), r * t.sin()]
                })
                .collect();
            let grid: Vec<[f64; 2]> = (0..n)
                .map(|i| [(i % 37) as f64 * 0.1, (i / 37) as f64 * 0.1])
                .collect();
            let circle: Vec<[f64; 2]> = (0..n)
                .map(|i| (i as f64 * 0.7).sin_cos())
                .map(|(s, c)| [c, s])
                .collect();
            for pts in [disc, grid, circle] {
                let filtered = convex_hull_2d(&pts).unwrap();
                let unfiltered = monotone_chain(&pts, (0..pts.len()).collect()).unwrap();
                assert_eq!(filtered, unfiltered, "n = {n}");
                assert!(akl_toussaint(&pts).len() <= pts.len());
            }
        }
    }

    #[test]
    fn plane_hull_round_trips_to_3d() {
        let pts: Vec<Point3> = vec![
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 1.0],
            [1.0, 1.0, 1.0],
            [0.0, 1.0, 1.0],
            [0.5, 0.5, 1.0],
        ];
        let h = plane_hull(&pts, None, &[0.0, 0.0, -1.0, 1.0]).unwrap();
        assert_eq!(h.vertices.len(), 4);
        for v in &h.vertices {
            assert!((v[2] - 1.0).abs() < 1e-6);
        }
        assert!((polygon_area(&h.polygon) - 1.0).abs() < 1e-9);
    }
}
