//! 3D resampling Burn 0.22 lacks (docs/design.md §2), composed from differentiable ops: 2x average pooling, 2x
//! nearest upsampling and 2x trilinear upsampling (PyTorch `align_corners=False` semantics); and
//! [`LineUpsampler`], the same trilinear upsampling read one line at a time on the host, for consumers that
//! need every upsampled voxel once but not the upsampled tensor (the arg-max of a prediction, the losses'
//! class statistics).

use burn::prelude::*;
use rayon::prelude::*;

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

/// [`upsample_trilinear`] as a per-axis linear map, applied to C-order `[batch, C, X, Y, Z]` values one
/// upsampled z-line at a time: for every upsampled index of an axis, the input indices and weights it
/// interpolates. The maps are built by applying the 2x step to the identity, so they are the composed op's
/// arithmetic up to float rounding (tested).
#[derive(Debug, Clone)]
pub struct LineUpsampler {
    /// `[batch, C, X, Y, Z]` of the input.
    pub coarse: [usize; 5],
    /// `[X, Y, Z]` upsampled.
    pub fine: [usize; 3],
    taps: [Vec<Vec<(usize, f32)>>; 3],
}

impl LineUpsampler {
    /// The upsampling of `coarse`-shaped values by `factor` (a power of two; 1 copies).
    pub fn new(coarse: [usize; 5], factor: usize) -> Self {
        let [_, _, x, y, z] = coarse;
        Self {
            coarse,
            fine: [x * factor, y * factor, z * factor],
            taps: [x, y, z].map(|n| upsample_taps(n, factor)),
        }
    }

    /// Per upsampled index of `axis` (0 = X, 1 = Y, 2 = Z): the input indices and weights.
    pub fn taps(&self, axis: usize) -> &[Vec<(usize, f32)>] {
        &self.taps[axis]
    }

    /// Upsampled line `(b, fx, fy, ·)` interpolated in x and y only, every class: `line[c * Zc + iz]` (the z
    /// interpolation is [`Self::z_line`]'s).
    pub fn xy_line(&self, values: &[f32], b: usize, fx: usize, fy: usize, line: &mut [f32]) {
        let [_, classes, cx, cy, cz] = self.coarse;
        line.fill(0.0);
        for &(ix, wx) in &self.taps[0][fx] {
            for &(iy, wy) in &self.taps[1][fy] {
                let w = wx * wy;
                for c in 0..classes {
                    let src = &values[(((b * classes + c) * cx + ix) * cy + iy) * cz..][..cz];
                    for (l, &s) in line[c * cz..(c + 1) * cz].iter_mut().zip(src) {
                        *l += w * s;
                    }
                }
            }
        }
    }

    /// An [`Self::xy_line`] interpolated in z too: the upsampled line of every class, `fine[c * Z + fz]` with
    /// `Z` the upsampled length. Class-major, so that per-voxel work over the classes runs along z.
    pub fn z_line(&self, line: &[f32], fine: &mut [f32]) {
        let [_, classes, _, _, cz] = self.coarse;
        let fzs = self.fine[2];
        for c in 0..classes {
            let src = &line[c * cz..][..cz];
            for (o, taps) in fine[c * fzs..][..fzs].iter_mut().zip(&self.taps[2]) {
                *o = taps.iter().map(|&(iz, w)| w * src[iz]).sum();
            }
        }
    }

    /// The adjoint of [`Self::z_line`]: adds the gradient of `fine` to that of `line`.
    pub fn z_line_adjoint(&self, fine: &[f32], line: &mut [f32]) {
        let [_, classes, _, _, cz] = self.coarse;
        let fzs = self.fine[2];
        for c in 0..classes {
            let dst = &mut line[c * cz..][..cz];
            for (&g, taps) in fine[c * fzs..][..fzs].iter().zip(&self.taps[2]) {
                for &(iz, w) in taps {
                    dst[iz] += w * g;
                }
            }
        }
    }

    /// The class of highest value at every upsampled voxel (the first on a tie), C-order
    /// `[batch, X, Y, Z]`: `upsample_trilinear` then arg-max over the class axis, without the upsampled tensor.
    pub fn argmax(&self, values: &[f32]) -> Vec<u8> {
        let [batch, classes, ..] = self.coarse;
        let [fxs, fys, fzs] = self.fine;
        let cz = self.coarse[4];
        let mut labels = vec![0u8; batch * fxs * fys * fzs];
        labels
            .par_chunks_mut(fys * fzs)
            .enumerate()
            .for_each(|(slab, out)| {
                let (b, fx) = (slab / fxs, slab % fxs);
                let mut line = vec![0.0f32; classes * cz];
                let mut fine = vec![0.0f32; classes * fzs];
                let mut best = vec![0.0f32; fzs];
                for (fy, row) in out.chunks_mut(fzs).enumerate() {
                    self.xy_line(values, b, fx, fy, &mut line);
                    self.z_line(&line, &mut fine);
                    best.copy_from_slice(&fine[..fzs]);
                    row.fill(0);
                    for c in 1..classes {
                        let class = &fine[c * fzs..][..fzs];
                        for ((label, top), &v) in row.iter_mut().zip(&mut best).zip(class) {
                            if v > *top {
                                *top = v;
                                *label = c as u8;
                            }
                        }
                    }
                }
            });
        labels
    }
}

/// The linear map of [`upsample_trilinear`] along one axis of `n` voxels: for every upsampled index, the
/// original indices and weights it interpolates. Built by applying the 2x step (`out[2i] = 0.25 x[i−1] +
/// 0.75 x[i]`, `out[2i+1] = 0.75 x[i] + 0.25 x[i+1]`, clamped at the ends) to the identity.
fn upsample_taps(n: usize, factor: usize) -> Vec<Vec<(usize, f32)>> {
    fn mix(parts: [(&[(usize, f64)], f64); 2]) -> Vec<(usize, f64)> {
        let mut out: Vec<(usize, f64)> = Vec::new();
        for (row, w) in parts {
            for &(i, v) in row {
                match out.iter_mut().find(|(j, _)| *j == i) {
                    Some((_, acc)) => *acc += w * v,
                    None => out.push((i, w * v)),
                }
            }
        }
        out.sort_by_key(|&(i, _)| i);
        out
    }
    let mut rows: Vec<Vec<(usize, f64)>> = (0..n).map(|i| vec![(i, 1.0)]).collect();
    let mut f = factor;
    while f > 1 {
        let m = rows.len();
        rows = (0..m)
            .flat_map(|i| {
                if m == 1 {
                    return [rows[0].clone(), rows[0].clone()];
                }
                let (prev, next) = (&rows[i.saturating_sub(1)], &rows[(i + 1).min(m - 1)]);
                [
                    mix([(prev, 0.25), (&rows[i], 0.75)]),
                    mix([(&rows[i], 0.75), (next, 0.25)]),
                ]
            })
            .collect();
        f /= 2;
    }
    rows.into_iter()
        .map(|r| r.into_iter().map(|(i, w)| (i, w as f32)).collect())
        .collect()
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

    /// The taps reproduce `upsample_trilinear` on a line: [1, 2, 3] -> [1, 1.25, 1.75, 2.25, 2.75, 3] (2x),
    /// and the 4x map of a 3-long axis equals two 2x steps of the composed op.
    #[test]
    fn taps_match_the_composed_upsampling() {
        let apply = |taps: &[Vec<(usize, f32)>], x: &[f32]| -> Vec<f32> {
            taps.iter()
                .map(|t| t.iter().map(|&(i, w)| w * x[i]).sum())
                .collect()
        };
        assert_eq!(
            apply(&upsample_taps(3, 2), &[1.0, 2.0, 3.0]),
            [1.0, 1.25, 1.75, 2.25, 2.75, 3.0]
        );
        let d = Device::flex();
        let x = [0.5f32, -1.0, 2.0];
        let composed = v(upsample_trilinear(
            Tensor::<5>::from_data(TensorData::new(x.to_vec(), [1, 1, 1, 1, 3]), &d),
            4,
        )
        .narrow(2, 0, 1)
        .narrow(3, 0, 1));
        let lines = apply(&upsample_taps(3, 4), &x);
        for (a, b) in lines.iter().zip(&composed) {
            assert!((a - b).abs() < 1e-6, "{lines:?} vs {composed:?}");
        }
        assert_eq!(upsample_taps(1, 4), vec![vec![(0, 1.0)]; 4]);
    }

    /// The line-wise arg-max equals the arg-max of the composed upsampling (2x and 4x, batch 2, 5 classes)
    /// wherever the top two upsampled values are not within float rounding of each other.
    #[test]
    fn line_argmax_matches_upsample_then_argmax() {
        use burn::tensor::Distribution;
        let d = Device::flex();
        for factor in [1, 2, 4] {
            let dims = [2, 5, 3, 2, 4];
            let logits = Tensor::<5>::random(dims, Distribution::Normal(0.0, 1.0), &d);
            let up = upsample_trilinear(logits.clone(), factor);
            let [b, c, x, y, z] = up.dims();
            let values = v(up);
            let fast = LineUpsampler::new(dims, factor).argmax(&v(logits));
            assert_eq!(fast.len(), b * x * y * z);
            let per_sample = x * y * z;
            let mut compared = 0;
            for (i, &label) in fast.iter().enumerate() {
                let (bi, vi) = (i / per_sample, i % per_sample);
                let at = |k: usize| values[(bi * c + k) * per_sample + vi];
                let mut sorted: Vec<f32> = (0..c).map(at).collect();
                sorted.sort_by(|a, b| b.total_cmp(a));
                if sorted[0] - sorted[1] > 1e-5 {
                    assert_eq!(
                        at(usize::from(label)),
                        sorted[0],
                        "voxel {i}, factor {factor}"
                    );
                    compared += 1;
                }
            }
            assert!(compared > fast.len() * 9 / 10);
        }
    }
}
