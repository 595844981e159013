//! What goes into the network and what comes out: [`SceneBatch`], [`SceneGeometry`], [`MonoMrnOutput`].
//!
//! The geometry of a sample (which pixel each voxel centre projects to, at which camera depth, and how a depth
//! pixel lands in the grid) is computed once on the host by [`SceneGeometry`] and shared by training and
//! inference, so that the projections of [`crate::model::projection`] see exactly what the data pipeline saw.
//!
//! Voxel order. Every per-voxel quantity here is in the **model grid order**: the C-order flattening of the
//! tensor axes `[X, Y, Z]` of the logits `[batch, classes, X, Y, Z]`. For NYU the tensor axes are the world
//! axes `[X, Z(height), Y]` of the label volume (docs/data-formats.md §1a), for SemanticKITTI `[x, y, z]` = forward,
//! left, up. [`SceneGeometry::from_vox2pix`] performs the reordering from vox2pix's world (X, Y, Z)
//! enumeration, so no other code needs to know about it.

use burn::prelude::*;
use ssc_core::camera::Intrinsics;
use ssc_core::grid::VoxelGrid;

use super::ms_gru::GruStepCost;
use crate::config::DepthSource;

/// Per-sample camera and grid geometry, host side (plain `Vec`s, in the model grid order of the module docs).
///
/// Build it with [`SceneGeometry::new`] (ssc-core's vox2pix) or [`SceneGeometry::from_vox2pix`]; training and
/// inference use the same functions (`crate::model::geometry`).
///
/// # Invariants
/// `voxel_u`, `voxel_v`, `voxel_in_fov` and `voxel_depth_m` all have `grid.num_voxels()` entries, in the
/// storage (= tensor) order of `grid`.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneGeometry {
    /// Image size `[width, height]` in pixels of the image the pixel coordinates refer to (before any
    /// downsampling inside the encoder).
    pub image_size: [usize; 2],
    /// The model grid (the logits' `[X, Y, Z]` are its storage axes).
    pub grid: VoxelGrid,
    /// Pinhole intrinsics in pixels of `image_size`.
    pub intrinsics: Intrinsics,
    /// Row-major 4x4 rigid transform from the camera frame to the grid's world frame (NYU: the `.bin`
    /// `cam_pose`; KITTI: `inv(Tr)`), used to back-project depth pixels for the surface projection.
    pub world_from_cam: [[f64; 4]; 4],
    /// Image column of each voxel centre (vox2pix `u`, round-half-even).
    pub voxel_u: Vec<i32>,
    /// Image row of each voxel centre (vox2pix `v`).
    pub voxel_v: Vec<i32>,
    /// vox2pix `fov_mask`: `0 <= u < W`, `0 <= v < H` and in front of the camera.
    pub voxel_in_fov: Vec<bool>,
    /// Camera-frame depth `z` of each voxel centre, metres (vox2pix `pix_z`).
    pub voxel_depth_m: Vec<f32>,
    /// The image (and depth map) were mirrored left-right (training augmentation, docs/data-formats.md §1a): the
    /// pixel lookup is mirrored, the 3D geometry is not.
    pub flipped: bool,
}

/// One batch for [`crate::model::MonoMrn::forward`].
#[derive(Debug, Clone)]
pub struct SceneBatch {
    /// RGB images, `[batch, 3, H, W]`, normalised with the ImageNet mean and std (docs/data-formats.md §1a).
    pub image: Tensor<4>,
    /// Depth maps `[batch, H, W]` in metres, `0` where depth is missing. Required when the depth source is
    /// `file` or `oracle` (it is then the depth the projections use); with `head` it is optional and, when
    /// present, it is only the ground truth of the depth loss ([`crate::loss::depth_loss`]).
    pub depth_m: Option<Tensor<3>>,
    /// The geometry of every sample of the batch, in batch order.
    pub geometry: Vec<SceneGeometry>,
}

/// Everything the network predicts for one batch; the train helper's losses read these fields.
///
/// Index `t` of the sequences is the recurrent step: `logits[0]` is the coarse MSSC `y0`, `logits[t]` (t >= 1)
/// the MRN prediction after iteration t. `masks[0]` is `m0`, `masks[t]` the mask after iteration t's update.
/// `mask_logits[t - 1]` holds the mask updater's two-class logits computed from `logits[t]` (one entry per
/// iteration; the mask after the last iteration is produced as well so that it can be supervised, although no
/// later iteration consumes it). Without mask initialisation, `mask_logits` has one extra leading entry: the
/// updater's output on `y0` that gives `m0`.
#[derive(Debug, Clone)]
pub struct MonoMrnOutput {
    /// Class logits `y0..yN`, each `[batch, classes, X, Y, Z]` at the **evaluation** resolution (the model grid
    /// upsampled by `grid.eval_upsample`, e.g. KITTI 128x128x16 -> 256x256x32; identical for NYU), or at the
    /// model grid when [`LogitGrid::Model`] was asked for.
    pub logits: Vec<Tensor<5>>,
    /// Mask updater logits, each `[batch, 2, X, Y, Z]` at the model grid resolution; channel
    /// [`OCCUPIED_CHANNEL`] = occupied, [`EMPTY_CHANNEL`] = empty (softmax over the two gives `m_o`, `m_e`).
    pub mask_logits: Vec<Tensor<5>>,
    /// Binary masks `m0..mN`, each `[batch, 1, X, Y, Z]` at the model grid resolution (true = in the mask).
    pub masks: Vec<Tensor<5, Bool>>,
    /// Depth the projections used, `[batch, H, W]` metres: the head's prediction (differentiable) with
    /// `depth.source = "head"`, the frozen depth stage's (detached) with `"stage"`, else the given depth map.
    pub depth_m: Tensor<3>,
    /// Where `depth_m` came from (a depth head's prediction is what [`crate::loss::depth_loss`] trains).
    pub depth_source: DepthSource,
    /// Per MS-GRU step: active voxels, candidate outputs and MACs of the masks that ran (empty for the coarse
    /// baseline).
    pub gru_steps: Vec<GruStepCost>,
}

/// The grid of the class logits a forward pass returns.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum LogitGrid {
    /// Upsampled by `grid.eval_upsample` (what the metrics score).
    #[default]
    Evaluation,
    /// The model grid, for consumers that upsample as they read (training's losses, the arg-max).
    Model,
}

/// Channel of the mask updater's logits that scores "occupied".
pub const OCCUPIED_CHANNEL: usize = 0;
/// Channel of the mask updater's logits that scores "empty".
pub const EMPTY_CHANNEL: usize = 1;

impl MonoMrnOutput {
    /// Occupancy probabilities `m_o` of mask updater output `i`.
    ///
    /// # Shapes
    /// returns `[batch, 1, X, Y, Z]` (model grid).
    pub fn occupancy_probability(&self, i: usize) -> Option<Tensor<5>> {
        let logits = self.mask_logits.get(i)?.clone();
        let p = burn::tensor::activation::softmax(logits, 1);
        Some(p.narrow(1, OCCUPIED_CHANNEL, 1))
    }

    /// The final prediction `yN` (the coarse `y0` when the MRN runs zero iterations).
    pub fn final_logits(&self) -> &Tensor<5> {
        self.logits.last().expect("forward always produces y0")
    }
}
