//! Rulebooks: which input site feeds which output site through which kernel offset, for
//! submanifold and regular stride-1 sparse convolution.
//!
//! Convention (PyTorch/Burn `conv3d` cross-correlation with "same" padding `k / 2`): the output at
//! site `p` is `sum_k W[k] . x[p + d_k]`, where `d_k = (dx, dy, dz)` with each component in
//! `-r..=r`, `r = k / 2`, and the offset index is `k = ((dx + r) * K + (dy + r)) * K + (dz + r)`,
//! i.e. `W[k]` is `weight[:, :, dx + r, dy + r, dz + r]` of a Burn `Conv3d` weight.
//! Submanifold convolution (Graham et al., "3D Semantic Segmentation with Submanifold Sparse
//! Convolutional Networks", CVPR 2018) computes outputs on the input set `A` only; the regular
//! sparse convolution computes them on `D(A)`, the input set dilated by the kernel, which is
//! exactly where a dense convolution of the zero-filled grid can be non-zero.

use std::sync::Arc;

use rayon::prelude::*;

use crate::active_set::{ActiveSet, linear_key};
use crate::error::SparseError;

/// Largest supported kernel size; offsets are stored as `u8` (5^3 = 125 < 256).
pub const MAX_KERNEL_SIZE: usize = 5;

/// Sites per rayon task when building rulebooks; fixed so that the result never depends on the
/// number of threads.
const BUILD_CHUNK: usize = 2048;

/// Which output set a rulebook maps to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RulebookKind {
    /// Outputs on the input sites `A` (submanifold convolution).
    Submanifold,
    /// Outputs on `D(A)`, the input set dilated by the kernel (regular sparse convolution).
    Regular,
}

/// Checks that `kernel_size` is odd and supported.
///
/// # Errors
/// [`SparseError::EvenKernel`], [`SparseError::KernelTooLarge`].
pub fn check_kernel_size(kernel_size: usize) -> Result<(), SparseError> {
    if kernel_size.is_multiple_of(2) {
        return Err(SparseError::EvenKernel { kernel_size });
    }
    if kernel_size > MAX_KERNEL_SIZE {
        return Err(SparseError::KernelTooLarge {
            kernel_size,
            max: MAX_KERNEL_SIZE,
        });
    }
    Ok(())
}

/// The kernel offsets `d_k` in offset-index order (see the module docs).
pub fn kernel_offsets(kernel_size: usize) -> Vec<[i64; 3]> {
    let r = (kernel_size / 2) as i64;
    let mut offsets = Vec::with_capacity(kernel_size.pow(3));
    for dx in -r..=r {
        for dy in -r..=r {
            for dz in -r..=r {
                offsets.push([dx, dy, dz]);
            }
        }
    }
    offsets
}

/// A compressed sparse-row map: for destination row `d`, the entries
/// `ptr[d]..ptr[d + 1]` name a source row and the kernel offset that links them, in ascending
/// offset order (for the transposed map of a submanifold rulebook: descending).
#[derive(Debug, Clone, Default)]
pub(crate) struct Csr {
    pub(crate) ptr: Vec<u32>,
    pub(crate) src: Vec<u32>,
    pub(crate) offset: Vec<u8>,
}

impl Csr {
    pub(crate) fn rows(&self) -> usize {
        self.ptr.len().saturating_sub(1)
    }
}

/// Destination rows per tile of a [`TiledMap`]: the kernels accumulate one tile of outputs at a
/// time (128 rows x 64 channels = 32 KiB, inside L1/L2) and parallelise over tiles.
pub(crate) const TILE_ROWS: usize = 128;

/// A [`Csr`] regrouped for the output-tiled kernels: for tile `t` and offset `k`, the entries
/// `bucket[t * (K^3 + 1) + k]..bucket[t * (K^3 + 1) + k + 1]` give the destination row inside the
/// tile (`local`) and the source row (`src`), in ascending destination order. Built once per
/// rulebook so the kernels do no sorting.
#[derive(Debug, Clone, Default)]
pub(crate) struct TiledMap {
    pub(crate) rows: usize,
    pub(crate) bucket: Vec<u32>,
    pub(crate) local: Vec<u16>,
    pub(crate) src: Vec<u32>,
}

impl TiledMap {
    fn from_csr(csr: &Csr, k3: usize) -> TiledMap {
        let rows = csr.rows();
        let tiles: Vec<(Vec<u32>, Vec<u16>, Vec<u32>)> = (0..rows.div_ceil(TILE_ROWS))
            .into_par_iter()
            .map(|t| {
                let r0 = t * TILE_ROWS;
                let r1 = (r0 + TILE_ROWS).min(rows);
                let (e0, e1) = (csr.ptr[r0] as usize, csr.ptr[r1] as usize);
                let mut starts = vec![0u32; k3 + 1];
                for &k in &csr.offset[e0..e1] {
                    starts[k as usize + 1] += 1;
                }
                for k in 0..k3 {
                    starts[k + 1] += starts[k];
                }
                let mut next = starts.clone();
                let mut local = vec![0u16; e1 - e0];
                let mut src = vec![0u32; e1 - e0];
                for r in r0..r1 {
                    for e in csr.ptr[r] as usize..csr.ptr[r + 1] as usize {
                        let k = csr.offset[e] as usize;
                        let at = next[k] as usize;
                        local[at] = (r - r0) as u16;
                        src[at] = csr.src[e];
                        next[k] += 1;
                    }
                }
                (starts, local, src)
            })
            .collect();
        let mut map = TiledMap {
            rows,
            ..TiledMap::default()
        };
        map.bucket.reserve(tiles.len() * (k3 + 1));
        map.local.reserve(csr.src.len());
        map.src.reserve(csr.src.len());
        for (starts, local, src) in tiles {
            let base = map.src.len() as u32;
            map.bucket.extend(starts.iter().map(|s| s + base));
            map.local.extend_from_slice(&local);
            map.src.extend_from_slice(&src);
        }
        map
    }
}

/// Multiply-accumulate counts of one convolution, sparse and its dense equivalent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MacCount {
    /// `sum over offsets of pairs x Cin x Cout`, centre pairs included.
    pub sparse: u64,
    /// The same convolution run densely on the full grid: `B*X*Y*Z x K^3 x Cin x Cout`.
    pub dense: u64,
}

/// The pairs of a sparse convolution, in the forms the kernels and the Burn-ops path need.
///
/// Build it with [`Rulebook::submanifold`] or [`Rulebook::regular`]; both return an
/// `Arc<Rulebook>` cached on the input set, so that every layer on the same set shares it.
#[derive(Debug)]
pub struct Rulebook {
    kind: RulebookKind,
    kernel_size: usize,
    input_len: usize,
    batch_size: usize,
    grid: [usize; 3],
    /// `Some(D(A))` for a regular rulebook; `None` for a submanifold one, whose outputs are the
    /// inputs (kept out so that the set's rulebook cache holds no cycle).
    output_set: Option<Arc<ActiveSet>>,
    /// Rows = outputs; entries = (input row, offset): the forward map.
    pub(crate) forward: TiledMap,
    /// Rows = inputs; entries = (output row, offset): the input-gradient map.
    pub(crate) transposed: TiledMap,
    /// Pairs grouped by offset: `pair_ptr[k]..pair_ptr[k + 1]` index `pair_in`/`pair_out`.
    pair_ptr: Vec<usize>,
    pair_in: Vec<u32>,
    pair_out: Vec<u32>,
    /// For a regular rulebook, the row in `D(A)` of every input site.
    input_in_output: Vec<u32>,
}

impl Rulebook {
    /// The submanifold rulebook of `active` (outputs = inputs), cached on the set.
    ///
    /// # Errors
    /// A bad kernel size ([`check_kernel_size`]) or more pairs than `u32` indices hold.
    pub fn submanifold(
        active: &Arc<ActiveSet>,
        kernel_size: usize,
    ) -> Result<Arc<Rulebook>, SparseError> {
        Self::cached(active, RulebookKind::Submanifold, kernel_size)
    }

    /// The regular rulebook of `active` (outputs on `D(A)`, see [`ActiveSet::dilate`]), cached
    /// on the set.
    ///
    /// # Errors
    /// As [`Rulebook::submanifold`].
    pub fn regular(
        active: &Arc<ActiveSet>,
        kernel_size: usize,
    ) -> Result<Arc<Rulebook>, SparseError> {
        Self::cached(active, RulebookKind::Regular, kernel_size)
    }

    fn cached(
        active: &Arc<ActiveSet>,
        kind: RulebookKind,
        kernel_size: usize,
    ) -> Result<Arc<Rulebook>, SparseError> {
        if let Some(rb) = active.cached_rulebook(kind, kernel_size) {
            return Ok(rb);
        }
        let rb = Self::build(active, kind, kernel_size)?;
        active.cache_rulebook(rb.clone());
        Ok(rb)
    }

    /// Builds a rulebook without consulting or filling the set's cache (benchmarks time this).
    ///
    /// # Errors
    /// As [`Rulebook::submanifold`].
    pub fn build(
        active: &ActiveSet,
        kind: RulebookKind,
        kernel_size: usize,
    ) -> Result<Arc<Rulebook>, SparseError> {
        match kind {
            RulebookKind::Submanifold => Self::build_submanifold(active, kernel_size),
            RulebookKind::Regular => Self::build_regular(active, kernel_size),
        }
    }

    fn build_submanifold(
        active: &ActiveSet,
        kernel_size: usize,
    ) -> Result<Arc<Rulebook>, SparseError> {
        check_kernel_size(kernel_size)?;
        let offsets: Vec<(u8, [i64; 3])> = kernel_offsets(kernel_size)
            .into_iter()
            .enumerate()
            .map(|(k, d)| (k as u8, d))
            .collect();
        let forward = query(active.coords(), active, &offsets)?;
        let k3 = kernel_size.pow(3) as u8;
        // Output o reads input i at offset k exactly when output i reads input o at the flipped
        // offset k3 - 1 - k, so the transposed map is the forward map with flipped offsets.
        let transposed = Csr {
            ptr: forward.ptr.clone(),
            src: forward.src.clone(),
            offset: forward.offset.iter().map(|&k| k3 - 1 - k).collect(),
        };
        Ok(Self::assemble(
            RulebookKind::Submanifold,
            kernel_size,
            active,
            None,
            forward,
            transposed,
            Vec::new(),
        ))
    }

    fn build_regular(active: &ActiveSet, kernel_size: usize) -> Result<Arc<Rulebook>, SparseError> {
        check_kernel_size(kernel_size)?;
        let output = Arc::new(active.dilate(kernel_size)?);
        let plus: Vec<(u8, [i64; 3])> = kernel_offsets(kernel_size)
            .into_iter()
            .enumerate()
            .map(|(k, d)| (k as u8, d))
            .collect();
        // Input q feeds output q - d_k through offset k.
        let minus: Vec<(u8, [i64; 3])> = plus.iter().map(|&(k, d)| (k, d.map(|v| -v))).collect();
        let forward = query(output.coords(), active, &plus)?;
        let transposed = query(active.coords(), &output, &minus)?;
        let input_in_output = active
            .coords()
            .iter()
            .map(|c| {
                output
                    .find(c.map(i64::from))
                    .expect("D(A) contains A: every site is in its own neighbourhood")
            })
            .collect();
        Ok(Self::assemble(
            RulebookKind::Regular,
            kernel_size,
            active,
            Some(output),
            forward,
            transposed,
            input_in_output,
        ))
    }

    fn assemble(
        kind: RulebookKind,
        kernel_size: usize,
        active: &ActiveSet,
        output_set: Option<Arc<ActiveSet>>,
        forward: Csr,
        transposed: Csr,
        input_in_output: Vec<u32>,
    ) -> Arc<Rulebook> {
        let k3 = kernel_size.pow(3);
        let mut pair_ptr = vec![0usize; k3 + 1];
        for &k in &forward.offset {
            pair_ptr[k as usize + 1] += 1;
        }
        for k in 0..k3 {
            pair_ptr[k + 1] += pair_ptr[k];
        }
        let total = forward.src.len();
        let mut pair_in = vec![0u32; total];
        let mut pair_out = vec![0u32; total];
        let mut next = pair_ptr.clone();
        for o in 0..forward.rows() {
            let (lo, hi) = (forward.ptr[o] as usize, forward.ptr[o + 1] as usize);
            for e in lo..hi {
                let k = forward.offset[e] as usize;
                pair_in[next[k]] = forward.src[e];
                pair_out[next[k]] = o as u32;
                next[k] += 1;
            }
        }
        Arc::new(Rulebook {
            kind,
            kernel_size,
            input_len: active.len(),
            batch_size: active.batch_size(),
            grid: active.grid(),
            output_set,
            forward: TiledMap::from_csr(&forward, k3),
            transposed: TiledMap::from_csr(&transposed, k3),
            pair_ptr,
            pair_in,
            pair_out,
            input_in_output,
        })
    }

    /// Submanifold or regular.
    pub fn kind(&self) -> RulebookKind {
        self.kind
    }

    /// Cubic kernel size (1, 3 or 5).
    pub fn kernel_size(&self) -> usize {
        self.kernel_size
    }

    /// Number of kernel offsets, `kernel_size^3`.
    pub fn kernel_volume(&self) -> usize {
        self.kernel_size.pow(3)
    }

    /// Rows of the input feature matrix.
    pub fn input_len(&self) -> usize {
        self.input_len
    }

    /// Rows of the output feature matrix: `|A|` (submanifold) or `|D(A)|` (regular).
    pub fn output_len(&self) -> usize {
        self.forward.rows
    }

    /// `D(A)` for a regular rulebook, `None` for a submanifold one (its outputs are its inputs).
    pub fn output_set(&self) -> Option<&Arc<ActiveSet>> {
        self.output_set.as_ref()
    }

    /// For a regular rulebook, the row in `D(A)` of each input site (the MS-GRU blends the old
    /// state there); empty for a submanifold rulebook.
    pub fn input_positions_in_output(&self) -> &[u32] {
        &self.input_in_output
    }

    /// Total number of (input, output, offset) pairs, centre pairs included.
    pub fn pair_count(&self) -> usize {
        self.pair_in.len()
    }

    /// Pairs of offset `k`: `(input rows, output rows)`, in ascending output order.
    ///
    /// # Panics
    /// If `k >= kernel_volume()`.
    pub fn pairs(&self, k: usize) -> (&[u32], &[u32]) {
        let (lo, hi) = (self.pair_ptr[k], self.pair_ptr[k + 1]);
        (&self.pair_in[lo..hi], &self.pair_out[lo..hi])
    }

    /// Multiply-accumulates of a `cin -> cout` convolution with this rulebook, and of the dense
    /// convolution of the full grids.
    pub fn mac_count(&self, cin: usize, cout: usize) -> MacCount {
        let c = (cin * cout) as u64;
        let cells = self.batch_size as u64 * self.grid.iter().map(|&g| g as u64).product::<u64>();
        MacCount {
            sparse: self.pair_count() as u64 * c,
            dense: cells * self.kernel_volume() as u64 * c,
        }
    }
}

/// For every query site, the rows of `target` at `site + d` for each `(k, d)` in `offsets`,
/// as a CSR in offset order. Parallel over fixed chunks; the result is independent of threads.
fn query(
    sites: &[[u32; 4]],
    target: &ActiveSet,
    offsets: &[(u8, [i64; 3])],
) -> Result<Csr, SparseError> {
    let grid = target.grid();
    let [gx, gy, gz] = grid.map(|g| g as i64);
    let table = target.dense_table();
    let reach = offsets
        .iter()
        .flat_map(|(_, d)| d.iter().map(|v| v.abs()))
        .max()
        .unwrap_or(0);
    let deltas: Vec<i64> = offsets
        .iter()
        .map(|(_, [dx, dy, dz])| (dx * gy + dy) * gz + dz)
        .collect();
    let chunks: Vec<(Vec<u32>, Vec<u32>, Vec<u8>)> = sites
        .par_chunks(BUILD_CHUNK)
        .map(|chunk| {
            let mut counts = Vec::with_capacity(chunk.len());
            let mut src = Vec::with_capacity(chunk.len() * 4);
            let mut offset = Vec::with_capacity(chunk.len() * 4);
            for c in chunk {
                let before = src.len();
                let [b, x, y, z] = c.map(i64::from);
                let interior = (reach..gx - reach).contains(&x)
                    && (reach..gy - reach).contains(&y)
                    && (reach..gz - reach).contains(&z);
                match table {
                    // Fast path: every neighbour is inside the grid, one table read per offset.
                    Some(table) if interior => {
                        let key = linear_key(grid, c) as i64;
                        for (&(k, _), &delta) in offsets.iter().zip(&deltas) {
                            let row = table[(key + delta) as usize];
                            if row != u32::MAX {
                                src.push(row);
                                offset.push(k);
                            }
                        }
                    }
                    _ => {
                        for &(k, [dx, dy, dz]) in offsets {
                            if let Some(row) = target.find([b, x + dx, y + dy, z + dz]) {
                                src.push(row);
                                offset.push(k);
                            }
                        }
                    }
                }
                counts.push((src.len() - before) as u32);
            }
            (counts, src, offset)
        })
        .collect();
    let total: usize = chunks.iter().map(|c| c.1.len()).sum();
    if total >= u32::MAX as usize {
        return Err(SparseError::TooLarge {
            what: "rulebook pairs",
            value: total as u128,
        });
    }
    let mut csr = Csr {
        ptr: Vec::with_capacity(sites.len() + 1),
        src: Vec::with_capacity(total),
        offset: Vec::with_capacity(total),
    };
    csr.ptr.push(0);
    let mut acc = 0u32;
    for (counts, src, offset) in chunks {
        for n in counts {
            acc += n;
            csr.ptr.push(acc);
        }
        csr.src.extend_from_slice(&src);
        csr.offset.extend_from_slice(&offset);
    }
    Ok(csr)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two face-adjacent voxels (0,0,0) and (0,0,1) in a 3x3x3 grid, kernel 3.
    /// Submanifold: each sees itself (centre, k = 13) and the other: voxel 0 sees voxel 1 at
    /// d = (0,0,+1), k = 13 + 1 = 14; voxel 1 sees voxel 0 at d = (0,0,-1), k = 12. 4 pairs.
    #[test]
    fn submanifold_pairs_of_two_neighbours() {
        let set = Arc::new(ActiveSet::new(1, [3, 3, 3], vec![[0, 0, 0, 0], [0, 0, 0, 1]]).unwrap());
        let rb = Rulebook::submanifold(&set, 3).unwrap();
        assert_eq!(rb.pair_count(), 4);
        assert_eq!(rb.pairs(13), (&[0u32, 1][..], &[0u32, 1][..]));
        assert_eq!(rb.pairs(14), (&[1u32][..], &[0u32][..]));
        assert_eq!(rb.pairs(12), (&[0u32][..], &[1u32][..]));
        // MACs with 2 -> 3 channels: 4 pairs x 6 = 24; dense: 27 cells x 27 taps x 6 = 4374.
        assert_eq!(
            rb.mac_count(2, 3),
            MacCount {
                sparse: 24,
                dense: 4374
            }
        );
        assert!(
            Arc::ptr_eq(&rb, &Rulebook::submanifold(&set, 3).unwrap()),
            "cached"
        );
    }

    /// One voxel in the middle of a 3x3x3 grid: D(A) is the whole grid (27 sites), every output
    /// gets exactly one pair, and the input sits at row 13 of D(A) (raster order).
    #[test]
    fn regular_rulebook_of_one_voxel() {
        let set = Arc::new(ActiveSet::new(1, [3, 3, 3], vec![[0, 1, 1, 1]]).unwrap());
        let rb = Rulebook::regular(&set, 3).unwrap();
        assert_eq!(rb.output_len(), 27);
        assert_eq!(rb.pair_count(), 27);
        assert_eq!(rb.input_positions_in_output(), &[13]);
        // Output (0,0,0) reads the input at d = (1,1,1): offset 26.
        assert_eq!(rb.pairs(26), (&[0u32][..], &[0u32][..]));
        // The input gradient of the single input gathers all 27 outputs, output o through the
        // offset that links them: offset 26 is output row 0.
        assert_eq!(rb.transposed.src.len(), 27);
        assert_eq!(rb.transposed.src[rb.transposed.bucket[26] as usize], 0);
    }

    #[test]
    fn kernel_size_errors() {
        let set = Arc::new(ActiveSet::new(1, [3, 3, 3], vec![]).unwrap());
        assert_eq!(
            Rulebook::submanifold(&set, 4).unwrap_err(),
            SparseError::EvenKernel { kernel_size: 4 }
        );
        assert!(matches!(
            Rulebook::regular(&set, 7).unwrap_err(),
            SparseError::KernelTooLarge { .. }
        ));
        assert_eq!(Rulebook::regular(&set, 3).unwrap().output_len(), 0);
    }
}
