//! Criterion benchmarks of Flex's `conv3d` (`.../conv3d`) beside the path the model takes,
//! [`monomrn::model::conv::conv3d`] (`.../ours`: a matrix product for 1x1x1, ssc-sparse's dense kernels for the
//! other stride-1 shapes), forward + backward, for the kernel shapes of the coarse network, the AIC modules and
//! the GRU. Ids: `conv3d/<kernel>/c16/30x18x30/b2/<path>`; inputs are drawn outside the timed loop.

use std::hint::black_box;

use burn::nn::PaddingConfig3d;
use burn::nn::conv::{Conv3d, Conv3dConfig};
use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_main};
use monomrn::model::conv::conv3d;

const DIMS: [usize; 5] = [2, 16, 30, 18, 30];

fn conv(kernel: [usize; 3], device: &Device) -> Conv3d {
    Conv3dConfig::new([DIMS[1], DIMS[1]], kernel)
        .with_padding(PaddingConfig3d::Explicit(
            kernel[0] / 2,
            kernel[1] / 2,
            kernel[2] / 2,
        ))
        .init(device)
}

/// Forward, a sum-of-squares loss and its backward, with the input gradient read back.
fn forward_backward(x: &Tensor<5>, f: impl Fn(Tensor<5>) -> Tensor<5>) {
    let x = x.clone().require_grad();
    let grads = f(x.clone()).powi_scalar(2).sum().backward();
    black_box(x.grad(&grads).expect("input gradient").into_data());
}

fn bench(c: &mut Criterion) {
    let device = monomrn::compute::Compute::Flex
        .open()
        .expect("Flex")
        .device
        .autodiff();
    let x = Tensor::<5>::random(DIMS, Distribution::Default, &device);
    let mut group = c.benchmark_group("conv3d");
    group.sample_size(10);
    for kernel in [[1, 1, 1], [3, 1, 1], [1, 3, 1], [1, 1, 7], [3, 3, 3]] {
        let layer = conv(kernel, &device);
        let id = format!("{}x{}x{}/c16/30x18x30/b2", kernel[0], kernel[1], kernel[2]);
        group.bench_function(format!("{id}/conv3d"), |b| {
            b.iter(|| forward_backward(&x, |x| layer.forward(x)))
        });
        group.bench_function(format!("{id}/ours"), |b| {
            b.iter(|| forward_backward(&x, |x| conv3d(&layer, x)))
        });
    }
    group.finish();
}

fn benches() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
}

criterion_main!(benches);
