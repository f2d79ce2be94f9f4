//! Small numeric helpers shared by the stages: f64 accumulation of point
//! moments, a bounded symmetric eigen-solver, plane bases and a fast hasher
//! for integer cell keys.

use crate::{PgError, Point3, Result};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Centroid and covariance (normalised by N, as Open3D) accumulated in f64.
pub(crate) fn mean_and_covariance<I>(points: I) -> Option<(Vector3<f64>, Matrix3<f64>, usize)>
where
    I: Iterator<Item = Point3> + Clone,
{
    // Two passes (mean, then centred moments) keep the covariance accurate
    // for clouds far from the origin, where the one-pass formula cancels.
    let mut sum = Vector3::zeros();
    let mut n = 0usize;
    for p in points.clone() {
        sum += to_f64(&p);
        n += 1;
    }
    if n == 0 {
        return None;
    }
    let mean = sum / n as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = to_f64(&p) - mean;
        cov += d * d.transpose();
    }
    Some((mean, cov / n as f64, n))
}

#[inline]
pub(crate) fn to_f64(p: &Point3) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Eigen-decomposition of a symmetric 3x3 matrix with eigenvalues sorted in
/// descending order; columns of the returned matrix are the eigenvectors.
pub(crate) fn sorted_eigen(m: &Matrix3<f64>, stage: &'static str) -> Result<(Vector3<f64>, Matrix3<f64>)> {
    let scale = m.amax().max(f64::MIN_POSITIVE);
    let eig = SymmetricEigen::try_new(*m, f64::EPSILON * scale, 200)
        .ok_or_else(|| PgError::degenerate(stage, "eigen-decomposition did not converge"))?;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let values = Vector3::new(eig.eigenvalues[order[0]], eig.eigenvalues[order[1]], eig.eigenvalues[order[2]]);
    let vectors = Matrix3::from_columns(&[
        eig.eigenvectors.column(order[0]).into_owned(),
        eig.eigenvectors.column(order[1]).into_owned(),
        eig.eigenvectors.column(order[2]).into_owned(),
    ]);
    Ok((values, vectors))
}

/// Flip `v` so its largest-magnitude component is positive (first index wins
/// ties): a sign convention that does not depend on the solver.
pub(crate) fn canonical_sign(v: Vector3<f64>) -> Vector3<f64> {
    let mut k = 0;
    for i in 1..3 {
        if v[i].abs() > v[k].abs() + 1e-12 {
            k = i;
        }
    }
    if v[k] < 0.0 {
        -v
    } else {
        v
    }
}

/// A right-handed orthonormal basis (u, v) of the plane with normal `n`, so
/// that (u, v, n) is right-handed. Deterministic: u is built from the world
/// axis least aligned with n.
pub(crate) fn plane_basis(n: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if n.x.abs() <= n.y.abs() && n.x.abs() <= n.z.abs() {
        Vector3::x()
    } else if n.y.abs() <= n.z.abs() {
        Vector3::y()
    } else {
        Vector3::z()
    };
    let u = a.cross(n).normalize();
    let v = n.cross(&u);
    (u, v)
}

/// FxHash-style multiplicative hasher for integer keys: the std SipHash is
/// several times slower for the millions of cell lookups a frame needs, and
/// keys here are not attacker-controlled.
#[derive(Default, Clone, Copy, Debug)]
pub(crate) struct CellHasher(u64);

impl std::hash::Hasher for CellHasher {
    #[inline]
    fn finish(&self) -> u64 {
        self.0
    }
    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.write_u64(b as u64);
        }
    }
    #[inline]
    fn write_u64(&mut self, x: u64) {
        self.0 = (self.0.rotate_left(5) ^ x).wrapping_mul(0x51_7c_c1_b7_27_22_0a_95);
    }
}

pub(crate) type CellMap<V> = std::collections::HashMap<u64, V, std::hash::BuildHasherDefault<CellHasher>>;

/// Pack three signed cell coordinates into one key (21 bits each, biased).
#[inline]
pub(crate) fn pack_cell(ix: i64, iy: i64, iz: i64) -> u64 {
    const BIAS: i64 = 1 << 20;
    const MASK: u64 = (1 << 21) - 1;
    (((ix + BIAS) as u64 & MASK) << 42) | (((iy + BIAS) as u64 & MASK) << 21) | ((iz + BIAS) as u64 & MASK)
}

/// Largest |cell coordinate| that [`pack_cell`] represents without wrapping.
pub(crate) const MAX_CELL: i64 = (1 << 20) - 2;
