//! Ray-casting renderer: one ray per pixel through a pinhole camera, Lambertian shading with shadowed lights and
//! a hemispherical ambient term, procedural textures, a sky gradient, and the z-depth of the same rays.
//!
//! Rays go through pixel *centres* at integer coordinates, `dir_cam = ((u - cx)/fx, (v - cy)/fy, 1)`, the exact
//! inverse of the projection `u = fx·x/z + cx` used by vox2pix and by the depth back-projection of
//! `docs/data-formats.md` §1f. The direction is left with `z = 1` in the camera frame, so the hit parameter *is* the
//! camera depth written to the depth map.

use glam::{Mat3, Vec3};
use image::RgbImage;
use rayon::prelude::*;

use super::noise::hash_u32;
use super::scene::{Light, Scene};

/// Offset of shadow-ray origins along the normal, in metres (keeps them off their own surface).
const SHADOW_BIAS_M: f32 = 2e-3;
/// Amplitude of the per-pixel sensor noise, in 8-bit steps.
const SENSOR_NOISE_LEVELS: f32 = 3.0;

/// A pinhole camera: intrinsics, image size and its pose in the world (camera frame x right, y down, z forward).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinholeCamera {
    /// Rotation taking camera-frame vectors to the world frame (its columns are the camera axes in the world).
    pub world_from_cam: Mat3,
    /// Camera centre in the world frame.
    pub position_m: Vec3,
    /// Focal length along x, in pixels.
    pub fx: f32,
    /// Focal length along y, in pixels.
    pub fy: f32,
    /// Principal point x, in pixels.
    pub cx: f32,
    /// Principal point y, in pixels.
    pub cy: f32,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
}

impl PinholeCamera {
    /// The world-frame ray direction of pixel `(u, v)`, with unit camera depth.
    pub fn ray_dir(&self, u: f32, v: f32) -> Vec3 {
        self.world_from_cam * Vec3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0)
    }

    /// The same camera for an image scaled by `scale`: every intrinsic entry multiplied, the convention of
    /// [`ssc_core::camera::Intrinsics::scaled`], so readers that scale K the same way see a consistent camera.
    pub fn scaled(&self, scale: f32) -> PinholeCamera {
        let width = ((self.width as f32 * scale).round() as u32).max(1);
        let height = ((self.height as f32 * scale).round() as u32).max(1);
        PinholeCamera {
            fx: self.fx * scale,
            fy: self.fy * scale,
            cx: self.cx * scale,
            cy: self.cy * scale,
            width,
            height,
            ..*self
        }
    }
}

/// A rendered view: the 8-bit sRGB image and the camera depth of every pixel (0 where the ray hit nothing or
/// went further than the render's `max_depth_m`).
#[derive(Clone, Debug)]
pub struct RenderedView {
    /// sRGB image.
    pub rgb: RgbImage,
    /// Camera depth in metres, row-major `height × width`; 0 = no depth.
    pub depth_m: Vec<f32>,
}

/// Renders `scene` from `camera`. Depths beyond `max_depth_m` are written as 0 (the pixel is still shaded).
/// `noise_seed` drives the sensor noise; the output does not depend on the thread count.
pub fn render(
    scene: &Scene,
    camera: &PinholeCamera,
    max_depth_m: f32,
    noise_seed: u32,
) -> RenderedView {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut depth_m = vec![0f32; w * h];
    rgb.par_chunks_mut(w * 3)
        .zip(depth_m.par_chunks_mut(w))
        .enumerate()
        .for_each(|(v, (row, drow))| {
            for u in 0..w {
                let d = camera.ray_dir(u as f32, v as f32);
                let (color, depth) = shade_ray(scene, camera.position_m, d);
                drow[u] = if depth > 0.0 && depth <= max_depth_m {
                    depth
                } else {
                    0.0
                };
                let pix = hash_u32(noise_seed ^ hash_u32((v * w + u) as u32));
                for c in 0..3 {
                    let noise = ((pix >> (8 * c)) & 0xff) as f32 / 255.0 - 0.5;
                    let srgb =
                        color[c].max(0.0).powf(1.0 / 2.2) * 255.0 + noise * SENSOR_NOISE_LEVELS;
                    row[u * 3 + c] = srgb.round().clamp(0.0, 255.0) as u8;
                }
            }
        });
    let rgb = RgbImage::from_raw(camera.width, camera.height, rgb)
        .expect("buffer has width*height*3 bytes");
    RenderedView { rgb, depth_m }
}

/// The tone-mapped linear colour and camera depth (0 = miss) of one camera ray.
fn shade_ray(scene: &Scene, origin: Vec3, d: Vec3) -> (Vec3, f32) {
    let light = &scene.lighting;
    let Some(hit) = scene.bvh.closest(&scene.shapes, origin, d, f32::INFINITY) else {
        let elevation = (d.z / d.length()).clamp(0.0, 1.0).sqrt();
        return (light.sky_horizon.lerp(light.sky_zenith, elevation), 0.0);
    };
    let prim = &scene.primitives[hit.index];
    let (unit, normal_local) = prim.shape.texture_frame(&hit.hit);
    let surface = prim.material.surface(hit.hit.local_m, unit, normal_local);
    let n = hit.hit.normal;
    let p = origin + hit.hit.t * d;
    let lift = p + n * SHADOW_BIAS_M;
    let mut irradiance = light.ambient_down.lerp(light.ambient_up, 0.5 + 0.5 * n.z);
    for l in &light.lights {
        match *l {
            Light::Point {
                position_m,
                intensity,
                shadows,
            } => {
                let to_l = position_m - lift;
                let dist2 = to_l.length_squared();
                let ndl = n.dot(to_l) / dist2.sqrt();
                if ndl > 0.0 && !(shadows && scene.bvh.occluded(&scene.shapes, lift, to_l, 1.0)) {
                    irradiance += intensity * ndl / (1.0 + dist2);
                }
            }
            Light::Directional {
                toward_light,
                intensity,
            } => {
                let ndl = n.dot(toward_light);
                if ndl > 0.0
                    && !scene
                        .bvh
                        .occluded(&scene.shapes, lift, toward_light, f32::INFINITY)
                {
                    irradiance += intensity * ndl;
                }
            }
        }
    }
    let radiance = (surface.albedo * irradiance + surface.emission) * light.exposure;
    // Filmic-ish roll-off keeps bright windows and sunlit walls from clipping hard.
    let mapped = Vec3::ONE - (-radiance).exp();
    (mapped, hit.hit.t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Shape;
    use crate::material::{Material, Pattern};
    use crate::scene::{Lighting, Primitive};

    fn wall_scene() -> Scene {
        let wall = Primitive {
            shape: Shape::Box {
                center_m: Vec3::new(0.0, 0.0, 3.05),
                half_m: Vec3::new(5.0, 5.0, 0.05),
                yaw_rad: 0.0,
            },
            label: 3,
            material: Material::new(Pattern::Paint, Vec3::splat(0.7), Vec3::ZERO, 1),
        };
        let lighting = Lighting {
            lights: vec![],
            ambient_up: Vec3::ONE,
            ambient_down: Vec3::ONE,
            sky_horizon: Vec3::ZERO,
            sky_zenith: Vec3::ZERO,
            exposure: 1.0,
        };
        Scene::new(vec![wall], lighting)
    }

    /// A plane at z = 3 in front of an identity camera: every pixel has depth 3 (the ray's z is 1 per unit t).
    #[test]
    fn depth_is_camera_z() {
        let cam = PinholeCamera {
            world_from_cam: Mat3::IDENTITY,
            position_m: Vec3::ZERO,
            fx: 50.0,
            fy: 50.0,
            cx: 15.5,
            cy: 11.5,
            width: 32,
            height: 24,
        };
        let view = render(&wall_scene(), &cam, 100.0, 0);
        assert!(view.depth_m.iter().all(|&d| (d - 3.0).abs() < 1e-4));
        let limited = render(&wall_scene(), &cam, 2.0, 0);
        assert!(limited.depth_m.iter().all(|&d| d == 0.0));
    }

    /// Scaling by 0.5 halves the size and every intrinsic: cx 319.5 becomes 159.75.
    #[test]
    fn scaled_camera_keeps_centre() {
        let cam = PinholeCamera {
            world_from_cam: Mat3::IDENTITY,
            position_m: Vec3::ZERO,
            fx: 500.0,
            fy: 500.0,
            cx: 319.5,
            cy: 239.5,
            width: 640,
            height: 480,
        };
        let s = cam.scaled(0.5);
        assert_eq!((s.width, s.height), (320, 240));
        assert!((s.cx - 159.75).abs() < 1e-6 && (s.fx - 250.0).abs() < 1e-6);
    }
}
