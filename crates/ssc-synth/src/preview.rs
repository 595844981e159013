//! Contact sheets: rendered images next to their depth maps, tiled into one PNG for a quick look at a dataset.

pub use image::RgbImage;
use image::{Rgb, imageops};

/// Stops of the depth colour map (near → far): a perceptually ordered ramp in the spirit of viridis.
const DEPTH_STOPS: [[f32; 3]; 5] = [
    [253.0, 231.0, 37.0],
    [94.0, 201.0, 98.0],
    [33.0, 145.0, 140.0],
    [59.0, 82.0, 139.0],
    [68.0, 1.0, 84.0],
];

/// Colours a depth map (row-major, 0 = missing, drawn black) with near = yellow and far = purple over
/// `[0, max_depth_m]`.
pub fn colorize_depth(width: u32, height: u32, depth_m: &[f32], max_depth_m: f32) -> RgbImage {
    RgbImage::from_fn(width, height, |u, v| {
        let d = depth_m[(v * width + u) as usize];
        if d <= 0.0 {
            return Rgb([0, 0, 0]);
        }
        let x = (d / max_depth_m).clamp(0.0, 1.0) * (DEPTH_STOPS.len() - 1) as f32;
        let i = (x.floor() as usize).min(DEPTH_STOPS.len() - 2);
        let t = x - i as f32;
        let (a, b) = (DEPTH_STOPS[i], DEPTH_STOPS[i + 1]);
        Rgb([0, 1, 2].map(|c| (a[c] + (b[c] - a[c]) * t).round() as u8))
    })
}

/// Tiles `pairs` of (image, depth picture) into a sheet `columns` pairs wide, each tile `tile_w` pixels wide
/// (height keeps the aspect ratio), with a 4-pixel white gutter.
pub fn contact_sheet(pairs: &[(RgbImage, RgbImage)], columns: usize, tile_w: u32) -> RgbImage {
    const GUTTER: u32 = 4;
    let Some((first, _)) = pairs.first() else {
        return RgbImage::new(1, 1);
    };
    let tile_h =
        ((first.height() as f32 * tile_w as f32 / first.width() as f32).round() as u32).max(1);
    let columns = columns.max(1);
    let rows = pairs.len().div_ceil(columns);
    let sheet_w = columns as u32 * 2 * (tile_w + GUTTER) + GUTTER;
    let sheet_h = rows as u32 * (tile_h + GUTTER) + GUTTER;
    let mut sheet = RgbImage::from_pixel(sheet_w, sheet_h, Rgb([255, 255, 255]));
    for (i, (rgb, depth)) in pairs.iter().enumerate() {
        let (r, c) = ((i / columns) as u32, (i % columns) as u32);
        for (k, img) in [rgb, depth].into_iter().enumerate() {
            let tile = imageops::resize(img, tile_w, tile_h, imageops::FilterType::Triangle);
            let x = GUTTER + (2 * c + k as u32) * (tile_w + GUTTER);
            let y = GUTTER + r * (tile_h + GUTTER);
            imageops::overlay(&mut sheet, &tile, x as i64, y as i64);
        }
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Missing depth is black, depth 0+ is the first stop, the maximum is the last stop.
    #[test]
    fn colormap_endpoints() {
        let img = colorize_depth(3, 1, &[0.0, 1e-6, 10.0], 10.0);
        assert_eq!(img.get_pixel(0, 0).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(1, 0).0, [253, 231, 37]);
        assert_eq!(img.get_pixel(2, 0).0, [68, 1, 84]);
    }

    /// Three pairs of 8×6 tiles at width 8 in two columns: 2·2·(8+4)+4 = 52 wide, 2·(6+4)+4 = 24 high.
    #[test]
    fn sheet_size() {
        let t = RgbImage::new(16, 12);
        let sheet = contact_sheet(
            &[
                (t.clone(), t.clone()),
                (t.clone(), t.clone()),
                (t.clone(), t),
            ],
            2,
            8,
        );
        assert_eq!((sheet.width(), sheet.height()), (52, 24));
    }
}
