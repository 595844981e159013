//! Small objects on furniture and floors: books, boxes, cups, vases, fruit, table lamps and potted plants.

use glam::{Vec2, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{BRIGHTS, Group, bright, dark_metal, pick_color, raw, uni};
use crate::material::{Material, Pattern};

/// Small objects (books, boxes, cups, vases, fruit, lamps, plants) on a surface at local height `z_m`, within
/// the rectangle `centre ± half`; at most `count`, never overlapping (one per slot along x).
pub fn clutter(
    g: &mut Group,
    rng: &mut ChaCha8Rng,
    centre: Vec2,
    half: Vec2,
    z_m: f32,
    count: usize,
    max_h_m: f32,
) {
    if count == 0 || half.x < 0.05 || half.y < 0.05 {
        return;
    }
    let slot = 2.0 * half.x / count as f32;
    for i in 0..count {
        if rng.random_bool(0.25) {
            continue;
        }
        let r_max = (0.5 * slot).min(half.y).min(0.18) * 0.9;
        if r_max < 0.03 {
            continue;
        }
        let x = centre.x - half.x + slot * (i as f32 + 0.5);
        let y = centre.y + uni(rng, -(half.y - r_max), half.y - r_max);
        let base = Vec3::new(x, y, z_m);
        match rng.random_range(0..6) {
            0 => {
                // A stack of books or a box.
                let (hx, hy) = (uni(rng, 0.5, 1.0) * r_max, uni(rng, 0.5, 1.0) * r_max);
                let hz = uni(rng, 0.03, 0.15).min(max_h_m / 2.0);
                let m = Material::new(
                    Pattern::Books,
                    pick_color(rng, &BRIGHTS, 0.3),
                    Vec3::ZERO,
                    rng.random(),
                );
                g.cuboid(
                    base + Vec3::Z * hz,
                    Vec3::new(hx, hy, hz),
                    uni(rng, -0.5, 0.5),
                    raw::CLUTTER,
                    m,
                );
            }
            1 | 2 => {
                let r = uni(rng, 0.3, 0.7) * r_max;
                let h = uni(rng, 0.06, 0.3).min(max_h_m);
                g.cylinder(base, r, h, raw::CLUTTER, bright(rng));
            }
            3 => {
                let r = uni(rng, 0.4, 1.0) * r_max;
                let h = uni(rng, 0.04, 0.12).min(max_h_m / 2.0);
                g.ellipsoid(
                    base + Vec3::Z * h,
                    Vec3::new(r, r, h),
                    raw::CLUTTER,
                    bright(rng),
                );
            }
            4 => {
                // A table lamp: base and shade.
                let h = uni(rng, 0.25, 0.45).min(max_h_m);
                g.cylinder(base, 0.02, h * 0.7, raw::LAMP, dark_metal(rng));
                let shade = Material::new(
                    Pattern::Fabric,
                    pick_color(rng, &[[0.9, 0.85, 0.7], [0.8, 0.8, 0.8]], 0.1),
                    Vec3::ZERO,
                    rng.random(),
                );
                g.cylinder(
                    base + Vec3::Z * (h * 0.6),
                    r_max.min(0.12),
                    h * 0.4,
                    raw::LAMP,
                    shade,
                );
            }
            _ => plant(g, rng, base, r_max.min(0.1), max_h_m.min(0.4)),
        }
    }
}

/// A potted plant at local `base`: pot cylinder and a foliage ellipsoid, both labelled plants.
pub fn plant(g: &mut Group, rng: &mut ChaCha8Rng, base: Vec3, r: f32, max_h_m: f32) {
    let pot_h = (r * uni(rng, 1.0, 1.8)).min(max_h_m * 0.4);
    let pot = Material::new(
        Pattern::Metal,
        pick_color(
            rng,
            &[[0.6, 0.3, 0.2], [0.85, 0.85, 0.85], [0.2, 0.2, 0.2]],
            0.1,
        ),
        Vec3::ZERO,
        rng.random(),
    );
    g.cylinder(base, r, pot_h, raw::PLANT, pot);
    let leaf_h = (max_h_m - pot_h).max(0.1) * 0.5;
    let leaves = Material::new(
        Pattern::Leaves,
        Vec3::new(0.08, 0.3, 0.06),
        Vec3::new(0.25, 0.5, 0.12),
        rng.random(),
    );
    g.ellipsoid(
        base + Vec3::Z * (pot_h + leaf_h * 0.9),
        Vec3::new(r * 1.3, r * 1.3, leaf_h),
        raw::PLANT,
        leaves,
    );
}
