//! CPU kernels: a register-blocked micro-kernel, the sparse-convolution forward / backward
//! drivers built on it, and dense convolutions on the same micro-kernel (stride 1, and strided ones
//! over their stride phases).

mod conv;
mod dense;
mod microkernel;
mod strided;

pub use conv::{conv_backward_bias, conv_backward_input, conv_backward_weight, conv_forward};
pub use dense::{
    DenseConvShape, dense_conv_backward_bias, dense_conv_backward_input,
    dense_conv_backward_weight, dense_conv_forward, dense_conv_transpose_forward,
};
pub use microkernel::kernel_isa;
