//! Street actors and objects: vehicles, people, two-wheelers and trees.

use glam::Vec3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::raw;
use crate::furniture::{Group, pick_color, uni};
use crate::geometry::Shape;
use crate::material::{Material, Pattern};
use crate::scene::SceneBuilder;

pub(super) fn mat(
    rng: &mut ChaCha8Rng,
    pattern: Pattern,
    colors: &[[f32; 3]],
    accent: Vec3,
) -> Material {
    Material::new(pattern, pick_color(rng, colors, 0.12), accent, rng.random())
}

pub(super) const CAR_PAINTS: [[f32; 3]; 9] = [
    [0.8, 0.8, 0.8],
    [0.05, 0.05, 0.06],
    [0.5, 0.05, 0.04],
    [0.08, 0.15, 0.45],
    [0.4, 0.42, 0.45],
    [0.15, 0.3, 0.2],
    [0.85, 0.75, 0.5],
    [0.9, 0.9, 0.88],
    [0.25, 0.25, 0.27],
];
pub(super) const CLOTHES: [[f32; 3]; 7] = [
    [0.1, 0.1, 0.12],
    [0.15, 0.2, 0.45],
    [0.6, 0.1, 0.1],
    [0.5, 0.5, 0.5],
    [0.8, 0.7, 0.5],
    [0.2, 0.4, 0.2],
    [0.9, 0.9, 0.9],
];
pub(super) const GLASS: Vec3 = Vec3::new(0.04, 0.05, 0.07);

/// A vehicle of `label` centred at `c` (on the ground) heading `yaw`: body, cabin with windows and wheels.
pub(super) fn vehicle(b: &mut SceneBuilder, rng: &mut ChaCha8Rng, c: Vec3, yaw: f32, label: u16) {
    let mut g = Group {
        builder: b,
        origin_m: c,
        yaw_rad: yaw,
    };
    let paint = mat(rng, Pattern::Metal, &CAR_PAINTS, Vec3::ZERO);
    let tyre = Material::new(Pattern::Metal, Vec3::splat(0.03), Vec3::ZERO, rng.random());
    let (l, w, wheel_r) = match label {
        raw::CAR => (uni(rng, 3.8, 4.8), uni(rng, 1.7, 1.9), 0.32),
        raw::TRUCK => (uni(rng, 6.0, 9.0), uni(rng, 2.3, 2.5), 0.5),
        _ => (uni(rng, 5.0, 11.0), uni(rng, 2.1, 2.5), 0.42),
    };
    match label {
        raw::CAR => {
            let body_top = uni(rng, 0.95, 1.1);
            g.span(
                Vec3::new(-l / 2.0, -w / 2.0, 0.25),
                Vec3::new(l / 2.0, w / 2.0, body_top),
                label,
                paint,
            );
            let cabin = Material::new(Pattern::CarBody, paint.color, GLASS, rng.random());
            let cl = l * uni(rng, 0.5, 0.6);
            g.cuboid(
                Vec3::new(-l * 0.08, 0.0, body_top + 0.28),
                Vec3::new(cl / 2.0, w / 2.0 - 0.08, 0.28),
                0.0,
                label,
                cabin,
            );
        }
        raw::TRUCK => {
            let cab_l = 2.0;
            let h = uni(rng, 3.0, 3.8);
            let cab = Material::new(Pattern::CarBody, paint.color, GLASS, rng.random());
            g.span(
                Vec3::new(l / 2.0 - cab_l, -w / 2.0, 0.4),
                Vec3::new(l / 2.0, w / 2.0, 2.9),
                label,
                cab,
            );
            let cargo = mat(
                rng,
                Pattern::Slats,
                &[[0.85, 0.85, 0.85], [0.6, 0.3, 0.1], [0.2, 0.3, 0.5]],
                Vec3::ZERO,
            );
            g.span(
                Vec3::new(-l / 2.0, -w / 2.0, 0.5),
                Vec3::new(l / 2.0 - cab_l - 0.1, w / 2.0, h),
                label,
                cargo,
            );
        }
        _ => {
            let h = uni(rng, 2.2, 3.2);
            let body = Material::new(Pattern::CarBody, paint.color, GLASS, rng.random());
            g.span(
                Vec3::new(-l / 2.0, -w / 2.0, 0.3),
                Vec3::new(l / 2.0, w / 2.0, h),
                label,
                body,
            );
        }
    }
    for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let cw = Vec3::new(
            sx * (l / 2.0 - wheel_r - 0.35),
            sy * (w / 2.0 - 0.12),
            wheel_r,
        );
        g.ellipsoid(cw, Vec3::new(wheel_r, 0.12, wheel_r), label, tyre);
    }
}

/// A person at `c` facing `yaw`: legs, torso, arms and head.
pub(super) fn person(g: &mut Group, rng: &mut ChaCha8Rng, c: Vec3, label: u16, seated: bool) {
    let h = uni(rng, 1.55, 1.9);
    let shirt = mat(rng, Pattern::Fabric, &CLOTHES, Vec3::ZERO);
    let trousers = mat(rng, Pattern::Fabric, &CLOTHES, Vec3::ZERO);
    let skin = mat(
        rng,
        Pattern::Metal,
        &[[0.8, 0.6, 0.45], [0.55, 0.38, 0.25], [0.3, 0.2, 0.12]],
        Vec3::ZERO,
    );
    let hip = if seated { c.z } else { c.z + 0.48 * h };
    if !seated {
        for s in [-1.0, 1.0] {
            g.cuboid(
                Vec3::new(c.x, c.y + s * 0.1, c.z + 0.24 * h),
                Vec3::new(0.08, 0.07, 0.24 * h),
                0.0,
                label,
                trousers,
            );
        }
    }
    g.cuboid(
        Vec3::new(c.x, c.y, hip + 0.16 * h),
        Vec3::new(0.12, 0.2, 0.16 * h),
        0.0,
        label,
        shirt,
    );
    for s in [-1.0, 1.0] {
        g.cuboid(
            Vec3::new(c.x, c.y + s * 0.25, hip + 0.15 * h),
            Vec3::new(0.05, 0.05, 0.14 * h),
            0.0,
            label,
            shirt,
        );
    }
    g.ellipsoid(
        Vec3::new(c.x, c.y, hip + 0.32 * h + 0.12),
        Vec3::new(0.1, 0.09, 0.12),
        label,
        skin,
    );
}

/// A two-wheeler at the group origin along local x: wheels and frame (`motor` makes it a motorcycle), with an
/// optional rider; everything carries `label`.
pub(super) fn two_wheeler(
    g: &mut Group,
    rng: &mut ChaCha8Rng,
    motor: bool,
    rider: bool,
    label: u16,
) {
    let r = if motor { 0.32 } else { 0.34 };
    let tyre = Material::new(Pattern::Metal, Vec3::splat(0.04), Vec3::ZERO, rng.random());
    let frame = mat(rng, Pattern::Metal, &CAR_PAINTS, Vec3::ZERO);
    let half = if motor { 0.7 } else { 0.55 };
    for s in [-1.0, 1.0] {
        g.ellipsoid(
            Vec3::new(s * half, 0.0, r),
            Vec3::new(r, if motor { 0.07 } else { 0.025 }, r),
            label,
            tyre,
        );
    }
    if motor {
        g.span(
            Vec3::new(-half * 0.7, -0.18, r * 0.8),
            Vec3::new(half * 0.7, 0.18, r * 2.6),
            label,
            frame,
        );
    } else {
        g.cuboid(
            Vec3::new(0.0, 0.0, r + 0.25),
            Vec3::new(half * 0.8, 0.02, 0.03),
            0.0,
            label,
            frame,
        );
        g.cuboid(
            Vec3::new(-0.15, 0.0, r + 0.15),
            Vec3::new(0.03, 0.02, 0.25),
            0.0,
            label,
            frame,
        );
        g.cuboid(
            Vec3::new(half * 0.8, 0.0, r + 0.35),
            Vec3::new(0.03, 0.25, 0.03),
            0.0,
            label,
            frame,
        );
    }
    if rider {
        let seat = Vec3::new(-0.1, 0.0, if motor { r * 2.6 } else { r + 0.55 });
        person(g, rng, seat, label, true);
    }
}

/// A tree standing at `base`: trunk cylinder and a canopy ellipsoid.
pub(super) fn tree(b: &mut SceneBuilder, rng: &mut ChaCha8Rng, base: Vec3) {
    let trunk_h = uni(rng, 1.8, 3.5);
    let bark = mat(
        rng,
        Pattern::Bark,
        &[[0.25, 0.17, 0.1], [0.3, 0.25, 0.2]],
        Vec3::ZERO,
    );
    b.solid(
        Shape::Cylinder {
            base_m: base,
            radius_m: uni(rng, 0.12, 0.3),
            height_m: trunk_h + 0.5,
        },
        raw::TRUNK,
        bark,
    );
    let r = uni(rng, 1.4, 3.0);
    let leaves = mat(
        rng,
        Pattern::Leaves,
        &[[0.05, 0.18, 0.04], [0.12, 0.25, 0.05], [0.2, 0.28, 0.06]],
        Vec3::new(0.25, 0.42, 0.12),
    );
    let canopy = Shape::Ellipsoid {
        center_m: base + Vec3::Z * (trunk_h + r * 0.8),
        radii_m: Vec3::new(r, r * uni(rng, 0.8, 1.1), r * uni(rng, 0.8, 1.2)),
        yaw_rad: uni(rng, 0.0, 3.0),
    };
    b.solid(canopy, raw::VEGETATION, leaves);
}
