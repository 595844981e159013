//! The differentiable sparse-convolution op on Burn tensors, with two implementations:
//!
//! - [`fast`]: a backend extension (`#[backend_extension(Flex, Autodiff)]`) whose forward and
//!   backward call the CPU kernels of [`crate::kernels`] directly on Flex's buffers;
//! - [`composed`]: Burn tensor ops only (per offset `select -> matmul -> select_assign`), which
//!   run and differentiate on any backend (wgpu, CUDA, ...).
//!
//! [`sparse_conv3d`] routes to the fast path when the tensors live on Flex (with or without
//! autodiff) in `f32`, to the composed path otherwise. [`dense`] is the dense counterpart, on the
//! same micro-kernel, for the model's dense convolutions (strided and transposed ones included).

mod autodiff;
pub mod composed;
pub mod dense;
pub mod fast;

use std::sync::Arc;

use burn::backend::DispatchDevice;
use burn::tensor::{DType, Tensor};

use crate::rulebook::Rulebook;

/// Which implementation [`sparse_conv3d_with`] uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ConvPath {
    /// The fast kernels on Flex `f32` tensors, the composed ops elsewhere.
    #[default]
    Auto,
    /// Always the composed Burn ops (any backend).
    Composed,
}

/// True when `x` lives on the Flex backend (autodiff or not) as `f32`, where the fast kernels run (these and
/// the workspace's other Flex extensions).
pub fn fast_path_available<const D: usize>(x: &Tensor<D>) -> bool {
    let device = x.device().inner();
    matches!(device.as_dispatch(), DispatchDevice::Flex(_)) && x.dtype() == DType::F32
}

/// True when a convolution's input, weight and bias can all go to the fast kernels: `x` on Flex as
/// `f32` ([`fast_path_available`]), the weight and the bias `f32` too.
fn conv_fast_path_available<const D: usize, const W: usize>(
    x: &Tensor<D>,
    weight: &Tensor<W>,
    bias: Option<&Tensor<1>>,
) -> bool {
    fast_path_available(x)
        && weight.dtype() == DType::F32
        && bias.is_none_or(|b| b.dtype() == DType::F32)
}

/// Sparse 3D convolution of feature rows through a rulebook, differentiable in all inputs.
///
/// # Shapes
/// `x`: `[rulebook.input_len(), cin]`, `weight`: `[K^3, cin, cout]` (offset-major, see
/// [`crate::rulebook`]), `bias`: `[cout]` -> `[rulebook.output_len(), cout]`.
///
/// # Panics
/// If the shapes disagree with each other or with the rulebook.
pub fn sparse_conv3d(
    x: Tensor<2>,
    weight: Tensor<3>,
    bias: Option<Tensor<1>>,
    rulebook: &Arc<Rulebook>,
) -> Tensor<2> {
    sparse_conv3d_with(x, weight, bias, rulebook, ConvPath::Auto)
}

/// [`sparse_conv3d`] with an explicit choice of implementation (tests compare the two).
///
/// # Shapes
/// As [`sparse_conv3d`].
///
/// # Panics
/// As [`sparse_conv3d`].
pub fn sparse_conv3d_with(
    x: Tensor<2>,
    weight: Tensor<3>,
    bias: Option<Tensor<1>>,
    rulebook: &Arc<Rulebook>,
    path: ConvPath,
) -> Tensor<2> {
    let [n, cin] = x.dims();
    let [k3, w_cin, cout] = weight.dims();
    assert_eq!(
        n,
        rulebook.input_len(),
        "x has {n} rows, the rulebook {} inputs",
        rulebook.input_len()
    );
    assert_eq!(
        k3,
        rulebook.kernel_volume(),
        "weight has {k3} offsets, the kernel {}",
        rulebook.kernel_volume()
    );
    assert_eq!(
        w_cin, cin,
        "weight expects {w_cin} input channels, x has {cin}"
    );
    if let Some(b) = &bias {
        assert_eq!(b.dims(), [cout], "bias must have {cout} elements");
    }
    let fast = path == ConvPath::Auto && conv_fast_path_available(&x, &weight, bias.as_ref());
    if fast {
        fast::sparse_conv3d(x, weight, bias, rulebook)
    } else {
        composed::sparse_conv3d(x, weight, bias, rulebook)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::active_set::{ActiveSet, IndexKind};
    use crate::conv3d::{SparseConv3d, SubmConv3d};
    use crate::rulebook::RulebookKind;
    use crate::sparse_tensor::SparseTensor;
    use crate::testutil::{max_abs_diff, random_set, random_values};
    use burn::tensor::module::conv3d;
    use burn::tensor::ops::ConvOptions;
    use burn::tensor::{Device, TensorData};

    fn tensor<const D: usize>(values: Vec<f32>, shape: [usize; D], device: &Device) -> Tensor<D> {
        Tensor::<D>::from_data(TensorData::new(values, shape), device)
    }

    fn values_of<const D: usize>(t: &Tensor<D>) -> Vec<f32> {
        t.to_data().try_to_vec::<f32>().unwrap()
    }

    /// Both sparse outputs through a module, plus Burn's dense `conv3d` of the zero-filled grid
    /// sampled at the output sites.
    fn outputs(
        set: &Arc<ActiveSet>,
        kind: RulebookKind,
        k: usize,
        x: Tensor<2>,
        weight: Tensor<5>,
        bias: Tensor<1>,
        path: ConvPath,
    ) -> (Tensor<2>, Tensor<2>) {
        let sx = SparseTensor::new(set.clone(), x).unwrap();
        let (sparse, out_set) = match kind {
            RulebookKind::Submanifold => {
                let m = SubmConv3d::from_tensors(weight.clone(), Some(bias.clone()));
                let rb = Rulebook::submanifold(set, k).unwrap();
                (m.forward_with(&sx, &rb, path), set.clone())
            }
            RulebookKind::Regular => {
                let m = SparseConv3d::from_tensors(weight.clone(), Some(bias.clone()));
                let rb = Rulebook::regular(set, k).unwrap();
                (
                    m.forward_with(&sx, &rb, path),
                    rb.output_set().unwrap().clone(),
                )
            }
        };
        let options = ConvOptions::new([1; 3], [k / 2; 3], [1; 3], 1);
        let dense = conv3d(sx.to_dense(), weight, Some(bias), options);
        let dense_at = SparseTensor::from_dense(dense, out_set)
            .unwrap()
            .into_features();
        (sparse.into_features(), dense_at)
    }

    /// The fast path, the composed path and Burn's own dense conv3d agree (to 1e-4) on outputs,
    /// for submanifold and regular convolution, kernels 1 and 3, occupancy 0 / 1% / 30% / 100%.
    #[test]
    fn fast_composed_and_burn_conv3d_agree() {
        let device = Device::flex();
        let (cin, cout) = (3, 4);
        for k in [1, 3] {
            for (n, occ) in [0.0, 0.01, 0.3, 1.0].into_iter().enumerate() {
                let set = random_set(20 + n as u64, 2, [4, 5, 3], occ, IndexKind::Auto);
                let x = tensor(random_values(1, set.len() * cin), [set.len(), cin], &device);
                let w = tensor(
                    random_values(2, cout * cin * k * k * k),
                    [cout, cin, k, k, k],
                    &device,
                );
                let b = tensor(random_values(3, cout), [cout], &device);
                for kind in [RulebookKind::Submanifold, RulebookKind::Regular] {
                    assert!(fast_path_available(&x));
                    let (fast, dense) = outputs(
                        &set,
                        kind,
                        k,
                        x.clone(),
                        w.clone(),
                        b.clone(),
                        ConvPath::Auto,
                    );
                    let (composed, _) = outputs(
                        &set,
                        kind,
                        k,
                        x.clone(),
                        w.clone(),
                        b.clone(),
                        ConvPath::Composed,
                    );
                    let (f, c, d) = (values_of(&fast), values_of(&composed), values_of(&dense));
                    assert!(
                        max_abs_diff(&f, &d) < 1e-4,
                        "{kind:?} k{k} occ {occ}: fast vs conv3d"
                    );
                    assert!(
                        max_abs_diff(&c, &d) < 1e-4,
                        "{kind:?} k{k} occ {occ}: composed vs conv3d"
                    );
                }
            }
        }
    }

    /// Gradients of `sum(g * y)` with respect to the features, the weight and the bias agree
    /// between the fast path (custom backward), the composed path and Burn's dense autodiff of
    /// conv3d on the zero-filled grid.
    #[test]
    fn gradients_agree_with_composed_and_dense_autodiff() {
        let device = Device::flex().autodiff();
        assert!(device.is_autodiff());
        let (cin, cout, k) = (3, 5, 3);
        let set = random_set(31, 1, [5, 4, 6], 0.3, IndexKind::Auto);
        let xv = random_values(4, set.len() * cin);
        let wv = random_values(5, cout * cin * 27);
        let bv = random_values(6, cout);
        for kind in [RulebookKind::Submanifold, RulebookKind::Regular] {
            let mut grads_of = Vec::new();
            for path in [ConvPath::Auto, ConvPath::Composed] {
                let x = tensor(xv.clone(), [set.len(), cin], &device).require_grad();
                let w = tensor(wv.clone(), [cout, cin, k, k, k], &device).require_grad();
                let b = tensor(bv.clone(), [cout], &device).require_grad();
                let (sparse, dense) = outputs(&set, kind, k, x.clone(), w.clone(), b.clone(), path);
                let g = tensor(
                    random_values(7, sparse.dims()[0] * cout),
                    sparse.dims(),
                    &device,
                );
                let y = if path == ConvPath::Auto {
                    sparse
                } else {
                    dense.clone()
                };
                let grads = (y * g.clone()).sum().backward();
                let gx = values_of(&x.grad(&grads).unwrap());
                let gw = values_of(&w.grad(&grads).unwrap());
                let gb = values_of(&b.grad(&grads).unwrap());
                grads_of.push((gx, gw, gb));
                if path == ConvPath::Composed {
                    // Composed sparse path too (its own autodiff graph).
                    let x2 = tensor(xv.clone(), [set.len(), cin], &device).require_grad();
                    let w2 = tensor(wv.clone(), [cout, cin, k, k, k], &device).require_grad();
                    let b2 = tensor(bv.clone(), [cout], &device).require_grad();
                    let (composed, _) =
                        outputs(&set, kind, k, x2.clone(), w2.clone(), b2.clone(), path);
                    let grads = (composed * g).sum().backward();
                    grads_of.push((
                        values_of(&x2.grad(&grads).unwrap()),
                        values_of(&w2.grad(&grads).unwrap()),
                        values_of(&b2.grad(&grads).unwrap()),
                    ));
                }
            }
            let (fast, dense, composed) = (&grads_of[0], &grads_of[1], &grads_of[2]);
            for (name, other) in [("dense", dense), ("composed", composed)] {
                assert!(
                    max_abs_diff(&fast.0, &other.0) < 1e-4,
                    "{kind:?} x grad vs {name}"
                );
                assert!(
                    max_abs_diff(&fast.1, &other.1) < 1e-4,
                    "{kind:?} weight grad vs {name}"
                );
                assert!(
                    max_abs_diff(&fast.2, &other.2) < 1e-4,
                    "{kind:?} bias grad vs {name}"
                );
            }
        }
    }

    /// Central finite differences of `L = 0.5 * sum(y^2)` (quadratic in x and in w, so central
    /// differences are exact up to rounding) match the fast path's gradients.
    #[test]
    fn fast_gradients_match_finite_differences() {
        let device = Device::flex().autodiff();
        let (cin, cout, k) = (2, 3, 3);
        let set = random_set(41, 1, [4, 4, 4], 0.4, IndexKind::Auto);
        let xv = random_values(8, set.len() * cin);
        let wv = random_values(9, 27 * cin * cout);
        let rb = Rulebook::submanifold(&set, k).unwrap();
        let loss = |xv: &[f32], wv: &[f32], track: bool| {
            let x = tensor(xv.to_vec(), [set.len(), cin], &device);
            let w = tensor(wv.to_vec(), [27, cin, cout], &device);
            let (x, w) = if track {
                (x.require_grad(), w.require_grad())
            } else {
                (x, w)
            };
            let y = sparse_conv3d(x.clone(), w.clone(), None, &rb);
            ((y.clone() * y).sum() * 0.5, x, w)
        };
        let (l, x, w) = loss(&xv, &wv, true);
        let grads = l.backward();
        let (gx, gw) = (
            values_of(&x.grad(&grads).unwrap()),
            values_of(&w.grad(&grads).unwrap()),
        );
        let eps = 1e-2f32;
        let scalar = |t: Tensor<1>| f64::from(t.into_scalar::<f32>());
        for i in (0..xv.len()).step_by(7) {
            let (mut up, mut down) = (xv.clone(), xv.clone());
            up[i] += eps;
            down[i] -= eps;
            let fd = (scalar(loss(&up, &wv, false).0) - scalar(loss(&down, &wv, false).0))
                / (2.0 * f64::from(eps));
            assert!(
                (fd - f64::from(gx[i])).abs() < 2e-2 * (1.0 + fd.abs()),
                "x[{i}]: fd {fd} vs {}",
                gx[i]
            );
        }
        for i in (0..wv.len()).step_by(11) {
            let (mut up, mut down) = (wv.clone(), wv.clone());
            up[i] += eps;
            down[i] -= eps;
            let fd = (scalar(loss(&xv, &up, false).0) - scalar(loss(&xv, &down, false).0))
                / (2.0 * f64::from(eps));
            assert!(
                (fd - f64::from(gw[i])).abs() < 2e-2 * (1.0 + fd.abs()),
                "w[{i}]: fd {fd} vs {}",
                gw[i]
            );
        }
    }
}
