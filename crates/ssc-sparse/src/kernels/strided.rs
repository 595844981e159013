//! Strided dense convolutions as sums of stride-1 ones over the stride phases, so that strided
//! convolutions and (through the input gradient) transposed ones run on the stride-1 kernels of
//! [`super::dense`] without im2col. MonoMRN takes this path for its transposed convolutions; at
//! its strided convolutions' channel counts Flex's im2col product was faster (the phases' rows are
//! short there).
//!
//! Along an axis of stride `s`, output `o` reads the padded input at `s o + t` for the taps
//! `t < k`. Split the taps by phase, `t = s u + r` with `r < s`: phase `r` reads `x_pad[s (o + u) +
//! r]`, a stride-1 correlation of the phase grid `g_r[m] = x_pad[s m + r]` (`m < o + taps - 1`)
//! with the taps `w[s u + r]`, `taps = ceil((k - r) / s)`. The convolution is the sum of the
//! phases' stride-1 convolutions (per axis, so up to `s0 s1 s2` of them), with exactly its
//! multiply-adds and none on zeros. Every input cell lies in one phase grid, and every tap in
//! one phase, so the input and weight gradients are the phases' gradients written back to
//! disjoint places. The phases are summed in a fixed order: results do not depend on the thread
//! count.

use rayon::prelude::*;

use super::dense::{
    DenseConvShape, backward_input_stride1, backward_weight_stride1, forward_stride1,
};

/// One stride phase of a convolution.
struct Phase {
    /// The phase `r` per axis: taps `s u + r`, input cells `s m + r - p`.
    r: [usize; 3],
    /// The stride-1 convolution of the phase grid with the phase's taps.
    sub: DenseConvShape,
}

/// The phases with at least one tap on every axis, in raster order.
fn phases(shape: &DenseConvShape) -> Vec<Phase> {
    let output = shape.output();
    let [n0, n1, n2]: [usize; 3] = std::array::from_fn(|i| shape.stride[i].min(shape.kernel[i]));
    let mut phases = Vec::with_capacity(n0 * n1 * n2);
    for r0 in 0..n0 {
        for r1 in 0..n1 {
            for r2 in 0..n2 {
                let r = [r0, r1, r2];
                let taps: [usize; 3] =
                    std::array::from_fn(|i| (shape.kernel[i] - r[i]).div_ceil(shape.stride[i]));
                let sub = DenseConvShape {
                    input: std::array::from_fn(|i| output[i] + taps[i] - 1),
                    kernel: taps,
                    padding: [0; 3],
                    stride: [1; 3],
                    ..*shape
                };
                phases.push(Phase { r, sub });
            }
        }
    }
    phases
}

/// Per axis, the input cell that each cell of the phase grid reads (`None` in the padding).
fn phase_sources(shape: &DenseConvShape, phase: &Phase) -> [Vec<Option<usize>>; 3] {
    std::array::from_fn(|i| {
        (0..phase.sub.input[i])
            .map(|m| {
                (shape.stride[i] * m + phase.r[i])
                    .checked_sub(shape.padding[i])
                    .filter(|&cell| cell < shape.input[i])
            })
            .collect()
    })
}

/// Calls `f(phase_cell, input_cell)` for every cell of the phase grid that lies in the input,
/// both as offsets within one channel.
fn for_each_source(
    sources: &[Vec<Option<usize>>; 3],
    input: [usize; 3],
    mut f: impl FnMut(usize, usize),
) {
    let [s0, s1, s2] = sources;
    let (g1, g2) = (s1.len(), s2.len());
    for (m0, a) in s0.iter().enumerate() {
        let Some(a) = a else { continue };
        for (m1, b) in s1.iter().enumerate() {
            let Some(b) = b else { continue };
            for (m2, c) in s2.iter().enumerate() {
                if let Some(c) = c {
                    f((m0 * g1 + m1) * g2 + m2, (a * input[1] + b) * input[2] + c);
                }
            }
        }
    }
}

/// The phase grid of `x`: `[B, cin, phase.sub.input]`, zeros where it reads the padding.
fn gather(shape: &DenseConvShape, phase: &Phase, x: &[f32]) -> Vec<f32> {
    let sources = phase_sources(shape, phase);
    let cells: usize = phase.sub.input.iter().product();
    let input_cells: usize = shape.input.iter().product();
    let mut grid = vec![0f32; shape.batch * shape.cin * cells];
    grid.par_chunks_mut(cells.max(1))
        .zip(x.par_chunks(input_cells.max(1)))
        .for_each(|(dst, src)| for_each_source(&sources, shape.input, |g, c| dst[g] = src[c]));
    grid
}

/// Writes a gradient of the phase grid back to the input cells it read (no other phase reads them).
fn scatter(shape: &DenseConvShape, phase: &Phase, grid: &[f32], x: &mut [f32]) {
    let sources = phase_sources(shape, phase);
    let cells: usize = phase.sub.input.iter().product();
    let input_cells: usize = shape.input.iter().product();
    x.par_chunks_mut(input_cells.max(1))
        .zip(grid.par_chunks(cells.max(1)))
        .for_each(|(dst, src)| for_each_source(&sources, shape.input, |g, c| dst[c] = src[g]));
}

/// Calls `f(phase_tap, tap)` for every tap of the phase, as offsets within one `[k0, k1, k2]` kernel.
fn for_each_tap(shape: &DenseConvShape, phase: &Phase, mut f: impl FnMut(usize, usize)) {
    let [q0, q1, q2] = phase.sub.kernel;
    let [_, k1, k2] = shape.kernel;
    let tap = |i: usize, u: usize| shape.stride[i] * u + phase.r[i];
    for u0 in 0..q0 {
        for u1 in 0..q1 {
            for u2 in 0..q2 {
                f(
                    (u0 * q1 + u1) * q2 + u2,
                    (tap(0, u0) * k1 + tap(1, u1)) * k2 + tap(2, u2),
                );
            }
        }
    }
}

/// The phase's taps of `weight`: `[cout, cin, phase.sub.kernel]`.
fn phase_weights(shape: &DenseConvShape, phase: &Phase, weight: &[f32]) -> Vec<f32> {
    let (kvol, qvol) = (shape.kernel_volume(), phase.sub.kernel_volume());
    let mut w = vec![0f32; shape.cout * shape.cin * qvol];
    for (dst, src) in w.chunks_mut(qvol).zip(weight.chunks(kvol)) {
        for_each_tap(shape, phase, |q, t| dst[q] = src[t]);
    }
    w
}

/// [`super::dense_conv_forward`] at a stride above 1.
pub(super) fn forward(
    shape: &DenseConvShape,
    x: &[f32],
    weight: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let mut out: Option<Vec<f32>> = None;
    for (n, phase) in phases(shape).iter().enumerate() {
        let grid = gather(shape, phase, x);
        let w = phase_weights(shape, phase, weight);
        let y = forward_stride1(&phase.sub, &grid, &w, bias.filter(|_| n == 0));
        match &mut out {
            None => out = Some(y),
            Some(sum) => sum.par_iter_mut().zip(&y).for_each(|(s, v)| *s += v),
        }
    }
    out.expect("phase 0 has a tap on every axis")
}

/// [`super::dense_conv_backward_input`] at a stride above 1.
pub(super) fn backward_input(shape: &DenseConvShape, grad_out: &[f32], weight: &[f32]) -> Vec<f32> {
    let mut grad_x = vec![0f32; shape.batch * shape.cin * shape.input.iter().product::<usize>()];
    for phase in phases(shape) {
        let w = phase_weights(shape, &phase, weight);
        let grid = backward_input_stride1(&phase.sub, grad_out, &w);
        scatter(shape, &phase, &grid, &mut grad_x);
    }
    grad_x
}

/// [`super::dense_conv_backward_weight`] at a stride above 1.
pub(super) fn backward_weight(shape: &DenseConvShape, x: &[f32], grad_out: &[f32]) -> Vec<f32> {
    let kvol = shape.kernel_volume();
    let mut grad_w = vec![0f32; shape.cout * shape.cin * kvol];
    for phase in phases(shape) {
        let grid = gather(shape, &phase, x);
        let g = backward_weight_stride1(&phase.sub, &grid, grad_out);
        let qvol = phase.sub.kernel_volume();
        for (dst, src) in grad_w.chunks_mut(kvol).zip(g.chunks(qvol)) {
            for_each_tap(shape, &phase, |q, t| dst[t] = src[q]);
        }
    }
    grad_w
}
