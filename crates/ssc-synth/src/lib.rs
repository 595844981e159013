//! Test data without a dataset: synthetic indoor (NYU-style) and outdoor (KITTI-style) scenes with known
//! ground truth, rendered and written in the real NYUv2 and SemanticKITTI file formats (`monomrn synth`), and
//! the image corruptions of MonoMRN's robustness analysis ([`corrupt`], `monomrn corrupt` and
//! `monomrn robustness`).
//!
//! Both make inputs instead of reading them, and both bring code and dependencies (a ray caster with a BVH,
//! `glam`, `rand_distr`) that the formats and metrics of `ssc-core` do not need, so they sit in their own crate
//! on top of `ssc-core`: the `monomrn` library depends on `ssc-core` alone and uses this crate only in its
//! tests.
//!
//! Each scene is a list of labelled analytic primitives ([`scene::Primitive`]). The same primitives are
//! voxelized conservatively into the label grid ([`voxelize`]) and ray-cast into the image and depth map
//! ([`render`]), so depth back-projected with the written pose and intrinsics lands on occupied ground-truth
//! voxels. Generation is deterministic: scene `i` of seed `s` uses its own `ChaCha8Rng` seeded from `(s, i)`.
//! [`dataset`] builds and writes whole samples, [`check`] reads written scenes back through `ssc-core`;
//! [`variation`] randomises cameras, lighting and textures.
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod bvh;
pub mod check;
pub mod corrupt;
pub mod dataset;
pub mod furniture;
pub mod geometry;
pub mod indoor;
pub mod lidar;
pub mod material;
pub mod noise;
pub mod outdoor;
pub mod preview;
pub mod render;
pub mod scene;
pub mod variation;
pub mod voxelize;
