//! Where a predicted grid sits, and how well it agrees with a depth sensor.
//!
//! [`SceneDescription`] is `scene.json`, written beside every `prediction.npy`: a user can put the labels back
//! into the camera frame (or a point cloud, or a robot's map) from it alone. [`SensorView`] scores a label grid
//! against a depth map of the same camera: a prediction that fills space the sensor sees through, or
//! leaves empty the surfaces it sees, is wrong there whatever the ground truth says.

use std::path::Path;

use serde::{Deserialize, Serialize};
use ssc_core::camera::{Intrinsics, matmul_4x4, transform_point};
use ssc_core::depth::DepthMap;
use ssc_core::labels::LabelSet;

use super::{CameraPlacement, ImageFit};

/// Version tag of the `scene.json` layout.
pub const SCENE_FORMAT: &str = "monomrn-scene/1";

/// How far in front of the observed surface a voxel centre must lie to count as seen free, in voxels. Two
/// voxels absorb the sensor's noise and the voxelisation of the surface itself.
pub const FREE_SPACE_MARGIN_VOXELS: f64 = 2.0;

/// Where the camera was placed relative to the grid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlacementSource {
    /// The dataset preset's placement (no pose given).
    Preset,
    /// A `--pose` file (camera-to-world).
    PoseFile,
    /// KITTI `calib.txt`'s `Tr` (camera from velodyne), with SemanticKITTI's grid.
    CalibTr,
    /// The scene's own pose (a dataset sample or the synthetic demo scene).
    Scene,
}

/// A pinhole camera and the image size it refers to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraModel {
    /// `[width, height]` in pixels.
    pub size: [usize; 2],
    /// Focal lengths and principal point, pixels.
    pub fx: f64,
    /// See `fx`.
    pub fy: f64,
    /// See `fx`.
    pub cx: f64,
    /// See `fx`.
    pub cy: f64,
}

impl CameraModel {
    fn new(size: [usize; 2], k: Intrinsics) -> Self {
        Self {
            size,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        }
    }

    /// Its focal lengths and principal point as [`Intrinsics`].
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }
}

/// `scene.json`: the grid, its place in the camera frame, the cameras and the classes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneDescription {
    /// [`SCENE_FORMAT`].
    pub format: String,
    /// Shape of `prediction.npy` (C order).
    pub dims: [usize; 3],
    /// Edge length of a voxel, metres.
    pub voxel_size_m: f64,
    /// Row-major 4x4: the centre of voxel `(i, j, k)` (in `prediction.npy`'s index order) is
    /// `camera_from_voxel · (i, j, k, 1)`, metres, in the frame of the input image's camera (x right, y down,
    /// z forward).
    pub camera_from_voxel: [[f64; 4]; 4],
    /// Row-major 4x4: the same centre in the grid's world frame (NYU: the room, z up; KITTI: velodyne).
    pub world_from_voxel: [[f64; 4]; 4],
    /// Row-major 4x4: the camera's pose in that world frame.
    pub world_from_camera: [[f64; 4]; 4],
    /// Where `world_from_camera` comes from.
    pub camera_placement: PlacementSource,
    /// The input image's camera as given, before any crop or resize.
    pub image_camera: CameraModel,
    /// `[u0, v0, width, height]` of the crop of the input image that the network saw (resized to
    /// `model_camera.size`).
    pub crop: [usize; 4],
    /// The camera of the image the network saw.
    pub model_camera: CameraModel,
    /// Class names, by label value.
    pub classes: Vec<String>,
    /// RGB colour of each class, by label value.
    pub palette_rgb: Vec<[u8; 3]>,
}

impl SceneDescription {
    /// The description of a prediction on `placement.eval_grid` from the image `fit` describes.
    pub fn new(placement: &CameraPlacement, fit: &ImageFit, labels: &LabelSet) -> Self {
        let grid = &placement.eval_grid;
        let s = decimal(grid.voxel_size_m);
        let mut world_from_voxel = [[0.0; 4]; 4];
        for (storage, world) in grid.axes.world_axis_of_storage().into_iter().enumerate() {
            world_from_voxel[world][storage] = s;
        }
        for (a, row) in world_from_voxel.iter_mut().take(3).enumerate() {
            row[3] = decimal(grid.origin_m[a]) + 0.5 * s;
        }
        world_from_voxel[3][3] = 1.0;
        let world_from_camera = ssc_core::camera::inverse_4x4(&placement.cam_from_world)
            .expect("a placement's pose is rigid (checked by SceneGeometry::new)");
        Self {
            format: SCENE_FORMAT.to_string(),
            dims: grid.dims,
            voxel_size_m: s,
            camera_from_voxel: matmul_4x4(&placement.cam_from_world, &world_from_voxel),
            world_from_voxel,
            world_from_camera,
            camera_placement: placement.source,
            image_camera: CameraModel::new(fit.image_size, fit.image_intrinsics),
            crop: [
                fit.crop_origin[0],
                fit.crop_origin[1],
                fit.crop_size[0],
                fit.crop_size[1],
            ],
            model_camera: CameraModel::new(fit.model_size, fit.intrinsics),
            classes: labels.class_names.iter().map(|c| c.to_string()).collect(),
            palette_rgb: labels.palette_rgb.clone(),
        }
    }

    /// The camera-frame centre of voxel `idx`.
    pub fn voxel_center_in_camera(&self, idx: [usize; 3]) -> [f64; 3] {
        transform_point(&self.camera_from_voxel, idx.map(|i| i as f64))
    }

    /// Writes the description as pretty JSON to `path`, atomically.
    ///
    /// # Errors
    /// The I/O error.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let mut json = serde_json::to_string_pretty(self).map_err(std::io::Error::other)?;
        json.push('\n');
        ssc_core::atomic::write_atomic(path, json.as_bytes())
    }
}

/// The decimal an `f32` was written as (`0.08`, not `0.07999999821186066`): the grid's sizes come from configs
/// and file headers as decimals.
fn decimal(x: f32) -> f64 {
    x.to_string().parse().unwrap_or(f64::from(x))
}

/// How a label grid agrees with a depth map of the input image's camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthAgreement {
    /// Voxels the depth map sees as free: the centre projects onto a pixel with a depth, and lies more than
    /// [`FREE_SPACE_MARGIN_VOXELS`] in front of it.
    pub seen_free_voxels: usize,
    /// Share of those that are labelled occupied.
    pub free_space_violations: f64,
    /// Pixels with a depth whose back-projected point falls inside the grid.
    pub surface_pixels: usize,
    /// Share of those whose point lands in an occupied voxel.
    pub surface_hits: f64,
}

/// What a depth map of the input image (as given: z-depth in metres, 0 = none) says about `scene`'s grid,
/// worked out once and then applied to any label grid: the voxels it sees as free, and the voxel each of its
/// pixels lands in.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorView {
    /// Per voxel (C order, like the labels): the centre projects onto a pixel with a depth and lies more than
    /// [`FREE_SPACE_MARGIN_VOXELS`] in front of it.
    free: Vec<bool>,
    /// For every depth pixel whose back-projected point falls inside the grid, the flat index of the voxel
    /// it lies in.
    surface: Vec<usize>,
}

impl SensorView {
    /// The view of `depth` on `scene`'s grid. Pixel `(u, v)` is centred on those integer coordinates
    /// (OpenCV's convention, and vox2pix's rounding).
    ///
    /// # Panics
    /// If `depth` is not the image camera's size.
    pub fn new(scene: &SceneDescription, depth: &DepthMap) -> Self {
        let cam = &scene.image_camera;
        assert_eq!([depth.width, depth.height], cam.size, "depth map size");
        let k = cam.intrinsics();
        let [d0, d1, d2] = scene.dims;
        let flat = |idx: [usize; 3]| (idx[0] * d1 + idx[1]) * d2 + idx[2];
        let margin = FREE_SPACE_MARGIN_VOXELS * scene.voxel_size_m;
        let depth_at = |u: f64, v: f64| {
            let (u, v) = (u.round(), v.round());
            (u >= 0.0 && v >= 0.0 && u < cam.size[0] as f64 && v < cam.size[1] as f64)
                .then(|| f64::from(depth.depth_m[v as usize * depth.width + u as usize]))
        };
        let mut free = vec![false; d0 * d1 * d2];
        for i in 0..d0 {
            for j in 0..d1 {
                for k2 in 0..d2 {
                    let p = scene.voxel_center_in_camera([i, j, k2]);
                    let Some([u, v]) = k.project(p) else { continue };
                    if let Some(d) = depth_at(u, v) {
                        free[flat([i, j, k2])] = d > 0.0 && p[2] < d - margin;
                    }
                }
            }
        }
        let voxel_from_camera = ssc_core::camera::inverse_4x4(&scene.camera_from_voxel)
            .expect("camera_from_voxel is a scaled rigid transform");
        let mut surface = Vec::new();
        for v in 0..depth.height {
            for u in 0..depth.width {
                let z = f64::from(depth.depth_m[v * depth.width + u]);
                if z <= 0.0 {
                    continue;
                }
                // Voxel coordinates of the point; the voxel whose centre is nearest is the one it lies in.
                let q = transform_point(&voxel_from_camera, k.unproject([u as f64, v as f64], z));
                let mut idx = [0; 3];
                let inside = (0..3).all(|a| {
                    let r = q[a].round();
                    idx[a] = r as usize;
                    r >= 0.0 && r < scene.dims[a] as f64
                });
                if inside {
                    surface.push(flat(idx));
                }
            }
        }
        Self { free, surface }
    }

    /// Which voxels the depth map sees as free (C order).
    pub fn seen_free(&self) -> &[bool] {
        &self.free
    }

    /// Scores `labels` (1..=254 occupied, 0 empty, 255 unknown): the free space the depth map sees and the
    /// surfaces it sees.
    ///
    /// # Panics
    /// If `labels` is not the grid's size.
    pub fn agreement(&self, labels: &[u8]) -> DepthAgreement {
        assert_eq!(labels.len(), self.free.len(), "labels of the grid");
        let occupied = |l: u8| l != 0 && l != 255;
        let free = self.free.iter().filter(|&&f| f).count();
        let violations = self
            .free
            .iter()
            .zip(labels)
            .filter(|&(&f, &l)| f && occupied(l))
            .count();
        let hits = self
            .surface
            .iter()
            .filter(|&&i| occupied(labels[i]))
            .count();
        let share = |n: usize, of: usize| if of == 0 { 0.0 } else { n as f64 / of as f64 };
        DepthAgreement {
            seen_free_voxels: free,
            free_space_violations: share(violations, free),
            surface_pixels: self.surface.len(),
            surface_hits: share(hits, self.surface.len()),
        }
    }

    /// Sets every voxel the depth map sees as free to empty (label 0): what a depth sensor sees through holds
    /// nothing, whatever the network guessed. Returns how many voxels changed.
    ///
    /// # Panics
    /// If `labels` is not the grid's size.
    pub fn carve(&self, labels: &mut [u8]) -> usize {
        crate::model::geometry::empty_where(labels, &self.free)
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use ssc_core::grid::{AxisOrder, VoxelGrid};
    use ssc_core::nyu::{NYU_IMAGE_HEIGHT, NYU_IMAGE_WIDTH, NYU_INTRINSICS};

    use super::*;
    use crate::infer::fit_image;

    const NYU_SIZE: [usize; 2] = [NYU_IMAGE_WIDTH, NYU_IMAGE_HEIGHT];

    /// The description of an NYU scene (its `.bin` origin and pose) seen by a camera of `image_size`.
    fn nyu_scene(
        volume: &ssc_core::nyu::NyuVolume,
        image_size: [usize; 2],
        axes: AxisOrder,
    ) -> SceneDescription {
        let placement = CameraPlacement {
            cam_from_world: volume.cam_from_world().unwrap().map(|r| r.map(f64::from)),
            eval_grid: VoxelGrid {
                axes,
                ..VoxelGrid::nyu_target(volume.vox_origin_m)
            },
            source: PlacementSource::Scene,
        };
        let k = NYU_INTRINSICS.scaled(
            image_size[0] as f64 / NYU_SIZE[0] as f64,
            image_size[1] as f64 / NYU_SIZE[1] as f64,
        );
        let fit = fit_image(Path::new("x"), image_size, k, [320, 240]).unwrap();
        SceneDescription::new(&placement, &fit, &LabelSet::nyu())
    }

    /// `camera_from_voxel` is the grid's voxel centre (storage order, world metres) taken into the camera
    /// frame, and `world_from_camera` the pose's inverse; the JSON round-trips.
    #[test]
    fn camera_from_voxel_places_voxel_centres() {
        let sample = ssc_synth::dataset::nyu_sample(5, 0, 0.25);
        let scene = nyu_scene(&sample.volume, [160, 120], AxisOrder::XZY);
        let grid = VoxelGrid::nyu_target(sample.volume.vox_origin_m);
        let cam_from_world = sample.volume.cam_from_world().unwrap();
        for idx in [[0, 0, 0], [59, 35, 59], [10, 20, 30], [31, 2, 7]] {
            let w = grid.voxel_center_m(idx).map(f64::from);
            let expected: [f64; 3] = std::array::from_fn(|r| {
                let m = cam_from_world[r].map(f64::from);
                m[3] + m[0] * w[0] + m[1] * w[1] + m[2] * w[2]
            });
            let got = scene.voxel_center_in_camera(idx);
            for a in 0..3 {
                assert!(
                    (got[a] - expected[a]).abs() < 1e-5,
                    "{idx:?}: {got:?} vs {expected:?}"
                );
            }
        }
        let pose = sample.volume.world_from_cam.map(|r| r.map(f64::from));
        for (r, row) in scene.world_from_camera.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                assert!((v - pose[r][c]).abs() < 1e-5);
            }
        }
        assert_eq!(scene.voxel_size_m, 0.08);
        assert_eq!(scene.image_camera.size, [160, 120]);
        assert_eq!(scene.model_camera.size, [320, 240]);
        let back: SceneDescription =
            serde_json::from_str(&serde_json::to_string(&scene).unwrap()).unwrap();
        assert_eq!(
            (back.dims, back.crop, back.camera_placement),
            (scene.dims, scene.crop, scene.camera_placement)
        );
        let (a, b) = (
            back.camera_from_voxel.as_flattened(),
            scene.camera_from_voxel.as_flattened(),
        );
        assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12));
    }

    /// Ground truth agrees with the depth it was measured with, through `scene.json`'s matrices and the image's
    /// intrinsics: almost no occupied voxel lies in the free space the depth map sees, and most depth pixels
    /// land in occupied voxels. On a synthetic room (rendered depth, exact) and on the real NYU0001 (Kinect
    /// depth, SSCNet's labels). Storage read as [X, Y, Z] instead breaks both.
    #[test]
    fn ground_truth_agrees_with_its_depth() {
        let sample = ssc_synth::dataset::nyu_sample(5, 0, 0.25);
        let (target, _) = ssc_core::nyu::targets(&sample.volume).unwrap();
        let depth = DepthMap::new(160, 120, sample.view.depth_m.clone()).unwrap();
        let synth = SensorView::new(
            &nyu_scene(&sample.volume, [160, 120], AxisOrder::XZY),
            &depth,
        )
        .agreement(&target);
        assert!(synth.seen_free_voxels > 1000, "{synth:?}");
        assert!(synth.free_space_violations < 0.05, "{synth:?}");
        assert!(synth.surface_hits > 0.9, "{synth:?}");

        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/nyu");
        let volume =
            ssc_core::nyu::read_bin(Path::new(&format!("{dir}/NYU0001_0000.bin"))).unwrap();
        let (target, _) = ssc_core::nyu::targets(&volume).unwrap();
        let depth = DepthMap::read_nyu_png(Path::new(&format!("{dir}/NYU0001_0000.png"))).unwrap();
        let real = SensorView::new(&nyu_scene(&volume, NYU_SIZE, AxisOrder::XZY), &depth)
            .agreement(&target);
        assert!(real.free_space_violations < 0.05, "{real:?}");
        assert!(real.surface_hits > 0.6, "{real:?}");
        let swapped = SensorView::new(&nyu_scene(&volume, NYU_SIZE, AxisOrder::XYZ), &depth)
            .agreement(&target);
        assert!(
            swapped.surface_hits < real.surface_hits / 2.0,
            "{swapped:?} vs {real:?}"
        );
    }

    /// Carving empties exactly the occupied voxels seen free, after which none is left.
    #[test]
    fn carving_empties_the_seen_free_space() {
        let sample = ssc_synth::dataset::nyu_sample(5, 1, 0.25);
        let scene = nyu_scene(&sample.volume, [160, 120], AxisOrder::XZY);
        let depth = DepthMap::new(160, 120, sample.view.depth_m.clone()).unwrap();
        let view = SensorView::new(&scene, &depth);
        let free = view.seen_free();
        let mut all_wall = vec![3u8; free.len()];
        let carved = view.carve(&mut all_wall);
        assert_eq!(carved, free.iter().filter(|&&f| f).count());
        assert!(carved > 1000);
        let after = view.agreement(&all_wall);
        assert_eq!(after.free_space_violations, 0.0);
        assert!(after.surface_hits > 0.9, "{after:?}");
    }
}
