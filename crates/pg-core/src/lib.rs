//! # pg-core: the PointGrasp geometry core
//!
//! Pure Rust, no Python: every function takes plain slices (`&[[f32; 3]]`
//! points, flat images) and returns owned results or a [`PgError`]. Points
//! are stored as `f32` and every sum (centroids, covariances, plane fits) is
//! accumulated in `f64`. Frames follow the RealSense/Open3D camera convention:
//! metres, x right, y down, z forward.
//!
//! Every randomised algorithm takes an explicit seed and produces the same
//! result whatever the size of the rayon pool it runs in.
//!
//! Parallelism is the caller's choice: a function runs its parallel loops on
//! the rayon pool it is called in (`pool.install(...)`), and sequentially on
//! the calling thread when called outside any pool — so a single-threaded
//! caller pays no thread hand-off (tens of microseconds per call in a VM).
//!
//! Stages, in pipeline order:
//! - [`depth`]: depth image + pinhole intrinsics -> points and their pixels.
//! - [`voxel`]: voxel-grid down-sampling (centroid per voxel), of a cloud or
//!   straight from a depth image.
//! - [`plane`]: seeded RANSAC support-plane segmentation with a prior normal.
//! - [`hull`]: 2-D convex hull of plane inliers in the plane's own basis.
//! - [`prism`]: polygonal-prism crop (PCL `ExtractPolygonalPrismData`).
//! - [`cluster`]: DBSCAN and Euclidean clustering on a hashed grid.
//! - [`recover`]: each coarse cluster's full-resolution pixels and points.
//! - [`outlier`]: statistical outlier removal (Open3D semantics).
//! - [`pca`]: principal axes, PCA boxes and plane-aligned minimum-area boxes.
//! - [`fit`], [`grasp`]: primitive fits and the simple-geometry grasp of one object.

#[macro_use]
mod simd;

pub mod cluster;
pub mod depth;
pub mod error;
pub mod fit;
pub mod grasp;
pub mod grid;
pub mod hull;
pub mod kdtree;
pub mod outlier;
pub mod pca;
pub mod plane;
pub mod prism;
pub mod recover;
pub mod render;
pub mod sampling;
pub mod select;
pub mod voxel;

mod linalg;

pub use error::{PgError, Result};

/// Minimum items per parallel task for an indexed parallel iterator: `min`
/// inside a rayon pool; outside one, `usize::MAX`, so the iterator never
/// splits and runs inline on the calling thread (see the crate doc).
pub(crate) fn par_min_len(min: usize) -> usize {
    if rayon::current_thread_index().is_some() {
        min.max(1)
    } else {
        usize::MAX
    }
}

/// A 3-D point in metres, camera frame unless a name says otherwise.
pub type Point3 = [f32; 3];

/// Reinterpret a flat `[x0, y0, z0, x1, ...]` buffer as points without copying.
///
/// # Errors
/// [`PgError::Shape`] when the length is not a multiple of three.
pub fn as_points<'a>(flat: &'a [f32], arg: &'static str) -> Result<&'a [Point3]> {
    if flat.len() % 3 != 0 {
        return Err(PgError::shape(arg, "a length divisible by 3", flat.len()));
    }
    // SAFETY: `[f32; 3]` has the size of three `f32` and the alignment of one,
    // so `3n` contiguous `f32` are `n` points at the same address; the borrow
    // keeps `flat`'s lifetime. (`<[T]>::as_chunks` does this safely from Rust 1.88.)
    Ok(unsafe { std::slice::from_raw_parts(flat.as_ptr().cast::<Point3>(), flat.len() / 3) })
}

simd_dispatch! {
    /// Whether any value is NaN or infinite: an OR of "exponent all ones"
    /// over every value (the SIMD build's reduction is 8 lanes wide).
    fn any_non_finite(values: &[f32]) -> bool {
        const EXP: u32 = 0x7f80_0000;
        values
            .iter()
            .fold(0u32, |acc, c| acc | u32::from(c.to_bits() & EXP == EXP))
            != 0
    }
}

/// Check that every coordinate is finite; NaN or inf would poison every
/// downstream sum, so the public entry points reject them up front.
///
/// # Errors
/// [`PgError::InvalidArgument`] naming `arg` and the first bad point.
pub fn check_finite(points: &[Point3], arg: &'static str) -> Result<()> {
    // Only a bad cloud pays for the search below.
    if !any_non_finite(points.as_flattened()) {
        return Ok(());
    }
    match points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
        None => Ok(()),
        Some(i) => Err(PgError::invalid(
            arg,
            format!("point {i} has a non-finite coordinate {:?}", points[i]),
        )),
    }
}

/// The error for a cloud that a pass over it found non-finite (a stage that
/// tests finiteness inside its own pass, instead of a pass of its own): that
/// of [`check_finite`], which names the first bad point.
pub(crate) fn non_finite_error(points: &[Point3], arg: &'static str) -> PgError {
    check_finite(points, arg)
        .err()
        .unwrap_or_else(|| PgError::invalid(arg, "non-finite coordinate"))
}

/// Most RANSAC hypotheses one fit may draw ([`plane::segment_plane`],
/// [`fit`]): a million takes a few seconds on a large cloud; past that a
/// request is a hang, not a fit (the confidence stop needs 7 · 10^5 draws
/// for a 1 % plane at 99.9 %, and a few thousand for any real table).
pub const MAX_RANSAC_ITERATIONS: usize = 1_000_000;

/// Check a RANSAC iteration budget: 1 to [`MAX_RANSAC_ITERATIONS`].
///
/// # Errors
/// [`PgError::InvalidArgument`] naming `arg`.
pub fn check_iterations(iterations: usize, arg: &'static str) -> Result<()> {
    if iterations == 0 || iterations > MAX_RANSAC_ITERATIONS {
        return Err(PgError::invalid(
            arg,
            format!("must be in 1..={MAX_RANSAC_ITERATIONS}, got {iterations}"),
        ));
    }
    Ok(())
}

/// Check cluster labels, one per point: -1 (noise) or a cluster index
/// below the point count (a clustering of `n` points has at most `n`
/// clusters); returns the number of clusters the labels name (largest + 1).
///
/// # Errors
/// [`PgError::InvalidArgument`] naming the first bad label.
pub fn check_labels(labels: &[i32], n_points: usize) -> Result<usize> {
    let mut count = 0usize;
    for &label in labels {
        if label < -1 || label as i64 >= n_points as i64 {
            return Err(PgError::invalid(
                "labels",
                format!(
                    "must be -1 (noise) or a cluster index below the point count {n_points}, got {label}"
                ),
            ));
        }
        count = count.max((label + 1) as usize);
    }
    Ok(count)
}

/// Check that a scalar parameter is finite and strictly positive.
///
/// # Errors
/// [`PgError::InvalidArgument`] naming `arg`.
pub fn check_positive(value: f64, arg: &'static str) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(PgError::invalid(
            arg,
            format!("must be finite and > 0, got {value}"),
        ))
    }
}

/// Test clouds: `n` points uniform in `[0, scale)^3` from a seeded LCG.
#[cfg(test)]
pub(crate) fn test_cloud(n: usize, seed: u64, scale: f32) -> Vec<Point3> {
    let mut rng = TestRng(seed);
    (0..n)
        .map(|_| std::array::from_fn(|_| rng.f32() * scale))
        .collect()
}

/// The tests' seeded generator: a 64-bit LCG (Knuth's MMIX constants),
/// cheap and the same on every platform.
#[cfg(test)]
pub(crate) struct TestRng(pub(crate) u64);

#[cfg(test)]
impl TestRng {
    /// The next state.
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        self.0
    }

    /// Uniform in [0, 1), from the top 53 bits.
    pub(crate) fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Uniform in [0, 1), from the top 24 bits.
    pub(crate) fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
}
