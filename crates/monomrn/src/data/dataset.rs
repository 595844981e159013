//! [`SscDataset`]: one split of an NYUv2 or SemanticKITTI dataset folder, loading a sample's image, depth,
//! target and camera geometry on demand.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use ssc_core::camera::{Arithmetic, ImageSize, Intrinsics};
use ssc_core::depth::DepthMap;
use ssc_core::grid::VoxelGrid;
use ssc_core::{downsample, kitti, nyu};

use super::augment::{color_jitter, flip_horizontally, normalize_chw};
use crate::config::{DatasetKind, DepthSource, MonoMrnConfig};
use crate::infer::{apply_fit_depth, apply_fit_rgb, fit_image};
use crate::model::SceneGeometry;
use crate::model::geometry::{GeometryError, model_grid};

/// Errors of opening a dataset or loading a sample; each names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// An NYU file could not be read.
    #[error(transparent)]
    Nyu(#[from] nyu::NyuError),
    /// A SemanticKITTI file could not be read.
    #[error(transparent)]
    Kitti(#[from] kitti::KittiError),
    /// A depth map could not be read.
    #[error(transparent)]
    Depth(#[from] ssc_core::depth::DepthError),
    /// An image could not be decoded.
    #[error("reading image {path}")]
    Image {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
    /// The image is smaller than the crop or has the wrong size.
    #[error("image {path} is {actual:?} pixels, expected at least {expected:?}")]
    ImageSize {
        /// The image file.
        path: PathBuf,
        /// `[width, height]` needed.
        expected: [usize; 2],
        /// `[width, height]` found.
        actual: [usize; 2],
    },
    /// The image does not have the aspect ratio of the camera it comes with.
    #[error(
        "image {path} is {}x{}, not the aspect ratio of the {}x{} image its camera describes",
        actual[0],
        actual[1],
        camera[0],
        camera[1]
    )]
    ImageShape {
        /// The image file.
        path: PathBuf,
        /// `[width, height]` found.
        actual: [usize; 2],
        /// `[width, height]` the intrinsics refer to.
        camera: [usize; 2],
    },
    /// The depth map and its image differ in size (a resize would misplace every depth).
    #[error("depth map {path} is {}x{}, the image is {}x{}", depth[0], depth[1], image[0], image[1])]
    DepthSize {
        /// The depth file.
        path: PathBuf,
        /// `[width, height]` of the depth map.
        depth: [usize; 2],
        /// `[width, height]` of the image.
        image: [usize; 2],
    },
    /// The depth source needs a depth map that is not there.
    #[error("depth map {path} is missing (depth.source = {source_kind:?} needs one)")]
    MissingDepth {
        /// Where the depth map was expected.
        path: PathBuf,
        /// The configured source.
        source_kind: DepthSource,
    },
    /// The camera geometry could not be built.
    #[error("camera geometry of {path}")]
    Geometry {
        /// The scene's label file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: GeometryError,
    },
    /// The dataset's target grid cannot be brought to the config's evaluation grid.
    #[error(
        "{path}: target grid {dataset:?} is not an integer multiple of the config's evaluation grid {config:?}"
    )]
    GridMismatch {
        /// The scene's label file.
        path: PathBuf,
        /// Target dims of the dataset.
        dataset: [usize; 3],
        /// `grid.dims * grid.eval_upsample` of the config.
        config: [usize; 3],
    },
    /// Downsampling the target failed.
    #[error("downsampling the target of {path}")]
    Downsample {
        /// The scene's label file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: downsample::DownsampleError,
    },
    /// A scene of the split has a file missing, or one that is no readable regular file ([`BadScenes::Refuse`]).
    #[error("{first} ({})", skip_hint(*others))]
    BadScene {
        /// The first such scene of the split, in name order.
        first: BadScene,
        /// How many more there are.
        others: usize,
    },
    /// The split holds no sample.
    #[error("no {split:?} samples under {root}")]
    Empty {
        /// Dataset root.
        root: PathBuf,
        /// The split.
        split: Split,
    },
    /// The config's dataset kind does not match the folder layout.
    #[error("{root} has no {expected} (the config's dataset.kind is {kind:?})")]
    Layout {
        /// Dataset root.
        root: PathBuf,
        /// The folder that should exist.
        expected: &'static str,
        /// Configured kind.
        kind: DatasetKind,
    },
    /// The image and its camera cannot be fitted to the model input (a principal point outside the image).
    #[error("fitting {path} to the model input")]
    Fit {
        /// The image file.
        path: PathBuf,
        /// What failed.
        #[source]
        source: Box<crate::infer::InferError>,
    },
    /// The dataset's [`ImageTransform`] failed.
    #[error("transforming the image of sample {sample}")]
    Transform {
        /// The sample's name.
        sample: String,
        /// The transform's error.
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

/// The function type of an [`ImageTransform`]: `(sample index, decoded RGB) -> RGB`.
pub type ImageTransformFn = dyn Fn(usize, image::RgbImage) -> Result<image::RgbImage, Box<dyn std::error::Error + Send + Sync>>
    + Send
    + Sync;

/// A transform of every sample's decoded RGB image, applied after decoding (and the KITTI crop) and before
/// resizing, augmentation and normalisation, given the sample index so it can derive per-sample randomness.
/// Robustness evaluation corrupts the images through it, so corrupted and clean scores come from the one
/// evaluation loop.
#[derive(Clone)]
pub struct ImageTransform(pub Arc<ImageTransformFn>);

impl std::fmt::Debug for ImageTransform {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("ImageTransform(..)")
    }
}

/// Which part of the dataset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    /// Training scenes (NYU `NYUtrain`; KITTI sequences 00-07, 09, 10).
    Train,
    /// Validation (NYU: `NYUtest`, since MonoScene validates on the test scenes; KITTI: sequence 08).
    Val,
    /// Test (NYU `NYUtest`; KITTI: sequence 08 too, as the official test sequences 11-21 have no labels).
    Test,
    /// What a benchmark's server scores, labels withheld: KITTI sequences 11-21, every frame with an image
    /// (its samples' labels are all 255); NYU has no hidden split, so `NYUtest`.
    Benchmark,
}

/// What opening a split does with a scene whose files are incomplete or unreadable ([`BadScene`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum BadScenes {
    /// The split is refused, naming the first such scene ([`DataError::BadScene`]): figures computed on part
    /// of a split are never reported as if on all of it.
    #[default]
    Refuse,
    /// Such scenes are left out, and listed by [`SscDataset::skipped`] so that what is computed on the rest
    /// can say so (`--skip-bad`).
    Skip,
}

/// A scene of a split that cannot be loaded whole: a file it must have is missing, or one of its files is
/// there but is no readable regular file (a FIFO, a device, a folder, a link to one, or unreadable).
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BadScene {
    /// The scene (`NYU0005_0000`, `08/000010`).
    pub scene: String,
    /// Its first file with a problem, as displayed (a path that is not UTF-8 has no JSON string).
    pub file: String,
    /// What is wrong with the file (`missing (NYU0005_0000_color.jpg is there)`, `a FIFO, not a regular file`).
    pub problem: String,
}

impl std::fmt::Display for BadScene {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.file, self.problem)
    }
}

/// Adds the scenes of `more` that `scenes` does not hold yet: what several splits left out, each scene once.
pub fn add_skipped(scenes: &mut Vec<BadScene>, more: &[BadScene]) {
    for scene in more {
        if !scenes.contains(scene) {
            scenes.push(scene.clone());
        }
    }
}

fn skip_hint(others: usize) -> String {
    match others {
        0 => "--skip-bad leaves the scene out".to_string(),
        1 => "and 1 other scene; --skip-bad leaves them out".to_string(),
        n => format!("and {n} other scenes; --skip-bad leaves them out"),
    }
}

/// The first problem among a scene's `files` (each with whether the scene must have it): a file it must have
/// that is missing, or any file that is there and is no readable regular file. Every command that reads a
/// split decides through this one test, when the split is opened and before any sample is loaded.
fn scene_problem(scene: &str, files: &[(PathBuf, bool)]) -> Option<BadScene> {
    use ssc_core::files::{FileProblem, file_problem};
    files.iter().find_map(|(file, required)| {
        let problem = match file_problem(file)? {
            FileProblem::Missing if !required => return None,
            FileProblem::Missing => {
                // The scene was listed by another of its files: say which.
                let there = files
                    .iter()
                    .find(|(f, _)| f != file && f.symlink_metadata().is_ok())
                    .and_then(|(f, _)| f.file_name());
                match there {
                    Some(name) => format!("missing ({} is there)", name.to_string_lossy()),
                    None => "missing".to_string(),
                }
            }
            other => other.to_string(),
        };
        Some(BadScene {
            scene: scene.to_string(),
            file: file.display().to_string(),
            problem,
        })
    })
}

/// SemanticKITTI's split by sequence (MonoScene `KittiDataset`).
const KITTI_TRAIN_SEQUENCES: [&str; 10] =
    ["00", "01", "02", "03", "04", "05", "06", "07", "09", "10"];
/// Folder of a sequence holding dense depth PNGs (KITTI depth-benchmark encoding), as `monomrn synth` writes.
const KITTI_DEPTH_DIR: &str = "image_2_depth";
/// The labelled validation sequence.
const KITTI_VAL_SEQUENCES: [&str; 1] = ["08"];
/// SemanticKITTI's test sequences, whose voxel labels only the benchmark server holds.
const KITTI_BENCHMARK_SEQUENCES: [&str; 11] = [
    "11", "12", "13", "14", "15", "16", "17", "18", "19", "20", "21",
];

#[derive(Debug, Clone)]
enum Item {
    Nyu(nyu::NyuScene),
    Kitti {
        sequence_dir: PathBuf,
        frame: String,
    },
}

impl Item {
    /// The sample's name (NYU `NYU0001_0000`, KITTI `08/000000`).
    fn name(&self) -> String {
        match self {
            Item::Nyu(scene) => scene.name.clone(),
            Item::Kitti {
                sequence_dir,
                frame,
            } => kitti_name(sequence_dir, frame),
        }
    }

    /// The files the sample is loaded from, each with whether it must be there. NYU: the `.bin` and the
    /// colour image, and the depth map and camera file when there ([`nyu::NyuScene::files`]). KITTI: the
    /// `.bin` the frame is listed by, the `.label`, the image and `calib.txt`, and the `.invalid` mask and
    /// depth map when there; a benchmark frame needs its image and `calib.txt` only.
    fn files(&self, split: Split) -> Vec<(PathBuf, bool)> {
        match self {
            Item::Nyu(scene) => scene
                .files()
                .iter()
                .map(|&(path, required)| (path.to_path_buf(), required))
                .collect(),
            Item::Kitti {
                sequence_dir,
                frame,
            } => {
                let p = KittiPaths::of(sequence_dir, frame);
                let labelled = split != Split::Benchmark;
                let mut files = Vec::with_capacity(6);
                if labelled {
                    files.push((p.bin, true));
                }
                files.extend([
                    (p.label, labelled),
                    (p.image, true),
                    (p.calib, true),
                    (p.invalid, false),
                    (p.depth, false),
                ]);
                files
            }
        }
    }
}

/// Where the files of a KITTI frame are.
struct KittiPaths {
    bin: PathBuf,
    label: PathBuf,
    invalid: PathBuf,
    image: PathBuf,
    depth: PathBuf,
    calib: PathBuf,
}

impl KittiPaths {
    fn of(sequence_dir: &Path, frame: &str) -> Self {
        let voxels = sequence_dir.join("voxels");
        Self {
            bin: voxels.join(format!("{frame}.bin")),
            label: voxels.join(format!("{frame}.label")),
            invalid: voxels.join(format!("{frame}.invalid")),
            image: sequence_dir.join("image_2").join(format!("{frame}.png")),
            depth: sequence_dir
                .join(KITTI_DEPTH_DIR)
                .join(format!("{frame}.png")),
            calib: sequence_dir.join("calib.txt"),
        }
    }
}

/// One loaded, augmented, normalised sample.
#[derive(Debug, Clone)]
pub struct Sample {
    /// Scene or frame name.
    pub name: String,
    /// Image `[3, H, W]` (CHW), ImageNet-normalised, at the config's image size.
    pub image_chw: Vec<f32>,
    /// Depth `[H * W]` in metres (0 = missing), mirrored with the image; `None` if the dataset has none.
    pub depth_m: Option<Vec<f32>>,
    /// Target labels on the evaluation grid (C order), class ids or 255. Never flipped (docs/data-formats.md §1a).
    pub labels: Vec<u8>,
    /// Camera geometry on the model grid (with the flip applied to the pixel lookup).
    pub geometry: SceneGeometry,
    /// The camera and grid the sample was seen with, before resizing (what `scene.json` records).
    pub camera: SampleCamera,
    /// Camera geometry on the evaluation grid, never flipped: what the frustum masks are built from
    /// (MonoScene builds them from the 1:1 target before the flip, docs/data-formats.md §1a). Only for augmented
    /// (training) samples when `train.frustum_loss` is on.
    pub frustum_geometry: Option<SceneGeometry>,
}

/// Where a sample's camera and grid are: the image file's size and intrinsics, those of the resized model
/// input, the pose and the evaluation grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleCamera {
    /// `[width, height]` of the image as read (KITTI: after the top-left crop).
    pub image_size: [usize; 2],
    /// Its intrinsics.
    pub image_intrinsics: Intrinsics,
    /// Intrinsics of the model-size image.
    pub model_intrinsics: Intrinsics,
    /// World (grid) to camera.
    pub cam_from_world: [[f64; 4]; 4],
    /// The grid the labels live on.
    pub eval_grid: VoxelGrid,
}

/// One split of a dataset folder, configured for one model config.
#[derive(Debug, Clone)]
pub struct SscDataset {
    root: PathBuf,
    items: Vec<Item>,
    config: MonoMrnConfig,
    split: Split,
    image_transform: Option<ImageTransform>,
    skipped: Vec<BadScene>,
    /// Whether samples carry their voxel labels ([`Self::without_labels`]).
    labels: bool,
}

impl SscDataset {
    /// Lists the samples of `split` under `root` (NYU: `NYUtrain/`, `NYUtest/`; KITTI:
    /// `dataset/sequences/XX/voxels/`), sorted, refusing a scene whose files are incomplete or unreadable
    /// ([`BadScenes::Refuse`]).
    ///
    /// # Errors
    /// As [`Self::open_with`].
    pub fn open(root: &Path, config: &MonoMrnConfig, split: Split) -> Result<Self, DataError> {
        Self::open_with(root, config, split, BadScenes::Refuse)
    }

    /// [`Self::open`], with `bad` saying what to do with a scene that has some of its files but not all it
    /// must have, or a file that is no readable regular file. Every scene of the split is checked, before any
    /// is loaded; what is wrong with a file's content is found when the sample is loaded.
    ///
    /// # Errors
    /// [`DataError::Layout`] if the folder does not fit `config.dataset.kind`, [`DataError::BadScene`] for
    /// such a scene with [`BadScenes::Refuse`], [`DataError::Empty`] for a split without (other) samples, or
    /// the reader's I/O error.
    pub fn open_with(
        root: &Path,
        config: &MonoMrnConfig,
        split: Split,
        bad: BadScenes,
    ) -> Result<Self, DataError> {
        let listed = Self::list(root, config, split)?;
        let mut items = Vec::with_capacity(listed.len());
        let mut skipped = Vec::new();
        for item in listed {
            match scene_problem(&item.name(), &item.files(split)) {
                Some(problem) => skipped.push(problem),
                None => items.push(item),
            }
        }
        if bad == BadScenes::Refuse
            && let Some(first) = skipped.first()
        {
            return Err(DataError::BadScene {
                first: first.clone(),
                others: skipped.len() - 1,
            });
        }
        if items.is_empty() {
            return Err(DataError::Empty {
                root: root.to_path_buf(),
                split,
            });
        }
        Ok(Self {
            root: root.to_path_buf(),
            items,
            config: config.clone(),
            split,
            image_transform: None,
            skipped,
            labels: true,
        })
    }

    /// Every scene of the split with a file there, whole or not.
    fn list(root: &Path, config: &MonoMrnConfig, split: Split) -> Result<Vec<Item>, DataError> {
        let kind = config.dataset.kind;
        let items = match kind {
            DatasetKind::Nyu => {
                let nyu_split = match split {
                    Split::Train => nyu::NyuSplit::Train,
                    Split::Val | Split::Test | Split::Benchmark => nyu::NyuSplit::Test,
                };
                if !root.join(nyu_split.dir_name()).is_dir() {
                    let expected = nyu_split.dir_name();
                    return Err(DataError::Layout {
                        root: root.to_path_buf(),
                        expected,
                        kind,
                    });
                }
                nyu::list_scenes(root, nyu_split)?
                    .into_iter()
                    .map(Item::Nyu)
                    .collect()
            }
            DatasetKind::Kitti => {
                let sequences = root.join("dataset").join("sequences");
                if !sequences.is_dir() {
                    let expected = "dataset/sequences";
                    return Err(DataError::Layout {
                        root: root.to_path_buf(),
                        expected,
                        kind,
                    });
                }
                let names: &[&str] = match split {
                    Split::Train => &KITTI_TRAIN_SEQUENCES,
                    Split::Val | Split::Test => &KITTI_VAL_SEQUENCES,
                    Split::Benchmark => &KITTI_BENCHMARK_SEQUENCES,
                };
                let mut items = Vec::new();
                // The benchmark's sequences have images but no voxel labels to list frames by.
                let (listed, frames): (&str, fn(&Path) -> Result<_, _>) = match split {
                    Split::Benchmark => ("image_2", kitti::image_frames),
                    _ => ("voxels", kitti::frames),
                };
                for seq in names {
                    let sequence_dir = sequences.join(seq);
                    if !sequence_dir.join(listed).is_dir() {
                        continue;
                    }
                    for frame in frames(&sequence_dir)? {
                        items.push(Item::Kitti {
                            sequence_dir: sequence_dir.clone(),
                            frame,
                        });
                    }
                }
                items
            }
        };
        Ok(items)
    }

    /// [`Self::open_with`] for a split a dataset may lack (the validation split of a training run, a study's
    /// other splits): `None` when the split is absent or has no samples, so that its user reports that as it
    /// always has.
    ///
    /// # Errors
    /// As [`Self::open_with`], less [`DataError::Empty`] and [`DataError::Layout`].
    pub fn open_if_present(
        root: &Path,
        config: &MonoMrnConfig,
        split: Split,
        bad: BadScenes,
    ) -> Result<Option<Self>, DataError> {
        match Self::open_with(root, config, split, bad) {
            Ok(dataset) => Ok(Some(dataset)),
            Err(DataError::Empty { .. } | DataError::Layout { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// The scenes left out by [`BadScenes::Skip`], in name order (empty when every scene was whole).
    pub fn skipped(&self) -> &[BadScene] {
        &self.skipped
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Whether the split is empty (never true for an opened dataset).
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// The split.
    pub fn split(&self) -> Split {
        self.split
    }

    /// The dataset root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Applies `transform` to every image this dataset loads from now on (see [`ImageTransform`]).
    pub fn with_image_transform(mut self, transform: ImageTransform) -> Self {
        self.image_transform = Some(transform);
        self
    }

    /// The samples without their voxel labels: every voxel of [`Sample::labels`] is 255 (unknown), for the
    /// depth stage, which reads only the image, the camera and the depth map. Decoding and pooling a NYU
    /// target was a sixth of the CPU time of a depth-stage training step.
    pub fn without_labels(mut self) -> Self {
        self.labels = false;
        self
    }

    /// The name of sample `index` (NYU `NYU0001_0000`, KITTI `08/000000`), known without loading it.
    ///
    /// # Panics
    /// If `index >= self.len()`.
    pub fn sample_name(&self, index: usize) -> String {
        self.items[index].name()
    }

    /// Keeps only the first `n` samples (quick runs and tests).
    pub fn truncate(&mut self, n: usize) {
        self.items.truncate(n.max(1));
    }

    /// Drops the first `n` samples: what is left of the training split after a run that trained on its first
    /// `n` is a held-out split that shares no scene with training or test.
    pub fn skip(&mut self, n: usize) {
        self.items.drain(..n.min(self.items.len()));
    }

    /// Loads sample `index`; with `augment`, applies MonoScene's training augmentation drawn from that stream:
    /// colour jitter, then a horizontal flip with probability 0.5 (image, depth and pixel lookup only).
    ///
    /// # Errors
    /// Any reader error, naming the file.
    ///
    /// # Panics
    /// If `index >= self.len()`.
    pub fn load(
        &self,
        index: usize,
        augment: Option<&mut ChaCha8Rng>,
    ) -> Result<Sample, DataError> {
        let mut raw = match &self.items[index] {
            Item::Nyu(scene) => self.load_nyu(scene)?,
            Item::Kitti {
                sequence_dir,
                frame,
            } => self.load_kitti(sequence_dir, frame)?,
        };
        if let Some(transform) = &self.image_transform {
            raw.rgb = (transform.0)(index, raw.rgb).map_err(|source| DataError::Transform {
                sample: raw.name.clone(),
                source,
            })?;
        }
        self.finish(raw, augment)
    }

    fn load_nyu(&self, scene: &nyu::NyuScene) -> Result<RawSample, DataError> {
        let vol = nyu::read_bin(&scene.bin_path)?;
        let target = if self.labels {
            nyu::targets(&vol)?.0
        } else {
            Vec::new()
        };
        let cam_from_world = vol.cam_from_world().ok_or_else(|| DataError::Geometry {
            path: scene.bin_path.clone(),
            source: GeometryError::SingularPose,
        })?;
        let camera = nyu::scene_camera(scene)?;
        let rgb = read_rgb(&scene.color_path, None)?;
        let depth = if scene.depth_path.is_file() {
            Some(DepthMap::read_nyu_png(&scene.depth_path)?)
        } else {
            None
        };
        Ok(RawSample {
            name: scene.name.clone(),
            label_path: scene.bin_path.clone(),
            image_path: scene.color_path.clone(),
            depth_path: scene.depth_path.clone(),
            rgb,
            depth,
            target,
            eval_grid: VoxelGrid::nyu_target(vol.vox_origin_m),
            intrinsics: camera.intrinsics,
            intrinsics_size: camera.image_size,
            cam_from_world: cam_from_world.map(|r| r.map(f64::from)),
            arithmetic: Arithmetic::F32,
        })
    }

    fn load_kitti(&self, sequence_dir: &Path, frame: &str) -> Result<RawSample, DataError> {
        let KittiPaths {
            label: label_path,
            image: image_path,
            depth: depth_path,
            calib,
            ..
        } = KittiPaths::of(sequence_dir, frame);
        let target = if !self.labels {
            Vec::new()
        } else if self.split == Split::Benchmark && !label_path.exists() {
            vec![255; ssc_core::kitti::KITTI_VOXELS]
        } else {
            kitti::read_target(&label_path)?
        };
        let calib = kitti::Calib::read(&calib)?;
        let rgb = read_rgb(
            &image_path,
            Some([kitti::KITTI_CROP.0, kitti::KITTI_CROP.1]),
        )?;
        let crop = [rgb.width() as usize, rgb.height() as usize];
        let depth = if depth_path.is_file() {
            let d = DepthMap::read_kitti_png(&depth_path)?;
            Some(crop_depth(&d, crop, &depth_path)?)
        } else {
            None
        };
        Ok(RawSample {
            name: kitti_name(sequence_dir, frame),
            label_path,
            image_path,
            depth_path,
            rgb,
            depth,
            target,
            eval_grid: VoxelGrid::semantic_kitti(),
            intrinsics: calib.intrinsics(),
            intrinsics_size: crop,
            cam_from_world: calib.tr,
            arithmetic: Arithmetic::F64,
        })
    }

    /// Fits the image to the config's image size as `infer` does ([`fit_image`]: as is, KITTI-style crop, or
    /// the centred crop with the model's aspect ratio, resized; depth and intrinsics alike), brings the target
    /// to the evaluation grid, builds the geometry and applies the augmentation.
    fn finish(
        &self,
        raw: RawSample,
        augment: Option<&mut ChaCha8Rng>,
    ) -> Result<Sample, DataError> {
        let [w, h] = self.config.dataset.image_size;
        let (src_w, src_h) = (raw.rgb.width() as usize, raw.rgb.height() as usize);
        check_image_and_depth(&raw, [src_w, src_h])?;
        let [kw, kh] = raw.intrinsics_size;
        let image_intrinsics = raw
            .intrinsics
            .scaled(src_w as f64 / kw as f64, src_h as f64 / kh as f64);
        let fit = fit_image(&raw.image_path, [src_w, src_h], image_intrinsics, [w, h]).map_err(
            |source| DataError::Fit {
                path: raw.image_path.clone(),
                source: Box::new(source),
            },
        )?;
        // An image resized whole (a dataset written at another scale): its camera scaled once, from the
        // file's, not twice through the image size, so the geometry is the same bits at every scale.
        let intrinsics = if fit.crop_origin == [0, 0] && fit.crop_size == [src_w, src_h] {
            raw.intrinsics
                .scaled(w as f64 / kw as f64, h as f64 / kh as f64)
        } else {
            fit.intrinsics
        };
        let rgb_img = apply_fit_rgb(&raw.rgb, &fit);
        let mut rgb: Vec<f32> = rgb_img
            .into_raw()
            .into_iter()
            .map(|v| f32::from(v) / 255.0)
            .collect();
        let mut depth = raw.depth.map(|d| apply_fit_depth(&d, &fit));
        if depth.is_none() && self.config.depth.source.needs_file() {
            return Err(DataError::MissingDepth {
                path: raw.depth_path,
                source_kind: self.config.depth.source,
            });
        }

        let (labels, eval_grid) = self.to_eval_grid(raw.target, raw.eval_grid, &raw.label_path)?;
        let geo_err = |source| DataError::Geometry {
            path: raw.label_path.clone(),
            source,
        };
        let grid = model_grid(&self.config, &eval_grid).map_err(geo_err)?;
        let vox2pix = |grid: &VoxelGrid| {
            let size = ImageSize {
                width: w,
                height: h,
            };
            SceneGeometry::new(&raw.cam_from_world, &intrinsics, grid, size, raw.arithmetic)
                .map_err(geo_err)
        };
        let mut geometry = vox2pix(&grid)?;
        let frustum_geometry = if augment.is_some() && self.config.train.frustum_loss {
            Some(if eval_grid == grid {
                geometry.clone()
            } else {
                vox2pix(&eval_grid)?
            })
        } else {
            None
        };

        if let Some(rng) = augment {
            color_jitter(&mut rgb, rng);
            if rng.random_bool(0.5) {
                flip_horizontally(&mut rgb, w, 3);
                if let Some(d) = depth.as_mut() {
                    flip_horizontally(d, w, 1);
                }
                geometry = geometry.flipped_horizontally();
            }
        }
        let camera = SampleCamera {
            image_size: [src_w, src_h],
            image_intrinsics,
            model_intrinsics: intrinsics,
            cam_from_world: raw.cam_from_world,
            eval_grid,
        };
        Ok(Sample {
            name: raw.name,
            camera,
            image_chw: normalize_chw(&rgb),
            depth_m: depth,
            labels,
            geometry,
            frustum_geometry,
        })
    }

    /// The dataset target pooled (95% rule, docs/data-formats.md §1a) to the config's evaluation grid
    /// `grid.dims * grid.eval_upsample`, when the config asks for a coarser grid than the files hold.
    fn to_eval_grid(
        &self,
        target: Vec<u8>,
        grid: VoxelGrid,
        path: &Path,
    ) -> Result<(Vec<u8>, VoxelGrid), DataError> {
        let want = self.config.grid.eval_dims();
        let unlabelled = || vec![255; want.iter().product()];
        if grid.dims == want {
            return Ok((if self.labels { target } else { unlabelled() }, grid));
        }
        let mismatch = || DataError::GridMismatch {
            path: path.to_path_buf(),
            dataset: grid.dims,
            config: want,
        };
        let factor = grid.dims[0] / want[0].max(1);
        if factor < 2 || (0..3).any(|a| want[a] * factor != grid.dims[a]) {
            return Err(mismatch());
        }
        if !self.labels {
            return Ok((unlabelled(), grid.downsampled(factor)));
        }
        let pooled =
            downsample::downsample_label(&target, grid.dims, factor).map_err(|source| {
                DataError::Downsample {
                    path: path.to_path_buf(),
                    source,
                }
            })?;
        Ok((pooled, grid.downsampled(factor)))
    }
}

/// `XX/NNNNNN`: a KITTI frame by its sequence folder and stem.
fn kitti_name(sequence_dir: &Path, frame: &str) -> String {
    let sequence = sequence_dir
        .file_name()
        .and_then(|s| s.to_str())
        .unwrap_or("");
    format!("{sequence}/{frame}")
}

/// What a reader produces before resizing and augmentation.
struct RawSample {
    name: String,
    label_path: PathBuf,
    image_path: PathBuf,
    depth_path: PathBuf,
    rgb: image::RgbImage,
    depth: Option<DepthMap>,
    target: Vec<u8>,
    eval_grid: VoxelGrid,
    intrinsics: Intrinsics,
    /// `[width, height]` of the image the intrinsics refer to (NYU: the camera file's size, or 640x480, whatever
    /// the image file's size, so a synthetic dataset rendered at a smaller scale still fits; KITTI: the crop).
    intrinsics_size: [usize; 2],
    cam_from_world: [[f64; 4]; 4],
    arithmetic: Arithmetic,
}

/// Decodes an image as RGB8, cropped to the top-left `crop` (`[width, height]`, clamped to the image) when
/// given (KITTI).
fn read_rgb(path: &Path, crop: Option<[usize; 2]>) -> Result<image::RgbImage, DataError> {
    let img = ssc_core::files::read_image(path)
        .map_err(|source| DataError::Image {
            path: path.to_path_buf(),
            source,
        })?
        .to_rgb8();
    let Some([cw, ch]) = crop else { return Ok(img) };
    // A synthetic dataset rendered below KITTI's size (`monomrn synth --scale`) is smaller than the crop: keep
    // what there is (its calib.txt intrinsics refer to that smaller image).
    let (cw, ch) = (cw.min(img.width() as usize), ch.min(img.height() as usize));
    Ok(image::imageops::crop_imm(&img, 0, 0, cw as u32, ch as u32).to_image())
}

/// The top-left `crop` of a depth map.
fn crop_depth(d: &DepthMap, crop: [usize; 2], path: &Path) -> Result<DepthMap, DataError> {
    let [cw, ch] = crop;
    if d.width < cw || d.height < ch {
        let actual = [d.width, d.height];
        return Err(DataError::ImageSize {
            path: path.to_path_buf(),
            expected: crop,
            actual,
        });
    }
    let mut out = Vec::with_capacity(cw * ch);
    for v in 0..ch {
        out.extend_from_slice(&d.depth_m[v * d.width..v * d.width + cw]);
    }
    Ok(DepthMap {
        width: cw,
        height: ch,
        depth_m: out,
    })
}

/// The smallest image side a sample may have (the encoder's stride).
const MIN_IMAGE_SIDE: usize = 32;

/// A sample's image shows what its camera describes (its aspect ratio, to 1 %, and at least
/// [`MIN_IMAGE_SIDE`] pixels a side), and its depth map has the image's size.
fn check_image_and_depth(raw: &RawSample, image: [usize; 2]) -> Result<(), DataError> {
    if image[0] < MIN_IMAGE_SIDE || image[1] < MIN_IMAGE_SIDE {
        return Err(DataError::ImageSize {
            path: raw.image_path.clone(),
            expected: [MIN_IMAGE_SIDE; 2],
            actual: image,
        });
    }
    let aspect = |[a, b]: [usize; 2]| a as f64 / b as f64;
    if (aspect(image) / aspect(raw.intrinsics_size) - 1.0).abs() > 0.01 {
        return Err(DataError::ImageShape {
            path: raw.image_path.clone(),
            actual: image,
            camera: raw.intrinsics_size,
        });
    }
    match &raw.depth {
        Some(d) if [d.width, d.height] != image => Err(DataError::DepthSize {
            path: raw.depth_path.clone(),
            depth: [d.width, d.height],
            image,
        }),
        _ => Ok(()),
    }
}

/// A digest of the dataset under `root`: every file's path below it, size and modification time, in sorted
/// order (`crc32-XXXXXXXX-<files>`). Two datasets with as many scenes of the same names but other contents
/// differ in it; one folder copied with its times kept does not. A resumed run and a reused ablation result
/// compare it with the one they recorded. Links are followed; folders more than 8 levels down are not read.
///
/// It is the digest of the folder as it is, whatever [`BadScenes`] leaves out: a skipped scene enters it by
/// the files it has (a missing file is absent; a FIFO, a device or a link to one by its name alone, as such a
/// file has no size or time of its own to read). Mending or removing that scene changes the digest, as it
/// changes the scenes a run is given, so a run is never resumed on another set of scenes.
///
/// # Errors
/// The I/O error of listing a folder.
pub fn dataset_digest(root: &Path) -> std::io::Result<String> {
    fn walk(dir: &Path, depth: usize, out: &mut Vec<(PathBuf, u64, u128)>) -> std::io::Result<()> {
        for entry in std::fs::read_dir(dir)? {
            let path = entry?.path();
            let Ok(meta) = std::fs::metadata(&path) else {
                continue;
            };
            if meta.is_dir() {
                if depth < 8 {
                    walk(&path, depth + 1, out)?;
                }
            } else if meta.is_file() {
                let modified = meta
                    .modified()
                    .ok()
                    .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
                    .map_or(0, |d| d.as_nanos());
                out.push((path, meta.len(), modified));
            } else {
                out.push((path, 0, 0));
            }
        }
        Ok(())
    }
    let mut files = Vec::new();
    walk(root, 0, &mut files)?;
    files.sort();
    let mut hasher = crc32fast::Hasher::new();
    for (path, size, modified) in &files {
        let relative = path.strip_prefix(root).unwrap_or(path);
        hasher.update(relative.to_string_lossy().as_bytes());
        hasher.update(&[0]);
        hasher.update(&size.to_le_bytes());
        hasher.update(&modified.to_le_bytes());
    }
    Ok(format!("crc32-{:08x}-{}", hasher.finalize(), files.len()))
}

#[cfg(test)]
#[path = "dataset_tests.rs"]
mod tests;
