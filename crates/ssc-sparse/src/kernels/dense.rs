//! Dense 3D convolution of channels-first `f32` grids (Burn's `[B, C, X, Y, Z]` and
//! `[Cout, Cin, k0, k1, k2]` layouts), forward and backward, on the sparse kernels' micro-kernel;
//! strided convolutions (and so transposed ones, their input gradients) as sums of stride-1 ones
//! over the stride phases ([`super::strided`]).
//!
//! Why not Flex's `conv3d`: it lowers every convolution to im2col plus a matrix product, and for
//! the anisotropic `k x 1 x 1` kernels of the AIC modules the im2col copies cost more than the
//! product (a third of a synth-tiny training step went to `im2col_3d_tile` in `perf`). Here no
//! column matrix is built. The input is zero-padded once; then, for a whole padded row of the last
//! axis, the input a kernel tap reads is a contiguous run of the padded grid shifted by a constant,
//! so each tap is one register-blocked product `W_tap [Cout, Cin] . X_shifted [Cin, n]` straight
//! out of the padded buffer. A block of output channels sums a run of taps over a chunk of columns
//! in registers ([`super::microkernel::block`]): its accumulators are read and written once per
//! run instead of once per tap, and the chunk's input stays in L1 for every block. Outputs are
//! computed over whole padded rows and the padding columns are dropped when the task's accumulator
//! is written out (at most `k2 - 1` columns a row).
//!
//! - input gradient: the same forward on the output gradient, with the weights transposed and
//!   flipped and the padding `k - 1 - p` (the adjoint of a stride-1 convolution);
//! - weight gradient: per tap, `dW_tap = dY [Cout, n] . X_shifted^T`, with `X` channels-last so the
//!   micro-kernel reduces over `n` in registers;
//! - bias gradient: the sums of the output gradient per channel.
//!
//! Parallelism and determinism follow [`super::conv`]: each forward task owns a set of output
//! rows, weight-gradient tasks cover a fixed number of output columns and their partial sums are
//! added in task order, so results are bit-identical for any thread count.

use rayon::prelude::*;

use super::conv::check_len;
use super::microkernel::{Isa, MR_MAX, ONE_TAP, block};
use super::strided;

/// Input floats a forward task reads per tap (`cin` x its output columns, whole padded rows): the
/// panel stays in L2 while every block of output channels reads it.
const TASK_PANEL_FLOATS: usize = 16384;
/// Output columns of one forward block: every block of output channels sums a run of taps over them
/// while the input the taps read is still in L1 (two AVX-512 strips, four AVX2 ones).
const COLUMN_CHUNK: usize = 64;
/// Reduction length (taps x input channels) a forward block sums in registers before its
/// accumulators go back to memory: all 27 taps of a 3x3x3 kernel at 32 channels, fewer at more, so
/// that the weights of a run of taps (`cout` x this many floats) stay in L2 for every column chunk.
const REDUCTION_FLOATS: usize = 1024;
/// Output columns (whole slabs of the first axis) per weight-gradient task; fixed, so the
/// partial sums and their order do not depend on the thread count.
const GRAD_TASK_COLUMNS: usize = 8192;
/// Output channels per weight-gradient task.
const GRAD_TASK_CHANNELS: usize = 32;

/// The geometry of a dense convolution (no dilation, one group).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DenseConvShape {
    /// Batch size.
    pub batch: usize,
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Input grid `[X, Y, Z]`.
    pub input: [usize; 3],
    /// Kernel size per axis.
    pub kernel: [usize; 3],
    /// Zero padding per axis, on both sides.
    pub padding: [usize; 3],
    /// Stride per axis.
    pub stride: [usize; 3],
}

impl DenseConvShape {
    /// Why these kernels cannot run this convolution, if they cannot: an empty kernel, a stride of
    /// 0, a stride-1 padding of `k` or more (its adjoint would need a negative padding), or no
    /// output at all.
    pub fn unsupported(&self) -> Option<String> {
        (0..3).find_map(|i| {
            let (k, p, d, s) = (
                self.kernel[i],
                self.padding[i],
                self.input[i],
                self.stride[i],
            );
            if k == 0 {
                Some(format!("kernel size 0 on axis {i}"))
            } else if s == 0 {
                Some(format!("stride 0 on axis {i}"))
            } else if s == 1 && p >= k {
                Some(format!("padding {p} >= kernel size {k} on axis {i}"))
            } else if d + 2 * p < k {
                Some(format!(
                    "input size {d} + 2 x padding {p} < kernel size {k} on axis {i}"
                ))
            } else {
                None
            }
        })
    }

    /// Output grid: `(input + 2 padding - kernel) / stride + 1` per axis.
    pub fn output(&self) -> [usize; 3] {
        std::array::from_fn(|i| {
            (self.input[i] + 2 * self.padding[i] - self.kernel[i]) / self.stride[i] + 1
        })
    }

    /// Floats of the input, the weight and the output.
    fn lengths(&self) -> [usize; 3] {
        let cells = |dims: [usize; 3]| dims.iter().product::<usize>();
        [
            self.batch * self.cin * cells(self.input),
            self.cout * self.cin * self.kernel_volume(),
            self.batch * self.cout * cells(self.output()),
        ]
    }

    fn padded(&self) -> [usize; 3] {
        std::array::from_fn(|i| self.input[i] + 2 * self.padding[i])
    }

    pub(super) fn kernel_volume(&self) -> usize {
        self.kernel.iter().product()
    }

    /// The convolution whose forward is this one's input gradient.
    fn adjoint(&self) -> DenseConvShape {
        DenseConvShape {
            batch: self.batch,
            cin: self.cout,
            cout: self.cin,
            input: self.output(),
            kernel: self.kernel,
            padding: std::array::from_fn(|i| self.kernel[i] - 1 - self.padding[i]),
            stride: [1; 3],
        }
    }

    /// Offset of tap `(a0, a1, a2)` in the padded grid, taps in `[k0, k1, k2]` raster order.
    fn tap_offsets(&self) -> Vec<usize> {
        let [_, p1, p2] = self.padded();
        let [k0, k1, k2] = self.kernel;
        let mut offsets = Vec::with_capacity(self.kernel_volume());
        for a0 in 0..k0 {
            for a1 in 0..k1 {
                for a2 in 0..k2 {
                    offsets.push((a0 * p1 + a1) * p2 + a2);
                }
            }
        }
        offsets
    }

    fn panic_if_unsupported(&self) {
        if let Some(why) = self.unsupported() {
            panic!("dense conv3d: {why}");
        }
    }
}

/// Forward convolution (cross-correlation, as Burn's `conv3d`).
///
/// # Shapes
/// `x`: `[B, cin, X, Y, Z]`, `weight`: `[cout, cin, k0, k1, k2]`, `bias`: `[cout]` ->
/// `[B, cout, shape.output()]`.
///
/// # Panics
/// If the shape is [unsupported](DenseConvShape::unsupported) or a slice length disagrees with it.
pub fn dense_conv_forward(
    shape: &DenseConvShape,
    x: &[f32],
    weight: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    shape.panic_if_unsupported();
    let [x_len, w_len, _] = shape.lengths();
    check_len("x", x.len(), x_len);
    check_len("weight", weight.len(), w_len);
    if let Some(b) = bias {
        check_len("bias", b.len(), shape.cout);
    }
    if shape.stride == [1; 3] {
        forward_stride1(shape, x, weight, bias)
    } else {
        strided::forward(shape, x, weight, bias)
    }
}

/// [`dense_conv_forward`] at stride 1, on lengths already checked.
pub(super) fn forward_stride1(
    shape: &DenseConvShape,
    x: &[f32],
    weight: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let DenseConvShape {
        batch, cin, cout, ..
    } = *shape;
    let kvol = shape.kernel_volume();
    let [o0, o1, o2] = shape.output();
    let mut out = vec![0f32; batch * cout * o0 * o1 * o2];
    if out.is_empty() {
        return out;
    }
    let [_, p1, p2] = shape.padded();
    let plane = p1 * p2;
    let volume = shape.padded().iter().product::<usize>();
    let x_pad = pad_channels_first(x, shape, 1);
    // [tap, cout, cin]: one output channel's weights for one tap are contiguous.
    let w_tap = weights_tap_major(weight, cout, cin, kvol, false);
    // Per tap: its weights' offset in `w_tap` and its input's shift in the padded grid.
    let taps: Vec<(usize, usize)> = (shape.tap_offsets().into_iter().enumerate())
        .map(|(tap, offset)| (tap * cout * cin, offset))
        .collect();
    let taps_per_block = (REDUCTION_FLOATS / cin.max(1)).max(1);
    let rows_per_task = (TASK_PANEL_FLOATS / cin.max(1) / p2).clamp(1, o1);
    let tasks: Vec<(usize, usize, usize)> = (0..batch)
        .flat_map(|b| (0..o0).map(move |i| (b, i)))
        .flat_map(|(b, i)| (0..o1).step_by(rows_per_task).map(move |r| (b, i, r)))
        .collect();
    let isa = Isa::detect();
    let out_ptr = SharedOut(out.as_mut_ptr());
    tasks
        .par_iter()
        .for_each_init(Vec::<f32>::new, |acc, &(b, i, r0)| {
            let rows = rows_per_task.min(o1 - r0);
            let len = rows * p2;
            acc.clear();
            match bias {
                Some(bias) => bias
                    .iter()
                    .for_each(|&v| acc.extend(std::iter::repeat_n(v, len))),
                None => acc.resize(cout * len, 0.0),
            }
            let first = (b * cin * volume) + i * plane + r0 * p2;
            let acc_base = acc.as_mut_ptr();
            let x_task = x_pad[first..].as_ptr();
            for tap_block in taps.chunks(taps_per_block) {
                let mut col0 = 0;
                while col0 < len {
                    let n = COLUMN_CHUNK.min(len - col0);
                    let mut co0 = 0;
                    while co0 < cout {
                        let group = isa.rows_for(cout - co0);
                        let mut a = [std::ptr::null::<f32>(); MR_MAX];
                        let mut c = [std::ptr::null_mut::<f32>(); MR_MAX];
                        for g in 0..group {
                            a[g] = w_tap[(co0 + g) * cin..].as_ptr();
                            // SAFETY: (co0 + g) * len + col0 + n <= cout * len = acc.len().
                            c[g] = unsafe { acc_base.add((co0 + g) * len + col0) };
                        }
                        // SAFETY: for tap j, a(t) = w_tap[(j, co, t)] for t < cin; b(t) =
                        // x_pad[first + offset_j + t * volume + col0 ..][..n], inside the padded
                        // buffer by its one-row tail (see `pad_channels_first`); the c rows are
                        // disjoint runs of `acc`.
                        unsafe {
                            let b = x_task.add(col0);
                            block(isa, group, &a, 1, b, volume, cin, tap_block, &c, n)
                        };
                        co0 += group;
                    }
                    col0 += n;
                }
            }
            for co in 0..cout {
                for r in 0..rows {
                    let src = &acc[co * len + r * p2..][..o2];
                    let dst = (((b * cout + co) * o0 + i) * o1 + r0 + r) * o2;
                    // SAFETY: output row (b, co, i, r0 + r) belongs to this task alone, and it lies
                    // inside `out` (dst + o2 <= out.len()).
                    unsafe { out_ptr.write(dst, src) };
                }
            }
        });
    out
}

/// Gradient with respect to the input: at stride 1, [`dense_conv_forward`] of `grad_out` on the
/// adjoint shape (padding `k - 1 - p`, input and output swapped), with each tap's weights transposed
/// and the taps flipped; strided, that of every stride phase.
///
/// # Shapes
/// `grad_out`: `[B, cout, shape.output()]`, `weight`: `[cout, cin, k0, k1, k2]` -> `[B, cin, X, Y, Z]`.
///
/// # Panics
/// As [`dense_conv_forward`].
pub fn dense_conv_backward_input(
    shape: &DenseConvShape,
    grad_out: &[f32],
    weight: &[f32],
) -> Vec<f32> {
    shape.panic_if_unsupported();
    let [_, w_len, y_len] = shape.lengths();
    check_len("grad_out", grad_out.len(), y_len);
    check_len("weight", weight.len(), w_len);
    if shape.stride == [1; 3] {
        backward_input_stride1(shape, grad_out, weight)
    } else {
        strided::backward_input(shape, grad_out, weight)
    }
}

/// [`dense_conv_backward_input`] at stride 1, on lengths already checked.
pub(super) fn backward_input_stride1(
    shape: &DenseConvShape,
    grad_out: &[f32],
    weight: &[f32],
) -> Vec<f32> {
    let kvol = shape.kernel_volume();
    let (cin, cout) = (shape.cin, shape.cout);
    let mut adjoint = vec![0f32; weight.len()];
    for co in 0..cout {
        for ci in 0..cin {
            for tap in 0..kvol {
                adjoint[(ci * cout + co) * kvol + kvol - 1 - tap] =
                    weight[(co * cin + ci) * kvol + tap];
            }
        }
    }
    forward_stride1(&shape.adjoint(), grad_out, &adjoint, None)
}

/// The transposed convolution whose adjoint is `shape`'s convolution (Burn's `conv_transpose3d`
/// with `shape`'s stride and padding, and the output padding that makes its output `shape.input`):
/// [`dense_conv_backward_input`] of `x`, plus the bias.
///
/// # Shapes
/// `x`: `[B, cout, shape.output()]`, `weight`: `[cout, cin, k0, k1, k2]` (Burn's transposed
/// layout `[in, out, ...]` of the transposed convolution), `bias`: `[cin]` -> `[B, cin, X, Y, Z]`.
///
/// # Panics
/// As [`dense_conv_forward`].
pub fn dense_conv_transpose_forward(
    shape: &DenseConvShape,
    x: &[f32],
    weight: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let mut y = dense_conv_backward_input(shape, x, weight);
    if let Some(bias) = bias {
        check_len("bias", bias.len(), shape.cin);
        let cells: usize = shape.input.iter().product();
        y.par_chunks_mut(cells.max(1))
            .enumerate()
            .for_each(|(n, channel)| {
                let b = bias[n % shape.cin];
                channel.iter_mut().for_each(|v| *v += b);
            });
    }
    y
}

/// Gradient with respect to the weights: `dW[co, ci, tap] = sum over outputs o of
/// grad_out[co, o] x_padded[ci, stride o + tap]`.
///
/// # Shapes
/// `x`: `[B, cin, X, Y, Z]`, `grad_out`: `[B, cout, shape.output()]` -> `[cout, cin, k0, k1, k2]`.
///
/// # Panics
/// As [`dense_conv_forward`].
pub fn dense_conv_backward_weight(shape: &DenseConvShape, x: &[f32], grad_out: &[f32]) -> Vec<f32> {
    shape.panic_if_unsupported();
    let [x_len, _, y_len] = shape.lengths();
    check_len("x", x.len(), x_len);
    check_len("grad_out", grad_out.len(), y_len);
    if shape.stride == [1; 3] {
        backward_weight_stride1(shape, x, grad_out)
    } else {
        strided::backward_weight(shape, x, grad_out)
    }
}

/// [`dense_conv_backward_weight`] at stride 1, on lengths already checked.
pub(super) fn backward_weight_stride1(
    shape: &DenseConvShape,
    x: &[f32],
    grad_out: &[f32],
) -> Vec<f32> {
    let DenseConvShape {
        batch, cin, cout, ..
    } = *shape;
    let kvol = shape.kernel_volume();
    let [o0, o1, o2] = shape.output();
    let [_, p1, p2] = shape.padded();
    let volume = shape.padded().iter().product::<usize>();
    let x_last = channels_last(&pad_channels_first(x, shape, 1), batch, cin, volume);
    let offsets = shape.tap_offsets();
    let slab_len = o1 * p2;
    let slabs_per_task = (GRAD_TASK_COLUMNS / slab_len).clamp(1, o0.max(1));
    // Tasks also split the output channels, so that a grid of one or two slabs (a 2D convolution,
    // a small one) still keeps every thread busy; each block of channels has its own partials.
    let tasks: Vec<(usize, usize, usize)> = (0..batch)
        .flat_map(|b| (0..o0).step_by(slabs_per_task).map(move |i| (b, i)))
        .flat_map(|(b, i)| {
            (0..cout)
                .step_by(GRAD_TASK_CHANNELS)
                .map(move |co| (b, i, co))
        })
        .collect();
    let isa = Isa::detect();
    let partials: Vec<Vec<f32>> = tasks
        .par_iter()
        .map(|&(b, i0, co_first)| {
            let channels = GRAD_TASK_CHANNELS.min(cout - co_first);
            // [kvol, channels, cin]
            let mut part = vec![0f32; kvol * channels * cin];
            // One slab of grad_out in padded-row layout: zeros in the columns past o2.
            let mut dy = vec![0f32; channels * slab_len];
            for i in i0..(i0 + slabs_per_task).min(o0) {
                for j in 0..channels {
                    let co = co_first + j;
                    for r in 0..o1 {
                        let src = &grad_out[(((b * cout + co) * o0 + i) * o1 + r) * o2..][..o2];
                        dy[j * slab_len + r * p2..][..o2].copy_from_slice(src);
                    }
                }
                let first = b * volume + i * p1 * p2;
                for (tap, &offset) in offsets.iter().enumerate() {
                    let x_tap = x_last[(first + offset) * cin..].as_ptr();
                    let mut j0 = 0;
                    while j0 < channels {
                        let group = isa.rows_for(channels - j0);
                        let mut a = [std::ptr::null::<f32>(); MR_MAX];
                        let mut c = [std::ptr::null_mut::<f32>(); MR_MAX];
                        let part_base = part.as_mut_ptr();
                        for g in 0..group {
                            a[g] = dy[(j0 + g) * slab_len..].as_ptr();
                            // SAFETY: row (tap, j0 + g) of the [kvol, channels, cin] partial.
                            c[g] = unsafe { part_base.add((tap * channels + j0 + g) * cin) };
                        }
                        // SAFETY: a(t) = dy[j, t] for t < slab_len; b(t) = x_last[(first + offset
                        // + t) * cin ..][..cin], inside the buffer by its one-row tail; the c rows
                        // are disjoint rows of `part`.
                        unsafe { block(isa, group, &a, 1, x_tap, cin, slab_len, ONE_TAP, &c, cin) };
                        j0 += group;
                    }
                }
            }
            part
        })
        .collect();
    let mut grad_tap = vec![0f32; kvol * cout * cin];
    for (&(_, _, co_first), part) in tasks.iter().zip(&partials) {
        let channels = GRAD_TASK_CHANNELS.min(cout - co_first);
        for tap in 0..kvol {
            let dst = &mut grad_tap[(tap * cout + co_first) * cin..][..channels * cin];
            let src = &part[tap * channels * cin..][..channels * cin];
            dst.iter_mut().zip(src).for_each(|(g, p)| *g += p);
        }
    }
    weights_tap_major(&grad_tap, cout, cin, kvol, true)
}

/// Gradient with respect to the bias: the sum of `grad_out` over the batch and the grid, per channel.
///
/// # Shapes
/// `grad_out`: `[B, cout, cells]` -> `[cout]`.
pub fn dense_conv_backward_bias(grad_out: &[f32], batch: usize, cout: usize) -> Vec<f32> {
    let cells = grad_out.len() / (batch * cout).max(1);
    (0..cout)
        .into_par_iter()
        .map(|co| {
            (0..batch)
                .map(|b| {
                    grad_out[(b * cout + co) * cells..][..cells]
                        .iter()
                        .sum::<f32>()
                })
                .sum()
        })
        .collect()
}

/// `x` zero-padded by `shape.padding`: `[B, cin, X + 2 p0, Y + 2 p1, Z + 2 p2]`, followed by
/// `tail_rows` padded rows of zeros. The shifted reads of the last output row run up to `k2 - 1`
/// floats past the grid; they only feed dropped columns, and the tail keeps them in bounds.
fn pad_channels_first(x: &[f32], shape: &DenseConvShape, tail_rows: usize) -> Vec<f32> {
    let [d0, d1, d2] = shape.input;
    let [q0, q1, q2] = shape.padding;
    let [_, p1, p2] = shape.padded();
    let volume = shape.padded().iter().product::<usize>();
    let mut padded = vec![0f32; shape.batch * shape.cin * volume + tail_rows * p2];
    padded[..shape.batch * shape.cin * volume]
        .par_chunks_mut(volume)
        .zip(x.par_chunks(d0 * d1 * d2))
        .for_each(|(dst, src)| {
            for i in 0..d0 {
                for j in 0..d1 {
                    let at = ((i + q0) * p1 + j + q1) * p2 + q2;
                    dst[at..at + d2].copy_from_slice(&src[(i * d1 + j) * d2..][..d2]);
                }
            }
        });
    padded
}

/// `[B, cin, cells + tail]` (the tail belongs to the last channel) -> `[B, cells, cin]` plus the
/// tail's cells as zero rows.
fn channels_last(padded: &[f32], batch: usize, cin: usize, cells: usize) -> Vec<f32> {
    let tail = padded.len() - batch * cin * cells;
    let mut out = vec![0f32; (batch * cells + tail) * cin];
    out[..batch * cells * cin]
        .par_chunks_mut(cells * cin)
        .enumerate()
        .for_each(|(b, dst)| {
            for ci in 0..cin {
                let src = &padded[(b * cin + ci) * cells..][..cells];
                for (cell, &v) in src.iter().enumerate() {
                    dst[cell * cin + ci] = v;
                }
            }
        });
    out
}

/// `[cout, cin, kvol]` -> `[kvol, cout, cin]`, or back with `inverse`.
fn weights_tap_major(w: &[f32], cout: usize, cin: usize, kvol: usize, inverse: bool) -> Vec<f32> {
    let mut t = vec![0f32; w.len()];
    for co in 0..cout {
        for ci in 0..cin {
            for tap in 0..kvol {
                let (burn, tap_major) =
                    ((co * cin + ci) * kvol + tap, (tap * cout + co) * cin + ci);
                if inverse {
                    t[burn] = w[tap_major];
                } else {
                    t[tap_major] = w[burn];
                }
            }
        }
    }
    t
}

/// The forward output, written by several tasks at once, each to rows no other task writes.
#[derive(Clone, Copy)]
struct SharedOut(*mut f32);

// SAFETY: tasks write disjoint rows (see `write`), and the buffer outlives the parallel loop.
unsafe impl Send for SharedOut {}
// SAFETY: as above.
unsafe impl Sync for SharedOut {}

impl SharedOut {
    /// # Safety
    /// `at + src.len()` must lie inside the buffer, and no other task may write those floats.
    unsafe fn write(self, at: usize, src: &[f32]) {
        // SAFETY: the caller's contract.
        unsafe { std::ptr::copy_nonoverlapping(src.as_ptr(), self.0.add(at), src.len()) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{max_abs_diff, on_threads, random_values};

    /// Plain loops, the definition of the convolution Burn's `conv3d` computes.
    fn reference(shape: &DenseConvShape, x: &[f32], w: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
        let [d0, d1, d2] = shape.input;
        let [o0, o1, o2] = shape.output();
        let [k0, k1, k2] = shape.kernel;
        let [q0, q1, q2] = shape.padding.map(|p| p as isize);
        let [s0, s1, s2] = shape.stride.map(|s| s as isize);
        let mut out = vec![0f32; shape.batch * shape.cout * o0 * o1 * o2];
        for b in 0..shape.batch {
            for co in 0..shape.cout {
                for (i, j, l) in grid([o0, o1, o2]) {
                    let mut s = bias.map_or(0.0, |bias| bias[co]);
                    for ci in 0..shape.cin {
                        for (a0, a1, a2) in grid([k0, k1, k2]) {
                            let u = s0 * i as isize + a0 as isize - q0;
                            let v = s1 * j as isize + a1 as isize - q1;
                            let z = s2 * l as isize + a2 as isize - q2;
                            let inside = (0..d0 as isize).contains(&u)
                                && (0..d1 as isize).contains(&v)
                                && (0..d2 as isize).contains(&z);
                            if inside {
                                let xi = (((b * shape.cin + ci) * d0 + u as usize) * d1
                                    + v as usize)
                                    * d2
                                    + z as usize;
                                let wi = (((co * shape.cin + ci) * k0 + a0) * k1 + a1) * k2 + a2;
                                s += w[wi] * x[xi];
                            }
                        }
                    }
                    out[(((b * shape.cout + co) * o0 + i) * o1 + j) * o2 + l] = s;
                }
            }
        }
        out
    }

    fn grid([n0, n1, n2]: [usize; 3]) -> impl Iterator<Item = (usize, usize, usize)> {
        (0..n0).flat_map(move |i| (0..n1).flat_map(move |j| (0..n2).map(move |l| (i, j, l))))
    }

    /// The kernel shapes of the model (AIC's `k x 1 x 1` on each axis, 3x3x3, the coarse network's
    /// 3x3x3 and 4x4x4 stride 2, ResNet's 7x7 stride-2 stem and 1x1 stride-2 shortcut as grids one
    /// voxel deep) and odd ones: unpadded, under-padded, a padding of `k - 1` or of `k` (strided),
    /// kernels shorter than their stride, mixed strides, channel counts with vector tails.
    fn shapes() -> Vec<DenseConvShape> {
        let s = |batch, cin, cout, input, kernel, padding| DenseConvShape {
            batch,
            cin,
            cout,
            input,
            kernel,
            padding,
            stride: [1; 3],
        };
        let strided = |shape: DenseConvShape, stride| DenseConvShape { stride, ..shape };
        vec![
            s(2, 5, 7, [6, 5, 7], [3, 1, 1], [1, 0, 0]),
            s(1, 8, 9, [5, 6, 7], [1, 5, 1], [0, 2, 0]),
            s(2, 3, 17, [4, 5, 9], [1, 1, 7], [0, 0, 3]),
            s(1, 16, 16, [6, 5, 7], [3, 3, 3], [1, 1, 1]),
            s(1, 4, 3, [5, 4, 6], [2, 3, 4], [0, 2, 1]),
            s(2, 2, 33, [3, 40, 5], [3, 3, 3], [2, 0, 1]),
            strided(s(2, 5, 7, [9, 6, 7], [3, 3, 3], [1, 1, 1]), [2, 2, 2]),
            strided(s(1, 6, 4, [8, 6, 10], [4, 4, 4], [1, 1, 1]), [2, 2, 2]),
            strided(s(1, 3, 9, [1, 13, 10], [1, 7, 7], [0, 3, 3]), [1, 2, 2]),
            strided(s(2, 6, 5, [1, 8, 9], [1, 1, 1], [0, 0, 0]), [1, 2, 2]),
            strided(s(1, 4, 3, [7, 8, 5], [1, 2, 1], [0, 2, 0]), [3, 3, 2]),
            strided(s(2, 3, 6, [10, 5, 6], [4, 3, 2], [1, 1, 0]), [3, 1, 2]),
        ]
    }

    #[test]
    fn forward_matches_plain_loops() {
        for (n, shape) in shapes().iter().enumerate() {
            let seed = 10 * n as u64;
            let x = random_values(
                seed,
                shape.batch * shape.cin * shape.input.iter().product::<usize>(),
            );
            let w = random_values(seed + 1, shape.cout * shape.cin * shape.kernel_volume());
            let bias = random_values(seed + 2, shape.cout);
            for bias in [Some(bias.as_slice()), None] {
                let got = dense_conv_forward(shape, &x, &w, bias);
                let err = max_abs_diff(&got, &reference(shape, &x, &w, bias));
                assert!(err < 1e-4, "{shape:?}: max err {err}");
            }
        }
    }

    /// The backward kernels are the adjoints of the forward: `<g, conv(x)> = <conv_x^T g, x>` and
    /// `<g, conv_w(x)> = <dW, w>` (without bias the conv is linear in `x` and in `w`), and the bias
    /// gradient sums `g` per channel.
    #[test]
    fn backward_kernels_are_adjoints_of_the_forward() {
        let dot = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(p, q)| f64::from(*p) * f64::from(*q))
                .sum::<f64>()
        };
        for (n, shape) in shapes().iter().enumerate() {
            let seed = 100 + 10 * n as u64;
            let cells_out: usize = shape.output().iter().product();
            let x = random_values(
                seed,
                shape.batch * shape.cin * shape.input.iter().product::<usize>(),
            );
            let w = random_values(seed + 1, shape.cout * shape.cin * shape.kernel_volume());
            let g = random_values(seed + 2, shape.batch * shape.cout * cells_out);
            let lhs = dot(&g, &dense_conv_forward(shape, &x, &w, None));
            let gx = dense_conv_backward_input(shape, &g, &w);
            let gw = dense_conv_backward_weight(shape, &x, &g);
            let scale = 1.0 + lhs.abs();
            assert!(
                (lhs - dot(&gx, &x)).abs() / scale < 1e-4,
                "input adjoint {shape:?}"
            );
            assert!(
                (lhs - dot(&gw, &w)).abs() / scale < 1e-4,
                "weight adjoint {shape:?}"
            );
            let gb = dense_conv_backward_bias(&g, shape.batch, shape.cout);
            for co in 0..shape.cout {
                let s: f32 = (0..shape.batch)
                    .flat_map(|b| &g[(b * shape.cout + co) * cells_out..][..cells_out])
                    .sum();
                assert!((gb[co] - s).abs() < 1e-3, "bias {shape:?}");
            }
        }
    }

    /// 1 and 2 threads give bit-identical forward and backward results, at stride 1 and 2.
    #[test]
    fn results_are_identical_for_one_and_two_threads() {
        for stride in [[1; 3], [2; 3]] {
            let shape = DenseConvShape {
                batch: 2,
                cin: 8,
                cout: 24,
                input: [12, 10, 9],
                kernel: [3, 3, 3],
                padding: [1, 1, 1],
                stride,
            };
            let [x_len, w_len, _] = shape.lengths();
            let x = random_values(1, x_len);
            let w = random_values(2, w_len);
            let b = random_values(3, shape.cout);
            let run = |threads: usize| {
                on_threads(threads, || {
                    let y = dense_conv_forward(&shape, &x, &w, Some(&b));
                    let gx = dense_conv_backward_input(&shape, &y, &w);
                    let gw = dense_conv_backward_weight(&shape, &x, &y);
                    let gb = dense_conv_backward_bias(&y, shape.batch, shape.cout);
                    [y, gx, gw, gb]
                })
            };
            let (one, two) = (run(1), run(2));
            for (what, (a, b)) in ["forward", "input grad", "weight grad", "bias grad"]
                .iter()
                .zip(one.iter().zip(&two))
            {
                assert!(
                    a.iter().zip(b).all(|(p, q)| p.to_bits() == q.to_bits()),
                    "{what} at stride {stride:?}"
                );
            }
        }
    }

    #[test]
    fn unsupported_shapes_are_named() {
        let shape = DenseConvShape {
            batch: 1,
            cin: 1,
            cout: 1,
            input: [4, 4, 2],
            kernel: [3, 3, 5],
            padding: [3, 1, 1],
            stride: [1; 3],
        };
        assert_eq!(
            shape.unsupported().as_deref(),
            Some("padding 3 >= kernel size 3 on axis 0")
        );
        let shape = DenseConvShape {
            padding: [1, 1, 1],
            ..shape
        };
        assert_eq!(
            shape.unsupported().as_deref(),
            Some("input size 2 + 2 x padding 1 < kernel size 5 on axis 2")
        );
    }
}
