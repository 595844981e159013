//! Test helpers: reading the reference vectors of `fixtures/reference/` (docs/data-formats.md §2).
//!
//! float32 arrays are printed with 9 significant digits; each number is re-parsed from its decimal text as
//! `f32` (never rounded through an `f64` computation) so the inputs are bit-exact.

use burn::prelude::*;
use serde_json::Value;

use super::SscTarget;

/// The reference files of MonoScene's losses (`CE_ssc_loss`, `sem_scal_loss`, `geo_scal_loss` on one batch):
/// NYU (12 classes) and KITTI (20 classes), two seeds each.
pub const LOSS_REFERENCES: [&str; 4] = [
    "loss_nyu12_seed0",
    "loss_nyu12_seed1",
    "loss_kitti20_seed0",
    "loss_kitti20_seed1",
];

/// One JSON node of a reference file (the file root, or one case of a multi-case file).
pub struct Reference {
    /// The node.
    pub node: Value,
    name: String,
}

impl Reference {
    /// Loads `fixtures/reference/<name>.json` from the repository copy.
    pub fn load(name: &str) -> Self {
        let path = format!(
            "{}/../../fixtures/reference/{name}.json",
            env!("CARGO_MANIFEST_DIR")
        );
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
        Self {
            node: serde_json::from_str(&text).unwrap(),
            name: name.to_string(),
        }
    }

    /// The `i`-th entry of the `cases` list.
    pub fn case(&self, i: usize) -> Self {
        Self {
            node: self.node["cases"][i].clone(),
            name: format!("{}[{i}]", self.name),
        }
    }

    /// The node at a `/`-separated JSON pointer.
    pub fn at(&self, pointer: &str) -> &Value {
        self.node
            .pointer(pointer)
            .unwrap_or_else(|| panic!("{}: no {pointer}", self.name))
    }

    /// An encoded array `{"shape", "dtype", "data"}` as f32 values (decimal text parsed as f32) and shape.
    pub fn f32_array(&self, pointer: &str) -> (Vec<f32>, Vec<usize>) {
        let node = self.at(pointer);
        let data = node["data"].as_array().unwrap();
        let values = data
            .iter()
            .map(|v| {
                v.to_string()
                    .parse::<f32>()
                    .unwrap_or_else(|e| panic!("{v}: {e}"))
            })
            .collect();
        (values, shape(node))
    }

    /// An encoded integer (or 0/1 bool) array as i64 values and shape.
    pub fn i64_array(&self, pointer: &str) -> (Vec<i64>, Vec<usize>) {
        let node = self.at(pointer);
        let data = node["data"].as_array().unwrap();
        let values = data
            .iter()
            .map(|v| v.as_i64().or_else(|| v.as_f64().map(|f| f as i64)).unwrap())
            .collect();
        (values, shape(node))
    }

    /// A float scalar at `pointer`.
    pub fn scalar(&self, pointer: &str) -> f64 {
        self.at(pointer)
            .as_f64()
            .unwrap_or_else(|| panic!("{}: {pointer} is no number", self.name))
    }

    /// `outputs/losses/<key>` of the loss files.
    pub fn loss(&self, key: &str) -> f64 {
        self.scalar(&format!("/outputs/losses/{key}"))
    }

    /// The class weights of the file, as the f32 torch used.
    pub fn class_weights(&self) -> Vec<f32> {
        self.f32_array("/inputs/class_weights").0
    }

    /// `inputs/logits` as a tensor and `inputs/target` as an [`SscTarget`].
    pub fn logits_and_target(&self, device: &Device) -> (Tensor<5>, SscTarget) {
        let (logits, shape) = self.f32_array("/inputs/logits");
        let dims: [usize; 5] = shape.try_into().unwrap();
        let logits = Tensor::<5>::from_data(TensorData::new(logits, dims), device);
        let (labels, tshape) = self.i64_array("/inputs/target");
        let labels: Vec<u8> = labels.into_iter().map(|l| l as u8).collect();
        let tdims: [usize; 4] = tshape.try_into().unwrap();
        let target = SscTarget::from_labels(&labels, tdims, dims[1]).unwrap();
        (logits, target)
    }
}

fn shape(node: &Value) -> Vec<usize> {
    node["shape"]
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_u64().unwrap() as usize)
        .collect()
}

/// Asserts `|actual - expected| <= rel * |expected|`.
pub fn assert_rel(actual: f32, expected: f64, rel: f64, what: &str) {
    let err = (actual as f64 - expected).abs();
    assert!(
        err <= rel * expected.abs(),
        "{what}: got {actual}, expected {expected} (relative error {:.3e})",
        err / expected.abs()
    );
}
