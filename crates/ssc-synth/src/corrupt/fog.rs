//! Fog: a plasma-fractal haze, `imagecorruptions` 1.1.2 `fog` and `plasma_fractal` (ImageNet-C).
//!
//! `out = clip((x + a·F)·m/(m + a), 0, 1)·255` with `x` the image in `[0, 1]`, `m = max(x)` over all channels,
//! `F` a diamond-square height map in `[0, 1]` (the same map for all three channels) and `(a, d)` the severity's
//! haze strength and the fractal's roughness decay.

use image::RgbImage;
use rand::Rng;

use super::{Severity, quantize_truncate};

/// `(a, wibble_decay)` per severity, `imagecorruptions` `fog`:
/// `c = [(1.5, 2), (2., 2), (2.5, 1.7), (2.5, 1.5), (3., 1.4)]`.
pub const FOG_PARAMS: [(f64, f64); 5] =
    [(1.5, 2.0), (2.0, 2.0), (2.5, 1.7), (2.5, 1.5), (3.0, 1.4)];

/// Initial random amplitude of the diamond-square steps (`wibble = 100` in `plasma_fractal`).
const PLASMA_INITIAL_WIBBLE: f64 = 100.0;

/// Fogs `image` at `severity` with a fresh plasma fractal drawn from `rng`.
pub fn fog(image: &RgbImage, severity: Severity, rng: &mut impl Rng) -> RgbImage {
    let (a, decay) = FOG_PARAMS[severity.index()];
    // `next_power_of_2(max(H, W, 3))`: the package takes the max over the whole shape, channels included.
    let side = image.width().max(image.height()).max(3) as usize;
    let map = plasma_fractal(side.next_power_of_two(), decay, rng);
    fog_with_map(image, &map, side.next_power_of_two(), a)
}

/// The fog formula for a given height map `map` (`map_size`², row-major, values in `[0, 1]`, at least as large
/// as the image), cropped to the image's top-left corner as the package does.
///
/// # Panics
/// If `map` is smaller than the image or not `map_size`² long.
pub fn fog_with_map(image: &RgbImage, map: &[f64], map_size: usize, a: f64) -> RgbImage {
    let (w, h) = (image.width() as usize, image.height() as usize);
    assert!(
        map.len() == map_size * map_size && w <= map_size && h <= map_size,
        "map too small for image"
    );
    let max_val = image
        .as_raw()
        .iter()
        .copied()
        .max()
        .map_or(0.0, |v| f64::from(v) / 255.0);
    let mut out = image.clone();
    for (x, y, px) in out.enumerate_pixels_mut() {
        let f = a * map[y as usize * map_size + x as usize];
        px.0 = px.0.map(|v| {
            let fogged = f64::from(v) / 255.0 + f;
            quantize_truncate((fogged * max_val / (max_val + a)).clamp(0.0, 1.0) * 255.0)
        });
    }
    out
}

/// A `map_size`² diamond-square height map normalised to `[0, 1]` (min 0, max 1), `plasma_fractal` step for
/// step: corners start at 0, each square centre is the mean of its 4 corners, each diamond point the mean of its
/// 4 neighbours (wrapping around, as `np.roll` does), each plus `wibble·U(-wibble, wibble)`, and `wibble` is
/// divided by `wibble_decay` per level. (The amplitude `wibble²` looks like a slip in the original; it is kept
/// because the normalisation makes only the ratio between levels matter.)
///
/// # Panics
/// If `map_size` is not a power of two.
pub fn plasma_fractal(map_size: usize, wibble_decay: f64, rng: &mut impl Rng) -> Vec<f64> {
    assert!(
        map_size.is_power_of_two(),
        "map_size must be a power of two"
    );
    let n = map_size;
    let mut m = vec![0.0f64; n * n];
    let mut step = n;
    let mut wibble = PLASMA_INITIAL_WIBBLE;
    let at = |r: usize, c: usize| r * n + c;
    while step >= 2 {
        let half = step / 2;
        let cells = n / step;
        let noise = |rng: &mut dyn rand::RngCore| wibble * rng.random_range(-wibble..wibble);
        // Squares: centre (half + i·step, half + j·step) = mean of the 4 corners + noise.
        let mut centres = vec![0.0; cells * cells];
        for i in 0..cells {
            for j in 0..cells {
                let (i1, j1) = ((i + 1) % cells, (j + 1) % cells);
                let sum = m[at(i * step, j * step)]
                    + m[at(i1 * step, j * step)]
                    + m[at(i * step, j1 * step)]
                    + m[at(i1 * step, j1 * step)];
                centres[i * cells + j] = sum / 4.0 + noise(rng);
            }
        }
        for i in 0..cells {
            for j in 0..cells {
                m[at(half + i * step, half + j * step)] = centres[i * cells + j];
            }
        }
        // Diamonds on the corner rows, between corners: left/right corners and the centres above/below.
        let dr = |m: &[f64], i: usize, j: usize| m[at(half + i * step, half + j * step)];
        let ul = |m: &[f64], i: usize, j: usize| m[at(i * step, j * step)];
        let mut row_pts = vec![0.0; cells * cells];
        let mut col_pts = vec![0.0; cells * cells];
        for i in 0..cells {
            for j in 0..cells {
                let (im, jp) = ((i + cells - 1) % cells, (j + 1) % cells);
                let sum = dr(&m, i, j) + dr(&m, im, j) + ul(&m, i, j) + ul(&m, i, jp);
                row_pts[i * cells + j] = sum / 4.0 + noise(rng);
            }
        }
        for i in 0..cells {
            for j in 0..cells {
                let (ip, jm) = ((i + 1) % cells, (j + cells - 1) % cells);
                let sum = dr(&m, i, j) + dr(&m, i, jm) + ul(&m, i, j) + ul(&m, ip, j);
                col_pts[i * cells + j] = sum / 4.0 + noise(rng);
            }
        }
        for i in 0..cells {
            for j in 0..cells {
                m[at(i * step, half + j * step)] = row_pts[i * cells + j];
                m[at(half + i * step, j * step)] = col_pts[i * cells + j];
            }
        }
        step /= 2;
        wibble /= wibble_decay;
    }
    let min = m.iter().copied().fold(f64::INFINITY, f64::min);
    for v in &mut m {
        *v -= min;
    }
    let max = m.iter().copied().fold(0.0, f64::max);
    if max > 0.0 {
        for v in &mut m {
            *v /= max;
        }
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// With a flat map F = 0.5 and a = 1.5 (severity 1), a pixel of 102 (x = 0.4) in an image whose max is
    /// 204 (m = 0.8) becomes (0.4 + 0.75)·0.8/2.3 = 0.4 exactly in reals: 0.4·255 = 102, truncated to 101 or 102.
    /// The max pixel: (0.8 + 0.75)·0.8/2.3 = 0.539130… → 137.478 → 137.
    #[test]
    fn formula_hand_checked() {
        let mut img = RgbImage::from_pixel(4, 4, image::Rgb([102, 102, 102]));
        img.put_pixel(0, 0, image::Rgb([204, 204, 204]));
        let map = vec![0.5; 16];
        let out = fog_with_map(&img, &map, 4, FOG_PARAMS[0].0);
        assert_eq!(out.get_pixel(0, 0).0, [137; 3]);
        let v = out.get_pixel(1, 1).0[0];
        assert!(v == 101 || v == 102, "{v}");
        // A black image stays black (m = 0).
        let black = RgbImage::new(4, 4);
        assert!(
            fog_with_map(&black, &map, 4, 3.0)
                .as_raw()
                .iter()
                .all(|&v| v == 0)
        );
    }

    #[test]
    fn plasma_is_normalised_and_smooth() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let n = 64;
        let map = plasma_fractal(n, 2.0, &mut rng);
        let min = map.iter().copied().fold(f64::INFINITY, f64::min);
        let max = map.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!((min, max), (0.0, 1.0));
        // Neighbouring values differ far less than independent uniform values would (mean |a-b| = 1/3).
        let mut sum = 0.0;
        for r in 0..n {
            for c in 0..n - 1 {
                sum += (map[r * n + c] - map[r * n + c + 1]).abs();
            }
        }
        let mean_step = sum / (n * (n - 1)) as f64;
        assert!(mean_step < 0.1, "mean neighbour step {mean_step}");
    }

    /// Statistics of our plasma maps against those of the package's `plasma_fractal` (numpy, 32 seeds per decay,
    /// `fixtures/corrupt/plasma_stats.json` from `gen.py`): the mean, the standard deviation and the mean
    /// neighbour step of a 256² map agree within 15% (the estimates' own seed-to-seed spread is ~5-10%).
    #[test]
    fn plasma_statistics_match_the_package() {
        let text =
            std::fs::read_to_string(crate::corrupt::test_support::fixture("plasma_stats.json"))
                .unwrap();
        let stats: serde_json::Value = serde_json::from_str(&text).unwrap();
        let n = stats["map_size"].as_u64().unwrap() as usize;
        let seeds = stats["seeds"].as_u64().unwrap();
        for entry in stats["per_decay"].as_array().unwrap() {
            let decay = entry["wibble_decay"].as_f64().unwrap();
            let (mut mean, mut std, mut step) = (0.0, 0.0, 0.0);
            for seed in 0..seeds {
                let map = plasma_fractal(n, decay, &mut ChaCha8Rng::seed_from_u64(seed));
                let (m, s, st) = map_stats(&map, n);
                mean += m / seeds as f64;
                std += s / seeds as f64;
                step += st / seeds as f64;
            }
            for (name, ours) in [("mean", mean), ("std", std), ("mean_step", step)] {
                let theirs = entry[name].as_f64().unwrap();
                let rel = (ours - theirs).abs() / theirs;
                assert!(
                    rel < 0.15,
                    "decay {decay} {name}: ours {ours}, package {theirs}"
                );
            }
        }
    }

    fn map_stats(map: &[f64], n: usize) -> (f64, f64, f64) {
        let mean = map.iter().sum::<f64>() / map.len() as f64;
        let var = map.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / map.len() as f64;
        let mut step = 0.0;
        for r in 0..n {
            for c in 0..n - 1 {
                step += (map[r * n + c] - map[r * n + c + 1]).abs();
            }
        }
        (mean, var.sqrt(), step / (n * (n - 1)) as f64)
    }
}
