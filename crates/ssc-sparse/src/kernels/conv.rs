//! Sparse-convolution kernels on plain `f32` slices: forward, input gradient (the forward kernel
//! run on the transposed rulebook with transposed weights) and weight/bias gradients.
//!
//! Layouts: features are row-major `[rows, channels]` (channels last); weights are
//! `[K^3, Cin, Cout]` (offset-major, see [`crate::rulebook`] for the offset order).
//!
//! Parallelism: outputs are cut into fixed-size tiles and each rayon task owns one tile, so no
//! two tasks write the same memory (no atomics, no locks). The weight gradient is split into
//! fixed-size chunks of pairs whose partial sums are added in chunk order. Nothing depends on the
//! thread count, so results are bit-identical for 1, 2 or 64 threads.

use rayon::prelude::*;

use super::microkernel::{Isa, MR_MAX, ONE_TAP, block};
use crate::rulebook::{Rulebook, TILE_ROWS, TiledMap};

/// Pairs per weight-gradient task (fixed, so the reduction order is thread-independent).
const WEIGHT_GRAD_CHUNK: usize = 4096;
/// Rows per bias-gradient task.
const BIAS_GRAD_CHUNK: usize = 8192;

/// Forward sparse convolution.
///
/// # Shapes
/// `x`: `[rb.input_len(), cin]`, `weight`: `[K^3, cin, cout]`, `bias`: `[cout]` ->
/// `[rb.output_len(), cout]`.
///
/// # Panics
/// If a slice length disagrees with the shapes.
pub fn conv_forward(
    rb: &Rulebook,
    x: &[f32],
    cin: usize,
    weight: &[f32],
    bias: Option<&[f32]>,
    cout: usize,
) -> Vec<f32> {
    check_len("x", x.len(), rb.input_len() * cin);
    check_len("weight", weight.len(), rb.kernel_volume() * cin * cout);
    if let Some(b) = bias {
        check_len("bias", b.len(), cout);
    }
    gather_conv(&rb.forward, x, cin, weight, bias, cout)
}

/// Gradient of the loss with respect to the input features: the forward kernel on the
/// transposed rulebook with `W[k]^T`.
///
/// # Shapes
/// `grad_out`: `[rb.output_len(), cout]`, `weight`: `[K^3, cin, cout]` -> `[rb.input_len(), cin]`.
///
/// # Panics
/// If a slice length disagrees with the shapes.
pub fn conv_backward_input(
    rb: &Rulebook,
    grad_out: &[f32],
    weight: &[f32],
    cin: usize,
    cout: usize,
) -> Vec<f32> {
    check_len("grad_out", grad_out.len(), rb.output_len() * cout);
    check_len("weight", weight.len(), rb.kernel_volume() * cin * cout);
    let weight_t = transpose_weights(weight, rb.kernel_volume(), cin, cout);
    gather_conv(&rb.transposed, grad_out, cout, &weight_t, None, cin)
}

/// Gradient with respect to the weights: `dW[k] = sum over pairs (i, o) of offset k of
/// x[i]^T grad_out[o]`.
///
/// # Shapes
/// `x`: `[rb.input_len(), cin]`, `grad_out`: `[rb.output_len(), cout]` -> `[K^3, cin, cout]`.
///
/// # Panics
/// If a slice length disagrees with the shapes.
pub fn conv_backward_weight(
    rb: &Rulebook,
    x: &[f32],
    grad_out: &[f32],
    cin: usize,
    cout: usize,
) -> Vec<f32> {
    check_len("x", x.len(), rb.input_len() * cin);
    check_len("grad_out", grad_out.len(), rb.output_len() * cout);
    let k3 = rb.kernel_volume();
    let mut tasks = Vec::new();
    for k in 0..k3 {
        let n = rb.pairs(k).0.len();
        let mut lo = 0;
        while lo < n {
            let hi = (lo + WEIGHT_GRAD_CHUNK).min(n);
            tasks.push((k, lo, hi));
            lo = hi;
        }
    }
    let isa = Isa::detect();
    let partials: Vec<Vec<f32>> = tasks
        .par_iter()
        .map_init(
            || (Vec::<f32>::new(), Vec::<f32>::new()),
            |(a_buf, g_buf), &(k, lo, hi)| {
                let (ins, outs) = rb.pairs(k);
                let p = hi - lo;
                gather_rows(a_buf, x, cin, &ins[lo..hi]);
                gather_rows(g_buf, grad_out, cout, &outs[lo..hi]);
                let mut part = vec![0f32; cin * cout];
                let mut ci0 = 0;
                while ci0 < cin {
                    let rows = isa.rows_for(cin - ci0);
                    let mut a = [std::ptr::null::<f32>(); MR_MAX];
                    let mut c = [std::ptr::null_mut::<f32>(); MR_MAX];
                    let (a_base, c_base) = (a_buf.as_ptr(), part.as_mut_ptr());
                    for r in 0..rows {
                        // SAFETY: ci0 + r < cin, inside the buffers.
                        a[r] = unsafe { a_base.add(ci0 + r) };
                        c[r] = unsafe { c_base.add((ci0 + r) * cout) };
                    }
                    // SAFETY: a(t) = a_buf[t * cin + ci0 + r] with t < p; b(t) = g_buf[t * cout..]
                    // for cout floats; c rows are disjoint rows of `part`.
                    unsafe {
                        block(
                            isa,
                            rows,
                            &a,
                            cin,
                            g_buf.as_ptr(),
                            cout,
                            p,
                            ONE_TAP,
                            &c,
                            cout,
                        )
                    };
                    ci0 += rows;
                }
                part
            },
        )
        .collect();
    let mut grad = vec![0f32; k3 * cin * cout];
    for (&(k, _, _), part) in tasks.iter().zip(&partials) {
        let dst = &mut grad[k * cin * cout..(k + 1) * cin * cout];
        dst.iter_mut().zip(part).for_each(|(d, s)| *d += s);
    }
    grad
}

/// `buf` = the rows `rows` of `src`, each `width` floats, one after the other.
///
/// The MS-GRU's rows are 8 to 64 floats, where a `memcpy` call per row cost more than the copy (4 % of a
/// synth-tiny training step): at those widths the copy has a fixed length and is inlined.
fn gather_rows(buf: &mut Vec<f32>, src: &[f32], width: usize, rows: &[u32]) {
    fn copy<const W: usize>(buf: &mut [f32], src: &[f32], rows: &[u32]) {
        for (dst, &i) in buf.chunks_exact_mut(W).zip(rows) {
            let i = i as usize;
            dst.copy_from_slice(&src[i * W..(i + 1) * W]);
        }
    }
    buf.clear();
    buf.resize(rows.len() * width, 0.0);
    match width {
        8 => copy::<8>(buf, src, rows),
        16 => copy::<16>(buf, src, rows),
        32 => copy::<32>(buf, src, rows),
        64 => copy::<64>(buf, src, rows),
        _ => {
            for (dst, &i) in buf.chunks_exact_mut(width.max(1)).zip(rows) {
                let i = i as usize;
                dst.copy_from_slice(&src[i * width..(i + 1) * width]);
            }
        }
    }
}

/// Gradient with respect to the bias: the column sums of `grad_out`.
///
/// # Shapes
/// `grad_out`: `[rows, cout]` -> `[cout]`.
pub fn conv_backward_bias(grad_out: &[f32], cout: usize) -> Vec<f32> {
    let partials: Vec<Vec<f32>> = grad_out
        .par_chunks(BIAS_GRAD_CHUNK * cout.max(1))
        .map(|chunk| {
            let mut s = vec![0f32; cout];
            for row in chunk.chunks_exact(cout) {
                s.iter_mut().zip(row).for_each(|(a, b)| *a += b);
            }
            s
        })
        .collect();
    let mut sum = vec![0f32; cout];
    for p in &partials {
        sum.iter_mut().zip(p).for_each(|(a, b)| *a += b);
    }
    sum
}

/// `[K^3, cin, cout]` -> `[K^3, cout, cin]`.
fn transpose_weights(weight: &[f32], k3: usize, cin: usize, cout: usize) -> Vec<f32> {
    let mut t = vec![0f32; weight.len()];
    for k in 0..k3 {
        let w = &weight[k * cin * cout..(k + 1) * cin * cout];
        let d = &mut t[k * cin * cout..(k + 1) * cin * cout];
        for ci in 0..cin {
            for co in 0..cout {
                d[co * cin + ci] = w[ci * cout + co];
            }
        }
    }
    t
}

/// `out[d] = bias + sum over entries (s, k) of row d of `map`: src[s] . W[k]`, with `W[k]` a
/// `[c_src, c_dst]` block of `weights`. Output-tiled; see the module docs.
pub(crate) fn gather_conv(
    map: &TiledMap,
    src: &[f32],
    c_src: usize,
    weights: &[f32],
    bias: Option<&[f32]>,
    c_dst: usize,
) -> Vec<f32> {
    let n_dst = map.rows;
    let mut out = vec![0f32; n_dst * c_dst];
    if c_dst == 0 || n_dst == 0 {
        return out;
    }
    let k3 = weights.len() / (c_src * c_dst).max(1);
    let isa = Isa::detect();
    let block_len = c_src * c_dst;
    out.par_chunks_mut(TILE_ROWS * c_dst)
        .enumerate()
        .for_each(|(t, acc)| {
            match bias {
                Some(b) => acc
                    .chunks_exact_mut(c_dst)
                    .for_each(|row| row.copy_from_slice(b)),
                None => acc.fill(0.0),
            }
            let bucket = &map.bucket[t * (k3 + 1)..(t + 1) * (k3 + 1)];
            let (e_end, acc_base) = (bucket[k3] as usize, acc.as_mut_ptr());
            for k in 0..k3 {
                let w = weights[k * block_len..(k + 1) * block_len].as_ptr();
                let (mut lo, hi) = (bucket[k] as usize, bucket[k + 1] as usize);
                while lo < hi {
                    let rows = isa.rows_for(hi - lo);
                    // The rows of the next group are scattered: fetch them while this one computes.
                    for &s in &map.src
                        [(lo + rows).min(e_end)..(lo + rows + isa.rows_per_block()).min(e_end)]
                    {
                        prefetch_row(&src[s as usize * c_src..(s as usize + 1) * c_src]);
                    }
                    let mut a = [std::ptr::null::<f32>(); MR_MAX];
                    let mut c = [std::ptr::null_mut::<f32>(); MR_MAX];
                    for r in 0..rows {
                        let s = map.src[lo + r] as usize;
                        a[r] = src[s * c_src..(s + 1) * c_src].as_ptr();
                        // SAFETY: local < TILE_ROWS rows of this tile (checked when built).
                        c[r] = unsafe { acc_base.add(map.local[lo + r] as usize * c_dst) };
                    }
                    // SAFETY: a rows hold c_src floats (stride 1), W[k] is c_src x c_dst, and the c
                    // rows are distinct (one entry per (row, offset)) rows of this tile.
                    unsafe { block(isa, rows, &a, 1, w, c_dst, c_src, ONE_TAP, &c, c_dst) };
                    lo += rows;
                }
            }
        });
    out
}

/// Hints the cache to load `row` (every 64-byte line of it).
#[inline(always)]
fn prefetch_row(row: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    for line in row.chunks(16) {
        // SAFETY: prefetching is a hint; the pointer is in bounds and is never dereferenced.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                line.as_ptr().cast(),
            );
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = row;
}

/// Panics naming the slice when its length is not the shapes'.
pub(super) fn check_len(what: &str, actual: usize, expected: usize) {
    assert_eq!(
        actual, expected,
        "{what}: expected {expected} floats, got {actual}"
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::active_set::IndexKind;
    use crate::reference;
    use crate::testutil::{max_abs_diff, on_threads, random_set, random_values};

    const OCCUPANCIES: [f64; 4] = [0.0, 0.01, 0.3, 1.0];

    fn rulebooks(
        set: &std::sync::Arc<crate::ActiveSet>,
        k: usize,
    ) -> [std::sync::Arc<Rulebook>; 2] {
        [
            Rulebook::submanifold(set, k).unwrap(),
            Rulebook::regular(set, k).unwrap(),
        ]
    }

    fn output_set<'a>(rb: &'a Rulebook, input: &'a crate::ActiveSet) -> &'a crate::ActiveSet {
        rb.output_set().map_or(input, |s| s.as_ref())
    }

    /// Submanifold output = dense conv of the zero-filled grid at the active sites; regular
    /// output = the same on D(A); kernels 1, 3, 5, occupancy 0 / 1% / 30% / 100%, both index
    /// kinds, channel counts with vector tails (5, 33).
    #[test]
    fn forward_matches_dense_reference() {
        for (k, cin, cout) in [(1, 3, 5), (3, 4, 33), (5, 2, 7), (3, 16, 16)] {
            for (n, &occ) in OCCUPANCIES.iter().enumerate() {
                let kind = if n % 2 == 0 {
                    IndexKind::Dense
                } else {
                    IndexKind::Hash
                };
                let set = random_set(n as u64 + 10 * k as u64, 2, [6, 5, 7], occ, kind);
                let x = random_values(1, set.len() * cin);
                let w = random_values(2, k * k * k * cin * cout);
                let b = random_values(3, cout);
                for rb in rulebooks(&set, k) {
                    let got = conv_forward(&rb, &x, cin, &w, Some(&b), cout);
                    let out = output_set(&rb, &set);
                    let want = reference::sparse_conv3d(&set, out, &x, cin, &w, Some(&b), k, cout);
                    let err = max_abs_diff(&got, &want);
                    assert!(err < 1e-4, "{:?} k{k} occ {occ}: max err {err}", rb.kind());
                }
            }
        }
    }

    /// The backward kernels are the adjoints of the forward: for a random `g`,
    /// `<g, conv(x)> = <conv_x^T g, x>` and `<g, conv_w(x)> = <dW, w>` (the conv is linear in
    /// `x` and in `w` without bias), and the bias gradient is the column sum of `g`.
    #[test]
    fn backward_kernels_are_adjoints_of_the_forward() {
        // 8 to 64 channels take the weight gradient's fixed-width row copies, the others the general one.
        for (k, cin, cout) in [(1, 3, 5), (3, 6, 17), (5, 2, 3), (3, 8, 16), (1, 32, 64)] {
            for (n, &occ) in OCCUPANCIES.iter().enumerate() {
                let set = random_set(100 + n as u64, 1, [5, 6, 4], occ, IndexKind::Auto);
                for rb in rulebooks(&set, k) {
                    let x = random_values(4, set.len() * cin);
                    let w = random_values(5, k * k * k * cin * cout);
                    let g = random_values(6, rb.output_len() * cout);
                    let y = conv_forward(&rb, &x, cin, &w, None, cout);
                    let dot = |a: &[f32], b: &[f32]| {
                        a.iter()
                            .zip(b)
                            .map(|(p, q)| f64::from(*p) * f64::from(*q))
                            .sum::<f64>()
                    };
                    let lhs = dot(&g, &y);
                    let gx = conv_backward_input(&rb, &g, &w, cin, cout);
                    let gw = conv_backward_weight(&rb, &x, &g, cin, cout);
                    let scale = 1.0 + lhs.abs();
                    assert!(
                        (lhs - dot(&gx, &x)).abs() / scale < 1e-4,
                        "input adjoint {:?} k{k} occ {occ}",
                        rb.kind()
                    );
                    assert!(
                        (lhs - dot(&gw, &w)).abs() / scale < 1e-4,
                        "weight adjoint {:?} k{k} occ {occ}",
                        rb.kind()
                    );
                    let gb = conv_backward_bias(&g, cout);
                    for co in 0..cout {
                        let s: f32 = (0..rb.output_len()).map(|o| g[o * cout + co]).sum();
                        assert!((gb[co] - s).abs() < 1e-4);
                    }
                }
            }
        }
    }

    /// 1 and 2 threads give bit-identical forward and backward results.
    #[test]
    fn results_are_identical_for_one_and_two_threads() {
        let set = random_set(7, 1, [12, 10, 9], 0.3, IndexKind::Auto);
        let (cin, cout) = (8, 24);
        let x = random_values(8, set.len() * cin);
        let w = random_values(9, 27 * cin * cout);
        let b = random_values(10, cout);
        let run = |threads: usize| {
            on_threads(threads, || {
                rulebooks(&set, 3)
                    .iter()
                    .map(|rb| {
                        let y = conv_forward(rb, &x, cin, &w, Some(&b), cout);
                        let gx = conv_backward_input(rb, &y, &w, cin, cout);
                        let gw = conv_backward_weight(rb, &x, &y, cin, cout);
                        let gb = conv_backward_bias(&gx, cin);
                        (y, gx, gw, gb)
                    })
                    .collect::<Vec<_>>()
            })
        };
        let (one, two) = (run(1), run(2));
        for (a, b) in one.iter().zip(&two) {
            assert!(
                a.0.iter()
                    .zip(&b.0)
                    .all(|(p, q)| p.to_bits() == q.to_bits()),
                "forward"
            );
            assert!(
                a.1.iter()
                    .zip(&b.1)
                    .all(|(p, q)| p.to_bits() == q.to_bits()),
                "input grad"
            );
            assert!(
                a.2.iter()
                    .zip(&b.2)
                    .all(|(p, q)| p.to_bits() == q.to_bits()),
                "weight grad"
            );
            assert!(
                a.3.iter()
                    .zip(&b.3)
                    .all(|(p, q)| p.to_bits() == q.to_bits()),
                "bias grad"
            );
        }
    }
}
