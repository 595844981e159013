//! Image augmentation and normalisation (MonoScene `NYUDataset` / `KittiDataset`, docs/data-formats.md §1a).

use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

/// torchvision `ColorJitter(brightness=0.4, contrast=0.4, saturation=0.4)` as MonoScene configures it: each
/// factor is drawn uniformly from `[1 - 0.4, 1 + 0.4]`.
pub const COLOR_JITTER_STRENGTH: f32 = 0.4;
/// ImageNet mean of the RGB channels (torchvision's `Normalize` constants used by MonoScene).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviation of the RGB channels.
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];
/// ITU-R 601-2 luma weights of PIL's `convert("L")` and torchvision's `rgb_to_grayscale`.
const LUMA: [f32; 3] = [0.299, 0.587, 0.114];

fn luma(p: &[f32]) -> f32 {
    LUMA[0] * p[0] + LUMA[1] * p[1] + LUMA[2] * p[2]
}

/// Colour jitter on interleaved RGB in `[0, 1]` (HWC): brightness, contrast and saturation in a random order
/// (torchvision draws a permutation of the enabled transforms), each a blend clamped to `[0, 1]`:
/// brightness `b·x`, contrast `c·x + (1 − c)·mean(gray)`, saturation `s·x + (1 − s)·gray(x)`.
///
/// MonoScene applies it to PIL `uint8` images; working in float skips PIL's intermediate rounding to 8 bits
/// (differences below 1/255).
pub fn color_jitter(rgb: &mut [f32], rng: &mut ChaCha8Rng) {
    let range = (1.0 - COLOR_JITTER_STRENGTH)..=(1.0 + COLOR_JITTER_STRENGTH);
    let mut order = [0usize, 1, 2];
    order.shuffle(rng);
    let factors = [
        rng.random_range(range.clone()),
        rng.random_range(range.clone()),
        rng.random_range(range),
    ];
    for op in order {
        let f = factors[op];
        match op {
            0 => rgb.iter_mut().for_each(|x| *x = (*x * f).clamp(0.0, 1.0)),
            1 => {
                let n = (rgb.len() / 3).max(1);
                let mean = rgb.chunks_exact(3).map(luma).sum::<f32>() / n as f32;
                rgb.iter_mut()
                    .for_each(|x| *x = (f * *x + (1.0 - f) * mean).clamp(0.0, 1.0));
            }
            _ => rgb.chunks_exact_mut(3).for_each(|p| {
                let g = luma(p);
                p.iter_mut()
                    .for_each(|x| *x = (f * *x + (1.0 - f) * g).clamp(0.0, 1.0));
            }),
        }
    }
}

/// Mirrors a row-major `width x height` image with `channels` interleaved values per pixel, left-right.
pub fn flip_horizontally<T: Copy>(pixels: &mut [T], width: usize, channels: usize) {
    for row in pixels.chunks_exact_mut(width * channels) {
        for u in 0..width / 2 {
            for c in 0..channels {
                row.swap(u * channels + c, (width - 1 - u) * channels + c);
            }
        }
    }
}

/// Interleaved RGB in `[0, 1]` (HWC) to planar (CHW), normalised `(x − mean) / std` per channel.
///
/// # Shapes
/// `rgb`: `[H * W * 3]` -> `[3 * H * W]`
pub fn normalize_chw(rgb: &[f32]) -> Vec<f32> {
    let n = rgb.len() / 3;
    let mut out = vec![0.0f32; rgb.len()];
    for (i, p) in rgb.chunks_exact(3).enumerate() {
        for c in 0..3 {
            out[c * n + i] = (p[c] - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn flip_mirrors_rows() {
        // 3x1 RGB: pixels a, b, c -> c, b, a.
        let mut px = [1, 2, 3, 4, 5, 6, 7, 8, 9];
        flip_horizontally(&mut px, 3, 3);
        assert_eq!(px, [7, 8, 9, 4, 5, 6, 1, 2, 3]);
        let mut gray = [1, 2, 3, 4];
        flip_horizontally(&mut gray, 2, 1);
        assert_eq!(gray, [2, 1, 4, 3]);
    }

    /// (0.485, 0.456, 0.406) normalises to 0 and (1, 1, 1) to ((1 − mean) / std) = (2.2489, 2.4286, 2.64).
    #[test]
    fn normalisation_uses_imagenet_constants() {
        let out = normalize_chw(&[0.485, 0.456, 0.406, 1.0, 1.0, 1.0]);
        assert!(out[0].abs() < 1e-6 && out[2].abs() < 1e-6 && out[4].abs() < 1e-6);
        assert!(
            (out[1] - 2.2489).abs() < 1e-3
                && (out[3] - 2.4286).abs() < 1e-3
                && (out[5] - 2.64).abs() < 1e-3
        );
    }

    /// A gray image stays gray under saturation, and every output stays in [0, 1]; the same stream gives the
    /// same result.
    #[test]
    fn jitter_is_bounded_and_deterministic() {
        let img: Vec<f32> = (0..300).map(|i| (i % 17) as f32 / 16.0).collect();
        let mut a = img.clone();
        let mut b = img.clone();
        color_jitter(&mut a, &mut ChaCha8Rng::seed_from_u64(3));
        color_jitter(&mut b, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(a, b);
        assert!(a.iter().all(|x| (0.0..=1.0).contains(x)));
        assert_ne!(a, img);
        let mut gray = vec![0.5f32; 30];
        color_jitter(&mut gray, &mut ChaCha8Rng::seed_from_u64(4));
        assert!(
            gray.chunks_exact(3)
                .all(|p| (p[0] - p[1]).abs() < 1e-6 && (p[1] - p[2]).abs() < 1e-6)
        );
    }
}
