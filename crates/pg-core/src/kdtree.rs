//! A static 3-D k-d tree for exact k-nearest-neighbour queries.
//!
//! Built by recursive median split (select_nth) on the axis of largest
//! spread, with buckets of up to [`LEAF`] points; nodes are stored in
//! pre-order (a split's left child follows it) over a permuted index array,
//! and leaves scan a copy of the points in that order. Each split keeps its
//! children's extents along its axis (the left child's largest coordinate,
//! the right child's smallest), each node its lowest point index, and the
//! tree the cloud's bounding box.
//!
//! Queries descend into the nearer child first and prune with the squared
//! distance from the query to the cell's box, kept incrementally as in
//! nanoflann's `searchLevel` (the incremental distance of Arya & Mount,
//! "Algorithms for fast vector quantization", DCC 1993): per-axis squared
//! offsets of the query from the cell start from the bounding box, and
//! crossing into a far child on axis `a` replaces offset `a` by the squared
//! distance to that child's face. (Pruning on the splitting plane alone
//! searches almost every node for a query far from the cloud, where the
//! plane is much nearer than the k-th best.) Everything is in `f64` (`f32`
//! coordinates up to `f32::MAX` square without overflow), and the box
//! distance is re-summed from the three offsets in the order point distances
//! are summed, so rounding never makes it exceed the distance of a point in
//! the cell.
//!
//! Candidates are ordered by (squared distance, index) lexicographically,
//! and a cell is skipped only when it cannot hold one before the k-th best:
//! its box distance is larger, or equal and its lowest index is higher. So a
//! query returns exactly the first k of a brute-force sort by (distance,
//! index), whatever the traversal skipped; ties (duplicates, or queries so
//! far away that all distances round equal) go to the lowest indices, and
//! of two equally near cells the one with the lower index is searched
//! first. The k best are a sorted array for k up to [`SORTED_MAX_K`]
//! (fastest for the small k of every caller) and a binary max-heap above
//! it, sorted at the end; k is clamped to the cloud's size.
//!
//! Build: O(N log N). Query: O(log N + k) nodes expected for well-spread
//! clouds, near the cloud or far from it; O(k log N), around the paths to
//! the k lowest indices, when all distances round equal. Each accepted
//! candidate costs O(k) up to [`SORTED_MAX_K`] and O(log k) above it, plus
//! O(k log k) to sort the heap.

use crate::Point3;

/// Largest leaf bucket.
const LEAF: usize = 12;

/// Up to this many neighbours the k best are kept in a sorted array
/// (insertion O(k), fastest for small k); above it in a binary max-heap
/// (insertion O(log k)).
const SORTED_MAX_K: usize = 32;

/// A candidate or result: (squared distance, index).
type Cand = (f64, u32);

/// After every real candidate: fills the sorted array before a search.
const NONE: Cand = (f64::INFINITY, u32::MAX);

/// Whether `a` comes before `b` in (squared distance, index) order.
#[inline(always)]
fn before(a: Cand, b: Cand) -> bool {
    // Non-short-circuit: one branch for the caller, not two.
    (a.0 < b.0) | ((a.0 == b.0) & (a.1 < b.1))
}

#[derive(Debug, Clone, Copy)]
enum Node {
    Leaf {
        start: u32,
        end: u32,
    },
    /// The left child is the next node. `lo` is the left child's largest
    /// coordinate along `axis`, `hi` the right child's smallest (the median).
    Split {
        axis: u8,
        lo: f32,
        hi: f32,
        right: u32,
    },
}

/// Exact kNN index over a borrowed cloud.
#[derive(Debug, Clone)]
pub struct KdTree<'a> {
    points: &'a [Point3],
    order: Vec<u32>,
    /// `points` permuted by `order`: leaves scan contiguous memory.
    sorted: Vec<Point3>,
    nodes: Vec<Node>,
    /// Lowest point index under each node: decides the cells whose box
    /// distance equals the k-th best distance.
    min_index: Vec<u32>,
    /// The cloud's bounding box (the root cell): lower, upper corner.
    bbox: [Point3; 2],
}

#[cfg(test)]
thread_local! {
    /// Nodes entered by queries on this thread (tests only).
    static VISITED: std::cell::Cell<usize> = const { std::cell::Cell::new(0) };
}

impl<'a> KdTree<'a> {
    /// Index `points` (assumed finite).
    pub fn new(points: &'a [Point3]) -> Self {
        let mut tree = Self {
            points,
            order: (0..points.len() as u32).collect(),
            sorted: Vec::new(),
            nodes: Vec::new(),
            min_index: Vec::new(),
            bbox: [[0.0; 3]; 2],
        };
        if !points.is_empty() {
            tree.bbox = tree.bounds(0, points.len());
            tree.build(0, points.len());
            tree.sorted = tree.order.iter().map(|&i| points[i as usize]).collect();
        }
        tree
    }

    /// Bounding box of `order[start..end]`.
    fn bounds(&self, start: usize, end: usize) -> [Point3; 2] {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for &i in &self.order[start..end] {
            let p = &self.points[i as usize];
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        [lo, hi]
    }

    fn build(&mut self, start: usize, end: usize) -> u32 {
        let id = self.nodes.len() as u32;
        if end - start <= LEAF {
            self.nodes.push(Node::Leaf {
                start: start as u32,
                end: end as u32,
            });
            let min = self.order[start..end]
                .iter()
                .fold(u32::MAX, |m, &i| m.min(i));
            self.min_index.push(min);
            return id;
        }
        let [lo, hi] = self.bounds(start, end);
        let axis = (0..3)
            .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
            .unwrap_or(0);
        let mid = start + (end - start) / 2;
        let pts = self.points;
        let (below, &mut median, _) = self.order[start..end]
            .select_nth_unstable_by(mid - start, |&a, &b| {
                pts[a as usize][axis].total_cmp(&pts[b as usize][axis])
            });
        let value = pts[median as usize][axis];
        let left_max = below
            .iter()
            .fold(f32::NEG_INFINITY, |m, &i| m.max(pts[i as usize][axis]));
        self.nodes.push(Node::Split {
            axis: axis as u8,
            lo: left_max,
            hi: value,
            right: 0,
        });
        self.min_index.push(0);
        let left = self.build(start, mid);
        let right = self.build(mid, end);
        if let Node::Split { right: r, .. } = &mut self.nodes[id as usize] {
            *r = right;
        }
        self.min_index[id as usize] =
            self.min_index[left as usize].min(self.min_index[right as usize]);
        id
    }

    /// The `k` nearest points to `query` as (squared distance, index),
    /// sorted by (distance, index) — ties to the lower index; all the
    /// points when the cloud has fewer than `k`.
    pub fn knn(&self, query: &Point3, k: usize, out: &mut Vec<(f64, u32)>) {
        out.clear();
        let k = k.min(self.points.len());
        if k == 0 {
            return;
        }
        let q = query.map(f64::from);
        let [lo, hi] = self.bbox;
        let mut off = [0.0; 3];
        for a in 0..3 {
            let d = if q[a] < lo[a] as f64 {
                q[a] - lo[a] as f64
            } else if q[a] > hi[a] as f64 {
                q[a] - hi[a] as f64
            } else {
                0.0
            };
            off[a] = d * d;
        }
        let rd = off[0] + off[1] + off[2];
        if k <= SORTED_MAX_K {
            out.resize(k, NONE);
            let mut search = Search {
                tree: self,
                q,
                best: Sorted { v: out, len: 0 },
            };
            search.run(0, off, rd);
            // Every point is offered until k are held (a cell is skipped
            // only against a real k-th best), and k <= N: all k are real.
            debug_assert_eq!(search.best.len, k);
        } else {
            out.reserve(k);
            Search {
                tree: self,
                q,
                best: Heap { v: out, k },
            }
            .run(0, off, rd);
            // Squared distances are >= +0.0, so their bits sort as they do.
            out.sort_unstable_by_key(|&(d, i)| (d.to_bits(), i));
        }
    }
}

/// The k best candidates so far.
trait Best {
    /// The k-th best, or [`NONE`] while fewer than k were offered.
    fn worst(&self) -> Cand;
    /// Keep `c` if it comes before the k-th best.
    fn offer(&mut self, c: Cand);
}

/// Small k: sorted, `NONE`-filled to length k, the first `len` real.
struct Sorted<'v> {
    v: &'v mut [Cand],
    len: usize,
}

impl Best for Sorted<'_> {
    #[inline(always)]
    fn worst(&self) -> Cand {
        self.v[self.v.len() - 1]
    }

    #[inline(always)]
    fn offer(&mut self, c: Cand) {
        let b = &mut *self.v;
        // While filling, the new one goes in at `len` (the NONEs after it
        // need no shifting); then in place of the k-th best.
        let mut at = self.len.min(b.len() - 1);
        // Most candidates are farther than the k-th best: one compare.
        if c.0 > b[at].0 || !before(c, b[at]) {
            return;
        }
        self.len = (self.len + 1).min(b.len());
        // Shift from the end (k is small): no memmove call per candidate.
        // Short-circuit: a nearer one is shifted past on one compare.
        while at > 0 && (c.0 < b[at - 1].0 || (c.0 == b[at - 1].0 && c.1 < b[at - 1].1)) {
            b[at] = b[at - 1];
            at -= 1;
        }
        b[at] = c;
    }
}

/// Large k: a binary max-heap in (distance, index) order, at most k long.
struct Heap<'v> {
    v: &'v mut Vec<Cand>,
    k: usize,
}

impl Best for Heap<'_> {
    #[inline(always)]
    fn worst(&self) -> Cand {
        if self.v.len() < self.k {
            NONE
        } else {
            self.v[0]
        }
    }

    fn offer(&mut self, c: Cand) {
        let v = &mut *self.v;
        if v.len() < self.k {
            let mut at = v.len();
            v.push(c);
            while at > 0 {
                let up = (at - 1) / 2;
                if !before(v[up], c) {
                    break;
                }
                v[at] = v[up];
                at = up;
            }
            v[at] = c;
        } else if before(c, v[0]) {
            let n = v.len();
            let mut at = 0;
            loop {
                let l = 2 * at + 1;
                if l >= n {
                    break;
                }
                // The larger child, branch-free (a coin toss to predict).
                let child = if l + 1 < n {
                    l + before(v[l], v[l + 1]) as usize
                } else {
                    l
                };
                if !before(c, v[child]) {
                    break;
                }
                v[at] = v[child];
                at = child;
            }
            v[at] = c;
        }
    }
}

/// One query's state: the query in `f64` and the k best.
struct Search<'t, 'a, B> {
    tree: &'t KdTree<'a>,
    q: [f64; 3],
    best: B,
}

impl<B: Best> Search<'_, '_, B> {
    /// Whether the cell `node`, at squared box distance `rd` from the query,
    /// may hold a candidate before the k-th best.
    #[inline(always)]
    fn admits(&self, node: usize, rd: f64) -> bool {
        let w = self.best.worst();
        rd < w.0 || (rd == w.0 && self.tree.min_index[node] < w.1)
    }

    /// Search the cell `node`, whose box is `off` (squared per-axis offsets
    /// of the query from it) away, `rd` in all (`off` summed in order).
    fn run(&mut self, node: usize, off: [f64; 3], rd: f64) {
        #[cfg(test)]
        VISITED.with(|v| v.set(v.get() + 1));
        let tree = self.tree;
        match tree.nodes[node] {
            Node::Leaf { start, end } => {
                let q = self.q;
                let (start, end) = (start as usize, end as usize);
                for (p, &i) in tree.sorted[start..end].iter().zip(&tree.order[start..end]) {
                    let dx = p[0] as f64 - q[0];
                    let dy = p[1] as f64 - q[1];
                    let dz = p[2] as f64 - q[2];
                    self.best.offer((dx * dx + dy * dy + dz * dz, i));
                }
            }
            Node::Split {
                axis,
                lo,
                hi,
                right,
            } => {
                let a = axis as usize;
                // Offsets of the query from the left child's upper face and
                // the right child's lower face (lo <= hi).
                let below = self.q[a] - lo as f64;
                let above = self.q[a] - hi as f64;
                let (mut near, mut far, cut) = if below + above < 0.0 {
                    (node + 1, right as usize, above)
                } else {
                    (right as usize, node + 1, below)
                };
                // The far child's box: only its offset along `a` changes.
                let (mut near_off, mut far_off) = (off, off);
                far_off[a] = cut * cut;
                let far_rd = far_off[0] + far_off[1] + far_off[2];
                if far_rd == rd && tree.min_index[far] < tree.min_index[near] {
                    // Equally near (all distances round equal far away, or
                    // the query on a plane): the lower index first.
                    std::mem::swap(&mut near, &mut far);
                    std::mem::swap(&mut near_off, &mut far_off);
                }
                // The near child's box is this cell's distance away, which
                // was admitted just before (nothing was offered since), so
                // it is entered without a check (at worst one extra visit
                // when the admission was an exact tie).
                self.run(near, near_off, rd);
                if self.admits(far, far_rd) {
                    self.run(far, far_off, far_rd);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dist2(p: &Point3, q: &Point3) -> f64 {
        (0..3).map(|a| (p[a] as f64 - q[a] as f64).powi(2)).sum()
    }

    /// The first `k` points by (squared distance, index).
    fn brute(pts: &[Point3], q: &Point3, k: usize) -> Vec<(f64, u32)> {
        let mut all: Vec<(f64, u32)> = pts
            .iter()
            .enumerate()
            .map(|(i, p)| (dist2(p, q), i as u32))
            .collect();
        let order = |a: &(f64, u32), b: &(f64, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        if k < all.len() {
            all.select_nth_unstable_by(k, order);
            all.truncate(k);
        }
        all.sort_by(order);
        all
    }

    /// `tree.knn` into `out`, returning the nodes it entered.
    fn visits(tree: &KdTree, q: &Point3, k: usize, out: &mut Vec<(f64, u32)>) -> usize {
        let before = VISITED.with(|v| v.get());
        tree.knn(q, k, out);
        VISITED.with(|v| v.get()) - before
    }

    #[test]
    fn knn_matches_brute_force() {
        let pts = crate::test_cloud(700, 7, 1.0);
        let tree = KdTree::new(&pts);
        let mut out = Vec::new();
        for q in pts.iter().step_by(17) {
            for k in [1, 3, 9, 20] {
                tree.knn(q, k, &mut out);
                assert_eq!(out, brute(&pts, q, k));
            }
        }
    }

    #[test]
    fn far_queries_match_brute_force_and_visit_few_nodes() {
        let n = 50_000;
        let pts = crate::test_cloud(n, 3, 1.0);
        let tree = KdTree::new(&pts);
        assert_eq!(tree.nodes.len(), 9887);
        let mut rng = crate::TestRng(11);
        let mut out = Vec::new();
        for scale in [1e6_f32, 1e30, 1e38] {
            for _ in 0..40 {
                let q: Point3 = std::array::from_fn(|_| (rng.f32() * 2.0 - 1.0) * scale);
                for k in [1, 3, 20, 40] {
                    let seen = visits(&tree, &q, k, &mut out);
                    assert_eq!(out, brute(&pts, &q, k), "q {q:?} k {k}");
                    // Plane-only pruning enters every node for these
                    // queries. When every distance rounds equal (1e30,
                    // 1e38) the k lowest indices are found by their
                    // subtrees' lowest index: O(k log N) nodes.
                    let limit = if scale == 1e6 {
                        n / LEAF / 10
                    } else {
                        60 + 30 * k
                    };
                    assert!(seen < limit, "{seen} nodes for q {q:?} k {k}");
                }
            }
        }
        // At 1e30 every distance rounds to the same value: the lowest indices.
        tree.knn(&[1e30, -1e30, 1e30], 5, &mut out);
        let got: Vec<u32> = out.iter().map(|c| c.1).collect();
        assert_eq!(got, [0, 1, 2, 3, 4]);
    }

    #[test]
    fn large_k_matches_brute_force_with_ties() {
        // Points on a coarse lattice: many equal distances.
        let mut rng = crate::TestRng(5);
        let pts: Vec<Point3> = (0..600)
            .map(|_| std::array::from_fn(|_| (rng.f32() * 6.0).floor()))
            .collect();
        let tree = KdTree::new(&pts);
        let mut out = Vec::new();
        let queries = [
            [2.0, 3.0, 1.0],
            [2.5, 2.5, 2.5],
            [0.3, 5.2, -1.0],
            [40.0, 3.0, 3.0],
        ];
        for q in &queries {
            for k in [
                SORTED_MAX_K,
                SORTED_MAX_K + 1,
                100,
                599,
                600,
                601,
                usize::MAX,
            ] {
                tree.knn(q, k, &mut out);
                assert_eq!(out, brute(&pts, q, k), "q {q:?} k {k}");
                assert!(out.capacity() < 2 * pts.len());
            }
        }
        let mut out = Vec::new();
        tree.knn(&queries[0], usize::MAX, &mut out);
        assert!(out.capacity() <= pts.len());
    }

    #[test]
    fn duplicates_and_ties_give_the_lowest_indices_first() {
        let same = vec![[0.5_f32, -1.0, 2.0]; 100];
        let tree = KdTree::new(&same);
        let mut out = Vec::new();
        for q in [same[0], [3.0, 3.0, 3.0], [1e30, 0.0, 0.0]] {
            for k in [1, 3, 20, 50, 100, 200] {
                tree.knn(&q, k, &mut out);
                let got: Vec<u32> = out.iter().map(|c| c.1).collect();
                assert_eq!(got, (0..k.min(100) as u32).collect::<Vec<_>>());
            }
        }
        // Duplicated clusters in shuffled order: ties among the copies.
        let base = crate::test_cloud(300, 9, 1.0);
        let mut pts = Vec::new();
        let mut rng = crate::TestRng(2);
        for _ in 0..4 {
            for p in &base {
                pts.push(if rng.f32() < 0.5 { *p } else { base[0] });
            }
        }
        let tree = KdTree::new(&pts);
        for q in base.iter().step_by(7) {
            for k in [1, 2, 3, 4, 8, 20, 33, 64] {
                tree.knn(q, k, &mut out);
                assert_eq!(out, brute(&pts, q, k), "q {q:?} k {k}");
            }
        }
    }

    #[test]
    fn quantized_clouds_match_brute_force() {
        // Repeated coordinates put queries on splitting planes and make
        // cells equally near: the tie-breaking paths.
        let mut rng = crate::TestRng(8);
        for levels in [2.0_f32, 5.0, 16.0] {
            let pts: Vec<Point3> = (0..2000)
                .map(|_| std::array::from_fn(|_| (rng.f32() * levels).floor() * 0.25))
                .collect();
            let tree = KdTree::new(&pts);
            let mut out = Vec::new();
            for q in pts.iter().step_by(13) {
                let q2 = q.map(|c| c + 0.125);
                for q in [*q, q2] {
                    for k in [1, 2, 3, 5, 12, 20, 32, 33, 70] {
                        tree.knn(&q, k, &mut out);
                        assert_eq!(out, brute(&pts, &q, k), "q {q:?} k {k}");
                    }
                }
            }
        }
    }

    #[test]
    fn empty_and_tiny_clouds() {
        let mut out = vec![(1.0, 1)];
        KdTree::new(&[]).knn(&[0.0; 3], 3, &mut out);
        assert!(out.is_empty());
        let pts = [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        let tree = KdTree::new(&pts);
        tree.knn(&[0.0; 3], 0, &mut out);
        assert!(out.is_empty());
        tree.knn(&[0.0; 3], 5, &mut out);
        assert_eq!(out, [(0.0, 1), (1.0, 0)]);
    }
}
