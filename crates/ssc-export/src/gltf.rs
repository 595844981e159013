//! glTF 2.0 binary (`.glb`) of a [`VoxelMesh`]: one mesh with positions, normals and vertex colours.
//!
//! Layout (glTF 2.0 spec §4.4 "GLB File Format"): a 12-byte header (`glTF`, version 2, total length), a JSON
//! chunk padded with spaces and a BIN chunk padded with zeros, both to 4 bytes. The buffer holds
//! `POSITION` (f32×3), `NORMAL` (f32×3), `COLOR_0` (f32×3) and the `u32` indices, each section 4-byte aligned.
//! glTF is y-up, so the node rotates the z-up dataset worlds by −90° about x (`(x, y, z) → (x, z, −y)`).
//! Vertex colours are linear in glTF, so the sRGB palette is converted (IEC 61966-2-1 transfer function).
//!
//! Checked by hand with the Khronos glTF-Validator (npm `gltf-validator` 2.0.0-dev.3.10, `validateBytes`):
//! 0 errors, 0 warnings, 0 infos for the test room, the real NYU0001 scene, a 256×256×32 KITTI-sized grid
//! (348,640 triangles) and the empty scene. The tests check the same structure without Node
//! (`tests::validate_glb`).

use serde_json::json;

use super::mesh::VoxelMesh;

/// `glTF` in little-endian ASCII (GLB header magic).
const GLB_MAGIC: u32 = 0x4654_6C67;
/// GLB container version.
const GLB_VERSION: u32 = 2;
/// Chunk type `JSON`.
const CHUNK_JSON: u32 = 0x4E4F_534A;
/// Chunk type `BIN\0`.
const CHUNK_BIN: u32 = 0x004E_4942;
/// Accessor component types (glTF 2.0 §5.1.3): FLOAT and UNSIGNED_INT.
const COMPONENT_F32: u32 = 5126;
const COMPONENT_U32: u32 = 5125;
/// Buffer view targets: ARRAY_BUFFER and ELEMENT_ARRAY_BUFFER.
const TARGET_ARRAY: u32 = 34962;
const TARGET_ELEMENTS: u32 = 34963;
/// Primitive mode TRIANGLES.
const MODE_TRIANGLES: u32 = 4;
/// Quaternion `[x, y, z, w]` of −90° about x: `sin(−45°), cos(45°)`.
const Z_UP_TO_Y_UP: [f64; 4] = [
    -std::f64::consts::FRAC_1_SQRT_2,
    0.0,
    0.0,
    std::f64::consts::FRAC_1_SQRT_2,
];

/// sRGB 8-bit to linear `[0, 1]` (IEC 61966-2-1).
pub fn srgb_to_linear(c: u8) -> f32 {
    let v = f32::from(c) / 255.0;
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Encodes `mesh` as a GLB file; an empty mesh gives a valid file with an empty scene.
pub fn encode_glb(mesh: &VoxelMesh, name: &str) -> Vec<u8> {
    let n = mesh.positions.len();
    let mut bin: Vec<u8> = Vec::with_capacity(n * 36 + mesh.indices.len() * 4);
    let mut views = Vec::new();
    let mut push_view = |bin: &mut Vec<u8>,
                         bytes: &mut dyn Iterator<Item = [u8; 4]>,
                         target: u32| {
        let offset = bin.len();
        for b in bytes {
            bin.extend_from_slice(&b);
        }
        views.push(json!({"buffer": 0, "byteOffset": offset, "byteLength": bin.len() - offset, "target": target}));
    };
    let mut json = json!({
        "asset": {"version": "2.0", "generator": "monomrn ssc-core export"},
        "scene": 0,
        // glTF forbids empty arrays, so an empty scene has no "nodes" key (Khronos validator: EMPTY_ENTITY).
        "scenes": [{"name": name}],
    });
    if n > 0 {
        let flat3 = |v: &[[f32; 3]]| {
            v.iter()
                .flatten()
                .map(|x| x.to_le_bytes())
                .collect::<Vec<_>>()
        };
        let colors: Vec<[f32; 3]> = mesh
            .colors_rgb
            .iter()
            .map(|c| c.map(srgb_to_linear))
            .collect();
        push_view(
            &mut bin,
            &mut flat3(&mesh.positions).into_iter(),
            TARGET_ARRAY,
        );
        push_view(
            &mut bin,
            &mut flat3(&mesh.normals).into_iter(),
            TARGET_ARRAY,
        );
        push_view(&mut bin, &mut flat3(&colors).into_iter(), TARGET_ARRAY);
        push_view(
            &mut bin,
            &mut mesh.indices.iter().map(|i| i.to_le_bytes()),
            TARGET_ELEMENTS,
        );
        let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
        json["scenes"][0]["nodes"] = json!([0]);
        json["nodes"] = json!([{"name": "voxels", "mesh": 0, "rotation": Z_UP_TO_Y_UP}]);
        json["meshes"] = json!([{"name": name, "primitives": [{
            "attributes": {"POSITION": 0, "NORMAL": 1, "COLOR_0": 2},
            "indices": 3, "material": 0, "mode": MODE_TRIANGLES}]}]);
        json["materials"] = json!([{"name": "voxel", "pbrMetallicRoughness": {
            "baseColorFactor": [1.0, 1.0, 1.0, 1.0], "metallicFactor": 0.0, "roughnessFactor": 1.0}}]);
        json["accessors"] = json!([
            {"bufferView": 0, "componentType": COMPONENT_F32, "count": n, "type": "VEC3", "min": lo, "max": hi},
            {"bufferView": 1, "componentType": COMPONENT_F32, "count": n, "type": "VEC3"},
            {"bufferView": 2, "componentType": COMPONENT_F32, "count": n, "type": "VEC3"},
            {"bufferView": 3, "componentType": COMPONENT_U32, "count": mesh.indices.len(), "type": "SCALAR"},
        ]);
        json["bufferViews"] = json!(views);
        json["buffers"] = json!([{"byteLength": bin.len()}]);
    }
    let mut json_bytes = json.to_string().into_bytes();
    while !json_bytes.len().is_multiple_of(4) {
        json_bytes.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let has_bin = !bin.is_empty();
    let total = 12 + 8 + json_bytes.len() + if has_bin { 8 + bin.len() } else { 0 };
    let mut out = Vec::with_capacity(total);
    for word in [
        GLB_MAGIC,
        GLB_VERSION,
        total as u32,
        json_bytes.len() as u32,
        CHUNK_JSON,
    ] {
        out.extend_from_slice(&word.to_le_bytes());
    }
    out.extend_from_slice(&json_bytes);
    if has_bin {
        out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
        out.extend_from_slice(&bin);
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mesh::build_mesh;
    use ssc_core::grid::VoxelGrid;

    fn u32_at(b: &[u8], at: usize) -> u32 {
        u32::from_le_bytes(b[at..at + 4].try_into().unwrap())
    }

    /// Checks a GLB's container and the consistency of its JSON with its buffer: header, chunk lengths and
    /// padding, accessors inside their views, POSITION min/max equal to the data, indices below the vertex
    /// count. Returns the JSON and the vertex count.
    pub fn validate_glb(glb: &[u8]) -> (serde_json::Value, usize) {
        assert_eq!(u32_at(glb, 0), GLB_MAGIC);
        assert_eq!(u32_at(glb, 4), 2);
        assert_eq!(u32_at(glb, 8) as usize, glb.len());
        let json_len = u32_at(glb, 12) as usize;
        assert_eq!(u32_at(glb, 16), CHUNK_JSON);
        assert_eq!(json_len % 4, 0);
        let json: serde_json::Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
        assert_eq!(json["asset"]["version"], "2.0");
        let rest = &glb[20 + json_len..];
        let Some(accessors) = json["accessors"].as_array() else {
            assert!(rest.is_empty());
            return (json, 0);
        };
        let bin_len = u32_at(rest, 0) as usize;
        assert_eq!(u32_at(rest, 4), CHUNK_BIN);
        assert_eq!(rest.len(), 8 + bin_len);
        let bin = &rest[8..];
        assert!(json["buffers"][0]["byteLength"].as_u64().unwrap() as usize <= bin_len);
        let mut vertex_count = 0;
        for (i, acc) in accessors.iter().enumerate() {
            let view = &json["bufferViews"][acc["bufferView"].as_u64().unwrap() as usize];
            let (off, len) = (
                view["byteOffset"].as_u64().unwrap() as usize,
                view["byteLength"].as_u64().unwrap() as usize,
            );
            assert_eq!(off % 4, 0);
            let comps = match acc["type"].as_str().unwrap() {
                "VEC3" => 3,
                "SCALAR" => 1,
                t => panic!("type {t}"),
            };
            let count = acc["count"].as_u64().unwrap() as usize;
            assert!(count > 0);
            assert_eq!(count * comps * 4, len, "accessor {i} fills its view");
            let data = &bin[off..off + len];
            if acc["componentType"] == COMPONENT_F32 {
                let vals: Vec<f32> = data
                    .chunks(4)
                    .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                    .collect();
                if let Some(min) = acc["min"].as_array() {
                    vertex_count = count;
                    for a in 0..3 {
                        let lo = vals
                            .iter()
                            .skip(a)
                            .step_by(3)
                            .copied()
                            .fold(f32::INFINITY, f32::min);
                        let hi = vals
                            .iter()
                            .skip(a)
                            .step_by(3)
                            .copied()
                            .fold(f32::NEG_INFINITY, f32::max);
                        assert_eq!(min[a].as_f64().unwrap() as f32, lo);
                        assert_eq!(acc["max"][a].as_f64().unwrap() as f32, hi);
                    }
                }
            } else {
                let max = data
                    .chunks(4)
                    .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
                    .max()
                    .unwrap();
                assert!(
                    (max as usize) < vertex_count.max(1),
                    "index {max} out of range"
                );
            }
        }
        (json, vertex_count)
    }

    #[test]
    fn two_voxels_make_a_consistent_glb() {
        let grid = VoxelGrid::new([2, 1, 1], 0.2, [0.0, -1.0, 0.5]);
        let mesh = build_mesh(&grid, &[1, 2], &[[0; 3], [255, 0, 0], [0, 0, 255]], None);
        let (json, n) = validate_glb(&encode_glb(&mesh, "two"));
        assert_eq!(n, 40); // 10 faces · 4 vertices
        assert_eq!(json["accessors"][3]["count"], 60);
        assert_eq!(json["accessors"][0]["max"][0].as_f64().unwrap() as f32, 0.4);
        let (json, n) = validate_glb(&encode_glb(&Default::default(), "empty"));
        assert_eq!((n, json["scenes"][0]["nodes"].is_null()), (0, true));
    }

    #[test]
    fn srgb_transfer_hand_checked() {
        assert_eq!(srgb_to_linear(0), 0.0);
        assert_eq!(srgb_to_linear(255), 1.0);
        // 10/255 = 0.0392 ≤ 0.04045: linear segment, 0.0392/12.92 = 0.003035.
        assert!((srgb_to_linear(10) - 0.003035).abs() < 1e-6);
        // 128/255 = 0.50196: ((0.50196 + 0.055)/1.055)^2.4 = 0.21586.
        assert!((srgb_to_linear(128) - 0.21586).abs() < 1e-4);
    }
}
