//! Looking at label grids without mayavi: a coloured voxel mesh as PLY and glTF, a rendered figure (PNG) and
//! a self-contained WebGL viewer (HTML), all from one call, [`write_scene`], which `monomrn infer` and
//! `monomrn demo` use; [`font`] also labels the CLI's robustness contact sheets.
//!
//! Drawing is output only: nothing in `ssc-core` or the `monomrn` library needs it, and it carries its own
//! rasteriser, font, mesh encoders and an HTML template (plus `base64`), so it is a crate of its own on top of
//! `ssc-core` that only the command line depends on.
//!
//! What is drawn follows MonoScene's visualisation (docs/data-formats.md §1g): classes `1..C` with the dataset palette, never
//! 0 (empty) or 255 (ignore); voxels outside the camera's view (vox2pix FOV mask) dimmed to RGB·2/3 (integer
//! `//3*2`); with ground truth given, prediction voxels where the ground truth is 255 are hidden ("only draw
//! the scene inside the room") and a difference panel is added.
//!
//! Files (each written to a temporary name in the output folder and renamed, so a failure never leaves a
//! partial file):
//! * `scene.ply`: binary little-endian PLY of the final prediction ([`ply`]);
//! * `scene.glb`: glTF 2.0 binary of the same mesh ([`gltf`]);
//! * `render.png`: input image, camera view and a three-quarter view of ground truth | prediction |
//!   difference, camera frustum, legend ([`figure`]);
//! * `viewer.html`: the interactive viewer with every grid given ([`viewer`]).
#![cfg_attr(not(test), warn(clippy::unwrap_used))]

pub mod figure;
pub mod font;
pub mod gltf;
pub mod mesh;
pub mod ply;
pub mod render;
pub mod viewer;

use std::path::{Path, PathBuf};

use image::RgbImage;

use ssc_core::camera::{Arithmetic, ImageSize, Intrinsics, inverse_4x4, vox2pix_storage_order};
use ssc_core::grid::VoxelGrid;
use ssc_core::labels::IGNORE_LABEL;

pub use figure::{DIFF_CLASS_NAMES, DIFF_PALETTE_RGB, difference_labels, render_figure};

/// The camera that took the input image: for the frustum, the camera view and out-of-view dimming.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExportCamera {
    /// Pinhole intrinsics of the input image, pixels.
    pub intrinsics: Intrinsics,
    /// World (grid) → camera transform (x right, y down, z forward).
    pub cam_from_world: [[f64; 4]; 4],
    /// Size of the input image.
    pub image_size: ImageSize,
}

/// Everything [`write_scene`] draws. Label arrays are C order over `grid.dims` (storage order,
/// [`ssc_core::grid`]).
#[derive(Debug, Clone, Copy)]
pub struct SceneExport<'a> {
    /// Shown in the figure and the viewer's title.
    pub title: &'a str,
    /// The grid the label arrays live on.
    pub grid: VoxelGrid,
    /// Class names, index = label (class 0 = empty).
    pub class_names: &'a [&'a str],
    /// Colour per class, index = label (e.g. [`ssc_core::labels::LabelSet::palette_rgb`]).
    pub palette_rgb: &'a [[u8; 3]],
    /// The final prediction.
    pub prediction: &'a [u8],
    /// The coarse stage's prediction, if any (viewer only).
    pub coarse: Option<&'a [u8]>,
    /// Ground truth, if any: adds GT and difference panels.
    pub ground_truth: Option<&'a [u8]>,
    /// The input camera, if known.
    pub camera: Option<ExportCamera>,
    /// The input image, drawn beside the renders.
    pub image: Option<&'a RgbImage>,
}

/// Errors of [`write_scene`]: inconsistent inputs and I/O.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// A label array does not cover the grid.
    #[error("{grid} has {actual} labels, the grid {dims:?} has {expected} voxels")]
    LabelCount {
        /// Which array (`prediction`, `coarse`, `ground_truth`).
        grid: &'static str,
        /// The grid's dims.
        dims: [usize; 3],
        /// Voxels in the grid.
        expected: usize,
        /// Labels given.
        actual: usize,
    },
    /// A label that is neither a class nor 255.
    #[error("{grid} voxel {index} has label {label}, expected 0..{num_classes} or 255")]
    UnknownLabel {
        /// Which array.
        grid: &'static str,
        /// Flat index of the voxel.
        index: usize,
        /// The label found.
        label: u8,
        /// Number of classes.
        num_classes: usize,
    },
    /// Class names and palette disagree in length, or there are no classes.
    #[error("{names} class names but {colours} palette colours")]
    Palette {
        /// Number of names.
        names: usize,
        /// Number of colours.
        colours: usize,
    },
    /// The camera has non-finite or non-positive entries, or a singular pose.
    #[error("unusable camera: {reason}")]
    Camera {
        /// What is wrong.
        reason: &'static str,
    },
    /// Creating the output folder failed.
    #[error("creating {path}")]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Writing an output file failed.
    #[error("writing {path}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Encoding the PNG failed.
    #[error("encoding {path}")]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's error.
        #[source]
        source: image::ImageError,
    },
}

/// The files [`write_scene`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ExportedFiles {
    /// `scene.ply`.
    pub ply: PathBuf,
    /// `scene.glb`.
    pub glb: PathBuf,
    /// `render.png`.
    pub render_png: PathBuf,
    /// `viewer.html`.
    pub viewer_html: PathBuf,
}

impl SceneExport<'_> {
    /// Checks label counts and values, the palette and the camera.
    ///
    /// # Errors
    /// The first inconsistency found, as an [`ExportError`].
    pub fn validate(&self) -> Result<(), ExportError> {
        let n_classes = self.class_names.len();
        if n_classes != self.palette_rgb.len() || n_classes == 0 {
            return Err(ExportError::Palette {
                names: n_classes,
                colours: self.palette_rgb.len(),
            });
        }
        let arrays = [
            ("prediction", Some(self.prediction)),
            ("coarse", self.coarse),
            ("ground_truth", self.ground_truth),
        ];
        for (name, labels) in arrays {
            let Some(labels) = labels else { continue };
            if labels.len() != self.grid.num_voxels() {
                return Err(ExportError::LabelCount {
                    grid: name,
                    dims: self.grid.dims,
                    expected: self.grid.num_voxels(),
                    actual: labels.len(),
                });
            }
            if let Some((index, &label)) = labels
                .iter()
                .enumerate()
                .find(|&(_, &l)| l != IGNORE_LABEL && usize::from(l) >= n_classes)
            {
                return Err(ExportError::UnknownLabel {
                    grid: name,
                    index,
                    label,
                    num_classes: n_classes,
                });
            }
        }
        if let Some(cam) = &self.camera {
            let k = cam.intrinsics;
            if ![k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) || k.fx <= 0.0 || k.fy <= 0.0
            {
                return Err(ExportError::Camera {
                    reason: "intrinsics must be finite with fx, fy > 0",
                });
            }
            if cam.image_size.width == 0 || cam.image_size.height == 0 {
                return Err(ExportError::Camera {
                    reason: "image size must be positive",
                });
            }
            if !cam.cam_from_world.iter().flatten().all(|v| v.is_finite())
                || inverse_4x4(&cam.cam_from_world).is_none()
            {
                return Err(ExportError::Camera {
                    reason: "cam_from_world must be finite and invertible",
                });
            }
        }
        Ok(())
    }

    /// The vox2pix FOV mask in storage order (MonoScene's rule, f64 arithmetic), if a camera is given.
    pub fn in_view(&self) -> Option<Vec<bool>> {
        self.camera.map(|c| {
            vox2pix_storage_order(
                &c.cam_from_world,
                &c.intrinsics,
                &self.grid,
                c.image_size,
                Arithmetic::F64,
            )
            .fov_mask
        })
    }

    /// The mesh of the final prediction (with out-of-view dimming when a camera is given), as in the PLY/GLB.
    pub fn prediction_mesh(&self, in_view: Option<&[bool]>) -> mesh::VoxelMesh {
        mesh::build_mesh(&self.grid, self.prediction, self.palette_rgb, in_view)
    }
}

/// The names of the files [`write_scene`] writes, in the order of [`ExportedFiles`]'s fields.
pub const SCENE_FILES: [&str; 4] = ["scene.ply", "scene.glb", "render.png", "viewer.html"];

/// Writes `scene.ply`, `scene.glb`, `render.png` and `viewer.html` into `dir` (created if missing), each
/// atomically. Everything is built in memory first, so invalid input writes nothing.
///
/// # Errors
/// [`SceneExport::validate`]'s errors, then I/O and encoding errors naming the file.
pub fn write_scene(dir: &Path, scene: &SceneExport) -> Result<ExportedFiles, ExportError> {
    scene.validate()?;
    let in_view = scene.in_view();
    let mesh = scene.prediction_mesh(in_view.as_deref());
    let comment = format!(
        "{}: voxel size {} m, origin {:?}",
        scene.title, scene.grid.voxel_size_m, scene.grid.origin_m
    );
    let ply = ply::encode_ply(&mesh, &["monomrn ssc-core export", &comment]);
    let glb = gltf::encode_glb(&mesh, scene.title);
    let figure = render_figure(scene, in_view.as_deref());
    let mut grids: Vec<(&str, &[u8])> = vec![("final", scene.prediction)];
    if let Some(c) = scene.coarse {
        grids.push(("coarse", c));
    }
    if let Some(gt) = scene.ground_truth {
        grids.push(("ground truth", gt));
    }
    let html = viewer::viewer_html(
        scene.title,
        &scene.grid,
        scene.class_names,
        scene.palette_rgb,
        &grids,
        in_view.as_deref(),
        scene.camera.as_ref(),
    );

    std::fs::create_dir_all(dir).map_err(|source| ExportError::CreateDir {
        path: dir.to_owned(),
        source,
    })?;
    let [ply_name, glb_name, render_name, viewer_name] = SCENE_FILES;
    let files = ExportedFiles {
        ply: dir.join(ply_name),
        glb: dir.join(glb_name),
        render_png: dir.join(render_name),
        viewer_html: dir.join(viewer_name),
    };
    let mut png = std::io::Cursor::new(Vec::new());
    figure
        .write_to(&mut png, image::ImageFormat::Png)
        .map_err(|source| ExportError::Encode {
            path: files.render_png.clone(),
            source,
        })?;
    write_atomic(&files.ply, &ply)?;
    write_atomic(&files.glb, &glb)?;
    write_atomic(&files.render_png, png.get_ref())?;
    write_atomic(&files.viewer_html, html.as_bytes())?;
    Ok(files)
}

/// [`ssc_core::atomic::write_atomic`], the error naming the file.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    ssc_core::atomic::write_atomic(path, bytes).map_err(|source| ExportError::Write {
        path: path.to_owned(),
        source,
    })
}

#[cfg(test)]
mod tests;
