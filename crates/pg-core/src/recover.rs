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
//! Complexity: O(C + sum of the objects' box areas), C the coarse points;
//! memory O(coarse image + output).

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

/// Recover each coarse cluster's full-resolution points.
///
/// `coarse_points[i]` was back-projected from pixel `coarse_pixels[i]` and
/// belongs to cluster `labels[i]` (-1: noise, ignored). `plane` is
/// `[a, b, c, d]` with the normal toward the camera (heights positive above
/// the table). Objects come out in ascending label order.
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
    let mut members: Vec<Vec<u32>> = vec![Vec::new(); n_labels];
    for (i, (&pix, &label)) in coarse_pixels.iter().zip(labels).enumerate() {
        let (u, v) = (pix as usize % w, pix as usize / w);
        coarse_at[(v / s) * wc + u / s] = i as u32;
        if label >= 0 {
            members[label as usize].push(i as u32);
        }
    }

    let depth_opts = &opts.depth;
    let scale = depth_opts.depth_scale as f32;
    let (min_z, max_z) = (
        crate::linalg::f32_at_least(depth_opts.min_depth_m),
        crate::linalg::f32_at_least(depth_opts.max_depth_m),
    );
    let z_at = |i: usize| -> f32 {
        match depth {
            DepthImage::U16(d) => f32::from(d[i]) / scale,
            DepthImage::F32(d) => d[i],
        }
    };
    // The same f32 ray slopes as `depth_to_points`, for the same points.
    let x_of_u: Vec<f32> = (0..w)
        .map(|u| ((u as f64 - intr.cx) / intr.fx) as f32)
        .collect();
    let y_of_v: Vec<f32> = (0..h)
        .map(|v| ((v as f64 - intr.cy) / intr.fy) as f32)
        .collect();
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
                let z = z_at(pix);
                if !((z > 0.0) & (z >= min_z) & (z < max_z)) {
                    continue; // no data (NaN fails every comparison)
                }
                let p = [x_of_u[u] * z, y_of_v[v] * z, z];
                let height = f64::from(p[0]) * normal[0]
                    + f64::from(p[1]) * normal[1]
                    + f64::from(p[2]) * normal[2]
                    + offset;
                let zf = f64::from(z);
                let floor = opts
                    .min_height_m
                    .max(opts.noise_sigmas * opts.sigma_per_m2 * zf * zf);
                if !(height >= floor && height <= opts.max_height_m) {
                    continue;
                }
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
