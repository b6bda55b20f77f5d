//! The f32 AVX-512F kernels behind [`crate::gemm::product`] and [`crate::mlp::PackedMlp`]: both
//! sum each element as one FMA chain in depth order per [`DEPTH_BLOCK`] block, which is how
//! matrixmultiply and the AVX2 + FMA loops round it (tests in `gemm` and `mlp` compare the bits).

use crate::operand::{COLUMN_BLOCK, DEPTH_BLOCK, Operand, PANEL, Shape, check};
use crate::simd::{self, Isa};

/// [`crate::real::Real::PANEL_PRODUCT`] for f32: the AVX-512F kernel when the CPU has it and `B` has a unit
/// stride; false otherwise (and for empty products). Checks its operands as [`crate::gemm::product`] does, so
/// it is safe to call on its own.
pub(crate) fn panel_product_f32(
    shape: Shape,
    a: Operand<'_, f32>,
    b: Operand<'_, f32>,
    c: &mut [f32],
    panel: &mut Vec<f32>,
) -> bool {
    panel_product_f32_at(simd::ceiling(), shape, a, b, c, panel)
}

/// `panel_product_f32` at the level `isa`: the kernel only where `isa` allows AVX-512.
pub fn panel_product_f32_at(
    isa: Isa,
    shape: Shape,
    a: Operand<'_, f32>,
    b: Operand<'_, f32>,
    c: &mut [f32],
    panel: &mut Vec<f32>,
) -> bool {
    check(shape, a, b, c);
    if shape.m == 0 || shape.k == 0 || shape.n == 0 {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        if (b.row_stride == 1 || b.col_stride == 1) && isa.allows(Isa::Avx512) {
            // Packing writes every value of a panel before the kernel reads it, so the buffer is
            // only grown, never cleared, between calls.
            if panel.len() < DEPTH_BLOCK * PANEL {
                panel.resize(DEPTH_BLOCK * PANEL, 0.0);
            }
            // SAFETY: the CPU has AVX-512F and AVX2 (checked above); `check` found the strides of A
            // and B inside their slices and m x n values in C; the panel holds DEPTH_BLOCK x PANEL
            // values.
            unsafe { avx512::product(shape, a, b, c, panel) };
            return true;
        }
    }
    let _ = (isa, shape, a, b, c, panel);
    false
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512 {
    use crate::operand::{DEPTH_BLOCK, Operand, PANEL, Shape, TILE_ROWS, Write};
    use std::arch::x86_64::*;

    /// Lanes `from..from + 16` of a panel with `cols` valid columns.
    pub(crate) fn lanes(cols: usize, from: usize) -> __mmask16 {
        let valid = cols.saturating_sub(from).min(16);
        ((1u32 << valid) - 1) as __mmask16
    }

    /// # Safety
    /// AVX-512F and AVX2 are available; the operands passed [`crate::operand::check`], none is empty;
    /// `panel` holds `DEPTH_BLOCK * PANEL` values.
    #[target_feature(enable = "avx512f,avx2")]
    pub(super) unsafe fn product(
        shape: Shape,
        a: Operand<'_, f32>,
        b: Operand<'_, f32>,
        c: &mut [f32],
        panel: &mut [f32],
    ) {
        let Shape { m, k, n, write } = shape;
        let p = panel.as_mut_ptr();
        for j0 in (0..n).step_by(PANEL) {
            let cols = (n - j0).min(PANEL);
            let masks = [lanes(cols, 0), lanes(cols, 16)];
            for k0 in (0..k).step_by(DEPTH_BLOCK) {
                let depth = (k - k0).min(DEPTH_BLOCK);
                // SAFETY: rows k0..k0 + depth and columns j0..j0 + cols of B exist.
                unsafe { pack(b.data.as_ptr().add(k0 * b.row_stride + j0 * b.col_stride), b, depth, cols, p) };
                let add = write == Write::Add || k0 > 0;
                for i0 in (0..m).step_by(TILE_ROWS) {
                    let tile = Tile {
                        // SAFETY: row i0 and column k0 of A exist.
                        a: unsafe { a.data.as_ptr().add(i0 * a.row_stride + k0 * a.col_stride) },
                        a_row: a.row_stride,
                        a_col: a.col_stride,
                        panel: p,
                        depth,
                        // SAFETY: row i0 and column j0 of C exist.
                        c: unsafe { c.as_mut_ptr().add(i0 * n + j0) },
                        c_row: n,
                        masks,
                        add,
                    };
                    let rows = (m - i0).min(TILE_ROWS);
                    // SAFETY: the tile's rows, depth and columns lie inside A, the panel and C.
                    unsafe { if cols > 16 { tile.run_rows::<2>(rows) } else { tile.run_rows::<1>(rows) } }
                }
            }
        }
    }

    /// Copies rows `0..depth`, columns `0..cols` of `B` (from `b`, with `op`'s strides) into
    /// `panel[kk * PANEL + jj]`, zero beyond `cols`.
    ///
    /// # Safety
    /// As [`product`]; `b` points at an element with `depth` rows and `cols` columns after it.
    #[target_feature(enable = "avx512f,avx2")]
    unsafe fn pack(b: *const f32, op: Operand<'_, f32>, depth: usize, cols: usize, panel: *mut f32) {
        unsafe {
            if op.col_stride == 1 {
                let masks = [lanes(cols, 0), lanes(cols, 16)];
                for kk in 0..depth {
                    let row = b.add(kk * op.row_stride);
                    _mm512_storeu_ps(panel.add(kk * PANEL), _mm512_maskz_loadu_ps(masks[0], row));
                    // `wrapping_add`: with 16 or fewer columns `row + 16` lies past B's end, which
                    // `add` may not form; the all-zero mask then reads nothing through it.
                    _mm512_storeu_ps(panel.add(kk * PANEL + 16), _mm512_maskz_loadu_ps(masks[1], row.wrapping_add(16)));
                }
                return;
            }
            // Unit row stride: each column of B is a contiguous run; transpose 8 x 8 blocks.
            let cs = op.col_stride;
            let (d8, c8) = (depth / 8 * 8, cols / 8 * 8);
            for jb in (0..c8).step_by(8) {
                for kb in (0..d8).step_by(8) {
                    let col = |i: usize| _mm256_loadu_ps(b.add((jb + i) * cs + kb));
                    for (i, v) in transpose8([col(0), col(1), col(2), col(3), col(4), col(5), col(6), col(7)])
                        .into_iter()
                        .enumerate()
                    {
                        _mm256_storeu_ps(panel.add((kb + i) * PANEL + jb), v);
                    }
                }
            }
            for kk in 0..depth {
                let done = if kk < d8 { c8 } else { 0 };
                for jj in done..PANEL {
                    *panel.add(kk * PANEL + jj) = if jj < cols { *b.add(kk + jj * cs) } else { 0.0 };
                }
            }
        }
    }

    /// The transpose of the 8 x 8 matrix whose rows are `r`.
    #[inline]
    #[target_feature(enable = "avx2")]
    fn transpose8(r: [__m256; 8]) -> [__m256; 8] {
        let t0 = _mm256_unpacklo_ps(r[0], r[1]);
        let t1 = _mm256_unpackhi_ps(r[0], r[1]);
        let t2 = _mm256_unpacklo_ps(r[2], r[3]);
        let t3 = _mm256_unpackhi_ps(r[2], r[3]);
        let t4 = _mm256_unpacklo_ps(r[4], r[5]);
        let t5 = _mm256_unpackhi_ps(r[4], r[5]);
        let t6 = _mm256_unpacklo_ps(r[6], r[7]);
        let t7 = _mm256_unpackhi_ps(r[6], r[7]);
        let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
        let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
        let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
        let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
        let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
        let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
        let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
        let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
        [
            _mm256_permute2f128_ps::<0x20>(u0, u4),
            _mm256_permute2f128_ps::<0x20>(u1, u5),
            _mm256_permute2f128_ps::<0x20>(u2, u6),
            _mm256_permute2f128_ps::<0x20>(u3, u7),
            _mm256_permute2f128_ps::<0x31>(u0, u4),
            _mm256_permute2f128_ps::<0x31>(u1, u5),
            _mm256_permute2f128_ps::<0x31>(u2, u6),
            _mm256_permute2f128_ps::<0x31>(u3, u7),
        ]
    }

    /// Up to [`TILE_ROWS`] rows of `A` against one packed panel, for one depth block.
    struct Tile {
        a: *const f32,
        a_row: usize,
        a_col: usize,
        panel: *const f32,
        depth: usize,
        c: *mut f32,
        c_row: usize,
        masks: [__mmask16; 2],
        add: bool,
    }

    impl Tile {
        /// # Safety
        /// As [`product`]; `rows <= TILE_ROWS`.
        #[inline]
        #[target_feature(enable = "avx512f")]
        unsafe fn run_rows<const V: usize>(&self, rows: usize) {
            unsafe {
                match rows {
                    8 => self.run::<8, V>(),
                    7 => self.run::<7, V>(),
                    6 => self.run::<6, V>(),
                    5 => self.run::<5, V>(),
                    4 => self.run::<4, V>(),
                    3 => self.run::<3, V>(),
                    2 => self.run::<2, V>(),
                    _ => self.run::<1, V>(),
                }
            }
        }

        /// `R` rows, `V` vectors of 16 columns: each element's sum over the block is one FMA
        /// chain in depth order from zero, then added to C (or stored, for an overwriting
        /// product's first block), as matrixmultiply's kernel does.
        ///
        /// # Safety
        /// As [`product`].
        #[inline]
        #[target_feature(enable = "avx512f")]
        unsafe fn run<const R: usize, const V: usize>(&self) {
            unsafe {
                let mut acc = [[_mm512_setzero_ps(); V]; R];
                let rows: [*const f32; R] = std::array::from_fn(|r| self.a.add(r * self.a_row));
                for kk in 0..self.depth {
                    let b = self.panel.add(kk * PANEL);
                    let bv: [__m512; V] = std::array::from_fn(|v| _mm512_loadu_ps(b.add(16 * v)));
                    let at = kk * self.a_col;
                    for (acc, row) in acc.iter_mut().zip(&rows) {
                        let av = _mm512_set1_ps(*row.add(at));
                        for (acc, bv) in acc.iter_mut().zip(&bv) {
                            *acc = _mm512_fmadd_ps(av, *bv, *acc);
                        }
                    }
                }
                for (r, acc) in acc.iter().enumerate() {
                    let row = self.c.add(r * self.c_row);
                    for (v, acc) in acc.iter().enumerate() {
                        let (out, mask) = (row.add(16 * v), self.masks[v]);
                        let sum = if self.add { _mm512_add_ps(*acc, _mm512_maskz_loadu_ps(mask, out)) } else { *acc };
                        _mm512_mask_storeu_ps(out, mask, sum);
                    }
                }
            }
        }
    }
}

/// [`crate::real::Real::PACKED_ROWS`] for f32: the AVX-512F kernel when the CPU has it, false otherwise. Checks
/// the slices' lengths itself, so it is safe to call on its own.
pub(crate) fn packed_rows_f32(x: &[f32], n_in: usize, panels: &[f32], out: &mut [f32]) -> bool {
    packed_rows_f32_at(simd::ceiling(), x, n_in, panels, out)
}

/// `packed_rows_f32` at the level `isa`: the kernel only where `isa` allows AVX-512.
pub fn packed_rows_f32_at(isa: Isa, x: &[f32], n_in: usize, panels: &[f32], out: &mut [f32]) -> bool {
    let rows = x.len().checked_div(n_in).unwrap_or(0);
    if rows == 0
        || x.len() != rows * n_in
        || !out.len().is_multiple_of(rows)
        || !panels.len().is_multiple_of(n_in * COLUMN_BLOCK)
    {
        return false;
    }
    let n_out = out.len() / rows;
    if panels.len() / (n_in * COLUMN_BLOCK) != n_out.div_ceil(COLUMN_BLOCK) {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        if isa.allows(Isa::Avx512) {
            // SAFETY: the CPU has AVX-512F (checked above); `x` holds `rows x n_in` values, `out`
            // `rows x n_out`, and `panels` one `n_in x COLUMN_BLOCK` panel per started block of
            // COLUMN_BLOCK output columns (checked above).
            unsafe { packed_avx512::add_rows_times(x, n_in, panels, out, rows, n_out) };
            return true;
        }
    }
    let _ = isa;
    false
}

/// The packed layer product with AVX-512F: one 16-lane register holds a panel's row, so twelve
/// rows fit side by side in registers and each weight is loaded once per twelve rows. Each
/// element is the chain of the portable packed loops (`mlp::add_rows_times_with`) (fused multiply-adds in input order from zero
/// per depth block, the block's sum then added to the output), so the bits are the same.
#[cfg(target_arch = "x86_64")]
mod packed_avx512 {
    use super::avx512::lanes;
    use crate::operand::{COLUMN_BLOCK, DEPTH_BLOCK};
    use std::arch::x86_64::*;

    const ROWS: usize = 12;
    // One register of 16 f32 lanes holds a panel's row (and `lanes` masks 16).
    const _: () = assert!(COLUMN_BLOCK == 16);

    /// # Safety
    /// AVX-512F; `x` is `rows x n_in`, `out` `rows x n_out`, `panels` holds
    /// `n_out.div_ceil(COLUMN_BLOCK)` panels of `n_in x COLUMN_BLOCK`.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn add_rows_times(
        x: &[f32],
        n_in: usize,
        panels: &[f32],
        out: &mut [f32],
        rows: usize,
        n_out: usize,
    ) {
        for r0 in (0..rows).step_by(ROWS) {
            let (x, out) = (x[r0 * n_in..].as_ptr(), out[r0 * n_out..].as_mut_ptr());
            // SAFETY (all arms): rows r0.. of x and out exist, as many as the arm takes.
            unsafe {
                match (rows - r0).min(ROWS) {
                    12 => block::<12>(x, n_in, panels, out, n_out),
                    11 => block::<11>(x, n_in, panels, out, n_out),
                    10 => block::<10>(x, n_in, panels, out, n_out),
                    9 => block::<9>(x, n_in, panels, out, n_out),
                    8 => block::<8>(x, n_in, panels, out, n_out),
                    7 => block::<7>(x, n_in, panels, out, n_out),
                    6 => block::<6>(x, n_in, panels, out, n_out),
                    5 => block::<5>(x, n_in, panels, out, n_out),
                    4 => block::<4>(x, n_in, panels, out, n_out),
                    3 => block::<3>(x, n_in, panels, out, n_out),
                    2 => block::<2>(x, n_in, panels, out, n_out),
                    _ => block::<1>(x, n_in, panels, out, n_out),
                }
            }
        }
    }

    /// `R` rows from `x` (`R x n_in`) into `out` (`R x n_out`).
    #[inline]
    #[target_feature(enable = "avx512f")]
    unsafe fn block<const R: usize>(x: *const f32, n_in: usize, panels: &[f32], out: *mut f32, n_out: usize) {
        for (p, panel) in panels.chunks_exact(n_in * COLUMN_BLOCK).enumerate() {
            let mask = lanes(n_out, p * COLUMN_BLOCK);
            let panel = panel.as_ptr();
            for k0 in (0..n_in).step_by(DEPTH_BLOCK) {
                let k1 = (k0 + DEPTH_BLOCK).min(n_in);
                let mut acc = [_mm512_setzero_ps(); R];
                for k in k0..k1 {
                    // SAFETY: k < n_in, so the panel row and every row's element k exist.
                    unsafe {
                        let w = _mm512_loadu_ps(panel.add(k * COLUMN_BLOCK));
                        for (r, a) in acc.iter_mut().enumerate() {
                            *a = _mm512_fmadd_ps(_mm512_set1_ps(*x.add(r * n_in + k)), w, *a);
                        }
                    }
                }
                for (r, a) in acc.iter().enumerate() {
                    // SAFETY: the masked lanes from column p * COLUMN_BLOCK are inside row r.
                    unsafe {
                        let o = out.add(r * n_out + p * COLUMN_BLOCK);
                        let sum = _mm512_add_ps(*a, _mm512_maskz_loadu_ps(mask, o));
                        _mm512_mask_storeu_ps(o, mask, sum);
                    }
                }
            }
        }
    }
}
