//! A uniform grid for fixed-radius neighbour queries.
//!
//! Points are bucketed into cubic cells of side `cell` (the query radius,
//! inflated by 1e-7 so that rounding in the cell computation can never put
//! two points closer than the radius in non-adjacent cells) and stored cell
//! by cell (CSR layout), so a query visits the 27 cells around it and scans
//! contiguous memory. Each occupied cell's list of occupied neighbour cells
//! (itself first) is computed once at build time, so queries from indexed
//! points do no hashing at all. This replaces the all-pairs neighbour lists
//! Open3D's DBSCAN precomputes (O(N k) memory) with O(N).
//!
//! Distances are f64 differences of the f32 coordinates compared strictly
//! (`d^2 < r^2`), exactly as Open3D/nanoflann test a radius. The DBSCAN
//! scans compute them in f32 first (vectorised over coordinate arrays) and
//! fall back to f64 only within the f32 rounding band of the radius, which
//! gives the same answer.
//!
//! Build: O(N log N) (one sort of cell keys) + 27 hash lookups per occupied
//! cell. Query: O(27 + candidates); [`RadiusGrid::core_flags`] stops
//! counting a point's neighbours at the threshold.

use crate::linalg::{floor_i64, pack_cell, CellMap, MAX_CELL};
use crate::{PgError, Point3, Result};

/// Relative growth of the cell over the radius (see the module doc).
const CELL_MARGIN: f64 = 1e-7;

/// Points bucketed by cell, for radius queries.
#[derive(Debug, Clone)]
pub struct RadiusGrid {
    inv_cell: f64,
    origin: [f64; 3],
    /// `sorted[k]` is input point `order[k]`; each cell is a contiguous run.
    pub(crate) order: Vec<u32>,
    pub(crate) sorted: Vec<Point3>,
    /// The sorted points' coordinates as three arrays, for vectorised scans.
    pub(crate) soa: [Vec<f32>; 3],
    /// Cell key -> cell id (for queries that are not indexed points).
    cell_of_key: CellMap<u32>,
    /// Cell id -> its run `[start, end)` in `sorted`, in key order.
    pub(crate) runs: Vec<(u32, u32)>,
    /// CSR: the occupied neighbour cells (itself first) of cell `c` are
    /// `neighbours[neighbour_start[c]..neighbour_start[c + 1]]`.
    neighbour_start: Vec<u32>,
    neighbours: Vec<u32>,
}

impl RadiusGrid {
    /// Bucket `points` into cells of side `cell` (>= every radius queried).
    ///
    /// # Errors
    /// [`PgError::InvalidArgument`] for a non-positive cell, non-finite
    /// points, or more than 2^32 points / 10^6 cells per axis.
    pub fn new(points: &[Point3], cell: f64) -> Result<Self> {
        crate::check_positive(cell, "eps")?;
        if points.len() >= u32::MAX as usize {
            return Err(PgError::invalid("points", "more than 2^32 points"));
        }
        let (lo, hi) = match crate::linalg::bounds(points) {
            Some(b) => b,
            None if points.is_empty() => ([0.0; 3], [0.0; 3]),
            None => {
                return crate::check_finite(points, "points")
                    .and(Err(PgError::invalid("points", "non-finite")))
            }
        };
        let cell = cell * (1.0 + CELL_MARGIN);
        for k in 0..3 {
            let extent = f64::from(hi[k]) - f64::from(lo[k]);
            if extent / cell >= MAX_CELL as f64 {
                return Err(PgError::invalid(
                    "eps",
                    format!("too small for the cloud's extent ({extent:.3} m)"),
                ));
            }
        }
        let mut grid = Self {
            inv_cell: 1.0 / cell,
            origin: lo.map(f64::from),
            order: Vec::new(),
            sorted: Vec::new(),
            soa: [Vec::new(), Vec::new(), Vec::new()],
            cell_of_key: CellMap::default(),
            runs: Vec::new(),
            neighbour_start: Vec::new(),
            neighbours: Vec::new(),
        };
        let mut keyed: Vec<(u64, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| (grid.key_of(p), i as u32))
            .collect();
        keyed.sort_unstable();
        let mut cell_coords = Vec::new();
        let mut start = 0usize;
        while start < keyed.len() {
            let key = keyed[start].0;
            let mut end = start + 1;
            while end < keyed.len() && keyed[end].0 == key {
                end += 1;
            }
            grid.cell_of_key.insert(key, grid.runs.len() as u32);
            grid.runs.push((start as u32, end as u32));
            cell_coords.push(grid.coords_of(&points[keyed[start].1 as usize]));
            start = end;
        }
        grid.neighbour_start.reserve(grid.runs.len() + 1);
        grid.neighbour_start.push(0);
        for (id, c) in cell_coords.iter().enumerate() {
            grid.neighbours.push(id as u32);
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if (dx, dy, dz) == (0, 0, 0) {
                            continue;
                        }
                        if let Some(&n) =
                            grid.cell_of_key
                                .get(&pack_cell(c[0] + dx, c[1] + dy, c[2] + dz))
                        {
                            grid.neighbours.push(n);
                        }
                    }
                }
            }
            grid.neighbour_start.push(grid.neighbours.len() as u32);
        }
        grid.order = keyed.iter().map(|&(_, i)| i).collect();
        grid.sorted = grid.order.iter().map(|&i| points[i as usize]).collect();
        grid.soa = std::array::from_fn(|k| grid.sorted.iter().map(|p| p[k]).collect());
        Ok(grid)
    }

    #[inline]
    fn coords_of(&self, p: &Point3) -> [i64; 3] {
        std::array::from_fn(|k| floor_i64((f64::from(p[k]) - self.origin[k]) * self.inv_cell))
    }

    #[inline]
    fn key_of(&self, p: &Point3) -> u64 {
        let c = self.coords_of(p);
        pack_cell(c[0], c[1], c[2])
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.order.len()
    }

    /// True when no point is indexed.
    pub fn is_empty(&self) -> bool {
        self.order.is_empty()
    }

    /// Number of occupied cells.
    pub(crate) fn cell_count(&self) -> usize {
        self.runs.len()
    }

    /// Occupied neighbour cells of cell `c`, itself first.
    #[inline]
    pub(crate) fn neighbours_of(&self, c: usize) -> &[u32] {
        &self.neighbours[self.neighbour_start[c] as usize..self.neighbour_start[c + 1] as usize]
    }

    /// For each sorted position, the id of its cell.
    pub(crate) fn cell_of_sorted(&self) -> Vec<u32> {
        let mut out = vec![0u32; self.len()];
        for (c, &(s, e)) in self.runs.iter().enumerate() {
            out[s as usize..e as usize].fill(c as u32);
        }
        out
    }

    /// Call `f(original_index)` for every point strictly closer than
    /// `radius` (<= the build cell) to `query`, the query point itself
    /// included if indexed. `query` may be any finite point.
    pub fn for_each_within(&self, query: &Point3, radius: f64, mut f: impl FnMut(u32)) {
        let r2 = radius * radius;
        let c = self.coords_of(query);
        // Far outside the grid: no neighbours (and no overflow in c +- 1).
        if c.iter().any(|&x| !(-2..=MAX_CELL + 2).contains(&x)) {
            return;
        }
        let mut visit = |cell: u32| {
            let (s, e) = self.runs[cell as usize];
            for k in s as usize..e as usize {
                if dist2(&self.sorted[k], query) < r2 {
                    f(self.order[k]);
                }
            }
        };
        if let Some(&own) = self.cell_of_key.get(&pack_cell(c[0], c[1], c[2])) {
            for &n in self.neighbours_of(own as usize) {
                visit(n);
            }
            return;
        }
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(&n) =
                        self.cell_of_key
                            .get(&pack_cell(c[0] + dx, c[1] + dy, c[2] + dz))
                    {
                        visit(n);
                    }
                }
            }
        }
    }

    /// For every indexed point, the number of points strictly within
    /// `radius` of it (itself included). Parallel over cells; exact, so the
    /// result does not depend on the thread count.
    pub fn neighbour_counts(&self, radius: f64) -> Vec<u32> {
        self.per_point(|grid, k, nbrs| {
            let q = &grid.sorted[k];
            let r2 = radius * radius;
            let mut n = 0u32;
            for &c in nbrs {
                let (s, e) = grid.runs[c as usize];
                for p in &grid.sorted[s as usize..e as usize] {
                    n += u32::from(dist2(p, q) < r2);
                }
            }
            n
        })
    }

    /// For every indexed point, whether at least `min_points` points
    /// (itself included) lie strictly within `radius` — DBSCAN's core test.
    /// Counting stops at `min_points`, own cell first, so dense regions cost
    /// a fraction of [`RadiusGrid::neighbour_counts`]. Each cell is scanned in
    /// f32 ([`Band`]), and only pairs within the f32 rounding band of the
    /// radius are decided in f64. Exact and thread-count independent.
    pub fn core_flags(&self, radius: f64, min_points: usize) -> Vec<bool> {
        let band = Band::new(radius);
        let need = u32::try_from(min_points).unwrap_or(u32::MAX);
        let flags = self.per_point(|grid, k, nbrs| {
            let q = grid.sorted[k];
            let mut n = 0u32;
            for &c in nbrs {
                let (s, e) = grid.runs[c as usize];
                let (s, e) = (s as usize, e as usize);
                let (inside, maybe) = band.count(
                    q,
                    [&grid.soa[0][s..e], &grid.soa[1][s..e], &grid.soa[2][s..e]],
                );
                n += inside;
                if maybe {
                    n += grid.sorted[s..e]
                        .iter()
                        .filter(|p| band.is_edge_inside(p, &q))
                        .count() as u32;
                }
                if n >= need {
                    return 1u32;
                }
            }
            0
        });
        flags.into_iter().map(|f| f != 0).collect()
    }

    /// `f(grid, sorted position, neighbour cells)` for every point, in
    /// parallel over cells, returned by original index.
    fn per_point(&self, f: impl Fn(&Self, usize, &[u32]) -> u32 + Sync) -> Vec<u32> {
        use rayon::prelude::*;
        let per_cell: Vec<Vec<u32>> = (0..self.cell_count())
            .into_par_iter()
            .with_min_len(crate::par_min_len(1))
            .map(|c| {
                let nbrs = self.neighbours_of(c);
                let (s, e) = self.runs[c];
                (s as usize..e as usize).map(|k| f(self, k, nbrs)).collect()
            })
            .collect();
        let mut out = vec![0u32; self.len()];
        for (k, v) in per_cell.into_iter().flatten().enumerate() {
            out[self.order[k] as usize] = v;
        }
        out
    }
}

/// `d^2 < r^2` for f32 points decided in f32 where that is safe: the f32
/// squared distance has a relative error below 1e-6, so below `r2_lo` a pair
/// is certainly within the radius and at or above `r2_hi` certainly not;
/// pairs in between (the rounding band) are decided in f64 like Open3D.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Band {
    pub(crate) r2: f64,
    pub(crate) r2_lo: f32,
    pub(crate) r2_hi: f32,
}

impl Band {
    pub(crate) fn new(radius: f64) -> Self {
        let r2 = radius * radius;
        Self {
            r2,
            r2_lo: (r2 * (1.0 - 1e-5)) as f32,
            r2_hi: (r2 * (1.0 + 1e-5)) as f32,
        }
    }

    #[inline(always)]
    pub(crate) fn d2_f32(q: Point3, x: f32, y: f32, z: f32) -> f32 {
        let (dx, dy, dz) = (x - q[0], y - q[1], z - q[2]);
        dx * dx + dy * dy + dz * dz
    }

    /// Points of a run certainly inside, and whether any is in the band.
    #[inline]
    pub(crate) fn count(&self, q: Point3, run: [&[f32]; 3]) -> (u32, bool) {
        let (mut inside, mut band) = (0u32, 0u32);
        for ((&x, &y), &z) in run[0].iter().zip(run[1]).zip(run[2]) {
            let d2 = Self::d2_f32(q, x, y, z);
            inside += u32::from(d2 < self.r2_lo);
            band |= u32::from((d2 >= self.r2_lo) & (d2 < self.r2_hi));
        }
        (inside, band != 0)
    }

    /// In the band and within the radius (f64).
    #[inline]
    pub(crate) fn is_edge_inside(&self, p: &Point3, q: &Point3) -> bool {
        let d2 = Self::d2_f32(*q, p[0], p[1], p[2]);
        d2 >= self.r2_lo && d2 < self.r2_hi && dist2(p, q) < self.r2
    }

    /// Within the radius, for a pair already known not to be certainly outside.
    #[inline]
    pub(crate) fn is_inside(&self, d2: f32, p: &Point3, q: &Point3) -> bool {
        d2 < self.r2_lo || dist2(p, q) < self.r2
    }
}

#[inline]
pub(crate) fn dist2(a: &Point3, b: &Point3) -> f64 {
    let dx = f64::from(a[0]) - f64::from(b[0]);
    let dy = f64::from(a[1]) - f64::from(b[1]);
    let dz = f64::from(a[2]) - f64::from(b[2]);
    dx * dx + dy * dy + dz * dz
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_cloud as cloud;

    #[test]
    fn radius_query_matches_brute_force() {
        let pts = cloud(500, 12345, 0.2);
        let g = RadiusGrid::new(&pts, 0.03).unwrap();
        let counts = g.neighbour_counts(0.03);
        let core = g.core_flags(0.03, 12);
        for (i, q) in pts.iter().enumerate() {
            let brute = pts.iter().filter(|p| dist2(p, q) < 0.03 * 0.03).count() as u32;
            let mut via = 0;
            g.for_each_within(q, 0.03, |_| via += 1);
            assert_eq!(via, brute);
            assert_eq!(counts[i], brute);
            assert_eq!(core[i], brute >= 12);
        }
    }

    #[test]
    fn queries_off_the_grid() {
        let pts = cloud(200, 7, 0.1);
        let g = RadiusGrid::new(&pts, 0.02).unwrap();
        for q in [
            [0.5f32, 0.5, 0.5],
            [-0.015, 0.05, 0.05],
            [1e30, -1e30, 0.0],
            [0.05, 0.05, 0.105],
        ] {
            let brute = pts.iter().filter(|p| dist2(p, &q) < 0.02 * 0.02).count();
            let mut via = 0;
            g.for_each_within(&q, 0.02, |_| via += 1);
            assert_eq!(via, brute, "{q:?}");
        }
        assert!(RadiusGrid::new(&[], 0.1).unwrap().is_empty());
        assert!(RadiusGrid::new(&[[f32::NAN, 0.0, 0.0]], 0.1).is_err());
    }
}
