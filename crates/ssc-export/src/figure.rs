//! `render.png`: the input image beside renders of ground truth | prediction | difference, from the input
//! camera and from a three-quarter view above and behind it (with the camera frustum), and a legend.

use image::{Rgb, RgbImage, imageops};

use super::SceneExport;
use super::font::{GLYPH_H, draw_text, text_width};
use super::mesh::{VoxelMesh, build_mesh};
use super::render::{View, draw_segments, frustum_segments, orbit_view, render_mesh};
use ssc_core::camera::transform_point;
use ssc_core::labels::IGNORE_LABEL;

/// A view's title, camera and the labelled meshes it shows.
type TitledView<'a> = (&'a str, View, &'a [(&'a str, VoxelMesh)]);

/// Width of one panel, pixels.
const PANEL_W: u32 = 320;
/// Height of the three-quarter view panels, pixels.
const ORBIT_H: u32 = 240;
/// Camera-view panel height limits (very wide or tall cameras), pixels.
const CAMERA_H_RANGE: (u32, u32) = (64, 400);
/// Gap around and between panels, pixels.
const GAP: u32 = 8;
/// Font scale of titles and legend.
const TEXT_SCALE: u32 = 2;
/// Three-quarter view: elevation above the horizon and azimuth offset from the camera's heading, degrees;
/// vertical field of view.
const ORBIT_ELEVATION_DEG: f64 = 40.0;
const ORBIT_AZIMUTH_OFFSET_DEG: f64 = 35.0;
const ORBIT_FOV_DEG: f64 = 45.0;
/// Class left out of the three-quarter view (seen from above, an indoor ceiling hides the room).
const OVERVIEW_HIDDEN_CLASS: &str = "ceiling";
/// Colours of the figure.
const FIGURE_BG: [u8; 3] = [24, 26, 30];
const PANEL_BG: [u8; 3] = [44, 48, 56];
const TEXT_RGB: [u8; 3] = [230, 230, 230];
const SUBTITLE_RGB: [u8; 3] = [150, 156, 166];
const FRUSTUM_RGB: [u8; 3] = [255, 216, 50];

/// Labels of the difference grid ([`difference_labels`]); 0 = both empty, 255 = not compared.
pub const DIFF_CLASS_NAMES: [&str; 5] = [
    "agree empty",
    "correct",
    "wrong class",
    "false occupied",
    "missed",
];
/// Colours of the difference grid's labels.
pub const DIFF_PALETTE_RGB: [[u8; 3]; 5] = [
    [0, 0, 0],
    [175, 180, 188],
    [255, 150, 30],
    [225, 45, 45],
    [50, 110, 235],
];

/// Per voxel: 255 where the ground truth is 255, else 0 (both empty), 1 (same class), 2 (both occupied,
/// different class), 3 (predicted occupied, truly empty) or 4 (truly occupied, predicted empty).
///
/// # Panics
/// If the arrays differ in length.
pub fn difference_labels(prediction: &[u8], ground_truth: &[u8]) -> Vec<u8> {
    assert_eq!(prediction.len(), ground_truth.len());
    prediction
        .iter()
        .zip(ground_truth)
        .map(|(&p, &g)| match (p, g) {
            (_, IGNORE_LABEL) => IGNORE_LABEL,
            (0 | IGNORE_LABEL, 0) => 0,
            (_, 0) => 3,
            (0 | IGNORE_LABEL, _) => 4,
            (p, g) if p == g => 1,
            _ => 2,
        })
        .collect()
}

/// Draws the figure of `scene`; `in_view` is the FOV mask ([`SceneExport::in_view`]).
pub fn render_figure(scene: &SceneExport, in_view: Option<&[bool]>) -> RgbImage {
    let panels = build_panels(scene, scene.prediction, scene.ground_truth, in_view);
    // The three-quarter view looks down from above, where an indoor scene's ceiling would hide the whole
    // room: that view leaves the ceiling class out.
    let overview_panels = match scene
        .class_names
        .iter()
        .position(|n| *n == OVERVIEW_HIDDEN_CLASS)
    {
        Some(ceiling) => {
            let hide = |labels: &[u8]| -> Vec<u8> {
                labels
                    .iter()
                    .map(|&l| if usize::from(l) == ceiling { 0 } else { l })
                    .collect()
            };
            let gt = scene.ground_truth.map(hide);
            build_panels(scene, &hide(scene.prediction), gt.as_deref(), in_view)
        }
        None => build_panels(scene, scene.prediction, scene.ground_truth, in_view),
    };

    let mut views: Vec<TitledView> = Vec::new();
    if let Some(cam) = &scene.camera {
        let (w, h) = (cam.image_size.width as f64, cam.image_size.height as f64);
        let scale = f64::from(PANEL_W) / w;
        let height = ((h * scale).round() as u32).clamp(CAMERA_H_RANGE.0, CAMERA_H_RANGE.1);
        let intrinsics = cam.intrinsics.scaled(scale, f64::from(height) / h);
        views.push((
            "camera view",
            View {
                cam_from_world: cam.cam_from_world,
                intrinsics,
                width: PANEL_W,
                height,
            },
            &panels,
        ));
    }
    let (center, radius) = framing(scene, &overview_panels);
    let azimuth = scene.camera.map_or(-60.0, |c| {
        let f = c.cam_from_world[2]; // camera z axis in world coordinates
        f[1].atan2(f[0]).to_degrees() + ORBIT_AZIMUTH_OFFSET_DEG
    });
    let orbit = orbit_view(
        center,
        radius,
        azimuth,
        ORBIT_ELEVATION_DEG,
        ORBIT_FOV_DEG,
        PANEL_W,
        ORBIT_H,
    );
    views.push(("three-quarter view", orbit, &overview_panels));

    let frustum = scene.camera.and_then(|c| {
        let far = grid_corners(scene)
            .iter()
            .map(|p| transform_point(&c.cam_from_world, *p)[2])
            .fold(0.5, f64::max);
        let (w, h) = (c.image_size.width as f64, c.image_size.height as f64);
        frustum_segments(&c.cam_from_world, &c.intrinsics, w, h, far)
    });

    let title_h = GLYPH_H * TEXT_SCALE + 6;
    let image_col = u32::from(scene.image.is_some());
    let cols = image_col + panels.len() as u32;
    let width = GAP + cols * (PANEL_W + GAP);
    let rows_h: u32 = views.iter().map(|(_, v, _)| title_h + v.height + GAP).sum();
    let mut legend = vec![legend_items(scene.class_names, scene.palette_rgb, 1)];
    if scene.ground_truth.is_some() {
        legend.push(legend_items(&DIFF_CLASS_NAMES, &DIFF_PALETTE_RGB, 1));
    }
    let legend_lines: Vec<Vec<(String, [u8; 3])>> = legend
        .into_iter()
        .flat_map(|items| wrap(items, width - 2 * GAP))
        .collect();
    let line_h = GLYPH_H * TEXT_SCALE + 8;
    let height = GAP + rows_h + legend_lines.len() as u32 * line_h + GAP;
    let mut fig = RgbImage::from_pixel(width, height, Rgb(FIGURE_BG));

    let mut y = GAP;
    for (row, (view_name, view, panels)) in views.iter().enumerate() {
        if row == 0
            && let Some(img) = scene.image
        {
            draw_text(&mut fig, GAP, y, "input image", TEXT_SCALE, TEXT_RGB);
            // Fit inside the panel keeping the image's aspect ratio (the camera view has the camera's aspect,
            // so with a camera the image fills it exactly).
            let scale = (f64::from(PANEL_W) / f64::from(img.width().max(1)))
                .min(f64::from(view.height) / f64::from(img.height().max(1)));
            let (w, h) = (
                ((f64::from(img.width()) * scale).round() as u32).clamp(1, PANEL_W),
                ((f64::from(img.height()) * scale).round() as u32).clamp(1, view.height),
            );
            let resized = imageops::resize(img, w, h, imageops::FilterType::Triangle);
            let (dx, dy) = ((PANEL_W - w) / 2, (view.height - h) / 2);
            imageops::replace(
                &mut fig,
                &resized,
                i64::from(GAP + dx),
                i64::from(y + title_h + dy),
            );
        }
        for (i, (panel_name, mesh)) in panels.iter().enumerate() {
            let x = GAP + (image_col + i as u32) * (PANEL_W + GAP);
            draw_text(&mut fig, x, y, panel_name, TEXT_SCALE, TEXT_RGB);
            let sub_x = x + text_width(panel_name, TEXT_SCALE) + 3 * TEXT_SCALE;
            let sub_y = y + (TEXT_SCALE - 1) * GLYPH_H;
            draw_text(&mut fig, sub_x, sub_y, view_name, 1, SUBTITLE_RGB);
            let mut img = render_mesh(mesh, view, PANEL_BG);
            if row > 0
                && let Some(segs) = &frustum
            {
                draw_segments(&mut img, view, segs, FRUSTUM_RGB);
            }
            imageops::replace(&mut fig, &img, i64::from(x), i64::from(y + title_h));
        }
        y += title_h + view.height + GAP;
    }
    for line in legend_lines {
        let mut x = GAP;
        for (name, rgb) in line {
            let sw = GLYPH_H * TEXT_SCALE;
            for dy in 0..sw {
                for dx in 0..sw {
                    fig.put_pixel(x + dx, y + dy, Rgb(rgb));
                }
            }
            draw_text(&mut fig, x + sw + 4, y, &name, TEXT_SCALE, TEXT_RGB);
            x += item_width(&name);
        }
        y += line_h;
    }
    fig
}

/// The meshes of one row of panels: ground truth, prediction and difference when the ground truth is given,
/// the prediction alone otherwise.
fn build_panels(
    scene: &SceneExport,
    prediction: &[u8],
    ground_truth: Option<&[u8]>,
    in_view: Option<&[bool]>,
) -> Vec<(&'static str, VoxelMesh)> {
    let grid = &scene.grid;
    let Some(gt) = ground_truth else {
        return vec![(
            "prediction",
            build_mesh(grid, prediction, scene.palette_rgb, in_view),
        )];
    };
    // MonoScene's NYU vis hides predictions where the ground truth is 255 (outside the room).
    let masked: Vec<u8> = prediction
        .iter()
        .zip(gt)
        .map(|(&p, &g)| if g == IGNORE_LABEL { IGNORE_LABEL } else { p })
        .collect();
    vec![
        (
            "ground truth",
            build_mesh(grid, gt, scene.palette_rgb, in_view),
        ),
        (
            "prediction",
            build_mesh(grid, &masked, scene.palette_rgb, in_view),
        ),
        (
            "difference",
            build_mesh(
                grid,
                &difference_labels(prediction, gt),
                &DIFF_PALETTE_RGB,
                None,
            ),
        ),
    ]
}

/// Legend entries for labels `first..` of a palette.
fn legend_items(names: &[&str], palette: &[[u8; 3]], first: usize) -> Vec<(String, [u8; 3])> {
    names
        .iter()
        .zip(palette)
        .skip(first)
        .map(|(n, c)| (n.to_string(), *c))
        .collect()
}

/// Horizontal space one legend entry takes: swatch, gap, text, gap.
fn item_width(name: &str) -> u32 {
    GLYPH_H * TEXT_SCALE + 4 + text_width(name, TEXT_SCALE) + 16
}

/// Splits legend entries into lines no wider than `max_w`.
fn wrap(items: Vec<(String, [u8; 3])>, max_w: u32) -> Vec<Vec<(String, [u8; 3])>> {
    let mut lines: Vec<Vec<(String, [u8; 3])>> = vec![Vec::new()];
    let mut used = 0;
    for item in items {
        let w = item_width(&item.0);
        if used + w > max_w && !lines.last().is_some_and(Vec::is_empty) {
            lines.push(Vec::new());
            used = 0;
        }
        used += w;
        if let Some(line) = lines.last_mut() {
            line.push(item);
        }
    }
    lines.retain(|l| !l.is_empty());
    lines
}

/// The 8 corners of the grid's box, world metres.
fn grid_corners(scene: &SceneExport) -> Vec<[f64; 3]> {
    let size = scene.grid.scene_size_m();
    (0..8)
        .map(|k| {
            std::array::from_fn(|a| {
                f64::from(scene.grid.origin_m[a]) + f64::from(((k >> a) & 1) as f32 * size[a])
            })
        })
        .collect()
}

/// Centre and radius that frame the drawn voxels of every panel (the whole grid when nothing is drawn).
fn framing(scene: &SceneExport, panels: &[(&str, VoxelMesh)]) -> ([f64; 3], f64) {
    let bounds = panels
        .iter()
        .filter_map(|(_, m)| m.bounds())
        .reduce(|(alo, ahi), (blo, bhi)| {
            (
                std::array::from_fn(|a| alo[a].min(blo[a])),
                std::array::from_fn(|a| ahi[a].max(bhi[a])),
            )
        });
    let (lo, hi): ([f64; 3], [f64; 3]) = match bounds {
        Some((lo, hi)) => (lo.map(f64::from), hi.map(f64::from)),
        None => {
            let c = grid_corners(scene);
            (c[0], c[7])
        }
    };
    let center = std::array::from_fn(|a| (lo[a] + hi[a]) / 2.0);
    let radius = (0..3).map(|a| (hi[a] - lo[a]).powi(2)).sum::<f64>().sqrt() / 2.0;
    (center, radius)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each case of the difference rule, one voxel each.
    #[test]
    fn difference_cases() {
        let pred = [0, 3, 3, 0, 2, 7, 255];
        let gt = [0, 3, 0, 5, 4, 255, 0];
        assert_eq!(difference_labels(&pred, &gt), vec![0, 1, 3, 4, 2, 255, 0]);
    }

    #[test]
    fn legend_wraps_to_the_width() {
        let items: Vec<(String, [u8; 3])> =
            (0..10).map(|i| (format!("class {i}"), [0, 0, 0])).collect();
        let w = item_width("class 0");
        let lines = wrap(items, 3 * w + 1);
        assert_eq!(
            lines.iter().map(Vec::len).collect::<Vec<_>>(),
            vec![3, 3, 3, 1]
        );
    }
}
