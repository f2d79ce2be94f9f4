//! A hashed uniform grid for fixed-radius neighbour queries.
//!
//! Points are bucketed into cubic cells of side `cell` (>= the query radius)
//! and stored cell by cell (CSR layout), so a query visits the 27 cells
//! around it and scans contiguous memory. This replaces the all-pairs
//! neighbour lists Open3D's DBSCAN precomputes (O(N k) memory) with O(N).
//!
//! Build: O(N log N) (one sort of cell keys). Query: O(27 + neighbours).

use crate::linalg::{pack_cell, CellMap, MAX_CELL};
use crate::{PgError, Point3, Result};

/// Points bucketed by cell, for radius queries.
#[derive(Debug, Clone)]
pub struct RadiusGrid {
    cell: f64,
    origin: [f64; 3],
    /// `sorted[k]` is input point `order[k]`; each cell is a contiguous run.
    order: Vec<u32>,
    sorted: Vec<Point3>,
    /// Cell key -> run `[start, end)` in `sorted`.
    runs: CellMap<(u32, u32)>,
    /// Every occupied cell as (integer coords, run), in key order.
    cells: Vec<([i64; 3], (u32, u32))>,
}

impl RadiusGrid {
    /// Bucket `points` into cells of side `cell`.
    ///
    /// # Errors
    /// [`PgError::InvalidArgument`] for a non-positive cell, non-finite
    /// points, or more than 2^32 points / 10^6 cells per axis.
    pub fn new(points: &[Point3], cell: f64) -> Result<Self> {
        crate::check_positive(cell, "eps")?;
        crate::check_finite(points, "points")?;
        if points.len() >= u32::MAX as usize {
            return Err(PgError::invalid("points", "more than 2^32 points"));
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
        }
        if points.is_empty() {
            lo = [0.0; 3];
            hi = [0.0; 3];
        }
        for k in 0..3 {
            if (hi[k] - lo[k]) / cell >= MAX_CELL as f64 {
                return Err(PgError::invalid("eps", format!("too small for the cloud's extent ({:.3} m)", hi[k] - lo[k])));
            }
        }
        let grid_stub = Self { cell, origin: lo, order: vec![], sorted: vec![], runs: CellMap::default(), cells: vec![] };
        let mut keyed: Vec<(u64, u32)> = points.iter().enumerate().map(|(i, p)| (grid_stub.key_of(p), i as u32)).collect();
        keyed.sort_unstable();
        let mut runs = CellMap::default();
        runs.reserve(keyed.len() / 4 + 1);
        let mut cells = Vec::new();
        let mut start = 0usize;
        while start < keyed.len() {
            let key = keyed[start].0;
            let mut end = start + 1;
            while end < keyed.len() && keyed[end].0 == key {
                end += 1;
            }
            let run = (start as u32, end as u32);
            runs.insert(key, run);
            cells.push((grid_stub.coords_of(&points[keyed[start].1 as usize]), run));
            start = end;
        }
        let order: Vec<u32> = keyed.iter().map(|&(_, i)| i).collect();
        let sorted = order.iter().map(|&i| points[i as usize]).collect();
        Ok(Self { order, sorted, runs, cells, ..grid_stub })
    }

    #[inline]
    fn coords_of(&self, p: &Point3) -> [i64; 3] {
        [
            ((p[0] as f64 - self.origin[0]) / self.cell).floor() as i64,
            ((p[1] as f64 - self.origin[1]) / self.cell).floor() as i64,
            ((p[2] as f64 - self.origin[2]) / self.cell).floor() as i64,
        ]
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

    /// Runs of the (up to 27) cells around integer cell `c`.
    #[inline]
    fn runs_around(&self, c: [i64; 3], out: &mut Vec<(u32, u32)>) {
        out.clear();
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some(&r) = self.runs.get(&pack_cell(c[0] + dx, c[1] + dy, c[2] + dz)) {
                        out.push(r);
                    }
                }
            }
        }
    }

    /// Call `f(original_index)` for every point strictly closer than
    /// `radius` (<= cell) to `query`, the query point itself included if indexed.
    pub fn for_each_within(&self, query: &Point3, radius: f64, mut f: impl FnMut(u32)) {
        let r2 = radius * radius;
        let mut runs = Vec::with_capacity(27);
        self.runs_around(self.coords_of(query), &mut runs);
        for &(s, e) in &runs {
            for k in s as usize..e as usize {
                if dist2(&self.sorted[k], query) < r2 {
                    f(self.order[k]);
                }
            }
        }
    }

    /// For every indexed point, the number of points strictly within
    /// `radius` of it (itself included). Parallel over cells; exact, so the
    /// result does not depend on the thread count.
    pub fn neighbour_counts(&self, radius: f64) -> Vec<u32> {
        use rayon::prelude::*;
        let r2 = radius * radius;
        let per_cell: Vec<Vec<(u32, u32)>> = self
            .cells
            .par_iter()
            .map_init(
                || Vec::with_capacity(27),
                |runs, &(c, (s, e))| {
                    self.runs_around(c, runs);
                    (s..e)
                        .map(|k| {
                            let q = &self.sorted[k as usize];
                            let mut n = 0u32;
                            for &(rs, re) in runs.iter() {
                                for p in &self.sorted[rs as usize..re as usize] {
                                    n += u32::from(dist2(p, q) < r2);
                                }
                            }
                            (self.order[k as usize], n)
                        })
                        .collect()
                },
            )
            .collect();
        let mut counts = vec![0u32; self.len()];
        for (i, n) in per_cell.into_iter().flatten() {
            counts[i as usize] = n;
        }
        counts
    }
}

#[inline]
fn dist2(a: &Point3, b: &Point3) -> f64 {
    let dx = a[0] as f64 - b[0] as f64;
    let dy = a[1] as f64 - b[1] as f64;
    let dz = a[2] as f64 - b[2] as f64;
    dx * dx + dy * dy + dz * dz
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn radius_query_matches_brute_force() {
        let mut pts = Vec::new();
        let mut s = 12345u64;
        for _ in 0..500 {
            let mut c = [0f32; 3];
            for v in &mut c {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                *v = ((s >> 40) as f32 / (1u64 << 24) as f32) * 0.2;
            }
            pts.push(c);
        }
        let g = RadiusGrid::new(&pts, 0.03).unwrap();
        let counts = g.neighbour_counts(0.03);
        for (i, q) in pts.iter().enumerate() {
            let brute = pts.iter().filter(|p| dist2(p, q) < 0.03 * 0.03).count() as u32;
            let mut via = 0;
            g.for_each_within(q, 0.03, |_| via += 1);
            assert_eq!(via, brute);
            assert_eq!(counts[i], brute);
        }
    }
}
