//! Floor-plan bookkeeping of a room: oriented footprints, collision tests and wall placement.

use glam::{Vec2, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::{ATTEMPTS, CLEARANCE_M};
use crate::furniture::uni;

/// An oriented rectangle on the floor.
#[derive(Clone, Copy, Debug)]
pub(super) struct Footprint {
    pub(super) centre: Vec2,
    pub(super) half: Vec2,
    pub(super) yaw: f32,
}

impl Footprint {
    fn axes(&self) -> [Vec2; 2] {
        let (s, c) = self.yaw.sin_cos();
        [Vec2::new(c, s), Vec2::new(-s, c)]
    }
    fn corners(&self) -> [Vec2; 4] {
        let [ax, ay] = self.axes();
        [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .map(|(sx, sy)| self.centre + ax * (sx * self.half.x) + ay * (sy * self.half.y))
    }
    /// Separating-axis test of two rectangles grown by `clearance`.
    pub(super) fn overlaps(&self, other: &Footprint, clearance: f32) -> bool {
        let (ca, cb) = (self.corners(), other.corners());
        for axis in self.axes().into_iter().chain(other.axes()) {
            let proj = |cs: &[Vec2; 4]| {
                cs.iter()
                    .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), c| {
                        (lo.min(c.dot(axis)), hi.max(c.dot(axis)))
                    })
            };
            let ((a0, a1), (b0, b1)) = (proj(&ca), proj(&cb));
            if a1 + clearance < b0 || b1 + clearance < a0 {
                return false;
            }
        }
        true
    }
}

/// Room dimensions and what is placed so far.
pub(super) struct Room {
    pub(super) size: Vec2,
    pub(super) height_m: f32,
    pub(super) placed: Vec<Footprint>,
    /// Wall stretches taken by tall items or openings: (wall, from, to).
    pub(super) wall_taken: Vec<(usize, f32, f32)>,
}

impl Room {
    /// True when the span of width `w` centred at `s` along wall `wall` overlaps one already taken (a door,
    /// a window, a picture or tall furniture).
    pub(super) fn wall_span_taken(&self, wall: usize, s: f32, w: f32) -> bool {
        self.wall_taken
            .iter()
            .any(|&(k, a, b)| k == wall && s + w / 2.0 > a && s - w / 2.0 < b)
    }
    /// Marks the span of width `w` centred at `s` along wall `wall` as taken.
    pub(super) fn take_wall_span(&mut self, wall: usize, s: f32, w: f32) {
        self.wall_taken.push((wall, s - w / 2.0, s + w / 2.0));
    }
    pub(super) fn wall_len(&self, wall: usize) -> f32 {
        if wall.is_multiple_of(2) {
            self.size.x
        } else {
            self.size.y
        }
    }
    /// Point at distance `s` along wall `wall` (walls 0..4: y = 0, x = Lx, y = Ly, x = 0, counter-clockwise),
    /// its inward normal and the yaw that turns local +y onto that normal.
    pub(super) fn wall_frame(&self, wall: usize, s: f32) -> (Vec2, Vec2, f32) {
        let (l, w) = (self.size.x, self.size.y);
        let (p, n) = match wall {
            0 => (Vec2::new(s, 0.0), Vec2::Y),
            1 => (Vec2::new(l, s), -Vec2::X),
            2 => (Vec2::new(l - s, w), -Vec2::Y),
            _ => (Vec2::new(0.0, w - s), Vec2::X),
        };
        (p, n, wall as f32 * std::f32::consts::FRAC_PI_2)
    }
    pub(super) fn fits(&self, fp: &Footprint) -> bool {
        fp.corners().iter().all(|c| {
            c.x > 0.005 && c.y > 0.005 && c.x < self.size.x - 0.005 && c.y < self.size.y - 0.005
        }) && self.placed.iter().all(|o| !fp.overlaps(o, CLEARANCE_M))
    }
    /// Tries to stand a `w × d` item against a wall (any wall if `wall` is None); returns its frame.
    pub(super) fn against_wall(
        &mut self,
        rng: &mut ChaCha8Rng,
        w: f32,
        d: f32,
        wall: Option<usize>,
        tall: bool,
    ) -> Option<(Vec3, f32)> {
        for _ in 0..ATTEMPTS {
            let k = wall.unwrap_or_else(|| rng.random_range(0..4));
            let len = self.wall_len(k);
            if w + 0.1 > len {
                continue;
            }
            let s = uni(rng, w / 2.0 + 0.03, len - w / 2.0 - 0.03);
            if tall && self.wall_span_taken(k, s, w) {
                continue;
            }
            let (p, n, yaw) = self.wall_frame(k, s);
            let yaw = yaw + uni(rng, -0.04, 0.04);
            let fp = Footprint {
                centre: p + n * (d / 2.0 + 0.03),
                half: Vec2::new(w / 2.0, d / 2.0),
                yaw,
            };
            if self.fits(&fp) {
                self.placed.push(fp);
                if tall {
                    self.take_wall_span(k, s, w);
                }
                return Some((fp.centre.extend(0.0), yaw));
            }
        }
        None
    }
    /// Tries to place a `w × d` item anywhere at any yaw (or near `near` within `radius`).
    pub(super) fn free(
        &mut self,
        rng: &mut ChaCha8Rng,
        w: f32,
        d: f32,
        near: Option<(Vec2, f32)>,
    ) -> Option<(Vec3, f32)> {
        for _ in 0..ATTEMPTS {
            let centre = match near {
                Some((c, r)) => {
                    c + Vec2::from_angle(uni(rng, 0.0, std::f32::consts::TAU)) * uni(rng, 0.0, r)
                }
                None => Vec2::new(uni(rng, 0.0, self.size.x), uni(rng, 0.0, self.size.y)),
            };
            let yaw = uni(rng, -std::f32::consts::PI, std::f32::consts::PI);
            let fp = Footprint {
                centre,
                half: Vec2::new(w / 2.0, d / 2.0),
                yaw,
            };
            if self.fits(&fp) {
                self.placed.push(fp);
                return Some((centre.extend(0.0), yaw));
            }
        }
        None
    }
}
