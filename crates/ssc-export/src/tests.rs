//! End-to-end tests of [`super::write_scene`] on a hand-made room with a table.
//!
//! `MONOMRN_EXPORT_DIR=DIR cargo test --release -p ssc-export --lib tests::room_scene_writes_all_four_files`
//! keeps the files in `DIR` (used by `scripts/check-viewer.sh`); by default they go to a temporary folder.

use super::*;
use crate::gltf::tests::validate_glb;
use crate::ply::tests::parse_ply;
use crate::render::{View, look_at, render_mesh};
use ssc_core::grid::AxisOrder;
use ssc_core::labels::LabelSet;

/// NYU-style room on a [X, Z(height), Y] grid of 24×14×24 voxels at 0.1 m: floor (2) at height 0, walls (3)
/// at the far Y side and the low X side, a window (4) in the far wall, a table (8: top at height 7, four
/// legs), a chair (5), and 255 outside the room (the last X slab), as in NYU's unannotated space.
pub(crate) fn room() -> (VoxelGrid, Vec<u8>) {
    let grid = VoxelGrid {
        dims: [24, 14, 24],
        voxel_size_m: 0.1,
        origin_m: [-1.2, 0.4, 0.0],
        axes: AxisOrder::XZY,
    };
    let mut labels = vec![0u8; grid.num_voxels()];
    let mut set = |x: usize, z: usize, y: usize, l: u8| labels[grid.flat_index([x, z, y])] = l;
    for x in 0..24 {
        for y in 0..24 {
            set(x, 0, y, 2);
        }
        for z in 1..14 {
            set(
                x,
                z,
                23,
                if (8..16).contains(&x) && (5..10).contains(&z) {
                    4
                } else {
                    3
                },
            );
        }
    }
    for y in 0..24 {
        for z in 1..14 {
            set(0, z, y, 3);
        }
    }
    for x in 8..16 {
        for y in 12..18 {
            set(x, 7, y, 8);
        }
    }
    for (x, y) in [(8, 12), (15, 12), (8, 17), (15, 17)] {
        for z in 1..7 {
            set(x, z, y, 8);
        }
    }
    for x in 17..20 {
        for y in 8..11 {
            for z in 1..5 {
                set(x, z, y, 5);
            }
        }
    }
    for z in 0..14 {
        for y in 0..24 {
            set(23, z, y, 255);
        }
    }
    (grid, labels)
}

/// A camera 0.6 m in front of the room (y = −0.2) at 1.2 m height looking at the table, NYU intrinsics
/// (640×480).
pub(crate) fn room_camera() -> ExportCamera {
    ExportCamera {
        intrinsics: Intrinsics {
            fx: 518.8579,
            fy: 518.8579,
            cx: 320.0,
            cy: 240.0,
        },
        cam_from_world: look_at([0.0, -0.2, 1.2], [0.2, 1.9, 0.5], [0.0, 0.0, 1.0]),
        image_size: ImageSize {
            width: 640,
            height: 480,
        },
    }
}

/// The prediction: the table one voxel lower, no chair, a spurious blob, the window called wall.
fn room_prediction(gt: &[u8], grid: &VoxelGrid) -> Vec<u8> {
    let mut p = gt.to_vec();
    for (i, l) in p.iter_mut().enumerate() {
        let [x, z, y] = grid.unflatten(i);
        if *l == 5 || *l == 255 {
            *l = 0;
        }
        if *l == 4 {
            *l = 3;
        }
        if (4..7).contains(&x) && (1..3).contains(&z) && (4..7).contains(&y) {
            *l = 11;
        }
    }
    for x in 8..16 {
        for y in 12..18 {
            p[grid.flat_index([x, 7, y])] = 0;
            p[grid.flat_index([x, 6, y])] = 8;
        }
    }
    p
}

fn out_dir() -> (Option<tempfile::TempDir>, std::path::PathBuf) {
    match std::env::var_os("MONOMRN_EXPORT_DIR") {
        Some(d) => (None, d.into()),
        None => {
            let t = tempfile::tempdir().unwrap();
            let p = t.path().to_owned();
            (Some(t), p)
        }
    }
}

#[test]
fn room_scene_writes_all_four_files() {
    let (grid, gt) = room();
    let pred = room_prediction(&gt, &grid);
    let coarse: Vec<u8> = pred
        .iter()
        .enumerate()
        .map(|(i, &l)| if i % 97 == 0 { 10 } else { l })
        .collect();
    let labels = LabelSet::nyu();
    let camera = room_camera();
    // The "photo": the ground truth rendered from the camera, standing in for an RGB input.
    let view = View {
        cam_from_world: camera.cam_from_world,
        intrinsics: camera.intrinsics,
        width: 640,
        height: 480,
    };
    let photo = render_mesh(
        &mesh::build_mesh(&grid, &gt, &labels.palette_rgb, None),
        &view,
        [200, 190, 170],
    );
    let scene = SceneExport {
        title: "room with a table",
        grid,
        class_names: &labels.class_names,
        palette_rgb: &labels.palette_rgb,
        prediction: &pred,
        coarse: Some(&coarse),
        ground_truth: Some(&gt),
        camera: Some(camera),
        image: Some(&photo),
    };
    let (_keep, dir) = out_dir();
    let files = write_scene(&dir, &scene).unwrap();

    // PLY: parses; 4 vertices and 2 triangles per exposed face; colours are palette colours or their 2/3 dims.
    let in_view = scene.in_view().unwrap();
    assert!(
        in_view.iter().any(|&v| v) && in_view.iter().any(|&v| !v),
        "the camera sees part of the room"
    );
    let mesh = scene.prediction_mesh(Some(&in_view));
    let ply = parse_ply(&std::fs::read(&files.ply).unwrap());
    assert_eq!(ply.positions.len(), mesh.positions.len());
    assert_eq!(ply.faces.len(), mesh.face_count() * 2);
    assert!(
        ply.faces
            .iter()
            .all(|f| f.len() == 3 && f.iter().all(|&i| (i as usize) < ply.positions.len()))
    );
    let drawn: Vec<[u8; 3]> = labels.palette_rgb[1..].to_vec();
    for c in &ply.colors {
        assert!(
            drawn.contains(c) || drawn.iter().any(|d| mesh::dim_rgb(*d) == *c),
            "colour {c:?}"
        );
    }
    for p in &ply.positions {
        for (a, &v) in p.iter().enumerate() {
            let lo = grid.origin_m[a];
            let hi = lo + grid.scene_size_m()[a];
            assert!(v >= lo - 1e-5 && v <= hi + 1e-5);
        }
    }

    // GLB: consistent container; same vertex count as the PLY.
    let (json, n) = validate_glb(&std::fs::read(&files.glb).unwrap());
    assert_eq!(n, ply.positions.len());
    assert_eq!(json["meshes"][0]["name"], "room with a table");

    // PNG: 4 columns (image, GT, prediction, difference) × 2 views + legend; contains the frustum colour and
    // the difference colours of the moved table (wrong voxels) and of the blob (false occupied).
    let png = image::open(&files.render_png).unwrap().to_rgb8();
    assert_eq!(png.width(), 8 + 4 * (320 + 8));
    let has = |rgb: [u8; 3]| png.pixels().any(|p| p.0 == rgb);
    assert!(has([255, 216, 50]), "frustum drawn");
    assert!(
        has(DIFF_PALETTE_RGB[3]) && has(DIFF_PALETTE_RGB[4]),
        "legend swatches of the difference"
    );
    // Inside the difference column (x from 8 + 3·328), above the legend: shaded red (false occupied: the blob,
    // the lowered table top) and shaded blue (missed: the chair, the table's old top).
    let (mut red, mut blue) = (0, 0);
    for y in 0..png.height() - 60 {
        for x in 8 + 3 * 328..png.width() - 8 {
            let [r, g, b] = png.get_pixel(x, y).0;
            red += usize::from(r > 120 && g < 60 && b < 60);
            blue += usize::from(b > 120 && r < 60 && g < 120);
        }
    }
    assert!(
        red > 50 && blue > 50,
        "difference panel: {red} red, {blue} blue pixels"
    );
    let distinct: std::collections::HashSet<[u8; 3]> = png.pixels().map(|p| p.0).collect();
    assert!(
        distinct.len() > 100,
        "shaded renders, not flat fills ({} colours)",
        distinct.len()
    );

    // HTML: self-contained, three grids.
    let html = std::fs::read_to_string(&files.viewer_html).unwrap();
    assert!(html.contains("\"name\":\"coarse\"") && html.contains("\"name\":\"ground truth\""));
    assert!(!html.contains("https://") && !html.contains("http://"));
    // No temporary files left behind.
    let leftovers: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| n.starts_with(".tmp"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn invalid_input_writes_nothing() {
    let (grid, gt) = room();
    let labels = LabelSet::nyu();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let short = &gt[..gt.len() - 1];
    let base = SceneExport {
        title: "bad",
        grid,
        class_names: &labels.class_names,
        palette_rgb: &labels.palette_rgb,
        prediction: &gt,
        coarse: None,
        ground_truth: Some(short),
        camera: None,
        image: None,
    };
    assert!(matches!(
        write_scene(&out, &base),
        Err(ExportError::LabelCount {
            grid: "ground_truth",
            ..
        })
    ));
    let mut bad = gt.clone();
    bad[5] = 12;
    let scene = SceneExport {
        ground_truth: None,
        prediction: &bad,
        ..base
    };
    let err = write_scene(&out, &scene).unwrap_err();
    assert!(
        matches!(
            err,
            ExportError::UnknownLabel {
                index: 5,
                label: 12,
                ..
            }
        ),
        "{err}"
    );
    let mut cam = room_camera();
    cam.cam_from_world[3] = [0.0; 4];
    let scene = SceneExport {
        ground_truth: None,
        camera: Some(cam),
        ..base
    };
    assert!(matches!(
        write_scene(&out, &scene),
        Err(ExportError::Camera { .. })
    ));
    assert!(!out.exists(), "nothing written for invalid input");
}

/// Without ground truth, camera or image the figure is a single prediction panel and the files still parse.
#[test]
fn minimal_scene_without_camera() {
    let (grid, gt) = room();
    let labels = LabelSet::nyu();
    let dir = tempfile::tempdir().unwrap();
    let scene = SceneExport {
        title: "minimal",
        grid,
        class_names: &labels.class_names,
        palette_rgb: &labels.palette_rgb,
        prediction: &gt,
        coarse: None,
        ground_truth: None,
        camera: None,
        image: None,
    };
    let files = write_scene(dir.path(), &scene).unwrap();
    let png = image::open(&files.render_png).unwrap().to_rgb8();
    assert_eq!(png.width(), 8 + 320 + 8);
    assert!(
        !parse_ply(&std::fs::read(&files.ply).unwrap())
            .faces
            .is_empty()
    );
    assert!(
        std::fs::read_to_string(&files.viewer_html)
            .unwrap()
            .contains("\"camera\":null")
    );
}

/// Run by `scripts/check-viewer.sh` on Chromium's screenshot of the room's `viewer.html`
/// (`MONOMRN_VIEWER_SCREENSHOT`; fails when unset). The 3D canvas (right of the 230 px side panel) must not be
/// blank: luma standard deviation above 10 grey levels, more than 50 distinct colours, and pixels with the
/// floor's green hue (NYU floor 43,160,43, shaded); the page's face count with the room closed equals
/// [`mesh::build_mesh`]'s; and seen from the low-x side, the room's wall there is cut away.
#[test]
#[ignore = "needs a Chromium screenshot; run scripts/check-viewer.sh"]
fn viewer_screenshot_is_not_blank() {
    let path =
        std::env::var_os("MONOMRN_VIEWER_SCREENSHOT").expect("set MONOMRN_VIEWER_SCREENSHOT");
    let shot = image::open(&path).expect("screenshot PNG").to_rgb8();
    let (w, h) = shot.dimensions();
    assert!(w > 400 && h > 200, "screenshot {w}x{h}");
    let canvas: Vec<[u8; 3]> = (0..h)
        .flat_map(|y| (240..w).map(move |x| (x, y)))
        .map(|(x, y)| shot.get_pixel(x, y).0)
        .collect();
    let luma: Vec<f64> = canvas
        .iter()
        .map(|p| 0.299 * f64::from(p[0]) + 0.587 * f64::from(p[1]) + 0.114 * f64::from(p[2]))
        .collect();
    let mean = luma.iter().sum::<f64>() / luma.len() as f64;
    let std = (luma.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / luma.len() as f64).sqrt();
    let distinct: std::collections::HashSet<[u8; 3]> = canvas.iter().copied().collect();
    let green = canvas
        .iter()
        .filter(|p| {
            p[1] > 80
                && u16::from(p[1]) > 2 * u16::from(p[0])
                && u16::from(p[1]) > 2 * u16::from(p[2])
        })
        .count();
    eprintln!(
        "viewer canvas: luma std {std:.1}, {} colours, {green} floor-green pixels",
        distinct.len()
    );
    assert!(
        std > 10.0 && distinct.len() > 50 && green > 1000,
        "the viewer's canvas looks blank"
    );

    // With the room closed (`#room=closed`: the ceiling and every wall shown), the page's JavaScript mesh
    // builder must find as many exposed faces as `build_mesh` does, for the grid it opens with (the final
    // prediction, `MONOMRN_VIEWER_DOM`) and for the ground truth opened with `#grid=2`
    // (`MONOMRN_VIEWER_DOM_GT`), all read from Chromium's `--dump-dom`.
    let body_attribute = |var: &str, name: &str| -> String {
        let dom =
            std::fs::read_to_string(std::env::var_os(var).unwrap_or_else(|| panic!("set {var}")))
                .unwrap();
        let key = format!("data-{name}=\"");
        let start = dom.find(&key).unwrap_or_else(|| panic!("{key} in {var}")) + key.len();
        dom[start..start + dom[start..].find('"').unwrap()].to_owned()
    };
    let faces_in = |var: &str| -> usize { body_attribute(var, "rendered").parse().unwrap() };
    let (grid, gt) = room();
    let pred = room_prediction(&gt, &grid);
    let palette = LabelSet::nyu().palette_rgb;
    let faces = |labels: &[u8]| mesh::build_mesh(&grid, labels, &palette, None).face_count();
    assert_eq!(
        faces_in("MONOMRN_VIEWER_DOM"),
        faces(&pred),
        "final grid: viewer and build_mesh disagree"
    );
    assert_eq!(
        faces_in("MONOMRN_VIEWER_DOM_GT"),
        faces(&gt),
        "ground truth: viewer and build_mesh disagree"
    );
    assert_ne!(faces(&pred), faces(&gt));

    // Opened (the default) and seen from the low-x side (`#yaw=180`, `MONOMRN_VIEWER_DOM_CUT`), the wall at
    // x = 0 faces the eye and is cut away; the far wall (high y) stays, so fewer faces are drawn, but some.
    assert_eq!(body_attribute("MONOMRN_VIEWER_DOM_CUT", "cut"), "-x");
    let open = faces_in("MONOMRN_VIEWER_DOM_CUT");
    assert!(
        open > 0 && open < faces(&pred),
        "the opened room draws {open} faces, closed {}",
        faces(&pred)
    );
}

/// The real NYU scene of `fixtures/nyu/` (SSCNet's NYU0001, MIT) through the whole export: its 1:4 target as
/// both ground truth and prediction (so the difference panel must be all "correct"), its own pose and
/// MonoScene's intrinsics. The FOV mask must count 91,093 ± 5 of 129,600 voxels in view (docs/data-formats.md §1a, vox2pix,
/// which allows a few ±1 px flips between float orders), and the input image is the scene's depth map.
#[test]
fn real_nyu_scene_exports() {
    use ssc_core::depth::DepthMap;
    use ssc_core::nyu::{NYU_IMAGE_HEIGHT, NYU_IMAGE_WIDTH, NYU_INTRINSICS, read_bin, targets};
    let dir_fixtures =
        std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/nyu"));
    let vol = read_bin(&dir_fixtures.join("NYU0001_0000.bin")).unwrap();
    let (target, _) = targets(&vol).unwrap();
    let depth = DepthMap::read_nyu_png(&dir_fixtures.join("NYU0001_0000.png")).unwrap();
    let max_m = depth.depth_m.iter().copied().fold(0.0f32, f32::max);
    let depth_img = RgbImage::from_fn(depth.width as u32, depth.height as u32, |u, v| {
        let d = depth.at(u as usize, v as usize).unwrap_or(0.0);
        image::Rgb([(255.0 * (1.0 - d / max_m)) as u8; 3].map(|g| if d > 0.0 { g } else { 0 }))
    });
    let labels = LabelSet::nyu();
    let cam_from_world = vol.cam_from_world().unwrap().map(|r| r.map(f64::from));
    let scene = SceneExport {
        title: "NYU0001_0000",
        grid: VoxelGrid::nyu_target(vol.vox_origin_m),
        class_names: &labels.class_names,
        palette_rgb: &labels.palette_rgb,
        prediction: &target,
        coarse: None,
        ground_truth: Some(&target),
        camera: Some(ExportCamera {
            intrinsics: NYU_INTRINSICS,
            cam_from_world,
            image_size: ImageSize {
                width: NYU_IMAGE_WIDTH,
                height: NYU_IMAGE_HEIGHT,
            },
        }),
        image: Some(&depth_img),
    };
    let in_view = scene.in_view().unwrap();
    let n_in_view = in_view.iter().filter(|&&v| v).count();
    assert!(
        n_in_view.abs_diff(91_093) <= 5,
        "{n_in_view} voxels in view"
    );
    let (_keep, dir) = match std::env::var_os("MONOMRN_EXPORT_DIR") {
        Some(d) => (None, std::path::PathBuf::from(d).join("nyu")),
        None => {
            let t = tempfile::tempdir().unwrap();
            let p = t.path().to_owned();
            (Some(t), p)
        }
    };
    let files = write_scene(&dir, &scene).unwrap();
    let ply = parse_ply(&std::fs::read(&files.ply).unwrap());
    assert_eq!(
        ply.faces.len(),
        2 * scene.prediction_mesh(Some(&in_view)).face_count()
    );
    validate_glb(&std::fs::read(&files.glb).unwrap());
    // Identical GT and prediction: no wrong-class, false-occupied or missed voxel in the difference panels
    // (legend rows excluded: the bottom 60 px).
    let png = image::open(&files.render_png).unwrap().to_rgb8();
    let x0 = 8 + 3 * 328;
    let off: usize = (0..png.height() - 60)
        .flat_map(|y| (x0..png.width() - 8).map(move |x| (x, y)))
        .filter(|&(x, y)| {
            let [r, g, b] = png.get_pixel(x, y).0;
            (r > 120 && g < 60 && b < 60) || (b > 120 && r < 60 && g < 120)
        })
        .count();
    assert_eq!(off, 0, "difference panel of identical grids shows errors");
}
