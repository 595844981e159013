//! One synthetic scene as dataset files: generation, voxelization, rendering, and the NYU / SemanticKITTI
//! writers of [`ssc_core::nyu`], [`ssc_core::kitti`] and [`ssc_core::depth`].
//!
//! # Layout and split rule
//! * NYU: `NYUtrain/` and `NYUtest/` hold `NYU%04d_0000.bin` (labels), `.png` (depth, SSCNet encoding) and
//!   `_color.jpg` (RGB); the `%04d` number is the 1-based scene index, and every 5th scene (indices 5, 10, ...)
//!   goes to `NYUtest/`.
//! * KITTI: `dataset/sequences/XX/` with `calib.txt`, `image_2/NNNNNN.png` (RGB), `image_2_depth/NNNNNN.png`
//!   (dense depth in the KITTI depth-benchmark encoding, `uint16 = depth_m·256`, 0 = no depth: sky or beyond
//!   80 m) and `voxels/NNNNNN.{bin,label,invalid,occluded}`. Scene `i` is frame `5·i` (labels exist for every
//!   5th frame, as in SemanticKITTI); every 5th scene goes to the validation sequence `08`, the others to `00`.
//!
//! Scene `i` of seed `s` draws from `ChaCha8Rng::seed_from_u64(s)` on stream `i`, so a dataset is the same
//! bytes whatever the thread count and whichever scenes are generated.
//!
//! # Cameras
//! [`nyu_sample`] and [`kitti_sample`] use the dataset's own camera (NYU's Kinect, KITTI's rig); the `_with`
//! forms take a [`Variation`] that randomises the camera and the appearance ([`crate::variation`]). A random
//! NYU camera is written beside the scene as `NYU%04d_0000_camera.txt` ([`ssc_core::nyu::NyuCamera`]); a random
//! KITTI camera goes into `calib.txt`'s `P2` and `Tr`, as every KITTI frame's camera does. Labels, depth and
//! image always come from the camera the files name.

use std::path::{Path, PathBuf};

use glam::{Mat3, Vec3};
use image::RgbImage;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::furniture::uni;
use super::lidar::{LidarMasks, lidar_masks, observe_from_camera};
use super::render::{PinholeCamera, RenderedView, render};
use super::variation::{
    NYU_POSE, ROOM_INTRINSICS, ROOM_POSE, STREET_INTRINSICS, STREET_POSE, SampledIntrinsics,
    Variation, camera_tilt, sample_intrinsics, variation_rng, vary_lighting, vary_textures,
};
use super::voxelize::voxelize;
use super::{indoor, outdoor};
use ssc_core::camera::Intrinsics;
use ssc_core::depth::{DepthError, DepthMap};
use ssc_core::kitti::{Calib, KittiError, write_bits, write_label};
use ssc_core::nyu::{NyuCamera, NyuError, NyuSplit, NyuVolume, write_bin, write_camera};

/// Depths beyond this are written as missing in NYU depth maps (m; Kinect range, rooms are smaller).
pub const NYU_MAX_DEPTH_M: f32 = 10.0;
/// Depths beyond this are written as missing in KITTI depth maps (m; the depth benchmark's usual cap).
pub const KITTI_MAX_DEPTH_M: f32 = 80.0;
/// KITTI colour camera: fx = fy, cx, cy (pixels) of sequence 00's `P2`, at 1241 × 376.
pub const KITTI_K: [f32; 3] = [718.856, 607.1928, 185.2157];
/// KITTI image size of sequences 00–02 (width, height).
pub const KITTI_IMAGE: (u32, u32) = (1241, 376);
/// Camera centre in the velodyne frame (m): 0.27 m ahead of and 0.08 m below the LiDAR, close to KITTI's rig.
pub const KITTI_CAMERA_IN_VELO_M: [f32; 3] = [0.27, 0.0, -0.08];
/// JPEG quality of NYU colour images.
const JPEG_QUALITY: u8 = 92;

/// Errors while writing a synthetic scene.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SynthError {
    /// A folder or file could not be written.
    #[error("{}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An image could not be encoded.
    #[error("{}", path.display())]
    Image {
        /// The file.
        path: PathBuf,
        /// The codec error.
        #[source]
        source: image::ImageError,
    },
    /// The NYU writer failed.
    #[error(transparent)]
    Nyu(#[from] NyuError),
    /// A KITTI writer failed.
    #[error(transparent)]
    Kitti(#[from] KittiError),
    /// The depth writer failed.
    #[error(transparent)]
    Depth(#[from] DepthError),
}

/// The random stream of scene `index` under `seed`.
pub fn scene_rng(seed: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    rng
}

/// An NYU-style scene in memory: the label volume (with pose), the render and the camera used.
#[derive(Clone, Debug)]
pub struct NyuSample {
    /// Labels `(240, 144, 240)` `[X][Z][Y]`, origin and camera-to-world pose.
    pub volume: NyuVolume,
    /// Image and depth.
    pub view: RenderedView,
    /// The camera (NYU intrinsics times `scale`, or a random camera times `scale`).
    pub camera: PinholeCamera,
    /// What [`write_nyu`] writes as `_camera.txt`: the camera when it is not NYU's, `None` for NYU's.
    pub camera_file: Option<NyuCamera>,
}

/// `[R t; 0 0 0 1]` row-major from a rotation and translation.
fn pose_rows(r: Mat3, t: Vec3) -> [[f32; 4]; 4] {
    let c = [r.x_axis, r.y_axis, r.z_axis];
    let mut m = [[0.0f32; 4]; 4];
    for (row, mr) in m.iter_mut().enumerate().take(3) {
        *mr = [c[0][row], c[1][row], c[2][row], t[row]];
    }
    m[3] = [0.0, 0.0, 0.0, 1.0];
    m
}

/// Generates and renders NYU scene `index` of `seed` with NYU's camera, image scaled by `scale`
/// (1 = 640 × 480).
pub fn nyu_sample(seed: u64, index: u64, scale: f32) -> NyuSample {
    nyu_sample_with(seed, index, scale, Variation::NONE)
}

/// The same camera with sampled intrinsics and image size (the pose is kept).
fn with_intrinsics(camera: PinholeCamera, k: SampledIntrinsics) -> PinholeCamera {
    PinholeCamera {
        fx: k.fx,
        fy: k.fy,
        cx: k.cx,
        cy: k.cy,
        width: k.width,
        height: k.height,
        ..camera
    }
}

/// Generates and renders NYU scene `index` of `seed` with `variation`, image scaled by `scale` (1 = the
/// camera's own size). The room is the same whatever the variation.
pub fn nyu_sample_with(seed: u64, index: u64, scale: f32, variation: Variation) -> NyuSample {
    let mut rng = scene_rng(seed, index);
    let pose = if variation.camera {
        ROOM_POSE
    } else {
        NYU_POSE
    };
    let mut s = indoor::generate(&mut rng, &pose);
    let mut vary = variation_rng(seed, index);
    if variation.camera {
        s.camera = with_intrinsics(
            s.camera,
            sample_intrinsics(&mut vary, &variation.intrinsics(ROOM_INTRINSICS)),
        );
    }
    if variation.appearance {
        vary_lighting(&mut s.scene.lighting, Some(s.room_m), &mut vary);
        vary_textures(&mut s.scene.primitives, &mut vary);
    }
    let xyz = voxelize(&s.grid, 255, &s.paints);
    let [nx, ny, nz] = s.grid.dims;
    let mut labels = vec![255u8; xyz.len()];
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                labels[(i * nz + k) * ny + j] = xyz[s.grid.flat(i, j, k)] as u8;
            }
        }
    }
    let camera = s.camera.scaled(scale);
    let view = render(
        &s.scene,
        &camera,
        NYU_MAX_DEPTH_M,
        (seed ^ index.rotate_left(32)) as u32,
    );
    let volume = NyuVolume {
        vox_origin_m: s.grid.origin_m.to_array(),
        world_from_cam: pose_rows(camera.world_from_cam, camera.position_m),
        labels,
    };
    let camera_file = variation.camera.then(|| NyuCamera {
        intrinsics: Intrinsics {
            fx: f64::from(camera.fx),
            fy: f64::from(camera.fy),
            cx: f64::from(camera.cx),
            cy: f64::from(camera.cy),
        },
        image_size: [camera.width as usize, camera.height as usize],
    });
    NyuSample {
        volume,
        view,
        camera,
        camera_file,
    }
}

/// The NYU split of scene `index` (0-based): every 5th scene is a test scene.
pub fn nyu_split(index: u64) -> NyuSplit {
    if index % 5 == 4 {
        NyuSplit::Test
    } else {
        NyuSplit::Train
    }
}

/// The file stem of NYU scene `index`: `NYU%04d_0000` with the 1-based index.
pub fn nyu_name(index: u64) -> String {
    format!("NYU{:04}_0000", index + 1)
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> SynthError + '_ {
    move |source| SynthError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn depth_map(view: &RenderedView) -> Result<DepthMap, DepthError> {
    DepthMap::new(
        view.rgb.width() as usize,
        view.rgb.height() as usize,
        view.depth_m.clone(),
    )
}

/// Encodes and writes an image atomically (JPEG at quality `JPEG_QUALITY` (92) for `.jpg`, PNG otherwise).
pub fn write_image(path: &Path, img: &RgbImage) -> Result<(), SynthError> {
    let mut bytes = Vec::new();
    let err = |source| SynthError::Image {
        path: path.to_path_buf(),
        source,
    };
    if path.extension().is_some_and(|e| e == "jpg") {
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, JPEG_QUALITY)
            .encode_image(img)
            .map_err(err)?;
    } else {
        img.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(err)?;
    }
    ssc_core::atomic::write_atomic(path, &bytes).map_err(io_err(path))
}

/// Writes NYU scene `index` under `root` (its split folder is created if needed), with its `_camera.txt` when
/// the camera is not NYU's; returns the `.bin` path. The camera goes first: scenes are listed by their `.bin`,
/// so an interrupted run never leaves a scene that reads as seen by NYU's camera.
pub fn write_nyu(root: &Path, index: u64, sample: &NyuSample) -> Result<PathBuf, SynthError> {
    let dir = root.join(nyu_split(index).dir_name());
    std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
    let stem = dir.join(nyu_name(index));
    let bin = stem.with_extension("bin");
    let camera_path = dir.join(format!("{}_camera.txt", nyu_name(index)));
    match &sample.camera_file {
        Some(camera) => write_camera(&camera_path, camera)?,
        // A camera file left by an earlier run would give this scene a camera it was not seen with.
        None => match std::fs::remove_file(&camera_path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(io_err(&camera_path)(e));
            }
            _ => {}
        },
    }
    write_bin(&bin, &sample.volume)?;
    depth_map(&sample.view)?.write_nyu_png(&stem.with_extension("png"))?;
    write_image(
        &dir.join(format!("{}_color.jpg", nyu_name(index))),
        &sample.view.rgb,
    )?;
    Ok(bin)
}

/// A KITTI-style frame in memory.
#[derive(Clone, Debug)]
pub struct KittiSample {
    /// Raw SemanticKITTI ids, `[x][y][z]` C-order (256, 256, 32).
    pub labels: Vec<u16>,
    /// `.bin`, `.occluded` and `.invalid` masks.
    pub masks: LidarMasks,
    /// Image and depth.
    pub view: RenderedView,
    /// `P2` (K, no cam0 → cam2 offset: the image is rendered from the camera that `Tr` places) and `Tr`.
    pub calib: Calib,
    /// The camera used.
    pub camera: PinholeCamera,
}

impl KittiSample {
    /// MonoScene's target of this frame: what [`ssc_core::kitti::read_target`] reads back from the files
    /// [`write_kitti`] writes (raw ids remapped to the 20 classes, voxels no viewpoint observed set to 255).
    pub fn target(&self) -> Vec<u8> {
        let lut = ssc_core::labels::kitti_remap_lut();
        let mut target = ssc_core::labels::kitti_remap(&self.labels, &lut);
        for (t, &invalid) in target.iter_mut().zip(&self.masks.invalid) {
            if invalid {
                *t = ssc_core::labels::IGNORE_LABEL;
            }
        }
        target
    }
}

/// The fixed velodyne → camera rotation of the synthetic rig: cam x = −velo y, cam y = −velo z, cam z = velo x.
fn cam_from_velo_rotation() -> Mat3 {
    Mat3::from_cols(
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(-1.0, 0.0, 0.0),
        Vec3::new(0.0, -1.0, 0.0),
    )
}

/// Generates and renders KITTI frame `index` of `seed` with KITTI's camera, image scaled by `scale`
/// (1 = 1241 × 376).
pub fn kitti_sample(seed: u64, index: u64, scale: f32) -> KittiSample {
    kitti_sample_with(seed, index, scale, Variation::NONE)
}

/// Generates and renders KITTI frame `index` of `seed` with `variation`, image scaled by `scale`. The street
/// is the same whatever the variation.
pub fn kitti_sample_with(seed: u64, index: u64, scale: f32, variation: Variation) -> KittiSample {
    let mut rng = scene_rng(seed, index);
    let mut s = outdoor::generate(&mut rng);
    let grid = outdoor::KITTI_GRID;
    let labels = voxelize(&grid, 0, &s.paints);
    let occupied: Vec<bool> = labels.iter().map(|&l| l != 0).collect();
    let masks = lidar_masks(&grid, &occupied);
    let mut full = PinholeCamera {
        world_from_cam: cam_from_velo_rotation().transpose(),
        position_m: Vec3::from(KITTI_CAMERA_IN_VELO_M),
        fx: KITTI_K[0],
        fy: KITTI_K[0],
        cx: KITTI_K[1],
        cy: KITTI_K[2],
        width: KITTI_IMAGE.0,
        height: KITTI_IMAGE.1,
    };
    let mut vary = variation_rng(seed, index);
    if variation.camera {
        full = with_intrinsics(
            full,
            sample_intrinsics(&mut vary, &variation.intrinsics(STREET_INTRINSICS)),
        );
        let p = STREET_POSE;
        full.position_m.z += uni(&mut vary, p.height_m[0], p.height_m[1]);
        let pitch = uni(&mut vary, p.pitch_rad[0], p.pitch_rad[1]);
        let roll = uni(&mut vary, p.roll_rad[0], p.roll_rad[1]);
        full.world_from_cam *= camera_tilt(pitch, roll);
    }
    if variation.appearance {
        vary_lighting(&mut s.scene.lighting, None, &mut vary);
        vary_textures(&mut s.scene.primitives, &mut vary);
    }
    let camera = full.scaled(scale);
    let view = render(
        &s.scene,
        &camera,
        KITTI_MAX_DEPTH_M,
        (seed ^ index.rotate_left(32)) as u32,
    );
    let mut masks = masks;
    observe_from_camera(&grid, &occupied, &camera, &view.depth_m, &mut masks.invalid);
    let r = camera.world_from_cam.transpose();
    let t = -(r * camera.position_m);
    let tr = pose_rows(r, t).map(|row| row.map(f64::from));
    let (fx, fy, cx, cy) = (
        f64::from(camera.fx),
        f64::from(camera.fy),
        f64::from(camera.cx),
        f64::from(camera.cy),
    );
    let calib = Calib {
        p2: [[fx, 0.0, cx, 0.0], [0.0, fy, cy, 0.0], [0.0, 0.0, 1.0, 0.0]],
        tr,
    };
    KittiSample {
        labels,
        masks,
        view,
        calib,
        camera,
    }
}

/// The sequence and frame number of KITTI scene `index`: every 5th scene to validation sequence `08`, the
/// rest to `00`; frame `5·index`.
pub fn kitti_location(index: u64) -> (&'static str, u64) {
    (if index % 5 == 4 { "08" } else { "00" }, 5 * index)
}

/// The sequence that test scenes go to: the first of SemanticKITTI's hidden test sequences (11-21).
pub const KITTI_TEST_SEQUENCE: &str = "11";
/// Test scene `j` of a seed is scene `KITTI_TEST_STREAM + j` of its streams: never one of the labelled scenes,
/// whatever their number.
pub const KITTI_TEST_STREAM: u64 = 1 << 32;

/// Writes the camera files of a frame (`calib.txt`, `image_2/NAME.png`, `image_2_depth/NAME.png`) into
/// `seq_dir`; returns the image path.
fn write_kitti_camera(
    seq_dir: &Path,
    name: &str,
    sample: &KittiSample,
) -> Result<PathBuf, SynthError> {
    for sub in ["image_2", "image_2_depth"] {
        let d = seq_dir.join(sub);
        std::fs::create_dir_all(&d).map_err(io_err(&d))?;
    }
    sample.calib.write(&seq_dir.join("calib.txt"))?;
    let image = seq_dir.join("image_2").join(format!("{name}.png"));
    write_image(&image, &sample.view.rgb)?;
    depth_map(&sample.view)?
        .write_kitti_png(&seq_dir.join("image_2_depth").join(format!("{name}.png")))?;
    Ok(image)
}

/// Writes test scene `j` (generate it with `kitti_sample(seed, KITTI_TEST_STREAM + j, scale)`) as frame `5·j`
/// of sequence [`KITTI_TEST_SEQUENCE`], as SemanticKITTI ships its test split: images, depth and calibration,
/// no voxels. Returns the image path.
pub fn write_kitti_test(root: &Path, j: u64, sample: &KittiSample) -> Result<PathBuf, SynthError> {
    let seq_dir = root
        .join("dataset")
        .join("sequences")
        .join(KITTI_TEST_SEQUENCE);
    write_kitti_camera(&seq_dir, &format!("{:06}", 5 * j), sample)
}

/// Writes KITTI frame `index` under `root` (`dataset/sequences/XX/...`); returns the `.label` path.
pub fn write_kitti(root: &Path, index: u64, sample: &KittiSample) -> Result<PathBuf, SynthError> {
    let (seq, frame) = kitti_location(index);
    let seq_dir = root.join("dataset").join("sequences").join(seq);
    let name = format!("{frame:06}");
    write_kitti_camera(&seq_dir, &name, sample)?;
    let vox = seq_dir.join("voxels");
    std::fs::create_dir_all(&vox).map_err(io_err(&vox))?;
    let label = vox.join(format!("{name}.label"));
    write_label(&label, &sample.labels)?;
    write_bits(&vox.join(format!("{name}.invalid")), &sample.masks.invalid)?;
    write_bits(
        &vox.join(format!("{name}.occluded")),
        &sample.masks.occluded,
    )?;
    // The `.bin` last: `kitti::frames` enumerates frames by it, so a frame appears only once complete.
    write_bits(&vox.join(format!("{name}.bin")), &sample.masks.scan)?;
    Ok(label)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pool(threads: usize) -> rayon::ThreadPool {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
    }

    /// The in-memory target equals the one read back from the written files.
    #[test]
    fn kitti_target_matches_the_written_files() {
        let dir = tempfile::tempdir().unwrap();
        let sample = kitti_sample(3, 0, 0.1);
        let label = write_kitti(dir.path(), 0, &sample).unwrap();
        let target = sample.target();
        assert_eq!(target, ssc_core::kitti::read_target(&label).unwrap());
        assert!(
            target.contains(&ssc_core::labels::IGNORE_LABEL)
                && target.iter().any(|&t| t > 0 && t < 20)
        );
    }

    /// The same (seed, index) gives identical volumes, images and masks on 1 and 2 threads; another index differs.
    #[test]
    fn deterministic_across_thread_counts() {
        let a = pool(1).install(|| nyu_sample(11, 3, 0.1));
        let b = pool(2).install(|| nyu_sample(11, 3, 0.1));
        assert_eq!(a.volume, b.volume);
        assert_eq!(a.view.rgb, b.view.rgb);
        assert_eq!(a.view.depth_m, b.view.depth_m);
        assert_ne!(nyu_sample(11, 4, 0.1).volume, a.volume);
        let k1 = pool(1).install(|| kitti_sample(11, 1, 0.05));
        let k2 = pool(2).install(|| kitti_sample(11, 1, 0.05));
        assert_eq!(k1.labels, k2.labels);
        assert_eq!(k1.masks.invalid, k2.masks.invalid);
        assert_eq!(k1.masks.scan, k2.masks.scan);
        assert_eq!(k1.view.rgb, k2.view.rgb);
    }

    /// Split rules: scenes 4, 9 (names NYU0005, NYU0010) are test scenes; KITTI scene 4 is frame 20 of
    /// sequence 08, scene 5 frame 25 of sequence 00.
    #[test]
    fn split_rules() {
        assert_eq!(nyu_split(4), NyuSplit::Test);
        assert_eq!(nyu_split(3), NyuSplit::Train);
        assert_eq!(nyu_name(9), "NYU0010_0000");
        assert_eq!(kitti_location(4), ("08", 20));
        assert_eq!(kitti_location(5), ("00", 25));
    }

    /// The NYU pose is camera-to-world: its translation is the camera centre and the third rotation column the
    /// viewing direction, which points into the room (toward the grid interior) and below the horizon.
    #[test]
    fn nyu_pose_convention() {
        let s = nyu_sample(2, 0, 0.1);
        let m = s.volume.world_from_cam;
        let c = Vec3::new(m[0][3], m[1][3], m[2][3]);
        assert_eq!(c, s.camera.position_m);
        assert!(c.z > 1.0 && c.z < 1.7, "human height: {c}");
        let fwd = Vec3::new(m[0][2], m[1][2], m[2][2]);
        assert!(fwd.z < 0.0, "looks down: {fwd}");
        let o = Vec3::from(s.volume.vox_origin_m);
        assert!((o.z + 0.05).abs() < 1e-6);
        let centre = o + Vec3::new(2.4, 2.4, 1.44);
        assert!((centre - c).dot(fwd) > 0.0, "looks toward the grid centre");
    }
}
