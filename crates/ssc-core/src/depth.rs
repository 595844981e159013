//! Depth maps and their file encodings (NYU 16-bit PNG, KITTI 16-bit PNG, `.npy` metres).
//!
//! A [`DepthMap`] is row-major metres with 0.0 meaning "no depth". Three encodings:
//! * **NYU** ([`DepthMap::read_nyu_png`], [`DepthMap::write_nyu_png`]): SSCNet's 16-bit grey PNG with the bits
//!   rotated, `mm = rotate_right(raw, 3)`, metres = mm / 1000 (`readDepth.m`, docs/data-formats.md §1a). The rotation keeps
//!   the PNG viewable as an image; depths up to 65.535 m encode.
//! * **KITTI** ([`DepthMap::read_kitti_png`], [`DepthMap::write_kitti_png`]): the KITTI depth benchmark's
//!   16-bit PNG, `raw = depth_m · 256` (rounded), 0 = missing; depths up to 255.996 m encode.
//! * **`.npy`** ([`DepthMap::read_npy`], [`DepthMap::write_npy`]): float32 (or float64 on reading) of shape
//!   `(height, width)`, metres.
//!
//! Every reader rejects NaN/infinite or negative depths; writers also reject depths the format cannot hold.
//!
//! ```
//! # let dir = tempfile::tempdir().unwrap();
//! use ssc_core::depth::DepthMap;
//! let d = DepthMap::new(2, 1, vec![1.234, 0.0]).unwrap();
//! let p = dir.path().join("d.png");
//! d.write_nyu_png(&p).unwrap();
//! assert_eq!(DepthMap::read_nyu_png(&p).unwrap(), d);
//! ```

use std::io::Cursor;
use std::path::{Path, PathBuf};

use image::{DynamicImage, ImageBuffer, Luma};

use crate::npy::{self, NpyData, NpyError};

/// NYU depth PNGs store millimetres (SSCNet `readDepth.m`: `/1000`).
pub const NYU_DEPTH_UNITS_PER_M: f32 = 1000.0;
/// NYU depth PNGs rotate the 16-bit value left by 3 bits on writing (right by 3 on reading).
pub const NYU_DEPTH_BIT_ROTATION: u32 = 3;
/// KITTI depth-benchmark PNGs store `depth_m · 256` (devkit `depth_read`: `/256`).
pub const KITTI_DEPTH_UNITS_PER_M: f32 = 256.0;

/// Errors of depth-map construction, reading and writing.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DepthError {
    /// The file could not be read or written.
    #[error("{}", path.display())] // the cause prints through `source()` ({:#} in anyhow)
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The image could not be decoded or encoded.
    #[error("{}", path.display())] // the cause prints through `source()` ({:#} in anyhow)
    Image {
        /// The file.
        path: PathBuf,
        /// The codec error.
        #[source]
        source: image::ImageError,
    },
    /// The PNG is not a 16-bit single-channel image.
    #[error("{}: expected a 16-bit greyscale PNG, found {color:?}", path.display())]
    NotGrey16 {
        /// The file.
        path: PathBuf,
        /// The colour type found.
        color: image::ColorType,
    },
    /// The `.npy` could not be read.
    #[error(transparent)]
    Npy(#[from] NpyError),
    /// The `.npy` is not a 2-D float array.
    #[error("{}: expected a float (height, width) array, found shape {shape:?}", path.display())]
    NpyShape {
        /// The file.
        path: PathBuf,
        /// The shape found.
        shape: Vec<usize>,
    },
    /// The pixel buffer does not match width × height.
    #[error("depth buffer has {actual} values, {width}x{height} needs {}", width * height)]
    Size {
        /// Width in pixels.
        width: usize,
        /// Height in pixels.
        height: usize,
        /// Number of values given.
        actual: usize,
    },
    /// A depth is NaN, infinite or negative.
    #[error("{}: pixel {index} has invalid depth {value} m", origin.display())]
    InvalidDepth {
        /// The file (empty for in-memory maps).
        origin: PathBuf,
        /// Row-major pixel index.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A depth is too large for the file format.
    #[error("{}: pixel {index} depth {value} m exceeds the format's maximum {max_m} m", path.display())]
    TooDeep {
        /// The file.
        path: PathBuf,
        /// Row-major pixel index.
        index: usize,
        /// The value.
        value: f32,
        /// The largest encodable depth.
        max_m: f32,
    },
}

/// A depth map: `depth_m[v * width + u]` is the depth of pixel (u = column, v = row), metres; 0.0 = missing.
///
/// Invariant: `depth_m.len() == width * height`, every value finite and `>= 0`.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major depths in metres; 0.0 marks a missing pixel.
    pub depth_m: Vec<f32>,
}

impl DepthMap {
    /// Checks the invariants.
    ///
    /// # Errors
    /// [`DepthError::Size`] or [`DepthError::InvalidDepth`].
    pub fn new(width: usize, height: usize, depth_m: Vec<f32>) -> Result<Self, DepthError> {
        if depth_m.len() != width * height {
            return Err(DepthError::Size {
                width,
                height,
                actual: depth_m.len(),
            });
        }
        check_values(Path::new(""), depth_m.iter().map(|&d| f64::from(d)))?;
        Ok(Self {
            width,
            height,
            depth_m,
        })
    }

    /// Depth of pixel (u, v), or `None` outside the image. 0.0 = missing.
    pub fn at(&self, u: usize, v: usize) -> Option<f32> {
        (u < self.width && v < self.height).then(|| self.depth_m[v * self.width + u])
    }

    /// Number of pixels with depth 0 (missing).
    pub fn missing_count(&self) -> usize {
        self.depth_m.iter().filter(|&&d| d == 0.0).count()
    }

    /// Reads an SSCNet/NYU depth PNG (bit-rotated millimetres).
    ///
    /// # Errors
    /// I/O, decoding, or a PNG that is not 16-bit grey.
    pub fn read_nyu_png(path: &Path) -> Result<Self, DepthError> {
        let (w, h, raw) = read_grey16(path)?;
        let depth_m = raw
            .iter()
            .map(|&r| f32::from(r.rotate_right(NYU_DEPTH_BIT_ROTATION)) / NYU_DEPTH_UNITS_PER_M)
            .collect();
        Ok(Self {
            width: w,
            height: h,
            depth_m,
        })
    }

    /// Writes an SSCNet/NYU depth PNG: `raw = rotate_left(round(depth_m · 1000), 3)`.
    ///
    /// # Errors
    /// A depth above 65.535 m, or I/O.
    pub fn write_nyu_png(&self, path: &Path) -> Result<(), DepthError> {
        let raw = self.quantise(path, NYU_DEPTH_UNITS_PER_M)?;
        write_grey16(
            path,
            self,
            raw.into_iter()
                .map(|q| q.rotate_left(NYU_DEPTH_BIT_ROTATION))
                .collect(),
        )
    }

    /// Reads a KITTI depth-benchmark PNG (`depth_m · 256`).
    ///
    /// # Errors
    /// I/O, decoding, or a PNG that is not 16-bit grey.
    pub fn read_kitti_png(path: &Path) -> Result<Self, DepthError> {
        let (w, h, raw) = read_grey16(path)?;
        let depth_m = raw
            .iter()
            .map(|&r| f32::from(r) / KITTI_DEPTH_UNITS_PER_M)
            .collect();
        Ok(Self {
            width: w,
            height: h,
            depth_m,
        })
    }

    /// Writes a KITTI depth-benchmark PNG: `raw = round(depth_m · 256)`.
    ///
    /// # Errors
    /// A depth above 255.996 m, or I/O.
    pub fn write_kitti_png(&self, path: &Path) -> Result<(), DepthError> {
        let raw = self.quantise(path, KITTI_DEPTH_UNITS_PER_M)?;
        write_grey16(path, self, raw)
    }

    /// Reads a `(height, width)` float `.npy` of metres.
    ///
    /// # Errors
    /// Unreadable or non-float file, a shape that is not 2-D, NaN/negative values.
    pub fn read_npy(path: &Path) -> Result<Self, DepthError> {
        let arr = npy::read_npy(path)?;
        let values = match arr.data {
            NpyData::F32(values) => values,
            // A value beyond f32's range becomes inf, which the check below refuses.
            NpyData::F64(values) => values.iter().map(|&d| d as f32).collect(),
            _ => {
                return Err(DepthError::NpyShape {
                    path: path.into(),
                    shape: arr.shape,
                });
            }
        };
        let [height, width] = arr.shape[..] else {
            return Err(DepthError::NpyShape {
                path: path.into(),
                shape: arr.shape,
            });
        };
        check_values(path, values.iter().map(|&d| f64::from(d)))?;
        Ok(Self {
            width,
            height,
            depth_m: values,
        })
    }

    /// Writes the map as a float32 `(height, width)` `.npy`, atomically.
    ///
    /// # Errors
    /// I/O.
    pub fn write_npy(&self, path: &Path) -> Result<(), DepthError> {
        Ok(npy::write_npy(
            path,
            &[self.height, self.width],
            &self.depth_m,
        )?)
    }

    /// `round(depth_m · units_per_m)` as u16, rejecting what does not fit.
    fn quantise(&self, path: &Path, units_per_m: f32) -> Result<Vec<u16>, DepthError> {
        let max_m = f32::from(u16::MAX) / units_per_m;
        self.depth_m
            .iter()
            .enumerate()
            .map(|(index, &d)| {
                let q = (d * units_per_m).round_ties_even();
                if !(0.0..=f32::from(u16::MAX)).contains(&q) {
                    Err(DepthError::TooDeep {
                        path: path.into(),
                        index,
                        value: d,
                        max_m,
                    })
                } else {
                    Ok(q as u16)
                }
            })
            .collect()
    }
}

fn check_values(origin: &Path, values: impl Iterator<Item = f64>) -> Result<(), DepthError> {
    for (index, value) in values.enumerate() {
        if !value.is_finite() || value < 0.0 {
            return Err(DepthError::InvalidDepth {
                origin: origin.into(),
                index,
                value,
            });
        }
    }
    Ok(())
}

fn read_grey16(path: &Path) -> Result<(usize, usize, Vec<u16>), DepthError> {
    let bytes =
        crate::files::read_capped(path, crate::files::MAX_IMAGE_BYTES).map_err(|source| {
            DepthError::Io {
                path: path.into(),
                source,
            }
        })?;
    let img = crate::files::decode_image(&bytes).map_err(|source| DepthError::Image {
        path: path.into(),
        source,
    })?;
    match img {
        DynamicImage::ImageLuma16(buf) => {
            let (w, h) = buf.dimensions();
            Ok((w as usize, h as usize, buf.into_raw()))
        }
        other => Err(DepthError::NotGrey16 {
            path: path.into(),
            color: other.color(),
        }),
    }
}

fn write_grey16(path: &Path, map: &DepthMap, raw: Vec<u16>) -> Result<(), DepthError> {
    let image_err = |source| DepthError::Image {
        path: path.into(),
        source,
    };
    let size_err = || DepthError::Size {
        width: map.width,
        height: map.height,
        actual: map.depth_m.len(),
    };
    let (w, h) = (
        u32::try_from(map.width).map_err(|_| size_err())?,
        u32::try_from(map.height).map_err(|_| size_err())?,
    );
    let buf: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(w, h, raw).ok_or_else(size_err)?;
    let mut bytes = Vec::new();
    DynamicImage::ImageLuma16(buf)
        .write_to(&mut Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(image_err)?;
    crate::atomic::write_atomic(path, &bytes).map_err(|source| DepthError::Io {
        path: path.into(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixture(name: &str) -> PathBuf {
        PathBuf::from(format!(
            "{}/../../fixtures/nyu/{name}",
            env!("CARGO_MANIFEST_DIR")
        ))
    }

    /// The demo depth (docs/data-formats.md §1a): 640×480, 42,011 missing pixels, range 0..3.703 m; every raw value has
    /// its low 3 bits 0 (so `raw / 8000` of AICNet agrees).
    #[test]
    fn nyu_demo_depth() {
        let d = DepthMap::read_nyu_png(&fixture("NYU0001_0000.png")).unwrap();
        assert_eq!((d.width, d.height), (640, 480));
        assert_eq!(d.missing_count(), 42_011);
        let max = d.depth_m.iter().copied().fold(0.0f32, f32::max);
        assert!((max - 3.703).abs() < 1e-6, "max {max}");
        let (_, _, raw) = read_grey16(&fixture("NYU0001_0000.png")).unwrap();
        assert!(raw.iter().all(|r| r & 0b111 == 0));
    }

    /// 1.234 m = 1234 mm; rotated left by 3: 1234 · 8 = 9872 (no high bits wrap). Round trips exactly.
    #[test]
    fn nyu_bit_rotation_hand_case() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        DepthMap::new(2, 1, vec![1.234, 9.0])
            .unwrap()
            .write_nyu_png(&p)
            .unwrap();
        let (_, _, raw) = read_grey16(&p).unwrap();
        // 9000 mm: (9000 << 3) mod 65536 = 6464, plus the wrapped top bit 9000 >> 13 = 1 -> 6465.
        assert_eq!(raw, vec![9872, 6465]);
        let back = DepthMap::read_nyu_png(&p).unwrap();
        assert_eq!(back.depth_m, vec![1.234, 9.0]);
    }

    #[test]
    fn kitti_png_and_npy_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let d = DepthMap::new(3, 2, vec![0.0, 1.5, 80.25, 3.0, 0.00390625, 12.0]).unwrap();
        let p = dir.path().join("k.png");
        d.write_kitti_png(&p).unwrap();
        assert_eq!(DepthMap::read_kitti_png(&p).unwrap(), d);
        let n = dir.path().join("k.npy");
        d.write_npy(&n).unwrap();
        assert_eq!(DepthMap::read_npy(&n).unwrap(), d);
    }

    #[test]
    fn bad_depths_are_rejected() {
        assert!(matches!(
            DepthMap::new(2, 2, vec![0.0; 3]),
            Err(DepthError::Size { .. })
        ));
        assert!(matches!(
            DepthMap::new(1, 1, vec![f32::NAN]),
            Err(DepthError::InvalidDepth { index: 0, .. })
        ));
        assert!(matches!(
            DepthMap::new(2, 1, vec![1.0, -1.0]),
            Err(DepthError::InvalidDepth { index: 1, .. })
        ));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("deep.png");
        let d = DepthMap::new(1, 1, vec![70.0]).unwrap();
        assert!(matches!(
            d.write_nyu_png(&p),
            Err(DepthError::TooDeep { .. })
        ));
        assert!(!p.exists());
        // An 8-bit PNG is not a depth map.
        let rgb = DynamicImage::new_rgb8(2, 2);
        rgb.save(&p).unwrap();
        assert!(matches!(
            DepthMap::read_nyu_png(&p),
            Err(DepthError::NotGrey16 { .. })
        ));
        let n = dir.path().join("nan.npy");
        npy::write_npy(&n, &[1, 2], &[1.0f32, f32::NAN]).unwrap();
        assert!(matches!(
            DepthMap::read_npy(&n),
            Err(DepthError::InvalidDepth { index: 1, .. })
        ));
        npy::write_npy(&n, &[2], &[1.0f32, 2.0]).unwrap();
        assert!(matches!(
            DepthMap::read_npy(&n),
            Err(DepthError::NpyShape { .. })
        ));
        // float64, numpy's default: read as metres; a value beyond float32's range is refused.
        npy::write_npy(&n, &[1, 2], &[1.5f64, 0.25]).unwrap();
        assert_eq!(DepthMap::read_npy(&n).unwrap().depth_m, vec![1.5, 0.25]);
        npy::write_npy(&n, &[1, 2], &[1.5f64, 1e300]).unwrap();
        assert!(matches!(
            DepthMap::read_npy(&n),
            Err(DepthError::InvalidDepth { index: 1, .. })
        ));
    }
}
