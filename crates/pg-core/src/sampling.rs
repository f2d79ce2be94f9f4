//! Farthest-point sampling, ball-query grouping and 3-NN interpolation
//! weights: the index computations of a PointNet++ set-abstraction /
//! feature-propagation network (Qi et al., "PointNet++: Deep Hierarchical
//! Feature Learning on Point Sets in a Metric Space", NeurIPS 2017, Sec. 3.2
//! and 3.4). The learned part runs in ONNX Runtime and takes these indices
//! as graph inputs, so the network needs no custom operators.
//!
//! Conventions shared by all three, and by the numpy references in
//! `tests/test_sampling.py`: points are `f32`, every distance is computed in
//! `f64` from the `f32` coordinates as `dx² + dy² + dz²`, and every tie is
//! broken towards the lower index. Results do not depend on the size of the
//! rayon pool.
//!
//! - [`farthest_point_sampling`]: greedy FPS from an explicit start index
//!   (the caller's seed). O(N · M) time, O(N) memory; serial (each pick
//!   depends on the previous one).
//! - [`ball_query`]: for each query, the first `k` point indices (ascending
//!   index order, as the reference CUDA kernel) strictly within `radius`,
//!   padded with the first one found; a query with no point in range gets
//!   its nearest point. O(N log N) to bucket the points in a hashed grid of
//!   cell `radius`, then O(27 + n_r log n_r) per query (n_r = points in the
//!   27 cells around it). Parallel over queries.
//! - [`three_nn`]: for each query, its 3 nearest known points (exact, ties
//!   to the lower index) and inverse-distance weights `1/(d + 1e-8)`
//!   normalised to sum 1 (Euclidean d). O(K) to bucket the known points in a
//!   dense grid sized for about one point per occupied cell, then an
//!   expanding-ring search per query, O(1) expected for surface clouds
//!   (queries far outside the grid fall back to a k-d tree, O(log K)).
//!   Parallel over queries. With fewer than 3 known points the nearest ones
//!   are repeated.
//! - [`nearest_index`]: the nearest known point of each query (the same
//!   grid with cells sized for one neighbour), for mapping labels from the
//!   network's sampled points back to every point of an object.
//!
//! Degenerate cases: empty inputs, `m > N`, `k = 0`, non-positive radius and
//! non-finite coordinates are errors, never panics. Duplicate points are
//! fine (FPS then picks the lowest index among equally far candidates).

use crate::grid::RadiusGrid;
use crate::kdtree::KdTree;
use crate::{PgError, Point3, Result};
use rayon::prelude::*;

/// Queries per parallel task: below this, splitting costs more than it saves.
const PAR_MIN_QUERIES: usize = 2048;

/// Squared distance in f64 (the one formula every function here uses).
#[inline]
fn dist2(a: &Point3, b: &Point3) -> f64 {
    let dx = a[0] as f64 - b[0] as f64;
    let dy = a[1] as f64 - b[1] as f64;
    let dz = a[2] as f64 - b[2] as f64;
    dx * dx + dy * dy + dz * dz
}

/// Indices of `m` points chosen by farthest-point sampling, the first being
/// `start_index`: each next point is the one farthest (largest distance to
/// the nearest already chosen point) from those chosen so far.
///
/// # Errors
/// [`PgError::TooFewPoints`] for an empty cloud or `m > points.len()`;
/// [`PgError::InvalidArgument`] for `m == 0`, `start_index` out of range, or
/// non-finite points.
///
/// # Example
/// ```
/// let pts = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.5, 0.0, 0.0]];
/// let idx = pg_core::sampling::farthest_point_sampling(&pts, 3, 0).unwrap();
/// assert_eq!(idx, vec![0, 1, 3]);
/// ```
pub fn farthest_point_sampling(
    points: &[Point3],
    m: usize,
    start_index: usize,
) -> Result<Vec<u32>> {
    let n = points.len();
    if n == 0 {
        return Err(PgError::too_few("farthest_point_sampling", 0, 1));
    }
    if m == 0 {
        return Err(PgError::invalid("m", "must be >= 1"));
    }
    if m > n {
        return Err(PgError::too_few("farthest_point_sampling", n, m));
    }
    if start_index >= n {
        return Err(PgError::invalid(
            "start_index",
            format!("{start_index} out of range for {n} points"),
        ));
    }
    if n > u32::MAX as usize {
        return Err(PgError::invalid("points", "more than 2^32 points"));
    }
    crate::check_finite(points, "points")?;
    if n >= BUCKET_FPS_MIN_POINTS && m > 1 {
        return Ok(bucketed_fps(points, m, start_index));
    }
    Ok(plain_fps(points, m, start_index))
}

/// The textbook loop: every pick updates every point's nearest distance.
fn plain_fps(points: &[Point3], m: usize, start_index: usize) -> Vec<u32> {
    let n = points.len();
    // Structure of arrays in f64, and the nearest-distance update separate
    // from the argmax, so the update loop vectorises. Same arithmetic as
    // `dist2`, so the picks are bit-identical to the reference.
    let xs: Vec<f64> = points.iter().map(|p| p[0] as f64).collect();
    let ys: Vec<f64> = points.iter().map(|p| p[1] as f64).collect();
    let zs: Vec<f64> = points.iter().map(|p| p[2] as f64).collect();
    let mut nearest = vec![f64::INFINITY; n];
    let mut out = Vec::with_capacity(m);
    let mut current = start_index;
    out.push(current as u32);
    for _ in 1..m {
        let (cx, cy, cz) = (xs[current], ys[current], zs[current]);
        for (((near, &x), &y), &z) in nearest.iter_mut().zip(&xs).zip(&ys).zip(&zs) {
            let (dx, dy, dz) = (x - cx, y - cy, z - cz);
            let d = dx * dx + dy * dy + dz * dz;
            *near = if d < *near { d } else { *near };
        }
        let mut best = 0usize;
        let mut best_d = nearest[0];
        for (i, &d) in nearest.iter().enumerate().skip(1) {
            if d > best_d {
                best_d = d;
                best = i;
            }
        }
        current = best;
        out.push(current as u32);
    }
    out
}

/// Clouds at least this large use [`bucketed_fps`].
const BUCKET_FPS_MIN_POINTS: usize = 256;
/// Points per bucket of [`bucketed_fps`].
const FPS_BUCKET: usize = 32;

/// Farthest-point sampling over spatially compact buckets (points in Morton
/// order, cut into runs of [`FPS_BUCKET`]), each with its bounding box and
/// the largest nearest-distance of its points. A new centre updates only the
/// buckets its box distance does not rule out: if the box is at least that
/// largest distance away, no point of the bucket can get closer (f64
/// rounding is monotone, so the box bound computed the same way is exact).
/// The picks, ties to the lower index included, are exactly those of the
/// plain loop; late iterations touch a few buckets instead of every point.
fn bucketed_fps(points: &[Point3], m: usize, start_index: usize) -> Vec<u32> {
    let n = points.len();
    let (lo, hi) = points.iter().fold(
        ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]),
        |(mut lo, mut hi), p| {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
            (lo, hi)
        },
    );
    let quant = |p: &Point3, k: usize| -> u64 {
        let span = hi[k] - lo[k];
        if span > 0.0 {
            (((p[k] as f64 - lo[k]) / span) * 1023.0) as u64
        } else {
            0
        }
    };
    let spread = |mut v: u64| -> u64 {
        // 10 bits -> every third bit of 30.
        v &= 0x3ff;
        v = (v | (v << 16)) & 0x0300_00ff;
        v = (v | (v << 8)) & 0x0300_f00f;
        v = (v | (v << 4)) & 0x030c_30c3;
        (v | (v << 2)) & 0x0924_9249
    };
    let mut order: Vec<u32> = (0..n as u32).collect();
    let codes: Vec<u64> = points
        .iter()
        .map(|p| spread(quant(p, 0)) | (spread(quant(p, 1)) << 1) | (spread(quant(p, 2)) << 2))
        .collect();
    order.sort_unstable_by_key(|&i| (codes[i as usize], i));
    // Bucket-ordered copies: coordinates, original indices, nearest distances.
    let xyz: [Vec<f64>; 3] = std::array::from_fn(|k| {
        order
            .iter()
            .map(|&i| points[i as usize][k] as f64)
            .collect()
    });
    let mut near = vec![f64::INFINITY; n];
    let n_buckets = n.div_ceil(FPS_BUCKET);
    let mut boxes = Vec::with_capacity(n_buckets);
    for b in 0..n_buckets {
        let (s, e) = (b * FPS_BUCKET, ((b + 1) * FPS_BUCKET).min(n));
        let mut bl = [f64::INFINITY; 3];
        let mut bh = [f64::NEG_INFINITY; 3];
        for k in 0..3 {
            for &x in &xyz[k][s..e] {
                bl[k] = bl[k].min(x);
                bh[k] = bh[k].max(x);
            }
        }
        boxes.push((bl, bh));
    }
    // Per bucket: the largest nearest-distance and the lowest original index
    // holding it.
    let mut bucket_max = vec![(f64::INFINITY, u32::MAX); n_buckets];
    for (b, bm) in bucket_max.iter_mut().enumerate() {
        let s = b * FPS_BUCKET;
        bm.1 = order[s..(s + FPS_BUCKET).min(n)]
            .iter()
            .copied()
            .min()
            .unwrap_or(0);
    }
    let mut out = Vec::with_capacity(m);
    let mut current = start_index;
    out.push(current as u32);
    for _ in 1..m {
        let c = points[current].map(f64::from);
        for (b, ((bl, bh), bm)) in boxes.iter().zip(bucket_max.iter_mut()).enumerate() {
            let gap = |k: usize| (bl[k] - c[k]).max(c[k] - bh[k]).max(0.0);
            let (gx, gy, gz) = (gap(0), gap(1), gap(2));
            if gx * gx + gy * gy + gz * gz >= bm.0 {
                continue; // no point of this bucket can get closer
            }
            let (s, e) = (b * FPS_BUCKET, ((b + 1) * FPS_BUCKET).min(n));
            let mut best = (f64::NEG_INFINITY, u32::MAX);
            for j in s..e {
                let (dx, dy, dz) = (xyz[0][j] - c[0], xyz[1][j] - c[1], xyz[2][j] - c[2]);
                let d = dx * dx + dy * dy + dz * dz;
                let nd = if d < near[j] { d } else { near[j] };
                near[j] = nd;
                let i = order[j];
                if nd > best.0 || (nd == best.0 && i < best.1) {
                    best = (nd, i);
                }
            }
            *bm = best;
        }
        let mut best = (f64::NEG_INFINITY, u32::MAX);
        for &(d, i) in &bucket_max {
            if d > best.0 || (d == best.0 && i < best.1) {
                best = (d, i);
            }
        }
        current = best.1 as usize;
        out.push(best.1);
    }
    out
}

/// Largest ball-query group (PointNet++ uses 16-128 points per group).
pub const MAX_GROUP: usize = 1 << 16;
/// Most indices one ball query returns (queries x k): 1 GiB of u32.
pub const MAX_GROUPED: usize = 1 << 28;
/// Most set-abstraction levels of one [`pointnet_indices`] call (PointNet++
/// has 2-4).
pub const MAX_LEVELS: usize = 16;

/// For every query, `k` indices into `points` of points strictly closer than
/// `radius`: the lowest `k` such indices in ascending order, the list padded
/// by repeating the first one when fewer are in range. A query with no point
/// in range gets its nearest point, `k` times. Row-major `(queries, k)`.
///
/// # Errors
/// [`PgError::TooFewPoints`] for an empty `points`;
/// [`PgError::InvalidArgument`] for `k == 0` or above [`MAX_GROUP`], more than
/// [`MAX_GROUPED`] indices in all, a non-positive or non-finite
/// radius, or non-finite coordinates.
pub fn ball_query(
    points: &[Point3],
    queries: &[Point3],
    radius: f64,
    k: usize,
) -> Result<Vec<u32>> {
    if points.is_empty() {
        return Err(PgError::too_few("ball_query", 0, 1));
    }
    if k == 0 {
        return Err(PgError::invalid("k", "must be >= 1"));
    }
    if k > MAX_GROUP {
        return Err(PgError::invalid(
            "k",
            format!("must be <= {MAX_GROUP} (points per group), got {k}"),
        ));
    }
    if queries.len().saturating_mul(k) > MAX_GROUPED {
        return Err(PgError::invalid(
            "k",
            format!(
                "{} queries x {k} exceed the {MAX_GROUPED} indices one call returns",
                queries.len()
            ),
        ));
    }
    crate::check_positive(radius, "radius")?;
    crate::check_finite(queries, "queries")?;
    let mut tree: Option<KdTree<'_>> = None;
    let rows: Vec<Vec<u32>> = if points.len() <= SCAN_MAX_POINTS {
        // Small clouds (the network's levels): scan in index order and stop
        // at the k-th point in range. Resampled clouds are in random order,
        // so that takes about k / (fraction in range) tests, fewer than a
        // grid's cell scans; the test is the grid's (`dist2 < r2`, f64).
        crate::check_finite(points, "points")?;
        let r2 = radius * radius;
        queries
            .par_iter()
            .with_min_len(crate::par_min_len(PAR_MIN_QUERIES))
            .map(|q| {
                let mut row = Vec::with_capacity(k);
                for (i, p) in points.iter().enumerate() {
                    if dist2(p, q) < r2 {
                        row.push(i as u32);
                        if row.len() == k {
                            break;
                        }
                    }
                }
                row
            })
            .collect()
    } else {
        ball_query_grid(points, queries, radius, k)?
    };
    let mut out = Vec::with_capacity(queries.len() * k);
    for (row, q) in rows.into_iter().zip(queries) {
        let first = match row.first() {
            Some(&f) => f,
            None => {
                let t = tree.get_or_insert_with(|| KdTree::new(points));
                let mut best = Vec::with_capacity(1);
                t.knn(q, 1, &mut best);
                best.first().map(|b| b.1).unwrap_or(0)
            }
        };
        let len = row.len();
        out.extend(row);
        out.extend(std::iter::repeat_n(first, k - len));
    }
    Ok(out)
}

/// Clouds up to this size are scanned by [`ball_query`] instead of gridded.
const SCAN_MAX_POINTS: usize = 4096;

/// [`ball_query`]'s rows (before padding) through a radius grid.
fn ball_query_grid(
    points: &[Point3],
    queries: &[Point3],
    radius: f64,
    k: usize,
) -> Result<Vec<Vec<u32>>> {
    let grid = RadiusGrid::new(points, radius)?; // checks `points` too
    Ok(queries
        .par_iter()
        .with_min_len(crate::par_min_len(PAR_MIN_QUERIES))
        .map_init(Vec::new, |found: &mut Vec<u32>, q| {
            found.clear();
            // The grid's test is this function's contract: `dist2 < r2` in f64
            // (`RadiusGrid::for_each_within`).
            grid.for_each_within(q, radius, |i| found.push(i));
            // The k lowest indices: a selection, then a sort of only those.
            if found.len() > k {
                found.select_nth_unstable(k);
                found.truncate(k);
            }
            found.sort_unstable();
            let mut row = Vec::with_capacity(k);
            row.extend_from_slice(found);
            row
        })
        .collect())
}

/// For every query, the indices of its three nearest `known` points
/// (nearest first, ties to the lower index) and their inverse-distance
/// weights `w_j = (1/(d_j + 1e-8)) / Σ 1/(d + 1e-8)`. Row-major
/// `(queries, 3)` each. Fewer than three known points are repeated.
///
/// # Errors
/// [`PgError::TooFewPoints`] for an empty `known`;
/// [`PgError::InvalidArgument`] for non-finite coordinates.
pub fn three_nn(known: &[Point3], queries: &[Point3]) -> Result<(Vec<u32>, Vec<f32>)> {
    let rows = nearest_rows::<3>(known, queries, "three_nn", THREE_NN_CELL_SCALE)?;
    let mut idx = Vec::with_capacity(queries.len() * 3);
    let mut w = Vec::with_capacity(queries.len() * 3);
    for row in rows {
        let recip = row.map(|(d2, _)| 1.0 / (d2.sqrt() + 1e-8));
        let total: f64 = recip.iter().sum();
        idx.extend(row.map(|(_, i)| i));
        w.extend(recip.map(|r| (r / total) as f32));
    }
    Ok((idx, w))
}

/// The `K` nearest `known` points of every query as (squared distance,
/// index), sorted by (distance, index), the last one repeated when `known`
/// has fewer than `K` points: grid rings first, the k-d tree when the grid
/// cannot decide (or `known` is smaller than `K`). Validates the inputs;
/// `stage` names the caller in errors.
fn nearest_rows<const K: usize>(
    known: &[Point3],
    queries: &[Point3],
    stage: &'static str,
    cell_scale: f64,
) -> Result<Vec<[(f64, u32); K]>> {
    if known.is_empty() {
        return Err(PgError::too_few(stage, 0, 1));
    }
    if known.len() > u32::MAX as usize {
        return Err(PgError::invalid("known", "more than 2^32 points"));
    }
    crate::check_finite(known, "known")?;
    crate::check_finite(queries, "queries")?;
    let grid = DenseGrid::new(known, cell_scale);
    let tree = std::sync::OnceLock::new();
    let want = K.min(known.len());
    Ok(queries
        .par_iter()
        .with_min_len(crate::par_min_len(PAR_MIN_QUERIES))
        .map_init(Vec::new, |found: &mut Vec<(f64, u32)>, q| {
            let mut best = [(0.0, 0u32); K];
            if want < K || !grid.nearest(known, q, &mut best) {
                // Already the first `want` by (distance, index).
                tree.get_or_init(|| KdTree::new(known)).knn(q, want, found);
                best[..want].copy_from_slice(&found[..want]);
                for j in want..K {
                    best[j] = best[want - 1];
                }
            }
            best
        })
        .collect())
}

/// One set-abstraction level of [`pointnet_indices`]: `m` centroids, `k`
/// neighbours within `radius`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Level {
    pub m: usize,
    pub radius: f64,
    pub k: usize,
}

/// Every index a PointNet++ SSG network needs for one object, level by
/// level: `centers[l]` (m_l), `groups[l]` (m_l × k_l, row-major) into the
/// points of level l (level 0 = the input), and for feature propagation
/// `fp_index[l]` / `fp_weight[l]` (n_l × 3) from level l+1 to level l.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LevelIndices {
    pub centers: Vec<Vec<u32>>,
    pub groups: Vec<Vec<u32>>,
    pub fp_index: Vec<Vec<u32>>,
    pub fp_weight: Vec<Vec<f32>>,
}

/// [`farthest_point_sampling`] (start index 0), [`ball_query`] and
/// [`three_nn`] for every level of every object in one call, parallel over
/// objects: exactly what calling them one by one gives.
///
/// # Errors
/// As the three functions; also [`PgError::InvalidArgument`] for no levels,
/// more than [`MAX_LEVELS`], or more than [`MAX_GROUPED`] group indices
/// over all objects and levels.
pub fn pointnet_indices(objects: &[&[Point3]], levels: &[Level]) -> Result<Vec<LevelIndices>> {
    if levels.is_empty() || levels.len() > MAX_LEVELS {
        return Err(PgError::invalid(
            "levels",
            format!("need 1 to {MAX_LEVELS} levels, got {}", levels.len()),
        ));
    }
    // The whole batch's groups are allocated at once (and then copied to
    // numpy): bound their total, not only each ball query's.
    let grouped = levels
        .iter()
        .fold(0usize, |t, l| t.saturating_add(l.m.saturating_mul(l.k)))
        .saturating_mul(objects.len());
    if grouped > MAX_GROUPED {
        return Err(PgError::invalid(
            "levels",
            format!(
                "{} objects x sum(m x k) = {grouped} group indices exceed the {MAX_GROUPED} one call returns",
                objects.len()
            ),
        ));
    }
    objects
        .par_iter()
        .with_min_len(crate::par_min_len(1))
        .map(|pts| {
            let mut out = LevelIndices::default();
            let mut level_pts: Vec<Vec<Point3>> = vec![pts.to_vec()];
            for lv in levels {
                let prev = &level_pts[level_pts.len() - 1];
                let centers = farthest_point_sampling(prev, lv.m, 0)?;
                let cpts: Vec<Point3> = centers.iter().map(|&i| prev[i as usize]).collect();
                out.groups.push(ball_query(prev, &cpts, lv.radius, lv.k)?);
                out.centers.push(centers);
                level_pts.push(cpts);
            }
            for l in 0..levels.len() {
                let (idx, w) = three_nn(&level_pts[l + 1], &level_pts[l])?;
                out.fp_index.push(idx);
                out.fp_weight.push(w);
            }
            Ok(out)
        })
        .collect()
}

/// For every query, the index of its nearest `known` point (exact; ties to
/// the lower index). Same grid as [`three_nn`] with cells sized for one
/// neighbour: O(K) build, O(1) expected per query, parallel over queries.
///
/// # Errors
/// [`PgError::TooFewPoints`] for an empty `known`;
/// [`PgError::InvalidArgument`] for non-finite coordinates.
pub fn nearest_index(known: &[Point3], queries: &[Point3]) -> Result<Vec<u32>> {
    let rows = nearest_rows::<1>(known, queries, "nearest_index", NN_CELL_SCALE)?;
    Ok(rows.into_iter().map(|[(_, i)]| i).collect())
}

/// A dense uniform grid over the bounding box of a small cloud (CSR cells,
/// indices ascending within a cell) for exact k-nearest queries by
/// expanding rings of cells. The cell side targets about one point per
/// occupied cell for both compact and flat clouds; it only affects speed.
#[derive(Debug)]
struct DenseGrid {
    origin: [f64; 3],
    cell: f64,
    dims: [i64; 3],
    start: Vec<u32>,
    items: Vec<u32>,
}

/// Rings searched before a query falls back to the k-d tree (sparse or
/// very uneven clouds).
const MAX_RINGS: i64 = 4;
/// Cell side for 1-NN queries, in point spacings.
const NN_CELL_SCALE: f64 = 0.5;
/// Cell side for 3-NN queries, in point spacings.
const THREE_NN_CELL_SCALE: f64 = 0.6;
/// Dense grids above this many cells are not built (the k-d tree is used).
const MAX_GRID_CELLS: i64 = 1 << 21;

impl DenseGrid {
    /// `cell_scale` multiplies the cell side (1 for 3-NN; smaller cells
    /// suit 1-NN).
    fn new(points: &[Point3], cell_scale: f64) -> Self {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
        }
        let mut ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        ext.sort_by(f64::total_cmp);
        // About one nearest-neighbour spacing per cell, so the 3 nearest
        // points of a query are almost always inside its 27 cells: the
        // spacing of a volume (cbrt(V/n)) or of a surface spanning the two
        // largest extents (sqrt(A/n)), whichever is larger, with margin.
        let n = points.len() as f64;
        let volume_cell = (ext[0].max(1e-9) * ext[1].max(1e-9) * ext[2].max(1e-9) / n).cbrt();
        let area_cell = 1.5 * (ext[1] * ext[2] / n).sqrt();
        let mut cell = (volume_cell.max(area_cell) * cell_scale)
            .max(ext[2] * 1e-6)
            .max(1e-9);
        let dims_for =
            |c: f64| -> [i64; 3] { [0, 1, 2].map(|k| ((hi[k] - lo[k]) / c).floor() as i64 + 1) };
        let mut dims = dims_for(cell);
        while dims[0] * dims[1] * dims[2] > MAX_GRID_CELLS {
            cell *= 2.0;
            dims = dims_for(cell);
        }
        let mut grid = Self {
            origin: lo,
            cell,
            dims,
            start: vec![0; (dims[0] * dims[1] * dims[2] + 1) as usize],
            items: vec![0; points.len()],
        };
        let flat: Vec<usize> = points
            .iter()
            .map(|p| grid.flat(grid.clamped(grid.coords(p))))
            .collect();
        for &c in &flat {
            grid.start[c + 1] += 1;
        }
        for i in 1..grid.start.len() {
            grid.start[i] += grid.start[i - 1];
        }
        let mut fill = grid.start.clone();
        for (i, &c) in flat.iter().enumerate() {
            grid.items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        grid
    }

    #[inline]
    fn coords(&self, p: &Point3) -> [i64; 3] {
        [0, 1, 2].map(|k| ((p[k] as f64 - self.origin[k]) / self.cell).floor() as i64)
    }

    #[inline]
    fn clamped(&self, c: [i64; 3]) -> [i64; 3] {
        [0, 1, 2].map(|k| c[k].clamp(0, self.dims[k] - 1))
    }

    #[inline]
    fn flat(&self, c: [i64; 3]) -> usize {
        ((c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]) as usize
    }

    /// The `K` nearest points to `q` as (squared distance, index), sorted by
    /// (distance, index), in `best`; false when `q` is too far
    /// outside the grid or the answer is not certain after [`MAX_RINGS`]
    /// rings (the caller then asks the k-d tree). The candidates live in a
    /// fixed array: no allocation or shifting of a vector per point.
    fn nearest<const K: usize>(
        &self,
        points: &[Point3],
        q: &Point3,
        best: &mut [(f64, u32); K],
    ) -> bool {
        let qc = self.coords(q);
        let outside = (0..3)
            .map(|a| (-qc[a]).max(qc[a] - (self.dims[a] - 1)).max(0))
            .max()
            .unwrap_or(0);
        if outside > 2 {
            return false;
        }
        // Distance from q to the nearest wall of its own cell: everything
        // outside rings 0..=r is at least r cells plus this far away.
        let wall = (0..3)
            .map(|a| {
                let lo = self.origin[a] + qc[a] as f64 * self.cell;
                let x = q[a] as f64;
                (x - lo).min(lo + self.cell - x)
            })
            .fold(f64::INFINITY, f64::min)
            .max(0.0);
        *best = [(f64::INFINITY, u32::MAX); K];
        let run = |z: i64, y: i64, x0: i64, x1: i64, best: &mut [(f64, u32); K]| {
            // Cells (x0..=x1, y, z), clipped to the grid: one contiguous run.
            if z < 0 || z >= self.dims[2] || y < 0 || y >= self.dims[1] {
                return;
            }
            let (x0, x1) = (x0.max(0), x1.min(self.dims[0] - 1));
            if x0 > x1 {
                return;
            }
            let row = self.flat([0, y, z]);
            let (s, e) = (
                self.start[row + x0 as usize] as usize,
                self.start[row + x1 as usize + 1] as usize,
            );
            for &i in &self.items[s..e] {
                let cand = (dist2(&points[i as usize], q), i);
                if cand < best[K - 1] {
                    // Insertion into the sorted slots.
                    let mut j = K - 1;
                    while j > 0 && cand < best[j - 1] {
                        best[j] = best[j - 1];
                        j -= 1;
                    }
                    best[j] = cand;
                }
            }
        };
        for r in 0..=MAX_RINGS {
            for dz in -r..=r {
                for dy in -r..=r {
                    let (z, y) = (qc[2] + dz, qc[1] + dy);
                    if dz.abs() == r || dy.abs() == r {
                        run(z, y, qc[0] - r, qc[0] + r, best);
                    } else {
                        run(z, y, qc[0] - r, qc[0] - r, best);
                        if r > 0 {
                            run(z, y, qc[0] + r, qc[0] + r, best);
                        }
                    }
                }
            }
            // Less a rounding margin for the f64 cell assignment.
            let covered = (r as f64 * self.cell + wall - 1e-9 * self.cell).max(0.0);
            if best[K - 1].1 != u32::MAX && best[K - 1].0 < covered * covered {
                return true;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize, seed: u64) -> Vec<Point3> {
        crate::test_cloud(n, seed, 0.2)
    }

    fn fps_brute(pts: &[Point3], m: usize, start: usize) -> Vec<u32> {
        let mut chosen = vec![start];
        while chosen.len() < m {
            let mut best = (f64::NEG_INFINITY, 0);
            for (i, p) in pts.iter().enumerate() {
                let d = chosen
                    .iter()
                    .map(|&c| dist2(p, &pts[c]))
                    .fold(f64::INFINITY, f64::min);
                if d > best.0 {
                    best = (d, i);
                }
            }
            chosen.push(best.1);
        }
        chosen.into_iter().map(|i| i as u32).collect()
    }

    #[test]
    fn ball_query_rejects_groups_too_large_to_allocate() {
        // Regression (fuzzing): k = 2^32 allocated 16 GB up front and aborted.
        let pts = cloud(10, 1);
        for k in [MAX_GROUP + 1, 1 << 32, usize::MAX] {
            assert!(matches!(
                ball_query(&pts, &pts[..1], 0.1, k),
                Err(PgError::InvalidArgument { arg: "k", .. })
            ));
        }
        let many = vec![[0.0f32; 3]; MAX_GROUPED / MAX_GROUP + 1];
        assert!(ball_query(&pts, &many, 0.1, MAX_GROUP).is_err());
        assert_eq!(
            ball_query(&pts, &pts[..1], 0.1, MAX_GROUP).unwrap().len(),
            MAX_GROUP
        );
    }

    #[test]
    fn pointnet_indices_bounds_the_whole_batch() {
        // Regression (fuzzing): 8 objects x 8192 groups x 32768 passed each
        // ball query's bound but not the batch's, and the allocation aborted.
        let pts = cloud(64, 2);
        let batch: Vec<&[Point3]> = vec![&pts; 8];
        let wide = Level {
            m: 64,
            radius: 0.1,
            k: MAX_GROUP,
        };
        assert!(pointnet_indices(&batch[..1], &[wide]).is_ok());
        // 8 x 16 x 64 x 2^16 = 2^29 indices.
        assert!(matches!(
            pointnet_indices(&batch, &[wide; MAX_LEVELS]),
            Err(PgError::InvalidArgument { arg: "levels", .. })
        ));
        let level = Level {
            m: 16,
            radius: 0.1,
            k: 4,
        };
        assert!(pointnet_indices(&batch, &vec![level; MAX_LEVELS]).is_ok());
        assert!(pointnet_indices(&batch, &vec![level; MAX_LEVELS + 1]).is_err());
        assert!(pointnet_indices(&batch, &[]).is_err());
    }

    #[test]
    fn ball_query_scan_and_grid_agree() {
        let pts = cloud(3000, 9);
        let queries = cloud(400, 10);
        for (radius, k) in [(0.01, 16), (0.03, 16), (0.005, 4)] {
            let scanned = ball_query(&pts, &queries, radius, k).unwrap();
            let gridded = ball_query_grid(&pts, &queries, radius, k).unwrap();
            for (j, row) in gridded.iter().enumerate() {
                let got = &scanned[j * k..j * k + row.len()];
                assert_eq!(got, &row[..], "query {j} radius {radius}");
            }
        }
    }

    #[test]
    fn bucketed_fps_picks_what_the_plain_loop_picks() {
        for (n, seed) in [(256, 1), (1024, 2), (5000, 3)] {
            let mut pts = cloud(n, seed);
            // Flat patches and exact duplicates make ties and empty boxes.
            for p in pts.iter_mut().take(n / 4) {
                p[2] = 0.05;
            }
            pts[7] = pts[3];
            for start in [0, n / 2, n - 1] {
                for m in [2, 17, n / 4, n] {
                    assert_eq!(
                        bucketed_fps(&pts, m, start),
                        plain_fps(&pts, m, start),
                        "n {n} start {start} m {m}"
                    );
                }
            }
        }
    }

    #[test]
    fn fps_matches_brute_force() {
        let pts = cloud(500, 3);
        assert_eq!(
            farthest_point_sampling(&pts, 64, 17).unwrap(),
            fps_brute(&pts, 64, 17)
        );
    }

    #[test]
    fn fps_all_points_is_a_permutation() {
        let pts = cloud(50, 5);
        let mut idx = farthest_point_sampling(&pts, 50, 0).unwrap();
        idx.sort_unstable();
        assert_eq!(idx, (0..50).collect::<Vec<u32>>());
    }

    #[test]
    fn fps_duplicates_do_not_panic() {
        let pts = vec![[0.0f32; 3]; 10];
        assert_eq!(
            farthest_point_sampling(&pts, 4, 2).unwrap(),
            vec![2, 0, 0, 0]
        );
    }

    #[test]
    fn fps_rejects_bad_arguments() {
        let pts = cloud(5, 1);
        assert!(farthest_point_sampling(&[], 1, 0).is_err());
        assert!(farthest_point_sampling(&pts, 0, 0).is_err());
        assert!(farthest_point_sampling(&pts, 6, 0).is_err());
        assert!(farthest_point_sampling(&pts, 2, 5).is_err());
        let mut bad = pts.clone();
        bad[1][2] = f32::NAN;
        assert!(farthest_point_sampling(&bad, 2, 0).is_err());
    }

    #[test]
    fn ball_query_matches_brute_force() {
        let pts = cloud(800, 9);
        let queries: Vec<Point3> = cloud(40, 11);
        let (r, k) = (0.03, 8);
        let got = ball_query(&pts, &queries, r, k).unwrap();
        for (qi, q) in queries.iter().enumerate() {
            let mut want: Vec<u32> = (0..pts.len() as u32)
                .filter(|&i| dist2(&pts[i as usize], q) < r * r)
                .take(k)
                .collect();
            if want.is_empty() {
                let near = (0..pts.len())
                    .min_by(|&a, &b| dist2(&pts[a], q).total_cmp(&dist2(&pts[b], q)))
                    .unwrap();
                want.push(near as u32);
            }
            let first = want[0];
            want.resize(k, first);
            assert_eq!(&got[qi * k..(qi + 1) * k], &want[..], "query {qi}");
        }
    }

    #[test]
    fn ball_query_far_query_gets_nearest() {
        let pts = vec![[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0]];
        assert_eq!(
            ball_query(&pts, &[[0.9, 0.0, 0.0]], 0.01, 3).unwrap(),
            vec![1, 1, 1]
        );
        assert!(ball_query(&pts, &[[0.0; 3]], 0.0, 3).is_err());
        assert!(ball_query(&pts, &[[0.0; 3]], 0.1, 0).is_err());
        assert!(ball_query(&[], &[[0.0; 3]], 0.1, 1).is_err());
    }

    #[test]
    fn three_nn_weights_sum_to_one_and_match_brute_force() {
        let known = cloud(100, 2);
        let queries = cloud(30, 4);
        let (idx, w) = three_nn(&known, &queries).unwrap();
        for (qi, q) in queries.iter().enumerate() {
            let mut order: Vec<u32> = (0..known.len() as u32).collect();
            order.sort_by(|&a, &b| {
                dist2(&known[a as usize], q)
                    .total_cmp(&dist2(&known[b as usize], q))
                    .then(a.cmp(&b))
            });
            assert_eq!(&idx[qi * 3..qi * 3 + 3], &order[..3]);
            let s: f32 = w[qi * 3..qi * 3 + 3].iter().sum();
            assert!((s - 1.0).abs() < 1e-5);
        }
    }

    #[test]
    fn three_nn_grid_is_exact_on_flat_duplicated_and_outside_inputs() {
        let mut known: Vec<Point3> = cloud(400, 21)
            .into_iter()
            .map(|p| [p[0] * 3.0, p[1] * 0.3, p[2] * 0.01])
            .collect();
        known.extend_from_within(0..50); // exact duplicates: ties by index
        let line = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0]]; // degenerate: 1e6 cells on one axis
        assert_eq!(
            three_nn(&line, &[[0.1, 0.0, 0.0]]).unwrap().0,
            vec![0, 1, 1]
        );
        let mut queries = cloud(200, 23);
        queries.push([2.0, 2.0, 2.0]); // far outside: k-d tree fallback
        queries.push([0.61, 0.07, 0.003]); // just outside
        let (idx, _) = three_nn(&known, &queries).unwrap();
        for (qi, q) in queries.iter().enumerate() {
            let mut order: Vec<u32> = (0..known.len() as u32).collect();
            order.sort_by(|&a, &b| {
                dist2(&known[a as usize], q)
                    .total_cmp(&dist2(&known[b as usize], q))
                    .then(a.cmp(&b))
            });
            assert_eq!(&idx[qi * 3..qi * 3 + 3], &order[..3], "query {qi}");
        }
        let (idx, _) = three_nn(&known, &known[..60]).unwrap();
        for i in 0..50 {
            assert_eq!(&idx[i * 3..i * 3 + 2], &[i as u32, 400 + i as u32]);
        }
    }

    #[test]
    fn nearest_index_matches_brute_force() {
        let mut known: Vec<Point3> = cloud(300, 31)
            .into_iter()
            .map(|p| [p[0], p[1] * 0.1, p[2]])
            .collect();
        known.extend_from_within(0..20);
        let mut queries = cloud(500, 33);
        queries.push([5.0, 5.0, 5.0]);
        queries.extend_from_slice(&known[..20]);
        let got = nearest_index(&known, &queries).unwrap();
        for (qi, q) in queries.iter().enumerate() {
            let want = (0..known.len())
                .min_by(|&a, &b| {
                    dist2(&known[a], q)
                        .total_cmp(&dist2(&known[b], q))
                        .then(a.cmp(&b))
                })
                .unwrap();
            assert_eq!(got[qi] as usize, want, "query {qi}");
        }
        assert!(nearest_index(&[], &queries).is_err());
    }

    #[test]
    fn pointnet_indices_equal_the_separate_calls() {
        let a = cloud(300, 41);
        let b = cloud(300, 43);
        let levels = [
            Level {
                m: 64,
                radius: 0.05,
                k: 8,
            },
            Level {
                m: 16,
                radius: 0.1,
                k: 4,
            },
        ];
        let got = pointnet_indices(&[&a, &b], &levels).unwrap();
        for (pts, li) in [&a, &b].into_iter().zip(&got) {
            let c0 = farthest_point_sampling(pts, 64, 0).unwrap();
            let p1: Vec<Point3> = c0.iter().map(|&i| pts[i as usize]).collect();
            assert_eq!(li.groups[0], ball_query(pts, &p1, 0.05, 8).unwrap());
            let c1 = farthest_point_sampling(&p1, 16, 0).unwrap();
            let p2: Vec<Point3> = c1.iter().map(|&i| p1[i as usize]).collect();
            assert_eq!(li.centers, vec![c0, c1]);
            assert_eq!(li.fp_index[1], three_nn(&p2, &p1).unwrap().0);
        }
        assert!(pointnet_indices(&[&a], &[]).is_err());
    }

    #[test]
    fn three_nn_with_one_known_point_repeats_it() {
        let (idx, w) = three_nn(&[[0.0, 0.0, 0.0]], &[[1.0, 0.0, 0.0]]).unwrap();
        assert_eq!(idx, vec![0, 0, 0]);
        assert!(w.iter().all(|&x| (x - 1.0 / 3.0).abs() < 1e-6));
    }
}
