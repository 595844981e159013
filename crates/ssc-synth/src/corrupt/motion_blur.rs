//! Motion blur: a one-sided Gaussian smear along a line, `imagecorruptions` 1.1.2 `motion_blur` and its
//! `_motion_blur` helper (the package's own, Wand-free implementation).
//!
//! For tap `i` in `0..2r+1` with weight `k_i = N(i; 0, sigma)` normalised to sum 1, the image is shifted by
//! `dy = -ceil(i sin(a) - 1/2)`, `dx = -ceil(i cos(a) - 1/2)` pixels with edge replication
//! (`out[y][x] = in[clamp(y - dy)][clamp(x - dx)]`) and the shifted copies are summed with weights `k_i`; taps
//! whose shift reaches the image border stop the sum, as in the package.

use image::RgbImage;
use rand::Rng;
use rayon::prelude::*;

use super::{Severity, quantize_truncate};

/// `(radius, sigma)` in pixels per severity, `imagecorruptions` `motion_blur`:
/// `c = [(10, 3), (15, 5), (15, 8), (15, 12), (20, 15)]`.
pub const MOTION_BLUR_PARAMS: [(usize, f64); 5] =
    [(10, 3.0), (15, 5.0), (15, 8.0), (15, 12.0), (20, 15.0)];

/// The random angle is drawn uniformly in `[-45, 45)` degrees (`np.random.uniform(-45, 45)`).
pub const MOTION_BLUR_MAX_ANGLE_DEG: f64 = 45.0;

/// Draws a blur angle uniformly in `[-45, 45)` degrees.
pub(crate) fn random_angle_deg(rng: &mut impl Rng) -> f64 {
    rng.random_range(-MOTION_BLUR_MAX_ANGLE_DEG..MOTION_BLUR_MAX_ANGLE_DEG)
}

/// The normalised one-sided Gaussian taps `k_i ∝ exp(-i²/(2 sigma²))`, `i = 0..width`
/// (`getMotionBlurKernel`; the package's `1/(sqrt(2 pi) sigma)` factor cancels in the normalisation but is kept
/// so the floating-point values are the same).
pub fn motion_blur_kernel(width: usize, sigma: f64) -> Vec<f64> {
    let norm = (2.0 * std::f64::consts::PI).sqrt() * sigma;
    let k: Vec<f64> = (0..width)
        .map(|i| {
            let x = i as f64;
            (-(x * x) / (2.0 * (sigma * sigma))).exp() / norm
        })
        .collect();
    let z: f64 = k.iter().sum();
    k.into_iter().map(|v| v / z).collect()
}

/// Blurs `image` along `angle_deg` (0 = towards +x, 90 = towards +y) at `severity`, rows in parallel.
pub fn motion_blur(image: &RgbImage, severity: Severity, angle_deg: f64) -> RgbImage {
    let (radius, sigma) = MOTION_BLUR_PARAMS[severity.index()];
    let width = radius * 2 + 1;
    let kernel = motion_blur_kernel(width, sigma);
    let (w, h) = (image.width() as i64, image.height() as i64);
    let angle = angle_deg.to_radians();
    // The package builds `point = width·(sin a, cos a)` and divides by its length again; keep those steps.
    let point = (width as f64 * angle.sin(), width as f64 * angle.cos());
    let hypot = point.0.hypot(point.1);
    let mut shifts = Vec::with_capacity(width);
    for (i, &k) in kernel.iter().enumerate() {
        let dy = -((i as f64 * point.0) / hypot - 0.5).ceil() as i64;
        let dx = -((i as f64 * point.1) / hypot - 0.5).ceil() as i64;
        if dy.abs() >= h || dx.abs() >= w {
            break;
        }
        shifts.push((dx, dy, k));
    }
    let src = image.as_raw();
    let row_len = (w * 3) as usize;
    let mut out = vec![0u8; src.len()];
    out.par_chunks_mut(row_len)
        .enumerate()
        .for_each(|(y, row)| {
            let mut acc = vec![0.0f64; row_len];
            for &(dx, dy, k) in &shifts {
                let sy = (y as i64 - dy).clamp(0, h - 1) as usize;
                let src_row = &src[sy * row_len..(sy + 1) * row_len];
                for x in 0..w {
                    let sx = (x - dx).clamp(0, w - 1) as usize;
                    for c in 0..3 {
                        acc[x as usize * 3 + c] += k * f64::from(src_row[sx * 3 + c]);
                    }
                }
            }
            for (o, a) in row.iter_mut().zip(&acc) {
                *o = quantize_truncate(*a);
            }
        });
    RgbImage::from_raw(image.width(), image.height(), out)
        .expect("the output buffer has the input's dimensions")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corrupt::test_support::{diff, load};

    #[test]
    fn kernel_is_normalised_and_decreasing() {
        let k = motion_blur_kernel(21, 3.0);
        assert!((k.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        assert!(k.windows(2).all(|w| w[0] > w[1]));
        // k_1/k_0 = exp(-1/18).
        assert!((k[1] / k[0] - (-1.0f64 / 18.0).exp()).abs() < 1e-12);
    }

    /// At angle 0 the taps shift by dx = -i, so a single bright column at x = 10 spreads to the *left*:
    /// out[x] = Σ_i k_i·in[x + i], i.e. out[10 - i] = 255·k_i for i ≤ 10, and nothing right of it.
    #[test]
    fn angle_zero_smears_a_line_one_sided() {
        let mut img = RgbImage::new(40, 40);
        for y in 0..40 {
            img.put_pixel(10, y, image::Rgb([255, 255, 255]));
        }
        let out = motion_blur(&img, Severity::new(1).unwrap(), 0.0);
        let k = motion_blur_kernel(21, 3.0);
        for i in 0..=10u32 {
            let expected = quantize_truncate(255.0 * k[i as usize]);
            assert_eq!(out.get_pixel(10 - i, 20).0[0], expected, "x = {}", 10 - i);
        }
        assert_eq!(out.get_pixel(11, 20).0[0], 0);
        // A flat image stays flat (up to truncation of Σk·v just below v).
        let flat = RgbImage::from_pixel(40, 40, image::Rgb([200, 100, 50]));
        let out = motion_blur(&flat, Severity::new(5).unwrap(), 30.0);
        let (mean, max) = diff(&out, &flat);
        assert!(max <= 1 && mean <= 1.0);
    }

    /// Compares with the package's `_motion_blur(x, radius, sigma, angle)` at fixed angles on the committed photo
    /// (`fixtures/corrupt/motion_blur_s{s}_a{angle}.png`, made by `fixtures/corrupt/gen.py`).
    /// Measured: 1 to 4 of the 57,600 values differ, by one grey level (summation order of the taps).
    #[test]
    fn matches_imagecorruptions_on_a_real_photo() {
        let photo = load("photo.png");
        for (level, angle) in [(1u8, 30i32), (3, -20), (5, 45)] {
            let expected = load(&format!("motion_blur_s{level}_a{angle}.png"));
            let ours = motion_blur(&photo, Severity::new(level).unwrap(), f64::from(angle));
            let (mean, max) = diff(&ours, &expected);
            eprintln!(
                "motion blur s{level} angle {angle} vs imagecorruptions: mean |diff| {mean:.5}, max {max}"
            );
            assert!(
                mean < 0.001 && max <= 1,
                "severity {level} angle {angle}: mean {mean}, max {max}"
            );
        }
    }
}
