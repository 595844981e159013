//! Analytic scene primitives (yawed boxes, vertical cylinders, yawed ellipsoids) with ray intersection and the
//! conservative point test used to voxelize them.
//!
//! Every synthetic scene is a list of [`Primitive`](crate::scene::Primitive)s in a z-up world frame (NYU: the
//! room frame of the `.bin` pose; KITTI: the velodyne frame). The renderer intersects rays with them, and the
//! voxelizer marks a voxel when its centre lies inside the primitive grown by half a voxel (see
//! [`Shape::contains_grown`]), so that the voxel holding any surface point is always occupied: back-projected
//! depth lands on occupied voxels.

use glam::{Vec2, Vec3};

/// Smallest ray parameter accepted as a hit, in metres of camera depth: keeps shadow rays off their own surface.
pub const RAY_EPS_M: f32 = 1e-4;

/// An axis-aligned bounding box in metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Aabb {
    /// Minimum corner.
    pub min: Vec3,
    /// Maximum corner.
    pub max: Vec3,
}

impl Aabb {
    /// The empty box (min > max), neutral for [`Aabb::union`].
    pub const EMPTY: Aabb = Aabb {
        min: Vec3::splat(f32::INFINITY),
        max: Vec3::splat(f32::NEG_INFINITY),
    };

    /// The smallest box holding both.
    pub fn union(self, other: Aabb) -> Aabb {
        Aabb {
            min: self.min.min(other.min),
            max: self.max.max(other.max),
        }
    }

    /// Centre point.
    pub fn center(self) -> Vec3 {
        0.5 * (self.min + self.max)
    }

    /// Slab test: the entry parameter of the ray `o + t d` if it meets the box within `(RAY_EPS_M, t_max)`.
    pub fn hit(self, o: Vec3, inv_d: Vec3, t_max: f32) -> Option<f32> {
        let t0 = (self.min - o) * inv_d;
        let t1 = (self.max - o) * inv_d;
        let t_near = t0.min(t1).max_element().max(0.0);
        let t_far = t0.max(t1).min_element().min(t_max);
        (t_near <= t_far).then_some(t_near)
    }
}

/// The geometric part of a primitive. All shapes stand upright (z-up); boxes and ellipsoids may turn about z.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    /// A box with half extents `half_m` (local x, y, z) centred at `center_m`, turned by `yaw_rad` about world z.
    Box {
        /// Centre in the world frame.
        center_m: Vec3,
        /// Half extents along the local axes.
        half_m: Vec3,
        /// Rotation about world z (counter-clockwise seen from above).
        yaw_rad: f32,
    },
    /// A vertical cylinder standing on `base_m` (centre of its bottom disc).
    Cylinder {
        /// Centre of the bottom disc.
        base_m: Vec3,
        /// Radius.
        radius_m: f32,
        /// Height above the base.
        height_m: f32,
    },
    /// An ellipsoid with semi-axes `radii_m` (local x, y, z), turned by `yaw_rad` about world z.
    Ellipsoid {
        /// Centre.
        center_m: Vec3,
        /// Semi-axes along the local axes.
        radii_m: Vec3,
        /// Rotation about world z.
        yaw_rad: f32,
    },
}

/// A surface hit: ray parameter (camera depth for camera rays), world normal, and the point in the primitive's
/// local frame (metres from its centre, or from the base centre of a cylinder), which drives the textures.
#[derive(Clone, Copy, Debug)]
pub struct ShapeHit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// Unit outward normal in the world frame.
    pub normal: Vec3,
    /// Hit point in the local frame.
    pub local_m: Vec3,
}

/// Rotates `v` by `-yaw` about z (world to local).
fn to_local(v: Vec3, yaw_rad: f32) -> Vec3 {
    let (s, c) = yaw_rad.sin_cos();
    Vec3::new(c * v.x + s * v.y, -s * v.x + c * v.y, v.z)
}

/// Rotates `v` by `+yaw` about z (local to world).
fn to_world(v: Vec3, yaw_rad: f32) -> Vec3 {
    let (s, c) = yaw_rad.sin_cos();
    Vec3::new(c * v.x - s * v.y, s * v.x + c * v.y, v.z)
}

/// The entry root of `a t² + 2 b t + c = 0` when it lies above [`RAY_EPS_M`]; `None` for a miss or a ray that
/// starts inside or beyond the (convex) shape.
fn near_root(a: f32, b: f32, c: f32) -> Option<f32> {
    let disc = b * b - a * c;
    if disc < 0.0 || a <= 0.0 {
        return None;
    }
    let t0 = (-b - disc.sqrt()) / a;
    (t0 > RAY_EPS_M).then_some(t0)
}

impl Shape {
    /// World-space bounding box.
    pub fn aabb(&self) -> Aabb {
        match *self {
            Shape::Box {
                center_m,
                half_m,
                yaw_rad,
            }
            | Shape::Ellipsoid {
                center_m,
                radii_m: half_m,
                yaw_rad,
            } => {
                let (s, c) = yaw_rad.sin_cos();
                let ext = Vec3::new(
                    c.abs() * half_m.x + s.abs() * half_m.y,
                    s.abs() * half_m.x + c.abs() * half_m.y,
                    half_m.z,
                );
                Aabb {
                    min: center_m - ext,
                    max: center_m + ext,
                }
            }
            Shape::Cylinder {
                base_m,
                radius_m,
                height_m,
            } => Aabb {
                min: base_m - Vec3::new(radius_m, radius_m, 0.0),
                max: base_m + Vec3::new(radius_m, radius_m, height_m),
            },
        }
    }

    /// Nearest entry of the ray `o + t d` (d need not be unit length) with `RAY_EPS_M < t < t_max`.
    pub fn intersect(&self, o: Vec3, d: Vec3, t_max: f32) -> Option<ShapeHit> {
        let hit = match *self {
            Shape::Box {
                center_m,
                half_m,
                yaw_rad,
            } => {
                let lo = to_local(o - center_m, yaw_rad);
                let ld = to_local(d, yaw_rad);
                let inv = ld.recip();
                let t0 = (-half_m - lo) * inv;
                let t1 = (half_m - lo) * inv;
                let tmin = t0.min(t1);
                let t_near = tmin.max_element();
                let t_far = t0.max(t1).min_element();
                if t_near > t_far || t_near <= RAY_EPS_M {
                    return None;
                }
                let axis = if tmin.x >= tmin.y && tmin.x >= tmin.z {
                    Vec3::X
                } else if tmin.y >= tmin.z {
                    Vec3::Y
                } else {
                    Vec3::Z
                };
                let n_local = -axis * ld.dot(axis).signum();
                ShapeHit {
                    t: t_near,
                    normal: to_world(n_local, yaw_rad),
                    local_m: lo + t_near * ld,
                }
            }
            Shape::Cylinder {
                base_m,
                radius_m,
                height_m,
            } => {
                let lo = o - base_m;
                let mut best: Option<ShapeHit> = None;
                // Side: |(lo + t d)_xy|² = r².
                let (oxy, dxy) = (Vec2::new(lo.x, lo.y), Vec2::new(d.x, d.y));
                if let Some(t) = near_root(
                    dxy.dot(dxy),
                    oxy.dot(dxy),
                    oxy.dot(oxy) - radius_m * radius_m,
                ) {
                    let p = lo + t * d;
                    if (0.0..=height_m).contains(&p.z) {
                        best = Some(ShapeHit {
                            t,
                            normal: Vec3::new(p.x, p.y, 0.0).normalize(),
                            local_m: p,
                        });
                    }
                }
                // Caps.
                for (z, nz) in [(0.0, -1.0), (height_m, 1.0)] {
                    if d.z.abs() < 1e-12 {
                        continue;
                    }
                    let t = (z - lo.z) / d.z;
                    if t > RAY_EPS_M && best.is_none_or(|b| t < b.t) && d.z * nz < 0.0 {
                        let p = lo + t * d;
                        if p.x * p.x + p.y * p.y <= radius_m * radius_m {
                            best = Some(ShapeHit {
                                t,
                                normal: Vec3::new(0.0, 0.0, nz),
                                local_m: p,
                            });
                        }
                    }
                }
                best?
            }
            Shape::Ellipsoid {
                center_m,
                radii_m,
                yaw_rad,
            } => {
                let lo = to_local(o - center_m, yaw_rad) / radii_m;
                let ld = to_local(d, yaw_rad) / radii_m;
                let t = near_root(ld.dot(ld), lo.dot(ld), lo.dot(lo) - 1.0)?;
                let unit = lo + t * ld;
                let n_local = (unit / radii_m).normalize();
                ShapeHit {
                    t,
                    normal: to_world(n_local, yaw_rad),
                    local_m: unit * radii_m,
                }
            }
        };
        (hit.t < t_max).then_some(hit)
    }

    /// The texture coordinates of a hit: `(unit, normal_local)`, where `unit` is the local point over the half
    /// extents (each in `[-1, 1]` on the surface; a cylinder maps its height to `[-1, 1]`) and `normal_local` the
    /// normal in the local frame.
    pub fn texture_frame(&self, hit: &ShapeHit) -> (Vec3, Vec3) {
        match *self {
            Shape::Box {
                half_m, yaw_rad, ..
            } => (hit.local_m / half_m, to_local(hit.normal, yaw_rad)),
            Shape::Ellipsoid {
                radii_m, yaw_rad, ..
            } => (hit.local_m / radii_m, to_local(hit.normal, yaw_rad)),
            Shape::Cylinder {
                radius_m, height_m, ..
            } => (
                Vec3::new(
                    hit.local_m.x / radius_m,
                    hit.local_m.y / radius_m,
                    2.0 * hit.local_m.z / height_m - 1.0,
                ),
                hit.normal,
            ),
        }
    }

    /// True when `p` lies inside the shape grown by `margin_m`: conservatively, every point within `margin_m` of
    /// the shape in each world axis passes (boxes grow by `margin·(|cos|+|sin|)` in their turned axes, cylinders by
    /// `margin·√2` in radius, ellipsoids by `margin·√3` per semi-axis). With `margin_m` = half a voxel, the voxel
    /// containing any surface point has its centre inside.
    pub fn contains_grown(&self, p: Vec3, margin_m: f32) -> bool {
        match *self {
            Shape::Box {
                center_m,
                half_m,
                yaw_rad,
            } => {
                let l = to_local(p - center_m, yaw_rad);
                let (s, c) = yaw_rad.sin_cos();
                let g = margin_m * (s.abs() + c.abs());
                l.x.abs() <= half_m.x + g
                    && l.y.abs() <= half_m.y + g
                    && l.z.abs() <= half_m.z + margin_m
            }
            Shape::Cylinder {
                base_m,
                radius_m,
                height_m,
            } => {
                let l = p - base_m;
                let r = radius_m + margin_m * std::f32::consts::SQRT_2;
                l.x * l.x + l.y * l.y <= r * r && l.z >= -margin_m && l.z <= height_m + margin_m
            }
            Shape::Ellipsoid {
                center_m,
                radii_m,
                yaw_rad,
            } => {
                let grown = radii_m + Vec3::splat(margin_m * 3f32.sqrt());
                let l = to_local(p - center_m, yaw_rad) / grown;
                l.length_squared() <= 1.0
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A unit box at (0, 0, 5) seen from the origin along +z: entry at t = 4.5 (5 - 0.5), normal -z.
    #[test]
    fn box_hit_front_face() {
        let b = Shape::Box {
            center_m: Vec3::new(0.0, 0.0, 5.0),
            half_m: Vec3::splat(0.5),
            yaw_rad: 0.3,
        };
        let h = b.intersect(Vec3::ZERO, Vec3::Z, f32::INFINITY).unwrap();
        assert!((h.t - 4.5).abs() < 1e-5, "{}", h.t);
        assert!((h.normal - Vec3::new(0.0, 0.0, -1.0)).length() < 1e-5);
        assert!(b.intersect(Vec3::ZERO, Vec3::Z, 4.0).is_none());
    }

    /// A box turned by 45°: a ray along +x from (-5, 0, 0) meets its corner at x = -0.5·√2.
    #[test]
    fn yawed_box_hits_corner() {
        let b = Shape::Box {
            center_m: Vec3::ZERO,
            half_m: Vec3::splat(0.5),
            yaw_rad: std::f32::consts::FRAC_PI_4,
        };
        let h = b
            .intersect(Vec3::new(-5.0, 0.0, 0.0), Vec3::X, f32::INFINITY)
            .unwrap();
        assert!((h.t - (5.0 - 0.5 * 2f32.sqrt())).abs() < 1e-5);
    }

    /// Cylinder r = 1, h = 2 on the origin: a horizontal ray at z = 1 from x = -3 hits at t = 2; a ray down from
    /// z = 5 hits the top cap at t = 3.
    #[test]
    fn cylinder_side_and_cap() {
        let c = Shape::Cylinder {
            base_m: Vec3::ZERO,
            radius_m: 1.0,
            height_m: 2.0,
        };
        let h = c
            .intersect(Vec3::new(-3.0, 0.0, 1.0), Vec3::X, f32::INFINITY)
            .unwrap();
        assert!((h.t - 2.0).abs() < 1e-5 && (h.normal - Vec3::new(-1.0, 0.0, 0.0)).length() < 1e-5);
        let h = c
            .intersect(Vec3::new(0.2, 0.0, 5.0), -Vec3::Z, f32::INFINITY)
            .unwrap();
        assert!((h.t - 3.0).abs() < 1e-5 && h.normal.z > 0.99);
    }

    /// Ellipsoid with semi-axes (2, 1, 1): along +x from x = -5 the entry is at t = 3; an unnormalised direction
    /// (2, 0, 0) halves it to 1.5.
    #[test]
    fn ellipsoid_hit_scales_with_direction() {
        let e = Shape::Ellipsoid {
            center_m: Vec3::ZERO,
            radii_m: Vec3::new(2.0, 1.0, 1.0),
            yaw_rad: 0.0,
        };
        let h = e
            .intersect(Vec3::new(-5.0, 0.0, 0.0), Vec3::X, f32::INFINITY)
            .unwrap();
        assert!((h.t - 3.0).abs() < 1e-5);
        let h = e
            .intersect(
                Vec3::new(-5.0, 0.0, 0.0),
                Vec3::new(2.0, 0.0, 0.0),
                f32::INFINITY,
            )
            .unwrap();
        assert!((h.t - 1.5).abs() < 1e-5);
    }

    /// Every surface point is inside the shape grown by a half voxel, tested on rays against each shape.
    #[test]
    fn surface_points_are_inside_grown_shape() {
        let shapes = [
            Shape::Box {
                center_m: Vec3::new(0.1, 0.2, 0.3),
                half_m: Vec3::new(0.4, 0.2, 0.3),
                yaw_rad: 0.7,
            },
            Shape::Cylinder {
                base_m: Vec3::new(0.0, 0.1, -0.2),
                radius_m: 0.3,
                height_m: 0.8,
            },
            Shape::Ellipsoid {
                center_m: Vec3::ZERO,
                radii_m: Vec3::new(0.5, 0.2, 0.3),
                yaw_rad: -0.4,
            },
        ];
        for shape in shapes {
            for i in 0..200 {
                let a = i as f32 * 0.37;
                let o = Vec3::new(3.0 * a.cos(), 3.0 * a.sin(), (i as f32 * 0.11).sin());
                let d =
                    (Vec3::new(0.05 * (i % 7) as f32, -0.03 * (i % 5) as f32, 0.0) - o).normalize();
                if let Some(h) = shape.intersect(o, d, f32::INFINITY) {
                    let p = o + h.t * d;
                    assert!(shape.contains_grown(p, 1e-3), "{shape:?} {p}");
                    let outside = p + 0.05 * h.normal;
                    assert!(!shape.contains_grown(outside, 0.0), "{shape:?} {outside}");
                }
            }
        }
    }
}
