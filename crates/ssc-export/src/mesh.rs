//! Voxel cubes as a triangle mesh: only the faces that touch empty space, coloured by class.
//!
//! Every drawn voxel (label in `1..C`) contributes the faces whose neighbour is outside the grid or not drawn
//! (0 = empty, 255 = ignore, or hidden). Each face has its own 4 vertices (flat colour and normal per face)
//! and 2 triangles, counter-clockwise seen from outside, as glTF and PLY viewers expect.

use ssc_core::grid::VoxelGrid;
use ssc_core::labels::IGNORE_LABEL;

/// Integer `//3*2` dimming of MonoScene's visualisation for voxels outside the camera's view (docs/data-formats.md §1g).
pub fn dim_rgb(rgb: [u8; 3]) -> [u8; 3] {
    rgb.map(|c| c / 3 * 2)
}

/// A triangle mesh in world metres.
///
/// # Invariant
/// `positions`, `normals`, `colors_rgb` and `labels` have one entry per vertex (4 per face); `indices` holds
/// 6 entries (2 triangles) per face, all `< positions.len()`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct VoxelMesh {
    /// Vertex positions, world metres `[x, y, z]`.
    pub positions: Vec<[f32; 3]>,
    /// Outward unit normal of the vertex's face.
    pub normals: Vec<[f32; 3]>,
    /// Vertex colour (the class colour, dimmed out of view).
    pub colors_rgb: Vec<[u8; 3]>,
    /// Class label of the vertex's voxel.
    pub labels: Vec<u8>,
    /// Triangle vertex indices, counter-clockwise seen from outside.
    pub indices: Vec<u32>,
}

impl VoxelMesh {
    /// Number of quad faces.
    pub fn face_count(&self) -> usize {
        self.positions.len() / 4
    }

    /// Axis-aligned bounds `(min, max)` of the positions; `None` for an empty mesh.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        let first = *self.positions.first()?;
        Some(self.positions.iter().fold((first, first), |(lo, hi), p| {
            (
                std::array::from_fn(|a| lo[a].min(p[a])),
                std::array::from_fn(|a| hi[a].max(p[a])),
            )
        }))
    }
}

/// Whether `label` is drawn: a class `1..num_classes` (0 = empty and 255 = ignore never are).
pub fn is_drawn(label: u8, num_classes: usize) -> bool {
    label != 0 && label != IGNORE_LABEL && usize::from(label) < num_classes
}

/// Builds the exposed-face mesh of `labels` (C order over `grid.dims`, storage order).
///
/// `palette_rgb[label]` colours the faces; `in_view[flat]`, when given, dims voxels that are `false` with
/// [`dim_rgb`]. Labels at or beyond `palette_rgb.len()` are not drawn (the caller validates labels).
///
/// # Panics
/// If `labels` (or `in_view`) does not have `grid.num_voxels()` entries.
pub fn build_mesh(
    grid: &VoxelGrid,
    labels: &[u8],
    palette_rgb: &[[u8; 3]],
    in_view: Option<&[bool]>,
) -> VoxelMesh {
    assert_eq!(
        labels.len(),
        grid.num_voxels(),
        "labels must cover the grid"
    );
    if let Some(v) = in_view {
        assert_eq!(v.len(), grid.num_voxels(), "in_view must cover the grid");
    }
    let n_classes = palette_rgb.len();
    let dims = grid.dims;
    let s = grid.voxel_size_m;
    let mut mesh = VoxelMesh::default();
    for (flat, &label) in labels.iter().enumerate() {
        if !is_drawn(label, n_classes) {
            continue;
        }
        let idx = grid.unflatten(flat);
        let mut rgb = palette_rgb[usize::from(label)];
        if in_view.is_some_and(|v| !v[flat]) {
            rgb = dim_rgb(rgb);
        }
        let world = grid.world_from_storage(idx);
        for storage_axis in 0..3 {
            for positive in [false, true] {
                let mut nb = idx;
                let exposed = if positive {
                    nb[storage_axis] += 1;
                    nb[storage_axis] >= dims[storage_axis]
                } else if nb[storage_axis] == 0 {
                    true
                } else {
                    nb[storage_axis] -= 1;
                    false
                };
                if !exposed && is_drawn(labels[grid.flat_index(nb)], n_classes) {
                    continue;
                }
                let world_axis = grid.axes.world_axis_of_storage()[storage_axis];
                push_face(
                    &mut mesh,
                    grid.origin_m,
                    s,
                    world,
                    world_axis,
                    positive,
                    rgb,
                    label,
                );
            }
        }
    }
    mesh
}

/// Appends the face of world voxel `w` normal to `axis` (on its `+` side if `positive`).
#[allow(clippy::too_many_arguments)]
fn push_face(
    mesh: &mut VoxelMesh,
    origin_m: [f32; 3],
    size_m: f32,
    w: [usize; 3],
    axis: usize,
    positive: bool,
    rgb: [u8; 3],
    label: u8,
) {
    // With (axis, u, v) cyclic, e_u × e_v = e_axis: the corner order (0,0),(1,0),(1,1),(0,1) in (u, v) is
    // counter-clockwise seen from +axis; the reversed order faces −axis.
    let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
    let corners: [(usize, usize); 4] = if positive {
        [(0, 0), (1, 0), (1, 1), (0, 1)]
    } else {
        [(0, 0), (0, 1), (1, 1), (1, 0)]
    };
    let base = mesh.positions.len() as u32;
    let mut normal = [0.0f32; 3];
    normal[axis] = if positive { 1.0 } else { -1.0 };
    for (du, dv) in corners {
        let mut c = w;
        c[axis] += usize::from(positive);
        c[u] += du;
        c[v] += dv;
        mesh.positions
            .push(std::array::from_fn(|a| origin_m[a] + c[a] as f32 * size_m));
        mesh.normals.push(normal);
        mesh.colors_rgb.push(rgb);
        mesh.labels.push(label);
    }
    mesh.indices
        .extend_from_slice(&[base, base + 1, base + 2, base, base + 2, base + 3]);
}

#[cfg(test)]
mod tests {
    use super::*;
    use ssc_core::grid::AxisOrder;

    fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }

    /// One voxel: 6 faces, 24 vertices, 12 triangles, bounds = the cube, and every triangle's winding
    /// (cross product of its edges) points along its face normal, i.e. outwards.
    #[test]
    fn single_voxel_is_a_closed_outward_cube() {
        let grid = VoxelGrid::new([1, 1, 1], 0.5, [1.0, 2.0, 3.0]);
        let mesh = build_mesh(&grid, &[1], &[[0; 3], [10, 20, 30]], None);
        assert_eq!((mesh.face_count(), mesh.indices.len()), (6, 36));
        assert_eq!(mesh.bounds(), Some(([1.0, 2.0, 3.0], [1.5, 2.5, 3.5])));
        for tri in mesh.indices.chunks(3) {
            let p: [[f32; 3]; 3] = std::array::from_fn(|k| mesh.positions[tri[k] as usize]);
            let e1 = std::array::from_fn(|a| p[1][a] - p[0][a]);
            let e2 = std::array::from_fn(|a| p[2][a] - p[0][a]);
            let n = cross(e1, e2);
            let face_n = mesh.normals[tri[0] as usize];
            let dot: f32 = (0..3).map(|a| n[a] * face_n[a]).sum();
            assert!(dot > 0.0, "triangle {tri:?} winds inwards");
        }
    }

    /// Two touching voxels share a hidden face pair: 2·6 − 2 = 10 faces. Against empty (0) and ignore (255)
    /// neighbours faces stay; a voxel next to a different class hides the shared face too (both are opaque).
    #[test]
    fn shared_faces_are_hidden() {
        let grid = VoxelGrid::new([3, 1, 1], 1.0, [0.0; 3]);
        let palette = [[0; 3], [1; 3], [2; 3]];
        assert_eq!(
            build_mesh(&grid, &[1, 1, 0], &palette, None).face_count(),
            10
        );
        assert_eq!(
            build_mesh(&grid, &[1, 2, 255], &palette, None).face_count(),
            10
        );
        assert_eq!(
            build_mesh(&grid, &[1, 0, 1], &palette, None).face_count(),
            12
        );
        assert_eq!(
            build_mesh(&grid, &[0, 255, 0], &palette, None).face_count(),
            0
        );
        // A label beyond the palette is not drawn.
        assert_eq!(
            build_mesh(&grid, &[7, 0, 0], &palette, None).face_count(),
            0
        );
    }

    /// NYU's [X, Z, Y] storage: storage [0, 1, 0] is one voxel *up* (world z), so its bottom sits at z = s.
    #[test]
    fn storage_axes_map_to_world_axes() {
        let grid = VoxelGrid {
            dims: [1, 2, 1],
            voxel_size_m: 0.08,
            origin_m: [0.0; 3],
            axes: AxisOrder::XZY,
        };
        let mesh = build_mesh(&grid, &[0, 3], &[[0; 3]; 4], None);
        let (lo, hi) = mesh.bounds().unwrap();
        assert_eq!(lo, [0.0, 0.0, 0.08]);
        assert_eq!(hi, [0.08, 0.08, 0.16]);
    }

    #[test]
    fn out_of_view_voxels_are_dimmed_by_two_thirds() {
        assert_eq!(dim_rgb([214, 38, 40]), [142, 24, 26]);
        let grid = VoxelGrid::new([2, 1, 1], 1.0, [0.0; 3]);
        let mesh = build_mesh(
            &grid,
            &[1, 2],
            &[[0; 3], [90; 3], [30; 3]],
            Some(&[true, false]),
        );
        assert!(mesh.colors_rgb.contains(&[90; 3]) && mesh.colors_rgb.contains(&[20; 3]));
    }
}
