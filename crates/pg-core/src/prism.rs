//! Polygonal-prism crop: the points above the table.
//!
//! PCL `ExtractPolygonalPrismData` semantics: a point is kept when its signed
//! height above the plane lies in `[min_height, max_height]` and its
//! projection onto the plane falls inside the convex hull polygon. `margin`
//! grows the polygon by moving every edge outward by that distance (a mitred
//! offset), so objects standing on the table's rim are not clipped; negative
//! values shrink it.
//!
//! Heights are measured toward the camera: as PCL does (it flips the plane
//! toward its viewpoint, the origin by default), a plane whose normal faces
//! away from the camera centre (the origin; `d < 0` for a unit normal) is
//! flipped first, so both signs of the same plane (Open3D's `segment_plane`
//! returns either) crop the same points, those on the camera's side. A
//! plane through the origin (`d == 0`) has no camera side: its sign is kept
//! as given. Negative heights are below the table (away from the camera):
//! `[-0.03, -0.005]` is the band 5 mm to 3 cm under it. Only the height is
//! flipped: the polygon stays in the 2-D frame of the plane as given
//! ([`crate::hull::plane_frame`]), so a polygon that `plane_hull` returned
//! for that same plane, of either sign, fits.
//!
//! An optional range-adaptive noise floor keeps the band `k z^2` away from
//! the plane for points at range `z` (the D435's axial noise grows with the
//! square of the range): for a band reaching above the plane
//! (`max_height > 0`) it raises `min_height` to `k z^2`; for a band wholly at
//! or below it (`max_height <= 0`) it lowers `max_height` to `-k z^2`.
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

/// Indices (ascending) of the points inside the prism; heights are taken
/// toward the camera centre (the origin) whichever sign `plane` has (see
/// the module doc).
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
    let frame = heights_toward_camera(plane_frame(plane)?);
    check_options(opts)?;
    let edges = edge_lines(polygon, opts.margin)?;
    let (candidates, finite) = height_band_candidates(points, &frame, opts);
    if !finite {
        return Err(crate::non_finite_error(points, "points"));
    }
    Ok(inside_prism(points, &candidates, &frame, &edges, opts))
}

/// `frame` with its normal (and `d`) negated when the camera centre, the
/// origin, is below the plane (`d < 0`), so that heights are positive
/// toward the camera, as PCL's viewpoint flip makes them. `origin`, `u` and
/// `v` stay: 2-D coordinates (the polygon's) are those of the plane as
/// given. (The flipped `(u, v, n)` is left-handed; the crop only takes
/// heights and 2-D coordinates from it.) A plane through the origin keeps
/// its sign.
fn heights_toward_camera(frame: PlaneFrame) -> PlaneFrame {
    if frame.d < 0.0 {
        PlaneFrame {
            n: -frame.n,
            d: -frame.d,
            ..frame
        }
    } else {
        frame
    }
}

/// The height band `[lo, hi]` a point at range `z` must be in: the options'
/// band with the noise floor applied on the side of the plane the band is
/// on (see the module doc).
#[inline]
fn band_at(opts: &PrismOptions, z: f64) -> (f64, f64) {
    let floor = opts.noise_floor_per_m2 * z * z;
    if floor <= 0.0 {
        (opts.min_height, opts.max_height)
    } else if opts.max_height > 0.0 {
        (opts.min_height.max(floor), opts.max_height)
    } else {
        (opts.min_height, opts.max_height.min(-floor))
    }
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
                let (lo, hi) = band_at(opts, f64::from(p[2]));
                ok[k] = h >= lo && h <= hi;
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
    let floor = opts.noise_floor_per_m2 * z * z;
    let ok = if floor <= 0.0 {
        h >= opts.min_height && h <= opts.max_height
    } else if opts.max_height > 0.0 {
        h >= opts.min_height && h >= floor && h <= opts.max_height
    } else {
        h >= opts.min_height && h <= opts.max_height && h <= -floor
    };
    if !ok {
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

    /// The convex hull of `corners` projected onto `plane`, in `plane`'s own
    /// 2-D frame (what `plane_hull` returns for that plane).
    fn polygon_on(plane: &[f64; 4], corners: &[Point3]) -> Vec<[f64; 2]> {
        let f = plane_frame(plane).unwrap();
        let c: Vec<[f64; 2]> = corners.iter().map(|p| f.to_2d(p)).collect();
        let hull = crate::hull::convex_hull_2d(&c).unwrap();
        hull.iter().map(|&i| c[i]).collect()
    }

    /// A square of half-side `r` around the camera axis at depth `z`.
    fn square_on(plane: &[f64; 4], r: f32, z: f32) -> Vec<[f64; 2]> {
        polygon_on(plane, &[[-r, -r, z], [r, -r, z], [r, r, z], [-r, r, z]])
    }

    /// Both signs of a plane crop the points on the camera's side (PCL's
    /// viewpoint flip), each with the polygon `plane_hull` gives for that
    /// sign; a plane through the origin keeps the sign it is given.
    #[test]
    fn either_sign_of_the_plane_crops_toward_the_camera() {
        let toward = [0.0, 0.0, -1.0, 0.8];
        let away = [0.0, 0.0, 1.0, -0.8];
        let pts = [
            [0.0, 0.0, 0.75],  // 5 cm above the table, toward the camera
            [0.01, 0.0, 0.8],  // on it
            [0.0, 0.01, 0.85], // 5 cm under it
            [0.5, 0.0, 0.75],  // above, outside the polygon
        ];
        let opts = PrismOptions::band(0.01, 0.5);
        for plane in [toward, away, [0.0, 0.0, 2.0, -1.6]] {
            let poly = square_on(&plane, 0.2, 0.8);
            assert_eq!(prism_crop(&pts, &plane, &poly, &opts).unwrap(), vec![0]);
            // Negative heights are under the table, for either sign too.
            let below = PrismOptions::band(-0.1, -0.01);
            assert_eq!(prism_crop(&pts, &plane, &poly, &below).unwrap(), vec![2]);
        }
        // Through the origin (d = 0): no camera side, the sign is kept.
        let wall = [1.0, 0.0, 0.0, 0.0];
        let minus = [-1.0, 0.0, 0.0, 0.0];
        let side = [[0.05, 0.0, 1.0], [-0.05, 0.0, 1.0]];
        let opts = PrismOptions::band(0.01, 0.5);
        let on_wall = [
            [0.0f32, -2.0, -2.0],
            [0.0, 2.0, -2.0],
            [0.0, 2.0, 2.0],
            [0.0, -2.0, 2.0],
        ];
        let (poly_wall, poly_minus) = (polygon_on(&wall, &on_wall), polygon_on(&minus, &on_wall));
        assert_eq!(
            prism_crop(&side, &wall, &poly_wall, &opts).unwrap(),
            vec![0]
        );
        assert_eq!(
            prism_crop(&side, &minus, &poly_minus, &opts).unwrap(),
            vec![1]
        );
    }

    /// A band below the plane takes the noise floor on its own side (its
    /// top lowered to `-k z^2`), mirroring a band above: the same points as
    /// the band above on the mirrored cloud. Without a floor, a negative
    /// `min_height` is honoured (it was clamped to 0).
    #[test]
    fn bands_below_the_plane_mirror_bands_above() {
        let plane = [0.0, 0.0, -1.0, 1.0];
        let poly = square_on(&plane, 0.3, 1.0);
        // Heights -4 cm .. +4 cm, 1 mm apart, at range ~1 m.
        let above: Vec<Point3> = (0..=80)
            .map(|i| [0.001 * i as f32, 0.0, 1.0 - (i as f32 - 40.0) * 0.001])
            .collect();
        // The same offsets from the plane, on the other side (z mirrored
        // about the table at z = 1).
        let mirrored: Vec<Point3> = above.iter().map(|p| [p[0], p[1], 2.0 - p[2]]).collect();
        let floor = 0.01; // 1 cm at z = 1 m
        let up = PrismOptions {
            noise_floor_per_m2: floor,
            ..PrismOptions::band(0.002, 0.0305)
        };
        let down = PrismOptions {
            noise_floor_per_m2: floor,
            ..PrismOptions::band(-0.0305, -0.002)
        };
        let kept_up = prism_crop(&above, &plane, &poly, &up).unwrap();
        let kept_down = prism_crop(&mirrored, &plane, &poly, &down).unwrap();
        assert!(!kept_up.is_empty());
        // The mirror moves z, so the floor k z^2 differs slightly between a
        // point and its mirror: compare the heights kept, to a millimetre.
        let h = |p: &Point3| f64::from(1.0 - p[2]);
        let hu: Vec<i64> = kept_up
            .iter()
            .map(|&i| (h(&above[i as usize]) * 1e3).round() as i64)
            .collect();
        let hd: Vec<i64> = kept_down
            .iter()
            .map(|&i| (-h(&mirrored[i as usize]) * 1e3).round() as i64)
            .collect();
        assert!(hu.iter().all(|&x| (10..=30).contains(&x)), "{hu:?}");
        assert!(hd.iter().all(|&x| (10..=30).contains(&x)), "{hd:?}");
        assert!(hu.len().abs_diff(hd.len()) <= 1, "{hu:?} vs {hd:?}");
        // No floor: a negative min_height keeps points under the plane.
        let straddle = PrismOptions::band(-0.0205, 0.0205);
        let kept = prism_crop(&above, &plane, &poly, &straddle).unwrap();
        assert_eq!(kept.len(), 41, "{kept:?}");
        assert!(prism_crop(&above, &plane, &poly, &PrismOptions::band(0.02, -0.02)).is_err());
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
