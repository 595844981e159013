//! A bounding-volume hierarchy over the scene primitives, so that a street of a few hundred objects renders at
//! full KITTI size well under a second (brute force tests every primitive on every ray).

use glam::Vec3;

use super::geometry::{Aabb, Shape, ShapeHit};

/// Primitives per leaf: small leaves keep traversal cheap, and the tree is rebuilt per scene anyway.
const LEAF_SIZE: usize = 4;

#[derive(Clone, Debug)]
struct Node {
    aabb: Aabb,
    /// Leaf: `[start, start + count)` in `order`; inner: `start` = right child (the left child follows the node).
    start: u32,
    count: u32,
}

/// A median-split BVH over shapes, storing only indices.
#[derive(Clone, Debug, Default)]
pub struct Bvh {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

/// The closest hit: primitive index and the surface hit.
#[derive(Clone, Copy, Debug)]
pub struct Hit {
    /// Index into the shape list given to [`Bvh::build`].
    pub index: usize,
    /// The surface hit.
    pub hit: ShapeHit,
}

impl Bvh {
    /// Builds the hierarchy; `O(n log² n)` median splits along the longest axis of the centroid box.
    pub fn build(shapes: &[Shape]) -> Bvh {
        let boxes: Vec<Aabb> = shapes.iter().map(Shape::aabb).collect();
        let mut order: Vec<u32> = (0..shapes.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * shapes.len() / LEAF_SIZE + 1);
        if !shapes.is_empty() {
            build_node(&boxes, &mut order, 0, &mut nodes);
        }
        Bvh { nodes, order }
    }

    /// Closest hit of the ray `o + t d` with `t < t_max` among `shapes` (the list the tree was built from).
    pub fn closest(&self, shapes: &[Shape], o: Vec3, d: Vec3, t_max: f32) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        self.walk(o, d, |i, t_lim| {
            if let Some(hit) = shapes[i].intersect(o, d, t_lim.min(t_best)) {
                t_best = hit.t;
                best = Some(Hit { index: i, hit });
            }
            t_best
        });
        best
    }

    /// True when any shape blocks the ray before `t_max` (shadow rays).
    pub fn occluded(&self, shapes: &[Shape], o: Vec3, d: Vec3, t_max: f32) -> bool {
        let mut blocked = false;
        self.walk(o, d, |i, _| {
            if !blocked && shapes[i].intersect(o, d, t_max).is_some() {
                blocked = true;
            }
            if blocked { 0.0 } else { t_max }
        });
        blocked
    }

    /// Visits the leaves the ray meets; `visit(index, t_limit)` returns the new ray limit (0 stops the walk).
    fn walk(&self, o: Vec3, d: Vec3, mut visit: impl FnMut(usize, f32) -> f32) {
        if self.nodes.is_empty() {
            return;
        }
        let inv_d = d.recip();
        let mut t_lim = f32::INFINITY;
        let mut stack = [0u32; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            if node.aabb.hit(o, inv_d, t_lim).is_none() {
                continue;
            }
            if node.count > 0 {
                for &i in &self.order[node.start as usize..(node.start + node.count) as usize] {
                    t_lim = visit(i as usize, t_lim);
                    if t_lim <= 0.0 {
                        return;
                    }
                }
            } else {
                let left = stack[top].wrapping_add(1);
                stack[top] = node.start;
                stack[top + 1] = left;
                top += 2;
            }
        }
    }
}

fn build_node(boxes: &[Aabb], order: &mut [u32], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let aabb = order
        .iter()
        .fold(Aabb::EMPTY, |acc, &i| acc.union(boxes[i as usize]));
    let me = nodes.len() as u32;
    if order.len() <= LEAF_SIZE {
        nodes.push(Node {
            aabb,
            start: offset as u32,
            count: order.len() as u32,
        });
        return me;
    }
    let centroids = order.iter().fold(Aabb::EMPTY, |acc, &i| {
        let c = boxes[i as usize].center();
        acc.union(Aabb { min: c, max: c })
    });
    let ext = centroids.max - centroids.min;
    let axis = if ext.x >= ext.y && ext.x >= ext.z {
        0
    } else if ext.y >= ext.z {
        1
    } else {
        2
    };
    order.sort_by(|&a, &b| {
        boxes[a as usize].center()[axis].total_cmp(&boxes[b as usize].center()[axis])
    });
    nodes.push(Node {
        aabb,
        start: 0,
        count: 0,
    });
    let mid = order.len() / 2;
    let (lo, hi) = order.split_at_mut(mid);
    build_node(boxes, lo, offset, nodes);
    let right = build_node(boxes, hi, offset + mid, nodes);
    nodes[me as usize].start = right;
    me
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The BVH finds the same closest primitive as brute force on a row of 40 unit boxes along +x.
    #[test]
    fn bvh_matches_brute_force() {
        let shapes: Vec<Shape> = (0..40)
            .map(|i| Shape::Box {
                center_m: Vec3::new(i as f32 * 2.0, (i % 3) as f32 - 1.0, 0.0),
                half_m: Vec3::splat(0.5),
                yaw_rad: 0.1 * i as f32,
            })
            .collect();
        let bvh = Bvh::build(&shapes);
        for k in 0..100 {
            let o = Vec3::new(-3.0, 0.3 * (k % 9) as f32 - 1.2, 0.2);
            let d = Vec3::new(1.0, 0.01 * (k as f32 - 50.0), 0.0);
            let brute = shapes
                .iter()
                .enumerate()
                .filter_map(|(i, s)| s.intersect(o, d, f32::INFINITY).map(|h| (i, h.t)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let got = bvh
                .closest(&shapes, o, d, f32::INFINITY)
                .map(|h| (h.index, h.hit.t));
            assert_eq!(brute.map(|b| b.0), got.map(|g| g.0));
            assert_eq!(bvh.occluded(&shapes, o, d, f32::INFINITY), brute.is_some());
        }
    }
}
