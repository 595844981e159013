//! Darkness: RoboDepth's `low_light` (its `corruptions/create.py`), the "dark" corruption of the benchmark the
//! MonoMRN paper cites for robustness.
//!
//! 1. Gamma-2 stretch into `[0, c]`: `y = ((x - min)/(max - min))²·c`, with `min`/`max` over the whole image
//!    (MATLAB-style `imadjust(x, min, max, 0, c, gamma = 2)`).
//! 2. Poisson shot noise with `N` photons at full scale: `y = clip(Poisson(y·N)/N, 0, 1)`.
//! 3. Gaussian read noise: `y = clip(y + Normal(0, sigma), 0, 1)`, then `·255` truncated to 8 bits.
//!
//! RoboDepth multiplies its `shot_noise` and `gaussian_noise` tables by 10 and 0.1 (`10·[60, 25, 12, 5, 3]`,
//! `0.1·[.08, .12, .18, .26, .38]`); [`DARK_PHOTONS`] and [`DARK_GAUSSIAN_SIGMA`] hold the products. Its
//! intermediate `·255` then `/255` round trip is dropped: it changes values by ~1e-16 only.

use image::RgbImage;
use rand::Rng;
use rand_distr::{Distribution, Normal, Poisson};

use super::{Severity, quantize_truncate};

/// The stretch ceiling `c` per severity, RoboDepth `low_light`: `c = [0.60, 0.50, 0.40, 0.30, 0.20]`.
pub const DARK_CEILING: [f64; 5] = [0.60, 0.50, 0.40, 0.30, 0.20];

/// Photons at full scale per severity, RoboDepth `poisson_gaussian_noise`: `10·[60, 25, 12, 5, 3]`.
pub const DARK_PHOTONS: [f64; 5] = [600.0, 250.0, 120.0, 50.0, 30.0];

/// Read-noise standard deviation (fraction of full scale) per severity: `0.1·[.08, .12, .18, .26, .38]`.
pub const DARK_GAUSSIAN_SIGMA: [f64; 5] = [0.008, 0.012, 0.018, 0.026, 0.038];

/// Darkens `image` at `severity` with noise drawn from `rng`.
pub fn dark(image: &RgbImage, severity: Severity, rng: &mut impl Rng) -> RgbImage {
    let i = severity.index();
    let x: Vec<f64> = image
        .as_raw()
        .iter()
        .map(|&v| f64::from(v) / 255.0)
        .collect();
    let y = dark_stretch(&x, DARK_CEILING[i]);
    let y = poisson_gaussian_noise(&y, DARK_PHOTONS[i], DARK_GAUSSIAN_SIGMA[i], rng);
    let raw = y.iter().map(|&v| quantize_truncate(v * 255.0)).collect();
    RgbImage::from_raw(image.width(), image.height(), raw).expect("same dimensions as the input")
}

/// The gamma-2 stretch `((x - min)/(max - min))²·ceiling` over values in `[0, 1]`.
///
/// A constant image has `max = min`; RoboDepth then divides 0 by 0 (NaN, written out as 0), so we return zeros.
pub fn dark_stretch(x: &[f64], ceiling: f64) -> Vec<f64> {
    let min = x.iter().copied().fold(f64::INFINITY, f64::min);
    let max = x.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let range = max - min;
    if !range.is_finite() || range <= 0.0 {
        return vec![0.0; x.len()];
    }
    x.iter()
        .map(|&v| ((v - min) / range).powi(2) * ceiling)
        .collect()
}

/// Poisson-Gaussian sensor noise on values in `[0, 1]`: `clip(clip(Poisson(y·photons)/photons, 0, 1) +
/// Normal(0, sigma), 0, 1)`.
pub fn poisson_gaussian_noise(y: &[f64], photons: f64, sigma: f64, rng: &mut impl Rng) -> Vec<f64> {
    // sigma comes from the constant table (positive, finite); a zero sigma means no read noise.
    let read_noise = Normal::new(0.0, sigma).ok();
    y.iter()
        .map(|&v| {
            let lambda = v * photons;
            // rand_distr's Poisson needs lambda > 0; Poisson(0) is 0 with certainty.
            let counts = Poisson::new(lambda).map_or(0.0, |p| p.sample(rng));
            let shot = (counts / photons).clamp(0.0, 1.0);
            let read = read_noise.as_ref().map_or(0.0, |n| n.sample(rng));
            (shot + read).clamp(0.0, 1.0)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// x = [0.2, 0.4, 0.6] (min 0.2, max 0.6): normalised [0, 0.5, 1], squared [0, 0.25, 1], times c = 0.6 gives
    /// [0, 0.15, 0.6].
    #[test]
    fn stretch_hand_checked() {
        let y = dark_stretch(&[0.2, 0.4, 0.6], DARK_CEILING[0]);
        for (a, b) in y.iter().zip([0.0, 0.15, 0.6]) {
            assert!((a - b).abs() < 1e-12, "{y:?}");
        }
        assert_eq!(dark_stretch(&[0.3, 0.3], 0.5), vec![0.0, 0.0]);
    }

    /// On a flat value v the noise keeps the mean (Poisson and Normal are unbiased, and v is far from 0 and 1
    /// relative to the spread) and has variance v/N + sigma²: for v = 0.3, N = 600, sigma = 0.008 that is
    /// 0.0005 + 0.000064 = 0.000564; for N = 30, sigma = 0.038: 0.01 + 0.001444 = 0.011444.
    #[test]
    fn noise_statistics_match_the_constants() {
        let v = 0.3;
        for i in [0, 4] {
            let y = vec![v; 200_000];
            let mut rng = ChaCha8Rng::seed_from_u64(i as u64);
            let out = poisson_gaussian_noise(&y, DARK_PHOTONS[i], DARK_GAUSSIAN_SIGMA[i], &mut rng);
            let mean = out.iter().sum::<f64>() / out.len() as f64;
            let var = out.iter().map(|o| (o - mean).powi(2)).sum::<f64>() / out.len() as f64;
            let expected_var = v / DARK_PHOTONS[i] + DARK_GAUSSIAN_SIGMA[i].powi(2);
            assert!((mean - v).abs() < 1e-3, "severity {}: mean {mean}", i + 1);
            assert!(
                (var / expected_var - 1.0).abs() < 0.03,
                "severity {}: var {var} vs {expected_var}",
                i + 1
            );
        }
    }

    /// A full image: the output mean follows the stretch into `[0, c]` at every severity.
    #[test]
    fn darkens_to_the_ceiling() {
        let img = RgbImage::from_fn(64, 64, |x, y| {
            image::Rgb([(x * 4) as u8, (y * 4) as u8, 128])
        });
        let x: Vec<f64> = img.as_raw().iter().map(|&v| f64::from(v) / 255.0).collect();
        for level in 1..=5u8 {
            let s = Severity::new(level).unwrap();
            let out = dark(&img, s, &mut ChaCha8Rng::seed_from_u64(3));
            let stretched = dark_stretch(&x, DARK_CEILING[s.index()]);
            let expected = stretched.iter().sum::<f64>() / stretched.len() as f64 * 255.0;
            let mean =
                out.as_raw().iter().map(|&v| f64::from(v)).sum::<f64>() / out.as_raw().len() as f64;
            // Truncation lowers the mean by ~0.5 levels; clipping at 0 raises it a little for dark pixels.
            assert!(
                (mean - expected).abs() < 2.0,
                "severity {level}: mean {mean}, expected {expected}"
            );
        }
    }
}
