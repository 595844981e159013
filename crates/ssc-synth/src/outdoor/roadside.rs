//! One side of the street: parking, sidewalk with poles, signs, trees, people and bicycles, then buildings
//! or open land with fences and vegetation.

use glam::Vec3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::actors::{mat, person, tree, two_wheeler, vehicle};
use super::{GROUND_BOTTOM_M, KERB_M, STREET_X_M, Strip, raw};
use crate::furniture::{Group, uni};
use crate::geometry::Shape;
use crate::material::{Material, Pattern};
use crate::scene::SceneBuilder;

/// One side of the street: the pieces along x it spans (two when a cross street cuts it), the direction it
/// grows in and the ground height.
struct Side {
    /// Pieces along x, split by the cross street if any.
    pieces: Vec<(f32, f32)>,
    /// +1 left of the road, -1 right.
    side: f32,
    /// Ground height, metres.
    ground: f32,
}

impl Side {
    /// A ground band from `y_a` to `y_b` (either order) up to `top`, over every piece.
    fn band(&self, b: &mut SceneBuilder, y_a: f32, y_b: f32, top: f32, label: u16, m: Material) {
        for &(xa, xb) in &self.pieces {
            let (ya, yb) = (y_a.min(y_b), y_a.max(y_b));
            let shape = Shape::Box {
                center_m: Vec3::new(
                    0.5 * (xa + xb),
                    0.5 * (ya + yb),
                    0.5 * (GROUND_BOTTOM_M + top),
                ),
                half_m: Vec3::new(
                    0.5 * (xb - xa),
                    0.5 * (yb - ya),
                    0.5 * (top - GROUND_BOTTOM_M),
                ),
                yaw_rad: 0.0,
            };
            b.solid(shape, label, m);
        }
    }

    /// True when `x` lies at least `margin` metres inside a piece.
    fn inside(&self, x: f32, margin: f32) -> bool {
        self.pieces
            .iter()
            .any(|&(a, bb)| x > a + margin && x < bb - margin)
    }
}

/// Everything on one side of the road, from the road edge `edge_y` outward (`side` = +1 left, -1 right).
pub(super) fn roadside(
    b: &mut SceneBuilder,
    rng: &mut ChaCha8Rng,
    side: f32,
    edge_y: f32,
    ground: f32,
    cross: Option<(f32, f32)>,
) {
    let (x0, x1) = STREET_X_M;
    let pieces = match cross {
        Some((cx, cw)) => vec![(x0, cx - cw / 2.0), (cx + cw / 2.0, x1)],
        None => vec![(x0, x1)],
    };
    let s = Side {
        pieces,
        side,
        ground,
    };
    let mut y = edge_y;
    if rng.random_bool(0.45) {
        y = parking(b, rng, &s, y);
    }
    let walk_w = sidewalk(b, rng, &s, y);
    y += side * walk_w;
    // Beyond the sidewalk: buildings (with a strip of other-ground or terrain), or open land with vegetation.
    if rng.random_bool(0.6) {
        buildings(b, rng, &s, y);
    } else {
        open_land(b, rng, &s, y);
    }
}

/// A parking lane from `y` with parked cars, other vehicles and motorcycles; returns its outer edge.
fn parking(b: &mut SceneBuilder, rng: &mut ChaCha8Rng, s: &Side, y: f32) -> f32 {
    let side = s.side;
    let ground = s.ground;
    let mut parked = Strip::default();
    let w = uni(rng, 2.2, 2.7);
    let m = mat(
        rng,
        Pattern::Road { lane_width_m: 0.0 },
        &[[0.2, 0.2, 0.21], [0.25, 0.23, 0.22]],
        Vec3::splat(0.8),
    );
    s.band(b, y, y + side * w, ground, raw::PARKING, m);
    for _ in 0..rng.random_range(1..7) {
        let x = uni(rng, 3.0, 60.0);
        let moto = rng.random_bool(0.15);
        let len = if moto { 2.2 } else { 5.2 };
        if s.pieces
            .iter()
            .all(|&(a, bb)| x - len / 2.0 > a && x + len / 2.0 < bb)
            && parked.take(x - len / 2.0, x + len / 2.0)
        {
            let c = Vec3::new(x, y + side * w / 2.0, ground);
            if moto {
                let mut g = Group {
                    builder: b,
                    origin_m: c,
                    yaw_rad: uni(rng, -0.3, 0.3),
                };
                two_wheeler(&mut g, rng, true, false, raw::MOTORCYCLE);
            } else {
                let label = if rng.random_bool(0.85) {
                    raw::CAR
                } else {
                    raw::OTHER_VEHICLE
                };
                let yaw = uni(rng, -0.06, 0.06);
                vehicle(b, rng, c, yaw, label);
            }
        }
    }
    y + side * w
}

/// The raised sidewalk from `y`, with what stands on it (kerb furniture, then people and bicycles); returns
/// its width.
fn sidewalk(b: &mut SceneBuilder, rng: &mut ChaCha8Rng, s: &Side, y: f32) -> f32 {
    let side = s.side;
    let walk_w = uni(rng, 1.8, 4.0);
    let tile_m = uni(rng, 0.3, 0.6);
    let paving = mat(
        rng,
        Pattern::Tiles { size_m: tile_m },
        &[[0.45, 0.45, 0.44], [0.55, 0.5, 0.45], [0.35, 0.35, 0.37]],
        Vec3::splat(0.25),
    );
    s.band(
        b,
        y,
        y + side * walk_w,
        s.ground + KERB_M,
        raw::SIDEWALK,
        paving,
    );
    let mut walk = Strip::default();
    kerb_furniture(b, rng, s, y, walk_w, &mut walk);
    pedestrians(b, rng, s, y, walk_w, &mut walk);
    walk_w
}

/// Poles with signs, street lamps and trees at the kerb of the sidewalk that starts at `y`.
fn kerb_furniture(
    b: &mut SceneBuilder,
    rng: &mut ChaCha8Rng,
    s: &Side,
    y: f32,
    walk_w: f32,
    walk: &mut Strip,
) {
    let side = s.side;
    let walk_z = s.ground + KERB_M;
    let kerb_y = y + side * 0.4;
    let mid_walk = y + side * walk_w * 0.6;
    let mut x = uni(rng, 2.0, 12.0);
    while x < 80.0 {
        if s.inside(x, 1.0) && walk.take(x - 0.8, x + 0.8) {
            let metal = Material::new(
                Pattern::Metal,
                Vec3::splat(uni(rng, 0.3, 0.6)),
                Vec3::ZERO,
                rng.random(),
            );
            match rng.random_range(0..3) {
                0 => {
                    let h = uni(rng, 2.4, 3.2);
                    b.solid(
                        Shape::Cylinder {
                            base_m: Vec3::new(x, kerb_y, walk_z),
                            radius_m: 0.05,
                            height_m: h,
                        },
                        raw::POLE,
                        metal,
                    );
                    let sign = mat(
                        rng,
                        Pattern::Paint,
                        &[
                            [0.7, 0.05, 0.05],
                            [0.05, 0.2, 0.6],
                            [0.85, 0.7, 0.05],
                            [0.9, 0.9, 0.9],
                        ],
                        Vec3::ZERO,
                    );
                    let panel = Shape::Box {
                        center_m: Vec3::new(x - 0.06, kerb_y, walk_z + h - 0.3),
                        half_m: Vec3::new(0.03, uni(rng, 0.3, 0.45), uni(rng, 0.3, 0.4)),
                        yaw_rad: uni(rng, -0.2, 0.2),
                    };
                    b.solid(panel, raw::TRAFFIC_SIGN, sign);
                }
                1 => {
                    b.solid(
                        Shape::Cylinder {
                            base_m: Vec3::new(x, kerb_y, walk_z),
                            radius_m: uni(rng, 0.08, 0.14),
                            height_m: uni(rng, 5.0, 8.0),
                        },
                        raw::POLE,
                        metal,
                    );
                }
                _ => tree(b, rng, Vec3::new(x, mid_walk, walk_z)),
            }
        }
        x += uni(rng, 6.0, 18.0);
    }
}

/// Pedestrians and parked bicycles on the sidewalk that starts at `y`.
fn pedestrians(
    b: &mut SceneBuilder,
    rng: &mut ChaCha8Rng,
    s: &Side,
    y: f32,
    walk_w: f32,
    walk: &mut Strip,
) {
    let side = s.side;
    let walk_z = s.ground + KERB_M;
    for _ in 0..rng.random_range(0..6) {
        let x = uni(rng, 3.0, 50.0);
        if !(s.inside(x, 1.0) && walk.take(x - 0.6, x + 0.6)) {
            continue;
        }
        let p = Vec3::new(x, y + side * uni(rng, 0.8, walk_w - 0.5), walk_z);
        let mut g = Group {
            builder: b,
            origin_m: Vec3::ZERO,
            yaw_rad: 0.0,
        };
        if rng.random_bool(0.7) {
            person(&mut g, rng, p, raw::PERSON, false);
        } else {
            let mut g = Group {
                builder: b,
                origin_m: p,
                yaw_rad: uni(rng, -0.4, 0.4)
                    + std::f32::consts::FRAC_PI_2 * rng.random_range(0..2) as f32,
            };
            two_wheeler(&mut g, rng, false, false, raw::BICYCLE);
        }
    }
}

/// Buildings set back from `y`, in front of a strip of other-ground or terrain, with trees in their gaps.
fn buildings(b: &mut SceneBuilder, rng: &mut ChaCha8Rng, s: &Side, y: f32) {
    let (side, ground) = (s.side, s.ground);
    let far = y + side * 40.0;
    let set_back = uni(rng, 0.0, 4.0);
    let (label, m) = if rng.random_bool(0.5) {
        (
            raw::OTHER_GROUND,
            mat(
                rng,
                Pattern::Tiles { size_m: 0.8 },
                &[[0.5, 0.42, 0.38], [0.42, 0.42, 0.4]],
                Vec3::splat(0.3),
            ),
        )
    } else {
        (
            raw::TERRAIN,
            mat(
                rng,
                Pattern::Grass,
                &[[0.22, 0.3, 0.1], [0.35, 0.32, 0.15]],
                Vec3::new(0.3, 0.25, 0.12),
            ),
        )
    };
    s.band(b, y, far, ground + 0.02, label, m);
    let face = y + side * set_back;
    let mut x = STREET_X_M.0;
    while x < STREET_X_M.1 {
        let w = uni(rng, 8.0, 25.0);
        let gap = if rng.random_bool(0.3) {
            uni(rng, 2.0, 8.0)
        } else {
            0.0
        };
        let (xa, xb) = (x, x + w);
        if s.pieces.iter().any(|&(a, bb)| xa >= a && xb <= bb) {
            let depth = uni(rng, 8.0, 18.0);
            let h = uni(rng, 5.0, 22.0);
            let floor_m = uni(rng, 2.8, 3.4);
            let facade = mat(
                rng,
                Pattern::Facade { floor_m },
                &[
                    [0.7, 0.62, 0.5],
                    [0.55, 0.3, 0.22],
                    [0.8, 0.8, 0.75],
                    [0.45, 0.45, 0.47],
                    [0.75, 0.6, 0.35],
                ],
                Vec3::new(0.08, 0.1, 0.14),
            );
            let yaw = uni(rng, -0.03, 0.03);
            let c = Vec3::new(
                0.5 * (xa + xb),
                face + side * depth / 2.0,
                ground + h / 2.0 - 0.2,
            );
            b.solid(
                Shape::Box {
                    center_m: c,
                    half_m: Vec3::new(w / 2.0, depth / 2.0, h / 2.0 + 0.2),
                    yaw_rad: yaw,
                },
                raw::BUILDING,
                facade,
            );
        }
        if gap > 0.0 && rng.random_bool(0.6) {
            tree(b, rng, Vec3::new(xb + gap / 2.0, face + side * 2.0, ground));
        }
        x = xb + gap;
    }
}

/// Open land from `y`: grass, sometimes a fence, then trees and bushes.
fn open_land(b: &mut SceneBuilder, rng: &mut ChaCha8Rng, s: &Side, y: f32) {
    let (side, ground) = (s.side, s.ground);
    let far = y + side * 40.0;
    let grass = mat(
        rng,
        Pattern::Grass,
        &[[0.22, 0.3, 0.1], [0.35, 0.32, 0.15], [0.28, 0.35, 0.12]],
        Vec3::new(0.3, 0.25, 0.12),
    );
    s.band(b, y, far, ground + 0.05, raw::TERRAIN, grass);
    if rng.random_bool(0.6) {
        let slats = mat(
            rng,
            Pattern::Slats,
            &[[0.5, 0.35, 0.2], [0.55, 0.55, 0.55], [0.2, 0.3, 0.2]],
            Vec3::ZERO,
        );
        let fy = y + side * uni(rng, 0.3, 1.5);
        let fh = uni(rng, 0.9, 2.0);
        for &(xa, xb) in &s.pieces {
            let shape = Shape::Box {
                center_m: Vec3::new(0.5 * (xa + xb), fy, ground + fh / 2.0),
                half_m: Vec3::new(0.5 * (xb - xa), 0.04, fh / 2.0),
                yaw_rad: 0.0,
            };
            b.solid(shape, raw::FENCE, slats);
        }
    }
    let hedge_y = y + side * uni(rng, 2.0, 6.0);
    let leaves = mat(
        rng,
        Pattern::Leaves,
        &[[0.06, 0.2, 0.04], [0.1, 0.25, 0.06]],
        Vec3::new(0.2, 0.4, 0.1),
    );
    for _ in 0..rng.random_range(2..10) {
        let x = uni(rng, -5.0, 100.0);
        if rng.random_bool(0.5) {
            let ty = hedge_y + side * uni(rng, 0.0, 15.0);
            tree(b, rng, Vec3::new(x, ty, ground));
        } else {
            let r = Vec3::new(uni(rng, 1.0, 4.0), uni(rng, 0.6, 1.5), uni(rng, 0.6, 1.5));
            b.solid(
                Shape::Ellipsoid {
                    center_m: Vec3::new(x, hedge_y + side * uni(rng, 0.0, 8.0), ground + r.z * 0.7),
                    radii_m: r,
                    yaw_rad: uni(rng, -0.3, 0.3),
                },
                raw::VEGETATION,
                leaves,
            );
        }
    }
}
