//! Voxel-grid down-sampling: one output point per occupied voxel, the
//! centroid of the input points in it.
//!
//! Semantics follow Open3D's `PointCloud::voxel_down_sample`: the grid origin
//! is `min_bound - voxel/2` and a point falls in voxel
//! `floor((p - origin) / voxel)`, computed in f64, so the same input gives
//! the same voxels; centroids are accumulated in f64. Output order is the
//! order in which voxels are first touched (Open3D's is a hash order, so
//! compare sorted).
//!
//! Complexity: O(N) expected, one pass after the bounding box. For each
//! axis the exact f32 value of every voxel boundary is found once (a few
//! hundred divisions). A point in the same voxel as its predecessor —
//! consecutive pixels of a depth image mostly are — then costs six f32
//! comparisons and is summed into the current run (f64); a point that is
//! not moves the cell by one on the axes it crossed (one more comparison),
//! or gets it from a multiply corrected against the boundaries — always
//! exactly Open3D's `floor`, never a division per point. The new run's slot
//! comes from a two-level map: super-cells of 4 x 4 x 4 voxels in an
//! open-addressing table, each with a dense block of 64 slots, so that
//! consecutive runs (neighbouring voxels) hit the block already in L1.
//! Axes longer than 65536 voxels have no boundary table; then every key is
//! computed, vectorised, with a division only where the multiply could floor
//! differently.

use crate::linalg::{floor_i64, fold_mul, next_down, next_up, MAX_CELL};
use crate::{PgError, Point3, Result};

/// Down-sampled points and, for each input point, the index of its output point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VoxelDown {
    pub points: Vec<Point3>,
    pub voxel_of_input: Vec<u32>,
}

/// Keys are below 2^63, so this marks "no run yet".
const NO_KEY: u64 = u64::MAX;
/// 1.5 * 2^52: adding and subtracting it rounds an f64 below 2^51 to an integer.
const MAGIC_F64: f64 = 6_755_399_441_055_744.0;
/// Points per block of the vectorised key computation.
const BLOCK: usize = 64;

/// Voxel coordinates and keys of points, as Open3D computes them.
struct Grid {
    origin: [f64; 3],
    voxel: f64,
    inv_voxel: f64,
    /// Key = (cx << shift[0]) | (cy << shift[1]) | cz, each field as wide as
    /// the grid needs (at least 2 bits, for [`SlotMap`]; at most 21:
    /// [`MAX_CELL`]).
    shift: [u32; 2],
}

impl Grid {
    fn new(origin: [f64; 3], hi: [f32; 3], voxel: f64) -> Self {
        // Bits per field: the largest cell index is floor(max_q) < 2^bits.
        let bits: [u32; 3] = std::array::from_fn(|k| {
            (64 - (((f64::from(hi[k]) - origin[k]) / voxel) as u64).leading_zeros()).max(2)
        });
        Self {
            origin,
            voxel,
            inv_voxel: 1.0 / voxel,
            shift: [bits[1] + bits[2], bits[2]],
        }
    }

    /// `floor((x - origin) / voxel)` in f64, exactly Open3D's expression.
    #[inline]
    fn exact(&self, x: f32, axis: usize) -> i64 {
        floor_i64((f64::from(x) - self.origin[axis]) / self.voxel)
    }

    #[inline]
    fn key(&self, c: [i64; 3]) -> u64 {
        ((c[0] as u64) << self.shift[0]) | ((c[1] as u64) << self.shift[1]) | (c[2] as u64)
    }

    /// Keys of a block of [`BLOCK`] points, in a loop LLVM vectorises (two
    /// f64 lanes; the x/y/z interleave undone with shuffles). The quotient is
    /// a multiply by `1 / voxel`, which can differ from Open3D's division by
    /// one ulp; only a quotient within 1e-9 of an integer could floor
    /// differently, and is recomputed with the division. In f64 that
    /// essentially never happens even for quantised depth (1 mm steps against
    /// a 4 mm voxel land 1e-5 voxel away from a boundary once rounded to f32),
    /// whereas an f32 quotient could not tell those apart from the boundary.
    #[inline]
    fn block_keys(&self, block: &[Point3; BLOCK], keys: &mut [u64; BLOCK]) {
        let mut cell = [[0u64; 3]; BLOCK];
        // Per point, non-zero when a quotient is too close to call.
        let mut close = [0u64; BLOCK];
        let (o, inv) = (self.origin, self.inv_voxel);
        for j in 0..BLOCK {
            let mut flags = 0u64;
            for axis in 0..3 {
                let q = (f64::from(block[j][axis]) - o[axis]) * inv;
                let nearest = (q + MAGIC_F64) - MAGIC_F64;
                // Arithmetic selects and integer flags keep the loop branch-free.
                let floor = nearest - f64::from(u8::from(nearest > q));
                let frac = q - floor;
                flags |= u64::from(frac < 1e-9) | u64::from(frac > 1.0 - 1e-9);
                // The integer sits in the low mantissa bits of floor + MAGIC.
                cell[j][axis] = (floor + MAGIC_F64)
                    .to_bits()
                    .wrapping_sub(MAGIC_F64.to_bits());
            }
            close[j] = flags;
        }
        if close.iter().any(|&c| c != 0) {
            for j in 0..BLOCK {
                if close[j] != 0 {
                    cell[j] = std::array::from_fn(|axis| self.exact(block[j][axis], axis) as u64);
                }
            }
        }
        let [sx, sy] = self.shift;
        for j in 0..BLOCK {
            let c = cell[j];
            keys[j] = (c[0] << sx) | (c[1] << sy) | c[2];
        }
    }
}

/// Axes up to this many voxels get a boundary table ([`Boundaries`]).
const MAX_TABLE_CELLS: usize = 1 << 16;

/// Exact voxel boundaries of one axis as f32 thresholds: `t[c]` is the
/// smallest f32 whose Open3D cell `floor((x - o) / voxel)` is at least `c`
/// (`t[0] = -inf`, `t[n + 1] = +inf`). The cell is monotone in `x`, so `x`
/// is in cell `c` exactly when `t[c] <= x < t[c + 1]`: membership of the
/// current voxel is six f32 comparisons, and a new point's cell is a
/// multiply plus at most a one-step correction — no division per point.
/// Each threshold is found once, from `o + c * voxel` nudged by ulps.
struct Boundaries {
    t: Vec<f32>,
    origin: f64,
    inv_voxel: f64,
}

impl Boundaries {
    fn new(grid: &Grid, axis: usize, n_cells: usize) -> Self {
        let mut t = Vec::with_capacity(n_cells + 2);
        t.push(f32::NEG_INFINITY);
        for c in 1..=n_cells as i64 {
            let mut x = (grid.origin[axis] + c as f64 * grid.voxel) as f32;
            while grid.exact(x, axis) >= c {
                x = next_down(x);
            }
            while grid.exact(x, axis) < c {
                x = next_up(x);
            }
            t.push(x);
        }
        t.push(f32::INFINITY);
        Self {
            t,
            origin: grid.origin[axis],
            inv_voxel: grid.inv_voxel,
        }
    }

    /// The cell of `x`, known to be outside cell `c`: usually a neighbour
    /// (consecutive points), found with one more comparison.
    #[inline(always)]
    fn step(&self, c: usize, x: f32) -> usize {
        if x < self.t[c] {
            if c > 0 && x >= self.t[c - 1] {
                return c - 1;
            }
        } else if x < self.t[c + 2] {
            return c + 1; // x >= t[c + 1] (it is not in c), so c + 2 exists
        }
        self.cell(x)
    }

    /// The cell of `x` (finite, inside the cloud's bounds).
    #[inline(never)]
    fn cell(&self, x: f32) -> usize {
        let estimate = floor_i64((f64::from(x) - self.origin) * self.inv_voxel);
        let mut c = (estimate.max(0) as usize).min(self.t.len() - 2);
        while x < self.t[c] {
            c -= 1;
        }
        while x >= self.t[c + 1] {
            c += 1;
        }
        c
    }
}

/// Open-addressing (linear probing) map from a super-cell key to its block.
/// Cheaper than a general hash map for this one job: keys are `u64` below
/// 2^63 and nothing is ever removed. Keys are stored plus one so that a
/// zeroed (calloc) table is empty.
struct BlockTable {
    /// (key + 1, block); key + 1 == 0 marks an empty entry.
    entries: Vec<(u64, u32)>,
    mask: usize,
    len: usize,
}

impl BlockTable {
    /// A table for about `n` keys (it grows past 70 % load).
    fn with_capacity(n: usize) -> Self {
        let size = (n + n / 2).max(16).next_power_of_two();
        Self {
            entries: vec![(0, 0); size],
            mask: size - 1,
            len: 0,
        }
    }

    #[inline]
    fn home(&self, key: u64) -> usize {
        (fold_mul(key, 0x9E37_79B9_7F4A_7C15) >> 20) as usize & self.mask
    }

    /// The block of `key`, inserting `next` (and returning it) if absent.
    fn get_or_insert(&mut self, key: u64, next: u32) -> u32 {
        let tagged = key + 1;
        let mut i = self.home(key);
        loop {
            let (k, block) = self.entries[i];
            if k == tagged {
                return block;
            }
            if k == 0 {
                self.entries[i] = (tagged, next);
                self.len += 1;
                if 10 * self.len > 7 * self.entries.len() {
                    self.grow();
                }
                return next;
            }
            i = (i + 1) & self.mask;
        }
    }

    #[cold]
    fn grow(&mut self) {
        let old = std::mem::replace(self, Self::with_capacity(2 * self.entries.len()));
        for &(k, block) in &old.entries {
            if k != 0 {
                let mut i = self.home(k - 1);
                while self.entries[i].0 != 0 {
                    i = (i + 1) & self.mask;
                }
                self.entries[i] = (k, block);
            }
        }
        self.len = old.len;
    }
}

/// Voxel key -> output slot, in two levels: a hash table of super-cells of
/// 4 x 4 x 4 voxels, each owning a dense block of 64 slots. Consecutive runs
/// are neighbouring voxels, nearly always in the super-cell of the previous
/// run, whose block is hot in L1: one indexed load instead of a probe into a
/// table of every voxel (which misses cache).
struct SlotMap {
    supers: BlockTable,
    /// Per block, slot + 1 of each of its 64 voxels (0: not seen yet).
    blocks: Vec<[u32; 64]>,
    /// Bit positions of the x and y fields in a key (z is at 0).
    shift: [u32; 2],
    /// The two low bits of every field: cleared, a key names its super-cell.
    low_bits: u64,
    last_super: u64,
    last_block: u32,
}

impl SlotMap {
    #[inline(never)]
    fn switch_super(&mut self, super_key: u64) {
        let fresh = self.blocks.len() as u32;
        self.last_block = self.supers.get_or_insert(super_key, fresh);
        if self.last_block == fresh {
            self.blocks.push([0; 64]);
        }
        self.last_super = super_key;
    }

    fn new(n: usize, shift: [u32; 2]) -> Self {
        Self {
            supers: BlockTable::with_capacity(n / 64 + 16),
            blocks: Vec::with_capacity(n / 64 + 16),
            shift,
            low_bits: (3 << shift[0]) | (3 << shift[1]) | 3,
            last_super: NO_KEY,
            last_block: 0,
        }
    }

    /// The slot of voxel `key`, inserting `next` (and returning it) if absent.
    #[inline(always)]
    fn get_or_insert(&mut self, key: u64, next: u32) -> u32 {
        let super_key = key & !self.low_bits;
        if super_key != self.last_super {
            self.switch_super(super_key);
        }
        let [sx, sy] = self.shift;
        // x varies fastest along an image row, so x neighbours share a cache
        // line: one z-slice of the block (4 x 4 voxels) is 64 bytes.
        let local = ((key & 3) << 4 | ((key >> sy) & 3) << 2 | ((key >> sx) & 3)) as usize;
        // `last_block` always indexes `blocks` once a super-cell was entered.
        let entry = &mut self.blocks[self.last_block as usize][local];
        if *entry == 0 {
            *entry = next + 1;
            next
        } else {
            *entry - 1
        }
    }
}

/// Per-voxel sums, the slot lookup, and the current run.
struct Accumulator {
    slot_of_key: SlotMap,
    /// Per voxel: sum of x, y, z and the count, in f64 like Open3D.
    sums: Vec<[f64; 4]>,
    voxel_of_input: Vec<u32>,
    run_key: u64,
    run_slot: u32,
    /// Sum of the current run's points and their count.
    run: [f64; 4],
}

impl Accumulator {
    fn new(n: usize, shift: [u32; 2]) -> Self {
        Self {
            slot_of_key: SlotMap::new(n, shift),
            // A depth frame has about 7 points per 4 mm voxel; this grows if needed.
            sums: Vec::with_capacity(n / 6 + 16),
            voxel_of_input: Vec::with_capacity(n),
            run_key: NO_KEY,
            run_slot: 0,
            run: [0.0; 4],
        }
    }

    #[inline(always)]
    fn add(&mut self, key: u64, p: &Point3) {
        if key != self.run_key {
            self.start_run(key);
        }
        self.push(p);
    }

    /// Add `p` to the current run.
    #[inline(always)]
    fn push(&mut self, p: &Point3) {
        self.run[0] += f64::from(p[0]);
        self.run[1] += f64::from(p[1]);
        self.run[2] += f64::from(p[2]);
        self.run[3] += 1.0;
        self.voxel_of_input.push(self.run_slot);
    }

    /// Flush the finished run and find (or create) the slot of `key`.
    #[inline(always)]
    fn start_run(&mut self, key: u64) {
        self.flush();
        let next = self.sums.len() as u32;
        let slot = self.slot_of_key.get_or_insert(key, next);
        if slot == next {
            self.sums.push([0.0; 4]);
        }
        (self.run_key, self.run_slot) = (key, slot);
    }

    /// Add the finished run to its voxel.
    #[inline(always)]
    fn flush(&mut self) {
        if let Some(acc) = self.sums.get_mut(self.run_slot as usize) {
            for (a, r) in acc.iter_mut().zip(&self.run) {
                *a += r;
            }
        }
        self.run = [0.0; 4];
    }
}

/// Down-sample `points` to voxel centroids.
///
/// # Errors
/// [`PgError::InvalidArgument`] for a non-positive voxel size, a non-finite
/// point, or a cloud whose extent exceeds a million voxels per axis.
pub fn voxel_down_sample(points: &[Point3], voxel: f64) -> Result<VoxelDown> {
    crate::check_positive(voxel, "voxel")?;
    let Some((lo, hi)) = crate::linalg::bounds(points) else {
        crate::check_finite(points, "points")?;
        return Ok(VoxelDown::default()); // empty
    };
    let origin = lo.map(|l| f64::from(l) - voxel * 0.5);
    for k in 0..3 {
        if ((f64::from(hi[k]) - origin[k]) / voxel) >= MAX_CELL as f64 {
            return Err(PgError::invalid(
                "voxel",
                format!(
                    "too small for the cloud's extent ({:.3} m on axis {k})",
                    f64::from(hi[k]) - f64::from(lo[k])
                ),
            ));
        }
    }
    let grid = Grid::new(origin, hi, voxel);
    let mut acc = Accumulator::new(points.len(), grid.shift);
    let n_cells: [usize; 3] = std::array::from_fn(|k| grid.exact(hi[k], k) as usize);
    if n_cells.iter().all(|&n| n < MAX_TABLE_CELLS) {
        let axes: [Boundaries; 3] = std::array::from_fn(|k| Boundaries::new(&grid, k, n_cells[k]));
        let Some(first) = points.first() else {
            return Ok(VoxelDown::default());
        };
        // The run, its slot and the current voxel's bounds are locals here;
        // `acc` only provides the outputs and the slot map.
        let Accumulator {
            slot_of_key: map,
            sums,
            voxel_of_input,
            ..
        } = &mut acc;
        let mut c: [usize; 3] = std::array::from_fn(|k| axes[k].cell(first[k]));
        let mut lo: [f32; 3] = std::array::from_fn(|k| axes[k].t[c[k]]);
        let mut hi: [f32; 3] = std::array::from_fn(|k| axes[k].t[c[k] + 1]);
        let mut slot = map.get_or_insert(grid.key(c.map(|c| c as i64)), 0);
        sums.push([0.0; 4]);
        let mut run = [0f64; 4];
        for p in points {
            let inside = (p[0] >= lo[0])
                & (p[0] < hi[0])
                & (p[1] >= lo[1])
                & (p[1] < hi[1])
                & (p[2] >= lo[2])
                & (p[2] < hi[2]);
            if !inside {
                for k in 0..3 {
                    if (p[k] < lo[k]) | (p[k] >= hi[k]) {
                        c[k] = axes[k].step(c[k], p[k]);
                        lo[k] = axes[k].t[c[k]];
                        hi[k] = axes[k].t[c[k] + 1];
                    }
                }
                let acc = &mut sums[slot as usize];
                for (a, r) in acc.iter_mut().zip(&run) {
                    *a += r;
                }
                run = [0.0; 4];
                let next = sums.len() as u32;
                slot = map.get_or_insert(grid.key(c.map(|c| c as i64)), next);
                if slot == next {
                    sums.push([0.0; 4]);
                }
            }
            run[0] += f64::from(p[0]);
            run[1] += f64::from(p[1]);
            run[2] += f64::from(p[2]);
            run[3] += 1.0;
            voxel_of_input.push(slot);
        }
        for (a, r) in sums[slot as usize].iter_mut().zip(&run) {
            *a += r;
        }
    } else {
        // Huge extents: no boundary tables; keys block by block.
        let blocks = points.chunks_exact(BLOCK);
        let rest = blocks.remainder();
        let mut keys = [0u64; BLOCK];
        for block in blocks {
            let block: &[Point3; BLOCK] = block
                .try_into()
                .map_err(|_| PgError::invalid("points", "internal: block size"))?;
            grid.block_keys(block, &mut keys);
            for (p, &key) in block.iter().zip(&keys) {
                acc.add(key, p);
            }
        }
        for p in rest {
            acc.add(grid.key(std::array::from_fn(|k| grid.exact(p[k], k))), p);
        }
        acc.flush();
    }
    let points = acc
        .sums
        .iter()
        .map(|s| {
            [
                (s[0] / s[3]) as f32,
                (s[1] / s[3]) as f32,
                (s[2] / s[3]) as f32,
            ]
        })
        .collect();
    Ok(VoxelDown {
        points,
        voxel_of_input: acc.voxel_of_input,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn averages_per_voxel_and_maps_inputs() {
        let pts = [
            [0.0, 0.0, 0.0],
            [0.02, 0.0, 0.0],
            [0.3, 0.0, 0.0],
            [0.01, 0.01, 0.0],
        ];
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

    /// Brute force: group by Open3D's f64 floor, voxels in first-touch order.
    fn reference(pts: &[Point3], voxel: f64) -> (Vec<[f64; 3]>, Vec<u32>) {
        let lo: [f64; 3] = std::array::from_fn(|k| {
            pts.iter()
                .map(|p| p[k] as f64)
                .fold(f64::INFINITY, f64::min)
        });
        let mut slot_of = std::collections::HashMap::new();
        let mut sums: Vec<[f64; 4]> = Vec::new();
        let mut map = Vec::new();
        for p in pts {
            let c: [i64; 3] = std::array::from_fn(|k| {
                ((p[k] as f64 - (lo[k] - voxel * 0.5)) / voxel).floor() as i64
            });
            let slot = *slot_of.entry(c).or_insert_with(|| {
                sums.push([0.0; 4]);
                sums.len() - 1
            });
            for k in 0..3 {
                sums[slot][k] += p[k] as f64;
            }
            sums[slot][3] += 1.0;
            map.push(slot as u32);
        }
        (
            sums.iter()
                .map(|s| [s[0] / s[3], s[1] / s[3], s[2] / s[3]])
                .collect(),
            map,
        )
    }

    fn check_against_reference(pts: &[Point3], voxel: f64) {
        let d = voxel_down_sample(pts, voxel).unwrap();
        let (want, map) = reference(pts, voxel);
        assert_eq!(d.voxel_of_input, map);
        assert_eq!(d.points.len(), want.len());
        for (got, want) in d.points.iter().zip(&want) {
            for k in 0..3 {
                assert!(
                    (got[k] as f64 - want[k]).abs() <= 1e-6 * want[k].abs().max(1.0),
                    "{got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn floors_like_a_division_on_voxel_boundaries() {
        // Quotients that land on (or within an ulp of) integers, where a
        // multiply by 1/voxel and a division can disagree.
        let pts: Vec<Point3> = (0..2000)
            .map(|i| [i as f32 * 0.05, (i % 7) as f32 * 0.3, 0.0])
            .collect();
        check_against_reference(&pts, 0.1);
        // Depth-like: 1 mm quantised z against a 4 mm voxel, rows of pixels.
        let pts: Vec<Point3> = (0..40_000)
            .map(|i| {
                let (u, v) = ((i % 200) as f32, (i / 200) as f32);
                let z = (400.0 + (v * 1.7 + u * 0.3).floor()) / 1000.0;
                [(u - 100.0) / 400.0 * z, (v - 100.0) / 400.0 * z, z]
            })
            .collect();
        check_against_reference(&pts, 0.004);
    }

    #[test]
    fn random_clouds_and_the_wide_grid_fallback() {
        let mut s = 11u64;
        let mut rnd = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 40) as f32 / (1u64 << 24) as f32
        };
        let cloud: Vec<Point3> = (0..20_000)
            .map(|_| [rnd() - 0.5, rnd() * 0.3, 3.0 + rnd()])
            .collect();
        check_against_reference(&cloud, 0.013); // boundary tables
        let wide: Vec<Point3> = (0..20_000).map(|_| [rnd() * 100.0, rnd(), rnd()]).collect();
        check_against_reference(&wide, 0.001); // 100k cells on x: per-point keys
    }
}
