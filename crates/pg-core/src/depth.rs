//! Depth image -> point cloud (pinhole back-projection).
//!
//! For pixel (u, v) with depth z metres: `x = (u - cx) z / fx`,
//! `y = (v - cy) z / fy` — Open3D's `PointCloud::create_from_depth_image`
//! with an identity extrinsic. `u16` depth is divided by `depth_scale` (units
//! per metre, 1000 for the D435's 1 mm unit); `f32` depth is metres as-is.
//! Zero, NaN, inf and depths outside `[min_depth_m, max_depth_m]` are "no
//! data". A border band of `border_px` pixels is dropped (the paper masks the
//! image edges, where D435 depth is least reliable), and `stride` keeps every
//! stride-th row and column starting at 0 (Open3D's stride).
//!
//! Each point carries its flat pixel index `v * width + u`, so colours and
//! labels can be looked up afterwards.
//!
//! Complexity: O(W H / stride^2), one pass; per-column and per-row ray factors
//! are precomputed so the inner loop is two multiplies per point.

use crate::{PgError, Point3, Result};

/// Pinhole intrinsics of the depth image, in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Validated constructor.
    ///
    /// # Errors
    /// [`PgError::InvalidArgument`] for a zero size or a non-finite or
    /// non-positive focal length, or a non-finite principal point.
    pub fn new(width: u32, height: u32, fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self> {
        let intr = Self { width, height, fx, fy, cx, cy };
        intr.validate()?;
        Ok(intr)
    }

    /// Check the invariants [`Intrinsics::new`] enforces.
    ///
    /// # Errors
    /// As [`Intrinsics::new`].
    pub fn validate(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 {
            return Err(PgError::invalid(
                "intrinsics",
                format!("image size must be positive, got {}x{}", self.width, self.height),
            ));
        }
        for (name, f) in [("intrinsics.fx", self.fx), ("intrinsics.fy", self.fy)] {
            crate::check_positive(f, name)?;
        }
        for (name, c) in [("intrinsics.cx", self.cx), ("intrinsics.cy", self.cy)] {
            if !c.is_finite() {
                return Err(PgError::invalid(name, format!("must be finite, got {c}")));
            }
        }
        Ok(())
    }

    /// Pixel count `width * height`.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// Which pixels become points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthOptions {
    /// `u16` units per metre (1000 for millimetres). Ignored for `f32` input.
    pub depth_scale: f64,
    /// Depths below this (metres) are no data.
    pub min_depth_m: f64,
    /// Depths above this (metres) are no data.
    pub max_depth_m: f64,
    /// Pixels closer than this to any image edge are dropped.
    pub border_px: u32,
    /// Keep every `stride`-th row and column (>= 1).
    pub stride: u32,
}

impl Default for DepthOptions {
    fn default() -> Self {
        Self { depth_scale: 1000.0, min_depth_m: 0.0, max_depth_m: f64::INFINITY, border_px: 0, stride: 1 }
    }
}

impl DepthOptions {
    fn validate(&self) -> Result<()> {
        crate::check_positive(self.depth_scale, "depth_scale")?;
        if !(self.min_depth_m >= 0.0) || self.min_depth_m.is_infinite() {
            return Err(PgError::invalid("min_depth_m", format!("must be finite and >= 0, got {}", self.min_depth_m)));
        }
        if !(self.max_depth_m > self.min_depth_m) {
            return Err(PgError::invalid(
                "max_depth_m",
                format!("must be > min_depth_m ({}), got {}", self.min_depth_m, self.max_depth_m),
            ));
        }
        if self.stride == 0 {
            return Err(PgError::invalid("stride", "must be >= 1"));
        }
        Ok(())
    }
}

/// A depth image borrowed from the caller, row-major `height x width`.
#[derive(Debug, Clone, Copy)]
pub enum DepthImage<'a> {
    /// Raw sensor units, divided by [`DepthOptions::depth_scale`].
    U16(&'a [u16]),
    /// Metres.
    F32(&'a [f32]),
}

impl DepthImage<'_> {
    fn len(&self) -> usize {
        match self {
            Self::U16(d) => d.len(),
            Self::F32(d) => d.len(),
        }
    }
}

/// Points and, for each, the flat index `v * width + u` of its pixel.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PixelCloud {
    pub points: Vec<Point3>,
    pub pixels: Vec<u32>,
}

/// Back-project a depth image into camera-frame points.
///
/// # Errors
/// [`PgError::Shape`] if the image length is not `width * height`,
/// [`PgError::InvalidArgument`] for bad intrinsics or options.
pub fn depth_to_points(depth: DepthImage<'_>, intr: &Intrinsics, opts: &DepthOptions) -> Result<PixelCloud> {
    intr.validate()?;
    opts.validate()?;
    let (w, h) = (intr.width as usize, intr.height as usize);
    if depth.len() != intr.pixel_count() {
        return Err(PgError::shape("depth", format!("{h}x{w} pixels (from intrinsics)"), depth.len()));
    }
    if w > u32::MAX as usize / h.max(1) {
        return Err(PgError::invalid("intrinsics", "image too large for u32 pixel indices"));
    }
    let stride = opts.stride as usize;
    let border = opts.border_px as usize;
    let (u_lo, u_hi) = (border, w.saturating_sub(border));
    let (v_lo, v_hi) = (border, h.saturating_sub(border));
    // Per-column / per-row ray slopes, so each pixel costs two multiplies.
    let x_of_u: Vec<f64> = (0..w).map(|u| (u as f64 - intr.cx) / intr.fx).collect();
    let inv_scale = 1.0 / opts.depth_scale;

    let mut cloud = PixelCloud::default();
    let keep = |z: f64| z > 0.0 && z >= opts.min_depth_m && z <= opts.max_depth_m; // false for NaN
    for v in (0..h).step_by(stride) {
        if v < v_lo || v >= v_hi {
            continue;
        }
        let y_of_v = (v as f64 - intr.cy) / intr.fy;
        let row = v * w;
        for u in (0..w).step_by(stride) {
            if u < u_lo || u >= u_hi {
                continue;
            }
            let z = match depth {
                DepthImage::U16(d) => d[row + u] as f64 * inv_scale,
                DepthImage::F32(d) => d[row + u] as f64,
            };
            if keep(z) {
                cloud.points.push([(x_of_u[u] * z) as f32, (y_of_v * z) as f32, z as f32]);
                cloud.pixels.push((row + u) as u32);
            }
        }
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intr(w: u32, h: u32) -> Intrinsics {
        Intrinsics::new(w, h, 100.0, 100.0, (w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0).unwrap()
    }

    #[test]
    fn back_projects_and_indexes_pixels() {
        let i = intr(3, 2);
        let d = [1000u16, 0, 2000, 1500, 1000, 1000];
        let c = depth_to_points(DepthImage::U16(&d), &i, &DepthOptions::default()).unwrap();
        assert_eq!(c.pixels, vec![0, 2, 3, 4, 5]);
        let p = c.points[1]; // u=2, v=0, z=2
        assert!((p[0] - 2.0 * (2.0 - 1.0) / 100.0).abs() < 1e-7);
        assert!((p[1] - 2.0 * (0.0 - 0.5) / 100.0).abs() < 1e-7);
        assert_eq!(p[2], 2.0);
    }

    #[test]
    fn nan_range_border_and_stride() {
        let i = intr(4, 4);
        let mut d = [0.5f32; 16];
        d[5] = f32::NAN;
        d[6] = 9.0;
        let opts = DepthOptions { max_depth_m: 2.0, border_px: 1, ..Default::default() };
        let c = depth_to_points(DepthImage::F32(&d), &i, &opts).unwrap();
        assert_eq!(c.pixels, vec![9, 10]);
        let opts = DepthOptions { stride: 2, ..Default::default() };
        let c = depth_to_points(DepthImage::F32(&d), &i, &opts).unwrap();
        assert_eq!(c.pixels, vec![0, 2, 8, 10]);
    }

    #[test]
    fn rejects_bad_input() {
        let i = intr(2, 2);
        assert!(matches!(
            depth_to_points(DepthImage::U16(&[1, 2, 3]), &i, &DepthOptions::default()),
            Err(PgError::Shape { .. })
        ));
        assert!(Intrinsics::new(2, 2, 0.0, 1.0, 0.0, 0.0).is_err());
        assert!(Intrinsics::new(0, 2, 1.0, 1.0, 0.0, 0.0).is_err());
        let bad = DepthOptions { stride: 0, ..Default::default() };
        assert!(depth_to_points(DepthImage::U16(&[1; 4]), &i, &bad).is_err());
    }
}
