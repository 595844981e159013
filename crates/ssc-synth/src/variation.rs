//! Randomised cameras, lighting and textures, so that synthetic scenes look like photos from many cameras
//! rather than from NYU's Kinect or KITTI's one rig.
//!
//! A [`Variation`] says what is randomised; everything is drawn deterministically from the scene's seed. The
//! camera *pose* (height, pitch, roll) is drawn in the generator's own stream with the ranges of
//! [`PoseRanges`], the same number of draws whatever the ranges, so a room or street is the same with either
//! camera. Intrinsics, image size, lighting and textures come from a second stream ([`variation_rng`]) drawn
//! after the scene, so [`Variation::NONE`] gives exactly the scenes of the dataset's fixed camera.
//!
//! # Ranges (uniform unless stated)
//! Indoor ([`ROOM_POSE`], [`ROOM_INTRINSICS`]); NYU's own camera is [`NYU_POSE`] at NYU's intrinsics:
//! | quantity | random | NYU camera |
//! |---|---|---|
//! | horizontal field of view | 40°–75° (f = 995 px on 741 px is 41°; phones 65°–75°) | 63.3° |
//! | fy / fx | 0.99–1.01 | 1 |
//! | principal point offset from the image centre | ±3 % of each side | 0 |
//! | image aspect (width / height) | 1.25–1.80 (5:4 to 16:9; Middlebury 1.48) | 4:3 |
//! | image width at `--scale 1` | 560–800 px, height = width / aspect | 640 × 480 |
//! | camera height above the floor | 0.8–1.8 m (robot or table to raised phone) | 1.05–1.6 m |
//! | pitch (up positive) | −35° – +5° | −28.6° – −4.6° |
//! | roll | ±6° | ±1.7° |
//!
//! Outdoor ([`STREET_POSE`], [`STREET_INTRINSICS`]): field of view 70°–95° (KITTI 81°), fy / fx 0.99–1.01,
//! principal point ±3 % of the width and ±5 % of the height, camera 0.35 m lower to 0.25 m higher than KITTI's
//! (1.3–1.9 m above the road), pitch ±3°, roll ±2°. The image stays KITTI's 1241 × 376: SemanticKITTI models
//! see the top-left 1220 × 370 crop, and a dash camera's view is cropped to that strip anyway.
//!
//! Appearance ([`APPEARANCE`]): every light's intensity × 0.5–1.6 and tinted by a colour temperature between
//! warm (1, 0.8, 0.6) and cool (0.85, 0.92, 1) with ±5 % per channel; ambient light × 0.4–2.0; exposure ×
//! 0.75–1.35; indoor lamps move anywhere over the room at 0.6 m up to 0.15 m under the ceiling (the light's
//! direction); the sun's elevation is redrawn in 7°–75° at any azimuth; every material's texture is scaled by
//! 0.5–2.0 (pattern size) and its contrast by 0.5–1.6 (deviation from its base colour).

use glam::{Mat3, Vec3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::furniture::uni;
use super::scene::{Light, Lighting, Primitive};

/// What a scene randomises beyond its layout.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Variation {
    /// Random intrinsics, image size and a wider range of camera poses (module docs), instead of the
    /// dataset's own camera.
    pub camera: bool,
    /// Random light intensity, colour, direction and ambient level, texture scale and contrast.
    pub appearance: bool,
    /// With `camera`: the horizontal field of view's range in degrees, instead of the generator's (indoor
    /// 40°–75°, outdoor 70°–95°). It is drawn with the same one number as the default range, so every other
    /// draw of a scene stays as it was.
    pub hfov_deg: Option<[f32; 2]>,
}

impl Variation {
    /// The dataset's own camera and the generators' lighting: the scenes `monomrn synth` always wrote.
    pub const NONE: Variation = Variation {
        camera: false,
        appearance: false,
        hfov_deg: None,
    };
    /// Everything randomised.
    pub const ALL: Variation = Variation {
        camera: true,
        appearance: true,
        hfov_deg: None,
    };

    /// The intrinsics ranges of a random camera: `generator`'s, with this variation's field of view.
    pub fn intrinsics(&self, generator: IntrinsicsRanges) -> IntrinsicsRanges {
        IntrinsicsRanges {
            hfov_deg: self.hfov_deg.unwrap_or(generator.hfov_deg),
            ..generator
        }
    }
}

/// Ranges of a camera's pose, drawn in the scene generator's stream.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseRanges {
    /// Camera centre height: metres above the floor (indoor) or offset from the rig's (outdoor).
    pub height_m: [f32; 2],
    /// Pitch, radians, up positive.
    pub pitch_rad: [f32; 2],
    /// Roll, radians.
    pub roll_rad: [f32; 2],
}

/// Ranges of a camera's intrinsics and image size, drawn by [`sample_intrinsics`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntrinsicsRanges {
    /// Horizontal field of view, degrees.
    pub hfov_deg: [f32; 2],
    /// `fy / fx`.
    pub fy_over_fx: [f32; 2],
    /// Principal point offset from the image centre, as a fraction of `[width, height]` (±).
    pub principal_offset: [f32; 2],
    /// Image width / height.
    pub aspect: [f32; 2],
    /// Image width in pixels at scale 1.
    pub width_px: [f32; 2],
}

/// NYU's camera: the human-height poses of the original generator.
pub const NYU_POSE: PoseRanges = PoseRanges {
    height_m: [1.05, 1.6],
    pitch_rad: [-0.5, -0.08],
    roll_rad: [-0.03, 0.03],
};
/// Random indoor poses (module docs).
pub const ROOM_POSE: PoseRanges = PoseRanges {
    height_m: [0.8, 1.8],
    pitch_rad: [-35.0 * DEG, 5.0 * DEG],
    roll_rad: [-6.0 * DEG, 6.0 * DEG],
};
/// Random indoor intrinsics and image sizes (module docs).
pub const ROOM_INTRINSICS: IntrinsicsRanges = IntrinsicsRanges {
    hfov_deg: [40.0, 75.0],
    fy_over_fx: [0.99, 1.01],
    principal_offset: [0.03, 0.03],
    aspect: [1.25, 1.8],
    width_px: [560.0, 800.0],
};
/// KITTI's rig: the camera where KITTI mounts it.
pub const KITTI_POSE: PoseRanges = PoseRanges {
    height_m: [0.0, 0.0],
    pitch_rad: [0.0, 0.0],
    roll_rad: [0.0, 0.0],
};
/// Random outdoor poses, relative to KITTI's rig (module docs).
pub const STREET_POSE: PoseRanges = PoseRanges {
    height_m: [-0.35, 0.25],
    pitch_rad: [-3.0 * DEG, 3.0 * DEG],
    roll_rad: [-2.0 * DEG, 2.0 * DEG],
};
/// Random outdoor intrinsics at KITTI's image size (module docs).
pub const STREET_INTRINSICS: IntrinsicsRanges = IntrinsicsRanges {
    hfov_deg: [70.0, 95.0],
    fy_over_fx: [0.99, 1.01],
    principal_offset: [0.03, 0.05],
    aspect: [1241.0 / 376.0, 1241.0 / 376.0],
    width_px: [1241.0, 1241.0],
};

const DEG: f32 = std::f32::consts::PI / 180.0;

/// Ranges of the appearance randomisation (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AppearanceRanges {
    /// Factor on every light's intensity.
    pub light_gain: [f32; 2],
    /// Per-channel jitter of the light colour (±).
    pub light_tint: f32,
    /// Factor on the ambient terms.
    pub ambient_gain: [f32; 2],
    /// Factor on the exposure.
    pub exposure_gain: [f32; 2],
    /// Lowest height of an indoor lamp above the floor (m).
    pub lamp_height_m: f32,
    /// Smallest distance of a lamp under the ceiling (m).
    pub lamp_below_ceiling_m: f32,
    /// Sun elevation, radians.
    pub sun_elevation_rad: [f32; 2],
    /// Factor on every material's pattern size.
    pub texture_scale: [f32; 2],
    /// Factor on every material's contrast.
    pub texture_contrast: [f32; 2],
}

/// The appearance ranges in use (module docs).
pub const APPEARANCE: AppearanceRanges = AppearanceRanges {
    light_gain: [0.5, 1.6],
    light_tint: 0.05,
    ambient_gain: [0.4, 2.0],
    exposure_gain: [0.75, 1.35],
    lamp_height_m: 0.6,
    lamp_below_ceiling_m: 0.15,
    sun_elevation_rad: [7.0 * DEG, 75.0 * DEG],
    texture_scale: [0.5, 2.0],
    texture_contrast: [0.5, 1.6],
};

/// The stream of scene `index` under `seed` for intrinsics, lighting and textures: its own seed, so no draw
/// of the scene generator's stream ([`crate::dataset::scene_rng`]) moves.
pub fn variation_rng(seed: u64, index: u64) -> ChaCha8Rng {
    /// Separates the variation streams from the generator's (any fixed odd constant).
    const SALT: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ SALT);
    rng.set_stream(index);
    rng
}

/// Camera intrinsics and image size at scale 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SampledIntrinsics {
    /// Focal lengths and principal point, pixels.
    pub fx: f32,
    /// Focal length along y.
    pub fy: f32,
    /// Principal point x.
    pub cx: f32,
    /// Principal point y.
    pub cy: f32,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
}

/// Draws intrinsics and an image size within `ranges`: width, then aspect, field of view, `fy / fx` and the
/// principal point offsets, in that order.
pub fn sample_intrinsics(rng: &mut ChaCha8Rng, ranges: &IntrinsicsRanges) -> SampledIntrinsics {
    let width = uni(rng, ranges.width_px[0], ranges.width_px[1]).round();
    let aspect = uni(rng, ranges.aspect[0], ranges.aspect[1]);
    let height = (width / aspect).round();
    let hfov = uni(rng, ranges.hfov_deg[0], ranges.hfov_deg[1]) * DEG;
    let fx = 0.5 * width / (0.5 * hfov).tan();
    let fy = fx * uni(rng, ranges.fy_over_fx[0], ranges.fy_over_fx[1]);
    let [ou, ov] = ranges.principal_offset;
    let cx = 0.5 * width + width * uni(rng, -ou, ou);
    let cy = 0.5 * height + height * uni(rng, -ov, ov);
    SampledIntrinsics {
        fx,
        fy,
        cx,
        cy,
        width: width as u32,
        height: height as u32,
    }
}

/// The rotation by `pitch` (up positive) and `roll` in a camera's own frame (x right, y down, z forward):
/// `world_from_cam * camera_tilt(..)` tilts a camera about its own axes.
pub fn camera_tilt(pitch: f32, roll: f32) -> Mat3 {
    // A rotation about x by `pitch` turns the forward axis to (0, -sin, cos): toward -y, up in the camera frame.
    Mat3::from_rotation_x(pitch) * Mat3::from_rotation_z(roll)
}

/// A colour temperature tint between warm and cool, jittered per channel by `jitter`.
fn light_colour(rng: &mut ChaCha8Rng, jitter: f32) -> Vec3 {
    let warm = Vec3::new(1.0, 0.8, 0.6);
    let cool = Vec3::new(0.85, 0.92, 1.0);
    let base = warm.lerp(cool, uni(rng, 0.0, 1.0));
    base * Vec3::new(
        uni(rng, 1.0 - jitter, 1.0 + jitter),
        uni(rng, 1.0 - jitter, 1.0 + jitter),
        uni(rng, 1.0 - jitter, 1.0 + jitter),
    )
}

/// Randomises a scene's lighting within [`APPEARANCE`]: light gain and colour, ambient level, exposure; point
/// lights move to random positions in `room` (`[min, max]` corners, metres; `None` leaves them), the sun's
/// direction is redrawn.
pub fn vary_lighting(lighting: &mut Lighting, room: Option<[Vec3; 2]>, rng: &mut ChaCha8Rng) {
    let r = APPEARANCE;
    let gain = uni(rng, r.light_gain[0], r.light_gain[1]);
    let tint = light_colour(rng, r.light_tint);
    for light in &mut lighting.lights {
        match light {
            Light::Point {
                position_m,
                intensity,
                ..
            } => {
                *intensity *= gain * tint;
                if let Some([lo, hi]) = room {
                    let top = (hi.z - r.lamp_below_ceiling_m).max(lo.z + r.lamp_height_m);
                    *position_m = Vec3::new(
                        uni(rng, lo.x + 0.2, hi.x - 0.2),
                        uni(rng, lo.y + 0.2, hi.y - 0.2),
                        uni(rng, lo.z + r.lamp_height_m, top),
                    );
                }
            }
            Light::Directional {
                toward_light,
                intensity,
            } => {
                *intensity *= gain * tint;
                let elevation = uni(rng, r.sun_elevation_rad[0], r.sun_elevation_rad[1]);
                let azimuth = uni(rng, -std::f32::consts::PI, std::f32::consts::PI);
                *toward_light = Vec3::new(
                    elevation.cos() * azimuth.cos(),
                    elevation.cos() * azimuth.sin(),
                    elevation.sin(),
                );
            }
        }
    }
    let ambient = uni(rng, r.ambient_gain[0], r.ambient_gain[1]);
    lighting.ambient_up *= ambient;
    lighting.ambient_down *= ambient;
    lighting.exposure *= uni(rng, r.exposure_gain[0], r.exposure_gain[1]);
}

/// Randomises every material's texture scale and contrast within [`APPEARANCE`], one draw per primitive.
pub fn vary_textures(primitives: &mut [Primitive], rng: &mut ChaCha8Rng) {
    let r = APPEARANCE;
    for p in primitives {
        // Log-uniform scale: halving and doubling are equally likely.
        let [lo, hi] = r.texture_scale.map(f32::ln);
        p.material.texture_scale = uni(rng, lo, hi).exp();
        p.material.contrast = uni(rng, r.texture_contrast[0], r.texture_contrast[1]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 2000 draws of each range stay inside it, and the same stream gives the same cameras.
    #[test]
    fn sampled_intrinsics_stay_in_range_and_repeat() {
        let narrow = Variation {
            hfov_deg: Some([30.0, 75.0]),
            ..Variation::ALL
        };
        let all = [
            ROOM_INTRINSICS,
            STREET_INTRINSICS,
            narrow.intrinsics(ROOM_INTRINSICS),
        ];
        assert_eq!(all[2].hfov_deg, [30.0, 75.0]);
        assert_eq!(Variation::ALL.intrinsics(ROOM_INTRINSICS), ROOM_INTRINSICS);
        for ranges in all {
            let mut rng = variation_rng(3, 1);
            let mut again = variation_rng(3, 1);
            for _ in 0..2000 {
                let k = sample_intrinsics(&mut rng, &ranges);
                assert_eq!(k, sample_intrinsics(&mut again, &ranges));
                let (w, h) = (k.width as f32, k.height as f32);
                assert!(
                    (ranges.width_px[0]..=ranges.width_px[1]).contains(&w),
                    "{k:?}"
                );
                let aspect = w / h;
                assert!(
                    aspect >= ranges.aspect[0] - 0.01 && aspect <= ranges.aspect[1] + 0.01,
                    "{k:?}"
                );
                let hfov = 2.0 * (0.5 * w / k.fx).atan() / DEG;
                assert!(
                    hfov >= ranges.hfov_deg[0] - 0.01 && hfov <= ranges.hfov_deg[1] + 0.01,
                    "{hfov} {k:?}"
                );
                let ratio = k.fy / k.fx;
                assert!((ranges.fy_over_fx[0]..=ranges.fy_over_fx[1]).contains(&ratio));
                assert!((k.cx / w - 0.5).abs() <= ranges.principal_offset[0] + 1e-6);
                assert!((k.cy / h - 0.5).abs() <= ranges.principal_offset[1] + 1e-6);
            }
            assert_ne!(
                sample_intrinsics(&mut variation_rng(3, 2), &ranges),
                sample_intrinsics(&mut variation_rng(3, 1), &ranges)
            );
        }
    }

    /// The tilt pitches the forward axis up (−y in the camera frame) and rolls the right axis about it.
    #[test]
    fn tilt_directions() {
        let t = camera_tilt(0.3, 0.0);
        let fwd = t * Vec3::Z;
        assert!(fwd.y < 0.0 && (fwd.y + 0.3f32.sin()).abs() < 1e-6);
        let r = camera_tilt(0.0, 0.2) * Vec3::X;
        assert!((r.y - 0.2f32.sin()).abs() < 1e-6 && r.z.abs() < 1e-6);
        assert_eq!(camera_tilt(0.0, 0.0), Mat3::IDENTITY);
    }
}
