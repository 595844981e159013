//! A synthetic scene: labelled primitives with materials, and its lighting.

use glam::Vec3;

use super::bvh::Bvh;
use super::geometry::Shape;
use super::material::Material;

/// One solid object part: its shape, its raw dataset label (NYU p5d36 id or SemanticKITTI raw id) and material.
#[derive(Clone, Copy, Debug)]
pub struct Primitive {
    /// Geometry in the scene's world frame.
    pub shape: Shape,
    /// Raw label written to the label files (NYU: 1..36; KITTI: a raw SemanticKITTI id).
    pub label: u16,
    /// Surface appearance.
    pub material: Material,
}

/// A light source.
#[derive(Clone, Copy, Debug)]
pub enum Light {
    /// A point light with inverse-square fall-off (`intensity / (1 + d²)`), optionally casting shadows.
    Point {
        /// Position in the world frame.
        position_m: Vec3,
        /// Radiance scale (linear RGB).
        intensity: Vec3,
        /// Whether shadow rays are traced for it.
        shadows: bool,
    },
    /// A distant light (the sun) shining from `toward_light` (unit vector), with shadows.
    Directional {
        /// Unit vector from the scene toward the light.
        toward_light: Vec3,
        /// Irradiance (linear RGB).
        intensity: Vec3,
    },
}

/// The scene's lighting: lights, a hemispherical ambient term and the colour of rays that hit nothing.
#[derive(Clone, Debug)]
pub struct Lighting {
    /// Lights.
    pub lights: Vec<Light>,
    /// Ambient light on upward-facing surfaces.
    pub ambient_up: Vec3,
    /// Ambient light on downward-facing surfaces.
    pub ambient_down: Vec3,
    /// Sky colour at the horizon (rays that hit nothing).
    pub sky_horizon: Vec3,
    /// Sky colour at the zenith.
    pub sky_zenith: Vec3,
    /// Exposure applied before tone mapping.
    pub exposure: f32,
}

/// Primitives, lighting and an acceleration structure; build with [`Scene::new`].
#[derive(Clone, Debug)]
pub struct Scene {
    /// The primitives, in painting order for the voxelizer (later ones overwrite earlier ones).
    pub primitives: Vec<Primitive>,
    /// The shapes of `primitives`, in the same order (what the BVH indexes).
    pub shapes: Vec<Shape>,
    /// Lighting.
    pub lighting: Lighting,
    /// BVH over `shapes`.
    pub bvh: Bvh,
}

impl Scene {
    /// Builds the scene and its BVH.
    pub fn new(primitives: Vec<Primitive>, lighting: Lighting) -> Scene {
        let shapes: Vec<Shape> = primitives.iter().map(|p| p.shape).collect();
        let bvh = Bvh::build(&shapes);
        Scene {
            primitives,
            shapes,
            lighting,
            bvh,
        }
    }
}

/// Collects primitives and the matching voxel paint steps while a generator builds a scene.
#[derive(Clone, Debug, Default)]
pub struct SceneBuilder {
    /// Primitives so far.
    pub primitives: Vec<Primitive>,
    /// Paint steps so far (solids grown by `margin_m`; carved regions with margin 0).
    pub paints: Vec<super::voxelize::Paint>,
    /// Growth of solids when voxelized: half the voxel edge of the label grid.
    pub margin_m: f32,
}

impl SceneBuilder {
    /// A builder for a label grid of `voxel_size_m`.
    pub fn new(voxel_size_m: f32) -> SceneBuilder {
        SceneBuilder {
            primitives: Vec::new(),
            paints: Vec::new(),
            margin_m: 0.5 * voxel_size_m,
        }
    }

    /// Adds a rendered, voxelized solid.
    pub fn solid(&mut self, shape: Shape, label: u16, material: Material) {
        self.primitives.push(Primitive {
            shape,
            label,
            material,
        });
        self.paints.push(super::voxelize::Paint {
            shape,
            label,
            margin_m: self.margin_m,
        });
    }

    /// Writes `label` into the voxels whose centres lie inside `shape` (no growth, not rendered): used to carve
    /// the empty interior of a room out of the unknown (255) outside.
    pub fn carve(&mut self, shape: Shape, label: u16) {
        self.paints.push(super::voxelize::Paint {
            shape,
            label,
            margin_m: 0.0,
        });
    }
}
