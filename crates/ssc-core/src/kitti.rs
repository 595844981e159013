//! SemanticKITTI SSC data: bit-packed voxel files, `.label`, `calib.txt`, frame enumeration.
//!
//! # Voxel files (`dataset/sequences/XX/voxels/NNNNNN.*`, docs/data-formats.md §1b)
//! The grid is 256×256×32 ([`crate::grid::VoxelGrid::semantic_kitti`]), flat `n = (x·256 + y)·32 + z`,
//! x forward, y left, z up.
//! * `.bin`, `.invalid`, `.occluded`: one bit per voxel, **MSB first** (voxel `8m + b` is bit `7 − b` of byte
//!   m), 262,144 bytes: [`read_bits`], [`write_bits`], [`unpack_bits`], [`pack_bits`].
//! * `.label`: u16 little-endian raw SemanticKITTI ids per voxel, 4,194,304 bytes: [`read_label`],
//!   [`write_label`]. [`read_target`] turns one into MonoScene's training/eval target (remap LUT, then
//!   `.invalid` voxels → 255).
//!
//! # `calib.txt`
//! Lines `KEY: v1 v2 …` (P0..P3 and Tr, 12 numbers each) up to the first empty line. [`Calib`] keeps `P2` (3×4)
//! and `Tr` (velodyne → rectified cam0, padded to 4×4). MonoScene's vox2pix uses `K = P2[:, :3]` and `E = Tr`
//! and ignores P2's last column (the cam0 → cam2 offset).
//!
//! # Images
//! MonoScene crops `image_2` to the top-left [`KITTI_CROP`] = 1220×370 (width, height); the crop keeps K.
//!
//! ```
//! use ssc_core::kitti::{pack_bits, unpack_bits};
//! // 0b1000_0001: voxel 0 (MSB) and voxel 7 (LSB) set.
//! let bits = unpack_bits(&[0x81]);
//! assert_eq!(bits, [true, false, false, false, false, false, false, true]);
//! assert_eq!(pack_bits(&bits), vec![0x81]);
//! ```

use std::path::{Path, PathBuf};

use crate::atomic::write_atomic;
use crate::camera::{Intrinsics, matmul_4x4};
use crate::labels::{kitti_learning_map_inv, kitti_remap_id, kitti_remap_lut};
use crate::npy::names_with_suffixes;

/// MonoScene's image crop `[:370, :1220]`, as (width, height).
pub const KITTI_CROP: (usize, usize) = (1220, 370);
/// Voxels in the full SemanticKITTI grid, 256·256·32.
pub const KITTI_VOXELS: usize = 256 * 256 * 32;
/// Stereo baseline used to synthesise the P1/P3 lines of a written `calib.txt` (KITTI setup, ~0.54 m).
pub const KITTI_STEREO_BASELINE_M: f64 = 0.54;
/// Numbers per `calib.txt` line (a row-major 3×4 matrix).
const CALIB_VALUES: usize = 12;

/// Errors of SemanticKITTI files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KittiError {
    /// A file or folder could not be read or written.
    #[error("{}", path.display())] // the cause prints through `source()` ({:#} in anyhow)
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The file size does not match the grid.
    #[error("{}: {actual} bytes, expected {expected} for {voxels} voxels", path.display())]
    WrongSize {
        /// The file.
        path: PathBuf,
        /// Expected bytes.
        expected: usize,
        /// Bytes found.
        actual: usize,
        /// Voxel count.
        voxels: usize,
    },
    /// A `calib.txt` line is not `KEY: numbers`.
    #[error("{}: line {line}: {reason}", path.display())]
    CalibLine {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        reason: String,
    },
    /// A calibration whose values no camera has (non-finite, a focal length <= 0, a pose that is not rigid).
    #[error("{}: {key}: {reason}", path.display())]
    CalibValue {
        /// The file.
        path: PathBuf,
        /// `P2` or `Tr`.
        key: &'static str,
        /// What is wrong.
        reason: &'static str,
    },
    /// A required `calib.txt` key is missing or has the wrong number of values.
    #[error("{}: {key} needs {expected} numbers, found {actual}", path.display())]
    CalibKey {
        /// The file.
        path: PathBuf,
        /// `P2` or `Tr`.
        key: &'static str,
        /// 12.
        expected: usize,
        /// Values found (0 if missing).
        actual: usize,
    },
}

/// Unpacks MSB-first bits: voxel `8m + b` is bit `7 − b` of byte `m`.
pub fn unpack_bits(bytes: &[u8]) -> Vec<bool> {
    let mut out = Vec::with_capacity(8 * bytes.len());
    for &byte in bytes {
        out.extend((0..8).map(|b| byte & (0x80 >> b) != 0));
    }
    out
}

/// Packs bits MSB first (inverse of [`unpack_bits`]); a last partial byte is padded with zeros.
pub fn pack_bits(bits: &[bool]) -> Vec<u8> {
    bits.chunks(8)
        .map(|c| {
            c.iter()
                .enumerate()
                .fold(0u8, |acc, (b, &on)| acc | (u8::from(on) << (7 - b)))
        })
        .collect()
}

fn read_sized(path: &Path, expected: usize, voxels: usize) -> Result<Vec<u8>, KittiError> {
    let bytes =
        crate::files::read_capped(path, crate::files::MAX_VOLUME_BYTES).map_err(|source| {
            KittiError::Io {
                path: path.into(),
                source,
            }
        })?;
    if bytes.len() != expected {
        return Err(KittiError::WrongSize {
            path: path.into(),
            expected,
            actual: bytes.len(),
            voxels,
        });
    }
    Ok(bytes)
}

/// Reads a bit-packed voxel file (`.bin`, `.invalid`, `.occluded`) of `voxels` voxels (a multiple of 8).
///
/// # Errors
/// I/O, or a size other than `voxels / 8` bytes.
pub fn read_bits(path: &Path, voxels: usize) -> Result<Vec<bool>, KittiError> {
    Ok(unpack_bits(&read_sized(path, voxels.div_ceil(8), voxels)?))
}

/// Writes a bit-packed voxel file atomically.
///
/// # Errors
/// I/O.
pub fn write_bits(path: &Path, bits: &[bool]) -> Result<(), KittiError> {
    write_atomic(path, &pack_bits(bits)).map_err(|source| KittiError::Io {
        path: path.into(),
        source,
    })
}

/// Reads a `.label` file of `voxels` u16 raw ids.
///
/// # Errors
/// I/O, or a size other than `2 · voxels` bytes.
pub fn read_label(path: &Path, voxels: usize) -> Result<Vec<u16>, KittiError> {
    let bytes = read_sized(path, 2 * voxels, voxels)?;
    Ok(bytes
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect())
}

/// Writes predicted class ids (`0..20`) as a SemanticKITTI submission `.label`: each mapped back to its raw id
/// through `learning_map_inv` (an id outside the classes becomes 0, unlabeled), u16 LE, atomically.
///
/// # Errors
/// I/O.
pub fn write_prediction_label(path: &Path, classes: &[u8]) -> Result<(), KittiError> {
    let raw: Vec<u16> = classes
        .iter()
        .map(|&c| kitti_learning_map_inv(c).unwrap_or(0))
        .collect();
    write_label(path, &raw)
}

/// Writes a `.label` file (u16 LE) atomically.
///
/// # Errors
/// I/O.
pub fn write_label(path: &Path, raw_ids: &[u16]) -> Result<(), KittiError> {
    let bytes: Vec<u8> = raw_ids.iter().flat_map(|v| v.to_le_bytes()).collect();
    write_atomic(path, &bytes).map_err(|source| KittiError::Io {
        path: path.into(),
        source,
    })
}

/// MonoScene's target from a full-grid `.label`: raw ids through [`kitti_remap_lut`], then every voxel whose
/// bit is set in the `.invalid` file beside it (same stem) becomes 255. Without an `.invalid` file only the
/// remap applies.
///
/// # Errors
/// I/O or wrong sizes of either file.
pub fn read_target(label_path: &Path) -> Result<Vec<u8>, KittiError> {
    let bytes = read_sized(label_path, 2 * KITTI_VOXELS, KITTI_VOXELS)?;
    // Remap straight from the file bytes through a table covering every u16 (no intermediate buffer, no
    // bounds branch): this runs on 2M voxels per frame in `monomrn score`.
    let small = kitti_remap_lut();
    let lut: Box<[u8; 1 << 16]> = Box::new(std::array::from_fn(|raw| {
        kitti_remap_id(&small, raw as u16)
    }));
    let mut target: Vec<u8> = bytes
        .chunks_exact(2)
        .map(|b| lut[usize::from(u16::from_le_bytes([b[0], b[1]]))])
        .collect();
    let invalid_path = label_path.with_extension("invalid");
    if invalid_path.is_file() {
        let packed = read_sized(&invalid_path, KITTI_VOXELS / 8, KITTI_VOXELS)?;
        for (block, &byte) in target.chunks_exact_mut(8).zip(&packed) {
            for (b, t) in block.iter_mut().enumerate() {
                // Branch-free: OR with 0xFF (= 255, ignore) where the MSB-first bit is set, with 0 elsewhere.
                *t |= 0u8.wrapping_sub((byte >> (7 - b)) & 1);
            }
        }
    }
    Ok(target)
}

/// The frame ids (`NNNNNN`) of `sequence_dir/voxels/`, sorted (MonoScene globs the `.bin` files unsorted):
/// every frame with a `.bin`, `.label` or `.invalid` there, whole or not, so that a frame missing one of
/// them is found and named by the dataset's checks rather than left out unseen.
///
/// # Errors
/// [`KittiError::Io`] naming the `voxels` folder.
pub fn frames(sequence_dir: &Path) -> Result<Vec<String>, KittiError> {
    names(
        &sequence_dir.join("voxels"),
        &[".bin", ".label", ".invalid"],
    )
}

/// The frame ids of `sequence_dir/image_2/*.png`, sorted: every frame of a sequence, the test sequences
/// 11-21 (which have no voxel labels) included.
///
/// # Errors
/// [`KittiError::Io`] naming the `image_2` folder.
pub fn image_frames(sequence_dir: &Path) -> Result<Vec<String>, KittiError> {
    names(&sequence_dir.join("image_2"), &[".png"])
}

/// The names of the entries of `dir` ending with one of `suffixes`, sorted ([`names_with_suffixes`]).
fn names(dir: &Path, suffixes: &[&str]) -> Result<Vec<String>, KittiError> {
    names_with_suffixes(dir, suffixes).map_err(|source| KittiError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

/// The two matrices of `calib.txt` that MonoScene uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calib {
    /// Projection of the left colour camera (cam2), 3×4 row-major.
    pub p2: [[f64; 4]; 3],
    /// Velodyne → rectified cam0 (`cam_from_velo`), padded with `[0 0 0 1]`.
    pub tr: [[f64; 4]; 4],
}

impl Calib {
    /// Parses `calib.txt` text like MonoScene's `read_calib` (stops at the first empty line); `path` names errors.
    ///
    /// # Errors
    /// [`KittiError::CalibLine`] for a malformed line, [`KittiError::CalibKey`] if P2 or Tr is missing or not
    /// 12 numbers.
    pub fn parse(path: &Path, text: &str) -> Result<Self, KittiError> {
        let mut p2 = None;
        let mut tr = None;
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                break;
            }
            let bad = |reason: String| KittiError::CalibLine {
                path: path.into(),
                line: i + 1,
                reason,
            };
            let (key, values) = line
                .split_once(':')
                .ok_or_else(|| bad("no `KEY:` prefix".into()))?;
            let values = values
                .split_whitespace()
                .map(|t| {
                    t.parse::<f64>()
                        .map_err(|_| bad(format!("`{t}` is not a number")))
                })
                .collect::<Result<Vec<f64>, _>>()?;
            match key.trim() {
                "P2" => p2 = Some(values),
                "Tr" => tr = Some(values),
                _ => {}
            }
        }
        let take = |key: &'static str, v: Option<Vec<f64>>| -> Result<[[f64; 4]; 3], KittiError> {
            let v = v.unwrap_or_default();
            if v.len() != CALIB_VALUES {
                return Err(KittiError::CalibKey {
                    path: path.into(),
                    key,
                    expected: CALIB_VALUES,
                    actual: v.len(),
                });
            }
            Ok(std::array::from_fn(|r| {
                std::array::from_fn(|c| v[4 * r + c])
            }))
        };
        let p2 = take("P2", p2)?;
        let t = take("Tr", tr)?;
        let calib = Self {
            p2,
            tr: [t[0], t[1], t[2], [0.0, 0.0, 0.0, 1.0]],
        };
        let invalid = |key: &'static str, reason: &'static str| KittiError::CalibValue {
            path: path.into(),
            key,
            reason,
        };
        calib.intrinsics().check().map_err(|r| invalid("P2", r))?;
        crate::camera::check_rigid(&calib.tr).map_err(|r| invalid("Tr", r))?;
        Ok(calib)
    }

    /// Reads and parses a `calib.txt`.
    ///
    /// # Errors
    /// I/O or any [`Calib::parse`] error.
    pub fn read(path: &Path) -> Result<Self, KittiError> {
        let text = crate::files::read_text(path).map_err(|source| KittiError::Io {
            path: path.into(),
            source,
        })?;
        Self::parse(path, &text)
    }

    /// `K = P2[:, :3]` (fx, fy, cx, cy).
    pub fn intrinsics(&self) -> Intrinsics {
        Intrinsics {
            fx: self.p2[0][0],
            fy: self.p2[1][1],
            cx: self.p2[0][2],
            cy: self.p2[1][2],
        }
    }

    /// `P2 · Tr` (3×4): velodyne points to cam2 pixels, including P2's translation column.
    pub fn proj_matrix(&self) -> [[f64; 4]; 3] {
        let p2 = [self.p2[0], self.p2[1], self.p2[2], [0.0, 0.0, 0.0, 1.0]];
        let m = matmul_4x4(&p2, &self.tr);
        [m[0], m[1], m[2]]
    }

    /// `calib.txt` text with P0..P3 and Tr like the real files. P0 = `[K | 0]`, P1 and P3 shift P0 and P2 by
    /// the stereo baseline ([`KITTI_STEREO_BASELINE_M`]) so tools that read every key find plausible values.
    /// Numbers are written in Rust's shortest round-trip `e` notation, so [`Calib::parse`] gets the exact
    /// values back (the real files' `%e` keeps 7 digits).
    pub fn to_text(&self) -> String {
        let k = self.p2.map(|r| [r[0], r[1], r[2], 0.0]);
        let shift = |m: [[f64; 4]; 3]| {
            let mut m = m;
            m[0][3] -= self.p2[0][0] * KITTI_STEREO_BASELINE_M;
            m
        };
        let line = |key: &str, m: &[[f64; 4]; 3]| {
            let nums: Vec<String> = m.iter().flatten().map(|v| format!("{v:e}")).collect();
            format!("{key}: {}\n", nums.join(" "))
        };
        let tr = [self.tr[0], self.tr[1], self.tr[2]];
        [
            line("P0", &k),
            line("P1", &shift(k)),
            line("P2", &self.p2),
            line("P3", &shift(self.p2)),
            line("Tr", &tr),
        ]
        .concat()
    }

    /// Writes [`Calib::to_text`] atomically.
    ///
    /// # Errors
    /// I/O.
    pub fn write(&self, path: &Path) -> Result<(), KittiError> {
        write_atomic(path, self.to_text().as_bytes()).map_err(|source| KittiError::Io {
            path: path.into(),
            source,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::reference::{f64s, load, u8s};

    fn reference() -> serde_json::Value {
        load("kitti_io_vox2pix.json")
    }

    #[test]
    fn bit_packing_matches_reference() {
        let r = reference();
        let packed = u8s(&r["packed_bytes"]);
        let bits: Vec<u8> = unpack_bits(&packed).into_iter().map(u8::from).collect();
        assert_eq!(bits, u8s(&r["unpacked_bits"]));
        let bools: Vec<bool> = bits.iter().map(|&b| b == 1).collect();
        assert_eq!(pack_bits(&bools), u8s(&r["repacked"]));
    }

    #[test]
    fn calib_matches_reference() {
        let r = reference();
        let calib = Calib::parse(Path::new("calib.txt"), r["calib_txt"].as_str().unwrap()).unwrap();
        assert_eq!(
            calib.p2.iter().flatten().copied().collect::<Vec<_>>(),
            f64s(&r["P2"])
        );
        assert_eq!(
            calib.tr.iter().flatten().copied().collect::<Vec<_>>(),
            f64s(&r["Tr"])
        );
        let k = calib.intrinsics().matrix();
        assert_eq!(
            k.iter().flatten().copied().collect::<Vec<_>>(),
            f64s(&r["cam_k"])
        );
        let proj: Vec<f64> = calib.proj_matrix().iter().flatten().copied().collect();
        for (a, b) in proj.iter().zip(f64s(&r["proj_matrix_P2_at_Tr"])) {
            assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} vs {b}");
        }
        // Written text parses back to exactly the same matrices, and has the five keys of a real file.
        let text = calib.to_text();
        assert_eq!(Calib::parse(Path::new("w.txt"), &text).unwrap(), calib);
        let keys: Vec<&str> = text.lines().map(|l| l.split(':').next().unwrap()).collect();
        assert_eq!(keys, ["P0", "P1", "P2", "P3", "Tr"]);
    }

    /// Values no camera has are refused naming the key: NaN, inf, 1e400 (inf once parsed), fx <= 0, and a Tr
    /// that scales, shears or mirrors.
    #[test]
    fn impossible_calibrations_are_refused() {
        let p = Path::new("c.txt");
        let rigid = "1 0 0 0 0 1 0 0 0 0 1 0";
        for (p2, tr, key) in [
            ("NaN 0 0 0 0 1 0 0 0 0 1 0", rigid, "P2"),
            ("inf 0 0 0 0 1 0 0 0 0 1 0", rigid, "P2"),
            ("1e400 0 0 0 0 1 0 0 0 0 1 0", rigid, "P2"),
            ("0 0 5 0 0 1 5 0 0 0 1 0", rigid, "P2"),
            (
                "700 0 600 0 0 700 180 0 0 0 1 0",
                "2 0 0 0 0 2 0 0 0 0 2 0",
                "Tr",
            ),
            (
                "700 0 600 0 0 700 180 0 0 0 1 0",
                "1 1 0 0 0 1 0 0 0 0 1 0",
                "Tr",
            ),
            (
                "700 0 600 0 0 700 180 0 0 0 1 0",
                "-1 0 0 0 0 1 0 0 0 0 1 0",
                "Tr",
            ),
            (
                "700 0 600 0 0 700 180 0 0 0 1 0",
                "NaN 0 0 0 0 1 0 0 0 0 1 0",
                "Tr",
            ),
        ] {
            let e = Calib::parse(p, &format!("P2: {p2}\nTr: {tr}\n")).unwrap_err();
            assert!(
                matches!(e, KittiError::CalibValue { key: k, .. } if k == key),
                "{p2} / {tr}: {e}"
            );
            assert!(e.to_string().contains("c.txt"), "{e}");
        }
    }

    #[test]
    fn calib_errors() {
        let p = Path::new("c.txt");
        assert!(matches!(
            Calib::parse(p, "P2: 1 2 3\nTr: 1\n"),
            Err(KittiError::CalibKey {
                key: "P2",
                actual: 3,
                ..
            })
        ));
        let twelve = "1 0 0 0 0 1 0 0 0 0 1 0";
        let e = Calib::parse(p, &format!("P2: {twelve}\nTr: 1 x\n")).unwrap_err();
        assert!(matches!(e, KittiError::CalibLine { line: 2, .. }), "{e}");
        assert!(matches!(
            Calib::parse(p, "garbage\n"),
            Err(KittiError::CalibLine { line: 1, .. })
        ));
        // Parsing stops at the first empty line, so a Tr after it is not seen.
        let e = Calib::parse(p, &format!("P2: {twelve}\n\nTr: {twelve}\n")).unwrap_err();
        assert!(matches!(
            e,
            KittiError::CalibKey {
                key: "Tr",
                actual: 0,
                ..
            }
        ));
    }

    /// `.label` remap plus `.invalid`: raw 10 → car (1), raw 52 → 255, raw 0 → 0; voxel 2 invalid → 255.
    #[test]
    fn label_files_and_target() {
        let dir = tempfile::tempdir().unwrap();
        let label = dir.path().join("000000.label");
        let mut raw = vec![0u16; KITTI_VOXELS];
        raw[0] = 10;
        raw[1] = 52;
        raw[2] = 40;
        write_label(&label, &raw).unwrap();
        assert_eq!(read_label(&label, KITTI_VOXELS).unwrap(), raw);
        let t = read_target(&label).unwrap();
        assert_eq!(&t[..4], &[1, 255, 9, 0]);
        let mut invalid = vec![false; KITTI_VOXELS];
        invalid[2] = true;
        write_bits(&dir.path().join("000000.invalid"), &invalid).unwrap();
        assert_eq!(&read_target(&label).unwrap()[..4], &[1, 255, 255, 0]);
        assert_eq!(
            read_bits(&dir.path().join("000000.invalid"), KITTI_VOXELS).unwrap(),
            invalid
        );
        std::fs::write(&label, [0u8; 10]).unwrap();
        let e = read_label(&label, KITTI_VOXELS).unwrap_err();
        assert!(
            matches!(e, KittiError::WrongSize { actual: 10, .. })
                && e.to_string().contains("000000.label")
        );
        assert!(matches!(
            read_bits(&dir.path().join("none.bin"), 8),
            Err(KittiError::Io { .. })
        ));
    }

    #[test]
    fn frames_are_sorted() {
        let dir = tempfile::tempdir().unwrap();
        let vox = dir.path().join("voxels");
        std::fs::create_dir(&vox).unwrap();
        for f in ["000010.bin", "000000.bin", "000005.bin", "000005.label"] {
            std::fs::write(vox.join(f), b"").unwrap();
        }
        assert_eq!(frames(dir.path()).unwrap(), ["000000", "000005", "000010"]);
        assert!(matches!(frames(&vox), Err(KittiError::Io { .. })));
    }
}
