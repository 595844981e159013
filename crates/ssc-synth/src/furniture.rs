//! Indoor furniture built from primitives in a local frame (x along the width, y toward the front, z up, origin
//! at the centre of the footprint on the floor), with NYU raw labels and class materials.

use glam::{Vec2, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::geometry::Shape;
use super::material::{Material, Pattern};
use super::scene::SceneBuilder;

mod small;

pub use small::{clutter, plant};

/// Raw NYU ids (SSCNet `p5d36class`, `docs/data-formats.md` §1a) used by the indoor generator, with the 12-class id
/// that `NYU_37_TO_12` sends each one to.
pub mod raw {
    /// ceiling → 1 ceiling.
    pub const CEILING: u16 = 1;
    /// floor → 2 floor.
    pub const FLOOR: u16 = 2;
    /// wall → 3 wall.
    pub const WALL: u16 = 3;
    /// window → 4 window.
    pub const WINDOW: u16 = 4;
    /// door → 11 objs.
    pub const DOOR: u16 = 5;
    /// chair → 5 chair.
    pub const CHAIR: u16 = 6;
    /// bed → 6 bed.
    pub const BED: u16 = 7;
    /// sofa → 7 sofa.
    pub const SOFA: u16 = 8;
    /// table → 8 table.
    pub const TABLE: u16 = 9;
    /// side_table → 8 table.
    pub const SIDE_TABLE: u16 = 10;
    /// bookshelf → 10 furn.
    pub const BOOKSHELF: u16 = 11;
    /// kitchen_cabinet → 10 furn.
    pub const KITCHEN_CABINET: u16 = 12;
    /// closets_wardrobes_cabinets → 10 furn.
    pub const WARDROBE: u16 = 13;
    /// lamp → 11 objs.
    pub const LAMP: u16 = 14;
    /// computer → 9 tvs.
    pub const COMPUTER: u16 = 16;
    /// desk → 8 table.
    pub const DESK: u16 = 17;
    /// pillow → 11 objs.
    pub const PILLOW: u16 = 22;
    /// plants → 11 objs.
    pub const PLANT: u16 = 24;
    /// night_stand → 10 furn.
    pub const NIGHT_STAND: u16 = 27;
    /// trash_can → 11 objs.
    pub const TRASH_CAN: u16 = 32;
    /// tvs → 9 tvs.
    pub const TV: u16 = 33;
    /// dont_care → 11 objs (books, boxes, pictures: NYU's "otherprop" clutter).
    pub const CLUTTER: u16 = 36;
}

/// A uniform draw in `[a, b)`.
pub fn uni(rng: &mut ChaCha8Rng, a: f32, b: f32) -> f32 {
    if b > a { rng.random_range(a..b) } else { a }
}

/// One of `choices`, with every channel scaled by a random factor in `[1 - amount, 1 + amount]`.
pub fn pick_color(rng: &mut ChaCha8Rng, choices: &[[f32; 3]], amount: f32) -> Vec3 {
    let c = choices[rng.random_range(0..choices.len())];
    let k = uni(rng, 1.0 - amount, 1.0 + amount);
    Vec3::new(
        c[0] * k * uni(rng, 0.95, 1.05),
        c[1] * k * uni(rng, 0.95, 1.05),
        c[2] * k * uni(rng, 0.95, 1.05),
    )
    .clamp(Vec3::ZERO, Vec3::ONE)
}

const WOODS: [[f32; 3]; 5] = [
    [0.45, 0.28, 0.15],
    [0.6, 0.42, 0.25],
    [0.28, 0.16, 0.08],
    [0.72, 0.56, 0.38],
    [0.52, 0.3, 0.18],
];
const FABRICS: [[f32; 3]; 8] = [
    [0.4, 0.4, 0.42],
    [0.12, 0.22, 0.5],
    [0.55, 0.12, 0.1],
    [0.2, 0.38, 0.22],
    [0.7, 0.6, 0.45],
    [0.12, 0.12, 0.14],
    [0.45, 0.3, 0.5],
    [0.6, 0.45, 0.2],
];
const LAMINATES: [[f32; 3]; 5] = [
    [0.82, 0.82, 0.8],
    [0.55, 0.55, 0.56],
    [0.2, 0.2, 0.22],
    [0.62, 0.48, 0.32],
    [0.7, 0.74, 0.78],
];
pub(super) const BRIGHTS: [[f32; 3]; 7] = [
    [0.8, 0.15, 0.1],
    [0.1, 0.5, 0.8],
    [0.9, 0.75, 0.1],
    [0.2, 0.7, 0.3],
    [0.9, 0.9, 0.88],
    [0.6, 0.2, 0.6],
    [0.95, 0.5, 0.1],
];

/// A wood material of a random tone.
pub fn wood(rng: &mut ChaCha8Rng) -> Material {
    let c = pick_color(rng, &WOODS, 0.15);
    Material::new(Pattern::Wood, c, c * 0.6, rng.random())
}
/// An upholstery fabric of a random colour.
pub fn fabric(rng: &mut ChaCha8Rng) -> Material {
    Material::new(
        Pattern::Fabric,
        pick_color(rng, &FABRICS, 0.2),
        Vec3::ZERO,
        rng.random(),
    )
}
/// Cabinet laminate with door grooves of `door_w_m`.
pub fn panels(rng: &mut ChaCha8Rng, door_w_m: f32) -> Material {
    let c = pick_color(rng, &LAMINATES, 0.1);
    Material::new(
        Pattern::Panels { width_m: door_w_m },
        c,
        Vec3::splat(0.7),
        rng.random(),
    )
}
/// A brightly coloured plastic or ceramic (small objects).
pub fn bright(rng: &mut ChaCha8Rng) -> Material {
    Material::new(
        Pattern::Metal,
        pick_color(rng, &BRIGHTS, 0.2),
        Vec3::ZERO,
        rng.random(),
    )
}
/// Dark metal or plastic (legs, frames, stands).
pub fn dark_metal(rng: &mut ChaCha8Rng) -> Material {
    Material::new(
        Pattern::Metal,
        Vec3::splat(uni(rng, 0.05, 0.3)),
        Vec3::ZERO,
        rng.random(),
    )
}

/// Places parts of one furniture group: local coordinates → world, with the group's yaw.
pub struct Group<'a> {
    /// Where parts go.
    pub builder: &'a mut SceneBuilder,
    /// World position of the local origin (floor level at the footprint centre, or a table top).
    pub origin_m: Vec3,
    /// Rotation of the group about z.
    pub yaw_rad: f32,
}

impl Group<'_> {
    fn world(&self, l: Vec3) -> Vec3 {
        let (s, c) = self.yaw_rad.sin_cos();
        self.origin_m + Vec3::new(c * l.x - s * l.y, s * l.x + c * l.y, l.z)
    }
    /// A box centred at local `c` with half extents `half`, turned by `yaw` within the group.
    pub fn cuboid(&mut self, c: Vec3, half: Vec3, yaw: f32, label: u16, m: Material) {
        let shape = Shape::Box {
            center_m: self.world(c),
            half_m: half,
            yaw_rad: self.yaw_rad + yaw,
        };
        self.builder.solid(shape, label, m);
    }
    /// A box from local min corner `lo` to max corner `hi`.
    pub fn span(&mut self, lo: Vec3, hi: Vec3, label: u16, m: Material) {
        self.cuboid(0.5 * (lo + hi), 0.5 * (hi - lo), 0.0, label, m);
    }
    /// A vertical cylinder standing at local `base`.
    pub fn cylinder(&mut self, base: Vec3, radius_m: f32, height_m: f32, label: u16, m: Material) {
        self.builder.solid(
            Shape::Cylinder {
                base_m: self.world(base),
                radius_m,
                height_m,
            },
            label,
            m,
        );
    }
    /// An ellipsoid at local `c`.
    pub fn ellipsoid(&mut self, c: Vec3, radii: Vec3, label: u16, m: Material) {
        let shape = Shape::Ellipsoid {
            center_m: self.world(c),
            radii_m: radii,
            yaw_rad: self.yaw_rad,
        };
        self.builder.solid(shape, label, m);
    }

    /// Four square legs of side `leg_m` under a top of `size` = (width, depth, leg height), inset by `inset_m`.
    fn legs(&mut self, size: Vec3, leg_m: f32, inset_m: f32, label: u16, m: Material) {
        let (w, d, h) = (size.x, size.y, size.z);
        for (sx, sy) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
            let c = Vec3::new(
                sx * (w / 2.0 - inset_m - leg_m / 2.0),
                sy * (d / 2.0 - inset_m - leg_m / 2.0),
                h / 2.0,
            );
            self.cuboid(
                c,
                Vec3::new(leg_m / 2.0, leg_m / 2.0, h / 2.0),
                0.0,
                label,
                m,
            );
        }
    }
}

/// A bed `w × d` (head at local -y), frame, mattress, headboard, a blanket and pillows.
pub fn bed(g: &mut Group, rng: &mut ChaCha8Rng, w: f32, d: f32) {
    let frame = wood(rng);
    let frame_h = uni(rng, 0.25, 0.35);
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, 0.0),
        Vec3::new(w / 2.0, d / 2.0, frame_h),
        raw::BED,
        frame,
    );
    let mat_h = frame_h + uni(rng, 0.15, 0.22);
    let sheet = Material::new(
        Pattern::Fabric,
        pick_color(rng, &[[0.85, 0.85, 0.82], [0.75, 0.8, 0.85]], 0.05),
        Vec3::ZERO,
        rng.random(),
    );
    g.span(
        Vec3::new(-w / 2.0 + 0.03, -d / 2.0 + 0.08, frame_h),
        Vec3::new(w / 2.0 - 0.03, d / 2.0 - 0.03, mat_h),
        raw::BED,
        sheet,
    );
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, 0.0),
        Vec3::new(w / 2.0, -d / 2.0 + 0.07, uni(rng, 0.8, 1.15)),
        raw::BED,
        frame,
    );
    let blanket_y = uni(rng, -0.1, 0.15) * d;
    g.span(
        Vec3::new(-w / 2.0 + 0.01, blanket_y, mat_h - 0.1),
        Vec3::new(w / 2.0 - 0.01, d / 2.0 - 0.01, mat_h + 0.04),
        raw::BED,
        fabric(rng),
    );
    let n = if w > 1.3 { 2 } else { 1 };
    let pillow = fabric(rng);
    for i in 0..n {
        let x = (i as f32 + 0.5) * w / n as f32 - w / 2.0;
        let c = Vec3::new(x, -d / 2.0 + 0.28, mat_h + 0.06);
        g.ellipsoid(
            c,
            Vec3::new((w / n as f32) * 0.38, 0.17, 0.07),
            raw::PILLOW,
            pillow,
        );
    }
}

/// A sofa `w × d`: seat, back, arms and a few cushions.
pub fn sofa(g: &mut Group, rng: &mut ChaCha8Rng, w: f32, d: f32) {
    let cloth = fabric(rng);
    let seat_h = uni(rng, 0.38, 0.46);
    let arm = uni(rng, 0.12, 0.22);
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, 0.0),
        Vec3::new(w / 2.0, d / 2.0, seat_h),
        raw::SOFA,
        cloth,
    );
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, seat_h),
        Vec3::new(w / 2.0, -d / 2.0 + 0.2, uni(rng, 0.75, 0.95)),
        raw::SOFA,
        cloth,
    );
    let arm_h = seat_h + uni(rng, 0.15, 0.25);
    for s in [-1.0, 1.0] {
        let x0 = if s < 0.0 { -w / 2.0 } else { w / 2.0 - arm };
        g.span(
            Vec3::new(x0, -d / 2.0, seat_h),
            Vec3::new(x0 + arm, d / 2.0, arm_h),
            raw::SOFA,
            cloth,
        );
    }
    let n = rng.random_range(0..3);
    for i in 0..n {
        let x = -w / 2.0 + arm + 0.25 + i as f32 * 0.55;
        if x > w / 2.0 - arm - 0.2 {
            break;
        }
        g.cuboid(
            Vec3::new(x, -d / 2.0 + 0.3, seat_h + 0.2),
            Vec3::new(0.2, 0.07, 0.18),
            uni(rng, -0.2, 0.2),
            raw::PILLOW,
            fabric(rng),
        );
    }
}

/// A chair facing local +y: four legs, seat and back.
pub fn chair(g: &mut Group, rng: &mut ChaCha8Rng, w: f32, d: f32) {
    let m = if rng.random_bool(0.5) {
        wood(rng)
    } else {
        bright(rng)
    };
    let seat_h = uni(rng, 0.42, 0.5);
    g.legs(Vec3::new(w, d, seat_h - 0.04), 0.035, 0.01, raw::CHAIR, m);
    let seat = if rng.random_bool(0.5) { fabric(rng) } else { m };
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, seat_h - 0.04),
        Vec3::new(w / 2.0, d / 2.0, seat_h),
        raw::CHAIR,
        seat,
    );
    let back_h = seat_h + uni(rng, 0.35, 0.5);
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, seat_h),
        Vec3::new(w / 2.0, -d / 2.0 + 0.04, back_h),
        raw::CHAIR,
        m,
    );
}

/// A table `w × d × h` (`label` table, side table or desk) with objects on top.
pub fn table(
    g: &mut Group,
    rng: &mut ChaCha8Rng,
    w: f32,
    d: f32,
    h: f32,
    label: u16,
    ceiling_m: f32,
) {
    let m = wood(rng);
    let leg_m = uni(rng, 0.04, 0.07);
    g.legs(Vec3::new(w, d, h - 0.04), leg_m, 0.03, label, m);
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, h - 0.04),
        Vec3::new(w / 2.0, d / 2.0, h),
        label,
        m,
    );
    if label == raw::DESK && rng.random_bool(0.6) {
        // A drawer block under one side.
        let dw = (0.4f32).min(w * 0.4);
        g.span(
            Vec3::new(w / 2.0 - dw - 0.02, -d / 2.0 + 0.02, 0.0),
            Vec3::new(w / 2.0 - 0.02, d / 2.0 - 0.02, h - 0.04),
            label,
            panels(rng, dw),
        );
    }
    let count = ((w / 0.3) as usize).clamp(1, 5);
    clutter(
        g,
        rng,
        Vec2::ZERO,
        Vec2::new(w / 2.0 - 0.05, d / 2.0 - 0.05),
        h,
        count,
        (ceiling_m - h - 0.3).min(0.5),
    );
}

/// A cabinet block `w × d × h` with door panels, optionally with objects on top.
pub fn cabinet(
    g: &mut Group,
    rng: &mut ChaCha8Rng,
    w: f32,
    d: f32,
    h: f32,
    label: u16,
    ceiling_m: f32,
) {
    let door = w / (w / 0.5).round().max(1.0);
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, 0.0),
        Vec3::new(w / 2.0, d / 2.0, h),
        label,
        panels(rng, door),
    );
    if h < 1.3 {
        let count = ((w / 0.35) as usize).clamp(1, 4);
        clutter(
            g,
            rng,
            Vec2::ZERO,
            Vec2::new(w / 2.0 - 0.05, d / 2.0 - 0.05),
            h,
            count,
            (ceiling_m - h - 0.2).min(0.5),
        );
    }
}

/// An open bookshelf: sides, top, bottom, back and shelves, with books and objects on the shelves.
pub fn bookshelf(g: &mut Group, rng: &mut ChaCha8Rng, w: f32, d: f32, h: f32) {
    let m = if rng.random_bool(0.5) {
        wood(rng)
    } else {
        panels(rng, w)
    };
    let t = 0.025;
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, 0.0),
        Vec3::new(-w / 2.0 + t, d / 2.0, h),
        raw::BOOKSHELF,
        m,
    );
    g.span(
        Vec3::new(w / 2.0 - t, -d / 2.0, 0.0),
        Vec3::new(w / 2.0, d / 2.0, h),
        raw::BOOKSHELF,
        m,
    );
    g.span(
        Vec3::new(-w / 2.0, -d / 2.0, 0.0),
        Vec3::new(w / 2.0, -d / 2.0 + 0.015, h),
        raw::BOOKSHELF,
        m,
    );
    let shelves = ((h / uni(rng, 0.3, 0.42)) as usize).max(2);
    let pitch = (h - t) / shelves as f32;
    for i in 0..=shelves {
        let z = i as f32 * pitch;
        g.span(
            Vec3::new(-w / 2.0, -d / 2.0, z),
            Vec3::new(w / 2.0, d / 2.0, z + t),
            raw::BOOKSHELF,
            m,
        );
        if i < shelves {
            let slots = ((w / 0.25) as usize).max(1);
            for s in 0..slots {
                let x0 = -w / 2.0 + t + s as f32 * (w - 2.0 * t) / slots as f32;
                let x1 = x0 + (w - 2.0 * t) / slots as f32 - 0.01;
                if rng.random_bool(0.65) {
                    let bh = uni(rng, 0.5, 0.9) * (pitch - t);
                    let books = Material::new(
                        Pattern::Books,
                        pick_color(rng, &BRIGHTS, 0.3),
                        Vec3::ZERO,
                        rng.random(),
                    );
                    g.span(
                        Vec3::new(x0, -d / 2.0 + 0.02, z + t),
                        Vec3::new(x1, d / 2.0 - uni(rng, 0.02, 0.1), z + t + bh),
                        raw::CLUTTER,
                        books,
                    );
                } else if rng.random_bool(0.5) {
                    let base = Vec3::new(0.5 * (x0 + x1), 0.0, z + t);
                    let r = (0.5 * (x1 - x0)).min(d / 2.0) * 0.6;
                    g.cylinder(
                        base,
                        r,
                        uni(rng, 0.3, 0.8) * (pitch - t),
                        raw::CLUTTER,
                        bright(rng),
                    );
                }
            }
        }
    }
}

/// A TV (or a computer monitor, by `label`) of `w × h` standing on a surface at local z = 0, screen facing +y.
pub fn screen(g: &mut Group, rng: &mut ChaCha8Rng, w: f32, h: f32, label: u16) {
    let bezel = dark_metal(rng);
    let glow = Vec3::new(
        uni(rng, 0.02, 0.25),
        uni(rng, 0.02, 0.25),
        uni(rng, 0.05, 0.35),
    );
    let panel = Material::new(Pattern::Screen, bezel.color, glow, rng.random());
    g.cylinder(Vec3::ZERO, 0.04, 0.08, label, bezel);
    g.span(
        Vec3::new(-w / 2.0, -0.03, 0.06),
        Vec3::new(w / 2.0, 0.03, 0.06 + h),
        label,
        panel,
    );
}

/// A floor lamp at the local origin.
pub fn floor_lamp(g: &mut Group, rng: &mut ChaCha8Rng, h: f32) {
    let m = dark_metal(rng);
    g.cylinder(Vec3::ZERO, 0.14, 0.03, raw::LAMP, m);
    g.cylinder(Vec3::ZERO, 0.015, h - 0.3, raw::LAMP, m);
    let shade = Material::new(
        Pattern::Fabric,
        Vec3::new(0.9, 0.85, 0.7),
        Vec3::ZERO,
        rng.random(),
    );
    g.cylinder(Vec3::Z * (h - 0.32), 0.2, 0.32, raw::LAMP, shade);
}
