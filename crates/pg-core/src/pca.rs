//! Principal component analysis and oriented bounding boxes.
//!
//! - [`pca`]: centroid, covariance eigenvalues (descending) and a
//!   right-handed eigenvector frame with a deterministic sign convention:
//!   axes 0 and 1 have their largest-magnitude component positive, and
//!   axis 2 = axis 0 x axis 1. (Open3D's `get_oriented_bounding_box` axes can
//!   flip between calls; these never do.)
//! - [`pca_box`]: the box spanned by the points along the PCA axes of ALL
//!   the points. Open3D's `get_oriented_bounding_box` instead takes the PCA
//!   of the vertices of the points' 3-D convex hull (then spans all points
//!   along those axes). The two agree exactly when the hull's vertices have
//!   the same principal axes as the whole cloud: a symmetric solid sampled
//!   evenly (a full cuboid grid, whose hull vertices are its 8 corners; a
//!   uniformly filled box). On an ordinary depth-camera view (a box seen on
//!   three faces, 1 mm noise) the axes differ by a few degrees and the
//!   extents by up to about 1 cm. PCA of all points is kept on purpose: it
//!   weighs every observed point, so a few silhouette outliers, which are
//!   hull vertices, do not turn the box, and it needs no 3-D hull.
//! - [`plane_aligned_box`]: the box standing on a given plane: its footprint
//!   is the minimum-area rectangle of the points' projections (rotating
//!   calipers over the 2-D convex hull, Freeman & Shapira 1975 / Toussaint
//!   1983), its height runs from the plane to the highest point. "Up" is
//!   toward the camera: a plane whose normal faces away from the camera
//!   centre (the origin; `d < 0`) is flipped first, as PCL's
//!   `ExtractPolygonalPrismData` flips it toward its viewpoint, so both
//!   signs of a plane (Open3D's `segment_plane` returns either) give the
//!   same box. A plane through the origin (`d == 0`) keeps its sign.
//!
//! - [`trimmed_plane_aligned_box`]: the same box with its footprint sides
//!   set from trimmed quantiles of the points along its axes, so a few
//!   flying pixels at a silhouette do not widen it.
//!
//! - [`cluster_boxes`]: one of these boxes per cluster of a labelled cloud
//!   (DBSCAN's output), in one call: the clusters are gathered by a counting
//!   sort, so the batch costs O(N) on top of the boxes.
//!
//! Complexity: O(N) for PCA and the PCA box; O(N log N) for the
//! plane-aligned box (hull), plus O(H) calipers; O(N) more for the trim
//! (quickselect).

use crate::hull::{convex_hull_columns, plane_frame, PlaneFrame};
use crate::linalg::{
    canonical_sign, mean_and_covariance, sorted_eigen, to_f64, ColumnBlock, COLUMN_BLOCK,
};
use crate::{PgError, Point3, Result};
use nalgebra::{Matrix3, Vector3};

/// Principal axes of a cloud.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pca {
    pub centroid: [f64; 3],
    /// Covariance eigenvalues (population, /N), descending.
    pub eigenvalues: [f64; 3],
    /// `axes[k]` is the unit eigenvector of `eigenvalues[k]`.
    pub axes: [[f64; 3]; 3],
}

/// An oriented box: `rotation` columns are the box axes (world from box),
/// `extent` the full side lengths along them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedBox {
    pub center: [f64; 3],
    pub extent: [f64; 3],
    pub rotation: [[f64; 3]; 3],
}

impl OrientedBox {
    /// Axis `k` as a vector.
    pub fn axis(&self, k: usize) -> Vector3<f64> {
        Vector3::new(
            self.rotation[0][k],
            self.rotation[1][k],
            self.rotation[2][k],
        )
    }
}

fn v3(v: &Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

fn rows_from_columns(c: [Vector3<f64>; 3]) -> [[f64; 3]; 3] {
    let m = Matrix3::from_columns(&c);
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

/// PCA of `points` (see the module doc).
///
/// # Errors
/// [`PgError::TooFewPoints`] for an empty cloud, [`PgError::Degenerate`] when
/// all points coincide (no axis is defined), non-finite points.
pub fn pca(points: &[Point3]) -> Result<Pca> {
    if points.is_empty() {
        return Err(PgError::too_few("pca", 0, 1));
    }
    let Some((mean, cov)) = mean_and_covariance(points) else {
        return Err(crate::non_finite_error(points, "points"));
    };
    if cov.trace() <= 0.0 {
        return Err(PgError::degenerate("pca", "all points are identical"));
    }
    let (vals, vecs) = sorted_eigen(&cov, "pca")?;
    let a0 = canonical_sign(vecs.column(0).into_owned().normalize());
    let a1 = vecs.column(1).into_owned();
    // Re-orthogonalise against a0 so the frame is exactly orthonormal.
    let a1 = canonical_sign((a1 - a0 * a0.dot(&a1)).normalize());
    let a2 = a0.cross(&a1);
    Ok(Pca {
        centroid: v3(&mean),
        eigenvalues: [vals[0].max(0.0), vals[1].max(0.0), vals[2].max(0.0)],
        axes: [v3(&a0), v3(&a1), v3(&a2)],
    })
}

/// The box along the PCA axes that contains every point.
///
/// # Errors
/// As [`pca`].
pub fn pca_box(points: &[Point3]) -> Result<OrientedBox> {
    let p = pca(points)?;
    let axes = p.axes.map(|a| Vector3::new(a[0], a[1], a[2]));
    let c = Vector3::new(p.centroid[0], p.centroid[1], p.centroid[2]);
    let (lo, hi) = extents_along(points, p.centroid, p.axes);
    let mid = c
        + (0..3)
            .map(|k| axes[k] * (lo[k] + hi[k]) * 0.5)
            .fold(Vector3::zeros(), |a, b| a + b);
    Ok(OrientedBox {
        center: v3(&mid),
        extent: [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]],
        rotation: rows_from_columns(axes),
    })
}

simd_dispatch! {
    /// The smallest and largest coordinate of `points` (non-empty) along
    /// each of `axes` (unit), about `centre`: four points to a lane of each
    /// bound, on coordinate columns, so the loop vectorises.
    fn extents_along(points: &[Point3], centre: [f64; 3], axes: [[f64; 3]; 3]) -> ([f64; 3], [f64; 3]) {
        let mut lo = [[f64::INFINITY; 4]; 3];
        let mut hi = [[f64::NEG_INFINITY; 4]; 3];
        // Padding repeats a point of the cloud: no bound moves.
        let pad = points.first().copied().unwrap_or_default();
        let mut cols = ColumnBlock::new();
        for block in points.chunks(COLUMN_BLOCK) {
            cols.load(block, pad);
            let ColumnBlock { xs, ys, zs } = &cols;
            for j in (0..COLUMN_BLOCK).step_by(4) {
                for l in 0..4 {
                    let d = [
                        f64::from(xs[j + l]) - centre[0],
                        f64::from(ys[j + l]) - centre[1],
                        f64::from(zs[j + l]) - centre[2],
                    ];
                    for k in 0..3 {
                        let t = d[0] * axes[k][0] + d[1] * axes[k][1] + d[2] * axes[k][2];
                        lo[k][l] = if t < lo[k][l] { t } else { lo[k][l] };
                        hi[k][l] = if t > hi[k][l] { t } else { hi[k][l] };
                    }
                }
            }
        }
        (
            lo.map(|l| l.iter().copied().fold(f64::INFINITY, f64::min)),
            hi.map(|h| h.iter().copied().fold(f64::NEG_INFINITY, f64::max)),
        )
    }
}

simd_dispatch! {
    /// The footprint of `points` on `frame`'s plane as two columns (the
    /// coordinates of [`PlaneFrame::to_2d`], bit for bit), the largest height
    /// above the plane (at least 0), and whether every value was finite (a
    /// non-finite coordinate makes one of them non-finite; `x * 0` is then
    /// NaN, not 0). On coordinate columns, so the loop vectorises.
    fn project_footprint(points: &[Point3], frame: &PlaneFrame) -> (Vec<f64>, Vec<f64>, f64, bool) {
        let padded = points.len().next_multiple_of(COLUMN_BLOCK);
        let (mut u, mut v) = (vec![0f64; padded], vec![0f64; padded]);
        let (o, fu, fv, n, d) = (frame.origin, frame.u, frame.v, frame.n, frame.d);
        let mut top = [0f64; 4];
        let mut zero = [0f64; 4];
        let pad = points.first().copied().unwrap_or_default();
        let mut cols = ColumnBlock::new();
        for (block_no, block) in points.chunks(COLUMN_BLOCK).enumerate() {
            cols.load(block, pad);
            let ColumnBlock { xs, ys, zs } = &cols;
            let at = block_no * COLUMN_BLOCK;
            let (us, vs) = (&mut u[at..at + COLUMN_BLOCK], &mut v[at..at + COLUMN_BLOCK]);
            for j in (0..COLUMN_BLOCK).step_by(4) {
                for l in 0..4 {
                    let p = [f64::from(xs[j + l]), f64::from(ys[j + l]), f64::from(zs[j + l])];
                    let q = [p[0] - o.x, p[1] - o.y, p[2] - o.z];
                    let a = q[0] * fu.x + q[1] * fu.y + q[2] * fu.z;
                    let b = q[0] * fv.x + q[1] * fv.y + q[2] * fv.z;
                    let h = n.x * p[0] + n.y * p[1] + n.z * p[2] + d;
                    (us[j + l], vs[j + l]) = (a, b);
                    top[l] = if h > top[l] { h } else { top[l] };
                    zero[l] += a * 0.0 + b * 0.0 + h * 0.0;
                }
            }
        }
        u.truncate(points.len());
        v.truncate(points.len());
        let top = top.iter().copied().fold(0.0, f64::max);
        (u, v, top, zero.iter().all(|&z| z == 0.0))
    }
}

/// Minimum-area enclosing rectangle of a convex CCW polygon: (angle of the
/// first side, its length, the other side's length, centre).
pub fn min_area_rectangle(hull: &[[f64; 2]]) -> ([f64; 2], f64, f64, [f64; 2]) {
    let n = hull.len();
    let mut best = (f64::INFINITY, [1.0, 0.0], 0.0, 0.0, [0.0, 0.0]);
    // Rotating calipers: the optimal rectangle has a side collinear with a
    // hull edge, so trying each edge direction is exact. O(H^2) projections
    // would do; the monotone "caliper" pointers make it O(H).
    let (mut i_max_u, mut i_max_v, mut i_min_u) = (0usize, 0usize, 0usize);
    for e in 0..n {
        let (a, b) = (hull[e], hull[(e + 1) % n]);
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        if len == 0.0 {
            continue;
        }
        let u = [(b[0] - a[0]) / len, (b[1] - a[1]) / len];
        let v = [-u[1], u[0]];
        let dot = |p: [f64; 2], d: [f64; 2]| (p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1];
        if e == 0 {
            for k in 0..n {
                if dot(hull[k], u) > dot(hull[i_max_u], u) {
                    i_max_u = k;
                }
                if dot(hull[k], v) > dot(hull[i_max_v], v) {
                    i_max_v = k;
                }
                if dot(hull[k], u) < dot(hull[i_min_u], u) {
                    i_min_u = k;
                }
            }
        } else {
            while dot(hull[(i_max_u + 1) % n], u) > dot(hull[i_max_u], u) {
                i_max_u = (i_max_u + 1) % n;
            }
            while dot(hull[(i_max_v + 1) % n], v) > dot(hull[i_max_v], v) {
                i_max_v = (i_max_v + 1) % n;
            }
            while dot(hull[(i_min_u + 1) % n], u) < dot(hull[i_min_u], u) {
                i_min_u = (i_min_u + 1) % n;
            }
        }
        let (u_lo, u_hi) = (dot(hull[i_min_u], u), dot(hull[i_max_u], u));
        let v_hi = dot(hull[i_max_v], v); // v_lo = 0: the edge itself
        let area = (u_hi - u_lo) * v_hi;
        if area < best.0 {
            let (cu, cv) = ((u_lo + u_hi) * 0.5, v_hi * 0.5);
            let centre = [a[0] + u[0] * cu + v[0] * cv, a[1] + u[1] * cu + v[1] * cv];
            best = (area, u, u_hi - u_lo, v_hi, centre);
        }
    }
    (best.1, best.2, best.3, best.4)
}

/// `plane` with its sign chosen so that its normal faces the camera centre,
/// the origin (`d > 0`): negated when `d < 0`, kept when `d >= 0` (a plane
/// through the origin has no camera side). NaN stays NaN (for
/// [`plane_frame`] to reject).
pub fn plane_toward_camera(plane: &[f64; 4]) -> [f64; 4] {
    if plane[3] < 0.0 {
        // `0 - c`, not `-c`: a zero component stays +0, so the flipped
        // plane's frame is the camera-facing plane's, bit for bit.
        plane.map(|c| 0.0 - c)
    } else {
        *plane
    }
}

/// The box standing on `plane` that encloses `points` (see the module doc).
/// Axes: 0 = the footprint's long side, 1 = its short side, 2 = the plane
/// normal toward the camera centre (the origin: `plane` is first turned by
/// [`plane_toward_camera`], so either sign gives the same box); heights below
/// the plane are clamped to it.
///
/// # Errors
/// [`PgError::TooFewPoints`] / [`PgError::Degenerate`] when the footprint
/// has fewer than three non-collinear projected points; bad plane.
pub fn plane_aligned_box(points: &[Point3], plane: &[f64; 4]) -> Result<OrientedBox> {
    let frame = plane_frame(&plane_toward_camera(plane))?;
    let (u, v, top, finite) = project_footprint(points, &frame);
    if !finite {
        return Err(crate::non_finite_error(points, "points"));
    }
    let hull_idx = convex_hull_columns(&u, &v)?;
    let hull: Vec<[f64; 2]> = hull_idx.iter().map(|&i| [u[i], v[i]]).collect();
    let (u, mut len_u, mut len_v, centre) = min_area_rectangle(&hull);
    let mut dir_u = [u[0], u[1]];
    if len_v > len_u {
        std::mem::swap(&mut len_u, &mut len_v);
        dir_u = [-u[1], u[0]];
    }
    let ax0 = canonical_sign(frame.u * dir_u[0] + frame.v * dir_u[1]);
    let ax2 = frame.n;
    let ax1 = ax2.cross(&ax0);
    let c = frame.to_3d(centre, top * 0.5);
    Ok(OrientedBox {
        center: v3(&c),
        extent: [len_u, len_v, top],
        rotation: rows_from_columns([ax0, ax1, ax2]),
    })
}

/// `q`-quantile of `v` with numpy's default (linear) interpolation:
/// position `q (n - 1)` between the two order statistics around it.
/// Reorders `v`. `v` must be non-empty and NaN-free.
pub(crate) fn quantile_linear(v: &mut [f64], q: f64) -> f64 {
    let pos = q * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let frac = pos - lo as f64;
    let (_, &mut a, rest) = v.select_nth_unstable_by(lo, f64::total_cmp);
    if frac == 0.0 || rest.is_empty() {
        return a;
    }
    let b = rest.iter().copied().fold(f64::INFINITY, f64::min);
    a + frac * (b - a)
}

/// The footprint trim of [`trimmed_plane_aligned_box`] must be in `[0, 0.25]`.
fn check_trim(trim: f64) -> Result<()> {
    if (0.0..=0.25).contains(&trim) {
        Ok(())
    } else {
        Err(PgError::invalid(
            "trim",
            format!("must be in [0, 0.25], got {trim}"),
        ))
    }
}

/// [`plane_aligned_box`] with a footprint robust to stray points: along each
/// footprint axis the side is `(hi - lo) / (1 - 2 trim)` for the `trim` and
/// `1 - trim` quantiles `lo`, `hi` of the points (unbiased for a uniformly
/// covered face), capped by the hull's side, and the box is re-centred
/// between them. The axes and the height are the untrimmed box's. `trim = 0`
/// gives exactly [`plane_aligned_box`].
///
/// # Errors
/// As [`plane_aligned_box`]; `trim` outside `[0, 0.25]`.
pub fn trimmed_plane_aligned_box(
    points: &[Point3],
    plane: &[f64; 4],
    trim: f64,
) -> Result<OrientedBox> {
    check_trim(trim)?;
    let mut b = plane_aligned_box(points, plane)?;
    if trim == 0.0 {
        return Ok(b);
    }
    let c = Vector3::from(b.center);
    let mut mid = [0.0f64; 2];
    let mut along = vec![0.0f64; points.len()];
    for (k, mid_k) in mid.iter_mut().enumerate() {
        let axis = b.axis(k);
        for (a, p) in along.iter_mut().zip(points) {
            *a = (to_f64(p) - c).dot(&axis);
        }
        let lo = quantile_linear(&mut along, trim);
        let hi = quantile_linear(&mut along, 1.0 - trim);
        b.extent[k] = ((hi - lo) / (1.0 - 2.0 * trim)).min(b.extent[k]);
        *mid_k = 0.5 * (lo + hi);
    }
    b.center = v3(&(c + b.axis(0) * mid[0] + b.axis(1) * mid[1]));
    Ok(b)
}

/// The points of each cluster `0..=max(labels)` of a labelled cloud, label
/// by label: cluster `k` is `points[offsets[k]..offsets[k + 1]]`, in input
/// order. Noise (-1) is left out. O(N): a counting sort.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Clusters {
    pub points: Vec<Point3>,
    pub offsets: Vec<usize>,
}

impl Clusters {
    /// Group `points` by `labels` (one per point; -1 is noise).
    ///
    /// # Errors
    /// [`PgError::Shape`] when the lengths differ; [`PgError::InvalidArgument`]
    /// for a label below -1 or not below the number of points (cluster labels
    /// are `0..K` with `K <= N`, so such a label is garbage, not a cluster).
    pub fn gather(points: &[Point3], labels: &[i32]) -> Result<Self> {
        if labels.len() != points.len() {
            return Err(PgError::shape(
                "labels",
                format!("{} labels (one per point)", points.len()),
                labels.len(),
            ));
        }
        let count = crate::check_labels(labels, points.len())?;
        // Runs of equal labels, each counted and copied at once: a cloud in
        // image order crosses an object once per image row, in runs of
        // tens of points, and a count per point was a chain of
        // read-modify-writes of the same counter.
        let runs = || {
            let mut at = 0;
            std::iter::from_fn(move || {
                let label = *labels.get(at)?;
                let len = labels[at..].iter().take_while(|&&l| l == label).count();
                at += len;
                Some((label, at - len..at))
            })
            .filter(|&(label, _)| label >= 0)
        };
        // offsets[k + 1] counts label k, then the prefix sum turns counts
        // into starts, and filling advances each start to its end.
        let mut offsets = vec![0usize; count + 1];
        for (label, run) in runs() {
            offsets[label as usize + 1] += run.len();
        }
        for k in 1..=count {
            offsets[k] += offsets[k - 1];
        }
        let mut next = offsets[..count].to_vec();
        let mut grouped = vec![[0f32; 3]; offsets[count]];
        for (label, run) in runs() {
            let at = &mut next[label as usize];
            grouped[*at..*at + run.len()].copy_from_slice(&points[run.clone()]);
            *at += run.len();
        }
        Ok(Self {
            points: grouped,
            offsets,
        })
    }

    /// The number of clusters, `max(labels) + 1` (0 for none).
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Cluster `k`'s points.
    pub fn cluster(&self, k: usize) -> &[Point3] {
        &self.points[self.offsets[k]..self.offsets[k + 1]]
    }
}

/// Which box [`cluster_boxes`] fits to each cluster.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoxFit {
    /// [`pca_box`].
    Pca,
    /// [`trimmed_plane_aligned_box`] on `plane` with `trim`.
    PlaneAligned { plane: [f64; 4], trim: f64 },
}

/// One box per cluster `0..=max(labels)` of `points` (noise, -1, ignored):
/// element `k` is cluster `k`'s box, or the error its own call would give
/// (an empty label, a degenerate footprint), so one bad cluster does not
/// hide the others' boxes.
///
/// # Errors
/// As [`Clusters::gather`]; a bad `plane` or `trim` (checked once, before
/// any cluster).
pub fn cluster_boxes(
    points: &[Point3],
    labels: &[i32],
    fit: BoxFit,
) -> Result<Vec<Result<OrientedBox>>> {
    if let BoxFit::PlaneAligned { plane, trim } = fit {
        plane_frame(&plane)?;
        check_trim(trim)?;
    }
    crate::check_finite(points, "points")?;
    let clusters = Clusters::gather(points, labels)?;
    Ok((0..clusters.len())
        .map(|k| {
            let pts = clusters.cluster(k);
            match fit {
                BoxFit::Pca => pca_box(pts),
                BoxFit::PlaneAligned { plane, trim } => {
                    trimmed_plane_aligned_box(pts, &plane, trim)
                }
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The run-wise gather groups exactly as a point-by-point one: each
    /// cluster's points in input order, noise left out, on labels with
    /// runs of every length (and empty labels).
    #[test]
    fn gather_groups_like_a_point_by_point_pass() {
        let mut rng = crate::TestRng(5);
        for trial in 0..50 {
            let n = 1 + (rng.next_u64() % 400) as usize;
            let k = 1 + (rng.next_u64() % 6) as i32;
            let mut labels = Vec::with_capacity(n);
            while labels.len() < n {
                let label = (rng.next_u64() % (k as u64 + 1)) as i32 - 1;
                let run = 1 + (rng.next_u64() % 12) as usize;
                labels.extend(std::iter::repeat_n(label, run.min(n - labels.len())));
            }
            let points: Vec<Point3> = (0..n).map(|i| [i as f32, trial as f32, 0.0]).collect();
            let got = Clusters::gather(&points, &labels).unwrap();
            let top = labels.iter().copied().max().unwrap_or(-1);
            assert_eq!(got.len(), (top + 1) as usize);
            for c in 0..got.len() {
                let want: Vec<Point3> = (0..n)
                    .filter(|&i| labels[i] == c as i32)
                    .map(|i| points[i])
                    .collect();
                assert_eq!(got.cluster(c), &want[..], "trial {trial}, cluster {c}");
            }
        }
    }

    #[test]
    fn quantiles_match_numpy_linear() {
        // numpy.quantile([3, 1, 4, 1, 5], [0, 0.1, 0.5, 0.9, 1]) = [1, 1, 3, 4.6, 5]
        for (q, want) in [(0.0, 1.0), (0.1, 1.0), (0.5, 3.0), (0.9, 4.6), (1.0, 5.0)] {
            let mut v = [3.0, 1.0, 4.0, 1.0, 5.0];
            assert!((quantile_linear(&mut v, q) - want).abs() < 1e-12, "{q}");
        }
    }

    #[test]
    fn trim_ignores_a_stray_point() {
        let mut pts = rotated_box_cloud();
        let plane = [0.0, 0.0, -1.0, 1.0];
        let clean = trimmed_plane_aligned_box(&pts, &plane, 0.0).unwrap();
        assert_eq!(clean, plane_aligned_box(&pts, &plane).unwrap());
        // A flying pixel 3 cm beyond the middle of a long side (the cloud is
        // 20 x 10 cm, yawed by 0.6 rad).
        let (c, s) = (0.6f64.cos(), 0.6f64.sin());
        pts.push([(-s * 0.08) as f32, (c * 0.08) as f32, 0.99]);
        let wide = plane_aligned_box(&pts, &plane).unwrap();
        let trimmed = trimmed_plane_aligned_box(&pts, &plane, 0.01).unwrap();
        assert!((wide.extent[1] - 0.13).abs() < 1e-3, "{:?}", wide.extent);
        assert!(
            (trimmed.extent[0] - 0.2).abs() < 0.005,
            "{:?}",
            trimmed.extent
        );
        assert!(
            (trimmed.extent[1] - 0.1).abs() < 0.005,
            "{:?}",
            trimmed.extent
        );
        assert!(trimmed_plane_aligned_box(&pts, &plane, 0.3).is_err());
        assert!(trimmed_plane_aligned_box(&pts, &plane, f64::NAN).is_err());
    }

    #[test]
    fn cluster_boxes_equal_the_per_cluster_boxes() {
        let a = rotated_box_cloud();
        let b: Vec<Point3> = a.iter().map(|p| [p[0] + 0.5, p[1], p[2]]).collect();
        // Interleaved, with noise between, and label 2 missing its points.
        let (mut pts, mut labels) = (Vec::new(), Vec::new());
        for (p, q) in a.iter().zip(&b) {
            pts.extend([*q, *p, [9.0, 9.0, 9.0]]);
            labels.extend([1, 0, -1]);
        }
        pts.push([0.0; 3]);
        labels.push(3);
        let plane = [0.0, 0.0, -1.0, 1.0];
        let fits = [BoxFit::Pca, BoxFit::PlaneAligned { plane, trim: 0.02 }];
        for fit in fits {
            let boxes = cluster_boxes(&pts, &labels, fit).unwrap();
            assert_eq!(boxes.len(), 4);
            let want = |c: &[Point3]| match fit {
                BoxFit::Pca => pca_box(c),
                BoxFit::PlaneAligned { plane, trim } => trimmed_plane_aligned_box(c, &plane, trim),
            };
            assert_eq!(boxes[0], want(&a));
            assert_eq!(boxes[1], want(&b));
            assert!(boxes[2].is_err() && boxes[3].is_err(), "{:?}", &boxes[2..]);
        }
    }

    #[test]
    fn cluster_boxes_reject_bad_labels_and_arguments() {
        let pts = rotated_box_cloud();
        let n = pts.len();
        let plane = [0.0, 0.0, -1.0, 1.0];
        let ok = vec![0; n];
        assert!(cluster_boxes(&pts, &ok[1..], BoxFit::Pca).is_err());
        for bad in [-2, n as i32, i32::MAX] {
            let mut labels = ok.clone();
            labels[n / 2] = bad;
            let err = cluster_boxes(&pts, &labels, BoxFit::Pca).unwrap_err();
            assert!(err.to_string().contains("labels"), "{err}");
        }
        let fit = |plane, trim| BoxFit::PlaneAligned { plane, trim };
        assert!(cluster_boxes(&pts, &ok, fit([0.0; 4], 0.0)).is_err());
        assert!(cluster_boxes(&pts, &ok, fit(plane, 0.3)).is_err());
        let mut nan = pts.clone();
        nan[3][1] = f32::NAN;
        assert!(cluster_boxes(&nan, &ok, BoxFit::Pca).is_err());
        // No clusters at all: all noise, or no points.
        assert!(cluster_boxes(&pts, &vec![-1; n], BoxFit::Pca)
            .unwrap()
            .is_empty());
        assert!(cluster_boxes(&[], &[], BoxFit::Pca).unwrap().is_empty());
    }

    fn rotated_box_cloud() -> Vec<Point3> {
        let (c, s) = (0.6f64.cos(), 0.6f64.sin());
        let mut pts = Vec::new();
        for i in 0..=20 {
            for j in 0..=10 {
                for k in 0..=4 {
                    let (x, y, z) = (
                        i as f64 * 0.01 - 0.1,
                        j as f64 * 0.01 - 0.05,
                        k as f64 * 0.01,
                    );
                    pts.push([
                        (c * x - s * y) as f32,
                        (s * x + c * y) as f32,
                        (1.0 - z) as f32,
                    ]);
                }
            }
        }
        pts
    }

    #[test]
    fn pca_frame_is_right_handed_and_sorted() {
        let p = pca(&rotated_box_cloud()).unwrap();
        assert!(p.eigenvalues[0] >= p.eigenvalues[1] && p.eigenvalues[1] >= p.eigenvalues[2]);
        let a: Vec<Vector3<f64>> = p
            .axes
            .iter()
            .map(|a| Vector3::new(a[0], a[1], a[2]))
            .collect();
        assert!((a[0].cross(&a[1]) - a[2]).norm() < 1e-12);
        assert!((a[0].dot(&a[1])).abs() < 1e-12);
        assert!(pca(&[[1.0; 3]; 4]).is_err());
    }

    /// Either sign of a plane gives the same box, standing on the camera's
    /// side (the sign PCL's viewpoint flip picks); a plane through the origin
    /// keeps its sign.
    #[test]
    fn plane_aligned_box_stands_toward_the_camera_whichever_the_sign() {
        let pts = rotated_box_cloud();
        let toward = [0.0, 0.0, -1.0, 1.0];
        let away = [0.0, 0.0, 1.0, -1.0];
        let want = plane_aligned_box(&pts, &toward).unwrap();
        assert!((want.extent[2] - 0.04).abs() < 1e-5, "{:?}", want.extent);
        assert_eq!(plane_aligned_box(&pts, &away).unwrap(), want);
        assert_eq!(trimmed_plane_aligned_box(&pts, &away, 0.05).unwrap(), {
            trimmed_plane_aligned_box(&pts, &toward, 0.05).unwrap()
        });
        // Scaled (not unit) normals too.
        let scaled = [0.0, 0.0, 3.0, -3.0];
        assert_eq!(plane_aligned_box(&pts, &scaled).unwrap(), want);
        assert_eq!(plane_toward_camera(&away), toward);
        assert_eq!(plane_toward_camera(&toward), toward);
        // Through the origin: as given, both ways.
        let through = [1.0, 0.0, 0.0, 0.0];
        assert_eq!(plane_toward_camera(&through), through);
        let minus = [-1.0, 0.0, 0.0, 0.0];
        assert_eq!(plane_toward_camera(&minus), minus);
        let shifted: Vec<Point3> = pts.iter().map(|p| [p[0] + 0.5, p[1], p[2]]).collect();
        let plus_box = plane_aligned_box(&shifted, &through).unwrap();
        let minus_box = plane_aligned_box(&shifted, &minus).unwrap();
        assert!(plus_box.extent[2] > 0.3 && minus_box.extent[2] == 0.0);
        // The batch follows.
        let labels = vec![0; pts.len()];
        let fit = BoxFit::PlaneAligned {
            plane: away,
            trim: 0.0,
        };
        assert_eq!(cluster_boxes(&pts, &labels, fit).unwrap()[0], Ok(want));
    }

    #[test]
    fn boxes_recover_extents() {
        let pts = rotated_box_cloud();
        let b = pca_box(&pts).unwrap();
        assert!(
            (b.extent[0] - 0.2).abs() < 1e-5
                && (b.extent[1] - 0.1).abs() < 1e-5
                && (b.extent[2] - 0.04).abs() < 1e-5
        );
        let pb = plane_aligned_box(&pts, &[0.0, 0.0, -1.0, 1.0]).unwrap();
        assert!((pb.extent[0] - 0.2).abs() < 1e-5, "{:?}", pb.extent);
        assert!((pb.extent[1] - 0.1).abs() < 1e-5);
        assert!((pb.extent[2] - 0.04).abs() < 1e-5);
        assert!((pb.center[2] - 0.98).abs() < 1e-5);
    }
}
