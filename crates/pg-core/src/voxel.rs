//! Voxel-grid down-sampling: one output point per occupied voxel, the
//! centroid of the input points in it — from a point cloud
//! ([`voxel_down_sample`]) or straight from a depth image
//! ([`depth_to_voxels`], the same voxels as down-sampling
//! [`crate::depth::depth_to_points`]'s cloud, without materialising it).
//!
//! Semantics follow Open3D's `PointCloud::voxel_down_sample`: the grid origin
//! is `min_bound - voxel/2` and a point falls in voxel
//! `floor((p - origin) / voxel)`, computed in f64, so the same input gives
//! the same voxels; centroids are accumulated in f64 (and the sums are
//! exact, see below). Output order is the order in which voxels are first
//! touched (Open3D's is a hash order, so compare sorted).
//!
//! Complexity: O(N) expected, two passes (bounds, then voxels; for a depth
//! image the bounds come from per-row and per-column depth extremes, see
//! [`crate::depth`]). Points go through in chunks (a depth image: a row at a
//! time) as coordinate columns:
//! - keys, and the cache line and block index each key's lookup needs, in
//!   loops LLVM vectorises (AVX-512 or AVX2 when the CPU has them, chosen at
//!   run time). On x and y the quotient is taken in f32, eight lanes to an
//!   AVX2 register: with a bound on its rounding error (`QuickAxis`), a
//!   fraction farther than that from an integer has Open3D's floor, and the
//!   few others (0.03 % of the bench frame's points) are redone with
//!   Open3D's f64 division. z, whose quantised depths land on cell
//!   boundaries often, is divided in f64 outright. Either way the cell is
//!   exactly Open3D's `floor`. A key is a `u32` when the grid's three
//!   fields fit in 31 bits (most frames: 4 mm voxels, 4 m on each axis), so the key
//!   loops run eight lanes wide, and a `u64` otherwise;
//! - then the points are split into runs of consecutive same-voxel points
//!   (consecutive pixels of a depth image mostly share a voxel): a
//!   vectorised comparison of each key with the one before it, then a
//!   scalar pass for the chunk's prefix sums. Scalar passes without
//!   data-dependent branches then find each run's slot (super-cells
//!   of 4 x 4 x 4 voxels, answered from a small cache in L1, each with a
//!   dense block of 64 slots), and add each run's sum — a difference of two
//!   prefix sums of the chunk — to its voxel (`Voxels`).
//!
//! The prefix sums restart at every chunk, so they stay below CHUNK times
//! the largest coordinate and every one of them is exact in f64 (f32 values
//! have 24-bit mantissas; this fails only for a coordinate within about a
//! micrometre of 0 beside others of metres, which then rounds by 2^-53 of
//! the chunk's sum). A run's sum and a voxel's sum are then exact too, so
//! they do not depend on how points were split into chunks and runs: a
//! depth image (rows, skipped pixels) and the cloud of its points (chunks of
//! CHUNK) give the same bits, as Open3D's own sequential f64 sums would (and
//! so would bands of rows merged from threads); a prefix over the whole
//! cloud would reach 10^5 m on a depth frame, and round.
//!
//! Pixels without depth get a key of their own (`Key::NONE`) and weight 0:
//! they join the current run without adding to it, and the point after them
//! starts a new run, whatever its voxel. Splitting a run changes no sum (the
//! sums are exact) and no voxel order (a voxel's slot is found again), and
//! it lets the run heads be found without carrying the last valid key.

use crate::depth::{DepthImage, DepthOptions, Intrinsics, RowScan, ScanBounds};
use crate::linalg::{floor_i64, fold_mul, MAX_CELL};
use crate::simd;
use crate::{PgError, Point3, Result};

/// Down-sampled points and, for each input point, the index of its output point.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VoxelDown {
    pub points: Vec<Point3>,
    pub voxel_of_input: Vec<u32>,
}

/// Points per chunk of the kernel (a depth image goes a row at a time).
const CHUNK: usize = 512;

/// Per point of a chunk: its voxel key, whether its x or y quotient was too
/// close to an integer to trust ([`QuickAxis`]), and `line | local <<
/// LOCAL_AT`: the line of its super-cell in the direct-mapped cache and the
/// voxel's index in the super-cell's block. Computed in the vectorised key
/// loops, so the scalar loops do not take the key apart.
struct KeyLanes<K> {
    keys: Box<[K; CHUNK]>,
    close: Box<[u32; CHUNK]>,
    line_local: Box<[u32; CHUNK]>,
    /// The key of the point's x and y cells with a z cell of 0.
    xy: Box<[K; CHUNK]>,
    /// The coordinates and the point's weight (1, or 0 for a point to
    /// skip), for the prefix sums: one 4-lane conversion and add each.
    quad: Box<[[f32; 4]; CHUNK]>,
    /// 1 where a run starts: a valid point whose key differs from the
    /// point before it (a skipped point has [`Key::NONE`]).
    head: Box<[K; CHUNK]>,
}

impl<K: Key> KeyLanes<K> {
    fn new() -> Self {
        Self {
            keys: Box::new([K::ZERO; CHUNK]),
            close: Box::new([0; CHUNK]),
            line_local: Box::new([0; CHUNK]),
            xy: Box::new([K::ZERO; CHUNK]),
            quad: Box::new([[0.0; 4]; CHUNK]),
            head: Box::new([K::ZERO; CHUNK]),
        }
    }
}

/// Cell `cell` on `axis`'s share of `line | local << LOCAL_AT`.
///
/// The cache line is spatial, not hashed: [`LINE_BITS`] bits of the
/// super-cell's x, y and z, so the 1024 lines tile a 1024 x 8 x 8 voxel
/// region and the super-cells one image row sweeps (mostly along x) do not
/// evict each other before the next rows come back to them. (With 64 lines
/// along x, a row wider than 256 voxels — a table 1.2 m across at 4 mm —
/// evicted its own left end with its right end: a miss on 17 % of runs of
/// the bench frame, against 3 % now, near the 2.6 % of first touches.)
/// Inside the block, x varies fastest, so x neighbours share a cache line:
/// one z-slice of the block (4 x 4 voxels) is 64 bytes.
#[inline(always)]
fn line_local_of(cell: u32, axis: usize) -> u32 {
    const LINE_SHIFT: [u32; 3] = [0, LINE_BITS[0], LINE_BITS[0] + LINE_BITS[1]];
    const LOCAL_SHIFT: [u32; 3] = [0, 2, 4];
    let line = ((cell >> 2) & ((1 << LINE_BITS[axis]) - 1)) << LINE_SHIFT[axis];
    let local = (cell & 3) << LOCAL_SHIFT[axis];
    line | local << LOCAL_AT
}

/// Voxel coordinates and keys of points, as Open3D computes them.
#[derive(Debug, Clone, Copy)]
struct Grid {
    origin: [f64; 3],
    voxel: f64,
    /// Key = (cx << shift[0]) | (cy << shift[1]) | cz, each field as wide as
    /// the grid needs (at least 2 bits, for the super-cells; at most 20:
    /// [`MAX_CELL`]), in a `u32` or `u64` ([`Key`]).
    shift: [u32; 2],
    /// Width of each key field.
    bits: [u32; 3],
    /// x and y cells in f32 (see [`QuickAxis`]).
    quick: [QuickAxis; 2],
}

/// An axis's quotient in f32, eight lanes to an AVX2 register instead of
/// four: `(x - origin) * inv` with both rounded to f32. It is within
/// `margin` of Open3D's f64 quotient, so a fraction farther than that from
/// an integer has Open3D's floor; the others are redone exactly.
#[derive(Debug, Clone, Copy)]
struct QuickAxis {
    origin: f32,
    inv: f32,
    margin: f32,
}

impl QuickAxis {
    /// For coordinates within `lo..=hi`.
    fn new(origin: f64, lo: f64, hi: f64, voxel: f64) -> Self {
        // Rounding to f32 (unit roundoff u) the origin (u|o|), the
        // difference (u(|x| + |o|)), 1/voxel (u relative) and the product (u
        // relative) moves the quotient by at most u((3|o| + 2|x|) / voxel +
        // |q|); Open3D's own f64 rounding adds ~2^-52 |q|. Doubled, to spare
        // the second-order terms a proof.
        let u = f64::from(f32::EPSILON) / 2.0;
        let (x, o) = (lo.abs().max(hi.abs()), origin.abs());
        let q_max = (x + o) / voxel;
        let margin = 2.0 * (u * ((3.0 * o + 2.0 * x) / voxel + q_max) + q_max * 2f64.powi(-50));
        Self {
            origin: origin as f32,
            inv: (1.0 / voxel) as f32,
            // Past 1/2 every fraction is "close": always exact, never wrong.
            margin: margin.min(0.5) as f32,
        }
    }

    /// The cell of `x`, clamped to `0..=MAX_CELL` (NaN to 0), and whether
    /// it must be redone exactly.
    #[inline(always)]
    fn cell(&self, x: f32) -> (u32, bool) {
        let q = (x - self.origin) * self.inv;
        // Clamped by selects (a NaN fails both), so the conversion is in
        // range: a valid point's q already is.
        let q = if q > 0.0 { q } else { 0.0 };
        let q = if q < MAX_CELL as f32 {
            q
        } else {
            MAX_CELL as f32
        };
        // SAFETY: 0 <= q <= MAX_CELL < 2^31, not NaN.
        let cell: i32 = unsafe { q.to_int_unchecked() };
        // Exact: q and the integer below it are less than 2 apart.
        let frac = q - cell as f32;
        (
            cell as u32,
            (frac <= self.margin) | (frac >= 1.0 - self.margin),
        )
    }
}

impl Grid {
    fn new(origin: [f64; 3], hi: [f32; 3], voxel: f64) -> Self {
        // Bits per field: the largest cell index is floor(max_q) < 2^bits.
        let bits: [u32; 3] = std::array::from_fn(|k| {
            (64 - (((f64::from(hi[k]) - origin[k]) / voxel) as u64).leading_zeros()).max(2)
        });
        let quick = std::array::from_fn(|k| {
            QuickAxis::new(origin[k], origin[k] + voxel * 0.5, f64::from(hi[k]), voxel)
        });
        Self {
            origin,
            voxel,
            shift: [bits[1] + bits[2], bits[2]],
            bits,
            quick,
        }
    }

    /// The cell of each axis packed in `key`.
    #[inline]
    fn cells_of(&self, key: u64) -> [u32; 3] {
        let field = |shift: u32, bits: u32| ((key >> shift) & ((1u64 << bits) - 1)) as u32;
        [
            field(self.shift[0], self.bits[0]),
            field(self.shift[1], self.bits[1]),
            field(0, self.bits[2]),
        ]
    }

    /// `line | local << LOCAL_AT` of `key`, as [`Self::chunk_keys`] computes it.
    #[inline(never)]
    fn line_local(&self, key: u64) -> u32 {
        let c = self.cells_of(key);
        (0..3).fold(0, |ll, k| ll | line_local_of(c[k], k))
    }

    /// The bits of a key that name its super-cell (all but the two low bits
    /// of each field).
    fn super_mask(&self) -> u64 {
        !((3 << self.shift[0]) | (3 << self.shift[1]) | 3)
    }

    /// `floor((x - origin) / voxel)` in f64, exactly Open3D's expression.
    #[inline]
    fn exact(&self, x: f32, axis: usize) -> i64 {
        floor_i64((f64::from(x) - self.origin[axis]) / self.voxel)
    }

    /// Keys of a chunk of points given as coordinate columns, into
    /// `keys[..len]`, in two loops that vectorise: x and y in f32, eight
    /// lanes wide; then z, by Open3D's f64 division, and the keys. Only
    /// points of weight 1 must be finite and inside the grid; those of
    /// weight 0 get [`Key::NONE`]. `weight` becomes the last lane of
    /// `lanes.quad`.
    #[inline(always)]
    fn chunk_keys<K: Key>(&self, cols: [&[f32]; 3], weight: &[f32], lanes: &mut KeyLanes<K>) {
        let len = cols[0].len().min(CHUNK);
        let KeyLanes {
            keys,
            close,
            line_local,
            xy,
            quad,
            head: _,
        } = lanes;
        let [xs, ys, zs] = cols.map(|c| &c[..len]);
        let outs = (xy[..len].iter_mut())
            .zip(&mut close[..len])
            .zip(&mut line_local[..len])
            .zip(&mut quad[..len]);
        let ins = xs.iter().zip(ys).zip(zs.iter().zip(&weight[..len]));
        for ((((out_xy, near), ll), four), ((&x, &y), (&z, &weight))) in outs.zip(ins) {
            let (cx, near_x) = self.quick[0].cell(x);
            let (cy, near_y) = self.quick[1].cell(y);
            *out_xy = K::of_cells([cx, cy, 0], self.shift);
            *near = u32::from(near_x | near_y);
            *ll = line_local_of(cx, 0) | line_local_of(cy, 1);
            *four = [x, y, z, weight];
        }
        // z by Open3D's division itself: depth quantised in 1 mm steps lands
        // on a 4 mm boundary every fourth raw value, too often for a quick
        // quotient's re-check; the divider runs beside the other work.
        let outs = keys[..len].iter_mut().zip(&mut line_local[..len]);
        let ins = xy[..len].iter().zip(zs.iter().zip(&weight[..len]));
        for ((key, ll), (&xy, (&z, &weight))) in outs.zip(ins) {
            let q = (f64::from(z) - self.origin[2]) / self.voxel;
            let q = if q > 0.0 { q } else { 0.0 };
            let q = if q < MAX_CELL as f64 {
                q
            } else {
                MAX_CELL as f64
            };
            // i32, not i64: AVX2 converts f64 <-> i32 lanes, not i64 ones.
            // SAFETY: 0 <= q <= MAX_CELL < 2^31, not NaN.
            let cz = unsafe { q.to_int_unchecked::<i32>() } as u32;
            let cell_key = xy.with_z(cz);
            *key = if weight != 0.0 { cell_key } else { K::NONE };
            *ll |= line_local_of(cz, 2);
        }
    }

    /// The exact key of point `p`, with Open3D's division.
    #[inline(never)]
    fn exact_key<K: Key>(&self, p: [f32; 3]) -> K {
        // In range for a point of the grid: 0 <= cell < 2^bits.
        K::of_cells(
            std::array::from_fn(|k| self.exact(p[k], k) as u32),
            self.shift,
        )
    }

    /// Whether keys fit in a `u32` below [`Key::NONE`].
    fn fits_u32(&self) -> bool {
        self.bits.iter().sum::<u32>() <= 31
    }
}

/// Open-addressing (linear probing) map from a super-cell key to its block.
/// Cheaper than a general hash map for this one job: keys are below 2^31
/// (`u32`) or 2^60 (`u64`) and nothing is ever removed. Keys are stored plus
/// one so that a zeroed (calloc) table is empty.
struct BlockTable<K> {
    /// ([`Key::tag`] of the key, block); 0 marks an empty entry.
    entries: Vec<(K, u32)>,
    mask: usize,
    len: usize,
    /// The key's field shifts ([`Grid`]).
    shift: [u32; 2],
}

impl<K: Key> BlockTable<K> {
    /// A table for about `n` keys (it grows past 70 % load) of `grid`.
    fn with_capacity(n: usize, shift: [u32; 2]) -> Self {
        let size = (n + n / 2).max(16).next_power_of_two();
        Self {
            entries: vec![(K::ZERO, 0); size],
            mask: size - 1,
            len: 0,
            shift,
        }
    }

    /// [`Self::with_capacity`], or [`PgError::OutOfMemory`].
    fn try_with_capacity(n: usize, shift: [u32; 2]) -> Result<Self> {
        const WHAT: &str = "the voxel pass's super-cell table";
        let size = (n.saturating_add(n / 2).max(16).checked_next_power_of_two()).ok_or(
            PgError::OutOfMemory {
                what: WHAT,
                bytes: usize::MAX,
            },
        )?;
        Ok(Self {
            entries: PgError::try_filled(size, (K::ZERO, 0), WHAT)?,
            mask: size - 1,
            len: 0,
            shift,
        })
    }

    /// How many more keys fit before the table grows.
    fn room(&self) -> usize {
        (7 * self.entries.len() / 10).saturating_sub(self.len)
    }

    /// Room for `more` keys without growing in [`Self::get_or_insert`]
    /// (whose growth aborts on failure), rehashed into a larger table now
    /// if need be, or [`PgError::OutOfMemory`]. For a merge, whose count
    /// of new keys is known.
    fn reserve(&mut self, more: usize) -> Result<()> {
        if self.room() >= more {
            return Ok(());
        }
        let wanted = (self.len.saturating_add(more)).max(2 * self.entries.len() * 7 / 10);
        let mut grown = Self::try_with_capacity(wanted, self.shift)?;
        grown.rehash_from(&self.entries);
        grown.len = self.len;
        *self = grown;
        Ok(())
    }

    /// Enter every key of `entries` (another table's), which are distinct.
    fn rehash_from(&mut self, entries: &[(K, u32)]) {
        for &(k, block) in entries {
            if k != K::ZERO {
                let mut i = self.home(k.widen() - 1);
                while self.entries[i].0 != K::ZERO {
                    i = (i + 1) & self.mask;
                }
                self.entries[i] = (k, block);
            }
        }
    }

    /// The first entry to probe for a super-cell: a multiplicative hash of
    /// all but the low two bits of its x, which pick the entry in a group
    /// of four (32 or 64 bytes, within one cache line). Most lookups are of
    /// a super-cell new to the table, and an image row meets its new ones
    /// mostly along x: four in a row then share a cache line instead of
    /// each missing the cache.
    #[inline]
    fn home(&self, key: u64) -> usize {
        let x_low_at = self.shift[0] + 2;
        let x_low = (key >> x_low_at) & 3;
        let group = fold_mul(key & !(3 << x_low_at), 0x9E37_79B9_7F4A_7C15) >> 20;
        (group << 2 | x_low) as usize & self.mask
    }

    /// The block of `key`, if it has one.
    fn get(&self, key: u64) -> Option<u32> {
        let tagged = K::tag(key);
        let mut i = self.home(key);
        // Terminates: the table is never full (it grows past 70 %).
        loop {
            let (k, block) = self.entries[i];
            if k == tagged {
                return Some(block);
            }
            if k == K::ZERO {
                return None;
            }
            i = (i + 1) & self.mask;
        }
    }

    /// The block of `key`, inserting `next` (and returning it) if absent.
    fn get_or_insert(&mut self, key: u64, next: u32) -> u32 {
        let tagged = K::tag(key);
        let mut i = self.home(key);
        loop {
            let (k, block) = self.entries[i];
            if k == tagged {
                return block;
            }
            if k == K::ZERO {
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

    /// [`Self::get_or_insert`]'s growth (a merge reserves first,
    /// [`Self::reserve`]).
    #[cold]
    fn grow(&mut self) {
        let old = std::mem::replace(
            self,
            Self::with_capacity(2 * self.entries.len(), self.shift),
        );
        self.rehash_from(&old.entries);
        self.len = old.len;
    }
}

/// Bits of a super-cell's x, y, z in its cache line, and where the voxel's
/// block index starts in `line | local << LOCAL_AT`.
const LINE_BITS: [u32; 3] = [8, 1, 1];
const LOCAL_AT: u32 = 10;
/// Entries of the direct-mapped cache of recently used super-cells.
const SUPER_CACHE: usize = 1 << (LINE_BITS[0] + LINE_BITS[1] + LINE_BITS[2]);

/// The state of one down-sampling pass: voxel key -> slot, per-slot sums,
/// and the voxel of the previous point.
///
/// Slots are numbered from 1. Slot 0 of `sums` is a scratch target (the
/// "previous run" of the first points): written, never read as data.
///
/// Voxel key -> slot is two levels: a hash table of super-cells of
/// 4 x 4 x 4 voxels ([`BlockTable`]), each owning a dense block of 64 slots.
/// Consecutive points are neighbouring voxels, nearly always in a super-cell
/// seen a moment ago: a direct-mapped cache of 1024 super-cells (8 or 16 KiB, in L1)
/// answers those, and the table is only probed on a cache miss.
///
/// Points go through lean loops per chunk (see [`Voxels::add_chunk`]):
/// over the points, the heads of runs of consecutive same-voxel points
/// (consecutive pixels mostly share a voxel: a run is about 2.5 points),
/// then the chunk's prefix sums;
/// over the runs, the block of each run's super-cell (misses, a few percent,
/// listed and answered after the loop, so that no call sits in it; the runs
/// of a chunk that miss on the same super-cell probe the table once); over the
/// runs again, a slot per run, with no data-dependent branch (the slot of a
/// new voxel is a select, and the block entry is written back either way),
/// and, a step behind, each run adds the prefix sum at its end minus the one
/// at its start to its voxel. So the lookup is paid per run, not per point,
/// and no loop waits on store-to-load forwarding of a per-point sum or
/// mispredicts a branch per run.
struct Voxels<K> {
    grid: Grid,
    supers: BlockTable<K>,
    /// Per block, the slot of each of its 64 voxels (0: not seen yet).
    blocks: Vec<[u32; 64]>,
    /// ([`Key::tag`] of the super-cell, block); 0 is an empty entry.
    cache: Box<[(K, u32); SUPER_CACHE]>,
    /// Per slot: sum of x, y, z and the count, in f64 like Open3D. Before a
    /// chunk it is grown to hold a new voxel per point, so a new slot needs
    /// no push.
    sums: Vec<[f64; 4]>,
    next_slot: u32,
    /// Key of the last point ([`Key::NONE`] for a skipped one, and before the
    /// first).
    last_key: K,
    /// Slot of the current (open) run; 0, the scratch slot, before the first.
    prev_slot: u32,
    /// The runs starting in the current chunk.
    runs: Box<Runs>,
    lanes: KeyLanes<K>,
}

/// The integer of a voxel key ([`Grid`]): `u32` when the grid's three
/// fields fit in 31 bits (most frames), so that the loops over keys run
/// eight lanes to an AVX2 register, else `u64` (fields of up to 20 bits,
/// [`MAX_CELL`]).
trait Key: Copy + Eq + std::fmt::Debug + Send + Sync {
    /// No voxel's key: all ones (keys are below 2^31, or 2^60).
    const NONE: Self;
    const ZERO: Self;
    /// The key of cells `c` (each below 2^bits) with fields at `shift`.
    fn of_cells(c: [u32; 3], shift: [u32; 2]) -> Self;
    /// This key (of z cell 0) with z cell `cz` instead.
    fn with_z(self, cz: u32) -> Self;
    /// 1 or 0.
    fn of_flag(flag: bool) -> Self;
    fn widen(self) -> u64;
    /// The low bits of `x`.
    fn narrow(x: u64) -> Self;
    /// How the super-cell cache and table store `super_key` (all but the
    /// two low bits of each field): plus one, so that 0 is an empty entry;
    /// below 2^31 + 1 for `u32` keys.
    #[inline(always)]
    fn tag(super_key: u64) -> Self {
        Self::narrow(super_key + 1)
    }
}

impl Key for u32 {
    const NONE: Self = u32::MAX;
    const ZERO: Self = 0;
    #[inline(always)]
    fn of_cells(c: [u32; 3], shift: [u32; 2]) -> Self {
        (c[0] << shift[0]) | (c[1] << shift[1]) | c[2]
    }
    #[inline(always)]
    fn with_z(self, cz: u32) -> Self {
        self | cz
    }
    #[inline(always)]
    fn of_flag(flag: bool) -> Self {
        u32::from(flag)
    }
    #[inline(always)]
    fn widen(self) -> u64 {
        u64::from(self)
    }
    #[inline(always)]
    fn narrow(x: u64) -> Self {
        x as u32
    }
}

impl Key for u64 {
    const NONE: Self = u64::MAX;
    const ZERO: Self = 0;
    #[inline(always)]
    fn of_cells(c: [u32; 3], shift: [u32; 2]) -> Self {
        (u64::from(c[0]) << shift[0]) | (u64::from(c[1]) << shift[1]) | u64::from(c[2])
    }
    #[inline(always)]
    fn with_z(self, cz: u32) -> Self {
        self | u64::from(cz)
    }
    #[inline(always)]
    fn of_flag(flag: bool) -> Self {
        u64::from(flag)
    }
    #[inline(always)]
    fn widen(self) -> u64 {
        self
    }
    #[inline(always)]
    fn narrow(x: u64) -> Self {
        x
    }
}

/// The runs of same-voxel points starting in the current chunk, by field
/// (each loop over them touches only the fields it needs).
struct Runs {
    /// The chunk index of its first point.
    at: [u32; CHUNK],
    /// The sum (x, y, z, count) of the chunk's points before it.
    prefix: [[f64; 4]; CHUNK],
    /// Its super-cell's block, and the voxel's index in the block.
    block: [u32; CHUNK],
    local: [u32; CHUNK],
    /// Its slot, at `slot[i + 1]`: `slot[0]` is the run open from the last
    /// chunk, so a point's slot is `slot[heads up to it]`.
    slot: [u32; CHUNK + 1],
    /// The runs whose super-cell missed the cache.
    misses: [u32; CHUNK],
}

impl<K: Key> Voxels<K> {
    /// A pass over at most `max_points` points (a capacity hint: the
    /// tables grow past it). The buffers sized by it are reserved fallibly:
    /// [`PgError::OutOfMemory`] for an input too large, not an abort.
    fn new(grid: Grid, max_points: usize) -> Result<Self> {
        Ok(Self {
            supers: BlockTable::try_with_capacity(max_points / 64 + 16, grid.shift)?,
            blocks: PgError::try_vec(max_points / 64 + 16, "the voxel pass's blocks")?,
            cache: Box::new([(K::ZERO, 0); SUPER_CACHE]),
            grid,
            sums: {
                let capacity = (max_points / 6).max(CHUNK) + 1;
                let mut sums = PgError::try_vec(capacity, "the voxel sums")?;
                sums.push([0.0; 4]);
                sums
            },
            next_slot: 1,
            last_key: K::NONE,
            prev_slot: 0,
            runs: Box::new(Runs {
                at: [0; CHUNK],
                prefix: [[0.0; 4]; CHUNK],
                block: [0; CHUNK],
                local: [0; CHUNK],
                slot: [0; CHUNK + 1],
                misses: [0; CHUNK],
            }),
            lanes: KeyLanes::new(),
        })
    }

    /// How many more points [`Self::add_chunk`] can take without its sums
    /// or blocks growing ([`Self::room_for`]).
    #[inline]
    fn room(&self) -> usize {
        let slots = self.sums.capacity().saturating_sub(self.next_slot as usize);
        slots.min(self.blocks.capacity() - self.blocks.len())
    }

    /// Room for `points` more points in [`Self::add_chunk`] without a
    /// reallocation of its two large tables there: every point can be a
    /// new voxel (a slot, whose sums `add_chunk` zeroes within the
    /// capacity) and a new block. Reserved fallibly
    /// ([`PgError::OutOfMemory`]), not aborted on. (The super-cell table,
    /// about 1/25 of the sums' bytes, still grows in the pass: reserving
    /// for every point a super-cell of its own kept it several times its
    /// size.)
    fn room_for(&mut self, points: usize) -> Result<()> {
        let more_slots = (self.next_slot as usize + points).saturating_sub(self.sums.len());
        PgError::try_reserve(&mut self.sums, more_slots, "the voxel sums")?;
        // Capacity for `points` past the blocks there are (a no-op when the
        // room is there).
        PgError::try_reserve(&mut self.blocks, points, "the voxel pass's blocks")
    }

    /// The block of super-cell `super_key` on a cache miss (a free function
    /// of the fields it touches, so the miss loop can hold the key lanes).
    #[inline(never)]
    fn block_miss(
        supers: &mut BlockTable<K>,
        blocks: &mut Vec<[u32; 64]>,
        cache: &mut [(K, u32); SUPER_CACHE],
        super_key: u64,
        line: usize,
    ) -> u32 {
        let fresh = blocks.len() as u32;
        let block = supers.get_or_insert(super_key, fresh);
        if block == fresh {
            blocks.push([0; 64]);
        }
        cache[line] = (K::tag(super_key), block);
        block
    }

    /// Add a chunk of at most [`CHUNK`] points, given as coordinate columns;
    /// `weight[j] == 0.0` marks a point to skip (its coordinates must be 0,
    /// so that it can join the current run without adding to it), 1.0 a
    /// point to keep (as f32, the lane the prefix sums count with); with
    /// `ALL_VALID`, all are 1. With
    /// `slot_of_point`, it receives each point's slot (a skipped point gets
    /// its run's).
    ///
    /// Lean loops instead of one heavy one: (1) over the points, run heads
    /// (a valid point whose key differs from the point before it), then the
    /// chunk's prefix sums; (2) over the runs, the block of each one's
    /// super-cell; (3) a slot each and (4) each run's sum into its voxel.
    #[inline(always)]
    fn add_chunk<const ALL_VALID: bool>(
        &mut self,
        cols: [&[f32]; 3],
        weight: &[f32],
        slot_of_point: Option<&mut [u32]>,
    ) {
        let len = cols[0].len().min(CHUNK);
        if len == 0 {
            return;
        }
        self.grid.chunk_keys(cols, weight, &mut self.lanes);
        let [xs, ys, zs] = cols;
        let lanes = &mut self.lanes;
        // Rare: a quick quotient too close to an integer to trust, redone
        // exactly (the flags walked as bit masks, 64 points at a time). A
        // block with none, nearly every one, costs an OR of its flags (a
        // reduction that vectorises; making its mask took 2 % of the pass).
        for (block, flags) in lanes.close[..len].chunks(64).enumerate() {
            if flags.iter().fold(0, |any, &c| any | c) == 0 {
                continue;
            }
            let mask = simd::bit_mask(flags.iter().map(|&c| c != 0));
            simd::for_each_bit(mask, |b| {
                let j = block * 64 + b as usize;
                if ALL_VALID || weight[j] != 0.0 {
                    let key = self.grid.exact_key([xs[j], ys[j], zs[j]]);
                    lanes.keys[j] = key;
                    lanes.line_local[j] = self.grid.line_local(key.widen());
                }
            });
        }
        // Room for every point of the chunk being a new voxel, zeroed here
        // (in cache, just before the runs add to it), not for the whole
        // cloud up front: a 2 MB memset on the bench frame, 3 % of the pass.
        let needed = self.next_slot as usize + len;
        if self.sums.len() < needed {
            // Within the capacity `room_for` reserved: no reallocation.
            let more = needed - self.sums.len();
            self.sums.extend(std::iter::repeat_n([0.0; 4], more));
        }
        // (1) Run heads, in a loop that vectorises (a skipped point's key is
        // Key::NONE, module doc), then the chunk's prefix sums before them. The
        // two writes per point are unconditional and only kept (n advanced)
        // at a head; n <= j < CHUNK. Two points per step, so that the sum
        // carried from step to step takes one add per two points: the
        // prefix sums are exact (they restart at every chunk, module doc),
        // so adding a pair's sum gives the same bits as adding its points in
        // turn, and the runs' sums are exact too.
        let lanes = &mut self.lanes;
        let keys = &lanes.keys[..len];
        lanes.head[0] = K::of_flag((keys[0] != K::NONE) & (keys[0] != self.last_key));
        for ((head, &key), &before) in lanes.head[1..len].iter_mut().zip(&keys[1..]).zip(keys) {
            *head = K::of_flag((key != K::NONE) & (key != before));
        }
        self.last_key = keys[len - 1];
        let mut prefix = [0f64; 4];
        let runs = &mut *self.runs;
        let mut n = 0;
        let add = |a: [f64; 4], b: [f64; 4]| -> [f64; 4] { std::array::from_fn(|k| a[k] + b[k]) };
        let pairs = lanes.quad[..len]
            .chunks_exact(2)
            .zip(lanes.head[..len].chunks_exact(2));
        for (j, (quad, head)) in pairs.enumerate() {
            let (w0, w1) = (quad[0].map(f64::from), quad[1].map(f64::from));
            runs.at[n % CHUNK] = 2 * j as u32;
            runs.prefix[n % CHUNK] = prefix;
            n += head[0].widen() as usize;
            runs.at[n % CHUNK] = 2 * j as u32 + 1;
            runs.prefix[n % CHUNK] = add(prefix, w0);
            n += head[1].widen() as usize;
            prefix = add(prefix, add(w0, w1));
        }
        if len % 2 == 1 {
            runs.at[n % CHUNK] = len as u32 - 1;
            runs.prefix[n % CHUNK] = prefix;
            n += lanes.head[len - 1].widen() as usize;
            prefix = add(prefix, lanes.quad[len - 1].map(f64::from));
        }
        // (2) The block of each run's super-cell: from the cache, with the
        // misses (a few percent of runs) listed, then answered from the
        // table. A miss is a call, which would make a loop around it keep
        // its state on the stack.
        let lanes = &self.lanes;
        let super_mask = self.grid.super_mask();
        // n <= len <= CHUNK; said again so that the slices below need no
        // bounds checks.
        let n = n.min(CHUNK);
        let mut misses = 0;
        let outs = runs.block[..n].iter_mut().zip(&mut runs.local[..n]);
        for (i, (&at, (block, local))) in runs.at[..n].iter().zip(outs).enumerate() {
            let j = at as usize % CHUNK;
            let tagged = K::tag(lanes.keys[j].widen() & super_mask);
            let line_local = lanes.line_local[j];
            let cached;
            (cached, *block) = self.cache[line_local as usize % SUPER_CACHE];
            *local = (line_local >> LOCAL_AT) & 63;
            runs.misses[misses % CHUNK] = i as u32;
            misses += usize::from(cached != tagged);
        }
        let misses = misses.min(CHUNK);
        for &i in &runs.misses[..misses] {
            let i = i as usize % CHUNK;
            let j = runs.at[i] as usize % CHUNK;
            let line = lanes.line_local[j] as usize % SUPER_CACHE;
            let super_key = lanes.keys[j].widen() & super_mask;
            // An earlier miss of this chunk may have brought the super-cell in.
            let (cached, block) = self.cache[line];
            runs.block[i] = if cached == K::tag(super_key) {
                block
            } else {
                Self::block_miss(
                    &mut self.supers,
                    &mut self.blocks,
                    &mut self.cache,
                    super_key,
                    line,
                )
            };
        }
        // (3) A slot per run, without a data-dependent branch, and (4) the
        // sum of the run before it into its voxel: the difference of the
        // prefix sums at its ends. That run's slot was found a step earlier,
        // so the read-modify-write of its sum does not wait on this step's
        // lookup. The first run is the one open from the last chunk (its
        // points before the first head), the last the one still open at the
        // end of the chunk (its points so far).
        let mut next = self.next_slot;
        let mut slot = self.prev_slot;
        let mut start = [0f64; 4];
        let sums = &mut self.sums;
        let mut add_run = |slot: u32, end_prefix: [f64; 4], start: [f64; 4]| {
            // Whole lanes at once (element by element, LLVM kept it scalar).
            let run: [f64; 4] = std::array::from_fn(|k| end_prefix[k] - start[k]);
            let voxel = &mut sums[slot as usize];
            *voxel = std::array::from_fn(|k| voxel[k] + run[k]);
        };
        let ins = (runs.block[..n].iter().zip(&runs.local[..n])).zip(&runs.prefix[..n]);
        runs.slot[0] = self.prev_slot;
        for (((&block, &local), &head_prefix), run_slot) in ins.zip(&mut runs.slot[1..=n]) {
            let entry = &mut self.blocks[block as usize][local as usize % 64];
            let is_new = *entry == 0;
            let head_slot = if is_new { next } else { *entry };
            // Written back even when it was there: the store's address is
            // then known before the load completes, so the next run's
            // lookup need not wait on it (storing only a new voxel's entry,
            // at an address chosen by the load, made the CPU serialise the
            // lookups behind each other's loads).
            *entry = head_slot;
            next += u32::from(is_new);
            *run_slot = head_slot;
            add_run(slot, head_prefix, start);
            (slot, start) = (head_slot, head_prefix);
        }
        add_run(slot, prefix, start);
        if let Some(out) = slot_of_point {
            // Each point's run is the count of heads up to it: 0 for the points
            // before the first head, which continue the previous run (slot 0
            // is the scratch run of leading skipped points: index 0 then).
            // One pass without a branch per run (runs are 1-7 points, and a
            // fill per run mispredicted its end).
            let mut run = 0;
            for (out, &head) in out[..len].iter_mut().zip(&self.lanes.head[..len]) {
                run += head.widen() as usize;
                *out = runs.slot[run.min(CHUNK)].saturating_sub(1);
            }
        }
        self.prev_slot = slot;
        self.next_slot = next;
    }

    /// Merge in `band`, the pass over the rows below this one's (with the
    /// same grid), as if one pass had gone on over its rows: its voxels
    /// this pass has too get their sums added (exact, module doc), the
    /// others new slots, in `band`'s order. With `index_new`, the new ones
    /// are entered in this pass's tables too, for a band still to come.
    /// Returns, per voxel of `band` (its numbering), the merged voxel.
    ///
    /// O(`band`'s table and voxels): a walk of its super-cell table (sized
    /// by its share of the image's pixels, [`depth_pass`]), one lookup per
    /// super-cell, a scan of its block, and an add or a push per voxel.
    fn absorb(&mut self, band: &Self, index_new: bool) -> Result<Vec<u32>> {
        let band_slots = band.next_slot as usize;
        // Per slot of `band`: its slot here (0: none yet).
        let mut slot_here = PgError::try_filled(band_slots, 0u32, "a band's voxel numbers")?;
        let band_cells = || (band.supers.entries.iter()).filter(|&&(tag, _)| tag != K::ZERO);
        for &(tag, block) in band_cells() {
            let Some(own) = self.supers.get(tag.widen() - 1) else {
                continue;
            };
            let own = &self.blocks[own as usize];
            for (&theirs, &mine) in band.blocks[block as usize].iter().zip(own) {
                if theirs != 0 && mine != 0 {
                    slot_here[theirs as usize] = mine;
                }
            }
        }
        let first_new = self.next_slot;
        self.sums.truncate(self.next_slot as usize);
        PgError::try_reserve(&mut self.sums, band_slots, "the voxel sums")?;
        for (here, sum) in slot_here.iter_mut().zip(&band.sums[..band_slots]).skip(1) {
            if *here == 0 {
                *here = self.next_slot;
                self.next_slot += 1;
                self.sums.push(*sum);
            } else {
                let own = &mut self.sums[*here as usize];
                *own = std::array::from_fn(|k| own[k] + sum[k]);
            }
        }
        if index_new {
            PgError::try_reserve(&mut self.blocks, band.supers.len, "the voxel pass's blocks")?;
            self.supers.reserve(band.supers.len)?;
            for &(tag, block) in band_cells() {
                let super_key = tag.widen() - 1;
                let fresh = self.blocks.len() as u32;
                let own = self.supers.get_or_insert(super_key, fresh);
                if own == fresh {
                    self.blocks.push([0; 64]);
                }
                let (theirs, mine) = (&band.blocks[block as usize], &mut self.blocks[own as usize]);
                for (&theirs, mine) in theirs.iter().zip(mine.iter_mut()) {
                    if theirs != 0 && slot_here[theirs as usize] >= first_new {
                        *mine = slot_here[theirs as usize];
                    }
                }
            }
        }
        PgError::try_collect(
            slot_here.iter().skip(1).map(|&s| s - 1),
            "a band's voxel numbers",
        )
    }

    /// The centroids, in slot order, or [`PgError::OutOfMemory`].
    fn finish(self) -> Result<Vec<Point3>> {
        let sums = &self.sums[1..self.next_slot as usize];
        let mut points = PgError::try_vec(sums.len(), "the voxel centroids")?;
        centroids(sums, &mut points);
        Ok(points)
    }
}

simd_dispatch! {
    /// Each voxel's centroid, `sum / count`: in a SIMD build the three
    /// divisions are one 4-lane division (the same quotients as three scalar
    /// ones, Open3D's).
    fn centroids(sums: &[[f64; 4]], out: &mut Vec<Point3>) {
        // Into a reserved vector: the extend does not allocate.
        out.extend(sums.iter().map(|s| {
            let q: [f64; 4] = std::array::from_fn(|k| s[k] / s[3]);
            [q[0] as f32, q[1] as f32, q[2] as f32]
        }));
    }
}

/// The grid for a cloud with bounds `lo..=hi`, or an error if the voxel is
/// too small for its extent.
fn grid_for(lo: [f32; 3], hi: [f32; 3], voxel: f64) -> Result<Grid> {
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
    Ok(Grid::new(origin, hi, voxel))
}

/// Down-sample `points` to voxel centroids.
///
/// # Errors
/// [`PgError::InvalidArgument`] for a non-positive voxel size, a non-finite
/// point, or a cloud whose extent exceeds a million voxels per axis;
/// [`PgError::OutOfMemory`] when the tables sized by the cloud (about 30
/// bytes a point) cannot be allocated.
pub fn voxel_down_sample(points: &[Point3], voxel: f64) -> Result<VoxelDown> {
    crate::check_positive(voxel, "voxel")?;
    let Some((lo, hi)) = crate::linalg::bounds(points) else {
        crate::check_finite(points, "points")?;
        return Ok(VoxelDown::default()); // empty
    };
    points_voxels(points, grid_for(lo, hi, voxel)?)
}

simd_dispatch! {
    fn points_voxels(points: &[Point3], grid: Grid) -> Result<VoxelDown> {
        let (points, voxel_of_input) = if grid.fits_u32() {
            let (voxels, voxel_of_input) = add_points::<u32>(points, grid)?;
            (voxels.finish()?, voxel_of_input)
        } else {
            let (voxels, voxel_of_input) = add_points::<u64>(points, grid)?;
            (voxels.finish()?, voxel_of_input)
        };
        Ok(VoxelDown {
            points,
            voxel_of_input,
        })
    }
}

/// The voxel pass over a cloud, a chunk of coordinate columns at a time,
/// and each point's slot - 1 (its voxel's index).
#[inline(always)]
fn add_points<K: Key>(points: &[Point3], grid: Grid) -> Result<(Voxels<K>, Vec<u32>)> {
    let mut voxels = Voxels::new(grid, points.len())?;
    let mut voxel_of_input = PgError::try_filled(points.len(), 0u32, "each point's voxel")?;
    let mut cols = [[0f32; CHUNK]; 3];
    for (chunk, slots) in points.chunks(CHUNK).zip(voxel_of_input.chunks_mut(CHUNK)) {
        for (j, p) in chunk.iter().enumerate() {
            for k in 0..3 {
                cols[k][j] = p[k];
            }
        }
        let n = chunk.len();
        voxels.room_for(n)?;
        voxels.add_chunk::<true>(
            [&cols[0][..n], &cols[1][..n], &cols[2][..n]],
            &[1.0; CHUNK][..n],
            Some(slots),
        );
    }
    Ok((voxels, voxel_of_input))
}

/// Voxel centroids of a depth image's points and, per pixel, its voxel.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DepthVoxels {
    /// Centroids, in the order the voxels are first touched (row-major).
    pub points: Vec<Point3>,
    /// With `pixel_map`: per pixel of the image (row-major `height x width`),
    /// the index of its voxel in `points`, or -1 for a pixel without a point.
    pub voxel_of_pixel: Option<Vec<i32>>,
}

/// Voxel down-sampling of a depth image's points without materialising them:
/// exactly `voxel_down_sample(&depth_to_points(depth, intr, opts)?.points,
/// voxel)` — the same f32 points, the same voxels in the same order, the same
/// (exact) f64 sums — in one bounds pass and one voxel pass over the rows.
///
/// # Errors
/// As [`crate::depth::depth_to_points`] and [`voxel_down_sample`].
pub fn depth_to_voxels(
    depth: DepthImage<'_>,
    intr: &Intrinsics,
    opts: &DepthOptions,
    voxel: f64,
    pixel_map: bool,
) -> Result<DepthVoxels> {
    depth_to_voxels_in(depth, intr, opts, voxel, pixel_map, Bands::Pool)
}

/// How the voxel pass of a depth image is spread over threads. Every choice
/// gives the same voxels, order and bits ([`depth_pass`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bands {
    /// A band of rows per thread of the rayon pool the call runs in; one
    /// band, on the calling thread, outside a pool (the crate doc).
    Pool,
    /// Up to `n` bands: the first on the calling thread, each other on a
    /// thread started for the call (about 50 µs here). For callers outside a
    /// rayon pool, such as the Python bindings: handing the call to a pool
    /// worker costs a wake-up, and the pool's idle workers spin afterwards
    /// on the cores the caller needs.
    Threads(usize),
}

/// [`depth_to_voxels`] with the bands of rows of its voxel pass spread as
/// `bands` says; small images stay one band ([`PARALLEL_MIN_PIXELS`]).
///
/// # Errors
/// As [`depth_to_voxels`].
pub fn depth_to_voxels_in(
    depth: DepthImage<'_>,
    intr: &Intrinsics,
    opts: &DepthOptions,
    voxel: f64,
    pixel_map: bool,
    bands: Bands,
) -> Result<DepthVoxels> {
    crate::check_positive(voxel, "voxel")?;
    let scan = RowScan::new(depth, intr, opts)?;
    depth_voxels(&scan, intr.pixel_count(), voxel, pixel_map, bands)
}

/// The grid of a depth image's points and, per kept row, how many of its
/// pixels have one (the bands' work, [`band_starts`]), or `None` for an
/// image without a point.
fn depth_grid(scan: &RowScan<'_>, voxel: f64) -> Result<Option<(Grid, Vec<u32>)>> {
    let Some(ScanBounds {
        lo, hi, row_kept, ..
    }) = scan.point_bounds()
    else {
        return Ok(None);
    };
    if lo.iter().chain(&hi).any(|b| !b.is_finite()) {
        // As `voxel_down_sample` rejects the non-finite points
        // `depth_to_points` makes of such an image.
        return Err(PgError::invalid(
            "depth",
            "back-projects to non-finite points (depth too large for the ray slopes)",
        ));
    }
    Ok(Some((grid_for(lo, hi, voxel)?, row_kept)))
}

fn depth_voxels(
    scan: &RowScan<'_>,
    pixel_count: usize,
    voxel: f64,
    pixel_map: bool,
    bands: Bands,
) -> Result<DepthVoxels> {
    let Some((grid, row_kept)) = depth_grid(scan, voxel)? else {
        return Ok(DepthVoxels {
            points: Vec::new(),
            voxel_of_pixel: empty_pixel_map(pixel_count, pixel_map)?,
        });
    };
    if grid.fits_u32() {
        depth_pass::<u32>(
            scan,
            grid,
            &row_kept,
            pixel_count,
            pixel_map,
            bands,
            rows_pass_u32,
        )
    } else {
        depth_pass::<u64>(
            scan,
            grid,
            &row_kept,
            pixel_count,
            pixel_map,
            bands,
            rows_pass_u64,
        )
    }
}

/// With `pixel_map`, a map of `pixel_count` pixels without a voxel (-1), or
/// [`PgError::OutOfMemory`]; `None` without.
fn empty_pixel_map(pixel_count: usize, pixel_map: bool) -> Result<Option<Vec<i32>>> {
    (pixel_map.then(|| PgError::try_filled(pixel_count, -1, "the pixel map"))).transpose()
}

/// Kept pixels below which the voxel pass of a depth image stays on one
/// thread: splitting it costs a hand-off and a merge (tens of
/// microseconds), which a small image does not earn back.
pub const PARALLEL_MIN_PIXELS: usize = 1 << 16;
/// Rows per band at least, so that the voxels two bands share (near their
/// seam only) stay a small part of each.
const MIN_BAND_ROWS: usize = 32;

/// How many bands of rows the voxel pass of a `rows x cols` scan runs in:
/// as `bands` asks ([`Bands::Pool`]: one per thread of the rayon pool it
/// runs in, one outside a pool), and one for a small image.
fn band_count(rows: usize, cols: usize, bands: Bands) -> usize {
    let threads = match bands {
        Bands::Pool if rayon::current_thread_index().is_none() => 1,
        Bands::Pool => rayon::current_num_threads(),
        Bands::Threads(n) => n,
    };
    if threads <= 1 || rows.saturating_mul(cols) < PARALLEL_MIN_PIXELS {
        return 1;
    }
    threads.min(rows / MIN_BAND_ROWS).max(1)
}

/// Where each of `bands` bands of rows starts (the first at 0), so that
/// the bands take about equal work: a row costs `2 cols + 3 kept` (kept:
/// its pixels with a point), as measured on the bench frame (a row
/// without a point still costs 0.4 of a full one: every pixel goes through
/// the key loops; the rest is per point and per run). Equal row counts gave
/// a frame whose top rows lie past the depth range (a wall behind the
/// table) one band of little work and one of nearly all of it. Every band
/// keeps at least [`MIN_BAND_ROWS`] rows (`bands <= rows / MIN_BAND_ROWS`,
/// [`band_count`]) when the rows allow it. O(rows).
fn band_starts(row_kept: &[u32], cols: usize, bands: usize) -> Vec<usize> {
    let rows = row_kept.len();
    let bands = bands.clamp(1, rows.max(1));
    let weight = |k: u32| 2 * cols as u64 + 3 * u64::from(k);
    let total: u64 = row_kept.iter().map(|&k| weight(k)).sum();
    let min_rows = MIN_BAND_ROWS.min(rows / bands);
    let mut starts = Vec::with_capacity(bands);
    starts.push(0);
    let (mut row, mut done) = (0usize, 0u64);
    for b in 1..bands {
        // The first row past b / bands of the work, kept far enough from
        // the band before and from the end for every band to get its rows.
        let target = total * b as u64 / bands as u64;
        while row < rows && done + weight(row_kept[row]) <= target {
            done += weight(row_kept[row]);
            row += 1;
        }
        let lo = starts[b - 1] + min_rows;
        let hi = rows - (bands - b) * min_rows;
        let start = row.clamp(lo, hi.max(lo));
        starts.push(start);
    }
    starts
}

/// A band's share of the per-pixel voxel map: the slice of the pixels from
/// its first row to the next band's, and the pixel index where it starts.
type MapPart<'m> = Option<(&'m mut [i32], usize)>;

/// [`rows_pass`] as compiled by [`simd_dispatch!`] for `u32` or `u64` keys.
type RowsPass<K> =
    fn(Voxels<K>, &mut RowBuffers, &RowScan<'_>, &[usize], &[f32], &mut MapPart<'_>) -> Voxels<K>;

simd_dispatch! {
    fn rows_pass_u32(
        voxels: Voxels<u32>,
        bufs: &mut RowBuffers,
        scan: &RowScan<'_>,
        rows: &[usize],
        y_of_v: &[f32],
        map: &mut MapPart<'_>,
    ) -> Voxels<u32> {
        rows_pass::<u32>(voxels, bufs, scan, rows, y_of_v, map)
    }
}

simd_dispatch! {
    fn rows_pass_u64(
        voxels: Voxels<u64>,
        bufs: &mut RowBuffers,
        scan: &RowScan<'_>,
        rows: &[usize],
        y_of_v: &[f32],
        map: &mut MapPart<'_>,
    ) -> Voxels<u64> {
        rows_pass::<u64>(voxels, bufs, scan, rows, y_of_v, map)
    }
}

/// The voxel pass of [`depth_voxels`] with `K` keys: over all rows at once,
/// or ([`band_count`]) over bands of rows on the pool's threads or on
/// threads of its own ([`Bands`]), merged in row order
/// ([`Voxels::absorb`]). Either way the same voxels in the same order with
/// the same bits: the sums are exact (module doc), so a voxel's sum does
/// not depend on which band added which of its points, and the voxels
/// first touched in band `b` come after all those of the bands above it,
/// as in one pass over the rows.
fn depth_pass<K: Key>(
    scan: &RowScan<'_>,
    grid: Grid,
    row_kept: &[u32],
    pixel_count: usize,
    pixel_map: bool,
    spread: Bands,
    rows_pass: RowsPass<K>,
) -> Result<DepthVoxels> {
    use rayon::prelude::*;
    let mut map = empty_pixel_map(pixel_count, pixel_map)?;
    let (rows, y_of_v) = (&scan.rows[..], &scan.y_of_v[..]);
    let kept_in = |rows: std::ops::Range<usize>| -> usize {
        row_kept[rows].iter().map(|&k| k as usize).sum()
    };
    let bands = band_count(rows.len(), scan.cols.len(), spread);
    if bands <= 1 {
        let voxels = band_pass(
            scan,
            grid,
            kept_in(0..rows.len()),
            rows,
            y_of_v,
            map.as_deref_mut().map(|m| (m, 0)),
            rows_pass,
        )?;
        return Ok(DepthVoxels {
            points: voxels.finish()?,
            voxel_of_pixel: map,
        });
    }
    let starts = band_starts(row_kept, scan.cols.len(), bands);
    let ends = starts.iter().skip(1).copied().chain([rows.len()]);
    let row_bands: Vec<(&[usize], &[f32], usize)> = (starts.iter().zip(ends))
        .map(|(&a, b)| (&rows[a..b], &y_of_v[a..b], kept_in(a..b)))
        .collect();
    // The map split where each band's first row starts (band 0 from pixel 0).
    let mut parts: Vec<MapPart<'_>> = Vec::with_capacity(row_bands.len());
    if let Some(map) = map.as_deref_mut() {
        let mut rest = map;
        let mut at = 0;
        for next in row_bands
            .iter()
            .skip(1)
            .map(|(r, _, _)| scan.row_start(r[0]))
        {
            let (part, tail) = rest.split_at_mut(next - at);
            parts.push(Some((part, at)));
            (rest, at) = (tail, next);
        }
        parts.push(Some((rest, at)));
    } else {
        parts.resize_with(row_bands.len(), || None);
    }
    let run_band = |&(rows, y_of_v, seen): &(&[usize], &[f32], usize), part: &mut MapPart<'_>| {
        let part = part.as_mut().map(|(m, at)| (&mut **m, *at));
        band_pass(scan, grid, seen, rows, y_of_v, part, rows_pass)
    };
    let mut voxels: Vec<Voxels<K>> = match spread {
        Bands::Pool => (row_bands.par_iter().zip(parts.par_iter_mut()))
            .map(|(band, part)| run_band(band, part))
            .collect::<Result<_>>()?,
        Bands::Threads(_) => {
            (on_own_threads(&row_bands, &mut parts, run_band).into_iter()).collect::<Result<_>>()?
        }
    };
    let mut merged = voxels.remove(0);
    let last = voxels.len();
    let remaps: Vec<Vec<u32>> = (voxels.iter().enumerate())
        .map(|(b, band)| merged.absorb(band, b + 1 < last))
        .collect::<Result<_>>()?;
    drop(voxels);
    // Each later band's pixels from its own voxel numbers to the merged ones:
    // on the pool in a pool; with threads of its own, in a plain loop (a
    // parallel iterator there would start rayon's global pool).
    let renumber = |(part, remap): (&mut MapPart<'_>, &Vec<u32>)| {
        if let Some((part, _)) = part {
            for v in part.iter_mut().filter(|v| **v >= 0) {
                *v = remap[*v as usize] as i32;
            }
        }
    };
    match spread {
        Bands::Pool => (parts.par_iter_mut().skip(1).zip(remaps.par_iter())).for_each(renumber),
        Bands::Threads(_) => parts.iter_mut().skip(1).zip(&remaps).for_each(renumber),
    }
    Ok(DepthVoxels {
        points: merged.finish()?,
        voxel_of_pixel: map,
    })
}

/// `run_band` over every band and its part of the pixel map: the first on
/// the calling thread, the others on scoped threads started here, results
/// in band order. A thread that cannot be started (a process at its thread
/// or memory limit) leaves its band to the calling thread; a panic in a
/// band is passed on to the caller, as on one thread.
fn on_own_threads<B: Sync, P: Send, R: Send>(
    bands: &[B],
    parts: &mut [P],
    run_band: impl Fn(&B, &mut P) -> R + Sync,
) -> Vec<R> {
    use std::sync::{Mutex, PoisonError};
    // A band's part waits in its slot for whichever thread runs the band: a
    // thread that fails to start drops its closure, not the part.
    let slots: Vec<Mutex<Option<&mut P>>> = parts.iter_mut().map(|p| Mutex::new(Some(p))).collect();
    let run = |i: usize| {
        let part = slots[i]
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .take();
        part.map(|part| run_band(&bands[i], part))
    };
    let run = &run;
    std::thread::scope(|scope| {
        let started: Vec<_> = (1..bands.len())
            .map(|i| {
                std::thread::Builder::new()
                    .name("pointgrasp-band".into())
                    .spawn_scoped(scope, move || run(i))
                    .ok()
            })
            .collect();
        let mut out = Vec::with_capacity(bands.len());
        out.extend(run(0));
        for (i, thread) in (1..).zip(started) {
            out.extend(match thread {
                Some(thread) => thread
                    .join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic)),
                None => run(i),
            });
        }
        // Each slot is taken once, by the one thread that runs its band.
        debug_assert_eq!(out.len(), bands.len());
        out
    })
}

/// The voxel pass over the rows `rows` (and their `y_of_v`) of `scan`, of
/// whose pixels `seen` make a point, writing each pixel's voxel (this
/// pass's numbering) to `map` if given.
///
/// The rows go to `rows_pass` in batches that fit in the room the tables
/// have ([`Voxels::room`]); when a row does not fit, the room for
/// [`ROOM_ROWS`] more is reserved here, fallibly. So no table grows (and
/// aborts on failure) inside the vectorised loops, which then have no
/// error path (one in the row loop cost 4 % more instructions there).
#[inline(always)]
fn band_pass<K: Key>(
    scan: &RowScan<'_>,
    grid: Grid,
    seen: usize,
    rows: &[usize],
    y_of_v: &[f32],
    mut map: MapPart<'_>,
    rows_pass: RowsPass<K>,
) -> Result<Voxels<K>> {
    let ncols = scan.cols.len();
    // Tables sized for the band's own points (`seen`, at most its pixels),
    // not the image's (a capacity hint: they grow past it). Sized for the image, n bands
    // reserved n times the memory of one pass (a 4000x3000 frame on 8
    // threads ran out under a 1 GB limit), and absorbing a band walked a
    // table of the whole image's size.
    let max_points = seen.min(rows.len().saturating_mul(ncols));
    let mut voxels = Voxels::<K>::new(grid, max_points)?;
    let mut bufs = RowBuffers {
        x: vec![0f32; ncols],
        y: vec![0f32; ncols],
        z: vec![0f32; ncols],
        weight: vec![0f32; ncols],
        slots: vec![0u32; ncols],
    };
    let mut done = 0;
    while done < rows.len() {
        let left = rows.len() - done;
        if voxels.room() < ncols {
            voxels.room_for(ROOM_ROWS.min(left).saturating_mul(ncols))?;
        }
        let batch = (voxels.room() / ncols.max(1)).clamp(1, left);
        let at = done..done + batch;
        // By value, not by reference: held in the pass's own frame, the
        // tables' fields stay in registers (1.5 % fewer instructions).
        voxels = rows_pass(
            voxels,
            &mut bufs,
            scan,
            &rows[at.clone()],
            &y_of_v[at],
            &mut map,
        );
        done += batch;
    }
    Ok(voxels)
}

/// Rows whose room [`band_pass`] reserves when the tables are full.
const ROOM_ROWS: usize = 4;

/// One row's coordinate columns, weights and slots.
struct RowBuffers {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    weight: Vec<f32>,
    slots: Vec<u32>,
}

/// The rows `rows` into `voxels`, which has room for all their points
/// ([`band_pass`]).
#[inline(always)]
fn rows_pass<K: Key>(
    mut voxels: Voxels<K>,
    bufs: &mut RowBuffers,
    scan: &RowScan<'_>,
    rows: &[usize],
    y_of_v: &[f32],
    map: &mut MapPart<'_>,
) -> Voxels<K> {
    let ncols = scan.cols.len();
    // Slices of the row length, taken once: the loops below then know
    // their bounds (through `bufs`, each Vec's length was loaded again).
    let [x_row, y_row, z_row, weight] =
        [&mut bufs.x, &mut bufs.y, &mut bufs.z, &mut bufs.weight].map(|b| &mut b[..ncols]);
    let slots = &mut bufs.slots[..ncols];
    for (&v, &y_of_v) in rows.iter().zip(y_of_v) {
        scan.fill_z(v, z_row);
        for i in 0..ncols {
            let keep = scan.keep(z_row[i]);
            // No-data pixels become the origin of the camera, weight 0.
            let z = if keep { z_row[i] } else { 0.0 };
            (x_row[i], y_row[i], z_row[i]) = (scan.x_of_u[i] * z, y_of_v * z, z);
            weight[i] = if keep { 1.0 } else { 0.0 };
        }
        for start in (0..ncols).step_by(CHUNK) {
            let end = (start + CHUNK).min(ncols);
            voxels.add_chunk::<false>(
                [&x_row[start..end], &y_row[start..end], &z_row[start..end]],
                &weight[start..end],
                map.is_some().then_some(&mut slots[start..end]),
            );
        }
        if let Some((map, at)) = map.as_mut() {
            let row = scan.row_start(v) - *at;
            for ((&u, &slot), &w) in scan.cols.iter().zip(&*slots).zip(&*weight) {
                map[row + u] = if w != 0.0 { slot as i32 } else { -1 };
            }
        }
    }
    voxels
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The voxel pass's tables report a size they cannot get as an error,
    /// not an abort; `reserve` makes room that later inserts do not grow.
    #[test]
    fn tables_reserve_fallibly() {
        let oom = |r: Result<()>| matches!(r, Err(PgError::OutOfMemory { .. }));
        assert!(oom(
            BlockTable::<u32>::try_with_capacity(1 << 60, [4, 2]).map(drop)
        ));
        assert!(oom(BlockTable::<u64>::try_with_capacity(
            usize::MAX,
            [4, 2]
        )
        .map(drop)));
        let mut sums: Vec<[f64; 4]> = vec![[0.0; 4]];
        let err = PgError::try_reserve(&mut sums, usize::MAX / 64, "the voxel sums");
        assert!(matches!(
            err,
            Err(PgError::OutOfMemory {
                what: "the voxel sums",
                ..
            })
        ));
        assert_eq!(
            sums.len(),
            1,
            "a failed reservation leaves the vector as it was"
        );
        let mut table = BlockTable::<u32>::try_with_capacity(10, [4, 2]).unwrap();
        for key in 0..10u64 {
            assert_eq!(table.get_or_insert(key << 2, key as u32), key as u32);
        }
        let size = table.entries.len();
        table.reserve(1000).unwrap();
        assert!(table.room() >= 1000);
        let grown = table.entries.len();
        assert!(grown > size);
        for key in 10..1010u64 {
            table.get_or_insert(key << 2, key as u32);
        }
        assert_eq!(
            table.entries.len(),
            grown,
            "inserts within the reserved room do not grow"
        );
        for key in 0..1010u64 {
            assert_eq!(table.get(key << 2), Some(key as u32));
        }
        assert!(oom(table.reserve(usize::MAX)));
    }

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
    /// Open3D's loop: per voxel, the sequential f64 sums (x, y, z, count),
    /// and each point's voxel.
    fn reference_sums(pts: &[Point3], voxel: f64) -> (Vec<[f64; 4]>, Vec<u32>) {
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
        (sums, map)
    }

    /// Open3D's centroids and each point's voxel.
    fn reference(pts: &[Point3], voxel: f64) -> (Vec<[f64; 3]>, Vec<u32>) {
        let (sums, map) = reference_sums(pts, voxel);
        let centroids = sums
            .iter()
            .map(|s| [s[0] / s[3], s[1] / s[3], s[2] / s[3]])
            .collect();
        (centroids, map)
    }

    fn check_against_reference(pts: &[Point3], voxel: f64) {
        let d = voxel_down_sample(pts, voxel).unwrap();
        let (want, map) = reference(pts, voxel);
        assert_eq!(d.voxel_of_input, map);
        assert_eq!(d.points.len(), want.len());
        // The same bits as sequential per-voxel f64 sums (Open3D's): the
        // chunk's prefix sums, and so the voxels' sums, are exact.
        for (got, want) in d.points.iter().zip(&want) {
            assert_eq!(*got, want.map(|w| w as f32), "{got:?} vs {want:?}");
        }
    }

    /// The voxels' f64 sums are exact: equal to the bit to per-voxel
    /// sequential sums (Open3D's) of a cloud on which a running total over
    /// all points is not exact in f64: every other x is ~1e-5 (ulp 2^-40)
    /// while the total of x reaches 2^14.
    #[test]
    fn voxel_sums_are_exact() {
        let mut rng = crate::TestRng(21);
        let pts: Vec<Point3> = (0..60_000)
            .map(|i| {
                let x = if i % 2 == 0 {
                    0.5 + rng.f64() * 0.5
                } else {
                    1e-5 * (1.0 + rng.f64())
                };
                [x, rng.f64() - 0.5, 3.0 + rng.f64()].map(|c| c as f32)
            })
            .collect();
        let (lo, hi) = crate::linalg::bounds(&pts).unwrap();
        let (want, _) = reference_sums(&pts, 0.05);
        let (voxels, _) = add_points::<u32>(&pts, grid_for(lo, hi, 0.05).unwrap()).unwrap();
        assert_eq!(&voxels.sums[1..voxels.next_slot as usize], &want[..]);
        let (voxels, _) = add_points::<u64>(&pts, grid_for(lo, hi, 0.05).unwrap()).unwrap();
        assert_eq!(&voxels.sums[1..voxels.next_slot as usize], &want[..]);
    }

    /// The two key widths give the same voxels, sums and map; and a grid too
    /// wide for 31 bits takes the `u64` keys and still matches brute force.
    #[test]
    fn key_widths_agree() {
        let mut rng = crate::TestRng(5);
        let pts: Vec<Point3> = (0..20_000)
            .map(|_| [rng.f64() * 2.0, rng.f64() - 0.5, 0.3 + rng.f64()].map(|c| c as f32))
            .collect();
        let (lo, hi) = crate::linalg::bounds(&pts).unwrap();
        let grid = || grid_for(lo, hi, 0.01).unwrap();
        assert!(grid().fits_u32());
        let (narrow, narrow_map) = add_points::<u32>(&pts, grid()).unwrap();
        let (wide, wide_map) = add_points::<u64>(&pts, grid()).unwrap();
        assert_eq!(narrow_map, wide_map);
        assert_eq!(
            narrow.sums[..narrow.next_slot as usize],
            wide.sums[..wide.next_slot as usize]
        );
        // 1 km along x at 1 mm: 20 bits for x alone.
        let mut far = pts.clone();
        far.push([1000.0, 0.0, 0.5]);
        let (lo, hi) = crate::linalg::bounds(&far).unwrap();
        assert!(!grid_for(lo, hi, 0.001).unwrap().fits_u32());
        check_against_reference(&far, 0.001);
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

    /// The quick f32 quotient gives Open3D's f64 floor whenever it does not
    /// ask for the exact one: on grids from micrometres to kilometres, with
    /// half the points within a few ulps of a cell boundary. On a depth
    /// frame's grid it asks for few.
    #[test]
    fn quick_cells_are_open3d_floors() {
        let mut rng = crate::TestRng(5);
        let mut rnd = || rng.f64();
        let grids = [
            (-0.6, 0.6, 0.004),
            (0.3, 3.0, 0.01),
            (-50.0, 40.0, 0.05),
            (1000.0, 1100.0, 0.001),
            (-1e-3, 1e-3, 1e-5),
            (-3.0, 5.0, 1e-5), // 800k cells: mostly redone exactly
        ];
        for (g, &(lo, hi, voxel)) in grids.iter().enumerate() {
            let (lo, hi) = (f64::from(lo as f32), f64::from(hi as f32));
            let origin = lo - voxel * 0.5;
            let quick = QuickAxis::new(origin, lo, hi, voxel);
            let cells = ((hi - origin) / voxel).floor();
            let n = 100_000;
            let mut redone = 0;
            for i in 0..n {
                let x = if i % 2 == 0 {
                    // A boundary, moved by up to ~1e-7 relative.
                    let c = (rnd() * cells).floor();
                    let at = origin + c * voxel;
                    at + (rnd() - 0.5) * 2e-7 * at.abs().max(voxel) * rnd().powi(4)
                } else {
                    lo + rnd() * (hi - lo)
                };
                let x = (x as f32).clamp(lo as f32, hi as f32);
                let want = floor_i64((f64::from(x) - origin) / voxel);
                let (cell, close) = quick.cell(x);
                if close {
                    redone += 1;
                } else {
                    assert_eq!(i64::from(cell), want, "grid {g}: x = {x:e}");
                }
            }
            if g == 0 {
                // Uniform points: the redone share is about 2 * margin.
                assert!(redone < n / 2 + n / 200, "grid 0 redid {redone} of {n}");
                assert!(quick.margin < 1e-3, "margin {}", quick.margin);
            }
        }
    }

    #[test]
    fn random_clouds_and_the_wide_grid_fallback() {
        let mut rng = crate::TestRng(11);
        let mut rnd = || rng.f32();
        let cloud: Vec<Point3> = (0..20_000)
            .map(|_| [rnd() - 0.5, rnd() * 0.3, 3.0 + rnd()])
            .collect();
        check_against_reference(&cloud, 0.013); // boundary tables
        let wide: Vec<Point3> = (0..20_000).map(|_| [rnd() * 100.0, rnd(), rnd()]).collect();
        check_against_reference(&wide, 0.001); // 100k cells on x: per-point keys
    }

    /// A depth image with no-data pixels, quantised depth and a depth edge.
    fn depth_image(w: u32, h: u32) -> Vec<u16> {
        (0..w * h)
            .map(|i| {
                let (u, v) = (i % w, i / w);
                if (u * 7 + v * 13) % 29 == 0 {
                    0 // no data
                } else if u > w / 2 && v > h / 3 {
                    350 + (u + v) as u16 % 5 // a box face in front
                } else {
                    500 + (v * 3 + u) as u16 / 4 // a tilted table
                }
            })
            .collect()
    }

    #[test]
    fn depth_to_voxels_is_voxel_down_sample_of_depth_to_points() {
        use crate::depth::depth_to_points;
        let (w, h) = (97, 61);
        let depth = depth_image(w, h);
        let intr = Intrinsics::new(w, h, 60.0, 61.0, 48.3, 30.1).unwrap();
        for opts in [
            DepthOptions::default(),
            DepthOptions {
                max_depth_m: 0.6,
                border_px: 3,
                stride: 2,
                ..Default::default()
            },
            DepthOptions {
                border_px: 4,
                ..Default::default()
            },
        ] {
            for image in [
                DepthImage::U16(&depth),
                DepthImage::F32(
                    &depth
                        .iter()
                        .map(|&d| f32::from(d) * 1e-3)
                        .collect::<Vec<_>>(),
                ),
            ] {
                let cloud = depth_to_points(image, &intr, &opts).unwrap();
                let want = voxel_down_sample(&cloud.points, 0.004).unwrap();
                let got = depth_to_voxels(image, &intr, &opts, 0.004, true).unwrap();
                assert_eq!(got.points, want.points); // same voxels, order and sums
                let map = got.voxel_of_pixel.unwrap();
                assert_eq!(map.len(), (w * h) as usize);
                let mut expected = vec![-1; map.len()];
                for (&px, &v) in cloud.pixels.iter().zip(&want.voxel_of_input) {
                    expected[px as usize] = v as i32;
                }
                assert_eq!(map, expected);
                let no_map = depth_to_voxels(image, &intr, &opts, 0.004, false).unwrap();
                assert_eq!(no_map.points, want.points);
                assert!(no_map.voxel_of_pixel.is_none());
            }
        }
    }

    /// Bands of rows on a pool's threads give the one-pass result bit for
    /// bit: voxels a seam splits (small voxels), voxels spanning whole
    /// bands (0.5 m, so band 2 meets voxels of band 0 that band 1 never
    /// touched), and 64-bit keys (0.5 mm over a 10 m wide grid).
    #[test]
    fn bands_on_threads_give_the_one_pass_result() {
        // Large enough to split even with stride 2 (PARALLEL_MIN_PIXELS).
        let (w, h) = (1400, 200);
        let depth = depth_image(w, h);
        let intr = Intrinsics::new(w, h, 60.0, 61.0, 700.3, 99.1).unwrap();
        let metres: Vec<f32> = depth.iter().map(|&d| f32::from(d) * 1e-3).collect();
        let strided = DepthOptions {
            border_px: 5,
            stride: 2,
            ..Default::default()
        };
        // The top 150 rows without a point: the bands are not equal rows.
        let mut skewed = depth.clone();
        skewed[..150 * w as usize].fill(0);
        for (image, opts) in [
            (DepthImage::U16(&depth), DepthOptions::default()),
            (DepthImage::F32(&metres), DepthOptions::default()),
            (DepthImage::U16(&depth), strided),
            (DepthImage::U16(&skewed), DepthOptions::default()),
        ] {
            for voxel in [0.004, 0.05, 0.5, 0.0005] {
                let serial = depth_to_voxels(image, &intr, &opts, voxel, true).unwrap();
                assert!(!serial.points.is_empty());
                for threads in [1, 2, 3, 5] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    let scan = RowScan::new(image, &intr, &opts).unwrap();
                    let (rows, cols) = (scan.rows.len(), scan.cols.len());
                    let bands = pool.install(|| band_count(rows, cols, Bands::Pool));
                    assert_eq!(bands, threads.min(rows / MIN_BAND_ROWS));
                    assert_eq!(band_count(rows, cols, Bands::Threads(threads)), bands);
                    assert_eq!(band_count(rows, cols, Bands::Pool), 1, "outside a pool");
                    for map in [true, false] {
                        let in_pool = pool
                            .install(|| depth_to_voxels(image, &intr, &opts, voxel, map))
                            .unwrap();
                        // Bands on threads of the call's own, from outside a pool.
                        let own = Bands::Threads(threads);
                        let on_own = depth_to_voxels_in(image, &intr, &opts, voxel, map, own);
                        let want = map.then(|| serial.voxel_of_pixel.clone()).flatten();
                        for (how, got) in [("pool", in_pool), ("own threads", on_own.unwrap())] {
                            let what = format!("{threads} threads ({how}), voxel {voxel}");
                            assert_eq!(got.points, serial.points, "{what}");
                            assert_eq!(got.voxel_of_pixel, want, "{what}");
                        }
                    }
                }
            }
        }
    }

    /// A band's tables are sized for its rows, not for the whole image.
    #[test]
    fn bands_split_the_work_not_the_rows() {
        let cols = 800;
        let work = |rows: &[u32], r: std::ops::Range<usize>| -> u64 {
            rows[r]
                .iter()
                .map(|&k| 2 * cols as u64 + 3 * u64::from(k))
                .sum()
        };
        let check = |row_kept: &[u32], bands: usize| -> Vec<usize> {
            let starts = band_starts(row_kept, cols, bands);
            assert_eq!(starts.len(), bands);
            assert_eq!(starts[0], 0);
            let ends: Vec<usize> = starts
                .iter()
                .skip(1)
                .copied()
                .chain([row_kept.len()])
                .collect();
            for (&a, &b) in starts.iter().zip(&ends) {
                assert!(b >= a + MIN_BAND_ROWS, "band {a}..{b} of {starts:?}");
            }
            starts
        };
        // Every row alike: equal rows.
        assert_eq!(check(&[800; 480], 2), vec![0, 240]);
        assert_eq!(check(&[800; 480], 4), vec![0, 120, 240, 360]);
        // The top three quarters past the depth range: the first band
        // reaches far into the full rows, and the work splits evenly.
        let skewed: Vec<u32> = (0..480).map(|r| if r < 360 { 0 } else { 800 }).collect();
        let starts = check(&skewed, 2);
        let (a, b) = (work(&skewed, 0..starts[1]), work(&skewed, starts[1]..480));
        assert!(
            starts[1] > 300 && a.abs_diff(b) <= 2 * work(&skewed, 0..1),
            "{starts:?}: {a} / {b}"
        );
        // All the work in a few rows: every band still gets its rows.
        let spike: Vec<u32> = (0..128).map(|r| if r < 4 { 800 } else { 0 }).collect();
        check(&spike, 4);
    }

    /// The scan of a u16 image with default options, its 4 mm grid, and
    /// its count of pixels with a point.
    fn scan_and_grid<'d>(depth: &'d [u16], intr: &Intrinsics) -> (RowScan<'d>, Grid, usize) {
        let scan = RowScan::new(DepthImage::U16(depth), intr, &DepthOptions::default()).unwrap();
        let (grid, row_kept) = depth_grid(&scan, 0.004).unwrap().unwrap();
        let seen = row_kept.iter().map(|&k| k as usize).sum();
        (scan, grid, seen)
    }

    /// A pass whose capacity hint is far too small grows its tables as the
    /// rows come (`room_for`, between batches of rows) and gives the same
    /// voxels and pixel map, bit for bit.
    #[test]
    fn a_pass_past_its_capacity_hint_grows_between_rows() {
        let (w, h) = (700, 160);
        let depth = depth_image(w, h);
        let intr = Intrinsics::new(w, h, 600.0, 610.0, 350.3, 79.1).unwrap();
        let (scan, grid, seen) = scan_and_grid(&depth, &intr);
        let pass = |hint: usize| {
            let mut map = vec![-7i32; scan.row_start(h as usize)];
            let voxels = band_pass(
                &scan,
                grid,
                hint,
                &scan.rows,
                &scan.y_of_v,
                Some((&mut map, 0)),
                rows_pass_u32,
            )
            .unwrap();
            let blocks = voxels.blocks.len();
            (voxels.finish().unwrap(), map, blocks)
        };
        let (want, want_map, blocks) = pass(seen);
        let (got, got_map, _) = pass(1);
        assert!(
            blocks > 64 && want.len() > 6 * CHUNK,
            "the hint of 1 point must be outgrown"
        );
        assert_eq!(got, want);
        assert_eq!(got_map, want_map);
    }

    #[test]
    fn band_tables_are_sized_for_the_band() {
        let (w, h) = (1400, 200);
        let depth = depth_image(w, h);
        let intr = Intrinsics::new(w, h, 600.0, 610.0, 700.3, 99.1).unwrap();
        let (scan, grid, seen) = scan_and_grid(&depth, &intr);
        let whole = band_pass(
            &scan,
            grid,
            seen,
            &scan.rows,
            &scan.y_of_v,
            None,
            rows_pass_u32,
        )
        .unwrap();
        let rows = MIN_BAND_ROWS;
        let band = band_pass(
            &scan,
            grid,
            seen,
            &scan.rows[..rows],
            &scan.y_of_v[..rows],
            None,
            rows_pass_u32,
        )
        .unwrap();
        let share = rows * w as usize;
        assert!(seen > 4 * share, "the band is a small part of the image");
        assert!(
            band.sums.capacity() <= share,
            "{} sums",
            band.sums.capacity()
        );
        assert!(
            band.supers.entries.len() <= share / 16,
            "{} entries",
            band.supers.entries.len()
        );
        assert!(4 * band.supers.entries.len() <= whole.supers.entries.len());
    }

    #[test]
    fn depth_to_voxels_edge_cases() {
        let intr = Intrinsics::new(4, 3, 2.0, 2.0, 1.5, 1.0).unwrap();
        let opts = DepthOptions::default();
        // No valid pixel: empty, and an all -1 map.
        let empty = depth_to_voxels(DepthImage::U16(&[0; 12]), &intr, &opts, 0.01, true).unwrap();
        assert!(empty.points.is_empty());
        assert_eq!(empty.voxel_of_pixel, Some(vec![-1; 12]));
        // Leading no-data pixels, then one voxel.
        let mut d = [0u16; 12];
        d[7] = 500;
        d[11] = 501;
        let one = depth_to_voxels(DepthImage::U16(&d), &intr, &opts, 1.0, true).unwrap();
        assert_eq!(one.points.len(), 1);
        assert!((one.points[0][2] - 0.5005).abs() < 1e-6);
        let map = one.voxel_of_pixel.unwrap();
        assert_eq!((map[7], map[11], map[0]), (0, 0, -1));
        // Bad arguments are errors.
        assert!(depth_to_voxels(DepthImage::U16(&d), &intr, &opts, 0.0, false).is_err());
        assert!(depth_to_voxels(DepthImage::U16(&d[..5]), &intr, &opts, 0.01, false).is_err());
        let tiny = depth_to_voxels(DepthImage::F32(&[1e30; 12]), &intr, &opts, 1e-9, false);
        assert!(tiny.is_err(), "extent beyond the grid");
        let wide = Intrinsics::new(4, 3, 1e-3, 1e-3, 1e30, -1e30).unwrap();
        let inf = depth_to_voxels(DepthImage::F32(&[3e38; 12]), &wide, &opts, 1.0, false);
        assert!(inf.is_err(), "points at infinity");
    }
}
