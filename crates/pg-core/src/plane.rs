//! Seeded, deterministic RANSAC plane segmentation (Fischler & Bolles 1981)
//! for the support surface.
//!
//! Hypotheses are planes through three distinct random points drawn from a
//! PCG stream seeded by the caller. They are scored in batches of a fixed
//! schedule (4, 8, then 16 hypotheses): inside a batch hypotheses are counted
//! in parallel, and the batch winner is chosen serially (most inliers, then
//! lowest summed squared residual, then lowest hypothesis index). After each
//! batch the number of iterations still needed for the requested confidence,
//! `log(1-p) / log(1-w^3)` with `w` the best inlier ratio so far, is
//! recomputed, and the next batch is cut to it; batches never depend on the
//! pool size, so the same seed gives the same plane on any number of threads
//! (unlike Open3D's `segment_plane`, whose early stop races). A hypothesis
//! stops counting as soon as it can no longer reach the best count of the
//! earlier batches (it could not win), which makes the many bad hypotheses
//! cheap; the bound only uses earlier batches, so it is deterministic too.
//! On a large cloud hypotheses are scored on a fixed subsample (every k-th
//! point, 8192 to 16383 of them; [`SCORE_SAMPLE`]), which ranks them and
//! sizes the early stop as well as every point would, at a fraction of the
//! cost (a scored hypothesis is O(1) in N).
//!
//! The winner is refined twice: the least-squares plane (smallest PCA axis)
//! of its inliers, then of the refined plane's inliers, both counted in the
//! subsample when scored on one (thousands of inliers fix the plane as well
//! as all of them would, and a full pass with moments cost as much as the
//! whole search); then the inliers of the final plane are counted on every
//! point. Each pass collects the inliers and their moments (f64) at once.
//! The refit is kept
//! even if it has fewer inliers than the hypothesis, as in Open3D: a
//! hypothesis tilted by a few tenths of a degree can catch a few more noisy
//! far-range points than the better least-squares plane. With a prior
//! normal (gravity from the IMU), hypotheses and the refit whose normal is
//! more than `max_angle` from it (either sign) are rejected, so a wall or a
//! large box top is not taken for the table. The normal is oriented toward
//! the viewpoint (the camera centre by default): `n . viewpoint + d > 0`.
//! Residuals are evaluated in f32 (a relative error of 1e-7, far below any
//! threshold), in lanes of partial sums with a fixed order; scoring and the
//! inlier passes have AVX2 kernels (chosen at run time) that do the same
//! arithmetic in the same order as the scalar loops, so the results are
//! identical on any x86-64 (tested).
//!
//! Complexity: O(I min(N, 16383)) for I hypotheses scored (a handful with
//! early stop on a table-dominated frame; bad ones stop after a fraction),
//! O(min(N, 16383)) per refit, O(N) for the final inliers.

use crate::linalg::{sorted_eigen, to_f64};
use crate::{PgError, Point3, Result};
use nalgebra::Vector3;
use rand_core::{RngCore, SeedableRng};
use rand_pcg::Pcg64;
use rayon::prelude::*;

/// Hypotheses scored per batch between early-stop checks: `BATCHES[k]` for
/// the k-th batch, the last entry thereafter. Fixed, so the early stop sees
/// the same history on any number of threads; small at first because a
/// table-dominated frame needs only a few hypotheses.
const BATCHES: [usize; 3] = [4, 8, 16];
const REFITS: usize = 2;
/// Hypotheses are scored on every `k`-th point, `k = n / SCORE_SAMPLE`
/// (all points below `2 SCORE_SAMPLE`), so a score costs the same on any
/// cloud: at 8192 points or more the inlier ratio is known to within a
/// fraction of a percent, enough to rank hypotheses and to size the early
/// stop, and the refits then work on every point.
const SCORE_SAMPLE: usize = 8192;
/// Points scored between checks of a hypothesis against the bound.
const SCORE_CHUNK: usize = 2048;

/// RANSAC parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlaneOptions {
    /// Inlier band half-width, metres.
    pub distance_threshold: f64,
    /// Upper bound on hypotheses scored.
    pub max_iterations: usize,
    /// Early-stop confidence in (0, 1]; 1 disables the early stop.
    pub confidence: f64,
    pub seed: u64,
    /// Expected normal direction (any length, either sign), e.g. gravity.
    pub prior_normal: Option<[f64; 3]>,
    /// Maximum angle between the plane normal and `prior_normal`, radians.
    pub max_angle_rad: f64,
    /// The normal is flipped to face this point.
    pub viewpoint: [f64; 3],
}

impl Default for PlaneOptions {
    fn default() -> Self {
        Self {
            distance_threshold: 0.01,
            max_iterations: 1000,
            confidence: 0.999,
            seed: 0,
            prior_normal: None,
            max_angle_rad: 20f64.to_radians(),
            viewpoint: [0.0; 3],
        }
    }
}

/// A fitted plane `n . p + d = 0` (unit `n`) and its inliers (ascending).
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    pub plane: [f64; 4],
    pub inliers: Vec<u32>,
    /// Hypotheses scored before stopping.
    pub iterations: usize,
}

impl PlaneFit {
    pub fn normal(&self) -> Vector3<f64> {
        Vector3::new(self.plane[0], self.plane[1], self.plane[2])
    }
}

#[derive(Clone, Copy)]
struct Score {
    count: usize,
    sse: f64,
}

/// A plane's residual in f32: `(nx x + ny y + nz z) + d`, always in this
/// order, so the scalar and AVX2 kernels round alike.
#[derive(Clone, Copy)]
struct PlaneF32 {
    n: [f32; 3],
    d: f32,
    thr: f32,
}

impl PlaneF32 {
    fn new(n: &Vector3<f64>, d: f64, thr: f64) -> Self {
        Self {
            n: [n.x as f32, n.y as f32, n.z as f32],
            d: d as f32,
            thr: thr as f32,
        }
    }

    #[inline]
    fn residual(&self, p: &Point3) -> f32 {
        self.n[0] * p[0] + self.n[1] * p[1] + self.n[2] * p[2] + self.d
    }
}

/// Whether the AVX2 kernels can run here (a cached feature check).
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Inlier count and summed squared residual of plane `(n, d)`, or `None` as
/// soon as the count can no longer reach `must_reach` (it could not win).
///
/// Chunks of [`SCORE_CHUNK`] points; inside a chunk, eight lanes of partial
/// sums (lane `k` takes the points `8 j + k` after the chunk's remainder,
/// which goes to lane 0 first), so the summation order is fixed and the
/// AVX2 and scalar kernels give the same bits.
fn score(
    points: &[Point3],
    n: &Vector3<f64>,
    d: f64,
    thr: f64,
    must_reach: usize,
) -> Option<Score> {
    let plane = PlaneF32::new(n, d, thr);
    let avx2 = has_avx2();
    let mut total = Score { count: 0, sse: 0.0 };
    let mut remaining = points.len();
    for chunk in points.chunks(SCORE_CHUNK) {
        let mut count = [0u32; 8];
        let mut sse = [0f32; 8];
        let lanes = chunk.chunks_exact(8);
        for p in lanes.remainder() {
            let r = plane.residual(p);
            let inside = r.abs() < plane.thr;
            count[0] += u32::from(inside);
            sse[0] += if inside { r * r } else { 0.0 };
        }
        let octets = &chunk[..chunk.len() / 8 * 8];
        if avx2 {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 (checked above).
            unsafe {
                avx2::score_octets(octets, &plane, &mut count, &mut sse);
            }
        } else {
            score_octets(octets, &plane, &mut count, &mut sse);
        }
        total.count += count.iter().map(|&c| c as usize).sum::<usize>();
        total.sse += sse.iter().map(|&e| f64::from(e)).sum::<f64>();
        remaining -= chunk.len();
        if total.count + remaining < must_reach {
            return None;
        }
    }
    Some(total)
}

/// Inliers of plane `(n, d)` (ascending) and their first and second moments
/// about `shift` (a point near them, so the f64 sums do not cancel).
struct InlierPass {
    inliers: Vec<u32>,
    shift: Vector3<f64>,
    sum: Vector3<f64>,
    /// xx, xy, xz, yy, yz, zz
    sum_sq: [f64; 6],
}

/// Moment sums in four lanes (lane `k` sums the points `4 j + k`), in the
/// order x, y, z, xx, xy, xz, yy, yz, zz.
type MomentLanes = [[f64; 4]; 9];

/// Slots past the inliers that the AVX2 kernel's 4-wide index stores may
/// overhang.
const INLIER_STORE_SPARE: usize = 4;

/// Inliers of plane `(n, d)` and, unless `moments` is false (the last pass
/// only needs the inliers), their moments about `shift`.
///
/// Four points at a time, branch-free: the inlier test makes a mask, the
/// masked (zeroed) coordinates go into four lanes of each sum, and the
/// mask's bits give the inlier indices.
fn inlier_pass(
    points: &[Point3],
    n: &Vector3<f64>,
    d: f64,
    thr: f64,
    shift: Vector3<f64>,
    moments: bool,
) -> Result<InlierPass> {
    let plane = PlaneF32::new(n, d, thr);
    let shift3 = [shift.x, shift.y, shift.z];
    // With the AVX2 kernel's spare slots, so that its `reserve` does not
    // reallocate (copying the whole empty capacity); fallible, so a cloud
    // too large for memory is an error, not an abort.
    let mut inliers = PgError::try_vec(points.len() + INLIER_STORE_SPARE, "the plane inliers")?;
    let mut lanes: MomentLanes = [[0.0; 4]; 9];
    let quads = &points[..points.len() / 4 * 4];
    if has_avx2() {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the CPU has AVX2 (checked above).
        unsafe {
            avx2::inlier_quads(quads, &plane, shift3, moments, &mut inliers, &mut lanes);
        }
    } else {
        inlier_quads(quads, &plane, shift3, moments, &mut inliers, &mut lanes);
    }
    for (k, p) in points[quads.len()..].iter().enumerate() {
        if plane.residual(p).abs() < plane.thr {
            inliers.push((quads.len() + k) as u32);
            if moments {
                add_moments(&mut lanes, 0, p, shift3);
            }
        }
    }
    let total = |l: &[f64; 4]| l.iter().sum::<f64>();
    let sums: [f64; 9] = std::array::from_fn(|m| if moments { total(&lanes[m]) } else { 0.0 });
    Ok(InlierPass {
        inliers,
        shift,
        sum: Vector3::new(sums[0], sums[1], sums[2]),
        sum_sq: [sums[3], sums[4], sums[5], sums[6], sums[7], sums[8]],
    })
}

/// The scalar kernel of [`score`]: lanes `k` of `count` / `sse` take points
/// `8 j + k` of `octets` (a multiple of 8 points).
fn score_octets(octets: &[Point3], plane: &PlaneF32, count: &mut [u32; 8], sse: &mut [f32; 8]) {
    for lane in octets.chunks_exact(8) {
        for (k, p) in lane.iter().enumerate() {
            let r = plane.residual(p);
            let inside = r.abs() < plane.thr;
            count[k] += u32::from(inside);
            sse[k] += if inside { r * r } else { 0.0 };
        }
    }
}

/// The scalar kernel of [`inlier_pass`] over `quads` (a multiple of 4 points).
fn inlier_quads(
    quads: &[Point3],
    plane: &PlaneF32,
    shift: [f64; 3],
    moments: bool,
    inliers: &mut Vec<u32>,
    lanes: &mut MomentLanes,
) {
    for (q, quad) in quads.chunks_exact(4).enumerate() {
        let mut mask = 0u32;
        for (k, p) in quad.iter().enumerate() {
            let hit = plane.residual(p).abs() < plane.thr;
            mask |= u32::from(hit) << k;
            if moments && hit {
                add_moments(lanes, k, p, shift);
            }
        }
        crate::simd::push_bits(inliers, (q * 4) as u32, u64::from(mask));
    }
}

/// Add point `p` (about `shift`) to lane `k` of the moment sums.
#[inline]
fn add_moments(lanes: &mut MomentLanes, k: usize, p: &Point3, shift: [f64; 3]) {
    let x = f64::from(p[0]) - shift[0];
    let y = f64::from(p[1]) - shift[1];
    let z = f64::from(p[2]) - shift[2];
    for (lane, v) in lanes
        .iter_mut()
        .zip([x, y, z, x * x, x * y, x * z, y * y, y * z, z * z])
    {
        lane[k] += v;
    }
}

/// AVX2 kernels of [`score`] and [`inlier_pass`]: the same arithmetic in the
/// same order as their scalar loops (no FMA), so the results are identical.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{MomentLanes, PlaneF32, INLIER_STORE_SPARE};
    use crate::Point3;
    use std::arch::x86_64::*;

    /// Row `m`: the positions of the set bits of the 4-bit mask `m`, lowest
    /// first (the rest is padding).
    const PACK: [[i32; 4]; 16] = {
        let mut table = [[0i32; 4]; 16];
        let mut m = 0;
        while m < 16 {
            let (mut bit, mut k) = (0, 0);
            while bit < 4 {
                if m & (1 << bit) != 0 {
                    table[m][k] = bit;
                    k += 1;
                }
                bit += 1;
            }
            m += 1;
        }
        table
    };

    /// `_mm_shuffle_ps` immediate: lanes `i0, i1` of the first operand,
    /// then `i2, i3` of the second.
    const fn pick(i0: i32, i1: i32, i2: i32, i3: i32) -> i32 {
        i0 | i1 << 2 | i2 << 4 | i3 << 6
    }

    /// The x, y and z of four points as f32 lanes: three loads of the 12
    /// packed floats and seven shuffles (not 12 scalar loads and inserts).
    #[inline]
    #[target_feature(enable = "avx2")]
    fn columns4(q: &[Point3]) -> [__m128; 3] {
        // Callers pass exact chunks of four (a predicted branch, no panic).
        let Ok(q) = <&[Point3; 4]>::try_from(q) else {
            return [_mm_setzero_ps(); 3];
        };
        let f = q.as_ptr().cast::<f32>();
        // SAFETY: four points are 12 contiguous f32 (`[f32; 3]` has no
        // padding); unaligned loads are allowed.
        let (a, b, c) = unsafe {
            (
                _mm_loadu_ps(f),
                _mm_loadu_ps(f.add(4)),
                _mm_loadu_ps(f.add(8)),
            )
        };
        // a = x0 y0 z0 x1, b = y1 z1 x2 y2, c = z2 x3 y3 z3.
        let b2c1 = _mm_shuffle_ps::<{ pick(2, 2, 1, 1) }>(b, c); // x2 x2 x3 x3
        let x = _mm_shuffle_ps::<{ pick(0, 3, 0, 2) }>(a, b2c1);
        let a1b0 = _mm_shuffle_ps::<{ pick(1, 1, 0, 0) }>(a, b); // y0 y0 y1 y1
        let b3c2 = _mm_shuffle_ps::<{ pick(3, 3, 2, 2) }>(b, c); // y2 y2 y3 y3
        let y = _mm_shuffle_ps::<{ pick(0, 2, 0, 2) }>(a1b0, b3c2);
        let a2b1 = _mm_shuffle_ps::<{ pick(2, 2, 1, 1) }>(a, b); // z0 z0 z1 z1
        let z = _mm_shuffle_ps::<{ pick(0, 2, 0, 3) }>(a2b1, c);
        [x, y, z]
    }

    #[inline]
    #[target_feature(enable = "avx2")]
    fn abs_residual4(plane: &PlaneF32, c: [__m128; 3]) -> (__m128, __m128) {
        let r = _mm_add_ps(
            _mm_add_ps(
                _mm_add_ps(
                    _mm_mul_ps(_mm_set1_ps(plane.n[0]), c[0]),
                    _mm_mul_ps(_mm_set1_ps(plane.n[1]), c[1]),
                ),
                _mm_mul_ps(_mm_set1_ps(plane.n[2]), c[2]),
            ),
            _mm_set1_ps(plane.d),
        );
        (r, _mm_andnot_ps(_mm_set1_ps(-0.0), r))
    }

    /// Lanes `k` of `count` / `sse` take points `8 j + k` of `octets`
    /// (a multiple of 8 points).
    #[target_feature(enable = "avx2")]
    pub(super) fn score_octets(
        octets: &[Point3],
        plane: &PlaneF32,
        count: &mut [u32; 8],
        sse: &mut [f32; 8],
    ) {
        let thr = _mm_set1_ps(plane.thr);
        let mut acc_count = [_mm_setzero_si128(); 2];
        // SAFETY: `sse` holds 8 f32; unaligned loads are allowed.
        let mut acc_sse = unsafe { [_mm_loadu_ps(sse.as_ptr()), _mm_loadu_ps(sse[4..].as_ptr())] };
        for octet in octets.chunks_exact(8) {
            for (half, quad) in octet.chunks_exact(4).enumerate() {
                let (r, abs) = abs_residual4(plane, columns4(quad));
                let hit = _mm_cmplt_ps(abs, thr);
                // The mask is -1 per hit: subtracting it counts.
                acc_count[half] = _mm_sub_epi32(acc_count[half], _mm_castps_si128(hit));
                acc_sse[half] = _mm_add_ps(acc_sse[half], _mm_and_ps(_mm_mul_ps(r, r), hit));
            }
        }
        let mut c = [0u32; 8];
        // SAFETY: `c` has room for 8 u32 and unaligned stores are allowed.
        unsafe {
            _mm_storeu_si128(c.as_mut_ptr().cast(), acc_count[0]);
            _mm_storeu_si128(c[4..].as_mut_ptr().cast(), acc_count[1]);
            _mm_storeu_ps(sse.as_mut_ptr(), acc_sse[0]);
            _mm_storeu_ps(sse[4..].as_mut_ptr(), acc_sse[1]);
        }
        for (total, add) in count.iter_mut().zip(c) {
            *total += add;
        }
    }

    /// The inliers of `quads` (a multiple of 4 points) and, with `moments`,
    /// their moments about `shift` in four lanes.
    #[target_feature(enable = "avx2")]
    pub(super) fn inlier_quads(
        quads: &[Point3],
        plane: &PlaneF32,
        shift: [f64; 3],
        moments: bool,
        inliers: &mut Vec<u32>,
        lanes: &mut MomentLanes,
    ) {
        let thr = _mm_set1_ps(plane.thr);
        let shift = shift.map(|s| _mm256_set1_pd(s));
        // SAFETY (all loads and stores below): each lane array holds 4 f64.
        let mut acc: [__m256d; 9] = lanes.map(|l| unsafe { _mm256_loadu_pd(l.as_ptr()) });
        // Inlier indices are written four at a time, packed by a table and
        // advanced by the hit count (no branch per inlier); spare slots take
        // the last store's overhang.
        inliers.reserve(quads.len() + INLIER_STORE_SPARE);
        let out = inliers.spare_capacity_mut().as_mut_ptr().cast::<u32>();
        let mut written = 0usize;
        for (q, quad) in quads.chunks_exact(4).enumerate() {
            let c = columns4(quad);
            let (_, abs) = abs_residual4(plane, c);
            let hit = _mm_cmplt_ps(abs, thr);
            let mask = _mm_movemask_ps(hit) as u32;
            if moments && mask != 0 {
                let wide = _mm256_castsi256_pd(_mm256_cvtepi32_epi64(_mm_castps_si128(hit)));
                let [x, y, z] = [0, 1, 2]
                    .map(|a| _mm256_and_pd(_mm256_sub_pd(_mm256_cvtps_pd(c[a]), shift[a]), wide));
                let terms = [
                    x,
                    y,
                    z,
                    _mm256_mul_pd(x, x),
                    _mm256_mul_pd(x, y),
                    _mm256_mul_pd(x, z),
                    _mm256_mul_pd(y, y),
                    _mm256_mul_pd(y, z),
                    _mm256_mul_pd(z, z),
                ];
                for (a, t) in acc.iter_mut().zip(terms) {
                    *a = _mm256_add_pd(*a, t);
                }
            }
            let packed = _mm_add_epi32(
                _mm_set1_epi32((q * 4) as i32),
                // SAFETY: `mask` < 16 indexes the table; each row is 4 i32.
                unsafe { _mm_loadu_si128(PACK[mask as usize].as_ptr().cast()) },
            );
            // SAFETY: `written + 4 <= quads.len() + INLIER_STORE_SPARE`,
            // within the reserve.
            unsafe { _mm_storeu_si128(out.add(written).cast(), packed) };
            written += mask.count_ones() as usize;
        }
        // SAFETY: the first `written` slots past the old length were stored.
        unsafe { inliers.set_len(inliers.len() + written) };
        for (l, a) in lanes.iter_mut().zip(acc) {
            unsafe { _mm256_storeu_pd(l.as_mut_ptr(), a) };
        }
    }
}

impl InlierPass {
    /// Least-squares plane of the inliers: the normal is the smallest
    /// principal axis, through the centroid. Also returns the centroid.
    fn fit(&self) -> Result<(Vector3<f64>, f64, Vector3<f64>)> {
        let count = self.inliers.len() as f64;
        let m = self.sum / count;
        let s = self.sum_sq.map(|v| v / count);
        let cov = nalgebra::Matrix3::new(
            s[0] - m.x * m.x,
            s[1] - m.x * m.y,
            s[2] - m.x * m.z,
            s[1] - m.x * m.y,
            s[3] - m.y * m.y,
            s[4] - m.y * m.z,
            s[2] - m.x * m.z,
            s[4] - m.y * m.z,
            s[5] - m.z * m.z,
        );
        let (_, vecs) = sorted_eigen(&cov, "plane refit")?;
        let n = vecs.column(2).into_owned().normalize();
        let centroid = self.shift + m;
        Ok((n, -n.dot(&centroid), centroid))
    }
}

/// Every `stride`-th point of a finite cloud, or the error of
/// [`crate::check_finite`]. The check and the picking go a block at a time,
/// so the cloud (larger than L2 on a depth frame) is read from memory once,
/// not once for each.
fn checked_sample(points: &[Point3], stride: usize) -> Result<Vec<Point3>> {
    // A multiple of the stride, so each block's picks start at its first
    // point; about 24 KB, so the block is still in L1 when it is picked.
    let block = stride * (2048 / stride).max(1);
    let mut sample = PgError::try_vec(points.len() / stride + 1, "the plane's scoring sample")?;
    for chunk in points.chunks(block) {
        if crate::any_non_finite(chunk.as_flattened()) {
            return Err(crate::non_finite_error(points, "points"));
        }
        sample.extend(chunk.iter().step_by(stride));
    }
    Ok(sample)
}

fn within_prior(n: &Vector3<f64>, prior: &Option<Vector3<f64>>, cos_max: f64) -> bool {
    prior.as_ref().is_none_or(|g| n.dot(g).abs() >= cos_max)
}

fn draw_index(rng: &mut Pcg64, n: usize) -> usize {
    // Lemire's multiply-shift: unbiased enough for n << 2^64 and deterministic.
    ((rng.next_u64() as u128 * n as u128) >> 64) as usize
}

/// Segment the dominant plane of `points` (see the module doc).
///
/// # Errors
/// [`PgError::TooFewPoints`] under 3 points, [`PgError::InvalidArgument`] for
/// bad options or non-finite points, [`PgError::Degenerate`] when all points
/// are (nearly) collinear or identical, [`PgError::NotFound`] when no
/// hypothesis satisfies the prior.
pub fn segment_plane(points: &[Point3], opts: &PlaneOptions) -> Result<PlaneFit> {
    segment_plane_sampled(points, opts, SCORE_SAMPLE)
}

/// [`segment_plane`], scoring on every `n / score_sample`-th point (tests
/// compare with `usize::MAX`: every point).
fn segment_plane_sampled(
    points: &[Point3],
    opts: &PlaneOptions,
    score_sample: usize,
) -> Result<PlaneFit> {
    crate::check_positive(opts.distance_threshold, "distance_threshold")?;
    crate::check_iterations(opts.max_iterations, "max_iterations")?;
    if !(opts.confidence > 0.0 && opts.confidence <= 1.0) {
        return Err(PgError::invalid(
            "confidence",
            format!("must be in (0, 1], got {}", opts.confidence),
        ));
    }
    if !(opts.max_angle_rad.is_finite() && opts.max_angle_rad >= 0.0) {
        return Err(PgError::invalid(
            "max_angle_rad",
            format!(
                "must be finite and >= 0 (radians), got {}",
                opts.max_angle_rad
            ),
        ));
    }
    if !opts.viewpoint.iter().all(|v| v.is_finite()) {
        return Err(PgError::invalid("viewpoint", "must be finite"));
    }
    let prior = match opts.prior_normal {
        None => None,
        Some(g) => {
            let g = Vector3::new(g[0], g[1], g[2]);
            let norm = g.norm();
            if !(norm.is_finite() && norm > 1e-9) {
                return Err(PgError::invalid(
                    "prior_normal",
                    "must be a finite, non-zero vector",
                ));
            }
            Some(g / norm)
        }
    };
    let cos_max = opts.max_angle_rad.min(std::f64::consts::FRAC_PI_2).cos();
    if points.len() < 3 {
        return Err(PgError::too_few("segment_plane", points.len(), 3));
    }
    let n_pts = points.len();
    let stride = (n_pts / score_sample).max(1);
    let sampled = stride > 1;
    let sample: std::borrow::Cow<'_, [Point3]> = if sampled {
        checked_sample(points, stride)?.into()
    } else {
        crate::check_finite(points, "points")?;
        points.into()
    };
    let mut rng = Pcg64::seed_from_u64(opts.seed);
    let mut best: Option<(Score, Vector3<f64>, f64)> = None;
    let mut needed = opts.max_iterations;
    let mut done = 0usize;
    let mut batches = 0usize;
    let mut any_nondegenerate = false;
    let log_fail = (1.0 - opts.confidence).ln();
    while done < needed.min(opts.max_iterations) {
        let batch =
            BATCHES[batches.min(BATCHES.len() - 1)].min(needed.min(opts.max_iterations) - done);
        batches += 1;
        // Draw serially (the RNG stream fixes the hypotheses), score in parallel.
        let hyps: Vec<Option<(Vector3<f64>, f64)>> = (0..batch)
            .map(|_| {
                let a = draw_index(&mut rng, n_pts);
                let b = draw_index(&mut rng, n_pts);
                let c = draw_index(&mut rng, n_pts);
                let (pa, pb, pc) = (to_f64(&points[a]), to_f64(&points[b]), to_f64(&points[c]));
                let n = (pb - pa).cross(&(pc - pa));
                let len = n.norm();
                let scale = (pb - pa).norm() * (pc - pa).norm();
                (len > 1e-12 * scale.max(1e-30) && len > 0.0).then(|| {
                    let n = n / len;
                    (n, -n.dot(&pa))
                })
            })
            .collect();
        any_nondegenerate |= hyps.iter().any(Option::is_some);
        let must_reach = best.as_ref().map_or(0, |(b, _, _)| b.count);
        let scores: Vec<Option<(Score, Vector3<f64>, f64)>> = hyps
            .par_iter()
            .with_min_len(crate::par_min_len(1))
            .map(|h| {
                let (n, d) = (*h)?;
                if !within_prior(&n, &prior, cos_max) {
                    return None;
                }
                score(&sample, &n, d, opts.distance_threshold, must_reach).map(|s| (s, n, d))
            })
            .collect();
        for (s, n, d) in scores.into_iter().flatten() {
            let better = match &best {
                None => true,
                Some((b, _, _)) => s.count > b.count || (s.count == b.count && s.sse < b.sse),
            };
            if better {
                best = Some((s, n, d));
            }
        }
        done += batch;
        if let Some((b, _, _)) = &best {
            let w = b.count as f64 / sample.len() as f64;
            let p_all = w * w * w;
            if p_all >= 1.0 - 1e-12 {
                needed = done;
            } else if p_all > 0.0 && opts.confidence < 1.0 {
                let k = (log_fail / (1.0 - p_all).ln()).ceil();
                if k.is_finite() && k >= 0.0 {
                    needed = (k as usize).max(1);
                }
            }
        }
    }
    let Some((best_score, mut n, mut d)) = best else {
        return if any_nondegenerate {
            Err(PgError::not_found(
                "segment_plane",
                format!(
                    "no plane within {:.2} degrees (max_angle) of prior_normal",
                    opts.max_angle_rad.to_degrees()
                ),
            ))
        } else {
            Err(PgError::degenerate(
                "segment_plane",
                "all sampled triples are collinear (points identical or on a line)",
            ))
        };
    };
    // On every point, a hypothesis contains its own three points unless the
    // residuals overflowed (coordinates near f32::MAX): no plane, not a plane
    // of nothing. (On a sample it need not; see below.)
    if best_score.count < 3 && !sampled {
        return Err(PgError::not_found(
            "segment_plane",
            format!(
                "best hypothesis has {} inliers (coordinates too large?)",
                best_score.count
            ),
        ));
    }
    // Moments about the point of the plane nearest the first point: close to
    // the inliers along the normal, the direction whose variance matters.
    let p0 = to_f64(&points[0]);
    let shift = p0 - n * (n.dot(&p0) + d);
    let thr = opts.distance_threshold;
    // The first refit starts from the sample's inliers of the hypothesis (its
    // least-squares plane is as good a start as the full cloud's), unless the
    // sample holds fewer than three of them.
    let mut pass = inlier_pass(&sample, &n, d, thr, shift, true)?;
    let mut on_sample = sampled;
    if on_sample && pass.inliers.len() < 3 {
        (pass, on_sample) = (inlier_pass(points, &n, d, thr, shift, true)?, false);
    }
    for refit_no in 0..REFITS {
        if pass.inliers.len() < 3 {
            break;
        }
        // The refit is taken even when it has fewer inliers than the raw
        // hypothesis: a hypothesis tilted by a few tenths of a degree catches
        // a few more points of the noisy far range, but the least-squares
        // plane is the better estimate (as in Open3D, which always refits).
        let (rn, rd, centroid) = pass.fit()?;
        if !within_prior(&rn, &prior, cos_max) {
            break;
        }
        // Refits but the last take their inliers from the sample (when
        // scored on one): its thousands of inliers fix the least-squares
        // plane as well as every point's would, for a seventh of a pass over
        // the cloud. The last refit's inliers are counted on every point.
        let last = refit_no + 1 == REFITS;
        let refit = if on_sample && !last {
            inlier_pass(&sample, &rn, rd, thr, centroid, true)?
        } else {
            inlier_pass(points, &rn, rd, thr, centroid, !last)?
        };
        if refit.inliers.len() < 3 {
            break; // numerically broken refit (overflow); keep what we had
        }
        (n, d, pass, on_sample) = (rn, rd, refit, on_sample && !last);
    }
    if on_sample {
        // No refit was taken: the hypothesis's own inliers, on every point.
        pass = inlier_pass(points, &n, d, thr, shift, false)?;
    }
    if pass.inliers.len() < 3 {
        return Err(PgError::not_found(
            "segment_plane",
            format!(
                "best plane has {} inliers (coordinates too large?)",
                pass.inliers.len()
            ),
        ));
    }
    let inliers = pass.inliers;
    let view = Vector3::new(opts.viewpoint[0], opts.viewpoint[1], opts.viewpoint[2]);
    if n.dot(&view) + d < 0.0 {
        n = -n;
        d = -d;
    }
    Ok(PlaneFit {
        plane: [n.x, n.y, n.z, d],
        inliers,
        iterations: done,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 kernels give exactly the scalar kernels' counts, sums,
    /// inliers and moments (bit for bit), hits and misses mixed.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_kernels_match_scalar() {
        if !has_avx2() {
            return;
        }
        let pts = crate::test_cloud(4000, 9, 0.2);
        let n = Vector3::new(0.3, -0.2, 0.9).normalize();
        for thr in [0.0, 0.01, 0.05, 1.0] {
            let plane = PlaneF32::new(&n, -0.1, thr);
            let (mut c1, mut e1, mut c2, mut e2) = ([1u32; 8], [0.5f32; 8], [1u32; 8], [0.5f32; 8]);
            score_octets(&pts, &plane, &mut c1, &mut e1);
            // SAFETY: AVX2 checked above.
            unsafe { avx2::score_octets(&pts, &plane, &mut c2, &mut e2) };
            assert_eq!(c1, c2);
            assert_eq!(e1.map(f32::to_bits), e2.map(f32::to_bits));
            for moments in [false, true] {
                let shift = [0.1, 0.05, -0.02];
                let (mut i1, mut i2) = (vec![7u32], vec![7u32]);
                let (mut l1, mut l2) = ([[0.25; 4]; 9], [[0.25; 4]; 9]);
                inlier_quads(&pts, &plane, shift, moments, &mut i1, &mut l1);
                // SAFETY: AVX2 checked above.
                unsafe { avx2::inlier_quads(&pts, &plane, shift, moments, &mut i2, &mut l2) };
                assert_eq!(i1, i2);
                assert_eq!(
                    l1.map(|l| l.map(f64::to_bits)),
                    l2.map(|l| l.map(f64::to_bits))
                );
            }
        }
    }

    fn table_with_box() -> Vec<Point3> {
        let mut pts = Vec::new();
        // Table z = 1 (camera looking down +z), 60x60 grid.
        for i in 0..60 {
            for j in 0..60 {
                pts.push([i as f32 * 0.01 - 0.3, j as f32 * 0.01 - 0.3, 1.0]);
            }
        }
        // A box face (smaller plane) 10 cm closer.
        for i in 0..20 {
            for j in 0..20 {
                pts.push([i as f32 * 0.005, j as f32 * 0.005, 0.9]);
            }
        }
        pts
    }

    #[test]
    fn finds_table_and_orients_to_camera() {
        let pts = table_with_box();
        let fit = segment_plane(&pts, &PlaneOptions::default()).unwrap();
        assert_eq!(fit.inliers.len(), 3600);
        assert!((fit.plane[2] + 1.0).abs() < 1e-9, "{:?}", fit.plane);
        assert!((fit.plane[3] - 1.0).abs() < 1e-6);
        assert!(fit.iterations < 1000, "early stop");
    }

    #[test]
    fn prior_selects_the_wall_over_the_table() {
        let mut pts = table_with_box();
        for i in 0..30 {
            for j in 0..30 {
                pts.push([0.35, i as f32 * 0.01 - 0.15, 0.7 + j as f32 * 0.01]);
            }
        }
        let opts = PlaneOptions {
            prior_normal: Some([1.0, 0.0, 0.0]),
            ..Default::default()
        };
        let fit = segment_plane(&pts, &opts).unwrap();
        assert!(fit.plane[0].abs() > 0.999, "{:?}", fit.plane);
        assert_eq!(fit.inliers.len(), 900);
        let tilted = PlaneOptions {
            prior_normal: Some([1.0, 1.0, 0.0]),
            max_angle_rad: 0.01,
            ..Default::default()
        };
        assert!(matches!(
            segment_plane(&table_with_box(), &tilted),
            Err(PgError::NotFound { .. })
        ));
    }

    /// Scoring on a subsample of a large cloud finds the plane that scoring
    /// on every point finds, and its inliers are exactly the points within
    /// the threshold of the returned plane, counted on every point.
    #[test]
    fn scores_on_a_sample_of_a_large_cloud() {
        let mut rng = crate::TestRng(11);
        let mut pts = Vec::new();
        for i in 0..200 {
            for j in 0..150 {
                let (x, y) = (i as f64 * 0.004 - 0.4, j as f64 * 0.004);
                let z = 0.4 + y * 1.25 + 0.002 * (rng.f64() - 0.5);
                pts.push([x as f32, y as f32, z as f32]);
            }
        }
        for _ in 0..6000 {
            // Clutter above the table (objects), a sixth of the cloud.
            let (x, y) = (rng.f64() * 0.3 - 0.15, rng.f64() * 0.3 + 0.1);
            let h = 0.02 + rng.f64() * 0.1;
            pts.push([
                x as f32,
                (y - 0.6 * h) as f32,
                (0.4 + y * 1.25 - 0.8 * h) as f32,
            ]);
        }
        assert!(
            pts.len() / SCORE_SAMPLE >= 4,
            "the sample must be a real subsample"
        );
        for seed in 0..4 {
            let opts = PlaneOptions {
                seed,
                ..Default::default()
            };
            let sampled = segment_plane(&pts, &opts).unwrap();
            let full = segment_plane_sampled(&pts, &opts, usize::MAX).unwrap();
            let angle = sampled
                .normal()
                .dot(&full.normal())
                .min(1.0)
                .acos()
                .to_degrees();
            assert!(angle < 0.01, "seed {seed}: {angle} deg");
            assert!((sampled.plane[3] - full.plane[3]).abs() < 1e-4);
            let plane = PlaneF32::new(&sampled.normal(), sampled.plane[3], opts.distance_threshold);
            let within: Vec<u32> = (0..pts.len() as u32)
                .filter(|&i| plane.residual(&pts[i as usize]).abs() < plane.thr)
                .collect();
            assert_eq!(sampled.inliers, within, "seed {seed}");
            let common = sampled
                .inliers
                .iter()
                .filter(|i| full.inliers.binary_search(i).is_ok());
            let iou =
                common.count() as f64 / (sampled.inliers.len() + full.inliers.len()) as f64 * 2.0;
            assert!(iou > 0.999, "seed {seed}: Dice {iou}");
        }
    }

    /// A hypothesis with fewer than three inliers in the sample (its own
    /// points need not be in it) is refit from every point instead.
    #[test]
    fn sparse_sample_falls_back_to_every_point() {
        let mut rng = crate::TestRng(12);
        // Scattered points: a hypothesis holds its own three and little else.
        let pts: Vec<Point3> = (0..2 * SCORE_SAMPLE + 5)
            .map(|_| std::array::from_fn(|_| rng.f64() as f32))
            .collect();
        for seed in 0..12 {
            let opts = PlaneOptions {
                seed,
                max_iterations: 1,
                distance_threshold: 1e-5,
                ..Default::default()
            };
            let fit = segment_plane(&pts, &opts).unwrap();
            assert!(fit.inliers.len() >= 3, "seed {seed}: {:?}", fit.inliers);
            let plane = PlaneF32::new(&fit.normal(), fit.plane[3], opts.distance_threshold);
            assert!(fit
                .inliers
                .iter()
                .all(|&i| plane.residual(&pts[i as usize]).abs() < plane.thr));
        }
    }

    /// On a cloud large enough to be sampled, the block-wise check still
    /// finds a bad coordinate anywhere, and names its point.
    #[test]
    fn non_finite_points_are_errors_on_a_sampled_cloud() {
        let pts: Vec<Point3> = (0..5 * SCORE_SAMPLE)
            .map(|i| [(i % 200) as f32 * 0.01, (i / 200) as f32 * 0.01, 1.0])
            .collect();
        assert!(segment_plane(&pts, &PlaneOptions::default()).is_ok());
        for at in [0, 1, 2047, 2048, 3 * SCORE_SAMPLE + 1, pts.len() - 1] {
            for bad in [f32::NAN, f32::INFINITY] {
                let mut p = pts.clone();
                p[at][2] = bad;
                match segment_plane(&p, &PlaneOptions::default()) {
                    Err(PgError::InvalidArgument { arg: "points", msg }) => {
                        assert!(msg.contains(&format!("point {at} ")), "{msg}")
                    }
                    other => panic!("{bad} at {at}: {other:?}"),
                }
            }
        }
    }

    #[test]
    fn degenerate_inputs() {
        assert!(matches!(
            segment_plane(&[[0.0; 3]; 2], &PlaneOptions::default()),
            Err(PgError::TooFewPoints { .. })
        ));
        assert!(matches!(
            segment_plane(&[[1.0; 3]; 50], &PlaneOptions::default()),
            Err(PgError::Degenerate { .. })
        ));
        let line: Vec<Point3> = (0..50).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert!(segment_plane(&line, &PlaneOptions::default()).is_err());
        // Regression (fuzzing): degenerate points and 2^63 iterations drew
        // triples forever.
        let endless = PlaneOptions {
            max_iterations: usize::MAX / 2,
            ..PlaneOptions::default()
        };
        assert!(matches!(
            segment_plane(&[[1.0; 3]; 4], &endless),
            Err(PgError::InvalidArgument {
                arg: "max_iterations",
                ..
            })
        ));
    }

    #[test]
    fn refit_recovers_the_plane_through_noise() {
        // Regression: the refit used to be dropped when it had fewer inliers
        // than a slightly tilted hypothesis, leaving planes 0.1-0.6 deg off.
        let mut rng = crate::TestRng(3);
        let mut gauss = || {
            // Open on the left (a + 0.5 ulp): ln(a) stays finite.
            let mut u = || ((rng.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
            let (a, b) = (u(), u());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        // A table z = 0.4 .. 0.9 m away, noise growing with depth like a stereo camera's.
        let mut pts = Vec::new();
        for i in 0..150 {
            for j in 0..100 {
                let (x, y) = (i as f64 * 0.004 - 0.3, j as f64 * 0.004);
                let z = 0.4 + y * 1.25;
                pts.push([x as f32, y as f32, (z + 0.004 * z * z * gauss()) as f32]);
            }
        }
        // Walls of boxes standing on it: dense points just above the table
        // that a slightly tilted hypothesis band picks up.
        let up = Vector3::new(0.0, 1.25, -1.0).normalize();
        for (bx, by) in [(-0.2, 0.1), (0.0, 0.3), (0.2, 0.15)] {
            for i in 0..40 {
                for k in 0..50 {
                    let h = k as f64 * 0.002;
                    let base = Vector3::new(bx + i as f64 * 0.002, by, 0.4 + by * 1.25);
                    let p = base - up * h;
                    pts.push([
                        p.x as f32,
                        p.y as f32,
                        (p.z + 0.004 * p.z * p.z * gauss()) as f32,
                    ]);
                }
            }
        }
        let truth = Vector3::new(0.0, 1.25, -1.0).normalize();
        for seed in 0..6 {
            let fit = segment_plane(
                &pts,
                &PlaneOptions {
                    seed,
                    ..Default::default()
                },
            )
            .unwrap();
            let angle = fit.normal().dot(&truth).abs().min(1.0).acos().to_degrees();
            assert!(angle < 0.05, "seed {seed}: {angle} deg");
        }
    }

    #[test]
    fn overflowing_residuals_are_no_plane() {
        // Regression: residuals overflowed f32 and a plane with zero inliers
        // was returned. Now: a real plane (x + y = 0 holds for three of these
        // points) or NotFound, never an empty fit.
        let pts = [
            [3e38f32, -3e38, 1e38],
            [-3e38, 3e38, 0.0],
            [1.0, 2.0, 3.0],
            [3e38, 3e38, 3e38],
            [0.0, 0.0, 1.0],
        ];
        for seed in 0..20 {
            match segment_plane(
                &pts,
                &PlaneOptions {
                    seed,
                    ..Default::default()
                },
            ) {
                Ok(fit) => {
                    assert!(fit.inliers.len() >= 3, "{fit:?}");
                    assert_eq!(fit.inliers, vec![0, 1, 4]);
                }
                Err(e) => assert!(matches!(e, PgError::NotFound { .. }), "{e}"),
            }
        }
        let far = [
            [3e38f32, 3e38, 3e38],
            [-3e38, 3e38, -3e38],
            [3e38, -3e38, -3e38],
            [-3e38, -3e38, 3e38],
        ];
        assert!(segment_plane(&far, &PlaneOptions::default())
            .map(|f| f.inliers.len() >= 3)
            .unwrap_or(true));
    }

    #[test]
    fn same_seed_same_result_any_pool() {
        let pts = table_with_box();
        let opts = PlaneOptions {
            seed: 42,
            ..Default::default()
        };
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap()
            .install(|| segment_plane(&pts, &opts));
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| segment_plane(&pts, &opts));
        // Outside any pool the parallel loops run inline on this thread.
        let inline = segment_plane(&pts, &opts);
        let one = one.unwrap();
        assert_eq!(one, two.unwrap());
        assert_eq!(one, inline.unwrap());
    }

    #[test]
    fn parallel_loops_split_only_inside_a_pool() {
        assert_eq!(crate::par_min_len(8), usize::MAX);
        let inside = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap()
            .install(|| crate::par_min_len(8));
        assert_eq!(inside, 8);
    }
}
