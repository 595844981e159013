//! `viewer.html`: one self-contained page (inline JavaScript, no network) with a small hand-written WebGL
//! renderer: orbit camera, per-class toggles, the camera frustum, out-of-view dimming and a switch between
//! several label grids (coarse / final / ground truth).
//!
//! An indoor scene opens on the room, as `render.png`'s three-quarter view does: seen from above, a closed
//! room is a box whose ceiling and walls hide everything inside. So the `ceiling` class starts off, and the
//! voxels of the wall classes (`wall`, `window`) on each side of the room whose outward face the eye looks at
//! are cut away, recomputed as the orbit moves; the panel's "ceiling" and "cut away" switches bring them back,
//! and `#room=closed` in the address opens with both.
//!
//! Each grid is embedded as run-length pairs `(label: u8, run: LEB128 varint)` in storage C order, base64
//! encoded: SSC grids are mostly long runs of empty or ignore, so a 60×36×60 NYU grid takes a few kB instead
//! of 173 kB of raw base64. The page decodes, builds the exposed faces with the same rule as
//! [`super::mesh::build_mesh`] (out-of-view voxels dimmed with the exporter's own vox2pix FOV mask, embedded
//! the same way, and the same integer `//3*2`), and marks `<body data-rendered="N" data-cut="SIDES">` (N faces
//! drawn, the sides cut away) after each frame, which `scripts/check-viewer.sh` reads in headless Chromium.

use base64::Engine;
use serde_json::json;

use super::ExportCamera;
use ssc_core::grid::VoxelGrid;

/// The page template; `__MONOMRN_SCENE_JSON__` and `__MONOMRN_TITLE__` are replaced.
const TEMPLATE: &str = include_str!("viewer.html");

/// Run-length encodes `labels` as `(label, LEB128 run)` pairs.
pub fn rle_encode(labels: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < labels.len() {
        let label = labels[i];
        let run = labels[i..].iter().take_while(|&&l| l == label).count();
        out.push(label);
        let mut r = run as u64;
        loop {
            let byte = (r & 0x7f) as u8;
            r >>= 7;
            if r == 0 {
                out.push(byte);
                break;
            }
            out.push(byte | 0x80);
        }
        i += run;
    }
    out
}

/// Escapes text for an HTML text node.
fn escape_html(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// Builds the page for `grids` (name, labels in storage C order over `grid.dims`); `in_view` is the FOV mask
/// in the same order ([`super::SceneExport::in_view`]) and `camera` draws the frustum.
pub fn viewer_html(
    title: &str,
    grid: &VoxelGrid,
    class_names: &[&str],
    palette_rgb: &[[u8; 3]],
    grids: &[(&str, &[u8])],
    in_view: Option<&[bool]>,
    camera: Option<&ExportCamera>,
) -> String {
    let b64 = base64::engine::general_purpose::STANDARD;
    let classes: Vec<_> = class_names
        .iter()
        .zip(palette_rgb)
        .map(|(name, rgb)| json!({"name": name, "rgb": rgb}))
        .collect();
    let grids: Vec<_> = grids
        .iter()
        .map(|(name, labels)| json!({"name": name, "rle": b64.encode(rle_encode(labels))}))
        .collect();
    let camera = camera.map(|c| {
        json!({
            "fx": c.intrinsics.fx, "fy": c.intrinsics.fy, "cx": c.intrinsics.cx, "cy": c.intrinsics.cy,
            "width": c.image_size.width, "height": c.image_size.height,
            "cam_from_world": c.cam_from_world.iter().flatten().collect::<Vec<_>>(),
        })
    });
    let scene = json!({
        "title": title,
        "dims": grid.dims,
        "world_dims": grid.world_dims(),
        "world_axis_of_storage": grid.axes.world_axis_of_storage(),
        "voxel_size_m": grid.voxel_size_m,
        "origin_m": grid.origin_m,
        "classes": classes,
        "grids": grids,
        "camera": camera,
        "in_view_rle": in_view.map(|v| b64.encode(rle_encode(&v.iter().map(|&b| u8::from(b)).collect::<Vec<_>>()))),
    });
    // Inside <script>, "</" would end the element early; JSON allows "\u003c" for "<".
    let scene_json = scene.to_string().replace('<', "\\u003c");
    TEMPLATE
        .replace("__MONOMRN_TITLE__", &escape_html(title))
        .replace("__MONOMRN_SCENE_JSON__", &scene_json)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Decoder written independently of the encoder, as the page's JavaScript does it.
    fn rle_decode(bytes: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut it = bytes.iter();
        while let Some(&label) = it.next() {
            let (mut run, mut shift) = (0usize, 0);
            loop {
                let b = *it.next().expect("run length");
                run |= usize::from(b & 0x7f) << shift;
                shift += 7;
                if b & 0x80 == 0 {
                    break;
                }
            }
            out.extend(std::iter::repeat_n(label, run));
        }
        out
    }

    /// 300 zeros, one 5, two 255s: runs (0, 300), (5, 1), (255, 2); 300 = 0b10_0101100 → LEB128 0xAC 0x02.
    #[test]
    fn rle_hand_checked_and_round_trips() {
        let mut labels = vec![0u8; 300];
        labels.push(5);
        labels.extend([255, 255]);
        let enc = rle_encode(&labels);
        assert_eq!(enc, vec![0, 0xAC, 0x02, 5, 1, 255, 2]);
        assert_eq!(rle_decode(&enc), labels);
        let varied: Vec<u8> = (0..100_000u32).map(|i| ((i / 7) % 13) as u8).collect();
        assert_eq!(rle_decode(&rle_encode(&varied)), varied);
        assert!(rle_encode(&[]).is_empty());
    }

    #[test]
    fn page_is_self_contained_and_carries_the_data() {
        let grid = VoxelGrid::new([2, 2, 2], 0.5, [0.0; 3]);
        let labels = [0u8, 1, 1, 0, 255, 2, 0, 0];
        let html = viewer_html(
            "a <b> & c",
            &grid,
            &["empty", "one", "two</script>"],
            &[[0; 3], [1, 2, 3], [4, 5, 6]],
            &[("final", &labels), ("gt", &labels)],
            Some(&[true, false, true, true, false, false, false, true]),
            None,
        );
        assert!(html.contains("<title>a &lt;b&gt; &amp; c</title>"));
        assert!(
            !html.contains("two</script>"),
            "names must not close the script element"
        );
        assert!(!html.contains("__MONOMRN_"));
        for banned in ["http://", "https://", "<script src", "<link", "import "] {
            assert!(!html.contains(banned), "no network: found {banned:?}");
        }
        let start = html.find("id=\"scene-data\">").unwrap() + "id=\"scene-data\">".len();
        let end = start + html[start..].find("</script>").unwrap();
        let scene: serde_json::Value = serde_json::from_str(&html[start..end]).unwrap();
        assert_eq!(scene["classes"][2]["name"], "two</script>");
        let b64 = base64::engine::general_purpose::STANDARD;
        let rle = b64
            .decode(scene["grids"][1]["rle"].as_str().unwrap())
            .unwrap();
        assert_eq!(rle_decode(&rle), labels);
        assert_eq!(scene["camera"], serde_json::Value::Null);
        let mask = b64.decode(scene["in_view_rle"].as_str().unwrap()).unwrap();
        assert_eq!(rle_decode(&mask), vec![1, 0, 1, 1, 0, 0, 0, 1]);
    }
}
