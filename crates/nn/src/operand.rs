//! The operands of the layer products: row-major matrices read in place with strides, the
//! product's shape, and the block sizes the kernels and matrixmultiply share.

/// matrixmultiply's depth block (`S_KC`, `D_KC`): it sums a product in blocks of this many terms,
/// and the kernels here sum in the same blocks so that both give the same bits. matrixmultiply
/// reads `MATMUL_SGEMM_KC` / `MATMUL_DGEMM_KC` at compile time; a build that sets either would
/// change its blocks under ours, so it is refused here.
pub const DEPTH_BLOCK: usize = 256;
const _: () = assert!(
    option_env!("MATMUL_SGEMM_KC").is_none() && option_env!("MATMUL_DGEMM_KC").is_none(),
    "MATMUL_SGEMM_KC / MATMUL_DGEMM_KC change matrixmultiply's depth block (256), which nn::operand::DEPTH_BLOCK must equal: unset them"
);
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

pub(crate) fn check<T>(Shape { m, k, n, .. }: Shape, a: Operand<'_, T>, b: Operand<'_, T>, c: &[T]) {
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

/// A type's own product kernel: computes [`crate::gemm::product`] and returns true, or returns false and leaves
/// the product to matrixmultiply.
pub type PanelKernel<T> = fn(Shape, Operand<'_, T>, Operand<'_, T>, &mut [T], &mut Vec<T>) -> bool;

/// The dimensions of a [`crate::gemm::product`] and how it writes `C`.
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

/// Output columns of a packed weight panel ([`crate::mlp::PackedMlp`]), summed side by side in
/// registers (two AVX vectors of f32).
pub const COLUMN_BLOCK: usize = 16;

/// A type's own kernel for the packed layer product (`out += x W`): does it and returns true, or returns false and
/// leaves it to the portable loops.
pub type PackedRowsKernel<T> = fn(&[T], usize, &[T], &mut [T]) -> bool;
