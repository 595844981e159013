//! Parameter and MAC counts per module (`monomrn stats`), and the MS-GRU's actual sparse MACs on a scene.
//!
//! Parameters are the trainable tensors only (Burn's `num_params` also counts batch-norm running statistics,
//! which are buffers; PyTorch and the paper do not count them). MACs are multiply-accumulates of the
//! convolutions and linear layers of one forward pass of one sample, computed from each layer's weight shape
//! times the number of output positions (for a transposed conv: input positions); gathers, norms and
//! activations are not counted (the usual convention of MAC counters such as `thop`). The MS-GRU's sparse MACs
//! are the rulebook pair counts of ssc-sparse times the channel products, on the active set of a given mask.

use std::sync::Arc;

use burn::module::{Module, ModuleVisitor};
use burn::nn::Linear;
use burn::nn::conv::{Conv2d, Conv3d, ConvTranspose3d};
use burn::prelude::*;
use serde::Serialize;
use ssc_sparse::{ActiveSet, Rulebook};

use super::aic::{AicModule, BottleneckAic};
use super::coarse::MsscHead;
use super::depth::DepthHead;
use super::encoder::{ImageEncoder, ResidualBlock};
use super::mrn::ReadoutHead;
use super::ms_gru::{GRU_KERNEL, MsGru};
use super::network::MonoMrn;
use crate::config::ConvKind;

/// Calls `f(path, tensor)` for every trainable float tensor of a module (batch-norm running statistics, which
/// are buffers, are skipped). The path is the field path, e.g. `coarse.net.block1.0.modulation.weight`.
pub fn for_each_trainable<M: Module>(module: &M, f: impl FnMut(&str, &dyn TensorInfo)) {
    struct Walker<F> {
        path: Vec<String>,
        f: F,
    }
    impl<F: FnMut(&str, &dyn TensorInfo)> ModuleVisitor for Walker<F> {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &burn::module::Param<Tensor<D>>) {
            if matches!(
                self.path.last().map(String::as_str),
                Some("running_mean" | "running_var")
            ) {
                return;
            }
            let t = param.val();
            (self.f)(&self.path.join("."), &t);
        }
    }
    module.visit(&mut Walker {
        path: Vec::new(),
        f,
    });
}

/// What [`for_each_trainable`] passes: element count and, on an autodiff device, the gradient's absolute sum.
pub trait TensorInfo {
    /// Number of elements.
    fn num_elements(&self) -> usize;
    /// Sum of |gradient| in `grads`, `None` when the tensor has no gradient there.
    fn grad_abs_sum(&self, grads: &burn::tensor::Gradients) -> Option<f32>;
    /// The gradient in `grads`, flattened, `None` when the tensor has none there (backends compared value by
    /// value).
    fn grad_values(&self, grads: &burn::tensor::Gradients) -> Option<Vec<f32>>;
}

impl<const D: usize> TensorInfo for Tensor<D> {
    fn num_elements(&self) -> usize {
        self.shape().num_elements()
    }
    fn grad_abs_sum(&self, grads: &burn::tensor::Gradients) -> Option<f32> {
        self.grad(grads).map(|g| g.abs().sum().into_scalar::<f32>())
    }
    fn grad_values(&self, grads: &burn::tensor::Gradients) -> Option<Vec<f32>> {
        self.grad(grads)
            .and_then(|g| g.into_data().convert::<f32>().try_into_vec::<f32>().ok())
    }
}

/// Trainable parameters of a module (batch-norm running statistics excluded).
pub fn trainable_params<M: Module>(module: &M) -> usize {
    let mut count = 0;
    for_each_trainable(module, |_, t| count += t.num_elements());
    count
}

/// One row of the stats table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModuleCost {
    /// Module name (a field path of [`MonoMrn`]).
    pub name: String,
    /// Trainable parameters.
    pub params: usize,
    /// Dense MACs of one forward pass of one sample (all iterations).
    pub macs: u64,
}

/// The MS-GRU's numbers (paper Table 5).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GruCost {
    /// Trainable parameters of all GRU cells (tied: one cell).
    pub params: usize,
    /// Dense MACs of one iteration on the whole model grid.
    pub dense_macs_per_iteration: u64,
    /// Rulebook MACs of one iteration on the scene's mask (`None` without a scene).
    pub sparse_macs_per_iteration: Option<u64>,
    /// Voxels of the model grid.
    pub grid_voxels: usize,
    /// |A|: voxels in the mask.
    pub active_voxels: Option<usize>,
    /// |D(A)| (mixed) or |A| (submanifold-only): outputs of the candidate conv.
    pub candidate_voxels: Option<usize>,
    /// Iterations of the config.
    pub iterations: usize,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelCost {
    /// Trainable parameters of the model.
    pub total_params: usize,
    /// Dense MACs of one forward pass (dense GRU).
    pub total_dense_macs: u64,
    /// MACs of one forward pass with the MS-GRU's sparse MACs on the scene (`None` without a scene).
    pub total_sparse_macs: Option<u64>,
    /// MS-GRU.
    pub gru: GruCost,
    /// Per module.
    pub modules: Vec<ModuleCost>,
}

fn conv2d(c: &Conv2d, hw: [usize; 2]) -> u64 {
    c.weight.shape().num_elements() as u64 * (hw[0] * hw[1]) as u64
}

fn conv3d(c: &Conv3d, voxels: usize) -> u64 {
    c.weight.shape().num_elements() as u64 * voxels as u64
}

fn deconv3d(c: &ConvTranspose3d, input_voxels: usize) -> u64 {
    c.weight.shape().num_elements() as u64 * input_voxels as u64
}

fn linear(l: &Linear) -> u64 {
    l.weight.shape().num_elements() as u64
}

/// Output length of a stride-2 conv with padding k/2 (and of the 3x3/s2/p1 max pool): `(n - 1) / 2 + 1`.
fn half(n: usize) -> usize {
    n.saturating_sub(1) / 2 + 1
}

fn block_macs(b: &ResidualBlock, in_hw: [usize; 2], out_hw: [usize; 2]) -> u64 {
    let first = if b.conv3.is_some() { in_hw } else { out_hw };
    conv2d(&b.conv1, first)
        + conv2d(&b.conv2, out_hw)
        + b.conv3.as_ref().map_or(0, |c| conv2d(c, out_hw))
        + b.downsample.as_ref().map_or(0, |d| conv2d(&d.conv, out_hw))
}

/// (backbone MACs, decoder MACs, stage-1 size) of an encoder on an `[H, W]` image.
fn encoder_macs(e: &ImageEncoder, image_hw: [usize; 2]) -> (u64, u64, [usize; 2]) {
    let f = e.input_downsample;
    let hw = [image_hw[0] / f, image_hw[1] / f];
    let r = &e.backbone;
    let c1 = hw.map(half);
    let mut macs = conv2d(&r.conv1, c1);
    let mut cur = c1.map(half);
    let mut sizes = Vec::new();
    for (i, layer) in [&r.layer1, &r.layer2, &r.layer3, &r.layer4]
        .into_iter()
        .enumerate()
    {
        for (j, b) in layer.iter().enumerate() {
            let out = if i > 0 && j == 0 { cur.map(half) } else { cur };
            macs += block_macs(b, cur, out);
            cur = out;
        }
        sizes.push(cur);
    }
    let d = &e.decoder;
    let mut dec: u64 = d
        .lateral
        .iter()
        .zip(&sizes)
        .map(|(l, &s)| conv2d(l, s))
        .sum();
    dec += conv2d(&d.output, sizes[0]);
    (macs, dec, sizes[0])
}

fn aic_macs(a: &AicModule, voxels: usize) -> u64 {
    conv3d(&a.modulation, voxels)
        + [&a.conv_first, &a.conv_middle, &a.conv_last]
            .into_iter()
            .flat_map(|v| v.iter())
            .map(|c| conv3d(c, voxels))
            .sum::<u64>()
}

fn bottleneck_macs(b: &BottleneckAic, voxels: usize) -> u64 {
    conv3d(&b.reduce, voxels)
        + aic_macs(&b.aic, voxels)
        + conv3d(&b.expand, voxels)
        + b.shortcut.as_ref().map_or(0, |s| conv3d(s, voxels))
}

fn half3(d: [usize; 3]) -> [usize; 3] {
    d.map(half)
}

fn vol(d: [usize; 3]) -> usize {
    d.iter().product()
}

/// Sparse MACs of one MS-GRU iteration on `occupancy` (model grid, C order), via ssc-sparse's rulebooks.
///
/// # Errors
/// ssc-sparse's error when the set or rulebook cannot be built.
pub fn gru_sparse_macs(
    model: &MonoMrn,
    occupancy: &[bool],
) -> Result<(u64, usize, usize), ssc_sparse::SparseError> {
    let c = model.config();
    let a = Arc::new(ActiveSet::from_mask(occupancy, 1, c.grid.dims)?);
    let (h, x) = (c.mrn.hidden_channels, c.mrn.input_channels);
    let cin = h + x;
    let sub = Rulebook::submanifold(&a, GRU_KERNEL)?;
    let gates = sub.mac_count(cin, 2 * h).sparse;
    let (cand, outputs) = match c.mrn.conv() {
        ConvKind::SubmanifoldOnly => (sub.mac_count(cin, h).sparse, a.len()),
        ConvKind::Mixed => {
            let reg = Rulebook::regular(&a, GRU_KERNEL)?;
            (reg.mac_count(cin, h).sparse, reg.output_len())
        }
    };
    Ok((gates + cand, a.len(), outputs))
}

/// MACs of one run of each part of the model on one sample: the units that `bench model --parts` times alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct PartMacs {
    /// Image encoder: backbone and decoder.
    pub encoder: u64,
    /// Coarse 3D network.
    pub coarse: u64,
    /// One read of the coarse MSSC head.
    pub head: u64,
    /// The MRN's input bottleneck AIC (0 without an MRN).
    pub input_aic: u64,
    /// One dense GRU iteration on the whole model grid (0 without an MRN).
    pub gru_step_dense: u64,
    /// One run of the mask updater's convolutions (0 without one).
    pub mask_updater: u64,
}

fn head_macs(h: &MsscHead, voxels: usize) -> u64 {
    conv3d(&h.fc1, voxels) + conv3d(&h.fc2, voxels)
}

/// Reads per forward pass of the coarse MSSC head and of the MRN's own or correction head: the coarse head reads
/// y0, and every y_t too unless the MRN has a head of its own.
pub fn head_reads(model: &MonoMrn) -> (u64, u64) {
    let Some(mrn) = &model.mrn else {
        return (1, 0);
    };
    let iters = model.config().mrn.iterations as u64;
    match mrn.head {
        None => (1 + iters, 0),
        Some(ReadoutHead::Own(_)) => (1, iters),
        Some(ReadoutHead::Corrected(_)) => (1 + iters, iters),
    }
}

/// [`PartMacs`] of `model`.
pub fn part_macs(model: &MonoMrn) -> PartMacs {
    let c = model.config();
    let [iw, ih] = c.dataset.image_size;
    let n = vol(c.grid.dims);
    let (backbone, decoder, _) = encoder_macs(&model.coarse.encoder, [ih, iw]);
    let cn = &model.coarse.net;
    let d2 = half3(c.grid.dims);
    let d4 = half3(d2);
    let coarse = conv3d(&cn.stem.conv, n)
        + conv3d(&cn.down1.conv, vol(d2))
        + cn.block1.iter().map(|m| aic_macs(m, vol(d2))).sum::<u64>()
        + linear(&cn.attention.squeeze)
        + linear(&cn.attention.excite)
        + conv3d(&cn.down2.conv, vol(d4))
        + cn.block2.iter().map(|m| aic_macs(m, vol(d4))).sum::<u64>()
        + deconv3d(&cn.up1.deconv, vol(d4))
        + deconv3d(&cn.up2.deconv, vol(d2))
        + conv3d(&cn.to_hidden, n);
    let mrn = model.mrn.as_ref();
    PartMacs {
        encoder: backbone + decoder,
        coarse,
        head: head_macs(&model.coarse.head, n),
        input_aic: mrn.map_or(0, |m| bottleneck_macs(&m.input, n)),
        gru_step_dense: mrn
            .and_then(|m| m.grus.first())
            .map_or(0, |g| g.dense_macs(n)),
        mask_updater: mrn
            .and_then(|m| m.mask_updater.as_ref())
            .map_or(0, |u| conv3d(&u.conv1, n) + conv3d(&u.conv2, vol(d2))),
    }
}

/// Parameters and MACs of `model` for one sample; with `occupancy` (a model-grid mask, C order) the MS-GRU's
/// rulebook MACs on it as well.
///
/// # Errors
/// As [`gru_sparse_macs`].
pub fn model_cost(
    model: &MonoMrn,
    occupancy: Option<&[bool]>,
) -> Result<ModelCost, ssc_sparse::SparseError> {
    let c = model.config();
    let [iw, ih] = c.dataset.image_size;
    let n = vol(c.grid.dims);
    let iters = c.mrn.iterations as u64;
    let (backbone, decoder, s1) = encoder_macs(&model.coarse.encoder, [ih, iw]);
    let mut modules = vec![
        ModuleCost {
            name: "encoder.backbone".into(),
            params: trainable_params(&model.coarse.encoder.backbone),
            macs: backbone,
        },
        ModuleCost {
            name: "encoder.decoder".into(),
            params: trainable_params(&model.coarse.encoder.decoder),
            macs: decoder,
        },
    ];
    let depth_head_macs = |d: &DepthHead, cells| conv2d(&d.conv1, cells) + conv2d(&d.conv2, cells);
    if let Some(d) = &model.coarse.depth_head {
        modules.push(ModuleCost {
            name: "depth_head".into(),
            params: trainable_params(d),
            macs: depth_head_macs(d, s1),
        });
    }
    // The frozen depth stage runs a whole encoder of its own on every image.
    if let Some(d) = &model.coarse.depth_stage {
        let (backbone, decoder, cells) = encoder_macs(&d.encoder, [ih, iw]);
        modules.push(ModuleCost {
            name: "depth_stage".into(),
            params: trainable_params(d),
            macs: backbone + decoder + depth_head_macs(&d.head, cells),
        });
    }
    let once = part_macs(model);
    modules.push(ModuleCost {
        name: "coarse".into(),
        params: trainable_params(&model.coarse.net),
        macs: once.coarse,
    });
    let mrn = model.mrn.as_ref();
    let (coarse_head_reads, mrn_head_reads) = head_reads(model);
    modules.push(ModuleCost {
        name: "head".into(),
        params: trainable_params(&model.coarse.head),
        macs: once.head * coarse_head_reads,
    });
    if let Some(ReadoutHead::Own(h) | ReadoutHead::Corrected(h)) = mrn.and_then(|m| m.head.as_ref())
    {
        modules.push(ModuleCost {
            name: "mrn_head".into(),
            params: trainable_params(h),
            macs: head_macs(h, n) * mrn_head_reads,
        });
    }
    if let Some(b) = mrn.map(|m| &m.input) {
        modules.push(ModuleCost {
            name: "input_aic".into(),
            params: trainable_params(b),
            macs: once.input_aic,
        });
    }
    let grus: &[MsGru] = mrn.map_or(&[], |m| &m.grus);
    let gru_params: usize = grus.iter().map(trainable_params).sum();
    let dense_per_iter = once.gru_step_dense;
    modules.push(ModuleCost {
        name: "grus".into(),
        params: gru_params,
        macs: dense_per_iter * iters,
    });
    if let Some(u) = mrn.and_then(|m| m.mask_updater.as_ref()) {
        modules.push(ModuleCost {
            name: "mask_updater".into(),
            params: trainable_params(u),
            // Once per iteration, and once more for m0 without Eq. 7's initialisation.
            macs: once.mask_updater * (iters + u64::from(!c.mask.init)),
        });
    }
    let sparse = match (occupancy, grus.is_empty()) {
        (Some(occ), false) => Some(gru_sparse_macs(model, occ)?),
        _ => None,
    };
    let total_dense_macs: u64 = modules.iter().map(|m| m.macs).sum();
    let gru = GruCost {
        params: gru_params,
        dense_macs_per_iteration: dense_per_iter,
        sparse_macs_per_iteration: sparse.map(|s| s.0),
        grid_voxels: n,
        active_voxels: sparse.map(|s| s.1),
        candidate_voxels: sparse.map(|s| s.2),
        iterations: c.mrn.iterations,
    };
    Ok(ModelCost {
        total_params: trainable_params(model),
        total_dense_macs,
        total_sparse_macs: sparse.map(|s| total_dense_macs - dense_per_iter * iters + s.0 * iters),
        gru,
        modules,
    })
}

/// Occupancy of the model grid from one sample's labels at the evaluation resolution (C order over the eval
/// grid), pooled by [`crate::loss::GridOccupancy`]'s rule.
///
/// # Panics
/// If `labels.len()` is not the evaluation grid's size (a caller bug; check the file first).
pub fn occupancy_from_labels(labels: &[u8], model_dims: [usize; 3], factor: usize) -> Vec<bool> {
    let [x, y, z] = model_dims.map(|d| d * factor);
    crate::loss::GridOccupancy::from_labels(labels, [1, x, y, z], factor)
        .expect("labels must cover the evaluation grid")
        .occupied
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::MonoMrnConfig;

    fn load(name: &str) -> MonoMrnConfig {
        let p = std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs"))
            .join(name);
        MonoMrnConfig::load(&p).unwrap()
    }

    /// The paper's NYU GRU (Table 5): 1.33 M parameters (1,327,104 weights + 192 biases) and 171.99 GMACs per
    /// dense iteration, in the paper's model as printed and in the recommended preset (whose departures are
    /// not in the GRU); one active voxel costs 1 x 256 x 128 (gates) + 27 x 256 x 64 (candidate) MACs.
    #[test]
    fn nyu_gru_matches_the_paper() {
        for preset in ["nyu-paper.toml", "nyu.toml"] {
            nyu_gru_of(preset);
        }
    }

    fn nyu_gru_of(preset: &str) {
        let device = Device::flex();
        let model = MonoMrn::init(&load(preset), &device);
        let mut occ = vec![false; 60 * 36 * 60];
        occ[(30 * 36 + 18) * 60 + 30] = true;
        let s = model_cost(&model, Some(&occ)).unwrap();
        assert_eq!(s.gru.params, 1_327_296);
        assert_eq!(s.gru.dense_macs_per_iteration, 171_992_678_400);
        assert_eq!(
            s.gru.sparse_macs_per_iteration,
            Some(256 * 128 + 27 * 256 * 64)
        );
        assert_eq!(s.gru.candidate_voxels, Some(27));
        assert_eq!(
            s.total_params,
            s.modules.iter().map(|m| m.params).sum::<usize>()
        );
        assert!(
            s.total_params > 23_508_032,
            "the ResNet-50 trunk alone has 23.5 M"
        );
    }

    /// A 2x2x2 model grid at factor 2: labels 0 and 255 leave a voxel empty, any class fills it.
    #[test]
    fn occupancy_pools_labels() {
        let mut labels = vec![0u8; 64];
        labels[0] = 255;
        labels[63] = 3; // eval [3, 3, 3] -> model [1, 1, 1]
        let occ = occupancy_from_labels(&labels, [2, 2, 2], 2);
        assert_eq!(
            occ,
            vec![false, false, false, false, false, false, false, true]
        );
    }
}
