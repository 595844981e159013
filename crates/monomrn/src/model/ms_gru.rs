//! Masked Sparse GRU (MS-GRU), MonoMRN Sec. 3.3.1, Eqs. 1-4, with its dense counterparts.
//!
//! With `A` the active set of `m_{t-1}` and `D(A)` its dilation by the 3x3x3 kernel (docs/design.md §4):
//! `z, r = sigmoid(SubConv_A([m h, m x]))`; `h' = tanh(SConv_{A -> D(A)}([r h, m x]))`;
//! on `A`: `h_t = (1 - z) h_{t-1} + z h'`; on `D(A) \ A`: `h_t = h'` ([`GrowRule::Candidate`]) or `h_{t-1}`
//! ([`GrowRule::Keep`]); elsewhere `h_t = h_{t-1}`. With [`ConvKind::SubmanifoldOnly`] the candidate is a
//! submanifold conv too and nothing outside `A` changes. [`GruKind::Dense`] evaluates Eq. 1-4 literally at every
//! voxel with dense convolutions (inputs still multiplied by the mask); [`GruKind::Standard`], Table 5's "GRU"
//! row, is the standard conv-GRU: dense, and no mask at all.
//!
//! The two gates are one fused conv with `2 * hidden` outputs; the weights are plain Burn `Conv3d`s
//! (`[cout, cin, 3, 3, 3]`), so the dense and sparse paths share them exactly. The sparse path runs on
//! `ssc_sparse` (fast CPU kernels on Flex, composed Burn ops elsewhere) through its functional
//! [`sparse_conv3d`], the op that `ssc_sparse::SubmConv3d` and `SparseConv3d` also wrap. Those modules are not
//! used here because each fixes its rulebook kind, while one candidate weight must serve the dense
//! convolution, the regular rulebook (`conv = mixed`) and the submanifold one (`conv = submanifold-only`), with
//! the rulebooks of a step built once and shared by both convolutions. Paper size: hidden 64, input 192:
//! `27 * 256 * (128 + 64) = 1,327,104` weights.

use std::sync::Arc;

use burn::nn::PaddingConfig3d;
use burn::nn::conv::{Conv3d, Conv3dConfig};
use burn::prelude::*;
use burn::tensor::IndexingUpdateOp;
use burn::tensor::activation::{sigmoid, tanh};
use ssc_sparse::{
    Rulebook, SparseTensor, active_set_from_mask, index_tensor, offset_major, sparse_conv3d,
};

use super::conv::conv3d;
use crate::config::{ConvKind, GrowRule, GruKind};

/// Cubic kernel of the GRU convolutions (3x3x3: the paper's 81 = 3 x 27 weight taps per channel pair).
pub const GRU_KERNEL: usize = 3;

/// One GRU cell's weights.
#[derive(Module, Debug)]
pub struct MsGru {
    /// Fused update and reset gates: `[2 hidden, hidden + input, 3, 3, 3]` (output channels `0..hidden` = z).
    pub gates: Conv3d,
    /// Candidate state: `[hidden, hidden + input, 3, 3, 3]`.
    pub candidate: Conv3d,
}

/// Operation counts of one step (for `monomrn stats` and the benchmarks).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GruStepCost {
    /// Active voxels |A| over the batch.
    pub active: usize,
    /// Output voxels of the candidate conv (|D(A)| for `mixed`, |A| otherwise; all voxels when dense).
    pub candidate_outputs: usize,
    /// MACs actually performed (rulebook pairs x channels; the dense grid when dense).
    pub macs: u64,
    /// MACs of the same step run densely over the whole grid.
    pub dense_macs: u64,
    /// Wall time of the step, measured around the step by [`crate::model::Mrn::forward`] (zero from
    /// [`MsGru::forward`] itself). Flex executes eagerly, so it is the step's compute time there; on
    /// asynchronous backends it is only the queueing time.
    pub elapsed: std::time::Duration,
}

/// The options a step needs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StepOptions {
    /// Dense or masked-sparse.
    pub gru: GruKind,
    /// Submanifold-only or mixed.
    pub conv: ConvKind,
    /// Rule for `D(A) \ A`.
    pub grow: GrowRule,
}

/// An [`MsGru`] cell with `hidden` state channels and `input` input channels.
#[derive(Config, Debug)]
pub struct MsGruConfig {
    /// Channels of the hidden state h.
    pub hidden: usize,
    /// Channels of the input x.
    pub input: usize,
}

impl MsGruConfig {
    /// A randomly initialised cell.
    pub fn init(&self, device: &Device) -> MsGru {
        let (hidden, input) = (self.hidden, self.input);
        let conv = |cout| {
            Conv3dConfig::new([hidden + input, cout], [GRU_KERNEL; 3])
                .with_padding(PaddingConfig3d::Explicit(1, 1, 1))
                .init(device)
        };
        MsGru {
            gates: conv(2 * hidden),
            candidate: conv(hidden),
        }
    }
}

impl MsGru {
    /// Hidden channels.
    pub fn hidden(&self) -> usize {
        self.candidate.weight.dims()[0]
    }

    /// Dense MACs of one step on `voxels` voxels: `voxels * 27 * (h + x) * 3h`.
    pub fn dense_macs(&self, voxels: usize) -> u64 {
        let [c2h, cin, k, _, _] = self.gates.weight.dims();
        let ch = self.hidden();
        voxels as u64 * (k * k * k) as u64 * cin as u64 * (c2h + ch) as u64
    }

    fn conv_sparse(conv: &Conv3d, x: Tensor<2>, rulebook: &Arc<Rulebook>) -> Tensor<2> {
        sparse_conv3d(
            x,
            offset_major(conv.weight.val()),
            conv.bias.as_ref().map(|b| b.val()),
            rulebook,
        )
    }

    /// One recurrent step.
    ///
    /// # Shapes
    /// `x`: `[b, input, X, Y, Z]`, `h`: `[b, hidden, X, Y, Z]`, `mask`: `[b, 1, X, Y, Z]` -> `h_t` like `h`.
    ///
    /// # Panics
    /// If a rulebook cannot be built (more than 2^32 pairs).
    pub fn forward(
        &self,
        x: Tensor<5>,
        h: Tensor<5>,
        mask: Tensor<5, Bool>,
        options: StepOptions,
    ) -> (Tensor<5>, GruStepCost) {
        match options.gru {
            GruKind::Standard => self.forward_dense(x, h, None),
            GruKind::Dense => self.forward_dense(x, h, Some(mask)),
            GruKind::MaskedSparse => self.forward_sparse(x, h, mask, options),
        }
    }

    /// Eqs. 1-4 with dense convolutions, the inputs multiplied by `mask` when there is one (without, the
    /// standard conv-GRU).
    fn forward_dense(
        &self,
        x: Tensor<5>,
        h: Tensor<5>,
        mask: Option<Tensor<5, Bool>>,
    ) -> (Tensor<5>, GruStepCost) {
        let [b, ch, dx, dy, dz] = h.dims();
        let (mh, mx) = match mask {
            Some(mask) => {
                let m = mask.float();
                (h.clone() * m.clone(), x * m)
            }
            None => (h.clone(), x),
        };
        let zr = sigmoid(conv3d(&self.gates, Tensor::cat(vec![mh, mx.clone()], 1)));
        let z = zr.clone().narrow(1, 0, ch);
        let r = zr.narrow(1, ch, ch);
        let cand = tanh(conv3d(
            &self.candidate,
            Tensor::cat(vec![r * h.clone(), mx], 1),
        ));
        let h_t = (z.clone().neg() + 1.0) * h + z * cand;
        let voxels = b * dx * dy * dz;
        let macs = self.dense_macs(voxels);
        (
            h_t,
            GruStepCost {
                active: voxels,
                candidate_outputs: voxels,
                macs,
                dense_macs: macs,
                elapsed: Default::default(),
            },
        )
    }

    fn forward_sparse(
        &self,
        x: Tensor<5>,
        h: Tensor<5>,
        mask: Tensor<5, Bool>,
        options: StepOptions,
    ) -> (Tensor<5>, GruStepCost) {
        let [b, ch, dx, dy, dz] = h.dims();
        let dense_macs = self.dense_macs(b * dx * dy * dz);
        let a = Arc::new(active_set_from_mask(&mask).expect("the mask is [B, 1, X, Y, Z]"));
        if a.is_empty() {
            return (
                h,
                GruStepCost {
                    dense_macs,
                    ..GruStepCost::default()
                },
            );
        }
        let h_a = SparseTensor::from_dense(h.clone(), a.clone())
            .expect("same grid")
            .into_features();
        let x_a = SparseTensor::from_dense(x, a.clone())
            .expect("same grid")
            .into_features();
        let sub = Rulebook::submanifold(&a, GRU_KERNEL).expect("submanifold rulebook");
        let zr = sigmoid(Self::conv_sparse(
            &self.gates,
            Tensor::cat(vec![h_a.clone(), x_a.clone()], 1),
            &sub,
        ));
        let z = zr.clone().narrow(1, 0, ch);
        let r = zr.narrow(1, ch, ch);
        let rx = Tensor::cat(vec![r * h_a.clone(), x_a], 1);
        let [cin, c2h] = [self.gates.weight.dims()[1], self.gates.weight.dims()[0]];
        let gate_macs = sub.mac_count(cin, c2h).sparse;
        let blend =
            |z: Tensor<2>, cand: Tensor<2>| (z.clone().neg() + 1.0) * h_a.clone() + z * cand;
        match options.conv {
            ConvKind::SubmanifoldOnly => {
                let cand = tanh(Self::conv_sparse(&self.candidate, rx, &sub));
                let h_new = blend(z, cand);
                let out = SparseTensor::new(a.clone(), h_new)
                    .expect("rows of A")
                    .scatter_onto(h)
                    .expect("grid");
                let macs = gate_macs + sub.mac_count(cin, ch).sparse;
                (
                    out,
                    GruStepCost {
                        active: a.len(),
                        candidate_outputs: a.len(),
                        macs,
                        dense_macs,
                        elapsed: Default::default(),
                    },
                )
            }
            ConvKind::Mixed => {
                let reg = Rulebook::regular(&a, GRU_KERNEL).expect("regular rulebook");
                let d_a = reg
                    .output_set()
                    .expect("regular rulebooks carry D(A)")
                    .clone();
                let cand = tanh(Self::conv_sparse(&self.candidate, rx, &reg));
                let macs = gate_macs + reg.mac_count(cin, ch).sparse;
                let stats = GruStepCost {
                    active: a.len(),
                    candidate_outputs: d_a.len(),
                    macs,
                    dense_macs,
                    elapsed: Default::default(),
                };
                let device = cand.device();
                let in_d = index_tensor(reg.input_positions_in_output(), &device);
                let cand_a = cand.clone().select(0, in_d.clone());
                let h_new_a = blend(z, cand_a.clone());
                let out = match options.grow {
                    GrowRule::Candidate => {
                        let on_d =
                            cand.select_assign(0, in_d, h_new_a - cand_a, IndexingUpdateOp::Add);
                        SparseTensor::new(d_a, on_d)
                            .expect("rows of D(A)")
                            .scatter_onto(h)
                    }
                    GrowRule::Keep => SparseTensor::new(a.clone(), h_new_a)
                        .expect("rows of A")
                        .scatter_onto(h),
                };
                (out.expect("same grid"), stats)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    fn max_abs_diff(a: Tensor<5>, b: Tensor<5>) -> f32 {
        (a - b).abs().max().into_scalar::<f32>()
    }

    fn inputs(device: &Device) -> (Tensor<5>, Tensor<5>) {
        let x = Tensor::<5>::random([2, 3, 4, 5, 3], Distribution::Normal(0.0, 1.0), device);
        let h = Tensor::<5>::random([2, 4, 4, 5, 3], Distribution::Uniform(-1.0, 1.0), device);
        (x, h)
    }

    /// With the mask all ones, A = D(A) = the whole grid, and every sparse variant equals the dense GRU.
    #[test]
    fn sparse_equals_dense_with_full_mask() {
        let device = Device::flex();
        device.seed(3);
        let gru = MsGruConfig::new(4, 3).init(&device);
        let (x, h) = inputs(&device);
        let mask = Tensor::<5, Bool>::from_data(
            TensorData::new(vec![true; 2 * 60], [2, 1, 4, 5, 3]),
            &device,
        );
        let dense = StepOptions {
            gru: GruKind::Dense,
            conv: ConvKind::Mixed,
            grow: GrowRule::Candidate,
        };
        let (want, _) = gru.forward(x.clone(), h.clone(), mask.clone(), dense);
        for conv in [ConvKind::Mixed, ConvKind::SubmanifoldOnly] {
            for grow in [GrowRule::Candidate, GrowRule::Keep] {
                let o = StepOptions {
                    gru: GruKind::MaskedSparse,
                    conv,
                    grow,
                };
                let (got, stats) = gru.forward(x.clone(), h.clone(), mask.clone(), o);
                assert!(max_abs_diff(got, want.clone()) < 1e-5, "{o:?}");
                assert_eq!(stats.active, 120);
            }
        }
    }

    /// A single active voxel: submanifold-only changes only that voxel; mixed with `candidate` changes its
    /// 3x3x3 neighbourhood (27 voxels when interior) and nothing else. Sparse MACs: gates 1 pair x 7 x 8,
    /// candidate 27 pairs x 7 x 4, against dense 60 x 27 x 7 x 12 per sample.
    #[test]
    fn sparse_updates_only_a_and_its_dilation() {
        let device = Device::flex();
        device.seed(5);
        let gru = MsGruConfig::new(4, 3).init(&device);
        let (x, h) = inputs(&device);
        let mut m = vec![false; 2 * 60];
        m[(5 + 2) * 3 + 1] = true; // sample 0, voxel [1, 2, 1]: (1 * 5 + 2) * 3 + 1
        let mask = Tensor::<5, Bool>::from_data(TensorData::new(m, [2, 1, 4, 5, 3]), &device);
        let changed = |o: StepOptions| {
            let (got, stats) = gru.forward(x.clone(), h.clone(), mask.clone(), o);
            let d = (got - h.clone())
                .abs()
                .sum_dim(1)
                .greater_elem(0.0)
                .int()
                .sum()
                .into_scalar::<i64>();
            (d, stats)
        };
        let (n, s) = changed(StepOptions {
            gru: GruKind::MaskedSparse,
            conv: ConvKind::SubmanifoldOnly,
            grow: GrowRule::Candidate,
        });
        assert_eq!((n, s.active, s.macs), (1, 1, 7 * 8 + 7 * 4));
        let (n, s) = changed(StepOptions {
            gru: GruKind::MaskedSparse,
            conv: ConvKind::Mixed,
            grow: GrowRule::Candidate,
        });
        assert_eq!(
            (n, s.candidate_outputs, s.macs),
            (27, 27, 7 * 8 + 27 * 7 * 4)
        );
        assert_eq!(s.dense_macs, 120 * 27 * 7 * 12);
        let (n, _) = changed(StepOptions {
            gru: GruKind::MaskedSparse,
            conv: ConvKind::Mixed,
            grow: GrowRule::Keep,
        });
        assert_eq!(n, 1);
    }

    /// Gradients reach both weight tensors through the sparse path.
    #[test]
    fn sparse_step_is_differentiable() {
        let device = Device::flex().autodiff();
        let gru = MsGruConfig::new(2, 2).init(&device);
        let x = Tensor::<5>::random([1, 2, 3, 3, 3], Distribution::Normal(0.0, 1.0), &device);
        let h = Tensor::<5>::zeros([1, 2, 3, 3, 3], &device);
        let mask = x.clone().narrow(1, 0, 1).greater_elem(0.0);
        let o = StepOptions {
            gru: GruKind::MaskedSparse,
            conv: ConvKind::Mixed,
            grow: GrowRule::Candidate,
        };
        let (h_t, _) = gru.forward(x, h, mask, o);
        let grads = h_t.sum().backward();
        for w in [&gru.gates.weight, &gru.candidate.weight] {
            let g = w.grad(&grads).expect("gradient");
            assert!(g.abs().sum().into_scalar::<f32>() > 0.0);
        }
    }

    /// Paper size: 27 * 256 * 192 = 1,327,104 weights (+ 192 biases) and 171.99 GMACs at 60x36x60.
    #[test]
    fn paper_size_counts() {
        let device = Device::flex();
        let gru = MsGruConfig::new(64, 192).init(&device);
        assert_eq!(gru.num_params(), 1_327_104 + 192);
        assert_eq!(gru.dense_macs(60 * 36 * 60), 171_992_678_400);
    }
}
