//! Voxel-grid down-sampling: one output point per occupied voxel, the
//! centroid of the input points in it.
//!
//! Semantics follow Open3D's `PointCloud::voxel_down_sample`: the grid origin
//! is `min_bound - voxel/2` and a point falls in voxel
//! `floor((p - origin) / voxel)`, computed in f64, so the same input gives
//! the same voxels. Output order is the order in which voxels are first
//! touched (Open3D's is a hash order, so compare sorted).
//!
//! Complexity: O(N) expected, one hash lookup per input point except when a
//! point lands in the same voxel as its predecessor — the common case for
//! points coming from consecutive pixels — which skips the lookup.

use crate::linalg::{pack_cell, CellMap, MAX_CELL};
use crate::{PgError, Point3, Result};

/// Down-sampled points and, for each input point, the index of its output point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VoxelDown {
    pub points: Vec<Point3>,
    pub voxel_of_input: Vec<u32>,
}

/// Down-sample `points` to voxel centroids.
///
/// # Errors
/// [`PgError::InvalidArgument`] for a non-positive voxel size, a non-finite
/// point, or a cloud whose extent exceeds a million voxels per axis.
pub fn voxel_down_sample(points: &[Point3], voxel: f64) -> Result<VoxelDown> {
    crate::check_positive(voxel, "voxel")?;
    crate::check_finite(points, "points")?;
    if points.is_empty() {
        return Ok(VoxelDown::default());
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in points {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f64);
            hi[k] = hi[k].max(p[k] as f64);
        }
    }
    let origin = [lo[0] - voxel * 0.5, lo[1] - voxel * 0.5, lo[2] - voxel * 0.5];
    for k in 0..3 {
        if ((hi[k] - origin[k]) / voxel) >= MAX_CELL as f64 {
            return Err(PgError::invalid("voxel", format!("too small for the cloud's extent ({:.3} m on axis {k})", hi[k] - lo[k])));
        }
    }
    let cell_of = |p: &Point3| {
        pack_cell(
            ((p[0] as f64 - origin[0]) / voxel).floor() as i64,
            ((p[1] as f64 - origin[1]) / voxel).floor() as i64,
            ((p[2] as f64 - origin[2]) / voxel).floor() as i64,
        )
    };

    let mut slot_of_cell: CellMap<u32> = CellMap::default();
    slot_of_cell.reserve(points.len() / 8 + 16);
    let mut sums: Vec<[f64; 4]> = Vec::with_capacity(points.len() / 8 + 16);
    let mut voxel_of_input = Vec::with_capacity(points.len());
    let mut last: Option<(u64, u32)> = None;
    for p in points {
        let cell = cell_of(p);
        let slot = match last {
            Some((c, s)) if c == cell => s,
            _ => *slot_of_cell.entry(cell).or_insert_with(|| {
                sums.push([0.0; 4]);
                (sums.len() - 1) as u32
            }),
        };
        last = Some((cell, slot));
        let acc = &mut sums[slot as usize];
        acc[0] += p[0] as f64;
        acc[1] += p[1] as f64;
        acc[2] += p[2] as f64;
        acc[3] += 1.0;
        voxel_of_input.push(slot);
    }
    let points = sums
        .iter()
        .map(|s| [(s[0] / s[3]) as f32, (s[1] / s[3]) as f32, (s[2] / s[3]) as f32])
        .collect();
    Ok(VoxelDown { points, voxel_of_input })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_per_voxel_and_maps_inputs() {
        let pts = [[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.3, 0.0, 0.0], [0.01, 0.01, 0.0]];
        let d = voxel_down_sample(&pts, 0.1).unwrap();
        assert_eq!(d.points.len(), 2);
        assert_eq!(d.voxel_of_input, vec![0, 0, 1, 0]);
        assert!((d.points[0][0] - 0.01).abs() < 1e-7);
        assert!((d.points[0][1] - 0.01 / 3.0).abs() < 1e-7);
    }

    #[test]
    fn rejects_bad_voxel_and_nan() {
        assert!(voxel_down_sample(&[[0.0; 3]], 0.0).is_err());
        assert!(voxel_down_sample(&[[0.0; 3]], f64::NAN).is_err());
        assert!(voxel_down_sample(&[[f32::NAN, 0.0, 0.0]], 0.1).is_err());
        assert!(voxel_down_sample(&[[0.0; 3], [1e4, 0.0, 0.0]], 1e-4).is_err());
        assert!(voxel_down_sample(&[], 0.1).unwrap().points.is_empty());
    }
}
