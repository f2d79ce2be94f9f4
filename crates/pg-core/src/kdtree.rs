//! A static 3-D k-d tree for exact k-nearest-neighbour queries.
//!
//! Built by recursive median split (select_nth) on the axis of largest
//! spread, with buckets of up to [`LEAF`] points; nodes are implicit in a
//! permuted index array. Queries keep a sorted array of the k best (k is
//! small in every caller) and prune on the splitting plane.
//!
//! Build: O(N log N). Query: O(log N + k) expected for well-spread clouds.

use crate::Point3;

const LEAF: usize = 12;

#[derive(Debug, Clone)]
enum Node {
    Leaf {
        start: u32,
        end: u32,
    },
    Split {
        axis: u8,
        value: f32,
        left: u32,
        right: u32,
    },
}

/// Exact kNN index over a borrowed cloud.
#[derive(Debug, Clone)]
pub struct KdTree<'a> {
    points: &'a [Point3],
    order: Vec<u32>,
    nodes: Vec<Node>,
}

impl<'a> KdTree<'a> {
    /// Index `points` (assumed finite).
    pub fn new(points: &'a [Point3]) -> Self {
        let mut tree = Self {
            points,
            order: (0..points.len() as u32).collect(),
            nodes: Vec::new(),
        };
        if !points.is_empty() {
            tree.build(0, points.len());
        }
        tree
    }

    fn build(&mut self, start: usize, end: usize) -> u32 {
        let id = self.nodes.len() as u32;
        if end - start <= LEAF {
            self.nodes.push(Node::Leaf {
                start: start as u32,
                end: end as u32,
            });
            return id;
        }
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for &i in &self.order[start..end] {
            let p = &self.points[i as usize];
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let axis = (0..3)
            .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
            .unwrap_or(0);
        let mid = start + (end - start) / 2;
        let pts = self.points;
        self.order[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
            pts[a as usize][axis].total_cmp(&pts[b as usize][axis])
        });
        let value = pts[self.order[mid] as usize][axis];
        self.nodes.push(Node::Split {
            axis: axis as u8,
            value,
            left: 0,
            right: 0,
        });
        let left = self.build(start, mid);
        let right = self.build(mid, end);
        self.nodes[id as usize] = Node::Split {
            axis: axis as u8,
            value,
            left,
            right,
        };
        id
    }

    /// The `k` nearest points to `query` as (squared distance, index),
    /// nearest first; fewer when the cloud is smaller than `k`.
    pub fn knn(&self, query: &Point3, k: usize, out: &mut Vec<(f64, u32)>) {
        out.clear();
        if self.nodes.is_empty() || k == 0 {
            return;
        }
        self.search(0, query, k, out);
    }

    fn search(&self, node: u32, q: &Point3, k: usize, best: &mut Vec<(f64, u32)>) {
        match self.nodes[node as usize] {
            Node::Leaf { start, end } => {
                for &i in &self.order[start as usize..end as usize] {
                    let p = &self.points[i as usize];
                    let d = (0..3)
                        .map(|a| (p[a] as f64 - q[a] as f64).powi(2))
                        .sum::<f64>();
                    if best.len() < k || d < best[best.len() - 1].0 {
                        // Sorted insertion by shifting from the end (k is
                        // small): no `insert` memmove call per candidate.
                        if best.len() < k {
                            best.push((d, i));
                        } else {
                            let last = best.len() - 1;
                            best[last] = (d, i);
                        }
                        let mut at = best.len() - 1;
                        while at > 0 && best[at - 1].0 > d {
                            best.swap(at - 1, at);
                            at -= 1;
                        }
                    }
                }
            }
            Node::Split {
                axis,
                value,
                left,
                right,
            } => {
                let diff = q[axis as usize] as f64 - value as f64;
                let (near, far) = if diff < 0.0 {
                    (left, right)
                } else {
                    (right, left)
                };
                self.search(near, q, k, best);
                if best.len() < k || diff * diff < best[best.len() - 1].0 {
                    self.search(far, q, k, best);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn knn_matches_brute_force() {
        let pts = crate::test_cloud(700, 7, 1.0);
        let tree = KdTree::new(&pts);
        let mut out = Vec::new();
        for q in pts.iter().step_by(17) {
            tree.knn(q, 9, &mut out);
            let mut brute: Vec<f64> = pts
                .iter()
                .map(|p| (0..3).map(|a| (p[a] as f64 - q[a] as f64).powi(2)).sum())
                .collect();
            brute.sort_by(f64::total_cmp);
            let got: Vec<f64> = out.iter().map(|x| x.0).collect();
            assert_eq!(got, brute[..9].to_vec());
        }
    }
}
