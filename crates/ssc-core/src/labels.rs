//! Label sets: NYUv2 12 classes and SemanticKITTI 20 classes, palettes, class weights, remaps.
//!
//! A [`LabelSet`] bundles what every consumer of a dataset's labels needs: the class names (index = label id),
//! an RGB palette for visualisation, and the cross-entropy class weights used in training. Label 255
//! ([`IGNORE_LABEL`]) marks voxels that are excluded from losses and metrics in both datasets.
//!
//! Raw-label remaps live here too:
//! * NYU: [`NYU_37_TO_12`] / [`map_nyu_37_to_12`] turn SSCNet's 36 raw classes (plus 0 = empty) into the 12 SSC
//!   classes (docs/data-formats.md §1a, MonoScene `seg_class_map`). Note that 36 (dont_care) becomes objs (11).
//! * SemanticKITTI: [`kitti_learning_map`], [`kitti_learning_map_inv`] and [`kitti_remap_lut`]
//!   (semantic-kitti-api `get_remap_lut`, docs/data-formats.md §1b): raw 0 becomes empty (0); raw 1, 52, 99 and every raw id
//!   that is not listed become 255.
//!
//! ```
//! use ssc_core::labels::{LabelSet, IGNORE_LABEL, kitti_remap_lut};
//! let nyu = LabelSet::nyu();
//! assert_eq!(nyu.num_classes(), 12);
//! assert_eq!(nyu.class_names[11], "objs");
//! let lut = kitti_remap_lut();
//! assert_eq!(lut[10], 1); // raw car -> car
//! assert_eq!(lut[52], IGNORE_LABEL); // other-structure -> ignore
//! ```

/// The label of voxels that count in neither losses nor metrics (outside the room, unobserved, unlabelled).
pub const IGNORE_LABEL: u8 = 255;

/// A dataset's label set: label id `i` has name `class_names[i]`, colour `palette_rgb[i]` and weight
/// `class_weights[i]`.
///
/// Invariant: the three vectors have the same length, [`LabelSet::num_classes`]; class 0 is always "empty".
#[derive(Debug, Clone, PartialEq)]
pub struct LabelSet {
    /// Short identifier of the dataset (`"nyu"` or `"semantic_kitti"`).
    pub dataset: &'static str,
    /// Class names, index = label id; class 0 is "empty".
    pub class_names: Vec<&'static str>,
    /// RGB colour per class (MonoScene's visualisation palette). Class 0 is never drawn.
    pub palette_rgb: Vec<[u8; 3]>,
    /// Colour of ignored (255) voxels where a renderer chooses to show them (NYU's grey, docs/data-formats.md §1g).
    pub ignore_rgb: [u8; 3],
    /// Cross-entropy class weights, as float32 like MonoScene's training tensors.
    pub class_weights: Vec<f32>,
}

impl LabelSet {
    /// NYUv2, 12 classes (docs/data-formats.md §1g). Weights `[0.05, 1 × 11]` (MonoScene `NYU` config; AICNet uses the same).
    pub fn nyu() -> Self {
        Self {
            dataset: "nyu",
            class_names: NYU_CLASS_NAMES.to_vec(),
            palette_rgb: NYU_PALETTE_RGB.to_vec(),
            ignore_rgb: NYU_IGNORE_RGB,
            class_weights: NYU_CLASS_WEIGHTS.to_vec(),
        }
    }

    /// SemanticKITTI, 20 classes (docs/data-formats.md §1b/§1g). Weights `1 / ln(f + 0.001)` of [`KITTI_CLASS_FREQUENCIES`],
    /// computed in float64 and then rounded to float32, as MonoScene does (`torch.from_numpy(...).float()`).
    pub fn semantic_kitti() -> Self {
        Self {
            dataset: "semantic_kitti",
            class_names: KITTI_CLASS_NAMES.to_vec(),
            palette_rgb: KITTI_PALETTE_RGB.to_vec(),
            ignore_rgb: NYU_IGNORE_RGB,
            class_weights: kitti_class_weights_f64()
                .iter()
                .map(|&w| w as f32)
                .collect(),
        }
    }

    /// Number of classes C (labels `0..C`; 255 is ignore).
    pub fn num_classes(&self) -> usize {
        self.class_names.len()
    }
}

/// NYUv2 SSC class names (docs/data-formats.md §1g).
pub const NYU_CLASS_NAMES: [&str; 12] = [
    "empty", "ceiling", "floor", "wall", "window", "chair", "bed", "sofa", "table", "tvs", "furn",
    "objs",
];

/// NYUv2 palette (MonoScene vis / SSCNet palette, docs/data-formats.md §1g). Floor is 43,160,43; AICNet's 43,160,4 is a typo.
pub const NYU_PALETTE_RGB: [[u8; 3]; 12] = [
    [22, 191, 206],
    [214, 38, 40],
    [43, 160, 43],
    [158, 216, 229],
    [114, 158, 206],
    [204, 204, 91],
    [255, 186, 119],
    [147, 102, 188],
    [30, 119, 181],
    [188, 188, 33],
    [255, 127, 12],
    [196, 175, 214],
];

/// Grey for ignored voxels (the 13th entry of MonoScene's NYU vis LUT).
pub const NYU_IGNORE_RGB: [u8; 3] = [153, 153, 153];

/// NYU CE weights: empty 0.05, every other class 1 (MonoScene `NYU` config).
pub const NYU_CLASS_WEIGHTS: [f32; 12] =
    [0.05, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0];

/// SSCNet's raw NYU class names for ids 1..=36 (`ClassMapping.mat`, `p5d36class`); id 0 is empty.
pub const NYU_RAW_CLASS_NAMES: [&str; 37] = [
    "empty",
    "ceiling",
    "floor",
    "wall",
    "window",
    "door",
    "chair",
    "bed",
    "sofa",
    "table",
    "side_table",
    "bookshelf",
    "kitchen_cabinet",
    "closets_wardrobes_cabinets",
    "lamp",
    "car",
    "computer",
    "desk",
    "music",
    "gym",
    "household_appliance",
    "kitchen_appliance",
    "pillow",
    "pets",
    "plants",
    "pool",
    "recreation",
    "night_stand",
    "bathtub",
    "shower",
    "table_and_chair",
    "toilet",
    "trash_can",
    "tvs",
    "sink",
    "mirror",
    "dont_care",
];

/// MonoScene's `seg_class_map`: raw NYU id (0..=36) → 12-class id. 255 is not in the table (it stays 255).
pub const NYU_37_TO_12: [u8; 37] = [
    0, 1, 2, 3, 4, 11, 5, 6, 7, 8, 8, 10, 10, 10, 11, 11, 9, 8, 11, 11, 11, 11, 11, 11, 11, 11, 11,
    10, 10, 11, 8, 10, 11, 9, 11, 11, 11,
];

/// Maps one raw NYU label (0..=36 or 255) to the 12-class set; `None` for any other value (MonoScene would
/// index out of range there).
pub fn map_nyu_37_to_12(raw: u8) -> Option<u8> {
    if raw == IGNORE_LABEL {
        Some(IGNORE_LABEL)
    } else {
        NYU_37_TO_12.get(usize::from(raw)).copied()
    }
}

/// SemanticKITTI SSC class names (docs/data-formats.md §1b).
pub const KITTI_CLASS_NAMES: [&str; 20] = [
    "empty",
    "car",
    "bicycle",
    "motorcycle",
    "truck",
    "other-vehicle",
    "person",
    "bicyclist",
    "motorcyclist",
    "road",
    "parking",
    "sidewalk",
    "other-ground",
    "building",
    "fence",
    "vegetation",
    "trunk",
    "terrain",
    "pole",
    "traffic-sign",
];

/// SemanticKITTI palette (MonoScene vis, RGB, docs/data-formats.md §1g). MonoScene never draws class 0; white stands in.
pub const KITTI_PALETTE_RGB: [[u8; 3]; 20] = [
    [255, 255, 255],
    [100, 150, 245],
    [100, 230, 245],
    [30, 60, 150],
    [80, 30, 180],
    [100, 80, 250],
    [255, 30, 30],
    [255, 40, 200],
    [150, 30, 90],
    [255, 0, 255],
    [255, 150, 255],
    [75, 0, 75],
    [175, 0, 75],
    [255, 200, 0],
    [255, 120, 50],
    [0, 175, 0],
    [135, 60, 0],
    [150, 240, 80],
    [255, 240, 150],
    [255, 0, 0],
];

/// SemanticKITTI voxel frequencies per class (MonoScene `semantic_kitti/params.py`), the source of the weights.
pub const KITTI_CLASS_FREQUENCIES: [f64; 20] = [
    5.41773033e9,
    1.57835390e7,
    1.25136e5,
    1.18809e5,
    6.46799e5,
    8.21951e5,
    2.62978e5,
    2.83696e5,
    2.04750e5,
    6.16887030e7,
    4.502961e6,
    4.48836500e7,
    2.269923e6,
    5.68402180e7,
    1.57196520e7,
    1.58442623e8,
    2.061623e6,
    3.69705220e7,
    1.151988e6,
    3.34146e5,
];

/// Offset inside the log of MonoScene's KITTI weights, `1 / ln(f + 0.001)`.
const KITTI_WEIGHT_LOG_OFFSET: f64 = 0.001;

/// KITTI CE weights in float64: `1 / ln(f_c + 0.001)` (natural log) of [`KITTI_CLASS_FREQUENCIES`].
pub fn kitti_class_weights_f64() -> [f64; 20] {
    KITTI_CLASS_FREQUENCIES.map(|f| 1.0 / (f + KITTI_WEIGHT_LOG_OFFSET).ln())
}

/// semantic-kitti.yaml `learning_map` entries that are not 0: `(raw id, class id)`. Raw ids absent here
/// (0, 1, 52, 99 and every unlisted id) map to 0 in the yaml, which [`kitti_remap_lut`] turns into 255
/// except raw 0.
pub const KITTI_LEARNING_MAP: [(u16, u8); 30] = [
    (10, 1),
    (11, 2),
    (13, 5),
    (15, 3),
    (16, 5),
    (18, 4),
    (20, 5),
    (30, 6),
    (31, 7),
    (32, 8),
    (40, 9),
    (44, 10),
    (48, 11),
    (49, 12),
    (50, 13),
    (51, 14),
    (60, 9),
    (70, 15),
    (71, 16),
    (72, 17),
    (80, 18),
    (81, 19),
    (252, 1),
    (253, 7),
    (254, 6),
    (255, 8),
    (256, 5),
    (257, 5),
    (258, 4),
    (259, 5),
];

/// semantic-kitti.yaml `learning_map_inv`: class id (index) → raw id, used to submit predictions as raw `.label`.
pub const KITTI_LEARNING_MAP_INV: [u16; 20] = [
    0, 10, 11, 15, 18, 20, 30, 31, 32, 40, 44, 48, 49, 50, 51, 70, 71, 72, 80, 81,
];

/// Largest raw id in the yaml's `learning_map` (259).
pub const KITTI_MAX_RAW_ID: u16 = 259;

/// The remap LUT has `max_key + 100` entries, as semantic-kitti-api's `get_remap_lut` allocates.
pub const KITTI_REMAP_LUT_LEN: usize = KITTI_MAX_RAW_ID as usize + 100;

/// The yaml's `learning_map` for one raw id (0 for raw ids the yaml maps to 0 or does not list).
pub fn kitti_learning_map(raw: u16) -> u8 {
    KITTI_LEARNING_MAP
        .iter()
        .find(|&&(k, _)| k == raw)
        .map_or(0, |&(_, v)| v)
}

/// The yaml's `learning_map_inv` for one class id; `None` outside `0..20`.
pub fn kitti_learning_map_inv(class: u8) -> Option<u16> {
    KITTI_LEARNING_MAP_INV.get(usize::from(class)).copied()
}

/// `get_remap_lut` (docs/data-formats.md §1b): size 359; `lut[k] = learning_map[k]`, then every 0 becomes 255, then
/// `lut[0] = 0`. Raw ids beyond the LUT are ignored labels too: use [`kitti_remap`] for a checked lookup.
pub fn kitti_remap_lut() -> Vec<u8> {
    let mut lut: Vec<u8> = (0..KITTI_REMAP_LUT_LEN)
        .map(|raw| match kitti_learning_map(raw as u16) {
            0 => IGNORE_LABEL,
            class => class,
        })
        .collect();
    lut[0] = 0;
    lut
}

/// Remaps raw ids to class ids with `lut` (from [`kitti_remap_lut`]); ids past the LUT's end become 255
/// (numpy would raise an `IndexError` there; no real `.label` holds such ids).
pub fn kitti_remap(raw: &[u16], lut: &[u8]) -> Vec<u8> {
    raw.iter().map(|&r| kitti_remap_id(lut, r)).collect()
}

/// One raw id through `lut`, as [`kitti_remap`] does for a slice.
#[inline]
pub fn kitti_remap_id(lut: &[u8], raw: u16) -> u8 {
    lut.get(usize::from(raw)).copied().unwrap_or(IGNORE_LABEL)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::reference::{f32s, f64s, i64s, load, strings, usizes};

    /// Names, weights, frequencies and the 37→12 map all equal `class_tables.json`.
    #[test]
    fn class_tables_match_reference() {
        let r = load("class_tables.json");
        let nyu = LabelSet::nyu();
        assert_eq!(nyu.class_names, strings(&r["nyu_class_names"]));
        assert_eq!(nyu.class_weights, f32s(&r["nyu_class_weights"]));
        let map: Vec<u8> = usizes(&r["nyu_seg_class_map_37_to_12"])
            .iter()
            .map(|&v| v as u8)
            .collect();
        assert_eq!(NYU_37_TO_12.to_vec(), map);

        let kitti = LabelSet::semantic_kitti();
        assert_eq!(kitti.class_names, strings(&r["kitti_class_names"]));
        assert_eq!(
            KITTI_CLASS_FREQUENCIES.to_vec(),
            f64s(&r["kitti_class_frequencies"])
        );
        let w64 = f64s(&r["kitti_class_weights_1_over_ln_f_plus_0p001_float64"]);
        for (a, b) in kitti_class_weights_f64().iter().zip(&w64) {
            assert!((a - b).abs() <= 1e-16, "{a} vs {b}");
        }
        assert_eq!(kitti.class_weights, f32s(&r["kitti_class_weights_float32"]));
        assert_eq!(kitti.palette_rgb.len(), 20);
        assert_eq!(nyu.palette_rgb.len(), 12);
    }

    /// The LUT equals `kitti_io_vox2pix.json`'s `remap_lut` entry for entry, and its examples.
    #[test]
    fn remap_lut_matches_reference() {
        let r = load("kitti_io_vox2pix.json");
        let expected: Vec<u8> = i64s(&r["remap_lut"]).iter().map(|&v| v as u8).collect();
        let lut = kitti_remap_lut();
        assert_eq!(lut, expected);
        for (raw, class) in r["remap_examples"].as_object().unwrap() {
            let raw: u16 = raw.parse().unwrap();
            assert_eq!(
                i64::from(lut[usize::from(raw)]),
                class.as_i64().unwrap(),
                "raw {raw}"
            );
        }
        assert_eq!(kitti_remap(&[0, 1, 10, 400], &lut), vec![0, 255, 1, 255]);
    }

    /// Every class maps back to a raw id that maps forward to the same class.
    #[test]
    fn learning_map_inv_round_trips() {
        let lut = kitti_remap_lut();
        for class in 1..20u8 {
            let raw = kitti_learning_map_inv(class).unwrap();
            assert_eq!(lut[usize::from(raw)], class);
        }
        assert_eq!(kitti_learning_map_inv(20), None);
    }

    /// 255 stays ignore, dont_care (36) goes to objs (11), door (5) to objs, 37 is rejected.
    #[test]
    fn nyu_map_edge_cases() {
        assert_eq!(map_nyu_37_to_12(255), Some(255));
        assert_eq!(map_nyu_37_to_12(36), Some(11));
        assert_eq!(map_nyu_37_to_12(5), Some(11));
        assert_eq!(map_nyu_37_to_12(37), None);
        assert_eq!(NYU_RAW_CLASS_NAMES[36], "dont_care");
    }
}
