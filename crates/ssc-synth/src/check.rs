//! Checks of written synthetic scenes through the real readers: depth back-projection onto occupied
//! ground-truth voxels, the share of occupied voxels hidden behind the visible surface, and class presence.

use std::path::Path;

use super::dataset::SynthError;
use ssc_core::camera::{Intrinsics, inverse_4x4, transform_point};
use ssc_core::depth::DepthMap;
use ssc_core::kitti::{Calib, read_target};
use ssc_core::labels::IGNORE_LABEL;
use ssc_core::nyu::{NyuCamera, read_bin, read_camera, targets};

/// NYU target: 60 × 36 × 60 voxels of 0.08 m, `[X][Z][Y]`.
const NYU_TARGET_DIMS: [usize; 3] = [60, 36, 60];
const NYU_TARGET_VOXEL_M: f64 = 0.08;
/// KITTI grid: 256 × 256 × 32 voxels of 0.2 m from (0, -25.6, -2), [x][y][z].
const KITTI_DIMS: [usize; 3] = [256, 256, 32];
const KITTI_VOXEL_M: f64 = 0.2;
const KITTI_ORIGIN_M: [f64; 3] = [0.0, -25.6, -2.0];

/// Figures of one scene (or, summed with [`SceneCheck::add`], of many).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneCheck {
    /// Pixels with depth whose back-projection falls inside the grid.
    pub valid_pixels: u64,
    /// Of those, pixels landing on an occupied (semantic, non-ignored) target voxel.
    pub on_occupied: u64,
    /// Occupied target voxels whose centre projects into the image with positive depth.
    pub occupied_in_view: u64,
    /// Of those, voxels more than one voxel behind the depth at their pixel (hidden).
    pub occluded_in_view: u64,
    /// Of those, voxels more than two voxels in front of the depth at their pixel: solid where the image saw
    /// free space (only thin parts narrower than a pixel's footprint, with the right camera).
    pub in_front_in_view: u64,
    /// Voxel count per class id of the target (index = class, 0 = empty).
    pub class_voxels: Vec<u64>,
}

impl SceneCheck {
    /// Adds another scene's figures.
    pub fn add(&mut self, o: &SceneCheck) {
        self.valid_pixels += o.valid_pixels;
        self.on_occupied += o.on_occupied;
        self.occupied_in_view += o.occupied_in_view;
        self.occluded_in_view += o.occluded_in_view;
        self.in_front_in_view += o.in_front_in_view;
        if self.class_voxels.len() < o.class_voxels.len() {
            self.class_voxels.resize(o.class_voxels.len(), 0);
        }
        self.class_voxels
            .iter_mut()
            .zip(&o.class_voxels)
            .for_each(|(a, b)| *a += b);
    }
    /// Share of valid depth pixels that land on occupied voxels.
    pub fn on_occupied_share(&self) -> f64 {
        self.on_occupied as f64 / self.valid_pixels.max(1) as f64
    }
    /// Share of in-view occupied voxels that are hidden.
    pub fn occluded_share(&self) -> f64 {
        self.occluded_in_view as f64 / self.occupied_in_view.max(1) as f64
    }
    /// Share of in-view occupied voxels in front of the seen surface.
    pub fn in_front_share(&self) -> f64 {
        self.in_front_in_view as f64 / self.occupied_in_view.max(1) as f64
    }
}

/// Shared core: `target` over `dims` with voxel `size` and `origin` (world/velo frame, axes given by
/// `world_of_axis`: the world axis of each storage axis), `cam_from_world`, `k` and the depth map.
struct Frame<'a> {
    target: &'a [u8],
    dims: [usize; 3],
    world_of_axis: [usize; 3],
    voxel_m: f64,
    origin_m: [f64; 3],
    cam_from_world: [[f64; 4]; 4],
    k: Intrinsics,
    depth: &'a DepthMap,
    classes: usize,
}

fn check_frame(f: &Frame) -> Option<SceneCheck> {
    let world_from_cam = inverse_4x4(&f.cam_from_world)?;
    let occupied = |l: u8| l != 0 && l != IGNORE_LABEL;
    let flat = |idx: [usize; 3]| (idx[0] * f.dims[1] + idx[1]) * f.dims[2] + idx[2];
    let mut out = SceneCheck {
        class_voxels: vec![0; f.classes],
        ..SceneCheck::default()
    };
    for v in 0..f.depth.height {
        for u in 0..f.depth.width {
            let d = f.depth.depth_m[v * f.depth.width + u];
            if d <= 0.0 {
                continue;
            }
            let p = transform_point(
                &world_from_cam,
                f.k.unproject([u as f64, v as f64], f64::from(d)),
            );
            let mut idx = [0usize; 3];
            let inside = (0..3).all(|a| {
                let q =
                    ((p[f.world_of_axis[a]] - f.origin_m[f.world_of_axis[a]]) / f.voxel_m).floor();
                idx[a] = q.max(0.0) as usize;
                q >= 0.0 && (q as usize) < f.dims[a]
            });
            if inside {
                out.valid_pixels += 1;
                out.on_occupied += u64::from(occupied(f.target[flat(idx)]));
            }
        }
    }
    for a in 0..f.dims[0] {
        for b in 0..f.dims[1] {
            for c in 0..f.dims[2] {
                let l = f.target[flat([a, b, c])];
                if usize::from(l) < f.classes {
                    out.class_voxels[usize::from(l)] += 1;
                }
                if !occupied(l) {
                    continue;
                }
                let mut w = [0.0f64; 3];
                for (s, i) in [a, b, c].into_iter().enumerate() {
                    w[f.world_of_axis[s]] =
                        f.origin_m[f.world_of_axis[s]] + (i as f64 + 0.5) * f.voxel_m;
                }
                let pc = transform_point(&f.cam_from_world, w);
                let Some([pu, pv]) = f.k.project(pc) else {
                    continue;
                };
                let (pu, pv) = (pu.round_ties_even(), pv.round_ties_even());
                if pu < 0.0 || pv < 0.0 || pu >= f.depth.width as f64 || pv >= f.depth.height as f64
                {
                    continue;
                }
                let d = f.depth.depth_m[pv as usize * f.depth.width + pu as usize];
                out.occupied_in_view += 1;
                out.occluded_in_view += u64::from(d > 0.0 && pc[2] > f64::from(d) + f.voxel_m);
                out.in_front_in_view +=
                    u64::from(d > 0.0 && pc[2] < f64::from(d) - 2.0 * f.voxel_m);
            }
        }
    }
    Some(out)
}

/// Checks a written NYU scene (`.bin` and depth `.png` beside it) through [`ssc_core::nyu`]: targets at 1:4,
/// the scene's camera (its `_camera.txt`, else NYU's) scaled to the depth map's size.
///
/// # Errors
/// Any reader error, naming the file.
pub fn check_nyu(bin_path: &Path) -> Result<SceneCheck, SynthError> {
    let stem = bin_path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default();
    let camera_path = bin_path.with_file_name(format!("{stem}_camera.txt"));
    let camera = if camera_path.is_file() {
        read_camera(&camera_path)?
    } else {
        NyuCamera::NYU
    };
    check_nyu_with(bin_path, &camera)
}

/// [`check_nyu`] with a given camera (a wrong one shows as depth landing off the occupied voxels).
///
/// # Errors
/// Any reader error, naming the file.
pub fn check_nyu_with(bin_path: &Path, camera: &NyuCamera) -> Result<SceneCheck, SynthError> {
    let vol = read_bin(bin_path)?;
    let (target, _) = targets(&vol)?;
    let depth = DepthMap::read_nyu_png(&bin_path.with_extension("png"))?;
    let pose = vol.world_from_cam.map(|r| r.map(f64::from));
    let frame = Frame {
        target: &target,
        dims: NYU_TARGET_DIMS,
        world_of_axis: [0, 2, 1],
        voxel_m: NYU_TARGET_VOXEL_M,
        origin_m: vol.vox_origin_m.map(f64::from),
        cam_from_world: inverse_4x4(&pose).unwrap_or(pose),
        k: camera.intrinsics_for([depth.width, depth.height]),
        depth: &depth,
        classes: 12,
    };
    Ok(check_frame(&frame).unwrap_or_default())
}

/// Checks a written KITTI frame (`voxels/NNNNNN.label` and the sequence's `calib.txt`, `image_2_depth/`) through
/// [`ssc_core::kitti`].
///
/// # Errors
/// Any reader error, naming the file.
pub fn check_kitti(label_path: &Path) -> Result<SceneCheck, SynthError> {
    let target = read_target(label_path)?;
    let seq = label_path
        .parent()
        .and_then(Path::parent)
        .unwrap_or(Path::new("."));
    let calib = Calib::read(&seq.join("calib.txt"))?;
    let stem = label_path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or_default();
    let depth = DepthMap::read_kitti_png(&seq.join("image_2_depth").join(format!("{stem}.png")))?;
    let frame = Frame {
        target: &target,
        dims: KITTI_DIMS,
        world_of_axis: [0, 1, 2],
        voxel_m: KITTI_VOXEL_M,
        origin_m: KITTI_ORIGIN_M,
        cam_from_world: calib.tr,
        k: calib.intrinsics(),
        depth: &depth,
        classes: 20,
    };
    Ok(check_frame(&frame).unwrap_or_default())
}

#[cfg(test)]
mod tests {
    use super::super::dataset::{kitti_sample, nyu_sample, write_kitti, write_nyu};
    use super::*;

    /// Round trip on small NYU scenes: readable, ≥ 95% of depth pixels on occupied voxels, hidden voxels exist.
    #[test]
    fn nyu_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut total = SceneCheck::default();
        for i in 0..3 {
            let s = nyu_sample(7, i, 0.25);
            let bin = write_nyu(dir.path(), i, &s).unwrap();
            let c = check_nyu(&bin).unwrap();
            assert!(c.valid_pixels > 15_000, "{c:?}");
            assert!(c.on_occupied_share() >= 0.95, "scene {i}: {c:?}");
            total.add(&c);
        }
        assert!(total.occluded_share() > 0.1, "{total:?}");
        let listed =
            ssc_core::nyu::list_scenes(dir.path(), ssc_core::nyu::NyuSplit::Train).unwrap();
        assert_eq!(listed.len(), 3);
        for class in [1, 2, 3] {
            assert!(
                total.class_voxels[class] > 0,
                "class {class} missing: {total:?}"
            );
        }
    }

    /// A randomised scene's labels agree with its depth through the camera it stores, and only through it:
    /// with NYU's camera instead, depth lands off the occupied voxels and voxels stand in front of surfaces.
    #[test]
    fn random_camera_round_trip() {
        use crate::dataset::nyu_sample_with;
        use crate::variation::Variation;
        let dir = tempfile::tempdir().unwrap();
        let (mut right, mut wrong) = (SceneCheck::default(), SceneCheck::default());
        for i in 0..3 {
            let s = nyu_sample_with(7, i, 0.25, Variation::ALL);
            let cam = s.camera_file.unwrap();
            assert_ne!(cam.image_size, [160, 120], "scene {i}: not a random size");
            let bin = write_nyu(dir.path(), i, &s).unwrap();
            let c = check_nyu(&bin).unwrap();
            assert!(c.on_occupied_share() >= 0.95, "scene {i}: {c:?}");
            right.add(&c);
            wrong.add(&check_nyu_with(&bin, &NyuCamera::NYU).unwrap());
        }
        eprintln!(
            "stored camera: on occupied {:.4}, in front {:.4}; NYU camera: {:.4}, {:.4}",
            right.on_occupied_share(),
            right.in_front_share(),
            wrong.on_occupied_share(),
            wrong.in_front_share()
        );
        assert!(right.in_front_share() < 0.05, "{right:?}");
        assert!(wrong.on_occupied_share() < 0.9, "{wrong:?}");
        assert!(
            wrong.in_front_share() > 2.0 * right.in_front_share(),
            "{wrong:?}"
        );
    }

    /// Random KITTI cameras: calib.txt carries them, the round trip holds.
    #[test]
    fn kitti_random_camera_round_trip() {
        use crate::dataset::kitti_sample_with;
        use crate::variation::Variation;
        let dir = tempfile::tempdir().unwrap();
        let s = kitti_sample_with(3, 0, 0.25, Variation::ALL);
        assert_ne!(s.calib.p2, kitti_sample(3, 0, 0.25).calib.p2);
        let label = write_kitti(dir.path(), 0, &s).unwrap();
        let c = check_kitti(&label).unwrap();
        assert!(c.on_occupied_share() >= 0.95, "{c:?}");
    }

    /// Round trip on small KITTI frames.
    #[test]
    fn kitti_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let mut total = SceneCheck::default();
        for i in 0..2 {
            let s = kitti_sample(3, i, 0.25);
            let label = write_kitti(dir.path(), i, &s).unwrap();
            let c = check_kitti(&label).unwrap();
            assert!(c.valid_pixels > 5_000, "{c:?}");
            assert!(c.on_occupied_share() >= 0.95, "frame {i}: {c:?}");
            total.add(&c);
        }
        assert!(total.occluded_share() > 0.1, "{total:?}");
        for class in [9, 11] {
            assert!(
                total.class_voxels[class] > 0,
                "class {class} missing: {total:?}"
            );
        }
    }
}
