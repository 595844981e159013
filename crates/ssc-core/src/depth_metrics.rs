//! Monocular depth metrics of Eigen et al. (NeurIPS'14) as AdaBins (Bhat et al., CVPR'21) computes them.
//!
//! Per image, over the valid pixels `i` (ground truth in `(MIN_DEPTH_M, max_depth_m)`, inside the evaluation
//! crop when the dataset has one), with the prediction clamped to `[MIN_DEPTH_M, max_depth_m]`:
//! * `abs_rel = mean(|p - g| / g)`, `sq_rel = mean((p - g)^2 / g)`,
//! * `rmse = sqrt(mean((p - g)^2))`, `rmse_log = sqrt(mean((ln p - ln g)^2))`,
//! * `log10 = mean(|log10 p - log10 g|)`,
//! * `delta_k = fraction of pixels with max(p / g, g / p) < 1.25^k`, `k = 1, 2, 3`.
//!
//! A split's figure is the mean of the per-image figures (AdaBins' `RunningAverageDict`), so every image counts
//! the same whatever its number of valid pixels; images without a valid pixel are skipped.
//!
//! NYUv2 is scored inside Eigen's crop (rows 45..471, columns 41..601 of the 640x480 image: the border where
//! the Kinect's depth was not registered to the colour camera), which applies to 640x480 maps only: it is a
//! property of NYU's camera, not a fraction of any image.
//!
//! ```
//! use ssc_core::depth_metrics::{DepthEval, DepthRegion};
//! let mut eval = DepthEval::new(DepthRegion { max_depth_m: 10.0, eigen_crop: false });
//! eval.add(&[2.0, 2.0], &[2.0, 1.0], 2, 1).unwrap();
//! let m = eval.metrics().unwrap();
//! assert!((m.abs_rel - 0.5).abs() < 1e-12);
//! assert_eq!(m.delta1, 0.5);
//! ```

use serde::{Deserialize, Serialize};

/// Smallest depth counted as ground truth and lowest prediction, metres (AdaBins' `min_depth_eval`).
pub const MIN_DEPTH_M: f32 = 1e-3;
/// Eigen's NYUv2 evaluation crop on the 640x480 image: rows `45..471`, columns `41..601`.
pub const EIGEN_CROP_ROWS: std::ops::Range<usize> = 45..471;
/// See [`EIGEN_CROP_ROWS`].
pub const EIGEN_CROP_COLS: std::ops::Range<usize> = 41..601;
/// The image size Eigen's crop is defined on, `[width, height]`.
pub const EIGEN_CROP_IMAGE: [usize; 2] = [640, 480];

/// The pixels scored.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthRegion {
    /// Ground truth at or beyond this is not scored, and predictions are clamped to it (NYU 10, KITTI 80).
    pub max_depth_m: f32,
    /// Score only Eigen's NYUv2 crop on 640x480 maps ([`EIGEN_CROP_ROWS`], [`EIGEN_CROP_COLS`]).
    pub eigen_crop: bool,
}

/// The eight figures of one image or the mean over a split.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthMetrics {
    /// Mean absolute relative error.
    pub abs_rel: f64,
    /// Mean squared relative error, metres.
    pub sq_rel: f64,
    /// Root mean square error, metres.
    pub rmse: f64,
    /// Root mean square error of the natural logarithms.
    pub rmse_log: f64,
    /// Mean absolute error of the base-10 logarithms.
    pub log10: f64,
    /// Fraction of pixels within a ratio of 1.25.
    pub delta1: f64,
    /// Within 1.25^2.
    pub delta2: f64,
    /// Within 1.25^3.
    pub delta3: f64,
}

/// The one error of [`DepthEval::add`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("depth maps of {pred} and {gt} values for a {width}x{height} image")]
pub struct DepthSizeError {
    /// Values in the prediction.
    pub pred: usize,
    /// Values in the ground truth.
    pub gt: usize,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
}

/// Scores depth maps one image at a time and averages them.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthEval {
    region: DepthRegion,
    sum: [f64; 8],
    images: u64,
}

impl DepthEval {
    /// An empty accumulator scoring `region`.
    pub fn new(region: DepthRegion) -> Self {
        Self {
            region,
            sum: [0.0; 8],
            images: 0,
        }
    }

    /// Scores one `width x height` row-major image (`pred`, `gt` in metres; `gt = 0` is missing) and returns
    /// its figures, `None` when it has no valid pixel (it is then not counted).
    ///
    /// # Errors
    /// [`DepthSizeError`] when a buffer does not hold `width * height` values.
    pub fn add(
        &mut self,
        pred: &[f32],
        gt: &[f32],
        width: usize,
        height: usize,
    ) -> Result<Option<DepthMetrics>, DepthSizeError> {
        if pred.len() != width * height || gt.len() != width * height {
            return Err(DepthSizeError {
                pred: pred.len(),
                gt: gt.len(),
                width,
                height,
            });
        }
        let crop = self.region.eigen_crop && [width, height] == EIGEN_CROP_IMAGE;
        let (rows, cols) = if crop {
            (EIGEN_CROP_ROWS, EIGEN_CROP_COLS)
        } else {
            (0..height, 0..width)
        };
        let max = self.region.max_depth_m;
        let mut s = [0.0f64; 8];
        let mut n = 0u64;
        for v in rows {
            for u in cols.clone() {
                let g = gt[v * width + u];
                // `g` is never NaN here: every depth map reader rejects NaN.
                if g <= MIN_DEPTH_M || g >= max || g.is_nan() {
                    continue;
                }
                let p = pred[v * width + u];
                let p = if p.is_nan() {
                    max
                } else {
                    p.clamp(MIN_DEPTH_M, max)
                };
                let (p, g) = (f64::from(p), f64::from(g));
                let ratio = (p / g).max(g / p);
                s[0] += (p - g).abs() / g;
                s[1] += (p - g).powi(2) / g;
                s[2] += (p - g).powi(2);
                s[3] += (p.ln() - g.ln()).powi(2);
                s[4] += (p.log10() - g.log10()).abs();
                for (k, threshold) in [1.25f64, 1.25 * 1.25, 1.25 * 1.25 * 1.25]
                    .into_iter()
                    .enumerate()
                {
                    s[5 + k] += f64::from(u8::from(ratio < threshold));
                }
                n += 1;
            }
        }
        if n == 0 {
            return Ok(None);
        }
        let mean = s.map(|x| x / n as f64);
        let image = [
            mean[0],
            mean[1],
            mean[2].sqrt(),
            mean[3].sqrt(),
            mean[4],
            mean[5],
            mean[6],
            mean[7],
        ];
        for (acc, x) in self.sum.iter_mut().zip(image) {
            *acc += x;
        }
        self.images += 1;
        Ok(Some(DepthMetrics::from_array(image)))
    }

    /// Adds the images another accumulator of the same region scored.
    pub fn merge(&mut self, other: &Self) {
        for (a, b) in self.sum.iter_mut().zip(other.sum) {
            *a += b;
        }
        self.images += other.images;
    }

    /// Images scored so far.
    pub fn images(&self) -> u64 {
        self.images
    }

    /// The mean over the images scored; `None` before the first.
    pub fn metrics(&self) -> Option<DepthMetrics> {
        (self.images > 0)
            .then(|| DepthMetrics::from_array(self.sum.map(|x| x / self.images as f64)))
    }
}

impl DepthMetrics {
    fn from_array(a: [f64; 8]) -> Self {
        Self {
            abs_rel: a[0],
            sq_rel: a[1],
            rmse: a[2],
            rmse_log: a[3],
            log10: a[4],
            delta1: a[5],
            delta2: a[6],
            delta3: a[7],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }

    const ANYWHERE: DepthRegion = DepthRegion {
        max_depth_m: 10.0,
        eigen_crop: false,
    };

    /// Four pixels by hand: gt = [1, 2, 4, 0 (missing)], pred = [1, 3, 2, 5].
    /// Valid: (1, 1), (3, 2), (2, 4). abs_rel = (0 + 0.5 + 0.5) / 3; sq_rel = (0 + 1/2 + 4/4) / 3 = 0.5;
    /// rmse = sqrt((0 + 1 + 4) / 3); rmse_log = sqrt((0 + ln(1.5)^2 + ln(2)^2) / 3);
    /// log10 = (0 + log10 1.5 + log10 2) / 3; ratios 1, 1.5, 2: delta1 = 1/3, delta2 (< 1.5625) = 2/3,
    /// delta3 (< 1.953) = 2/3.
    #[test]
    fn one_image_by_hand() {
        let mut e = DepthEval::new(ANYWHERE);
        let m = e
            .add(&[1.0, 3.0, 2.0, 5.0], &[1.0, 2.0, 4.0, 0.0], 2, 2)
            .unwrap()
            .unwrap();
        close(m.abs_rel, 1.0 / 3.0);
        close(m.sq_rel, 0.5);
        close(m.rmse, (5.0f64 / 3.0).sqrt());
        close(
            m.rmse_log,
            ((1.5f64.ln().powi(2) + 2.0f64.ln().powi(2)) / 3.0).sqrt(),
        );
        close(m.log10, (1.5f64.log10() + 2.0f64.log10()) / 3.0);
        close(m.delta1, 1.0 / 3.0);
        close(m.delta2, 2.0 / 3.0);
        close(m.delta3, 2.0 / 3.0);
        assert_eq!(e.metrics(), Some(m));
    }

    /// The split's figure is the mean of the images' figures (not pooled over pixels); images without a valid
    /// pixel do not count; predictions are clamped to the range, ground truth beyond it is not scored.
    #[test]
    fn images_average_and_ranges() {
        let mut e = DepthEval::new(ANYWHERE);
        // Image 1: one pixel, rmse 1. Image 2: three pixels, errors 0, 0, 3 -> rmse sqrt(3).
        e.add(&[2.0], &[1.0], 1, 1).unwrap();
        e.add(&[1.0, 1.0, 4.0], &[1.0, 1.0, 1.0], 3, 1).unwrap();
        assert_eq!(e.add(&[1.0], &[0.0], 1, 1).unwrap(), None);
        assert_eq!(e.images(), 2);
        close(e.metrics().unwrap().rmse, (1.0 + 3.0f64.sqrt()) / 2.0);
        let mut r = DepthEval::new(ANYWHERE);
        // pred 30 is clamped to 10 (error 8 on gt 2); gt 12 is beyond the range.
        let m = r.add(&[30.0, 1.0], &[2.0, 12.0], 2, 1).unwrap().unwrap();
        close(m.rmse, 8.0);
        close(m.abs_rel, 4.0);
        assert!(
            DepthEval::new(ANYWHERE)
                .add(&[1.0], &[1.0, 2.0], 2, 2)
                .is_err()
        );
    }

    /// Eigen's crop scores rows 45..471, columns 41..601 of a 640x480 map only: an error outside it is not
    /// seen, one inside is; other sizes are scored whole.
    #[test]
    fn eigen_crop() {
        let (w, h) = (640, 480);
        let gt = vec![2.0f32; w * h];
        let mut pred = gt.clone();
        pred[10 * w + 300] = 4.0; // row 10: outside
        pred[200 * w + 20] = 4.0; // column 20: outside
        let region = DepthRegion {
            max_depth_m: 10.0,
            eigen_crop: true,
        };
        let m = DepthEval::new(region)
            .add(&pred, &gt, w, h)
            .unwrap()
            .unwrap();
        close(m.abs_rel, 0.0);
        pred[45 * w + 41] = 4.0; // the crop's first pixel
        let m = DepthEval::new(region)
            .add(&pred, &gt, w, h)
            .unwrap()
            .unwrap();
        close(m.abs_rel, 1.0 / (426.0 * 560.0));
        let whole = DepthEval::new(ANYWHERE)
            .add(&pred, &gt, w, h)
            .unwrap()
            .unwrap();
        close(whole.abs_rel, 3.0 / (640.0 * 480.0));
        let other = DepthEval::new(region)
            .add(&[4.0, 2.0], &[2.0, 2.0], 2, 1)
            .unwrap()
            .unwrap();
        close(other.abs_rel, 0.5);
    }
}
