//! 2D -> 3D projections: surface (SATNet-style depth back-projection), sight (MonoScene's FLoSP) and the
//! Distance Attention Projection (MonoMRN Sec. 3.3.2, Eq. 6). All three are differentiable with respect to the
//! 2D features (they are gathers and scatter-adds of feature columns); the DAP weights are differentiable with
//! respect to the depth map too (the 1/(d - d' + 1) branch).
//!
//! Conventions: docs/data-formats.md §1f. Features of a map with output stride `s` (image pixels per feature cell) are
//! read at cell `(floor(u / s), floor(v / s))`, a single nearest cell, zero outside the FOV.

use burn::prelude::*;
use burn::tensor::IndexingUpdateOp;

use super::io::SceneGeometry;
use crate::config::DapFront;

/// Where each voxel reads the feature map, as flat cell indices `cy * w + cx`, `h * w` (a zero column) for
/// out-of-FOV voxels. Cells are clamped into the map (a map of size floor(H / s) can miss the last row or
/// column of an in-FOV pixel).
fn sight_cells(g: &SceneGeometry, stride: usize, map_hw: [usize; 2]) -> Vec<i64> {
    let [h, w] = map_hw;
    let sentinel = (h * w) as i64;
    let s = stride as i32;
    (0..g.num_voxels())
        .map(|n| {
            if !g.voxel_in_fov[n] {
                return sentinel;
            }
            let cx = (g.voxel_u[n].div_euclid(s)).clamp(0, w as i32 - 1) as i64;
            let cy = (g.voxel_v[n].div_euclid(s)).clamp(0, h as i32 - 1) as i64;
            cy * w as i64 + cx
        })
        .collect()
}

/// `[C, h, w]` -> `[C, h * w + 1]` with a trailing zero column (the out-of-FOV sentinel).
fn with_zero_column(map: Tensor<3>) -> Tensor<2> {
    let [c, h, w] = map.dims();
    let flat: Tensor<2> = map.reshape([c, h * w]);
    let zero = Tensor::<2>::zeros([c, 1], &flat.device());
    Tensor::cat(vec![flat, zero], 1)
}

/// Sight projection (FLoSP at one scale): every voxel in the frustum takes the feature of the cell its centre
/// projects to; voxels outside the FOV get zeros.
///
/// # Shapes
/// `features`: `[batch, C, h, w]` with output stride `stride` w.r.t. the geometry's pixels ->
/// `[batch, C, X, Y, Z]` (model grid).
///
/// # Panics
/// If `geometry.len()` differs from the batch size or the samples' grids differ.
pub fn sight_projection(
    features: Tensor<4>,
    stride: usize,
    geometry: &[SceneGeometry],
) -> Tensor<5> {
    let [b, c, h, w] = features.dims();
    assert_eq!(geometry.len(), b, "one geometry per sample");
    let device = features.device();
    let dims = geometry[0].grid.dims;
    let per_sample: Vec<Tensor<2>> = geometry
        .iter()
        .enumerate()
        .map(|(i, g)| {
            assert_eq!(
                g.grid.dims, dims,
                "all samples of a batch share the model grid"
            );
            let cells = Tensor::<1, Int>::from_data(
                TensorData::new(sight_cells(g, stride, [h, w]), [g.num_voxels()]),
                &device,
            );
            let map: Tensor<3> = features.clone().narrow(0, i, 1).reshape([c, h, w]);
            with_zero_column(map).select(1, cells)
        })
        .collect();
    Tensor::stack::<3>(per_sample, 0).reshape([b, c, dims[0], dims[1], dims[2]])
}

/// Surface projection: each valid depth pixel is back-projected into the grid ([`SceneGeometry::surface_voxels`])
/// and the voxel receives that pixel's feature, averaged over the pixels landing in it; other voxels get zeros.
///
/// # Shapes
/// `features`: `[batch, C, h, w]` (output stride `stride`), `depth_m`: `[batch, H, W]` at the geometry's image
/// size -> `[batch, C, X, Y, Z]`.
///
/// # Panics
/// If the depth map's size differs from the geometry's image size (a caller bug: the batch is checked when built).
pub fn surface_projection(
    features: Tensor<4>,
    stride: usize,
    depth_m: &Tensor<3>,
    geometry: &[SceneGeometry],
) -> Tensor<5> {
    let [b, c, h, w] = features.dims();
    assert_eq!(geometry.len(), b, "one geometry per sample");
    let device = features.device();
    let dims = geometry[0].grid.dims;
    let n = geometry[0].num_voxels();
    let depth_host = depth_m
        .to_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 depth");
    let [_, dh, dw] = depth_m.dims();
    let per_sample: Vec<Tensor<2>> = geometry
        .iter()
        .enumerate()
        .map(|(i, g)| {
            let depth = &depth_host[i * dh * dw..(i + 1) * dh * dw];
            let voxels = g
                .surface_voxels(depth)
                .expect("depth map matches the image size");
            // Unique (voxel, cell) pairs with their multiplicity, then weight = multiplicity / pixels in voxel.
            let mut pairs: Vec<(usize, usize)> = voxels
                .iter()
                .enumerate()
                .filter_map(|(p, v)| {
                    let v = (*v)?;
                    let (u, row) = (p % dw, p / dw);
                    let u = u.min(dw - 1);
                    let cx = (u / stride).min(w - 1);
                    let cy = (row / stride).min(h - 1);
                    Some((v, cy * w + cx))
                })
                .collect();
            pairs.sort_unstable();
            let mut count = vec![0u32; n];
            for &(v, _) in &pairs {
                count[v] += 1;
            }
            let mut voxel_idx = Vec::new();
            let mut cell_idx = Vec::new();
            let mut weight = Vec::new();
            for chunk in pairs.chunk_by(|a, b| a == b) {
                let (v, cell) = chunk[0];
                voxel_idx.push(v as i64);
                cell_idx.push(cell as i64);
                weight.push(chunk.len() as f32 / count[v] as f32);
            }
            let out = Tensor::<2>::zeros([c, n], &device);
            if voxel_idx.is_empty() {
                return out;
            }
            let m = voxel_idx.len();
            let map: Tensor<2> = features.clone().narrow(0, i, 1).reshape([c, h * w]);
            let cells = Tensor::<1, Int>::from_data(TensorData::new(cell_idx, [m]), &device);
            let targets = Tensor::<1, Int>::from_data(TensorData::new(voxel_idx, [m]), &device);
            let wt = Tensor::<1>::from_data(TensorData::new(weight, [m]), &device);
            let values = map.select(1, cells) * wt.reshape([1, m]);
            out.select_assign(1, targets, values, IndexingUpdateOp::Add)
        })
        .collect();
    Tensor::stack::<3>(per_sample, 0).reshape([b, c, dims[0], dims[1], dims[2]])
}

/// The Distance Attention Projection (Sec. 3.3.2, Eq. 6): the sight projection, each voxel's feature weighted
/// by its distance to the observed surface ([`distance_attention_weights`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DistanceAttentionProjection {
    /// δ: the RMS error of the depth source (m), how far in front of the surface a voxel is still uncertain.
    pub delta_m: f32,
    /// Which voxels in front of the surface weigh 0.5.
    pub front: DapFront,
}

impl DistanceAttentionProjection {
    /// # Shapes
    /// `features`: `[batch, C, h, w]` (output stride `stride`), `depth_m`: `[batch, H, W]` at the geometry's
    /// image size -> `[batch, C, X, Y, Z]`.
    pub fn forward(
        &self,
        features: Tensor<4>,
        stride: usize,
        depth_m: Tensor<3>,
        geometry: &[SceneGeometry],
    ) -> Tensor<5> {
        let w = distance_attention_weights(depth_m, geometry, self.delta_m, self.front);
        sight_projection(features, stride, geometry) * w
    }
}

/// Weight given to voxels whose pixel has no depth (`d' = 0`): the "uncertain, in front of the surface" value
/// 0.5, so that missing depth neither erases the sight feature nor trusts it fully (the paper is silent).
pub const MISSING_DEPTH_WEIGHT: f32 = 0.5;

/// The distance attention w_d of every voxel (Eq. 6, with docs/design.md §4's reading): with `d` the voxel centre's
/// camera depth and `d'` the depth map at its pixel,
/// `1 / (d - d' + 1)` behind the surface, `1` at the surface (`|d - d'| <= voxel_size / 2`); in front of it
/// ([`DapFront::WithinDelta`]) `0.5` within `delta` and `0` further in front (observed free space), or
/// ([`DapFront::AsPrinted`]) `0.5` wherever `d > delta`; `0` outside the FOV, [`MISSING_DEPTH_WEIGHT`] where
/// `d'` is missing.
///
/// # Shapes
/// `depth_m`: `[batch, H, W]` at the geometry's image size -> `[batch, 1, X, Y, Z]`.
pub fn distance_attention_weights(
    depth_m: Tensor<3>,
    geometry: &[SceneGeometry],
    delta_m: f32,
    front: DapFront,
) -> Tensor<5> {
    let [b, dh, dw] = depth_m.dims();
    assert_eq!(geometry.len(), b, "one geometry per sample");
    let device = depth_m.device();
    let dims = geometry[0].grid.dims;
    let n = geometry[0].num_voxels();
    let half_voxel = geometry[0].grid.voxel_size_m / 2.0;
    let per_sample: Vec<Tensor<1>> = geometry
        .iter()
        .enumerate()
        .map(|(i, g)| {
            let sentinel = (dh * dw) as i64;
            let pix: Vec<i64> = (0..n)
                .map(|k| {
                    if g.voxel_in_fov[k] {
                        let u = (g.voxel_u[k] as i64).clamp(0, dw as i64 - 1);
                        let v = (g.voxel_v[k] as i64).clamp(0, dh as i64 - 1);
                        v * dw as i64 + u
                    } else {
                        sentinel
                    }
                })
                .collect();
            let flat: Tensor<1> = depth_m.clone().narrow(0, i, 1).reshape([dh * dw]);
            let flat = Tensor::cat(vec![flat, Tensor::<1>::zeros([1], &device)], 0);
            let d_surface = flat.select(
                0,
                Tensor::<1, Int>::from_data(TensorData::new(pix, [n]), &device),
            );
            let d_voxel =
                Tensor::<1>::from_data(TensorData::new(g.voxel_depth_m.clone(), [n]), &device);
            let fov =
                Tensor::<1, Bool>::from_data(TensorData::new(g.voxel_in_fov.clone(), [n]), &device);
            let diff = d_voxel.clone() - d_surface.clone();
            // Behind: 1 / (diff + 1); clamp first so the unused branch never divides by zero (its gradient is
            // masked, but 0 * inf would still be NaN).
            let behind = (diff.clone().clamp_min(0.0) + 1.0).recip();
            let ones = Tensor::<1>::ones([n], &device);
            let w = ones.clone().mul_scalar(0.0);
            let front_half = match front {
                DapFront::WithinDelta => diff.clone().greater_elem(-delta_m),
                DapFront::AsPrinted => d_voxel.greater_elem(delta_m),
            };
            let w = w.mask_where(front_half, ones.clone().mul_scalar(0.5));
            let w = w.mask_where(diff.clone().greater_elem(half_voxel), behind);
            let w = w.mask_where(diff.abs().lower_equal_elem(half_voxel), ones.clone());
            let w = w.mask_where(
                d_surface.lower_equal_elem(0.0),
                ones.mul_scalar(MISSING_DEPTH_WEIGHT),
            );
            w.mask_fill(fov.bool_not(), 0.0)
        })
        .collect();
    Tensor::stack::<2>(per_sample, 0).reshape([b, 1, dims[0], dims[1], dims[2]])
}

#[cfg(test)]
mod tests {
    use super::*;
    use ssc_core::camera::{ImageSize, Intrinsics, Vox2Pix};
    use ssc_core::grid::{AxisOrder, VoxelGrid};

    fn parse_f32(v: &serde_json::Value) -> Vec<f32> {
        v["data"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    }

    /// MonoScene's FLoSP (project_scale 1) on the reference vectors of `fixtures/reference/flosp.json`: the NYU
    /// case ([X, Z, Y] storage, vox2pix list in X, Y, Z) and the KITTI case, exactly.
    #[test]
    fn sight_projection_reproduces_flosp_reference() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/reference/flosp.json"
        );
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let device = Device::flex();
        let x2d = parse_f32(&json["x2d"]);
        let features = Tensor::<4>::from_data(TensorData::new(x2d, [1, 3, 5, 7]), &device);
        for (case, axes) in [("NYU", AxisOrder::XZY), ("kitti", AxisOrder::XYZ)] {
            let c = &json["cases"][case];
            let size: Vec<usize> = c["scene_size"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as usize)
                .collect();
            let grid = VoxelGrid {
                dims: [size[0], size[1], size[2]],
                voxel_size_m: 1.0,
                origin_m: [0.0; 3],
                axes,
            };
            let pix: Vec<i64> = c["projected_pix"]["data"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64().unwrap())
                .collect();
            let fov: Vec<bool> = c["fov_mask"]["data"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_i64().unwrap() != 0)
                .collect();
            let vox = Vox2Pix {
                pixel_uv: pix.chunks(2).map(|p| [p[0], p[1]]).collect(),
                fov_mask: fov,
                pixel_depth_m: vec![1.0; 48],
            };
            let k = Intrinsics {
                fx: 1.0,
                fy: 1.0,
                cx: 0.0,
                cy: 0.0,
            };
            let g = SceneGeometry::from_vox2pix(
                &vox,
                &grid,
                &k,
                ssc_core::camera::IDENTITY_4X4,
                ImageSize {
                    width: 7,
                    height: 5,
                },
            )
            .unwrap();
            let got = sight_projection(features.clone(), 1, &[g]);
            assert_eq!(got.dims(), [1, 3, size[0], size[1], size[2]]);
            let want = parse_f32(&c["x3d"]);
            assert_eq!(
                got.to_data().try_to_vec::<f32>().unwrap(),
                want,
                "case {case}"
            );
        }
    }

    /// One ray through a 1x1x8 grid of 0.5 m voxels along the optical axis (centres at z = 0.25, 0.75, ..., 3.75),
    /// surface d' = 2.0, delta = 0.8, half voxel = 0.25:
    /// z=0.25, 0.75: diff -1.75, -1.25 <= -0.8 -> 0; z=1.25: diff -0.75 -> 0.5; z=1.75: -0.25 -> 1 (surface);
    /// z=2.25: +0.25 -> 1; z=2.75: 0.75 -> 1/1.75; z=3.25: 1/2.25; z=3.75: 1/2.75.
    #[test]
    fn distance_attention_on_a_hand_made_ray() {
        let device = Device::flex();
        let grid = VoxelGrid::new([1, 1, 8], 0.5, [-0.25, -0.25, 0.0]);
        let k = Intrinsics {
            fx: 1.0,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
        };
        let g = SceneGeometry::new(
            &ssc_core::camera::IDENTITY_4X4,
            &k,
            &grid,
            ImageSize {
                width: 1,
                height: 1,
            },
            ssc_core::camera::Arithmetic::F64,
        )
        .unwrap();
        assert!(g.voxel_in_fov.iter().all(|&f| f));
        let depth = Tensor::<3>::from_data(TensorData::new(vec![2.0f32], [1, 1, 1]), &device);
        let weights = |front| {
            distance_attention_weights(depth.clone(), std::slice::from_ref(&g), 0.8, front)
                .to_data()
                .try_to_vec::<f32>()
                .unwrap()
        };
        let w = weights(DapFront::WithinDelta);
        let want = [0.0, 0.0, 0.5, 1.0, 1.0, 1.0 / 1.75, 1.0 / 2.25, 1.0 / 2.75];
        for (a, b) in w.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{w:?}");
        }
        // As printed, 0.5 for every voxel in front farther than delta = 0.8 from the camera: z = 1.25 only
        // (z = 0.25, 0.75 are closer than delta).
        let w = weights(DapFront::AsPrinted);
        let want = [0.0, 0.0, 0.5, 1.0, 1.0, 1.0 / 1.75, 1.0 / 2.25, 1.0 / 2.75];
        for (a, b) in w.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{w:?}");
        }
        let w = distance_attention_weights(
            depth.clone(),
            std::slice::from_ref(&g),
            0.1,
            DapFront::AsPrinted,
        )
        .to_data()
        .try_to_vec::<f32>()
        .unwrap();
        assert_eq!(&w[..3], &[0.5, 0.5, 0.5], "{w:?}");
        let w = distance_attention_weights(
            depth.clone(),
            std::slice::from_ref(&g),
            0.1,
            DapFront::WithinDelta,
        )
        .to_data()
        .try_to_vec::<f32>()
        .unwrap();
        assert_eq!(&w[..3], &[0.0, 0.0, 0.0], "{w:?}");
        let missing = Tensor::<3>::zeros([1, 1, 1], &device);
        let w = distance_attention_weights(missing, &[g], 0.8, DapFront::WithinDelta)
            .to_data()
            .try_to_vec::<f32>()
            .unwrap();
        assert!(w.iter().all(|&v| v == MISSING_DEPTH_WEIGHT));
    }

    /// Two pixels of a 2x1 image at depth 1 land in one voxel: it gets the mean of their features; the
    /// gradient w.r.t. each pixel's feature is 1/2.
    #[test]
    fn surface_projection_averages_and_is_differentiable() {
        let device = Device::flex().autodiff();
        // Camera at the origin looking along +z; fx = 1, cx = 0.5: pixel u=0 -> x = -0.5, u=1 -> x = 0.5.
        let grid = VoxelGrid::new([1, 1, 2], 2.0, [-1.0, -1.0, 0.0]);
        let k = Intrinsics {
            fx: 1.0,
            fy: 1.0,
            cx: 0.5,
            cy: 0.0,
        };
        let g = SceneGeometry::new(
            &ssc_core::camera::IDENTITY_4X4,
            &k,
            &grid,
            ImageSize {
                width: 2,
                height: 1,
            },
            ssc_core::camera::Arithmetic::F64,
        )
        .unwrap();
        let f = Tensor::<4>::from_data(TensorData::new(vec![2.0f32, 4.0], [1, 1, 1, 2]), &device)
            .require_grad();
        let depth = Tensor::<3>::ones([1, 1, 2], &device);
        let out = surface_projection(f.clone(), 1, &depth, &[g]);
        assert_eq!(out.to_data().try_to_vec::<f32>().unwrap(), vec![3.0, 0.0]);
        let grads = out.sum().backward();
        assert_eq!(
            f.grad(&grads)
                .unwrap()
                .to_data()
                .try_to_vec::<f32>()
                .unwrap(),
            vec![0.5, 0.5]
        );
    }
}
