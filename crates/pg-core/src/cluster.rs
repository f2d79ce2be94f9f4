//! Density and distance clustering on uniform grids.
//!
//! - [`dbscan`]: Ester et al. 1996 with Open3D's `cluster_dbscan` semantics:
//!   a point is core when at least `min_points` points (itself included) lie
//!   strictly within `eps`; clusters are numbered in the order of their
//!   first core point in input order; border points go to the first cluster
//!   that reaches them; noise is -1.
//! - [`euclidean_clusters`]: connected components of the `eps`-neighbour
//!   graph (PCL `EuclideanClusterExtraction`), keeping clusters whose size is
//!   within `[min_size, max_size]`; the rest become -1.
//!
//! Two algorithms, the same labels:
//! - `CellGrid` (the usual case): cells of side just under `eps / sqrt(3)`
//!   on a dense grid, so a cell's points are all neighbours and DBSCAN
//!   becomes work per cell — dense cells are core without a distance, core
//!   cells are joined by union-find at the first close pair (Gunawan 2013;
//!   de Berg, Gunawan & Roeloffzen 2017); a pair of cells, or a point and a
//!   cell, whose boxes of core points are at least eps apart is skipped
//!   without distances. O(N + C) for C dense cells, bounded by a multiple
//!   of N.
//! - When the cloud's box needs too many dense cells (a sparse cloud with a
//!   large extent): a [`RadiusGrid`] of side `eps`. O(N log N) grid build +
//!   O(N k) neighbour work (k = mean neighbours within eps), O(N) memory —
//!   no neighbour lists are stored. Core points are found in parallel,
//!   counting each point's neighbours only up to `min_points`. Expansion is
//!   a serial breadth-first search over per-cell lists of the points not
//!   yet in a cluster: a point leaves its list when it is labelled, so each
//!   cell is scanned only while it still holds unlabelled points.
//!
//! The labels depend only on the data (the cluster of a point is decided by
//! the rules above, not by the search order), so they do not depend on the
//! algorithm or the thread count (tested against each other and against a
//! brute-force Open3D loop).

use crate::grid::{Band, RadiusGrid};
use crate::{PgError, Point3, Result};
use std::collections::VecDeque;

const UNVISITED: i32 = -2;
/// Cells within two cells of a cell, itself excluded: 5^3 - 1.
const NEIGHBOURS: usize = 124;
/// Room for [`NEIGHBOURS`] in a power of two, so that the branch-free
/// store's index is kept in bounds by a mask, not a division by 124.
const NEAR_SLOTS: usize = 128;
const NOISE: i32 = -1;

/// Cluster labels per point (-1 = noise) and the number of clusters.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Clustering {
    pub labels: Vec<i32>,
    pub n_clusters: usize,
}

/// DBSCAN with Open3D's semantics (see the module doc).
///
/// # Errors
/// [`PgError::InvalidArgument`] for `eps <= 0`, `min_points == 0` or
/// non-finite points.
pub fn dbscan(points: &[Point3], eps: f64, min_points: usize) -> Result<Clustering> {
    if min_points == 0 {
        return Err(PgError::invalid(
            "min_points",
            "must be >= 1 (it counts the point itself)",
        ));
    }
    crate::check_positive(eps, "eps")?;
    if let Some(cells) = CellGrid::new(points, eps)? {
        return cells.dbscan(points, eps, min_points);
    }
    let grid = RadiusGrid::new(points, eps)?;
    let is_core = grid.core_flags(eps, min_points);
    Ok(expand(&grid, eps, &is_core))
}

/// Euclidean clustering (connected components within `eps`), keeping clusters
/// of `min_size..=max_size` points.
///
/// # Errors
/// As [`dbscan`], plus `min_size > max_size`.
pub fn euclidean_clusters(
    points: &[Point3],
    eps: f64,
    min_size: usize,
    max_size: usize,
) -> Result<Clustering> {
    if min_size > max_size {
        return Err(PgError::invalid(
            "min_size",
            format!("{min_size} > max_size {max_size}"),
        ));
    }
    crate::check_positive(eps, "eps")?;
    // Every point is core (min_points = 1): components of the eps graph.
    let comp = match CellGrid::new(points, eps)? {
        Some(cells) => cells.dbscan(points, eps, 1)?,
        None => {
            let grid = RadiusGrid::new(points, eps)?;
            expand(&grid, eps, &vec![true; points.len()])
        }
    };
    let mut sizes = vec![0usize; comp.n_clusters];
    for &l in &comp.labels {
        sizes[l as usize] += 1;
    }
    let mut new_id = vec![NOISE; comp.n_clusters];
    let mut n = 0;
    for (id, &s) in sizes.iter().enumerate() {
        if s >= min_size && s <= max_size {
            new_id[id] = n;
            n += 1;
        }
    }
    let labels = comp.labels.iter().map(|&l| new_id[l as usize]).collect();
    Ok(Clustering {
        labels,
        n_clusters: n as usize,
    })
}

/// Per cell, the points not yet in a cluster (unvisited or noise): their
/// sorted positions and coordinates (three f32 arrays, so a scan
/// vectorises), in slots `[run.start, run.start + live[cell])` of arrays
/// parallel to the grid's sorted points. Removal swaps with the cell's last
/// live slot.
struct Pending {
    pos: Vec<u32>,
    xyz: [Vec<f32>; 3],
    slot_of: Vec<u32>,
    live: Vec<u32>,
}

impl Pending {
    fn new(grid: &RadiusGrid) -> Self {
        let n = grid.len() as u32;
        Self {
            pos: (0..n).collect(),
            xyz: grid.soa.clone(),
            slot_of: (0..n).collect(),
            live: grid.runs.iter().map(|&(s, e)| e - s).collect(),
        }
    }

    #[inline]
    fn remove(&mut self, grid: &RadiusGrid, slot: usize, cell: usize) {
        let last = grid.runs[cell].0 as usize + self.live[cell] as usize - 1;
        self.pos.swap(slot, last);
        for axis in &mut self.xyz {
            axis.swap(slot, last);
        }
        self.slot_of[self.pos[slot] as usize] = slot as u32;
        self.slot_of[self.pos[last] as usize] = last as u32;
        self.live[cell] -= 1;
    }
}

/// Breadth-first cluster growth from core seeds taken in input order; a
/// point reached by a core point is labelled and leaves [`Pending`], so
/// later searches never look at it again.
fn expand(grid: &RadiusGrid, eps: f64, is_core: &[bool]) -> Clustering {
    let n = grid.len();
    let band = Band::new(eps);
    let cell_of = grid.cell_of_sorted();
    let mut position_of = vec![0u32; n];
    for (k, &i) in grid.order.iter().enumerate() {
        position_of[i as usize] = k as u32;
    }
    let mut pending = Pending::new(grid);
    let mut labels = vec![UNVISITED; n];
    let mut queue: VecDeque<u32> = VecDeque::new();
    // Per scanned cell, the f32 squared distance of each pending point.
    let mut d2s: Vec<f32> = Vec::new();
    let mut next_label = 0i32;
    for seed in 0..n {
        if labels[seed] != UNVISITED {
            continue;
        }
        if !is_core[seed] {
            labels[seed] = NOISE; // stays pending: a later cluster may reach it
            continue;
        }
        labels[seed] = next_label;
        let pos = position_of[seed] as usize;
        pending.remove(grid, pending.slot_of[pos] as usize, cell_of[pos] as usize);
        queue.push_back(pos as u32);
        while let Some(pos) = queue.pop_front() {
            // Only core points spread the cluster; border points join it.
            let q = grid.sorted[pos as usize];
            for &c in grid.neighbours_of(cell_of[pos as usize] as usize) {
                let c = c as usize;
                let start = grid.runs[c].0 as usize;
                let end = start + pending.live[c] as usize;
                // Distances first, in a loop that vectorises...
                d2s.clear();
                let [xs, ys, zs] = &pending.xyz;
                d2s.extend(
                    xs[start..end]
                        .iter()
                        .zip(&ys[start..end])
                        .zip(&zs[start..end])
                        .map(|((&x, &y), &z)| Band::d2_f32(q, x, y, z)),
                );
                // ...then the few hits, highest slot first: a removal swaps in
                // the cell's last live slot, which has been looked at already.
                for (i, &d2) in d2s.iter().enumerate().rev() {
                    if d2 >= band.r2_hi {
                        continue;
                    }
                    let k = start + i;
                    let p = [pending.xyz[0][k], pending.xyz[1][k], pending.xyz[2][k]];
                    if !band.is_inside(d2, &p, &q) {
                        continue;
                    }
                    let j_pos = pending.pos[k] as usize;
                    let j = grid.order[j_pos] as usize;
                    let was_unvisited = labels[j] == UNVISITED;
                    labels[j] = next_label;
                    if was_unvisited && is_core[j] {
                        queue.push_back(j_pos as u32);
                    }
                    pending.remove(grid, k, c);
                }
            }
        }
        next_label += 1;
    }
    Clustering {
        labels,
        n_clusters: next_label as usize,
    }
}

/// Cells per point allowed for the dense grid of [`CellGrid`]; beyond it
/// (a sparse cloud with a large extent) DBSCAN runs on [`RadiusGrid`].
const DENSE_CELLS_PER_POINT: usize = 32;
/// The dense grid never has more cells than this (32 MiB of `u32`).
const DENSE_CELLS_MAX: usize = 1 << 23;

/// Points bucketed into cubic cells of side just under `eps / sqrt(3)`, on
/// a dense grid over the cloud's bounding box. A cell's diagonal is then
/// shorter than `eps`, so any two points in one cell are neighbours, and a
/// point's neighbours lie in the 5 x 5 x 5 cells around its own. That turns
/// DBSCAN into work per cell (Gunawan 2013; de Berg, Gunawan & Roeloffzen
/// 2017):
///
/// - a cell with at least `min_points` points is all core points, with no
///   distance computed; in other cells a point counts its own cell's points
///   and then scans the neighbour cells until it reaches `min_points`;
/// - core points of one cell are in one cluster, so clusters are connected
///   components of core cells: two neighbouring core cells are joined
///   (union-find) when some pair of their core points is within `eps`, a
///   test skipped for cells already joined, and stopped at the first pair;
/// - a border point takes the lowest label among the neighbouring core
///   cells with a core point within `eps` of it.
///
/// Labels follow Open3D's order (clusters numbered by their first core
/// point in input order; a border point goes to the first cluster that
/// reaches it), which depends only on the data, so this gives exactly the
/// labels of the breadth-first search on [`RadiusGrid`].
///
/// Complexity: O(N + C) to build for C dense cells (bounded by
/// [`DENSE_CELLS_PER_POINT`] N); neighbour cells are found by a fixed step
/// in the dense grid (62 steps per core cell for the joins); distance work
/// only where cells are sparse or not yet joined.
struct CellGrid {
    /// The points sorted by cell (ascending input index within a cell), f64.
    sorted: Vec<[f64; 3]>,
    /// `order[k]`: input index of sorted point `k`.
    order: Vec<u32>,
    /// Cell `c` holds sorted points `start[c]..start[c + 1]`.
    start: Vec<u32>,
    /// Cell of each input point.
    cell_of_point: Vec<u32>,
    /// Dense index (a grid padded by two empty cells on every side, so no
    /// neighbour index leaves it) -> cell id + 1, or 0 for an empty cell.
    cell_of_dense: Vec<u32>,
    dense_of_cell: Vec<u32>,
    /// Dense-index steps to the 124 cells within two cells, nearest first.
    deltas: Vec<isize>,
    /// The positive ones, in the same order: each pair of cells seen once.
    forward_deltas: Vec<isize>,
}

impl CellGrid {
    /// The grid, or `None` when the cloud's box needs too many cells.
    ///
    /// # Errors
    /// [`PgError::InvalidArgument`] for non-finite points or more than 2^32.
    fn new(points: &[Point3], eps: f64) -> Result<Option<Self>> {
        const PAD: usize = 2;
        if points.len() >= u32::MAX as usize {
            return Err(PgError::invalid("points", "more than 2^32 points"));
        }
        let Some((lo, hi)) = crate::linalg::bounds(points) else {
            crate::check_finite(points, "points")?;
            return Ok(None); // empty: the general path handles it
        };
        // 1e-6 below eps / sqrt(3): the diagonal stays below eps after any
        // rounding of the cell computation (relative 1e-16).
        let side = eps / 3f64.sqrt() * (1.0 - 1e-6);
        let limit = (DENSE_CELLS_PER_POINT * points.len() + 65_536).min(DENSE_CELLS_MAX);
        let mut dims = [0usize; 3];
        let mut cells = 1usize;
        for k in 0..3 {
            let extent = (f64::from(hi[k]) - f64::from(lo[k])) / side;
            if extent >= limit as f64 {
                return Ok(None);
            }
            dims[k] = extent as usize + 1 + 2 * PAD;
            cells = cells.saturating_mul(dims[k]);
        }
        if cells > limit {
            return Ok(None);
        }
        let origin = lo.map(f64::from);
        let inv = 1.0 / side;
        // Cells < 2^23 (DENSE_CELLS_MAX), so every index fits in u32 and
        // each axis in i32: the loop vectorises (no saturating f64 -> usize).
        let top: [f64; 3] = std::array::from_fn(|k| (dims[k] - 1 - 2 * PAD) as f64);
        let [dx, dy] = [dims[0] as u32, dims[1] as u32];
        let dense: Vec<u32> = PgError::try_collect(
            points.iter().map(|p| {
                let c: [u32; 3] = std::array::from_fn(|k| {
                    // In range by construction; the clamps guard rounding
                    // at hi (and make the conversion below defined).
                    let q = (f64::from(p[k]) - origin[k]) * inv;
                    let q = if q > 0.0 { q } else { 0.0 };
                    let q = if q < top[k] { q } else { top[k] };
                    // SAFETY: 0 <= q <= top < 2^23, not NaN (finite points).
                    let cell: i32 = unsafe { q.to_int_unchecked() };
                    cell as u32 + PAD as u32
                });
                (c[2] * dy + c[1]) * dx + c[0]
            }),
            "the DBSCAN grid's cell of each point",
        )?;
        // Counting sort by cell. Cells are numbered in the order the points
        // first touch them, in one branch-free pass (a scan of the dense
        // grid for occupied cells cost more than the points' own passes;
        // no result depends on the numbering, see `dbscan`).
        let n = points.len();
        let mut cell_of_dense = PgError::try_filled(cells, 0u32, "the DBSCAN grid")?;
        // At most one cell per point.
        let mut dense_of_cell = PgError::try_filled(n, 0u32, "the DBSCAN cells")?;
        let mut count = PgError::try_filled(n, 0u32, "the DBSCAN cell counts")?;
        let mut cell_of_point = PgError::try_filled(n, 0u32, "the DBSCAN cell of each point")?;
        let mut next = 0u32;
        // Consecutive points mostly share a cell (a cloud in scan or voxel
        // order): a run of them takes the cell of its first and adds its
        // count once, instead of each point's loads waiting on the stores of
        // the point before (the dense grid's entry and the cell's count).
        // The same ids, in the same first-touch order.
        let (mut last_dense, mut last_id, mut run) = (u32::MAX, 0u32, 0u32);
        for (&d, cell) in dense.iter().zip(&mut cell_of_point) {
            if d != last_dense {
                if run > 0 {
                    count[(last_id - 1) as usize] += run;
                }
                let id = cell_of_dense[d as usize];
                let is_new = id == 0;
                // Ids are stored plus one (0: an empty cell).
                let id = if is_new { next + 1 } else { id };
                cell_of_dense[d as usize] = id;
                dense_of_cell[(id - 1) as usize] = d;
                next += u32::from(is_new);
                (last_dense, last_id, run) = (d, id, 0);
            }
            run += 1;
            *cell = last_id - 1;
        }
        if run > 0 {
            count[(last_id - 1) as usize] += run;
        }
        let n_cells = next as usize;
        dense_of_cell.truncate(n_cells);
        let mut start = PgError::try_vec(n_cells + 1, "the DBSCAN cell starts")?;
        let mut total = 0u32;
        for &c in &count[..n_cells] {
            start.push(total);
            total += c;
        }
        start.push(total);
        let mut fill =
            PgError::try_collect(start[..n_cells].iter().copied(), "the DBSCAN cell fill")?;
        let mut order = PgError::try_filled(n, 0u32, "the DBSCAN point order")?;
        let mut sorted = PgError::try_filled(n, [0f64; 3], "the DBSCAN sorted points")?;
        for (i, (&c, p)) in cell_of_point.iter().zip(points).enumerate() {
            let k = fill[c as usize] as usize;
            fill[c as usize] += 1;
            order[k] = i as u32;
            sorted[k] = p.map(f64::from);
        }
        let mut offsets: Vec<[isize; 3]> = Vec::with_capacity(NEIGHBOURS);
        for z in -2isize..=2 {
            for y in -2isize..=2 {
                for x in -2isize..=2 {
                    if (x, y, z) != (0, 0, 0) {
                        offsets.push([x, y, z]);
                    }
                }
            }
        }
        offsets.sort_by_key(|o| o.iter().map(|v| v * v).sum::<isize>());
        let (dx, dy) = (dims[0] as isize, dims[1] as isize);
        let deltas: Vec<isize> = offsets
            .iter()
            .map(|o| (o[2] * dy + o[1]) * dx + o[0])
            .collect();
        Ok(Some(Self {
            sorted,
            order,
            start,
            cell_of_point,
            cell_of_dense,
            dense_of_cell,
            forward_deltas: deltas.iter().copied().filter(|&d| d > 0).collect(),
            deltas,
        }))
    }

    fn cell_count(&self) -> usize {
        self.start.len() - 1
    }

    fn points_of(&self, c: u32) -> std::ops::Range<usize> {
        self.start[c as usize] as usize..self.start[c as usize + 1] as usize
    }

    /// The occupied cells within two cells of `c` (not `c`), nearest first;
    /// with `forward`, only those at a positive dense step (each pair of
    /// cells is then seen from one side).
    #[inline]
    fn neighbours_of(&self, c: u32, forward: bool) -> impl Iterator<Item = u32> + '_ {
        let d = self.dense_of_cell[c as usize] as isize;
        self.deltas(forward).iter().filter_map(move |&delta| {
            // In the padded grid, two cells from any occupied cell.
            let id = self.cell_of_dense[(d + delta) as usize];
            id.checked_sub(1)
        })
    }

    /// Dense steps to the cells within two cells, nearest first; with
    /// `forward`, only the positive ones. Selected up front, not filtered
    /// per cell: the signs of the distance-ordered deltas alternate, a
    /// mispredicted branch each.
    #[inline]
    fn deltas(&self, forward: bool) -> &[isize] {
        if forward {
            &self.forward_deltas
        } else {
            &self.deltas
        }
    }

    /// [`Self::neighbours_of`] into `out`, and how many: every lookup is
    /// made and kept or not without a branch, so a cell's irregular pattern
    /// of empty neighbours costs no mispredictions.
    #[inline]
    fn neighbours_into(&self, c: u32, forward: bool, out: &mut [u32; NEAR_SLOTS]) -> usize {
        let d = self.dense_of_cell[c as usize] as isize;
        let mut n = 0;
        for &delta in self.deltas(forward) {
            // In the padded grid, two cells from any occupied cell.
            let id = self.cell_of_dense[(d + delta) as usize];
            out[n % NEAR_SLOTS] = id.wrapping_sub(1);
            n += usize::from(id != 0);
        }
        n
    }

    /// The squared distance as Open3D (nanoflann) computes it.
    #[inline]
    fn d2(a: &[f64; 3], b: &[f64; 3]) -> f64 {
        let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
        dx * dx + dy * dy + dz * dz
    }

    /// DBSCAN on the grid; [`PgError::OutOfMemory`] when its per-point or
    /// per-cell tables cannot be allocated.
    fn dbscan(&self, points: &[Point3], eps: f64, min_points: usize) -> Result<Clustering> {
        let n = points.len();
        let eps2 = eps * eps;
        let cells = self.cell_count();
        // Core flags by sorted position.
        let mut core = PgError::try_filled(n, false, "the DBSCAN core flags")?;
        for c in 0..cells as u32 {
            let own = self.points_of(c);
            if own.len() >= min_points {
                core[own].fill(true);
                continue;
            }
            for k in own.clone() {
                let p = &self.sorted[k];
                let mut count = own.len();
                // Nearest cells first, stopping at min_points: a list of the
                // occupied ones made up front (`neighbours_into`) was slower.
                'scan: for nb in self.neighbours_of(c, false) {
                    for q in &self.sorted[self.points_of(nb)] {
                        count += usize::from(Self::d2(p, q) < eps2);
                        if count >= min_points {
                            break 'scan;
                        }
                    }
                }
                core[k] = count >= min_points;
            }
        }
        // Per cell, its core points (sorted positions), for the pair tests.
        let core_in = |c: u32| self.points_of(c).filter(|&k| core[k]);
        let has_core = PgError::try_collect(
            (0..cells as u32).map(|c| core_in(c).next().is_some()),
            "the DBSCAN core cells",
        )?;
        // Per cell, the box of its core points: a cell or point at least eps
        // from a box has no core point of that box's cell within eps, so its
        // pair tests are skipped (most of the cells two cells away).
        let core_box = PgError::try_collect(
            (0..cells as u32).map(|c| CoreBox::of(core_in(c).map(|k| &self.sorted[k]))),
            "the DBSCAN core boxes",
        )?;
        let far = |gap2: f64| gap2 * (1.0 - PRUNE_MARGIN) >= eps2;
        let mut parent = PgError::try_collect(0..cells as u32, "the DBSCAN union-find")?;
        // A cell's occupied forward (then all) neighbours.
        let mut near = [0u32; NEAR_SLOTS];
        for c in 0..cells as u32 {
            if !has_core[c as usize] {
                continue;
            }
            // The root of c, kept up to date: only this loop links it.
            let mut rc = find_root(&mut parent, c);
            let count = self.neighbours_into(c, true, &mut near);
            for &nb in &near[..count] {
                // Most neighbours already hang straight off c's root (the
                // cells of a surface join early): one load says so, without
                // the walk, whose varying length mispredicted.
                if !has_core[nb as usize] || parent[nb as usize] == rc {
                    continue;
                }
                let rn = find_root(&mut parent, nb);
                if rc == rn {
                    continue;
                }
                let nb_box = &core_box[nb as usize];
                if far(core_box[c as usize].gap2(nb_box)) {
                    continue;
                }
                let close = core_in(c).any(|i| {
                    let p = &self.sorted[i];
                    !far(nb_box.point_gap2(p))
                        && core_in(nb).any(|j| Self::d2(p, &self.sorted[j]) < eps2)
                });
                if close {
                    let (a, b) = (rc.min(rn), rc.max(rn));
                    parent[b as usize] = a;
                    rc = a;
                }
            }
        }
        // Cluster numbers in order of each component's first core point.
        let mut position = PgError::try_filled(n, 0u32, "the DBSCAN point positions")?;
        for (k, &i) in self.order.iter().enumerate() {
            position[i as usize] = k as u32;
        }
        let mut label_of_root = PgError::try_filled(cells, NOISE, "the DBSCAN cluster labels")?;
        let mut labels = PgError::try_filled(n, NOISE, "the DBSCAN labels")?;
        let mut next_label = 0i32;
        for i in 0..n {
            if core[position[i] as usize] {
                let root = find_root(&mut parent, self.cell_of_point[i]) as usize;
                if label_of_root[root] == NOISE {
                    label_of_root[root] = next_label;
                    next_label += 1;
                }
                labels[i] = label_of_root[root];
            }
        }
        // Border points: the lowest label of a core point within eps.
        for i in 0..n {
            let k = position[i] as usize;
            if core[k] {
                continue;
            }
            let p = &self.sorted[k];
            let own = self.cell_of_point[i];
            let mut best = i32::MAX;
            let count = self.neighbours_into(own, false, &mut near);
            for &c in std::iter::once(&own).chain(&near[..count]) {
                if !has_core[c as usize] {
                    continue;
                }
                let label = label_of_root[find_root(&mut parent, c) as usize];
                if label < best
                    && !far(core_box[c as usize].point_gap2(p))
                    && core_in(c).any(|j| Self::d2(p, &self.sorted[j]) < eps2)
                {
                    best = label;
                }
            }
            if best != i32::MAX {
                labels[i] = best;
            }
        }
        Ok(Clustering {
            labels,
            n_clusters: next_label as usize,
        })
    }
}

/// The root of `c` in the union-find forest `parent` (a root is its own
/// parent), halving the path on the way up.
pub(crate) fn find_root(parent: &mut [u32], mut c: u32) -> u32 {
    while parent[c as usize] != c {
        let up = parent[parent[c as usize] as usize];
        parent[c as usize] = up;
        c = up;
    }
    c
}

/// Relative margin of the box pruning: a box gap counts as "at least eps"
/// only when it is so by far more than the rounding of the f64 squared
/// distances (a few ulps), so no pair closer than eps is ever skipped.
const PRUNE_MARGIN: f64 = 1e-9;

/// Axis-aligned box of some points (empty: `lo > hi`, at infinite gap).
struct CoreBox {
    lo: [f64; 3],
    hi: [f64; 3],
}

impl CoreBox {
    fn of<'a>(points: impl Iterator<Item = &'a [f64; 3]>) -> Self {
        let mut b = Self {
            lo: [f64::INFINITY; 3],
            hi: [f64::NEG_INFINITY; 3],
        };
        for p in points {
            for (k, &x) in p.iter().enumerate() {
                b.lo[k] = b.lo[k].min(x);
                b.hi[k] = b.hi[k].max(x);
            }
        }
        b
    }

    /// Squared gap between two boxes (0 when they overlap; infinite when
    /// either is empty).
    fn gap2(&self, other: &Self) -> f64 {
        (0..3)
            .map(|k| {
                let g = (self.lo[k] - other.hi[k])
                    .max(other.lo[k] - self.hi[k])
                    .max(0.0);
                g * g
            })
            .sum()
    }

    /// Squared distance from `p` to the box (infinite when it is empty).
    fn point_gap2(&self, p: &[f64; 3]) -> f64 {
        (0..3)
            .map(|k| {
                let g = (self.lo[k] - p[k]).max(p[k] - self.hi[k]).max(0.0);
                g * g
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(c: [f32; 3], n: usize, step: f32) -> Vec<Point3> {
        (0..n)
            .map(|i| {
                [
                    c[0] + (i % 5) as f32 * step,
                    c[1] + (i / 5) as f32 * step,
                    c[2],
                ]
            })
            .collect()
    }

    #[test]
    fn two_blobs_and_noise() {
        let mut pts = blob([0.0, 0.0, 1.0], 25, 0.005);
        pts.push([0.5, 0.5, 1.0]);
        pts.extend(blob([0.2, 0.0, 1.0], 25, 0.005));
        let c = dbscan(&pts, 0.011, 5).unwrap();
        assert_eq!(c.n_clusters, 2);
        assert!(c.labels[..25].iter().all(|&l| l == 0));
        assert_eq!(c.labels[25], -1);
        assert!(c.labels[26..].iter().all(|&l| l == 1));
    }

    #[test]
    fn euclidean_filters_by_size() {
        let mut pts = blob([0.0, 0.0, 1.0], 10, 0.005);
        pts.extend(blob([0.3, 0.0, 1.0], 3, 0.005));
        let c = euclidean_clusters(&pts, 0.011, 5, 100).unwrap();
        assert_eq!(c.n_clusters, 1);
        assert!(c.labels[10..].iter().all(|&l| l == -1));
    }

    /// Reference DBSCAN: Open3D's loop with brute-force neighbour lists.
    fn brute_dbscan(pts: &[Point3], eps: f64, min_points: usize) -> Vec<i32> {
        let d2 = |a: &Point3, b: &Point3| {
            (0..3)
                .map(|k| (a[k] as f64 - b[k] as f64).powi(2))
                .sum::<f64>()
        };
        let nbs: Vec<Vec<usize>> = pts
            .iter()
            .map(|q| {
                (0..pts.len())
                    .filter(|&j| d2(&pts[j], q) < eps * eps)
                    .collect()
            })
            .collect();
        let mut labels = vec![UNVISITED; pts.len()];
        let mut cluster = 0;
        for i in 0..pts.len() {
            if labels[i] != UNVISITED {
                continue;
            }
            if nbs[i].len() < min_points {
                labels[i] = NOISE;
                continue;
            }
            labels[i] = cluster;
            let mut stack = nbs[i].clone();
            while let Some(j) = stack.pop() {
                if labels[j] == NOISE {
                    labels[j] = cluster;
                }
                if labels[j] != UNVISITED {
                    continue;
                }
                labels[j] = cluster;
                if nbs[j].len() >= min_points {
                    stack.extend(&nbs[j]);
                }
            }
            cluster += 1;
        }
        labels
    }

    #[test]
    fn matches_open3d_loop_on_random_clouds() {
        // Dense random clouds have many border points reachable from two
        // clusters: the label must be the first cluster's, as in Open3D.
        let mut rng = crate::TestRng(99);
        for (n, eps, min_points) in [
            (400, 0.06, 4),
            (600, 0.05, 6),
            (300, 0.1, 1),
            (500, 0.04, 3),
        ] {
            let pts: Vec<Point3> = (0..n)
                .map(|_| std::array::from_fn(|_| rng.f32() * 0.5))
                .collect();
            let got = dbscan(&pts, eps, min_points).unwrap();
            assert_eq!(
                got.labels,
                brute_dbscan(&pts, eps, min_points),
                "n={n} eps={eps} min={min_points}"
            );
        }
    }

    /// Core points about eps apart in every direction, across cells up to
    /// two apart: the box pruning never drops a pair closer than eps.
    #[test]
    fn pairs_at_eps_across_cells() {
        let eps = 0.02;
        let a = [0.1f32, 0.2, 0.5];
        for dir in [
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [1.0, 1.0, 1.0],
            [1.0, -2.0, 0.5],
        ] {
            let len = (dir.iter().map(|d: &f64| d * d).sum::<f64>()).sqrt();
            for scale in [0.999, 1.0 - 1e-6, 1.0, 1.0 + 1e-6, 1.001] {
                let b: Point3 =
                    std::array::from_fn(|k| (a[k] as f64 + dir[k] / len * eps * scale) as f32);
                let mut pts = vec![a; 12];
                pts.extend(std::iter::repeat_n(b, 12));
                let want = brute_dbscan(&pts, eps, 10);
                let cells = CellGrid::new(&pts, eps).unwrap().expect("dense grid");
                assert_eq!(
                    cells.dbscan(&pts, eps, 10).unwrap().labels,
                    want,
                    "{dir:?} {scale}"
                );
            }
        }
    }

    /// The dense-cell DBSCAN gives exactly the breadth-first search's labels
    /// (uniform clouds: many border points reachable from two clusters;
    /// a blob with clustered surfaces, as the pipeline sees).
    #[test]
    fn cell_grid_matches_radius_grid_search() {
        let mut surfaces = Vec::new();
        for (b, c) in [[0.0f32, 0.0, 0.5], [0.07, 0.01, 0.52], [0.3, 0.2, 0.6]]
            .iter()
            .enumerate()
        {
            for i in 0..900 {
                let (u, v) = ((i % 30) as f32 * 0.004, (i / 30) as f32 * 0.004);
                let wobble = ((i * 7 + b) % 11) as f32 * 0.0003;
                surfaces.push([c[0] + u, c[1] + v, c[2] + wobble + 0.3 * u]);
            }
        }
        let cases: [(Vec<Point3>, f64, usize); 6] = [
            (crate::test_cloud(3000, 1, 0.3), 0.02, 10),
            (crate::test_cloud(2000, 2, 0.5), 0.05, 1),
            (crate::test_cloud(2500, 3, 0.4), 0.03, 5),
            (crate::test_cloud(1000, 4, 0.5), 0.2, 30),
            (surfaces.clone(), 0.02, 10),
            (surfaces, 0.012, 6),
        ];
        for (pts, eps, min_points) in cases {
            let Some(cells) = CellGrid::new(&pts, eps).unwrap() else {
                panic!("dense grid expected");
            };
            let fast = cells.dbscan(&pts, eps, min_points).unwrap();
            let grid = RadiusGrid::new(&pts, eps).unwrap();
            let slow = expand(&grid, eps, &grid.core_flags(eps, min_points));
            assert_eq!(fast, slow, "eps={eps} min={min_points}");
            assert!(fast.n_clusters > 0);
        }
    }

    /// A sparse cloud with a huge extent takes the general path, same rules.
    #[test]
    fn sparse_extent_falls_back_to_radius_grid() {
        let mut pts = blob([0.0, 0.0, 1.0], 25, 0.005);
        pts.extend(blob([500.0, 0.0, 1.0], 25, 0.005));
        assert!(CellGrid::new(&pts, 0.011).unwrap().is_none());
        let c = dbscan(&pts, 0.011, 5).unwrap();
        assert_eq!(c.n_clusters, 2);
        assert_eq!(c.labels, brute_dbscan(&pts, 0.011, 5));
        assert_eq!(
            euclidean_clusters(&pts, 0.011, 1, 100).unwrap().n_clusters,
            2
        );
    }

    #[test]
    fn bad_parameters() {
        assert!(dbscan(&[[0.0; 3]], 0.0, 3).is_err());
        assert!(dbscan(&[[0.0; 3]], 0.1, 0).is_err());
        assert!(dbscan(&[], 0.1, 3).unwrap().labels.is_empty());
    }
}
