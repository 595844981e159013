//! MonoScene's frustum proportion loss (`fp_loss`, docs/data-formats.md §1c): in each image tile's frustum, the KL
//! divergence from the ground-truth class proportions to the predicted ones.

use burn::prelude::*;
use burn::tensor::activation::softmax;

use super::{IGNORE_LABEL, LossError};

/// Per-voxel inputs of one sample, all in the logits' voxel order (C-order over `[X, Y, Z]`).
#[derive(Debug, Clone, Copy)]
pub struct FrustumSample<'a> {
    /// Image column `u` of each voxel centre (vox2pix).
    pub pixel_u: &'a [i32],
    /// Image row `v` of each voxel centre.
    pub pixel_v: &'a [i32],
    /// Camera depth of each voxel centre in metres (vox2pix `pix_z`).
    pub depth_m: &'a [f32],
    /// Labels (class id or 255).
    pub labels: &'a [u8],
}

/// The frustum masks and class distributions of a batch (MonoScene `compute_local_frustums`).
#[derive(Debug, Clone)]
pub struct FrustumTarget {
    /// `S`: the image is cut into `S x S` tiles (MonoScene's config: 8; its constructor default 4).
    pub frustum_size: usize,
    /// `[batch, S*S, voxels]`: 1 where the voxel projects into the tile, lies in front of the camera and is not
    /// labelled 255. Tile `f = r*S + c` (rows outer).
    pub masks: Tensor<3>,
    /// Ground-truth class counts per sample and frustum, `[batch][S*S][C]` flattened.
    pub class_counts: Vec<u64>,
    /// Number of classes `C`.
    pub num_classes: usize,
}

impl FrustumTarget {
    /// Builds the masks: tile (r, c) covers `u ∈ [c·W/S, (c+1)·W/S)` and `v ∈ [r·H/S, (r+1)·H/S)` with float
    /// bounds, as in MonoScene (so the FOV test is implicit).
    ///
    /// # Errors
    /// [`LossError::GeometryLength`] if a sample's arrays differ in length, [`LossError::LabelOutOfRange`] for a
    /// label that is neither a class nor 255.
    pub fn from_samples(
        samples: &[FrustumSample<'_>],
        image_size: [usize; 2],
        frustum_size: usize,
        num_classes: usize,
        device: &Device,
    ) -> Result<Self, LossError> {
        let n = samples.first().map_or(0, |s| s.labels.len());
        let f_count = frustum_size * frustum_size;
        let [w, h] = [image_size[0] as f64, image_size[1] as f64];
        // MonoScene: ranges (i/size, (i+1)/size), bounds = range * img_W (float64 numpy arithmetic).
        let bound = |i: usize, extent: f64| i as f64 / frustum_size as f64 * extent;
        let mut masks = vec![0.0f32; samples.len() * f_count * n];
        let mut class_counts = vec![0u64; samples.len() * f_count * num_classes];
        for (b, s) in samples.iter().enumerate() {
            for (what, len) in [
                ("labels", s.labels.len()),
                ("pixel_u", s.pixel_u.len()),
                ("pixel_v", s.pixel_v.len()),
                ("depth_m", s.depth_m.len()),
            ] {
                if len != n {
                    return Err(LossError::GeometryLength {
                        what,
                        expected: n,
                        actual: len,
                    });
                }
            }
            for v in 0..n {
                let label = s.labels[v];
                if label == IGNORE_LABEL || s.depth_m[v] <= 0.0 {
                    continue;
                }
                if label as usize >= num_classes {
                    return Err(LossError::LabelOutOfRange {
                        label,
                        voxel: v,
                        num_classes,
                    });
                }
                let (u, row) = (s.pixel_u[v] as f64, s.pixel_v[v] as f64);
                let tile_c = (0..frustum_size).find(|&c| u >= bound(c, w) && u < bound(c + 1, w));
                let tile_r =
                    (0..frustum_size).find(|&r| row >= bound(r, h) && row < bound(r + 1, h));
                if let (Some(c), Some(r)) = (tile_c, tile_r) {
                    let f = r * frustum_size + c;
                    masks[(b * f_count + f) * n + v] = 1.0;
                    class_counts[(b * f_count + f) * num_classes + label as usize] += 1;
                }
            }
        }
        Ok(Self {
            frustum_size,
            masks: Tensor::from_data(TensorData::new(masks, [samples.len(), f_count, n]), device),
            class_counts,
            num_classes,
        })
    }
}

/// `L_fp`: with `P̂_{f,c} = Σ_b Σ_v M_{b,f,v}·p_{b,c,v}` and the batch-summed counts `N_{f,c}`, for each
/// frustum with voxels, `KL_f = Σ_{c: t_c ≠ 0} t_c (ln t_c − ln q_c)` where `q = P̂/ΣP̂` and `t = N/ΣN`; the loss
/// is the mean of `KL_f` over those frustums. Returns `None` when no frustum has a voxel (the reference divides
/// 0 by 0). The reference also requires `ΣP̂ > 0`, which softmax probabilities always satisfy on a non-empty
/// mask.
///
/// Hand check: one frustum holding two voxels of classes 0 and 1 with predicted rows (0.8, 0.2) and (0.4, 0.6):
/// P̂ = (1.2, 0.8), q = (0.6, 0.4), t = (0.5, 0.5), so `KL = 0.5 ln(0.5/0.6) + 0.5 ln(0.5/0.4) = 0.0204`.
///
/// # Shapes
/// `logits`: `[batch, C, X, Y, Z]` -> `[1]`
pub fn frustum_proportion_loss(logits: Tensor<5>, target: &FrustumTarget) -> Option<Tensor<1>> {
    let [b, c, x, y, z] = logits.dims();
    let f_count = target.frustum_size * target.frustum_size;
    let device = logits.device();
    let p = softmax(logits, 1)
        .reshape([b, c, x * y * z])
        .swap_dims(1, 2);
    let predicted = target
        .masks
        .clone()
        .matmul(p)
        .sum_dim(0)
        .reshape([f_count, c]);

    let mut counts = vec![0u64; f_count * c];
    for (i, n) in target.class_counts.iter().enumerate() {
        counts[i % (f_count * c)] += n;
    }
    let mut weights = vec![0.0f32; f_count * c];
    let mut entropy_term = 0.0f64;
    let mut used = Vec::new();
    for f in 0..f_count {
        let row = &counts[f * c..(f + 1) * c];
        let total: u64 = row.iter().sum();
        if total == 0 {
            continue;
        }
        used.push(f);
        for (k, &n) in row.iter().enumerate() {
            if n > 0 {
                let t = n as f64 / total as f64;
                weights[f * c + k] = t as f32;
                entropy_term += t * t.ln();
            }
        }
    }
    if used.is_empty() {
        return None;
    }
    let weights = Tensor::<2>::from_data(TensorData::new(weights, [f_count, c]), &device);
    // ln q = ln P̂ − ln ΣP̂; rows of unused frustums have zero weights, and the clamp keeps their log finite.
    let total = predicted.clone().sum_dim(1);
    let log_q =
        predicted.clamp_min(f32::MIN_POSITIVE).log() - total.clamp_min(f32::MIN_POSITIVE).log();
    let cross = (weights * log_q).sum();
    Some(
        cross
            .neg()
            .add_scalar(entropy_term)
            .div_scalar(used.len() as f64),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loss::testutil::{Reference, assert_rel};
    use crate::loss::{ce_ssc_loss, geo_scal_loss, sem_scal_loss};

    #[test]
    fn hand_checked_single_frustum() {
        let device = Device::flex();
        let logits = [0.8f32.ln(), 0.4f32.ln(), 0.2f32.ln(), 0.6f32.ln()];
        let logits =
            Tensor::<5>::from_data(TensorData::new(logits.to_vec(), [1, 2, 1, 1, 2]), &device);
        let sample = FrustumSample {
            pixel_u: &[0, 1],
            pixel_v: &[0, 1],
            depth_m: &[1.0, 1.0],
            labels: &[0, 1],
        };
        let target = FrustumTarget::from_samples(&[sample], [2, 2], 1, 2, &device).unwrap();
        let loss = frustum_proportion_loss(logits, &target)
            .unwrap()
            .into_scalar::<f32>();
        let expected = 0.5 * (0.5f64 / 0.6).ln() + 0.5 * (0.5f64 / 0.4).ln();
        assert_rel(loss, expected, 1e-4, "kl");
    }

    /// `kitti_frustum_loss.json`: masks, class distributions and the loss from the 3.2 m vox2pix of
    /// `kitti_io_vox2pix.json`, two cases of batch 2, plus CE/sem/geo on the same logits.
    #[test]
    fn matches_monoscene_reference_vectors() {
        let device = Device::flex();
        let file = Reference::load("kitti_frustum_loss");
        let geometry = Reference::load("kitti_io_vox2pix");
        let (pix, _) = geometry.i64_array("/vox2pix/3.2/projected_pix");
        let (pix_z, _) = geometry.f32_array("/vox2pix/3.2/pix_z");
        let u: Vec<i32> = pix.iter().step_by(2).map(|&p| p as i32).collect();
        let v: Vec<i32> = pix.iter().skip(1).step_by(2).map(|&p| p as i32).collect();
        let image_size = [
            file.scalar("/img_W") as usize,
            file.scalar("/img_H") as usize,
        ];
        for case in 0..2 {
            let r = file.case(case);
            let (logits, ssc_target) = r.logits_and_target(&device);
            let [b, c, ..] = logits.dims();
            let (labels, _) = r.i64_array("/inputs/target");
            let labels: Vec<u8> = labels.into_iter().map(|l| l as u8).collect();
            let n = labels.len() / b;
            let samples: Vec<_> = (0..b)
                .map(|i| FrustumSample {
                    pixel_u: &u,
                    pixel_v: &v,
                    depth_m: &pix_z,
                    labels: &labels[i * n..(i + 1) * n],
                })
                .collect();
            let target = FrustumTarget::from_samples(&samples, image_size, 4, c, &device).unwrap();
            let (masks, _) = r.i64_array("/outputs/frustums_masks");
            let ours = target
                .masks
                .clone()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap();
            assert!(
                masks.iter().zip(&ours).all(|(&m, &o)| m as f32 == o),
                "case {case} masks"
            );
            let (dists, _) = r.f32_array("/outputs/frustums_class_dists");
            let ours: Vec<f32> = target.class_counts.iter().map(|&n| n as f32).collect();
            assert_eq!(dists, ours, "case {case} class dists");
            let loss = frustum_proportion_loss(logits.clone(), &target).unwrap();
            let what = format!("case {case} fp loss");
            assert_rel(
                loss.into_scalar::<f32>(),
                r.scalar("/outputs/frustum_loss_float32"),
                1e-5,
                &what,
            );

            let check = |key: &str, value: f32| {
                let expected = r.scalar(&format!("/outputs/CE_sem_geo/{key}"));
                assert_rel(value, expected, 1e-5, &format!("case {case} {key}"));
            };
            let weights = Reference::load("loss_kitti20_seed0").class_weights();
            let ce = ce_ssc_loss(logits.clone(), &ssc_target, &weights).unwrap();
            check("CE_ssc_loss_float32", ce.into_scalar());
            check(
                "sem_scal_loss_float32",
                sem_scal_loss(logits.clone(), &ssc_target).into_scalar(),
            );
            check(
                "geo_scal_loss_float32",
                geo_scal_loss(logits, &ssc_target).into_scalar(),
            );
        }
    }

    #[test]
    fn no_voxel_in_any_frustum_gives_none() {
        let device = Device::flex();
        let sample = FrustumSample {
            pixel_u: &[5],
            pixel_v: &[0],
            depth_m: &[1.0],
            labels: &[1],
        };
        let target = FrustumTarget::from_samples(&[sample], [2, 2], 2, 2, &device).unwrap();
        assert_eq!(target.class_counts.iter().sum::<u64>(), 0);
        let logits = Tensor::<5>::zeros([1, 2, 1, 1, 1], &device);
        assert!(frustum_proportion_loss(logits, &target).is_none());
    }
}
