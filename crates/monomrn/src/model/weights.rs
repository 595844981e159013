//! Loading torchvision ImageNet ResNet weights (`.pth` or `.safetensors`) into the encoder's [`ResNet`], through
//! burn-store (`PytorchStore`, `SafetensorsStore` with `PyTorchToBurnAdapter`: BN `weight`/`bias` ->
//! `gamma`/`beta`).
//!
//! Key mapping: the module's fields already carry torchvision's names (`conv1`, `bn1`, `layer3.4.conv2`, ...),
//! so only `downsample.0` -> `downsample.conv` and `downsample.1` -> `downsample.bn` are remapped. torchvision's
//! classifier (`fc.*`) and the batch-norm counters (`*.num_batches_tracked`) are expected extras and ignored;
//! any other unexpected key, any missing key or a shape mismatch is an error that lists the keys.

use std::path::{Path, PathBuf};

use burn::store::{
    ApplyResult, KeyRemapper, ModuleSnapshot, PyTorchToBurnAdapter, PytorchStore, SafetensorsStore,
};

use super::encoder::ResNet;

/// Keys of a torchvision checkpoint that the trunk does not use.
const IGNORED_KEY_PATTERNS: [&str; 2] = ["fc.", "num_batches_tracked"];
/// Remapping rules from torchvision keys to the module's paths (regex, replacement).
const KEY_REMAPS: [(&str, &str); 2] = [
    (r"\.downsample\.0\.", ".downsample.conv."),
    (r"\.downsample\.1\.", ".downsample.bn."),
];
/// How many keys an error message lists before "...".
const KEYS_SHOWN: usize = 8;

/// Errors of loading encoder weights.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum WeightsError {
    /// Not `.pth`/`.pt` or `.safetensors`.
    #[error("{path}: unknown weights format (expected .pth, .pt or .safetensors)")]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The PyTorch reader failed.
    #[error("reading {path}")]
    Pytorch {
        /// The file.
        path: PathBuf,
        /// burn-store's error.
        #[source]
        source: Box<burn::store::PytorchStoreError>,
    },
    /// The safetensors reader failed.
    #[error("reading {path}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// burn-store's error.
        #[source]
        source: Box<burn::store::SafetensorsStoreError>,
    },
    /// Keys or shapes do not match the encoder.
    #[error(
        "{path} does not match the encoder: {} missing key(s) [{}], {} unexpected key(s) [{}], {} shape error(s) [{}]",
        missing.len(), list(missing), unexpected.len(), list(unexpected), errors.len(), list(errors)
    )]
    Mismatch {
        /// The file.
        path: PathBuf,
        /// Encoder tensors the file lacks (module paths).
        missing: Vec<String>,
        /// File tensors the encoder has no place for (file keys, after remapping).
        unexpected: Vec<String>,
        /// Shape or dtype mismatches, one line each.
        errors: Vec<String>,
    },
}

fn list(keys: &[String]) -> String {
    let mut s = keys
        .iter()
        .take(KEYS_SHOWN)
        .cloned()
        .collect::<Vec<_>>()
        .join(", ");
    if keys.len() > KEYS_SHOWN {
        s.push_str(", ...");
    }
    s
}

/// What a successful load applied.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LoadReport {
    /// Tensors written into the encoder.
    pub applied: usize,
    /// File keys ignored on purpose (`fc.*`, `num_batches_tracked`).
    pub ignored: usize,
}

fn check(path: &Path, result: ApplyResult) -> Result<LoadReport, WeightsError> {
    let ignored = |k: &String| IGNORED_KEY_PATTERNS.iter().any(|p| k.contains(p));
    let unexpected: Vec<String> = result
        .unused
        .iter()
        .filter(|k| !ignored(k))
        .cloned()
        .collect();
    let missing: Vec<String> = result.missing.iter().map(|(p, _)| p.clone()).collect();
    let errors: Vec<String> = result.errors.iter().map(ToString::to_string).collect();
    if !missing.is_empty() || !unexpected.is_empty() || !errors.is_empty() {
        return Err(WeightsError::Mismatch {
            path: path.to_path_buf(),
            missing,
            unexpected,
            errors,
        });
    }
    Ok(LoadReport {
        applied: result.applied.len(),
        ignored: result.unused.len() + result.skipped.len(),
    })
}

/// [`KEY_REMAPS`] for either store.
fn torchvision_keys() -> KeyRemapper {
    KeyRemapper::from_patterns(KEY_REMAPS.to_vec()).expect("KEY_REMAPS are valid regexes")
}

/// Loads torchvision ResNet weights into `resnet` (in place). burn-store's own validation is off so that every
/// missing key, unexpected key and shape mismatch is collected and reported together.
///
/// # Errors
/// [`WeightsError`]: unreadable file, unknown format, or keys/shapes that do not match (listed).
pub fn load_torchvision_resnet(
    resnet: &mut ResNet,
    path: &Path,
) -> Result<LoadReport, WeightsError> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    let result = match ext {
        "pth" | "pt" => {
            let mut store = PytorchStore::from_file(path)
                .remap(torchvision_keys())
                .allow_partial(true)
                .validate(false);
            resnet
                .load_from(&mut store)
                .map_err(|e| WeightsError::Pytorch {
                    path: path.to_path_buf(),
                    source: Box::new(e),
                })?
        }
        "safetensors" => {
            let mut store = SafetensorsStore::from_file(path)
                .with_from_adapter(PyTorchToBurnAdapter)
                .remap(torchvision_keys())
                .allow_partial(true)
                .validate(false);
            resnet
                .load_from(&mut store)
                .map_err(|e| WeightsError::Safetensors {
                    path: path.to_path_buf(),
                    source: Box::new(e),
                })?
        }
        _ => {
            return Err(WeightsError::UnknownFormat {
                path: path.to_path_buf(),
            });
        }
    };
    check(path, result)
}

#[cfg(test)]
mod tests {
    use burn::prelude::*;

    use super::*;
    use crate::config::{BlockKind, DecoderKind, EncoderSection};

    const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/resnet-keys");

    fn expected() -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(format!("{DIR}/expected.json")).unwrap())
            .unwrap()
    }

    fn resnet(block: BlockKind, layers: [usize; 4], base: usize, device: &Device) -> ResNet {
        let c = EncoderSection {
            block,
            layers,
            base_width: base,
            feature_channels: 4,
            input_downsample: 1,
            pretrained: None,
            decoder: DecoderKind::Light,
        };
        c.init_backbone(crate::model::encoder::RGB_CHANNELS, device)
    }

    /// `x[0, c, i, j] = sin(0.05 (c H W + i W + j))`, as in gen.py.
    fn input(device: &Device) -> Tensor<4> {
        let (h, w) = (64, 64);
        let v: Vec<f32> = (0..3 * h * w)
            .map(|n| (0.05 * n as f64).sin() as f32)
            .collect();
        Tensor::from_data(TensorData::new(v, [1, 3, h, w]), device)
    }

    fn assert_layer4_matches(r: &ResNet, case: &serde_json::Value, device: &Device) {
        let [_, _, _, c4] = r.forward(input(device));
        let want: Vec<f32> = case["layer4"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap() as f32)
            .collect();
        let shape: Vec<usize> = case["layer4_shape"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(c4.dims().to_vec(), shape);
        let got = c4.to_data().try_to_vec::<f32>().unwrap();
        let worst = got
            .iter()
            .zip(&want)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 1e-4, "layer4 differs from torchvision by {worst}");
    }

    /// A torchvision `.pth` (BasicBlock) loads with all 74 keys accounted for (fc and the BN counters
    /// ignored) and the trunk then reproduces torchvision's layer4 output.
    #[test]
    fn loads_torchvision_pth() {
        let device = Device::flex();
        let mut r = resnet(BlockKind::Basic, [1, 1, 1, 1], 4, &device);
        let report =
            load_torchvision_resnet(&mut r, Path::new(&format!("{DIR}/resnet-basic.pth"))).unwrap();
        assert_eq!(report.applied + report.ignored, 74);
        assert_layer4_matches(&r, &expected()["cases"]["resnet-basic"], &device);
    }

    /// The same for a `.safetensors` (Bottleneck, downsample in every stage, BN weight/bias -> gamma/beta).
    #[test]
    fn loads_torchvision_safetensors() {
        let device = Device::flex();
        let mut r = resnet(BlockKind::Bottleneck, [1, 2, 1, 1], 2, &device);
        let path = format!("{DIR}/resnet-bottleneck.safetensors");
        let report = load_torchvision_resnet(&mut r, Path::new(&path)).unwrap();
        assert_eq!(report.applied + report.ignored, 122);
        assert_layer4_matches(&r, &expected()["cases"]["resnet-bottleneck"], &device);
    }

    /// Loading into the wrong architecture lists the missing keys, and a wrong width lists shape errors.
    #[test]
    fn mismatches_list_the_keys() {
        let device = Device::flex();
        let path = format!("{DIR}/resnet-basic.pth");
        let mut bottleneck = resnet(BlockKind::Bottleneck, [1, 1, 1, 1], 4, &device);
        let e = load_torchvision_resnet(&mut bottleneck, Path::new(&path))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing key(s)") && e.contains("conv3"), "{e}");
        let mut wide = resnet(BlockKind::Basic, [1, 1, 1, 1], 8, &device);
        let e = load_torchvision_resnet(&mut wide, Path::new(&path)).unwrap_err();
        assert!(
            matches!(&e, WeightsError::Mismatch { errors, .. } if !errors.is_empty()),
            "{e}"
        );
        let mut extra = resnet(BlockKind::Basic, [1, 1, 1, 2], 4, &device);
        let e = load_torchvision_resnet(&mut extra, Path::new(&path))
            .unwrap_err()
            .to_string();
        assert!(e.contains("layer4.1"), "{e}");
        let e = load_torchvision_resnet(&mut extra, Path::new("weights.onnx")).unwrap_err();
        assert!(matches!(e, WeightsError::UnknownFormat { .. }));
    }
}
