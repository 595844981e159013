//! Binary little-endian PLY of a [`VoxelMesh`]: what MeshLab, Blender and Open3D open without plugins.
//!
//! Vertices carry `x y z` (float, metres), `nx ny nz` (float) and `red green blue` (uchar); faces are
//! triangles (`list uchar int vertex_indices`), the form every PLY reader supports.

use super::mesh::VoxelMesh;

/// Encodes `mesh` as binary little-endian PLY; `comment` lines (no newlines) go into the header.
pub fn encode_ply(mesh: &VoxelMesh, comments: &[&str]) -> Vec<u8> {
    let n_tris = mesh.indices.len() / 3;
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    for c in comments {
        header.push_str("comment ");
        header.push_str(&c.replace(['\n', '\r'], " "));
        header.push('\n');
    }
    header.push_str(&format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n\
         element face {n_tris}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.positions.len()
    ));
    let mut out = header.into_bytes();
    out.reserve(mesh.positions.len() * 27 + n_tris * 13);
    for ((p, n), c) in mesh
        .positions
        .iter()
        .zip(&mesh.normals)
        .zip(&mesh.colors_rgb)
    {
        for v in p.iter().chain(n) {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(c);
    }
    for tri in mesh.indices.chunks_exact(3) {
        out.push(3);
        for &i in tri {
            // PLY's `int` is signed 32-bit; face indices stay far below 2^31 for any grid that fits in memory.
            out.extend_from_slice(&(i as i32).to_le_bytes());
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::mesh::build_mesh;
    use ssc_core::grid::VoxelGrid;

    /// What a minimal PLY reader recovers from a file.
    #[derive(Debug)]
    pub struct ParsedPly {
        pub positions: Vec<[f32; 3]>,
        pub colors: Vec<[u8; 3]>,
        pub faces: Vec<Vec<i32>>,
    }

    /// A small independent PLY reader: parses the header generically (element counts, property types and
    /// order) and then the binary body, failing on any inconsistency or trailing bytes.
    pub fn parse_ply(bytes: &[u8]) -> ParsedPly {
        let end = b"end_header\n";
        let header_len = bytes
            .windows(end.len())
            .position(|w| w == end)
            .expect("end_header")
            + end.len();
        let header = std::str::from_utf8(&bytes[..header_len]).expect("ASCII header");
        let mut lines = header.lines();
        assert_eq!(lines.next(), Some("ply"));
        assert_eq!(lines.next(), Some("format binary_little_endian 1.0"));
        // (element name, count, [(property type, property name)])
        type Element = (String, usize, Vec<(String, String)>);
        let mut elements: Vec<Element> = Vec::new();
        for line in lines {
            let t: Vec<&str> = line.split_whitespace().collect();
            match t.as_slice() {
                ["comment", ..] | ["end_header"] => {}
                ["element", name, n] => {
                    elements.push((name.to_string(), n.parse().unwrap(), vec![]))
                }
                ["property", "list", count, item, name] => {
                    assert_eq!((*count, *item), ("uchar", "int"));
                    elements
                        .last_mut()
                        .unwrap()
                        .2
                        .push(("list".into(), name.to_string()));
                }
                ["property", ty, name] => elements
                    .last_mut()
                    .unwrap()
                    .2
                    .push((ty.to_string(), name.to_string())),
                other => panic!("unexpected header line {other:?}"),
            }
        }
        let mut pos = header_len;
        let mut take = |n: usize| {
            let s = &bytes[pos..pos + n];
            pos += n;
            s
        };
        let mut out = ParsedPly {
            positions: vec![],
            colors: vec![],
            faces: vec![],
        };
        for (name, count, props) in &elements {
            for _ in 0..*count {
                let (mut xyz, mut rgb, mut face) = ([0f32; 3], [0u8; 3], vec![]);
                for (ty, prop) in props {
                    match ty.as_str() {
                        "float" => {
                            let v = f32::from_le_bytes(take(4).try_into().unwrap());
                            if let Some(a) = ["x", "y", "z"].iter().position(|p| p == prop) {
                                xyz[a] = v;
                            }
                        }
                        "uchar" => {
                            let v = take(1)[0];
                            let a = ["red", "green", "blue"]
                                .iter()
                                .position(|p| p == prop)
                                .unwrap();
                            rgb[a] = v;
                        }
                        "list" => {
                            let n = take(1)[0] as usize;
                            face = (0..n)
                                .map(|_| i32::from_le_bytes(take(4).try_into().unwrap()))
                                .collect();
                        }
                        other => panic!("unexpected property type {other}"),
                    }
                }
                match name.as_str() {
                    "vertex" => {
                        out.positions.push(xyz);
                        out.colors.push(rgb);
                    }
                    "face" => out.faces.push(face),
                    other => panic!("unexpected element {other}"),
                }
            }
        }
        assert_eq!(pos, bytes.len(), "trailing bytes after the last element");
        out
    }

    /// One voxel of class 2 at origin (1, 2, 3), 0.5 m: 24 vertices within the cube, 12 triangles, colour of
    /// class 2, every index in range.
    #[test]
    fn one_voxel_round_trips_through_a_reader() {
        let grid = VoxelGrid::new([1, 1, 1], 0.5, [1.0, 2.0, 3.0]);
        let mesh = build_mesh(&grid, &[2], &[[0; 3], [1; 3], [200, 100, 50]], None);
        let ply = parse_ply(&encode_ply(&mesh, &["one voxel\nwith newline"]));
        assert_eq!((ply.positions.len(), ply.faces.len()), (24, 12));
        assert!(ply.colors.iter().all(|&c| c == [200, 100, 50]));
        assert!(
            ply.faces
                .iter()
                .all(|f| f.len() == 3 && f.iter().all(|&i| (0..24).contains(&i)))
        );
        for p in &ply.positions {
            assert!((0..3).all(|a| p[a] == [1.0, 2.0, 3.0][a] || p[a] == [1.5, 2.5, 3.5][a]));
        }
    }
}
