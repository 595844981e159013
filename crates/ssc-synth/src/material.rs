//! Per-class surface materials: a base colour, an accent colour and a procedural pattern.
//!
//! The patterns give each class a texture of its own (wood grain, fabric, tiles, asphalt with lane markings,
//! leaves, façade windows, ...), so that a small network can learn classes from appearance as well as from
//! layout. Colours are linear RGB in `[0, 1]`; per-instance colours are drawn by the generators.

use glam::{Vec3, Vec3Swizzles};

use super::noise::{fbm, hash3, value_noise};

/// The procedural pattern of a material, evaluated in the primitive's local frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pattern {
    /// Matte paint with a faint low-frequency mottle (walls, ceilings).
    Paint,
    /// Wooden floor planks of the given width, running along local x.
    Planks {
        /// Plank width in metres.
        width_m: f32,
    },
    /// Square tiles with dark grout (floors, pavements).
    Tiles {
        /// Tile edge in metres.
        size_m: f32,
    },
    /// Woven fabric: fine high-frequency noise (sofas, beds, clothes).
    Fabric,
    /// Wood grain along local x (tables, chairs, shelves).
    Wood,
    /// Laminate furniture faces with door grooves every `width_m` along local x.
    Panels {
        /// Door width in metres.
        width_m: f32,
    },
    /// A screen: dark glass inside a bezel; the screen glows faintly (TVs, monitors).
    Screen,
    /// A bright window pane with a frame and mullions (indoor windows).
    Window,
    /// Book spines: vertical stripes of varied colours.
    Books,
    /// Asphalt: dark grain with lane markings every `lane_width_m` across local y (roads, parking).
    Road {
        /// Distance between lane lines in metres (0: no markings).
        lane_width_m: f32,
    },
    /// Grass and soil: green-brown patches.
    Grass,
    /// Foliage: high-contrast leafy clumps.
    Leaves,
    /// Tree bark: vertical dark streaks.
    Bark,
    /// A building façade with rows of dark windows (`floor_m` storey height).
    Facade {
        /// Storey height in metres.
        floor_m: f32,
    },
    /// Fence slats: vertical bands along local x.
    Slats,
    /// Brushed metal or plastic: smooth with fine streaks (poles, vehicles).
    Metal,
    /// Car body paint with a dark window band on the upper part of the box.
    CarBody,
}

/// A surface material: pattern, base colour, accent colour and a seed for its noise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// The pattern.
    pub pattern: Pattern,
    /// Base colour (linear RGB).
    pub color: Vec3,
    /// Second colour of the pattern (grout, markings, window glass, ...).
    pub accent: Vec3,
    /// Noise seed, so that two instances of a material differ.
    pub seed: u32,
    /// Size of the pattern relative to its design (2: planks, tiles and grain twice as large); 1 by default.
    pub texture_scale: f32,
    /// Contrast of the pattern: the albedo's deviation from `color` is multiplied by it; 1 by default.
    pub contrast: f32,
}

/// What a surface point looks like: diffuse albedo and emitted radiance (linear RGB).
#[derive(Clone, Copy, Debug)]
pub struct Surface {
    /// Diffuse reflectance.
    pub albedo: Vec3,
    /// Emitted light, added after shading.
    pub emission: Vec3,
}

fn stripe(x: f32, period: f32, width: f32) -> bool {
    (x / period).rem_euclid(1.0) * period < width
}

impl Material {
    /// A material with the given pattern and colours.
    pub fn new(pattern: Pattern, color: Vec3, accent: Vec3, seed: u32) -> Material {
        Material {
            pattern,
            color,
            accent,
            seed,
            texture_scale: 1.0,
            contrast: 1.0,
        }
    }

    /// The surface at a point: `local_m` in the primitive's frame, `unit` = `local_m` over the half extents (in
    /// `[-1, 1]` on a box), `normal_local` the local-frame normal. The pattern is evaluated at
    /// `local_m / texture_scale`, and its contrast applied to the albedo (emission, e.g. a window's sky, is left).
    pub fn surface(&self, local_m: Vec3, unit: Vec3, normal_local: Vec3) -> Surface {
        let mut s = self.pattern_surface(local_m / self.texture_scale, unit, normal_local);
        // Exactly the design's albedo at contrast 1 (no rounding through the blend).
        if self.contrast != 1.0 {
            s.albedo = (self.color + (s.albedo - self.color) * self.contrast).max(Vec3::ZERO);
        }
        s
    }

    fn pattern_surface(&self, local_m: Vec3, unit: Vec3, normal_local: Vec3) -> Surface {
        let s = self.seed;
        let (c, a) = (self.color, self.accent);
        let plain = |albedo: Vec3| Surface {
            albedo,
            emission: Vec3::ZERO,
        };
        let side = normal_local.z.abs() < 0.5;
        match self.pattern {
            Pattern::Paint => plain(c * (0.93 + 0.1 * fbm(local_m * 1.5, 3, s))),
            Pattern::Planks { width_m } => {
                let plank = (local_m.y / width_m).floor() as i32;
                let len = 1.2 + 0.8 * hash3(plank, 0, 0, s);
                let seg = ((local_m.x + hash3(plank, 1, 0, s) * len) / len).floor() as i32;
                let tone = 0.75 + 0.4 * hash3(plank, seg, 2, s);
                let grain = value_noise(Vec3::new(local_m.x * 3.0, local_m.y * 60.0, 0.0), s);
                let gap = stripe(local_m.y, width_m, 0.006)
                    || stripe(local_m.x + hash3(plank, 1, 0, s) * len, len, 0.006);
                plain(if gap {
                    c * 0.35
                } else {
                    c * tone * (0.85 + 0.3 * grain)
                })
            }
            Pattern::Tiles { size_m } => {
                let q = if side {
                    Vec3::new(local_m.x + local_m.y, local_m.z, 0.0)
                } else {
                    local_m
                };
                let grout = stripe(q.x, size_m, 0.012) || stripe(q.y, size_m, 0.012);
                let (ix, iy) = ((q.x / size_m).floor() as i32, (q.y / size_m).floor() as i32);
                let tone = 0.9 + 0.15 * hash3(ix, iy, 0, s) + 0.05 * value_noise(q * 20.0, s);
                plain(if grout { a } else { c * tone })
            }
            Pattern::Fabric => {
                let weave = value_noise(local_m * 180.0, s) * 0.5
                    + value_noise(local_m * 40.0, s + 1) * 0.5;
                plain(c * (0.72 + 0.45 * weave))
            }
            Pattern::Wood => {
                let ring = (local_m.y * 40.0
                    + local_m.z * 40.0
                    + 6.0 * fbm(local_m * Vec3::new(2.0, 8.0, 8.0), 3, s))
                .sin();
                plain(c.lerp(a, 0.5 + 0.5 * ring) * (0.9 + 0.2 * value_noise(local_m * 30.0, s)))
            }
            Pattern::Panels { width_m } => {
                let groove = side
                    && (stripe(local_m.x + 10.0 * width_m, width_m, 0.012)
                        || stripe(local_m.z, 0.6, 0.01));
                let knob = side
                    && ((local_m.x + 10.0 * width_m).rem_euclid(width_m) - 0.85 * width_m).abs()
                        < 0.02
                    && (local_m.z - 0.05).rem_euclid(0.6) < 0.05;
                plain(if groove {
                    c * 0.45
                } else if knob {
                    a
                } else {
                    c * (0.95 + 0.08 * fbm(local_m * 4.0, 2, s))
                })
            }
            Pattern::Screen => {
                let face = unit.xz().abs().max_element() < 0.9 && normal_local.y.abs() > 0.5;
                if face {
                    let glow = a * (0.5 + 0.5 * fbm(local_m * 3.0, 3, s));
                    Surface {
                        albedo: Vec3::splat(0.03),
                        emission: glow,
                    }
                } else {
                    plain(c)
                }
            }
            Pattern::Window => {
                let frame = unit.xz().abs().max_element() > 0.9;
                let mullion = unit.x.abs() < 0.03 || unit.z.abs() < 0.03;
                if frame || mullion || normal_local.y.abs() < 0.5 {
                    plain(c)
                } else {
                    let sky = a
                        * (0.8 + 0.4 * (0.5 + 0.5 * unit.z))
                        * (0.9 + 0.2 * fbm(local_m * 2.0, 3, s));
                    Surface {
                        albedo: Vec3::splat(0.1),
                        emission: sky,
                    }
                }
            }
            Pattern::Books => {
                let w = 0.025 + 0.02 * hash3((local_m.x * 30.0).floor() as i32, 0, 0, s);
                let i = (local_m.x / w).floor() as i32;
                let tint = Vec3::new(hash3(i, 1, 0, s), hash3(i, 2, 0, s), hash3(i, 3, 0, s));
                plain(c.lerp(tint, 0.7) * (0.6 + 0.4 * hash3(i, 4, 0, s)))
            }
            Pattern::Road { lane_width_m } => {
                let grain = 0.75
                    + 0.35 * value_noise(local_m * 25.0, s)
                    + 0.15 * fbm(local_m * 0.7, 3, s + 3);
                let mut col = c * grain;
                if lane_width_m > 0.0 {
                    let dashed =
                        stripe(local_m.y + 0.06, lane_width_m, 0.12) && stripe(local_m.x, 9.0, 3.0);
                    if dashed && !side {
                        col = a * (0.85 + 0.15 * value_noise(local_m * 40.0, s));
                    }
                }
                plain(col)
            }
            Pattern::Grass => {
                let patch = fbm(local_m * 0.8, 3, s);
                let blade = value_noise(local_m * 30.0, s + 5);
                plain(c.lerp(a, patch) * (0.7 + 0.5 * blade))
            }
            Pattern::Leaves => {
                let clump = fbm(local_m * 6.0, 4, s);
                plain(c.lerp(a, clump) * (0.45 + 0.9 * value_noise(local_m * 20.0, s + 1)))
            }
            Pattern::Bark => {
                let streak = value_noise(
                    Vec3::new(local_m.x * 40.0, local_m.y * 40.0, local_m.z * 3.0),
                    s,
                );
                plain(c * (0.55 + 0.6 * streak))
            }
            Pattern::Facade { floor_m } => {
                let along = local_m.x + local_m.y;
                let win_w = 1.2 + 0.6 * hash3(0, 0, 1, s);
                let bay = win_w * 2.0;
                let in_window = side
                    && (along / bay).rem_euclid(1.0) > 0.25
                    && (along / bay).rem_euclid(1.0) < 0.25 + win_w / bay
                    && (local_m.z / floor_m).rem_euclid(1.0) > 0.3
                    && (local_m.z / floor_m).rem_euclid(1.0) < 0.85
                    && unit.z > -0.85;
                if in_window {
                    let i = (along / bay).floor() as i32;
                    let j = (local_m.z / floor_m).floor() as i32;
                    plain(a * (0.6 + 0.8 * hash3(i, j, 5, s)))
                } else {
                    plain(c * (0.85 + 0.25 * fbm(local_m * 2.0, 3, s)))
                }
            }
            Pattern::Slats => {
                let gap = stripe(local_m.x + local_m.y, 0.15, 0.03);
                plain(if gap {
                    c * 0.4
                } else {
                    c * (0.85 + 0.25 * value_noise(local_m * 12.0, s))
                })
            }
            Pattern::Metal => plain(
                c * (0.9
                    + 0.15
                        * value_noise(
                            Vec3::new(local_m.x * 5.0, local_m.y * 5.0, local_m.z * 80.0),
                            s,
                        )),
            ),
            Pattern::CarBody => {
                let window = side
                    && unit.z > 0.15
                    && unit.z < 0.85
                    && unit.x.abs() < 0.85
                    && unit.y.abs() < 0.95;
                plain(if window {
                    a
                } else {
                    c * (0.9 + 0.1 * value_noise(local_m * 8.0, s))
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A window pane emits light and its frame does not; the frame is the outer 10% of the face.
    #[test]
    fn window_frame_and_pane() {
        let m = Material::new(
            Pattern::Window,
            Vec3::splat(0.8),
            Vec3::new(0.6, 0.7, 0.9),
            1,
        );
        let pane = m.surface(
            Vec3::ZERO,
            Vec3::new(0.5, -1.0, 0.4),
            Vec3::new(0.0, -1.0, 0.0),
        );
        let frame = m.surface(
            Vec3::ZERO,
            Vec3::new(0.95, -1.0, 0.4),
            Vec3::new(0.0, -1.0, 0.0),
        );
        assert!(pane.emission.max_element() > 0.3);
        assert_eq!(frame.emission, Vec3::ZERO);
    }
}
