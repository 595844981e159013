//! Host-side geometry shared by training and inference: building a [`SceneGeometry`] with ssc-core's vox2pix,
//! the horizontal-flip augmentation, and the pixel -> voxel map of the surface projection.

use ssc_core::camera::{
    Arithmetic, ImageSize, Intrinsics, Vox2Pix, inverse_4x4, transform_point, vox2pix,
};
use ssc_core::grid::VoxelGrid;

use super::io::SceneGeometry;
use crate::config::MonoMrnConfig;

/// Errors of building a sample's geometry.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum GeometryError {
    /// `cam_from_world` has no inverse.
    #[error("the camera pose (cam_from_world) is singular")]
    SingularPose,
    /// `cam_from_world` is not a rigid transform.
    #[error("the camera pose (cam_from_world): {reason}")]
    NotRigid {
        /// What is wrong.
        reason: &'static str,
    },
    /// The intrinsics describe no camera.
    #[error("the intrinsics {intrinsics:?}: {reason}")]
    BadIntrinsics {
        /// The values.
        intrinsics: Intrinsics,
        /// What is wrong.
        reason: &'static str,
    },
    /// The camera sees no voxel of the grid (a wrong origin or pose), which would be scored as if it did.
    #[error("no voxel of the grid is in the camera's view")]
    NothingInView,
    /// vox2pix output and grid disagree.
    #[error("vox2pix covers {actual} voxels, the grid has {expected}")]
    VoxelCount {
        /// Voxels of the grid.
        expected: usize,
        /// Entries of the vox2pix arrays.
        actual: usize,
    },
    /// The evaluation grid does not fit the config's model grid.
    #[error(
        "grid {actual:?} downsampled by grid.eval_upsample = {factor} is not the config's grid.dims {expected:?}"
    )]
    GridMismatch {
        /// `grid.dims` of the config.
        expected: [usize; 3],
        /// The evaluation grid's dims.
        actual: [usize; 3],
        /// `grid.eval_upsample`.
        factor: usize,
    },
    /// A depth map of the wrong size.
    #[error("depth map has {actual} pixels, the image {expected}")]
    DepthSize {
        /// `width * height`.
        expected: usize,
        /// Pixels given.
        actual: usize,
    },
}

/// Sets the labels where `empty` is true to 0 (empty), unknown ones too; returns how many changed.
///
/// # Panics
/// If the two do not have the same length.
pub fn empty_where(labels: &mut [u8], empty: &[bool]) -> usize {
    assert_eq!(
        labels.len(),
        empty.len(),
        "labels and their free-space mask"
    );
    let mut emptied = 0;
    for (l, &e) in labels.iter_mut().zip(empty) {
        if e && *l != 0 {
            *l = 0;
            emptied += 1;
        }
    }
    emptied
}

/// The model grid for an evaluation (target) grid: `eval_grid` coarsened by `grid.eval_upsample`, checked
/// against `grid.dims` (NYU: the 60x36x60 target itself; KITTI: 256x256x32 -> 128x128x16 at 0.4 m).
///
/// # Errors
/// [`GeometryError::GridMismatch`].
pub fn model_grid(
    config: &MonoMrnConfig,
    eval_grid: &VoxelGrid,
) -> Result<VoxelGrid, GeometryError> {
    let f = config.grid.eval_upsample;
    let g = eval_grid.downsampled(f);
    if g.dims != config.grid.dims || eval_grid.dims.iter().any(|d| d % f != 0) {
        return Err(GeometryError::GridMismatch {
            expected: config.grid.dims,
            actual: eval_grid.dims,
            factor: f,
        });
    }
    Ok(g)
}

/// NYU's camera intrinsics at 640x480 (MonoScene `NYUDataset.cam_k`, docs/data-formats.md §1a).
pub const NYU_INTRINSICS: Intrinsics = Intrinsics {
    fx: 518.8579,
    fy: 518.8579,
    cx: 320.0,
    cy: 240.0,
};
/// NYU image size the intrinsics refer to.
pub const NYU_IMAGE: ImageSize = ImageSize {
    width: 640,
    height: 480,
};
/// A SemanticKITTI `P2` camera of sequences 04-10 (`fx = fy = 707.0912`, `cx = 601.8873`, `cy = 183.1104`) for
/// the 1241x376 image, whose 1220x370 top-left crop keeps these intrinsics.
pub const KITTI_INTRINSICS: Intrinsics = Intrinsics {
    fx: 707.0912,
    fy: 707.0912,
    cx: 601.8873,
    cy: 183.1104,
};
/// Height of the synthetic NYU camera above the floor, metres (the demo scene's 1.18 m).
const NYU_CAMERA_HEIGHT_M: f64 = 1.18;
/// Height of the KITTI camera above the road, metres (the KITTI rig's 1.65 m).
const KITTI_CAMERA_HEIGHT_M: f64 = 1.65;

/// A standard camera and model grid for `config`'s dataset, for benchmarks, stats and tests that need a
/// plausible geometry without a dataset: NYU's camera 1.18 m above the floor looking along world +Y at a
/// grid that starts 0.5 m ahead (as in NYU0001); KITTI's camera looking along velodyne +x over the
/// standard grid. Intrinsics are scaled to `dataset.image_size`.
///
/// # Errors
/// [`GeometryError::SingularPose`] never for these poses; kept for the shared constructor.
pub fn standard_geometry(config: &MonoMrnConfig) -> Result<SceneGeometry, GeometryError> {
    use crate::config::DatasetKind;
    let [w, h] = config.dataset.image_size;
    let image = ImageSize {
        width: w,
        height: h,
    };
    let dims = config.grid.dims;
    let size = config.grid.voxel_size_m;
    let (k, cam_from_world, grid, arithmetic) = match config.dataset.kind {
        DatasetKind::Nyu => {
            let k = NYU_INTRINSICS.scaled(
                w as f64 / NYU_IMAGE.width as f64,
                h as f64 / NYU_IMAGE.height as f64,
            );
            // Camera x = world X, camera y (down) = -world Z, camera z (forward) = world Y.
            let world_from_cam = [
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
                [0.0, -1.0, 0.0, NYU_CAMERA_HEIGHT_M],
                [0.0, 0.0, 0.0, 1.0],
            ];
            let cam_from_world = inverse_4x4(&world_from_cam).ok_or(GeometryError::SingularPose)?;
            // Storage [X, Z, Y]; world extent X = dims[0], Y = dims[2].
            let half_x = dims[0] as f32 * size / 2.0;
            let grid = VoxelGrid {
                dims,
                voxel_size_m: size,
                origin_m: [-half_x, 0.5, -0.05],
                axes: ssc_core::grid::AxisOrder::XZY,
            };
            (k, cam_from_world, grid, Arithmetic::F32)
        }
        DatasetKind::Kitti => {
            // Camera x = -velo y, camera y = -velo z, camera z = velo x; the camera sits at the velodyne origin.
            let cam_from_world = [
                [0.0, -1.0, 0.0, 0.0],
                [0.0, 0.0, -1.0, 0.0],
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0, 1.0],
            ];
            let half_y = dims[1] as f32 * size / 2.0;
            let grid = VoxelGrid::new(dims, size, [0.0, -half_y, -(KITTI_CAMERA_HEIGHT_M as f32)]);
            (KITTI_INTRINSICS, cam_from_world, grid, Arithmetic::F64)
        }
    };
    SceneGeometry::new(&cam_from_world, &k, &grid, image, arithmetic)
}

impl SceneGeometry {
    /// Runs vox2pix (ssc-core, MonoScene's exact arithmetic) for `grid` and stores it in storage order.
    ///
    /// The one validation of geometry that every path (dataset loader, `infer`, `eval`, `train`) goes through:
    /// finite intrinsics with positive focal lengths, a rigid pose, and a grid the camera sees.
    ///
    /// # Errors
    /// [`GeometryError::BadIntrinsics`], [`GeometryError::NotRigid`], [`GeometryError::SingularPose`],
    /// [`GeometryError::NothingInView`].
    pub fn new(
        cam_from_world: &[[f64; 4]; 4],
        intrinsics: &Intrinsics,
        grid: &VoxelGrid,
        image: ImageSize,
        arithmetic: Arithmetic,
    ) -> Result<Self, GeometryError> {
        intrinsics
            .check()
            .map_err(|reason| GeometryError::BadIntrinsics {
                intrinsics: *intrinsics,
                reason,
            })?;
        ssc_core::camera::check_rigid(cam_from_world)
            .map_err(|reason| GeometryError::NotRigid { reason })?;
        let world_from_cam = inverse_4x4(cam_from_world).ok_or(GeometryError::SingularPose)?;
        let vox = vox2pix(cam_from_world, intrinsics, grid, image, arithmetic);
        if !vox.fov_mask.iter().any(|&v| v) {
            return Err(GeometryError::NothingInView);
        }
        Self::from_vox2pix(&vox, grid, intrinsics, world_from_cam, image)
    }

    /// Wraps a vox2pix result given in **world (X, Y, Z) enumeration order** (as ssc-core's `vox2pix` and
    /// MonoScene produce it), permuting it into `grid`'s storage order.
    ///
    /// # Errors
    /// [`GeometryError::VoxelCount`] if the arrays do not cover the grid.
    pub fn from_vox2pix(
        vox: &Vox2Pix,
        grid: &VoxelGrid,
        intrinsics: &Intrinsics,
        world_from_cam: [[f64; 4]; 4],
        image: ImageSize,
    ) -> Result<Self, GeometryError> {
        let n = grid.num_voxels();
        for len in [
            vox.pixel_uv.len(),
            vox.fov_mask.len(),
            vox.pixel_depth_m.len(),
        ] {
            if len != n {
                return Err(GeometryError::VoxelCount {
                    expected: n,
                    actual: len,
                });
            }
        }
        let v = vox.to_storage_order(grid);
        // vox2pix pixels of out-of-FOV voxels can be far outside any image; they are never looked up, so clamp
        // them into i32 range.
        let clamp = |x: i64| x.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        Ok(Self {
            image_size: [image.width, image.height],
            grid: *grid,
            intrinsics: *intrinsics,
            world_from_cam,
            voxel_u: v.pixel_uv.iter().map(|p| clamp(p[0])).collect(),
            voxel_v: v.pixel_uv.iter().map(|p| clamp(p[1])).collect(),
            voxel_in_fov: v.fov_mask,
            voxel_depth_m: v.pixel_depth_m.iter().map(|&d| d as f32).collect(),
            flipped: false,
        })
    }

    /// The geometry of the left-right mirrored image: `u <- (W - 1) - u` for the pixel lookup (MonoScene's
    /// flip augmentation; the 3D geometry and target are unchanged). Applying it twice gives back `self`.
    pub fn flipped_horizontally(&self) -> Self {
        let w = self.image_size[0] as i32;
        Self {
            voxel_u: self.voxel_u.iter().map(|&u| (w - 1) - u).collect(),
            flipped: !self.flipped,
            ..self.clone()
        }
    }

    /// Number of voxels of the model grid.
    pub fn num_voxels(&self) -> usize {
        self.grid.num_voxels()
    }

    /// A depth map of this geometry's image: `W * H` entries.
    fn check_depth_size(&self, depth_m: &[f32]) -> Result<(), GeometryError> {
        let [w, h] = self.image_size;
        if depth_m.len() == w * h {
            Ok(())
        } else {
            Err(GeometryError::DepthSize {
                expected: w * h,
                actual: depth_m.len(),
            })
        }
    }

    /// Which voxels of this grid refined `upsample` times (the evaluation grid) `depth_m` sees through: the
    /// centre projects onto a pixel with a depth and lies more than `margin_m` in front of it. C order over the
    /// refined grid's storage axes, like the labels the arg-max reads off it.
    ///
    /// # Errors
    /// [`GeometryError::DepthSize`] when `depth_m` does not have `W * H` entries.
    pub fn seen_through(
        &self,
        depth_m: &[f32],
        upsample: usize,
        margin_m: f32,
    ) -> Result<Vec<bool>, GeometryError> {
        self.check_depth_size(depth_m)?;
        let [w, h] = self.image_size;
        let fine = VoxelGrid {
            dims: self.grid.dims.map(|d| d * upsample),
            voxel_size_m: self.grid.voxel_size_m / upsample as f32,
            ..self.grid
        };
        let cam_from_world =
            inverse_4x4(&self.world_from_cam).ok_or(GeometryError::SingularPose)?;
        let image = ImageSize {
            width: w,
            height: h,
        };
        let vox = vox2pix(
            &cam_from_world,
            &self.intrinsics,
            &fine,
            image,
            Arithmetic::F64,
        )
        .to_storage_order(&fine);
        Ok(vox
            .fov_mask
            .iter()
            .zip(&vox.pixel_uv)
            .zip(&vox.pixel_depth_m)
            .map(|((&in_view, &[u, v]), &z)| {
                if !in_view {
                    return false;
                }
                let u = if self.flipped { w as i64 - 1 - u } else { u };
                let d = f64::from(depth_m[v as usize * w + u as usize]);
                d > 0.0 && d.is_finite() && z < d - f64::from(margin_m)
            })
            .collect())
    }

    /// For every pixel of a depth map (row-major `v * W + u`, metres, `0` = missing), the storage-order flat
    /// index of the voxel its back-projection lands in, or `None` (missing or non-finite depth, outside the
    /// grid). SSCNet / SATNet convention: the pixel's integer coordinates, floor into the grid
    /// (docs/data-formats.md §1f); with a flipped image, pixel `u` of the mirrored map is pixel `W - 1 - u`
    /// of the camera.
    ///
    /// # Errors
    /// [`GeometryError::DepthSize`] when `depth_m` does not have `W * H` entries.
    pub fn surface_voxels(&self, depth_m: &[f32]) -> Result<Vec<Option<usize>>, GeometryError> {
        self.check_depth_size(depth_m)?;
        let w = self.image_size[0];
        let k = &self.intrinsics;
        Ok(depth_m
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                if !(d > 0.0 && d.is_finite()) {
                    return None;
                }
                let (u_img, v) = (i % w, i / w);
                let u = if self.flipped { w - 1 - u_img } else { u_img };
                let d = f64::from(d);
                let p_cam = [
                    (u as f64 - k.cx) * d / k.fx,
                    (v as f64 - k.cy) * d / k.fy,
                    d,
                ];
                let p = transform_point(&self.world_from_cam, p_cam);
                let idx = self.grid.voxel_at(p.map(|c| c as f32))?;
                Some(self.grid.flat_index(idx))
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ssc_core::camera::IDENTITY_4X4;

    /// A 2x1x3 KITTI-ordered grid of 1 m voxels in the camera frame, 2 m ahead; camera f = 10 at (5, 5) on a
    /// 10x10 image. Voxel [i, 0, k] has centre (i - 0.5, 0, 2.5 + k) relative to... see the numbers below.
    fn tiny() -> SceneGeometry {
        let grid = VoxelGrid::new([2, 1, 3], 1.0, [-1.0, -0.5, 2.0]);
        let k = Intrinsics {
            fx: 10.0,
            fy: 10.0,
            cx: 5.0,
            cy: 5.0,
        };
        SceneGeometry::new(
            &IDENTITY_4X4,
            &k,
            &grid,
            ImageSize {
                width: 10,
                height: 10,
            },
            Arithmetic::F64,
        )
        .unwrap()
    }

    /// A wall 4 m away: voxel centres at z = 2.5, 3.5, 4.5 are seen through while more than the margin in
    /// front of it; refined 2x the grid's 0.5 m voxels at z = 2.25 .. 3.75 are; a pixel without depth sees
    /// nothing; the flip mirrors which pixel a voxel reads.
    #[test]
    fn seen_through_is_the_space_in_front_of_the_depth() {
        let g = tiny();
        let wall = vec![4.0f32; 100];
        // C order [i, 0, k]: k is the fastest axis.
        assert_eq!(
            g.seen_through(&wall, 1, 0.0).unwrap(),
            [true, true, false, true, true, false]
        );
        assert_eq!(
            g.seen_through(&wall, 1, 0.5).unwrap(),
            [true, false, false, true, false, false]
        );
        let fine = g.seen_through(&wall, 2, 0.0).unwrap();
        assert_eq!(fine.len(), 4 * 2 * 6);
        for (flat, &through) in fine.iter().enumerate() {
            assert_eq!(through, flat % 6 < 4, "voxel {flat}");
        }
        // Depth only on the right half (u >= 5): voxel i = 0 projects to u = 3, i = 1 to u = 6 or 7.
        let right: Vec<f32> = (0..100)
            .map(|p| if p % 10 >= 5 { 4.0 } else { 0.0 })
            .collect();
        let through = g.seen_through(&right, 1, 0.0).unwrap();
        assert_eq!(through, [false, false, false, true, true, false]);
        let mirrored = g
            .flipped_horizontally()
            .seen_through(&right, 1, 0.0)
            .unwrap();
        assert_eq!(mirrored, [true, true, false, false, false, false]);
        assert!(matches!(
            g.seen_through(&wall[..99], 1, 0.0),
            Err(GeometryError::DepthSize { .. })
        ));
    }

    #[test]
    fn empty_where_counts_what_it_changes() {
        let mut labels = [0u8, 3, 255, 7];
        assert_eq!(empty_where(&mut labels, &[true, true, true, false]), 2);
        assert_eq!(labels, [0, 0, 0, 7]);
    }

    /// Centre of voxel [0, 0, 0] is (-0.5, 0, 2.5): u = round(-0.5 * 10 / 2.5 + 5) = 3, v = 5, z = 2.5.
    /// Voxel [1, 0, 2]: (0.5, 0, 4.5): u = round(5 / 4.5 + 5) = round(6.11) = 6.
    #[test]
    fn geometry_follows_vox2pix() {
        let g = tiny();
        assert_eq!(
            (g.voxel_u[0], g.voxel_v[0], g.voxel_depth_m[0]),
            (3, 5, 2.5)
        );
        assert_eq!(g.voxel_u[5], 6);
        assert!(g.voxel_in_fov.iter().all(|&f| f));
        let f = g.flipped_horizontally();
        assert_eq!(f.voxel_u[0], 6);
        assert_eq!(f.flipped_horizontally(), g);
    }

    /// Pixel (u=3, v=5) at depth 2.5 back-projects to (-0.5, 0, 2.5), voxel [0, 0, 0]; at depth 9 it leaves the
    /// grid; depth 0 is missing. Mirrored, pixel u = 6 is camera pixel 3.
    #[test]
    fn surface_voxels_back_project() {
        let g = tiny();
        let mut depth = vec![0.0f32; 100];
        depth[5 * 10 + 3] = 2.5;
        depth[5 * 10 + 4] = 9.0;
        let s = g.surface_voxels(&depth).unwrap();
        assert_eq!(s[53], Some(0));
        assert_eq!(s[54], None);
        assert_eq!(s.iter().filter(|v| v.is_some()).count(), 1);
        let mut mirrored = vec![0.0f32; 100];
        mirrored[5 * 10 + 6] = 2.5;
        assert_eq!(
            g.flipped_horizontally().surface_voxels(&mirrored).unwrap()[56],
            Some(0)
        );
        assert!(matches!(
            g.surface_voxels(&[1.0]),
            Err(GeometryError::DepthSize { .. })
        ));
    }

    /// The real scene NYU0001 (label volume + depth PNG): back-projected depth pixels land on occupied 1:4
    /// voxels for most valid pixels under the [X, Z, Y] storage order, and vox2pix puts 91,093 voxel centres in
    /// the FOV (docs/data-formats.md §1a). Reading the storage as [X, Y, Z] instead makes the hits collapse, so
    /// the test pins the axis order.
    #[test]
    fn nyu0001_depth_lands_on_occupied_voxels() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/nyu");
        let vol = ssc_core::nyu::read_bin(std::path::Path::new(&format!("{dir}/NYU0001_0000.bin")))
            .unwrap();
        let (target, _) = ssc_core::nyu::targets(&vol).unwrap();
        let depth = ssc_core::depth::DepthMap::read_nyu_png(std::path::Path::new(&format!(
            "{dir}/NYU0001_0000.png"
        )))
        .unwrap();
        let world_from_cam = vol.world_from_cam.map(|r| r.map(f64::from));
        let cam_from_world = vol.cam_from_world().unwrap().map(|r| r.map(f64::from));
        let hits = |axes| {
            let grid = VoxelGrid {
                axes,
                ..VoxelGrid::nyu_target(vol.vox_origin_m)
            };
            let g = SceneGeometry::new(
                &cam_from_world,
                &NYU_INTRINSICS,
                &grid,
                NYU_IMAGE,
                Arithmetic::F32,
            )
            .unwrap();
            assert_eq!(
                g.world_from_cam.map(|r| r.map(|v| (v * 1e4).round())),
                world_from_cam.map(|r| r.map(|v| (v * 1e4).round()))
            );
            let voxels = g.surface_voxels(&depth.depth_m).unwrap();
            let landed: Vec<usize> = voxels.iter().flatten().copied().collect();
            let on = landed
                .iter()
                .filter(|&&v| (1..=11).contains(&target[v]))
                .count();
            (
                g.voxel_in_fov.iter().filter(|&&f| f).count(),
                on as f64 / landed.len() as f64,
            )
        };
        let (fov, right) = hits(ssc_core::grid::AxisOrder::XZY);
        assert!(
            (fov as i64 - 91_093).abs() <= 3,
            "{fov} voxel centres in the FOV"
        );
        assert!(
            right > 0.6,
            "{right:.3} of the depth pixels land on occupied voxels"
        );
        let (_, swapped) = hits(ssc_core::grid::AxisOrder::XYZ);
        assert!(
            swapped < right / 2.0,
            "swapped axes: {swapped:.3} vs {right:.3}"
        );
    }
}
