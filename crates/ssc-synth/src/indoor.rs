//! Indoor scenes in NYUv2 conventions: a furnished room inside SSCNet's 4.8 × 2.88 × 4.8 m grid, seen by a
//! camera near a wall with NYU's intrinsics; its height, pitch and roll are drawn from a
//! [`PoseRanges`] (NYU's human-height poses or the wider random ones of [`crate::variation`]).
//!
//! World frame z-up with the floor at z = 0 (`docs/data-formats.md` §1a); the label grid starts 0.05 m below the
//! floor (SSCNet's `height_belowfloor`). The room is an axis-aligned box `[0, Lx] × [0, Ly] × [0, H]` with 0.1 m
//! walls; voxels inside are empty (0) unless furnished, voxels beyond the walls and ceiling are unknown (255).
//! Furniture stands on the floor, against walls or free, at any yaw, without intersecting (footprints are
//! tested with the separating-axis theorem).

use glam::{Mat3, Vec2, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

mod furnish;
mod room;

use super::furniture::{self as f, raw, uni};
use super::geometry::Shape;
use super::material::{Material, Pattern};
use super::render::PinholeCamera;
use super::scene::{Light, Lighting, Scene, SceneBuilder};
use super::variation::PoseRanges;
use super::voxelize::{Paint, WorldGrid};
use furnish::furnish;
use room::{Footprint, Room};

/// SSCNet's full-resolution grid in world axis order (x, y, z): 240 × 240 × 144 voxels of 0.02 m.
pub const NYU_WORLD_DIMS: [usize; 3] = [240, 240, 144];
/// Full-resolution voxel edge (m).
pub const NYU_VOXEL_M: f32 = 0.02;
/// Depth of the grid's bottom below the floor (SSCNet `height_belowfloor`, m).
pub const NYU_BELOW_FLOOR_M: f32 = 0.05;
/// NYU Kinect intrinsics (MonoScene `cam_k`): fx = fy, cx, cy in pixels, at 640 × 480.
pub const NYU_K: [f32; 3] = [518.8579, 320.0, 240.0];
/// Wall, floor and ceiling thickness (m).
const WALL_M: f32 = 0.1;
/// Free space kept between footprints (m).
const CLEARANCE_M: f32 = 0.04;
/// Half side of the floor square kept free around the camera (m), so that nothing stands right in front of it.
const CAMERA_FREE_M: f32 = 0.8;
/// Placement attempts per furniture item before it is dropped.
const ATTEMPTS: usize = 40;

/// A generated room: the scene, its voxel paint steps, the label grid it paints and the camera.
#[derive(Clone, Debug)]
pub struct IndoorScene {
    /// Primitives and lighting.
    pub scene: Scene,
    /// Voxel paint steps (grid initialised to 255).
    pub paints: Vec<Paint>,
    /// The full-resolution grid (world order x, y, z).
    pub grid: WorldGrid,
    /// The camera at NYU resolution.
    pub camera: PinholeCamera,
    /// The room's interior, `[min, max]` corners in the world frame (m): floor at z = 0, ceiling at the top.
    pub room_m: [Vec3; 2],
}

/// Wall paints, floor and ceiling finishes (linear RGB).
const PAINTS: [[f32; 3]; 7] = [
    [0.8, 0.8, 0.78],
    [0.78, 0.7, 0.55],
    [0.6, 0.68, 0.78],
    [0.65, 0.75, 0.6],
    [0.6, 0.6, 0.6],
    [0.85, 0.65, 0.5],
    [0.75, 0.55, 0.55],
];

/// Generates one room seen from a camera posed within `pose`. The draws depend only on `rng`, and their number
/// not on `pose`, so a scene is a function of its seed and the same room whatever the pose ranges.
pub fn generate(rng: &mut ChaCha8Rng, pose: &PoseRanges) -> IndoorScene {
    let size = Vec2::new(uni(rng, 3.0, 4.55), uni(rng, 3.0, 4.55));
    let height_m = uni(rng, 2.4, 2.72);
    let mut b = SceneBuilder::new(NYU_VOXEL_M);
    let max_origin = Vec2::splat(-WALL_M);
    let min_origin =
        size + Vec2::splat(WALL_M) - Vec2::splat(NYU_WORLD_DIMS[0] as f32 * NYU_VOXEL_M);
    let origin = Vec2::new(
        uni(rng, min_origin.x, max_origin.x),
        uni(rng, min_origin.y, max_origin.y),
    );
    let grid = WorldGrid {
        origin_m: origin.extend(-NYU_BELOW_FLOOR_M),
        voxel_size_m: NYU_VOXEL_M,
        dims: NYU_WORLD_DIMS,
    };

    // Shell: carve the interior, then floor, ceiling and walls.
    let mid = (size / 2.0).extend(height_m / 2.0);
    b.carve(
        Shape::Box {
            center_m: mid,
            half_m: (size / 2.0).extend(height_m / 2.0),
            yaw_rad: 0.0,
        },
        0,
    );
    let outer = size / 2.0 + Vec2::splat(WALL_M);
    let floor_mat = match rng.random_range(0..3) {
        0 => Material::new(
            Pattern::Planks {
                width_m: uni(rng, 0.1, 0.2),
            },
            f::pick_color(
                rng,
                &[[0.5, 0.32, 0.18], [0.65, 0.48, 0.3], [0.3, 0.2, 0.12]],
                0.15,
            ),
            Vec3::ZERO,
            rng.random(),
        ),
        1 => Material::new(
            Pattern::Tiles {
                size_m: uni(rng, 0.3, 0.6),
            },
            f::pick_color(
                rng,
                &[[0.75, 0.74, 0.7], [0.5, 0.45, 0.4], [0.3, 0.3, 0.32]],
                0.1,
            ),
            Vec3::splat(0.35),
            rng.random(),
        ),
        _ => Material::new(
            Pattern::Fabric,
            f::pick_color(
                rng,
                &[[0.45, 0.4, 0.35], [0.35, 0.35, 0.4], [0.5, 0.2, 0.18]],
                0.1,
            ),
            Vec3::ZERO,
            rng.random(),
        ),
    };
    b.solid(
        Shape::Box {
            center_m: (size / 2.0).extend(-WALL_M / 2.0),
            half_m: outer.extend(WALL_M / 2.0),
            yaw_rad: 0.0,
        },
        raw::FLOOR,
        floor_mat,
    );
    let ceiling_mat = Material::new(
        Pattern::Paint,
        Vec3::splat(uni(rng, 0.75, 0.88)),
        Vec3::ZERO,
        rng.random(),
    );
    b.solid(
        Shape::Box {
            center_m: (size / 2.0).extend(height_m + WALL_M / 2.0),
            half_m: outer.extend(WALL_M / 2.0),
            yaw_rad: 0.0,
        },
        raw::CEILING,
        ceiling_mat,
    );
    let wall_mat = Material::new(
        Pattern::Paint,
        f::pick_color(rng, &PAINTS, 0.08),
        Vec3::ZERO,
        rng.random(),
    );
    for (c, h) in [
        (
            Vec2::new(size.x / 2.0, -WALL_M / 2.0),
            Vec2::new(outer.x, WALL_M / 2.0),
        ),
        (
            Vec2::new(size.x / 2.0, size.y + WALL_M / 2.0),
            Vec2::new(outer.x, WALL_M / 2.0),
        ),
        (
            Vec2::new(-WALL_M / 2.0, size.y / 2.0),
            Vec2::new(WALL_M / 2.0, outer.y),
        ),
        (
            Vec2::new(size.x + WALL_M / 2.0, size.y / 2.0),
            Vec2::new(WALL_M / 2.0, outer.y),
        ),
    ] {
        let shape = Shape::Box {
            center_m: c.extend(height_m / 2.0),
            half_m: h.extend(height_m / 2.0),
            yaw_rad: 0.0,
        };
        b.solid(shape, raw::WALL, wall_mat);
    }
    let mut room = Room {
        size,
        height_m,
        placed: Vec::new(),
        wall_taken: Vec::new(),
    };

    // Camera first, near a wall, looking into the room; its surroundings stay free.
    let cam_wall = rng.random_range(0..4);
    let len = room.wall_len(cam_wall);
    let (p, n, _) = room.wall_frame(cam_wall, uni(rng, 0.3 * len, 0.7 * len));
    let cam_xy = p + n * uni(rng, 0.25, 0.8);
    room.placed.push(Footprint {
        centre: cam_xy,
        half: Vec2::splat(CAMERA_FREE_M),
        yaw: 0.0,
    });
    let to_centre = size / 2.0 - cam_xy;
    let yaw = to_centre.y.atan2(to_centre.x) + uni(rng, -0.6, 0.6);
    let camera = PinholeCamera {
        world_from_cam: look_rotation(
            yaw,
            uni(rng, pose.pitch_rad[0], pose.pitch_rad[1]),
            uni(rng, pose.roll_rad[0], pose.roll_rad[1]),
        ),
        position_m: cam_xy.extend(uni(rng, pose.height_m[0], pose.height_m[1])),
        fx: NYU_K[0],
        fy: NYU_K[0],
        cx: NYU_K[1],
        cy: NYU_K[2],
        width: 640,
        height: 480,
    };

    // Door: reserve the floor in front of it.
    let door_w = uni(rng, 0.8, 0.92);
    let door_h = uni(rng, 1.95, 2.1).min(height_m - 0.1);
    let door_wall = rng.random_range(0..4);
    let s = uni(
        rng,
        door_w / 2.0 + 0.1,
        room.wall_len(door_wall) - door_w / 2.0 - 0.1,
    );
    let (p, n, dyaw) = room.wall_frame(door_wall, s);
    let door = f::wood(rng);
    b.solid(
        Shape::Box {
            center_m: (p + n * 0.01).extend(door_h / 2.0),
            half_m: Vec3::new(door_w / 2.0, 0.03, door_h / 2.0),
            yaw_rad: dyaw,
        },
        raw::DOOR,
        door,
    );
    room.placed.push(Footprint {
        centre: p + n * 0.45,
        half: Vec2::new(door_w / 2.0, 0.42),
        yaw: dyaw,
    });
    room.take_wall_span(door_wall, s, door_w);

    furnish(&mut b, &mut room, rng);

    // Windows where no tall furniture stands, and pictures on the walls.
    let windows = if rng.random_bool(0.9) {
        rng.random_range(1..=3)
    } else {
        0
    };
    let sky = Vec3::new(uni(rng, 0.6, 0.9), uni(rng, 0.75, 0.95), uni(rng, 0.9, 1.2))
        * uni(rng, 1.0, 2.2);
    for _ in 0..windows {
        let w = uni(rng, 0.7, 1.6);
        let sill = uni(rng, 0.75, 1.0);
        let h = uni(rng, 0.9, 1.5).min(height_m - sill - 0.15);
        for _ in 0..ATTEMPTS {
            let k = rng.random_range(0..4);
            let len = room.wall_len(k);
            if w + 0.3 > len {
                continue;
            }
            let s = uni(rng, w / 2.0 + 0.15, len - w / 2.0 - 0.15);
            if room.wall_span_taken(k, s, w) {
                continue;
            }
            room.take_wall_span(k, s, w);
            let (p, n, wyaw) = room.wall_frame(k, s);
            let frame = Material::new(
                Pattern::Window,
                Vec3::splat(uni(rng, 0.6, 0.9)),
                sky,
                rng.random(),
            );
            let depth = WALL_M / 2.0 + 0.015;
            b.solid(
                Shape::Box {
                    center_m: (p - n * (WALL_M / 2.0 - 0.015)).extend(sill + h / 2.0),
                    half_m: Vec3::new(w / 2.0, depth, h / 2.0),
                    yaw_rad: wyaw,
                },
                raw::WINDOW,
                frame,
            );
            break;
        }
    }
    for _ in 0..rng.random_range(0..4) {
        let k = rng.random_range(0..4);
        let (w, h) = (uni(rng, 0.3, 1.0), uni(rng, 0.3, 0.7));
        let len = room.wall_len(k);
        let s = uni(rng, w / 2.0 + 0.05, len - w / 2.0 - 0.05);
        if room.wall_span_taken(k, s, w) {
            continue;
        }
        room.take_wall_span(k, s, w);
        let (p, n, pyaw) = room.wall_frame(k, s);
        let art = Material::new(
            Pattern::Leaves,
            f::pick_color(rng, &PAINTS, 0.5),
            f::pick_color(
                rng,
                &[[0.8, 0.2, 0.1], [0.1, 0.3, 0.7], [0.9, 0.8, 0.2]],
                0.3,
            ),
            rng.random(),
        );
        b.solid(
            Shape::Box {
                center_m: (p + n * 0.012).extend(uni(rng, 1.3, 1.8).min(height_m - h / 2.0 - 0.1)),
                half_m: Vec3::new(w / 2.0, 0.012, h / 2.0),
                yaw_rad: pyaw,
            },
            raw::CLUTTER,
            art,
        );
    }

    let lighting = indoor_lighting(rng, &room);
    let SceneBuilder {
        primitives, paints, ..
    } = b;
    IndoorScene {
        scene: Scene::new(primitives, lighting),
        paints,
        grid,
        camera,
        room_m: [Vec3::ZERO, size.extend(height_m)],
    }
}

/// The camera-to-world rotation of a camera with `yaw` (heading in the floor plane, from +x), `pitch` (up
/// positive) and `roll`: columns are the camera x (right), y (down) and z (forward) axes in the world.
pub fn look_rotation(yaw: f32, pitch: f32, roll: f32) -> Mat3 {
    let fwd = Vec3::new(
        pitch.cos() * yaw.cos(),
        pitch.cos() * yaw.sin(),
        pitch.sin(),
    );
    let right0 = Vec3::new(yaw.sin(), -yaw.cos(), 0.0);
    let down0 = fwd.cross(right0);
    let right = right0 * roll.cos() + down0 * roll.sin();
    Mat3::from_cols(right, fwd.cross(right), fwd)
}

fn indoor_lighting(rng: &mut ChaCha8Rng, room: &Room) -> Lighting {
    let warmth = uni(rng, 0.0, 1.0);
    let tint = Vec3::new(1.0, 0.93 - 0.1 * warmth, 0.85 - 0.25 * warmth);
    let n = rng.random_range(1..=3);
    let lights = (0..n)
        .map(|i| Light::Point {
            position_m: Vec3::new(
                uni(rng, 0.2, 0.8) * room.size.x,
                uni(rng, 0.2, 0.8) * room.size.y,
                room.height_m - 0.2,
            ),
            intensity: tint * uni(rng, 3.0, 7.0) / n as f32,
            shadows: i == 0,
        })
        .collect();
    let amb = uni(rng, 0.12, 0.3);
    Lighting {
        lights,
        ambient_up: tint * amb,
        ambient_down: tint * amb * 0.8,
        sky_horizon: Vec3::ZERO,
        sky_zenith: Vec3::ZERO,
        exposure: uni(rng, 1.1, 1.6),
    }
}
