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
//! Neighbour counting runs in parallel; expansion is serial and in index
//! order, so labels do not depend on the thread count.

use crate::grid::RadiusGrid;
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
        return Err(PgError::invalid("min_points", "must be >= 1 (it counts the point itself)"));
    }
    let grid = RadiusGrid::new(points, eps)?;
    let is_core: Vec<bool> = grid.neighbour_counts(eps).into_iter().map(|n| n as usize >= min_points).collect();
    Ok(expand(points, &grid, eps, &is_core))
}

/// Euclidean clustering (connected components within `eps`), keeping clusters
/// of `min_size..=max_size` points.
///
/// # Errors
/// As [`dbscan`], plus `min_size > max_size`.
pub fn euclidean_clusters(points: &[Point3], eps: f64, min_size: usize, max_size: usize) -> Result<Clustering> {
    if min_size > max_size {
        return Err(PgError::invalid("min_size", format!("{min_size} > max_size {max_size}")));
    }
    let grid = RadiusGrid::new(points, eps)?;
    let all_core = vec![true; points.len()];
    let comp = expand(points, &grid, eps, &all_core);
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
    Ok(Clustering { labels, n_clusters: n as usize })
}

fn expand(points: &[Point3], grid: &RadiusGrid, eps: f64, is_core: &[bool]) -> Clustering {
    let mut labels = vec![UNVISITED; points.len()];
    let mut queue = VecDeque::new();
    let mut next_label = 0i32;
    for seed in 0..points.len() {
        if labels[seed] != UNVISITED {
            continue;
        }
        if !is_core[seed] {
            labels[seed] = NOISE;
            continue;
        }
        labels[seed] = next_label;
        queue.push_back(seed as u32);
        while let Some(i) = queue.pop_front() {
            // Only core points spread the cluster; border points join it.
            grid.for_each_within(&points[i as usize], eps, |j| {
                let l = &mut labels[j as usize];
                if *l == UNVISITED || *l == NOISE {
                    let was_unvisited = *l == UNVISITED;
                    *l = next_label;
                    if was_unvisited && is_core[j as usize] {
                        queue.push_back(j);
                    }
                }
            });
        }
        next_label += 1;
    }
    Clustering { labels, n_clusters: next_label as usize }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(c: [f32; 3], n: usize, step: f32) -> Vec<Point3> {
        (0..n).map(|i| [c[0] + (i % 5) as f32 * step, c[1] + (i / 5) as f32 * step, c[2]]).collect()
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

    #[test]
    fn bad_parameters() {
        assert!(dbscan(&[[0.0; 3]], 0.0, 3).is_err());
        assert!(dbscan(&[[0.0; 3]], 0.1, 0).is_err());
        assert!(dbscan(&[], 0.1, 3).unwrap().labels.is_empty());
    }
}
