//! Furniture lists per room type (bedroom, living room, dining room, office) and their placement.

use glam::{Vec2, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::room::{Footprint, Room};
use crate::furniture::{self as f, Group, raw, uni};
use crate::scene::SceneBuilder;

/// The room type decides the furniture list.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum RoomKind {
    Bedroom,
    Living,
    Dining,
    Office,
}

pub(super) fn furnish(b: &mut SceneBuilder, room: &mut Room, rng: &mut ChaCha8Rng) {
    let kind = [
        RoomKind::Bedroom,
        RoomKind::Living,
        RoomKind::Dining,
        RoomKind::Office,
    ][rng.random_range(0..4)];
    let ceil = room.height_m;
    let put = |b: &mut SceneBuilder,
               at: Option<(Vec3, f32)>,
               build: &mut dyn FnMut(&mut Group, &mut ChaCha8Rng),
               rng: &mut ChaCha8Rng| {
        if let Some((origin_m, yaw_rad)) = at {
            build(
                &mut Group {
                    builder: b,
                    origin_m,
                    yaw_rad,
                },
                rng,
            );
        }
    };
    match kind {
        RoomKind::Bedroom => {
            let (w, d) = (uni(rng, 0.9, 1.8), uni(rng, 1.9, 2.1));
            let at = room.against_wall(rng, w, d, None, false);
            put(b, at, &mut |g, r| f::bed(g, r, w, d), rng);
            for _ in 0..rng.random_range(1..3) {
                let s = uni(rng, 0.4, 0.55);
                let at = room.against_wall(rng, s, s * 0.9, None, false);
                let v = uni(rng, 0.5, 0.62);
                put(
                    b,
                    at,
                    &mut |g, r| f::cabinet(g, r, s, s * 0.9, v, raw::NIGHT_STAND, ceil),
                    rng,
                );
            }
            let (w, h) = (uni(rng, 0.8, 2.0), uni(rng, 1.8, 2.2).min(ceil - 0.1));
            let at = room.against_wall(rng, w, 0.6, None, true);
            put(
                b,
                at,
                &mut |g, r| f::cabinet(g, r, w, 0.6, h, raw::WARDROBE, ceil),
                rng,
            );
        }
        RoomKind::Living => {
            let (w, d) = (uni(rng, 1.5, 2.4), uni(rng, 0.82, 0.98));
            let at = room.against_wall(rng, w, d, None, false);
            put(b, at, &mut |g, r| f::sofa(g, r, w, d), rng);
            if let Some((c, _)) = at {
                let (tw, td) = (uni(rng, 0.8, 1.2), uni(rng, 0.45, 0.7));
                let near = room.free(rng, tw, td, Some((c.truncate(), 1.3)));
                let v = uni(rng, 0.38, 0.48);
                put(
                    b,
                    near,
                    &mut |g, r| f::table(g, r, tw, td, v, raw::SIDE_TABLE, ceil),
                    rng,
                );
            }
            let (sw, sh) = (uni(rng, 1.0, 1.8), uni(rng, 0.4, 0.6));
            let at = room.against_wall(rng, sw, 0.45, None, false);
            let tv_w = uni(rng, 0.8, sw.min(1.5));
            put(
                b,
                at,
                &mut |g, r| {
                    f::cabinet(g, r, sw, 0.45, sh, raw::WARDROBE, 0.0);
                    let (origin_m, yaw_rad) = (g.origin_m + Vec3::Z * sh, g.yaw_rad);
                    let mut top = Group {
                        builder: &mut *g.builder,
                        origin_m,
                        yaw_rad,
                    };
                    f::screen(&mut top, r, tv_w, tv_w * 0.58, raw::TV);
                },
                rng,
            );
            for _ in 0..rng.random_range(0..3) {
                let s = uni(rng, 0.6, 0.85);
                let at = room.free(rng, s, s, None);
                put(b, at, &mut |g, r| f::chair(g, r, s, s), rng);
            }
        }
        RoomKind::Dining => {
            let (w, d) = (uni(rng, 0.9, 1.8), uni(rng, 0.75, 1.0));
            let at = room.free(rng, w, d, Some((room.size / 2.0, 0.6)));
            let v = uni(rng, 0.72, 0.77);
            put(
                b,
                at,
                &mut |g, r| f::table(g, r, w, d, v, raw::TABLE, ceil),
                rng,
            );
            if let Some((c, yaw)) = at {
                for i in 0..rng.random_range(2..7) {
                    let side = i % 4;
                    let (along, off) = if side < 2 { (w, d) } else { (d, w) };
                    let s = uni(rng, -0.3, 0.3) * along;
                    let local = match side {
                        0 => Vec2::new(s, -off / 2.0 - 0.2),
                        1 => Vec2::new(s, off / 2.0 + 0.2),
                        2 => Vec2::new(-off / 2.0 - 0.2, s),
                        _ => Vec2::new(off / 2.0 + 0.2, s),
                    };
                    let world = c.truncate() + Vec2::from_angle(yaw).rotate(local);
                    let facing = (c.truncate() - world).to_angle() - std::f32::consts::FRAC_PI_2
                        + uni(rng, -0.3, 0.3);
                    let cw = uni(rng, 0.42, 0.5);
                    let fp = Footprint {
                        centre: world,
                        half: Vec2::splat(cw / 2.0),
                        yaw: facing,
                    };
                    if room.fits(&fp) {
                        room.placed.push(fp);
                        put(
                            b,
                            Some((world.extend(0.0), facing)),
                            &mut |g, r| f::chair(g, r, cw, cw),
                            rng,
                        );
                    }
                }
            }
            let (kw, kh) = (uni(rng, 1.2, 3.0), uni(rng, 0.86, 0.92));
            let at = room.against_wall(rng, kw, 0.6, None, false);
            put(
                b,
                at,
                &mut |g, r| f::cabinet(g, r, kw, 0.6, kh, raw::KITCHEN_CABINET, ceil),
                rng,
            );
        }
        RoomKind::Office => {
            let (w, d) = (uni(rng, 1.0, 1.8), uni(rng, 0.6, 0.8));
            let at = room.against_wall(rng, w, d, None, false);
            let mw = uni(rng, 0.45, 0.65);
            put(
                b,
                at,
                &mut |g, r| {
                    let h = uni(r, 0.72, 0.76);
                    f::table(g, r, w, d, h, raw::DESK, ceil);
                    let (s, c) = g.yaw_rad.sin_cos();
                    let (origin_m, yaw_rad) = (
                        g.origin_m + Vec3::new(s * d * 0.3, -c * d * 0.3, h),
                        g.yaw_rad,
                    );
                    let mut top = Group {
                        builder: &mut *g.builder,
                        origin_m,
                        yaw_rad,
                    };
                    f::screen(&mut top, r, mw, mw * 0.6, raw::COMPUTER);
                },
                rng,
            );
            if let Some((c, yaw)) = at {
                let front =
                    c.truncate() + Vec2::from_angle(yaw).rotate(Vec2::new(0.0, d / 2.0 + 0.35));
                let cw = uni(rng, 0.45, 0.55);
                let fp = Footprint {
                    centre: front,
                    half: Vec2::splat(cw / 2.0),
                    yaw: yaw + std::f32::consts::PI + uni(rng, -0.5, 0.5),
                };
                if room.fits(&fp) {
                    room.placed.push(fp);
                    put(
                        b,
                        Some((front.extend(0.0), fp.yaw)),
                        &mut |g, r| f::chair(g, r, cw, cw),
                        rng,
                    );
                }
            }
            let at = room.free(rng, 0.3, 0.3, None);
            let v = uni(rng, 0.3, 0.45);
            put(
                b,
                at,
                &mut |g, r| g.cylinder(Vec3::ZERO, 0.14, v, raw::TRASH_CAN, f::bright(r)),
                rng,
            );
        }
    }
    // Shared extras: shelves, cabinets, lamps, plants, another table.
    for _ in 0..rng.random_range(1..4) {
        let (w, h) = (uni(rng, 0.6, 1.3), uni(rng, 1.0, 2.1).min(ceil - 0.1));
        let at = room.against_wall(rng, w, 0.34, None, h > 0.9);
        put(b, at, &mut |g, r| f::bookshelf(g, r, w, 0.34, h), rng);
    }
    if rng.random_bool(0.5) {
        let (w, h) = (uni(rng, 0.6, 1.6), uni(rng, 0.7, 1.2));
        let at = room.against_wall(rng, w, 0.45, None, h > 0.9);
        put(
            b,
            at,
            &mut |g, r| f::cabinet(g, r, w, 0.45, h, raw::WARDROBE, ceil),
            rng,
        );
    }
    if rng.random_bool(0.5) {
        let at = room.free(rng, 0.35, 0.35, None);
        let v = uni(rng, 1.4, 1.75);
        put(b, at, &mut |g, r| f::floor_lamp(g, r, v), rng);
    }
    for _ in 0..rng.random_range(0..3) {
        let r0 = uni(rng, 0.12, 0.22);
        let at = room.free(rng, 2.0 * r0, 2.0 * r0, None);
        let v = uni(rng, 0.5, 1.3);
        put(b, at, &mut |g, r| f::plant(g, r, Vec3::ZERO, r0, v), rng);
    }
    if rng.random_bool(0.4) {
        let s = uni(rng, 0.45, 0.6);
        let at = room.free(rng, s, s, None);
        let v = uni(rng, 0.45, 0.6);
        put(
            b,
            at,
            &mut |g, r| f::table(g, r, s, s, v, raw::SIDE_TABLE, ceil),
            rng,
        );
    }
    if rng.random_bool(0.3) {
        let s = uni(rng, 0.45, 0.55);
        let at = room.free(rng, s, s, None);
        put(b, at, &mut |g, r| f::chair(g, r, s, s), rng);
    }
}
