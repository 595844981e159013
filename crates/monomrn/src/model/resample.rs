//! 3D resampling Burn 0.22 lacks (docs/design.md §2), composed from differentiable ops: 2x average pooling, 2x
//! nearest upsampling and 2x trilinear upsampling (PyTorch `align_corners=False` semantics).

use burn::prelude::*;

/// Repeats the last slice along `axis` when its length is odd, so that 2x pooling covers every voxel.
fn pad_even(x: Tensor<5>, axis: usize) -> Tensor<5> {
    let n = x.dims()[axis];
    if n.is_multiple_of(2) {
        return x;
    }
    let last = x.clone().narrow(axis, n - 1, 1);
    Tensor::cat(vec![x, last], axis)
}

/// 2x2x2 average pooling with stride 2; odd axes are padded by repeating their last slice.
///
/// # Shapes
/// `[b, c, X, Y, Z]` -> `[b, c, ceil(X / 2), ceil(Y / 2), ceil(Z / 2)]`.
pub fn avg_pool2x(x: Tensor<5>) -> Tensor<5> {
    let x = pad_even(pad_even(pad_even(x, 2), 3), 4);
    let [b, c, dx, dy, dz] = x.dims();
    let t: Tensor<8> = x.reshape([b, c, dx / 2, 2, dy / 2, 2, dz / 2, 2]);
    let t = t.mean_dim(7).mean_dim(5).mean_dim(3);
    t.reshape([b, c, dx / 2, dy / 2, dz / 2])
}

/// Interleaves `even` and `odd` along `axis`: `out[2i] = even[i]`, `out[2i + 1] = odd[i]`.
fn interleave(even: Tensor<5>, odd: Tensor<5>, axis: usize) -> Tensor<5> {
    let mut dims = even.dims();
    let s: Tensor<6> = Tensor::stack(vec![even, odd], axis + 1);
    dims[axis] *= 2;
    s.reshape(dims)
}

/// 2x nearest upsampling.
///
/// # Shapes
/// `[b, c, X, Y, Z]` -> `[b, c, 2X, 2Y, 2Z]`.
pub fn upsample_nearest2x(x: Tensor<5>) -> Tensor<5> {
    (2..5).fold(x, |t, axis| interleave(t.clone(), t, axis))
}

/// 2x linear upsampling along one axis, `align_corners=False`: `out[2i] = 0.25 x[i-1] + 0.75 x[i]`,
/// `out[2i+1] = 0.75 x[i] + 0.25 x[i+1]`, indices clamped at the borders.
fn upsample_linear2x_axis(x: Tensor<5>, axis: usize) -> Tensor<5> {
    let n = x.dims()[axis];
    if n == 1 {
        return interleave(x.clone(), x, axis);
    }
    let prev = Tensor::cat(
        vec![
            x.clone().narrow(axis, 0, 1),
            x.clone().narrow(axis, 0, n - 1),
        ],
        axis,
    );
    let next = Tensor::cat(
        vec![
            x.clone().narrow(axis, 1, n - 1),
            x.clone().narrow(axis, n - 1, 1),
        ],
        axis,
    );
    let even = prev * 0.25 + x.clone() * 0.75;
    let odd = x * 0.75 + next * 0.25;
    interleave(even, odd, axis)
}

/// Trilinear upsampling by `factor` (a power of two), PyTorch `interpolate(mode="trilinear",
/// align_corners=False)` applied as repeated 2x steps (exact for the 2x the configs use).
///
/// # Shapes
/// `[b, c, X, Y, Z]` -> `[b, c, fX, fY, fZ]`.
///
/// # Panics
/// If `factor` is not a power of two (validated in the config).
pub fn upsample_trilinear(x: Tensor<5>, factor: usize) -> Tensor<5> {
    assert!(
        factor.is_power_of_two(),
        "upsampling factor must be a power of two, got {factor}"
    );
    let mut t = x;
    let mut f = factor;
    while f > 1 {
        t = (2..5).fold(t, upsample_linear2x_axis);
        f /= 2;
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(t: Tensor<5>) -> Vec<f32> {
        t.to_data().try_to_vec::<f32>().unwrap()
    }

    /// [1, 2, 3] along Z upsampled: torch gives [1, 1.25, 1.75, 2.25, 2.75, 3].
    #[test]
    fn linear_matches_torch_on_a_line() {
        let d = Device::flex();
        let x =
            Tensor::<5>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0], [1, 1, 1, 1, 3]), &d);
        let y = upsample_trilinear(x, 2);
        assert_eq!(y.dims(), [1, 1, 2, 2, 6]);
        assert_eq!(v(y)[..6], [1.0, 1.25, 1.75, 2.25, 2.75, 3.0]);
    }

    /// Pooling then nearest upsampling of a 2x2x2 block gives its mean everywhere; a 3-long axis is padded
    /// with its last value: [1, 2, 3] -> [1.5, 3].
    #[test]
    fn pool_and_nearest() {
        let d = Device::flex();
        let x = Tensor::<5>::from_data(
            TensorData::new(
                (0..8).map(|i| i as f32).collect::<Vec<_>>(),
                [1, 1, 2, 2, 2],
            ),
            &d,
        );
        assert_eq!(v(upsample_nearest2x(avg_pool2x(x))), vec![3.5; 8]);
        let x =
            Tensor::<5>::from_data(TensorData::new(vec![1.0f32, 2.0, 3.0], [1, 1, 1, 1, 3]), &d);
        assert_eq!(v(avg_pool2x(x)), vec![1.5, 3.0]);
    }
}
