//! Checkpoint files: model weights, optimizer state and the training position in one file with a header and a
//! checksum, written atomically, so that a corrupted or truncated file is refused instead of half-loaded.
//!
//! # Layout (little-endian)
//! | bytes | content |
//! |---|---|
//! | 0-15 | magic `MONOMRN-CKPT\0\0\0\0` |
//! | 16-19 | format version (u32) |
//! | 20-43 | lengths of the header, the model record and the optimizer record (3 x u64) |
//! | 44-47 | CRC-32 (IEEE) of everything after byte 47 |
//! | 48- | header (JSON [`CheckpointHeader`]), model record (burnpack), optimizer record (burnpack) |
//!
//! The model and optimizer records are Burn's own burnpack bytes ([`burn::module::Module::into_record`],
//! [`burn::optim::ModuleOptimizer::into_bytes`]); the record keeps each parameter's id, so the optimizer state
//! (keyed by parameter id) attaches to the reloaded model.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// First bytes of every checkpoint.
pub const CHECKPOINT_MAGIC: [u8; 16] = *b"MONOMRN-CKPT\0\0\0\0";
/// Version of the layout above.
pub const CHECKPOINT_VERSION: u32 = 1;
/// Bytes before the header: magic, version, three lengths, checksum.
const PREAMBLE_BYTES: usize = 16 + 4 + 3 * 8 + 4;

/// Errors of reading or writing a checkpoint.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// I/O failure.
    #[error("checkpoint {path}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Not a checkpoint file.
    #[error("{path} is not a monomrn checkpoint (bad magic bytes)")]
    BadMagic {
        /// The file.
        path: PathBuf,
    },
    /// Written by another format version.
    #[error("checkpoint {path} has format version {actual}, this build reads version {expected}")]
    Version {
        /// The file.
        path: PathBuf,
        /// Supported version.
        expected: u32,
        /// Version found.
        actual: u32,
    },
    /// Shorter (or longer) than its header says: an interrupted copy or a truncated file.
    #[error("checkpoint {path} is truncated: {actual} bytes, its header announces {expected}")]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Bytes announced.
        expected: u64,
        /// Bytes found.
        actual: u64,
    },
    /// The checksum does not match: the file is corrupted.
    #[error("checkpoint {path} is corrupted (CRC-32 {actual:08x}, expected {expected:08x})")]
    Checksum {
        /// The file.
        path: PathBuf,
        /// Checksum stored.
        expected: u32,
        /// Checksum computed.
        actual: u32,
    },
    /// The header is not valid JSON for this schema.
    #[error("checkpoint {path} has an unreadable header")]
    Header {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        #[source]
        source: serde_json::Error,
    },
    /// Burn could not encode or decode a record.
    #[error("checkpoint {path}: {what} record: {message}")]
    Record {
        /// The file.
        path: PathBuf,
        /// `model` or `optimizer`.
        what: &'static str,
        /// Burn's message.
        message: String,
    },
}

/// Where training stands; everything needed to continue exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointHeader {
    /// The resolved config (TOML), seed and epochs included.
    pub config_toml: String,
    /// Optimizer steps completed (the LR schedule position).
    pub step: u64,
    /// Epoch in progress (0-based).
    pub epoch: u64,
    /// Batches of that epoch already done (their order is `epoch_order(seed, epoch)`).
    pub batch_in_epoch: u64,
    /// Total steps of the run (the poly schedule's horizon).
    pub total_steps: u64,
    /// Sum and count of the training losses of the epoch in progress (for its mean).
    pub epoch_loss_sum: f64,
    /// Number of batches in `epoch_loss_sum`.
    pub epoch_loss_count: u64,
    /// Best validation mIoU of the final output so far, and the step it was reached at.
    pub best: Option<(f64, u64)>,
    /// Training wall time so far, seconds.
    pub elapsed_s: f64,
    /// Whether the run reached its last epoch.
    pub finished: bool,
}

/// A checkpoint in memory.
#[derive(Debug, Clone)]
pub struct Checkpoint {
    /// Position and config.
    pub header: CheckpointHeader,
    /// Model record (burnpack bytes).
    pub model: Vec<u8>,
    /// Optimizer record (burnpack bytes).
    pub optimizer: Vec<u8>,
}

impl Checkpoint {
    /// Serialises to the layout of the module docs.
    ///
    /// # Panics
    /// Never: the header always serialises.
    pub fn to_bytes(&self) -> Vec<u8> {
        let header = serde_json::to_vec(&self.header).expect("the header serialises");
        let mut body = Vec::with_capacity(header.len() + self.model.len() + self.optimizer.len());
        body.extend_from_slice(&header);
        body.extend_from_slice(&self.model);
        body.extend_from_slice(&self.optimizer);
        let mut out = Vec::with_capacity(PREAMBLE_BYTES + body.len());
        out.extend_from_slice(&CHECKPOINT_MAGIC);
        out.extend_from_slice(&CHECKPOINT_VERSION.to_le_bytes());
        for len in [header.len(), self.model.len(), self.optimizer.len()] {
            out.extend_from_slice(&(len as u64).to_le_bytes());
        }
        out.extend_from_slice(&crc32fast::hash(&body).to_le_bytes());
        out.extend_from_slice(&body);
        out
    }

    /// Parses and verifies bytes (`path` names errors).
    ///
    /// # Errors
    /// [`CheckpointError::BadMagic`], [`CheckpointError::Version`], [`CheckpointError::Truncated`],
    /// [`CheckpointError::Checksum`] or [`CheckpointError::Header`].
    pub fn from_bytes(path: &Path, bytes: &[u8]) -> Result<Self, CheckpointError> {
        let path_buf = || path.to_path_buf();
        if bytes.len() < 16 || bytes[..16] != CHECKPOINT_MAGIC {
            return Err(CheckpointError::BadMagic { path: path_buf() });
        }
        if bytes.len() < PREAMBLE_BYTES {
            return Err(CheckpointError::Truncated {
                path: path_buf(),
                expected: PREAMBLE_BYTES as u64,
                actual: bytes.len() as u64,
            });
        }
        let u32_at =
            |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
        let u64_at = |i: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[i..i + 8]);
            u64::from_le_bytes(b)
        };
        let version = u32_at(16);
        if version != CHECKPOINT_VERSION {
            return Err(CheckpointError::Version {
                path: path_buf(),
                expected: CHECKPOINT_VERSION,
                actual: version,
            });
        }
        let lens = [u64_at(20), u64_at(28), u64_at(36)];
        let expected = lens
            .iter()
            .try_fold(PREAMBLE_BYTES as u64, |acc, &l| acc.checked_add(l))
            .unwrap_or(u64::MAX);
        if bytes.len() as u64 != expected {
            return Err(CheckpointError::Truncated {
                path: path_buf(),
                expected,
                actual: bytes.len() as u64,
            });
        }
        let body = &bytes[PREAMBLE_BYTES..];
        let stored = u32_at(44);
        let actual = crc32fast::hash(body);
        if stored != actual {
            return Err(CheckpointError::Checksum {
                path: path_buf(),
                expected: stored,
                actual,
            });
        }
        let (h, m) = (lens[0] as usize, lens[1] as usize);
        let header =
            serde_json::from_slice(&body[..h]).map_err(|source| CheckpointError::Header {
                path: path_buf(),
                source,
            })?;
        Ok(Self {
            header,
            model: body[h..h + m].to_vec(),
            optimizer: body[h + m..].to_vec(),
        })
    }

    /// Reads and verifies a checkpoint file.
    ///
    /// # Errors
    /// [`CheckpointError::Io`] or any error of [`Self::from_bytes`].
    pub fn read(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(path, &bytes)
    }

    /// Writes atomically: a temporary file in the same folder, flushed to disk, then renamed over `path`, so
    /// a crash leaves either the old or the new checkpoint, never a partial one.
    ///
    /// # Errors
    /// [`CheckpointError::Io`].
    pub fn write(&self, path: &Path) -> Result<(), CheckpointError> {
        let io = |source| CheckpointError::Io {
            path: path.to_path_buf(),
            source,
        };
        let file_name = path
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or("checkpoint");
        let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
        let result = (|| {
            let mut f = std::fs::File::create(&tmp)?;
            f.write_all(&self.to_bytes())?;
            f.sync_all()?;
            std::fs::rename(&tmp, path)
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result.map_err(io)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Checkpoint {
        Checkpoint {
            header: CheckpointHeader {
                config_toml: "a = 1\n".into(),
                step: 7,
                epoch: 1,
                batch_in_epoch: 3,
                total_steps: 20,
                epoch_loss_sum: 4.5,
                epoch_loss_count: 3,
                best: Some((0.25, 4)),
                elapsed_s: 12.5,
                finished: false,
            },
            model: vec![1, 2, 3, 4, 5],
            optimizer: vec![9, 8, 7],
        }
    }

    #[test]
    fn round_trip_through_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("latest.ckpt");
        sample().write(&path).unwrap();
        let back = Checkpoint::read(&path).unwrap();
        assert_eq!(back.header, sample().header);
        assert_eq!(
            (back.model, back.optimizer),
            (sample().model, sample().optimizer)
        );
        // No temporary file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn truncated_and_corrupted_files_are_refused() {
        let p = Path::new("x.ckpt");
        let bytes = sample().to_bytes();
        let err = Checkpoint::from_bytes(p, &bytes[..bytes.len() - 2]).unwrap_err();
        assert!(matches!(err, CheckpointError::Truncated { .. }), "{err}");
        assert!(err.to_string().contains("truncated"), "{err}");
        let err = Checkpoint::from_bytes(p, &bytes[..30]).unwrap_err();
        assert!(matches!(err, CheckpointError::Truncated { .. }), "{err}");
        let mut flipped = bytes.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 0x40;
        let err = Checkpoint::from_bytes(p, &flipped).unwrap_err();
        assert!(matches!(err, CheckpointError::Checksum { .. }), "{err}");
        assert!(err.to_string().contains("corrupted"), "{err}");
        let err =
            Checkpoint::from_bytes(p, b"PK\x03\x04 not a checkpoint at all.....").unwrap_err();
        assert!(matches!(err, CheckpointError::BadMagic { .. }), "{err}");
        let mut v2 = bytes;
        v2[16] = 2;
        assert!(matches!(
            Checkpoint::from_bytes(p, &v2),
            Err(CheckpointError::Version { actual: 2, .. })
        ));
    }
}
