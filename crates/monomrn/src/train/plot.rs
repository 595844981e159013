//! `plot.png` of a run: the training loss per step (top) and the validation SC IoU and mIoU per epoch
//! (bottom; coarse dashed, final solid), drawn with the `image` crate so no font or system library is needed.
//!
//! Colours: loss grey (per step) and black (running mean); SC IoU blue, mIoU orange. Both panels share the
//! step axis; the metric panel spans [0, 1].

use std::path::Path;

use image::{Rgb, RgbImage};

/// Size of the PNG.
const WIDTH: u32 = 800;
/// Height of each panel.
const PANEL_HEIGHT: u32 = 300;
/// Margin around each panel.
const MARGIN: u32 = 30;

/// Validation scores at one step: `(step, coarse SC IoU, coarse mIoU, final SC IoU, final mIoU)`.
pub type ValPoint = (u64, f64, f64, f64, f64);

/// Draws the plot and writes it atomically to `path`.
///
/// # Errors
/// The encoder's or the file system's error.
pub fn write_plot(
    path: &Path,
    losses: &[(u64, f64)],
    val: &[ValPoint],
) -> Result<(), image::ImageError> {
    let mut img = RgbImage::from_pixel(WIDTH, 2 * PANEL_HEIGHT, Rgb([255, 255, 255]));
    let max_step = losses
        .iter()
        .map(|l| l.0)
        .chain(val.iter().map(|v| v.0))
        .max()
        .unwrap_or(1)
        .max(1);
    let x_of = |s: u64| MARGIN as f64 + (WIDTH - 2 * MARGIN) as f64 * s as f64 / max_step as f64;
    for panel in 0..2 {
        frame(&mut img, panel * PANEL_HEIGHT);
    }
    let finite: Vec<f64> = losses
        .iter()
        .map(|l| l.1)
        .filter(|v| v.is_finite())
        .collect();
    let max_loss = finite.iter().copied().fold(0.0f64, f64::max).max(1e-9);
    let y_loss = |v: f64| panel_y(0, v / max_loss);
    let raw: Vec<(f64, f64)> = losses.iter().map(|&(s, l)| (x_of(s), y_loss(l))).collect();
    polyline(&mut img, &raw, Rgb([180, 180, 180]), false);
    let window = (losses.len() / 20).max(1);
    let mean: Vec<(f64, f64)> = losses
        .windows(window)
        .map(|w| {
            (
                x_of(w[w.len() - 1].0),
                y_loss(w.iter().map(|l| l.1).sum::<f64>() / w.len() as f64),
            )
        })
        .collect();
    polyline(&mut img, &mean, Rgb([0, 0, 0]), false);
    let blue = Rgb([31, 119, 180]);
    let orange = Rgb([255, 127, 14]);
    for (pick, colour, dashed) in [
        (1usize, blue, true),
        (2, orange, true),
        (3, blue, false),
        (4, orange, false),
    ] {
        let pts: Vec<(f64, f64)> = val
            .iter()
            .map(|v| {
                let value = [v.1, v.2, v.3, v.4][pick - 1];
                (x_of(v.0), panel_y(1, value))
            })
            .collect();
        polyline(&mut img, &pts, colour, dashed);
        for &(x, y) in &pts {
            dot(&mut img, x, y, colour);
        }
    }
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )?;
    ssc_core::atomic::write_atomic(path, &bytes).map_err(image::ImageError::IoError)
}

/// Pixel row of `fraction` (0 bottom, 1 top) in `panel`.
fn panel_y(panel: u32, fraction: f64) -> f64 {
    let top = (panel * PANEL_HEIGHT + MARGIN) as f64;
    let h = (PANEL_HEIGHT - 2 * MARGIN) as f64;
    top + h * (1.0 - fraction.clamp(0.0, 1.0))
}

fn frame(img: &mut RgbImage, top: u32) {
    let grey = Rgb([120, 120, 120]);
    let (x0, x1) = (MARGIN, WIDTH - MARGIN);
    let (y0, y1) = (top + MARGIN, top + PANEL_HEIGHT - MARGIN);
    for x in x0..=x1 {
        img.put_pixel(x, y1, grey);
    }
    for y in y0..=y1 {
        img.put_pixel(x0, y, grey);
    }
    // Gridlines at quarters.
    for q in 1..4 {
        let y = y0 + (y1 - y0) * q / 4;
        for x in (x0..=x1).step_by(4) {
            img.put_pixel(x, y, Rgb([220, 220, 220]));
        }
    }
}

fn dot(img: &mut RgbImage, x: f64, y: f64, c: Rgb<u8>) {
    for dx in -2i64..=2 {
        for dy in -2i64..=2 {
            put(img, x as i64 + dx, y as i64 + dy, c);
        }
    }
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: Rgb<u8>) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, c);
    }
}

/// Straight segments between consecutive points (DDA), optionally dashed.
fn polyline(img: &mut RgbImage, pts: &[(f64, f64)], c: Rgb<u8>, dashed: bool) {
    let mut drawn = 0usize;
    for w in pts.windows(2) {
        let ((xa, ya), (xb, yb)) = (w[0], w[1]);
        let n = (xb - xa).abs().max((yb - ya).abs()).ceil().max(1.0) as usize;
        for i in 0..=n {
            drawn += 1;
            if dashed && (drawn / 6) % 2 == 1 {
                continue;
            }
            let t = i as f64 / n as f64;
            put(
                img,
                (xa + t * (xb - xa)) as i64,
                (ya + t * (yb - ya)) as i64,
                c,
            );
            put(
                img,
                (xa + t * (xb - xa)) as i64,
                (ya + t * (yb - ya)) as i64 + 1,
                c,
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png_with_curves() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plot.png");
        let losses: Vec<(u64, f64)> = (1..50).map(|s| (s, 3.0 / s as f64)).collect();
        write_plot(
            &path,
            &losses,
            &[(25, 0.2, 0.1, 0.3, 0.15), (49, 0.3, 0.15, 0.45, 0.25)],
        )
        .unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (WIDTH, 2 * PANEL_HEIGHT));
        let black = img.pixels().filter(|p| p.0 == [0, 0, 0]).count();
        let orange = img.pixels().filter(|p| p.0 == [255, 127, 14]).count();
        assert!(black > 100 && orange > 20, "{black} {orange}");
    }
}
