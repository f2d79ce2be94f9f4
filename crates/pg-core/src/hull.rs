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
//! strictly inside a polygon of extreme points (such points cannot be hull
//! vertices), twice: the octagon of the extremes in eight directions, then
//! the 32-gon of the extremes of what is left. For a table seen by a camera
//! (a convex region with a near-polygonal outline) the first leaves a band
//! along the boundary and the second a few hundred points, so the sort sees
//! well under 1 % of the cloud. The filters run on coordinate columns in
//! loops that vectorise (AVX-512 or AVX2, chosen at run time).
//!
//! [`plane_hull`] on a large cloud first tests every point against the
//! 16-gon of the extremes of a subsample, in f32 (fused multiply-adds),
//! straight from its camera-frame coordinates, with a tolerance above the
//! f32 rounding (so no possible vertex is dropped); only the band left
//! along the boundary (about 1 % of a table seen by a depth camera, whose
//! range cut is an arc: an octagon left a tenth) is projected in f64 for
//! the steps above. Most points are dropped sooner, by four of those
//! edges' cost: inside the largest quadrilateral on the 16-gon's vertices
//! by the same tolerance, a point is as far inside the 16-gon.
//!
//! Complexity: O(N) for the filters, O(M log M) for the sort of the M
//! survivors (M = N in the worst case, a cloud on a circle), O(M) chain.

use crate::linalg::{plane_basis, ColumnBlock, COLUMN_BLOCK};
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

/// Directions of the finer filter polygon; every fourth makes the octagon.
const DIRECTIONS: usize = 32;

/// Points as two coordinate columns, so the filter loops vectorise.
#[derive(Debug, Clone, Copy)]
struct Columns<'a> {
    u: &'a [f64],
    v: &'a [f64],
}

impl Columns<'_> {
    #[inline]
    fn at(&self, i: usize) -> [f64; 2] {
        [self.u[i], self.v[i]]
    }
}

/// Unit directions at `TAU k / DIRECTIONS`, counter-clockwise from +u
/// (computed once: each hull asked for 32 `sin_cos`).
fn directions() -> &'static [[f64; 2]; DIRECTIONS] {
    static DIRS: std::sync::OnceLock<[[f64; 2]; DIRECTIONS]> = std::sync::OnceLock::new();
    DIRS.get_or_init(|| {
        std::array::from_fn(|k| {
            let (s, c) = (std::f64::consts::TAU * k as f64 / DIRECTIONS as f64).sin_cos();
            [c, s]
        })
    })
}

/// For each direction, the first point with the largest dot product
/// (`usize::MAX` for no points). All directions are tested per point at
/// once, so the loop over them vectorises.
#[inline(always)]
fn extremes_in<const D: usize>(pts: Columns<'_>, dirs: &[[f64; 2]; D]) -> [usize; D] {
    let dx: [f64; D] = std::array::from_fn(|k| dirs[k][0]);
    let dy: [f64; D] = std::array::from_fn(|k| dirs[k][1]);
    let mut best = [usize::MAX; D];
    let mut best_dot = [f64::NEG_INFINITY; D];
    for (i, (&x, &y)) in pts.u.iter().zip(pts.v).enumerate() {
        for k in 0..D {
            let dot = dx[k] * x + dy[k] * y;
            let better = dot > best_dot[k];
            best_dot[k] = if better { dot } else { best_dot[k] };
            best[k] = if better { i } else { best[k] };
        }
    }
    best
}

simd_dispatch! {
    /// [`extremes_in`] in the filter polygon's [`DIRECTIONS`].
    fn extremes(pts: Columns<'_>, dirs: &[[f64; 2]; DIRECTIONS]) -> [usize; DIRECTIONS] {
        extremes_in(pts, dirs)
    }
}

/// Edges of the polygon [`prefilter`] tests every point against: 16 leave
/// an eighth of the octagon's band for a tenth more work in the test.
const BAND_EDGES: usize = 16;

simd_dispatch! {
    /// [`extremes_in`] in the [`BAND_EDGES`] directions of [`prefilter`]'s polygon.
    fn band_extremes(pts: Columns<'_>, dirs: &[[f64; 2]; BAND_EDGES]) -> [usize; BAND_EDGES] {
        extremes_in(pts, dirs)
    }
}

simd_dispatch! {
    /// [`extremes_in`] in the octagon's eight directions (a quarter of the
    /// work of all [`DIRECTIONS`], of which only these are used).
    fn octagon_extremes(pts: Columns<'_>, dirs: &[[f64; 2]; 8]) -> [usize; 8] {
        extremes_in(pts, dirs)
    }
}

/// The polygon through the points `pts[i]` for `i` in `extreme` (extreme
/// points in counter-clockwise directions), repeats dropped; `None` when it
/// has no area.
///
/// Its vertices are input points, so it lies inside the hull, and extreme
/// points in increasing direction angle run counter-clockwise around the
/// hull, so the polygon is convex and counter-clockwise.
fn extreme_polygon(
    pts: Columns<'_>,
    extreme: impl Iterator<Item = usize>,
) -> Option<Vec<[f64; 2]>> {
    let mut polygon: Vec<[f64; 2]> = Vec::with_capacity(DIRECTIONS);
    for i in extreme {
        if i == usize::MAX {
            return None;
        }
        let p = pts.at(i);
        if polygon.last() != Some(&p) && polygon.first() != Some(&p) {
            polygon.push(p);
        }
    }
    (polygon.len() >= 3 && polygon_area(&polygon) > 0.0).then_some(polygon)
}

/// The polygon of the extremes of `sample` in the eight compass directions
/// ([`extreme_polygon`]).
fn compass_octagon(sample: Columns<'_>) -> Option<Vec<[f64; 2]>> {
    extreme_polygon(
        sample,
        octagon_extremes(sample, &spaced_directions()).into_iter(),
    )
}

/// `D` of the [`directions`], evenly spaced (`D` divides [`DIRECTIONS`]).
fn spaced_directions<const D: usize>() -> [[f64; 2]; D] {
    let dirs = directions();
    std::array::from_fn(|k| dirs[k * (DIRECTIONS / D)])
}

/// The points `pts[ix]` as new columns.
fn gather(pts: Columns<'_>, ix: impl Iterator<Item = usize>) -> (Vec<f64>, Vec<f64>) {
    ix.map(|i| (pts.u[i], pts.v[i])).unzip()
}

/// Edge lines of a counter-clockwise polygon as unit inward normals and
/// offsets (`a x + b y + c` is the distance inside the edge's line), padded
/// to a multiple of four edges by repeating the first, so the test loops
/// have no remainder.
fn inward_lines(polygon: &[[f64; 2]]) -> Vec<[f64; 3]> {
    let n = polygon.len();
    let padded = n.div_ceil(4) * 4;
    (0..padded)
        .map(|k| {
            let (a, b) = (polygon[k % n], polygon[(k + 1) % n]);
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let len = (ex * ex + ey * ey).sqrt();
            let (nx, ny) = (-ey / len, ex / len);
            [nx, ny, -(nx * a[0] + ny * a[1])]
        })
        .collect()
}

simd_dispatch! {
    /// Indices of the points (all of `pts`, in order) that are not more than
    /// `tol` inside every line of `lines`: 8 points at a time, branch-free
    /// but for the rare chunk with a survivor.
    fn not_inside_all(pts: Columns<'_>, lines: &[[f64; 3]], tol: f64) -> Vec<usize> {
        const W: usize = 8;
        let mut keep = Vec::with_capacity(pts.u.len() / 8 + 8);
        let chunks = pts.u.chunks_exact(W).zip(pts.v.chunks_exact(W));
        let tail = chunks.len() * W;
        // Each line as three scalars (given the rows as [f64; 3], LLVM
        // vectorised across a row's coefficients and shuffled; 8 % faster).
        let coef = |k: usize| -> Vec<f64> { lines.iter().map(|l| l[k]).collect() };
        let (la, lb, lc) = (coef(0), coef(1), coef(2));
        for (c, (cu, cv)) in chunks.enumerate() {
            let mut depth = [f64::INFINITY; W];
            for ((&a, &b), &l2) in la.iter().zip(&lb).zip(&lc) {
                for j in 0..W {
                    let d = a * cu[j] + b * cv[j] + l2;
                    depth[j] = if d < depth[j] { d } else { depth[j] };
                }
            }
            let mut outside = 0u32;
            for (j, &d) in depth.iter().enumerate() {
                outside |= u32::from(d <= tol) << j;
            }
            while outside != 0 {
                keep.push(c * W + outside.trailing_zeros() as usize);
                outside &= outside - 1;
            }
        }
        for i in tail..pts.u.len() {
            let mut depth = f64::INFINITY;
            for l in lines {
                let d = l[0] * pts.u[i] + l[1] * pts.v[i] + l[2];
                depth = if d < depth { d } else { depth };
            }
            if depth <= tol {
                keep.push(i);
            }
        }
        keep
    }
}

simd_dispatch! {
    /// The largest `|x|` (0 for none), in eight independent lanes so the
    /// loop vectorises.
    fn max_abs(xs: &[f64]) -> f64 {
        let mut lanes = [0f64; 8];
        let chunks = xs.chunks_exact(8);
        let tail = chunks.remainder();
        for c in chunks {
            for (m, x) in lanes.iter_mut().zip(c) {
                *m = if x.abs() > *m { x.abs() } else { *m };
            }
        }
        tail.iter().chain(&lanes).fold(0f64, |m, x| m.max(x.abs()))
    }
}

/// Indices (ascending) of the points that may be hull vertices: the
/// Akl–Toussaint filter, twice.
///
/// 1. The octagon of the extremes in the eight compass directions, taken
///    over every 8th point of a large cloud (any points give a valid inner
///    polygon; a subsample only makes it slightly smaller), drops all but a
///    band along the boundary. Skipped when `banded`: the caller has cut the
///    cloud to such a band already ([`prefilter`]), and the octagon of the
///    band is the same octagon, which would drop almost nothing.
/// 2. The polygon of extremes of the band in 32 directions drops most of it.
///    On a band of thousands, the extremes of every 4th point: again a valid
///    inner polygon, a quarter of the work, and a few more survivors for the
///    sort (on the bench table, 330 instead of 170 of a 5000-point band).
///
/// A point is dropped only when it is more than `tol` inside every edge, so
/// polygon vertices and anything within rounding of an edge stay. When a
/// polygon is degenerate (no area), its step keeps every point.
fn akl_toussaint(pts: Columns<'_>, banded: bool) -> Vec<usize> {
    let n = pts.u.len();
    let scale = max_abs(pts.u).max(max_abs(pts.v));
    let tol = 1e-9 * (1.0 + scale);
    let dirs = directions();
    let sampled = |n: usize, step: usize| if n >= 4096 { step } else { 1 };
    // Every `step`-th point of `of` as columns, borrowed for a step of 1.
    let every = |of: Columns<'_>, step: usize| -> Option<(Vec<f64>, Vec<f64>)> {
        (step > 1).then(|| gather(of, (0..of.u.len()).step_by(step)))
    };
    let coarse = if banded {
        (0..n).collect()
    } else {
        let owned = every(pts, sampled(n, 8));
        let sample = owned.as_ref().map_or(pts, |(u, v)| Columns { u, v });
        match compass_octagon(sample) {
            Some(octagon) => not_inside_all(pts, &inward_lines(&octagon), tol),
            None => (0..n).collect(),
        }
    };
    if coarse.len() < FILTER_MIN_POINTS {
        return coarse;
    }
    // `coarse` is ascending, so it is every point exactly when it is as long.
    let owned = (coarse.len() < n).then(|| gather(pts, coarse.iter().copied()));
    let band = owned.as_ref().map_or(pts, |(u, v)| Columns { u, v });
    let owned = every(band, sampled(coarse.len(), 4));
    let extreme = owned.as_ref().map_or(band, |(u, v)| Columns { u, v });
    match extreme_polygon(extreme, extremes(extreme, dirs).into_iter()) {
        Some(polygon) => not_inside_all(band, &inward_lines(&polygon), tol)
            .into_iter()
            .map(|k| coarse[k])
            .collect(),
        None => coarse,
    }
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
    let u: Vec<f64> = pts.iter().map(|p| p[0]).collect();
    let v: Vec<f64> = pts.iter().map(|p| p[1]).collect();
    hull_of_columns(Columns { u: &u, v: &v }, false)
}

/// [`convex_hull_2d`] of finite points given as columns `u`, `v` (of equal
/// length): no copy into columns.
pub(crate) fn convex_hull_columns(u: &[f64], v: &[f64]) -> Result<Vec<usize>> {
    hull_of_columns(Columns { u, v }, false)
}

/// [`convex_hull_2d`] of finite points given as columns; `banded` as in
/// [`akl_toussaint`].
fn hull_of_columns(pts: Columns<'_>, banded: bool) -> Result<Vec<usize>> {
    let n = pts.u.len();
    if n < 3 {
        return Err(PgError::too_few("convex_hull", n, 3));
    }
    let order: Vec<usize> = if n >= FILTER_MIN_POINTS {
        akl_toussaint(pts, banded)
    } else {
        (0..n).collect()
    };
    monotone_chain(pts, order)
}

/// Andrew's monotone chain over `pts[order]`.
fn monotone_chain(pts: Columns<'_>, mut order: Vec<usize>) -> Result<Vec<usize>> {
    order.sort_unstable_by(|&a, &b| {
        pts.u[a]
            .total_cmp(&pts.u[b])
            .then(pts.v[a].total_cmp(&pts.v[b]))
            .then(a.cmp(&b))
    });
    order.dedup_by(|a, b| pts.at(*a) == pts.at(*b));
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
                && cross(
                    pts.at(hull[hull.len() - 2]),
                    pts.at(hull[hull.len() - 1]),
                    pts.at(i),
                ) <= 0.0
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

simd_dispatch! {
    /// Plane coordinates of `points[ix]` as two columns (indices checked by
    /// the caller). Indices are clamped in the loop, so it has no bounds
    /// check to stop it vectorising (gathers).
    fn project_indexed(
        frame: &PlaneFrame,
        points: &[Point3],
        ix: &[u32],
    ) -> Result<(Vec<f64>, Vec<f64>)> {
        let last = points.len().saturating_sub(1);
        let column = || PgError::try_filled(ix.len(), 0f64, "the hull's plane coordinates");
        let (mut u, mut v) = (column()?, column()?);
        for ((&i, uo), vo) in ix.iter().zip(&mut u).zip(&mut v) {
            let p = points.get((i as usize).min(last)).copied().unwrap_or_default();
            [*uo, *vo] = frame.to_2d(&p);
        }
        Ok((u, v))
    }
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

/// Below this many points [`plane_hull`] goes straight to the f64 filters.
const PREFILTER_MIN_POINTS: usize = 4096;

/// The first `N` edges of a convex polygon (repeated cyclically when it
/// has fewer) as planes in the camera frame, `[ax, ay, az, b]` with
/// `a . p + b` the (f64) depth of `p`'s projection inside the edge, rounded
/// to f32; and the largest `|b|`.
fn edge_planes<const N: usize>(frame: &PlaneFrame, lines: &[[f64; 3]]) -> ([[f32; 4]; N], f64) {
    let mut largest = 0f64;
    let planes = std::array::from_fn(|i| {
        let [a, b, c] = lines[i % lines.len()];
        let normal = frame.u * a + frame.v * b;
        let offset = c - normal.dot(&frame.origin);
        largest = largest.max(offset.abs());
        [
            normal.x as f32,
            normal.y as f32,
            normal.z as f32,
            offset as f32,
        ]
    });
    (planes, largest)
}

/// Whether `p` is not more than `slope * |p|_1 + floor` inside every edge
/// plane of `e` (coefficient k of edge i at `e[k][i]`). A function, not a
/// closure: at 16 edges LLVM stopped inlining the closure into the SIMD
/// build, and the test ran scalar.
#[inline(always)]
fn outside<const N: usize>(p: [f32; 3], e: &[[f32; N]; 4], slope: f32, floor: f32) -> bool {
    let [x, y, z] = p;
    let mut depth = f32::INFINITY;
    let [ax, ay, az, b] = e;
    for (((&ax, &ay), &az), &b) in ax.iter().zip(ay).zip(az).zip(b) {
        // Fused: three FMAs an edge in the SIMD builds (exact products, so
        // the error bound of `prefilter` only loosens).
        let d = ax.mul_add(x, ay.mul_add(y, az.mul_add(z, b)));
        depth = if d < depth { d } else { depth };
    }
    depth <= slope * (x.abs() + y.abs() + z.abs()) + floor
}

/// Edge planes as coefficient columns: coefficient k of every edge.
fn edge_columns<const N: usize>(planes: &[[f32; 4]; N]) -> [[f32; N]; 4] {
    std::array::from_fn(|k| std::array::from_fn(|i| planes[i][k]))
}

simd_dispatch! {
    /// Positions (ascending, into `ix`, or into `points` for `None`; indices
    /// already checked) of the points whose f32 depth inside the polygon of
    /// edge `planes` is at most `slope * |p|_1 + floor`: every point that is
    /// not more than that inside all its edges. A block of 64 points at a
    /// time is gathered (through `ix`) into coordinate columns on the stack,
    /// then tested with the planes unrolled, so the test vectorises; the
    /// columns stay in L1 and no cloud-sized buffer is allocated and zeroed.
    ///
    /// First, every point is tested against the four planes of `inner`, a
    /// quadrilateral inside the polygon: a point deeper than that inside it
    /// is as deep inside the polygon, and most points are. Only the others
    /// (copied, in order, into a block of their own) take the test of all
    /// the polygon's edges.
    fn polygon_band(
        points: &[Point3],
        ix: Option<&[u32]>,
        planes: &[[f32; 4]; BAND_EDGES],
        inner: &[[f32; 4]; 4],
        slope: f32,
        floor: f32,
    ) -> Vec<u32> {
        const BLOCK: usize = COLUMN_BLOCK;
        // A block's flags make one u64 mask.
        const _: () = assert!(BLOCK == 64);
        let n = ix.map_or(points.len(), <[u32]>::len);
        let (edges, inner) = (edge_columns(planes), edge_columns(inner));
        let mut keep = Vec::with_capacity(n / 8 + 8);
        let mut columns = ColumnBlock::new();
        // The points outside the quadrilateral, waiting for the full test,
        // and their positions.
        let mut pending = ColumnBlock::new();
        let mut pending_at = [0u32; BLOCK];
        let mut waiting = 0;
        // A function, not a closure, for the reason `outside` is one.
        #[inline(always)]
        fn full_test(
            pending: &ColumnBlock,
            at: &[u32],
            (edges, slope, floor): (&[[f32; BAND_EDGES]; 4], f32, f32),
            keep: &mut Vec<u32>,
        ) {
            let ColumnBlock { xs, ys, zs } = pending;
            // All lanes: a fixed count vectorises best.
            let mut flags = [false; BLOCK];
            for (((f, &x), &y), &z) in flags.iter_mut().zip(xs).zip(ys).zip(zs) {
                *f = outside([x, y, z], edges, slope, floor);
            }
            let flagged = flags.iter().zip(at).filter(|(&f, _)| f);
            keep.extend(flagged.map(|(_, &at)| at));
        }
        let test = (&edges, slope, floor);
        for start in (0..n).step_by(BLOCK) {
            let block = start..(start + BLOCK).min(n);
            let len = block.len();
            // The gather's branch on `ix` per block, not per point. A short
            // last block is padded, and its padding's flags cleared.
            match ix {
                Some(ix) => columns.gather(points, &ix[block], [0.0; 3]),
                None => columns.load(&points[block], [0.0; 3]),
            }
            let ColumnBlock { xs, ys, zs } = &columns;
            let mut flags = [false; BLOCK];
            for (((f, &x), &y), &z) in flags.iter_mut().zip(xs).zip(ys).zip(zs) {
                *f = outside([x, y, z], &inner, slope, floor);
            }
            flags[len..].fill(false);
            // The set bits walked in the body (in a closure, LLVM kept the
            // full test out of the SIMD build).
            let mut mask = crate::simd::bool_mask(&flags);
            while mask != 0 {
                let (b, w) = (mask.trailing_zeros() as usize % BLOCK, waiting % BLOCK);
                mask &= mask - 1;
                [pending.xs[w], pending.ys[w], pending.zs[w]] = [xs[b], ys[b], zs[b]];
                pending_at[w] = (start + b) as u32;
                waiting += 1;
                if waiting == BLOCK {
                    full_test(&pending, &pending_at, test, &mut keep);
                    waiting = 0;
                }
            }
        }
        let waiting = waiting.min(BLOCK);
        if waiting > 0 {
            full_test(&pending, &pending_at[..waiting], test, &mut keep);
        }
        keep
    }
}

/// The quadrilateral of largest area on four of the vertices of a convex
/// polygon (counter-clockwise, so is the result), or the polygon itself
/// when it has no more than four ([`inward_lines`] pads a triangle's edges
/// to four). Inside the polygon. O(m^4) for m vertices: 1820
/// quadrilaterals of a 16-gon, a few microseconds.
fn largest_inner_quad(polygon: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let m = polygon.len();
    if m <= 4 {
        return polygon.to_vec();
    }
    let mut best = (f64::NEG_INFINITY, [0; 4]);
    for a in 0..m {
        for b in a + 1..m {
            for c in b + 1..m {
                for d in c + 1..m {
                    let quad = [a, b, c, d].map(|i| polygon[i]);
                    let area = polygon_area(&quad);
                    if area > best.0 {
                        best = (area, [a, b, c, d]);
                    }
                }
            }
        }
    }
    best.1.map(|i| polygon[i]).to_vec()
}

/// The points of `points[idx]` (input indices) that may be vertices of its
/// hull in `frame`, for a large cloud: the polygon of the extremes of every
/// 8th point in [`BAND_EDGES`] directions (projected in f64), then every
/// point tested against it in f32 straight from its camera-frame
/// coordinates (no projected columns), with a tolerance above the f32
/// rounding. A point dropped is inside the polygon in f64 by a positive
/// margin, so strictly inside the hull: the hull of the survivors is the
/// hull of the cloud, vertex for vertex. `None` when the polygon is
/// degenerate or the coordinates too large for f32 to be worth it.
fn prefilter(frame: &PlaneFrame, points: &[Point3], idx: Option<&[u32]>) -> Option<Vec<u32>> {
    let n = idx.map_or(points.len(), <[u32]>::len);
    let index_of = |k: usize| idx.map_or(k as u32, |ix| ix[k]);
    let (su, sv): (Vec<f64>, Vec<f64>) = (0..n)
        .step_by(8)
        .map(|k| -> (f64, f64) { frame.to_2d(&points[index_of(k) as usize]).into() })
        .unzip();
    let sample = Columns { u: &su, v: &sv };
    let polygon = extreme_polygon(
        sample,
        band_extremes(sample, &spaced_directions()).into_iter(),
    )?;
    let (planes, outer_offset) = edge_planes(frame, &inward_lines(&polygon));
    let (inner, inner_offset) = edge_planes(frame, &inward_lines(&largest_inner_quad(&polygon)));
    let largest_offset = outer_offset.max(inner_offset);
    // f32 error of a depth: the rounding of the coefficients and of at most
    // four operations (three with fused multiply-adds), each 2^-24 of
    // |a . p| + |b| <= |p|_1 + |b| (|a| = 1); 16 ulps leave a wide margin.
    // The floor adds 1 µm, far above the rounding of the f64 projection
    // (1e-16 relative), so a point dropped here is strictly inside the
    // polygon of the f64 coordinates too.
    let ulps = 16.0 * f32::EPSILON;
    let floor = f64::from(ulps) * largest_offset + 1e-6;
    if !floor.is_finite() || floor >= 1e-3 {
        return None; // coordinates hundreds of metres out: f64 only
    }
    let band = polygon_band(points, idx, &planes, &inner, ulps, floor as f32);
    Some(band.into_iter().map(|k| index_of(k as usize)).collect())
}

/// Convex hull of `points[idx]` (all points when `idx` is `None`) projected
/// onto `plane`.
///
/// A large cloud is first cut to a band along its boundary by
/// [`prefilter`], which keeps every possible vertex; only the band is
/// projected in f64 and goes through [`convex_hull_2d`]'s filters and sort.
///
/// # Errors
/// As [`convex_hull_2d`] and [`plane_frame`]; out-of-range indices.
pub fn plane_hull(points: &[Point3], idx: Option<&[u32]>, plane: &[f64; 4]) -> Result<PlaneHull> {
    plane_hull_with(points, idx, plane, true)
}

/// [`plane_hull`], with or without the prefilter (tests compare the two).
fn plane_hull_with(
    points: &[Point3],
    idx: Option<&[u32]>,
    plane: &[f64; 4],
    use_prefilter: bool,
) -> Result<PlaneHull> {
    let frame = plane_frame(plane)?;
    crate::check_finite(points, "points")?;
    let count = idx.map_or(points.len(), <[u32]>::len);
    // The largest index (a reduction that vectorises) decides the check.
    let out_of_range = |ix: &[u32]| {
        ix.iter()
            .copied()
            .max()
            .filter(|&i| i as usize >= points.len())
    };
    let band = match idx.and_then(out_of_range) {
        Some(bad) => {
            return Err(PgError::invalid(
                "indices",
                format!("index {bad} out of range for {} points", points.len()),
            ))
        }
        None if use_prefilter && count >= PREFILTER_MIN_POINTS => prefilter(&frame, points, idx),
        None => None,
    };
    let ix = band.as_deref().or(idx);
    let (u, v) = match ix {
        Some(ix) => project_indexed(&frame, points, ix)?,
        None => points
            .iter()
            .map(|p| -> (f64, f64) { frame.to_2d(p).into() })
            .unzip(),
    };
    let index_of = |k: usize| ix.map_or(k as u32, |ix| ix[k]);
    let hull = hull_of_columns(Columns { u: &u, v: &v }, band.is_some())?;
    let polygon: Vec<[f64; 2]> = hull.iter().map(|&k| [u[k], v[k]]).collect();
    let vertices = polygon
        .iter()
        .map(|&xy| {
            let p = frame.to_3d(xy, 0.0);
            [p.x as f32, p.y as f32, p.z as f32]
        })
        .collect();
    let indices = hull.iter().map(|&k| index_of(k)).collect();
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
        let mut rng = crate::TestRng(5);
        let mut rnd = || rng.f64();
        for n in [64, 100, 1000, 5000, 30000] {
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
                let u: Vec<f64> = pts.iter().map(|p| p[0]).collect();
                let v: Vec<f64> = pts.iter().map(|p| p[1]).collect();
                let cols = Columns { u: &u, v: &v };
                let unfiltered = monotone_chain(cols, (0..pts.len()).collect()).unwrap();
                assert_eq!(filtered, unfiltered, "n = {n}");
                // Without the octagon step too (as on a prefiltered band).
                assert_eq!(hull_of_columns(cols, true).unwrap(), unfiltered, "n = {n}");
                for banded in [false, true] {
                    assert!(akl_toussaint(cols, banded).len() <= pts.len());
                }
            }
        }
    }

    /// The f32 prefilter changes nothing: the same polygon, vertices and
    /// indices as the f64 filters alone, on large noisy tilted clouds
    /// (with and without an index list, points near the edges included).
    #[test]
    fn inner_quad_is_the_largest_on_the_vertices() {
        // A regular 16-gon of radius 1: the largest quadrilateral on its
        // vertices is a square, of area 2.
        let gon: Vec<[f64; 2]> = (0..16)
            .map(|k| {
                let t = k as f64 * std::f64::consts::TAU / 16.0;
                [t.cos(), t.sin()]
            })
            .collect();
        let quad = largest_inner_quad(&gon);
        assert_eq!(quad.len(), 4);
        assert!(quad.iter().all(|q| gon.contains(q)));
        assert!((polygon_area(&quad) - 2.0).abs() < 1e-12);
        // Counter-clockwise, as inward_lines needs: positive area.
        assert!(polygon_area(&quad) > 0.0);
        // No more than four vertices: the polygon itself.
        let triangle = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
        assert_eq!(largest_inner_quad(&triangle), triangle.to_vec());
        assert_eq!(inward_lines(&triangle).len(), 4);
    }

    #[test]
    fn prefilter_keeps_the_hull() {
        let mut rng = crate::TestRng(21);
        let mut rnd = || rng.f64();
        // A tilted plane 0.4-0.9 m in front of the camera.
        let plane = [0.0, -0.766, -0.643, 0.45];
        let frame = plane_frame(&plane).unwrap();
        let mut clouds: Vec<Vec<Point3>> = Vec::new();
        for shape in 0..4 {
            let cloud = (0..30_000)
                .map(|i| {
                    let (a, b) = (rnd(), rnd());
                    let xy = match shape {
                        // a trapezoid (the table seen in perspective)
                        0 => [(a - 0.5) * (0.4 + 0.6 * b), b * 0.5],
                        // a disc
                        1 => {
                            let (r, t) = (a.sqrt() * 0.3, b * std::f64::consts::TAU);
                            [r * t.cos(), r * t.sin()]
                        }
                        // a grid with exact duplicates and collinear edges
                        2 => [(i % 150) as f64 * 0.004, (i / 150 % 100) as f64 * 0.004],
                        // points on a circle
                        _ => [(a * 7.0).cos() * 0.25, (a * 7.0).sin() * 0.25],
                    };
                    let h = (rnd() - 0.5) * 0.004;
                    let p = frame.to_3d(xy, h);
                    [p.x as f32, p.y as f32, p.z as f32]
                })
                .collect();
            clouds.push(cloud);
        }
        for (shape, cloud) in clouds.iter().enumerate() {
            let with = plane_hull_with(cloud, None, &plane, true).unwrap();
            let without = plane_hull_with(cloud, None, &plane, false).unwrap();
            assert_eq!(with, without);
            let idx: Vec<u32> = (0..cloud.len() as u32).rev().step_by(3).collect();
            let with = plane_hull_with(cloud, Some(&idx), &plane, true).unwrap();
            let without = plane_hull_with(cloud, Some(&idx), &plane, false).unwrap();
            assert_eq!(with, without);
            let band = prefilter(&frame, cloud, None).unwrap().len();
            // A filter, not a copy (a circle's points are all on the boundary).
            assert!(
                shape == 3 || band < cloud.len() / 4,
                "shape {shape}: {band}"
            );
        }
        let bad = [0u32, 40_000];
        assert!(plane_hull(&clouds[0], Some(&bad), &plane).is_err());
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
