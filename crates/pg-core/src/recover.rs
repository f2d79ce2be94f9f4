//! Full-resolution object recovery from a coarse segmentation.
//!
//! The pipeline finds the table and the objects on a pixel-strided cloud
//! (every `coarse_stride`-th row and column), which is ~1/9 of the pixels and
//! makes plane fitting and DBSCAN cheap. The grasp width, though, is set by
//! the object's silhouette, so each object's points are recovered at full
//! resolution: every pixel of the object's coarse bounding box (grown by one
//! coarse step, clamped to the border band) whose point
//! - lies in the height band above the table: `h >= max(min_height_m,
//!   noise_sigmas * sigma(z))` (range-adaptive: the D435's axial noise
//!   `sigma(z) = sigma_per_m2 * z^2` makes a fixed floor either cut thin
//!   objects near the camera or pass table noise far away) and `h <=
//!   max_height_m`, and
//! - lies strictly within `radius_m` of one of the object's coarse points.
//!
//! Most pixels are decided in O(1): their nearest coarse sample (the coarse
//! grid is regular in the image) belongs to the object and is within the
//! radius. Only the rest (silhouette edges, holes in the coarse cloud) are
//! tested against all of the object's coarse points through a
//! [`NearIndex`]. Points are back-projected exactly as
//! [`crate::depth::depth_to_points`] does for the whole image, so a
//! recovered point is bit-identical to the full-frame point of its pixel.
//!
//! With `join_surfaces`, clusters are first joined along surfaces that the
//! coarse grid samples too sparsely for DBSCAN ([`RecoverOptions::join_surfaces`]):
//! two coarse samples next to each other in the coarse image are connected
//! when every full-resolution pixel between them has a point in the height
//! band and each step from one to the next is shorter than `radius_m`. Clusters
//! connected directly or through a chain of noise samples become one (the
//! smallest label), and the chain's noise samples join it.
//!
//! Complexity: O(C + sum of the objects' box areas), C the coarse points,
//! plus O(B * coarse_stride) for the join's B neighbouring pairs not in one
//! cluster; memory O(coarse image + output).

use crate::cluster::find_root;
use crate::depth::{DepthImage, DepthOptions, Intrinsics};
use crate::select::NearIndex;
use crate::{PgError, Point3, Result};

/// What counts as an object's pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RecoverOptions {
    /// Depth decoding and range; `border_px` clamps the boxes, `stride` is
    /// the full-resolution stride (usually 1).
    pub depth: DepthOptions,
    /// The stride (in pixels) of the coarse cloud the labels belong to.
    pub coarse_stride: u32,
    /// Lowest height above the table, metres (before the noise floor).
    pub min_height_m: f64,
    /// The height floor is at least this many depth-noise sigmas.
    pub noise_sigmas: f64,
    /// Axial depth noise per squared metre of range: `sigma(z) = k z^2`.
    pub sigma_per_m2: f64,
    /// Highest height above the table, metres.
    pub max_height_m: f64,
    /// A pixel's point must be this close (strictly) to a coarse point.
    pub radius_m: f64,
    /// Objects with fewer recovered points are dropped (and so are clusters
    /// whose coarse size times `coarse_stride^2` is below it).
    pub min_object_points: usize,
    /// Join clusters along surfaces first (module doc). A surface seen at a
    /// grazing angle (a box top from 15-20 degrees of elevation) has its
    /// coarse samples farther apart along the line of sight than DBSCAN's
    /// radius: it falls into strips, or samples too sparse to be core, and the
    /// object would be measured from the strip nearest the camera. An
    /// occlusion edge or a gap between two objects breaks the chain (a step
    /// longer than the radius, or a pixel on the table), so distinct objects
    /// stay apart. Needs the coarse points on the pixel grid of
    /// `coarse_stride` (not voxel centroids).
    pub join_surfaces: bool,
}

/// The recovered objects, concatenated: object `k` is
/// `points[offsets[k]..offsets[k + 1]]` (same for `pixels`), recovered from
/// coarse cluster `labels[k]`. Within an object, points are in pixel order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecoveredObjects {
    pub points: Vec<Point3>,
    /// Flat pixel index `v * width + u` of each point.
    pub pixels: Vec<u32>,
    pub offsets: Vec<u32>,
    pub labels: Vec<i32>,
}

const NONE: u32 = u32::MAX;

impl RecoverOptions {
    fn validate(&self) -> Result<()> {
        if self.coarse_stride == 0 {
            return Err(PgError::invalid("coarse_stride", "must be >= 1"));
        }
        crate::check_positive(self.radius_m, "radius_m")?;
        for (name, v) in [
            ("min_height_m", self.min_height_m),
            ("noise_sigmas", self.noise_sigmas),
            ("sigma_per_m2", self.sigma_per_m2),
            ("max_height_m", self.max_height_m),
        ] {
            if !v.is_finite() {
                return Err(PgError::invalid(name, format!("must be finite, got {v}")));
            }
        }
        Ok(())
    }
}

/// Full-resolution back-projection with the recovery's validity and height
/// band: the point of a pixel, exactly as [`crate::depth::depth_to_points`]
/// makes it, if it has depth in range and lies in the band above the table.
struct FullRes<'a> {
    depth: DepthImage<'a>,
    width: usize,
    scale: f32,
    min_z: f32,
    max_z: f32,
    x_of_u: Vec<f32>,
    y_of_v: Vec<f32>,
    normal: [f64; 3],
    offset: f64,
    opts: &'a RecoverOptions,
}

impl FullRes<'_> {
    #[inline(always)]
    fn point(&self, u: usize, v: usize) -> Option<Point3> {
        let pix = v * self.width + u;
        let z = match self.depth {
            DepthImage::U16(d) => f32::from(d[pix]) / self.scale,
            DepthImage::F32(d) => d[pix],
        };
        if !((z > 0.0) & (z >= self.min_z) & (z < self.max_z)) {
            return None; // no data (NaN fails every comparison)
        }
        let p = [self.x_of_u[u] * z, self.y_of_v[v] * z, z];
        let height = f64::from(p[0]) * self.normal[0]
            + f64::from(p[1]) * self.normal[1]
            + f64::from(p[2]) * self.normal[2]
            + self.offset;
        let zf = f64::from(z);
        let o = self.opts;
        let floor = o
            .min_height_m
            .max(o.noise_sigmas * o.sigma_per_m2 * zf * zf);
        (height >= floor && height <= o.max_height_m).then_some(p)
    }

    /// Whether the surface runs on from pixel `a` to pixel `b` (the same row
    /// or column): every `step`-th pixel from one to the other has a point,
    /// each closer than `radius2` (squared) to the one before, and none more
    /// than [`JUMP_RATIO`] times as long as the shortest. A surface seen at a
    /// grazing angle recedes in even steps; an occlusion edge between two
    /// objects is one long step beside short ones, even when it is shorter
    /// than the radius (the top of a can 1 cm in front of another: steps of
    /// 1.0, 10.1 and 4.1 mm). Paths of more than [`MAX_JOIN_STEPS`] steps are
    /// not followed.
    fn continuous(&self, a: (usize, usize), b: (usize, usize), step: usize, radius2: f32) -> bool {
        let ((ua, va), (ub, vb)) = (a, b);
        let n = (ub - ua + vb - va) / step; // one of the two differences is 0
        if n == 0 || n > MAX_JOIN_STEPS {
            return false;
        }
        let mut steps2 = [0f32; MAX_JOIN_STEPS];
        let mut before: Option<Point3> = None;
        for k in 0..=n {
            let (u, v) = if k == n {
                (ub, vb)
            } else if va == vb {
                (ua + k * step, va)
            } else {
                (ua, va + k * step)
            };
            let Some(p) = self.point(u, v) else {
                return false;
            };
            if let Some(q) = before {
                let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                let d2 = dx * dx + dy * dy + dz * dz;
                if d2 >= radius2 {
                    return false;
                }
                steps2[k - 1] = d2;
            }
            before = Some(p);
        }
        let steps2 = &steps2[..n];
        let shortest2 = steps2.iter().copied().fold(f32::INFINITY, f32::min);
        let longest2 = steps2.iter().copied().fold(0.0, f32::max);
        longest2 <= JUMP_RATIO * JUMP_RATIO * shortest2
    }
}

/// A step of a joined path may be at most this many times as long as its
/// shortest ([`FullRes::continuous`]). Depth noise varies the steps of a
/// grazing surface (4 mm apart at 0.45 m and 15 degrees) by well under
/// this; an occlusion edge is one step many times the pixel pitch. Where the
/// steps are as short as the pixel pitch (a surface facing the camera) noise
/// can break a path, but there DBSCAN needs no join.
const JUMP_RATIO: f32 = 2.0;

/// Longest path [`FullRes::continuous`] follows, in `step`s (a coarse
/// stride of up to 16 full-resolution pixels).
const MAX_JOIN_STEPS: usize = 16;

/// The labels after joining clusters along surfaces ([`RecoverOptions::join_surfaces`]).
///
/// Nodes are the clusters (their labels) and then the noise samples; two
/// neighbouring samples of different nodes that [`FullRes::continuous`]
/// connects are united, the smaller node the root, so every component's
/// root is its smallest label when it holds a cluster.
fn join_along_surfaces(
    full: &FullRes<'_>,
    coarse_pixels: &[u32],
    labels: &[i32],
    n_labels: usize,
    coarse_at: &[u32],
    (hc, wc): (usize, usize),
) -> Vec<i32> {
    let opts = full.opts;
    let (s, step) = (
        opts.coarse_stride as usize,
        opts.depth.stride.max(1) as usize,
    );
    let radius2 = (opts.radius_m * opts.radius_m) as f32;
    let mut next_noise = n_labels as u32;
    let node: Vec<u32> = labels
        .iter()
        .map(|&l| {
            if l >= 0 {
                l as u32
            } else {
                next_noise += 1;
                next_noise - 1
            }
        })
        .collect();
    let mut parent: Vec<u32> = (0..next_noise).collect();
    let w = full.width;
    let at = |pix: u32| (pix as usize % w, pix as usize / w);
    for cv in 0..hc {
        for cu in 0..wc {
            let i = coarse_at[cv * wc + cu];
            if i == NONE {
                continue;
            }
            let a = at(coarse_pixels[i as usize]);
            // The next sample along the row, then down the column.
            for (nv, nu) in [(cv, cu + 1), (cv + 1, cu)] {
                if nv >= hc || nu >= wc {
                    continue;
                }
                let j = coarse_at[nv * wc + nu];
                if j == NONE {
                    continue;
                }
                let (ri, rj) = (
                    find_root(&mut parent, node[i as usize]),
                    find_root(&mut parent, node[j as usize]),
                );
                let b = at(coarse_pixels[j as usize]);
                // Samples exactly one coarse step apart on a row or a column.
                let neighbours = (b.1 == a.1 && b.0 == a.0 + s) || (b.0 == a.0 && b.1 == a.1 + s);
                if ri == rj || !neighbours || !full.continuous(a, b, step, radius2) {
                    continue;
                }
                parent[ri.max(rj) as usize] = ri.min(rj);
            }
        }
    }
    node.iter()
        .map(|&n| {
            let root = find_root(&mut parent, n);
            if (root as usize) < n_labels {
                root as i32
            } else {
                -1
            }
        })
        .collect()
}

/// Recover each coarse cluster's full-resolution points.
///
/// `coarse_points[i]` was back-projected from pixel `coarse_pixels[i]` and
/// belongs to cluster `labels[i]` (-1: noise, ignored). `plane` is
/// `[a, b, c, d]` of either sign: it is turned toward the camera first
/// ([`crate::pca::plane_toward_camera`]), so heights are positive above the
/// table. Objects come out in ascending label order.
///
/// # Errors
/// [`PgError::Shape`] when the inputs' lengths disagree or the image does
/// not match the intrinsics; [`PgError::InvalidArgument`] for a pixel index
/// outside the image, a degenerate plane, or bad options.
pub fn recover_objects(
    depth: DepthImage<'_>,
    intr: &Intrinsics,
    plane: [f64; 4],
    coarse_points: &[Point3],
    coarse_pixels: &[u32],
    labels: &[i32],
    opts: &RecoverOptions,
) -> Result<RecoveredObjects> {
    intr.validate()?;
    opts.validate()?;
    let (w, h) = (intr.width as usize, intr.height as usize);
    let n_pixels = intr.pixel_count();
    let image_len = match depth {
        DepthImage::U16(d) => d.len(),
        DepthImage::F32(d) => d.len(),
    };
    if image_len != n_pixels {
        return Err(PgError::shape(
            "depth",
            format!("{h}x{w} pixels (from intrinsics)"),
            image_len,
        ));
    }
    let n = coarse_points.len();
    if coarse_pixels.len() != n {
        return Err(PgError::shape(
            "coarse_pixels",
            format!("{n} indices"),
            coarse_pixels.len(),
        ));
    }
    if labels.len() != n {
        return Err(PgError::shape(
            "labels",
            format!("{n} labels"),
            labels.len(),
        ));
    }
    let n_labels = crate::check_labels(labels, n)?;
    if let Some(&bad) = coarse_pixels.iter().find(|&&p| p as usize >= n_pixels) {
        return Err(PgError::invalid(
            "coarse_pixels",
            format!("pixel index {bad} outside the {w}x{h} image"),
        ));
    }
    crate::check_finite(coarse_points, "coarse_points")?;
    // Heights toward the camera whichever sign the plane was given with.
    let plane = crate::pca::plane_toward_camera(&plane);
    let norm = (plane[0] * plane[0] + plane[1] * plane[1] + plane[2] * plane[2]).sqrt();
    if !(norm > 1e-12 && norm.is_finite() && plane[3].is_finite()) {
        return Err(PgError::invalid(
            "plane",
            format!("needs a finite non-zero normal, got {plane:?}"),
        ));
    }
    let normal = [plane[0] / norm, plane[1] / norm, plane[2] / norm];
    let offset = plane[3] / norm;

    let s = opts.coarse_stride as usize;
    // Coarse sample index per coarse cell (later samples overwrite earlier).
    let (hc, wc) = (h.div_ceil(s), w.div_ceil(s));
    let mut coarse_at = vec![NONE; hc * wc];
    for (i, &pix) in coarse_pixels.iter().enumerate() {
        let (u, v) = (pix as usize % w, pix as usize / w);
        coarse_at[(v / s) * wc + u / s] = i as u32;
    }

    let depth_opts = &opts.depth;
    let full = FullRes {
        depth,
        width: w,
        scale: depth_opts.depth_scale as f32,
        min_z: crate::linalg::f32_at_least(depth_opts.min_depth_m),
        max_z: crate::linalg::f32_at_least(depth_opts.max_depth_m),
        // The same f32 ray slopes as `depth_to_points`, for the same points.
        x_of_u: (0..w)
            .map(|u| ((u as f64 - intr.cx) / intr.fx) as f32)
            .collect(),
        y_of_v: (0..h)
            .map(|v| ((v as f64 - intr.cy) / intr.fy) as f32)
            .collect(),
        normal,
        offset,
        opts,
    };
    let joined;
    let labels = if opts.join_surfaces {
        joined = join_along_surfaces(&full, coarse_pixels, labels, n_labels, &coarse_at, (hc, wc));
        &joined[..]
    } else {
        labels
    };
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); n_labels];
    for (i, &label) in labels.iter().enumerate() {
        if label >= 0 {
            members[label as usize].push(i as u32);
        }
    }
    let radius2 = (opts.radius_m * opts.radius_m) as f32;
    let border = depth_opts.border_px as usize;
    let step = depth_opts.stride.max(1) as usize;

    let mut out = RecoveredObjects {
        offsets: vec![0],
        ..Default::default()
    };
    let mut reference: Vec<Point3> = Vec::new();
    for (label, idx) in members.iter().enumerate() {
        if idx.is_empty() || idx.len() * s * s < opts.min_object_points {
            continue;
        }
        let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) = (usize::MAX, 0, usize::MAX, 0);
        for &i in idx {
            let pix = coarse_pixels[i as usize] as usize;
            let (u, v) = (pix % w, pix / w);
            (u_lo, u_hi, v_lo, v_hi) = (u_lo.min(u), u_hi.max(u), v_lo.min(v), v_hi.max(v));
        }
        let (Some(u_max), Some(v_max)) = ((w - 1).checked_sub(border), (h - 1).checked_sub(border))
        else {
            continue;
        };
        let (u0, u1) = (u_lo.saturating_sub(s).max(border), (u_hi + s).min(u_max));
        let (v0, v1) = (v_lo.saturating_sub(s).max(border), (v_hi + s).min(v_max));
        if u0 > u1 || v0 > v1 {
            continue;
        }
        reference.clear();
        reference.extend(idx.iter().map(|&i| coarse_points[i as usize]));
        let near = NearIndex::new(&reference, opts.radius_m)?;
        let start = out.points.len();
        // Full-resolution rows and columns are the multiples of the stride.
        for v in (v0.next_multiple_of(step)..=v1).step_by(step) {
            let nv = ((v + s / 2) / s).min(hc - 1);
            for u in (u0.next_multiple_of(step)..=u1).step_by(step) {
                let pix = v * w + u;
                let Some(p) = full.point(u, v) else {
                    continue;
                };
                let nu = ((u + s / 2) / s).min(wc - 1);
                let nearest = coarse_at[nv * wc + nu];
                let sure = nearest != NONE && labels[nearest as usize] == label as i32 && {
                    let q = coarse_points[nearest as usize];
                    let (dx, dy, dz) = (p[0] - q[0], p[1] - q[1], p[2] - q[2]);
                    dx * dx + dy * dy + dz * dz < radius2
                };
                if sure || near.any_within(&p) {
                    out.points.push(p);
                    out.pixels.push(pix as u32);
                }
            }
        }
        if out.points.len() - start < opts.min_object_points.max(1) {
            out.points.truncate(start);
            out.pixels.truncate(start);
            continue;
        }
        out.offsets.push(out.points.len() as u32);
        out.labels.push(label as i32);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intr(w: u32, h: u32) -> Intrinsics {
        Intrinsics::new(w, h, 100.0, 100.0, w as f64 / 2.0, h as f64 / 2.0).unwrap()
    }

    fn opts(stride: u32) -> RecoverOptions {
        RecoverOptions {
            depth: DepthOptions {
                max_depth_m: 2.0,
                ..Default::default()
            },
            coarse_stride: stride,
            min_height_m: 0.01,
            noise_sigmas: 0.0,
            sigma_per_m2: 0.0,
            max_height_m: 0.5,
            // Pixel pitch at 0.95 m is 9.5 mm; the farthest block pixel from
            // a coarse sample is (2, 1) pixels away.
            radius_m: 0.025,
            min_object_points: 4,
            join_surfaces: false,
        }
    }

    /// A table at z = 1 m (plane z = 1, normal toward the camera) with a
    /// 10 x 10 pixel block 5 cm above it.
    fn scene() -> (Vec<u16>, Intrinsics, [f64; 4]) {
        let (w, h) = (40u32, 30u32);
        let mut d = vec![1000u16; (w * h) as usize];
        for v in 10..20 {
            for u in 12..22 {
                d[v * w as usize + u] = 950;
            }
        }
        (d, intr(w, h), [0.0, 0.0, -1.0, 1.0])
    }

    fn coarse(d: &[u16], i: &Intrinsics, stride: u32) -> (crate::depth::PixelCloud, Vec<i32>) {
        let c = crate::depth::depth_to_points(
            DepthImage::U16(d),
            i,
            &DepthOptions {
                stride,
                ..Default::default()
            },
        )
        .unwrap();
        let labels = c
            .points
            .iter()
            .map(|p| if p[2] < 0.97 { 0 } else { -1 })
            .collect();
        (c, labels)
    }

    /// Recover the block scene's objects with `labels` and options `o`.
    fn recover_block(labels: Option<&[i32]>, o: &RecoverOptions) -> RecoveredObjects {
        let (d, i, plane) = scene();
        let (c, block) = coarse(&d, &i, 3);
        let labels = labels.unwrap_or(&block);
        recover_objects(
            DepthImage::U16(&d),
            &i,
            plane,
            &c.points,
            &c.pixels,
            labels,
            o,
        )
        .unwrap()
    }

    /// The plane's two signs recover the same objects: heights are measured
    /// toward the camera either way.
    #[test]
    fn either_sign_of_the_plane_recovers_the_same_objects() {
        let (d, i, plane) = scene();
        let (c, labels) = coarse(&d, &i, 3);
        let run = |plane: [f64; 4]| {
            let img = DepthImage::U16(&d);
            recover_objects(img, &i, plane, &c.points, &c.pixels, &labels, &opts(3)).unwrap()
        };
        let toward = run(plane);
        assert_eq!(toward.offsets, vec![0, 100]);
        assert_eq!(run(plane.map(|x| 0.0 - x)), toward);
    }

    #[test]
    fn recovers_every_pixel_of_the_block_and_nothing_else() {
        let (d, i, _) = scene();
        let r = recover_block(None, &opts(3));
        assert_eq!(r.labels, vec![0]);
        assert_eq!(r.offsets, vec![0, 100]);
        let want: Vec<u32> = (10..20)
            .flat_map(|v| (12..22).map(move |u| v * 40 + u))
            .collect();
        assert_eq!(r.pixels, want);
        // With a 2 cm radius, pixels of row 10 that are 2 rows and 1 column
        // from every coarse sample (21 mm) are not the object's.
        let mut tight = opts(3);
        tight.radius_m = 0.02;
        let r2 = recover_block(None, &tight);
        let missing: Vec<u32> = want
            .iter()
            .copied()
            .filter(|p| !r2.pixels.contains(p))
            .collect();
        assert_eq!(missing, vec![413, 414, 416, 417, 419, 420]);
        // Bit-identical to the full-frame back-projection.
        let full =
            crate::depth::depth_to_points(DepthImage::U16(&d), &i, &Default::default()).unwrap();
        for (p, &pix) in r.points.iter().zip(&r.pixels) {
            let k = full.pixels.iter().position(|&q| q == pix).unwrap();
            assert_eq!(*p, full.points[k]);
        }
    }

    /// A ramp rising 8 mm a row (a surface seen at a grazing angle), on the
    /// block's pixels, optionally with a 30 mm step down at row 15; coarse
    /// labels `split(row)` per coarse sample of the block.
    fn ramp(step_at_15: bool, split: impl Fn(usize) -> i32) -> (Vec<u16>, Vec<i32>, Intrinsics) {
        let (mut d, i, _) = scene();
        for v in 10..20 {
            for u in 12..22 {
                let jump = if step_at_15 && v >= 15 { 30 } else { 0 };
                d[v * 40 + u] = (850 + 8 * (v - 10) + jump) as u16;
            }
        }
        let (c, _) = coarse(&d, &i, 3);
        let labels = c
            .pixels
            .iter()
            .zip(&c.points)
            .map(|(&pix, p)| {
                if p[2] < 0.97 {
                    split(pix as usize / 40)
                } else {
                    -1
                }
            })
            .collect();
        (d, labels, i)
    }

    fn recover_ramp(d: &[u16], labels: &[i32], i: &Intrinsics, join: bool) -> RecoveredObjects {
        // Full-resolution rows 12 mm apart on the ramp (8 mm deeper, 9 mm
        // lower), coarse rows 36 mm.
        recover_ramp_within(d, labels, i, join, 0.02)
    }

    fn recover_ramp_within(
        d: &[u16],
        labels: &[i32],
        i: &Intrinsics,
        join: bool,
        radius_m: f64,
    ) -> RecoveredObjects {
        let (c, _) = coarse(d, i, 3);
        let mut o = opts(3);
        o.join_surfaces = join;
        o.radius_m = radius_m;
        recover_objects(
            DepthImage::U16(d),
            i,
            [0.0, 0.0, -1.0, 1.0],
            &c.points,
            &c.pixels,
            labels,
            &o,
        )
        .unwrap()
    }

    #[test]
    fn join_surfaces_joins_strips_of_one_surface_and_only_them() {
        // DBSCAN's strips: coarse rows 12 and 15 in one cluster, 18 in another.
        let (d, labels, i) = ramp(false, |v| if v < 16 { 0 } else { 1 });
        let apart = recover_ramp(&d, &labels, &i, false);
        assert_eq!(apart.labels, vec![0, 1]);
        let joined = recover_ramp(&d, &labels, &i, true);
        assert_eq!(joined.labels, vec![0]);
        assert_eq!(joined.points.len(), apart.points.len());
        // A noise row between two clusters is part of the chain, and joins.
        let (d, labels, i) = ramp(false, |v| match v {
            v if v < 14 => 0,
            v if v < 17 => -1,
            _ => 1,
        });
        let joined = recover_ramp(&d, &labels, &i, true);
        assert_eq!(joined.labels, vec![0]);
        assert!(joined.points.len() > recover_ramp(&d, &labels, &i, false).points.len());
        // A 30 mm jump between the rows is an edge, not a surface: longer than
        // the radius, and, with a radius that spans it (39 mm), one step more
        // than twice as long as the 12 mm ones beside it.
        let (d, labels, i) = ramp(true, |v| if v < 15 { 0 } else { 1 });
        assert_eq!(recover_ramp(&d, &labels, &i, true).labels, vec![0, 1]);
        let wide = |d: &[u16], labels: &[i32]| recover_ramp_within(d, labels, &i, true, 0.045);
        assert_eq!(wide(&d, &labels).labels, vec![0, 1]);
        let (even, labels, _) = ramp(false, |v| if v < 15 { 0 } else { 1 });
        assert_eq!(wide(&even, &labels).labels, vec![0]);
        // Noise alone stays noise.
        let (d, labels, i) = ramp(false, |_| -1);
        assert!(recover_ramp(&d, &labels, &i, true).labels.is_empty());
    }

    #[test]
    fn small_clusters_noise_and_border() {
        let mut o = opts(3);
        o.min_object_points = 101;
        let r = recover_block(None, &o);
        assert!(r.labels.is_empty() && r.points.is_empty() && r.offsets == vec![0]);
        let (d, i, _) = scene();
        let noise = vec![-1; coarse(&d, &i, 3).1.len()];
        let r = recover_block(Some(&noise), &opts(3));
        assert!(r.labels.is_empty());
        // A border band of 15 px leaves no pixel of the block.
        let mut o = opts(3);
        o.depth.border_px = 15;
        let r = recover_block(None, &o);
        assert!(r.pixels.iter().all(|&p| (15..25).contains(&(p % 40))));
    }

    #[test]
    fn rejects_bad_input() {
        let (d, i, plane) = scene();
        let (c, labels) = coarse(&d, &i, 3);
        let run = |pix: &[u32], lab: &[i32], plane: [f64; 4], o: &RecoverOptions| {
            recover_objects(DepthImage::U16(&d), &i, plane, &c.points, pix, lab, o)
        };
        assert!(matches!(
            run(&c.pixels[1..], &labels, plane, &opts(3)),
            Err(PgError::Shape {
                arg: "coarse_pixels",
                ..
            })
        ));
        assert!(matches!(
            run(&c.pixels, &labels[1..], plane, &opts(3)),
            Err(PgError::Shape { arg: "labels", .. })
        ));
        let mut bad = c.pixels.clone();
        bad[0] = 40 * 30;
        assert!(run(&bad, &labels, plane, &opts(3)).is_err());
        assert!(run(&c.pixels, &labels, [0.0; 4], &opts(3)).is_err());
        assert!(run(&c.pixels, &labels, plane, &opts(0)).is_err());
        let mut o = opts(3);
        o.radius_m = f64::NAN;
        assert!(run(&c.pixels, &labels, plane, &o).is_err());
        // Regression (fuzzing): a label near i32::MAX sized a label table
        // of 2^31 entries (an abort) or wrapped to an empty one (a panic).
        for huge in [i32::MAX, i32::MAX - 1, labels.len() as i32, -2] {
            let mut lab = labels.clone();
            lab[0] = huge;
            assert!(matches!(
                run(&c.pixels, &lab, plane, &opts(3)),
                Err(PgError::InvalidArgument { arg: "labels", .. })
            ));
        }
        assert!(recover_objects(
            DepthImage::U16(&d[1..]),
            &i,
            plane,
            &c.points,
            &c.pixels,
            &labels,
            &opts(3)
        )
        .is_err());
    }
}
