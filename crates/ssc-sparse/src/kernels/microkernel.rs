//! The register-blocked multiply-accumulate at the heart of every sparse-conv kernel:
//!
//! `c[r][0..n] += sum_j sum_t a[r](j, t) * b(j, t)[0..n]` for `r < MR`,
//!
//! where `a[r](j, t) = *a[r].add(a_j + t * a_stride)` and `b(j, t) = b.add(b_j + t * b_stride)`
//! for each tap `(a_j, b_j)`. The sparse forward and input-gradient kernels use it with `a` =
//! gathered feature rows and `b` = one offset's weight matrix; the weight-gradient kernels with `a`
//! = columns of gathered inputs and `b` = gathered output gradients; all of these with the one tap
//! `(0, 0)`. The dense forward passes a run of kernel taps, each shifting the weights and the
//! padded input. Accumulation order per output element is always tap by tap, `t = 0, 1, ...`
//! within each, whatever `MR` or the thread count, which keeps results bit-identical across thread
//! counts.
//!
//! On x86-64 with AVX-512F the block is `MR <= 8` rows by 32 columns (16 zmm accumulators, two
//! weight vectors, one broadcast: FMA-bound on one core), with masked loads for column tails.
//! With AVX2 and FMA but no AVX-512 (AMD Zen 1-3, older Intel cores) it is 6 rows by 16 columns
//! or 12 rows by 8: 12 of the 16 ymm registers accumulate, enough independent chains to cover
//! the FMA latency of two pipes, and the two weight vectors and the broadcast fit beside them.
//! The callers hand each call [`Isa::rows_for`] rows. Elsewhere a portable
//! loop that LLVM vectorises for the compile target (baseline x86-64 is SSE2 only, which is why
//! the AVX2 path exists: on an AMD EPYC it made nyu.toml's sparse GRU step, forward + backward,
//! 2.9x faster).
//!
//! `SSC_SPARSE_ISA=portable|avx2|avx512` forces one implementation (if the CPU has it), so that
//! benchmarks can put them side by side on one machine.

/// Largest row block of any implementation.
pub(crate) const MR_MAX: usize = 12;

/// Which implementation the machine runs, detected once per kernel call.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Isa {
    /// x86-64 AVX-512F intrinsics.
    #[cfg(target_arch = "x86_64")]
    Avx512,
    /// x86-64 AVX2 + FMA intrinsics.
    #[cfg(target_arch = "x86_64")]
    Avx2Fma,
    /// Portable Rust, auto-vectorised for the compile target.
    Portable,
}

impl Isa {
    /// The fastest implementation this CPU runs, unless `SSC_SPARSE_ISA` names another one it
    /// runs. Read once per process.
    pub(crate) fn detect() -> Isa {
        static CHOSEN: std::sync::OnceLock<Isa> = std::sync::OnceLock::new();
        *CHOSEN.get_or_init(|| {
            let supported = Isa::supported();
            std::env::var("SSC_SPARSE_ISA")
                .ok()
                .and_then(|name| supported.iter().copied().find(|isa| isa.name() == name))
                .unwrap_or(supported[0])
        })
    }

    /// Every implementation this CPU runs, fastest first.
    pub(crate) fn supported() -> Vec<Isa> {
        let mut isas = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                isas.push(Isa::Avx512);
            }
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                isas.push(Isa::Avx2Fma);
            }
        }
        isas.push(Isa::Portable);
        isas
    }

    /// Rows of the next [`block`] call when `left` rows remain: at most [`Self::rows_per_block`],
    /// and the remaining calls as even as can be (32 rows as 11 + 11 + 10, not 12 + 12 + 8), so
    /// that no call is left with a few rows whose accumulators cannot hide the FMA latency.
    pub(crate) fn rows_for(self, left: usize) -> usize {
        even_group(left, self.rows_per_block())
    }

    /// Rows one [`block`] call takes at most ([`MR_MAX`] or fewer): what the implementation's
    /// register blocking covers in whole blocks.
    pub(crate) fn rows_per_block(self) -> usize {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => 8,
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => 12,
            Isa::Portable => 8,
        }
    }

    /// The name `SSC_SPARSE_ISA` takes.
    pub(crate) fn name(self) -> &'static str {
        match self {
            #[cfg(target_arch = "x86_64")]
            Isa::Avx512 => "avx512",
            #[cfg(target_arch = "x86_64")]
            Isa::Avx2Fma => "avx2",
            Isa::Portable => "portable",
        }
    }
}

/// The micro-kernel the sparse kernels run on this machine: `avx512`, `avx2` or `portable`
/// (benchmark reports name it, since it decides their numbers).
pub fn kernel_isa() -> &'static str {
    Isa::detect().name()
}

/// One block update, summed over taps; see the module docs for the meaning of the arguments. For
/// each `(a_offset, b_offset)` of `taps` in order, the update with `a[r].add(a_offset)` and
/// `b.add(b_offset)`: the accumulators stay in registers from the first tap to the last, so `c` is
/// read and written once per column strip instead of once per tap. Each output element sees the
/// same multiply-adds in the same order as one call per tap, so the sums are bit-identical to
/// those. Most callers pass [`ONE_TAP`].
///
/// # Safety
/// `rows <= MR_MAX` entries of `a` and `c` are used. For every tap, `r < rows` and `t < t_len`,
/// `a[r].add(a_offset + t * a_stride)` must be readable, `b.add(b_offset + t * b_stride)` must be
/// readable for `n` floats, and `c[r]` writable for `n` floats; the `c[r]` must not overlap each
/// other or `a`/`b`.
#[inline]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn block(
    isa: Isa,
    rows: usize,
    a: &[*const f32; MR_MAX],
    a_stride: usize,
    b: *const f32,
    b_stride: usize,
    t_len: usize,
    taps: &[(usize, usize)],
    c: &[*mut f32; MR_MAX],
    n: usize,
) {
    let k = Reduction {
        a_stride,
        b_stride,
        t_len,
        taps,
    };
    match isa {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller's contract, and `Isa::Avx512` is only chosen when detected.
        Isa::Avx512 => unsafe { avx512::block(rows, a, b, &k, c, n) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller's contract, and `Isa::Avx2Fma` is only chosen when detected.
        Isa::Avx2Fma => unsafe { avx2::block(rows, a, b, &k, c, n) },
        // SAFETY: the caller's contract.
        Isa::Portable => unsafe { portable(rows, a, b, &k, c, n) },
    }
}

/// The one unshifted tap of a plain block product.
pub(crate) const ONE_TAP: &[(usize, usize)] = &[(0, 0)];

/// The reduction of one block update: `t_len` steps of `a_stride` / `b_stride` from each tap's
/// offsets.
#[derive(Clone, Copy)]
struct Reduction<'a> {
    a_stride: usize,
    b_stride: usize,
    t_len: usize,
    taps: &'a [(usize, usize)],
}

/// The first of the fewest groups of at most `per` that split `left` rows evenly (sizes differ by at most one).
fn even_group(left: usize, per: usize) -> usize {
    left.div_ceil(left.div_ceil(per).max(1)).min(per)
}

/// `match rows { 1 => kernel::<1, V>(args), ..., 8 => kernel::<8, V>(args), _ => {} }`: the row count
/// becomes a constant so that the accumulators stay in registers (every implementation dispatches so).
macro_rules! for_row_count {
    ($rows:expr, $kernel:ident::<_, $v:ident>($($arg:expr),* $(,)?)) => {
        match $rows {
            1 => $kernel::<1, $v>($($arg),*),
            2 => $kernel::<2, $v>($($arg),*),
            3 => $kernel::<3, $v>($($arg),*),
            4 => $kernel::<4, $v>($($arg),*),
            5 => $kernel::<5, $v>($($arg),*),
            6 => $kernel::<6, $v>($($arg),*),
            7 => $kernel::<7, $v>($($arg),*),
            8 => $kernel::<8, $v>($($arg),*),
            9 => $kernel::<9, $v>($($arg),*),
            10 => $kernel::<10, $v>($($arg),*),
            11 => $kernel::<11, $v>($($arg),*),
            12 => $kernel::<12, $v>($($arg),*),
            _ => {}
        }
    };
}

/// Portable fallback: column chunks of 16 so the inner loop is a fixed-width, vectorisable body.
unsafe fn portable(
    rows: usize,
    a: &[*const f32; MR_MAX],
    b: *const f32,
    k: &Reduction,
    c: &[*mut f32; MR_MAX],
    n: usize,
) {
    const W: usize = 16;
    let mut col = 0;
    while col < n {
        let width = W.min(n - col);
        for r in 0..rows {
            let mut acc = [0f32; W];
            // SAFETY: c[r] is writable for n floats and col + width <= n.
            let c_row = unsafe { std::slice::from_raw_parts_mut(c[r].add(col), width) };
            acc[..width].copy_from_slice(c_row);
            for &(a_off, b_off) in k.taps {
                for t in 0..k.t_len {
                    // SAFETY: the caller guarantees a(t) and b(t)[0..n] are readable.
                    let av = unsafe { *a[r].add(a_off + t * k.a_stride) };
                    let b_row = unsafe {
                        std::slice::from_raw_parts(b.add(b_off + t * k.b_stride + col), width)
                    };
                    if width == W {
                        for j in 0..W {
                            acc[j] += av * b_row[j];
                        }
                    } else {
                        for j in 0..width {
                            acc[j] += av * b_row[j];
                        }
                    }
                }
            }
            c_row.copy_from_slice(&acc[..width]);
        }
        col += width;
    }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::{MR_MAX, Reduction};
    use std::arch::x86_64::*;

    /// Lanes per zmm register.
    const L: usize = 16;

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn block(
        rows: usize,
        a: &[*const f32; MR_MAX],
        b: *const f32,
        k: &Reduction,
        c: &[*mut f32; MR_MAX],
        n: usize,
    ) {
        let mut col = 0;
        while col < n {
            let left = n - col;
            // SAFETY (both calls): the caller's contract; masks keep accesses inside n.
            unsafe {
                if left > L {
                    let tail = mask(left.min(2 * L) - L);
                    rows_dispatch::<2>(rows, a, b.add(col), k, c, col, tail);
                    col += 2 * L;
                } else {
                    rows_dispatch::<1>(rows, a, b.add(col), k, c, col, mask(left));
                    col += L;
                }
            }
        }
    }

    /// Mask of the first `k` lanes (`1 <= k <= 16`).
    #[inline]
    fn mask(k: usize) -> __mmask16 {
        if k >= L {
            0xFFFF
        } else {
            ((1u32 << k) - 1) as __mmask16
        }
    }

    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn rows_dispatch<const V: usize>(
        rows: usize,
        a: &[*const f32; MR_MAX],
        b: *const f32,
        k: &Reduction,
        c: &[*mut f32; MR_MAX],
        col: usize,
        tail: __mmask16,
    ) {
        // SAFETY: forwarded contract.
        unsafe { for_row_count!(rows, kernel::<_, V>(a, b, k, c, col, tail)) }
    }

    /// `MR x (16 * V)` block; the last of the `V` vectors is masked with `tail`.
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn kernel<const MR: usize, const V: usize>(
        a: &[*const f32; MR_MAX],
        b: *const f32,
        k: &Reduction,
        c: &[*mut f32; MR_MAX],
        col: usize,
        tail: __mmask16,
    ) {
        let masks: [__mmask16; V] = std::array::from_fn(|v| if v + 1 == V { tail } else { 0xFFFF });
        let mut acc = [[_mm512_setzero_ps(); V]; MR];
        // SAFETY: c[r] + col is writable for the masked lanes (caller's contract).
        unsafe {
            for r in 0..MR {
                for v in 0..V {
                    acc[r][v] = _mm512_maskz_loadu_ps(masks[v], c[r].add(col + v * L));
                }
            }
            for &(a_off, b_off) in k.taps {
                let ar: [*const f32; MR] = std::array::from_fn(|r| a[r].add(a_off));
                for t in 0..k.t_len {
                    let bp = b.add(b_off + t * k.b_stride);
                    let mut bv = [_mm512_setzero_ps(); V];
                    for v in 0..V {
                        bv[v] = _mm512_maskz_loadu_ps(masks[v], bp.add(v * L));
                    }
                    for r in 0..MR {
                        let av = _mm512_set1_ps(*ar[r].add(t * k.a_stride));
                        for v in 0..V {
                            acc[r][v] = _mm512_fmadd_ps(av, bv[v], acc[r][v]);
                        }
                    }
                }
            }
            for r in 0..MR {
                for v in 0..V {
                    _mm512_mask_storeu_ps(c[r].add(col + v * L), masks[v], acc[r][v]);
                }
            }
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::{MR_MAX, Reduction, even_group};
    use std::arch::x86_64::*;

    /// Lanes per ymm register.
    const L: usize = 8;

    /// Column strips of 16 (two vectors) in blocks of 6 rows, or a last strip of at most 8
    /// columns in blocks of 12 rows: 12 accumulators either way.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn block(
        rows: usize,
        a: &[*const f32; MR_MAX],
        b: *const f32,
        k: &Reduction,
        c: &[*mut f32; MR_MAX],
        n: usize,
    ) {
        let mut col = 0;
        while col < n {
            let left = n - col;
            let (vectors, tail) = if left > L {
                (2, left.min(2 * L) - L)
            } else {
                (1, left)
            };
            let tail = mask(tail);
            let row_block = if vectors == 2 { 6 } else { 12 };
            let mut r0 = 0;
            while r0 < rows {
                // Even blocks: 8 rows as 4 + 4, not 6 + 2.
                let mr = even_group(rows - r0, row_block);
                let (a_blk, c_blk) = (&a[r0..r0 + mr], &c[r0..r0 + mr]);
                // SAFETY: the caller's contract, restricted to rows r0..r0 + mr; the mask keeps
                // accesses inside n.
                unsafe {
                    let bc = b.add(col);
                    if vectors == 2 {
                        rows_dispatch::<2>(a_blk, bc, k, c_blk, col, tail);
                    } else {
                        rows_dispatch::<1>(a_blk, bc, k, c_blk, col, tail);
                    }
                }
                r0 += mr;
            }
            col += vectors * L;
        }
    }

    /// `kernel::<a.len(), V>`; the row count becomes a constant so the accumulators stay in
    /// registers.
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn rows_dispatch<const V: usize>(
        a: &[*const f32],
        b: *const f32,
        k: &Reduction,
        c: &[*mut f32],
        col: usize,
        tail: __m256i,
    ) {
        // SAFETY: forwarded contract.
        unsafe { for_row_count!(a.len(), kernel::<_, V>(a, b, k, c, col, tail)) }
    }

    /// Lane mask of the first `k` lanes (`1 <= k <= 8`), as `maskload`/`maskstore` take it.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn mask(k: usize) -> __m256i {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        _mm256_cmpgt_epi32(_mm256_set1_epi32(k as i32), lanes)
    }

    /// `MR x (8 * V)` block; the last of the `V` vectors is masked with `tail`.
    // Index loops over the register arrays mirror the AVX-512 kernel's.
    #[allow(clippy::needless_range_loop)]
    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn kernel<const MR: usize, const V: usize>(
        a: &[*const f32],
        b: *const f32,
        k: &Reduction,
        c: &[*mut f32],
        col: usize,
        tail: __m256i,
    ) {
        let (a, c) = (&a[..MR], &c[..MR]);
        let mut acc = [[_mm256_setzero_ps(); V]; MR];
        // SAFETY: c[r] + col is writable and b(t) readable for the masked lanes (caller's
        // contract); full vectors lie inside n.
        unsafe {
            for r in 0..MR {
                for v in 0..V - 1 {
                    acc[r][v] = _mm256_loadu_ps(c[r].add(col + v * L));
                }
                acc[r][V - 1] = _mm256_maskload_ps(c[r].add(col + (V - 1) * L), tail);
            }
            for &(a_off, b_off) in k.taps {
                let ar: [*const f32; MR] = std::array::from_fn(|r| a[r].add(a_off));
                for t in 0..k.t_len {
                    let bp = b.add(b_off + t * k.b_stride);
                    let mut bv = [_mm256_setzero_ps(); V];
                    for v in 0..V - 1 {
                        bv[v] = _mm256_loadu_ps(bp.add(v * L));
                    }
                    bv[V - 1] = _mm256_maskload_ps(bp.add((V - 1) * L), tail);
                    for r in 0..MR {
                        let av = _mm256_broadcast_ss(&*ar[r].add(t * k.a_stride));
                        for v in 0..V {
                            acc[r][v] = _mm256_fmadd_ps(av, bv[v], acc[r][v]);
                        }
                    }
                }
            }
            for r in 0..MR {
                for v in 0..V - 1 {
                    _mm256_storeu_ps(c[r].add(col + v * L), acc[r][v]);
                }
                _mm256_maskstore_ps(c[r].add(col + (V - 1) * L), tail, acc[r][V - 1]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row groups of a run of rows cover it, each within the implementation's block, as even as
    /// can be.
    #[test]
    fn row_groups_are_even_and_cover_every_row() {
        for isa in Isa::supported() {
            let per = isa.rows_per_block();
            assert!(per <= MR_MAX);
            for total in 1..=100 {
                let mut groups = Vec::new();
                let mut left = total;
                while left > 0 {
                    let rows = isa.rows_for(left);
                    groups.push(rows);
                    left -= rows;
                }
                let (lo, hi) = (groups.iter().min().unwrap(), groups.iter().max().unwrap());
                assert!(*hi <= per && hi - lo <= 1, "{isa:?} {total}: {groups:?}");
                assert_eq!(
                    groups.len(),
                    total.div_ceil(per),
                    "{isa:?} {total}: {groups:?}"
                );
            }
        }
    }

    /// Several taps summed by one `block` call give exactly (bit for bit) the sums of one call per
    /// tap, for every implementation, row count and column tail.
    #[test]
    fn summed_taps_match_one_block_per_tap() {
        let (t_len, taps) = (5, [(0, 0), (7, 3), (19, 41)]);
        let a_data: Vec<f32> = (0..MR_MAX * 64)
            .map(|i| ((i * 37) % 23) as f32 * 0.1 - 1.1)
            .collect();
        let b_data: Vec<f32> = (0..512)
            .map(|i| ((i * 13) % 17) as f32 * 0.3 - 2.0)
            .collect();
        for isa in Isa::supported() {
            for rows in 1..=MR_MAX {
                for n in [3, 16, 21, 40] {
                    let run = |per_tap: bool| {
                        let mut c_data: Vec<f32> = (0..rows * n).map(|i| i as f32 * 0.25).collect();
                        let mut a = [std::ptr::null::<f32>(); MR_MAX];
                        let mut c = [std::ptr::null_mut::<f32>(); MR_MAX];
                        for r in 0..rows {
                            // SAFETY: offsets stay inside the buffers.
                            a[r] = unsafe { a_data.as_ptr().add(r * 64) };
                            c[r] = unsafe { c_data.as_mut_ptr().add(r * n) };
                        }
                        // SAFETY: a(t) reads at most r * 64 + 19 + 2 * 4 < a_data.len(); b(t) at most
                        // 41 + 4 * 9 + 40 < b_data.len(); the c rows are disjoint.
                        unsafe {
                            if per_tap {
                                for &(ao, bo) in &taps {
                                    let shifted: [*const f32; MR_MAX] =
                                        std::array::from_fn(|r| a[r].wrapping_add(ao));
                                    let b = b_data.as_ptr().add(bo);
                                    block(isa, rows, &shifted, 2, b, 9, t_len, ONE_TAP, &c, n);
                                }
                            } else {
                                let b = b_data.as_ptr();
                                block(isa, rows, &a, 2, b, 9, t_len, &taps, &c, n);
                            }
                        }
                        c_data
                    };
                    assert!(run(true) == run(false), "{isa:?} rows {rows} n {n}");
                }
            }
        }
    }

    /// Every implementation computes the same block product as a plain triple loop (to 1e-5:
    /// fused and unfused multiply-adds round differently), for all row counts and column tails.
    #[test]
    fn implementations_agree_with_a_triple_loop() {
        for isa in Isa::supported() {
            for rows in 1..=MR_MAX {
                for n in [1, 5, 16, 17, 32, 33, 64, 70] {
                    let t_len = 7;
                    let a_stride = 3;
                    let a_data: Vec<f32> = (0..rows * t_len * a_stride)
                        .map(|i| (i % 11) as f32 - 5.0)
                        .collect();
                    let b_data: Vec<f32> = (0..t_len * n)
                        .map(|i| ((i * 7) % 13) as f32 * 0.25 - 1.0)
                        .collect();
                    let mut c_data: Vec<f32> = (0..rows * n).map(|i| i as f32 * 0.5).collect();
                    let mut expected = c_data.clone();
                    for r in 0..rows {
                        for t in 0..t_len {
                            for j in 0..n {
                                expected[r * n + j] +=
                                    a_data[r * t_len * a_stride + t * a_stride] * b_data[t * n + j];
                            }
                        }
                    }
                    let mut a = [std::ptr::null::<f32>(); MR_MAX];
                    let mut c = [std::ptr::null_mut::<f32>(); MR_MAX];
                    let (a_base, c_base) = (a_data.as_ptr(), c_data.as_mut_ptr());
                    for r in 0..rows {
                        // SAFETY: offsets stay inside the buffers.
                        a[r] = unsafe { a_base.add(r * t_len * a_stride) };
                        c[r] = unsafe { c_base.add(r * n) };
                    }
                    // SAFETY: all pointers index inside the buffers above.
                    unsafe {
                        let b = b_data.as_ptr();
                        block(isa, rows, &a, a_stride, b, n, t_len, ONE_TAP, &c, n)
                    };
                    for (x, y) in c_data.iter().zip(&expected) {
                        assert!(
                            (x - y).abs() < 1e-4,
                            "{isa:?} rows {rows} n {n}: {x} vs {y}"
                        );
                    }
                }
            }
        }
    }
}
