//! Statistical outlier removal (Rusu et al. 2008; PCL `StatisticalOutlierRemoval`),
//! with Open3D's `remove_statistical_outlier` semantics exactly:
//! - each point's mean distance to its `k` nearest neighbours, the point
//!   itself included (so one of the k distances is 0);
//! - the mean and the Bessel-corrected standard deviation of those means,
//!   where (as in Open3D's source) only positive means enter the sums but the
//!   divisors count every point: `mean = sum(m_i > 0) / N`,
//!   `std = sqrt(sum_{m_i > 0} (m_i - mean)^2 / (N - 1))`;
//! - a point is kept when `0 < mean_i < mean + std_ratio * std` (so points
//!   whose k neighbours are all exact duplicates, mean distance 0, are
//!   dropped, as in Open3D).
//!
//! Complexity: O(N log N) k-d tree build + O(N k log N) queries, parallel
//! over points (exact, so thread-count independent).

use crate::kdtree::KdTree;
use crate::{PgError, Point3, Result};
use rayon::prelude::*;

/// Most neighbours per point (Open3D's examples use 20-50): the queries cost
/// O(N k log k), so k near N made a 30,000-point cloud take half a minute.
pub const MAX_NEIGHBOURS: usize = 512;

/// Indices (ascending) of the points kept.
///
/// # Errors
/// [`PgError::InvalidArgument`] for `k` not in 1..=[`MAX_NEIGHBOURS`], a
/// negative or non-finite ratio,
/// or non-finite points.
pub fn statistical_outlier_removal(
    points: &[Point3],
    k: usize,
    std_ratio: f64,
) -> Result<Vec<u32>> {
    if k == 0 || k > MAX_NEIGHBOURS {
        return Err(PgError::invalid(
            "nb_neighbors",
            format!("must be in 1..={MAX_NEIGHBOURS}, got {k}"),
        ));
    }
    if !(std_ratio.is_finite() && std_ratio >= 0.0) {
        return Err(PgError::invalid(
            "std_ratio",
            format!("must be finite and >= 0, got {std_ratio}"),
        ));
    }
    crate::check_finite(points, "points")?;
    if points.is_empty() {
        return Ok(Vec::new());
    }
    let tree = KdTree::new(points);
    let mean_dist: Vec<f64> = points
        .par_iter()
        .with_min_len(crate::par_min_len(1))
        .map_init(Vec::new, |buf, p| {
            tree.knn(p, k, buf);
            buf.iter().map(|&(d2, _)| d2.sqrt()).sum::<f64>() / buf.len() as f64
        })
        .collect();
    // Open3D's divisors count every point (each has at least itself as a
    // neighbour), although only positive means are summed.
    let n = points.len();
    if n < 2 {
        return Ok(Vec::new()); // a lone point's mean distance is 0: never kept
    }
    let cloud_mean = mean_dist.iter().filter(|&&m| m > 0.0).sum::<f64>() / n as f64;
    let sq_sum: f64 = mean_dist
        .iter()
        .filter(|&&m| m > 0.0)
        .map(|m| (m - cloud_mean).powi(2))
        .sum();
    let std = (sq_sum / (n - 1) as f64).sqrt();
    let threshold = cloud_mean + std_ratio * std;
    Ok(mean_dist
        .iter()
        .enumerate()
        .filter(|&(_, &m)| m > 0.0 && m < threshold)
        .map(|(i, _)| i as u32)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drops_the_far_point() {
        let mut pts: Vec<Point3> = (0..100)
            .map(|i| [(i % 10) as f32 * 0.01, (i / 10) as f32 * 0.01, 1.0])
            .collect();
        pts.push([1.0, 1.0, 1.0]);
        let kept = statistical_outlier_removal(&pts, 8, 2.0).unwrap();
        assert_eq!(kept.len(), 100);
        assert!(!kept.contains(&100));
        assert!(statistical_outlier_removal(&pts, 0, 2.0).is_err());
        // Regression (fuzzing): k near N on 30,000 points ran half a minute.
        assert!(statistical_outlier_removal(&pts, MAX_NEIGHBOURS, 2.0).is_ok());
        assert!(matches!(
            statistical_outlier_removal(&pts, MAX_NEIGHBOURS + 1, 2.0),
            Err(PgError::InvalidArgument {
                arg: "nb_neighbors",
                ..
            })
        ));
    }

    #[test]
    fn duplicates_count_in_the_divisors_as_in_open3d() {
        // 40 points stacked on one spot (mean distance 0 with k = 5) plus a
        // grid: Open3D divides by all 140 points, which lowers the threshold.
        let mut pts: Vec<Point3> = (0..100)
            .map(|i| [(i % 10) as f32 * 0.01, (i / 10) as f32 * 0.01, 1.0])
            .collect();
        pts.extend(std::iter::repeat_n([0.5f32, 0.5, 1.0], 40));
        let kept = statistical_outlier_removal(&pts, 5, 1.0).unwrap();
        let mean_d: Vec<f64> = pts
            .iter()
            .map(|q| {
                let mut d: Vec<f64> = pts
                    .iter()
                    .map(|p| {
                        (0..3)
                            .map(|k| (p[k] as f64 - q[k] as f64).powi(2))
                            .sum::<f64>()
                            .sqrt()
                    })
                    .collect();
                d.sort_by(f64::total_cmp);
                d[..5].iter().sum::<f64>() / 5.0
            })
            .collect();
        let n = pts.len() as f64;
        let mean = mean_d.iter().filter(|&&m| m > 0.0).sum::<f64>() / n;
        let var = mean_d
            .iter()
            .filter(|&&m| m > 0.0)
            .map(|m| (m - mean).powi(2))
            .sum::<f64>()
            / (n - 1.0);
        let thr = mean + var.sqrt();
        let expect: Vec<u32> = (0..pts.len() as u32)
            .filter(|&i| mean_d[i as usize] > 0.0 && mean_d[i as usize] < thr)
            .collect();
        assert_eq!(kept, expect);
        assert!(statistical_outlier_removal(&[[0.0; 3]], 3, 2.0)
            .unwrap()
            .is_empty());
    }
}
