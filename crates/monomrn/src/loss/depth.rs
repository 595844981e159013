//! The depth loss: AdaBins' scale-invariant log loss against the batch's depth map, for the depth head
//! (`depth.source = "head"`, trained with the scene model) and the depth stage (`monomrn train-depth`).

use burn::prelude::*;

use crate::config::DepthSource;
use crate::model::MonoMrnOutput;

/// SILog variance weight lambda (AdaBins, Bhat et al. CVPR'21, Eq. 3: lambda = 0.85).
pub const SILOG_LAMBDA: f32 = 0.85;
/// SILog scale alpha (AdaBins: 10).
pub const SILOG_ALPHA: f32 = 10.0;
/// Smallest depth fed to the logarithm, metres.
const MIN_DEPTH_M: f32 = 1e-3;

/// The depth loss of a forward pass: [`depth_loss`] of the predicted depth against `truth`, when the model's
/// depth head predicted it (`depth.source = "head"`) and the batch has ground truth; `None` otherwise (a file's
/// depth, or a frozen depth stage's, which `train-depth` trained alone).
pub fn predicted_depth_loss(
    output: &MonoMrnOutput,
    truth: Option<&Tensor<3>>,
) -> Option<Tensor<1>> {
    match (truth, output.depth_source) {
        (Some(gt), DepthSource::Head) => Some(depth_loss(output.depth_m.clone(), gt.clone())),
        _ => None,
    }
}

/// AdaBins' scale-invariant log loss over pixels with ground truth (`gt > 0`):
/// `g = ln(pred) - ln(gt)`, `alpha * sqrt(mean(g^2) - lambda * mean(g)^2)`; zero when no pixel has ground truth.
///
/// # Shapes
/// `pred_m`, `gt_m`: `[b, H, W]` -> `[1]`.
pub fn depth_loss(pred_m: Tensor<3>, gt_m: Tensor<3>) -> Tensor<1> {
    let valid = gt_m.clone().greater_elem(0.0).float();
    let count = valid.clone().sum();
    let safe_gt = gt_m.clamp_min(MIN_DEPTH_M);
    let g = (pred_m.clamp_min(MIN_DEPTH_M).log() - safe_gt.log()) * valid;
    let n = count.clone().clamp_min(1.0);
    let mean = g.clone().sum() / n.clone();
    let mean_sq = g.powf_scalar(2.0).sum() / n;
    let var = (mean_sq - mean.powf_scalar(2.0) * SILOG_LAMBDA).clamp_min(1e-12);
    var.sqrt() * SILOG_ALPHA * count.greater_elem(0.0).float()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// pred = 2 gt everywhere: g = ln 2 constant, loss = 10 sqrt(ln2^2 (1 - 0.85)) = 10 * 0.6931 * 0.3873
    /// = 2.6846; pixels without ground truth are ignored; no ground truth gives 0.
    #[test]
    fn silog_hand_checked() {
        let d = Device::flex();
        let gt =
            Tensor::<3>::from_data(TensorData::new(vec![1.0f32, 2.0, 0.0, 4.0], [1, 2, 2]), &d);
        let pred =
            Tensor::<3>::from_data(TensorData::new(vec![2.0f32, 4.0, 7.0, 8.0], [1, 2, 2]), &d);
        let l = depth_loss(pred.clone(), gt).into_scalar::<f32>();
        let want = 10.0 * (2.0f32.ln().powi(2) * 0.15).sqrt();
        assert!((l - want).abs() < 1e-4, "{l} vs {want}");
        let l0 = depth_loss(pred, Tensor::<3>::zeros([1, 2, 2], &d)).into_scalar::<f32>();
        assert_eq!(l0, 0.0);
    }
}
