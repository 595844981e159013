//! Running a trained model on one user image: loading a checkpoint, fitting an image of any size and its
//! intrinsics to the model's input, reading depth and pose files, and one forward pass with stage timings.
//! `monomrn infer` and `monomrn demo` are thin layers over this module.
//!
//! # Fitting the image to the model ([`fit_image`])
//! The model runs at `dataset.image_size` (W, H). An input image of size (w, h) is brought there by one of:
//! 1. **as is** when `(w, h) == (W, H)`;
//! 2. **KITTI-style crop** when `W <= w <= W * (1 + KITTI_CROP_SLACK)` and the same for the height: the top-left
//!    W x H crop, intrinsics unchanged (SemanticKITTI's 1241x376 / 1226x370 frames against the 1220x370 crop,
//!    exactly what the dataset loader does, docs/data-formats.md §1b);
//! 3. otherwise the largest **centred crop** with the model's aspect ratio, resized (bilinear for RGB, nearest
//!    for depth, which must not blend across edges): the principal point moves by the crop offset, then every
//!    intrinsic is scaled by the resize factors ([`Intrinsics::scaled`]).
//!
//! The principal point must lie inside the input image (and inside the crop): a principal point outside the
//! image means the intrinsics were given for another image size, and is refused ([`InferError::PrincipalPoint`]).
//!
//! # Default camera placement ([`default_placement`])
//! Without a pose file the camera sits where the dataset preset puts it relative to the grid
//! ([`crate::model::geometry::standard_geometry`]): NYU, 1.18 m above the floor looking level along world +Y at
//! a 4.8 x 2.88 x 4.8 m room grid starting 0.5 m ahead and centred left-right; KITTI, at the velodyne origin
//! looking along +x over the 51.2 x 51.2 x 6.4 m grid. With a KITTI `calib.txt`, its `Tr` places the camera and
//! the grid is SemanticKITTI's, as in the dataset.

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::prelude::*;
use image::RgbImage;
use ssc_core::camera::{Arithmetic, ImageSize, Intrinsics};
use ssc_core::depth::{DepthError, DepthMap};
use ssc_core::grid::VoxelGrid;

use crate::config::{DatasetKind, DepthSource, MonoMrnConfig};
use crate::data::normalize_chw;
use crate::loss::GridOccupancy;
use crate::mask_report::{MaskReport, MaskTally, host_masks};
use crate::model::geometry::standard_geometry;
use crate::model::ms_gru::GruStepCost;
use crate::model::{
    BatchError, ForwardOptions, GeometryError, MonoMrn, SceneBatch, SceneGeometry, model_grid,
};
mod fit;
mod scene;
pub use fit::{ImageFit, apply_fit_depth, apply_fit_rgb, fit_image, median_depth_m};
pub use scene::{
    CameraModel, DepthAgreement, FREE_SPACE_MARGIN_VOXELS, PlacementSource, SCENE_FORMAT,
    SceneDescription, SensorView,
};

use crate::train::{Checkpoint, CheckpointError, CheckpointHeader, output_labels};

/// How much larger than the model's input an image may be and still be cropped top-left without resizing
/// (KITTI-style): 5% covers every SemanticKITTI camera (at most 1241/1220 = 1.7% wider, 376/370 = 1.6% taller).
pub const KITTI_CROP_SLACK: f64 = 0.05;

/// Errors of preparing and running one inference.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum InferError {
    /// The checkpoint file could not be read or verified.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The intrinsics are not usable numbers.
    #[error("intrinsics {intrinsics:?} for {}: {reason}", image.display())]
    BadIntrinsics {
        /// The image.
        image: PathBuf,
        /// The intrinsics given.
        intrinsics: Intrinsics,
        /// What is wrong.
        reason: &'static str,
    },
    /// The principal point lies outside the image (or the crop): intrinsics of another image size.
    #[error(
        "{}: principal point (cx, cy) = ({cx}, {cy}) lies outside the {}x{} {region}; the intrinsics are for another image size",
        image.display(), size[0], size[1]
    )]
    PrincipalPoint {
        /// The image.
        image: PathBuf,
        /// Principal point column.
        cx: f64,
        /// Principal point row.
        cy: f64,
        /// `[width, height]` of the region.
        size: [usize; 2],
        /// `image` or `crop`.
        region: &'static str,
    },
    /// The depth map and the image differ in size.
    #[error("depth map {} is {}x{}, the image is {}x{}", path.display(), actual[0], actual[1], expected[0], expected[1])]
    DepthSize {
        /// The depth file.
        path: PathBuf,
        /// The image's `[width, height]`.
        expected: [usize; 2],
        /// The depth map's `[width, height]`.
        actual: [usize; 2],
    },
    /// The model needs a depth map and none was given.
    #[error("the checkpoint's depth.source = {source_kind:?} needs a depth map (--depth)")]
    MissingDepth {
        /// The configured source.
        source_kind: DepthSource,
    },
    /// A depth file could not be read.
    #[error(transparent)]
    Depth(#[from] DepthError),
    /// The depth map's median is beyond what the model can see: almost always a wrong `--depth-format`.
    #[error(
        "depth map {}: median depth {median_m:.1} m exceeds the model's depth.max_depth_m = {max_m} m; wrong --depth-format?",
        path.display()
    )]
    ImplausibleDepth {
        /// The depth file.
        path: PathBuf,
        /// Median of the non-missing pixels, metres.
        median_m: f32,
        /// The config's `depth.max_depth_m`.
        max_m: f32,
    },
    /// The depth file's format cannot be told from its name.
    #[error("{}: cannot tell the depth format from the extension (expected .png or .npy); pass --depth-format", path.display())]
    DepthFormat {
        /// The depth file.
        path: PathBuf,
    },
    /// A pose file could not be read.
    #[error("pose file {}", path.display())]
    PoseIo {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A pose file is not a rigid 4x4 matrix.
    #[error("pose file {}: {reason}", path.display())]
    Pose {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The grid geometry could not be built.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// The model rejected the prepared batch (a bug of this module if it happens).
    #[error(transparent)]
    Batch(#[from] BatchError),
}

/// Where the camera is relative to the grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPlacement {
    /// World (= grid) from camera is its inverse; this maps world points into the camera frame.
    pub cam_from_world: [[f64; 4]; 4],
    /// The evaluation grid (the one the predicted labels live on).
    pub eval_grid: VoxelGrid,
    /// Where the pose comes from (recorded in `scene.json`).
    pub source: PlacementSource,
}

/// The evaluation grid of a model grid: `eval_upsample` times finer, same origin and axes.
pub fn eval_grid_of(model: &VoxelGrid, eval_upsample: usize) -> VoxelGrid {
    VoxelGrid {
        dims: model.dims.map(|d| d * eval_upsample),
        voxel_size_m: model.voxel_size_m / eval_upsample as f32,
        ..*model
    }
}

/// The dataset preset's camera placement (module docs).
///
/// # Errors
/// [`InferError::Geometry`] (never for the presets' poses).
pub fn default_placement(config: &MonoMrnConfig) -> Result<CameraPlacement, InferError> {
    let g = standard_geometry(config)?;
    let cam_from_world =
        ssc_core::camera::inverse_4x4(&g.world_from_cam).ok_or(GeometryError::SingularPose)?;
    Ok(CameraPlacement {
        cam_from_world,
        eval_grid: eval_grid_of(&g.grid, config.grid.eval_upsample),
        source: PlacementSource::Preset,
    })
}

/// Reads a 4x4 camera-to-world (grid) pose: 16 numbers, whitespace- or comma-separated, row-major (what
/// `numpy.savetxt` writes for a 4x4 array; NYU's `.bin` `cam_pose` convention). Returns `cam_from_world`.
///
/// # Errors
/// [`InferError::PoseIo`], or [`InferError::Pose`] for a wrong count, non-finite values, a last row other than
/// `0 0 0 1`, or a singular matrix.
pub fn read_pose(path: &Path) -> Result<[[f64; 4]; 4], InferError> {
    let text = ssc_core::files::read_text(path).map_err(|source| InferError::PoseIo {
        path: path.to_path_buf(),
        source,
    })?;
    let bad = |reason: String| InferError::Pose {
        path: path.to_path_buf(),
        reason,
    };
    let values = text
        .split(|c: char| c.is_whitespace() || c == ',')
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<f64>()
                .map_err(|_| bad(format!("{s:?} is not a number")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    if values.len() != 16 {
        return Err(bad(format!(
            "expected 16 numbers (a 4x4 matrix), found {}",
            values.len()
        )));
    }
    let mut m = [[0.0; 4]; 4];
    for (i, v) in values.iter().enumerate() {
        m[i / 4][i % 4] = *v;
    }
    ssc_core::camera::check_rigid(&m).map_err(|reason| bad(reason.into()))?;
    ssc_core::camera::inverse_4x4(&m).ok_or_else(|| bad("the matrix is singular".into()))
}

/// How a depth file is decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DepthFormat {
    /// From the extension: `.npy` is [`DepthFormat::Npy`]; `.png` is the checkpoint dataset's own encoding
    /// (NYU: [`DepthFormat::NyuPng`], KITTI: [`DepthFormat::KittiPng`]), the files its loader reads.
    Auto,
    /// SSCNet/NYU 16-bit PNG, bit-rotated millimetres.
    NyuPng,
    /// KITTI depth-benchmark 16-bit PNG, `depth_m * 256`.
    KittiPng,
    /// Plain 16-bit PNG of millimetres (most RGB-D cameras' raw output, e.g. Kinect/RealSense dumps).
    MillimetrePng,
    /// `(H, W)` float32 `.npy`, metres.
    Npy,
}

/// Reads a depth map in `format` (`kind` resolves [`DepthFormat::Auto`] for PNGs).
///
/// # Errors
/// [`InferError::DepthFormat`] for an unknown extension under `Auto`, else the reader's error naming the file.
pub fn read_depth(
    path: &Path,
    format: DepthFormat,
    kind: DatasetKind,
) -> Result<DepthMap, InferError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let format = match (format, ext.as_deref(), kind) {
        (DepthFormat::Auto, Some("npy"), _) => DepthFormat::Npy,
        (DepthFormat::Auto, Some("png"), DatasetKind::Nyu) => DepthFormat::NyuPng,
        (DepthFormat::Auto, Some("png"), DatasetKind::Kitti) => DepthFormat::KittiPng,
        (DepthFormat::Auto, _, _) => {
            return Err(InferError::DepthFormat {
                path: path.to_path_buf(),
            });
        }
        (f, _, _) => f,
    };
    Ok(match format {
        DepthFormat::NyuPng => DepthMap::read_nyu_png(path)?,
        DepthFormat::KittiPng => DepthMap::read_kitti_png(path)?,
        DepthFormat::MillimetrePng => {
            // A KITTI PNG holds depth * 256; rescale to depth * 1000 without re-decoding.
            let d = DepthMap::read_kitti_png(path)?;
            let k =
                ssc_core::depth::KITTI_DEPTH_UNITS_PER_M / ssc_core::depth::NYU_DEPTH_UNITS_PER_M;
            DepthMap {
                depth_m: d.depth_m.iter().map(|v| v * k).collect(),
                ..d
            }
        }
        DepthFormat::Npy | DepthFormat::Auto => DepthMap::read_npy(path)?,
    })
}

/// An inference-only checkpoint of `model`, built from `config` (its weights and config, an empty optimizer
/// record, `finished`): what shipping a model needs. `train --resume` cannot continue from it.
///
/// # Errors
/// [`CheckpointError::Record`] if Burn cannot encode the record.
pub fn inference_checkpoint(
    model: &MonoMrn,
    config: &MonoMrnConfig,
) -> Result<Checkpoint, InferError> {
    let record = model.clone().into_record();
    let bytes = record
        .into_bytes()
        .map_err(|e| CheckpointError::record(Path::new("<memory>"), "model", e))?;
    let header = CheckpointHeader {
        config_toml: config.to_toml_string(),
        finished: true,
        ..CheckpointHeader::default()
    };
    Ok(Checkpoint {
        header,
        model: bytes.to_vec(),
        optimizer: Vec::new(),
    })
}

/// One sample ready for the network, plus what the exporter needs.
#[derive(Debug, Clone)]
pub struct PreparedInput {
    /// Normalised planar image `[3 * H * W]` at the model size.
    pub image_chw: Vec<f32>,
    /// The model-size RGB image (drawn beside the renders).
    pub image_rgb: RgbImage,
    /// Depth `[H * W]` metres at the model size, if given.
    pub depth_m: Option<Vec<f32>>,
    /// The sample's geometry on the model grid.
    pub geometry: SceneGeometry,
    /// Camera placement (the labels live on `placement.eval_grid`).
    pub placement: CameraPlacement,
    /// How the image was fitted.
    pub fit: ImageFit,
}

/// Fits the image (and depth) to the model and builds the geometry (vox2pix with the dataset's arithmetic).
///
/// # Errors
/// [`fit_image`]'s errors, [`InferError::DepthSize`], [`InferError::MissingDepth`], [`InferError::Geometry`]
/// (the placement's grid does not fit the config).
pub fn prepare_input(
    config: &MonoMrnConfig,
    image_path: &Path,
    image: &RgbImage,
    depth: Option<(&Path, &DepthMap)>,
    intrinsics: Intrinsics,
    placement: CameraPlacement,
) -> Result<PreparedInput, InferError> {
    let size = [image.width() as usize, image.height() as usize];
    let fit = fit_image(image_path, size, intrinsics, config.dataset.image_size)?;
    if let Some((path, d)) = depth
        && [d.width, d.height] != size
    {
        return Err(InferError::DepthSize {
            path: path.to_path_buf(),
            expected: size,
            actual: [d.width, d.height],
        });
    }
    if let Some((path, d)) = depth
        && let Some(median_m) = median_depth_m(d)
        && median_m > config.depth.max_depth_m
    {
        return Err(InferError::ImplausibleDepth {
            path: path.to_path_buf(),
            median_m,
            max_m: config.depth.max_depth_m,
        });
    }
    if depth.is_none() && config.depth.source.needs_file() {
        return Err(InferError::MissingDepth {
            source_kind: config.depth.source,
        });
    }
    let image_rgb = apply_fit_rgb(image, &fit);
    let rgb: Vec<f32> = image_rgb
        .as_raw()
        .iter()
        .map(|&v| f32::from(v) / 255.0)
        .collect();
    let grid = model_grid(config, &placement.eval_grid)?;
    let arithmetic = match config.dataset.kind {
        DatasetKind::Nyu => Arithmetic::F32,
        DatasetKind::Kitti => Arithmetic::F64,
    };
    let [mw, mh] = fit.model_size;
    let geometry = SceneGeometry::new(
        &placement.cam_from_world,
        &fit.intrinsics,
        &grid,
        ImageSize {
            width: mw,
            height: mh,
        },
        arithmetic,
    )?;
    Ok(PreparedInput {
        image_chw: normalize_chw(&rgb),
        image_rgb,
        depth_m: depth.map(|(_, d)| apply_fit_depth(d, &fit)),
        geometry,
        placement,
        fit,
    })
}

/// Wall times of one inference, seconds. Flex executes eagerly, so a stage's time is its compute time.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StageTimings {
    /// Host data to device tensors.
    pub upload_s: f64,
    /// The whole forward pass.
    pub forward_s: f64,
    /// Encoder, projections, coarse 3D network and every head / mask update (the forward pass less the MS-GRU
    /// iterations; the model times only the GRU steps separately).
    pub coarse_and_heads_s: f64,
    /// Each MS-GRU iteration (the MRN's output steps y1..yN).
    pub mrn_steps_s: Vec<f64>,
    /// Arg-max of the coarse and final logits to labels (and `depth.carve_margin_m`'s carving).
    pub argmax_s: f64,
}

/// The labels of one inference.
#[derive(Debug, Clone)]
pub struct Prediction {
    /// Final labels `yN` on the evaluation grid (storage order).
    pub final_labels: Vec<u8>,
    /// Coarse labels `y0` on the evaluation grid.
    pub coarse_labels: Vec<u8>,
    /// Voxels of `yN` that `depth.carve_margin_m` emptied because the model's depth sees through them.
    pub carved_by_depth: usize,
    /// The masks `m0..mN` on the model grid (storage order).
    pub masks: Vec<Vec<bool>>,
    /// What each MS-GRU step ran (active voxels, MACs).
    pub gru_steps: Vec<GruStepCost>,
    /// Stage timings.
    pub timings: StageTimings,
    /// The model's predicted depth (a depth head or stage) against the given depth map, on every pixel
    /// ([`ssc_core::depth_metrics`]; a user's photo has no NYU border to crop); `None` when the model reads the
    /// map as its input or none was given.
    pub depth: Option<ssc_core::depth_metrics::DepthMetrics>,
    /// The depth the model predicted and its projections used, metres, row-major at the model's input size
    /// (`[height, width]` of `PreparedInput::fit`, the camera the network saw); `None` when the model reads a
    /// depth map instead. The intermediate a user checks first when a scene looks wrong.
    pub predicted_depth_m: Option<Vec<f32>>,
}

impl Prediction {
    /// The masks' statistics, against the ground-truth occupancy when known ([`crate::mask_report`]).
    pub fn mask_report(&self, truth: Option<&GridOccupancy>) -> MaskReport {
        let mut stats = MaskTally::new();
        stats.add_host(1, &self.masks, &self.gru_steps, truth);
        stats.report()
    }
}

/// Runs the model once on a prepared input.
///
/// # Errors
/// [`InferError::Batch`] if the batch does not fit the model (prepare it with [`prepare_input`] from the same
/// config).
pub fn run_inference(
    model: &MonoMrn,
    input: &PreparedInput,
    device: &Device,
) -> Result<Prediction, InferError> {
    let t0 = Instant::now();
    let [w, h] = input.fit.model_size;
    let batch = SceneBatch {
        image: Tensor::from_data(
            TensorData::new(input.image_chw.clone(), [1, 3, h, w]),
            device,
        ),
        depth_m: input
            .depth_m
            .as_ref()
            .map(|d| Tensor::from_data(TensorData::new(d.clone(), [1, h, w]), device)),
        geometry: vec![input.geometry.clone()],
    };
    model.check_batch(&batch)?;
    let upload_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let out = model.forward(&batch, ForwardOptions::model_grid());
    let stats = out.gru_steps.clone();
    let forward_s = t1.elapsed().as_secs_f64();
    let t2 = Instant::now();
    let labels = output_labels(&out, &batch.geometry, model.config());
    let argmax_s = t2.elapsed().as_secs_f64();
    let predicted_depth_m = out.depth_source.predicted().then(|| {
        out.depth_m
            .clone()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .expect("converted to f32")
    });
    let depth = match (&input.depth_m, &predicted_depth_m) {
        (Some(given), Some(pred)) => {
            let region = ssc_core::depth_metrics::DepthRegion {
                eigen_crop: false,
                ..crate::train::depth_region(model.config())
            };
            ssc_core::depth_metrics::DepthEval::new(region)
                .add(pred, given, w, h)
                .expect("the map was fitted to the model's input")
        }
        _ => None,
    };
    let mrn_steps_s: Vec<f64> = stats.iter().map(|s| s.elapsed.as_secs_f64()).collect();
    let coarse_and_heads_s = (forward_s - mrn_steps_s.iter().sum::<f64>()).max(0.0);
    Ok(Prediction {
        final_labels: labels.r#final,
        coarse_labels: labels.coarse,
        carved_by_depth: labels.carved,
        masks: host_masks(&out.masks),
        gru_steps: stats,
        timings: StageTimings {
            upload_s,
            forward_s,
            coarse_and_heads_s,
            mrn_steps_s,
            argmax_s,
        },
        depth,
        predicted_depth_m,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_files_are_checked() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("pose.txt");
        std::fs::write(&p, "1 0 0 0\n0 1 0 0\n0 0 1 2\n0 0 0 1\n").unwrap();
        let m = read_pose(&p).unwrap();
        assert_eq!(m[2][3], -2.0); // cam_from_world inverts the translation
        std::fs::write(&p, "1 0 0 0\n0 1 0 0\n0 0 1 2\n").unwrap();
        assert!(
            read_pose(&p)
                .unwrap_err()
                .to_string()
                .contains("expected 16 numbers")
        );
        // Singular, scaled and mirrored matrices are no camera pose.
        for (m, says) in [
            ("1,0,0,0, 0,1,0,0, 0,0,0,0, 0,0,0,1", "orthonormal"),
            ("2,0,0,0, 0,2,0,0, 0,0,2,0, 0,0,0,1", "orthonormal"),
            ("-1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1", "mirrors"),
            ("1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,1,1", "last row"),
        ] {
            std::fs::write(&p, m).unwrap();
            let e = read_pose(&p).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("pose.txt"), "{m}: {e}");
        }
    }

    /// The NYU default placement's eval grid is the 60x36x60 target at 0.08 m for the tiny config's 30x18x30.
    #[test]
    fn default_placement_eval_grid() {
        let c = MonoMrnConfig::synth_tiny();
        let pl = default_placement(&c).unwrap();
        assert_eq!(pl.eval_grid.dims, [60, 36, 60]);
        assert!((pl.eval_grid.voxel_size_m - 0.08).abs() < 1e-7);
        assert_eq!(model_grid(&c, &pl.eval_grid).unwrap().dims, [30, 18, 30]);
    }
}
