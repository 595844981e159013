//! Outdoor scenes in SemanticKITTI conventions: a street ahead of the ego car in the velodyne frame (x forward,
//! y left, z up, sensor at the origin, 1.73 m above the road as on the KITTI car), with road, parking,
//! sidewalks, buildings, vegetation, terrain, fences, poles, signs, vehicles and people.
//!
//! The scene reaches beyond the 51.2 × 51.2 × 6.4 m grid so that images show a street rather than the grid's
//! edge; only the grid is voxelized. Labels are raw SemanticKITTI ids (`learning_map_inv` of the 19 classes).

use glam::Vec3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

mod actors;
mod roadside;

use super::furniture::{Group, uni};
use super::geometry::Shape;
use super::material::Pattern;
use super::scene::{Light, Lighting, Scene, SceneBuilder};
use super::voxelize::{Paint, WorldGrid};
use actors::{mat, two_wheeler, vehicle};
use roadside::roadside;

/// Raw SemanticKITTI ids (`learning_map_inv`, `docs/data-formats.md` §1b) of the 19 classes.
pub mod raw {
    /// car (1).
    pub const CAR: u16 = 10;
    /// bicycle (2).
    pub const BICYCLE: u16 = 11;
    /// motorcycle (3).
    pub const MOTORCYCLE: u16 = 15;
    /// truck (4).
    pub const TRUCK: u16 = 18;
    /// other-vehicle (5).
    pub const OTHER_VEHICLE: u16 = 20;
    /// person (6).
    pub const PERSON: u16 = 30;
    /// bicyclist (7).
    pub const BICYCLIST: u16 = 31;
    /// motorcyclist (8).
    pub const MOTORCYCLIST: u16 = 32;
    /// road (9).
    pub const ROAD: u16 = 40;
    /// parking (10).
    pub const PARKING: u16 = 44;
    /// sidewalk (11).
    pub const SIDEWALK: u16 = 48;
    /// other-ground (12).
    pub const OTHER_GROUND: u16 = 49;
    /// building (13).
    pub const BUILDING: u16 = 50;
    /// fence (14).
    pub const FENCE: u16 = 51;
    /// vegetation (15).
    pub const VEGETATION: u16 = 70;
    /// trunk (16).
    pub const TRUNK: u16 = 71;
    /// terrain (17).
    pub const TERRAIN: u16 = 72;
    /// pole (18).
    pub const POLE: u16 = 80;
    /// traffic-sign (19).
    pub const TRAFFIC_SIGN: u16 = 81;
}

/// SemanticKITTI grid in the velodyne frame: 256 × 256 × 32 voxels of 0.2 m from (0, -25.6, -2).
pub const KITTI_GRID: WorldGrid = WorldGrid {
    origin_m: Vec3::new(0.0, -25.6, -2.0),
    voxel_size_m: 0.2,
    dims: [256, 256, 32],
};
/// Height of the HDL-64 above the road on the KITTI car (m, KITTI setup page).
pub const SENSOR_HEIGHT_M: f32 = 1.73;
/// Extent of the generated street along x (m): behind the car and far ahead.
const STREET_X_M: (f32, f32) = (-15.0, 120.0);
/// Bottom of the ground slabs (m, below the grid).
const GROUND_BOTTOM_M: f32 = -2.6;
/// Kerb height of sidewalks (m).
const KERB_M: f32 = 0.14;

/// A generated street: scene, voxel paint steps (grid initialised to 0) and the ground height.
#[derive(Clone, Debug)]
pub struct OutdoorScene {
    /// Primitives and lighting.
    pub scene: Scene,
    /// Voxel paint steps in the velodyne-frame grid [`KITTI_GRID`].
    pub paints: Vec<Paint>,
    /// Road surface height in the velodyne frame (m).
    pub ground_z_m: f32,
}

/// Occupied stretches along x of one strip, to keep objects from intersecting.
#[derive(Default)]
pub(super) struct Strip(Vec<(f32, f32)>);

impl Strip {
    pub(super) fn take(&mut self, x0: f32, x1: f32) -> bool {
        if self.0.iter().any(|&(a, b)| x1 > a && x0 < b) {
            return false;
        }
        self.0.push((x0, x1));
        true
    }
}

/// Generates one street; the draws depend only on `rng`.
pub fn generate(rng: &mut ChaCha8Rng) -> OutdoorScene {
    let mut b = SceneBuilder::new(KITTI_GRID.voxel_size_m);
    let ground = -SENSOR_HEIGHT_M + uni(rng, -0.08, 0.08);
    let (x0, x1) = STREET_X_M;
    let lanes: usize = rng.random_range(2..=4);
    let lane_w = uni(rng, 3.0, 3.6);
    let road_w = lanes as f32 * lane_w;
    // Ego drives in a lane on the right half (y < road centre).
    let ego_lane = rng.random_range(0..lanes.div_ceil(2).max(1));
    let road_c = (lanes as f32 / 2.0 - ego_lane as f32 - 0.5) * lane_w;
    let slab = |y0: f32, y1: f32, top: f32| Shape::Box {
        center_m: Vec3::new(
            0.5 * (x0 + x1),
            0.5 * (y0 + y1),
            0.5 * (GROUND_BOTTOM_M + top),
        ),
        half_m: Vec3::new(
            0.5 * (x1 - x0),
            0.5 * (y1 - y0),
            0.5 * (top - GROUND_BOTTOM_M),
        ),
        yaw_rad: 0.0,
    };
    let asphalt = [[0.12, 0.12, 0.13], [0.17, 0.16, 0.16], [0.09, 0.09, 0.1]];
    let road_mat = mat(
        rng,
        Pattern::Road {
            lane_width_m: lane_w,
        },
        &asphalt,
        Vec3::splat(0.85),
    );
    b.solid(
        slab(road_c - road_w / 2.0, road_c + road_w / 2.0, ground),
        raw::ROAD,
        road_mat,
    );
    let mut lanes_taken: Vec<Strip> = (0..lanes).map(|_| Strip::default()).collect();
    lanes_taken[ego_lane].take(-10.0, 6.0);

    // A traffic island (other-ground) splits wide roads sometimes; it is painted over the road.
    if lanes >= 3 && rng.random_bool(0.5) {
        let xa = uni(rng, 8.0, 30.0);
        let island = Shape::Box {
            center_m: Vec3::new(xa + 10.0, road_c, ground + 0.05),
            half_m: Vec3::new(10.0, 0.8, 0.12),
            yaw_rad: 0.0,
        };
        b.solid(
            island,
            raw::OTHER_GROUND,
            mat(
                rng,
                Pattern::Tiles { size_m: 0.4 },
                &[[0.55, 0.35, 0.3], [0.5, 0.5, 0.48]],
                Vec3::splat(0.3),
            ),
        );
        let mid = lanes / 2;
        lanes_taken[mid].take(xa - 1.0, xa + 21.0);
        lanes_taken[mid - 1].take(xa - 1.0, xa + 21.0);
    }

    // Traffic on the road: cars mostly, trucks, vans/buses, cyclists and motorcyclists near the edges.
    for _ in 0..rng.random_range(2..9) {
        let lane = rng.random_range(0..lanes);
        let y = road_c - road_w / 2.0 + (lane as f32 + 0.5) * lane_w + uni(rng, -0.3, 0.3);
        let oncoming = y > road_c;
        let x = uni(rng, 4.0, 70.0);
        let kind = rng.random_range(0..20);
        let (len, label) = match kind {
            0..=11 => (5.0, raw::CAR),
            12..=13 => (9.5, raw::TRUCK),
            14..=15 => (11.5, raw::OTHER_VEHICLE),
            16..=17 => (2.0, raw::BICYCLIST),
            _ => (2.4, raw::MOTORCYCLIST),
        };
        if !lanes_taken[lane].take(x - len / 2.0 - 1.0, x + len / 2.0 + 1.0) {
            continue;
        }
        let yaw = if oncoming { std::f32::consts::PI } else { 0.0 } + uni(rng, -0.05, 0.05);
        if label == raw::BICYCLIST || label == raw::MOTORCYCLIST {
            let mut g = Group {
                builder: &mut b,
                origin_m: Vec3::new(x, y, ground),
                yaw_rad: yaw,
            };
            two_wheeler(&mut g, rng, label == raw::MOTORCYCLIST, true, label);
        } else {
            vehicle(&mut b, rng, Vec3::new(x, y, ground), yaw, label);
        }
    }

    let cross = rng
        .random_bool(0.35)
        .then(|| (uni(rng, 18.0, 45.0), uni(rng, 7.0, 10.0)));
    if let Some((cx, cw)) = cross {
        let side_w = 30.0;
        for s in [-1.0f32, 1.0] {
            let y_in = road_c + s * road_w / 2.0;
            let shape = Shape::Box {
                center_m: Vec3::new(
                    cx,
                    y_in + s * side_w / 2.0,
                    0.5 * (GROUND_BOTTOM_M + ground),
                ),
                half_m: Vec3::new(cw / 2.0, side_w / 2.0, 0.5 * (ground - GROUND_BOTTOM_M)),
                yaw_rad: 0.0,
            };
            b.solid(shape, raw::ROAD, road_mat);
        }
    }
    for side in [-1.0f32, 1.0] {
        roadside(
            &mut b,
            rng,
            side,
            road_c + side * road_w / 2.0,
            ground,
            cross,
        );
    }

    let lighting = outdoor_lighting(rng);
    let SceneBuilder {
        primitives, paints, ..
    } = b;
    OutdoorScene {
        scene: Scene::new(primitives, lighting),
        paints,
        ground_z_m: ground,
    }
}

fn outdoor_lighting(rng: &mut ChaCha8Rng) -> Lighting {
    let overcast = rng.random_bool(0.3);
    let elevation = uni(rng, 0.25, 1.1);
    let azimuth = uni(rng, -std::f32::consts::PI, std::f32::consts::PI);
    let toward = Vec3::new(
        elevation.cos() * azimuth.cos(),
        elevation.cos() * azimuth.sin(),
        elevation.sin(),
    );
    let warm = (1.0 - elevation).max(0.0);
    let sun = Vec3::new(1.0, 0.95 - 0.15 * warm, 0.85 - 0.3 * warm)
        * if overcast {
            uni(rng, 0.4, 0.8)
        } else {
            uni(rng, 2.0, 3.2)
        };
    let zenith = if overcast {
        Vec3::splat(uni(rng, 0.55, 0.75))
    } else {
        Vec3::new(0.25, 0.45, 0.85) * uni(rng, 0.8, 1.2)
    };
    let horizon = if overcast {
        zenith * 1.1
    } else {
        Vec3::new(0.7, 0.8, 0.9) * uni(rng, 0.9, 1.1)
    };
    Lighting {
        lights: vec![Light::Directional {
            toward_light: toward,
            intensity: sun,
        }],
        ambient_up: zenith * if overcast { 1.4 } else { 0.7 },
        ambient_down: Vec3::splat(0.12),
        sky_horizon: horizon,
        sky_zenith: zenith,
        exposure: uni(rng, 0.9, 1.3),
    }
}
