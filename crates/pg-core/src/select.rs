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
    crate::check_positive(radius, "radius")?;
    crate::check_finite(reference, "reference")?;
    crate::check_finite(queries, "queries")?;
    if reference.is_empty() || queries.is_empty() {
        return Ok(Vec::new());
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
    let dims: Vec<usize> = (0..3)
        .map(|k| ((hi[k] - lo[k]) / radius).floor() as usize + 5)
        .collect();
    let n_cells = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
    if n_cells > MAX_DENSE_CELLS {
        let grid = crate::grid::RadiusGrid::new(reference, radius)?;
        let mut out = Vec::new();
        for (i, q) in queries.iter().enumerate() {
            let mut hit = false;
            grid.for_each_within(q, radius, |_| hit = true);
            if hit {
                out.push(i as u32);
            }
        }
        return Ok(out);
    }
    let origin = [
        lo[0] - 2.0 * radius,
        lo[1] - 2.0 * radius,
        lo[2] - 2.0 * radius,
    ];
    let cell_of = |p: &Point3| -> Option<[usize; 3]> {
        let mut c = [0usize; 3];
        for k in 0..3 {
            let f = ((p[k] as f64 - origin[k]) / radius).floor();
            if f < 0.0 || f >= dims[k] as f64 {
                return None;
            }
            c[k] = f as usize;
        }
        Some(c)
    };
    let flat = |c: [usize; 3]| (c[2] * dims[1] + c[1]) * dims[0] + c[0];
    // CSR bucket of reference points per cell (counting sort).
    let mut start = vec![0u32; n_cells + 1];
    let cells: Vec<usize> = reference
        .iter()
        .map(|p| cell_of(p).map(flat).unwrap_or(0))
        .collect();
    for &c in &cells {
        start[c + 1] += 1;
    }
    for i in 0..n_cells {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut bucket = vec![[0f32; 3]; reference.len()];
    for (p, &c) in reference.iter().zip(&cells) {
        bucket[fill[c] as usize] = *p;
        fill[c] += 1;
    }
    let r2 = (radius * radius) as f32;
    let mut out = Vec::new();
    'query: for (i, q) in queries.iter().enumerate() {
        let Some(c) = cell_of(q) else { continue };
        if c.iter()
            .zip(&dims)
            .any(|(&ck, &dk)| ck == 0 || ck + 1 >= dk)
        {
            continue; // outside the references' padded box: nothing within radius
        }
        for dz in 0..3 {
            for dy in 0..3 {
                let row = flat([c[0] - 1, c[1] + dy - 1, c[2] + dz - 1]);
                let (s0, s1) = (start[row] as usize, start[row + 3] as usize);
                for p in &bucket[s0..s1] {
                    let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                    if dx * dx + dy * dy + dz * dz < r2 {
                        out.push(i as u32);
                        continue 'query;
                    }
                }
            }
        }
    }
    Ok(out)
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
        let mut s = 99u64;
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32 * 0.3
        };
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
