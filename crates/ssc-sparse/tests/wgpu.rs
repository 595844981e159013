//! The sparse convolutions on Burn's wgpu backend (their composed path: select, matmul, select_assign) against
//! Flex (the hand-written kernels), forward and backward. Built with `--features wgpu`; CI runs it on Mesa's
//! lavapipe (`scripts/install-lavapipe.sh`).
#![cfg(feature = "wgpu")]

use std::sync::Arc;

use burn::tensor::{Device, Distribution, Tensor, TensorData};
use ssc_sparse::{
    ActiveSet, ConvPath, Rulebook, RulebookKind, SparseConv3d, SparseTensor, SubmConv3d,
    active_set_from_mask,
};

/// Largest |a - b| relative to the largest |a| (at least 1).
fn relative_error(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    let scale = a.iter().fold(1f32, |m, v| m.max(v.abs()));
    a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

/// Outputs and gradients (features, weight, bias) of one convolution kind on `device`.
fn run(
    device: &Device,
    set: &Arc<ActiveSet>,
    kind: RulebookKind,
    inputs: &[TensorData; 4],
) -> [Vec<f32>; 4] {
    let device = device.clone().autodiff();
    let [x, w, b, g] = inputs.clone().map(|d| Tensor::<1>::from_data(d, &device));
    let (cin, cout) = (4usize, 6usize);
    let x = x.reshape([set.len(), cin]).require_grad();
    let w = w.reshape([cout, cin, 3, 3, 3]).require_grad();
    let b = b.require_grad();
    let rulebook = Rulebook::build(set, kind, 3).unwrap();
    let input = SparseTensor::new(set.clone(), x.clone()).unwrap();
    let y = match kind {
        RulebookKind::Submanifold => SubmConv3d::from_tensors(w.clone(), Some(b.clone()))
            .forward_with(&input, &rulebook, ConvPath::Auto),
        RulebookKind::Regular => SparseConv3d::from_tensors(w.clone(), Some(b.clone()))
            .forward_with(&input, &rulebook, ConvPath::Auto),
    }
    .into_features();
    let rows = y.dims()[0];
    let g = g.narrow(0, 0, rows * cout).reshape([rows, cout]);
    let grads = (y.clone() * g).sum().backward();
    [
        values(y),
        values(x.grad(&grads).unwrap()),
        values(w.grad(&grads).unwrap()),
        values(b.grad(&grads).unwrap()),
    ]
}

/// Submanifold and regular convolution: outputs and every gradient on wgpu equal Flex's to 1e-5 of their
/// scale (f32 sums in another order).
#[test]
fn sparse_convolutions_match_flex_forward_and_backward() {
    let flex = Device::flex();
    let gpu = wgpu_device();
    flex.seed(3);
    let mask = Tensor::<5>::random([1, 1, 9, 7, 8], Distribution::Default, &flex).greater_elem(0.7);
    let set = Arc::new(active_set_from_mask(&mask).unwrap());
    assert!(set.len() > 50);
    let normal =
        |n: usize| Tensor::<1>::random([n], Distribution::Normal(0.0, 1.0), &flex).into_data();
    let dilated = 9 * 7 * 8;
    let inputs = [
        normal(set.len() * 4),
        normal(6 * 4 * 27),
        normal(6),
        normal(dilated * 6),
    ];
    for kind in [RulebookKind::Submanifold, RulebookKind::Regular] {
        let want = run(&flex, &set, kind, &inputs);
        let got = run(&gpu, &set, kind, &inputs);
        for (name, w, g) in ["output", "x grad", "weight grad", "bias grad"]
            .iter()
            .zip(&want)
            .zip(&got)
            .map(|((n, w), g)| (n, w, g))
        {
            let e = relative_error(w, g);
            assert!(e < 1e-5, "{kind:?} {name}: relative error {e}");
        }
    }
}

/// The wgpu device, opened once per process (a wgpu runtime can be initialised once).
fn wgpu_device() -> Device {
    static DEVICE: std::sync::OnceLock<Device> = std::sync::OnceLock::new();
    DEVICE
        .get_or_init(|| {
            Device::wgpu_options()
                .init()
                .expect("a wgpu adapter (scripts/install-lavapipe.sh installs lavapipe)")
        })
        .clone()
}
