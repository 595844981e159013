//! NYUv2 SSC data in SSCNet's format: the `.bin` label volume, intrinsics, targets, the dataset folders.
//!
//! # The `.bin` file (docs/data-formats.md §1a; little-endian, no length field)
//! | bytes | content |
//! |---|---|
//! | 0–11 | `vox_origin`: `f32[3]`, world position of the **corner** of voxel (0,0,0) of the 240×144×240 grid |
//! | 12–75 | `cam_pose`: `f32[16]`, row-major 4×4 **camera-to-world** (`world_from_cam`) |
//! | 76–EOF | u32 pairs `(value, run_length)`; Σ run_length = 240·144·240 = 8,294,400 |
//!
//! Values are 0 = empty, 1..=36 SSCNet's raw classes ([`crate::labels::NYU_RAW_CLASS_NAMES`]), 255 = unknown.
//! Expanding the runs in file order and reading the result as a C-order `(240, 144, 240)` array gives
//! `labels[a][b][c]` with **a = world X, b = world Z (height), c = world Y** ([`crate::grid::AxisOrder::XZY`]).
//! The world frame is z-up; the camera frame is x right, y down, z forward.
//!
//! # Targets
//! [`targets`] applies the 37→12 map and MonoScene's 95% rule ([`crate::downsample::downsample_label`]) to get
//! `target_1_4` (60, 36, 60) at 0.08 m, the SSC output, and `target_1_16` (15, 9, 15) at 0.32 m, used for the
//! CRP relation matrix. MonoScene stores exactly these two plus the pose and origin.
//!
//! # Dataset layout
//! [`list_scenes`] lists `<root>/NYUtrain/` or `<root>/NYUtest/` (MonoScene's "depthbin" download): each scene
//! `NYU%04d_0000` has `.bin`, `.png` (depth, [`crate::depth::DepthMap::read_nyu_png`]) and `_color.jpg` (RGB,
//! 640×480). Scenes are sorted by name (MonoScene's unsorted `glob` would make the order filesystem-dependent).
//!
//! # Per-scene camera (`<name>_camera.txt`, optional)
//! NYUv2 has one camera, [`NYU_INTRINSICS`] at 640×480, and its files carry no intrinsics. Scenes seen by
//! another camera (`monomrn synth --camera random`) add `<name>_camera.txt` ([`NyuCamera`]): the intrinsics of
//! the colour image and the image size they refer to. A scene without one has NYU's camera, so the real
//! NYUv2 files load unchanged.
//!
//! ```no_run
//! use ssc_core::nyu;
//! let vol = nyu::read_bin(std::path::Path::new("NYU0001_0000.bin")).unwrap();
//! let (target_1_4, target_1_16) = nyu::targets(&vol).unwrap();
//! assert_eq!((target_1_4.len(), target_1_16.len()), (60 * 36 * 60, 15 * 9 * 15));
//! ```

use std::path::{Path, PathBuf};

use crate::atomic::write_atomic;
use crate::camera::{Intrinsics, inverse_4x4};
use crate::downsample::{DownsampleError, downsample_label};
use crate::grid::{NYU_CRP_DOWNSCALE, NYU_FULL_DIMS, NYU_TARGET_DOWNSCALE, VoxelGrid};
use crate::labels::{IGNORE_LABEL, map_nyu_37_to_12};
use crate::npy::names_with_suffixes;

/// MonoScene's NYU camera: fx = fy = 518.8579, cx = 320, cy = 240 (`NYUDataset.cam_k`).
pub const NYU_INTRINSICS: Intrinsics = Intrinsics {
    fx: 518.8579,
    fy: 518.8579,
    cx: 320.0,
    cy: 240.0,
};
/// NYU RGB and depth images are 640 pixels wide.
pub const NYU_IMAGE_WIDTH: usize = 640;
/// NYU RGB and depth images are 480 pixels high.
pub const NYU_IMAGE_HEIGHT: usize = 480;
/// Voxels in the full-resolution volume, 240·144·240.
pub const NYU_FULL_VOXELS: usize = NYU_FULL_DIMS[0] * NYU_FULL_DIMS[1] * NYU_FULL_DIMS[2];
/// Bytes before the run-length data: origin (3 × f32) and pose (16 × f32).
pub const BIN_HEADER_BYTES: usize = 4 * (3 + 16);
/// Largest raw class id in a `.bin` (36 = dont_care); 255 is the only larger value allowed.
pub const MAX_RAW_LABEL: u32 = 36;

/// Errors of NYU files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NyuError {
    /// A file or folder could not be read or written.
    #[error("{}", path.display())] // the cause prints through `source()` ({:#} in anyhow)
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file is too short to hold the header, or its run data is not whole u32 pairs.
    #[error("{}: {len} bytes is not a .bin label volume (76-byte header + 8-byte runs)", path.display())]
    BadLength {
        /// The file.
        path: PathBuf,
        /// File length in bytes.
        len: usize,
    },
    /// The runs do not cover exactly 240·144·240 voxels (truncated or over-long file).
    #[error("{}: run lengths sum to {actual} voxels, expected {expected} ({})", path.display(),
        if actual < expected { "truncated" } else { "over-long" })]
    RunTotal {
        /// The file.
        path: PathBuf,
        /// 8,294,400.
        expected: u64,
        /// The sum found.
        actual: u64,
    },
    /// A run value is neither a raw class 0..=36 nor 255.
    #[error("{}: voxel {index} has label {value}, expected 0..=36 or 255", path.display())]
    BadLabel {
        /// The file (empty for in-memory volumes).
        path: PathBuf,
        /// Flat voxel index.
        index: usize,
        /// The value.
        value: u32,
    },
    /// The origin or pose holds NaN or infinity.
    #[error("{}: the {field} holds a non-finite value", path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// `"vox_origin"` or `"cam_pose"`.
        field: &'static str,
    },
    /// A volume's label buffer has the wrong length.
    #[error("label volume has {actual} voxels, expected {expected}")]
    VolumeSize {
        /// 8,294,400.
        expected: usize,
        /// Length given.
        actual: usize,
    },
    /// Downsampling failed (only with a wrongly sized volume).
    #[error(transparent)]
    Downsample(#[from] DownsampleError),
    /// A `_camera.txt` does not hold `fx fy cx cy width height` with a valid camera.
    #[error("{}: {reason} (expected one line `fx fy cx cy width height`)", path.display())]
    BadCamera {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// The camera of one scene's colour image: intrinsics in pixels and the `[width, height]` they refer to.
///
/// Stored as `<name>_camera.txt`: `#` comment lines, then one line of six numbers `fx fy cx cy width height`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NyuCamera {
    /// Pinhole intrinsics of the colour image.
    pub intrinsics: Intrinsics,
    /// `[width, height]` of the image the intrinsics describe.
    pub image_size: [usize; 2],
}

impl NyuCamera {
    /// NYUv2's own camera ([`NYU_INTRINSICS`] at 640×480).
    pub const NYU: NyuCamera = NyuCamera {
        intrinsics: NYU_INTRINSICS,
        image_size: [NYU_IMAGE_WIDTH, NYU_IMAGE_HEIGHT],
    };

    /// The file's text (f32 precision is kept exactly: values print with Rust's shortest round-trip form).
    pub fn to_text(&self) -> String {
        let k = self.intrinsics;
        let [w, h] = self.image_size;
        format!(
            "# fx fy cx cy (pixels) and width height of the colour image they describe\n{} {} {} {} {w} {h}\n",
            k.fx, k.fy, k.cx, k.cy
        )
    }

    /// Parses a camera file's text (`path` only names errors).
    ///
    /// # Errors
    /// [`NyuError::BadCamera`]: not six numbers, a size of 0 or a principal point outside the image.
    pub fn parse(path: &Path, text: &str) -> Result<NyuCamera, NyuError> {
        let bad = |reason: String| NyuError::BadCamera {
            path: path.to_path_buf(),
            reason,
        };
        let mut lines = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'));
        let line = lines.next().ok_or_else(|| bad("no camera line".into()))?;
        if lines.next().is_some() {
            return Err(bad("more than one camera line".into()));
        }
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.len() != 6 {
            return Err(bad(format!("{} numbers", fields.len())));
        }
        let mut k = [0.0f64; 4];
        for (v, f) in k.iter_mut().zip(&fields) {
            *v = f
                .parse()
                .map_err(|_| bad(format!("`{f}` is not a number")))?;
        }
        let mut size = [0usize; 2];
        for (v, f) in size.iter_mut().zip(&fields[4..]) {
            *v = f
                .parse()
                .ok()
                .filter(|&n| n > 0)
                .ok_or_else(|| bad(format!("`{f}` is not a positive image side")))?;
        }
        let intrinsics = Intrinsics {
            fx: k[0],
            fy: k[1],
            cx: k[2],
            cy: k[3],
        };
        intrinsics.check().map_err(|r| bad(r.into()))?;
        if !(0.0..size[0] as f64).contains(&intrinsics.cx)
            || !(0.0..size[1] as f64).contains(&intrinsics.cy)
        {
            return Err(bad("the principal point lies outside the image".into()));
        }
        Ok(NyuCamera {
            intrinsics,
            image_size: size,
        })
    }

    /// The intrinsics of the same camera for an image of `size` (every entry scaled by the size ratio, as
    /// [`Intrinsics::scaled`]): what a reader uses when the image was written at another scale.
    pub fn intrinsics_for(&self, size: [usize; 2]) -> Intrinsics {
        let [w, h] = self.image_size;
        self.intrinsics
            .scaled(size[0] as f64 / w as f64, size[1] as f64 / h as f64)
    }
}

/// Reads a scene's `_camera.txt` ([`NyuCamera`]).
///
/// # Errors
/// [`NyuError::Io`] or [`NyuError::BadCamera`], naming the file.
pub fn read_camera(path: &Path) -> Result<NyuCamera, NyuError> {
    let text = std::fs::read_to_string(path).map_err(|source| NyuError::Io {
        path: path.into(),
        source,
    })?;
    NyuCamera::parse(path, &text)
}

/// Writes a scene's `_camera.txt` atomically.
///
/// # Errors
/// [`NyuError::Io`].
pub fn write_camera(path: &Path, camera: &NyuCamera) -> Result<(), NyuError> {
    write_atomic(path, camera.to_text().as_bytes()).map_err(|source| NyuError::Io {
        path: path.into(),
        source,
    })
}

/// The camera of a scene: its `_camera.txt` when there is one, else NYUv2's ([`NyuCamera::NYU`]).
///
/// # Errors
/// As [`read_camera`].
pub fn scene_camera(scene: &NyuScene) -> Result<NyuCamera, NyuError> {
    if scene.camera_path.is_file() {
        read_camera(&scene.camera_path)
    } else {
        Ok(NyuCamera::NYU)
    }
}

/// One NYU scene's label volume, as stored in a `.bin`.
///
/// Invariant: `labels.len() == 240·144·240`, values in `0..=36` or 255.
#[derive(Debug, Clone, PartialEq)]
pub struct NyuVolume {
    /// World position (m) of the corner of voxel (0,0,0), world [x, y, z].
    pub vox_origin_m: [f32; 3],
    /// Camera-to-world pose `[R t; 0 0 0 1]` (the file's `cam_pose`).
    pub world_from_cam: [[f32; 4]; 4],
    /// Raw labels, C-order `(240, 144, 240)` = `[X][Z][Y]`.
    pub labels: Vec<u8>,
}

impl NyuVolume {
    /// World-to-camera transform, `inv(world_from_cam)`, in float32 as MonoScene computes it
    /// (inverted in f64 and rounded, which differs from numpy's float32 LAPACK inverse by at most ulps).
    /// `None` if the pose is singular.
    pub fn cam_from_world(&self) -> Option<[[f32; 4]; 4]> {
        let m = self.world_from_cam.map(|r| r.map(f64::from));
        inverse_4x4(&m).map(|inv| inv.map(|r| r.map(|v| v as f32)))
    }

    /// The full-resolution grid (240, 144, 240) at 0.02 m at this scene's origin.
    pub fn grid(&self) -> VoxelGrid {
        VoxelGrid::nyu_full(self.vox_origin_m)
    }
}

fn f32_at(bytes: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([
        bytes[4 * i],
        bytes[4 * i + 1],
        bytes[4 * i + 2],
        bytes[4 * i + 3],
    ])
}

/// Decodes `.bin` bytes (`path` only names errors).
///
/// # Errors
/// [`NyuError::BadLength`], [`NyuError::RunTotal`], [`NyuError::BadLabel`], [`NyuError::NonFinite`].
pub fn decode_bin(path: &Path, bytes: &[u8]) -> Result<NyuVolume, NyuError> {
    let len = bytes.len();
    if len < BIN_HEADER_BYTES || !(len - BIN_HEADER_BYTES).is_multiple_of(8) {
        return Err(NyuError::BadLength {
            path: path.into(),
            len,
        });
    }
    let vox_origin_m = [f32_at(bytes, 0), f32_at(bytes, 1), f32_at(bytes, 2)];
    let world_from_cam: [[f32; 4]; 4] =
        std::array::from_fn(|r| std::array::from_fn(|c| f32_at(bytes, 3 + 4 * r + c)));
    if !vox_origin_m.iter().all(|v| v.is_finite()) {
        return Err(NyuError::NonFinite {
            path: path.into(),
            field: "vox_origin",
        });
    }
    if !world_from_cam.iter().flatten().all(|v| v.is_finite()) {
        return Err(NyuError::NonFinite {
            path: path.into(),
            field: "cam_pose",
        });
    }
    let runs = &bytes[BIN_HEADER_BYTES..];
    let u32_at = |i: usize| {
        u32::from_le_bytes([
            runs[4 * i],
            runs[4 * i + 1],
            runs[4 * i + 2],
            runs[4 * i + 3],
        ])
    };
    let total: u64 = (0..runs.len() / 8)
        .map(|r| u64::from(u32_at(2 * r + 1)))
        .sum();
    if total != NYU_FULL_VOXELS as u64 {
        return Err(NyuError::RunTotal {
            path: path.into(),
            expected: NYU_FULL_VOXELS as u64,
            actual: total,
        });
    }
    let mut labels = Vec::with_capacity(NYU_FULL_VOXELS);
    for r in 0..runs.len() / 8 {
        let (value, n) = (u32_at(2 * r), u32_at(2 * r + 1) as usize);
        if value > MAX_RAW_LABEL && value != u32::from(IGNORE_LABEL) {
            return Err(NyuError::BadLabel {
                path: path.into(),
                index: labels.len(),
                value,
            });
        }
        labels.resize(labels.len() + n, value as u8);
    }
    Ok(NyuVolume {
        vox_origin_m,
        world_from_cam,
        labels,
    })
}

/// Reads an SSCNet `.bin` label volume.
///
/// # Errors
/// I/O, or any [`decode_bin`] error, naming `path`.
pub fn read_bin(path: &Path) -> Result<NyuVolume, NyuError> {
    let bytes =
        crate::files::read_capped(path, crate::files::MAX_VOLUME_BYTES).map_err(|source| {
            NyuError::Io {
                path: path.into(),
                source,
            }
        })?;
    decode_bin(path, &bytes)
}

/// Encodes a volume as `.bin` bytes: header, then one `(value, length)` pair per maximal run.
///
/// # Errors
/// [`NyuError::VolumeSize`] or [`NyuError::BadLabel`] for a volume that breaks the invariant.
pub fn encode_bin(vol: &NyuVolume) -> Result<Vec<u8>, NyuError> {
    if vol.labels.len() != NYU_FULL_VOXELS {
        return Err(NyuError::VolumeSize {
            expected: NYU_FULL_VOXELS,
            actual: vol.labels.len(),
        });
    }
    let mut out = Vec::with_capacity(BIN_HEADER_BYTES + 8 * 1024);
    for v in vol
        .vox_origin_m
        .iter()
        .chain(vol.world_from_cam.iter().flatten())
    {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let mut start = 0;
    for run in vol.labels.chunk_by(|a, b| a == b) {
        let value = u32::from(run[0]);
        if value > MAX_RAW_LABEL && run[0] != IGNORE_LABEL {
            return Err(NyuError::BadLabel {
                path: PathBuf::new(),
                index: start,
                value,
            });
        }
        out.extend_from_slice(&value.to_le_bytes());
        out.extend_from_slice(&(run.len() as u32).to_le_bytes());
        start += run.len();
    }
    Ok(out)
}

/// Writes an SSCNet `.bin` atomically (temp file + rename).
///
/// # Errors
/// As [`encode_bin`], or I/O.
pub fn write_bin(path: &Path, vol: &NyuVolume) -> Result<(), NyuError> {
    let bytes = encode_bin(vol)?;
    write_atomic(path, &bytes).map_err(|source| NyuError::Io {
        path: path.into(),
        source,
    })
}

/// MonoScene's preprocessing: 37→12 map, then the 95% rule at 1:4 and 1:16.
///
/// # Shapes
/// `vol.labels`: `(240, 144, 240)` → `target_1_4` `(60, 36, 60)`, `target_1_16` `(15, 9, 15)`, all [X, Z, Y].
///
/// # Errors
/// [`NyuError::VolumeSize`] or [`NyuError::BadLabel`] for a volume that breaks the invariant.
pub fn targets(vol: &NyuVolume) -> Result<(Vec<u8>, Vec<u8>), NyuError> {
    if vol.labels.len() != NYU_FULL_VOXELS {
        return Err(NyuError::VolumeSize {
            expected: NYU_FULL_VOXELS,
            actual: vol.labels.len(),
        });
    }
    // One table lookup per voxel, the check folded in: the volume has 8.3 M voxels, and every training sample
    // maps them anew. The table marks a raw label without a class as `UNMAPPED`, no class's id.
    const UNMAPPED: u8 = IGNORE_LABEL - 1;
    let table: [u8; 256] =
        std::array::from_fn(|raw| map_nyu_37_to_12(raw as u8).unwrap_or(UNMAPPED));
    let mut unmapped = false;
    let mapped: Vec<u8> = vol
        .labels
        .iter()
        .map(|&l| {
            let class = table[usize::from(l)];
            unmapped |= class == UNMAPPED;
            class
        })
        .collect();
    if unmapped {
        let index = mapped
            .iter()
            .position(|&c| c == UNMAPPED)
            .expect("the flag is set only by an unmapped voxel");
        return Err(NyuError::BadLabel {
            path: PathBuf::new(),
            index,
            value: u32::from(vol.labels[index]),
        });
    }
    let t4 = downsample_label(&mapped, NYU_FULL_DIMS, NYU_TARGET_DOWNSCALE)?;
    let t16 = downsample_label(&mapped, NYU_FULL_DIMS, NYU_CRP_DOWNSCALE)?;
    Ok((t4, t16))
}

/// Which half of NYUv2 (SSCNet's split: 795 train, 654 test; MonoScene validates on test).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NyuSplit {
    /// `NYUtrain/`.
    Train,
    /// `NYUtest/`.
    Test,
}

impl NyuSplit {
    /// The split's folder name under the dataset root.
    pub fn dir_name(self) -> &'static str {
        match self {
            NyuSplit::Train => "NYUtrain",
            NyuSplit::Test => "NYUtest",
        }
    }
}

/// One scene's files, where the layout puts them. None is known to exist or be whole: [`NyuScene::files`]
/// says which a scene must have.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NyuScene {
    /// Scene name, e.g. `NYU0001_0000`.
    pub name: String,
    /// The label volume `<name>.bin`.
    pub bin_path: PathBuf,
    /// The depth PNG `<name>.png`.
    pub depth_path: PathBuf,
    /// The RGB image `<name>_color.jpg`.
    pub color_path: PathBuf,
    /// The optional camera file `<name>_camera.txt` ([`NyuCamera`]; absent: NYU's camera).
    pub camera_path: PathBuf,
}

/// The endings of a scene's files after its name: `.bin`, `.png`, `_color.jpg`, `_camera.txt`.
const SCENE_SUFFIXES: [&str; 4] = [".bin", ".png", "_color.jpg", "_camera.txt"];

impl NyuScene {
    /// The scene `name` of the split folder `dir`.
    pub fn in_dir(dir: &Path, name: &str) -> Self {
        let [bin, depth, color, camera] = SCENE_SUFFIXES.map(|s| dir.join(format!("{name}{s}")));
        Self {
            name: name.to_string(),
            bin_path: bin,
            depth_path: depth,
            color_path: color,
            camera_path: camera,
        }
    }

    /// Every file of the scene, each with whether the scene must have it: the `.bin` and the colour image
    /// always, the depth map and the camera file when they are there.
    pub fn files(&self) -> [(&Path, bool); 4] {
        [
            (self.bin_path.as_path(), true),
            (self.color_path.as_path(), true),
            (self.depth_path.as_path(), false),
            (self.camera_path.as_path(), false),
        ]
    }
}

/// Lists the scenes of `root/NYUtrain` or `root/NYUtest`, sorted by name: every scene with one of its files
/// there, whole or not ([`names_with_suffixes`]), so that a scene missing its `.bin` is not left out unseen.
///
/// # Errors
/// [`NyuError::Io`] naming the split folder if it cannot be read.
pub fn list_scenes(root: &Path, split: NyuSplit) -> Result<Vec<NyuScene>, NyuError> {
    let dir = root.join(split.dir_name());
    let names = names_with_suffixes(&dir, &SCENE_SUFFIXES).map_err(|source| NyuError::Io {
        path: dir.clone(),
        source,
    })?;
    Ok(names
        .iter()
        .map(|name| NyuScene::in_dir(&dir, name))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo_path() -> PathBuf {
        PathBuf::from(format!(
            "{}/../../fixtures/nyu/NYU0001_0000.bin",
            env!("CARGO_MANIFEST_DIR")
        ))
    }

    /// The demo scene (docs/data-formats.md §1a): 86,494 runs totalling 8,294,400 voxels, first runs (255×1,285,533), (9×1),
    /// (255×238), (9×2), (255×22,089); origin (−1.5459, 0.8907, −0.05); camera centre (0, 0, 1.1795),
    /// camera z-axis ≈ (0.251, 0.968, 0.012); 78% unknown.
    #[test]
    fn demo_bin_decodes() {
        let bytes = std::fs::read(demo_path()).unwrap();
        assert_eq!((bytes.len() - BIN_HEADER_BYTES) / 8, 86_494);
        let vol = read_bin(&demo_path()).unwrap();
        assert_eq!(vol.labels.len(), 8_294_400);
        let runs: Vec<(u8, usize)> = vol
            .labels
            .chunk_by(|a, b| a == b)
            .take(5)
            .map(|r| (r[0], r.len()))
            .collect();
        assert_eq!(
            runs,
            vec![(255, 1_285_533), (9, 1), (255, 238), (9, 2), (255, 22_089)]
        );
        let o = vol.vox_origin_m;
        assert!(
            (o[0] + 1.5459).abs() < 1e-4
                && (o[1] - 0.8907).abs() < 1e-4
                && (o[2] + 0.05).abs() < 1e-6
        );
        let p = vol.world_from_cam;
        assert!(p[0][3].abs() < 1e-6 && p[1][3].abs() < 1e-6 && (p[2][3] - 1.1795).abs() < 1e-4);
        let z_axis = [p[0][2], p[1][2], p[2][2]];
        assert!(
            (z_axis[0] - 0.251).abs() < 1e-3 && (z_axis[1] - 0.968).abs() < 1e-3,
            "{z_axis:?}"
        );
        let unknown = vol.labels.iter().filter(|&&l| l == 255).count() as f64 / 8_294_400.0;
        assert!((unknown - 0.78).abs() < 0.01, "{unknown}");
        // Re-encoding gives back the same bytes (the file's runs are maximal).
        assert_eq!(encode_bin(&vol).unwrap(), bytes);
        let inv = vol.cam_from_world().unwrap();
        assert!((inv[2][3] - (-(z_axis[2] * 1.1795))).abs() < 1e-3);
    }

    /// Targets: floor voxels at b = 0 and ceiling voxels around b = 26..30 at 1:4 (docs/data-formats.md §1a); every value is
    /// a 12-class id or 255.
    #[test]
    fn demo_targets_are_plausible() {
        let vol = read_bin(&demo_path()).unwrap();
        let (t4, t16) = targets(&vol).unwrap();
        assert_eq!((t4.len(), t16.len()), (129_600, 2025));
        assert!(t4.iter().chain(&t16).all(|&l| l < 12 || l == 255));
        let g = VoxelGrid::nyu_target(vol.vox_origin_m);
        let count_at = |label: u8, b: usize| {
            (0..60)
                .flat_map(|a| (0..60).map(move |c| (a, c)))
                .filter(|&(a, c)| t4[g.flat_index([a, b, c])] == label)
                .count()
        };
        assert!(count_at(2, 0) > 100, "floor at b = 0");
        assert!(
            (26..=30).map(|b| count_at(1, b)).sum::<usize>() > 100,
            "ceiling near the top"
        );
    }

    /// A raw label without a class (37..=254) is refused with its flat index, however deep in the volume.
    #[test]
    fn targets_name_the_first_unmapped_voxel() {
        let mut vol = read_bin(&demo_path()).unwrap();
        vol.labels[5_000_000] = 40;
        vol.labels[6_000_000] = 200;
        assert!(matches!(
            targets(&vol),
            Err(NyuError::BadLabel {
                index: 5_000_000,
                value: 40,
                ..
            })
        ));
    }

    #[test]
    fn bad_bins_are_typed_errors() {
        let good = std::fs::read(demo_path()).unwrap();
        let p = Path::new("x.bin");
        assert!(matches!(
            decode_bin(p, &good[..50]),
            Err(NyuError::BadLength { len: 50, .. })
        ));
        assert!(matches!(
            decode_bin(p, &good[..good.len() - 4]),
            Err(NyuError::BadLength { .. })
        ));
        let e = decode_bin(p, &good[..good.len() - 8]).unwrap_err();
        assert!(
            matches!(e, NyuError::RunTotal { .. }) && e.to_string().contains("truncated"),
            "{e}"
        );
        let mut long = good.clone();
        long.extend_from_slice(&[0, 0, 0, 0, 5, 0, 0, 0]);
        let e = decode_bin(p, &long).unwrap_err();
        assert!(e.to_string().contains("over-long"), "{e}");
        let mut bad = good.clone();
        bad[BIN_HEADER_BYTES..BIN_HEADER_BYTES + 4].copy_from_slice(&40u32.to_le_bytes());
        assert!(matches!(
            decode_bin(p, &bad),
            Err(NyuError::BadLabel {
                index: 0,
                value: 40,
                ..
            })
        ));
        let mut nan = good;
        nan[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(
            decode_bin(p, &nan),
            Err(NyuError::NonFinite {
                field: "vox_origin",
                ..
            })
        ));
    }

    #[test]
    fn write_and_list_scenes() {
        let dir = tempfile::tempdir().unwrap();
        let split = dir.path().join("NYUtest");
        std::fs::create_dir(&split).unwrap();
        let mut labels = vec![0u8; NYU_FULL_VOXELS];
        labels[5] = 36;
        labels[6] = 255;
        let vol = NyuVolume {
            vox_origin_m: [0.5, 1.0, -0.05],
            world_from_cam: IDENTITY,
            labels,
        };
        write_bin(&split.join("NYU0002_0000.bin"), &vol).unwrap();
        write_bin(&split.join("NYU0001_0000.bin"), &vol).unwrap();
        std::fs::write(split.join("NYU0001_0000.png"), b"").unwrap();
        assert_eq!(read_bin(&split.join("NYU0002_0000.bin")).unwrap(), vol);
        let scenes = list_scenes(dir.path(), NyuSplit::Test).unwrap();
        let names: Vec<&str> = scenes.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["NYU0001_0000", "NYU0002_0000"]);
        assert!(
            scenes[0]
                .color_path
                .ends_with("NYUtest/NYU0001_0000_color.jpg")
        );
        assert!(matches!(
            list_scenes(dir.path(), NyuSplit::Train),
            Err(NyuError::Io { .. })
        ));
        let bad = NyuVolume {
            labels: vec![0; 3],
            ..vol
        };
        assert!(matches!(
            write_bin(&split.join("b.bin"), &bad),
            Err(NyuError::VolumeSize { .. })
        ));
        assert!(!split.join("b.bin").exists());
    }

    const IDENTITY: [[f32; 4]; 4] = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];

    /// A camera file round-trips exactly; malformed ones are refused with the reason.
    #[test]
    fn camera_file_round_trip_and_errors() {
        let cam = NyuCamera {
            intrinsics: Intrinsics {
                fx: f64::from(612.345_7f32),
                fy: f64::from(610.0f32),
                cx: f64::from(355.25f32),
                cy: 230.5,
            },
            image_size: [704, 480],
        };
        let p = Path::new("s_camera.txt");
        assert_eq!(NyuCamera::parse(p, &cam.to_text()).unwrap(), cam);
        let k = cam.intrinsics_for([352, 240]);
        assert!((k.fx - cam.intrinsics.fx / 2.0).abs() < 1e-9 && (k.cy - 115.25).abs() < 1e-9);
        for (text, says) in [
            ("", "no camera line"),
            ("1 2 3 4 5", "5 numbers"),
            ("500 500 320 240 640 0", "positive image side"),
            ("500 x 320 240 640 480", "not a number"),
            ("500 500 700 240 640 480", "outside the image"),
            ("-5 500 320 240 640 480", "positive"),
            ("500 500 320 240 640 480\n1 1 1 1 1 1", "more than one"),
        ] {
            let e = NyuCamera::parse(p, text).unwrap_err().to_string();
            assert!(
                e.contains(says) && e.contains("s_camera.txt"),
                "{text}: {e}"
            );
        }
    }
}
