//! [`ClassSums`]: the three per-class sums over the valid voxels that the CE and the scene-class affinity
//! losses are functions of, and a fused CPU op that computes them on the **evaluation grid** straight from the
//! model-grid logits.
//!
//! Why fused. The losses are defined on the evaluation grid (MonoScene's protocol): the logits of every `y_i`
//! are upsampled trilinearly, then softmaxed against the full-resolution labels. Composed from tensor ops, that
//! materialises several `[batch, C, X, Y, Z]` tensors per output and keeps them for the backward pass. On
//! SemanticKITTI's 256x256x32 grid with 20 classes each is 336 MB for a batch of two, and a synth-tiny KITTI
//! step spent about 20 s in them. The fused op walks the evaluation grid one z-line at a time: it interpolates
//! the line's logits from the model grid, takes the softmax and adds the voxel to the sums; the backward pass
//! recomputes the same lines and applies the adjoint of the interpolation. Nothing of evaluation-grid size is
//! stored.
//!
//! The three sums are enough for all three losses: with `p` the softmax over the valid voxels `V`,
//! * `log_likelihood[c] = Σ_{v∈V, y_v=c} ln p_{v,c}` (the CE's numerator, per class);
//! * `true_positive[c] = Σ_{v∈V, y_v=c} p_{v,c}`;
//! * `predicted[c] = Σ_{v∈V} p_{v,c}`;
//!
//! and the true negatives of `sem_scal` and `geo_scal` follow from them:
//! `Σ_V (1 − p_c)·[y ≠ c] = #V − #c − predicted[c] + true_positive[c]`.
//!
//! The fused op runs on Flex `f32` tensors (with or without autodiff); elsewhere [`ClassSums::of_upsampled`]
//! composes [`upsample_trilinear`] and [`ClassSums::of_logits`]. Both give the same sums, tested to float
//! rounding, and the fused gradients are tested against the composed ones and against finite differences.
//! Partial sums are taken per evaluation-grid x-slab in a fixed order, so the result is bit-identical for any
//! number of threads.

use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::autodiff::{Autodiff, NodeId};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, Dispatch, Flex, TensorMetadata, backend_extension};
use burn::prelude::*;
use burn::tensor::activation::log_softmax;
use rayon::prelude::*;

use super::{IGNORE_LABEL, SscTarget};
use ssc_sparse::ops::fast::{contiguous, slice_f32};
use ssc_sparse::ops::fast_path_available;

use crate::model::resample::{LineUpsampler, upsample_trilinear};

/// Per-class sums over the valid voxels of a batch, each `[C]` and differentiable (see the module docs).
#[derive(Debug, Clone)]
pub struct ClassSums {
    /// `Σ_{v: y_v = c} ln p_{v,c}`.
    pub log_likelihood: Tensor<1>,
    /// `Σ_{v: y_v = c} p_{v,c}`.
    pub true_positive: Tensor<1>,
    /// `Σ_{v valid} p_{v,c}`.
    pub predicted: Tensor<1>,
}

impl ClassSums {
    /// The sums of logits on the target's own grid, composed from tensor ops (any backend).
    ///
    /// # Shapes
    /// `logits`: `[batch, C, X, Y, Z]`, the target's dims.
    pub fn of_logits(logits: Tensor<5>, target: &SscTarget) -> Self {
        let one_hot = target.one_hot(&logits.device());
        let valid = target.valid(&logits.device());
        let log_p = log_softmax(logits, 1);
        let p = log_p.clone().exp();
        Self {
            log_likelihood: class_sums(log_p * one_hot.clone()),
            true_positive: class_sums(p.clone() * one_hot),
            predicted: class_sums(p * valid),
        }
    }

    /// The sums of logits at a grid `factor` times coarser than the target's, upsampled as
    /// [`upsample_trilinear`] does: the fused op on Flex `f32` tensors, the composed ops elsewhere.
    ///
    /// # Shapes
    /// `logits`: `[batch, C, X / factor, Y / factor, Z / factor]` for the target's `[batch, X, Y, Z]`.
    ///
    /// # Panics
    /// If the shapes disagree, or `factor` is not a power of two.
    pub fn of_upsampled(logits: Tensor<5>, factor: usize, target: &SscTarget) -> Self {
        let [b, c, x, y, z] = logits.dims();
        let [tb, tx, ty, tz] = target.dims;
        assert!(
            [b, x * factor, y * factor, z * factor, c] == [tb, tx, ty, tz, target.num_classes],
            "logits {:?} upsampled {factor}x do not fit the target {:?} of {} classes",
            logits.dims(),
            target.dims,
            target.num_classes
        );
        if factor == 1 {
            return Self::of_logits(logits, target);
        }
        if !fast_path_available(&logits) {
            return Self::of_logits(upsample_trilinear(logits, factor), target);
        }
        let grid = Arc::new(LabelGrid::new(target, factor));
        let stats: Tensor<2> = Tensor::from_dispatch(
            <Dispatch as UpsampledSumsBackend>::upsampled_class_sums(logits.into_dispatch(), grid),
        );
        let row = |i: usize| stats.clone().narrow(0, i, 1).reshape([c]);
        Self {
            log_likelihood: row(0),
            true_positive: row(1),
            predicted: row(2),
        }
    }
}

/// Sums a `[batch, C, X, Y, Z]` tensor over every axis but the class axis.
///
/// # Shapes
/// `t`: `[batch, C, X, Y, Z]` -> `[C]`
fn class_sums(t: Tensor<5>) -> Tensor<1> {
    let [b, c, x, y, z] = t.dims();
    t.reshape([b, c, x * y * z])
        .sum_dim(2)
        .sum_dim(0)
        .reshape([c])
}

/// The labels of the fused op and the upsampling that takes the logits to their grid.
#[derive(Debug)]
pub struct LabelGrid {
    /// C-order `[batch, X, Y, Z]` of the evaluation grid.
    labels: Arc<[u8]>,
    /// From the model grid (`[batch, C, Xc, Yc, Zc]`) to the labels' grid.
    up: LineUpsampler,
}

impl LabelGrid {
    fn new(target: &SscTarget, factor: usize) -> Self {
        let [b, x, y, z] = target.dims;
        let coarse = [b, target.num_classes, x / factor, y / factor, z / factor];
        Self {
            labels: target.labels.clone(),
            up: LineUpsampler::new(coarse, factor),
        }
    }

    /// The labels of evaluation-grid line `(b, fx, fy, ·)`.
    fn line_labels(&self, b: usize, fx: usize, fy: usize) -> &[u8] {
        let [x, y, z] = self.up.fine;
        &self.labels[((b * x + fx) * y + fy) * z..][..z]
    }

    /// Forward: `[3 * C]` = log-likelihood, true-positive and predicted sums.
    fn stats(&self, logits: &[f32]) -> Vec<f32> {
        let [batch, classes, ..] = self.up.coarse;
        let [fxs, fys, fzs] = self.up.fine;
        let slabs: Vec<Vec<f64>> = (0..batch * fxs)
            .into_par_iter()
            .map(|slab| {
                let (b, fx) = (slab / fxs, slab % fxs);
                let mut sums = vec![0.0f64; 3 * classes];
                let mut line = LineSoftmax::new(&self.up);
                for fy in 0..fys {
                    let labels = self.line_labels(b, fx, fy);
                    if !line.compute(&self.up, logits, b, fx, fy, labels) {
                        continue;
                    }
                    for (fz, &label) in labels.iter().enumerate() {
                        if label != IGNORE_LABEL {
                            let y = usize::from(label);
                            sums[y] += f64::from(line.log_p_label[fz]);
                            sums[classes + y] += f64::from(line.p[y * fzs + fz]);
                        }
                    }
                    for (s, p) in sums[2 * classes..].iter_mut().zip(line.p.chunks(fzs)) {
                        let row: f32 = p.iter().zip(&line.valid).map(|(p, v)| p * v).sum();
                        *s += f64::from(row);
                    }
                }
                sums
            })
            .collect();
        let mut total = vec![0.0f64; 3 * classes];
        for slab in &slabs {
            for (t, s) in total.iter_mut().zip(slab) {
                *t += s;
            }
        }
        total.into_iter().map(|v| v as f32).collect()
    }

    /// Backward: the gradient of the logits (`[batch, C, Xc, Yc, Zc]`, C order) from the gradient of
    /// [`Self::stats`]' output. Per voxel with label `y`, `a = g_ll[y] + g_tp[y]·p_y` and
    /// `s = Σ_c g_pred[c]·p_c` give `∂/∂z_j = p_j (g_pred[j] − s − a) + a·[j = y]`; the interpolation's adjoint
    /// then takes it to the model grid: z first within each line, y within each x-slab, x last, each pass
    /// gathering into its own outputs.
    fn stats_backward(&self, logits: &[f32], grad: &[f32]) -> Vec<f32> {
        let [batch, classes, cx, cy, cz] = self.up.coarse;
        let [fxs, fys, fzs] = self.up.fine;
        let (g_ll, rest) = grad.split_at(classes);
        let (g_tp, g_pred) = rest.split_at(classes);
        // Per evaluation-grid x-slab: the gradient reduced over its y and z taps, `[C, Yc, Zc]`.
        let slabs: Vec<Vec<f32>> = (0..batch * fxs)
            .into_par_iter()
            .map(|slab| {
                let (b, fx) = (slab / fxs, slab % fxs);
                let mut out = vec![0.0f32; classes * cy * cz];
                let mut line = LineSoftmax::new(&self.up);
                let mut line_grad = vec![0.0f32; classes * cz];
                let mut a = vec![0.0f32; fzs];
                let mut s = vec![0.0f32; fzs];
                for fy in 0..fys {
                    let labels = self.line_labels(b, fx, fy);
                    if !line.compute(&self.up, logits, b, fx, fy, labels) {
                        continue;
                    }
                    s.fill(0.0);
                    for (&g, p) in g_pred.iter().zip(line.p.chunks(fzs)) {
                        for (s, &p) in s.iter_mut().zip(p) {
                            *s += g * p;
                        }
                    }
                    for (fz, &label) in labels.iter().enumerate() {
                        a[fz] = if label == IGNORE_LABEL {
                            0.0
                        } else {
                            let y = usize::from(label);
                            g_ll[y] + g_tp[y] * line.p[y * fzs + fz]
                        };
                    }
                    // The voxels' logit gradients, in place of their probabilities.
                    for (&g, p) in g_pred.iter().zip(line.p.chunks_mut(fzs)) {
                        for (((p, &s), &a), &v) in p.iter_mut().zip(&s).zip(&a).zip(&line.valid) {
                            *p *= v * (g - s - a);
                        }
                    }
                    for (fz, &label) in labels.iter().enumerate() {
                        if label != IGNORE_LABEL {
                            line.p[usize::from(label) * fzs + fz] += a[fz];
                        }
                    }
                    line_grad.fill(0.0);
                    self.up.z_line_adjoint(&line.p, &mut line_grad);
                    for &(iy, wy) in &self.up.taps(1)[fy] {
                        for c in 0..classes {
                            let dst = &mut out[(c * cy + iy) * cz..][..cz];
                            for (d, &g) in dst.iter_mut().zip(&line_grad[c * cz..(c + 1) * cz]) {
                                *d += wy * g;
                            }
                        }
                    }
                }
                out
            })
            .collect();
        // The x adjoint: model-grid slab (b, ix) gathers the evaluation-grid slabs that interpolate it.
        let mut gathers: Vec<Vec<(usize, f32)>> = vec![Vec::new(); cx];
        for (fx, taps) in self.up.taps(0).iter().enumerate() {
            for &(ix, w) in taps {
                gathers[ix].push((fx, w));
            }
        }
        let coarse_slabs: Vec<Vec<f32>> = (0..batch * cx)
            .into_par_iter()
            .map(|slab| {
                let (b, ix) = (slab / cx, slab % cx);
                let mut out = vec![0.0f32; classes * cy * cz];
                for &(fx, w) in &gathers[ix] {
                    for (o, &g) in out.iter_mut().zip(&slabs[b * fxs + fx]) {
                        *o += w * g;
                    }
                }
                out
            })
            .collect();
        let mut grad_logits = vec![0.0f32; batch * classes * cx * cy * cz];
        let plane = cy * cz;
        for (slab, values) in coarse_slabs.iter().enumerate() {
            let (b, ix) = (slab / cx, slab % cx);
            for c in 0..classes {
                grad_logits[((b * classes + c) * cx + ix) * plane..][..plane]
                    .copy_from_slice(&values[c * plane..(c + 1) * plane]);
            }
        }
        grad_logits
    }
}

/// One evaluation-grid line's softmax, class-major (`p[c * Z + fz]`), with the scratch that computes it.
struct LineSoftmax {
    /// The line interpolated in x and y, `[C, Zc]`.
    xy: Vec<f32>,
    /// The upsampled logits, then their softmax over the classes.
    p: Vec<f32>,
    /// Per voxel: the largest logit.
    max: Vec<f32>,
    /// Per voxel: `Σ_c exp(z_c − max)`.
    sum: Vec<f32>,
    /// Per voxel: `ln p_y` of its label `y` (0 where ignored).
    log_p_label: Vec<f32>,
    /// Per voxel: 1 where its label is valid, 0 where ignored.
    valid: Vec<f32>,
}

impl LineSoftmax {
    fn new(up: &LineUpsampler) -> Self {
        let [_, classes, _, _, cz] = up.coarse;
        let fzs = up.fine[2];
        Self {
            xy: vec![0.0; classes * cz],
            p: vec![0.0; classes * fzs],
            max: vec![0.0; fzs],
            sum: vec![0.0; fzs],
            log_p_label: vec![0.0; fzs],
            valid: vec![0.0; fzs],
        }
    }

    /// The softmax of line `(b, fx, fy, ·)` of the upsampled `logits`, unless none of its `labels` is valid
    /// (returns false). Each class runs along the line, so that the per-voxel loops vectorise.
    fn compute(
        &mut self,
        up: &LineUpsampler,
        logits: &[f32],
        b: usize,
        fx: usize,
        fy: usize,
        labels: &[u8],
    ) -> bool {
        if labels.iter().all(|&l| l == IGNORE_LABEL) {
            return false;
        }
        let fzs = labels.len();
        up.xy_line(logits, b, fx, fy, &mut self.xy);
        up.z_line(&self.xy, &mut self.p);
        self.max.fill(f32::NEG_INFINITY);
        for class in self.p.chunks(fzs) {
            for (m, &z) in self.max.iter_mut().zip(class) {
                *m = m.max(z);
            }
        }
        for (fz, &label) in labels.iter().enumerate() {
            let valid = label != IGNORE_LABEL;
            self.valid[fz] = f32::from(u8::from(valid));
            self.log_p_label[fz] = if valid {
                self.p[usize::from(label) * fzs + fz] - self.max[fz]
            } else {
                0.0
            };
        }
        self.sum.fill(0.0);
        for class in self.p.chunks_mut(fzs) {
            for ((z, &m), s) in class.iter_mut().zip(&self.max).zip(&mut self.sum) {
                *z = (*z - m).exp();
                *s += *z;
            }
        }
        for class in self.p.chunks_mut(fzs) {
            for (p, &s) in class.iter_mut().zip(&self.sum) {
                *p /= s;
            }
        }
        for ((l, &s), &label) in self.log_p_label.iter_mut().zip(&self.sum).zip(labels) {
            if label != IGNORE_LABEL {
                *l -= s.ln();
            }
        }
        true
    }
}

/// The fused forward as a backend operation.
#[backend_extension(Flex, Autodiff)]
pub trait UpsampledSumsBackend: Backend {
    /// # Shapes
    /// `logits`: `[batch, C, Xc, Yc, Zc]` -> `[3, C]` (log-likelihood, true-positive, predicted sums).
    fn upsampled_class_sums(logits: FloatTensor<Self>, grid: Arc<LabelGrid>) -> FloatTensor<Self>;
}

/// The gradient of [`UpsampledSumsBackend::upsampled_class_sums`] on a concrete backend.
pub trait UpsampledSumsGrad: Backend {
    /// `[batch, C, Xc, Yc, Zc]`, `[3, C]` -> `[batch, C, Xc, Yc, Zc]`.
    fn upsampled_class_sums_grad(
        logits: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        grid: &LabelGrid,
    ) -> FloatTensor<Self>;
}

impl UpsampledSumsBackend for Flex {
    fn upsampled_class_sums(logits: FlexTensor, grid: Arc<LabelGrid>) -> FlexTensor {
        let shape: Vec<usize> = (0..5).map(|i| logits.shape()[i]).collect();
        assert_eq!(shape, grid.up.coarse, "logits do not match the label grid");
        let logits = contiguous(&logits);
        let stats = grid.stats(slice_f32(&logits));
        FlexTensor::from_data(TensorData::new(stats, vec![3, grid.up.coarse[1]]))
    }
}

impl UpsampledSumsGrad for Flex {
    fn upsampled_class_sums_grad(
        logits: FlexTensor,
        grad: FlexTensor,
        grid: &LabelGrid,
    ) -> FlexTensor {
        let (logits, grad) = (contiguous(&logits), contiguous(&grad));
        let g = grid.stats_backward(slice_f32(&logits), slice_f32(&grad));
        FlexTensor::from_data(TensorData::new(g, grid.up.coarse.to_vec()))
    }
}

/// The backward step recorded by the autodiff implementation.
#[derive(Debug)]
struct UpsampledSumsBackward;

impl<B: UpsampledSumsGrad> Backward<B, 1> for UpsampledSumsBackward {
    /// The checkpointed logits and the labels.
    type State = (NodeId, Arc<LabelGrid>);

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        let [node_logits] = ops.parents;
        let grad = grads.consume::<B>(&ops.node);
        let (logits_state, grid) = ops.state;
        let logits = checkpointer.retrieve_node_output::<B::FloatTensorPrimitive>(logits_state);
        if let Some(node) = node_logits {
            grads.register::<B>(node.id, B::upsampled_class_sums_grad(logits, grad, &grid));
        }
    }
}

impl<B: UpsampledSumsBackend + UpsampledSumsGrad, C: CheckpointStrategy> UpsampledSumsBackend
    for Autodiff<B, C>
{
    fn upsampled_class_sums(logits: FloatTensor<Self>, grid: Arc<LabelGrid>) -> FloatTensor<Self> {
        match UpsampledSumsBackward
            .prepare::<C>([logits.node()])
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let state = prep.checkpoint(&logits);
                let out = B::upsampled_class_sums(logits.into_primitive(), grid.clone());
                prep.finish((state, grid), out)
            }
            OpsKind::UnTracked(prep) => {
                prep.finish(B::upsampled_class_sums(logits.into_primitive(), grid))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use burn::tensor::Distribution;

    use super::*;

    /// Random logits on a 3x2x4 model grid of 4 classes, upsampled 2x or 4x against random labels with some
    /// ignored voxels, batch 2.
    fn case(factor: usize, device: &Device) -> (Tensor<5>, SscTarget) {
        let [b, c, x, y, z] = [2, 4, 3, 2, 4];
        let logits = Tensor::<5>::random([b, c, x, y, z], Distribution::Normal(0.0, 2.0), device);
        let n = b * x * y * z * factor.pow(3);
        let labels: Vec<u8> = (0..n)
            .map(|i| match (i * 7919 + i / 13) % 11 {
                10 => IGNORE_LABEL,
                k => (k % c) as u8,
            })
            .collect();
        let target =
            SscTarget::from_labels(&labels, [b, x * factor, y * factor, z * factor], c).unwrap();
        (logits, target)
    }

    fn values(t: Tensor<1>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * (1.0 + y.abs()),
                "{what}[{i}]: fused {x}, composed {y}"
            );
        }
    }

    /// A weighted sum of the three statistics, so that every one of them carries gradient.
    fn scalar(stats: &ClassSums) -> Tensor<1> {
        let c = stats.predicted.dims()[0];
        let device = stats.predicted.device();
        let w = |s: f32| {
            Tensor::<1>::from_data(
                TensorData::new((0..c).map(|i| s * (1.0 + i as f32)).collect(), [c]),
                &device,
            )
        };
        (stats.log_likelihood.clone() * w(0.3)).sum()
            + (stats.true_positive.clone() * w(-0.7)).sum()
            + (stats.predicted.clone() * w(0.2)).sum()
    }

    /// The fused sums and their gradients equal the composed upsample + softmax ones, for 2x and 4x.
    #[test]
    fn fused_matches_composed_forward_and_backward() {
        let device = Device::flex().autodiff();
        for factor in [2, 4] {
            let (logits, target) = case(factor, &device);
            let fused_in = logits.clone().require_grad();
            let composed_in = logits.require_grad();
            let fused = ClassSums::of_upsampled(fused_in.clone(), factor, &target);
            let composed =
                ClassSums::of_logits(upsample_trilinear(composed_in.clone(), factor), &target);
            for (a, b, what) in [
                (
                    &fused.log_likelihood,
                    &composed.log_likelihood,
                    "log_likelihood",
                ),
                (
                    &fused.true_positive,
                    &composed.true_positive,
                    "true_positive",
                ),
                (&fused.predicted, &composed.predicted, "predicted"),
            ] {
                assert_close(&values(a.clone()), &values(b.clone()), 1e-5, what);
            }
            let g_fused = fused_in.grad(&scalar(&fused).backward()).unwrap();
            let g_composed = composed_in.grad(&scalar(&composed).backward()).unwrap();
            assert_close(
                &g_fused.into_data().try_to_vec::<f32>().unwrap(),
                &g_composed.into_data().try_to_vec::<f32>().unwrap(),
                1e-4,
                "gradient",
            );
        }
    }

    /// Central differences of the scalar in a few logits agree with the fused gradient.
    #[test]
    fn fused_gradient_matches_finite_differences() {
        let device = Device::flex().autodiff();
        let (logits, target) = case(2, &device);
        let base: Vec<f32> = logits.clone().into_data().try_to_vec().unwrap();
        let dims = logits.dims();
        let at = |v: &[f32]| -> f64 {
            let t = Tensor::<5>::from_data(TensorData::new(v.to_vec(), dims), &device);
            f64::from(scalar(&ClassSums::of_upsampled(t, 2, &target)).into_scalar::<f32>())
        };
        let input = logits.require_grad();
        let grad: Vec<f32> = input
            .grad(&scalar(&ClassSums::of_upsampled(input.clone(), 2, &target)).backward())
            .unwrap()
            .into_data()
            .try_to_vec()
            .unwrap();
        let h = 1e-2f32;
        for i in [0, 5, 17, 40, 95, base.len() - 1] {
            let (mut plus, mut minus) = (base.clone(), base.clone());
            plus[i] += h;
            minus[i] -= h;
            let numeric = (at(&plus) - at(&minus)) / (2.0 * f64::from(h));
            assert!(
                (numeric - f64::from(grad[i])).abs() < 2e-2 * (1.0 + numeric.abs()),
                "logit {i}: numeric {numeric}, fused {}",
                grad[i]
            );
        }
    }

    /// Forward and backward give the same bits on 1 and 2 threads.
    #[test]
    fn fused_is_bit_identical_across_thread_counts() {
        let device = Device::flex().autodiff();
        let (logits, target) = case(4, &device);
        let run = |threads: usize| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| {
                    let input = logits.clone().require_grad();
                    let stats = ClassSums::of_upsampled(input.clone(), 4, &target);
                    let value = scalar(&stats);
                    let grad = input.grad(&value.backward()).unwrap();
                    (
                        values(stats.predicted),
                        grad.into_data().try_to_vec::<f32>().unwrap(),
                    )
                })
        };
        assert_eq!(run(1), run(2));
    }
}
