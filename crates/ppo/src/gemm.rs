//! The matrix products of the networks' layers, `C = A B` or `C += A B`.
//!
//! Every product is rounded exactly as matrixmultiply rounds it: each element of `C` is one chain
//! of fused multiply-adds in depth order, starting from zero, one chain per depth block of
//! [`DEPTH_BLOCK`] terms, each block's sum then added to `C` (or, for the first block of an
//! overwriting product, stored). So the kernel here and matrixmultiply give the same bits, and a
//! state's network outputs are the same whichever of them (or [`crate::mlp::PackedMlp`]) computed
//! them.
//!
//! Why a kernel of our own for f32 on AVX-512F: the update's products are small (a minibatch of
//! 64 or 128 rows against 64- or 512-wide layers), and matrixmultiply packs both operands on every
//! call, the weights of a forward pass through a transposing gather. Here `A` is read in place
//! (one broadcast per element) and only `B` is copied, one block of [`PANEL`] columns at a time,
//! into a buffer the caller keeps; the register tile is [`TILE_ROWS`] rows by [`PANEL`] columns.
//! Measured on the update's shapes (`cargo bench -p bench --bench products`, BENCHMARKS.md):
//! forward products 1.2-1.8x as fast, weight and input gradients 1.0-1.3x (the large weight
//! gradients run at the FMA peak either way). Elsewhere (f64, CPUs without AVX-512F, operands
//! whose `B` has no unit stride) the product is matrixmultiply's.

use crate::real::Real;

/// matrixmultiply's depth block (`S_KC`, `D_KC`): it sums a product in blocks of this many terms.
pub const DEPTH_BLOCK: usize = 256;
/// Columns of `B` (and `C`) a kernel call covers: two AVX-512 vectors of f32.
pub const PANEL: usize = 32;
/// Rows of `A` (and `C`) a kernel call covers.
pub const TILE_ROWS: usize = 8;

/// A matrix read in place: element `(i, j)` is `data[i * row_stride + j * col_stride]`.
#[derive(Clone, Copy, Debug)]
pub struct Operand<'a, T> {
    pub data: &'a [T],
    pub row_stride: usize,
    pub col_stride: usize,
}

impl<'a, T> Operand<'a, T> {
    /// A row-major `rows x cols` matrix.
    pub fn rows(data: &'a [T], cols: usize) -> Self {
        Self { data, row_stride: cols, col_stride: 1 }
    }

    /// The transpose of a row-major matrix with `cols` columns.
    pub fn transposed(data: &'a [T], cols: usize) -> Self {
        Self { data, row_stride: 1, col_stride: cols }
    }

    /// Whether every index of a `rows x cols` view lies inside `data`.
    fn covers(&self, rows: usize, cols: usize) -> bool {
        rows == 0
            || cols == 0
            || (rows - 1)
                .checked_mul(self.row_stride)
                .and_then(|r| (cols - 1).checked_mul(self.col_stride).and_then(|c| r.checked_add(c)))
                .is_some_and(|last| last < self.data.len())
    }
}

/// Whether a product replaces `C` or is added to it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Write {
    Overwrite,
    Add,
}

/// `C = A B` (`Write::Overwrite`) or `C += A B` (`Write::Add`) for `A` `m x k`, `B` `k x n` and `C`
/// row-major `m x n` (the first `m * n` values of `c`). `panel` is scratch for the kernel, kept
/// by the caller from call to call.
///
/// # Panics
/// When an operand's strides reach outside its data or `c` has fewer than `m * n` values.
pub fn product<T: Real>(shape: Shape, a: Operand<'_, T>, b: Operand<'_, T>, c: &mut [T], panel: &mut Vec<T>) {
    check(shape, a, b, c);
    let Shape { m, k, n, .. } = shape;
    if m == 0 || n == 0 {
        return;
    }
    let c = &mut c[..m * n];
    if k == 0 || !(T::PANEL_PRODUCT)(shape, a, b, c, panel) {
        unchecked_matrixmultiply(shape, a, b, c);
    }
}

/// [`product`] always by matrixmultiply: the reference the kernel is tested and measured against.
///
/// # Panics
/// As [`product`].
pub fn product_by_matrixmultiply<T: Real>(shape: Shape, a: Operand<'_, T>, b: Operand<'_, T>, c: &mut [T]) {
    check(shape, a, b, c);
    if shape.m > 0 && shape.n > 0 {
        unchecked_matrixmultiply(shape, a, b, c);
    }
}

fn check<T>(Shape { m, k, n, .. }: Shape, a: Operand<'_, T>, b: Operand<'_, T>, c: &[T]) {
    assert!(a.covers(m, k), "product: A does not hold an {m} x {k} matrix with its strides");
    assert!(b.covers(k, n), "product: B does not hold a {k} x {n} matrix with its strides");
    // Checked: a wrapped `m * n` would let a short `c` pass and the kernels write past its end.
    let cells = m.checked_mul(n);
    assert!(
        cells.is_some_and(|cells| c.len() >= cells),
        "product: C has {} values, expected at least {m} x {n}",
        c.len()
    );
}

/// matrixmultiply's product on operands [`check`]ed by the caller.
fn unchecked_matrixmultiply<T: Real>(shape: Shape, a: Operand<'_, T>, b: Operand<'_, T>, c: &mut [T]) {
    let Shape { m, k, n, write } = shape;
    let beta = match write {
        Write::Overwrite => T::ZERO,
        Write::Add => T::ONE,
    };
    // SAFETY: `check` found every element the strides reach inside its slice.
    unsafe {
        T::gemm(
            m,
            k,
            n,
            T::ONE,
            a.data.as_ptr(),
            a.row_stride as isize,
            a.col_stride as isize,
            b.data.as_ptr(),
            b.row_stride as isize,
            b.col_stride as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// A type's own product kernel: computes [`product`] and returns true, or returns false and leaves
/// the product to matrixmultiply.
pub type PanelKernel<T> = fn(Shape, Operand<'_, T>, Operand<'_, T>, &mut [T], &mut Vec<T>) -> bool;

/// The dimensions of a [`product`] and how it writes `C`.
#[derive(Clone, Copy, Debug)]
pub struct Shape {
    pub m: usize,
    pub k: usize,
    pub n: usize,
    pub write: Write,
}

impl Shape {
    /// `C += A B`.
    pub fn add(m: usize, k: usize, n: usize) -> Self {
        Self { m, k, n, write: Write::Add }
    }

    /// `C = A B`.
    pub fn overwrite(m: usize, k: usize, n: usize) -> Self {
        Self { m, k, n, write: Write::Overwrite }
    }
}

/// [`Real::PANEL_PRODUCT`] for f32: the AVX-512F kernel when the CPU has it and `B` has a unit
/// stride; false otherwise (and for empty products). Checks its operands as [`product`] does, so
/// it is safe to call on its own.
pub(crate) fn panel_product_f32(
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
        if (b.row_stride == 1 || b.col_stride == 1)
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx2")
        {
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
    let _ = (shape, a, b, c, panel);
    false
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod avx512 {
    use super::{DEPTH_BLOCK, Operand, PANEL, Shape, TILE_ROWS, Write};
    use std::arch::x86_64::*;

    /// Lanes `from..from + 16` of a panel with `cols` valid columns.
    pub(crate) fn lanes(cols: usize, from: usize) -> __mmask16 {
        let valid = cols.saturating_sub(from).min(16);
        ((1u32 << valid) - 1) as __mmask16
    }

    /// # Safety
    /// AVX-512F and AVX2 are available; the operands passed [`super::check`], none is empty;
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

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Uses the kernel where this machine has it (and asserts that it did), compares bits with
    /// matrixmultiply over the layouts the networks use and shapes around every block edge.
    #[test]
    fn products_have_the_bits_of_matrixmultiply() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut panel = Vec::new();
        let mut kernel_calls = 0;
        let shapes = [
            (1, 1, 1),
            (1, 7, 33),
            (3, 300, 17),
            (8, 256, 32),
            (9, 257, 31),
            (17, 513, 47),
            (20, 31, 15),
            (33, 1, 70),
            (64, 223, 64),
            (128, 512, 80),
            (13, 101, 16),
        ];
        for (m, k, n) in shapes {
            for (a_t, b_t, write) in [
                (false, true, Write::Add),        // forward: X W^T added to the bias
                (true, false, Write::Overwrite),  // weight gradient: delta^T X
                (false, false, Write::Overwrite), // input gradient: delta W
                (true, true, Write::Add),
            ] {
                let a_data: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
                let b_data: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let c0: Vec<f32> = (0..m * n).map(|_| rng.random_range(-1.0..1.0)).collect();
                let a = if a_t { Operand::transposed(&a_data, m) } else { Operand::rows(&a_data, k) };
                let b = if b_t { Operand::transposed(&b_data, k) } else { Operand::rows(&b_data, n) };
                let shape = Shape { m, k, n, write };
                let mut expected = c0.clone();
                product_by_matrixmultiply(shape, a, b, &mut expected);
                let mut got = c0.clone();
                if panel_product_f32(shape, a, b, &mut got, &mut panel) {
                    kernel_calls += 1;
                } else {
                    product(shape, a, b, &mut got, &mut panel);
                }
                for (i, (g, e)) in got.iter().zip(&expected).enumerate() {
                    assert_eq!(
                        g.to_bits(),
                        e.to_bits(),
                        "{m} x {k} x {n} (A transposed {a_t}, B transposed {b_t}, {write:?}): element {i} {g} vs {e}"
                    );
                }
            }
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") && std::arch::is_x86_feature_detected!("avx2") {
            assert_eq!(kernel_calls, shapes.len() * 4, "the AVX-512 kernel must have run every product");
        }
    }

    /// `m * n` wraps to 0 here: unchecked, the empty `C` passed and both products wrote past it.
    #[test]
    fn a_product_whose_size_wraps_is_refused() {
        let (a, b) = ([1.0f32; 1], [1.0f32; 2]);
        let m = usize::MAX / 2 + 1;
        // A row stride of 0 makes every row of A the same value, so A "covers" m rows.
        let a = Operand { data: &a, row_stride: 0, col_stride: 1 };
        let b = Operand::rows(&b, 2);
        for by_matrixmultiply in [false, true] {
            let r = std::panic::catch_unwind(|| {
                let mut c: [f32; 0] = [];
                if by_matrixmultiply {
                    product_by_matrixmultiply(Shape::overwrite(m, 1, 2), a, b, &mut c);
                } else {
                    product(Shape::overwrite(m, 1, 2), a, b, &mut c, &mut Vec::new());
                }
            });
            assert!(r.is_err(), "a {m} x 2 C in 0 values must be refused (by matrixmultiply: {by_matrixmultiply})");
        }
    }

    #[test]
    fn operands_outside_their_data_are_refused() {
        let data = [0.0f32; 6];
        let mut c = [0.0f32; 4];
        let r = std::panic::catch_unwind(|| {
            let mut c = [0.0f32; 4];
            product(
                Shape::overwrite(2, 4, 2),
                Operand::rows(&data, 4),
                Operand::rows(&data, 2),
                &mut c,
                &mut Vec::new(),
            )
        });
        assert!(r.is_err(), "a 2 x 4 A in 6 values must be refused");
        product(Shape::overwrite(2, 3, 2), Operand::rows(&data, 3), Operand::rows(&data, 2), &mut c, &mut Vec::new());
        assert_eq!(c, [0.0; 4]);
    }
}
