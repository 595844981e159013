//! Tests of [`super`]: sample loading on synthetic NYU and KITTI scenes, fitting images of other cameras,
//! cropping helpers.
use super::*;

fn tiny_nyu_config() -> MonoMrnConfig {
    MonoMrnConfig::synth_tiny().shrunk_for_tests()
}

/// Five synthetic NYU scenes at 80x60 (four training scenes, one test scene) in `root`.
fn write_nyu_scenes(root: &Path) {
    for i in 0..5 {
        let s = ssc_synth::dataset::nyu_sample(3, i, 0.125);
        ssc_synth::dataset::write_nyu(root, i, &s).unwrap();
    }
}

/// The training split of [`write_nyu_scenes`]' scenes in `root`, for the tiny config.
fn nyu_train_split(root: &Path) -> SscDataset {
    write_nyu_scenes(root);
    SscDataset::open(root, &tiny_nyu_config(), Split::Train).unwrap()
}

/// A synthetic NYU scene at 80x60 loads with its target pooled to the 30x18x30 evaluation grid; the
/// augmentation flips the pixel lookup (and only it) on some draws and never touches the labels.
#[test]
fn nyu_sample_loads_and_flips_the_lookup() {
    let dir = tempfile::tempdir().unwrap();
    let ds = nyu_train_split(dir.path());
    let config = tiny_nyu_config();
    assert_eq!(ds.len(), 4);
    assert_eq!(
        SscDataset::open(dir.path(), &config, Split::Test)
            .unwrap()
            .len(),
        1
    );
    let plain = ds.load(0, None).unwrap();
    assert_eq!(plain.labels.len(), 30 * 18 * 30);
    assert_eq!(plain.image_chw.len(), 3 * 80 * 60);
    assert_eq!(plain.depth_m.as_ref().unwrap().len(), 80 * 60);
    assert_eq!(plain.geometry.grid.dims, [15, 9, 15]);
    assert!(plain.geometry.voxel_in_fov.iter().filter(|&&f| f).count() > 100);
    let mut flipped = 0;
    for seed in 0..8 {
        let mut rng = crate::data::sample_rng(seed, 0, 0);
        let s = ds.load(0, Some(&mut rng)).unwrap();
        assert_eq!(s.labels, plain.labels);
        assert_ne!(s.image_chw, plain.image_chw);
        if s.geometry.flipped {
            flipped += 1;
            let w = 80;
            assert!(
                s.geometry
                    .voxel_u
                    .iter()
                    .zip(&plain.geometry.voxel_u)
                    .all(|(&a, &b)| a == w - 1 - b)
            );
        } else {
            assert_eq!(s.geometry.voxel_u, plain.geometry.voxel_u);
        }
    }
    assert!((1..8).contains(&flipped), "{flipped} of 8 flipped");
}

/// Without labels a sample is the same image, depth and camera geometry, augmentation included, and every
/// voxel of its evaluation grid is unknown.
#[test]
fn samples_without_labels_keep_everything_else() {
    let dir = tempfile::tempdir().unwrap();
    let ds = nyu_train_split(dir.path());
    let bare = ds.clone().without_labels();
    for augment in [false, true] {
        let mut rngs = [1, 2].map(|_| crate::data::sample_rng(5, 0, 1));
        let [a, b] = &mut rngs;
        let full = ds.load(1, augment.then_some(a)).unwrap();
        let s = bare.load(1, augment.then_some(b)).unwrap();
        assert!(full.labels.iter().any(|&l| l != 255));
        assert_eq!(s.labels, vec![255; full.labels.len()]);
        assert_eq!(s.image_chw, full.image_chw);
        assert_eq!(s.depth_m, full.depth_m);
        assert_eq!(s.geometry.voxel_u, full.geometry.voxel_u);
        assert_eq!(s.geometry.voxel_v, full.geometry.voxel_v);
        assert_eq!(s.geometry.grid, full.geometry.grid);
    }
}

/// A synthetic KITTI frame (1/4 size) loads through the SemanticKITTI reader: calib, crop, remap, depth.
#[test]
fn kitti_sample_loads() {
    let dir = tempfile::tempdir().unwrap();
    let s = ssc_synth::dataset::kitti_sample(3, 0, 0.25);
    ssc_synth::dataset::write_kitti(dir.path(), 0, &s).unwrap();
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/kitti.toml");
    let mut config = MonoMrnConfig::load(Path::new(path)).unwrap();
    config.dataset.image_size = [305, 92];
    let ds = SscDataset::open(dir.path(), &config, Split::Train).unwrap();
    let sample = ds.load(0, None).unwrap();
    assert_eq!(sample.labels.len(), 256 * 256 * 32);
    assert!(sample.labels.iter().any(|&l| l > 0 && l < 20));
    assert_eq!(sample.image_chw.len(), 3 * 305 * 92);
    assert_eq!(sample.geometry.grid.dims, [128, 128, 16]);
    assert!(sample.geometry.voxel_in_fov.iter().any(|&f| f));
    assert!(sample.depth_m.unwrap().iter().any(|&d| d > 0.0));
}

#[test]
fn wrong_layout_is_a_clear_error() {
    let dir = tempfile::tempdir().unwrap();
    let err = SscDataset::open(dir.path(), &tiny_nyu_config(), Split::Train).unwrap_err();
    assert!(err.to_string().contains("NYUtrain"), "{err}");
}

#[test]
fn crop_keeps_top_left() {
    let d = DepthMap {
        width: 3,
        height: 2,
        depth_m: vec![1., 2., 3., 4., 5., 6.],
    };
    assert_eq!(
        crop_depth(&d, [2, 1], Path::new("d.png")).unwrap().depth_m,
        vec![1., 2.]
    );
    assert!(crop_depth(&d, [4, 1], Path::new("d.png")).is_err());
}

/// A depth map that is not its image's size, and an image that is not its camera's shape, are errors naming
/// the file (they used to be resized silently).
#[test]
fn mismatched_depth_and_image_shapes_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_nyu_scenes(dir.path());
    let config = tiny_nyu_config();
    let ds = SscDataset::open(dir.path(), &config, Split::Train).unwrap();
    let scene = ds.load(0, None).unwrap().name;
    let train_dir = dir.path().join("NYUtrain");
    let depth = train_dir.join(format!("{scene}.png"));
    DepthMap {
        width: 40,
        height: 30,
        depth_m: vec![2.0; 40 * 30],
    }
    .write_nyu_png(&depth)
    .unwrap();
    let e = ds.load(0, None).unwrap_err();
    assert!(matches!(e, DataError::DepthSize { .. }), "{e}");
    assert!(e.to_string().contains(&format!("{scene}.png")), "{e}");

    let color = train_dir.join(format!("{scene}_color.jpg"));
    image::RgbImage::new(80, 80).save(&color).unwrap();
    let e = ds.load(0, None).unwrap_err();
    assert!(matches!(e, DataError::ImageShape { .. }), "{e}");
    assert!(e.to_string().contains("_color.jpg"), "{e}");
}

/// Scenes of random cameras (other sizes, aspect ratios and intrinsics) load exactly as `infer` fits the same
/// image, depth map and camera: one function fits both, so training sees what inference will.
#[test]
fn random_camera_samples_are_fitted_as_infer_fits() {
    use crate::infer::{CameraPlacement, PlacementSource, prepare_input};
    use ssc_synth::variation::Variation;
    let dir = tempfile::tempdir().unwrap();
    for i in 0..3 {
        let s = ssc_synth::dataset::nyu_sample_with(3, i, 0.125, Variation::ALL);
        ssc_synth::dataset::write_nyu(dir.path(), i, &s).unwrap();
    }
    let config = tiny_nyu_config();
    let ds = SscDataset::open(dir.path(), &config, Split::Train).unwrap();
    let scenes = nyu::list_scenes(dir.path(), nyu::NyuSplit::Train).unwrap();
    let mut cropped = 0;
    for (index, scene) in scenes.iter().enumerate() {
        let sample = ds.load(index, None).unwrap();
        let camera = nyu::read_camera(&scene.camera_path).unwrap();
        let image = ssc_core::files::read_image(&scene.color_path)
            .unwrap()
            .to_rgb8();
        assert_eq!(
            camera.image_size,
            [image.width() as usize, image.height() as usize]
        );
        let depth = DepthMap::read_nyu_png(&scene.depth_path).unwrap();
        let placement = CameraPlacement {
            cam_from_world: sample.camera.cam_from_world,
            eval_grid: sample.camera.eval_grid,
            source: PlacementSource::Scene,
        };
        let input = prepare_input(
            &config,
            &scene.color_path,
            &image,
            Some((&scene.depth_path, &depth)),
            camera.intrinsics,
            placement,
        )
        .unwrap();
        cropped += usize::from(input.fit.crop_size != camera.image_size);
        assert_eq!(sample.image_chw, input.image_chw, "{}", scene.name);
        assert_eq!(sample.depth_m, input.depth_m, "{}", scene.name);
        assert_eq!(sample.geometry, input.geometry, "{}", scene.name);
        assert_eq!(sample.camera.model_intrinsics, input.fit.intrinsics);
        assert_eq!(sample.camera.image_intrinsics, camera.intrinsics);
    }
    assert!(cropped > 0, "no scene needed a crop");
}

/// A copy of the NYU split folders under `from` in `to`.
fn copy_nyu(from: &Path, to: &Path) {
    for split in ["NYUtrain", "NYUtest"] {
        std::fs::create_dir_all(to.join(split)).unwrap();
        for e in std::fs::read_dir(from.join(split)).unwrap() {
            let e = e.unwrap();
            std::fs::copy(e.path(), to.join(split).join(e.file_name())).unwrap();
        }
    }
}

/// A scene with a file it must have missing, or a file that is no regular file (a FIFO, a link to
/// `/dev/zero`, a folder), is named when its split is opened, before any sample is loaded; with
/// [`BadScenes::Skip`] it is left out and listed, and every other scene loads. A depth map may be missing,
/// but not be a FIFO.
#[cfg(unix)]
#[test]
fn incomplete_or_unreadable_scenes_are_named_or_skipped() {
    let whole = tempfile::tempdir().unwrap();
    write_nyu_scenes(whole.path());
    let config = tiny_nyu_config();
    let fifo = |p: &Path| {
        std::fs::remove_file(p).unwrap();
        let made = std::process::Command::new("mkfifo").arg(p).status();
        assert!(made.unwrap().success());
    };
    type Break = fn(&Path, &dyn Fn(&Path));
    let cases: [(&str, &str, Break); 6] = [
        (
            ".bin",
            "missing (NYU0002_0000_color.jpg is there)",
            |p, _| std::fs::remove_file(p).unwrap(),
        ),
        (".bin", "a FIFO, not a regular file", |p, fifo| fifo(p)),
        (
            ".bin",
            "a link to /dev/zero, a device, not a regular file",
            |p, _| {
                std::fs::remove_file(p).unwrap();
                std::os::unix::fs::symlink("/dev/zero", p).unwrap();
            },
        ),
        (".bin", "a folder, not a regular file", |p, _| {
            std::fs::remove_file(p).unwrap();
            std::fs::create_dir(p).unwrap();
        }),
        (
            "_color.jpg",
            "missing (NYU0002_0000.bin is there)",
            |p, _| std::fs::remove_file(p).unwrap(),
        ),
        (".png", "a FIFO, not a regular file", |p, fifo| fifo(p)),
    ];
    for (suffix, problem, break_it) in cases {
        let dir = tempfile::tempdir().unwrap();
        copy_nyu(whole.path(), dir.path());
        let file = dir.path().join(format!("NYUtrain/NYU0002_0000{suffix}"));
        break_it(&file, &fifo);
        let e = SscDataset::open(dir.path(), &config, Split::Train).unwrap_err();
        let expected = BadScene {
            scene: "NYU0002_0000".into(),
            file: file.display().to_string(),
            problem: problem.into(),
        };
        assert!(
            matches!(&e, DataError::BadScene { first, others: 0 } if *first == expected),
            "{suffix}: {e}"
        );
        assert_eq!(
            e.to_string(),
            format!(
                "{}: {problem} (--skip-bad leaves the scene out)",
                file.display()
            )
        );
        let ds = SscDataset::open_with(dir.path(), &config, Split::Train, BadScenes::Skip).unwrap();
        assert_eq!(ds.skipped(), [expected]);
        let names: Vec<String> = (0..ds.len()).map(|i| ds.sample_name(i)).collect();
        assert_eq!(names, ["NYU0001_0000", "NYU0003_0000", "NYU0004_0000"]);
        for i in 0..ds.len() {
            ds.load(i, None).unwrap();
        }
        // The other split is whole.
        SscDataset::open(dir.path(), &config, Split::Test).unwrap();
    }

    // A missing depth map is not a problem (the depth source decides whether one is needed); two bad
    // scenes are counted.
    let dir = tempfile::tempdir().unwrap();
    copy_nyu(whole.path(), dir.path());
    let train = dir.path().join("NYUtrain");
    std::fs::remove_file(train.join("NYU0001_0000.png")).unwrap();
    assert_eq!(
        SscDataset::open(dir.path(), &config, Split::Train)
            .unwrap()
            .len(),
        4
    );
    std::fs::remove_file(train.join("NYU0003_0000.bin")).unwrap();
    std::fs::remove_file(train.join("NYU0004_0000_color.jpg")).unwrap();
    let e = SscDataset::open(dir.path(), &config, Split::Train).unwrap_err();
    assert!(
        e.to_string()
            .ends_with("NYU0003_0000.bin: missing (NYU0003_0000_color.jpg is there) (and 1 other scene; --skip-bad leaves them out)"),
        "{e}"
    );
}

/// A KITTI frame listed by its `.bin` whose `.label` is missing is named; skipped, the sequence's only frame
/// leaves the split empty.
#[test]
fn a_kitti_frame_without_its_label_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let s = ssc_synth::dataset::kitti_sample(3, 0, 0.25);
    let label = ssc_synth::dataset::write_kitti(dir.path(), 0, &s).unwrap();
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/kitti.toml");
    let config = MonoMrnConfig::load(Path::new(path)).unwrap();
    std::fs::remove_file(&label).unwrap();
    let e = SscDataset::open(dir.path(), &config, Split::Train).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!(
            "{}: missing (000000.bin is there) (--skip-bad leaves the scene out)",
            label.display()
        )
    );
    let e = SscDataset::open_with(dir.path(), &config, Split::Train, BadScenes::Skip).unwrap_err();
    assert!(matches!(e, DataError::Empty { .. }), "{e}");
}
