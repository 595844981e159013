//! Offscreen software rendering of a [`VoxelMesh`]: pinhole views, flat Lambert shading, a depth buffer,
//! and 3D line segments (the camera frustum). Pure Rust, row bands in parallel with rayon.
//!
//! Views use the dataset cameras' convention (x right, y down, z forward, `u = fx·x/z + cx`), so the
//! "camera view" is exactly the input camera and the orbit views are built by [`look_at`].

use image::{Rgb, RgbImage};
use rayon::prelude::*;

use super::mesh::VoxelMesh;
use ssc_core::camera::{Intrinsics, inverse_4x4, transform_point};

/// Triangles closer than this to the camera plane are clipped (metres).
const NEAR_M: f64 = 0.02;
/// Ambient share of the Lambert shading, so faces turned away from the light stay readable.
const AMBIENT: f64 = 0.35;
/// Rows per parallel band.
const BAND_ROWS: usize = 16;

/// A pinhole view: pose, intrinsics and image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// World → camera transform.
    pub cam_from_world: [[f64; 4]; 4],
    /// Intrinsics in pixels of this view's image.
    pub intrinsics: Intrinsics,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

/// The rigid `cam_from_world` of a camera at `eye_m` looking at `target_m`, with world `up` pointing up in the
/// image (camera x = forward × up, y = forward × x, i.e. down).
///
/// # Panics
/// If `forward` is parallel to `up` (callers keep the elevation below 90°).
pub fn look_at(eye_m: [f64; 3], target_m: [f64; 3], up: [f64; 3]) -> [[f64; 4]; 4] {
    let z = normalize(sub(target_m, eye_m));
    let x = normalize(cross(z, up));
    let y = cross(z, x);
    let row = |r: [f64; 3]| [r[0], r[1], r[2], -dot(r, eye_m)];
    [row(x), row(y), row(z), [0.0, 0.0, 0.0, 1.0]]
}

/// An orbit view of the sphere (`center_m`, `radius_m`): azimuth about world z (0 = looking along +x),
/// elevation above the horizon (looking down), vertical field of view `fov_deg`, distance chosen so that the
/// sphere fits.
pub fn orbit_view(
    center_m: [f64; 3],
    radius_m: f64,
    azimuth_deg: f64,
    elevation_deg: f64,
    fov_deg: f64,
    width: u32,
    height: u32,
) -> View {
    let (az, el) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    let dir = [el.cos() * az.cos(), el.cos() * az.sin(), -el.sin()];
    let half = (fov_deg.to_radians() / 2.0).tan();
    let focal = f64::from(width.min(height)) / 2.0 / half;
    let dist = radius_m.max(1e-3) / (half.atan().sin()) * 1.02;
    let eye = std::array::from_fn(|a| center_m[a] - dir[a] * dist);
    View {
        cam_from_world: look_at(eye, center_m, [0.0, 0.0, 1.0]),
        intrinsics: Intrinsics {
            fx: focal,
            fy: focal,
            cx: f64::from(width) / 2.0,
            cy: f64::from(height) / 2.0,
        },
        width,
        height,
    }
}

/// A screen-space triangle: `(x, y, 1/z)` per vertex and its shaded colour.
struct ScreenTri {
    v: [[f64; 3]; 3],
    rgb: [u8; 3],
    rows: (usize, usize),
}

/// Renders `mesh` from `view` over `background`: near-plane clipping, back-face culling, flat Lambert shading
/// with a light slightly above-left of the camera, nearest surface wins.
pub fn render_mesh(mesh: &VoxelMesh, view: &View, background: [u8; 3]) -> RgbImage {
    let (w, h) = (view.width as usize, view.height as usize);
    let light = normalize([-0.35, -0.6, -1.0]);
    let k = &view.intrinsics;
    let cam: Vec<[f64; 3]> = mesh
        .positions
        .iter()
        .map(|p| transform_point(&view.cam_from_world, p.map(f64::from)))
        .collect();
    let rot = |n: [f32; 3]| -> [f64; 3] {
        std::array::from_fn(|r| {
            (0..3)
                .map(|c| view.cam_from_world[r][c] * f64::from(n[c]))
                .sum()
        })
    };
    let mut tris = Vec::new();
    for t in mesh.indices.chunks_exact(3) {
        let p = [cam[t[0] as usize], cam[t[1] as usize], cam[t[2] as usize]];
        let n = rot(mesh.normals[t[0] as usize]);
        if dot(n, p[0]) >= 0.0 {
            continue; // back face: its outward normal points away from the camera
        }
        let shade = AMBIENT + (1.0 - AMBIENT) * dot(n, light).max(0.0);
        let rgb =
            mesh.colors_rgb[t[0] as usize].map(|c| (f64::from(c) * shade).round().min(255.0) as u8);
        let poly = clip_near(&p);
        let scr: Vec<[f64; 3]> = poly
            .iter()
            .map(|q| {
                [
                    q[0] * k.fx / q[2] + k.cx,
                    q[1] * k.fy / q[2] + k.cy,
                    1.0 / q[2],
                ]
            })
            .collect();
        for i in 1..scr.len().saturating_sub(1) {
            let v = [scr[0], scr[i], scr[i + 1]];
            let y_min = v
                .iter()
                .map(|q| q[1])
                .fold(f64::INFINITY, f64::min)
                .floor()
                .max(0.0);
            let y_max = v
                .iter()
                .map(|q| q[1])
                .fold(f64::NEG_INFINITY, f64::max)
                .ceil()
                .min(h as f64);
            if y_max <= y_min {
                continue;
            }
            tris.push(ScreenTri {
                v,
                rgb,
                rows: (y_min as usize, y_max as usize),
            });
        }
    }
    let n_bands = h.div_ceil(BAND_ROWS);
    let mut bins: Vec<Vec<usize>> = vec![Vec::new(); n_bands];
    for (i, t) in tris.iter().enumerate() {
        for bin in &mut bins[t.rows.0 / BAND_ROWS..t.rows.1.div_ceil(BAND_ROWS).min(n_bands)] {
            bin.push(i);
        }
    }
    let mut pixels = vec![0u8; w * h * 3];
    pixels
        .par_chunks_mut(w * 3 * BAND_ROWS)
        .zip(bins.par_iter())
        .enumerate()
        .for_each(|(b, (band, bin))| {
            let y0 = b * BAND_ROWS;
            let rows = band.len() / (w * 3);
            let mut depth = vec![0.0f64; w * rows];
            for px in band.chunks_exact_mut(3) {
                px.copy_from_slice(&background);
            }
            for &ti in bin {
                raster_tri(&tris[ti], y0, rows, w, &mut depth, band);
            }
        });
    RgbImage::from_raw(view.width, view.height, pixels).expect("buffer sized width·height·3")
}

/// Fills `t` into the band of `rows` rows starting at image row `y0`; `depth` holds 1/z (larger = nearer).
fn raster_tri(t: &ScreenTri, y0: usize, rows: usize, w: usize, depth: &mut [f64], band: &mut [u8]) {
    let [a, b, c] = t.v;
    let area = edge(a, b, c);
    if area.abs() < 1e-12 {
        return;
    }
    let x_min = a[0].min(b[0]).min(c[0]).floor().max(0.0) as usize;
    let x_max = (a[0].max(b[0]).max(c[0]).ceil().max(0.0) as usize).min(w);
    let r0 = t.rows.0.max(y0);
    let r1 = t.rows.1.min(y0 + rows);
    for y in r0..r1 {
        let py = y as f64 + 0.5;
        for x in x_min..x_max {
            let p = [x as f64 + 0.5, py, 0.0];
            let (w0, w1, w2) = (
                edge(b, c, p) / area,
                edge(c, a, p) / area,
                edge(a, b, p) / area,
            );
            if w0 < 0.0 || w1 < 0.0 || w2 < 0.0 {
                continue;
            }
            let inv_z = w0 * a[2] + w1 * b[2] + w2 * c[2];
            let i = (y - y0) * w + x;
            if inv_z > depth[i] {
                depth[i] = inv_z;
                band[i * 3..i * 3 + 3].copy_from_slice(&t.rgb);
            }
        }
    }
}

/// Twice the signed area of `(a, b, p)` in screen space.
fn edge(a: [f64; 3], b: [f64; 3], p: [f64; 3]) -> f64 {
    (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])
}

/// Sutherland–Hodgman clip of a camera-space triangle against `z >= NEAR_M` (0, 3 or 4 vertices out).
fn clip_near(p: &[[f64; 3]; 3]) -> Vec<[f64; 3]> {
    let mut out = Vec::with_capacity(4);
    for i in 0..3 {
        let (a, b) = (p[i], p[(i + 1) % 3]);
        let (ina, inb) = (a[2] >= NEAR_M, b[2] >= NEAR_M);
        if ina {
            out.push(a);
        }
        if ina != inb {
            let t = (NEAR_M - a[2]) / (b[2] - a[2]);
            out.push(std::array::from_fn(|k| a[k] + t * (b[k] - a[k])));
        }
    }
    out
}

/// Draws 3D segments (world metres) on top of `img` (no depth test), `thickness_px` wide, clipped at the near
/// plane and the image border.
pub fn draw_segments(
    img: &mut RgbImage,
    view: &View,
    segments: &[([f64; 3], [f64; 3])],
    rgb: [u8; 3],
) {
    let k = &view.intrinsics;
    for (a, b) in segments {
        let (mut a, mut b) = (
            transform_point(&view.cam_from_world, *a),
            transform_point(&view.cam_from_world, *b),
        );
        if a[2] < NEAR_M && b[2] < NEAR_M {
            continue;
        }
        let clip = |p: [f64; 3], q: [f64; 3]| -> [f64; 3] {
            if p[2] >= NEAR_M {
                return p;
            }
            let t = (NEAR_M - p[2]) / (q[2] - p[2]);
            std::array::from_fn(|i| p[i] + t * (q[i] - p[i]))
        };
        (a, b) = (clip(a, b), clip(b, a));
        let pa = [a[0] * k.fx / a[2] + k.cx, a[1] * k.fy / a[2] + k.cy];
        let pb = [b[0] * k.fx / b[2] + k.cx, b[1] * k.fy / b[2] + k.cy];
        let steps =
            ((pb[0] - pa[0]).abs().max((pb[1] - pa[1]).abs()).ceil() as usize).clamp(1, 20_000);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (x, y) = (pa[0] + t * (pb[0] - pa[0]), pa[1] + t * (pb[1] - pa[1]));
            for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                let (px, py) = ((x + dx - 0.5).floor(), (y + dy - 0.5).floor());
                if px >= 0.0 && py >= 0.0 && (px as u32) < img.width() && (py as u32) < img.height()
                {
                    img.put_pixel(px as u32, py as u32, Rgb(rgb));
                }
            }
        }
    }
}

/// The 8 edges of a camera's viewing pyramid out to `depth_m`: apex to the 4 image corners, and the far
/// rectangle. `None` if the pose is singular.
pub fn frustum_segments(
    cam_from_world: &[[f64; 4]; 4],
    intrinsics: &Intrinsics,
    width: f64,
    height: f64,
    depth_m: f64,
) -> Option<Vec<([f64; 3], [f64; 3])>> {
    let world_from_cam = inverse_4x4(cam_from_world)?;
    let apex = transform_point(&world_from_cam, [0.0; 3]);
    let corners: Vec<[f64; 3]> = [[0.0, 0.0], [width, 0.0], [width, height], [0.0, height]]
        .iter()
        .map(|&uv| transform_point(&world_from_cam, intrinsics.unproject(uv, depth_m)))
        .collect();
    let mut segs: Vec<_> = corners.iter().map(|&c| (apex, c)).collect();
    segs.extend((0..4).map(|i| (corners[i], corners[(i + 1) % 4])));
    Some(segs)
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    assert!(n > 0.0, "cannot normalise a zero vector");
    a.map(|v| v / n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::build_mesh;
    use ssc_core::camera::IDENTITY_4X4;
    use ssc_core::grid::VoxelGrid;

    /// A 1 m cube centred 3 m ahead of a 64×64 camera with f = 32: its front face spans x, y ∈ [−0.5, 0.5] at
    /// z = 2.5, i.e. u ∈ 32 ± 0.5·32/2.5 = [25.6, 38.4]. Pixels 26..=37 are covered, 25 and 38 are not.
    /// The front face's normal is −z, towards the camera; the light comes from above-left (−x, −y, −z), so its
    /// shade is AMBIENT + 0.65·(1/|l|) with |l| = √(0.35² + 0.6² + 1) = 1.2176: 0.35 + 0.65·0.8213 = 0.8838,
    /// so 200 → 176.8 → 177.
    #[test]
    fn cube_in_front_of_the_camera() {
        let grid = VoxelGrid::new([1, 1, 1], 1.0, [-0.5, -0.5, 2.5]);
        let mesh = build_mesh(&grid, &[1], &[[0; 3], [200, 200, 200]], None);
        let view = View {
            cam_from_world: IDENTITY_4X4,
            intrinsics: Intrinsics {
                fx: 32.0,
                fy: 32.0,
                cx: 32.0,
                cy: 32.0,
            },
            width: 64,
            height: 64,
        };
        let img = render_mesh(&mesh, &view, [0, 0, 0]);
        let row: Vec<u8> = (0..64).map(|x| img.get_pixel(x, 32).0[0]).collect();
        assert!((26..=37).all(|x| row[x] > 0), "{row:?}");
        assert_eq!((row[25], row[38]), (0, 0));
        let l = normalize([-0.35, -0.6, -1.0]);
        let expected = (200.0 * (AMBIENT + (1.0 - AMBIENT) * -l[2])).round() as u8;
        assert_eq!((row[32], expected), (177, 177));
    }

    /// Occlusion: a red voxel in front of a blue one hides it where they overlap.
    #[test]
    fn nearer_surface_wins() {
        let grid = VoxelGrid::new([1, 1, 2], 1.0, [-0.5, -0.5, 2.0]);
        let mesh = build_mesh(&grid, &[1, 2], &[[0; 3], [255, 0, 0], [0, 0, 255]], None);
        let view = View {
            cam_from_world: IDENTITY_4X4,
            intrinsics: Intrinsics {
                fx: 32.0,
                fy: 32.0,
                cx: 32.0,
                cy: 32.0,
            },
            width: 64,
            height: 64,
        };
        let img = render_mesh(&mesh, &view, [0, 0, 0]);
        let centre = img.get_pixel(32, 32).0;
        assert!(centre[0] > 0 && centre[2] == 0, "{centre:?}");
    }

    /// look_at from (0, -5, 0) towards the origin, z up: forward = +y, right = +x, down = −z.
    #[test]
    fn look_at_axes() {
        let m = look_at([0.0, -5.0, 0.0], [0.0; 3], [0.0, 0.0, 1.0]);
        assert_eq!(transform_point(&m, [0.0, 0.0, 0.0]), [0.0, 0.0, 5.0]);
        let p = transform_point(&m, [1.0, 0.0, 2.0]);
        assert!(
            (p[0] - 1.0).abs() < 1e-12 && (p[1] + 2.0).abs() < 1e-12 && (p[2] - 5.0).abs() < 1e-12
        );
    }

    #[test]
    fn frustum_edges_reach_the_image_corners() {
        let k = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 50.0,
            cy: 40.0,
        };
        let segs = frustum_segments(&IDENTITY_4X4, &k, 100.0, 80.0, 2.0).unwrap();
        assert_eq!(segs.len(), 8);
        // Corner (0, 0) at depth 2: x = (0 − 50)·2/100 = −1, y = (0 − 40)·2/100 = −0.8.
        assert_eq!(segs[0], ([0.0; 3], [-1.0, -0.8, 2.0]));
        let mut img = RgbImage::new(64, 64);
        let view = orbit_view([0.0, 0.0, 1.0], 2.0, 0.0, 30.0, 50.0, 64, 64);
        draw_segments(&mut img, &view, &segs, [255, 255, 0]);
        assert!(img.pixels().filter(|p| p.0 == [255, 255, 0]).count() > 50);
    }
}
