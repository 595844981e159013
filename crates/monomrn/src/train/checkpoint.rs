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
//!
//! # Versions
//! - 4: the config's optional keys default to the recommended preset's values (`configs/nyu.toml`), keys
//!   that have no effect are absent (validation refuses them), and `train.sequence_weighting` sets only
//!   `L_MSSC`'s exponent (`train.mask_loss_steps` the mask loss's range). Up to version 3 an absent optional
//!   key took the defaults of [`V3_CONFIG_DEFAULTS`], every key was written, effective or not, and
//!   `sequence_weighting = "as-printed"` also left `m_N` out of the mask loss.
//! - 3: the coarse stage's modules live in the model's `coarse` (`coarse.encoder`, `coarse.depth_head`,
//!   `coarse.net`, `coarse.head`), and the MRN's own head is named for how it reads out (`mrn.head.Own`,
//!   `mrn.head.Corrected`).
//! - 2: the MRN's modules live in the model's `mrn` (`mrn.input`, `mrn.grus`, `mrn.mask_updater`); the coarse
//!   stage's sat at the top of the model (`encoder`, `depth_head`, `coarse`, `head`), and the MRN's head was
//!   `mrn.head`. [`V2_MODEL_KEYS`] and the config's `mrn.head` name them in version 3.
//! - 1: the MRN's modules sat at the top of the model too (`input_aic`, `grus`, `mask_updater`), and the config
//!   had a `projection.surface_reduce` that nothing read. [`V1_MODEL_KEYS`] renames them to version 2, and the
//!   dead key is dropped from the config.
//!
//! [`Checkpoint::from_bytes`] upgrades older versions in memory, one version at a time: the record's tensors
//! are renamed (their ids, and so the optimizer state, are kept). The config of a checkpoint before version 4
//! gets the defaults it was read with written out, its two-in-one sequence switch split and its keys without
//! effect removed first, so that the other steps (version 3's key names depend on `mrn.head`) read it as it was
//! trained, and an old checkpoint builds exactly the model it was trained as.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::Device;
use burn::store::ModuleRecord;
use burn::tensor::Bytes;
use serde::{Deserialize, Serialize};

use super::{BEST_CHECKPOINT, LATEST_CHECKPOINT};
use crate::config::{ConfigError, MonoMrnConfig, MrnHead};
use crate::model::MonoMrn;

/// First bytes of every checkpoint.
pub const CHECKPOINT_MAGIC: [u8; 16] = *b"MONOMRN-CKPT\0\0\0\0";
/// Version this build writes (see the module docs).
pub const CHECKPOINT_VERSION: u32 = 4;
/// The oldest version this build reads (upgraded on reading).
pub const OLDEST_READABLE_VERSION: u32 = 1;
/// Version 1's model record keys and their version-2 names, as prefixes.
pub const V1_MODEL_KEYS: [(&str, &str); 3] = [
    ("input_aic.", "mrn.input."),
    ("grus.", "mrn.grus."),
    ("mask_updater.", "mrn.mask_updater."),
];
/// Version 2's model record keys and their version-3 names, as prefixes (the MRN's own head, `mrn.head.`, is
/// renamed by the config's `mrn.head`).
pub const V2_MODEL_KEYS: [(&str, &str); 4] = [
    ("encoder.", "coarse.encoder."),
    ("depth_head.", "coarse.depth_head."),
    ("coarse.", "coarse.net."),
    ("head.", "coarse.head."),
];
/// The optional keys whose default changed in version 4, with the value (a TOML literal) that a config of
/// versions 1-3 omitting them was read with.
pub const V3_CONFIG_DEFAULTS: [(&str, &str, &str); 4] = [
    ("mrn", "head", "\"shared\""),
    ("mrn", "coarse_gradient", "\"flows\""),
    ("mask", "detach_input", "false"),
    ("train", "scal_outputs", "\"final\""),
];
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
    #[error(
        "checkpoint {path} has format version {actual}, this build reads versions {OLDEST_READABLE_VERSION} to {expected}"
    )]
    Version {
        /// The file.
        path: PathBuf,
        /// Supported version.
        expected: u32,
        /// Version found.
        actual: u32,
    },
    /// Shorter (or longer) than its header says: an interrupted copy, a truncated file, or bytes appended.
    #[error(
        "checkpoint {path} {}: {actual} bytes, its header announces {expected}",
        if .actual < .expected { "is truncated" } else { "has bytes appended after its end" }
    )]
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
    /// A run directory without checkpoints.
    #[error("{path} holds no {BEST_CHECKPOINT} or {LATEST_CHECKPOINT}")]
    NoCheckpoint {
        /// The run directory.
        path: PathBuf,
    },
    /// The checkpoint's config does not parse.
    #[error("checkpoint {path} holds an unreadable config")]
    ConfigParse {
        /// The checkpoint.
        path: PathBuf,
        /// The TOML error.
        #[source]
        source: Box<toml::de::Error>,
    },
    /// The checkpoint's config does not validate.
    #[error("checkpoint {path} holds an invalid config")]
    ConfigInvalid {
        /// The checkpoint.
        path: PathBuf,
        /// The field error.
        #[source]
        source: ConfigError,
    },
}

impl CheckpointError {
    /// A record (`what`: `model` or `optimizer`) of the checkpoint `path` that Burn could not encode or
    /// decode: one constructor for the loader, the version upgrade, the trainer and `infer`.
    pub fn record(path: &Path, what: &'static str, e: impl std::fmt::Display) -> Self {
        Self::Record {
            path: path.to_path_buf(),
            what,
            message: first_of_list(&e.to_string()),
        }
    }
}

/// Burn's record errors list every tensor that does not fit, as one `[\"...\", \"...\"]` list (hundreds of
/// entries for a model of another size): the first entry says what is wrong, and a count says how far it goes.
fn first_of_list(message: &str) -> String {
    let Some((head, list)) = message.split_once("[\"") else {
        return message.to_string();
    };
    let entries: Vec<&str> = list.trim_end_matches("\"]").split("\", \"").collect();
    match entries.len() {
        1 => format!("{head}{}", entries[0]),
        n => format!("{head}{} (and {} more)", entries[0], n - 1),
    }
}

/// Where training stands; everything needed to continue exactly. The default is the position of a model that
/// never trained.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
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
    /// Best validation mIoU of the final output so far (a depth-stage run: lowest depth RMS, metres), and the
    /// step it was reached at.
    pub best: Option<(f64, u64)>,
    /// A depth-stage run: the depth metrics of the validation this checkpoint was written after (its `rmse`
    /// becomes the scene model's `depth.rms_error_m`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_val: Option<ssc_core::depth_metrics::DepthMetrics>,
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
        if !(OLDEST_READABLE_VERSION..=CHECKPOINT_VERSION).contains(&version) {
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
        let checkpoint = Self {
            header,
            model: body[h..h + m].to_vec(),
            optimizer: body[h + m..].to_vec(),
        };
        let checkpoint = if version < 2 {
            checkpoint.upgraded_from_v1(path)?
        } else {
            checkpoint
        };
        let checkpoint = if version < 4 {
            checkpoint.upgraded_config_from_v3(path)?
        } else {
            checkpoint
        };
        if version < 3 {
            checkpoint.upgraded_from_v2(path)
        } else {
            Ok(checkpoint)
        }
    }

    /// The config of versions 1-3 in version 4's terms (see the module docs): the same model and objective.
    fn upgraded_config_from_v3(mut self, path: &Path) -> Result<Self, CheckpointError> {
        let config_error = |e: toml::de::Error| {
            CheckpointError::record(path, "model", format!("its config: {}", e.message()))
        };
        let mut config: toml::Table =
            toml::from_str(&self.header.config_toml).map_err(config_error)?;
        for (section, key, literal) in V3_CONFIG_DEFAULTS {
            if let Some(table) = config.get_mut(section).and_then(|t| t.as_table_mut())
                && !table.contains_key(key)
            {
                let mut parsed: toml::Table =
                    toml::from_str(&format!("v = {literal}")).expect("the defaults are TOML");
                table.insert(key.into(), parsed.remove("v").expect("v was parsed"));
            }
        }
        if let Some(train) = config.get_mut("train").and_then(|t| t.as_table_mut())
            && train.get("sequence_weighting").and_then(|v| v.as_str()) == Some("as-printed")
        {
            train.insert("mask_loss_steps".into(), "as-printed".into());
        }
        let parsed: MonoMrnConfig = toml::Value::Table(config)
            .try_into()
            .map_err(config_error)?;
        self.header.config_toml = parsed.without_ineffective_keys().to_toml_string();
        Ok(self)
    }

    /// Renames the model record's tensors by `rename` (`None` keeps a name); their ids are kept.
    fn rename_model_keys(
        &mut self,
        path: &Path,
        rename: impl Fn(&str) -> Option<String>,
    ) -> Result<(), CheckpointError> {
        let record_error = |e: &dyn std::fmt::Display| CheckpointError::record(path, "model", e);
        let tensors =
            burn_pack::Reader::from_bytes(Bytes::from_bytes_vec(std::mem::take(&mut self.model)))
                .and_then(|r| r.into_tensors())
                .map_err(|e| record_error(&e))?;
        let renamed = tensors
            .into_iter()
            .map(|t| {
                let (name, dtype, shape, id, bytes) = t.into_parts()?;
                let name = rename(&name).unwrap_or(name);
                Ok(burn_pack::Tensor::new(name, dtype, shape, id, bytes))
            })
            .collect::<Result<Vec<_>, burn_pack::Error>>()
            .map_err(|e| record_error(&e))?;
        self.model = burn_pack::Writer::new(renamed)
            .into_bytes()
            .map_err(|e| record_error(&e))?
            .to_vec();
        Ok(())
    }

    /// Version 2 in version 3's layout (see the module docs).
    fn upgraded_from_v2(mut self, path: &Path) -> Result<Self, CheckpointError> {
        let config = MonoMrnConfig::from_toml_str(&self.header.config_toml).map_err(|source| {
            CheckpointError::ConfigParse {
                path: path.to_path_buf(),
                source,
            }
        })?;
        let readout = match config.mrn.head {
            MrnHead::Shared | MrnHead::Own => "mrn.head.Own.",
            MrnHead::Corrected => "mrn.head.Corrected.",
        };
        self.rename_model_keys(path, |name| {
            if let Some(rest) = name.strip_prefix("mrn.head.") {
                return Some(format!("{readout}{rest}"));
            }
            prefix_renamed(name, &V2_MODEL_KEYS)
        })?;
        Ok(self)
    }

    /// Version 1 in version 2's layout (see the module docs).
    fn upgraded_from_v1(mut self, path: &Path) -> Result<Self, CheckpointError> {
        let record_error = |e: &dyn std::fmt::Display| CheckpointError::record(path, "model", e);
        self.rename_model_keys(path, |name| prefix_renamed(name, &V1_MODEL_KEYS))?;
        let mut config: toml::Table = toml::from_str(&self.header.config_toml)
            .map_err(|e| record_error(&format!("its config: {}", e.message())))?;
        if let Some(projection) = config.get_mut("projection").and_then(|p| p.as_table_mut()) {
            projection.remove("surface_reduce");
        }
        self.header.config_toml = toml::to_string(&config).expect("a TOML table serialises");
        Ok(self)
    }

    /// Reads and verifies a checkpoint file.
    ///
    /// # Errors
    /// [`CheckpointError::Io`] or any error of [`Self::from_bytes`].
    pub fn read(path: &Path) -> Result<Self, CheckpointError> {
        let bytes = ssc_core::files::read_capped(path, ssc_core::files::MAX_ARRAY_BYTES).map_err(
            |source| CheckpointError::Io {
                path: path.to_path_buf(),
                source,
            },
        )?;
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
        ssc_core::atomic::write_atomic(path, &self.to_bytes()).map_err(io)
    }
}

/// `name` with the first matching `(old, new)` prefix replaced.
fn prefix_renamed(name: &str, keys: &[(&str, &str)]) -> Option<String> {
    keys.iter()
        .find_map(|(old, new)| name.strip_prefix(old).map(|rest| format!("{new}{rest}")))
}

/// The checkpoint a `--checkpoint` argument names: the file itself, or a run directory's `best.ckpt`, else its
/// `latest.ckpt`.
///
/// # Errors
/// [`CheckpointError::NoCheckpoint`] for a directory without either file.
pub fn resolve_checkpoint(path: &Path) -> Result<PathBuf, CheckpointError> {
    if !path.is_dir() {
        return Ok(path.to_path_buf());
    }
    [BEST_CHECKPOINT, LATEST_CHECKPOINT]
        .iter()
        .map(|name| path.join(name))
        .find(|p| p.is_file())
        .ok_or_else(|| CheckpointError::NoCheckpoint {
            path: path.to_path_buf(),
        })
}

/// Builds the model of `config` on `device` and loads a checkpoint's weights into it.
///
/// # Errors
/// [`CheckpointError::Record`] if the weights do not fit the config.
pub fn load_model(
    config: &MonoMrnConfig,
    checkpoint: &Checkpoint,
    path: &Path,
    device: &Device,
) -> Result<MonoMrn, CheckpointError> {
    let record_error = |e| CheckpointError::record(path, "model", e);
    let record = ModuleRecord::from_bytes(Bytes::from_bytes_vec(checkpoint.model.clone()))
        .map_err(record_error)?;
    MonoMrn::init(config, device)
        .try_load_record(record)
        .map_err(record_error)
}

/// Parses, verifies and loads a checkpoint held in memory (`name` labels errors): the model built from its
/// config (checked) with the checkpoint's weights, and that whole config (the model keeps only its sections).
///
/// # Errors
/// Checkpoint, config or record errors naming `name`.
pub fn load_checkpoint_bytes(
    name: &Path,
    bytes: &[u8],
    device: &Device,
) -> Result<(MonoMrn, MonoMrnConfig), CheckpointError> {
    let ckpt = Checkpoint::from_bytes(name, bytes)?;
    let config = MonoMrnConfig::from_toml_str(&ckpt.header.config_toml).map_err(|source| {
        CheckpointError::ConfigParse {
            path: name.to_path_buf(),
            source,
        }
    })?;
    config
        .validate()
        .map_err(|source| CheckpointError::ConfigInvalid {
            path: name.to_path_buf(),
            source,
        })?;
    Ok((load_model(&config, &ckpt, name, device)?, config))
}

/// The one loader of `eval`, `infer`, `demo` and `robustness`: reads the checkpoint a `--checkpoint` argument
/// names ([`resolve_checkpoint`]) and loads its model; returns the model, its whole config and the file it
/// came from.
///
/// # Errors
/// As [`load_checkpoint_bytes`], plus I/O errors naming the file.
pub fn load_checkpoint(
    path: &Path,
    device: &Device,
) -> Result<(MonoMrn, MonoMrnConfig, PathBuf), CheckpointError> {
    let file = resolve_checkpoint(path)?;
    let bytes = ssc_core::files::read_capped(&file, ssc_core::files::MAX_ARRAY_BYTES).map_err(
        |source| CheckpointError::Io {
            path: file.clone(),
            source,
        },
    )?;
    let (model, config) = load_checkpoint_bytes(&file, &bytes, device)?;
    Ok((model, config, file))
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
                depth_val: None,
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

    /// A record error names the first tensor that does not fit and counts the others.
    #[test]
    fn record_errors_are_cut_to_their_first_entry() {
        assert_eq!(
            first_of_list(r#"Apply errors: ["a: shape mismatch", "b: shape mismatch", "c"]"#),
            "Apply errors: a: shape mismatch (and 2 more)"
        );
        assert_eq!(
            first_of_list(r#"Missing tensors: ["x.weight"]"#),
            "Missing tensors: x.weight"
        );
        assert_eq!(first_of_list("no list"), "no list");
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
        for version in [0, CHECKPOINT_VERSION + 1] {
            let mut other = bytes.clone();
            other[16..20].copy_from_slice(&version.to_le_bytes());
            let err = Checkpoint::from_bytes(p, &other).unwrap_err();
            assert!(
                matches!(err, CheckpointError::Version { actual, .. } if actual == version),
                "{err}"
            );
        }
    }

    /// Names and parameter ids of a model record, sorted.
    fn names_and_ids(record: &[u8]) -> Vec<(String, Option<u64>)> {
        let mut v: Vec<(String, Option<u64>)> =
            burn_pack::Reader::from_bytes(Bytes::from_bytes_vec(record.to_vec()))
                .unwrap()
                .into_tensors()
                .unwrap()
                .into_iter()
                .map(|t| (t.name.clone(), t.param_id))
                .collect();
        v.sort();
        v
    }

    /// The oracle-depth demo model of an earlier release, kept as a fixture, is version 2: it reads through
    /// [`V2_MODEL_KEYS`], its coarse stage lands in `coarse.*` and its correction head in `mrn.head.Corrected`,
    /// every parameter id survives, and the version-3 model takes every tensor (Burn refuses missing and unused
    /// ones).
    #[test]
    fn version_2_checkpoints_load_through_the_key_map() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/checkpoint-v2.ckpt"
        ));
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(
            bytes[16..20],
            2u32.to_le_bytes(),
            "the fixture is version 2"
        );
        let ckpt = Checkpoint::from_bytes(path, &bytes).unwrap();
        let new = names_and_ids(&ckpt.model);
        for prefix in [
            "coarse.encoder.backbone.",
            "coarse.net.stem.",
            "coarse.head.fc2.",
            "mrn.head.Corrected.fc2.",
            "mrn.grus.0.",
        ] {
            assert!(
                new.iter().any(|(n, _)| n.starts_with(prefix)),
                "{prefix}: {new:?}"
            );
        }
        let top: std::collections::BTreeSet<&str> = new
            .iter()
            .map(|(n, _)| n.split('.').next().unwrap())
            .collect();
        assert_eq!(top.into_iter().collect::<Vec<_>>(), ["coarse", "mrn"]);
        let raw = {
            let mut raw_ckpt = bytes.clone();
            raw_ckpt[16..20].copy_from_slice(&CHECKPOINT_VERSION.to_le_bytes());
            Checkpoint::from_bytes(path, &raw_ckpt).unwrap()
        };
        let ids = |v: &[(String, Option<u64>)]| {
            let mut ids: Vec<Option<u64>> = v.iter().map(|(_, id)| *id).collect();
            ids.sort();
            ids
        };
        assert_eq!(ids(&names_and_ids(&raw.model)), ids(&new));
        let config = crate::config::MonoMrnConfig::from_toml_str(&ckpt.header.config_toml).unwrap();
        let model = load_model(&config, &ckpt, path, &Device::flex());
        assert!(model.is_ok(), "{:?}", model.err().map(|e| e.to_string()));
    }

    /// An older release's demo checkpoint, kept as a fixture, is version 1: it reads through both key maps,
    /// every renamed tensor lands on the current model (Burn refuses missing and unused tensors), the dead
    /// config key is gone, and the ids that the optimizer state is keyed by survive the renaming.
    #[test]
    fn version_1_checkpoints_load_through_the_key_map() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../fixtures/checkpoint-v1.ckpt"
        ));
        let bytes = std::fs::read(path).unwrap();
        assert_eq!(
            bytes[16..20],
            1u32.to_le_bytes(),
            "the fixture predates version 2"
        );
        let ckpt = Checkpoint::from_bytes(path, &bytes).unwrap();
        let new = names_and_ids(&ckpt.model);
        assert!(
            new.iter().any(|(n, _)| n.starts_with("mrn.input.")),
            "{new:?}"
        );
        assert!(new.iter().any(|(n, _)| n.starts_with("mrn.grus.0.")));
        assert!(new.iter().any(|(n, _)| n.starts_with("mrn.mask_updater.")));
        assert!(
            !new.iter()
                .any(|(n, _)| V1_MODEL_KEYS.iter().any(|(old, _)| n.starts_with(old))),
            "{new:?}"
        );
        // The raw version-1 record: the same ids under the old names.
        let raw = {
            let mut raw_ckpt = bytes.clone();
            raw_ckpt[16..20].copy_from_slice(&CHECKPOINT_VERSION.to_le_bytes());
            Checkpoint::from_bytes(path, &raw_ckpt).unwrap()
        };
        let old = names_and_ids(&raw.model);
        assert_eq!(old.len(), new.len());
        let ids = |v: &[(String, Option<u64>)]| {
            let mut ids: Vec<Option<u64>> = v.iter().map(|(_, id)| *id).collect();
            ids.sort();
            ids
        };
        assert_eq!(ids(&old), ids(&new));
        assert!(!ckpt.header.config_toml.contains("surface_reduce"));
        let config = crate::config::MonoMrnConfig::from_toml_str(&ckpt.header.config_toml).unwrap();
        config.validate().unwrap();
        let model = load_model(&config, &ckpt, path, &Device::flex());
        assert!(model.is_ok(), "{:?}", model.err().map(|e| e.to_string()));
        assert!(model.unwrap().mrn.is_some());
    }

    /// Every checkpoint of an earlier release (format versions 1 and 2, written when an omitted key had other
    /// defaults and every key was stored) loads as the model it was trained as: its config upgraded to the same head,
    /// gradient routing, mask input and `L_scal` placement, without the keys that have no effect, and its
    /// weights fit that model exactly (Burn refuses a missing or an unused tensor, so a version-1 checkpoint
    /// read with today's `corrected` default would fail for want of the correction head's weights).
    #[test]
    fn older_checkpoints_load_as_they_were_trained() {
        use crate::config::{CoarseGradient, MrnHead, ScalOutputs};
        let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
        for (file, head, gradient) in [
            (
                "fixtures/checkpoint-v2.ckpt",
                MrnHead::Corrected,
                CoarseGradient::MrnOnly,
            ),
            (
                "fixtures/checkpoint-kitti-v2.ckpt",
                MrnHead::Shared,
                CoarseGradient::Flows,
            ),
            (
                "fixtures/checkpoint-v1.ckpt",
                MrnHead::Shared,
                CoarseGradient::Flows,
            ),
        ] {
            let path = root.join(file);
            let bytes = std::fs::read(&path).unwrap();
            let version = u32::from_le_bytes(bytes[16..20].try_into().unwrap());
            assert!(version < CHECKPOINT_VERSION, "{file} predates version 3");
            let device = Device::flex();
            let (model, config) = load_checkpoint_bytes(&path, &bytes, &device).unwrap();
            assert_eq!(
                (config.mrn.head, config.mrn.coarse_gradient),
                (head, gradient),
                "{file}"
            );
            assert_eq!(config.mask.detach_input, Some(true), "{file}");
            assert_eq!(
                config.train.scal_outputs,
                Some(ScalOutputs::Sequence),
                "{file}"
            );
            assert_eq!(
                config.train.momentum, None,
                "{file}: AdamW reads no momentum"
            );

            assert!(model.mrn.is_some(), "{file}");
        }
    }
}
