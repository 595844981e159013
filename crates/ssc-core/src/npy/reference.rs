//! Test-only access to the reference vectors in `fixtures/reference/*.json` (docs/data-formats.md §2).
//!
//! Arrays there are `{"shape": [...], "dtype": "...", "data": [flat, C order]}`; float32 data is printed with
//! 9 significant digits and must be parsed as f32 ([`f32s`]), not through f64.

use serde_json::Value;

/// Parses `fixtures/reference/<name>` (the repository copy).
pub fn load(name: &str) -> Value {
    let path = format!(
        "{}/../../fixtures/reference/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn data(array: &Value) -> &Vec<Value> {
    array["data"]
        .as_array()
        .expect("a reference array has a `data` list")
}

/// Labels of an array of any numeric dtype holding integers in 0..=255 (uint8, float32, float64, bool).
pub fn u8s(array: &Value) -> Vec<u8> {
    data(array)
        .iter()
        .map(|x| x.as_f64().expect("number") as u8)
        .collect()
}

/// An int64 array.
pub fn i64s(array: &Value) -> Vec<i64> {
    data(array)
        .iter()
        .map(|x| x.as_i64().expect("integer"))
        .collect()
}

/// A float64 array.
pub fn f64s(array: &Value) -> Vec<f64> {
    data(array)
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// A float32 array, parsed from the decimal text as f32.
pub fn f32s(array: &Value) -> Vec<f32> {
    data(array)
        .iter()
        .map(|x| x.to_string().parse::<f32>().expect("number"))
        .collect()
}

/// A list of non-negative integers (a shape, or a plain JSON list of counts).
pub fn usizes(list: &Value) -> Vec<usize> {
    list.as_array()
        .expect("a list")
        .iter()
        .map(|x| x.as_u64().expect("integer") as usize)
        .collect()
}

/// The 3-D shape of an array.
pub fn dims3(array: &Value) -> [usize; 3] {
    let s = usizes(&array["shape"]);
    [s[0], s[1], s[2]]
}

/// A list of strings.
pub fn strings(list: &Value) -> Vec<&str> {
    list.as_array()
        .expect("a list")
        .iter()
        .map(|x| x.as_str().expect("string"))
        .collect()
}
