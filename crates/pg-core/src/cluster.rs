//! Density and distance clustering on a [`RadiusGrid`].
//!
//! - [`dbscan`]: Ester et al. 1996 with Open3D's `cluster_dbscan` semantics:
//!   a point is core when at least `min_points` points (itself included) lie
//!   strictly within `eps`; clusters are numbered in the order of their
//!   first core point in input order; border points go to the first cluster
//!   that reaches them; noise is -1.
//! - [`euclidean_clusters`]: connected components of the `eps`-neighbour
//!   graph (PCL `EuclideanClusterExtraction`), keeping clusters whose size is
//!   within `[min_size, max_size]`; the rest become -1.
//!
//! Complexity: O(N log N) grid build + O(N k) neighbour work (k = mean
//! neighbours within eps), O(N) memory — no neighbour lists are stored.
//! Core points are found in parallel, counting each point's neighbours only
//! up to `min_points`. Expansion is a serial breadth-first search over
//! per-cell lists of the points not yet in a cluster: a point leaves its
//! list when it is labelled, so each cell is scanned only while it still
//! holds unlabelled points and the search costs about O(27 N) once a region
//! is consumed, instead of O(N k). The labels depend only on the data (the
//! cluster of a point is decided by the rules above, not by the search
//! order), so they do not depend on the thread count.

use crate::grid::{Band, RadiusGrid};
use crate::{PgError, Point3, Result};
use std::collections::VecDeque;

const UNVISITED: i32 = -2;
const NOISE: i32 = -1;

/// Cluster labels per point (-1 = noise) and the number of clusters.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Clustering {
    pub labels: Vec<i32>,
    pub n_clusters: usize,
}

/// DBSCAN with Open3D's semantics (see the module doc).
///
/// # Errors
/// [`PgError::InvalidArgument`] for `eps <= 0`, `min_points == 0` or
/// non-finite points.
pub fn dbscan(points: &[Point3], eps: f64, min_points: usize) -> Result<Clustering> {
    if min_points == 0 {
        return Err(PgError::invalid(
            "min_points",
            "must be >= 1 (it counts the point itself)",
        ));
    }
    let grid = RadiusGrid::new(points, eps)?;
    let is_core = grid.core_flags(eps, min_points);
    Ok(expand(&grid, eps, &is_core))
}

/// Euclidean clustering (connected components within `eps`), keeping clusters
/// of `min_size..=max_size` points.
///
/// # Errors
/// As [`dbscan`], plus `min_size > max_size`.
pub fn euclidean_clusters(
    points: &[Point3],
    eps: f64,
    min_size: usize,
    max_size: usize,
) -> Result<Clustering> {
    if min_size > max_size {
        return Err(PgError::invalid(
            "min_size",
            format!("{min_size} > max_size {max_size}"),
        ));
    }
    let grid = RadiusGrid::new(points, eps)?;
    let all_core = vec![true; points.len()];
    let comp = expand(&grid, eps, &all_core);
    let mut sizes = vec![0usize; comp.n_clusters];
    for &l in &comp.labels {
        sizes[l as usize] += 1;
    }
    let mut new_id = vec![NOISE; comp.n_clusters];
    let mut n = 0;
    for (id, &s) in sizes.iter().enumerate() {
        if s >= min_size && s <= max_size {
            new_id[id] = n;
            n += 1;
        }
    }
    let labels = comp.labels.iter().map(|&l| new_id[l as usize]).collect();
    Ok(Clustering {
        labels,
        n_clusters: n as usize,
    })
}

/// Per cell, the points not yet in a cluster (unvisited or noise): their
/// sorted positions and coordinates (three f32 arrays, so a scan
/// vectorises), in slots `[run.start, run.start + live[cell])` of arrays
/// parallel to the grid's sorted points. Removal swaps with the cell's last
/// live slot.
struct Pending {
    pos: Vec<u32>,
    xyz: [Vec<f32>; 3],
    slot_of: Vec<u32>,
    live: Vec<u32>,
}

impl Pending {
    fn new(grid: &RadiusGrid) -> Self {
        let n = grid.len() as u32;
        Self {
            pos: (0..n).collect(),
            xyz: grid.soa.clone(),
            slot_of: (0..n).collect(),
            live: grid.runs.iter().map(|&(s, e)| e - s).collect(),
        }
    }

    #[inline]
    fn remove(&mut self, grid: &RadiusGrid, slot: usize, cell: usize) {
        let last = grid.runs[cell].0 as usize + self.live[cell] as usize - 1;
        self.pos.swap(slot, last);
        for axis in &mut self.xyz {
            axis.swap(slot, last);
        }
        self.slot_of[self.pos[slot] as usize] = slot as u32;
        self.slot_of[self.pos[last] as usize] = last as u32;
        self.live[cell] -= 1;
    }
}

/// Breadth-first cluster growth from core seeds taken in input order; a
/// point reached by a core point is labelled and leaves [`Pending`], so
/// later searches never look at it again.
fn expand(grid: &RadiusGrid, eps: f64, is_core: &[bool]) -> Clustering {
    let n = grid.len();
    let band = Band::new(eps);
    let cell_of = grid.cell_of_sorted();
    let mut position_of = vec![0u32; n];
    for (k, &i) in grid.order.iter().enumerate() {
        position_of[i as usize] = k as u32;
    }
    let mut pending = Pending::new(grid);
    let mut labels = vec![UNVISITED; n];
    let mut queue: VecDeque<u32> = VecDeque::new();
    // Per scanned cell, the f32 squared distance of each pending point.
    let mut d2s: Vec<f32> = Vec::new();
    let mut next_label = 0i32;
    for seed in 0..n {
        if labels[seed] != UNVISITED {
            continue;
        }
        if !is_core[seed] {
            labels[seed] = NOISE; // stays pending: a later cluster may reach it
            continue;
        }
        labels[seed] = next_label;
        let pos = position_of[seed] as usize;
        pending.remove(grid, pending.slot_of[pos] as usize, cell_of[pos] as usize);
        queue.push_back(pos as u32);
        while let Some(pos) = queue.pop_front() {
            // Only core points spread the cluster; border points join it.
            let q = grid.sorted[pos as usize];
            for &c in grid.neighbours_of(cell_of[pos as usize] as usize) {
                let c = c as usize;
                let start = grid.runs[c].0 as usize;
                let end = start + pending.live[c] as usize;
                // Distances first, in a loop that vectorises...
                d2s.clear();
                let [xs, ys, zs] = &pending.xyz;
                d2s.extend(
                    xs[start..end]
                        .iter()
                        .zip(&ys[start..end])
                        .zip(&zs[start..end])
                        .map(|((&x, &y), &z)| Band::d2_f32(q, x, y, z)),
                );
                // ...then the few hits, highest slot first: a removal swaps in
                // the cell's last live slot, which has been looked at already.
                for (i, &d2) in d2s.iter().enumerate().rev() {
                    if d2 >= band.r2_hi {
                        continue;
                    }
                    let k = start + i;
                    let p = [pending.xyz[0][k], pending.xyz[1][k], pending.xyz[2][k]];
                    if !band.is_inside(d2, &p, &q) {
                        continue;
                    }
                    let j_pos = pending.pos[k] as usize;
                    let j = grid.order[j_pos] as usize;
                    let was_unvisited = labels[j] == UNVISITED;
                    labels[j] = next_label;
                    if was_unvisited && is_core[j] {
                        queue.push_back(j_pos as u32);
                    }
                    pending.remove(grid, k, c);
                }
            }
        }
        next_label += 1;
    }
    Clustering {
        labels,
        n_clusters: next_label as usize,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(c: [f32; 3], n: usize, step: f32) -> Vec<Point3> {
        (0..n)
            .map(|i| {
                [
                    c[0] + (i % 5) as f32 * step,
                    c[1] + (i / 5) as f32 * step,
                    c[2],
                ]
            })
            .collect()
    }

    #[test]
    fn two_blobs_and_noise() {
        let mut pts = blob([0.0, 0.0, 1.0], 25, 0.005);
        pts.push([0.5, 0.5, 1.0]);
        pts.extend(blob([0.2, 0.0, 1.0], 25, 0.005));
        let c = dbscan(&pts, 0.011, 5).unwrap();
        assert_eq!(c.n_clusters, 2);
        assert!(c.labels[..25].iter().all(|&l| l == 0));
        assert_eq!(c.labels[25], -1);
        assert!(c.labels[26..].iter().all(|&l| l == 1));
    }

    #[test]
    fn euclidean_filters_by_size() {
        let mut pts = blob([0.0, 0.0, 1.0], 10, 0.005);
        pts.extend(blob([0.3, 0.0, 1.0], 3, 0.005));
        let c = euclidean_clusters(&pts, 0.011, 5, 100).unwrap();
        assert_eq!(c.n_clusters, 1);
        assert!(c.labels[10..].iter().all(|&l| l == -1));
    }

    /// Reference DBSCAN: Open3D's loop with brute-force neighbour lists.
    fn brute_dbscan(pts: &[Point3], eps: f64, min_points: usize) -> Vec<i32> {
        let d2 = |a: &Point3, b: &Point3| {
            (0..3)
                .map(|k| (a[k] as f64 - b[k] as f64).powi(2))
                .sum::<f64>()
        };
        let nbs: Vec<Vec<usize>> = pts
            .iter()
            .map(|q| {
                (0..pts.len())
                    .filter(|&j| d2(&pts[j], q) < eps * eps)
                    .collect()
            })
            .collect();
        let mut labels = vec![UNVISITED; pts.len()];
        let mut cluster = 0;
        for i in 0..pts.len() {
            if labels[i] != UNVISITED {
                continue;
            }
            if nbs[i].len() < min_points {
                labels[i] = NOISE;
                continue;
            }
            labels[i] = cluster;
            let mut stack = nbs[i].clone();
            while let Some(j) = stack.pop() {
                if labels[j] == NOISE {
                    labels[j] = cluster;
                }
                if labels[j] != UNVISITED {
                    continue;
                }
                labels[j] = cluster;
                if nbs[j].len() >= min_points {
                    stack.extend(&nbs[j]);
                }
            }
            cluster += 1;
        }
        labels
    }

    #[test]
    fn matches_open3d_loop_on_random_clouds() {
        // Dense random clouds have many border points reachable from two
        // clusters: the label must be the first cluster's, as in Open3D.
        let mut s = 99u64;
        for (n, eps, min_points) in [
            (400, 0.06, 4),
            (600, 0.05, 6),
            (300, 0.1, 1),
            (500, 0.04, 3),
        ] {
            let pts: Vec<Point3> = (0..n)
                .map(|_| {
                    std::array::from_fn(|_| {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        (s >> 40) as f32 / (1u64 << 24) as f32 * 0.5
                    })
                })
                .collect();
            let got = dbscan(&pts, eps, min_points).unwrap();
            assert_eq!(
                got.labels,
                brute_dbscan(&pts, eps, min_points),
                "n={n} eps={eps} min={min_points}"
            );
        }
    }

    #[test]
    fn bad_parameters() {
        assert!(dbscan(&[[0.0; 3]], 0.0, 3).is_err());
        assert!(dbscan(&[[0.0; 3]], 0.1, 0).is_err());
        assert!(dbscan(&[], 0.1, 3).unwrap().labels.is_empty());
    }
}
