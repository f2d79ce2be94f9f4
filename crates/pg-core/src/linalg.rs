//! Small numeric helpers shared by the stages: f64 accumulation of point
//! moments, a bounded symmetric eigen-solver, plane bases, a fast hasher for
//! integer cell keys, a vectorised bounds-and-finiteness pass, and exact
//! float helpers (`floor` without libm, f32 neighbours, the f32 threshold
//! equivalent to an f64 comparison).

use crate::{PgError, Point3, Result};
use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Points per [`ColumnBlock`].
pub(crate) const COLUMN_BLOCK: usize = 64;

/// The coordinate columns of a block of up to [`COLUMN_BLOCK`] consecutive
/// points, on the stack (in L1): a transpose, so that a loop over the block
/// is a plain loop over columns with a fixed trip count, which vectorises.
/// (A closure per block was not inlined into the SIMD builds.)
pub(crate) struct ColumnBlock {
    pub xs: [f32; COLUMN_BLOCK],
    pub ys: [f32; COLUMN_BLOCK],
    pub zs: [f32; COLUMN_BLOCK],
}

impl ColumnBlock {
    pub(crate) fn new() -> Self {
        Self {
            xs: [0.0; COLUMN_BLOCK],
            ys: [0.0; COLUMN_BLOCK],
            zs: [0.0; COLUMN_BLOCK],
        }
    }

    /// Load `block` (at most [`COLUMN_BLOCK`] points), padding a short one
    /// with copies of `pad`.
    #[inline(always)]
    pub(crate) fn load(&mut self, block: &[Point3], pad: Point3) {
        let cols = self.xs.iter_mut().zip(&mut self.ys).zip(&mut self.zs);
        for (((x, y), z), p) in cols.zip(block) {
            [*x, *y, *z] = *p;
        }
        if block.len() < COLUMN_BLOCK {
            let len = block.len().min(COLUMN_BLOCK);
            self.xs[len..].fill(pad[0]);
            self.ys[len..].fill(pad[1]);
            self.zs[len..].fill(pad[2]);
        }
    }

    /// Load `points[i]` for each `i` of `ix` (at most [`COLUMN_BLOCK`],
    /// each in range), padding a short block with copies of `pad`.
    #[inline(always)]
    pub(crate) fn gather(&mut self, points: &[Point3], ix: &[u32], pad: Point3) {
        #[cfg(target_arch = "x86_64")]
        if let Ok(ix) = <&[u32; COLUMN_BLOCK]>::try_from(ix) {
            // A wide load reads a point and the first coordinate of the next:
            // every index but the last point's may take one (a reduction
            // that vectorises decides).
            let below_last = points.len().saturating_sub(1) as u32;
            if ix.iter().fold(0, |m, &i| m.max(i)) < below_last {
                // SAFETY: every `i` of `ix` is below `points.len() - 1`.
                unsafe { self.gather_wide(points, ix) };
                return;
            }
        }
        self.gather_scalar(points, ix, pad);
    }

    /// A full block gathered four points at a time: one 16-byte load per
    /// point (its x, y, z and the next point's x) and a 4 x 4 transpose,
    /// instead of three loads and three stores per point.
    ///
    /// # Safety
    /// Every index of `ix` must be below `points.len() - 1`.
    #[cfg(target_arch = "x86_64")]
    #[inline(always)]
    unsafe fn gather_wide(&mut self, points: &[Point3], ix: &[u32; COLUMN_BLOCK]) {
        use std::arch::x86_64::*;
        let base = points.as_ptr().cast::<f32>();
        for q in 0..COLUMN_BLOCK / 4 {
            // SAFETY: point `i < len - 1` starts 12 i bytes in, and its 16
            // bytes end at 12 i + 16 <= 12 len - 8, inside the slice; the
            // column stores write floats 4 q .. 4 q + 4 <= COLUMN_BLOCK; SSE
            // is part of the x86-64 baseline.
            unsafe {
                let load = |k: usize| _mm_loadu_ps(base.add(3 * ix[4 * q + k] as usize));
                let (p0, p1, p2, p3) = (load(0), load(1), load(2), load(3));
                let lo01 = _mm_unpacklo_ps(p0, p1); // x0 x1 y0 y1
                let lo23 = _mm_unpacklo_ps(p2, p3); // x2 x3 y2 y3
                let hi01 = _mm_unpackhi_ps(p0, p1); // z0 z1 . .
                let hi23 = _mm_unpackhi_ps(p2, p3); // z2 z3 . .
                _mm_storeu_ps(self.xs.as_mut_ptr().add(4 * q), _mm_movelh_ps(lo01, lo23));
                _mm_storeu_ps(self.ys.as_mut_ptr().add(4 * q), _mm_movehl_ps(lo23, lo01));
                _mm_storeu_ps(self.zs.as_mut_ptr().add(4 * q), _mm_movelh_ps(hi01, hi23));
            }
        }
    }

    /// [`Self::gather`] a point at a time.
    #[inline(always)]
    fn gather_scalar(&mut self, points: &[Point3], ix: &[u32], pad: Point3) {
        let cols = self.xs.iter_mut().zip(&mut self.ys).zip(&mut self.zs);
        for (((x, y), z), &i) in cols.zip(ix) {
            [*x, *y, *z] = points[i as usize];
        }
        if ix.len() < COLUMN_BLOCK {
            let len = ix.len().min(COLUMN_BLOCK);
            self.xs[len..].fill(pad[0]);
            self.ys[len..].fill(pad[1]);
            self.zs[len..].fill(pad[2]);
        }
    }
}

simd_dispatch! {
    /// Centroid and covariance (normalised by N, as Open3D) of a cloud,
    /// accumulated in f64 in one pass: the moments about the first point,
    /// four points to a lane of each sum, in a fixed order (the same bits on
    /// any build). About a point of the cloud, the moments are of the
    /// cloud's own extent, so a cloud far from the origin does not cancel.
    /// `None` for an empty cloud or a non-finite coordinate: it makes a sum
    /// non-finite, while finite f32 coordinates cannot overflow f64 squares.
    pub(crate) fn mean_and_covariance(points: &[Point3]) -> Option<(Vector3<f64>, Matrix3<f64>)> {
        let first = *points.first()?;
        let s = first.map(f64::from);
        // Moments x, y, z, xx, xy, xz, yy, yz, zz, each in four lanes.
        let mut m = [[0f64; 4]; 9];
        let mut cols = ColumnBlock::new();
        for block in points.chunks(COLUMN_BLOCK) {
            // Padding is the first point: 0 about it, adding nothing.
            cols.load(block, first);
            let ColumnBlock { xs, ys, zs } = &cols;
            for j in (0..COLUMN_BLOCK).step_by(4) {
                for k in 0..4 {
                    let x = f64::from(xs[j + k]) - s[0];
                    let y = f64::from(ys[j + k]) - s[1];
                    let z = f64::from(zs[j + k]) - s[2];
                    m[0][k] += x;
                    m[1][k] += y;
                    m[2][k] += z;
                    m[3][k] += x * x;
                    m[4][k] += x * y;
                    m[5][k] += x * z;
                    m[6][k] += y * y;
                    m[7][k] += y * z;
                    m[8][k] += z * z;
                }
            }
        }
        let n = points.len() as f64;
        let t: [f64; 9] = std::array::from_fn(|i| (m[i][0] + m[i][1]) + (m[i][2] + m[i][3]));
        if !t.iter().all(|v| v.is_finite()) {
            return None;
        }
        let mean = Vector3::new(t[0] / n, t[1] / n, t[2] / n);
        let c = |i: usize, a: usize, b: usize| t[i] / n - mean[a] * mean[b];
        let (xy, xz, yz) = (c(4, 0, 1), c(5, 0, 2), c(7, 1, 2));
        #[rustfmt::skip]
        let cov = Matrix3::new(
            c(3, 0, 0), xy, xz,
            xy, c(6, 1, 1), yz,
            xz, yz, c(8, 2, 2),
        );
        Some((Vector3::new(s[0], s[1], s[2]) + mean, cov))
    }
}

/// Axis-aligned bounds `(min, max)` of a cloud, or `None` when it is empty or
/// has a non-finite coordinate (the caller then asks
/// [`crate::check_finite`] for the message). One pass that replaces a
/// separate finiteness check. The flat buffer is read four points (12
/// floats) at a time into 12 independent lanes with branch-free `<` selects,
/// which vectorises (`f32::min` chains over `[f32; 3]` do not). NaN never
/// wins a `<` select, so it is flagged per lane (`c != c`); an infinity
/// shows up in the bounds themselves.
pub(crate) fn bounds(points: &[Point3]) -> Option<(Point3, Point3)> {
    if points.is_empty() {
        return None;
    }
    let flat = points.as_flattened();
    let quads = flat.chunks_exact(12);
    let tail = quads.remainder();
    let mut lo = [f32::INFINITY; 12];
    let mut hi = [f32::NEG_INFINITY; 12];
    let mut nan = [0u32; 12];
    for quad in quads {
        for k in 0..12 {
            let c = quad[k];
            lo[k] = if c < lo[k] { c } else { lo[k] };
            hi[k] = if c > hi[k] { c } else { hi[k] };
            #[allow(clippy::eq_op)] // the NaN test
            let is_nan = c != c;
            nan[k] |= u32::from(is_nan);
        }
    }
    let mut out = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for k in 0..12 {
        out.0[k % 3] = out.0[k % 3].min(lo[k]);
        out.1[k % 3] = out.1[k % 3].max(hi[k]);
    }
    let mut any_nan = nan.iter().any(|&f| f != 0);
    for (k, &c) in tail.iter().enumerate() {
        out.0[k % 3] = out.0[k % 3].min(c);
        out.1[k % 3] = out.1[k % 3].max(c);
        any_nan |= c.is_nan();
    }
    let finite = out.0.iter().chain(&out.1).all(|c| c.is_finite());
    (finite && !any_nan).then_some(out)
}

#[inline]
pub(crate) fn to_f64(p: &Point3) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

/// Eigen-decomposition of a symmetric 3x3 matrix with eigenvalues sorted in
/// descending order; columns of the returned matrix are the eigenvectors.
pub(crate) fn sorted_eigen(
    m: &Matrix3<f64>,
    stage: &'static str,
) -> Result<(Vector3<f64>, Matrix3<f64>)> {
    let scale = m.amax().max(f64::MIN_POSITIVE);
    let eig = SymmetricEigen::try_new(*m, f64::EPSILON * scale, 200)
        .ok_or_else(|| PgError::degenerate(stage, "eigen-decomposition did not converge"))?;
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let values = Vector3::new(
        eig.eigenvalues[order[0]],
        eig.eigenvalues[order[1]],
        eig.eigenvalues[order[2]],
    );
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

/// Multiplicative hasher for integer cell keys: the std SipHash is several
/// times slower for the millions of cell lookups a frame needs, and keys
/// here are not attacker-controlled.
///
/// `finish` folds the high half of a 64x64 -> 128-bit product into the low
/// half. A plain multiply (FxHash) leaves the low bits depending only on the
/// key's low bits, and hashbrown picks buckets from the low bits: with
/// [`pack_cell`] keys (z in the low bits) every cell of a z-slab collided,
/// which made voxel down-sampling of a frame take 35 ms instead of ~1 ms.
#[derive(Default, Clone, Copy, Debug)]
pub(crate) struct CellHasher(u64);

impl std::hash::Hasher for CellHasher {
    #[inline]
    fn finish(&self) -> u64 {
        fold_mul(self.0, 0x9E37_79B9_7F4A_7C15)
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

/// High and low halves of the 128-bit product, xor-ed: every output bit
/// depends on every input bit.
#[inline]
pub(crate) fn fold_mul(a: u64, b: u64) -> u64 {
    let p = a as u128 * b as u128;
    (p as u64) ^ ((p >> 64) as u64)
}

/// `floor(x)` as an integer without a libm call (the x86-64 baseline has no
/// SSE4.1 `roundsd`, so `f64::floor` is a function call). Exact for
/// |x| < 2^52; saturates beyond (like `as i64`), NaN gives 0.
#[inline]
pub(crate) fn floor_i64(x: f64) -> i64 {
    let t = x as i64; // truncates toward zero, saturating
    t.saturating_sub(i64::from((t as f64) > x))
}

/// The next f32 up (finite input), without `f32::next_up` (Rust 1.86).
pub(crate) fn next_up(x: f32) -> f32 {
    match x.to_bits() {
        0x8000_0000 | 0 => f32::from_bits(1), // -0, +0 -> smallest positive
        b if x > 0.0 => f32::from_bits(b + 1),
        b => f32::from_bits(b - 1),
    }
}

/// The next f32 down (finite input).
pub(crate) fn next_down(x: f32) -> f32 {
    -next_up(-x)
}

/// The smallest f32 `v` with `f64::from(v) >= x`, so that `z >= x` (f64) is
/// `z >= v` (f32) for every f32 `z`; +inf for +inf.
pub(crate) fn f32_at_least(x: f64) -> f32 {
    if x.is_infinite() || x.is_nan() {
        return x as f32;
    }
    let mut v = x as f32;
    if v.is_infinite() {
        return v;
    }
    while f64::from(v) < x {
        v = next_up(v);
    }
    while f64::from(next_down(v)) >= x {
        v = next_down(v);
    }
    v
}

pub(crate) type CellMap<V> =
    std::collections::HashMap<u64, V, std::hash::BuildHasherDefault<CellHasher>>;

/// Pack three signed cell coordinates into one key (21 bits each, biased).
#[inline]
pub(crate) fn pack_cell(ix: i64, iy: i64, iz: i64) -> u64 {
    const BIAS: i64 = 1 << 20;
    const MASK: u64 = (1 << 21) - 1;
    (((ix + BIAS) as u64 & MASK) << 42)
        | (((iy + BIAS) as u64 & MASK) << 21)
        | ((iz + BIAS) as u64 & MASK)
}

/// Largest |cell coordinate| that [`pack_cell`] represents without wrapping.
pub(crate) const MAX_CELL: i64 = (1 << 20) - 2;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gather_is_the_points_in_list_order() {
        // Full blocks (the wide loads), with and without the last point (the
        // one a wide load must not take), a short block, and clouds of one
        // and two points.
        let mut rng = crate::TestRng(5);
        for n in [1usize, 2, 65, 300] {
            let points: Vec<Point3> = (0..n)
                .map(|_| [rng.f32() - 0.5, rng.f32(), rng.f32() * 3.0])
                .collect();
            let mut lists: Vec<Vec<u32>> = vec![
                (0..COLUMN_BLOCK)
                    .map(|_| (rng.next_u64() % n as u64) as u32)
                    .collect(),
                (0..COLUMN_BLOCK as u32)
                    .map(|k| (n as u32 - 1).saturating_sub(k))
                    .collect(),
                vec![(n - 1) as u32; 7],
            ];
            if n >= 2 {
                // Every index below the last point's: the wide path.
                lists.push(
                    (0..COLUMN_BLOCK)
                        .map(|k| ((k * 37) % (n - 1)) as u32)
                        .collect(),
                );
            }
            for ix in &lists {
                let mut block = ColumnBlock::new();
                block.gather(&points, ix, [9.0, 8.0, 7.0]);
                for (k, &i) in ix.iter().enumerate() {
                    let got = [block.xs[k], block.ys[k], block.zs[k]];
                    assert_eq!(got, points[i as usize], "n {n}, lane {k}");
                }
                for k in ix.len()..COLUMN_BLOCK {
                    assert_eq!([block.xs[k], block.ys[k], block.zs[k]], [9.0, 8.0, 7.0]);
                }
            }
        }
    }

    #[test]
    fn floor_matches_std() {
        for x in [
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.0,
            -1.0,
            2.999_999,
            -2.000_001,
            1e15 + 0.5,
            -1e15 - 0.5,
            4.5e15,
        ] {
            assert_eq!(floor_i64(x), x.floor() as i64, "{x}");
        }
        assert_eq!(floor_i64(-1e30), i64::MIN);
        assert_eq!(floor_i64(1e30), i64::MAX);
        assert_eq!(floor_i64(f64::NAN), 0);
    }

    #[test]
    fn bounds_and_non_finite_anywhere() {
        let mut pts: Vec<Point3> = (0..13)
            .map(|i| [i as f32, -(i as f32), 0.5 * i as f32])
            .collect();
        assert_eq!(bounds(&pts), Some(([0.0, -12.0, 0.0], [12.0, 0.0, 6.0])));
        assert_eq!(bounds(&[]), None);
        for i in [0, 5, 12] {
            for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
                let keep = pts[i];
                pts[i][i % 3] = bad;
                assert_eq!(bounds(&pts), None, "point {i} = {bad}");
                pts[i] = keep;
            }
        }
    }

    #[test]
    fn f32_thresholds_match_f64_comparisons() {
        for x in [
            0.0,
            0.45,
            1.0,
            1.0 + 1e-12,
            1e-40,
            -0.3,
            3.4e38,
            1e39,
            f64::INFINITY,
        ] {
            let v = f32_at_least(x);
            assert!(f64::from(v) >= x, "{x}");
            assert!(
                f64::from(next_down(v)) < x || v == f32::NEG_INFINITY,
                "{x}: {v} not the smallest"
            );
        }
        assert_eq!(next_up(0.0), f32::from_bits(1));
        assert_eq!(next_up(-1.0), -1.0 + f32::EPSILON / 2.0);
        assert_eq!(next_down(1.0), 1.0 - f32::EPSILON / 2.0);
    }

    #[test]
    fn cell_hash_spreads_low_bits() {
        // Regression: keys differing only in x/y (high bits) all hashed to the
        // same low bits, i.e. one hashbrown probe chain per z slab.
        use std::hash::{BuildHasher, BuildHasherDefault};
        let b = BuildHasherDefault::<CellHasher>::default();
        let low: std::collections::HashSet<u64> = (0..64)
            .flat_map(|x| (0..64).map(move |y| pack_cell(x, y, 7)))
            .map(|k| b.hash_one(k) & 0xfff)
            .collect();
        assert!(
            low.len() > 2000,
            "{} distinct low-12-bit hashes of 4096 keys",
            low.len()
        );
    }
}
