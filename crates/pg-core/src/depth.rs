//! Depth image -> point cloud (pinhole back-projection).
//!
//! For pixel (u, v) with depth z metres: `x = (u - cx) z / fx`,
//! `y = (v - cy) z / fy` — Open3D's `PointCloud::create_from_depth_image`
//! with an identity extrinsic, point for point and in the same (row-major)
//! order. `u16` depth is divided by `depth_scale` (units per metre, 1000 for
//! the D435's 1 mm unit) in f32, as Open3D does; `f32` depth is metres as-is.
//! A pixel is "no data" unless `z > 0` and `min_depth_m <= z < max_depth_m`:
//! zero, NaN and inf never make points, and `max_depth_m` is exclusive like
//! Open3D's `depth_trunc`. A border band of `border_px` pixels is dropped
//! (the paper masks the image edges, where D435 depth is least reliable), and
//! `stride` keeps every stride-th row and column starting at 0 (Open3D's
//! stride).
//!
//! Each point carries its flat pixel index `v * width + u`, so colours and
//! labels can be looked up afterwards.
//!
//! Complexity: O(W H / stride^2). Per row, the depths and validity flags are
//! computed in vectorised loops, then a branch-free compaction writes every
//! pixel's point at the output cursor, which only advances for valid pixels,
//! so the 30-50 % of invalid pixels in a real frame cost no mispredictions.
//! Coordinates are computed in f32 from per-column / per-row ray slopes
//! (relative error ~1e-7, i.e. < 1 um at the D435's range).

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
        let intr = Self {
            width,
            height,
            fx,
            fy,
            cx,
            cy,
        };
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
                format!(
                    "image size must be positive, got {}x{}",
                    self.width, self.height
                ),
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
    /// Depths at or above this (metres) are no data (Open3D's `depth_trunc`).
    pub max_depth_m: f64,
    /// Pixels closer than this to any image edge are dropped.
    pub border_px: u32,
    /// Keep every `stride`-th row and column (>= 1).
    pub stride: u32,
}

impl Default for DepthOptions {
    fn default() -> Self {
        Self {
            depth_scale: 1000.0,
            min_depth_m: 0.0,
            max_depth_m: f64::INFINITY,
            border_px: 0,
            stride: 1,
        }
    }
}

impl DepthOptions {
    fn validate(&self) -> Result<()> {
        crate::check_positive(self.depth_scale, "depth_scale")?;
        if !self.min_depth_m.is_finite() || self.min_depth_m < 0.0 {
            return Err(PgError::invalid(
                "min_depth_m",
                format!("must be finite and >= 0, got {}", self.min_depth_m),
            ));
        }
        if self.max_depth_m.partial_cmp(&self.min_depth_m) != Some(std::cmp::Ordering::Greater) {
            return Err(PgError::invalid(
                "max_depth_m",
                format!(
                    "must be > min_depth_m ({}), got {}",
                    self.min_depth_m, self.max_depth_m
                ),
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

/// The kept rows and columns of a depth image and their ray slopes: the
/// shared front end of [`depth_to_points`] and
/// [`crate::voxel::depth_to_voxels`], so both make bit-identical points.
#[derive(Debug)]
pub(crate) struct RowScan<'a> {
    depth: DepthImage<'a>,
    width: usize,
    /// Kept columns and rows: multiples of the stride inside the border band.
    pub cols: Vec<usize>,
    pub rows: Vec<usize>,
    /// `(u - cx) / fx` per kept column and `(v - cy) / fy` per kept row, so
    /// each pixel costs two multiplies: `x = x_of_u * z`, `y = y_of_v * z`.
    pub x_of_u: Vec<f32>,
    pub y_of_v: Vec<f32>,
    min_z: f32,
    max_z: f32,
    scale: f32,
    contiguous: bool,
}

impl<'a> RowScan<'a> {
    /// Validate the image, intrinsics and options and precompute the slopes.
    pub fn new(depth: DepthImage<'a>, intr: &Intrinsics, opts: &DepthOptions) -> Result<Self> {
        intr.validate()?;
        opts.validate()?;
        let (w, h) = (intr.width as usize, intr.height as usize);
        if depth.len() != intr.pixel_count() {
            return Err(PgError::shape(
                "depth",
                format!("{h}x{w} pixels (from intrinsics)"),
                depth.len(),
            ));
        }
        if w > u32::MAX as usize / h.max(1) {
            return Err(PgError::invalid(
                "intrinsics",
                "image too large for u32 pixel indices",
            ));
        }
        let stride = opts.stride as usize;
        let border = opts.border_px as usize;
        let cols: Vec<usize> = (0..w)
            .step_by(stride)
            .filter(|&u| u >= border && u + border < w)
            .collect();
        let rows: Vec<usize> = (0..h)
            .step_by(stride)
            .filter(|&v| v >= border && v + border < h)
            .collect();
        let x_of_u: Vec<f32> = cols
            .iter()
            .map(|&u| ((u as f64 - intr.cx) / intr.fx) as f32)
            .collect();
        let y_of_v: Vec<f32> = rows
            .iter()
            .map(|&v| ((v as f64 - intr.cy) / intr.fy) as f32)
            .collect();
        if x_of_u.iter().chain(&y_of_v).any(|s| !s.is_finite()) {
            return Err(PgError::invalid(
                "intrinsics",
                "ray slopes (u - cx) / fx overflow f32: focal length too small",
            ));
        }
        // Stride 1 keeps consecutive columns (the border band is cut off
        // each end), so a row's kept depths are one slice of the image.
        let contiguous = stride == 1;
        Ok(Self {
            depth,
            width: w,
            cols,
            rows,
            x_of_u,
            y_of_v,
            // `min_depth_m <= z < max_depth_m` is decided in f64 on the f32
            // depth, as Open3D compares against its double `depth_trunc`; the
            // same test on exact f32 limits is identical and vectorises.
            min_z: crate::linalg::f32_at_least(opts.min_depth_m),
            max_z: crate::linalg::f32_at_least(opts.max_depth_m),
            scale: opts.depth_scale as f32,
            contiguous,
        })
    }

    /// Whether depth `z` makes a point (false for zero, NaN, out of range).
    #[inline(always)]
    pub fn keep(&self, z: f32) -> bool {
        (z > 0.0) & (z >= self.min_z) & (z < self.max_z)
    }

    /// Whether a kept depth times a ray slope can overflow f32 (a huge
    /// `cx` or depth): then the points must be checked for infinities.
    pub fn may_overflow(&self) -> bool {
        let max_z = match self.depth {
            DepthImage::U16(_) => f32::from(u16::MAX) / self.scale,
            DepthImage::F32(_) => self.max_z.min(f32::MAX),
        };
        let slope = self
            .x_of_u
            .iter()
            .chain(&self.y_of_v)
            .fold(0f32, |m, s| m.max(s.abs()));
        !(slope * max_z).is_finite()
    }

    /// Flat pixel index of the first pixel of image row `v`.
    #[inline(always)]
    pub fn row_start(&self, v: usize) -> usize {
        v * self.width
    }

    /// The kept pixels of image row `v` of `d` (the image), when the kept
    /// columns are consecutive (`contiguous`).
    #[inline(always)]
    fn row_slice<'d, T>(&self, d: &'d [T], v: usize) -> &'d [T] {
        let start = v * self.width + self.cols.first().copied().unwrap_or(0);
        &d[start..start + self.cols.len()]
    }

    /// The depths (metres) of the kept columns of image row `v`, in a loop
    /// that vectorises (Open3D's f32 division by the scale).
    #[inline(always)]
    pub fn fill_z(&self, v: usize, z_row: &mut [f32]) {
        let row = v * self.width;
        let scale = self.scale;
        match self.depth {
            DepthImage::U16(d) if self.contiguous => {
                for (z, &raw) in z_row.iter_mut().zip(self.row_slice(d, v)) {
                    *z = f32::from(raw) / scale;
                }
            }
            DepthImage::U16(d) => {
                for (z, &u) in z_row.iter_mut().zip(&self.cols) {
                    *z = f32::from(d[row + u]) / scale;
                }
            }
            DepthImage::F32(d) if self.contiguous => z_row.copy_from_slice(self.row_slice(d, v)),
            DepthImage::F32(d) => {
                for (z, &u) in z_row.iter_mut().zip(&self.cols) {
                    *z = d[row + u];
                }
            }
        }
    }
}

/// Exact bounds of the points a [`RowScan`] makes, and their count per kept
/// row (what splitting the rows into bands of equal work needs).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ScanBounds {
    pub lo: Point3,
    pub hi: Point3,
    pub row_kept: Vec<u32>,
}

/// Per column and per row, the smallest and largest kept depth (raw
/// sensor units, or the bit patterns of depths in metres), and per row the
/// count of kept pixels.
struct DepthExtremes<T> {
    col_lo: Vec<T>,
    col_hi: Vec<T>,
    row_lo: Vec<T>,
    row_hi: Vec<T>,
    row_kept: Vec<u32>,
}

/// Pixels counted per u16 count in [`depth_extremes`], so the count
/// vectorises at the width of u16 depths.
const COUNT_RUN: usize = 4096;

/// [`DepthExtremes`] of the kept pixels of `scan` in image `d`: `key` tells
/// whether a pixel is kept and its depth as an integer that orders as the
/// depth does; `none_lo` / `none_hi` are the identities of min / max.
/// Branch-free, and on integers, so it vectorises (min and max of floats
/// stay scalar without fast-math).
#[inline(always)]
fn depth_extremes<D: Copy, T: Copy + Ord>(
    scan: &RowScan<'_>,
    d: &[D],
    none_lo: T,
    none_hi: T,
    key: impl Fn(D) -> (bool, T),
) -> DepthExtremes<T> {
    let (ncols, nrows) = (scan.cols.len(), scan.rows.len());
    let mut ex = DepthExtremes {
        col_lo: vec![none_lo; ncols],
        col_hi: vec![none_hi; ncols],
        row_lo: vec![none_lo; nrows],
        row_hi: vec![none_hi; nrows],
        row_kept: vec![0; nrows],
    };
    let mut buf = Vec::new();
    for r in 0..nrows {
        let start = scan.row_start(scan.rows[r]);
        let row = if scan.contiguous {
            scan.row_slice(d, scan.rows[r])
        } else {
            buf.clear();
            buf.extend(scan.cols.iter().map(|&u| d[start + u]));
            &buf[..]
        };
        // Column and row extremes in one zipped pass: a skipped pixel
        // becomes the identity of min or max, so the columns are
        // element-wise and the row a plain min / max reduction; LLVM
        // vectorises both and keeps the row's lanes in registers.
        let (mut lo, mut hi, mut kept) = (none_lo, none_hi, 0u32);
        let cols = (ex.col_lo.chunks_mut(COUNT_RUN)).zip(ex.col_hi.chunks_mut(COUNT_RUN));
        for (run, (col_lo, col_hi)) in row.chunks(COUNT_RUN).zip(cols) {
            let mut run_kept = 0u16;
            for ((&d, clo), chi) in run.iter().zip(col_lo).zip(col_hi) {
                let (k, d) = key(d);
                let (d_lo, d_hi) = (if k { d } else { none_lo }, if k { d } else { none_hi });
                *clo = (*clo).min(d_lo);
                *chi = (*chi).max(d_hi);
                lo = lo.min(d_lo);
                hi = hi.max(d_hi);
                run_kept += u16::from(k);
            }
            kept += u32::from(run_kept);
        }
        ex.row_lo[r] = lo;
        ex.row_hi[r] = hi;
        ex.row_kept[r] = kept;
    }
    ex
}

simd_dispatch! {
    fn u16_extremes(scan: &RowScan<'_>, d: &[u16]) -> DepthExtremes<u16> {
        let (lo, hi) = scan.raw_interval();
        depth_extremes(scan, d, u16::MAX, 0, |r| ((r >= lo) & (r <= hi), r))
    }
}

simd_dispatch! {
    /// On the depths' bit patterns: a kept depth is positive and finite,
    /// and those order as their values. The identities are the patterns of
    /// NaN and +0, which `keep` rejects, as `bounds_from` needs.
    fn f32_extremes(scan: &RowScan<'_>, d: &[f32]) -> DepthExtremes<u32> {
        depth_extremes(scan, d, u32::MAX, 0, |z| (scan.keep(z), z.to_bits()))
    }
}

impl RowScan<'_> {
    /// The depth in metres of raw value `raw`, exactly as [`Self::fill_z`].
    #[inline(always)]
    fn z_of_raw(&self, raw: u16) -> f32 {
        f32::from(raw) / self.scale
    }

    /// The raw values `[lo, hi]` whose depth [`Self::keep`] accepts (`lo >
    /// hi` when none). The depth is monotone in the raw value and `keep` is
    /// an interval of depths, so its raw values are an interval too; both
    /// ends are found by bisection on the exact conversion.
    fn raw_interval(&self) -> (u16, u16) {
        // Smallest raw value meeting an upward-closed condition (65536: none).
        let first = |ok: &dyn Fn(u16) -> bool| {
            let (mut lo, mut hi) = (0u32, 65536u32);
            while lo < hi {
                let mid = (lo + hi) / 2;
                if ok(mid as u16) {
                    hi = mid;
                } else {
                    lo = mid + 1;
                }
            }
            lo
        };
        let lo = first(&|r| {
            let z = self.z_of_raw(r);
            (z > 0.0) & (z >= self.min_z)
        });
        let past = first(&|r| self.z_of_raw(r) >= self.max_z);
        match (
            u16::try_from(lo),
            past.checked_sub(1).and_then(|h| u16::try_from(h).ok()),
        ) {
            (Ok(lo), Some(hi)) => (lo, hi),
            _ => (1, 0),
        }
    }

    /// Exact bounds of the points this scan makes (`None` when it makes
    /// none), from per-column and per-row depth extremes instead of every
    /// point: a pixel's `x = x_of_u * z` and `y = y_of_v * z` are monotone
    /// in `z` (f32 multiplication by a fixed factor rounds monotonically,
    /// increasing for a positive factor, decreasing for a negative one), so
    /// a column's x bounds are its slope times its extreme depths, and a
    /// row's y bounds likewise.
    pub fn point_bounds(&self) -> Option<ScanBounds> {
        match self.depth {
            DepthImage::U16(d) => {
                let ex = u16_extremes(self, d);
                self.bounds_from(ex, |r| self.z_of_raw(r))
            }
            DepthImage::F32(d) => {
                let ex = f32_extremes(self, d);
                self.bounds_from(ex, f32::from_bits)
            }
        }
    }

    fn bounds_from<T: Copy>(
        &self,
        ex: DepthExtremes<T>,
        z_of: impl Fn(T) -> f32,
    ) -> Option<ScanBounds> {
        if ex.row_kept.iter().all(|&k| k == 0) {
            return None;
        }
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        let mut fold = |axis: usize, a: f32, b: f32| {
            lo[axis] = lo[axis].min(a.min(b));
            hi[axis] = hi[axis].max(a.max(b));
        };
        for (r, &slope) in self.y_of_v.iter().enumerate() {
            // A row with no kept pixel keeps its identities (lo > hi).
            let (a, b) = (z_of(ex.row_lo[r]), z_of(ex.row_hi[r]));
            if self.keep(a) && self.keep(b) {
                fold(1, slope * a, slope * b);
                fold(2, a, b);
            }
        }
        for (c, &slope) in self.x_of_u.iter().enumerate() {
            let (a, b) = (z_of(ex.col_lo[c]), z_of(ex.col_hi[c]));
            if self.keep(a) && self.keep(b) {
                fold(0, slope * a, slope * b);
            }
        }
        Some(ScanBounds {
            lo,
            hi,
            row_kept: ex.row_kept,
        })
    }
}

/// Back-project a depth image into camera-frame points.
///
/// # Errors
/// [`PgError::Shape`] if the image length is not `width * height`,
/// [`PgError::InvalidArgument`] for bad intrinsics or options, or a depth
/// whose point overflows f32; [`PgError::OutOfMemory`] when the cloud of
/// an image that large cannot be allocated.
pub fn depth_to_points(
    depth: DepthImage<'_>,
    intr: &Intrinsics,
    opts: &DepthOptions,
) -> Result<PixelCloud> {
    let scan = RowScan::new(depth, intr, opts)?;
    let ncols = scan.cols.len();
    let capacity = scan.rows.len() * ncols;
    let mut points: Vec<Point3> = PgError::try_vec(capacity, "depth_to_points: the points")?;
    let mut pixels: Vec<u32> = PgError::try_vec(capacity, "depth_to_points: the pixel indices")?;
    let (out_points, out_pixels) = (points.spare_capacity_mut(), pixels.spare_capacity_mut());
    let mut n = 0usize;
    let mut z_row = vec![0f32; ncols];
    let mut keep_row = vec![0u8; ncols];
    for (&v, &y_of_v) in scan.rows.iter().zip(&scan.y_of_v) {
        let row = scan.row_start(v);
        // Depths of the row first, then the branch-free compaction.
        scan.fill_z(v, &mut z_row);
        for (k, &z) in keep_row.iter_mut().zip(&z_row) {
            *k = u8::from(scan.keep(z));
        }
        // Every pixel's point is written at `n`, which only advances when the
        // pixel is kept: n <= pixels visited so far < capacity.
        for i in 0..ncols {
            let z = z_row[i];
            out_points[n].write([scan.x_of_u[i] * z, y_of_v * z, z]);
            out_pixels[n].write((row + scan.cols[i]) as u32);
            n += usize::from(keep_row[i]);
        }
    }
    // SAFETY: slot `j` is written when `n == j` and `n` passes `j` only after
    // that write, so every slot below `n` (<= capacity) is initialised.
    unsafe {
        points.set_len(n);
        pixels.set_len(n);
    }
    if scan.may_overflow() && crate::check_finite(&points, "depth").is_err() {
        return Err(PgError::invalid(
            "depth",
            "back-projects to non-finite points (depth too large for the ray slopes)",
        ));
    }
    Ok(PixelCloud { points, pixels })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn intr(w: u32, h: u32) -> Intrinsics {
        Intrinsics::new(
            w,
            h,
            100.0,
            100.0,
            (w as f64 - 1.0) / 2.0,
            (h as f64 - 1.0) / 2.0,
        )
        .unwrap()
    }

    /// `point_bounds` equals the bounds and count of `depth_to_points`'s
    /// points (exact f32), for both image types and every option.
    #[test]
    fn point_bounds_are_exact() {
        let (w, h) = (37u32, 23u32);
        let mut rng = crate::TestRng(11);
        let mut rnd = || (rng.next_u64() >> 33) as u32;
        let raw: Vec<u16> = (0..w * h)
            .map(|_| match rnd() % 10 {
                0 => 0,
                1 => u16::MAX,
                _ => (200 + rnd() % 3000) as u16,
            })
            .collect();
        let metres: Vec<f32> = raw
            .iter()
            .map(|&r| {
                if r == 1 {
                    f32::NAN
                } else {
                    f32::from(r) / 997.0
                }
            })
            .collect();
        let opts = [
            DepthOptions::default(),
            DepthOptions {
                min_depth_m: 0.9,
                max_depth_m: 2.0,
                ..Default::default()
            },
            DepthOptions {
                border_px: 3,
                stride: 2,
                max_depth_m: 1.5,
                ..Default::default()
            },
            DepthOptions {
                stride: 3,
                depth_scale: 997.0,
                ..Default::default()
            },
            // Stride 1 with a border: each row's kept depths are one slice
            // of the image that starts past the row's first pixel.
            DepthOptions {
                border_px: 4,
                max_depth_m: 1.5,
                ..Default::default()
            },
            DepthOptions {
                min_depth_m: 10.0,
                max_depth_m: 11.0,
                ..Default::default()
            },
        ];
        let i = Intrinsics::new(w, h, 30.0, 31.0, 17.3, 9.8).unwrap();
        for o in &opts {
            for img in [DepthImage::U16(&raw), DepthImage::F32(&metres)] {
                let cloud = depth_to_points(img, &i, o).unwrap();
                let got = RowScan::new(img, &i, o).unwrap().point_bounds();
                if cloud.points.is_empty() {
                    assert_eq!(got, None);
                    continue;
                }
                let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
                for p in &cloud.points {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
                // Per kept row, its points (pixel indices -> image rows).
                let scan = RowScan::new(img, &i, o).unwrap();
                let row_kept: Vec<u32> = (scan.rows.iter())
                    .map(|&v| {
                        let row = v as u32 * w..(v as u32 + 1) * w;
                        cloud.pixels.iter().filter(|p| row.contains(p)).count() as u32
                    })
                    .collect();
                let want = ScanBounds { lo, hi, row_kept };
                assert_eq!(got, Some(want), "{o:?}");
            }
        }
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
    fn border_keeps_the_interior_points_as_they_are() {
        // A border band only drops pixels: the interior's points are those
        // of the whole image, bit for bit, for u16 and f32 depth.
        let (w, h) = (37u32, 23u32);
        let raw: Vec<u16> = (0..w * h).map(|i| ((i * 7919) % 1500) as u16).collect();
        let metres: Vec<f32> = raw.iter().map(|&r| f32::from(r) * 1e-3).collect();
        let i = intr(w, h);
        for img in [DepthImage::U16(&raw), DepthImage::F32(&metres)] {
            let all = depth_to_points(img, &i, &DepthOptions::default()).unwrap();
            for border in [1u32, 4, 11] {
                let opts = DepthOptions {
                    border_px: border,
                    ..Default::default()
                };
                let got = depth_to_points(img, &i, &opts).unwrap();
                let b = border as usize;
                let inside = |p: u32| {
                    let (u, v) = (p as usize % w as usize, p as usize / w as usize);
                    u >= b && u + b < w as usize && v >= b && v + b < h as usize
                };
                let (pixels, points): (Vec<u32>, Vec<Point3>) = (all.pixels.iter())
                    .zip(&all.points)
                    .filter(|(&p, _)| inside(p))
                    .map(|(&p, &q)| (p, q))
                    .unzip();
                assert!(!pixels.is_empty());
                assert_eq!(got.pixels, pixels, "border {border}");
                assert_eq!(got.points, points, "border {border}");
            }
        }
    }

    #[test]
    fn nan_range_border_and_stride() {
        let i = intr(4, 4);
        let mut d = [0.5f32; 16];
        d[5] = f32::NAN;
        d[6] = 9.0;
        let opts = DepthOptions {
            max_depth_m: 2.0,
            border_px: 1,
            ..Default::default()
        };
        let c = depth_to_points(DepthImage::F32(&d), &i, &opts).unwrap();
        assert_eq!(c.pixels, vec![9, 10]);
        let opts = DepthOptions {
            stride: 2,
            ..Default::default()
        };
        let c = depth_to_points(DepthImage::F32(&d), &i, &opts).unwrap();
        assert_eq!(c.pixels, vec![0, 2, 8, 10]);
    }

    #[test]
    fn inf_is_no_data_and_max_depth_is_exclusive() {
        // Regression: with the default (infinite) max_depth_m an inf depth made a point.
        let i = intr(4, 1);
        let d = [f32::INFINITY, 1.0, f32::NEG_INFINITY, 2.0];
        let c = depth_to_points(DepthImage::F32(&d), &i, &DepthOptions::default()).unwrap();
        assert_eq!(c.pixels, vec![1, 3]);
        // Open3D drops z >= depth_trunc: 1000 mm with a 1 m cut is no data.
        let opts = DepthOptions {
            max_depth_m: 1.0,
            ..Default::default()
        };
        let c = depth_to_points(DepthImage::U16(&[999, 1000, 1001, 0]), &i, &opts).unwrap();
        assert_eq!(c.pixels, vec![0]);
        assert_eq!(c.points[0][2], 999f32 / 1000f32);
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
        let bad = DepthOptions {
            stride: 0,
            ..Default::default()
        };
        assert!(depth_to_points(DepthImage::U16(&[1; 4]), &i, &bad).is_err());
        // Regression: a tiny focal length made ray slopes (and points) infinite.
        let tiny = Intrinsics::new(2, 2, 1e-30, 1e-30, 1e30, 0.0).unwrap();
        assert!(
            depth_to_points(DepthImage::U16(&[1; 4]), &tiny, &DepthOptions::default()).is_err()
        );
        // Regression (fuzzing): finite slopes, but a huge cy times the depth
        // overflowed to an infinite point.
        let far_centre = Intrinsics::new(1, 1, 0.8, 0.8, 0.5, 1e38).unwrap();
        assert!(matches!(
            depth_to_points(
                DepthImage::U16(&[65535]),
                &far_centre,
                &DepthOptions::default()
            ),
            Err(PgError::InvalidArgument { arg: "depth", .. })
        ));
        // The same slopes with a small depth make a finite point.
        let near = DepthOptions {
            depth_scale: 1e38,
            ..DepthOptions::default()
        };
        assert!(depth_to_points(DepthImage::U16(&[1]), &far_centre, &near).is_ok());
    }
}
