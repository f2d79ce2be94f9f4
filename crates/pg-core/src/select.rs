//! Select the points of one cloud that lie near another.
//!
//! The pipeline segments objects on a coarse (pixel-strided) cloud, then
//! recovers each object's full-resolution points from the depth pixels in
//! its bounding box: a pixel belongs to the object when its point lies
//! within `radius` of one of the object's coarse points. This keeps the
//! silhouette — which sets the lateral grasp width — at full resolution
//! while the expensive stages (plane, clustering) run on ~1/9 of the pixels.
//!
//! Complexity: O(R + C) to bucket the reference points into a dense grid of
//! C cells of side `radius` (a counting sort), O(Q · k) for the queries
//! (k = reference points in the 3x3x3 cells around a query; each row of 3
//! cells is one contiguous run, so a query is 9 slice scans, no hashing).

use crate::{Point3, Result};

/// Dense cells are used up to this many; beyond it (huge sparse references)
/// the hashed [`crate::grid::RadiusGrid`] is used instead.
const MAX_DENSE_CELLS: usize = 1 << 22;

/// Indices (ascending) of `queries` within `radius` of any `reference` point.
///
/// # Errors
/// [`crate::PgError::InvalidArgument`] for `radius <= 0` or non-finite points.
pub fn points_near(reference: &[Point3], queries: &[Point3], radius: f64) -> Result<Vec<u32>> {
    crate::check_finite(queries, "queries")?;
    let index = NearIndex::new(reference, radius)?;
    Ok((0..queries.len() as u32)
        .filter(|&i| index.any_within(&queries[i as usize]))
        .collect())
}

/// Reference points bucketed for "is any of them strictly within `radius`
/// of this query?" tests (`d^2 < r^2`, in f32 as the caller's points are).
#[derive(Debug, Clone)]
pub struct NearIndex {
    kind: IndexKind,
}

#[derive(Debug, Clone)]
enum IndexKind {
    /// No reference points: nothing is near.
    Empty,
    Dense(DenseCells),
    /// Huge sparse references: the hashed grid.
    Hashed(crate::grid::RadiusGrid, f64),
}

#[derive(Debug, Clone)]
struct DenseCells {
    origin: [f64; 3],
    radius: f64,
    dims: [usize; 3],
    /// CSR: the points of cell `c` are `bucket[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    bucket: Vec<Point3>,
    r2: f32,
}

impl DenseCells {
    fn cell_of(&self, p: &Point3) -> Option<[usize; 3]> {
        let mut c = [0usize; 3];
        for k in 0..3 {
            let f = ((p[k] as f64 - self.origin[k]) / self.radius).floor();
            if !(f >= 0.0 && f < self.dims[k] as f64) {
                return None;
            }
            c[k] = f as usize;
        }
        Some(c)
    }

    fn flat(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    fn any_within(&self, q: &Point3) -> bool {
        let Some(c) = self.cell_of(q) else {
            return false;
        };
        if c.iter()
            .zip(&self.dims)
            .any(|(&ck, &dk)| ck == 0 || ck + 1 >= dk)
        {
            return false; // outside the references' padded box: nothing within radius
        }
        for dz in 0..3 {
            for dy in 0..3 {
                // The three cells along x are one contiguous run of the CSR.
                let row = self.flat([c[0] - 1, c[1] + dy - 1, c[2] + dz - 1]);
                let (s0, s1) = (self.start[row] as usize, self.start[row + 3] as usize);
                for p in &self.bucket[s0..s1] {
                    let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                    if dx * dx + dy * dy + dz * dz < self.r2 {
                        return true;
                    }
                }
            }
        }
        false
    }
}

impl NearIndex {
    /// Bucket `reference` into cells of side `radius`.
    ///
    /// # Errors
    /// [`crate::PgError::InvalidArgument`] for `radius <= 0` or non-finite points.
    pub fn new(reference: &[Point3], radius: f64) -> Result<Self> {
        crate::check_positive(radius, "radius")?;
        crate::check_finite(reference, "reference")?;
        if reference.is_empty() {
            return Ok(Self {
                kind: IndexKind::Empty,
            });
        }
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in reference {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] as f64);
                hi[k] = hi[k].max(p[k] as f64);
            }
        }
        // Two padding cells on each side: a query in the outer one is >= radius
        // from every reference point, and one in the inner one has all 27
        // neighbour cells inside the grid.
        let dims: [usize; 3] =
            std::array::from_fn(|k| ((hi[k] - lo[k]) / radius).floor() as usize + 5);
        let n_cells = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
        if n_cells > MAX_DENSE_CELLS {
            let grid = crate::grid::RadiusGrid::new(reference, radius)?;
            return Ok(Self {
                kind: IndexKind::Hashed(grid, radius),
            });
        }
        let mut cells = DenseCells {
            origin: std::array::from_fn(|k| lo[k] - 2.0 * radius),
            radius,
            dims,
            start: vec![0u32; n_cells + 1],
            bucket: vec![[0f32; 3]; reference.len()],
            r2: (radius * radius) as f32,
        };
        // CSR bucket of reference points per cell (counting sort).
        let flat_cells: Vec<usize> = reference
            .iter()
            .map(|p| cells.cell_of(p).map_or(0, |c| cells.flat(c)))
            .collect();
        for &c in &flat_cells {
            cells.start[c + 1] += 1;
        }
        for i in 0..n_cells {
            cells.start[i + 1] += cells.start[i];
        }
        let mut fill = cells.start.clone();
        for (p, &c) in reference.iter().zip(&flat_cells) {
            cells.bucket[fill[c] as usize] = *p;
            fill[c] += 1;
        }
        Ok(Self {
            kind: IndexKind::Dense(cells),
        })
    }

    /// Whether any reference point is strictly within the radius of `q`
    /// (a finite point).
    #[inline]
    pub fn any_within(&self, q: &Point3) -> bool {
        match &self.kind {
            IndexKind::Empty => false,
            IndexKind::Dense(cells) => cells.any_within(q),
            IndexKind::Hashed(grid, radius) => {
                let mut hit = false;
                grid.for_each_within(q, *radius, |_| hit = true);
                hit
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selects_only_near_points() {
        let reference = [[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]];
        let queries = [
            [0.005, 0.0, 1.0],
            [0.05, 0.0, 1.0],
            [0.1, 0.009, 1.0],
            [0.0, 0.0, 1.2],
        ];
        assert_eq!(points_near(&reference, &queries, 0.01).unwrap(), vec![0, 2]);
        assert!(points_near(&reference, &queries, 0.0).is_err());
        assert!(points_near(&[], &queries, 0.01).unwrap().is_empty());
    }

    #[test]
    fn matches_brute_force() {
        let mut rng = crate::TestRng(99);
        let mut next = || rng.f32() * 0.3;
        let reference: Vec<Point3> = (0..300).map(|_| [next(), next(), next()]).collect();
        let queries: Vec<Point3> = (0..2000)
            .map(|_| [next() * 1.2 - 0.03, next(), next()])
            .collect();
        let got = points_near(&reference, &queries, 0.02).unwrap();
        let want: Vec<u32> = (0..queries.len() as u32)
            .filter(|&i| {
                let q = queries[i as usize];
                reference
                    .iter()
                    .any(|p| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f32>() < 0.02f32 * 0.02)
            })
            .collect();
        assert_eq!(got, want);
    }
}
