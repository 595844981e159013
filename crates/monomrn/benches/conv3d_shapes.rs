//! Criterion benchmarks of Flex's `conv3d` (`.../conv3d`) beside the path the model takes,
//! [`monomrn::model::conv::conv3d`] (`.../ours`: a matrix product for 1x1x1, ssc-sparse's dense kernels for the
//! other stride-1 shapes), forward + backward, for the kernel shapes of the coarse network, the AIC modules and
//! the GRU; and Flex's `conv2d` beside [`monomrn::model::conv::conv2d`] for ResNet-50's 3x3 convolutions.
//! Ids: `conv3d/<kernel>/c16/30x18x30/b2/<path>`, `conv2d/3x3/c<C>/<H>x<W>/b1/<path>`; inputs are drawn
//! outside the timed loop.

use std::hint::black_box;

use burn::nn::PaddingConfig2d;
use burn::nn::PaddingConfig3d;
use burn::nn::conv::{Conv2dConfig, Conv3d, Conv3dConfig};
use burn::prelude::*;
use burn::tensor::Distribution;
use criterion::{Criterion, criterion_main};
use monomrn::model::conv::{conv2d, conv3d};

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
    // ResNet-50's 3x3 convolutions on a 480 x 640 image (strides 4 to 32), one sample.
    let mut group = c.benchmark_group("conv2d");
    group.sample_size(10);
    for (channels, h, w) in [(64, 120, 160), (128, 60, 80), (256, 30, 40), (512, 15, 20)] {
        let layer = Conv2dConfig::new([channels, channels], [3, 3])
            .with_padding(PaddingConfig2d::Same)
            .init(&device);
        let x = Tensor::<4>::random([1, channels, h, w], Distribution::Default, &device);
        let id = format!("3x3/c{channels}/{h}x{w}/b1");
        let run = |x: &Tensor<4>, f: &dyn Fn(Tensor<4>) -> Tensor<4>| {
            let x = x.clone().require_grad();
            let grads = f(x.clone()).powi_scalar(2).sum().backward();
            black_box(x.grad(&grads).expect("input gradient").into_data());
        };
        group.bench_function(format!("{id}/conv2d"), |b| {
            b.iter(|| run(&x, &|x| layer.forward(x)))
        });
        group.bench_function(format!("{id}/ours"), |b| {
            b.iter(|| run(&x, &|x| conv2d(&layer, x)))
        });
    }
    group.finish();
}

fn benches() {
    let mut c = Criterion::default().configure_from_args();
    bench(&mut c);
}

criterion_main!(benches);
