//! Burn modules: [`SubmConv3d`] (submanifold, outputs on the input sites) and [`SparseConv3d`]
//! (regular sparse, outputs on the dilated set `D(A)`), stride 1, cubic odd kernels.
//!
//! Weights use the layout of Burn's `Conv3d`, `[channels_out, channels_in, k, k, k]`, so a dense
//! and a sparse variant of the same network (the MS-GRU's `gru = dense | masked-sparse` switch)
//! load the same checkpoint; on the active sites both compute the same numbers.

use std::sync::Arc;

use burn::config::Config;
use burn::module::{Initializer, Module, Param};
use burn::tensor::{Device, Tensor};

use crate::error::SparseError;
use crate::ops::{ConvPath, sparse_conv3d_with};
use crate::rulebook::{Rulebook, RulebookKind, check_kernel_size};
use crate::sparse_tensor::SparseTensor;

/// PyTorch's and Burn's default convolution initialisation: Kaiming-uniform with gain
/// `1 / sqrt(3)`, i.e. `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` (torch.nn.Conv3d.reset_parameters).
const DEFAULT_GAIN: f64 = 0.577_350_269_189_625_8;

/// Config for [`SubmConv3d`]; build it with [`SubmConv3dConfig::init`].
#[derive(Config, Debug)]
pub struct SubmConv3dConfig {
    /// `[channels_in, channels_out]`. Fusing two convolutions of the same input (the MS-GRU's
    /// update and reset gates) is one convolution with `2 * hidden` output channels.
    pub channels: [usize; 2],
    /// Cubic kernel size; odd (1, 3 or 5).
    #[config(default = 3)]
    pub kernel_size: usize,
    /// Whether a bias is added.
    #[config(default = true)]
    pub bias: bool,
    /// Weight initialisation.
    #[config(default = "Initializer::KaimingUniform { gain: DEFAULT_GAIN, fan_out_only: false }")]
    pub initializer: Initializer,
}

/// Config for [`SparseConv3d`]; build it with [`SparseConv3dConfig::init`].
#[derive(Config, Debug)]
pub struct SparseConv3dConfig {
    /// `[channels_in, channels_out]`.
    pub channels: [usize; 2],
    /// Cubic kernel size; odd (1, 3 or 5).
    #[config(default = 3)]
    pub kernel_size: usize,
    /// Whether a bias is added.
    #[config(default = true)]
    pub bias: bool,
    /// Weight initialisation.
    #[config(default = "Initializer::KaimingUniform { gain: DEFAULT_GAIN, fan_out_only: false }")]
    pub initializer: Initializer,
}

/// Submanifold sparse convolution: outputs on exactly the input sites.
#[derive(Module, Debug)]
pub struct SubmConv3d {
    /// `[channels_out, channels_in, k, k, k]` (Burn `Conv3d` layout).
    pub weight: Param<Tensor<5>>,
    /// `[channels_out]`.
    pub bias: Option<Param<Tensor<1>>>,
    /// Cubic kernel size.
    pub kernel_size: usize,
}

/// Regular sparse convolution: outputs on `D(A)`, the input set dilated by the kernel.
#[derive(Module, Debug)]
pub struct SparseConv3d {
    /// `[channels_out, channels_in, k, k, k]` (Burn `Conv3d` layout).
    pub weight: Param<Tensor<5>>,
    /// `[channels_out]`.
    pub bias: Option<Param<Tensor<1>>>,
    /// Cubic kernel size.
    pub kernel_size: usize,
}

fn init_params(
    channels: [usize; 2],
    kernel_size: usize,
    bias: bool,
    initializer: &Initializer,
    device: &Device,
) -> (Param<Tensor<5>>, Option<Param<Tensor<1>>>) {
    let [cin, cout] = channels;
    let k3 = kernel_size.pow(3);
    let (fan_in, fan_out) = (cin * k3, cout * k3);
    let weight = initializer.init_with(
        [cout, cin, kernel_size, kernel_size, kernel_size],
        Some(fan_in),
        Some(fan_out),
        device,
    );
    let bias = bias.then(|| initializer.init_with([cout], Some(fan_in), Some(fan_out), device));
    (weight, bias)
}

macro_rules! config_impl {
    ($config:ident, $module:ident) => {
        impl $config {
            /// Checks the kernel size.
            ///
            /// # Errors
            /// [`SparseError::EvenKernel`] / [`SparseError::KernelTooLarge`].
            pub fn validate(&self) -> Result<(), SparseError> {
                check_kernel_size(self.kernel_size)
            }

            /// Builds the module with freshly initialised parameters.
            ///
            /// # Panics
            /// If [`Self::validate`] fails (call it where the config is loaded).
            pub fn init(&self, device: &Device) -> $module {
                if let Err(e) = self.validate() {
                    panic!("invalid {}: {e}", stringify!($config));
                }
                let (weight, bias) = init_params(
                    self.channels,
                    self.kernel_size,
                    self.bias,
                    &self.initializer,
                    device,
                );
                $module {
                    weight,
                    bias,
                    kernel_size: self.kernel_size,
                }
            }
        }

        impl $module {
            /// A module with the given parameters (e.g. copied from a dense `Conv3d`).
            ///
            /// # Shapes
            /// `weight`: `[cout, cin, k, k, k]`, `bias`: `[cout]`.
            ///
            /// # Panics
            /// If the kernel is not cubic and odd or the bias length is not `cout`.
            pub fn from_tensors(weight: Tensor<5>, bias: Option<Tensor<1>>) -> Self {
                let [cout, _, kx, ky, kz] = weight.dims();
                assert!(
                    kx == ky && ky == kz && kx % 2 == 1,
                    "kernel {kx}x{ky}x{kz} must be cubic and odd"
                );
                if let Some(b) = &bias {
                    assert_eq!(b.dims(), [cout], "bias must have {cout} elements");
                }
                Self {
                    weight: Param::from_tensor(weight),
                    bias: bias.map(Param::from_tensor),
                    kernel_size: kx,
                }
            }

            /// The weight in the kernels' offset-major layout `[K^3, cin, cout]`
            /// (differentiable view of [`Self::weight`]).
            pub fn kernel_weight(&self) -> Tensor<3> {
                offset_major(self.weight.val())
            }

            /// `[channels_in, channels_out]`.
            pub fn channels(&self) -> [usize; 2] {
                let [cout, cin, _, _, _] = self.weight.dims();
                [cin, cout]
            }

            fn apply(
                &self,
                x: &SparseTensor,
                rulebook: &Arc<Rulebook>,
                path: ConvPath,
            ) -> Tensor<2> {
                sparse_conv3d_with(
                    x.features().clone(),
                    self.kernel_weight(),
                    self.bias.as_ref().map(Param::val),
                    rulebook,
                    path,
                )
            }
        }
    };
}

config_impl!(SubmConv3dConfig, SubmConv3d);

/// A Burn `Conv3d` weight `[cout, cin, k, k, k]` in the kernels' offset-major layout `[k^3, cin, cout]`
/// (differentiable), so that a dense Burn convolution and the sparse kernels can share one weight.
pub fn offset_major(weight: Tensor<5>) -> Tensor<3> {
    let [cout, cin, k, _, _] = weight.dims();
    weight
        .permute([2, 3, 4, 1, 0])
        .reshape([k * k * k, cin, cout])
}
config_impl!(SparseConv3dConfig, SparseConv3d);

impl SubmConv3d {
    /// Convolves on the input sites, with the set's cached submanifold rulebook.
    ///
    /// # Shapes
    /// `x`: `[N, cin]` on `A` -> `[N, cout]` on `A`.
    ///
    /// # Panics
    /// If the rulebook cannot be built (more pairs than `u32` indices hold) or the channels differ.
    pub fn forward(&self, x: &SparseTensor) -> SparseTensor {
        let rulebook = Rulebook::submanifold(x.active(), self.kernel_size)
            .unwrap_or_else(|e| panic!("building the submanifold rulebook: {e}"));
        self.forward_with(x, &rulebook, ConvPath::Auto)
    }

    /// Convolves with a given submanifold rulebook of `x`'s set and implementation choice.
    ///
    /// # Shapes
    /// As [`Self::forward`].
    ///
    /// # Panics
    /// If the rulebook is not a submanifold rulebook of this kernel size for `x`'s set.
    pub fn forward_with(
        &self,
        x: &SparseTensor,
        rulebook: &Arc<Rulebook>,
        path: ConvPath,
    ) -> SparseTensor {
        assert_eq!(
            rulebook.kind(),
            RulebookKind::Submanifold,
            "SubmConv3d needs a submanifold rulebook"
        );
        assert_eq!(
            rulebook.kernel_size(),
            self.kernel_size,
            "rulebook kernel size"
        );
        let y = self.apply(x, rulebook, path);
        SparseTensor::new(x.active().clone(), y)
            .expect("a submanifold output has one row per input site")
    }
}

impl SparseConv3d {
    /// Convolves from `A` onto `D(A)`, with the set's cached regular rulebook; the output's set
    /// is [`Rulebook::output_set`] (and [`Rulebook::input_positions_in_output`] locates `A`).
    ///
    /// # Shapes
    /// `x`: `[|A|, cin]` -> `[|D(A)|, cout]`.
    ///
    /// # Panics
    /// If the rulebook cannot be built (more pairs than `u32` indices hold) or the channels differ.
    pub fn forward(&self, x: &SparseTensor) -> SparseTensor {
        let rulebook = Rulebook::regular(x.active(), self.kernel_size)
            .unwrap_or_else(|e| panic!("building the regular rulebook: {e}"));
        self.forward_with(x, &rulebook, ConvPath::Auto)
    }

    /// Convolves with a given regular rulebook of `x`'s set and implementation choice.
    ///
    /// # Shapes
    /// As [`Self::forward`].
    ///
    /// # Panics
    /// If the rulebook is not a regular rulebook of this kernel size for `x`'s set.
    pub fn forward_with(
        &self,
        x: &SparseTensor,
        rulebook: &Arc<Rulebook>,
        path: ConvPath,
    ) -> SparseTensor {
        assert_eq!(
            rulebook.kind(),
            RulebookKind::Regular,
            "SparseConv3d needs a regular rulebook"
        );
        assert_eq!(
            rulebook.kernel_size(),
            self.kernel_size,
            "rulebook kernel size"
        );
        let y = self.apply(x, rulebook, path);
        let output = rulebook
            .output_set()
            .expect("a regular rulebook carries D(A)")
            .clone();
        SparseTensor::new(output, y).expect("a regular output has one row per site of D(A)")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::active_set::IndexKind;
    use crate::testutil::random_set;

    /// One voxel with feature 1 and a 3x3x3 weight whose taps are their offset index
    /// (`w[0, 0, a, b, c] = 9a + 3b + c`), no bias: the submanifold output is the centre tap, 13;
    /// the regular output at the site `p = q - d` reads the input through offset `d`, i.e. the
    /// output at `q + (-1, -1, -1)` gets tap 26 and the one at `q + (1, 1, 1)` tap 0.
    #[test]
    fn one_voxel_hand_checked() {
        let device = Device::flex();
        let set = Arc::new(crate::ActiveSet::new(1, [3, 3, 3], vec![[0, 1, 1, 1]]).unwrap());
        let taps: Vec<f32> = (0..27).map(|i| i as f32).collect();
        let w = Tensor::<5>::from_data(
            burn::tensor::TensorData::new(taps, [1, 1, 3, 3, 3]),
            &device,
        );
        let x = SparseTensor::new(set.clone(), Tensor::<2>::ones([1, 1], &device)).unwrap();
        let subm = SubmConv3d::from_tensors(w.clone(), None).forward(&x);
        assert_eq!(
            subm.features().to_data().try_to_vec::<f32>().unwrap(),
            vec![13.0]
        );
        let regular = SparseConv3d::from_tensors(w, None).forward(&x);
        let out = regular.features().to_data().try_to_vec::<f32>().unwrap();
        assert_eq!(out.len(), 27);
        let at = |c: [i64; 4]| out[regular.active().find(c).unwrap() as usize];
        assert_eq!(at([0, 0, 0, 0]), 26.0);
        assert_eq!(at([0, 2, 2, 2]), 0.0);
        assert_eq!(at([0, 1, 1, 1]), 13.0);
    }

    #[test]
    fn config_validation_and_fused_gate_channels() {
        assert!(
            SubmConv3dConfig::new([4, 8])
                .with_kernel_size(2)
                .validate()
                .is_err()
        );
        assert!(
            SparseConv3dConfig::new([4, 8])
                .with_kernel_size(5)
                .validate()
                .is_ok()
        );
        let device = Device::flex();
        // Two gates of 8 hidden channels fused into one conv with 16 outputs.
        let gates = SubmConv3dConfig::new([12, 16]).init(&device);
        assert_eq!(gates.channels(), [12, 16]);
        let set = random_set(3, 1, [4, 4, 4], 0.3, IndexKind::Auto);
        let x =
            SparseTensor::new(set.clone(), Tensor::<2>::ones([set.len(), 12], &device)).unwrap();
        let y = gates.forward(&x);
        assert_eq!(y.features().dims(), [set.len(), 16]);
        let (z, r) = (
            y.features().clone().narrow(1, 0, 8),
            y.features().clone().narrow(1, 8, 8),
        );
        assert_eq!(z.dims(), r.dims());
    }
}
