//! CPU kernels of sparse convolution: a register-blocked micro-kernel and the forward /
//! backward drivers built on it.

mod conv;
mod microkernel;

pub use conv::{conv_backward_bias, conv_backward_input, conv_backward_weight, conv_forward};
pub use microkernel::kernel_isa;
